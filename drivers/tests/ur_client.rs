//! The UR client (`aod_stages::ur`) against the mock controller over loopback: every command,
//! every fault. Each test runs under a watchdog; loops are bounded by poll counts.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_drivers::ur::Dashboard;
use aod_drivers::ur::UrDriver;
use aod_hw_mocks::ur_mock::{Fault, MockUrConfig, MockUrController, MockUrHandle, MockUrPorts};
use aod_stages::pose::TcpPose;
use aod_stages::pose::pose_distance;
use aod_stages::robot::{ArmDriver, ArmError, ArmStatus, SafetyStatus};
use aod_stages::ur::urscript::parse_move;
use aod_stages::ur::{Backoff, Limits, MoveKind, RobotMode, Tolerances, UrConfig, UrPorts};
use std::net::SocketAddr;
use std::sync::mpsc;
use std::time::Duration;

/// Runs `f` on a thread and fails the test if it does not finish within `secs`.
fn watchdog<F: FnOnce() + Send + 'static>(secs: u64, f: F) {
    let (tx, rx) = mpsc::channel();
    let t = std::thread::spawn(move || {
        f();
        let _ = tx.send(());
    });
    match rx.recv_timeout(Duration::from_secs(secs)) {
        Ok(()) => t.join().unwrap(),
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            // The test body panicked: re-raise its panic.
            if let Err(e) = t.join() {
                std::panic::resume_unwind(e);
            }
        }
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("watchdog: test hung for {secs} s"),
    }
}

/// The mock's wait before a protective stop may be unlocked (5 s on a real controller).
const UNLOCK_DELAY_S: f64 = 0.2;

const HOME: [f64; 6] = [0.5, 0.0, 0.45, 0.0, std::f64::consts::PI, 0.0];

fn mock(powered: bool) -> MockUrHandle {
    MockUrController::spawn(MockUrConfig {
        powered,
        power_delay_s: 0.05,
        protective_stop_unlock_delay_s: UNLOCK_DELAY_S,
        initial_pose: HOME,
        ..MockUrConfig::ephemeral()
    })
    .unwrap()
}

fn config(ports: MockUrPorts) -> UrConfig {
    UrConfig {
        ports: UrPorts::from(ports),
        acceleration: 1.0,
        speed: 0.5,
        tolerances: Tolerances {
            position_m: 1e-4,
            angle_rad: 1e-3,
            speed_m_s: 1e-3,
            angular_speed_rad_s: 1e-2,
            samples: 3,
        },
        stale_timeout_s: 1.0,
        backoff: Backoff {
            initial_s: 0.05,
            max_s: 0.2,
        },
        limits: Limits {
            max_speed: 0.5,
            max_acceleration: 1.5,
        },
        ..UrConfig::example()
    }
}

