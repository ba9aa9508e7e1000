//! Running the whole loop: [`supervise`] starts the five stages as child processes over
//! iceoryx2 and watches them; [`run_in_process`] runs them as threads over the in-process
//! transport (deterministic for a seed: every stage consumes its input in order).
//!
//! [`StageProcs`] is the one place stage processes are spawned (`aod stage NAME --config
//! FILE`, the [`Handover`] in their environment, by a [`Launcher`]), polled for their exit,
//! described, and stopped (SIGTERM, a grace period, SIGKILL); `aod run`, `aod soak` (through
//! [`supervise_with`]) and `aod bench` all start their stages through it.
//!
//! ```no_run
//! use aod_pipeline::context::Handover;
//! use aod_pipeline::msg::StageId;
//! use aod_pipeline::supervisor::{Domain, Launcher, StageProcs};
//! use std::time::Duration;
//! let mut procs = StageProcs::new(Launcher {
//!     exe: "target/debug/aod".into(),
//!     config: "config/mock.toml".into(),
//!     handover: Handover::default(),
//!     verbose: 0,
//!     domain: Domain::Inherited,
//!     quiet: false,
//! });
//! procs.start(StageId::Plan)?;
//! if let Some(exit) = procs.exited() {
//!     eprintln!("stage {} exited ({})", exit.stage, exit.describe());
//! }
//! procs.stop_all(Duration::from_secs(3), || std::thread::sleep(Duration::from_millis(20)));
//! # Ok::<(), aod_pipeline::supervisor::RunError>(())
//! ```

use crate::child::{self, Child, ChildError, Pipe, Spawn};
use crate::config::{PipelineConfig, RestartPolicy};
use crate::context::{Handover, StageContext};
use crate::inproc::Bus;
use crate::ipc::{self, Ipc};
use crate::launch::{Hardware, StageError, run_stage};
use crate::listen::{Handler, Listener, Subscriptions, Take};
use crate::monitor::{Monitor, Progress, Summary};
use crate::msg::{ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, HeartbeatMsg, StageId};
use crate::port::{PortError, Transport, Wake};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::sync::{Arc, Mutex, MutexGuard};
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
    /// A stage process could not be started, or waited for (the error names the stage).
    #[error("{source}")]
    Spawn {
        /// The stage.
        stage: StageId,
        /// What went wrong with its process.
        source: ChildError,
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

/// How the supervisor listens: to detections, beliefs, commands, arm states and
/// heartbeats, woken only by the command (the last message of a step, so the step's detection
/// and belief are already queued; once per step, so it does not compete with the stages on
/// every hop), or by the timeout.
const LISTEN: Subscriptions = Subscriptions {
    frame: Take::Not,
    command: Take::Wakes,
    ..Subscriptions::all(Take::Quiet)
};

/// The supervisor's handler: every message to the monitor, each progress line it makes to
/// `progress`.
struct Watch<'a> {
    monitor: &'a mut Monitor,
    progress: &'a mut dyn FnMut(&Progress),
}

impl Handler for Watch<'_> {
    fn on_arm_state(&mut self, a: &ArmStateMsg) {
        self.monitor.on_arm_state(a);
    }
    fn on_detection(&mut self, d: &DetectionMsg) {
        self.monitor.on_detection(d);
    }
    fn on_belief(&mut self, b: &BeliefHeader, _: &[f64]) {
        if let Some(p) = self.monitor.on_belief(b) {
            (self.progress)(&p);
        }
    }
    fn on_command(&mut self, c: &CommandMsg) {
        self.monitor.on_command(c);
    }
    fn on_heartbeat(&mut self, h: &HeartbeatMsg) {
        self.monitor.on_heartbeat(h);
    }
}

/// Waits at most `timeout`, then feeds everything that arrived to the monitor. `false` on a
/// stop request.
fn pump<T: Transport>(
    listen: &mut Listener<T>,
    monitor: &mut Monitor,
    timeout: Duration,
    progress: &mut dyn FnMut(&Progress),
) -> Result<bool, PortError> {
    let wake = listen.pump(timeout, &mut Watch { monitor, progress })?;
    Ok(wake != Wake::Stop)
}

