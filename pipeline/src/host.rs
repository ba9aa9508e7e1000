//! The stage host: one loop per stage, over any [`Transport`].
//!
//! Each loop (the five share one frame, `serve`) sleeps in its [`Waiter`] until its input is
//! notified (or a heartbeat is due, or the arm needs polling while it moves), drains its
//! input, hands every message to the pure stage logic from `aod_stages::stage`, and publishes
//! the result, written in place into a loaned sample for frames and beliefs. The host stamps
//! receive and send times into the header, counts deadline overruns, refuses messages of a
//! foreign schema version, publishes a heartbeat, and returns on SIGTERM/SIGINT (or the
//! in-process stop).

use crate::fault::Injector;
use crate::msg::{
    ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, Header, HeartbeatMsg,
    MAX_DIM, StageId, now_ns,
};
use crate::port::{
    PortError, Receiver, Sender, Service, SliceReceiver, SliceSample, SliceSender, Transport,
    Waiter, Wake,
};
use aod_stages::domain::{Cell, Hemisphere};
use aod_stages::filter::ParticleView;
use aod_stages::pose::TcpPose;
use aod_stages::sensor::{Measurement, Outcome};
use aod_stages::stage::StopReason;
use aod_stages::stage::arm::{ArmStage, CommandOutcome, viewpoint_pose};
use aod_stages::stage::capture::{CaptureStage, PIXEL_FORMAT_RGB8_Z16};
use aod_stages::stage::detect::{DetectStage, FrameView};
use aod_stages::stage::estimate::{Applied, EstimateStage};
use aod_stages::stage::plan::PlanStage;
use nalgebra::{Isometry3, Vector3};
use std::time::{Duration, Instant};
use tracing::{debug, info, trace, warn};

/// Timing of a stage host.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HostTiming {
    /// Processing budget per input; an overrun counts as a deadline miss.
    pub deadline: Duration,
    /// Heartbeat period (also the longest an idle stage sleeps).
    pub heartbeat: Duration,
}

/// What a stage did, as its heartbeat reports it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Inputs processed.
    pub processed: u64,
    /// Outputs sent.
    pub sent: u64,
    /// Inputs whose processing overran the deadline.
    pub deadline_misses: u64,
    /// Inputs refused (foreign schema, malformed).
    pub refused: u64,
    /// Errors of the stage logic.
    pub errors: u64,
    /// Step of the last input.
    pub last_step: u64,
    /// Worst processing time, nanoseconds.
    pub max_busy_ns: u64,
    /// The detector's split, summed over the frames it was reported for.
    pub detector: DetectorTotals,
}

/// The detector's time split, summed: what the detect stage's heartbeat carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DetectorTotals {
    /// Frames counted.
    pub frames: u64,
    /// Pre-processing, nanoseconds.
    pub pre_ns: u64,
    /// Inference, nanoseconds.
    pub infer_ns: u64,
    /// Post-processing, nanoseconds.
    pub post_ns: u64,
}

impl DetectorTotals {
    /// Adds one frame's split.
    pub fn add(&mut self, t: &aod_stages::yolo::Timings) {
        let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        self.frames += 1;
        self.pre_ns = self.pre_ns.saturating_add(ns(t.pre));
        self.infer_ns = self.infer_ns.saturating_add(ns(t.infer));
        self.post_ns = self.post_ns.saturating_add(ns(t.post));
    }
}

struct Beat<S: Sender<HeartbeatMsg>> {
    tx: S,
    stage: StageId,
    seq: u64,
    every: Duration,
    next: Instant,
}

impl<S: Sender<HeartbeatMsg>> Beat<S> {
    fn new(tx: S, stage: StageId, every: Duration) -> Self {
        Beat {
            tx,
            stage,
            seq: 0,
            every,
            next: Instant::now(),
        }
    }

    fn until_due(&self) -> Duration {
        self.next.saturating_duration_since(Instant::now())
    }

