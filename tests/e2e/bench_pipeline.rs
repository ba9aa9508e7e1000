//! End to end: `aod bench` as a real process, starting real stage processes over iceoryx2
//! shared memory and over Unix sockets, each test in its own domain (root + prefix), small
//! frame counts, nothing left in /dev/shm. No assertion on any measured figure. Each test
//! runs the smallest bench that shows its behaviour.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{Domain, children_of, wait_with_watchdog};

use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

fn sockets(dir: &Path) -> Vec<PathBuf> {
    aod_pipeline::uds::sockets_under(dir)
}

/// The hop names of the bench's JSON, as the monitor names them.
const HOPS: [&str; 7] = [
    "arm_to_capture",
    "capture_to_detect",
    "detect_to_estimate",
    "estimate_to_plan",
    "plan_to_arm",
    "end_to_end",
    "overhead",
];

/// What a finished small bench left: its output, its JSON report and its Markdown file.
struct Finished {
    out: std::process::Output,
    json: serde_json::Value,
    md: String,
}

impl Finished {
    fn stdout(&self) -> String {
        String::from_utf8_lossy(&self.out.stdout).into_owned()
    }
}

/// A small complete bench in `d`: 12 measured frames after 3 of warm-up, 64×48 frames, the
/// given transports and rates; it must exit 0.
fn small_bench(d: &Domain, transports: &str, rates: &str) -> Finished {
    small_bench_with(d, transports, rates, &[])
}

