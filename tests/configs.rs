//! The TOML files in `configs/` parse (unknown fields rejected) and equal the presets.

use std::path::Path;

use pi0_model::Pi0Config;

fn load(name: &str) -> Pi0Config {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    Pi0Config::from_toml_str(&text, &path.display().to_string()).unwrap()
}

#[test]
fn shipped_configs_match_the_presets() {
    assert_eq!(load("pi0.toml"), Pi0Config::pi0());
    assert_eq!(load("tiny.toml"), Pi0Config::tiny());
}

#[test]
fn a_typo_in_a_config_names_the_field_and_file() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/tiny.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("chunk_size", "chunk_sise");
    let err = Pi0Config::from_toml_str(&text, "configs/tiny.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("chunk_sise") && err.contains("configs/tiny.toml"),
        "{err}"
    );
}
