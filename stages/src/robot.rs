//! The arm stage's view of a robot: a driver that takes validated TCP pose targets and reports
//! the robot's state. Backends: the UR client (`ur` module, real TCP protocols) and whatever a
//! test supplies. The arm stage never re-sends motion on its own after a safety stop.

use crate::pose::TcpPose;
use serde::{Deserialize, Serialize};

/// Safety status as the controller reports it (UR numbering).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SafetyStatus {
    /// 1: normal operation.
    Normal,
    /// 2: reduced mode.
    Reduced,
    /// 3: protective stop.
    ProtectiveStop,
    /// 4: recovery.
    Recovery,
    /// 5: safeguard stop.
    SafeguardStop,
    /// 6: system emergency stop.
    SystemEmergencyStop,
    /// 7: robot emergency stop.
    RobotEmergencyStop,
    /// 8: violation.
    Violation,
    /// 9: fault.
    Fault,
    /// A protective stop the client clears by itself (`[arm.ur] on_protective_stop =
    /// "recover"`): no motion until it is cleared, and not a halt. Not a controller code
    /// (100 on AOD's wire).
    Clearing,
    /// Any other code.
    Unknown(i32),
}

impl SafetyStatus {
    /// From the controller's integer code.
    pub fn from_code(code: i32) -> Self {
        match code {
            1 => Self::Normal,
            2 => Self::Reduced,
            3 => Self::ProtectiveStop,
            4 => Self::Recovery,
            5 => Self::SafeguardStop,
            6 => Self::SystemEmergencyStop,
            7 => Self::RobotEmergencyStop,
            8 => Self::Violation,
            9 => Self::Fault,
            100 => Self::Clearing,
            other => Self::Unknown(other),
        }
    }

    /// Whether the robot may move (normal or reduced).
    pub fn allows_motion(self) -> bool {
        matches!(self, Self::Normal | Self::Reduced)
    }
}

/// The latest state of the robot as the driver knows it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmStatus {
    /// Controller timestamp, seconds.
    pub timestamp: f64,
    /// The actual TCP pose.
    pub pose: TcpPose,
    /// Whether the arm has settled at the last commanded pose (within tolerances, at rest).
    pub settled: bool,
    /// Safety status.
    pub safety: SafetyStatus,
    /// The sequence number of the last command the driver sent (0: none yet).
    pub last_command_seq: u64,
}

/// Why the driver could not do what was asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArmError {
    /// The target failed validation (non-finite, outside the workspace, over a limit).
    #[error("command refused: {0}")]
    Refused(String),
    /// The robot is in a safety stop; it does not move until an operator clears it.
    #[error("safety stop: {0:?}")]
    SafetyStop(SafetyStatus),
    /// The connection to the controller is lost (it will be retried with backoff).
    #[error("connection lost: {0}")]
    Disconnected(String),
    /// The controller's state stream stopped updating.
    #[error("robot state is stale: {0}")]
    Stale(String),
    /// A protocol error (unexpected or malformed reply).
    #[error("protocol error: {0}")]
    Protocol(String),
    /// The robot's calibration is not the one configured: it would go to other poses than
    /// planned.
    #[error(
        "the robot's calibration {actual} is not kinematics_checksum {expected}: a robot \
         swapped or recalibrated since goes to other poses than planned (set [arm.ur] \
         kinematics_checksum to the robot's, as `aod check` prints it, once its calibration is \
         the one the cell was set up with)"
    )]
    Calibration {
        /// The configured hash.
        expected: String,
        /// The controller's.
        actual: String,
    },
}

/// A robot the arm stage can drive.
pub trait ArmDriver: Send {
    /// Sends one validated move to `target`, tagged with the command's sequence number. A
    /// driver refuses a sequence number it has already executed.
    fn move_to(&mut self, target: &TcpPose, seq: u64) -> Result<(), ArmError>;
    /// The latest state, without blocking longer than the driver's poll interval.
    fn poll(&mut self) -> Result<ArmStatus, ArmError>;
}
