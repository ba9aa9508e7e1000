//! The particle filter over θ.
//!
//! - N particles, row-major in one flat `Vec<f64>` (`n · dim`, what [`Belief::particles`]
//!   and the pipeline's belief message carry), drawn from the uniform prior (a box, or
//!   between factors of a nominal θ: [`crate::scenario::Prior::bounds`]). The update reads a
//!   second copy in blocks of 8 particles stored component by component, rebuilt after each
//!   resampling (the lane kernels of `filter::lanes`: vectorised, compiled for the
//!   [`Isa`] the filter is given, by default the best the CPU has, with the same bits on
//!   every instruction set: [`ParticleFilter::with_isa`]).
//! - Log-domain weights: each measurement adds its log-likelihood
//!   ([`SensorModel::log_likelihood`] semantics: a detection is Gaussian noise times the
//!   detection probability, a miss has probability `1 − P_D(c)`), then the log weights are
//!   renormalised by a log-sum-exp (one `exp` per particle and update, one `ln` in all). One
//!   pass over the particles computes the log-likelihoods, the weights and their moments,
//!   a second over the weights normalises them; sums over the particles run in 8 partial
//!   sums, so results differ from a sequential sum in the last bits, not from run to run.
//! - When the ESS `1/Σw²` falls under `ess_threshold_fraction · N`: systematic resampling, then
//!   `mh_steps` Metropolis–Hastings moves. The proposal is a random walk
//!   `θ' = θ + h·L·z`, `z ~ N(0, I)`, with `LLᵀ` the covariance of the resampled cloud
//!   (estimated from an evenly strided subsample of at most 4096 particles) and
//!   `h = (4/(N(d+2)))^{1/(d+4)}` the regularised particle filter's bandwidth.
//!   It is accepted with probability `min(1, π(θ')/π(θ))`, `π` = prior × the likelihood of
//!   the **whole** history. The history is kept in a form whose size does not grow with it:
//!   the Gaussian part as the sufficient statistics `Σφφᵀ`, `Σφ𝒞`, `Σ𝒞²` ([`SufficientStats`]),
//!   and the detection-probability part as detection and miss counts per grid cell
//!   ([`CellCounts`], at most 220 cells). A move costs `O(N·d²)` without misses and
//!   `O(N·(d² + cells·d))` with them, whatever the number of measurements.
//! - The weighted mean and covariance are cached after every update, so
//!   [`Belief::predictive`] is `O(d²)`.
//!
//! Randomness is reproducible and restartable: the RNG of the `k`-th update is seeded from
//! `(seed, k)`, so [`ParticleFilter::state`] / [`ParticleFilter::restore`] resume exactly
//! (the state carries the cached moments too: see [`FilterState::mean`]).
//!
//! ```
//! use aod_stages::filter::particle::{ParticleFilter, ParticleFilterConfig};
//! use aod_stages::filter::{Belief, Estimator};
//! use aod_stages::scenario::Scenario;
//! # let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml");
//! let scenario = Scenario::load(&path).unwrap();
//! let config = ParticleFilterConfig { particles: 2000, ..ParticleFilterConfig::default() };
//! let mut filter = ParticleFilter::from_scenario(&config, &scenario).unwrap();
//! let sensor = scenario.simulated_sensor();
//! let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(1);
//! let cell = scenario.start;
//! let m = sensor.measure(cell, scenario.hemisphere.relative_position(cell), &mut rng);
//! filter.update(&m);
//! // Export the complete state (e.g. to a file), restore it in a new process.
//! let state = filter.state();
//! let again = ParticleFilter::restore(state).unwrap();
//! assert_eq!(again.mean(), filter.mean());
//! assert_eq!(again.measurements(), 1);
//! ```

use super::lanes::{self, Isa, Moments};
use super::{Belief, BeliefError, Estimator, ParticleView, Predictive, dot, weighted_moments};
use crate::domain::{AZIMUTH_COLUMNS, ELEVATION_ROWS};
use crate::reward::{Basis, Features};
use crate::scenario::Scenario;
use crate::sensor::{Measurement, Outcome, SensorModel};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Exp1, StandardNormal};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// Largest subsample the MH proposal's covariance is estimated from.
const PROPOSAL_SAMPLE: usize = 4096;

/// The smallest `Σ e^lw` (`e^−64`) for which the update's first pass, with the weights
/// shifted by 0, is kept. Above it, a weight `e^lw` underflows to 0 only where the
/// normalised log weight is below `−745 + 64`, where the sequential code, shifting by the
/// maximum, already rounds weights to 0 or nearly (`−745`); the largest weight and its
/// square stay normal numbers. Only an update that all particles disagree with (an outlier)
/// takes the shifted path.
const SUM_FITS_FROM: f64 = 1.603_810_890_548_638e-28;

/// Number of grid cells the miss counts are indexed by.
const CELLS: usize = ELEVATION_ROWS * AZIMUTH_COLUMNS;

/// Why a filter could not be built, restored or updated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// A configuration field is out of range.
    #[error("field `{field}`: {message}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The prior bounds do not match the basis or are not finite `lo < hi`.
    #[error("prior bounds: {0}")]
    Bounds(String),
    /// A restored state is inconsistent.
    #[error("filter state: {0}")]
    State(String),
    /// Received particles are malformed.
    #[error("particles: {0}")]
    Particles(#[from] BeliefError),
    /// A measurement cannot be used (non-finite confidence or position, cell off the grid).
    #[error("measurement rejected: {0}")]
    Measurement(String),
}

/// How to build a particle filter (the `[estimator]` table of a pipeline config).
///
/// ```
/// let c: aod_stages::filter::particle::ParticleFilterConfig =
///     toml::from_str("particles = 10000\nseed = 7").unwrap();
/// assert_eq!(c.ess_threshold_fraction, 0.5);
/// assert_eq!(c.mh_steps, 1);
/// c.validate().unwrap();
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParticleFilterConfig {
    /// Number of particles N (≥ 1).
    pub particles: usize,
    /// Resample when ESS < this fraction of N; in (0, 1] (default 0.5).
    #[serde(default = "default_ess_fraction")]
    pub ess_threshold_fraction: f64,
    /// Metropolis–Hastings moves after each resampling (default 1; 0 disables the move).
    #[serde(default = "default_mh_steps")]
    pub mh_steps: usize,
    /// Seed of every random draw the filter makes.
    #[serde(default)]
    pub seed: u64,
}

fn default_ess_fraction() -> f64 {
    0.5
}

fn default_mh_steps() -> usize {
    1
}

impl Default for ParticleFilterConfig {
    fn default() -> Self {
        ParticleFilterConfig {
            particles: 10_000,
            ess_threshold_fraction: default_ess_fraction(),
            mh_steps: default_mh_steps(),
            seed: 0,
        }
    }
}

impl ParticleFilterConfig {
    /// Checks every field; the error names the field.
    pub fn validate(&self) -> Result<(), FilterError> {
        if self.particles == 0 {
            return Err(FilterError::Config {
                field: "particles",
                message: "must be at least 1".into(),
            });
        }
        if !(self.ess_threshold_fraction > 0.0 && self.ess_threshold_fraction <= 1.0) {
            return Err(FilterError::Config {
                field: "ess_threshold_fraction",
                message: format!("must be in (0, 1], got {}", self.ess_threshold_fraction),
            });
        }
        if self.mh_steps > 1000 {
            return Err(FilterError::Config {
                field: "mh_steps",
                message: format!("must be at most 1000, got {}", self.mh_steps),
            });
        }
        Ok(())
    }
}

/// The Gaussian part of the measurement history, as sufficient statistics of the detections.
///
/// `Σ (𝒞ₖ − φₖᵀθ)² = θᵀGθ − 2cᵀθ + s` with `G = Σφφᵀ` (`gram`, row-major `d × d`),
/// `c = Σφ𝒞` (`cross`) and `s = Σ𝒞²` (`sum_sq`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SufficientStats {
    /// `Σφφᵀ`, row-major `d × d`.
    pub gram: Vec<f64>,
    /// `Σφ𝒞`.
    pub cross: Vec<f64>,
    /// `Σ𝒞²`.
    pub sum_sq: f64,
    /// Number of detections summed.
    pub detections: u64,
}

