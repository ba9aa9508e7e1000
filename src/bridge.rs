//! Watching cells from afar over Zenoh: the bridge (`aod bridge`, one more observer process
//! of a run, like the recorder) and the remote monitor (`aod monitor --zenoh`).
//!
//! The bridge publishes the records the recorder writes (the same JSON, `crate::record`) on
//! `aod/<cell>/<service>`: `detection`, `belief`, `command`, `arm_state`, `heartbeat`,
//! `latency`, and, when `[bridge.frames]` asks for them, `frame` (a JPEG or PNG of the colour
//! image; its attachment is the frame's JSON header). It only publishes: it declares no
//! subscriber and no queryable, so nothing from the network reaches a stage. Its queues are
//! bounded and its publications use Zenoh's `Drop` congestion control, so a slow or absent
//! network costs dropped messages, counted, and never a stalled loop.
//!
//! ```
//! use aod::bridge::{key, service_of};
//! assert_eq!(key("cell-1", "detection"), "aod/cell-1/detection");
//! assert_eq!(service_of("aod/cell-1/belief"), Some(("cell-1", "belief")));
//! assert_eq!(service_of("elsewhere/x/y"), None);
//! ```

use crate::record::{Item, LatencyRecord, Output};
use aod_pipeline::config::{BridgeConfig, BridgeMode, FrameCompression};
use aod_pipeline::monitor::{Histograms, Hop, Progress};
use aod_pipeline::msg::{BeliefHeader, CommandMsg, FrameHeader};
use aod_stages::domain::Cell;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use zenoh::Wait;

/// The first segment of every key.
pub const PREFIX: &str = "aod";

/// The key a cell's service is published on: `aod/<cell>/<service>`.
pub fn key(cell: &str, service: &str) -> String {
    format!("{PREFIX}/{cell}/{service}")
}

/// The cell and service of a key `aod/<cell>/<service>` (`None` for any other key).
pub fn service_of(key: &str) -> Option<(&str, &str)> {
    let mut parts = key.split('/');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(PREFIX), Some(cell), Some(service), None) => Some((cell, service)),
        _ => None,
    }
}

/// Why the bridge or the remote monitor failed.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// Zenoh refused the session's configuration or could not open it.
    #[error("zenoh session: {0}")]
    Session(String),
    /// A frame could not be compressed.
    #[error("compressing a frame: {0}")]
    Encode(String),
}

/// Where a Zenoh session of AOD goes: its mode and endpoints. Multicast scouting is off and
/// nothing is listened on that is not named, so a session reaches only chosen addresses;
/// endpoints not reachable yet are retried in the background.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoints {
    /// Peer or client.
    pub mode: BridgeMode,
    /// `tcp/HOST:PORT` to connect to.
    pub connect: Vec<String>,
    /// `tcp/HOST:PORT` to listen on.
    pub listen: Vec<String>,
}

impl Endpoints {
    /// The endpoints of a `[bridge]` section.
    pub fn of(c: &BridgeConfig) -> Self {
        Endpoints {
            mode: c.mode,
            connect: c.connect.clone(),
            listen: c.listen.clone(),
        }
    }

    /// The Zenoh configuration.
    pub fn config(&self) -> Result<zenoh::Config, BridgeError> {
        let mut c = zenoh::Config::default();
        let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        let mode = match self.mode {
            BridgeMode::Peer => "\"peer\"",
            BridgeMode::Client => "\"client\"",
        };
        let set = |c: &mut zenoh::Config, k: &str, v: &str| {
            c.insert_json5(k, v)
                .map_err(|e| BridgeError::Session(format!("{k} = {v}: {e}")))
        };
        set(&mut c, "mode", mode)?;
        set(&mut c, "connect/endpoints", &json(&self.connect))?;
        set(&mut c, "listen/endpoints", &json(&self.listen))?;
        set(&mut c, "scouting/multicast/enabled", "false")?;
        // An absent router or peer is retried in the background, never a failed start: the
        // bridge must not keep a run from starting, and a desk may start before its cells.
        set(&mut c, "connect/exit_on_failure", "false")?;
        Ok(c)
    }

    /// Opens a session.
    pub fn open(&self) -> Result<zenoh::Session, BridgeError> {
        zenoh::open(self.config()?)
            .wait()
            .map_err(|e| BridgeError::Session(e.to_string()))
    }
}

