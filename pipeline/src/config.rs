//! The pipeline configuration (`config/mock.toml` and friends): serde structs with
//! `deny_unknown_fields`; each section checks itself ([`Validate`]) and names its field, the
//! loader adds the file. The scenario is referred to by a path relative to the config file.
//!
//! The pipeline knows no hardware: the backends' own tables (`[arm.ur]`, `[arm.mock_ur]`,
//! `[capture.realsense]`, `[detect.detector]`) are carried as written and parsed into their
//! owners' types by whoever wires the hardware (the CLI's `hardware` module).

use crate::fault::Fault;
use aod_stages::config_file::{FieldError, FileError, Validate, parse_toml, read_text};
use aod_stages::filter::particle::ParticleFilterConfig;
use aod_stages::scenario::{Scenario, ScenarioError};
use nalgebra::Isometry3;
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

/// How a stage process is hosted: its processing deadline. (Its CPUs and priority are the
/// run's, in [`RtConfig`].)
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostConfig {
    /// Processing budget per input, milliseconds; an overrun counts as a deadline miss
    /// (absent: the stage's default).
    #[serde(default)]
    pub deadline_ms: Option<f64>,
}

/// `[rt]`: the real-time settings `aod run`, `aod stage` and `aod bench` share. Each one
/// that the process is not permitted falls back (see [`crate::rt::decide`]) with one warning
/// naming the missing capability; the run goes on.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtConfig {
    /// SCHED_FIFO priority of the arm stage; each stage downstream gets one more (capture
    /// +1, detect +2, estimate +3, plan +4), so a stage preempts its producer as soon as its
    /// input arrives on a shared core. 0: the normal scheduler. At most 95.
    #[serde(default)]
    pub priority: u8,
    /// The CPUs each stage is pinned to (`[rt.cpus]`).
    #[serde(default)]
    pub cpus: StageCpus,
    /// Hold every CPU's wake-up latency at most this many microseconds while the run lasts
    /// (PM QoS, `/dev/cpu_dma_latency`; 0 keeps idle CPUs polling). Absent: idle states
    /// are left alone.
    #[serde(default)]
    pub cpu_dma_latency_us: Option<u32>,
    /// Lock every stage process's memory (`mlockall`), so no page fault stalls a step.
    #[serde(default)]
    pub mlockall: bool,
}

/// `[rt.cpus]`: CPU sets per stage; a stage not named takes `default` (empty: unpinned).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageCpus {
    /// The CPUs of every stage not named below.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub default: Vec<usize>,
    /// The arm stage's CPUs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm: Option<Vec<usize>>,
    /// The capture stage's CPUs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture: Option<Vec<usize>>,
    /// The detect stage's CPUs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detect: Option<Vec<usize>>,
    /// The estimate stage's CPUs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<Vec<usize>>,
    /// The plan stage's CPUs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<Vec<usize>>,
}

impl StageCpus {
    /// Every stage on `cpus`.
    pub fn all(cpus: Vec<usize>) -> Self {
        StageCpus {
            default: cpus,
            ..StageCpus::default()
        }
    }

    /// The CPUs of `stage` (empty: unpinned).
    pub fn of(&self, stage: crate::msg::StageId) -> &[usize] {
        use crate::msg::StageId;
        let own = match stage {
            StageId::Arm => &self.arm,
            StageId::Capture => &self.capture,
            StageId::Detect => &self.detect,
            StageId::Estimate => &self.estimate,
            StageId::Plan => &self.plan,
        };
        own.as_deref().unwrap_or(&self.default)
    }
}

impl RtConfig {
    /// The SCHED_FIFO priority of `stage` (0: normal scheduler): the arm's `priority`, one
    /// more per stage downstream.
    pub fn priority_of(&self, stage: crate::msg::StageId) -> u8 {
        use crate::msg::StageId;
        if self.priority == 0 {
            return 0;
        }
        let offset = match stage {
            StageId::Arm => 0,
            StageId::Capture => 1,
            StageId::Detect => 2,
            StageId::Estimate => 3,
            StageId::Plan => 4,
        };
        self.priority.saturating_add(offset)
    }

