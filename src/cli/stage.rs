//! `aod stage NAME --config FILE`: one stage of the loop as a process of its own (what
//! `aod run` starts five of; also usable alone, e.g. from systemd).

use anyhow::{Context, anyhow};
use aod_pipeline::config::{ArmBackend, CaptureBackend, PipelineConfig, TransportKind};
use aod_pipeline::ipc::Ipc;
use aod_pipeline::msg::StageId;
use aod_pipeline::stages::{Hardware, host_config, run_stage};
use aod_stages::arm::{ArmDriver, TcpPose};
use aod_stages::stage::capture::FrameSource;
use std::path::PathBuf;
use std::time::Duration;
use tracing::{info, warn};

/// Arguments of `aod stage`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The stage: arm, capture, detect, estimate or plan.
    pub name: String,
    /// The pipeline configuration.
    #[arg(long, default_value = "config/mock.toml")]
    pub config: PathBuf,
}

/// The hardware of a config: the mocks in `aod-hw-mocks` (and, later, the real drivers).
pub struct ConfiguredHardware;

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
                let ur = a.ur.as_ref().ok_or("the ur backend needs [arm.ur]")?;
                match mock_ur(config)? {
                    Some(mock) => {
                        aod_hw_mocks::ur_mock::MockedUrDriver::spawn(&mock, ur, Some(initial))
                            .map(|d| Box::new(FaultyMockUr(d)) as Box<dyn ArmDriver>)
                            .map_err(|e| format!("[arm.mock_ur]: {e}"))
                    }
                    None => aod_stages::ur::UrDriver::connect(ur)
                        .map(|d| Box::new(d) as Box<dyn ArmDriver>)
                        .map_err(|e| format!("{}: {e}", ur.host)),
                }
            }
        }
    }

    fn frame_source(&self, config: &PipelineConfig) -> Result<Box<dyn FrameSource>, String> {
        let c = &config.file.capture;
        match c.backend {
            CaptureBackend::Synthetic => {
                Ok(Box::new(aod_stages::stage::capture::SyntheticPattern::new(
                    config.frame_geometry().ok_or("invalid frame geometry")?,
                )))
            }
            CaptureBackend::Render => {
                let path = c
                    .scene
                    .as_ref()
                    .ok_or("the render backend needs capture.scene")?;
                let scene =
                    aod_hw_mocks::render::SceneConfig::load(path).map_err(|e| e.to_string())?;
                let resolution = aod_hw_mocks::render::Resolution {
                    width: c.width,
                    height: c.height,
                };
                aod_hw_mocks::render::SyntheticCamera::new(
                    &scene,
                    resolution,
                    nalgebra::Isometry3::identity(),
                )
                .map(|cam| Box::new(cam) as Box<dyn FrameSource>)
                .map_err(|e| format!("{}: {e}", path.display()))
            }
            CaptureBackend::Replay => {
                let dir = c
                    .replay
                    .as_ref()
                    .ok_or("the replay backend needs capture.replay")?;
                aod_hw_mocks::replay::ReplaySource::open(dir)
                    .map(|r| Box::new(r) as Box<dyn FrameSource>)
                    .map_err(|e| format!("{}: {e}", dir.display()))
            }
            CaptureBackend::Realsense => realsense(config),
        }
    }

    fn validate(&self, config: &PipelineConfig) -> Result<(), String> {
        mock_ur(config).map(|_| ())
    }
}

/// The in-process mock UR with the fault plan's robot faults (`protective-stop:arm@step=N`,
/// `disconnect:arm@step=N`) injected into the controller right after the step's move is sent.
struct FaultyMockUr(aod_hw_mocks::ur_mock::MockedUrDriver);

impl ArmDriver for FaultyMockUr {
    fn move_to(&mut self, target: &TcpPose, seq: u64) -> Result<(), aod_stages::arm::ArmError> {
        self.0.move_to(target, seq)?;
        let a = aod_pipeline::fault::take_robot_faults();
        if a.protective_stop {
            self.0
                .mock()
                .inject(aod_hw_mocks::ur_mock::Fault::ProtectiveStop);
        }
        if a.disconnect {
            self.0
                .mock()
                .inject(aod_hw_mocks::ur_mock::Fault::DropConnections);
        }
        Ok(())
    }

    fn poll(&mut self) -> Result<aod_stages::arm::ArmStatus, aod_stages::arm::ArmError> {
        self.0.poll()
    }
}

/// The `[arm.mock_ur]` table, parsed.
fn mock_ur(config: &PipelineConfig) -> Result<Option<aod_hw_mocks::ur_mock::MockUrConfig>, String> {
    match &config.file.arm.mock_ur {
        None => Ok(None),
        Some(t) => toml::Value::Table(t.clone())
            .try_into()
            .map(Some)
            .map_err(|e| format!("{}: field `arm.mock_ur`: {e}", config.path.display())),
    }
}

