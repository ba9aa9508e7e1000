//! Missions that outlive their supervisor (`aod run --run-dir DIR`): SIGKILLed mid-mission, the
//! supervisor is started again on DIR and finishes that mission, with the trajectory of an
//! uninterrupted run; a finished mission is not redone; a damaged, foreign or busy run
//! directory is refused before anything moves, naming the file.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use std::path::{Path, PathBuf};
use support::{Domain, Run};

/// The steps of every mission here.
const STEPS: u64 = 20;

/// `aod run --run-dir DIR` on the domain's fast oracle cell (20 steps), to the end.
fn run(d: &Domain, config: &Path, dir: &Path, more: &[&str]) -> Run {
    let mut args = vec!["--run-dir", dir.to_str().unwrap()];
    args.extend_from_slice(more);
    d.run(config, &args)
}

/// A mission (`aod run --run-dir DIR MORE...`) whose supervisor was SIGKILLed once step `k`
/// was reported: its run directory.
fn killed_after(d: &Domain, config: &Path, k: u64, more: &[&str]) -> PathBuf {
    let dir = d.dir.path().join("mission");
    let mut args = vec!["--run-dir", dir.to_str().unwrap()];
    args.extend_from_slice(more);
    let running = d.spawn(config, &args);
    running.wait_for_step(k);
    running.kill_supervisor();
    dir
}

/// The uninterrupted mission of `config` (in a run directory of its own).
fn reference(d: &Domain, config: &Path) -> Run {
    let r = run(d, config, &d.dir.path().join("reference"), &[]);
    r.assert_completed();
    r
}

#[test]
fn a_mission_resumed_after_its_supervisor_was_killed_is_the_uninterrupted_one() {
    let d = Domain::new("msnresume");
    let config = d.oracle(STEPS).write();
    let whole = reference(&d, &config);
    let dir = killed_after(&d, &config, 8, &[]);
    let r = run(&d, &config, &dir, &[]);
    r.assert_completed();
    assert!(r.stderr.contains("resuming the mission"), "{}", r.stderr);
    assert_eq!(r.json["trajectory"], whole.json["trajectory"], "{}", r.json);
    assert_eq!(r.json["steps"], STEPS, "{}", r.json);
    let after = r.json["resumed_after"][0].as_u64().unwrap();
    assert!((9..STEPS).contains(&after), "{}", r.json);
    assert_eq!(r.json["commands_executed_twice"], 0, "{}", r.json);
    assert_eq!(r.json["detections_applied"], STEPS, "{}", r.json);
}

#[test]
fn a_finished_mission_is_not_redone() {
    let d = Domain::new("msndone");
    let config = d.oracle(STEPS).write();
    let dir = d.dir.path().join("done");
    run(&d, &config, &dir, &[]).assert_completed();
    let log = std::fs::read_to_string(dir.join("arm.sent.log")).unwrap();
    let again = run(&d, &config, &dir, &[]);
    again.assert_exit(2);
    assert!(again.stderr.contains("has finished"), "{}", again.stderr);
    assert!(
        again.stdout.contains("step_limit after 20 steps"),
        "{}",
        again.stdout
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("arm.sent.log")).unwrap(),
        log
    );
}

#[test]
fn new_starts_the_mission_over() {
    let d = Domain::new("msnnew");
    let config = d.oracle(STEPS).write();
    let dir = killed_after(&d, &config, 4, &[]);
    let r = run(&d, &config, &dir, &["--new"]);
    r.assert_completed();
    assert_eq!(r.json["resumed_after"], serde_json::json!([]), "{}", r.json);
    assert_eq!(r.json["commands_to_robot"], STEPS - 1, "{}", r.json);
}

