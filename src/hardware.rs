//! The hardware behind a pipeline config: the CLI's wiring of `aod-drivers` (the real UR
//! client, YOLO on ONNX Runtime, RealSense, recordings) and `aod-hw-mocks` (renderer, mock UR
//! controller, kinematic arm) into the pipeline, which knows no hardware.
//!
//! Each backend owns its typed table; the pipeline config carries the tables as written, and
//! [`HardwareConfig::from_pipeline`] parses and checks every one of them before any stage
//! starts, naming the file and the field:
//!
//! | table | type | owner |
//! |---|---|---|
//! | `[arm.ur]` | [`UrConfig`] | `aod_stages::ur` (the client is `aod_drivers::ur`) |
//! | `[arm.mock_ur]` | [`MockUrConfig`] | `aod_hw_mocks::ur_mock` |
//! | `[capture.realsense]` | [`RealSenseConfig`] | `aod_drivers::realsense` |
//! | `[capture.rosbag2]` | `Rosbag2Config` | `aod_drivers::rosbag2` |
//! | `[capture.ros2]` | `Ros2CameraConfig` | `aod_drivers::ros2` |
//! | `[detect.detector]` | [`DetectorConfig`] | `aod_stages::yolo` (the session is `aod_drivers::onnx`) |

use aod_drivers::realsense::RealSenseConfig;
use aod_drivers::ur::UrDriver;
use aod_hw_mocks::ur_mock::{Fault, MockUrConfig, MockUrController, MockUrHandle};
use aod_pipeline::config::{
    ArmBackend, CaptureBackend, DetectBackend, PipelineConfig, PipelineFile,
};
use aod_pipeline::fault::RobotFaults;
use aod_pipeline::launch::Hardware;
use aod_stages::config_file::{FieldError, FileError};
use aod_stages::pose::TcpPose;
use aod_stages::robot::{ArmDriver, ArmError, ArmStatus};
use aod_stages::stage::capture::FrameSource;
use aod_stages::stage::detect::Detector;
use aod_stages::ur::{UrConfig, UrPorts};
use aod_stages::yolo::DetectorConfig;
use serde::de::DeserializeOwned;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// Every hardware table of a config, parsed and checked.
#[derive(Debug, Clone, Default)]
pub struct HardwareConfig {
    /// `[arm.ur]`: the UR client (`arm.backend = "ur"`).
    pub ur: Option<UrConfig>,
    /// `[arm.mock_ur]`: an in-process mock controller in place of the robot.
    pub mock_ur: Option<MockUrConfig>,
    /// `[capture.realsense]` (defaults when absent).
    pub realsense: RealSenseConfig,
    /// `[capture.rosbag2]` (defaults when absent: topics found by their names).
    pub rosbag2: aod_drivers::rosbag2::Rosbag2Config,
    /// `[capture.ros2]` (defaults when absent: realsense2_camera's topics).
    pub ros2_camera: aod_drivers::ros2::Ros2CameraConfig,
    /// `[detect.detector]`: the YOLO model (`detect.backend = "yolo"`), paths resolved.
    pub detector: Option<DetectorConfig>,
}

/// Parses one table into its backend's type; errors name the file and `field`.
fn table<T: DeserializeOwned>(
    file: &str,
    field: &str,
    t: Option<&toml::Table>,
) -> Result<Option<T>, FileError> {
    t.map(|t| {
        toml::Value::Table(t.clone())
            .try_into::<T>()
            .map_err(|e| FileError::invalid(file, field, e.to_string().trim_end()))
    })
    .transpose()
}

/// The table of `r`, or `None` with its error added to `problems`.
fn keep<T>(problems: &mut Vec<FileError>, r: Result<Option<T>, FileError>) -> Option<T> {
    r.map_err(|e| problems.push(e)).ok().flatten()
}

fn needs(file: &str, field: &str, what: &str) -> FileError {
    FieldError::new(field, format!("the {what} backend needs a [{field}] table")).in_file(file)
}

impl HardwareConfig {
    /// Parses and checks the hardware tables of a loaded config.
    pub fn from_pipeline(config: &PipelineConfig) -> Result<Self, FileError> {
        Self::from_file(&config.file, &config.path).map_err(|mut problems| problems.swap_remove(0))
    }

