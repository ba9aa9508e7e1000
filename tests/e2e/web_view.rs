//! The cell in a browser: `aod monitor --web` (and `aod run --web`) during mock runs, checked
//! by a real browser — Debian's `chromium` driven by Playwright (PyPI `playwright`, in the
//! venv `.cache/venv-playwright`, tests/third_party/web_page.py; no browser is downloaded) —
//! and by clients that misbehave. Every address is on 127.0.0.1.
//!
//! Each browser test keeps its screenshot under `target/web/`; `AOD_WEB_SCREENSHOT=PATH`
//! also copies the local run's to PATH (how docs/img/web.png is made:
//! `scripts/web-screenshot.sh`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support::{self, Domain, root};
use aod::web::http;
use serde_json::Value;
use std::io::{BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

/// Playwright for Python, pinned; it drives the browser the machine has.
const PLAYWRIGHT: [&str; 1] = ["playwright==1.66.1"];
/// Debian's Chromium (scripts/setup-browser.sh installs it).
const CHROMIUM: &str = "/usr/bin/chromium";

/// Debian's Chromium, installed by scripts/setup-browser.sh when missing (`bash
/// scripts/test.sh` runs it while the workspace builds), or a failure that says why.
fn chromium() -> &'static str {
    if !Path::new(CHROMIUM).is_file() {
        let out = support::run_with_watchdog(
            Command::new("bash").arg(root().join("scripts/setup-browser.sh")),
            Duration::from_secs(600),
            "scripts/setup-browser.sh",
        );
        assert!(
            out.status.success() && Path::new(CHROMIUM).is_file(),
            "{CHROMIUM} missing and scripts/setup-browser.sh could not install it (apt-get \
             install chromium, as root):\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    CHROMIUM
}

/// A free loopback address.
fn free_addr() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], support::free_port()))
}

/// A child started by a test, killed and reaped if the test fails before it stops it.
struct Started {
    child: Option<Child>,
    out: Option<BufReader<ChildStdout>>,
}

impl Started {
    fn take(mut self) -> (Child, BufReader<ChildStdout>) {
        match (self.child.take(), self.out.take()) {
            (Some(c), Some(o)) => (c, o),
            _ => panic!("a child taken twice"),
        }
    }
}

