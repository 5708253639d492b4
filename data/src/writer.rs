//! Writing new LeRobot v3.0 datasets from episodes in memory (the simulator's demos, a user's
//! robot), in the layout LeRobot itself writes: one data file, episode metadata, tasks with
//! pandas' index metadata, `info.json` and `stats.json`. The dataset is assembled in a
//! temporary folder and renamed into place, so an interrupted write leaves nothing half-made.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{BinaryBuilder, ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::json;

use crate::dataset::LeRobotDataset;
use crate::error::DataError;
use crate::stats::{aggregate_episodes, compute_stats, episode_stats, stats_to_json};

/// One frame: encoded images (PNG or JPEG bytes, one per image key), state and action.
#[derive(Debug, Clone, PartialEq)]
pub struct NewFrame {
    /// Encoded images in the order of [`DatasetSpec::image_keys`].
    pub images: Vec<Vec<u8>>,
    /// State vector.
    pub state: Vec<f32>,
    /// Action vector.
    pub action: Vec<f32>,
}

/// One episode and its task string.
#[derive(Debug, Clone, PartialEq)]
pub struct NewEpisode {
    /// Task string.
    pub task: String,
    /// Frames in time order.
    pub frames: Vec<NewFrame>,
}

/// Names and shapes of the features to write.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    /// Frames per second.
    pub fps: f64,
    /// Robot type recorded in `info.json`.
    pub robot_type: String,
    /// Image feature keys, e.g. `observation.images.image`.
    pub image_keys: Vec<String>,
    /// Image shape `[height, width, 3]`.
    pub image_shape: [usize; 3],
    /// State key and width.
    pub state: (String, usize),
    /// Action key and width.
    pub action: (String, usize),
}

impl DatasetSpec {
    /// The `physical-intelligence/libero`-style layout in LeRobot names: agent view and wrist
    /// images, 8-d state, 7-d action, 10 fps.
    pub fn libero(image_side: usize) -> Self {
        Self {
            fps: 10.0,
            robot_type: "panda".into(),
            image_keys: vec![
                "observation.images.image".into(),
                "observation.images.wrist_image".into(),
            ],
            image_shape: [image_side, image_side, 3],
            state: ("observation.state".into(), 8),
            action: ("action".into(), 7),
        }
    }
}

fn props() -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build()
}

fn write_parquet(path: &Path, batch: RecordBatch) -> Result<(), DataError> {
    std::fs::create_dir_all(path.parent().expect("has a parent"))
        .map_err(|e| DataError::io(path, e))?;
    let file = std::fs::File::create(path).map_err(|e| DataError::io(path, e))?;
    let perr = |e: parquet::errors::ParquetError| DataError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut w = ArrowWriter::try_new(file, batch.schema(), Some(props())).map_err(perr)?;
    w.write(&batch).map_err(perr)?;
    w.close().map_err(perr)?;
    Ok(())
}

fn vectors(rows: impl Iterator<Item = Vec<f32>>, width: usize) -> ArrayRef {
    let values: Vec<f32> = rows.flatten().collect();
    let field = Arc::new(Field::new("element", DataType::Float32, true));
    Arc::new(FixedSizeListArray::new(
        field,
        width as i32,
        Arc::new(Float32Array::from(values)),
        None,
    ))
}

fn image_struct(images: impl Iterator<Item = Vec<u8>>) -> ArrayRef {
    let mut bytes = BinaryBuilder::new();
    let mut paths = StringBuilder::new();
    for img in images {
        bytes.append_value(&img);
        paths.append_null();
    }
    Arc::new(StructArray::from(vec![
        (
            Arc::new(Field::new("bytes", DataType::Binary, true)),
            Arc::new(bytes.finish()) as ArrayRef,
        ),
        (
            Arc::new(Field::new("path", DataType::Utf8, true)),
            Arc::new(paths.finish()) as ArrayRef,
        ),
    ]))
}