/// What the bridge did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BridgeStats {
    /// Messages published per service.
    pub published: BTreeMap<String, u64>,
    /// Publications Zenoh refused (counted, never fatal).
    pub failed: u64,
    /// Small messages dropped because the network fell behind (the bounded queue was full).
    pub dropped: u64,
    /// Frames dropped because the network fell behind.
    pub frames_dropped: u64,
    /// Frames the bridge never read: overwritten in shared memory while it was off the CPU.
    #[serde(default)]
    pub frames_missed: u64,
    /// Frames left out by `[bridge.frames]` (every N, or off).
    pub frames_skipped: u64,
}

impl BridgeStats {
    /// One line for the log.
    pub fn render(&self) -> String {
        let total: u64 = self.published.values().sum();
        format!(
            "published {total} messages; dropped {} (network behind), {} refused; frames: {} \
             published, {} dropped, {} missed (bridge behind), {} left out",
            self.dropped,
            self.failed,
            self.published.get("frame").copied().unwrap_or(0),
            self.frames_dropped,
            self.frames_missed,
            self.frames_skipped
        )
    }
}

/// The bridge's output: the observer's items as Zenoh publications.
pub struct ZenohOutput {
    session: zenoh::Session,
    cell: String,
    compression: FrameCompression,
    stats: BridgeStats,
}

impl std::fmt::Debug for ZenohOutput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohOutput")
            .field("cell", &self.cell)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// A published frame's attachment: what the compressed image does not say, the frame header's
/// record (`aod_pipeline::msg::record`) and the image's format.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameInfo<'a> {
    /// The frame's header as published, its fields inline.
    #[serde(flatten)]
    pub header: &'a FrameHeader,
    /// `jpeg` or `png`.
    pub format: &'static str,
}

/// The colour image of a frame (`stride` bytes a row) compressed.
pub fn compress(
    rgb: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    how: FrameCompression,
) -> Result<Vec<u8>, BridgeError> {
    use image::ImageEncoder;
    let row = width as usize * 3;
    let mut tight = Vec::with_capacity(row * height as usize);
    for r in rgb.chunks(stride.max(1)).take(height as usize) {
        tight.extend_from_slice(r.get(..row).ok_or_else(|| {
            BridgeError::Encode(format!("a row of {} bytes, need {row}", r.len()))
        })?);
    }
    if tight.len() != row * height as usize {
        return Err(BridgeError::Encode(format!(
            "{} bytes for {width}x{height} rgb8",
            tight.len()
        )));
    }
    let mut out = Vec::new();
    let e = |e: image::ImageError| BridgeError::Encode(e.to_string());
    match how {
        FrameCompression::Jpeg => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80)
            .write_image(&tight, width, height, image::ColorType::Rgb8)
            .map_err(e)?,
        FrameCompression::Png => image::codecs::png::PngEncoder::new(&mut out)
            .write_image(&tight, width, height, image::ColorType::Rgb8)
            .map_err(e)?,
        FrameCompression::Off => {}
    }
    Ok(out)
}

impl ZenohOutput {
    /// Publishes as cell `cell` on `session`, frames compressed as `compression`.
    pub fn new(session: zenoh::Session, cell: &str, compression: FrameCompression) -> Self {
        ZenohOutput {
            session,
            cell: cell.to_string(),
            compression,
            stats: BridgeStats::default(),
        }
    }

    fn publish(
        &mut self,
        service: &str,
        payload: Vec<u8>,
        encoding: zenoh::bytes::Encoding,
        attachment: Option<Vec<u8>>,
    ) {
        let mut put = self
            .session
            .put(key(&self.cell, service), payload)
            .encoding(encoding)
            // A slow network drops, it never blocks the output thread for long.
            .congestion_control(zenoh::qos::CongestionControl::Drop);
        if let Some(a) = attachment {
            put = put.attachment(a);
        }
        match put.wait() {
            Ok(()) => *self.stats.published.entry(service.to_string()).or_insert(0) += 1,
            Err(e) => {
                self.stats.failed += 1;
                tracing::debug!("bridge: publishing {service}: {e}");
            }
        }
    }