impl SufficientStats {
    /// Empty statistics for dimension `dim`.
    pub fn new(dim: usize) -> Self {
        SufficientStats {
            gram: vec![0.0; dim * dim],
            cross: vec![0.0; dim],
            sum_sq: 0.0,
            detections: 0,
        }
    }

    /// Adds one detection `𝒞` at features `φ`.
    pub fn add(&mut self, phi: &[f64], confidence: f64) {
        let d = phi.len();
        for i in 0..d {
            for j in 0..d {
                self.gram[i * d + j] += phi[i] * phi[j];
            }
            self.cross[i] += phi[i] * confidence;
        }
        self.sum_sq += confidence * confidence;
        self.detections += 1;
    }

    /// `θᵀGθ − 2cᵀθ` (the θ-dependent part of the residual sum of squares).
    #[inline]
    pub fn quadratic(&self, theta: &[f64]) -> f64 {
        let d = theta.len();
        let mut q = 0.0;
        for i in 0..d {
            let row = &self.gram[i * d..(i + 1) * d];
            // Symmetric: diagonal once, upper triangle twice.
            let mut s = 0.5 * row[i] * theta[i];
            for j in i + 1..d {
                s += row[j] * theta[j];
            }
            q += theta[i] * (2.0 * s - 2.0 * self.cross[i]);
        }
        q
    }
}

/// Detection and miss counts at one grid cell, with the cell's features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellCount {
    /// Row-major cell index ([`crate::domain::Cell::index`]).
    pub cell: u16,
    /// `φ` at the cell (from the first measurement there).
    pub features: Vec<f64>,
    /// Detections at the cell.
    pub detections: u32,
    /// Misses at the cell.
    pub misses: u32,
}

/// The detection-probability part of the history: counts per visited cell (≤ 220).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellCounts {
    /// Visited cells in order of first visit.
    pub cells: Vec<CellCount>,
}

impl CellCounts {
    fn add(&mut self, cell: u16, phi: &[f64], detected: bool) {
        let entry = match self.cells.iter().position(|c| c.cell == cell) {
            Some(i) => &mut self.cells[i],
            None => {
                self.cells.push(CellCount {
                    cell,
                    features: phi.to_vec(),
                    detections: 0,
                    misses: 0,
                });
                let last = self.cells.len() - 1;
                &mut self.cells[last]
            }
        };
        if detected {
            entry.detections += 1;
        } else {
            entry.misses += 1;
        }
    }
}

/// The complete state of a [`ParticleFilter`]: everything needed to resume exactly.
/// Serialisable (serde); particles stay flat row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterState {
    /// The configuration the filter was built with.
    pub config: ParticleFilterConfig,
    /// The reward basis.
    pub basis: Basis,
    /// Prior bounds per component.
    pub bounds: Vec<(f64, f64)>,
    /// Sensor noise and detection model.
    pub sensor: SensorModel,
    /// `n · dim` particle values, row-major.
    pub particles: Vec<f64>,
    /// `n` log weights, normalised (log-sum-exp = 0).
    pub log_weights: Vec<f64>,
    /// `n` weights, normalised (sum 1): `exp` of `log_weights` as the filter computed them.
    pub weights: Vec<f64>,
    /// `n` values of log(prior × likelihood of the whole history) at each particle, kept
    /// incrementally (the MH move's current densities).
    pub log_targets: Vec<f64>,
    /// Gaussian sufficient statistics of the detections.
    pub stats: SufficientStats,
    /// Detection and miss counts per cell.
    pub cells: CellCounts,
    /// Measurements applied (also the RNG counter: update `k` draws from `(seed, k)`).
    pub measurements: u64,
    /// Resamplings so far.
    pub resamples: u64,
    /// The cached posterior mean (`dim`). An update computes the moments in its pass over
    /// the particles, from the weights before they are normalised; recomputed from the
    /// normalised weights they can differ in the last bits, so the state carries them and
    /// a restored filter plans exactly as the original. Empty (a state written before this
    /// field existed): recomputed.
    #[serde(default)]
    pub mean: Vec<f64>,
    /// The cached posterior covariance, row-major `dim × dim`; see `mean`.
    #[serde(default)]
    pub covariance: Vec<f64>,
}

/// Counters of what the filter did (for logs and benchmarks).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FilterCounters {
    /// Resamplings.
    pub resamples: u64,
    /// MH proposals made.
    pub proposed: u64,
    /// MH proposals accepted.
    pub accepted: u64,
}

/// The particle filter. See the module docs.
#[derive(Debug, Clone)]
pub struct ParticleFilter {
    config: ParticleFilterConfig,
    basis: Basis,
    dim: usize,
    bounds: Vec<(f64, f64)>,
    sensor: SensorModel,
    particles: Vec<f64>,
    // The same particles in blocks of `lanes::LANES` (`lanes::to_blocks`), what the
    // update's lane kernels read; rebuilt whenever `particles` changes (resampling, moves).
    blocks: Vec<f64>,
    // What the lane kernels are compiled for: a speed choice, never part of the state (every
    // choice gives the same bits).
    isa: Isa,
    log_weights: Vec<f64>,
    weights: Vec<f64>,
    stats: SufficientStats,
    cells: CellCounts,
    measurements: u64,
    counters: FilterCounters,
    // Caches and scratch, rebuilt from the above.
    mean: Vec<f64>,
    cov: Vec<f64>,
    ess: f64,
    scratch: Vec<f64>,
    log_target: Vec<f64>,
    scratch_lt: Vec<f64>,
    counts: Vec<u32>,
}

pub use crate::seed::mix64;

fn check_bounds(basis: Basis, bounds: &[(f64, f64)]) -> Result<(), FilterError> {
    if bounds.len() != basis.len() {
        return Err(FilterError::Bounds(format!(
            "{} bounds for a {}-term basis",
            bounds.len(),
            basis.len()
        )));
    }
    if let Some(i) = bounds
        .iter()
        .position(|(lo, hi)| !(lo.is_finite() && hi.is_finite() && lo < hi))
    {
        return Err(FilterError::Bounds(format!(
            "component {i}: need finite lo < hi, got {:?}",
            bounds[i]
        )));
    }
    Ok(())
}

impl ParticleFilter {
    /// A filter with `config.particles` particles drawn uniformly within `bounds` (one
    /// `(lo, hi)` per basis term).
    pub fn new(
        config: &ParticleFilterConfig,
        basis: Basis,
        bounds: &[(f64, f64)],
        sensor: SensorModel,
    ) -> Result<Self, FilterError> {
        config.validate()?;
        check_bounds(basis, bounds)?;
        let dim = basis.len();
        let n = config.particles;
        let mut rng = Pcg64Mcg::seed_from_u64(mix64(config.seed ^ 0x5052_494f_5200_0000));
        let mut particles = vec![0.0; n * dim];
        for theta in particles.chunks_exact_mut(dim) {
            for (t, (lo, hi)) in theta.iter_mut().zip(bounds) {
                *t = lo + (hi - lo) * rng.random::<f64>();
            }
        }
        let lw = -(n as f64).ln();
        let mut filter = ParticleFilter {
            config: *config,
            basis,
            dim,
            bounds: bounds.to_vec(),
            sensor,
            particles,
            blocks: Vec::new(),
            isa: Isa::best(),
            log_weights: vec![lw; n],
            weights: vec![1.0 / n as f64; n],
            stats: SufficientStats::new(dim),
            cells: CellCounts::default(),
            measurements: 0,
            counters: FilterCounters::default(),
            mean: vec![0.0; dim],
            cov: vec![0.0; dim * dim],
            ess: n as f64,
            scratch: Vec::new(),
            log_target: vec![0.0; n],
            scratch_lt: Vec::new(),
            counts: Vec::new(),
        };
        filter.rebuild_blocks();
        filter.refresh_moments();
        Ok(filter)
    }

    /// A filter for a scenario: its basis, prior bounds and sensor. `config.particles`
    /// decides N (the CLI resolves the scenario's `particles` against its own flag).
    pub fn from_scenario(
        config: &ParticleFilterConfig,
        scenario: &Scenario,
    ) -> Result<Self, FilterError> {
        Self::new(
            config,
            scenario.file.basis,
            &scenario.prior_bounds(),
            scenario.sensor,
        )
    }