    fn send(&mut self, c: &Counters, force: bool) -> Result<(), PortError> {
        if !force && Instant::now() < self.next {
            return Ok(());
        }
        self.seq += 1;
        let mut header = Header::next(None, self.stage, self.seq, c.last_step);
        header.stamp_mut(self.stage).sent_ns = now_ns();
        self.tx.send(&HeartbeatMsg {
            header,
            pid: std::process::id(),
            ready: 1,
            processed: c.processed,
            sent: c.sent,
            deadline_misses: c.deadline_misses,
            refused: c.refused,
            errors: c.errors,
            last_step: c.last_step,
            max_busy_ns: c.max_busy_ns,
            timed: c.detector.frames,
            pre_ns: c.detector.pre_ns,
            infer_ns: c.detector.infer_ns,
            post_ns: c.detector.post_ns,
        })?;
        self.tx.refresh();
        self.next = Instant::now() + self.every;
        Ok(())
    }
}

impl Counters {
    fn busy(&mut self, stage: StageId, since_ns: u64, deadline: Duration) {
        let busy = now_ns().saturating_sub(since_ns);
        self.max_busy_ns = self.max_busy_ns.max(busy);
        if u128::from(busy) > deadline.as_nanos() {
            self.deadline_misses += 1;
            debug!(
                stage = stage.name(),
                busy_us = busy / 1000,
                deadline_us = deadline.as_micros() as u64,
                "deadline missed"
            );
        }
    }

    fn refuse(&mut self, stage: StageId, what: &str, why: impl std::fmt::Display) {
        self.refused += 1;
        warn!(stage = stage.name(), "refused {what}: {why}");
    }
}

/// The frame of every stage loop: a first heartbeat; on every wake-up but the stop, `turn`
/// (drain and handle the input, refresh the outputs), then the heartbeat if one is due; a
/// last heartbeat on the way out. `turn` may ask to be woken before the next heartbeat is
/// due (the arm polls its driver while it moves).
fn serve<W: Waiter, S: Sender<HeartbeatMsg>>(
    waiter: &mut W,
    beat: &mut Beat<S>,
    turn: &mut dyn FnMut(&mut Counters) -> Result<Option<Duration>, PortError>,
) -> Result<Counters, PortError> {
    let mut c = Counters::default();
    beat.send(&c, true)?;
    waiter.run(Duration::ZERO, &mut |wake| {
        if wake == Wake::Stop {
            return Ok(None);
        }
        let early = turn(&mut c)?;
        beat.send(&c, false)?;
        Ok(Some(early.unwrap_or_else(|| beat.until_due())))
    })?;
    beat.send(&c, true)?;
    Ok(c)
}

/// The sequence number of a loop message: one message per service and step, so `step + 1`.
/// Derived from the step (not counted), a stage that restarts mid-run continues the sequence,
/// and a replayed message (history after a restart) has the number of the original, which
/// the receiver recognises as applied already.
pub fn seq_of(step: u64) -> u64 {
    step.saturating_add(1)
}

fn cell_of(row: u8, col: u8) -> Option<Cell> {
    Cell::new(usize::from(row), usize::from(col))
}

/// The controller's code of a safety status (UR numbering).
fn safety_code(s: aod_stages::robot::SafetyStatus) -> i32 {
    use aod_stages::robot::SafetyStatus as S;
    match s {
        S::Normal => 1,
        S::Reduced => 2,
        S::ProtectiveStop => 3,
        S::Recovery => 4,
        S::SafeguardStop => 5,
        S::SystemEmergencyStop => 6,
        S::RobotEmergencyStop => 7,
        S::Violation => 8,
        S::Fault => 9,
        S::Unknown(c) => c,
    }
}

