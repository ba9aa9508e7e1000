#!/usr/bin/env bash
# `aod run` on the default mock cell (config/mock.toml) for seeds 1-4, with the detect stage's
# model swapped for MODEL (default: the shipped one) and nothing else changed. Prints each
# run's result line and keeps each run's config and `--json` summary in OUT (default: a fresh
# temporary directory).
#
# Usage: [CLASS=NAME] bash scripts/run-seeds.sh [MODEL] [OUT]   (CLASS: the model's target
# class, default the cell's)
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
model="$(realpath "${1:-models/lego_2x4.onnx}")"
out="${2:-$(mktemp -d)}"
mkdir -p "$out"
export ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"
cargo build --release --quiet
echo "model $model"
for seed in 1 2 3 4; do
    cfg="$out/seed$seed.toml"
    # The copy lives elsewhere: its paths are made absolute (they are relative to the file).
    sed -e "s|^seed = .*|seed = $seed|" \
        -e "s|\"scenarios/|\"$root/config/scenarios/|" \
        -e "s|\"scenes/|\"$root/config/scenes/|" \
        -e "s|^model = .*|model = \"$model\"|" \
        ${CLASS:+-e "s|^target_class = .*|target_class = \"$CLASS\"|"} config/mock.toml > "$cfg"
    printf 'seed %s: ' "$seed"
    # A run that ends at the step limit exits non-zero; its result line is the figure.
    { ./target/release/aod run --config "$cfg" --quiet --json "$out/seed$seed.json" 2>&1 || true; } \
        | grep '^result:'
done