fn check(spec: &DatasetSpec, episodes: &[NewEpisode]) -> Result<(), DataError> {
    for (e, ep) in episodes.iter().enumerate() {
        if ep.frames.is_empty() {
            return Err(DataError::Unsupported(format!("episode {e} has no frames")));
        }
        for (f, fr) in ep.frames.iter().enumerate() {
            let bad = |m: String| {
                Err(DataError::Unsupported(format!(
                    "episode {e}, frame {f}: {m}"
                )))
            };
            if fr.images.len() != spec.image_keys.len() {
                return bad(format!(
                    "{} images for {} image keys",
                    fr.images.len(),
                    spec.image_keys.len()
                ));
            }
            if fr.state.len() != spec.state.1 || fr.action.len() != spec.action.1 {
                return bad(format!(
                    "state/action widths {}/{}, expected {}/{}",
                    fr.state.len(),
                    fr.action.len(),
                    spec.state.1,
                    spec.action.1
                ));
            }
            if fr.state.iter().chain(&fr.action).any(|v| !v.is_finite()) {
                return bad("NaN or infinity in state or action".into());
            }
        }
    }
    Ok(())
}

/// Writes `episodes` as a LeRobot v3.0 dataset at `root`, which must not exist yet.
pub fn write_v30(
    root: &Path,
    spec: &DatasetSpec,
    episodes: &[NewEpisode],
) -> Result<(), DataError> {
    check(spec, episodes)?;
    atomically(root, |dir| write_into(dir, spec, episodes))
}

/// Task strings in order of first appearance.
fn task_list(episodes: &[NewEpisode]) -> Vec<String> {
    let mut tasks: Vec<String> = Vec::new();
    for ep in episodes {
        if !tasks.contains(&ep.task) {
            tasks.push(ep.task.clone());
        }
    }
    tasks
}

/// The frame table of `episodes`, whose first episode has index `first_episode` and whose
/// first frame has global index `first_index`.
fn frames_batch(
    spec: &DatasetSpec,
    episodes: &[NewEpisode],
    tasks: &[String],
    first_episode: usize,
    first_index: usize,
) -> Result<RecordBatch, DataError> {
    let task_of = |t: &str| tasks.iter().position(|x| x == t).expect("task listed") as i64;
    let frames: Vec<(usize, usize, &NewFrame)> = episodes
        .iter()
        .enumerate()
        .flat_map(|(e, ep)| ep.frames.iter().enumerate().map(move |(f, fr)| (e, f, fr)))
        .collect();
    let mut fields = Vec::new();
    let mut columns: Vec<ArrayRef> = Vec::new();
    let mut hf_features = serde_json::Map::new();
    for (k, key) in spec.image_keys.iter().enumerate() {
        let col = image_struct(frames.iter().map(|(_, _, fr)| fr.images[k].clone()));
        fields.push(Field::new(key, col.data_type().clone(), true));
        columns.push(col);
        hf_features.insert(key.clone(), json!({"_type": "Image"}));
    }
    let states = frames
        .iter()
        .map(|(_, _, f)| f.state.clone())
        .collect::<Vec<_>>();
    let actions = frames
        .iter()
        .map(|(_, _, f)| f.action.clone())
        .collect::<Vec<_>>();
    for (key, width, rows) in [
        (&spec.state.0, spec.state.1, states),
        (&spec.action.0, spec.action.1, actions),
    ] {
        let col = vectors(rows.into_iter(), width);
        fields.push(Field::new(key, col.data_type().clone(), true));
        columns.push(col);
        hf_features.insert(
            key.clone(),
            json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": width, "_type": "List"}),
        );
    }
    let timestamps: Vec<f32> = frames
        .iter()
        .map(|(_, f, _)| (*f as f64 / spec.fps) as f32)
        .collect();
    fields.push(Field::new("timestamp", DataType::Float32, true));
    columns.push(Arc::new(Float32Array::from(timestamps)));
    hf_features.insert(
        "timestamp".into(),
        json!({"dtype": "float32", "_type": "Value"}),
    );
    let ints: [(&str, Vec<i64>); 4] = [
        (
            "frame_index",
            frames.iter().map(|(_, f, _)| *f as i64).collect(),
        ),
        (
            "episode_index",
            frames
                .iter()
                .map(|(e, _, _)| (first_episode + *e) as i64)
                .collect(),
        ),
        (
            "index",
            (0..frames.len())
                .map(|i| (first_index + i) as i64)
                .collect(),
        ),
        (
            "task_index",
            frames
                .iter()
                .map(|(e, _, _)| task_of(&episodes[*e].task))
                .collect(),
        ),
    ];
    for (name, values) in ints {
        fields.push(Field::new(name, DataType::Int64, true));
        columns.push(Arc::new(Int64Array::from(values)));
        hf_features.insert(name.into(), json!({"dtype": "int64", "_type": "Value"}));
    }
    let mut metadata = std::collections::HashMap::new();
    metadata.insert(
        "huggingface".to_string(),
        json!({"info": {"features": hf_features}}).to_string(),
    );
    let schema = Arc::new(Schema::new(fields).with_metadata(metadata));
    RecordBatch::try_new(schema, columns)
        .map_err(|e| DataError::Unsupported(format!("building frames: {e}")))
}

