#!/usr/bin/env bash
# The main job on the default mock cell: set-up, release build, `aod run`.
set -euo pipefail
cd "$(dirname "$0")/.."
export ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"
cargo run --release --quiet -- run "$@"
