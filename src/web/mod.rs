//! The cell in a browser: `aod monitor --web [ADDR]` (and `aod run --web ADDR`) serves one
//! page that shows a run live — the camera's picture with the detection box, the step and the
//! mission's state, the belief over the hemisphere grid, each hop's latency and the five
//! stages' health. See docs/web.md.
//!
//! Three parts, each its own module:
//! - [`Hub`] (this file): what the page shows of every cell it hears, built from the records
//!   the recorder and the bridge already carry (`crate::record`: the same JSON, whether it
//!   came from shared memory or from Zenoh), and a version number that the server waits on.
//!   The belief's heat map follows from the belief record alone: the model is linear in θ
//!   (`C = φ(p)ᵀθ`), so each viewpoint's predicted confidence and its spread are `φᵀm` and
//!   `√(φᵀΣφ)` from the record's mean and covariance; the basis follows from θ's dimension and
//!   the hemisphere's radius from a detection's camera position.
//! - [`http`]: a small read-only HTTP/1.1 server on std's sockets (GET and HEAD only, bounded
//!   connections, bounded header size, read and write timeouts) that serves the page, its
//!   state as JSON and as server-sent events, and the latest frame as JPEG.
//! - [`source`]: where the hub's records come from: the loop's shared memory (an observer
//!   output, like the recorder's and the bridge's) or Zenoh (`--zenoh`, cells far away).
//!
//! ```
//! use aod::web::Hub;
//! let hub = Hub::new();
//! let cmd = aod_pipeline::msg::CommandMsg { stop: 1, ..Default::default() };
//! hub.record("cell-1", "command", &serde_json::to_vec(&cmd)?);
//! let state = hub.state("cell-1");
//! assert_eq!(state.cells, vec!["cell-1".to_string()]);
//! assert_eq!(state.view.map(|v| v.state), Some("reached"));
//! # Ok::<(), serde_json::Error>(())
//! ```

pub mod http;
pub mod source;

pub use crate::belief::BeliefMap;

use aod_pipeline::monitor::{Histograms, Hop};
use aod_pipeline::msg::{
    ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, HeartbeatMsg, StageId,
};
use aod_stages::domain::Cell;
use aod_stages::stage::StopReason;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Steps of latency history the page plots.
pub const HISTORY: usize = 120;
/// Viewpoints of the trajectory kept (a mission is far shorter).
const TRAJECTORY: usize = 1000;
/// Detections kept to pair a frame with its box (frames are sampled, detections are not).
const DETECTIONS: usize = 64;

/// A compressed camera picture for the page.
#[derive(Debug, Clone)]
pub struct Picture {
    /// The image's bytes.
    pub bytes: Arc<Vec<u8>>,
    /// `image/jpeg` or `image/png`.
    pub content_type: &'static str,
    /// The frame's sequence number.
    pub seq: u64,
    /// The frame's step.
    pub step: u64,
    /// The frame's own size, pixels (the detection box is in these pixels).
    pub width: u32,
    /// The frame's own height.
    pub height: u32,
}

/// What the page knows of one stage.
#[derive(Debug, Clone, Default)]
struct StageView {
    pid: u32,
    restarts: u64,
    deadline_misses: u64,
    errors: u64,
    processed: u64,
    last_step: u64,
    heard: Option<Instant>,
}

/// What the page knows of one cell's mission.
#[derive(Default)]
struct CellView {
    /// Missions seen on this cell (a new one replaces the last on the page).
    mission: u64,
    /// The highest step heard.
    step: u64,
    /// Whether any message of the mission was heard (a mission starts with its first one).
    started: bool,
    /// The stop code and the step of the command that ended the mission.
    ended: Option<(u8, u64)>,
    picture: Option<Picture>,
    detections: VecDeque<DetectionMsg>,
    radius: Option<f64>,
    belief: Option<BeliefHeader>,
    trajectory: Vec<Cell>,
    next: Option<Cell>,
    hops: Histograms<Hop>,
    history: VecDeque<HistoryPoint>,
    stages: [StageView; 5],
}

/// One step's latencies on the page's plot, microseconds.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct HistoryPoint {
    /// The step.
    pub step: u64,
    /// Hop name → microseconds (the hops the command carries and `end_to_end`).
    pub us: BTreeMap<String, f64>,
}

