//! Camera and TCP poses from hemisphere viewpoints.
//!
//! # Frames and conventions
//! - **Base frame**: the robot base frame; the hemisphere's centre (the object) is given in it.
//! - **Camera frame (OpenCV)**: `z` forward along the optical axis, `x` to the right of the
//!   image, `y` down the image. A camera pose is the isometry *camera → base*: it maps a point
//!   in camera coordinates to base coordinates; its rotation's columns are the camera axes
//!   expressed in the base frame and its translation is the optical centre.
//! - **Hand–eye transform**: the pose of the camera in the TCP (flange) frame, *camera → TCP*,
//!   as a hand–eye calibration gives it. Then `T_base_cam = T_base_tcp · T_tcp_cam`, so
//!   `T_base_tcp = T_base_cam · T_tcp_cam⁻¹`.
//! - **TCP pose**: URScript's `p[x, y, z, rx, ry, rz]`: metres and a rotation vector (unit axis
//!   × angle in radians, angle in `[0, π]`) in the base frame.
//!
//! # Roll
//! The optical axis points from the viewpoint at the hemisphere's centre. The roll about that
//! axis is fixed by an "up" direction (in the base frame, usually `+z`): the image's up
//! (`−y`) is the projection of "up" onto the image plane, so the image does not roll as the
//! camera moves. Where "up" is parallel to the optical axis (the pole, for `up = +z`), the
//! limit of that rule is used: the image's up is the direction of rising elevation at the
//! cell's azimuth, so the pole cells keep the orientation they had when approached from their
//! column.

/// A TCP pose as URScript writes it: `p[x, y, z, rx, ry, rz]`, metres and a rotation vector
/// (unit axis × angle, radians) in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct TcpPose(pub [f64; 6]);

use crate::domain::{Cell, Hemisphere};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Below this norm, "up" projected onto the image plane counts as degenerate.
const DEGENERATE_UP: f64 = 1e-9;

/// Why a pose could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// A number is NaN or infinite.
    #[error("pose contains a non-finite number: {0}")]
    NonFinite(String),
    /// The "up" vector is zero (or not finite).
    #[error("the up vector must be a non-zero finite vector, got {0:?}")]
    BadUp([f64; 3]),
}

/// The hand–eye calibration: the camera's pose in the TCP (flange) frame, *camera → TCP*.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEye {
    /// Position of the camera's optical centre in the TCP frame, metres.
    pub translation: [f64; 3],
    /// Orientation of the camera frame in the TCP frame, a rotation vector (radians).
    pub rotation: [f64; 3],
}

impl Default for HandEye {
    fn default() -> Self {
        HandEye {
            translation: [0.0; 3],
            rotation: [0.0; 3],
        }
    }
}

impl HandEye {
    /// The transform *camera → TCP*; an error if a number is not finite.
    pub fn isometry(&self) -> Result<Isometry3<f64>, PoseError> {
        let all = self.translation.iter().chain(self.rotation.iter());
        if !all.clone().all(|v| v.is_finite()) {
            return Err(PoseError::NonFinite(format!("hand-eye {self:?}")));
        }
        Ok(Isometry3::from_parts(
            Translation3::from(Vector3::from(self.translation)),
            UnitQuaternion::from_scaled_axis(Vector3::from(self.rotation)),
        ))
    }
}

/// The camera pose (*camera → base*, OpenCV axes) at `cell` of `hemisphere`, looking at its
/// centre, with the image's up as close to `up` (base frame) as the look direction allows.
pub fn camera_pose(
    hemisphere: &Hemisphere,
    cell: Cell,
    up: &Vector3<f64>,
) -> Result<Isometry3<f64>, PoseError> {
    let e = cell.elevation_deg().to_radians();
    let a = cell.azimuth_deg().to_radians();
    // Direction of rising elevation at this azimuth: the fallback "up" at the pole.
    let rising = Vector3::new(-e.sin() * a.cos(), -e.sin() * a.sin(), e.cos());
    look_at(
        &hemisphere.position(cell),
        &hemisphere.look_direction(cell),
        up,
        &rising,
    )
}

