//! Preflight: everything a pipeline config names, checked before any process starts. `aod run`
//! refuses to start when an item fails and lists every failing item at once; `aod check`
//! prints every item.
//!
//! The items: `config` (each section's first bad field, the scenario, the fault plan, each
//! hardware table: one item per problem), `robot` (the UR controller answers its dashboard and
//! an RTDE handshake; no motion), `camera` (the capture backend's source opens: the scene
//! loads, the recording opens and matches the frame size; a RealSense is only checked to be
//! compiled in, the stage opens the device), `model` (the ONNX Runtime library is found and
//! the detector model loads) and `record` (the recording's directory exists).
//!
//! ```no_run
//! let p = aod::preflight::check(std::path::Path::new("config/mock.toml"));
//! for i in p.failures() {
//!     eprintln!("{}: {}", i.item, i.detail);
//! }
//! ```

use crate::hardware::{ConfiguredHardware, HardwareConfig};
use aod_drivers::ur::UrDriver;
use aod_pipeline::config::{
    ArmBackend, CaptureBackend, DetectBackend, PipelineConfig, PipelineFile,
};
use aod_pipeline::launch::Hardware;
use aod_stages::config_file::{parse_toml, read_text};
use serde::Serialize;
use std::path::Path;

/// The outcome of one item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Reachable and usable.
    Ok,
    /// Not reachable or not usable.
    Fail,
    /// Nothing to check (a mock backend, or not configured).
    Skipped,
}

/// One checked item.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Item {
    /// `config`, `robot`, `camera`, `model` or `record`.
    pub item: &'static str,
    /// The outcome.
    pub outcome: Outcome,
    /// What was found (for `config`: the file, the field and what is wrong).
    pub detail: String,
}

/// A backend's name as the config file writes it.
fn name<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

fn item(item: &'static str, outcome: Outcome, detail: impl Into<String>) -> Item {
    Item {
        item,
        outcome,
        detail: detail.into(),
    }
}

/// What the preflight found: every item, and the loaded config when it has no problem.
pub struct Preflight {
    /// Every item, in the order config, robot, camera, model, record.
    pub items: Vec<Item>,
    /// The config and its hardware, when the `config` items passed.
    pub loaded: Option<(PipelineConfig, ConfiguredHardware)>,
}

impl Preflight {
    /// The items that failed.
    pub fn failures(&self) -> impl Iterator<Item = &Item> {
        self.items.iter().filter(|i| i.outcome == Outcome::Fail)
    }

    /// Whether every item passed or was skipped.
    pub fn ok(&self) -> bool {
        self.failures().next().is_none()
    }
}

/// Checks every item of the config at `path` (with the environment's iceoryx2 overrides
/// applied, as [`crate::cli::resolve::load`] does).
pub fn check(path: &Path) -> Preflight {
    let mut items = Vec::new();
    let file = path.display().to_string();
    // A file that cannot be read or parsed is the one problem there is to report.
    let parsed = read_text(path).and_then(|t| parse_toml::<PipelineFile>(&t, &file));
    let parsed = match parsed {
        Ok(p) => p,
        Err(e) => {
            items.push(item("config", Outcome::Fail, e.to_string()));
            return Preflight {
                items,
                loaded: None,
            };
        }
    };
    let base = path.parent().unwrap_or(Path::new("."));
    let config = PipelineConfig::from_file_all(parsed.clone(), path, base);
    let tables = HardwareConfig::from_file(&parsed, path);
    if let Err(problems) = &config {
        items.extend(
            problems
                .iter()
                .map(|e| item("config", Outcome::Fail, e.to_string())),
        );
    }
    if let Err(problems) = &tables {
        items.extend(
            problems
                .iter()
                .map(|e| item("config", Outcome::Fail, e.to_string())),
        );
    }
    let (mut config, tables) = match (config, tables) {
        (Ok(c), Ok(t)) => (c, t),
        (_, tables) => {
            // The camera's files and the model can still be tried from their own fields.
            items.push(check_camera_files(&parsed, base));
            items.push(match tables {
                Ok(t) => check_model(parsed.detect.backend, &t),
                Err(_) => item("model", Outcome::Skipped, "its table has a problem (above)"),
            });
            return Preflight {
                items,
                loaded: None,
            };
        }
    };
    items.push(item(
        "config",
        Outcome::Ok,
        format!("{file}: every field valid"),
    ));
    aod_pipeline::context::ipc_overrides_from_env(&mut config.file.ipc);
    let hardware = ConfiguredHardware::from_tables(tables);
    items.push(check_robot(&config, hardware.tables()));
    items.push(check_camera(&config, &hardware));
    items.push(check_model(config.file.detect.backend, hardware.tables()));
    items.push(check_record(&config));
    Preflight {
        items,
        loaded: Some((config, hardware)),
    }
}

