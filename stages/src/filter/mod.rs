//! Bayesian estimators of θ behind one interface.
//!
//! - [`particle::ParticleFilter`]: weighted particles, log-domain weights, missed-detection
//!   likelihood, ESS-triggered systematic resampling and a Metropolis–Hastings move whose cost
//!   does not grow with the measurement history.
//! - [`gaussian::GaussianEngine`]: the exact posterior (Bayesian linear regression) for the
//!   no-miss Gaussian case, the ground truth the particle filter is tested against.
//!
//! Both are [`Belief`]s, which is all a planner needs; a belief received over shared memory
//! (particles + weights) is a [`ParticleView`] and is a `Belief` too:
//!
//! ```
//! use aod_stages::filter::{Belief, ParticleView};
//! // Two particles in 2-D, row-major, with normalised weights.
//! let thetas = [0.0, 1.0, 2.0, 3.0];
//! let weights = [0.5, 0.5];
//! let view = ParticleView::new(2, &thetas, &weights).unwrap();
//! assert_eq!(view.mean(), vec![1.0, 2.0]);
//! assert_eq!(view.ess(), 2.0);
//! ```

// Small fixed-size matrix kernels read best with index loops.
#![allow(clippy::needless_range_loop)]

/// `impl Belief` for a belief that keeps its moments (the particle filter, the exact engine,
/// a summarised view): `mean` (`dim`) and `cov` (row-major `dim × dim`) are slices it holds,
/// from which the mean, covariance, predictive and trace are read one way for all three;
/// `dim`, `ess` and `particles` are expressions of `$s` (the belief).
macro_rules! belief_of_moments {
    ($ty:ty, |$s:ident| dim: $dim:expr, mean: $mean:expr, cov: $cov:expr, ess: $ess:expr,
     particles: $particles:expr $(,)?) => {
        impl $crate::filter::Belief for $ty {
            fn dim(&self) -> usize {
                let $s = self;
                $dim
            }
            fn mean(&self) -> Vec<f64> {
                let $s = self;
                $mean.to_vec()
            }
            fn covariance(&self) -> ::nalgebra::DMatrix<f64> {
                let $s = self;
                ::nalgebra::DMatrix::from_row_slice($dim, $dim, $cov)
            }
            fn ess(&self) -> f64 {
                let $s = self;
                $ess
            }
            fn predictive(
                &self,
                features: &$crate::reward::Features,
            ) -> $crate::filter::Predictive {
                let $s = self;
                $crate::filter::predictive_from_moments(features.as_slice(), $mean, $cov)
            }
            fn particles(&self) -> $crate::filter::ParticleView<'_> {
                let $s = self;
                $particles
            }
            fn covariance_trace(&self) -> f64 {
                let $s = self;
                let (dim, cov): (usize, &[f64]) = ($dim, $cov);
                (0..dim).map(|i| cov[i * dim + i]).sum()
            }
        }
    };
}

pub mod gaussian;
pub(crate) mod lanes;
pub mod particle;

pub use lanes::Isa;

use crate::reward::Features;
use crate::sensor::Measurement;
use nalgebra::DMatrix;

/// Predictive distribution of the noiseless confidence `C(p', θ)` at a viewpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Predictive {
    /// `E[C]` under the belief.
    pub mean: f64,
    /// `Var[C]` under the belief (excludes measurement noise).
    pub variance: f64,
}

/// Why a particle set (received or restored) is not acceptable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BeliefError {
    /// `dim` is zero.
    #[error("dimension must be at least 1")]
    ZeroDimension,
    /// There are no particles.
    #[error("the particle set is empty")]
    Empty,
    /// `thetas.len()` is not `weights.len() · dim`.
    #[error("{thetas} particle values do not make {weights} particles of dimension {dim}")]
    Shape {
        /// Length of the particle array.
        thetas: usize,
        /// Number of weights.
        weights: usize,
        /// Dimension of θ.
        dim: usize,
    },
    /// A particle value or weight is NaN or infinite, or a weight is negative.
    #[error("{what}[{index}] = {value} is not acceptable")]
    BadValue {
        /// `thetas` or `weights`.
        what: &'static str,
        /// The index of the offending value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The weights do not sum to 1 (within 1e-6).
    #[error("weights sum to {0}, not 1")]
    NotNormalised(f64),
}

/// A weighted particle set, borrowed: `thetas` is row-major, `dim` values per particle, and
/// `weights` are normalised (sum 1).
#[derive(Debug, Clone, Copy)]
pub struct ParticleView<'a> {
    /// Dimension of θ.
    pub dim: usize,
    /// `n · dim` values, particle after particle.
    pub thetas: &'a [f64],
    /// `n` normalised weights.
    pub weights: &'a [f64],
}

