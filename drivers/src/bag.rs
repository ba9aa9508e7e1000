//! The `bag` capture backend: RealSense recordings, the ROS 1 `.bag` files librealsense's
//! recorder writes (realsense-viewer, `rs-record`, `rs2::recorder`, `pyrealsense2.recorder`, up
//! to librealsense 2.57; the 2.58 and 2.59 wheels on PyPI record only ROS 2 `.db3` files, which
//! this backend does not read: docs/boundaries.md). The bag is read with the `rosbag` crate (uncompressed, lz4 and bz2
//! chunks); the messages are decoded here.
//!
//! # What is read
//! - colour: `/device_D/sensor_S/Color_I/image/data` (`sensor_msgs/Image`, `rgb8` or `bgr8`),
//!   written into the frame as RGB8 rows;
//! - depth: `/device_D/sensor_S/Depth_I/image/data` (`mono16`, librealsense's name for Z16, or
//!   `16UC1`), written as little-endian Z16. Depth is as the depth sensor recorded it: **not
//!   aligned to colour** (the live backend aligns; a bag holds the raw streams);
//! - intrinsics: the colour stream's `…/Color_I/info/camera_info` (`K` → fx, fy, cx, cy), as
//!   recorded, principal point included (no `(w − 1)/2` convention applies; distortion is not
//!   modelled). The depth stream's are in [`BagSource::depth_intrinsics`];
//! - depth units: the value librealsense appends to every depth image (its `Image` carries a
//!   `float32 depth_units` after the data when the header's `frame_id` is `"1"`), else the
//!   depth sensor's `…/option/Depth_Units/value` (older recorders). Units that change during
//!   the recording are refused.
//!
//! # Playback
//! One frame per step: the colour frames in recorded order (bag time), each paired with the
//! depth frame whose own timestamp (the image header's stamp, as librealsense's syncer pairs
//! them) is nearest, the earlier on a tie. The pose asked for is ignored (a recording cannot
//! move). After the last colour frame, [`FrameSource::fill`] fails with
//! [`BagError::Ended`] naming the file: a recording does not loop.
//!
//! Every frame is checked when the bag is opened (topics, encodings, sizes against `[capture]`'s
//! width and height), so a bad recording is refused before the run starts, with an error that
//! names the file and what is wrong.
//!
//! ```
//! use aod_drivers::bag::BagSource;
//! let e = BagSource::open(std::path::Path::new("no-such.bag"), 640, 480).unwrap_err();
//! assert!(e.to_string().contains("no-such.bag"), "{e}");
//! ```

use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::{CaptureError, FrameBuf, FrameGeometry, FrameSource, Intrinsics};
use rosbag::record_types::Chunk;
use rosbag::{ChunkRecord, IndexRecord, MessageRecord, RosBag};
use std::io::Read;
use std::path::{Path, PathBuf};

/// Why a bag could not be opened or a frame not be read.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The bag.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a ROS 1 bag, or a record or message in it is corrupt.
    #[error("{path}: not a readable ROS 1 bag: {message}")]
    Malformed {
        /// The bag.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A readable bag that is not a RealSense recording this backend plays: a topic missing, an
    /// encoding not supported, a size other than `[capture]`'s.
    #[error("{path}: {message}")]
    Unsupported {
        /// The bag.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Every recorded frame has been handed out.
    #[error("{path}: the recording ends after {frames} frames (a bag does not loop)")]
    Ended {
        /// The bag.
        path: PathBuf,
        /// Frames it holds.
        frames: usize,
    },
}

/// The first line of a ROS 1 bag (format 2.0).
const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

/// A message's place in the bag: chunk (index into the chunk positions) and record ordinal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Loc {
    chunk: usize,
    ordinal: usize,
}

/// The pixel encodings this backend decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Rgb8,
    Bgr8,
    Z16,
}

