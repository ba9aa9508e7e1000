//! The `rosbag2` capture backend: ROS 2 bags, in either of rosbag2's storage formats — SQLite
//! (`.db3`: tables `topics` and `messages`, CDR payloads; what `ros2 bag record` wrote before
//! Iron and what librealsense ≥ 2.58's recorder writes) and MCAP's ROS 2 profile (`.mcap`,
//! channels with `cdr` message encoding and `ros2msg` schemas) — or a rosbag2 directory holding
//! such files.
//!
//! # What is read
//! - colour: `sensor_msgs/msg/Image` (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`) or
//!   `sensor_msgs/msg/CompressedImage` (`jpeg`/`png`, and image_transport's
//!   `ENC; jpeg|png compressed bgr8|rgb8` formats), written into the frame as RGB8 rows. A
//!   compressed image is a standard PNG or JPEG whatever the format string says: `compressed
//!   bgr8` names the channel order of the picture OpenCV encoded from, and `cv::imencode`
//!   writes a BGR picture as an ordinary (RGB) file; librealsense 2.59 writes its colour
//!   frames so too (checked: `rgb8; png compressed bgr8` and `bgr8; png compressed bgr8`
//!   frames decode to the recorded RGB values);
//! - depth: `Image` `16UC1`/`mono16` (either endianness) or `32FC1` (metres), or a
//!   `CompressedImage` in image_transport's `compressedDepth` format (`16UC1; compressedDepth
//!   png`: a 12-byte header, then a 16-bit PNG), written as little-endian Z16;
//! - intrinsics: the colour stream's `sensor_msgs/msg/CameraInfo` (`K`);
//! - depth units: `[capture.rosbag2] depth_units`, else librealsense's
//!   `…/option/Depth_Units/value` (`std_msgs/msg/String`), else 1 mm (REP 118's `16UC1`).
//!
//! Topics are found by their types and names (the image topic whose name says colour and the
//! one whose name says depth, the `CameraInfo` nearest the colour topic by name), as
//! realsense2_camera and librealsense's recorder name them; `[capture.rosbag2]` `color`,
//! `depth` and `camera_info` name them otherwise.
//!
//! # Playback
//! One frame per step, as the `bag` backend: the colour frames in recorded order, each with the
//! depth frame nearest by header stamp (the earlier on a tie); the pose asked for is ignored;
//! after the last frame capture fails naming the file. Every message is decoded when the bag is
//! opened: a bag with a missing topic, a corrupt file or a message that does not decode is
//! refused before the run, naming the file, the topic and the message's index.
//!
//! ```
//! use aod_drivers::rosbag2::{Rosbag2Config, Rosbag2Frames};
//! let e = Rosbag2Frames::open(std::path::Path::new("no-such.db3"), &Rosbag2Config::default(), 640, 480)
//!     .unwrap_err();
//! assert!(e.to_string().contains("no-such.db3"), "{e}");
//! ```

use aod_stages::pose::TcpPose;
use aod_stages::ros2::msg::{CameraInfo, CompressedImage, Image, decode_string};
use aod_stages::stage::capture::{CaptureError, FrameBuf, FrameGeometry, FrameSource, Intrinsics};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `[capture.rosbag2]`: which topics to play, when the names do not say it, and the depth
/// unit when the bag does not.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rosbag2Config {
    /// The colour image topic.
    #[serde(default)]
    pub color: Option<String>,
    /// The depth image topic (aligned to colour: the frame holds both at one size).
    #[serde(default)]
    pub depth: Option<String>,
    /// The colour stream's `CameraInfo` topic.
    #[serde(default)]
    pub camera_info: Option<String>,
    /// Metres per depth count of a 16-bit depth image.
    #[serde(default)]
    pub depth_units: Option<f64>,
}

impl Rosbag2Config {
    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        match self.depth_units {
            Some(u) if !(u.is_finite() && u > 0.0 && u <= 1.0) => Err(format!(
                "capture.rosbag2.depth_units: must be within (0, 1] metres, got {u}"
            )),
            _ => Ok(()),
        }
    }
}

