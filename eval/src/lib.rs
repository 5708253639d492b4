//! LIBERO in MuJoCo from Rust: tasks exported once from Python LIBERO (tools/libero_export.py),
//! then built, stepped, rendered and scored here, with policies and parallel rollouts.
//!
//! - [`export`]: the exported task files and the call to the exporter
//! - [`scene`]: the compiled model with robosuite's post-compile patches
//! - [`controller`]: robosuite's OSC_POSE controller and the Panda gripper
//! - [`env`]: one environment: reset, 20 Hz step, proprio state, cameras, success
//! - [`goal`]: the compiled BDDL goal and its checks
//! - [`camera`]: offscreen EGL rendering and image orientation
//! - [`suite`]: suites and the evaluation protocol
//! - [`policy`]: the policy trait and the replay policy; [`expert`]: the scripted expert
//! - [`demos`]: expert demonstrations for training
//! - [`rollout`]: episodes, parallel resumable evaluations
//! - [`report`]: success tables; [`video`]: GIFs

pub mod camera;
pub mod controller;
pub mod demos;
pub mod env;
pub mod error;
pub mod expert;
pub mod export;
pub mod goal;
pub mod pi0_policy;
pub mod policy;
pub mod report;
pub mod rollout;
pub mod scene;
pub mod suite;
pub mod video;

pub use env::{LiberoEnv, Observation, Reset, StepOutcome};
pub use error::SimError;
pub use export::TaskExport;
pub use suite::{Protocol, Suite};
