//! The stage host: the one loop that serves any [`Stage`] over any [`Transport`].
//!
//! A [`Host`] opens the stage's input and output and the heartbeat; each [`Host::turn`]
//! drains the input, checks each message's schema version, hands it to [`Stage::step`],
//! stores the stage's [`Stage::checkpoint`] when it has a new one, counts deadline overruns,
//! then calls [`Stage::tick`]. [`run`] sleeps in the transport's [`Waiter`] between turns
//! (until an input is notified, the heartbeat is due, or the stage asked to be called), beats,
//! and returns on a stop request (SIGTERM/SIGINT, or the in-process stop).
//! [`crate::lockstep`] turns five hosts in one thread instead.
//!
//! ```no_run
//! use aod_pipeline::fault::Injector;
//! use aod_pipeline::host::{self, HostTiming};
//! use aod_pipeline::inproc::Bus;
//! use aod_pipeline::msg::StageId;
//! use aod_pipeline::stage::Stage;
//! # fn serve<S: Stage>(stage: S) -> Result<(), aod_pipeline::port::PortError> {
//! let timing = HostTiming { deadline: std::time::Duration::from_millis(50),
//!                           heartbeat: std::time::Duration::from_millis(100) };
//! let faults = Injector::none(S::ID);
//! let beat = host::run(&mut Bus::new(), stage, timing, &faults, None)?;
//! println!("{} inputs handled", beat.processed);
//! # Ok(()) }
//! ```

use crate::fault::Injector;
use crate::msg::{Header, HeartbeatMsg, Message, StageId, now_ns};
use crate::port::{
    PortError, Receiver, Sender, Service, SliceReceiver, SliceSample, SliceSender, Transport,
    Waiter, Wake,
};
use crate::stage::{Cx, Emit, Stage, Store, Wire};
use aod_stages::stage::seq_of;
use std::time::{Duration, Instant};
use tracing::debug;

/// Timing of a stage host.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HostTiming {
    /// Processing budget per input; an overrun counts as a deadline miss.
    pub deadline: Duration,
    /// Heartbeat period (also the longest an idle stage sleeps).
    pub heartbeat: Duration,
}

/// A stage's input port: a fixed-size message, or a message with a slice.
pub(crate) enum Inbox<T: Transport, M: Wire> {
    Fixed(T::Rx<M>),
    Slice(T::SliceRx<M, M::Elem>),
}

impl<T: Transport, M: Wire> Inbox<T, M> {
    pub(crate) fn open(t: &mut T, waiter: &mut T::Waiter) -> Result<Self, PortError> {
        Ok(if M::SLICE {
            Inbox::Slice(t.slice_receiver(M::SERVICE, waiter)?)
        } else {
            Inbox::Fixed(t.receiver(M::SERVICE, waiter)?)
        })
    }

    /// Hands the next message and its slice to `f`, if one is waiting; the sample is
    /// released when `f` returns.
    pub(crate) fn next<R>(
        &mut self,
        f: impl FnOnce(&M, &[M::Elem]) -> R,
    ) -> Result<Option<R>, PortError> {
        Ok(match self {
            Inbox::Fixed(rx) => rx.try_recv()?.map(|m| f(&m, &[])),
            Inbox::Slice(rx) => rx.try_recv()?.map(|s| f(s.header(), s.payload())),
        })
    }
}

/// A stage's output port; it writes the headers of what the stage emits.
struct Outbox<T: Transport, M: Wire> {
    port: OutPort<T, M>,
    stage: StageId,
    /// The receive time of the input being handled (0 outside a step).
    recv_ns: u64,
}

enum OutPort<T: Transport, M: Wire> {
    Fixed(T::Tx<M>),
    Slice(T::SliceTx<M, M::Elem>),
}

impl<T: Transport, M: Wire> Outbox<T, M> {
    fn open(t: &mut T, stage: StageId, len: usize) -> Result<Self, PortError> {
        let port = if M::SLICE {
            OutPort::Slice(t.slice_sender(M::SERVICE, len)?)
        } else {
            OutPort::Fixed(t.sender(M::SERVICE)?)
        };
        Ok(Outbox {
            port,
            stage,
            recv_ns: 0,
        })
    }

    fn refresh(&mut self) {
        match &mut self.port {
            OutPort::Fixed(tx) => tx.refresh(),
            OutPort::Slice(tx) => tx.refresh(),
        }
    }
}

