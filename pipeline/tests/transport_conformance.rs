//! One conformance suite for [`Transport`], run against every implementation: `ipc::Ipc`
//! (iceoryx2), `inproc::Bus`, `uds::Uds` and `Memcpy` over iceoryx2.
//!
//! Each behaviour is a generic function written once; [`conformance!`] makes one `#[test]` of
//! it per transport, so a failure names both (`ipc::a_late_subscriber_gets_the_last_message`).
//! Where transports legitimately differ (limits, queues, how a stop is requested, whether a
//! slice is filled in place), the difference is a field of the transport's [`Caps`], with the
//! reason, and the test checks the behaviour the capability names: no test passes by
//! returning early.
//!
//! Cross-process behaviour (ipc, uds, memcpy) is checked with a child process: the test
//! binary runs itself again (`current_exe`) with only the ignored test [`child_process`]
//! selected and the role in `AOD_CONFORMANCE_CHILD`, in the parent's domain. So are stop
//! requests of the transports stopped by SIGTERM (iceoryx2's signal flag is global to a
//! process and consumed when read, so it cannot be raised inside a shared test process).
//!
//! Every test has its own domain (a temp dir as root and a unique prefix), removed when the
//! test ends; `nothing_stays_in_dev_shm` checks that removal.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_pipeline::config::IpcConfig;
use aod_pipeline::inproc::Bus;
use aod_pipeline::ipc::Ipc;
use aod_pipeline::memcpy::Memcpy;
use aod_pipeline::msg::{
    ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, Header, HeartbeatMsg, StageId,
};
use aod_pipeline::port::{
    Payload, PortError, Receiver, Sender, Service, SliceReceiver, SliceSample, SliceSender,
    Transport, Waiter, Wake,
};
use aod_pipeline::uds::Uds;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// How many short waits a test makes for something to arrive before it fails.
const ATTEMPTS: usize = 1000;
/// One short wait.
const SHORT: Duration = Duration::from_millis(10);
/// A wait that only a broken wake-up runs out (the test then fails on the `Wake`).
const LONG: Duration = Duration::from_secs(30);
/// How long a child process may take before it is killed and the test fails.
const WATCHDOG: Duration = Duration::from_secs(60);
/// The longest slice the slice tests send.
const MAX_LEN: usize = 64 * 1024;

const ENV_CHILD: &str = "AOD_CONFORMANCE_CHILD";
const ENV_ROOT: &str = "AOD_CONFORMANCE_ROOT";
const ENV_PREFIX: &str = "AOD_CONFORMANCE_PREFIX";

// ---------------------------------------------------------------------------------------------
// Transports and what they can do.

/// How a waiter is asked to stop.
#[derive(Debug, Clone, Copy)]
enum StopBy {
    /// A call in the process ([`Factory::stop`]).
    Call,
    /// SIGTERM/SIGINT to the process (an iceoryx2 WaitSet handles termination requests).
    Signal,
}

