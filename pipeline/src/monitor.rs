//! What the supervisor (or the in-process loop) learns from listening to the services:
//! live progress, hop latencies, counters, and the run's [`Summary`].
//!
//! Hop latency is the transport time of a hop, `recv(stage) − sent(upstream)`, taken from
//! the headers: every stage copies the upstream's stamps and adds its own, so the last
//! command of a step carries the arm → capture → detect → estimate → plan chain, and the
//! next arm state carries plan → arm. End to end is frame capture → command sent.
//!
//! Every output names a hop by [`Hop::name`] (`arm_to_capture`, ..., `end_to_end`), and every
//! latency is recorded by [`Histograms::record`], here and in `aod bench`.
//!
//! ```
//! use aod_pipeline::monitor::{Histograms, Hop};
//! use aod_pipeline::msg::StageId;
//! assert_eq!(Hop::ending_at(StageId::Detect).name(), "capture_to_detect");
//! let mut h = Histograms::new();
//! h.record(Hop::EndToEnd, 1_500);
//! assert_eq!(h.get(Hop::EndToEnd).map(|h| h.len()), Some(1));
//! ```

use crate::msg::{
    ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, Header, HeartbeatMsg, StageId,
};
use aod_stages::domain::Cell;
use aod_stages::stage::StopReason;
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One line of live progress, after each belief.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// The step.
    pub step: u64,
    /// Where the measurement was taken.
    pub viewpoint: Cell,
    /// The measured confidence (`None`: a miss).
    pub confidence: Option<f64>,
    /// The estimated best viewpoint.
    pub best: Cell,
    /// Its predicted confidence.
    pub best_confidence: f64,
    /// Effective sample size of the belief.
    pub ess: f64,
}

impl std::fmt::Display for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = match self.confidence {
            Some(c) => format!("{c:7.3}"),
            None => "   miss".into(),
        };
        write!(
            f,
            "step {:3}  viewpoint {:<18} confidence {c}  best {:<18} ({:.3})  ESS {:.0}",
            self.step,
            self.viewpoint.to_string(),
            self.best.to_string(),
            self.best_confidence,
            self.ess
        )
    }
}

/// A hop of the loop, or a figure made of the stamps of a whole step; one name each, in every
/// output (the run summary, the bench's JSON and tables).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Hop {
    /// Arm state sent → received by capture.
    ArmToCapture,
    /// Frame sent → received by detect.
    CaptureToDetect,
    /// Detection sent → received by estimate.
    DetectToEstimate,
    /// Belief sent → received by plan.
    EstimateToPlan,
    /// Command sent → received by the arm.
    PlanToArm,
    /// Frame capture started → command sent.
    EndToEnd,
    /// End to end less the camera's readout and the detector's processing (`aod bench` only).
    Overhead,
}

impl Hop {
    /// Every hop: the five of the loop in loop order, then end to end and overhead.
    pub const ALL: [Hop; 7] = [
        Hop::ArmToCapture,
        Hop::CaptureToDetect,
        Hop::DetectToEstimate,
        Hop::EstimateToPlan,
        Hop::PlanToArm,
        Hop::EndToEnd,
        Hop::Overhead,
    ];

    /// The hops a command carries the stamps of, in loop order (plan → arm is in the next
    /// arm state).
    pub const IN_COMMAND: [Hop; 4] = [
        Hop::ArmToCapture,
        Hop::CaptureToDetect,
        Hop::DetectToEstimate,
        Hop::EstimateToPlan,
    ];

    /// The name in every output: a JSON key, so `snake_case`.
    pub const fn name(self) -> &'static str {
        match self {
            Hop::ArmToCapture => "arm_to_capture",
            Hop::CaptureToDetect => "capture_to_detect",
            Hop::DetectToEstimate => "detect_to_estimate",
            Hop::EstimateToPlan => "estimate_to_plan",
            Hop::PlanToArm => "plan_to_arm",
            Hop::EndToEnd => "end_to_end",
            Hop::Overhead => "overhead",
        }
    }

    /// The hop that ends at stage `to` (its upstream's send → its receive).
    pub const fn ending_at(to: StageId) -> Hop {
        match to {
            StageId::Capture => Hop::ArmToCapture,
            StageId::Detect => Hop::CaptureToDetect,
            StageId::Estimate => Hop::DetectToEstimate,
            StageId::Plan => Hop::EstimateToPlan,
            StageId::Arm => Hop::PlanToArm,
        }
    }

    /// The stage a loop hop ends at (`None` for end to end and overhead).
    pub const fn stage(self) -> Option<StageId> {
        match self {
            Hop::ArmToCapture => Some(StageId::Capture),
            Hop::CaptureToDetect => Some(StageId::Detect),
            Hop::DetectToEstimate => Some(StageId::Estimate),
            Hop::EstimateToPlan => Some(StageId::Plan),
            Hop::PlanToArm => Some(StageId::Arm),
            Hop::EndToEnd | Hop::Overhead => None,
        }
    }
}