impl<T: Transport, M: Wire> Emit<M> for Outbox<T, M> {
    fn emit<E>(
        &mut self,
        upstream: Option<&Header>,
        step: u64,
        len: usize,
        fill: impl FnOnce(&mut M, &mut [M::Elem]) -> Result<(), E>,
    ) -> Result<Result<(), E>, PortError> {
        let (me, recv) = (self.stage, self.recv_ns);
        let write = |m: &mut M, slice: &mut [M::Elem]| {
            // A loaned sample may hold an earlier message: nothing of it may go out again.
            *m = M::default();
            let h = m.header_mut();
            *h = Header::next(upstream, me, seq_of(step), step);
            // In a step: when its input arrived. In a tick (no input): what the stage stamped
            // into `upstream` itself (the arm: when it received the command it executed).
            if recv != 0 {
                h.stamp_mut(me).recv_ns = recv;
            }
            fill(m, slice)?;
            m.header_mut().stamp_mut(me).sent_ns = now_ns();
            Ok(())
        };
        match &mut self.port {
            OutPort::Fixed(tx) => {
                let mut m = M::default();
                if let Err(e) = write(&mut m, &mut []) {
                    return Ok(Err(e));
                }
                tx.send(&m)?;
                Ok(Ok(()))
            }
            OutPort::Slice(tx) => tx.send_with(len, write),
        }
    }
}

/// A stage's heartbeat: its counters, sent every period.
struct Beat<S: Sender<HeartbeatMsg>> {
    tx: S,
    msg: HeartbeatMsg,
    every: Duration,
    next: Instant,
}

impl<S: Sender<HeartbeatMsg>> Beat<S> {
    fn until_due(&self) -> Duration {
        self.next.saturating_duration_since(Instant::now())
    }

    /// Sends the counters when the period is up (or `force`).
    fn send(&mut self, stage: StageId, force: bool) -> Result<(), PortError> {
        if !force && Instant::now() < self.next {
            return Ok(());
        }
        let m = &mut self.msg;
        let seq = m.header.seq + 1;
        m.header = Header::next(None, stage, seq, m.last_step);
        m.header.stamp_mut(stage).sent_ns = now_ns();
        self.tx.send(m)?;
        self.tx.refresh();
        self.next = Instant::now() + self.every;
        Ok(())
    }
}

/// One stage on its ports (see the module docs).
pub struct Host<'a, S: Stage, T: Transport> {
    stage: S,
    rx: Inbox<T, S::In>,
    tx: Outbox<T, S::Out>,
    beat: Beat<T::Tx<HeartbeatMsg>>,
    deadline: Duration,
    faults: &'a Injector,
    store: Option<Box<dyn Store<S::State>>>,
}

impl<'a, S: Stage, T: Transport> Host<'a, S, T> {
    /// Opens the stage's ports on `t`, its input registered with `waiter`; checkpoints go
    /// to `store`.
    pub fn open(
        t: &mut T,
        waiter: &mut T::Waiter,
        stage: S,
        timing: HostTiming,
        faults: &'a Injector,
        store: Option<Box<dyn Store<S::State>>>,
    ) -> Result<Self, PortError> {
        let rx = Inbox::open(t, waiter)?;
        let tx = Outbox::open(t, S::ID, stage.out_len())?;
        let beat = Beat {
            tx: t.sender(Service::Heartbeat)?,
            msg: HeartbeatMsg {
                pid: std::process::id(),
                ready: 1,
                ..HeartbeatMsg::default()
            },
            every: timing.heartbeat,
            next: Instant::now(),
        };
        Ok(Host {
            stage,
            rx,
            tx,
            beat,
            deadline: timing.deadline,
            faults,
            store,
        })
    }

    /// The stage.
    pub fn stage(&self) -> &S {
        &self.stage
    }

    /// The counters its heartbeat reports.
    pub fn counters(&self) -> &HeartbeatMsg {
        &self.beat.msg
    }

    /// Drains the input through the stage, then ticks it; how soon the stage wants its next
    /// tick, if sooner than its next input.
    pub fn turn(&mut self) -> Result<Option<Duration>, PortError> {
        let me = S::ID;
        let (faults, deadline) = (self.faults, self.deadline);
        loop {
            let Host {
                stage,
                rx,
                tx,
                beat,
                ..
            } = self;
            let handled = rx.next(|msg, slice| {
                let recv = now_ns();
                let before = beat.msg.processed;
                let mut cx = Cx::new(faults, recv, &mut beat.msg);
                if let Err(e) = msg.header().check() {
                    cx.refuse(me, <S::In as Wire>::SERVICE.name(), e);
                    return Ok(());
                }
                tx.recv_ns = recv;
                let stepped = stage.step(msg, slice, tx, &mut cx);
                tx.recv_ns = 0;
                stepped?;
                if beat.msg.processed > before {
                    busy(&mut beat.msg, me, recv, deadline);
                }
                Ok::<(), PortError>(())
            })?;
            match handled {
                Some(r) => r?,
                None => break,
            }
            self.keep();
        }
        let mut cx = Cx::new(self.faults, 0, &mut self.beat.msg);
        let early = self.stage.tick(&mut self.tx, &mut cx)?;
        self.keep();
        self.tx.refresh();
        Ok(early)
    }

