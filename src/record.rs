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
//! Each JSON record is the message itself as its one field list records it
//! ([`aod_pipeline::msg::record`]), and each channel's schema follows from the same list.
//!
//! Log times are the messages' own `CLOCK_MONOTONIC` send stamps (frames: the capture time).
//! The metadata record `aod` holds the config text and its path, so `aod replay` needs
//! nothing else.
//!
//! That is the `foxglove` profile, the default. The `ros2` profile (`[record] profile =
//! "ros2"`, `--record-profile ros2`: [`crate::ros2::bag`]) writes the ROS 2 publisher's topics
//! instead, in the MCAP ROS 2 profile, for `ros2 bag play` and Foxglove's ROS 2 panels:
//!
//! | topic (namespace `/aod`) | schema (`ros2msg`, CDR) |
//! |---|---|
//! | `/aod/camera/color/image_raw`, `/aod/camera/depth/image_raw` | `sensor_msgs/msg/Image` (`rgb8`, `16UC1` mm) |
//! | `/aod/camera/color/camera_info` | `sensor_msgs/msg/CameraInfo` |
//! | `/aod/commanded_pose` | `geometry_msgs/msg/PoseStamped` |
//! | `/tf` | `tf2_msgs/msg/TFMessage` (base → tool0 → camera) |
//! | `/aod/detections` | `vision_msgs/msg/Detection2DArray` |
//! | `/aod/belief` | `visualization_msgs/msg/MarkerArray` |
//! | `/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` |
//!
//! Its log times are the system time of the same stamps (the clock of each message's
//! `header.stamp`), and it holds no JSON records, so `aod replay` refuses it.

use aod_drivers::mcap::{self as rec, ChannelId, McapError, McapSink};
use aod_pipeline::listen::{Handler, Listener, Subscriptions, Take};
use aod_pipeline::monitor::{Hop, end_to_end_ns};
use aod_pipeline::msg::record::Record;
use aod_pipeline::msg::{
    ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, Header, HeartbeatMsg, StageId,
};
use aod_pipeline::port::{PortError, Transport, Wake};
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
    /// The loop starts after the recorder is subscribed (as under `aod run` and `aod bench`),
    /// so frames missing before the first one received are counted as missed too.
    pub from_start: bool,
    /// How often the services are read ([`ObserveOptions::poll`]).
    pub poll: Duration,
}

/// How often an observer reads the services by default: a frame service holding 2 frames
/// loses none at up to ~1 000 frames a second, the small services (16 deep) none at 8 000
/// steps a second.
pub const POLL: Duration = Duration::from_millis(2);

