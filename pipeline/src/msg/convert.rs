//! The wire types into the stages' types and back, written once: what a stage reads off a
//! message ([`TryFrom`] where a message can be malformed), and how its result is written into
//! the message it publishes.

use super::{ArmStateMsg, BeliefHeader, CommandMsg, DetectionMsg, FrameHeader, MAX_DIM};
use aod_stages::domain::Cell;
use aod_stages::filter::{Belief, ParticleView};
use aod_stages::pose::TcpPose;
use aod_stages::robot::{ArmStatus, SafetyStatus};
use aod_stages::sensor::{Measurement, Outcome};
use aod_stages::stage::StopReason;
use aod_stages::stage::capture::{CapturedFrame, FrameGeometry, Intrinsics, PIXEL_FORMAT_RGB8_Z16};
use aod_stages::stage::detect::{Detection, FrameView};
use aod_stages::stage::plan::PlanOutput;
use nalgebra::Vector3;

/// A message whose fields do not make a value of the stage's type: what is wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct Malformed(pub String);

fn cell(row: u8, col: u8) -> Result<Cell, Malformed> {
    Cell::new(usize::from(row), usize::from(col))
        .ok_or_else(|| Malformed(format!("cell ({row}, {col}) off the grid")))
}

/// The controller's code of a safety status (UR numbering).
pub fn safety_code(s: SafetyStatus) -> i32 {
    use SafetyStatus as S;
    match s {
        S::Normal => 1,
        S::Reduced => 2,
        S::ProtectiveStop => 3,
        S::Recovery => 4,
        S::SafeguardStop => 5,
        S::SystemEmergencyStop => 6,
        S::RobotEmergencyStop => 7,
        S::Violation => 8,
        S::Fault => 9,
        S::Clearing => 100,
        S::Unknown(c) => c,
    }
}

impl ArmStateMsg {
    /// Writes the arm's status (settled or standing at start) into the message.
    pub fn set_status(&mut self, status: &ArmStatus) {
        self.pose = status.pose.0;
        self.settled = u8::from(status.settled);
        self.safety = safety_code(SafetyStatus::Normal);
        self.last_command_seq = status.last_command_seq;
    }

    /// Writes a safety stop into the message: no pose, not settled, the stop's code.
    pub fn set_safety_stop(&mut self, stop: SafetyStatus, last_command_seq: u64) {
        self.settled = 0;
        self.safety = safety_code(stop);
        self.last_command_seq = last_command_seq;
    }

    /// The pose the arm reports.
    pub fn tcp(&self) -> TcpPose {
        TcpPose(self.pose)
    }
}

impl FrameHeader {
    /// Writes what the capture stage took (geometry, pose) into a frame's header.
    pub fn set_frame(&mut self, frame: &CapturedFrame) {
        *self = FrameHeader::rgb8_z16(self.header, &frame.geometry, frame.pose.0);
    }
}

impl FrameHeader {
    /// A received frame as the detect stage sees it, checked against its header.
    pub fn view<'a>(&self, payload: &'a [u8]) -> Result<FrameView<'a>, Malformed> {
        let h = self;
        if h.pixel_format != PIXEL_FORMAT_RGB8_Z16 {
            return Err(Malformed(format!(
                "unknown pixel format {}",
                h.pixel_format
            )));
        }
        let (w, ht) = (h.width as usize, h.height as usize);
        let rgb_len = (h.stride as usize).checked_mul(ht);
        let depth_len = w.checked_mul(ht).and_then(|n| n.checked_mul(2));
        let (Some(rgb_len), Some(depth_len)) = (rgb_len, depth_len) else {
            return Err(Malformed("frame size overflows".into()));
        };
        if (h.stride as usize) < w * 3
            || h.depth_offset as usize != rgb_len
            || payload.len() != rgb_len + depth_len
        {
            return Err(Malformed(format!(
                "{}x{} stride {} depth at {}: does not match a payload of {} bytes",
                h.width,
                h.height,
                h.stride,
                h.depth_offset,
                payload.len()
            )));
        }
        let [fx, fy, cx, cy] = h.intrinsics;
        let (rgb, depth) = payload.split_at(rgb_len);
        Ok(FrameView {
            geometry: FrameGeometry {
                width: h.width,
                height: h.height,
                depth_scale: h.depth_scale,
                intrinsics: Intrinsics { fx, fy, cx, cy },
            },
            pose: TcpPose(h.pose),
            step: h.header.step,
            rgb,
            depth,
        })
    }
}

