//! Parity against a reference dump: recompute what a fixture folder recorded and report the
//! error of every tensor.
//!
//! Fixture layout (as written by `shared/tools/lerobot-reference/make_fixture.py`):
//! `checkpoint/` (model + `config.json`), `inputs.safetensors`, `outputs.safetensors`,
//! `grads.safetensors`, `manifest.json` (tower sizes in `hf_configs`, unused params in
//! `no_grad_params`). The error of a tensor is `max|ours − ref| / max|ref|` (norm-wise relative
//! error, robust to elements near zero); boolean and integer tensors must match exactly.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use burn::tensor::{Bool, DType, Device, Int, Tensor};

use crate::checkpoint::{CheckpointLayout, load_checkpoint, load_checkpoint_config, read_json};
use crate::error::ModelError;
use crate::hooks::RecordHook;
use crate::mask::{make_attn_mask, positions_from_pad};
use crate::observation::Observation;
use crate::params::param_grads;
use crate::pi0::Pi0;
use crate::tensor_io::{HostTensor, TensorFile};

/// One compared tensor.
#[derive(Debug, Clone)]
pub struct ParityRow {
    /// Name in `outputs.safetensors` (or `grad:KEY`).
    pub name: String,
    /// Norm-wise relative error (`NaN` when the shapes differ).
    pub rel_err: f64,
    /// Largest absolute difference.
    pub max_abs: f64,
    /// Number of elements.
    pub numel: usize,
    /// Whether it is within tolerance.
    pub passed: bool,
    /// Why it failed when it is not a number (shape mismatch, missing gradient).
    pub note: String,
}

/// All compared tensors of one fixture.
#[derive(Debug, Clone)]
pub struct ParityReport {
    /// Rows in the order computed.
    pub rows: Vec<ParityRow>,
    /// Tolerance on the relative error.
    pub tolerance: f64,
    /// Reference outputs that were not recomputed.
    pub skipped: Vec<String>,
}

impl ParityReport {
    /// Rows within tolerance.
    pub fn passed(&self) -> usize {
        self.rows.iter().filter(|r| r.passed).count()
    }

    /// Rows outside tolerance.
    pub fn failed(&self) -> usize {
        self.rows.len() - self.passed()
    }

    /// A table of every row, then the closing `parity: N passed, M failed` line.
    pub fn render(&self) -> String {
        use std::fmt::Write as _;
        let width = self
            .rows
            .iter()
            .map(|r| r.name.len())
            .max()
            .unwrap_or(10)
            .max(10);
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<width$}  {:>10}  {:>10}  {:>8}  result",
            "tensor", "rel_err", "max_abs", "numel"
        );
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{:<width$}  {:>10.3e}  {:>10.3e}  {:>8}  {}{}",
                r.name,
                r.rel_err,
                r.max_abs,
                r.numel,
                if r.passed { "ok" } else { "FAIL" },
                if r.note.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", r.note)
                }
            );
        }
        if !self.skipped.is_empty() {
            let _ = writeln!(s, "not recomputed: {}", self.skipped.join(", "));
        }
        let _ = writeln!(s, "tolerance: {:e} relative", self.tolerance);
        let _ = write!(
            s,
            "parity: {} passed, {} failed",
            self.passed(),
            self.failed()
        );
        s
    }
}

struct Checker<'a> {
    reference: &'a TensorFile,
    tolerance: f64,
    /// Absolute floor: a tensor whose largest difference is below it passes even when its own
    /// scale is at rounding-noise level (gradients that are zero in exact arithmetic).
    atol: f64,
    rows: Vec<ParityRow>,
    done: BTreeSet<String>,
}

