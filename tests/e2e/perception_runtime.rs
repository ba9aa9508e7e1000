//! A file that is not an ONNX Runtime library gives a load error, not a panic. Its own test
//! binary: ONNX Runtime is loaded once per process, so no other test may load it first.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_drivers::onnx::YoloDetector;
use aod_stages::yolo::{DetectError, DetectorConfig};

#[test]
fn a_file_that_is_not_the_runtime_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("libonnxruntime.so");
    std::fs::write(&fake, b"not a shared library").unwrap();
    let mut c = DetectorConfig::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/test/v5_const.onnx"
    ));
    c.runtime = Some(fake.clone());
    let e = YoloDetector::load(&c).unwrap_err();
    assert!(matches!(e, DetectError::RuntimeLoad { .. }), "{e}");
    assert!(e.to_string().contains("libonnxruntime.so"), "{e}");
}
