//! The estimate stage: applies each detection exactly once, in sequence order, to an
//! [`Estimator`], and says which detection it applied last.

use crate::domain::{Cell, Hemisphere};
use crate::filter::Estimator;
use crate::reward::{Basis, RewardModel};
use crate::sensor::Measurement;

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
    last_seq: u64,
    applied: u64,
    missed: u64,
    last: Option<Measurement>,
    on_handled: Option<HandledHook>,
}

/// Called with (last handled sequence number, detections applied) after each new detection.
pub type HandledHook = Box<dyn FnMut(u64, u64) + Send>;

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
            last_seq,
            applied,
            missed: 0,
            last: None,
            on_handled: None,
        }
    }

    /// Applies detection number `seq` unless it was applied already.
    pub fn apply(&mut self, seq: u64, measurement: &Measurement) -> Applied {
        if seq <= self.last_seq {
            return Applied::Duplicate;
        }
        let missed = seq - self.last_seq - 1;
        self.estimator.update(measurement);
        self.last_seq = seq;
        self.applied += 1;
        self.missed += missed;
        self.last = Some(*measurement);
        self.handled();
        Applied::Applied { missed }
    }

    /// Marks detection number `seq` as handled without applying it (a rejected, corrupt
    /// detection); `false` when it was handled already.
    pub fn skip(&mut self, seq: u64) -> bool {
        if seq <= self.last_seq {
            return false;
        }
        self.missed += seq - self.last_seq - 1;
        self.last_seq = seq;
        self.handled();
        true
    }

    /// Calls `hook` after every newly handled detection (applied or skipped), e.g. to
    /// checkpoint the estimator.
    pub fn on_handled(&mut self, hook: HandledHook) {
        self.on_handled = Some(hook);
    }

    fn handled(&mut self) {
        let (seq, applied) = (self.last_seq, self.applied);
        if let Some(h) = &mut self.on_handled {
            h(seq, applied);
        }
    }

    /// The current belief.
    pub fn estimator(&self) -> &dyn Estimator {
        self.estimator.as_ref()
    }

    /// The sequence number of the last applied detection (0: none).
    pub fn last_seq(&self) -> u64 {
        self.last_seq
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