impl Checker<'_> {
    fn compare_host(&mut self, name: &str, ours: HostTensor, reference: HostTensor) {
        self.done.insert(name.to_string());
        if ours.shape != reference.shape {
            self.rows.push(ParityRow {
                name: name.to_string(),
                rel_err: f64::NAN,
                max_abs: f64::NAN,
                numel: reference.values.len(),
                passed: false,
                note: format!("shape {:?}, reference {:?}", ours.shape, reference.shape),
            });
            return;
        }
        let mut max_abs = 0.0f64;
        let mut max_ref = 0.0f64;
        let mut nan = false;
        for (a, b) in ours.values.iter().zip(&reference.values) {
            nan |= a.is_nan() != b.is_nan();
            max_abs = max_abs.max((a - b).abs());
            max_ref = max_ref.max(b.abs());
        }
        let rel_err = if max_ref > 0.0 {
            max_abs / max_ref
        } else {
            max_abs
        };
        let by_floor = rel_err > self.tolerance && max_abs <= self.atol;
        self.rows.push(ParityRow {
            name: name.to_string(),
            rel_err,
            max_abs,
            numel: reference.values.len(),
            passed: !nan && (rel_err <= self.tolerance || by_floor),
            note: if nan {
                "NaN".into()
            } else if by_floor {
                format!(
                    "max_abs within the floor {:.1e}: the reference is rounding noise",
                    self.atol
                )
            } else {
                String::new()
            },
        });
    }

    fn compare(&mut self, name: &str, ours: HostTensor) -> Result<(), ModelError> {
        let reference = self.reference.host(name)?;
        self.compare_host(name, ours, reference);
        Ok(())
    }

    fn float<const D: usize>(&mut self, name: &str, t: Tensor<D>) -> Result<(), ModelError> {
        self.compare(name, host_float(t))
    }

    fn exact_bool<const D: usize>(
        &mut self,
        name: &str,
        t: Tensor<D, Bool>,
    ) -> Result<(), ModelError> {
        let shape = t.dims().to_vec();
        let values = t
            .into_data()
            .try_into_vec::<bool>()
            .expect("bool data")
            .into_iter()
            .map(|b| b as u8 as f64)
            .collect();
        self.exact(name, HostTensor { shape, values })
    }

    fn exact_int<const D: usize>(
        &mut self,
        name: &str,
        t: Tensor<D, Int>,
    ) -> Result<(), ModelError> {
        let shape = t.dims().to_vec();
        let values = t
            .into_data()
            .convert::<i64>()
            .try_into_vec::<i64>()
            .expect("int data")
            .into_iter()
            .map(|v| v as f64)
            .collect();
        self.exact(name, HostTensor { shape, values })
    }

    fn exact(&mut self, name: &str, ours: HostTensor) -> Result<(), ModelError> {
        let saved = (self.tolerance, self.atol);
        (self.tolerance, self.atol) = (0.0, 0.0);
        let r = self.compare(name, ours);
        (self.tolerance, self.atol) = saved;
        r
    }
}

fn host_float<const D: usize>(t: Tensor<D>) -> HostTensor {
    let shape = t.dims().to_vec();
    let values = t
        .cast(DType::F32)
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data");
    HostTensor {
        shape,
        values: values.into_iter().map(f64::from).collect(),
    }
}

/// Reads the observation and training inputs of a fixture's `inputs.safetensors`.
pub struct FixtureInputs {
    /// The observation.
    pub obs: Observation,
    /// Clean actions `[B, H, A]`.
    pub actions: Tensor<3>,
    /// Noise `[B, H, A]`, the training noise and the start of sampling.
    pub noise: Tensor<3>,
    /// Training time per sample.
    pub time: Vec<f32>,
}

/// Reads an observation in the fixture input layout (`image_{i}`, `image_mask_{i}`,
/// `lang_tokens`, `lang_masks`, `state`) and the optional `noise`.
pub fn read_inputs_partial(
    file: &TensorFile,
    cameras: usize,
    device: &Device,
) -> Result<(Observation, Option<Tensor<3>>), ModelError> {
    let mut images = Vec::new();
    let mut image_masks = Vec::new();
    for i in 0..cameras {
        images.push(file.float::<4>(&format!("image_{i}"), device)?);
        image_masks.push(file.bool::<1>(&format!("image_mask_{i}"), device)?);
    }
    let obs = Observation {
        images,
        image_masks,
        tokens: file.int::<2>("lang_tokens", device)?,
        token_mask: file.bool::<2>("lang_masks", device)?,
        state: file.float::<2>("state", device)?,
    };
    let noise = if file.contains("noise") {
        Some(file.float::<3>("noise", device)?)
    } else {
        None
    };
    Ok((obs, noise))
}

/// Loads the full fixture inputs: the observation plus `actions`, `noise` and `time`.
pub fn read_inputs(
    file: &TensorFile,
    cameras: usize,
    device: &Device,
) -> Result<FixtureInputs, ModelError> {
    let (obs, noise) = read_inputs_partial(file, cameras, device)?;
    let noise = noise.ok_or_else(|| ModelError::Input("fixture inputs have no `noise`".into()))?;
    let time = file
        .host("time")?
        .values
        .iter()
        .map(|v| *v as f32)
        .collect();
    Ok(FixtureInputs {
        obs,
        actions: file.float::<3>("actions", device)?,
        noise,
        time,
    })
}

/// Stacks `[.., ..]` tensors of one rank into a new leading axis.
fn stack<const D: usize, const D2: usize>(ts: Vec<Tensor<D>>) -> Tensor<D2> {
    Tensor::stack(ts, 0)
}

