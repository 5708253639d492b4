//! The `pi0` binary as a user runs it: exit codes, the closing parity line, error messages.

use std::path::{Path, PathBuf};
use std::process::Command;

fn pi0() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pi0"))
}

fn shared() -> PathBuf {
    std::env::var("PI0_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

fn run(cmd: &mut Command) -> (i32, String, String) {
    let out = cmd.output().expect("pi0 runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn parity_on_the_fixture_exits_zero_with_the_closing_line() {
    let fixture = shared().join("fixtures/pi0-tiny");
    let (code, out, err) = run(pi0().args(["parity", "--fixture"]).arg(&fixture));
    assert_eq!(code, 0, "{out}\n{err}");
    let last = out.trim_end().lines().last().unwrap();
    assert!(
        last.starts_with("parity: ") && last.ends_with(" passed, 0 failed"),
        "{last}"
    );
    // Too tight a tolerance fails, with exit status 1.
    let (code, out, _) = run(pi0()
        .args(["parity", "--tolerance", "1e-10", "--fixture"])
        .arg(&fixture));
    assert_eq!(code, 1);
    assert!(!out.trim_end().ends_with(" 0 failed"));
}

#[test]
fn sample_prints_a_chunk_of_the_model_shape() {
    let fixture = shared().join("fixtures/pi0-tiny");
    let (code, out, err) = run(pi0()
        .args(["sample", "--checkpoint"])
        .arg(fixture.join("checkpoint"))
        .arg("--obs")
        .arg(fixture.join("inputs.safetensors")));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let chunk = v["actions"].as_array().unwrap();
    assert_eq!(chunk.len(), 2);
    assert_eq!(chunk[0].as_array().unwrap().len(), 10);
    assert_eq!(chunk[0][0].as_array().unwrap().len(), 12);

    let (code, out, err) = run(pi0().args(["sample", "--checkpoint", "builtin:tiny"]));
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("\"actions\""));
}

#[test]
fn info_reports_layout_and_parameters() {
    let ckpt = shared().join("fixtures/pi0-tiny/checkpoint");
    let (code, out, err) = run(pi0().args(["info", "--checkpoint"]).arg(&ckpt));
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("layout: lerobot"), "{out}");
    assert!(out.contains("all 106 model parameters present"), "{out}");
    // 593 852 in LeRobot's count includes the two lm_heads (98 304 + 49 152).
    assert!(out.contains("446396"), "{out}");
}

#[test]
fn bad_input_is_a_message_not_a_panic() {
    let (code, _, err) = run(pi0().args(["info", "--checkpoint", "/nonexistent/ckpt"]));
    assert_eq!(code, 2);
    assert!(
        err.contains("/nonexistent/ckpt/config.json") && !err.contains("panicked"),
        "{err}"
    );
    let (code, _, err) = run(pi0().args(["sample", "--checkpoint", "builtin:huge"]));
    assert_eq!(code, 2);
    assert!(err.contains("unknown model preset `huge`"), "{err}");
    let (code, _, err) =
        run(pi0().args(["sample", "--checkpoint", "builtin:tiny", "--backend", "tpu"]));
    assert_eq!(code, 2);
    assert!(err.contains("unknown backend `tpu`"), "{err}");
}

#[test]
fn sample_from_a_saved_checkpoint_with_prompt_and_png() {
    use burn::tensor::{DType, Device};
    let dir = std::env::temp_dir().join(format!("pi0-cli-json-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // Our own checkpoint folder: model.safetensors (openpi layout) + pi0.toml + tokenizer.json.
    let fixture = shared().join("fixtures/pi0-tiny/checkpoint");
    let (model, _) = pi0_model::load_pretrained(&fixture, &Device::flex(), DType::F32).unwrap();
    pi0_model::save_pretrained(&model, &dir, pi0_model::CheckpointLayout::OpenPi).unwrap();
    pi0_model::tokenizer::word_level_tokenizer(&["pick", "up", "the", "bowl"])
        .unwrap()
        .save(dir.join("tokenizer.json"), false)
        .unwrap();
    image::RgbImage::from_pixel(64, 48, image::Rgb([200, 30, 30]))
        .save(dir.join("cam0.png"))
        .unwrap();
    std::fs::write(
        dir.join("obs.json"),
        r#"{"prompt": "pick up the bowl", "state": [0.1, -0.2, 0.3], "images": ["cam0.png", null]}"#,
    )
    .unwrap();
    let out_path = dir.join("chunk.json");
    let (code, _, err) = run(pi0()
        .args(["sample", "--checkpoint"])
        .arg(&dir)
        .arg("--obs")
        .arg(dir.join("obs.json"))
        .arg("--out")
        .arg(&out_path));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(v["actions"][0].as_array().unwrap().len(), 10);

    // A state longer than the model takes is refused with the file named.
    std::fs::write(
        dir.join("bad.json"),
        r#"{"prompt": "x", "state": [0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0], "images": []}"#,
    )
    .unwrap();
    let (code, _, err) = run(pi0()
        .args(["sample", "--checkpoint"])
        .arg(&dir)
        .arg("--obs")
        .arg(dir.join("bad.json")));
    assert_eq!(code, 2);
    assert!(
        err.contains("bad.json") && err.contains("17 values"),
        "{err}"
    );
}

#[test]
fn dataset_info_and_stats() {
    let ds = shared().join("fixtures/lerobot-v30-tiny");
    let (code, out, err) = run(pi0().args(["dataset", "info"]).arg(&ds));
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("version: v3.0")
            && out.contains("frames: 106")
            && out.contains("observation.state"),
        "{out}"
    );
    let (code, out, err) = run(pi0().args(["dataset", "stats"]).arg(&ds));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["action"]["count"][0], 106);
    assert_eq!(
        v["observation.images.image"]["mean"]
            .as_array()
            .unwrap()
            .len(),
        3
    );
    let (code, _, err) = run(pi0().args(["dataset", "info", "/nonexistent/ds"]));
    assert_eq!(code, 2);
    assert!(err.contains("/nonexistent/ds/meta/info.json"), "{err}");
}

#[test]
fn train_resume_plot_and_sample_the_result() {
    let dir = std::env::temp_dir().join(format!("pi0-cli-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run_dir = dir.join("run");
    let (code, out, err) = run(pi0().args(["train", "--steps", "3", "--run"]).arg(&run_dir));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["step"], 3);
    assert!(v["val_action_mse"].as_f64().unwrap().is_finite());
    // Running again without --resume would overwrite the run: refused with the way out named.
    let (code, _, err) = run(pi0().args(["train", "--steps", "3", "--run"]).arg(&run_dir));
    assert_eq!(code, 2);
    assert!(err.contains("--resume"), "{err}");
    let (code, out, err) = run(pi0()
        .args(["train", "--resume", "--steps", "5", "--run"])
        .arg(&run_dir));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(
        (v["step"].as_u64(), v["steps_run"].as_u64()),
        (Some(5), Some(2))
    );

    let (code, out, err) = run(pi0().arg("plot").arg(&run_dir));
    assert_eq!(code, 0, "{err}");
    let png = PathBuf::from(out.trim());
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (1000, 900));

    let ckpt = run_dir.join("checkpoints/step_00000005");
    std::fs::write(
        dir.join("obs.json"),
        r#"{"prompt": "push the block away", "state": [0.1, -0.2, 0.3, 0, 0, 0, 0.5, 0.5], "images": [null, null]}"#,
    )
    .unwrap();
    let (code, out, err) = run(pi0()
        .args(["sample", "--checkpoint"])
        .arg(&ckpt)
        .arg("--obs")
        .arg(dir.join("obs.json")));
    assert_eq!(code, 0, "{err}");
    assert!(out.contains('['), "{out}");

    // An unknown recipe field is named.
    std::fs::write(dir.join("bad.toml"), "name = \"x\"\nlearning_rate = 1\n").unwrap();
    let (code, _, err) = run(pi0()
        .args(["train", "--recipe"])
        .arg(dir.join("bad.toml"))
        .arg("--run")
        .arg(dir.join("bad")));
    assert_eq!(code, 2);
    assert!(
        err.contains("bad.toml") && err.contains("learning_rate"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn steer_collect_and_decode_round_trip_the_prompt() {
    let dir = std::env::temp_dir().join(format!("pi0-cli-steer-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run_dir = dir.join("run");
    let (code, _, err) = run(pi0().args(["train", "--steps", "2", "--run"]).arg(&run_dir));
    assert_eq!(code, 0, "{err}");
    let ckpt = run_dir.join("checkpoints/step_00000002");
    let latent = dir.join("a.safetensors");
    let (code, out, err) = run(pi0()
        .args(["steer", "collect", "--checkpoint"])
        .arg(&ckpt)
        .arg("--dataset")
        .arg(run_dir.join("dataset"))
        .args([
            "--task",
            "push the block away",
            "--episodes",
            "3",
            "--frames",
            "0..4",
            "--out",
        ])
        .arg(&latent));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["frames"], 12);
    let (code, out, err) = run(pi0()
        .args(["steer", "decode", "--layer", "0", "--checkpoint"])
        .arg(&ckpt)
        .arg("--latent")
        .arg(&latent));
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["ids"], v["prompt_ids"]);
    assert!(v["text"].as_str().unwrap().contains("push the block away"));
    // A layer the model does not have is named.
    let (code, _, err) = run(pi0()
        .args(["steer", "decode", "--layer", "9", "--checkpoint"])
        .arg(&ckpt)
        .arg("--latent")
        .arg(&latent));
    assert_eq!(code, 2);
    assert!(err.contains("layer 9"), "{err}");

    // The single-layer sweep in LIBERO: baseline, all layers, then each layer asked for.
    let sweep = |layers: &str| {
        let mut c = pi0();
        c.args(["steer", "sweep", "--a"])
            .arg(&latent)
            .arg("--b")
            .arg(&latent)
            .args(["--layers", layers, "--suite", "libero_goal", "--tasks", "1"])
            .args(["--trials", "1", "--max-steps", "3", "--checkpoint"])
            .arg(&ckpt)
            .arg("--out")
            .arg(dir.join("sweep"));
        run(&mut c)
    };
    let (code, out, err) = sweep("1");
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("| 1 | 0.0 % (0/1) |"), "{out}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sweep/sweep.json")).unwrap())
            .unwrap();
    let layers: Vec<&str> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["layer"].as_str().unwrap())
        .collect();
    assert_eq!(layers, ["none", "all", "1"]);
    assert!(image::open(dir.join("sweep/sweep.png")).is_ok());
    let (code, _, err) = sweep("1-9");
    assert_eq!(code, 2);
    assert!(err.contains("layer 2 out of range"), "{err}");

    // Experiment presets, resolved per task: blank + the task's own latent (libero_goal task 1
    // is base task 11), and the errors a user can make.
    let latents = dir.join("latents");
    std::fs::create_dir_all(&latents).unwrap();
    std::fs::copy(&latent, latents.join("11.safetensors")).unwrap();
    let eval = |steer: &str, with_latents: bool| {
        let mut c = pi0();
        c.args([
            "eval",
            "--suite",
            "libero_goal",
            "--tasks",
            "1",
            "--trials",
            "1",
        ])
        .args(["--max-steps", "3", "--steer", steer, "--checkpoint"])
        .arg(&ckpt)
        .arg("--out")
        .arg(dir.join(format!("eval-{steer}")));
        if with_latents {
            c.arg("--latents").arg(&latents);
        }
        run(&mut c)
    };
    let (code, out, err) = eval("blank_latent", true);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("0.0 % (0/1)"), "{out}");
    let (code, _, err) = eval("blank_latent", false);
    assert_eq!(code, 2);
    assert!(err.contains("--latents"), "{err}");
    let (code, _, err) = eval("libero_ood_tli", true);
    assert_eq!(code, 2);
    assert!(err.contains("put the bowl on the stove"), "{err}");
    let (code, _, err) = eval("tli_everywhere", true);
    assert_eq!(code, 2);
    assert!(err.contains("libero_ood_switch"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demos_from_the_scripted_expert_form_a_trainable_dataset() {
    let dir = std::env::temp_dir().join(format!("pi0-cli-demos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let generate = |tasks: &str, episodes: &str, out: &Path| {
        run(pi0()
            .args([
                "demos",
                "generate",
                "--suite",
                "libero_goal",
                "--tasks",
                tasks,
            ])
            .args(["--episodes", episodes, "--image-size", "32", "--out"])
            .arg(out))
    };
    let one = dir.join("one");
    let (code, _, err) = generate("1", "1", &one);
    assert_eq!(code, 0, "{err}");
    // An interrupted run left start 0 staged: a rerun keeps it and rolls out start 1 only.
    let ds = dir.join("demos");
    let staging = dir.join("demos.partial");
    std::fs::create_dir_all(&staging).unwrap();
    std::fs::rename(&one, staging.join("libero_goal_001_000")).unwrap();
    let (code, out, err) = generate("1", "2", &ds);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("1 demos staged by an earlier run"), "{err}");
    assert!(
        !staging.exists(),
        "the staging folder is removed at the end"
    );
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["episodes"], 2);
    assert!(v["frames"].as_u64().unwrap() > 50, "{v}");
    let (code, out, err) = run(pi0().args(["dataset", "info"]).arg(&ds));
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("put the bowl on the stove"), "{out}");
    assert!(
        out.contains("observation.images.wrist_image   image    [32, 32, 3]"),
        "{out}"
    );
    // A fresh run folder on a real dataset trains (the run folder is created).
    let recipe = dir.join("recipe.toml");
    let tiny = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/train_tiny.toml"),
    )
    .unwrap();
    std::fs::write(&recipe, tiny.replace("episodes = 16", "episodes = 1")).unwrap();
    let (code, out, err) = run(pi0()
        .args(["train", "--steps", "1", "--recipe"])
        .arg(&recipe)
        .arg("--dataset")
        .arg(&ds)
        .arg("--run")
        .arg(dir.join("run")));
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("\"step\":1"), "{out}");
    // The drawer task is not pick-and-place: refused before anything is rolled out.
    let (code, _, err) = generate("1,0", "1", &dir.join("refused"));
    assert_eq!(code, 2);
    assert!(err.contains("pick-and-place"), "{err}");
    assert!(!dir.join("refused").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
