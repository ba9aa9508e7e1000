//! End to end: `aod run` and `aod stage` as real processes over real shared memory, each
//! test in its own iceoryx2 domain (root + prefix), leaving nothing in /dev/shm.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{Domain, Run, STAGES, aod, gone, onnx_runtime, oracle_run};

use aod_pipeline::config::PipelineConfig;
use aod_pipeline::ipc::{Ipc, IpcSliceTx};
use aod_pipeline::msg::{DetectionMsg, FrameHeader, Header, HeartbeatMsg, SCHEMA_VERSION, StageId};
use aod_pipeline::port::{Receiver, Service, SliceSender, Transport, Waiter, Wake};
use nix::sys::signal::Signal;
use std::time::{Duration, Instant};

const ORACLE: &str = "mock-oracle.toml";

/// The hops of the summary's `latency_us` that every step takes.
const HOPS: [&str; 5] = [
    "arm_to_capture",
    "capture_to_detect",
    "detect_to_estimate",
    "estimate_to_plan",
    "end_to_end",
];

#[test]
fn a_mock_run_reaches_the_s1_target_and_exits_with_0() {
    let d = Domain::new("reach");
    // S1's threshold.
    d.fast(ORACLE).run(&[]).assert_reached(0.95);
}

#[test]
fn a_run_reports_each_step_live_on_stderr() {
    let r = oracle_run("progress", 2, &[]);
    assert!(r.stderr.contains("step   0"), "{}", r.stderr);
    assert!(r.stderr.contains("step   1"), "{}", r.stderr);
}

#[test]
fn a_run_prints_the_latency_of_every_hop_on_stdout() {
    let r = oracle_run("table", 3, &[]);
    for hop in HOPS {
        assert!(r.stdout.contains(hop), "{hop}:\n{}", r.stdout);
    }
}

#[test]
fn the_trajectory_has_one_viewpoint_per_step() {
    let r = oracle_run("traj", 4, &[]);
    assert_eq!(r.json["steps"], 4, "{}", r.json);
    assert_eq!(
        r.json["trajectory"].as_array().unwrap().len(),
        4,
        "{}",
        r.json
    );
}

#[test]
fn the_first_viewpoint_is_the_scenario_start() {
    let r = oracle_run("start", 1, &[]);
    // S1's start: e 45°, a 198°.
    let first = &r.json["trajectory"][0];
    assert_eq!(
        (
            first["elevation_deg"].as_f64(),
            first["azimuth_deg"].as_f64()
        ),
        (Some(45.0), Some(198.0)),
        "{}",
        r.json
    );
}

#[test]
fn every_step_produces_one_detection_that_is_applied_once() {
    let r = oracle_run("once", 4, &[]);
    assert_eq!(r.json["detections_produced"], 4, "{}", r.json);
    assert_eq!(r.json["detections_applied"], 4, "{}", r.json);
}

#[test]
fn every_hop_reports_ordered_latency_quantiles() {
    let r = oracle_run("quant", 3, &[]);
    for hop in HOPS {
        let l = &r.json["latency_us"][hop];
        let q = |k: &str| {
            l[k].as_f64()
                .unwrap_or_else(|| panic!("{hop} {k}: {}", r.json))
        };
        assert!(q("p50") > 0.0, "{hop}: {l}");
        assert!(q("p99") >= q("p50"), "{hop}: {l}");
        assert!(q("max") >= q("p99"), "{hop}: {l}");
    }
}

#[test]
fn the_summary_counts_deadline_misses_of_every_stage() {
    let r = oracle_run("misses", 2, &[]);
    assert!(r.json["deadline_misses"].is_u64(), "{}", r.json);
    for s in STAGES {
        assert!(
            r.json["deadline_misses_by_stage"][s].is_u64(),
            "{s}: {}",
            r.json
        );
    }
}

#[test]
fn the_supervisor_runs_each_stage_in_its_own_process() {
    let d = Domain::new("ps");
    // Slow moves: the stages are still up when the test looks at them.
    let run = d.oracle(3).set("arm.move_time_ms", 400.0).spawn(&[]);
    let mut names: Vec<String> = run
        .stages()
        .iter()
        .filter_map(|(_, cmd)| cmd.split(" stage ").nth(1))
        .filter_map(|rest| rest.split_whitespace().next())
        .map(str::to_string)
        .collect();
    run.wait().assert_exit(2);
    names.sort();
    assert_eq!(names, STAGES);
}

