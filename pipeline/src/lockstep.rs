//! The loop in lock step, in one thread: the five stages of `aod run`, built from the same
//! logic and served by the same [`Host`] code over an in-process [`Bus`], turned one after
//! the other (arm, capture, detect, estimate, plan) until the plan stage's command of each
//! step. What `aod study --sensor render` (and `--sensor oracle`) runs many of in parallel:
//! a run decides exactly as `aod run` with the same config and seed does, because it is the
//! same code path from message to message (`tests/e2e/run_inproc.rs`), only without
//! processes, threads and clocks in between.
//!
//! Step `k = 0, 1, …, steps`: the arm stands at the viewpoint (a kinematic arm the caller
//! builds, settling at once), the capture stage fills a frame from the [`FrameSource`] (the
//! renderer), the detect stage measures on it with the [`Detector`] (YOLO, or the oracle),
//! the estimate stage applies the detection to the particle filter, and the plan stage
//! (built by [`PlanStage::for_scenario`]) decides the next viewpoint under the
//! [`Revisit`](aod_stages::planner::Revisit) rule, or ends the run.
//!
//! - [`Halt::Measured`]: the plan stage's own rule: the run has converged at `k` when the
//!   confidence measured there reaches the scenario's threshold (what `aod run` does).
//! - [`Halt::TrueConfidence`]: the run has converged at `k` when the scenario's reference
//!   model `C(pₖ, θ)` reaches the threshold, before measuring there (the numerical study's
//!   definition; for a rendered scenario θ is the model identified from the detector, not the
//!   detector itself).
//!
//! The step limit is `steps` moves (`steps + 1` measurements), as in
//! [`aod_stages::sim::simulate_with`]; `D` and `P` hold their last values after convergence,
//! and [`StagedRun::run`] is a [`RunResult`] like the numerical study's. The seeds are
//! `aod run`'s ([`LoopSeeds`]).
//!
//! ```
//! use aod_pipeline::lockstep::{self, Mission};
//! use aod_stages::scenario::Scenario;
//! use aod_stages::seed::LoopSeeds;
//! use aod_stages::sim::{Halt, Rules};
//! use aod_stages::stage::capture::{FrameGeometry, SyntheticPattern};
//! use aod_stages::stage::detect::Oracle;
//! # use aod_stages::robot::{ArmDriver, ArmError, ArmStatus, SafetyStatus};
//! # use aod_stages::pose::TcpPose;
//! # struct At(TcpPose, u64);
//! # impl ArmDriver for At {
//! #     fn move_to(&mut self, t: &TcpPose, seq: u64) -> Result<(), ArmError> { self.0 = *t; self.1 = seq; Ok(()) }
//! #     fn poll(&mut self) -> Result<ArmStatus, ArmError> {
//! #         Ok(ArmStatus { timestamp: 0.0, pose: self.0, settled: true, safety: SafetyStatus::Normal, last_command_seq: self.1 })
//! #     }
//! # }
//! use nalgebra::Isometry3;
//! # let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml");
//! let scenario = Scenario::load(&path).unwrap();
//! let rules = Rules { halt: Halt::TrueConfidence, ..Rules::default() };
//! let mission = Mission::seeded(&scenario, "dcee", 500, 7, 20, rules);
//! let fly = || {
//!     let camera = SyntheticPattern::new(FrameGeometry::new(32, 24, 69.0).unwrap());
//!     let oracle = Oracle::new(scenario.simulated_sensor(), scenario.hemisphere,
//!                              Isometry3::identity(), LoopSeeds::derive(7).detector);
//!     // A kinematic arm that settles at once (the CLI uses aod-hw-mocks' KinematicArm).
//!     let arm = |start| Box::new(At(start, 0)) as Box<dyn ArmDriver>;
//!     lockstep::run(&mission, Box::new(camera), Box::new(oracle), arm).unwrap()
//! };
//! let a = fly();
//! assert_eq!(a.run.path[0], scenario.start);
//! assert_eq!(a, fly());
//! ```

