//! `pi0 bench`: sampling latency and training-step time of a model at random weights (or a
//! checkpoint), with peak memory. Prints one JSON line last so scripts can collect it.

use std::path::PathBuf;
use std::time::Instant;

use burn::tensor::{Bool, DType, Device, Distribution, Int, Tensor};
use pi0_model::{Observation, Pi0, Pi0Config};
use serde_json::json;

use crate::BackendArgs;

/// Arguments of `pi0 bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Model preset at random weights (`tiny`, `pi0`), unless `--checkpoint` is given.
    #[arg(long, default_value = "tiny")]
    preset: String,
    /// Checkpoint folder to take the config (and weights) from instead of a preset.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// What to time: `sample`, `train` (forward + backward of the mean loss, then a whole
    /// optimiser step with clipping and AdamW) or `both`.
    #[arg(long, default_value = "both")]
    mode: String,
    /// Batch size.
    #[arg(long, default_value_t = 1)]
    batch: usize,
    /// Timed repetitions (the median is reported).
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Untimed repetitions first.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Cameras present (the rest are masked); default all.
    #[arg(long)]
    cameras: Option<usize>,
    /// Valid text tokens in the prompt (default 20, capped at the token budget).
    #[arg(long, default_value_t = 20)]
    text_tokens: usize,
    /// Also time sampling with an active TLI (a latent difference added to 9 text slots at
    /// every VLM layer but the first), interleaved with plain sampling.
    #[arg(long)]
    steer: bool,
    #[command(flatten)]
    backend: BackendArgs,
}

fn peak_rss_gib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map(|kb| kb / (1024.0 * 1024.0))
        .unwrap_or(f64::NAN)
}

fn build(args: &Args, device: &Device) -> anyhow::Result<Pi0> {
    Ok(match &args.checkpoint {
        Some(dir) => pi0_model::load_pretrained(dir, device, DType::F32)?.0,
        None => {
            device.seed(0);
            Pi0Config::preset(&args.preset)?.init(device)
        }
    })
}

/// Random inputs of the model's shapes: images in [-1, 1], `text_tokens` valid ids.
fn synthetic_batch(
    c: &Pi0Config,
    b: usize,
    cameras: usize,
    text: usize,
    device: &Device,
) -> Observation {
    let s = c.vision.image_size;
    let l = c.tokenizer_max_length;
    let text = text.min(l);
    let ids = Tensor::<2>::random(
        [b, l],
        Distribution::Uniform(1.0, c.vlm.vocab_size as f64 - 1.0),
        device,
    )
    .int();
    let mask: Vec<bool> = (0..b * l).map(|i| i % l < text).collect();
    Observation {
        images: (0..c.num_cameras)
            .map(|_| Tensor::random([b, 3, s, s], Distribution::Uniform(-1.0, 1.0), device))
            .collect(),
        image_masks: (0..c.num_cameras)
            .map(|i| Tensor::<1, Bool>::full([b], i < cameras, device))
            .collect(),
        tokens: ids.reshape([b, l]) as Tensor<2, Int>,
        token_mask: Tensor::<1, Bool>::from_data(mask.as_slice(), device).reshape([b, l]),
        state: Tensor::random([b, c.max_state_dim], Distribution::Normal(0.0, 1.0), device),
    }
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = xs.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        (xs[n / 2 - 1] + xs[n / 2]) / 2.0
    }
}

fn time_runs(warmup: usize, runs: usize, mut f: impl FnMut() -> f32) -> Vec<f64> {
    let mut times = Vec::new();
    for i in 0..warmup + runs {
        let start = Instant::now();
        let v = f();
        let dt = start.elapsed().as_secs_f64();
        eprintln!(
            "# run {i} {} {dt:.4} s (value {v:.4})",
            if i < warmup { "warmup" } else { "timed" }
        );
        if i >= warmup {
            times.push(dt);
        }
    }
    times
}

