#!/usr/bin/env bash
# The rendered twin's landscapes (issue 22): `aod collect` over the 201 viewpoints of each world
# at 1280x720 with the twin's detector, counting the viewpoints that reach the render
# scenario's threshold. Writes docs/results/twin/landscape-sN.json (the printed JSON) and
# docs/results/twin/landscape-sN/ (the data set, dataset.csv, and the heat map, heatmap.png:
# azimuth across, elevation up, grey with a cross a miss).
#
#   bash scripts/twin-landscape.sh        # after scripts/setup.sh and a release build
set -euo pipefail
cd "$(dirname "$0")/.."
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$PWD/.cache/onnxruntime/libonnxruntime.so}"
aod="${CARGO_TARGET_DIR:-target}/release/aod"
mkdir -p docs/results/twin
for s in s1 s2 s3; do
  threshold=$(sed -n 's/^threshold = \([0-9.]*\)$/\1/p' "config/scenarios/$s-render.toml")
  "$aod" collect --scene "config/scenes/$s.toml" --resolution 1280x720 --threshold "$threshold" \
    --out "docs/results/twin/landscape-$s" --json > "docs/results/twin/landscape-$s.json"
  python3 - "docs/results/twin/landscape-$s.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
t = d["threshold"]
print(f"{d['scene']}: {t['viewpoints']} of {d['viewpoints']} viewpoints ({100 * t['fraction']:.1f} %) "
      f"reach {t['threshold']}; best {d['best'][2]:.3f}, median {d['median_confidence']:.3f}, "
      f"best - median {d['best_minus_median']:.3f}; render {d['render_ms']:.1f} ms a frame")
PY
done
