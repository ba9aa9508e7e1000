//! One-step-ahead planners over the five admissible actions, behind one interface.
//!
//! Every planner scores each action `u` by the predicted confidence at `p' = pₖ + u` under the
//! current belief and picks the best; ties break in [`Action::ALL`] order, so a run is
//! deterministic for a seed.
//!
//! | name | objective `J(u)` (maximised) |
//! |---|---|
//! | `dcee` | `C̄² + P`: the paper's eq. 8 with the expectation over the hypothetical measurement taken exactly (tower property) |
//! | `dcee-nominal` | `C̄'² + P'` after a hypothetical detection at the predicted mean `C̄` (particles reweighted) |
//! | `dcee-sampled` | mean of `C̄'² + P'` over M = 40 hypothetical measurements sampled from the predictive (seeded) |
//! | `mpc` | `C(p', θ̂)²`, θ̂ the posterior mean (certainty equivalence, eq. 12) |
//! | `entropy` | entropy of the predicted measurement distribution (eq. 10), misses included |
//! | `ucb` | `C̄ + 2√P` (upper confidence bound, κ = 2 fixed a priori) |
//! | `thompson` | `C(p', θ̃)`, θ̃ one particle drawn by weight (Thompson sampling, seeded) |
//!
//! `C̄`, `P` are the weighted mean and variance of `cⁱ = φ(p')ᵀθⁱ`. Build planners by name:
//!
//! ```
//! use aod_stages::planner::{self, Planner};
//! let p = planner::build("dcee", None, 7).unwrap();
//! assert_eq!(p.name(), "dcee");
//! let p = planner::build("dcee", Some("sampled"), 7).unwrap();
//! assert_eq!(p.name(), "dcee-sampled");
//! assert!(planner::build("bogus", None, 7).is_err());
//! ```

// Small fixed-size matrix kernels read best with index loops.
#![allow(clippy::needless_range_loop)]

pub mod baselines;
pub mod dcee;
pub mod entropy;
mod hist;

use crate::domain::{AZIMUTH_COLUMNS, Action, Cell, ELEVATION_ROWS, Hemisphere};
use crate::filter::{Belief, Isa, ParticleView, lanes};
use crate::reward::{Basis, Features};
use crate::sensor::SensorModel;

pub use baselines::{Mpc, Thompson, Ucb};
pub use dcee::{Dcee, DceeVariant};
pub use entropy::Entropy;

/// A planner's choice and how it scored every action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// The chosen action.
    pub action: Action,
    /// The viewpoint it leads to.
    pub target: Cell,
    /// The objective of every action, in [`Action::ALL`] order (higher is better).
    pub scores: [f64; 5],
}

/// What a planner needs to know besides the belief.
#[derive(Debug, Clone, Copy)]
pub struct PlanContext<'a> {
    /// The viewpoint grid.
    pub hemisphere: &'a Hemisphere,
    /// The reward basis (to evaluate φ at candidate viewpoints).
    pub basis: Basis,
    /// Measurement noise variance σ².
    pub noise_variance: f64,
    /// Where the camera is now.
    pub current: Cell,
}

/// A one-step planner.
pub trait Planner: Send {
    /// The method's name as the CLI spells it (`dcee`, `mpc`, ...).
    fn name(&self) -> &'static str;
    /// Chooses the next action.
    fn plan(&mut self, belief: &dyn Belief, ctx: &PlanContext<'_>) -> Decision;
    /// Tells the planner the sensor's detection model (planners that model misses — the
    /// entropy planner and the DCEE variants with hypothetical measurements — use it; the
    /// default assumes a sensor that never misses). Call once after building.
    fn set_sensor(&mut self, _sensor: &SensorModel) {}
}

/// Why a planner could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlanError {
    /// The name is not one of [`METHODS`].
    #[error(
        "unknown planner `{0}` (known: dcee, dcee-nominal, dcee-sampled, mpc, entropy, ucb, thompson)"
    )]
    UnknownMethod(String),
    /// The variant does not exist for this planner, or contradicts the name.
    #[error("planner `{name}` has no variant `{variant}`")]
    UnknownVariant {
        /// The planner.
        name: String,
        /// The variant asked for.
        variant: String,
    },
}

/// Every planner name [`build`] accepts.
pub const METHODS: &[&str] = &[
    "dcee",
    "dcee-nominal",
    "dcee-sampled",
    "mpc",
    "entropy",
    "ucb",
    "thompson",
];

