//! One closed-loop simulated run of the paper's numerical study: the simulated sensor, an
//! estimator and a planner, stepping until the camera stands in the optimal region or the
//! step limit. Pure: no I/O, no threads, deterministic for its seeds.
//!
//! Step `k = 0, 1, …, steps`: the camera stands at `pₖ` (`p₀` the scenario's start).
//! - If the **true** confidence `C(pₖ, θ)` reaches the scenario's threshold, the run has
//!   converged at `k` (the convergence time, in steps = moves) and the camera halts there:
//!   every later `D` and `P` holds its value.
//! - Otherwise the sensor measures at `pₖ`, the estimator updates, `Pₖ` is the trace of the
//!   posterior covariance, and (unless `k = steps`) the planner picks `uₖ`, `pₖ₊₁ = pₖ + uₖ`,
//!   subject to the run's [`Revisit`] rule ([`planner::admit`]).
//!
//! `Dₖ = ‖pₖ − p*‖` with `p*` the best grid viewpoint of the true model.
//!
//! The same closed loop on the stages of `aod run` (a camera and a detector behind their
//! traits, the five stages on the pipeline's host) is `aod_pipeline::lockstep`: what the
//! study runs with rendered frames and the YOLO detector.
//!
//! ```
//! use aod_stages::scenario::Scenario;
//! use aod_stages::sim;
//! # let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml");
//! let scenario = Scenario::load(&path).unwrap();
//! let r = sim::run(&scenario, "dcee", 1000, 60, 42, 0, sim::Rules::default()).unwrap();
//! assert_eq!(r.distance.len(), 61);
//! assert_eq!(r, sim::run(&scenario, "dcee", 1000, 60, 42, 0, sim::Rules::default()).unwrap());
//! ```

use crate::domain::Cell;
use crate::filter::Estimator;
use crate::filter::particle::{FilterError, ParticleFilter, ParticleFilterConfig};
use crate::planner::{self, PlanContext, PlanError, Planner, Revisit, Visited};
use crate::scenario::Scenario;
use crate::seed::{fnv1a, mix64};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// Why a run could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The planner name or variant is unknown.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The filter configuration is invalid (e.g. zero particles).
    #[error(transparent)]
    Filter(#[from] FilterError),
}

/// The outcome of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    /// First step whose viewpoint has true confidence ≥ the threshold; `None` if never
    /// within the step limit.
    pub convergence: Option<usize>,
    /// `Dₖ` for `k = 0..=steps` (held after convergence).
    pub distance: Vec<f64>,
    /// `Pₖ` (trace of the posterior covariance) for `k = 0..=steps` (held after convergence).
    pub variance: Vec<f64>,
    /// The viewpoints visited, `p₀` to the last one (the halt cell or `p_steps`).
    pub path: Vec<Cell>,
    /// Measurements taken.
    pub measurements: u64,
}

/// The seeds of one run, derived from the study seed, the method and the run index.
///
/// The sensor noise and the filter's prior draw depend on `(seed, run)` only, so every
/// method meets the same prior particles and the same noise stream (common random numbers,
/// a paired comparison); the planner's own draws depend on `(seed, method, run)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSeeds {
    /// The simulated sensor's RNG.
    pub sensor: u64,
    /// The particle filter's seed.
    pub filter: u64,
    /// The planner's seed.
    pub planner: u64,
}

impl RunSeeds {
    /// The seeds of run `run` of `method` in a study seeded with `seed`.
    pub fn derive(seed: u64, method: &str, run: u64) -> Self {
        let base = mix64(seed ^ mix64(run));
        RunSeeds {
            sensor: mix64(base ^ 0x5345_4e53),
            filter: mix64(base ^ 0x4649_4c54),
            planner: mix64(base ^ fnv1a(method)),
        }
    }
}

/// What ends a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Halt {
    /// The true confidence at the viewpoint reaches the threshold (before measuring there):
    /// the study's definition.
    #[default]
    TrueConfidence,
    /// A measured (noisy) detection reaches the threshold: the other reading of the paper's
    /// remark on the threshold. The measurement that reaches it is applied, then the camera
    /// halts.
    Measured,
}

/// The rules of a run besides the scenario: what ends it and which moves are admissible.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rules {
    /// What ends a run.
    pub halt: Halt,
    /// Whether a move may return to a visited viewpoint.
    pub revisit: Revisit,
}