/// `meta/info.json` for `version` with `data_path`, plus `extra` fields.
fn write_info(
    dir: &Path,
    spec: &DatasetSpec,
    episodes: &[NewEpisode],
    tasks: usize,
    version: &str,
    data_path: &str,
    extra: serde_json::Value,
) -> Result<(), DataError> {
    let mut features = BTreeMap::new();
    for key in &spec.image_keys {
        features.insert(key.clone(), json!({"dtype": "image", "shape": spec.image_shape, "names": ["height", "width", "channel"]}));
    }
    features.insert(
        spec.state.0.clone(),
        json!({"dtype": "float32", "shape": [spec.state.1], "names": null}),
    );
    features.insert(
        spec.action.0.clone(),
        json!({"dtype": "float32", "shape": [spec.action.1], "names": null}),
    );
    features.insert(
        "timestamp".into(),
        json!({"dtype": "float32", "shape": [1], "names": null}),
    );
    for k in ["frame_index", "episode_index", "index", "task_index"] {
        features.insert(
            k.into(),
            json!({"dtype": "int64", "shape": [1], "names": null}),
        );
    }
    let mut info = json!({
        "codebase_version": version,
        "robot_type": spec.robot_type,
        "total_episodes": episodes.len(),
        "total_frames": episodes.iter().map(|e| e.frames.len()).sum::<usize>(),
        "total_tasks": tasks,
        "chunks_size": 1000,
        "fps": spec.fps,
        "splits": {"train": format!("0:{}", episodes.len())},
        "data_path": data_path,
        "video_path": null,
        "features": features,
    });
    if let (Some(info), Some(extra)) = (info.as_object_mut(), extra.as_object()) {
        info.extend(extra.clone());
    }
    write_json(&dir.join("meta/info.json"), &info)
}

fn write_json(path: &Path, v: &serde_json::Value) -> Result<(), DataError> {
    std::fs::create_dir_all(path.parent().expect("has a parent"))
        .map_err(|e| DataError::io(path, e))?;
    std::fs::write(path, serde_json::to_string_pretty(v).expect("json"))
        .map_err(|e| DataError::io(path, e))
}

fn write_stats(dir: &Path) -> Result<(), DataError> {
    let stats = stats_to_json(&compute_stats(&LeRobotDataset::open(dir)?)?);
    write_json(&dir.join("meta/stats.json"), &stats)
}