/// Builds a planner by name: `dcee` (with `variant` `expected` (default), `nominal` or
/// `sampled`; `dcee-nominal` and `dcee-sampled` are the same as names), `mpc`, `entropy`,
/// `ucb`, `thompson`. `seed` feeds the planners that draw random numbers.
pub fn build(name: &str, variant: Option<&str>, seed: u64) -> Result<Box<dyn Planner>, PlanError> {
    let bad_variant = |v: &str| PlanError::UnknownVariant {
        name: name.to_string(),
        variant: v.to_string(),
    };
    let dcee_variant = |v: &str| match v {
        "expected" => Ok(DceeVariant::Expected),
        "nominal" => Ok(DceeVariant::Nominal),
        "sampled" => Ok(DceeVariant::Sampled {
            samples: dcee::DEFAULT_SAMPLES,
        }),
        other => Err(bad_variant(other)),
    };
    let planner: Box<dyn Planner> = match name {
        "dcee" => Box::new(Dcee::new(
            dcee_variant(variant.unwrap_or("expected"))?,
            seed,
        )),
        "dcee-nominal" | "dcee-sampled" | "dcee-expected" => {
            let from_name = &name[5..];
            if let Some(v) = variant
                && v != from_name
            {
                return Err(bad_variant(v));
            }
            Box::new(Dcee::new(dcee_variant(from_name)?, seed))
        }
        "mpc" | "entropy" | "ucb" | "thompson" => {
            if let Some(v) = variant {
                return Err(bad_variant(v));
            }
            match name {
                "mpc" => Box::new(Mpc),
                "entropy" => Box::new(Entropy::default()),
                "ucb" => Box::new(Ucb::default()),
                _ => Box::new(Thompson::new(seed)),
            }
        }
        other => return Err(PlanError::UnknownMethod(other.to_string())),
    };
    Ok(planner)
}

/// The five candidate moves from the current cell: action, target cell, features there.
pub fn candidates(ctx: &PlanContext<'_>) -> [(Action, Cell, Features); 5] {
    Action::ALL.map(|a| {
        let cell = ctx.current.apply(a);
        let f = ctx.basis.features(&ctx.hemisphere.relative_position(cell));
        (a, cell, f)
    })
}

/// The decision maximising `scores` (NaN counts as −∞; ties go to the earlier action).
pub fn choose(ctx: &PlanContext<'_>, scores: [f64; 5]) -> Decision {
    let mut best = 0;
    for (i, s) in scores.iter().enumerate() {
        let b = scores[best];
        if !s.is_nan() && (b.is_nan() || *s > b) {
            best = i;
        }
    }
    let action = Action::ALL[best];
    Decision {
        action,
        target: ctx.current.apply(action),
        scores,
    }
}

/// Which viewpoints a move may lead to, besides the grid's own bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Revisit {
    /// All five actions are admissible, `stay` included: the paper's set U as printed.
    #[default]
    Allow,
    /// A move to a viewpoint the camera has already measured from (`stay` included) is
    /// taken only when every candidate has been visited; then the best-scoring action that
    /// moves the camera. The authors' MATLAB code applies this rule to every planner; it
    /// keeps a one-step planner from settling at a local maximum. (From the pole the only
    /// move is down, to a row-9 cell that may have been visited: then it goes back.)
    Forbid,
}

/// The viewpoints a run has measured from (all pole cells are one viewpoint).
#[derive(Debug, Clone)]
pub struct Visited {
    seen: [bool; ELEVATION_ROWS * AZIMUTH_COLUMNS],
}

impl Default for Visited {
    fn default() -> Self {
        Visited {
            seen: [false; ELEVATION_ROWS * AZIMUTH_COLUMNS],
        }
    }
}

impl Visited {
    fn key(cell: Cell) -> usize {
        let pole = ELEVATION_ROWS as u8 - 1;
        if cell.row == pole {
            Cell { row: pole, col: 0 }.index()
        } else {
            cell.index()
        }
    }

    /// Marks `cell` visited (a cell off the grid is ignored).
    pub fn insert(&mut self, cell: Cell) {
        if let Some(seen) = self.seen.get_mut(Self::key(cell)) {
            *seen = true;
        }
    }

    /// Whether the camera has measured from `cell`'s viewpoint (never, for a cell off the
    /// grid).
    pub fn contains(&self, cell: Cell) -> bool {
        self.seen.get(Self::key(cell)).copied().unwrap_or(false)
    }
}

