//! `aod eval` on a small held-out set made here (made-up scenes, off-grid poses: nothing the
//! loop's scenarios use): the shipped model's precision, recall and mAP@0.5 stay within the
//! bounds its documented figures promise, and the report names the model by its sha256.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support::{self, root};
use aod_hw_mocks::render::Resolution;
use aod_hw_mocks::render::dataset::{Samples, Split, write_yolo};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// `aod eval --json` on `model` over `data`, under the shared watchdog.
fn eval(model: &Path, data: &Path) -> serde_json::Value {
    let child = Command::new(env!("CARGO_BIN_EXE_aod"))
        .args(["eval", "--json", "--model"])
        .arg(model)
        .arg("--data")
        .arg(data)
        .env("ORT_DYLIB_PATH", support::onnx_runtime())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = support::wait_with_watchdog(child, Duration::from_secs(300));
    assert!(
        o.status.success(),
        "aod eval: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// 80 held-out frames (seed 4242, not the documented set's seed).
fn held_out(dir: &Path) {
    let mut s = Samples::new(Split::HeldOut, Vec::new(), 4242, Resolution::VGA).unwrap();
    let labelled = write_yolo(dir, &mut s, 80).unwrap();
    assert!(labelled >= 40, "{labelled}");
}

#[test]
fn the_shipped_model_meets_its_bounds_on_a_held_out_set() {
    let dir = tempfile::tempdir().unwrap();
    held_out(dir.path());
    let model = root().join("models/lego_brick.onnx");
    let r = eval(&model, dir.path());
    let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    assert_eq!(r["images"], 80, "{r}");
    assert_eq!(r["layout"], "V5", "{r}");
    assert!(f("precision") >= 0.80, "{r}");
    assert!(f("recall") >= 0.75, "{r}");
    assert!(f("ap50") >= 0.75, "{r}");
}

#[test]
fn the_report_names_the_model_by_its_sha256() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Samples::new(Split::HeldOut, Vec::new(), 1, Resolution::VGA).unwrap();
    write_yolo(dir.path(), &mut s, 2).unwrap();
    let model = root().join("models/lego_brick.onnx");
    let r = eval(&model, dir.path());
    let want = std::fs::read_to_string(root().join("models/lego_brick.sha256")).unwrap();
    assert_eq!(
        r["sha256"].as_str().unwrap(),
        want.split_whitespace().next().unwrap(),
        "{r}"
    );
}

#[test]
fn a_genuine_ultralytics_export_is_evaluated_on_the_same_path() {
    let dir = tempfile::tempdir().unwrap();
    held_out(dir.path());
    let model = root().join("tests/fixtures/ultralytics/yolo26t_brick.onnx");
    let r = eval(&model, dir.path());
    assert_eq!(r["layout"], "V8", "{r}");
    // The family's NMS default, not the YOLOv5 one.
    assert!((r["nms_iou"].as_f64().unwrap() - 0.7).abs() < 1e-6, "{r}");
    // A briefly trained fixture: it finds some bricks, that is all it promises.
    assert!(r["recall"].as_f64().unwrap() >= 0.25, "{r}");
}
