//! `aod eval`: a model's precision, recall and mAP@0.5 on a labelled set, through the same
//! Rust path `aod run` detects with (`YoloDetector`: letterbox, ONNX Runtime, decode, NMS).
//!
//! The set is in the Ultralytics layout: `images/*.png`, `labels/<stem>.txt` with one
//! `class cx cy w h` line per box (normalised to the image), and optionally `data.yaml`
//! whose `names` maps label classes to names. `render_dataset --yolo --held-out` writes one
//! from scenes and poses the loop never uses.

use anyhow::{Context, bail};
use aod_drivers::onnx::YoloDetector;
use aod_stages::yolo::metrics::{Evaluation, Metrics};
use aod_stages::yolo::{FrameRef, Layout, PixelFormat, parse_names};
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Arguments of `aod eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model and the target.
    #[command(flatten)]
    pub detector: super::collect::DetectorArgs,
    /// The labelled set: images/*.png, labels/*.txt, optional data.yaml.
    #[arg(long)]
    pub data: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// What `aod eval` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The model file.
    pub model: PathBuf,
    /// Its sha256, hex.
    pub sha256: String,
    /// The labelled set.
    pub data: PathBuf,
    /// Images evaluated.
    pub images: usize,
    /// The target class's name in the model.
    pub class: String,
    /// The detector's recognised output layout.
    pub layout: String,
    /// The confidence threshold of precision and recall.
    pub conf: f32,
    /// The NMS IoU threshold the detector used (none for an end-to-end model, whose
    /// output comes suppressed).
    pub nms_iou: Option<f32>,
    /// The figures.
    #[serde(flatten)]
    pub metrics: Metrics,
}

/// The hex sha256 of a file.
pub fn sha256_file(path: &Path) -> anyhow::Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// Decodes a PNG into RGB8 (RGBA and grey are converted), with its size.
pub fn read_png(path: &Path) -> anyhow::Result<(Vec<u8>, u32, u32)> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder
        .read_info()
        .with_context(|| format!("{}: not a PNG", path.display()))?;
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .with_context(|| format!("{}: cannot decode", path.display()))?;
    let (w, h) = (info.width, info.height);
    let px = w as usize * h as usize;
    let rgb = match info.color_type {
        png::ColorType::Rgb => buf[..px * 3].to_vec(),
        png::ColorType::Rgba => buf[..px * 4]
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        png::ColorType::Grayscale => buf[..px].iter().flat_map(|g| [*g; 3]).collect(),
        png::ColorType::GrayscaleAlpha => buf[..px * 2]
            .chunks_exact(2)
            .flat_map(|p| [p[0]; 3])
            .collect(),
        other => bail!("{}: unsupported PNG colour type {other:?}", path.display()),
    };
    Ok((rgb, w, h))
}

/// Parses a label file: `class cx cy w h` per line, normalised, into `(class, [x0, y0, x1,
/// y1])` in pixels of a `w × h` image. Blank lines are skipped.
pub fn parse_labels(text: &str, w: u32, h: u32) -> Result<Vec<(usize, [f32; 4])>, String> {
    let (w, h) = (w as f32, h as f32);
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        let [c, cx, cy, bw, bh] = f.as_slice() else {
            return Err(format!(
                "line {}: need `class cx cy w h`, got `{line}`",
                n + 1
            ));
        };
        let class = c
            .parse::<usize>()
            .map_err(|_| format!("line {}: class `{c}` is not an index", n + 1))?;
        let v: Result<Vec<f32>, _> = [cx, cy, bw, bh].iter().map(|s| s.parse::<f32>()).collect();
        let v = v.map_err(|e| format!("line {}: {e}", n + 1))?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(format!("line {}: not finite", n + 1));
        }
        out.push((
            class,
            [
                (v[0] - v[2] / 2.0) * w,
                (v[1] - v[3] / 2.0) * h,
                (v[0] + v[2] / 2.0) * w,
                (v[1] + v[3] / 2.0) * h,
            ],
        ));
    }
    Ok(out)
}

/// The `names:` of a data set's `data.yaml`, when it is a one-line dict or list literal.
fn data_names(dir: &Path) -> anyhow::Result<Option<Vec<String>>> {
    let path = dir.join("data.yaml");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(None);
    };
    for line in text.lines() {
        if let Some(v) = line.trim_start().strip_prefix("names:") {
            let v = v.split(" #").next().unwrap_or(v).trim();
            if v.is_empty() {
                bail!(
                    "{}: only a one-line `names: {{0: 'a', ...}}` is understood",
                    path.display()
                );
            }
            return parse_names(v)
                .map(Some)
                .map_err(|e| anyhow::anyhow!("{}: names: {e}", path.display()));
        }
    }
    Ok(None)
}

