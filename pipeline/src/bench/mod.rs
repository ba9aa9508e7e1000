//! `aod bench`: the latency benchmark of the multi-process pipeline.
//!
//! For every case (transport × frame size × rate) it writes a derived pipeline config (its
//! own iceoryx2 prefix, the transport, the frame size, the arm's move time that paces the
//! loop, a step limit of `warmup + frames`), starts the five stage processes
//! (`aod stage NAME`), listens to the commands, arm states and heartbeats over the same
//! transport, and records HDR histograms of every hop (`recv(stage) − sent(upstream)`, from
//! the stamps every header carries), of end to end (frame capture started → command sent) and
//! of the pipeline overhead: end to end less the two pieces of hardware time in it, the
//! camera's readout (the frame source's fill of the sample, which the mock camera writes in
//! place as a camera's DMA would) and the detector's processing. It samples the CPU time of
//! every stage process (`/proc/<pid>/task/*/schedstat`) over the measured frames and over an
//! idle interval after the loop has ended (every stage then waits for input), then stops the
//! stages and removes what the case left in `/dev/shm` and on disk.
//!
//! A watchdog ends a case whose frames stop arriving; a stage that exits ends it too. Either
//! way the report says `complete: false` and the caller exits non-zero: figures of an
//! incomplete run are never passed off as complete.
//!
//! [`Memcpy`] is the "iceoryx2 with a memcpy into the sample" transport of the comparison.

use crate::config::{PipelineConfig, RestartPolicy, TransportKind};
use crate::ipc::{self, Ipc};
use crate::msg::{ArmStateMsg, CommandMsg, DetectionMsg, Header, HeartbeatMsg, StageId};
use crate::port::{
    Element, Payload, PortError, Receiver, Service, SliceSender, Transport, Waiter, Wake,
};
use crate::uds::{self, Uds};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// A transport whose slice senders fill a buffer of their own and then copy it into the
/// inner transport's sample: what a zero-copy transport costs when the producer does not
/// write in place.
pub struct Memcpy<T>(pub T);

/// The slice sender of [`Memcpy`].
pub struct MemcpySliceTx<S, E> {
    inner: S,
    scratch: Vec<E>,
}

impl<H: Payload, E: Element, S: SliceSender<H, E>> SliceSender<H, E> for MemcpySliceTx<S, E> {
    fn send_with<X, F: FnOnce(&mut H, &mut [E]) -> Result<(), X>>(
        &mut self,
        len: usize,
        fill: F,
    ) -> Result<Result<(), X>, PortError> {
        self.scratch.resize(len, E::default());
        let mut header = H::default();
        if let Err(e) = fill(&mut header, &mut self.scratch) {
            return Ok(Err(e));
        }
        let scratch = &self.scratch;
        let sent = self.inner.send_with(len, |h, buf| {
            *h = header;
            buf.copy_from_slice(scratch);
            Ok::<(), std::convert::Infallible>(())
        })?;
        Ok(sent.map_err(|never| match never {}))
    }

    fn refresh(&mut self) {
        self.inner.refresh();
    }
}

impl<X: Transport> Transport for Memcpy<X> {
    type Waiter = X::Waiter;
    type Tx<M: Payload> = X::Tx<M>;
    type Rx<M: Payload> = X::Rx<M>;
    type SliceTx<H: Payload, T: Element> = MemcpySliceTx<X::SliceTx<H, T>, T>;
    type SliceRx<H: Payload, T: Element> = X::SliceRx<H, T>;

    fn waiter(&mut self) -> Result<Self::Waiter, PortError> {
        self.0.waiter()
    }
    fn sender<M: Payload>(&mut self, service: Service) -> Result<Self::Tx<M>, PortError> {
        self.0.sender(service)
    }
    fn receiver<M: Payload>(
        &mut self,
        service: Service,
        waiter: &mut Self::Waiter,
    ) -> Result<Self::Rx<M>, PortError> {
        self.0.receiver(service, waiter)
    }
    fn slice_sender<H: Payload, T: Element>(
        &mut self,
        service: Service,
        max_len: usize,
    ) -> Result<Self::SliceTx<H, T>, PortError> {
        Ok(MemcpySliceTx {
            inner: self.0.slice_sender(service, max_len)?,
            scratch: Vec::new(),
        })
    }
    fn slice_receiver<H: Payload, T: Element>(
        &mut self,
        service: Service,
        waiter: &mut Self::Waiter,
    ) -> Result<Self::SliceRx<H, T>, PortError> {
        self.0.slice_receiver(service, waiter)
    }
}

/// How fast frames are taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rate {
    /// As fast as the loop goes (the arm's moves take no time).
    FlatOut,
    /// About this many frames a second, paced by the arm's move time.
    Hz(f64),
}

impl Rate {
    /// `Some(hz)` for a paced rate.
    pub fn hz(self) -> Option<f64> {
        match self {
            Rate::FlatOut => None,
            Rate::Hz(h) => Some(h),
        }
    }

    /// Parses `max` or a rate in Hz.
    pub fn parse(s: &str) -> Result<Rate, String> {
        if matches!(s, "max" | "flat-out" | "flat") {
            return Ok(Rate::FlatOut);
        }
        match s.parse::<f64>() {
            Ok(h) if h.is_finite() && h > 0.0 && h <= 1000.0 => Ok(Rate::Hz(h)),
            _ => Err(format!(
                "rate {s:?}: expected `max` or a rate in Hz in (0, 1000]"
            )),
        }
    }

