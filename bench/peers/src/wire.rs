//! What travels and what is handed over, the same for every peer: the frame (AOD's
//! [`FrameHeader`] then RGB8 then Z16, the bytes the zero-copy transport carries), the
//! node spec the bench hands each node process on its command line, and the consumer's
//! results file.

use crate::{PeerError, Role};
use aod_pipeline::msg::{FrameHeader, Header, StageId, now_ns};
use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::{FrameGeometry, FrameSource, SyntheticPattern};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Bytes of the header in front of the pixels.
pub const HEADER_LEN: usize = std::mem::size_of::<FrameHeader>();

/// The horizontal field of view of the synthetic frames (that of `config/bench.toml`'s
/// camera; only the header's intrinsics depend on it).
const HFOV_DEG: f64 = 69.0;

/// What a node process is asked to do (`aod bench --peer-node SPEC`).
#[derive(Debug, Clone, PartialEq)]
pub struct NodeSpec {
    /// Which node.
    pub role: Role,
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Frames a second (`None`: the next frame as soon as the last one was taken).
    pub rate_hz: Option<f64>,
    /// Frames sent, warm-up included.
    pub frames: u64,
    /// Frames before the measured ones.
    pub warmup: u64,
    /// SCHED_FIFO priority of the node (0: normal).
    pub rt_priority: u8,
    /// CPUs the node is pinned to (empty: not pinned).
    pub cpus: Vec<usize>,
    /// The loopback TCP port the Zenoh consumer listens on (0 for dora).
    pub port: u16,
    /// Where the consumer writes its results.
    pub out: PathBuf,
    /// How long a node waits for the other before it gives up.
    pub watchdog: Duration,
}

impl NodeSpec {
    /// The spec as one word (no spaces: dora splits a node's `args` on them).
    pub fn encode(&self) -> String {
        let cpus: Vec<String> = self.cpus.iter().map(usize::to_string).collect();
        format!(
            "role={};w={};h={};hz={};n={};warm={};prio={};cpus={};port={};wd_ms={};out={}",
            self.role.name(),
            self.width,
            self.height,
            self.rate_hz.map_or("max".into(), |h| h.to_string()),
            self.frames,
            self.warmup,
            self.rt_priority,
            cpus.join(","),
            self.port,
            self.watchdog.as_millis(),
            self.out.display()
        )
    }

    /// Parses [`NodeSpec::encode`]'s output.
    pub fn parse(s: &str) -> Result<NodeSpec, PeerError> {
        let bad = |what: &str| PeerError::Spec(format!("{what} in {s:?}"));
        let mut get = std::collections::BTreeMap::new();
        for kv in s.split(';') {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| bad("a field without `=`"))?;
            get.insert(k, v);
        }
        let field = |k: &str| get.get(k).copied().ok_or_else(|| bad(&format!("no `{k}`")));
        let num = |k: &str| -> Result<u64, PeerError> {
            field(k)?
                .parse::<u64>()
                .map_err(|_| bad(&format!("`{k}` is not a number")))
        };
        let role = Role::from_name(field("role")?).ok_or_else(|| bad("an unknown role"))?;
        let rate_hz = match field("hz")? {
            "max" => None,
            v => Some(
                v.parse::<f64>()
                    .ok()
                    .filter(|h| h.is_finite() && *h > 0.0)
                    .ok_or_else(|| bad("`hz` is not a rate"))?,
            ),
        };
        let cpus = match field("cpus")? {
            "" => Vec::new(),
            v => v
                .split(',')
                .map(|c| c.parse::<usize>().map_err(|_| bad("`cpus` is not a list")))
                .collect::<Result<_, _>>()?,
        };
        let small = |k: &str, max: u64| -> Result<u64, PeerError> {
            num(k).and_then(|v| {
                (v <= max)
                    .then_some(v)
                    .ok_or_else(|| bad(&format!("`{k}` too large")))
            })
        };
        Ok(NodeSpec {
            role,
            width: small("w", 8192)? as u32,
            height: small("h", 8192)? as u32,
            rate_hz,
            frames: num("n")?,
            warmup: num("warm")?,
            rt_priority: small("prio", 99)? as u8,
            cpus,
            port: small("port", u64::from(u16::MAX))? as u16,
            watchdog: Duration::from_millis(num("wd_ms")?),
            out: PathBuf::from(field("out")?),
        })
    }

    /// The frames' geometry.
    pub fn geometry(&self) -> Result<FrameGeometry, PeerError> {
        FrameGeometry::new(self.width, self.height, HFOV_DEG)
            .ok_or_else(|| PeerError::Spec(format!("no frame of {}x{}", self.width, self.height)))
    }

    /// Bytes of one message: the header and the frame.
    pub fn message_len(&self) -> Result<usize, PeerError> {
        Ok(HEADER_LEN + self.geometry()?.len())
    }
}

