//! `aod mock-ur` checked by software AOD did not write: SDU Robotics' ur_rtde 1.6.5 (PyPI
//! `ur-rtde`: its DashboardClient, RTDEReceiveInterface and RTDEIOInterface) and raw-socket
//! decoders written in Python from Universal Robots' documentation
//! (`tests/third_party/ur_rtde_client.py`). Each test starts its own mock process and runs one
//! scenario of the script, which reports what it saw as JSON; the assertions are here.
//!
//! The venv `.cache/venv-ur-rtde` is made once by [`support::venv`] with
//! `pip install ur-rtde==1.6.5`; a failed install fails the tests (CI installs from PyPI). ur_rtde hard-codes the RTDE port 30004, so each mock listens on a
//! loopback address of its own (127.x.y.z) with RTDE on 30004 and every other port picked by the
//! OS.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support::{self, root};
use serde_json::Value;
use std::io::{BufRead, BufReader, Read};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const UR_RTDE: &str = "ur-rtde==1.6.5";
const HOME: [f64; 6] = [0.5, 0.0, 0.45, 0.0, std::f64::consts::PI, 0.0];
/// `power_delay_s` and `protective_stop_unlock_delay_s` of the mocks here (short, so the
/// tests are quick; the order of the transitions is what is checked).
const POWER_STEP_S: f64 = 0.2;
const UNLOCK_DELAY_S: f64 = 1.5;

/// The python of the venv `.cache/venv-ur-rtde` with ur_rtde installed ([`support::venv`]).
fn python() -> PathBuf {
    support::venv("ur-rtde", &[UR_RTDE])
}

/// A running `aod mock-ur`, killed when dropped.
struct Mock {
    child: Child,
    host: String,
    ports: Value,
    dir: tempfile::TempDir,
}

impl Drop for Mock {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A loopback address for the `attempt`-th try of test `slot` (spread over the pid so that
/// runs in parallel, from other worktrees too, rarely meet).
fn address(slot: u8, attempt: u32) -> String {
    let pid = std::process::id();
    let a = 100 + (pid % 100) as u8;
    let b = ((pid / 100) % 250) as u8;
    format!("127.{a}.{b}.{}", 10 + u32::from(slot) * 20 + attempt)
}

/// Starts `aod mock-ur` with RTDE on 30004 at an address of its own, everything else on free
/// ports; `extra` are more arguments (`--powered`, `--fault ...`).
fn mock(slot: u8, extra: &[&str]) -> Mock {
    // The venv first: a mock's scheduled faults must not run out while pip installs.
    python();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("mock.toml");
    std::fs::write(
        &config,
        format!(
            "initial_pose = {HOME:?}\npower_delay_s = {POWER_STEP_S}\n\
             protective_stop_unlock_delay_s = {UNLOCK_DELAY_S}\n"
        ),
    )
    .unwrap();
    let mut last_error = String::new();
    for attempt in 0..10 {
        let host = address(slot, attempt);
        let mut child = Command::new(env!("CARGO_BIN_EXE_aod"))
            .arg("mock-ur")
            .arg("--config")
            .arg(&config)
            .args(["--bind", &host, "--rtde-port", "30004"])
            .args(["--dashboard-port", "0", "--primary-port", "0"])
            .args(["--secondary-port", "0", "--json", "--duration-s", "120"])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        // The mock prints its ports once listening, or exits (address in use: try another).
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut r = BufReader::new(stdout);
            let mut l = String::new();
            let _ = r.read_line(&mut l);
            let _ = tx.send(l);
            // Keep draining so the mock never blocks on a full pipe.
            let _ = std::io::copy(&mut r, &mut std::io::sink());
        });
        if let Ok(l) = rx.recv_timeout(Duration::from_secs(20)) {
            line = l;
        }
        if let Ok(ports) = serde_json::from_str::<Value>(&line) {
            return Mock {
                child,
                host,
                ports,
                dir,
            };
        }
        let _ = child.kill();
        let _ = child.wait();
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut err);
        }
        last_error = format!("{host}: {err}");
    }
    panic!("aod mock-ur did not start on any address: {last_error}");
}

