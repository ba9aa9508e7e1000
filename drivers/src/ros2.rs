//! ROS 2 over DDS (`rustdds`, pure Rust RTPS): the names and QoS of ROS 2 topics, AOD's CDR
//! payloads handed to and taken from rustdds as they are ([`Cdr`], [`AsIs`]), and the `ros2`
//! capture backend: a camera that a ROS 2 driver owns (`realsense2_camera`), heard on its
//! topics ([`Ros2Camera`]).
//!
//! # The `ros2` backend
//! `[capture] backend = "ros2"` subscribes (sensor-data QoS: best effort) to the colour image,
//! the depth image aligned to it and the colour `CameraInfo`, by default as realsense2_camera
//! names them (`/camera/camera/color/image_raw`, `/camera/camera/aligned_depth_to_color/image_raw`,
//! `/camera/camera/color/camera_info`; `[capture.ros2]` names others). The intrinsics come
//! from the first `CameraInfo` (waited for when the stage starts). Each step takes the newest
//! colour image newer than the last step's, with the depth image nearest to it by stamp, and
//! writes both into the loaned frame (the same decoding as the `rosbag2` backend: raw, PNG or
//! JPEG colour; 16UC1, 32FC1 or compressedDepth depth). A sample that does not decode
//! (truncated CDR, a size that disagrees with its step, an unknown encoding) is refused, warned
//! about naming the topic, counted ([`Ros2Camera::refused`]), and skipped; no frame within
//! `timeout_s` fails the step naming the topics and the last refusal.
//!
//! ```
//! use aod_drivers::ros2::{dds_topic, dds_type};
//! assert_eq!(dds_topic("/aod", "camera/color/image_raw"), "rt/aod/camera/color/image_raw");
//! assert_eq!(dds_topic("/aod", "/camera/camera/color/image_raw"), "rt/camera/camera/color/image_raw");
//! assert_eq!(dds_type("sensor_msgs/msg/Image"), "sensor_msgs::msg::dds_::Image_");
//! ```

use crate::rosbag2::{COMPRESSED, IMAGE, colour, depth};
use aod_stages::pose::TcpPose;
use aod_stages::ros2::msg::CameraInfo;
use aod_stages::stage::capture::{CaptureError, FrameBuf, FrameGeometry, FrameSource, Intrinsics};
use rustdds::no_key::{DataReader, DeserializerAdapter, SerializerAdapter};
use rustdds::{QosPolicies, QosPolicyBuilder, RepresentationIdentifier, TopicKind, policy};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// The DDS topic of a ROS 2 topic `name` in namespace `ns` (a name starting with `/` is
/// global).
pub fn dds_topic(ns: &str, name: &str) -> String {
    if let Some(global) = name.strip_prefix('/') {
        format!("rt/{global}")
    } else {
        format!("rt{}/{name}", ns.trim_end_matches('/'))
    }
}

/// The DDS type name of a ROS 2 message type `pkg/msg/Name`.
pub fn dds_type(ros: &str) -> String {
    let mut parts = ros.split('/');
    match (parts.next(), parts.next(), parts.next()) {
        (Some(pkg), Some(kind), Some(name)) => format!("{pkg}::{kind}::dds_::{name}_"),
        _ => ros.to_string(),
    }
}

/// ROS 2's sensor-data profile (REP 2003): best effort, keep last 5, volatile.
pub fn sensor_data() -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(policy::Reliability::BestEffort)
        .history(policy::History::KeepLast { depth: 5 })
        .durability(policy::Durability::Volatile)
        .build()
}

/// ROS 2's default profile: reliable, keep last `depth`, volatile.
pub fn reliable(depth: i32) -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(policy::Reliability::Reliable {
            max_blocking_time: rustdds::Duration::from_millis(10),
        })
        .history(policy::History::KeepLast { depth })
        .durability(policy::Durability::Volatile)
        .build()
}

/// A CDR payload with its 4-byte encapsulation header, as [`aod_stages::ros2`] writes and
/// reads them (`Bytes`: rustdds takes the body without a copy).
pub struct Cdr(pub rustdds::bytes::Bytes);

impl Cdr {
    /// The payload of `bytes`.
    pub fn new(bytes: Vec<u8>) -> Self {
        Cdr(bytes.into())
    }
}

/// Hands [`Cdr`] payloads to rustdds and takes them back as they are (rustdds writes and
/// strips the encapsulation header: plain CDR).
pub struct AsIs;