impl std::fmt::Display for Hop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Frame capture started → command sent, nanoseconds, from a command's header (`None` when
/// either stamp is missing or the clock went backwards).
pub fn end_to_end_ns(h: &Header) -> Option<u64> {
    let sent = h.stamp(StageId::Plan).sent_ns;
    (h.capture_ns > 0 && sent >= h.capture_ns).then(|| sent - h.capture_ns)
}

/// HDR histograms of latencies in nanoseconds, one per key (1 ns .. 60 s at 3 significant
/// figures; a longer latency counts as 60 s).
#[derive(Clone)]
pub struct Histograms<K> {
    map: BTreeMap<K, Histogram<u64>>,
}

impl<K: Ord + Copy> Default for Histograms<K> {
    fn default() -> Self {
        Self::new()
    }
}

impl<K: Ord + Copy> Histograms<K> {
    /// No latencies yet.
    pub fn new() -> Self {
        Histograms {
            map: BTreeMap::new(),
        }
    }

    /// Adds `other`'s latencies to these, key by key (the same case run again, pooled).
    pub fn absorb(&mut self, other: &Histograms<K>) {
        use std::collections::btree_map::Entry;
        for (k, h) in &other.map {
            match self.map.entry(*k) {
                Entry::Vacant(e) => {
                    e.insert(h.clone());
                }
                // The same bounds on both sides, so every value fits.
                Entry::Occupied(e) => e.into_mut().add(h).unwrap_or(()),
            }
        }
    }

    /// Records one latency of `key` (0 counts as 1 ns, the histogram's floor).
    pub fn record(&mut self, key: K, ns: u64) {
        use std::collections::btree_map::Entry;
        let h = match self.map.entry(key) {
            Entry::Occupied(e) => e.into_mut(),
            // Valid bounds, so this never fails.
            Entry::Vacant(e) => match Histogram::new_with_bounds(1, 60_000_000_000, 3) {
                Ok(h) => e.insert(h),
                Err(_) => return,
            },
        };
        h.saturating_record(ns.max(1));
    }

    /// The histogram of `key`, if anything was recorded.
    pub fn get(&self, key: K) -> Option<&Histogram<u64>> {
        self.map.get(&key)
    }

    /// Every recorded key and its histogram, in key order.
    pub fn iter(&self) -> impl Iterator<Item = (K, &Histogram<u64>)> {
        self.map.iter().map(|(k, h)| (*k, h))
    }
}

impl Histograms<Hop> {
    /// The hops a command's header carries: [`Hop::IN_COMMAND`] and end to end.
    pub fn record_command(&mut self, h: &Header) {
        for hop in Hop::IN_COMMAND {
            if let Some(ns) = hop.stage().and_then(|to| h.hop_ns(to)) {
                self.record(hop, ns);
            }
        }
        if let Some(ns) = end_to_end_ns(h) {
            self.record(Hop::EndToEnd, ns);
        }
    }

    /// The hop an arm state's header carries: plan → arm.
    pub fn record_arm_state(&mut self, h: &Header) {
        if let Some(ns) = h.hop_ns(StageId::Arm) {
            self.record(Hop::PlanToArm, ns);
        }
    }
}

/// Latency figures of one hop, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Samples.
    pub count: u64,
}

/// A viewpoint in the summary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Viewpoint {
    /// Elevation row.
    pub row: u8,
    /// Azimuth column.
    pub col: u8,
    /// Elevation, degrees.
    pub elevation_deg: f64,
    /// Azimuth, degrees.
    pub azimuth_deg: f64,
}

impl From<Cell> for Viewpoint {
    fn from(c: Cell) -> Self {
        Viewpoint {
            row: c.row,
            col: c.col,
            elevation_deg: c.elevation_deg(),
            azimuth_deg: c.azimuth_deg(),
        }
    }
}

