//! The v3.0 writer: the LeRobot fixture's frames written back out read identically, with the
//! same statistics; bad episodes are refused and nothing is left behind.

use pi0_data::LeRobotDataset;
use pi0_data::frames::{FeatureMapping, FrameStore};
use pi0_data::stats::compute_stats;
use pi0_data::writer::{DatasetSpec, NewEpisode, write_v30};

/// The fixture's two cameras, state and actions in memory.
fn two_camera_store(ds: &LeRobotDataset) -> FrameStore {
    let mut mapping = FeatureMapping::libero();
    mapping.cameras.truncate(2);
    FrameStore::load(ds, &mapping).unwrap()
}

fn fixture_episodes() -> (LeRobotDataset, FrameStore, Vec<NewEpisode>) {
    let ds =
        LeRobotDataset::open(&pi0_tests::shared_dir().join("fixtures/lerobot-v30-tiny")).unwrap();
    let store = two_camera_store(&ds);
    let episodes = pi0_data::writer::episodes_of(&ds, &store);
    (ds, store, episodes)
}

/// Frames, tasks and images of `ds` equal those of `store`.
fn assert_same_frames(ds: &LeRobotDataset, store: &FrameStore) {
    let again = two_camera_store(ds);
    assert_eq!(
        (&again.state, &again.actions, &again.task, &again.images),
        (&store.state, &store.actions, &store.task, &store.images)
    );
}

#[test]
fn written_dataset_reads_back_identically() {
    let (ds, store, episodes) = fixture_episodes();
    let out = pi0_tests::temp_dir("writer").join("copy");
    write_v30(&out, &DatasetSpec::libero(32), &episodes).unwrap();
    let back = LeRobotDataset::open(&out).unwrap();
    assert_eq!(back.tasks, ds.tasks);
    assert_eq!(
        back.info.features.keys().collect::<Vec<_>>(),
        ds.info.features.keys().collect::<Vec<_>>()
    );
    for (a, b) in ds.episodes.iter().zip(&back.episodes) {
        assert_eq!(
            (a.index, a.length, &a.tasks, a.from_index),
            (b.index, b.length, &b.tasks, b.from_index)
        );
    }
    assert_same_frames(&back, &store);
    assert_eq!(compute_stats(&back).unwrap(), compute_stats(&ds).unwrap());
    assert!(out.join("meta/stats.json").exists());
    // Writing over an existing dataset is refused.
    assert!(
        write_v30(&out, &DatasetSpec::libero(32), &episodes)
            .unwrap_err()
            .to_string()
            .contains("already exists")
    );
}

#[test]
fn bad_episodes_are_refused_and_leave_nothing() {
    let (_, _, mut episodes) = fixture_episodes();
    episodes[1].frames[3].action[2] = f32::NAN;
    let out = pi0_tests::temp_dir("writer-bad").join("copy");
    let err = write_v30(&out, &DatasetSpec::libero(32), &episodes)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("episode 1, frame 3") && err.contains("NaN"),
        "{err}"
    );
    assert!(!out.exists());
}

#[test]
fn v21_converts_to_v30_with_the_same_frames() {
    let v21 = LeRobotDataset::open(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/lerobot-v21-tiny"),
    )
    .unwrap();
    let out = pi0_tests::temp_dir("convert").join("v30");
    pi0_data::writer::convert_to_v30(&v21, &out).unwrap();
    let (_, store, _) = fixture_episodes();
    let back = LeRobotDataset::open(&out).unwrap();
    assert_eq!(back.version, pi0_data::Version::V30);
    assert_same_frames(&back, &store);
    assert_eq!(back.info.fps, 10.0);
    assert_eq!(back.info.extra["robot_type"], "panda");
}

#[test]
fn v21_writer_round_trips() {
    let (ds, store, episodes) = fixture_episodes();
    let out = pi0_tests::temp_dir("writer21").join("v21");
    pi0_data::writer::write_v21(&out, &DatasetSpec::libero(32), &episodes).unwrap();
    let back = LeRobotDataset::open(&out).unwrap();
    assert_eq!(back.version, pi0_data::Version::V21);
    assert_eq!(back.data_files().len(), 5);
    assert_same_frames(&back, &store);
    assert_eq!(compute_stats(&back).unwrap(), compute_stats(&ds).unwrap());
    let lines = std::fs::read_to_string(out.join("meta/episodes_stats.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 5);
}

#[test]
fn undecodable_images_are_named() {
    let (_, _, mut episodes) = fixture_episodes();
    episodes[2].frames[0].images[1] = b"not a png".to_vec();
    let out = pi0_tests::temp_dir("writer-img").join("copy");
    let err = write_v30(&out, &DatasetSpec::libero(32), &episodes)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("episode 2") && err.contains("wrist_image") && err.contains("undecodable"),
        "{err}"
    );
    assert!(!out.exists());
}