/// Whether a service admits at most [`Service::max_publishers`] / [`Service::max_subscribers`].
#[derive(Debug, Clone, Copy)]
enum PortLimits {
    /// It refuses the port beyond the limit.
    Enforced,
    /// It has none (why).
    None(&'static str),
}

/// What a subscriber's queue does when more arrives than [`Service::buffer`] before it reads.
#[derive(Debug, Clone, Copy)]
enum Queue {
    /// It keeps the newest `buffer` messages.
    DropsOldest,
    /// It keeps every message (why).
    Lossless(&'static str),
}

/// Whether a quiet receiver wakes its waiter.
#[derive(Debug, Clone, Copy)]
enum Quiet {
    /// It does not.
    Silent,
    /// It does, as [`Transport::quiet_receiver`]'s default allows (why).
    Wakes(&'static str),
}

/// When a sender finds a subscriber that came after it.
#[derive(Debug, Clone, Copy)]
enum Discovery {
    /// At its next send.
    OnSend,
    /// At its next [`Sender::refresh`] (why); what it sent before goes to the old ones only.
    OnRefresh(&'static str),
}

/// Where `send_with`'s fill writes.
#[derive(Debug, Clone, Copy)]
enum Fill {
    /// Into shared memory of the domain (`/dev/shm/<prefix>…`), which receivers read in place.
    SharedMemory,
    /// Into the very buffer the receivers are handed.
    SharedBuffer,
    /// Into a buffer that is then copied (why).
    Copied(&'static str),
}

/// Where a transport legitimately differs from the others.
#[derive(Debug, Clone, Copy)]
struct Caps {
    stop: StopBy,
    port_limits: PortLimits,
    queue: Queue,
    /// At most this many messages of [`Service::history`] are kept.
    max_history: usize,
    quiet: Quiet,
    fill: Fill,
    discovery: Discovery,
}

/// A transport under test.
trait Factory: 'static {
    type T: Transport;
    /// The module of its tests, and its name in `AOD_CONFORMANCE_CHILD`.
    const NAME: &'static str;
    const CAPS: Caps;
    /// One endpoint in the domain: an iceoryx2 node, a socket connection, a bus handle.
    fn open(d: &Domain, name: &str) -> Self::T;
    /// Asks every waiter of the domain to stop (for [`StopBy::Call`]); from another thread.
    fn stopper(_d: &Domain) -> Box<dyn FnOnce() + Send> {
        panic!("{} is stopped by a signal, not by a call", Self::NAME)
    }
    /// Removes what the domain left (ports are gone by then).
    fn teardown(_d: &Domain) {}
}

struct IpcF;
impl Factory for IpcF {
    type T = Ipc;
    const NAME: &'static str = "ipc";
    const CAPS: Caps = Caps {
        stop: StopBy::Signal,
        port_limits: PortLimits::Enforced,
        queue: Queue::DropsOldest,
        max_history: usize::MAX,
        quiet: Quiet::Silent,
        fill: Fill::SharedMemory,
        discovery: Discovery::OnSend,
    };
    fn open(d: &Domain, name: &str) -> Ipc {
        Ipc::new(&d.cfg, name).unwrap()
    }
    fn teardown(d: &Domain) {
        aod_pipeline::ipc::cleanup::remove_domain_leftovers(&d.cfg).unwrap();
    }
}

struct BusF;
impl Factory for BusF {
    type T = Bus;
    const NAME: &'static str = "inproc";
    const CAPS: Caps = Caps {
        stop: StopBy::Call,
        port_limits: PortLimits::None("a bus is one process's channels, made on demand"),
        queue: Queue::Lossless("a bus's channels are unbounded"),
        max_history: usize::MAX,
        quiet: Quiet::Wakes("the bus has no quiet receivers of its own"),
        fill: Fill::SharedBuffer,
        discovery: Discovery::OnSend,
    };
    fn open(d: &Domain, _name: &str) -> Bus {
        d.bus.clone()
    }
    fn stopper(d: &Domain) -> Box<dyn FnOnce() + Send> {
        let bus = d.bus.clone();
        Box::new(move || bus.stop())
    }
}

struct UdsF;
impl Factory for UdsF {
    type T = Uds;
    const NAME: &'static str = "uds";
    const CAPS: Caps = Caps {
        stop: StopBy::Signal,
        port_limits: PortLimits::None("one socket a subscriber, any number of them"),
        queue: Queue::Lossless("a full socket blocks its writer; nothing is dropped"),
        max_history: aod_pipeline::uds::MAX_HISTORY,
        quiet: Quiet::Wakes("the socket transport has no quiet receivers of its own"),
        fill: Fill::Copied("the send buffer is copied into each subscriber's socket"),
        discovery: Discovery::OnRefresh(
            "a publisher looks for new sockets when it refreshes (the stage host: every wake)",
        ),
    };
    fn open(d: &Domain, _name: &str) -> Uds {
        Uds::new(&d.cfg).unwrap()
    }
    fn teardown(d: &Domain) {
        aod_pipeline::uds::remove_leftovers(&d.cfg).unwrap();
    }
}

struct MemcpyF;
impl Factory for MemcpyF {
    type T = Memcpy<Ipc>;
    const NAME: &'static str = "memcpy";
    const CAPS: Caps = Caps {
        quiet: Quiet::Wakes("Memcpy forwards only receivers, so its quiet ones are plain ones"),
        fill: Fill::Copied("its own buffer is copied into the iceoryx2 sample"),
        ..IpcF::CAPS
    };
    fn open(d: &Domain, name: &str) -> Memcpy<Ipc> {
        Memcpy(Ipc::new(&d.cfg, name).unwrap())
    }
    fn teardown(d: &Domain) {
        IpcF::teardown(d)
    }
}

/// A test's own domain: a temp dir as root and a unique prefix (or, in a child process, its
/// parent's).
struct Domain {
    dir: Option<tempfile::TempDir>,
    cfg: IpcConfig,
    bus: Bus,
    teardown: fn(&Domain),
}

impl Domain {
    fn new<F: Factory>() -> Self {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let dir = tempfile::tempdir().unwrap();
        let n = NEXT.fetch_add(1, Ordering::SeqCst);
        let cfg = IpcConfig {
            root: dir.path().join("iox"),
            prefix: format!("tc{}_{n}_", std::process::id()),
            ..IpcConfig::default()
        };
        Domain {
            dir: Some(dir),
            cfg,
            bus: Bus::new(),
            teardown: F::teardown,
        }
    }

    /// The parent's domain, in a child process (the parent removes it).
    fn of_parent() -> Self {
        let cfg = IpcConfig {
            root: std::env::var(ENV_ROOT).unwrap().into(),
            prefix: std::env::var(ENV_PREFIX).unwrap(),
            ..IpcConfig::default()
        };
        Domain {
            dir: None,
            cfg,
            bus: Bus::new(),
            teardown: |_| {},
        }
    }