    /// Parses and checks every hardware table of the config file `f` read from `path`,
    /// reporting every bad table (never an empty list).
    pub fn from_file(f: &PipelineFile, path: &Path) -> Result<Self, Vec<FileError>> {
        let file = path.display().to_string();
        let base = path.parent().unwrap_or(Path::new("."));
        let mut problems = Vec::new();
        let ur: Option<UrConfig> = keep(
            &mut problems,
            table(&file, "arm.ur", f.arm.ur.as_ref()).and_then(|u| {
                u.map(|u: UrConfig| {
                    u.validate()
                        .map_err(|m| FieldError::new("arm.ur", m).in_file(&file))
                        .map(|()| u)
                })
                .transpose()
            }),
        );
        // The arm stage starts the in-process mock at the scenario's start viewpoint, so a
        // pose given here would never take effect: refused rather than ignored.
        if f.arm
            .mock_ur
            .as_ref()
            .is_some_and(|t| t.contains_key("initial_pose"))
        {
            problems.push(
                FieldError::new(
                    "arm.mock_ur.initial_pose",
                    "the mock arm starts at the scenario's start viewpoint; remove this field \
                     (it applies to `aod mock-ur --config` only)",
                )
                .in_file(&file),
            );
        }
        let mock_ur = keep(
            &mut problems,
            table(&file, "arm.mock_ur", f.arm.mock_ur.as_ref()),
        );
        let realsense: Option<RealSenseConfig> = keep(
            &mut problems,
            table(&file, "capture.realsense", f.capture.realsense.as_ref()).and_then(|r| {
                let r: RealSenseConfig = r.unwrap_or_default();
                r.validate()
                    .map_err(|e| e.within("capture.realsense").in_file(&file))
                    .map(|()| Some(r))
            }),
        );
        let rosbag2: Option<aod_drivers::rosbag2::Rosbag2Config> = keep(
            &mut problems,
            table(&file, "capture.rosbag2", f.capture.rosbag2.as_ref()).and_then(|r| {
                let r: aod_drivers::rosbag2::Rosbag2Config = r.unwrap_or_default();
                r.validate()
                    .map_err(|e| FileError::invalid(&file, "capture.rosbag2", &e))
                    .map(|()| Some(r))
            }),
        );
        let ros2_camera: Option<aod_drivers::ros2::Ros2CameraConfig> = keep(
            &mut problems,
            table(&file, "capture.ros2", f.capture.ros2.as_ref()).and_then(|r| {
                let r: aod_drivers::ros2::Ros2CameraConfig = r.unwrap_or_default();
                r.validate()
                    .map_err(|e| FileError::invalid(&file, "capture.ros2", &e))
                    .map(|()| Some(r))
            }),
        );
        let detector = keep(
            &mut problems,
            table(&file, "detect.detector", f.detect.detector.as_ref()).and_then(|d| {
                d.map(|mut d: DetectorConfig| {
                    d.validate().map_err(|e| {
                        FieldError::new("detect.detector", e.to_string()).in_file(&file)
                    })?;
                    d.resolve_paths(base);
                    Ok(d)
                })
                .transpose()
            }),
        );
        if f.arm.backend == ArmBackend::Ur && f.arm.ur.is_none() {
            problems.push(needs(&file, "arm.ur", "ur"));
        }
        if f.detect.backend == DetectBackend::Yolo && f.detect.detector.is_none() {
            problems.push(needs(&file, "detect.detector", "yolo"));
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        Ok(HardwareConfig {
            ur,
            mock_ur,
            realsense: realsense.unwrap_or_default(),
            rosbag2: rosbag2.unwrap_or_default(),
            ros2_camera: ros2_camera.unwrap_or_default(),
            detector,
        })
    }
}

/// The hardware of a config: the real drivers or the mocks its tables name, with the robot
/// faults of the stage's fault plan handed to the mock controller.
pub struct ConfiguredHardware {
    tables: HardwareConfig,
    robot_faults: Option<Arc<RobotFaults>>,
}

impl ConfiguredHardware {
    /// The hardware of `config` (its tables parsed and checked).
    pub fn new(config: &PipelineConfig) -> Result<Self, FileError> {
        Ok(ConfiguredHardware {
            tables: HardwareConfig::from_pipeline(config)?,
            robot_faults: None,
        })
    }

    /// The hardware of tables already parsed and checked.
    pub fn from_tables(tables: HardwareConfig) -> Self {
        ConfiguredHardware {
            tables,
            robot_faults: None,
        }
    }

    /// Injects the fault plan's robot faults (`protective-stop:arm@step=N`,
    /// `disconnect:arm@step=N`) into an in-process mock controller.
    pub fn with_robot_faults(mut self, faults: Arc<RobotFaults>) -> Self {
        self.robot_faults = Some(faults);
        self
    }