/// The producer's side: the synthetic camera of the AOD bench, written into the
/// transport's buffer, then the header with the send stamp.
pub struct FrameWriter {
    source: SyntheticPattern,
    geometry: FrameGeometry,
    seq: u64,
}

impl FrameWriter {
    /// A writer of frames of this geometry.
    pub fn new(geometry: FrameGeometry) -> Self {
        FrameWriter {
            source: SyntheticPattern::new(geometry),
            geometry,
            seq: 0,
        }
    }

    /// Writes frame `step` into `buf` (the message, [`NodeSpec::message_len`] bytes): the
    /// pixels as the camera's readout (capture started before, as AOD's capture stage
    /// stamps it), then the header, whose capture stage send stamp is taken last, right
    /// before the caller hands the buffer to its transport.
    pub fn write(&mut self, step: u64, buf: &mut [u8]) -> Result<u64, PeerError> {
        if buf.len() != HEADER_LEN + self.geometry.len() {
            return Err(PeerError::Frame(format!(
                "a buffer of {} bytes for a message of {}",
                buf.len(),
                HEADER_LEN + self.geometry.len()
            )));
        }
        self.seq += 1;
        let started = now_ns();
        let (head, pixels) = buf.split_at_mut(HEADER_LEN);
        let (rgb, depth) = pixels.split_at_mut(self.geometry.rgb_len());
        let pose = TcpPose([0.4, 0.0, 0.5, 0.0, 0.0, 0.0]);
        self.source
            .fill(&pose, step, rgb, depth)
            .map_err(|e| PeerError::Frame(e.to_string()))?;
        let mut h = FrameHeader::rgb8_z16(
            Header::next(None, StageId::Capture, self.seq, step),
            &self.geometry,
            pose.0,
        );
        h.header.capture_ns = started;
        h.header.stamp_mut(StageId::Capture).recv_ns = started;
        h.header.stamp_mut(StageId::Capture).sent_ns = now_ns();
        head.copy_from_slice(bytemuck::bytes_of(&h));
        Ok(self.seq)
    }
}

/// The consumer's side: the frames received, and the hops of the measured ones.
#[derive(Debug, Default)]
pub struct Recorder {
    /// Frames received.
    pub received: u64,
    /// Of those, frames that arrived in shared memory (the transport's own say).
    pub in_shm: u64,
    /// `recv − sent` of every measured frame, nanoseconds.
    pub hops_ns: Vec<u64>,
    /// Send stamps of the first and the last measured frame (0: none yet).
    pub first_sent_ns: u64,
    /// See `first_sent_ns`.
    pub last_sent_ns: u64,
    last_seq: u64,
}

impl Recorder {
    /// Takes a message received at `recv_ns`: checks its header and size, records the hop
    /// when the frame is past the warm-up. Returns the frame's sequence number and step.
    pub fn on_frame(
        &mut self,
        bytes: &[u8],
        recv_ns: u64,
        in_shm: bool,
        spec: &NodeSpec,
    ) -> Result<(u64, u64), PeerError> {
        let head = bytes.get(..HEADER_LEN).ok_or_else(|| {
            PeerError::Frame(format!("a message of {} bytes, no header", bytes.len()))
        })?;
        let h: FrameHeader = bytemuck::pod_read_unaligned(head);
        h.header
            .check()
            .map_err(|e| PeerError::Frame(e.to_string()))?;
        let need = spec.message_len()?;
        if bytes.len() != need || (h.width, h.height) != (spec.width, spec.height) {
            return Err(PeerError::Frame(format!(
                "a {}x{} frame of {} bytes, expected {}x{} in {need}",
                h.width,
                h.height,
                bytes.len(),
                spec.width,
                spec.height
            )));
        }
        if h.header.seq <= self.last_seq {
            return Err(PeerError::Frame(format!(
                "frame {} after frame {}",
                h.header.seq, self.last_seq
            )));
        }
        self.last_seq = h.header.seq;
        self.received += 1;
        self.in_shm += u64::from(in_shm);
        let sent = h.header.stamp(StageId::Capture).sent_ns;
        if h.header.step >= spec.warmup && sent > 0 && recv_ns >= sent {
            self.hops_ns.push(recv_ns - sent);
            if self.first_sent_ns == 0 {
                self.first_sent_ns = sent;
            }
            self.last_sent_ns = sent;
        }
        Ok((h.header.seq, h.header.step))
    }

    /// Frames a second over the measured frames (0 with fewer than two).
    pub fn fps(&self) -> f64 {
        let n = self.hops_ns.len() as f64;
        if n > 1.0 && self.last_sent_ns > self.first_sent_ns {
            (n - 1.0) * 1e9 / (self.last_sent_ns - self.first_sent_ns) as f64
        } else {
            0.0
        }
    }