    /// Waits at most `limit` for a subscriber of this cell's keys to be known (a desk or a
    /// router that forwards to one), so that a run whose desk is up loses none of its first
    /// messages to the connection being made; returns whether one was. Called before the
    /// stages start; a desk that is not there costs the run `limit` once, never the loop.
    pub fn wait_for_subscriber(&self, limit: std::time::Duration) -> bool {
        let Ok(publisher) = self
            .session
            .declare_publisher(key(&self.cell, "belief"))
            .wait()
        else {
            return false;
        };
        let until = std::time::Instant::now() + limit;
        loop {
            if publisher
                .matching_status()
                .wait()
                .is_ok_and(|m| m.matching())
            {
                return true;
            }
            if std::time::Instant::now() >= until {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    /// Closes the session; what was published.
    pub fn finish(self) -> BridgeStats {
        if let Err(e) = self.session.close().wait() {
            tracing::debug!("bridge: closing the session: {e}");
        }
        self.stats
    }
}

impl Output for ZenohOutput {
    type Error = BridgeError;
    fn put(&mut self, item: Item) -> Result<(), BridgeError> {
        match item {
            Item::Json(topic, _, bytes) => {
                let service = topic.trim_start_matches("/aod/");
                self.publish(
                    service,
                    bytes,
                    zenoh::bytes::Encoding::APPLICATION_JSON,
                    None,
                );
            }
            Item::Frame(f) => {
                let h = &f.header;
                let rgb = &f.payload[..(h.depth_offset as usize).min(f.payload.len())];
                let (encoding, format) = match self.compression {
                    FrameCompression::Off => return Ok(()),
                    FrameCompression::Jpeg => (zenoh::bytes::Encoding::IMAGE_JPEG, "jpeg"),
                    FrameCompression::Png => (zenoh::bytes::Encoding::IMAGE_PNG, "png"),
                };
                let image = compress(rgb, h.width, h.height, h.stride as usize, self.compression)?;
                let info = FrameInfo { header: h, format };
                let attachment = serde_json::to_vec(&info).ok();
                self.publish("frame", image, encoding, attachment);
            }
            // Foxglove's own messages are for recordings; the records carry the same data.
            Item::Transform(..) | Item::Annotation(..) => {}
        }
        Ok(())
    }
}

/// What the remote monitor knows of one cell.
#[derive(Default)]
struct CellState {
    hops: Histograms<Hop>,
    steps: u64,
    ended: Option<(u8, u64)>,
    last_beliefs: u64,
}

/// The remote monitor: every cell it hears, by name, with its progress and latencies.
#[derive(Default)]
pub struct RemoteMonitor {
    cells: BTreeMap<String, CellState>,
    runs_ended: u64,
}

impl std::fmt::Debug for RemoteMonitor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteMonitor")
            .field("cells", &self.cells.keys().collect::<Vec<_>>())
            .field("runs_ended", &self.runs_ended)
            .finish()
    }
}

impl RemoteMonitor {
    /// An empty monitor.
    pub fn new() -> Self {
        Self::default()
    }

    /// One publication heard on `key`; returns the lines to show (a progress line after a
    /// belief, the end of a run with the cell's latency table after a stop command).
    pub fn on_sample(&mut self, key: &str, payload: &[u8]) -> Vec<String> {
        let Some((cell, service)) = service_of(key) else {
            return Vec::new();
        };
        let state = self.cells.entry(cell.to_string()).or_default();
        let mut lines = Vec::new();
        match service {
            "belief" => {
                if let Ok(b) = serde_json::from_slice::<BeliefHeader>(payload)
                    && let Some(p) = progress(&b)
                {
                    state.last_beliefs += 1;
                    state.steps = state.steps.max(b.header.step + 1);
                    lines.push(format!("[{cell}] {p}"));
                }
            }
            "latency" => {
                if let Ok(l) = serde_json::from_slice::<LatencyRecord>(payload) {
                    for hop in Hop::ALL {
                        if let Some(ns) = l.hops_ns.get(hop.name()) {
                            state.hops.record(hop, *ns);
                        }
                    }
                }
            }
            "command" => {
                if let Ok(c) = serde_json::from_slice::<CommandMsg>(payload)
                    && c.stop != 0
                    && state.ended.is_none()
                {
                    state.ended = Some((c.stop, c.header.step));
                    self.runs_ended += 1;
                    let why = match aod_stages::stage::StopReason::from_code(c.stop) {
                        Some(aod_stages::stage::StopReason::Reached) => "target reached",
                        Some(aod_stages::stage::StopReason::StepLimit) => "step limit",
                        _ => "stopped",
                    };
                    lines.push(format!(
                        "[{cell}] run ended: {why} after {} steps",
                        state.steps
                    ));
                    lines.push(latency_table(cell, &state.hops));
                }
            }
            _ => {}
        }
        lines
    }

