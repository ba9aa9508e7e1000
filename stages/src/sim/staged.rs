//! One closed-loop run on the stage logic of `aod run`, in one thread and without a
//! transport: what `aod study --sensor render` (and `--sensor oracle`) runs many of in
//! parallel.
//!
//! Step `k = 0, 1, …, steps`, the camera at the TCP pose of the viewpoint
//! ([`viewpoint_pose`], as the plan stage commands it and the kinematic arm settles there):
//! the [`CaptureStage`] fills a frame from the [`FrameSource`] (the renderer), the
//! [`DetectStage`] measures on it with the [`Detector`] (YOLO, or the oracle), the
//! [`EstimateStage`] applies the detection to the particle filter, and the [`PlanStage`]
//! (built by [`PlanStage::for_scenario`], the sensor model handed to the planner) plans on
//! the filter's particles exactly as the plan process receives them, decides the next
//! viewpoint under the [`Revisit`](crate::planner::Revisit) rule, or ends the run.
//!
//! - [`Halt::Measured`]: the plan stage's own rule: the run has converged at `k` when the
//!   confidence measured there reaches the scenario's threshold (what `aod run` does).
//! - [`Halt::TrueConfidence`]: the run has converged at `k` when the scenario's reference
//!   model `C(pₖ, θ)` reaches the threshold, before measuring there (the numerical study's
//!   definition; for a rendered scenario θ is the model identified from the detector, not the
//!   detector itself).
//!
//! The step limit is `steps` moves (`steps + 1` measurements), as in [`super::simulate_with`];
//! `D` and `P` hold their last values after convergence, and [`StagedRun::run`] is a
//! [`RunResult`] like the numerical study's. The seeds are `aod run`'s ([`LoopSeeds`]), so a
//! run with the oracle makes the decisions `aod run` makes with the same config and seed
//! (`tests/e2e/run_inproc.rs`).
//!
//! ```
//! use aod_stages::scenario::Scenario;
//! use aod_stages::sim::staged::{self, LoopSeeds, Mission};
//! use aod_stages::sim::{Halt, Rules};
//! use aod_stages::stage::capture::{FrameGeometry, SyntheticPattern};
//! use aod_stages::stage::detect::Oracle;
//! use aod_stages::filter::particle::ParticleFilterConfig;
//! use nalgebra::Isometry3;
//! # let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml");
//! let scenario = Scenario::load(&path).unwrap();
//! let seeds = LoopSeeds::derive(7);
//! let mission = Mission {
//!     scenario: &scenario,
//!     planner: "dcee",
//!     variant: None,
//!     filter: ParticleFilterConfig { particles: 500, seed: seeds.filter, ..Default::default() },
//!     planner_seed: seeds.planner,
//!     steps: 20,
//!     rules: Rules { halt: Halt::TrueConfidence, ..Rules::default() },
//!     hand_eye: Isometry3::identity(),
//! };
//! let fly = || {
//!     let camera = SyntheticPattern::new(FrameGeometry::new(32, 24, 69.0).unwrap());
//!     let oracle = Oracle::new(scenario.simulated_sensor(), scenario.hemisphere,
//!                              Isometry3::identity(), seeds.detector);
//!     staged::run(&mission, Box::new(camera), Box::new(oracle)).unwrap()
//! };
//! let a = fly();
//! assert_eq!(a.run.path[0], scenario.start);
//! assert_eq!(a, fly());
//! ```

use super::{Halt, Rules, RunResult, SimError};
use crate::domain::Cell;
use crate::filter::particle::{ParticleFilter, ParticleFilterConfig, mix64};
use crate::planner;
use crate::scenario::Scenario;
use crate::stage::StopReason;
use crate::stage::arm::viewpoint_pose;
use crate::stage::capture::{CaptureError, CaptureStage, FrameSource};
use crate::stage::detect::{DetectError, DetectStage, Detector, FrameView};
use crate::stage::estimate::EstimateStage;
use crate::stage::plan::{PlanStage, StopRule};
use nalgebra::Isometry3;

/// The index of the detect stage in `aod run`'s stage order (arm, capture, detect, estimate,
/// plan): what its seed is derived with.
pub const DETECT_STAGE: usize = 2;
/// The index of the plan stage in the same order.
pub const PLAN_STAGE: usize = 4;