impl SerializerAdapter<Cdr> for AsIs {
    type Error = std::io::Error;

    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    fn to_bytes(value: &Cdr) -> Result<rustdds::bytes::Bytes, std::io::Error> {
        if value.0.len() < 4 {
            return Err(std::io::Error::other("a CDR payload without its header"));
        }
        Ok(value.0.slice(4..))
    }
}

impl DeserializerAdapter<Cdr> for AsIs {
    type Error = std::io::Error;
    type Decoded = Cdr;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &[
            RepresentationIdentifier::CDR_LE,
            RepresentationIdentifier::CDR_BE,
        ]
    }

    fn transform_decoded(decoded: Cdr) -> Cdr {
        decoded
    }
}

impl rustdds::no_key::DefaultDecoder<Cdr> for AsIs {
    type Decoder = Framed;
    const DECODER: Framed = Framed;
}

/// Puts the encapsulation header back in front of a received body.
#[derive(Clone)]
pub struct Framed;

impl<'de> rustdds::no_key::Decode<'de, Cdr> for Framed {
    type Error = std::io::Error;

    fn decode_bytes(
        self,
        input: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<Cdr, std::io::Error> {
        let mut v = Vec::with_capacity(input.len() + 4);
        v.extend(encoding.to_bytes());
        v.extend([0, 0]);
        v.extend_from_slice(input);
        Ok(Cdr::new(v))
    }
}

/// `[capture.ros2]`: where the camera's topics are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2CameraConfig {
    /// The DDS domain (absent: 0; `aod` passes `ROS_DOMAIN_ID` in).
    #[serde(default)]
    pub domain_id: Option<u16>,
    /// The colour image topic (`sensor_msgs/msg/Image` or, on `…/compressed`,
    /// `CompressedImage`).
    #[serde(default = "default_color")]
    pub color: String,
    /// The depth image topic, aligned to colour.
    #[serde(default = "default_depth")]
    pub depth: String,
    /// The colour `CameraInfo` topic.
    #[serde(default = "default_info")]
    pub camera_info: String,
    /// Metres per count of a 16-bit depth image (REP 118: 1 mm).
    #[serde(default = "default_units")]
    pub depth_units: f64,
    /// Seconds a step (and the start, for the first `CameraInfo`) waits for a frame.
    #[serde(default = "default_timeout")]
    pub timeout_s: f64,
}

fn default_color() -> String {
    "/camera/camera/color/image_raw".into()
}
fn default_depth() -> String {
    "/camera/camera/aligned_depth_to_color/image_raw".into()
}
fn default_info() -> String {
    "/camera/camera/color/camera_info".into()
}
fn default_units() -> f64 {
    0.001
}
fn default_timeout() -> f64 {
    5.0
}

impl Default for Ros2CameraConfig {
    fn default() -> Self {
        Ros2CameraConfig {
            domain_id: None,
            color: default_color(),
            depth: default_depth(),
            camera_info: default_info(),
            depth_units: default_units(),
            timeout_s: default_timeout(),
        }
    }
}

impl Ros2CameraConfig {
    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (f, t) in [
            ("color", &self.color),
            ("depth", &self.depth),
            ("camera_info", &self.camera_info),
        ] {
            if !t.starts_with('/') || t.contains("//") || t.ends_with('/') {
                return Err(format!(
                    "capture.ros2.{f}: `{t}` is not an absolute ROS 2 topic"
                ));
            }
        }
        if !(self.depth_units.is_finite() && self.depth_units > 0.0 && self.depth_units <= 1.0) {
            return Err(format!(
                "capture.ros2.depth_units: must be within (0, 1] metres, got {}",
                self.depth_units
            ));
        }
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0 && self.timeout_s <= 600.0) {
            return Err(format!(
                "capture.ros2.timeout_s: must be within (0, 600] seconds, got {}",
                self.timeout_s
            ));
        }
        if self.domain_id.is_some_and(|d| d > 232) {
            return Err("capture.ros2.domain_id: must be 0..=232".into());
        }
        Ok(())
    }

    fn kind(topic: &str) -> &'static str {
        if topic.ends_with("/compressed") || topic.ends_with("/compressedDepth") {
            COMPRESSED
        } else {
            IMAGE
        }
    }
}

/// A received image, decoded.
struct Got<T> {
    stamp_ns: u64,
    pixels: Vec<T>,
}

/// The `ros2` frame source (see the module docs).
pub struct Ros2Camera {
    config: Ros2CameraConfig,
    geometry: FrameGeometry,
    color: DataReader<Cdr, AsIs>,
    depth: DataReader<Cdr, AsIs>,
    depths: Vec<Got<u16>>,
    last_stamp: Option<u64>,
    refused: u64,
    last_refusal: Option<String>,
    _participant: rustdds::DomainParticipant,
}

