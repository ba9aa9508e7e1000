//! The estimate stage: applies each detection exactly once, in sequence order, to an
//! [`Estimator`], and says which detection it applied last.

use crate::domain::{Cell, Hemisphere};
use crate::filter::Estimator;
use crate::reward::{Basis, RewardModel};
use crate::sensor::Measurement;
use crate::stage::Sequence;

/// What became of a detection handed to the stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// It was applied; `missed` detections before it never arrived.
    Applied {
        /// Sequence numbers skipped between the previous detection and this one.
        missed: u64,
    },
    /// Its sequence number was applied already (a replay): ignored.
    Duplicate,
}

/// The estimate stage.
pub struct EstimateStage {
    estimator: Box<dyn Estimator>,
    basis: Basis,
    hemisphere: Hemisphere,
    seq: Sequence,
    applied: u64,
    missed: u64,
    last: Option<Measurement>,
}

impl EstimateStage {
    /// A fresh stage: nothing applied yet (sequence numbers start at 1).
    pub fn new(estimator: Box<dyn Estimator>, basis: Basis, hemisphere: Hemisphere) -> Self {
        Self::resume(estimator, basis, hemisphere, 0, 0)
    }

    /// A stage that resumes from a restored estimator which has applied `applied` detections,
    /// the last of them number `last_seq`.
    pub fn resume(
        estimator: Box<dyn Estimator>,
        basis: Basis,
        hemisphere: Hemisphere,
        last_seq: u64,
        applied: u64,
    ) -> Self {
        EstimateStage {
            estimator,
            basis,
            hemisphere,
            seq: Sequence::resumed(last_seq),
            applied,
            missed: 0,
            last: None,
        }
    }

    /// Applies detection number `seq` unless it was applied already.
    pub fn apply(&mut self, seq: u64, measurement: &Measurement) -> Applied {
        let Some(missed) = self.seq.advance(seq) else {
            return Applied::Duplicate;
        };
        self.estimator.update(measurement);
        self.applied += 1;
        self.missed += missed;
        self.last = Some(*measurement);
        Applied::Applied { missed }
    }

    /// Detection number `seq` could not be decoded to a measurement (a corrupt detection):
    /// it is never applied, and the step goes on as after a miss without a measurement, at
    /// the viewpoint the detection names (`cell`, when it is on the grid), else at the last
    /// measured one, else at (0, 0). `None` when `seq` was handled already.
    pub fn reject(&mut self, seq: u64, cell: Option<Cell>) -> Option<Measurement> {
        self.missed += self.seq.advance(seq)?;
        Some(self.unchanged(cell))
    }

    /// What a rejected detection at `cell` stands for in the belief: a miss, not applied
    /// ([`EstimateStage::reject`]); also what a belief re-sent after a restart carries.
    pub fn unchanged(&self, cell: Option<Cell>) -> Measurement {
        let cell = cell.or(self.last.map(|l| l.cell)).unwrap_or(Cell::ORIGIN);
        Measurement {
            cell,
            position: nalgebra::Vector3::zeros(),
            outcome: crate::sensor::Outcome::Missed,
        }
    }

    /// The current belief.
    pub fn estimator(&self) -> &dyn Estimator {
        self.estimator.as_ref()
    }

    /// The sequence number of the last handled detection, applied or rejected (0: none).
    pub fn last_seq(&self) -> u64 {
        self.seq.last()
    }

    /// Detections applied so far.
    pub fn applied(&self) -> u64 {
        self.applied
    }

    /// Sequence numbers that never arrived.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// The last applied measurement.
    pub fn last_measurement(&self) -> Option<Measurement> {
        self.last
    }

    /// The best grid viewpoint under the posterior mean θ, and its predicted confidence.
    pub fn estimated_best(&self) -> Option<(Cell, f64)> {
        RewardModel::new(self.basis, self.estimator.mean()).map(|m| m.best_cell(&self.hemisphere))
    }
}