#[cfg(feature = "realsense")]
fn realsense(config: &PipelineConfig) -> Result<Box<dyn FrameSource>, String> {
    let c = &config.file.capture;
    let rs = aod_hw_mocks::realsense::RealSenseConfig {
        width: c.width,
        height: c.height,
        fps: c.fps.unwrap_or(30),
        serial: c.serial.clone(),
        timeout_ms: 2000,
    };
    aod_hw_mocks::realsense::RealSenseCamera::open(&rs)
        .map(|cam| Box::new(cam) as Box<dyn FrameSource>)
        .map_err(|e| e.to_string())
}

#[cfg(not(feature = "realsense"))]
fn realsense(_config: &PipelineConfig) -> Result<Box<dyn FrameSource>, String> {
    Err(
        "capture backend `realsense`: this aod was built without the `realsense` feature \
         (cargo build --release --features realsense)"
            .into(),
    )
}

/// When started by `aod run`, stop (SIGTERM to ourselves) if the supervisor goes away, so a
/// killed supervisor leaves no stage behind.
fn watch_supervisor() {
    let Some(pid) = std::env::var("AOD_SUPERVISOR_PID")
        .ok()
        .and_then(|p| p.parse::<i32>().ok())
    else {
        return;
    };
    let parent = nix::unistd::Pid::from_raw(pid);
    let spawned = std::thread::Builder::new()
        .name("supervisor-watch".into())
        .spawn(move || {
            loop {
                if nix::unistd::getppid() != parent {
                    warn!("the supervisor (pid {pid}) is gone: stopping");
                    let _ = nix::sys::signal::raise(nix::sys::signal::Signal::SIGTERM);
                    return;
                }
                std::thread::sleep(Duration::from_millis(250));
            }
        });
    if let Err(e) = spawned {
        warn!("cannot watch the supervisor: {e}");
    }
}

/// Runs one stage until SIGTERM/SIGINT.
pub fn run(args: Args) -> anyhow::Result<u8> {
    let stage = StageId::from_name(&args.name).ok_or_else(|| {
        anyhow!(
            "unknown stage {:?}: expected one of arm, capture, detect, estimate, plan",
            args.name
        )
    })?;
    let config = PipelineConfig::load(&args.config)
        .with_context(|| format!("loading the pipeline config for stage {stage}"))?;
    for w in aod_pipeline::rt::apply(stage.name(), host_config(&config, stage)) {
        warn!("{w}");
    }
    watch_supervisor();
    // The fault plan: the config's `[[faults]]` and what `aod run --fault` passed down.
    let faults = aod_pipeline::fault::from_env(&aod_pipeline::fault::of_config(&config))
        .context("reading AOD_FAULTS")?;
    if !faults.is_empty() {
        let log = std::env::var_os(aod_pipeline::fault::ENV_FAULT_LOG).map(PathBuf::from);
        aod_pipeline::fault::install(aod_pipeline::fault::Injector::new(
            stage,
            faults,
            config.file.seed,
            log,
        ));
    }
    let connect = || {
        Ipc::new(&config.file.ipc, &format!("aod-{stage}"))
            .with_context(|| format!("stage {stage}: connecting to shared memory"))
    };
    info!("stage {stage} up (pid {})", std::process::id());
    // The transport (`[ipc] transport`; `aod bench` compares them).
    let c = match config.file.ipc.transport {
        TransportKind::Iceoryx2 => run_stage(stage, &config, &ConfiguredHardware, &mut connect()?)?,
        TransportKind::Iceoryx2Memcpy => run_stage(
            stage,
            &config,
            &ConfiguredHardware,
            &mut aod_pipeline::bench::Memcpy(connect()?),
        )?,
        TransportKind::Uds => {
            let mut uds = aod_pipeline::uds::Uds::new(&config.file.ipc)
                .with_context(|| format!("stage {stage}: opening the socket directory"))?;
            run_stage(stage, &config, &ConfiguredHardware, &mut uds)?
        }
    };
    info!(
        "stage {stage} stopped: {} in, {} out, {} deadline misses, {} refused",
        c.processed, c.sent, c.deadline_misses, c.refused
    );
    // The last node of the domain to leave also removes iceoryx2's management segment, so a
    // stage run alone leaves nothing in /dev/shm either.
    if let Err(e) = aod_pipeline::ipc::remove_domain_leftovers(&config.file.ipc) {
        tracing::debug!("cleaning up shared memory: {e}");
    }
    Ok(0)
}