impl Encoding {
    fn colour(name: &str) -> Option<Self> {
        match name {
            "rgb8" => Some(Encoding::Rgb8),
            "bgr8" => Some(Encoding::Bgr8),
            _ => None,
        }
    }

    fn depth(name: &str) -> Option<Self> {
        // librealsense writes Z16 as `mono16`; `16UC1` is the other ROS name for it.
        matches!(name, "mono16" | "16UC1").then_some(Encoding::Z16)
    }

    fn bytes_per_pixel(self) -> usize {
        match self {
            Encoding::Rgb8 | Encoding::Bgr8 => 3,
            Encoding::Z16 => 2,
        }
    }
}

/// One recorded image, as indexed at open.
#[derive(Debug, Clone, Copy)]
struct Frame {
    loc: Loc,
    /// Bag (record) time, nanoseconds.
    time: u64,
    /// The image's own timestamp (header stamp), nanoseconds.
    stamp: u64,
    /// The frame number librealsense stores in the header's `seq`.
    seq: u32,
    encoding: Encoding,
    big_endian: bool,
    step: usize,
    /// librealsense's per-frame depth units (non-zero), if the image carries them.
    units: Option<f32>,
}

/// A RealSense `.bag` recording played as a frame source.
pub struct BagSource {
    path: PathBuf,
    bag: RosBag,
    chunks: Vec<u64>,
    /// (colour, depth) per step.
    pairs: Vec<(Frame, Frame)>,
    geometry: FrameGeometry,
    depth_intrinsics: Intrinsics,
    next: usize,
}

/// The connections of the streams this backend reads: (connection id, topic).
struct Streams {
    colour: (u32, String),
    depth: (u32, String),
    colour_info: Option<u32>,
    depth_info: Option<u32>,
    depth_units: Option<u32>,
}

impl std::fmt::Debug for BagSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagSource")
            .field("path", &self.path)
            .field("frames", &self.pairs.len())
            .field("next", &self.next)
            .field("geometry", &self.geometry)
            .finish()
    }
}

