//! One peer case from the bench's side: its node processes started (the two Zenoh peers,
//! or `dora run` on the two-node dataflow), waited for under a deadline, the consumer's
//! results read into the monitor's histograms, and what the case left on disk and in
//! `/dev/shm` removed.

use crate::wire::{NodeSpec, Recorder};
use crate::{Peer, PeerError, Role};
use aod_pipeline::child::{Child, Pipe, Spawn};
use aod_pipeline::monitor::{Histograms, Hop};
use nix::sys::signal::Signal;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Where `dora` is looked for, relative to the repository (scripts/setup-peers.sh puts it
/// there).
const DORA_IN_REPO: &str = ".cache/dora/bin/dora";

/// How long the node binary's `cleanup` may take before it is killed.
const CLEANUP_LIMIT: Duration = Duration::from_secs(30);

/// One peer case.
#[derive(Debug, Clone)]
pub struct PeerCase {
    /// The peer transport.
    pub peer: Peer,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Frames a second (`None`: flat out, one frame in flight).
    pub rate_hz: Option<f64>,
    /// Measured frames.
    pub frames: u64,
    /// Frames before the measured ones.
    pub warmup: u64,
    /// SCHED_FIFO priority of the arm stage in AOD's cases (0: normal): the producer gets
    /// one more (capture's), the consumer two more (detect's), dora's daemon this one (the
    /// bench listener's).
    pub rt_priority: u8,
    /// CPUs every process of the case is pinned to (empty: not pinned).
    pub cpus: Vec<usize>,
    /// A node gives up when the other has been quiet this long.
    pub watchdog: Duration,
    /// The node binary (`aod-bench-peers`, [`node_binary`]).
    pub exe: PathBuf,
    /// A scratch directory of the case (created, and removed afterwards).
    pub dir: PathBuf,
}

/// What a peer case measured.
pub struct PeerOutcome {
    /// The frame hop (`capture_to_detect`) of every measured frame.
    pub hops: Histograms<Hop>,
    /// Frames the consumer received, warm-up included.
    pub received: u64,
    /// Frames measured.
    pub measured: u64,
    /// Frames a second over the measured frames.
    pub fps: f64,
    /// Why the case did not run as asked.
    pub error: Option<String>,
}

impl PeerOutcome {
    fn failed(error: String) -> Self {
        PeerOutcome {
            hops: Histograms::new(),
            received: 0,
            measured: 0,
            fps: 0.0,
            error: Some(error),
        }
    }
}

/// The dora CLI: `$AOD_DORA`, else `.cache/dora/bin/dora` in the current directory or in
/// a directory above the `aod` executable (the repository of a `target/` build).
pub fn dora_cli(exe: &Path) -> Result<PathBuf, PeerError> {
    if let Some(p) = std::env::var_os("AOD_DORA") {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(PeerError::NoDoraCli(p.display().to_string()))
        };
    }
    let cwd = std::env::current_dir().ok();
    cwd.iter()
        .map(PathBuf::as_path)
        .chain(exe.ancestors().skip(1))
        .map(|d| d.join(DORA_IN_REPO))
        .find(|p| p.is_file())
        .ok_or_else(|| PeerError::NoDoraCli(DORA_IN_REPO.into()))
}

/// The node binary: `$AOD_BENCH_PEERS`, else `aod-bench-peers` beside the `aod` executable
/// (where cargo puts it: `cargo build -p aod-bench-peers --features transports`).
pub fn node_binary(aod_exe: &Path) -> Result<PathBuf, PeerError> {
    let p = std::env::var_os("AOD_BENCH_PEERS")
        .map(PathBuf::from)
        .unwrap_or_else(|| aod_exe.with_file_name("aod-bench-peers"));
    if p.is_file() {
        Ok(p)
    } else {
        Err(PeerError::NoNodeBinary(p.display().to_string()))
    }
}