/// The result of a run (`aod run --json` writes it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Whether the measured confidence reached the threshold.
    pub reached: bool,
    /// `reached`, `step_limit`, or `incomplete`.
    pub stop: String,
    /// Measurements taken.
    pub steps: u64,
    /// The viewpoint of every measurement, in order.
    pub trajectory: Vec<Viewpoint>,
    /// The last measured confidence (`null` when the last measurement was a miss).
    pub final_confidence: Option<f64>,
    /// The estimated best viewpoint at the end.
    pub estimated_best: Option<Viewpoint>,
    /// Per hop, by [`Hop::name`]: `arm_to_capture`, `capture_to_detect`,
    /// `detect_to_estimate`, `estimate_to_plan`, `plan_to_arm`, and `end_to_end` (capture →
    /// command sent).
    pub latency_us: BTreeMap<String, Latency>,
    /// Processing deadline overruns, all stages.
    pub deadline_misses: u64,
    /// Deadline overruns per stage.
    pub deadline_misses_by_stage: BTreeMap<String, u64>,
    /// Detections the detect stage published, as this monitor received them (distinct
    /// sequence numbers, rejected ones excluded).
    pub detections_produced: u64,
    /// Detections the estimator applied (from its last belief).
    pub detections_applied: u64,
    /// Messages refused by the stages (foreign schema, malformed).
    pub refused: u64,
    /// Stage restarts by the supervisor.
    pub restarts: u64,
    /// Supervision and fault figures (restarts per stage, faults, commands, events).
    #[serde(flatten)]
    pub faults: crate::fault::FaultFigures,
    /// The real-time settings that were in force (`[rt]`, after the fallbacks).
    pub rt: crate::rt::InForce,
    /// Where the detector's time went, mean per frame (`null`: the detector reported no
    /// split, e.g. the oracle).
    pub detector_ms: Option<DetectorSplit>,
    /// A mission resumed by a later supervisor (`aod run --run-dir`): the measurements
    /// already taken each time it resumed. The trajectory and the detection, command,
    /// restart and fault figures are the whole mission's; the latencies, deadline misses and
    /// refusals are the last supervisor's.
    pub resumed_after: Vec<u64>,
}

/// What a supervisor hands the next one of a mission ([`Monitor::carried`],
/// [`Monitor::resume`]): the counts that no stage keeps, as of its last step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Carried {
    /// Stage restarts.
    pub restarts: u64,
    /// Stage restarts per stage.
    pub restarts_by_stage: BTreeMap<String, u64>,
    /// Motion commands seen (distinct sequence numbers).
    pub commands_sent: u64,
    /// The last command's sequence number (motion or stop).
    pub last_command_seq: u64,
    /// Commands the arm reported executed.
    pub commands_executed: u64,
    /// The last executed command's sequence number.
    pub last_executed_seq: u64,
    /// Motion commands outside the workspace.
    pub out_of_workspace_commands: u64,
    /// Protective stops cleared without an operator.
    pub protective_stops_recovered: Vec<crate::fault::RecoveredStop>,
    /// The supervision events.
    pub events: Vec<crate::fault::Event>,
    /// The measurements taken each time the mission resumed.
    pub resumed_after: Vec<u64>,
}

/// The detector's time per frame, milliseconds, mean over the frames the detect stage's
/// heartbeats counted: letterbox into the input tensor, inference, decode + NMS.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DetectorSplit {
    /// Pre-processing (letterbox from the frame into the input tensor).
    pub pre: f64,
    /// Inference (the ONNX Runtime session).
    pub infer: f64,
    /// Post-processing (decode + NMS).
    pub post: f64,
    /// Frames these means are over.
    pub frames: u64,
}

/// What the monitor saw of one detection.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Seen {
    /// A measurement: where it was taken (when the cell is valid) and its confidence
    /// (`None`: a miss).
    Measurement(Option<Cell>, Option<f64>),
    /// One the estimator refuses (not a measurement).
    Rejected,
}

/// Collects what the services carry.
pub struct Monitor {
    hops: Histograms<Hop>,
    /// Every detection received, by sequence number: the source of `detections_produced`,
    /// the trajectory and the final confidence.
    detections: BTreeMap<u64, Seen>,
    last_belief: u64,
    last_command: u64,
    last_arm: u64,
    produced: u64,
    applied: u64,
    best: Option<Cell>,
    stop: Option<StopReason>,
    beats: BTreeMap<(usize, u32), HeartbeatMsg>,
    /// Stage restarts, counted by the supervisor.
    pub restarts: u64,
    /// The real-time settings in force for the run (set by the supervisor).
    pub rt: crate::rt::InForce,
    /// Supervision and fault figures; the supervisor fills in what it knows.
    pub faults: crate::fault::FaultFigures,
    /// Commands outside this workspace are counted in `faults.out_of_workspace_commands`.
    pub workspace: Option<aod_stages::stage::arm::Workspace>,
    /// When each stage process (by pid) last sent a heartbeat.
    pub beat_at: BTreeMap<u32, std::time::Instant>,
    last_executed: u64,
    /// A protective stop being cleared by the arm's driver: its step and the arm's stamp.
    clearing_since: Option<(u64, u64)>,
    resumed_after: Vec<u64>,
}