    /// What of this domain is in /dev/shm.
    fn shm_leftovers(&self) -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&self.cfg.prefix))
            .collect()
    }
}

impl Drop for Domain {
    fn drop(&mut self) {
        if self.dir.is_some() {
            (self.teardown)(self);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Messages and helpers.

fn command(seq: u64) -> CommandMsg {
    CommandMsg {
        header: Header::next(None, StageId::Plan, seq, seq),
        belief_seq: seq,
        pose: [seq as f64, 1.5, -2.25, 0.0, f64::MIN_POSITIVE, 6.0],
        scores: [0.5; 5],
        row: 3,
        col: 4,
        action: 7,
        stop: 0,
        _pad: [0; 4],
    }
}

fn arm_state(seq: u64) -> ArmStateMsg {
    ArmStateMsg {
        header: Header::next(None, StageId::Arm, seq, seq),
        settled: 1,
        ..ArmStateMsg::default()
    }
}

fn detection(seq: u64) -> DetectionMsg {
    DetectionMsg {
        header: Header::next(None, StageId::Detect, seq, seq),
        frame_seq: seq,
        confidence: 0.25,
        ..DetectionMsg::default()
    }
}

fn heartbeat(seq: u64) -> HeartbeatMsg {
    HeartbeatMsg {
        header: Header::next(None, StageId::Estimate, seq, seq),
        pid: 42,
        processed: seq,
        ..HeartbeatMsg::default()
    }
}

fn frame_header(seq: u64, len: usize) -> FrameHeader {
    FrameHeader {
        header: Header::next(None, StageId::Capture, seq, seq),
        width: len as u32,
        height: 1,
        pixel_format: 9,
        stride: 3,
        depth_offset: u64::MAX - seq,
        depth_scale: 0.001,
        intrinsics: [600.0, 601.0, 319.5, 239.5],
        pose: [-1.0, 0.0, 1.0, f64::EPSILON, -0.0, 1e300],
    }
}

/// `len` bytes that differ from frame to frame and hold every byte value.
fn pattern(seq: u64, len: usize) -> Vec<u8> {
    (0..len).map(|i| (i as u64 * 7 + seq) as u8).collect()
}

/// Sends a frame of `pattern(seq, len)` whose header is `frame_header(seq, len)`.
fn send_frame(tx: &mut impl SliceSender<FrameHeader, u8>, seq: u64, len: usize) {
    let r: Result<(), ()> = tx
        .send_with(len, |h, buf| {
            *h = frame_header(seq, len);
            buf.copy_from_slice(&pattern(seq, len));
            Ok(())
        })
        .unwrap();
    r.unwrap();
}

/// Calls `step` until it gives something, waiting a short while between calls; fails after
/// [`ATTEMPTS`] calls.
fn until<W: Waiter, R>(w: &mut W, mut step: impl FnMut() -> Option<R>) -> R {
    for _ in 0..ATTEMPTS {
        if let Some(r) = step() {
            return r;
        }
        w.wait(SHORT).unwrap();
    }
    panic!("nothing arrived in {ATTEMPTS} waits");
}

/// Everything `rx` holds now.
fn drain<M>(rx: &mut impl Receiver<M>) -> Vec<M> {
    std::iter::from_fn(|| rx.try_recv().unwrap()).collect()
}

fn seqs<M: aod_pipeline::msg::Message>(msgs: &[M]) -> Vec<u64> {
    msgs.iter().map(|m| m.header().seq).collect()
}

/// How many messages of `service` a late subscriber of `F` receives.
fn history<F: Factory>(service: Service) -> usize {
    service.history().min(F::CAPS.max_history)
}

/// The path of the mapping of this process that holds `addr` (`/proc/self/maps`).
fn mapping_of(addr: usize) -> Option<String> {
    let maps = std::fs::read_to_string("/proc/self/maps").unwrap();
    maps.lines().find_map(|line| {
        let mut fields = line.split_whitespace();
        let (lo, hi) = fields.next()?.split_once('-')?;
        let (lo, hi) = (
            usize::from_str_radix(lo, 16).ok()?,
            usize::from_str_radix(hi, 16).ok()?,
        );
        (lo <= addr && addr < hi).then(|| fields.nth(4).unwrap_or("").to_string())
    })
}

/// A receiver on a service in one endpoint and a sender on it in another (the ports are
/// declared first, so they go before their endpoints).
struct Link<F: Factory, M: Payload> {
    w: <F::T as Transport>::Waiter,
    rx: <F::T as Transport>::Rx<M>,
    tx: <F::T as Transport>::Tx<M>,
    _ends: [F::T; 2],
}

/// A [`Link`] on `service`: with `before`, the receiver subscribes after the sender has sent
/// those; without, the receiver comes first.
fn connect<F: Factory, M: Payload>(
    d: &Domain,
    service: Service,
    before: Option<&[M]>,
) -> Link<F, M> {
    let (mut a, mut b) = (F::open(d, "a"), F::open(d, "b"));
    let mut w = a.waiter().unwrap();
    let first = match before {
        None => Some(a.receiver::<M>(service, &mut w).unwrap()),
        Some(_) => None,
    };
    let mut tx = b.sender::<M>(service).unwrap();
    for m in before.unwrap_or_default() {
        tx.send(m).unwrap();
    }
    let rx = first.unwrap_or_else(|| a.receiver::<M>(service, &mut w).unwrap());
    Link {
        w,
        rx,
        tx,
        _ends: [a, b],
    }
}

/// A [`Link`] on `service`, the receiver first.
fn link<F: Factory, M: Payload>(d: &Domain, service: Service) -> Link<F, M> {
    connect(d, service, None)
}

/// A [`Link`] on `service` whose receiver subscribes after `before` was sent.
fn link_late<F: Factory, M: Payload>(d: &Domain, service: Service, before: &[M]) -> Link<F, M> {
    connect(d, service, Some(before))
}

/// A sender of frames on transport `F`.
type FrameTx<F> = <<F as Factory>::T as Transport>::SliceTx<FrameHeader, u8>;

/// The frame service's [`Link`]: slices of bytes, at most [`MAX_LEN`].
struct FrameLink<F: Factory> {
    w: <F::T as Transport>::Waiter,
    rx: <F::T as Transport>::SliceRx<FrameHeader, u8>,
    tx: FrameTx<F>,
    _ends: [F::T; 2],
}

/// A [`FrameLink`]: when `late`, the receiver subscribes after the sender has run `before`;
/// otherwise the receiver comes first.
fn frame_connect<F: Factory>(
    d: &Domain,
    late: bool,
    before: impl FnOnce(&mut FrameTx<F>),
) -> FrameLink<F> {
    let (mut a, mut b) = (F::open(d, "a"), F::open(d, "b"));
    let mut w = a.waiter().unwrap();
    let mut rx = || {
        a.slice_receiver::<FrameHeader, u8>(Service::Frame, &mut w)
            .unwrap()
    };
    let first = (!late).then(&mut rx);
    let mut tx = b
        .slice_sender::<FrameHeader, u8>(Service::Frame, MAX_LEN)
        .unwrap();
    before(&mut tx);
    let rx = first.unwrap_or_else(rx);
    FrameLink {
        w,
        rx,
        tx,
        _ends: [a, b],
    }
}

/// A [`FrameLink`] whose receiver subscribes after `before` has sent.
fn frame_link_late<F: Factory>(d: &Domain, before: impl FnOnce(&mut FrameTx<F>)) -> FrameLink<F> {
    frame_connect(d, true, before)
}

/// A [`FrameLink`], the receiver first.
fn frame_link<F: Factory>(d: &Domain) -> FrameLink<F> {
    frame_connect(d, false, |_| {})
}

/// Receives until `want` messages have arrived.
fn receive<F: Factory, M: Payload>(l: &mut Link<F, M>, want: usize) -> Vec<M> {
    let mut got = Vec::new();
    until(&mut l.w, || {
        got.extend(drain(&mut l.rx));
        (got.len() >= want).then_some(())
    });
    got
}

/// Receives on a late subscriber, letting the publisher `refresh` between tries, until `want`
/// messages have arrived; then refreshes and waits a few more times to catch any message
/// beyond them.
fn late<F: Factory, M: Payload>(l: &mut Link<F, M>, want: usize) -> Vec<M> {
    let mut got = Vec::new();
    for _ in 0..ATTEMPTS {
        l.tx.refresh();
        got.extend(drain(&mut l.rx));
        if got.len() >= want {
            break;
        }
        l.w.wait(SHORT).unwrap();
    }
    for _ in 0..5 {
        l.tx.refresh();
        l.w.wait(SHORT).unwrap();
        got.extend(drain(&mut l.rx));
    }
    got
}

/// A command [`Link`] and a thread that asks the domain to stop soon: most likely while the
/// waiter sleeps (before, the waiter must see the stop all the same). For [`StopBy::Call`].
fn stopped_soon<F: Factory>(d: &Domain) -> (Link<F, CommandMsg>, std::thread::JoinHandle<()>) {
    let l = link::<F, CommandMsg>(d, Service::Command);
    let stop = F::stopper(d);
    let stopper = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(50));
        stop();
    });
    (l, stopper)
}

// ---------------------------------------------------------------------------------------------
// Wake-up.

fn a_notification_wakes_the_waiter<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = link::<F, CommandMsg>(&d, Service::Command);
    l.tx.send(&command(1)).unwrap();
    assert_eq!(l.w.wait(LONG).unwrap(), Wake::Ready);
}