/// Runs one scenario of the Python client against `m`; its JSON report.
fn scenario(m: &Mock, name: &str) -> Value {
    let py = python();
    let out = m.dir.path().join(format!("{name}.json"));
    let port = |k: &str| m.ports[k].as_u64().unwrap().to_string();
    let o = support::run_with_watchdog(
        Command::new(py)
            .arg(root().join("tests/third_party/ur_rtde_client.py"))
            .arg(name)
            .args(["--host", &m.host])
            .args(["--dashboard", &port("dashboard")])
            .args(["--primary", &port("primary")])
            .args(["--secondary", &port("secondary")])
            .args(["--unlock-delay", &UNLOCK_DELAY_S.to_string()])
            .arg("--out")
            .arg(&out),
        Duration::from_secs(60),
        &format!("ur_rtde_client.py {name}"),
    );
    let text = std::fs::read_to_string(&out).unwrap_or_else(|e| {
        panic!(
            "{name}: no report ({e}); exit {:?}\nstdout:\n{}\nstderr:\n{}",
            o.status,
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    });
    let v: Value = serde_json::from_str(&text).unwrap();
    assert!(
        v.get("error").is_none(),
        "{name}: the client failed: {}\n{}\nstderr:\n{}",
        v["error"],
        v["traceback"].as_str().unwrap_or(""),
        String::from_utf8_lossy(&o.stderr)
    );
    v
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: {a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= tol, "{what}: {a:?} vs {b:?}");
    }
}

fn increasing(v: &Value) -> bool {
    floats(v).windows(2).all(|w| w[1] > w[0])
}

#[test]
fn dashboard_client_powers_on_releases_brakes_and_unlocks() {
    // The stop comes once the client is done powering on and waits for it.
    let m = mock(0, &["--fault", "protective-stop@3.5"]);
    let v = scenario(&m, "dashboard");
    assert_eq!(v["connected"], true, "{v}");
    assert_eq!(v["initial_mode"], "Robotmode: POWER_OFF");
    assert_eq!(v["reached_idle"], true, "{v}");
    assert_eq!(v["reached_running"], true, "{v}");
    // POWER_OFF -> POWER_ON -> IDLE -> RUNNING, each change taking time.
    assert_eq!(
        v["modes_seen"],
        serde_json::json!([
            "Robotmode: POWER_ON",
            "Robotmode: IDLE",
            "Robotmode: RUNNING"
        ]),
        "{v}"
    );
    assert!(
        v["power_on_s"].as_f64().unwrap() >= POWER_STEP_S * 0.9,
        "{v}"
    );
    assert!(
        v["brake_release_s"].as_f64().unwrap() >= POWER_STEP_S * 0.9,
        "{v}"
    );
    assert_eq!(v["safetystatus"], "Safetystatus: NORMAL");
    assert_eq!(v["safetymode"], "Safetymode: NORMAL");
    assert_eq!(v["remote_control"], true);
    assert_eq!(v["robot_model"], "UR5");
    assert_eq!(v["polyscope_version"], "5.11.1.108318");
    assert_eq!(v["program_state"], "STOPPED <unnamed>");
    assert_eq!(v["running"], false);
    assert_eq!(v["close_popup"], "closing popup");
    assert_eq!(v["close_safety_popup"], "closing safety popup");
    assert_eq!(v["unknown"], "could not understand: 'frobnicate'");
    assert_eq!(
        v["stop_before_polling"], false,
        "the client was too slow to see the stop come: {v}"
    );
    assert_eq!(v["saw_protective_stop"], true, "{v}");
    assert!(
        v["unlock_too_early"]
            .as_str()
            .unwrap()
            .starts_with("Cannot unlock protective stop until 5s after occurrence"),
        "{v}"
    );
    assert_eq!(v["unlock"], "ok", "{v}");
    assert_eq!(v["safetystatus_after_unlock"], "Safetystatus: NORMAL");
    assert_eq!(v["quit"], "Disconnected");
}

