//! `aod collect`: the paper's data procedure on a rendered scene. Every distinct grid
//! viewpoint is captured by the capture stage over the synthetic camera and run through the
//! YOLO detector, in-process (the same stage, camera and detector code as `aod run`);
//! the result is a CSV (position, cell, detected, confidence) for `aod identify` and a heat
//! map PNG of the confidences over the hemisphere. With `--record FILE.mcap` every frame and
//! its detection also go into an MCAP recording with the channels of `aod run --record`
//! (docs/recording.md), which `[capture] backend = "mcap"` plays back.

use anyhow::{Context, bail};
use aod_drivers::onnx::YoloDetector;
use aod_hw_mocks::render::{Resolution, SceneConfig, SyntheticCamera};
use aod_stages::domain::{AZIMUTH_COLUMNS, Cell, ELEVATION_ROWS, Hemisphere};
use aod_stages::identify::{CSV_HEADER, Row};
use aod_stages::pose::tcp_pose;
use aod_stages::stage::capture::CaptureStage;
use aod_stages::yolo::{DetectorConfig, FrameRef, PixelFormat, TargetClass};
use nalgebra::Vector3;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Arguments of `aod collect`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The scene to render (config/scenes/*.toml).
    #[arg(long, default_value = "config/scenes/s3.toml")]
    pub scene: PathBuf,
    /// The detector.
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// Frame size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480")]
    pub resolution: String,
    /// Visit only every Nth distinct viewpoint (1 = all 201; for quick checks).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub every: u32,
    /// Also record every frame and its detection into this MCAP file (the channels of
    /// `aod run --record`; see docs/recording.md).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Output directory: dataset.csv and heatmap.png go there.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Also count the viewpoints whose confidence reaches this (a scenario's `threshold`).
    #[arg(long)]
    pub threshold: Option<f64>,
}

/// The detector flags of `aod collect` and `aod eval`.
#[derive(Debug, clap::Args)]
pub struct DetectorArgs {
    /// The detector (an Ultralytics ONNX export: YOLOv5, YOLOv8/11, YOLOv10/26 end-to-end).
    #[arg(long, default_value = "models/lego_2x4.onnx")]
    pub model: PathBuf,
    /// The ONNX Runtime library (default: $ORT_DYLIB_PATH).
    #[arg(long)]
    pub runtime: Option<PathBuf>,
    /// Target class: a name in the model's metadata, or a class index.
    #[arg(long, default_value = "lego_2x4")]
    pub class: TargetClass,
    /// Confidence threshold (`aod eval`: of precision and recall; mAP uses every detection).
    #[arg(long, default_value_t = 0.25)]
    pub conf: f32,
}

impl DetectorArgs {
    /// The detector these flags name, keeping detections from `conf_threshold`, and its
    /// configuration.
    pub fn load(&self, conf_threshold: f32) -> anyhow::Result<(YoloDetector, DetectorConfig)> {
        let mut config = DetectorConfig::new(&self.model);
        config.runtime = self.runtime.clone();
        config.target_class = self.class.clone();
        config.conf_threshold = conf_threshold;
        let detector = crate::hardware::load_detector(&config)
            .with_context(|| format!("loading the detector {}", self.model.display()))?;
        Ok((detector, config))
    }
}

/// What `aod collect` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scene name.
    pub scene: String,
    /// Viewpoints visited.
    pub viewpoints: usize,
    /// Viewpoints where the brick was detected.
    pub detected: usize,
    /// Mean confidence over the detections.
    pub mean_confidence: f64,
    /// Best viewpoint `(elevation°, azimuth°)` and its confidence.
    pub best: (f64, f64, f64),
    /// Median confidence over every viewpoint, a miss counting as 0: how well the detector
    /// sees the target from a typical viewpoint.
    pub median_confidence: f64,
    /// The best confidence less the median: how much the view matters.
    pub best_minus_median: f64,
    /// The confidence the best tenth of the viewpoints reach (the ⌈n/10⌉-th highest): the
    /// shipped scenarios' threshold rule.
    pub top_tenth_confidence: f64,
    /// `--threshold`, and how many viewpoints reach it (their share of the viewpoints).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub threshold: Option<Reaching>,
    /// Mean render time per frame, ms.
    pub render_ms: f64,
    /// Mean detector pre-processing time, ms.
    pub pre_ms: f64,
    /// Mean inference time, ms.
    pub infer_ms: f64,
    /// Mean post-processing time, ms.
    pub post_ms: f64,
    /// The CSV written.
    pub csv: PathBuf,
    /// The heat map written.
    pub heatmap: PathBuf,
}

/// How many viewpoints reach a threshold.
#[derive(Debug, Clone, Serialize)]
pub struct Reaching {
    /// The threshold.
    pub threshold: f64,
    /// Viewpoints whose detection's confidence is at or above it.
    pub viewpoints: usize,
    /// Their share of the viewpoints visited.
    pub fraction: f64,
}

/// The median, the ⌈n/10⌉-th highest and, for `threshold`, the count at or above it of the
/// viewpoints' confidences (a miss counts as 0).
fn landscape(rows: &[Row], threshold: Option<f64>) -> (f64, f64, Option<Reaching>) {
    let mut c: Vec<f64> = rows
        .iter()
        .map(|r| if r.detected { r.confidence } else { 0.0 })
        .collect();
    c.sort_by(|a, b| b.total_cmp(a));
    let n = c.len();
    let median = if n == 0 {
        0.0
    } else {
        aod_stages::stats::median(&c)
    };
    let top = c
        .get(n.div_ceil(10).saturating_sub(1))
        .copied()
        .unwrap_or(0.0);
    let reaching = threshold.map(|t| {
        let k = c.iter().filter(|&&x| x >= t).count();
        Reaching {
            threshold: t,
            viewpoints: k,
            fraction: k as f64 / n.max(1) as f64,
        }
    });
    (median, top, reaching)
}

/// Parses `WIDTHxHEIGHT`.
pub fn parse_resolution(text: &str) -> anyhow::Result<Resolution> {
    let (w, h) = text
        .split_once(['x', 'X'])
        .with_context(|| format!("resolution `{text}` is not WIDTHxHEIGHT"))?;
    Ok(Resolution {
        width: w
            .trim()
            .parse()
            .with_context(|| format!("width in `{text}`"))?,
        height: h
            .trim()
            .parse()
            .with_context(|| format!("height in `{text}`"))?,
    })
}

/// Visits every distinct viewpoint of `scene` (every `every`-th of them) the way the loop
/// does: the TCP pose that puts the camera (mounted as the scene says) at the viewpoint goes to the capture stage over the
/// synthetic camera, the frame to the detector. With `record`, every frame and its detection
/// are also written to an MCAP recording. Returns the rows in grid order and the render/pre/infer/post times.
pub fn collect(
    scene: &SceneConfig,
    resolution: Resolution,
    detector: &mut YoloDetector,
    every: usize,
    record: Option<&Path>,
) -> anyhow::Result<(Vec<Row>, [Duration; 4])> {
    let centre = Vector3::from(scene.brick.position);
    let hemisphere = Hemisphere::new(scene.radius, centre).context("scene radius")?;
    let camera = SyntheticCamera::new(scene, resolution)?;
    // The camera is calibrated as the scene mounts it: its viewpoints are where it goes.
    let hand_eye = camera.mount();
    let mut capture = CaptureStage::new(Box::new(camera));
    let geometry = capture.geometry();
    let mut recorder = match record {
        Some(path) => Some(crate::record::Writer::new(
            path,
            &[("tool", "aod collect"), ("scene", scene.name.as_str())],
        )?),
        None => None,
    };
    let mut buf = vec![0u8; geometry.len()];
    let mut times = [Duration::ZERO; 4];
    let mut rows = Vec::new();
    for (step, cell) in hemisphere
        .distinct_cells()
        .step_by(every.max(1))
        .enumerate()
    {
        let camera_pose = aod_stages::pose::camera_pose(&hemisphere, cell, &Vector3::z())
            .with_context(|| format!("pose of {cell}"))?;
        let tcp = tcp_pose(&camera_pose, &hand_eye);
        let t = Instant::now();
        let captured_ns = aod_pipeline::msg::now_ns();
        let frame = capture.capture(step as u64, &tcp, &mut buf)?;
        times[0] += t.elapsed();
        let rgb = &buf[..geometry.rgb_len()];
        let r = detector.detect(&FrameRef {
            width: geometry.width,
            height: geometry.height,
            stride: geometry.rgb_stride(),
            format: PixelFormat::Rgb8,
            rgb,
        })?;
        times[1] += r.timings.pre;
        times[2] += r.timings.infer;
        times[3] += r.timings.post;
        tracing::debug!(%cell, detected = r.detected, confidence = r.confidence, "viewpoint");
        if let Some(w) = recorder.as_mut() {
            let ns = (captured_ns, aod_pipeline::msg::now_ns());
            record_viewpoint(w, step as u64, ns, &frame, &buf, (cell, &hemisphere), &r)?;
        }
        rows.push(Row::at(
            &scene.name,
            &hemisphere,
            cell,
            r.detected,
            f64::from(r.confidence),
            f64::from(r.max_score),
        ));
    }
    if let Some(w) = recorder {
        let stats = w.finish()?;
        tracing::info!("{}", stats.render());
    }
    Ok((rows, times))
}

/// Writes one viewpoint into the recording: the frame as the capture stage publishes it
/// (sequence number `step + 1`, as in the loop) and the detection as the detect stage does;
/// `(captured_ns, detected_ns)`: when the capture started and the detection was made.
fn record_viewpoint(
    w: &mut crate::record::Writer,
    step: u64,
    (captured_ns, detected_ns): (u64, u64),
    frame: &aod_stages::stage::capture::CapturedFrame,
    payload: &[u8],
    (cell, hemisphere): (Cell, &Hemisphere),
    r: &aod_stages::yolo::DetectionResult,
) -> anyhow::Result<()> {
    use aod_pipeline::msg::{DetectionMsg, FrameHeader, Header, StageId};
    let seq = aod_stages::stage::seq_of(step);
    let mut header = Header::next(None, StageId::Capture, seq, step);
    header.capture_ns = captured_ns;
    let fh = FrameHeader::rgb8_z16(header, &frame.geometry, frame.pose.0);
    w.frame(captured_ns, &fh, payload)?;
    let position = hemisphere.relative_position(cell);
    let mut dh = Header::next(Some(&header), StageId::Detect, seq, step);
    dh.capture_ns = captured_ns;
    let d = DetectionMsg {
        header: dh,
        frame_seq: seq,
        pose: frame.pose.0,
        position: [position.x, position.y, position.z],
        row: cell.row,
        col: cell.col,
        detected: u8::from(r.detected),
        confidence: f64::from(r.confidence),
        bbox: r.bbox.unwrap_or_default(),
        infer_ns: r.timings.infer.as_nanos() as u64,
        ..DetectionMsg::default()
    };
    w.detection(detected_ns, &d)?;
    Ok(())
}

/// Writes the data set CSV.
pub fn write_csv(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let mut text = format!("{CSV_HEADER}\n");
    for r in rows {
        text.push_str(&r.to_csv());
        text.push('\n');
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn colour(v: f64) -> plotters::style::RGBColor {
    // A perceptual-ish dark-blue → teal → yellow ramp.
    let stops = [
        (0.0, (68.0, 1.0, 84.0)),
        (0.25, (59.0, 82.0, 139.0)),
        (0.5, (33.0, 145.0, 140.0)),
        (0.75, (94.0, 201.0, 98.0)),
        (1.0, (253.0, 231.0, 37.0)),
    ];
    let v = v.clamp(0.0, 1.0);
    let mut c = stops[4].1;
    for w in stops.windows(2) {
        if v <= w[1].0 {
            let t = (v - w[0].0) / (w[1].0 - w[0].0);
            let (a, b) = (w[0].1, w[1].1);
            c = (
                a.0 + (b.0 - a.0) * t,
                a.1 + (b.1 - a.1) * t,
                a.2 + (b.2 - a.2) * t,
            );
            break;
        }
    }
    plotters::style::RGBColor(c.0 as u8, c.1 as u8, c.2 as u8)
}

/// Draws the confidence heat map: azimuth across, elevation up, one square per cell (the
/// pole row repeats the pole's value), misses as grey with a cross; a colour bar on the right.
/// No text, so no font is needed.
pub fn write_heatmap(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let cell = 32u32;
    let (gw, gh) = (AZIMUTH_COLUMNS as u32 * cell, ELEVATION_ROWS as u32 * cell);
    let (w, h) = (gw + 90, gh + 40);
    let mut value = vec![None; ELEVATION_ROWS * AZIMUTH_COLUMNS];
    for r in rows {
        if let Some(c) = Cell::new(usize::from(r.row), usize::from(r.col)) {
            value[c.index()] = Some((r.detected, r.confidence));
        }
    }
    let pole = ELEVATION_ROWS - 1;
    let pole_value = value[pole * AZIMUTH_COLUMNS];
    {
        let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        for row in 0..ELEVATION_ROWS {
            for col in 0..AZIMUTH_COLUMNS {
                let v = if row == pole {
                    pole_value
                } else {
                    value[row * AZIMUTH_COLUMNS + col]
                };
                let x0 = 20 + col as i32 * cell as i32;
                let y0 = 20 + (ELEVATION_ROWS - 1 - row) as i32 * cell as i32;
                let rect = [(x0, y0), (x0 + cell as i32 - 1, y0 + cell as i32 - 1)];
                match v {
                    Some((true, c)) => {
                        root.draw(&Rectangle::new(rect, colour(c).filled()))
                            .map_err(|e| anyhow::anyhow!("{e}"))?;
                    }
                    Some((false, _)) => {
                        root.draw(&Rectangle::new(rect, RGBColor(200, 200, 200).filled()))
                            .map_err(|e| anyhow::anyhow!("{e}"))?;
                        let (x1, y1) = (x0 + cell as i32 - 1, y0 + cell as i32 - 1);
                        root.draw(&PathElement::new(vec![(x0, y0), (x1, y1)], RED))
                            .map_err(|e| anyhow::anyhow!("{e}"))?;
                    }
                    None => {}
                }
            }
        }
        for i in 0..gh {
            let v = 1.0 - f64::from(i) / f64::from(gh - 1);
            let y = 20 + i as i32;
            root.draw(&Rectangle::new(
                [(gw as i32 + 40, y), (gw as i32 + 60, y)],
                colour(v).filled(),
            ))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(())
}

/// Runs `aod collect`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let scene = SceneConfig::load(&args.scene)?;
    let resolution = parse_resolution(&args.resolution)?;
    let (mut detector, _) = args.detector.load(args.detector.conf)?;
    let (rows, times) = collect(
        &scene,
        resolution,
        &mut detector,
        args.every as usize,
        args.record.as_deref(),
    )?;
    if let Some(path) = &args.record {
        tracing::info!("recorded the frames into {}", path.display());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let csv = args.out.join("dataset.csv");
    let heatmap = args.out.join("heatmap.png");
    write_csv(&csv, &rows)?;
    write_heatmap(&heatmap, &rows).with_context(|| format!("writing {}", heatmap.display()))?;
    let n = rows.len();
    if n == 0 {
        bail!("no viewpoints");
    }
    let detected: Vec<&Row> = rows.iter().filter(|r| r.detected).collect();
    let best = rows
        .iter()
        .max_by(|a, b| a.confidence.total_cmp(&b.confidence))
        .map_or((0.0, 0.0, 0.0), |r| {
            (r.elevation_deg, r.azimuth_deg, r.confidence)
        });
    let ms = |d: Duration| d.as_secs_f64() * 1e3 / n as f64;
    let (median, top, reaching) = landscape(&rows, args.threshold);
    let summary = Summary {
        scene: scene.name.clone(),
        viewpoints: n,
        detected: detected.len(),
        mean_confidence: if detected.is_empty() {
            0.0
        } else {
            detected.iter().map(|r| r.confidence).sum::<f64>() / detected.len() as f64
        },
        best,
        median_confidence: median,
        best_minus_median: best.2 - median,
        top_tenth_confidence: top,
        threshold: reaching,
        render_ms: ms(times[0]),
        pre_ms: ms(times[1]),
        infer_ms: ms(times[2]),
        post_ms: ms(times[3]),
        csv,
        heatmap,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "scene {}: {} viewpoints, brick detected at {} (mean confidence {:.3})",
            summary.scene, summary.viewpoints, summary.detected, summary.mean_confidence
        );
        println!(
            "best viewpoint: e {:.0}°, a {:.0}°, confidence {:.3}; median {:.3} (best - median {:.3}); the best tenth reach {:.3}",
            best.0,
            best.1,
            best.2,
            median,
            best.2 - median,
            top
        );
        if let Some(r) = &summary.threshold {
            println!(
                "{} of {} viewpoints ({:.1} %) reach the threshold {}",
                r.viewpoints,
                n,
                100.0 * r.fraction,
                r.threshold
            );
        }
        println!(
            "per frame: render {:.2} ms, detect pre {:.2} ms, infer {:.2} ms, post {:.3} ms",
            summary.render_ms, summary.pre_ms, summary.infer_ms, summary.post_ms
        );
        println!(
            "wrote {} and {}",
            summary.csv.display(),
            summary.heatmap.display()
        );
    }
    Ok(0)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_landscape_counts_a_miss_as_zero() {
        let h = Hemisphere::new(1.0, Vector3::zeros()).unwrap();
        // 20 viewpoints: confidences 0.05, 0.10, ..., 0.95 detected, then one miss.
        let mut rows: Vec<Row> = h
            .distinct_cells()
            .take(19)
            .enumerate()
            .map(|(i, c)| Row::at("t", &h, c, true, 0.05 * (i + 1) as f64, 0.0))
            .collect();
        let miss = h.distinct_cells().nth(19).unwrap();
        rows.push(Row::at("t", &h, miss, false, 0.9, 0.9));
        let (median, top, reaching) = landscape(&rows, Some(0.9));
        // Sorted: 0.95 ... 0.05, 0 (the miss): the median of 20 is between the 10th and
        // 11th (0.50 and 0.45), the best tenth are the top 2 (0.95, 0.90).
        assert!((median - 0.475).abs() < 1e-9, "{median}");
        assert!((top - 0.90).abs() < 1e-9, "{top}");
        let r = reaching.unwrap();
        assert_eq!(r.viewpoints, 2);
        assert!((r.fraction - 0.1).abs() < 1e-12);
    }
}