use crate::fault::Injector;
use crate::host::{Host, HostTiming};
use crate::inproc::Bus;
use crate::msg::{BeliefHeader, CommandMsg, StageId};
use crate::port::{PortError, Receiver, Service, SliceReceiver, SliceSample, Transport};
use crate::stage::arm::Arm;
use crate::stage::capture::Capture;
use crate::stage::detect::Detect;
use crate::stage::estimate::Estimate;
use crate::stage::plan::Plan;
use aod_stages::domain::Cell;
use aod_stages::filter::particle::{ParticleFilter, ParticleFilterConfig};
use aod_stages::planner;
use aod_stages::pose::TcpPose;
use aod_stages::robot::ArmDriver;
use aod_stages::scenario::Scenario;
use aod_stages::seed::LoopSeeds;
use aod_stages::sim::{Halt, Rules, RunResult, SimError};
use aod_stages::stage::StopReason;
use aod_stages::stage::arm::{ArmStage, Workspace, viewpoint_pose};
use aod_stages::stage::capture::{CaptureStage, FrameSource};
use aod_stages::stage::detect::{DetectStage, Detector};
use aod_stages::stage::plan::{PlanStage, StopRule};
use nalgebra::Isometry3;
use std::time::Duration;

/// The arm stage's workspace shell around the hemisphere (as `aod run`'s default).
const WORKSPACE_TOLERANCE: f64 = 0.05;

/// Rounds of the five stages one step may take before the loop counts as stalled (a step
/// takes one: the arm settles at once).
const ROUNDS_PER_STEP: usize = 8;

/// Everything a run needs besides the camera and the detector.
pub struct Mission<'a> {
    /// The scenario: grid, start, threshold, prior, sensor model, reference θ.
    pub scenario: &'a Scenario,
    /// The planner's name ([`aod_stages::planner::build`]).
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
    /// A stage failed or published nothing (its error is in the log): the loop came to a
    /// halt before the step's command.
    #[error("step {step}: the loop stopped before the plan stage's command ({why})")]
    Stalled {
        /// The step.
        step: u64,
        /// What the stages' counters say.
        why: String,
    },
    /// A port of the in-thread bus failed.
    #[error("the in-thread transport: {0}")]
    Port(#[from] PortError),
}