    /// Writes the results file: `received N`, `in_shm N`, `first_sent N`, `last_sent N`,
    /// then one hop a line.
    pub fn write(&self, path: &Path) -> Result<(), PeerError> {
        let mut s = format!(
            "received {}\nin_shm {}\nfirst_sent {}\nlast_sent {}\n",
            self.received, self.in_shm, self.first_sent_ns, self.last_sent_ns
        );
        for ns in &self.hops_ns {
            s.push_str(&ns.to_string());
            s.push('\n');
        }
        std::fs::write(path, s).map_err(|e| PeerError::Io(path.display().to_string(), e))
    }

    /// Reads a results file.
    pub fn read(path: &Path) -> Result<Recorder, PeerError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| PeerError::Io(path.display().to_string(), e))?;
        let bad = || PeerError::Results(path.display().to_string());
        let mut lines = text.lines();
        let mut count = |key: &str| -> Result<u64, PeerError> {
            lines
                .next()
                .and_then(|l| l.strip_prefix(key))
                .and_then(|v| v.trim().parse().ok())
                .ok_or_else(bad)
        };
        let received = count("received")?;
        let in_shm = count("in_shm")?;
        let first_sent_ns = count("first_sent")?;
        let last_sent_ns = count("last_sent")?;
        let hops_ns = lines
            .map(|l| l.trim().parse::<u64>().map_err(|_| bad()))
            .collect::<Result<_, _>>()?;
        Ok(Recorder {
            received,
            in_shm,
            hops_ns,
            first_sent_ns,
            last_sent_ns,
            last_seq: 0,
        })
    }
}

/// Waits until the next frame is due: `rate_hz` frames a second from `start`, or at once.
pub fn pace(start: std::time::Instant, step: u64, rate_hz: Option<f64>) {
    if let Some(hz) = rate_hz {
        let due = start + Duration::from_secs_f64(step as f64 / hz);
        let now = std::time::Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn spec() -> NodeSpec {
        NodeSpec {
            role: Role::ZenohSub,
            width: 64,
            height: 48,
            rate_hz: None,
            frames: 5,
            warmup: 1,
            rt_priority: 0,
            cpus: vec![1, 0],
            port: 7447,
            out: PathBuf::from("/tmp/x/results.txt"),
            watchdog: Duration::from_millis(2500),
        }
    }

    #[test]
    fn a_spec_reads_back_as_written() {
        let s = NodeSpec {
            rate_hz: Some(30.0),
            ..spec()
        };
        assert_eq!(NodeSpec::parse(&s.encode()).unwrap(), s);
    }

    #[test]
    fn a_spec_is_one_word() {
        assert!(!spec().encode().contains(' '));
    }

    #[test]
    fn a_spec_without_a_field_names_it() {
        let without_w = spec().encode().replace(";w=64", "");
        let e = NodeSpec::parse(&without_w).unwrap_err().to_string();
        assert!(e.contains("no `w`"), "{e}");
    }

    /// Frame `seq` of [`spec`] as a writer sends it.
    fn written(s: &NodeSpec, seq: u64) -> Vec<u8> {
        let mut w = FrameWriter::new(s.geometry().unwrap());
        let mut buf = vec![0u8; s.message_len().unwrap()];
        w.write(seq, &mut buf).unwrap();
        buf
    }

    #[test]
    fn a_written_frame_is_received_with_its_hop() {
        let s = spec();
        let buf = written(&s, 1);
        let mut r = Recorder::default();
        let (seq, _) = r.on_frame(&buf, u64::MAX / 2, true, &s).unwrap();
        assert_eq!((seq, r.received, r.in_shm, r.hops_ns.len()), (1, 1, 1, 1));
    }

    #[test]
    fn a_warm_up_frame_counts_but_is_not_measured() {
        let s = spec();
        let buf = written(&s, 0);
        let mut r = Recorder::default();
        r.on_frame(&buf, u64::MAX / 2, false, &s).unwrap();
        assert_eq!((r.received, r.hops_ns.len()), (1, 0));
    }

    #[test]
    fn a_message_of_the_wrong_size_is_refused() {
        let s = spec();
        let mut buf = written(&s, 1);
        buf.push(0);
        let e = Recorder::default().on_frame(&buf, 1, true, &s).unwrap_err();
        assert!(e.to_string().contains("64x48"), "{e}");
    }

    #[test]
    fn results_read_back_as_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.txt");
        let r = Recorder {
            received: 3,
            in_shm: 2,
            hops_ns: vec![10, 20],
            first_sent_ns: 5,
            last_sent_ns: 7,
            last_seq: 3,
        };
        r.write(&path).unwrap();
        let back = Recorder::read(&path).unwrap();
        assert_eq!(
            (back.received, back.in_shm, back.hops_ns),
            (3, 2, vec![10, 20])
        );
    }
}
