//! End to end: the real-time settings (`[rt]`) of `aod run` and their fallbacks, the loads of
//! `aod bench --load` with `--rt both`, and where the detector's time goes (`aod bench
//! --detector`, the detect stage's split in the run summary). Real processes, each test in
//! its own domain, small frame counts at a fixed rate (no SCHED_FIFO busy loop), nothing left
//! in /dev/shm. No assertion on any measured figure.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{AOD, Domain, WATCHDOG, onnx_runtime, root, wait_with_watchdog};

use std::process::{Command, Stdio};

/// Every setting of `[rt]` asked for, at low priorities, on CPU 0.
fn with_rt(cell: support::CellConfig<'_>) -> support::CellConfig<'_> {
    cell.set("rt.priority", 10)
        .set("rt.mlockall", true)
        .set("rt.cpu_dma_latency_us", 100)
        .set("rt.cpus.default", toml::Value::Array(vec![0.into()]))
}

#[test]
fn the_run_summary_says_which_real_time_settings_were_in_force() {
    let d = Domain::new("rtsum");
    let r = with_rt(d.oracle(4)).run(&[]);
    r.assert_exit(2);
    let rt = &r.json["rt"];
    // Root applies everything; anyone else falls back, and the summary says so either way.
    let fifo = rt["sched_fifo"] == true;
    let fell_back = rt["fallbacks"]
        .as_array()
        .unwrap()
        .iter()
        .any(|w| w.as_str().unwrap().contains("CAP_SYS_NICE"));
    assert!(fifo != fell_back, "{rt}");
    assert!(r.stdout.contains("real-time settings: "), "{}", r.stdout);
}

/// Whether this process holds CAP_SYS_NICE or CAP_IPC_LOCK (bits 23 and 14 of `CapEff`).
fn holds_rt_capabilities() -> bool {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let eff = status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .map(|v| u64::from_str_radix(v.trim(), 16).unwrap())
        .unwrap();
    eff & (1 << 23 | 1 << 14) != 0
}

/// `aod run` on `config` with CAP_SYS_NICE and CAP_IPC_LOCK out of its reach (dropped from
/// the bounding set when this process holds them; without them it lacks them anyway).
fn run_without_caps(
    d: &Domain,
    config: &std::path::Path,
) -> (Option<i32>, String, serde_json::Value) {
    let json = d.dir.path().join("summary.json");
    let mut cmd = if holds_rt_capabilities() {
        let mut c = Command::new("setpriv");
        c.args(["--bounding-set", "-sys_nice,-ipc_lock", "--", AOD]);
        c
    } else {
        Command::new(AOD)
    };
    let child = cmd
        .arg("run")
        .arg("--config")
        .arg(config)
        .arg("--json")
        .arg(&json)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_with_watchdog(child, WATCHDOG);
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    let summary = std::fs::read_to_string(&json)
        .map(|t| serde_json::from_str(&t).unwrap())
        .unwrap_or(serde_json::Value::Null);
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        summary,
    )
}

#[test]
fn without_the_capabilities_each_setting_falls_back_with_one_warning_and_the_run_goes_on() {
    let d = Domain::new("rtcap");
    let config = with_rt(d.oracle(4)).write();
    let (code, stderr, summary) = run_without_caps(&d, &config);
    assert_eq!(code, Some(2), "{stderr}");
    assert_eq!(summary["steps"], 4, "{summary}");
    assert_eq!(summary["rt"]["sched_fifo"], false, "{summary}");
    for cap in ["CAP_SYS_NICE", "CAP_IPC_LOCK"] {
        let warned = stderr.lines().filter(|l| l.contains(cap)).count();
        assert_eq!(warned, 1, "{cap} warned {warned} times:\n{stderr}");
    }
}

/// `aod bench` on config/bench.toml in domain `d`, `frames` measured after `warmup`: 64x48
/// frames at 30/s, zero-copy, no idle interval, the JSON report into the domain, then `args`.
fn bench(d: &Domain, frames: &str, warmup: &str, args: &[&str]) -> std::process::Command {
    let json = d.dir.path().join("bench.json");
    let mut cmd = d.bench(&["--frames", frames, "--warmup", warmup, "--rates", "30"]);
    cmd.args([
        "--sizes",
        "64x48",
        "--transports",
        "zero-copy",
        "--idle-s",
        "0",
    ])
    .arg("--json")
    .arg(&json)
    .args(args);
    cmd
}

