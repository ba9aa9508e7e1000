//! The one mapping from the loop's messages to ROS 2 messages: which topic, which type, which
//! QoS, what stamp and which CDR payload each observed [`Item`] becomes. The DDS publisher
//! ([`super::Ros2Output`]) and the recorder's ROS 2 profile ([`super::bag::Ros2Writer`]) both
//! put out exactly what [`Mapping::map`] hands them, so a bag holds what a subscriber heard.
//!
//! ```
//! use aod::ros2::topics::Topic;
//! assert_eq!(Topic::Color.path("/aod"), "/aod/camera/color/image_raw");
//! assert_eq!(Topic::Tf.path("/aod"), "/tf");
//! assert_eq!(Topic::Belief.ros_type(), "visualization_msgs/msg/MarkerArray");
//! ```

use crate::belief::BeliefMap;
use crate::record::Item;
use aod_pipeline::msg::{
    BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, HeartbeatMsg, StageId,
};
use aod_stages::domain::{Cell, Hemisphere};
use aod_stages::pose::{TcpPose, camera_from_tcp};
use aod_stages::ros2::msg::{
    self as m, CameraInfo, ColorRGBA, Header, Marker, Pose, RegionOfInterest, Time,
    TransformStamped,
};
use std::collections::BTreeMap;

/// A topic of the loop on ROS 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Topic {
    /// The frame's colour image.
    Color,
    /// Its depth image.
    Depth,
    /// Its intrinsics.
    CameraInfo,
    /// The TCP pose of every motion command.
    CommandedPose,
    /// base → tool0 → camera of every arm state.
    Tf,
    /// Every detection.
    Detections,
    /// Every belief: the predicted confidence over the grid, the trajectory, the best
    /// viewpoint.
    Belief,
    /// Every heartbeat and every step's hop latencies.
    Diagnostics,
}

/// A topic's QoS, as ROS 2 names its profiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// Sensor data (REP 2003): best effort, keep last 5, volatile.
    SensorData,
    /// Reliable, keep last `depth`, volatile.
    Reliable(i32),
}

impl Topic {
    /// Every topic, in the order of the table of docs/ros2.md.
    pub const ALL: [Topic; 8] = [
        Topic::Color,
        Topic::Depth,
        Topic::CameraInfo,
        Topic::CommandedPose,
        Topic::Tf,
        Topic::Detections,
        Topic::Belief,
        Topic::Diagnostics,
    ];

    /// Its name: relative to the namespace, or absolute (`/tf`, `/diagnostics`).
    pub fn name(self) -> &'static str {
        match self {
            Topic::Color => "camera/color/image_raw",
            Topic::Depth => "camera/depth/image_raw",
            Topic::CameraInfo => "camera/color/camera_info",
            Topic::CommandedPose => "commanded_pose",
            Topic::Tf => "/tf",
            Topic::Detections => "detections",
            Topic::Belief => "belief",
            Topic::Diagnostics => "/diagnostics",
        }
    }

    /// Its ROS 2 name under the namespace `ns` (`/aod/camera/color/image_raw`, `/tf`).
    pub fn path(self, ns: &str) -> String {
        let name = self.name();
        if name.starts_with('/') {
            name.to_string()
        } else {
            format!("{}/{name}", ns.trim_end_matches('/'))
        }
    }

    /// Its message type, `pkg/msg/Name`.
    pub fn ros_type(self) -> &'static str {
        match self {
            Topic::Color | Topic::Depth => "sensor_msgs/msg/Image",
            Topic::CameraInfo => "sensor_msgs/msg/CameraInfo",
            Topic::CommandedPose => "geometry_msgs/msg/PoseStamped",
            Topic::Tf => "tf2_msgs/msg/TFMessage",
            Topic::Detections => "vision_msgs/msg/Detection2DArray",
            Topic::Belief => "visualization_msgs/msg/MarkerArray",
            Topic::Diagnostics => "diagnostic_msgs/msg/DiagnosticArray",
        }
    }

    /// Its QoS: sensor data for the camera's, reliable for the rest.
    pub fn qos(self) -> Qos {
        match self {
            Topic::Color | Topic::Depth | Topic::CameraInfo => Qos::SensorData,
            Topic::Tf => Qos::Reliable(100),
            _ => Qos::Reliable(10),
        }
    }
}

