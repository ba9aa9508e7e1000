//! `aod mock-ur` as a real process, the UR client against it, and `aod check` against it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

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
secondary = {}
rtde = {}
[workspace]
box_min = [-1.0, -1.0, 0.0]
box_max = [1.0, 1.0, 1.0]
[limits]
max_speed = 0.5
max_acceleration = 1.0
"#,
        ports["dashboard"], ports["secondary"], ports["rtde"]
    )
}

#[test]
fn mock_ur_process_serves_the_client() {
    let (tx, rx) = std::sync::mpsc::channel();
    let worker = std::thread::spawn(move || {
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
                tx.send(()).unwrap();
                return;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        panic!("never settled");
    });
    rx.recv_timeout(Duration::from_secs(60))
        .expect("watchdog: hung or panicked");
    // The worker kills the mock process when it returns.
    worker.join().unwrap();
}

fn write_config(dir: &tempfile::TempDir, body: &str) -> std::path::PathBuf {
    let p = dir.path().join("check.toml");
    std::fs::write(&p, body).unwrap();
    p
}

fn check(path: &std::path::Path) -> (i32, serde_json::Value) {
    let out = Command::new(env!("CARGO_BIN_EXE_aod"))
        .args(["check", "--json", "--config"])
        .arg(path)
        .output()
        .unwrap();
    let v = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    (out.status.code().unwrap(), v)
}

fn outcome(v: &serde_json::Value, item: &str) -> String {
    v["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["item"] == item)
        .map(|i| i["outcome"].as_str().unwrap().to_string())
        .unwrap()
}

#[test]
fn check_reports_robot_camera_and_model() {
    let (_child, ports) = mock_ur(&["--powered"]);
    let dir = tempfile::tempdir().unwrap();
    let ur = ur_table(&ports).replace("\n[", "\n[arm.ur.");
    let ok = format!(
        "[capture]\nbackend = \"synthetic\"\n[detect]\nbackend = \"oracle\"\n[arm]\nbackend = \"ur\"\n[arm.ur]\n{ur}"
    );
    let (code, v) = check(&write_config(&dir, &ok));
    assert_eq!(outcome(&v, "robot"), "ok", "{v}");
    assert_eq!(outcome(&v, "camera"), "skipped");
    assert_eq!(outcome(&v, "model"), "skipped");
    assert_eq!(code, 0, "{v}");

    // A missing model and a camera backend that is not compiled in fail.
    let bad = ok
        .replace("backend = \"synthetic\"", "backend = \"realsense\"")
        .replace(
            "backend = \"oracle\"",
            "backend = \"yolo\"\n[detect.detector]\nmodel = \"missing.onnx\"",
        );
    let (code, v) = check(&write_config(&dir, &bad));
    assert_eq!(code, 1, "{v}");
    assert_eq!(outcome(&v, "model"), "fail");
    let camera = v["items"][1]["detail"].as_str().unwrap().to_string();
    if cfg!(feature = "realsense") {
        assert_eq!(outcome(&v, "camera"), "ok");
    } else {
        assert_eq!(outcome(&v, "camera"), "fail");
        assert!(
            camera.contains("realsense backend not compiled"),
            "{camera}"
        );
    }

    // A model file: `aod check` says what the detector's loader says about it.
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/test/v8_const.onnx");
    let loads =
        aod_drivers::onnx::YoloDetector::load(&aod_stages::yolo::DetectorConfig::new(&model))
            .is_ok();
    let with_model = ok.replace(
        "backend = \"oracle\"",
        &format!(
            "backend = \"yolo\"\n[detect.detector]\nmodel = {:?}",
            model.display().to_string()
        ),
    );
    let (code, v) = check(&write_config(&dir, &with_model));
    assert_eq!(
        outcome(&v, "model"),
        if loads { "ok" } else { "fail" },
        "{v}"
    );
    assert_eq!(code, i32::from(!loads), "{v}");

    // The in-process mock controller has no robot to check.
    let in_process = format!("{ok}\n[arm.mock_ur]\nmotion_time_scale = 0.1\n");
    let (code, v) = check(&write_config(&dir, &in_process));
    assert_eq!(outcome(&v, "robot"), "skipped", "{v}");
    assert_eq!(code, 0, "{v}");

    // An unreachable robot fails (nothing listens on the mock's ports once it is gone).
    drop(_child);
    let (code, v) = check(&write_config(&dir, &ok));
    assert_eq!(code, 1);
    assert_eq!(outcome(&v, "robot"), "fail", "{v}");
}
