//! The arm stage: validates each command, drives an [`ArmDriver`] to its TCP pose, and
//! reports once the arm has settled there. It only moves on a fresh, validated command; on a
//! stop, a stale command or a safety stop it holds.

use crate::domain::{Cell, Hemisphere};
use crate::pose::TcpPose;
use crate::robot::{ArmDriver, ArmError, ArmStatus};
use crate::stage::{Sequence, StopReason};
use nalgebra::{Isometry3, Vector3};

/// The TCP pose that puts the camera at `cell`, facing the hemisphere's centre, with the
/// image's up towards `+z` (see [`crate::pose`] for the conventions); `hand_eye` is the
/// camera's pose in the TCP frame.
pub fn viewpoint_pose(hemisphere: &Hemisphere, cell: Cell, hand_eye: &Isometry3<f64>) -> TcpPose {
    match crate::pose::camera_pose(hemisphere, cell, &Vector3::z()) {
        Ok(camera) => crate::pose::tcp_pose(&camera, hand_eye),
        // A valid hemisphere always gives a finite pose; keep the position at least.
        Err(_) => {
            let p = hemisphere.position(cell);
            TcpPose([p.x, p.y, p.z, 0.0, 0.0, 0.0])
        }
    }
}

/// What the stage did with a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandOutcome {
    /// The arm is moving to the target.
    Moving,
    /// The command ended the run: the arm holds where it is.
    Held,
}

/// The workspace the arm stage accepts targets in: a spherical shell around the object that
/// the camera's optical centre (the TCP pose times the hand–eye transform) must lie in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// The object (the hemisphere's centre), base frame.
    pub centre: Vector3<f64>,
    /// The smallest allowed distance of the camera from the centre.
    pub min_distance: f64,
    /// The largest allowed distance of the camera from the centre.
    pub max_distance: f64,
    /// The lowest allowed camera height (base z).
    pub min_z: f64,
    /// The camera's pose in the TCP frame (*camera → TCP*): a target is a TCP pose, the shell
    /// is where the camera goes.
    pub hand_eye: Isometry3<f64>,
}

impl Workspace {
    /// The shell `radius ± tolerance` around the hemisphere's centre, above `centre.z − tolerance`,
    /// for a camera mounted at `hand_eye` on the flange.
    pub fn around(hemisphere: &Hemisphere, tolerance: f64, hand_eye: Isometry3<f64>) -> Self {
        Workspace {
            centre: hemisphere.centre,
            min_distance: hemisphere.radius - tolerance,
            max_distance: hemisphere.radius + tolerance,
            min_z: hemisphere.centre.z - tolerance,
            hand_eye,
        }
    }

    /// Checks a target TCP pose; the error says what is wrong.
    pub fn check(&self, target: &TcpPose) -> Result<(), ArmError> {
        if !target.0.iter().all(|v| v.is_finite()) {
            return Err(ArmError::Refused(format!(
                "non-finite target {:?}",
                target.0
            )));
        }
        let p = crate::pose::camera_from_tcp(target, &self.hand_eye)
            .translation
            .vector;
        let d = (p - self.centre).norm();
        if d < self.min_distance || d > self.max_distance {
            return Err(ArmError::Refused(format!(
                "target puts the camera at {p:?}, {d:.4} from the object, outside [{:.4}, {:.4}]",
                self.min_distance, self.max_distance
            )));
        }
        if p.z < self.min_z {
            return Err(ArmError::Refused(format!(
                "target puts the camera at z {:.4}, below {:.4}",
                p.z, self.min_z
            )));
        }
        Ok(())
    }
}

/// The arm stage.
pub struct ArmStage {
    driver: Box<dyn ArmDriver>,
    workspace: Workspace,
    seq: Sequence,
    /// A command accepted but not yet sent to the driver: the next [`ArmStage::poll`] sends
    /// it, so that whoever drives the stage can checkpoint the acceptance first.
    pending: Option<(u64, TcpPose)>,
    moving: Option<u64>,
    announced_initial: bool,
    held: bool,
    moves: u64,
    /// The move in progress was cancelled by a lost connection or stale data.
    interrupted: bool,
    /// Consecutive fresh polls at the same pose since the interruption.
    still: (Option<TcpPose>, u32),
    /// Moves cancelled by a lost connection (never re-sent).
    interrupted_moves: u64,
    /// The last command whose move completed.
    completed: u64,
    /// The last command accepted for motion (sequence number, target).
    accepted: Option<(u64, TcpPose)>,
    /// The safety stop the robot reported last, until it allows motion again.
    safety_stop: Option<crate::robot::SafetyStatus>,
    /// Whether the driver is clearing a protective stop now.
    clearing: bool,
    /// Protective stops the driver began to clear.
    clearings_started: u64,
}

