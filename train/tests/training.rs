//! The training loop end to end on the tiny model and the synthetic dataset: it learns, resumes
//! bit-identically, survives an interrupted save, keeps frozen weights frozen under LoRA, and
//! refuses bad input before the first step.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor};
use pi0_model::device::Backend;
use pi0_train::checkpoint::{latest_checkpoint, list_checkpoints};
use pi0_train::{Recipe, RunOptions, Trainer};

fn temp_dir(name: &str) -> PathBuf {
    let base = std::env::var("CARGO_TARGET_TMPDIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| std::env::temp_dir());
    let dir = base.join(format!("pi0-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The tiny recipe cut down to a few quick steps.
fn quick_recipe(steps: u64) -> Recipe {
    let mut r = Recipe::load("builtin:tiny").unwrap();
    r.data.batch_size = 4;
    r.data.augment = true;
    r.train.steps = steps;
    r.train.log_every = 1;
    r.schedule.warmup_steps = 2;
    r.schedule.decay_steps = 10;
    r.checkpoint.every = 3;
    r.checkpoint.keep = 5;
    r.validation.episodes = 4;
    r.validation.every = 3;
    r.validation.batches = 1;
    r
}

fn options(run_dir: &Path, resume: bool, device: Device) -> RunOptions {
    RunOptions {
        run_dir: run_dir.to_path_buf(),
        resume,
        init: None,
        dataset: None,
        steps: None,
        device,
        progress: false,
    }
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every float parameter's values by path.
fn weights<M: Module>(m: &M) -> BTreeMap<String, Vec<f32>> {
    struct V(Vec<String>, BTreeMap<String, Vec<f32>>);
    impl ModuleVisitor for V {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.0.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.0.pop();
        }
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let v = p
                .val()
                .into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .unwrap();
            self.1.insert(self.0.join("."), v);
        }
    }
    let mut v = V(Vec::new(), BTreeMap::new());
    m.visit(&mut v);
    v.1
}

#[test]
fn the_tiny_model_learns_the_synthetic_task() {
    let mut recipe = Recipe::load("builtin:tiny").unwrap();
    recipe.train.steps = 1000;
    recipe.schedule.decay_steps = 1000;
    recipe.checkpoint.every = 1000;
    recipe.validation.every = 1000;
    let dir = temp_dir("learns");
    let mut t = Trainer::prepare(recipe, options(&dir, false, Device::flex())).unwrap();
    let (loss0, mse0) = t.validate().unwrap().unwrap();
    let summary = t.run().unwrap();
    let (loss, mse) = t.validate().unwrap().unwrap();
    eprintln!("held out: loss {loss0:.4} → {loss:.4}, sampled-action MSE {mse0:.4} → {mse:.4}");
    assert_eq!(summary.steps, 1000);
    assert!(
        loss0 > 0.5 && mse0 > 0.5,
        "an untrained model should not fit: {loss0} {mse0}"
    );
    assert!(loss < 0.08, "held-out loss {loss}");
    assert!(mse < 0.05, "held-out sampled-action MSE {mse}");
    // The exported checkpoint is what `pi0 sample` loads, and gives the same model.
    let ckpt = summary.checkpoint.unwrap();
    let (loaded, _) =
        pi0_model::checkpoint::load_pretrained(&ckpt, &Device::flex(), burn::tensor::DType::F32)
            .unwrap();
    assert_eq!(weights(&loaded), weights(&t.inference_model()));
    assert!(ckpt.join("tokenizer.json").exists() && ckpt.join("norm_stats.json").exists());
    let metrics = pi0_train::metrics::read_metrics(&dir.join("metrics.jsonl")).unwrap();
    assert_eq!(
        metrics
            .iter()
            .filter(|r| matches!(r, pi0_train::metrics::Record::Val { .. }))
            .count(),
        2
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn check_resume_is_exact(device: Device, name: &str) {
    let straight = temp_dir(&format!("straight-{name}"));
    let mut t =
        Trainer::prepare(quick_recipe(6), options(&straight, false, device.clone())).unwrap();
    t.run().unwrap();

    let split = temp_dir(&format!("split-{name}"));
    let mut t = Trainer::prepare(quick_recipe(3), options(&split, false, device.clone())).unwrap();
    t.run().unwrap();
    drop(t);
    let mut opts = options(&split, true, device.clone());
    opts.steps = Some(6);
    let mut t = Trainer::prepare(quick_recipe(3), opts).unwrap();
    assert_eq!(t.step, 3);
    t.run().unwrap();

    let a = straight.join("checkpoints/step_00000006");
    let b = split.join("checkpoints/step_00000006");
    // The trained module and the EMA, as Burn records, are byte-identical.
    for file in ["state/model.bpk", "state/ema.bpk"] {
        assert!(
            read(&a.join(file)) == read(&b.join(file)),
            "{name}: {file} differs after resuming"
        );
    }
    // The export holds the same tensors (the file's header order may differ).
    let load = |d: &Path| {
        let (m, _) =
            pi0_model::checkpoint::load_pretrained(d, &Device::flex(), burn::tensor::DType::F32)
                .unwrap();
        weights(&m)
    };
    assert!(
        load(&a) == load(&b),
        "{name}: exported weights differ after resuming"
    );
    // The optimiser states (whose record order follows a hash map) act identically: one more
    // step from each gives the same weights.
    for run in [&straight, &split] {
        let mut opts = options(run, true, device.clone());
        opts.steps = Some(7);
        Trainer::prepare(quick_recipe(3), opts)
            .unwrap()
            .run()
            .unwrap();
    }
    let (a, b) = (
        straight.join("checkpoints/step_00000007"),
        split.join("checkpoints/step_00000007"),
    );
    assert!(
        read(&a.join("state/model.bpk")) == read(&b.join("state/model.bpk")),
        "{name}: optimiser states differ"
    );
    // One metrics line per step, none repeated.
    let steps: Vec<u64> = pi0_train::metrics::read_metrics(&split.join("metrics.jsonl"))
        .unwrap()
        .iter()
        .filter(|r| matches!(r, pi0_train::metrics::Record::Train { .. }))
        .map(|r| r.step())
        .collect();
    assert_eq!(steps, [1, 2, 3, 4, 5, 6, 7]);
    let _ = std::fs::remove_dir_all(&straight);
    let _ = std::fs::remove_dir_all(&split);
}

#[test]
fn a_resumed_run_gives_the_same_weights_on_flex() {
    check_resume_is_exact(Device::flex(), "flex");
}

#[test]
fn a_resumed_run_gives_the_same_weights_on_ndarray() {
    match Backend::NdArray.device(0) {
        Ok(device) => check_resume_is_exact(device, "ndarray"),
        Err(e) => panic!("the workspace tests build ndarray: {e}"),
    }
}

#[test]
fn an_interrupted_save_leaves_the_previous_checkpoint_loadable() {
    let dir = temp_dir("atomic");
    let mut t = Trainer::prepare(quick_recipe(3), options(&dir, false, Device::flex())).unwrap();
    t.run().unwrap();
    drop(t);
    // A save killed half-way: a temporary folder with a torn model file and no train state.
    let torn = dir.join("checkpoints/.step_00000006.tmp-99999");
    std::fs::create_dir_all(torn.join("state")).unwrap();
    let whole = read(&dir.join("checkpoints/step_00000003/model.safetensors"));
    std::fs::write(torn.join("model.safetensors"), &whole[..whole.len() / 2]).unwrap();
    // So is a step folder without its train_state.json (the state is written last).
    std::fs::create_dir_all(dir.join("checkpoints/step_00000009")).unwrap();
    let (step, latest) = latest_checkpoint(&dir.join("checkpoints"))
        .unwrap()
        .unwrap();
    assert_eq!(step, 3);
    pi0_model::checkpoint::load_pretrained(&latest, &Device::flex(), burn::tensor::DType::F32)
        .unwrap();
    let mut opts = options(&dir, true, Device::flex());
    opts.steps = Some(6);
    let mut t = Trainer::prepare(quick_recipe(3), opts).unwrap();
    assert_eq!(t.step, 3);
    t.run().unwrap();
    assert!(
        !torn.exists(),
        "temporary folders of interrupted saves are cleaned up"
    );
    let steps: Vec<u64> = list_checkpoints(&dir.join("checkpoints"))
        .unwrap()
        .iter()
        .map(|c| c.0)
        .collect();
    assert_eq!(steps, [3, 6]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn keep_last_k_checkpoints() {
    let dir = temp_dir("keep");
    let mut r = quick_recipe(7);
    r.checkpoint.every = 2;
    r.checkpoint.keep = 2;
    let mut t = Trainer::prepare(r, options(&dir, false, Device::flex())).unwrap();
    t.run().unwrap();
    let steps: Vec<u64> = list_checkpoints(&dir.join("checkpoints"))
        .unwrap()
        .iter()
        .map(|c| c.0)
        .collect();
    assert_eq!(steps, [6, 7]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lora_trains_only_the_adapters() {
    let dir = temp_dir("lora");
    let mut r = quick_recipe(3);
    r.lora = Some(pi0_train::recipe::LoraSection {
        vlm_rank: 2,
        vlm_alpha: 4.0,
        expert_rank: 4,
        expert_alpha: 4.0,
    });
    let mut t = Trainer::prepare(r, options(&dir, false, Device::flex())).unwrap();
    let before = weights(&t.model);
    t.run().unwrap();
    let after = weights(&t.model);
    assert_eq!(
        before.keys().collect::<Vec<_>>(),
        after.keys().collect::<Vec<_>>()
    );
    let mut adapters = 0;
    for (path, b) in &before {
        let a = &after[path];
        if path.contains(".lora.") {
            adapters += 1;
            assert!(
                path.starts_with("vlm.layers.") || path.starts_with("expert.layers."),
                "{path}"
            );
            // Of the last VLM layer only K and V reach the expert; the rest feeds nothing.
            let unreached = path.starts_with("vlm.layers.1.")
                && !(path.contains("k_proj") || path.contains("v_proj"));
            if path.ends_with(".b") && !unreached {
                assert!(a != b, "{path}: adapter factor did not train");
            }
        } else {
            assert!(a == b, "{path}: a frozen weight changed");
        }
    }
    // 7 linear layers per Gemma layer, 2 layers, 2 stacks, two factors each.
    assert_eq!(adapters, 7 * 2 * 2 * 2);
    // The export merges the adapters, and sampling loads it as a plain model.
    let ckpt = dir.join("checkpoints/step_00000003");
    let (loaded, _) =
        pi0_model::checkpoint::load_pretrained(&ckpt, &Device::flex(), burn::tensor::DType::F32)
            .unwrap();
    let merged = weights(&t.inference_model());
    assert_eq!(weights(&loaded), merged);
    assert!(merged.keys().all(|k| !k.contains(".lora.")));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn freezing_the_vlm_trains_only_the_expert_and_heads() {
    let dir = temp_dir("freeze");
    let mut r = quick_recipe(2);
    r.freeze.vlm = true;
    let mut t = Trainer::prepare(r, options(&dir, false, Device::flex())).unwrap();
    let before = weights(&t.model);
    t.run().unwrap();
    let after = weights(&t.model);
    for (path, b) in &before {
        let frozen = ["vision.", "projector.", "vlm."]
            .iter()
            .any(|p| path.starts_with(p));
        if frozen {
            assert!(&after[path] == b, "{path} changed");
        }
    }
    assert!(
        after["expert.layers.0.mlp.gate_proj.weight"]
            != before["expert.layers.0.mlp.gate_proj.weight"]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_is_refused_before_any_step() {
    // An unknown recipe field names itself.
    let text = Recipe::load("builtin:tiny")
        .unwrap()
        .to_toml_string()
        .replace("[optim]", "[optim]\nmomentum = 0.9");
    let err = Recipe::from_toml_str(&text, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bad.toml") && err.contains("momentum"),
        "{err}"
    );
    // A schedule that cannot work.
    let mut r = quick_recipe(3);
    r.schedule.decay_steps = 1;
    assert!(r.validate().unwrap_err().contains("decay_steps"));

    // A dataset wider than the model.
    let dir = temp_dir("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let mut config = pi0_model::Pi0Config::tiny();
    config.max_action_dim = 4;
    let config_path = dir.join("narrow.toml");
    std::fs::write(&config_path, config.to_toml_string()).unwrap();
    let mut r = quick_recipe(3);
    r.model.preset = None;
    r.model.config = Some(config_path);
    let err = Trainer::prepare(r, options(&dir.join("narrow"), false, Device::flex()))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("exceed") && err.contains("(8, 7)"), "{err}");

    // A checkpoint of another config as --init.
    let run = dir.join("first");
    let mut t = Trainer::prepare(quick_recipe(1), options(&run, false, Device::flex())).unwrap();
    t.run().unwrap();
    let mut wide = pi0_model::Pi0Config::tiny();
    wide.expert.width = 48;
    let wide_path = dir.join("wide.toml");
    std::fs::write(&wide_path, wide.to_toml_string()).unwrap();
    let mut r = quick_recipe(3);
    r.model.preset = None;
    r.model.config = Some(wide_path);
    let mut opts = options(&dir.join("second"), false, Device::flex());
    opts.init = Some(run.join("checkpoints/step_00000001"));
    let err = Trainer::prepare(r, opts).err().unwrap().to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("shape"),
        "{err}"
    );
    assert!(!dir.join("second/checkpoints").exists());

    // An existing run is not overwritten without --resume; a changed recipe is refused on it.
    let err = Trainer::prepare(quick_recipe(1), options(&run, false, Device::flex()))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("--resume"), "{err}");
    let mut changed = quick_recipe(1);
    changed.optim.weight_decay = 0.5;
    let err = Trainer::prepare(changed, options(&run, true, Device::flex()))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("recipe differs"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn gradient_accumulation_equals_the_whole_batch() {
    let run = |accum: usize, name: &str| {
        let dir = temp_dir(name);
        let mut r = quick_recipe(2);
        r.train.grad_accum = accum;
        r.train.ema_decay = None;
        r.validation.episodes = 0;
        let mut t = Trainer::prepare(r, options(&dir, false, Device::flex())).unwrap();
        t.run().unwrap();
        let w = weights(&t.model);
        let _ = std::fs::remove_dir_all(&dir);
        w
    };
    let (whole, split) = (run(1, "accum1"), run(2, "accum2"));
    let mut worst = 0.0f32;
    for (path, a) in &whole {
        let b = &split[path];
        let scale = a.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
        for (x, y) in a.iter().zip(b) {
            worst = worst.max((x - y).abs() / scale);
        }
    }
    // Same samples, same noise, same augmentation: only the summation order differs.
    assert!(worst < 1e-4, "largest relative difference {worst}");
    assert!(whole != split || worst == 0.0);
}

#[test]
fn init_starts_from_a_checkpoint() {
    let dir = temp_dir("init");
    let first = dir.join("first");
    let mut t = Trainer::prepare(quick_recipe(2), options(&first, false, Device::flex())).unwrap();
    t.run().unwrap();
    let ckpt = first.join("checkpoints/step_00000002");
    let mut r = quick_recipe(1);
    r.model.preset = None;
    let mut opts = options(&dir.join("second"), false, Device::flex());
    opts.init = Some(ckpt.clone());
    let t = Trainer::prepare(r, opts).unwrap();
    let (saved, _) =
        pi0_model::checkpoint::load_pretrained(&ckpt, &Device::flex(), burn::tensor::DType::F32)
            .unwrap();
    assert_eq!(
        weights(&t.model),
        weights(&saved),
        "the run starts from the checkpoint's weights"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
