//! Puts MuJoCo's library folder (`MUJOCO_DYNAMIC_LINK_DIR`, set by scripts/env.sh) into the
//! rpath of the `pi0` binary, so they run without `LD_LIBRARY_PATH`.
fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