/// Evaluates a loaded detector on the set in `dir` for the target class `target` (index in
/// the model's names); detections are kept from any score (the detector's threshold should
/// be low), precision and recall counted above `conf`.
pub fn evaluate(
    detector: &mut YoloDetector,
    dir: &Path,
    target: usize,
) -> anyhow::Result<(Evaluation, usize)> {
    let names = detector.names().to_vec();
    let label_names = data_names(dir)?;
    // A label's class is the target when its name (data.yaml) is the target's, else when
    // its index is.
    let is_target = |c: usize| match &label_names {
        Some(n) => n.get(c).is_some_and(|n| *n == names[target]),
        None => c == target,
    };
    let images_dir = dir.join("images");
    let mut images: Vec<PathBuf> = std::fs::read_dir(&images_dir)
        .with_context(|| format!("listing {}", images_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    images.sort();
    if images.is_empty() {
        bail!("{}: no .png images", images_dir.display());
    }
    let mut eval = Evaluation::new(0.5);
    for img in &images {
        let (rgb, w, h) = read_png(img)?;
        let stem = img.file_stem().unwrap_or_default();
        let label_path = dir.join("labels").join(stem).with_extension("txt");
        // No label file: an image without objects, as Ultralytics reads it.
        let text = std::fs::read_to_string(&label_path).unwrap_or_default();
        let labels: Vec<[f32; 4]> = parse_labels(&text, w, h)
            .map_err(|e| anyhow::anyhow!("{}: {e}", label_path.display()))?
            .into_iter()
            .filter(|(c, _)| is_target(*c))
            .map(|(_, b)| b)
            .collect();
        let r = detector
            .detect(&FrameRef {
                width: w,
                height: h,
                stride: w as usize * 3,
                format: PixelFormat::Rgb8,
                rgb: &rgb,
            })
            .with_context(|| format!("detecting in {}", img.display()))?;
        let dets: Vec<(f32, [f32; 4])> = r
            .detections
            .iter()
            .filter(|d| d.class == target)
            .map(|d| (d.confidence, d.bbox))
            .collect();
        eval.add_image(&dets, &labels);
    }
    Ok((eval, images.len()))
}

/// Runs `aod eval`.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let d = &args.detector;
    if !(0.0..1.0).contains(&d.conf) {
        bail!("--conf must be within [0, 1)");
    }
    // Every detection counts for mAP, as `yolo val` keeps them from 0.001.
    let (mut detector, config) = d.load(0.001)?;
    let target = d.class.find(detector.names()).context("the target class")?;
    let (eval, images) = evaluate(&mut detector, &args.data, target)?;
    let report = Report {
        sha256: sha256_file(&d.model)?,
        model: d.model.clone(),
        data: args.data.clone(),
        images,
        class: detector.names()[target].clone(),
        layout: format!("{:?}", detector.layout()),
        conf: d.conf,
        nms_iou: (detector.layout() != Layout::EndToEnd).then(|| config.iou_for(detector.layout())),
        metrics: eval.summary(d.conf),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let m = &report.metrics;
        println!(
            "model {} (sha256 {})",
            report.model.display(),
            report.sha256
        );
        println!(
            "data {}: {} images, {} labelled `{}` boxes; layout {}, {}",
            report.data.display(),
            report.images,
            m.labels,
            report.class,
            report.layout,
            report
                .nms_iou
                .map_or("no NMS (end-to-end)".to_string(), |t| format!(
                    "NMS IoU {t}"
                ))
        );
        println!(
            "precision {:.3}  recall {:.3}  (conf > {}: TP {}, FP {}, FN {})  mAP@0.5 {:.3}",
            m.precision, m.recall, report.conf, m.tp, m.fp, m.fn_, m.ap50
        );
    }
    Ok(0)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn labels_parse_into_pixel_boxes() {
        let l = parse_labels("0 0.5 0.5 0.25 0.5\n\n1 0.1 0.1 0.2 0.2\n", 640, 480).unwrap();
        assert_eq!(l.len(), 2);
        assert_eq!(l[0], (0, [240.0, 120.0, 400.0, 360.0]));
        assert_eq!(l[1].0, 1);
        assert!(
            parse_labels("0 0.5 0.5 0.25\n", 10, 10)
                .unwrap_err()
                .contains("line 1")
        );
        assert!(
            parse_labels("x 0.5 0.5 0.25 0.1\n", 10, 10)
                .unwrap_err()
                .contains("class")
        );
        assert!(parse_labels("0 0.5 nan 0.25 0.1\n", 10, 10).is_err());
    }

    #[test]
    fn pngs_decode_to_rgb() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| i as u8).collect();
        std::fs::write(
            &p,
            aod_hw_mocks::render::dataset::encode_png(&rgb, 4, 3).unwrap(),
        )
        .unwrap();
        assert_eq!(read_png(&p).unwrap(), (rgb, 4, 3));
        std::fs::write(&p, b"not a png").unwrap();
        assert!(read_png(&p).unwrap_err().to_string().contains("not a PNG"));
    }

    #[test]
    fn data_yaml_names_are_read() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(data_names(dir.path()).unwrap(), None);
        std::fs::write(
            dir.path().join("data.yaml"),
            "path: .\nnames: {0: 'lego_brick', 1: 'cat'}\n",
        )
        .unwrap();
        assert_eq!(
            data_names(dir.path()).unwrap().unwrap(),
            ["lego_brick", "cat"]
        );
        std::fs::write(dir.path().join("data.yaml"), "names:\n  0: a\n").unwrap();
        assert!(data_names(dir.path()).is_err());
    }

    #[test]
    fn sha256_of_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x");
        std::fs::write(&p, b"abc").unwrap();
        assert_eq!(
            sha256_file(&p).unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
