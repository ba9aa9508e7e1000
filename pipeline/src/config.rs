//! The pipeline configuration (`config/mock.toml` and friends): serde structs with
//! `deny_unknown_fields`, validated after parsing with errors that name the file and the
//! field. The scenario is referred to by a path relative to the config file.
//!
//! Environment overrides (for tests and parallel runs): `AOD_IPC_ROOT` replaces
//! `ipc.root`, `AOD_IPC_PREFIX` replaces `ipc.prefix`.

use aod_stages::config_file::{FileError, parse_toml, read_text};
use aod_stages::estimate::particle::ParticleFilterConfig;
use aod_stages::scenario::{Scenario, ScenarioError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Reading, parsing or a field's value (names the file and the field).
    #[error(transparent)]
    File(#[from] FileError),
    /// The scenario the config names is bad.
    #[error("{file}: field `scenario`: {source}")]
    Scenario {
        /// The config file.
        file: String,
        /// The scenario's error (names the scenario file and its field).
        source: ScenarioError,
    },
}

/// Where the iceoryx2 resources live: isolate runs (and tests) by root and prefix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// iceoryx2's root directory (node and service files).
    #[serde(default = "default_root")]
    pub root: PathBuf,
    /// iceoryx2's prefix of every shared-memory object (`/dev/shm/<prefix>...`).
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// The prefix of every service name (`<service_prefix>/frame`, ...).
    #[serde(default = "default_service_prefix")]
    pub service_prefix: String,
    /// How often an idle stage publishes a heartbeat, milliseconds.
    #[serde(default = "default_heartbeat_ms")]
    pub heartbeat_ms: u64,
    /// How the stages are connected (`aod bench` compares them; `aod run` speaks
    /// `iceoryx2` only).
    #[serde(default)]
    pub transport: TransportKind,
}

/// How the stage processes are connected (`[ipc] transport`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TransportKind {
    /// iceoryx2 shared memory, written in place: zero-copy.
    #[default]
    Iceoryx2,
    /// iceoryx2, but every slice is filled into a buffer and then copied into the sample.
    Iceoryx2Memcpy,
    /// Unix domain sockets, serialised and copied ([`crate::uds`]).
    Uds,
}

impl TransportKind {
    /// The name reports use (`zero-copy`, `iceoryx2-memcpy`, `uds-copy`).
    pub fn label(self) -> &'static str {
        match self {
            TransportKind::Iceoryx2 => "zero-copy",
            TransportKind::Iceoryx2Memcpy => "iceoryx2-memcpy",
            TransportKind::Uds => "uds-copy",
        }
    }
}

fn default_root() -> PathBuf {
    PathBuf::from("/tmp/aod-iceoryx2/")
}
fn default_prefix() -> String {
    "aod_".into()
}
fn default_service_prefix() -> String {
    "aod".into()
}
fn default_heartbeat_ms() -> u64 {
    200
}

impl Default for IpcConfig {
    fn default() -> Self {
        IpcConfig {
            root: default_root(),
            prefix: default_prefix(),
            service_prefix: default_service_prefix(),
            heartbeat_ms: default_heartbeat_ms(),
            transport: TransportKind::default(),
        }
    }
}

/// How a stage process is hosted: its deadline and real-time settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostConfig {
    /// Processing budget per input, milliseconds; an overrun counts as a deadline miss
    /// (absent: the stage's default).
    #[serde(default)]
    pub deadline_ms: Option<f64>,
    /// CPUs to pin the stage to (empty: no pinning).
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// SCHED_FIFO priority 1..=99 (0: the normal scheduler).
    #[serde(default)]
    pub rt_priority: u8,
}

/// The capture backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CaptureBackend {
    /// A cheap synthetic pattern written straight into the loaned sample.
    Synthetic,
    /// The scene renderer (`aod_hw_mocks::render`): `capture.scene` names the scene file.
    Render,
    /// An Intel RealSense camera (needs the `realsense` cargo feature).
    Realsense,
    /// Recorded frames: `capture.replay` names the recording's directory.
    Replay,
}

