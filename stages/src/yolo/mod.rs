//! YOLO detection, the pure part: letterbox, decode (the YOLOv5, YOLOv8/11 and end-to-end
//! export layouts), class-wise NMS, metadata parsing, and the typed `[detect.detector]` table
//! ([`DetectorConfig`]). The ONNX Runtime session that runs a model is
//! `aod_drivers::onnx::YoloDetector`.
//!
//! ```
//! use aod_stages::yolo::parse_names;
//! assert_eq!(parse_names("{0: 'brick'}").unwrap(), vec!["brick".to_string()]);
//! ```

pub mod decode;
pub mod letterbox;
pub mod metrics;

pub use decode::{Candidate, Layout};
pub use letterbox::Letterbox;

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The environment variable naming the ONNX Runtime library when the config does not: read by
/// the CLI (`aod::hardware::load_detector`) and written into [`DetectorConfig::runtime`],
/// never here.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// Why the detector could not be built or could not run.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// No ONNX Runtime library was named (config `runtime` nor `ORT_DYLIB_PATH`).
    #[error(
        "no ONNX Runtime library configured: set `runtime` in the detector config or {ORT_DYLIB_ENV} (scripts/setup.sh fetches it)"
    )]
    RuntimeNotConfigured,
    /// The ONNX Runtime library file does not exist.
    #[error("ONNX Runtime library {path} does not exist (run scripts/setup.sh)")]
    RuntimeMissing {
        /// The path tried.
        path: PathBuf,
    },
    /// The ONNX Runtime library exists but could not be loaded (wrong file, wrong version).
    #[error("cannot load ONNX Runtime library {path}: {message}")]
    RuntimeLoad {
        /// The path tried.
        path: PathBuf,
        /// The loader's message.
        message: String,
    },
    /// The model file does not exist or cannot be read.
    #[error("model {path}: cannot read: {message}")]
    ModelMissing {
        /// The model path.
        path: PathBuf,
        /// The OS error.
        message: String,
    },
    /// ONNX Runtime refused the model file (corrupt, not ONNX, unsupported opset).
    #[error("model {path}: not a valid ONNX model: {message}")]
    ModelInvalid {
        /// The model path.
        path: PathBuf,
        /// ONNX Runtime's message.
        message: String,
    },
    /// The model's input is not a `[1, 3, H, W]` float image.
    #[error("model {path}: input {message}")]
    BadInput {
        /// The model path.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The model's output matches none of the YOLOv5, YOLOv8 and end-to-end layouts.
    #[error("model {path}: output `{name}` has shape {shape:?}, which is neither YOLOv5 [1, N, 5+nc] nor YOLOv8 [1, 4+nc, N] nor end-to-end [1, K, 6]{}", classes.map(|n| format!(" for nc = {n} (metadata `names`)")).unwrap_or_default())]
    UnknownLayout {
        /// The model path.
        path: PathBuf,
        /// The output's name.
        name: String,
        /// Its shape.
        shape: Vec<i64>,
        /// Number of classes from the metadata, if any.
        classes: Option<usize>,
    },
    /// The model's metadata is unusable (unparsable `names`, missing input size).
    #[error("model {path}: metadata `{key}`: {message}")]
    Metadata {
        /// The model path.
        path: PathBuf,
        /// The metadata key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The target class is not among the model's classes.
    #[error("model {path}: no class {class} (the model has {names:?})")]
    UnknownClass {
        /// The model path.
        path: PathBuf,
        /// The class asked for.
        class: TargetClass,
        /// The model's classes.
        names: Vec<String>,
    },
    /// The detector configuration is invalid.
    #[error("detector config: field `{field}`: {message}")]
    Config {
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The frame cannot be used (size, stride, buffer length, format).
    #[error("bad frame: {0}")]
    BadFrame(String),
    /// ONNX Runtime failed while running the model.
    #[error("inference failed: {0}")]
    Inference(String),
}

/// Pixel layout of a frame handed to the detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelFormat {
    /// 8-bit RGB, interleaved.
    Rgb8,
    /// 8-bit BGR, interleaved (converted to RGB by the letterbox).
    Bgr8,
    /// 16-bit depth: not something a colour detector can take.
    Z16,
    /// 8-bit grey: not something a colour detector can take.
    Mono8,
}

/// A borrowed colour frame.
#[derive(Debug, Clone, Copy)]
pub struct FrameRef<'a> {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Bytes per row (≥ 3·width).
    pub stride: usize,
    /// Pixel layout.
    pub format: PixelFormat,
    /// The pixels, `stride·height` bytes (the last row may be short of the stride padding).
    pub rgb: &'a [u8],
}

