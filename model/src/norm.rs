//! Gemma's RMSNorm: `x · rsqrt(mean(x²) + eps) · (1 + w)`, computed in f32.
//!
//! It differs from `burn::nn::RmsNorm`, which scales by `w` itself; checkpoints store the
//! zero-centred `w` (openpi `gemma.py`, Hugging Face `GemmaRMSNorm`).

use burn::module::{Initializer, Module, Param};
use burn::tensor::{DType, Device, Tensor};

/// RMSNorm with the `(1 + w)` scale of Gemma.
#[derive(Module, Debug)]
pub struct GemmaRmsNorm {
    /// Zero-centred scale `[width]`; the effective gain is `1 + weight`.
    pub weight: Param<Tensor<1>>,
    /// Added to the mean square before the square root.
    pub eps: f64,
}

impl GemmaRmsNorm {
    /// A norm of `width` with `w = 0` (gain 1).
    pub fn new(width: usize, eps: f64, device: &Device) -> Self {
        Self {
            weight: Initializer::Zeros.init([width], device),
            eps,
        }
    }

    /// Normalises over the last axis. The arithmetic runs in f32 whatever the input dtype,
    /// and the result is cast back to it.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let dtype = x.dtype();
        let x = x.cast(DType::F32);
        let ms = x.clone().square().mean_dim(D - 1);
        let normed = x * (ms + self.eps).sqrt().recip();
        let gain = self.weight.val().cast(DType::F32) + 1.0;
        (normed * gain.unsqueeze()).cast(dtype)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_formula() {
        let device = Device::flex();
        let mut norm = GemmaRmsNorm::new(4, 1e-6, &device);
        norm.weight = Param::from_tensor(Tensor::from_floats([0.0, 0.5, -1.0, 2.0], &device));
        let x = Tensor::<2>::from_floats([[1.0, 2.0, 3.0, 4.0]], &device);
        let y: Vec<f32> = norm.forward(x).into_data().try_into_vec().unwrap();
        let rms = ((1.0f64 + 4.0 + 9.0 + 16.0) / 4.0 + 1e-6).sqrt();
        let want = [1.0 / rms, 2.0 * 1.5 / rms, 0.0, 4.0 * 3.0 / rms];
        for (a, b) in y.iter().zip(want) {
            assert!((*a as f64 - b).abs() < 1e-6, "{y:?}");
        }
    }
}