impl Default for RecordOptions {
    fn default() -> Self {
        RecordOptions {
            every: 1,
            frame_queue: 4,
            from_start: false,
            poll: POLL,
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
    /// Frames the recorder never read: overwritten in shared memory while it was off the CPU
    /// (the frame service keeps only the newest few for each subscriber).
    #[serde(default)]
    pub frames_missed: u64,
    /// Frames left out by `every`.
    pub frames_skipped: u64,
}

impl RecordStats {
    /// One line for the log.
    pub fn render(&self) -> String {
        let total: u64 = self.messages.values().sum();
        format!(
            "recorded {total} messages; frames: {} written, {} dropped (disk behind), {} missed \
             (recorder behind), {} left out",
            self.frames_recorded, self.frames_dropped, self.frames_missed, self.frames_skipped
        )
    }
}

aod_pipeline::record_struct! {
    /// One step's hop latencies, nanoseconds, from the command's stamps (the four hops it
    /// carries and `end_to_end`). The other JSON records are the messages themselves
    /// ([`aod_pipeline::msg::record`]).
    #[derive(Debug, Clone, PartialEq)]
    pub struct LatencyRecord {
        /// The step.
        pub step: u64,
        /// Hop name (`arm_to_capture`, ...) → nanoseconds.
        pub hops_ns: BTreeMap<String, u64>,
    }
}

impl LatencyRecord {
    /// The latencies a message's stamps carry.
    pub fn of(h: &Header) -> Self {
        let hops_ns = [
            StageId::Capture,
            StageId::Detect,
            StageId::Estimate,
            StageId::Plan,
        ]
        .into_iter()
        .filter_map(|s| {
            h.hop_ns(s)
                .map(|ns| (Hop::ending_at(s).name().to_string(), ns))
        })
        .chain(end_to_end_ns(h).map(|ns| (Hop::EndToEnd.name().to_string(), ns)))
        .collect();
        LatencyRecord {
            step: h.step,
            hops_ns,
        }
    }
}

/// The JSON schema name and schema of a service's records (`detection`, `belief`, ...), as
/// the recorder declares them; `None` for a service without JSON records.
pub fn json_schema_of(service: &str) -> Option<(String, String)> {
    json_channels()
        .into_iter()
        .find(|(topic, _, _)| topic.strip_prefix("/aod/") == Some(service))
        .map(|(_, name, schema)| (name.to_string(), schema))
}

/// The JSON channels: topic, schema name, and the schema, which follows from the record
/// type's field list.
fn json_channels() -> Vec<(&'static str, &'static str, String)> {
    fn channel<R: Record>(
        topic: &'static str,
        name: &'static str,
    ) -> (&'static str, &'static str, String) {
        (topic, name, R::schema(name).to_string())
    }
    vec![
        channel::<DetectionMsg>("/aod/detection", "aod.Detection"),
        channel::<BeliefHeader>("/aod/belief", "aod.Belief"),
        channel::<CommandMsg>("/aod/command", "aod.Command"),
        channel::<ArmStateMsg>("/aod/arm_state", "aod.ArmState"),
        channel::<HeartbeatMsg>("/aod/heartbeat", "aod.Heartbeat"),
        channel::<LatencyRecord>("/aod/latency", "aod.Latency"),
    ]
}

/// One message for an observer's output thread, copied out of shared memory.
#[derive(Debug)]
pub enum Item {
    /// A JSON record: its topic (`/aod/<service>`, the table above), its log time, its bytes.
    Json(&'static str, u64, Vec<u8>),
    /// A frame.
    Frame(Box<Frame>),
    /// The `base → tcp` pose of an arm state at a time.
    Transform(u64, [f64; 6]),
    /// A detection's box (`None`: a miss) at its frame's capture time.
    Annotation(u64, Option<[f32; 4]>),
}

/// A frame copied out of its sample.
#[derive(Debug)]
pub struct Frame {
    /// The capture time, nanoseconds.
    pub ns: u64,
    /// The frame's header as published.
    pub header: FrameHeader,
    /// RGB rows then depth, the shared-memory layout; or, when `shrunk` says so, the colour
    /// image alone, shrunk ([`ObserveOptions::frame_width`]).
    pub payload: Vec<u8>,
    /// The width and height of a shrunk payload (tight RGB rows), `None` for the whole frame.
    pub shrunk: Option<(u32, u32)>,
}

/// The colour image of a frame (shared-memory layout: `stride` bytes a row, RGB) shrunk to at
/// most `max_width` wide by taking every k-th pixel of every k-th row: tight RGB rows, with
/// their width and height. `None` when the header's sizes and the payload disagree. Reads
/// 1/k of the image's rows and writes 1/k² of it, where a copy of the frame would read and
/// write all of it and its depth.
pub fn subsample(h: &FrameHeader, payload: &[u8], max_width: u32) -> Option<(u32, u32, Vec<u8>)> {
    let (w, hgt, stride) = (h.width as usize, h.height as usize, h.stride as usize);
    let rgb = payload.get(..(h.depth_offset as usize).min(payload.len()))?;
    let need = stride
        .checked_mul(hgt.checked_sub(1)?)?
        .checked_add(w.checked_mul(3)?)?;
    if w == 0 || stride < w * 3 || rgb.len() < need {
        return None;
    }
    let k = w.div_ceil(max_width.max(1) as usize).max(1);
    let (tw, th) = (w.div_ceil(k), hgt.div_ceil(k));
    let mut out = Vec::with_capacity(tw * th * 3);
    for y in (0..hgt).step_by(k) {
        let row = &rgb[y * stride..y * stride + w * 3];
        if k == 1 {
            out.extend_from_slice(row);
        } else {
            for px in row.chunks_exact(3).step_by(k) {
                out.extend_from_slice(px);
            }
        }
    }
    Some((u32::try_from(tw).ok()?, u32::try_from(th).ok()?, out))
}

/// Where an observer process sends what it received: the MCAP file of the recorder, the
/// Zenoh session of the bridge. Runs on the observer's output thread, never on the thread
/// that reads shared memory.
pub trait Output: Send + 'static {
    /// Why an item could not be put out.
    type Error: std::error::Error + Send + Sync + 'static;
    /// Puts out one item.
    fn put(&mut self, item: Item) -> Result<(), Self::Error>;
}

impl Output for Writer {
    type Error = McapError;
    fn put(&mut self, item: Item) -> Result<(), McapError> {
        self.write(item)
    }
}

/// The writer side: the MCAP file and its channels (every topic of the table above). The
/// recorder's writer thread owns one; `aod collect` writes its frames and detections through
/// one too, so both make the same file.
pub struct Writer {
    sink: McapSink,
    json: BTreeMap<&'static str, ChannelId>,
    rgb: ChannelId,
    depth: ChannelId,
    calibration: ChannelId,
    tf: ChannelId,
    annotation: ChannelId,
    stats: RecordStats,
}

impl std::fmt::Debug for Writer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Writer")
            .field("sink", &self.sink)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Writer {
    /// Creates `path` with every channel declared and `metadata` in its `aod` record.
    pub fn new(path: &Path, metadata: &[(&str, &str)]) -> Result<Self, McapError> {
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
            Item::Frame(f) => self.frame(f.ns, &f.header, &f.payload)?,
        }
        Ok(())
    }

    /// Writes one frame (the shared-memory layout: RGB rows, then depth from
    /// `header.depth_offset`) as colour, depth, calibration and `base → tcp` at `ns`.
    pub fn frame(&mut self, ns: u64, h: &FrameHeader, payload: &[u8]) -> Result<(), McapError> {
        let rgb_len = (h.depth_offset as usize).min(payload.len());
        let (rgb, depth) = payload.split_at(rgb_len);
        let img = rec::rgb_image(ns, "camera", h.width, h.height, h.stride, rgb);
        self.sink.write_foxglove(self.rgb, ns, &img)?;
        let d = rec::depth_image(ns, "camera", h.width, h.height, depth);
        self.sink.write_foxglove(self.depth, ns, &d)?;
        let k = rec::calibration(ns, "camera", h.width, h.height, h.intrinsics);
        self.sink.write_foxglove(self.calibration, ns, &k)?;
        let tf = rec::transform(ns, "base", "tcp", h.pose);
        self.sink.write_foxglove(self.tf, ns, &tf)?;
        for t in ["/camera/rgb", "/camera/depth", "/camera/calibration", "/tf"] {
            self.count(t);
        }
        self.stats.frames_recorded += 1;
        Ok(())
    }

    /// Writes one detection: all its fields on `/aod/detection`, its box on
    /// `/camera/detection` (at the frame's capture time, so Foxglove draws it on that frame).
    pub fn detection(&mut self, ns: u64, d: &DetectionMsg) -> Result<(), McapError> {
        let json = serde_json::to_vec(d).map_err(|e| McapError::Encode {
            path: self.sink.path().to_path_buf(),
            topic: "/aod/detection".into(),
            message: e.to_string(),
        })?;
        self.write(Item::Json("/aod/detection", ns, json))?;
        let bbox = (d.detected == 1).then_some(d.bbox);
        self.write(Item::Annotation(d.header.capture_ns, bbox))?;
        Ok(())
    }

    /// Writes the summary and index and closes the file; what was written.
    pub fn finish(self) -> Result<RecordStats, McapError> {
        let stats = self.stats.clone();
        self.sink.finish()?;
        Ok(stats)
    }
}

/// Why an observer (the recorder, the bridge) failed.
#[derive(Debug, thiserror::Error)]
pub enum ObserveError<E: std::error::Error + 'static> {
    /// The shared-memory side failed.
    #[error("{0}")]
    Port(#[from] PortError),
    /// The output (file, network session) failed.
    #[error("{0}")]
    Output(#[source] E),
    /// A record could not be encoded as JSON.
    #[error("encoding a record: {0}")]
    Json(#[from] serde_json::Error),
    /// The output thread could not start or stopped unexpectedly.
    #[error("output thread: {0}")]
    Thread(String),
}

/// Why recording failed.
pub type RecordError = ObserveError<McapError>;

/// How an observer queues what it receives for its output thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObserveOptions {
    /// Take the frame of every `every`-th step (0: no frames).
    pub every: u64,
    /// Frames waiting for the output at most; a frame that finds the queue full is dropped.
    pub frame_queue: usize,
    /// Take a frame's colour image alone, shrunk to at most this width ([`subsample`]):
    /// the web view's pictures (`None`: the whole frame, as the recorder and the bridge
    /// want).
    pub frame_width: Option<u32>,
    /// The shortest time between two frames taken (`Duration::ZERO`: every one `every`
    /// says): the web view wants a few pictures a second, and a frame left here costs no
    /// copy. Frames left out count as skipped.
    pub frame_interval: Duration,
    /// Small messages waiting at most (`None`: unbounded, never dropped, as the recorder
    /// wants; the bridge bounds them, so an absent network costs memory never).
    pub small_queue: Option<usize>,
    /// The loop starts after the observer is subscribed: frames missing before the first one
    /// received are counted as missed too.
    pub from_start: bool,
    /// How often the services are read. An observer is never notified of a message: a
    /// stage's send wakes the next stage only, and no observer process on another CPU (in a
    /// VM, every cross-CPU wake-up costs the sender an exit to the hypervisor).
    pub poll: Duration,
}

/// Frames an observer never saw, found from gaps in the frames' sequence numbers. The frame
/// service keeps only the newest few samples for each subscriber and overwrites older ones
/// (the loop never waits for an observer), so an observer the scheduler keeps off the CPU
/// loses frames before it can read them; this counts them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameGaps {
    /// The highest sequence number seen.
    last: Option<u64>,
    /// Whether sequence numbers before the first one seen were published after subscribing.
    from_start: bool,
    /// Frames missed so far.
    missed: u64,
}

impl FrameGaps {
    /// No frame seen yet; with `from_start`, the first frame expected is number 1 (step 0).
    pub fn new(from_start: bool) -> Self {
        FrameGaps {
            last: None,
            from_start,
            missed: 0,
        }
    }

