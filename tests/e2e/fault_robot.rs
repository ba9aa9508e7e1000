//! Robot faults through the real UR client against the in-process mock UR controller
//! (config/mock-ur.toml): a protective stop halts the loop with exit status 3 and the arm
//! does not move again; a dropped connection is re-established and the loop carries on from
//! fresh robot state, the cancelled move never re-sent.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{Domain, Run};

/// A run of `steps` steps on config/mock-ur.toml, made fast, in its own domain `name`, with
/// the fault `spec`.
fn ur_run(name: &str, steps: u64, spec: &str) -> Run {
    Domain::new(name)
        .fast("mock-ur.toml")
        .steps(steps)
        .run_with_faults(&[spec])
}

/// A 10-step run on the mock UR controller, protectively stopped at step 3.
fn run_stopped_at_step_3(name: &str) -> Run {
    ur_run(name, 10, "protective-stop:arm@step=3")
}

#[test]
fn a_protective_stop_halts_the_loop_with_exit_status_3() {
    let r = run_stopped_at_step_3("pstop");
    r.assert_exit(3);
    assert!(
        r.stderr.contains("safety stop (ProtectiveStop)")
            && r.stderr.contains("an operator must clear the stop"),
        "{}",
        r.stderr
    );
    let j = &r.json;
    assert_eq!(j["safety_stop"], "ProtectiveStop", "{j}");
    assert_eq!(j["stop"], "incomplete", "{j}");
    assert_eq!(j["restarts"], 0, "{j}");
    assert_eq!(j["faults_injected"], 1, "{j}");
    assert_eq!(r.events("arm", "safety-stop").len(), 1, "{j}");
}

#[test]
fn nothing_moves_after_a_protective_stop() {
    let j = run_stopped_at_step_3("pstopm").json;
    // Steps 0..=3 were measured; the command of step 3 was cut short by the stop and nothing
    // moved after it.
    assert_eq!(j["steps"], 4, "{j}");
    assert_eq!(j["commands_sent"], 4, "{j}");
    assert_eq!(j["commands_executed"], 3, "{j}");
    assert_eq!(j["detections_applied"], j["detections_produced"], "{j}");
}

/// An 8-step run on the mock UR controller whose connection drops at step 3.
fn run_disconnected_at_step_3(name: &str) -> Run {
    ur_run(name, 8, "disconnect:arm@step=3")
}

#[test]
fn a_lost_robot_connection_is_retried_and_the_loop_goes_on() {
    let r = run_disconnected_at_step_3("disc");
    r.assert_exit(2);
    let j = &r.json;
    assert!(r.stderr.contains("UR connection dropped"), "{}", r.stderr);
    assert_eq!(j["steps"], 8, "{j}");
    assert_eq!(j["detections_applied"], j["detections_produced"], "{j}");
    assert_eq!(j["out_of_workspace_commands"], 0, "{j}");
    assert_eq!(j["faults_injected"], 1, "{j}");
    assert_eq!(j["restarts"], 0, "{j}");
    assert_eq!(j["safety_stop"], serde_json::Value::Null, "{j}");
}

#[test]
fn the_move_cancelled_with_a_lost_connection_is_never_re_sent() {
    let j = run_disconnected_at_step_3("discm").json;
    assert_eq!(
        j["commands_executed"].as_u64().unwrap() + 1,
        j["commands_sent"].as_u64().unwrap(),
        "{j}"
    );
    assert_eq!(j["commands_executed_twice"], 0, "{j}");
}

/// A run on the mock UR cell as shipped (it stops at the target), the client clearing
/// protective stops by itself, with the faults `specs`.
fn recovering_run(name: &str, specs: &[&str]) -> Run {
    Domain::new(name)
        .fast("mock-ur.toml")
        .set("arm.ur.on_protective_stop", "recover")
        .run_with_faults(specs)
}

#[test]
fn under_recover_a_protective_stop_is_cleared_after_the_controllers_wait_and_the_mission_reaches() {
    let r = recovering_run("precover", &["protective-stop:arm@step=1"]);
    r.assert_exit(0);
    r.assert_invariants();
    let j = &r.json;
    assert_eq!(j["reached"], true, "{j}");
    let recovered = j["protective_stops_recovered"].as_array().unwrap();
    assert_eq!(recovered.len(), 1, "{j}");
    // The arm moved again only after the unlock, which the client sends no earlier than the
    // controller's 5 s (and the mock refuses it earlier, as a controller does).
    assert!(
        recovered[0]["cleared_after_s"].as_f64().unwrap() >= 5.0,
        "{j}"
    );
    assert_eq!(j["safety_stop"], serde_json::Value::Null, "{j}");
}

#[test]
fn under_recover_a_second_protective_stop_within_the_window_halts() {
    let r = recovering_run(
        "precover2",
        &["protective-stop:arm@step=1", "protective-stop:arm@step=2"],
    );
    r.assert_exit(3);
    let j = &r.json;
    assert_eq!(
        j["protective_stops_recovered"].as_array().unwrap().len(),
        1,
        "{j}"
    );
    assert_eq!(j["safety_stop"], "ProtectiveStop", "{j}");
    assert_eq!(j["commands_executed_twice"], 0, "{j}");
    assert_eq!(j["detections_applied"], j["detections_produced"], "{j}");
}
