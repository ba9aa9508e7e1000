//! At the send boundary: no sequence of planner outputs makes the client send a pose outside
//! the workspace or a move over the limits. Checked on what the mock controller received.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_drivers::ur::UrDriver;
use aod_hw_mocks::ur_mock::{MockUrConfig, MockUrController};
use aod_stages::domain::{Cell, Hemisphere};
use aod_stages::pose::TcpPose;
use aod_stages::pose::{HandEye, camera_pose, tcp_pose};
use aod_stages::robot::ArmDriver;
use aod_stages::ur::urscript::parse_move;
use aod_stages::ur::{Limits, Tolerances, UrConfig, UrPorts};
use nalgebra::Vector3;
use proptest::prelude::*;
use std::time::Duration;

fn config(ports: aod_hw_mocks::ur_mock::MockUrPorts, speed: f64, accel: f64) -> UrConfig {
    UrConfig {
        ports: UrPorts::from(ports),
        rtde_frequency: 125.0,
        acceleration: accel,
        speed,
        tolerances: Tolerances::default(),
        stale_timeout_s: 1.0,
        limits: Limits {
            max_speed: 0.5,
            max_acceleration: 1.5,
        },
        ..UrConfig::example()
    }
}

fn arb_target() -> impl Strategy<Value = Option<TcpPose>> {
    let raw = proptest::array::uniform6(prop_oneof![
        6 => -1.5f64..1.5,
        1 => Just(f64::NAN),
        1 => Just(f64::NEG_INFINITY),
        1 => any::<f64>(),
    ])
    .prop_map(|p| Some(TcpPose(p)));
    let grid = (
        0usize..220,
        0.1f64..0.6,
        proptest::array::uniform3(-0.5f64..1.0),
    )
        .prop_map(|(i, r, c)| {
            let h = Hemisphere::new(r, Vector3::from(c))?;
            let cam = camera_pose(&h, Cell::from_index(i)?, &Vector3::z()).ok()?;
            let he = HandEye {
                translation: [0.0, 0.0, 0.05],
                rotation: [0.0; 3],
            }
            .isometry()
            .ok()?;
            Some(tcp_pose(&cam, &he))
        });
    // Viewpoints on the cell's own hemisphere: mostly inside the band, so moves get sent.
    let cell = (0usize..220, 0.15f64..0.55).prop_map(|(i, r)| {
        let h = Hemisphere::new(r, Vector3::new(0.5, 0.0, 0.1))?;
        let cam = camera_pose(&h, Cell::from_index(i)?, &Vector3::z()).ok()?;
        Some(tcp_pose(&cam, &nalgebra::Isometry3::identity()))
    });
    prop_oneof![2 => raw, 1 => grid, 3 => cell]
}

/// A config over its speed or acceleration limit is refused before anything is sent.
#[test]
fn a_config_over_its_limits_is_refused() {
    let m = MockUrController::spawn(MockUrConfig {
        powered: true,
        ..MockUrConfig::ephemeral()
    })
    .unwrap();
    for (speed, accel) in [(0.6, 1.0), (0.3, 1.8)] {
        let d = UrDriver::connect(&config(m.ports(), speed, accel));
        assert!(d.is_err(), "speed {speed}, acceleration {accel} accepted");
    }
    assert!(m.scripts().is_empty());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    #[test]
    fn the_controller_never_receives_an_unsafe_move(
        steps in proptest::collection::vec((arb_target(), 0u64..3), 1..15),
        // Within the limits of `config` (over them: `a_config_over_its_limits_is_refused`).
        speed in 0.05f64..=0.5, accel in 0.05f64..=1.5,
    ) {
        let m = MockUrController::spawn(MockUrConfig { powered: true, ..MockUrConfig::ephemeral() }).unwrap();
        let cfg = config(m.ports(), speed, accel);
        let mut d = UrDriver::connect(&cfg).unwrap();
        for _ in 0..200 {
            if d.poll().is_ok() { break; }
        }
        let mut sent = 0usize;
        // Sequence numbers mostly rise, sometimes repeat (a replayed command).
        let mut seq = 0u64;
        for (target, step) in steps {
            seq += step;
            let Some(target) = target else { continue };
            if d.move_to(&target, seq).is_ok() {
                sent += 1;
            }
            let _ = d.poll();
        }
        for _ in 0..2000 {
            if m.scripts().len() >= sent { break; }
            std::thread::sleep(Duration::from_millis(1));
        }
        let scripts = m.scripts();
        if std::env::var_os("UR_PROPS_VERBOSE").is_some() {
            eprintln!("sent {sent} moves");
        }
        prop_assert_eq!(scripts.len(), sent, "one script line per accepted move");
        for rec in scripts {
            prop_assert!(rec.rejected.is_none(), "{:?}", rec);
            let cmd = parse_move(&rec.text).unwrap();
            let p = cmd.pose.0;
            prop_assert!(cfg.workspace.contains([p[0], p[1], p[2]]).is_ok(), "{}", rec.text);
            prop_assert!(cmd.speed > 0.0 && cmd.speed <= cfg.limits.max_speed);
            prop_assert!(cmd.acceleration > 0.0 && cmd.acceleration <= cfg.limits.max_acceleration);
        }
    }
}
