//! The simulated robot behind the mock controller: robot and safety modes and motion along a
//! trapezoidal velocity profile (linear interpolation of position, slerp of orientation).
//! Pure: time is passed in (seconds since the controller started).
//!
//! Path length: for `movel` the profile runs over `max(linear distance, 0.1 m/rad × angle)` in
//! metres at the commanded m/s and m/s²; for `movej` (no inverse kinematics here) over
//! `max(linear distance / 0.5 m/rad, angle)` in radians at the commanded rad/s and rad/s².
//! `actual_q` is not kinematics: it is a smooth placeholder derived from the pose.

use aod_stages::pose::TcpPose;
use aod_stages::pose::{isometry_to_tcp, tcp_to_isometry};
use aod_stages::ur::urscript::MoveCommand;
use aod_stages::ur::{MoveKind, RobotMode};
use nalgebra::{Isometry3, Translation3, Vector3};

/// A trapezoidal (or, for short moves, triangular) velocity profile over a path length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    /// Path length.
    pub distance: f64,
    /// Cruise speed actually reached.
    pub peak: f64,
    /// Acceleration.
    pub accel: f64,
    /// Duration of the acceleration (and of the deceleration) phase.
    pub t_accel: f64,
    /// Duration of the cruise phase.
    pub t_cruise: f64,
}

impl Trapezoid {
    /// The profile for `distance` at speed `v` and acceleration `a` (both positive).
    pub fn new(distance: f64, v: f64, a: f64) -> Self {
        let distance = distance.max(0.0);
        if distance <= v * v / a {
            let t_accel = (distance / a).sqrt();
            Trapezoid {
                distance,
                peak: a * t_accel,
                accel: a,
                t_accel,
                t_cruise: 0.0,
            }
        } else {
            Trapezoid {
                distance,
                peak: v,
                accel: a,
                t_accel: v / a,
                t_cruise: (distance - v * v / a) / v,
            }
        }
    }

    /// Total duration.
    pub fn duration(&self) -> f64 {
        2.0 * self.t_accel + self.t_cruise
    }

    /// Distance covered at time `t` (clamped to the profile).
    pub fn position(&self, t: f64) -> f64 {
        let (ta, tc) = (self.t_accel, self.t_cruise);
        let t = t.clamp(0.0, self.duration());
        let s = if t < ta {
            0.5 * self.accel * t * t
        } else if t < ta + tc {
            0.5 * self.accel * ta * ta + self.peak * (t - ta)
        } else {
            let td = self.duration() - t;
            self.distance - 0.5 * self.accel * td * td
        };
        s.clamp(0.0, self.distance)
    }

    /// Speed at time `t`.
    pub fn velocity(&self, t: f64) -> f64 {
        let (ta, tc) = (self.t_accel, self.t_cruise);
        if t <= 0.0 || t >= self.duration() {
            0.0
        } else if t < ta {
            self.accel * t
        } else if t < ta + tc {
            self.peak
        } else {
            self.accel * (self.duration() - t)
        }
    }
}

/// A move in progress.
#[derive(Debug, Clone, Copy)]
struct Motion {
    from: Isometry3<f64>,
    to: Isometry3<f64>,
    profile: Trapezoid,
    started: f64,
    /// Linear distance and rotation angle per unit of path.
    lin_per_path: f64,
    ang_per_path: f64,
}

/// Runtime (program) state codes as RTDE reports them.
pub mod runtime {
    /// Stopped.
    pub const STOPPED: u32 = 1;
    /// Playing.
    pub const PLAYING: u32 = 2;
}

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct RobotSim {
    /// Robot mode.
    pub robot_mode: RobotMode,
    /// Safety status code (1 normal, 3 protective stop, ...).
    pub safety: i32,
    /// Whether the pendant is in remote control.
    pub remote_control: bool,
    /// Motion time multiplier (1 normal; > 1 slow motion).
    pub slow_factor: f64,
    /// When the current safety stop began (controller seconds).
    pub safety_since: f64,
    pose: Isometry3<f64>,
    motion: Option<Motion>,
    /// Mode changes still to come, in time order: (mode, controller seconds).
    pending_modes: Vec<(RobotMode, f64)>,
}

/// What the robot looks like at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot {
    /// Seconds since the controller started.
    pub timestamp: f64,
    /// The actual TCP pose.
    pub pose: TcpPose,
    /// The target TCP pose (the actual pose at rest).
    pub target: TcpPose,
    /// TCP speed: linear (m/s) and angular (rad/s).
    pub speed: [f64; 6],
    /// Placeholder joint positions.
    pub q: [f64; 6],
    /// Placeholder joint velocities (the time derivative of `q`).
    pub qd: [f64; 6],
    /// Placeholder joint positions of the target.
    pub target_q: [f64; 6],
    /// Robot mode.
    pub robot_mode: RobotMode,
    /// Safety status code.
    pub safety: i32,
    /// Runtime state code.
    pub runtime_state: u32,
}