impl Default for Monitor {
    fn default() -> Self {
        Self::new()
    }
}

impl Monitor {
    /// An empty monitor.
    pub fn new() -> Self {
        Monitor {
            hops: Histograms::new(),
            detections: BTreeMap::new(),
            last_belief: 0,
            last_command: 0,
            last_arm: 0,
            produced: 0,
            applied: 0,
            best: None,
            stop: None,
            beats: BTreeMap::new(),
            restarts: 0,
            rt: Default::default(),
            faults: Default::default(),
            workspace: None,
            beat_at: BTreeMap::new(),
            last_executed: 0,
            clearing_since: None,
            resumed_after: Vec::new(),
        }
    }

    /// What the next supervisor of this mission starts from.
    pub fn carried(&self) -> Carried {
        let f = &self.faults;
        Carried {
            restarts: self.restarts,
            restarts_by_stage: f.restarts_by_stage.clone(),
            commands_sent: f.commands_sent,
            last_command_seq: self.last_command,
            commands_executed: f.commands_executed,
            last_executed_seq: self.last_executed,
            out_of_workspace_commands: f.out_of_workspace_commands,
            protective_stops_recovered: f.protective_stops_recovered.clone(),
            events: f.events.clone(),
            resumed_after: self.resumed_after.clone(),
        }
    }

    /// Resumes a mission: the detections its estimators handled (their checkpoint's
    /// history, exact to the last one), what its last supervisor carried, and the last
    /// command the arm accepted for motion (`arm_seq`: commands after the carried ones that
    /// the arm took count as sent and executed: the planner will not send them again, and the
    /// restarted arm announces only the last).
    pub fn resume(
        &mut self,
        history: &[crate::stage::estimate::Handled],
        carried: Carried,
        arm_seq: Option<u64>,
    ) {
        for h in history {
            let seen = if h.rejected {
                self.faults.detections_rejected += 1;
                Seen::Rejected
            } else {
                self.produced += 1;
                Seen::Measurement(
                    Cell::new(usize::from(h.row), usize::from(h.col)),
                    h.detected.then_some(h.confidence),
                )
            };
            self.detections.insert(h.seq, seen);
        }
        self.applied = history.iter().filter(|h| !h.rejected).count() as u64;
        // The estimator sends the belief of its last detection once more after a restart:
        // the progress line and the estimated best come from it.
        self.last_belief = history.last().map_or(0, |h| h.seq.saturating_sub(1));
        let f = &mut self.faults;
        self.restarts = carried.restarts;
        f.restarts_by_stage = carried.restarts_by_stage;
        f.commands_sent = carried.commands_sent;
        self.last_command = carried.last_command_seq;
        if let Some(arm) = arm_seq.filter(|&a| a > self.last_command) {
            f.commands_sent += arm - self.last_command;
            self.last_command = arm;
        }
        f.commands_executed = carried.commands_executed;
        self.last_executed = carried.last_executed_seq;
        // The arm executes every command it accepted, in order, and announces only where it
        // stands after a restart: those after the carried ones count as executed.
        if let Some(arm) = arm_seq.filter(|&a| a > self.last_executed) {
            f.commands_executed += arm - self.last_executed;
            self.last_executed = arm;
        }
        f.out_of_workspace_commands = carried.out_of_workspace_commands;
        f.protective_stops_recovered = carried.protective_stops_recovered;
        f.events = carried.events;
        self.resumed_after = carried.resumed_after;
        self.resumed_after
            .push(self.produced + f.detections_rejected);
    }

    /// A detection was received. Each sequence number counts once: a detection replayed
    /// from the service's history, or published again by a restarted detect stage, carries
    /// the number of the one already seen.
    pub fn on_detection(&mut self, d: &DetectionMsg) {
        if d.header.check().is_err() || self.detections.contains_key(&d.header.seq) {
            return;
        }
        let seen = if aod_stages::sensor::Measurement::try_from(d).is_err() {
            // The estimator rejects it: not a measurement.
            self.faults.detections_rejected += 1;
            Seen::Rejected
        } else {
            self.produced += 1;
            Seen::Measurement(
                Cell::new(usize::from(d.row), usize::from(d.col)),
                (d.detected == 1).then_some(d.confidence),
            )
        };
        self.detections.insert(d.header.seq, seen);
    }