    /// The parsed tables.
    pub fn tables(&self) -> &HardwareConfig {
        &self.tables
    }
}

impl Hardware for ConfiguredHardware {
    fn arm_driver(
        &self,
        config: &PipelineConfig,
        initial: TcpPose,
    ) -> Result<Box<dyn ArmDriver>, String> {
        let a = &config.file.arm;
        match a.backend {
            ArmBackend::Kinematic => Ok(Box::new(aod_hw_mocks::kinematic_arm::KinematicArm::new(
                initial,
                Duration::from_secs_f64(a.move_time_ms / 1000.0),
                aod_hw_mocks::kinematic_arm::MonotonicClock::new(),
            ))),
            ArmBackend::Ur => {
                let ur = self
                    .tables
                    .ur
                    .as_ref()
                    .ok_or("the ur backend needs [arm.ur]")?;
                match &self.tables.mock_ur {
                    Some(mock) => MockedUrDriver::spawn(mock, ur, Some(initial))
                        .map(|d| {
                            Box::new(FaultyMockUr {
                                driver: d,
                                faults: self.robot_faults.clone(),
                            }) as Box<dyn ArmDriver>
                        })
                        .map_err(|e| format!("[arm.mock_ur]: {e}")),
                    None => UrDriver::connect(ur)
                        .map(|d| Box::new(d) as Box<dyn ArmDriver>)
                        .map_err(|e| format!("{}: {e}", ur.host)),
                }
            }
        }
    }

    fn frame_source(&self, config: &PipelineConfig) -> Result<Box<dyn FrameSource>, String> {
        /// The file `capture.FIELD` that the `backend` capture backend reads, or why not.
        fn needs<'a>(
            path: &'a Option<std::path::PathBuf>,
            backend: &str,
            field: &str,
        ) -> Result<&'a std::path::Path, String> {
            path.as_deref()
                .ok_or_else(|| format!("the {backend} backend needs capture.{field}"))
        }
        let c = &config.file.capture;
        match c.backend {
            CaptureBackend::Synthetic => {
                Ok(Box::new(aod_stages::stage::capture::SyntheticPattern::new(
                    config.frame_geometry().ok_or("invalid frame geometry")?,
                )))
            }
            CaptureBackend::Render => {
                let path = needs(&c.scene, "render", "scene")?;
                let scene =
                    aod_hw_mocks::render::SceneConfig::load(path).map_err(|e| e.to_string())?;
                // The scene's camera draws the frame; a different field of view in the config
                // would be one the loop believes and the camera does not have.
                if (scene.camera.hfov_deg - c.hfov_deg).abs() > 1e-9 {
                    return Err(format!(
                        "{}: capture.hfov_deg ({}) differs from the scene's camera.hfov_deg ({}) \
                         that the render backend draws with",
                        config.path.display(),
                        c.hfov_deg,
                        scene.camera.hfov_deg
                    ));
                }
                let resolution = aod_hw_mocks::render::Resolution {
                    width: c.width,
                    height: c.height,
                };
                // Every run a trial of the world, drawn from the config's seed as the study
                // draws its runs' (a world without `[randomise]` is the same every run).
                let trial = aod_stages::seed::LoopSeeds::derive(config.file.seed).world;
                aod_hw_mocks::render::SyntheticCamera::trial(&scene, trial, resolution)
                    .map(|cam| Box::new(cam) as Box<dyn FrameSource>)
                    .map_err(|e| format!("{}: {e}", path.display()))
            }
            CaptureBackend::Bag => {
                let path = needs(&c.bag, "bag", "bag")?;
                aod_drivers::bag::BagSource::open(path, c.width, c.height)
                    .map(|b| Box::new(b) as Box<dyn FrameSource>)
                    .map_err(|e| e.to_string())
            }
            CaptureBackend::Rosbag2 => {
                let path = needs(&c.bag, "bag", "rosbag2")?;
                aod_drivers::rosbag2::Rosbag2Frames::open(
                    path,
                    &self.tables.rosbag2,
                    c.width,
                    c.height,
                )
                .map(|b| Box::new(b) as Box<dyn FrameSource>)
                .map_err(|e| e.to_string())
            }
            CaptureBackend::Ros2 => {
                let mut r = self.tables.ros2_camera.clone();
                // As every ROS 2 node: the domain of ROS_DOMAIN_ID unless the config names one.
                if r.domain_id.is_none() {
                    r.domain_id = std::env::var("ROS_DOMAIN_ID")
                        .ok()
                        .and_then(|v| v.trim().parse().ok());
                }
                aod_drivers::ros2::Ros2Camera::open(&r, c.width, c.height)
                    .map(|cam| Box::new(cam) as Box<dyn FrameSource>)
            }
            CaptureBackend::Mcap => {
                let path = needs(&c.mcap, "mcap", "mcap")?;
                let frames =
                    aod_drivers::mcap::McapFrames::open(path).map_err(|e| e.to_string())?;
                let g = aod_stages::stage::capture::FrameSource::geometry(&frames);
                if (g.width, g.height) != (c.width, c.height) {
                    return Err(format!(
                        "{}: frames are {}x{}, [capture] says {}x{}",
                        path.display(),
                        g.width,
                        g.height,
                        c.width,
                        c.height
                    ));
                }
                Ok(Box::new(frames))
            }
            CaptureBackend::Realsense => realsense(c.width, c.height, &self.tables.realsense),
        }
    }

    fn detector(&self, _config: &PipelineConfig) -> Result<Box<dyn Detector>, String> {
        let d = self
            .tables
            .detector
            .as_ref()
            .ok_or("the yolo backend needs [detect.detector]")?;
        load_detector(d)
            .map(|d| Box::new(d) as Box<dyn Detector>)
            .map_err(|e| e.to_string())
    }
}

