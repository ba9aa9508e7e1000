//! The whole loop in one process over the in-process transport: deterministic for a seed,
//! and it reaches the S1 target.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod::hardware::ConfiguredHardware;
use aod_pipeline::config::PipelineConfig;
use aod_pipeline::stop::Stop;
use aod_pipeline::supervisor::run_in_process;
use std::path::Path;

fn config(seed: u64) -> PipelineConfig {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut c = PipelineConfig::load(&root.join("config/mock-oracle.toml")).unwrap();
    c.file.seed = seed;
    c.file.estimate.particles = Some(500);
    c.file.arm.move_time_ms = 0.0;
    c.file.capture.width = 160;
    c.file.capture.height = 120;
    c
}

/// `aod run --in-process` of `c` to its end, which must be without error.
fn live_run(c: &PipelineConfig) -> aod_pipeline::monitor::Summary {
    let live = run_in_process(
        c,
        &ConfiguredHardware::new(c).unwrap(),
        &Stop::new(),
        &mut |_| {},
    );
    assert!(
        live.error.is_none(),
        "{:?}",
        live.error.map(|e| e.to_string())
    );
    live.summary
}

/// The study's arm: kinematic, settling at once.
fn settled_arm(start: aod_stages::pose::TcpPose) -> Box<dyn aod_stages::robot::ArmDriver> {
    Box::new(aod_hw_mocks::kinematic_arm::KinematicArm::new(
        start,
        std::time::Duration::ZERO,
        aod_hw_mocks::kinematic_arm::ManualClock::new(),
    ))
}

#[test]
fn in_process_loop_reaches_the_s1_target_deterministically() {
    let c = config(7);
    let mut lines = Vec::new();
    let a = run_in_process(
        &c,
        &ConfiguredHardware::new(&c).unwrap(),
        &Stop::new(),
        &mut |p| lines.push(p.to_string()),
    );
    assert!(a.error.is_none(), "{:?}", a.error.map(|e| e.to_string()));
    let s = a.summary;
    assert!(s.reached, "{}", s.render());
    assert!(s.final_confidence.unwrap() >= c.scenario.file.threshold);
    assert_eq!(s.detections_applied, s.detections_produced);
    assert_eq!(s.trajectory.len() as u64, s.steps);
    assert_eq!(lines.len() as u64, s.steps, "one progress line per step");
    let start = c.scenario.start;
    assert_eq!(
        (s.trajectory[0].row, s.trajectory[0].col),
        (start.row, start.col)
    );
    // Neighbouring viewpoints only: every move is one of the five actions.
    for w in s.trajectory.windows(2) {
        let dr = (i32::from(w[1].row) - i32::from(w[0].row)).abs();
        let dc = (i32::from(w[1].col) - i32::from(w[0].col)).rem_euclid(20);
        assert!(dr + dc.min(20 - dc) <= 1, "{w:?}");
    }
    // Same seed, same run.
    let b = run_in_process(
        &c,
        &ConfiguredHardware::new(&c).unwrap(),
        &Stop::new(),
        &mut |_| {},
    )
    .summary;
    assert_eq!(b.trajectory, s.trajectory);
    assert_eq!(b.final_confidence, s.final_confidence);
}

#[test]
fn in_process_loop_stops_at_the_step_limit() {
    let mut c = config(3);
    c.file.max_steps = 2;
    // A threshold nothing measures: only the step limit can end the run.
    c.scenario.file.threshold = f64::INFINITY;
    let o = run_in_process(
        &c,
        &ConfiguredHardware::new(&c).unwrap(),
        &Stop::new(),
        &mut |_| {},
    );
    assert!(o.error.is_none());
    assert!(!o.summary.reached);
    assert_eq!(o.summary.stop, "step_limit");
    assert_eq!(o.summary.steps, 2);
    assert_eq!(o.summary.detections_applied, 2);
}