    /// The measurements received, in sequence order.
    fn measurements(&self) -> impl Iterator<Item = (Option<Cell>, Option<f64>)> + '_ {
        self.detections.values().filter_map(|s| match s {
            Seen::Measurement(cell, confidence) => Some((*cell, *confidence)),
            Seen::Rejected => None,
        })
    }

    /// A belief was published; returns the progress line it makes.
    pub fn on_belief(&mut self, b: &BeliefHeader) -> Option<Progress> {
        if b.header.check().is_err() || b.header.seq <= self.last_belief {
            return None;
        }
        self.last_belief = b.header.seq;
        // The estimator's own count; what was produced is what this monitor received.
        self.applied = b.detections_applied;
        let viewpoint = Cell::new(usize::from(b.row), usize::from(b.col))?;
        let best = Cell::new(usize::from(b.best_row), usize::from(b.best_col))?;
        self.best = Some(best);
        Some(Progress {
            step: b.header.step,
            viewpoint,
            confidence: (b.detected == 1).then_some(b.confidence),
            best,
            best_confidence: b.best_confidence,
            ess: b.ess,
        })
    }

    /// A command was published.
    pub fn on_command(&mut self, c: &CommandMsg) {
        if c.header.check().is_err() {
            return;
        }
        // The end of the loop whatever its number: a supervisor that resumes a mission whose
        // last one saw the stop command (and died before the end) sees it again, planned anew.
        if let Some(stop) = StopReason::from_code(c.stop)
            && stop != StopReason::Continue
        {
            self.stop = Some(stop);
        }
        if c.header.seq <= self.last_command {
            return;
        }
        self.last_command = c.header.seq;
        if StopReason::from_code(c.stop) == Some(StopReason::Continue) {
            self.faults.commands_sent += 1;
            if let Some(w) = &self.workspace
                && w.check(&aod_stages::pose::TcpPose(c.pose)).is_err()
            {
                self.faults.out_of_workspace_commands += 1;
            }
        }
        self.hops.record_command(&c.header);
    }

    /// An arm state was published.
    pub fn on_arm_state(&mut self, a: &ArmStateMsg) {
        // Safety code 100: a protective stop the arm's driver clears by itself
        // (`on_protective_stop = "recover"`), not a halt; the next normal state ends it.
        let clearing = crate::msg::convert::safety_code(aod_stages::robot::SafetyStatus::Clearing);
        if a.header.check().is_ok() && a.safety == clearing {
            if self.clearing_since.is_none() {
                self.clearing_since = Some((a.header.step, a.header.stamp(StageId::Arm).sent_ns));
            }
        } else if a.header.check().is_ok() && a.safety == 1 {
            if let Some((step, since)) = self.clearing_since.take() {
                let now = a.header.stamp(StageId::Arm).sent_ns;
                self.faults
                    .protective_stops_recovered
                    .push(crate::fault::RecoveredStop {
                        step,
                        cleared_after_s: now.saturating_sub(since) as f64 / 1e9,
                    });
            }
        } else if a.header.check().is_ok() && self.faults.safety_stop.is_none() {
            self.faults.safety_stop = Some(format!(
                "{:?}",
                aod_stages::robot::SafetyStatus::from_code(a.safety)
            ));
        }
        if a.header.check().is_ok() && a.settled == 1 && a.last_command_seq > self.last_executed {
            self.last_executed = a.last_command_seq;
            self.faults.commands_executed += 1;
        }
        if a.header.check().is_err() || a.header.seq <= self.last_arm {
            return;
        }
        self.last_arm = a.header.seq;
        self.hops.record_arm_state(&a.header);
    }

    /// A heartbeat arrived.
    pub fn on_heartbeat(&mut self, h: &HeartbeatMsg) {
        if h.header.check().is_ok() {
            self.beat_at.insert(h.pid, std::time::Instant::now());
            self.beats.insert((h.header.stage as usize, h.pid), *h);
        }
    }

    /// Why the loop ended, once its last command was seen.
    pub fn stop(&self) -> Option<StopReason> {
        self.stop
    }

    /// Detections received so far (distinct sequence numbers, rejected ones excluded).
    pub fn detections(&self) -> u64 {
        self.produced
    }

    /// The stages (by index) that have sent a heartbeat.
    pub fn alive_stages(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self.beats.keys().map(|k| k.0).collect();
        v.dedup();
        v
    }

    /// The summary so far.
    pub fn summary(&self) -> Summary {
        let latency_us = self
            .hops
            .iter()
            .map(|(hop, h)| {
                let us = |ns: u64| ns as f64 / 1000.0;
                (
                    hop.name().to_string(),
                    Latency {
                        p50: us(h.value_at_quantile(0.5)),
                        p99: us(h.value_at_quantile(0.99)),
                        max: us(h.max()),
                        count: h.len(),
                    },
                )
            })
            .collect();
        let mut by_stage = BTreeMap::new();
        let mut refused = 0;
        let mut split = [0u64; 4];
        for ((stage, _), b) in &self.beats {
            if *stage == StageId::Detect.index() {
                // One beat per detect process (a restarted one starts counting afresh).
                split[0] += b.timed;
                split[1] += b.pre_ns;
                split[2] += b.infer_ns;
                split[3] += b.post_ns;
            }
            let name = StageId::from_index(*stage).map_or("unknown", |s| s.name());
            *by_stage.entry(name.to_string()).or_insert(0) += b.deadline_misses;
            refused += b.refused;
        }
        Summary {
            reached: self.stop == Some(StopReason::Reached),
            stop: match self.stop {
                Some(StopReason::Reached) => "reached",
                Some(StopReason::StepLimit) => "step_limit",
                _ => "incomplete",
            }
            .into(),
            steps: self.produced,
            trajectory: self
                .measurements()
                .filter_map(|(cell, _)| cell.map(Into::into))
                .collect(),
            final_confidence: self.measurements().last().and_then(|(_, c)| c),
            estimated_best: self.best.map(Into::into),
            latency_us,
            deadline_misses: by_stage.values().sum(),
            deadline_misses_by_stage: by_stage,
            detections_produced: self.produced,
            detections_applied: self.applied,
            refused,
            restarts: self.restarts,
            faults: self.faults.clone(),
            rt: self.rt.clone(),
            detector_ms: (split[0] > 0).then(|| {
                let ms = |ns: u64| ns as f64 / 1e6 / split[0] as f64;
                DetectorSplit {
                    pre: ms(split[1]),
                    infer: ms(split[2]),
                    post: ms(split[3]),
                    frames: split[0],
                }
            }),
            resumed_after: self.resumed_after.clone(),
        }
    }
}

