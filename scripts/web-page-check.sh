#!/usr/bin/env bash
# The web view's page as a browser sees it, outside the test suite: `aod monitor --web` on the
# default mock cell, tests/third_party/web_page.py (Playwright driving Debian's chromium)
# opening the page, then one `aod run`; prints what the browser saw as one JSON line (the
# page's weight, its first contentful paint, the parts drawn). Release build.
# usage: scripts/web-page-check.sh [ADDR]   (default 127.0.0.1:8095)
set -euo pipefail
cd "$(dirname "$0")/.."
addr="${1:-127.0.0.1:8095}"
export ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"
bash scripts/setup-browser.sh >/dev/null
python=".cache/venv-playwright/bin/python"
cargo build --release --quiet
out="$(mktemp -d)"
trap 'kill $monitor 2>/dev/null || true; rm -rf "$out"' EXIT
target/release/aod monitor --web "$addr" --config config/mock.toml >"$out/monitor.out" 2>"$out/monitor.err" &
monitor=$!
"$python" tests/third_party/web_page.py "http://$addr/" "$out/page.png" >"$out/page.out" &
page=$!
until grep -q 'page open' "$out/page.out" 2>/dev/null; do
  kill -0 "$page" 2>/dev/null || { cat "$out/page.out" >&2; exit 1; }
  sleep 0.2
done
target/release/aod run --config config/mock.toml --quiet >&2
wait "$page"
tail -n 1 "$out/page.out"
