//! Experiment presets: `steer/presets/libero_ood.toml` maps each libero-ood prompt to its two
//! base tasks (ids in the 40-task LIBERO order) and the TLI schedule length N.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::SteerError;

/// One libero-ood task and its TLI settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodTask {
    /// The prompt (the BDDL file name with `_` → space, typos included).
    pub prompt: String,
    /// Suite: `libero_goal_ood` or `libero_spatial_ood`.
    pub suite: String,
    /// Base task A (40-task order).
    pub a: usize,
    /// Base task B.
    pub b: usize,
    /// TLI per-call schedule length.
    pub n: usize,
}

/// A preset file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodPreset {
    /// The tasks.
    pub task: Vec<OodTask>,
}

/// The 40 LIBERO base tasks in the order the ids refer to: libero_10 0–9, goal 10–19,
/// object 20–29, spatial 30–39.
pub const BASE_SUITES: [(&str, usize); 4] = [
    ("libero_10", 0),
    ("libero_goal", 10),
    ("libero_object", 20),
    ("libero_spatial", 30),
];

impl OodPreset {
    /// Parses and checks a preset.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, SteerError> {
        let p: OodPreset =
            toml::from_str(text).map_err(|e| SteerError::Config(format!("{origin}: {e}")))?;
        for t in &p.task {
            if t.a >= 40 || t.b >= 40 {
                return Err(SteerError::Config(format!(
                    "{origin}: task {:?} names base task {} — ids run 0..39",
                    t.prompt,
                    t.a.max(t.b)
                )));
            }
            if !["libero_goal_ood", "libero_spatial_ood", "libero_object_ood"]
                .contains(&t.suite.as_str())
            {
                return Err(SteerError::Config(format!(
                    "{origin}: unknown suite {:?}",
                    t.suite
                )));
            }
        }
        Ok(p)
    }

    /// The built-in libero-ood preset.
    pub fn libero_ood() -> Self {
        Self::from_toml_str(
            include_str!("../presets/libero_ood.toml"),
            "steer/presets/libero_ood.toml",
        )
        .expect("the built-in preset is valid")
    }

    /// The entry for `prompt`.
    pub fn find(&self, prompt: &str) -> Result<&OodTask, SteerError> {
        self.task
            .iter()
            .find(|t| t.prompt == prompt)
            .ok_or_else(|| SteerError::Config(format!("the preset has no task {prompt:?}")))
    }

    /// Checks every prompt against the BDDL files of `libero_ood_dir` (`<suite>/<prompt with _>.bddl`).
    pub fn check_against(&self, libero_ood_dir: &Path) -> Result<(), SteerError> {
        for t in &self.task {
            let file = libero_ood_dir
                .join(&t.suite)
                .join(format!("{}.bddl", t.prompt.replace(' ', "_")));
            if !file.exists() {
                return Err(SteerError::Config(format!(
                    "preset task {:?}: no BDDL file {}",
                    t.prompt,
                    file.display()
                )));
            }
        }
        Ok(())
    }
}

/// The id of a base task in the 40-task order, from its suite and index there.
pub fn base_id(suite: &str, index: usize) -> Option<usize> {
    BASE_SUITES
        .iter()
        .find(|(s, _)| *s == suite)
        .filter(|_| index < 10)
        .map(|(_, offset)| offset + index)
}

/// The paper's experiments as named presets of `pi0 eval --steer NAME --latents DIR`; latents
/// are `DIR/<base id>.safetensors` (`pi0 steer collect` per base task).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Experiment {
    /// Blank prompt on every task.
    Blank,
    /// Masked prompt on every task.
    Mask,
    /// Blank prompt + the task's own latent at layers 1.. (task reconstruction).
    BlankLatent,
    /// libero-ood: TLI between the task's two base latents (π0-TLI).
    OodTli,
    /// libero-ood: TLI and TEI together (π0-TLI⁺).
    OodTliTei,
    /// libero-ood: TLI on a blank prompt.
    OodBlankTli,
    /// libero-ood: prompt A until half the schedule, then prompt B (π0ˢ).
    OodSwitch,
}

impl Experiment {
    /// Every preset name with what it does (for messages and docs).
    pub const NAMES: [(&'static str, Experiment); 7] = [
        ("blank", Experiment::Blank),
        ("mask", Experiment::Mask),
        ("blank_latent", Experiment::BlankLatent),
        ("libero_ood_tli", Experiment::OodTli),
        ("libero_ood_tli_tei", Experiment::OodTliTei),
        ("libero_ood_blank_tli", Experiment::OodBlankTli),
        ("libero_ood_switch", Experiment::OodSwitch),
    ];

    /// The preset called `name`, if any.
    pub fn parse(name: &str) -> Option<Self> {
        Self::NAMES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, e)| *e)
    }

    /// Its name in [`Self::NAMES`].
    pub fn name(self) -> &'static str {
        Self::NAMES
            .iter()
            .find(|(_, e)| *e == self)
            .map(|(n, _)| *n)
            .expect("every preset is named")
    }

    /// Whether it reads latents.
    pub fn needs_latents(self) -> bool {
        !matches!(self, Experiment::Blank | Experiment::Mask)
    }

    /// The intervention for one task: `suite`/`index` (a base task for the reconstruction
    /// presets) with prompt `prompt` (the libero-ood presets look it up in `ood`).
    pub fn intervention(
        self,
        suite: &str,
        index: usize,
        prompt: &str,
        ood: &OodPreset,
        latents: &Path,
    ) -> Result<crate::Intervention, SteerError> {
        use crate::Intervention as I;
        use crate::schedule::Alpha;
        let file = |id: usize| {
            latents
                .join(format!("{id}.safetensors"))
                .display()
                .to_string()
        };
        Ok(match self {
            Experiment::Blank => I::BlankPrompt,
            Experiment::Mask => I::MaskPrompt,
            Experiment::BlankLatent => {
                let id = base_id(suite, index).ok_or_else(|| {
                    SteerError::Config(format!(
                        "blank_latent: {suite} task {index} is not one of the 40 base tasks"
                    ))
                })?;
                I::Add {
                    latent: file(id),
                    layers: None,
                    scale: 1.0,
                    blank: true,
                    slots: Default::default(),
                }
            }
            ood_kind => {
                let t = ood.find(prompt)?;
                let (a, b) = (file(t.a), file(t.b));
                let alpha = Alpha::PerCall { n: t.n };
                let tli = |blank, tei| I::Tli {
                    a: a.clone(),
                    b: b.clone(),
                    alpha,
                    layers: None,
                    blank,
                    tei,
                    slots: Default::default(),
                };
                match ood_kind {
                    Experiment::OodTli => tli(false, false),
                    Experiment::OodTliTei => tli(false, true),
                    Experiment::OodBlankTli => tli(true, false),
                    _ => I::Switch {
                        a: a.clone(),
                        b: b.clone(),
                        // Half of the schedule's N + 2 calls.
                        at_call: (t.n + 2) / 2,
                    },
                }
            }
        })
    }
}