/// The camera's optical frame, as realsense2_camera names it.
pub const CAMERA_FRAME: &str = "camera_color_optical_frame";
/// The flange's frame, as UR's description names it.
pub const TOOL_FRAME: &str = "tool0";
/// Camera positions of the trajectory kept (a mission is far shorter).
const TRAJECTORY: usize = 1000;

/// Nanoseconds on `clock` now (0 if it cannot be read).
fn clock_ns(clock: nix::time::ClockId) -> i128 {
    nix::time::clock_gettime(clock).map_or(0, |t| {
        i128::from(t.tv_sec()) * 1_000_000_000 + i128::from(t.tv_nsec())
    })
}

/// `CLOCK_REALTIME − CLOCK_MONOTONIC` now: the loop stamps its messages on the monotonic
/// clock, ROS 2 stamps on the system clock.
pub fn epoch_offset_now() -> i128 {
    clock_ns(nix::time::ClockId::CLOCK_REALTIME) - clock_ns(nix::time::ClockId::CLOCK_MONOTONIC)
}

/// Turns the loop's messages into ROS 2 messages (the state it needs: the trajectory so far).
#[derive(Debug, Clone)]
pub struct Mapping {
    base: String,
    hand_eye: nalgebra::Isometry3<f64>,
    hemisphere: Hemisphere,
    epoch_offset_ns: i128,
    trajectory: Vec<[f64; 3]>,
    malformed: u64,
    /// Each stage's last process id and how often it changed: a restart, as an observer of
    /// the heartbeats sees one (the supervisor's own count is in `aod run`'s summary).
    processes: BTreeMap<u32, (u32, u64)>,
}