/// Why a bag could not be opened or a frame not be read.
#[derive(Debug, thiserror::Error)]
pub enum Rosbag2Error {
    /// The file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The bag.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not a rosbag2 file, or its storage (SQLite, MCAP) is corrupt.
    #[error("{}: not a readable ROS 2 bag: {message}", path.display())]
    Storage {
        /// The bag.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A message that does not decode (truncated CDR, a size that disagrees with its step, an
    /// unknown encoding, a compressed image that does not decompress).
    #[error("{}: topic {topic}, message {index}: {message}", path.display())]
    Message {
        /// The bag.
        path: PathBuf,
        /// Its topic.
        topic: String,
        /// Its index in the topic, from 0.
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// A readable bag this backend cannot play: a topic missing, frames of different sizes.
    #[error("{}: {message}", path.display())]
    Unsupported {
        /// The bag.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// A topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    /// Its name.
    pub name: String,
    /// Its message type (`sensor_msgs/msg/Image`).
    pub kind: String,
    /// Its serialisation (`cdr`).
    pub format: String,
}

/// One message of a bag.
#[derive(Debug, Clone)]
pub struct Message {
    /// Its topic's name.
    pub topic: String,
    /// When it was recorded, nanoseconds.
    pub time_ns: u64,
    /// Its CDR payload.
    pub data: Vec<u8>,
}

/// A ROS 2 bag read into memory: its topics and messages (in recorded order).
#[derive(Debug)]
pub struct Bag {
    /// Where it was read from.
    pub path: PathBuf,
    /// Its topics.
    pub topics: Vec<Topic>,
    /// Its messages, in recorded order.
    pub messages: Vec<Message>,
}

impl Bag {
    /// Reads a `.db3`, an `.mcap`, or a rosbag2 directory (every storage file in it, in name
    /// order).
    pub fn open(path: &Path) -> Result<Self, Rosbag2Error> {
        let io = |source| Rosbag2Error::Io {
            path: path.to_path_buf(),
            source,
        };
        let files = if path.is_dir() {
            let mut f: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(io)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "db3" || x == "mcap"))
                .collect();
            f.sort();
            if f.is_empty() {
                return Err(Rosbag2Error::Storage {
                    path: path.to_path_buf(),
                    message: "a directory without a .db3 or .mcap file".into(),
                });
            }
            f
        } else {
            vec![path.to_path_buf()]
        };
        let mut bag = Bag {
            path: path.to_path_buf(),
            topics: Vec::new(),
            messages: Vec::new(),
        };
        for f in files {
            let mut head = [0u8; 16];
            let n = {
                use std::io::Read;
                let mut file = std::fs::File::open(&f).map_err(|source| Rosbag2Error::Io {
                    path: f.clone(),
                    source,
                })?;
                file.read(&mut head).map_err(|source| Rosbag2Error::Io {
                    path: f.clone(),
                    source,
                })?
            };
            let (topics, messages) = if head[..n].starts_with(b"SQLite format 3\0") {
                read_sqlite(&f)?
            } else if head[..n].starts_with(::mcap::MAGIC) {
                read_mcap(&f)?
            } else {
                return Err(Rosbag2Error::Storage {
                    path: f,
                    message: "neither SQLite (.db3) nor MCAP".into(),
                });
            };
            for t in topics {
                if !bag.topics.iter().any(|x| x.name == t.name) {
                    bag.topics.push(t);
                }
            }
            bag.messages.extend(messages);
        }
        bag.messages.sort_by_key(|m| m.time_ns);
        Ok(bag)
    }

    /// The messages of `topic`, in recorded order.
    pub fn of<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a Message> + 'a {
        self.messages.iter().filter(move |m| m.topic == topic)
    }

    fn topic(&self, name: &str) -> Option<&Topic> {
        self.topics.iter().find(|t| t.name == name)
    }
}