#[test]
fn the_supervisor_reaps_every_stage_when_the_run_ends() {
    let d = Domain::new("reap");
    let run = d.oracle(3).set("arm.move_time_ms", 400.0).spawn(&[]);
    let stages = run.stages();
    run.wait().assert_exit(2);
    for (p, cmd) in stages {
        // Reaped by the supervisor: the process is gone, not a zombie nor reparented.
        assert!(
            !std::path::Path::new(&format!("/proc/{p}")).exists(),
            "stage {p} ({cmd}) left behind"
        );
    }
}

#[test]
fn the_step_limit_ends_a_run_short_of_the_target_with_exit_2() {
    let d = Domain::new("limit");
    // Stops at the target as shipped, but one step is too few to reach it.
    let r = d.fast(ORACLE).set("max_steps", 1).run(&[]);
    assert_eq!(
        r.json["reached"], false,
        "one step reached S1's target: {}",
        r.json
    );
    r.assert_exit(2);
    assert_eq!(r.json["steps"], 1, "{}", r.json);
}

#[test]
fn a_missing_config_file_is_named_and_refused() {
    let d = Domain::new("nofile");
    let missing = d.dir.path().join("nope.toml");
    d.run(&missing, &[])
        .assert_refused(&["nope.toml", "cannot read"]);
}

#[test]
fn an_unknown_config_field_is_named_and_refused() {
    let d = Domain::new("field");
    d.fast(ORACLE)
        .set("arm.speed", 1)
        .run(&[])
        .assert_refused(&["pipeline.toml", "speed"]);
}

#[test]
fn an_invalid_config_value_is_refused_naming_its_field() {
    let d = Domain::new("value");
    d.fast(ORACLE)
        .set("ipc.prefix", "no spaces")
        .run(&[])
        .assert_refused(&["`ipc.prefix`"]);
}

#[test]
fn a_missing_scenario_is_refused_naming_the_field_and_the_file() {
    let d = Domain::new("scen");
    d.fast(ORACLE)
        .set("scenario", "/nonexistent/s9.toml")
        .run(&[])
        .assert_refused(&["`scenario`", "s9.toml"]);
}

#[test]
fn an_unknown_stage_name_is_refused() {
    let d = Domain::new("bogus");
    let config = d.fast(ORACLE).write();
    aod(&["stage", "bogus", "--config", config.to_str().unwrap()])
        .assert_refused(&["unknown stage \"bogus\""]);
}

/// What a lone detect stage made of frames of the given schema versions, sent in order with
/// sequence numbers 1, 2, ...: its detections, the count of refused inputs its heartbeats
/// reported, and its stderr.
fn feed_detect_stage(schemas: &[u32]) -> (Vec<DetectionMsg>, u64, String) {
    let d = Domain::new("schema");
    let path = d
        .fast(ORACLE)
        .set("capture.width", 64)
        .set("capture.height", 48)
        .write();
    let config = PipelineConfig::load(&path).unwrap();
    let g = config.frame_geometry().unwrap();
    let stage = d.stage("detect", &path);
    let mut ipc = Ipc::new(&config.file.ipc, "test-feeder").unwrap();
    let mut waiter = ipc.waiter().unwrap();
    let mut detections = ipc
        .receiver::<DetectionMsg>(Service::Detection, &mut waiter)
        .unwrap();
    let mut beats = ipc
        .receiver::<HeartbeatMsg>(Service::Heartbeat, &mut waiter)
        .unwrap();
    let mut frames = ipc
        .slice_sender::<FrameHeader, u8>(Service::Frame, g.len())
        .unwrap();
    // Wait until the detect stage is up (its first heartbeat).
    let start = Instant::now();
    let mut up = false;
    while !up {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "detect stage never came up"
        );
        let _ = waiter.wait(Duration::from_millis(100)).unwrap();
        while let Some(b) = beats.try_recv().unwrap() {
            up |= b.header.stage == StageId::Detect.index() as u32;
        }
    }
    let p = config.scenario.hemisphere.position(config.scenario.start);
    let send = |frames: &mut IpcSliceTx<FrameHeader, u8>, seq: u64, schema: u32| {
        frames
            .send_with(g.len(), |fh, _buf| {
                let mut header = Header::next(None, StageId::Capture, seq, seq);
                header.schema = schema;
                *fh = FrameHeader::rgb8_z16(header, &g, [p.x, p.y, p.z, 0.0, 0.0, 0.0]);
                Ok::<(), ()>(())
            })
            .unwrap()
            .unwrap();
    };
    for (seq, schema) in (1..).zip(schemas) {
        send(&mut frames, seq, *schema);
    }
    let good = schemas.iter().filter(|s| **s == SCHEMA_VERSION).count();
    let foreign = (schemas.len() - good) as u64;
    let (mut got, mut refused) = (Vec::new(), 0);
    let start = Instant::now();
    while (got.len() < good || refused < foreign) && start.elapsed() < Duration::from_secs(60) {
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
    let stderr = stage.stop().stderr;
    drop((frames, detections, beats, waiter, ipc));
    aod_pipeline::ipc::remove_domain_leftovers(&config.file.ipc).unwrap();
    (got, refused, stderr)
}