/// `[capture]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureConfig {
    /// The frame source.
    pub backend: CaptureBackend,
    /// Width, pixels.
    #[serde(default = "default_width")]
    pub width: u32,
    /// Height, pixels.
    #[serde(default = "default_height")]
    pub height: u32,
    /// Horizontal field of view, degrees.
    #[serde(default = "default_hfov")]
    pub hfov_deg: f64,
    /// The scene file of the `render` backend, relative to the config file.
    #[serde(default)]
    pub scene: Option<PathBuf>,
    /// The recording directory of the `replay` backend, relative to the config file.
    #[serde(default)]
    pub replay: Option<PathBuf>,
    /// Frame rate of the `realsense` backend.
    #[serde(default)]
    pub fps: Option<usize>,
    /// Serial number of the `realsense` camera to use (any when absent).
    #[serde(default)]
    pub serial: Option<String>,
    /// Hosting.
    #[serde(default)]
    pub host: HostConfig,
}

fn default_width() -> u32 {
    1280
}
fn default_height() -> u32 {
    720
}
fn default_hfov() -> f64 {
    69.0
}

/// The detector backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DetectBackend {
    /// The paper's numerical sensor on the scenario, driven by the pose in the frame header.
    Oracle,
    /// YOLO on ONNX Runtime (`aod_stages::detect`): needs `[detect.detector]`.
    Yolo,
}

/// `[detect]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectConfig {
    /// The detector.
    pub backend: DetectBackend,
    /// The YOLO detector (`yolo` backend); its paths are relative to the config file.
    #[serde(default)]
    pub detector: Option<aod_stages::detect::DetectorConfig>,
    /// Hosting.
    #[serde(default)]
    pub host: HostConfig,
}

/// `[estimate]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimateConfig {
    /// Number of particles (absent: the scenario's, else 10 000).
    #[serde(default)]
    pub particles: Option<usize>,
    /// Resample when ESS falls under this fraction of N.
    #[serde(default = "default_ess_fraction")]
    pub ess_threshold_fraction: f64,
    /// Metropolis–Hastings moves after each resampling.
    #[serde(default = "default_mh_steps")]
    pub mh_steps: usize,
    /// Hosting.
    #[serde(default)]
    pub host: HostConfig,
}

fn default_ess_fraction() -> f64 {
    0.5
}
fn default_mh_steps() -> usize {
    1
}

/// `[plan]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanConfig {
    /// The planner (`dcee`, `mpc`, `entropy`, ...).
    #[serde(default = "default_planner")]
    pub planner: String,
    /// The planner's variant (`expected`, `nominal`, `sampled` for DCEE).
    #[serde(default)]
    pub variant: Option<String>,
    /// `allow` (default: all five actions, `stay` included) or `forbid` (the best-scoring
    /// neighbour not visited yet, as `aod study` does by default). A restarted plan stage
    /// starts with an empty visited set.
    #[serde(default)]
    pub revisit: aod_stages::plan::Revisit,
    /// Hosting.
    #[serde(default)]
    pub host: HostConfig,
}

fn default_planner() -> String {
    "dcee".into()
}

/// The arm backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ArmBackend {
    /// The kinematic mock: every move takes `move_time_ms`.
    Kinematic,
    /// A UR e-Series controller through the UR client: needs `[arm.ur]`; with
    /// `[arm.mock_ur]` the controller is an in-process mock (no robot).
    Ur,
}

/// `[arm]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// The robot.
    pub backend: ArmBackend,
    /// Time of one move (kinematic mock), milliseconds.
    #[serde(default = "default_move_ms")]
    pub move_time_ms: f64,
    /// How often the driver is polled while moving, milliseconds.
    #[serde(default = "default_poll_ms")]
    pub poll_ms: f64,
    /// Accepted distance of a target from the hemisphere, in the scenario's unit.
    #[serde(default = "default_tolerance")]
    pub workspace_tolerance: f64,
    /// The UR client (`ur` backend).
    #[serde(default)]
    pub ur: Option<aod_stages::ur::UrConfig>,
    /// An in-process mock UR controller for the `ur` backend (`aod_hw_mocks::ur_mock::
    /// MockUrConfig`; checked by the hardware when the arm stage starts and by `aod run`).
    #[serde(default)]
    pub mock_ur: Option<toml::Table>,
    /// Hosting.
    #[serde(default)]
    pub host: HostConfig,
}