impl FrameRef<'_> {
    /// Checks the size, stride, buffer length and format.
    pub fn validate(&self) -> Result<bool, DetectError> {
        let bgr = match self.format {
            PixelFormat::Rgb8 => false,
            PixelFormat::Bgr8 => true,
            f => {
                return Err(DetectError::BadFrame(format!(
                    "pixel format {f:?} is not a colour format (need rgb8 or bgr8)"
                )));
            }
        };
        if !(1..=16384).contains(&self.width) || !(1..=16384).contains(&self.height) {
            return Err(DetectError::BadFrame(format!(
                "size {}x{} is outside 1..=16384",
                self.width, self.height
            )));
        }
        let row = self.width as usize * 3;
        if self.stride < row {
            return Err(DetectError::BadFrame(format!(
                "stride {} is less than 3 x width = {row}",
                self.stride
            )));
        }
        let need = self.stride * (self.height as usize - 1) + row;
        if self.rgb.len() < need {
            return Err(DetectError::BadFrame(format!(
                "a {}x{} frame with stride {} needs {need} bytes, got {}",
                self.width,
                self.height,
                self.stride,
                self.rgb.len()
            )));
        }
        Ok(bgr)
    }
}

/// How long each phase of one detection took.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Timings {
    /// Letterbox and normalisation.
    pub pre: Duration,
    /// `Session::run`.
    pub infer: Duration,
    /// Decode, NMS, mapping back.
    pub post: Duration,
}

/// One detected object in frame pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Class index.
    pub class: usize,
    /// Confidence.
    pub confidence: f32,
    /// `[x0, y0, x1, y1]`, frame pixels.
    pub bbox: [f32; 4],
}

/// The result of one frame.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DetectionResult {
    /// Whether the target class was detected (a box above the confidence threshold survived
    /// NMS).
    pub detected: bool,
    /// The best confidence of the target class after NMS (0 when not detected).
    pub confidence: f32,
    /// Its box `[x0, y0, x1, y1]` in frame pixels.
    pub bbox: Option<[f32; 4]>,
    /// The best raw target-class score over all boxes, thresholds ignored (for heat maps).
    pub max_score: f32,
    /// Every detection after NMS (all classes), best first.
    pub detections: Vec<Detection>,
    /// Phase timings.
    pub timings: Timings,
}

/// The class the detector reports on: a name from the model's `names` metadata, or a class
/// index. In TOML a string is a name and an integer an index (`target_class = 0`); parsed from
/// text (the CLI's `--class`), digits are an index and anything else a name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum TargetClass {
    /// The class index (the key of the `names` dict).
    Id(usize),
    /// The class name.
    Name(String),
}

impl TargetClass {
    /// The index of this class among `names`, if the model has it.
    pub fn find(&self, names: &[String]) -> Option<usize> {
        match self {
            TargetClass::Id(i) => (*i < names.len()).then_some(*i),
            TargetClass::Name(n) => names.iter().position(|x| x == n),
        }
    }
}

impl std::fmt::Display for TargetClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TargetClass::Id(i) => write!(f, "#{i}"),
            TargetClass::Name(n) => write!(f, "`{n}`"),
        }
    }
}

impl std::str::FromStr for TargetClass {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s.parse::<usize>() {
            Ok(i) => TargetClass::Id(i),
            Err(_) => TargetClass::Name(s.to_string()),
        })
    }
}

impl From<&str> for TargetClass {
    fn from(s: &str) -> Self {
        TargetClass::Name(s.to_string())
    }
}

fn default_target() -> TargetClass {
    TargetClass::Name("lego_brick".to_string())
}
fn default_conf() -> f32 {
    0.25
}
fn default_max_det() -> usize {
    300
}
fn default_threads() -> usize {
    1
}