    /// Stores the stage's new checkpoint, if it has one and the run keeps them.
    fn keep(&mut self) {
        if let Some(store) = &mut self.store
            && let Some(state) = self.stage.checkpoint()
        {
            store.save(state);
        }
    }

    /// Sends the heartbeat if it is due (or `force`); how long until the next one.
    pub fn beat(&mut self, force: bool) -> Result<Duration, PortError> {
        self.beat.send(S::ID, force)?;
        Ok(self.beat.until_due())
    }
}

/// Counts the time since `since_ns` as busy, and an overrun of `deadline` as a miss.
fn busy(c: &mut HeartbeatMsg, stage: StageId, since_ns: u64, deadline: Duration) {
    let busy = now_ns().saturating_sub(since_ns);
    c.max_busy_ns = c.max_busy_ns.max(busy);
    if u128::from(busy) > deadline.as_nanos() {
        c.deadline_misses += 1;
        debug!(
            stage = stage.name(),
            busy_us = busy / 1000,
            deadline_us = deadline.as_micros() as u64,
            "deadline missed"
        );
    }
}

/// Serves `stage` on `t` until a stop is requested: a first heartbeat (its ports are up),
/// a turn on every wake-up, a heartbeat when due, a last heartbeat on the way out. Returns
/// the last heartbeat's counters.
pub fn run<S: Stage, T: Transport>(
    t: &mut T,
    stage: S,
    timing: HostTiming,
    faults: &Injector,
    store: Option<Box<dyn Store<S::State>>>,
) -> Result<HeartbeatMsg, PortError> {
    let mut waiter = t.waiter()?;
    let mut host = Host::open(t, &mut waiter, stage, timing, faults, store)?;
    host.beat(true)?;
    waiter.run(Duration::ZERO, &mut |wake| {
        if wake == Wake::Stop {
            return Ok(None);
        }
        let early = host.turn()?;
        let due = host.beat(false)?;
        Ok(Some(early.unwrap_or(due)))
    })?;
    host.beat(true)?;
    Ok(*host.counters())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::inproc::Bus;
    use crate::msg::{BeliefHeader, DetectionMsg, SCHEMA_VERSION};
    use crate::stage::estimate::Estimate;
    use aod_stages::domain::{Cell, Hemisphere};
    use aod_stages::filter::particle::{ParticleFilter, ParticleFilterConfig};
    use aod_stages::reward::Basis;
    use aod_stages::sensor::{DetectionModel, SensorModel};
    use nalgebra::Vector3;

    fn timing() -> HostTiming {
        HostTiming {
            deadline: Duration::from_secs(1),
            heartbeat: Duration::from_millis(5),
        }
    }

    fn hemisphere() -> Hemisphere {
        Hemisphere::new(3.0, Vector3::zeros()).unwrap()
    }

    fn detection(seq: u64, schema: u32) -> DetectionMsg {
        let cell = Cell::new(5, 11).unwrap();
        let p = hemisphere().relative_position(cell);
        let mut header = Header::next(None, StageId::Detect, seq, seq - 1);
        header.schema = schema;
        DetectionMsg {
            header,
            position: [p.x, p.y, p.z],
            row: cell.row,
            col: cell.col,
            detected: 1,
            confidence: 0.3,
            ..DetectionMsg::default()
        }
    }

    fn good(seq: u64) -> DetectionMsg {
        detection(seq, SCHEMA_VERSION)
    }

    /// The estimate stage over `particles` particles, checkpointing into `store`.
    fn estimate_stage(
        particles: usize,
        store: Option<Box<dyn Store<crate::stage::estimate::Checkpoint>>>,
    ) -> Estimate {
        let cfg = ParticleFilterConfig {
            particles,
            seed: 1,
            ..ParticleFilterConfig::default()
        };
        let sensor = SensorModel {
            noise_variance: 0.5,
            detection: DetectionModel::ALWAYS,
        };
        let filter = ParticleFilter::new(&cfg, Basis::Reduced, &[(-3.0, 3.0); 6], sensor).unwrap();
        Estimate::new(filter, Basis::Reduced, hemisphere(), store)
    }

    /// Serves the estimate stage (200 particles) on its own thread, hands it `detections` in
    /// order, and collects beliefs until it sent `beliefs` (bounded); returns their headers
    /// and payloads, and its counters.
    fn estimate(
        detections: &[DetectionMsg],
        beliefs: usize,
    ) -> (Vec<(BeliefHeader, Vec<f64>)>, HeartbeatMsg) {
        let mut bus = Bus::new();
        let mut w = bus.waiter().unwrap();
        let mut rx = bus
            .slice_receiver::<BeliefHeader, f64>(Service::Belief, &mut w)
            .unwrap();
        let mut tx = bus.sender::<DetectionMsg>(Service::Detection).unwrap();
        let mut beats = bus
            .receiver::<HeartbeatMsg>(Service::Heartbeat, &mut w)
            .unwrap();
        let mut stage_bus = bus.clone();
        let handle = std::thread::spawn(move || {
            let none = Injector::none(StageId::Estimate);
            run(
                &mut stage_bus,
                estimate_stage(200, None),
                timing(),
                &none,
                None,
            )
        });
        // The stage's first heartbeat says its ports are up.
        let up = Instant::now();
        while beats.try_recv().unwrap().is_none() {
            assert!(
                up.elapsed() < Duration::from_secs(30),
                "stage never came up"
            );
            w.wait(Duration::from_millis(50)).unwrap();
        }
        for d in detections {
            tx.send(d).unwrap();
        }
        let mut got = Vec::new();
        let start = Instant::now();
        while got.len() < beliefs && start.elapsed() < Duration::from_secs(30) {
            w.wait(Duration::from_millis(50)).unwrap();
            while let Some(b) = rx.try_recv().unwrap() {
                got.push((*b.header(), b.payload().to_vec()));
            }
        }
        bus.stop();
        let counters = handle.join().unwrap().unwrap();
        (got, counters)
    }

    fn applied(got: &[(BeliefHeader, Vec<f64>)]) -> Vec<(u64, u64)> {
        got.iter()
            .map(|(h, _)| (h.last_detection_seq, h.detections_applied))
            .collect()
    }

    #[test]
    fn the_host_applies_a_repeated_detection_once() {
        let (got, c) = estimate(&[good(1), good(1), good(2)], 2);
        assert_eq!(applied(&got), [(1, 1), (2, 2)]);
        assert_eq!((c.processed, c.sent), (2, 2));
    }

    #[test]
    fn the_host_refuses_a_message_of_a_foreign_schema_and_goes_on() {
        let foreign = detection(2, SCHEMA_VERSION + 1);
        let (got, c) = estimate(&[good(1), foreign, good(3)], 2);
        assert_eq!(applied(&got), [(1, 1), (3, 2)]);
        assert_eq!(c.refused, 1);
    }

    #[test]
    fn a_detection_that_does_not_decode_is_refused_and_the_belief_goes_out_unchanged() {
        let mut bad = good(2);
        bad.confidence = f64::NAN;
        let (got, c) = estimate(&[good(1), bad, good(3)], 3);
        // Handled (numbered) but not applied; the step's belief says a miss.
        assert_eq!(applied(&got), [(1, 1), (2, 1), (3, 2)]);
        assert_eq!((got[1].0.detected, got[1].0.confidence), (0, 0.0));
        assert_eq!(c.refused, 1);
    }

    #[test]
    fn a_belief_carries_the_particles_then_weights_that_sum_to_one() {
        let (got, _) = estimate(&[good(1)], 1);
        let (_, payload) = &got[0];
        assert_eq!(payload.len(), 200 * 6 + 200);
        let weights: f64 = payload[200 * 6..].iter().sum();
        assert!((weights - 1.0).abs() < 1e-9, "{weights}");
    }

    #[test]
    fn the_host_stamps_the_receive_and_send_times_and_the_next_sequence_number() {
        let (got, _) = estimate(&[good(1)], 1);
        let h = got[0].0.header;
        let s = h.stamp(StageId::Estimate);
        assert!(s.recv_ns > 0 && s.sent_ns >= s.recv_ns, "{s:?}");
        assert_eq!((h.seq, h.step), (seq_of(0), 0));
    }

    /// A store that keeps every checkpoint in memory.
    struct Kept(std::sync::Arc<std::sync::Mutex<Vec<u64>>>);

    impl Store<crate::stage::estimate::Checkpoint> for Kept {
        fn load(&self) -> Option<crate::stage::estimate::Checkpoint> {
            None
        }
        fn save(&mut self, c: crate::stage::estimate::Checkpoint) {
            self.0.lock().unwrap().push(c.last_seq);
        }
    }

    #[test]
    fn the_estimator_stores_a_checkpoint_before_each_new_belief_and_none_after_a_replay() {
        let kept = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let stage = estimate_stage(50, Some(Box::new(Kept(kept.clone()))));
        let mut bus = Bus::new();
        let mut w = bus.waiter().unwrap();
        let none = Injector::none(StageId::Estimate);
        let mut host = Host::open(&mut bus, &mut w, stage, timing(), &none, None).unwrap();
        let mut tx = bus.sender::<DetectionMsg>(Service::Detection).unwrap();
        for d in [good(1), good(1), good(2)] {
            tx.send(&d).unwrap();
        }
        host.turn().unwrap();
        assert_eq!(*kept.lock().unwrap(), [1, 2]);
    }
}
