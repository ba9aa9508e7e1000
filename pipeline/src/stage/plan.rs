//! The plan stage on the loop: a belief in, the next command out (the TCP pose that puts
//! the camera at the chosen viewpoint: camera × hand-eye⁻¹).

use super::{Cx, Emit, Stage};
use crate::msg::{BeliefHeader, CommandMsg, StageId};
use crate::port::PortError;
use aod_stages::domain::Hemisphere;
use aod_stages::stage::arm::viewpoint_pose;
use aod_stages::stage::plan::PlanStage;
use nalgebra::Isometry3;
use std::convert::Infallible;
use tracing::trace;

/// The plan stage.
pub struct Plan {
    logic: PlanStage,
    hemisphere: Hemisphere,
    hand_eye: Isometry3<f64>,
}

impl Plan {
    /// The stage over `logic`; `hand_eye` (the camera in the TCP frame) turns the chosen
    /// viewpoint into the TCP pose commanded.
    pub fn new(logic: PlanStage, hemisphere: Hemisphere, hand_eye: Isometry3<f64>) -> Self {
        Plan {
            logic,
            hemisphere,
            hand_eye,
        }
    }
}

impl Stage for Plan {
    const ID: StageId = StageId::Plan;
    type In = BeliefHeader;
    type Out = CommandMsg;
    type State = ();

    fn step(
        &mut self,
        bh: &BeliefHeader,
        particles: &[f64],
        out: &mut impl Emit<CommandMsg>,
        cx: &mut Cx<'_>,
    ) -> Result<(), PortError> {
        let step = bh.header.step;
        let belief = match bh.view(particles) {
            Ok(b) => b,
            Err(e) => {
                cx.refuse(Self::ID, "belief", e);
                return Ok(());
            }
        };
        if !self.logic.is_new(step) {
            trace!(step, "belief planned already");
            return Ok(());
        }
        cx.handled(step);
        let Some(plan) = self
            .logic
            .plan(&belief.particles, belief.current, step, belief.measured)
        else {
            return Ok(());
        };
        let pose = viewpoint_pose(&self.hemisphere, plan.decision.target, &self.hand_eye);
        out.emit(Some(&bh.header), step, 0, |m, _| {
            m.set_plan(&plan, &pose, bh.header.seq);
            Ok::<(), Infallible>(())
        })?
        .ok();
        cx.sent();
        Ok(())
    }
}
