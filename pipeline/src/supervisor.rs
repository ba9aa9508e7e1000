//! Running the whole loop: [`supervise`] starts the five stages as child processes over
//! iceoryx2 and watches them; [`run_in_process`] runs them as threads over the in-process
//! transport (deterministic for a seed: every stage consumes its input in order).

use crate::config::{PipelineConfig, RestartPolicy};
use crate::context::{Handover, StageContext};
use crate::inproc::Bus;
use crate::ipc::{self, Ipc};
use crate::launch::{Hardware, StageError, run_stage};
use crate::monitor::{Monitor, Progress, Summary};
use crate::msg::{ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, HeartbeatMsg, StageId};
use crate::port::{
    PortError, Receiver, Service, SliceReceiver, SliceSample, Transport, Waiter, Wake,
};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A port of the supervisor failed.
    #[error("supervisor: {0}")]
    Port(#[from] PortError),
    /// A stage failed.
    #[error(transparent)]
    Stage(#[from] StageError),
    /// A stage process could not be started.
    #[error("cannot start stage {stage}: {source}")]
    Spawn {
        /// The stage.
        stage: StageId,
        /// The OS error.
        source: std::io::Error,
    },
    /// A stage exited and the restart policy does not bring it back.
    #[error("stage {stage} exited ({status}) and is not restarted ({why})")]
    StageExited {
        /// The stage.
        stage: StageId,
        /// How it exited.
        status: String,
        /// Why it is not restarted.
        why: String,
    },
    /// No step completed for too long.
    #[error("no progress for {0:?} (stalled after {1} detections)")]
    Stalled(Duration, u64),
    /// SIGINT or SIGTERM.
    #[error("interrupted")]
    Interrupted,
    /// The robot made a safety stop: the loop is halted and the arm holds.
    #[error(
        "the robot is in a safety stop ({0}): the loop is halted and the arm holds; \
         an operator must clear the stop (UR pendant or dashboard) before the next run"
    )]
    SafetyStop(String),
}

/// A run's outcome: the summary, and the error if it did not finish.
pub struct Outcome {
    /// What was measured (also on error).
    pub summary: Summary,
    /// Why the run did not finish, if it did not.
    pub error: Option<RunError>,
}

struct Listen<T: Transport> {
    waiter: T::Waiter,
    det: T::Rx<DetectionMsg>,
    belief: T::SliceRx<BeliefHeader, f64>,
    cmd: T::Rx<CommandMsg>,
    arm: T::Rx<ArmStateMsg>,
    beat: T::Rx<HeartbeatMsg>,
}

impl<T: Transport> Listen<T> {
    fn new(t: &mut T) -> Result<Self, PortError> {
        let mut waiter = t.waiter()?;
        // Woken once per step, by the command (the last message of a step, so the step's
        // detection and belief are already queued), or by the timeout.
        Ok(Listen {
            det: t.quiet_receiver(Service::Detection, &mut waiter)?,
            belief: t.quiet_slice_receiver(Service::Belief, &mut waiter)?,
            cmd: t.receiver(Service::Command, &mut waiter)?,
            arm: t.quiet_receiver(Service::ArmState, &mut waiter)?,
            beat: t.quiet_receiver(Service::Heartbeat, &mut waiter)?,
            waiter,
        })
    }

