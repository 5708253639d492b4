//! The tanh-approximated GELU of Gemma and SigLIP (`gelu_pytorch_tanh`).

use burn::tensor::Tensor;
use burn::tensor::activation::sigmoid;

/// `0.5·x·(1 + tanh(√(2/π)·(x + 0.044715·x³)))`, evaluated as the identical
/// `x·σ(2√(2/π)·x·(1 + 0.044715·x²))`: five element-wise passes and one sigmoid instead of
/// a tanh and a cube, about three times faster on the CPU backend.
pub fn gelu_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    const TWO_SQRT_2_OVER_PI: f64 = 1.595_769_121_605_730_8;
    let inner = x
        .clone()
        .square()
        .mul_scalar(0.044_715 * TWO_SQRT_2_OVER_PI)
        .add_scalar(TWO_SQRT_2_OVER_PI)
        * x.clone();
    sigmoid(inner) * x
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn matches_the_tanh_formula() {
        let device = Device::flex();
        let xs = [-6.0f32, -2.5, -1.0, -0.1, 0.0, 0.3, 1.0, 2.0, 7.5];
        let got: Vec<f32> = gelu_tanh(Tensor::<1>::from_floats(xs, &device))
            .into_data()
            .try_into_vec()
            .unwrap();
        for (x, g) in xs.iter().zip(got) {
            let x = *x as f64;
            let want = 0.5
                * x
                * (1.0 + ((2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x.powi(3))).tanh());
            assert!(
                (g as f64 - want).abs() < 1e-6 * (1.0 + want.abs()),
                "x={x}: {g} vs {want}"
            );
        }
    }
}
