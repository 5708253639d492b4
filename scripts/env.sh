# Sourced by the project's scripts: one build folder outside the clone, shared by CI runs on
# the same machine, and a check that the toolchain is there.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/pi0-target}"
if ! command -v cargo >/dev/null 2>&1; then
  echo "error: cargo not found; install the Rust toolchain (rustup, Rust >= 1.95)" >&2
  exit 1
fi