impl Default for Snapshot {
    fn default() -> Self {
        Snapshot {
            timestamp: 0.0,
            pose: TcpPose::default(),
            target: TcpPose::default(),
            speed: [0.0; 6],
            q: [0.0; 6],
            qd: [0.0; 6],
            target_q: [0.0; 6],
            robot_mode: RobotMode::PowerOff,
            safety: 1,
            runtime_state: runtime::STOPPED,
        }
    }
}

fn fake_q(p: &TcpPose) -> [f64; 6] {
    let [x, y, z, rx, ry, rz] = p.0;
    [
        y.atan2(x),
        -1.2 - 0.5 * z,
        1.5 - 0.3 * x.hypot(y),
        -1.5 + 0.2 * rx,
        -1.57 + 0.2 * ry,
        0.2 * rz,
    ]
}

impl RobotSim {
    /// A robot at rest at `pose` in `mode`.
    pub fn new(pose: TcpPose, mode: RobotMode, remote_control: bool) -> Self {
        RobotSim {
            robot_mode: mode,
            safety: 1,
            remote_control,
            slow_factor: 1.0,
            safety_since: 0.0,
            pose: tcp_to_isometry(&pose),
            motion: None,
            pending_modes: Vec::new(),
        }
    }

    /// Applies what has happened by `now` (finished moves, delayed mode changes).
    pub fn advance(&mut self, now: f64) {
        let due = self
            .pending_modes
            .iter()
            .take_while(|(_, at)| now >= *at)
            .count();
        for (mode, _) in self.pending_modes.drain(..due) {
            self.robot_mode = mode;
        }
        if let Some(m) = self.motion
            && now - m.started >= m.profile.duration()
        {
            self.pose = m.to;
            self.motion = None;
        }
    }

    /// Enters `mode` now and then each of `then` in turn, `step` seconds apart (what a
    /// controller does between `power on` and IDLE, or `brake release` and RUNNING). Replaces
    /// any change still to come.
    pub fn transition(&mut self, mode: RobotMode, then: &[RobotMode], now: f64, step: f64) {
        self.robot_mode = mode;
        self.pending_modes = then
            .iter()
            .enumerate()
            .map(|(i, m)| (*m, now + step * (i + 1) as f64))
            .collect();
    }

    /// Whether a mode change is still to come.
    pub fn is_changing_mode(&self) -> bool {
        !self.pending_modes.is_empty()
    }

    /// Powers off at once: halts, drops any mode change still to come.
    pub fn power_off(&mut self, now: f64) {
        self.halt(now);
        self.pending_modes.clear();
        self.robot_mode = RobotMode::PowerOff;
    }

    fn interpolate(&self, now: f64) -> (Isometry3<f64>, [f64; 6]) {
        let Some(m) = self.motion else {
            return (self.pose, [0.0; 6]);
        };
        let t = now - m.started;
        let d = m.profile.distance;
        let frac = if d > 0.0 {
            m.profile.position(t) / d
        } else {
            1.0
        };
        let pos = m
            .from
            .translation
            .vector
            .lerp(&m.to.translation.vector, frac);
        let rot = m.from.rotation.slerp(&m.to.rotation, frac);
        let v = m.profile.velocity(t);
        let dir = (m.to.translation.vector - m.from.translation.vector)
            .try_normalize(1e-12)
            .unwrap_or_else(Vector3::zeros);
        let axis = (m.to.rotation * m.from.rotation.inverse())
            .axis()
            .map_or_else(Vector3::zeros, |a| a.into_inner());
        let lin = dir * v * m.lin_per_path;
        let ang = axis * v * m.ang_per_path;
        (
            Isometry3::from_parts(Translation3::from(pos), rot),
            [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z],
        )
    }

    /// The robot at `now` (call [`RobotSim::advance`] first).
    pub fn snapshot(&self, now: f64) -> Snapshot {
        let (pose, speed) = self.interpolate(now);
        let pose = isometry_to_tcp(&pose);
        let target = self.motion.map_or(pose, |m| isometry_to_tcp(&m.to));
        let q = fake_q(&pose);
        // The joint velocity of the placeholder joints: a forward difference over 1 ms.
        let qd = if self.motion.is_some() {
            let h = 1e-3;
            let ahead = fake_q(&isometry_to_tcp(&self.interpolate(now + h).0));
            std::array::from_fn(|i| (ahead[i] - q[i]) / h)
        } else {
            [0.0; 6]
        };
        Snapshot {
            timestamp: now,
            pose,
            target,
            speed,
            q,
            qd,
            target_q: fake_q(&target),
            robot_mode: self.robot_mode,
            safety: self.safety,
            runtime_state: if self.motion.is_some() {
                runtime::PLAYING
            } else {
                runtime::STOPPED
            },
        }
    }

    /// Whether a move is in progress.
    pub fn is_moving(&self) -> bool {
        self.motion.is_some()
    }