fn a_waiter_wakes_for_any_of_its_receivers<F: Factory>() {
    let d = Domain::new::<F>();
    let (mut a, mut b) = (F::open(&d, "a"), F::open(&d, "b"));
    let mut w = a.waiter().unwrap();
    let mut cmd = a.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
    let mut arm = a
        .receiver::<ArmStateMsg>(Service::ArmState, &mut w)
        .unwrap();
    let mut tx = b.sender::<ArmStateMsg>(Service::ArmState).unwrap();
    tx.send(&arm_state(1)).unwrap();
    assert_eq!(w.wait(LONG).unwrap(), Wake::Ready);
    assert_eq!(
        (drain(&mut arm), drain(&mut cmd)),
        (vec![arm_state(1)], vec![])
    );
}

fn an_idle_waiter_times_out<F: Factory>() {
    let d = Domain::new::<F>();
    let mut a = F::open(&d, "a");
    let mut w = a.waiter().unwrap();
    let _rx = a.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
    assert_eq!(w.wait(SHORT).unwrap(), Wake::Timeout);
}

fn a_drained_waiter_sleeps_until_the_next_message<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = link::<F, CommandMsg>(&d, Service::Command);
    l.tx.send(&command(1)).unwrap();
    assert_eq!(l.w.wait(LONG).unwrap(), Wake::Ready);
    assert_eq!(drain(&mut l.rx), vec![command(1)]);
    assert_eq!(l.w.wait(SHORT).unwrap(), Wake::Timeout);
}

fn run_calls_the_body_for_every_wake<F: Factory>() {
    let d = Domain::new::<F>();
    let Link {
        mut w,
        mut rx,
        mut tx,
        ..
    } = link::<F, CommandMsg>(&d, Service::Command);
    let mut wakes = Vec::new();
    let mut got = Vec::new();
    w.run(SHORT, &mut |wake| {
        wakes.push(wake);
        got.extend(drain(&mut rx));
        Ok(match wake {
            // The first turn times out (nothing was sent); its body sends, so the next turn
            // wakes for that message, after which the loop ends.
            Wake::Timeout if wakes.len() == 1 => {
                tx.send(&command(1))?;
                Some(LONG)
            }
            _ => None,
        })
    })
    .unwrap();
    assert_eq!(wakes, vec![Wake::Timeout, Wake::Ready]);
    assert_eq!(got, vec![command(1)]);
}

/// Runs `role` of transport `F` in a child process in `d`, after `setup` has started; returns
/// the child's `child: ` lines once it has exited successfully. `while_running` is called
/// with each line as it arrives (and once a few milliseconds otherwise) until the child exits.
fn child<F: Factory>(
    d: &Domain,
    role: &str,
    mut while_running: impl FnMut(Option<&str>, u32),
) -> Vec<String> {
    let mut c = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_process", "--ignored", "--nocapture"])
        .args(["--test-threads", "1"])
        .env(ENV_CHILD, format!("{}/{role}", F::NAME))
        .env(ENV_ROOT, &d.cfg.root)
        .env(ENV_PREFIX, &d.cfg.prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let pid = c.id();
    let (line_tx, lines) = crossbeam_channel::unbounded();
    let out = c.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(out).lines() {
            let Ok(line) = line else { break };
            if let Some(l) = line.split_once("child: ").map(|(_, l)| l.to_string()) {
                let _ = line_tx.send(l);
            }
        }
    });
    let start = Instant::now();
    let mut seen = Vec::new();
    let status = loop {
        match lines.recv_timeout(Duration::from_millis(5)) {
            Ok(l) => {
                while_running(Some(&l), pid);
                seen.push(l);
            }
            Err(_) => while_running(None, pid),
        }
        if let Some(s) = c.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > WATCHDOG {
            let _ = c.kill();
            let _ = c.wait();
            panic!("the {role} child did not finish in {WATCHDOG:?}; it said {seen:?}");
        }
    };
    reader.join().unwrap();
    seen.extend(lines.try_iter());
    assert!(
        status.success(),
        "the {role} child failed ({status}); it said {seen:?}"
    );
    seen
}