/// Polls until `done` says so (errors are passed to `done` too); at most `max` polls.
fn poll_until(
    d: &mut UrDriver,
    max: usize,
    mut done: impl FnMut(&Result<ArmStatus, ArmError>) -> bool,
) -> Result<ArmStatus, ArmError> {
    for _ in 0..max {
        let r = d.poll();
        if done(&r) {
            return r;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("condition not reached in {max} polls");
}

fn first_status(d: &mut UrDriver) -> ArmStatus {
    poll_until(d, 500, |r| r.is_ok()).unwrap()
}

/// A powered mock controller and a driver connected to it that has its first status.
fn connected() -> (MockUrHandle, UrDriver) {
    let m = mock(true);
    let mut d = UrDriver::connect(&config(m.ports())).unwrap();
    first_status(&mut d);
    (m, d)
}

/// The accepted script lines, once the mock has received at least `n` lines in all (bounded
/// wait: the mock reads the socket on its own thread).
fn accepted_after(m: &MockUrHandle, n: usize) -> Vec<String> {
    for _ in 0..2000 {
        if m.scripts().len() >= n {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    accepted(m)
}

fn accepted(m: &MockUrHandle) -> Vec<String> {
    m.scripts()
        .into_iter()
        .filter(|s| s.rejected.is_none())
        .map(|s| s.text)
        .collect()
}

const TARGET: TcpPose = TcpPose([0.55, 0.05, 0.42, 0.0, std::f64::consts::PI, 0.0]);

/// After one accepted move, a fresh command (seq 3) is sent, accepted as the second, and
/// settles.
fn moves_again(m: &MockUrHandle, d: &mut UrDriver) {
    d.move_to(&TARGET, 3).unwrap();
    assert_eq!(accepted_after(m, 2).len(), 2);
    poll_until(d, 2000, |r| r.as_ref().unwrap().settled).unwrap();
}

#[test]
fn dashboard_replies_like_a_controller() {
    watchdog(30, || {
        let m = mock(false);
        let addr = SocketAddr::from(([127, 0, 0, 1], m.ports().dashboard));
        let mut d = Dashboard::connect(addr, Duration::from_secs(2)).unwrap();
        assert_eq!(d.banner(), "Connected: Universal Robots Dashboard Server");
        assert_eq!(d.robot_mode().unwrap(), RobotMode::PowerOff);
        assert_eq!(d.safety_status().unwrap(), SafetyStatus::Normal);
        assert_eq!(d.is_in_remote_control().unwrap(), Some(true));
        d.power_on().unwrap();
        for _ in 0..1000 {
            if d.robot_mode().unwrap() == RobotMode::Idle {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(d.robot_mode().unwrap(), RobotMode::Idle);
        d.brake_release().unwrap();
        for _ in 0..1000 {
            if d.robot_mode().unwrap() == RobotMode::Running {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(d.robot_mode().unwrap(), RobotMode::Running);
        assert_eq!(d.command("get robot model").unwrap(), "UR5");
        assert_eq!(d.command("running").unwrap(), "Program running: false");
        assert_eq!(
            d.command("frobnicate").unwrap(),
            "could not understand: 'frobnicate'"
        );
        assert!(
            d.command("PolyscopeVersion")
                .unwrap()
                .starts_with("URSoftware 5.")
        );
        m.inject(Fault::ProtectiveStop);
        assert_eq!(d.safety_status().unwrap(), SafetyStatus::ProtectiveStop);
        // Refused until the controller's delay after the stop has passed.
        assert!(d.unlock_protective_stop().is_err());
        std::thread::sleep(Duration::from_secs_f64(UNLOCK_DELAY_S + 0.05));
        d.unlock_protective_stop().unwrap();
        assert_eq!(d.safety_status().unwrap(), SafetyStatus::Normal);
        assert_eq!(d.command("quit").unwrap(), "Disconnected");
    });
}

#[test]
fn connect_powers_on_and_a_move_settles_at_the_target() {
    watchdog(60, || {
        let m = mock(false);
        let mut d = UrDriver::connect(&config(m.ports())).unwrap();
        assert_eq!(d.controller_version(), [5, 11, 1, 108318]);
        // Before any command the arm counts as settled where it stands.
        let s = poll_until(&mut d, 500, |r| r.as_ref().is_ok_and(|s| s.settled)).unwrap();
        assert_eq!(s.last_command_seq, 0);
        assert_eq!(s.safety, SafetyStatus::Normal);
        assert!(pose_distance(&s.pose, &TcpPose(HOME)).0 < 1e-9);
        d.move_to(&TARGET, 1).unwrap();
        let lines = accepted_after(&m, 1);
        assert_eq!(lines.len(), 1, "{lines:?}");
        let cmd = parse_move(&lines[0]).unwrap();
        assert_eq!(cmd.kind, MoveKind::Movel);
        assert_eq!((cmd.acceleration, cmd.speed), (1.0, 0.5));
        assert!(pose_distance(&cmd.pose, &TARGET).0 < 1e-6);
        let mut saw_moving = false;
        let s = poll_until(&mut d, 2000, |r| {
            let s = r.as_ref().unwrap();
            if !s.settled {
                saw_moving |= pose_distance(&s.pose, &TARGET).0 > 1e-3;
            }
            s.settled
        })
        .unwrap();
        assert!(saw_moving, "the arm was reported settled before it moved");
        let (dp, da) = pose_distance(&s.pose, &TARGET);
        assert!(dp < 1e-4 && da < 1e-3, "{dp} {da}");
        assert_eq!(s.last_command_seq, 1);
        // The same sequence number is never executed twice.
        assert!(matches!(d.move_to(&TARGET, 1), Err(ArmError::Refused(_))));
        assert_eq!(accepted(&m).len(), 1);
    });
}

#[test]
fn movej_is_sent_as_movej() {
    watchdog(60, || {
        let m = mock(true);
        let mut cfg = config(m.ports());
        cfg.move_kind = MoveKind::Movej;
        cfg.speed = 0.4;
        let mut d = UrDriver::connect(&cfg).unwrap();
        first_status(&mut d);
        d.move_to(&TARGET, 7).unwrap();
        let lines = accepted_after(&m, 1);
        assert!(lines[0].starts_with("movej(p["), "{lines:?}");
        let s = poll_until(&mut d, 3000, |r| r.as_ref().unwrap().settled).unwrap();
        assert!(pose_distance(&s.pose, &TARGET).0 < 1e-4);
    });
}

#[test]
fn refusals_send_nothing() {
    watchdog(30, || {
        let (m, mut d) = connected();
        let outside = TcpPose([0.5, 0.0, 0.9, 0.0, 3.0, 0.0]);
        assert!(matches!(d.move_to(&outside, 1), Err(ArmError::Refused(_))));
        let nan = TcpPose([f64::NAN, 0.0, 0.4, 0.0, 3.0, 0.0]);
        assert!(matches!(d.move_to(&nan, 2), Err(ArmError::Refused(_))));
        assert!(m.scripts().is_empty());
        // A refused seq was not executed, so it may be used for a valid target.
        d.move_to(&TARGET, 2).unwrap();
        assert_eq!(accepted_after(&m, 1).len(), 1);
    });
}

#[test]
fn power_off_without_power_on_and_local_control_are_refused() {
    watchdog(30, || {
        let m = mock(false);
        let mut cfg = config(m.ports());
        cfg.power_on = false;
        let e = UrDriver::connect(&cfg).err().unwrap();
        assert!(
            matches!(&e, ArmError::Refused(s) if s.contains("POWER_OFF")),
            "{e}"
        );
        let m = MockUrController::spawn(MockUrConfig {
            remote_control: false,
            powered: true,
            ..MockUrConfig::ephemeral()
        })
        .unwrap();
        let e = UrDriver::connect(&config(m.ports())).err().unwrap();
        assert!(
            matches!(&e, ArmError::Refused(s) if s.contains("local control")),
            "{e}"
        );
    });
}

#[test]
fn protective_stop_stops_the_loop_and_nothing_is_resent() {
    watchdog(60, || {
        let m = mock(true);
        let cfg = config(m.ports());
        let mut d = UrDriver::connect(&cfg).unwrap();
        first_status(&mut d);
        d.move_to(&TARGET, 1).unwrap();
        assert_eq!(accepted_after(&m, 1).len(), 1);
        m.inject(Fault::ProtectiveStop);
        let e = poll_until(&mut d, 500, |r| r.is_err()).unwrap_err();
        assert_eq!(e, ArmError::SafetyStop(SafetyStatus::ProtectiveStop));
        assert!(matches!(
            d.move_to(&TARGET, 2),
            Err(ArmError::SafetyStop(SafetyStatus::ProtectiveStop))
        ));
        // An operator clears the stop; the driver does not resend the interrupted move.
        std::thread::sleep(Duration::from_secs_f64(UNLOCK_DELAY_S + 0.05));
        let addr = SocketAddr::from(([127, 0, 0, 1], m.ports().dashboard));
        Dashboard::connect(addr, Duration::from_secs(2))
            .unwrap()
            .unlock_protective_stop()
            .unwrap();
        let s = poll_until(&mut d, 500, |r| r.is_ok()).unwrap();
        assert!(!s.settled, "the cancelled move must not count as settled");
        for _ in 0..20 {
            assert!(!d.poll().unwrap().settled);
        }
        assert_eq!(accepted(&m).len(), 1);
        assert!(!m.is_moving());
        // A fresh command moves again; the old seq stays refused.
        assert!(matches!(d.move_to(&TARGET, 1), Err(ArmError::Refused(_))));
        moves_again(&m, &mut d);
    });
}

#[test]
fn emergency_stop_is_reported() {
    watchdog(30, || {
        let (m, mut d) = connected();
        m.inject(Fault::EmergencyStop);
        let e = poll_until(&mut d, 500, |r| r.is_err()).unwrap_err();
        assert_eq!(e, ArmError::SafetyStop(SafetyStatus::RobotEmergencyStop));
    });
}

#[test]
fn dropped_connection_reconnects_with_backoff_and_does_not_resend() {
    watchdog(60, || {
        let (m, mut d) = connected();
        d.move_to(&TARGET, 1).unwrap();
        assert_eq!(accepted_after(&m, 1).len(), 1);
        m.inject(Fault::DropConnections);
        let e = poll_until(&mut d, 500, |r| r.is_err()).unwrap_err();
        assert!(matches!(e, ArmError::Disconnected(_)), "{e}");
        assert!(matches!(
            d.move_to(&TARGET, 2),
            Err(ArmError::Disconnected(_))
        ));
        let s = poll_until(&mut d, 2000, |r| r.is_ok()).unwrap();
        assert!(!s.settled);
        assert!(d.is_connected());
        assert_eq!(accepted(&m).len(), 1, "nothing is resent after a reconnect");
        moves_again(&m, &mut d);
    });
}

#[test]
fn frozen_rtde_stream_is_stale() {
    watchdog(60, || {
        let (m, mut d) = connected();
        m.inject(Fault::FreezeRtde);
        let e = poll_until(&mut d, 2000, |r| r.is_err()).unwrap_err();
        assert!(matches!(e, ArmError::Stale(_)), "{e}");
        assert!(d.move_to(&TARGET, 1).is_err());
        assert!(m.scripts().is_empty());
        m.inject(Fault::ResumeRtde);
        poll_until(&mut d, 2000, |r| r.is_ok()).unwrap();
        d.move_to(&TARGET, 2).unwrap();
        assert_eq!(accepted_after(&m, 1).len(), 1);
    });
}

#[test]
fn slow_motion_is_not_mistaken_for_settled() {
    watchdog(60, || {
        let (m, mut d) = connected();
        m.inject(Fault::SlowMotion(4.0));
        d.move_to(&TARGET, 1).unwrap();
        let mut unsettled_mid_path = 0;
        let s = poll_until(&mut d, 5000, |r| {
            let s = r
                .as_ref()
                .expect("slow motion is not a fault of the stream");
            let (dp, da) = pose_distance(&s.pose, &TARGET);
            if s.settled {
                assert!(dp < 1e-4 && da < 1e-3);
            } else if dp > 1e-3 {
                unsettled_mid_path += 1;
            }
            s.settled
        })
        .unwrap();
        assert!(unsettled_mid_path > 0);
        assert_eq!(s.last_command_seq, 1);
    });
}

#[test]
fn probe_reports_without_moving() {
    watchdog(30, || {
        let m = mock(false);
        let r = UrDriver::probe(&config(m.ports())).unwrap();
        assert_eq!(r.robot_mode, RobotMode::PowerOff, "probe must not power on");
        assert_eq!(r.remote_control, Some(true));
        assert_eq!(r.recipe_types[0], "DOUBLE");
        assert_eq!(r.recipe_types[4], "INT32");
        assert!(m.scripts().is_empty());
        drop(m);
    });
}

#[test]
fn unreachable_controller_is_disconnected() {
    watchdog(30, || {
        let m = mock(true);
        let cfg = config(m.ports());
        m.shutdown();
        let e = UrDriver::connect(&cfg).err().unwrap();
        assert!(matches!(e, ArmError::Disconnected(_)), "{e}");
    });
}

#[test]
fn reconnects_wait_for_the_backoff() {
    watchdog(30, || {
        let m = mock(true);
        let mut cfg = config(m.ports());
        // A long first wait: no second attempt can be due during this test.
        cfg.backoff = Backoff {
            initial_s: 20.0,
            max_s: 40.0,
        };
        let mut d = UrDriver::connect(&cfg).unwrap();
        first_status(&mut d);
        m.shutdown();
        let e = poll_until(&mut d, 500, |r| r.is_err()).unwrap_err();
        assert!(matches!(e, ArmError::Disconnected(_)), "{e}");
        assert_eq!(d.reconnect_failures(), 1);
        for _ in 0..100 {
            let e = d.poll().unwrap_err();
            assert!(
                matches!(&e, ArmError::Disconnected(s) if s.contains("reconnecting in")),
                "{e}"
            );
        }
        assert_eq!(
            d.reconnect_failures(),
            1,
            "no attempt before the backoff is over"
        );
        assert!(!d.is_connected());
    });
}

/// The hash of a nominal UR5e (the mock's robot by default).
const NOMINAL: &str = "calib_12788084448423163542";

#[test]
fn a_robot_of_another_calibration_is_refused_before_anything_moves() {
    watchdog(30, || {
        let m = MockUrController::spawn(MockUrConfig {
            powered: true,
            initial_pose: HOME,
            calibration_offset_rad: [0.001, 0.0, 0.0, 0.0, 0.0, 0.0],
            ..MockUrConfig::ephemeral()
        })
        .unwrap();
        let cfg = UrConfig {
            kinematics_checksum: Some(NOMINAL.into()),
            ..config(m.ports())
        };
        match UrDriver::connect(&cfg).err() {
            Some(ArmError::Calibration { expected, actual }) => {
                assert_eq!(expected, NOMINAL);
                assert_eq!(actual, "calib_8348896260172432921");
            }
            other => panic!("expected a calibration refusal, got {other:?}"),
        }
        assert!(m.scripts().is_empty(), "a script reached the robot");
    });
}

#[test]
fn the_configured_calibration_connects() {
    watchdog(30, || {
        let m = mock(true);
        let cfg = UrConfig {
            kinematics_checksum: Some(NOMINAL.into()),
            ..config(m.ports())
        };
        assert!(UrDriver::connect(&cfg).is_ok());
    });
}

#[test]
fn under_recover_an_emergency_stop_is_never_cleared() {
    watchdog(30, || {
        let m = mock(true);
        let cfg = UrConfig {
            on_protective_stop: aod_stages::ur::OnProtectiveStop::Recover,
            ..config(m.ports())
        };
        let mut d = UrDriver::connect(&cfg).unwrap();
        d.poll().unwrap();
        m.inject(Fault::EmergencyStop);
        for _ in 0..2000 {
            match d.poll() {
                Ok(s) => assert_ne!(s.safety, SafetyStatus::Clearing, "an e-stop being cleared"),
                Err(ArmError::SafetyStop(s)) => {
                    assert_eq!(s, SafetyStatus::RobotEmergencyStop);
                    return;
                }
                Err(e) => panic!("{e}"),
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        panic!("the emergency stop was never reported");
    });
}