impl BagSource {
    /// Opens a recording and indexes and checks every colour and depth frame; `width` and
    /// `height` are `[capture]`'s, which both streams must have.
    pub fn open(path: &Path, width: u32, height: u32) -> Result<Self, BagError> {
        let bad = |message: String| BagError::Malformed {
            path: path.to_path_buf(),
            message,
        };
        let unsupported = |message: String| BagError::Unsupported {
            path: path.to_path_buf(),
            message,
        };
        check_bag_header(path)?;
        let bag = RosBag::new(path).map_err(|e| bad(e.to_string()))?;

        // The index section: every connection, and where each chunk starts.
        let mut connections: Vec<(u32, String, String)> = Vec::new();
        let mut chunks = Vec::new();
        for record in bag.index_records() {
            match record.map_err(|e| bad(format!("index section: {}", rosbag_message(&e))))? {
                IndexRecord::Connection(c) => {
                    connections.push((c.id, c.topic.to_string(), c.tp.to_string()))
                }
                IndexRecord::ChunkInfo(info) => chunks.push(info.chunk_pos),
                IndexRecord::IndexData(_) => {}
            }
        }
        let streams = find_streams(&connections).map_err(unsupported)?;

        // The chunk section: every message of those connections, in file order.
        let mut colour = Vec::new();
        let mut depth = Vec::new();
        let mut colour_info = None;
        let mut depth_info = None;
        // The depth sensor's Depth_Units option: every value recorded, in file order.
        let mut option_units: Vec<f32> = Vec::new();
        for (ci, &pos) in chunks.iter().enumerate() {
            let chunk = read_chunk(&bag, pos).map_err(|m| bad(format!("chunk {ci}: {m}")))?;
            for (ordinal, record) in chunk.messages().enumerate() {
                let record = record.map_err(|e| {
                    bad(format!(
                        "chunk {ci}, record {ordinal}: {}",
                        rosbag_message(&e)
                    ))
                })?;
                let MessageRecord::MessageData(m) = record else {
                    continue;
                };
                let loc = Loc { chunk: ci, ordinal };
                let at = |topic: &str, what: String| {
                    unsupported(format!("{topic}, message at {} ns: {what}", m.time))
                };
                if m.conn_id == streams.colour.0 || m.conn_id == streams.depth.0 {
                    let is_colour = m.conn_id == streams.colour.0;
                    let topic = if is_colour {
                        &streams.colour.1
                    } else {
                        &streams.depth.1
                    };
                    let img = parse_image(m.data).map_err(|e| at(topic, e))?;
                    let frame = index_image(&img, is_colour, width, height, loc, m.time)
                        .map_err(|e| at(topic, e))?;
                    if is_colour {
                        colour.push(frame);
                    } else {
                        depth.push(frame);
                    }
                } else if Some(m.conn_id) == streams.colour_info && colour_info.is_none() {
                    colour_info =
                        Some(parse_camera_info(m.data).map_err(|e| {
                            at(&format!("{}/info/camera_info", streams.colour.1), e)
                        })?);
                } else if Some(m.conn_id) == streams.depth_info && depth_info.is_none() {
                    depth_info =
                        Some(parse_camera_info(m.data).map_err(|e| {
                            at(&format!("{}/info/camera_info", streams.depth.1), e)
                        })?);
                } else if Some(m.conn_id) == streams.depth_units {
                    option_units.push(parse_f32(m.data).map_err(|e| at("Depth_Units/value", e))?);
                }
            }
        }
        let info = |name: &str, i: Option<CameraInfo>| {
            i.ok_or_else(|| {
                unsupported(format!(
                    "no {name} intrinsics: the topic {}/info/camera_info is missing or empty",
                    if name == "colour" {
                        &streams.colour.1
                    } else {
                        &streams.depth.1
                    }
                    .trim_end_matches("/image/data")
                ))
            })
        };
        let colour_info = info("colour", colour_info)?;
        let depth_info = info("depth", depth_info)?;
        for (name, i) in [("colour", &colour_info), ("depth", &depth_info)] {
            if (i.width, i.height) != (width, height) {
                return Err(unsupported(format!(
                    "the {name} stream is {}x{}, [capture] asks for {width}x{height}",
                    i.width, i.height
                )));
            }
        }
        if colour.is_empty() || depth.is_empty() {
            return Err(unsupported(format!(
                "{} colour and {} depth frames: both streams need at least one",
                colour.len(),
                depth.len()
            )));
        }
        let units = depth_units(&depth, &option_units).map_err(unsupported)?;
        let pairs = pair(colour, depth);
        tracing::info!(
            path = %path.display(),
            frames = pairs.len(),
            colour = %streams.colour.1,
            depth = %streams.depth.1,
            depth_units = units,
            "RealSense recording opened"
        );
        Ok(BagSource {
            path: path.to_path_buf(),
            bag,
            chunks,
            pairs,
            geometry: FrameGeometry {
                width,
                height,
                depth_scale: f64::from(units),
                intrinsics: colour_info.intrinsics,
            },
            depth_intrinsics: depth_info.intrinsics,
            next: 0,
        })
    }

    /// Frames (colour-depth pairs) in the recording, one per step.
    pub fn frames(&self) -> usize {
        self.pairs.len()
    }

    /// The depth stream's recorded intrinsics (the frame's are the colour stream's: the depth
    /// image is not aligned to colour).
    pub fn depth_intrinsics(&self) -> Intrinsics {
        self.depth_intrinsics
    }

    /// The recorded frame numbers (colour, depth) of the pair the next [`FrameSource::fill`]
    /// hands out; `None` at the end.
    pub fn next_frame_numbers(&self) -> Option<(u32, u32)> {
        self.pairs.get(self.next).map(|(c, d)| (c.seq, d.seq))
    }