/// Runs the closed loop with a given estimator and planner, halting on the true confidence
/// (see the module docs).
pub fn simulate(
    scenario: &Scenario,
    estimator: &mut dyn Estimator,
    planner: &mut dyn Planner,
    steps: usize,
    sensor_seed: u64,
) -> RunResult {
    simulate_with(
        scenario,
        estimator,
        planner,
        steps,
        sensor_seed,
        Rules::default(),
    )
}

/// [`simulate`] under other [`Rules`].
pub fn simulate_with(
    scenario: &Scenario,
    estimator: &mut dyn Estimator,
    planner: &mut dyn Planner,
    steps: usize,
    sensor_seed: u64,
    rules: Rules,
) -> RunResult {
    let Rules { halt, revisit } = rules;
    let sensor = scenario.simulated_sensor();
    let mut rng = Pcg64Mcg::seed_from_u64(sensor_seed);
    let h = &scenario.hemisphere;
    let (best, _) = scenario.best_cell();
    let target = h.position(best);
    let threshold = scenario.file.threshold;
    let mut cell = scenario.start;
    let mut distance = Vec::with_capacity(steps + 1);
    let mut variance = Vec::with_capacity(steps + 1);
    let mut path = Vec::new();
    let mut convergence = None;
    let mut last_variance = estimator.covariance_trace();
    let mut visited = Visited::default();
    for k in 0..=steps {
        path.push(cell);
        let d = (h.position(cell) - target).norm();
        if halt == Halt::TrueConfidence && scenario.true_confidence(cell) >= threshold {
            convergence = Some(k);
            distance.resize(steps + 1, d);
            variance.resize(steps + 1, last_variance);
            break;
        }
        let m = sensor.measure(cell, h.relative_position(cell), &mut rng);
        estimator.update(&m);
        visited.insert(cell);
        last_variance = estimator.covariance_trace();
        distance.push(d);
        variance.push(last_variance);
        if halt == Halt::Measured && m.outcome.confidence().is_some_and(|c| c >= threshold) {
            convergence = Some(k);
            distance.resize(steps + 1, d);
            variance.resize(steps + 1, last_variance);
            break;
        }
        if k == steps {
            break;
        }
        let ctx = PlanContext {
            hemisphere: h,
            basis: scenario.file.basis,
            noise_variance: scenario.sensor.noise_variance,
            current: cell,
        };
        let decision = planner.plan(&*estimator, &ctx);
        cell = planner::admit(decision, cell, revisit, &visited).target;
    }
    RunResult {
        convergence,
        distance,
        variance,
        path,
        measurements: estimator.measurements(),
    }
}

/// One run of `method` (a [`planner::build`] name) with a fresh particle filter of `particles`
/// particles (default ESS threshold and MH steps), seeded from `(seed, method, run)`
/// ([`RunSeeds`]), under `rules` (`Rules::default()`: every action admissible, unlike
/// `aod study`, which forbids revisits unless told otherwise).
pub fn run(
    scenario: &Scenario,
    method: &str,
    particles: usize,
    steps: usize,
    seed: u64,
    run: u64,
    rules: Rules,
) -> Result<RunResult, SimError> {
    let seeds = RunSeeds::derive(seed, method, run);
    let config = ParticleFilterConfig {
        particles,
        seed: seeds.filter,
        ..ParticleFilterConfig::default()
    };
    run_with(scenario, method, &config, steps, seeds, rules)
}

