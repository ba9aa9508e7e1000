//! The YOLO detector through ONNX Runtime on tiny committed models (models/test/, written by
//! models/make_test_models.py): both export layouts, NMS, box mapping, and every bad input.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use support::{onnx_runtime, root};

use aod_drivers::onnx::YoloDetector;
use aod_stages::yolo::{DetectError, DetectorConfig, FrameRef, Layout, PixelFormat};
use std::path::Path;

fn config(model: &str) -> DetectorConfig {
    let mut c = DetectorConfig::new(root().join("models/test").join(model));
    c.runtime = Some(onnx_runtime());
    c
}

fn load(model: &str) -> Result<YoloDetector, DetectError> {
    YoloDetector::load(&config(model))
}

fn frame(rgb: &[u8], w: u32, h: u32) -> FrameRef<'_> {
    FrameRef {
        width: w,
        height: h,
        stride: w as usize * 3,
        format: PixelFormat::Rgb8,
        rgb,
    }
}

/// A grey frame of `w`x`h` through the model.
fn detect(model: &str, w: u32, h: u32) -> aod_stages::yolo::DetectionResult {
    let mut d = load(model).unwrap();
    let rgb = vec![90u8; (w * h * 3) as usize];
    d.detect(&frame(&rgb, w, h)).unwrap()
}

fn close(a: [f32; 4], b: [f32; 4]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3)
}

#[test]
fn a_v5_export_reports_its_layout_classes_input_and_stride() {
    let d = load("v5_const.onnx").unwrap();
    assert_eq!(d.layout(), Layout::V5);
    assert_eq!(d.names(), ["cat", "lego_brick"]);
    assert_eq!(d.input_size(), [64, 64]);
    assert_eq!(d.stride(), Some(32));
}

#[test]
fn a_v5_export_detects_the_target_with_obj_times_cls_and_its_box() {
    // 128x128: gain 0.5, no padding.
    let r = detect("v5_const.onnx", 128, 128);
    assert!(r.detected, "{r:?}");
    assert!((r.confidence - 0.72).abs() < 1e-5, "{r:?}");
    assert!((r.max_score - 0.72).abs() < 1e-5, "{r:?}");
    assert!(close(r.bbox.unwrap(), [48.0, 56.0, 80.0, 72.0]), "{r:?}");
}

#[test]
fn nms_suppresses_the_duplicate_box_and_keeps_the_other_class() {
    let r = detect("v5_const.onnx", 128, 128);
    // The cat (0.81) and the brick survive; the duplicate brick box is suppressed.
    let classes: Vec<usize> = r.detections.iter().map(|x| x.class).collect();
    assert_eq!(classes, [0, 1], "{r:?}");
}

#[test]
fn boxes_map_back_through_the_letterbox_padding() {
    // 640x480 into 64x64: gain 0.1, 8 px of padding on top and bottom.
    let r = detect("v5_const.onnx", 640, 480);
    assert!(
        close(r.bbox.unwrap(), [240.0, 200.0, 400.0, 280.0]),
        "{r:?}"
    );
}

#[test]
fn a_detection_reports_its_inference_time() {
    let r = detect("v5_const.onnx", 128, 128);
    assert!(r.timings.infer > std::time::Duration::ZERO, "{r:?}");
}

#[test]
fn a_v8_export_decodes_with_class_scores_only() {
    let d = load("v8_const.onnx").unwrap();
    assert_eq!(d.layout(), Layout::V8);
    let r = detect("v8_const.onnx", 64, 64);
    assert!(r.detected, "{r:?}");
    assert!((r.confidence - 0.6).abs() < 1e-6, "{r:?}");
    assert!(close(r.bbox.unwrap(), [24.0, 28.0, 40.0, 36.0]), "{r:?}");
    let bricks: Vec<f32> = r
        .detections
        .iter()
        .filter(|x| x.class == 1)
        .map(|x| x.confidence)
        .collect();
    assert_eq!(bricks.len(), 2, "{r:?}");
    assert!((bricks[1] - 0.3).abs() < 1e-6, "{r:?}");
}

#[test]
fn below_the_confidence_threshold_the_target_is_not_detected() {
    // A threshold above the brick's 0.6 leaves only the cat (0.81).
    let mut c = config("v8_const.onnx");
    c.conf_threshold = 0.7;
    let mut d = YoloDetector::load(&c).unwrap();
    let rgb = vec![0u8; 64 * 64 * 3];
    let r = d.detect(&frame(&rgb, 64, 64)).unwrap();
    assert!(
        !r.detected && r.bbox.is_none() && r.confidence == 0.0,
        "{r:?}"
    );
    assert!((r.max_score - 0.6).abs() < 1e-6, "{r:?}");
}