impl Summary {
    /// The human-readable summary (`aod run` prints it to stdout).
    pub fn render(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "result: {} after {} steps (final measured confidence {})",
            if self.reached {
                "target reached"
            } else {
                self.stop.as_str()
            },
            self.steps,
            self.final_confidence
                .map_or("miss".to_string(), |c| format!("{c:.3}"))
        );
        let traj: Vec<String> = self
            .trajectory
            .iter()
            .map(|v| format!("({:.0},{:.0})", v.elevation_deg, v.azimuth_deg))
            .collect();
        let _ = writeln!(s, "trajectory (elevation°, azimuth°): {}", traj.join(" "));
        if let Some(b) = self.estimated_best {
            let _ = writeln!(
                s,
                "estimated best viewpoint: e {:.0}°, a {:.0}°",
                b.elevation_deg, b.azimuth_deg
            );
        }
        let _ = writeln!(
            s,
            "detections: {} produced, {} applied; deadline misses: {}; refused: {}; restarts: {}",
            self.detections_produced,
            self.detections_applied,
            self.deadline_misses,
            self.refused,
            self.restarts
        );
        let recovered = &self.faults.protective_stops_recovered;
        if !recovered.is_empty() {
            let each: Vec<String> = recovered
                .iter()
                .map(|r| format!("step {} in {:.1} s", r.step, r.cleared_after_s))
                .collect();
            let _ = writeln!(
                s,
                "protective stops recovered without an operator: {} ({})",
                recovered.len(),
                each.join(", ")
            );
        }
        if !self.resumed_after.is_empty() {
            let each: Vec<String> = self.resumed_after.iter().map(u64::to_string).collect();
            let _ = writeln!(
                s,
                "resumed by a later supervisor {} time(s), after {} measurement(s)",
                self.resumed_after.len(),
                each.join(", ")
            );
        }
        let _ = writeln!(s, "real-time settings: {}", self.rt.describe());
        for w in &self.rt.fallbacks {
            let _ = writeln!(s, "  fell back: {w}");
        }
        if let Some(d) = self.detector_ms {
            let _ = writeln!(
                s,
                "detector (mean of {} frames): pre {:.3} ms, infer {:.2} ms, post {:.3} ms",
                d.frames, d.pre, d.infer, d.post
            );
        }
        let _ = writeln!(s, "latency (µs)          p50        p99        max   count");
        for k in Hop::ALL.map(Hop::name) {
            if let Some(l) = self.latency_us.get(k) {
                let _ = writeln!(
                    s,
                    "  {k:<18} {:>10.1} {:>10.1} {:>10.1} {:>7}",
                    l.p50, l.p99, l.max, l.count
                );
            }
        }
        s
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn detection(seq: u64, row: u8, col: u8, confidence: Option<f64>) -> DetectionMsg {
        DetectionMsg {
            header: Header::next(None, StageId::Detect, seq, seq - 1),
            row,
            col,
            detected: u8::from(confidence.is_some()),
            confidence: confidence.unwrap_or(0.0),
            ..DetectionMsg::default()
        }
    }

