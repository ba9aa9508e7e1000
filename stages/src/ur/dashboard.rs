//! The dashboard server (TCP 29999): one text command per line, one reply line each.
//! Reply parsing, in pure functions; the blocking client is `aod_drivers::ur::Dashboard`.

use super::{RobotMode, safety_status_from_name};
use crate::robot::{ArmError, SafetyStatus};
use std::io::{BufRead, Read};

/// The banner a controller sends on connect (the prefix every version shares).
pub const BANNER_PREFIX: &str = "Connected: Universal Robots Dashboard Server";
/// The longest reply line accepted.
pub const MAX_REPLY_LEN: usize = 4096;

/// Parses `Robotmode: RUNNING`.
pub fn parse_robot_mode(reply: &str) -> Result<RobotMode, ArmError> {
    let name = reply
        .trim()
        .strip_prefix("Robotmode:")
        .map(str::trim)
        .ok_or_else(|| ArmError::Protocol(format!("unexpected robotmode reply {reply:?}")))?;
    RobotMode::from_name(name)
        .ok_or_else(|| ArmError::Protocol(format!("unknown robot mode {name:?}")))
}

/// Parses `Safetystatus: NORMAL` (and the older `Safetymode: NORMAL`).
pub fn parse_safety_status(reply: &str) -> Result<SafetyStatus, ArmError> {
    let t = reply.trim();
    let name = t
        .strip_prefix("Safetystatus:")
        .or_else(|| t.strip_prefix("Safetymode:"))
        .map(str::trim)
        .ok_or_else(|| ArmError::Protocol(format!("unexpected safetystatus reply {reply:?}")))?;
    safety_status_from_name(name)
        .ok_or_else(|| ArmError::Protocol(format!("unknown safety status {name:?}")))
}

/// Parses the reply to `is in remote control`: `Some(bool)`, or `None` when the controller
/// does not know the command (CB-series, no remote mode).
pub fn parse_remote_control(reply: &str) -> Result<Option<bool>, ArmError> {
    match reply.trim() {
        "true" => Ok(Some(true)),
        "false" => Ok(Some(false)),
        t if t.starts_with("could not understand") => Ok(None),
        t => Err(ArmError::Protocol(format!(
            "unexpected remote-control reply {t:?}"
        ))),
    }
}

/// Checks that `reply` starts with `expected` (e.g. `Powering on`).
pub fn expect_reply(command: &str, reply: &str, expected: &str) -> Result<(), ArmError> {
    if reply.trim().starts_with(expected) {
        Ok(())
    } else {
        Err(ArmError::Protocol(format!(
            "dashboard {command:?} answered {:?}, expected {expected:?}",
            reply.trim()
        )))
    }
}

/// Reads one line of at most `max` bytes (without the newline); errors on EOF or overflow.
pub fn read_line_bounded(reader: &mut impl BufRead, max: usize) -> std::io::Result<String> {
    let mut buf = Vec::new();
    let n = reader.take(max as u64 + 1).read_until(b'\n', &mut buf)?;
    if n == 0 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::UnexpectedEof,
            "connection closed",
        ));
    }
    if buf.last() != Some(&b'\n') {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            if buf.len() > max {
                "line too long"
            } else {
                "connection closed mid-line"
            },
        ));
    }
    buf.pop();
    if buf.last() == Some(&b'\r') {
        buf.pop();
    }
    String::from_utf8(buf)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "reply is not UTF-8"))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn robot_mode_replies_parse() {
        let mode = |reply| parse_robot_mode(reply).unwrap();
        assert_eq!(mode("Robotmode: RUNNING\n"), RobotMode::Running);
        assert_eq!(mode("Robotmode: POWER_OFF"), RobotMode::PowerOff);
    }

    #[test]
    fn an_unknown_robot_mode_or_a_refusal_is_an_error() {
        assert!(parse_robot_mode("Robotmode: FLYING").is_err());
        assert!(parse_robot_mode("could not understand: 'robotmode'").is_err());
    }

    #[test]
    fn safety_replies_parse_under_either_name() {
        let status = |reply| parse_safety_status(reply).unwrap();
        assert_eq!(
            status("Safetystatus: PROTECTIVE_STOP"),
            SafetyStatus::ProtectiveStop
        );
        assert_eq!(status("Safetymode: NORMAL"), SafetyStatus::Normal);
    }

    #[test]
    fn remote_control_replies_parse() {
        assert_eq!(parse_remote_control("true").unwrap(), Some(true));
        assert_eq!(parse_remote_control("false").unwrap(), Some(false));
    }

    #[test]
    fn a_controller_without_remote_control_says_nothing_about_it() {
        assert_eq!(
            parse_remote_control("could not understand: 'is in remote control'").unwrap(),
            None
        );
    }

    #[test]
    fn the_expected_reply_passes() {
        assert!(expect_reply("power on", "Powering on", "Powering on").is_ok());
    }

    #[test]
    fn another_reply_than_the_expected_one_is_an_error() {
        assert!(expect_reply("power on", "Robot is in local control", "Powering on").is_err());
    }

    #[test]
    fn a_line_longer_than_the_bound_is_refused() {
        let long = format!("{}\n", "x".repeat(100));
        assert!(read_line_bounded(&mut long.as_bytes(), 10).is_err());
    }

    #[test]
    fn a_line_ends_at_its_newline_without_the_carriage_return() {
        assert_eq!(
            read_line_bounded(&mut "ok\r\n".as_bytes(), 10).unwrap(),
            "ok"
        );
    }

    #[test]
    fn a_reply_cut_before_its_newline_is_refused() {
        assert!(read_line_bounded(&mut "no newline".as_bytes(), 100).is_err());
        assert!(read_line_bounded(&mut "".as_bytes(), 100).is_err());
    }

    proptest! {
        #[test]
        fn reply_parsers_never_panic(s in "\\PC{0,100}", bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = parse_robot_mode(&s);
            let _ = parse_safety_status(&s);
            let _ = parse_remote_control(&s);
            if let Ok(line) = read_line_bounded(&mut bytes.as_slice(), 64) {
                prop_assert!(line.len() <= 64);
            }
        }
    }
}
