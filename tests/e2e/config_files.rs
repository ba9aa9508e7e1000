//! Every file shipped in config/ is loaded by its own loader: scenarios
//! (`aod_stages::scenario::Scenario`), scenes (`aod_hw_mocks::render::SceneConfig`), and the
//! hardware tables of every pipeline config (`aod::hardware::HardwareConfig`), the way `aod run`
//! loads them. (The pipeline files themselves are loaded by
//! `every_pipeline_file_in_config_loads` in pipeline/src/config.rs.)

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod::hardware::HardwareConfig;
use aod_hw_mocks::render::SceneConfig;
use aod_pipeline::config::PipelineConfig;
use aod_stages::scenario::Scenario;
use std::path::{Path, PathBuf};

/// The `*.toml` files of `config/<dir>`, sorted; fails when there are none (a moved folder
/// must not pass as an empty one).
fn shipped(dir: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(dir);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no config files in {}", dir.display());
    files
}

/// Every pipeline config shipped: config/*.toml and config/faults/*.toml.
fn pipeline_files() -> Vec<PathBuf> {
    [shipped(""), shipped("faults")].concat()
}

fn is_cell_template(p: &Path) -> bool {
    p.file_name().is_some_and(|n| n == "cell.toml")
}

#[test]
fn every_shipped_scenario_loads() {
    for p in shipped("scenarios") {
        Scenario::load(&p).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn every_shipped_scene_loads() {
    for p in shipped("scenes") {
        SceneConfig::load(&p).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn the_hardware_tables_of_every_shipped_pipeline_config_parse() {
    for p in pipeline_files().iter().filter(|p| !is_cell_template(p)) {
        let config = PipelineConfig::load(p).unwrap_or_else(|e| panic!("{e}"));
        HardwareConfig::from_pipeline(&config).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn only_the_ros2_mock_cell_starts_a_dds_participant() {
    // DDS discovers by multicast: every other shipped config leaves [ros2] off.
    for p in pipeline_files().iter().filter(|p| !is_cell_template(p)) {
        let config = PipelineConfig::load(p).unwrap_or_else(|e| panic!("{e}"));
        let ros2 = p.file_name().is_some_and(|n| n == "mock-ros2.toml");
        assert_eq!(config.file.ros2.is_some(), ros2, "{}", p.display());
    }
    let text = std::fs::read_to_string(crate::support::root().join("config/cell.toml")).unwrap();
    assert!(
        !text.lines().any(|l| l.trim() == "[ros2]"),
        "config/cell.toml"
    );
}

#[test]
fn the_cell_template_is_refused_until_its_robot_host_is_set() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/cell.toml");
    let config = PipelineConfig::load(&p).unwrap();
    let e = HardwareConfig::from_pipeline(&config)
        .expect_err("config/cell.toml's placeholder robot host was accepted")
        .to_string();
    assert!(e.contains("cell.toml"), "names the file: {e}");
    assert!(e.contains("arm.ur"), "names the table: {e}");
    assert!(e.contains("<robot-ip>"), "names the placeholder: {e}");
}

#[test]
fn the_cell_template_parses_once_its_robot_host_is_set() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/cell.toml");
    let mut config = PipelineConfig::load(&p).unwrap();
    config
        .file
        .arm
        .ur
        .as_mut()
        .expect("config/cell.toml has an [arm.ur] table")
        .insert("host".into(), "192.168.1.10".into());
    HardwareConfig::from_pipeline(&config).unwrap_or_else(|e| panic!("{e}"));
}

/// Every mock cell but the numerical reference (mock-oracle.toml) mounts its camera off the
/// flange, as a real cell does, and a rendered one is calibrated to the mount its scene draws
/// from: ignoring `[arm.hand_eye]` would move every viewpoint.
#[test]
fn the_mock_cells_mount_their_camera_off_the_flange_as_their_scene_does() {
    for p in pipeline_files().iter().filter(|p| !is_cell_template(p)) {
        let config = PipelineConfig::load(p).unwrap_or_else(|e| panic!("{e}"));
        let offset = config.hand_eye.translation.vector.norm();
        if p.file_name().is_some_and(|n| n == "mock-oracle.toml") {
            assert_eq!(offset, 0.0, "{}", p.display());
            continue;
        }
        assert!(offset > 0.05, "{}: camera at the flange", p.display());
        if let Some(scene) = &config.file.capture.scene {
            let scene = SceneConfig::load(scene).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(
                scene.camera.mount,
                config.file.arm.hand_eye,
                "{}: [arm.hand_eye] differs from its scene's camera.mount",
                p.display()
            );
        }
    }
}

#[test]
fn a_start_pose_for_the_in_process_mock_ur_is_refused_as_never_taking_effect() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/mock-ur.toml");
    let mut config = PipelineConfig::load(&p).unwrap();
    let pose = toml::Value::try_from([0.5, 0.0, 0.4, 0.0, 3.0, 0.0]).unwrap();
    config
        .file
        .arm
        .mock_ur
        .as_mut()
        .expect("config/mock-ur.toml has an [arm.mock_ur] table")
        .insert("initial_pose".into(), pose);
    let e = HardwareConfig::from_pipeline(&config)
        .expect_err("an [arm.mock_ur] initial_pose was accepted")
        .to_string();
    assert!(
        e.contains("arm.mock_ur.initial_pose"),
        "names the field: {e}"
    );
    assert!(e.contains("mock-ur.toml"), "names the file: {e}");
}

#[test]
fn a_render_cell_whose_field_of_view_differs_from_its_scenes_is_refused() {
    use aod_pipeline::launch::Hardware;
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/mock-render.toml");
    let mut config = PipelineConfig::load(&p).unwrap();
    config.file.capture.hfov_deg = 60.0;
    let hardware = aod::hardware::ConfiguredHardware::new(&config).unwrap();
    let e = hardware
        .frame_source(&config)
        .err()
        .expect("a field of view the scene's camera does not have was accepted");
    assert!(e.contains("capture.hfov_deg (60)"), "names the field: {e}");
    assert!(e.contains("camera.hfov_deg (69)"), "names the scene's: {e}");
}
