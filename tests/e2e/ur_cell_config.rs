//! config/cell.toml: the `[arm.ur]` table is a valid UR client config, and every viewpoint of
//! the scenario it names passes the command gate with its hand-eye transform (the template's
//! workspace fits its hemisphere).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod_stages::domain::Hemisphere;
use aod_stages::pose::{camera_pose, tcp_pose};
use aod_stages::robot::ArmError;
use aod_stages::ur::{CommandGate, UrConfig};
use nalgebra::Vector3;
use std::path::Path;

fn cell() -> toml::Table {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/cell.toml");
    toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The template's `[arm.ur]` with the robot's address a user sets (the template's own
/// placeholder is refused, see below).
fn ur(root: &toml::Table) -> UrConfig {
    let mut cfg: UrConfig = root["arm"]["ur"].clone().try_into().unwrap();
    cfg.host = "127.0.0.1".into();
    cfg
}

#[test]
fn cell_toml_robot_host_is_refused_until_set() {
    let cfg: UrConfig = cell()["arm"]["ur"].clone().try_into().unwrap();
    let e = cfg.validate().unwrap_err();
    assert!(e.contains("placeholder"), "{e}");
}

#[test]
fn cell_toml_arm_table_is_a_valid_ur_config() {
    let root = cell();
    assert_eq!(root["arm"]["backend"].as_str(), Some("ur"));
    assert_eq!(root["capture"]["backend"].as_str(), Some("realsense"));
    let cfg = ur(&root);
    cfg.validate().unwrap();
    assert_eq!(cfg.ports.rtde, 30004);
    assert!(
        !cfg.power_on,
        "a real cell powers on from the pendant by default"
    );
}

#[test]
fn every_s3_viewpoint_fits_the_cell_workspace() {
    let root = cell();
    let cfg = ur(&root);
    let scenario_path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(root["scenario"].as_str().unwrap());
    let scenario: toml::Table =
        toml::from_str(&std::fs::read_to_string(scenario_path).unwrap()).unwrap();
    let radius = scenario["radius"].as_float().unwrap();
    let c: Vec<f64> = scenario["centre"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_float().unwrap())
        .collect();
    let h = Hemisphere::new(radius, Vector3::new(c[0], c[1], c[2])).unwrap();
    let he: aod_stages::pose::HandEye = root["arm"]["hand_eye"].clone().try_into().unwrap();
    let he = he.isometry().unwrap();
    let gate = CommandGate::new(&cfg).unwrap();
    for cell in h.cells() {
        let cam = camera_pose(&h, cell, &Vector3::z()).unwrap();
        let tcp = tcp_pose(&cam, &he);
        gate.check(&tcp, 1)
            .unwrap_or_else(|e| panic!("{cell}: {e}"));
    }
    // And a target under the table is refused.
    let mut low = tcp_pose(
        &camera_pose(&h, h.cell_at_degrees(0.0, 0.0), &Vector3::z()).unwrap(),
        &he,
    );
    low.0[2] = -0.1;
    assert!(matches!(gate.check(&low, 1), Err(ArmError::Refused(_))));
}
