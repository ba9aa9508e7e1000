//! Detector figures: letterbox, decode + NMS, and the whole YOLO detection (pre / infer /
//! post) of a 640×480 frame with the committed model, on one ONNX Runtime thread.
//!
//! `ORT_DYLIB_PATH=$PWD/.cache/onnxruntime/libonnxruntime.so cargo bench -p aod-drivers --bench detect`

use aod_drivers::onnx::YoloDetector;
use aod_stages::yolo::decode::{Layout, decode, nms};
use aod_stages::yolo::{DetectorConfig, FrameRef, Letterbox, PixelFormat};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

fn frame() -> Vec<u8> {
    // A textured frame with a red square, so the detector has something to look at.
    let (w, h) = (640usize, 480usize);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            let v = (((x / 40) + (y / 40)) % 2 * 40 + 120) as u8;
            rgb[i..i + 3].copy_from_slice(&[v, v, v]);
            if (300..340).contains(&x) && (220..260).contains(&y) {
                rgb[i..i + 3].copy_from_slice(&[200, 30, 10]);
            }
        }
    }
    rgb
}

fn bench(c: &mut Criterion) {
    let rgb = frame();
    let lb = Letterbox::new(640, 480, 256, 256);
    let mut tensor = vec![0f32; 3 * 256 * 256];
    c.bench_function("letterbox_640x480_to_256", |b| {
        b.iter(|| lb.apply_chw(black_box(&rgb), 640 * 3, false, &mut tensor))
    });
    // A YOLOv5 tensor of 1024 boxes, one class, 30 above threshold.
    let mut out = vec![0f32; 1024 * 6];
    for (i, r) in out.chunks_exact_mut(6).enumerate() {
        let s = if i % 34 == 0 { 0.9 } else { 0.01 };
        r.copy_from_slice(&[
            (i % 32) as f32 * 8.0,
            (i / 32) as f32 * 8.0,
            16.0,
            16.0,
            s,
            0.99,
        ]);
    }
    c.bench_function("decode_nms_1024x6", |b| {
        b.iter(|| {
            nms(
                decode(Layout::V5, black_box(&out), 1024, 1, 0.25),
                0.45,
                300,
            )
        })
    });

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut config = DetectorConfig::new(root.join("models/lego_brick.onnx"));
    let cache = root.join(".cache/onnxruntime/libonnxruntime.so");
    config.runtime = Some(std::env::var_os("ORT_DYLIB_PATH").map_or(cache, Into::into));
    let mut det = match YoloDetector::load(&config) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("yolo benchmark skipped: {e}");
            return;
        }
    };
    let f = FrameRef {
        width: 640,
        height: 480,
        stride: 640 * 3,
        format: PixelFormat::Rgb8,
        rgb: &rgb,
    };
    c.bench_function("yolo_detect_640x480", |b| {
        b.iter(|| det.detect(black_box(&f)).map(|r| r.confidence))
    });
    // The phase breakdown the detector reports: only under `cargo bench` (not when a test
    // runner lists or smoke-runs the benchmarks).
    let args: Vec<String> = std::env::args().collect();
    if !args.iter().any(|a| a == "--bench") || args.iter().any(|a| a == "--list") {
        return;
    }
    let n = 200u32;
    let mut t = [Duration::ZERO; 3];
    for _ in 0..n {
        if let Ok(r) = det.detect(&f) {
            t[0] += r.timings.pre;
            t[1] += r.timings.infer;
            t[2] += r.timings.post;
        }
    }
    let [h, w] = det.input_size();
    println!(
        "yolo {w}x{h} input, mean of {n}: pre {:.3} ms, infer {:.3} ms, post {:.3} ms",
        t[0].as_secs_f64() * 1e3 / f64::from(n),
        t[1].as_secs_f64() * 1e3 / f64::from(n),
        t[2].as_secs_f64() * 1e3 / f64::from(n)
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