#[test]
fn rtde_receive_with_the_default_recipe() {
    let m = mock(1, &["--powered"]);
    let v = scenario(&m, "receive_default");
    assert_eq!(v["connected"], true, "{v}");
    assert_eq!(v["connected_after"], true, "{v}");
    assert!(increasing(&v["timestamps"]), "{v}");
    assert_close(&floats(&v["tcp_pose"]), &HOME, 1e-9, "actual_TCP_pose");
    assert_close(
        &floats(&v["target_tcp_pose"]),
        &HOME,
        1e-9,
        "target_TCP_pose",
    );
    assert_eq!(floats(&v["actual_q"]).len(), 6);
    assert_eq!(floats(&v["joint_mode"]), [253.0; 6], "joint_mode running");
    assert_eq!(v["robot_mode"], 7, "RUNNING");
    assert_eq!(v["safety_mode"], 1, "NORMAL");
    assert_eq!(v["runtime_state"], 1, "STOPPED");
    assert_eq!(v["robot_status"], 1, "powered, no program");
    assert_eq!(v["safety_status_bits"], 1, "normal");
    assert_eq!(v["speed_scaling"], 1.0);
    assert_eq!(v["target_speed_fraction"], 1.0);
    assert_eq!(v["digital_output_bits"], 0);
    assert_eq!(v["output_int_register_12"], 0);
    assert_eq!(v["output_double_register_19"], 0.0);
    assert_eq!(v["payload"], 0.0);
    assert_eq!(floats(&v["payload_cog"]).len(), 3);
    assert_eq!(floats(&v["ft_raw_wrench"]).len(), 6);
    // The tool points down (rotation vector (0, π, 0)): at rest the accelerometer reads 9.82
    // m/s² upwards, which is along the tool's -z.
    let acc = floats(&v["tool_accelerometer"]);
    assert!((acc[2] + 9.82).abs() < 1e-6, "{acc:?}");
    assert_eq!(v["protective_stopped"], false);
    assert_eq!(v["emergency_stopped"], false);
}

#[test]
fn rtde_receive_with_a_custom_recipe_and_a_missing_name() {
    let m = mock(2, &["--powered"]);
    let v = scenario(&m, "receive_custom");
    assert_eq!(v["connected"], true, "{v}");
    assert!(increasing(&v["timestamps"]), "{v}");
    assert_close(&floats(&v["tcp_pose"]), &HOME, 1e-9, "actual_TCP_pose");
    assert_eq!(v["robot_mode"], 7);
    assert_eq!(v["safety_mode"], 1);
    assert_eq!(v["runtime_state"], 1);
    let e = v["not_found_error"]
        .as_str()
        .unwrap_or_else(|| panic!("{v}"));
    assert!(
        e.contains("not found by the controller: [actual_TCP_pos]"),
        "{e}"
    );
}

