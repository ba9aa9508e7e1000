//! The messages between the stages: `#[repr(C)]`, [`ZeroCopySend`], one definition shared by
//! every process (this crate), each with a stable `#[type_name]`.
//!
//! | service | payload | user header |
//! |---|---|---|
//! | `arm_state` | [`ArmStateMsg`] | — |
//! | `frame` | `[u8]`: RGB8 rows, then Z16 depth (one slice) | [`FrameHeader`] |
//! | `detection` | [`DetectionMsg`] | — |
//! | `belief` | `[f64]`: `n·dim` particle values (row-major), then `n` weights | [`BeliefHeader`] |
//! | `command` | [`CommandMsg`] | — |
//! | `heartbeat` | [`HeartbeatMsg`] | — |
//!
//! Every message starts with a [`Header`]: schema version, sequence number, step `k`, the
//! monotonic capture time, and a receive/send [`Stamp`] for each stage, copied along the loop
//! so that every hop's latency can be computed from the last message of a step.

use iceoryx2::prelude::ZeroCopySend;

pub mod convert;
pub mod record;

/// The schema version of every message defined here. A receiver refuses any other.
pub const SCHEMA_VERSION: u32 = 1;

/// Largest θ dimension a belief carries a summary for (the full cubic basis).
pub const MAX_DIM: usize = 20;

/// The five stages, in loop order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum StageId {
    /// Drives the robot.
    Arm,
    /// Takes the frames.
    Capture,
    /// Runs the detector.
    Detect,
    /// Runs the estimator.
    Estimate,
    /// Runs the planner.
    Plan,
}

impl StageId {
    /// All five, in loop order.
    pub const ALL: [StageId; 5] = [
        StageId::Arm,
        StageId::Capture,
        StageId::Detect,
        StageId::Estimate,
        StageId::Plan,
    ];

    /// The stage's index in [`StageId::ALL`] (its slot in [`Header::stamps`]).
    pub fn index(self) -> usize {
        match self {
            StageId::Arm => 0,
            StageId::Capture => 1,
            StageId::Detect => 2,
            StageId::Estimate => 3,
            StageId::Plan => 4,
        }
    }

