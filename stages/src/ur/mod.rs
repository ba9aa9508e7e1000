//! What is pure about a Universal Robots (e-Series) controller: the wire codecs of its
//! dashboard server (29999, [`dashboard`]), URScript on the secondary interface (30002,
//! [`urscript`]), RTDE (30004, [`rtde`], [`sample`]) and the state messages of the
//! primary/secondary interfaces (30001/30002, [`primary`]), the command gate, and the typed
//! `[arm.ur]` table ([`UrConfig`]). The client that speaks them over TCP is
//! `aod_drivers::ur::UrDriver`; the mock controller is `aod_hw_mocks::ur_mock`.
//!
//! Every command passes [`safety::CommandGate`] before a byte is sent: finite numbers, inside
//! the workspace box and hemisphere band, speed and acceleration within the limits, a sequence
//! number never executed before.

use crate::robot::SafetyStatus;
use serde::{Deserialize, Serialize};

pub mod dashboard;
pub mod primary;
pub mod rtde;
pub mod safety;
pub mod sample;
pub mod urscript;
mod wire;

pub use safety::{CommandGate, Limits, Workspace, WorkspaceBand};

/// The controller's robot mode (UR numbering).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RobotMode {
    /// −1: no controller.
    NoController,
    /// 0: disconnected.
    Disconnected,
    /// 1: confirm safety.
    ConfirmSafety,
    /// 2: booting.
    Booting,
    /// 3: power off.
    PowerOff,
    /// 4: power on.
    PowerOn,
    /// 5: idle (powered, brakes engaged).
    Idle,
    /// 6: backdrive.
    Backdrive,
    /// 7: running (brakes released).
    Running,
    /// 8: updating firmware.
    UpdatingFirmware,
}

impl RobotMode {
    /// Every mode with its code and dashboard name.
    pub const TABLE: [(RobotMode, i32, &'static str); 10] = [
        (RobotMode::NoController, -1, "NO_CONTROLLER"),
        (RobotMode::Disconnected, 0, "DISCONNECTED"),
        (RobotMode::ConfirmSafety, 1, "CONFIRM_SAFETY"),
        (RobotMode::Booting, 2, "BOOTING"),
        (RobotMode::PowerOff, 3, "POWER_OFF"),
        (RobotMode::PowerOn, 4, "POWER_ON"),
        (RobotMode::Idle, 5, "IDLE"),
        (RobotMode::Backdrive, 6, "BACKDRIVE"),
        (RobotMode::Running, 7, "RUNNING"),
        (RobotMode::UpdatingFirmware, 8, "UPDATING_FIRMWARE"),
    ];

    /// From the RTDE integer code.
    pub fn from_code(code: i64) -> Option<Self> {
        Self::TABLE
            .iter()
            .find(|(_, c, _)| i64::from(*c) == code)
            .map(|(m, _, _)| *m)
    }

    /// From the dashboard's name (`RUNNING`, ...).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::TABLE
            .iter()
            .find(|(_, _, n)| *n == name)
            .map(|(m, _, _)| *m)
    }

    /// The RTDE integer code.
    pub fn code(self) -> i32 {
        Self::TABLE
            .iter()
            .find(|(m, _, _)| *m == self)
            .map_or(-1, |(_, c, _)| *c)
    }

    /// The dashboard's name.
    pub fn name(self) -> &'static str {
        Self::TABLE
            .iter()
            .find(|(m, _, _)| *m == self)
            .map_or("NO_CONTROLLER", |(_, _, n)| n)
    }
}

/// Safety status names as the dashboard prints them, with their codes.
pub const SAFETY_STATUS_NAMES: [(&str, i32); 11] = [
    ("NORMAL", 1),
    ("REDUCED", 2),
    ("PROTECTIVE_STOP", 3),
    ("RECOVERY", 4),
    ("SAFEGUARD_STOP", 5),
    ("SYSTEM_EMERGENCY_STOP", 6),
    ("ROBOT_EMERGENCY_STOP", 7),
    ("VIOLATION", 8),
    ("FAULT", 9),
    ("AUTOMATIC_MODE_SAFEGUARD_STOP", 10),
    ("SYSTEM_THREE_POSITION_ENABLING_STOP", 11),
];

/// The dashboard name of a safety status code (`None` for an unknown code).
pub fn safety_status_name(code: i32) -> Option<&'static str> {
    SAFETY_STATUS_NAMES
        .iter()
        .find(|(_, c)| *c == code)
        .map(|(n, _)| *n)
}

