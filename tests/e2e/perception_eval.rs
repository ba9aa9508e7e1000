//! `aod eval` on a small held-out set made here (made-up scenes, off-grid poses: nothing the
//! loop's scenarios use): the shipped model's precision, recall and mAP@0.5 stay within the
//! bounds its documented figures promise, and the report names the model by its sha256.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support::{self, root};
use aod_hw_mocks::render::Resolution;
use aod_hw_mocks::render::dataset::{Samples, Split, write_yolo};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// `aod eval --json` on `model` over `data`, under the shared watchdog.
fn eval(model: &Path, data: &Path) -> serde_json::Value {
    let o = support::run_ok(
        Command::new(support::AOD)
            .args(["eval", "--json", "--class", "lego_brick", "--model"])
            .arg(model)
            .arg("--data")
            .arg(data)
            .env("ORT_DYLIB_PATH", support::onnx_runtime()),
        Duration::from_secs(300),
        "aod eval",
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// [`eval`] of the repository's `model` on 80 held-out frames made for it (seed 4242, not the
/// documented set's seed).
fn eval_held_out(model: &str) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Samples::new(Split::HeldOut, Vec::new(), 4242, Resolution::VGA).unwrap();
    let labelled = write_yolo(dir.path(), &mut s, 80).unwrap();
    assert!(labelled >= 40, "{labelled}");
    eval(&root().join(model), dir.path())
}

#[test]
fn the_shipped_model_meets_its_bounds_on_a_held_out_set() {
    let r = eval_held_out("models/lego_brick.onnx");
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
    let r = eval_held_out("tests/fixtures/ultralytics/yolo26t_brick.onnx");
    assert_eq!(r["layout"], "V8", "{r}");
    // The family's NMS default, not the YOLOv5 one.
    assert!((r["nms_iou"].as_f64().unwrap() - 0.7).abs() < 1e-6, "{r}");
    // A briefly trained fixture: it finds some bricks, that is all it promises.
    assert!(r["recall"].as_f64().unwrap() >= 0.25, "{r}");
}
