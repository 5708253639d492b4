//! Text-latent steering of π0 (../shared/spec/steering.md): capture the prefix pass's residual
//! stream at every VLM layer input, average it into a task's text latent 𝒯, and steer later
//! inference calls with it — added at chosen layers, interpolated between two tasks (TLI),
//! with text-embedding interpolation (TEI), blank or masked prompts, single-layer ablations and
//! logit-lens prompts.
//!
//! Reading order: [`capture`] → [`latent`] → [`inject`] (with [`schedule`]) → [`lens`] →
//! [`preset`].

pub mod capture;
pub mod error;
pub mod inject;
pub mod latent;
pub mod lens;
pub mod preset;
pub mod schedule;

pub use error::SteerError;
pub use inject::{Intervention, SlotRule, SteerHook, Steerer};
pub use latent::TextLatent;