/// Runs the whole comparison for the fixture folder `dir` on `device`.
pub fn run_parity(dir: &Path, device: &Device, tolerance: f64) -> Result<ParityReport, ModelError> {
    let ckpt_dir = dir.join("checkpoint");
    let (config, _) = load_checkpoint_config(&ckpt_dir)?;
    let ckpt = ckpt_dir.join("model.safetensors");
    let mut model = config.init(device);
    let layout = load_checkpoint(&mut model, &ckpt, DType::F32)?;
    let inputs_file = TensorFile::open(&dir.join("inputs.safetensors"))?;
    let outputs = TensorFile::open(&dir.join("outputs.safetensors"))?;
    let inputs = read_inputs(&inputs_file, config.num_cameras, device)?;
    model.check_observation(&inputs.obs)?;
    let mut c = Checker {
        reference: &outputs,
        tolerance,
        atol: 0.0,
        rows: Vec::new(),
        done: BTreeSet::new(),
    };
    let obs = &inputs.obs;
    let b = obs.batch_size();

    // Embeddings and masks.
    for (i, img) in obs.images.iter().enumerate() {
        c.float(&format!("image_emb_{i}"), model.embed_image(img.clone()))?;
    }
    c.float("lang_emb", model.embed_language(obs.tokens.clone()))?;
    let prefix = model.embed_prefix(obs);
    c.float("prefix_embs", prefix.embs.clone())?;
    c.exact_bool("prefix_pad_masks", prefix.pad.clone())?;
    c.exact_bool("prefix_att_masks", prefix.ar.clone())?;

    // Training pass.
    let mut hook = RecordHook::default();
    let train = model.forward_train(
        obs,
        inputs.actions.clone(),
        inputs.noise.clone(),
        &inputs.time,
        Some(&mut hook),
    );
    let suffix = model.embed_suffix(obs.state.clone(), train.x_t.clone(), &inputs.time);
    c.float("suffix_embs", suffix.embs.clone())?;
    c.exact_bool("suffix_pad_masks", suffix.pad.clone())?;
    c.exact_bool("suffix_att_masks", suffix.ar.clone())?;
    let pad = Tensor::cat(vec![prefix.pad.clone(), suffix.pad], 1);
    let ar = Tensor::cat(vec![prefix.ar.clone(), suffix.ar], 1);
    c.exact_bool("train_att_2d_masks", make_attn_mask(pad.clone(), ar))?;
    c.exact_int("train_position_ids", positions_from_pad(pad))?;
    c.float("train_x_t", train.x_t.clone())?;
    c.float("train_u_t", train.u_t.clone())?;
    c.float("train_v_t", train.v_t.clone())?;
    c.float("train_loss_elementwise", train.loss_elementwise.clone())?;
    // The reference stores the mean as a scalar (shape []); ours is a one-element tensor.
    let mean = HostTensor {
        shape: vec![],
        ..host_float(train.loss())
    };
    c.compare("train_loss_mean", mean)?;
    let per_sample = train
        .loss_elementwise
        .clone()
        .reshape([b as i32, -1])
        .mean_dim(1)
        .reshape([b]);
    c.float("train_loss_per_sample", per_sample)?;
    c.float::<4>("train_prefix_hidden", stack(hook.prefix))?;
    c.float::<4>("train_suffix_hidden", stack(hook.suffix))?;

    // Sampling: prefix once, then the Euler steps.
    let mut prefill_hook = RecordHook::default();
    let (cache, prefix_pad) = model.prefill(obs, Some(&mut prefill_hook));
    c.float::<4>("sample_prefix_hidden", stack(prefill_hook.prefix))?;
    c.float::<5>(
        "prefix_k_cache",
        stack(cache.iter().map(|kv| kv.k.clone()).collect()),
    )?;
    c.float::<5>(
        "prefix_v_cache",
        stack(cache.iter().map(|kv| kv.v.clone()).collect()),
    )?;
    let v_inf = model.denoise_step(
        obs.state.clone(),
        &prefix_pad,
        &cache,
        train.x_t.clone(),
        &inputs.time,
        None,
    );
    c.float("denoise_v_t_at_train_x_t", v_inf)?;
    let mut sample_hook = RecordHook::default();
    let sampled = model.sample_actions(obs, inputs.noise.clone(), Some(&mut sample_hook));
    c.float("sample_actions", sampled.actions.clone())?;
    let mut xs: Vec<Tensor<3>> = sampled.steps.iter().map(|s| s.x_t.clone()).collect();
    xs.push(sampled.actions.clone());
    c.float::<4>("sample_x_t", stack(xs))?;
    c.float::<4>(
        "sample_v_t",
        stack(sampled.steps.iter().map(|s| s.v_t.clone()).collect()),
    )?;
    let times: Vec<f64> = sampled.steps.iter().map(|s| s.t as f64).collect();
    c.compare(
        "sample_times",
        HostTensor {
            shape: vec![times.len()],
            values: times,
        },
    )?;
    let per_pass = model.config.vlm.depth + 1;
    let steps: Vec<Tensor<4>> = sample_hook
        .suffix
        .chunks(per_pass)
        .map(|pass| stack(pass.to_vec()))
        .collect();
    c.float::<5>("sample_suffix_hidden", stack(steps))?;

    // Gradients of the mean loss.
    let grads_path = dir.join("grads.safetensors");
    if grads_path.exists() {
        let manifest = read_json(&dir.join("manifest.json")).ok();
        compare_grads(
            &mut c,
            &model,
            &ckpt,
            layout,
            &inputs_file,
            &grads_path,
            manifest.as_ref(),
            device,
        )?;
    }

    let skipped = outputs
        .names()
        .into_iter()
        .filter(|n| !c.done.contains(n))
        .collect();
    Ok(ParityReport {
        rows: c.rows,
        tolerance,
        skipped,
    })
}

