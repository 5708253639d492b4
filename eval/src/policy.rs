//! What drives the robot in a rollout: a [`Policy`] maps an observation to a chunk of 7-d
//! actions. Here: replaying recorded actions; π0 is in [`crate::pi0_policy`], the scripted
//! expert in [`crate::expert`].

use std::path::Path;

use crate::env::{LiberoEnv, Observation, Reset};
use crate::error::SimError;

/// One 7-d LIBERO action: end-effector deltas (3 position, 3 axis-angle) in [−1, 1] and the
/// gripper command (−1 open, +1 close).
pub type Action = [f64; 7];

/// What a policy is told at the start of an episode.
#[derive(Clone, Debug)]
pub struct EpisodeInfo {
    /// Suite name.
    pub suite: String,
    /// Task index in the suite.
    pub task_index: usize,
    /// The instruction given to the policy.
    pub prompt: String,
    /// How the episode started.
    pub reset: Reset,
    /// Seed for any randomness of the policy (sampling noise).
    pub seed: u64,
}

/// Maps observations to action chunks.
pub trait Policy {
    /// A short name for result tables.
    fn name(&self) -> String;
    /// Whether observations must carry camera images (rendering is skipped otherwise).
    fn needs_images(&self) -> bool {
        true
    }
    /// Called before each episode.
    fn reset(&mut self, episode: &EpisodeInfo) -> Result<(), SimError>;
    /// The next actions, first to be executed first. `env` gives privileged access for
    /// scripted policies; learned policies use `obs` only.
    fn act(&mut self, obs: &Observation, env: &LiberoEnv) -> Result<Vec<Action>, SimError>;
}

/// Replays a fixed list of actions, then repeats the no-op.
#[derive(Clone, Debug)]
pub struct ReplayPolicy {
    actions: Vec<Action>,
    next: usize,
}

impl ReplayPolicy {
    /// From a list of actions.
    pub fn new(actions: Vec<Action>) -> Self {
        ReplayPolicy { actions, next: 0 }
    }

    /// From a JSON file holding a list of 7-d actions.
    pub fn from_file(path: &Path) -> Result<Self, SimError> {
        Ok(Self::new(read_actions(path)?))
    }
}

impl Policy for ReplayPolicy {
    fn name(&self) -> String {
        "replay".into()
    }
    fn needs_images(&self) -> bool {
        false
    }
    fn reset(&mut self, _: &EpisodeInfo) -> Result<(), SimError> {
        self.next = 0;
        Ok(())
    }
    fn act(&mut self, _: &Observation, _: &LiberoEnv) -> Result<Vec<Action>, SimError> {
        if self.next >= self.actions.len() {
            return Ok(vec![crate::suite::NOOP_ACTION]);
        }
        let chunk = self.actions[self.next..].to_vec();
        self.next = self.actions.len();
        Ok(chunk)
    }
}

/// Reads a JSON list of 7-d actions, refusing other lengths and non-finite values.
pub fn read_actions(path: &Path) -> Result<Vec<Action>, SimError> {
    let rows: Vec<Vec<f64>> = crate::export::read_json(path)?;
    rows.iter()
        .enumerate()
        .map(|(i, r)| {
            if r.len() != 7 {
                return Err(SimError::BadAction {
                    step: i,
                    message: format!(
                        "{}: action {i} has {} values, expected 7",
                        path.display(),
                        r.len()
                    ),
                });
            }
            if r.iter().any(|v| !v.is_finite()) {
                return Err(SimError::BadAction {
                    step: i,
                    message: format!("{}: action {i} is not finite", path.display()),
                });
            }
            Ok(std::array::from_fn(|k| r[k]))
        })
        .collect()
}
