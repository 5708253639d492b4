//! Bad inputs to the model are clear errors, and hooks behave as steering needs them to.

use burn::tensor::{Device, Tensor};
use pi0_model::hooks::{LayerHook, RecordHook, Stream};
use pi0_model::tensor_io::{TensorFile, to_vec};
use pi0_model::{Observation, Pi0};

fn model_and_obs(device: &Device) -> (Pi0, Observation, Tensor<3>) {
    let dir = pi0_tests::pi0_tiny_fixture();
    let (model, _) =
        pi0_model::load_pretrained(&dir.join("checkpoint"), device, burn::tensor::DType::F32)
            .unwrap();
    let inputs = TensorFile::open(&dir.join("inputs.safetensors")).unwrap();
    let i = pi0_model::parity::read_inputs(&inputs, model.config.num_cameras, device).unwrap();
    (model, i.obs, i.noise)
}

#[test]
fn wrong_shapes_and_nan_are_named() {
    let device = Device::flex();
    let (model, obs, _) = model_and_obs(&device);
    model.check_observation(&obs).unwrap();

    let mut bad = obs.clone();
    bad.images[1] = Tensor::zeros([2, 3, 16, 16], &device);
    let e = model.check_observation(&bad).unwrap_err().to_string();
    assert!(e.contains("image 1") && e.contains("[2, 3, 32, 32]"), "{e}");

    let mut bad = obs.clone();
    bad.state = bad.state.clone().slice([0..2, 0..8]);
    let e = model.check_observation(&bad).unwrap_err().to_string();
    assert!(e.contains("state shape [2, 8]"), "{e}");

    let mut bad = obs.clone();
    bad.state = bad
        .state
        .clone()
        .mask_fill(bad.state.clone().greater_elem(-1e9), f32::NAN);
    let e = model.check_observation(&bad).unwrap_err().to_string();
    assert!(e.contains("NaN"), "{e}");

    let mut bad = obs;
    bad.images.pop();
    let e = model.check_observation(&bad).unwrap_err().to_string();
    assert!(e.contains("expected 2 cameras"), "{e}");
}

/// Adds a constant to the prefix stream at one layer.
struct AddAt {
    layer: usize,
    value: f32,
}

impl LayerHook for AddAt {
    fn layer_input(&mut self, stream: Stream, layer: usize, hidden: Tensor<3>) -> Tensor<3> {
        if stream == Stream::Prefix && layer == self.layer {
            hidden + self.value
        } else {
            hidden
        }
    }
}

#[test]
fn a_zero_hook_changes_nothing_and_an_injection_changes_only_later_layers() {
    let device = Device::flex();
    let (model, obs, noise) = model_and_obs(&device);
    let plain = to_vec(model.sample_actions(&obs, noise.clone(), None).actions);
    let mut zero = AddAt {
        layer: 1,
        value: 0.0,
    };
    assert_eq!(
        to_vec(
            model
                .sample_actions(&obs, noise.clone(), Some(&mut zero))
                .actions
        ),
        plain
    );

    let (base_kv, _) = model.prefill(&obs, None);
    let (steered_kv, _) = model.prefill(
        &obs,
        Some(&mut AddAt {
            layer: 1,
            value: 0.5,
        }),
    );
    for (l, (a, b)) in base_kv.iter().zip(&steered_kv).enumerate() {
        let same = to_vec(a.k.clone()) == to_vec(b.k.clone())
            && to_vec(a.v.clone()) == to_vec(b.v.clone());
        assert_eq!(same, l < 1, "layer {l}");
    }
    let steered = to_vec(
        model
            .sample_actions(
                &obs,
                noise,
                Some(&mut AddAt {
                    layer: 1,
                    value: 0.5,
                }),
            )
            .actions,
    );
    assert_ne!(steered, plain);
}

#[test]
fn record_hook_sees_every_layer_of_both_streams() {
    let device = Device::flex();
    let (model, obs, noise) = model_and_obs(&device);
    let mut rec = RecordHook::default();
    model.sample_actions(&obs, noise, Some(&mut rec));
    let depth = model.config.vlm.depth;
    assert_eq!(rec.prefix.len(), depth + 1);
    assert_eq!(
        rec.suffix.len(),
        model.config.num_inference_steps * (depth + 1)
    );
    assert_eq!(rec.prefix[0].dims(), [2, 44, 96]);
}
