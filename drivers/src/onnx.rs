//! YOLO on ONNX Runtime: the `ort` session around an unmodified Ultralytics export (cargo
//! feature `onnx`, on by default; the library is loaded at run time from the path the config's
//! `runtime` names: the CLI fills it from `ORT_DYLIB_PATH` where a config names none, this
//! crate reads no environment). Letterbox, decode and NMS are pure and live in
//! `aod_stages::yolo`.
//!
//! Static and `dynamic=True` exports load alike: a symbolic input size comes from the
//! `imgsz` metadata (or the config), and an output with symbolic axes is resolved by one
//! inference on a blank input at load, whose shape then fixes the layout.
//!
//! ```no_run
//! use aod_drivers::onnx::YoloDetector;
//! use aod_stages::yolo::{DetectorConfig, FrameRef, PixelFormat};
//! let mut config = DetectorConfig::new("models/lego_brick.onnx");
//! config.runtime = Some(".cache/onnxruntime/libonnxruntime.so".into());
//! let mut det = YoloDetector::load(&config)?;
//! let rgb = vec![0u8; 640 * 480 * 3];
//! let frame = FrameRef { width: 640, height: 480, stride: 640 * 3, format: PixelFormat::Rgb8, rgb: &rgb };
//! let r = det.detect(&frame)?;
//! println!("{} {:.3} {:?} {:?}", r.detected, r.confidence, r.bbox, r.timings);
//! # Ok::<(), aod_stages::yolo::DetectError>(())
//! ```

use aod_stages::yolo::{
    DetectError, DetectionResult, DetectorConfig, FrameRef, Layout, Letterbox, parse_imgsz,
    parse_names, postprocess,
};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// A loaded YOLO model: an `ort` session, its layout, class names and input size.
pub struct YoloDetector {
    session: Session,
    _env: ort::environment::Environment,
    config: DetectorConfig,
    input_name: String,
    output_name: String,
    layout: Layout,
    boxes: usize,
    names: Vec<String>,
    target: usize,
    input_hw: [u32; 2],
    stride: Option<u32>,
    tensor: Vec<f32>,
    letterbox: Option<Letterbox>,
    last_timings: Option<aod_stages::yolo::Timings>,
}

impl std::fmt::Debug for YoloDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("YoloDetector")
            .field("model", &self.config.model)
            .field("layout", &self.layout)
            .field("names", &self.names)
            .field("input_hw", &self.input_hw)
            .finish()
    }
}

/// The process's one ONNX Runtime environment (ONNX Runtime allows one per process, and the
/// library is loaded once), with the library path it came from.
static ENVIRONMENT: Mutex<Option<(PathBuf, ort::environment::Environment)>> = Mutex::new(None);

/// Loads the ONNX Runtime library and builds the environment, once per process; later calls
/// reuse it (a different library path then only gets a warning: the first one stays loaded).
fn environment(path: &Path) -> Result<ort::environment::Environment, DetectError> {
    if !path.is_file() {
        return Err(DetectError::RuntimeMissing {
            path: path.to_path_buf(),
        });
    }
    let load_err = |message: String| DetectError::RuntimeLoad {
        path: path.to_path_buf(),
        message,
    };
    let abs = path.canonicalize().map_err(|e| load_err(e.to_string()))?;
    let mut slot = ENVIRONMENT
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some((loaded, env)) = slot.as_ref() {
        if *loaded != abs {
            tracing::warn!(
                loaded = %loaded.display(), requested = %abs.display(),
                "ONNX Runtime is already loaded in this process; keeping the first library"
            );
        }
        return Ok(env.clone());
    }
    let env = ort::init_from(&abs)
        .map_err(|e| load_err(e.to_string()))?
        .with_name("aod")
        .build()
        .map_err(|e| load_err(e.to_string()))?;
    *slot = Some((abs, env.clone()));
    Ok(env)
}

fn dims(outlet: &ort::value::Outlet) -> Option<Vec<i64>> {
    outlet.dtype().tensor_shape().map(|s| s.to_vec())
}

/// Runs the model once on `tensor` and returns the shape of its output.
fn run_once(
    session: &mut Session,
    input: &str,
    output: &str,
    [h, w]: [u32; 2],
    tensor: &[f32],
) -> Result<Vec<i64>, String> {
    let value = TensorRef::from_array_view(([1usize, 3, h as usize, w as usize], tensor))
        .map_err(|e| e.to_string())?;
    let outputs = session
        .run(ort::inputs![input => value])
        .map_err(|e| e.to_string())?;
    let (shape, _) = outputs[output]
        .try_extract_tensor::<f32>()
        .map_err(|e| e.to_string())?;
    Ok(shape.to_vec())
}