fn read_sqlite(path: &Path) -> Result<(Vec<Topic>, Vec<Message>), Rosbag2Error> {
    use rusqlite::{Connection, OpenFlags};
    let storage = |e: rusqlite::Error| Rosbag2Error::Storage {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let db =
        Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY).map_err(storage)?;
    let mut q = db
        .prepare("SELECT id, name, type, serialization_format FROM topics")
        .map_err(storage)?;
    let rows = q
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                Topic {
                    name: r.get(1)?,
                    kind: r.get(2)?,
                    format: r.get(3)?,
                },
            ))
        })
        .map_err(storage)?;
    let mut by_id = std::collections::BTreeMap::new();
    for row in rows {
        let (id, t) = row.map_err(storage)?;
        by_id.insert(id, t);
    }
    let mut q = db
        .prepare("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id")
        .map_err(storage)?;
    let rows = q
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, Vec<u8>>(2)?,
            ))
        })
        .map_err(storage)?;
    let mut messages = Vec::new();
    for row in rows {
        let (id, t, data) = row.map_err(storage)?;
        let topic = by_id.get(&id).ok_or_else(|| Rosbag2Error::Storage {
            path: path.to_path_buf(),
            message: format!("a message of topic id {id}, which the topics table lacks"),
        })?;
        messages.push(Message {
            topic: topic.name.clone(),
            time_ns: u64::try_from(t).unwrap_or(0),
            data,
        });
    }
    Ok((by_id.into_values().collect(), messages))
}

fn read_mcap(path: &Path) -> Result<(Vec<Topic>, Vec<Message>), Rosbag2Error> {
    let bytes = std::fs::read(path).map_err(|source| Rosbag2Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let storage = |e: ::mcap::McapError| Rosbag2Error::Storage {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut topics: Vec<Topic> = Vec::new();
    let mut messages = Vec::new();
    for m in ::mcap::MessageStream::new(&bytes).map_err(storage)? {
        let m = m.map_err(storage)?;
        let c = &m.channel;
        if !topics.iter().any(|t| t.name == c.topic) {
            topics.push(Topic {
                name: c.topic.clone(),
                kind: c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                format: c.message_encoding.clone(),
            });
        }
        messages.push(Message {
            topic: c.topic.clone(),
            time_ns: m.log_time,
            data: m.data.into_owned(),
        });
    }
    Ok((topics, messages))
}

pub(crate) const IMAGE: &str = "sensor_msgs/msg/Image";
pub(crate) const COMPRESSED: &str = "sensor_msgs/msg/CompressedImage";
const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
const STRING: &str = "std_msgs/msg/String";

/// A decoded frame: RGB8 rows (no padding) or Z16 values, with the header's stamp.
#[derive(Debug, Clone)]
pub(crate) struct Decoded<T> {
    pub(crate) stamp_ns: u64,
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) pixels: Vec<T>,
}

/// Decodes one colour message into RGB8 rows.
pub(crate) fn colour(kind: &str, data: &[u8]) -> Result<Decoded<u8>, String> {
    if kind == IMAGE {
        let img = Image::decode(data).map_err(|e| e.to_string())?;
        let (w, h) = (img.width as usize, img.height as usize);
        let bpp = match img.encoding.as_str() {
            "rgb8" | "bgr8" => 3,
            "rgba8" | "bgra8" => 4,
            "mono8" => 1,
            e => {
                return Err(format!(
                    "colour encoding `{e}` is not rgb8, bgr8, rgba8, bgra8 or mono8"
                ));
            }
        };
        let row = rows_of(&img, bpp)?;
        let mut px = Vec::with_capacity(w * h * 3);
        for r in row {
            for p in r[..w * bpp].chunks_exact(bpp) {
                match img.encoding.as_str() {
                    "rgb8" | "rgba8" => px.extend_from_slice(&p[..3]),
                    "bgr8" | "bgra8" => px.extend([p[2], p[1], p[0]]),
                    _ => px.extend([p[0]; 3]),
                }
            }
        }
        return Ok(Decoded {
            stamp_ns: img.header.stamp.ns(),
            width: img.width,
            height: img.height,
            pixels: px,
        });
    }
    let c = CompressedImage::decode(data).map_err(|e| e.to_string())?;
    // image_transport: `ENC; jpeg compressed bgr8`; older writers: `jpeg`, `png`.
    let f = c.format.to_ascii_lowercase();
    let kind = if f.contains("png") {
        image::ImageFormat::Png
    } else if f.contains("jpeg") || f.contains("jpg") {
        image::ImageFormat::Jpeg
    } else {
        return Err(format!(
            "compressed colour format `{}` is not jpeg or png",
            c.format
        ));
    };
    let img = image::load_from_memory_with_format(&c.data, kind)
        .map_err(|e| format!("{} `{}` does not decode: {e}", format_name(kind), c.format))?
        .to_rgb8();
    let (w, h) = img.dimensions();
    let px = img.into_raw();
    Ok(Decoded {
        stamp_ns: c.header.stamp.ns(),
        width: w,
        height: h,
        pixels: px,
    })
}

fn format_name(f: image::ImageFormat) -> &'static str {
    match f {
        image::ImageFormat::Png => "PNG",
        _ => "JPEG",
    }
}

