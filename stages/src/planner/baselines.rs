//! The baselines: MPC (certainty equivalence, the paper's eq. 12), and two practitioner
//! planners, UCB on the predictive and Thompson sampling.

use super::{Decision, PlanContext, Planner, candidates, choose};
use crate::filter::{Belief, dot};
use crate::reward::Features;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The decision whose candidate scores best under `score` of its features ([`choose`]).
fn choose_by(ctx: &PlanContext<'_>, score: impl Fn(&Features) -> f64) -> Decision {
    choose(ctx, candidates(ctx).map(|(_, _, f)| score(&f)))
}

/// MPC: `J(u) = C(p', θ̂)²` with θ̂ the posterior mean; the estimation variance plays no part.
/// (`C` is linear in θ, so `C(p', θ̂)` is the predictive mean at `p'`.)
#[derive(Debug, Clone, Default)]
pub struct Mpc;

impl Planner for Mpc {
    fn name(&self) -> &'static str {
        "mpc"
    }

    fn plan(&mut self, belief: &dyn Belief, ctx: &PlanContext<'_>) -> Decision {
        choose_by(ctx, |f| {
            let c = belief.predictive(f).mean;
            c * c
        })
    }
}

/// UCB: `J(u) = C̄ + κ·√P` with κ = 2, fixed a priori (not tuned on the study).
#[derive(Debug, Clone)]
pub struct Ucb {
    /// The exploration weight κ.
    pub kappa: f64,
}

impl Default for Ucb {
    fn default() -> Self {
        Ucb { kappa: 2.0 }
    }
}

impl Planner for Ucb {
    fn name(&self) -> &'static str {
        "ucb"
    }

    fn plan(&mut self, belief: &dyn Belief, ctx: &PlanContext<'_>) -> Decision {
        choose_by(ctx, |f| {
            let p = belief.predictive(f);
            p.mean + self.kappa * p.variance.sqrt()
        })
    }
}

/// Thompson sampling: draw one particle θ̃ by weight, `J(u) = C(p', θ̃)`.
#[derive(Debug, Clone)]
pub struct Thompson {
    rng: Pcg64Mcg,
}

impl Thompson {
    /// A Thompson planner with its own seeded RNG.
    pub fn new(seed: u64) -> Self {
        Thompson {
            rng: Pcg64Mcg::seed_from_u64(seed),
        }
    }
}

impl Planner for Thompson {
    fn name(&self) -> &'static str {
        "thompson"
    }

    fn plan(&mut self, belief: &dyn Belief, ctx: &PlanContext<'_>) -> Decision {
        let view = belief.particles();
        let u: f64 = self.rng.random();
        let mut acc = 0.0;
        let mut pick = view.len().saturating_sub(1);
        for (i, w) in view.weights.iter().enumerate() {
            acc += w;
            if u < acc {
                pick = i;
                break;
            }
        }
        let theta = view.particle(pick);
        choose_by(ctx, |f| dot(f.as_slice(), theta))
    }
}
