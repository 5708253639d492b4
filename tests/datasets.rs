//! LeRobot datasets: the v3.0 fixture written by LeRobot itself opens, and our statistics agree
//! with the `meta/stats.json` LeRobot computed for it.

use pi0_data::stats::{QUANTILES, compute_stats};
use pi0_data::{LeRobotDataset, Version};

fn fixture() -> std::path::PathBuf {
    pi0_tests::shared_dir().join("fixtures/lerobot-v30-tiny")
}

#[test]
fn v30_fixture_metadata() {
    let ds = LeRobotDataset::open(&fixture()).unwrap();
    assert_eq!(ds.version, Version::V30);
    assert_eq!(ds.info.fps, 10.0);
    assert_eq!(ds.episodes.len(), 5);
    assert_eq!(ds.num_frames(), 106);
    assert_eq!(ds.tasks.len(), 3);
    assert_eq!(
        ds.episodes[1].tasks,
        ["open the middle drawer of the cabinet"]
    );
    assert_eq!(ds.episodes[1].from_index, 20);
}

fn flat(v: &serde_json::Value) -> Vec<f64> {
    match v {
        serde_json::Value::Array(a) => a.iter().flat_map(flat).collect(),
        x => vec![x.as_f64().unwrap()],
    }
}

#[test]
fn statistics_agree_with_lerobots_stats_json() {
    let ds = LeRobotDataset::open(&fixture()).unwrap();
    let ours = compute_stats(&ds).unwrap();
    let text = std::fs::read_to_string(fixture().join("meta/stats.json")).unwrap();
    let reference: serde_json::Value = serde_json::from_str(&text).unwrap();
    let reference = reference.as_object().unwrap();
    assert_eq!(
        ours.keys().collect::<Vec<_>>(),
        reference.keys().collect::<Vec<_>>()
    );
    for (name, (stats, image)) in &ours {
        let r = &reference[name];
        let json = stats.to_json(*image);
        assert_eq!(json["count"], r["count"], "{name} count");
        for key in ["min", "max", "mean", "std"] {
            let (a, b) = (flat(&json[key]), flat(&r[key]));
            assert_eq!(a.len(), b.len(), "{name}.{key} shape");
            for (x, y) in a.iter().zip(&b) {
                let tol = if *image {
                    1e-5
                } else {
                    1e-5 * y.abs().max(1e-3)
                };
                assert!((x - y).abs() <= tol, "{name}.{key}: ours {x}, LeRobot {y}");
            }
        }
        // Quantiles come from the same 5000-bin histogram algorithm: equal to a hundredth of a bin.
        let range: Vec<f64> = flat(&r["max"])
            .iter()
            .zip(flat(&r["min"]))
            .map(|(a, b)| a - b)
            .collect();
        for (_, key) in QUANTILES {
            for (j, (x, y)) in flat(&json[key]).iter().zip(flat(&r[key])).enumerate() {
                let tol = range[j].max(1e-12) / 5000.0 * 0.01 + 1e-9;
                assert!(
                    (x - y).abs() <= tol,
                    "{name}.{key}[{j}]: ours {x}, LeRobot {y}"
                );
            }
        }
    }
}

#[test]
fn missing_metadata_and_bad_files_are_named() {
    let dir = pi0_tests::temp_dir("badds");
    let err = LeRobotDataset::open(&dir).unwrap_err().to_string();
    assert!(err.contains("meta/info.json"), "{err}");

    // A copy of the fixture with its data file truncated.
    copy_dir(&fixture(), &dir.join("ds"));
    let data = dir.join("ds/data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&data).unwrap();
    std::fs::write(&data, &bytes[..bytes.len() / 3]).unwrap();
    let ds = LeRobotDataset::open(&dir.join("ds")).unwrap();
    let err = compute_stats(&ds).unwrap_err().to_string();
    assert!(
        err.contains("file-000.parquet") && err.contains("parquet"),
        "{err}"
    );

    // Episode metadata that no longer lists episode 2.
    let info_path = dir.join("ds/meta/info.json");
    let info = std::fs::read_to_string(&info_path)
        .unwrap()
        .replace("\"total_episodes\": 5", "\"total_episodes\": 4");
    std::fs::write(&info_path, info).unwrap();
    let err = LeRobotDataset::open(&dir.join("ds"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("total_episodes is 4"), "{err}");
}

fn copy_dir(src: &std::path::Path, dst: &std::path::Path) {
    std::fs::create_dir_all(dst).unwrap();
    for entry in std::fs::read_dir(src).unwrap() {
        let p = entry.unwrap().path();
        let to = dst.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &to);
        } else {
            std::fs::copy(&p, &to).unwrap();
            let mut perms = std::fs::metadata(&to).unwrap().permissions();
            #[allow(clippy::permissions_set_readonly_false)]
            perms.set_readonly(false);
            std::fs::set_permissions(&to, perms).unwrap();
        }
    }
}