/// The rows of a raw image, its size checked against its step and data.
fn rows_of(img: &Image, bpp: usize) -> Result<std::slice::ChunksExact<'_, u8>, String> {
    let (w, h, step) = (img.width as usize, img.height as usize, img.step as usize);
    if w == 0 || h == 0 {
        return Err(format!("an empty {w}x{h} image"));
    }
    if step < w * bpp || img.data.len() < step * h {
        return Err(format!(
            "a {w}x{h} {} image with step {step} and {} bytes of data: its size disagrees \
             with its step",
            img.encoding,
            img.data.len()
        ));
    }
    Ok(img.data[..step * h].chunks_exact(step))
}

/// Decodes one depth message into depth counts of `units` metres.
pub(crate) fn depth(kind: &str, data: &[u8], units: f64) -> Result<Decoded<u16>, String> {
    if kind == IMAGE {
        let img = Image::decode(data).map_err(|e| e.to_string())?;
        let w = img.width as usize;
        let mut px = Vec::with_capacity(w * img.height as usize);
        match img.encoding.as_str() {
            "16UC1" | "mono16" => {
                for r in rows_of(&img, 2)? {
                    px.extend(r[..w * 2].chunks_exact(2).map(|b| {
                        if img.is_bigendian != 0 {
                            u16::from_be_bytes([b[0], b[1]])
                        } else {
                            u16::from_le_bytes([b[0], b[1]])
                        }
                    }));
                }
            }
            "32FC1" => {
                for r in rows_of(&img, 4)? {
                    px.extend(r[..w * 4].chunks_exact(4).map(|b| {
                        let a = [b[0], b[1], b[2], b[3]];
                        let m = if img.is_bigendian != 0 {
                            f32::from_be_bytes(a)
                        } else {
                            f32::from_le_bytes(a)
                        };
                        // NaN and ±inf (no return) become 0, as on a RealSense.
                        if m.is_finite() && m > 0.0 {
                            (f64::from(m) / units).round().min(f64::from(u16::MAX)) as u16
                        } else {
                            0
                        }
                    }));
                }
            }
            e => {
                return Err(format!(
                    "depth encoding `{e}` is not 16UC1, mono16 or 32FC1"
                ));
            }
        }
        return Ok(Decoded {
            stamp_ns: img.header.stamp.ns(),
            width: img.width,
            height: img.height,
            pixels: px,
        });
    }
    let c = CompressedImage::decode(data).map_err(|e| e.to_string())?;
    let f = c.format.to_ascii_lowercase();
    if !f.contains("compresseddepth") {
        return Err(format!(
            "compressed depth format `{}` is not image_transport's compressedDepth",
            c.format
        ));
    }
    if f.contains("rvl") || !(f.starts_with("16uc1") || f.starts_with("mono16")) {
        return Err(format!(
            "compressedDepth `{}`: only 16UC1 (mono16) depth compressed as PNG is read",
            c.format
        ));
    }
    // compressed_depth_image_transport's ConfigHeader: the format (int32) and two float32
    // depth parameters (used by the 32FC1 quantisation only), then the PNG.
    let png = c
        .data
        .get(12..)
        .ok_or_else(|| format!("compressedDepth: {} bytes, no 12-byte header", c.data.len()))?;
    let dec = png::Decoder::new(std::io::Cursor::new(png));
    let mut reader = dec
        .read_info()
        .map_err(|e| format!("compressedDepth PNG does not decode: {e}"))?;
    let info = reader.info();
    let (w, h) = (info.width, info.height);
    if info.bit_depth != png::BitDepth::Sixteen || info.color_type != png::ColorType::Grayscale {
        return Err(format!(
            "compressedDepth PNG is {:?} {:?}, not 16-bit greyscale",
            info.bit_depth, info.color_type
        ));
    }
    let mut buf = vec![0; reader.output_buffer_size()];
    let out = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("compressedDepth PNG does not decode: {e}"))?;
    // PNG keeps 16-bit samples big endian.
    let px = buf[..out.buffer_size()]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    Ok(Decoded {
        stamp_ns: c.header.stamp.ns(),
        width: w,
        height: h,
        pixels: px,
    })
}

