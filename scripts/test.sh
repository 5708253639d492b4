#!/usr/bin/env bash
# The test suite: every crate's unit tests and the integration tests (reference parity on the
# shared fixture, checkpoint layouts, CLI), built with optimisation on the CPU backend.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
"$here/setup.sh"
# shellcheck source=env.sh
source "$here/env.sh"
cd "$here/.."
cargo test --release --workspace --locked "$@"
