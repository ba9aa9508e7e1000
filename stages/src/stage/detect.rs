//! The detect stage: one frame in, one detection (or a miss) out.
//!
//! Backends implement [`Detector`]. [`Oracle`] is the paper's numerical sensor: it ignores
//! the pixels and reports `C(p, θ) + noise` (with misses) of a scenario at the camera
//! position taken from the **pose in the frame's header**, so the whole loop can be tested
//! without a renderer or a model.

use crate::domain::Hemisphere;
use crate::pose::TcpPose;
use crate::sensor::{Measurement, Outcome, SimulatedSensor};
use crate::stage::Sequence;
use crate::stage::capture::FrameGeometry;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// A frame as the detector sees it (borrowed from shared memory in the pipeline).
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    /// Size and optics.
    pub geometry: FrameGeometry,
    /// The TCP pose the frame was taken from.
    pub pose: TcpPose,
    /// The loop step the frame belongs to.
    pub step: u64,
    /// RGB8 rows.
    pub rgb: &'a [u8],
    /// Z16 depth, little-endian.
    pub depth: &'a [u8],
}

/// What a detector found in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorOutput {
    /// The target's confidence, or a miss.
    pub outcome: Outcome,
    /// Bounding box `[x0, y0, x1, y1]` in pixels (zeros on a miss).
    pub bbox: [f32; 4],
}

/// Why a detector failed on a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectError {
    /// The frame is not what the detector can take (size, format, pose).
    #[error("bad frame: {0}")]
    BadFrame(String),
    /// The inference itself failed.
    #[error("inference failed: {0}")]
    Inference(String),
}

/// A detector backend.
pub trait Detector: Send {
    /// The backend's name as the config spells it (`oracle`, `yolo`).
    fn name(&self) -> &'static str;
    /// Detects the target in a frame.
    fn detect(&mut self, frame: &FrameView<'_>) -> Result<DetectorOutput, DetectError>;
    /// Where the last [`Detector::detect`] spent its time (pre-processing, inference,
    /// post-processing), for backends that split it; `None` otherwise.
    fn last_timings(&self) -> Option<crate::yolo::Timings> {
        None
    }
}

/// The TCP pose as an isometry (*TCP → base*).
fn tcp_isometry(pose: &TcpPose) -> Isometry3<f64> {
    let [x, y, z, rx, ry, rz] = pose.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_scaled_axis(Vector3::new(rx, ry, rz)),
    )
}

/// The camera's optical centre in the base frame when the TCP is at `pose`.
pub fn camera_position(pose: &TcpPose, hand_eye: &Isometry3<f64>) -> Vector3<f64> {
    (tcp_isometry(pose) * hand_eye).translation.vector
}

/// The paper's numerical sensor as a detector, seeded. The noise of a frame is drawn from
/// `(seed, step)`, so it is a function of the frame like a real detector's output: a
/// restarted detect stage measures what the one it replaces would have.
#[derive(Debug, Clone)]
pub struct Oracle {
    sensor: SimulatedSensor,
    hemisphere: Hemisphere,
    hand_eye: Isometry3<f64>,
    seed: u64,
}

impl Oracle {
    /// An oracle for a scenario's sensor on its grid; `hand_eye` is the camera's pose in the
    /// TCP frame (identity when the TCP is the camera).
    pub fn new(
        sensor: SimulatedSensor,
        hemisphere: Hemisphere,
        hand_eye: Isometry3<f64>,
        seed: u64,
    ) -> Self {
        Oracle {
            sensor,
            hemisphere,
            hand_eye,
            seed,
        }
    }
}

impl Detector for Oracle {
    fn name(&self) -> &'static str {
        "oracle"
    }

    fn detect(&mut self, frame: &FrameView<'_>) -> Result<DetectorOutput, DetectError> {
        if !frame.pose.0.iter().all(|v| v.is_finite()) {
            return Err(DetectError::BadFrame(format!(
                "non-finite pose {:?}",
                frame.pose.0
            )));
        }
        let position = camera_position(&frame.pose, &self.hand_eye);
        let relative = position - self.hemisphere.centre;
        let cell = self.hemisphere.nearest_cell(&position);
        let mut rng = Pcg64Mcg::seed_from_u64(crate::seed::oracle_draw(self.seed, frame.step));
        let m = self.sensor.measure(cell, relative, &mut rng);
        let g = frame.geometry;
        let (w, h) = (g.width as f32, g.height as f32);
        let bbox = match m.outcome {
            Outcome::Detected { .. } => [0.4 * w, 0.4 * h, 0.6 * w, 0.6 * h],
            Outcome::Missed => [0.0; 4],
        };
        Ok(DetectorOutput {
            outcome: m.outcome,
            bbox,
        })
    }
}