/// The `rosbag2` frame source (see the module docs).
#[derive(Debug)]
pub struct Rosbag2Frames {
    path: PathBuf,
    geometry: FrameGeometry,
    frames: Vec<(Vec<u8>, Vec<u16>)>,
    next: usize,
    topics: (String, String),
}

/// The name of the topic of `kinds` for `role`, configured or found by `says` in its name.
fn pick<'a>(
    bag: &'a Bag,
    configured: &'a Option<String>,
    kinds: &[&str],
    says: &dyn Fn(&str) -> bool,
    role: &str,
) -> Result<&'a Topic, Rosbag2Error> {
    let unsupported = |message: String| Rosbag2Error::Unsupported {
        path: bag.path.clone(),
        message,
    };
    let listed = || {
        bag.topics
            .iter()
            .map(|t| format!("{} ({})", t.name, t.kind))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let t = match configured {
        Some(name) => bag
            .topic(name)
            .ok_or_else(|| unsupported(format!("no {role} topic {name} (topics: {})", listed())))?,
        None => bag
            .topics
            .iter()
            .filter(|t| kinds.contains(&t.kind.as_str()) && says(&t.name.to_ascii_lowercase()))
            .min_by_key(|t| t.name.len())
            .ok_or_else(|| {
                unsupported(format!(
                    "no {role} topic of type {} (topics: {}; `[capture.rosbag2] {role}` names one)",
                    kinds.join(" or "),
                    listed()
                ))
            })?,
    };
    if !kinds.contains(&t.kind.as_str()) {
        return Err(unsupported(format!(
            "{role} topic {} is a {}, not a {}",
            t.name,
            t.kind,
            kinds.join(" or ")
        )));
    }
    if !t.format.eq_ignore_ascii_case("cdr") {
        return Err(unsupported(format!(
            "topic {} is serialised as `{}`, not CDR",
            t.name, t.format
        )));
    }
    Ok(t)
}

fn common_prefix(a: &str, b: &str) -> usize {
    a.bytes().zip(b.bytes()).take_while(|(x, y)| x == y).count()
}

