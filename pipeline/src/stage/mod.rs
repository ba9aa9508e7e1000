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
    /// sequence number `seq_of(step)`, this stage's receive stamp (in a step, when its input
    /// arrived; in a tick, the one `upstream` carries), and the send stamp once `fill`
    /// returns; `fill` writes the other fields and the slice in place. `Ok(Err(e))`: `fill`
    /// failed, nothing was sent.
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
    restore_from(stage, store.and_then(|s| s.load()));
}

/// Restores `stage` from `state`, if any (read from a store the stage owns itself, as the
/// estimator does); a checkpoint the stage cannot take is logged and passed over.
pub fn restore_from<S: Stage>(stage: &mut S, state: Option<S::State>) {
    let Some(state) = state else {
        return;
    };
    if let Err(e) = stage.restore(state) {
        warn!(
            stage = S::ID.name(),
            "checkpoint not taken ({e}): starting afresh"
        );
    }
}

/// Test doubles shared by the crate's tests.
#[cfg(test)]
pub(crate) mod testing {
    use aod_stages::pose::TcpPose;
    use aod_stages::robot::{ArmDriver, ArmError, ArmStatus, SafetyStatus};

    /// A robot that settles at each target at once: (its pose, the last command).
    pub(crate) struct At(pub TcpPose, pub u64);

    impl ArmDriver for At {
        fn move_to(&mut self, t: &TcpPose, seq: u64) -> Result<(), ArmError> {
            (self.0, self.1) = (*t, seq);
            Ok(())
        }
        fn poll(&mut self) -> Result<ArmStatus, ArmError> {
            Ok(ArmStatus {
                timestamp: 0.0,
                pose: self.0,
                settled: true,
                safety: SafetyStatus::Normal,
                last_command_seq: self.1,
            })
        }
    }
}