#[test]
fn a_stage_drops_an_input_of_a_foreign_schema_and_handles_the_next() {
    let (got, _, stderr) = feed_detect_stage(&[SCHEMA_VERSION + 41, SCHEMA_VERSION]);
    let seqs: Vec<u64> = got.iter().map(|d| d.frame_seq).collect();
    assert_eq!(
        seqs,
        [2],
        "only the frame of our schema is detected\n{stderr}"
    );
}

#[test]
fn a_stage_counts_inputs_of_a_foreign_schema_as_refused() {
    let (_, refused, stderr) = feed_detect_stage(&[SCHEMA_VERSION + 41, SCHEMA_VERSION]);
    assert_eq!(refused, 1, "{stderr}");
}

#[test]
fn a_stage_logs_the_version_of_a_refused_schema() {
    let (_, _, stderr) = feed_detect_stage(&[SCHEMA_VERSION + 41, SCHEMA_VERSION]);
    assert!(stderr.contains("schema version 42 refused"), "{stderr}");
}

/// A 30-step run in `d` whose estimate, capture and detect stages are SIGKILLed one after the
/// other. The estimator goes first: its state is rebuilt from the detection service's history,
/// kept by the detect stage's publisher.
fn run_killing_three_stages(d: &Domain) -> Run {
    let run = d
        .oracle(30)
        .set("arm.move_time_ms", 40.0)
        .set("supervisor.backoff_ms", 50)
        .spawn(&[]);
    // Each kill lands mid-run, after the step the run reports, whatever the machine's speed.
    for (step, victim) in [(4, "estimate"), (10, "capture"), (16, "detect")] {
        run.wait_for_step(step);
        run.kill_stage(victim);
    }
    run.wait()
}

#[test]
fn killed_stages_are_restarted() {
    let d = Domain::new("restart");
    let r = run_killing_three_stages(&d);
    assert_eq!(r.json["restarts"], 3, "{}", r.json);
    assert!(r.stderr.contains("restarting"), "{}", r.stderr);
}

#[test]
fn a_run_whose_stages_are_killed_completes_its_steps() {
    let d = Domain::new("complete");
    let r = run_killing_three_stages(&d);
    r.assert_exit(2);
    assert_eq!(r.json["steps"], 30, "{}", r.json);
}

#[test]
fn killed_stages_lose_and_repeat_no_detection() {
    let d = Domain::new("exactly");
    let r = run_killing_three_stages(&d);
    assert_eq!(
        r.json["detections_applied"], r.json["detections_produced"],
        "{}",
        r.json
    );
}

#[test]
fn after_a_sigkill_of_everything_the_next_run_cleans_up_and_works() {
    let d = Domain::new("kill9");
    let long = d.oracle(100_000).set("arm.move_time_ms", 20.0);
    let run = long.spawn(&[]);
    run.wait_for_step(3);
    run.kill_all();
    assert!(
        !d.shm_leftovers().is_empty(),
        "not a test of the clean-up: the SIGKILLed run left no shared memory behind"
    );
    // The same domain again: the start removes the dead nodes' leftovers, the run works, and
    // afterwards nothing is left (checked by `run`).
    d.oracle(3).run(&[]).assert_exit(2);
}