impl std::fmt::Debug for Ros2Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Camera")
            .field("config", &self.config)
            .field("geometry", &self.geometry)
            .field("refused", &self.refused)
            .finish_non_exhaustive()
    }
}

fn reader(
    p: &rustdds::DomainParticipant,
    sub: &rustdds::Subscriber,
    topic: &str,
    ros_type: &str,
) -> Result<DataReader<Cdr, AsIs>, String> {
    let qos = sensor_data();
    let t = p
        .create_topic(
            dds_topic("/", topic),
            dds_type(ros_type),
            &qos,
            TopicKind::NoKey,
        )
        .map_err(|e| format!("DDS topic {topic}: {e}"))?;
    sub.create_datareader_no_key::<Cdr, AsIs>(&t, Some(qos))
        .map_err(|e| format!("DDS reader of {topic}: {e}"))
}

impl Ros2Camera {
    /// Joins the domain, subscribes, and waits up to `timeout_s` for the first `CameraInfo`,
    /// which must say `width` × `height`.
    pub fn open(config: &Ros2CameraConfig, width: u32, height: u32) -> Result<Self, String> {
        config.validate()?;
        let p = rustdds::DomainParticipantBuilder::new(config.domain_id.unwrap_or(0))
            .build()
            .map_err(|e| format!("DDS participant: {e}"))?;
        let sub = p
            .create_subscriber(&sensor_data())
            .map_err(|e| format!("DDS subscriber: {e}"))?;
        let color = reader(
            &p,
            &sub,
            &config.color,
            Ros2CameraConfig::kind(&config.color),
        )?;
        let depth = reader(
            &p,
            &sub,
            &config.depth,
            Ros2CameraConfig::kind(&config.depth),
        )?;
        let mut info = reader(&p, &sub, &config.camera_info, "sensor_msgs/msg/CameraInfo")?;
        let limit = Duration::from_secs_f64(config.timeout_s);
        let start = Instant::now();
        let mut refusal = None;
        let info = loop {
            match info.take_next_sample() {
                Ok(Some(s)) => match CameraInfo::decode(&s.into_value().0) {
                    Ok(i) => break i,
                    Err(e) => refusal = Some(format!("{}: refused: {e}", config.camera_info)),
                },
                Ok(None) if start.elapsed() < limit => std::thread::sleep(Duration::from_millis(5)),
                Ok(None) => {
                    return Err(format!(
                        "no CameraInfo on {} within {:?} (is the camera driver running, on domain {}?){}",
                        config.camera_info,
                        limit,
                        config.domain_id.unwrap_or(0),
                        refusal.map_or(String::new(), |r| format!("; {r}"))
                    ));
                }
                Err(e) => return Err(format!("{}: {e}", config.camera_info)),
            }
        };
        if (info.width, info.height) != (width, height) {
            return Err(format!(
                "{}: the camera is {}x{}, [capture] says {width}x{height}",
                config.camera_info, info.width, info.height
            ));
        }
        let k = info.k;
        if !(k.iter().all(|v| v.is_finite()) && k[0] > 0.0 && k[4] > 0.0) {
            return Err(format!(
                "{}: K {k:?} has no positive focal length",
                config.camera_info
            ));
        }
        Ok(Ros2Camera {
            config: config.clone(),
            geometry: FrameGeometry {
                width,
                height,
                depth_scale: config.depth_units,
                intrinsics: Intrinsics {
                    fx: k[0],
                    fy: k[4],
                    cx: k[2],
                    cy: k[5],
                },
            },
            color,
            depth,
            depths: Vec::new(),
            last_stamp: None,
            refused: 0,
            last_refusal: None,
            _participant: p,
        })
    }

    /// Samples refused so far (did not decode, or of another size).
    pub fn refused(&self) -> u64 {
        self.refused
    }

    fn refuse(&mut self, topic: &str, why: String) {
        self.refused += 1;
        tracing::warn!("capture: {topic}: sample refused: {why}");
        self.last_refusal = Some(format!("{topic}: {why}"));
    }

