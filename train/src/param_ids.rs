//! Stable parameter ids. Burn draws a fresh random id for every parameter of a new module, and
//! its optimiser state is keyed by those ids; giving each parameter an id derived from its path
//! makes a rebuilt model line up with a saved optimiser state, so runs resume exactly.

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::tensor::Tensor;

/// FNV-1a 64 of the dotted parameter path.
pub fn path_id(path: &str) -> ParamId {
    ParamId::from(pi0_model::params::fnv1a64(path.as_bytes()))
}

struct StableIds {
    path: Vec<String>,
}

impl ModuleMapper for StableIds {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (_, value, mapper) = param.consume();
        Param::from_mapped_value(path_id(&self.path.join(".")), value, mapper)
    }
}

/// Re-identifies every float parameter (LoRA factors included) by its module path.
pub fn with_stable_ids<M: Module>(module: M) -> M {
    module.map(&mut StableIds { path: Vec::new() })
}