/// A long run in `d` that gets `sig` once its stages are up: what it left, and its stages.
fn interrupt(d: &Domain, sig: Signal) -> (Run, Vec<u32>) {
    let run = d.oracle(100_000).set("arm.move_time_ms", 20.0).spawn(&[]);
    let stages: Vec<u32> = run.stages().iter().map(|(p, _)| *p).collect();
    run.wait_for_step(2);
    run.signal(sig);
    (run.wait(), stages)
}

fn assert_stopped_without_sigkill(r: &Run, stages: &[u32]) {
    assert!(
        !r.stderr.contains("SIGKILL"),
        "every stage stopped on SIGTERM: {}",
        r.stderr
    );
    for p in stages {
        assert!(gone(*p), "stage {p} still running");
    }
}

#[test]
fn sigterm_to_the_supervisor_stops_every_stage_without_a_sigkill() {
    let d = Domain::new("term");
    let (r, stages) = interrupt(&d, Signal::SIGTERM);
    assert_stopped_without_sigkill(&r, &stages);
}

#[test]
fn sigint_to_the_supervisor_stops_every_stage_without_a_sigkill() {
    let d = Domain::new("int");
    let (r, stages) = interrupt(&d, Signal::SIGINT);
    assert_stopped_without_sigkill(&r, &stages);
}

#[test]
fn an_interrupted_run_exits_with_1_and_reports_it() {
    let d = Domain::new("intr");
    let (r, _) = interrupt(&d, Signal::SIGTERM);
    r.assert_exit(1);
    assert!(r.stderr.contains("interrupted"), "{}", r.stderr);
    assert_eq!(r.json["reached"], false, "{}", r.json);
}

/// CPU time (user + system) of a process, in clock ticks.
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let rest = stat.rsplit_once(')').unwrap().1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the comm: state(0) ppid(1) ... utime(11) stime(12).
    f[11].parse::<u64>().unwrap() + f[12].parse::<u64>().unwrap()
}

/// A plan stage started on its own in `d`, past its start-up (no timing is asserted).
fn lone_plan_stage(d: &Domain) -> support::StageProcess {
    let stage = d.stage("plan", &d.fast(ORACLE).write());
    std::thread::sleep(Duration::from_millis(500));
    stage
}

#[test]
fn an_idle_stage_sleeps_in_its_waitset() {
    let d = Domain::new("idle");
    let stage = lone_plan_stage(&d);
    // Further past start-up, then over a while with no input: a busy-polling loop would burn
    // a whole CPU (about 100 ticks a second); a stage asleep in its WaitSet only heartbeats.
    std::thread::sleep(Duration::from_millis(500));
    let before = cpu_ticks(stage.pid());
    std::thread::sleep(Duration::from_millis(2000));
    let used = cpu_ticks(stage.pid()) - before;
    stage.stop();
    assert!(used <= 10, "an idle stage used {used} ticks of CPU");
}

#[test]
fn a_run_carries_no_iceoryx2_configuration_warning() {
    // iceoryx2 is handed the pipeline's configuration as its global one, so no stage process
    // (nor the supervisor) looks for config files and warns that it found none.
    let r = oracle_run("quiet", 2, &[]);
    assert!(r.stderr.contains("step   1"), "{}", r.stderr);
    assert!(
        !r.stderr.contains("No config file was loaded"),
        "{}",
        r.stderr
    );
    assert!(!r.stderr.contains("global_config"), "{}", r.stderr);
}

#[test]
fn a_lone_stage_exits_with_0_on_sigterm() {
    let d = Domain::new("lone");
    lone_plan_stage(&d).stop().assert_exit(0);
}

#[test]
fn the_last_stage_of_a_domain_removes_its_shared_memory_on_the_way_out() {
    let d = Domain::new("last");
    lone_plan_stage(&d).stop();
    assert!(d.shm_leftovers().is_empty(), "{:?}", d.shm_leftovers());
}

/// Fails unless config/`name`, made fast, completes 8 steps.
fn assert_runs_end_to_end(name: &str) {
    let d = Domain::new(name.trim_end_matches(".toml"));
    let r = d.fast(name).steps(8).run(&[]);
    r.assert_completed();
    assert_eq!(r.json["steps"], 8, "{}", r.json);
}

#[test]
fn the_render_cell_runs_end_to_end() {
    assert_runs_end_to_end("mock-render.toml");
}

#[test]
fn the_mock_ur_cell_runs_end_to_end() {
    assert_runs_end_to_end("mock-ur.toml");
}