impl YoloDetector {
    /// Loads the runtime and the model, checks the input, recognises the output layout from
    /// its shape and the `names` metadata, and finds the target class.
    pub fn load(config: &DetectorConfig) -> Result<Self, DetectError> {
        config.validate()?;
        let runtime = config.runtime_path()?;
        let model: PathBuf = config.model.clone();
        let bytes = std::fs::read(&model).map_err(|e| DetectError::ModelMissing {
            path: model.clone(),
            message: e.to_string(),
        })?;
        let env = environment(&runtime)?;
        let invalid = |e: &dyn std::fmt::Display| DetectError::ModelInvalid {
            path: model.clone(),
            message: e.to_string(),
        };
        let session = Session::builder(&env)
            .map_err(|e| invalid(&e))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| invalid(&e))?
            .with_intra_threads(config.threads)
            .map_err(|e| invalid(&e))?
            .commit_from_memory(&bytes)
            .map_err(|e| invalid(&e))?;

        let meta_err = |key: &str, message: String| DetectError::Metadata {
            path: model.clone(),
            key: key.into(),
            message,
        };
        let (names, imgsz, stride, end2end) = {
            let meta = session.metadata().map_err(|e| invalid(&e))?;
            let names = match meta.custom("names") {
                Some(text) => Some(parse_names(&text).map_err(|m| meta_err("names", m))?),
                None => None,
            };
            let imgsz = match meta.custom("imgsz") {
                Some(text) => Some(parse_imgsz(&text).map_err(|m| meta_err("imgsz", m))?),
                None => None,
            };
            let stride = meta
                .custom("stride")
                .and_then(|s| s.trim().parse::<u32>().ok());
            // End-to-end as Ultralytics' own loader decides it: an NMS-free head
            // (`end2end: True`) or NMS embedded at export (`nms=True` in the export args).
            // Ultralytics writes Python's `True`/`False` and a dict literal.
            let end2end = meta
                .custom("end2end")
                .is_some_and(|s| s.trim().eq_ignore_ascii_case("true"))
                || meta
                    .custom("args")
                    .is_some_and(|s| s.contains("'nms': True"));
            (names, imgsz, stride, end2end)
        };

