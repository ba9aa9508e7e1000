//! The committed detector (models/lego_brick.onnx) on the project's renderer: its confidence
//! follows the viewpoint (high facing the brick, a miss or low behind the obstacle), and
//! `aod collect` writes the data set and heat map that `aod identify` fits.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_drivers::onnx::YoloDetector;
use aod_drivers::recording::{ReplayReader, ReplaySource};
use aod_hw_mocks::render::{Renderer, Resolution, SceneConfig, look_at_brick};
use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::FrameSource;
use aod_stages::yolo::{DetectorConfig, FrameRef, Layout, PixelFormat};
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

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

fn detector() -> YoloDetector {
    let mut c = DetectorConfig::new(root().join("models/lego_brick.onnx"));
    c.runtime = Some(runtime());
    YoloDetector::load(&c).unwrap()
}

fn scene(name: &str) -> SceneConfig {
    SceneConfig::load(&root().join("config/scenes").join(format!("{name}.toml"))).unwrap()
}

/// (detected, confidence, box) at a viewpoint of a scene.
fn look(det: &mut YoloDetector, s: &SceneConfig, e: f64, a: f64) -> (bool, f32, Option<[f32; 4]>) {
    let mut r = Renderer::new(s, Resolution::VGA).unwrap();
    let mut rgb = vec![0u8; 640 * 480 * 3];
    r.render_rgb_into(&mut rgb, &look_at_brick(s, e, a))
        .unwrap();
    let f = FrameRef {
        width: 640,
        height: 480,
        stride: 640 * 3,
        format: PixelFormat::Rgb8,
        rgb: &rgb,
    };
    let out = det.detect(&f).unwrap();
    (out.detected, out.confidence, out.bbox)
}

#[test]
fn the_model_is_an_ultralytics_style_v5_export() {
    let d = detector();
    assert_eq!(d.layout(), Layout::V5);
    assert_eq!(d.names(), ["lego_brick"]);
    assert_eq!(d.input_size(), [256, 256]);
    assert_eq!(d.stride(), Some(8));
    let size = std::fs::metadata(root().join("models/lego_brick.onnx"))
        .unwrap()
        .len();
    assert!(size <= 10 * 1024 * 1024, "{size} bytes");
}

#[test]
fn confidence_follows_the_viewpoint() {
    let mut det = detector();
    for (name, open, behind) in [("s3", 180.0, 0.0), ("s1", 90.0, 270.0), ("s2", 270.0, 90.0)] {
        let s = scene(name);
        // Facing the brick from the open side: detected, confidently, at the image centre.
        let (hit, c, b) = look(&mut det, &s, 36.0, open);
        assert!(hit && c > 0.6, "{name} open side: {c}");
        let b = b.unwrap();
        assert!(
            b[0] < 320.0 && b[2] > 320.0 && b[1] < 240.0 && b[3] > 240.0,
            "{name}: {b:?}"
        );
        // Low behind the obstacle: missed, or far less confident.
        let (hit, c2, _) = look(&mut det, &s, 0.0, behind);
        assert!(
            !hit || c2 < 0.5 * c,
            "{name} behind the obstacle: {hit} {c2}"
        );
    }
}

#[test]
fn collect_then_identify() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s3");
    let rec = dir.path().join("frames");
    let run = |args: &[&str]| {
        let mut child = Command::new(env!("CARGO_BIN_EXE_aod"))
            .args(args)
            .env("ORT_DYLIB_PATH", runtime())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        while child.try_wait().unwrap().is_none() {
            if start.elapsed() > Duration::from_secs(300) {
                child.kill().unwrap();
                panic!("aod {args:?} hung");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let o = child.wait_with_output().unwrap();
        assert!(
            o.status.success(),
            "aod {args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).to_string()
    };
    let scene = root().join("config/scenes/s3.toml");
    let model = root().join("models/lego_brick.onnx");
    let stdout = run(&[
        "collect",
        "--scene",
        scene.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--every",
        "8",
        "--record",
        rec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.contains("26 viewpoints"), "{stdout}");
    let csv = out.join("dataset.csv");
    let png = std::fs::read(out.join("heatmap.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let rows =
        aod_stages::identify::parse_csv(&std::fs::read_to_string(&csv).unwrap(), "d").unwrap();
    assert_eq!(rows.len(), 26);
    assert!(rows.iter().filter(|r| r.detected).count() >= 13, "{rows:?}");
    // The recording plays back through the replay backend to the same detections.
    let mut replay = ReplaySource::open(&rec).unwrap();
    let g = replay.geometry();
    assert_eq!((g.width, g.height), (640, 480));
    let reader = ReplayReader::open(&rec).unwrap();
    assert_eq!(reader.headers().len(), 26);
    let (mut rgb, mut depth) = (vec![0u8; g.rgb_len()], vec![0u8; g.depth_len()]);
    let mut det = detector();
    let h =
        aod_stages::domain::Hemisphere::new(0.375, nalgebra::Vector3::new(0.0, -0.3, 0.0)).unwrap();
    for (row, header) in rows.iter().zip(reader.headers()) {
        replay
            .fill(&TcpPose([0.0; 6]), header.step, &mut rgb, &mut depth)
            .unwrap();
        let f = FrameRef {
            width: 640,
            height: 480,
            stride: 640 * 3,
            format: PixelFormat::Rgb8,
            rgb: &rgb,
        };
        let r = det.detect(&f).unwrap();
        assert_eq!(r.detected, row.detected);
        assert!((f64::from(r.confidence) - row.confidence).abs() < 1e-5);
        let cell = h.nearest_cell(
            &aod_stages::pose::tcp_to_isometry(&TcpPose(header.pose))
                .translation
                .vector,
        );
        assert!(cell.same_viewpoint(
            aod_stages::domain::Cell::new(row.row.into(), row.col.into()).unwrap()
        ));
    }
    let toml = dir.path().join("s3-identified.toml");
    let stdout = run(&[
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
