//! Recorded frames: the on-disk format `aod run --record DIR` writes, its writer, and the
//! `replay` capture backend that plays a recording back.
//!
//! # Format (schema 1)
//! A directory of frames, each two files named by a zero-padded frame index:
//! - `NNNNNN.json`: the header, [`FrameHeader`] as JSON (schema, index, step, size, pixel
//!   format `rgb8+z16le`, depth scale, intrinsics, the TCP pose `p[x, y, z, rx, ry, rz]` the
//!   frame was taken from, capture time in nanoseconds, and the payload's length);
//! - `NNNNNN.raw`: the payload, exactly the shared-memory frame layout: RGB8 rows
//!   (`3·width` bytes each) then Z16 depth (`2·width` bytes a row, little-endian).
//!
//! Indices start at 0 and have no gaps. The reader checks every header against the first
//! (same geometry) and every payload's length against its header.

use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::{CaptureError, FrameGeometry, FrameSource, Intrinsics};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The on-disk schema version.
pub const SCHEMA: u32 = 1;
/// The pixel format name in headers.
pub const FORMAT: &str = "rgb8+z16le";

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A header is malformed or inconsistent.
    #[error("{path}: {message}")]
    Header {
        /// The header file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The directory holds no frames.
    #[error("{0}: no recorded frames (expected 000000.json and 000000.raw)")]
    Empty(PathBuf),
    /// A frame handed to the writer does not match the recording's geometry.
    #[error("frame {index}: {message}")]
    Frame {
        /// Frame index.
        index: u64,
        /// What is wrong.
        message: String,
    },
}

/// One recorded frame's header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameHeader {
    /// Schema version ([`SCHEMA`]).
    pub schema: u32,
    /// Frame index in the recording.
    pub index: u64,
    /// Loop step the frame was captured at.
    pub step: u64,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Pixel format ([`FORMAT`]).
    pub format: String,
    /// Metres per depth unit.
    pub depth_scale: f64,
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// TCP pose the frame was taken from.
    pub pose: [f64; 6],
    /// Capture time, nanoseconds (monotonic clock of the recorder).
    pub capture_ns: u64,
    /// Payload length, bytes.
    pub payload_bytes: u64,
}

impl FrameHeader {
    /// The frame geometry the header describes.
    pub fn geometry(&self) -> FrameGeometry {
        FrameGeometry {
            width: self.width,
            height: self.height,
            depth_scale: self.depth_scale,
            intrinsics: self.intrinsics,
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn names(dir: &Path, index: u64) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("{index:06}.json")),
        dir.join(format!("{index:06}.raw")),
    )
}

/// Writes frames into a recording directory.
#[derive(Debug)]
pub struct ReplayWriter {
    dir: PathBuf,
    geometry: FrameGeometry,
    next: u64,
}

impl ReplayWriter {
    /// Creates (or reuses, if empty) the directory for frames of one geometry.
    pub fn create(dir: &Path, geometry: FrameGeometry) -> Result<Self, ReplayError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let (first, _) = names(dir, 0);
        if first.exists() {
            return Err(ReplayError::Header {
                path: first,
                message: "the directory already holds a recording".into(),
            });
        }
        Ok(ReplayWriter {
            dir: dir.to_path_buf(),
            geometry,
            next: 0,
        })
    }

    /// Appends one frame: `rgb` and `depth` as in shared memory (depth little-endian).
    pub fn write(
        &mut self,
        step: u64,
        pose: &TcpPose,
        capture_ns: u64,
        rgb: &[u8],
        depth: &[u8],
    ) -> Result<u64, ReplayError> {
        let g = self.geometry;
        let index = self.next;
        if rgb.len() != g.rgb_len() || depth.len() != g.depth_len() {
            return Err(ReplayError::Frame {
                index,
                message: format!(
                    "rgb {} / depth {} bytes, the {}x{} recording needs {} / {}",
                    rgb.len(),
                    depth.len(),
                    g.width,
                    g.height,
                    g.rgb_len(),
                    g.depth_len()
                ),
            });
        }
        let header = FrameHeader {
            schema: SCHEMA,
            index,
            step,
            width: g.width,
            height: g.height,
            format: FORMAT.into(),
            depth_scale: g.depth_scale,
            intrinsics: g.intrinsics,
            pose: pose.0,
            capture_ns,
            payload_bytes: (rgb.len() + depth.len()) as u64,
        };
        let (json, raw) = names(&self.dir, index);
        let mut payload = Vec::with_capacity(rgb.len() + depth.len());
        payload.extend_from_slice(rgb);
        payload.extend_from_slice(depth);
        std::fs::write(&raw, payload).map_err(io(&raw))?;
        let text = serde_json::to_string_pretty(&header).map_err(|e| ReplayError::Header {
            path: json.clone(),
            message: e.to_string(),
        })?;
        // The header last: a frame counts once its header exists.
        std::fs::write(&json, text).map_err(io(&json))?;
        self.next += 1;
        Ok(index)
    }
}