impl DetectionMsg {
    /// Writes a detection in frame `frame` (its sequence number and pose) into the message.
    pub fn set_detection(&mut self, frame: &FrameHeader, d: &Detection, infer_ns: u64) {
        let m = d.measurement;
        let (detected, confidence) = match m.outcome {
            Outcome::Detected { confidence } => (1, confidence),
            Outcome::Missed => (0, 0.0),
        };
        self.frame_seq = frame.header.seq;
        self.pose = frame.pose;
        self.position = [m.position.x, m.position.y, m.position.z];
        self.row = m.cell.row;
        self.col = m.cell.col;
        self.detected = detected;
        self.confidence = confidence;
        self.bbox = d.bbox;
        self.infer_ns = infer_ns;
    }

    /// The cell the detection names, if it is on the grid (a rejected detection still
    /// tells where the step was).
    pub fn cell(&self) -> Option<Cell> {
        cell(self.row, self.col).ok()
    }
}

impl TryFrom<&DetectionMsg> for Measurement {
    type Error = Malformed;

    /// A received detection as a measurement: on the grid, finite, a known outcome.
    fn try_from(d: &DetectionMsg) -> Result<Self, Malformed> {
        let cell = cell(d.row, d.col)?;
        if !d.position.iter().all(|v| v.is_finite()) {
            return Err(Malformed(format!("non-finite position {:?}", d.position)));
        }
        let outcome = match d.detected {
            1 if d.confidence.is_finite() => Outcome::Detected {
                confidence: d.confidence,
            },
            1 => {
                return Err(Malformed(format!("non-finite confidence {}", d.confidence)));
            }
            0 => Outcome::Missed,
            other => return Err(Malformed(format!("detected flag {other}"))),
        };
        Ok(Measurement {
            cell,
            position: Vector3::from(d.position),
            outcome,
        })
    }
}

/// What the estimate stage publishes besides the particles: the step's measurement (applied,
/// or a rejected detection standing as a miss) and the belief's summary.
pub struct BeliefSummary<'a> {
    /// The belief.
    pub belief: &'a dyn Belief,
    /// The measurement of the step (`Missed` for a rejected detection).
    pub measurement: Measurement,
    /// The last detection handled.
    pub last_detection_seq: u64,
    /// Detections applied in all.
    pub detections_applied: u64,
    /// The estimated best viewpoint and its predicted confidence.
    pub best: Option<(Cell, f64)>,
}

impl BeliefHeader {
    /// The slice length of a belief of `n` particles of dimension `dim`: the particle
    /// values, then the weights.
    pub fn slice_len(n: usize, dim: usize) -> usize {
        n * dim + n
    }

    /// Writes a belief: the summary into the header, the particles and weights into the
    /// slice (of [`BeliefHeader::slice_len`] values).
    pub fn set_belief(&mut self, s: &BeliefSummary<'_>, slice: &mut [f64]) {
        let view = s.belief.particles();
        let (n, dim) = (view.weights.len(), view.dim);
        let (thetas, weights) = slice.split_at_mut(n * dim);
        thetas.copy_from_slice(view.thetas);
        weights.copy_from_slice(view.weights);
        let m = s.measurement;
        self.particles = n as u32;
        self.dim = dim as u32;
        self.last_detection_seq = s.last_detection_seq;
        self.detections_applied = s.detections_applied;
        self.ess = s.belief.ess();
        self.row = m.cell.row;
        self.col = m.cell.col;
        (self.detected, self.confidence) = match m.outcome {
            Outcome::Detected { confidence } => (1, confidence),
            Outcome::Missed => (0, 0.0),
        };
        let mean = s.belief.mean();
        let cov = s.belief.covariance();
        let k = dim.min(MAX_DIM);
        self.mean[..k].copy_from_slice(&mean[..k]);
        for i in 0..k {
            for j in 0..k {
                self.covariance[i * dim + j] = cov[(i, j)];
            }
        }
        if let Some((cell, conf)) = s.best {
            self.best_row = cell.row;
            self.best_col = cell.col;
            self.best_confidence = conf;
        }
    }
}

/// A received belief as the plan stage reads it.
pub struct BeliefView<'a> {
    /// The particles and weights.
    pub particles: ParticleView<'a>,
    /// The viewpoint of the step's measurement.
    pub current: Cell,
    /// The confidence measured there (`None`: a miss).
    pub measured: Option<f64>,
}