/// The arm stage's loop. `poll` is how often the driver is polled while moving.
pub fn run_arm<T: Transport>(
    t: &mut T,
    mut logic: ArmStage,
    timing: HostTiming,
    faults: &Injector,
    poll: Duration,
) -> Result<Counters, PortError> {
    let me = StageId::Arm;
    let mut waiter = t.waiter()?;
    let mut rx = t.receiver::<CommandMsg>(Service::Command, &mut waiter)?;
    let mut tx = t.sender::<ArmStateMsg>(Service::ArmState)?;
    let mut beat = Beat::new(t.sender(Service::Heartbeat)?, me, timing.heartbeat);
    // A restarted arm stage continues at the step after the last command it accepted (its
    // first state is that step's), and never executes that command again.
    let mut step = logic.last_seq();
    let mut upstream: Option<Header> = None;
    let mut stop_reported = false;
    serve(&mut waiter, &mut beat, &mut |c| {
        while let Some(cmd) = rx.try_recv()? {
            let recv = now_ns();
            if let Err(e) = cmd.header.check() {
                c.refuse(me, "command", e);
                continue;
            }
            let Some(stop) = StopReason::from_code(cmd.stop) else {
                c.refuse(me, "command", format!("unknown stop code {}", cmd.stop));
                continue;
            };
            if cmd.header.seq <= logic.last_seq() {
                // A replay from the history after a restart: already handled.
                trace!(seq = cmd.header.seq, "old command ignored");
                continue;
            }
            c.processed += 1;
            c.last_step = cmd.header.step;
            faults.disrupt(cmd.header.step);
            // Robot faults go to the driver through the injector's `RobotFaults`.
            faults.actions(cmd.header.step);
            match logic.command(cmd.header.seq, &TcpPose(cmd.pose), stop) {
                Ok(CommandOutcome::Moving) => {
                    let mut h = cmd.header;
                    h.stamp_mut(me).recv_ns = recv;
                    upstream = Some(h);
                    step = cmd.header.step + 1;
                }
                Ok(CommandOutcome::Held) => {
                    info!(
                        stage = me.name(),
                        step = cmd.header.step,
                        "run ended ({stop:?}); holding"
                    );
                }
                Err(e) => {
                    c.errors += 1;
                    warn!(
                        stage = me.name(),
                        "command {}: {e}; holding", cmd.header.seq
                    );
                }
            }
            c.busy(me, recv, timing.deadline);
        }
        // Commands first (their receive time is the hop's end), then the driver.
        match logic.poll() {
            Ok(Some(status)) => {
                let mut header = Header::next(upstream.as_ref(), me, seq_of(step), step);
                header.capture_ns = 0;
                for s in [StageId::Capture, StageId::Detect, StageId::Estimate] {
                    *header.stamp_mut(s) = Default::default();
                }
                header.stamp_mut(me).sent_ns = now_ns();
                tx.send(&ArmStateMsg {
                    header,
                    pose: status.pose.0,
                    settled: u8::from(status.settled),
                    _pad: [0; 3],
                    safety: 1,
                    last_command_seq: status.last_command_seq,
                })?;
                c.sent += 1;
                trace!(step, "arm settled");
            }
            Ok(None) => {}
            Err(aod_stages::robot::ArmError::SafetyStop(s)) => {
                // Reported once, then held: the arm never moves again by itself; an operator
                // clears the stop (and the run is started again).
                if !stop_reported {
                    stop_reported = true;
                    c.errors += 1;
                    tracing::error!(
                        stage = me.name(),
                        step,
                        "the robot is in a safety stop ({s:?}): holding until an operator clears it"
                    );
                    let mut header = Header::next(upstream.as_ref(), me, seq_of(step), step);
                    header.stamp_mut(me).sent_ns = now_ns();
                    tx.send(&ArmStateMsg {
                        header,
                        pose: Default::default(),
                        settled: 0,
                        _pad: [0; 3],
                        safety: safety_code(s),
                        last_command_seq: logic.last_seq(),
                    })?;
                }
            }
            Err(e) => {
                c.errors += 1;
                warn!(stage = me.name(), "driver: {e}; holding");
            }
        }
        tx.refresh();
        // A command may have started a move: poll the driver until it settles.
        Ok(logic.is_moving().then_some(poll))
    })
}

