//! A LeRobot dataset on disk: metadata, episodes and tasks of the v3.0 and v2.1 layouts, and
//! frame columns read file by file.
//!
//! - v3.0: many episodes per `data/chunk-*/file-*.parquet`; episodes in
//!   `meta/episodes/chunk-*/file-*.parquet`, tasks in `meta/tasks.parquet`.
//! - v2.1: one `data/chunk-*/episode_*.parquet` per episode; `meta/episodes.jsonl`,
//!   `meta/tasks.jsonl`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::columns::{Column, read_batches};
use crate::error::DataError;
use crate::info::DatasetInfo;

/// The on-disk layout version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Version {
    /// `codebase_version` v3.0.
    V30,
    /// `codebase_version` v2.1.
    V21,
}

/// One episode: where its frames are and what it was asked to do.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Episode index (0..total_episodes, no gaps).
    pub index: i64,
    /// Number of frames.
    pub length: usize,
    /// Task strings.
    pub tasks: Vec<String>,
    /// The parquet file holding its frames.
    pub data_file: PathBuf,
    /// Global index of its first frame.
    pub from_index: usize,
}

/// An opened dataset.
#[derive(Debug, Clone)]
pub struct LeRobotDataset {
    /// Dataset root folder.
    pub root: PathBuf,
    /// Layout version.
    pub version: Version,
    /// `meta/info.json`.
    pub info: DatasetInfo,
    /// Episodes in index order.
    pub episodes: Vec<Episode>,
    /// Task strings by task index.
    pub tasks: Vec<String>,
}

/// Numeric columns of one episode: column → (width, row-major values).
pub type EpisodeColumns = BTreeMap<String, (usize, Vec<f64>)>;