    /// Notes frame `seq` (from 1, one per step: a restarted capture continues the sequence
    /// and may send its last frame again, which is no gap).
    pub fn see(&mut self, seq: u64) {
        let expected = match self.last {
            Some(last) if seq <= last => return,
            Some(last) => last + 1,
            None if self.from_start => 1,
            None => seq,
        };
        self.missed += seq - expected;
        self.last = Some(seq);
    }

    /// Frames missed so far.
    pub fn missed(&self) -> u64 {
        self.missed
    }
}

/// What an observer did besides its output's own figures.
#[derive(Debug)]
pub struct Observed<O> {
    /// The output, handed back for its figures and to be closed.
    pub output: O,
    /// Frames dropped because the output fell behind.
    pub frames_dropped: u64,
    /// Frames never read: overwritten in shared memory before the observer got to them.
    pub frames_missed: u64,
    /// Frames left out by `every`.
    pub frames_skipped: u64,
    /// Small messages dropped because the output fell behind (0 when unbounded).
    pub small_dropped: u64,
    /// Messages received per topic (`/aod/<service>`), whatever became of them.
    pub received: BTreeMap<String, u64>,
}

/// How an observer listens: to every service, quietly, read every `poll`; the heartbeats
/// (a few a second) wake it so that its waiter has a listener to wait on besides the timeout
/// and the stop request.
const LISTEN: Subscriptions = Subscriptions {
    heartbeat: Take::Wakes,
    ..Subscriptions::all(Take::Quiet)
};

/// The observer's handler: every message copied out of shared memory into the output
/// thread's queues, never waiting for them (what does not fit is dropped and counted).
struct Queueing<E: std::error::Error + 'static> {
    options: ObserveOptions,
    small: crossbeam_channel::Sender<Item>,
    frames: crossbeam_channel::Sender<Item>,
    dropped: u64,
    skipped: u64,
    gaps: FrameGaps,
    /// When the last frame was taken (for [`ObserveOptions::frame_interval`]).
    last_frame: Option<std::time::Instant>,
    small_dropped: u64,
    received: BTreeMap<String, u64>,
    /// The first record that could not be encoded: the observer stops on it.
    error: Option<ObserveError<E>>,
}