    fn read(&self, rgb: &mut [u8], depth: &mut [u8]) -> Result<(), BagError> {
        let bad = |message: String| BagError::Malformed {
            path: self.path.clone(),
            message,
        };
        let Some((c, d)) = self.pairs.get(self.next).copied() else {
            return Err(BagError::Ended {
                path: self.path.clone(),
                frames: self.pairs.len(),
            });
        };
        let (w, h) = (self.geometry.width as usize, self.geometry.height as usize);
        // Colour and depth of one pair usually share a chunk: decompress it once.
        let mut jobs = [(c, true), (d, false)];
        jobs.sort_by_key(|(f, _)| (f.loc.chunk, f.loc.ordinal));
        let mut i = 0;
        while i < jobs.len() {
            let ci = jobs[i].0.loc.chunk;
            let pos = self.chunks.get(ci).copied().unwrap_or_default();
            let chunk = read_chunk(&self.bag, pos).map_err(|m| bad(format!("chunk {ci}: {m}")))?;
            let mut records = chunk.messages().enumerate();
            while let Some(&(frame, is_colour)) = jobs.get(i).filter(|j| j.0.loc.chunk == ci) {
                let data = records
                    .find(|(o, _)| *o == frame.loc.ordinal)
                    .and_then(|(_, r)| r.ok())
                    .and_then(|r| match r {
                        MessageRecord::MessageData(m) => Some(m.data),
                        MessageRecord::Connection(_) => None,
                    })
                    .ok_or_else(|| {
                        bad(format!(
                            "chunk {ci}, record {}: the message indexed at open is gone",
                            frame.loc.ordinal
                        ))
                    })?;
                let img = parse_image(data).map_err(&bad)?;
                if is_colour {
                    copy_colour(&img, frame, w, h, rgb).map_err(&bad)?;
                } else {
                    copy_depth(&img, frame, w, h, depth).map_err(&bad)?;
                }
                i += 1;
            }
        }
        Ok(())
    }
}

impl FrameSource for BagSource {
    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    fn draw(&mut self, pose: &TcpPose, step: u64, frame: FrameBuf<'_>) -> Result<(), CaptureError> {
        self.read(frame.rgb, frame.depth)
            .map_err(|e| CaptureError::Source(format!("bag: {e}")))?;
        tracing::debug!(frame = self.next, step, asked = ?pose.0, "bag frame handed out; the pose is not used");
        self.next += 1;
        Ok(())
    }
}

/// `rosbag`'s error without its type-name prefix.
fn rosbag_message(e: &rosbag::Error) -> String {
    let s = e.to_string();
    s.strip_prefix("rosbag::Error: ").unwrap_or(&s).to_string()
}

/// Reads the bag header and checks that `index_pos` lies in the file, after the header: the
/// `rosbag` crate slices the memory map with it unchecked, and an unfinished recording (the
/// recorder was killed) leaves it 0.
fn check_bag_header(path: &Path) -> Result<(), BagError> {
    let io = |source| BagError::Io {
        path: path.to_path_buf(),
        source,
    };
    let bad = |message: String| BagError::Malformed {
        path: path.to_path_buf(),
        message,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let mut read = |n: usize, what: &str| -> Result<Vec<u8>, BagError> {
        let mut buf = vec![0; n];
        file.read_exact(&mut buf).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                bad(format!("the file ends inside the {what}"))
            } else {
                io(e)
            }
        })?;
        Ok(buf)
    };
    let u32_at = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let magic = read(MAGIC.len(), "first line")?;
    if magic != MAGIC {
        return Err(bad(format!(
            "it starts with {:?}, not `#ROSBAG V2.0` (ROS 1 bag format 2.0)",
            String::from_utf8_lossy(&magic)
        )));
    }
    let header_len = u32_at(&read(4, "bag header")?) as usize;
    if header_len > 1 << 16 {
        return Err(bad(format!("a bag header of {header_len} bytes")));
    }
    let header = read(header_len, "bag header")?;
    let mut fields = header.as_slice();
    let mut index_pos = None;
    while fields.len() >= 4 {
        let n = u32_at(fields) as usize;
        let Some(field) = fields.get(4..4 + n) else {
            return Err(bad("a bag header field runs past the header".into()));
        };
        if let Some(v) = field.strip_prefix(b"index_pos=")
            && let Ok(v) = <[u8; 8]>::try_from(v)
        {
            index_pos = Some(u64::from_le_bytes(v));
        }
        fields = &fields[4 + n..];
    }
    let data_len = u64::from(u32_at(&read(4, "bag header")?));
    let start = (MAGIC.len() + 4 + header_len + 4) as u64 + data_len;
    let index_pos = index_pos.ok_or_else(|| bad("the bag header has no index_pos".into()))?;
    if index_pos == 0 {
        return Err(BagError::Unsupported {
            path: path.to_path_buf(),
            message: "the bag has no index (index_pos = 0): the recorder did not close it \
                      (`rosbag reindex` can rebuild one)"
                .into(),
        });
    }
    if !(start..=len).contains(&index_pos) {
        return Err(bad(format!(
            "index_pos {index_pos} lies outside the file's records ({start}..={len})"
        )));
    }
    Ok(())
}

