//! Robot faults through the real UR client against the in-process mock UR controller
//! (config/mock-ur.toml): a protective stop halts the loop with exit status 3 and the arm
//! does not move again; a dropped connection is re-established and the loop carries on from
//! fresh robot state, the cancelled move never re-sent.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod support;
use support::Domain;

#[test]
fn a_protective_stop_halts_the_loop_with_exit_status_3() {
    let d = Domain::new("pstop");
    let config = d.config_from("mock-ur.toml", 10, |_| {});
    let r = d.run(&config, &["--fault", "protective-stop:arm@step=3"]);
    assert_eq!(r.code, Some(3), "{}", r.stderr);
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
    // Steps 0..=3 were measured; the command of step 3 was cut short by the stop and nothing
    // moved after it.
    assert_eq!(j["steps"], 4, "{j}");
    assert_eq!(j["commands_sent"], 4, "{j}");
    assert_eq!(j["commands_executed"], 3, "{j}");
    assert_eq!(j["detections_applied"], j["detections_produced"]);
    assert_eq!(r.events("arm", "safety-stop").len(), 1, "{j}");
}

#[test]
fn a_lost_robot_connection_is_retried_and_the_loop_goes_on_from_fresh_state() {
    let d = Domain::new("disc");
    let config = d.config_from("mock-ur.toml", 8, |_| {});
    let r = d.run(&config, &["--fault", "disconnect:arm@step=3"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    let j = &r.json;
    assert!(r.stderr.contains("UR connection dropped"), "{}", r.stderr);
    assert_eq!(j["steps"], 8, "{j}");
    assert_eq!(j["detections_applied"], j["detections_produced"], "{j}");
    assert_eq!(j["out_of_workspace_commands"], 0);
    assert_eq!(j["faults_injected"], 1);
    assert_eq!(j["restarts"], 0, "{j}");
    // The move of step 3 was cancelled with the connection and never re-sent.
    assert_eq!(
        j["commands_executed"].as_u64().unwrap() + 1,
        j["commands_sent"].as_u64().unwrap(),
        "{j}"
    );
    assert_eq!(j["safety_stop"], serde_json::Value::Null);
}