        let bad_input = |message: String| DetectError::BadInput {
            path: model.clone(),
            message,
        };
        let [input] = session.inputs() else {
            return Err(bad_input(format!(
                "count is {}, a YOLO export has one (`images`)",
                session.inputs().len()
            )));
        };
        let input_name = input.name().to_string();
        if input.dtype().tensor_type() != Some(ort::value::TensorElementType::Float32) {
            return Err(bad_input(format!(
                "`{input_name}` is {:?}, need a float32 tensor",
                input.dtype()
            )));
        }
        let ishape = dims(input).unwrap_or_default();
        let input_hw = match ishape.as_slice() {
            [b, 3, h, w] if (*b == 1 || *b == -1) => {
                if *h > 0 && *w > 0 {
                    [*h as u32, *w as u32]
                } else if let Some(s) = config.input_size.or(imgsz) {
                    // A size the config asks for wins over the export's `imgsz`.
                    s
                } else {
                    return Err(meta_err(
                        "imgsz",
                        "the input size is dynamic and neither `imgsz` nor the config's `input_size` gives it".into(),
                    ));
                }
            }
            _ => {
                return Err(bad_input(format!(
                    "`{input_name}` has shape {ishape:?}, need [1, 3, H, W]"
                )));
            }
        };
        let Some(output) = session.outputs().first() else {
            return Err(DetectError::UnknownLayout {
                path: model.clone(),
                name: String::new(),
                shape: vec![],
                classes: names.as_ref().map(Vec::len),
            });
        };
        let output_name = output.name().to_string();
        let declared = dims(output).unwrap_or_default();
        let classes = names.as_ref().map(Vec::len);
        let mut session = session;
        let mut tensor = vec![0.0; 3 * input_hw[0] as usize * input_hw[1] as usize];
        // Symbolic output axes (`dynamic=True`): one inference on a blank input gives the
        // concrete shape for this input size.
        let oshape = if declared.iter().any(|d| *d <= 0) {
            tensor.fill(f32::from(aod_stages::yolo::letterbox::PAD_VALUE) / 255.0);
            let shape = run_once(&mut session, &input_name, &output_name, input_hw, &tensor)
                .map_err(|message| DetectError::ModelInvalid {
                    path: model.clone(),
                    message: format!("first inference to resolve output {declared:?}: {message}"),
                })?;
            tracing::debug!(?declared, ?shape, "dynamic output resolved");
            shape
        } else {
            declared
        };
        let (layout, boxes, nc) = aod_stages::yolo::decode::recognise(&oshape, classes, end2end)
            .ok_or_else(|| DetectError::UnknownLayout {
                path: model.clone(),
                name: output_name.clone(),
                shape: oshape.clone(),
                classes,
            })?;
        let names = names.unwrap_or_else(|| (0..nc).map(|i| format!("class{i}")).collect());
        let target = config
            .target_class
            .find(&names)
            .ok_or_else(|| DetectError::UnknownClass {
                path: model.clone(),
                class: config.target_class.clone(),
                names: names.clone(),
            })?;
        tracing::info!(
            model = %model.display(), ?layout, boxes, classes = nc, ?input_hw, target,
            "YOLO model loaded"
        );
        Ok(YoloDetector {
            session,
            _env: env,
            config: config.clone(),
            input_name,
            output_name,
            layout,
            boxes,
            names,
            target,
            input_hw,
            stride,
            tensor,
            letterbox: None,
            last_timings: None,
        })
    }

    /// The recognised output layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// The class names, by index.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The network input `[height, width]`.
    pub fn input_size(&self) -> [u32; 2] {
        self.input_hw
    }

    /// The model's stride metadata, when present.
    pub fn stride(&self) -> Option<u32> {
        self.stride
    }

    /// The configuration it was loaded with.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// ONNX Runtime's own time for this model: one bare `Session::run` on the input tensor
    /// as the last [`YoloDetector::detect`] left it (its outputs dropped unread), for
    /// comparison with the `infer` of [`aod_stages::yolo::Timings`].
    pub fn time_session_run(&mut self) -> Result<std::time::Duration, DetectError> {
        let [h, w] = self.input_hw;
        let input =
            TensorRef::from_array_view(([1usize, 3, h as usize, w as usize], &self.tensor[..]))
                .map_err(|e| DetectError::Inference(e.to_string()))?;
        let t0 = Instant::now();
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => input])
            .map_err(|e| DetectError::Inference(e.to_string()))?;
        let elapsed = t0.elapsed();
        drop(outputs);
        Ok(elapsed)
    }

    /// Detects the target class in one frame.
    pub fn detect(&mut self, frame: &FrameRef<'_>) -> Result<DetectionResult, DetectError> {
        let t0 = Instant::now();
        let bgr = frame.validate()?;
        let [h, w] = self.input_hw;
        let lb = match self.letterbox {
            // The same geometry as the last frame: its padding is still in the tensor (ONNX
            // Runtime only reads it), so only the picture is written.
            Some(l) if l.src_w == frame.width && l.src_h == frame.height => {
                l.apply_chw_picture(frame.rgb, frame.stride, bgr, &mut self.tensor);
                l
            }
            // A first frame or a new frame size: the whole tensor, padding included.
            _ => {
                let l = Letterbox::new(frame.width, frame.height, w, h);
                self.letterbox = Some(l);
                l.apply_chw(frame.rgb, frame.stride, bgr, &mut self.tensor);
                l
            }
        };
        let t1 = Instant::now();
        let input =
            TensorRef::from_array_view(([1usize, 3, h as usize, w as usize], &self.tensor[..]))
                .map_err(|e| DetectError::Inference(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => input])
            .map_err(|e| DetectError::Inference(e.to_string()))?;
        let (shape, data) = outputs[self.output_name.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(|e| DetectError::Inference(e.to_string()))?;
        let t2 = Instant::now();
        let nc = self.names.len();
        let expected = self.boxes * self.layout.values_per_box(nc);
        if data.len() != expected {
            return Err(DetectError::Inference(format!(
                "output `{}` has shape {:?}, expected {} values",
                self.output_name,
                shape.to_vec(),
                expected
            )));
        }
        let mut result = postprocess(
            self.layout,
            data,
            self.boxes,
            nc,
            self.target,
            &lb,
            &self.config,
        );
        let t3 = Instant::now();
        result.timings = aod_stages::yolo::Timings {
            pre: t1 - t0,
            infer: t2 - t1,
            post: t3 - t2,
        };
        self.last_timings = Some(result.timings);
        tracing::trace!(
            detected = result.detected,
            confidence = result.confidence,
            "detection"
        );
        Ok(result)
    }
}