/// The conformance suite of [`Stage`]: every stage, on the one host, answers a new input with
/// one output numbered after its step, ignores the same input again (a replay after a
/// restart), and refuses an input of a foreign schema.
#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod conformance {
    use super::*;
    use crate::host::{Host, HostTiming};
    use crate::inproc::Bus;
    use crate::msg::SCHEMA_VERSION;
    use crate::port::{Sender, SliceSender, Transport};
    use aod_stages::domain::{Cell, Hemisphere};
    use aod_stages::filter::particle::{ParticleFilter, ParticleFilterConfig};
    use aod_stages::pose::TcpPose;
    use aod_stages::reward::Basis;
    use aod_stages::sensor::{DetectionModel, SensorModel};
    use aod_stages::stage::arm::{ArmStage, Workspace, viewpoint_pose};
    use aod_stages::stage::capture::{CaptureStage, FrameGeometry, SyntheticPattern};
    use aod_stages::stage::detect::{DetectStage, Oracle};
    use aod_stages::stage::plan::{PlanStage, StopRule};
    use aod_stages::stage::seq_of;
    use nalgebra::{Isometry3, Vector3};
    use std::time::Duration;

    fn hemisphere() -> Hemisphere {
        Hemisphere::new(3.0, Vector3::zeros()).unwrap()
    }

    fn cell() -> Cell {
        Cell::new(5, 11).unwrap()
    }

    fn sensor() -> SensorModel {
        SensorModel {
            noise_variance: 0.5,
            detection: DetectionModel::ALWAYS,
        }
    }

    fn geometry() -> FrameGeometry {
        FrameGeometry::new(16, 12, 69.0).unwrap()
    }

    fn filter() -> ParticleFilter {
        let cfg = ParticleFilterConfig {
            particles: 50,
            seed: 1,
            ..ParticleFilterConfig::default()
        };
        ParticleFilter::new(&cfg, Basis::Reduced, &[(-3.0, 3.0); 6], sensor()).unwrap()
    }

    fn pose() -> TcpPose {
        viewpoint_pose(&hemisphere(), cell(), &Isometry3::identity())
    }

    fn header(stage: StageId, step: u64) -> Header {
        Header::next(None, stage, seq_of(step), step)
    }

    /// Sends a message (and its slice) on the stage's input service.
    fn send<M: Wire>(bus: &mut Bus, msg: &M, slice: &[M::Elem]) {
        if M::SLICE {
            let mut tx = bus
                .slice_sender::<M, M::Elem>(M::SERVICE, slice.len())
                .unwrap();
            tx.send_with(slice.len(), |h, buf| {
                *h = *msg;
                buf.copy_from_slice(slice);
                Ok::<(), ()>(())
            })
            .unwrap()
            .unwrap();
        } else {
            bus.sender::<M>(M::SERVICE).unwrap().send(msg).unwrap();
        }
    }

    /// Every message on the stage's output service since the last call.
    fn outputs<M: Wire>(rx: &mut crate::host::Inbox<Bus, M>) -> Vec<M> {
        let mut got = Vec::new();
        while let Some(m) = rx.next(|m, _| *m).unwrap() {
            got.push(m);
        }
        got
    }

    /// Runs the suite on `stage` with `input`, a new input of step `step`.
    fn conforms<S: Stage>(stage: S, mut input: S::In, slice: &[<S::In as Wire>::Elem]) {
        // The header carries this stage's receive time of the step before (the loop's
        // headers go round): the output must carry the new one.
        input.header_mut().stamp_mut(S::ID).recv_ns = 1;
        let mut bus = Bus::new();
        let mut w = bus.waiter().unwrap();
        let mut rx = crate::host::Inbox::<Bus, S::Out>::open(&mut bus, &mut w).unwrap();
        let timing = HostTiming {
            deadline: Duration::from_secs(10),
            heartbeat: Duration::from_secs(10),
        };
        let none = Injector::none(S::ID);
        let mut host = Host::open(&mut bus, &mut w, stage, timing, &none, None).unwrap();
        host.turn().unwrap();
        // The arm announces where it stands before any command: not an answer to one.
        outputs(&mut rx);

        send(&mut bus, &input, slice);
        host.turn().unwrap();
        let got = outputs(&mut rx);
        assert_eq!(got.len(), 1, "{}: one output for a new input", S::ID);
        let h = got[0].header();
        assert_eq!(h.seq, seq_of(h.step), "{}: numbered after its step", S::ID);
        assert_eq!(h.stage as usize, S::ID.index());
        let stamp = h.stamp(S::ID);
        assert!(
            stamp.recv_ns > 1 && stamp.sent_ns >= stamp.recv_ns,
            "{}: {stamp:?}",
            S::ID
        );
        assert_eq!(host.counters().processed, 1, "{}", S::ID);

        send(&mut bus, &input, slice);
        host.turn().unwrap();
        assert!(
            outputs(&mut rx).is_empty(),
            "{}: a replay is ignored",
            S::ID
        );
        assert_eq!(host.counters().processed, 1, "{}", S::ID);

        let mut foreign = input;
        foreign.header_mut().schema = SCHEMA_VERSION + 1;
        foreign.header_mut().seq += 10;
        foreign.header_mut().step += 10;
        send(&mut bus, &foreign, slice);
        host.turn().unwrap();
        assert!(outputs(&mut rx).is_empty(), "{}: a foreign schema", S::ID);
        assert_eq!(host.counters().refused, 1, "{}", S::ID);
    }

    #[test]
    fn the_arm_stage_conforms() {
        let logic = ArmStage::new(
            Box::new(testing::At(pose(), 0)),
            Workspace::around(&hemisphere(), 0.05, Isometry3::identity()),
        );
        let cmd = CommandMsg {
            header: header(StageId::Plan, 0),
            pose: pose().0,
            ..CommandMsg::default()
        };
        conforms(arm::Arm::new(logic, Duration::ZERO), cmd, &[]);
    }

    #[test]
    fn the_capture_stage_conforms() {
        let logic = CaptureStage::new(Box::new(SyntheticPattern::new(geometry())));
        let state = ArmStateMsg {
            header: header(StageId::Arm, 0),
            pose: pose().0,
            settled: 1,
            ..ArmStateMsg::default()
        };
        conforms(capture::Capture::new(logic), state, &[]);
    }

    #[test]
    fn the_detect_stage_conforms() {
        let oracle = Oracle::new(
            aod_stages::sensor::SimulatedSensor {
                truth: aod_stages::reward::RewardModel::new(
                    Basis::Reduced,
                    vec![-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275],
                )
                .unwrap(),
                model: sensor(),
            },
            hemisphere(),
            Isometry3::identity(),
            1,
        );
        let logic = DetectStage::new(Box::new(oracle), hemisphere(), Isometry3::identity());
        let g = geometry();
        let frame = FrameHeader::rgb8_z16(header(StageId::Capture, 0), &g, pose().0);
        let pixels = vec![7u8; g.len()];
        conforms(detect::Detect::new(logic), frame, &pixels);
    }

    #[test]
    fn the_estimate_stage_conforms() {
        let p = hemisphere().relative_position(cell());
        let d = DetectionMsg {
            header: header(StageId::Detect, 0),
            position: [p.x, p.y, p.z],
            row: cell().row,
            col: cell().col,
            detected: 1,
            confidence: 0.3,
            ..DetectionMsg::default()
        };
        let stage = estimate::Estimate::new(filter(), Basis::Reduced, hemisphere(), None);
        conforms(stage, d, &[]);
    }

    #[test]
    fn the_plan_stage_conforms() {
        let planner = aod_stages::planner::build("dcee", None, 1).unwrap();
        let rule = StopRule {
            threshold: f64::INFINITY,
            max_steps: 100,
        };
        let logic = PlanStage::new(planner, hemisphere(), Basis::Reduced, 0.5, rule);
        let f = filter();
        let view = aod_stages::filter::Belief::particles(&f);
        let mut slice = view.thetas.to_vec();
        slice.extend_from_slice(view.weights);
        let belief = BeliefHeader {
            header: header(StageId::Estimate, 0),
            particles: view.weights.len() as u32,
            dim: view.dim as u32,
            row: cell().row,
            col: cell().col,
            ..BeliefHeader::default()
        };
        let stage = plan::Plan::new(logic, hemisphere(), Isometry3::identity());
        conforms(stage, belief, &slice);
    }
}