    /// The filter with its update's kernels compiled for `isa` (or the best instruction set
    /// the CPU has below it: [`Isa::supported`]). Every choice gives the same bits, so this
    /// changes the speed only; a new or restored filter uses [`Isa::best`].
    ///
    /// ```
    /// use aod_stages::filter::Isa;
    /// use aod_stages::filter::particle::{ParticleFilter, ParticleFilterConfig};
    /// use aod_stages::scenario::Scenario;
    /// # let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios/s1.toml");
    /// let scenario = Scenario::load(&path).unwrap();
    /// let cfg = ParticleFilterConfig { particles: 100, ..ParticleFilterConfig::default() };
    /// let f = ParticleFilter::from_scenario(&cfg, &scenario).unwrap().with_isa(Isa::Baseline);
    /// assert_eq!(f.isa(), Isa::Baseline);
    /// ```
    pub fn with_isa(mut self, isa: Isa) -> Self {
        self.isa = isa.supported();
        self
    }

    /// The instruction set the update's kernels run on.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// The complete state, to persist or ship; [`ParticleFilter::restore`] resumes from it
    /// bit for bit.
    pub fn state(&self) -> FilterState {
        FilterState {
            config: self.config,
            basis: self.basis,
            bounds: self.bounds.clone(),
            sensor: self.sensor,
            particles: self.particles.clone(),
            log_weights: self.log_weights.clone(),
            weights: self.weights.clone(),
            log_targets: self.log_target.clone(),
            stats: self.stats.clone(),
            cells: self.cells.clone(),
            measurements: self.measurements,
            resamples: self.counters.resamples,
            mean: self.mean.clone(),
            covariance: self.cov.clone(),
        }
    }

    /// Resumes from a [`FilterState`], after checking that it is consistent (shapes, finite
    /// values, normalised weights, cells on the grid).
    pub fn restore(state: FilterState) -> Result<Self, FilterError> {
        state.config.validate()?;
        check_bounds(state.basis, &state.bounds)?;
        let dim = state.basis.len();
        let n = state.log_weights.len();
        if n != state.config.particles {
            return Err(FilterError::State(format!(
                "{n} weights but config.particles = {}",
                state.config.particles
            )));
        }
        let weights = state.weights;
        ParticleView::new(dim, &state.particles, &weights)?;
        if weights.len() != n
            || state
                .log_weights
                .iter()
                .zip(&weights)
                .any(|(l, w)| l.is_nan() || *l > 1e-9 || (l.exp() - w).abs() > 1e-9)
        {
            return Err(FilterError::State(
                "log_weights and weights disagree".into(),
            ));
        }
        if state.log_targets.len() != n || state.log_targets.iter().any(|v| v.is_nan()) {
            return Err(FilterError::State("log_targets malformed".into()));
        }
        if state.stats.gram.len() != dim * dim
            || state.stats.cross.len() != dim
            || !state
                .stats
                .gram
                .iter()
                .chain(&state.stats.cross)
                .all(|v| v.is_finite())
            || !state.stats.sum_sq.is_finite()
        {
            return Err(FilterError::State("sufficient statistics malformed".into()));
        }
        if state.cells.cells.len() > CELLS
            || state.cells.cells.iter().any(|c| {
                usize::from(c.cell) >= CELLS
                    || c.features.len() != dim
                    || !c.features.iter().all(|v| v.is_finite())
            })
        {
            return Err(FilterError::State("cell counts malformed".into()));
        }
        let cached = (state.mean, state.covariance);
        let mut filter = ParticleFilter {
            config: state.config,
            basis: state.basis,
            dim,
            bounds: state.bounds,
            sensor: state.sensor,
            particles: state.particles,
            blocks: Vec::new(),
            isa: Isa::best(),
            log_weights: state.log_weights,
            weights,
            stats: state.stats,
            cells: state.cells,
            measurements: state.measurements,
            counters: FilterCounters {
                resamples: state.resamples,
                ..FilterCounters::default()
            },
            mean: vec![0.0; dim],
            cov: vec![0.0; dim * dim],
            ess: 0.0,
            scratch: Vec::new(),
            log_target: state.log_targets,
            scratch_lt: Vec::new(),
            counts: Vec::new(),
        };
        filter.rebuild_blocks();
        filter.refresh_moments();
        match cached {
            (mean, cov) if mean.is_empty() && cov.is_empty() => {}
            (mean, cov) => {
                if !moments_agree(&mean, &cov, &filter.mean, &filter.cov) {
                    return Err(FilterError::State(
                        "cached mean and covariance disagree with the particles".into(),
                    ));
                }
                filter.mean = mean;
                filter.cov = cov;
            }
        }
        Ok(filter)
    }

    /// The configuration.
    pub fn config(&self) -> &ParticleFilterConfig {
        &self.config
    }

    /// The particles, flat row-major `n · dim` (what the pipeline copies to shared memory).
    pub fn particle_values(&self) -> &[f64] {
        &self.particles
    }

    /// The normalised weights (`n`).
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// The normalised log weights (`n`).
    pub fn log_weights(&self) -> &[f64] {
        &self.log_weights
    }

    /// The Gaussian sufficient statistics of the history.
    pub fn stats(&self) -> &SufficientStats {
        &self.stats
    }

    /// The per-cell detection and miss counts.
    pub fn cell_counts(&self) -> &CellCounts {
        &self.cells
    }

    /// What the filter did so far.
    pub fn counters(&self) -> FilterCounters {
        self.counters
    }

    /// Posterior mean (cached), without allocating.
    pub fn mean_slice(&self) -> &[f64] {
        &self.mean
    }

    /// Posterior covariance (cached), row-major, without allocating.
    pub fn covariance_slice(&self) -> &[f64] {
        &self.cov
    }

    /// Applies a measurement, refusing one that cannot be used (non-finite confidence or
    /// position, cell off the grid): then the filter is unchanged.
    pub fn try_update(&mut self, m: &Measurement) -> Result<(), FilterError> {
        if !m.position.iter().all(|v| v.is_finite()) {
            return Err(FilterError::Measurement("non-finite position".into()));
        }
        if let Outcome::Detected { confidence } = m.outcome
            && !confidence.is_finite()
        {
            return Err(FilterError::Measurement(format!(
                "non-finite confidence {confidence}"
            )));
        }
        let cell = m.cell.index();
        if cell >= CELLS {
            return Err(FilterError::Measurement(format!(
                "cell {cell} off the grid"
            )));
        }
        let features = self.basis.features(&m.position);
        let phi = features.as_slice();
        self.reweight(phi, m.outcome);
        if let Outcome::Detected { confidence } = m.outcome {
            self.stats.add(phi, confidence);
        }
        if self.sensor.detection.can_miss() {
            self.cells
                .add(cell as u16, phi, m.outcome.confidence().is_some());
        }
        self.measurements += 1;
        let n = self.weights.len() as f64;
        if self.ess < self.config.ess_threshold_fraction * n {
            let mut rng = Pcg64Mcg::seed_from_u64(mix64(
                self.config.seed ^ mix64(self.measurements.wrapping_add(0x4d48)),
            ));
            self.resample(&mut rng);
            if self.config.mh_steps > 0 {
                // The proposal scale: the covariance of the resampled cloud, estimated from
                // an evenly strided subsample of at most PROPOSAL_SAMPLE particles (a
                // proposal needs the shape, not every digit; the belief's own moments below
                // use every particle).
                self.proposal_moments();
                let chol =
                    proposal_cholesky(&self.cov, self.dim, bandwidth(self.weights.len(), self.dim));
                self.move_particles(&chol, &mut rng);
            }
            self.rebuild_blocks();
            self.refresh_moments();
        }
        Ok(())
    }

    /// Adds the measurement's log-likelihood to the log weights and targets, renormalises
    /// (`lw −= ln Σ e^lw`, `w = e^lw`: one `exp` per particle, one `ln`), and refreshes the
    /// cached moments and ESS from the new weights: one lane-parallel pass over the particles
    /// and one over the weights.
    fn reweight(&mut self, phi: &[f64], outcome: Outcome) {
        match self.dim {
            6 => self.reweight_fixed::<6>(phi, outcome),
            _ => self.reweight_fixed::<20>(phi, outcome),
        }
    }

