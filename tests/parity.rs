//! The reference fixture (LeRobot's own π0 at random weights) recomputed on the CPU backend.

use burn::tensor::Device;
use pi0_model::parity::run_parity;

#[test]
fn lerobot_fixture_matches_on_flex() {
    let report = run_parity(&pi0_tests::pi0_tiny_fixture(), &Device::flex(), 1e-4).unwrap();
    let text = report.render();
    println!("{text}");
    assert_eq!(report.failed(), 0, "{text}");
    // Everything the issue names is among the compared tensors.
    let names: Vec<&str> = report.rows.iter().map(|r| r.name.as_str()).collect();
    for must in [
        "image_emb_0",
        "prefix_embs",
        "train_prefix_hidden",
        "train_suffix_hidden",
        "prefix_k_cache",
        "prefix_v_cache",
        "train_v_t",
        "train_loss_elementwise",
        "train_loss_mean",
        "sample_x_t",
        "sample_actions",
        "sample_suffix_hidden",
        "grad:unreached-params",
    ] {
        assert!(names.contains(&must), "{must} not compared");
    }
    assert!(
        names
            .iter()
            .filter(|n| n.starts_with("grad:model."))
            .count()
            >= 90
    );
    assert!(text.ends_with(&format!("parity: {} passed, 0 failed", report.passed())));
    assert!(
        report.skipped.is_empty(),
        "not recomputed: {:?}",
        report.skipped
    );
}

/// The deprecated ndarray backend, when compiled in (`--features ndarray`).
#[cfg(feature = "ndarray")]
#[test]
fn lerobot_fixture_matches_on_ndarray() {
    let device = pi0_model::device::Backend::NdArray.device(0).unwrap();
    let report = run_parity(&pi0_tests::pi0_tiny_fixture(), &device, 1e-4).unwrap();
    assert_eq!(report.failed(), 0, "{}", report.render());
}

#[test]
fn a_wrong_reference_fails() {
    // The check must be able to fail: a tighter tolerance than f32 rounding fails some rows.
    let report = run_parity(&pi0_tests::pi0_tiny_fixture(), &Device::flex(), 1e-9).unwrap();
    assert!(report.failed() > 0);
    assert!(report.render().contains("FAIL"));
}
