//! DCEE (the paper's eq. 8): maximise `J(u) = E[Ĉ²_{k+1|k}]`, the expected squared predicted
//! confidence under the hypothetical posterior after one more measurement at `p' = pₖ + u`.
//!
//! Three readings, all implemented:
//! - [`DceeVariant::Expected`] (default): the expectation over the hypothetical measurement is
//!   taken exactly. By the tower property `E_y[E[C²|y]] = E[C²] = C̄² + P`, the current
//!   predictive mean and variance at `p'`. With the particle filter's cached moments this is
//!   `O(d²)` per action, independent of N.
//! - [`DceeVariant::Nominal`]: one hypothetical detection at the predicted mean `y = C̄`;
//!   particles reweighted by its likelihood (noise density × detection probability), then
//!   `J = C̄'² + P' = E'[C²]`.
//! - [`DceeVariant::Sampled`]: M hypothetical measurements (M = 40 as in the authors' MATLAB
//!   code) drawn from the predictive (a particle by weight, a detection with probability
//!   `P_D(c)`, noise `σz`), each reweighting the particles; `J` is the average of `E'[C²]`.
//!   The same M draws (stratified uniforms, normals) serve all five actions (common random
//!   numbers), seeded.
//!
//! Reweighting is done on a weighted histogram of the predictions `cⁱ` (width σ/8, at most
//! 1024 bins) that keeps per bin `Σw`, `Σwc`, `Σwc²`: the reweighted `E'[C²]` is then exact
//! except that the likelihood is evaluated at each bin's mean (an error far below the noise
//! σ), and costs O(bins) exponentials instead of O(N) per hypothetical measurement. Bins more
//! than 10σ from a hypothetical detection are skipped (their likelihood is below e⁻⁵⁰).

use super::hist::MomentHistogram;
use super::{PlanContext, Planner, candidates, choose, predict_all};
use crate::filter::Belief;
use crate::planner::Decision;
use crate::sensor::{DetectionModel, SensorModel};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

/// M for the sampled variant, as in the authors' code.
pub const DEFAULT_SAMPLES: usize = 40;
const MAX_BINS: usize = 1024;
const CUT_SIGMAS: f64 = 10.0;

/// Which reading of eq. 8.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DceeVariant {
    /// `C̄² + P` (exact expectation).
    Expected,
    /// A hypothetical detection at the predicted mean.
    Nominal,
    /// The average over sampled hypothetical measurements.
    Sampled {
        /// How many (M).
        samples: usize,
    },
}

/// The DCEE planner.
#[derive(Debug, Clone)]
pub struct Dcee {
    variant: DceeVariant,
    detection: DetectionModel,
    rng: Pcg64Mcg,
    predictions: Vec<f64>,
    hist: MomentHistogram,
    draws: Vec<(f64, f64, f64)>,
}

impl Dcee {
    /// A DCEE planner; `seed` drives the sampled variant.
    pub fn new(variant: DceeVariant, seed: u64) -> Self {
        Dcee {
            variant,
            detection: DetectionModel::ALWAYS,
            rng: Pcg64Mcg::seed_from_u64(seed),
            predictions: Vec::new(),
            hist: MomentHistogram::default(),
            draws: Vec::new(),
        }
    }

    /// The variant.
    pub fn variant(&self) -> DceeVariant {
        self.variant
    }

    /// `E'[C²]` after reweighting the histogram by the likelihood of a detection `y`, or of a
    /// miss when `y` is `None`.
    fn reweighted_second_moment(&self, y: Option<f64>, sigma: f64) -> f64 {
        let h = &self.hist;
        let can_miss = self.detection.can_miss();
        let (mut num, mut den) = (0.0, 0.0);
        match y {
            Some(y) => {
                let k = -0.5 / (sigma * sigma);
                for &b in h.near(y, CUT_SIGMAS * sigma) {
                    let r = y - h.mean[b];
                    let mut l = (k * r * r).exp();
                    if can_miss {
                        l *= self.detection.probability(h.mean[b]);
                    }
                    num += l * h.s2[b];
                    den += l * h.w[b];
                }
            }
            None => {
                for &b in &h.occupied {
                    let l = 1.0 - self.detection.probability(h.mean[b]);
                    num += l * h.s2[b];
                    den += l * h.w[b];
                }
            }
        }
        if den > 0.0 {
            num / den
        } else {
            // The hypothetical outcome is impossible under the belief: no update.
            let total: f64 = h.w.iter().sum();
            h.s2.iter().sum::<f64>() / total.max(f64::MIN_POSITIVE)
        }
    }

    /// A bin drawn by weight with the uniform `u` (inverse CDF over the occupied bins).
    fn bin_at(&self, u: f64) -> usize {
        let h = &self.hist;
        let mut acc = 0.0;
        for &b in &h.occupied {
            acc += h.w[b];
            if u < acc {
                return b;
            }
        }
        h.occupied.last().copied().unwrap_or(0)
    }
}