    /// Whether the section asks for anything.
    pub fn any(&self) -> bool {
        self.priority > 0
            || self.mlockall
            || self.cpu_dma_latency_us.is_some()
            || crate::msg::StageId::ALL
                .iter()
                .any(|s| !self.cpus.of(*s).is_empty())
    }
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
    /// A RealSense recording (ROS 1 `.bag` from librealsense's recorder): `capture.bag` names
    /// the file; its recorded intrinsics and depth units replace `hfov_deg`'s.
    Bag,
    /// A ROS 2 bag (`.db3`, the MCAP ROS 2 profile, or a rosbag2 directory): `capture.bag`
    /// names it; `[capture.rosbag2]` names its topics when their names do not say which is
    /// which (`aod_drivers::rosbag2`). Its recorded intrinsics and depth units replace
    /// `hfov_deg`'s.
    Rosbag2,
    /// A camera a ROS 2 driver owns (`realsense2_camera`), heard over DDS:
    /// `[capture.ros2]` names its topics (`aod_drivers::ros2::Ros2Camera`).
    Ros2,
    /// An AOD recording (`aod run --record FILE.mcap`, `aod collect --record FILE.mcap`):
    /// `capture.mcap` names the file; its frames are played one per step, so a new detector
    /// can be compared on a recorded run. (The old frame folders of the `replay` backend are
    /// gone: MCAP is the one recording format.)
    Mcap,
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
    /// Horizontal field of view, degrees: the `synthetic` camera's; the `render` backend
    /// refuses a value other than its scene's `camera.hfov_deg`; `realsense`, `bag` and
    /// `mcap` take the device's or the recording's intrinsics instead.
    #[serde(default = "default_hfov")]
    pub hfov_deg: f64,
    /// The scene file of the `render` backend, relative to the config file.
    #[serde(default)]
    pub scene: Option<PathBuf>,
    /// The bag of the `bag` (ROS 1 `.bag`) and `rosbag2` (`.db3`, `.mcap`, a rosbag2
    /// directory) backends, relative to the config file.
    #[serde(default)]
    pub bag: Option<PathBuf>,
    /// `[capture.rosbag2]`: the `rosbag2` backend's own table
    /// (`aod_drivers::rosbag2::Rosbag2Config`: topics, depth units).
    #[serde(default)]
    pub rosbag2: Option<toml::Table>,
    /// `[capture.ros2]`: the `ros2` backend's own table
    /// (`aod_drivers::ros2::Ros2CameraConfig`: domain, topics, depth units, timeout).
    #[serde(default)]
    pub ros2: Option<toml::Table>,
    /// The MCAP recording of the `mcap` backend, relative to the config file.
    #[serde(default)]
    pub mcap: Option<PathBuf>,
    /// `[capture.realsense]`: the RealSense backend's own table
    /// (`aod_drivers::realsense::RealSenseConfig`).
    #[serde(default)]
    pub realsense: Option<toml::Table>,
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
    /// YOLO on ONNX Runtime (`aod_stages::yolo`): needs `[detect.detector]`.
    Yolo,
}

/// `[detect]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectConfig {
    /// The detector.
    pub backend: DetectBackend,
    /// `[detect.detector]`: the YOLO backend's own table (`aod_stages::yolo::DetectorConfig`;
    /// its paths are relative to the config file).
    #[serde(default)]
    pub detector: Option<toml::Table>,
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
    pub revisit: aod_stages::planner::Revisit,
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
    /// Accepted distance of the camera from the hemisphere, in the scenario's unit.
    #[serde(default = "default_tolerance")]
    pub workspace_tolerance: f64,
    /// `[arm.hand_eye]`: the camera's pose in the TCP frame (*camera → TCP*), as a hand–eye
    /// calibration gives it. Every backend uses it: a viewpoint's camera pose becomes the
    /// commanded TCP pose `T_base_cam · hand_eye⁻¹`, a frame's TCP pose becomes the camera
    /// pose `T_base_tcp · hand_eye`. Default: the camera at the TCP.
    #[serde(default)]
    pub hand_eye: aod_stages::pose::HandEye,
    /// `[arm.ur]`: the UR client's own table (`aod_stages::ur::UrConfig`).
    #[serde(default)]
    pub ur: Option<toml::Table>,
    /// `[arm.mock_ur]`: an in-process mock UR controller for the `ur` backend
    /// (`aod_hw_mocks::ur_mock::MockUrConfig`).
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

/// `[record]`: `aod run` records every message of the run into an MCAP file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordConfig {
    /// The MCAP file, relative to the config file (absent: no recording).
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// Record the frame of every `every`-th step (0: no frames; absent: every frame).
    #[serde(default)]
    pub every: Option<u64>,
    /// What the file holds and how (`aod run --record-profile` overrides it).
    #[serde(default)]
    pub profile: RecordProfile,
}

/// `[record] profile`: the layout of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RecordProfile {
    /// Foxglove's well-known schemas (protobuf) and AOD's JSON records: every field of every
    /// message, what `aod replay` and the `mcap` capture backend read.
    #[default]
    Foxglove,
    /// The MCAP ROS 2 profile: the ROS 2 publisher's topics as CDR with `ros2msg` schemas,
    /// what `ros2 bag play` plays (docs/recording.md).
    Ros2,
}

impl RecordProfile {
    /// Its name in a config and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            RecordProfile::Foxglove => "foxglove",
            RecordProfile::Ros2 => "ros2",
        }
    }
}

impl std::str::FromStr for RecordProfile {
    type Err = String;

    /// `foxglove` or `ros2` (what `--record-profile` takes).
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "foxglove" => Ok(RecordProfile::Foxglove),
            "ros2" => Ok(RecordProfile::Ros2),
            _ => Err(format!("unknown profile `{s}`: `foxglove` or `ros2`")),
        }
    }
}

/// `[bridge]`: `aod run` starts `aod bridge`, which publishes the run on Zenoh under
/// `aod/<cell>/<service>` (docs/remote.md). Nothing from the network reaches a stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    /// The cell's name, the second segment of every key (`aod/<cell>/...`): letters, digits,
    /// `-` and `_`.
    pub cell: String,
    /// Peer (talks to other peers and routers directly) or client (through a router).
    #[serde(default)]
    pub mode: BridgeMode,
    /// Endpoints to connect to (`tcp/HOST:PORT`: a router, or a peer listening there).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints to listen on (`tcp/HOST:PORT`; peer mode only). Nothing is listened on
    /// unless named here, and multicast scouting is off: the bridge reaches only the
    /// addresses the config names.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Small messages waiting for the network at most; more are dropped and counted.
    #[serde(default = "default_bridge_queue")]
    pub queue: usize,
    /// Sub-sampled compressed frames (absent: none).
    #[serde(default)]
    pub frames: BridgeFrames,
}

