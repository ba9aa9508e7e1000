//! The mock dashboard server: the connect banner, then one reply line per command line, worded
//! as a real e-Series controller words them.

use super::Shared;
use aod_stages::ur::dashboard::read_line_bounded;
use aod_stages::ur::{RobotMode, safety_status_name};
use std::io::{BufReader, Write};
use std::net::TcpStream;
use std::sync::Arc;

/// The longest command line the mock reads.
const MAX_COMMAND_LEN: usize = 1024;

/// The banner a real controller sends on connect.
pub const BANNER: &str = "Connected: Universal Robots Dashboard Server";

pub(crate) fn serve(stream: TcpStream, shared: Arc<Shared>) {
    let _guard = shared.register(&stream);
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    let mut reader = BufReader::new(stream);
    if writer.write_all(format!("{BANNER}\n").as_bytes()).is_err() {
        return;
    }
    while let Ok(line) = read_line_bounded(&mut reader, MAX_COMMAND_LEN) {
        let command = line.trim();
        let (reply, close) = respond(&shared, command);
        if writer.write_all(format!("{reply}\n").as_bytes()).is_err() || close {
            return;
        }
    }
}

/// What a controller in local control answers to a command that would change its state.
const LOCAL_CONTROL: &str = "Command is not allowed due to safety reasons";

fn respond(shared: &Shared, command: &str) -> (String, bool) {
    let step = shared.config.power_delay_s;
    let unlock_delay = shared.config.protective_stop_unlock_delay_s;
    // Commands that change the robot's state are refused in local control.
    let changes_state = matches!(
        command,
        "power on" | "power off" | "brake release" | "unlock protective stop" | "stop"
    );
    if changes_state && !shared.with_sim(|s, _| s.remote_control) {
        return (LOCAL_CONTROL.into(), false);
    }
    let reply = match command {
        "quit" => return ("Disconnected".into(), true),
        "robotmode" => shared.with_sim(|s, _| format!("Robotmode: {}", s.robot_mode.name())),
        "safetystatus" | "safetymode" => {
            let code = shared.with_sim(|s, _| s.safety);
            let name = safety_status_name(code).unwrap_or("FAULT");
            if command == "safetystatus" {
                format!("Safetystatus: {name}")
            } else {
                format!("Safetymode: {name}")
            }
        }
        "is in remote control" => shared.with_sim(|s, _| s.remote_control.to_string()),
        // POWER_OFF -> POWER_ON at once, IDLE a step later (brakes still on).
        "power on" => shared.with_sim(|s, now| {
            if s.robot_mode == RobotMode::PowerOff {
                s.transition(RobotMode::PowerOn, &[RobotMode::Idle], now, step);
            }
            "Powering on".to_string()
        }),
        "power off" => shared.with_sim(|s, now| {
            s.power_off(now);
            "Powering off".to_string()
        }),
        // From IDLE to RUNNING a step later; from POWER_OFF the controller powers on first.
        "brake release" => shared.with_sim(|s, now| {
            match s.robot_mode {
                RobotMode::PowerOff => s.transition(
                    RobotMode::PowerOn,
                    &[RobotMode::Idle, RobotMode::Running],
                    now,
                    step,
                ),
                RobotMode::PowerOn if s.is_changing_mode() => s.transition(
                    RobotMode::PowerOn,
                    &[RobotMode::Idle, RobotMode::Running],
                    now,
                    step,
                ),
                RobotMode::Idle => s.transition(RobotMode::Idle, &[RobotMode::Running], now, step),
                _ => {}
            }
            "Brake releasing".to_string()
        }),
        "unlock protective stop" => shared.with_sim(|s, now| {
            if s.safety != 3 {
                "Cannot unlock protective stop, robot is not in protective stop".to_string()
            } else if now - s.safety_since < unlock_delay {
                "Cannot unlock protective stop until 5s after occurrence. Always inspect cause \
                 of protective stop before unlocking"
                    .to_string()
            } else {
                s.safety = 1;
                "Protective stop releasing".to_string()
            }
        }),
        "close safety popup" => "closing safety popup".into(),
        "close popup" => "closing popup".into(),
        "stop" => shared.with_sim(|s, now| {
            s.halt(now);
            "Stopped".to_string()
        }),
        "running" => shared.with_sim(|s, _| format!("Program running: {}", s.is_moving())),
        "programState" => shared.with_sim(|s, _| {
            if s.is_moving() {
                "PLAYING <unnamed>".to_string()
            } else {
                "STOPPED <unnamed>".to_string()
            }
        }),
        "get loaded program" => "No program loaded".into(),
        "PolyscopeVersion" => {
            let [a, b, c, d] = shared.config.controller_version;
            format!("URSoftware {a}.{b}.{c}.{d} (Dec 06 2021)")
        }
        "version" => {
            let [a, b, c, d] = shared.config.controller_version;
            format!("{a}.{b}.{c}.{d}")
        }
        "get robot model" => "UR5".into(),
        other => format!("could not understand: '{other}'"),
    };
    (reply, false)
}
