//! Reduced precision for inference on GPU backends: the Gemma stacks, embeddings and the
//! state/action input heads in bf16 (or f16), with the references' f32 islands kept: the whole
//! SigLIP tower and the projector (LeRobot keeps them in f32), every RMSNorm weight (norms are
//! computed in f32 anyway, see [`crate::norm`]), and the action output head (the velocity is
//! computed in f32). RoPE is computed in f32 ([`crate::rope`]).

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{DType, Tensor};

use crate::pi0::Pi0;

/// Whether the parameter at `path` stays in f32 under reduced precision.
pub fn keeps_f32(path: &str) -> bool {
    path.starts_with("vision.")
        || path.starts_with("projector.")
        || path.starts_with("action_out_proj.")
        || path.contains("layernorm.")
        || path.ends_with(".norm.weight")
}

struct Cast {
    path: Vec<String>,
    dtype: DType,
}

impl ModuleMapper for Cast {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let dtype = if keeps_f32(&self.path.join(".")) {
            DType::F32
        } else {
            self.dtype
        };
        if param.val().dtype() == dtype {
            param
        } else {
            param.map(|t| t.cast(dtype))
        }
    }
}

impl Pi0 {
    /// The model with its weights in `dtype` (`F32`, `BF16` or `F16`) except the f32 islands
    /// (see the module docs). `F32` makes every weight f32 again.
    pub fn with_dtype(self, dtype: DType) -> Pi0 {
        self.map(&mut Cast {
            path: Vec::new(),
            dtype,
        })
    }

    /// The dtype of the Gemma stacks (the compute dtype of the prefix and suffix streams).
    pub fn compute_dtype(&self) -> DType {
        self.state_proj.weight.val().dtype()
    }
}