#[test]
fn a_mission_of_another_config_is_refused_naming_both() {
    let d = Domain::new("msnother");
    let config = d.oracle(STEPS).write();
    let dir = killed_after(&d, &config, 3, &[]);
    let other = d.dir.path().join("other.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&other, text.replace("seed = 1", "seed = 2")).unwrap();
    let r = run(&d, &other, &dir, &[]);
    r.assert_refused(&[
        "mission.toml",
        "pipeline.toml",
        "other.toml",
        "sha256",
        "--new",
    ]);
}

#[test]
fn a_directory_its_supervisor_still_holds_is_refused() {
    let d = Domain::new("msnbusy");
    let config = d
        .oracle(200)
        .set("arm.move_time_ms", 100.0)
        .set("supervisor.stop_timeout_ms", 200)
        .write();
    let dir = d.dir.path().join("busy");
    let first = d.spawn(&config, &["--run-dir", dir.to_str().unwrap()]);
    first.wait_for_step(1);
    let second = support::finish(
        d.command(&["run", "--config", config.to_str().unwrap()])
            .args(["--run-dir", dir.to_str().unwrap()]),
    );
    first.kill_all();
    second.assert_refused(&["lock", "held by another `aod run`"]);
}

/// Damages one file of a mission killed after step 3, then resumes it: refused, naming the
/// file and saying what is wrong, and nothing moved.
fn refused_when_damaged(name: &str, file: &str, damage: impl Fn(&str) -> String, says: &str) {
    let d = Domain::new(name);
    let config = d.oracle(STEPS).write();
    // A fault at step 1, so that the fault log is there to damage.
    let dir = killed_after(&d, &config, 3, &["--fault", "black-frames:capture@step=1"]);
    let path = dir.join(file);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    std::fs::write(&path, damage(&text)).unwrap();
    let moves = std::fs::read_to_string(dir.join("arm.sent.log")).unwrap_or_default();
    let r = run(&d, &config, &dir, &[]);
    r.assert_refused(&[file, says]);
    assert_eq!(
        std::fs::read_to_string(dir.join("arm.sent.log")).unwrap_or_default(),
        moves,
        "something moved"
    );
}

fn half(t: &str) -> String {
    t[..t.len() / 2].to_string()
}

#[test]
fn a_truncated_mission_file_is_refused() {
    refused_when_damaged("msnmission", "mission.toml", half, "truncated or corrupt");
}

#[test]
fn a_mission_file_of_another_version_is_refused() {
    refused_when_damaged(
        "msnversion",
        "mission.toml",
        |t| t.replace("aod = \"", "aod = \"0.0.0-"),
        "written by aod 0.0.0-",
    );
}

#[test]
fn a_truncated_estimator_checkpoint_is_refused() {
    refused_when_damaged(
        "msncheckpoint",
        "estimate.checkpoint.toml",
        half,
        "truncated or corrupt",
    );
}

#[test]
fn an_estimator_checkpoint_whose_history_disagrees_is_refused() {
    refused_when_damaged(
        "msnhistory",
        "estimate.checkpoint.toml",
        |t| t.replacen("applied = ", "applied = 1", 1),
        "`applied`",
    );
}

#[test]
fn a_corrupt_arm_checkpoint_is_refused() {
    refused_when_damaged(
        "msnarm",
        "arm.last.toml",
        |t| t.replace("seq = ", "seq = \"x"),
        "truncated or corrupt",
    );
}

#[test]
fn an_arm_checkpoint_ahead_of_the_estimator_is_refused() {
    refused_when_damaged(
        "msnarmahead",
        "arm.last.toml",
        |t| t.replacen("seq = ", "seq = 9", 1),
        "the estimator's checkpoint",
    );
}

#[test]
fn a_truncated_move_log_is_refused() {
    refused_when_damaged(
        "msnlog",
        "arm.sent.log",
        |t| t.trim_end().to_string(),
        "truncated",
    );
}

#[test]
fn a_corrupt_fault_log_is_refused() {
    refused_when_damaged(
        "msnfaults",
        "faults.log",
        |t| format!("{t}garbage\n"),
        "not `STEP SPEC`",
    );
}