fn default_move_ms() -> f64 {
    200.0
}
fn default_poll_ms() -> f64 {
    2.0
}
fn default_tolerance() -> f64 {
    0.05
}

/// When the supervisor restarts a stage that exited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: a stage that exits ends the run with an error.
    Never,
    /// When it exits with an error or a signal.
    OnFailure,
    /// Whenever it exits before the run ends.
    Always,
}

/// `[supervisor]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Restart policy of every stage.
    #[serde(default = "default_restart")]
    pub restart: RestartPolicy,
    /// Restarts allowed per stage in one run.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// First restart delay, milliseconds; doubles with every restart of the same stage.
    #[serde(default = "default_backoff_ms")]
    pub backoff_ms: u64,
    /// How long stages get to exit after SIGTERM before SIGKILL, milliseconds.
    #[serde(default = "default_stop_ms")]
    pub stop_timeout_ms: u64,
    /// The run fails when no step completes for this long, milliseconds.
    #[serde(default = "default_stall_ms")]
    pub stall_timeout_ms: u64,
    /// A stage that sends no heartbeat for this long is hung: it is killed (and restarted by
    /// the policy), milliseconds.
    #[serde(default = "default_heartbeat_timeout_ms")]
    pub heartbeat_timeout_ms: u64,
    /// Restarts allowed per stage within `restart_window_ms` (0: `max_restarts` per run).
    #[serde(default)]
    pub restart_window_ms: u64,
}

fn default_restart() -> RestartPolicy {
    RestartPolicy::OnFailure
}
fn default_max_restarts() -> u32 {
    3
}
fn default_backoff_ms() -> u64 {
    200
}
fn default_stop_ms() -> u64 {
    3000
}
fn default_stall_ms() -> u64 {
    30_000
}
fn default_heartbeat_timeout_ms() -> u64 {
    5_000
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig {
            restart: default_restart(),
            max_restarts: default_max_restarts(),
            backoff_ms: default_backoff_ms(),
            stop_timeout_ms: default_stop_ms(),
            stall_timeout_ms: default_stall_ms(),
            heartbeat_timeout_ms: default_heartbeat_timeout_ms(),
            restart_window_ms: 0,
        }
    }
}

/// A pipeline config file as written on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineFile {
    /// The scenario file, relative to this file.
    pub scenario: PathBuf,
    /// Seed of every random draw (sensor, filter, planner).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The run ends after this many measurements at the latest.
    pub max_steps: u64,
    /// Whether the run ends when a measured confidence reaches the scenario's threshold
    /// (`false`: always run `max_steps`, e.g. to measure latency).
    #[serde(default = "default_true")]
    pub stop_at_target: bool,
    /// Shared memory.
    #[serde(default)]
    pub ipc: IpcConfig,
    /// The supervisor.
    #[serde(default)]
    pub supervisor: SupervisorConfig,
    /// The capture stage.
    pub capture: CaptureConfig,
    /// The detect stage.
    pub detect: DetectConfig,
    /// The estimate stage.
    pub estimate: EstimateConfig,
    /// The plan stage.
    pub plan: PlanConfig,
    /// The arm stage.
    pub arm: ArmConfig,
    /// The fault plan (`[[faults]]`, see `crate::fault`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<crate::fault::FaultEntry>,
}

fn default_true() -> bool {
    true
}

fn default_seed() -> u64 {
    1
}

/// A loaded and validated pipeline configuration.
#[derive(Debug, Clone)]
pub struct PipelineConfig {
    /// As read (with environment overrides applied).
    pub file: PipelineFile,
    /// Where it was read from (absolute when possible).
    pub path: PathBuf,
    /// The scenario it names.
    pub scenario: Scenario,
}

fn invalid(file: &str, field: &str, message: impl Into<String>) -> ConfigError {
    FileError::invalid(file, field, message).into()
}

