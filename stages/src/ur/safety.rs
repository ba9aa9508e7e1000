//! What a command must satisfy before it is sent: finite numbers, inside the workspace box and
//! the hemisphere band, speed and acceleration within the limits, and a sequence number never
//! executed before. [`CommandGate`] is the only way the driver gets a script line to send.

use super::urscript::MoveCommand;
use super::{MoveKind, UrConfig};
use crate::pose::TcpPose;
use crate::robot::ArmError;
use serde::{Deserialize, Serialize};

/// A spherical shell around the object the TCP must stay in, above a height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceBand {
    /// Centre of the shell (the object), base frame, metres.
    pub centre: [f64; 3],
    /// Smallest TCP distance from the centre, metres.
    pub min_radius: f64,
    /// Largest TCP distance from the centre, metres.
    pub max_radius: f64,
    /// Lowest TCP height relative to the centre, metres (negative: below it).
    pub min_height: f64,
}

/// Where the TCP may go: an axis-aligned box in the base frame and, optionally, a band.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace {
    /// Lower corner of the box, metres.
    pub box_min: [f64; 3],
    /// Upper corner of the box, metres.
    pub box_max: [f64; 3],
    /// The hemisphere band, if any.
    #[serde(default)]
    pub band: Option<WorkspaceBand>,
}

impl Workspace {
    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let all = self.box_min.iter().chain(self.box_max.iter());
        if !all.clone().all(|v| v.is_finite()) {
            return Err("workspace.box_min/box_max must be finite".into());
        }
        if (0..3).any(|i| self.box_min[i] >= self.box_max[i]) {
            return Err(format!(
                "workspace.box_min {:?} must be below box_max {:?} on every axis",
                self.box_min, self.box_max
            ));
        }
        if let Some(b) = &self.band {
            let finite = b.centre.iter().all(|v| v.is_finite())
                && b.min_radius.is_finite()
                && b.max_radius.is_finite()
                && b.min_height.is_finite();
            if !finite || b.min_radius < 0.0 || b.min_radius >= b.max_radius {
                return Err(format!(
                    "workspace.band needs finite numbers and 0 <= min_radius < max_radius, got {b:?}"
                ));
            }
        }
        Ok(())
    }

    /// Whether a position is inside; `Err` says why not.
    pub fn contains(&self, p: [f64; 3]) -> Result<(), String> {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(format!("position {p:?} is not finite"));
        }
        for i in 0..3 {
            if p[i] < self.box_min[i] || p[i] > self.box_max[i] {
                return Err(format!(
                    "position {p:?} is outside the box {:?}..{:?}",
                    self.box_min, self.box_max
                ));
            }
        }
        if let Some(b) = &self.band {
            let d = [p[0] - b.centre[0], p[1] - b.centre[1], p[2] - b.centre[2]];
            let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if r < b.min_radius || r > b.max_radius {
                return Err(format!(
                    "position {p:?} is {r:.4} m from the object, outside [{}, {}]",
                    b.min_radius, b.max_radius
                ));
            }
            if d[2] < b.min_height {
                return Err(format!(
                    "position {p:?} is {:.4} m below the object's height, lowest allowed {}",
                    -d[2], -b.min_height
                ));
            }
        }
        Ok(())
    }
}

/// Speed and acceleration limits, in the move kind's units (m/s and m/s² for movel, rad/s
/// and rad/s² for movej).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Highest commanded speed.
    pub max_speed: f64,
    /// Highest commanded acceleration.
    pub max_acceleration: f64,
}

impl Limits {
    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("limits.max_speed", self.max_speed),
            ("limits.max_acceleration", self.max_acceleration),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be positive and finite, got {v}"));
            }
        }
        Ok(())
    }
}

/// Turns targets into validated move commands; remembers the last sequence number admitted.
#[derive(Debug, Clone)]
pub struct CommandGate {
    workspace: Workspace,
    limits: Limits,
    kind: MoveKind,
    acceleration: f64,
    speed: f64,
    last_seq: u64,
}

impl CommandGate {
    /// A gate for a (validated) configuration.
    pub fn new(config: &UrConfig) -> Result<Self, ArmError> {
        config.validate().map_err(ArmError::Refused)?;
        Ok(CommandGate {
            workspace: config.workspace,
            limits: config.limits,
            kind: config.move_kind,
            acceleration: config.acceleration,
            speed: config.speed,
            last_seq: 0,
        })
    }

