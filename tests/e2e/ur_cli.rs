//! `aod mock-ur` as a real process, the UR client against it, and `aod check` against it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;

use aod_drivers::ur::UrDriver;
use aod_stages::pose::TcpPose;
use aod_stages::robot::ArmDriver;
use aod_stages::ur::UrConfig;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Kills the child when dropped (also on a failed assertion).
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `aod mock-ur` on free loopback ports; returns the process and its ports.
fn mock_ur(extra: &[&str]) -> (Killed, serde_json::Value) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_aod"))
        .args([
            "mock-ur",
            "--bind",
            "127.0.0.1",
            "--dashboard-port",
            "0",
            "--primary-port",
            "0",
            "--secondary-port",
            "0",
            "--rtde-port",
            "0",
            "--json",
            "--duration-s",
            "60",
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line).unwrap();
    let ports: serde_json::Value = serde_json::from_str(&line).unwrap();
    (Killed(child), ports)
}

fn ur_table(ports: &serde_json::Value) -> String {
    format!(
        r#"
host = "127.0.0.1"
speed = 0.5
acceleration = 1.0
power_on = true
[ports]
dashboard = {}
primary = {}
secondary = {}
rtde = {}
[workspace]
box_min = [-1.0, -1.0, 0.0]
box_max = [1.0, 1.0, 1.0]
[limits]
max_speed = 0.5
max_acceleration = 1.0
"#,
        ports["dashboard"], ports["primary"], ports["secondary"], ports["rtde"]
    )
}