/// The detector's configuration (`[detect]` / `[detector]` tables of pipeline configs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// The ONNX model file (an ultralytics YOLOv5, YOLOv8/11, YOLOv10 or YOLO26 export,
    /// static or `dynamic=True`).
    pub model: PathBuf,
    /// The ONNX Runtime shared library; absent means `ORT_DYLIB_PATH`.
    #[serde(default)]
    pub runtime: Option<PathBuf>,
    /// The target class: a name in the model's `names` metadata, or a class index.
    #[serde(default = "default_target")]
    pub target_class: TargetClass,
    /// Confidence threshold (ultralytics `conf_thres`).
    #[serde(default = "default_conf")]
    pub conf_threshold: f32,
    /// NMS IoU threshold (ultralytics `iou_thres`); absent means the model family's default
    /// ([`Layout::default_iou`]: YOLOv5 0.45, YOLOv8 and later 0.7). End-to-end exports are
    /// already suppressed and ignore it.
    #[serde(default)]
    pub iou_threshold: Option<f32>,
    /// Most detections kept after NMS.
    #[serde(default = "default_max_det")]
    pub max_det: usize,
    /// ONNX Runtime intra-op threads.
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Input size `[height, width]` for a model with a dynamic input (absent: its `imgsz`
    /// metadata; a model with a fixed input ignores it).
    #[serde(default)]
    pub input_size: Option<[u32; 2]>,
}

impl DetectorConfig {
    /// Defaults for a model path: target `lego_brick`, conf 0.25, the family's IoU, 300
    /// boxes, one thread, no runtime library named (the CLI fills in `ORT_DYLIB_PATH`).
    pub fn new(model: impl Into<PathBuf>) -> Self {
        DetectorConfig {
            model: model.into(),
            runtime: None,
            target_class: default_target(),
            conf_threshold: default_conf(),
            iou_threshold: None,
            max_det: default_max_det(),
            threads: default_threads(),
            input_size: None,
        }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), DetectError> {
        let bad = |field: &str, message: &str| {
            Err(DetectError::Config {
                field: field.into(),
                message: message.into(),
            })
        };
        if !(0.0..1.0).contains(&self.conf_threshold) {
            return bad("conf_threshold", "must be within [0, 1)");
        }
        if self
            .iou_threshold
            .is_some_and(|t| !(0.0..=1.0).contains(&t))
        {
            return bad("iou_threshold", "must be within [0, 1]");
        }
        if self.max_det == 0 {
            return bad("max_det", "must be at least 1");
        }
        if !(1..=64).contains(&self.threads) {
            return bad("threads", "must be within 1..=64");
        }
        if self.target_class == TargetClass::Name(String::new()) {
            return bad("target_class", "must not be empty");
        }
        if let Some([h, w]) = self.input_size
            && (!(16..=4096).contains(&h) || !(16..=4096).contains(&w))
        {
            return bad("input_size", "each side must be within 16..=4096");
        }
        Ok(())
    }

    /// The NMS IoU threshold for a model of this layout: the config's, else the family's.
    pub fn iou_for(&self, layout: Layout) -> f32 {
        self.iou_threshold.unwrap_or(layout.default_iou())
    }

    /// The runtime library path; an error when none was configured (the CLI fills it from
    /// `ORT_DYLIB_PATH` when the config names none).
    pub fn runtime_path(&self) -> Result<PathBuf, DetectError> {
        self.runtime
            .clone()
            .ok_or(DetectError::RuntimeNotConfigured)
    }

    /// Resolves relative `model` and `runtime` paths against a directory (the config's).
    pub fn resolve_paths(&mut self, base: &Path) {
        if self.model.is_relative() {
            self.model = base.join(&self.model);
        }
        if let Some(r) = &self.runtime
            && r.is_relative()
        {
            self.runtime = Some(base.join(r));
        }
    }
}

/// Parses ultralytics' `names` metadata: a Python dict literal `{0: 'person', 1: 'bicycle'}`
/// (ultralytics, YOLOv5 ≥ 7) or a list literal `['person', 'bicycle']` (older YOLOv5).
/// The result is ordered by class index.
pub fn parse_names(text: &str) -> Result<Vec<String>, String> {
    let t = text.trim();
    let (open, close) = match t.chars().next() {
        Some('{') => ('{', '}'),
        Some('[') => ('[', ']'),
        _ => return Err(format!("expected a dict or list literal, got `{t}`")),
    };
    let inner = t
        .strip_prefix(open)
        .and_then(|s| s.strip_suffix(close))
        .ok_or_else(|| format!("unterminated literal `{t}`"))?;
    let mut chars = inner.chars().peekable();
    let mut items: Vec<(Option<usize>, String)> = Vec::new();
    loop {
        while chars.peek().is_some_and(|c| c.is_whitespace() || *c == ',') {
            chars.next();
        }
        if chars.peek().is_none() {
            break;
        }
        let mut key = None;
        if open == '{' {
            let mut k = String::new();
            while let Some(c) = chars.next_if(|c| *c != ':') {
                k.push(c);
            }
            if chars.next() != Some(':') {
                return Err(format!("missing `:` after key `{}`", k.trim()));
            }
            key = Some(
                k.trim()
                    .parse::<usize>()
                    .map_err(|_| format!("key `{}` is not a class index", k.trim()))?,
            );
            while chars.next_if(|c| c.is_whitespace()).is_some() {}
        }
        let quote = match chars.next() {
            Some(q @ ('\'' | '"')) => q,
            other => return Err(format!("expected a quoted name, got {other:?}")),
        };
        let mut name = String::new();
        loop {
            match chars.next() {
                Some('\\') => {
                    if let Some(c) = chars.next() {
                        name.push(c);
                    }
                }
                Some(c) if c == quote => break,
                Some(c) => name.push(c),
                None => return Err(format!("unterminated name `{name}`")),
            }
        }
        items.push((key, name));
    }
    if items.is_empty() {
        return Err("no class names".into());
    }
    if open == '{' {
        items.sort_by_key(|(k, _)| *k);
        for (i, (k, _)) in items.iter().enumerate() {
            if *k != Some(i) {
                return Err(format!("class indices are not 0..{}", items.len()));
            }
        }
    }
    Ok(items.into_iter().map(|(_, n)| n).collect())
}