impl<E: std::error::Error + 'static> Queueing<E> {
    /// Offers a small item; full (bounded) or closed: dropped and counted.
    fn offer(&mut self, item: Item) {
        if self.small.try_send(item).is_err() {
            self.small_dropped += 1;
        }
    }

    /// Offers the JSON record `v` on `topic` at `ns`.
    fn json(&mut self, topic: &'static str, ns: u64, v: &dyn erased::Json) {
        match v.to_json() {
            Ok(bytes) => self.offer(Item::Json(topic, ns, bytes)),
            Err(e) => {
                self.error.get_or_insert(e.into());
            }
        }
    }

    fn count(&mut self, topic: &str) {
        *self.received.entry(topic.to_string()).or_insert(0) += 1;
    }
}

impl<E: std::error::Error + 'static> Handler for Queueing<E> {
    fn on_arm_state(&mut self, a: &ArmStateMsg) {
        let ns = a.header.stamp(StageId::Arm).sent_ns;
        self.json("/aod/arm_state", ns, a);
        self.offer(Item::Transform(ns, a.pose));
        self.count("/aod/arm_state");
    }

    fn on_frame(&mut self, h: &FrameHeader, payload: &[u8]) {
        let step = h.header.step;
        self.count("/aod/frame");
        self.gaps.see(h.header.seq);
        if self.options.every == 0 || !step.is_multiple_of(self.options.every) {
            self.skipped += 1;
            return;
        }
        let now = std::time::Instant::now();
        if self
            .last_frame
            .is_some_and(|t| now.duration_since(t) < self.options.frame_interval)
        {
            self.skipped += 1;
            return;
        }
        // A full queue is known before the copy: a dropped frame costs no copy.
        if self.frames.is_full() {
            self.dropped += 1;
            return;
        }
        let (payload, shrunk) = match self.options.frame_width {
            None => (payload.to_vec(), None),
            Some(max) => match subsample(h, payload, max) {
                Some((w, hgt, rgb)) => (rgb, Some((w, hgt))),
                // Its sizes disagree with its header: nothing to show.
                None => {
                    self.dropped += 1;
                    return;
                }
            },
        };
        let item = Item::Frame(Box::new(Frame {
            ns: h.header.capture_ns,
            header: *h,
            payload,
            shrunk,
        }));
        match self.frames.try_send(item) {
            Ok(()) => self.last_frame = Some(now),
            Err(_) => self.dropped += 1,
        }
    }

    fn on_detection(&mut self, d: &DetectionMsg) {
        let ns = d.header.stamp(StageId::Detect).sent_ns;
        self.json("/aod/detection", ns, d);
        let bbox = (d.detected == 1).then_some(d.bbox);
        self.offer(Item::Annotation(d.header.capture_ns, bbox));
        self.count("/aod/detection");
    }

    fn on_belief(&mut self, b: &BeliefHeader, _: &[f64]) {
        let ns = b.header.stamp(StageId::Estimate).sent_ns;
        self.json("/aod/belief", ns, b);
        self.count("/aod/belief");
    }

    fn on_command(&mut self, c: &CommandMsg) {
        let ns = c.header.stamp(StageId::Plan).sent_ns;
        // The step's latencies first: a listener that stops at the last command
        // (`aod monitor --runs`) has them all by then.
        self.json("/aod/latency", ns, &LatencyRecord::of(&c.header));
        self.json("/aod/command", ns, c);
        self.count("/aod/command");
    }

    fn on_heartbeat(&mut self, h: &HeartbeatMsg) {
        let ns =
            StageId::from_index(h.header.stage as usize).map_or(0, |s| h.header.stamp(s).sent_ns);
        self.json("/aod/heartbeat", ns, h);
        self.count("/aod/heartbeat");
    }
}