/// Applies `rule` to a planner's decision taken at `current`: under [`Revisit::Forbid`], the
/// best-scoring action (ties in [`Action::ALL`] order, NaN last) whose target has not been
/// visited; when there is none, the best-scoring action that moves; when nothing moves
/// (cannot happen on the hemisphere), the decision as it was.
pub fn admit(decision: Decision, current: Cell, rule: Revisit, visited: &Visited) -> Decision {
    if rule == Revisit::Allow {
        return decision;
    }
    let mut order = [0usize, 1, 2, 3, 4];
    let key = |i: usize| {
        let s = decision.scores[i];
        if s.is_nan() { f64::NEG_INFINITY } else { s }
    };
    // Stable: equal scores keep Action::ALL order.
    order.sort_by(|&a, &b| key(b).total_cmp(&key(a)));
    let pick = |accept: &dyn Fn(Cell) -> bool| {
        order.iter().find_map(|&i| {
            let action = Action::ALL[i];
            let target = current.apply(action);
            accept(target).then_some(Decision {
                action,
                target,
                scores: decision.scores,
            })
        })
    };
    pick(&|t| !visited.contains(t))
        .or_else(|| pick(&|t| !t.same_viewpoint(current)))
        .unwrap_or(decision)
}

/// `cⁱⱼ = φⱼᵀθⁱ` for the five candidates in one pass over the particles, into `out`
/// (candidate-major: `out[j·n + i]`). Reuses `out`'s allocation.
pub fn predict_all(view: &ParticleView<'_>, features: &[Features; 5], out: &mut Vec<f64>) {
    let n = view.len();
    out.resize(5 * n, 0.0);
    match view.dim {
        6 => predict_fixed::<6>(view, features, out),
        20 => predict_fixed::<20>(view, features, out),
        dim => {
            let phis: [&[f64]; 5] = [0, 1, 2, 3, 4].map(|j| features[j].as_slice());
            for (i, theta) in view.thetas.chunks_exact(dim).enumerate() {
                for (j, phi) in phis.iter().enumerate() {
                    out[j * n + i] = crate::filter::dot(phi, theta);
                }
            }
        }
    }
}

