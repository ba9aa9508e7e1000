//! Crash and hang faults: the supervisor restarts the stage (a hung one is found by its
//! missing heartbeat and killed), the mission completes, every detection is applied once and
//! every command executed once; nothing of the run stays behind.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod support;
use support::Domain;

#[test]
fn a_crashed_estimator_is_restarted_and_resumes_exactly_once() {
    let d = Domain::new("crash");
    let config = d.config(12, |_| {});
    let r = d.run(&config, &["--fault", "crash:estimate@step=5"]);
    assert_eq!(r.code, Some(2), "step limit\n{}", r.stderr);
    r.assert_invariants();
    assert_eq!(r.json["steps"], 12, "{}", r.json);
    assert_eq!(r.restarts_of("estimate"), 1, "{}", r.json);
    assert_eq!(r.json["restarts"], 1);
    assert_eq!(
        r.json["faults_injected"], 1,
        "the crash fires once, not after the restart"
    );
    let exits = r.events("estimate", "exited");
    assert_eq!(exits, ["signal 9"], "{}", r.json);
    assert_eq!(r.events("estimate", "restarted").len(), 1);
}

#[test]
fn crashes_of_every_stage_are_survived() {
    let d = Domain::new("crashall");
    let config = d.config(14, |_| {});
    let r = d.run(
        &config,
        &[
            "--fault",
            "crash:plan@step=2",
            "--fault",
            "crash:detect@step=4",
            "--fault",
            "crash:capture@step=6",
            "--fault",
            "crash:estimate@step=8",
            "--fault",
            "crash:arm@step=10",
        ],
    );
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    r.assert_invariants();
    assert_eq!(r.json["steps"], 14, "{}", r.json);
    for s in ["plan", "detect", "capture", "estimate", "arm"] {
        assert_eq!(r.restarts_of(s), 1, "{s}: {}", r.json);
    }
    assert_eq!(r.json["faults_injected"], 5);
}

#[test]
fn a_hung_detector_is_killed_on_its_missing_heartbeat_and_restarted() {
    let d = Domain::new("hang");
    let config = d.config(10, |_| {});
    let r = d.run(&config, &["--fault", "hang:detect@step=3"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    r.assert_invariants();
    assert_eq!(r.json["steps"], 10, "{}", r.json);
    assert_eq!(r.restarts_of("detect"), 1, "{}", r.json);
    let hung = r.events("detect", "hung");
    assert_eq!(hung.len(), 1, "{}", r.json);
    assert!(hung[0].contains("no heartbeat"), "{hung:?}");
    assert_eq!(r.json["faults_injected"], 1);
}

#[test]
fn restarts_are_bounded_by_the_policy() {
    // `never`: the crash ends the run with an error (exit 1) and a clear message.
    let d = Domain::new("never");
    let config = d.config(10, |t| {
        t["supervisor"]
            .as_table_mut()
            .unwrap()
            .insert("restart".into(), "never".into());
    });
    let r = d.run(&config, &["--fault", "crash:plan@step=3"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("stage plan exited"), "{}", r.stderr);
    assert!(r.stderr.contains("restart policy `never`"), "{}", r.stderr);
    assert_eq!(r.events("plan", "gave-up").len(), 1, "{}", r.json);
}