/// The capture stage's loop.
pub fn run_capture<T: Transport>(
    t: &mut T,
    mut logic: CaptureStage,
    timing: HostTiming,
    faults: &Injector,
) -> Result<Counters, PortError> {
    let me = StageId::Capture;
    let g = logic.geometry();
    let mut waiter = t.waiter()?;
    let mut rx = t.receiver::<ArmStateMsg>(Service::ArmState, &mut waiter)?;
    let mut tx = t.slice_sender::<FrameHeader, u8>(Service::Frame, g.len())?;
    let mut beat = Beat::new(t.sender(Service::Heartbeat)?, me, timing.heartbeat);
    serve(&mut waiter, &mut beat, &mut |c| {
        while let Some(state) = rx.try_recv()? {
            let recv = now_ns();
            if let Err(e) = state.header.check() {
                c.refuse(me, "arm state", e);
                continue;
            }
            let step = state.header.step;
            if !logic.wants(step, state.settled == 1) {
                continue;
            }
            c.processed += 1;
            c.last_step = step;
            faults.disrupt(step);
            let fa = faults.actions(step);
            let pose = TcpPose(state.pose);
            let next = seq_of(step);
            let result = tx.send_with(g.len(), |h, buf| {
                let captured_ns = now_ns();
                let frame = logic.capture(step, &pose, buf)?;
                // Injected faults: a black frame (RGB zero), a lost frame (all zero: the
                // camera delivered nothing; an empty frame keeps the loop going and is
                // detected as a miss).
                if fa.dropped {
                    buf.fill(0);
                } else if fa.black {
                    buf[..g.rgb_len()].fill(0);
                }
                let mut header = Header::next(Some(&state.header), me, next, step);
                header.capture_ns = captured_ns;
                header.stamp_mut(me).recv_ns = recv;
                header.stamp_mut(me).sent_ns = now_ns();
                *h = FrameHeader::rgb8_z16(header, &frame.geometry, pose.0);
                Ok::<(), aod_stages::stage::capture::CaptureError>(())
            })?;
            match result {
                Ok(()) => {
                    c.sent += 1;
                }
                Err(e) => {
                    c.errors += 1;
                    warn!(stage = me.name(), "capture failed: {e}");
                }
            }
            c.busy(me, recv, timing.deadline);
        }
        tx.refresh();
        Ok(None)
    })
}

/// Checks a received frame against its header; returns the view on success.
fn frame_view<'a>(h: &FrameHeader, payload: &'a [u8]) -> Result<FrameView<'a>, String> {
    if h.pixel_format != PIXEL_FORMAT_RGB8_Z16 {
        return Err(format!("unknown pixel format {}", h.pixel_format));
    }
    let (w, ht) = (h.width as usize, h.height as usize);
    let rgb_len = (h.stride as usize).checked_mul(ht);
    let depth_len = w.checked_mul(ht).and_then(|n| n.checked_mul(2));
    let (Some(rgb_len), Some(depth_len)) = (rgb_len, depth_len) else {
        return Err("frame size overflows".into());
    };
    if (h.stride as usize) < w * 3
        || h.depth_offset as usize != rgb_len
        || payload.len() != rgb_len + depth_len
    {
        return Err(format!(
            "{}x{} stride {} depth at {}: does not match a payload of {} bytes",
            h.width,
            h.height,
            h.stride,
            h.depth_offset,
            payload.len()
        ));
    }
    let [fx, fy, cx, cy] = h.intrinsics;
    let (rgb, depth) = payload.split_at(rgb_len);
    Ok(FrameView {
        geometry: aod_stages::stage::capture::FrameGeometry {
            width: h.width,
            height: h.height,
            depth_scale: h.depth_scale,
            intrinsics: aod_stages::stage::capture::Intrinsics { fx, fy, cx, cy },
        },
        pose: TcpPose(h.pose),
        step: h.header.step,
        rgb,
        depth,
    })
}