/// Runs the loop in this process, one thread per stage, over the in-process transport, until
/// the run ends or `stop` is requested.
pub fn run_in_process(
    config: &PipelineConfig,
    hardware: &(dyn Hardware + Sync),
    stop: &crate::stop::Stop,
    progress: &mut dyn FnMut(&Progress),
) -> Outcome {
    let mut bus = Bus::with_stop(stop.clone());
    let mut monitor = Monitor::new();
    let mut listen = match Listener::open(&mut bus, LISTEN) {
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
            match pump(
                &mut listen,
                &mut monitor,
                Duration::from_millis(50),
                progress,
            ) {
                Ok(true) => {}
                Ok(false) => break Some(RunError::Interrupted),
                Err(e) => break Some(e.into()),
            }
            if monitor.stop().is_some() {
                break None;
            }
            if let Ok((stage, err)) = done_rx.try_recv() {
                // The stage threads wake on the stop as the listener does: one may have
                // returned on it before the listener looked.
                if stop.requested() {
                    break Some(RunError::Interrupted);
                }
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
    let _ = pump(&mut listen, &mut monitor, Duration::ZERO, progress);
    Outcome {
        summary: monitor.summary(),
        error,
    }
}

/// Where a stage process takes its iceoryx2 domain (root and prefix) from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Domain {
    /// The config, with this process's `AOD_IPC_ROOT` / `AOD_IPC_PREFIX` passed on (the
    /// stages apply them as this process did when it loaded the config: `aod run`).
    Inherited,
    /// The config alone: this process's overrides are not passed on (a config written for
    /// the children that names its own domain: `aod bench`'s cases).
    ConfigOnly,
}

/// How the stage processes of a run are started: `exe stage NAME --config FILE [-v…]`, the
/// handover in their environment, stdin and stdout closed.
#[derive(Debug, Clone)]
pub struct Launcher {
    /// The `aod` executable.
    pub exe: PathBuf,
    /// The pipeline config every stage loads.
    pub config: PathBuf,
    /// What every stage is handed (faults, fault log, run directory, the supervisor's pid).
    pub handover: Handover,
    /// How many `-v` the stages get.
    pub verbose: u8,
    /// Where the stages take their iceoryx2 domain from.
    pub domain: Domain,
    /// Their stderr goes to `/dev/null` instead of ours.
    pub quiet: bool,
}

impl Launcher {
    /// Starts one process of `stage`: stdout to `/dev/null`, stderr ours (or nowhere, when
    /// quiet); its readiness is its first heartbeat, which the supervisor waits for.
    pub fn spawn(&self, stage: StageId) -> Result<Child, RunError> {
        Spawn::new(format!("the {stage} stage"), self.command(stage))
            .stdout(Pipe::Null)
            .stderr(if self.quiet {
                Pipe::Null
            } else {
                Pipe::Inherit
            })
            .start()
            .map_err(|source| RunError::Spawn { stage, source })
    }

    /// The command line and environment of `stage`'s process.
    fn command(&self, stage: StageId) -> Command {
        let mut cmd = Command::new(&self.exe);
        self.handover.apply(&mut cmd);
        if self.domain == Domain::ConfigOnly {
            crate::context::without_ipc_overrides(&mut cmd);
        }
        cmd.arg("stage")
            .arg(stage.name())
            .arg("--config")
            .arg(&self.config);
        if self.verbose > 0 {
            cmd.arg(format!("-{}", "v".repeat(usize::from(self.verbose))));
        }
        cmd
    }
}

/// How a stage process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exit {
    /// The stage.
    pub stage: StageId,
    /// Its pid.
    pub pid: u32,
    /// Its exit status.
    pub status: ExitStatus,
}

impl Exit {
    /// `exit status N` or `signal N`.
    pub fn describe(&self) -> String {
        child::describe(self.status)
    }
}

/// The pids of a run's stage processes as they are now (restarts included), shared with
/// another thread: `aod soak` signals its victims through it. A process leaves it when it is
/// reaped, under the same lock as [`LivePids::signal`], so a signal never reaches a reused pid.
#[derive(Debug, Clone, Default)]
pub struct LivePids(Arc<Mutex<BTreeMap<StageId, u32>>>);

impl LivePids {
    fn lock(&self) -> MutexGuard<'_, BTreeMap<StageId, u32>> {
        // A holder that panicked left a valid map: every update is one insert or remove.
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The pid of `stage`'s process, if one is running.
    pub fn get(&self, stage: StageId) -> Option<u32> {
        self.lock().get(&stage).copied()
    }

    /// Sends `signal` to `stage`'s process if one is running and has not exited yet (an
    /// exited one not yet reaped is passed over); its pid when the signal was delivered.
    pub fn signal(&self, stage: StageId, signal: nix::sys::signal::Signal) -> Option<u32> {
        use nix::sys::wait::{Id, WaitPidFlag, WaitStatus, waitid};
        let live = self.lock();
        let pid = *live.get(&stage)?;
        let raw = nix::unistd::Pid::from_raw(i32::try_from(pid).ok()?);
        // Looks at the child's state without reaping it (WNOWAIT).
        let flags = WaitPidFlag::WEXITED | WaitPidFlag::WNOHANG | WaitPidFlag::WNOWAIT;
        if !matches!(waitid(Id::Pid(raw), flags), Ok(WaitStatus::StillAlive)) {
            return None;
        }
        nix::sys::signal::kill(raw, signal).ok().map(|()| pid)
    }
}

/// One stage's process slot: the running child, if any, and the supervisor's restart
/// bookkeeping.
struct StageProc {
    stage: StageId,
    child: Option<Child>,
    /// When the current process was started (the heartbeat deadline counts from here).
    started: Instant,
    restarts: u32,
    restart_at: Option<Instant>,
    /// When it was restarted (for the restart window).
    restart_times: Vec<Instant>,
}

/// The stage processes of a run: started by one [`Launcher`], polled, stopped together, each
/// reaped exactly once.
pub struct StageProcs {
    launcher: Launcher,
    procs: Vec<StageProc>,
    live: LivePids,
}

