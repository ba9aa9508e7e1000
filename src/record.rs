//! The recorder: one more subscriber of the loop's services that writes every message of a run
//! into an MCAP file (`aod record`, started by `aod run --record FILE.mcap` or `[record]`).
//!
//! It never holds the loop back. Its receive thread only copies what arrived (frames straight
//! out of the shared-memory sample) into queues; a writer thread encodes and writes them. When
//! the disk is slower than the loop, frames are dropped (the frame queue is bounded) and
//! counted; the small messages are never dropped. Frames can be sub-sampled (`every = N`) or
//! left out (`every = 0`).
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/camera/rgb` | `foxglove.RawImage` (`rgb8`) | the frame's colour image |
//! | `/camera/depth` | `foxglove.RawImage` (`16UC1`) | the frame's depth image (Z16) |
//! | `/camera/calibration` | `foxglove.CameraCalibration` | the frame's intrinsics |
//! | `/tf` | `foxglove.FrameTransform` | `base → tcp` of every arm state and frame |
//! | `/camera/detection` | `foxglove.ImageAnnotations` | the detection's box on the frame |
//! | `/aod/detection` | JSON `aod.Detection` | every detection, all fields |
//! | `/aod/belief` | JSON `aod.Belief` | belief summary: mean, covariance, ESS, best viewpoint |
//! | `/aod/command` | JSON `aod.Command` | every command: target, action, scores, stop |
//! | `/aod/arm_state` | JSON `aod.ArmState` | every arm state |
//! | `/aod/heartbeat` | JSON `aod.Heartbeat` | every heartbeat's counters |
//! | `/aod/latency` | JSON `aod.Latency` | per step, each hop's latency from the stamps |
//!
//! Log times are the messages' own `CLOCK_MONOTONIC` send stamps (frames: the capture time).
//! The metadata record `aod` holds the config text and its path, so `aod replay` needs
//! nothing else.

use aod_drivers::mcap::{self as rec, ChannelId, McapError, McapSink};
use aod_pipeline::msg::{
    ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, Header, HeartbeatMsg, StageId,
};
use aod_pipeline::port::{
    PortError, Receiver, Service, SliceReceiver, SliceSample, Transport, Waiter, Wake,
};
use foxglove::messages::{CameraCalibration, FrameTransform, ImageAnnotations, RawImage};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// What to record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordOptions {
    /// Record the frame of every `every`-th step (0: no frames).
    pub every: u64,
    /// Frames waiting for the disk at most; a frame that finds the queue full is dropped.
    pub frame_queue: usize,
}

impl Default for RecordOptions {
    fn default() -> Self {
        RecordOptions {
            every: 1,
            frame_queue: 4,
        }
    }
}

/// What the recorder did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordStats {
    /// Messages written per topic.
    pub messages: BTreeMap<String, u64>,
    /// Frames written.
    pub frames_recorded: u64,
    /// Frames dropped because the disk fell behind.
    pub frames_dropped: u64,
    /// Frames left out by `every`.
    pub frames_skipped: u64,
}

impl RecordStats {
    /// One line for the log.
    pub fn render(&self) -> String {
        let total: u64 = self.messages.values().sum();
        format!(
            "recorded {total} messages; frames: {} written, {} dropped (disk behind), {} left out",
            self.frames_recorded, self.frames_dropped, self.frames_skipped
        )
    }
}

/// A detection as recorded (every field; `confidence_bits` keeps a NaN or ∞ exactly).
#[allow(missing_docs)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionRecord {
    pub seq: u64,
    pub step: u64,
    pub frame_seq: u64,
    pub pose: [f64; 6],
    pub position: [f64; 3],
    pub row: u8,
    pub col: u8,
    pub detected: u8,
    pub confidence: Option<f64>,
    pub confidence_bits: u64,
    pub bbox: [f32; 4],
    pub infer_ns: u64,
    pub capture_ns: u64,
}

/// A belief's summary as recorded (the particles themselves are not recorded).
#[allow(missing_docs)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BeliefRecord {
    pub seq: u64,
    pub step: u64,
    pub particles: u32,
    pub dim: u32,
    pub last_detection_seq: u64,
    pub detections_applied: u64,
    pub ess: f64,
    pub mean: Vec<f64>,
    pub covariance: Vec<f64>,
    pub row: u8,
    pub col: u8,
    pub detected: u8,
    pub confidence: f64,
    pub best_row: u8,
    pub best_col: u8,
    pub best_confidence: f64,
}

/// A command as recorded.
#[allow(missing_docs)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandRecord {
    pub seq: u64,
    pub step: u64,
    pub belief_seq: u64,
    pub pose: [f64; 6],
    pub scores: [f64; 5],
    pub row: u8,
    pub col: u8,
    pub action: u8,
    pub stop: u8,
}

/// An arm state as recorded.
#[allow(missing_docs)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmStateRecord {
    pub seq: u64,
    pub step: u64,
    pub pose: [f64; 6],
    pub settled: u8,
    pub safety: i32,
    pub last_command_seq: u64,
}

/// A heartbeat as recorded.
#[allow(missing_docs)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeartbeatRecord {
    pub stage: String,
    pub seq: u64,
    pub pid: u32,
    pub processed: u64,
    pub sent: u64,
    pub deadline_misses: u64,
    pub refused: u64,
    pub errors: u64,
    pub last_step: u64,
    pub max_busy_ns: u64,
}

/// One step's hop latencies, nanoseconds, from the command's stamps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyRecord {
    /// The step.
    pub step: u64,
    /// Hop name (`arm_to_capture`, ...) → nanoseconds.
    pub hops_ns: BTreeMap<String, u64>,
}

impl DetectionRecord {
    /// The record of a detection.
    pub fn of(d: &DetectionMsg) -> Self {
        DetectionRecord {
            seq: d.header.seq,
            step: d.header.step,
            frame_seq: d.frame_seq,
            pose: d.pose,
            position: d.position,
            row: d.row,
            col: d.col,
            detected: d.detected,
            confidence: d.confidence.is_finite().then_some(d.confidence),
            confidence_bits: d.confidence.to_bits(),
            bbox: d.bbox,
            infer_ns: d.infer_ns,
            capture_ns: d.header.capture_ns,
        }
    }

    /// The message again, as the estimator receives it (stamps other than capture are 0).
    pub fn message(&self) -> DetectionMsg {
        let mut header = Header::next(None, StageId::Detect, self.seq, self.step);
        header.capture_ns = self.capture_ns;
        DetectionMsg {
            header,
            frame_seq: self.frame_seq,
            pose: self.pose,
            position: self.position,
            row: self.row,
            col: self.col,
            detected: self.detected,
            _pad: [0; 5],
            confidence: f64::from_bits(self.confidence_bits),
            bbox: self.bbox,
            infer_ns: self.infer_ns,
        }
    }
}

impl CommandRecord {
    /// The record of a command.
    pub fn of(c: &CommandMsg) -> Self {
        CommandRecord {
            seq: c.header.seq,
            step: c.header.step,
            belief_seq: c.belief_seq,
            pose: c.pose,
            scores: c.scores,
            row: c.row,
            col: c.col,
            action: c.action,
            stop: c.stop,
        }
    }
}

fn belief_record(b: &BeliefHeader) -> BeliefRecord {
    let k = (b.dim as usize).min(aod_pipeline::msg::MAX_DIM);
    let dim = b.dim as usize;
    BeliefRecord {
        seq: b.header.seq,
        step: b.header.step,
        particles: b.particles,
        dim: b.dim,
        last_detection_seq: b.last_detection_seq,
        detections_applied: b.detections_applied,
        ess: b.ess,
        mean: b.mean[..k].to_vec(),
        covariance: (0..k * k)
            .map(|i| {
                b.covariance
                    .get((i / k) * dim + i % k)
                    .copied()
                    .unwrap_or(0.0)
            })
            .collect(),
        row: b.row,
        col: b.col,
        detected: b.detected,
        confidence: b.confidence,
        best_row: b.best_row,
        best_col: b.best_col,
        best_confidence: b.best_confidence,
    }
}

/// The hop into `to` and its name.
fn hop_name(to: StageId) -> &'static str {
    match to {
        StageId::Capture => "arm_to_capture",
        StageId::Detect => "capture_to_detect",
        StageId::Estimate => "detect_to_estimate",
        StageId::Plan => "estimate_to_plan",
        StageId::Arm => "plan_to_arm",
    }
}

fn latency_record(h: &Header) -> LatencyRecord {
    let hops_ns = [
        StageId::Capture,
        StageId::Detect,
        StageId::Estimate,
        StageId::Plan,
    ]
    .into_iter()
    .filter_map(|s| h.hop_ns(s).map(|ns| (hop_name(s).to_string(), ns)))
    .collect();
    LatencyRecord {
        step: h.step,
        hops_ns,
    }
}

/// A JSON schema of an object with these `(field, JSON type)` properties.
fn schema(title: &str, fields: &[(&str, &str)]) -> String {
    let props: Vec<String> = fields
        .iter()
        .map(|(name, ty)| match *ty {
            "number[]" | "integer[]" => format!(
                r#""{name}":{{"type":"array","items":{{"type":"{}"}}}}"#,
                ty.trim_end_matches("[]")
            ),
            "object" => format!(r#""{name}":{{"type":"object"}}"#),
            "number?" => format!(r#""{name}":{{"type":["number","null"]}}"#),
            t => format!(r#""{name}":{{"type":"{t}"}}"#),
        })
        .collect();
    format!(
        r#"{{"title":"{title}","type":"object","properties":{{{}}}}}"#,
        props.join(",")
    )
}

/// The JSON channels: topic, schema name, schema.
fn json_channels() -> Vec<(&'static str, &'static str, String)> {
    vec![
        (
            "/aod/detection",
            "aod.Detection",
            schema(
                "aod.Detection",
                &[
                    ("seq", "integer"),
                    ("step", "integer"),
                    ("frame_seq", "integer"),
                    ("pose", "number[]"),
                    ("position", "number[]"),
                    ("row", "integer"),
                    ("col", "integer"),
                    ("detected", "integer"),
                    ("confidence", "number?"),
                    ("confidence_bits", "integer"),
                    ("bbox", "number[]"),
                    ("infer_ns", "integer"),
                    ("capture_ns", "integer"),
                ],
            ),
        ),
        (
            "/aod/belief",
            "aod.Belief",
            schema(
                "aod.Belief",
                &[
                    ("seq", "integer"),
                    ("step", "integer"),
                    ("particles", "integer"),
                    ("dim", "integer"),
                    ("last_detection_seq", "integer"),
                    ("detections_applied", "integer"),
                    ("ess", "number"),
                    ("mean", "number[]"),
                    ("covariance", "number[]"),
                    ("row", "integer"),
                    ("col", "integer"),
                    ("detected", "integer"),
                    ("confidence", "number"),
                    ("best_row", "integer"),
                    ("best_col", "integer"),
                    ("best_confidence", "number"),
                ],
            ),
        ),
        (
            "/aod/command",
            "aod.Command",
            schema(
                "aod.Command",
                &[
                    ("seq", "integer"),
                    ("step", "integer"),
                    ("belief_seq", "integer"),
                    ("pose", "number[]"),
                    ("scores", "number[]"),
                    ("row", "integer"),
                    ("col", "integer"),
                    ("action", "integer"),
                    ("stop", "integer"),
                ],
            ),
        ),
        (
            "/aod/arm_state",
            "aod.ArmState",
            schema(
                "aod.ArmState",
                &[
                    ("seq", "integer"),
                    ("step", "integer"),
                    ("pose", "number[]"),
                    ("settled", "integer"),
                    ("safety", "integer"),
                    ("last_command_seq", "integer"),
                ],
            ),
        ),
        (
            "/aod/heartbeat",
            "aod.Heartbeat",
            schema(
                "aod.Heartbeat",
                &[
                    ("stage", "string"),
                    ("seq", "integer"),
                    ("pid", "integer"),
                    ("processed", "integer"),
                    ("sent", "integer"),
                    ("deadline_misses", "integer"),
                    ("refused", "integer"),
                    ("errors", "integer"),
                    ("last_step", "integer"),
                    ("max_busy_ns", "integer"),
                ],
            ),
        ),
        (
            "/aod/latency",
            "aod.Latency",
            schema("aod.Latency", &[("step", "integer"), ("hops_ns", "object")]),
        ),
    ]
}

/// One thing for the writer thread.
enum Item {
    Json(&'static str, u64, Vec<u8>),
    Frame(Box<Frame>),
    Transform(u64, [f64; 6]),
    Annotation(u64, Option<[f32; 4]>),
}

/// A frame copied out of its sample.
struct Frame {
    ns: u64,
    header: FrameHeader,
    payload: Vec<u8>,
}

/// The writer side: the MCAP file and its channels.
struct Writer {
    sink: McapSink,
    json: BTreeMap<&'static str, ChannelId>,
    rgb: ChannelId,
    depth: ChannelId,
    calibration: ChannelId,
    tf: ChannelId,
    annotation: ChannelId,
    stats: RecordStats,
}

impl Writer {
    fn new(path: &Path, metadata: &[(&str, &str)]) -> Result<Self, McapError> {
        let mut sink = McapSink::create(path, metadata)?;
        let mut json = BTreeMap::new();
        for (topic, name, schema) in json_channels() {
            json.insert(topic, sink.json_channel(topic, name, &schema)?);
        }
        Ok(Writer {
            rgb: sink.foxglove_channel::<RawImage>("/camera/rgb")?,
            depth: sink.foxglove_channel::<RawImage>("/camera/depth")?,
            calibration: sink.foxglove_channel::<CameraCalibration>("/camera/calibration")?,
            tf: sink.foxglove_channel::<FrameTransform>("/tf")?,
            annotation: sink.foxglove_channel::<ImageAnnotations>("/camera/detection")?,
            sink,
            json,
            stats: RecordStats::default(),
        })
    }

    fn count(&mut self, topic: &str) {
        *self.stats.messages.entry(topic.to_string()).or_insert(0) += 1;
    }

    fn write(&mut self, item: Item) -> Result<(), McapError> {
        match item {
            Item::Json(topic, ns, bytes) => {
                if let Some(ch) = self.json.get(topic).copied() {
                    self.sink.write(ch, ns, &bytes)?;
                    self.count(topic);
                }
            }
            Item::Transform(ns, pose) => {
                let tf = rec::transform(ns, "base", "tcp", pose);
                self.sink.write_foxglove(self.tf, ns, &tf)?;
                self.count("/tf");
            }
            Item::Annotation(ns, bbox) => {
                let a = rec::box_annotation(ns, bbox);
                self.sink.write_foxglove(self.annotation, ns, &a)?;
                self.count("/camera/detection");
            }
            Item::Frame(f) => {
                let h = &f.header;
                let rgb_len = (h.depth_offset as usize).min(f.payload.len());
                let (rgb, depth) = f.payload.split_at(rgb_len);
                let img = rec::rgb_image(f.ns, "camera", h.width, h.height, h.stride, rgb);
                self.sink.write_foxglove(self.rgb, f.ns, &img)?;
                let d = rec::depth_image(f.ns, "camera", h.width, h.height, depth);
                self.sink.write_foxglove(self.depth, f.ns, &d)?;
                let k = rec::calibration(f.ns, "camera", h.width, h.height, h.intrinsics);
                self.sink.write_foxglove(self.calibration, f.ns, &k)?;
                let tf = rec::transform(f.ns, "base", "tcp", h.pose);
                self.sink.write_foxglove(self.tf, f.ns, &tf)?;
                for t in ["/camera/rgb", "/camera/depth", "/camera/calibration", "/tf"] {
                    self.count(t);
                }
                self.stats.frames_recorded += 1;
            }
        }
        Ok(())
    }
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The shared-memory side failed.
    #[error("recorder: {0}")]
    Port(#[from] PortError),
    /// The file could not be written.
    #[error("recorder: {0}")]
    File(#[from] McapError),
    /// A record could not be encoded as JSON.
    #[error("recorder: encoding a record: {0}")]
    Json(#[from] serde_json::Error),
    /// The writer thread could not start or stopped unexpectedly.
    #[error("recorder: writer thread: {0}")]
    Thread(String),
}

/// Records every message on `t` into `path` until a stop request (SIGTERM/SIGINT for
/// iceoryx2) or until `until` says so; `metadata` goes into the file's `aod` record.
pub fn record<T: Transport>(
    t: &mut T,
    path: &Path,
    metadata: &[(&str, &str)],
    options: RecordOptions,
    ready: &mut dyn FnMut(),
    until: &mut dyn FnMut(&RecordStats) -> bool,
) -> Result<RecordStats, RecordError> {
    let mut writer = Writer::new(path, metadata)?;
    let mut waiter = t.waiter()?;
    let mut arm = t.receiver::<ArmStateMsg>(Service::ArmState, &mut waiter)?;
    let mut frame = t.slice_receiver::<FrameHeader, u8>(Service::Frame, &mut waiter)?;
    let mut det = t.receiver::<DetectionMsg>(Service::Detection, &mut waiter)?;
    let mut belief = t.slice_receiver::<BeliefHeader, f64>(Service::Belief, &mut waiter)?;
    let mut cmd = t.receiver::<CommandMsg>(Service::Command, &mut waiter)?;
    let mut beat = t.quiet_receiver::<HeartbeatMsg>(Service::Heartbeat, &mut waiter)?;
    // Subscribed: what is published from now on reaches the recorder.
    ready();
    // Small messages: never dropped (unbounded, a few hundred bytes a step). Frames: bounded.
    let (small_tx, small_rx) = crossbeam_channel::unbounded::<Item>();
    let (frame_tx, frame_rx) = crossbeam_channel::bounded::<Item>(options.frame_queue.max(1));
    let handle = std::thread::Builder::new()
        .name("mcap-writer".into())
        .spawn(move || -> Result<Writer, McapError> {
            let mut small_open = true;
            let mut frames_open = true;
            while small_open || frames_open {
                crossbeam_channel::select! {
                    recv(small_rx) -> m => match m {
                        Ok(item) => writer.write(item)?,
                        Err(_) => small_open = false,
                    },
                    recv(frame_rx) -> m => match m {
                        Ok(item) => writer.write(item)?,
                        Err(_) => frames_open = false,
                    },
                }
            }
            Ok(writer)
        })
        .map_err(|e| RecordError::Thread(e.to_string()))?;
    let mut dropped = 0u64;
    let mut skipped = 0u64;
    let json = |topic: &'static str, ns: u64, v: &dyn erased::Json| -> Result<Item, RecordError> {
        Ok(Item::Json(topic, ns, v.to_json()?))
    };
    let mut live = RecordStats::default();
    let result = (|| -> Result<(), RecordError> {
        loop {
            let wake = waiter.wait(Duration::from_millis(100))?;
            while let Some(a) = arm.try_recv()? {
                let ns = a.header.stamp(StageId::Arm).sent_ns;
                let r = ArmStateRecord {
                    seq: a.header.seq,
                    step: a.header.step,
                    pose: a.pose,
                    settled: a.settled,
                    safety: a.safety,
                    last_command_seq: a.last_command_seq,
                };
                let _ = small_tx.send(json("/aod/arm_state", ns, &r)?);
                let _ = small_tx.send(Item::Transform(ns, a.pose));
            }
            while let Some(s) = frame.try_recv()? {
                let h = *s.header();
                let step = h.header.step;
                if options.every == 0 || step % options.every != 0 {
                    skipped += 1;
                    continue;
                }
                let item = Item::Frame(Box::new(Frame {
                    ns: h.header.capture_ns,
                    header: h,
                    payload: s.payload().to_vec(),
                }));
                drop(s);
                if frame_tx.try_send(item).is_err() {
                    dropped += 1;
                }
            }
            while let Some(d) = det.try_recv()? {
                let ns = d.header.stamp(StageId::Detect).sent_ns;
                let _ = small_tx.send(json("/aod/detection", ns, &DetectionRecord::of(&d))?);
                let bbox = (d.detected == 1).then_some(d.bbox);
                let _ = small_tx.send(Item::Annotation(d.header.capture_ns, bbox));
                *live.messages.entry("/aod/detection".into()).or_insert(0) += 1;
            }
            while let Some(s) = belief.try_recv()? {
                let b = *s.header();
                drop(s);
                let ns = b.header.stamp(StageId::Estimate).sent_ns;
                let _ = small_tx.send(json("/aod/belief", ns, &belief_record(&b))?);
            }
            while let Some(c) = cmd.try_recv()? {
                let ns = c.header.stamp(StageId::Plan).sent_ns;
                let _ = small_tx.send(json("/aod/command", ns, &CommandRecord::of(&c))?);
                let _ = small_tx.send(json("/aod/latency", ns, &latency_record(&c.header))?);
                *live.messages.entry("/aod/command".into()).or_insert(0) += 1;
            }
            while let Some(h) = beat.try_recv()? {
                let stage = StageId::from_index(h.header.stage as usize)
                    .map_or_else(|| h.header.stage.to_string(), |s| s.name().to_string());
                let ns = StageId::from_index(h.header.stage as usize)
                    .map_or(0, |s| h.header.stamp(s).sent_ns);
                let r = HeartbeatRecord {
                    stage,
                    seq: h.header.seq,
                    pid: h.pid,
                    processed: h.processed,
                    sent: h.sent,
                    deadline_misses: h.deadline_misses,
                    refused: h.refused,
                    errors: h.errors,
                    last_step: h.last_step,
                    max_busy_ns: h.max_busy_ns,
                };
                let _ = small_tx.send(json("/aod/heartbeat", ns, &r)?);
            }
            if wake == Wake::Stop || until(&live) {
                return Ok(());
            }
        }
    })();
    drop(small_tx);
    drop(frame_tx);
    let writer = handle
        .join()
        .map_err(|_| RecordError::Thread("the writer thread panicked".into()))??;
    result?;
    let mut stats = writer.stats.clone();
    stats.frames_dropped = dropped;
    stats.frames_skipped = skipped;
    writer.sink.finish()?;
    Ok(stats)
}

/// Serialising the records through one object-safe call.
mod erased {
    /// A value the recorder writes as JSON.
    pub trait Json {
        /// The JSON bytes.
        fn to_json(&self) -> Result<Vec<u8>, serde_json::Error>;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> Result<Vec<u8>, serde_json::Error> {
            serde_json::to_vec(self)
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn a_detection_record_gives_back_the_message_bit_for_bit() {
        let mut d = DetectionMsg {
            header: Header::next(None, StageId::Detect, 4, 3),
            frame_seq: 4,
            position: [0.1, -0.2, 1.0 / 3.0],
            row: 5,
            col: 11,
            detected: 1,
            confidence: 0.123_456_789_012_345_67,
            ..DetectionMsg::default()
        };
        d.header.capture_ns = 99;
        let text = serde_json::to_string(&DetectionRecord::of(&d)).unwrap();
        let back: DetectionRecord = serde_json::from_str(&text).unwrap();
        let m = back.message();
        assert_eq!(m.confidence.to_bits(), d.confidence.to_bits());
        assert_eq!(m.position, d.position);
        assert_eq!((m.header.seq, m.header.step), (4, 3));
    }

    #[test]
    fn a_nan_confidence_survives_the_record() {
        let d = DetectionMsg {
            header: Header::next(None, StageId::Detect, 1, 0),
            detected: 1,
            confidence: f64::NAN,
            ..DetectionMsg::default()
        };
        let text = serde_json::to_string(&DetectionRecord::of(&d)).unwrap();
        let back: DetectionRecord = serde_json::from_str(&text).unwrap();
        assert!(back.message().confidence.is_nan());
    }

    #[test]
    fn every_json_schema_parses() {
        for (topic, _, s) in json_channels() {
            let v: serde_json::Value =
                serde_json::from_str(&s).unwrap_or_else(|e| panic!("{topic}: {e}"));
            assert_eq!(v["type"], "object");
        }
    }
}
