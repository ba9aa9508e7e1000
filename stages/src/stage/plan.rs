//! The plan stage: from the belief and the current viewpoint to the next viewpoint, and the
//! rule that ends the loop (measured confidence at the threshold, or the step limit).

use crate::domain::{Cell, Hemisphere};
use crate::filter::Belief;
use crate::planner::{self, Decision, PlanContext, Planner, Revisit, Visited};
use crate::reward::Basis;
use crate::scenario::Scenario;
use crate::stage::{Sequence, StopReason, seq_of};

/// The stage's rule for ending a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopRule {
    /// The run ends when a measured confidence reaches this.
    pub threshold: f64,
    /// The run ends after this many measurements at the latest.
    pub max_steps: u64,
}

impl StopRule {
    /// The rule of a run of `scenario`: it ends when a measured confidence reaches the
    /// scenario's threshold (if `at_threshold`; otherwise only the step limit ends it), and
    /// after `max_steps` measurements at the latest. What `aod run` and the study's runs on
    /// the stage loop both use.
    pub fn of(scenario: &Scenario, at_threshold: bool, max_steps: u64) -> Self {
        StopRule {
            threshold: if at_threshold {
                scenario.file.threshold
            } else {
                f64::INFINITY
            },
            max_steps,
        }
    }

    /// Whether the run ends after the measurement of step `step` (counted from 0).
    pub fn decide(&self, step: u64, measured: Option<f64>) -> StopReason {
        if measured.is_some_and(|c| c >= self.threshold) {
            StopReason::Reached
        } else if step + 1 >= self.max_steps {
            StopReason::StepLimit
        } else {
            StopReason::Continue
        }
    }
}

/// What the plan stage decided at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOutput {
    /// The planner's choice (on a stop: stay where it is).
    pub decision: Decision,
    /// Whether the loop goes on.
    pub stop: StopReason,
}

/// The plan stage.
pub struct PlanStage {
    planner: Box<dyn Planner>,
    hemisphere: Hemisphere,
    basis: Basis,
    noise_variance: f64,
    rule: StopRule,
    seq: Sequence,
    revisit: Revisit,
    visited: Visited,
}

impl PlanStage {
    /// A plan stage.
    pub fn new(
        planner: Box<dyn Planner>,
        hemisphere: Hemisphere,
        basis: Basis,
        noise_variance: f64,
        rule: StopRule,
    ) -> Self {
        PlanStage {
            planner,
            hemisphere,
            basis,
            noise_variance,
            rule,
            seq: Sequence::default(),
            revisit: Revisit::Allow,
            visited: Visited::default(),
        }
    }

    /// The plan stage of a scenario: its grid, basis and noise variance, and its sensor model
    /// handed to the planner ([`Planner::set_sensor`]: the entropy planner and the DCEE
    /// variants with hypothetical measurements model the misses with it). What `aod run`'s
    /// plan stage and the study's loop on the stage logic ([`crate::sim::staged`]) both build.
    pub fn for_scenario(
        mut planner: Box<dyn Planner>,
        scenario: &Scenario,
        rule: StopRule,
    ) -> Self {
        planner.set_sensor(&scenario.sensor);
        Self::new(
            planner,
            scenario.hemisphere,
            scenario.file.basis,
            scenario.sensor.noise_variance,
            rule,
        )
    }

    /// The same stage under another revisit rule ([`planner::admit`]); the default admits
    /// every action.
    pub fn with_revisit(mut self, revisit: Revisit) -> Self {
        self.revisit = revisit;
        self
    }

    /// Whether the belief of step `step` is new (not planned already).
    pub fn is_new(&self, step: u64) -> bool {
        self.seq.is_new(seq_of(step))
    }

