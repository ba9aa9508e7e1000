//! One recording format: `aod collect --record FILE.mcap` writes the channels of
//! `aod run --record`, which Foxglove's own `mcap` reader from PyPI reads
//! (tests/third_party/mcap_check.py, the venv `.cache/venv-mcap`) and which
//! `[capture] backend = "mcap"` plays back as the camera of a live run.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use support::{Domain, onnx_runtime, recorded_rgb, root};

/// Viewpoints `aod collect --every 8` visits (of 201).
const VIEWPOINTS: u64 = 26;

/// `aod collect` on S3 at 160x120, every 8th viewpoint, recording into `dir/collect.mcap`.
fn collected(dir: &Path) -> PathBuf {
    let rec = dir.join("collect.mcap");
    let arg = |p: PathBuf| p.display().to_string();
    let e = support::finish(
        Command::new(support::AOD)
            .args(["collect", "--scene"])
            .arg(arg(root().join("config/scenes/s3-plain.toml")))
            .arg("--model")
            .arg(arg(root().join("models/lego_brick.onnx")))
            .args(["--class", "lego_brick"])
            .args(["--every", "8", "--resolution", "160x120", "--record"])
            .arg(&rec)
            .arg("--out")
            .arg(dir.join("s3"))
            .env("ORT_DYLIB_PATH", onnx_runtime()),
    );
    e.assert_exit(0);
    assert!(dir.join("s3/dataset.csv").is_file() && dir.join("s3/heatmap.png").is_file());
    rec
}

/// What the third-party reader found.
fn read(recording: &Path) -> Value {
    support::mcap_check(recording)
}

#[test]
fn the_python_reader_finds_a_frame_and_a_detection_per_viewpoint() {
    let dir = tempfile::tempdir().unwrap();
    let v = read(&collected(dir.path()));
    for (topic, schema) in [
        ("/camera/rgb", "foxglove.RawImage"),
        ("/camera/depth", "foxglove.RawImage"),
        ("/camera/calibration", "foxglove.CameraCalibration"),
        ("/camera/detection", "foxglove.ImageAnnotations"),
        ("/aod/detection", "aod.Detection"),
    ] {
        let ch = &v["channels"][topic];
        assert_eq!(ch["schema"], schema, "{topic}: {ch}");
        assert_eq!(ch["count"], VIEWPOINTS, "{topic}: {ch}");
    }
    assert_eq!(v["first"]["/camera/rgb"]["width"], 160, "{v}");
}

#[test]
fn a_collected_recording_is_the_camera_of_a_live_run() {
    const STEPS: u64 = 5;
    let d = Domain::new("colm");
    let collect = collected(d.dir.path());
    let replayed = d.dir.path().join("replayed.mcap");
    let run = d
        .oracle(STEPS)
        .set("capture.backend", "mcap")
        .set("capture.mcap", collect.display().to_string())
        .run(&["--quiet", "--record", replayed.to_str().unwrap()]);
    run.assert_exit(2);
    let (a, b) = (recorded_rgb(&collect), recorded_rgb(&replayed));
    assert_eq!(b.len() as u64, STEPS);
    assert_eq!(
        a[..STEPS as usize],
        b[..],
        "the run's camera showed the collected frames"
    );
}
