//! The whole loop in one process over the in-process transport: deterministic for a seed,
//! and it reaches the S1 target.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use aod::hardware::ConfiguredHardware;
use aod_pipeline::config::PipelineConfig;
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

#[test]
fn in_process_loop_reaches_the_s1_target_deterministically() {
    let c = config(7);
    let mut lines = Vec::new();
    let a = run_in_process(&c, &ConfiguredHardware::new(&c).unwrap(), &mut |p| {
        lines.push(p.to_string())
    });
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
    let b = run_in_process(&c, &ConfiguredHardware::new(&c).unwrap(), &mut |_| {}).summary;
    assert_eq!(b.trajectory, s.trajectory);
    assert_eq!(b.final_confidence, s.final_confidence);
}

#[test]
fn in_process_loop_stops_at_the_step_limit() {
    let mut c = config(3);
    c.file.max_steps = 2;
    // A threshold nothing measures: only the step limit can end the run.
    c.scenario.file.threshold = f64::INFINITY;
    let o = run_in_process(&c, &ConfiguredHardware::new(&c).unwrap(), &mut |_| {});
    assert!(o.error.is_none());
    assert!(!o.summary.reached);
    assert_eq!(o.summary.stop, "step_limit");
    assert_eq!(o.summary.steps, 2);
    assert_eq!(o.summary.detections_applied, 2);
}
