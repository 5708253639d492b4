//! Reduced precision: bf16 and f16 sampling on the fixture agree with f32 (the bound:
//! relative error ≤ 2e-2), the f32 islands stay f32, and f16's finite mask bias keeps fully
//! masked rows from turning into NaN.

use burn::tensor::{DType, Device};
use pi0_model::checkpoint::load_pretrained;
use pi0_model::parity::read_inputs;
use pi0_model::precision::keeps_f32;
use pi0_model::tensor_io::TensorFile;
use pi0_tests::pi0_tiny_fixture;

fn sample(dtype: DType) -> Vec<f32> {
    let dir = pi0_tiny_fixture();
    let device = Device::flex();
    let (model, _) = load_pretrained(&dir.join("checkpoint"), &device, DType::F32).unwrap();
    let model = model.with_dtype(dtype);
    assert_eq!(model.compute_dtype(), dtype);
    assert_eq!(model.projector.weight.val().dtype(), DType::F32);
    assert_eq!(model.action_out_proj.weight.val().dtype(), DType::F32);
    let file = TensorFile::open(&dir.join("inputs.safetensors")).unwrap();
    let inputs = read_inputs(&file, model.config.num_cameras, &device).unwrap();
    let out = model
        .sample_actions(&inputs.obs, inputs.noise, None)
        .actions;
    out.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

#[test]
fn bf16_and_f16_sampling_agree_with_f32() {
    let reference = sample(DType::F32);
    let scale = reference.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for dtype in [DType::BF16, DType::F16] {
        let got = sample(dtype);
        assert!(
            got.iter().all(|v| v.is_finite()),
            "{dtype:?}: non-finite actions"
        );
        let err = got
            .iter()
            .zip(&reference)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
            / scale;
        eprintln!("{dtype:?}: relative error {err:.2e}");
        assert!(err <= 2e-2, "{dtype:?}: relative error {err}");
        // Not the f32 result in disguise.
        assert!(err > 0.0, "{dtype:?} gave exactly the f32 actions");
    }
}

#[test]
fn f32_islands() {
    for path in [
        "vision.encoder.layers.0.mlp.fc1.weight",
        "projector.weight",
        "vlm.layers.3.input_layernorm.weight",
        "expert.layers.0.post_attention_layernorm.weight",
        "vlm.norm.weight",
        "action_out_proj.bias",
    ] {
        assert!(keeps_f32(path), "{path}");
    }
    for path in [
        "vlm.layers.0.self_attn.q_proj.weight",
        "vlm.embed_tokens.weight",
        "expert.layers.1.mlp.down_proj.weight",
        "state_proj.weight",
        "action_in_proj.weight",
    ] {
        assert!(!keeps_f32(path), "{path}");
    }
}