    fn label(self) -> String {
        match self {
            Rate::FlatOut => "max".into(),
            Rate::Hz(h) => format!("{h}/s"),
        }
    }
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// The base pipeline config (`config/bench.toml`).
    pub base: PipelineConfig,
    /// The `aod` executable the stages are started from.
    pub exe: PathBuf,
    /// Measured frames per case.
    pub frames: u64,
    /// Frames run before measuring, per case.
    pub warmup: u64,
    /// Rates to run.
    pub rates: Vec<Rate>,
    /// Frame sizes (width, height) to run.
    pub sizes: Vec<(u32, u32)>,
    /// Transports to compare.
    pub transports: Vec<TransportKind>,
    /// Idle interval after each case's loop has ended, for the stages' idle CPU.
    pub idle: Duration,
    /// A case fails when no frame completes for this long.
    pub watchdog: Duration,
    /// SCHED_FIFO priority of the arm stage, and of the bench's listener; each stage
    /// downstream gets one more (capture +1 ... plan +4), so that on a shared core a stage
    /// preempts its producer as soon as its input arrives (0: each stage's own setting).
    pub rt_priority: u8,
    /// CPUs every stage is pinned to (empty: each stage's own setting).
    pub cpus: Vec<usize>,
    /// Hold the CPUs' wake-up latency at most this many microseconds during the run
    /// ([`crate::rt::hold_cpu_dma_latency`]); `None`: leave the idle states alone.
    pub cpu_dma_latency_us: Option<u32>,
}

/// Where the figures came from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Machine {
    /// CPUs online (`nproc`).
    pub nproc: usize,
    /// `lscpu`'s model name (from `/proc/cpuinfo`).
    pub cpu_model: String,
    /// The kernel release.
    pub kernel: String,
}

impl Machine {
    /// This machine.
    pub fn this() -> Machine {
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "unknown".into());
        Machine {
            nproc: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_model,
            kernel,
        }
    }
}

/// Latency of one hop in one case, microseconds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HopRow {
    /// `zero-copy`, `uds-copy`, `iceoryx2-memcpy`.
    pub transport: String,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Frames a second asked (`null`: flat out).
    pub rate_hz: Option<f64>,
    /// `arm->capture`, ..., `plan->arm`, `end-to-end`, `overhead`; or a stage's name for
    /// its processing time.
    pub hop: String,
    /// Samples.
    pub samples: u64,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

/// CPU time of one stage process in one case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageCpu {
    /// The transport.
    pub transport: String,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Frames a second asked (`null`: flat out).
    pub rate_hz: Option<f64>,
    /// The stage.
    pub stage: String,
    /// CPU time over the measured frames, milliseconds.
    pub busy_cpu_ms: f64,
    /// The same per frame, microseconds.
    pub cpu_us_per_frame: f64,
    /// CPU use while idle (loop ended, waiting for input), percent of one core.
    pub idle_cpu_percent: f64,
    /// Length of the idle interval, seconds.
    pub idle_s: f64,
}

/// One case's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseRow {
    /// The transport.
    pub transport: String,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Frames a second asked (`null`: flat out).
    pub rate_hz: Option<f64>,
    /// Frames asked (measured).
    pub frames: u64,
    /// Frames measured end to end.
    pub measured: u64,
    /// Frames a second achieved over the measured frames.
    pub achieved_fps: f64,
    /// Frames the capture stage sent (its heartbeat).
    pub frames_captured: u64,
    /// Frames that did not make it to a command.
    pub frames_dropped: u64,
    /// Whether the case ran as asked.
    pub complete: bool,
    /// Why it did not.
    pub error: Option<String>,
}

/// The ratio of a copying transport's percentiles to zero-copy's, same case otherwise.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Ratio {
    /// `uds-copy / zero-copy` (or `iceoryx2-memcpy / zero-copy`).
    pub versus: String,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Frames a second asked (`null`: flat out).
    pub rate_hz: Option<f64>,
    /// The hop.
    pub hop: String,
    /// p50 ratio.
    pub p50: f64,
    /// p90 ratio.
    pub p90: f64,
    /// p99 ratio.
    pub p99: f64,
    /// p99.9 ratio.
    pub p999: f64,
    /// max ratio.
    pub max: f64,
}

/// A latency distribution for the CDF plot: (microseconds, cumulative fraction) points.
#[derive(Debug, Clone, PartialEq)]
pub struct Cdf {
    /// Transport, size, rate, hop.
    pub label: String,
    /// The hop.
    pub hop: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
}

/// The whole benchmark's report (`aod bench --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchReport {
    /// Where it ran.
    pub machine: Machine,
    /// Measured frames asked per case.
    pub frames: u64,
    /// Warm-up frames per case.
    pub warmup: u64,
    /// Particles of the estimator.
    pub particles: usize,
    /// The detector backend.
    pub detector: String,
    /// The planner.
    pub planner: String,
    /// SCHED_FIFO priority of the arm stage (downstream stages +1 each; 0: normal).
    pub rt_priority: u8,
    /// CPUs the stages were pinned to (empty: not pinned).
    pub cpus: Vec<usize>,
    /// The CPU wake-up latency held during the run, microseconds (`null`: none was held,
    /// because none was asked or the request was refused).
    pub cpu_dma_latency_us: Option<u32>,
    /// Load average (1 min) of the machine before the first case: other work competes.
    pub loadavg_before: f64,
    /// One per case.
    pub cases: Vec<CaseRow>,
    /// One per (transport, size, rate, hop).
    pub hops: Vec<HopRow>,
    /// Per stage processing time (its receive → send), same layout.
    pub processing: Vec<HopRow>,
    /// CPU time per stage and case.
    pub cpu: Vec<StageCpu>,
    /// Copying transports against zero-copy, per percentile.
    pub ratios: Vec<Ratio>,
    /// Frames dropped, all cases.
    pub frames_dropped: u64,
    /// Whether every case ran as asked.
    pub complete: bool,
    /// The distributions, for the plot.
    #[serde(skip)]
    pub cdfs: Vec<Cdf>,
}

