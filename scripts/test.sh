#!/usr/bin/env bash
# The whole test suite, as README says: set-up, then every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
# Property tests draw from a fixed seed so a CI run is repeatable (vary it locally to explore).
export PROPTEST_RNG_SEED="${PROPTEST_RNG_SEED:-20261213}"
export ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"
# The dora CLI of the peer benchmark's smoke test (tests/e2e/bench_peers.rs, feature `peers`).
bash scripts/setup-peers.sh >/dev/null \
  || echo "test: the dora CLI could not be installed; tests/e2e/bench_peers.rs skips its dora case" >&2
# The web view's browser (Debian's chromium) and Playwright, installed while the workspace
# builds (tests/e2e/web_view.rs runs the same script, which finds them there).
mkdir -p .cache
bash scripts/setup-browser.sh >.cache/setup-browser.log 2>&1 &
browser=$!
# The peers' node binary, which tests/e2e/bench_peers.rs starts beside `aod` (a test run builds the
# binaries of packages with integration tests only), with the test run's features; the tests and
# examples too, as the test run would. Not the criterion benchmarks: no test runs them, and
# clippy --all-targets checks that they compile.
cargo build --workspace --bins --tests --examples --features peers,aod-bench-peers/transports
wait "$browser" || { cat .cache/setup-browser.log >&2; echo "test: the browser could not be installed; tests/e2e/web_view.rs will say so" >&2; }
cargo nextest run --workspace --features peers,aod-bench-peers/transports --no-fail-fast
cargo test --workspace --features peers,aod-bench-peers/transports --doc
