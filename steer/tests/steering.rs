//! Steering on the LeRobot reference fixture: captures equal the reference's prefix hidden
//! states, injections touch only what they should, prompts and schedules follow the spec.

use std::path::PathBuf;

use burn::tensor::{DType, Device, Tensor};
use pi0_model::checkpoint::load_pretrained;
use pi0_model::parity::read_inputs;
use pi0_model::tensor_io::TensorFile;
use pi0_model::{Observation, Pi0};
use pi0_steer::capture::{CaptureHook, text_offset};
use pi0_steer::inject::{SteerHook, blank_prompt, mask_prompt};
use pi0_steer::latent::{LatentMeta, TextLatent, config_hash};
use pi0_steer::lens::decode_ids;
use pi0_steer::preset::OodPreset;
use pi0_steer::schedule::Alpha;
use pi0_steer::{Intervention, Steerer};

fn shared() -> PathBuf {
    std::env::var("PI0_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

fn fixture() -> (Pi0, Observation, Tensor<3>, TensorFile) {
    let dir = shared().join("fixtures/pi0-tiny");
    let device = Device::flex();
    let (model, _) = load_pretrained(&dir.join("checkpoint"), &device, DType::F32).unwrap();
    let inputs = TensorFile::open(&dir.join("inputs.safetensors")).unwrap();
    let i = read_inputs(&inputs, model.config.num_cameras, &device).unwrap();
    let outputs = TensorFile::open(&dir.join("outputs.safetensors")).unwrap();
    (model, i.obs, i.noise, outputs)
}

fn host(t: Tensor<3>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec().unwrap()
}

fn sample_at(obs: &Observation, i: usize) -> Observation {
    let mut o = obs.clone();
    let [_, l] = obs.tokens.dims();
    o.images = obs
        .images
        .iter()
        .map(|x| x.clone().narrow(0, i, 1))
        .collect();
    o.image_masks = obs
        .image_masks
        .iter()
        .map(|m| m.clone().narrow(0, i, 1))
        .collect();
    o.tokens = obs.tokens.clone().slice([i..i + 1, 0..l]);
    o.token_mask = obs.token_mask.clone().slice([i..i + 1, 0..l]);
    let [_, s] = obs.state.dims();
    o.state = obs.state.clone().slice([i..i + 1, 0..s]);
    o
}

fn first_sample(obs: &Observation) -> Observation {
    sample_at(obs, 0)
}

fn rel_err(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

#[test]
fn captures_equal_the_reference_prefix_hidden_states() {
    let (model, obs, _, outputs) = fixture();
    let reference = outputs.host("sample_prefix_hidden").unwrap(); // [depth + 1, B, L, W]
    let [_, b, l, w] = [
        reference.shape[0],
        reference.shape[1],
        reference.shape[2],
        reference.shape[3],
    ];
    let mut hook = CaptureHook::all_positions(&model);
    assert_eq!(hook.len, l);
    hook.add_batch(&model, &obs);
    let mean = hook.mean();
    assert_eq!(mean.len(), model.config.vlm.depth);
    for (layer, ours) in mean.iter().enumerate() {
        // The reference's per-sample states, averaged over the batch.
        let want: Vec<f32> = (0..l * w)
            .map(|i| {
                (0..b)
                    .map(|s| reference.values[((layer * b + s) * l) * w + i] as f32)
                    .sum::<f32>()
                    / b as f32
            })
            .collect();
        let err = rel_err(ours, &want);
        assert!(err < 1e-4, "layer {layer}: relative error {err}");
    }
    // Streaming over frames one at a time gives the same mean as one batch.
    let mut one_by_one = CaptureHook::all_positions(&model);
    one_by_one.add_batch(&model, &first_sample(&obs));
    let second = sample_at(&obs, 1);
    one_by_one.add_batch(&model, &second);
    assert_eq!(one_by_one.count, 2);
    for (a, b) in one_by_one.mean().iter().zip(&mean) {
        assert!(rel_err(a, b) < 1e-5);
    }
}

fn kv(model: &Pi0, obs: &Observation, hook: Option<&mut SteerHook>) -> Vec<Vec<f32>> {
    let (cache, _) = match hook {
        Some(h) => model.prefill(obs, Some(h as &mut dyn pi0_model::LayerHook)),
        None => model.prefill(obs, None),
    };
    cache
        .into_iter()
        .map(|l| {
            let mut v =
                l.k.into_data()
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .unwrap();
            v.extend(
                l.v.into_data()
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .unwrap(),
            );
            v
        })
        .collect()
}

#[test]
fn injections_change_only_what_they_should() {
    let (model, obs, _, _) = fixture();
    let device = Device::flex();
    let w = model.config.vlm.width;
    let plain = kv(&model, &obs, None);
    // A zero latent changes nothing, bit for bit.
    let mut zero = SteerHook {
        text_offset: text_offset(&model),
        ..Default::default()
    };
    zero.add.insert(1, Tensor::<3>::zeros([1, 9, w], &device));
    assert_eq!(kv(&model, &obs, Some(&mut zero)), plain);
    // A latent added at layer l changes the K/V of layers ≥ l only.
    for l in 1..model.config.vlm.depth {
        let mut hook = SteerHook {
            text_offset: text_offset(&model),
            ..Default::default()
        };
        hook.add
            .insert(l, Tensor::<3>::ones([1, 9, w], &device) * 0.5);
        let steered = kv(&model, &obs, Some(&mut hook));
        for (layer, (s, p)) in steered.iter().zip(&plain).enumerate() {
            if layer < l {
                assert!(s == p, "layer {layer} changed by an addition at {l}");
            } else {
                assert!(s != p, "layer {layer} unchanged by an addition at {l}");
            }
        }
    }
}

#[test]
fn blank_and_mask_prompts() {
    let (_, obs, _, _) = fixture();
    let blank = blank_prompt(&obs, 2);
    let ids: Vec<i64> = blank
        .tokens
        .clone()
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .unwrap();
    // Sample 0 has 9 real tokens, sample 1 has 6: all but the last become BOS, padding stays.
    assert_eq!(&ids[..12], &[2, 2, 2, 2, 2, 2, 2, 2, 1018, 0, 0, 0]);
    assert_eq!(&ids[12..], &[2, 2, 2, 2, 2, 900, 0, 0, 0, 0, 0, 0]);
    let m0: Vec<bool> = obs.token_mask.clone().into_data().try_into_vec().unwrap();
    let m1: Vec<bool> = blank.token_mask.clone().into_data().try_into_vec().unwrap();
    assert_eq!(m0, m1);
    let masked = mask_prompt(&obs);
    let m: Vec<bool> = masked.token_mask.into_data().try_into_vec().unwrap();
    assert!(m.iter().all(|x| !x));
    let t: Vec<i64> = masked
        .tokens
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .unwrap();
    let t0: Vec<i64> = obs
        .tokens
        .clone()
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .unwrap();
    assert_eq!(t, t0);
}

fn latent_of(model: &Pi0, obs: &Observation, task: &str) -> TextLatent {
    let mut hook = CaptureHook::text_slots(model);
    hook.add_batch(model, obs);
    let mask: Vec<bool> = obs.token_mask.clone().into_data().try_into_vec().unwrap();
    let ids: Vec<i64> = obs
        .tokens
        .clone()
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .unwrap();
    let real = mask.iter().take(hook.len).filter(|m| **m).count();
    TextLatent {
        values: hook.mean(),
        slots: hook.len,
        width: model.config.vlm.width,
        meta: LatentMeta {
            config_hash: config_hash(&model.config),
            dataset: "fixture".into(),
            task: task.into(),
            episodes: vec![0],
            frames: [0, 1],
            count: hook.count,
            prompt_ids: ids[..real].iter().map(|i| *i as u32).collect(),
            offset: hook.offset,
        },
    }
}

#[test]
fn logit_lens_at_layer_zero_returns_the_prompt() {
    let (model, obs, _, _) = fixture();
    let one = first_sample(&obs);
    let latent = latent_of(&model, &one, "fixture prompt 0");
    let n = latent.meta.prompt_ids.len();
    assert_eq!(
        decode_ids(&model, &latent, 0, n).unwrap(),
        latent.meta.prompt_ids
    );
    // Deeper layers give ids of the right length (what they are is the experiment).
    assert_eq!(decode_ids(&model, &latent, 2, n).unwrap().len(), n);
    assert!(decode_ids(&model, &latent, 3, n).is_err());
}

#[test]
fn latents_round_trip_and_refuse_other_models() {
    let (model, obs, noise, _) = fixture();
    let dir = std::env::temp_dir().join(format!("pi0-steer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let a = latent_of(&model, &first_sample(&obs), "a");
    let path_a = dir.join("a.safetensors");
    a.save(&path_a).unwrap();
    assert_eq!(TextLatent::load(&path_a).unwrap(), a);
    a.check_fits(&model.config, &path_a).unwrap();
    let mut other = model.config.clone();
    other.vlm.width += 8;
    let err = a.check_fits(&other, &path_a).unwrap_err().to_string();
    assert!(
        err.contains("a.safetensors") && err.contains("width"),
        "{err}"
    );
    let mut other = model.config.clone();
    other.chunk_size += 1;
    let err = a.check_fits(&other, &path_a).unwrap_err().to_string();
    assert!(err.contains("config"), "{err}");
    std::fs::write(dir.join("junk.safetensors"), b"not a tensor file").unwrap();
    assert!(TextLatent::load(&dir.join("junk.safetensors")).is_err());

    // TLI between A and B: at α = ½ the added term vanishes, so the actions are the plain ones.
    let b = latent_of(&model, &sample_at(&obs, 1), "b");
    let path_b = dir.join("b.safetensors");
    b.save(&path_b).unwrap();
    let tli = |alpha: Alpha| Intervention::Tli {
        a: path_a.display().to_string(),
        b: path_b.display().to_string(),
        alpha,
        layers: None,
        blank: false,
        tei: false,
        slots: Default::default(),
    };
    let plain = host(model.sample_actions(&obs, noise.clone(), None).actions);
    let mut half = Steerer::new(&model, tli(Alpha::Fixed { alpha: 0.5 }), 2).unwrap();
    assert_eq!(
        host(half.sample(&model, &obs, noise.clone(), 0).actions),
        plain
    );
    let mut start = Steerer::new(&model, tli(Alpha::PerCall { n: 24 }), 2).unwrap();
    let steered = host(start.sample(&model, &obs, noise.clone(), 0).actions);
    assert_eq!(start.calls, 1);
    // At the first call α = 0: the whole 𝒯ᴬ − 𝒯ᴮ is added and the actions move.
    assert!(steered != plain);
    assert!(steered.iter().all(|v| v.is_finite()));
    // Layers out of range are refused.
    let bad = Intervention::Add {
        latent: path_a.display().to_string(),
        layers: Some(vec![model.config.vlm.depth]),
        scale: 1.0,
        blank: false,
        slots: Default::default(),
    };
    let err = Steerer::new(&model, bad, 2).err().unwrap().to_string();
    assert!(err.contains("out of range"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_libero_ood_preset_matches_the_benchmark() {
    let p = OodPreset::libero_ood();
    assert_eq!(p.task.len(), 20);
    p.check_against(&shared().join("libero-ood")).unwrap();
    let t = p.find("put the wine bottle in the bowl").unwrap();
    assert_eq!((t.a, t.b, t.n), (14, 13, 12));
    assert_eq!(
        p.find("put the bowl next to the plate on the stove")
            .unwrap()
            .n,
        30
    );
    assert!(p.find("put the bowl in the sink").is_err());
    let bad = "[[task]]\nprompt = \"x\"\nsuite = \"libero_goal_ood\"\na = 13\nb = 44\nn = 24\n";
    assert!(
        OodPreset::from_toml_str(bad, "bad.toml")
            .unwrap_err()
            .to_string()
            .contains("0..39")
    );
}

#[test]
fn experiment_presets_resolve_per_task() {
    use pi0_steer::preset::{Experiment, base_id};
    let ood = OodPreset::libero_ood();
    let dir = std::path::Path::new("/latents");
    let file = |id: usize| format!("/latents/{id}.safetensors");
    let prompt = "put the cream cheese in the basket";
    let e = |name: &str| Experiment::parse(name).unwrap();
    match e("libero_ood_tli")
        .intervention("libero_goal_ood", 0, prompt, &ood, dir)
        .unwrap()
    {
        Intervention::Tli {
            a,
            b,
            alpha,
            blank,
            tei,
            ..
        } => {
            assert_eq!((a, b), (file(13), file(17)));
            assert_eq!(alpha, Alpha::PerCall { n: 24 });
            assert!(!blank && !tei);
        }
        other => panic!("{other:?}"),
    }
    match e("libero_ood_switch")
        .intervention("libero_goal_ood", 0, prompt, &ood, dir)
        .unwrap()
    {
        // Half of the 26 calls of the N = 24 schedule.
        Intervention::Switch { at_call, .. } => assert_eq!(at_call, 13),
        other => panic!("{other:?}"),
    }
    assert_eq!(base_id("libero_goal", 1), Some(11));
    assert_eq!(base_id("libero_spatial", 9), Some(39));
    assert_eq!(base_id("libero_90", 0), None);
    match e("blank_latent")
        .intervention("libero_goal", 1, "put the bowl on the stove", &ood, dir)
        .unwrap()
    {
        Intervention::Add { latent, blank, .. } => {
            assert_eq!(latent, file(11));
            assert!(blank);
        }
        other => panic!("{other:?}"),
    }
    // A prompt the libero-ood preset does not know, a task outside the 40: named errors.
    let err = e("libero_ood_tli")
        .intervention("libero_goal", 1, "put the bowl on the stove", &ood, dir)
        .unwrap_err();
    assert!(
        err.to_string().contains("put the bowl on the stove"),
        "{err}"
    );
    let err = e("blank_latent")
        .intervention("libero_90", 3, "x", &ood, dir)
        .unwrap_err();
    assert!(err.to_string().contains("libero_90 task 3"), "{err}");
    assert!(Experiment::parse("tli").is_none());
}
