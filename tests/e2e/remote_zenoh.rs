//! Watching a cell from afar on loopback: `aod run` with a `[bridge]` section publishes on
//! Zenoh; `aod monitor --zenoh` (a second process) shows its progress, its end and its
//! latency table and writes its own MCAP; the Zenoh project's own Python client
//! (`eclipse-zenoh` from PyPI, tests/third_party/zenoh_listen.py, in the venv
//! `.cache/venv-zenoh`) hears every service. Every endpoint is on 127.0.0.1 and multicast
//! scouting is off.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;

use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use support::{AOD, Domain, free_port, root};

/// The Python client, pinned to the version line of the `zenoh` crate AOD builds.
const ZENOH_PY: &str = "eclipse-zenoh==1.10.2";
const STEPS: u64 = 6;

/// Starts a listener (`cmd`, its stdout piped) and waits for its first line, `ready`.
fn listening(cmd: &mut Command, ready: &str) -> Child {
    let (mut child, out) = support::ready_line(cmd.stderr(Stdio::piped()), ready);
    // The listener prints nothing more before it hears a run, so the reader holds nothing
    // past the first line and the pipe goes back whole, for the watchdog to drain.
    assert!(
        out.buffer().is_empty(),
        "more than a ready line before the run"
    );
    child.stdout = Some(out.into_inner());
    child
}

/// A short oracle run of `STEPS` steps whose bridge connects to `endpoint` (with JPEG frames
/// every other step when `frames`).
fn run_bridged(d: &Domain, endpoint: &str, frames: bool) -> support::Run {
    let mut cell = d
        .oracle(STEPS)
        .set("bridge.cell", "cell-7")
        .set("bridge.connect", vec![endpoint.to_string()]);
    if frames {
        cell = cell
            .set("bridge.frames.every", 2)
            .set("bridge.frames.compression", "jpeg");
    }
    let run = cell.run(&["--quiet"]);
    run.assert_exit(2);
    run
}

/// `aod monitor --zenoh` listening on a loopback port until one run has ended, hearing a
/// bridged run; its stdout and stderr.
fn monitored(d: &Domain, record: Option<&Path>) -> (String, String) {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut cmd = Command::new(AOD);
    cmd.args(["monitor", "--zenoh", "--listen", &endpoint, "--runs", "1"]);
    if let Some(r) = record {
        cmd.arg("--record").arg(r);
    }
    let monitor = listening(&mut cmd, "monitor listening on aod/**");
    run_bridged(d, &endpoint, false);
    let out = support::wait_ok(monitor, Duration::from_secs(120), "aod monitor");
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_monitor_shows_a_progress_line_per_step_of_the_cell_it_hears() {
    let d = Domain::new("zmon");
    let (stdout, _) = monitored(&d, None);
    let steps = stdout
        .lines()
        .filter(|l| l.starts_with("[cell-7] step"))
        .count();
    assert_eq!(steps as u64, STEPS, "{stdout}");
}

#[test]
fn the_monitor_shows_the_end_of_the_run_and_its_latency_table() {
    let d = Domain::new("zend");
    let (stdout, _) = monitored(&d, None);
    assert!(
        stdout.contains(&format!(
            "[cell-7] run ended: step limit after {STEPS} steps"
        )),
        "{stdout}"
    );
    for hop in ["arm_to_capture", "capture_to_detect", "estimate_to_plan"] {
        assert!(
            stdout
                .lines()
                .any(|l| l.starts_with("[cell-7] ") && l.contains(hop)),
            "no {hop} row:\n{stdout}"
        );
    }
}

#[test]
fn the_monitor_records_what_it_hears_into_its_own_mcap() {
    use aod_drivers::mcap::McapReader;
    let d = Domain::new("zrec");
    let file = d.dir.path().join("desk.mcap");
    monitored(&d, Some(&file));
    let r = McapReader::open(&file).unwrap();
    let topics = r.topics().unwrap();
    assert_eq!(
        topics.get("/aod/cell-7/belief").map(String::as_str),
        Some("aod.Belief"),
        "{topics:?}"
    );
    assert_eq!(
        r.messages("/aod/cell-7/command").unwrap().len() as u64,
        STEPS
    );
}

#[test]
fn the_run_summary_says_what_the_bridge_published_and_dropped() {
    let d = Domain::new("zsum");
    // Nobody listens where the bridge connects: an absent network costs the loop nothing.
    let run = run_bridged(&d, &format!("tcp/127.0.0.1:{}", free_port()), false);
    let b = &run.json["bridge"];
    assert_eq!(b["dropped"], 0, "{}", run.json);
    assert!(
        run.stdout.contains("bridge aod/cell-7/*: published"),
        "{}",
        run.stdout
    );
}

/// What the Python client heard of a bridged run with frames.
fn heard_by_python(d: &Domain) -> Value {
    let py = support::venv("zenoh", &[ZENOH_PY]);
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let client = listening(
        Command::new(py)
            .arg(root().join("tests/third_party/zenoh_listen.py"))
            .arg(&endpoint)
            .arg("120"),
        "ready",
    );
    run_bridged(d, &endpoint, true);
    let out = support::wait_ok(client, Duration::from_secs(180), "the Python client");
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn an_independent_zenoh_client_hears_every_service_of_the_cell() {
    let d = Domain::new("zpy");
    let v = heard_by_python(&d);
    assert_eq!(v["stopped"], true, "{v}");
    for service in [
        "detection",
        "belief",
        "command",
        "arm_state",
        "heartbeat",
        "latency",
        "frame",
    ] {
        let key = format!("aod/cell-7/{service}");
        assert!(
            v["keys"][&key]["count"].as_u64().unwrap_or(0) >= 1,
            "{key} not heard: {v}"
        );
    }
    let frame = &v["keys"]["aod/cell-7/frame"];
    assert_eq!(frame["first"]["magic"], "ffd8", "a JPEG: {frame}");
    assert_eq!(frame["first"]["info"]["format"], "jpeg", "{frame}");
    assert_eq!(v["keys"]["aod/cell-7/command"]["count"], STEPS, "{v}");
}