/// The commands `aod run` recorded on `/aod/command`: (cell, commanded TCP pose) per step.
fn recorded_commands(recording: &std::path::Path) -> Vec<((u8, u8), [f64; 6])> {
    let r = aod_drivers::mcap::McapReader::open(recording).unwrap();
    r.messages("/aod/command")
        .unwrap()
        .iter()
        .map(|m| {
            let c: aod_pipeline::msg::CommandMsg = serde_json::from_slice(&m.data).unwrap();
            ((c.row, c.col), c.pose)
        })
        .collect()
}

#[test]
fn the_hand_eye_moves_the_commanded_tcp_and_leaves_the_camera_where_it_was() {
    // The mock UR cell as shipped (camera 8.6 cm off the flange) and with the camera at the
    // flange: the same viewpoints, TCP poses apart by the offset, camera poses equal.
    let run = |name: &str, at_flange: bool| {
        let d = Domain::new(name);
        let out = d.dir.path().join("run.mcap");
        let mut cell = d.fast("mock-ur.toml").steps(6);
        if at_flange {
            cell = cell.set(
                "arm.hand_eye.translation",
                toml::Value::try_from([0.0; 3]).unwrap(),
            );
        }
        let r = cell.run(&["--quiet", "--record", out.to_str().unwrap()]);
        r.assert_completed();
        let config = PipelineConfig::load(&cell.write()).unwrap();
        (recorded_commands(&out), config.hand_eye)
    };
    let (mounted, he) = run("hem", false);
    let (flange, identity) = run("hef", true);
    assert!((he.translation.vector.norm() - 0.086).abs() < 0.001, "{he}");
    assert_eq!(identity, nalgebra::Isometry3::identity());
    assert_eq!(mounted.len(), flange.len());
    assert!(mounted.len() >= 6, "{mounted:?}");
    for ((cell_m, tcp_m), (cell_f, tcp_f)) in mounted.iter().zip(&flange) {
        assert_eq!(cell_m, cell_f, "the same viewpoints");
        let position = |p: &[f64; 6]| nalgebra::Vector3::new(p[0], p[1], p[2]);
        let apart = (position(tcp_m) - position(tcp_f)).norm();
        assert!((apart - 0.086).abs() < 0.001, "TCPs {apart} m apart");
        let camera = aod_stages::pose::camera_from_tcp(&aod_stages::pose::TcpPose(*tcp_m), &he);
        let moved = (camera.translation.vector - position(tcp_f)).norm();
        assert!(moved < 0.001, "the camera moved {moved} m");
    }
}

#[test]
fn a_restarted_estimator_resumes_exactly_where_it_was() {
    // The same seeded run twice, the second with the estimator SIGKILLed halfway: the
    // restarted estimator replays the detection history into a fresh filter and rebuilds its
    // state bit for bit, so the planner makes the same decisions and the trajectory is equal.
    let run = |name: &str, kill: bool| {
        let d = Domain::new(name);
        let run = d
            .oracle(24)
            .set("arm.move_time_ms", 40.0)
            .set("supervisor.backoff_ms", 50)
            .spawn(&[]);
        if kill {
            run.wait_for_step(12);
            run.kill_stage("estimate");
        }
        let r = run.wait();
        r.assert_exit(2);
        r.json
    };
    let clean = run("clean", false);
    let killed = run("resumed", true);
    assert_eq!(clean["restarts"], 0, "{clean}");
    assert_eq!(killed["restarts"], 1, "not a test of a restart: {killed}");
    let outcome = |s: &serde_json::Value| {
        (
            s["trajectory"].clone(),
            s["final_confidence"].clone(),
            s["estimated_best"].clone(),
        )
    };
    assert_eq!(outcome(&killed), outcome(&clean));
}

/// The default cell, config/mock.toml as shipped (rendered 1280x720 frames through the trained
/// ONNX model, 10 000 particles, DCEE), closes the loop on pixels: the run ends because the
/// detector itself reported a confidence at or above the threshold.
#[test]
fn the_default_cell_reaches_the_threshold_on_pixels_through_the_onnx_model() {
    let d = Domain::new("pixels");
    d.shipped("mock.toml")
        .set(
            "detect.detector.runtime",
            onnx_runtime().display().to_string(),
        )
        // The mock arm's motion time is wall time only: it changes no figure of the run.
        .set("arm.move_time_ms", 5.0)
        .run(&[])
        .assert_reached(0.89);
}