    fn reweight_fixed<const D: usize>(&mut self, phi: &[f64], outcome: Outcome) {
        let mut f = [0.0; D];
        f.copy_from_slice(&phi[..D]);
        // The moments are shifted by the previous mean, a point inside the cloud.
        let mut k = [0.0; D];
        k.copy_from_slice(&self.mean[..D]);
        // Weights shifted by 0, an upper bound of the new log weights (`lanes::Update`).
        let sums = lanes::run_on(
            self.isa,
            lanes::Update::<D> {
                blocks: &self.blocks,
                log_weights: &mut self.log_weights,
                log_targets: &mut self.log_target,
                weights: &mut self.weights,
                phi: f,
                outcome,
                sensor: self.sensor,
                shift: 0.0,
                k,
            },
        );
        let out = Moments {
            mean: &mut self.mean,
            cov: &mut self.cov,
        };
        let sum = sums.total();
        if sum >= SUM_FITS_FROM && sum.is_finite() {
            sums.finish(out);
            let squares = lanes::run_on(
                self.isa,
                lanes::Rescale {
                    log_weights: &mut self.log_weights,
                    weights: &mut self.weights,
                    shift: sum.ln(),
                    scale: 1.0 / sum,
                },
            );
            self.ess = if squares > 0.0 { 1.0 / squares } else { 0.0 };
        } else {
            // The log weights are all far below 0 (the weights e^lw lose precision or
            // underflow), or some above it (overflow): redo the weights shifted by the
            // largest (an exact maximum, the same in any order).
            let max = self
                .log_weights
                .iter()
                .fold(f64::NEG_INFINITY, |a, &b| if b > a { b } else { a });
            let sum = lanes::run_on(
                self.isa,
                lanes::ExpSum {
                    log_weights: &self.log_weights,
                    weights: &mut self.weights,
                    max,
                },
            );
            self.ess = lanes::run_on(
                self.isa,
                lanes::NormaliseMoments::<D> {
                    blocks: &self.blocks,
                    log_weights: &mut self.log_weights,
                    weights: &mut self.weights,
                    shift: max + sum.ln(),
                    inv: 1.0 / sum,
                    k,
                    out,
                },
            );
        }
    }

    /// `blocks` from `particles`.
    fn rebuild_blocks(&mut self) {
        match self.dim {
            6 => lanes::to_blocks::<6>(&self.particles, &mut self.blocks),
            _ => lanes::to_blocks::<20>(&self.particles, &mut self.blocks),
        }
    }

    /// Systematic resampling: N ordered positions `(u + i)/N`, one uniform `u`.
    fn resample(&mut self, rng: &mut Pcg64Mcg) {
        let n = self.weights.len();
        let dim = self.dim;
        self.scratch.resize(n * dim, 0.0);
        let mut counts = std::mem::take(&mut self.counts);
        systematic_counts_into(&self.weights, rng.random::<f64>(), &mut counts);
        let mut out = 0;
        for (i, &k) in counts.iter().enumerate() {
            for _ in 0..k {
                self.scratch[out * dim..(out + 1) * dim]
                    .copy_from_slice(&self.particles[i * dim..(i + 1) * dim]);
                out += 1;
            }
        }
        std::mem::swap(&mut self.particles, &mut self.scratch);
        self.scratch_lt.resize(n, 0.0);
        let mut out = 0;
        for (i, &k) in counts.iter().enumerate() {
            for _ in 0..k {
                self.scratch_lt[out] = self.log_target[i];
                out += 1;
            }
        }
        std::mem::swap(&mut self.log_target, &mut self.scratch_lt);
        self.counts = counts;
        let lw = -(n as f64).ln();
        self.log_weights.fill(lw);
        self.weights.fill(1.0 / n as f64);
        self.counters.resamples += 1;
    }

    /// Mean and covariance of the (equal-weight, just resampled) particles from a strided
    /// subsample, into the moment caches; uses the scratch buffers freed by resampling.
    fn proposal_moments(&mut self) {
        let n = self.weights.len();
        let dim = self.dim;
        let stride = n.div_ceil(PROPOSAL_SAMPLE).max(1);
        let mut m = 0;
        self.scratch.resize(n * dim, 0.0);
        for theta in self.particles.chunks_exact(dim).step_by(stride) {
            self.scratch[m * dim..(m + 1) * dim].copy_from_slice(theta);
            m += 1;
        }
        self.scratch_lt.resize(n.max(m), 0.0);
        self.scratch_lt[..m].fill(1.0 / m as f64);
        weighted_moments(
            dim,
            &self.scratch[..m * dim],
            &self.scratch_lt[..m],
            &mut self.mean,
            &mut self.cov,
        );
    }

    /// `mh_steps` random-walk MH moves of every particle against prior × full history.
    fn move_particles(&mut self, chol: &[f64], rng: &mut Pcg64Mcg) {
        let n = self.weights.len();
        let dim = self.dim;
        let target = HistoryTarget {
            stats: &self.stats,
            cells: &self.cells,
            sensor: self.sensor,
            bounds: &self.bounds,
        };
        let steps = self.config.mh_steps;
        let accepted = match dim {
            6 => {
                let packed = target.packed::<6>();
                move_fixed::<6, _, _>(
                    &mut self.particles,
                    &mut self.log_target,
                    chol,
                    |t| target.log_density_fixed(t, &packed),
                    steps,
                    rng,
                )
            }
            _ => {
                let packed = target.packed::<20>();
                move_fixed::<20, _, _>(
                    &mut self.particles,
                    &mut self.log_target,
                    chol,
                    |t| target.log_density_fixed(t, &packed),
                    steps,
                    rng,
                )
            }
        };
        self.counters.proposed += (n * self.config.mh_steps) as u64;
        self.counters.accepted += accepted as u64;
    }

    /// The cached moments and ESS from `blocks` and the weights (the same bits as
    /// [`weighted_moments`] and [`super::ess`] of `particles` and `weights`).
    fn refresh_moments(&mut self) {
        let out = Moments {
            mean: &mut self.mean,
            cov: &mut self.cov,
        };
        self.ess = match self.dim {
            6 => lanes::run_on(
                self.isa,
                lanes::BlockMoments::<6> {
                    blocks: &self.blocks,
                    weights: &self.weights,
                    out,
                },
            ),
            _ => lanes::run_on(
                self.isa,
                lanes::BlockMoments::<20> {
                    blocks: &self.blocks,
                    weights: &self.weights,
                    out,
                },
            ),
        };
    }
}

/// Whether cached moments (`mean`, `cov`) are those recomputed from the particles up to
/// rounding: the same shapes, finite, every difference within `1e-9` of the scale of the
/// value (`|m| + σ` for a mean, `σᵢσⱼ + |c|` for a covariance, `σ` from the recomputed
/// diagonal).
fn moments_agree(mean: &[f64], cov: &[f64], want_mean: &[f64], want_cov: &[f64]) -> bool {
    let dim = want_mean.len();
    if mean.len() != dim || cov.len() != want_cov.len() {
        return false;
    }
    let sd: Vec<f64> = (0..dim)
        .map(|i| want_cov[i * dim + i].max(0.0).sqrt())
        .collect();
    let close =
        |a: f64, b: f64, scale: f64| a.is_finite() && (a - b).abs() <= 1e-9 * scale + 1e-300;
    (0..dim).all(|i| close(mean[i], want_mean[i], want_mean[i].abs() + sd[i]))
        && (0..dim * dim).all(|k| {
            let (i, j) = (k / dim, k % dim);
            close(cov[k], want_cov[k], sd[i] * sd[j] + want_cov[k].abs())
        })
}

/// The regularised particle filter's optimal bandwidth `(4/(N(d+2)))^{1/(d+4)}`.
pub fn bandwidth(n: usize, dim: usize) -> f64 {
    let d = dim as f64;
    (4.0 / (n as f64 * (d + 2.0))).powf(1.0 / (d + 4.0))
}

