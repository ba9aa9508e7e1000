//! MCAP recordings, the format Foxglove opens: a writer for recorders and a reader for replay.
//!
//! Channels use Foxglove's well-known schemas where one fits (protobuf encoding, the schema
//! descriptors the Foxglove SDK ships: `foxglove.RawImage`, `foxglove.CameraCalibration`,
//! `foxglove.FrameTransform`, `foxglove.ImageAnnotations`), and JSON with a JSON schema for
//! everything else. Log times are whatever the caller passes (AOD passes the messages'
//! `CLOCK_MONOTONIC` stamps). Chunks are lz4-compressed. The file writes its own pages back
//! every 16 MiB ([`flush_behind`]), so a recording at a camera's rate leaves no backlog of
//! dirty pages for the kernel to flush on the loop's CPUs.
//!
//! ```
//! use aod_drivers::mcap::{McapReader, McapSink};
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("demo.mcap");
//! let mut sink = McapSink::create(&path, &[("config", "seed = 1")]).unwrap();
//! let ch = sink.json_channel("/demo", "demo.Value", r#"{"type":"object"}"#).unwrap();
//! sink.write(ch, 10, br#"{"x":1}"#).unwrap();
//! sink.finish().unwrap();
//! let r = McapReader::open(&path).unwrap();
//! assert_eq!(r.metadata("aod", "config").as_deref(), Some("seed = 1"));
//! assert_eq!(r.messages("/demo").unwrap()[0].log_time, 10);
//! ```

use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::{CaptureError, FrameBuf, FrameGeometry, FrameSource};
use foxglove::Encode;
use foxglove::messages::{
    CameraCalibration, Color, FrameTransform, ImageAnnotations, Point2, PointsAnnotation,
    Quaternion, RawImage, Timestamp, Vector3,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

pub mod flush_behind;
use flush_behind::{FLUSH_EVERY, FlushBehind};

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    /// The file could not be created, written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP library refused a record (or the file is not MCAP).
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What the MCAP library said.
        message: String,
    },
    /// A message could not be encoded.
    #[error("{path}: topic {topic}: cannot encode: {message}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The encoder's message.
        message: String,
    },
}

/// An MCAP file being written.
pub struct McapSink {
    writer: ::mcap::Writer<BufWriter<FlushBehind>>,
    path: PathBuf,
    /// Per channel id: its topic and the next sequence number.
    channels: BTreeMap<u16, (String, u32)>,
    /// The encoding buffer, kept between messages: a frame's megabytes are not allocated
    /// (and faulted in) afresh for every frame.
    buf: Vec<u8>,
}

impl std::fmt::Debug for McapSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapSink")
            .field("path", &self.path)
            .field("channels", &self.channels)
            .finish()
    }
}

/// A channel of an [`McapSink`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ChannelId(u16);

/// What [`McapSink::finish`] wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Written {
    /// Messages written.
    pub messages: u64,
    /// Channels.
    pub channels: u64,
}

impl McapSink {
    /// Creates `path` (truncating it) and writes `metadata` as one metadata record named
    /// `aod` (AOD stores the run's config there, so a recording replays on its own). The
    /// header names no profile: the file holds Foxglove's schemas and JSON.
    pub fn create(path: &Path, metadata: &[(&str, &str)]) -> Result<Self, McapError> {
        Self::create_with_profile(path, "", metadata)
    }