/// Runs `w` with a short timeout each turn until `run` returns; says how it ended.
fn run_until_stopped(w: &mut impl Waiter) -> String {
    let mut wakes = Vec::new();
    w.run(SHORT, &mut |wake| {
        wakes.push(wake);
        Ok(Some(SHORT))
    })
    .unwrap();
    let stops = wakes.iter().filter(|&&w| w == Wake::Stop).count();
    format!("ended at {:?}, {stops} stop(s)", wakes.last())
}

/// SIGTERM to the child once it says it is waiting.
fn terminate_when_waiting(line: Option<&str>, pid: u32) {
    if line == Some("waiting") {
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(pid as i32),
            nix::sys::signal::Signal::SIGTERM,
        )
        .unwrap();
    }
}

fn a_stop_request_wakes_a_waiting_waiter<F: Factory>() {
    let d = Domain::new::<F>();
    match F::CAPS.stop {
        StopBy::Call => {
            let (mut l, stopper) = stopped_soon::<F>(&d);
            assert_eq!(l.w.wait(LONG).unwrap(), Wake::Stop);
            stopper.join().unwrap();
        }
        StopBy::Signal => {
            // The child signals its own waiting thread: a signal to a process interrupts
            // one thread's wait (a stage's main thread; here, a test thread would not be
            // the one), which is what this test is about.
            let said = child::<F>(&d, "stop-wait", |_, _| {});
            assert_eq!(said, vec!["woke Stop"]);
        }
    }
}

fn a_stop_request_ends_run<F: Factory>() {
    let d = Domain::new::<F>();
    match F::CAPS.stop {
        StopBy::Call => {
            let (mut l, stopper) = stopped_soon::<F>(&d);
            let ended = run_until_stopped(&mut l.w);
            stopper.join().unwrap();
            assert_eq!(ended, "ended at Some(Stop), 1 stop(s)");
        }
        StopBy::Signal => {
            // SIGTERM to the child process, as the supervisor stops a stage.
            let said = child::<F>(&d, "stop-run", terminate_when_waiting);
            assert_eq!(said, vec!["waiting", "ended at Some(Stop), 1 stop(s)"]);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// History and late subscribers.

fn a_subscriber_gets_everything_sent_after_it_subscribed_in_order<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = link::<F, CommandMsg>(&d, Service::Command);
    let sent: Vec<_> = (1..=10).map(command).collect();
    for m in &sent {
        l.tx.send(m).unwrap();
    }
    assert_eq!(receive(&mut l, sent.len()), sent);
}

fn a_sender_finds_a_subscriber_that_came_after_it<F: Factory>() {
    let d = Domain::new::<F>();
    // Heartbeats keep no history, so only what a send delivers arrives.
    let mut l = link_late::<F, HeartbeatMsg>(&d, Service::Heartbeat, &[]);
    l.tx.send(&heartbeat(1)).unwrap();
    let (want, why) = match F::CAPS.discovery {
        Discovery::OnSend => (vec![1], "found at the send"),
        Discovery::OnRefresh(why) => {
            l.tx.refresh();
            l.tx.send(&heartbeat(2)).unwrap();
            (vec![2], why)
        }
    };
    assert_eq!(seqs(&receive(&mut l, 1)), want, "{why}");
}

fn a_late_subscriber_gets_the_last_message<F: Factory>() {
    let d = Domain::new::<F>();
    let sent: Vec<_> = (1..=3).map(command).collect();
    let mut l = link_late::<F, CommandMsg>(&d, Service::Command, &sent);
    assert_eq!(history::<F>(Service::Command), 1);
    assert_eq!(late(&mut l, 1), vec![command(3)]);
}

fn a_late_subscriber_gets_the_detection_history<F: Factory>() {
    let d = Domain::new::<F>();
    let sent = Service::Detection.history() as u64 + 3;
    let before: Vec<_> = (1..=sent).map(detection).collect();
    let mut l = link_late::<F, DetectionMsg>(&d, Service::Detection, &before);
    let kept = history::<F>(Service::Detection);
    let want: Vec<u64> = (sent + 1 - kept as u64..=sent).collect();
    assert_eq!(seqs(&late(&mut l, kept)), want);
}

fn a_late_subscriber_gets_no_heartbeat_history<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = link_late::<F, HeartbeatMsg>(&d, Service::Heartbeat, &[heartbeat(1)]);
    assert_eq!(history::<F>(Service::Heartbeat), 0);
    let old = late(&mut l, 0);
    // Connected all the same: the next heartbeat arrives.
    l.tx.send(&heartbeat(2)).unwrap();
    let new = late(&mut l, 1);
    assert_eq!((seqs(&old), seqs(&new)), (vec![], vec![2]));
}

fn a_late_subscriber_gets_the_last_slice<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = frame_link_late::<F>(&d, |tx| {
        send_frame(tx, 1, 100);
        send_frame(tx, 2, 200);
    });
    assert_eq!(history::<F>(Service::Frame), 1);
    let (header, payload) = until(&mut l.w, || {
        l.tx.refresh();
        let s = l.rx.try_recv().unwrap()?;
        Some((*s.header(), s.payload().to_vec()))
    });
    assert_eq!((header, payload), (frame_header(2, 200), pattern(2, 200)));
}

