#!/usr/bin/env bash
# Rebuilds the shipped detector, models/lego_brick.onnx, from nothing but this repository:
#
#   bash models/rebuild.sh [OUT]        # OUT defaults to models/lego_brick.onnx
#
# 1. a Python 3.11 venv in .cache/venv-models with exactly models/requirements.txt (CPU torch);
# 2. the training set from the project's renderer (6 000 frames, seed 11, letterboxed to 256);
# 3. models/train.py: seed 0, 8 epochs (the whole one-cycle schedule), 2 threads, deterministic
#    torch algorithms;
# 4. the file's sha256, and `aod eval` on the held-out set (the figures docs/perception.md
#    quotes), when ONNX Runtime is set up.
#
# Tolerance: on an x86-64 CPU of the same kind with the same thread count the file is bit for
# bit the same (its sha256 is printed; the committed one is in models/lego_brick.sha256). On a
# different CPU the kernels may sum in another order, so the weights can differ in the last
# bits; `aod eval`'s precision, recall and mAP@0.5 are then expected within 0.02 of the
# committed figures (models/lego_brick.eval.json). About 15 minutes on 2 cores.
# AOD's own code, Apache-2.0: nothing here installs or imports Ultralytics.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-models/lego_brick.onnx}"
venv=.cache/venv-models
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install --quiet --progress-bar off -r models/requirements.txt
cargo build --release -p aod-hw-mocks --example render_dataset
render="${CARGO_TARGET_DIR:-target}/release/examples/render_dataset"
if [ ! -f .cache/ds/train/labels.csv ] || [ "$(wc -l < .cache/ds/train/labels.csv)" != 6001 ]; then
  "$render" .cache/ds/train 6000 11 256
fi
mkdir -p "$(dirname "$out")"
"$venv/bin/python" models/train.py --data .cache/ds/train --out "$out" \
  --epochs 8 --batch 32 --crop 128 --threads 2 --seed 0
sha256sum "$out"
if ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"; then
  export ORT_DYLIB_PATH
  cargo build --release --bin aod
  heldout=.cache/ds/held-out
  if [ ! -f "$heldout/data.yaml" ]; then
    "$render" --yolo --held-out "$heldout" 400 2027
  fi
  "${CARGO_TARGET_DIR:-target}/release/aod" eval --model "$out" --data "$heldout"
fi
