//! The LIBERO suites and their evaluation protocol (openpi's LIBERO example): episode length
//! limits, warm-up and replanning.

use crate::error::SimError;

/// A LIBERO task suite, or one of the three libero-ood suites built on them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Suite {
    /// Ten goal-conditioned tasks in one kitchen scene.
    LiberoGoal,
    /// Ten spatial-relation tasks (which bowl goes on the plate).
    LiberoSpatial,
    /// Ten pick-and-place tasks over different objects.
    LiberoObject,
    /// Ten long-horizon tasks (LIBERO-Long).
    Libero10,
    /// The 90 short-horizon tasks.
    Libero90,
    /// libero-ood prompts in libero_goal scenes.
    LiberoGoalOod,
    /// libero-ood prompts in libero_spatial scenes.
    LiberoSpatialOod,
    /// libero-ood prompts in libero_object scenes.
    LiberoObjectOod,
}

impl Suite {
    /// Every suite, in the order of `NAMES`.
    pub const ALL: [Suite; 8] = [
        Suite::LiberoGoal,
        Suite::LiberoSpatial,
        Suite::LiberoObject,
        Suite::Libero10,
        Suite::Libero90,
        Suite::LiberoGoalOod,
        Suite::LiberoSpatialOod,
        Suite::LiberoObjectOod,
    ];
    /// The suites' names as LIBERO and the exporter spell them.
    pub const NAMES: [&'static str; 8] = [
        "libero_goal",
        "libero_spatial",
        "libero_object",
        "libero_10",
        "libero_90",
        "libero_goal_ood",
        "libero_spatial_ood",
        "libero_object_ood",
    ];

    /// Parses a suite name.
    pub fn parse(name: &str) -> Result<Suite, SimError> {
        Self::NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| Self::ALL[i])
            .ok_or_else(|| SimError::UnknownSuite(name.to_string()))
    }

    /// The suite's name.
    pub fn name(self) -> &'static str {
        Self::NAMES[Self::ALL.iter().position(|s| *s == self).unwrap()]
    }

    /// The suite whose scenes (and limits) a libero-ood suite reuses; itself otherwise.
    pub fn base(self) -> Suite {
        match self {
            Suite::LiberoGoalOod => Suite::LiberoGoal,
            Suite::LiberoSpatialOod => Suite::LiberoSpatial,
            Suite::LiberoObjectOod => Suite::LiberoObject,
            s => s,
        }
    }

    /// Policy steps allowed per episode after the warm-up (openpi: the longest demo plus a margin).
    pub fn max_steps(self) -> usize {
        match self.base() {
            Suite::LiberoSpatial => 220,
            Suite::LiberoObject => 280,
            Suite::LiberoGoal => 300,
            Suite::Libero10 => 520,
            _ => 400,
        }
    }
}

impl std::fmt::Display for Suite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How an episode is run: openpi's LIBERO protocol by default.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    /// No-op steps (zero motion, gripper open) before the policy acts, while objects settle.
    pub warmup_steps: usize,
    /// Actions executed from each chunk before the policy is asked again.
    pub replan_every: usize,
    /// Policy steps per episode; `None` takes the suite's limit.
    pub max_steps: Option<usize>,
    /// Side of the square camera images handed to the policy.
    pub image_size: u32,
}

impl Default for Protocol {
    fn default() -> Self {
        Protocol {
            warmup_steps: 10,
            replan_every: 5,
            max_steps: None,
            image_size: 256,
        }
    }
}

/// The no-op action of the warm-up: no motion, gripper open.
pub const NOOP_ACTION: [f64; 7] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