// ---------------------------------------------------------------------------------------------
// Slices.

fn slice_header_and_bytes_round_trip<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = frame_link::<F>(&d);
    send_frame(&mut l.tx, 5, MAX_LEN);
    let (header, payload) = until(&mut l.w, || {
        let s = l.rx.try_recv().unwrap()?;
        Some((*s.header(), s.payload().to_vec()))
    });
    assert_eq!(header, frame_header(5, MAX_LEN));
    assert!(payload == pattern(5, MAX_LEN), "the bytes differ");
}

fn slice_f64_bit_patterns_round_trip<F: Factory>() {
    let d = Domain::new::<F>();
    let (mut a, mut b) = (F::open(&d, "a"), F::open(&d, "b"));
    let mut w = a.waiter().unwrap();
    let mut rx = a
        .slice_receiver::<BeliefHeader, f64>(Service::Belief, &mut w)
        .unwrap();
    let mut tx = b
        .slice_sender::<BeliefHeader, f64>(Service::Belief, 16)
        .unwrap();
    let values = [
        f64::from_bits(0x7ff8_dead_beef_0001), // a NaN with a payload
        -0.0,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::MIN_POSITIVE / 3.0, // subnormal
        f64::MAX,
        -1.5,
    ];
    let header = BeliefHeader {
        particles: 7,
        dim: 1,
        ess: 2.5,
        best_row: 9,
        ..BeliefHeader::default()
    };
    let r: Result<(), ()> = tx
        .send_with(values.len(), |h, buf| {
            *h = header;
            buf.copy_from_slice(&values);
            Ok(())
        })
        .unwrap();
    r.unwrap();
    let (got_header, bits) = until(&mut w, || {
        let s = rx.try_recv().unwrap()?;
        Some((
            *s.header(),
            s.payload().iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        ))
    });
    assert_eq!(got_header, header);
    assert_eq!(bits, values.map(f64::to_bits).to_vec());
}

fn fill_gets_exactly_the_requested_length<F: Factory>() {
    let d = Domain::new::<F>();
    let mut b = F::open(&d, "b");
    let mut tx = b
        .slice_sender::<FrameHeader, u8>(Service::Frame, MAX_LEN)
        .unwrap();
    let mut lens = Vec::new();
    for len in [MAX_LEN, 1, 37] {
        let r: Result<(), ()> = tx
            .send_with(len, |_, buf| {
                lens.push(buf.len());
                Ok(())
            })
            .unwrap();
        r.unwrap();
    }
    assert_eq!(lens, vec![MAX_LEN, 1, 37]);
}

fn slices_keep_their_own_lengths<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = frame_link::<F>(&d);
    let mut got = Vec::new();
    // One at a time: the frame service queues only `Service::Frame.buffer()` frames.
    for (seq, len) in [(1, MAX_LEN), (2, 1), (3, 100)] {
        send_frame(&mut l.tx, seq, len);
        got.push(until(&mut l.w, || {
            let s = l.rx.try_recv().unwrap()?;
            Some((s.payload().len(), s.payload() == pattern(seq, len)))
        }));
    }
    assert_eq!(got, vec![(MAX_LEN, true), (1, true), (100, true)]);
}

fn a_failed_fill_sends_nothing<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = frame_link::<F>(&d);
    let failed =
        l.tx.send_with(8, |h, buf| {
            *h = frame_header(1, 8);
            buf.fill(1);
            Err("the camera failed")
        })
        .unwrap();
    send_frame(&mut l.tx, 2, 8);
    let mut got = Vec::new();
    until(&mut l.w, || {
        while let Some(s) = l.rx.try_recv().unwrap() {
            got.push(s.header().header.seq);
        }
        (!got.is_empty()).then_some(())
    });
    assert_eq!((failed, got), (Err("the camera failed"), vec![2]));
}

fn fill_writes_where_the_transport_says<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = frame_link::<F>(&d);
    let mut filled = 0usize;
    let r: Result<(), ()> =
        l.tx.send_with(MAX_LEN, |_, buf| {
            filled = buf.as_ptr() as usize;
            Ok(())
        })
        .unwrap();
    r.unwrap();
    let received = until(&mut l.w, || {
        Some(l.rx.try_recv().unwrap()?.payload().as_ptr() as usize)
    });
    match F::CAPS.fill {
        Fill::SharedMemory => {
            let segment = mapping_of(filled).unwrap_or_default();
            let ours = format!("/dev/shm/{}", d.cfg.prefix);
            assert!(segment.starts_with(&ours), "filled in {segment:?}");
        }
        Fill::SharedBuffer => assert_eq!(received, filled),
        Fill::Copied(why) => assert_ne!(received, filled, "copied: {why}"),
    }
}

fn a_slice_longer_than_the_maximum_is_refused<F: Factory>() {
    let d = Domain::new::<F>();
    let mut b = F::open(&d, "b");
    let mut tx = b
        .slice_sender::<FrameHeader, u8>(Service::Frame, MAX_LEN)
        .unwrap();
    let r = tx.send_with(MAX_LEN + 1, |_, _| Ok::<(), ()>(()));
    assert!(matches!(r, Err(PortError::Ipc { .. })), "{r:?}");
}

// ---------------------------------------------------------------------------------------------
// Limits.

/// Makes `limit + 1` ports with `make`: where the transport enforces limits, the last one is
/// refused; where it has none, it is not. (The ports live until the end.)
fn one_beyond<F: Factory, P>(limit: usize, mut make: impl FnMut() -> Result<P, PortError>) {
    let mut made = Vec::new();
    let mut refused = 0;
    for _ in 0..=limit {
        match make() {
            Ok(p) => made.push(p),
            Err(_) => refused += 1,
        }
    }
    match F::CAPS.port_limits {
        PortLimits::Enforced => assert_eq!((made.len(), refused), (limit, 1)),
        PortLimits::None(why) => assert_eq!((made.len(), refused), (limit + 1, 0), "{why}"),
    }
}

