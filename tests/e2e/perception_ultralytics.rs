//! Genuine Ultralytics exports (tests/fixtures/ultralytics/, AGPL-3.0, made by its make.py
//! with the `ultralytics` package itself) through AOD's detector and detect stage: the
//! raw YOLOv8-layout output of YOLOv8, YOLO11 and YOLO26 static and `dynamic=True`, the
//! end-to-end output of `nms=True` and of the NMS-free YOLO26 and YOLOv10 heads; and the
//! trained exports' detections against Ultralytics' own predictions on the same frames.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_drivers::onnx::YoloDetector;
use aod_hw_mocks::render::dataset::{Samples, Split};
use aod_hw_mocks::render::{Renderer, Resolution, SceneConfig, look_at_brick};
use aod_stages::domain::Hemisphere;
use aod_stages::pose::{TcpPose, tcp_pose};
use aod_stages::sensor::Outcome;
use aod_stages::stage::capture::FrameGeometry;
use aod_stages::stage::detect::{DetectStage, Detection, FrameView};
use aod_stages::yolo::decode::iou;
use aod_stages::yolo::{DetectionResult, DetectorConfig, FrameRef, Layout, PixelFormat};
use nalgebra::{Isometry3, Vector3};
use std::path::PathBuf;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn runtime() -> PathBuf {
    let p = std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".cache/onnxruntime/libonnxruntime.so"));
    assert!(p.is_file(), "{} missing: run scripts/setup.sh", p.display());
    p
}

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures/ultralytics").join(name)
}

