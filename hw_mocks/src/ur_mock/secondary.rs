//! The mock primary (30001) and secondary (30002) interfaces: on connect the version message,
//! then a robot state message (robot mode data, joint data, cartesian info, kinematics info)
//! every 100 ms, in the e-Series byte layout ([`aod_stages::ur::primary`]); URScript in.
//!
//! Script: a single line is a program of its own; `def name():` ... `end` (or `sec`) is one
//! program, collected to its closing `end`. A program runs when it is one pose move
//! (`movel`/`movej` with `p[...]`, URScript's defaults for what it leaves out) or `stopl`/`stopj`;
//! anything else is recorded as rejected and nothing of it runs (the mock has no URScript
//! interpreter: it never runs part of a program it cannot run whole).

use super::rtde::{joint_mode_of, powered};
use super::sim::{Snapshot, runtime};
use super::{Shared, lock};
use aod_stages::ur::dashboard::read_line_bounded;
use aod_stages::ur::primary::{
    CartesianInfo, Joint, KinematicsInfo, RobotModeData, SubPackage, VERSION_SOURCE,
    VersionMessage, encode_robot_state,
};
use aod_stages::ur::urscript::{MAX_LINE_LEN, parse_script_move};
use std::io::{BufReader, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Robot state messages per second, as on the controller.
const STATE_HZ: f64 = 10.0;
/// The most lines one `def` program may have before it is rejected.
const MAX_PROGRAM_LINES: usize = 1000;

/// The version message a controller sends when a client connects.
pub fn version_message(version: [u32; 4], timestamp_us: u64) -> VersionMessage {
    VersionMessage {
        timestamp: timestamp_us,
        source: VERSION_SOURCE,
        project_name: "URControl".into(),
        major: u8::try_from(version[0]).unwrap_or(u8::MAX),
        minor: u8::try_from(version[1]).unwrap_or(u8::MAX),
        bugfix: i32::try_from(version[2]).unwrap_or(i32::MAX),
        build: i32::try_from(version[3]).unwrap_or(i32::MAX),
        build_date: "06-12-2021, 11:45:25".into(),
    }
}

/// The sub-packages of one robot state message for a snapshot, with the controller's
/// kinematics info.
pub fn robot_state(
    s: &Snapshot,
    speed_fraction: f64,
    kinematics: KinematicsInfo,
) -> Vec<SubPackage> {
    let on = powered(s.robot_mode);
    let mode = joint_mode_of(s.robot_mode);
    let joints = std::array::from_fn(|i| Joint {
        q_actual: s.q[i],
        q_target: s.target_q[i],
        qd_actual: s.qd[i],
        current: 0.0,
        voltage: if on { 48.0 } else { 0.0 },
        motor_temperature: 30.0,
        micro_temperature: 0.0,
        mode,
    });
    vec![
        SubPackage::RobotMode(RobotModeData {
            timestamp: (s.timestamp * 1e6) as u64,
            real_robot_connected: true,
            real_robot_enabled: true,
            power_on: on,
            emergency_stopped: matches!(s.safety, 6 | 7),
            protective_stopped: s.safety == 3,
            program_running: s.runtime_state == runtime::PLAYING,
            program_paused: false,
            robot_mode: i8::try_from(s.robot_mode.code()).unwrap_or(-1),
            control_mode: 0,
            target_speed_fraction: speed_fraction,
            speed_scaling: 1.0,
            target_speed_fraction_limit: 1.0,
        }),
        SubPackage::Joints(joints),
        SubPackage::Cartesian(CartesianInfo {
            pose: s.pose.0,
            tcp_offset: [0.0; 6],
        }),
        SubPackage::Kinematics(kinematics),
    ]
}

pub(crate) fn serve(stream: TcpStream, shared: Arc<Shared>) {
    let _guard = shared.register(&stream);
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    let ts = (shared.now() * 1e6) as u64;
    let Ok(version) = version_message(shared.config.controller_version, ts).encode() else {
        return;
    };
    if writer.write_all(&version).is_err() {
        return;
    }
    let done = Arc::new(AtomicBool::new(false));
    let sender = {
        let (shared, done) = (Arc::clone(&shared), Arc::clone(&done));
        std::thread::Builder::new()
            .name("mock-ur-state".into())
            .spawn(move || send_state(&shared, &done, writer))
    };
    let mut reader = BufReader::new(stream);
    let mut program: Option<Vec<String>> = None;
    while let Ok(line) = read_line_bounded(&mut reader, MAX_LINE_LEN) {
        handle_line(&shared, &mut program, line.trim());
    }
    done.store(true, Ordering::SeqCst);
    if let Ok(t) = sender {
        let _ = t.join();
    }
}

fn send_state(shared: &Shared, done: &AtomicBool, mut writer: TcpStream) {
    let period = Duration::from_secs_f64(1.0 / STATE_HZ);
    let kinematics = shared.config.kinematics();
    let mut next = Instant::now();
    while !done.load(Ordering::SeqCst) && !shared.stop.load(Ordering::SeqCst) {
        let snap = shared.snapshot();
        let slider = lock(&shared.io).speed_slider;
        let Ok(bytes) = encode_robot_state(&robot_state(&snap, slider, kinematics)) else {
            return;
        };
        if writer.write_all(&bytes).is_err() {
            return;
        }
        next += period;
        // Sleep in short slices so a closed connection ends the thread promptly.
        while Instant::now() < next && !done.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(10).min(next - Instant::now()));
        }
        // After a stall, carry on from now rather than sending a burst.
        next = next.max(Instant::now());
    }
}