fn publishers_beyond_the_service_limit<F: Factory>() {
    let d = Domain::new::<F>();
    let mut b = F::open(&d, "b");
    one_beyond::<F, _>(Service::Command.max_publishers(), || {
        b.sender::<CommandMsg>(Service::Command)
    });
}

fn subscribers_beyond_the_service_limit<F: Factory>() {
    let d = Domain::new::<F>();
    let mut a = F::open(&d, "a");
    let mut w = a.waiter().unwrap();
    one_beyond::<F, _>(Service::Command.max_subscribers(), || {
        a.receiver::<CommandMsg>(Service::Command, &mut w)
    });
}

fn a_full_queue<F: Factory>() {
    let d = Domain::new::<F>();
    let mut l = link::<F, CommandMsg>(&d, Service::Command);
    let buffer = Service::Command.buffer() as u64;
    let sent = buffer + 4;
    for seq in 1..=sent {
        l.tx.send(&command(seq)).unwrap();
    }
    let (want, why): (Vec<u64>, _) = match F::CAPS.queue {
        Queue::DropsOldest => ((sent - buffer + 1..=sent).collect(), "drops the oldest"),
        Queue::Lossless(why) => ((1..=sent).collect(), why),
    };
    assert_eq!(seqs(&receive(&mut l, want.len())), want, "{why}");
}

// ---------------------------------------------------------------------------------------------
// Quiet receivers, types, cleanliness.

fn a_quiet_receiver_is_drained_when_its_owner_wakes<F: Factory>() {
    let d = Domain::new::<F>();
    let (mut a, mut b) = (F::open(&d, "a"), F::open(&d, "b"));
    let mut w = a.waiter().unwrap();
    let mut cmd = a.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
    let mut arm = a
        .quiet_receiver::<ArmStateMsg>(Service::ArmState, &mut w)
        .unwrap();
    let mut arm_tx = b.sender::<ArmStateMsg>(Service::ArmState).unwrap();
    let mut cmd_tx = b.sender::<CommandMsg>(Service::Command).unwrap();
    arm_tx.send(&arm_state(1)).unwrap();
    cmd_tx.send(&command(1)).unwrap();
    assert_eq!(w.wait(LONG).unwrap(), Wake::Ready);
    assert_eq!(
        (drain(&mut cmd), drain(&mut arm)),
        (vec![command(1)], vec![arm_state(1)])
    );
}

fn a_quiet_receiver_wakes_as_the_transport_says<F: Factory>() {
    let d = Domain::new::<F>();
    let (mut a, mut b) = (F::open(&d, "a"), F::open(&d, "b"));
    let mut w = a.waiter().unwrap();
    let _cmd = a.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
    let mut arm = a
        .quiet_receiver::<ArmStateMsg>(Service::ArmState, &mut w)
        .unwrap();
    let mut arm_tx = b.sender::<ArmStateMsg>(Service::ArmState).unwrap();
    arm_tx.send(&arm_state(1)).unwrap();
    match F::CAPS.quiet {
        Quiet::Silent => assert_eq!(w.wait(SHORT).unwrap(), Wake::Timeout),
        Quiet::Wakes(why) => assert_eq!(w.wait(LONG).unwrap(), Wake::Ready, "{why}"),
    }
    assert_eq!(drain(&mut arm), vec![arm_state(1)]);
}

/// A port of another message type on a service gives a [`PortError`] (when it is made, when
/// it sends, or when the receiver reads), never a wrong value.
fn a_port_of_another_type_is_refused<F: Factory>() {
    let d = Domain::new::<F>();
    let (mut a, mut b) = (F::open(&d, "a"), F::open(&d, "b"));
    let mut w = a.waiter().unwrap();
    let mut rx = a.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
    let refused = match b.sender::<HeartbeatMsg>(Service::Command) {
        Err(e) => format!("made: {e}"),
        Ok(mut tx) => match tx.send(&heartbeat(1)) {
            Err(e) => format!("sent: {e}"),
            Ok(()) => until(&mut w, || match rx.try_recv() {
                Err(e) => Some(format!("received: {e}")),
                Ok(Some(m)) => panic!("a heartbeat read as a command: {m:?}"),
                Ok(None) => None,
            }),
        },
    };
    assert!(!refused.is_empty());
}

fn nothing_stays_in_dev_shm<F: Factory>() {
    let d = Domain::new::<F>();
    {
        let mut l = frame_link::<F>(&d);
        send_frame(&mut l.tx, 1, 10);
        until(&mut l.w, || l.rx.try_recv().unwrap().map(|_| ()));
    }
    F::teardown(&d);
    assert_eq!(d.shm_leftovers(), Vec::<String>::new());
}

// ---------------------------------------------------------------------------------------------
// Across processes: the parent's side.

fn a_late_subscriber_in_another_process_gets_the_last_message<F: Factory>() {
    let d = Domain::new::<F>();
    let mut b = F::open(&d, "parent");
    let mut tx = b.sender::<CommandMsg>(Service::Command).unwrap();
    tx.send(&command(1)).unwrap();
    tx.send(&command(2)).unwrap();
    // The publisher lets the late subscriber (in the child) have its history when it
    // refreshes, as a stage does when idle.
    let said = child::<F>(&d, "late-command", |_, _| tx.refresh());
    assert_eq!(said, vec![format!("got {:?}", command(2))]);
}

