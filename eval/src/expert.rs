//! A scripted pick-and-place expert with privileged state (object and target poses from the
//! simulator): approach above the object, descend, grasp, lift, carry above the target, lower,
//! release, retreat. It reads which object goes where from the task's compiled goal.

use crate::env::{LiberoEnv, Observation};
use crate::error::SimError;
use crate::policy::{Action, EpisodeInfo, Policy};

/// The scripted expert (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct ScriptedExpert {}

impl Policy for ScriptedExpert {
    fn name(&self) -> String {
        "expert".into()
    }
    fn needs_images(&self) -> bool {
        false
    }
    fn reset(&mut self, _: &EpisodeInfo) -> Result<(), SimError> {
        Ok(())
    }
    fn act(&mut self, _: &Observation, _: &LiberoEnv) -> Result<Vec<Action>, SimError> {
        Err(SimError::Policy(
            "the scripted expert is not implemented yet".into(),
        ))
    }
}