/// Subscribes to every service of the loop on `t`, then calls `ready`, and hands each
/// message to `output` (on a thread of its own, through bounded or unbounded queues) until a
/// stop request (SIGTERM/SIGINT for iceoryx2) or until `until` says so. The thread reading
/// shared memory never waits for the output: what does not fit the queues is dropped and
/// counted. It reads every `options.poll` rather than being woken by each message, so the
/// loop's sends never wake it. `until` sees the messages received so far per topic.
pub fn observe<T: Transport, O: Output>(
    t: &mut T,
    mut output: O,
    options: ObserveOptions,
    ready: &mut dyn FnMut(),
    until: &mut dyn FnMut(&BTreeMap<String, u64>) -> bool,
) -> Result<Observed<O>, ObserveError<O::Error>> {
    // Quiet subscribers, read every `poll`: the loop's sends notify its stages only.
    let mut listener = Listener::open(t, LISTEN)?;
    // Subscribed: what is published from now on reaches the observer.
    ready();
    let (small_tx, small_rx) = match options.small_queue {
        Some(n) => crossbeam_channel::bounded::<Item>(n.max(1)),
        None => crossbeam_channel::unbounded::<Item>(),
    };
    let (frame_tx, frame_rx) = crossbeam_channel::bounded::<Item>(options.frame_queue.max(1));
    let handle = std::thread::Builder::new()
        .name("observer-output".into())
        .spawn(move || -> Result<O, O::Error> {
            let mut small_open = true;
            let mut frames_open = true;
            while small_open || frames_open {
                crossbeam_channel::select! {
                    recv(small_rx) -> m => match m {
                        Ok(item) => output.put(item)?,
                        Err(_) => small_open = false,
                    },
                    recv(frame_rx) -> m => match m {
                        Ok(item) => output.put(item)?,
                        Err(_) => frames_open = false,
                    },
                }
            }
            Ok(output)
        })
        .map_err(|e| ObserveError::Thread(e.to_string()))?;
    let mut q = Queueing {
        options,
        small: small_tx,
        frames: frame_tx,
        dropped: 0,
        skipped: 0,
        gaps: FrameGaps::new(options.from_start),
        last_frame: None,
        small_dropped: 0,
        received: BTreeMap::new(),
        error: None,
    };
    let result = (|| -> Result<(), ObserveError<O::Error>> {
        loop {
            let wake = listener.pump(options.poll, &mut q)?;
            if let Some(e) = q.error.take() {
                return Err(e);
            }
            if wake == Wake::Stop || until(&q.received) {
                return Ok(());
            }
        }
    })();
    let Queueing {
        small,
        frames,
        dropped,
        skipped,
        gaps,
        small_dropped,
        received,
        ..
    } = q;
    // The queues closed: the output thread puts out what they hold, then ends.
    drop((small, frames));
    let output = handle
        .join()
        .map_err(|_| ObserveError::Thread("the output thread panicked".into()))?
        .map_err(ObserveError::Output)?;
    result?;
    Ok(Observed {
        output,
        frames_dropped: dropped,
        frames_missed: gaps.missed(),
        frames_skipped: skipped,
        small_dropped,
        received,
    })
}

