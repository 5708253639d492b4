//! Global-norm gradient clipping (optax `clip_by_global_norm`, what openpi uses). Burn's own
//! `GradientClipping::Norm` clips each parameter tensor separately, which is not the same.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    sum: Option<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.square().sum();
            self.sum = Some(match self.sum.take() {
                Some(acc) => acc + s,
                None => s,
            });
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f32,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, g.mul_scalar(self.factor));
        }
    }
}

/// `‖g‖₂` over every gradient of `module`'s parameters (one device sync).
pub fn global_norm<M: Module>(module: &M, grads: &GradientsParams) -> f32 {
    let mut v = SquaredNorm { grads, sum: None };
    module.visit(&mut v);
    v.sum.map(|s| s.into_scalar::<f32>().sqrt()).unwrap_or(0.0)
}

/// Multiplies every gradient by `factor`.
pub fn scale_grads<M: Module>(module: &M, grads: &mut GradientsParams, factor: f32) {
    module.visit(&mut Scale { grads, factor });
}

/// Scales the gradients so that their global norm is at most `max_norm` (unchanged when it
/// already is) and returns the norm before clipping.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f32) -> f32 {
    let norm = global_norm(module, grads);
    if norm.is_finite() && norm > max_norm {
        scale_grads(module, grads, max_norm / norm);
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::LinearConfig;
    use burn::tensor::Device;

    #[test]
    fn global_norm_over_all_tensors_and_clipping() {
        let device = Device::flex().autodiff();
        let layer = LinearConfig::new(3, 2).init(&device);
        let x = Tensor::<2>::from_floats([[1.0, 2.0, 3.0]], &device);
        // d(sum(y·c))/dW = xᵀc, d/db = c.
        let c = Tensor::<2>::from_floats([[3.0, 4.0]], &device);
        let grads = (layer.forward(x) * c).sum().backward();
        let mut grads = GradientsParams::from_grads(grads, &layer);
        let want = ((1.0f32 + 4.0 + 9.0) * 25.0 + 25.0).sqrt();
        assert!((global_norm(&layer, &grads) - want).abs() < 1e-4);
        let before = clip_global_norm(&layer, &mut grads, 1.0);
        assert!((before - want).abs() < 1e-4);
        assert!((global_norm(&layer, &grads) - 1.0).abs() < 1e-5);
        // The direction is kept: the bias gradient is still (3, 4)/‖g‖.
        let b: Vec<f32> = grads
            .get::<1>(layer.bias.as_ref().unwrap().id)
            .unwrap()
            .into_data()
            .try_into_vec()
            .unwrap();
        assert!((b[0] - 3.0 / want).abs() < 1e-6 && (b[1] - 4.0 / want).abs() < 1e-6);
        // Below the threshold nothing changes.
        let n = clip_global_norm(&layer, &mut grads, 10.0);
        assert!((n - 1.0).abs() < 1e-5 && (global_norm(&layer, &grads) - 1.0).abs() < 1e-5);
    }
}