    /// [`McapSink::create`] with `profile` in the file's header (`ros2`: the MCAP ROS 2
    /// profile, every channel CDR with a `ros2msg` schema: [`McapSink::cdr_channel`]).
    pub fn create_with_profile(
        path: &Path,
        profile: &str,
        metadata: &[(&str, &str)],
    ) -> Result<Self, McapError> {
        let io = |source| McapError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let fmt = |e: ::mcap::McapError| McapError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let mut writer = ::mcap::WriteOptions::new()
            .compression(Some(::mcap::Compression::Lz4))
            .profile(profile)
            .library(concat!("aod ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(FlushBehind::new(file, FLUSH_EVERY)))
            .map_err(fmt)?;
        let metadata = ::mcap::records::Metadata {
            name: "aod".into(),
            metadata: metadata
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
        };
        writer.write_metadata(&metadata).map_err(fmt)?;
        Ok(McapSink {
            writer,
            path: path.to_path_buf(),
            channels: BTreeMap::new(),
            buf: Vec::new(),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn fmt_err(&self, e: ::mcap::McapError) -> McapError {
        McapError::Format {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: (&str, &str, &[u8]),
        encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<ChannelId, McapError> {
        let schema_id = self
            .writer
            .add_schema(schema.0, schema.1, schema.2)
            .map_err(|e| self.fmt_err(e))?;
        let id = self
            .writer
            .add_channel(schema_id, topic, encoding, metadata)
            .map_err(|e| self.fmt_err(e))?;
        self.channels.insert(id, (topic.to_string(), 0));
        Ok(ChannelId(id))
    }

    /// A channel of a Foxglove well-known schema (`T` is one of `foxglove::messages`).
    pub fn foxglove_channel<T: Encode>(&mut self, topic: &str) -> Result<ChannelId, McapError> {
        let schema = T::get_schema().ok_or_else(|| McapError::Encode {
            path: self.path.clone(),
            topic: topic.into(),
            message: "the type has no schema".into(),
        })?;
        let encoding = T::get_message_encoding();
        self.channel(
            topic,
            (&schema.name, &schema.encoding, &schema.data),
            &encoding,
            &BTreeMap::new(),
        )
    }

    /// A JSON channel with a JSON schema (`schema` is the schema's JSON text).
    pub fn json_channel(
        &mut self,
        topic: &str,
        name: &str,
        schema: &str,
    ) -> Result<ChannelId, McapError> {
        self.channel(
            topic,
            (name, "jsonschema", schema.as_bytes()),
            "json",
            &BTreeMap::new(),
        )
    }

    /// A channel of the MCAP ROS 2 profile: CDR messages of `ros_type` (`pkg/msg/Name`, the
    /// schema's name), whose `ros2msg` schema is `definition` (the type's `.msg` text with its
    /// dependencies: `aod_stages::ros2::msgdef::schema`); `metadata` is the channel's
    /// (rosbag2 keeps `offered_qos_profiles` there).
    pub fn cdr_channel(
        &mut self,
        topic: &str,
        ros_type: &str,
        definition: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<ChannelId, McapError> {
        self.channel(
            topic,
            (ros_type, "ros2msg", definition.as_bytes()),
            "cdr",
            metadata,
        )
    }

    /// Writes one message (already encoded for its channel) with `log_ns` as its log and
    /// publish time.
    pub fn write(&mut self, ch: ChannelId, log_ns: u64, data: &[u8]) -> Result<(), McapError> {
        let sequence = self.channels.get(&ch.0).map_or(0, |c| c.1);
        let header = ::mcap::records::MessageHeader {
            channel_id: ch.0,
            sequence,
            log_time: log_ns,
            publish_time: log_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.fmt_err(e))?;
        if let Some(c) = self.channels.get_mut(&ch.0) {
            c.1 = c.1.wrapping_add(1);
        }
        Ok(())
    }

    /// Encodes and writes a Foxglove message.
    pub fn write_foxglove<T: Encode>(
        &mut self,
        ch: ChannelId,
        log_ns: u64,
        msg: &T,
    ) -> Result<(), McapError> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let written = match msg.encode(&mut buf) {
            Ok(_) => self.write(ch, log_ns, &buf),
            Err(e) => Err(McapError::Encode {
                path: self.path.clone(),
                topic: self
                    .channels
                    .get(&ch.0)
                    .map(|c| c.0.clone())
                    .unwrap_or_default(),
                message: e.to_string(),
            }),
        };
        self.buf = buf;
        written
    }

    /// Writes the summary and index and closes the file.
    pub fn finish(mut self) -> Result<Written, McapError> {
        let summary = self.writer.finish().map_err(|e| self.fmt_err(e))?;
        let stats = summary.stats.unwrap_or_default();
        Ok(Written {
            messages: stats.message_count,
            channels: u64::from(stats.channel_count),
        })
    }
}

/// A timestamp from monotonic nanoseconds.
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new(
        u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
        (ns % 1_000_000_000) as u32,
    )
}

/// An RGB8 image (`stride` bytes a row) as `foxglove.RawImage` (`rgb8`).
pub fn rgb_image(
    ns: u64,
    frame_id: &str,
    width: u32,
    height: u32,
    stride: u32,
    rgb: &[u8],
) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(ns)),
        frame_id: frame_id.into(),
        width,
        height,
        encoding: "rgb8".into(),
        step: stride,
        data: foxglove::bytes::Bytes::copy_from_slice(rgb),
    }
}

/// A little-endian Z16 depth image as `foxglove.RawImage` (`16UC1`, `2·width` bytes a row).
pub fn depth_image(ns: u64, frame_id: &str, width: u32, height: u32, depth: &[u8]) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(ns)),
        frame_id: frame_id.into(),
        width,
        height,
        encoding: "16UC1".into(),
        step: width * 2,
        data: foxglove::bytes::Bytes::copy_from_slice(depth),
    }
}

