//! Reading and writing named tensors in safetensors files (fixtures, observations, outputs).

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use safetensors::{Dtype, SafeTensors};

use crate::error::ModelError;

/// A safetensors file held in memory, read tensor by tensor with clear errors.
pub struct TensorFile {
    path: std::path::PathBuf,
    bytes: Vec<u8>,
}

/// One tensor's values as f64 plus its shape: enough for comparisons and conversions.
#[derive(Debug, Clone)]
pub struct HostTensor {
    /// Shape.
    pub shape: Vec<usize>,
    /// Values in row-major order.
    pub values: Vec<f64>,
}

impl TensorFile {
    /// Reads a file; a truncated or corrupt one is an error naming it.
    pub fn open(path: &Path) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|e| ModelError::io(path, e))?;
        SafeTensors::deserialize(&bytes).map_err(|e| ModelError::Safetensors {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
        })
    }

    fn view(&self) -> SafeTensors<'_> {
        SafeTensors::deserialize(&self.bytes).expect("validated when opened")
    }

    /// Tensor names in the file.
    pub fn names(&self) -> Vec<String> {
        let mut names: Vec<String> = self.view().names().into_iter().map(String::from).collect();
        names.sort();
        names
    }

    /// Whether the file holds `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.view().tensor(name).is_ok()
    }

    /// A tensor's values as f64, whatever its stored dtype (F32, F64, BF16, F16, U8, BOOL, I32, I64).
    pub fn host(&self, name: &str) -> Result<HostTensor, ModelError> {
        let view = self.view();
        let t = view.tensor(name).map_err(|_| {
            ModelError::Input(format!("{}: no tensor named `{name}`", self.path.display()))
        })?;
        let data = t.data();
        let values: Vec<f64> = match t.dtype() {
            Dtype::F32 => data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            Dtype::F64 => data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            Dtype::BF16 => data
                .chunks_exact(2)
                .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f64())
                .collect(),
            Dtype::F16 => data
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f64())
                .collect(),
            Dtype::U8 | Dtype::BOOL => data.iter().map(|b| *b as f64).collect(),
            Dtype::I32 => data
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            Dtype::I64 => data
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            other => {
                return Err(ModelError::Input(format!(
                    "{}: tensor `{name}` has unsupported dtype {other:?}",
                    self.path.display()
                )));
            }
        };
        Ok(HostTensor {
            shape: t.shape().to_vec(),
            values,
        })
    }

    /// A float tensor of rank `D` on `device`; the rank must match.
    pub fn float<const D: usize>(
        &self,
        name: &str,
        device: &Device,
    ) -> Result<Tensor<D>, ModelError> {
        let h = self.host(name)?;
        self.check_rank::<D>(name, &h)?;
        let values: Vec<f32> = h.values.iter().map(|v| *v as f32).collect();
        Ok(Tensor::from_data(TensorData::new(values, h.shape), device))
    }

    /// An integer tensor of rank `D`.
    pub fn int<const D: usize>(
        &self,
        name: &str,
        device: &Device,
    ) -> Result<Tensor<D, Int>, ModelError> {
        let h = self.host(name)?;
        self.check_rank::<D>(name, &h)?;
        let values: Vec<i64> = h.values.iter().map(|v| *v as i64).collect();
        Ok(Tensor::from_data(TensorData::new(values, h.shape), device))
    }

    /// A boolean tensor of rank `D` (stored as uint8 0/1 or bool).
    pub fn bool<const D: usize>(
        &self,
        name: &str,
        device: &Device,
    ) -> Result<Tensor<D, Bool>, ModelError> {
        let h = self.host(name)?;
        self.check_rank::<D>(name, &h)?;
        let values: Vec<bool> = h.values.iter().map(|v| *v != 0.0).collect();
        Ok(Tensor::from_data(TensorData::new(values, h.shape), device))
    }

    fn check_rank<const D: usize>(&self, name: &str, h: &HostTensor) -> Result<(), ModelError> {
        if h.shape.len() != D {
            return Err(ModelError::Input(format!(
                "{}: tensor `{name}` has shape {:?}, expected rank {D}",
                self.path.display(),
                h.shape
            )));
        }
        Ok(())
    }
}

/// Writes f32 tensors to a safetensors file atomically.
pub fn write_f32_tensors(
    path: &Path,
    tensors: &BTreeMap<String, (Vec<usize>, Vec<f32>)>,
) -> Result<(), ModelError> {
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(name, (shape, values))| {
            let bytes: &[u8] = bytemuck::cast_slice(values);
            let view = safetensors::tensor::TensorView::new(Dtype::F32, shape.clone(), bytes)
                .expect("shape and data length agree");
            (name.clone(), view)
        })
        .collect();
    let bytes = safetensors::serialize(views, None).map_err(|e| ModelError::Safetensors {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    crate::checkpoint::write_atomic(path, &bytes)
}

/// Reads a tensor's values to the host as f32.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("converted to f32")
}
