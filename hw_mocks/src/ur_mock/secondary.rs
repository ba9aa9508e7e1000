//! The mock secondary interface (30002): sends a version message on connect, then reads
//! URScript. It executes single `movel`/`movej` lines with a pose target and `stopl`/`stopj`;
//! everything else is recorded as rejected and not executed.

use super::Shared;
use aod_stages::ur::dashboard::read_line_bounded;
use aod_stages::ur::urscript::{MAX_LINE_LEN, parse_move};
use std::io::{BufReader, Write};
use std::net::TcpStream;
use std::sync::Arc;

/// Primary/secondary message type: robot message.
const ROBOT_MESSAGE: u8 = 20;
/// Robot message type: version.
const VERSION_MESSAGE: u8 = 3;

/// The version message a controller sends when a client connects: `i32 size`, `u8 type 20`,
/// `u64 timestamp`, `i8 source`, `u8 robot message type 3`, `i8` project name length and
/// name, `u8 major`, `u8 minor`, `i32 bugfix`, `i32 build`, build date.
pub fn version_message(version: [u32; 4], timestamp_us: u64) -> Vec<u8> {
    let name = b"URControl";
    let date = b"06-12-2021, 11:45:25";
    let mut body = Vec::new();
    body.push(ROBOT_MESSAGE);
    body.extend_from_slice(&timestamp_us.to_be_bytes());
    body.push((-2i8) as u8);
    body.push(VERSION_MESSAGE);
    body.push(name.len() as u8);
    body.extend_from_slice(name);
    body.push(u8::try_from(version[0]).unwrap_or(u8::MAX));
    body.push(u8::try_from(version[1]).unwrap_or(u8::MAX));
    body.extend_from_slice(&(version[2] as i32).to_be_bytes());
    body.extend_from_slice(&(version[3] as i32).to_be_bytes());
    body.extend_from_slice(date);
    let size = (body.len() + 4) as i32;
    let mut out = size.to_be_bytes().to_vec();
    out.extend(body);
    out
}

pub(crate) fn serve(stream: TcpStream, shared: Arc<Shared>) {
    let _guard = shared.register(&stream);
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    let ts = (shared.now() * 1e6) as u64;
    if writer
        .write_all(&version_message(shared.config.controller_version, ts))
        .is_err()
    {
        return;
    }
    let mut reader = BufReader::new(stream);
    while let Ok(line) = read_line_bounded(&mut reader, MAX_LINE_LEN) {
        handle_line(&shared, line.trim());
    }
}

fn handle_line(shared: &Shared, line: &str) {
    if line.is_empty() {
        return;
    }
    // `stopl(a)` / `stopj(a)` with a numeric deceleration: halt.
    let stop_arg = line
        .strip_prefix("stopl(")
        .or_else(|| line.strip_prefix("stopj("))
        .and_then(|r| r.strip_suffix(')'));
    if let Some(arg) = stop_arg
        && arg
            .trim()
            .parse::<f64>()
            .is_ok_and(|a| a.is_finite() && a > 0.0)
    {
        shared.with_sim(|s, now| s.halt(now));
        shared.record_script(line, None);
        return;
    }
    match parse_move(line) {
        Ok(cmd) => match shared.with_sim(|s, now| s.start_move(&cmd, now)) {
            Ok(()) => {
                tracing::debug!(line, "mock UR: move started");
                shared.record_script(line, None);
            }
            Err(why) => {
                tracing::info!(line, why, "mock UR: move not executed");
                shared.record_script(line, Some(why));
            }
        },
        Err(e) => {
            tracing::info!(line, error = %e, "mock UR: script rejected");
            shared.record_script(line, Some(e.to_string()));
        }
    }
}