/// Pinhole intrinsics `[fx, fy, cx, cy]` (no distortion) as `foxglove.CameraCalibration`.
pub fn calibration(
    ns: u64,
    frame_id: &str,
    width: u32,
    height: u32,
    k: [f64; 4],
) -> CameraCalibration {
    let [fx, fy, cx, cy] = k;
    CameraCalibration {
        timestamp: Some(timestamp(ns)),
        frame_id: frame_id.into(),
        width,
        height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }
}

/// A pose `[x, y, z, rx, ry, rz]` (metres, rotation vector) of `child` in `parent` as
/// `foxglove.FrameTransform`.
pub fn transform(ns: u64, parent: &str, child: &str, pose: [f64; 6]) -> FrameTransform {
    let [x, y, z, rx, ry, rz] = pose;
    let angle = (rx * rx + ry * ry + rz * rz).sqrt();
    let (s, w) = if angle > 1e-12 {
        ((angle / 2.0).sin() / angle, (angle / 2.0).cos())
    } else {
        (0.5, 1.0)
    };
    FrameTransform {
        timestamp: Some(timestamp(ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x, y, z }),
        rotation: Some(Quaternion {
            x: rx * s,
            y: ry * s,
            z: rz * s,
            w,
        }),
    }
}

/// A detection box `[x0, y0, x1, y1]` (pixels) as a closed outline in
/// `foxglove.ImageAnnotations`; no box (an empty annotation) when `bbox` is `None`.
pub fn box_annotation(ns: u64, bbox: Option<[f32; 4]>) -> ImageAnnotations {
    let points = bbox
        .map(|[x0, y0, x1, y1]| {
            let (x0, y0, x1, y1) = (f64::from(x0), f64::from(y0), f64::from(x1), f64::from(y1));
            vec![PointsAnnotation {
                timestamp: Some(timestamp(ns)),
                r#type: 2, // LINE_LOOP
                points: vec![
                    Point2 { x: x0, y: y0 },
                    Point2 { x: x1, y: y0 },
                    Point2 { x: x1, y: y1 },
                    Point2 { x: x0, y: y1 },
                ],
                outline_color: Some(Color {
                    r: 1.0,
                    g: 0.2,
                    b: 0.1,
                    a: 1.0,
                }),
                outline_colors: Vec::new(),
                fill_color: None,
                thickness: 2.0,
                metadata: Vec::new(),
            }]
        })
        .unwrap_or_default();
    ImageAnnotations {
        timestamp: Some(timestamp(ns)),
        circles: Vec::new(),
        points,
        texts: Vec::new(),
        metadata: Vec::new(),
    }
}

