//! `aod bench --detector MODEL`: the detector alone, as the detect stage runs it: a rendered
//! 1280x720 frame letterboxed straight into the input tensor, inference on one intra-op
//! thread, decode + NMS; each phase timed per frame by the detector itself (the split
//! `aod collect` and the detect stage's heartbeats report) and set against ONNX Runtime's
//! own time for the same model, thread count and input, a bare `Session::run`, interleaved
//! frame by frame so both see the same machine.

use anyhow::Context;
use aod_hw_mocks::render::{Resolution, SceneConfig, SyntheticCamera};
use aod_stages::domain::Hemisphere;
use aod_stages::pose::tcp_pose;
use aod_stages::stage::capture::CaptureStage;
use aod_stages::yolo::{DetectorConfig, FrameRef, PixelFormat};
use hdrhistogram::Histogram;
use nalgebra::Vector3;
use serde::Serialize;
use std::path::Path;
use std::time::Duration;

/// An RGB8 frame of the rendered S1 scene, the brick in view.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// RGB8 rows, no padding.
    pub rgb: Vec<u8>,
}

impl Frame {
    /// The S1 scene (`config/scenes/s1.toml` beside `config`) from its first viewpoint.
    pub fn rendered(config: &Path, width: u32, height: u32) -> anyhow::Result<Frame> {
        let path = config
            .parent()
            .unwrap_or(Path::new("."))
            .join("scenes/s1.toml");
        let scene = SceneConfig::load(&path).with_context(|| format!("{}", path.display()))?;
        let hemisphere = Hemisphere::new(scene.radius, Vector3::from(scene.brick.position))
            .context("scene radius")?;
        let camera = SyntheticCamera::new(&scene, Resolution { width, height })?;
        let hand_eye = camera.mount();
        let mut capture = CaptureStage::new(Box::new(camera));
        let geometry = capture.geometry();
        let cell = hemisphere
            .distinct_cells()
            .next()
            .context("the scene's grid has no viewpoint")?;
        let pose = aod_stages::pose::camera_pose(&hemisphere, cell, &Vector3::z())
            .with_context(|| format!("pose of {cell}"))?;
        let mut buf = vec![0u8; geometry.len()];
        capture.capture(0, &tcp_pose(&pose, &hand_eye), &mut buf)?;
        buf.truncate(geometry.rgb_len());
        Ok(Frame {
            width,
            height,
            rgb: buf,
        })
    }

    /// The frame as the detector takes it.
    pub fn view(&self) -> FrameRef<'_> {
        FrameRef {
            width: self.width,
            height: self.height,
            stride: self.width as usize * 3,
            format: PixelFormat::Rgb8,
            rgb: &self.rgb,
        }
    }
}

/// One phase's distribution, milliseconds.
#[derive(Debug, Clone, Serialize)]
pub struct Phase {
    /// `pre`, `infer`, `post`, `pre+post`, `session.run`.
    pub phase: String,
    /// Mean.
    pub mean_ms: f64,
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Largest.
    pub max_ms: f64,
}

/// The detector bench's report (`--json`).
#[derive(Debug, Clone, Serialize)]
pub struct DetectorReport {
    /// The model.
    pub model: String,
    /// The model's input size, `[h, w]`.
    pub input_hw: [u32; 2],
    /// The frame, `[w, h]`.
    pub frame: [u32; 2],
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
    /// Frames measured (after the warm-up).
    pub frames: u64,
    /// 1-minute load average before the run.
    pub loadavg_before: f64,
    /// Per phase.
    pub phases: Vec<Phase>,
}

fn phase(name: &str, h: &Histogram<u64>) -> Phase {
    let ms = |ns: u64| ns as f64 / 1e6;
    Phase {
        phase: name.into(),
        mean_ms: h.mean() / 1e6,
        p50_ms: ms(h.value_at_quantile(0.5)),
        p99_ms: ms(h.value_at_quantile(0.99)),
        max_ms: ms(h.max()),
    }
}

fn ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX).max(1)
}

/// Runs the detector bench and prints its table.
pub fn run(model: &Path, args: &super::Args) -> anyhow::Result<u8> {
    anyhow::ensure!(args.frames > 0, "--frames must be at least 1");
    let loadavg_before = aod_pipeline::bench::loadavg();
    let frame = Frame::rendered(&args.config, 1280, 720)?;
    let mut config = DetectorConfig::new(model);
    config.threads = 1;
    if let Some(size) = &args.detector_input {
        let (w, h) = super::parse_size(size).context("--detector-input")?;
        config.input_size = Some([h, w]);
    }
    let mut det = crate::hardware::load_detector(&config)
        .with_context(|| format!("loading {}", model.display()))?;
    let new_hist = || Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3);
    let names = ["pre", "infer", "post", "pre+post", "session.run"];
    let mut hists = names
        .iter()
        .map(|_| new_hist())
        .collect::<Result<Vec<_>, _>>()
        .context("histograms")?;
    for i in 0..args.warmup + args.frames {
        let r = det.detect(&frame.view())?;
        let bare = det.time_session_run()?;
        if i < args.warmup {
            continue;
        }
        let t = r.timings;
        for (h, v) in hists
            .iter_mut()
            .zip([t.pre, t.infer, t.post, t.pre + t.post, bare])
        {
            h.saturating_record(ns(v));
        }
    }
    let report = DetectorReport {
        model: model.display().to_string(),
        input_hw: det.input_size(),
        frame: [frame.width, frame.height],
        threads: 1,
        frames: args.frames,
        loadavg_before,
        phases: names.iter().zip(&hists).map(|(n, h)| phase(n, h)).collect(),
    };
    super::publish(&report, &markdown(&report), args)?;
    Ok(0)
}

/// The report as a Markdown table.
pub fn markdown(r: &DetectorReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Detector `{}`: {}x{} frame -> {}x{} input, {} intra-op thread, {} frames (load \
         average {:.2} before the run).\n",
        r.model,
        r.frame[0],
        r.frame[1],
        r.input_hw[1],
        r.input_hw[0],
        r.threads,
        r.frames,
        r.loadavg_before
    );
    let _ = writeln!(
        s,
        "| phase | mean ms | p50 ms | p99 ms | max ms |\n|---|---|---|---|---|"
    );
    for p in &r.phases {
        let _ = writeln!(
            s,
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} |",
            p.phase, p.mean_ms, p.p50_ms, p.p99_ms, p.max_ms
        );
    }
    s
}