    /// Waits, then feeds everything that arrived to the monitor. `false` on a stop request.
    fn pump(
        &mut self,
        m: &mut Monitor,
        timeout: Duration,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<bool, PortError> {
        let wake = self.waiter.wait(timeout)?;
        while let Some(d) = self.det.try_recv()? {
            m.on_detection(&d);
        }
        while let Some(b) = self.belief.try_recv()? {
            if let Some(p) = m.on_belief(b.header()) {
                progress(&p);
            }
        }
        while let Some(a) = self.arm.try_recv()? {
            m.on_arm_state(&a);
        }
        while let Some(c) = self.cmd.try_recv()? {
            m.on_command(&c);
        }
        while let Some(h) = self.beat.try_recv()? {
            m.on_heartbeat(&h);
        }
        Ok(wake != Wake::Stop)
    }
}

/// Runs the loop in this process, one thread per stage, over the in-process transport.
pub fn run_in_process(
    config: &PipelineConfig,
    hardware: &(dyn Hardware + Sync),
    progress: &mut dyn FnMut(&Progress),
) -> Outcome {
    let mut bus = Bus::new();
    let mut monitor = Monitor::new();
    let mut listen = match Listen::new(&mut bus) {
        Ok(l) => l,
        Err(e) => {
            return Outcome {
                summary: monitor.summary(),
                error: Some(e.into()),
            };
        }
    };
    let stall = Duration::from_millis(config.file.supervisor.stall_timeout_ms);
    let (done_tx, done_rx) = crossbeam_channel::unbounded();
    let error = std::thread::scope(|scope| {
        for stage in StageId::ALL {
            let mut bus = bus.clone();
            let done = done_tx.clone();
            scope.spawn(move || {
                let ctx = StageContext::standalone(stage);
                let r = run_stage(stage, config, hardware, &ctx, &mut bus);
                let _ = done.send((stage, r.err()));
            });
        }
        let mut last = (0, Instant::now());
        let error = loop {
            match listen.pump(&mut monitor, Duration::from_millis(50), progress) {
                Ok(true) => {}
                Ok(false) => break Some(RunError::Interrupted),
                Err(e) => break Some(e.into()),
            }
            if monitor.stop().is_some() {
                break None;
            }
            if let Ok((stage, err)) = done_rx.try_recv() {
                break Some(err.map_or_else(
                    || RunError::StageExited {
                        stage,
                        status: "returned".into(),
                        why: "in-process stages are not restarted".into(),
                    },
                    RunError::from,
                ));
            }
            if monitor.detections() != last.0 {
                last = (monitor.detections(), Instant::now());
            } else if last.1.elapsed() > stall {
                break Some(RunError::Stalled(stall, last.0));
            }
        };
        bus.stop();
        error
    });
    // Final heartbeats (deadline counters) arrive as the stages stop.
    let _ = listen.pump(&mut monitor, Duration::ZERO, progress);
    Outcome {
        summary: monitor.summary(),
        error,
    }
}

/// Waits until `p`'s stage has sent its first heartbeat (it sends it once its logic is
/// built), it has exited, or `limit` has passed; the watch loop deals with the last two.
fn await_ready<T: Transport>(
    p: &mut StageProc,
    monitor: &mut Monitor,
    listen: &mut Listen<T>,
    limit: Duration,
    progress: &mut dyn FnMut(&Progress),
) {
    let index = p.stage.index();
    while !monitor.alive_stages().contains(&index) {
        let exited = p
            .child
            .as_mut()
            .is_none_or(|c| !matches!(c.try_wait(), Ok(None)));
        if exited || p.started.elapsed() > limit {
            warn!(
                stage = p.stage.name(),
                "not ready after {:?}; starting the next stage anyway",
                p.started.elapsed()
            );
            return;
        }
        if !matches!(
            listen.pump(monitor, Duration::from_millis(10), progress),
            Ok(true)
        ) {
            return;
        }
    }
}

struct StageProc {
    stage: StageId,
    child: Option<Child>,
    restarts: u32,
    restart_at: Option<Instant>,
    /// When the current process was started (the heartbeat deadline counts from here).
    started: Instant,
    /// When it was restarted (for the restart window).
    restart_times: Vec<Instant>,
}

/// What the supervisor adds to a config's own settings.
#[derive(Debug, Clone, Default)]
pub struct Supervision {
    /// Faults on top of the config's `[[faults]]` (`aod run --fault SPEC`).
    pub faults: Vec<crate::fault::Fault>,
}

/// What every stage process of a run is handed.
struct ChildEnv {
    handover: Handover,
    /// The run directory (fault log, estimator checkpoint), removed when the run ends.
    dir: std::path::PathBuf,
    log: std::path::PathBuf,
}

fn run_dir() -> std::path::PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    std::env::temp_dir().join(format!(
        "aod-run-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ))
}

fn spawn(
    exe: &Path,
    config: &Path,
    stage: StageId,
    verbose: u8,
    env: &ChildEnv,
) -> Result<Child, RunError> {
    let mut cmd = Command::new(exe);
    env.handover.apply(&mut cmd);
    cmd.arg("stage")
        .arg(stage.name())
        .arg("--config")
        .arg(config);
    if verbose > 0 {
        cmd.arg(format!("-{}", "v".repeat(usize::from(verbose))));
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|source| RunError::Spawn { stage, source })
}

fn describe(s: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => "unknown".into(),
    }
}

/// Sends SIGTERM to every child, waits up to `grace`, then SIGKILLs what is left, and reaps.
fn stop_children(procs: &mut [StageProc], grace: Duration, mut pump: impl FnMut()) {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    for p in procs.iter_mut() {
        if let Some(c) = &p.child {
            let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
        }
    }
    let deadline = Instant::now() + grace;
    loop {
        let mut running = 0;
        for p in procs.iter_mut() {
            if let Some(c) = &mut p.child {
                match c.try_wait() {
                    Ok(Some(_)) | Err(_) => p.child = None,
                    Ok(None) => running += 1,
                }
            }
        }
        if running == 0 {
            return;
        }
        if Instant::now() >= deadline {
            break;
        }
        pump();
    }
    for p in procs.iter_mut() {
        if let Some(c) = &mut p.child {
            warn!("stage {} did not stop within {grace:?}: SIGKILL", p.stage);
            let _ = c.kill();
            let _ = c.wait();
            p.child = None;
        }
    }
}

/// The pids of the running stage processes (for tests and `ps`-like checks).
pub type StagePids = Vec<(StageId, u32)>;

/// Starts the five stages as processes (`exe stage NAME --config FILE`), watches progress
/// over shared memory until the loop ends, restarts stages by policy, stops them all, and
/// cleans up. `on_start` is told the children's pids.
pub fn supervise(
    config: &PipelineConfig,
    exe: &Path,
    verbose: u8,
    progress: &mut dyn FnMut(&Progress),
    on_start: &mut dyn FnMut(&StagePids),
) -> Outcome {
    supervise_with(
        config,
        exe,
        verbose,
        progress,
        on_start,
        &Supervision::default(),
    )
}

/// [`supervise`] with faults injected (see [`crate::fault`]).
pub fn supervise_with(
    config: &PipelineConfig,
    exe: &Path,
    verbose: u8,
    progress: &mut dyn FnMut(&Progress),
    on_start: &mut dyn FnMut(&StagePids),
    extra: &Supervision,
) -> Outcome {
    let t0 = Instant::now();
    let mut monitor = Monitor::new();
    monitor.workspace = Some(aod_stages::stage::arm::Workspace::around(
        &config.scenario.hemisphere,
        config.file.arm.workspace_tolerance,
    ));
    let dir = run_dir();
    let _ = std::fs::remove_dir_all(&dir);
    if let Err(e) = std::fs::create_dir_all(&dir) {
        warn!("cannot make the run directory {}: {e}", dir.display());
    }
    let log = dir.join("faults.log");
    let env = ChildEnv {
        handover: Handover {
            faults: extra.faults.iter().map(|f| f.spec.clone()).collect(),
            fault_log: Some(log.clone()),
            run_dir: Some(dir.clone()),
            supervisor_pid: i32::try_from(std::process::id()).ok(),
        },
        log,
        dir,
    };
    let mut plan = config.faults.clone();
    plan.extend(extra.faults.iter().cloned());
    let ipc_cfg = &config.file.ipc;
    match ipc::cleanup::cleanup_dead_nodes(ipc_cfg) {
        Ok(n) if n > 0 => info!("removed the leftovers of {n} dead node(s)"),
        _ => {}
    }
    ipc::cleanup::remove_services_hung_in_creation(ipc_cfg, Duration::from_millis(500));
    let mut ipc = match Ipc::new(ipc_cfg, "aod-supervisor") {
        Ok(i) => i,
        Err(e) => {
            return Outcome {
                summary: monitor.summary(),
                error: Some(e.into()),
            };
        }
    };
    let mut listen = match Listen::new(&mut ipc) {
        Ok(l) => l,
        Err(e) => {
            return Outcome {
                summary: monitor.summary(),
                error: Some(e.into()),
            };
        }
    };
    let sup = &config.file.supervisor;
    let mut procs: Vec<StageProc> = Vec::new();
    if plan
        .iter()
        .any(|f| f.kind == crate::fault::FaultKind::StaleShm)
        && let Err(e) = stale_shm(config, exe, &env, &mut monitor, &mut listen, t0)
    {
        return Outcome {
            summary: monitor.summary(),
            error: Some(e),
        };
    }
    // Consumers first, so the producers' first messages find their subscribers.
    let order = [
        StageId::Plan,
        StageId::Estimate,
        StageId::Detect,
        StageId::Capture,
        StageId::Arm,
    ];
    let mut error = None;
    for stage in order {
        match spawn(exe, &config.path, stage, verbose, &env) {
            Ok(child) => procs.push(StageProc {
                stage,
                child: Some(child),
                restarts: 0,
                restart_at: None,
                started: Instant::now(),
                restart_times: Vec::new(),
            }),
            Err(e) => {
                error = Some(e);
                break;
            }
        }
        if stage != StageId::Arm
            && let Some(p) = procs.last_mut()
        {
            // The loop starts when the arm sends its first state; a stage still loading its
            // model or scene then would pick that state up late, and its first hop would
            // measure its start-up.
            let limit = Duration::from_millis(sup.heartbeat_timeout_ms);
            await_ready(p, &mut monitor, &mut listen, limit, progress);
        }
    }
    if error.is_none() {
        let pids: StagePids = procs
            .iter()
            .filter_map(|p| p.child.as_ref().map(|c| (p.stage, c.id())))
            .collect();
        on_start(&pids);
        error = watch(
            &Ctx {
                config,
                exe,
                verbose,
                env: &env,
                t0,
            },
            &mut monitor,
            &mut listen,
            &mut procs,
            progress,
        );
    }
    let grace = Duration::from_millis(sup.stop_timeout_ms);
    stop_children(&mut procs, grace, || {
        let _ = listen.pump(&mut monitor, Duration::from_millis(20), &mut |_| {});
    });
    let _ = listen.pump(&mut monitor, Duration::ZERO, &mut |_| {});
    drop(listen);
    drop(ipc);
    match ipc::cleanup::remove_domain_leftovers(ipc_cfg) {
        Ok(true) => {}
        Ok(false) => warn!("other nodes of this iceoryx2 domain are still alive"),
        Err(e) => warn!("cleaning up shared memory: {e}"),
    }
    monitor.faults.faults_injected = crate::fault::read_log(&env.log).len() as u64;
    let (to_robot, twice) = crate::resume::arm_log_figures(&env.dir);
    monitor.faults.commands_to_robot = to_robot;
    monitor.faults.commands_executed_twice = twice;
    let _ = std::fs::remove_dir_all(&env.dir);
    Outcome {
        summary: monitor.summary(),
        error,
    }
}

struct Ctx<'a> {
    config: &'a PipelineConfig,
    exe: &'a Path,
    verbose: u8,
    env: &'a ChildEnv,
    t0: Instant,
}