/// Reads a recording's headers and frames.
#[derive(Debug, Clone)]
pub struct ReplayReader {
    dir: PathBuf,
    headers: Vec<FrameHeader>,
}

impl ReplayReader {
    /// Opens a recording and validates every header.
    pub fn open(dir: &Path) -> Result<Self, ReplayError> {
        if !dir.is_dir() {
            return Err(ReplayError::Io {
                path: dir.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such directory"),
            });
        }
        let mut headers: Vec<FrameHeader> = Vec::new();
        loop {
            let (json, raw) = names(dir, headers.len() as u64);
            if !json.exists() {
                break;
            }
            let text = std::fs::read_to_string(&json).map_err(io(&json))?;
            let h: FrameHeader = serde_json::from_str(&text).map_err(|e| ReplayError::Header {
                path: json.clone(),
                message: e.to_string(),
            })?;
            let bad = |message: String| ReplayError::Header {
                path: json.clone(),
                message,
            };
            if h.schema != SCHEMA {
                return Err(bad(format!(
                    "schema {} (this build reads {SCHEMA})",
                    h.schema
                )));
            }
            if h.format != FORMAT {
                return Err(bad(format!("format `{}`, expected `{FORMAT}`", h.format)));
            }
            if h.index != headers.len() as u64 {
                return Err(bad(format!("index {} in file {}", h.index, json.display())));
            }
            if !(1..=8192).contains(&h.width) || !(1..=8192).contains(&h.height) {
                return Err(bad(format!("size {}x{}", h.width, h.height)));
            }
            if !h.pose.iter().all(|v| v.is_finite()) {
                return Err(bad("pose is not finite".into()));
            }
            let g = h.geometry();
            if h.payload_bytes != g.len() as u64 {
                return Err(bad(format!(
                    "payload_bytes {} but a {}x{} frame has {}",
                    h.payload_bytes,
                    h.width,
                    h.height,
                    g.len()
                )));
            }
            if let Some(first) = headers.first()
                && first.geometry() != g
            {
                return Err(bad("geometry differs from frame 0".into()));
            }
            let len = std::fs::metadata(&raw).map_err(io(&raw))?.len();
            if len != h.payload_bytes {
                return Err(ReplayError::Header {
                    path: raw,
                    message: format!("{len} bytes, the header says {}", h.payload_bytes),
                });
            }
            headers.push(h);
        }
        if headers.is_empty() {
            return Err(ReplayError::Empty(dir.to_path_buf()));
        }
        Ok(ReplayReader {
            dir: dir.to_path_buf(),
            headers,
        })
    }

    /// The headers, in order.
    pub fn headers(&self) -> &[FrameHeader] {
        &self.headers
    }

    /// The recording's geometry.
    pub fn geometry(&self) -> FrameGeometry {
        self.headers[0].geometry()
    }

    /// Reads frame `index` into `rgb` and `depth` (the frame layout).
    pub fn read_into(
        &self,
        index: usize,
        rgb: &mut [u8],
        depth: &mut [u8],
    ) -> Result<&FrameHeader, ReplayError> {
        let h = self.headers.get(index).ok_or_else(|| ReplayError::Frame {
            index: index as u64,
            message: format!("the recording has {} frames", self.headers.len()),
        })?;
        let g = h.geometry();
        if rgb.len() != g.rgb_len() || depth.len() != g.depth_len() {
            return Err(ReplayError::Frame {
                index: index as u64,
                message: format!(
                    "buffers of {} / {} bytes, need {} / {}",
                    rgb.len(),
                    depth.len(),
                    g.rgb_len(),
                    g.depth_len()
                ),
            });
        }
        let (_, raw) = names(&self.dir, index as u64);
        let bytes = std::fs::read(&raw).map_err(io(&raw))?;
        if bytes.len() != g.len() {
            return Err(ReplayError::Header {
                path: raw,
                message: format!("{} bytes, the header says {}", bytes.len(), g.len()),
            });
        }
        rgb.copy_from_slice(&bytes[..g.rgb_len()]);
        depth.copy_from_slice(&bytes[g.rgb_len()..]);
        Ok(h)
    }
}