impl StageProcs {
    /// No process yet.
    pub fn new(launcher: Launcher) -> Self {
        Self::with_live(launcher, LivePids::default())
    }

    /// The same, publishing the running pids into `live`.
    pub fn with_live(launcher: Launcher, live: LivePids) -> Self {
        StageProcs {
            launcher,
            procs: Vec::new(),
            live,
        }
    }

    /// Starts a process of `stage`, after those already started.
    pub fn start(&mut self, stage: StageId) -> Result<(), RunError> {
        let child = self.launcher.spawn(stage)?;
        self.live.lock().insert(stage, child.pid());
        self.procs.push(StageProc {
            stage,
            child: Some(child),
            started: Instant::now(),
            restarts: 0,
            restart_at: None,
            restart_times: Vec::new(),
        });
        Ok(())
    }

    /// Starts a new process in slot `i` (its last one has been reaped); its pid.
    fn restart(&mut self, i: usize) -> Result<u32, RunError> {
        let stage = self.procs[i].stage;
        let child = self.launcher.spawn(stage)?;
        let pid = child.pid();
        self.live.lock().insert(stage, pid);
        let p = &mut self.procs[i];
        p.child = Some(child);
        p.restart_at = None;
        p.started = Instant::now();
        Ok(pid)
    }

    /// The running processes' pids, in start order.
    pub fn pids(&self) -> StagePids {
        self.procs
            .iter()
            .filter_map(|p| p.child.as_ref().map(|c| (p.stage, c.pid())))
            .collect()
    }

    /// Whether slot `i`'s process has exited: if so it is reaped and the slot emptied, so
    /// each exit is reported once.
    fn poll(&mut self, i: usize) -> Result<Option<Exit>, ChildError> {
        let mut live = self.live.lock();
        let p = &mut self.procs[i];
        let Some(child) = &mut p.child else {
            return Ok(None);
        };
        let pid = child.pid();
        let status = child.try_wait();
        if !matches!(status, Ok(None)) {
            p.child = None;
            live.remove(&p.stage);
        }
        Ok(status?.map(|status| Exit {
            stage: p.stage,
            pid,
            status,
        }))
    }

    /// SIGKILLs slot `i`'s process and reaps it.
    fn kill(&mut self, i: usize) -> Result<Option<Exit>, ChildError> {
        let mut live = self.live.lock();
        let p = &mut self.procs[i];
        let Some(mut child) = p.child.take() else {
            return Ok(None);
        };
        live.remove(&p.stage);
        let pid = child.pid();
        let status = child.kill()?;
        Ok(Some(Exit {
            stage: p.stage,
            pid,
            status,
        }))
    }

    /// The first process found to have exited since the last look, reaped.
    pub fn exited(&mut self) -> Option<Exit> {
        (0..self.procs.len()).find_map(|i| self.poll(i).ok().flatten())
    }

    /// Whether `stage`'s process is still running. An exit found here is kept for
    /// [`StageProcs::exited`] and the watch loop to report and act on (the child caches its
    /// status); only its pid leaves the live pids, as it is reaped.
    fn running(&mut self, stage: StageId) -> bool {
        let mut live = self.live.lock();
        let Some(p) = self.procs.iter_mut().find(|p| p.stage == stage) else {
            return false;
        };
        let Some(child) = &mut p.child else {
            return false;
        };
        if matches!(child.try_wait(), Ok(None)) {
            return true;
        }
        live.remove(&stage);
        false
    }

    /// SIGKILLs every process and reaps it.
    pub fn kill_all(&mut self) {
        for i in 0..self.procs.len() {
            let _ = self.kill(i);
        }
    }