impl CellView {
    /// Whether a message of step `step` belongs to a new mission: one that starts over after
    /// the last ended, or a step far behind the highest heard (a run started again after the
    /// last was killed). Messages of one step arrive on several services in any order, so
    /// one step back is the same mission.
    fn is_new_mission(&self, step: u64) -> bool {
        self.started && (self.ended.is_some_and(|(_, at)| step < at) || step + 2 <= self.step)
    }

    /// Notes a message of `step`, starting a new mission first if it belongs to one.
    fn heard(&mut self, step: u64) {
        if self.is_new_mission(step) {
            let mission = self.mission + 1;
            *self = CellView {
                mission,
                ..CellView::default()
            };
        }
        if !self.started {
            self.started = true;
            self.mission = self.mission.max(1);
        }
        self.step = self.step.max(step);
    }

    fn on_detection(&mut self, d: DetectionMsg) {
        self.heard(d.header.step);
        let p = d.position;
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        if r.is_finite() && r > 0.0 {
            self.radius = Some(r);
        }
        if let Some(cell) = Cell::new(d.row.into(), d.col.into())
            && self.trajectory.last() != Some(&cell)
            && self.trajectory.len() < TRAJECTORY
        {
            self.trajectory.push(cell);
        }
        if self.detections.len() == DETECTIONS {
            self.detections.pop_front();
        }
        self.detections.push_back(d);
    }

    fn on_belief(&mut self, b: BeliefHeader) {
        self.heard(b.header.step);
        self.belief = Some(b);
    }

    fn on_command(&mut self, c: CommandMsg) {
        self.heard(c.header.step);
        self.next = Cell::new(c.row.into(), c.col.into());
        if c.stop != 0 && self.ended.is_none() {
            self.ended = Some((c.stop, c.header.step));
            self.next = None;
        }
    }

    fn on_latency(&mut self, l: crate::record::LatencyRecord) {
        let mut us = BTreeMap::new();
        for hop in Hop::ALL {
            if let Some(ns) = l.hops_ns.get(hop.name()) {
                self.hops.record(hop, *ns);
                us.insert(hop.name().to_string(), *ns as f64 / 1e3);
            }
        }
        if self.history.len() == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back(HistoryPoint { step: l.step, us });
    }

    fn on_heartbeat(&mut self, h: HeartbeatMsg, now: Instant) {
        let Some(slot) = self.stages.get_mut(h.header.stage as usize) else {
            return;
        };
        if slot.pid != 0 && h.pid != 0 && slot.pid != h.pid {
            slot.restarts += 1;
        }
        slot.pid = h.pid;
        slot.deadline_misses = h.deadline_misses;
        slot.errors = h.errors;
        slot.processed = h.processed;
        slot.last_step = h.last_step;
        slot.heard = Some(now);
    }

    fn on_picture(&mut self, p: Picture) {
        self.heard(p.step);
        self.picture = Some(p);
    }

    fn view(&self, now: Instant) -> View {
        let state = match self.ended.map(|(code, _)| StopReason::from_code(code)) {
            None => "running",
            Some(Some(StopReason::Reached)) => "reached",
            Some(Some(StopReason::StepLimit)) => "step limit",
            Some(_) => "stopped",
        };
        let frame = self.picture.as_ref().map(|p| FrameView {
            seq: p.seq,
            step: p.step,
            width: p.width,
            height: p.height,
            detection: self
                .detections
                .iter()
                .rev()
                .find(|d| d.frame_seq == p.seq)
                .map(DetectionView::of),
        });
        let hops = Hop::ALL
            .iter()
            .filter_map(|hop| {
                let h = self.hops.get(*hop)?;
                Some(HopView {
                    name: hop.name(),
                    p50_us: h.value_at_quantile(0.5) as f64 / 1e3,
                    p99_us: h.value_at_quantile(0.99) as f64 / 1e3,
                    count: h.len(),
                })
            })
            .collect();
        let stages = StageId::ALL
            .iter()
            .zip(&self.stages)
            .map(|(id, s)| StageRow {
                name: id.name(),
                pid: s.pid,
                restarts: s.restarts,
                deadline_misses: s.deadline_misses,
                errors: s.errors,
                processed: s.processed,
                last_step: s.last_step,
                heartbeat_age_ms: s
                    .heard
                    .map(|t| now.saturating_duration_since(t).as_secs_f64() * 1e3),
            })
            .collect();
        View {
            mission: self.mission,
            step: self.step,
            state,
            ended_at: self.ended.map(|(_, step)| step),
            frame,
            detection: self.detections.back().map(DetectionView::of),
            belief: self
                .belief
                .as_ref()
                .and_then(|b| BeliefMap::of(b, self.radius?)),
            trajectory: self.trajectory.iter().map(|c| [c.row, c.col]).collect(),
            next: self.next.map(|c| [c.row, c.col]),
            latency: LatencyView {
                hops,
                history: self.history.iter().cloned().collect(),
            },
            stages,
        }
    }
}

