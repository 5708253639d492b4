//! The training path against LeRobot's reference: one step's gradients, computed the way
//! `pi0 train` computes them (Burn's `GradientsParams`, stable ids, global norm), equal the
//! fixture's `grads.safetensors`.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{DType, Device, Tensor};
use pi0_model::checkpoint::load_checkpoint_config;
use pi0_model::params::param_infos;
use pi0_model::parity::read_inputs;
use pi0_model::tensor_io::TensorFile;
use pi0_tests::pi0_tiny_fixture;

/// Our gradient of every parameter, in torch layout, keyed by the checkpoint's file key.
fn torch_grads(
    model: &pi0_model::Pi0,
    grads: &GradientsParams,
    layout: pi0_model::checkpoint::CheckpointLayout,
) -> BTreeMap<String, Vec<f32>> {
    struct V<'a>(&'a GradientsParams, Vec<Option<Vec<f32>>>);
    impl ModuleVisitor for V<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.1.push(self.0.get::<D>(p.id).map(|g| {
                let g = if D == 2 { g.swap_dims(0, 1) } else { g };
                g.into_data()
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .unwrap()
            }));
        }
    }
    let mut v = V(grads, Vec::new());
    model.visit(&mut v);
    let mut out = BTreeMap::new();
    for (info, g) in param_infos(model).into_iter().zip(v.1) {
        let (torch_path, _) = info.torch_form();
        if let Some(mut g) = g {
            if !info.is_linear_weight() && info.shape.len() == 2 {
                // Not a Linear weight (an embedding): undo the transpose above.
                let (r, c) = (info.shape[0], info.shape[1]);
                let t: Vec<f32> = (0..r * c).map(|i| g[(i % c) * r + i / c]).collect();
                g = t;
            }
            out.insert(layout.file_key(&torch_path), g);
        }
    }
    out
}

#[test]
fn training_step_gradients_equal_the_reference() {
    let dir = pi0_tiny_fixture();
    let ckpt = dir.join("checkpoint");
    let (config, _) = load_checkpoint_config(&ckpt).unwrap();
    let device = Device::flex().autodiff();
    let mut model = config.init(&device);
    let layout = pi0_model::checkpoint::load_checkpoint(
        &mut model,
        &ckpt.join("model.safetensors"),
        DType::F32,
    )
    .unwrap();
    let model = pi0_train::param_ids::with_stable_ids(model);
    let inputs = read_inputs(
        &TensorFile::open(&dir.join("inputs.safetensors")).unwrap(),
        config.num_cameras,
        &device,
    )
    .unwrap();
    let (loss, grads) = pi0_train::trainer::gradients(
        &model,
        &inputs.obs,
        inputs.actions,
        inputs.noise,
        &inputs.time,
    );
    assert!(loss.is_finite());
    let ours = torch_grads(&model, &grads, layout);
    let reference = TensorFile::open(&dir.join("grads.safetensors")).unwrap();
    let names = reference.names();
    let scale = names
        .iter()
        .flat_map(|n| reference.host(n).unwrap().values)
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let mut compared = 0;
    let mut ref_sq = 0.0f64;
    for name in &names {
        let want = reference.host(name).unwrap().values;
        ref_sq += want.iter().map(|v| v * v).sum::<f64>();
        let got = ours
            .get(name)
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        assert_eq!(got.len(), want.len(), "{name}");
        let (mut num, mut den, mut max_abs) = (0.0f64, 0.0f64, 0.0f64);
        for (g, w) in got.iter().zip(&want) {
            num += (*g as f64 - w).powi(2);
            den += w * w;
            max_abs = max_abs.max((*g as f64 - w).abs());
        }
        // As in `pi0 parity`: relative error, with an absolute floor at the scale of the whole
        // gradient for tensors that are zero in exact arithmetic (SigLIP's key biases).
        let rel = num.sqrt() / den.sqrt();
        assert!(
            rel < 1e-4 || max_abs <= 1e-4 * scale,
            "{name}: relative error {rel}, max abs {max_abs}"
        );
        compared += 1;
    }
    assert!(compared >= 90, "only {compared} gradients compared");
    // The global norm the clipping uses is the reference gradient's norm.
    let norm = pi0_train::clip::global_norm(&model, &grads) as f64;
    let want = ref_sq.sqrt();
    assert!(
        (norm - want).abs() / want < 1e-4,
        "global norm {norm} vs {want}"
    );
}