/// The safety status with a dashboard name.
pub fn safety_status_from_name(name: &str) -> Option<SafetyStatus> {
    SAFETY_STATUS_NAMES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, c)| SafetyStatus::from_code(*c))
}

/// How a move is commanded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MoveKind {
    /// `movel`: linear in tool space; speed in m/s, acceleration in m/s².
    #[default]
    Movel,
    /// `movej` to a pose (the controller solves the inverse kinematics); rad/s, rad/s².
    Movej,
}

impl MoveKind {
    /// The URScript function name.
    pub fn function(self) -> &'static str {
        match self {
            MoveKind::Movel => "movel",
            MoveKind::Movej => "movej",
        }
    }
}

/// The controller's TCP ports; a port left out is the controller's own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UrPorts {
    /// Dashboard server (29999).
    pub dashboard: u16,
    /// Primary interface (30001): read for the robot's kinematics info.
    #[serde(default = "default_primary")]
    pub primary: u16,
    /// Secondary interface, URScript in (30002).
    pub secondary: u16,
    /// RTDE (30004).
    pub rtde: u16,
}

impl Default for UrPorts {
    fn default() -> Self {
        UrPorts {
            dashboard: 29999,
            primary: default_primary(),
            secondary: 30002,
            rtde: 30004,
        }
    }
}

/// When the arm counts as settled at the commanded pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// Position error, metres.
    pub position_m: f64,
    /// Orientation error, radians.
    pub angle_rad: f64,
    /// Linear TCP speed below which the arm is at rest, m/s.
    pub speed_m_s: f64,
    /// Angular TCP speed below which the arm is at rest, rad/s.
    pub angular_speed_rad_s: f64,
    /// Consecutive RTDE samples that must satisfy all of the above.
    #[serde(default = "default_settle_samples")]
    pub samples: u32,
}

fn default_settle_samples() -> u32 {
    5
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            position_m: 0.001,
            angle_rad: 0.005,
            speed_m_s: 0.002,
            angular_speed_rad_s: 0.01,
            samples: default_settle_samples(),
        }
    }
}

/// Reconnection backoff.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Backoff {
    /// First wait after a lost connection, seconds.
    pub initial_s: f64,
    /// Longest wait, seconds (the wait doubles up to this).
    pub max_s: f64,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff {
            initial_s: 0.2,
            max_s: 5.0,
        }
    }
}

/// Configuration of the UR client (the `[arm]` table of a pipeline config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrConfig {
    /// The controller's address (IP or host name).
    pub host: String,
    /// The controller's ports.
    #[serde(default)]
    pub ports: UrPorts,
    /// RTDE output frequency, Hz (at most 500).
    #[serde(default = "default_frequency")]
    pub rtde_frequency: f64,
    /// Commanded acceleration (m/s² for movel, rad/s² for movej).
    pub acceleration: f64,
    /// Commanded speed (m/s for movel, rad/s for movej).
    pub speed: f64,
    /// `movel` or `movej`.
    #[serde(default)]
    pub move_kind: MoveKind,
    /// When a move counts as finished.
    #[serde(default)]
    pub tolerances: Tolerances,
    /// RTDE data older than this (or a controller clock that stops) is stale, seconds.
    #[serde(default = "default_stale")]
    pub stale_timeout_s: f64,
    /// TCP connect and handshake timeout, seconds.
    #[serde(default = "default_connect_timeout")]
    pub connect_timeout_s: f64,
    /// The longest `poll` waits for a new RTDE sample, seconds.
    #[serde(default = "default_poll")]
    pub poll_timeout_s: f64,
    /// Whether `connect` powers the robot on and releases the brakes when it is off.
    #[serde(default)]
    pub power_on: bool,
    /// How long to wait for power-on and brake release, seconds.
    #[serde(default = "default_power_timeout")]
    pub power_timeout_s: f64,
    /// Reconnection backoff.
    #[serde(default)]
    pub backoff: Backoff,
    /// Where the TCP may go.
    pub workspace: Workspace,
    /// Speed and acceleration limits.
    pub limits: Limits,
    /// The robot's calibration as UR's Client Library hashes it (`calib_…`, the `kinematics:
    /// hash:` of a ur_calibration file; `aod check` prints the robot's). When set, the client
    /// reads the controller's kinematics info from the primary interface before anything
    /// moves and refuses a robot whose hash differs: a robot swapped or recalibrated would
    /// go to other poses than planned.
    #[serde(default)]
    pub kinematics_checksum: Option<String>,
    /// What a protective stop does: `halt` (the default: the run ends, an operator clears
    /// the stop) or `recover` (the client waits `protective_stop_wait_s`, sends the
    /// dashboard's `unlock protective stop`, waits for NORMAL, sends the interrupted move
    /// again and goes on; a second stop within `recover_window_s` halts). An emergency stop
    /// always halts.
    #[serde(default)]
    pub on_protective_stop: OnProtectiveStop,
    /// How long after a protective stop the unlock is sent, seconds (a controller refuses it
    /// before 5 s).
    #[serde(default = "default_protective_stop_wait")]
    pub protective_stop_wait_s: f64,
    /// A protective stop within this many seconds of a recovered one halts, seconds.
    #[serde(default = "default_recover_window")]
    pub recover_window_s: f64,
}