/// The hops in loop order, then end to end and overhead.
pub const HOPS: [&str; 7] = [
    "arm->capture",
    "capture->detect",
    "detect->estimate",
    "estimate->plan",
    "plan->arm",
    "end-to-end",
    "overhead",
];

fn hop_of(to: StageId) -> &'static str {
    match to {
        StageId::Capture => HOPS[0],
        StageId::Detect => HOPS[1],
        StageId::Estimate => HOPS[2],
        StageId::Plan => HOPS[3],
        StageId::Arm => HOPS[4],
    }
}

/// CPU time of a process, all its threads, nanoseconds: `/proc/<pid>/task/*/schedstat`,
/// else `/proc/<pid>/stat` (clock ticks). `None` when the process is gone.
pub fn cpu_time_ns(pid: u32) -> Option<u64> {
    let mut total = 0u64;
    let mut any = false;
    if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in tasks.flatten() {
            let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) else {
                continue;
            };
            if let Some(ns) = s
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
            {
                total += ns;
                any = true;
            }
        }
    }
    if any {
        return Some(total);
    }
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the command: state(0) ppid(1) ... utime(11) stime(12), in ticks.
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks * 10_000_000)
}

/// The 1-minute load average (0 when unknown).
pub fn loadavg() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0.0)
}

fn histogram() -> Option<Histogram<u64>> {
    // 1 ns .. 60 s at 3 significant figures.
    Histogram::new_with_bounds(1, 60_000_000_000, 3).ok()
}

/// What one case measured.
struct Measured {
    hops: BTreeMap<&'static str, Histogram<u64>>,
    processing: BTreeMap<&'static str, Histogram<u64>>,
    commands: u64,
    measured: u64,
    first_capture_ns: u64,
    last_capture_ns: u64,
    beats: BTreeMap<usize, HeartbeatMsg>,
    cpu: BTreeMap<StageId, (u64, u64, u64, u64)>,
    idle_s: f64,
    error: Option<String>,
    done: bool,
}

impl Measured {
    fn new() -> Self {
        Measured {
            hops: BTreeMap::new(),
            processing: BTreeMap::new(),
            commands: 0,
            measured: 0,
            first_capture_ns: 0,
            last_capture_ns: 0,
            beats: BTreeMap::new(),
            cpu: BTreeMap::new(),
            idle_s: 0.0,
            error: None,
            done: false,
        }
    }

    fn record(map: &mut BTreeMap<&'static str, Histogram<u64>>, key: &'static str, ns: u64) {
        if !map.contains_key(key)
            && let Some(h) = histogram()
        {
            map.insert(key, h);
        }
        if let Some(h) = map.get_mut(key) {
            h.saturating_record(ns.max(1));
        }
    }

    fn on_command(&mut self, c: &CommandMsg, warmup: u64, last_seq: &mut u64) {
        if c.header.check().is_err() || c.header.seq <= *last_seq {
            return;
        }
        *last_seq = c.header.seq;
        self.commands += 1;
        if c.stop != 0 {
            self.done = true;
        }
        let h = &c.header;
        if h.step < warmup {
            return;
        }
        self.measured += 1;
        if self.first_capture_ns == 0 {
            self.first_capture_ns = h.capture_ns;
        }
        self.last_capture_ns = h.capture_ns;
        for to in [
            StageId::Capture,
            StageId::Detect,
            StageId::Estimate,
            StageId::Plan,
        ] {
            if let Some(ns) = h.hop_ns(to) {
                Self::record(&mut self.hops, hop_of(to), ns);
            }
        }
        for s in [
            StageId::Capture,
            StageId::Detect,
            StageId::Estimate,
            StageId::Plan,
        ] {
            let st = h.stamp(s);
            if st.recv_ns > 0 && st.sent_ns >= st.recv_ns {
                Self::record(&mut self.processing, s.name(), st.sent_ns - st.recv_ns);
            }
        }
        let sent = h.stamp(StageId::Plan).sent_ns;
        if h.capture_ns > 0 && sent >= h.capture_ns {
            let e2e = sent - h.capture_ns;
            Self::record(&mut self.hops, HOPS[5], e2e);
            let d = h.stamp(StageId::Detect);
            let detect = d.sent_ns.saturating_sub(d.recv_ns);
            // The frame source's fill is the camera's readout (the mock writes in place,
            // as a camera's DMA would): hardware time, like the detector's inference.
            let readout = h
                .stamp(StageId::Capture)
                .sent_ns
                .saturating_sub(h.capture_ns);
            Self::record(
                &mut self.hops,
                HOPS[6],
                e2e.saturating_sub(detect).saturating_sub(readout),
            );
        }
    }