/// One detection: where it was taken and what was seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// The measurement (cell, position relative to the object, outcome).
    pub measurement: Measurement,
    /// Bounding box `[x0, y0, x1, y1]` in pixels (zeros on a miss).
    pub bbox: [f32; 4],
}

/// The detect stage: a detector, and the viewpoint bookkeeping around it.
pub struct DetectStage {
    detector: Box<dyn Detector>,
    hemisphere: Hemisphere,
    hand_eye: Isometry3<f64>,
    seq: Sequence,
    produced: u64,
}

impl DetectStage {
    /// A detect stage on a grid; `hand_eye` as for [`Oracle::new`].
    pub fn new(
        detector: Box<dyn Detector>,
        hemisphere: Hemisphere,
        hand_eye: Isometry3<f64>,
    ) -> Self {
        DetectStage {
            detector,
            hemisphere,
            hand_eye,
            seq: Sequence::default(),
            produced: 0,
        }
    }

    /// Whether frame number `frame_seq` is new (not a replay of one seen already).
    pub fn is_new(&self, frame_seq: u64) -> bool {
        self.seq.is_new(frame_seq)
    }

    /// The backend's name.
    pub fn backend(&self) -> &'static str {
        self.detector.name()
    }

    /// The backend's split of its last detection ([`Detector::last_timings`]).
    pub fn last_timings(&self) -> Option<crate::yolo::Timings> {
        self.detector.last_timings()
    }

    /// Detects in frame number `frame_seq`; `Ok(None)` for a frame already seen (a replay
    /// after a restart), so no frame gives two detections.
    pub fn detect(
        &mut self,
        frame_seq: u64,
        frame: &FrameView<'_>,
    ) -> Result<Option<Detection>, DetectError> {
        if !self.seq.is_new(frame_seq) {
            return Ok(None);
        }
        let mut out = self.detector.detect(frame)?;
        // A black frame (a lost or blacked-out image) shows nothing: a missed detection,
        // whatever the detector says about it (the oracle never looks at the pixels). A view
        // without pixels at all is the oracle's own test input, not a black frame.
        if !frame.rgb.is_empty() && frame.rgb.iter().all(|b| *b == 0) {
            out.outcome = Outcome::Missed;
            out.bbox = [0.0; 4];
        }
        let position = camera_position(&frame.pose, &self.hand_eye);
        let cell = self.hemisphere.nearest_cell(&position);
        self.seq.advance(frame_seq);
        self.produced += 1;
        Ok(Some(Detection {
            measurement: Measurement {
                cell,
                position: position - self.hemisphere.centre,
                outcome: out.outcome,
            },
            bbox: out.bbox,
        }))
    }

    /// Detections produced so far.
    pub fn produced(&self) -> u64 {
        self.produced
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::domain::Cell;
    use crate::reward::{Basis, RewardModel};
    use crate::sensor::{DetectionModel, SensorModel};

    fn stage(seed: u64) -> (DetectStage, Hemisphere) {
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        let truth = RewardModel::new(Basis::Reduced, vec![0.0, 0.0, 0.0, 0.1, 0.0, 0.0]).unwrap();
        let sensor = SimulatedSensor {
            truth,
            model: SensorModel {
                noise_variance: 1e-6,
                detection: DetectionModel::ALWAYS,
            },
        };
        let oracle = Oracle::new(sensor, h, Isometry3::identity(), seed);
        (
            DetectStage::new(Box::new(oracle), h, Isometry3::identity()),
            h,
        )
    }

    /// An 8x8 frame without pixels at the pole of radius 3, at step 1.
    fn frame_at_the_pole(h: &Hemisphere) -> FrameView<'static> {
        let p = h.position(Cell::new(10, 0).unwrap());
        FrameView {
            geometry: FrameGeometry::new(8, 8, 60.0).unwrap(),
            pose: TcpPose([p.x, p.y, p.z, 0.0, 0.0, 0.0]),
            step: 1,
            rgb: &[],
            depth: &[],
        }
    }

    #[test]
    fn the_oracle_measures_at_the_cell_of_the_pose_in_the_frame() {
        let (mut s, h) = stage(3);
        let d = s.detect(1, &frame_at_the_pole(&h)).unwrap().unwrap();
        assert!(d.measurement.cell.same_viewpoint(Cell::new(10, 0).unwrap()));
    }

    #[test]
    fn the_oracle_measures_the_true_confidence_there() {
        let (mut s, h) = stage(3);
        let d = s.detect(1, &frame_at_the_pole(&h)).unwrap().unwrap();
        // C = 0.1 z² = 0.9 at the pole of radius 3.
        let c = d.measurement.outcome.confidence().unwrap();
        assert!((c - 0.9).abs() < 0.01, "{c}");
    }

    #[test]
    fn the_same_frame_is_measured_once() {
        let (mut s, h) = stage(3);
        let frame = frame_at_the_pole(&h);
        s.detect(1, &frame).unwrap().unwrap();
        assert!(s.detect(1, &frame).unwrap().is_none(), "same frame twice");
        assert_eq!(s.produced(), 1);
    }

    #[test]
    fn a_frame_of_a_non_finite_pose_is_an_error() {
        let (mut s, h) = stage(3);
        let bad = FrameView {
            pose: TcpPose([f64::NAN; 6]),
            ..frame_at_the_pole(&h)
        };
        assert!(s.detect(2, &bad).is_err());
    }

    #[test]
    fn a_black_frame_is_a_miss_whatever_the_detector_says() {
        let (mut s, h) = stage(3);
        let g = FrameGeometry::new(4, 2, 60.0).unwrap();
        let p = h.position(Cell::new(10, 0).unwrap());
        let black = vec![0u8; 4 * 2 * 3];
        let frame = FrameView {
            geometry: g,
            pose: TcpPose([p.x, p.y, p.z, 0.0, 0.0, 0.0]),
            step: 1,
            rgb: &black,
            depth: &[],
        };
        let d = s.detect(1, &frame).unwrap().unwrap();
        assert_eq!(d.measurement.outcome, Outcome::Missed);
        let mut lit = black.clone();
        lit[5] = 9;
        let d = s
            .detect(2, &FrameView { rgb: &lit, ..frame })
            .unwrap()
            .unwrap();
        assert!(d.measurement.outcome.confidence().is_some());
    }

    /// What an oracle of `seed` (noise variance 0.5) measures at viewpoint (5, 3) at `steps`.
    fn oracle(seed: u64, steps: &[u64]) -> Vec<Outcome> {
        let (_, h) = stage(3);
        let sensor = SimulatedSensor {
            truth: RewardModel::new(Basis::Reduced, vec![0.0, 0.0, 0.0, 0.1, 0.0, 0.0]).unwrap(),
            model: SensorModel {
                noise_variance: 0.5,
                detection: DetectionModel::ALWAYS,
            },
        };
        let g = FrameGeometry::new(8, 8, 60.0).unwrap();
        let p = h.position(Cell::new(5, 3).unwrap());
        let mut o = Oracle::new(sensor, h, Isometry3::identity(), seed);
        steps
            .iter()
            .map(|&step| {
                let f = FrameView {
                    geometry: g,
                    pose: TcpPose([p.x, p.y, p.z, 0.0, 0.0, 0.0]),
                    step,
                    rgb: &[],
                    depth: &[],
                };
                o.detect(&f).unwrap().outcome
            })
            .collect()
    }

    #[test]
    fn a_restarted_oracle_measures_at_a_step_what_the_first_measured_there() {
        let first = oracle(9, &[0, 1, 2, 3]);
        assert_eq!(oracle(9, &[2]), [first[2]]);
    }

    #[test]
    fn the_oracle_noise_differs_from_step_to_step() {
        let first = oracle(9, &[1, 2]);
        assert_ne!(first[0], first[1]);
    }

    #[test]
    fn the_oracle_noise_differs_with_the_seed() {
        assert_ne!(oracle(10, &[2]), oracle(9, &[2]));
    }
}
