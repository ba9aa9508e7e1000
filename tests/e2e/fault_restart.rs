//! Crash and hang faults: the supervisor restarts the stage (a hung one is found by its
//! missing heartbeat and killed), the mission completes, every detection is applied once and
//! every command executed once; nothing of the run stays behind.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{Domain, Run, oracle_run};

/// A 12-step run whose estimator crashes at step 5.
fn run_with_a_crashing_estimator(name: &str) -> Run {
    oracle_run(name, 12, &["crash:estimate@step=5"])
}

#[test]
fn a_crashed_estimator_is_restarted_and_the_run_completes_exactly_once() {
    let r = run_with_a_crashing_estimator("crash");
    r.assert_completed();
    assert_eq!(r.json["steps"], 12, "{}", r.json);
    assert_eq!(r.restarts_of("estimate"), 1, "{}", r.json);
    assert_eq!(r.json["restarts"], 1, "{}", r.json);
    assert_eq!(r.events("estimate", "exited"), ["signal 9"], "{}", r.json);
    assert_eq!(r.events("estimate", "restarted").len(), 1, "{}", r.json);
}

#[test]
fn a_crash_fault_fires_once_not_again_after_the_restart() {
    let r = run_with_a_crashing_estimator("crashonce");
    assert_eq!(r.json["faults_injected"], 1, "{}", r.json);
}

#[test]
fn crashes_of_every_stage_are_survived() {
    let r = oracle_run(
        "crashall",
        14,
        &[
            "crash:plan@step=2",
            "crash:detect@step=4",
            "crash:capture@step=6",
            "crash:estimate@step=8",
            "crash:arm@step=10",
        ],
    );
    r.assert_completed();
    assert_eq!(r.json["steps"], 14, "{}", r.json);
    for s in support::STAGES {
        assert_eq!(r.restarts_of(s), 1, "{s}: {}", r.json);
    }
    assert_eq!(r.json["faults_injected"], 5);
}

#[test]
fn a_hung_detector_is_killed_on_its_missing_heartbeat_and_restarted() {
    let r = oracle_run("hang", 10, &["hang:detect@step=3"]);
    r.assert_completed();
    assert_eq!(r.json["steps"], 10, "{}", r.json);
    assert_eq!(r.restarts_of("detect"), 1, "{}", r.json);
    let hung = r.events("detect", "hung");
    assert_eq!(hung.len(), 1, "{}", r.json);
    assert!(hung[0].contains("no heartbeat"), "{hung:?}");
    assert_eq!(r.json["faults_injected"], 1);
}

#[test]
fn under_the_never_policy_a_crash_ends_the_run_with_an_error() {
    let d = Domain::new("never");
    let r = d
        .oracle(10)
        .set("supervisor.restart", "never")
        .run_with_faults(&["crash:plan@step=3"]);
    r.assert_refused(&["stage plan exited", "restart policy `never`"]);
    assert_eq!(r.events("plan", "gave-up").len(), 1, "{}", r.json);
}
