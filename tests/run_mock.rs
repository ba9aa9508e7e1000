//! End to end: `aod run` and `aod stage` as real processes over real shared memory, each
//! test in its own iceoryx2 domain (root + prefix), leaving nothing in /dev/shm.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod support;
use support::{Domain, children_of, processes_mentioning, wait_with_watchdog};

use aod_pipeline::config::PipelineConfig;
use aod_pipeline::ipc::Ipc;
use aod_pipeline::msg::{FrameHeader, Header, SCHEMA_VERSION, StageId};
use aod_pipeline::port::{Receiver, Service, SliceSender, Transport, Waiter, Wake};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const AOD: &str = env!("CARGO_BIN_EXE_aod");

/// What these tests make of a shipped config: small and fast, but stopping at the target.
trait ShippedConfig {
    fn fast_config(&self, edit: impl FnOnce(&mut toml::Table)) -> PathBuf;
    fn fast_config_from(&self, name: &str, edit: impl FnOnce(&mut toml::Table)) -> PathBuf;
}

impl ShippedConfig for Domain {
    /// config/mock-oracle.toml, made small and fast, with `edit` applied, written to the temp dir.
    fn fast_config(&self, edit: impl FnOnce(&mut toml::Table)) -> PathBuf {
        self.fast_config_from("mock-oracle.toml", edit)
    }

    /// A shipped config, made small and fast, with `edit` applied, written to the temp dir.
    fn fast_config_from(&self, name: &str, edit: impl FnOnce(&mut toml::Table)) -> PathBuf {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(root.join("config").join(name)).unwrap();
        let mut t: toml::Table = toml::from_str(&text).unwrap();
        let scenario = root.join("config").join(t["scenario"].as_str().unwrap());
        t.insert("scenario".into(), scenario.display().to_string().into());
        let capture = t["capture"].as_table_mut().unwrap();
        if let Some(scene) = capture.get("scene").and_then(|v| v.as_str()) {
            let scene = root.join("config").join(scene);
            capture.insert("scene".into(), scene.display().to_string().into());
        }
        let ipc = t["ipc"].as_table_mut().unwrap();
        ipc.insert(
            "root".into(),
            format!("{}/iox/", self.dir.path().display()).into(),
        );
        ipc.insert("prefix".into(), self.prefix.clone().into());
        t["estimate"]
            .as_table_mut()
            .unwrap()
            .insert("particles".into(), 500.into());
        t["arm"]
            .as_table_mut()
            .unwrap()
            .insert("move_time_ms".into(), 5.0.into());
        edit(&mut t);
        let path = self.dir.path().join("pipeline.toml");
        std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
        path
    }
}

