//! Shared helpers for the integration tests: where the shared fixtures are, and small
//! safetensors rewrites used to fabricate checkpoints in other layouts and dtypes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

/// `../shared` beside the repository (or `$PI0_SHARED`).
pub fn shared_dir() -> PathBuf {
    if let Ok(dir) = std::env::var("PI0_SHARED") {
        return PathBuf::from(dir);
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared")
}

/// The LeRobot reference fixture at the tiny config.
pub fn pi0_tiny_fixture() -> PathBuf {
    shared_dir().join("fixtures/pi0-tiny")
}

/// A fresh temporary folder under the build's target directory.
pub fn temp_dir(name: &str) -> PathBuf {
    let base = std::env::var("CARGO_TARGET_TMPDIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| std::env::temp_dir());
    let dir = base.join(format!("pi0-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Rewrites a safetensors file: `rename` maps old key → new key (or `None` to drop it), and
/// `to_bf16` converts every F32 tensor to BF16.
pub fn rewrite_safetensors(
    src: &Path,
    dst: &Path,
    rename: impl Fn(&str) -> Option<String>,
    to_bf16: bool,
) {
    let bytes = std::fs::read(src).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)> = BTreeMap::new();
    for (name, view) in st.tensors() {
        let Some(new) = rename(&name) else { continue };
        let (dtype, data) = if to_bf16 && view.dtype() == Dtype::F32 {
            let data: Vec<u8> = view
                .data()
                .chunks_exact(4)
                .flat_map(|c| {
                    half::bf16::from_f32(f32::from_le_bytes(c.try_into().unwrap())).to_le_bytes()
                })
                .collect();
            (Dtype::BF16, data)
        } else {
            (view.dtype(), view.data().to_vec())
        };
        owned.insert(new, (dtype, view.shape().to_vec(), data));
    }
    let views: Vec<(String, TensorView<'_>)> = owned
        .iter()
        .map(|(k, (d, s, b))| (k.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    std::fs::write(dst, safetensors::serialize(views, None).unwrap()).unwrap();
}
