//! Launching a stage: its logic built from the configuration, run by the host on a
//! transport.
//!
//! The hardware behind the arm, capture and detect stages is supplied by the caller through
//! [`Hardware`] (the CLI wires in `aod-hw-mocks` or `aod-drivers`), and the run's resources
//! (run directory, fault injector) through [`StageContext`], so this crate depends on the
//! stage logic only.

use crate::config::{CaptureBackend, DetectBackend, HostConfig, PipelineConfig};
use crate::context::StageContext;
use crate::host::{self, HostTiming};
use crate::msg::{HeartbeatMsg, StageId};
use crate::port::{PortError, Transport};
use crate::resume::ArmStore;
use crate::stage::arm::Arm;
use crate::stage::capture::Capture;
use crate::stage::detect::Detect;
use crate::stage::estimate::Estimate;
use crate::stage::plan::Plan;
use crate::stage::{Store, restore_from, resume};
use aod_stages::filter::particle::ParticleFilter;
use aod_stages::pose::TcpPose;
use aod_stages::robot::ArmDriver;
use aod_stages::seed::LoopSeeds;
use aod_stages::stage::arm::{ArmStage, Workspace, viewpoint_pose};
use aod_stages::stage::capture::{CaptureStage, FrameSource, SyntheticPattern};
use aod_stages::stage::detect::{DetectStage, Oracle};
use aod_stages::stage::plan::{PlanStage, StopRule};
use std::time::Duration;

/// Why a stage could not run.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// Its logic could not be built from the configuration.
    #[error("{stage}: {message}")]
    Build {
        /// The stage.
        stage: StageId,
        /// What went wrong.
        message: String,
    },
    /// A port failed.
    #[error("{stage}: {source}")]
    Port {
        /// The stage.
        stage: StageId,
        /// The port's error.
        source: PortError,
    },
}

/// What stands behind the arm, the camera and the learned detector.
pub trait Hardware {
    /// The arm driver, standing at `initial` when it is a mock.
    fn arm_driver(
        &self,
        config: &PipelineConfig,
        initial: TcpPose,
    ) -> Result<Box<dyn ArmDriver>, String>;
    /// The camera, for backends this crate does not build itself.
    fn frame_source(&self, config: &PipelineConfig) -> Result<Box<dyn FrameSource>, String>;
    /// The detector of the `yolo` backend (the oracle is pure and built here).
    fn detector(
        &self,
        config: &PipelineConfig,
    ) -> Result<Box<dyn aod_stages::stage::detect::Detector>, String>;
}

/// Default processing budget of each stage.
pub fn default_deadline(stage: StageId) -> Duration {
    match stage {
        StageId::Arm => Duration::from_millis(5),
        StageId::Capture => Duration::from_millis(30),
        StageId::Detect => Duration::from_millis(50),
        StageId::Estimate => Duration::from_millis(200),
        StageId::Plan => Duration::from_millis(100),
    }
}

/// The host settings of a stage.
pub fn host_config(config: &PipelineConfig, stage: StageId) -> &HostConfig {
    let f = &config.file;
    match stage {
        StageId::Arm => &f.arm.host,
        StageId::Capture => &f.capture.host,
        StageId::Detect => &f.detect.host,
        StageId::Estimate => &f.estimate.host,
        StageId::Plan => &f.plan.host,
    }
}

/// The timing of a stage.
pub fn timing(config: &PipelineConfig, stage: StageId) -> HostTiming {
    let deadline = host_config(config, stage)
        .deadline_ms
        .map(|ms| Duration::from_secs_f64(ms / 1000.0))
        .unwrap_or_else(|| default_deadline(stage));
    HostTiming {
        deadline,
        heartbeat: Duration::from_millis(config.file.ipc.heartbeat_ms),
    }
}

/// The rule that ends a run of this config: the scenario's threshold (when `stop_at_target`),
/// or `max_steps` measurements.
pub fn stop_rule(config: &PipelineConfig) -> StopRule {
    StopRule::of(
        &config.scenario,
        config.file.stop_at_target,
        config.file.max_steps,
    )
}