/// Parses ultralytics' `imgsz` metadata (`[640, 640]` or `640`) into `[height, width]`.
pub fn parse_imgsz(text: &str) -> Result<[u32; 2], String> {
    let t = text.trim().trim_start_matches('[').trim_end_matches(']');
    let v: Result<Vec<u32>, _> = t.split(',').map(|s| s.trim().parse::<u32>()).collect();
    match v.map_err(|e| format!("`{text}`: {e}"))?.as_slice() {
        [s] => Ok([*s, *s]),
        [h, w] => Ok([*h, *w]),
        _ => Err(format!("`{text}` is not [h, w]")),
    }
}

/// Post-processing shared by the session and the tests: decode, NMS (not for end-to-end
/// outputs, which come suppressed), pick the target, map boxes back into the frame.
pub fn postprocess(
    layout: Layout,
    data: &[f32],
    boxes: usize,
    classes: usize,
    target: usize,
    letterbox: &Letterbox,
    config: &DetectorConfig,
) -> DetectionResult {
    let mut max_score = 0.0f32;
    match layout {
        Layout::V5 => {
            for r in data.chunks_exact(5 + classes).take(boxes) {
                max_score = max_score.max(r[4] * r[5 + target]);
            }
        }
        Layout::V8 => {
            if let Some(row) = data.get((4 + target) * boxes..(5 + target) * boxes) {
                max_score = row.iter().copied().fold(0.0, f32::max);
            }
        }
        Layout::EndToEnd => {
            for r in data.chunks_exact(6).take(boxes) {
                if r[5] == target as f32 {
                    max_score = max_score.max(r[4]);
                }
            }
        }
    }
    let candidates = decode::decode(layout, data, boxes, classes, config.conf_threshold);
    let kept = match layout {
        Layout::EndToEnd => {
            let mut c = candidates;
            c.sort_by(|a, b| b.score.total_cmp(&a.score));
            c.truncate(config.max_det);
            c
        }
        Layout::V5 | Layout::V8 => decode::nms(candidates, config.iou_for(layout), config.max_det),
    };
    let detections: Vec<Detection> = kept
        .iter()
        .map(|c| Detection {
            class: c.class,
            confidence: c.score,
            bbox: letterbox.to_frame(c.bbox),
        })
        .collect();
    let best = detections.iter().find(|d| d.class == target);
    DetectionResult {
        detected: best.is_some(),
        confidence: best.map_or(0.0, |d| d.confidence),
        bbox: best.map(|d| d.bbox),
        max_score,
        detections,
        timings: Timings::default(),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_from_a_dict_or_a_list_in_index_order() {
        assert_eq!(
            parse_names("{0: 'person', 1: \"bi cycle\", 2: 'it\\'s'}").unwrap(),
            vec!["person", "bi cycle", "it's"]
        );
        assert_eq!(parse_names("['a', 'b']").unwrap(), vec!["a", "b"]);
        assert_eq!(parse_names("{1: 'b', 0: 'a'}").unwrap(), vec!["a", "b"]);
    }

    #[test]
    fn names_with_a_gap_in_their_indices_are_refused() {
        assert!(parse_names("{0: 'a', 2: 'c'}").is_err());
    }

    #[test]
    fn names_that_are_no_dict_nor_list_are_refused() {
        for bad in ["lego_brick", "{}", "{x: 'a'}", "{0: 'a"] {
            assert!(parse_names(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn imgsz_parses() {
        assert_eq!(parse_imgsz("[640, 640]").unwrap(), [640, 640]);
        assert_eq!(parse_imgsz("[256,320]").unwrap(), [256, 320]);
        assert_eq!(parse_imgsz("320").unwrap(), [320, 320]);
        assert!(parse_imgsz("[a]").is_err());
    }

    /// A 100x50 colour buffer.
    const BUF: [u8; 100 * 50 * 3] = [0u8; 100 * 50 * 3];

    fn frame(width: u32, height: u32, stride: usize, format: PixelFormat) -> FrameRef<'static> {
        FrameRef {
            width,
            height,
            stride,
            format,
            rgb: &BUF,
        }
    }

    fn refusal(f: FrameRef<'_>) -> String {
        f.validate().unwrap_err().to_string()
    }

    #[test]
    fn an_rgb_frame_passes_as_it_is_and_a_bgr_one_asks_for_a_swap() {
        assert!(!frame(100, 50, 300, PixelFormat::Rgb8).validate().unwrap());
        assert!(frame(100, 50, 300, PixelFormat::Bgr8).validate().unwrap());
    }

    #[test]
    fn a_frame_larger_than_its_buffer_is_refused_with_its_sizes() {
        let e = refusal(frame(100, 51, 300, PixelFormat::Rgb8));
        assert!(e.contains("100x51") && e.contains("15300"), "{e}");
    }

    #[test]
    fn a_stride_shorter_than_a_row_is_refused() {
        let e = refusal(frame(100, 50, 299, PixelFormat::Rgb8));
        assert!(e.contains("stride 299"), "{e}");
    }

    #[test]
    fn a_depth_frame_is_refused() {
        let e = refusal(frame(100, 50, 300, PixelFormat::Z16));
        assert!(e.contains("Z16"), "{e}");
    }

    #[test]
    fn an_empty_frame_is_refused() {
        let e = refusal(frame(0, 50, 300, PixelFormat::Rgb8));
        assert!(e.contains("0x50"), "{e}");
    }

    /// Why a default configuration edited by `edit` is refused.
    fn refused(edit: impl FnOnce(&mut DetectorConfig)) -> String {
        let mut c = DetectorConfig::new("m.onnx");
        edit(&mut c);
        c.validate().unwrap_err().to_string()
    }

    #[test]
    fn config_is_validated() {
        DetectorConfig::new("m.onnx").validate().unwrap();
        assert!(refused(|c| c.conf_threshold = 1.5).contains("conf_threshold"));
        assert!(refused(|c| c.threads = 0).contains("threads"));
        let t: DetectorConfig = toml::from_str("model = 'a.onnx'\niou_threshold = 0.5\n").unwrap();
        assert_eq!(t.iou_threshold, Some(0.5));
        assert_eq!(t.iou_for(Layout::V8), 0.5);
        assert!(toml::from_str::<DetectorConfig>("model = 'a'\nbogus = 1\n").is_err());
    }

    #[test]
    fn a_confidence_threshold_over_1_is_refused() {
        let e = refused(|c| c.conf_threshold = 1.5);
        assert!(e.contains("conf_threshold"), "{e}");
    }

    #[test]
    fn zero_threads_are_refused() {
        let e = refused(|c| c.threads = 0);
        assert!(e.contains("threads"), "{e}");
    }

    #[test]
    fn a_detector_table_sets_what_it_names() {
        let t: DetectorConfig = toml::from_str("model = 'a.onnx'\niou_threshold = 0.7\n").unwrap();
        assert_eq!(t.iou_threshold, Some(0.7));
    }

    #[test]
    fn an_unknown_detector_field_is_refused() {
        assert!(toml::from_str::<DetectorConfig>("model = 'a'\nbogus = 1\n").is_err());
    }

    /// 640x480 letterboxed into 256x256.
    fn letterbox() -> Letterbox {
        Letterbox::new(640, 480, 256, 256)
    }

    /// Three v5 rows of two classes: the target (class 1) centred at input (128, 128) = frame
    /// (320, 240) with 0.9 x 0.9, a box of the other class, and a suppressed duplicate.
    fn three_rows() -> DetectionResult {
        let data = [
            128.0, 128.0, 20.0, 20.0, 0.9, 0.1, 0.9, // target, 0.81
            50.0, 60.0, 10.0, 10.0, 0.95, 0.9, 0.1, // other class
            128.0, 129.0, 20.0, 20.0, 0.8, 0.1, 0.8, // suppressed duplicate
        ];
        postprocess(
            Layout::V5,
            &data,
            3,
            2,
            1,
            &letterbox(),
            &DetectorConfig::new("m"),
        )
    }

    #[test]
    fn postprocess_reports_the_target_with_its_score() {
        let r = three_rows();
        assert!(r.detected, "{r:?}");
        assert!((r.confidence - 0.81).abs() < 1e-6, "{r:?}");
        assert!((r.max_score - 0.81).abs() < 1e-6, "{r:?}");
    }

    #[test]
    fn postprocess_keeps_every_class_after_nms() {
        let r = three_rows();
        let classes: Vec<usize> = r.detections.iter().map(|d| d.class).collect();
        assert_eq!(classes.len(), 2, "{r:?}");
        assert!(classes.contains(&0) && classes.contains(&1), "{r:?}");
    }

    #[test]
    fn postprocess_maps_the_target_box_back_into_the_frame() {
        let b = three_rows().bbox.unwrap();
        let want = [295.0, 215.0, 345.0, 265.0];
        assert!(
            b.iter().zip(want).all(|(x, y)| (x - y).abs() < 1e-3),
            "{b:?}"
        );
    }

    #[test]
    fn below_the_threshold_the_target_is_not_detected_but_its_score_is_reported() {
        let data = [128.0, 128.0, 20.0, 20.0, 0.3, 0.1, 0.5];
        let r = postprocess(
            Layout::V5,
            &data,
            1,
            2,
            1,
            &letterbox(),
            &DetectorConfig::new("m"),
        );
        assert!(
            !r.detected && r.bbox.is_none() && r.confidence == 0.0,
            "{r:?}"
        );
        assert!((r.max_score - 0.15).abs() < 1e-6, "{r:?}");
    }

    #[test]
    fn the_iou_default_follows_the_family() {
        let c: DetectorConfig = toml::from_str("model = 'a.onnx'\n").unwrap();
        assert_eq!(c.iou_threshold, None);
        assert_eq!(c.iou_for(Layout::V5), 0.45);
        assert_eq!(c.iou_for(Layout::V8), 0.7);
    }

    #[test]
    fn the_target_is_a_name_or_an_index() {
        let names = vec!["cat".to_string(), "lego_brick".to_string()];
        let t = |text: &str| toml::from_str::<DetectorConfig>(text).unwrap().target_class;
        assert_eq!(t("model = 'a'\ntarget_class = 1\n"), TargetClass::Id(1));
        assert_eq!(
            t("model = 'a'\ntarget_class = 'cat'\n"),
            TargetClass::from("cat")
        );
        assert_eq!(t("model = 'a'\n"), TargetClass::from("lego_brick"));
        assert_eq!(TargetClass::Id(1).find(&names), Some(1));
        assert_eq!(TargetClass::Id(2).find(&names), None);
        assert_eq!(TargetClass::from("cat").find(&names), Some(0));
        assert_eq!(TargetClass::from("dog").find(&names), None);
        assert_eq!("0".parse::<TargetClass>().unwrap(), TargetClass::Id(0));
        assert_eq!(
            "lego_brick".parse::<TargetClass>().unwrap(),
            TargetClass::from("lego_brick")
        );
        let mut c = DetectorConfig::new("m");
        c.target_class = TargetClass::from("");
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("target_class")
        );
    }

    #[test]
    fn end_to_end_output_is_not_suppressed_again() {
        let lb = Letterbox::new(256, 256, 256, 256);
        // Two overlapping target boxes: an end-to-end model keeps both, as it says.
        let data = [
            10.0, 10.0, 50.0, 50.0, 0.9, 1.0, //
            12.0, 12.0, 52.0, 52.0, 0.6, 1.0, //
            0.0, 0.0, 9.0, 9.0, 0.2, 1.0, // below conf, still the raw score of a target box
        ];
        let mut c = DetectorConfig::new("m");
        c.iou_threshold = Some(0.1);
        let r = postprocess(Layout::EndToEnd, &data, 3, 2, 1, &lb, &c);
        assert!(r.detected);
        assert_eq!(r.detections.len(), 2);
        assert!((r.confidence - 0.9).abs() < 1e-6);
        assert!((r.max_score - 0.9).abs() < 1e-6);
        c.max_det = 1;
        assert_eq!(
            postprocess(Layout::EndToEnd, &data, 3, 2, 1, &lb, &c)
                .detections
                .len(),
            1
        );
    }
}
