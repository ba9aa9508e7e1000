//! The committed detectors on the project's renderer: the brick detector
//! (models/lego_brick.onnx) in the plain worlds and the twin's (models/lego_2x4.onnx) in the
//! twin's; their confidence follows the viewpoint (high facing the brick, a miss or low behind
//! the obstacle), and `aod collect` writes the data set and heat map that `aod identify` fits.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{onnx_runtime, root};

use aod_drivers::mcap::{McapFrames, McapReader};
use aod_drivers::onnx::YoloDetector;
use aod_hw_mocks::render::{Renderer, Resolution, SceneConfig, look_at_brick};
use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::FrameSource;
use aod_stages::yolo::{DetectorConfig, FrameRef, Layout, PixelFormat};
use std::path::{Path, PathBuf};
use std::process::Command;

fn detector() -> YoloDetector {
    load_model("lego_brick")
}

/// `models/NAME.onnx`, its class `NAME`.
fn load_model(name: &str) -> YoloDetector {
    let mut c = DetectorConfig::new(root().join(format!("models/{name}.onnx")));
    c.target_class = aod_stages::yolo::TargetClass::Name(name.into());
    c.runtime = Some(onnx_runtime());
    YoloDetector::load(&c).unwrap()
}

fn scene(name: &str) -> SceneConfig {
    SceneConfig::load(&root().join("config/scenes").join(format!("{name}.toml"))).unwrap()
}

/// A 640x480 RGB8 frame of `rgb`.
fn vga(rgb: &[u8]) -> FrameRef<'_> {
    FrameRef {
        width: 640,
        height: 480,
        stride: 640 * 3,
        format: PixelFormat::Rgb8,
        rgb,
    }
}

/// (detected, confidence, box) at a viewpoint of a scene.
fn look(det: &mut YoloDetector, s: &SceneConfig, e: f64, a: f64) -> (bool, f32, Option<[f32; 4]>) {
    let mut r = Renderer::new(s, Resolution::VGA).unwrap();
    let mut rgb = vec![0u8; 640 * 480 * 3];
    r.render_rgb_into(&mut rgb, &look_at_brick(s, e, a))
        .unwrap();
    let out = det.detect(&vga(&rgb)).unwrap();
    (out.detected, out.confidence, out.bbox)
}

#[test]
fn the_model_is_an_ultralytics_style_v5_export() {
    let d = detector();
    assert_eq!(d.layout(), Layout::V5);
    assert_eq!(d.names(), ["lego_brick"]);
    assert_eq!(d.input_size(), [256, 256]);
    assert_eq!(d.stride(), Some(8));
}

#[test]
fn the_committed_model_is_at_most_10_mib() {
    let size = std::fs::metadata(root().join("models/lego_brick.onnx"))
        .unwrap()
        .len();
    assert!(size <= 10 * 1024 * 1024, "{size} bytes");
}

/// The plain scenes with the azimuths of their open side and of the side behind the obstacle.
const SCENES: [(&str, f64, f64); 3] = [
    ("s3-plain", 180.0, 0.0),
    ("s1-plain", 90.0, 270.0),
    ("s2-plain", 270.0, 90.0),
];

/// The twin's worlds with a viewpoint high on their bin's open side (elevation, azimuth) and
/// the azimuth of its back wall.
const TWIN: [(&str, (f64, f64), f64); 3] = [
    ("s1", (63.0, 90.0), 270.0),
    ("s2", (63.0, 270.0), 90.0),
    ("s3", (45.0, 54.0), 270.0),
];

#[test]
fn the_twins_model_finds_the_red_2x4_from_high_on_the_bins_open_side() {
    let mut det = load_model("lego_2x4");
    assert_eq!(det.names(), ["lego_2x4"]);
    for (name, (e, a), _) in TWIN {
        let (hit, c, b) = look(&mut det, &scene(name), e, a);
        assert!(hit && c > 0.8, "{name} open side: {c}");
        let b = b.unwrap();
        assert!(
            b[0] < 320.0 && b[2] > 320.0 && b[1] < 240.0 && b[3] > 240.0,
            "{name}: {b:?}"
        );
    }
}

/// Low behind the back wall the target is hidden, and in S1 and S2 the detector says so.
/// (Not in S3, the real cell's scale: there it scores another brick 0.73 from (e 9°, a 270°),
/// and a third of the S3 study's successes are on other bricks: docs/results.md, the
/// rendered twin.)
#[test]
fn the_twins_model_does_not_find_it_low_behind_the_bins_back_wall() {
    let mut det = load_model("lego_2x4");
    for &(name, _, back) in &TWIN[..2] {
        let (hit, c, _) = look(&mut det, &scene(name), 9.0, back);
        assert!(!hit || c < 0.5, "{name} behind the back wall: {hit} {c}");
    }
}

#[test]
fn from_the_open_side_the_brick_is_detected_confidently_at_the_image_centre() {
    let mut det = detector();
    for (name, open, _) in SCENES {
        let (hit, c, b) = look(&mut det, &scene(name), 36.0, open);
        assert!(hit && c > 0.6, "{name} open side: {c}");
        let b = b.unwrap();
        assert!(
            b[0] < 320.0 && b[2] > 320.0 && b[1] < 240.0 && b[3] > 240.0,
            "{name}: {b:?}"
        );
    }
}