/// The viridis colour scale the web view draws its heat map with, at `t` in `[0, 1]`.
fn viridis(t: f64) -> ColorRGBA {
    const STOPS: [[f32; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let u = (x - i as f64) as f32;
    let c = |k: usize| (STOPS[i][k] + (STOPS[i + 1][k] - STOPS[i][k]) * u) / 255.0;
    ColorRGBA {
        r: c(0),
        g: c(1),
        b: c(2),
        a: 1.0,
    }
}

impl Mapping {
    /// The mapping of a loop whose robot base is the TF frame `base_frame`, whose camera sits
    /// at `hand_eye` in the TCP frame, whose viewpoints lie on `hemisphere` (base frame), and
    /// whose monotonic stamps are `epoch_offset_ns` behind the system clock
    /// ([`epoch_offset_now`]).
    pub fn new(
        base_frame: &str,
        hand_eye: nalgebra::Isometry3<f64>,
        hemisphere: Hemisphere,
        epoch_offset_ns: i128,
    ) -> Self {
        Mapping {
            base: base_frame.to_string(),
            hand_eye,
            hemisphere,
            epoch_offset_ns,
            trajectory: Vec::new(),
            malformed: 0,
            processes: BTreeMap::new(),
        }
    }

    /// Records that did not decode so far (counted, skipped).
    pub fn malformed(&self) -> u64 {
        self.malformed
    }

    /// The system time of the monotonic `ns` (what ROS 2 stamps with; 0 before the epoch).
    pub fn stamp_ns(&self, ns: u64) -> u64 {
        u64::try_from(i128::from(ns) + self.epoch_offset_ns).unwrap_or(0)
    }

    /// A header stamped with the system time of the monotonic `ns`.
    fn header(&self, ns: u64, frame: &str) -> Header {
        Header {
            stamp: Time::of_ns(self.stamp_ns(ns)),
            frame_id: frame.to_string(),
        }
    }

    /// The ROS 2 messages of `item`, each handed to `emit` with its topic, its time (the
    /// system time of the item's own stamp: a frame's capture, a message's send) and its CDR
    /// payload. A record that does not decode is counted ([`Mapping::malformed`]) and puts
    /// out nothing.
    pub fn map(&mut self, item: &Item, emit: &mut dyn FnMut(Topic, u64, Vec<u8>)) {
        match item {
            Item::Frame(f) if f.shrunk.is_none() => self.frame(f.ns, &f.header, &f.payload, emit),
            Item::Json("/aod/command", ns, bytes) => self.command(*ns, bytes, emit),
            Item::Json("/aod/detection", ns, bytes) => self.detection(*ns, bytes, emit),
            Item::Json("/aod/belief", ns, bytes) => self.belief(*ns, bytes, emit),
            Item::Json("/aod/heartbeat", ns, bytes) => self.heartbeat(*ns, bytes, emit),
            Item::Json("/aod/latency", ns, bytes) => self.latency(*ns, bytes, emit),
            Item::Transform(ns, tcp) => self.transform(*ns, *tcp, emit),
            _ => {}
        }
    }

    fn frame(
        &mut self,
        ns: u64,
        h: &FrameHeader,
        payload: &[u8],
        emit: &mut dyn FnMut(Topic, u64, Vec<u8>),
    ) {
        let (w, hh) = (h.width as usize, h.height as usize);
        let stride = h.stride as usize;
        let depth_at = usize::try_from(h.depth_offset).unwrap_or(usize::MAX);
        let ok = stride >= w * 3
            && payload.len() >= stride * hh
            && payload.len() >= depth_at.saturating_add(w * hh * 2);
        if !ok || w == 0 || hh == 0 {
            self.malformed += 1;
            return;
        }
        let t = self.stamp_ns(ns);
        let header = self.header(ns, CAMERA_FRAME);
        let color = m::image(
            &header,
            [h.height, h.width, h.stride],
            "rgb8",
            0,
            &payload[..stride * hh],
        );
        emit(Topic::Color, t, color);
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
        emit(Topic::Depth, t, depth);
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
        emit(Topic::CameraInfo, t, info.encode());
    }

    fn command(&mut self, ns: u64, json: &[u8], emit: &mut dyn FnMut(Topic, u64, Vec<u8>)) {
        let Ok(c) = serde_json::from_slice::<CommandMsg>(json) else {
            self.malformed += 1;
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
        emit(Topic::CommandedPose, self.stamp_ns(ns), payload);
    }

    fn transform(&mut self, ns: u64, tcp: [f64; 6], emit: &mut dyn FnMut(Topic, u64, Vec<u8>)) {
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
        emit(Topic::Tf, self.stamp_ns(ns), m::tf_message(&[tool, camera]));
    }

    fn detection(&mut self, ns: u64, json: &[u8], emit: &mut dyn FnMut(Topic, u64, Vec<u8>)) {
        let Ok(d) = serde_json::from_slice::<DetectionMsg>(json) else {
            self.malformed += 1;
            return;
        };
        // The trajectory: where the camera was for each measurement, through the hand-eye.
        let camera = camera_from_tcp(&TcpPose(d.pose), &self.hand_eye)
            .translation
            .vector;
        if camera.iter().all(|v| v.is_finite()) && self.trajectory.len() < TRAJECTORY {
            self.trajectory.push([camera.x, camera.y, camera.z]);
        }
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
        emit(Topic::Detections, self.stamp_ns(ns), payload);
    }

    /// The belief's markers in the base frame: the predicted confidence at each of the 201
    /// distinct viewpoints (a sphere list coloured on the web view's viridis scale from the
    /// lowest to the highest prediction), the camera's trajectory so far (a line strip), and
    /// an arrow from the estimated best viewpoint towards the object.
    fn belief(&mut self, ns: u64, json: &[u8], emit: &mut dyn FnMut(Topic, u64, Vec<u8>)) {
        let Ok(b) = serde_json::from_slice::<BeliefHeader>(json) else {
            self.malformed += 1;
            return;
        };
        let h = self.hemisphere;
        let Some(map) = BeliefMap::of(&b, h.radius) else {
            self.malformed += 1;
            return;
        };
        let header = self.header(ns, &self.base);
        let cells: Vec<Cell> = h.distinct_cells().collect();
        let values: Vec<f64> = cells
            .iter()
            .map(|c| map.mean.get(c.index()).copied().unwrap_or(f64::NAN))
            .collect();
        let finite = values.iter().copied().filter(|v| v.is_finite());
        let lo = finite.clone().fold(f64::INFINITY, f64::min);
        let hi = finite.fold(f64::NEG_INFINITY, f64::max);
        let span = (hi - lo).max(1e-9);
        let at = |c: Cell| {
            let p = h.position(c);
            [p.x, p.y, p.z]
        };
        let identity = Pose {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        };
        let marker = |ns: &str, kind: i32, scale: [f64; 3], color: ColorRGBA| Marker {
            header: header.clone(),
            ns: ns.into(),
            id: 0,
            kind,
            action: Marker::ADD,
            pose: identity,
            scale,
            color,
            ..Marker::default()
        };
        let white = ColorRGBA {
            r: 1.0,
            g: 1.0,
            b: 1.0,
            a: 1.0,
        };
        let r = h.radius;
        let mut grid = marker("aod/confidence", Marker::SPHERE_LIST, [0.08 * r; 3], white);
        grid.points = cells.iter().map(|c| at(*c)).collect();
        grid.colors = values.iter().map(|v| viridis((v - lo) / span)).collect();
        let mut line = marker(
            "aod/trajectory",
            Marker::LINE_STRIP,
            [0.015 * r, 0.0, 0.0],
            white,
        );
        line.points = self.trajectory.clone();
        let red = ColorRGBA {
            r: 0.97,
            g: 0.32,
            b: 0.29,
            a: 1.0,
        };
        let mut best = marker(
            "aod/best",
            Marker::ARROW,
            [0.03 * r, 0.06 * r, 0.08 * r],
            red,
        );
        let best_cell = Cell::new(b.best_row.into(), b.best_col.into());
        if let Some(cell) = best_cell {
            let from = h.position(cell);
            let to = from + (h.centre - from) * 0.4;
            best.points = vec![[from.x, from.y, from.z], [to.x, to.y, to.z]];
            best.text = format!("best viewpoint: predicted {:.3}", b.best_confidence);
        }
        emit(
            Topic::Belief,
            self.stamp_ns(ns),
            m::marker_array(&[grid, line, best]),
        );
    }

    fn heartbeat(&mut self, ns: u64, json: &[u8], emit: &mut dyn FnMut(Topic, u64, Vec<u8>)) {
        let Ok(h) = serde_json::from_slice::<HeartbeatMsg>(json) else {
            self.malformed += 1;
            return;
        };
        let stage = StageId::from_index(h.header.stage as usize).map_or("unknown", |s| s.name());
        let restarts = {
            let e = self.processes.entry(h.header.stage).or_insert((h.pid, 0));
            if e.0 != h.pid {
                *e = (h.pid, e.1 + 1);
            }
            e.1
        };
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
            ("restarts", restarts.to_string()),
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
        emit(Topic::Diagnostics, self.stamp_ns(ns), payload);
    }

    fn latency(&mut self, ns: u64, json: &[u8], emit: &mut dyn FnMut(Topic, u64, Vec<u8>)) {
        let Ok(l) = serde_json::from_slice::<crate::record::LatencyRecord>(json) else {
            self.malformed += 1;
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
        emit(Topic::Diagnostics, self.stamp_ns(ns), payload);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_pipeline::msg::Header as MsgHeader;
    use aod_stages::ros2::cdr::Reader;

    fn mapping() -> Mapping {
        let h = Hemisphere::new(3.0, nalgebra::Vector3::new(0.5, 0.0, 0.1)).unwrap();
        Mapping::new("base", nalgebra::Isometry3::identity(), h, 1_000_000_000)
    }

    /// What `item` maps to: each message's topic, time and payload.
    fn mapped(m: &mut Mapping, item: &Item) -> Vec<(Topic, u64, Vec<u8>)> {
        let mut out = Vec::new();
        m.map(item, &mut |t, ns, b| out.push((t, ns, b)));
        out
    }

    fn belief() -> Item {
        let mut b = BeliefHeader {
            dim: 6,
            best_row: 5,
            best_col: 3,
            best_confidence: 0.9,
            ..Default::default()
        };
        b.header.stamp_mut(StageId::Estimate).sent_ns = 7;
        for i in 0..6 {
            b.mean[i] = 0.1 * (i as f64 + 1.0);
            b.covariance[i * 6 + i] = 0.01;
        }
        Item::Json("/aod/belief", 7, serde_json::to_vec(&b).unwrap())
    }

    fn detection(step: u64, pose: [f64; 6]) -> Item {
        let d = DetectionMsg {
            header: MsgHeader::next(None, StageId::Detect, step + 1, step),
            pose,
            ..Default::default()
        };
        Item::Json("/aod/detection", 5, serde_json::to_vec(&d).unwrap())
    }

    fn heartbeat(stage: StageId, pid: u32) -> Item {
        let h = HeartbeatMsg {
            header: MsgHeader::next(None, stage, 1, 0),
            pid,
            ..Default::default()
        };
        Item::Json("/aod/heartbeat", 5, serde_json::to_vec(&h).unwrap())
    }

    #[test]
    fn a_stage_whose_process_changes_counts_a_restart() {
        let mut m = mapping();
        for (stage, pid) in [
            (StageId::Detect, 10),
            (StageId::Detect, 10),
            (StageId::Plan, 20),
            (StageId::Detect, 11),
            (StageId::Detect, 11),
        ] {
            let out = mapped(&mut m, &heartbeat(stage, pid));
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].0, Topic::Diagnostics);
        }
        let detect = MsgHeader::next(None, StageId::Detect, 1, 0).stage;
        let plan = MsgHeader::next(None, StageId::Plan, 1, 0).stage;
        assert_eq!((m.processes[&detect].1, m.processes[&plan].1), (1, 0));
    }

    /// The markers of a MarkerArray payload: each one's namespace, type and points.
    fn markers(payload: &[u8]) -> Vec<(String, i32, Vec<[f64; 3]>)> {
        let mut r = Reader::new(payload).unwrap();
        let n = r.u32("markers").unwrap();
        (0..n)
            .map(|_| {
                let _ = (r.i32("sec"), r.u32("nanosec"), r.string("frame_id"));
                let ns = r.string("ns").unwrap();
                let _id = r.i32("id").unwrap();
                let kind = r.i32("type").unwrap();
                let _action = r.i32("action").unwrap();
                let _pose: [f64; 7] = r.f64_array("pose").unwrap();
                let _scale: [f64; 3] = r.f64_array("scale").unwrap();
                let _color: [f32; 4] = [(); 4].map(|_| r.f32("color").unwrap());
                let _ = (r.i32("lifetime"), r.u32("lifetime"), r.u8("frame_locked"));
                let n = r.u32("points").unwrap();
                let points = (0..n).map(|_| r.f64_array("points").unwrap()).collect();
                let n = r.u32("colors").unwrap();
                for _ in 0..n * 4 {
                    r.f32("colors").unwrap();
                }
                let _ = r.string("texture_resource");
                let _ = (r.i32("sec"), r.u32("nanosec"), r.string("frame_id"));
                let _ = (r.string("format"), r.bytes("data"), r.u32("uv"));
                let _ = (r.string("text"), r.string("mesh_resource"));
                let _ = (r.string("filename"), r.bytes("data"), r.u8("embedded"));
                (ns, kind, points)
            })
            .collect()
    }

    #[test]
    fn a_belief_becomes_the_grid_the_trajectory_and_the_best_viewpoint() {
        let mut m = mapping();
        mapped(&mut m, &detection(0, [0.5, 0.0, 3.1, 0.0, 0.0, 0.0]));
        mapped(&mut m, &detection(1, [1.0, 0.5, 2.0, 0.0, 0.0, 0.0]));
        let out = mapped(&mut m, &belief());
        assert_eq!(out.len(), 1);
        let (topic, ns, payload) = &out[0];
        assert_eq!((*topic, *ns), (Topic::Belief, 1_000_000_007));
        let mk = markers(payload);
        let kinds: Vec<(&str, i32)> = mk.iter().map(|(n, k, _)| (n.as_str(), *k)).collect();
        assert_eq!(
            kinds,
            vec![
                ("aod/confidence", Marker::SPHERE_LIST),
                ("aod/trajectory", Marker::LINE_STRIP),
                ("aod/best", Marker::ARROW)
            ]
        );
        // 201 distinct viewpoints, each on the hemisphere around its centre.
        assert_eq!(mk[0].2.len(), 201);
        for p in &mk[0].2 {
            let d = ((p[0] - 0.5).powi(2) + p[1].powi(2) + (p[2] - 0.1).powi(2)).sqrt();
            assert!((d - 3.0).abs() < 1e-9, "{p:?}");
        }
        assert_eq!(mk[1].2, vec![[0.5, 0.0, 3.1], [1.0, 0.5, 2.0]]);
        let h = Hemisphere::new(3.0, nalgebra::Vector3::new(0.5, 0.0, 0.1)).unwrap();
        let best = h.position(Cell::new(5, 3).unwrap());
        assert_eq!(mk[2].2[0], [best.x, best.y, best.z]);
    }

    #[test]
    fn the_trajectory_goes_through_the_camera_not_the_flange() {
        let h = Hemisphere::new(3.0, nalgebra::Vector3::zeros()).unwrap();
        let hand_eye = nalgebra::Isometry3::translation(0.0, 0.07, 0.05);
        let mut m = Mapping::new("base", hand_eye, h, 0);
        mapped(&mut m, &detection(0, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
        let out = mapped(&mut m, &belief());
        let line = &markers(&out[0].2)[1].2;
        assert_eq!(line.len(), 1);
        assert!((line[0][1] - 0.07).abs() < 1e-12 && (line[0][2] - 0.05).abs() < 1e-12);
    }

    #[test]
    fn the_grid_is_coloured_from_the_lowest_to_the_highest_prediction() {
        assert_eq!(viridis(0.0), viridis(-3.0));
        let (lo, hi) = (viridis(0.0), viridis(1.0));
        assert!((lo.r - 68.0 / 255.0).abs() < 1e-6 && (hi.g - 231.0 / 255.0).abs() < 1e-6);
        assert_eq!(viridis(f64::NAN), lo);
    }

    #[test]
    fn a_belief_record_that_does_not_decode_is_counted_and_puts_out_nothing() {
        let mut m = mapping();
        let out = mapped(&mut m, &Item::Json("/aod/belief", 1, b"{\"dim\":".to_vec()));
        assert!(out.is_empty());
        assert_eq!(m.malformed(), 1);
    }

    #[test]
    fn a_belief_of_a_dimension_no_basis_has_is_counted_as_malformed() {
        let mut m = mapping();
        let b = BeliefHeader {
            dim: 7,
            ..Default::default()
        };
        let item = Item::Json("/aod/belief", 1, serde_json::to_vec(&b).unwrap());
        assert!(mapped(&mut m, &item).is_empty());
        assert_eq!(m.malformed(), 1);
    }

    #[test]
    fn a_frame_becomes_colour_depth_and_camera_info_at_its_capture_time() {
        let mut m = mapping();
        let (header, payload) = crate::record::blank_frame(4, 2);
        let item = Item::Frame(Box::new(crate::record::Frame {
            ns: 20,
            header,
            payload,
            shrunk: None,
        }));
        let out = mapped(&mut m, &item);
        let topics: Vec<(Topic, u64)> = out.iter().map(|(t, ns, _)| (*t, *ns)).collect();
        assert_eq!(
            topics,
            vec![
                (Topic::Color, 1_000_000_020),
                (Topic::Depth, 1_000_000_020),
                (Topic::CameraInfo, 1_000_000_020)
            ]
        );
        let img = m::Image::decode(&out[0].2).unwrap();
        assert_eq!((img.width, img.height, img.step), (4, 2, 12));
        assert_eq!(
            img.header.stamp,
            Time {
                sec: 1,
                nanosec: 20
            }
        );
    }

    #[test]
    fn a_stop_command_puts_out_no_pose() {
        let mut m = mapping();
        let c = CommandMsg {
            stop: 1,
            ..Default::default()
        };
        let item = Item::Json("/aod/command", 1, serde_json::to_vec(&c).unwrap());
        assert!(mapped(&mut m, &item).is_empty());
    }
}
