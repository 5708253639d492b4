#!/usr/bin/env bash
# Installs what the project needs, idempotently: the Rust toolchain check, and a TrueType font
# for `pi0 plot` (Debian's fonts-dejavu-core when no DejaVu Sans is present). The simulator's
# MuJoCo library, Mesa EGL and the Python export venv come from scripts/setup_sim.sh, called last.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=env.sh
source "$here/env.sh"
mkdir -p "$CARGO_TARGET_DIR"

font_found() {
  [ -n "${PI0_FONT:-}" ] && [ -f "$PI0_FONT" ] && return 0
  for f in /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf /usr/share/fonts/dejavu/DejaVuSans.ttf \
           /usr/share/fonts/TTF/DejaVuSans.ttf /System/Library/Fonts/Supplemental/Arial.ttf; do
    [ -f "$f" ] && return 0
  done
  return 1
}
if ! font_found; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" -eq 0 ]; then
    echo "setup: installing fonts-dejavu-core (for pi0 plot)" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq fonts-dejavu-core >/dev/null 2>&1 \
      || { apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq fonts-dejavu-core >/dev/null 2>&1; } \
      || echo "setup: warning: could not install fonts-dejavu-core; pi0 plot needs a TTF font (set PI0_FONT)" >&2
  else
    echo "setup: warning: no DejaVu Sans font found; pi0 plot needs one (install fonts-dejavu-core or set PI0_FONT)" >&2
  fi
fi

# The simulator: MuJoCo 3.17.0, Mesa EGL, the export venv (once; see setup_sim.sh).
"$here/setup_sim.sh"