fn write_into(dir: &Path, spec: &DatasetSpec, episodes: &[NewEpisode]) -> Result<(), DataError> {
    let tasks = task_list(episodes);
    write_parquet(
        &dir.join("data/chunk-000/file-000.parquet"),
        frames_batch(spec, episodes, &tasks, 0, 0)?,
    )?;

    // Episode metadata.
    let mut from = 0i64;
    let (mut idx, mut len, mut from_v, mut to_v) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut ep_tasks = ListBuilder::new(StringBuilder::new());
    for (e, ep) in episodes.iter().enumerate() {
        idx.push(e as i64);
        len.push(ep.frames.len() as i64);
        from_v.push(from);
        from += ep.frames.len() as i64;
        to_v.push(from);
        ep_tasks.values().append_value(&ep.task);
        ep_tasks.append(true);
    }
    let zeros = || Arc::new(Int64Array::from(vec![0i64; episodes.len()])) as ArrayRef;
    let tasks_col: ArrayRef = Arc::new(ep_tasks.finish());
    let ep_columns: Vec<(&str, ArrayRef)> = vec![
        ("episode_index", Arc::new(Int64Array::from(idx))),
        ("tasks", tasks_col),
        ("length", Arc::new(Int64Array::from(len))),
        ("data/chunk_index", zeros()),
        ("data/file_index", zeros()),
        ("dataset_from_index", Arc::new(Int64Array::from(from_v))),
        ("dataset_to_index", Arc::new(Int64Array::from(to_v))),
        ("meta/episodes/chunk_index", zeros()),
        ("meta/episodes/file_index", zeros()),
    ];
    let schema = Arc::new(Schema::new(
        ep_columns
            .iter()
            .map(|(n, a)| Field::new(*n, a.data_type().clone(), true))
            .collect::<Vec<_>>(),
    ));
    let batch = RecordBatch::try_new(schema, ep_columns.into_iter().map(|(_, a)| a).collect())
        .map_err(|e| DataError::Unsupported(format!("building episodes: {e}")))?;
    write_parquet(&dir.join("meta/episodes/chunk-000/file-000.parquet"), batch)?;

    // Tasks, with pandas' metadata so that `pd.read_parquet` indexes them by task string.
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "attributes": {}, "creator": {"library": "pi0-data", "version": env!("CARGO_PKG_VERSION")}, "pandas_version": "2.3.3"
    });
    let mut metadata = std::collections::HashMap::new();
    metadata.insert("pandas".to_string(), pandas.to_string());
    let schema = Arc::new(
        Schema::new(vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new("task", DataType::Utf8, true),
        ])
        .with_metadata(metadata),
    );
    let batch = RecordBatch::try_new(
        schema,
        vec![
            Arc::new(Int64Array::from(
                (0..tasks.len() as i64).collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from(tasks.clone())),
        ],
    )
    .map_err(|e| DataError::Unsupported(format!("building tasks: {e}")))?;
    write_parquet(&dir.join("meta/tasks.parquet"), batch)?;

    write_info(
        dir,
        spec,
        episodes,
        tasks.len(),
        "v3.0",
        "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        json!({"data_files_size_in_mb": 100, "video_files_size_in_mb": 200}),
    )?;
    write_stats(dir)
}

/// Writes `episodes` as a LeRobot v2.1 dataset at `root` (one parquet file per episode,
/// JSON-lines metadata with per-episode statistics), which must not exist yet.
pub fn write_v21(
    root: &Path,
    spec: &DatasetSpec,
    episodes: &[NewEpisode],
) -> Result<(), DataError> {
    check(spec, episodes)?;
    atomically(root, |dir| {
        let tasks = task_list(episodes);
        let mut from = 0;
        let mut lines = String::new();
        for (e, ep) in episodes.iter().enumerate() {
            let path = dir.join(format!("data/chunk-{:03}/episode_{e:06}.parquet", e / 1000));
            write_parquet(
                &path,
                frames_batch(spec, std::slice::from_ref(ep), &tasks, e, from)?,
            )?;
            from += ep.frames.len();
            lines.push_str(
                &json!({"episode_index": e, "tasks": [ep.task], "length": ep.frames.len()})
                    .to_string(),
            );
            lines.push('\n');
        }
        let jsonl = |name: &str, text: &str| {
            let path = dir.join("meta").join(name);
            std::fs::create_dir_all(dir.join("meta")).map_err(|e| DataError::io(&path, e))?;
            std::fs::write(&path, text).map_err(|e| DataError::io(&path, e))
        };
        jsonl("episodes.jsonl", &lines)?;
        let task_lines: String = tasks
            .iter()
            .enumerate()
            .map(|(i, t)| json!({"task_index": i, "task": t}).to_string() + "\n")
            .collect();
        jsonl("tasks.jsonl", &task_lines)?;
        write_info(
            dir,
            spec,
            episodes,
            tasks.len(),
            "v2.1",
            "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            json!({"total_chunks": episodes.len().div_ceil(1000), "total_videos": 0}),
        )?;
        let per_episode = episode_stats(&LeRobotDataset::open(dir)?)?;
        let stat_lines: String = per_episode
            .iter()
            .enumerate()
            .map(|(e, s)| json!({"episode_index": e, "stats": stats_to_json(s)}).to_string() + "\n")
            .collect();
        jsonl("episodes_stats.jsonl", &stat_lines)?;
        write_json(
            &dir.join("meta/stats.json"),
            &stats_to_json(&aggregate_episodes(&per_episode)),
        )
    })
}