fn err(model: &str) -> String {
    match load(model) {
        Ok(d) => panic!("{model} loaded: {d:?}"),
        Err(e) => e.to_string(),
    }
}

/// Fails unless `model` is refused with an error that names it and says each of `says`.
fn assert_refused(model: &str, says: &[&str]) {
    let e = err(model);
    assert!(e.contains(model), "names the model: {e}");
    for s in says {
        assert!(e.contains(s), "no {s:?} in: {e}");
    }
}

#[test]
fn a_model_of_neither_layout_is_refused() {
    assert_refused("bad_layout.onnx", &["[1, 3, 8, 8]", "YOLOv5"]);
}

#[test]
fn a_missing_model_is_refused() {
    assert_refused("no_such_model.onnx", &["cannot read"]);
}

#[test]
fn a_corrupt_model_is_refused() {
    assert_refused("corrupt.onnx", &["not a valid ONNX model"]);
}

#[test]
fn an_unknown_target_class_is_refused() {
    let mut c = config("v5_const.onnx");
    c.target_class = "duck".into();
    let e = YoloDetector::load(&c).unwrap_err().to_string();
    assert!(e.contains("duck") && e.contains("lego_brick"), "{e}");
}

#[test]
fn a_dynamic_input_without_a_size_is_refused() {
    assert_refused("dynamic_input.onnx", &["imgsz", "input_size"]);
}

#[test]
fn a_dynamic_input_runs_at_the_configured_size() {
    let mut c = config("dynamic_input.onnx");
    c.input_size = Some([64, 64]);
    let mut d = YoloDetector::load(&c).unwrap();
    let rgb = vec![0u8; 64 * 64 * 3];
    assert!(d.detect(&frame(&rgb, 64, 64)).unwrap().detected);
}

#[test]
fn an_output_with_every_axis_symbolic_is_resolved_at_load() {
    // `[batch, dim_1, anchors]`, as a `dynamic=True` export declares it: refused before,
    // now read from a first inference.
    let mut d = load("dynamic_output.onnx").unwrap();
    assert_eq!(d.layout(), Layout::V8);
    assert_eq!(d.input_size(), [64, 64]);
    let rgb = vec![0u8; 64 * 64 * 3];
    let r = d.detect(&frame(&rgb, 64, 64)).unwrap();
    assert!(r.detected && (r.confidence - 0.6).abs() < 1e-6, "{r:?}");
}

/// The error of the v5 model on a 100x100 frame changed by `bad`.
fn frame_error(bad: impl FnOnce(FrameRef<'_>) -> FrameRef<'_>) -> String {
    let mut d = load("v5_const.onnx").unwrap();
    let rgb = vec![0u8; 100 * 100 * 3];
    d.detect(&bad(frame(&rgb, 100, 100)))
        .unwrap_err()
        .to_string()
}

#[test]
fn a_frame_larger_than_its_pixels_is_refused() {
    let e = frame_error(|f| FrameRef { height: 101, ..f });
    assert!(e.contains("bad frame") && e.contains("100x101"), "{e}");
}

#[test]
fn a_depth_frame_is_refused() {
    let e = frame_error(|f| FrameRef {
        format: PixelFormat::Z16,
        ..f
    });
    assert!(e.contains("Z16"), "{e}");
}

#[test]
fn a_stride_shorter_than_a_row_is_refused() {
    let e = frame_error(|f| FrameRef { stride: 10, ..f });
    assert!(e.contains("stride"), "{e}");
}

#[test]
fn a_refused_frame_leaves_the_detector_working() {
    let mut d = load("v5_const.onnx").unwrap();
    let rgb = vec![0u8; 100 * 100 * 3];
    assert!(d.detect(&frame(&rgb, 100, 101)).is_err());
    assert!(d.detect(&frame(&rgb, 100, 100)).unwrap().detected);
}

#[test]
fn a_missing_runtime_library_is_an_error() {
    let mut c = config("v5_const.onnx");
    c.runtime = Some(Path::new("/nonexistent/libonnxruntime.so").to_path_buf());
    let e = YoloDetector::load(&c).unwrap_err();
    assert!(matches!(e, DetectError::RuntimeMissing { .. }), "{e}");
    assert!(
        e.to_string().contains("/nonexistent/libonnxruntime.so"),
        "{e}"
    );
}