/// Fresh polls at one pose after a lost connection before the arm counts as standing still.
const STILL_POLLS: u32 = 3;

impl ArmStage {
    /// An arm stage over a driver.
    pub fn new(driver: Box<dyn ArmDriver>, workspace: Workspace) -> Self {
        ArmStage {
            driver,
            workspace,
            seq: Sequence::default(),
            pending: None,
            moving: None,
            announced_initial: false,
            held: false,
            moves: 0,
            interrupted: false,
            still: (None, 0),
            interrupted_moves: 0,
            completed: 0,
            accepted: None,
            safety_stop: None,
            clearing: false,
            clearings_started: 0,
        }
    }

    /// A stage restarted after it had accepted command `last_seq`: commands up to that
    /// number (replayed from the command service's history) are never executed again.
    pub fn resume(&mut self, last_seq: u64) {
        self.seq = Sequence::resumed(last_seq);
        self.completed = last_seq;
    }

    /// Whether command number `seq` is new (not a replay of one handled already).
    pub fn is_new(&self, seq: u64) -> bool {
        self.seq.is_new(seq)
    }

    /// The last command accepted for motion (sequence number, target): what a restarted
    /// stage must never execute again, and where a mock robot restarted with it stands.
    pub fn accepted(&self) -> Option<(u64, TcpPose)> {
        self.accepted
    }

    /// Handles command number `seq`: a stale number is refused, a stop holds, anything else
    /// is validated and accepted; the next [`ArmStage::poll`] sends it to the driver.
    pub fn command(
        &mut self,
        seq: u64,
        target: &TcpPose,
        stop: StopReason,
    ) -> Result<CommandOutcome, ArmError> {
        if !self.seq.is_new(seq) {
            return Err(ArmError::Refused(format!(
                "stale command {seq} (last was {})",
                self.seq.last()
            )));
        }
        if self.moving.is_some() {
            return Err(ArmError::Refused(format!(
                "command {seq} while still moving for {}",
                self.seq.last()
            )));
        }
        // Nothing is accepted for motion while the robot is in a safety stop.
        if let Some(s) = self.safety_stop
            && stop == StopReason::Continue
        {
            return Err(ArmError::SafetyStop(s));
        }
        self.seq.advance(seq);
        if stop != StopReason::Continue {
            self.held = true;
            return Ok(CommandOutcome::Held);
        }
        self.workspace.check(target)?;
        self.pending = Some((seq, *target));
        self.accepted = Some((seq, *target));
        self.moving = Some(seq);
        Ok(CommandOutcome::Moving)
    }