/// The detect stage's loop.
pub fn run_detect<T: Transport>(
    t: &mut T,
    mut logic: DetectStage,
    timing: HostTiming,
    faults: &Injector,
) -> Result<Counters, PortError> {
    let me = StageId::Detect;
    let mut waiter = t.waiter()?;
    let mut rx = t.slice_receiver::<FrameHeader, u8>(Service::Frame, &mut waiter)?;
    let mut tx = t.sender::<DetectionMsg>(Service::Detection)?;
    let mut beat = Beat::new(t.sender(Service::Heartbeat)?, me, timing.heartbeat);
    serve(&mut waiter, &mut beat, &mut |c| {
        while let Some(sample) = rx.try_recv()? {
            let recv = now_ns();
            let fh = *sample.header();
            if let Err(e) = fh.header.check() {
                c.refuse(me, "frame", e);
                continue;
            }
            let view = match frame_view(&fh, sample.payload()) {
                Ok(v) => v,
                Err(e) => {
                    c.refuse(me, "frame", e);
                    continue;
                }
            };
            c.last_step = fh.header.step;
            faults.disrupt(fh.header.step);
            let fa = faults.actions(fh.header.step);
            let t0 = now_ns();
            match logic.detect(fh.header.seq, &view) {
                Ok(Some(d)) => {
                    c.processed += 1;
                    let infer_ns = now_ns().saturating_sub(t0);
                    if let Some(t) = logic.last_timings() {
                        c.detector.add(&t);
                    }
                    let seq = seq_of(fh.header.step);
                    let mut header = Header::next(Some(&fh.header), me, seq, fh.header.step);
                    header.stamp_mut(me).recv_ns = recv;
                    let m = d.measurement;
                    let (detected, confidence) = match m.outcome {
                        Outcome::Detected { confidence } => (1, confidence),
                        Outcome::Missed => (0, 0.0),
                    };
                    header.stamp_mut(me).sent_ns = now_ns();
                    let mut msg = DetectionMsg {
                        header,
                        frame_seq: fh.header.seq,
                        pose: fh.pose,
                        position: [m.position.x, m.position.y, m.position.z],
                        row: m.cell.row,
                        col: m.cell.col,
                        detected,
                        _pad: [0; 5],
                        confidence,
                        bbox: d.bbox,
                        infer_ns,
                    };
                    if let Some(how) = fa.corrupt {
                        crate::fault::corrupt(&mut msg, how);
                    }
                    tx.send(&msg)?;
                    c.sent += 1;
                }
                Ok(None) => trace!(frame = fh.header.seq, "frame seen already"),
                Err(e) => {
                    c.errors += 1;
                    warn!(stage = me.name(), "frame {}: {e}", fh.header.seq);
                }
            }
            drop(sample);
            c.busy(me, recv, timing.deadline);
        }
        tx.refresh();
        Ok(None)
    })
}

/// A received detection as a measurement; `Err` names what is wrong (the estimator rejects
/// such a detection).
pub fn measurement(d: &DetectionMsg) -> Result<Measurement, String> {
    let cell =
        cell_of(d.row, d.col).ok_or_else(|| format!("cell ({}, {}) off the grid", d.row, d.col))?;
    if !d.position.iter().all(|v| v.is_finite()) {
        return Err(format!("non-finite position {:?}", d.position));
    }
    let outcome = match d.detected {
        1 if d.confidence.is_finite() => Outcome::Detected {
            confidence: d.confidence,
        },
        1 => return Err(format!("non-finite confidence {}", d.confidence)),
        0 => Outcome::Missed,
        other => return Err(format!("detected flag {other}")),
    };
    Ok(Measurement {
        cell,
        position: Vector3::from(d.position),
        outcome,
    })
}