/// A recording: an observer output that closes its file and says what it wrote (the
/// Foxglove profile's [`Writer`], the ROS 2 profile's [`crate::ros2::bag::Ros2Writer`]).
pub trait Recording: Output<Error = McapError> {
    /// Writes the summary and index and closes the file; what was written.
    fn close(self) -> Result<RecordStats, McapError>;
}

impl Recording for Writer {
    fn close(self) -> Result<RecordStats, McapError> {
        self.finish()
    }
}

impl Recording for crate::ros2::bag::Ros2Writer {
    fn close(self) -> Result<RecordStats, McapError> {
        self.finish()
    }
}

/// Records every message on `t` into `writer`'s file until a stop request (SIGTERM/SIGINT
/// for iceoryx2) or until `until` says so. Small messages are never dropped; frames are when
/// the disk falls behind.
pub fn record<T: Transport, R: Recording>(
    t: &mut T,
    writer: R,
    options: RecordOptions,
    ready: &mut dyn FnMut(),
    until: &mut dyn FnMut(&BTreeMap<String, u64>) -> bool,
) -> Result<RecordStats, RecordError> {
    let observed = observe(
        t,
        writer,
        ObserveOptions {
            every: options.every,
            frame_queue: options.frame_queue,
            frame_width: None,
            frame_interval: Duration::ZERO,
            small_queue: None,
            from_start: options.from_start,
            poll: options.poll,
        },
        ready,
        until,
    )?;
    let mut stats = observed.output.close().map_err(ObserveError::Output)?;
    stats.frames_dropped = observed.frames_dropped;
    stats.frames_missed = observed.frames_missed;
    stats.frames_skipped = observed.frames_skipped;
    Ok(stats)
}