/// [`small_bench`] with `extra` options.
fn small_bench_with(d: &Domain, transports: &str, rates: &str, extra: &[&str]) -> Finished {
    let json = d.dir.path().join("bench.json");
    let md = d.dir.path().join("bench.md");
    let mut args = vec![
        "--frames",
        "12",
        "--warmup",
        "3",
        "--rates",
        rates,
        "--sizes",
        "64x48",
        "--transports",
        transports,
        "--idle-s",
        "0.3",
        "--json",
        json.to_str().unwrap(),
        "--markdown",
        md.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = wait_with_watchdog(d.bench(&args).spawn().unwrap(), Duration::from_secs(180));
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    Finished {
        json: serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap(),
        md: std::fs::read_to_string(&md).unwrap(),
        out,
    }
}

#[test]
fn a_complete_bench_says_complete_and_where_it_ran() {
    let d = Domain::new("bdone");
    let r = small_bench(&d, "zero-copy", "max").json;
    assert_eq!(r["complete"], true, "{r}");
    assert!(r["frames_dropped"].is_u64(), "{r}");
    assert!(r["machine"]["nproc"].as_u64().unwrap() >= 1, "{r}");
}

#[test]
fn the_json_has_a_row_for_every_hop_transport_and_rate() {
    let d = Domain::new("bhops");
    let r = small_bench(&d, "zero-copy,uds-copy", "max,50").json;
    let hops = r["hops"].as_array().unwrap();
    for transport in ["zero-copy", "uds-copy"] {
        for rate in [serde_json::Value::Null, serde_json::json!(50.0)] {
            for hop in HOPS {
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
            }
        }
    }
    assert_eq!(hops.len(), 2 * 2 * HOPS.len(), "{r}");
}

#[test]
fn every_hop_row_has_a_sample_per_measured_frame_and_ordered_percentiles() {
    let d = Domain::new("bqs");
    let r = small_bench(&d, "zero-copy", "max").json;
    for e in r["hops"].as_array().unwrap() {
        let n = e["samples"].as_u64().unwrap();
        // plan_to_arm has one sample fewer: the last command ends the loop.
        assert!((11..=12).contains(&n), "{e}");
        let q: Vec<f64> = ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"]
            .iter()
            .map(|k| e[*k].as_f64().unwrap())
            .collect();
        assert!(q[0] > 0.0 && q.windows(2).all(|w| w[0] <= w[1]), "{e}");
    }
}

#[test]
fn every_case_measures_every_frame_and_drops_none() {
    let d = Domain::new("bcases");
    let r = small_bench(&d, "zero-copy,uds-copy", "max").json;
    let cases = r["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 2, "{r}");
    for c in cases {
        assert_eq!(c["complete"], true, "{c}");
        assert_eq!(c["measured"], 12, "{c}");
        assert_eq!(c["frames_dropped"], 0, "{c}");
        assert_eq!(c["frames_captured"], 15, "{c}");
    }
}

#[test]
fn a_case_run_in_two_rounds_pools_both_runs() {
    let d = Domain::new("brnd");
    let r = small_bench_with(&d, "zero-copy", "max", &["--rounds", "2"]).json;
    let c = &r["cases"][0];
    assert_eq!(
        (
            r["rounds"].as_u64(),
            r["cases"].as_array().map(Vec::len),
            c["measured"].as_u64(),
            c["frames_captured"].as_u64()
        ),
        (Some(2), Some(1), Some(24), Some(30)),
        "{r}"
    );
}

#[test]
fn every_stage_of_every_case_has_its_cpu_busy_and_idle() {
    let d = Domain::new("bcpu");
    let r = small_bench(&d, "zero-copy", "max").json;
    let cpu = r["cpu"].as_array().unwrap();
    let stages: Vec<&str> = cpu.iter().map(|c| c["stage"].as_str().unwrap()).collect();
    for s in ["arm", "capture", "detect", "estimate", "plan"] {
        assert!(stages.contains(&s), "no CPU row of {s}: {r}");
    }
    assert_eq!(cpu.len(), 5, "{r}");
    for c in cpu {
        assert!(c["idle_cpu_percent"].as_f64().unwrap() >= 0.0, "{c}");
        assert!(c["idle_s"].as_f64().unwrap() > 0.0, "{c}");
    }
}

#[test]
fn every_hop_of_the_copying_transport_has_its_ratio_to_zero_copy() {
    let d = Domain::new("bratio");
    let f = small_bench(&d, "zero-copy,uds-copy", "max");
    let ratios = f.json["ratios"].as_array().unwrap();
    for hop in HOPS {
        assert!(
            ratios
                .iter()
                .any(|x| x["hop"] == hop && x["versus"] == "uds-copy / zero-copy"),
            "no ratio of {hop}: {}",
            f.json
        );
    }
    assert_eq!(ratios.len(), HOPS.len(), "{}", f.json);
    assert!(
        f.stdout().contains("| uds-copy / zero-copy |"),
        "{}",
        f.stdout()
    );
}

#[test]
fn the_tables_name_the_hops_as_the_json_does() {
    let d = Domain::new("btable");
    let stdout = small_bench(&d, "zero-copy", "max").stdout();
    for hop in HOPS {
        assert!(stdout.contains(&format!("| {hop} |")), "{hop}: {stdout}");
    }
}

#[test]
fn the_markdown_file_is_what_was_printed() {
    let d = Domain::new("bmd");
    let f = small_bench(&d, "zero-copy", "max");
    assert_eq!(f.md, f.stdout());
}

#[test]
fn a_bench_leaves_no_shared_memory_and_no_sockets() {
    let d = Domain::new("bclean");
    small_bench(&d, "zero-copy,uds-copy", "max");
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
    assert!(
        sockets(d.dir.path()).is_empty(),
        "{:?}",
        sockets(d.dir.path())
    );
}

/// A long, slow bench (20 frames a second, 100 000 frames, 64×48) over `transport` in `d`,
/// with `extra` arguments: a fault injected into it lands mid-run.
fn slow_bench(d: &Domain, transport: &str, extra: &[&str]) -> Child {
    let json = d.dir.path().join("bench.json");
    let mut args = vec![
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
    ];
    args.extend_from_slice(extra);
    d.bench(&args).spawn().unwrap()
}

/// The pid of the bench's `stage` process, once it has started (watchdog 60 s), then
/// `settle` for the loop to run.
fn stage_of(bench: u32, stage: &str, settle: Duration) -> u32 {
    let start = Instant::now();
    let needle = format!(" stage {stage} ");
    loop {
        if let Some((p, _)) = children_of(bench)
            .into_iter()
            .find(|(_, cmd)| cmd.contains(&needle))
        {
            std::thread::sleep(settle);
            return p;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the bench never started a {stage} stage"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Kills the detect stage of a slow bench over `transport` mid-run; the bench must fail,
/// say which stage died and how, and leave nothing behind.
fn kill_detect_mid_bench(transport: &str) {
    let d = Domain::new(&format!("bkill{}", &transport[..3]));
    let json = d.dir.path().join("bench.json");
    let child = slow_bench(&d, transport, &[]);
    let bench = child.id();
    let detect = stage_of(bench, "detect", Duration::from_millis(700));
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

#[test]
fn a_stage_killed_mid_bench_over_zero_copy_makes_it_fail_with_complete_false() {
    kill_detect_mid_bench("zero-copy");
}

#[test]
fn a_stage_killed_mid_bench_over_sockets_makes_it_fail_with_complete_false() {
    kill_detect_mid_bench("uds-copy");
}

/// `aod bench ARGS` must exit 1 with an error that contains `needle` and no panic.
fn refused(name: &str, args: &[&str], needle: &str) {
    let d = Domain::new(name);
    let out = wait_with_watchdog(d.bench(args).spawn().unwrap(), Duration::from_secs(60));
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {e}");
    assert!(
        e.contains(needle) && !e.contains("panicked"),
        "{args:?}: {e}"
    );
}

#[test]
fn a_size_without_x_is_refused_asking_for_wxh() {
    refused("bsize", &["--sizes", "1280"], "WxH");
}

#[test]
fn an_unknown_transport_is_refused_by_name() {
    refused("btransport", &["--transports", "dds"], "dds");
}

#[test]
fn an_unknown_rate_is_refused_by_name() {
    refused("brate", &["--rates", "fast"], "fast");
}

#[test]
fn zero_frames_are_refused() {
    refused("bframes", &["--frames", "0"], "--frames");
}

#[test]
fn aod_run_refuses_the_bench_only_transports() {
    let d = Domain::new("brun");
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
    let run = d
        .command(&["run", "--config", path.to_str().unwrap()])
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
    let child = slow_bench(&d, "uds-copy", &["--watchdog-s", "1"]);
    let estimate = stage_of(child.id(), "estimate", Duration::from_millis(500));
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