impl Planner for Dcee {
    fn name(&self) -> &'static str {
        match self.variant {
            DceeVariant::Expected => "dcee",
            DceeVariant::Nominal => "dcee-nominal",
            DceeVariant::Sampled { .. } => "dcee-sampled",
        }
    }

    fn set_sensor(&mut self, sensor: &SensorModel) {
        self.detection = sensor.detection;
    }

    fn plan(&mut self, belief: &dyn Belief, ctx: &PlanContext<'_>) -> Decision {
        let cands = candidates(ctx);
        let mut scores = [0.0; 5];
        if self.variant == DceeVariant::Expected {
            for (s, (_, _, f)) in scores.iter_mut().zip(&cands) {
                let p = belief.predictive(f);
                *s = p.mean * p.mean + p.variance;
            }
            return choose(ctx, scores);
        }
        let sigma = ctx.noise_variance.sqrt();
        let view = belief.particles();
        let n = view.len();
        let features = cands.map(|(_, _, f)| f);
        let mut predictions = std::mem::take(&mut self.predictions);
        predict_all(&view, &features, &mut predictions);
        self.draws.clear();
        if let DceeVariant::Sampled { samples } = self.variant {
            let m = samples.max(1);
            let shift: f64 = self.rng.random();
            for i in 0..m {
                let z: f64 = StandardNormal.sample(&mut self.rng);
                let v: f64 = self.rng.random();
                self.draws.push(((i as f64 + shift) / m as f64, z, v));
            }
        }
        for (j, s) in scores.iter_mut().enumerate() {
            self.hist.fill(
                &predictions[j * n..(j + 1) * n],
                view.weights,
                sigma / 8.0,
                MAX_BINS,
            );
            *s = if self.draws.is_empty() {
                // Nominal: one detection at the predicted mean.
                let total: f64 = self.hist.w.iter().sum();
                let mean = self.hist.s1.iter().sum::<f64>() / total;
                self.reweighted_second_moment(Some(mean), sigma)
            } else {
                let mut acc = 0.0;
                for &(u, z, v) in &self.draws {
                    let c = self.hist.mean[self.bin_at(u)];
                    let detected = !self.detection.can_miss() || v < self.detection.probability(c);
                    acc += self.reweighted_second_moment(detected.then_some(c + sigma * z), sigma);
                }
                acc / self.draws.len() as f64
            };
        }
        self.predictions = predictions;
        choose(ctx, scores)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::domain::{Cell, Hemisphere};
    use crate::filter::ParticleView;
    use crate::reward::Basis;
    use nalgebra::Vector3;

    /// A 1-D-like belief: θ = (0, 0, 0, t, 0, 0) with t Gaussian, so C at any cell is `t·z²`.
    fn gaussian_cloud(n: usize, mean: f64, sd: f64) -> (Vec<f64>, Vec<f64>) {
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        let mut thetas = vec![0.0; n * 6];
        for i in 0..n {
            let z: f64 = StandardNormal.sample(&mut rng);
            thetas[i * 6 + 3] = mean + sd * z;
        }
        (thetas, vec![1.0 / n as f64; n])
    }

    #[test]
    fn variants_match_their_gaussian_closed_forms() {
        let h = Hemisphere::new(1.0, Vector3::zeros()).unwrap();
        // At the pole (z = 1), C = t exactly: predictive N(0.3, 0.2²).
        let ctx = PlanContext {
            hemisphere: &h,
            basis: Basis::Reduced,
            noise_variance: 0.5,
            current: Cell { row: 10, col: 0 },
        };
        let (thetas, weights) = gaussian_cloud(100_000, 0.3, 0.2);
        let view = ParticleView::new(6, &thetas, &weights).unwrap();
        let (m, p) = (0.3f64, 0.04f64);
        let s2 = 0.5;
        let stay = 0;
        let e = Dcee::new(DceeVariant::Expected, 1).plan(&view, &ctx).scores[stay];
        assert!((e - (m * m + p)).abs() < 3e-3, "{e}");
        // Nominal: a detection at the mean leaves the mean, shrinks P to Pσ²/(P+σ²).
        let nominal = Dcee::new(DceeVariant::Nominal, 1).plan(&view, &ctx).scores[stay];
        let want = m * m + p * s2 / (p + s2);
        assert!((nominal - want).abs() < 3e-3, "{nominal} vs {want}");
        // Sampled: a Monte-Carlo estimate of the expected form.
        let mut sampled = Dcee::new(DceeVariant::Sampled { samples: 400 }, 5);
        let s = sampled.plan(&view, &ctx).scores[stay];
        assert!((s - (m * m + p)).abs() < 0.01, "{s}");
    }
}