/// Runs the benchmark and prints a summary and a JSON line.
pub fn run(args: Args) -> anyhow::Result<i32> {
    let device = args.backend.device()?;
    let mut result = serde_json::Map::new();
    let start = Instant::now();
    let dtype = args.backend.dtype()?;
    let model = build(&args, &device)?.with_dtype(dtype);
    result.insert("dtype".into(), json!(args.backend.dtype));
    let c = model.config.clone();
    let cameras = args.cameras.unwrap_or(c.num_cameras).min(c.num_cameras);
    let b = args.batch;
    result.insert("backend".into(), json!(args.backend.backend));
    result.insert("batch".into(), json!(b));
    result.insert("cameras".into(), json!(cameras));
    result.insert(
        "threads".into(),
        json!(
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        ),
    );
    if matches!(args.mode.as_str(), "sample" | "both") {
        let obs = synthetic_batch(&c, b, cameras, args.text_tokens, &device);
        let noise = model.sample_noise(b, &device);
        let times = time_runs(args.warmup, args.runs, || {
            let a = model.sample_actions(&obs, noise.clone(), None).actions;
            a.abs().mean().into_scalar::<f32>()
        });
        eprintln!(
            "# model built and first sample after {:.1} s",
            start.elapsed().as_secs_f64()
        );
        if args.steer {
            let w = c.vlm.width;
            let mut hook = pi0_steer::SteerHook {
                text_offset: pi0_steer::capture::text_offset(&model),
                ..Default::default()
            };
            for l in 1..c.vlm.depth {
                hook.add.insert(
                    l,
                    Tensor::<3>::random([1, 9, w], Distribution::Normal(0.0, 0.1), &device)
                        .cast(model.compute_dtype()),
                );
            }
            // Alternate plain and steered calls so that drift affects both alike.
            let (mut plain, mut steered) = (Vec::new(), Vec::new());
            for i in 0..args.warmup + args.runs {
                for steer in [false, true] {
                    let t = Instant::now();
                    let h: Option<&mut dyn pi0_model::LayerHook> =
                        if steer { Some(&mut hook) } else { None };
                    let a = model.sample_actions(&obs, noise.clone(), h).actions;
                    let _ = a.abs().mean().into_scalar::<f32>();
                    if i >= args.warmup {
                        (if steer { &mut steered } else { &mut plain })
                            .push(t.elapsed().as_secs_f64());
                    }
                }
            }
            let (p, s) = (median(plain), median(steered));
            result.insert("sample_plain_interleaved_median_s".into(), json!(p));
            result.insert("sample_tli_median_s".into(), json!(s));
            result.insert("tli_overhead".into(), json!(s / p - 1.0));
        }
        let check = model.sample_actions(&obs, noise.clone(), None).actions;
        let abs_mean = check.abs().mean().into_scalar::<f32>();
        result.insert("actions_abs_mean".into(), json!(abs_mean));
        result.insert("actions_finite".into(), json!(abs_mean.is_finite()));
        let m = median(times.clone());
        result.insert("sample_median_s".into(), json!(m));
        result.insert("samples_per_s".into(), json!(b as f64 / m));
        result.insert("sample_times_s".into(), json!(times));
    }
    if args.mode == "train" && dtype != DType::F32 {
        anyhow::bail!(
            "training in {} is not supported yet: use --dtype f32 with --mode train",
            args.backend.dtype
        );
    }
    if matches!(args.mode.as_str(), "train" | "both") && dtype == DType::F32 {
        let ad = device.clone().autodiff();
        drop(model);
        let ad_model = build(&args, &ad)?;
        let obs = synthetic_batch(&c, b, cameras, args.text_tokens, &ad);
        let actions = Tensor::<3>::random(
            [b, c.chunk_size, c.max_action_dim],
            Distribution::Normal(0.0, 1.0),
            &ad,
        );
        let noise = ad_model.sample_noise(b, &ad);
        let time = vec![0.5f32; b];
        let times = time_runs(args.warmup, args.runs, || {
            let loss = ad_model.compute_loss(&obs, actions.clone(), noise.clone(), &time);
            let value = loss.clone().into_scalar::<f32>();
            let _grads = loss.backward();
            value
        });
        result.insert(
            "train_fwd_bwd_median_s".into(),
            json!(median(times.clone())),
        );
        result.insert("train_times_s".into(), json!(times));

        // A whole optimiser step as `pi0 train` runs it: forward, backward, global-norm
        // clipping, AdamW, with the pi0_libero recipe's settings.
        let recipe = pi0_train::Recipe::load("builtin:pi0_libero")?;
        let clip = recipe.optim.clip_norm.expect("pi0_libero clips");
        let mut model = pi0_train::param_ids::with_stable_ids(ad_model);
        let mut optim = recipe.optim.adamw();
        let times = time_runs(args.warmup, args.runs, || {
            let (loss, mut grads) =
                pi0_train::trainer::gradients(&model, &obs, actions.clone(), noise.clone(), &time);
            pi0_train::clip::clip_global_norm(&model, &mut grads, clip);
            model = optim.step(recipe.schedule.peak_lr, model.clone(), grads);
            loss
        });
        result.insert("train_step_median_s".into(), json!(median(times.clone())));
        result.insert("train_step_times_s".into(), json!(times));
    } else {
        drop(model);
    }
    result.insert(
        "peak_rss_gib".into(),
        json!((peak_rss_gib() * 100.0).round() / 100.0),
    );
    println!("{}", serde_json::Value::Object(result));
    Ok(0)
}