    /// The highest sequence number admitted so far (0: none).
    pub fn last_seq(&self) -> u64 {
        self.last_seq
    }

    /// Checks a target without admitting it.
    pub fn check(&self, target: &TcpPose, seq: u64) -> Result<MoveCommand, ArmError> {
        if seq == 0 || seq <= self.last_seq {
            return Err(ArmError::Refused(format!(
                "command seq {seq} is not newer than the last executed seq {}",
                self.last_seq
            )));
        }
        if !target.0.iter().all(|v| v.is_finite()) {
            return Err(ArmError::Refused(format!(
                "target {:?} has a non-finite number",
                target.0
            )));
        }
        // Everything below is checked on the numbers exactly as they will be sent.
        let cmd = MoveCommand {
            kind: self.kind,
            pose: *target,
            acceleration: self.acceleration,
            speed: self.speed,
        }
        .rounded()?;
        let p = cmd.pose.0;
        let angle = (p[3] * p[3] + p[4] * p[4] + p[5] * p[5]).sqrt();
        if angle > 2.0 * std::f64::consts::PI {
            return Err(ArmError::Refused(format!(
                "rotation vector {:?} is longer than 2π",
                &p[3..]
            )));
        }
        self.workspace
            .contains([p[0], p[1], p[2]])
            .map_err(ArmError::Refused)?;
        let ok = |v: f64, max: f64| v.is_finite() && v > 0.0 && v <= max;
        if !ok(cmd.speed, self.limits.max_speed) {
            return Err(ArmError::Refused(format!(
                "speed {} is over the limit {} (or not positive)",
                cmd.speed, self.limits.max_speed
            )));
        }
        if !ok(cmd.acceleration, self.limits.max_acceleration) {
            return Err(ArmError::Refused(format!(
                "acceleration {} is over the limit {} (or not positive)",
                cmd.acceleration, self.limits.max_acceleration
            )));
        }
        Ok(cmd)
    }

    /// Checks a target and, when it passes, consumes `seq` and returns the script line to send
    /// (exactly one line per move).
    pub fn admit(&mut self, target: &TcpPose, seq: u64) -> Result<String, ArmError> {
        let cmd = self.check(target, seq)?;
        let line = cmd.to_script()?;
        self.last_seq = seq;
        Ok(line)
    }