/// The page's view of the detection of a frame.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct DetectionView {
    /// The frame's sequence number.
    pub frame_seq: u64,
    /// Whether the target was detected.
    pub detected: bool,
    /// The confidence (`None` on a miss).
    pub confidence: Option<f64>,
    /// The box `[x0, y0, x1, y1]` in the frame's pixels (`None` on a miss).
    pub bbox: Option<[f32; 4]>,
    /// The viewpoint `[row, col]`.
    pub cell: [u8; 2],
}

impl DetectionView {
    fn of(d: &DetectionMsg) -> Self {
        let detected = d.detected == 1;
        DetectionView {
            frame_seq: d.frame_seq,
            detected,
            confidence: detected.then_some(d.confidence),
            bbox: detected.then_some(d.bbox),
            cell: [d.row, d.col],
        }
    }
}

/// The latest picture's particulars (the bytes are at `/frame.jpg`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FrameView {
    /// The frame's sequence number (the page fetches the picture when it changes).
    pub seq: u64,
    /// Its step.
    pub step: u64,
    /// The frame's width, pixels.
    pub width: u32,
    /// The frame's height, pixels.
    pub height: u32,
    /// The detection of this frame, once heard.
    pub detection: Option<DetectionView>,
}

/// One hop's latency on the page.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct HopView {
    /// The hop's name (`arm_to_capture`, …, `end_to_end`).
    pub name: &'static str,
    /// Median, microseconds.
    pub p50_us: f64,
    /// 99th percentile, microseconds.
    pub p99_us: f64,
    /// Steps measured.
    pub count: u64,
}

/// The latency panel.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LatencyView {
    /// Each hop measured so far, in loop order.
    pub hops: Vec<HopView>,
    /// The last [`HISTORY`] steps.
    pub history: Vec<HistoryPoint>,
}

/// One stage's row on the page.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StageRow {
    /// The stage.
    pub name: &'static str,
    /// Its process id (0 until heard).
    pub pid: u32,
    /// Restarts seen (its process id changed).
    pub restarts: u64,
    /// Steps over its deadline.
    pub deadline_misses: u64,
    /// Errors of its logic.
    pub errors: u64,
    /// Inputs processed.
    pub processed: u64,
    /// The step of its last input.
    pub last_step: u64,
    /// Milliseconds since its last heartbeat was heard (`None`: never).
    pub heartbeat_age_ms: Option<f64>,
}

/// What the page shows of one cell.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct View {
    /// The mission's number on this page (from 1; a new one replaces the last).
    pub mission: u64,
    /// The highest step heard.
    pub step: u64,
    /// `running`, `reached`, `step limit` or `stopped`.
    pub state: &'static str,
    /// The step of the command that ended the mission.
    pub ended_at: Option<u64>,
    /// The latest picture.
    pub frame: Option<FrameView>,
    /// The latest detection.
    pub detection: Option<DetectionView>,
    /// The belief's map, once a belief and a detection were heard.
    pub belief: Option<BeliefMap>,
    /// The viewpoints measured, in order, `[row, col]`.
    pub trajectory: Vec<[u8; 2]>,
    /// Where the last command sends the camera (`None` once the mission ended).
    pub next: Option<[u8; 2]>,
    /// The latency panel.
    pub latency: LatencyView,
    /// The five stages, in loop order.
    pub stages: Vec<StageRow>,
}