/// What the client does on a protective stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnProtectiveStop {
    /// The run halts; an operator clears the stop.
    #[default]
    Halt,
    /// The client clears it after the controller's wait and goes on.
    Recover,
}

fn default_protective_stop_wait() -> f64 {
    5.0
}
fn default_recover_window() -> f64 {
    60.0
}

fn default_primary() -> u16 {
    30001
}
fn default_frequency() -> f64 {
    125.0
}
fn default_stale() -> f64 {
    0.5
}
fn default_connect_timeout() -> f64 {
    2.0
}
fn default_poll() -> f64 {
    0.02
}
fn default_power_timeout() -> f64 {
    30.0
}

impl UrConfig {
    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be positive and finite, got {v}"))
            }
        };
        if self.host.trim().is_empty() {
            return Err("host must not be empty".into());
        }
        if let Some(k) = &self.kinematics_checksum
            && !k
                .strip_prefix("calib_")
                .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
        {
            return Err(format!(
                "kinematics_checksum {k:?} is not a calibration hash (`calib_` and digits, as \
                 `aod check` prints it)"
            ));
        }
        if self.host.contains(['<', '>']) {
            return Err(format!(
                "host {:?} is the template's placeholder: set it to the controller's address",
                self.host
            ));
        }
        if !(self.rtde_frequency.is_finite()
            && self.rtde_frequency > 0.0
            && self.rtde_frequency <= rtde::MAX_FREQUENCY_HZ)
        {
            return Err(format!(
                "rtde_frequency must be in (0, 500] Hz, got {}",
                self.rtde_frequency
            ));
        }
        positive("acceleration", self.acceleration)?;
        positive("speed", self.speed)?;
        positive("stale_timeout_s", self.stale_timeout_s)?;
        positive("connect_timeout_s", self.connect_timeout_s)?;
        positive("poll_timeout_s", self.poll_timeout_s)?;
        positive("power_timeout_s", self.power_timeout_s)?;
        positive("recover_window_s", self.recover_window_s)?;
        if !(self.protective_stop_wait_s.is_finite() && self.protective_stop_wait_s >= 5.0) {
            return Err(format!(
                "protective_stop_wait_s must be at least 5 (a controller refuses an unlock \
                 earlier), got {}",
                self.protective_stop_wait_s
            ));
        }
        positive("backoff.initial_s", self.backoff.initial_s)?;
        positive("backoff.max_s", self.backoff.max_s)?;
        positive("tolerances.position_m", self.tolerances.position_m)?;
        positive("tolerances.angle_rad", self.tolerances.angle_rad)?;
        positive("tolerances.speed_m_s", self.tolerances.speed_m_s)?;
        positive(
            "tolerances.angular_speed_rad_s",
            self.tolerances.angular_speed_rad_s,
        )?;
        if self.tolerances.samples == 0 {
            return Err("tolerances.samples must be at least 1".into());
        }
        if self.stale_timeout_s * self.rtde_frequency < 2.0 {
            return Err(format!(
                "stale_timeout_s ({}) must span at least two RTDE periods",
                self.stale_timeout_s
            ));
        }
        self.limits.validate()?;
        self.workspace.validate()?;
        if self.speed > self.limits.max_speed {
            return Err(format!(
                "speed {} exceeds limits.max_speed {}",
                self.speed, self.limits.max_speed
            ));
        }
        if self.acceleration > self.limits.max_acceleration {
            return Err(format!(
                "acceleration {} exceeds limits.max_acceleration {}",
                self.acceleration, self.limits.max_acceleration
            ));
        }
        Ok(())
    }
}