/// Lower Cholesky factor (row-major) of `h²·(Σ + εI)`, ε relative to the trace so that a
/// collapsed cloud still gets a (tiny) non-degenerate proposal.
pub fn proposal_cholesky(cov: &[f64], dim: usize, h: f64) -> Vec<f64> {
    let trace: f64 = (0..dim).map(|i| cov[i * dim + i]).sum();
    let eps = 1e-10 * (trace / dim as f64).max(1e-300) + 1e-300;
    let mut m = DMatrix::from_row_slice(dim, dim, cov);
    for i in 0..dim {
        m[(i, i)] += eps;
    }
    let l = match m.clone().cholesky() {
        Some(c) => c.l(),
        None => {
            // Not positive definite by rounding: fall back to the diagonal.
            let mut d = DMatrix::zeros(dim, dim);
            for i in 0..dim {
                d[(i, i)] = m[(i, i)].max(eps).sqrt();
            }
            d
        }
    };
    let mut out = vec![0.0; dim * dim];
    for i in 0..dim {
        for j in 0..=i {
            out[i * dim + j] = h * l[(i, j)];
        }
    }
    out
}

/// Copies per particle under systematic resampling with offset `u ∈ [0, 1)`: particle `i`
/// gets `⌊N·W_i + 1 − u⌋ − ⌊N·W_{i−1} + 1 − u⌋` copies (W the cumulative weights), so
/// every count is `⌊Nwᵢ⌋` or `⌈Nwᵢ⌉`, the total is N, and the expected count is `Nwᵢ`.
pub fn systematic_counts(weights: &[f64], u: f64) -> Vec<u32> {
    let mut counts = Vec::new();
    systematic_counts_into(weights, u, &mut counts);
    counts
}

/// [`systematic_counts`] into a reused buffer.
pub fn systematic_counts_into(weights: &[f64], u: f64, counts: &mut Vec<u32>) {
    let n = weights.len();
    counts.clear();
    counts.resize(n, 0);
    let step = 1.0 / n as f64;
    let mut next = u * step;
    let mut cum = 0.0;
    let mut taken = 0usize;
    for (i, &w) in weights.iter().enumerate() {
        cum += w;
        while taken < n && next < cum {
            counts[i] += 1;
            taken += 1;
            next += step;
        }
    }
    // Rounding can leave the last positions unassigned: give them to the last particle with
    // weight.
    if taken < n {
        let last = weights.iter().rposition(|w| *w > 0.0).unwrap_or(n - 1);
        counts[last] += (n - taken) as u32;
    }
}

/// One Metropolis–Hastings sweep over row-major `particles` with the symmetric random-walk
/// proposal `θ' = θ + L·z` (`chol` = L, row-major lower triangular): each particle moves to
/// its proposal with probability `min(1, exp(log_target(θ') − log_target(θ)))`.
/// `log_target` holds the current particles' log densities and is kept up to date.
/// Returns the number of accepted proposals. This is the generic kernel the filter uses;
/// it leaves any target density invariant (detailed balance of a symmetric proposal).
pub fn mh_sweep<F: Fn(&[f64]) -> f64, R: Rng>(
    particles: &mut [f64],
    log_target: &mut [f64],
    dim: usize,
    chol: &[f64],
    target: F,
    rng: &mut R,
) -> usize {
    // The filter's own (fixed-dimension) kernel for the dimensions it uses, so that tests of
    // this function test the filter's move.
    match dim {
        1 => return move_fixed::<1, _, _>(particles, log_target, chol, |t| target(t), 1, rng),
        6 => return move_fixed::<6, _, _>(particles, log_target, chol, |t| target(t), 1, rng),
        20 => return move_fixed::<20, _, _>(particles, log_target, chol, |t| target(t), 1, rng),
        _ => {}
    }
    let mut z = [0.0; crate::reward::MAX_TERMS];
    let mut prop = [0.0; crate::reward::MAX_TERMS];
    let (z, prop) = (&mut z[..dim], &mut prop[..dim]);
    let mut accepted = 0;
    for (theta, lt) in particles.chunks_exact_mut(dim).zip(log_target.iter_mut()) {
        for zi in z.iter_mut() {
            *zi = StandardNormal.sample(rng);
        }
        for i in 0..dim {
            let row = &chol[i * dim..i * dim + i + 1];
            prop[i] = theta[i] + dot(row, z);
        }
        let new = target(prop);
        let delta = new - *lt;
        // Accept with probability min(1, e^δ): −ln U ~ Exp(1), so accept iff δ > −E.
        let e: f64 = Exp1.sample(rng);
        if delta >= 0.0 || delta > -e {
            theta.copy_from_slice(prop);
            *lt = new;
            accepted += 1;
        }
    }
    accepted
}

/// `steps` MH sweeps with dimension `D` known at compile time (same kernel as
/// [`mh_sweep`]). `log_target` holds the current particles' densities (the filter keeps
/// them incrementally: each update adds the particle's log-likelihood). Returns the
/// accepted count.
fn move_fixed<const D: usize, F: Fn(&[f64; D]) -> f64, R: Rng>(
    particles: &mut [f64],
    log_target: &mut [f64],
    chol: &[f64],
    target: F,
    steps: usize,
    rng: &mut R,
) -> usize {
    let mut l = [[0.0; D]; D];
    for i in 0..D {
        l[i][..=i].copy_from_slice(&chol[i * D..i * D + i + 1]);
    }
    let mut accepted = 0;
    for _ in 0..steps {
        for (theta, lt) in particles.chunks_exact_mut(D).zip(log_target.iter_mut()) {
            let mut z = [0.0; D];
            for zi in z.iter_mut() {
                *zi = StandardNormal.sample(rng);
            }
            let mut prop = [0.0; D];
            for i in 0..D {
                let mut v = theta[i];
                for j in 0..=i {
                    v += l[i][j] * z[j];
                }
                prop[i] = v;
            }
            let new = target(&prop);
            let delta = new - *lt;
            let e: f64 = Exp1.sample(rng);
            if delta >= 0.0 || delta > -e {
                theta.copy_from_slice(&prop);
                *lt = new;
                accepted += 1;
            }
        }
    }
    accepted
}

/// The pre-scaled Gaussian part of the history and the prior box, for dimension `D`.
struct Packed<const D: usize> {
    a: [[f64; D]; D],
    b: [f64; D],
    k: f64,
    lo: [f64; D],
    hi: [f64; D],
}

/// Prior × history likelihood in θ, evaluated in a time independent of the history length.
struct HistoryTarget<'a> {
    stats: &'a SufficientStats,
    cells: &'a CellCounts,
    sensor: SensorModel,
    bounds: &'a [(f64, f64)],
}

impl HistoryTarget<'_> {
    /// The Gaussian part pre-scaled for dimension `D`: `−½(θᵀGθ − 2cᵀθ + s)/σ²` as
    /// `k + Σᵢ θᵢ (bᵢ + Σⱼ≥ᵢ Aᵢⱼ θⱼ)`, with the off-diagonal of A doubled, plus the bounds.
    fn packed<const D: usize>(&self) -> Packed<D> {
        let w = -0.5 / self.sensor.noise_variance;
        let mut p = Packed {
            a: [[0.0; D]; D],
            b: [0.0; D],
            k: w * self.stats.sum_sq,
            lo: [0.0; D],
            hi: [0.0; D],
        };
        for i in 0..D {
            p.a[i][i] = w * self.stats.gram[i * D + i];
            for j in i + 1..D {
                p.a[i][j] = 2.0 * w * self.stats.gram[i * D + j];
            }
            p.b[i] = -2.0 * w * self.stats.cross[i];
            (p.lo[i], p.hi[i]) = self.bounds[i];
        }
        p
    }

    #[inline]
    fn log_density_fixed<const D: usize>(&self, theta: &[f64; D], p: &Packed<D>) -> f64 {
        let mut out = false;
        for k in 0..D {
            out |= theta[k] < p.lo[k] || theta[k] > p.hi[k];
        }
        if out {
            return f64::NEG_INFINITY;
        }
        let mut l = p.k;
        for i in 0..D {
            let mut s = p.b[i];
            for j in i..D {
                s += p.a[i][j] * theta[j];
            }
            l += theta[i] * s;
        }
        if self.sensor.detection.can_miss() {
            l += self.detection_terms(theta);
        }
        l
    }

    fn detection_terms(&self, theta: &[f64]) -> f64 {
        let mut l = 0.0;
        for c in &self.cells.cells {
            let p = self.sensor.detection.probability(dot(&c.features, theta));
            if c.detections > 0 {
                l += f64::from(c.detections) * p.max(1e-300).ln();
            }
            if c.misses > 0 {
                l += f64::from(c.misses) * (1.0 - p).max(1e-300).ln();
            }
        }
        l
    }

    /// The reference (dimension known at run time) form of `log_density_fixed`.
    #[cfg(test)]
    fn log_density(&self, theta: &[f64]) -> f64 {
        if theta
            .iter()
            .zip(self.bounds)
            .any(|(t, (lo, hi))| *t < *lo || *t > *hi)
        {
            return f64::NEG_INFINITY;
        }
        let mut l =
            -0.5 * (self.stats.quadratic(theta) + self.stats.sum_sq) / self.sensor.noise_variance;
        if self.sensor.detection.can_miss() {
            l += self.detection_terms(theta);
        }
        l
    }
}