/// The page's state: every cell heard, and the view of the one asked for.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct State {
    /// The hub's version (it grows with every message heard).
    pub version: u64,
    /// The cells heard, by name.
    pub cells: Vec<String>,
    /// The cell shown (the one asked for, or the first heard).
    pub cell: Option<String>,
    /// Its view.
    pub view: Option<View>,
}

/// What a hub heard in all, for the observer's figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct Heard {
    /// Records taken.
    pub records: u64,
    /// Records that did not decode (counted, left out).
    pub malformed: u64,
    /// Pictures taken.
    pub pictures: u64,
}

struct Inner {
    version: u64,
    cells: BTreeMap<String, CellView>,
    heard: Heard,
    closed: bool,
}

/// What the page shows of every cell heard, shared by the sources (writers) and the server's
/// connections (readers), with a version to wait on. A writer holds the lock for one record's
/// bookkeeping; a reader for one snapshot, so neither waits on the other for long.
pub struct Hub {
    inner: Mutex<Inner>,
    changed: Condvar,
}

impl std::fmt::Debug for Hub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hub")
            .field("version", &self.lock().version)
            .finish_non_exhaustive()
    }
}

impl Default for Hub {
    fn default() -> Self {
        Self::new()
    }
}

impl Hub {
    /// A hub that has heard nothing.
    pub fn new() -> Self {
        Hub {
            inner: Mutex::new(Inner {
                version: 0,
                cells: BTreeMap::new(),
                heard: Heard::default(),
                closed: false,
            }),
            changed: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves plain data behind: keep serving it.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn update(&self, f: impl FnOnce(&mut Inner)) {
        let mut g = self.lock();
        f(&mut g);
        g.version += 1;
        drop(g);
        self.changed.notify_all();
    }

    /// Takes one JSON record of `cell`'s `service` (`detection`, `belief`, `command`,
    /// `arm_state`, `heartbeat`, `latency`: the recorder's and the bridge's records). A
    /// record that does not decode is counted and left out; an unknown service is ignored.
    pub fn record(&self, cell: &str, service: &str, json: &[u8]) {
        fn decode<T: serde::de::DeserializeOwned>(json: &[u8]) -> Option<T> {
            serde_json::from_slice(json).ok()
        }
        let now = Instant::now();
        self.update(|g| {
            let view = g.cells.entry(cell.to_string()).or_default();
            let ok = match service {
                "detection" => decode::<DetectionMsg>(json).map(|d| view.on_detection(d)),
                "belief" => decode::<BeliefHeader>(json).map(|b| view.on_belief(b)),
                "command" => decode::<CommandMsg>(json).map(|c| view.on_command(c)),
                "latency" => {
                    decode::<crate::record::LatencyRecord>(json).map(|l| view.on_latency(l))
                }
                "heartbeat" => decode::<HeartbeatMsg>(json).map(|h| view.on_heartbeat(h, now)),
                // The one hop a command does not carry: plan → arm.
                "arm_state" => {
                    decode::<ArmStateMsg>(json).map(|a| view.hops.record_arm_state(&a.header))
                }
                _ => Some(()),
            };
            match ok {
                Some(()) => g.heard.records += 1,
                None => g.heard.malformed += 1,
            }
        });
    }

    /// Counts something heard that could not be taken (a picture without its header).
    pub fn malformed(&self) {
        self.update(|g| g.heard.malformed += 1);
    }

    /// Takes `cell`'s latest picture.
    pub fn picture(&self, cell: &str, picture: Picture) {
        self.update(|g| {
            g.cells
                .entry(cell.to_string())
                .or_default()
                .on_picture(picture);
            g.heard.pictures += 1;
        });
    }

    /// The latest picture of `cell` (or of the first cell heard).
    pub fn latest_picture(&self, cell: Option<&str>) -> Option<Picture> {
        let g = self.lock();
        pick(&g.cells, cell).and_then(|(_, v)| v.picture.clone())
    }

    /// The page's state with `cell`'s view (the first cell heard when `cell` is `None` or
    /// not heard).
    pub fn state(&self, cell: &str) -> State {
        self.state_of(Some(cell))
    }

    /// [`Hub::state`] with the cell optional.
    pub fn state_of(&self, cell: Option<&str>) -> State {
        let now = Instant::now();
        let g = self.lock();
        let picked = pick(&g.cells, cell);
        State {
            version: g.version,
            cells: g.cells.keys().cloned().collect(),
            cell: picked.map(|(name, _)| name.clone()),
            view: picked.map(|(_, v)| v.view(now)),
        }
    }

    /// Waits until the version passes `seen`, at most `limit`; returns the version then, or
    /// `None` once the hub is closed.
    pub fn wait_past(&self, seen: u64, limit: Duration) -> Option<u64> {
        let g = self.lock();
        let (g, _) = self
            .changed
            .wait_timeout_while(g, limit, |g| g.version <= seen && !g.closed)
            .unwrap_or_else(|e| e.into_inner());
        (!g.closed).then_some(g.version)
    }

    /// Closes the hub: every waiter returns (the server is shutting down).
    pub fn close(&self) {
        self.lock().closed = true;
        self.changed.notify_all();
    }

    /// What the hub heard in all.
    pub fn heard(&self) -> Heard {
        self.lock().heard
    }
}

/// `cell`'s entry, or the first cell's when `cell` is `None` or unknown.
fn pick<'a>(
    cells: &'a BTreeMap<String, CellView>,
    cell: Option<&str>,
) -> Option<(&'a String, &'a CellView)> {
    cell.and_then(|c| cells.get_key_value(c))
        .or_else(|| cells.iter().next())
}

/// A picture of a frame for the page: its colour image shrunk to at most `max_width` wide
/// ([`crate::record::subsample`]) and compressed as JPEG.
pub fn thumbnail(
    h: &FrameHeader,
    payload: &[u8],
    max_width: u32,
) -> Result<Vec<u8>, crate::bridge::BridgeError> {
    let (w, hgt, rgb) = crate::record::subsample(h, payload, max_width).ok_or_else(|| {
        crate::bridge::BridgeError::Encode(format!(
            "a {}x{} frame with stride {} in {} bytes",
            h.width,
            h.height,
            h.stride,
            payload.len()
        ))
    })?;
    jpeg(&rgb, w, hgt)
}

/// Tight RGB rows compressed as JPEG.
pub fn jpeg(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, crate::bridge::BridgeError> {
    crate::bridge::compress(
        rgb,
        w,
        h,
        w as usize * 3,
        aod_pipeline::config::FrameCompression::Jpeg,
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_pipeline::msg::Header;

    fn json<T: Serialize>(v: &T) -> Vec<u8> {
        serde_json::to_vec(v).unwrap()
    }

    fn detection(step: u64, row: u8, col: u8) -> DetectionMsg {
        DetectionMsg {
            header: Header::next(None, StageId::Detect, step + 1, step),
            frame_seq: step + 1,
            position: [0.3, 0.0, 0.4],
            row,
            col,
            detected: 1,
            confidence: 0.8,
            bbox: [10.0, 20.0, 30.0, 40.0],
            ..Default::default()
        }
    }

    fn command(step: u64, stop: u8) -> CommandMsg {
        CommandMsg {
            header: Header::next(None, StageId::Plan, step + 1, step),
            row: 1,
            col: 2,
            stop,
            ..Default::default()
        }
    }

    #[test]
    fn the_trajectory_lists_each_viewpoint_measured_in_order_once_per_visit() {
        let hub = Hub::new();
        for (step, (r, c)) in [(0, 0), (0, 1), (0, 1), (1, 1)].into_iter().enumerate() {
            hub.record("c", "detection", &json(&detection(step as u64, r, c)));
        }
        let v = hub.state("c").view.unwrap();
        assert_eq!(v.trajectory, vec![[0, 0], [0, 1], [1, 1]]);
        assert_eq!(v.step, 3);
    }

    #[test]
    fn the_ended_mission_stays_until_a_new_one_starts_and_then_is_replaced() {
        let hub = Hub::new();
        for step in 0..5 {
            hub.record("c", "detection", &json(&detection(step, 0, step as u8)));
        }
        hub.record("c", "command", &json(&command(4, 1)));
        let v = hub.state("c").view.unwrap();
        assert_eq!((v.mission, v.state, v.ended_at), (1, "reached", Some(4)));
        hub.record("c", "command", &json(&command(4, 1)));
        assert_eq!(hub.state("c").view.unwrap().mission, 1);
        hub.record("c", "detection", &json(&detection(0, 2, 2)));
        let v = hub.state("c").view.unwrap();
        assert_eq!((v.mission, v.state, v.step), (2, "running", 0));
        assert_eq!(v.trajectory, vec![[2, 2]]);
    }

    #[test]
    fn a_run_started_over_without_an_end_is_a_new_mission() {
        let hub = Hub::new();
        for step in 0..6 {
            hub.record("c", "detection", &json(&detection(step, 0, 0)));
        }
        hub.record("c", "detection", &json(&detection(0, 1, 1)));
        assert_eq!(hub.state("c").view.unwrap().mission, 2);
    }

    #[test]
    fn a_message_one_step_behind_is_the_same_mission() {
        let hub = Hub::new();
        hub.record("c", "detection", &json(&detection(5, 0, 0)));
        hub.record("c", "command", &json(&command(4, 0)));
        assert_eq!(hub.state("c").view.unwrap().mission, 1);
    }

    #[test]
    fn a_stage_whose_process_id_changes_counts_a_restart() {
        let hub = Hub::new();
        let beat = |pid: u32| HeartbeatMsg {
            header: Header::next(None, StageId::Detect, 1, 0),
            pid,
            deadline_misses: 2,
            ..Default::default()
        };
        hub.record("c", "heartbeat", &json(&beat(10)));
        hub.record("c", "heartbeat", &json(&beat(10)));
        hub.record("c", "heartbeat", &json(&beat(11)));
        let v = hub.state("c").view.unwrap();
        let detect = v.stages.iter().find(|s| s.name == "detect").unwrap();
        assert_eq!(
            (detect.pid, detect.restarts, detect.deadline_misses),
            (11, 1, 2)
        );
        assert!(detect.heartbeat_age_ms.is_some());
    }

    #[test]
    fn a_record_that_does_not_decode_is_counted_and_changes_nothing() {
        let hub = Hub::new();
        hub.record("c", "belief", b"{not json");
        hub.record("c", "detection", b"[1,2]");
        assert_eq!(hub.heard().malformed, 2);
        let v = hub.state("c").view.unwrap();
        assert_eq!((v.step, v.belief.is_none()), (0, true));
    }

    #[test]
    fn the_picture_carries_the_box_of_its_own_frame() {
        let hub = Hub::new();
        hub.picture(
            "c",
            Picture {
                bytes: Arc::new(vec![1, 2, 3]),
                content_type: "image/jpeg",
                seq: 3,
                step: 2,
                width: 1280,
                height: 720,
            },
        );
        hub.record("c", "detection", &json(&detection(2, 0, 0)));
        hub.record("c", "detection", &json(&detection(3, 0, 1)));
        let f = hub.state("c").view.unwrap().frame.unwrap();
        assert_eq!(f.detection.map(|d| d.frame_seq), Some(3));
        assert_eq!(hub.latest_picture(None).map(|p| p.seq), Some(3));
    }

    #[test]
    fn an_unknown_cell_shows_the_first_heard() {
        let hub = Hub::new();
        hub.record("b", "command", &json(&command(0, 0)));
        hub.record("a", "command", &json(&command(0, 0)));
        let s = hub.state("zz");
        assert_eq!(s.cells, vec!["a".to_string(), "b".to_string()]);
        assert_eq!(s.cell.as_deref(), Some("a"));
    }

    #[test]
    fn a_waiter_wakes_on_a_record_and_on_close() {
        let hub = Arc::new(Hub::new());
        let v0 = hub.state_of(None).version;
        let h = hub.clone();
        let t = std::thread::spawn(move || h.wait_past(v0, Duration::from_secs(30)));
        hub.record("c", "command", &json(&command(0, 0)));
        assert!(t.join().unwrap().is_some_and(|v| v > v0));
        hub.close();
        assert_eq!(hub.wait_past(u64::MAX, Duration::from_secs(30)), None);
    }

    #[test]
    fn a_thumbnail_of_a_1280_frame_is_at_most_640_wide() {
        let (header, payload) = crate::record::blank_frame(1280, 720);
        let jpeg = thumbnail(&header, &payload, 640).unwrap();
        let img = image::load_from_memory(&jpeg).unwrap();
        assert_eq!((img.width(), img.height()), (640, 360));
    }
}
