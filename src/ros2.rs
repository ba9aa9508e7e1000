//! The loop as ROS 2 topics: `aod ros2` (one more observer process of a run, like the recorder
//! and the bridge) publishes what it observes over DDS (RTPS, `rustdds`), as ROS 2 nodes on
//! rmw_fastrtps or rmw_cyclonedds see topics: the DDS topic `rt/<ns>/...`, the type
//! `pkg::msg::dds_::Name_`, plain CDR payloads written by AOD's own codec
//! ([`aod_stages::ros2`]).
//!
//! | topic (namespace `/aod`) | type | QoS | from |
//! |---|---|---|---|
//! | `/aod/camera/color/image_raw` | `sensor_msgs/msg/Image` `rgb8` | sensor data (best effort, keep last 5) | every `images_every`-th frame |
//! | `/aod/camera/depth/image_raw` | `sensor_msgs/msg/Image` `16UC1` (mm) | sensor data | the same frames |
//! | `/aod/camera/color/camera_info` | `sensor_msgs/msg/CameraInfo` | sensor data | with each image |
//! | `/aod/commanded_pose` | `geometry_msgs/msg/PoseStamped` (base frame) | reliable, keep last 10 | every command |
//! | `/tf` | `tf2_msgs/msg/TFMessage`: base → tool0 → camera optical frame | reliable, keep last 100 | every arm state |
//! | `/aod/detections` | `vision_msgs/msg/Detection2DArray` | reliable, keep last 10 | every detection (empty on a miss) |
//! | `/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | reliable, keep last 10 | every stage heartbeat, every hop latency record |
//!
//! It only publishes: no subscriber, so nothing from the network reaches a stage; its queue
//! is bounded (the observer's), a write that fails is counted, and a slow network costs
//! dropped messages, never a stalled loop.
//!
//! ```
//! use aod::ros2::{dds_topic, dds_type};
//! assert_eq!(dds_topic("/aod", "camera/color/image_raw"), "rt/aod/camera/color/image_raw");
//! assert_eq!(dds_type("sensor_msgs/msg/Image"), "sensor_msgs::msg::dds_::Image_");
//! ```

use crate::record::{Item, Output};
use aod_drivers::ros2::{AsIs, Cdr, reliable, sensor_data};
pub use aod_drivers::ros2::{dds_topic, dds_type};
use aod_pipeline::config::Ros2Config;
use aod_pipeline::msg::{CommandMsg, DetectionMsg, FrameHeader, HeartbeatMsg, StageId};
use aod_stages::ros2::msg::{
    self as m, CameraInfo, Header, Pose, RegionOfInterest, Time, TransformStamped,
};
use rustdds::no_key::DataWriter;
use rustdds::{DomainParticipant, QosPolicies, StatusEvented, TopicKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Why the publisher failed.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// The DDS participant, a topic or a writer could not be made.
    #[error("DDS: {0}")]
    Dds(String),
}

/// What `aod ros2` published (its `--json` figures; `aod run` adds them to its summary).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Ros2Stats {
    /// Messages published, by ROS 2 topic.
    pub published: BTreeMap<String, u64>,
    /// Writes DDS refused (counted, never retried).
    pub write_errors: u64,
    /// Records that did not decode (counted, skipped).
    pub malformed: u64,
    /// Small messages dropped by the observer's queue.
    pub dropped: u64,
    /// Frames dropped by the observer's queue.
    pub frames_dropped: u64,
    /// Frames lost in shared memory before the observer read them.
    pub frames_missed: u64,
    /// Frames not published (`images_every`).
    pub frames_skipped: u64,
}

impl Ros2Stats {
    /// One line for a person.
    pub fn render(&self) -> String {
        let each: Vec<String> = self
            .published
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect();
        format!(
            "published {}; {} write errors, {} malformed, {} + {} frames dropped, {} frames missed",
            each.join(", "),
            self.write_errors,
            self.malformed,
            self.dropped,
            self.frames_dropped,
            self.frames_missed
        )
    }
}

struct Writer {
    topic: String,
    writer: DataWriter<Cdr, AsIs>,
}

