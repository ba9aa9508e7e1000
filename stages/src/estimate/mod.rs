//! Bayesian estimators of θ behind one interface.
//!
//! - [`particle::ParticleFilter`]: weighted particles, log-domain weights, missed-detection
//!   likelihood, ESS-triggered systematic resampling and a Metropolis–Hastings move whose cost
//!   does not grow with the measurement history.
//! - [`gaussian::GaussianEngine`]: the exact posterior (Bayesian linear regression) for the
//!   no-miss Gaussian case, the ground truth the particle filter is tested against.
//!
//! Both are [`Belief`]s, which is all a planner needs; a belief received over shared memory
//! (particles + weights) is a [`ParticleView`] and is a `Belief` too.

pub mod gaussian;
pub mod particle;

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
}

/// An estimator: a belief that measurements update.
pub trait Estimator: Belief + Send {
    /// Applies one measurement (a detection or a miss).
    fn update(&mut self, measurement: &Measurement);
    /// How many measurements have been applied.
    fn measurements(&self) -> u64;
}
