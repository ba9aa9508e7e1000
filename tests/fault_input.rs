//! Faults of the data: corrupt detections are rejected and counted (never applied), black
//! and lost frames are missed detections, a slow stage only slows the loop, and a killed
//! earlier run's shared memory is cleaned up at the start. Each run ends at its step limit
//! with the exactly-once figures intact and nothing left behind.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod support;
use support::Domain;

#[test]
fn corrupt_detections_are_rejected_counted_and_never_applied() {
    let d = Domain::new("corrupt");
    let config = d.config(10, |_| {});
    let r = d.run(
        &config,
        &[
            "--fault",
            "corrupt:detect@step=2..3=nan",
            "--fault",
            "corrupt:detect@step=5=cell",
            "--fault",
            "corrupt:detect@step=7=flag",
        ],
    );
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    r.assert_invariants();
    let j = &r.json;
    assert_eq!(j["detections_rejected"], 4, "{j}");
    assert_eq!(j["detections_produced"], 6, "{j}");
    assert_eq!(j["faults_injected"], 4, "{j}");
    // The estimator refused them (heartbeat counters) and said why.
    assert_eq!(j["refused"], 4, "{j}");
    assert!(r.stderr.contains("non-finite confidence"), "{}", r.stderr);
    assert!(r.stderr.contains("off the grid"), "{}", r.stderr);
    // A rejected detection is a step without a measurement.
    let m = r.measured();
    for k in [2, 3, 5, 7] {
        assert_eq!(m.get(&k), Some(&None), "step {k}: {m:?}");
    }
}

#[test]
fn black_frames_are_missed_detections() {
    let d = Domain::new("black");
    let clean = d.run(&d.config(9, |_| {}), &[]);
    let r = d.run(
        &d.config(9, |_| {}),
        &["--fault", "black-frames:capture@step=4..6"],
    );
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    r.assert_invariants();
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
fn lost_frames_are_missed_detections_drawn_from_the_seed() {
    let d = Domain::new("drop");
    let config = d.config(20, |_| {});
    let a = d.run(&config, &["--fault", "drop:capture=0.3"]);
    assert_eq!(a.code, Some(2), "{}", a.stderr);
    a.assert_invariants();
    let dropped = a.json["faults_injected"].as_u64().unwrap();
    assert!(dropped > 0 && dropped < 20, "{}", a.json);
    let misses = a.measured().values().filter(|c| c.is_none()).count() as u64;
    assert!(misses >= dropped, "{misses} misses, {dropped} frames lost");
    // Deterministic for the seed: the same frames are lost again.
    let b = d.run(&config, &["--fault", "drop:capture=0.3"]);
    assert_eq!(b.json["faults_injected"], a.json["faults_injected"]);
    assert_eq!(b.json["trajectory"], a.json["trajectory"]);
}

#[test]
fn a_slow_planner_misses_deadlines_but_the_loop_completes() {
    let d = Domain::new("delay");
    let config = d.config(6, |t| {
        t["plan"]
            .as_table_mut()
            .unwrap()
            .insert("host".into(), toml::toml! { deadline_ms = 20.0 }.into());
    });
    let r = d.run(&config, &["--fault", "delay:plan=40ms"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    r.assert_invariants();
    assert_eq!(r.json["steps"], 6);
    assert!(
        r.json["deadline_misses_by_stage"]["plan"].as_u64().unwrap() >= 6,
        "{}",
        r.json
    );
    assert_eq!(r.json["faults_injected"], 6, "{}", r.json);
    assert_eq!(r.json["restarts"], 0, "a slow stage is not a hung one");
}

#[test]
fn stale_shared_memory_of_a_killed_run_is_cleaned_up() {
    let d = Domain::new("stale");
    let config = d.config(5, |_| {});
    let r = d.run(&config, &["--fault", "stale-shm"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    r.assert_invariants();
    let ev = r.events("supervisor", "stale-shm");
    assert_eq!(ev.len(), 1, "{}", r.json);
    assert!(!ev[0].contains("leftovers of 0 dead"), "{ev:?}");
    assert_eq!(r.json["faults_injected"], 1);
}

#[test]
fn a_fault_plan_in_the_config_is_honoured_and_bad_specs_are_refused() {
    let d = Domain::new("cfgplan");
    let config = d.config(8, |t| {
        let faults: toml::Value = toml::from_str::<toml::Table>(
            "[[faults]]\nkind = \"crash\"\nstage = \"estimate\"\nstep = 3\n\
             [[faults]]\nkind = \"black-frames\"\nstage = \"capture\"\nstep = \"5..5\"\n",
        )
        .unwrap()["faults"]
            .clone();
        t.insert("faults".into(), faults);
    });
    let r = d.run(&config, &[]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    r.assert_invariants();
    assert_eq!(r.restarts_of("estimate"), 1, "{}", r.json);
    assert_eq!(r.json["faults_injected"], 2);
    let bad = d.run(&config, &["--fault", "crash:estimate"]);
    assert_eq!(bad.code, Some(1));
    assert!(
        bad.stderr
            .contains("fault `crash:estimate`: needs `@step=N`"),
        "{}",
        bad.stderr
    );
    let bad = d.config(8, |t| {
        let faults: toml::Value =
            toml::from_str::<toml::Table>("[[faults]]\nkind = \"explode\"\nstage = \"plan\"\n")
                .unwrap()["faults"]
                .clone();
        t.insert("faults".into(), faults);
    });
    let r = d.run(&bad, &[]);
    assert_eq!(r.code, Some(1));
    assert!(
        r.stderr.contains("faults[0]") && r.stderr.contains("unknown fault kind"),
        "{}",
        r.stderr
    );
}
