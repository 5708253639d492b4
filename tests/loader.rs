//! The training loader on the LeRobot-written fixture: action chunks, epoch-exact shuffling,
//! determinism and resume, normalisation, and batches the model trains on.

use std::sync::Arc;

use burn::tensor::Device;
use pi0_data::LeRobotDataset;
use pi0_data::frames::{FeatureMapping, FrameStore};
use pi0_data::loader::{Loader, LoaderConfig, Normalization};
use pi0_data::norm::{NormMode, NormStats};
use pi0_data::stats::compute_stats;
use pi0_data::transforms::Augment;

fn dataset() -> LeRobotDataset {
    LeRobotDataset::open(&pi0_tests::shared_dir().join("fixtures/lerobot-v30-tiny")).unwrap()
}

fn two_cameras() -> FeatureMapping {
    let mut m = FeatureMapping::libero();
    m.cameras.truncate(2);
    m
}

fn config(batch: usize, threads: usize) -> LoaderConfig {
    LoaderConfig {
        horizon: 8,
        image_size: 32,
        state_dim: 8,
        action_dim: 8,
        threads,
        augment: vec![
            Some(Augment {
                crop_rotate: true,
                color: true,
            }),
            Some(Augment {
                crop_rotate: false,
                color: true,
            }),
        ],
        ..LoaderConfig::pi0_libero(batch, 3, false)
    }
}

#[test]
fn chunks_repeat_the_last_action_past_the_episode_end() {
    let store = FrameStore::load(&dataset(), &two_cameras()).unwrap();
    assert_eq!(
        (store.len(), store.state_dim, store.action_dim),
        (106, 8, 7)
    );
    // Episode 0 has 20 frames: frame 17's chunk of 5 runs 2 frames past the end.
    let (chunk, pad) = store.action_chunk(17, 5);
    assert_eq!(pad, [false, false, false, true, true]);
    assert_eq!(&chunk[..7], &store.actions[17 * 7..18 * 7]);
    assert_eq!(&chunk[3 * 7..4 * 7], &store.actions[19 * 7..20 * 7]);
    assert_eq!(&chunk[4 * 7..], &store.actions[19 * 7..20 * 7]);
    assert_eq!(store.task[20], "open the middle drawer of the cabinet");
}

#[test]
fn every_frame_once_per_epoch_and_batches_are_reproducible() {
    let store = Arc::new(FrameStore::load(&dataset(), &two_cameras()).unwrap());
    let loader = Loader::new(store.clone(), config(10, 2)).unwrap();
    // 106 frames at batch 10: steps 0..=10 cover epoch 0 and 4 frames of epoch 1.
    let mut seen: Vec<usize> = (0..11).flat_map(|s| loader.batch_frames(s)).collect();
    let epoch1 = seen.split_off(106);
    seen.sort();
    assert_eq!(seen, (0..106).collect::<Vec<_>>());
    assert_eq!(epoch1, loader.epoch_order(1)[..4]);
    assert_ne!(loader.epoch_order(0), loader.epoch_order(1));

    // Same step → same batch, whatever the thread count; a resumed stream continues exactly.
    let a = loader.load_batch(4).unwrap();
    let b = Loader::new(store.clone(), config(10, 1))
        .unwrap()
        .load_batch(4)
        .unwrap();
    assert_eq!(a, b);
    let stream = Arc::new(Loader::new(store, config(10, 3)).unwrap()).stream(4);
    assert_eq!(stream.recv().unwrap().unwrap(), a);
    assert_eq!(
        stream.recv().unwrap().unwrap(),
        loader.load_batch(5).unwrap()
    );
    assert_eq!(a.images[0].len(), 10 * 3 * 32 * 32);
    assert!(a.images.iter().flatten().all(|v| (-1.0..=1.0).contains(v)));
}

#[test]
fn normalised_padded_batches_train_the_tiny_model() {
    let ds = dataset();
    let stats = compute_stats(&ds).unwrap();
    let store = Arc::new(FrameStore::load(&ds, &two_cameras()).unwrap());
    let mut cfg = config(4, 2);
    cfg.normalization = Some(Normalization {
        state: NormStats::from_stats(&stats["observation.state"].0),
        actions: NormStats::from_stats(&stats["action"].0),
        mode: NormMode::ZScore,
    });
    let loader = Loader::new(store.clone(), cfg.clone()).unwrap();
    let batch = loader.load_batch(0).unwrap();
    let f = batch.frames[0];
    let n = cfg.normalization.as_ref().unwrap();
    let want = (store.state(f)[2] - n.state.mean[2]) / (n.state.std[2] + 1e-6);
    assert!((batch.state[2] - want).abs() < 1e-6);
    // The 8th action dimension is padding.
    assert!(batch.actions.chunks(8).all(|row| row[7] == 0.0));

    let words: Vec<&str> = ds.tasks.iter().flat_map(|t| t.split(' ')).collect();
    let tokenizer = pi0_model::PromptTokenizer::new(
        pi0_model::tokenizer::word_level_tokenizer(&words).unwrap(),
        2,
        16,
    );
    let device = Device::flex();
    let model = pi0_model::Pi0Config::tiny().init(&device);
    let b = batch.to_batch(&tokenizer, 16, 32, &device).unwrap();
    model.check_observation(&b.obs).unwrap();
    let noise = model.sample_noise(4, &device);
    let loss = model
        .compute_loss(&b.obs, b.actions, noise, &[0.3, 0.5, 0.7, 0.9])
        .into_scalar::<f32>();
    assert!(loss.is_finite() && loss > 0.0);
}

#[test]
fn mismatched_inputs_are_refused_before_any_batch() {
    let ds = dataset();
    let mut bad = two_cameras();
    bad.state = "observation.joints".into();
    let err = FrameStore::load(&ds, &bad).unwrap_err().to_string();
    assert!(
        err.contains("observation.joints") && err.contains("info.json"),
        "{err}"
    );
    let store = Arc::new(FrameStore::load(&ds, &two_cameras()).unwrap());
    let mut cfg = config(4, 1);
    cfg.action_dim = 6;
    let err = Loader::new(store, cfg).unwrap_err().to_string();
    assert!(err.contains("exceed"), "{err}");
}

#[test]
fn delta_actions_and_rotation() {
    let store = Arc::new(FrameStore::load(&dataset(), &two_cameras()).unwrap());
    let plain = Loader::new(store.clone(), config(4, 1))
        .unwrap()
        .load_batch(2)
        .unwrap();
    let mut cfg = config(4, 1);
    cfg.delta_action_dims = Some(6);
    let delta = Loader::new(store.clone(), cfg)
        .unwrap()
        .load_batch(2)
        .unwrap();
    let f = plain.frames[0];
    for j in 0..8 {
        let want = if j < 6 {
            plain.actions[j] - store.state(f)[j]
        } else {
            plain.actions[j]
        };
        assert!((delta.actions[j] - want).abs() < 1e-6, "dim {j}");
    }
    let mut cfg = config(4, 1);
    cfg.augment = vec![None, None];
    let upright = Loader::new(store.clone(), cfg.clone())
        .unwrap()
        .load_batch(0)
        .unwrap();
    cfg.rotate_180 = true;
    let rotated = Loader::new(store, cfg).unwrap().load_batch(0).unwrap();
    let px = 32 * 32;
    // Pixel (0, 0) of channel 0 becomes pixel (31, 31).
    assert_eq!(rotated.images[0][px - 1], upright.images[0][0]);
    let _ = pi0_data::loader::LoaderConfig::pi0_libero(32, 0, true);
}