/// `[bridge] mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BridgeMode {
    /// A Zenoh peer: works on loopback without a router.
    #[default]
    Peer,
    /// A Zenoh client: needs a router in `connect`.
    Client,
}

/// How the bridge compresses the frames it publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameCompression {
    /// No frames.
    #[default]
    Off,
    /// JPEG (quality 80) of the colour image.
    Jpeg,
    /// PNG (lossless) of the colour image.
    Png,
}

/// `[bridge.frames]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeFrames {
    /// Publish the frame of every `every`-th step.
    #[serde(default = "default_bridge_every")]
    pub every: u64,
    /// Compression (`off`: no frames).
    #[serde(default)]
    pub compression: FrameCompression,
}

impl Default for BridgeFrames {
    fn default() -> Self {
        BridgeFrames {
            every: default_bridge_every(),
            compression: FrameCompression::Off,
        }
    }
}

fn default_bridge_queue() -> usize {
    256
}

fn default_bridge_every() -> u64 {
    10
}

/// Whether `e` is an endpoint the bridge can use: `tcp/HOST:PORT` (TCP is the one Zenoh
/// transport AOD builds), the port a number.
fn tcp_endpoint(e: &str) -> bool {
    let Some(addr) = e.strip_prefix("tcp/") else {
        return false;
    };
    // Zenoh endpoints may carry `#config` or `?metadata` after the address.
    let addr = addr.split(['#', '?']).next().unwrap_or("");
    match addr.rsplit_once(':') {
        Some((host, port)) => !host.is_empty() && port.parse::<u16>().is_ok(),
        None => false,
    }
}

impl Validate for BridgeConfig {
    fn validate(&self) -> Result<(), FieldError> {
        let ok = |c: char| c.is_ascii_alphanumeric() || c == '-' || c == '_';
        if self.cell.is_empty() || !self.cell.chars().all(ok) {
            return Err(FieldError::new(
                "cell",
                format!(
                    "must be letters, digits, `-` or `_` (a key segment), got {:?}",
                    self.cell
                ),
            ));
        }
        for (field, list) in [("connect", &self.connect), ("listen", &self.listen)] {
            if let Some(bad) = list.iter().find(|e| !tcp_endpoint(e)) {
                return Err(FieldError::new(
                    field,
                    format!("`{bad}` is not a tcp/HOST:PORT endpoint"),
                ));
            }
        }
        match self.mode {
            BridgeMode::Client if self.connect.is_empty() => {
                return Err(FieldError::new(
                    "connect",
                    "client mode needs a router endpoint to connect to",
                ));
            }
            BridgeMode::Client if !self.listen.is_empty() => {
                return Err(FieldError::new("listen", "a client listens on nothing"));
            }
            BridgeMode::Peer if self.connect.is_empty() && self.listen.is_empty() => {
                return Err(FieldError::new(
                    "listen",
                    "a peer needs an endpoint to listen on or connect to (none is chosen for it)",
                ));
            }
            _ => {}
        }
        at_least_one("queue", self.queue as u64)?;
        at_least_one("frames.every", self.frames.every)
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
    /// Recording the run (`[record]`; `aod run --record FILE` overrides the file).
    #[serde(default)]
    pub record: RecordConfig,
    /// The real-time settings of the run (`[rt]`; absent: none).
    #[serde(default)]
    pub rt: RtConfig,
    /// Publishing the run on Zenoh (`[bridge]`; absent: no bridge).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bridge: Option<BridgeConfig>,
    /// `[ros2]`: the loop as ROS 2 topics over DDS (`aod ros2`, started beside the stages by
    /// `aod run`; docs/ros2.md). Absent: no DDS participant at all.
    #[serde(default)]
    pub ros2: Option<Ros2Config>,
}

/// `[ros2]`: what `aod ros2` publishes, and where.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Config {
    /// The DDS domain (ROS_DOMAIN_ID); absent: the `ROS_DOMAIN_ID` of `aod ros2`'s
    /// environment, else 0.
    #[serde(default)]
    pub domain_id: Option<u16>,
    /// The topics' namespace: `/aod` publishes `/aod/camera/color/image_raw`, ...
    #[serde(default = "default_ros2_namespace")]
    pub namespace: String,
    /// Publish the images of every N-th frame (camera_info goes with each).
    #[serde(default = "default_one")]
    pub images_every: u64,
    /// The TF frame of the robot's base.
    #[serde(default = "default_ros2_base")]
    pub base_frame: String,
    /// Messages queued for the publisher before the oldest are dropped (counted).
    #[serde(default = "default_bridge_queue")]
    pub queue: usize,
    /// Seconds to wait, before the loop starts, for a subscriber of the colour images (0: do
    /// not wait): so that a viewer started first sees the first step.
    #[serde(default)]
    pub wait_for_subscriber_s: f64,
}

