//! All frames of a dataset in memory for random access by the loader: state and action
//! vectors as f32, images still encoded (PNG/JPEG bytes), task strings per frame.
//!
//! Encoded images keep the memory small (a 256² PNG is tens of kB); datasets too large even
//! for that need a per-file cache, which this store does not have yet.

use std::collections::BTreeMap;

use crate::dataset::LeRobotDataset;
use crate::error::DataError;

/// Which dataset columns feed the model.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureMapping {
    /// One entry per model camera slot (`base_0_rgb`, `left_wrist_0_rgb`, `right_wrist_0_rgb`,
    /// …): the dataset's image key, or `None` for a missing camera (all −1, masked).
    pub cameras: Vec<Option<String>>,
    /// The state column.
    pub state: String,
    /// The action column.
    pub actions: String,
}

impl FeatureMapping {
    /// LeRobot's LIBERO layout (`HuggingFaceVLA/libero`, v3.0): agent view → `base_0_rgb`,
    /// wrist → `left_wrist_0_rgb`, no right wrist.
    pub fn libero() -> Self {
        Self {
            cameras: vec![
                Some("observation.images.image".into()),
                Some("observation.images.wrist_image".into()),
                None,
            ],
            state: "observation.state".into(),
            actions: "action".into(),
        }
    }

    /// A layout by name: `libero` or `libero_openpi`.
    pub fn preset(name: &str) -> Result<Self, DataError> {
        match name {
            "libero" => Ok(Self::libero()),
            "libero_openpi" => Ok(Self::libero_openpi()),
            other => Err(DataError::Unsupported(format!(
                "feature mapping `{other}`: expected libero or libero_openpi"
            ))),
        }
    }

    /// The mapping fitted to a model with `slots` camera slots: trailing missing cameras are
    /// dropped or added; dropping a named camera is an error.
    pub fn with_slots(mut self, slots: usize) -> Result<Self, DataError> {
        while self.cameras.len() > slots {
            if let Some(Some(cam)) = self.cameras.pop() {
                return Err(DataError::Unsupported(format!(
                    "the model has {slots} camera slots but the feature mapping needs camera `{cam}`"
                )));
            }
        }
        self.cameras.resize(slots, None);
        Ok(self)
    }

    /// openpi's LIBERO layout (`physical-intelligence/libero`, v2.1): `image`, `wrist_image`,
    /// `state`, `actions`.
    pub fn libero_openpi() -> Self {
        Self {
            cameras: vec![Some("image".into()), Some("wrist_image".into()), None],
            state: "state".into(),
            actions: "actions".into(),
        }
    }
}

/// Every frame's inputs, in global frame order.
#[derive(Debug, Clone)]
pub struct FrameStore {
    /// Episode of each frame.
    pub episode: Vec<i64>,
    /// First global frame of each episode and its length.
    pub episode_range: BTreeMap<i64, (usize, usize)>,
    /// State width.
    pub state_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Row-major states.
    pub state: Vec<f32>,
    /// Row-major actions.
    pub actions: Vec<f32>,
    /// Task string of each frame.
    pub task: Vec<String>,
    /// Encoded images per camera slot (`None` for a missing camera).
    pub images: Vec<Option<Vec<Vec<u8>>>>,
}