/// `aod run --in-process` and the study's loop in lock step (`aod study --sensor oracle`,
/// `aod_pipeline::lockstep`) decide alike: with the same config and seed, the same
/// viewpoints and the same measurements. The sensor misses (a detection model), and the
/// planners are two that model the misses, so the plan stage must have the scenario's sensor
/// model in both; the revisit rule is the study's.
#[test]
fn the_study_loop_with_the_oracle_makes_the_decisions_of_aod_run() {
    use aod_pipeline::lockstep::{self, Mission};
    use aod_stages::planner::Revisit;
    use aod_stages::seed::LoopSeeds;
    use aod_stages::sensor::DetectionModel;
    use aod_stages::sim::{Halt, Rules};
    use aod_stages::stage::capture::SyntheticPattern;
    use aod_stages::stage::detect::Oracle;
    use nalgebra::Isometry3;

    for planner in ["entropy", "dcee-sampled"] {
        let mut c = config(11);
        c.file.max_steps = 30;
        c.file.plan.planner = planner.to_string();
        c.file.plan.revisit = Revisit::Forbid;
        // Only the step limit ends the run: 30 decisions to compare.
        c.scenario.file.threshold = f64::INFINITY;
        let misses = DetectionModel {
            max_probability: 0.9,
            midpoint: 0.3,
            width: 0.1,
        };
        c.scenario.file.detection = Some(misses);
        c.scenario.sensor.detection = misses;
        let live = live_run(&c);
        assert_eq!(live.steps, 30);

        let rules = Rules {
            halt: Halt::Measured,
            revisit: Revisit::Forbid,
        };
        let particles = c.filter_config().particles;
        let mission = Mission::seeded(&c.scenario, planner, particles, c.file.seed, 29, rules);
        assert_eq!(mission.filter, c.filter_config());
        let seeds = LoopSeeds::derive(c.file.seed);
        let oracle = Oracle::new(
            c.scenario.simulated_sensor(),
            c.scenario.hemisphere,
            Isometry3::identity(),
            seeds.detector,
        );
        let camera = SyntheticPattern::new(c.frame_geometry().unwrap());
        let study =
            lockstep::run(&mission, Box::new(camera), Box::new(oracle), settled_arm).unwrap();

        let study_cells: Vec<(u8, u8)> = study.run.path.iter().map(|c| (c.row, c.col)).collect();
        let live_cells: Vec<(u8, u8)> = live.trajectory.iter().map(|v| (v.row, v.col)).collect();
        assert_eq!(study_cells, live_cells, "{planner}");
        assert!(
            study.measured.iter().any(Option::is_none),
            "{planner}: the sensor missed at least once"
        );
        assert_eq!(
            study.measured.last().copied().flatten(),
            live.final_confidence
        );
        assert_eq!(study.run.measurements, live.detections_applied);
    }
}

/// The study on pixels and `aod run` draw the same trial of the rendered twin for the same
/// seed, so a study's run replays with `aod run`: on config/mock.toml (the S1 twin, the twin's
/// detector, the study's revisit rule) at a small frame size, `aod run --in-process` and the
/// study's loop in lock step visit the same viewpoints, apply as many detections and end on
/// the same measured confidence, having detected something on the way. Another seed is
/// another trial.
#[test]
fn a_rendered_study_run_replays_with_aod_run_in_the_twin() {
    use aod_hw_mocks::render::{Resolution, SceneConfig, SyntheticCamera};
    use aod_pipeline::lockstep::{self, Mission};
    use aod_stages::planner::Revisit;
    use aod_stages::seed::LoopSeeds;
    use aod_stages::sim::{Halt, Rules};

    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let run = |seed: u64| {
        let mut c = PipelineConfig::load(&root.join("config/mock.toml")).unwrap();
        c.file.seed = seed;
        c.file.max_steps = 6;
        c.file.estimate.particles = Some(500);
        c.file.arm.move_time_ms = 0.0;
        c.file.capture.width = 320;
        c.file.capture.height = 180;
        assert_eq!(c.file.plan.revisit, Revisit::Forbid, "the study's rule");
        let live = live_run(&c);
        (c, live)
    };
    let (c, live) = run(5);
    let rules = Rules {
        halt: Halt::Measured,
        revisit: Revisit::Forbid,
    };
    let scene = SceneConfig::load(&root.join("config/scenes/s1.toml")).unwrap();
    assert!(scene.randomise.is_some());
    let resolution = Resolution {
        width: 320,
        height: 180,
    };
    let tables = aod::hardware::HardwareConfig::from_pipeline(&c).unwrap();
    let detector_config = tables.detector.unwrap();
    // The study's run of config seed `seed` (5 decisions, as `max_steps = 6` makes 6
    // measurements).
    let study = |seed: u64| {
        let particles = c.filter_config().particles;
        let mission = Mission {
            hand_eye: c.hand_eye,
            ..Mission::seeded(&c.scenario, "dcee", particles, seed, 5, rules)
        };
        let camera =
            SyntheticCamera::trial(&scene, LoopSeeds::derive(seed).world, resolution).unwrap();
        let detector = aod::hardware::load_detector(&detector_config).unwrap();
        lockstep::run(&mission, Box::new(camera), Box::new(detector), settled_arm).unwrap()
    };
    let replayed = study(5);
    let study_cells: Vec<(u8, u8)> = replayed.run.path.iter().map(|c| (c.row, c.col)).collect();
    let live_cells: Vec<(u8, u8)> = live.trajectory.iter().map(|v| (v.row, v.col)).collect();
    assert_eq!(study_cells, live_cells);
    assert_eq!(
        replayed.measured.last().copied().flatten(),
        live.final_confidence
    );
    assert_eq!(replayed.run.measurements, live.detections_applied);
    // The frames mattered: the detector saw something on the way (from the walled side's
    // start every frame could be a miss, and the paths would agree on the planner alone).
    assert!(
        replayed.measured.iter().any(Option::is_some),
        "{:?}",
        replayed.measured
    );
    // Another seed, another trial of the world.
    let world = |seed: u64| {
        SyntheticCamera::trial(&scene, LoopSeeds::derive(seed).world, resolution)
            .unwrap()
            .renderer()
            .scene()
            .clone()
    };
    assert_ne!(world(5), world(6));
    assert_eq!(world(5), world(5));
}