    /// The script of the last admitted move again, for a move a protective stop interrupted
    /// and the client cleared: only that sequence number, checked as it was.
    pub fn readmit(&mut self, target: &TcpPose, seq: u64) -> Result<String, ArmError> {
        if seq == 0 || seq != self.last_seq {
            return Err(ArmError::Refused(format!(
                "only the last admitted move (seq {}) may be sent again, not seq {seq}",
                self.last_seq
            )));
        }
        self.last_seq = seq - 1;
        let line = self.admit(target, seq);
        self.last_seq = seq;
        line
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::domain::{Cell, Hemisphere};
    use crate::pose::{camera_pose, tcp_pose};
    fn config() -> UrConfig {
        UrConfig::example()
    }
    use crate::ur::urscript::parse_move;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    fn gate() -> CommandGate {
        CommandGate::new(&config()).unwrap()
    }

    /// A pose inside the example's workspace.
    const OK: TcpPose = TcpPose([0.8, 0.0, 0.1, 0.0, 3.0, 0.0]);

    /// The error of a gate that admitted nothing yet on `pose`.
    fn refusal(pose: [f64; 6]) -> String {
        gate().admit(&TcpPose(pose), 1).unwrap_err().to_string()
    }

    #[test]
    fn only_the_last_admitted_move_may_be_sent_again() {
        let mut gate = CommandGate::new(&config()).unwrap();
        let target = TcpPose([0.5, 0.0, 0.4, 0.0, std::f64::consts::PI, 0.0]);
        let line = gate.admit(&target, 3).unwrap();
        assert_eq!(gate.readmit(&target, 3).unwrap(), line);
        assert_eq!(gate.last_seq(), 3);
        assert!(gate.readmit(&target, 2).is_err());
        assert!(gate.admit(&target, 3).is_err(), "still no replay");
    }

    #[test]
    fn a_pose_in_the_workspace_is_admitted() {
        let mut g = gate();
        assert!(g.admit(&OK, 1).is_ok());
        assert_eq!(g.last_seq(), 1);
    }

    #[test]
    fn a_repeated_sequence_number_is_refused() {
        let mut g = gate();
        g.admit(&OK, 1).unwrap();
        assert!(matches!(g.admit(&OK, 1), Err(ArmError::Refused(_))));
    }

    #[test]
    fn an_older_sequence_number_is_refused() {
        let mut g = gate();
        g.admit(&OK, 1).unwrap();
        assert!(matches!(g.admit(&OK, 0), Err(ArmError::Refused(_))));
    }

    #[test]
    fn a_refused_pose_does_not_advance_the_sequence() {
        let mut g = gate();
        g.admit(&OK, 1).unwrap();
        assert!(
            g.admit(&TcpPose([1.5, 0.0, 0.1, 0.0, 0.0, 0.0]), 2)
                .is_err()
        );
        assert_eq!(g.last_seq(), 1);
        assert!(g.admit(&OK, 9).is_ok(), "a later number after a gap");
        assert_eq!(g.last_seq(), 9);
    }

    #[test]
    fn a_pose_outside_the_workspace_is_refused_saying_where() {
        for (pose, says) in [
            ([1.5, 0.0, 0.1, 0.0, 0.0, 0.0], "box"),
            ([0.55, 0.0, 0.1, 0.0, 0.0, 0.0], "object"),
            ([0.5, 0.4, 0.0, 0.0, 0.0, 0.0], "below"),
        ] {
            let e = refusal(pose);
            assert!(e.contains(says), "{says}: {e}");
        }
    }

    #[test]
    fn a_non_finite_pose_is_refused() {
        assert!(
            gate()
                .admit(&TcpPose([0.8, 0.0, f64::NAN, 0.0, 0.0, 0.0]), 1)
                .is_err()
        );
    }

    fn arb_pose() -> impl Strategy<Value = TcpPose> {
        proptest::array::uniform6(prop_oneof![
            4 => -2.0f64..2.0,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => any::<f64>(),
        ])
        .prop_map(TcpPose)
    }

    proptest! {
        /// A config whose speed or acceleration is over its limits gets no gate.
        #[test]
        fn a_config_over_its_limits_is_refused(
            over_speed in any::<bool>(),
            excess in 1e-6f64..1.0,
        ) {
            let mut cfg = config();
            if over_speed {
                cfg.speed = cfg.limits.max_speed + excess;
            } else {
                cfg.acceleration = cfg.limits.max_acceleration + excess;
            }
            prop_assert!(CommandGate::new(&cfg).is_err());
        }

        /// No sequence of planner outputs (arbitrary hemispheres, cells, raw poses, sequence
        /// numbers) gets a script line out of the gate that leaves the workspace or the limits.
        #[test]
        fn no_planner_output_escapes_the_workspace(
            steps in proptest::collection::vec(
                (0usize..220, 0.05f64..1.0, proptest::array::uniform3(-1.0f64..1.0),
                 arb_pose(), any::<bool>(), 0u64..40),
                1..30),
            speed in 0.01f64..=config().limits.max_speed,
            accel in 0.01f64..=config().limits.max_acceleration,
        ) {
            let mut cfg = config();
            cfg.speed = speed;
            cfg.acceleration = accel;
            let mut gate = CommandGate::new(&cfg).unwrap();
            let mut sent_seqs = Vec::new();
            for (index, r, c, raw, from_grid, seq) in steps {
                let target = if from_grid {
                    let h = Hemisphere::new(r, Vector3::from(c)).unwrap();
                    let cam = camera_pose(&h, Cell::from_index(index).unwrap(), &Vector3::z()).unwrap();
                    tcp_pose(&cam, &nalgebra::Isometry3::identity())
                } else {
                    raw
                };
                if let Ok(line) = gate.admit(&target, seq) {
                    let m = parse_move(&line).expect("the gate emits parseable script");
                    prop_assert!(cfg.workspace.contains([m.pose.0[0], m.pose.0[1], m.pose.0[2]]).is_ok(),
                        "{line}");
                    prop_assert!(m.speed <= cfg.limits.max_speed && m.speed > 0.0);
                    prop_assert!(m.acceleration <= cfg.limits.max_acceleration && m.acceleration > 0.0);
                    prop_assert!(!sent_seqs.contains(&seq));
                    prop_assert!(sent_seqs.last().is_none_or(|l| seq > *l));
                    sent_seqs.push(seq);
                    prop_assert_eq!(line.matches('\n').count(), 1);
                }
            }
        }
    }
}
