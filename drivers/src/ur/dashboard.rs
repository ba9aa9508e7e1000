//! The dashboard server's blocking client (TCP 29999): one command line, one reply line.
//! The reply parsers are pure and live in `aod_stages::ur::dashboard`.

use aod_stages::robot::{ArmError, SafetyStatus};
use aod_stages::ur::RobotMode;
use aod_stages::ur::dashboard::{
    BANNER_PREFIX, MAX_REPLY_LEN, expect_reply, parse_remote_control, parse_robot_mode,
    parse_safety_status, read_line_bounded,
};
use std::io::{BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// A connection to the dashboard server.
pub struct Dashboard {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    banner: String,
}

fn disconnected(what: &str, e: impl std::fmt::Display) -> ArmError {
    ArmError::Disconnected(format!("dashboard {what}: {e}"))
}

/// An I/O error, with timeouts said as such (a read timeout shows as `WouldBlock` on Linux).
fn io_error(what: &str, e: &std::io::Error) -> ArmError {
    match e.kind() {
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
            disconnected(what, "no reply in time (is this a UR dashboard server?)")
        }
        _ => disconnected(what, e),
    }
}

impl Dashboard {
    /// Connects, reads the banner, sets `timeout` on every read and write.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<Self, ArmError> {
        let stream = super::connect(addr, timeout).map_err(|(what, e)| disconnected(&what, e))?;
        let writer = stream.try_clone().map_err(|e| disconnected("socket", e))?;
        let mut reader = BufReader::new(stream);
        let banner =
            read_line_bounded(&mut reader, MAX_REPLY_LEN).map_err(|e| io_error("banner", &e))?;
        if !banner.starts_with(BANNER_PREFIX) {
            return Err(ArmError::Protocol(format!(
                "{addr} is not a UR dashboard server (banner {banner:?})"
            )));
        }
        Ok(Dashboard {
            reader,
            writer,
            banner,
        })
    }

    /// The banner the server sent.
    pub fn banner(&self) -> &str {
        &self.banner
    }

    /// Sends one command (a fixed text from this module's callers) and returns the reply line.
    pub fn command(&mut self, command: &str) -> Result<String, ArmError> {
        if command.contains('\n') {
            return Err(ArmError::Refused("dashboard command with a newline".into()));
        }
        self.writer
            .write_all(format!("{command}\n").as_bytes())
            .map_err(|e| disconnected(command, e))?;
        let reply = read_line_bounded(&mut self.reader, MAX_REPLY_LEN)
            .map_err(|e| io_error(command, &e))?;
        tracing::debug!(command, reply, "dashboard");
        Ok(reply)
    }

    /// `robotmode`.
    pub fn robot_mode(&mut self) -> Result<RobotMode, ArmError> {
        parse_robot_mode(&self.command("robotmode")?)
    }

    /// `safetystatus`.
    pub fn safety_status(&mut self) -> Result<SafetyStatus, ArmError> {
        parse_safety_status(&self.command("safetystatus")?)
    }

    /// `is in remote control` (`None` on controllers without the command).
    pub fn is_in_remote_control(&mut self) -> Result<Option<bool>, ArmError> {
        parse_remote_control(&self.command("is in remote control")?)
    }

    /// `power on`.
    pub fn power_on(&mut self) -> Result<(), ArmError> {
        expect_reply("power on", &self.command("power on")?, "Powering on")
    }

    /// `brake release`.
    pub fn brake_release(&mut self) -> Result<(), ArmError> {
        expect_reply(
            "brake release",
            &self.command("brake release")?,
            "Brake releasing",
        )
    }

    /// `unlock protective stop` (an operator's decision; the driver never calls it).
    pub fn unlock_protective_stop(&mut self) -> Result<(), ArmError> {
        expect_reply(
            "unlock protective stop",
            &self.command("unlock protective stop")?,
            "Protective stop releasing",
        )
    }

    /// `quit`, then closes.
    pub fn quit(mut self) {
        let _ = self.command("quit");
    }
}
