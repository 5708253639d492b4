//! A synthetic dataset in the LIBERO feature layout whose action chunks are an exact function
//! of the state and the task: something to train on with nothing downloaded, learnable in
//! minutes on a CPU, so smoke runs and tests can check that a model actually learns.
//!
//! Dynamics per episode: a random start state `s₀ ∈ [−1, 1]⁸`; for task gain `k`,
//! `aₜ[i] = k·sₜ[i]` (i < 6), `aₜ[6] = sign(k)` (gripper); `sₜ₊₁[i] = sₜ[i] + 0.05·aₜ[i]`
//! (i < 6), dims 6–7 constant. So every future action of a chunk is determined by the
//! current state and the prompt, and the prompt is needed to tell the two tasks apart.
//! The agent-view image shows a bright square whose position follows `s[0], s[1]`; the wrist
//! image is flat grey with a task-coloured corner.

use std::io::Cursor;

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

use crate::writer::{DatasetSpec, NewEpisode, NewFrame};

/// The two tasks and their gains.
pub const TASKS: [(&str, f32); 2] = [("push the block away", 0.5), ("pull the block back", -0.5)];

/// Size and seed of a synthetic dataset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyntheticSpec {
    /// Number of episodes (tasks alternate).
    pub episodes: usize,
    /// Frames per episode.
    pub frames: usize,
    /// Image side in pixels.
    pub image_side: usize,
    /// Seed of the start states.
    pub seed: u64,
}

impl Default for SyntheticSpec {
    fn default() -> Self {
        Self {
            episodes: 160,
            frames: 10,
            image_side: 32,
            seed: 0,
        }
    }
}

impl SyntheticSpec {
    /// The feature layout the episodes are written in (LIBERO names, 8-d state, 7-d action).
    pub fn dataset_spec(&self) -> DatasetSpec {
        DatasetSpec::libero(self.image_side)
    }

    /// Generates the episodes.
    pub fn episodes(&self) -> Vec<NewEpisode> {
        let mut rng = StdRng::seed_from_u64(self.seed);
        (0..self.episodes)
            .map(|e| {
                let (task, k) = TASKS[e % TASKS.len()];
                let mut s: Vec<f32> = (0..8).map(|_| rng.random_range(-1.0f32..1.0)).collect();
                let frames = (0..self.frames)
                    .map(|_| {
                        let mut a: Vec<f32> = s[..6].iter().map(|v| k * v).collect();
                        a.push(k.signum());
                        let frame = NewFrame {
                            images: vec![self.agent_view(&s), self.wrist_view(k)],
                            state: s.clone(),
                            action: a.clone(),
                        };
                        for i in 0..6 {
                            s[i] += 0.05 * a[i];
                        }
                        frame
                    })
                    .collect();
                NewEpisode {
                    task: task.to_string(),
                    frames,
                }
            })
            .collect()
    }

    fn agent_view(&self, s: &[f32]) -> Vec<u8> {
        let n = self.image_side;
        let pos = |v: f32| (((v.clamp(-2.0, 2.0) + 2.0) / 4.0) * (n - 4) as f32) as usize;
        let (cx, cy) = (pos(s[0]), pos(s[1]));
        let img = image::RgbImage::from_fn(n as u32, n as u32, |x, y| {
            let (x, y) = (x as usize, y as usize);
            if (cx..cx + 4).contains(&x) && (cy..cy + 4).contains(&y) {
                image::Rgb([250, 240, 60])
            } else {
                image::Rgb([40, 60, 90])
            }
        });
        png(img)
    }

    fn wrist_view(&self, k: f32) -> Vec<u8> {
        let n = self.image_side as u32;
        let corner = if k > 0.0 {
            [200, 40, 40]
        } else {
            [40, 40, 200]
        };
        let img = image::RgbImage::from_fn(n, n, |x, y| {
            if x < n / 4 && y < n / 4 {
                image::Rgb(corner)
            } else {
                image::Rgb([128, 128, 128])
            }
        });
        png(img)
    }
}

fn png(img: image::RgbImage) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .expect("encoding a PNG in memory cannot fail");
    out.into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_follow_the_state_and_task() {
        let eps = SyntheticSpec {
            episodes: 2,
            frames: 5,
            ..Default::default()
        }
        .episodes();
        for (e, ep) in eps.iter().enumerate() {
            let k = TASKS[e].1;
            assert_eq!(ep.task, TASKS[e].0);
            for w in ep.frames.windows(2) {
                assert!((w[0].action[0] - k * w[0].state[0]).abs() < 1e-7);
                assert!((w[1].state[2] - (w[0].state[2] + 0.05 * w[0].action[2])).abs() < 1e-7);
                assert_eq!(w[0].state[7], w[1].state[7]);
            }
        }
    }
}