/// Loads the YOLO detector a `[detect.detector]`-style table names. A table that names no
/// runtime library gets `ORT_DYLIB_PATH` (what scripts/setup.sh prints): the one place AOD
/// reads it, so the stages and drivers below are handed the path.
pub fn load_detector(
    config: &DetectorConfig,
) -> Result<aod_drivers::onnx::YoloDetector, aod_stages::yolo::DetectError> {
    let mut config = config.clone();
    if config.runtime.is_none() {
        config.runtime = std::env::var_os(aod_stages::yolo::ORT_DYLIB_ENV)
            .filter(|v| !v.is_empty())
            .map(std::path::PathBuf::from);
    }
    aod_drivers::onnx::YoloDetector::load(&config)
}

#[cfg(feature = "realsense")]
fn realsense(
    width: u32,
    height: u32,
    table: &RealSenseConfig,
) -> Result<Box<dyn FrameSource>, String> {
    aod_drivers::realsense::RealSenseCamera::open(width, height, table)
        .map(|cam| Box::new(cam) as Box<dyn FrameSource>)
        .map_err(|e| e.to_string())
}

#[cfg(not(feature = "realsense"))]
fn realsense(
    _width: u32,
    _height: u32,
    _table: &RealSenseConfig,
) -> Result<Box<dyn FrameSource>, String> {
    Err(
        "capture backend `realsense`: this aod was built without the `realsense` feature \
         (cargo build --release --features realsense)"
            .into(),
    )
}

/// The in-process mock UR with the fault plan's robot faults injected into the controller
/// right after the step's move is sent.
struct FaultyMockUr {
    driver: MockedUrDriver,
    faults: Option<Arc<RobotFaults>>,
}

impl ArmDriver for FaultyMockUr {
    fn move_to(&mut self, target: &TcpPose, seq: u64) -> Result<(), ArmError> {
        self.driver.move_to(target, seq)?;
        if let Some(f) = &self.faults {
            let due = f.take();
            if due.protective_stop {
                self.driver.mock().inject(Fault::ProtectiveStop);
            }
            if due.disconnect {
                self.driver.mock().inject(Fault::DropConnections);
            }
        }
        Ok(())
    }

    fn poll(&mut self) -> Result<ArmStatus, ArmError> {
        self.driver.poll()
    }
}

/// The real UR client connected over loopback to a mock controller it owns; the mock lives as
/// long as the driver (what the arm stage uses for `[arm.mock_ur]`: no robot).
pub struct MockedUrDriver {
    driver: UrDriver,
    mock: MockUrHandle,
}

impl MockedUrDriver {
    /// Starts the mock (at `initial` when given, else at its configured pose) and connects
    /// the client to it: `ur.host` and `ur.ports` are replaced by the mock's address.
    pub fn spawn(
        mock: &MockUrConfig,
        ur: &UrConfig,
        initial: Option<TcpPose>,
    ) -> Result<Self, ArmError> {
        let mut mock_cfg = mock.clone();
        if let Some(p) = initial {
            mock_cfg.initial_pose = p.0;
        }
        let handle = MockUrController::spawn(mock_cfg).map_err(|e| {
            ArmError::Disconnected(format!("cannot start the mock UR controller: {e}"))
        })?;
        let p = handle.ports();
        let mut ur = ur.clone();
        ur.host = mock.bind.to_string();
        ur.ports = UrPorts::from(p);
        let driver = UrDriver::connect(&ur)?;
        Ok(MockedUrDriver {
            driver,
            mock: handle,
        })
    }

    /// The mock controller (to inject faults or read what it received).
    pub fn mock(&self) -> &MockUrHandle {
        &self.mock
    }

    /// The client.
    pub fn driver(&self) -> &UrDriver {
        &self.driver
    }
}

impl ArmDriver for MockedUrDriver {
    fn move_to(&mut self, target: &TcpPose, seq: u64) -> Result<(), ArmError> {
        self.driver.move_to(target, seq)
    }

    fn poll(&mut self) -> Result<ArmStatus, ArmError> {
        self.driver.poll()
    }
}