/// Runs a [`bench`] of `d`, which must exit 0: its JSON report.
fn report_of(d: &Domain, mut cmd: std::process::Command) -> serde_json::Value {
    let out = wait_with_watchdog(cmd.spawn().unwrap(), WATCHDOG);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let json = d.dir.path().join("bench.json");
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

/// A [`bench`] of 8 frames after 2 with `args`, which leaves nothing in /dev/shm: its report.
fn small_bench(d: &Domain, args: &[&str]) -> serde_json::Value {
    let r = report_of(d, bench(d, "8", "2", args));
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    r
}

#[test]
fn every_case_runs_unloaded_and_loaded_with_and_without_the_real_time_settings() {
    let d = Domain::new("bload");
    let r = small_bench(&d, &["--load", "cpu:1", "--rt", "both"]);
    let cases: Vec<(bool, &str)> = r["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["rt"].as_bool().unwrap(), c["load"].as_str().unwrap()))
        .collect();
    assert_eq!(
        cases,
        [
            (false, "none"),
            (false, "cpu:1"),
            (true, "none"),
            (true, "cpu:1")
        ]
    );
}

#[test]
fn every_hop_of_a_loaded_case_has_its_ratio_to_the_same_case_unloaded() {
    let d = Domain::new("bratio");
    let r = small_bench(&d, &["--load", "memory:1", "--rt", "off"]);
    let mut hops: Vec<&str> = r["load_ratios"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["hop"].as_str().unwrap())
        .collect();
    hops.sort_unstable();
    let mut want: Vec<&str> = r["hops"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|h| h["load"] == "none")
        .map(|h| h["hop"].as_str().unwrap())
        .collect();
    want.sort_unstable();
    assert_eq!(hops, want);
}

#[test]
fn a_load_runs_while_its_case_does_and_stops_with_it() {
    let d = Domain::new("bwork");
    let r = small_bench(&d, &["--load", "cpu:1", "--rt", "off"]);
    let loaded = &r["cases"][1];
    assert!(loaded["load_work"].as_u64().unwrap() > 0, "{loaded}");
    assert_eq!(r["cases"][0]["load_work"], serde_json::Value::Null);
}

#[test]
fn the_detector_load_runs_the_model_beside_the_loop() {
    let d = Domain::new("bdet");
    let model = root().join("models/lego_brick.onnx");
    let spec = format!("detector:{}", model.display());
    let mut cmd = bench(&d, "4", "1", &["--rt", "off", "--load", &spec]);
    cmd.env("ORT_DYLIB_PATH", onnx_runtime());
    let r = report_of(&d, cmd);
    assert_eq!(r["cases"][1]["load"], "detector:lego_brick.onnx", "{r}");
}

#[test]
fn an_unknown_load_is_refused_by_name() {
    let out = Command::new(AOD)
        .args(["bench", "--load", "gpu:3"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(e.contains("gpu:3") && e.contains("cpu:N"), "{e}");
}

#[test]
fn the_detector_bench_times_each_phase_against_a_bare_session_run() {
    let d = Domain::new("bdetb");
    let json = d.dir.path().join("detector.json");
    let out = Command::new(AOD)
        .arg("bench")
        .arg("--config")
        .arg(root().join("config/bench.toml"))
        .arg("--detector")
        .arg(root().join("models/lego_brick.onnx"))
        .args(["--frames", "3", "--warmup", "1", "--json"])
        .arg(&json)
        .env("ORT_DYLIB_PATH", onnx_runtime())
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let phases: Vec<&str> = r["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["phase"].as_str().unwrap())
        .collect();
    assert_eq!(phases, ["pre", "infer", "post", "pre+post", "session.run"]);
}

#[test]
fn the_run_summary_splits_the_detectors_time() {
    let d = Domain::new("dsplit");
    let r = d
        .fast("mock.toml")
        .steps(3)
        .set(
            "detect.detector.runtime",
            onnx_runtime().display().to_string(),
        )
        .run(&[]);
    r.assert_exit(2);
    let split = &r.json["detector_ms"];
    assert_eq!(split["frames"], 3, "{}", r.json);
    assert!(
        r.stdout.contains("detector (mean of 3 frames): pre "),
        "{}",
        r.stdout
    );
}