/// The two-node dataflow: the node binary started as each node with its spec.
fn dataflow_yaml(exe: &Path, source: &NodeSpec, sink: &NodeSpec) -> String {
    format!(
        "nodes:\n  - id: source\n    path: {exe}\n    args: node {src}\n    inputs:\n      ack: sink/ack\n    outputs:\n      - frame\n  - id: sink\n    path: {exe}\n    args: node {snk}\n    inputs:\n      frame: source/frame\n    outputs:\n      - ack\n",
        exe = exe.display(),
        src = source.encode(),
        snk = sink.encode(),
    )
}

/// Runs one peer case and cleans up after it.
pub fn run_case(c: &PeerCase) -> PeerOutcome {
    let result = std::fs::create_dir_all(&c.dir)
        .map_err(|e| PeerError::Io(c.dir.display().to_string(), e))
        .and_then(|()| match c.peer {
            Peer::Dora => run_dora(c),
            Peer::ZenohShm => run_zenoh(c),
        });
    let out = match result {
        Ok(rec) => outcome(c, &rec),
        Err(e) => PeerOutcome::failed(e.to_string()),
    };
    // The segments of Zenoh providers (dora's included) whose processes are gone.
    let mut cleanup = Command::new(&c.exe);
    cleanup.arg("cleanup");
    if let Ok(child) = Spawn::new("cleanup", cleanup)
        .stdout(Pipe::Null)
        .stderr(Pipe::Null)
        .start()
    {
        let _ = child.finish(CLEANUP_LIMIT);
    }
    let _ = std::fs::remove_dir_all(&c.dir);
    out
}

fn outcome(c: &PeerCase, rec: &Recorder) -> PeerOutcome {
    let mut hops = Histograms::new();
    for &ns in &rec.hops_ns {
        hops.record(Hop::CaptureToDetect, ns);
    }
    let measured = rec.hops_ns.len() as u64;
    let error = if measured < c.frames {
        Some(format!(
            "{measured} of {} measured frames arrived ({} received in all)",
            c.frames, rec.received
        ))
    } else if c.peer == Peer::ZenohShm && rec.in_shm < rec.received {
        Some(format!(
            "zenoh delivered {} of {} frames by copy, not in shared memory",
            rec.received - rec.in_shm,
            rec.received
        ))
    } else {
        None
    };
    PeerOutcome {
        hops,
        received: rec.received,
        measured,
        fps: rec.fps(),
        error,
    }
}

impl PeerCase {
    fn spec(&self, role: Role, port: u16) -> NodeSpec {
        NodeSpec {
            role,
            width: self.width,
            height: self.height,
            rate_hz: self.rate_hz,
            frames: self.warmup + self.frames,
            warmup: self.warmup,
            rt_priority: self.rt_priority,
            cpus: self.cpus.clone(),
            port,
            out: self.dir.join("results.txt"),
            watchdog: self.watchdog,
        }
    }

    /// Long enough for every frame at the rate asked, the processes' start and two
    /// watchdog intervals.
    fn deadline(&self) -> Instant {
        let per_frame = self.rate_hz.map_or(0.05, |h| 1.0 / h);
        let frames = (self.warmup + self.frames) as f64;
        Instant::now()
            + Duration::from_secs(30)
            + Duration::from_secs_f64(frames * per_frame)
            + 2 * self.watchdog
    }
}

/// A free loopback port, for the Zenoh consumer to listen on.
fn free_port() -> Result<u16, PeerError> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")
        .map_err(|e| PeerError::Io("127.0.0.1:0".into(), e))?;
    l.local_addr()
        .map(|a| a.port())
        .map_err(|e| PeerError::Io("127.0.0.1:0".into(), e))
}

/// A process of the case: its stdout and stderr kept together (the last lines name a
/// failure).
fn spawn(name: &str, cmd: Command) -> Result<Child, PeerError> {
    Ok(Spawn::new(name, cmd)
        .stdout(Pipe::Keep)
        .stderr_to_stdout()
        .start()?)
}

