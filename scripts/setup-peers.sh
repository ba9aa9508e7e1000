#!/usr/bin/env bash
# Installs what `aod bench --transports dora,...` needs besides crates: the dora CLI 1.1.0
# (the version of the dora-node-api crate in Cargo.toml), into the ignored cache .cache/dora/,
# from PyPI's `dora-rs-cli` wheel (the same CLI binary, built by dora's release; seconds to
# install, where `cargo install dora-cli --version 1.1.0 --locked` builds it from source).
# Idempotent: says so and does nothing when it is already there. Prints the CLI's path last.
set -euo pipefail
cd "$(dirname "$0")/.."
DORA_VERSION=1.1.0
dest=.cache/dora
cli="$dest/bin/dora"
if [ -x "$cli" ] && "$cli" --version 2>/dev/null | grep -qx "dora-cli $DORA_VERSION"; then
  echo "setup-peers: dora CLI $DORA_VERSION already in $dest" >&2
else
  echo "setup-peers: installing the dora CLI $DORA_VERSION (PyPI dora-rs-cli) into $dest" >&2
  rm -rf "$dest/venv" "$dest/bin"
  python3 -m venv "$dest/venv" >&2
  # --no-deps: the wheel's one dependency is dora's Python node API, which Rust nodes do not use.
  "$dest/venv/bin/python" -m pip install --quiet --no-deps --only-binary=:all: \
    "dora-rs-cli==$DORA_VERSION" >&2
  mkdir -p "$dest/bin"
  ln -sf ../venv/bin/dora "$cli"
  "$cli" --version >&2
fi
echo "$PWD/$cli"