    /// The stage's name as the CLI spells it.
    pub fn name(self) -> &'static str {
        match self {
            StageId::Arm => "arm",
            StageId::Capture => "capture",
            StageId::Detect => "detect",
            StageId::Estimate => "estimate",
            StageId::Plan => "plan",
        }
    }

    /// The stage with the given name.
    pub fn from_name(name: &str) -> Option<Self> {
        StageId::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The stage with the given index.
    pub fn from_index(i: usize) -> Option<Self> {
        StageId::ALL.get(i).copied()
    }

    /// The stage that feeds this one.
    pub fn upstream(self) -> StageId {
        match self {
            StageId::Arm => StageId::Plan,
            StageId::Capture => StageId::Arm,
            StageId::Detect => StageId::Capture,
            StageId::Estimate => StageId::Detect,
            StageId::Plan => StageId::Estimate,
        }
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// When a stage received its input and sent its output, monotonic nanoseconds
/// (`CLOCK_MONOTONIC`, the same clock in every process of the machine); 0 = not yet.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("aod::Stamp")]
pub struct Stamp {
    /// Input received.
    pub recv_ns: u64,
    /// Output sent.
    pub sent_ns: u64,
}

crate::record_struct! {
    /// The header every message starts with.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
    #[repr(C)]
    #[type_name("aod::Header")]
    pub struct Header {
        /// [`SCHEMA_VERSION`] of the sender.
        pub schema: u32,
        /// The sending stage's [`StageId::index`].
        pub stage: u32 as record::StageName,
        /// The sender's sequence number on this service, from 1.
        pub seq: u64,
        /// The loop step `k` the message belongs to.
        pub step: u64,
        /// When the step's frame was captured (0 before capture).
        pub capture_ns: u64,
        /// Per stage ([`StageId::index`]): receive and send times along the loop.
        pub stamps: [Stamp; 5] as record::Skip,
    }
}

/// A message of a schema this build does not know.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("message of schema version {got} refused (this build speaks version {SCHEMA_VERSION})")]
pub struct SchemaMismatch {
    /// The version the message carries.
    pub got: u32,
}

impl Header {
    /// A header for a new message of `stage` at `step`, carrying the timing of `upstream`.
    pub fn next(upstream: Option<&Header>, stage: StageId, seq: u64, step: u64) -> Self {
        let mut h = upstream.copied().unwrap_or_default();
        h.schema = SCHEMA_VERSION;
        h.stage = stage.index() as u32;
        h.seq = seq;
        h.step = step;
        h
    }

    /// Refuses a foreign schema version.
    pub fn check(&self) -> Result<(), SchemaMismatch> {
        if self.schema == SCHEMA_VERSION {
            Ok(())
        } else {
            Err(SchemaMismatch { got: self.schema })
        }
    }

    /// The stamp of a stage.
    pub fn stamp(&self, stage: StageId) -> Stamp {
        self.stamps[stage.index()]
    }

    /// The stamp of a stage, to set.
    pub fn stamp_mut(&mut self, stage: StageId) -> &mut Stamp {
        &mut self.stamps[stage.index()]
    }

    /// Transport latency of the hop into `to`: its receive time minus its upstream's send
    /// time, nanoseconds; `None` when either is unset or the clock went backwards.
    pub fn hop_ns(&self, to: StageId) -> Option<u64> {
        let sent = self.stamp(to.upstream()).sent_ns;
        let recv = self.stamp(to).recv_ns;
        (sent > 0 && recv >= sent).then(|| recv - sent)
    }
}

/// Every message type: it has a header.
pub trait Message {
    /// The header.
    fn header(&self) -> &Header;
    /// The header, to set.
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! message {
    ($t:ty) => {
        impl Message for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
}

crate::record_struct! {
    /// The arm's state: published once at start and each time the arm settles after a move.
    #[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
    #[repr(C)]
    #[type_name("aod::ArmStateMsg")]
    pub struct ArmStateMsg {
        /// The header (`step` = the step the arm now stands at).
        pub header: Header as record::Flatten,
        /// TCP pose `[x, y, z, rx, ry, rz]`.
        pub pose: [f64; 6],
        /// 1 when the arm has settled at the commanded pose.
        pub settled: u8,
        /// Padding.
        pub _pad: [u8; 3] as record::Skip,
        /// The controller's safety status code (UR numbering, 1 = normal).
        pub safety: i32,
        /// The sequence number of the command the arm executed last (0: none).
        pub last_command_seq: u64,
    }
}
message!(ArmStateMsg);

crate::record_struct! {
    /// The header of a frame: what the pixels are and where they were taken from.
    #[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
    #[repr(C)]
    #[type_name("aod::FrameHeader")]
    pub struct FrameHeader {
        /// The header.
        pub header: Header as record::Flatten,
        /// Width, pixels.
        pub width: u32,
        /// Height, pixels.
        pub height: u32,
        /// Pixel format (`aod_stages::stage::capture::PIXEL_FORMAT_RGB8_Z16`).
        pub pixel_format: u32,
        /// Bytes per RGB row.
        pub stride: u32,
        /// Offset of the depth image in the slice, bytes.
        pub depth_offset: u64,
        /// Metres per depth unit.
        pub depth_scale: f64,
        /// Intrinsics `[fx, fy, cx, cy]`, pixels.
        pub intrinsics: [f64; 4],
        /// The TCP pose the frame was taken from.
        pub pose: [f64; 6],
    }
}
message!(FrameHeader);

impl FrameHeader {
    /// The header of an RGB8 + Z16 frame of geometry `g` taken from the TCP pose `pose`,
    /// behind `header`.
    pub fn rgb8_z16(
        header: Header,
        g: &aod_stages::stage::capture::FrameGeometry,
        pose: [f64; 6],
    ) -> Self {
        let i = g.intrinsics;
        FrameHeader {
            header,
            width: g.width,
            height: g.height,
            pixel_format: aod_stages::stage::capture::PIXEL_FORMAT_RGB8_Z16,
            stride: g.rgb_stride() as u32,
            depth_offset: g.rgb_len() as u64,
            depth_scale: g.depth_scale,
            intrinsics: [i.fx, i.fy, i.cx, i.cy],
            pose,
        }
    }
}

crate::record_struct! {
    /// One detection (or a miss) in one frame.
    #[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
    #[repr(C)]
    #[type_name("aod::DetectionMsg")]
    pub struct DetectionMsg {
        /// The header (`seq` = the detection's sequence number).
        pub header: Header as record::Flatten,
        /// The frame's sequence number.
        pub frame_seq: u64,
        /// The pose the frame was taken from.
        pub pose: [f64; 6],
        /// The camera position relative to the object.
        pub position: [f64; 3],
        /// Viewpoint cell row.
        pub row: u8,
        /// Viewpoint cell column.
        pub col: u8,
        /// 1 when the target was detected, 0 on a miss.
        pub detected: u8,
        /// Padding.
        pub _pad: [u8; 5] as record::Skip,
        /// The measured confidence (meaningless on a miss).
        pub confidence: f64 as record::Exact,
        /// Bounding box `[x0, y0, x1, y1]`, pixels.
        pub bbox: [f32; 4],
        /// Time the detector took, nanoseconds.
        pub infer_ns: u64,
    }
}
message!(DetectionMsg);

crate::record_struct! {
    @default
    /// The header of a belief: its shape and a summary. The particles and weights follow as
    /// the `[f64]` payload.
    #[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
    #[repr(C)]
    #[type_name("aod::BeliefHeader")]
    pub struct BeliefHeader {
        /// The header.
        pub header: Header as record::Flatten,
        /// Number of particles `n`.
        pub particles: u32,
        /// Dimension of θ.
        pub dim: u32,
        /// The sequence number of the last detection applied.
        pub last_detection_seq: u64,
        /// Detections applied in all.
        pub detections_applied: u64,
        /// Effective sample size.
        pub ess: f64,
        /// Posterior mean (first `dim` used).
        pub mean: [f64; MAX_DIM] as record::UsedMean,
        /// Posterior covariance, row-major `dim × dim` in the first `dim²` entries.
        pub covariance: [f64; MAX_DIM * MAX_DIM] as record::UsedCovariance,
        /// The viewpoint of the last measurement: row.
        pub row: u8,
        /// The viewpoint of the last measurement: column.
        pub col: u8,
        /// 1 when the last measurement was a detection.
        pub detected: u8,
        /// The estimated best viewpoint (under the mean θ): row.
        pub best_row: u8,
        /// The estimated best viewpoint: column.
        pub best_col: u8,
        /// Padding.
        pub _pad: [u8; 3] as record::Skip,
        /// The last measured confidence (meaningless on a miss).
        pub confidence: f64,
        /// The predicted confidence at the estimated best viewpoint.
        pub best_confidence: f64,
    }
}
message!(BeliefHeader);

crate::record_struct! {
    /// The next viewpoint, or the end of the run.
    #[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
    #[repr(C)]
    #[type_name("aod::CommandMsg")]
    pub struct CommandMsg {
        /// The header (`seq` = the command's sequence number).
        pub header: Header as record::Flatten,
        /// The belief it was planned from.
        pub belief_seq: u64,
        /// The TCP pose to move to.
        pub pose: [f64; 6],
        /// The planner's scores, in `Action::ALL` order.
        pub scores: [f64; 5],
        /// Target cell row.
        pub row: u8,
        /// Target cell column.
        pub col: u8,
        /// `Action::code` of the chosen action.
        pub action: u8,
        /// `StopReason::code`: 0 go on, 1 target reached, 2 step limit.
        pub stop: u8,
        /// Padding.
        pub _pad: [u8; 4] as record::Skip,
    }
}
message!(CommandMsg);

crate::record_struct! {
    /// A stage's periodic sign of life, with its counters.
    #[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
    #[repr(C)]
    #[type_name("aod::HeartbeatMsg")]
    pub struct HeartbeatMsg {
        /// The header (`stage` = who beats).
        pub header: Header as record::Flatten,
        /// The stage's process id.
        pub pid: u32,
        /// 1 once the stage's ports are up.
        pub ready: u32,
        /// Inputs processed.
        pub processed: u64,
        /// Outputs sent.
        pub sent: u64,
        /// Steps whose processing overran the stage's deadline.
        pub deadline_misses: u64,
        /// Inputs refused (foreign schema, malformed).
        pub refused: u64,
        /// Errors of the stage logic.
        pub errors: u64,
        /// The step of the last input.
        pub last_step: u64,
        /// Worst processing time so far, nanoseconds.
        pub max_busy_ns: u64,
        /// The detect stage: frames whose detector time is split below (0 elsewhere).
        pub timed: u64,
        /// The detect stage: detector pre-processing (letterbox into the input tensor) summed
        /// over the `timed` frames, nanoseconds.
        pub pre_ns: u64,
        /// The detect stage: inference summed over the `timed` frames, nanoseconds.
        pub infer_ns: u64,
        /// The detect stage: post-processing (decode + NMS) summed over the `timed` frames,
        /// nanoseconds.
        pub post_ns: u64,
    }
}
message!(HeartbeatMsg);

/// Monotonic time now, nanoseconds (`CLOCK_MONOTONIC`, shared by all processes).
pub fn now_ns() -> u64 {
    match nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC) {
        Ok(t) => (t.tv_sec() as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(t.tv_nsec() as u64),
        Err(_) => 0,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn a_header_carries_its_upstream_timing_into_the_hop_latency() {
        let mut a = Header::next(None, StageId::Arm, 1, 0);
        a.stamp_mut(StageId::Arm).sent_ns = 100;
        let mut c = Header::next(Some(&a), StageId::Capture, 1, 0);
        c.stamp_mut(StageId::Capture).recv_ns = 130;
        assert_eq!(c.hop_ns(StageId::Capture), Some(30));
    }

    #[test]
    fn a_hop_not_yet_taken_has_no_latency() {
        let c = Header::next(None, StageId::Capture, 1, 0);
        assert_eq!(c.hop_ns(StageId::Detect), None);
    }

    #[test]
    fn a_hop_whose_clock_went_backwards_has_no_latency() {
        let mut c = Header::next(None, StageId::Capture, 1, 0);
        c.stamp_mut(StageId::Arm).sent_ns = 200;
        c.stamp_mut(StageId::Capture).recv_ns = 130;
        assert_eq!(c.hop_ns(StageId::Capture), None);
    }

    #[test]
    fn a_header_of_this_build_passes_its_check() {
        assert!(Header::next(None, StageId::Plan, 1, 0).check().is_ok());
    }

    #[test]
    fn a_foreign_schema_is_refused_naming_its_version() {
        let mut h = Header::next(None, StageId::Plan, 1, 0);
        h.schema = 99;
        let e = h.check().unwrap_err();
        assert_eq!(e, SchemaMismatch { got: 99 });
        assert!(e.to_string().contains("99"), "{e}");
    }

    #[test]
    fn stage_names_and_indices_round_trip() {
        for s in StageId::ALL {
            assert_eq!(StageId::from_name(s.name()), Some(s));
            assert_eq!(StageId::from_index(s.index()), Some(s));
        }
    }

    #[test]
    fn an_unknown_stage_name_or_index_is_none() {
        assert_eq!(StageId::from_name("bogus"), None);
        assert_eq!(StageId::from_index(StageId::ALL.len()), None);
    }

    #[test]
    fn every_stage_is_fed_by_the_one_before_it_in_the_loop() {
        for (i, s) in StageId::ALL.into_iter().enumerate() {
            let before = StageId::ALL[(i + StageId::ALL.len() - 1) % StageId::ALL.len()];
            assert_eq!(s.upstream(), before, "{s}");
        }
    }

    #[test]
    fn the_monotonic_clock_is_read() {
        assert!(now_ns() > 0);
    }
}
