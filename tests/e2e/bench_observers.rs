//! `aod bench --observers`: each case run without and with the recorder (and the bridge)
//! beside its stages, back to back, in its own domain; no assertion on any measured figure.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{AOD, Domain, wait_with_watchdog};

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// A small bench (64×48 frames, flat out, zero-copy) with `observers`; its JSON report.
fn bench(d: &Domain, observers: &str) -> serde_json::Value {
    let json = d.dir.path().join("bench.json");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/bench.toml");
    let child = Command::new(AOD)
        .arg("bench")
        .arg("--config")
        .arg(config)
        .args([
            "--frames",
            "12",
            "--warmup",
            "3",
            "--sizes",
            "64x48",
            "--rates",
            "max",
            "--transports",
            "zero-copy",
            "--idle-s",
            "0",
            "--quiet",
            // Without SCHED_FIFO stages, as a shared machine runs tests best; an observer
            // kept off the CPU loses frames either way, and counts them as missed.
            "--rt",
            "off",
            "--observers",
            observers,
            "--json",
        ])
        .arg(&json)
        .env("AOD_IPC_ROOT", d.ipc_root())
        .env("AOD_IPC_PREFIX", &d.prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_with_watchdog(child, Duration::from_secs(300));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

#[test]
fn a_case_runs_once_per_observer_and_the_recorder_reports_what_it_wrote() {
    let d = Domain::new("bobs");
    let v = bench(&d, "none,record");
    let cases = v["cases"].as_array().unwrap();
    let observers: Vec<&str> = cases
        .iter()
        .map(|c| c["observer"].as_str().unwrap())
        .collect();
    assert_eq!(observers, ["none", "record"]);
    let said: serde_json::Value =
        serde_json::from_str(cases[1]["observer_said"][0].as_str().unwrap()).unwrap();
    let frames = ["frames_recorded", "frames_dropped", "frames_missed"]
        .iter()
        .map(|k| said[*k].as_u64().unwrap())
        .sum::<u64>();
    // 3 warm-up frames and 12 measured: each one written or counted as lost.
    assert_eq!(frames, 15, "every frame recorded or counted: {said}");
}

#[test]
fn each_observer_is_divided_by_the_same_case_without_one() {
    let d = Domain::new("bobr");
    let v = bench(&d, "none,record,bridge");
    let versus: Vec<&str> = v["observer_ratios"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["hop"] == "capture_to_detect")
        .map(|r| r["versus"].as_str().unwrap())
        .collect();
    assert_eq!(
        versus,
        ["record / none (zero-copy)", "bridge / none (zero-copy)"]
    );
}