/// The seed of stage number `stage_index` of a loop whose config seed is `seed`: the one
/// derivation `aod run` (`aod_pipeline::launch`) and this loop use.
pub fn stage_seed(seed: u64, stage_index: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(stage_index as u64)
}

/// The seeds of one loop, derived from its config seed as `aod run` derives them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopSeeds {
    /// The particle filter's: the config seed itself (`PipelineConfig::filter_config`).
    pub filter: u64,
    /// The oracle detector's (the `Oracle` draws its noise from it and the step).
    pub detector: u64,
    /// The planner's.
    pub planner: u64,
}

impl LoopSeeds {
    /// The seeds of a loop whose config says `seed = seed`.
    pub fn derive(seed: u64) -> Self {
        LoopSeeds {
            filter: seed,
            detector: stage_seed(seed, DETECT_STAGE),
            planner: stage_seed(seed, PLAN_STAGE),
        }
    }
}

/// The config seed of run `run` of a study seeded with `seed`: the same for every method
/// (every method meets the same prior particles and detector noise: a paired comparison),
/// and below 2³² so that it can be written as `seed = …` in a pipeline config to replay the
/// run with `aod run`.
pub fn mission_seed(seed: u64, run: u64) -> u64 {
    mix64(seed ^ mix64(run)) >> 32
}

/// Everything a run needs besides the camera and the detector.
pub struct Mission<'a> {
    /// The scenario: grid, start, threshold, prior, sensor model, reference θ.
    pub scenario: &'a Scenario,
    /// The planner's name ([`planner::build`]).
    pub planner: &'a str,
    /// The planner's variant, if any.
    pub variant: Option<&'a str>,
    /// The particle filter, its seed used as given ([`LoopSeeds::filter`] for `aod run`'s).
    pub filter: ParticleFilterConfig,
    /// The planner's seed ([`LoopSeeds::planner`] for `aod run`'s).
    pub planner_seed: u64,
    /// Step limit (moves).
    pub steps: usize,
    /// What ends the run and which moves are admissible.
    pub rules: Rules,
    /// The camera's pose in the TCP frame (identity: the TCP is the optical centre).
    pub hand_eye: Isometry3<f64>,
}

impl<'a> Mission<'a> {
    /// The mission of a loop whose config seed is `seed` ([`LoopSeeds::derive`], `aod run`'s
    /// seeds), planner `planner` (no variant) and a particle filter of `particles` particles
    /// with the default ESS threshold and MH steps (those of the shipped pipeline configs);
    /// the camera is at the TCP.
    pub fn seeded(
        scenario: &'a Scenario,
        planner: &'a str,
        particles: usize,
        seed: u64,
        steps: usize,
        rules: Rules,
    ) -> Self {
        let seeds = LoopSeeds::derive(seed);
        Mission {
            scenario,
            planner,
            variant: None,
            filter: ParticleFilterConfig {
                particles,
                seed: seeds.filter,
                ..ParticleFilterConfig::default()
            },
            planner_seed: seeds.planner,
            steps,
            rules,
            hand_eye: Isometry3::identity(),
        }
    }
}

/// What one run did.
#[derive(Debug, Clone, PartialEq)]
pub struct StagedRun {
    /// Convergence, the `D` and `P` curves and the viewpoints, as in the numerical study;
    /// `path` lists the cell of every measurement as the detect stage reports it (`aod run`'s
    /// trajectory), then, when the run halted on the true confidence, the cell it halted at.
    pub run: RunResult,
    /// The confidence measured at every step, `None` for a missed detection.
    pub measured: Vec<Option<f64>>,
    /// Why the run ended: [`StopReason::Reached`] or [`StopReason::StepLimit`].
    pub stop: StopReason,
}

/// Why a run failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StagedError {
    /// The planner or the filter could not be built.
    #[error(transparent)]
    Build(#[from] SimError),
    /// The camera failed.
    #[error("step {step}: {source}")]
    Capture {
        /// The step.
        step: u64,
        /// The capture stage's error.
        source: CaptureError,
    },
    /// The detector failed.
    #[error("step {step}: detect: {source}")]
    Detect {
        /// The step.
        step: u64,
        /// The detect stage's error.
        source: DetectError,
    },
    /// A stage refused an input the loop gave it once only (cannot happen: every step has a
    /// new sequence number).
    #[error("step {step}: the {stage} stage saw this step already")]
    Replayed {
        /// The step.
        step: u64,
        /// The stage.
        stage: &'static str,
    },
}