fn v21() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/lerobot-v21-tiny")
}

#[test]
fn v21_layout_reads_the_same_episodes_and_statistics() {
    let a = LeRobotDataset::open(&fixture()).unwrap();
    let b = LeRobotDataset::open(&v21()).unwrap();
    assert_eq!(b.version, Version::V21);
    assert_eq!(b.tasks, a.tasks);
    assert_eq!(b.num_frames(), a.num_frames());
    for (x, y) in a.episodes.iter().zip(&b.episodes) {
        assert_eq!(
            (x.index, x.length, &x.tasks, x.from_index),
            (y.index, y.length, &y.tasks, y.from_index)
        );
    }
    assert_eq!(b.data_files().len(), 5, "one file per episode");
    assert_eq!(compute_stats(&a).unwrap(), compute_stats(&b).unwrap());
}

#[test]
fn nan_in_state_names_file_episode_and_column() {
    use std::sync::Arc;

    use arrow_array::{Array, FixedSizeListArray, Float32Array, RecordBatch};
    use parquet::arrow::ArrowWriter;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

    let dir = pi0_tests::temp_dir("nands");
    copy_dir(&v21(), &dir);
    let file = dir.join("data/chunk-000/episode_000002.parquet");
    let reader = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&file).unwrap())
        .unwrap()
        .build()
        .unwrap();
    let batches: Vec<RecordBatch> = reader.map(|b| b.unwrap()).collect();
    let schema = batches[0].schema();
    let col = schema.index_of("observation.state").unwrap();
    let state = batches[0]
        .column(col)
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap();
    let mut values: Vec<f32> = state
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .unwrap()
        .values()
        .to_vec();
    values[3 * 8 + 1] = f32::NAN; // frame 3
    let field = match schema.field(col).data_type() {
        arrow_schema::DataType::FixedSizeList(f, _) => f.clone(),
        other => panic!("{other}"),
    };
    let patched = FixedSizeListArray::new(field, 8, Arc::new(Float32Array::from(values)), None);
    let mut columns = batches[0].columns().to_vec();
    columns[col] = Arc::new(patched);
    let batch = RecordBatch::try_new(schema.clone(), columns).unwrap();
    let mut writer =
        ArrowWriter::try_new(std::fs::File::create(&file).unwrap(), schema, None).unwrap();
    writer.write(&batch).unwrap();
    writer.close().unwrap();

    let ds = LeRobotDataset::open(&dir).unwrap();
    let err = compute_stats(&ds).unwrap_err().to_string();
    assert!(
        err.contains("episode_000002.parquet")
            && err.contains("episode 2")
            && err.contains("observation.state")
            && err.contains("frame 3"),
        "{err}"
    );
}

#[test]
fn episode_index_gaps_and_wrong_column_types_are_named() {
    let dir = pi0_tests::temp_dir("gapds");
    copy_dir(&v21(), &dir);
    let eps = dir.join("meta/episodes.jsonl");
    let kept: String = std::fs::read_to_string(&eps)
        .unwrap()
        .lines()
        .filter(|l| !l.contains("\"episode_index\": 2,"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&eps, kept).unwrap();
    let err = LeRobotDataset::open(&dir).unwrap_err().to_string();
    assert!(
        err.contains("gap") && err.contains("expected episode 2, found 3"),
        "{err}"
    );

    // An image column asked for as numbers.
    let ds = LeRobotDataset::open(&v21()).unwrap();
    let err = ds
        .for_each_episode(&["observation.images.image"], |_, _| Ok(()))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("observation.images.image") && err.contains("expected numbers"),
        "{err}"
    );
}