impl Default for Ros2Config {
    /// The section's defaults (what a recording of the ROS 2 profile names its topics and
    /// frames after when the config has no `[ros2]`).
    fn default() -> Self {
        Ros2Config {
            domain_id: None,
            namespace: default_ros2_namespace(),
            images_every: default_one(),
            base_frame: default_ros2_base(),
            queue: default_bridge_queue(),
            wait_for_subscriber_s: 0.0,
        }
    }
}

fn default_one() -> u64 {
    1
}

fn default_ros2_namespace() -> String {
    "/aod".into()
}

fn default_ros2_base() -> String {
    "base".into()
}

impl Validate for Ros2Config {
    fn validate(&self) -> Result<(), FieldError> {
        // ROS 2 names: segments of letters, digits and `_`, not starting with a digit.
        let segment = |s: &str| {
            !s.is_empty()
                && !s.starts_with(|c: char| c.is_ascii_digit())
                && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        };
        let ns = &self.namespace;
        if !(ns.starts_with('/') && ns[1..].split('/').all(segment)) {
            return Err(FieldError::new(
                "namespace",
                format!("`{ns}` is not a ROS 2 namespace (`/name` or `/a/b`)"),
            ));
        }
        if !segment(&self.base_frame) {
            return Err(FieldError::new(
                "base_frame",
                format!("`{}` is not a TF frame name", self.base_frame),
            ));
        }
        if self.domain_id.is_some_and(|d| d > 232) {
            return Err(FieldError::new("domain_id", "must be 0..=232 (RTPS ports)"));
        }
        if self.images_every == 0 {
            return Err(FieldError::new("images_every", "must be at least 1"));
        }
        if !(1..=65_536).contains(&self.queue) {
            return Err(FieldError::new("queue", "must be 1..=65536"));
        }
        if !(self.wait_for_subscriber_s.is_finite()
            && (0.0..=60.0).contains(&self.wait_for_subscriber_s))
        {
            return Err(FieldError::new(
                "wait_for_subscriber_s",
                "must be 0..=60 seconds",
            ));
        }
        Ok(())
    }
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
    /// As read, relative paths resolved against the file's directory.
    pub file: PipelineFile,
    /// Where it was read from (absolute when possible).
    pub path: PathBuf,
    /// The scenario it names.
    pub scenario: Scenario,
    /// The fault plan of `[[faults]]`, parsed once.
    pub faults: Vec<Fault>,
    /// `[arm.hand_eye]` as a transform (*camera → TCP*), resolved once: what every stage
    /// that turns a camera pose into a TCP pose or back is handed.
    pub hand_eye: Isometry3<f64>,
}

/// The first of a non-empty list of problems (the loaders that report one).
fn first_problem(mut problems: Vec<ConfigError>) -> ConfigError {
    if problems.is_empty() {
        // Not reached: the `_all` loaders fail only with at least one problem.
        FieldError::new("", "invalid").in_file("?").into()
    } else {
        problems.swap_remove(0)
    }
}

fn positive(field: &str, v: f64) -> Result<(), FieldError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be positive, got {v}")))
    }
}

fn at_least_one(field: &str, v: u64) -> Result<(), FieldError> {
    if v == 0 {
        Err(FieldError::new(field, "must be at least 1"))
    } else {
        Ok(())
    }
}

impl Validate for HostConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if let Some(d) = self.deadline_ms {
            positive("deadline_ms", d)?;
        }
        Ok(())
    }
}

impl Validate for RtConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if self.priority > 95 {
            return Err(FieldError::new(
                "priority",
                format!(
                    "must be 0..=95 (the plan stage gets 4 more, at most 99), got {}",
                    self.priority
                ),
            ));
        }
        if let Some(us) = self.cpu_dma_latency_us
            && i32::try_from(us).is_err()
        {
            return Err(FieldError::new(
                "cpu_dma_latency_us",
                format!("{us} µs is too large"),
            ));
        }
        let c = &self.cpus;
        let sets = [
            ("default", Some(&c.default)),
            ("arm", c.arm.as_ref()),
            ("capture", c.capture.as_ref()),
            ("detect", c.detect.as_ref()),
            ("estimate", c.estimate.as_ref()),
            ("plan", c.plan.as_ref()),
        ];
        for (name, set) in sets {
            if let Some(cpu) = set.into_iter().flatten().find(|c| **c >= 1024) {
                return Err(FieldError::new(
                    format!("cpus.{name}"),
                    format!("CPU {cpu} is out of range (0..1024)"),
                ));
            }
        }
        Ok(())
    }
}

impl Validate for IpcConfig {
    fn validate(&self) -> Result<(), FieldError> {
        let prefix_ok = !self.prefix.is_empty()
            && self.prefix.len() <= 32
            && self
                .prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !prefix_ok {
            return Err(FieldError::new(
                "prefix",
                format!(
                    "must be 1..=32 characters of [A-Za-z0-9_-], got {:?}",
                    self.prefix
                ),
            ));
        }
        let svc_ok = !self.service_prefix.is_empty()
            && self.service_prefix.len() <= 64
            && self
                .service_prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_-/.".contains(&b));
        if !svc_ok {
            return Err(FieldError::new(
                "service_prefix",
                format!(
                    "must be 1..=64 characters of [A-Za-z0-9_-/.], got {:?}",
                    self.service_prefix
                ),
            ));
        }
        if !self.root.is_absolute() {
            return Err(FieldError::new(
                "root",
                format!("must be an absolute path, got {}", self.root.display()),
            ));
        }
        at_least_one("heartbeat_ms", self.heartbeat_ms)
    }
}

