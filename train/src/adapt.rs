//! What trains: freezing switches and LoRA, applied to a built model before the optimiser sees
//! it. Frozen parameters get no gradient, so AdamW (weight decay included) never touches them.

use burn::module::{Lora, LoraAdapter, Module, Param, Reparameterizer};
use burn::tensor::Tensor;
use pi0_model::Pi0;

use crate::recipe::{FreezeSection, LoraSection};

/// LoRA with one rank for the VLM's Gemma layers and another for the expert's; every other
/// parameter (and every non-matrix in those layers) is frozen. Built on Burn's [`Lora`].
struct TwoRankLora {
    vlm: Lora,
    expert: Lora,
}

impl Reparameterizer for TwoRankLora {
    type Reparam = LoraAdapter;

    fn reparameterize<const D: usize>(
        &mut self,
        path: &str,
        param: Param<Tensor<D>>,
    ) -> (Param<Tensor<D>>, Option<LoraAdapter>) {
        if path.starts_with("vlm.layers.") {
            self.vlm.reparameterize(path, param)
        } else if path.starts_with("expert.layers.") {
            self.expert.reparameterize(path, param)
        } else {
            (param.set_require_grad(false), None)
        }
    }
}

/// Freezes the parts `freeze` names.
pub fn apply_freeze(mut model: Pi0, freeze: &FreezeSection) -> Pi0 {
    if freeze.vision || freeze.vlm {
        model.vision = model.vision.set_require_grad(false);
    }
    if freeze.vlm {
        model.projector = model.projector.set_require_grad(false);
        model.vlm = model.vlm.set_require_grad(false);
    }
    model
}

/// Attaches LoRA adapters to every linear weight of both Gemma stacks and freezes the rest.
pub fn apply_lora(model: Pi0, lora: &LoraSection) -> Pi0 {
    model.apply_reparameterization(TwoRankLora {
        vlm: Lora::new(lora.vlm_rank, lora.vlm_alpha),
        expert: Lora::new(lora.expert_rank, lora.expert_alpha),
    })
}

/// Trainable and total parameter counts.
pub fn count_trainable(model: &Pi0) -> (usize, usize) {
    struct Count(usize, usize);
    impl burn::module::ModuleVisitor for Count {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let n = param.lazy_shape().num_elements();
            self.1 += n;
            if param.val().is_require_grad() {
                self.0 += n;
            }
        }
    }
    let mut c = Count(0, 0);
    model.visit(&mut c);
    (c.0, c.1)
}
