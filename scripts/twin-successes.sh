#!/usr/bin/env bash
# Which of a twin study's successes are real: for every run of docs/results/twin/study-sN.json
# that reached the threshold, the target's visible fraction at the viewpoint it stopped at
# (hw_mocks/examples/visibility.rs, the world as its file draws it; a trial moves objects by
# millimetres to centimetres, so this is the nominal view). A stop where less than 15 % of the
# target shows (the data sets' labelling limit) is a success on another brick. Prints one line
# per study and method and writes docs/results/twin/successes.json.
#
#   bash scripts/twin-successes.sh        # after the studies of docs/results.md
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet -p aod-hw-mocks --example visibility
vis=$(mktemp)
trap 'rm -f "$vis"' EXIT
"${CARGO_TARGET_DIR:-target}/release/examples/visibility" config/scenes/s1.toml config/scenes/s3.toml > "$vis"
python3 - "$vis" <<'PY'
import collections, csv, json, sys
vis = {(r["scene"], float(r["elevation_deg"]), float(r["azimuth_deg"])): float(r["visible_fraction"])
       for r in csv.DictReader(open(sys.argv[1]))}
out = {}
for scene in ["s1", "s3"]:
    study = json.load(open(f"docs/results/twin/study-{scene}.json"))
    for method in [m["method"] for m in study["methods"]]:
        ends = [tuple(r["path"][-1]) for r in study["staged"]["runs"]
                if r["method"] == method and r["convergence"] is not None]
        # The pole has one viewpoint; the grid lists it at azimuth 0.
        key = lambda e: (scene, e[0], 0.0 if e[0] >= 90 else e[1] % 360)
        hidden = [e for e in ends if vis[key(e)] < 0.15]
        out[f"{scene}/{method}"] = {
            "reached": len(ends),
            "target_under_15_percent_visible": len(hidden),
            "where": [[list(k), n] for k, n in collections.Counter(hidden).most_common()],
        }
        # Counting those as failures (the step limit, as a run that never reached).
        limit = study["steps"]
        times = sorted(
            limit if r["convergence"] is None or vis[key(tuple(r["path"][-1]))] < 0.15 else r["convergence"]
            for r in study["staged"]["runs"] if r["method"] == method)
        n = len(times)
        median = (times[(n - 1) // 2] + times[n // 2]) / 2
        out[f"{scene}/{method}"].update({
            "reached_on_the_target": len(ends) - len(hidden),
            "median_counting_them_failed": median,
            "mean_counting_them_failed": sum(times) / n,
        })
        where = ", ".join(f"(e {k[0]:.0f}°, a {k[1]:.0f}°) {n}" for k, n in collections.Counter(hidden).most_common(3))
        print(f"{scene} {method}: {len(ends)} reached, {len(hidden)} where the target is under 15 % visible"
              + (f" ({where})" if hidden else "")
              + f"; counting those as failures: {len(ends) - len(hidden)} reached, median {median:g}, mean {sum(times) / n:.2f}")
json.dump(out, open("docs/results/twin/successes.json", "w"), indent=1)
PY
