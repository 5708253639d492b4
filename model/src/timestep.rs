//! The sinusoidal embedding of the flow-matching time and the training-time distribution.
//!
//! Convention (openpi, LeRobot): t = 1 is pure noise, t = 0 is data.

use burn::tensor::{Device, Tensor, TensorData};

/// `[sin(2π t / p), cos(2π t / p)]` with `p = min · (max/min)^linspace(0, 1, dim/2)`,
/// computed in f64 on the host (as the references do) and returned as f32 `[B, dim]`.
pub fn time_embedding(
    t: &[f32],
    dim: usize,
    min_period: f64,
    max_period: f64,
    device: &Device,
) -> Tensor<2> {
    let half = dim / 2;
    let mut out = Vec::with_capacity(t.len() * dim);
    for &ti in t {
        let mut sin = Vec::with_capacity(half);
        let mut cos = Vec::with_capacity(half);
        for i in 0..half {
            let frac = if half > 1 {
                i as f64 / (half - 1) as f64
            } else {
                0.0
            };
            let period = min_period * (max_period / min_period).powf(frac);
            let angle = 2.0 * std::f64::consts::PI / period * ti as f64;
            sin.push(angle.sin() as f32);
            cos.push(angle.cos() as f32);
        }
        out.extend(sin);
        out.extend(cos);
    }
    Tensor::from_data(TensorData::new(out, [t.len(), dim]), device)
}

/// Samples training times `Beta(alpha, beta) · scale + offset` in f64 and returns them as f32.
///
/// Uses the `X / (X + Y)` construction with gamma variates, so that NaN (as a bf16 Beta can
/// give) never occurs.
pub fn sample_flow_times(
    n: usize,
    alpha: f64,
    beta: f64,
    scale: f64,
    offset: f64,
    rng: &mut impl rand::Rng,
) -> Vec<f32> {
    use rand_distr::{Beta, Distribution};
    let dist = Beta::new(alpha, beta).expect("Beta parameters must be positive");
    (0..n)
        .map(|_| (dist.sample(rng) * scale + offset) as f32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn embedding_at_zero_is_sin0_cos1() {
        let e: Vec<f32> = time_embedding(&[0.0], 8, 4e-3, 4.0, &Device::flex())
            .into_data()
            .try_into_vec()
            .unwrap();
        assert_eq!(e, [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn flow_times_stay_in_range_with_beta_mean() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let t = sample_flow_times(20_000, 1.5, 1.0, 0.999, 0.001, &mut rng);
        assert!(t.iter().all(|x| (0.001..=1.0).contains(x)));
        let mean = t.iter().map(|x| *x as f64).sum::<f64>() / t.len() as f64;
        // E[Beta(1.5, 1)] = 0.6
        assert!((mean - (0.6 * 0.999 + 0.001)).abs() < 0.01, "{mean}");
    }
}