    /// Sends SIGTERM to every process, waits up to `grace` (calling `pump` meanwhile; it
    /// should wait a little), then SIGKILLs what is left, and reaps.
    pub fn stop_all(&mut self, grace: Duration, mut pump: impl FnMut()) {
        for p in &self.procs {
            if let Some(c) = &p.child {
                c.signal(nix::sys::signal::Signal::SIGTERM);
            }
        }
        let deadline = Instant::now() + grace;
        loop {
            let mut running = 0;
            for i in 0..self.procs.len() {
                if matches!(self.poll(i), Ok(None)) && self.procs[i].child.is_some() {
                    running += 1;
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
        for i in 0..self.procs.len() {
            if self.procs[i].child.is_some() {
                warn!(
                    "stage {} did not stop within {grace:?}: SIGKILL",
                    self.procs[i].stage
                );
                let _ = self.kill(i);
            }
        }
    }
}

impl Drop for StageProcs {
    /// No stage outlives its owner, even on an early return.
    fn drop(&mut self) {
        self.kill_all();
    }
}

/// Waits until the last started stage has sent its first heartbeat (it sends it once its
/// logic is built), it has exited, or `limit` has passed; the watch loop deals with the
/// last two.
fn await_ready<T: Transport>(
    procs: &mut StageProcs,
    monitor: &mut Monitor,
    listen: &mut Listener<T>,
    limit: Duration,
    progress: &mut dyn FnMut(&Progress),
) {
    let Some((stage, started)) = procs.procs.last().map(|p| (p.stage, p.started)) else {
        return;
    };
    while !monitor.alive_stages().contains(&stage.index()) {
        if !procs.running(stage) || started.elapsed() > limit {
            warn!(
                stage = stage.name(),
                "not ready after {:?}; starting the next stage anyway",
                started.elapsed()
            );
            return;
        }
        if !matches!(
            pump(listen, monitor, Duration::from_millis(10), progress),
            Ok(true)
        ) {
            return;
        }
    }
}

/// What the supervisor adds to a config's own settings.
#[derive(Debug, Clone, Default)]
pub struct Supervision {
    /// Faults on top of the config's `[[faults]]` (`aod run --fault SPEC`).
    pub faults: Vec<crate::fault::Fault>,
    /// What the supervisor's listener stops on besides iceoryx2's SIGTERM/SIGINT handling
    /// (`aod run`: the signal thread's token).
    pub stop: crate::stop::Stop,
    /// systemd's notifications (`Type=notify`, `WatchdogSec=`): ready, the step, the watchdog
    /// while every stage beats ([`crate::notify`]).
    pub notify: std::sync::Arc<crate::notify::Notifier>,
    /// The mission's run directory (`aod run --run-dir`): kept after the run, its counts
    /// saved after every step; `None`: a run directory of this run only, removed at its end.
    pub mission: Option<Arc<Mutex<crate::mission::Mission>>>,
    /// What a resumed mission starts from (checked by [`crate::mission::open`]).
    pub restored: Option<crate::mission::Restored>,
}

/// Saves the monitor's counts into the mission's file when they changed since `last`.
fn keep_mission(
    mission: Option<&Mutex<crate::mission::Mission>>,
    monitor: &Monitor,
    last: &mut Option<crate::monitor::Carried>,
) {
    let Some(m) = mission else {
        return;
    };
    let now = monitor.carried();
    if last.as_ref() == Some(&now) {
        return;
    }
    let saved = match m.lock() {
        Ok(mut m) => m.save(now.clone()),
        Err(_) => return,
    };
    match saved {
        Ok(()) => *last = Some(now),
        Err(e) => warn!("keeping the mission: {e}"),
    }
}

/// What every stage process of a run is handed.
struct ChildEnv {
    launcher: Launcher,
    /// The run directory (fault log, estimator checkpoint), removed when the run ends.
    dir: PathBuf,
    log: PathBuf,
}

fn run_dir() -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    std::env::temp_dir().join(format!(
        "aod-run-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ))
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
    // `[rt]`: decided once for the run, each fallback warned about once here (the stages
    // make the same decision and only log it); the PM QoS request is held while this runs.
    let (in_force, fallbacks) =
        crate::rt::decide(&config.file.rt, &crate::rt::Probe::this_process());
    for w in &fallbacks {
        warn!("{w}");
    }
    let _latency_hold = in_force.cpu_dma_latency_us.and_then(|us| {
        crate::rt::hold_cpu_dma_latency(us)
            .map_err(|e| warn!("{e}"))
            .ok()
    });
    monitor.rt = in_force;
    monitor.workspace = Some(aod_stages::stage::arm::Workspace::around(
        &config.scenario.hemisphere,
        config.file.arm.workspace_tolerance,
        config.hand_eye,
    ));
    let mission = extra.mission.as_deref();
    let dir = match mission.map(|m| m.lock().map(|m| m.dir().to_path_buf())) {
        Some(Ok(d)) => d,
        _ => {
            let dir = run_dir();
            let _ = std::fs::remove_dir_all(&dir);
            if let Err(e) = std::fs::create_dir_all(&dir) {
                warn!("cannot make the run directory {}: {e}", dir.display());
            }
            dir
        }
    };
    if let Some(r) = &extra.restored {
        monitor.resume(&r.history, r.carried.clone(), r.arm_seq);
        info!(
            "resuming the mission in {} after {} detections",
            dir.display(),
            r.history.len()
        );
    }
    let log = dir.join("faults.log");
    let env = ChildEnv {
        launcher: Launcher {
            exe: exe.to_path_buf(),
            config: config.path.clone(),
            handover: Handover {
                faults: extra.faults.iter().map(|f| f.spec.clone()).collect(),
                fault_log: Some(log.clone()),
                run_dir: Some(dir.clone()),
                supervisor_pid: i32::try_from(std::process::id()).ok(),
            },
            verbose,
            domain: Domain::Inherited,
            quiet: false,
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
        Ok(i) => i.stopped_by(extra.stop.clone()),
        Err(e) => {
            return Outcome {
                summary: monitor.summary(),
                error: Some(e.into()),
            };
        }
    };
    let mut listen = match Listener::open(&mut ipc, LISTEN) {
        Ok(l) => l,
        Err(e) => {
            return Outcome {
                summary: monitor.summary(),
                error: Some(e.into()),
            };
        }
    };
    let sup = &config.file.supervisor;
    if plan
        .iter()
        .any(|f| f.kind == crate::fault::FaultKind::StaleShm)
        && let Err(e) = stale_shm(config, &env, &mut monitor, &mut listen, t0)
    {
        return Outcome {
            summary: monitor.summary(),
            error: Some(e),
        };
    }
    let mut procs = StageProcs::new(env.launcher.clone());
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
        if let Err(e) = procs.start(stage) {
            error = Some(e);
            break;
        }
        if stage != StageId::Arm {
            // The loop starts when the arm sends its first state; a stage still loading its
            // model or scene then would pick that state up late, and its first hop would
            // measure its start-up.
            let limit = Duration::from_millis(sup.heartbeat_timeout_ms);
            await_ready(&mut procs, &mut monitor, &mut listen, limit, progress);
        }
    }
    if error.is_none() {
        on_start(&procs.pids());
        extra.notify.ready("the five stages are up");
        error = watch(
            &Ctx {
                config,
                t0,
                notify: &extra.notify,
                mission,
            },
            &mut monitor,
            &mut listen,
            &mut procs,
            progress,
        );
    }
    extra.notify.stopping(&match &error {
        None => "the run ended; stopping the stages".to_string(),
        Some(e) => format!("stopping the stages: {e}"),
    });
    let grace = Duration::from_millis(sup.stop_timeout_ms);
    procs.stop_all(grace, || {
        let _ = pump(
            &mut listen,
            &mut monitor,
            Duration::from_millis(20),
            &mut |_| {},
        );
    });
    let _ = pump(&mut listen, &mut monitor, Duration::ZERO, &mut |_| {});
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
    if mission.is_some() {
        keep_mission(mission, &monitor, &mut None);
    } else {
        let _ = std::fs::remove_dir_all(&env.dir);
    }
    Outcome {
        summary: monitor.summary(),
        error,
    }
}

struct Ctx<'a> {
    config: &'a PipelineConfig,
    t0: Instant,
    notify: &'a crate::notify::Notifier,
    mission: Option<&'a Mutex<crate::mission::Mission>>,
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
    env: &ChildEnv,
    monitor: &mut Monitor,
    listen: &mut Listener<T>,
    t0: Instant,
) -> Result<(), RunError> {
    let stage = StageId::Capture;
    let mut stale = StageProcs::new(Launcher {
        quiet: true,
        ..env.launcher.clone()
    });
    stale.start(stage)?;
    let pid = stale.pids().first().map_or(0, |p| p.1);
    let watchdog = Instant::now();
    while !monitor.beat_at.contains_key(&pid) && watchdog.elapsed() < Duration::from_secs(60) {
        if !stale.running(stage) {
            break;
        }
        pump(listen, monitor, Duration::from_millis(20), &mut |_| {})?;
    }
    stale.kill_all();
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

/// How a stage process ended, as far as restarting it goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ending {
    /// Exit status 0.
    Clean,
    /// A crash, a signal, a hang, or a non-zero status other than the configuration's.
    Failed,
    /// [`crate::context::EXIT_CONFIG`]: its configuration does not let it start.
    Config,
}

impl Ending {
    fn of(status: ExitStatus, hung: bool) -> Ending {
        if hung {
            Ending::Failed
        } else if status.code() == Some(i32::from(crate::context::EXIT_CONFIG)) {
            Ending::Config
        } else if status.success() {
            Ending::Clean
        } else {
            Ending::Failed
        }
    }
}

/// Why a stage that exited may not be restarted, if it may not (`recent`: its restarts
/// that count against the limit).
fn refuse_restart(
    sup: &crate::config::SupervisorConfig,
    ending: Ending,
    recent: usize,
) -> Option<String> {
    let window = Duration::from_millis(sup.restart_window_ms);
    let failed = ending != Ending::Clean;
    match sup.restart {
        // The same configuration would stop it the same way.
        _ if ending == Ending::Config => Some(format!(
            "it exited because of its configuration (exit status {})",
            crate::context::EXIT_CONFIG
        )),
        RestartPolicy::Never => Some("restart policy `never`".to_string()),
        RestartPolicy::OnFailure if !failed => {
            Some("it exited cleanly and the policy is `on-failure`".into())
        }
        _ if recent >= sup.max_restarts as usize => Some(if window.is_zero() {
            format!("{} restarts used up", sup.max_restarts)
        } else {
            format!("{} restarts within {window:?} used up", sup.max_restarts)
        }),
        _ => None,
    }
}

/// Whether every stage runs (none waits for a restart) and beat within `fresh`.
fn every_stage_beats(procs: &StageProcs, monitor: &Monitor, fresh: Duration) -> bool {
    procs.procs.iter().all(|p| {
        p.restart_at.is_none()
            && p.child.as_ref().is_some_and(|c| {
                monitor
                    .beat_at
                    .get(&c.pid())
                    .is_some_and(|b| b.elapsed() <= fresh)
            })
    })
}

fn watch<T: Transport>(
    ctx: &Ctx<'_>,
    monitor: &mut Monitor,
    listen: &mut Listener<T>,
    procs: &mut StageProcs,
    progress: &mut dyn FnMut(&Progress),
) -> Option<RunError> {
    let (config, t0) = (ctx.config, ctx.t0);
    let sup = &config.file.supervisor;
    let stall = Duration::from_millis(sup.stall_timeout_ms);
    let hung_after = Duration::from_millis(sup.heartbeat_timeout_ms);
    let window = Duration::from_millis(sup.restart_window_ms);
    // A heartbeat is fresh for three periods (never longer than a stage may go silent
    // before it counts as hung): systemd's watchdog is fed only while every stage beats.
    let fresh = (Duration::from_millis(config.file.ipc.heartbeat_ms) * 3).min(hung_after);
    let mut pinged: Option<Instant> = None;
    let mut kept = None;
    let mut last = (0, Instant::now());
    let mut progress = |p: &Progress| {
        if ctx.notify.is_on() {
            ctx.notify.status(&format!(
                "step {}: best viewpoint {} predicted {:.3}",
                p.step, p.best, p.best_confidence
            ));
        }
        progress(p);
    };
    loop {
        if let Some(every) = ctx.notify.watchdog_interval()
            && pinged.is_none_or(|t| t.elapsed() >= every)
            && every_stage_beats(procs, monitor, fresh)
        {
            ctx.notify.watchdog();
            pinged = Some(Instant::now());
        }
        match pump(listen, monitor, Duration::from_millis(50), &mut progress) {
            Ok(true) => {}
            Ok(false) => return Some(RunError::Interrupted),
            Err(e) => return Some(e.into()),
        }
        keep_mission(ctx.mission, monitor, &mut kept);
        if monitor.stop().is_some() {
            return None;
        }
        if let Some(s) = &monitor.faults.safety_stop {
            let s = s.clone();
            event(monitor, t0, "arm", "safety-stop", s.clone());
            return Some(RunError::SafetyStop(s));
        }
        for i in 0..procs.procs.len() {
            let stage = procs.procs[i].stage;
            if let Some(at) = procs.procs[i].restart_at {
                if Instant::now() >= at {
                    // The dead process's shared memory goes before its successor starts, and
                    // so do services it left half-created.
                    let n = ipc::cleanup::cleanup_dead_nodes(&config.file.ipc).unwrap_or(0);
                    let hung = ipc::cleanup::remove_services_hung_in_creation(
                        &config.file.ipc,
                        Duration::from_millis(500),
                    );
                    match procs.restart(i) {
                        Ok(pid) => event(
                            monitor,
                            t0,
                            stage.name(),
                            "restarted",
                            format!(
                                "restart {} as pid {pid} (removed {n} dead node(s), \
                                 {hung} half-created service(s))",
                                procs.procs[i].restarts
                            ),
                        ),
                        Err(e) => return Some(e),
                    }
                }
                continue;
            }
            let Some(pid) = procs.procs[i].child.as_ref().map(Child::pid) else {
                continue;
            };
            let exit = match procs.poll(i) {
                Ok(Some(exit)) => Ok(exit),
                Ok(None) => {
                    // Alive as a process; hung if it stopped beating.
                    let started = procs.procs[i].started;
                    let since = monitor
                        .beat_at
                        .get(&pid)
                        .copied()
                        .map_or(started, |b| b.max(started));
                    if since.elapsed() <= hung_after {
                        continue;
                    }
                    match procs.kill(i) {
                        Ok(Some(exit)) => Err((
                            exit,
                            format!(
                                "hung: no heartbeat for {} ms; SIGKILLed",
                                since.elapsed().as_millis()
                            ),
                        )),
                        Ok(None) => continue,
                        Err(source) => return Some(RunError::Spawn { stage, source }),
                    }
                }
                Err(source) => return Some(RunError::Spawn { stage, source }),
            };
            // Exited by itself (`Ok`) or killed as hung (`Err`, with the cause).
            let (hung, status, cause) = match exit {
                Ok(exit) => (false, exit.status, exit.describe()),
                Err((exit, cause)) => (true, exit.status, cause),
            };
            event(
                monitor,
                t0,
                stage.name(),
                if hung { "hung" } else { "exited" },
                cause.clone(),
            );
            let ending = Ending::of(status, hung);
            let p = &mut procs.procs[i];
            let recent = if window.is_zero() {
                p.restarts as usize
            } else {
                p.restart_times
                    .iter()
                    .filter(|t| t.elapsed() <= window)
                    .count()
            };
            if let Some(why) = refuse_restart(sup, ending, recent) {
                event(monitor, t0, stage.name(), "gave-up", why.clone());
                return Some(RunError::StageExited {
                    stage,
                    status: cause,
                    why,
                });
            }
            let backoff = Duration::from_millis(sup.backoff_ms.saturating_mul(1 << recent.min(16)));
            warn!("stage {stage} {cause}; restarting in {backoff:?}");
            p.restarts += 1;
            p.restart_times.push(Instant::now());
            monitor.restarts += 1;
            *monitor
                .faults
                .restarts_by_stage
                .entry(stage.name().to_string())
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

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// A stand-in for `aod`: a shell script that ignores its arguments and runs `body`.
    struct FakeStage {
        dir: tempfile::TempDir,
    }

    impl FakeStage {
        fn new(body: &str) -> Self {
            use std::os::unix::fs::PermissionsExt;
            let dir = tempfile::tempdir().unwrap();
            let exe = dir.path().join("aod");
            std::fs::write(&exe, format!("#!/bin/sh\n{body}\n")).unwrap();
            std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
            FakeStage { dir }
        }

        fn launcher(&self) -> Launcher {
            Launcher {
                exe: self.dir.path().join("aod"),
                config: self.dir.path().join("pipeline.toml"),
                handover: Handover {
                    supervisor_pid: Some(4242),
                    ..Handover::default()
                },
                verbose: 0,
                domain: Domain::Inherited,
                quiet: true,
            }
        }
    }

    /// Waits (watchdog 30 s) until `done` holds.
    fn wait_until(mut done: impl FnMut() -> bool) {
        let start = Instant::now();
        while !done() {
            assert!(start.elapsed() < Duration::from_secs(30), "watchdog");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The next exit `procs` reports (watchdog 30 s).
    fn next_exit(procs: &mut StageProcs) -> Exit {
        let mut exit = None;
        wait_until(|| {
            exit = procs.exited();
            exit.is_some()
        });
        exit.unwrap()
    }

    /// `body` started as `stage`'s process, its pid published into `live`.
    fn started(body: &str, stage: StageId, live: &LivePids) -> (FakeStage, StageProcs, u32) {
        let f = FakeStage::new(body);
        let mut procs = StageProcs::with_live(f.launcher(), live.clone());
        procs.start(stage).unwrap();
        let pid = procs.pids()[0].1;
        (f, procs, pid)
    }

    fn gone(pid: u32) -> bool {
        !Path::new(&format!("/proc/{pid}")).exists()
    }

    fn is_zombie(pid: u32) -> bool {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .ok()
            .and_then(|s| {
                s.rsplit_once(')')
                    .map(|r| r.1.trim_start().starts_with('Z'))
            })
            .unwrap_or(false)
    }

    fn envs(cmd: &Command) -> Vec<(String, Option<String>)> {
        cmd.get_envs()
            .map(|(k, v)| {
                (
                    k.to_string_lossy().into_owned(),
                    v.map(|v| v.to_string_lossy().into_owned()),
                )
            })
            .collect()
    }

    #[test]
    fn a_stage_is_started_as_aod_stage_name_with_the_config() {
        let f = FakeStage::new("exit 0");
        let cmd = f.launcher().command(StageId::Detect);
        let args: Vec<String> = cmd
            .get_args()
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        let config = f.dir.path().join("pipeline.toml");
        assert_eq!(
            args,
            ["stage", "detect", "--config", &config.to_string_lossy()]
        );
    }

    #[test]
    fn verbosity_is_passed_on_as_v_flags() {
        let f = FakeStage::new("exit 0");
        let cmd = Launcher {
            verbose: 2,
            ..f.launcher()
        }
        .command(StageId::Plan);
        assert_eq!(cmd.get_args().last().unwrap(), "-vv");
    }

    #[test]
    fn the_handover_is_in_the_stage_environment() {
        let f = FakeStage::new("exit 0");
        let env = envs(&f.launcher().command(StageId::Plan));
        assert!(
            env.contains(&("AOD_SUPERVISOR_PID".into(), Some("4242".into()))),
            "{env:?}"
        );
    }

    #[test]
    fn a_config_only_domain_keeps_this_process_ipc_overrides_from_the_stage() {
        let f = FakeStage::new("exit 0");
        let cmd = Launcher {
            domain: Domain::ConfigOnly,
            ..f.launcher()
        }
        .command(StageId::Plan);
        let env = envs(&cmd);
        for k in ["AOD_IPC_ROOT", "AOD_IPC_PREFIX"] {
            assert!(env.contains(&(k.into(), None)), "{k} not removed: {env:?}");
        }
    }

    #[test]
    fn an_inherited_domain_passes_the_ipc_overrides_on() {
        let f = FakeStage::new("exit 0");
        let env = envs(&f.launcher().command(StageId::Plan));
        assert!(
            !env.iter().any(|(k, _)| k.starts_with("AOD_IPC")),
            "{env:?}"
        );
    }

    #[test]
    fn a_missing_executable_is_a_spawn_error_naming_the_stage() {
        let f = FakeStage::new("exit 0");
        let mut procs = StageProcs::new(Launcher {
            exe: f.dir.path().join("no-such-aod"),
            ..f.launcher()
        });
        let e = procs.start(StageId::Estimate).unwrap_err();
        assert!(
            matches!(
                e,
                RunError::Spawn {
                    stage: StageId::Estimate,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn a_stage_that_exits_is_reported_once_with_its_status() {
        let (_f, mut procs, _) = started("exit 3", StageId::Capture, &LivePids::default());
        let exit = next_exit(&mut procs);
        assert_eq!(
            (exit.stage, exit.describe().as_str()),
            (StageId::Capture, "exit status 3")
        );
        assert!(procs.exited().is_none(), "reported twice");
    }

    #[test]
    fn a_stage_killed_by_a_signal_is_described_by_the_signal() {
        let (_f, mut procs, _) = started("kill -9 $$", StageId::Detect, &LivePids::default());
        assert_eq!(next_exit(&mut procs).describe(), "signal 9");
    }

    #[test]
    fn an_exit_seen_while_waiting_for_a_stage_is_still_reported() {
        let (_f, mut procs, _) = started("exit 4", StageId::Detect, &LivePids::default());
        wait_until(|| !procs.running(StageId::Detect));
        assert_eq!(
            procs.exited().map(|e| e.describe()).as_deref(),
            Some("exit status 4")
        );
    }

    #[test]
    fn stop_all_ends_and_reaps_every_stage() {
        let f = FakeStage::new("exec sleep 30");
        let mut procs = StageProcs::new(f.launcher());
        procs.start(StageId::Plan).unwrap();
        procs.start(StageId::Arm).unwrap();
        let pids: Vec<u32> = procs.pids().iter().map(|p| p.1).collect();
        procs.stop_all(Duration::from_secs(10), || {
            std::thread::sleep(Duration::from_millis(10));
        });
        assert!(procs.pids().is_empty());
        for pid in pids {
            assert!(gone(pid), "pid {pid} not reaped");
        }
    }

    #[test]
    fn a_stage_that_ignores_sigterm_is_killed_after_the_grace() {
        let body = "trap '' TERM\nwhile :; do sleep 0.05; done";
        let (_f, mut procs, pid) = started(body, StageId::Plan, &LivePids::default());
        procs.stop_all(Duration::from_millis(100), || {
            std::thread::sleep(Duration::from_millis(10));
        });
        assert!(gone(pid), "pid {pid} survived");
    }

    #[test]
    fn dropping_the_stage_processes_kills_them() {
        let (_f, procs, pid) = started("exec sleep 30", StageId::Plan, &LivePids::default());
        drop(procs);
        assert!(gone(pid), "pid {pid} outlived its owner");
    }

    #[test]
    fn live_pids_signal_a_running_stage() {
        let live = LivePids::default();
        let (_f, mut procs, pid) = started("exec sleep 30", StageId::Estimate, &live);
        assert_eq!(live.get(StageId::Estimate), Some(pid));
        assert_eq!(
            live.signal(StageId::Estimate, nix::sys::signal::Signal::SIGKILL),
            Some(pid)
        );
        assert_eq!(next_exit(&mut procs).describe(), "signal 9");
    }

    #[test]
    fn a_reaped_stage_leaves_the_live_pids() {
        let live = LivePids::default();
        let (_f, mut procs, _) = started("exit 0", StageId::Estimate, &live);
        next_exit(&mut procs);
        assert_eq!(live.get(StageId::Estimate), None);
        assert_eq!(
            live.signal(StageId::Estimate, nix::sys::signal::Signal::SIGKILL),
            None
        );
    }

    #[test]
    fn an_exited_stage_not_yet_reaped_is_not_signalled() {
        let live = LivePids::default();
        let (_f, mut procs, pid) = started("exit 0", StageId::Arm, &live);
        wait_until(|| is_zombie(pid));
        assert_eq!(
            live.signal(StageId::Arm, nix::sys::signal::Signal::SIGKILL),
            None
        );
        assert_eq!(
            procs.exited().map(|e| e.describe()).as_deref(),
            Some("exit status 0")
        );
    }

    /// Why a stage that ended as `ending` after `recent` restarts is not restarted under
    /// `restart` with `max_restarts`; empty when it is.
    fn refusal(restart: RestartPolicy, max_restarts: u32, ending: Ending, recent: usize) -> String {
        let sup = crate::config::SupervisorConfig {
            restart,
            max_restarts,
            ..Default::default()
        };
        refuse_restart(&sup, ending, recent).unwrap_or_default()
    }

    #[test]
    fn no_restart_under_the_never_policy() {
        assert!(refusal(RestartPolicy::Never, 5, Ending::Failed, 0).contains("never"));
    }

    #[test]
    fn a_clean_exit_is_not_restarted_on_failure_only() {
        assert!(refusal(RestartPolicy::OnFailure, 5, Ending::Clean, 0).contains("cleanly"));
    }

    #[test]
    fn a_failure_within_the_restart_budget_is_restarted() {
        assert_eq!(refusal(RestartPolicy::OnFailure, 2, Ending::Failed, 1), "");
    }

    #[test]
    fn a_failure_past_the_restart_budget_is_not_restarted() {
        assert!(refusal(RestartPolicy::Always, 2, Ending::Failed, 2).contains("used up"));
    }

    #[test]
    fn a_stage_stopped_by_its_configuration_is_not_restarted_even_under_always() {
        assert!(refusal(RestartPolicy::Always, 5, Ending::Config, 0).contains("configuration"));
    }

    #[test]
    fn the_configuration_exit_status_is_told_apart_from_a_failure() {
        use std::os::unix::process::ExitStatusExt;
        let code = i32::from(crate::context::EXIT_CONFIG);
        assert_eq!(
            Ending::of(ExitStatus::from_raw(code << 8), false),
            Ending::Config
        );
        assert_eq!(
            Ending::of(ExitStatus::from_raw(1 << 8), false),
            Ending::Failed
        );
    }
}