    fn on_arm_state(&mut self, a: &ArmStateMsg, warmup: u64, last_seq: &mut u64) {
        if a.header.check().is_err() || a.header.seq <= *last_seq {
            return;
        }
        *last_seq = a.header.seq;
        // The arm state of step k answers the command of step k - 1.
        if a.header.step > warmup
            && let Some(ns) = a.header.hop_ns(StageId::Arm)
        {
            Self::record(&mut self.hops, HOPS[4], ns);
        }
    }
}

struct Ports<T: Transport> {
    waiter: T::Waiter,
    cmd: T::Rx<CommandMsg>,
    arm: T::Rx<ArmStateMsg>,
    det: T::Rx<DetectionMsg>,
    beat: T::Rx<HeartbeatMsg>,
    last_cmd: u64,
    last_arm: u64,
}

impl<T: Transport> Ports<T> {
    fn new(t: &mut T) -> Result<Self, PortError> {
        let mut waiter = t.waiter()?;
        Ok(Ports {
            cmd: t.receiver(Service::Command, &mut waiter)?,
            arm: t.receiver(Service::ArmState, &mut waiter)?,
            det: t.receiver(Service::Detection, &mut waiter)?,
            beat: t.receiver(Service::Heartbeat, &mut waiter)?,
            waiter,
            last_cmd: 0,
            last_arm: 0,
        })
    }

    /// Waits, then takes everything that arrived. `false` on a stop request.
    fn pump(
        &mut self,
        m: &mut Measured,
        warmup: u64,
        timeout: Duration,
    ) -> Result<bool, PortError> {
        let wake = self.waiter.wait(timeout)?;
        while let Some(c) = self.cmd.try_recv()? {
            m.on_command(&c, warmup, &mut self.last_cmd);
        }
        while let Some(a) = self.arm.try_recv()? {
            m.on_arm_state(&a, warmup, &mut self.last_arm);
        }
        while self.det.try_recv()?.is_some() {}
        while let Some(h) = self.beat.try_recv()? {
            if h.header.check().is_ok() {
                m.beats.insert(h.header.stage as usize, h);
            }
        }
        Ok(wake != Wake::Stop)
    }
}

/// One case of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Case {
    transport: TransportKind,
    width: u32,
    height: u32,
    rate: Rate,
}

impl Case {
    fn describe(&self) -> String {
        format!(
            "{} {}x{} at {}",
            self.transport.label(),
            self.width,
            self.height,
            self.rate.label()
        )
    }
}

/// The config of a case, written for its stage processes.
fn case_config(
    o: &BenchOptions,
    case: &Case,
    index: usize,
    dir: &Path,
) -> Result<PipelineConfig, String> {
    let mut f = o.base.file.clone();
    let base = o.base.path.parent().unwrap_or(Path::new("."));
    f.scenario = base.join(&f.scenario);
    f.max_steps = o.warmup + o.frames;
    f.stop_at_target = false;
    f.ipc.transport = case.transport;
    f.ipc.prefix = format!("{}b{index}_", f.ipc.prefix);
    f.capture.width = case.width;
    f.capture.height = case.height;
    f.supervisor.restart = RestartPolicy::Never;
    for (i, h) in [
        &mut f.arm.host,
        &mut f.capture.host,
        &mut f.detect.host,
        &mut f.estimate.host,
        &mut f.plan.host,
    ]
    .into_iter()
    .enumerate()
    {
        if o.rt_priority > 0 {
            h.rt_priority = o.rt_priority.saturating_add(i as u8).min(99);
        }
        if !o.cpus.is_empty() {
            h.cpus = o.cpus.clone();
        }
    }
    f.arm.move_time_ms = match case.rate {
        Rate::FlatOut => 0.0,
        // The loop adds the arm's polling and the pipeline's own latency to the move.
        Rate::Hz(h) => (1000.0 / h - f.arm.poll_ms).max(0.0),
    };
    let path = dir.join(format!("case{index}.toml"));
    let text = toml::to_string(&f).map_err(|e| format!("encoding the case config: {e}"))?;
    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut config = PipelineConfig::load(&path).map_err(|e| e.to_string())?;
    // As written: not the environment's overrides (the stages do not see them either).
    config.file.ipc = f.ipc;
    Ok(config)
}

fn spawn_stage(exe: &Path, config: &Path, stage: StageId) -> std::io::Result<Child> {
    Command::new(exe)
        .arg("stage")
        .arg(stage.name())
        .arg("--config")
        .arg(config)
        // The case config names its own domain: no override from our environment.
        .env_remove("AOD_IPC_ROOT")
        .env_remove("AOD_IPC_PREFIX")
        .env("AOD_SUPERVISOR_PID", std::process::id().to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
}

fn stop_all(children: &mut Vec<(StageId, Child)>, grace: Duration, mut pump: impl FnMut()) {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    for (_, c) in children.iter() {
        let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGTERM);
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline {
        children.retain_mut(|(_, c)| !matches!(c.try_wait(), Ok(Some(_)) | Err(_)));
        if children.is_empty() {
            return;
        }
        pump();
    }
    for (s, c) in children.iter_mut() {
        warn!("stage {s} did not stop after SIGTERM: SIGKILL");
        let _ = c.kill();
        let _ = c.wait();
    }
    children.clear();
}

fn describe_exit(s: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => "unknown".into(),
    }
}

