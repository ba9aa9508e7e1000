//! The estimate stage on the loop: a detection in, the belief out (the particles and
//! weights written in place into the loaned sample).
//!
//! Its checkpoint is the whole particle filter with the number of the last detection it
//! handled and the count applied: a restarted estimator applies, from the detection
//! service's history, only the detections after it (each exactly once). The stage hands each
//! checkpoint to its store itself, *before* the belief goes out: once the plan stage has a
//! belief, the loop moves on and the detect stage may be restarted (its publisher holds the
//! detection history), so a checkpoint requested only after the belief could be lost with
//! the history (one soak mission in a few hundred lost a detection that way). What a
//! detection that does not decode becomes is the logic's decision (`EstimateStage::reject`).

use super::{Cx, Emit, Stage, Store};
use crate::msg::convert::BeliefSummary;
use crate::msg::{BeliefHeader, DetectionMsg, StageId};
use crate::port::PortError;
use aod_stages::domain::Hemisphere;
use aod_stages::filter::particle::{FilterState, ParticleFilter, ParticleFilterConfig};
use aod_stages::filter::{Belief, Estimator, ParticleView, Predictive};
use aod_stages::reward::{Basis, Features};
use aod_stages::sensor::Measurement;
use aod_stages::stage::estimate::{Applied, EstimateStage};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use std::convert::Infallible;
use std::sync::{Arc, Mutex};
use tracing::{debug, info, trace, warn};

/// The estimate stage's checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    /// The filter.
    pub state: FilterState,
    /// The last detection handled (applied or rejected).
    pub last_seq: u64,
    /// Detections applied.
    pub applied: u64,
    /// Every detection this run's estimators handled, in order: what a supervisor that
    /// resumes the mission rebuilds its trajectory and counts from ([`crate::mission`]).
    pub history: Vec<Handled>,
}

/// One detection an estimator handled, as the mission's record keeps it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Handled {
    /// Its sequence number.
    pub seq: u64,
    /// The viewpoint's grid row and column, as the detection gave them.
    pub row: u8,
    /// See `row`.
    pub col: u8,
    /// Whether the detector saw the target (`confidence` is meaningful only then).
    pub detected: bool,
    /// The detector's confidence.
    pub confidence: f64,
    /// Refused (it did not decode to a measurement): never applied.
    pub rejected: bool,
}

impl Handled {
    fn of(d: &DetectionMsg, rejected: bool) -> Self {
        Handled {
            seq: d.header.seq,
            row: d.row,
            col: d.col,
            detected: d.detected == 1,
            confidence: if d.confidence.is_finite() {
                d.confidence
            } else {
                0.0
            },
            rejected,
        }
    }
}

/// The estimate stage.
pub struct Estimate {
    logic: EstimateStage,
    basis: Basis,
    hemisphere: Hemisphere,
    config: ParticleFilterConfig,
    /// The filter's state after its last update, when the run keeps checkpoints.
    latest: Option<Arc<Mutex<FilterState>>>,
    /// Where the checkpoints go (the run directory's), if the run keeps them.
    store: Option<Box<dyn Store<Checkpoint>>>,
    /// Whether this process has published a belief yet.
    published: bool,
    /// Every detection handled in the run (restored from the checkpoint).
    history: Vec<Handled>,
    len: usize,
}

impl Estimate {
    /// The stage over `filter`, checkpointing into `store` (a run with a run directory)
    /// after each detection it handles, before the belief goes out.
    pub fn new(
        filter: ParticleFilter,
        basis: Basis,
        hemisphere: Hemisphere,
        store: Option<Box<dyn Store<Checkpoint>>>,
    ) -> Self {
        let view = filter.particles();
        let len = BeliefHeader::slice_len(view.weights.len(), view.dim);
        let config = *filter.config();
        let latest = store
            .is_some()
            .then(|| Arc::new(Mutex::new(filter.state())));
        let logic = EstimateStage::new(Self::estimator(filter, &latest), basis, hemisphere);
        Estimate {
            logic,
            basis,
            hemisphere,
            config,
            latest,
            store,
            published: false,
            history: Vec::new(),
            len,
        }
    }

    fn estimator(
        filter: ParticleFilter,
        latest: &Option<Arc<Mutex<FilterState>>>,
    ) -> Box<dyn Estimator> {
        match latest {
            Some(l) => Box::new(Snapshotting {
                inner: filter,
                latest: l.clone(),
            }),
            None => Box::new(filter),
        }
    }

    /// The logic.
    pub fn logic(&self) -> &EstimateStage {
        &self.logic
    }