/// How long a process of the case gets to stop on SIGINT before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(3);

/// Waits until every process has exited successfully; the first that fails, or the
/// deadline, stops the others and is the error.
fn wait_all(mut procs: Vec<Child>, deadline: Instant) -> Result<(), PeerError> {
    let mut failure = None;
    while failure.is_none() && !procs.is_empty() {
        let mut i = 0;
        while i < procs.len() {
            match procs[i].try_wait() {
                Ok(Some(status)) if status.success() => {
                    procs.remove(i);
                }
                Ok(Some(_)) => {
                    let p = procs.remove(i);
                    let name = p.name().to_string();
                    failure = Some(match p.finish(Duration::ZERO) {
                        Ok(end) => format!("{name} exited ({}): {}", end.describe(), end.tail(6)),
                        Err(e) => e.to_string(),
                    });
                    break;
                }
                Ok(None) => i += 1,
                Err(e) => {
                    failure = Some(e.to_string());
                    break;
                }
            }
        }
        if failure.is_none() && !procs.is_empty() && Instant::now() > deadline {
            let names: Vec<&str> = procs.iter().map(Child::name).collect();
            failure = Some(format!(
                "{} still running at the deadline",
                names.join(", ")
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // SIGINT, as Ctrl-C: dora stops its dataflow.
    for p in procs {
        let _ = p.stop(Signal::SIGINT, STOP_GRACE);
    }
    failure.map_or(Ok(()), |f| Err(PeerError::Stalled(f)))
}

fn node_command(exe: &Path, spec: &NodeSpec) -> Command {
    let mut cmd = Command::new(exe);
    cmd.args(["node", &spec.encode()]);
    cmd
}

fn run_zenoh(c: &PeerCase) -> Result<Recorder, PeerError> {
    let port = free_port()?;
    let sub = c.spec(Role::ZenohSub, port);
    let consumer = spawn("zenoh consumer", node_command(&c.exe, &sub))?;
    let producer = spawn(
        "zenoh producer",
        node_command(&c.exe, &c.spec(Role::ZenohPub, port)),
    );
    let procs = match producer {
        Ok(p) => vec![consumer, p],
        Err(e) => {
            wait_all(vec![consumer], Instant::now())?;
            return Err(e);
        }
    };
    wait_all(procs, c.deadline())?;
    Recorder::read(&sub.out)
}

fn run_dora(c: &PeerCase) -> Result<Recorder, PeerError> {
    let dora = dora_cli(&c.exe)?;
    let source = c.spec(Role::DoraSource, 0);
    let sink = c.spec(Role::DoraSink, 0);
    let yaml = c.dir.join("dataflow.yml");
    std::fs::write(&yaml, dataflow_yaml(&c.exe, &source, &sink))
        .map_err(|e| PeerError::Io(yaml.display().to_string(), e))?;
    // dora's daemon gets the bench listener's pinning and priority (its nodes set their
    // own): through taskset and chrt, which hand them on to what they start.
    let mut argv: Vec<OsString> = Vec::new();
    if !c.cpus.is_empty() {
        let cpus: Vec<String> = c.cpus.iter().map(usize::to_string).collect();
        argv.extend(["taskset".into(), "-c".into(), cpus.join(",").into()]);
    }
    if c.rt_priority > 0 {
        argv.extend(["chrt".into(), "-f".into(), c.rt_priority.to_string().into()]);
    }
    argv.extend([
        dora.into_os_string(),
        "run".into(),
        yaml.clone().into_os_string(),
    ]);
    let mut cmd = Command::new(&argv[0]);
    cmd.args(&argv[1..])
        .current_dir(&c.dir)
        // Loopback only: the daemon wires its nodes to each other explicitly.
        .env("DORA_ZENOH_MULTICAST", "off");
    let run = spawn("dora run", cmd)?;
    wait_all(vec![run], c.deadline())?;
    Recorder::read(&sink.out)
}