/// A `width`×`height` frame in the shared-memory layout (tight RGB rows, then Z16 depth), all
/// zeros: its header and payload, for tests.
#[cfg(test)]
pub(crate) fn blank_frame(width: u32, height: u32) -> (FrameHeader, Vec<u8>) {
    let header = FrameHeader {
        width,
        height,
        stride: width * 3,
        depth_offset: u64::from(width * height * 3),
        ..Default::default()
    };
    (header, vec![0u8; (width * height * 5) as usize])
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
    fn every_channel_publishes_the_schema_of_its_record_type_under_its_name() {
        for (topic, name, s) in json_channels() {
            let v: serde_json::Value =
                serde_json::from_str(&s).unwrap_or_else(|e| panic!("{topic}: {e}"));
            assert_eq!(v["title"], name, "{topic}");
            assert_eq!(v["type"], "object", "{topic}");
        }
    }

    #[test]
    fn a_command_records_its_hops_and_the_end_to_end_latency() {
        let mut h = Header::next(None, StageId::Plan, 1, 3);
        h.stamp_mut(StageId::Arm).sent_ns = 100;
        h.stamp_mut(StageId::Capture).recv_ns = 130;
        let l = LatencyRecord::of(&h);
        assert_eq!(l.step, 3);
        assert_eq!(
            l.hops_ns.get(Hop::ending_at(StageId::Capture).name()),
            Some(&30)
        );
    }

    #[test]
    fn a_latency_record_has_exactly_the_fields_its_schema_lists() {
        let mut h = Header::next(None, StageId::Plan, 1, 0);
        h.stamp_mut(StageId::Arm).sent_ns = 100;
        h.stamp_mut(StageId::Capture).recv_ns = 130;
        let rec = LatencyRecord::of(&h).to_record();
        let schema = LatencyRecord::schema("aod.Latency");
        let keys: Vec<&String> = rec.as_object().unwrap().keys().collect();
        let listed: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
        assert_eq!(keys, listed);
    }

    proptest::proptest! {
        /// From the start, every frame up to the last one seen is either seen or missed,
        /// whichever frames the observer lost and however often the last one is sent again.
        #[test]
        fn from_the_start_every_frame_is_seen_or_missed(
            kept in proptest::collection::vec(proptest::bool::ANY, 1..200),
            resent in proptest::collection::vec(0usize..200, 0..5),
        ) {
            let mut g = FrameGaps::new(true);
            let mut seen = 0u64;
            let mut last = 0u64;
            for (i, k) in kept.iter().enumerate() {
                let seq = i as u64 + 1;
                if *k {
                    g.see(seq);
                    seen += 1;
                    last = seq;
                    if resent.contains(&i) {
                        g.see(seq);
                    }
                }
            }
            proptest::prop_assert_eq!(seen + g.missed(), last);
        }
    }

    #[test]
    fn a_1280_frame_subsampled_to_640_takes_every_other_pixel_of_every_other_row() {
        let w = 1280u32;
        let (header, mut payload) = blank_frame(w, 720);
        // The pixel (x = 2, y = 4) is red; (x = 3, y = 4) is left out.
        let at = |x: u32, y: u32| ((y * w + x) * 3) as usize;
        payload[at(2, 4)] = 255;
        payload[at(3, 4) + 1] = 255;
        let (tw, th, rgb) = subsample(&header, &payload, 640).unwrap();
        assert_eq!((tw, th, rgb.len()), (640, 360, 640 * 360 * 3));
        assert_eq!(&rgb[(2 * 640 + 1) * 3..(2 * 640 + 1) * 3 + 3], &[255, 0, 0]);
        assert_eq!(rgb.iter().filter(|v| **v != 0).count(), 1);
    }

    #[test]
    fn a_frame_shorter_than_its_header_says_is_not_subsampled() {
        let header = FrameHeader {
            width: 64,
            height: 64,
            stride: 192,
            depth_offset: 100,
            ..Default::default()
        };
        assert!(subsample(&header, &[0u8; 100], 32).is_none());
    }

    #[test]
    fn attached_to_a_running_loop_the_frames_before_the_first_are_not_missed() {
        let mut g = FrameGaps::new(false);
        g.see(1000);
        g.see(1001);
        g.see(1004);
        assert_eq!(g.missed(), 2);
    }

    #[test]
    fn a_frame_sent_again_after_a_restart_is_no_gap() {
        let mut g = FrameGaps::new(true);
        for seq in [1, 2, 3, 3, 4] {
            g.see(seq);
        }
        assert_eq!(g.missed(), 0);
    }
}