impl<'a> ParticleView<'a> {
    /// A view over received data, validated: shapes agree, values finite, weights
    /// non-negative and summing to 1 within 1e-6. Use this on anything from outside the
    /// process (shared memory); it costs one pass.
    pub fn new(dim: usize, thetas: &'a [f64], weights: &'a [f64]) -> Result<Self, BeliefError> {
        if dim == 0 {
            return Err(BeliefError::ZeroDimension);
        }
        if weights.is_empty() {
            return Err(BeliefError::Empty);
        }
        if weights.len().checked_mul(dim) != Some(thetas.len()) {
            return Err(BeliefError::Shape {
                thetas: thetas.len(),
                weights: weights.len(),
                dim,
            });
        }
        if let Some(index) = thetas.iter().position(|v| !v.is_finite()) {
            return Err(BeliefError::BadValue {
                what: "thetas",
                index,
                value: thetas[index],
            });
        }
        if let Some(index) = weights.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(BeliefError::BadValue {
                what: "weights",
                index,
                value: weights[index],
            });
        }
        let sum: f64 = weights.iter().sum();
        if (sum - 1.0).abs() > 1e-6 {
            return Err(BeliefError::NotNormalised(sum));
        }
        Ok(ParticleView {
            dim,
            thetas,
            weights,
        })
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.weights.len()
    }

    /// Whether there are no particles.
    pub fn is_empty(&self) -> bool {
        self.weights.is_empty()
    }

    /// Particle `i` (`dim` values).
    pub fn particle(&self, i: usize) -> &'a [f64] {
        &self.thetas[i * self.dim..(i + 1) * self.dim]
    }

    /// [`Belief::predictive`] for the basis dimensions 6 and 20 (`D = dim`): the lane
    /// kernel, two passes of 8 partial sums each.
    fn row_predictive<const D: usize>(&self, phi: &[f64]) -> Predictive {
        let mut f = [0.0; D];
        for (a, b) in f.iter_mut().zip(phi) {
            *a = *b;
        }
        let (mean, variance) = lanes::run_on(
            Isa::best(),
            lanes::RowPredictive::<D> {
                rows: self.thetas,
                weights: self.weights,
                phi: f,
            },
        );
        Predictive { mean, variance }
    }

    /// Weighted mean and covariance (row-major `dim × dim`) into caller buffers; one pass,
    /// no allocation.
    pub fn moments_into(&self, mean: &mut [f64], cov: &mut [f64]) {
        weighted_moments(self.dim, self.thetas, self.weights, mean, cov);
    }

    /// The view with its moments computed once (one O(N·d²) pass), so that
    /// [`Belief::predictive`] is O(d²) instead of O(N·d): what a plan process should hand to
    /// the moment-based planners (`dcee`, `mpc`, `ucb`) for a received belief.
    ///
    /// ```
    /// use aod_stages::filter::{Belief, ParticleView};
    /// let thetas = [0.0, 1.0, 2.0, 3.0];
    /// let weights = [0.25, 0.75];
    /// let view = ParticleView::new(2, &thetas, &weights).unwrap();
    /// let summary = view.summarise();
    /// assert_eq!(summary.mean(), view.mean());
    /// assert_eq!(summary.particles().len(), 2);
    /// ```
    pub fn summarise(&self) -> SummarisedView<'a> {
        let mut mean = vec![0.0; self.dim];
        let mut cov = vec![0.0; self.dim * self.dim];
        self.moments_into(&mut mean, &mut cov);
        SummarisedView {
            view: *self,
            mean,
            cov,
            ess: ess(self.weights),
        }
    }
}

/// A [`ParticleView`] with its moments cached ([`ParticleView::summarise`]).
#[derive(Debug, Clone)]
pub struct SummarisedView<'a> {
    view: ParticleView<'a>,
    mean: Vec<f64>,
    cov: Vec<f64>,
    ess: f64,
}

belief_of_moments!(SummarisedView<'_>, |s| dim: s.view.dim, mean: &s.mean, cov: &s.cov,
    ess: s.ess, particles: s.view);

/// Weighted mean (`dim`) and covariance (row-major `dim × dim`) of row-major particles.
/// One pass, shifted by the first particle with positive weight (`cov = S − (m−k)(m−k)ᵀ`
/// with `k` inside the cloud, so large means do not cancel the spread). For the basis
/// dimensions 6 and 20 the sums run in 8 partial sums (particle `p` in sum `p mod 8`,
/// combined in a fixed order), vectorised, with the same bits on every CPU; the particle
/// filter recomputes its moments this way after resampling.
pub fn weighted_moments(
    dim: usize,
    thetas: &[f64],
    weights: &[f64],
    mean: &mut [f64],
    cov: &mut [f64],
) {
    match dim {
        6 => row_moments::<6>(thetas, weights, mean, cov),
        20 => row_moments::<20>(thetas, weights, mean, cov),
        _ => moments_dyn(dim, thetas, weights, mean, cov),
    }
}