fn load(name: &str) -> YoloDetector {
    let mut c = DetectorConfig::new(fixture(name));
    c.runtime = Some(runtime());
    YoloDetector::load(&c).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn detect(d: &mut YoloDetector, rgb: &[u8], w: u32, h: u32) -> DetectionResult {
    d.detect(&FrameRef {
        width: w,
        height: h,
        stride: w as usize * 3,
        format: PixelFormat::Rgb8,
        rgb,
    })
    .unwrap()
}

/// The rendered S1 scene from its open side, as the loop's capture stage would hand it over.
fn s1_frame() -> (SceneConfig, Vec<u8>) {
    let s = SceneConfig::load(&root().join("config/scenes/s1-plain.toml")).unwrap();
    let mut r = Renderer::new(&s, Resolution::VGA).unwrap();
    let mut rgb = vec![0u8; 640 * 480 * 3];
    r.render_rgb_into(&mut rgb, &look_at_brick(&s, 36.0, 90.0))
        .unwrap();
    (s, rgb)
}

/// Runs a fixture through the detect stage on the S1 frame; returns the stage's detection.
fn through_the_detect_stage(name: &str) -> Detection {
    let (s, rgb) = s1_frame();
    let hemisphere = Hemisphere::new(s.radius, Vector3::from(s.brick.position)).unwrap();
    let mut stage = DetectStage::new(Box::new(load(name)), hemisphere, Isometry3::identity());
    assert_eq!(stage.backend(), "yolo");
    let pose: TcpPose = tcp_pose(&look_at_brick(&s, 36.0, 90.0), &Isometry3::identity());
    let view = FrameView {
        geometry: FrameGeometry::new(640, 480, 69.0).unwrap(),
        pose,
        step: 0,
        rgb: &rgb,
        depth: &[],
    };
    let d = stage.detect(1, &view).unwrap().unwrap();
    assert_eq!(stage.produced(), 1);
    d
}

fn assert_loads_as(name: &str, layout: Layout) {
    let d = load(name);
    assert_eq!(d.layout(), layout, "{name}");
    assert_eq!(d.names(), ["lego_brick"], "{name}");
    assert_eq!(d.input_size(), [256, 256], "{name}");
    assert_eq!(d.stride(), Some(32), "{name}");
}

/// The brick is detected, its box around the image centre where the brick is.
fn assert_finds_the_brick(name: &str) {
    let d = through_the_detect_stage(name);
    assert!(
        matches!(d.measurement.outcome, Outcome::Detected { .. }),
        "{name}: {d:?}"
    );
    let b = d.bbox;
    assert!(
        b[0] < 320.0 && b[2] > 320.0 && b[1] < 240.0 && b[3] > 240.0,
        "{name}: {b:?}"
    );
}

#[test]
fn yolo26_default_export_is_the_v8_layout_and_finds_the_brick_in_the_stage() {
    assert_loads_as("yolo26t_brick.onnx", Layout::V8);
    assert_finds_the_brick("yolo26t_brick.onnx");
}

#[test]
fn yolo26_dynamic_export_loads_and_finds_the_brick_in_the_stage() {
    // Every axis but the box width is symbolic: resolved by a first inference at load.
    assert_loads_as("yolo26t_brick_dynamic.onnx", Layout::V8);
    assert_finds_the_brick("yolo26t_brick_dynamic.onnx");
}

#[test]
fn an_nms_export_is_end_to_end_and_finds_the_brick_in_the_stage() {
    assert_loads_as("yolo26t_brick_nms.onnx", Layout::EndToEnd);
    assert_finds_the_brick("yolo26t_brick_nms.onnx");
}

#[test]
fn yolo26_nms_free_export_is_end_to_end_and_finds_the_brick_in_the_stage() {
    assert_loads_as("yolo26t_brick_e2e.onnx", Layout::EndToEnd);
    assert_finds_the_brick("yolo26t_brick_e2e.onnx");
}

#[test]
fn yolo26_dynamic_nms_free_export_finds_the_brick_in_the_stage() {
    assert_loads_as("yolo26t_brick_e2e_dynamic.onnx", Layout::EndToEnd);
    assert_finds_the_brick("yolo26t_brick_e2e_dynamic.onnx");
}

#[test]
fn yolov8_export_runs_in_the_stage() {
    assert_loads_as("yolov8t.onnx", Layout::V8);
    // Untrained: whatever it reports, the stage turns it into a measurement.
    through_the_detect_stage("yolov8t.onnx");
}

#[test]
fn yolo11_export_runs_in_the_stage() {
    assert_loads_as("yolo11t.onnx", Layout::V8);
    through_the_detect_stage("yolo11t.onnx");
}

#[test]
fn yolov10_nms_free_export_is_end_to_end_and_runs_in_the_stage() {
    assert_loads_as("yolov10t_e2e.onnx", Layout::EndToEnd);
    through_the_detect_stage("yolov10t_e2e.onnx");
}

#[test]
fn a_dynamic_export_detects_as_its_static_twin() {
    let (_, rgb) = s1_frame();
    for (fixed, dynamic) in [
        ("yolo26t_brick.onnx", "yolo26t_brick_dynamic.onnx"),
        ("yolo26t_brick_e2e.onnx", "yolo26t_brick_e2e_dynamic.onnx"),
    ] {
        let a = detect(&mut load(fixed), &rgb, 640, 480);
        let b = detect(&mut load(dynamic), &rgb, 640, 480);
        assert_eq!(a.detections.len(), b.detections.len(), "{a:?} {b:?}");
        for (x, y) in a.detections.iter().zip(&b.detections) {
            assert!((x.confidence - y.confidence).abs() < 1e-4, "{x:?} {y:?}");
            assert!(iou(&x.bbox, &y.bbox) > 0.99, "{x:?} {y:?}");
        }
    }
}

#[derive(serde::Deserialize)]
struct Expected {
    held_out_seed: u64,
    frames: usize,
    models: std::collections::BTreeMap<String, Vec<Vec<UBox>>>,
}

#[derive(serde::Deserialize, Debug)]
struct UBox {
    class: usize,
    confidence: f32,
    bbox: [f32; 4],
}

/// Ultralytics' `predict` and AOD's detector on the same frames (static exports: for a
/// dynamic one Ultralytics letterboxes to a smaller rectangle, so its figures differ; AOD
/// feeds the square `imgsz` to both, and a dynamic export matches its static twin above): every box either scores
/// above 0.3 has its twin in the other (IoU ≥ 0.9, confidence within 0.03). The margin over
/// the 0.25 threshold allows for the resize's rounding (cv2's fixed-point bilinear against
/// ours in floating point).
fn assert_matches_ultralytics(name: &str) {
    let text = std::fs::read_to_string(fixture("expected.json")).unwrap();
    let expected: Expected = serde_json::from_str(&text).unwrap();
    let want = &expected.models[name];
    let mut det = load(name);
    let samples = Samples::new(
        Split::HeldOut,
        Vec::new(),
        expected.held_out_seed,
        Resolution::VGA,
    )
    .unwrap()
    .take(expected.frames);
    let mut compared = 0;
    for (i, s) in samples.enumerate() {
        let s = s.unwrap();
        let got = detect(&mut det, &s.rgb, 640, 480).detections;
        for u in want[i].iter().filter(|b| b.confidence > 0.3) {
            let twin = got
                .iter()
                .find(|g| g.class == u.class && iou(&g.bbox, &u.bbox) >= 0.9);
            let twin = twin.unwrap_or_else(|| panic!("{name} frame {i}: {u:?} not in {got:?}"));
            assert!(
                (twin.confidence - u.confidence).abs() < 0.03,
                "{name} frame {i}: {twin:?} vs {u:?}"
            );
            compared += 1;
        }
        for g in got.iter().filter(|g| g.confidence > 0.3) {
            assert!(
                want[i]
                    .iter()
                    .any(|u| u.class == g.class && iou(&g.bbox, &u.bbox) >= 0.9),
                "{name} frame {i}: {g:?} not in {:?}",
                want[i]
            );
        }
    }
    // The frames where Ultralytics finds the brick confidently (8 of 24 for the raw head).
    assert!(compared >= 4, "{name}: only {compared} boxes compared");
}

#[test]
fn the_default_export_detects_as_ultralytics_predicts() {
    assert_matches_ultralytics("yolo26t_brick.onnx");
}

#[test]
fn the_nms_export_detects_as_ultralytics_predicts() {
    assert_matches_ultralytics("yolo26t_brick_nms.onnx");
}

#[test]
fn the_nms_free_export_detects_as_ultralytics_predicts() {
    assert_matches_ultralytics("yolo26t_brick_e2e.onnx");
}
