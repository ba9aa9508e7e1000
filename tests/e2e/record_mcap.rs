//! `aod run --record FILE.mcap` read back by software AOD did not write: Foxglove's `mcap`
//! reader and `mcap-protobuf-support` decoder from PyPI (tests/third_party/mcap_check.py, in
//! the venv `.cache/venv-mcap`, made on first use); every JSON message validated against the
//! schema its channel carries by Python's `jsonschema` (tests/third_party/mcap_schema_check.py,
//! venv `.cache/venv-mcap-schema`); and `aod replay` of the recording.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;
use support::{Domain, aod, recorded_rgb};

const STEPS: u64 = 5;

/// A short recorded run of the oracle cell (`every` frames); returns the recording's path.
fn recorded(d: &Domain, every: u64) -> PathBuf {
    let out = d.dir.path().join("run.mcap");
    let run = d.oracle(STEPS).run(&[
        "--quiet",
        "--record",
        out.to_str().unwrap(),
        "--record-every",
        &every.to_string(),
    ]);
    assert_eq!(run.code, Some(2), "step limit expected:\n{}", run.stderr);
    assert!(out.is_file(), "no recording:\n{}", run.stderr);
    out
}

/// What the third-party reader found.
fn read(recording: &Path) -> Value {
    support::mcap_check(recording)
}

/// Python's JSON-schema validator and what it needs, pinned.
const JSON_SCHEMA: [&str; 6] = [
    "jsonschema==4.26.0",
    "jsonschema-specifications==2025.9.1",
    "referencing==0.37.0",
    "rpds-py==0.30.0",
    "attrs==26.1.0",
    "typing-extensions==4.15.0",
];

