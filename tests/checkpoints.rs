//! Checkpoint loading and saving: every key layout, tied embeddings, bf16 files, the full-size
//! key list, and clear errors for bad files.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{DType, Device};
use pi0_model::checkpoint::{
    CheckpointLayout, TensorHeader, expected_shapes, key_plan, load_checkpoint, mismatch_report,
    save_checkpoint,
};
use pi0_model::params::param_infos;
use pi0_model::tensor_io::{TensorFile, to_vec};
use pi0_model::{ModelError, Pi0, Pi0Config};
use pi0_tests::{pi0_tiny_fixture, rewrite_safetensors, temp_dir};

fn fixture_model(device: &Device) -> (Pi0, TensorFile) {
    let dir = pi0_tiny_fixture();
    let (model, _) =
        pi0_model::load_pretrained(&dir.join("checkpoint"), device, DType::F32).unwrap();
    (
        model,
        TensorFile::open(&dir.join("inputs.safetensors")).unwrap(),
    )
}

fn sample(model: &Pi0, inputs: &TensorFile, device: &Device) -> Vec<f32> {
    let i = pi0_model::parity::read_inputs(inputs, model.config.num_cameras, device).unwrap();
    to_vec(model.sample_actions(&i.obs, i.noise, None).actions)
}

fn fresh(model: &Pi0, device: &Device) -> Pi0 {
    model.config.init(device)
}

#[test]
fn save_then_load_round_trips_in_every_layout() {
    let device = Device::flex();
    let (model, inputs) = fixture_model(&device);
    let want = sample(&model, &inputs, &device);
    let dir = temp_dir("layouts");
    for layout in [
        CheckpointLayout::OpenPi,
        CheckpointLayout::LeRobot,
        CheckpointLayout::LeRobotLegacy,
    ] {
        let path = dir.join(format!("{layout}.safetensors"));
        save_checkpoint(&model, &path, layout).unwrap();
        let mut loaded = fresh(&model, &device);
        let detected = load_checkpoint(&mut loaded, &path, DType::F32).unwrap();
        assert_eq!(detected, layout);
        assert_eq!(sample(&loaded, &inputs, &device), want, "{layout}");
    }
}

#[test]
fn the_saved_lerobot_layout_has_the_reference_keys() {
    let device = Device::flex();
    let (model, _) = fixture_model(&device);
    let path = temp_dir("keys").join("m.safetensors");
    save_checkpoint(&model, &path, CheckpointLayout::LeRobot).unwrap();
    let ours = TensorFile::open(&path).unwrap().names();
    let reference: Vec<String> =
        TensorFile::open(&pi0_tiny_fixture().join("checkpoint/model.safetensors"))
            .unwrap()
            .names()
            .into_iter()
            .filter(|k| !k.ends_with("lm_head.weight"))
            .collect();
    assert_eq!(ours, reference);
}

#[test]
fn tied_lm_head_bf16_and_old_time_mlp_names_load() {
    let device = Device::flex();
    let (model, inputs) = fixture_model(&device);
    let want = sample(&model, &inputs, &device);
    let src = pi0_tiny_fixture().join("checkpoint/model.safetensors");
    let dir = temp_dir("variants");

    // Only the lm_head holds the embedding; the time MLP has its pre-0.4 LeRobot names.
    let tied = dir.join("tied.safetensors");
    rewrite_safetensors(
        &src,
        &tied,
        |k| {
            if k.ends_with("paligemma.lm_head.weight") {
                None
            } else if k.ends_with("embed_tokens.weight") {
                Some("model.paligemma_with_expert.paligemma.lm_head.weight".into())
            } else {
                Some(k.replace("action_time_mlp", "time_mlp"))
            }
        },
        false,
    );
    let mut loaded = fresh(&model, &device);
    load_checkpoint(&mut loaded, &tied, DType::F32).unwrap();
    assert_eq!(sample(&loaded, &inputs, &device), want);

    // A bf16 file loads into f32 weights and samples close to the f32 result.
    let bf16 = dir.join("bf16.safetensors");
    rewrite_safetensors(&src, &bf16, |k| Some(k.to_string()), true);
    let mut loaded = fresh(&model, &device);
    load_checkpoint(&mut loaded, &bf16, DType::F32).unwrap();
    let got = sample(&loaded, &inputs, &device);
    let max_ref = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    let max_err = got
        .iter()
        .zip(&want)
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        max_err / max_ref < 5e-2,
        "bf16 weights: relative error {}",
        max_err / max_ref
    );
}