/// The publisher of one loop (the [`Output`] of `aod ros2`).
pub struct Ros2Output {
    color: Writer,
    depth: Writer,
    info: Writer,
    pose: Writer,
    tf: Writer,
    detections: Writer,
    diagnostics: Writer,
    base: String,
    hand_eye: nalgebra::Isometry3<f64>,
    /// CLOCK_REALTIME − CLOCK_MONOTONIC when the publisher started: the loop stamps its
    /// messages on the monotonic clock, ROS 2 stamps on the system clock.
    epoch_offset_ns: i128,
    stats: Ros2Stats,
    /// Last: dropped after its writers (fields drop in order), which it must outlive.
    _participant: DomainParticipant,
}

/// Nanoseconds on `clock` now (0 if it cannot be read).
fn clock_ns(clock: nix::time::ClockId) -> i128 {
    nix::time::clock_gettime(clock).map_or(0, |t| {
        i128::from(t.tv_sec()) * 1_000_000_000 + i128::from(t.tv_nsec())
    })
}

/// The camera's optical frame, as realsense2_camera names it.
const CAMERA_FRAME: &str = "camera_color_optical_frame";
/// The flange's frame, as UR's description names it.
const TOOL_FRAME: &str = "tool0";

impl Ros2Output {
    /// A participant on `domain` with the writers of `config`'s topics; `hand_eye` is the
    /// camera in the TCP frame (`[arm.hand_eye]`).
    pub fn new(
        domain: u16,
        config: &Ros2Config,
        hand_eye: nalgebra::Isometry3<f64>,
    ) -> Result<Self, Ros2Error> {
        let dds = |e: &dyn std::fmt::Display| Ros2Error::Dds(e.to_string());
        let participant = rustdds::DomainParticipantBuilder::new(domain)
            .build()
            .map_err(|e| dds(&e))?;
        let publisher = participant
            .create_publisher(&reliable(10))
            .map_err(|e| dds(&e))?;
        let ns = config.namespace.as_str();
        let writer = |name: &str, ros_type: &str, qos: QosPolicies| -> Result<Writer, Ros2Error> {
            let topic = participant
                .create_topic(
                    dds_topic(ns, name),
                    dds_type(ros_type),
                    &qos,
                    TopicKind::NoKey,
                )
                .map_err(|e| dds(&e))?;
            let writer = publisher
                .create_datawriter_no_key::<Cdr, AsIs>(&topic, Some(qos))
                .map_err(|e| dds(&e))?;
            let topic = if name.starts_with('/') {
                name.to_string()
            } else {
                format!("{}/{name}", ns.trim_end_matches('/'))
            };
            Ok(Writer { topic, writer })
        };
        Ok(Ros2Output {
            color: writer(
                "camera/color/image_raw",
                "sensor_msgs/msg/Image",
                sensor_data(),
            )?,
            depth: writer(
                "camera/depth/image_raw",
                "sensor_msgs/msg/Image",
                sensor_data(),
            )?,
            info: writer(
                "camera/color/camera_info",
                "sensor_msgs/msg/CameraInfo",
                sensor_data(),
            )?,
            pose: writer(
                "commanded_pose",
                "geometry_msgs/msg/PoseStamped",
                reliable(10),
            )?,
            tf: writer("/tf", "tf2_msgs/msg/TFMessage", reliable(100))?,
            detections: writer(
                "detections",
                "vision_msgs/msg/Detection2DArray",
                reliable(10),
            )?,
            diagnostics: writer(
                "/diagnostics",
                "diagnostic_msgs/msg/DiagnosticArray",
                reliable(10),
            )?,
            _participant: participant,
            base: config.base_frame.clone(),
            hand_eye,
            epoch_offset_ns: clock_ns(nix::time::ClockId::CLOCK_REALTIME)
                - clock_ns(nix::time::ClockId::CLOCK_MONOTONIC),
            stats: Ros2Stats::default(),
        })
    }