/// Runs one mission with this camera and detector (see the module docs).
pub fn run(
    mission: &Mission<'_>,
    source: Box<dyn FrameSource>,
    detector: Box<dyn Detector>,
) -> Result<StagedRun, StagedError> {
    let s = mission.scenario;
    let h = s.hemisphere;
    let steps = mission.steps;
    let Rules { halt, revisit } = mission.rules;
    let threshold = s.file.threshold;
    let planner = planner::build(mission.planner, mission.variant, mission.planner_seed)
        .map_err(SimError::from)?;
    let rule = StopRule {
        threshold: match halt {
            Halt::Measured => threshold,
            Halt::TrueConfidence => f64::INFINITY,
        },
        max_steps: steps as u64 + 1,
    };
    let mut plan = PlanStage::for_scenario(planner, s, rule).with_revisit(revisit);
    let filter = ParticleFilter::from_scenario(&mission.filter, s).map_err(SimError::from)?;
    let mut estimate = EstimateStage::new(Box::new(filter), s.file.basis, h);
    let mut capture = CaptureStage::new(source);
    let mut detect = DetectStage::new(detector, h, mission.hand_eye);
    let geometry = capture.geometry();
    let mut frame = vec![0u8; geometry.len()];
    let target = h.position(s.best_cell().0);
    let mut cell: Cell = s.start;
    let mut distance = Vec::with_capacity(steps + 1);
    let mut variance = Vec::with_capacity(steps + 1);
    let mut path = Vec::new();
    let mut measured = Vec::new();
    let mut convergence = None;
    let mut stop = StopReason::StepLimit;
    let mut last_variance = estimate.estimator().covariance_trace();
    for k in 0..=steps {
        let step = k as u64;
        if halt == Halt::TrueConfidence && s.true_confidence(cell) >= threshold {
            path.push(cell);
            convergence = Some(k);
            stop = StopReason::Reached;
            distance.resize(steps + 1, (h.position(cell) - target).norm());
            variance.resize(steps + 1, last_variance);
            break;
        }
        // The arm has settled at the commanded pose (the kinematic arm's exact target).
        let pose = viewpoint_pose(&h, cell, &mission.hand_eye);
        let captured = capture
            .capture(step, &pose, &mut frame)
            .map_err(|source| StagedError::Capture { step, source })?;
        let (rgb, depth) = frame.split_at(geometry.rgb_len());
        let view = FrameView {
            geometry: captured.geometry,
            pose: captured.pose,
            step,
            rgb,
            depth,
        };
        // One message per service and step: sequence number step + 1 (`host::seq_of`).
        let seq = step + 1;
        let detection = detect
            .detect(seq, &view)
            .map_err(|source| StagedError::Detect { step, source })?
            .ok_or(StagedError::Replayed {
                step,
                stage: "detect",
            })?;
        let m = detection.measurement;
        // The estimate process rejects what does not decode to a finite measurement
        // (`host::measurement`) and plans on the unchanged belief as after a miss.
        let finite = m.position.iter().all(|v| v.is_finite())
            && m.outcome.confidence().is_none_or(f64::is_finite);
        let confidence = if finite {
            estimate.apply(seq, &m);
            m.outcome.confidence()
        } else {
            estimate.skip(seq);
            None
        };
        path.push(m.cell);
        measured.push(confidence);
        last_variance = estimate.estimator().covariance_trace();
        let d = (h.position(m.cell) - target).norm();
        distance.push(d);
        variance.push(last_variance);
        // The plan process sees the particles and weights the estimator published.
        let belief = estimate.estimator().particles();
        let out = plan
            .plan(&belief, m.cell, step, confidence)
            .ok_or(StagedError::Replayed {
                step,
                stage: "plan",
            })?;
        match out.stop {
            StopReason::Continue => cell = out.decision.target,
            StopReason::Reached => {
                convergence = Some(k);
                stop = StopReason::Reached;
                distance.resize(steps + 1, d);
                variance.resize(steps + 1, last_variance);
                break;
            }
            StopReason::StepLimit => break,
        }
    }
    Ok(StagedRun {
        run: RunResult {
            convergence,
            distance,
            variance,
            path,
            measurements: estimate.estimator().measurements(),
        },
        measured,
        stop,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::planner::Revisit;
    use crate::stage::capture::{FrameGeometry, SyntheticPattern};
    use crate::stage::detect::Oracle;
    use std::path::Path;

    fn s1() -> Scenario {
        Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml"))
            .unwrap()
    }

    fn fly(s: &Scenario, seed: u64, steps: usize, rules: Rules) -> StagedRun {
        let seeds = LoopSeeds::derive(seed);
        let mission = Mission::seeded(s, "dcee", 400, seed, steps, rules);
        let camera = SyntheticPattern::new(FrameGeometry::new(16, 12, 69.0).unwrap());
        let oracle = Oracle::new(
            s.simulated_sensor(),
            s.hemisphere,
            Isometry3::identity(),
            seeds.detector,
        );
        run(&mission, Box::new(camera), Box::new(oracle)).unwrap()
    }

    #[test]
    fn measured_halting_stops_at_the_first_measurement_over_the_threshold() {
        let s = s1();
        let rules = Rules {
            halt: Halt::Measured,
            revisit: Revisit::Forbid,
        };
        let r = fly(&s, 3, 60, rules);
        let k = r
            .run
            .convergence
            .expect("σ² = 0.5 passes 0.95 within 60 steps");
        assert_eq!(r.stop, StopReason::Reached);
        assert_eq!(r.measured.len(), k + 1);
        assert!(r.measured[k].unwrap() >= s.file.threshold);
        assert!(
            r.measured[..k]
                .iter()
                .all(|c| c.is_none_or(|c| c < s.file.threshold))
        );
        assert_eq!(r.run.measurements, k as u64 + 1);
        assert_eq!(r.run.distance.len(), 61);
        assert!(r.run.distance[k..].iter().all(|d| *d == r.run.distance[k]));
    }

    #[test]
    fn true_halting_stops_before_measuring_in_the_region_and_the_limit_counts_moves() {
        let s = s1();
        let rules = Rules {
            halt: Halt::TrueConfidence,
            revisit: Revisit::Forbid,
        };
        let r = fly(&s, 5, 80, rules);
        let k = r
            .run
            .convergence
            .expect("this seed gets there within 80 moves");
        assert_eq!(r.stop, StopReason::Reached);
        assert_eq!(r.run.path.len(), k + 1);
        assert_eq!(r.run.measurements, k as u64);
        assert!(s.true_confidence(r.run.path[k]) >= s.file.threshold);
        assert!(s.true_confidence(r.run.path[k - 1]) < s.file.threshold);
        // Revisits forbidden: no step stays.
        for w in r.run.path.windows(2) {
            assert!(!w[1].same_viewpoint(w[0]));
        }
        // The S1 region is more than three moves from the start.
        let short = fly(&s, 5, 3, rules);
        assert_eq!(short.run.convergence, None);
        assert_eq!(short.stop, StopReason::StepLimit);
        assert_eq!(short.run.measurements, 4, "3 moves, 4 measurements");
        assert_eq!(short.run.path.len(), 4);
    }

    #[test]
    fn the_rendered_scenarios_load_with_a_world_whose_files_exist() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios");
        for name in ["s1-render", "s2-render", "s3-render"] {
            let s = Scenario::load(&dir.join(format!("{name}.toml"))).unwrap();
            assert_eq!(s.name(), name);
            let w = s.file.render.as_ref().unwrap().resolved(&dir);
            assert!(w.scene.is_file(), "{name}: {}", w.scene.display());
            assert!(
                w.detector.model.is_file(),
                "{name}: {}",
                w.detector.model.display()
            );
            assert_eq!(
                w.detector.threads, 1,
                "{name}: one session thread per worker"
            );
            assert!(s.true_confidence(s.start) < s.file.threshold, "{name}");
        }
        let s3 = Scenario::load(&dir.join("s3-render.toml")).unwrap();
        assert_eq!(s3.hemisphere.radius, 0.375);
        assert_eq!(s3.hemisphere.centre, nalgebra::Vector3::new(0.0, -0.3, 0.0));
    }

    #[test]
    fn seeds_follow_the_config_seed() {
        let a = LoopSeeds::derive(1);
        assert_eq!(a.filter, 1);
        assert_ne!(a.detector, a.planner);
        assert_eq!(a.planner, stage_seed(1, PLAN_STAGE));
        assert_ne!(mission_seed(1, 0), mission_seed(1, 1));
        assert_ne!(mission_seed(1, 0), mission_seed(2, 0));
        assert!(mission_seed(u64::MAX, 7) < 1 << 32);
    }
}