fn a_slice_reaches_another_process_intact<F: Factory>() {
    let d = Domain::new::<F>();
    let mut b = F::open(&d, "parent");
    let mut tx = b
        .slice_sender::<FrameHeader, u8>(Service::Frame, MAX_LEN)
        .unwrap();
    send_frame(&mut tx, 3, MAX_LEN);
    let said = child::<F>(&d, "frame", |_, _| tx.refresh());
    assert_eq!(
        said,
        vec![format!("frame {:?} intact", frame_header(3, MAX_LEN))]
    );
}

// ---------------------------------------------------------------------------------------------
// Across processes: the child's side.

/// The child role `role` of transport `F`, in its parent's domain; says what it saw on
/// stdout, in lines that start with `child: `.
fn child_role<F: Factory>(role: &str) {
    let d = Domain::of_parent();
    let mut a = F::open(&d, "child");
    let mut w = a.waiter().unwrap();
    match role {
        "late-command" => {
            let mut rx = a.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
            let m = until(&mut w, || rx.try_recv().unwrap());
            println!("child: got {m:?}");
        }
        "frame" => {
            let mut rx = a
                .slice_receiver::<FrameHeader, u8>(Service::Frame, &mut w)
                .unwrap();
            let (h, intact) = until(&mut w, || {
                let s = rx.try_recv().unwrap()?;
                let h = *s.header();
                Some((h, s.payload() == pattern(h.header.seq, h.width as usize)))
            });
            println!(
                "child: frame {h:?} {}",
                if intact { "intact" } else { "damaged" }
            );
        }
        "stop-wait" | "stop-run" => {
            let _rx = a.receiver::<CommandMsg>(Service::Command, &mut w).unwrap();
            // A first wait installs the transport's signal handling before the parent is
            // told to signal.
            assert_eq!(w.wait(Duration::ZERO).unwrap(), Wake::Timeout);
            if role == "stop-wait" {
                let me = nix::sys::pthread::pthread_self();
                let signaller = std::thread::spawn(move || {
                    // Most likely while the waiter sleeps; before, it must see the stop too.
                    std::thread::sleep(Duration::from_millis(50));
                    nix::sys::pthread::pthread_kill(me, nix::sys::signal::Signal::SIGTERM).unwrap();
                });
                println!("child: woke {:?}", w.wait(LONG).unwrap());
                signaller.join().unwrap();
            } else {
                println!("child: waiting");
                println!("child: {}", run_until_stopped(&mut w));
            }
        }
        _ => panic!("no child role {role:?}"),
    }
}

/// The child process of the cross-process tests (they run it; run alone it fails).
#[test]
#[ignore = "the child process of the cross-process tests, which run it"]
fn child_process() {
    let spec = std::env::var(ENV_CHILD)
        .unwrap_or_else(|_| panic!("{ENV_CHILD} is unset: this test is a child role"));
    let (transport, role) = spec.split_once('/').unwrap();
    match transport {
        "ipc" => child_role::<IpcF>(role),
        "uds" => child_role::<UdsF>(role),
        "memcpy" => child_role::<MemcpyF>(role),
        _ => panic!("no transport {transport:?} across processes"),
    }
}

// ---------------------------------------------------------------------------------------------
// The tests: every behaviour for every transport.

/// One `#[test]` per behaviour in a module per transport.
macro_rules! conformance {
    ($($module:ident: $factory:ty),* $(,)?) => {$(
        mod $module {
            use super::*;
            behaviours!($factory;
                a_notification_wakes_the_waiter,
                a_waiter_wakes_for_any_of_its_receivers,
                an_idle_waiter_times_out,
                a_drained_waiter_sleeps_until_the_next_message,
                run_calls_the_body_for_every_wake,
                a_stop_request_wakes_a_waiting_waiter,
                a_stop_request_ends_run,
                a_subscriber_gets_everything_sent_after_it_subscribed_in_order,
                a_sender_finds_a_subscriber_that_came_after_it,
                a_late_subscriber_gets_the_last_message,
                a_late_subscriber_gets_the_detection_history,
                a_late_subscriber_gets_no_heartbeat_history,
                a_late_subscriber_gets_the_last_slice,
                slice_header_and_bytes_round_trip,
                slice_f64_bit_patterns_round_trip,
                fill_gets_exactly_the_requested_length,
                slices_keep_their_own_lengths,
                a_failed_fill_sends_nothing,
                fill_writes_where_the_transport_says,
                a_slice_longer_than_the_maximum_is_refused,
                publishers_beyond_the_service_limit,
                subscribers_beyond_the_service_limit,
                a_full_queue,
                a_quiet_receiver_is_drained_when_its_owner_wakes,
                a_quiet_receiver_wakes_as_the_transport_says,
                a_port_of_another_type_is_refused,
                nothing_stays_in_dev_shm,
            );
        }
    )*};
}

/// The behaviours of transports whose ports connect processes.
macro_rules! across_processes {
    ($($module:ident: $factory:ty),* $(,)?) => {$(
        mod $module {
            use super::*;
            behaviours!($factory;
                a_late_subscriber_in_another_process_gets_the_last_message,
                a_slice_reaches_another_process_intact,
            );
        }
    )*};
}

macro_rules! behaviours {
    ($factory:ty; $($behaviour:ident),* $(,)?) => {$(
        #[test]
        fn $behaviour() {
            super::$behaviour::<$factory>();
        }
    )*};
}

conformance! {
    ipc: IpcF,
    inproc: BusF,
    uds: UdsF,
    memcpy: MemcpyF,
}

/// Between two processes (a bus lives in one, so it has none of these).
mod processes {
    use super::*;
    across_processes! {
        ipc: IpcF,
        uds: UdsF,
        memcpy: MemcpyF,
    }
}