/// The `replay` capture backend: hands out the recorded frames in order, whatever pose is
/// asked for (a differing pose is logged), and fails once the recording is exhausted.
#[derive(Debug, Clone)]
pub struct ReplaySource {
    reader: ReplayReader,
    next: usize,
}

impl ReplaySource {
    /// Opens a recording for playback.
    pub fn open(dir: &Path) -> Result<Self, ReplayError> {
        Ok(ReplaySource {
            reader: ReplayReader::open(dir)?,
            next: 0,
        })
    }
}

impl FrameSource for ReplaySource {
    fn geometry(&self) -> FrameGeometry {
        self.reader.geometry()
    }

    fn fill(
        &mut self,
        pose: &TcpPose,
        step: u64,
        rgb: &mut [u8],
        depth: &mut [u8],
    ) -> Result<(), CaptureError> {
        self.geometry().check_buffers(rgb, depth)?;
        let index = self.next;
        let h = self
            .reader
            .read_into(index, rgb, depth)
            .map_err(|e| CaptureError::Source(format!("replay: {e}")))?;
        let moved = h.pose.iter().zip(pose.0).any(|(a, b)| (a - b).abs() > 1e-6);
        if moved {
            tracing::debug!(index, step, recorded = ?h.pose, asked = ?pose.0, "replay ignores the pose asked for");
        }
        self.next += 1;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn geometry() -> FrameGeometry {
        FrameGeometry::new(32, 24, 69.0).unwrap()
    }

    fn record(dir: &Path, frames: u64) {
        let g = geometry();
        let mut w = ReplayWriter::create(dir, g).unwrap();
        for i in 0..frames {
            let rgb = vec![i as u8; g.rgb_len()];
            let depth = vec![(i + 100) as u8; g.depth_len()];
            let pose = TcpPose([0.1 * i as f64, 0.0, 0.3, 0.0, 3.1, 0.0]);
            assert_eq!(w.write(i * 2, &pose, 1000 + i, &rgb, &depth).unwrap(), i);
        }
    }

    #[test]
    fn round_trip_and_playback() {
        let dir = tempfile::tempdir().unwrap();
        record(dir.path(), 3);
        let r = ReplayReader::open(dir.path()).unwrap();
        assert_eq!(r.headers().len(), 3);
        assert_eq!(r.headers()[2].step, 4);
        assert_eq!(r.geometry(), geometry());
        let mut src = ReplaySource::open(dir.path()).unwrap();
        let g = src.geometry();
        let (mut rgb, mut depth) = (vec![0; g.rgb_len()], vec![0; g.depth_len()]);
        for i in 0..3u8 {
            src.fill(&TcpPose([0.0; 6]), u64::from(i), &mut rgb, &mut depth)
                .unwrap();
            assert!(rgb.iter().all(|v| *v == i) && depth.iter().all(|v| *v == i + 100));
        }
        let e = src
            .fill(&TcpPose([0.0; 6]), 3, &mut rgb, &mut depth)
            .unwrap_err();
        assert!(e.to_string().contains("3 frames"), "{e}");
        // A second recording into the same directory is refused.
        assert!(ReplayWriter::create(dir.path(), geometry()).is_err());
    }

    #[test]
    fn bad_recordings_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let e = ReplayReader::open(dir.path()).unwrap_err();
        assert!(matches!(e, ReplayError::Empty(_)), "{e}");
        record(dir.path(), 2);
        // A truncated payload.
        let raw = dir.path().join("000001.raw");
        std::fs::write(&raw, [0u8; 10]).unwrap();
        let e = ReplayReader::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("000001.raw") && e.contains("10 bytes"), "{e}");
        // An unknown field in a header.
        let json = dir.path().join("000000.json");
        let text = std::fs::read_to_string(&json).unwrap();
        std::fs::write(&json, text.replacen('{', "{\"bogus\": 1,", 1)).unwrap();
        let e = ReplayReader::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("000000.json") && e.contains("bogus"), "{e}");
        // A frame of the wrong size for the writer.
        let d2 = tempfile::tempdir().unwrap();
        let mut w = ReplayWriter::create(d2.path(), geometry()).unwrap();
        let e = w
            .write(0, &TcpPose([0.0; 6]), 0, &[0; 5], &[0; 5])
            .unwrap_err();
        assert!(e.to_string().contains("32x24"), "{e}");
    }
}
