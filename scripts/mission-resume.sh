#!/usr/bin/env bash
# A mission that outlives its supervisor: config/mock-oracle.toml made a fixed 20-step mission
# (the shipped one reaches its target after 4 steps), run once without interruption and once
# with its supervisor SIGKILLed as soon as it reports step 8, then `aod run` again on the same
# run directory. Prints (JSON) both trajectories, whether they are equal, where the mission
# resumed, the exactly-once figures and what is left in /dev/shm of the runs' domain.
#
# Usage: bash scripts/mission-resume.sh [OUT]   (OUT: where the config, run directories and
# summaries go; default a fresh temporary directory). AOD: $AOD, default target/debug/aod
# (built when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
out="${1:-$(mktemp -d)}"
mkdir -p "$out"
aod="${AOD:-target/debug/aod}"
[ -x "$aod" ] || cargo build --quiet --bin aod
prefix="msn$$_"
cfg="$out/mission.toml"
sed -e "s|\"scenarios/|\"$root/config/scenarios/|" \
    -e 's|^max_steps = 100|max_steps = 20\nstop_at_target = false|' \
    -e "s|^prefix = \"aod_\"|prefix = \"$prefix\"|" \
    config/mock-oracle.toml > "$cfg"
rm -rf "$out/whole" "$out/resumed"
"$aod" run --config "$cfg" --quiet --run-dir "$out/whole" --json "$out/whole.json" > /dev/null || [ $? = 2 ]
# Progress lines go to stderr; the supervisor alone is killed once step 8 is there.
"$aod" run --config "$cfg" --run-dir "$out/resumed" --json "$out/killed.json" \
    > /dev/null 2> "$out/killed.err" &
sup=$!
until grep -q '^step   8 ' "$out/killed.err" 2> /dev/null; do sleep 0.02; done
kill -KILL "$sup"
wait "$sup" 2> /dev/null || true
echo "supervisor (pid $sup) SIGKILLed after step 8" >&2
"$aod" run --config "$cfg" --run-dir "$out/resumed" --json "$out/resumed.json" \
    > "$out/resumed.out" 2> "$out/resumed.err" || [ $? = 2 ]
left=$(ls /dev/shm | grep -c "^$prefix" || true)
python3 - "$out/whole.json" "$out/resumed.json" "$left" <<'EOF'
import json, sys
whole, resumed = (json.load(open(p)) for p in sys.argv[1:3])
cells = lambda s: " ".join(f"({v['elevation_deg']:.0f},{v['azimuth_deg']:.0f})" for v in s["trajectory"])
keys = ["steps", "resumed_after", "detections_produced", "detections_applied", "commands_sent",
        "commands_executed", "commands_to_robot", "commands_executed_twice"]
print(json.dumps({
    "uninterrupted_trajectory": cells(whole),
    "resumed_trajectory": cells(resumed),
    "trajectories_equal": whole["trajectory"] == resumed["trajectory"],
    "uninterrupted": {k: whole[k] for k in keys},
    "resumed": {k: resumed[k] for k in keys},
    "shm_leftovers": int(sys.argv[3]),
}, indent=2))
EOF