impl FrameStore {
    /// Reads every frame of `ds` through `mapping`, checking that columns exist and values are finite.
    pub fn load(ds: &LeRobotDataset, mapping: &FeatureMapping) -> Result<Self, DataError> {
        for key in mapping
            .cameras
            .iter()
            .flatten()
            .chain([&mapping.state, &mapping.actions])
        {
            if !ds.info.features.contains_key(key) {
                return Err(DataError::meta(
                    ds.root.join("meta/info.json"),
                    format!(
                        "the feature mapping names `{key}`, which the dataset does not have (it has: {})",
                        ds.info
                            .features
                            .keys()
                            .cloned()
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
        let mut store = Self {
            episode: Vec::new(),
            episode_range: BTreeMap::new(),
            state_dim: 0,
            action_dim: 0,
            state: Vec::new(),
            actions: Vec::new(),
            task: Vec::new(),
            images: mapping
                .cameras
                .iter()
                .map(|c| c.as_ref().map(|_| Vec::new()))
                .collect(),
        };
        ds.for_each_episode(
            &[
                mapping.state.as_str(),
                mapping.actions.as_str(),
                "task_index",
            ],
            |ep, cols| {
                let (sw, s) = &cols[&mapping.state];
                let (aw, a) = &cols[&mapping.actions];
                store.state_dim = *sw;
                store.action_dim = *aw;
                store
                    .episode_range
                    .insert(ep.index, (store.episode.len(), ep.length));
                store
                    .episode
                    .extend(std::iter::repeat_n(ep.index, ep.length));
                store.state.extend(s.iter().map(|v| *v as f32));
                store.actions.extend(a.iter().map(|v| *v as f32));
                for t in &cols["task_index"].1 {
                    let task = ds.tasks.get(*t as usize).ok_or_else(|| DataError::Value {
                        path: ep.data_file.clone(),
                        episode: ep.index,
                        column: "task_index".into(),
                        message: format!("task {t} is not in the task list"),
                    })?;
                    store.task.push(task.clone());
                }
                Ok(())
            },
        )?;
        for (slot, key) in mapping.cameras.iter().enumerate() {
            let Some(key) = key else { continue };
            let mut all = Vec::new();
            ds.for_each_episode_images(key, |_, imgs| {
                all.extend(imgs);
                Ok(())
            })?;
            store.images[slot] = Some(all);
        }
        // The image column reader walks the same files in the same order; check it lines up.
        for imgs in store.images.iter().flatten() {
            if imgs.len() != store.episode.len() {
                return Err(DataError::meta(&ds.root, "image and frame counts differ"));
            }
        }
        Ok(store)
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.episode.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// The action chunk of `horizon` frames starting at global frame `frame` (LeRobot's
    /// `delta_timestamps` at the dataset fps): frames past the episode end repeat its last
    /// action and are flagged `true` in the returned padding mask.
    pub fn action_chunk(&self, frame: usize, horizon: usize) -> (Vec<f32>, Vec<bool>) {
        let (start, len) = self.episode_range[&self.episode[frame]];
        let last = start + len - 1;
        let d = self.action_dim;
        let mut chunk = Vec::with_capacity(horizon * d);
        let mut pad = Vec::with_capacity(horizon);
        for k in 0..horizon {
            let f = frame + k;
            let src = f.min(last);
            chunk.extend_from_slice(&self.actions[src * d..(src + 1) * d]);
            pad.push(f > last);
        }
        (chunk, pad)
    }

    /// The frames of the episodes `keep` accepts, as a store of their own (for holding
    /// episodes out of training). Episode indices are kept; frames are renumbered.
    pub fn select_episodes(&self, keep: impl Fn(i64) -> bool) -> FrameStore {
        let mut out = FrameStore {
            episode: Vec::new(),
            episode_range: BTreeMap::new(),
            state_dim: self.state_dim,
            action_dim: self.action_dim,
            state: Vec::new(),
            actions: Vec::new(),
            task: Vec::new(),
            images: self
                .images
                .iter()
                .map(|c| c.as_ref().map(|_| Vec::new()))
                .collect(),
        };
        for (&ep, &(start, len)) in &self.episode_range {
            if !keep(ep) {
                continue;
            }
            out.episode_range.insert(ep, (out.episode.len(), len));
            out.episode.extend(std::iter::repeat_n(ep, len));
            let (s, a) = (self.state_dim, self.action_dim);
            out.state
                .extend_from_slice(&self.state[start * s..(start + len) * s]);
            out.actions
                .extend_from_slice(&self.actions[start * a..(start + len) * a]);
            out.task.extend_from_slice(&self.task[start..start + len]);
            for (dst, src) in out.images.iter_mut().zip(&self.images) {
                if let (Some(dst), Some(src)) = (dst, src) {
                    dst.extend_from_slice(&src[start..start + len]);
                }
            }
        }
        out
    }

    /// The state of global frame `frame`.
    pub fn state(&self, frame: usize) -> &[f32] {
        &self.state[frame * self.state_dim..(frame + 1) * self.state_dim]
    }
}
