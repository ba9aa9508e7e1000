//! End to end: `aod bench` on the peer transports (`--features peers`): a few frames of
//! each peer's case as real processes (two Zenoh peers; `dora run` and its two nodes), the
//! report keeping each transport's rows, nothing left in /dev/shm. No assertion on any
//! measured figure. The dora test is skipped, saying so, only when scripts/setup-peers.sh
//! cannot install the dora CLI (a registry out of reach is outside the project).

#![cfg(feature = "peers")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{Domain, wait_with_watchdog};

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The Zenoh shared-memory segments in /dev/shm (dora's are Zenoh's too).
fn zenoh_segments() -> BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".zenoh"))
        .collect()
}

/// The /dev/shm files some live process maps (from every readable `/proc/PID/maps`).
fn mapped_shm() -> BTreeSet<String> {
    let mut names = BTreeSet::new();
    for e in std::fs::read_dir("/proc").unwrap().filter_map(|e| e.ok()) {
        let Ok(maps) = std::fs::read_to_string(e.path().join("maps")) else {
            continue;
        };
        for line in maps.lines() {
            if let Some(i) = line.find("/dev/shm/") {
                let name = line[i + "/dev/shm/".len()..].trim_end_matches(" (deleted)");
                names.insert(name.to_string());
            }
        }
    }
    names
}

/// Held while a test runs a peer bench: the two tests create Zenoh segments, and each
/// checks that its own run left none, so they take turns.
fn peer_lock() -> std::fs::File {
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(std::env::temp_dir().join("aod-bench-peers-test.lock"))
        .unwrap();
    // Released when the file is closed, at the end of the test.
    f.lock().unwrap();
    f
}

/// What a finished peer bench left: its JSON report and the Zenoh segments it did not
/// remove.
struct Finished {
    json: serde_json::Value,
    left_in_shm: Vec<String>,
}

/// `aod bench` in its own domain on one transport: 5 measured frames after 2 of warm-up,
/// 160×120, flat out; it must exit 0.
fn peer_bench(transport: &str, env: &[(&str, &Path)]) -> Finished {
    let _turn = peer_lock();
    let before = zenoh_segments();
    let d = Domain::new("peers");
    let json = d.dir.path().join("bench.json");
    let mut cmd = d.bench(&[]);
    cmd.args([
        "--transports",
        transport,
        "--frames",
        "5",
        "--warmup",
        "2",
        "--sizes",
        "160x120",
        "--rates",
        "max",
        "--idle-s",
        "0",
        "--json",
    ])
    .arg(&json);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = wait_with_watchdog(cmd.spawn().unwrap(), support::WATCHDOG);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr:\n{stderr}");
    // Other tests beside this one (the Zenoh bridge's, the web view's) make Zenoh segments of
    // their own while it runs: a segment a live process still maps is theirs, not a leak.
    let mapped = mapped_shm();
    let left_in_shm = zenoh_segments()
        .difference(&before)
        .filter(|n| !mapped.contains(n.as_str()))
        .cloned()
        .collect();
    Finished {
        json: serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap(),
        left_in_shm,
    }
}

/// The measured frame hops of `transport` in the report: (case measured, hop samples).
fn measured(json: &serde_json::Value, transport: &str) -> (u64, u64) {
    let case = json["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["transport"] == transport)
        .unwrap_or_else(|| panic!("no {transport} case in {json}"));
    let hop = json["hops"]
        .as_array()
        .unwrap()
        .iter()
        .find(|h| h["transport"] == transport && h["hop"] == "capture_to_detect")
        .unwrap_or_else(|| panic!("no {transport} capture_to_detect row in {json}"));
    (
        case["measured"].as_u64().unwrap(),
        hop["samples"].as_u64().unwrap(),
    )
}

/// The dora CLI scripts/setup-peers.sh installs; `None` when it cannot.
fn dora_cli() -> Option<PathBuf> {
    let out = Command::new("bash")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/setup-peers.sh"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    match (out.status.success(), stdout.lines().last()) {
        (true, Some(path)) => Some(PathBuf::from(path.trim())),
        _ => {
            eprintln!(
                "SKIPPED: scripts/setup-peers.sh could not install the dora CLI:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
            None
        }
    }
}

/// A [`peer_bench`] of `transport` alone measures the hop of every frame and leaves no
/// shared memory behind.
fn assert_measures_every_hop_and_leaves_no_shm(transport: &str, env: &[(&str, &Path)]) {
    let f = peer_bench(transport, env);
    assert_eq!(measured(&f.json, transport), (5, 5), "{}", f.json);
    assert!(
        f.left_in_shm.is_empty(),
        "left in /dev/shm: {:?}",
        f.left_in_shm
    );
}

#[test]
fn zenoh_shm_measures_every_frame_hop_and_leaves_no_shared_memory() {
    assert_measures_every_hop_and_leaves_no_shm("zenoh-shm", &[]);
}

#[test]
fn dora_measures_every_frame_hop_and_leaves_no_shared_memory() {
    let Some(dora) = dora_cli() else { return };
    assert_measures_every_hop_and_leaves_no_shm("dora", &[("AOD_DORA", &dora)]);
}

#[test]
fn the_report_keeps_each_transports_rows_beside_zero_copy() {
    let f = peer_bench("zero-copy,zenoh-shm", &[]);
    let transports: BTreeSet<&str> = f.json["hops"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|h| h["hop"] == "capture_to_detect")
        .map(|h| h["transport"].as_str().unwrap())
        .collect();
    assert_eq!(transports, BTreeSet::from(["zenoh-shm", "zero-copy"]));
    let ratio = f.json["ratios"]
        .as_array()
        .unwrap()
        .iter()
        .any(|r| r["versus"] == "zenoh-shm / zero-copy" && r["hop"] == "capture_to_detect");
    assert!(ratio, "{}", f.json["ratios"]);
}