impl LeRobotDataset {
    /// Opens the dataset at `root`, reading and checking its metadata.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let info = DatasetInfo::read(root)?;
        let info_path = root.join("meta/info.json");
        let version = match info.codebase_version.as_str() {
            "v3.0" => Version::V30,
            "v2.1" | "v2.0" => Version::V21,
            other => {
                return Err(DataError::meta(
                    &info_path,
                    format!("unsupported codebase_version `{other}` (v2.1 and v3.0 are)"),
                ));
            }
        };
        if let Some((name, _)) = info.features.iter().find(|(_, f)| f.dtype == "video") {
            return Err(DataError::Unsupported(format!(
                "{}: feature `{name}` is stored as video (mp4), which is not supported yet; images in parquet are",
                info_path.display()
            )));
        }
        let (episodes, tasks) = match version {
            Version::V30 => read_v30_meta(root, &info)?,
            Version::V21 => read_v21_meta(root, &info)?,
        };
        for (i, ep) in episodes.iter().enumerate() {
            if ep.index != i as i64 {
                return Err(DataError::meta(
                    root.join("meta"),
                    format!(
                        "episode indices have a gap: expected episode {i}, found {}",
                        ep.index
                    ),
                ));
            }
        }
        if episodes.len() != info.total_episodes {
            return Err(DataError::meta(
                &info_path,
                format!(
                    "total_episodes is {} but the episode metadata lists {}",
                    info.total_episodes,
                    episodes.len()
                ),
            ));
        }
        Ok(Self {
            root: root.to_path_buf(),
            version,
            info,
            episodes,
            tasks,
        })
    }

    /// Total frames over all episodes.
    pub fn num_frames(&self) -> usize {
        self.episodes.iter().map(|e| e.length).sum()
    }

    /// Data files in order, each with the episodes it holds.
    pub fn data_files(&self) -> Vec<(PathBuf, Vec<&Episode>)> {
        let mut files: Vec<(PathBuf, Vec<&Episode>)> = Vec::new();
        for ep in &self.episodes {
            match files.last_mut() {
                Some((path, eps)) if *path == ep.data_file => eps.push(ep),
                _ => files.push((ep.data_file.clone(), vec![ep])),
            }
        }
        files
    }

    /// Calls `f` with the numeric `columns` of every episode in order, reading one data file
    /// at a time. Values are checked: NaN or infinity is an error naming file, episode and column.
    pub fn for_each_episode(
        &self,
        columns: &[&str],
        mut f: impl FnMut(&Episode, &EpisodeColumns) -> Result<(), DataError>,
    ) -> Result<(), DataError> {
        for (path, eps) in self.data_files() {
            let mut wanted: Vec<&str> = columns.to_vec();
            wanted.push("episode_index");
            let batches = read_batches(&path, Some(&wanted))?;
            let mut episode_of_row: Vec<i64> = Vec::new();
            let mut values: BTreeMap<String, (usize, Vec<f64>)> = BTreeMap::new();
            for batch in &batches {
                episode_of_row.extend(Column::get(batch, &path, "episode_index")?.i64s()?);
                for name in columns {
                    let (width, v) = Column::get(batch, &path, name)?.numeric_rows()?;
                    let entry = values
                        .entry(name.to_string())
                        .or_insert((width, Vec::new()));
                    entry.1.extend(v);
                }
            }
            for ep in eps {
                let rows: Vec<usize> = (0..episode_of_row.len())
                    .filter(|r| episode_of_row[*r] == ep.index)
                    .collect();
                if rows.len() != ep.length {
                    return Err(DataError::Value {
                        path: path.clone(),
                        episode: ep.index,
                        column: "episode_index".into(),
                        message: format!(
                            "{} frames in the file, the metadata says {}",
                            rows.len(),
                            ep.length
                        ),
                    });
                }
                let mut cols = EpisodeColumns::new();
                for (name, (width, all)) in &values {
                    let mut v = Vec::with_capacity(rows.len() * width);
                    for r in &rows {
                        v.extend_from_slice(&all[r * width..(r + 1) * width]);
                    }
                    if let Some(bad) = v.iter().position(|x| !x.is_finite()) {
                        return Err(DataError::Value {
                            path: path.clone(),
                            episode: ep.index,
                            column: name.clone(),
                            message: format!("frame {} holds {}", bad / (*width).max(1), v[bad]),
                        });
                    }
                    cols.insert(name.clone(), (*width, v));
                }
                f(ep, &cols)?;
            }
        }
        Ok(())
    }

    /// Calls `f` with the encoded images of `column` for every episode in order.
    pub fn for_each_episode_images(
        &self,
        column: &str,
        mut f: impl FnMut(&Episode, Vec<Vec<u8>>) -> Result<(), DataError>,
    ) -> Result<(), DataError> {
        for (path, eps) in self.data_files() {
            let batches = read_batches(&path, Some(&[column, "episode_index"]))?;
            let mut episode_of_row = Vec::new();
            let mut images = Vec::new();
            for batch in &batches {
                episode_of_row.extend(Column::get(batch, &path, "episode_index")?.i64s()?);
                images.extend(Column::get(batch, &path, column)?.image_bytes()?);
            }
            let mut by_episode: BTreeMap<i64, Vec<Vec<u8>>> = BTreeMap::new();
            for (ep, img) in episode_of_row.into_iter().zip(images) {
                by_episode.entry(ep).or_default().push(img);
            }
            for ep in eps {
                f(ep, by_episode.remove(&ep.index).unwrap_or_default())?;
            }
        }
        Ok(())
    }
}

/// Fills a LeRobot path template such as `data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`.
pub fn fill_template(template: &str, values: &[(&str, i64)]) -> String {
    let mut out = template.to_string();
    for (name, value) in values {
        for width in 0..=9 {
            let key = if width == 0 {
                format!("{{{name}}}")
            } else {
                format!("{{{name}:0{width}d}}")
            };
            out = out.replace(&key, &format!("{value:0width$}", width = width));
        }
    }
    out
}

