//! `aod eval` on a small held-out set made here (made-up scenes, off-grid poses: nothing the
//! loop's scenarios use): the shipped model's precision, recall and mAP@0.5 stay within the
//! bounds its documented figures promise, and the report names the model by its sha256.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_hw_mocks::render::Resolution;
use aod_hw_mocks::render::dataset::{Samples, Split, write_yolo};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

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

/// `aod eval --json` on `model` over `data`, with a watchdog.
fn eval(model: &Path, data: &Path) -> serde_json::Value {
    let mut child = Command::new(env!("CARGO_BIN_EXE_aod"))
        .args(["eval", "--json", "--model"])
        .arg(model)
        .arg("--data")
        .arg(data)
        .env("ORT_DYLIB_PATH", runtime())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(300) {
            child.kill().unwrap();
            panic!("aod eval hung");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = child.wait_with_output().unwrap();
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