fn aod(args: &[&str]) -> Child {
    Command::new(AOD)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn mock_run_reaches_the_s1_target_over_shared_memory() {
    let d = Domain::new("reach");
    let config = d.fast_config(|_| {});
    let json = d.dir.path().join("summary.json");
    let child = aod(&[
        "run",
        "--config",
        config.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "stdout:\n{stdout}\nstderr:\n{stderr}"
    );
    assert!(
        stderr.contains("step   0"),
        "live progress on stderr:\n{stderr}"
    );
    assert!(stdout.contains("capture_to_detect"), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(s["reached"], true, "{s}");
    let steps = s["steps"].as_u64().unwrap();
    assert!(steps >= 1);
    assert_eq!(s["trajectory"].as_array().unwrap().len() as u64, steps);
    // The first viewpoint is S1's start, e 45°, a 198°.
    assert_eq!(s["trajectory"][0]["elevation_deg"], 45.0);
    assert_eq!(s["trajectory"][0]["azimuth_deg"], 198.0);
    let threshold = 0.95;
    assert!(s["final_confidence"].as_f64().unwrap() >= threshold, "{s}");
    assert_eq!(s["detections_applied"], s["detections_produced"], "{s}");
    assert_eq!(s["detections_produced"].as_u64().unwrap(), steps);
    for hop in [
        "arm_to_capture",
        "capture_to_detect",
        "detect_to_estimate",
        "estimate_to_plan",
        "end_to_end",
    ] {
        let l = &s["latency_us"][hop];
        assert!(l["p50"].as_f64().unwrap() > 0.0, "{hop}: {s}");
        assert!(l["p99"].as_f64().unwrap() >= l["p50"].as_f64().unwrap());
        assert!(l["max"].as_f64().unwrap() >= l["p99"].as_f64().unwrap());
    }
    assert!(s["deadline_misses"].is_u64());
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}

#[test]
fn five_stage_processes_run_beside_the_supervisor_and_all_stop() {
    let d = Domain::new("ps");
    let config = d.fast_config(|t| {
        t.insert("max_steps".into(), 3.into());
        t["arm"]
            .as_table_mut()
            .unwrap()
            .insert("move_time_ms".into(), 400.0.into());
    });
    let child = aod(&["run", "-q", "--config", config.to_str().unwrap()]);
    let sup = child.id();
    let start = Instant::now();
    let mut seen = Vec::new();
    while start.elapsed() < Duration::from_secs(60) {
        // A child between fork and exec still shows the supervisor's command line.
        seen = children_of(sup);
        seen.retain(|(_, cmd)| cmd.contains(" stage "));
        if seen.len() >= 5 {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let stages: Vec<&str> = seen
        .iter()
        .filter_map(|(_, cmd)| cmd.split(" stage ").nth(1))
        .filter_map(|rest| rest.split_whitespace().next())
        .collect();
    let pids: Vec<u32> = seen.iter().map(|(p, _)| *p).collect();
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    let mut sorted = stages.clone();
    sorted.sort();
    assert_eq!(
        sorted,
        ["arm", "capture", "detect", "estimate", "plan"],
        "{seen:?}"
    );
    let code = out.status.code();
    assert!(
        code == Some(0) || code == Some(2),
        "{code:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    for p in pids {
        // Reaped by the supervisor: the process is gone, not reparented.
        assert!(
            !Path::new(&format!("/proc/{p}")).exists(),
            "stage {p} left running"
        );
    }
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}

#[test]
fn step_limit_exits_with_2() {
    let d = Domain::new("limit");
    // A threshold no noise reaches quickly: the best viewpoint's confidence, with one step.
    let config = d.fast_config(|t| {
        t.insert("max_steps".into(), 1.into());
    });
    let json = d.dir.path().join("s.json");
    let out = wait_with_watchdog(
        aod(&[
            "run",
            "-q",
            "--config",
            config.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ]),
        Duration::from_secs(120),
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // One measurement at S1's start: reached only if its noisy score hit the threshold.
    let expected = if s["reached"] == true { 0 } else { 2 };
    assert_eq!(out.status.code(), Some(expected), "{s}");
    assert_eq!(s["steps"], 1);
    assert_eq!(s["detections_applied"], s["detections_produced"]);
    assert!(d.shm_leftovers().is_empty());
}

#[test]
fn bad_input_gives_a_clear_error_and_leaves_nothing_running() {
    let d = Domain::new("bad");
    // Missing file.
    let missing = d.dir.path().join("nope.toml");
    let out = wait_with_watchdog(
        aod(&["run", "--config", missing.to_str().unwrap()]),
        Duration::from_secs(60),
    );
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(e.contains("nope.toml") && e.contains("cannot read"), "{e}");
    // Unknown field.
    let bad = d.fast_config(|t| {
        t["arm"]
            .as_table_mut()
            .unwrap()
            .insert("speed".into(), 1.into());
    });
    let out = wait_with_watchdog(
        aod(&["run", "--config", bad.to_str().unwrap()]),
        Duration::from_secs(60),
    );
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(e.contains("pipeline.toml") && e.contains("speed"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    // Invalid value: the error names the field.
    let bad = d.fast_config(|t| {
        t["ipc"]
            .as_table_mut()
            .unwrap()
            .insert("prefix".into(), "no spaces".into());
    });
    let out = wait_with_watchdog(
        aod(&["run", "--config", bad.to_str().unwrap()]),
        Duration::from_secs(60),
    );
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(e.contains("`ipc.prefix`"), "{e}");
    // A bad scenario reference names the config's field and the scenario file.
    let bad = d.fast_config(|t| {
        t.insert("scenario".into(), "/nonexistent/s9.toml".into());
    });
    let out = wait_with_watchdog(
        aod(&["run", "--config", bad.to_str().unwrap()]),
        Duration::from_secs(60),
    );
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(e.contains("`scenario`") && e.contains("s9.toml"), "{e}");
    // Unknown stage name.
    let good = d.fast_config(|_| {});
    let out = wait_with_watchdog(
        aod(&["stage", "bogus", "--config", good.to_str().unwrap()]),
        Duration::from_secs(60),
    );
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(e.contains("unknown stage \"bogus\""), "{e}");
    // Nothing of any of it is running, nothing is in /dev/shm.
    assert!(processes_mentioning(d.dir.path().to_str().unwrap()).is_empty());
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}

#[test]
fn a_stage_refuses_a_foreign_schema_version_and_goes_on() {
    let d = Domain::new("schema");
    let path = d.fast_config(|t| {
        let c = t["capture"].as_table_mut().unwrap();
        c.insert("width".into(), 64.into());
        c.insert("height".into(), 48.into());
    });
    let config = PipelineConfig::load(&path).unwrap();
    let g = config.frame_geometry().unwrap();
    let stage = Command::new(AOD)
        .args(["stage", "detect", "--config", path.to_str().unwrap()])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut ipc = Ipc::new(&config.file.ipc, "test-feeder").unwrap();
    let mut waiter = ipc.waiter().unwrap();
    let mut detections = ipc
        .receiver::<aod_pipeline::msg::DetectionMsg>(Service::Detection, &mut waiter)
        .unwrap();
    let mut beats = ipc
        .receiver::<aod_pipeline::msg::HeartbeatMsg>(Service::Heartbeat, &mut waiter)
        .unwrap();
    let mut frames = ipc
        .slice_sender::<FrameHeader, u8>(Service::Frame, g.len())
        .unwrap();
    // Wait until the detect stage is up (its first heartbeat).
    let start = Instant::now();
    let mut up = false;
    while !up && start.elapsed() < Duration::from_secs(60) {
        let _ = waiter.wait(Duration::from_millis(100)).unwrap();
        while let Some(b) = beats.try_recv().unwrap() {
            up |= b.header.stage == StageId::Detect.index() as u32;
        }
    }
    assert!(up, "detect stage never came up");
    let h = config.scenario.hemisphere;
    let p = h.position(config.scenario.start);
    let send =
        |frames: &mut aod_pipeline::ipc::IpcSliceTx<FrameHeader, u8>, seq: u64, schema: u32| {
            frames
                .send_with(g.len(), |fh, _buf| {
                    let mut header = Header::next(None, StageId::Capture, seq, seq);
                    header.schema = schema;
                    *fh = FrameHeader {
                        header,
                        width: g.width,
                        height: g.height,
                        pixel_format: aod_stages::stage::capture::PIXEL_FORMAT_RGB8_Z16,
                        stride: g.rgb_stride() as u32,
                        depth_offset: g.rgb_len() as u64,
                        depth_scale: g.depth_scale,
                        intrinsics: [1.0; 4],
                        pose: [p.x, p.y, p.z, 0.0, 0.0, 0.0],
                    };
                    Ok::<(), ()>(())
                })
                .unwrap()
                .unwrap();
        };
    send(&mut frames, 1, SCHEMA_VERSION + 41);
    send(&mut frames, 2, SCHEMA_VERSION);
    let mut got = Vec::new();
    let mut refused = 0;
    let start = Instant::now();
    while (got.is_empty() || refused == 0) && start.elapsed() < Duration::from_secs(60) {
        if waiter.wait(Duration::from_millis(100)).unwrap() == Wake::Stop {
            break;
        }
        while let Some(det) = detections.try_recv().unwrap() {
            got.push(det);
        }
        while let Some(b) = beats.try_recv().unwrap() {
            refused = refused.max(b.refused);
        }
    }
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(stage.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let out = wait_with_watchdog(stage, Duration::from_secs(30));
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        got.len(),
        1,
        "only the frame of our schema is detected: {got:?}\n{e}"
    );
    assert_eq!(got[0].frame_seq, 2);
    assert_eq!(refused, 1, "{e}");
    assert!(e.contains("schema version 42 refused"), "{e}");
    assert_eq!(out.status.code(), Some(0), "clean stop on SIGTERM: {e}");
    drop((frames, detections, beats, waiter));
    drop(ipc);
    aod_pipeline::ipc::remove_domain_leftovers(&config.file.ipc).unwrap();
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}

/// Waits (bounded) until `sup` has `n` children; returns them.
fn wait_for_children(sup: u32, n: usize) -> Vec<(u32, String)> {
    let start = Instant::now();
    loop {
        let mut c = children_of(sup);
        c.retain(|(_, cmd)| cmd.contains(" stage "));
        if c.len() >= n || start.elapsed() > Duration::from_secs(60) {
            return c;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn stage_pid(children: &[(u32, String)], stage: &str) -> u32 {
    children
        .iter()
        .find(|(_, cmd)| cmd.contains(&format!(" stage {stage} ")))
        .map(|(p, _)| *p)
        .unwrap_or_else(|| panic!("no {stage} stage in {children:?}"))
}

fn gone(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(s) => s
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with('Z')),
    }
}

#[test]
fn a_killed_stage_is_restarted_on_failure_and_the_run_completes() {
    let d = Domain::new("restart");
    let config = d.fast_config(|t| {
        t.insert("max_steps".into(), 30.into());
        t.insert("stop_at_target".into(), false.into());
        t["arm"]
            .as_table_mut()
            .unwrap()
            .insert("move_time_ms".into(), 40.0.into());
        t["supervisor"]
            .as_table_mut()
            .unwrap()
            .insert("backoff_ms".into(), 50.into());
    });
    let json = d.dir.path().join("s.json");
    let child = aod(&[
        "run",
        "-q",
        "--config",
        config.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let sup = child.id();
    let children = wait_for_children(sup, 5);
    for victim in ["estimate", "capture", "detect"] {
        // Let the loop run a little (no timing is asserted), then kill a stage. The
        // estimator's state is rebuilt from the detection service's history on restart
        // (kept by the detect stage's publisher: so the estimator goes first here).
        std::thread::sleep(Duration::from_millis(300));
        let children = wait_for_children(sup, 5);
        let pid = stage_pid(&children, victim);
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(pid as i32),
            nix::sys::signal::Signal::SIGKILL,
        )
        .unwrap();
    }
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    let e = String::from_utf8_lossy(&out.stderr);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(out.status.code(), Some(2), "{s}\n{e}");
    assert_eq!(s["restarts"], 3, "{s}");
    assert!(e.contains("restarting"), "{e}");
    assert_eq!(s["steps"], 30, "{s}");
    assert_eq!(s["detections_applied"], s["detections_produced"], "{s}");
    assert_eq!(children.len(), 5);
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}

#[test]
fn after_sigkill_of_everything_the_next_run_cleans_up_and_works() {
    let d = Domain::new("kill9");
    let long = d.fast_config(|t| {
        t.insert("max_steps".into(), 100000.into());
        t.insert("stop_at_target".into(), false.into());
        t["arm"]
            .as_table_mut()
            .unwrap()
            .insert("move_time_ms".into(), 20.0.into());
    });
    let mut child = aod(&["run", "-q", "--config", long.to_str().unwrap()]);
    let sup = child.id();
    let children = wait_for_children(sup, 5);
    assert_eq!(children.len(), 5, "{children:?}");
    std::thread::sleep(Duration::from_millis(300));
    let kill = |pid: u32| {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(pid as i32),
            nix::sys::signal::Signal::SIGKILL,
        );
    };
    kill(sup);
    for (p, _) in &children {
        kill(*p);
    }
    child.wait().unwrap();
    let start = Instant::now();
    while !children.iter().all(|(p, _)| gone(*p)) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "stages survived SIGKILL"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        !d.shm_leftovers().is_empty(),
        "a SIGKILLed run leaves its shared memory behind"
    );
    // The same domain again: the start removes the dead nodes' leftovers, the run works,
    // and afterwards nothing is left.
    let again = d.fast_config(|_| {});
    let out = wait_with_watchdog(
        aod(&["run", "-q", "--config", again.to_str().unwrap()]),
        Duration::from_secs(120),
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}

#[test]
fn sigterm_to_the_supervisor_stops_every_stage_cleanly() {
    for (name, signal) in [
        ("term", nix::sys::signal::Signal::SIGTERM),
        ("int", nix::sys::signal::Signal::SIGINT),
    ] {
        let d = Domain::new(name);
        let long = d.fast_config(|t| {
            t.insert("max_steps".into(), 100000.into());
            t.insert("stop_at_target".into(), false.into());
            t["arm"]
                .as_table_mut()
                .unwrap()
                .insert("move_time_ms".into(), 20.0.into());
        });
        let json = d.dir.path().join("s.json");
        let child = aod(&[
            "run",
            "-q",
            "--config",
            long.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ]);
        let sup = child.id();
        let children = wait_for_children(sup, 5);
        assert_eq!(children.len(), 5, "{children:?}");
        std::thread::sleep(Duration::from_millis(300));
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(sup as i32), signal).unwrap();
        let out = wait_with_watchdog(child, Duration::from_secs(60));
        let e = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{e}");
        assert!(e.contains("interrupted"), "{e}");
        assert!(
            !e.contains("SIGKILL"),
            "every stage stopped on SIGTERM: {e}"
        );
        for (p, _) in &children {
            assert!(gone(*p), "stage {p} still running");
        }
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(s["reached"], false);
        assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    }
}

/// CPU time (user + system) of a process, in clock ticks.
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let rest = stat.rsplit_once(')').unwrap().1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the comm: state(0) ppid(1) ... utime(11) stime(12).
    f[11].parse::<u64>().unwrap() + f[12].parse::<u64>().unwrap()
}

#[test]
fn an_idle_stage_sleeps_in_its_waitset() {
    let d = Domain::new("idle");
    let config = d.fast_config(|_| {});
    let stage = Command::new(AOD)
        .args(["stage", "plan", "--config", config.to_str().unwrap()])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = stage.id();
    // Past start-up, then over a while with no input: a busy-polling loop would burn a
    // whole CPU (about 100 ticks a second); a stage asleep in its WaitSet only heartbeats.
    std::thread::sleep(Duration::from_millis(1000));
    let before = cpu_ticks(pid);
    std::thread::sleep(Duration::from_millis(2000));
    let used = cpu_ticks(pid) - before;
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pid as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let out = wait_with_watchdog(stage, Duration::from_secs(30));
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(used <= 10, "an idle stage used {used} ticks of CPU");
    // The last node of its domain, the stage removed everything on its way out.
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}

#[test]
fn the_render_and_ur_mock_cells_run_end_to_end() {
    for (name, file) in [("render", "mock-render.toml"), ("urmock", "mock-ur.toml")] {
        let d = Domain::new(name);
        let config = d.fast_config_from(file, |t| {
            t.insert("max_steps".into(), 8.into());
            let c = t["capture"].as_table_mut().unwrap();
            c.insert("width".into(), 160.into());
            c.insert("height".into(), 120.into());
        });
        let json = d.dir.path().join("s.json");
        let out = wait_with_watchdog(
            aod(&[
                "run",
                "-q",
                "--config",
                config.to_str().unwrap(),
                "--json",
                json.to_str().unwrap(),
            ]),
            Duration::from_secs(180),
        );
        let e = String::from_utf8_lossy(&out.stderr);
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let expected = if s["reached"] == true { 0 } else { 2 };
        assert_eq!(out.status.code(), Some(expected), "{file}: {s}\n{e}");
        assert!(s["steps"].as_u64().unwrap() >= 1, "{file}: {s}");
        assert_eq!(
            s["detections_applied"], s["detections_produced"],
            "{file}: {s}"
        );
        assert_eq!(s["trajectory"][0]["azimuth_deg"], 198.0, "{file}: {s}");
        assert!(
            d.shm_leftovers().is_empty(),
            "{file}: {:?}",
            d.shm_leftovers()
        );
    }
}

#[test]
fn a_restarted_estimator_resumes_exactly_where_it_was() {
    // The same seeded run twice, the second with the estimator SIGKILLed halfway: the
    // restarted estimator replays the detection history into a fresh filter and rebuilds its
    // state bit for bit, so the planner makes the same decisions and the trajectory is equal.
    let run = |name: &str, kill: bool| {
        let d = Domain::new(name);
        let config = d.fast_config(|t| {
            t.insert("max_steps".into(), 24.into());
            t.insert("stop_at_target".into(), false.into());
            t["arm"]
                .as_table_mut()
                .unwrap()
                .insert("move_time_ms".into(), 40.0.into());
            t["supervisor"]
                .as_table_mut()
                .unwrap()
                .insert("backoff_ms".into(), 50.into());
        });
        let json = d.dir.path().join("s.json");
        let child = aod(&[
            "run",
            "-q",
            "--config",
            config.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ]);
        if kill {
            let sup = child.id();
            std::thread::sleep(Duration::from_millis(500));
            let pid = stage_pid(&wait_for_children(sup, 5), "estimate");
            nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(pid as i32),
                nix::sys::signal::Signal::SIGKILL,
            )
            .unwrap();
        }
        let out = wait_with_watchdog(child, Duration::from_secs(120));
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(
            out.status.code(),
            Some(2),
            "{s}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
        s
    };
    let clean = run("clean", false);
    let killed = run("resumed", true);
    assert_eq!(clean["restarts"], 0);
    assert_eq!(killed["restarts"], 1, "{killed}");
    assert_eq!(killed["detections_applied"], killed["detections_produced"]);
    assert_eq!(killed["trajectory"], clean["trajectory"]);
    assert_eq!(killed["final_confidence"], clean["final_confidence"]);
    assert_eq!(killed["estimated_best"], clean["estimated_best"]);
}

/// The default cell, config/mock.toml as shipped (rendered 1280x720 frames through the trained
/// ONNX model, 10 000 particles, DCEE), closes the loop on pixels: the run ends because the
/// detector itself reported a confidence at or above the threshold. Needs `ORT_DYLIB_PATH`
/// (scripts/test.sh sets it).
#[test]
fn the_default_cell_reaches_the_threshold_on_pixels_through_the_onnx_model() {
    let d = Domain::new("pixels");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = d.fast_config_from("mock.toml", |t| {
        // Undo the fast-test shrinking: this test is about the shipped cell.
        let e = t["estimate"].as_table_mut().unwrap();
        e.insert("particles".into(), 10_000.into());
        let det = t["detect"]["detector"].as_table_mut().unwrap();
        let model = root.join("config").join(det["model"].as_str().unwrap());
        det.insert("model".into(), model.display().to_string().into());
    });
    let json = d.dir.path().join("s.json");
    let out = wait_with_watchdog(
        aod(&[
            "run",
            "-q",
            "--config",
            config.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ]),
        Duration::from_secs(400),
    );
    let e = String::from_utf8_lossy(&out.stderr);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(out.status.code(), Some(0), "{s}\n{e}");
    assert_eq!(s["reached"], true, "{s}");
    assert!(s["final_confidence"].as_f64().unwrap() >= 0.88, "{s}");
    assert_eq!(s["detections_applied"], s["detections_produced"], "{s}");
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}