    /// The planner's name.
    pub fn planner(&self) -> &'static str {
        self.planner.name()
    }

    /// Plans after the measurement of step `step` at `current`; `None` when this step was
    /// planned already (a replayed belief).
    pub fn plan(
        &mut self,
        belief: &dyn Belief,
        current: Cell,
        step: u64,
        measured: Option<f64>,
    ) -> Option<PlanOutput> {
        self.seq.advance(seq_of(step))?;
        // The measurement of this step was taken at `current`.
        self.visited.insert(current);
        let stop = self.rule.decide(step, measured);
        let decision = if stop == StopReason::Continue {
            let ctx = PlanContext {
                hemisphere: &self.hemisphere,
                basis: self.basis,
                noise_variance: self.noise_variance,
                current,
            };
            let d = self.planner.plan(belief, &ctx);
            planner::admit(d, current, self.revisit, &self.visited)
        } else {
            Decision {
                action: crate::domain::Action::Stay,
                target: current,
                scores: [0.0; 5],
            }
        };
        Some(PlanOutput { decision, stop })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// A planner that always wants to stay.
    struct Stayer;

    impl Planner for Stayer {
        fn name(&self) -> &'static str {
            "stayer"
        }
        fn plan(&mut self, _belief: &dyn Belief, ctx: &PlanContext<'_>) -> Decision {
            planner::choose(ctx, [1.0, 0.5, 0.4, 0.3, 0.2])
        }
    }

    /// A plan stage of a planner that always wants to stay, on S1's hemisphere.
    fn stayer(revisit: Revisit) -> PlanStage {
        let rule = StopRule {
            threshold: 2.0,
            max_steps: 100,
        };
        let h = Hemisphere::new(3.0, nalgebra::Vector3::zeros()).unwrap();
        PlanStage::new(Box::new(Stayer), h, Basis::Reduced, 0.5, rule).with_revisit(revisit)
    }

    /// Plans from `at` at `step` on a belief of one particle at θ = 0.
    fn plan(stage: &mut PlanStage, at: Cell, step: u64) -> Cell {
        let thetas = [0.0; 6];
        let weights = [1.0];
        let belief = crate::filter::ParticleView::new(6, &thetas, &weights).unwrap();
        stage
            .plan(&belief, at, step, Some(0.1))
            .unwrap()
            .decision
            .target
    }

    fn start() -> Cell {
        Cell::new(3, 3).unwrap()
    }

    /// A planner that tells what sensor model it was given.
    struct Told(std::sync::Arc<std::sync::Mutex<Option<crate::sensor::SensorModel>>>);

    impl Planner for Told {
        fn name(&self) -> &'static str {
            "told"
        }
        fn plan(&mut self, _belief: &dyn Belief, ctx: &PlanContext<'_>) -> Decision {
            planner::choose(ctx, [0.0; 5])
        }
        fn set_sensor(&mut self, sensor: &crate::sensor::SensorModel) {
            *self.0.lock().unwrap() = Some(*sensor);
        }
    }

    #[test]
    fn the_plan_stage_of_a_scenario_hands_its_sensor_model_to_the_planner() {
        let s = Scenario::from_toml_str(
            r#"
            name = "t"
            radius = 3.0
            basis = "reduced"
            theta = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275]
            noise_variance = 0.3
            detection = { max_probability = 0.9, midpoint = 0.2, width = 0.05 }
            threshold = 0.95
            start = { elevation_deg = 45.0, azimuth_deg = 198.0 }
            prior = { kind = "box", low = -3.0, high = 3.0 }
            "#,
            "t.toml",
        )
        .unwrap();
        let told = std::sync::Arc::new(std::sync::Mutex::new(None));
        let rule = StopRule {
            threshold: 0.95,
            max_steps: 10,
        };
        let stage = PlanStage::for_scenario(Box::new(Told(told.clone())), &s, rule);
        assert_eq!(*told.lock().unwrap(), Some(s.sensor));
        assert!(s.sensor.detection.can_miss());
        assert_eq!(stage.noise_variance, 0.3);
        assert_eq!(stage.planner(), "told");
    }

    #[test]
    fn a_planner_allowed_to_revisit_may_stay() {
        let mut allow = stayer(Revisit::Allow);
        assert_eq!(plan(&mut allow, start(), 0), start());
    }

    #[test]
    fn the_revisit_rule_moves_a_planner_that_wants_to_stay() {
        let mut forbid = stayer(Revisit::Forbid);
        assert_eq!(
            plan(&mut forbid, start(), 0),
            start().apply(crate::domain::Action::Up)
        );
    }

    #[test]
    fn the_revisit_rule_takes_the_best_viewpoint_not_yet_visited() {
        let mut forbid = stayer(Revisit::Forbid);
        let first = plan(&mut forbid, start(), 0);
        // One row up: stay is visited, up again is the best new viewpoint.
        assert_eq!(plan(&mut forbid, first, 1), Cell::new(5, 3).unwrap());
    }

    const RULE: StopRule = StopRule {
        threshold: 0.9,
        max_steps: 3,
    };

    #[test]
    fn below_the_threshold_or_on_a_miss_the_loop_continues() {
        assert_eq!(RULE.decide(0, Some(0.5)), StopReason::Continue);
        assert_eq!(RULE.decide(0, None), StopReason::Continue);
    }

    #[test]
    fn a_measurement_over_the_threshold_reaches_the_target() {
        assert_eq!(RULE.decide(0, Some(0.95)), StopReason::Reached);
    }

    #[test]
    fn the_last_step_below_the_threshold_is_the_step_limit() {
        assert_eq!(RULE.decide(2, Some(0.5)), StopReason::StepLimit);
    }

    #[test]
    fn reaching_the_target_on_the_last_step_is_reaching_it() {
        assert_eq!(RULE.decide(2, Some(0.91)), StopReason::Reached);
    }
}