/// Runs one stage until it is asked to stop; the counters of its last heartbeat.
pub fn run_stage<T: Transport>(
    stage: StageId,
    config: &PipelineConfig,
    hardware: &dyn Hardware,
    ctx: &StageContext,
    transport: &mut T,
) -> Result<HeartbeatMsg, StageError> {
    let build = |message: String| StageError::Build { stage, message };
    let port = |source: PortError| StageError::Port { stage, source };
    let s = &config.scenario;
    let h = s.hemisphere;
    let hand_eye = config.hand_eye;
    let seeds = LoopSeeds::derive(config.file.seed);
    let t = timing(config, stage);
    let faults = &ctx.injector;
    let run_dir = ctx.run_dir.as_deref();
    match stage {
        StageId::Arm => {
            let store = run_dir.map(ArmStore::new);
            // A mock robot restarted with the stage starts where the last accepted command
            // took it (a real one reports its own pose).
            let resumed = store.as_ref().and_then(|s| s.load());
            let initial = resumed.map_or_else(
                || viewpoint_pose(&h, s.start, &hand_eye),
                |r| TcpPose(r.target),
            );
            let driver = hardware.arm_driver(config, initial).map_err(build)?;
            let a = &config.file.arm;
            let logic = ArmStage::new(
                driver,
                Workspace::around(&h, a.workspace_tolerance, hand_eye),
            );
            let poll = Duration::from_secs_f64(a.poll_ms / 1000.0);
            let mut arm = Arm::new(logic, poll);
            resume(&mut arm, store.as_ref().map(|s| s as &dyn Store<_>));
            host::run(transport, arm, t, faults, boxed(store)).map_err(port)
        }
        StageId::Capture => {
            let source: Box<dyn FrameSource> = match config.file.capture.backend {
                CaptureBackend::Synthetic => {
                    let g = config
                        .frame_geometry()
                        .ok_or_else(|| build("invalid frame geometry".into()))?;
                    Box::new(SyntheticPattern::new(g))
                }
                CaptureBackend::Render
                | CaptureBackend::Realsense
                | CaptureBackend::Bag
                | CaptureBackend::Rosbag2
                | CaptureBackend::Ros2
                | CaptureBackend::Mcap => hardware.frame_source(config).map_err(build)?,
            };
            let capture = Capture::new(CaptureStage::new(source));
            host::run(transport, capture, t, faults, None).map_err(port)
        }
        StageId::Detect => {
            let detector: Box<dyn aod_stages::stage::detect::Detector> =
                match config.file.detect.backend {
                    DetectBackend::Oracle => Box::new(Oracle::new(
                        s.simulated_sensor(),
                        h,
                        hand_eye,
                        seeds.detector,
                    )),
                    DetectBackend::Yolo => hardware.detector(config).map_err(build)?,
                };
            let detect = Detect::new(DetectStage::new(detector, h, hand_eye));
            host::run(transport, detect, t, faults, None).map_err(port)
        }
        StageId::Estimate => {
            let filter = ParticleFilter::from_scenario(&config.filter_config(), s)
                .map_err(|e| build(e.to_string()))?;
            let store = run_dir.map(crate::resume::estimate_store);
            let resumed = store.as_ref().and_then(|s| s.load());
            // The stage stores its own checkpoints, before each belief goes out.
            let mut estimate = Estimate::new(filter, s.file.basis, h, boxed(store));
            restore_from(&mut estimate, resumed);
            host::run(transport, estimate, t, faults, None).map_err(port)
        }
        StageId::Plan => {
            let p = &config.file.plan;
            let planner =
                aod_stages::planner::build(&p.planner, p.variant.as_deref(), seeds.planner)
                    .map_err(|e| build(e.to_string()))?;
            // The scenario's sensor model goes to the planner, as in the study.
            let logic =
                PlanStage::for_scenario(planner, s, stop_rule(config)).with_revisit(p.revisit);
            host::run(transport, Plan::new(logic, h, hand_eye), t, faults, None).map_err(port)
        }
    }
}

fn boxed<S, T: Store<S> + 'static>(store: Option<T>) -> Option<Box<dyn Store<S>>> {
    store.map(|s| Box::new(s) as Box<dyn Store<S>>)
}