#[test]
fn rtde_io_sets_outputs_and_registers() {
    let m = mock(3, &["--powered"]);
    let v = scenario(&m, "io");
    assert_eq!(v["io_connected"], true, "{v}");
    for k in ["set_do", "set_int", "set_double", "set_slider", "clear_do"] {
        assert_eq!(v[k], true, "{k}: {v}");
    }
    assert_eq!(v["digital_output_bits"], 0b1000, "{v}");
    assert_eq!(v["digital_output_bits_after_clear"], 0, "{v}");
    assert_eq!(v["target_speed_fraction"], 0.5, "{v}");
    // A controller never copies input registers to output registers (a URScript program does).
    assert_eq!(v["output_int_register_18"], 0);
    assert_eq!(v["output_double_register_19"], 0.0);
    // The input registers, read back as output variables.
    assert_eq!(v["input_registers"]["input_int_register_18"], 42, "{v}");
    assert_eq!(v["input_registers"]["input_double_register_19"], 2.5, "{v}");
    // ur_rtde's IO interface writes its command code into input_int_register_23 with every
    // package (its script on a real robot reads it); a nonzero code shows the register was set.
    assert_ne!(v["input_registers"]["input_int_register_23"], 0, "{v}");
    assert_eq!(
        v["input_register_types"],
        serde_json::json!(["INT32", "DOUBLE", "INT32"])
    );
    // The registers ur_rtde's IO interface holds are IN_USE for another client, others free.
    assert_eq!(
        v["second_client_inputs"],
        serde_json::json!([0, ["IN_USE", "INT32"]]),
        "{v}"
    );
    assert_eq!(v["free_inputs"], serde_json::json!([1, ["INT32"]]), "{v}");
}

#[test]
fn primary_interface_version_and_robot_state_in_urs_layout() {
    let m = mock(4, &["--powered"]);
    let v = scenario(&m, "primary");
    assert_eq!(v["first_message_type"], 20, "{v}");
    let version = &v["version"];
    assert_eq!(version["source"], -2);
    assert_eq!(version["robot_message_type"], 3);
    assert_eq!(version["project"], "URControl");
    assert_eq!(version["version"], serde_json::json!([5, 11, 1, 108318]));
    let state = &v["robot_state"];
    let mode = &state["robot_mode_data"];
    assert_eq!(mode["size"], 47, "5.x robot mode data");
    assert_eq!(mode["robot_mode"], 7);
    assert_eq!(mode["power_on"], true);
    assert_eq!(mode["protective_stopped"], false);
    assert_eq!(mode["program_running"], false);
    assert_eq!(mode["speed_scaling"], 1.0);
    let joints = &state["joint_data"];
    assert_eq!(joints["size"], 251);
    assert_eq!(floats(&joints["joint_mode"]), [253.0; 6]);
    assert_eq!(floats(&joints["q_actual"]).len(), 6);
    let cart = &state["cartesian_info"];
    assert_eq!(cart["size"], 101);
    assert_close(&floats(&cart["tcp_pose"]), &HOME, 1e-9, "cartesian info");
    assert_close(&floats(&cart["tcp_offset"]), &[0.0; 6], 0.0, "tcp offset");
    let kin = &state["kinematics_info"];
    assert_eq!(kin["size"], 225, "kinematics info: {v}");
    let nominal = aod_stages::ur::primary::KinematicsInfo::UR5E;
    assert_close(&floats(&kin["dh_a"]), &nominal.dh_a, 0.0, "DH a");
    assert_close(&floats(&kin["dh_d"]), &nominal.dh_d, 0.0, "DH d");
    assert_close(
        &floats(&kin["dh_alpha"]),
        &nominal.dh_alpha,
        0.0,
        "DH alpha",
    );
    // 10 Hz.
    let dt = v["state_interval_s"].as_f64().unwrap();
    assert!((0.07..0.2).contains(&dt), "robot state every {dt} s");
}

#[test]
fn movel_on_the_secondary_port_moves_what_rtde_reports() {
    let m = mock(5, &["--powered"]);
    let v = scenario(&m, "movel");
    assert_close(&floats(&v["start"]), &HOME, 1e-9, "start");
    assert_eq!(v["arrived"], true, "{v}");
    // Compared as rotations: near an angle of pi the vector may come back negated.
    let (fin, target) = (floats(&v["final"]), floats(&v["target"]));
    assert_close(&fin[..3], &target[..3], 1e-6, "final position");
    assert!(v["final_angle_error"].as_f64().unwrap() < 1e-6, "{v}");
    let (d, a) = aod_stages::pose::pose_distance(
        &aod_stages::pose::TcpPose(fin.try_into().unwrap()),
        &aod_stages::pose::TcpPose(target.try_into().unwrap()),
    );
    assert!(d < 1e-6 && a < 1e-6, "final pose off by {d} m, {a} rad");
    assert!(
        v["moving_samples"].as_u64().unwrap() >= 3,
        "no motion seen: {v}"
    );
    // Default a=1.2 m/s², v=0.25 m/s over ~6.2 cm: about 0.45 s, not instantaneous.
    let t = v["move_s"].as_f64().unwrap();
    assert!((0.2..5.0).contains(&t), "move took {t} s");
    assert_eq!(v["at_rest"], true, "{v}");
    assert_close(&floats(&v["speed_after"]), &[0.0; 6], 0.0, "at rest");
}