    /// Takes every depth sample waiting (the newest few kept).
    fn drain_depth(&mut self) {
        let (w, h) = (self.geometry.width, self.geometry.height);
        while let Ok(Some(s)) = self.depth.take_next_sample() {
            let topic = self.config.depth.clone();
            let kind = Ros2CameraConfig::kind(&topic);
            match depth(kind, &s.into_value().0, self.config.depth_units) {
                Ok(d) if (d.width, d.height) == (w, h) => {
                    self.depths.push(Got {
                        stamp_ns: d.stamp_ns,
                        pixels: d.pixels,
                    });
                    let n = self.depths.len();
                    if n > 8 {
                        self.depths.drain(..n - 8);
                    }
                }
                Ok(d) => self.refuse(
                    &topic,
                    format!("a {}x{} image, the camera is {w}x{h}", d.width, d.height),
                ),
                Err(e) => self.refuse(&topic, e),
            }
        }
    }

    /// The newest colour image newer than the last one used, if any has come.
    fn newest_colour(&mut self) -> Option<Got<u8>> {
        let (w, h) = (self.geometry.width, self.geometry.height);
        let mut newest: Option<Got<u8>> = None;
        while let Ok(Some(s)) = self.color.take_next_sample() {
            let topic = self.config.color.clone();
            match colour(Ros2CameraConfig::kind(&topic), &s.into_value().0) {
                Ok(c) if (c.width, c.height) == (w, h) => {
                    if self.last_stamp.is_none_or(|l| c.stamp_ns > l)
                        && newest.as_ref().is_none_or(|n| c.stamp_ns >= n.stamp_ns)
                    {
                        newest = Some(Got {
                            stamp_ns: c.stamp_ns,
                            pixels: c.pixels,
                        });
                    }
                }
                Ok(c) => self.refuse(
                    &topic,
                    format!("a {}x{} image, the camera is {w}x{h}", c.width, c.height),
                ),
                Err(e) => self.refuse(&topic, e),
            }
        }
        newest
    }
}

impl FrameSource for Ros2Camera {
    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    fn draw(
        &mut self,
        _pose: &TcpPose,
        _step: u64,
        frame: FrameBuf<'_>,
    ) -> Result<(), CaptureError> {
        let limit = Duration::from_secs_f64(self.config.timeout_s);
        let start = Instant::now();
        let mut colour_frame = None;
        loop {
            self.drain_depth();
            if colour_frame.is_none() {
                colour_frame = self.newest_colour();
            }
            if let Some(c) = &colour_frame
                && !self.depths.is_empty()
            {
                let d = self
                    .depths
                    .iter()
                    .min_by_key(|d| (d.stamp_ns.abs_diff(c.stamp_ns), d.stamp_ns))
                    .map(|d| &d.pixels);
                if let Some(d) = d {
                    frame.put(&c.pixels, d)?;
                    self.last_stamp = Some(c.stamp_ns);
                    return Ok(());
                }
            }
            if start.elapsed() > limit {
                return Err(CaptureError::Source(format!(
                    "no new colour image on {} with a depth image on {} within {limit:?}; {} \
                     sample(s) refused{}",
                    self.config.color,
                    self.config.depth,
                    self.refused,
                    self.last_refusal
                        .as_ref()
                        .map_or(String::new(), |r| format!(", the last: {r}"))
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use rustdds::no_key::Decode;

    #[test]
    fn a_received_body_gets_its_header_back() {
        let c = Framed
            .decode_bytes(&[7, 8], RepresentationIdentifier::CDR_LE)
            .unwrap();
        assert_eq!(&c.0[..], [0, 1, 0, 0, 7, 8]);
    }

    #[test]
    fn a_payload_goes_to_dds_without_its_encapsulation_header() {
        let b = <AsIs as SerializerAdapter<Cdr>>::to_bytes(&Cdr::new(vec![0, 1, 0, 0, 7])).unwrap();
        assert_eq!(&b[..], &[7]);
    }

    #[test]
    fn tf_is_global_and_the_rest_under_the_namespace() {
        assert_eq!(dds_topic("/aod", "/tf"), "rt/tf");
        assert_eq!(
            dds_topic("/cell_1/aod", "commanded_pose"),
            "rt/cell_1/aod/commanded_pose"
        );
        assert_eq!(dds_type("Image"), "Image");
    }

    #[test]
    fn a_compressed_topic_is_a_compressed_image() {
        assert_eq!(
            Ros2CameraConfig::kind("/c/color/image_raw/compressed"),
            COMPRESSED
        );
        assert_eq!(Ros2CameraConfig::kind("/c/color/image_raw"), IMAGE);
    }

    #[test]
    fn a_relative_topic_is_refused_naming_the_field() {
        let c = Ros2CameraConfig {
            depth: "camera/depth".into(),
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().contains("capture.ros2.depth"));
    }
}