/// The chunk record at file position `pos`.
fn read_chunk(bag: &RosBag, pos: u64) -> Result<Chunk<'_>, String> {
    let mut records = bag.chunk_records();
    records
        .seek(pos)
        .map_err(|e| format!("at {pos}: {}", rosbag_message(&e)))?;
    match records.next() {
        Some(Ok(ChunkRecord::Chunk(c))) => Ok(c),
        Some(Ok(ChunkRecord::IndexData(_))) => Err(format!("at {pos}: index data, not a chunk")),
        Some(Err(e)) => Err(format!("at {pos}: {}", rosbag_message(&e))),
        None => Err(format!("at {pos}: no record")),
    }
}

/// The parts of a librealsense stream topic `/device_D/sensor_S/<Kind>_I/image/data`:
/// (kind, stream prefix `/device_D/sensor_S/<Kind>_I`, sensor prefix `/device_D/sensor_S`).
fn stream_topic(topic: &str) -> Option<(&str, &str, &str)> {
    let prefix = topic.strip_suffix("/image/data")?;
    let parts: Vec<&str> = prefix.split('/').collect();
    let [empty, device, sensor, stream] = parts.as_slice() else {
        return None;
    };
    let numbered = |s: &str, what: &str| {
        s.strip_prefix(what)
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
    };
    let (kind, index) = stream.rsplit_once('_')?;
    let ok = empty.is_empty()
        && numbered(device, "device_")
        && numbered(sensor, "sensor_")
        && !index.is_empty()
        && index.bytes().all(|b| b.is_ascii_digit());
    let sensor_prefix = &prefix[..prefix.len() - stream.len() - 1];
    ok.then_some((kind, prefix, sensor_prefix))
}

/// Finds the colour and depth image streams (the first of each kind) and their info topics.
fn find_streams(connections: &[(u32, String, String)]) -> Result<Streams, String> {
    let id_of = |topic: &str| {
        connections
            .iter()
            .find(|(_, t, _)| t == topic)
            .map(|(id, _, _)| *id)
    };
    let image = |kind: &str| {
        let mut found = connections.iter().filter(|(_, t, ty)| {
            ty == "sensor_msgs/Image" && stream_topic(t).is_some_and(|(k, _, _)| k == kind)
        });
        let first = found.next();
        if let Some((_, t, _)) = first
            && let Some((_, other, _)) = found.next()
        {
            tracing::warn!(use = %t, ignore = %other, "several {kind} streams in the bag: the first is played");
        }
        first.map(|(id, t, _)| (*id, t.clone()))
    };
    let (Some(colour), Some(depth)) = (image("Color"), image("Depth")) else {
        let images: Vec<&str> = connections
            .iter()
            .filter(|(_, t, _)| t.ends_with("/image/data"))
            .map(|(_, t, _)| t.as_str())
            .collect();
        return Err(format!(
            "not a RealSense colour + depth recording: it needs the image topics \
             /device_N/sensor_N/Color_N/image/data and /device_N/sensor_N/Depth_N/image/data \
             (sensor_msgs/Image); its image topics are [{}]",
            images.join(", ")
        ));
    };
    let (_, colour_prefix, _) = stream_topic(&colour.1).unwrap_or_default();
    let (_, depth_prefix, depth_sensor) = stream_topic(&depth.1).unwrap_or_default();
    Ok(Streams {
        colour_info: id_of(&format!("{colour_prefix}/info/camera_info")),
        depth_info: id_of(&format!("{depth_prefix}/info/camera_info")),
        depth_units: id_of(&format!("{depth_sensor}/option/Depth_Units/value")),
        colour,
        depth,
    })
}