/// The estimate stage's loop.
pub fn run_estimate<T: Transport>(
    t: &mut T,
    mut logic: EstimateStage,
    timing: HostTiming,
    faults: &Injector,
) -> Result<Counters, PortError> {
    let me = StageId::Estimate;
    let (n, dim) = {
        let v = logic.estimator().particles();
        (v.weights.len(), v.dim)
    };
    let len = n * dim + n;
    let mut waiter = t.waiter()?;
    let mut rx = t.receiver::<DetectionMsg>(Service::Detection, &mut waiter)?;
    let mut tx = t.slice_sender::<BeliefHeader, f64>(Service::Belief, len)?;
    let mut beat = Beat::new(t.sender(Service::Heartbeat)?, me, timing.heartbeat);
    // Whether this process has published a belief yet.
    let mut published = false;
    serve(&mut waiter, &mut beat, &mut |c| {
        while let Some(d) = rx.try_recv()? {
            let recv = now_ns();
            if let Err(e) = d.header.check() {
                c.refuse(me, "detection", e);
                continue;
            }
            faults.disrupt(d.header.step);
            let (m, rejected) = match measurement(&d) {
                Ok(m) => (m, false),
                Err(e) => {
                    // Rejected, never applied; the belief goes out unchanged (a step without
                    // a measurement) so the loop carries on.
                    let resend = !published && d.header.seq == logic.last_seq();
                    if !resend {
                        if !logic.skip(d.header.seq) {
                            continue;
                        }
                        c.refuse(me, "detection", e);
                    }
                    let cell = cell_of(d.row, d.col)
                        .or(logic.last_measurement().map(|l| l.cell))
                        .or(Cell::new(0, 0));
                    let Some(cell) = cell else { continue };
                    let m = Measurement {
                        cell,
                        position: Vector3::zeros(),
                        outcome: Outcome::Missed,
                    };
                    (m, true)
                }
            };
            let applied = if rejected {
                Applied::Applied { missed: 0 }
            } else {
                logic.apply(d.header.seq, &m)
            };
            match applied {
                // Resumed from a checkpoint: the belief of the last handled detection may
                // not have gone out before the crash, so it is sent (again) once; the planner
                // plans each step once either way.
                Applied::Duplicate if !published && d.header.seq == logic.last_seq() => {
                    debug!(
                        seq = d.header.seq,
                        "belief of the last handled detection re-sent"
                    );
                }
                Applied::Duplicate => {
                    trace!(seq = d.header.seq, "detection applied already");
                    continue;
                }
                Applied::Applied { missed } if missed > 0 => {
                    warn!(
                        stage = me.name(),
                        "{missed} detection(s) before {} never arrived", d.header.seq
                    );
                }
                Applied::Applied { .. } => {}
            }
            c.processed += 1;
            c.last_step = d.header.step;
            let best = logic.estimated_best();
            let est = logic.estimator();
            let view = est.particles();
            let mean = est.mean();
            let cov = est.covariance();
            let next = seq_of(d.header.step);
            let sent = tx.send_with(len, |h, buf| {
                let (thetas, weights) = buf.split_at_mut(n * dim);
                thetas.copy_from_slice(view.thetas);
                weights.copy_from_slice(view.weights);
                let mut bh = BeliefHeader {
                    header: Header::next(Some(&d.header), me, next, d.header.step),
                    particles: n as u32,
                    dim: dim as u32,
                    last_detection_seq: logic.last_seq(),
                    detections_applied: logic.applied(),
                    ess: est.ess(),
                    row: m.cell.row,
                    col: m.cell.col,
                    detected: if rejected { 0 } else { d.detected },
                    confidence: if rejected { 0.0 } else { d.confidence },
                    ..BeliefHeader::default()
                };
                let k = dim.min(MAX_DIM);
                bh.mean[..k].copy_from_slice(&mean[..k]);
                for i in 0..k {
                    for j in 0..k {
                        bh.covariance[i * dim + j] = cov[(i, j)];
                    }
                }
                if let Some((cell, conf)) = best {
                    bh.best_row = cell.row;
                    bh.best_col = cell.col;
                    bh.best_confidence = conf;
                }
                bh.header.stamp_mut(me).recv_ns = recv;
                bh.header.stamp_mut(me).sent_ns = now_ns();
                *h = bh;
                Ok::<(), ()>(())
            })?;
            if sent.is_ok() {
                c.sent += 1;
                published = true;
            }
            c.busy(me, recv, timing.deadline);
        }
        tx.refresh();
        Ok(None)
    })
}