/// What Python's `jsonschema` found validating each JSON channel's messages against the
/// schema the channel carries.
fn validated(recording: &Path) -> Value {
    let py = support::venv(
        "mcap-schema",
        &[&support::MCAP_READER[..], &JSON_SCHEMA[..]].concat(),
    );
    let script = support::root().join("tests/third_party/mcap_schema_check.py");
    let out = support::run_with_watchdog(
        Command::new(py).arg(script).arg(recording),
        Duration::from_secs(120),
        "mcap_schema_check.py",
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the validator failed:\n{stderr}");
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn every_json_record_validates_against_the_schema_its_channel_publishes() {
    let d = Domain::new("recv");
    let v = validated(&recorded(&d, 0));
    let topics = [
        "/aod/detection",
        "/aod/belief",
        "/aod/command",
        "/aod/arm_state",
        "/aod/heartbeat",
        "/aod/latency",
    ];
    for topic in topics {
        let ch = &v[topic];
        assert_eq!(ch["encoding"], "jsonschema", "{topic}: {ch}");
        assert_eq!(ch["schema_valid"], true, "{topic}: {ch}");
        assert!(ch["messages"].as_u64().unwrap() > 0, "{topic}: {ch}");
        assert_eq!(ch["invalid"], 0, "{topic}: {ch}");
        assert_eq!(ch["unlisted"], serde_json::json!([]), "{topic}: {ch}");
    }
    let all: Vec<&String> = v.as_object().unwrap().keys().collect();
    assert_eq!(all.len(), topics.len(), "JSON channels: {all:?}");
}

#[test]
fn every_channel_has_its_schema() {
    let d = Domain::new("recs");
    let v = read(&recorded(&d, 1));
    let want = [
        ("/camera/rgb", "foxglove.RawImage", "protobuf"),
        ("/camera/depth", "foxglove.RawImage", "protobuf"),
        (
            "/camera/calibration",
            "foxglove.CameraCalibration",
            "protobuf",
        ),
        ("/tf", "foxglove.FrameTransform", "protobuf"),
        ("/camera/detection", "foxglove.ImageAnnotations", "protobuf"),
        ("/aod/detection", "aod.Detection", "jsonschema"),
        ("/aod/belief", "aod.Belief", "jsonschema"),
        ("/aod/command", "aod.Command", "jsonschema"),
        ("/aod/arm_state", "aod.ArmState", "jsonschema"),
        ("/aod/heartbeat", "aod.Heartbeat", "jsonschema"),
        ("/aod/latency", "aod.Latency", "jsonschema"),
    ];
    for (topic, schema, encoding) in want {
        let ch = &v["channels"][topic];
        assert_eq!(ch["schema"], schema, "{topic}: {ch}");
        assert_eq!(ch["schema_encoding"], encoding, "{topic}: {ch}");
    }
    assert_eq!(
        v["metadata"]["aod"],
        serde_json::json!(["config", "config_path"])
    );
}

#[test]
fn each_small_channel_has_one_message_per_step() {
    let d = Domain::new("recn");
    let v = read(&recorded(&d, 1));
    for topic in [
        "/aod/detection",
        "/aod/belief",
        "/aod/command",
        "/aod/latency",
        "/camera/rgb",
        "/camera/depth",
        "/camera/detection",
    ] {
        assert_eq!(
            v["channels"][topic]["count"], STEPS,
            "{topic}: {}",
            v["channels"]
        );
    }
    // The arm reports the start and then every settled move.
    assert!(v["channels"]["/aod/arm_state"]["count"].as_u64().unwrap() >= STEPS);
    assert!(v["channels"]["/aod/heartbeat"]["count"].as_u64().unwrap() >= 5);
}

#[test]
fn frames_decode_as_the_camera_wrote_them() {
    let d = Domain::new("recf");
    let f = &read(&recorded(&d, 1))["first"];
    // Domain::config makes 160×120 frames.
    let rgb = &f["/camera/rgb"];
    assert_eq!(
        (&rgb["width"], &rgb["height"], &rgb["encoding"]),
        (&Value::from(160), &Value::from(120), &Value::from("rgb8"))
    );
    assert_eq!(rgb["bytes"], 160 * 120 * 3);
    let depth = &f["/camera/depth"];
    assert_eq!(depth["encoding"], "16UC1");
    assert_eq!(
        (&depth["step"], &depth["bytes"]),
        (&Value::from(320), &Value::from(160 * 120 * 2))
    );
    let k = f["/camera/calibration"]["k"].as_array().unwrap();
    assert_eq!(k[2], 79.5, "principal point at (w − 1)/2");
    let w2 = f["/tf"]["w2"].as_f64().unwrap();
    assert!((w2 - 1.0).abs() < 1e-9, "a unit quaternion: {w2}");
    assert_eq!(f["/aod/detection"]["step"], 0);
}

#[test]
fn frames_can_be_left_out() {
    let d = Domain::new("recx");
    let v = read(&recorded(&d, 0));
    // The channel is declared (its schema is there for a viewer) but holds no frame.
    assert_eq!(
        v["channels"]["/camera/rgb"]["count"], 0,
        "{}",
        v["channels"]
    );
    assert_eq!(v["channels"]["/aod/detection"]["count"], STEPS);
}

#[test]
fn replay_of_a_recording_makes_identical_decisions() {
    let d = Domain::new("recr");
    let rec = recorded(&d, 0);
    let out = aod(&["replay", rec.to_str().unwrap()]);
    out.assert_exit(0);
    assert!(
        out.stdout
            .contains(&format!("{STEPS} decisions, all identical")),
        "{}",
        out.stdout
    );
}

#[test]
fn replay_reports_the_first_step_that_differs() {
    use aod_drivers::mcap::{McapReader, McapSink};
    use aod_pipeline::msg::CommandMsg;
    let d = Domain::new("recd");
    let rec = recorded(&d, 0);
    // The same recording with the command of step 2 pointing elsewhere.
    let r = McapReader::open(&rec).unwrap();
    let config = r.metadata("aod", "config").unwrap();
    let path = r.metadata("aod", "config_path").unwrap();
    let tampered = d.dir.path().join("tampered.mcap");
    let mut sink =
        McapSink::create(&tampered, &[("config", &config), ("config_path", &path)]).unwrap();
    for topic in ["/aod/detection", "/aod/command"] {
        let ch = sink
            .json_channel(topic, "x", r#"{"type":"object"}"#)
            .unwrap();
        for m in r.messages(topic).unwrap() {
            let mut data = m.data.clone();
            if topic == "/aod/command" {
                let mut c: CommandMsg = serde_json::from_slice(&m.data).unwrap();
                if c.header.step == 2 {
                    c.row = (c.row + 1) % 11;
                }
                data = serde_json::to_vec(&c).unwrap();
            }
            sink.write(ch, m.log_time, &data).unwrap();
        }
    }
    sink.finish().unwrap();
    let out = aod(&["replay", tampered.to_str().unwrap()]);
    out.assert_exit(2);
    assert!(
        out.stdout.contains("differ from step 2: target"),
        "{}",
        out.stdout
    );
}

#[test]
fn recorded_frames_feed_a_live_pipeline() {
    let d = Domain::new("recl");
    // A rendered run (the scene renderer as the camera) ...
    let first = d.dir.path().join("rendered.mcap");
    let run = d.fast("mock-render.toml").steps(STEPS).run(&[
        "--quiet",
        "--record",
        first.to_str().unwrap(),
    ]);
    assert_eq!(run.code, Some(2), "{}", run.stderr);
    // ... played back as the camera of a second run, itself recorded.
    let second = d.dir.path().join("replayed.mcap");
    let run = d
        .oracle(STEPS)
        .set("capture.backend", "mcap")
        .set("capture.mcap", first.display().to_string())
        .run(&["--quiet", "--record", second.to_str().unwrap()]);
    assert_eq!(run.code, Some(2), "{}", run.stderr);
    let (a, b) = (recorded_rgb(&first), recorded_rgb(&second));
    assert_eq!(a.len() as u64, STEPS);
    assert_eq!(a, b, "the second run's camera showed the recorded frames");
}