/// Checks one image against its stream and `[capture]`'s size and indexes it.
fn index_image(
    img: &Image<'_>,
    is_colour: bool,
    width: u32,
    height: u32,
    loc: Loc,
    time: u64,
) -> Result<Frame, String> {
    let (kind, encoding) = if is_colour {
        ("colour", Encoding::colour(img.encoding))
    } else {
        ("depth", Encoding::depth(img.encoding))
    };
    let encoding = encoding.ok_or_else(|| {
        format!(
            "{kind} encoding `{}` is not supported ({})",
            img.encoding,
            if is_colour {
                "rgb8 or bgr8"
            } else {
                "mono16 (Z16) or 16UC1"
            }
        )
    })?;
    if (img.width, img.height) != (width, height) {
        return Err(format!(
            "a {}x{} {kind} image, [capture] asks for {width}x{height}",
            img.width, img.height
        ));
    }
    let row = width as usize * encoding.bytes_per_pixel();
    let step = img.step as usize;
    if step < row {
        return Err(format!("row step {step} bytes, a row needs {row}"));
    }
    let need = step.checked_mul(height as usize);
    if need != Some(img.data.len()) {
        return Err(format!(
            "{} bytes of pixels, {height} rows of {step} bytes make {}",
            img.data.len(),
            step.saturating_mul(height as usize)
        ));
    }
    let units = img.depth_units.filter(|u| *u != 0.0);
    Ok(Frame {
        loc,
        time,
        stamp: img.stamp,
        seq: img.seq,
        encoding,
        big_endian: img.is_bigendian,
        step,
        units,
    })
}

/// The recording's one depth unit: every depth frame's own, else the sensor option's (which
/// must then not change during the recording).
fn depth_units(depth: &[Frame], option: &[f32]) -> Result<f32, String> {
    let option = match option {
        [] => None,
        [first, rest @ ..] => match rest.iter().find(|u| *u != first) {
            None => Some(*first),
            Some(other) => {
                if depth.iter().any(|f| f.units.is_none()) {
                    return Err(format!(
                        "the depth sensor's Depth_Units option changes during the recording \
                         ({first} then {other}) and the depth frames carry no units of their \
                         own; one depth unit per recording is supported"
                    ));
                }
                None
            }
        },
    };
    let mut units = None;
    for (i, f) in depth.iter().enumerate() {
        let Some(u) = f.units.or(option) else {
            return Err(format!(
                "depth frame {i} (frame number {}) carries no depth units and the bag has no \
                 Depth_Units option for the depth sensor",
                f.seq
            ));
        };
        match units {
            Some(prev) if prev != u => {
                return Err(format!(
                    "the depth units change from {prev} to {u} at depth frame {i} (frame \
                     number {}); one depth unit per recording is supported",
                    f.seq
                ));
            }
            _ => units = Some(u),
        }
    }
    let u = units.unwrap_or_default();
    if !(u.is_finite() && u > 0.0) {
        return Err(format!("depth units {u} m: must be positive"));
    }
    Ok(u)
}

