#!/usr/bin/env bash
# Makes docs/img/web.png: the web view's browser test (tests/e2e/web_view.rs) during `aod run`
# on the default mock cell, its screenshot copied into the docs.
set -euo pipefail
cd "$(dirname "$0")/.."
export PROPTEST_RNG_SEED="${PROPTEST_RNG_SEED:-20261213}"
export ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"
bash scripts/setup-browser.sh >/dev/null
mkdir -p docs/img
AOD_WEB_SCREENSHOT="$PWD/docs/img/web.png" cargo nextest run --workspace \
  --features peers,aod-bench-peers/transports --test e2e \
  -E 'test(=web_view::a_browser_sees_every_part_of_the_page_during_a_mock_run)'
echo "docs/img/web.png"
