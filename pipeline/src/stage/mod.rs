//! The stage contract: one trait, [`Stage`], that each of the five stages of the loop
//! implements, and that the one loop of [`crate::host`] serves over any [`Transport`]: in a
//! process of its own (`aod run`), as a thread (`aod run --in-process`), or in lock step with
//! the other four in one thread ([`crate::lockstep`]: the study).
//!
//! A stage reads one message type ([`Stage::In`]) and publishes one ([`Stage::Out`]); the
//! host receives, checks the schema version, hands the message to [`Stage::step`], and
//! publishes what the stage emits through [`Emit`], writing the header (sequence number,
//! receive and send stamps) itself. After each new input the host asks for the stage's
//! [`Stage::checkpoint`] and hands it to the run's [`Store`] before the stage acts again; a
//! restarted stage is [`Stage::restore`]d from it. The wire types turn into the stages'
//! types and back in [`crate::msg::convert`], beside the messages.
//!
//! | stage | in | out | logic ([`aod_stages::stage`]) | state |
//! |---|---|---|---|---|
//! | [`arm::Arm`] | [`CommandMsg`] | [`ArmStateMsg`] | `ArmStage` | the last accepted command |
//! | [`capture::Capture`] | [`ArmStateMsg`] | [`FrameHeader`] + pixels | `CaptureStage` | — |
//! | [`detect::Detect`] | [`FrameHeader`] + pixels | [`DetectionMsg`] | `DetectStage` | — |
//! | [`estimate::Estimate`] | [`DetectionMsg`] | [`BeliefHeader`] + particles | `EstimateStage` | the filter |
//! | [`plan::Plan`] | [`BeliefHeader`] + particles | [`CommandMsg`] | `PlanStage` | — |
//!
//! ```
//! use aod_pipeline::stage::{Stage, Wire};
//! use aod_pipeline::stage::plan::Plan;
//! use aod_pipeline::port::Service;
//! assert_eq!(<<Plan as Stage>::In as Wire>::SERVICE, Service::Belief);
//! assert_eq!(<<Plan as Stage>::Out as Wire>::SERVICE, Service::Command);
//! ```

pub mod arm;
pub mod capture;
pub mod detect;
pub mod estimate;
pub mod plan;

use crate::fault::Injector;
use crate::msg::{
    ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, Header, HeartbeatMsg,
    Message, StageId,
};
use crate::port::{Element, Payload, PortError, Service};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::time::Duration;
use tracing::warn;

/// A message of the loop as the host handles it: the service it travels on, and the slice
/// that follows it, if any.
pub trait Wire: Message + Payload {
    /// The service.
    const SERVICE: Service;
    /// Whether a `[Elem]` slice follows the message (a frame's pixels, a belief's particles).
    const SLICE: bool;
    /// The slice's element (`u8`, unused, when [`Wire::SLICE`] is false).
    type Elem: Element;
}

macro_rules! wire {
    ($t:ty, $service:expr, $slice:expr, $elem:ty) => {
        impl Wire for $t {
            const SERVICE: Service = $service;
            const SLICE: bool = $slice;
            type Elem = $elem;
        }
    };
}
wire!(ArmStateMsg, Service::ArmState, false, u8);
wire!(FrameHeader, Service::Frame, true, u8);
wire!(DetectionMsg, Service::Detection, false, u8);
wire!(BeliefHeader, Service::Belief, true, f64);
wire!(CommandMsg, Service::Command, false, u8);

/// Where a stage publishes its output: the host writes the header, the stage the rest.
pub trait Emit<M: Wire> {
    /// Publishes one message of step `step` that follows `upstream` (the input it answers,
    /// whose timing it carries on; `None` starts a step afresh) with a slice of `len`
    /// elements (0 for a message without one). The header is set before `fill` runs:
    /// sequence number `seq_of(step)`, this stage's receive stamp (unless `upstream`
    /// carries one already), and the send stamp once `fill` returns; `fill` writes the
    /// other fields and the slice in place. `Ok(Err(e))`: `fill` failed, nothing was sent.
    fn emit<E>(
        &mut self,
        upstream: Option<&Header>,
        step: u64,
        len: usize,
        fill: impl FnOnce(&mut M, &mut [M::Elem]) -> Result<(), E>,
    ) -> Result<Result<(), E>, PortError>;
}

/// What the host lends a stage for one step: the fault injector, the time the input was
/// received, and the counters its heartbeat reports.
pub struct Cx<'a> {
    /// The stage's fault injector (crashes, hangs, delays; frame and detection faults).
    pub faults: &'a Injector,
    /// When the input was received (0 outside [`Stage::step`]).
    pub recv_ns: u64,
    beat: &'a mut HeartbeatMsg,
}