/// The YOLO detector as the detect stage's `yolo` backend.
impl aod_stages::stage::detect::Detector for YoloDetector {
    fn name(&self) -> &'static str {
        "yolo"
    }

    fn last_timings(&self) -> Option<aod_stages::yolo::Timings> {
        self.last_timings
    }

    fn detect(
        &mut self,
        frame: &aod_stages::stage::detect::FrameView<'_>,
    ) -> Result<aod_stages::stage::detect::DetectorOutput, aod_stages::stage::detect::DetectError>
    {
        use aod_stages::stage::detect::{DetectError as StageError, DetectorOutput};
        let f = FrameRef {
            width: frame.geometry.width,
            height: frame.geometry.height,
            stride: frame.geometry.rgb_stride(),
            format: aod_stages::yolo::PixelFormat::Rgb8,
            rgb: frame.rgb,
        };
        let r = YoloDetector::detect(self, &f).map_err(|e| match e {
            DetectError::BadFrame(m) => StageError::BadFrame(m),
            other => StageError::Inference(other.to_string()),
        })?;
        Ok(DetectorOutput {
            outcome: if r.detected {
                aod_stages::sensor::Outcome::Detected {
                    confidence: f64::from(r.confidence),
                }
            } else {
                aod_stages::sensor::Outcome::Missed
            },
            bbox: r.bbox.unwrap_or([0.0; 4]),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_stages::yolo::PixelFormat;
    use std::path::Path;

    /// The committed model on ONNX Runtime (`ORT_DYLIB_PATH`, else the cache that
    /// scripts/setup.sh fills); fails, naming the library, when neither is there.
    fn detector() -> YoloDetector {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut config = DetectorConfig::new(root.join("models/lego_brick.onnx"));
        let cache = root.join(".cache/onnxruntime/libonnxruntime.so");
        config.runtime = Some(std::env::var_os("ORT_DYLIB_PATH").map_or(cache, Into::into));
        YoloDetector::load(&config).expect("the model on ONNX Runtime (run scripts/setup.sh)")
    }

    /// A `w × h` RGB8 frame of fixed noise.
    fn noise(w: u32, h: u32, seed: u64) -> Vec<u8> {
        (0..w as usize * h as usize * 3)
            .map(|i| ((i as u64).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 7) as u8)
            .collect()
    }

    /// Detects on a `w × h` noise frame and returns the input tensor it left.
    fn tensor_after(det: &mut YoloDetector, w: u32, h: u32, seed: u64) -> Vec<f32> {
        let rgb = noise(w, h, seed);
        let frame = FrameRef {
            width: w,
            height: h,
            stride: w as usize * 3,
            format: PixelFormat::Rgb8,
            rgb: &rgb,
        };
        det.detect(&frame).unwrap();
        det.tensor.clone()
    }

    /// The tensor a fresh letterbox of that frame gives.
    fn fresh(det: &YoloDetector, w: u32, h: u32, seed: u64) -> Vec<f32> {
        let [ih, iw] = det.input_hw;
        let mut t = vec![-1f32; det.tensor.len()];
        Letterbox::new(w, h, iw, ih).apply_chw(&noise(w, h, seed), w as usize * 3, false, &mut t);
        t
    }

    fn same_bits(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(a, b)| a.to_bits() == b.to_bits())
    }

    /// After a `w × h` frame, a 1280x720 frame leaves the tensor a fresh letterbox gives.
    fn assert_fresh_after(w: u32, h: u32) {
        let mut det = detector();
        tensor_after(&mut det, w, h, 1);
        let t = tensor_after(&mut det, 1280, 720, 2);
        assert!(same_bits(&t, &fresh(&det, 1280, 720, 2)));
    }

    #[test]
    fn a_new_frame_size_gets_its_own_padding() {
        // 640x480 fills more rows of a square input than 1280x720: what it leaves there
        // must become padding.
        assert_fresh_after(640, 480);
    }

    #[test]
    fn the_next_frame_of_one_size_gives_the_tensor_of_a_fresh_letterbox() {
        assert_fresh_after(1280, 720);
    }
}
