#!/usr/bin/env bash
# The whole test suite, as README says: set-up, then every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
# Property tests draw from a fixed seed so a CI run is repeatable (vary it locally to explore).
export PROPTEST_RNG_SEED="${PROPTEST_RNG_SEED:-20261213}"
export ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"
cargo nextest run --workspace --no-fail-fast
cargo test --workspace --doc