    /// Starts a move (replacing the one in progress, as a new script replaces the running
    /// program); an error says why the controller would not run it.
    pub fn start_move(&mut self, cmd: &MoveCommand, now: f64) -> Result<(), String> {
        if !self.remote_control {
            return Err("robot is in local control".into());
        }
        if self.robot_mode != RobotMode::Running {
            return Err(format!("robot mode is {}", self.robot_mode.name()));
        }
        if self.safety != 1 && self.safety != 2 {
            return Err(format!("safety status {}", self.safety));
        }
        let (current, _) = self.interpolate(now);
        let to = tcp_to_isometry(&cmd.pose);
        let lin = (to.translation.vector - current.translation.vector).norm();
        let ang = current.rotation.angle_to(&to.rotation);
        let path = match cmd.kind {
            MoveKind::Movel => lin.max(0.1 * ang),
            MoveKind::Movej => (lin / 0.5).max(ang),
        };
        let f = self.slow_factor.max(1e-3);
        let profile = Trapezoid::new(path, cmd.speed / f, cmd.acceleration / (f * f));
        let per = |x: f64| if path > 0.0 { x / path } else { 0.0 };
        self.pose = current;
        self.motion = Some(Motion {
            from: current,
            to,
            profile,
            started: now,
            lin_per_path: per(lin),
            ang_per_path: per(ang),
        });
        Ok(())
    }

    /// Stops where the robot is now.
    pub fn halt(&mut self, now: f64) {
        let (current, _) = self.interpolate(now);
        self.pose = current;
        self.motion = None;
    }

    /// A protective stop (or another safety stop with `code`): the robot halts.
    pub fn safety_stop(&mut self, code: i32, now: f64) {
        self.halt(now);
        self.safety = code;
        self.safety_since = now;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn trapezoid_by_hand() {
        // 1 m at 0.5 m/s, 1 m/s²: 0.5 s accelerating (0.125 m), 1.5 s cruising, 0.5 s braking.
        let p = Trapezoid::new(1.0, 0.5, 1.0);
        assert!((p.duration() - 2.5).abs() < 1e-12);
        assert!((p.position(0.5) - 0.125).abs() < 1e-12);
        assert!((p.position(2.0) - 0.875).abs() < 1e-12);
        assert!((p.position(9.0) - 1.0).abs() < 1e-12);
        assert_eq!(p.velocity(1.0), 0.5);
        // Triangular: 0.1 m at 1 m/s, 1 m/s²: peak sqrt(0.1).
        let p = Trapezoid::new(0.1, 1.0, 1.0);
        assert!((p.duration() - 2.0 * 0.1f64.sqrt()).abs() < 1e-12);
        assert!((p.peak - 0.1f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn move_runs_to_the_target_and_stops_on_protective_stop() {
        let mut sim = RobotSim::new(
            TcpPose([0.5, 0.0, 0.3, 0.0, 3.1, 0.0]),
            RobotMode::Running,
            true,
        );
        let cmd = MoveCommand {
            kind: MoveKind::Movel,
            pose: TcpPose([0.7, 0.0, 0.3, 0.0, 3.1, 0.0]),
            acceleration: 1.0,
            speed: 0.5,
        };
        sim.start_move(&cmd, 0.0).unwrap();
        let mid = sim.snapshot(0.35);
        assert!(mid.pose.0[0] > 0.5 && mid.pose.0[0] < 0.7);
        assert!(mid.speed[0] > 0.0);
        sim.advance(10.0);
        let end = sim.snapshot(10.0);
        assert!((end.pose.0[0] - 0.7).abs() < 1e-12);
        assert_eq!(end.speed, [0.0; 6]);
        sim.start_move(
            &MoveCommand {
                pose: TcpPose([0.5, 0.0, 0.3, 0.0, 3.1, 0.0]),
                ..cmd
            },
            10.0,
        )
        .unwrap();
        sim.safety_stop(3, 10.2);
        let stopped = sim.snapshot(11.0);
        assert!(stopped.pose.0[0] < 0.7 && stopped.pose.0[0] > 0.5);
        assert!(sim.start_move(&cmd, 11.0).is_err());
    }

    proptest! {
        #[test]
        fn profile_is_monotone_and_bounded(d in 0.0f64..3.0, v in 0.01f64..2.0, a in 0.01f64..5.0, ts in proptest::collection::vec(0.0f64..100.0, 2..20)) {
            let p = Trapezoid::new(d, v, a);
            let mut ts = ts;
            ts.sort_by(f64::total_cmp);
            let mut last = 0.0;
            for t in ts {
                let s = p.position(t);
                prop_assert!(s >= last - 1e-12 && s <= d + 1e-12);
                prop_assert!(p.velocity(t) <= v + 1e-12);
                last = s;
            }
            prop_assert!((p.position(p.duration() + 1.0) - d).abs() < 1e-9);
        }
    }
}
