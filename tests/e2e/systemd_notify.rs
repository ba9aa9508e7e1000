//! `aod run` under systemd's notification protocol: the test plays systemd, a datagram socket
//! named in `NOTIFY_SOCKET` with `WATCHDOG_USEC` set, and reads what the supervisor says.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support::{self, Domain};
use nix::sys::signal::Signal;
use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

/// The watchdog systemd would arm (`WatchdogSec=0.4`): pings every 200 ms.
const WATCHDOG_USEC: &str = "400000";

/// systemd's end of the protocol: a bound datagram socket in the domain's directory.
struct Systemd {
    socket: UnixDatagram,
    path: std::path::PathBuf,
}

impl Systemd {
    fn new(d: &Domain) -> Self {
        let path = d.dir.path().join("notify.sock");
        let socket = UnixDatagram::bind(&path).unwrap();
        Systemd { socket, path }
    }

    /// The variables systemd sets for a `Type=notify` unit with a watchdog.
    fn env(&self) -> Vec<(&'static str, &std::ffi::OsStr)> {
        vec![
            ("NOTIFY_SOCKET", self.path.as_os_str()),
            ("WATCHDOG_USEC", std::ffi::OsStr::new(WATCHDOG_USEC)),
        ]
    }

    /// The next datagram within `limit` (`None`: silence).
    fn next(&self, limit: Duration) -> Option<String> {
        self.socket.set_read_timeout(Some(limit)).unwrap();
        let mut buf = [0u8; 4096];
        self.socket
            .recv(&mut buf)
            .ok()
            .map(|n| String::from_utf8_lossy(&buf[..n]).into_owned())
    }

    /// Every datagram until one says `until` (at most `limit` in all).
    fn until(&self, until: &str, limit: Duration) -> Vec<String> {
        let end = Instant::now() + limit;
        let mut got = Vec::new();
        while Instant::now() < end {
            if let Some(m) = self.next(Duration::from_millis(500)) {
                let done = m.contains(until);
                got.push(m);
                if done {
                    return got;
                }
            }
        }
        panic!("no {until:?} within {limit:?}; got {got:?}");
    }
}

#[test]
fn a_run_says_ready_its_steps_and_feeds_the_watchdog_then_stopping() {
    let d = Domain::new("sdn");
    let systemd = Systemd::new(&d);
    let running = d
        .oracle(15)
        .set("arm.move_time_ms", 60.0)
        .spawn_with_env(&["--quiet"], &systemd.env());
    let said = systemd.until("STOPPING=1", Duration::from_secs(120));
    running.wait().assert_completed();
    let ready = said.iter().position(|m| m.starts_with("READY=1"));
    let first_ping = said.iter().position(|m| m == "WATCHDOG=1");
    assert!(ready.is_some(), "no READY=1: {said:?}");
    assert!(first_ping.is_some(), "no WATCHDOG=1: {said:?}");
    assert!(ready < first_ping, "a ping before READY=1: {said:?}");
    assert!(
        said.iter().any(|m| m.starts_with("STATUS=step 14")),
        "no status of the last step: {said:?}"
    );
}

#[test]
fn a_frozen_stage_stops_the_watchdog_pings_until_it_beats_again() {
    let d = Domain::new("sdw");
    let systemd = Systemd::new(&d);
    // The supervisor would kill a stage silent this long: far beyond the test, so the pings
    // alone tell the freeze.
    let running = d
        .oracle(100_000)
        .set("arm.move_time_ms", 50.0)
        .set("supervisor.heartbeat_timeout_ms", 120_000)
        .set("supervisor.stall_timeout_ms", 120_000)
        .spawn_with_env(&[], &systemd.env());
    running.wait_for_step(3);
    systemd.until("WATCHDOG=1", Duration::from_secs(30));
    let capture = running.stage_pid("capture");
    support::signal(capture, Signal::SIGSTOP);
    // Pings stop: a silence of a second (five ping periods) comes, at most 30 s after the
    // freeze (the watchdog of a test, not a figure).
    let frozen_at = Instant::now();
    let silent = loop {
        match systemd.next(Duration::from_secs(1)) {
            None => break true,
            Some(_) if frozen_at.elapsed() > Duration::from_secs(30) => break false,
            Some(_) => {}
        }
    };
    support::signal(capture, Signal::SIGCONT);
    assert!(silent, "the pings went on with the capture stage frozen");
    // It beats again, and the pings come back.
    systemd.until("WATCHDOG=1", Duration::from_secs(30));
    running.kill_all();
}