#[test]
fn mock_ur_process_serves_the_client() {
    // The body kills the mock process when it returns.
    support::watchdog(Duration::from_secs(60), || {
        let (_child, ports) = mock_ur(&["--fault", "protective-stop@30"]);
        let cfg: UrConfig = toml::from_str(&ur_table(&ports)).unwrap();
        let mut d = UrDriver::connect(&cfg).unwrap();
        let target = TcpPose([0.55, 0.0, 0.45, 0.0, std::f64::consts::PI, 0.0]);
        let mut moved = false;
        for _ in 0..3000 {
            let s = d.poll().unwrap();
            if !moved {
                d.move_to(&target, 1).unwrap();
                moved = true;
            } else if s.settled {
                assert!(aod_stages::pose::pose_distance(&s.pose, &target).0 < 1e-3);
                return;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        panic!("never settled");
    });
}

/// `aod check --json` on a config of `body`, written into `dir`: its exit status and report.
fn check(dir: &tempfile::TempDir, body: &str) -> (i32, serde_json::Value) {
    let path = dir.path().join("check.toml");
    std::fs::write(&path, body).unwrap();
    let e = support::aod(&["check", "--json", "--config", path.to_str().unwrap()]);
    let v = serde_json::from_str(&e.stdout).unwrap_or_else(|err| panic!("{err}: {}", e.stderr));
    (e.code.unwrap(), v)
}

/// The entry `item` of an `aod check --json` report.
fn item<'a>(v: &'a serde_json::Value, item: &str) -> &'a serde_json::Value {
    v["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["item"] == item)
        .unwrap_or_else(|| panic!("no {item} in {v}"))
}

fn outcome(v: &serde_json::Value, name: &str) -> String {
    item(v, name)["outcome"].as_str().unwrap().to_string()
}

fn detail(v: &serde_json::Value, name: &str) -> String {
    item(v, name)["detail"].as_str().unwrap_or("").to_string()
}

/// A config with the synthetic camera, the oracle detector, and the UR client on the mock's
/// ports.
fn synthetic_cell(ports: &serde_json::Value) -> String {
    let ur = ur_table(ports).replace("\n[", "\n[arm.ur.");
    let scenario = support::root().join("config/scenarios/s1.toml");
    format!(
        "scenario = {:?}\nmax_steps = 5\n[capture]\nbackend = \"synthetic\"\n[detect]\nbackend = \"oracle\"\n[estimate]\n[plan]\n[arm]\nbackend = \"ur\"\n[arm.ur]\n{ur}",
        scenario.display().to_string()
    )
}

/// `synthetic_cell` with the YOLO detector of the `[detect.detector]` lines `detector`.
fn with_detector(cell: &str, detector: &str) -> String {
    cell.replace(
        "backend = \"oracle\"",
        &format!("backend = \"yolo\"\n[detect.detector]\n{detector}"),
    )
}

/// `aod check` on `synthetic_cell` of a powered mock UR process, changed by `edit`.
fn check_cell(edit: impl FnOnce(String) -> String) -> (i32, serde_json::Value) {
    let (_child, ports) = mock_ur(&["--powered"]);
    let dir = tempfile::tempdir().unwrap();
    check(&dir, &edit(synthetic_cell(&ports)))
}

#[test]
fn check_finds_a_reachable_robot_and_skips_what_the_config_does_not_use() {
    let (code, v) = check_cell(|cell| cell);
    assert_eq!(outcome(&v, "robot"), "ok", "{v}");
    assert_eq!(outcome(&v, "camera"), "skipped", "{v}");
    assert_eq!(outcome(&v, "model"), "skipped", "{v}");
    assert_eq!(code, 0, "{v}");
}

/// The hash of the mock's nominal UR5e (UR's own example calibration of one).
const NOMINAL: &str = "calib_12788084448423163542";

#[test]
fn check_prints_the_robots_calibration_hash() {
    let (_, v) = check_cell(|cell| cell);
    assert!(
        detail(&v, "robot").contains(&format!("calibration {NOMINAL}")),
        "{v}"
    );
}

/// A mock UR process whose robot is calibrated otherwise than the nominal UR5e (θ₁ off by
/// a milliradian), and a cell configured for the nominal one.
fn recalibrated_robot_cell() -> (Killed, tempfile::TempDir, String) {
    let dir = tempfile::tempdir().unwrap();
    let mock = dir.path().join("mock.toml");
    std::fs::write(
        &mock,
        "calibration_offset_rad = [0.001, 0.0, 0.0, 0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    let (child, ports) = mock_ur(&["--powered", "--config", mock.to_str().unwrap()]);
    let cell = synthetic_cell(&ports).replace(
        "[arm.ur]\n",
        &format!("[arm.ur]\nkinematics_checksum = \"{NOMINAL}\"\n"),
    );
    (child, dir, cell)
}

#[test]
fn check_fails_on_a_robot_whose_calibration_is_not_the_configured_one() {
    let (_child, dir, cell) = recalibrated_robot_cell();
    let (code, v) = check(&dir, &cell);
    assert_eq!(outcome(&v, "robot"), "fail", "{v}");
    let said = detail(&v, "robot");
    assert!(
        said.contains(NOMINAL) && said.contains("calib_8348896260172432921"),
        "{said}"
    );
    assert_ne!(code, 0);
}

#[test]
fn aod_run_refuses_a_robot_of_another_calibration_before_anything_moves() {
    let (_child, dir, cell) = recalibrated_robot_cell();
    let path = dir.path().join("cell.toml");
    std::fs::write(&path, cell).unwrap();
    let e = support::aod(&["run", "--config", path.to_str().unwrap()]);
    e.assert_refused(&[NOMINAL, "calib_8348896260172432921"]);
}

#[test]
fn check_fails_on_a_missing_model() {
    let (code, v) = check_cell(|cell| with_detector(&cell, "model = \"missing.onnx\""));
    assert_eq!(outcome(&v, "model"), "fail", "{v}");
    assert_eq!(code, 1, "{v}");
}

#[test]
fn check_fails_on_a_camera_backend_that_is_not_compiled_in() {
    let (code, v) =
        check_cell(|cell| cell.replace("backend = \"synthetic\"", "backend = \"realsense\""));
    if cfg!(feature = "realsense") {
        assert_eq!(outcome(&v, "camera"), "ok", "{v}");
    } else {
        assert_eq!(outcome(&v, "camera"), "fail", "{v}");
        assert!(
            detail(&v, "camera").contains("realsense backend not compiled"),
            "{v}"
        );
        assert_eq!(code, 1, "{v}");
    }
}

#[test]
fn check_loads_a_model_through_the_onnx_runtime() {
    let model = support::root().join("models/test/v8_const.onnx");
    let detector = format!(
        "model = {:?}\nruntime = {:?}",
        model.display().to_string(),
        support::onnx_runtime().display().to_string()
    );
    let (code, v) = check_cell(|cell| with_detector(&cell, &detector));
    assert_eq!(outcome(&v, "model"), "ok", "{v}");
    assert_eq!(code, 0, "{v}");
}

#[test]
fn check_skips_the_robot_of_an_in_process_mock_controller() {
    let (code, v) = check_cell(|cell| format!("{cell}\n[arm.mock_ur]\nmotion_time_scale = 0.1\n"));
    assert_eq!(outcome(&v, "robot"), "skipped", "{v}");
    assert_eq!(code, 0, "{v}");
}

#[test]
fn check_fails_on_an_unreachable_robot() {
    let (child, ports) = mock_ur(&["--powered"]);
    // Nothing listens on the mock's ports once it is gone.
    drop(child);
    let dir = tempfile::tempdir().unwrap();
    let (code, v) = check(&dir, &synthetic_cell(&ports));
    assert_eq!(outcome(&v, "robot"), "fail", "{v}");
    assert_eq!(code, 1, "{v}");
}

#[test]
fn the_mock_ur_cell_with_a_wrong_kinematics_checksum_is_refused_before_a_step() {
    let d = support::Domain::new("calib");
    let run = d
        .fast("mock-ur.toml")
        .set("arm.ur.kinematics_checksum", "calib_1")
        .run(&["--quiet"]);
    run.assert_refused(&["calib_1", NOMINAL]);
    assert_eq!(run.json["steps"], 0, "{}", run.json);
    assert_eq!(run.json["commands_to_robot"], 0, "{}", run.json);
}