    /// Whether every writer has matched a reader within `limit` (a subscriber that was
    /// already there when `aod ros2` started).
    pub fn wait_for_subscriber(&self, limit: std::time::Duration) -> bool {
        let start = std::time::Instant::now();
        let mut matched = false;
        while start.elapsed() < limit && !matched {
            while let Some(s) = self.color.writer.try_recv_status() {
                if let rustdds::DataWriterStatus::PublicationMatched { current, .. } = s {
                    matched |= current.count() > 0;
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        matched
    }

    /// The figures so far.
    pub fn finish(self) -> Ros2Stats {
        self.stats
    }

    fn send(stats: &mut Ros2Stats, w: &Writer, payload: Vec<u8>) {
        match w.writer.write(Cdr::new(payload), None) {
            Ok(()) => *stats.published.entry(w.topic.clone()).or_insert(0) += 1,
            Err(e) => {
                stats.write_errors += 1;
                tracing::debug!("ros2: writing {}: {e}", w.topic);
            }
        }
    }

    /// A header stamped with the system time of the monotonic `ns`.
    fn header(&self, ns: u64, frame: &str) -> Header {
        let epoch = u64::try_from(i128::from(ns) + self.epoch_offset_ns).unwrap_or(0);
        Header {
            stamp: Time::of_ns(epoch),
            frame_id: frame.to_string(),
        }
    }

    fn frame(&mut self, ns: u64, h: &FrameHeader, payload: &[u8]) {
        let (w, hh) = (h.width as usize, h.height as usize);
        let stride = h.stride as usize;
        let depth_at = usize::try_from(h.depth_offset).unwrap_or(usize::MAX);
        let ok = stride >= w * 3
            && payload.len() >= stride * hh
            && payload.len() >= depth_at.saturating_add(w * hh * 2);
        if !ok || w == 0 || hh == 0 {
            self.stats.malformed += 1;
            return;
        }
        let header = self.header(ns, CAMERA_FRAME);
        let color = m::image(
            &header,
            [h.height, h.width, h.stride],
            "rgb8",
            0,
            &payload[..stride * hh],
        );
        Self::send(&mut self.stats, &self.color, color);
        // ROS's 16UC1 depth is millimetres (REP 118): the frame's counts scaled when they
        // are not.
        let depth_bytes = &payload[depth_at..depth_at + w * hh * 2];
        let scaled: Vec<u8>;
        let data = if (h.depth_scale - 0.001).abs() < 1e-12 {
            depth_bytes
        } else {
            scaled = depth_bytes
                .chunks_exact(2)
                .flat_map(|b| {
                    let m = f64::from(u16::from_le_bytes([b[0], b[1]])) * h.depth_scale;
                    ((m * 1000.0).round().min(f64::from(u16::MAX)) as u16).to_le_bytes()
                })
                .collect();
            &scaled
        };
        let depth = m::image(&header, [h.height, h.width, h.width * 2], "16UC1", 0, data);
        Self::send(&mut self.stats, &self.depth, depth);
        let [fx, fy, cx, cy] = h.intrinsics;
        let info = CameraInfo {
            header,
            height: h.height,
            width: h.width,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        };
        Self::send(&mut self.stats, &self.info, info.encode());
    }

    fn command(&mut self, ns: u64, json: &[u8]) {
        let Ok(c) = serde_json::from_slice::<CommandMsg>(json) else {
            self.stats.malformed += 1;
            return;
        };
        // A stop command holds the arm: no pose to go to.
        if c.stop != 0 {
            return;
        }
        let payload = m::pose_stamped(
            &self.header(ns, &self.base),
            &Pose::of_rotation_vector(c.pose),
        );
        Self::send(&mut self.stats, &self.pose, payload);
    }

    fn transform(&mut self, ns: u64, tcp: [f64; 6]) {
        let tool = TransformStamped {
            header: self.header(ns, &self.base),
            child_frame_id: TOOL_FRAME.into(),
            transform: Pose::of_rotation_vector(tcp),
        };
        let camera = TransformStamped {
            header: self.header(ns, TOOL_FRAME),
            child_frame_id: CAMERA_FRAME.into(),
            transform: Pose::of_isometry(&self.hand_eye),
        };
        Self::send(&mut self.stats, &self.tf, m::tf_message(&[tool, camera]));
    }
}

impl Ros2Output {
    fn detection(&mut self, ns: u64, json: &[u8]) {
        let Ok(d) = serde_json::from_slice::<DetectionMsg>(json) else {
            self.stats.malformed += 1;
            return;
        };
        let [x0, y0, x1, y1] = d.bbox.map(f64::from);
        let seen = (d.detected == 1).then(|| m::Detection2D {
            class_id: "target".into(),
            score: d.confidence,
            center: [(x0 + x1) / 2.0, (y0 + y1) / 2.0],
            size: [x1 - x0, y1 - y0],
        });
        // Stamped with its frame's capture time, in the camera's frame: the image it is of.
        let capture = if d.header.capture_ns > 0 {
            d.header.capture_ns
        } else {
            ns
        };
        let payload = m::detection_2d_array(&self.header(capture, CAMERA_FRAME), seen.as_slice());
        Self::send(&mut self.stats, &self.detections, payload);
    }

    fn heartbeat(&mut self, ns: u64, json: &[u8]) {
        let Ok(h) = serde_json::from_slice::<HeartbeatMsg>(json) else {
            self.stats.malformed += 1;
            return;
        };
        let stage = StageId::from_index(h.header.stage as usize).map_or("unknown", |s| s.name());
        let (level, message) = if h.errors > 0 {
            (2, format!("{} errors", h.errors))
        } else if h.deadline_misses > 0 || h.refused > 0 {
            (
                1,
                format!(
                    "{} deadline misses, {} refused",
                    h.deadline_misses, h.refused
                ),
            )
        } else {
            (0, "ok".to_string())
        };
        let values = [
            ("pid", h.pid.to_string()),
            ("processed", h.processed.to_string()),
            ("sent", h.sent.to_string()),
            ("deadline_misses", h.deadline_misses.to_string()),
            ("refused", h.refused.to_string()),
            ("errors", h.errors.to_string()),
            ("last_step", h.last_step.to_string()),
            ("max_busy_us", (h.max_busy_ns / 1000).to_string()),
        ]
        .map(|(k, v)| (k.to_string(), v));
        let status = m::DiagnosticStatus {
            level,
            name: format!("aod: {stage}"),
            message,
            hardware_id: format!("pid {}", h.pid),
            values: values.to_vec(),
        };
        let payload = m::diagnostic_array(&self.header(ns, ""), &[status]);
        Self::send(&mut self.stats, &self.diagnostics, payload);
    }

    fn latency(&mut self, ns: u64, json: &[u8]) {
        let Ok(l) = serde_json::from_slice::<crate::record::LatencyRecord>(json) else {
            self.stats.malformed += 1;
            return;
        };
        let status = m::DiagnosticStatus {
            level: 0,
            name: "aod: hop latency".into(),
            message: format!("step {}", l.step),
            hardware_id: String::new(),
            values: l
                .hops_ns
                .iter()
                .map(|(hop, ns)| (format!("{hop}_us"), format!("{:.1}", *ns as f64 / 1000.0)))
                .collect(),
        };
        let payload = m::diagnostic_array(&self.header(ns, ""), &[status]);
        Self::send(&mut self.stats, &self.diagnostics, payload);
    }
}

impl Output for Ros2Output {
    type Error = Ros2Error;

    fn put(&mut self, item: Item) -> Result<(), Ros2Error> {
        match item {
            Item::Frame(f) if f.shrunk.is_none() => self.frame(f.ns, &f.header, &f.payload),
            Item::Json("/aod/command", ns, bytes) => self.command(ns, &bytes),
            Item::Json("/aod/detection", ns, bytes) => self.detection(ns, &bytes),
            Item::Json("/aod/heartbeat", ns, bytes) => self.heartbeat(ns, &bytes),
            Item::Json("/aod/latency", ns, bytes) => self.latency(ns, &bytes),
            Item::Transform(ns, tcp) => self.transform(ns, tcp),
            _ => {}
        }
        Ok(())
    }
}