fn row_moments<const D: usize>(thetas: &[f64], weights: &[f64], mean: &mut [f64], cov: &mut [f64]) {
    lanes::run_on(
        Isa::best(),
        lanes::RowMoments::<D> {
            rows: thetas,
            weights,
            out: lanes::Moments {
                mean: &mut mean[..D],
                cov: &mut cov[..D * D],
            },
        },
    );
}

fn moments_dyn(dim: usize, thetas: &[f64], weights: &[f64], mean: &mut [f64], cov: &mut [f64]) {
    mean.fill(0.0);
    cov.fill(0.0);
    for (theta, &w) in thetas.chunks_exact(dim).zip(weights) {
        for (m, t) in mean.iter_mut().zip(theta) {
            *m += w * t;
        }
    }
    let mut d = vec![0.0; dim];
    for (theta, &w) in thetas.chunks_exact(dim).zip(weights) {
        if w == 0.0 {
            continue;
        }
        for ((di, t), m) in d.iter_mut().zip(theta).zip(mean.iter()) {
            *di = t - m;
        }
        for i in 0..dim {
            let wdi = w * d[i];
            let row = &mut cov[i * dim..i * dim + i + 1];
            for (c, dj) in row.iter_mut().zip(d.iter()) {
                *c += wdi * dj;
            }
        }
    }
    for i in 0..dim {
        for j in 0..i {
            cov[j * dim + i] = cov[i * dim + j];
        }
    }
}

/// `φᵀm` and `φᵀΣφ` from a mean and a row-major covariance.
pub fn predictive_from_moments(features: &[f64], mean: &[f64], cov: &[f64]) -> Predictive {
    let dim = mean.len();
    let m: f64 = features.iter().zip(mean).map(|(f, t)| f * t).sum();
    let mut v = 0.0;
    for i in 0..dim {
        let row = &cov[i * dim..(i + 1) * dim];
        let s: f64 = row.iter().zip(features).map(|(c, f)| c * f).sum();
        v += features[i] * s;
    }
    Predictive {
        mean: m,
        variance: v.max(0.0),
    }
}

/// Effective sample size `1/Σw²` of normalised weights (`Σw²` in 8 partial sums, as
/// [`weighted_moments`]: the same bits as the particle filter's ESS of the same weights).
pub fn ess(weights: &[f64]) -> f64 {
    let s = lanes::run_on(Isa::best(), lanes::SumSquares { weights });
    if s > 0.0 { 1.0 / s } else { 0.0 }
}

/// What a planner may ask of a belief over θ.
pub trait Belief {
    /// Dimension of θ.
    fn dim(&self) -> usize;
    /// Posterior mean of θ.
    fn mean(&self) -> Vec<f64>;
    /// Posterior covariance of θ (`dim × dim`).
    fn covariance(&self) -> DMatrix<f64>;
    /// Effective sample size `1/Σw²` (for exact engines: the number of samples they expose).
    fn ess(&self) -> f64;
    /// Predictive mean and variance of `C = φᵀθ` for features `φ`.
    fn predictive(&self, features: &Features) -> Predictive;
    /// A weighted sample of the belief (the particles themselves for a particle filter).
    fn particles(&self) -> ParticleView<'_>;
    /// Trace of the posterior covariance: the paper's estimation variance `P_k`.
    fn covariance_trace(&self) -> f64 {
        self.covariance().trace()
    }
}

impl Belief for ParticleView<'_> {
    fn dim(&self) -> usize {
        self.dim
    }

    fn mean(&self) -> Vec<f64> {
        let mut mean = vec![0.0; self.dim];
        for (theta, &w) in self.thetas.chunks_exact(self.dim).zip(self.weights) {
            for (m, t) in mean.iter_mut().zip(theta) {
                *m += w * t;
            }
        }
        mean
    }

    fn covariance(&self) -> DMatrix<f64> {
        let mut mean = vec![0.0; self.dim];
        let mut cov = vec![0.0; self.dim * self.dim];
        self.moments_into(&mut mean, &mut cov);
        DMatrix::from_row_slice(self.dim, self.dim, &cov)
    }

    fn ess(&self) -> f64 {
        ess(self.weights)
    }

    fn predictive(&self, features: &Features) -> Predictive {
        let phi = features.as_slice();
        match self.dim {
            6 => return self.row_predictive::<6>(phi),
            20 => return self.row_predictive::<20>(phi),
            _ => {}
        }
        let mut mean = 0.0;
        for (theta, &w) in self.thetas.chunks_exact(self.dim).zip(self.weights) {
            mean += w * dot(phi, theta);
        }
        let mut var = 0.0;
        for (theta, &w) in self.thetas.chunks_exact(self.dim).zip(self.weights) {
            let d = dot(phi, theta) - mean;
            var += w * d * d;
        }
        Predictive {
            mean,
            variance: var,
        }
    }

    fn particles(&self) -> ParticleView<'_> {
        *self
    }
}