impl Belief for ParticleFilter {
    fn dim(&self) -> usize {
        self.dim
    }

    fn mean(&self) -> Vec<f64> {
        self.mean.clone()
    }

    fn covariance(&self) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.dim, self.dim, &self.cov)
    }

    fn ess(&self) -> f64 {
        self.ess
    }

    fn predictive(&self, features: &Features) -> Predictive {
        super::predictive_from_moments(features.as_slice(), &self.mean, &self.cov)
    }

    fn particles(&self) -> ParticleView<'_> {
        ParticleView {
            dim: self.dim,
            thetas: &self.particles,
            weights: &self.weights,
        }
    }

    fn covariance_trace(&self) -> f64 {
        (0..self.dim).map(|i| self.cov[i * self.dim + i]).sum()
    }
}

impl Estimator for ParticleFilter {
    /// Applies a measurement; an unusable one (non-finite) is logged and skipped.
    fn update(&mut self, measurement: &Measurement) {
        if let Err(e) = self.try_update(measurement) {
            tracing::warn!("particle filter: {e}");
        }
    }

    fn measurements(&self) -> u64 {
        self.measurements
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::domain::{Cell, Hemisphere};
    use crate::reward::RewardModel;
    use crate::sensor::{DetectionModel, SimulatedSensor};
    use nalgebra::Vector3;
    use proptest::prelude::*;
    use rand::Rng;

    const S1: [f64; 6] = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275];

    fn sensor(can_miss: bool) -> SensorModel {
        SensorModel {
            noise_variance: 0.5,
            detection: if can_miss {
                DetectionModel {
                    max_probability: 0.9,
                    midpoint: 0.2,
                    width: 0.1,
                }
            } else {
                DetectionModel::ALWAYS
            },
        }
    }

    fn filter(n: usize, seed: u64, can_miss: bool) -> ParticleFilter {
        let cfg = ParticleFilterConfig {
            particles: n,
            seed,
            ..ParticleFilterConfig::default()
        };
        ParticleFilter::new(&cfg, Basis::Reduced, &[(-3.0, 3.0); 6], sensor(can_miss)).unwrap()
    }

    fn measurements(count: usize, seed: u64, can_miss: bool) -> Vec<Measurement> {
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        let s = SimulatedSensor {
            truth: RewardModel::new(Basis::Reduced, S1.to_vec()).unwrap(),
            model: sensor(can_miss),
        };
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        (0..count)
            .map(|k| {
                let cell = Cell::from_index((k * 37 + 11) % 200).unwrap();
                s.measure(cell, h.relative_position(cell), &mut rng)
            })
            .collect()
    }

    #[test]
    fn config_is_validated_and_parsed_strictly() {
        assert!(matches!(
            ParticleFilterConfig {
                particles: 0,
                ..Default::default()
            }
            .validate(),
            Err(FilterError::Config {
                field: "particles",
                ..
            })
        ));
        assert!(
            ParticleFilterConfig {
                ess_threshold_fraction: 0.0,
                ..Default::default()
            }
            .validate()
            .is_err()
        );
        assert!(toml::from_str::<ParticleFilterConfig>("particles = 1\nbogus = 2").is_err());
        assert!(
            ParticleFilter::new(
                &ParticleFilterConfig::default(),
                Basis::Reduced,
                &[(0.0, 1.0); 5],
                sensor(false)
            )
            .is_err()
        );
    }

    #[test]
    fn bandwidth_matches_the_formula() {
        let h = bandwidth(10_000, 6);
        assert!((h - (4.0f64 / 80_000.0).powf(0.1)).abs() < 1e-15);
        assert!(bandwidth(100_000, 6) < h);
    }

    #[test]
    fn systematic_resampling_keeps_n_and_is_unbiased() {
        let raw = [0.05, 0.3, 0.0, 0.15, 0.2, 0.01, 0.29];
        let s: f64 = raw.iter().sum();
        let w: Vec<f64> = raw.iter().map(|x| x / s).collect();
        let n = w.len() as f64;
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let mut total = vec![0.0; w.len()];
        let trials = 20_000;
        for _ in 0..trials {
            let counts = systematic_counts(&w, rng.random());
            assert_eq!(counts.iter().sum::<u32>() as usize, w.len());
            for (i, &c) in counts.iter().enumerate() {
                let e = n * w[i];
                assert!(
                    f64::from(c) >= e.floor() - 1e-9 && f64::from(c) <= e.ceil() + 1e-9,
                    "{i}: {c} vs {e}"
                );
                total[i] += f64::from(c);
            }
        }
        for (i, t) in total.iter().enumerate() {
            let mean = t / trials as f64;
            assert!(
                (mean - n * w[i]).abs() < 0.02,
                "{i}: {mean} vs {}",
                n * w[i]
            );
        }
    }

    #[test]
    fn mh_leaves_a_1d_gaussian_invariant() {
        // Target N(1.5, 0.4²), particles drawn from it exactly; many sweeps must keep them so.
        let (mu, sd) = (1.5, 0.4);
        let target = |t: &[f64]| -0.5 * ((t[0] - mu) / sd).powi(2);
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let n = 20_000;
        let mut p: Vec<f64> = (0..n)
            .map(|_| {
                let z: f64 = StandardNormal.sample(&mut rng);
                mu + sd * z
            })
            .collect();
        let mut lt: Vec<f64> = p.iter().map(|t| target(std::slice::from_ref(t))).collect();
        let chol = [0.9];
        let mut accepted = 0;
        for _ in 0..20 {
            accepted += mh_sweep(&mut p, &mut lt, 1, &chol, target, &mut rng);
        }
        let rate = accepted as f64 / (20 * n) as f64;
        assert!(rate > 0.2 && rate < 0.95, "acceptance {rate}");
        let mean = p.iter().sum::<f64>() / n as f64;
        let var = p.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / n as f64;
        let frac_below = p.iter().filter(|t| **t < mu - sd).count() as f64 / n as f64;
        assert!((mean - mu).abs() < 0.02, "{mean}");
        assert!((var - sd * sd).abs() < 0.01, "{var}");
        assert!((frac_below - 0.1587).abs() < 0.01, "{frac_below}");
    }