fn read_v30_meta(
    root: &Path,
    info: &DatasetInfo,
) -> Result<(Vec<Episode>, Vec<String>), DataError> {
    let tasks_path = root.join("meta/tasks.parquet");
    let mut tasks: BTreeMap<i64, String> = BTreeMap::new();
    for batch in read_batches(&tasks_path, None)? {
        let idx = Column::get(&batch, &tasks_path, "task_index")?.i64s()?;
        let name_col = if batch.column_by_name("task").is_some() {
            "task"
        } else {
            "__index_level_0__"
        };
        let names = Column::get(&batch, &tasks_path, name_col)?.strings()?;
        tasks.extend(idx.into_iter().zip(names));
    }
    let mut files: Vec<PathBuf> = glob_parquet(&root.join("meta/episodes"))?;
    files.sort();
    if files.is_empty() {
        return Err(DataError::meta(
            root.join("meta/episodes"),
            "no episode metadata files (meta/episodes/chunk-*/file-*.parquet)",
        ));
    }
    let mut episodes = Vec::new();
    for path in files {
        for batch in read_batches(&path, None)? {
            let get = |name| Column::get(&batch, &path, name);
            let index = get("episode_index")?.i64s()?;
            let length = get("length")?.i64s()?;
            let ep_tasks = get("tasks")?.string_lists()?;
            let chunk = get("data/chunk_index")?.i64s()?;
            let file = get("data/file_index")?.i64s()?;
            let from = get("dataset_from_index")?.i64s()?;
            for i in 0..index.len() {
                let rel = fill_template(
                    &info.data_path,
                    &[("chunk_index", chunk[i]), ("file_index", file[i])],
                );
                episodes.push(Episode {
                    index: index[i],
                    length: length[i] as usize,
                    tasks: ep_tasks[i].clone(),
                    data_file: root.join(rel),
                    from_index: from[i] as usize,
                });
            }
        }
    }
    episodes.sort_by_key(|e| e.index);
    Ok((episodes, dense_tasks(tasks, &tasks_path)?))
}

fn read_v21_meta(
    root: &Path,
    info: &DatasetInfo,
) -> Result<(Vec<Episode>, Vec<String>), DataError> {
    let tasks_path = root.join("meta/tasks.jsonl");
    let mut tasks = BTreeMap::new();
    for (line, v) in read_jsonl(&tasks_path)?.into_iter().enumerate() {
        let idx = v["task_index"].as_i64();
        let task = v["task"].as_str();
        let (Some(idx), Some(task)) = (idx, task) else {
            return Err(DataError::meta(
                &tasks_path,
                format!("line {}: needs `task_index` and `task`", line + 1),
            ));
        };
        tasks.insert(idx, task.to_string());
    }
    let eps_path = root.join("meta/episodes.jsonl");
    let chunks = info.chunks_size.unwrap_or(1000) as i64;
    let mut episodes = Vec::new();
    let mut from = 0usize;
    let mut rows = read_jsonl(&eps_path)?;
    rows.sort_by_key(|v| v["episode_index"].as_i64().unwrap_or(i64::MAX));
    for (line, v) in rows.into_iter().enumerate() {
        let (Some(index), Some(length)) = (v["episode_index"].as_i64(), v["length"].as_u64())
        else {
            return Err(DataError::meta(
                &eps_path,
                format!("entry {}: needs `episode_index` and `length`", line + 1),
            ));
        };
        let ep_tasks = v["tasks"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|t| t.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default();
        let rel = fill_template(
            &info.data_path,
            &[("episode_chunk", index / chunks), ("episode_index", index)],
        );
        episodes.push(Episode {
            index,
            length: length as usize,
            tasks: ep_tasks,
            data_file: root.join(rel),
            from_index: from,
        });
        from += length as usize;
    }
    Ok((episodes, dense_tasks(tasks, &tasks_path)?))
}

fn dense_tasks(tasks: BTreeMap<i64, String>, path: &Path) -> Result<Vec<String>, DataError> {
    for (i, idx) in tasks.keys().enumerate() {
        if *idx != i as i64 {
            return Err(DataError::meta(
                path,
                format!("task indices have a gap at {i}"),
            ));
        }
    }
    Ok(tasks.into_values().collect())
}

fn read_jsonl(path: &Path) -> Result<Vec<serde_json::Value>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map_err(|e| DataError::meta(path, format!("line {}: {e}", i + 1)))
        })
        .collect()
}

fn glob_parquet(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    for entry in entries {
        let path = entry.map_err(|e| DataError::io(dir, e))?.path();
        if path.is_dir() {
            out.extend(glob_parquet(&path)?);
        } else if path.extension().is_some_and(|e| e == "parquet") {
            out.push(path);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_fill_padded_fields() {
        assert_eq!(
            fill_template(
                "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
                &[("chunk_index", 2), ("file_index", 17)]
            ),
            "data/chunk-002/file-017.parquet"
        );
        assert_eq!(
            fill_template(
                "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                &[("episode_chunk", 0), ("episode_index", 42)]
            ),
            "data/chunk-000/episode_000042.parquet"
        );
    }
}