/// The plan stage's loop; `hand_eye` turns the chosen viewpoint into a TCP pose.
pub fn run_plan<T: Transport>(
    t: &mut T,
    mut logic: PlanStage,
    hemisphere: Hemisphere,
    hand_eye: Isometry3<f64>,
    timing: HostTiming,
    faults: &Injector,
) -> Result<Counters, PortError> {
    let me = StageId::Plan;
    let mut waiter = t.waiter()?;
    let mut rx = t.slice_receiver::<BeliefHeader, f64>(Service::Belief, &mut waiter)?;
    let mut tx = t.sender::<CommandMsg>(Service::Command)?;
    let mut beat = Beat::new(t.sender(Service::Heartbeat)?, me, timing.heartbeat);
    serve(&mut waiter, &mut beat, &mut |c| {
        while let Some(sample) = rx.try_recv()? {
            let recv = now_ns();
            let bh = *sample.header();
            if let Err(e) = bh.header.check() {
                c.refuse(me, "belief", e);
                continue;
            }
            let (n, dim) = (bh.particles as usize, bh.dim as usize);
            let payload = sample.payload();
            if dim == 0 || dim > MAX_DIM || payload.len() != n * dim + n {
                c.refuse(
                    me,
                    "belief",
                    format!(
                        "{n} particles of dimension {dim} in {} values",
                        payload.len()
                    ),
                );
                continue;
            }
            let (thetas, weights) = payload.split_at(n * dim);
            let view = match ParticleView::new(dim, thetas, weights) {
                Ok(v) => v,
                Err(e) => {
                    c.refuse(me, "belief", e);
                    continue;
                }
            };
            let Some(current) = cell_of(bh.row, bh.col) else {
                c.refuse(
                    me,
                    "belief",
                    format!("cell ({}, {}) off the grid", bh.row, bh.col),
                );
                continue;
            };
            faults.disrupt(bh.header.step);
            let measured = (bh.detected == 1).then_some(bh.confidence);
            let Some(out) = logic.plan(&view, current, bh.header.step, measured) else {
                trace!(step = bh.header.step, "belief planned already");
                continue;
            };
            drop(sample);
            c.processed += 1;
            c.last_step = bh.header.step;
            let pose = viewpoint_pose(&hemisphere, out.decision.target, &hand_eye);
            let seq = seq_of(bh.header.step);
            let mut header = Header::next(Some(&bh.header), me, seq, bh.header.step);
            header.stamp_mut(me).recv_ns = recv;
            header.stamp_mut(me).sent_ns = now_ns();
            tx.send(&CommandMsg {
                header,
                belief_seq: bh.header.seq,
                pose: pose.0,
                scores: out.decision.scores,
                row: out.decision.target.row,
                col: out.decision.target.col,
                action: out.decision.action.code(),
                stop: out.stop.code(),
                _pad: [0; 4],
            })?;
            c.sent += 1;
            c.busy(me, recv, timing.deadline);
        }
        tx.refresh();
        Ok(None)
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::inproc::Bus;
    use crate::msg::SCHEMA_VERSION;
    use aod_stages::filter::particle::{ParticleFilter, ParticleFilterConfig};
    use aod_stages::reward::Basis;
    use aod_stages::sensor::{DetectionModel, SensorModel};

    fn timing() -> HostTiming {
        HostTiming {
            deadline: Duration::from_secs(1),
            heartbeat: Duration::from_millis(5),
        }
    }

    fn detection(seq: u64, schema: u32, h: &Hemisphere) -> DetectionMsg {
        let cell = Cell::new(5, 11).unwrap();
        let p = h.relative_position(cell);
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

    /// Runs the estimate stage (200 particles) on `detections`, in order, until it sent
    /// `beliefs` beliefs (bounded); returns their headers and payloads, and its counters.
    fn estimate(
        detections: &[DetectionMsg],
        beliefs: usize,
    ) -> (Vec<(BeliefHeader, Vec<f64>)>, Counters) {
        let h = hemisphere();
        let cfg = ParticleFilterConfig {
            particles: 200,
            seed: 1,
            ..ParticleFilterConfig::default()
        };
        let sensor = SensorModel {
            noise_variance: 0.5,
            detection: DetectionModel::ALWAYS,
        };
        let filter = ParticleFilter::new(&cfg, Basis::Reduced, &[(-3.0, 3.0); 6], sensor).unwrap();
        let logic = EstimateStage::new(Box::new(filter), Basis::Reduced, h);
        let mut bus = Bus::new();
        let mut w = bus.waiter().unwrap();
        let mut rx = bus
            .slice_receiver::<BeliefHeader, f64>(Service::Belief, &mut w)
            .unwrap();
        let mut tx = bus.sender::<DetectionMsg>(Service::Detection).unwrap();
        let mut stage_bus = bus.clone();
        let mut beats = bus
            .receiver::<HeartbeatMsg>(Service::Heartbeat, &mut w)
            .unwrap();
        let handle = std::thread::spawn(move || {
            let none = crate::fault::Injector::none(StageId::Estimate);
            run_estimate(&mut stage_bus, logic, timing(), &none)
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

    fn hemisphere() -> Hemisphere {
        Hemisphere::new(3.0, Vector3::zeros()).unwrap()
    }

    fn good(seq: u64) -> DetectionMsg {
        detection(seq, SCHEMA_VERSION, &hemisphere())
    }

    #[test]
    fn the_estimate_host_applies_a_repeated_detection_once() {
        let (got, c) = estimate(&[good(1), good(1), good(2)], 2);
        let applied: Vec<(u64, u64)> = got
            .iter()
            .map(|(h, _)| (h.last_detection_seq, h.detections_applied))
            .collect();
        assert_eq!(applied, [(1, 1), (2, 2)]);
        assert_eq!((c.processed, c.sent), (2, 2));
    }

    #[test]
    fn the_estimate_host_refuses_a_detection_of_a_foreign_schema_and_goes_on() {
        let foreign = detection(2, SCHEMA_VERSION + 1, &hemisphere());
        let (got, c) = estimate(&[good(1), foreign, good(3)], 2);
        let applied: Vec<(u64, u64)> = got
            .iter()
            .map(|(h, _)| (h.last_detection_seq, h.detections_applied))
            .collect();
        assert_eq!(applied, [(1, 1), (3, 2)]);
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
    fn a_belief_is_stamped_when_the_estimator_received_its_detection() {
        let (got, _) = estimate(&[good(1)], 1);
        assert!(got[0].0.header.stamp(StageId::Estimate).recv_ns > 0);
    }

    /// A frame header of 4x2 RGB8 + Z16 pixels: 24 bytes of colour, then 16 of depth.
    fn frame_header() -> FrameHeader {
        FrameHeader {
            width: 4,
            height: 2,
            pixel_format: PIXEL_FORMAT_RGB8_Z16,
            stride: 12,
            depth_offset: 24,
            ..FrameHeader::default()
        }
    }

    #[test]
    fn a_frame_view_splits_colour_and_depth_where_the_header_says() {
        let payload = vec![0u8; 24 + 16];
        let v = frame_view(&frame_header(), &payload).unwrap();
        assert_eq!((v.rgb.len(), v.depth.len()), (24, 16));
    }

    #[test]
    fn a_frame_shorter_than_its_header_is_refused() {
        let payload = vec![0u8; 24 + 15];
        assert!(frame_view(&frame_header(), &payload).is_err());
    }

    #[test]
    fn a_frame_of_an_unknown_pixel_format_is_refused() {
        let h = FrameHeader {
            pixel_format: 7,
            ..frame_header()
        };
        let e = frame_view(&h, &[0u8; 40]).unwrap_err();
        assert!(e.contains("pixel format"), "{e}");
    }

    #[test]
    fn a_frame_whose_size_overflows_is_refused() {
        let h = FrameHeader {
            stride: u32::MAX,
            height: u32::MAX,
            ..frame_header()
        };
        assert!(frame_view(&h, &[0u8; 40]).is_err());
    }
}
