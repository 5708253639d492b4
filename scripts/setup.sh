#!/usr/bin/env bash
# Installs what the project needs, idempotently. Today that is only the Rust toolchain check;
# the simulator's MuJoCo library, Mesa EGL and the export venv join here as they land.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=env.sh
source "$here/env.sh"
mkdir -p "$CARGO_TARGET_DIR"
