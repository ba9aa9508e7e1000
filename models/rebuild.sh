#!/usr/bin/env bash
# Rebuilds a shipped detector from nothing but this repository:
#
#   bash models/rebuild.sh [OUT]          # the brick detector; OUT defaults to models/lego_brick.onnx
#   bash models/rebuild.sh --twin [OUT]   # the twin's detector; OUT defaults to models/lego_2x4.onnx
#
# models/lego_brick.onnx ("lego_brick"): any LEGO brick alone, of any colour, as in the plain
# worlds (config/scenes/s{1,2,3}-plain.toml, the data sets' and the Ultralytics fixtures'
# scenes). models/lego_2x4.onnx ("lego_2x4"): the rendered twin's target, the red 2x4, among
# other bricks (config/scenes/s{1,2,3}.toml); every other brick is a negative.
#
# 1. a Python 3.11 venv in .cache/venv-models with exactly models/requirements.txt (CPU torch);
# 2. the training set from the project's renderer (6 000 frames, seed 11, letterboxed to 256;
#    --twin: each frame a trial of one of the twin's worlds, drawn with the loop's rasteriser);
# 3. models/train.py: seed 0, 8 epochs (the whole one-cycle schedule; --twin: 12), 2 threads,
#    deterministic torch algorithms;
# 4. the file's sha256, and `aod eval` on the held-out set (the figures docs/perception.md
#    quotes), when ONNX Runtime is set up. The brick's held-out set is made-up scenes; the
#    twin's is the same worlds from another seed (2027): trials and viewpoints never trained on.
#
# Tolerance: on an x86-64 CPU of the same kind with the same thread count the file is bit for
# bit the same (its sha256 is printed; the committed one is in models/<name>.sha256). On a
# different CPU the kernels may sum in another order, so the weights can differ in the last
# bits; `aod eval`'s precision, recall and mAP@0.5 are then expected within 0.02 of the
# committed figures (models/<name>.eval.json). About 15 minutes on 2 cores (--twin: 10).
# AOD's own code, Apache-2.0: nothing here installs or imports Ultralytics.
set -euo pipefail
cd "$(dirname "$0")/.."
twin=
if [ "${1:-}" = --twin ]; then
  twin=--twin
  shift
fi
if [ -n "$twin" ]; then
  name=lego_2x4 ds=.cache/ds/twin-train heldout=.cache/ds/twin-held-out epochs=12
  description="AOD tiny-yolo-lego: the red 2x4 LEGO brick among other bricks, trained on the project's rendered twin (YOLOv5 output layout)"
  heldout_args=(--yolo --twin "$heldout" 400 2027)
else
  name=lego_brick ds=.cache/ds/train heldout=.cache/ds/held-out epochs=8
  description="AOD tiny-yolo-lego: 2x2 LEGO brick detector trained on the project's renderer (YOLOv5 output layout)"
  heldout_args=(--yolo --held-out "$heldout" 400 2027)
fi
out="${1:-models/$name.onnx}"
venv=.cache/venv-models
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install --quiet --progress-bar off -r models/requirements.txt
cargo build --release -p aod-hw-mocks --example render_dataset
render="${CARGO_TARGET_DIR:-target}/release/examples/render_dataset"
if [ ! -f "$ds/labels.csv" ] || [ "$(wc -l < "$ds/labels.csv")" != 6001 ]; then
  "$render" $twin "$ds" 6000 11 256
fi
mkdir -p "$(dirname "$out")"
"$venv/bin/python" models/train.py --data "$ds" --out "$out" --name "$name" \
  --description "$description" --epochs "$epochs" --batch 32 --crop 128 --threads 2 --seed 0
sha256sum "$out"
if ORT_DYLIB_PATH="$(bash scripts/setup.sh | tail -n 1)"; then
  export ORT_DYLIB_PATH
  cargo build --release --bin aod
  if [ ! -f "$heldout/data.yaml" ]; then
    "$render" "${heldout_args[@]}"
  fi
  "${CARGO_TARGET_DIR:-target}/release/aod" eval --model "$out" --data "$heldout" --class "$name"
fi