    pub(crate) fn belief(
        seq: u64,
        last_detection_seq: u64,
        detections_applied: u64,
    ) -> BeliefHeader {
        BeliefHeader {
            header: Header::next(None, StageId::Estimate, seq, seq - 1),
            last_detection_seq,
            detections_applied,
            ..BeliefHeader::default()
        }
    }

    /// The command of `step` (seq `step + 1`) whose stamps make the hops and the stages'
    /// processing times different lengths, ns: arm → capture 50, capture → detect 100,
    /// detect → estimate 50, estimate → plan 50, end to end 1 400; processing capture 150,
    /// detect 100, estimate 650, plan 350 (also the bench's tests).
    pub(crate) fn stamped_command(step: u64) -> CommandMsg {
        let mut h = Header::next(None, StageId::Plan, step + 1, step);
        h.capture_ns = 1_000;
        let stamps = [
            (0, 900),
            (950, 1_100),
            (1_200, 1_300),
            (1_350, 2_000),
            (2_050, 2_400),
        ];
        for (s, (recv, sent)) in StageId::ALL.into_iter().zip(stamps) {
            h.stamp_mut(s).recv_ns = recv;
            h.stamp_mut(s).sent_ns = sent;
        }
        CommandMsg {
            header: h,
            ..CommandMsg::default()
        }
    }

    /// The arm state of `step` whose plan → arm hop is 30 ns.
    pub(crate) fn stamped_arm_state(step: u64) -> ArmStateMsg {
        let mut a = ArmStateMsg {
            header: Header::next(None, StageId::Arm, step + 1, step),
            ..ArmStateMsg::default()
        };
        a.header.stamp_mut(StageId::Plan).sent_ns = 2_400;
        a.header.stamp_mut(StageId::Arm).recv_ns = 2_430;
        a
    }

    #[test]
    fn every_hop_has_its_own_snake_case_name() {
        let names: std::collections::BTreeSet<&str> = Hop::ALL.map(Hop::name).into();
        assert_eq!(names.len(), Hop::ALL.len());
        for n in names {
            assert!(n.chars().all(|c| c.is_ascii_lowercase() || c == '_'), "{n}");
        }
    }

    #[test]
    fn the_hop_ending_at_a_stage_ends_at_that_stage() {
        for s in StageId::ALL {
            assert_eq!(Hop::ending_at(s).stage(), Some(s));
        }
    }

    #[test]
    fn a_command_records_the_four_hops_it_carries_and_end_to_end() {
        let mut h = Histograms::new();
        h.record_command(&stamped_command(4).header);
        let max = |hop| h.get(hop).map(|h| h.max());
        assert_eq!(max(Hop::ArmToCapture), Some(50));
        assert_eq!(max(Hop::CaptureToDetect), Some(100));
        assert_eq!(max(Hop::DetectToEstimate), Some(50));
        assert_eq!(max(Hop::EstimateToPlan), Some(50));
        assert_eq!(max(Hop::EndToEnd), Some(1_400));
        assert_eq!(max(Hop::PlanToArm), None);
    }

    #[test]
    fn an_arm_state_records_plan_to_arm() {
        let mut h = Histograms::new();
        h.record_arm_state(&stamped_arm_state(5).header);
        assert_eq!(h.get(Hop::PlanToArm).map(|h| h.max()), Some(30));
    }

    #[test]
    fn a_zero_latency_is_recorded_at_the_histograms_floor() {
        let mut h = Histograms::new();
        h.record(Hop::EndToEnd, 0);
        let e = h.get(Hop::EndToEnd).unwrap();
        assert_eq!((e.len(), e.max()), (1, 1));
    }

    #[test]
    fn detections_produced_count_the_detections_received_not_the_estimators_report() {
        let mut m = Monitor::new();
        m.on_detection(&detection(1, 2, 3, Some(0.5)));
        m.on_detection(&detection(2, 2, 4, None));
        // The estimator says it has applied up to detection 5, five in all: two of them
        // reached this monitor.
        m.on_belief(&belief(5, 5, 5));
        let s = m.summary();
        assert_eq!((s.detections_produced, s.steps, m.detections()), (2, 2, 2));
    }