impl<'a> Cx<'a> {
    /// A context over these counters.
    pub(crate) fn new(faults: &'a Injector, recv_ns: u64, beat: &'a mut HeartbeatMsg) -> Self {
        Cx {
            faults,
            recv_ns,
            beat,
        }
    }

    /// The input of step `step` is new and handled: counted, and the step's planned
    /// disruptions (crash, hang, delay) happen now.
    pub fn handled(&mut self, step: u64) {
        self.beat.processed += 1;
        self.beat.last_step = step;
        self.faults.disrupt(step);
    }

    /// An output went out.
    pub fn sent(&mut self) {
        self.beat.sent += 1;
    }

    /// The input is refused (malformed); said once, counted.
    pub fn refuse(&mut self, stage: StageId, what: &str, why: impl std::fmt::Display) {
        self.beat.refused += 1;
        warn!(stage = stage.name(), "refused {what}: {why}");
    }

    /// The stage's logic (or its hardware) failed; said once, counted.
    pub fn error(&mut self, stage: StageId, why: impl std::fmt::Display) {
        self.beat.errors += 1;
        warn!(stage = stage.name(), "{why}");
    }

    /// One frame's detector time split, summed into the heartbeat.
    pub fn timed(&mut self, t: &aod_stages::yolo::Timings) {
        let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        let b = &mut *self.beat;
        b.timed += 1;
        b.pre_ns = b.pre_ns.saturating_add(ns(t.pre));
        b.infer_ns = b.infer_ns.saturating_add(ns(t.infer));
        b.post_ns = b.post_ns.saturating_add(ns(t.post));
    }
}

/// One stage of the loop (see the module docs).
pub trait Stage {
    /// Who it is: its name in logs and heartbeats, its slot in the message stamps.
    const ID: StageId;
    /// The message it reads.
    type In: Wire;
    /// The message it publishes.
    type Out: Wire;
    /// What it checkpoints (`()` for a stage that keeps nothing across a restart).
    type State: Serialize + DeserializeOwned + Send + 'static;

    /// The slice length of every output (0 for a message without one): the frame's bytes,
    /// the belief's particle values and weights.
    fn out_len(&self) -> usize {
        0
    }

    /// Handles one input whose schema version the host has checked: decodes it, refuses it
    /// (through `cx`) or ignores it (a replay), or steps the logic, and publishes at most one
    /// output through `out`. Only a port's failure is an error: the loop then ends.
    fn step(
        &mut self,
        input: &Self::In,
        slice: &[<Self::In as Wire>::Elem],
        out: &mut impl Emit<Self::Out>,
        cx: &mut Cx<'_>,
    ) -> Result<(), PortError>;

    /// Called after every drain of the input, and when it asked to be: the arm sends its
    /// accepted move and polls its robot here. Returns how soon it wants to be called again
    /// (`None`: when the next input or heartbeat is due).
    fn tick(
        &mut self,
        _out: &mut impl Emit<Self::Out>,
        _cx: &mut Cx<'_>,
    ) -> Result<Option<Duration>, PortError> {
        Ok(None)
    }

    /// The state to keep, when the last step changed it (`None`: nothing new to keep). The
    /// host stores it before the stage acts again, so a restarted stage resumes from it.
    fn checkpoint(&mut self) -> Option<Self::State> {
        None
    }

    /// Resumes from a checkpoint of an earlier process of this run; `Err` says why it
    /// cannot (the stage then starts afresh).
    fn restore(&mut self, _state: Self::State) -> Result<(), String> {
        Ok(())
    }
}

/// Where a stage's checkpoints are kept (the run directory, [`crate::resume`]).
pub trait Store<S>: Send {
    /// The newest checkpoint, if there is one.
    fn load(&self) -> Option<S>;
    /// Keeps `state` as the newest checkpoint (errors are logged: a lost checkpoint only
    /// means a restarted stage resumes from further back).
    fn save(&mut self, state: S);
}

/// Restores `stage` from `store`'s newest checkpoint, if any; a checkpoint the stage cannot
/// take is logged and passed over.
pub fn resume<S: Stage>(stage: &mut S, store: Option<&dyn Store<S::State>>) {
    let Some(state) = store.and_then(|s| s.load()) else {
        return;
    };
    if let Err(e) = stage.restore(state) {
        warn!(
            stage = S::ID.name(),
            "checkpoint not taken ({e}): starting afresh"
        );
    }
}