fn event(m: &mut Monitor, t0: Instant, stage: &str, what: &str, cause: String) {
    info!(stage, event = what, "{cause}");
    m.faults.events.push(crate::fault::Event {
        t_ms: t0.elapsed().as_millis() as u64,
        stage: stage.to_string(),
        event: what.to_string(),
        cause,
    });
}

/// The `stale-shm` fault: a stage process of this domain is SIGKILLed once its ports are up,
/// leaving its shared memory behind, and the supervisor cleans it up as at any start.
fn stale_shm<T: Transport>(
    config: &PipelineConfig,
    exe: &Path,
    env: &ChildEnv,
    monitor: &mut Monitor,
    listen: &mut Listen<T>,
    t0: Instant,
) -> Result<(), RunError> {
    let stage = StageId::Capture;
    let mut child = Command::new(exe)
        .arg("stage")
        .arg(stage.name())
        .arg("--config")
        .arg(&config.path)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|source| RunError::Spawn { stage, source })?;
    let pid = child.id();
    let watchdog = Instant::now();
    while !monitor.beat_at.contains_key(&pid) && watchdog.elapsed() < Duration::from_secs(60) {
        if matches!(child.try_wait(), Ok(Some(_))) {
            break;
        }
        listen.pump(monitor, Duration::from_millis(20), &mut |_| {})?;
    }
    let _ = child.kill();
    let _ = child.wait();
    let line = format!("0 stale-shm (pid {pid})\n");
    let _ = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&env.log)
        .and_then(|mut f| std::io::Write::write_all(&mut f, line.as_bytes()));
    let n = ipc::cleanup::cleanup_dead_nodes(&config.file.ipc).unwrap_or(0);
    event(
        monitor,
        t0,
        "supervisor",
        "stale-shm",
        format!("SIGKILLed a {stage} stage (pid {pid}); removed the leftovers of {n} dead node(s)"),
    );
    monitor.beat_at.remove(&pid);
    Ok(())
}

