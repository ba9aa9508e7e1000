//! A SIGTERM reaches every waiter at once (`pipeline::stop`): the stage processes of `aod run`
//! and the stage threads of `aod run --in-process` end on it, not at their next heartbeat.
//!
//! The heartbeat period here (10 s) is longer than the supervisor's grace (3 s): a stage that
//! saw the stop only when its wait timed out would be SIGKILLed after the grace, and the
//! supervisor says so. No time is measured (scripts/stop-latency.sh does that).

use crate::support::{Domain, gone};
use nix::sys::signal::Signal;

/// [`Domain::oracle`], long enough to be stopped, with the long heartbeat.
fn long_run(d: &Domain) -> crate::support::CellConfig<'_> {
    d.oracle(100_000)
        .set("arm.move_time_ms", 20.0)
        .set("ipc.heartbeat_ms", 10_000)
        .set("supervisor.heartbeat_timeout_ms", 60_000)
        .set("supervisor.stop_timeout_ms", 3000)
}

#[test]
fn sigterm_to_aod_run_ends_every_stage_before_the_grace_runs_out() {
    let d = Domain::new("stopall");
    let run = long_run(&d).spawn(&[]);
    let stages: Vec<u32> = run.stages().iter().map(|(p, _)| *p).collect();
    run.wait_for_step(2);
    run.signal(Signal::SIGTERM);
    let r = run.wait();
    r.assert_exit(1);
    assert!(r.stderr.contains("interrupted"), "{}", r.stderr);
    assert!(!r.stderr.contains("SIGKILL"), "{}", r.stderr);
    for p in stages {
        assert!(gone(p), "stage {p} still running");
    }
}

/// A long `aod run --in-process` in `d`, sent `sig` once it steps: what it left. It was not
/// killed by the signal (no exit status then): it ended and said why.
fn interrupted_in_process(d: &Domain, sig: Signal) -> crate::support::Run {
    let run = long_run(d).spawn(&["--in-process"]);
    run.wait_for_step(2);
    run.signal(sig);
    let r = run.wait();
    r.assert_exit(1);
    assert!(r.stderr.contains("interrupted"), "{}", r.stderr);
    r
}

#[test]
fn sigterm_to_aod_run_in_process_stops_its_stage_threads_and_writes_the_summary() {
    let r = interrupted_in_process(&Domain::new("stopinproc"), Signal::SIGTERM);
    assert_eq!(r.json["reached"], false, "{}", r.json);
    assert!(r.json["steps"].as_u64() >= Some(2), "{}", r.json);
}

#[test]
fn sigint_to_aod_run_in_process_stops_it_the_same_way() {
    let r = interrupted_in_process(&Domain::new("intinproc"), Signal::SIGINT);
    assert_eq!(r.json["reached"], false, "{}", r.json);
}