/// The robot: the UR controller `[arm.ur]` names (no motion, nothing powered).
fn check_robot(config: &PipelineConfig, t: &HardwareConfig) -> Item {
    if config.file.arm.backend != ArmBackend::Ur {
        return item(
            "robot",
            Outcome::Skipped,
            format!(
                "arm backend \"{}\" (no robot)",
                name(&config.file.arm.backend)
            ),
        );
    }
    if t.mock_ur.is_some() {
        return item(
            "robot",
            Outcome::Skipped,
            "[arm.mock_ur]: an in-process mock UR controller (no robot)",
        );
    }
    let Some(cfg) = &t.ur else {
        return item(
            "robot",
            Outcome::Fail,
            "[arm] backend = \"ur\" needs [arm.ur]",
        );
    };
    match UrDriver::probe(cfg) {
        Ok(r) => {
            let [a, b, c, d] = r.controller_version;
            let remote = match r.remote_control {
                Some(true) => "remote control",
                Some(false) => "LOCAL control (switch to remote on the pendant)",
                None => "no remote mode",
            };
            // The calibration: the robot's hash, and whether it is the configured one.
            let (calibrated, calibration) = match (&r.kinematics, &cfg.kinematics_checksum) {
                (Ok(h), Some(want)) if h == want => {
                    (true, format!("calibration {h} (as configured)"))
                }
                (Ok(h), Some(want)) => (
                    false,
                    format!(
                        "calibration {h}, NOT kinematics_checksum {want} (another robot, or recalibrated)"
                    ),
                ),
                (Ok(h), None) => (
                    true,
                    format!("calibration {h} (kinematics_checksum not set)"),
                ),
                (Err(e), Some(_)) => (false, format!("calibration unreadable: {e}")),
                (Err(e), None) => (true, format!("calibration unreadable: {e}")),
            };
            let usable = r.remote_control != Some(false) && r.safety.allows_motion() && calibrated;
            item(
                "robot",
                if usable { Outcome::Ok } else { Outcome::Fail },
                format!(
                    "{}: controller {a}.{b}.{c}.{d}, robot mode {}, safety {:?}, {remote}, RTDE recipe {}, {calibration}",
                    cfg.host,
                    r.robot_mode.name(),
                    r.safety,
                    r.recipe_types.join(",")
                ),
            )
        }
        Err(e) => item("robot", Outcome::Fail, format!("{}: {e}", cfg.host)),
    }
}

/// The camera: the capture stage's frame source opens, as the stage will open it.
fn check_camera(config: &PipelineConfig, hardware: &ConfiguredHardware) -> Item {
    let c = &config.file.capture;
    match c.backend {
        CaptureBackend::Synthetic => item(
            "camera",
            Outcome::Skipped,
            "capture backend \"synthetic\" (no camera)",
        ),
        // Opening the device here would hold it from the capture stage for no gain.
        CaptureBackend::Realsense if cfg!(feature = "realsense") => item(
            "camera",
            Outcome::Ok,
            "realsense backend compiled; the capture stage opens the device at start",
        ),
        CaptureBackend::Realsense => item(
            "camera",
            Outcome::Fail,
            "realsense backend not compiled (build with --features realsense)",
        ),
        b => match hardware.frame_source(config) {
            Ok(source) => {
                let g = source.geometry();
                item(
                    "camera",
                    Outcome::Ok,
                    format!(
                        "capture backend \"{}\" opens: {}x{} frames",
                        name(&b),
                        g.width,
                        g.height
                    ),
                )
            }
            Err(e) => item(
                "camera",
                Outcome::Fail,
                format!("capture backend \"{}\": {e}", name(&b)),
            ),
        },
    }
}

/// The camera's file when the config as a whole did not load: the scene loads, the recording
/// is there.
fn check_camera_files(f: &PipelineFile, base: &Path) -> Item {
    let c = &f.capture;
    let file = match c.backend {
        CaptureBackend::Render => c.scene.as_ref(),
        CaptureBackend::Bag | CaptureBackend::Rosbag2 => c.bag.as_ref(),
        CaptureBackend::Mcap => c.mcap.as_ref(),
        CaptureBackend::Synthetic | CaptureBackend::Realsense | CaptureBackend::Ros2 => None,
    };
    let Some(file) = file.map(|p| base.join(p)) else {
        return item(
            "camera",
            Outcome::Skipped,
            "the config has a problem (above); no camera file to check",
        );
    };
    let found = if c.backend == CaptureBackend::Render {
        aod_hw_mocks::render::SceneConfig::load(&file)
            .map(|_| ())
            .map_err(|e| e.to_string())
    } else if file.exists() {
        Ok(())
    } else {
        Err(format!("{}: not found", file.display()))
    };
    match found {
        Ok(()) => item(
            "camera",
            Outcome::Ok,
            format!("{} is there", file.display()),
        ),
        Err(e) => item(
            "camera",
            Outcome::Fail,
            format!("capture backend \"{}\": {e}", name(&c.backend)),
        ),
    }
}

/// The model: ONNX Runtime found and the detector's model loaded, as the detect stage will.
fn check_model(backend: DetectBackend, t: &HardwareConfig) -> Item {
    let Some(cfg) = t
        .detector
        .as_ref()
        .filter(|_| backend == DetectBackend::Yolo)
    else {
        return item(
            "model",
            Outcome::Skipped,
            format!("detect backend \"{}\" names no model", name(&backend)),
        );
    };
    let path = cfg.model.display().to_string();
    match crate::hardware::load_detector(cfg) {
        Ok(d) => item(
            "model",
            Outcome::Ok,
            format!(
                "{path}: loads; input {:?}, {} classes, target {}",
                d.input_size(),
                d.names().len(),
                cfg.target_class
            ),
        ),
        Err(e) => {
            let e = e.to_string();
            // Most of the loader's errors name the model already.
            let detail = if e.contains(&path) {
                e
            } else {
                format!("{path}: {e}")
            };
            item("model", Outcome::Fail, detail)
        }
    }
}

/// The recording: its directory exists (the recorder creates the file).
fn check_record(config: &PipelineConfig) -> Item {
    let Some(file) = &config.file.record.file else {
        return item("record", Outcome::Skipped, "no [record] file");
    };
    match file.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) if !dir.is_dir() => item(
            "record",
            Outcome::Fail,
            format!(
                "{}: field `record.file`: directory {} does not exist",
                config.path.display(),
                dir.display()
            ),
        ),
        _ => item("record", Outcome::Ok, format!("{}", file.display())),
    }
}