fn watch<T: Transport>(
    ctx: &Ctx<'_>,
    monitor: &mut Monitor,
    listen: &mut Listen<T>,
    procs: &mut [StageProc],
    progress: &mut dyn FnMut(&Progress),
) -> Option<RunError> {
    let (config, exe, verbose, t0) = (ctx.config, ctx.exe, ctx.verbose, ctx.t0);
    let sup = &config.file.supervisor;
    let stall = Duration::from_millis(sup.stall_timeout_ms);
    let hung_after = Duration::from_millis(sup.heartbeat_timeout_ms);
    let window = Duration::from_millis(sup.restart_window_ms);
    let mut last = (0, Instant::now());
    loop {
        match listen.pump(monitor, Duration::from_millis(50), progress) {
            Ok(true) => {}
            Ok(false) => return Some(RunError::Interrupted),
            Err(e) => return Some(e.into()),
        }
        if monitor.stop().is_some() {
            return None;
        }
        if let Some(s) = &monitor.faults.safety_stop {
            let s = s.clone();
            event(monitor, t0, "arm", "safety-stop", s.clone());
            return Some(RunError::SafetyStop(s));
        }
        for p in procs.iter_mut() {
            if let Some(at) = p.restart_at {
                if Instant::now() >= at {
                    // The dead process's shared memory goes before its successor starts, and
                    // so do services it left half-created.
                    let n = ipc::cleanup::cleanup_dead_nodes(&config.file.ipc).unwrap_or(0);
                    let hung = ipc::cleanup::remove_services_hung_in_creation(
                        &config.file.ipc,
                        Duration::from_millis(500),
                    );
                    match spawn(exe, &config.path, p.stage, verbose, ctx.env) {
                        Ok(c) => {
                            event(
                                monitor,
                                t0,
                                p.stage.name(),
                                "restarted",
                                format!(
                                    "restart {} as pid {} (removed {n} dead node(s), \
                                     {hung} half-created service(s))",
                                    p.restarts,
                                    c.id()
                                ),
                            );
                            p.child = Some(c);
                            p.restart_at = None;
                            p.started = Instant::now();
                        }
                        Err(e) => return Some(e),
                    }
                }
                continue;
            }
            let Some(child) = &mut p.child else { continue };
            let mut cause = None;
            let status = match child.try_wait() {
                Ok(Some(s)) => s,
                Ok(None) => {
                    // Alive as a process; hung if it stopped beating.
                    let since = monitor
                        .beat_at
                        .get(&child.id())
                        .copied()
                        .map_or(p.started, |b| b.max(p.started));
                    if since.elapsed() <= hung_after {
                        continue;
                    }
                    let _ = child.kill();
                    match child.wait() {
                        Ok(s) => {
                            cause = Some(format!(
                                "hung: no heartbeat for {} ms; SIGKILLed",
                                since.elapsed().as_millis()
                            ));
                            s
                        }
                        Err(e) => {
                            return Some(RunError::Spawn {
                                stage: p.stage,
                                source: e,
                            });
                        }
                    }
                }
                Err(e) => {
                    return Some(RunError::Spawn {
                        stage: p.stage,
                        source: e,
                    });
                }
            };
            p.child = None;
            let hung = cause.is_some();
            let cause = cause.unwrap_or_else(|| describe(status));
            event(
                monitor,
                t0,
                p.stage.name(),
                if hung { "hung" } else { "exited" },
                cause.clone(),
            );
            let failed = hung || !status.success();
            let recent = if window.is_zero() {
                p.restarts as usize
            } else {
                p.restart_times
                    .iter()
                    .filter(|t| t.elapsed() <= window)
                    .count()
            };
            let allowed = match sup.restart {
                RestartPolicy::Never => Err("restart policy `never`".to_string()),
                RestartPolicy::OnFailure if !failed => {
                    Err("it exited cleanly and the policy is `on-failure`".into())
                }
                _ if recent >= sup.max_restarts as usize => Err(if window.is_zero() {
                    format!("{} restarts used up", sup.max_restarts)
                } else {
                    format!("{} restarts within {window:?} used up", sup.max_restarts)
                }),
                _ => Ok(()),
            };
            if let Err(why) = allowed {
                event(monitor, t0, p.stage.name(), "gave-up", why.clone());
                return Some(RunError::StageExited {
                    stage: p.stage,
                    status: cause,
                    why,
                });
            }
            let backoff = Duration::from_millis(sup.backoff_ms.saturating_mul(1 << recent.min(16)));
            warn!("stage {} {cause}; restarting in {backoff:?}", p.stage,);
            p.restarts += 1;
            p.restart_times.push(Instant::now());
            monitor.restarts += 1;
            *monitor
                .faults
                .restarts_by_stage
                .entry(p.stage.name().to_string())
                .or_insert(0) += 1;
            p.restart_at = Some(Instant::now() + backoff);
        }
        if monitor.detections() != last.0 {
            last = (monitor.detections(), Instant::now());
        } else if last.1.elapsed() > stall {
            return Some(RunError::Stalled(stall, last.0));
        }
    }
}