    /// Polls the driver. Returns the state once when the arm first stands still at start,
    /// and once each time it settles after a move; `None` otherwise.
    ///
    /// A lost connection (or stale state) during a move cancels the move in the driver,
    /// which never re-sends it. The stage then waits for fresh state after the reconnect,
    /// and once the arm stands still (the same pose over a few polls) reports where it
    /// actually is, settled, with `last_command_seq` left at the last command that completed:
    /// the loop carries on from the real pose, and the cancelled command is not re-sent.
    pub fn poll(&mut self) -> Result<Option<ArmStatus>, ArmError> {
        if let Some((seq, target)) = self.pending.take() {
            if let Err(e) = self.driver.move_to(&target, seq) {
                self.moving = None;
                return Err(e);
            }
            self.moves += 1;
        }
        let status = match self.driver.poll() {
            Ok(s) => s,
            Err(e @ (ArmError::Disconnected(_) | ArmError::Stale(_))) => {
                if self.moving.is_some() && !self.interrupted {
                    self.interrupted = true;
                    self.interrupted_moves += 1;
                    self.still = (None, 0);
                }
                return Err(e);
            }
            Err(ArmError::SafetyStop(s)) => {
                self.moving = None;
                self.safety_stop = Some(s);
                return Err(ArmError::SafetyStop(s));
            }
            Err(e) => return Err(e),
        };
        if self.interrupted && self.moving.is_some() && status.safety.allows_motion() {
            let same = self.still.0.is_some_and(|p| {
                p.0.iter()
                    .zip(status.pose.0.iter())
                    .all(|(a, b)| (a - b).abs() <= 1e-9)
            });
            self.still = (Some(status.pose), if same { self.still.1 + 1 } else { 1 });
            if self.still.1 < STILL_POLLS {
                return Ok(None);
            }
            self.moving = None;
            self.interrupted = false;
            return Ok(Some(ArmStatus {
                settled: true,
                last_command_seq: self.completed,
                ..status
            }));
        }
        // A protective stop the driver clears by itself: the move stays in progress (the
        // driver sends it again once cleared), and the run goes on.
        if status.safety == crate::robot::SafetyStatus::Clearing {
            if !self.clearing {
                self.clearing = true;
                self.clearings_started += 1;
            }
            return Ok(None);
        }
        self.clearing = false;
        if !status.safety.allows_motion() {
            self.moving = None;
            self.safety_stop = Some(status.safety);
            return Err(ArmError::SafetyStop(status.safety));
        }
        self.safety_stop = None;
        if !status.settled {
            return Ok(None);
        }
        match self.moving {
            Some(seq) if status.last_command_seq >= seq => {
                self.moving = None;
                self.completed = seq;
                Ok(Some(status))
            }
            Some(_) => Ok(None),
            None if !self.announced_initial => {
                self.announced_initial = true;
                // A resumed stage's robot stands where the last accepted command took it.
                Ok(Some(ArmStatus {
                    last_command_seq: status.last_command_seq.max(self.completed),
                    ..status
                }))
            }
            None => Ok(None),
        }
    }

    /// Whether a move is in progress (the host polls while it is).
    pub fn is_moving(&self) -> bool {
        self.moving.is_some()
    }

    /// Whether a stop command ended the run.
    pub fn is_held(&self) -> bool {
        self.held
    }

    /// The last command's sequence number.
    pub fn last_seq(&self) -> u64 {
        self.seq.last()
    }

    /// Moves sent to the driver.
    pub fn moves(&self) -> u64 {
        self.moves
    }

    /// Moves cancelled by a lost connection or stale state (never re-sent).
    pub fn interrupted_moves(&self) -> u64 {
        self.interrupted_moves
    }