    #[test]
    fn mh_leaves_a_correlated_6d_gaussian_invariant() {
        // The fixed-dimension kernel the filter uses (dim 6), on N(μ, Σ) with correlations.
        let mu = [0.5, -1.0, 2.0, 0.0, 0.3, -0.2];
        let mut sigma = DMatrix::<f64>::identity(6, 6);
        for i in 0..6 {
            sigma[(i, i)] = 0.2 + 0.1 * i as f64;
        }
        sigma[(0, 1)] = 0.15;
        sigma[(1, 0)] = 0.15;
        sigma[(2, 4)] = -0.2;
        sigma[(4, 2)] = -0.2;
        let l = sigma.clone().cholesky().unwrap().l();
        let prec = sigma.clone().try_inverse().unwrap();
        let target = |t: &[f64]| {
            let d = nalgebra::DVector::from_iterator(6, t.iter().zip(&mu).map(|(a, b)| a - b));
            -0.5 * (d.transpose() * &prec * &d)[(0, 0)]
        };
        let mut rng = Pcg64Mcg::seed_from_u64(21);
        let n = 10_000;
        let mut p = vec![0.0; n * 6];
        for theta in p.chunks_exact_mut(6) {
            let z = nalgebra::DVector::from_iterator(
                6,
                (0..6).map(|_| {
                    let v: f64 = StandardNormal.sample(&mut rng);
                    v
                }),
            );
            let x = &l * z;
            for k in 0..6 {
                theta[k] = mu[k] + x[k];
            }
        }
        let mut lt: Vec<f64> = p.chunks_exact(6).map(target).collect();
        let cov: Vec<f64> = sigma.transpose().iter().copied().collect();
        let chol = proposal_cholesky(&cov, 6, 0.8);
        let mut accepted = 0;
        for _ in 0..10 {
            accepted += mh_sweep(&mut p, &mut lt, 6, &chol, target, &mut rng);
        }
        assert!(
            accepted > 10 * n / 5,
            "acceptance {}",
            accepted as f64 / (10 * n) as f64
        );
        let w = vec![1.0 / n as f64; n];
        let (mut m, mut c) = (vec![0.0; 6], vec![0.0; 36]);
        weighted_moments(6, &p, &w, &mut m, &mut c);
        for i in 0..6 {
            assert!((m[i] - mu[i]).abs() < 0.03, "mean {i}: {}", m[i]);
            for j in 0..6 {
                let want = sigma[(i, j)];
                assert!(
                    (c[i * 6 + j] - want).abs() < 0.04,
                    "cov {i}{j}: {} vs {want}",
                    c[i * 6 + j]
                );
            }
        }
    }

