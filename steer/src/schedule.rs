//! The interpolation weight α of TLI and TEI over a rollout.
//!
//! - Per call (the reference code): `α_k = linspace(0, 1, N + 2)[k]` at the k-th inference
//!   call since reset (k = 0, 1, …), and 1 after the end of that grid.
//! - Per step (the paper): `α = i / λ` at environment step i, clipped to [0, 1].
//!
//! TLI adds `(1 − α)(𝒯ᴬ − 𝒯ᴮ) + α(𝒯ᴮ − 𝒯ᴬ) = (1 − 2α)(𝒯ᴬ − 𝒯ᴮ)`: the sign flips at α = ½.

use serde::{Deserialize, Serialize};

/// How α evolves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "schedule", rename_all = "snake_case")]
pub enum Alpha {
    /// `linspace(0, 1, n + 2)[call]`, 1 afterwards.
    PerCall {
        /// N.
        n: usize,
    },
    /// `clip(step / lambda, 0, 1)`.
    PerStep {
        /// λ in environment steps.
        lambda: f64,
    },
    /// A constant α.
    Fixed {
        /// α.
        alpha: f64,
    },
}

impl Alpha {
    /// α at inference call `call` made at environment step `step`.
    pub fn at(&self, call: usize, step: usize) -> f64 {
        match *self {
            Alpha::PerCall { n } => {
                let points = n + 2;
                if call + 1 >= points {
                    1.0
                } else {
                    call as f64 / (points - 1) as f64
                }
            }
            Alpha::PerStep { lambda } => (step as f64 / lambda).clamp(0.0, 1.0),
            Alpha::Fixed { alpha } => alpha,
        }
    }
}

/// TLI's coefficient on `𝒯ᴬ − 𝒯ᴮ`.
pub fn tli_coefficient(alpha: f64) -> f64 {
    1.0 - 2.0 * alpha
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_call_schedule_is_numpy_linspace() {
        for n in [12usize, 24, 30] {
            let a = Alpha::PerCall { n };
            let points = n + 2;
            for k in 0..points {
                let want = k as f64 / (points - 1) as f64;
                assert!((a.at(k, 0) - want).abs() < 1e-15, "N={n} k={k}");
            }
            assert_eq!(a.at(0, 0), 0.0);
            assert_eq!(a.at(points - 1, 0), 1.0);
            assert_eq!(a.at(points + 5, 0), 1.0);
            // The sign of the TLI term flips half-way through the grid.
            let flips: Vec<usize> = (1..points)
                .filter(|&k| {
                    tli_coefficient(a.at(k - 1, 0)) > 0.0 && tli_coefficient(a.at(k, 0)) <= 0.0
                })
                .collect();
            assert_eq!(flips.len(), 1, "N={n}");
            let k = flips[0];
            assert!(a.at(k, 0) >= 0.5 && a.at(k - 1, 0) < 0.5);
        }
        // N = 24: 26 points, step 1/25.
        assert!((Alpha::PerCall { n: 24 }.at(1, 0) - 0.04).abs() < 1e-15);
        assert_eq!(tli_coefficient(0.5), 0.0);
        assert_eq!(tli_coefficient(0.0), 1.0);
        assert_eq!(tli_coefficient(1.0), -1.0);
    }

    #[test]
    fn per_step_schedule_clips() {
        let a = Alpha::PerStep { lambda: 100.0 };
        assert_eq!(a.at(0, 0), 0.0);
        assert_eq!(a.at(3, 50), 0.5);
        assert_eq!(a.at(9, 250), 1.0);
    }
}
