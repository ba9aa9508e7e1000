//! The entropy planner (the paper's eq. 10): maximise the entropy of the predicted
//! measurement distribution at `p'`.
//!
//! The predicted measurement is a detection with density
//! `f(y) = Σᵢ wᵢ P_D(cⁱ) N(y; cⁱ, σ²)` or a miss with mass `m = Σᵢ wᵢ (1 − P_D(cⁱ))`.
//! Its entropy (counting measure on the miss, Lebesgue on the score) is
//! `H = −m ln m − ∫ f ln f dy`.
//!
//! Estimator, O(N + B·K) per action instead of O(N²): the `cⁱ` are deposited with linear
//! (cloud-in-cell) weights on a regular grid of width Δ = σ/3 (wider when the spread needs
//! more than 1024 bins); each bin's detection mass is its weight times `P_D` at the bin; the
//! grid is convolved with the Gaussian kernel sampled at Δ over ±5σ (normalised to keep the
//! mass), which gives `f` on the grid; the integral is the rectangle rule. The sampled
//! Gaussian's Riemann sum is exact to e^(−2π²σ²/Δ²) ≈ e⁻¹⁷⁸; the linear deposit widens the
//! predictive by about Δ²/6 = σ²/54, the same for every action, so the ranking of actions is
//! kept. When the predictions spread over hundreds of σ the coarser grid still resolves the
//! spread, which then dominates the entropy.

use super::hist::{deposit_linear, layout, range};
use super::{Decision, PlanContext, Planner, candidates, choose, predict_all};
use crate::filter::Belief;
use crate::sensor::{DetectionModel, SensorModel};

const MAX_BINS: usize = 1024;

/// The entropy planner.
#[derive(Debug, Clone)]
pub struct Entropy {
    detection: DetectionModel,
    predictions: Vec<f64>,
    grid: Vec<f64>,
    kernel: Vec<f64>,
    density: Vec<f64>,
}

impl Default for Entropy {
    fn default() -> Self {
        Entropy {
            detection: DetectionModel::ALWAYS,
            predictions: Vec::new(),
            grid: Vec::new(),
            kernel: Vec::new(),
            density: Vec::new(),
        }
    }
}

impl Entropy {
    /// The entropy of the predicted measurement for predictions `c` with weights `w`.
    pub fn measurement_entropy(&mut self, c: &[f64], w: &[f64], sigma: f64) -> f64 {
        let (lo, hi) = range(c, w);
        let (width, bins) = layout(lo, hi, sigma / 3.0, MAX_BINS);
        self.grid.resize(bins, 0.0);
        deposit_linear(c, w, lo, width, &mut self.grid);
        let mut miss = 0.0;
        if self.detection.can_miss() {
            for (b, g) in self.grid.iter_mut().enumerate() {
                let p = self.detection.probability(lo + b as f64 * width);
                miss += *g * (1.0 - p);
                *g *= p;
            }
        }
        let half = (5.0 * sigma / width).ceil() as usize;
        self.kernel.clear();
        let k2 = -0.5 * (width / sigma).powi(2);
        for k in 0..=2 * half {
            let d = k as f64 - half as f64;
            self.kernel.push((k2 * d * d).exp());
        }
        let ksum: f64 = self.kernel.iter().sum();
        let norm = 1.0 / (ksum * width);
        let out = bins + 2 * half;
        self.density.clear();
        self.density.resize(out, 0.0);
        for (b, g) in self.grid.iter().enumerate() {
            if *g == 0.0 {
                continue;
            }
            let gw = g * norm;
            for (d, k) in self.density[b..b + 2 * half + 1]
                .iter_mut()
                .zip(&self.kernel)
            {
                *d += gw * k;
            }
        }
        let mut h = 0.0;
        for f in &self.density {
            if *f > 0.0 {
                h -= f * f.ln();
            }
        }
        h *= width;
        if miss > 0.0 {
            h -= miss * miss.ln();
        }
        h
    }
}

impl Planner for Entropy {
    fn name(&self) -> &'static str {
        "entropy"
    }

    fn set_sensor(&mut self, sensor: &SensorModel) {
        self.detection = sensor.detection;
    }

    fn plan(&mut self, belief: &dyn Belief, ctx: &PlanContext<'_>) -> Decision {
        let sigma = ctx.noise_variance.sqrt();
        let view = belief.particles();
        let n = view.len();
        let features = candidates(ctx).map(|(_, _, f)| f);
        let mut predictions = std::mem::take(&mut self.predictions);
        predict_all(&view, &features, &mut predictions);
        let mut scores = [0.0; 5];
        for (j, s) in scores.iter_mut().enumerate() {
            *s = self.measurement_entropy(&predictions[j * n..(j + 1) * n], view.weights, sigma);
        }
        self.predictions = predictions;
        choose(ctx, scores)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn entropy_of_a_gaussian_predictive_is_exact() {
        // c ~ N(0.2, s²) plus noise σ²: the measurement is N(0.2, s² + σ²), entropy
        // ½ ln(2πe(s² + σ²)).
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
        let n = 50_000;
        let s = 0.6;
        let c: Vec<f64> = (0..n)
            .map(|_| {
                let z: f64 = StandardNormal.sample(&mut rng);
                0.2 + s * z
            })
            .collect();
        let w = vec![1.0 / n as f64; n];
        let sigma: f64 = 0.5f64.sqrt();
        let mut e = Entropy::default();
        let h = e.measurement_entropy(&c, &w, sigma);
        let want = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * (s * s + 0.5)).ln();
        // The linear deposit widens the predictive by about Δ²/6 = σ²/54: +0.005 here.
        assert!((h - want).abs() < 1e-2, "{h} vs {want}");
        // A point mass: just the noise entropy.
        let h0 = e.measurement_entropy(&[1.0; 10], &[0.1; 10], sigma);
        let want0 = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * 0.5).ln();
        assert!((h0 - want0).abs() < 1e-4, "{h0} vs {want0}");
    }

    #[test]
    fn misses_add_their_mass() {
        // Every particle at c = 0 with P_D = 0.5: a fair coin between a miss and N(0, σ²).
        let mut e = Entropy {
            detection: DetectionModel {
                max_probability: 0.5,
                midpoint: f64::MIN,
                width: 0.0,
            },
            ..Entropy::default()
        };
        let sigma: f64 = 0.5f64.sqrt();
        let h = e.measurement_entropy(&[0.0; 4], &[0.25; 4], sigma);
        let gauss = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * 0.5).ln();
        // H = −½ln½ − ∫ ½φ ln(½φ) = ln 2 + ½ H(φ).
        let want = 2f64.ln() + 0.5 * gauss;
        assert!((h - want).abs() < 1e-4, "{h} vs {want}");
    }
}