    #[test]
    fn mh_converges_to_the_target_from_elsewhere() {
        let target = |t: &[f64]| -0.5 * (t[0] + 2.0).powi(2);
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let n = 5000;
        let mut p = vec![3.0; n];
        let mut lt: Vec<f64> = p.iter().map(|t| target(std::slice::from_ref(t))).collect();
        for _ in 0..200 {
            mh_sweep(&mut p, &mut lt, 1, &[1.5], target, &mut rng);
        }
        let mean = p.iter().sum::<f64>() / n as f64;
        let var = p.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            (mean + 2.0).abs() < 0.05 && (var - 1.0).abs() < 0.08,
            "{mean} {var}"
        );
    }

    #[test]
    fn quadratic_form_is_the_residual_sum_of_squares() {
        let ms = measurements(30, 2, false);
        let mut stats = SufficientStats::new(6);
        let theta = [0.3, -0.2, 0.1, 0.5, -1.0, 0.7];
        let mut rss = 0.0;
        for m in &ms {
            let phi = Basis::Reduced.features(&m.position);
            let y = m.outcome.confidence().unwrap();
            stats.add(phi.as_slice(), y);
            rss += (y - phi.dot(&theta)).powi(2);
        }
        let q = stats.quadratic(&theta) + stats.sum_sq;
        assert!((q - rss).abs() < 1e-9 * rss, "{q} vs {rss}");
    }

    #[test]
    fn fixed_dimension_target_matches_the_reference() {
        let mut f = filter(50, 1, true);
        for m in &measurements(40, 8, true) {
            f.update(m);
        }
        let target = HistoryTarget {
            stats: &f.stats,
            cells: &f.cells,
            sensor: f.sensor,
            bounds: &f.bounds,
        };
        let gram = target.packed::<6>();
        for theta in f.particle_values().chunks_exact(6) {
            let t: [f64; 6] = theta.try_into().unwrap();
            let (a, b) = (
                target.log_density(theta),
                target.log_density_fixed(&t, &gram),
            );
            assert!((a - b).abs() < 1e-9 * (1.0 + a.abs()), "{a} vs {b}");
        }
        assert_eq!(
            target.log_density(&[5.0; 6]),
            target.log_density_fixed(&[5.0; 6], &gram)
        );
        // The incrementally kept densities are the full-history densities.
        for (theta, lt) in f.particle_values().chunks_exact(6).zip(&f.log_target) {
            let a = target.log_density(theta);
            assert!(
                (a - lt).abs() < 1e-8 * (1.0 + a.abs()),
                "{a} vs cached {lt}"
            );
        }
    }

    #[test]
    fn filter_is_deterministic_and_restores_exactly() {
        let ms = measurements(12, 9, true);
        let mut a = filter(3000, 4, true);
        for m in &ms[..6] {
            a.update(m);
        }
        let state = a.state();
        // The state serialises (JSON here; bit-exact floats need a binary format or
        // serde_json's `float_roundtrip`), and restoring it resumes exactly.
        let text = serde_json::to_string(&state).unwrap();
        let parsed: FilterState = serde_json::from_str(&text).unwrap();
        assert_eq!(parsed.measurements, 6);
        assert!(ParticleFilter::restore(parsed).is_ok());
        let mut b = ParticleFilter::restore(state).unwrap();
        for m in &ms[6..] {
            a.update(m);
            b.update(m);
        }
        assert!(a.particle_values() == b.particle_values());
        assert!(a.weights() == b.weights());
        assert_eq!(a.measurements(), 12);
        assert!(a.counters().resamples > 0);
        let mut c = filter(3000, 4, true);
        for m in &ms {
            c.update(m);
        }
        assert!(a.particle_values() == c.particle_values());
    }

    #[test]
    fn bad_states_and_measurements_are_refused() {
        let f = filter(100, 1, false);
        let mut s = f.state();
        s.log_weights.pop();
        assert!(ParticleFilter::restore(s).is_err());
        let mut s = f.state();
        s.particles[3] = f64::NAN;
        assert!(ParticleFilter::restore(s).is_err());
        let mut s = f.state();
        s.log_weights[0] = 0.0;
        s.weights[0] = 1.0;
        assert!(ParticleFilter::restore(s).is_err());
        let mut g = f.clone();
        let m = Measurement {
            cell: Cell { row: 1, col: 1 },
            position: Vector3::new(1.0, 1.0, 1.0),
            outcome: Outcome::Detected {
                confidence: f64::NAN,
            },
        };
        assert!(g.try_update(&m).is_err());
        assert_eq!(g.measurements(), 0);
        assert_eq!(g.weights(), f.weights());
    }

    #[test]
    fn history_cost_is_bounded_by_the_cells() {
        let ms = measurements(500, 3, true);
        let mut f = filter(200, 2, true);
        for m in &ms {
            f.update(m);
        }
        assert!(f.cell_counts().cells.len() <= 200);
        let total: u32 = f
            .cell_counts()
            .cells
            .iter()
            .map(|c| c.detections + c.misses)
            .sum();
        assert_eq!(total, 500);
        assert_eq!(
            f.stats().detections,
            f.cell_counts()
                .cells
                .iter()
                .map(|c| u64::from(c.detections))
                .sum::<u64>()
        );
    }

    /// The sequential update the lane kernels replace: the same log-likelihood arithmetic,
    /// log weights normalised by a log-sum-exp shifted by the maximum, `f64::exp`, one
    /// particle after another.
    fn reference_update(f: &ParticleFilter, lw: &mut [f64], m: &Measurement) {
        let phi = f.basis.features(&m.position);
        let k = -0.5 / f.sensor.noise_variance;
        for (theta, l) in f.particle_values().chunks_exact(f.dim).zip(lw.iter_mut()) {
            let mut c = 0.0;
            for (p, t) in phi.as_slice().iter().zip(theta) {
                c += p * t;
            }
            *l += match m.outcome {
                Outcome::Detected { confidence } => {
                    let r = confidence - c;
                    let g = k * r * r;
                    if f.sensor.detection.can_miss() {
                        g + f.sensor.detection.probability(c).max(1e-300).ln()
                    } else {
                        g
                    }
                }
                Outcome::Missed => f.sensor.log_likelihood(Outcome::Missed, c),
            };
        }
        let max = lw.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        let sum: f64 = lw.iter().map(|l| (l - max).exp()).sum();
        let shift = max + sum.ln();
        lw.iter_mut().for_each(|l| *l -= shift);
    }

    #[test]
    fn update_matches_the_sequential_reference() {
        // No resampling: the weights and moments of every update, against the reference,
        // through detections, misses and an absurd detection (which takes the shifted
        // fallback: all weights e^lw underflow).
        for (can_miss, n) in [(false, 1003), (true, 1003), (false, 8), (true, 21)] {
            let cfg = ParticleFilterConfig {
                particles: n,
                ess_threshold_fraction: 1e-12,
                mh_steps: 1,
                seed: 5,
            };
            let mut f =
                ParticleFilter::new(&cfg, Basis::Reduced, &[(-3.0, 3.0); 6], sensor(can_miss))
                    .unwrap();
            let mut lw = f.log_weights().to_vec();
            let mut ms = measurements(12, 6, can_miss);
            ms[7].outcome = Outcome::Detected { confidence: 1e5 };
            for m in &ms {
                f.update(m);
                reference_update(&f, &mut lw, m);
                for (a, b) in f.log_weights().iter().zip(&lw) {
                    assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
                }
                for (a, b) in f.weights().iter().zip(&lw) {
                    // Below e^(−745 + 64) a weight may be 0 (`SUM_FITS_FROM`).
                    let zero_ok = *a == 0.0 && *b < -681.0;
                    let close = (a - b.exp()).abs() <= 1e-12 * b.exp() + 1e-300;
                    assert!(zero_ok || close, "{a} vs {}", b.exp());
                }
                let w: Vec<f64> = lw.iter().map(|l| l.exp()).collect();
                let (mut mean, mut cov) = (vec![0.0; 6], vec![0.0; 36]);
                super::super::moments_dyn(6, f.particle_values(), &w, &mut mean, &mut cov);
                for (a, b) in f.mean_slice().iter().zip(&mean) {
                    assert!((a - b).abs() < 1e-10, "mean {a} vs {b}");
                }
                for (a, b) in f.covariance_slice().iter().zip(&cov) {
                    assert!((a - b).abs() < 1e-10, "cov {a} vs {b}");
                }
                let ess = 1.0 / w.iter().map(|v| v * v).sum::<f64>();
                assert!((f.ess() - ess).abs() < 1e-9 * ess);
                // The cached ESS is the ESS of the published weights, bit for bit.
                assert_eq!(f.ess().to_bits(), super::super::ess(f.weights()).to_bits());
            }
            assert_eq!(f.counters().resamples, 0);
        }
    }

    #[test]
    fn seeded_filter_and_planner_are_bit_identical_run_to_run() {
        use crate::domain::Action;
        use crate::planner::{self, PlanContext};
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        let truth = SimulatedSensor {
            truth: RewardModel::new(Basis::Reduced, S1.to_vec()).unwrap(),
            model: sensor(false),
        };
        // Decisions (scores as bits), then particles, weights and mean as bits; with the
        // filter replaced, before step `restart`, by one restored from its state (a
        // restarted estimate stage).
        let run = |restart: Option<usize>| {
            let mut f = filter(3000, 9, false);
            let mut p = planner::build("dcee", None, 2).unwrap();
            let mut rng = Pcg64Mcg::seed_from_u64(4);
            let mut cell = Cell::new(4, 11).unwrap();
            let mut decisions = Vec::new();
            for k in 0..40 {
                let m = truth.measure(cell, h.relative_position(cell), &mut rng);
                if restart == Some(k) {
                    f = ParticleFilter::restore(f.state()).unwrap();
                }
                f.update(&m);
                let ctx = PlanContext {
                    hemisphere: &h,
                    basis: Basis::Reduced,
                    noise_variance: 0.5,
                    current: cell,
                };
                let d = p.plan(&f, &ctx);
                decisions.push(d.scores.map(f64::to_bits));
                cell = if d.action == Action::Stay {
                    cell.apply(Action::ALL[1 + k % 4])
                } else {
                    d.target
                };
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            (
                decisions,
                bits(f.particle_values()),
                bits(f.weights()),
                bits(f.mean_slice()),
                f.counters().resamples,
            )
        };
        let a = run(None);
        let b = run(None);
        assert!(a.4 > 0, "the runs resample");
        assert_eq!(a.0, b.0);
        assert_eq!((&a.1, &a.2, &a.3), (&b.1, &b.2, &b.3));
        // Restarted from its state before step 21 (and before step 0): the same decisions,
        // the same final filter.
        for restart in [21, 0] {
            let c = run(Some(restart));
            assert_eq!(a.0, c.0);
            assert_eq!((&a.1, &a.2, &a.3), (&c.1, &c.2, &c.3));
        }
    }

    /// Particles, weights, log weights, mean and covariance of a filter, as bits, after
    /// `ms` (with resamplings), its kernels compiled for `isa`.
    fn run_on_isa(isa: Isa, can_miss: bool, ms: &[Measurement]) -> (Vec<u64>, u64) {
        let mut f = filter(2003, 8, can_miss).with_isa(isa);
        for m in ms {
            f.update(m);
        }
        let bits = f
            .particle_values()
            .iter()
            .chain(f.weights())
            .chain(f.log_weights())
            .chain(f.mean_slice())
            .chain(f.covariance_slice())
            .map(|x| x.to_bits())
            .collect();
        (bits, f.counters().resamples)
    }

    #[test]
    fn every_instruction_set_gives_the_same_filter_bit_for_bit() {
        for can_miss in [false, true] {
            let ms = measurements(30, 12, can_miss);
            let (want, resamples) = run_on_isa(Isa::Baseline, can_miss, &ms);
            assert!(resamples > 0, "the run resamples");
            for isa in Isa::ALL {
                assert!(
                    run_on_isa(isa, can_miss, &ms).0 == want,
                    "{isa}, misses {can_miss}"
                );
            }
        }
    }

    #[test]
    fn a_filter_runs_on_the_instruction_set_it_is_given_where_the_cpu_has_it() {
        for isa in Isa::ALL {
            assert_eq!(filter(10, 1, false).with_isa(isa).isa(), isa.supported());
        }
        assert_eq!(filter(10, 1, false).isa(), Isa::best());
    }

    /// A filter after 9 updates, with misses, and its state.
    fn updated_state() -> (ParticleFilter, FilterState) {
        let mut f = filter(999, 3, true);
        for m in &measurements(9, 4, true) {
            f.update(m);
        }
        let state = f.state();
        (f, state)
    }

    #[test]
    fn a_restored_filter_keeps_the_cached_moments_bit_for_bit() {
        let (f, state) = updated_state();
        let g = ParticleFilter::restore(state).unwrap();
        assert!(g.mean_slice() == f.mean_slice() && g.covariance_slice() == f.covariance_slice());
    }

    #[test]
    fn a_state_without_cached_moments_restores_with_them_recomputed() {
        // As a state written before they were kept: equal up to rounding.
        let (f, mut old) = updated_state();
        old.mean.clear();
        old.covariance.clear();
        let g = ParticleFilter::restore(old).unwrap();
        for (a, b) in g.mean_slice().iter().zip(f.mean_slice()) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn cached_moments_that_do_not_belong_to_the_particles_are_refused() {
        let (_, state) = updated_state();
        let mut shifted = state.clone();
        shifted.mean[2] += 1e-3;
        let mut nan = state.clone();
        nan.covariance[7] = f64::NAN;
        let mut short = state;
        short.covariance.pop();
        for bad in [shifted, nan, short] {
            assert!(matches!(
                ParticleFilter::restore(bad),
                Err(FilterError::State(_))
            ));
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
        #[test]
        fn weights_stay_normalised_and_finite(
            seed in 0u64..1000,
            count in 1usize..25,
            can_miss in any::<bool>(),
            outlier in -1e6f64..1e6,
        ) {
            let mut f = filter(500, seed, can_miss);
            let mut ms = measurements(count, seed, can_miss);
            // An absurd measurement must not break the weights either.
            if let Outcome::Detected { .. } = ms[0].outcome {
                ms[0].outcome = Outcome::Detected { confidence: outlier };
            }
            for m in &ms {
                f.update(m);
                let w = f.weights();
                prop_assert_eq!(w.len(), 500);
                prop_assert!(w.iter().all(|x| x.is_finite() && *x >= 0.0));
                let s: f64 = w.iter().sum();
                prop_assert!((s - 1.0).abs() < 1e-9, "sum {}", s);
                prop_assert!(f.log_weights().iter().all(|l| !l.is_nan() && *l <= 1e-12));
                prop_assert!(f.ess() >= 1.0 - 1e-9 && f.ess() <= 500.0 + 1e-9);
                prop_assert!(f.particle_values().iter().all(|t| t.is_finite() && (-3.0..=3.0).contains(t)));
            }
        }
    }
}
