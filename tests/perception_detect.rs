//! The YOLO detector through ONNX Runtime on tiny committed models (models/test/, written by
//! models/make_test_models.py): both export layouts, NMS, box mapping, and every bad input.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_drivers::onnx::YoloDetector;
use aod_stages::yolo::{DetectError, DetectorConfig, FrameRef, Layout, PixelFormat};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH` (scripts/test.sh sets it) or the cache that
/// scripts/setup.sh fills.
fn runtime() -> PathBuf {
    let p = std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".cache/onnxruntime/libonnxruntime.so"));
    assert!(p.is_file(), "{} missing: run scripts/setup.sh", p.display());
    p
}

fn config(model: &str) -> DetectorConfig {
    let mut c = DetectorConfig::new(root().join("models/test").join(model));
    c.runtime = Some(runtime());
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

fn close(a: [f32; 4], b: [f32; 4]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3)
}

#[test]
fn v5_export_decodes_with_nms_and_maps_boxes_back() {
    let mut d = load("v5_const.onnx").unwrap();
    assert_eq!(d.layout(), Layout::V5);
    assert_eq!(d.names(), ["cat", "lego_brick"]);
    assert_eq!(d.input_size(), [64, 64]);
    assert_eq!(d.stride(), Some(32));
    // 128x128: gain 0.5, no padding.
    let rgb = vec![90u8; 128 * 128 * 3];
    let r = d.detect(&frame(&rgb, 128, 128)).unwrap();
    assert!(r.detected);
    assert!((r.confidence - 0.72).abs() < 1e-5, "{r:?}");
    assert!(close(r.bbox.unwrap(), [48.0, 56.0, 80.0, 72.0]), "{r:?}");
    // The cat (0.81) and the brick survive; the duplicate brick box is suppressed.
    assert_eq!(r.detections.len(), 2, "{r:?}");
    assert_eq!(r.detections[0].class, 0);
    assert!((r.max_score - 0.72).abs() < 1e-5);
    // 640x480 into 64x64: gain 0.1, 8 px of padding on top and bottom.
    let rgb = vec![90u8; 640 * 480 * 3];
    let r = d.detect(&frame(&rgb, 640, 480)).unwrap();
    assert!(
        close(r.bbox.unwrap(), [240.0, 200.0, 400.0, 280.0]),
        "{r:?}"
    );
    assert!(r.timings.infer > std::time::Duration::ZERO);
}

#[test]
fn v8_export_decodes_with_class_scores_only() {
    let mut d = load("v8_const.onnx").unwrap();
    assert_eq!(d.layout(), Layout::V8);
    let rgb = vec![0u8; 64 * 64 * 3];
    let r = d.detect(&frame(&rgb, 64, 64)).unwrap();
    assert!(r.detected);
    assert!((r.confidence - 0.6).abs() < 1e-6, "{r:?}");
    assert!(close(r.bbox.unwrap(), [24.0, 28.0, 40.0, 36.0]), "{r:?}");
    let bricks: Vec<f32> = r
        .detections
        .iter()
        .filter(|x| x.class == 1)
        .map(|x| x.confidence)
        .collect();
    assert_eq!(bricks.len(), 2, "{r:?}");
    assert!((bricks[1] - 0.3).abs() < 1e-6);
    // A higher threshold leaves only the cat: the brick is then not detected.
    let mut c = config("v8_const.onnx");
    c.conf_threshold = 0.7;
    let mut d = YoloDetector::load(&c).unwrap();
    let r = d.detect(&frame(&rgb, 64, 64)).unwrap();
    assert!(!r.detected && r.bbox.is_none() && r.confidence == 0.0);
    assert!((r.max_score - 0.6).abs() < 1e-6);
}

fn err(model: &str) -> String {
    match load(model) {
        Ok(d) => panic!("{model} loaded: {d:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn a_model_of_neither_layout_is_refused() {
    let e = err("bad_layout.onnx");
    assert!(
        e.contains("bad_layout.onnx") && e.contains("[1, 3, 8, 8]") && e.contains("YOLOv5"),
        "{e}"
    );
}

#[test]
fn missing_and_corrupt_models_are_refused() {
    let e = err("no_such_model.onnx");
    assert!(
        e.contains("no_such_model.onnx") && e.contains("cannot read"),
        "{e}"
    );
    let e = err("corrupt.onnx");
    assert!(
        e.contains("corrupt.onnx") && e.contains("not a valid ONNX model"),
        "{e}"
    );
}

#[test]
fn an_unknown_target_class_is_refused() {
    let mut c = config("v5_const.onnx");
    c.target_class = "duck".into();
    let e = YoloDetector::load(&c).unwrap_err().to_string();
    assert!(e.contains("duck") && e.contains("lego_brick"), "{e}");
}

#[test]
fn a_dynamic_input_needs_a_size() {
    let e = err("dynamic_input.onnx");
    assert!(e.contains("imgsz") && e.contains("input_size"), "{e}");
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

#[test]
fn bad_frames_are_refused() {
    let mut d = load("v5_const.onnx").unwrap();
    let rgb = vec![0u8; 100 * 100 * 3];
    let e = d.detect(&frame(&rgb, 100, 101)).unwrap_err().to_string();
    assert!(e.contains("bad frame") && e.contains("100x101"), "{e}");
    let f = FrameRef {
        format: PixelFormat::Z16,
        ..frame(&rgb, 100, 100)
    };
    let e = d.detect(&f).unwrap_err().to_string();
    assert!(e.contains("Z16"), "{e}");
    let f = FrameRef {
        stride: 10,
        ..frame(&rgb, 100, 100)
    };
    assert!(d.detect(&f).unwrap_err().to_string().contains("stride"));
    // A good frame still works after the bad ones.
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