/// [`predict_all`] for `D = view.dim`: eight particles at a time in the lanes of one
/// register ([`crate::filter::lanes::Predict5`]), the same bits as one particle after another.
fn predict_fixed<const D: usize>(
    view: &ParticleView<'_>,
    features: &[Features; 5],
    out: &mut [f64],
) {
    let mut phis = [[0.0; D]; 5];
    for (p, f) in phis.iter_mut().zip(features) {
        for (a, b) in p.iter_mut().zip(f.as_slice()) {
            *a = *b;
        }
    }
    lanes::run_on(
        Isa::best(),
        lanes::Predict5::<D> {
            rows: view.thetas,
            phis,
            out,
        },
    );
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::filter::ParticleView;
    use nalgebra::Vector3;

    pub(crate) fn ctx(h: &Hemisphere) -> PlanContext<'_> {
        PlanContext {
            hemisphere: h,
            basis: Basis::Reduced,
            noise_variance: 0.5,
            current: Cell { row: 5, col: 11 },
        }
    }

    #[test]
    fn factory_knows_every_method() {
        for m in METHODS {
            let p = build(m, None, 1).unwrap();
            assert_eq!(p.name(), *m);
        }
        assert_eq!(
            build("dcee-nominal", Some("sampled"), 1).err(),
            Some(PlanError::UnknownVariant {
                name: "dcee-nominal".into(),
                variant: "sampled".into()
            })
        );
        assert!(build("mpc", Some("x"), 1).is_err());
        assert!(matches!(
            build("dcee", Some("x"), 1),
            Err(PlanError::UnknownVariant { .. })
        ));
        assert!(matches!(
            build("nope", None, 1),
            Err(PlanError::UnknownMethod(_))
        ));
    }

    #[test]
    fn choose_breaks_ties_in_action_order_and_ignores_nan() {
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        let c = ctx(&h);
        assert_eq!(choose(&c, [1.0, 2.0, 2.0, 0.0, 0.0]).action, Action::Up);
        assert_eq!(
            choose(&c, [f64::NAN, 0.0, -1.0, 0.0, 0.5]).action,
            Action::Right
        );
        assert_eq!(choose(&c, [3.0; 5]).action, Action::Stay);
    }

    /// Every planner, on a belief concentrated at the truth, moves uphill on the true map
    /// (exploitation once there is nothing left to learn).
    #[test]
    fn planners_climb_a_known_model() {
        let theta = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275];
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        let truth = crate::reward::RewardModel::new(Basis::Reduced, theta.to_vec()).unwrap();
        // Tiny spread around the truth so the variance terms vanish.
        let n = 200;
        let mut thetas = Vec::with_capacity(n * 6);
        for i in 0..n {
            for (k, t) in theta.iter().enumerate() {
                thetas.push(t + 1e-6 * (((i * 7 + k * 3) % 11) as f64 - 5.0));
            }
        }
        let weights = vec![1.0 / n as f64; n];
        let view = ParticleView::new(6, &thetas, &weights).unwrap();
        let c = ctx(&h);
        let true_scores: Vec<f64> = Action::ALL
            .iter()
            .map(|a| truth.confidence(&h.relative_position(c.current.apply(*a))))
            .collect();
        let best = (0..5)
            .max_by(|a, b| true_scores[*a].total_cmp(&true_scores[*b]))
            .unwrap();
        for m in [
            "dcee",
            "dcee-nominal",
            "dcee-sampled",
            "mpc",
            "ucb",
            "thompson",
        ] {
            let mut p = build(m, None, 3).unwrap();
            let d = p.plan(&view, &c);
            assert_eq!(d.action, Action::ALL[best], "{m}: {:?}", d.scores);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod revisit_tests {
    use super::*;
    use proptest::prelude::*;

    fn decision(current: Cell, scores: [f64; 5]) -> Decision {
        let best = (0..5).fold(0, |b, i| if scores[i] > scores[b] { i } else { b });
        Decision {
            action: Action::ALL[best],
            target: current.apply(Action::ALL[best]),
            scores,
        }
    }

    #[test]
    fn forbid_takes_the_best_unvisited_neighbour_and_never_stays() {
        let here = Cell::new(4, 10).unwrap();
        let mut visited = Visited::default();
        visited.insert(here);
        // Stay scores best, then Up (index 1).
        let d = decision(here, [9.0, 5.0, 1.0, 2.0, 3.0]);
        assert_eq!(admit(d, here, Revisit::Allow, &visited), d);
        let a = admit(d, here, Revisit::Forbid, &visited);
        assert_eq!(a.action, Action::ALL[1]);
        assert_eq!(a.scores, d.scores);
        visited.insert(here.apply(Action::ALL[1]));
        let a = admit(d, here, Revisit::Forbid, &visited);
        assert_eq!(a.action, Action::ALL[4], "next best unvisited");
        // Every neighbour visited: the best move, not stay.
        for act in Action::ALL {
            visited.insert(here.apply(act));
        }
        let a = admit(d, here, Revisit::Forbid, &visited);
        assert_eq!(a.action, Action::ALL[1]);
    }

    #[test]
    fn the_pole_is_one_viewpoint() {
        let mut visited = Visited::default();
        visited.insert(Cell::new(10, 0).unwrap());
        assert!(visited.contains(Cell::new(10, 7).unwrap()));
        assert!(!visited.contains(Cell::new(9, 7).unwrap()));
    }

    proptest! {
        #[test]
        fn forbid_never_revisits_while_a_neighbour_is_new(
            row in 0u8..11, col in 0u8..20,
            scores in prop::array::uniform5(prop_oneof![-5.0f64..5.0, Just(f64::NAN)]),
            seen in prop::collection::vec((0u8..11, 0u8..20), 0..60),
        ) {
            let here = Cell::new(usize::from(row), usize::from(col)).unwrap();
            let mut visited = Visited::default();
            visited.insert(here);
            for (r, c) in seen {
                visited.insert(Cell::new(usize::from(r), usize::from(c)).unwrap());
            }
            let d = decision(here, scores);
            let a = admit(d, here, Revisit::Forbid, &visited);
            prop_assert_eq!(a.target, here.apply(a.action));
            prop_assert!(!a.target.same_viewpoint(here), "it always moves");
            let key = |s: f64| if s.is_nan() { f64::NEG_INFINITY } else { s };
            let fresh: Vec<usize> = (0..5)
                .filter(|&i| !visited.contains(here.apply(Action::ALL[i])))
                .collect();
            let chosen = Action::ALL.iter().position(|&x| x == a.action).unwrap();
            if fresh.is_empty() {
                // The best-scoring action that moves (ties in Action::ALL order).
                let moving: Vec<usize> = (0..5)
                    .filter(|&i| !here.apply(Action::ALL[i]).same_viewpoint(here))
                    .collect();
                prop_assert!(moving.contains(&chosen));
                for &i in &moving {
                    prop_assert!(key(scores[i]) <= key(scores[chosen]));
                    if key(scores[i]) == key(scores[chosen]) {
                        prop_assert!(chosen <= i, "ties go to the earlier action");
                    }
                }
            } else {
                prop_assert!(fresh.contains(&chosen));
                for &i in &fresh {
                    prop_assert!(key(scores[i]) <= key(scores[chosen]));
                }
            }
        }
    }
}