/// g++, installed from Debian when missing (CI runs as root), for the libstdc++ check below.
fn gxx() -> &'static str {
    let has = |c: &str| {
        Command::new(c)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !has("g++") {
        let out = support::run_with_watchdog(
            Command::new("sh").args([
                "-c",
                "DEBIAN_FRONTEND=noninteractive apt-get install -y -q g++ || \
                 (apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q g++)",
            ]),
            Duration::from_secs(600),
            "apt-get install g++",
        );
        assert!(
            out.status.success() && has("g++"),
            "g++ missing and apt-get could not install it:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    "g++"
}

/// AOD's calibration hash is the one UR's Client Library computes: libstdc++'s
/// `std::hash<std::string>` of the DH table as a C++ stream writes it
/// (tests/third_party/ur_calibration_hash.cpp, compiled here with g++), on the nominal UR5e
/// and on 200 tables drawn from a fixed seed (offsets of every size a calibration makes,
/// and values that a stream writes in scientific notation).
#[test]
fn the_calibration_hash_is_the_one_libstdcxx_computes() {
    use aod_stages::ur::primary::KinematicsInfo;
    use rand::{Rng, SeedableRng};
    let dir = tempfile::tempdir().unwrap();
    let exe = dir.path().join("ur_calibration_hash");
    let src = support::root().join("tests/third_party/ur_calibration_hash.cpp");
    let out = support::run_ok(
        Command::new(gxx()).arg("-O1").arg("-o").arg(&exe).arg(&src),
        Duration::from_secs(300),
        "g++ ur_calibration_hash.cpp",
    );
    assert!(out.status.success());
    let mut rng = rand::rngs::StdRng::seed_from_u64(20261223);
    let mut tables = vec![KinematicsInfo::UR5E];
    for i in 0..200 {
        let mut k = KinematicsInfo::UR5E;
        let scale = [1e-7, 1e-5, 1e-3, 0.1, 10.0][i % 5];
        for v in k
            .dh_theta
            .iter_mut()
            .chain(&mut k.dh_a)
            .chain(&mut k.dh_d)
            .chain(&mut k.dh_alpha)
        {
            *v += rng.random_range(-1.0..1.0) * scale;
        }
        tables.push(k);
    }
    // Round-trip exact: the shortest text that reads back as the same double.
    let input: String = tables
        .iter()
        .map(|k| {
            let vals: Vec<String> = k
                .dh_theta
                .iter()
                .chain(&k.dh_a)
                .chain(&k.dh_d)
                .chain(&k.dh_alpha)
                .map(|v| format!("{v:e}"))
                .collect();
            vals.join(" ") + "\n"
        })
        .collect();
    let mut child = Command::new(&exe)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    std::io::Write::write_all(&mut child.stdin.take().unwrap(), input.as_bytes()).unwrap();
    let out = support::wait_ok(child, Duration::from_secs(60), "ur_calibration_hash");
    let theirs: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_string)
        .collect();
    let ours: Vec<String> = tables.iter().map(KinematicsInfo::hash).collect();
    assert_eq!(theirs.len(), ours.len());
    for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        assert_eq!(a, b, "table {i}: {:?}", tables[i]);
    }
    assert_eq!(ours[0], "calib_12788084448423163542");
}