impl BeliefHeader {
    /// A received belief, checked: its shape against its slice, the weights, the cell.
    pub fn view<'a>(&self, payload: &'a [f64]) -> Result<BeliefView<'a>, Malformed> {
        let bh = self;
        let (n, dim) = (bh.particles as usize, bh.dim as usize);
        if dim == 0 || dim > MAX_DIM || payload.len() != BeliefHeader::slice_len(n, dim) {
            return Err(Malformed(format!(
                "{n} particles of dimension {dim} in {} values",
                payload.len()
            )));
        }
        let (thetas, weights) = payload.split_at(n * dim);
        let particles =
            ParticleView::new(dim, thetas, weights).map_err(|e| Malformed(e.to_string()))?;
        Ok(BeliefView {
            particles,
            current: cell(bh.row, bh.col)?,
            measured: (bh.detected == 1).then_some(bh.confidence),
        })
    }
}

impl CommandMsg {
    /// Writes the plan stage's decision, and the TCP pose that puts the camera at its
    /// viewpoint, into the command; `belief_seq` is the belief it was planned from.
    pub fn set_plan(&mut self, out: &PlanOutput, pose: &TcpPose, belief_seq: u64) {
        self.belief_seq = belief_seq;
        self.pose = pose.0;
        self.scores = out.decision.scores;
        self.row = out.decision.target.row;
        self.col = out.decision.target.col;
        self.action = out.decision.action.code();
        self.stop = out.stop.code();
    }

    /// Why the loop ends, or that it goes on.
    pub fn stop_reason(&self) -> Result<StopReason, Malformed> {
        StopReason::from_code(self.stop)
            .ok_or_else(|| Malformed(format!("unknown stop code {}", self.stop)))
    }

    /// The TCP pose to move to.
    pub fn tcp(&self) -> TcpPose {
        TcpPose(self.pose)
    }

    /// The viewpoint the command moves the camera to, if it is on the grid.
    pub fn target(&self) -> Option<Cell> {
        cell(self.row, self.col).ok()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// A frame header of 4x2 RGB8 + Z16 pixels: 24 bytes of colour, then 16 of depth.
    fn frame_header() -> FrameHeader {
        FrameHeader {
            width: 4,
            height: 2,
            pixel_format: PIXEL_FORMAT_RGB8_Z16,
            stride: 12,
            depth_offset: 24,
            ..FrameHeader::default()
        }
    }

    #[test]
    fn a_frame_view_splits_colour_and_depth_where_the_header_says() {
        let payload = vec![0u8; 24 + 16];
        let v = frame_header().view(&payload).unwrap();
        assert_eq!((v.rgb.len(), v.depth.len()), (24, 16));
    }

    #[test]
    fn a_frame_shorter_than_its_header_is_refused() {
        let payload = vec![0u8; 24 + 15];
        assert!(frame_header().view(&payload).is_err());
    }

    #[test]
    fn a_frame_of_an_unknown_pixel_format_is_refused() {
        let h = FrameHeader {
            pixel_format: 7,
            ..frame_header()
        };
        let e = h.view(&[0u8; 40]).unwrap_err();
        assert!(e.0.contains("pixel format"), "{e}");
    }

    #[test]
    fn a_frame_whose_size_overflows_is_refused() {
        let h = FrameHeader {
            stride: u32::MAX,
            height: u32::MAX,
            ..frame_header()
        };
        assert!(h.view(&[0u8; 40]).is_err());
    }

    #[test]
    fn a_detection_with_a_non_finite_confidence_is_malformed() {
        let d = DetectionMsg {
            detected: 1,
            confidence: f64::NAN,
            ..DetectionMsg::default()
        };
        let e = Measurement::try_from(&d).unwrap_err();
        assert!(e.0.contains("confidence"), "{e}");
    }

    #[test]
    fn a_detection_off_the_grid_is_malformed_and_names_no_cell() {
        let d = DetectionMsg {
            row: 200,
            ..DetectionMsg::default()
        };
        assert!(Measurement::try_from(&d).is_err());
        assert_eq!(d.cell(), None);
    }

    #[test]
    fn an_unknown_stop_code_is_malformed() {
        let c = CommandMsg {
            stop: 9,
            ..CommandMsg::default()
        };
        assert!(c.stop_reason().is_err());
    }
}