/// One message read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// Its log time, nanoseconds.
    pub log_time: u64,
    /// Its sequence number on its channel.
    pub sequence: u32,
    /// The encoded message.
    pub data: Vec<u8>,
}

/// A channel of a recording, as its summary declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// The schema's name (`foxglove.RawImage`, `sensor_msgs/msg/Image`).
    pub schema: String,
    /// The schema's encoding (`protobuf`, `jsonschema`, `ros2msg`).
    pub schema_encoding: String,
    /// The schema itself.
    pub schema_data: Vec<u8>,
    /// The messages' encoding (`protobuf`, `json`, `cdr`).
    pub message_encoding: String,
    /// The channel's metadata.
    pub metadata: BTreeMap<String, String>,
    /// Messages on it, by the file's statistics.
    pub messages: u64,
}

/// A recording read into memory.
#[derive(Debug)]
pub struct McapReader {
    path: PathBuf,
    bytes: Vec<u8>,
}

impl McapReader {
    /// Reads `path` and checks that it is MCAP.
    pub fn open(path: &Path) -> Result<Self, McapError> {
        let bytes = std::fs::read(path).map_err(|source| McapError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let r = McapReader {
            path: path.to_path_buf(),
            bytes,
        };
        // The reader checks the magic lazily; a file that is not MCAP is refused here.
        if !r.bytes.starts_with(::mcap::MAGIC) || !r.bytes.ends_with(::mcap::MAGIC) {
            return Err(McapError::Format {
                path: r.path.clone(),
                message: "not an MCAP file (no MCAP magic at its start and end)".into(),
            });
        }
        ::mcap::read::LinearReader::new(&r.bytes).map_err(|e| r.fmt_err(e))?;
        Ok(r)
    }

    fn fmt_err(&self, e: ::mcap::McapError) -> McapError {
        McapError::Format {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    /// The profile the file's header names (`""`: none, as AOD's Foxglove recordings;
    /// `ros2`: the MCAP ROS 2 profile).
    pub fn profile(&self) -> Result<String, McapError> {
        let mut reader =
            ::mcap::read::LinearReader::new(&self.bytes).map_err(|e| self.fmt_err(e))?;
        match reader.next() {
            Some(Ok(::mcap::records::Record::Header(h))) => Ok(h.profile),
            Some(Err(e)) => Err(self.fmt_err(e)),
            _ => Err(McapError::Format {
                path: self.path.clone(),
                message: "no header record after the magic".into(),
            }),
        }
    }

    /// The value `key` of the metadata record `name`, if present.
    pub fn metadata(&self, name: &str, key: &str) -> Option<String> {
        let reader = ::mcap::read::LinearReader::new(&self.bytes).ok()?;
        reader.filter_map(Result::ok).find_map(|r| match r {
            ::mcap::records::Record::Metadata(m) if m.name == name => m.metadata.get(key).cloned(),
            _ => None,
        })
    }

    /// Every message of `topic`, in log-time order.
    pub fn messages(&self, topic: &str) -> Result<Vec<Recorded>, McapError> {
        let stream = ::mcap::MessageStream::new(&self.bytes).map_err(|e| self.fmt_err(e))?;
        let mut out = Vec::new();
        for m in stream {
            let m = m.map_err(|e| self.fmt_err(e))?;
            if m.channel.topic == topic {
                out.push(Recorded {
                    log_time: m.log_time,
                    sequence: m.sequence,
                    data: m.data.into_owned(),
                });
            }
        }
        out.sort_by_key(|m| m.log_time);
        Ok(out)
    }

    /// The topics of the recording with their schema names.
    pub fn topics(&self) -> Result<BTreeMap<String, String>, McapError> {
        let stream = ::mcap::MessageStream::new(&self.bytes).map_err(|e| self.fmt_err(e))?;
        let mut out = BTreeMap::new();
        for m in stream {
            let m = m.map_err(|e| self.fmt_err(e))?;
            out.entry(m.channel.topic.clone()).or_insert_with(|| {
                m.channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default()
            });
        }
        Ok(out)
    }

    /// Every channel the file's summary declares (with or without messages), by topic.
    pub fn channels(&self) -> Result<BTreeMap<String, ChannelInfo>, McapError> {
        let summary = ::mcap::Summary::read(&self.bytes)
            .map_err(|e| self.fmt_err(e))?
            .ok_or_else(|| McapError::Format {
                path: self.path.clone(),
                message: "no summary section".into(),
            })?;
        let stats = summary.stats.as_ref();
        Ok(summary
            .channels
            .values()
            .map(|c| {
                let s = c.schema.as_deref();
                let info = ChannelInfo {
                    schema: s.map(|s| s.name.clone()).unwrap_or_default(),
                    schema_encoding: s.map(|s| s.encoding.clone()).unwrap_or_default(),
                    schema_data: s.map(|s| s.data.to_vec()).unwrap_or_default(),
                    message_encoding: c.message_encoding.clone(),
                    metadata: c.metadata.clone(),
                    messages: stats
                        .and_then(|st| st.channel_message_counts.get(&c.id).copied())
                        .unwrap_or(0),
                };
                (c.topic.clone(), info)
            })
            .collect())
    }

    /// The `foxglove.RawImage` messages of `topic`, decoded.
    pub fn images(&self, topic: &str) -> Result<Vec<(u64, RawImage)>, McapError> {
        use foxglove::Decode;
        self.messages(topic)?
            .into_iter()
            .map(|m| {
                RawImage::decode(m.data.as_slice())
                    .map(|img| (m.log_time, img))
                    .map_err(|e| McapError::Format {
                        path: self.path.clone(),
                        message: format!("topic {topic}: not a foxglove.RawImage: {e}"),
                    })
            })
            .collect()
    }
}

/// The `mcap` capture backend: the frames of a recording (`/camera/rgb`, `/camera/depth`,
/// `/camera/calibration`, as `aod run --record` writes them) played back one per step in
/// recorded order, into the capture stage's loaned frame. The pose asked for is ignored (a
/// recording shows what it shows); after the last frame, capture fails with an error naming
/// the file. So a new detector can be compared on a recorded cell run.
#[derive(Debug)]
pub struct McapFrames {
    path: PathBuf,
    geometry: aod_stages::stage::capture::FrameGeometry,
    frames: Vec<(RawImage, RawImage)>,
    next: usize,
}

impl McapFrames {
    /// Opens a recording and checks every frame against the first: same size, `rgb8` colour,
    /// `16UC1` depth, buffers of the size their rows say.
    pub fn open(path: &Path) -> Result<Self, McapError> {
        let r = McapReader::open(path)?;
        let bad = |message: String| McapError::Format {
            path: path.to_path_buf(),
            message,
        };
        if r.profile()? == "ros2" {
            return Err(bad(
                "a ROS 2 bag (MCAP ROS 2 profile): play it with `[capture] backend = \"rosbag2\"`"
                    .into(),
            ));
        }
        let rgb = r.images("/camera/rgb")?;
        let depth = r.images("/camera/depth")?;
        if rgb.is_empty() {
            return Err(bad(
                "no frames on /camera/rgb (recorded with `--record-every 0`?)".into(),
            ));
        }
        if rgb.len() != depth.len() {
            return Err(bad(format!(
                "{} colour frames but {} depth frames",
                rgb.len(),
                depth.len()
            )));
        }
        let calibration = r.messages("/camera/calibration")?;
        let k = calibration
            .first()
            .map(|m| {
                use foxglove::Decode;
                CameraCalibration::decode(m.data.as_slice())
                    .map_err(|e| bad(format!("/camera/calibration: {e}")))
            })
            .transpose()?
            .ok_or_else(|| bad("no /camera/calibration".into()))?;
        let (w, h) = (rgb[0].1.width, rgb[0].1.height);
        if k.k.len() != 9 {
            return Err(bad(format!(
                "/camera/calibration: K has {} values",
                k.k.len()
            )));
        }
        let geometry = aod_stages::stage::capture::FrameGeometry {
            width: w,
            height: h,
            // Z16 counts are millimetres in every AOD recording.
            depth_scale: 0.001,
            intrinsics: aod_stages::stage::capture::Intrinsics {
                fx: k.k[0],
                fy: k.k[4],
                cx: k.k[2],
                cy: k.k[5],
            },
        };
        let mut frames = Vec::with_capacity(rgb.len());
        for (i, ((_, c), (_, d))) in rgb.into_iter().zip(depth).enumerate() {
            let ok = c.width == w
                && c.height == h
                && d.width == w
                && d.height == h
                && c.encoding == "rgb8"
                && d.encoding == "16UC1"
                && c.data.len() == c.step as usize * h as usize
                && c.step as usize >= w as usize * 3
                && d.data.len() == w as usize * h as usize * 2;
            if !ok {
                return Err(bad(format!(
                    "frame {i}: {}x{} {} / {}x{} {} does not match the first frame ({w}x{h} rgb8 \
                     + 16UC1)",
                    c.width, c.height, c.encoding, d.width, d.height, d.encoding
                )));
            }
            frames.push((c, d));
        }
        Ok(McapFrames {
            path: path.to_path_buf(),
            geometry,
            frames,
            next: 0,
        })
    }

    /// Frames in the recording.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the recording has no frame (never: `open` refuses such a file).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

impl FrameSource for McapFrames {
    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    fn draw(
        &mut self,
        _pose: &TcpPose,
        _step: u64,
        frame: FrameBuf<'_>,
    ) -> Result<(), CaptureError> {
        let FrameBuf { rgb, depth } = frame;
        let Some((c, d)) = self.frames.get(self.next) else {
            return Err(CaptureError::Source(format!(
                "{}: the recording ends after {} frames",
                self.path.display(),
                self.frames.len()
            )));
        };
        let row = self.geometry.width as usize * 3;
        for (dst, src) in rgb
            .chunks_exact_mut(row)
            .zip(c.data.chunks_exact(c.step as usize))
        {
            dst.copy_from_slice(&src[..row]);
        }
        depth.copy_from_slice(&d.data);
        self.next += 1;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// A sink writing `f.mcap` in a fresh temporary directory (removed when dropped).
    fn sink_in_a_temp_dir() -> (tempfile::TempDir, std::path::PathBuf, McapSink) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.mcap");
        let sink = McapSink::create(&path, &[]).unwrap();
        (dir, path, sink)
    }

    #[test]
    fn an_rgb_frame_round_trips_through_a_file() {
        let (_dir, path, mut sink) = sink_in_a_temp_dir();
        let ch = sink.foxglove_channel::<RawImage>("/rgb").unwrap();
        let rgb: Vec<u8> = (0..4 * 2 * 3).map(|i| i as u8).collect();
        sink.write_foxglove(ch, 7, &rgb_image(7, "camera", 4, 2, 12, &rgb))
            .unwrap();
        let w = sink.finish().unwrap();
        assert_eq!(w.messages, 1);
        let r = McapReader::open(&path).unwrap();
        let imgs = r.images("/rgb").unwrap();
        assert_eq!(imgs.len(), 1);
        assert_eq!(imgs[0].1.data.as_ref(), rgb.as_slice());
        assert_eq!(imgs[0].1.encoding, "rgb8");
        assert_eq!(
            r.topics().unwrap().get("/rgb").map(String::as_str),
            Some("foxglove.RawImage")
        );
    }

    #[test]
    fn recorded_frames_play_back_in_order() {
        use aod_stages::stage::capture::FrameSource;
        let (_dir, path, mut sink) = sink_in_a_temp_dir();
        let rgb_ch = sink.foxglove_channel::<RawImage>("/camera/rgb").unwrap();
        let depth_ch = sink.foxglove_channel::<RawImage>("/camera/depth").unwrap();
        let k_ch = sink
            .foxglove_channel::<CameraCalibration>("/camera/calibration")
            .unwrap();
        for i in 0..3u8 {
            let t = u64::from(i) * 10;
            let rgb = vec![i; 4 * 2 * 3];
            let depth = vec![i + 1; 4 * 2 * 2];
            sink.write_foxglove(rgb_ch, t, &rgb_image(t, "camera", 4, 2, 12, &rgb))
                .unwrap();
            sink.write_foxglove(depth_ch, t, &depth_image(t, "camera", 4, 2, &depth))
                .unwrap();
            sink.write_foxglove(
                k_ch,
                t,
                &calibration(t, "camera", 4, 2, [3.0, 3.0, 1.5, 0.5]),
            )
            .unwrap();
        }
        sink.finish().unwrap();
        let mut f = McapFrames::open(&path).unwrap();
        assert_eq!(f.geometry().intrinsics.cx, 1.5);
        let (mut rgb, mut depth) = (vec![0u8; 24], vec![0u8; 16]);
        let pose = aod_stages::pose::TcpPose::default();
        for i in 0..3u8 {
            f.fill(&pose, 0, &mut rgb, &mut depth).unwrap();
            assert!(rgb.iter().all(|b| *b == i) && depth.iter().all(|b| *b == i + 1));
        }
        let e = f
            .fill(&pose, 3, &mut rgb, &mut depth)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("f.mcap") && e.contains("ends after 3 frames"),
            "{e}"
        );
    }

    #[test]
    fn a_rotation_vector_becomes_a_unit_quaternion() {
        let t = transform(
            0,
            "base",
            "tcp",
            [0.0, 0.0, 0.0, 0.0, 0.0, std::f64::consts::PI],
        );
        let q = t.rotation.unwrap();
        assert!((q.z - 1.0).abs() < 1e-12 && q.w.abs() < 1e-12, "{q:?}");
    }

    #[test]
    fn a_ros2_profile_file_says_so_in_its_header_and_its_channels_are_cdr() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut sink = McapSink::create_with_profile(&path, "ros2", &[]).unwrap();
        let qos = BTreeMap::from([(
            "offered_qos_profiles".to_string(),
            "- depth: 5\n".to_string(),
        )]);
        let ch = sink
            .cdr_channel("/s", "std_msgs/msg/String", "string data\n", &qos)
            .unwrap();
        sink.write(ch, 3, &[0, 1, 0, 0, 1, 0, 0, 0, 0]).unwrap();
        sink.finish().unwrap();
        let r = McapReader::open(&path).unwrap();
        assert_eq!(r.profile().unwrap(), "ros2");
        let c = &r.channels().unwrap()["/s"];
        assert_eq!((c.message_encoding.as_str(), c.messages), ("cdr", 1));
        assert_eq!(c.metadata["offered_qos_profiles"], "- depth: 5\n");
        assert_eq!(
            (c.schema.as_str(), c.schema_encoding.as_str()),
            ("std_msgs/msg/String", "ros2msg")
        );
        assert_eq!(c.schema_data, b"string data\n");
    }

    #[test]
    fn the_mcap_backend_sends_a_ros2_bag_to_the_rosbag2_backend() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bag.mcap");
        McapSink::create_with_profile(&path, "ros2", &[])
            .unwrap()
            .finish()
            .unwrap();
        let e = McapFrames::open(&path).unwrap_err().to_string();
        assert!(e.contains("bag.mcap") && e.contains("rosbag2"), "{e}");
    }

    #[test]
    fn a_foxglove_recording_names_no_profile() {
        let (_dir, path, sink) = sink_in_a_temp_dir();
        sink.finish().unwrap();
        assert_eq!(McapReader::open(&path).unwrap().profile().unwrap(), "");
    }

    #[test]
    fn a_file_that_is_not_mcap_is_refused_with_its_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("junk.mcap");
        std::fs::write(&path, b"not an mcap file at all").unwrap();
        let e = McapReader::open(&path).unwrap_err().to_string();
        assert!(e.contains("junk.mcap"), "{e}");
    }
}
