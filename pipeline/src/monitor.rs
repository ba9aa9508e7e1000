//! What the supervisor (or the in-process loop) learns from listening to the services:
//! live progress, hop latencies, counters, and the run's [`Summary`].
//!
//! Hop latency is the transport time of a hop, `recv(stage) − sent(upstream)`, taken from
//! the headers: every stage copies the upstream's stamps and adds its own, so the last
//! command of a step carries the arm → capture → detect → estimate → plan chain, and the
//! next arm state carries plan → arm. End to end is frame capture → command sent.

use crate::msg::{ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, HeartbeatMsg, StageId};
use aod_stages::domain::Cell;
use aod_stages::stage::StopReason;
use hdrhistogram::Histogram;
use serde::Serialize;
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
    /// Per hop (`arm_to_capture`, `capture_to_detect`, `detect_to_estimate`,
    /// `estimate_to_plan`, `plan_to_arm`) and `end_to_end` (capture → command sent).
    pub latency_us: BTreeMap<String, Latency>,
    /// Processing deadline overruns, all stages.
    pub deadline_misses: u64,
    /// Deadline overruns per stage.
    pub deadline_misses_by_stage: BTreeMap<String, u64>,
    /// Detections the detect stage published.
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
}

/// Collects what the services carry.
pub struct Monitor {
    hops: BTreeMap<&'static str, Histogram<u64>>,
    last_detection: u64,
    last_belief: u64,
    last_command: u64,
    last_arm: u64,
    produced: u64,
    applied: u64,
    trajectory: Vec<Cell>,
    final_confidence: Option<f64>,
    best: Option<Cell>,
    stop: Option<StopReason>,
    beats: BTreeMap<(usize, u32), HeartbeatMsg>,
    /// Stage restarts, counted by the supervisor.
    pub restarts: u64,
    /// Supervision and fault figures; the supervisor fills in what it knows.
    pub faults: crate::fault::FaultFigures,
    /// Commands outside this workspace are counted in `faults.out_of_workspace_commands`.
    pub workspace: Option<aod_stages::stage::arm::Workspace>,
    /// When each stage process (by pid) last sent a heartbeat.
    pub beat_at: BTreeMap<u32, std::time::Instant>,
    last_executed: u64,
}

impl Default for Monitor {
    fn default() -> Self {
        Self::new()
    }
}

fn hop_name(to: StageId) -> &'static str {
    match to {
        StageId::Capture => "arm_to_capture",
        StageId::Detect => "capture_to_detect",
        StageId::Estimate => "detect_to_estimate",
        StageId::Plan => "estimate_to_plan",
        StageId::Arm => "plan_to_arm",
    }
}

impl Monitor {
    /// An empty monitor.
    pub fn new() -> Self {
        Monitor {
            hops: BTreeMap::new(),
            last_detection: 0,
            last_belief: 0,
            last_command: 0,
            last_arm: 0,
            produced: 0,
            applied: 0,
            trajectory: Vec::new(),
            final_confidence: None,
            best: None,
            stop: None,
            beats: BTreeMap::new(),
            restarts: 0,
            faults: Default::default(),
            workspace: None,
            beat_at: BTreeMap::new(),
            last_executed: 0,
        }
    }

    fn record(&mut self, hop: &'static str, ns: u64) {
        if !self.hops.contains_key(hop) {
            // 1 ns .. 60 s at 3 significant figures: valid bounds, so this never fails.
            match Histogram::new_with_bounds(1, 60_000_000_000, 3) {
                Ok(h) => {
                    self.hops.insert(hop, h);
                }
                Err(_) => return,
            }
        }
        if let Some(h) = self.hops.get_mut(hop) {
            h.saturating_record(ns.max(1));
        }
    }

    /// A detection was published.
    pub fn on_detection(&mut self, d: &DetectionMsg) {
        if d.header.check().is_err() || d.header.seq <= self.last_detection {
            return;
        }
        self.last_detection = d.header.seq;
        if crate::host::measurement(d).is_err() {
            // The estimator rejects it: not a measurement.
            self.faults.detections_rejected += 1;
            return;
        }
        self.produced += 1;
        if let Some(c) = Cell::new(usize::from(d.row), usize::from(d.col)) {
            self.trajectory.push(c);
        }
        self.final_confidence = (d.detected == 1).then_some(d.confidence);
    }

    /// A belief was published; returns the progress line it makes.
    pub fn on_belief(&mut self, b: &BeliefHeader) -> Option<Progress> {
        if b.header.check().is_err() || b.header.seq <= self.last_belief {
            return None;
        }
        self.last_belief = b.header.seq;
        self.applied = b.detections_applied;
        if b.last_detection_seq > self.last_detection {
            // Detections the estimator handled that never reached this monitor: a detect
            // process killed right after publishing takes the samples this (slower) reader
            // had not taken yet with it. They were produced all the same.
            self.produced += b.last_detection_seq - self.last_detection;
            self.last_detection = b.last_detection_seq;
        }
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
        if c.header.check().is_err() || c.header.seq <= self.last_command {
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
        for to in [
            StageId::Capture,
            StageId::Detect,
            StageId::Estimate,
            StageId::Plan,
        ] {
            if let Some(ns) = c.header.hop_ns(to) {
                self.record(hop_name(to), ns);
            }
        }
        let sent = c.header.stamp(StageId::Plan).sent_ns;
        if c.header.capture_ns > 0 && sent >= c.header.capture_ns {
            self.record("end_to_end", sent - c.header.capture_ns);
        }
        if let Some(stop) = StopReason::from_code(c.stop)
            && stop != StopReason::Continue
        {
            self.stop = Some(stop);
        }
    }

    /// An arm state was published.
    pub fn on_arm_state(&mut self, a: &ArmStateMsg) {
        if a.header.check().is_ok() && a.safety != 1 && self.faults.safety_stop.is_none() {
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
        if let Some(ns) = a.header.hop_ns(StageId::Arm) {
            self.record(hop_name(StageId::Arm), ns);
        }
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

    /// Detections seen so far.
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
            .map(|(k, h)| {
                let us = |ns: u64| ns as f64 / 1000.0;
                (
                    (*k).to_string(),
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
        for ((stage, _), b) in &self.beats {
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
            trajectory: self.trajectory.iter().map(|c| (*c).into()).collect(),
            final_confidence: self.final_confidence,
            estimated_best: self.best.map(Into::into),
            latency_us,
            deadline_misses: by_stage.values().sum(),
            deadline_misses_by_stage: by_stage,
            detections_produced: self.produced,
            detections_applied: self.applied,
            refused,
            restarts: self.restarts,
            faults: self.faults.clone(),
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
        let _ = writeln!(s, "latency (µs)          p50        p99        max   count");
        let order = [
            "arm_to_capture",
            "capture_to_detect",
            "detect_to_estimate",
            "estimate_to_plan",
            "plan_to_arm",
            "end_to_end",
        ];
        for k in order {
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