impl Rosbag2Frames {
    /// Opens a bag and decodes every frame, checked against `[capture]`'s `width` × `height`.
    pub fn open(
        path: &Path,
        config: &Rosbag2Config,
        width: u32,
        height: u32,
    ) -> Result<Self, Rosbag2Error> {
        let bag = Bag::open(path)?;
        let images = [IMAGE, COMPRESSED];
        let colour_t = pick(
            &bag,
            &config.color,
            &images,
            &|n| {
                (n.contains("color") || n.contains("colour") || n.contains("rgb"))
                    && !n.contains("depth")
            },
            "color",
        )?
        .clone();
        let depth_t = pick(
            &bag,
            &config.depth,
            &images,
            &|n| n.contains("depth"),
            "depth",
        )?
        .clone();
        let info_t = match &config.camera_info {
            Some(_) => pick(
                &bag,
                &config.camera_info,
                &[CAMERA_INFO],
                &|_| true,
                "camera_info",
            )?,
            None => bag
                .topics
                .iter()
                .filter(|t| t.kind == CAMERA_INFO)
                .max_by_key(|t| common_prefix(&t.name, &colour_t.name))
                .ok_or_else(|| Rosbag2Error::Unsupported {
                    path: bag.path.clone(),
                    message: format!(
                        "no {CAMERA_INFO} topic for {} (`[capture.rosbag2] camera_info` names one)",
                        colour_t.name
                    ),
                })?,
        }
        .clone();
        let msg_err = |topic: &str, index: usize, message: String| Rosbag2Error::Message {
            path: bag.path.clone(),
            topic: topic.to_string(),
            index,
            message,
        };
        let units = match config.depth_units {
            Some(u) => u,
            None => match bag
                .topics
                .iter()
                .find(|t| t.kind == STRING && t.name.ends_with("Depth_Units/value"))
            {
                Some(t) => {
                    let m = bag.of(&t.name).next().ok_or_else(|| {
                        msg_err(
                            &t.name,
                            0,
                            "no message: the depth unit is not recorded".into(),
                        )
                    })?;
                    let s =
                        decode_string(&m.data).map_err(|e| msg_err(&t.name, 0, e.to_string()))?;
                    s.trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|u| u.is_finite() && *u > 0.0 && *u <= 1.0)
                        .ok_or_else(|| {
                            msg_err(
                                &t.name,
                                0,
                                format!("depth unit {s:?} is not a number of metres"),
                            )
                        })?
                }
                None => 0.001,
            },
        };
        let info = bag
            .of(&info_t.name)
            .next()
            .ok_or_else(|| msg_err(&info_t.name, 0, "no message".into()))?;
        let info =
            CameraInfo::decode(&info.data).map_err(|e| msg_err(&info_t.name, 0, e.to_string()))?;
        let k = info.k;
        if !(k.iter().all(|v| v.is_finite()) && k[0] > 0.0 && k[4] > 0.0) {
            return Err(msg_err(
                &info_t.name,
                0,
                format!("K {k:?} has no positive focal length"),
            ));
        }
        let colours: Vec<Decoded<u8>> = bag
            .of(&colour_t.name)
            .enumerate()
            .map(|(i, m)| {
                colour(&colour_t.kind, &m.data).map_err(|e| msg_err(&colour_t.name, i, e))
            })
            .collect::<Result<_, _>>()?;
        let depths: Vec<Decoded<u16>> = bag
            .of(&depth_t.name)
            .enumerate()
            .map(|(i, m)| {
                depth(&depth_t.kind, &m.data, units).map_err(|e| msg_err(&depth_t.name, i, e))
            })
            .collect::<Result<_, _>>()?;
        if colours.is_empty() || depths.is_empty() {
            return Err(Rosbag2Error::Unsupported {
                path: bag.path.clone(),
                message: format!(
                    "{} colour frames on {} and {} depth frames on {}: nothing to play",
                    colours.len(),
                    colour_t.name,
                    depths.len(),
                    depth_t.name
                ),
            });
        }
        let mut frames = Vec::with_capacity(colours.len());
        for (i, c) in colours.into_iter().enumerate() {
            // The depth frame nearest by stamp, the earlier on a tie.
            let d = depths
                .iter()
                .min_by_key(|d| (d.stamp_ns.abs_diff(c.stamp_ns), d.stamp_ns))
                .ok_or_else(|| msg_err(&depth_t.name, 0, "no message".into()))?;
            for (what, topic, w, h) in [
                ("colour", &colour_t.name, c.width, c.height),
                ("depth", &depth_t.name, d.width, d.height),
            ] {
                if (w, h) != (width, height) {
                    return Err(msg_err(
                        topic,
                        i,
                        format!("a {w}x{h} {what} frame, [capture] says {width}x{height}"),
                    ));
                }
            }
            frames.push((c.pixels, d.pixels.clone()));
        }
        Ok(Rosbag2Frames {
            path: bag.path.clone(),
            geometry: FrameGeometry {
                width,
                height,
                depth_scale: units,
                intrinsics: Intrinsics {
                    fx: k[0],
                    fy: k[4],
                    cx: k[2],
                    cy: k[5],
                },
            },
            frames,
            next: 0,
            topics: (colour_t.name, depth_t.name),
        })
    }

    /// Frames in the bag (colour frames, each with its nearest depth frame).
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the bag holds no frame (never: `open` refuses such a bag).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The colour and depth topics played.
    pub fn topics(&self) -> (&str, &str) {
        (&self.topics.0, &self.topics.1)
    }
}

