//! The exact Gaussian engine: Bayesian linear regression on `𝒞 = φᵀθ + μ`, `μ ~ N(0, σ²)`.
//!
//! Prior: a Gaussian moment-matched to the uniform prior bounds, component by component:
//! mean `(lo + hi)/2`, variance `(hi − lo)²/12`, independent. (The uniform box's first two
//! moments exactly; the tails differ, which only matters while the data are weak.)
//! Posterior after detections `(φₖ, 𝒞ₖ)`: precision `Λ = Σ₀⁻¹ + Σφφᵀ/σ²`,
//! mean `m = Λ⁻¹(Σ₀⁻¹m₀ + Σφ𝒞/σ²)`, covariance `Λ⁻¹`. Exact for Gaussian noise and no misses;
//! a missed detection has no Gaussian form, so the engine skips it and counts it
//! ([`GaussianEngine::skipped_misses`]).
//!
//! For planners that need samples the engine keeps `samples` fixed standard-normal draws
//! `zⱼ` and exposes `m + L zⱼ` (`LLᵀ = Λ⁻¹`) with equal weights.
//!
//! ```
//! use aod_stages::filter::gaussian::GaussianEngine;
//! use aod_stages::filter::{Belief, Estimator};
//! use aod_stages::reward::Basis;
//! let engine = GaussianEngine::new(Basis::Reduced, &[(-3.0, 3.0); 6], 0.5, 100, 1).unwrap();
//! assert!((engine.covariance()[(0, 0)] - 3.0).abs() < 1e-12); // 6²/12
//! assert_eq!(engine.measurements(), 0);
//! ```

use super::{Estimator, ParticleView};
use crate::reward::Basis;
use crate::sensor::{Measurement, Outcome};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

/// Why the engine could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GaussianError {
    /// The bounds do not match the basis or are not finite `lo < hi`.
    #[error("prior bounds: {0}")]
    Bounds(String),
    /// The noise variance is not positive and finite.
    #[error("noise variance must be positive and finite, got {0}")]
    Noise(f64),
}

/// The exact posterior. See the module docs.
#[derive(Debug, Clone)]
pub struct GaussianEngine {
    basis: Basis,
    dim: usize,
    noise_variance: f64,
    prior_precision: DMatrix<f64>,
    prior_shift: DVector<f64>,
    precision: DMatrix<f64>,
    shift: DVector<f64>,
    mean: Vec<f64>,
    cov: Vec<f64>,
    z: Vec<f64>,
    samples: Vec<f64>,
    weights: Vec<f64>,
    measurements: u64,
    skipped: u64,
}

impl GaussianEngine {
    /// An engine with the Gaussian prior moment-matched to `bounds`, noise variance σ², and
    /// `samples` exposed draws (≥ 1) from a fixed seed.
    pub fn new(
        basis: Basis,
        bounds: &[(f64, f64)],
        noise_variance: f64,
        samples: usize,
        seed: u64,
    ) -> Result<Self, GaussianError> {
        let dim = basis.len();
        if bounds.len() != dim {
            return Err(GaussianError::Bounds(format!(
                "{} bounds for a {dim}-term basis",
                bounds.len()
            )));
        }
        if bounds
            .iter()
            .any(|(lo, hi)| !(lo.is_finite() && hi.is_finite() && lo < hi))
        {
            return Err(GaussianError::Bounds("need finite lo < hi".into()));
        }
        if !(noise_variance.is_finite() && noise_variance > 0.0) {
            return Err(GaussianError::Noise(noise_variance));
        }
        let mut prior_precision = DMatrix::zeros(dim, dim);
        let mut prior_shift = DVector::zeros(dim);
        for (i, (lo, hi)) in bounds.iter().enumerate() {
            let var = (hi - lo).powi(2) / 12.0;
            prior_precision[(i, i)] = 1.0 / var;
            prior_shift[i] = 0.5 * (lo + hi) / var;
        }
        let samples = samples.max(1);
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let z = (0..samples * dim)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        let mut engine = GaussianEngine {
            basis,
            dim,
            noise_variance,
            precision: prior_precision.clone(),
            shift: prior_shift.clone(),
            prior_precision,
            prior_shift,
            mean: vec![0.0; dim],
            cov: vec![0.0; dim * dim],
            z,
            samples: vec![0.0; samples * dim],
            weights: vec![1.0 / samples as f64; samples],
            measurements: 0,
            skipped: 0,
        };
        engine.solve();
        Ok(engine)
    }

    /// Misses skipped so far (the engine has no Gaussian form for them).
    pub fn skipped_misses(&self) -> u64 {
        self.skipped
    }

    /// Resets to the prior.
    pub fn reset(&mut self) {
        self.precision = self.prior_precision.clone();
        self.shift = self.prior_shift.clone();
        self.measurements = 0;
        self.skipped = 0;
        self.solve();
    }

    fn solve(&mut self) {
        let dim = self.dim;
        // The precision is the prior's (positive definite) plus a Gram matrix: always PD.
        let Some(chol) = self.precision.clone().cholesky() else {
            tracing::warn!("gaussian engine: precision not positive definite");
            return;
        };
        let mean = chol.solve(&self.shift);
        let cov = chol.inverse();
        for i in 0..dim {
            self.mean[i] = mean[i];
            for j in 0..dim {
                self.cov[i * dim + j] = 0.5 * (cov[(i, j)] + cov[(j, i)]);
            }
        }
        let l = DMatrix::from_row_slice(dim, dim, &self.cov)
            .cholesky()
            .map(|c| c.l())
            .unwrap_or_else(|| DMatrix::zeros(dim, dim));
        for (s, z) in self
            .samples
            .chunks_exact_mut(dim)
            .zip(self.z.chunks_exact(dim))
        {
            for i in 0..dim {
                let mut v = self.mean[i];
                for j in 0..=i {
                    v += l[(i, j)] * z[j];
                }
                s[i] = v;
            }
        }
    }
}