/// Runs one case over transport `t` (the bench's own ports), stages already configured.
fn measure<T: Transport>(
    t: &mut T,
    o: &BenchOptions,
    config: &PipelineConfig,
    case: &Case,
) -> Measured {
    let mut m = Measured::new();
    let mut ports = match Ports::new(t) {
        Ok(p) => p,
        Err(e) => {
            m.error = Some(format!("bench ports: {e}"));
            return m;
        }
    };
    let mut children: Vec<(StageId, Child)> = Vec::new();
    for stage in [
        StageId::Plan,
        StageId::Estimate,
        StageId::Detect,
        StageId::Capture,
        StageId::Arm,
    ] {
        match spawn_stage(&o.exe, &config.path, stage) {
            Ok(c) => children.push((stage, c)),
            Err(e) => {
                m.error = Some(format!("cannot start stage {stage}: {e}"));
                break;
            }
        }
    }
    let pids: Vec<(StageId, u32)> = children.iter().map(|(s, c)| (*s, c.id())).collect();
    let cpu_now = |pids: &[(StageId, u32)]| -> BTreeMap<StageId, u64> {
        pids.iter()
            .map(|(s, p)| (*s, cpu_time_ns(*p).unwrap_or(0)))
            .collect()
    };
    let total = o.warmup + o.frames;
    let mut cpu_start = None;
    let mut cpu_end = BTreeMap::new();
    let mut last = (0u64, Instant::now());
    let pump_wait = Duration::from_millis(50);
    let check_children = |children: &mut Vec<(StageId, Child)>, m: &Measured| -> Option<String> {
        for (s, c) in children.iter_mut() {
            if let Ok(Some(status)) = c.try_wait() {
                return Some(format!(
                    "stage {s} exited ({}) after {} of {total} frames",
                    describe_exit(status),
                    m.commands
                ));
            }
        }
        None
    };
    if m.error.is_none() {
        loop {
            match ports.pump(&mut m, o.warmup, pump_wait) {
                Ok(true) => {}
                Ok(false) => {
                    m.error = Some("interrupted".into());
                    break;
                }
                Err(e) => {
                    m.error = Some(format!("bench ports: {e}"));
                    break;
                }
            }
            if cpu_start.is_none() && m.commands >= o.warmup {
                cpu_start = Some((cpu_now(&pids), Instant::now()));
            }
            if m.done {
                cpu_end = cpu_now(&pids);
                break;
            }
            if let Some(e) = check_children(&mut children, &m) {
                m.error = Some(e);
                break;
            }
            if m.commands != last.0 {
                last = (m.commands, Instant::now());
            } else if last.1.elapsed() > o.watchdog {
                m.error = Some(format!(
                    "frames stopped arriving: none completed for {:?} after {} of {total} frames",
                    o.watchdog, m.commands
                ));
                break;
            }
        }
    }
    // Idle: the loop has ended, every stage waits for input.
    if m.error.is_none() && m.done {
        let settle = Instant::now() + Duration::from_millis(100);
        while Instant::now() < settle {
            let _ = ports.pump(&mut m, o.warmup, Duration::from_millis(20));
        }
        let idle_start = (cpu_now(&pids), Instant::now());
        let until = Instant::now() + o.idle;
        while Instant::now() < until {
            let _ = ports.pump(&mut m, o.warmup, Duration::from_millis(50));
            if let Some(e) = check_children(&mut children, &m) {
                m.error = Some(e);
                break;
            }
        }
        let idle_end = cpu_now(&pids);
        m.idle_s = idle_start.1.elapsed().as_secs_f64();
        let start = cpu_start.as_ref().map(|c| &c.0);
        for (s, _) in &pids {
            let get =
                |x: Option<&BTreeMap<StageId, u64>>| x.and_then(|x| x.get(s)).copied().unwrap_or(0);
            m.cpu.insert(
                *s,
                (
                    get(start),
                    get(Some(&cpu_end)),
                    get(Some(&idle_start.0)),
                    get(Some(&idle_end)),
                ),
            );
        }
    }
    let warmup = o.warmup;
    stop_all(&mut children, Duration::from_secs(3), || {
        let _ = ports.pump(&mut m, warmup, Duration::from_millis(20));
    });
    let _ = ports.pump(&mut m, warmup, Duration::ZERO);
    if m.error.is_none() && m.measured < o.frames {
        m.error = Some(format!(
            "the loop ended after {} of {} measured frames",
            m.measured, o.frames
        ));
    }
    let _ = case;
    m
}

fn quantiles(h: &Histogram<u64>) -> [f64; 5] {
    let us = |ns: u64| ns as f64 / 1000.0;
    [
        us(h.value_at_quantile(0.5)),
        us(h.value_at_quantile(0.9)),
        us(h.value_at_quantile(0.99)),
        us(h.value_at_quantile(0.999)),
        us(h.max()),
    ]
}

fn row(case: &Case, hop: &str, h: &Histogram<u64>) -> HopRow {
    let [p50, p90, p99, p999, max] = quantiles(h);
    HopRow {
        transport: case.transport.label().into(),
        width: case.width,
        height: case.height,
        rate_hz: case.rate.hz(),
        hop: hop.into(),
        samples: h.len(),
        p50_us: p50,
        p90_us: p90,
        p99_us: p99,
        p999_us: p999,
        max_us: max,
    }
}