    /// Runs heard to their end (a command with a stop code), over all cells.
    pub fn runs_ended(&self) -> u64 {
        self.runs_ended
    }

    /// The cells heard so far.
    pub fn cells(&self) -> Vec<String> {
        self.cells.keys().cloned().collect()
    }

    /// The latency table of every cell heard.
    pub fn tables(&self) -> String {
        self.cells
            .iter()
            .map(|(name, c)| latency_table(name, &c.hops))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// The progress line of a belief, as `aod run` prints it.
fn progress(b: &BeliefHeader) -> Option<Progress> {
    Some(Progress {
        step: b.header.step,
        viewpoint: Cell::new(usize::from(b.row), usize::from(b.col))?,
        confidence: (b.detected == 1).then_some(b.confidence),
        best: Cell::new(usize::from(b.best_row), usize::from(b.best_col))?,
        best_confidence: b.best_confidence,
        ess: b.ess,
    })
}

/// A cell's hop latencies: count, p50, p99, max in µs.
fn latency_table(cell: &str, hops: &Histograms<Hop>) -> String {
    let mut s = format!(
        "[{cell}] {:<20} {:>6} {:>10} {:>10} {:>10}\n",
        "hop", "count", "p50 µs", "p99 µs", "max µs"
    );
    for (hop, h) in hops.iter() {
        let us = |ns: u64| ns as f64 / 1000.0;
        let _ = writeln!(
            s,
            "[{cell}] {:<20} {:>6} {:>10.1} {:>10.1} {:>10.1}",
            hop.name(),
            h.len(),
            us(h.value_at_quantile(0.5)),
            us(h.value_at_quantile(0.99)),
            us(h.max())
        );
    }
    s.trim_end().to_string()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_pipeline::msg::{Header, StageId};

    #[test]
    fn a_key_of_another_depth_names_no_service() {
        assert_eq!(service_of("aod/c1"), None);
        assert_eq!(service_of("aod/c1/frame/extra"), None);
    }

    #[test]
    fn a_belief_makes_a_progress_line_named_by_its_cell() {
        let mut m = RemoteMonitor::new();
        let b = BeliefHeader {
            header: Header::next(None, StageId::Estimate, 1, 0),
            particles: 10,
            dim: 2,
            ess: 9.0,
            row: 3,
            col: 4,
            detected: 1,
            confidence: 0.5,
            best_row: 5,
            best_col: 6,
            best_confidence: 0.9,
            ..BeliefHeader::default()
        };
        let lines = m.on_sample("aod/c7/belief", &serde_json::to_vec(&b).unwrap());
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(lines[0].starts_with("[c7] step   0"), "{}", lines[0]);
    }

    #[test]
    fn a_stop_command_ends_the_run_with_its_latency_table() {
        let mut m = RemoteMonitor::new();
        let l = LatencyRecord {
            step: 0,
            hops_ns: [("capture_to_detect".to_string(), 5000)].into(),
        };
        m.on_sample("aod/c1/latency", &serde_json::to_vec(&l).unwrap());
        let c = CommandMsg {
            header: Header::next(None, StageId::Plan, 1, 0),
            stop: 2,
            ..CommandMsg::default()
        };
        let lines = m.on_sample("aod/c1/command", &serde_json::to_vec(&c).unwrap());
        assert_eq!(m.runs_ended(), 1);
        assert!(lines[0].contains("run ended"), "{lines:?}");
        assert!(lines[1].contains("capture_to_detect"), "{lines:?}");
    }

    #[test]
    fn a_frame_with_padded_rows_compresses_to_a_png_of_its_pixels() {
        // 2x2 pixels, rows padded to 8 bytes.
        let rgb = [1u8, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        let png = compress(&rgb, 2, 2, 8, FrameCompression::Png).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(
            img.as_raw().as_slice(),
            &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
        );
    }

    #[test]
    fn a_session_config_never_scouts_by_multicast() {
        let e = Endpoints {
            mode: BridgeMode::Peer,
            connect: vec![],
            listen: vec!["tcp/127.0.0.1:0".into()],
        };
        let c = e.config().unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
    }
}
