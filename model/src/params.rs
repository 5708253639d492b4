//! Walks a module's parameters with their dotted paths and owning module type, without
//! materialising lazily initialised weights.

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Gradients, Tensor};

/// One parameter as the visitor saw it.
#[derive(Debug, Clone)]
pub struct ParamInfo {
    /// Dotted Burn path, e.g. `vlm.layers.0.self_attn.q_proj.weight`.
    pub path: String,
    /// The struct that owns the field, e.g. `Linear`.
    pub owner: String,
    /// Shape in Burn's storage layout.
    pub shape: Vec<usize>,
}

impl ParamInfo {
    /// Shape and last path segment as a PyTorch checkpoint stores this parameter: Linear
    /// weights transposed, LayerNorm `gamma`/`beta` named `weight`/`bias`.
    pub fn torch_form(&self) -> (String, Vec<usize>) {
        let (parent, name) = self.path.rsplit_once('.').unwrap_or(("", &self.path));
        let join = |n: &str| {
            if parent.is_empty() {
                n.to_string()
            } else {
                format!("{parent}.{n}")
            }
        };
        if self.is_linear_weight() {
            return (self.path.clone(), vec![self.shape[1], self.shape[0]]);
        }
        match (self.owner.as_str(), name) {
            ("LayerNorm", "gamma") => (join("weight"), self.shape.clone()),
            ("LayerNorm", "beta") => (join("bias"), self.shape.clone()),
            _ => (self.path.clone(), self.shape.clone()),
        }
    }

    /// Whether this is a `Linear` weight, stored transposed relative to PyTorch.
    pub fn is_linear_weight(&self) -> bool {
        self.owner == "Linear" && self.path.ends_with(".weight") && self.shape.len() == 2
    }

    /// Number of scalars.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

#[derive(Default)]
struct PathTracker {
    names: Vec<String>,
    owners: Vec<String>,
}

impl PathTracker {
    fn enter(&mut self, name: &str, container: &str) {
        self.names.push(name.to_string());
        self.owners.push(container.to_string());
    }
    fn exit(&mut self) {
        self.names.pop();
        self.owners.pop();
    }
    fn path(&self) -> String {
        self.names.join(".")
    }
    fn owner(&self) -> String {
        let last = self.owners.last().map(String::as_str).unwrap_or("");
        last.strip_prefix("Struct:").unwrap_or(last).to_string()
    }
}

struct InfoVisitor {
    tracker: PathTracker,
    out: Vec<ParamInfo>,
}

impl ModuleVisitor for InfoVisitor {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.tracker.enter(name, container_type);
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.tracker.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.out.push(ParamInfo {
            path: self.tracker.path(),
            owner: self.tracker.owner(),
            shape: param.lazy_shape().to_vec(),
        });
    }
}

/// Every float parameter of `module`, in visiting order, with shapes read lazily.
pub fn param_infos<M: Module>(module: &M) -> Vec<ParamInfo> {
    let mut v = InfoVisitor {
        tracker: PathTracker::default(),
        out: Vec::new(),
    };
    module.visit(&mut v);
    v.out
}

/// FNV-1a 64 of `bytes`: a short stable hash for parameter paths and config texts.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A tensor copied to the host: shape and row-major values.
#[derive(Debug, Clone)]
pub struct HostValues {
    /// Shape.
    pub shape: Vec<usize>,
    /// Values.
    pub values: Vec<f32>,
}

struct GradVisitor<'a> {
    tracker: PathTracker,
    grads: &'a Gradients,
    out: Vec<(ParamInfo, Option<HostValues>)>,
}

impl ModuleVisitor for GradVisitor<'_> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.tracker.enter(name, container_type);
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.tracker.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let value = param.val();
        let info = ParamInfo {
            path: self.tracker.path(),
            owner: self.tracker.owner(),
            shape: value.dims().to_vec(),
        };
        let (_, torch_shape) = info.torch_form();
        let transposed = info.is_linear_weight();
        let grad = value.grad(self.grads).map(|g| {
            // Linear weights go back to torch's [out, in] (square ones included).
            let g = if transposed { g.swap_dims(0, 1) } else { g };
            HostValues {
                shape: torch_shape,
                values: g
                    .into_data()
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .expect("converted to f32"),
            }
        });
        self.out.push((info, grad));
    }
}

/// The gradient of every float parameter in PyTorch layout (Linear weights `[out, in]`), or
/// `None` for parameters the loss does not reach.
pub fn param_grads<M: Module>(
    module: &M,
    grads: &Gradients,
) -> Vec<(ParamInfo, Option<HostValues>)> {
    let mut v = GradVisitor {
        tracker: PathTracker::default(),
        grads,
        out: Vec::new(),
    };
    module.visit(&mut v);
    v.out
}
