#!/usr/bin/env bash
# The decisions of the loop, before and after a change: the oracle cell's `aod run` summary, the
# numerical study, the study on the stage loop (oracle and rendered pixels), each as JSON, for two
# `aod` binaries run back to back. Usage: scripts/decisions-check.sh BEFORE_AOD AFTER_AOD OUT_DIR
set -euo pipefail
before="$1"; after="$2"; out="$3"
mkdir -p "$out"
cd "$(dirname "$0")/.."
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$PWD/.cache/onnxruntime/libonnxruntime.so}"
for side in before after; do
  aod="${!side}"
  "$aod" run --config config/mock-oracle.toml --json "$out/oracle-$side.json" >/dev/null
  "$aod" study --scenario s1 --json "$out/s1-$side.json" >/dev/null
  "$aod" study --sensor oracle --scenario s1 --runs 20 --json "$out/staged-oracle-$side.json" >/dev/null 2>&1
  "$aod" study --sensor render --scenario s1-render --runs 20 --json "$out/render-$side.json" >/dev/null 2>&1
done
# What must agree: everything but wall times and latency histograms.
python3 - "$out" <<'PY'
import json, sys
out = sys.argv[1]
NOISE = {"wall_seconds", "timing", "latency", "hops", "histograms", "elapsed_s", "rt", "detector_ms",
         "max_busy_ms", "deadline_misses", "started", "duration_s", "run_dir"}
def strip(v):
    if isinstance(v, dict):
        return {k: strip(x) for k, x in v.items() if k not in NOISE and not k.endswith("_ms") and not k.endswith("_us")}
    if isinstance(v, list):
        return [strip(x) for x in v]
    return v
def diff(a, b, path=""):
    if type(a) != type(b):
        return [f"{path}: {a!r} != {b!r}"]
    if isinstance(a, dict):
        d = []
        for k in sorted(set(a) | set(b)):
            d += diff(a.get(k), b.get(k), f"{path}.{k}")
        return d
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} != {len(b)} entries"]
        return [x for i, (p, q) in enumerate(zip(a, b)) for x in diff(p, q, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]
for name in ["oracle", "s1", "staged-oracle", "render"]:
    a = strip(json.load(open(f"{out}/{name}-before.json")))
    b = strip(json.load(open(f"{out}/{name}-after.json")))
    d = diff(a, b)
    print(f"{name}: {'identical' if not d else f'{len(d)} differences'}")
    for line in d[:20]:
        print("   ", line)
PY