/// A camera pose (*camera → base*, OpenCV axes) at `eye` with its optical axis along
/// `forward`; the image's up is the projection of `up` onto the image plane, or of `fallback`
/// where `up` is parallel to `forward`.
pub fn look_at(
    eye: &Vector3<f64>,
    forward: &Vector3<f64>,
    up: &Vector3<f64>,
    fallback: &Vector3<f64>,
) -> Result<Isometry3<f64>, PoseError> {
    let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
    if !(finite(eye) && finite(forward) && finite(fallback)) {
        return Err(PoseError::NonFinite(format!(
            "eye {eye:?}, forward {forward:?}, fallback {fallback:?}"
        )));
    }
    if !finite(up) || up.norm() < DEGENERATE_UP {
        return Err(PoseError::BadUp([up.x, up.y, up.z]));
    }
    let z = forward
        .try_normalize(DEGENERATE_UP)
        .ok_or_else(|| PoseError::NonFinite(format!("zero look direction {forward:?}")))?;
    let project = |u: &Vector3<f64>| (u - z * u.dot(&z)).try_normalize(DEGENERATE_UP);
    let image_up = project(&up.normalize())
        .or_else(|| project(fallback))
        .or_else(|| project(&Vector3::x()))
        .or_else(|| project(&Vector3::y()))
        .ok_or_else(|| PoseError::NonFinite("no image up".into()))?;
    let y = -image_up;
    let x = y.cross(&z);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Ok(Isometry3::from_parts(
        Translation3::from(*eye),
        UnitQuaternion::from_rotation_matrix(&rotation),
    ))
}

/// The TCP pose that puts the camera at `camera` (*camera → base*), given the hand–eye
/// transform (*camera → TCP*).
pub fn tcp_pose(camera: &Isometry3<f64>, hand_eye: &Isometry3<f64>) -> TcpPose {
    isometry_to_tcp(&(camera * hand_eye.inverse()))
}

/// The camera pose (*camera → base*) when the TCP is at `tcp`: the inverse of [`tcp_pose`].
pub fn camera_from_tcp(tcp: &TcpPose, hand_eye: &Isometry3<f64>) -> Isometry3<f64> {
    tcp_to_isometry(tcp) * hand_eye
}

/// An isometry (*TCP → base*) as URScript's `p[x, y, z, rx, ry, rz]`.
pub fn isometry_to_tcp(pose: &Isometry3<f64>) -> TcpPose {
    let t = pose.translation.vector;
    let r = pose.rotation.scaled_axis();
    TcpPose([t.x, t.y, t.z, r.x, r.y, r.z])
}

/// URScript's `p[x, y, z, rx, ry, rz]` as an isometry (*TCP → base*).
pub fn tcp_to_isometry(pose: &TcpPose) -> Isometry3<f64> {
    let [x, y, z, rx, ry, rz] = pose.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_scaled_axis(Vector3::new(rx, ry, rz)),
    )
}

