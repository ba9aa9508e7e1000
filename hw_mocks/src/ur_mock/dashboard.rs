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

fn respond(shared: &Shared, command: &str) -> (String, bool) {
    let delay = shared.config.power_delay_s;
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
        "power on" => shared.with_sim(|s, now| {
            if !s.remote_control {
                "Command is not allowed due to safety reasons".to_string()
            } else {
                if s.robot_mode == RobotMode::PowerOff {
                    s.change_mode(RobotMode::PowerOn, RobotMode::Idle, now, delay);
                }
                "Powering on".to_string()
            }
        }),
        "power off" => shared.with_sim(|s, now| {
            s.halt(now);
            s.robot_mode = RobotMode::PowerOff;
            "Powering off".to_string()
        }),
        "brake release" => shared.with_sim(|s, now| {
            if !s.remote_control {
                "Command is not allowed due to safety reasons".to_string()
            } else {
                if matches!(s.robot_mode, RobotMode::Idle | RobotMode::PowerOn) {
                    s.change_mode(s.robot_mode, RobotMode::Running, now, delay);
                }
                "Brake releasing".to_string()
            }
        }),
        "unlock protective stop" => shared.with_sim(|s, _| {
            if s.safety == 3 {
                s.safety = 1;
                "Protective stop releasing".to_string()
            } else {
                "Cannot unlock protective stop, robot is not in protective stop".to_string()
            }
        }),
        "close safety popup" => "closing safety popup".into(),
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
        "PolyscopeVersion" => {
            let [a, b, c, d] = shared.config.controller_version;
            format!("URSoftware {a}.{b}.{c}.{d} (Dec 06 2021)")
        }
        "get robot model" => "UR5".into(),
        other => format!("could not understand: '{other}'"),
    };
    (reply, false)
}
