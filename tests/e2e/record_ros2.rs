//! `aod run --record F --record-profile ros2` (the MCAP ROS 2 profile) read back by software
//! AOD did not write: PyPI `rosbags` 0.11.9 (its rosbag2 reader on the bare file, its ROS 2
//! Jazzy typestore) and `mcap-ros2-support` 0.6.0 (which parses the file's `ros2msg` schemas
//! itself), in the venv `.cache/venv-ros2-mcap` (tests/third_party/ros2_mcap_check.py); the
//! colour frames against the Foxglove-profile recording of the same run; the `rosbag2` capture
//! backend playing the recording through `aod run`; and `aod replay` refusing it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use serde_json::Value;
use sha2::Digest;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;
use support::{Domain, Run, onnx_runtime};

/// Steps of each run.
const STEPS: u64 = 4;

/// The readers and what they need, pinned.
const READERS: [&str; 10] = [
    "rosbags==0.11.9",
    "mcap-ros2-support==0.6.0",
    "mcap==1.6.0",
    "lz4==4.4.5",
    "zstandard==0.26.0",
    "apsw==3.55.0.0",
    "backports.zstd==1.9.0",
    "numpy==2.4.6",
    "ruamel.yaml==0.19.1",
    "typing-extensions==4.16.0",
];

/// The topics of the ROS 2 profile (namespace `/aod`) and their types.
const TOPICS: [(&str, &str); 8] = [
    ("/aod/camera/color/image_raw", "sensor_msgs/msg/Image"),
    ("/aod/camera/depth/image_raw", "sensor_msgs/msg/Image"),
    (
        "/aod/camera/color/camera_info",
        "sensor_msgs/msg/CameraInfo",
    ),
    ("/aod/commanded_pose", "geometry_msgs/msg/PoseStamped"),
    ("/tf", "tf2_msgs/msg/TFMessage"),
    ("/aod/detections", "vision_msgs/msg/Detection2DArray"),
    ("/aod/belief", "visualization_msgs/msg/MarkerArray"),
    ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
];

/// A short run of the default cell (config/mock.toml: rendered S1, the shipped detector; made
/// 160x120 by [`Domain::fast`]) recorded into `name` in `profile`: the file and the run.
fn recorded(d: &Domain, name: &str, profile: &str) -> (PathBuf, Run) {
    let out = d.dir.path().join(name);
    let run = d
        .fast("mock.toml")
        .steps(STEPS)
        .set(
            "detect.detector.runtime",
            onnx_runtime().display().to_string(),
        )
        .run(&[
            "--quiet",
            "--record",
            out.to_str().unwrap(),
            "--record-profile",
            profile,
        ]);
    run.assert_exit(2);
    assert!(out.is_file(), "no recording:\n{}", run.stderr);
    (out, run)
}

