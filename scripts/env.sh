# Sourced by the project's scripts: one build folder outside the clone, shared by CI runs on
# the same machine, and a check that the toolchain is there.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/pi0-target}"
if ! command -v cargo >/dev/null 2>&1; then
  echo "error: cargo not found; install the Rust toolchain (rustup, Rust >= 1.95)" >&2
  exit 1
fi
# The simulator's installs (scripts/setup_sim.sh): MuJoCo's shared library, which mujoco-rs links
# at build time (MUJOCO_DYNAMIC_LINK_DIR) and our build scripts write into the rpath, and the
# task exports.
export PI0_SIM_HOME="${PI0_SIM_HOME:-$HOME/.cache/pi0-sim}"
export MUJOCO_DYNAMIC_LINK_DIR="${MUJOCO_DYNAMIC_LINK_DIR:-$PI0_SIM_HOME/mujoco/lib}"