/// Builds a dataset in a temporary sibling folder and renames it to `root`.
fn atomically(
    root: &Path,
    build: impl FnOnce(&Path) -> Result<(), DataError>,
) -> Result<(), DataError> {
    if root.exists() {
        return Err(DataError::meta(root, "already exists; choose a new folder"));
    }
    let tmp = root.with_file_name(format!(
        ".{}.tmp-{}",
        root.file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default(),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&tmp);
    let result =
        build(&tmp).and_then(|_| std::fs::rename(&tmp, root).map_err(|e| DataError::io(root, e)));
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// Rewrites a dataset (v2.1 or v3.0) as v3.0 at `out`: its image features, its state
/// (`observation.state` or `state`) and its actions (`action` or `actions`), with tasks,
/// fps and robot type. Other columns are not carried over.
pub fn convert_to_v30(src: &LeRobotDataset, out: &Path) -> Result<(), DataError> {
    use crate::frames::{FeatureMapping, FrameStore};
    let info = &src.info;
    let find = |names: &[&str]| {
        names
            .iter()
            .find(|n| info.features.contains_key(**n))
            .map(|n| n.to_string())
    };
    let missing = |what: &str| {
        DataError::meta(
            src.root.join("meta/info.json"),
            format!("no {what} feature to convert"),
        )
    };
    let state = find(&["observation.state", "state"]).ok_or_else(|| missing("state"))?;
    let action = find(&["action", "actions"]).ok_or_else(|| missing("action"))?;
    let image_keys: Vec<String> = info
        .features
        .iter()
        .filter(|(_, f)| f.is_image())
        .map(|(k, _)| k.clone())
        .collect();
    let shape = image_keys
        .first()
        .map(|k| info.features[k].shape.clone())
        .unwrap_or_else(|| vec![0, 0, 3]);
    let mapping = FeatureMapping {
        cameras: image_keys.iter().cloned().map(Some).collect(),
        state: state.clone(),
        actions: action.clone(),
    };
    let store = FrameStore::load(src, &mapping)?;
    let episodes = episodes_of(src, &store);
    let spec = DatasetSpec {
        fps: info.fps,
        robot_type: info
            .extra
            .get("robot_type")
            .and_then(|v| v.as_str())
            .unwrap_or("unknown")
            .to_string(),
        image_keys,
        image_shape: [
            shape[0],
            shape.get(1).copied().unwrap_or(0),
            shape.get(2).copied().unwrap_or(3),
        ],
        state: (state, store.state_dim),
        action: (action, store.action_dim),
    };
    write_v30(out, &spec, &episodes)
}

/// The episodes of `ds` as held in `store` (loaded from `ds`), ready to be written again.
pub fn episodes_of(ds: &LeRobotDataset, store: &crate::frames::FrameStore) -> Vec<NewEpisode> {
    let d = store.action_dim;
    ds.episodes
        .iter()
        .map(|ep| NewEpisode {
            task: ep.tasks.first().cloned().unwrap_or_default(),
            frames: (ep.from_index..ep.from_index + ep.length)
                .map(|f| NewFrame {
                    images: store
                        .images
                        .iter()
                        .flatten()
                        .map(|imgs| imgs[f].clone())
                        .collect(),
                    state: store.state(f).to_vec(),
                    action: store.actions[f * d..(f + 1) * d].to_vec(),
                })
                .collect(),
        })
        .collect()
}