/// `aᵀb` over the shorter of the two.
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// An estimator: a belief that measurements update.
pub trait Estimator: Belief + Send {
    /// Applies one measurement (a detection or a miss).
    fn update(&mut self, measurement: &Measurement);
    /// How many measurements have been applied.
    fn measurements(&self) -> u64;
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::reward::{Basis, Features};
    use nalgebra::Vector3;

    #[test]
    fn a_view_of_zero_dimensions_is_refused() {
        assert_eq!(
            ParticleView::new(0, &[], &[1.0]).unwrap_err(),
            BeliefError::ZeroDimension
        );
    }

    #[test]
    fn a_view_of_no_particles_is_refused() {
        assert_eq!(
            ParticleView::new(2, &[], &[]).unwrap_err(),
            BeliefError::Empty
        );
    }

    #[test]
    fn a_view_whose_values_and_weights_disagree_in_count_is_refused() {
        assert!(matches!(
            ParticleView::new(2, &[1.0, 2.0, 3.0], &[0.5, 0.5]),
            Err(BeliefError::Shape { .. })
        ));
    }

    #[test]
    fn a_view_of_a_non_finite_value_is_refused() {
        assert!(matches!(
            ParticleView::new(1, &[1.0, f64::NAN], &[0.5, 0.5]),
            Err(BeliefError::BadValue { what: "thetas", .. })
        ));
    }

    #[test]
    fn a_view_of_a_negative_weight_is_refused() {
        assert!(matches!(
            ParticleView::new(1, &[1.0, 2.0], &[1.5, -0.5]),
            Err(BeliefError::BadValue {
                what: "weights",
                ..
            })
        ));
    }

    #[test]
    fn a_view_whose_weights_do_not_sum_to_1_is_refused() {
        assert!(matches!(
            ParticleView::new(1, &[1.0, 2.0], &[0.5, 0.6]),
            Err(BeliefError::NotNormalised(_))
        ));
    }

    /// 50 six-dimensional particles (so that real features apply) of unequal weights.
    fn particles() -> (Vec<f64>, Vec<f64>) {
        let n = 50;
        let thetas: Vec<f64> = (0..n * 6)
            .map(|i| ((i * 37 % 101) as f64) / 50.0 - 1.0)
            .collect();
        let raw: Vec<f64> = (0..n).map(|i| 1.0 + (i % 7) as f64).collect();
        let s: f64 = raw.iter().sum();
        (thetas, raw.iter().map(|w| w / s).collect())
    }

    fn features() -> Features {
        Basis::Reduced.features(&Vector3::new(1.0, -2.0, 0.5))
    }

    fn assert_same_predictive(a: Predictive, b: Predictive) {
        assert!((a.mean - b.mean).abs() < 1e-12, "{a:?} {b:?}");
        assert!(
            (a.variance - b.variance).abs() < 1e-10 * (1.0 + a.variance),
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn the_predictive_from_the_moments_is_the_particles_predictive() {
        let (thetas, weights) = particles();
        let view = ParticleView::new(6, &thetas, &weights).unwrap();
        let cov = view.covariance();
        let flat: Vec<f64> = (0..36).map(|k| cov[(k / 6, k % 6)]).collect();
        let f = features();
        let via = predictive_from_moments(f.as_slice(), &view.mean(), &flat);
        assert_same_predictive(view.predictive(&f), via);
    }

    #[test]
    fn the_covariance_trace_is_the_trace_of_the_covariance() {
        let (thetas, weights) = particles();
        let view = ParticleView::new(6, &thetas, &weights).unwrap();
        let trace = view.covariance().trace();
        assert!((view.covariance_trace() - trace).abs() < 1e-12);
        assert!((view.summarise().covariance_trace() - trace).abs() < 1e-12);
    }

    #[test]
    fn a_summary_predicts_as_its_particles_do() {
        let (thetas, weights) = particles();
        let view = ParticleView::new(6, &thetas, &weights).unwrap();
        let f = features();
        assert_same_predictive(view.predictive(&f), view.summarise().predictive(&f));
    }

    #[test]
    fn a_summary_keeps_the_effective_sample_size_of_its_view() {
        let (thetas, weights) = particles();
        let view = ParticleView::new(6, &thetas, &weights).unwrap();
        assert_eq!(view.summarise().ess(), view.ess());
    }

    #[test]
    fn the_effective_sample_size_of_unequal_weights_is_between_1_and_their_count() {
        let (thetas, weights) = particles();
        let ess = ParticleView::new(6, &thetas, &weights).unwrap().ess();
        assert!(ess > 1.0 && ess <= 50.0, "{ess}");
    }
}
