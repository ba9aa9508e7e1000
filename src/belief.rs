//! The belief over the hemisphere grid, as a person (the web view's heat map) or a ROS 2 viewer
//! (`/aod/belief`'s markers, [`crate::ros2`]) sees it: the predicted confidence at every
//! viewpoint and its spread, from a belief record alone. The model is linear in θ
//! (`C = φ(p)ᵀθ`), so each viewpoint's predicted confidence and its standard deviation are
//! `φᵀm` and `√(φᵀΣφ)` under the record's mean `m` and covariance `Σ`; the basis follows from
//! θ's dimension.

use aod_pipeline::msg::BeliefHeader;
use aod_stages::domain::{AZIMUTH_COLUMNS, ELEVATION_ROWS, Hemisphere};
use aod_stages::reward::Basis;
use serde::Serialize;

/// The belief over the hemisphere grid: row-major `ELEVATION_ROWS × AZIMUTH_COLUMNS`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BeliefMap {
    /// Rows (elevations 0°, 9°, …, 90°).
    pub rows: usize,
    /// Columns (azimuths 0°, 18°, …, 342°).
    pub cols: usize,
    /// Predicted confidence `φᵀm` at each viewpoint.
    pub mean: Vec<f64>,
    /// Its standard deviation `√(φᵀΣφ)` under the belief.
    pub std: Vec<f64>,
    /// The estimated best viewpoint `[row, col]`.
    pub best: [u8; 2],
    /// The predicted confidence there.
    pub best_confidence: f64,
    /// Effective sample size.
    pub ess: f64,
    /// Particles.
    pub particles: u32,
    /// Detections applied.
    pub detections_applied: u64,
}

impl BeliefMap {
    /// The map of belief `b` on a hemisphere of `radius` (`None` when θ's dimension names no
    /// basis or the radius is not a radius).
    pub fn of(b: &BeliefHeader, radius: f64) -> Option<Self> {
        let basis = [Basis::Full, Basis::Reduced]
            .into_iter()
            .find(|basis| basis.len() == b.dim as usize)?;
        let hemisphere = Hemisphere::new(radius, nalgebra::Vector3::zeros())?;
        let dim = basis.len();
        let mean = b.mean.get(..dim)?;
        let cov = b.covariance.get(..dim * dim)?;
        let mut m = Vec::with_capacity(ELEVATION_ROWS * AZIMUTH_COLUMNS);
        let mut s = Vec::with_capacity(ELEVATION_ROWS * AZIMUTH_COLUMNS);
        for cell in hemisphere.cells() {
            let phi = basis.features(&hemisphere.relative_position(cell));
            let p = aod_stages::filter::predictive_from_moments(phi.as_slice(), mean, cov);
            m.push(p.mean);
            s.push(p.variance.sqrt());
        }
        Some(BeliefMap {
            rows: ELEVATION_ROWS,
            cols: AZIMUTH_COLUMNS,
            mean: m,
            std: s,
            best: [b.best_row, b.best_col],
            best_confidence: b.best_confidence,
            ess: b.ess,
            particles: b.particles,
            detections_applied: b.detections_applied,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_stages::domain::Cell;

    #[test]
    fn the_heat_map_is_the_predictive_of_the_belief_record_at_every_viewpoint() {
        let mut b = BeliefHeader {
            dim: 6,
            ..Default::default()
        };
        for i in 0..6 {
            b.mean[i] = 0.1 * (i as f64 + 1.0);
            b.covariance[i * 6 + i] = 0.01;
        }
        let map = BeliefMap::of(&b, 0.5).unwrap();
        let h = Hemisphere::new(0.5, nalgebra::Vector3::zeros()).unwrap();
        let cell = Cell::new(3, 7).unwrap();
        let phi = Basis::Reduced.features(&h.relative_position(cell));
        let p = aod_stages::filter::predictive_from_moments(
            phi.as_slice(),
            &b.mean[..6],
            &b.covariance[..36],
        );
        assert_eq!(map.mean[cell.index()], p.mean);
        assert_eq!(map.std[cell.index()], p.variance.sqrt());
        assert_eq!(map.mean.len(), ELEVATION_ROWS * AZIMUTH_COLUMNS);
    }

    #[test]
    fn a_belief_of_a_dimension_no_basis_has_draws_no_map() {
        let b = BeliefHeader {
            dim: 7,
            ..Default::default()
        };
        assert_eq!(BeliefMap::of(&b, 0.5), None);
    }
}
