//! Exponential moving average of the trained weights (openpi: `ema ← d·ema + (1 − d)·θ` after
//! every step, started from the initial weights). Only trainable parameters are averaged, so
//! frozen ones stay bit-identical.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::Tensor;
use pi0_model::Pi0;

/// The averaged weights, a detached copy of the model sharing its parameter ids.
#[derive(Debug, Clone)]
pub struct Ema {
    /// Decay `d`.
    pub decay: f64,
    /// The averaged model (no autodiff graph).
    pub model: Pi0,
}

struct Collect {
    out: HashMap<ParamId, Tensor<1>>,
}

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        if t.is_require_grad() {
            let n = t.shape().num_elements();
            self.out.insert(param.id, t.inner().reshape([n]));
        }
    }
}

struct Blend {
    current: HashMap<ParamId, Tensor<1>>,
    decay: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(cur) = self.current.remove(&param.id) else {
            return param;
        };
        param.map(|ema| {
            let cur: Tensor<D> = cur.reshape(ema.shape());
            ema.mul_scalar(self.decay) + cur.mul_scalar(1.0 - self.decay)
        })
    }
}

impl Ema {
    /// Starts the average at `model`'s current weights.
    pub fn new(model: &Pi0, decay: f64) -> Self {
        Self {
            decay,
            model: model.valid(),
        }
    }

    /// One update from the freshly stepped `model`.
    pub fn update(&mut self, model: &Pi0) {
        let mut c = Collect {
            out: HashMap::new(),
        };
        model.visit(&mut c);
        let mut blend = Blend {
            current: c.out,
            decay: self.decay,
        };
        self.model = self.model.clone().map(&mut blend);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn first_weight(m: &Pi0) -> Vec<f32> {
        m.state_proj
            .weight
            .val()
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .unwrap()
    }

    #[test]
    fn ema_follows_its_formula_and_skips_frozen_weights() {
        let device = Device::flex().autodiff();
        let mut model = pi0_model::Pi0Config::tiny().init(&device);
        model.vision = model.vision.set_require_grad(false);
        let mut ema = Ema::new(&model, 0.9);
        let a = first_weight(&model);
        let vision_before = ema.model.vision.post_layernorm.gamma.val().into_data();
        // Move the trainable weights (as an optimiser step would) and the frozen ones too.
        let moved = model.clone().map(&mut AddOne);
        ema.update(&moved);
        let b = first_weight(&moved);
        let got = first_weight(&ema.model);
        for ((g, a), b) in got.iter().zip(&a).zip(&b) {
            let want = a * 0.9f32 + b * (1.0 - 0.9f64) as f32;
            assert!(
                (g - want).abs() <= 1e-7 * want.abs().max(1.0),
                "{g} vs {want}"
            );
        }
        assert_eq!(
            ema.model.vision.post_layernorm.gamma.val().into_data(),
            vision_before
        );
    }

    struct AddOne;
    impl ModuleMapper for AddOne {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            // As an optimiser step returns them: new leaves, still requiring gradients
            // where they did.
            param.map(|t| {
                let trainable = t.is_require_grad();
                let t = (t.detach() + 1.0).detach();
                if trainable { t.require_grad() } else { t }
            })
        }
    }
}