impl Drop for Started {
    fn drop(&mut self) {
        if let Some(c) = &mut self.child {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Starts `cmd` (its stderr ours) and waits for its ready line.
fn ready(cmd: &mut Command, ready: &str) -> Started {
    let (child, out) = support::ready_line(cmd.stderr(Stdio::inherit()), ready);
    Started {
        child: Some(child),
        out: Some(out),
    }
}

/// SIGTERM to `child`, then what it printed after its ready line (its figures: the last
/// line).
fn stop(started: Started) -> Value {
    let (child, out) = started.take();
    support::signal(child.id(), nix::sys::signal::Signal::SIGTERM);
    let (tx, rx) = std::sync::mpsc::channel();
    support::watchdog(Duration::from_secs(60), move || {
        let (mut child, mut out) = (child, out);
        let mut rest = String::new();
        out.read_to_string(&mut rest).unwrap();
        assert!(child.wait().unwrap().success(), "{rest}");
        tx.send(rest).unwrap();
    });
    let rest = rx.recv().unwrap();
    serde_json::from_str(rest.trim().lines().last().unwrap_or("")).unwrap()
}

/// The browser script on `url`, its screenshot at `shot`, started: it prints `page open`
/// once the page is loaded, then waits for the mission.
fn browser(url: &str, shot: &Path) -> Started {
    let py = support::venv("playwright", &PLAYWRIGHT);
    std::fs::create_dir_all(shot.parent().unwrap()).unwrap();
    let mut cmd = Command::new(py);
    cmd.arg(root().join("tests/third_party/web_page.py"))
        .arg(url)
        .arg(shot)
        .args(["--chromium", chromium(), "--timeout", "180"]);
    ready(&mut cmd, "page open")
}

/// What the browser saw, once the mission ended.
fn seen(started: Started) -> Value {
    let (mut child, out) = started.take();
    child.stdout = Some(out.into_inner());
    let out = support::wait_ok(child, Duration::from_secs(240), "web_page.py");
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Every part of the page drawn, as the browser saw it.
fn assert_every_part(saw: &Value) {
    for part in ["camera", "step", "belief", "latency", "stages"] {
        assert_eq!(saw[format!("has_{part}")], true, "no {part}: {saw}");
    }
    let steps = saw["steps_seen"].as_array().unwrap();
    assert!(
        steps[1].as_u64() > steps[0].as_u64(),
        "the step counter did not climb: {saw}"
    );
    assert!(saw["image"][0].as_u64().unwrap() > 0, "no picture: {saw}");
    assert!(saw["belief_pixels"].as_u64().unwrap() > 0, "no map: {saw}");
    assert!(saw["hops"].as_u64().unwrap() >= 4, "hops: {saw}");
    assert_eq!(saw["stages"], 5, "{saw}");
    assert!(
        saw["stage_pids"]
            .as_array()
            .unwrap()
            .iter()
            .all(|p| p.as_str().is_some_and(|p| p.parse::<u32>().is_ok())),
        "a stage without a pid: {saw}"
    );
    let bytes = saw["page_bytes"].as_u64().unwrap();
    assert!(
        bytes > 1000 && bytes <= 500_000,
        "the page weighs {bytes} bytes"
    );
}

/// Where a test's screenshot is kept.
fn screenshot(name: &str) -> PathBuf {
    root().join(format!("target/web/{name}.png"))
}

#[test]
fn a_browser_sees_every_part_of_the_page_during_a_mock_run() {
    support::onnx_runtime();
    let d = Domain::new("web");
    let config = d.shipped("mock.toml").write();
    let addr = free_addr();
    let monitor = ready(
        &mut d.command(&[
            "monitor",
            "--web",
            &addr.to_string(),
            "--config",
            config.to_str().unwrap(),
        ]),
        "web view ready",
    );
    let shot = screenshot("web-local");
    let page = browser(&format!("http://{addr}/"), &shot);
    // A plain `aod run` (not the kit's, which wants the domain empty when it ends: the
    // monitor stays in it, to keep the last mission on the page).
    let summary = d.dir.path().join("run.json");
    support::run_ok(
        &mut d.command(&[
            "run",
            "--config",
            config.to_str().unwrap(),
            "--quiet",
            "--json",
            summary.to_str().unwrap(),
        ]),
        support::WATCHDOG,
        "aod run",
    );
    let run: Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    assert_eq!(run["reached"], true, "{run}");
    let saw = seen(page);
    assert_every_part(&saw);
    assert_eq!(saw["state"], "reached", "{saw}");
    assert_eq!(saw["cells"], serde_json::json!(["local"]), "{saw}");
    // The picture is the frame halved (1280 → 640), with the detection's confidence.
    assert_eq!(saw["image"][0], 640, "{saw}");
    assert!(
        saw["caption"].as_str().unwrap().contains("confidence"),
        "{saw}"
    );
    let figures = stop(monitor);
    assert!(
        figures["pictures"]["compressed"].as_u64().unwrap() > 0,
        "{figures}"
    );
    assert_eq!(d.shm_leftovers(), Vec::<String>::new());
    if let Some(to) = std::env::var_os("AOD_WEB_SCREENSHOT") {
        std::fs::copy(&shot, to).unwrap();
    }
}

#[test]
fn a_remote_cell_heard_over_zenoh_is_shown_in_the_same_page() {
    let d = Domain::new("webz");
    let addr = free_addr();
    let endpoint = format!("tcp/127.0.0.1:{}", support::free_port());
    let monitor = ready(
        &mut d.command(&[
            "monitor",
            "--web",
            &addr.to_string(),
            "--zenoh",
            "--listen",
            &endpoint,
        ]),
        "web view ready",
    );
    let page = browser(
        &format!("http://{addr}/?cell=cell-9"),
        &screenshot("web-zenoh"),
    );
    let run = d
        .oracle(12)
        .set("arm.move_time_ms", 150.0)
        .set("bridge.cell", "cell-9")
        .set("bridge.connect", vec![endpoint.clone()])
        .set("bridge.frames.every", 1)
        .set("bridge.frames.compression", "jpeg")
        .run(&["--quiet"]);
    run.assert_exit(2);
    let saw = seen(page);
    assert_every_part(&saw);
    assert_eq!(saw["cells"], serde_json::json!(["cell-9"]), "{saw}");
    assert_eq!(saw["state"], "step limit", "{saw}");
    stop(monitor);
}

#[test]
fn aod_run_web_serves_the_run_while_it_runs() {
    let d = Domain::new("webrun");
    let addr = free_addr();
    let follower = std::thread::spawn(move || {
        // Until the run serves: the follower starts before it.
        for _ in 0..600 {
            if TcpStream::connect_timeout(&addr, Duration::from_millis(100)).is_ok() {
                let stop = || false;
                return http::follow(addr, &stop).unwrap();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("nothing served at {addr}");
    });
    let run =
        d.oracle(10)
            .set("arm.move_time_ms", 100.0)
            .run(&["--quiet", "--web", &addr.to_string()]);
    run.assert_exit(2);
    let got = follower.join().unwrap();
    assert!(got.events >= 2, "{got:?}");
    assert!(
        run.json["web"]["server"]["events"].as_u64().unwrap() >= 2,
        "{}",
        run.json
    );
}

#[test]
fn a_flood_and_a_client_that_never_reads_do_not_stall_the_run() {
    let d = Domain::new("webflood");
    let addr = free_addr();
    let abuse = std::thread::spawn(move || {
        let mut held = Vec::new();
        for _ in 0..600 {
            if let Ok(s) = TcpStream::connect_timeout(&addr, Duration::from_millis(100)) {
                held.push(s);
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // An event stream never read, then connections that never send a request.
        if let Some(s) = held.first_mut() {
            s.write_all(b"GET /events HTTP/1.1\r\n\r\n").unwrap();
        }
        for _ in 0..100 {
            if let Ok(s) = TcpStream::connect_timeout(&addr, Duration::from_millis(200)) {
                held.push(s);
            }
        }
        let bad = http::get(addr, "/nowhere").unwrap_or_default();
        std::thread::sleep(Duration::from_secs(2));
        (held.len(), bad)
    });
    let run =
        d.oracle(20)
            .set("arm.move_time_ms", 50.0)
            .run(&["--quiet", "--web", &addr.to_string()]);
    run.assert_completed();
    let (held, _) = abuse.join().unwrap();
    assert!(held > 32, "the flood reached only {held} connections");
    assert!(
        run.json["web"]["server"]["refused"].as_u64().unwrap() > 0,
        "{}",
        run.json["web"]
    );
}
