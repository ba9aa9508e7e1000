#!/usr/bin/env bash
# The whole test suite, as README says: set-up, then every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
export ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"
cargo nextest run --workspace --no-fail-fast
cargo test --workspace --doc