    #[test]
    fn detections_applied_come_from_the_last_belief() {
        let mut m = Monitor::new();
        m.on_detection(&detection(1, 2, 3, Some(0.5)));
        m.on_belief(&belief(1, 1, 1));
        m.on_belief(&belief(2, 4, 3));
        assert_eq!(m.summary().detections_applied, 3);
    }

    #[test]
    fn a_detection_received_twice_counts_once() {
        let mut m = Monitor::new();
        let d = detection(1, 2, 3, Some(0.5));
        m.on_detection(&d);
        m.on_detection(&d);
        assert_eq!(m.summary().detections_produced, 1);
    }

    #[test]
    fn a_detection_received_after_a_later_one_still_counts() {
        let mut m = Monitor::new();
        m.on_detection(&detection(2, 2, 4, Some(0.6)));
        m.on_detection(&detection(1, 2, 3, Some(0.5)));
        let s = m.summary();
        assert_eq!(s.detections_produced, 2);
        let cols: Vec<u8> = s.trajectory.iter().map(|v| v.col).collect();
        assert_eq!(cols, [3, 4], "the trajectory is in sequence order");
        assert_eq!(s.final_confidence, Some(0.6));
    }

    #[test]
    fn a_rejected_detection_is_counted_as_rejected_not_produced() {
        let mut m = Monitor::new();
        m.on_detection(&detection(1, 2, 3, Some(f64::NAN)));
        let s = m.summary();
        assert_eq!(s.detections_produced, 0);
        assert_eq!(s.faults.detections_rejected, 1);
    }

    fn handled(seq: u64, col: u8, rejected: bool) -> crate::stage::estimate::Handled {
        crate::stage::estimate::Handled {
            seq,
            row: 2,
            col,
            detected: true,
            confidence: 0.5,
            rejected,
        }
    }

    #[test]
    fn a_resumed_monitor_keeps_the_missions_trajectory_and_adds_the_new_detections() {
        let mut m = Monitor::new();
        let history = [
            handled(1, 3, false),
            handled(2, 0, true),
            handled(3, 4, false),
        ];
        m.resume(&history, Carried::default(), Some(3));
        m.on_detection(&detection(3, 2, 4, Some(0.5)));
        m.on_detection(&detection(4, 2, 5, Some(0.7)));
        let s = m.summary();
        let cols: Vec<u8> = s.trajectory.iter().map(|v| v.col).collect();
        assert_eq!(cols, [3, 4, 5]);
        assert_eq!(
            (s.detections_produced, s.faults.detections_rejected),
            (3, 1)
        );
        assert_eq!(s.resumed_after, [3]);
    }

    #[test]
    fn a_stop_command_seen_by_the_last_supervisor_still_ends_the_resumed_one() {
        let mut m = Monitor::new();
        let carried = Carried {
            last_command_seq: 40,
            ..Carried::default()
        };
        m.resume(&[], carried, Some(39));
        let mut c = stamped_command(39);
        c.stop = 2;
        m.on_command(&c);
        assert_eq!(m.stop(), Some(StopReason::StepLimit));
    }

    #[test]
    fn commands_the_arm_took_after_the_carried_ones_count_as_sent_and_executed_once() {
        let mut m = Monitor::new();
        let carried = Carried {
            commands_sent: 4,
            last_command_seq: 5,
            commands_executed: 3,
            last_executed_seq: 4,
            ..Carried::default()
        };
        // The arm accepted command 7: commands 6 and 7 went out after the last save.
        m.resume(&[], carried, Some(7));
        let s = m.summary();
        assert_eq!((s.faults.commands_sent, s.faults.commands_executed), (6, 6));
        let c = m.carried();
        assert_eq!((c.last_command_seq, c.last_executed_seq), (7, 7));
    }

    #[test]
    fn the_last_measurement_being_a_miss_leaves_no_final_confidence() {
        let mut m = Monitor::new();
        m.on_detection(&detection(1, 2, 3, Some(0.5)));
        m.on_detection(&detection(2, 2, 4, None));
        assert_eq!(m.summary().final_confidence, None);
    }

    #[test]
    fn the_summary_keys_latencies_by_hop_name() {
        let mut m = Monitor::new();
        m.on_command(&stamped_command(4));
        let s = m.summary();
        let keys: Vec<&str> = s.latency_us.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            [
                "arm_to_capture",
                "capture_to_detect",
                "detect_to_estimate",
                "end_to_end",
                "estimate_to_plan"
            ]
        );
        assert!(
            s.render().contains("  capture_to_detect "),
            "{}",
            s.render()
        );
    }
}