/// One pair per colour frame in bag-time order, each with the depth frame of nearest stamp
/// (the earlier on a tie).
fn pair(mut colour: Vec<Frame>, mut depth: Vec<Frame>) -> Vec<(Frame, Frame)> {
    colour.sort_by_key(|f| f.time);
    depth.sort_by_key(|f| f.time);
    let mut by_stamp: Vec<usize> = (0..depth.len()).collect();
    by_stamp.sort_by_key(|&i| (depth[i].stamp, i));
    colour
        .into_iter()
        .map(|c| {
            let at = by_stamp.partition_point(|&i| depth[i].stamp < c.stamp);
            let before = at.checked_sub(1).map(|k| by_stamp[k]);
            let after = by_stamp.get(at).copied();
            let best = match (before, after) {
                (Some(b), Some(a)) => {
                    if c.stamp - depth[b].stamp <= depth[a].stamp - c.stamp {
                        b
                    } else {
                        a
                    }
                }
                (Some(i), None) | (None, Some(i)) => i,
                // `depth` is not empty (checked at open).
                (None, None) => 0,
            };
            (c, depth[best])
        })
        .collect()
}

fn copy_colour(
    img: &Image<'_>,
    f: Frame,
    w: usize,
    h: usize,
    rgb: &mut [u8],
) -> Result<(), String> {
    let rows = img.data.chunks(f.step).take(h);
    if img.data.len() < f.step * h || rgb.len() != w * h * 3 {
        return Err(format!("colour frame {}: size changed since open", f.seq));
    }
    for (src, dst) in rows.zip(rgb.chunks_exact_mut(w * 3)) {
        let src = &src[..w * 3];
        match f.encoding {
            Encoding::Rgb8 => dst.copy_from_slice(src),
            Encoding::Bgr8 => {
                for (s, d) in src.chunks_exact(3).zip(dst.chunks_exact_mut(3)) {
                    d.copy_from_slice(&[s[2], s[1], s[0]]);
                }
            }
            Encoding::Z16 => return Err("a depth encoding on the colour stream".into()),
        }
    }
    Ok(())
}

fn copy_depth(
    img: &Image<'_>,
    f: Frame,
    w: usize,
    h: usize,
    depth: &mut [u8],
) -> Result<(), String> {
    if img.data.len() < f.step * h || depth.len() != w * h * 2 || f.encoding != Encoding::Z16 {
        return Err(format!("depth frame {}: changed since open", f.seq));
    }
    for (src, dst) in img
        .data
        .chunks(f.step)
        .take(h)
        .zip(depth.chunks_exact_mut(w * 2))
    {
        let src = &src[..w * 2];
        if f.big_endian {
            for (s, d) in src.chunks_exact(2).zip(dst.chunks_exact_mut(2)) {
                d.copy_from_slice(&[s[1], s[0]]);
            }
        } else {
            dst.copy_from_slice(src);
        }
    }
    Ok(())
}

/// ROS 1 serialisation: little-endian scalars, `u32`-length-prefixed strings and arrays.
struct Ros1<'a> {
    buf: &'a [u8],
    what: &'static str,
}

