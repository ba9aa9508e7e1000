//! Faults of the data: corrupt detections are rejected and counted (never applied), black
//! and lost frames are missed detections, a slow stage only slows the loop, and a killed
//! earlier run's shared memory is cleaned up at the start. Each run ends at its step limit
//! with the exactly-once figures intact and nothing left behind.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{Domain, Run, oracle_run};

/// A 10-step run whose detections of steps 2, 3 (non-finite), 5 (off the grid) and 7 (a bad
/// flag) are corrupted.
fn run_with_corrupt_detections(name: &str) -> Run {
    oracle_run(
        name,
        10,
        &[
            "corrupt:detect@step=2..3=nan",
            "corrupt:detect@step=5=cell",
            "corrupt:detect@step=7=flag",
        ],
    )
}

#[test]
fn corrupt_detections_are_rejected_and_counted() {
    let r = run_with_corrupt_detections("corrupt");
    r.assert_completed();
    let j = &r.json;
    assert_eq!(j["faults_injected"], 4, "{j}");
    assert_eq!(j["detections_rejected"], 4, "{j}");
    assert_eq!(j["detections_produced"], 6, "{j}");
    // The estimator refused them (heartbeat counters).
    assert_eq!(j["refused"], 4, "{j}");
}

#[test]
fn a_corrupt_detection_is_a_step_without_a_measurement() {
    let m = run_with_corrupt_detections("corruptm").measured();
    for k in [2, 3, 5, 7] {
        assert_eq!(m.get(&k), Some(&None), "step {k}: {m:?}");
    }
}

#[test]
fn the_estimator_says_why_it_refused_a_detection() {
    let r = run_with_corrupt_detections("corrupte");
    assert!(r.stderr.contains("non-finite confidence"), "{}", r.stderr);
    assert!(r.stderr.contains("off the grid"), "{}", r.stderr);
}

#[test]
fn black_frames_are_missed_detections() {
    let d = Domain::new("black");
    let cell = d.oracle(9);
    let clean = cell.run(&[]);
    let r = cell.run_with_faults(&["black-frames:capture@step=4..6"]);
    r.assert_completed();
    assert_eq!(r.json["faults_injected"], 3, "{}", r.json);
    assert_eq!(r.json["detections_rejected"], 0, "{}", r.json);
    let (m, c) = (r.measured(), clean.measured());
    for k in 4..=6 {
        assert_eq!(m.get(&k), Some(&None), "step {k} is a miss: {m:?}");
    }
    // Not vacuous: the clean run detected the target at some of these steps, and the steps
    // before the fault are the same in both runs.
    assert!(
        (4..=6).any(|k| c.get(&k).is_some_and(|x| x.is_some())),
        "{c:?}"
    );
    for k in 0..4 {
        assert_eq!(m.get(&k), c.get(&k), "step {k}");
    }
}

#[test]
fn lost_frames_are_missed_detections() {
    let r = oracle_run("drop", 20, &["drop:capture=0.3"]);
    r.assert_completed();
    let dropped = r.json["faults_injected"].as_u64().unwrap();
    assert!(dropped > 0 && dropped < 20, "{}", r.json);
    let misses = r.measured().values().filter(|c| c.is_none()).count() as u64;
    assert!(misses >= dropped, "{misses} misses, {dropped} frames lost");
}

#[test]
fn the_same_seed_loses_the_same_frames() {
    let d = Domain::new("dropseed");
    let cell = d.oracle(20);
    let a = cell.run_with_faults(&["drop:capture=0.3"]);
    let b = cell.run_with_faults(&["drop:capture=0.3"]);
    assert!(a.json["faults_injected"].as_u64() > Some(0), "{}", a.json);
    assert_eq!(b.json["faults_injected"], a.json["faults_injected"]);
    assert_eq!(b.json["trajectory"], a.json["trajectory"]);
}

/// A 6-step run whose planner takes 40 ms a step against a 20 ms deadline.
fn run_with_a_slow_planner(d: &Domain) -> Run {
    d.oracle(6)
        .set("plan.host.deadline_ms", 20.0)
        .run_with_faults(&["delay:plan=40ms"])
}

#[test]
fn a_slow_planner_misses_its_deadlines_but_the_loop_completes() {
    let d = Domain::new("delay");
    let r = run_with_a_slow_planner(&d);
    r.assert_completed();
    assert_eq!(r.json["steps"], 6);
    assert_eq!(r.json["faults_injected"], 6, "{}", r.json);
    assert!(
        r.json["deadline_misses_by_stage"]["plan"].as_u64().unwrap() >= 6,
        "{}",
        r.json
    );
}

#[test]
fn a_slow_stage_is_not_restarted_as_a_hung_one() {
    let d = Domain::new("delayr");
    let r = run_with_a_slow_planner(&d);
    assert_eq!(r.json["restarts"], 0, "{}", r.json);
}

#[test]
fn stale_shared_memory_of_a_killed_run_is_cleaned_up() {
    let r = oracle_run("stale", 5, &["stale-shm"]);
    r.assert_completed();
    let ev = r.events("supervisor", "stale-shm");
    assert_eq!(ev.len(), 1, "{}", r.json);
    assert!(!ev[0].contains("leftovers of 0 dead"), "{ev:?}");
    assert_eq!(r.json["faults_injected"], 1);
}

const PLAN: &str = "[[faults]]\nkind = \"crash\"\nstage = \"estimate\"\nstep = 3\n\
                    [[faults]]\nkind = \"black-frames\"\nstage = \"capture\"\nstep = \"5..5\"\n";

#[test]
fn a_fault_plan_in_the_config_is_honoured() {
    let d = Domain::new("cfgplan");
    let r = d.oracle(8).faults(PLAN).run(&[]);
    r.assert_completed();
    assert_eq!(r.restarts_of("estimate"), 1, "{}", r.json);
    assert_eq!(r.json["faults_injected"], 2, "{}", r.json);
}

#[test]
fn a_fault_spec_without_its_step_is_refused() {
    let d = Domain::new("nostep");
    d.oracle(8)
        .run_with_faults(&["crash:estimate"])
        .assert_refused(&["fault `crash:estimate`: needs `@step=N`"]);
}

#[test]
fn an_unknown_fault_kind_in_the_config_is_refused_naming_the_entry() {
    let d = Domain::new("badkind");
    d.oracle(8)
        .faults("[[faults]]\nkind = \"explode\"\nstage = \"plan\"\n")
        .run(&[])
        .assert_refused(&["faults[0]", "unknown fault kind"]);
}
