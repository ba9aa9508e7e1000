#!/usr/bin/env bash
# Installs the browser the web view's tests drive (tests/e2e/web_view.rs): Debian's `chromium`
# package, when /usr/bin/chromium is missing (CI runs as root; Playwright is pointed at it
# with `executable_path`, so no browser is downloaded), and the venv .cache/venv-playwright
# with PyPI's `playwright` (the version the test pins). Idempotent and safe beside the tests
# (one flock, the same marker as the tests' venv helper). Prints chromium's path last.
set -euo pipefail
cd "$(dirname "$0")/.."
PLAYWRIGHT_VERSION=1.66.1
mkdir -p .cache
exec 9>.cache/browser.lock
flock 9
if [ ! -x /usr/bin/chromium ]; then
  echo "setup-browser: installing Debian's chromium" >&2
  export DEBIAN_FRONTEND=noninteractive
  { apt-get install -y -q --no-install-recommends chromium \
      || { apt-get update -q && apt-get install -y -q --no-install-recommends chromium; }; } >&2
fi
venv=.cache/venv-playwright
marker="$venv/.aod-installed"
want="playwright==$PLAYWRIGHT_VERSION"
if [ ! -f "$marker" ] || [ "$(cat "$marker")" != "$want" ]; then
  exec 8>.cache/venv-playwright.lock
  flock 8
  if [ ! -f "$marker" ] || [ "$(cat "$marker")" != "$want" ]; then
    rm -rf "$venv"
    python3 -m venv "$venv" >&2
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "$want" >&2
    printf '%s' "$want" > "$marker"
  fi
fi
echo /usr/bin/chromium