impl FrameSource for Rosbag2Frames {
    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    fn draw(
        &mut self,
        _pose: &TcpPose,
        _step: u64,
        frame: FrameBuf<'_>,
    ) -> Result<(), CaptureError> {
        let Some((c, d)) = self.frames.get(self.next) else {
            return Err(CaptureError::Source(format!(
                "{}: the recording ends after {} frames (a bag does not loop)",
                self.path.display(),
                self.frames.len()
            )));
        };
        frame.put(c, d)?;
        self.next += 1;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_stages::ros2::msg::Header;

    fn image(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Vec<u8> {
        Image {
            header: Header::default(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data,
        }
        .encode()
    }

    #[test]
    fn bgr8_rows_with_padding_become_rgb8() {
        let d = colour(IMAGE, &image("bgr8", 1, 2, 4, vec![1, 2, 3, 0, 4, 5, 6, 0])).unwrap();
        assert_eq!(d.pixels, [3, 2, 1, 6, 5, 4]);
    }

    #[test]
    fn mono8_is_replicated_into_three_channels() {
        let d = colour(IMAGE, &image("mono8", 2, 1, 2, vec![7, 9])).unwrap();
        assert_eq!(d.pixels, [7, 7, 7, 9, 9, 9]);
    }

    #[test]
    fn float_depth_in_metres_becomes_counts_and_no_return_zero() {
        let mut data = Vec::new();
        for m in [0.5f32, f32::NAN, -1.0, 0.25] {
            data.extend(m.to_le_bytes());
        }
        let d = depth(IMAGE, &image("32FC1", 4, 1, 16, data), 0.001).unwrap();
        assert_eq!(d.pixels, [500, 0, 0, 250]);
    }

    #[test]
    fn big_endian_16_bit_depth_is_read() {
        let mut img = Image::decode(&image("16UC1", 1, 1, 2, vec![0x01, 0x02])).unwrap();
        img.is_bigendian = 1;
        assert_eq!(depth(IMAGE, &img.encode(), 0.001).unwrap().pixels, [0x0102]);
    }

    #[test]
    fn compressed_depth_without_its_header_is_refused() {
        let c = CompressedImage {
            header: Header::default(),
            format: "16UC1; compressedDepth png".into(),
            data: vec![0; 5],
        };
        let e = depth(COMPRESSED, &c.encode(), 0.001).unwrap_err();
        assert!(e.contains("12-byte header"), "{e}");
    }

    #[test]
    fn rvl_compressed_depth_is_refused_by_name() {
        let c = CompressedImage {
            header: Header::default(),
            format: "16UC1; compressedDepth rvl".into(),
            data: vec![0; 20],
        };
        let e = depth(COMPRESSED, &c.encode(), 0.001).unwrap_err();
        assert!(e.contains("rvl"), "{e}");
    }

    #[test]
    fn a_png_that_does_not_decode_is_refused() {
        let c = CompressedImage {
            header: Header::default(),
            format: "png".into(),
            data: b"\x89PNG not really".to_vec(),
        };
        let e = colour(COMPRESSED, &c.encode()).unwrap_err();
        assert!(e.contains("does not decode"), "{e}");
    }

    #[test]
    fn depth_units_out_of_range_are_refused_naming_the_field() {
        let c = Rosbag2Config {
            depth_units: Some(0.0),
            ..Default::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .contains("capture.rosbag2.depth_units")
        );
    }
}