/// What the third-party readers found in a ROS 2 recording.
fn checked(recording: &Path) -> Value {
    let py = support::venv("ros2-mcap", &READERS);
    let out = support::run_with_watchdog(
        Command::new(py)
            .arg(support::root().join("tests/third_party/ros2_mcap_check.py"))
            .arg(recording),
        Duration::from_secs(180),
        "ros2_mcap_check.py",
    );
    assert!(
        out.status.success(),
        "the readers failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn sha256(data: &[u8]) -> String {
    sha2::Sha256::digest(data)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[test]
fn rosbags_and_mcap_ros2_decode_every_message_of_every_topic_the_summary_counts() {
    let d = Domain::new("r2all");
    let (rec, run) = recorded(&d, "run.mcap", "ros2");
    let v = checked(&rec);
    assert_eq!(v["profile"], "ros2", "{v}");
    let written = &run.json["record"]["messages"];
    for (topic, kind) in TOPICS {
        let ch = &v["channels"][topic];
        assert_eq!(
            (
                &ch["schema"],
                &ch["schema_encoding"],
                &ch["message_encoding"]
            ),
            (
                &Value::from(kind),
                &Value::from("ros2msg"),
                &Value::from("cdr")
            ),
            "{topic}: {ch}"
        );
        let n = written[topic]
            .as_u64()
            .unwrap_or_else(|| panic!("{topic}: {written}"));
        assert!(n > 0, "{topic}: {written}");
        let ours = &v["rosbags"][topic];
        assert_eq!(
            (&ours["type"], &ours["count"]),
            (&Value::from(kind), &Value::from(n)),
            "{topic}"
        );
        assert_eq!(ours["decoded"], n, "rosbags: {topic}");
        assert_eq!(
            v["mcap_ros2"][topic]["count"], n,
            "mcap-ros2-support: {topic}"
        );
        assert_eq!(ch["count"], n, "the file's statistics: {topic}");
        assert_eq!(
            v["decoders_agree"][topic], true,
            "{topic}: the decoders differ"
        );
    }
    assert_eq!(
        v["channels"].as_object().unwrap().len(),
        TOPICS.len(),
        "{v}"
    );
    // Every frame, every detection, every belief, a commanded pose per motion command.
    for topic in [
        "/aod/camera/color/image_raw",
        "/aod/detections",
        "/aod/belief",
    ] {
        assert_eq!(written[topic], STEPS, "{topic}: {written}");
    }
    assert_eq!(
        written["/aod/commanded_pose"], run.json["commands_sent"],
        "{written}"
    );
}

#[test]
fn every_definition_the_file_carries_is_ros2_jazzys_and_the_qos_is_the_publishers() {
    let d = Domain::new("r2def");
    let (rec, _) = recorded(&d, "run.mcap", "ros2");
    let v = checked(&rec);
    let defs = v["definitions"].as_object().unwrap();
    for (name, def) in defs {
        if def["in_jazzy"] == true {
            assert_eq!(def["same_fields"], true, "{name}: not Jazzy's field list");
        } else {
            assert!(name.starts_with("vision_msgs/"), "{name}: {def}");
        }
    }
    assert!(
        defs.contains_key("visualization_msgs/msg/Marker"),
        "{defs:?}"
    );
    let qos = |topic: &str| v["channels"][topic]["qos"][0].clone();
    assert_eq!(
        qos("/aod/camera/color/image_raw"),
        serde_json::json!({"reliability": "best_effort", "history": "keep_last", "depth": 5, "durability": "volatile"})
    );
    assert_eq!(qos("/aod/belief")["reliability"], "reliable");
    assert_eq!(qos("/tf")["depth"], 100);
}

#[test]
fn the_images_are_the_frames_of_the_same_run_recorded_for_foxglove() {
    let d = Domain::new("r2img");
    let (rec, _) = recorded(&d, "ros2.mcap", "ros2");
    let (foxglove, _) = recorded(&d, "foxglove.mcap", "foxglove");
    let v = checked(&rec);
    let colour = v["images"]["color"].as_array().unwrap();
    assert_eq!(colour.len() as u64, STEPS);
    for c in colour {
        assert_eq!(
            (
                &c["width"],
                &c["height"],
                &c["encoding"],
                &c["step"],
                &c["bytes"]
            ),
            (
                &Value::from(160),
                &Value::from(120),
                &Value::from("rgb8"),
                &Value::from(480),
                &Value::from(160 * 120 * 3)
            ),
            "{c}"
        );
        assert_eq!(c["frame_id"], "camera_color_optical_frame");
        assert_eq!(c["stamp_is_log_time"], true, "{c}");
    }
    let depth = v["images"]["depth"].as_array().unwrap();
    assert_eq!(depth.len() as u64, STEPS);
    assert!(
        depth
            .iter()
            .all(|d| d["encoding"] == "16UC1" && d["step"] == 320),
        "{depth:?}"
    );
    // The rendered run is deterministic: the same frames as its Foxglove recording holds.
    let ros2: Vec<&str> = colour
        .iter()
        .map(|c| c["sha256"].as_str().unwrap())
        .collect();
    let fox: Vec<String> = support::recorded_rgb(&foxglove)
        .iter()
        .map(|p| sha256(p))
        .collect();
    assert_eq!(ros2, fox, "colour pixels");
    let distinct: std::collections::BTreeSet<&String> = fox.iter().collect();
    assert!(
        distinct.len() > 1,
        "every viewpoint's frame the same: {fox:?}"
    );
    assert_eq!(
        v["camera_info"][0]["k"][2], 79.5,
        "principal point at (w − 1)/2"
    );
    assert_eq!(v["stamps_after_log_time"], serde_json::json!([]), "{v}");
    // Each belief: the grid's 201 viewpoints, the trajectory so far, the best viewpoint.
    for (i, b) in v["belief"].as_array().unwrap().iter().enumerate() {
        assert_eq!(b[0]["points"], 201, "{b}");
        assert_eq!(b[0]["colors"], 201, "{b}");
        assert_eq!(b[1]["points"], i + 1, "{b}");
        assert_eq!(b[2]["points"], 2, "{b}");
        assert_eq!(b[0]["frame_id"], "base");
    }
}

#[test]
fn the_rosbag2_backend_plays_aods_own_ros2_recording_through_aod_run() {
    let d = Domain::new("r2play");
    let (rec, _) = recorded(&d, "ros2.mcap", "ros2");
    // The recording as the camera of a run of the numerical cell, itself recorded.
    let second = d.dir.path().join("played.mcap");
    let run = d
        .oracle(STEPS)
        .set("capture.backend", "rosbag2")
        .set("capture.bag", rec.display().to_string())
        .run(&["--quiet", "--record", second.to_str().unwrap()]);
    run.assert_exit(2);
    let played: Vec<String> = support::recorded_rgb(&second)
        .iter()
        .map(|p| sha256(p))
        .collect();
    let v = checked(&rec);
    let recorded: Vec<&str> = v["images"]["color"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["sha256"].as_str().unwrap())
        .collect();
    assert_eq!(played.len() as u64, STEPS);
    assert_eq!(played, recorded, "the played frames are the recorded ones");
}

#[test]
fn replay_refuses_a_ros2_recording_naming_the_file() {
    let d = Domain::new("r2rep");
    let (rec, _) = recorded(&d, "bag.mcap", "ros2");
    let out = support::aod(&["replay", rec.to_str().unwrap()]);
    out.assert_refused(&["bag.mcap", "ROS 2 profile", "foxglove"]);
}

#[test]
fn a_ros2_recording_cut_short_is_refused_naming_the_file_never_a_panic() {
    let d = Domain::new("r2cut");
    let (rec, _) = recorded(&d, "run.mcap", "ros2");
    let bytes = std::fs::read(&rec).unwrap();
    let cut = d.dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    support::aod(&["replay", cut.to_str().unwrap()]).assert_refused(&["cut.mcap"]);
    let e = aod_drivers::rosbag2::Rosbag2Frames::open(
        &cut,
        &aod_drivers::rosbag2::Rosbag2Config::default(),
        160,
        120,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("cut.mcap"), "{e}");
}