fn check_host(file: &str, stage: &str, h: &HostConfig) -> Result<(), ConfigError> {
    if let Some(d) = h.deadline_ms
        && !(d.is_finite() && d > 0.0)
    {
        return Err(invalid(
            file,
            &format!("{stage}.host.deadline_ms"),
            format!("must be positive, got {d}"),
        ));
    }
    if h.rt_priority > 99 {
        return Err(invalid(
            file,
            &format!("{stage}.host.rt_priority"),
            format!("must be 0..=99, got {}", h.rt_priority),
        ));
    }
    if let Some(c) = h.cpus.iter().find(|c| **c >= 1024) {
        return Err(invalid(
            file,
            &format!("{stage}.host.cpus"),
            format!("CPU {c} is out of range"),
        ));
    }
    Ok(())
}

fn positive(file: &str, field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(file, field, format!("must be positive, got {v}")))
    }
}

impl PipelineConfig {
    /// Reads, overrides from the environment, and validates a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let mut parsed: PipelineFile = parse_toml(&read_text(path)?, &file)?;
        if let Some(root) = std::env::var_os("AOD_IPC_ROOT") {
            parsed.ipc.root = PathBuf::from(root);
        }
        if let Ok(prefix) = std::env::var("AOD_IPC_PREFIX") {
            parsed.ipc.prefix = prefix;
        }
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_file(parsed, path, base)
    }

    /// Validates a parsed file; `base` is the directory relative paths start from.
    pub fn from_file(f: PipelineFile, path: &Path, base: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let scenario_path = base.join(&f.scenario);
        let scenario = Scenario::load(&scenario_path).map_err(|source| ConfigError::Scenario {
            file: file.clone(),
            source,
        })?;
        if f.max_steps == 0 {
            return Err(invalid(&file, "max_steps", "must be at least 1"));
        }
        let ipc = &f.ipc;
        let prefix_ok = !ipc.prefix.is_empty()
            && ipc.prefix.len() <= 32
            && ipc
                .prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !prefix_ok {
            return Err(invalid(
                &file,
                "ipc.prefix",
                format!(
                    "must be 1..=32 characters of [A-Za-z0-9_-], got {:?}",
                    ipc.prefix
                ),
            ));
        }
        let svc_ok = !ipc.service_prefix.is_empty()
            && ipc.service_prefix.len() <= 64
            && ipc
                .service_prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_-/.".contains(&b));
        if !svc_ok {
            return Err(invalid(
                &file,
                "ipc.service_prefix",
                format!(
                    "must be 1..=64 characters of [A-Za-z0-9_-/.], got {:?}",
                    ipc.service_prefix
                ),
            ));
        }
        if !ipc.root.is_absolute() {
            return Err(invalid(
                &file,
                "ipc.root",
                format!("must be an absolute path, got {}", ipc.root.display()),
            ));
        }
        if ipc.heartbeat_ms == 0 {
            return Err(invalid(&file, "ipc.heartbeat_ms", "must be at least 1"));
        }
        let c = &f.capture;
        if !(1..=8192).contains(&c.width) {
            return Err(invalid(&file, "capture.width", "must be 1..=8192"));
        }
        if !(1..=8192).contains(&c.height) {
            return Err(invalid(&file, "capture.height", "must be 1..=8192"));
        }
        if !(c.hfov_deg > 0.0 && c.hfov_deg < 180.0) {
            return Err(invalid(&file, "capture.hfov_deg", "must be in (0, 180)"));
        }
        match c.backend {
            CaptureBackend::Render if c.scene.is_none() => {
                return Err(invalid(
                    &file,
                    "capture.scene",
                    "the render backend needs a scene file",
                ));
            }
            CaptureBackend::Replay if c.replay.is_none() => {
                return Err(invalid(
                    &file,
                    "capture.replay",
                    "the replay backend needs a recording directory",
                ));
            }
            _ => {}
        }
        if f.detect.backend == DetectBackend::Yolo {
            match &f.detect.detector {
                None => {
                    return Err(invalid(
                        &file,
                        "detect.detector",
                        "the yolo backend needs a [detect.detector] table",
                    ));
                }
                Some(d) => {
                    d.validate()
                        .map_err(|e| invalid(&file, "detect.detector", e.to_string()))?;
                }
            }
        }
        if f.arm.backend == ArmBackend::Ur {
            match &f.arm.ur {
                None => {
                    return Err(invalid(
                        &file,
                        "arm.ur",
                        "the ur backend needs an [arm.ur] table",
                    ));
                }
                Some(u) => {
                    u.validate()
                        .map_err(|e| invalid(&file, "arm.ur", e.to_string()))?;
                }
            }
        }
        if f.estimate.particles == Some(0) {
            return Err(invalid(&file, "estimate.particles", "must be at least 1"));
        }
        let ess = f.estimate.ess_threshold_fraction;
        if !(ess > 0.0 && ess <= 1.0) {
            return Err(invalid(
                &file,
                "estimate.ess_threshold_fraction",
                format!("must be in (0, 1], got {ess}"),
            ));
        }
        if aod_stages::plan::build(&f.plan.planner, f.plan.variant.as_deref(), f.seed).is_err() {
            let field = if f.plan.variant.is_some() {
                "plan.variant"
            } else {
                "plan.planner"
            };
            return Err(invalid(
                &file,
                field,
                format!(
                    "unknown planner {:?} (variant {:?})",
                    f.plan.planner, f.plan.variant
                ),
            ));
        }
        let a = &f.arm;
        if !(a.move_time_ms.is_finite() && a.move_time_ms >= 0.0) {
            return Err(invalid(&file, "arm.move_time_ms", "must be >= 0"));
        }
        positive(&file, "arm.poll_ms", a.poll_ms)?;
        positive(&file, "arm.workspace_tolerance", a.workspace_tolerance)?;
        for (name, h) in [
            ("capture", &f.capture.host),
            ("detect", &f.detect.host),
            ("estimate", &f.estimate.host),
            ("plan", &f.plan.host),
            ("arm", &f.arm.host),
        ] {
            check_host(&file, name, h)?;
        }
        let s = &f.supervisor;
        if s.stop_timeout_ms == 0 {
            return Err(invalid(
                &file,
                "supervisor.stop_timeout_ms",
                "must be at least 1",
            ));
        }
        if s.stall_timeout_ms == 0 {
            return Err(invalid(
                &file,
                "supervisor.stall_timeout_ms",
                "must be at least 1",
            ));
        }
        if s.heartbeat_timeout_ms <= f.ipc.heartbeat_ms {
            return Err(invalid(
                &file,
                "supervisor.heartbeat_timeout_ms",
                format!("must exceed ipc.heartbeat_ms ({})", f.ipc.heartbeat_ms),
            ));
        }
        for (i, e) in f.faults.iter().enumerate() {
            if let Err(e) = e.fault() {
                return Err(invalid(&file, &format!("faults[{i}]"), e.to_string()));
            }
        }
        let mut f = f;
        f.capture.scene = f.capture.scene.map(|p| base.join(p));
        f.capture.replay = f.capture.replay.map(|p| base.join(p));
        if let Some(d) = &mut f.detect.detector {
            d.resolve_paths(base);
        }
        let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        Ok(PipelineConfig {
            file: f,
            path,
            scenario,
        })
    }

    /// The particle filter's configuration.
    pub fn filter_config(&self) -> ParticleFilterConfig {
        let e = &self.file.estimate;
        ParticleFilterConfig {
            particles: e
                .particles
                .or(self.scenario.file.particles)
                .unwrap_or(10_000),
            ess_threshold_fraction: e.ess_threshold_fraction,
            mh_steps: e.mh_steps,
            seed: self.file.seed,
        }
    }

    /// The frame geometry.
    pub fn frame_geometry(&self) -> Option<aod_stages::stage::capture::FrameGeometry> {
        let c = &self.file.capture;
        aod_stages::stage::capture::FrameGeometry::new(c.width, c.height, c.hfov_deg)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> PipelineConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config")
            .join(name);
        PipelineConfig::load(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn shipped_configs_load() {
        let pixels = shipped("mock.toml");
        assert_eq!(pixels.scenario.name(), "s1-render");
        assert_eq!(pixels.file.capture.backend, CaptureBackend::Render);
        assert_eq!(pixels.file.detect.backend, DetectBackend::Yolo);
        assert!(
            pixels
                .file
                .detect
                .detector
                .as_ref()
                .unwrap()
                .model
                .is_file()
        );
        let m = shipped("mock-oracle.toml");
        assert_eq!(m.scenario.name(), "s1");
        assert_eq!((m.file.capture.width, m.file.capture.height), (1280, 720));
        assert_eq!(m.frame_geometry().unwrap().len(), 1280 * 720 * 5);
        assert_eq!(m.file.supervisor.restart, RestartPolicy::OnFailure);
        assert!(m.file.stop_at_target);
        assert_eq!(m.filter_config().particles, 10_000);
        let c = shipped("cell.toml");
        assert_eq!(c.file.capture.backend, CaptureBackend::Realsense);
        assert_eq!(c.file.detect.backend, DetectBackend::Yolo);
        assert_eq!(c.file.arm.backend, ArmBackend::Ur);
        assert!(c.file.detect.detector.as_ref().unwrap().model.is_absolute());
        assert!(c.file.arm.ur.is_some());
        assert_eq!(m.file.plan.revisit, aod_stages::plan::Revisit::Allow);
        let b = shipped("bench.toml");
        assert!(!b.file.stop_at_target);
        assert_ne!(b.file.ipc.prefix, m.file.ipc.prefix);
    }

    fn error(edit: impl FnOnce(&mut toml::Table)) -> String {
        let dir = tempfile::tempdir().unwrap();
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/mock-oracle.toml");
        let mut t: toml::Table = toml::from_str(&std::fs::read_to_string(&src).unwrap()).unwrap();
        let scenario = src.parent().unwrap().join("scenarios/s1.toml");
        t.insert("scenario".into(), scenario.display().to_string().into());
        edit(&mut t);
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
        match PipelineConfig::load(&path) {
            Ok(_) => panic!("accepted: {t:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn bad_configs_name_the_file_and_the_field() {
        let table = |t: &mut toml::Table, k: &str| t[k].as_table_mut().unwrap().clone();
        let e = error(|t| {
            t.insert("bogus".into(), 1.into());
        });
        assert!(e.contains("bad.toml") && e.contains("bogus"), "{e}");
        let e = error(|t| {
            t.insert("max_steps".into(), 0.into());
        });
        assert!(e.contains("`max_steps`"), "{e}");
        let e = error(|t| {
            let mut a = table(t, "arm");
            a.insert("move_time_ms".into(), (-1.0).into());
            t.insert("arm".into(), a.into());
        });
        assert!(e.contains("`arm.move_time_ms`"), "{e}");
        let e = error(|t| {
            let mut p = table(t, "plan");
            p.insert("planner".into(), "magic".into());
            t.insert("plan".into(), p.into());
        });
        assert!(e.contains("`plan.planner`"), "{e}");
        let e = error(|t| {
            let mut p = table(t, "plan");
            p.insert("revisit".into(), "sometimes".into());
            t.insert("plan".into(), p.into());
        });
        assert!(e.contains("revisit") && e.contains("sometimes"), "{e}");
        let e = error(|t| {
            let mut c = table(t, "capture");
            c.insert("backend".into(), "realsense9".into());
            t.insert("capture".into(), c.into());
        });
        assert!(e.contains("backend"), "{e}");
        let e = error(|t| {
            let mut c = table(t, "capture");
            let mut h = c["host"].as_table().unwrap().clone();
            h.insert("rt_priority".into(), 120.into());
            c.insert("host".into(), h.into());
            t.insert("capture".into(), c.into());
        });
        assert!(e.contains("`capture.host.rt_priority`"), "{e}");
        let e = error(|t| {
            let mut i = table(t, "ipc");
            i.insert("root".into(), "relative/dir".into());
            t.insert("ipc".into(), i.into());
        });
        assert!(e.contains("`ipc.root`"), "{e}");
        let e = error(|t| {
            t.insert("scenario".into(), "/no/such/scenario.toml".into());
        });
        assert!(
            e.contains("`scenario`") && e.contains("scenario.toml"),
            "{e}"
        );
        let e = error(|t| {
            let mut s = table(t, "estimate");
            s.insert("ess_threshold_fraction".into(), 1.5.into());
            t.insert("estimate".into(), s.into());
        });
        assert!(e.contains("`estimate.ess_threshold_fraction`"), "{e}");
    }
}