#[test]
fn mismatches_list_every_key_with_shapes_and_the_layout() {
    let device = Device::flex();
    let (model, _) = fixture_model(&device);
    let src = pi0_tiny_fixture().join("checkpoint/model.safetensors");
    let dir = temp_dir("mismatch");
    let bad = dir.join("bad.safetensors");
    rewrite_safetensors(
        &src,
        &bad,
        |k| match k {
            k if k.ends_with("state_proj.bias") => None,
            k if k.ends_with("action_out_proj.bias") => Some("model.extra_head.bias".into()),
            k => Some(k.to_string()),
        },
        false,
    );
    let mut target = fresh(&model, &device);
    let err = load_checkpoint(&mut target, &bad, DType::F32).unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(err, ModelError::CheckpointMismatch { .. }),
        "{text}"
    );
    assert!(text.contains("layout lerobot"), "{text}");
    assert!(
        text.contains("missing: model.state_proj.bias [48]"),
        "{text}"
    );
    assert!(
        text.contains("missing: model.action_out_proj.bias [12]"),
        "{text}"
    );
    assert!(
        text.contains("unexpected: model.extra_head.bias [12] F32"),
        "{text}"
    );
    assert!(text.contains("bad.safetensors"), "{text}");

    // A checkpoint of another config: every mis-shaped key is reported.
    let mut other = Pi0Config::tiny().init(&device);
    let text = load_checkpoint(&mut other, &src, DType::F32)
        .unwrap_err()
        .to_string();
    assert!(
        text.contains("wrong shape: model.state_proj.weight: file [48, 16], model [32, 8]"),
        "{text}"
    );
}

#[test]
fn truncated_and_corrupt_files_are_clear_errors() {
    let device = Device::flex();
    let (model, _) = fixture_model(&device);
    let src = pi0_tiny_fixture().join("checkpoint/model.safetensors");
    let bytes = std::fs::read(&src).unwrap();
    let dir = temp_dir("corrupt");
    let cases: [(&str, Vec<u8>, &str); 3] = [
        (
            "truncated.safetensors",
            bytes[..bytes.len() / 2].to_vec(),
            "truncated",
        ),
        ("tiny.safetensors", bytes[..5].to_vec(), "too short"),
        (
            "garbage.safetensors",
            {
                let mut b = 20u64.to_le_bytes().to_vec();
                b.extend_from_slice(b"this is not json!!!!");
                b
            },
            "not JSON",
        ),
    ];
    for (name, data, needle) in cases {
        let path = dir.join(name);
        std::fs::write(&path, data).unwrap();
        let mut target = fresh(&model, &device);
        let err = load_checkpoint(&mut target, &path, DType::F32)
            .unwrap_err()
            .to_string();
        assert!(err.contains(name) && err.contains(needle), "{name}: {err}");
    }
    let missing = load_checkpoint(
        &mut fresh(&model, &device),
        Path::new("/nonexistent/m.safetensors"),
        DType::F32,
    )
    .unwrap_err()
    .to_string();
    assert!(missing.contains("/nonexistent/m.safetensors"), "{missing}");
}

fn full_size_header(dtype_key: &str) -> BTreeMap<String, TensorHeader> {
    let path = pi0_tests::shared_dir().join("fixtures/pi0-full-keys.json");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    json[dtype_key]["keys"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| {
            let shape = v["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_u64().unwrap() as usize)
                .collect();
            let dtype = match v["dtype"].as_str().unwrap() {
                "float32" => "F32",
                "bfloat16" => "BF16",
                other => panic!("dtype {other}"),
            };
            (
                k.clone(),
                TensorHeader {
                    shape,
                    dtype: dtype.into(),
                },
            )
        })
        .collect()
}

#[test]
fn full_size_keys_map_completely_onto_the_full_config() {
    // Built lazily: parameters are never materialised, so this takes no 13 GB.
    let model = Pi0Config::pi0().init(&Device::flex());
    let expected = expected_shapes(&model);
    for dtype in ["float32", "bfloat16"] {
        let header = full_size_header(dtype);
        let plan = key_plan(&header.keys().cloned().collect());
        assert_eq!(plan.layout, CheckpointLayout::LeRobot);
        assert_eq!(plan.ignored.len(), 2, "the two lm_heads are ignored");
        let report = mismatch_report(&header, &plan, &expected);
        assert!(report.is_empty(), "{dtype}:\n{report}");
        assert_eq!(plan.load.len(), expected.len());
    }
    let total: usize = param_infos(&model).iter().map(|p| p.numel()).sum();
    assert_eq!(
        total, 3_238_048_528,
        "parameter count of the reference without lm_heads"
    );
}
