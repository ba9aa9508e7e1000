//! `aod stage NAME --config FILE`: one stage of the loop as a process of its own (what
//! `aod run` starts five of; also usable alone, e.g. from systemd).

use anyhow::{Context, anyhow};
use aod_pipeline::config::{ArmBackend, PipelineConfig, TransportKind};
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
        }
    }

    fn frame_source(&self, _config: &PipelineConfig) -> Result<Box<dyn FrameSource>, String> {
        Err("no external camera backend is configured".into())
    }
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