impl Validate for CaptureConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if !(1..=8192).contains(&self.width) {
            return Err(FieldError::new("width", "must be 1..=8192"));
        }
        if !(1..=8192).contains(&self.height) {
            return Err(FieldError::new("height", "must be 1..=8192"));
        }
        if !(self.hfov_deg > 0.0 && self.hfov_deg < 180.0) {
            return Err(FieldError::new("hfov_deg", "must be in (0, 180)"));
        }
        match self.backend {
            CaptureBackend::Render if self.scene.is_none() => {
                return Err(FieldError::new(
                    "scene",
                    "the render backend needs a scene file",
                ));
            }
            CaptureBackend::Bag if self.bag.is_none() => {
                return Err(FieldError::new("bag", "the bag backend needs a .bag file"));
            }
            CaptureBackend::Rosbag2 if self.bag.is_none() => {
                return Err(FieldError::new(
                    "bag",
                    "the rosbag2 backend needs a ROS 2 bag (.db3, .mcap or a rosbag2 directory)",
                ));
            }
            CaptureBackend::Mcap if self.mcap.is_none() => {
                return Err(FieldError::new(
                    "mcap",
                    "the mcap backend needs a recording (aod run --record FILE.mcap)",
                ));
            }
            _ => {}
        }
        self.host.validate().map_err(|e| e.within("host"))
    }
}

impl Validate for DetectConfig {
    fn validate(&self) -> Result<(), FieldError> {
        self.host.validate().map_err(|e| e.within("host"))
    }
}

impl Validate for EstimateConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if self.particles == Some(0) {
            return Err(FieldError::new("particles", "must be at least 1"));
        }
        let ess = self.ess_threshold_fraction;
        if !(ess > 0.0 && ess <= 1.0) {
            return Err(FieldError::new(
                "ess_threshold_fraction",
                format!("must be in (0, 1], got {ess}"),
            ));
        }
        self.host.validate().map_err(|e| e.within("host"))
    }
}

impl Validate for PlanConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if aod_stages::planner::build(&self.planner, self.variant.as_deref(), 0).is_err() {
            let field = if self.variant.is_some() {
                "variant"
            } else {
                "planner"
            };
            return Err(FieldError::new(
                field,
                format!(
                    "unknown planner {:?} (variant {:?})",
                    self.planner, self.variant
                ),
            ));
        }
        self.host.validate().map_err(|e| e.within("host"))
    }
}

impl Validate for ArmConfig {
    fn validate(&self) -> Result<(), FieldError> {
        if !(self.move_time_ms.is_finite() && self.move_time_ms >= 0.0) {
            return Err(FieldError::new("move_time_ms", "must be >= 0"));
        }
        positive("poll_ms", self.poll_ms)?;
        positive("workspace_tolerance", self.workspace_tolerance)?;
        if let Err(e) = self.hand_eye.isometry() {
            return Err(FieldError::new("hand_eye", e.to_string()));
        }
        self.host.validate().map_err(|e| e.within("host"))
    }
}

impl Validate for SupervisorConfig {
    fn validate(&self) -> Result<(), FieldError> {
        at_least_one("stop_timeout_ms", self.stop_timeout_ms)?;
        at_least_one("stall_timeout_ms", self.stall_timeout_ms)
    }
}

impl PipelineFile {
    /// Every bad field of the file, at most one per section (a section reports its first), named
    /// from the file's top: what `aod run` and `aod check` list all at once.
    pub fn problems(&self) -> Vec<FieldError> {
        let mut out = Vec::new();
        if let Err(e) = at_least_one("max_steps", self.max_steps) {
            out.push(e);
        }
        let sections: [(&str, &dyn Validate); 8] = [
            ("ipc", &self.ipc),
            ("rt", &self.rt),
            ("supervisor", &self.supervisor),
            ("capture", &self.capture),
            ("detect", &self.detect),
            ("estimate", &self.estimate),
            ("plan", &self.plan),
            ("arm", &self.arm),
        ];
        for (name, section) in sections {
            if let Err(e) = section.validate() {
                out.push(e.within(name));
            }
        }
        if let Some(Err(e)) = self.bridge.as_ref().map(Validate::validate) {
            out.push(e.within("bridge"));
        }
        if let Some(Err(e)) = self.ros2.as_ref().map(Validate::validate) {
            out.push(e.within("ros2"));
        }
        // The one check across sections: a hung stage is one that misses several beats.
        if self.supervisor.heartbeat_timeout_ms <= self.ipc.heartbeat_ms {
            out.push(FieldError::new(
                "supervisor.heartbeat_timeout_ms",
                format!("must exceed ipc.heartbeat_ms ({})", self.ipc.heartbeat_ms),
            ));
        }
        out
    }
}

impl Validate for PipelineFile {
    fn validate(&self) -> Result<(), FieldError> {
        self.problems().into_iter().next().map_or(Ok(()), Err)
    }
}

