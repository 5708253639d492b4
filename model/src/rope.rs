//! Rotary position embedding as Gemma applies it: the two *halves* of each head are rotated
//! (`rotate_half`), at a position given per token.
//!
//! `burn::nn::RotaryEncoding` rotates interleaved pairs from one scalar offset, which is not
//! what the π0 checkpoints were trained with.

use burn::tensor::{DType, Int, Tensor, TensorData};

/// Cos and sin tables for one batch of positions, shaped `[B, 1, L, head_dim]` so they
/// broadcast over heads.
#[derive(Debug, Clone)]
pub struct RopeTables {
    cos: Tensor<4>,
    sin: Tensor<4>,
}

impl RopeTables {
    /// Builds the tables for `positions [B, L]`: `angle = pos · theta^(-2i/head_dim)`,
    /// duplicated over the two halves.
    pub fn new(positions: &Tensor<2, Int>, head_dim: usize, theta: f64) -> Self {
        let device = positions.device();
        let [b, l] = positions.dims();
        let half = head_dim / 2;
        let inv_freq: Vec<f32> = (0..half)
            .map(|i| (1.0 / theta.powf((2 * i) as f64 / head_dim as f64)) as f32)
            .collect();
        let inv_freq = Tensor::<1>::from_data(TensorData::new(inv_freq, [half]), &device);
        let pos = positions
            .clone()
            .float()
            .cast(DType::F32)
            .reshape([b, l, 1]);
        let freqs = pos * inv_freq.reshape([1, 1, half]);
        let emb = Tensor::cat(vec![freqs.clone(), freqs], 2).reshape([b, 1, l, head_dim]);
        Self {
            cos: emb.clone().cos(),
            sin: emb.sin(),
        }
    }

    /// Rotates `x [B, H, L, head_dim]`; computed in f32 and cast back to the input dtype.
    pub fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        let dtype = x.dtype();
        let x = x.cast(DType::F32);
        let [b, h, l, d] = x.dims();
        let half = d / 2;
        let x1 = x.clone().slice([0..b, 0..h, 0..l, 0..half]);
        let x2 = x.clone().slice([0..b, 0..h, 0..l, half..d]);
        let rotated = Tensor::cat(vec![x2.neg(), x1], 3);
        (x * self.cos.clone() + rotated * self.sin.clone()).cast(dtype)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn rotates_halves_at_each_tokens_position() {
        let device = Device::flex();
        // One head of width 4: halves (x0, x1) and (x2, x3) pair as (x0, x2) and (x1, x3).
        let positions = Tensor::<2, Int>::from_ints([[0, 3]], &device);
        let rope = RopeTables::new(&positions, 4, 10_000.0);
        let x = Tensor::<4>::from_floats([[[[1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 4.0]]]], &device);
        let y: Vec<f32> = rope.apply(x).into_data().try_into_vec().unwrap();
        // Position 0 is the identity.
        assert_eq!(&y[..4], &[1.0, 2.0, 3.0, 4.0]);
        // Position 3: frequencies 1 and 1/100.
        let (a0, a1) = (3.0f64, 3.0f64 / 100.0);
        let want = [
            1.0 * a0.cos() - 3.0 * a0.sin(),
            2.0 * a1.cos() - 4.0 * a1.sin(),
            3.0 * a0.cos() + 1.0 * a0.sin(),
            4.0 * a1.cos() + 2.0 * a1.sin(),
        ];
        for (got, want) in y[4..].iter().zip(want) {
            assert!((*got as f64 - want).abs() < 1e-5, "{y:?}");
        }
    }
}