fn cdf(case: &Case, hop: &str, h: &Histogram<u64>) -> Cdf {
    let mut points = Vec::new();
    for i in 0..=1000 {
        let q = f64::from(i) / 1000.0;
        points.push((h.value_at_quantile(q) as f64 / 1000.0, q));
    }
    Cdf {
        label: format!(
            "{} {}x{} {}",
            case.transport.label(),
            case.width,
            case.height,
            case.rate.label()
        ),
        hop: hop.into(),
        points,
    }
}

/// Runs the benchmark. `progress` is told about each case as it starts and ends.
pub fn run(o: &BenchOptions, progress: &mut dyn FnMut(&str)) -> BenchReport {
    let base = &o.base.file;
    let mut report = BenchReport {
        machine: Machine::this(),
        frames: o.frames,
        warmup: o.warmup,
        particles: o.base.filter_config().particles,
        detector: format!("{:?}", base.detect.backend).to_lowercase(),
        planner: base.plan.planner.clone(),
        rt_priority: o.rt_priority,
        cpus: o.cpus.clone(),
        cpu_dma_latency_us: None,
        loadavg_before: loadavg(),
        cases: Vec::new(),
        hops: Vec::new(),
        processing: Vec::new(),
        cpu: Vec::new(),
        ratios: Vec::new(),
        frames_dropped: 0,
        complete: true,
        cdfs: Vec::new(),
    };
    // Held until the function returns, so over every case.
    let latency_hold =
        o.cpu_dma_latency_us
            .and_then(|us| match crate::rt::hold_cpu_dma_latency(us) {
                Ok(hold) => Some(hold),
                Err(e) => {
                    warn!("{e}");
                    None
                }
            });
    report.cpu_dma_latency_us = latency_hold.as_ref().map(|h| h.us);
    if o.rt_priority > 0 {
        // The listener must keep up with the stages, or it loses their messages.
        let host = crate::config::HostConfig {
            rt_priority: o.rt_priority,
            ..crate::config::HostConfig::default()
        };
        for w in crate::rt::apply("bench", &host) {
            warn!("{w}");
        }
    }
    let dir = base.ipc.root.join(format!("bench-{}", std::process::id()));
    if let Err(e) = std::fs::create_dir_all(&dir) {
        report.complete = false;
        report.cases.push(CaseRow {
            transport: String::new(),
            width: 0,
            height: 0,
            rate_hz: None,
            frames: o.frames,
            measured: 0,
            achieved_fps: 0.0,
            frames_captured: 0,
            frames_dropped: 0,
            complete: false,
            error: Some(format!("{}: {e}", dir.display())),
        });
        return report;
    }
    let mut cases = Vec::new();
    for &rate in &o.rates {
        for &(width, height) in &o.sizes {
            for &transport in &o.transports {
                cases.push(Case {
                    transport,
                    width,
                    height,
                    rate,
                });
            }
        }
    }
    for (i, case) in cases.iter().enumerate() {
        progress(&format!(
            "case {}/{}: {} ...",
            i + 1,
            cases.len(),
            case.describe()
        ));
        let m = match case_config(o, case, i, &dir) {
            Err(e) => {
                let mut m = Measured::new();
                m.error = Some(e);
                m
            }
            Ok(config) => {
                let ipc_cfg = &config.file.ipc;
                let m = match case.transport {
                    TransportKind::Uds => match Uds::new(ipc_cfg) {
                        Ok(mut t) => measure(&mut t, o, &config, case),
                        Err(e) => {
                            let mut m = Measured::new();
                            m.error = Some(e.to_string());
                            m
                        }
                    },
                    TransportKind::Iceoryx2 | TransportKind::Iceoryx2Memcpy => {
                        match Ipc::new(ipc_cfg, "aod-bench") {
                            Ok(mut t) => measure(&mut t, o, &config, case),
                            Err(e) => {
                                let mut m = Measured::new();
                                m.error = Some(e.to_string());
                                m
                            }
                        }
                    }
                };
                if let Err(e) = uds::remove_leftovers(ipc_cfg) {
                    warn!("removing the sockets of {}: {e}", case.describe());
                }
                match ipc::remove_domain_leftovers(ipc_cfg) {
                    Ok(true) => {}
                    Ok(false) => warn!("{}: iceoryx2 nodes still alive", case.describe()),
                    Err(e) => warn!("{}: cleaning up shared memory: {e}", case.describe()),
                }
                m
            }
        };
        let captured = m.beats.get(&StageId::Capture.index()).map_or(0, |b| b.sent);
        let dropped = captured.saturating_sub(m.commands);
        let fps = if m.measured > 1 && m.last_capture_ns > m.first_capture_ns {
            (m.measured - 1) as f64 * 1e9 / (m.last_capture_ns - m.first_capture_ns) as f64
        } else {
            0.0
        };
        let complete = m.error.is_none();
        report.complete &= complete;
        report.frames_dropped += dropped;
        progress(&match &m.error {
            None => format!(
                "case {}/{}: {}: {} frames at {fps:.1}/s, {dropped} dropped",
                i + 1,
                cases.len(),
                case.describe(),
                m.measured
            ),
            Some(e) => format!(
                "case {}/{}: {}: INCOMPLETE: {e}",
                i + 1,
                cases.len(),
                case.describe()
            ),
        });
        report.cases.push(CaseRow {
            transport: case.transport.label().into(),
            width: case.width,
            height: case.height,
            rate_hz: case.rate.hz(),
            frames: o.frames,
            measured: m.measured,
            achieved_fps: fps,
            frames_captured: captured,
            frames_dropped: dropped,
            complete,
            error: m.error.clone(),
        });
        for hop in HOPS {
            if let Some(h) = m.hops.get(hop) {
                report.hops.push(row(case, hop, h));
                if hop == "capture->detect" || hop == "end-to-end" {
                    report.cdfs.push(cdf(case, hop, h));
                }
            }
        }
        for s in ["capture", "detect", "estimate", "plan"] {
            if let Some(h) = m.processing.get(s) {
                report.processing.push(row(case, s, h));
            }
        }
        for (s, (b0, b1, i0, i1)) in &m.cpu {
            let busy = b1.saturating_sub(*b0) as f64;
            report.cpu.push(StageCpu {
                transport: case.transport.label().into(),
                width: case.width,
                height: case.height,
                rate_hz: case.rate.hz(),
                stage: s.name().into(),
                busy_cpu_ms: busy / 1e6,
                cpu_us_per_frame: if m.measured > 0 {
                    busy / 1e3 / m.measured as f64
                } else {
                    0.0
                },
                idle_cpu_percent: if m.idle_s > 0.0 {
                    i1.saturating_sub(*i0) as f64 / 1e9 / m.idle_s * 100.0
                } else {
                    0.0
                },
                idle_s: m.idle_s,
            });
        }
        if !complete {
            info!("stopping the benchmark after an incomplete case");
            break;
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    report.ratios = ratios(&report.hops);
    report
}

/// Every copying transport's percentiles over zero-copy's, for the same size, rate and hop.
pub fn ratios(hops: &[HopRow]) -> Vec<Ratio> {
    let zero = TransportKind::Iceoryx2.label();
    let mut out = Vec::new();
    for r in hops.iter().filter(|r| r.transport != zero) {
        let Some(z) = hops.iter().find(|z| {
            z.transport == zero
                && z.width == r.width
                && z.height == r.height
                && z.rate_hz == r.rate_hz
                && z.hop == r.hop
        }) else {
            continue;
        };
        let q = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
        out.push(Ratio {
            versus: format!("{} / {zero}", r.transport),
            width: r.width,
            height: r.height,
            rate_hz: r.rate_hz,
            hop: r.hop.clone(),
            p50: q(r.p50_us, z.p50_us),
            p90: q(r.p90_us, z.p90_us),
            p99: q(r.p99_us, z.p99_us),
            p999: q(r.p999_us, z.p999_us),
            max: q(r.max_us, z.max_us),
        });
    }
    out
}

fn rate_label(r: Option<f64>) -> String {
    r.map_or("max".into(), |h| format!("{h}/s"))
}

impl BenchReport {
    /// The report as Markdown tables.
    pub fn markdown(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let m = &self.machine;
        let _ = writeln!(
            s,
            "Machine: {} CPUs, {}, Linux {} (load average {:.2} before the run). {} measured \
             frames per case after {} warm-up; detector `{}`, {} particles, planner `{}`, \
             stages at {}{}.\n",
            m.nproc,
            m.cpu_model,
            m.kernel,
            self.loadavg_before,
            self.frames,
            self.warmup,
            self.detector,
            self.particles,
            self.planner,
            match (self.rt_priority, self.cpus.is_empty()) {
                (0, true) => "normal priority, unpinned".to_string(),
                (0, false) => format!("normal priority on CPUs {:?}", self.cpus),
                (p, true) => format!("SCHED_FIFO {p}..{} along the loop, unpinned", p + 4),
                (p, false) => format!(
                    "SCHED_FIFO {p}..{} along the loop on CPUs {:?}",
                    p + 4,
                    self.cpus
                ),
            },
            match self.cpu_dma_latency_us {
                Some(us) => format!("; CPU wake-up latency held at ≤ {us} µs (PM QoS)"),
                None => String::new(),
            }
        );
        if !self.complete {
            let _ = writeln!(
                s,
                "**INCOMPLETE: at least one case did not run as asked; its figures are partial.**\n"
            );
        }
        let _ = writeln!(
            s,
            "| transport | frame | rate | frames | fps | dropped | complete |\n|---|---|---|---|---|---|---|"
        );
        for c in &self.cases {
            let _ = writeln!(
                s,
                "| {} | {}x{} | {} | {}/{} | {:.1} | {} | {} |",
                c.transport,
                c.width,
                c.height,
                rate_label(c.rate_hz),
                c.measured,
                c.frames,
                c.achieved_fps,
                c.frames_dropped,
                match &c.error {
                    None => "yes".to_string(),
                    Some(e) => format!("**no**: {e}"),
                }
            );
        }
        let table = |s: &mut String, title: &str, rows: &[HopRow]| {
            let _ = writeln!(
                s,
                "\n{title} (µs)\n\n| transport | frame | rate | hop | n | p50 | p90 | p99 | p99.9 | max |\n|---|---|---|---|---|---|---|---|---|---|"
            );
            for r in rows {
                let _ = writeln!(
                    s,
                    "| {} | {}x{} | {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
                    r.transport,
                    r.width,
                    r.height,
                    rate_label(r.rate_hz),
                    r.hop,
                    r.samples,
                    r.p50_us,
                    r.p90_us,
                    r.p99_us,
                    r.p999_us,
                    r.max_us
                );
            }
        };
        table(&mut s, "Latency per hop", &self.hops);
        if !self.ratios.is_empty() {
            let _ = writeln!(
                s,
                "\nCopying over zero-copy, per percentile\n\n| ratio | frame | rate | hop | p50 | p90 | p99 | p99.9 | max |\n|---|---|---|---|---|---|---|---|---|"
            );
            for r in &self.ratios {
                let _ = writeln!(
                    s,
                    "| {} | {}x{} | {} | {} | {:.1}× | {:.1}× | {:.1}× | {:.1}× | {:.1}× |",
                    r.versus,
                    r.width,
                    r.height,
                    rate_label(r.rate_hz),
                    r.hop,
                    r.p50,
                    r.p90,
                    r.p99,
                    r.p999,
                    r.max
                );
            }
        }
        table(
            &mut s,
            "Stage processing, receive to send",
            &self.processing,
        );
        let _ = writeln!(
            s,
            "\nCPU per stage process\n\n| transport | frame | rate | stage | CPU ms | µs/frame | idle % of a core |\n|---|---|---|---|---|---|---|"
        );
        for c in &self.cpu {
            let _ = writeln!(
                s,
                "| {} | {}x{} | {} | {} | {:.1} | {:.1} | {:.3} ({:.1} s) |",
                c.transport,
                c.width,
                c.height,
                rate_label(c.rate_hz),
                c.stage,
                c.busy_cpu_ms,
                c.cpu_us_per_frame,
                c.idle_cpu_percent,
                c.idle_s
            );
        }
        s
    }
}

/// The header stamps a test can check without running processes.
pub fn header_hops(h: &Header) -> Vec<(&'static str, u64)> {
    [
        StageId::Capture,
        StageId::Detect,
        StageId::Estimate,
        StageId::Plan,
    ]
    .into_iter()
    .filter_map(|s| h.hop_ns(s).map(|ns| (hop_of(s), ns)))
    .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::inproc::Bus;
    use crate::msg::FrameHeader;
    use crate::port::{SliceReceiver, SliceSample};

    #[test]
    fn rates_parse_and_memcpy_sends_what_was_filled() {
        assert_eq!(Rate::parse("max").unwrap(), Rate::FlatOut);
        assert_eq!(Rate::parse("30").unwrap(), Rate::Hz(30.0));
        assert!(Rate::parse("0").is_err() && Rate::parse("x").is_err());
        let mut t = Memcpy(Bus::new());
        let mut w = t.waiter().unwrap();
        let mut rx = t
            .slice_receiver::<FrameHeader, u8>(Service::Frame, &mut w)
            .unwrap();
        let mut tx = t
            .slice_sender::<FrameHeader, u8>(Service::Frame, 8)
            .unwrap();
        let r: Result<(), ()> = tx
            .send_with(3, |h, b| {
                h.width = 9;
                b.copy_from_slice(&[1, 2, 3]);
                Ok(())
            })
            .unwrap();
        r.unwrap();
        assert_eq!(tx.send_with(3, |_, _| Err(5)).unwrap(), Err(5));
        let s = rx.try_recv().unwrap().unwrap();
        assert_eq!((s.header().width, s.payload()), (9, &[1u8, 2, 3][..]));
        assert!(rx.try_recv().unwrap().is_none());
    }

    #[test]
    fn commands_fill_every_hop_and_ratios_pair_transports() {
        let mut m = Measured::new();
        let mut h = Header::next(None, StageId::Plan, 1, 5);
        h.capture_ns = 1_000;
        let t = [
            (0, 900),
            (950, 1_100),
            (1_200, 1_300),
            (1_350, 2_000),
            (2_100, 2_400),
        ];
        for (s, (r, snt)) in StageId::ALL.into_iter().zip(t) {
            h.stamp_mut(s).recv_ns = r;
            h.stamp_mut(s).sent_ns = snt;
        }
        let c = CommandMsg {
            header: h,
            ..CommandMsg::default()
        };
        let mut last = 0;
        m.on_command(&c, 2, &mut last);
        m.on_command(&c, 2, &mut last);
        assert_eq!((m.commands, m.measured), (1, 1));
        assert_eq!(m.hops["arm->capture"].max(), 50);
        assert_eq!(m.hops["capture->detect"].max(), 100);
        assert_eq!(m.hops["end-to-end"].max(), 1_400);
        // Overhead: end to end less the camera's readout (capture sent 1 100 − frame
        // started 1 000) and the detector's 100 ns.
        assert_eq!(m.hops["overhead"].max(), 1_200);
        assert_eq!(header_hops(&h).len(), 4);
        let mut z = row(
            &Case {
                transport: TransportKind::Iceoryx2,
                width: 4,
                height: 2,
                rate: Rate::FlatOut,
            },
            "capture->detect",
            &m.hops["capture->detect"],
        );
        let mut u = z.clone();
        u.transport = "uds-copy".into();
        u.p99_us *= 20.0;
        z.p50_us = 0.05;
        let r = ratios(&[z, u]);
        assert_eq!(r.len(), 1);
        assert!((r[0].p99 - 20.0).abs() < 1e-9, "{r:?}");
        assert_eq!(r[0].versus, "uds-copy / zero-copy");
        assert!(cpu_time_ns(std::process::id()).unwrap() > 0);
        assert!(cpu_time_ns(u32::MAX).is_none());
        assert!(Machine::this().nproc >= 1);
    }
}