impl UrConfig {
    /// A valid config for a controller on loopback (`127.0.0.1`, the standard ports) in front
    /// of a hemisphere at (0.5, 0, 0.1) with r = 0.3: the fixture of the UR tests and examples.
    pub fn example() -> UrConfig {
        UrConfig {
            host: "127.0.0.1".into(),
            ports: UrPorts::default(),
            rtde_frequency: 250.0,
            acceleration: 0.5,
            speed: 0.25,
            move_kind: MoveKind::Movel,
            tolerances: Tolerances::default(),
            stale_timeout_s: 0.5,
            connect_timeout_s: 2.0,
            poll_timeout_s: 0.02,
            power_on: true,
            power_timeout_s: 5.0,
            backoff: Backoff::default(),
            workspace: Workspace {
                box_min: [-0.2, -0.6, 0.0],
                box_max: [1.0, 0.6, 0.8],
                band: Some(WorkspaceBand {
                    centre: [0.5, 0.0, 0.1],
                    min_radius: 0.2,
                    max_radius: 0.5,
                    min_height: -0.05,
                }),
            },
            limits: Limits {
                max_speed: 0.5,
                max_acceleration: 1.0,
            },
            kinematics_checksum: None,
            on_protective_stop: OnProtectiveStop::Halt,
            protective_stop_wait_s: 5.0,
            recover_window_s: 60.0,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn an_unlock_sooner_than_the_controllers_five_seconds_is_refused_naming_the_field() {
        let c = UrConfig {
            protective_stop_wait_s: 1.0,
            ..UrConfig::example()
        };
        assert!(c.validate().unwrap_err().contains("protective_stop_wait_s"));
    }

    #[test]
    fn robot_modes_round_trip_through_codes_and_names() {
        for (m, c, n) in RobotMode::TABLE {
            assert_eq!(RobotMode::from_code(i64::from(c)), Some(m));
            assert_eq!(RobotMode::from_name(n), Some(m));
            assert_eq!(m.name(), n);
            assert_eq!(m.code(), c);
        }
    }

    #[test]
    fn safety_statuses_have_the_controllers_names_and_codes() {
        assert_eq!(
            safety_status_from_name("PROTECTIVE_STOP"),
            Some(SafetyStatus::ProtectiveStop)
        );
        assert_eq!(safety_status_name(1), Some("NORMAL"));
    }

    #[test]
    fn an_unknown_safety_code_has_no_name() {
        assert_eq!(safety_status_name(42), None);
    }

    #[test]
    fn the_example_config_is_valid() {
        assert_eq!(UrConfig::example().validate(), Ok(()));
    }

    /// The error of the example config changed by `bad`.
    fn refusal(bad: impl FnOnce(&mut UrConfig)) -> String {
        let mut c = UrConfig::example();
        bad(&mut c);
        c.validate().unwrap_err()
    }

    #[test]
    fn a_speed_over_its_limit_is_refused() {
        let e = refusal(|c| c.speed = 2.0);
        assert!(e.contains("speed"), "{e}");
    }

    #[test]
    fn an_rtde_frequency_over_500_hz_is_refused() {
        let e = refusal(|c| c.rtde_frequency = 501.0);
        assert!(e.contains("rtde_frequency"), "{e}");
    }

    #[test]
    fn an_empty_workspace_box_is_refused() {
        let e = refusal(|c| c.workspace.box_min[0] = 2.0);
        assert!(e.contains("workspace"), "{e}");
    }

    const MINIMAL: &str = r#"
            host = "192.168.0.10"
            acceleration = 0.5
            speed = 0.2
            [workspace]
            box_min = [-0.5, -0.5, 0.0]
            box_max = [0.5, 0.5, 0.8]
            [limits]
            max_speed = 0.5
            max_acceleration = 1.0
        "#;

    #[test]
    fn a_minimal_config_parses_with_the_default_ports_and_moves() {
        let c: UrConfig = toml::from_str(MINIMAL).unwrap();
        assert_eq!(c.ports, UrPorts::default());
        assert_eq!(c.move_kind, MoveKind::Movel);
        assert_eq!(c.validate(), Ok(()));
    }

    #[test]
    fn an_unknown_config_field_is_refused() {
        let bad = format!("{MINIMAL}\nbogus = 1\n");
        assert!(toml::from_str::<UrConfig>(&bad).is_err());
    }
}