#[test]
fn low_behind_the_obstacle_the_brick_is_missed_or_far_less_confident() {
    let mut det = detector();
    for (name, open, behind) in SCENES {
        let s = scene(name);
        let (_, c, _) = look(&mut det, &s, 36.0, open);
        let (hit, c2, _) = look(&mut det, &s, 0.0, behind);
        assert!(
            !hit || c2 < 0.5 * c,
            "{name} behind the obstacle: {hit} {c2} (open side {c})"
        );
    }
}

/// `aod ARGS...` with the ONNX Runtime library; its stdout, once it succeeded.
fn aod(args: &[&str]) -> String {
    let e = support::finish(
        Command::new(support::AOD)
            .args(args)
            .env("ORT_DYLIB_PATH", onnx_runtime()),
    );
    e.assert_exit(0);
    e.stdout
}

/// `aod collect` on S3 with the committed model, every 8th viewpoint, recording its frames
/// into `dir/frames.mcap` and writing its data set into `dir/s3`; its stdout.
fn collect(dir: &Path) -> String {
    let scene = root().join("config/scenes/s3-plain.toml");
    let model = root().join("models/lego_brick.onnx");
    let arg = |p: PathBuf| p.display().to_string();
    aod(&[
        "collect",
        "--scene",
        &arg(scene),
        "--model",
        &arg(model),
        "--class",
        "lego_brick",
        "--every",
        "8",
        "--record",
        &arg(dir.join("frames.mcap")),
        "--out",
        &arg(dir.join("s3")),
    ])
}

fn collected_rows(dir: &Path) -> Vec<aod_stages::identify::Row> {
    let csv = std::fs::read_to_string(dir.join("s3/dataset.csv")).unwrap();
    aod_stages::identify::parse_csv(&csv, "d").unwrap()
}

#[test]
fn collect_writes_a_row_per_viewpoint_and_a_heat_map() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = collect(dir.path());
    assert!(stdout.contains("26 viewpoints"), "{stdout}");
    let rows = collected_rows(dir.path());
    assert_eq!(rows.len(), 26);
    assert!(rows.iter().filter(|r| r.detected).count() >= 13, "{rows:?}");
    let png = std::fs::read(dir.path().join("s3/heatmap.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn a_collected_recording_plays_back_to_the_same_detections_and_viewpoints() {
    let dir = tempfile::tempdir().unwrap();
    collect(dir.path());
    let rows = collected_rows(dir.path());
    let rec = dir.path().join("frames.mcap");
    let mut replay = McapFrames::open(&rec).unwrap();
    let g = replay.geometry();
    assert_eq!((g.width, g.height), (640, 480));
    // The pose each frame was taken from, from its detection record.
    let detections: Vec<serde_json::Value> = McapReader::open(&rec)
        .unwrap()
        .messages("/aod/detection")
        .unwrap()
        .iter()
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect();
    assert_eq!(replay.len(), rows.len());
    assert_eq!(detections.len(), rows.len());
    let (mut rgb, mut depth) = (vec![0u8; g.rgb_len()], vec![0u8; g.depth_len()]);
    let mut det = detector();
    let h =
        aod_stages::domain::Hemisphere::new(0.375, nalgebra::Vector3::new(0.0, -0.3, 0.0)).unwrap();
    let scene =
        aod_hw_mocks::render::SceneConfig::load(&root().join("config/scenes/s3-plain.toml"));
    let mount = scene.unwrap().camera.mount.isometry().unwrap();
    for (step, (row, d)) in rows.iter().zip(&detections).enumerate() {
        replay
            .fill(&TcpPose([0.0; 6]), step as u64, &mut rgb, &mut depth)
            .unwrap();
        let r = det.detect(&vga(&rgb)).unwrap();
        assert_eq!(r.detected, row.detected, "step {step}");
        assert!(
            (f64::from(r.confidence) - row.confidence).abs() < 1e-5,
            "step {step}"
        );
        // The recorded pose is the TCP's; the camera is where the scene mounts it.
        let pose: [f64; 6] = serde_json::from_value(d["pose"].clone()).unwrap();
        let cell = h.nearest_cell(
            &aod_stages::pose::camera_from_tcp(&TcpPose(pose), &mount)
                .translation
                .vector,
        );
        assert!(
            cell.same_viewpoint(
                aod_stages::domain::Cell::new(row.row.into(), row.col.into()).unwrap()
            ),
            "step {step}"
        );
    }
}

#[test]
fn identify_fits_a_collected_data_set_into_a_scenario_on_its_hemisphere() {
    let dir = tempfile::tempdir().unwrap();
    collect(dir.path());
    let toml = dir.path().join("s3-identified.toml");
    let csv = dir.path().join("s3/dataset.csv");
    let stdout = aod(&[
        "identify",
        csv.to_str().unwrap(),
        "--out",
        toml.to_str().unwrap(),
    ]);
    assert!(stdout.contains("6-term basis: mean error"), "{stdout}");
    let s = aod_stages::scenario::Scenario::load(&toml).unwrap();
    assert_eq!(s.file.theta.len(), 6);
    assert!((s.hemisphere.radius - 0.375).abs() < 1e-9);
}