impl PipelineConfig {
    /// Reads and validates a config file (the first problem found is the error).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::load_all(path).map_err(first_problem)
    }

    /// Reads and validates a config file, reporting every problem found: the scenario, each
    /// section's first bad field, each bad fault. A file that cannot be read or parsed is
    /// one problem.
    pub fn load_all(path: &Path) -> Result<Self, Vec<ConfigError>> {
        let file = path.display().to_string();
        let text = read_text(path).map_err(|e| vec![e.into()])?;
        let parsed: PipelineFile = parse_toml(&text, &file).map_err(|e| vec![e.into()])?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_file_all(parsed, path, base)
    }

    /// Validates a parsed file; `base` is the directory relative paths start from.
    pub fn from_file(f: PipelineFile, path: &Path, base: &Path) -> Result<Self, ConfigError> {
        Self::from_file_all(f, path, base).map_err(first_problem)
    }

    /// [`Self::from_file`], reporting every problem found.
    pub fn from_file_all(
        f: PipelineFile,
        path: &Path,
        base: &Path,
    ) -> Result<Self, Vec<ConfigError>> {
        let file = path.display().to_string();
        let mut problems = Vec::new();
        let scenario_path = base.join(&f.scenario);
        let scenario = Scenario::load(&scenario_path)
            .map_err(|source| {
                problems.push(ConfigError::Scenario {
                    file: file.clone(),
                    source,
                });
            })
            .ok();
        problems.extend(
            f.problems()
                .into_iter()
                .map(|e| ConfigError::from(e.in_file(&file))),
        );
        let mut faults = Vec::new();
        for (i, e) in f.faults.iter().enumerate() {
            match e.fault() {
                Ok(fault) => faults.push(fault),
                Err(e) => problems.push(
                    FieldError::new(format!("faults[{i}]"), e.to_string())
                        .in_file(&file)
                        .into(),
                ),
            }
        }
        let Some(scenario) = scenario.filter(|_| problems.is_empty()) else {
            return Err(problems);
        };
        let mut f = f;
        f.capture.scene = f.capture.scene.map(|p| base.join(p));
        f.capture.bag = f.capture.bag.map(|p| base.join(p));
        f.capture.mcap = f.capture.mcap.map(|p| base.join(p));
        f.record.file = f.record.file.map(|p| base.join(p));
        let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        // Validated above (`arm.hand_eye`); the identity only if that check is ever skipped.
        let hand_eye = f
            .arm
            .hand_eye
            .isometry()
            .unwrap_or_else(|_| Isometry3::identity());
        Ok(PipelineConfig {
            file: f,
            path,
            scenario,
            faults,
            hand_eye,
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

    fn config_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
    }

    fn shipped(name: &str) -> PipelineConfig {
        PipelineConfig::load(&config_dir().join(name)).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn every_pipeline_file_in_config_loads() {
        let mut n = 0;
        for dir in [config_dir(), config_dir().join("faults")] {
            for e in std::fs::read_dir(&dir).unwrap() {
                let p = e.unwrap().path();
                if p.extension().is_some_and(|x| x == "toml") {
                    PipelineConfig::load(&p).unwrap_or_else(|e| panic!("{e}"));
                    n += 1;
                }
            }
        }
        assert!(n >= 7, "only {n} pipeline files");
    }

    fn bridge(text: &str) -> Result<(), String> {
        let b: BridgeConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        b.validate().map_err(|e| e.to_string())
    }

    #[test]
    fn a_peer_bridge_on_loopback_is_accepted() {
        bridge("cell = \"c1\"\nlisten = [\"tcp/127.0.0.1:7447\"]").unwrap();
    }

    #[test]
    fn a_bridge_with_no_endpoint_is_refused() {
        let e = bridge("cell = \"c1\"").unwrap_err();
        assert!(e.contains("listen"), "{e}");
    }

    #[test]
    fn a_client_bridge_needs_a_router() {
        let e = bridge("cell = \"c1\"\nmode = \"client\"").unwrap_err();
        assert!(e.contains("router"), "{e}");
    }

    #[test]
    fn a_bridge_endpoint_other_than_tcp_is_refused() {
        let e = bridge("cell = \"c1\"\nconnect = [\"udp/127.0.0.1:7447\"]").unwrap_err();
        assert!(e.contains("udp/127.0.0.1:7447"), "{e}");
    }

    #[test]
    fn a_cell_name_that_is_not_a_key_segment_is_refused() {
        let e = bridge("cell = \"a/b\"\nlisten = [\"tcp/127.0.0.1:7447\"]").unwrap_err();
        assert!(e.contains("cell"), "{e}");
    }

    #[test]
    fn an_unknown_bridge_field_is_refused() {
        assert!(bridge("cell = \"c1\"\nlisten = [\"tcp/127.0.0.1:1\"]\nqeue = 3").is_err());
        assert!(
            bridge("cell = \"c\"\nlisten = [\"tcp/127.0.0.1:1\"]\n[frames]\nevry = 3").is_err()
        );
    }

    #[test]
    fn bridge_frames_are_off_unless_asked_for() {
        let b: BridgeConfig = toml::from_str("cell = \"c1\"\nlisten = []").unwrap();
        assert_eq!(b.frames.compression, FrameCompression::Off);
        let b: BridgeConfig =
            toml::from_str("cell = \"c\"\n[frames]\nevery = 5\ncompression = \"jpeg\"").unwrap();
        assert_eq!(
            (b.frames.every, b.frames.compression),
            (5, FrameCompression::Jpeg)
        );
    }

    #[test]
    fn mock_toml_is_the_rendered_cell_with_yolo() {
        let c = shipped("mock.toml");
        assert_eq!(c.scenario.name(), "s1-render");
        assert_eq!(c.file.capture.backend, CaptureBackend::Render);
        assert_eq!(c.file.detect.backend, DetectBackend::Yolo);
        assert!(c.file.detect.detector.is_some());
    }

    #[test]
    fn mock_oracle_toml_is_s1_at_720p() {
        let m = shipped("mock-oracle.toml");
        assert_eq!(m.scenario.name(), "s1");
        assert_eq!((m.file.capture.width, m.file.capture.height), (1280, 720));
        assert_eq!(m.frame_geometry().unwrap().len(), 1280 * 720 * 5);
        assert_eq!(m.file.supervisor.restart, RestartPolicy::OnFailure);
        assert!(m.file.stop_at_target);
        assert_eq!(m.filter_config().particles, 10_000);
        assert_eq!(m.file.plan.revisit, aod_stages::planner::Revisit::Allow);
    }

    #[test]
    fn cell_toml_is_a_realsense_yolo_ur_cell() {
        let c = shipped("cell.toml");
        assert_eq!(c.file.capture.backend, CaptureBackend::Realsense);
        assert_eq!(c.file.detect.backend, DetectBackend::Yolo);
        assert_eq!(c.file.arm.backend, ArmBackend::Ur);
        assert!(c.file.arm.ur.is_some());
    }

    #[test]
    fn bench_toml_runs_every_step_in_a_domain_of_its_own() {
        let b = shipped("bench.toml");
        assert!(!b.file.stop_at_target);
        assert_ne!(
            b.file.ipc.prefix,
            shipped("mock-oracle.toml").file.ipc.prefix
        );
    }

    #[test]
    fn faults_are_parsed_once_at_load() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(&dir, |t| {
            let f: toml::Value = toml::from_str::<toml::Table>(
                "[[faults]]\nkind = \"crash\"\nstage = \"plan\"\nstep = 2\n",
            )
            .unwrap()["faults"]
                .clone();
            t.insert("faults".into(), f);
        });
        let c = PipelineConfig::load(&path).unwrap();
        assert_eq!(c.faults.len(), 1);
        assert_eq!(c.faults[0].spec, "crash:plan@step=2");
    }

    /// mock-oracle.toml with `edit` applied, written to a temporary `bad.toml`.
    fn write(dir: &tempfile::TempDir, edit: impl FnOnce(&mut toml::Table)) -> PathBuf {
        let src = config_dir().join("mock-oracle.toml");
        let mut t: toml::Table = toml::from_str(&std::fs::read_to_string(&src).unwrap()).unwrap();
        let scenario = config_dir().join("scenarios/s1.toml");
        t.insert("scenario".into(), scenario.display().to_string().into());
        edit(&mut t);
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
        path
    }

    /// The error of loading mock-oracle.toml with `edit` applied.
    fn error(edit: impl FnOnce(&mut toml::Table)) -> String {
        let dir = tempfile::tempdir().unwrap();
        let path = write(&dir, edit);
        match PipelineConfig::load(&path) {
            Ok(_) => panic!("accepted"),
            Err(e) => e.to_string(),
        }
    }

    /// The error of setting `section.key = value` (`section` may be `a.b`).
    fn error_at(section: &str, key: &str, value: toml::Value) -> String {
        error(|t| {
            let mut table = &mut *t;
            for part in section.split('.') {
                table = table
                    .entry(part)
                    .or_insert(toml::Value::Table(Default::default()))
                    .as_table_mut()
                    .unwrap();
            }
            table.insert(key.into(), value);
        })
    }

    #[test]
    fn an_unknown_field_is_named_with_the_file() {
        let e = error(|t| {
            t.insert("bogus".into(), 1.into());
        });
        assert!(e.contains("bad.toml") && e.contains("bogus"), "{e}");
    }

    #[test]
    fn a_recording_is_foxglove_s_unless_the_config_says_ros2() {
        assert_eq!(
            shipped("mock.toml").file.record.profile,
            RecordProfile::Foxglove
        );
        let dir = tempfile::tempdir().unwrap();
        let path = write(&dir, |t| {
            let mut record = toml::Table::new();
            record.insert("profile".into(), "ros2".into());
            t.insert("record".into(), record.into());
        });
        let c = PipelineConfig::load(&path).unwrap();
        assert_eq!(c.file.record.profile, RecordProfile::Ros2);
        assert_eq!("ros2".parse::<RecordProfile>(), Ok(RecordProfile::Ros2));
    }

    #[test]
    fn an_unknown_record_profile_is_refused_naming_the_field() {
        let e = error_at("record", "profile", "rosbag".into());
        assert!(
            e.contains("bad.toml") && e.contains("profile") && e.contains("rosbag"),
            "{e}"
        );
        assert!(
            e.contains("foxglove") && e.contains("ros2"),
            "the two profiles: {e}"
        );
    }

    #[test]
    fn zero_max_steps_is_refused() {
        let e = error(|t| {
            t.insert("max_steps".into(), 0.into());
        });
        assert!(e.contains("bad.toml: field `max_steps`"), "{e}");
    }

    #[test]
    fn a_negative_move_time_names_the_arm_field() {
        let e = error_at("arm", "move_time_ms", (-1.0).into());
        assert!(e.contains("`arm.move_time_ms`"), "{e}");
    }

    #[test]
    fn an_unknown_planner_names_the_plan_field() {
        let e = error_at("plan", "planner", "magic".into());
        assert!(e.contains("`plan.planner`"), "{e}");
    }

    #[test]
    fn an_unknown_revisit_rule_is_named() {
        let e = error_at("plan", "revisit", "sometimes".into());
        assert!(e.contains("revisit") && e.contains("sometimes"), "{e}");
    }

    #[test]
    fn an_unknown_capture_backend_is_named() {
        let e = error_at("capture", "backend", "realsense9".into());
        assert!(e.contains("backend"), "{e}");
    }

    #[test]
    fn the_bag_backend_without_a_file_names_the_field() {
        let e = error_at("capture", "backend", "bag".into());
        assert!(
            e.contains("`capture.bag`") && e.contains(".bag file"),
            "{e}"
        );
    }

    #[test]
    fn the_bag_path_is_relative_to_the_config_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(&dir, |t| {
            let c = t["capture"].as_table_mut().unwrap();
            c.insert("backend".into(), "bag".into());
            c.insert("bag".into(), "recordings/d435.bag".into());
        });
        let c = PipelineConfig::load(&path).unwrap();
        assert_eq!(c.file.capture.backend, CaptureBackend::Bag);
        assert_eq!(
            c.file.capture.bag.as_deref(),
            Some(dir.path().join("recordings/d435.bag").as_path())
        );
    }

    #[test]
    fn a_bad_host_setting_names_the_nested_field() {
        let e = error_at("capture.host", "deadline_ms", (-1.0).into());
        assert!(e.contains("`capture.host.deadline_ms`"), "{e}");
    }

    #[test]
    fn an_rt_priority_over_95_names_the_field() {
        let e = error_at("rt", "priority", 96.into());
        assert!(e.contains("`rt.priority`") && e.contains("0..=95"), "{e}");
    }

    #[test]
    fn an_impossible_rt_cpu_names_the_stage_set() {
        let e = error(|t| {
            let rt: toml::Table = toml::from_str("[cpus]\ndetect = [4096]\n").unwrap();
            t.insert("rt".into(), rt.into());
        });
        assert!(e.contains("`rt.cpus.detect`"), "{e}");
    }

    #[test]
    fn an_unknown_rt_field_is_refused() {
        let e = error_at("rt", "priorty", 50.into());
        assert!(e.contains("priorty"), "{e}");
    }

    #[test]
    fn rt_priorities_climb_one_per_stage_downstream() {
        use crate::msg::StageId;
        let rt = RtConfig {
            priority: 50,
            ..RtConfig::default()
        };
        let p: Vec<u8> = StageId::ALL.iter().map(|s| rt.priority_of(*s)).collect();
        let want: Vec<u8> = StageId::ALL
            .iter()
            .map(|s| match s {
                StageId::Arm => 50,
                StageId::Capture => 51,
                StageId::Detect => 52,
                StageId::Estimate => 53,
                StageId::Plan => 54,
            })
            .collect();
        assert_eq!(p, want);
    }

    #[test]
    fn a_stage_not_named_in_rt_cpus_takes_the_default() {
        use crate::msg::StageId;
        let cpus = StageCpus {
            default: vec![1],
            detect: Some(vec![0]),
            ..StageCpus::default()
        };
        assert_eq!(
            (cpus.of(StageId::Detect), cpus.of(StageId::Plan)),
            (&[0][..], &[1][..])
        );
    }

    #[test]
    fn cell_toml_uses_the_rt_section() {
        let c = shipped("cell.toml");
        assert!(c.file.rt.priority > 0 && c.file.rt.cpu_dma_latency_us.is_some());
    }

    #[test]
    fn a_relative_ipc_root_is_refused() {
        let e = error_at("ipc", "root", "relative/dir".into());
        assert!(e.contains("`ipc.root`"), "{e}");
    }

    #[test]
    fn a_missing_scenario_names_the_field_and_the_file() {
        let e = error(|t| {
            t.insert("scenario".into(), "/no/such/scenario.toml".into());
        });
        assert!(
            e.contains("`scenario`") && e.contains("scenario.toml"),
            "{e}"
        );
    }

    #[test]
    fn an_ess_fraction_over_one_is_refused() {
        let e = error_at("estimate", "ess_threshold_fraction", 1.5.into());
        assert!(e.contains("`estimate.ess_threshold_fraction`"), "{e}");
    }

    #[test]
    fn a_heartbeat_timeout_under_the_period_is_refused() {
        let e = error_at("supervisor", "heartbeat_timeout_ms", 10.into());
        assert!(e.contains("`supervisor.heartbeat_timeout_ms`"), "{e}");
    }

    #[test]
    fn a_bad_fault_names_its_index() {
        let e = error(|t| {
            let f: toml::Value =
                toml::from_str::<toml::Table>("[[faults]]\nkind = \"explode\"\nstage = \"plan\"\n")
                    .unwrap()["faults"]
                    .clone();
            t.insert("faults".into(), f);
        });
        assert!(
            e.contains("`faults[0]`") && e.contains("unknown fault kind"),
            "{e}"
        );
    }
}
