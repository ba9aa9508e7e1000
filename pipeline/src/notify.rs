//! systemd's notification protocol (`sd_notify(3)`), spoken by the supervisor so that a unit of
//! `Type=notify` with `WatchdogSec=` sees a run start and sees it hang: `READY=1` once every
//! stage is up, `STATUS=` with the step, `WATCHDOG=1` only while every stage's heartbeat is
//! fresh, `STOPPING=1` at the end. Each message is one datagram to the socket systemd names in
//! `NOTIFY_SOCKET` (a path, or `@name` in the abstract namespace); the CLI reads the variables
//! once and hands a [`Notifier`] in. Nothing is sent without a socket, and a datagram that
//! cannot be sent is logged, never an error of the run.
//!
//! ```
//! use aod_pipeline::notify::Notifier;
//! use std::os::unix::net::UnixDatagram;
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("notify");
//! let systemd = UnixDatagram::bind(&path)?;
//! let n = Notifier::from_values(Some(path.as_os_str()), Some("2000000"), None, 1)?;
//! assert_eq!(n.watchdog_interval(), Some(std::time::Duration::from_secs(1)));
//! n.ready("stages up");
//! let mut buf = [0u8; 256];
//! let len = systemd.recv(&mut buf)?;
//! assert_eq!(&buf[..len], b"READY=1\nSTATUS=stages up");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::ffi::OsStr;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// Why the notification variables cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// `NOTIFY_SOCKET` is neither a path nor an `@`-name.
    #[error("NOTIFY_SOCKET {0:?} is neither an absolute path nor an abstract @name")]
    Socket(String),
    /// `WATCHDOG_USEC` is not a positive number of microseconds.
    #[error("WATCHDOG_USEC {0:?} is not a positive number of microseconds")]
    Watchdog(String),
    /// The datagram socket could not be made.
    #[error("a datagram socket for NOTIFY_SOCKET: {0}")]
    Io(#[from] std::io::Error),
}

/// Where the supervisor's notifications go (nowhere when not under systemd).
#[derive(Debug, Default)]
pub struct Notifier {
    target: Option<(UnixDatagram, SocketAddr)>,
    watchdog: Option<Duration>,
    /// A failed send was logged (once: systemd gone, the run goes on quietly).
    warned: std::sync::atomic::AtomicBool,
}

impl Notifier {
    /// No notifications (not started by systemd).
    pub fn none() -> Self {
        Self::default()
    }

    /// A notifier from the values of `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID`
    /// (`None`: unset) for the process `pid`. The watchdog is on only when `WATCHDOG_USEC` is
    /// set and `WATCHDOG_PID` is unset or `pid`; pings then go every half of it, as
    /// `sd_watchdog_enabled(3)` advises.
    pub fn from_values(
        socket: Option<&OsStr>,
        watchdog_usec: Option<&str>,
        watchdog_pid: Option<&str>,
        pid: u32,
    ) -> Result<Self, NotifyError> {
        let Some(socket) = socket.filter(|s| !s.is_empty()) else {
            return Ok(Self::none());
        };
        let text = socket.to_string_lossy();
        let addr = if let Some(name) = text.strip_prefix('@') {
            use std::os::linux::net::SocketAddrExt;
            SocketAddr::from_abstract_name(name.as_bytes())?
        } else if text.starts_with('/') {
            SocketAddr::from_pathname(socket)?
        } else {
            return Err(NotifyError::Socket(text.into_owned()));
        };
        let for_us = watchdog_pid.is_none_or(|p| p.trim().parse::<u32>().ok() == Some(pid));
        let watchdog = match watchdog_usec.filter(|_| for_us) {
            None => None,
            Some(us) => match us.trim().parse::<u64>() {
                Ok(n) if n > 0 => Some(Duration::from_micros(n) / 2),
                _ => return Err(NotifyError::Watchdog(us.to_string())),
            },
        };
        Ok(Notifier {
            target: Some((UnixDatagram::unbound()?, addr)),
            watchdog,
            warned: Default::default(),
        })
    }

    /// Whether notifications go anywhere.
    pub fn is_on(&self) -> bool {
        self.target.is_some()
    }

    /// How often to send `WATCHDOG=1` (`None`: systemd watches nothing).
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.target.as_ref().and(self.watchdog)
    }

    fn send(&self, message: &str) {
        if let Some((socket, addr)) = &self.target
            && let Err(e) = socket.send_to_addr(message.as_bytes(), addr)
            && !self.warned.swap(true, std::sync::atomic::Ordering::Relaxed)
        {
            tracing::warn!("notifying systemd ({message:?}): {e} (further failures not logged)");
        }
    }

    /// `READY=1` with a status line.
    pub fn ready(&self, status: &str) {
        self.send(&format!("READY=1\nSTATUS={status}"));
    }

    /// `STATUS=` (one line: newlines become spaces).
    pub fn status(&self, status: &str) {
        self.send(&format!("STATUS={}", status.replace('\n', " ")));
    }

    /// `WATCHDOG=1`: the run is alive.
    pub fn watchdog(&self) {
        self.send("WATCHDOG=1");
    }

    /// `STOPPING=1` with a status line.
    pub fn stopping(&self, status: &str) {
        self.send(&format!("STOPPING=1\nSTATUS={status}"));
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn without_a_socket_nothing_is_on() {
        let n = Notifier::from_values(None, Some("1000"), None, 1).unwrap();
        assert!(!n.is_on());
        assert_eq!(n.watchdog_interval(), None);
        n.watchdog();
    }

    #[test]
    fn a_watchdog_for_another_process_is_not_ours() {
        let n = Notifier::from_values(Some(OsStr::new("@aod-test")), Some("1000"), Some("7"), 8)
            .unwrap();
        assert_eq!(n.watchdog_interval(), None);
        let n = Notifier::from_values(Some(OsStr::new("@aod-test")), Some("1000"), Some("8"), 8)
            .unwrap();
        assert_eq!(n.watchdog_interval(), Some(Duration::from_micros(500)));
    }

    #[test]
    fn bad_values_are_refused_naming_the_variable() {
        let e = Notifier::from_values(Some(OsStr::new("relative")), None, None, 1).unwrap_err();
        assert!(e.to_string().contains("NOTIFY_SOCKET"), "{e}");
        let e = Notifier::from_values(Some(OsStr::new("@x")), Some("soon"), None, 1).unwrap_err();
        assert!(e.to_string().contains("WATCHDOG_USEC"), "{e}");
        let e = Notifier::from_values(Some(OsStr::new("@x")), Some("0"), None, 1).unwrap_err();
        assert!(e.to_string().contains("WATCHDOG_USEC"), "{e}");
    }

    #[test]
    fn an_abstract_socket_is_reached() {
        use std::os::linux::net::SocketAddrExt;
        let name = format!("aod-notify-test-{}", std::process::id());
        let addr = SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let systemd = UnixDatagram::bind_addr(&addr).unwrap();
        let n =
            Notifier::from_values(Some(OsStr::new(&format!("@{name}"))), None, None, 1).unwrap();
        n.status("step 3\nof 10");
        let mut buf = [0u8; 64];
        let len = systemd.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"STATUS=step 3 of 10");
    }
}
