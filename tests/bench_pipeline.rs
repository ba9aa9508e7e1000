//! End to end: `aod bench` as a real process, starting real stage processes over iceoryx2
//! shared memory and over Unix sockets, each test in its own domain (root + prefix), small
//! frame counts, nothing left in /dev/shm. No assertion on any measured figure.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod support;
use support::{Domain, children_of, wait_with_watchdog};

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const AOD: &str = env!("CARGO_BIN_EXE_aod");

/// What the bench tests add to a domain: `aod bench` run inside it.
trait BenchDomain {
    fn root(&self) -> String;
    fn bench(&self, args: &[&str]) -> Child;
}

impl BenchDomain for Domain {
    fn root(&self) -> String {
        format!("{}/iox/", self.dir.path().display())
    }

    /// `aod bench` on config/bench.toml in this domain.
    fn bench(&self, args: &[&str]) -> Child {
        let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/bench.toml");
        Command::new(AOD)
            .arg("bench")
            .arg("--config")
            .arg(config)
            .args(args)
            .env("AOD_IPC_ROOT", self.root())
            .env("AOD_IPC_PREFIX", &self.prefix)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }
}

fn sockets(dir: &Path) -> Vec<PathBuf> {
    aod_pipeline::uds::sockets_under(dir)
}

#[test]
fn json_has_every_field_and_hop_for_both_transports() {
    let d = Domain::new("bjson");
    let json = d.dir.path().join("bench.json");
    let md = d.dir.path().join("bench.md");
    let out = wait_with_watchdog(
        d.bench(&[
            "--frames",
            "12",
            "--warmup",
            "3",
            "--rates",
            "max,50",
            "--sizes",
            "64x48",
            "--transports",
            "zero-copy,uds-copy",
            "--idle-s",
            "0.3",
            "--json",
            json.to_str().unwrap(),
            "--markdown",
            md.to_str().unwrap(),
        ]),
        Duration::from_secs(180),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{stderr}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["complete"], true, "{r}");
    assert!(r["frames_dropped"].is_u64(), "{r}");
    assert!(r["machine"]["nproc"].as_u64().unwrap() >= 1);
    let hops = r["hops"].as_array().unwrap();
    for transport in ["zero-copy", "uds-copy"] {
        for rate in [serde_json::Value::Null, serde_json::json!(50.0)] {
            for hop in [
                "arm->capture",
                "capture->detect",
                "detect->estimate",
                "estimate->plan",
                "plan->arm",
                "end-to-end",
                "overhead",
            ] {
                let e = hops
                    .iter()
                    .find(|h| {
                        h["transport"] == transport && h["hop"] == hop && h["rate_hz"] == rate
                    })
                    .unwrap_or_else(|| panic!("no {transport} {hop} at {rate}: {r}"));
                assert_eq!(
                    (e["width"].as_u64(), e["height"].as_u64()),
                    (Some(64), Some(48))
                );
                let n = e["samples"].as_u64().unwrap();
                // plan->arm has one sample fewer: the last command ends the loop.
                assert!((11..=12).contains(&n), "{e}");
                let q: Vec<f64> = ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"]
                    .iter()
                    .map(|k| e[*k].as_f64().unwrap())
                    .collect();
                assert!(q[0] > 0.0 && q.windows(2).all(|w| w[0] <= w[1]), "{e}");
            }
        }
    }
    let cases = r["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 4, "{r}");
    for c in cases {
        assert_eq!(c["complete"], true, "{c}");
        assert_eq!(c["measured"], 12, "{c}");
        assert_eq!(c["frames_dropped"], 0, "{c}");
        assert_eq!(c["frames_captured"], 15, "{c}");
    }
    // Five stages' CPU in every case, and ratios for every hop of each case pair.
    assert_eq!(r["cpu"].as_array().unwrap().len(), 4 * 5, "{r}");
    for c in r["cpu"].as_array().unwrap() {
        assert!(c["idle_cpu_percent"].as_f64().unwrap() >= 0.0);
        assert!(c["idle_s"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(r["ratios"].as_array().unwrap().len(), 2 * 7, "{r}");
    assert!(stdout.contains("| uds-copy / zero-copy |"), "{stdout}");
    assert_eq!(std::fs::read_to_string(&md).unwrap(), stdout);
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    assert!(
        sockets(d.dir.path()).is_empty(),
        "{:?}",
        sockets(d.dir.path())
    );
}

#[test]
fn a_stage_killed_mid_bench_makes_it_fail_with_complete_false() {
    for transport in ["zero-copy", "uds-copy"] {
        let d = Domain::new(&format!("bkill{}", &transport[..3]));
        let json = d.dir.path().join("bench.json");
        // Slow and long: the kill lands mid-run.
        let child = d.bench(&[
            "--frames",
            "100000",
            "--warmup",
            "1",
            "--rates",
            "20",
            "--sizes",
            "64x48",
            "--transports",
            transport,
            "--idle-s",
            "0",
            "--json",
            json.to_str().unwrap(),
        ]);
        let bench = child.id();
        let start = Instant::now();
        let mut detect = None;
        while detect.is_none() && start.elapsed() < Duration::from_secs(60) {
            detect = children_of(bench)
                .into_iter()
                .find(|(_, cmd)| cmd.contains(" stage detect "))
                .map(|(p, _)| p);
            std::thread::sleep(Duration::from_millis(20));
        }
        let detect = detect.expect("the bench never started a detect stage");
        std::thread::sleep(Duration::from_millis(700));
        let stages: Vec<u32> = children_of(bench).into_iter().map(|(p, _)| p).collect();
        assert_eq!(stages.len(), 5, "{:?}", children_of(bench));
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(detect as i32),
            nix::sys::signal::Signal::SIGKILL,
        )
        .unwrap();
        let out = wait_with_watchdog(child, Duration::from_secs(120));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{stderr}");
        assert!(
            stderr.contains("stage detect exited (signal 9)"),
            "{transport}: {stderr}"
        );
        assert!(String::from_utf8_lossy(&out.stdout).contains("INCOMPLETE"));
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(r["complete"], false, "{r}");
        assert_eq!(r["cases"][0]["complete"], false, "{r}");
        assert!(r["cases"][0]["error"].as_str().unwrap().contains("detect"));
        // Every other stage was stopped and reaped (gone, not reparented).
        for p in stages {
            assert!(
                !Path::new(&format!("/proc/{p}")).exists(),
                "stage {p} left running"
            );
        }
        assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
        assert!(sockets(d.dir.path()).is_empty());
    }
}

#[test]
fn bad_arguments_give_clear_errors() {
    let d = Domain::new("bargs");
    for (args, needle) in [
        (&["--sizes", "1280"][..], "WxH"),
        (&["--transports", "dds"][..], "dds"),
        (&["--rates", "fast"][..], "fast"),
        (&["--frames", "0"][..], "--frames"),
    ] {
        let out = wait_with_watchdog(d.bench(args), Duration::from_secs(60));
        let e = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {e}");
        assert!(
            e.contains(needle) && !e.contains("panicked"),
            "{args:?}: {e}"
        );
    }
    // `aod run` refuses the bench-only transports instead of stalling on them.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("config/bench.toml")).unwrap();
    let mut t: toml::Table = toml::from_str(&text).unwrap();
    let scenario = root.join("config").join(t["scenario"].as_str().unwrap());
    t.insert("scenario".into(), scenario.display().to_string().into());
    t["ipc"]
        .as_table_mut()
        .unwrap()
        .insert("transport".into(), "uds".into());
    let path = d.dir.path().join("uds.toml");
    std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
    let run = Command::new(AOD)
        .args(["run", "--config", path.to_str().unwrap()])
        .env("AOD_IPC_ROOT", d.root())
        .env("AOD_IPC_PREFIX", &d.prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_with_watchdog(run, Duration::from_secs(60));
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(
        e.contains("`ipc.transport`") && e.contains("aod bench"),
        "{e}"
    );
}

#[test]
fn frames_that_stop_arriving_trip_the_watchdog() {
    let d = Domain::new("bstall");
    let json = d.dir.path().join("bench.json");
    let child = d.bench(&[
        "--frames",
        "100000",
        "--warmup",
        "1",
        "--rates",
        "20",
        "--sizes",
        "64x48",
        "--transports",
        "uds-copy",
        "--idle-s",
        "0",
        "--watchdog-s",
        "1",
        "--json",
        json.to_str().unwrap(),
    ]);
    let bench = child.id();
    let start = Instant::now();
    let mut estimate = None;
    while estimate.is_none() && start.elapsed() < Duration::from_secs(60) {
        estimate = children_of(bench)
            .into_iter()
            .find(|(_, cmd)| cmd.contains(" stage estimate "))
            .map(|(p, _)| p);
        std::thread::sleep(Duration::from_millis(20));
    }
    let estimate = estimate.expect("the bench never started an estimate stage");
    std::thread::sleep(Duration::from_millis(500));
    // Alive but frozen: nothing dies, the frames just stop.
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(estimate as i32),
        nix::sys::signal::Signal::SIGSTOP,
    )
    .unwrap();
    let out = wait_with_watchdog(child, Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("frames stopped arriving"), "{stderr}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["complete"], false, "{r}");
    assert!(
        !Path::new(&format!("/proc/{estimate}")).exists(),
        "frozen stage left behind"
    );
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    assert!(sockets(d.dir.path()).is_empty());
}
