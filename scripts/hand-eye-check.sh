#!/usr/bin/env bash
# `aod run` on the mock UR cell (config/mock-ur.toml) twice: as shipped, its camera mounted
# 8.6 cm off the flange ([arm.hand_eye] translation [0.0, 0.07, 0.05]), and with the camera at
# the flange; both recorded. Prints each run's result line, then what Foxglove's MCAP reader
# finds in the two `/aod/command` channels (scripts/hand_eye_poses.py): the commanded TCP
# positions apart by the offset, the camera positions (TCP · hand-eye) equal.
#
# Usage: bash scripts/hand-eye-check.sh [OUT]   (OUT: where the configs, recordings and
# summaries go; default a fresh temporary directory). AOD: $AOD, default target/release/aod.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
out="${1:-$(mktemp -d)}"
mkdir -p "$out"
aod="${AOD:-target/release/aod}"
[ -x "$aod" ] || cargo build --release --quiet
venv=.cache/venv-hand-eye
[ -x "$venv/bin/python" ] || { python3 -m venv "$venv" && "$venv/bin/pip" install --quiet mcap==1.6.0 lz4==4.4.5; }
for run in mounted flange; do
    cfg="$out/$run.toml"
    sed -e "s|\"scenarios/|\"$root/config/scenarios/|" config/mock-ur.toml > "$cfg"
    if [ "$run" = flange ]; then
        sed -i 's|^translation = \[0.0, 0.07, 0.05\]|translation = [0.0, 0.0, 0.0]|' "$cfg"
    fi
    printf '%s: ' "$run"
    "$aod" run --config "$cfg" --quiet --record "$out/$run.mcap" --json "$out/$run.json" 2>&1 \
        | grep '^result:'
done
"$venv/bin/python" scripts/hand_eye_poses.py "$out/mounted.mcap" "$out/flange.mcap" \
    0.0 0.07 0.05 0.0 0.0 0.0
