//! One-step-ahead planners over the five admissible actions, behind one interface.
//!
//! Every planner scores each action `u` by the predicted confidence at `p' = pₖ + u` under the
//! current belief and picks the best; ties break in [`Action::ALL`] order, so a run is
//! deterministic for a seed.

use crate::domain::{Action, Cell, Hemisphere};
use crate::estimate::Belief;
use crate::reward::Basis;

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
}