impl<'a> Ros1<'a> {
    fn bytes(&mut self, n: usize, field: &str) -> Result<&'a [u8], String> {
        if self.buf.len() < n {
            return Err(format!(
                "{}.{field}: needs {n} bytes, {} left",
                self.what,
                self.buf.len()
            ));
        }
        let (head, rest) = self.buf.split_at(n);
        self.buf = rest;
        Ok(head)
    }

    fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], String> {
        let b = self.bytes(N, field)?;
        let mut a = [0u8; N];
        a.copy_from_slice(b);
        Ok(a)
    }

    fn u8(&mut self, field: &str) -> Result<u8, String> {
        Ok(self.array::<1>(field)?[0])
    }

    fn u32(&mut self, field: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    fn f64(&mut self, field: &str) -> Result<f64, String> {
        Ok(f64::from_le_bytes(self.array(field)?))
    }

    fn blob(&mut self, field: &str) -> Result<&'a [u8], String> {
        let n = self.u32(field)? as usize;
        self.bytes(n, field)
    }

    fn string(&mut self, field: &str) -> Result<&'a str, String> {
        let b = self.blob(field)?;
        std::str::from_utf8(b).map_err(|_| format!("{}.{field}: not UTF-8", self.what))
    }

    /// `std_msgs/Header`: (seq, stamp in nanoseconds, frame_id).
    fn header(&mut self) -> Result<(u32, u64, &'a str), String> {
        let seq = self.u32("header.seq")?;
        let sec = u64::from(self.u32("header.stamp.sec")?);
        let nsec = u64::from(self.u32("header.stamp.nsec")?);
        let frame_id = self.string("header.frame_id")?;
        Ok((seq, sec * 1_000_000_000 + nsec, frame_id))
    }
}

/// A decoded `sensor_msgs/Image` (the pixels borrowed).
#[derive(Debug, Clone, PartialEq)]
struct Image<'a> {
    seq: u32,
    stamp: u64,
    height: u32,
    width: u32,
    encoding: &'a str,
    is_bigendian: bool,
    step: u32,
    data: &'a [u8],
    /// librealsense's extension: a `float32` after the data when `frame_id` is `"1"`.
    depth_units: Option<f32>,
}

fn parse_image(b: &[u8]) -> Result<Image<'_>, String> {
    let mut r = Ros1 {
        buf: b,
        what: "Image",
    };
    let (seq, stamp, frame_id) = r.header()?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let encoding = r.string("encoding")?;
    let is_bigendian = r.u8("is_bigendian")? != 0;
    let step = r.u32("step")?;
    let data = r.blob("data")?;
    let depth_units = if frame_id == "1" && r.buf.len() == 4 {
        Some(f32::from_le_bytes(r.array("depth_units")?))
    } else {
        None
    };
    if !r.buf.is_empty() {
        return Err(format!(
            "Image: {} bytes after the pixels (frame_id {frame_id:?})",
            r.buf.len()
        ));
    }
    Ok(Image {
        seq,
        stamp,
        height,
        width,
        encoding,
        is_bigendian,
        step,
        data,
        depth_units,
    })
}

/// The parts of a `sensor_msgs/CameraInfo` this backend uses.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CameraInfo {
    width: u32,
    height: u32,
    intrinsics: Intrinsics,
}

fn parse_camera_info(b: &[u8]) -> Result<CameraInfo, String> {
    let mut r = Ros1 {
        buf: b,
        what: "CameraInfo",
    };
    r.header()?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let model = r.string("distortion_model")?;
    let n = r.u32("D")? as usize;
    let d = r.bytes(n.saturating_mul(8), "D")?;
    let mut k = [0.0; 9];
    for v in &mut k {
        *v = r.f64("K")?;
    }
    let [fx, _, cx, _, fy, cy, ..] = k;
    let intrinsics = Intrinsics { fx, fy, cx, cy };
    let pinhole = fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0;
    if !(pinhole && cx.is_finite() && cy.is_finite()) {
        return Err(format!("CameraInfo.K: not a pinhole camera: {k:?}"));
    }
    if d.iter().any(|b| *b != 0) {
        // Non-zero coefficients (most RealSense colour streams have none): not modelled.
        tracing::warn!(model, "the recorded distortion is ignored");
    }
    Ok(CameraInfo {
        width,
        height,
        intrinsics,
    })
}

fn parse_f32(b: &[u8]) -> Result<f32, String> {
    <[u8; 4]>::try_from(b)
        .map(f32::from_le_bytes)
        .map_err(|_| format!("Float32: {} bytes, not 4", b.len()))
}

#[cfg(test)]
mod tests;