/// Runs one mission with this camera and detector; `arm` builds the robot, standing at the
/// pose it is given (the start viewpoint's TCP pose), that settles at each target at once.
pub fn run(
    mission: &Mission<'_>,
    source: Box<dyn FrameSource>,
    detector: Box<dyn Detector>,
    arm: impl FnOnce(TcpPose) -> Box<dyn ArmDriver>,
) -> Result<StagedRun, StagedError> {
    let s = mission.scenario;
    let h = s.hemisphere;
    let steps = mission.steps;
    let Rules { halt, revisit } = mission.rules;
    let threshold = s.file.threshold;
    let hand_eye = mission.hand_eye;
    let planner = planner::build(mission.planner, mission.variant, mission.planner_seed)
        .map_err(SimError::from)?;
    let rule = StopRule::of(s, halt == Halt::Measured, steps as u64 + 1);
    let plan = PlanStage::for_scenario(planner, s, rule).with_revisit(revisit);
    let filter = ParticleFilter::from_scenario(&mission.filter, s).map_err(SimError::from)?;
    let driver = arm(viewpoint_pose(&h, s.start, &hand_eye));
    let arm = ArmStage::new(driver, Workspace::around(&h, WORKSPACE_TOLERANCE, hand_eye));

    let mut bus = Bus::new();
    let mut w = bus.waiter()?;
    // Heartbeats and deadlines mean nothing without a clock between the stages.
    let timing = HostTiming {
        deadline: Duration::MAX,
        heartbeat: Duration::from_secs(3600),
    };
    let faults = StageId::ALL.map(Injector::none);
    let [fa, fc, fd, fe, fp] = &faults;
    let mut arm = Host::open(
        &mut bus,
        &mut w,
        Arm::new(arm, Duration::ZERO),
        timing,
        fa,
        None,
    )?;
    let capture = Capture::new(CaptureStage::new(source));
    let mut capture = Host::open(&mut bus, &mut w, capture, timing, fc, None)?;
    let detect = Detect::new(DetectStage::new(detector, h, hand_eye));
    let mut detect = Host::open(&mut bus, &mut w, detect, timing, fd, None)?;
    let estimate = Estimate::new(filter, s.file.basis, h, None);
    let mut estimate = Host::open(&mut bus, &mut w, estimate, timing, fe, None)?;
    let mut plan = Host::open(
        &mut bus,
        &mut w,
        Plan::new(plan, h, hand_eye),
        timing,
        fp,
        None,
    )?;
    // What the study records of each step: the belief the plan stage planned on, and its
    // command.
    let mut beliefs = bus.quiet_slice_receiver::<BeliefHeader, f64>(Service::Belief, &mut w)?;
    let mut commands = bus.quiet_receiver::<CommandMsg>(Service::Command, &mut w)?;

    let target = h.position(s.best_cell().0);
    let mut cell: Cell = s.start;
    let mut distance = Vec::with_capacity(steps + 1);
    let mut variance = Vec::with_capacity(steps + 1);
    let mut path = Vec::new();
    let mut measured = Vec::new();
    let mut convergence = None;
    let mut stop = StopReason::StepLimit;
    let trace = |e: &Estimate| e.logic().estimator().covariance_trace();
    let mut last_variance = trace(estimate.stage());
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
        let mut belief = None;
        let mut command = None;
        for _ in 0..ROUNDS_PER_STEP {
            arm.turn()?;
            capture.turn()?;
            detect.turn()?;
            estimate.turn()?;
            plan.turn()?;
            while let Some(b) = beliefs.try_recv()? {
                belief = Some(*b.header());
            }
            command = commands.try_recv()?;
            if command.is_some() {
                break;
            }
        }
        let (Some(b), Some(cmd)) = (belief, command) else {
            let c = |n: &crate::msg::HeartbeatMsg| (n.sent, n.errors);
            return Err(StagedError::Stalled {
                step,
                why: format!(
                    "(sent, errors): arm {:?}, capture {:?}, detect {:?}, estimate {:?}, plan {:?}",
                    c(arm.counters()),
                    c(capture.counters()),
                    c(detect.counters()),
                    c(estimate.counters()),
                    c(plan.counters())
                ),
            });
        };
        // The step's viewpoint as the detect stage measured it, and what it measured (`None`
        // for a miss, and for a detection the estimator rejected).
        let at = Cell::new(usize::from(b.row), usize::from(b.col)).unwrap_or(cell);
        path.push(at);
        measured.push((b.detected == 1).then_some(b.confidence));
        last_variance = trace(estimate.stage());
        let d = (h.position(at) - target).norm();
        distance.push(d);
        variance.push(last_variance);
        match cmd.stop_reason().map_err(|e| StagedError::Stalled {
            step,
            why: e.to_string(),
        })? {
            StopReason::Continue => cell = cmd.target().unwrap_or(cell),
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
    let measurements = estimate.stage().logic().estimator().measurements();
    Ok(StagedRun {
        run: RunResult {
            convergence,
            distance,
            variance,
            path,
            measurements,
        },
        measured,
        stop,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_stages::planner::Revisit;
    use aod_stages::stage::capture::{FrameGeometry, SyntheticPattern};
    use aod_stages::stage::detect::Oracle;
    use std::path::Path;

    fn settling(start: TcpPose) -> Box<dyn ArmDriver> {
        Box::new(crate::stage::testing::At(start, 0))
    }

    fn s1() -> Scenario {
        Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml"))
            .unwrap()
    }

    /// A DCEE run of 400 particles, revisits forbidden, ending under `halt`; the step at
    /// which it converged (it must).
    fn converged(s: &Scenario, seed: u64, steps: usize, halt: Halt) -> (StagedRun, usize) {
        let r = fly(s, seed, steps, halt);
        let k = r.run.convergence.expect("this seed converges");
        assert_eq!(r.stop, StopReason::Reached);
        (r, k)
    }

    fn fly(s: &Scenario, seed: u64, steps: usize, halt: Halt) -> StagedRun {
        let rules = Rules {
            halt,
            revisit: Revisit::Forbid,
        };
        let seeds = LoopSeeds::derive(seed);
        let mission = Mission::seeded(s, "dcee", 400, seed, steps, rules);
        let camera = SyntheticPattern::new(FrameGeometry::new(16, 12, 69.0).unwrap());
        let oracle = Oracle::new(
            s.simulated_sensor(),
            s.hemisphere,
            Isometry3::identity(),
            seeds.detector,
        );
        run(&mission, Box::new(camera), Box::new(oracle), settling).unwrap()
    }

    #[test]
    fn measured_halting_stops_at_the_first_measurement_over_the_threshold() {
        let s = s1();
        // σ² = 0.5 passes 0.95 within 60 steps.
        let (r, k) = converged(&s, 3, 60, Halt::Measured);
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
        let (r, k) = converged(&s, 5, 80, Halt::TrueConfidence);
        assert_eq!(r.run.path.len(), k + 1);
        assert_eq!(r.run.measurements, k as u64);
        assert!(s.true_confidence(r.run.path[k]) >= s.file.threshold);
        assert!(s.true_confidence(r.run.path[k - 1]) < s.file.threshold);
        // Revisits forbidden: no step stays.
        for w in r.run.path.windows(2) {
            assert!(!w[1].same_viewpoint(w[0]));
        }
        // The S1 region is more than three moves from the start.
        let short = fly(&s, 5, 3, Halt::TrueConfidence);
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
}
