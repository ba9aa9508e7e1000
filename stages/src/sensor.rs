//! The sensor model: what a detector reports at a viewpoint, and a simulated one.
//!
//! `𝒞ₖ = C(pₖ, θ) + μₖ` on a detection (D = 1); on a missed detection (D = 0) the detector
//! reports nothing. A miss is an **event**, never a measured 0: estimators weigh it with the
//! probability of a miss, which may depend on the confidence at that viewpoint.

use crate::domain::Cell;
use crate::reward::RewardModel;
use nalgebra::Vector3;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// What the detector reported at one viewpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Outcome {
    /// The target was detected with this confidence score (noisy, may leave [0, 1]).
    Detected {
        /// The measured confidence `𝒞ₖ`.
        confidence: f64,
    },
    /// The target was not detected (D = 0).
    Missed,
}

impl Outcome {
    /// The measured confidence, or `None` on a miss.
    pub fn confidence(self) -> Option<f64> {
        match self {
            Outcome::Detected { confidence } => Some(confidence),
            Outcome::Missed => None,
        }
    }
}

/// One measurement: where it was taken and what was seen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// The grid cell the camera stood at.
    pub cell: Cell,
    /// The camera position relative to the object (what the basis takes).
    pub position: Vector3<f64>,
    /// What the detector reported.
    pub outcome: Outcome,
}

/// Probability of a detection as a function of the true confidence `c`:
/// `P(D = 1 | c) = max_probability · σ((c − midpoint) / width)` with σ the logistic function.
/// With `width = 0` it is a step at `midpoint`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectionModel {
    /// Detection probability where the object is plainly visible, in (0, 1].
    pub max_probability: f64,
    /// Confidence at which the detection probability is half of `max_probability`.
    pub midpoint: f64,
    /// Softness of the transition, in confidence units (≥ 0).
    pub width: f64,
}

impl DetectionModel {
    /// A sensor that never misses.
    pub const ALWAYS: DetectionModel = DetectionModel {
        max_probability: 1.0,
        midpoint: f64::NEG_INFINITY,
        width: 0.0,
    };

    /// `P(D = 1 | c)`.
    pub fn probability(&self, c: f64) -> f64 {
        if self.midpoint == f64::NEG_INFINITY {
            return self.max_probability;
        }
        let s = if self.width > 0.0 {
            1.0 / (1.0 + (-(c - self.midpoint) / self.width).exp())
        } else if c >= self.midpoint {
            1.0
        } else {
            0.0
        };
        self.max_probability * s
    }

    /// Whether this model can produce misses at all.
    pub fn can_miss(&self) -> bool {
        self.max_probability < 1.0 || self.midpoint != f64::NEG_INFINITY
    }
}

/// The noise and detection parameters of a sensor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorModel {
    /// Variance σ² of the zero-mean Gaussian measurement noise μ.
    pub noise_variance: f64,
    /// How likely a detection is.
    pub detection: DetectionModel,
}

impl SensorModel {
    /// Log-likelihood of an outcome given the true confidence `c` at that viewpoint, up to a
    /// constant that does not depend on `c`.
    pub fn log_likelihood(&self, outcome: Outcome, c: f64) -> f64 {
        match outcome {
            Outcome::Detected { confidence } => {
                let r = confidence - c;
                let gauss = -0.5 * r * r / self.noise_variance;
                if self.detection.can_miss() {
                    gauss + self.detection.probability(c).max(1e-300).ln()
                } else {
                    gauss
                }
            }
            Outcome::Missed => (1.0 - self.detection.probability(c)).max(1e-300).ln(),
        }
    }
}

/// A simulated detector for a known reward model: the paper's numerical sensor.
#[derive(Debug, Clone)]
pub struct SimulatedSensor {
    /// The true reward model.
    pub truth: RewardModel,
    /// Noise and misses.
    pub model: SensorModel,
}

impl SimulatedSensor {
    /// Measures at a position relative to the object, drawing noise and misses from `rng`.
    pub fn measure<R: Rng + ?Sized>(
        &self,
        cell: Cell,
        position: Vector3<f64>,
        rng: &mut R,
    ) -> Measurement {
        let c = self.truth.confidence(&position);
        let p = self.model.detection.probability(c);
        let detected = !self.model.detection.can_miss() || rng.random::<f64>() < p;
        let outcome = if detected {
            let noise: f64 = StandardNormal.sample(rng);
            Outcome::Detected {
                confidence: c + noise * self.model.noise_variance.sqrt(),
            }
        } else {
            Outcome::Missed
        };
        Measurement {
            cell,
            position,
            outcome,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::reward::Basis;
    use rand::SeedableRng;

    #[test]
    fn the_always_model_never_misses() {
        assert_eq!(DetectionModel::ALWAYS.probability(-10.0), 1.0);
        assert!(!DetectionModel::ALWAYS.can_miss());
    }

    #[test]
    fn a_zero_width_model_is_a_step_at_its_midpoint() {
        let step = DetectionModel {
            max_probability: 1.0,
            midpoint: 0.3,
            width: 0.0,
        };
        assert_eq!(step.probability(0.2), 0.0);
        assert_eq!(step.probability(0.4), 1.0);
    }

    #[test]
    fn a_soft_model_detects_with_half_its_probability_at_its_midpoint() {
        let soft = DetectionModel {
            max_probability: 0.9,
            midpoint: 0.3,
            width: 0.1,
        };
        assert!((soft.probability(0.3) - 0.45).abs() < 1e-12);
    }

    /// 4000 draws of a sensor with noise variance 0.5 where the true confidence is 0.4.
    fn draws(seed: u64) -> Vec<f64> {
        let truth = RewardModel::new(Basis::Reduced, vec![0.0, 0.0, 0.0, 0.1, 0.0, 0.0]).unwrap();
        let model = SensorModel {
            noise_variance: 0.5,
            detection: DetectionModel::ALWAYS,
        };
        let s = SimulatedSensor { truth, model };
        let cell = Cell { row: 5, col: 0 };
        let p = Vector3::new(0.0, 0.0, 2.0);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        (0..4000)
            .map(|_| s.measure(cell, p, &mut rng).outcome.confidence().unwrap())
            .collect()
    }

    #[test]
    fn the_simulated_sensor_draws_the_same_for_the_same_seed() {
        assert_eq!(draws(7), draws(7));
    }

    #[test]
    fn the_simulated_sensor_measures_the_truth_with_its_noise_variance() {
        let a = draws(7);
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let var = a.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (a.len() - 1) as f64;
        assert!((mean - 0.4).abs() < 0.05, "{mean}");
        assert!((var - 0.5).abs() < 0.05, "{var}");
    }

    fn soft_misses() -> SensorModel {
        SensorModel {
            noise_variance: 0.5,
            detection: DetectionModel {
                max_probability: 0.95,
                midpoint: 0.3,
                width: 0.05,
            },
        }
    }

    #[test]
    fn a_miss_is_more_likely_where_the_confidence_is_low() {
        let model = soft_misses();
        assert!(
            model.log_likelihood(Outcome::Missed, 0.0) > model.log_likelihood(Outcome::Missed, 0.9)
        );
    }

    #[test]
    fn a_miss_is_not_a_measurement_of_zero() {
        let model = soft_misses();
        assert_ne!(
            model.log_likelihood(Outcome::Missed, 0.5),
            model.log_likelihood(Outcome::Detected { confidence: 0.0 }, 0.5)
        );
    }
}
