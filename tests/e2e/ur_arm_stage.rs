//! The arm stage (`aod_stages::stage::arm::ArmStage`) driving the real UR client against an
//! in-process mock controller: viewpoint → TCP pose → URScript → RTDE → settled.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::support;
use aod::hardware::MockedUrDriver;
use aod_hw_mocks::ur_mock::{Fault, MockUrConfig};
use aod_stages::domain::{Action, Hemisphere};
use aod_stages::pose::HandEye;
use aod_stages::robot::{ArmError, SafetyStatus};
use aod_stages::stage::StopReason;
use aod_stages::stage::arm::{ArmStage, CommandOutcome, Workspace, viewpoint_pose};
use aod_stages::ur::{UrConfig, WorkspaceBand};
use nalgebra::{Isometry3, Vector3};
use std::time::Duration;

fn ur_config(h: &Hemisphere) -> UrConfig {
    let c = h.centre;
    let text = format!(
        r#"
        host = "127.0.0.1"
        rtde_frequency = 250.0
        acceleration = 2.0
        speed = 1.0
        power_on = true
        stale_timeout_s = 1.0
        [tolerances]
        position_m = 0.0005
        angle_rad = 0.002
        speed_m_s = 0.001
        angular_speed_rad_s = 0.01
        samples = 3
        [workspace]
        box_min = [{}, {}, {}]
        box_max = [{}, {}, {}]
        [limits]
        max_speed = 1.0
        max_acceleration = 2.0
        "#,
        c.x - 0.5,
        c.y - 0.5,
        c.z - 0.1,
        c.x + 0.5,
        c.y + 0.5,
        c.z + 0.5
    );
    let mut cfg: UrConfig = toml::from_str(&text).unwrap();
    cfg.workspace.band = Some(WorkspaceBand {
        centre: [c.x, c.y, c.z],
        min_radius: h.radius - 0.02,
        max_radius: h.radius + 0.02,
        min_height: -0.02,
    });
    cfg.validate().unwrap();
    cfg
}

fn poll_until_settled(stage: &mut ArmStage) -> aod_stages::robot::ArmStatus {
    for _ in 0..3000 {
        if let Some(s) = stage.poll().unwrap() {
            return s;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("the arm never settled");
}

#[test]
fn arm_stage_walks_viewpoints_through_the_ur_client() {
    support::watchdog(Duration::from_secs(60), || {
        let h = Hemisphere::new(0.3, Vector3::new(0.45, 0.0, 0.05)).unwrap();
        let he = Isometry3::identity();
        let mut cell = h.cell_at_degrees(45.0, 180.0);
        let start = viewpoint_pose(&h, cell, &he);
        let mock = MockUrConfig {
            motion_time_scale: 0.2,
            power_delay_s: 0.01,
            ..MockUrConfig::ephemeral()
        };
        let driver = MockedUrDriver::spawn(&mock, &ur_config(&h), Some(start)).unwrap();
        let mut stage = ArmStage::new(Box::new(driver), Workspace::around(&h, 0.02, he));
        // The arm announces itself once at rest at the start pose.
        let s = poll_until_settled(&mut stage);
        assert_eq!(s.last_command_seq, 0);
        let mut seq = 0;
        for action in [
            Action::Right,
            Action::Up,
            Action::Up,
            Action::Left,
            Action::Down,
        ] {
            cell = cell.apply(action);
            seq += 1;
            let target = viewpoint_pose(&h, cell, &he);
            assert_eq!(
                stage.command(seq, &target, StopReason::Continue).unwrap(),
                CommandOutcome::Moving
            );
            let s = poll_until_settled(&mut stage);
            assert_eq!(s.last_command_seq, seq);
            let (d, a) = aod_stages::pose::pose_distance(&s.pose, &target);
            assert!(d < 0.0005 && a < 0.002, "{d} {a}");
        }
    });
}

#[test]
fn arm_stage_reports_a_protective_stop_from_the_controller() {
    support::watchdog(Duration::from_secs(60), || {
        let h = Hemisphere::new(0.3, Vector3::new(0.45, 0.0, 0.05)).unwrap();
        let he = Isometry3::identity();
        let cell = h.cell_at_degrees(45.0, 180.0);
        let mut driver = MockedUrDriver::spawn(
            &MockUrConfig {
                powered: true,
                ..MockUrConfig::ephemeral()
            },
            &ur_config(&h),
            Some(viewpoint_pose(&h, cell, &he)),
        )
        .unwrap();
        // Reach the mock before the stage owns the driver.
        use aod_stages::robot::ArmDriver;
        for _ in 0..500 {
            if driver.poll().is_ok() {
                break;
            }
        }
        driver.mock().inject(Fault::ProtectiveStop);
        let mut stage = ArmStage::new(Box::new(driver), Workspace::around(&h, 0.02, he));
        let mut got = None;
        for _ in 0..500 {
            match stage.poll() {
                Err(e) => {
                    got = Some(e);
                    break;
                }
                Ok(_) => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        assert_eq!(
            got,
            Some(ArmError::SafetyStop(SafetyStatus::ProtectiveStop))
        );
        let target = viewpoint_pose(&h, cell.apply(Action::Up), &he);
        assert!(stage.command(1, &target, StopReason::Continue).is_err());
    });
}

#[test]
fn proposed_pipeline_tables_walk_s1_viewpoints() {
    support::watchdog(Duration::from_secs(60), || {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/mock-ur.toml");
        let root: toml::Table = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let arm = &root["arm"];
        let ur: UrConfig = arm["ur"].clone().try_into().unwrap();
        ur.validate().unwrap();
        let mock: MockUrConfig = arm["mock_ur"].clone().try_into().unwrap();
        let tolerance = arm["workspace_tolerance"].as_float().unwrap();
        // S1: radius 3 at the origin, start at (e 45°, a 198°).
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        let he: HandEye = arm["hand_eye"].clone().try_into().unwrap();
        let he = he.isometry().unwrap();
        let mut cell = h.cell_at_degrees(45.0, 198.0);
        let driver =
            MockedUrDriver::spawn(&mock, &ur, Some(viewpoint_pose(&h, cell, &he))).unwrap();
        let mut stage = ArmStage::new(Box::new(driver), Workspace::around(&h, tolerance, he));
        poll_until_settled(&mut stage);
        for (seq, action) in [
            Action::Right,
            Action::Right,
            Action::Up,
            Action::Down,
            Action::Left,
        ]
        .into_iter()
        .enumerate()
        {
            cell = cell.apply(action);
            let target = viewpoint_pose(&h, cell, &he);
            let seq = seq as u64 + 1;
            stage.command(seq, &target, StopReason::Continue).unwrap();
            let s = poll_until_settled(&mut stage);
            assert_eq!(s.last_command_seq, seq);
            assert!(aod_stages::pose::pose_distance(&s.pose, &target).0 < 0.001);
        }
    });
}