/// Whether a line opens a block that a later `end` closes.
fn opens_block(line: &str) -> bool {
    let word = line.split(|c: char| !c.is_ascii_alphanumeric()).next();
    matches!(
        word,
        Some("def" | "sec" | "thread" | "if" | "while" | "for")
    ) && line.ends_with(':')
}

fn handle_line(shared: &Shared, program: &mut Option<Vec<String>>, line: &str) {
    if let Some(lines) = program.as_mut() {
        lines.push(line.to_string());
        let depth: i64 = lines
            .iter()
            .map(|l| match l.as_str() {
                "end" => -1,
                l if opens_block(l) => 1,
                _ => 0,
            })
            .sum();
        // Closed, or too long to be a program the mock could run: judge it now.
        if (depth <= 0 || lines.len() > MAX_PROGRAM_LINES)
            && let Some(lines) = program.take()
        {
            run_program(shared, &lines);
        }
        return;
    }
    if line.is_empty() {
        return;
    }
    if (line.starts_with("def ") || line.starts_with("sec ")) && line.ends_with(':') {
        *program = Some(vec![line.to_string()]);
        return;
    }
    run(shared, line, line);
}

/// A `def` program: runs when its body is exactly one statement the mock can run.
fn run_program(shared: &Shared, lines: &[String]) {
    let text = lines.join("\n");
    let body: Vec<&str> = lines
        .iter()
        .skip(1)
        .map(String::as_str)
        .filter(|l| !l.is_empty() && *l != "end" && !l.starts_with('#'))
        .collect();
    match body.as_slice() {
        [statement] if lines.last().map(String::as_str) == Some("end") => {
            run(shared, &text, statement);
        }
        _ => {
            let why = "the mock runs programs of one move or stop only".to_string();
            tracing::info!(program = text, "mock UR: program not executed");
            shared.record_script(&text, Some(why));
        }
    }
}

/// Runs one statement (`record` is what is recorded: the line or the whole program).
fn run(shared: &Shared, record: &str, statement: &str) {
    // `stopl(a)` / `stopj(a)` with a numeric deceleration: halt.
    let stop_arg = statement
        .strip_prefix("stopl(")
        .or_else(|| statement.strip_prefix("stopj("))
        .and_then(|r| r.strip_suffix(')'));
    if let Some(arg) = stop_arg
        && arg
            .trim()
            .parse::<f64>()
            .is_ok_and(|a| a.is_finite() && a > 0.0)
    {
        shared.with_sim(|s, now| s.halt(now));
        shared.record_script(record, None);
        return;
    }
    match parse_script_move(statement) {
        Ok(cmd) => match shared.with_sim(|s, now| s.start_move(&cmd, now)) {
            Ok(()) => {
                tracing::debug!(statement, "mock UR: move started");
                shared.record_script(record, None);
            }
            Err(why) => {
                tracing::info!(statement, why, "mock UR: move not executed");
                shared.record_script(record, Some(why));
            }
        },
        Err(e) => {
            tracing::info!(statement, error = %e, "mock UR: script rejected");
            shared.record_script(record, Some(e.to_string()));
        }
    }
}