    /// The checkpoint of now, when the run keeps checkpoints.
    fn snapshot(&self) -> Option<Checkpoint> {
        let state = self.latest.as_ref()?.lock().ok()?.clone();
        Some(Checkpoint {
            state,
            last_seq: self.logic.last_seq(),
            applied: self.logic.applied(),
            history: self.history.clone(),
        })
    }
}

impl Stage for Estimate {
    const ID: StageId = StageId::Estimate;
    type In = DetectionMsg;
    type Out = BeliefHeader;
    type State = Checkpoint;

    fn out_len(&self) -> usize {
        self.len
    }

    fn step(
        &mut self,
        d: &DetectionMsg,
        _: &[u8],
        out: &mut impl Emit<BeliefHeader>,
        cx: &mut Cx<'_>,
    ) -> Result<(), PortError> {
        let me = Self::ID;
        let (seq, step) = (d.header.seq, d.header.step);
        // Resumed from a checkpoint: the belief of the last handled detection may not have
        // gone out before the crash, so it is sent (again) once; the planner plans each step
        // once either way.
        let resend = !self.published && seq == self.logic.last_seq();
        let mut handled = None;
        let m = match Measurement::try_from(d) {
            Ok(m) => match self.logic.apply(seq, &m) {
                Applied::Duplicate if resend => {
                    debug!(seq, "belief of the last handled detection re-sent");
                    m
                }
                Applied::Duplicate => {
                    trace!(seq, "detection applied already");
                    return Ok(());
                }
                Applied::Applied { missed } => {
                    if missed > 0 {
                        warn!(
                            stage = me.name(),
                            "{missed} detection(s) before {seq} never arrived"
                        );
                    }
                    handled = Some(Handled::of(d, false));
                    m
                }
            },
            // Rejected, never applied; the belief goes out unchanged (a step without a
            // measurement) so the loop carries on.
            Err(_) if resend => self.logic.unchanged(d.cell()),
            Err(e) => match self.logic.reject(seq, d.cell()) {
                Some(m) => {
                    cx.refuse(me, "detection", e);
                    handled = Some(Handled::of(d, true));
                    m
                }
                None => return Ok(()),
            },
        };
        cx.handled(step);
        self.history.extend(handled);
        if let Some(c) = self.snapshot()
            && let Some(store) = &mut self.store
        {
            store.save(c);
        }
        let logic = &self.logic;
        let summary = BeliefSummary {
            belief: logic.estimator(),
            measurement: m,
            last_detection_seq: logic.last_seq(),
            detections_applied: logic.applied(),
            best: logic.estimated_best(),
        };
        let sent = out.emit(Some(&d.header), step, self.len, |h, slice| {
            h.set_belief(&summary, slice);
            Ok::<(), Infallible>(())
        })?;
        if sent.is_ok() {
            cx.sent();
            self.published = true;
        }
        Ok(())
    }

    fn restore(&mut self, c: Checkpoint) -> Result<(), String> {
        if c.state.config != self.config {
            return Err("a checkpoint of another configuration".into());
        }
        let (last_seq, applied) = (c.last_seq, c.applied);
        self.history = c.history;
        let filter = ParticleFilter::restore(c.state).map_err(|e| e.to_string())?;
        if let Some(l) = &self.latest
            && let Ok(mut s) = l.lock()
        {
            *s = filter.state();
        }
        let estimator = Self::estimator(filter, &self.latest);
        self.logic =
            EstimateStage::resume(estimator, self.basis, self.hemisphere, last_seq, applied);
        info!(
            "estimator resumed from its checkpoint: {applied} detections applied, \
             the last handled number {last_seq}"
        );
        Ok(())
    }
}

/// A particle filter whose state after every update is kept for the checkpoint.
struct Snapshotting {
    inner: ParticleFilter,
    latest: Arc<Mutex<FilterState>>,
}

impl Belief for Snapshotting {
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    fn mean(&self) -> Vec<f64> {
        self.inner.mean()
    }
    fn covariance(&self) -> DMatrix<f64> {
        self.inner.covariance()
    }
    fn ess(&self) -> f64 {
        self.inner.ess()
    }
    fn predictive(&self, features: &Features) -> Predictive {
        self.inner.predictive(features)
    }
    fn particles(&self) -> ParticleView<'_> {
        self.inner.particles()
    }
    fn covariance_trace(&self) -> f64 {
        self.inner.covariance_trace()
    }
}

impl Estimator for Snapshotting {
    fn update(&mut self, measurement: &Measurement) {
        self.inner.update(measurement);
        if let Ok(mut l) = self.latest.lock() {
            *l = self.inner.state();
        }
    }
    fn measurements(&self) -> u64 {
        self.inner.measurements()
    }
}