    /// Protective stops the driver began to clear by itself (`on_protective_stop =
    /// "recover"`); the host reports each once.
    pub fn clearings_started(&self) -> u64 {
        self.clearings_started
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::robot::SafetyStatus;

    /// A driver that settles on the next poll.
    struct Instant {
        pose: TcpPose,
        seq: u64,
        safety: SafetyStatus,
    }

    impl ArmDriver for Instant {
        fn move_to(&mut self, target: &TcpPose, seq: u64) -> Result<(), ArmError> {
            self.pose = *target;
            self.seq = seq;
            Ok(())
        }
        fn poll(&mut self) -> Result<ArmStatus, ArmError> {
            Ok(ArmStatus {
                timestamp: 0.0,
                pose: self.pose,
                settled: true,
                safety: self.safety,
                last_command_seq: self.seq,
            })
        }
    }

    fn hemisphere() -> Hemisphere {
        Hemisphere::new(3.0, Vector3::zeros()).unwrap()
    }

    /// An arm stage on an [`Instant`] driver, its workspace 5 cm around the hemisphere.
    fn arm() -> ArmStage {
        let driver = Instant {
            pose: TcpPose::default(),
            seq: 0,
            safety: SafetyStatus::Normal,
        };
        ArmStage::new(
            Box::new(driver),
            Workspace::around(&hemisphere(), 0.05, Isometry3::identity()),
        )
    }

    #[test]
    fn the_workspace_holds_the_camera_not_the_flange() {
        // The camera 8.6 cm off the flange: the TCP of a viewpoint lies outside a 5 cm shell,
        // the camera inside it.
        let he = crate::pose::HandEye {
            translation: [0.0, 0.07, 0.05],
            rotation: [0.0; 3],
        }
        .isometry()
        .unwrap();
        let h = hemisphere();
        let tcp = viewpoint_pose(&h, Cell::new(4, 2).unwrap(), &he);
        let flange = Vector3::new(tcp.0[0], tcp.0[1], tcp.0[2]);
        assert!((flange - h.centre).norm() > h.radius + 0.05);
        Workspace::around(&h, 0.05, he).check(&tcp).unwrap();
        assert!(
            Workspace::around(&h, 0.05, Isometry3::identity())
                .check(&tcp)
                .is_err()
        );
    }

    /// The pose of viewpoint (4, 2), in the workspace.
    fn target() -> TcpPose {
        viewpoint_pose(
            &hemisphere(),
            Cell::new(4, 2).unwrap(),
            &Isometry3::identity(),
        )
    }

    #[test]
    fn the_initial_state_is_announced_once() {
        let mut arm = arm();
        assert!(arm.poll().unwrap().is_some(), "initial state announced");
        assert!(arm.poll().unwrap().is_none(), "only once");
    }

    #[test]
    fn a_viewpoint_pose_is_at_the_viewpoint_position() {
        let h = hemisphere();
        let t = target();
        let p = h.position(Cell::new(4, 2).unwrap());
        assert!((Vector3::new(t.0[0], t.0[1], t.0[2]) - p).norm() < 1e-9);
    }

    #[test]
    fn a_fresh_valid_command_moves_the_arm() {
        let mut arm = arm();
        arm.poll().unwrap();
        assert_eq!(
            arm.command(1, &target(), StopReason::Continue).unwrap(),
            CommandOutcome::Moving
        );
        assert_eq!(arm.poll().unwrap().unwrap().last_command_seq, 1);
        assert_eq!(arm.moves(), 1);
    }

    #[test]
    fn a_command_of_an_old_sequence_number_is_refused() {
        let mut arm = arm();
        arm.command(1, &target(), StopReason::Continue).unwrap();
        arm.poll().unwrap();
        assert!(
            arm.command(1, &target(), StopReason::Continue).is_err(),
            "stale"
        );
        assert_eq!(arm.moves(), 1);
    }

    #[test]
    fn no_move_is_accepted_while_the_robot_is_in_a_safety_stop() {
        let driver = Instant {
            pose: TcpPose::default(),
            seq: 0,
            safety: SafetyStatus::ProtectiveStop,
        };
        let ws = Workspace::around(&hemisphere(), 0.05, Isometry3::identity());
        let mut arm = ArmStage::new(Box::new(driver), ws);
        assert!(matches!(arm.poll(), Err(ArmError::SafetyStop(_))));
        assert!(matches!(
            arm.command(1, &target(), StopReason::Continue),
            Err(ArmError::SafetyStop(SafetyStatus::ProtectiveStop))
        ));
        assert!(arm.accepted().is_none(), "nothing to checkpoint");
        assert_eq!(arm.moves(), 0);
    }

    #[test]
    fn a_target_outside_the_workspace_is_refused() {
        let mut arm = arm();
        let far = TcpPose([10.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(matches!(
            arm.command(2, &far, StopReason::Continue),
            Err(ArmError::Refused(_))
        ));
        assert_eq!(arm.moves(), 0);
    }

    #[test]
    fn a_non_finite_target_is_refused() {
        let mut arm = arm();
        let nan = TcpPose([f64::NAN; 6]);
        assert!(arm.command(3, &nan, StopReason::Continue).is_err());
        assert_eq!(arm.moves(), 0);
    }

    #[test]
    fn a_command_that_reports_the_target_reached_holds_the_arm_whatever_its_pose() {
        let mut arm = arm();
        let nan = TcpPose([f64::NAN; 6]);
        assert_eq!(
            arm.command(4, &nan, StopReason::Reached).unwrap(),
            CommandOutcome::Held
        );
        assert!(arm.is_held());
        assert_eq!(arm.moves(), 0);
    }
}