#[allow(clippy::too_many_arguments)]
fn compare_grads(
    c: &mut Checker<'_>,
    model: &Pi0,
    ckpt: &Path,
    layout: CheckpointLayout,
    inputs_file: &TensorFile,
    grads_path: &Path,
    manifest: Option<&serde_json::Value>,
    device: &Device,
) -> Result<(), ModelError> {
    let ad = device.clone().autodiff();
    let mut ad_model = model.config.init(&ad);
    load_checkpoint(&mut ad_model, ckpt, DType::F32)?;
    let inputs = read_inputs(inputs_file, model.config.num_cameras, &ad)?;
    let loss = ad_model.compute_loss(&inputs.obs, inputs.actions, inputs.noise, &inputs.time);
    let grads = loss.backward();
    let reference = TensorFile::open(grads_path)?;
    let ref_names: BTreeSet<String> = reference.names().into_iter().collect();
    // Gradients are compared at the scale of the whole gradient: the floor is the tolerance
    // times the largest reference gradient element.
    let mut global_max = 0.0f64;
    for name in &ref_names {
        let g = reference.host(name)?;
        global_max = g.values.iter().fold(global_max, |m, v| m.max(v.abs()));
    }
    c.atol = c.tolerance * global_max;
    let no_grad: BTreeSet<String> = manifest
        .and_then(|m| m.get("no_grad_params"))
        .and_then(|v| v.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|s| s.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default();
    let mut ours: BTreeMap<String, Option<HostTensor>> = BTreeMap::new();
    for (info, grad) in param_grads(&ad_model, &grads) {
        let (torch_path, _) = info.torch_form();
        let key = layout.file_key(&torch_path);
        let host = grad.map(|g| HostTensor {
            shape: g.shape,
            values: g.values.into_iter().map(f64::from).collect(),
        });
        ours.insert(key, host);
    }
    let mut no_grad_ok = 0usize;
    let mut no_grad_bad = Vec::new();
    for (key, grad) in ours {
        let name = format!("grad:{key}");
        if ref_names.contains(&key) {
            let reference_grad = reference.host(&key)?;
            match grad {
                Some(g) => c.compare_host(&name, g, reference_grad),
                None => c.rows.push(ParityRow {
                    name,
                    rel_err: f64::NAN,
                    max_abs: f64::NAN,
                    numel: reference_grad.values.len(),
                    passed: false,
                    note: "no gradient here, the reference has one".into(),
                }),
            }
        } else if grad
            .as_ref()
            .is_none_or(|g| g.values.iter().all(|v| *v == 0.0))
        {
            no_grad_ok += 1;
        } else {
            no_grad_bad.push(key);
        }
    }
    c.atol = 0.0;
    // Parameters the loss cannot reach must get no gradient, as in the reference.
    let expected_none = no_grad.len().max(no_grad_ok);
    c.rows.push(ParityRow {
        name: "grad:unreached-params".into(),
        rel_err: no_grad_bad.len() as f64,
        max_abs: 0.0,
        numel: expected_none,
        passed: no_grad_bad.is_empty(),
        note: if no_grad_bad.is_empty() {
            String::new()
        } else {
            format!(
                "gradient where the reference has none: {}",
                no_grad_bad.join(", ")
            )
        },
    });
    Ok(())
}