/// Distance between two TCP poses: (position distance in metres, rotation angle in radians).
pub fn pose_distance(a: &TcpPose, b: &TcpPose) -> (f64, f64) {
    let (ia, ib) = (tcp_to_isometry(a), tcp_to_isometry(b));
    let d = (ia.translation.vector - ib.translation.vector).norm();
    (d, ia.rotation.angle_to(&ib.rotation))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn hemi() -> Hemisphere {
        Hemisphere::new(0.3, Vector3::new(0.5, 0.0, 0.0)).unwrap()
    }

    fn rot_close(p: &TcpPose, rotvec: [f64; 3]) -> bool {
        let q = UnitQuaternion::from_scaled_axis(Vector3::new(p.0[3], p.0[4], p.0[5]));
        let r = UnitQuaternion::from_scaled_axis(Vector3::from(rotvec));
        q.angle_to(&r) < 1e-9
    }

    #[test]
    fn horizon_cell_worked_by_hand() {
        // Cell (e 0°, a 0°): camera at (0.8, 0, 0) looking along −x with up = +z. Axes:
        // z = (−1, 0, 0), y = (0, 0, −1) (image down = world down), x = y × z = (0, 1, 0).
        // R = [[0,0,−1],[1,0,0],[0,−1,0]]: trace 0 → angle 120°, axis (−1,−1,1)/√3.
        let cam = camera_pose(&hemi(), Cell::new(0, 0).unwrap(), &Vector3::z()).unwrap();
        let tcp = tcp_pose(&cam, &Isometry3::identity());
        let k = 2.0 * PI / 3.0 / 3f64.sqrt();
        assert!((tcp.0[0] - 0.8).abs() < 1e-12 && tcp.0[1].abs() < 1e-12 && tcp.0[2].abs() < 1e-12);
        assert!(rot_close(&tcp, [-k, -k, k]), "{tcp:?}");
        for (i, v) in [-k, -k, k].iter().enumerate() {
            assert!((tcp.0[3 + i] - v).abs() < 1e-9, "{tcp:?}");
        }
    }

    #[test]
    fn pole_cell_worked_by_hand() {
        // Pole at azimuth 0°: camera at (0.5, 0, 0.3) looking down; image up = direction of
        // rising elevation at a = 0 in the limit, (−1, 0, 0). So y = (1, 0, 0), z = (0, 0, −1),
        // x = y × z = (0, 1, 0): R = [[0,1,0],[1,0,0],[0,0,−1]], 180° about (1,1,0)/√2.
        let cam = camera_pose(&hemi(), Cell::new(10, 0).unwrap(), &Vector3::z()).unwrap();
        let tcp = tcp_pose(&cam, &Isometry3::identity());
        assert!((tcp.0[0] - 0.5).abs() < 1e-12 && (tcp.0[2] - 0.3).abs() < 1e-12);
        let k = PI / 2f64.sqrt();
        assert!(rot_close(&tcp, [k, k, 0.0]), "{tcp:?}");
    }

    #[test]
    fn pole_cell_of_azimuth_90_worked_by_hand() {
        // Cell (e 90°, a 90°): image up (0, −1, 0): y = (0,1,0), x = y × z = (−1,0,0).
        let cam = camera_pose(&hemi(), Cell::new(10, 5).unwrap(), &Vector3::z()).unwrap();
        let r = cam.rotation.to_rotation_matrix();
        let expect = Matrix3::new(-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0);
        assert!((r.matrix() - expect).norm() < 1e-12, "{r}");
    }

    #[test]
    fn side_cell_worked_by_hand() {
        // Cell (e 0°, a 90°): camera at (0.5, 0.3, 0) looking along −y, up +z:
        // z = (0,−1,0), y = (0,0,−1), x = y × z = (−1, 0, 0).
        let cam = camera_pose(&hemi(), Cell::new(0, 5).unwrap(), &Vector3::z()).unwrap();
        let r = cam.rotation.to_rotation_matrix();
        let expect = Matrix3::new(-1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0, 0.0);
        assert!((r.matrix() - expect).norm() < 1e-12, "{r}");
        assert!((cam.translation.vector - Vector3::new(0.5, 0.3, 0.0)).norm() < 1e-12);
    }

    /// A camera 0.1 m along the flange's z, rotated 90° about the flange's z.
    fn hand_eye() -> Isometry3<f64> {
        HandEye {
            translation: [0.0, 0.0, 0.1],
            rotation: [0.0, 0.0, FRAC_PI_2],
        }
        .isometry()
        .unwrap()
    }

    #[test]
    fn hand_eye_offset_worked_by_hand() {
        let cam = camera_pose(&hemi(), Cell::new(0, 0).unwrap(), &Vector3::z()).unwrap();
        let tcp = tcp_pose(&cam, &hand_eye());
        // The flange's z equals the camera's z = (−1,0,0): the TCP sits 0.1 m behind, at x = 0.9.
        assert!(
            (tcp.0[0] - 0.9).abs() < 1e-12 && tcp.0[1].abs() < 1e-12,
            "{tcp:?}"
        );
    }

    #[test]
    fn the_camera_of_a_tcp_pose_is_the_camera_it_was_made_from() {
        let cam = camera_pose(&hemi(), Cell::new(0, 0).unwrap(), &Vector3::z()).unwrap();
        let back = camera_from_tcp(&tcp_pose(&cam, &hand_eye()), &hand_eye());
        assert!((back.translation.vector - cam.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&cam.rotation) < 1e-12);
    }

    #[test]
    fn a_zero_up_vector_is_an_error() {
        assert!(camera_pose(&hemi(), Cell::new(1, 1).unwrap(), &Vector3::zeros()).is_err());
    }

    #[test]
    fn a_non_finite_up_vector_is_an_error() {
        let nan = Vector3::new(f64::NAN, 0.0, 1.0);
        assert!(camera_pose(&hemi(), Cell::new(1, 1).unwrap(), &nan).is_err());
    }

    #[test]
    fn a_non_finite_hand_eye_transform_is_an_error() {
        let he = HandEye {
            translation: [f64::INFINITY, 0.0, 0.0],
            rotation: [0.0; 3],
        };
        assert!(he.isometry().is_err());
    }

    proptest! {
        #[test]
        fn every_cell_looks_at_the_centre_without_roll(
            index in 0usize..220, r in 0.05f64..2.0, cx in -1.0f64..1.0, cy in -1.0f64..1.0,
        ) {
            let h = Hemisphere::new(r, Vector3::new(cx, cy, 0.1)).unwrap();
            let cell = Cell::from_index(index).unwrap();
            let cam = camera_pose(&h, cell, &Vector3::z()).unwrap();
            let axis = cam.rotation * Vector3::z();
            let to_centre = (h.centre - cam.translation.vector).normalize();
            prop_assert!((axis - to_centre).norm() < 1e-9);
            // No roll: the image x axis is horizontal (except at the pole where it still is).
            let x = cam.rotation * Vector3::x();
            prop_assert!(x.z.abs() < 1e-9, "{x}");
            // Image up has a non-negative world-z component.
            let up = cam.rotation * -Vector3::y();
            prop_assert!(up.z >= -1e-12);
            // Right-handed, orthonormal.
            let m = cam.rotation.to_rotation_matrix();
            prop_assert!((m.matrix().determinant() - 1.0).abs() < 1e-9);
        }

        #[test]
        fn pose_rotation_vector_round_trip(
            t in proptest::array::uniform3(-2.0f64..2.0),
            axis in proptest::array::uniform3(-1.0f64..1.0),
            angle in 0.0f64..PI,
            he_t in proptest::array::uniform3(-0.2f64..0.2),
            he_r in proptest::array::uniform3(-3.0f64..3.0),
        ) {
            let axis = Vector3::from(axis);
            prop_assume!(axis.norm() > 1e-3);
            let iso = Isometry3::from_parts(
                Translation3::from(Vector3::from(t)),
                UnitQuaternion::from_scaled_axis(axis.normalize() * angle),
            );
            let tcp = isometry_to_tcp(&iso);
            let rv = Vector3::new(tcp.0[3], tcp.0[4], tcp.0[5]);
            prop_assert!(rv.norm() <= PI + 1e-9);
            let back = tcp_to_isometry(&tcp);
            prop_assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
            prop_assert!(back.rotation.angle_to(&iso.rotation) < 1e-9);
            // Through the hand-eye transform and back.
            let he = HandEye { translation: he_t, rotation: he_r }.isometry().unwrap();
            let cam = camera_from_tcp(&tcp, &he);
            let tcp2 = tcp_pose(&cam, &he);
            let (d, a) = pose_distance(&tcp, &tcp2);
            prop_assert!(d < 1e-9 && a < 1e-9, "{d} {a}");
        }
    }
}