// Its ESS is the number of samples it exposes.
belief_of_moments!(GaussianEngine, |s| dim: s.dim, mean: &s.mean, cov: &s.cov,
    ess: s.weights.len() as f64,
    particles: ParticleView { dim: s.dim, thetas: &s.samples, weights: &s.weights });

impl Estimator for GaussianEngine {
    fn update(&mut self, m: &Measurement) {
        let Outcome::Detected { confidence } = m.outcome else {
            self.skipped += 1;
            self.measurements += 1;
            return;
        };
        if !confidence.is_finite() || !m.position.iter().all(|v| v.is_finite()) {
            tracing::warn!("gaussian engine: non-finite measurement skipped");
            return;
        }
        let phi = self.basis.features(&m.position);
        let phi = phi.as_slice();
        let k = 1.0 / self.noise_variance;
        for i in 0..self.dim {
            for j in 0..self.dim {
                self.precision[(i, j)] += k * phi[i] * phi[j];
            }
            self.shift[i] += k * phi[i] * confidence;
        }
        self.measurements += 1;
        self.solve();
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
    use crate::filter::Belief;
    use crate::filter::particle::{ParticleFilter, ParticleFilterConfig};
    use crate::reward::RewardModel;
    use crate::sensor::{DetectionModel, SensorModel, SimulatedSensor};
    use nalgebra::Vector3;

    /// A measurement of 0.8 at the pole of a unit hemisphere, where of the features only
    /// z² = 1 is non-zero.
    fn at_the_pole() -> Measurement {
        let cell = Cell { row: 10, col: 0 };
        let h = Hemisphere::new(1.0, Vector3::zeros()).unwrap();
        Measurement {
            cell,
            position: h.relative_position(cell),
            outcome: Outcome::Detected { confidence: 0.8 },
        }
    }

    /// An engine of prior variance 3 per term and noise variance 0.5, after `m`.
    fn updated(m: &Measurement) -> GaussianEngine {
        let mut e = GaussianEngine::new(Basis::Reduced, &[(-3.0, 3.0); 6], 0.5, 10, 0).unwrap();
        e.update(m);
        e
    }

    #[test]
    fn one_dimensional_update_matches_the_textbook() {
        // With one measurement the posterior variance along φ is (1/P + φ²/σ²)⁻¹, per term.
        let e = updated(&at_the_pole());
        let post_var = 1.0 / (1.0 / 3.0 + 1.0 / 0.5);
        let cov = e.covariance();
        assert!((cov[(3, 3)] - post_var).abs() < 1e-9, "{}", cov[(3, 3)]);
        assert!((e.mean()[3] - post_var * 0.8 / 0.5).abs() < 1e-9);
    }

    #[test]
    fn a_term_the_measurement_does_not_see_keeps_its_prior() {
        let cov = updated(&at_the_pole()).covariance();
        assert!((cov[(1, 1)] - 3.0).abs() < 1e-9, "{}", cov[(1, 1)]);
    }

    #[test]
    fn a_miss_is_skipped_and_counted() {
        let missed = Measurement {
            outcome: Outcome::Missed,
            ..at_the_pole()
        };
        let e = updated(&missed);
        assert_eq!(e.skipped_misses(), 1);
        assert!(
            (e.covariance()[(3, 3)] - 3.0).abs() < 1e-9,
            "the prior stays"
        );
    }

    #[test]
    fn particle_filter_agrees_with_the_exact_posterior_when_well_identified() {
        // Low noise and many distinct viewpoints: the likelihood dominates either prior, so
        // the uniform-prior particle filter and the Gaussian engine must agree.
        let truth = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275];
        let sensor = SensorModel {
            noise_variance: 0.02,
            detection: DetectionModel::ALWAYS,
        };
        let sim = SimulatedSensor {
            truth: RewardModel::new(Basis::Reduced, truth.to_vec()).unwrap(),
            model: sensor,
        };
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        let bounds = [(-1.0, 1.0); 6];
        let cfg = ParticleFilterConfig {
            particles: 20_000,
            mh_steps: 3,
            seed: 7,
            ..ParticleFilterConfig::default()
        };
        let mut pf = ParticleFilter::new(&cfg, Basis::Reduced, &bounds, sensor).unwrap();
        let mut ge = GaussianEngine::new(Basis::Reduced, &bounds, 0.02, 10, 0).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        for k in 0..60 {
            let cell = Cell::from_index((k * 53 + 7) % 200).unwrap();
            let m = sim.measure(cell, h.relative_position(cell), &mut rng);
            pf.update(&m);
            ge.update(&m);
        }
        let (mp, mg) = (pf.mean(), ge.mean());
        let (cp, cg) = (pf.covariance(), ge.covariance());
        for i in 0..6 {
            let sd = cg[(i, i)].sqrt();
            assert!(
                (mp[i] - mg[i]).abs() < 0.25 * sd,
                "component {i}: pf {} vs exact {} (sd {sd})",
                mp[i],
                mg[i]
            );
            let ratio = cp[(i, i)] / cg[(i, i)];
            assert!(ratio > 0.6 && ratio < 1.6, "variance ratio {i}: {ratio}");
        }
    }
}
