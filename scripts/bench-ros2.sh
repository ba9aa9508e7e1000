#!/usr/bin/env bash
# The ROS 2 publisher's cost: `aod bench --observers none,ros2` (the 1280x720 frame hop at
# 30/s without and with `aod ros2` beside the loop, back to back, ROUNDS rounds), inside a
# private network namespace this script makes (DDS discovers by multicast: no packet leaves
# the machine), with a Cyclone DDS subscriber (tests/third_party/ros2_listen.py, PyPI
# cyclonedds) listening to every topic throughout, as a viewer on the cell would.
#
# Usage (root: `unshare --net`): bash scripts/bench-ros2.sh OUT.json [ROUNDS]
# Writes OUT.json and OUT.md (the bench's figures) and OUT.heard.json (what the subscriber
# heard). AOD: $AOD, default target/release/aod (built when missing).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:?usage: bench-ros2.sh OUT.json [ROUNDS]}"
rounds="${2:-4}"
aod="${AOD:-target/release/aod}"
[ -x "$aod" ] || cargo build --release --quiet --bin aod
venv=.cache/venv-cyclonedds
[ -x "$venv/bin/python" ] || { python3 -m venv "$venv" && "$venv/bin/pip" install --quiet cyclonedds==11.0.1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export CYCLONEDDS_URI="file://$PWD/tests/third_party/cyclonedds.xml"
unshare --net bash -c "
set -e
ip link set lo up; ip link set lo multicast on
'$venv/bin/python' tests/third_party/ros2_listen.py '$work/heard.json' '$work/ready' '$work/stop' --seconds 3600 &
listener=\$!
while [ ! -f '$work/ready' ]; do sleep 0.05; done
'$aod' bench --config config/bench.toml --rates 30 --sizes 1280x720 --transports zero-copy \
  --frames "${FRAMES:-1000}" --warmup 30 --idle-s 0 --rt-priority 50 --cpus 1 --observers none,ros2 \
  --rounds '$rounds' --json '$out' --markdown '${out%.json}.md' && code=0 || code=\$?
touch '$work/stop'
wait \$listener
exit \$code
"
# What was heard, per topic: how many, and the first message as decoded (the whole record is
# hundreds of megabytes).
python3 - "$work/heard.json" "${out%.json}.heard.json" <<'EOF'
import json, sys
h = json.load(open(sys.argv[1]))
json.dump({k: {"count": len(v), "first": v[0] if v else None} for k, v in h.items()},
          open(sys.argv[2], "w"), indent=1)
print("the subscriber heard: " + ", ".join(f"{k} {len(v)}" for k, v in h.items()))
EOF