/// [`run`] with an explicit filter configuration (its seed is used as given), seeds and
/// rules.
pub fn run_with(
    scenario: &Scenario,
    method: &str,
    config: &ParticleFilterConfig,
    steps: usize,
    seeds: RunSeeds,
    rules: Rules,
) -> Result<RunResult, SimError> {
    let mut planner: Box<dyn Planner> = planner::build(method, None, seeds.planner)?;
    planner.set_sensor(&scenario.sensor);
    let mut filter = ParticleFilter::from_scenario(config, scenario)?;
    Ok(simulate_with(
        scenario,
        &mut filter,
        planner.as_mut(),
        steps,
        seeds.sensor,
        rules,
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use std::path::Path;

    fn s1() -> Scenario {
        Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml"))
            .unwrap()
    }

    /// A DCEE run on S1: 800 particles, 80 steps, seed `seed`.
    fn dcee(seed: u64) -> RunResult {
        run(&s1(), "dcee", 800, 80, seed, 1, Rules::default()).unwrap()
    }

    #[test]
    fn a_run_is_a_function_of_its_seed() {
        assert_eq!(dcee(3), dcee(3), "the same seed");
        assert_ne!(dcee(3), dcee(4), "another seed");
    }

    #[test]
    fn the_curves_have_the_prior_and_one_entry_per_step() {
        let a = dcee(3);
        assert_eq!(a.distance.len(), 81);
        assert_eq!(a.variance.len(), 81);
    }

    #[test]
    fn one_measurement_shrinks_the_prior_variance() {
        assert!(
            dcee(3).variance[0] < 18.0,
            "one measurement shrinks the prior trace 18"
        );
    }

    #[test]
    fn a_converged_run_ends_over_the_threshold_and_stays_there() {
        let s = s1();
        let a = dcee(3);
        let k = a
            .convergence
            .expect("not a test of convergence: seed 3 did not converge within 80 steps");
        assert!(s.true_confidence(*a.path.last().unwrap()) >= s.file.threshold);
        assert_eq!(a.path.len(), k + 1);
        assert!(a.distance[k..].iter().all(|d| *d == a.distance[k]));
    }

    #[test]
    fn moves_are_one_grid_step_at_a_time() {
        for w in dcee(3).path.windows(2) {
            let dr = (i32::from(w[0].row) - i32::from(w[1].row)).abs();
            let dc = (i32::from(w[0].col) - i32::from(w[1].col)).rem_euclid(20);
            assert!(dr + dc.min(20 - dc) <= 1, "{w:?}");
        }
    }

    #[test]
    fn measured_halting_stops_at_a_measurement_over_the_threshold() {
        let s = s1();
        let rules = Rules {
            halt: Halt::Measured,
            ..Rules::default()
        };
        let r = run(&s, "dcee", 500, 60, 2, 0, rules).unwrap();
        let k = r
            .convergence
            .expect("noise σ² = 0.5 passes 0.95 within 60 steps");
        assert_eq!(r.measurements, k as u64 + 1);
        assert_eq!(r.path.len(), k + 1);
        assert!(r.distance[k..].iter().all(|d| *d == r.distance[k]));
    }

    #[test]
    fn forbidding_revisits_moves_on_every_step_to_new_viewpoints() {
        let s = s1();
        let rules = Rules {
            revisit: Revisit::Forbid,
            ..Rules::default()
        };
        // MPC settles at once when it may stay; with the rule it walks on.
        let stuck = run(&s, "mpc", 500, 40, 1, 0, Rules::default()).unwrap();
        let walks = run(&s, "mpc", 500, 40, 1, 0, rules).unwrap();
        assert!(
            stuck.path.windows(2).any(|w| w[0] == w[1]),
            "an unrestricted MPC run stays somewhere"
        );
        for (k, w) in walks.path.windows(2).enumerate() {
            assert!(!w[1].same_viewpoint(w[0]), "step {k} stayed");
        }
        // No viewpoint twice while the walk is short enough to always find a new one (this
        // seed's first steps stay off the pole, where the only move may be back).
        let head = &walks.path[..walks.path.len().min(6)];
        for (i, a) in head.iter().enumerate() {
            assert!(!head[..i].iter().any(|b| b.same_viewpoint(*a)));
        }
    }

    #[test]
    fn an_unknown_method_is_a_planner_error() {
        assert!(matches!(
            run(&s1(), "nope", 100, 5, 0, 0, Rules::default()),
            Err(SimError::Plan(_))
        ));
    }

    #[test]
    fn no_particles_is_a_filter_error() {
        assert!(matches!(
            run(&s1(), "dcee", 0, 5, 0, 0, Rules::default()),
            Err(SimError::Filter(_))
        ));
    }

    #[test]
    fn methods_share_the_sensor_and_filter_seeds_of_a_run() {
        let (a, b) = (
            RunSeeds::derive(1, "dcee", 3),
            RunSeeds::derive(1, "mpc", 3),
        );
        assert_eq!((a.sensor, a.filter), (b.sensor, b.filter));
    }

    #[test]
    fn each_method_draws_its_own_planner_seed() {
        let (a, b) = (
            RunSeeds::derive(1, "dcee", 3),
            RunSeeds::derive(1, "mpc", 3),
        );
        assert_ne!(a.planner, b.planner);
    }

    #[test]
    fn each_run_draws_its_own_sensor_seed() {
        assert_ne!(
            RunSeeds::derive(1, "dcee", 3).sensor,
            RunSeeds::derive(1, "dcee", 4).sensor
        );
    }
}
