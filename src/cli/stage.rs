//! `aod stage NAME --config FILE`: one stage of the loop as a process of its own (what
//! `aod run` starts five of; also usable alone, e.g. from systemd).

use anyhow::{Context, anyhow};
use aod_pipeline::config::TransportKind;
use aod_pipeline::context::{Handover, StageContext};
use aod_pipeline::ipc::Ipc;
use aod_pipeline::launch::{StageError, run_stage};
use aod_pipeline::msg::StageId;
use aod_pipeline::rt;
use aod_pipeline::stop::{self, Stop};
use std::path::PathBuf;
use std::time::Duration;
use tracing::{debug, info, warn};

/// Arguments of `aod stage`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The stage: arm, capture, detect, estimate or plan.
    pub name: String,
    /// The pipeline configuration.
    #[arg(long, default_value = "config/mock.toml")]
    pub config: PathBuf,
}

/// When started by `aod run`, stop if the supervisor goes away, so a killed supervisor leaves
/// no stage behind. (A request of the token, not a SIGTERM raised here: `raise` signals this
/// watching thread alone, which blocks SIGTERM like every thread of the process.)
fn watch_supervisor(supervisor: Option<i32>, stop: Stop) {
    let Some(pid) = supervisor else {
        return;
    };
    let parent = nix::unistd::Pid::from_raw(pid);
    let spawned = std::thread::Builder::new()
        .name("supervisor-watch".into())
        .spawn(move || {
            loop {
                if nix::unistd::getppid() != parent {
                    warn!("the supervisor (pid {pid}) is gone: stopping");
                    stop.request();
                    return;
                }
                std::thread::sleep(Duration::from_millis(250));
            }
        });
    if let Err(e) = spawned {
        warn!("cannot watch the supervisor: {e}");
    }
}

/// Reports why the configuration does not let the stage start, and gives the exit status that
/// tells the supervisor not to restart it.
fn config_exit(e: &anyhow::Error) -> u8 {
    eprintln!("aod: error: {e:#}");
    aod_pipeline::context::EXIT_CONFIG
}

/// Runs one stage until SIGTERM/SIGINT (exit status
/// [`EXIT_CONFIG`](aod_pipeline::context::EXIT_CONFIG) when its configuration does not let
/// it start).
pub fn run(args: Args) -> anyhow::Result<u8> {
    let stage = StageId::from_name(&args.name).ok_or_else(|| {
        anyhow!(
            "unknown stage {:?}: expected one of arm, capture, detect, estimate, plan",
            args.name
        )
    })?;
    let (config, hardware) = match crate::cli::resolve::load(&args.config) {
        Ok(loaded) => loaded,
        Err(e) => {
            return Ok(config_exit(&e.context(format!(
                "loading the pipeline config for stage {stage}"
            ))));
        }
    };
    // SIGTERM/SIGINT reach the loop through the token, whichever thread they land on; taken
    // before any thread starts (the detector's, the checkpoint writer), so all of them block
    // the signals. The socket transport's waiter knows no token: it keeps iceoryx2's handler.
    let stop = Stop::new();
    if config.file.ipc.transport != TransportKind::Uds {
        stop::on_termination_signals(&stop)
            .with_context(|| format!("stage {stage}: taking SIGTERM/SIGINT"))?;
    }
    // What the supervisor handed over (nothing when started alone): run directory, faults.
    let ctx = StageContext::new(stage, &config, &Handover::from_env())
        .context("reading the faults handed over by the supervisor")?;
    // `[rt]`: the same decision the supervisor made, from the same privileges; it has warned
    // about each fallback once for the run, so a supervised stage only logs them.
    let (in_force, fallbacks) = rt::decide(&config.file.rt, &rt::Probe::this_process());
    for w in fallbacks {
        if ctx.supervisor_pid.is_some() {
            debug!("{w}");
        } else {
            warn!("{w}");
        }
    }
    for w in rt::apply(stage, &in_force) {
        warn!("{w}");
    }
    // Run alone, the stage holds the PM QoS request itself while it runs.
    let _latency_hold = match in_force.cpu_dma_latency_us {
        Some(us) if ctx.supervisor_pid.is_none() => {
            rt::hold_cpu_dma_latency(us).map_err(|e| warn!("{e}")).ok()
        }
        _ => None,
    };
    watch_supervisor(ctx.supervisor_pid, stop.clone());
    let hardware = hardware.with_robot_faults(ctx.injector.robot_faults());
    let connect = || {
        Ipc::new(&config.file.ipc, &format!("aod-{stage}"))
            .map(|ipc| ipc.stopped_by(stop.clone()))
            .with_context(|| format!("stage {stage}: connecting to shared memory"))
    };
    info!("stage {stage} up (pid {})", std::process::id());
    // The transport (`[ipc] transport`; `aod bench` compares them).
    let ran = match config.file.ipc.transport {
        TransportKind::Iceoryx2 => run_stage(stage, &config, &hardware, &ctx, &mut connect()?),
        TransportKind::Iceoryx2Memcpy => run_stage(
            stage,
            &config,
            &hardware,
            &ctx,
            &mut aod_pipeline::memcpy::Memcpy(connect()?),
        ),
        TransportKind::Uds => {
            let mut uds = aod_pipeline::uds::Uds::new(&config.file.ipc)
                .with_context(|| format!("stage {stage}: opening the socket directory"))?;
            run_stage(stage, &config, &hardware, &ctx, &mut uds)
        }
    };
    let c = match ran {
        Ok(c) => c,
        // Its logic or hardware could not be built from the configuration: not worth a
        // restart, and the supervisor knows it by the exit status.
        Err(e @ StageError::Build { .. }) => return Ok(config_exit(&anyhow::Error::new(e))),
        Err(e) => return Err(e.into()),
    };
    info!(
        "stage {stage} stopped: {} in, {} out, {} deadline misses, {} refused",
        c.processed, c.sent, c.deadline_misses, c.refused
    );
    // The last node of the domain to leave also removes iceoryx2's management segment, so a
    // stage run alone leaves nothing in /dev/shm either.
    if let Err(e) = aod_pipeline::ipc::cleanup::remove_domain_leftovers(&config.file.ipc) {
        tracing::debug!("cleaning up shared memory: {e}");
    }
    Ok(0)
}
