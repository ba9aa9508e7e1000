//! The reward (confidence) model `C(p, θ) = φ(p)ᵀθ`, its gradient, its stationary point and
//! the best grid viewpoint.
//!
//! `p` is always taken relative to the object (the hemisphere's centre).

use crate::domain::{Cell, Hemisphere};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Largest number of basis terms (the full cubic basis).
pub const MAX_TERMS: usize = 20;

/// Which regressor `φ(p)` the model uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Basis {
    /// The paper's full cubic basis, 20 terms:
    /// `[1, x³, y³, z³, xyz, x²y, x²z, y²z, y²x, z²x, z²y, x², y², z², xy, yz, xz, x, y, z]`.
    Full,
    /// The paper's reduced basis, 6 terms: `[z²y, x², y², z², yz, xz]`.
    Reduced,
}

/// A basis evaluated at one point: up to [`MAX_TERMS`] values, `len` of them used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Features {
    len: usize,
    values: [f64; MAX_TERMS],
}

impl Features {
    /// The used values, one per basis term.
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }

    /// `φᵀθ`; `theta` must have as many terms as the basis.
    pub fn dot(&self, theta: &[f64]) -> f64 {
        self.as_slice().iter().zip(theta).map(|(f, t)| f * t).sum()
    }
}

impl Basis {
    /// Number of terms (= dimension of θ).
    pub fn len(self) -> usize {
        match self {
            Basis::Full => 20,
            Basis::Reduced => 6,
        }
    }

    /// Never true: every basis has terms. Present for API symmetry with `len`.
    pub fn is_empty(self) -> bool {
        false
    }

    /// Human-readable names of the terms, in order.
    pub fn term_names(self) -> &'static [&'static str] {
        match self {
            Basis::Full => &[
                "1", "x^3", "y^3", "z^3", "xyz", "x^2y", "x^2z", "y^2z", "y^2x", "z^2x", "z^2y",
                "x^2", "y^2", "z^2", "xy", "yz", "xz", "x", "y", "z",
            ],
            Basis::Reduced => &["z^2y", "x^2", "y^2", "z^2", "yz", "xz"],
        }
    }

    /// `φ(p)` for a position relative to the object.
    pub fn features(self, p: &Vector3<f64>) -> Features {
        let (x, y, z) = (p.x, p.y, p.z);
        let mut values = [0.0; MAX_TERMS];
        let used: &[f64] = match self {
            Basis::Full => &[
                1.0,
                x * x * x,
                y * y * y,
                z * z * z,
                x * y * z,
                x * x * y,
                x * x * z,
                y * y * z,
                y * y * x,
                z * z * x,
                z * z * y,
                x * x,
                y * y,
                z * z,
                x * y,
                y * z,
                x * z,
                x,
                y,
                z,
            ],
            Basis::Reduced => &[z * z * y, x * x, y * y, z * z, y * z, x * z],
        };
        values[..used.len()].copy_from_slice(used);
        Features {
            len: used.len(),
            values,
        }
    }

    /// Partial derivatives of every term with respect to x, y and z, as three feature rows.
    fn feature_gradients(self, p: &Vector3<f64>) -> [Features; 3] {
        let (x, y, z) = (p.x, p.y, p.z);
        let mk = |v: &[f64]| {
            let mut values = [0.0; MAX_TERMS];
            values[..v.len()].copy_from_slice(v);
            Features {
                len: v.len(),
                values,
            }
        };
        match self {
            Basis::Full => [
                mk(&[
                    0.0,
                    3.0 * x * x,
                    0.0,
                    0.0,
                    y * z,
                    2.0 * x * y,
                    2.0 * x * z,
                    0.0,
                    y * y,
                    z * z,
                    0.0,
                    2.0 * x,
                    0.0,
                    0.0,
                    y,
                    0.0,
                    z,
                    1.0,
                    0.0,
                    0.0,
                ]),
                mk(&[
                    0.0,
                    0.0,
                    3.0 * y * y,
                    0.0,
                    x * z,
                    x * x,
                    0.0,
                    2.0 * y * z,
                    2.0 * x * y,
                    0.0,
                    z * z,
                    0.0,
                    2.0 * y,
                    0.0,
                    x,
                    z,
                    0.0,
                    0.0,
                    1.0,
                    0.0,
                ]),
                mk(&[
                    0.0,
                    0.0,
                    0.0,
                    3.0 * z * z,
                    x * y,
                    0.0,
                    x * x,
                    y * y,
                    0.0,
                    2.0 * x * z,
                    2.0 * y * z,
                    0.0,
                    0.0,
                    2.0 * z,
                    0.0,
                    y,
                    x,
                    0.0,
                    0.0,
                    1.0,
                ]),
            ],
            Basis::Reduced => [
                mk(&[0.0, 2.0 * x, 0.0, 0.0, 0.0, z]),
                mk(&[z * z, 0.0, 2.0 * y, 0.0, z, 0.0]),
                mk(&[2.0 * y * z, 0.0, 0.0, 2.0 * z, y, x]),
            ],
        }
    }
}

/// A reward model: a basis and its parameters θ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardModel {
    /// The regressor.
    pub basis: Basis,
    /// The parameters, `basis.len()` of them.
    pub theta: Vec<f64>,
}

impl RewardModel {
    /// A model; `None` when θ has the wrong length or a non-finite entry.
    pub fn new(basis: Basis, theta: Vec<f64>) -> Option<Self> {
        (theta.len() == basis.len() && theta.iter().all(|t| t.is_finite()))
            .then_some(RewardModel { basis, theta })
    }

    /// `C(p, θ)` at a position relative to the object.
    pub fn confidence(&self, p: &Vector3<f64>) -> f64 {
        self.basis.features(p).dot(&self.theta)
    }

    /// `∇ₚC(p, θ)`.
    pub fn gradient(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let [gx, gy, gz] = self.basis.feature_gradients(p);
        Vector3::new(
            gx.dot(&self.theta),
            gy.dot(&self.theta),
            gz.dot(&self.theta),
        )
    }

    /// Hessian of C by central differences of the analytic gradient (C is a cubic, so the
    /// difference is exact up to rounding).
    fn hessian(&self, p: &Vector3<f64>) -> Matrix3<f64> {
        let h = 1e-4 * (1.0 + p.norm());
        let mut m = Matrix3::zeros();
        for i in 0..3 {
            let mut d = Vector3::zeros();
            d[i] = h;
            let col = (self.gradient(&(p + d)) - self.gradient(&(p - d))) / (2.0 * h);
            m.set_column(i, &col);
        }
        (m + m.transpose()) * 0.5
    }

    /// Stationary points `∇C = 0` found by Newton's method from a spread of starting points
    /// around the hemisphere of the given radius, best (highest C) first. The origin, which is
    /// a trivial stationary point of the reduced basis, is left out.
    pub fn stationary_points(&self, radius: f64) -> Vec<Vector3<f64>> {
        let mut roots: Vec<Vector3<f64>> = Vec::new();
        let scale = radius.max(1e-9);
        let starts = [0.25, 0.5, 1.0, 1.5, 2.0];
        for k in 0..60 {
            // A Fibonacci sphere of directions, at several radii.
            let t = (k as f64 + 0.5) / 60.0;
            let z = 1.0 - 2.0 * t;
            let r = (1.0 - z * z).sqrt();
            let phi = k as f64 * 2.399_963_229_728_653;
            let dir = Vector3::new(r * phi.cos(), r * phi.sin(), z);
            for s in starts {
                if let Some(root) = self.newton(dir * (s * scale), scale)
                    && root.norm() > 1e-6 * scale
                    && !roots.iter().any(|r| (r - root).norm() < 1e-6 * scale)
                {
                    roots.push(root);
                }
            }
        }
        roots.sort_by(|a, b| self.confidence(b).total_cmp(&self.confidence(a)));
        roots
    }

    fn newton(&self, mut p: Vector3<f64>, scale: f64) -> Option<Vector3<f64>> {
        for _ in 0..100 {
            let g = self.gradient(&p);
            if g.norm() < 1e-13 * (1.0 + self.theta.iter().map(|t| t.abs()).sum::<f64>()) {
                return Some(p);
            }
            let step = self.hessian(&p).lu().solve(&g)?;
            p -= step;
            if !p.iter().all(|v| v.is_finite()) || p.norm() > 1e3 * scale {
                return None;
            }
        }
        (self.gradient(&p).norm() < 1e-9).then_some(p)
    }

    /// The best grid viewpoint: the distinct cell with the highest `C`, and that confidence.
    /// This is the constrained optimum `p*` the metrics use.
    pub fn best_cell(&self, hemisphere: &Hemisphere) -> (Cell, f64) {
        let mut best: Option<(Cell, f64)> = None;
        for cell in hemisphere.distinct_cells() {
            let c = self.confidence(&hemisphere.relative_position(cell));
            if best.is_none_or(|(_, b)| c > b) {
                best = Some((cell, c));
            }
        }
        // The grid is never empty, so `best` is always set; fall back to the first cell.
        best.unwrap_or((Cell { row: 0, col: 0 }, f64::NAN))
    }

    /// True confidence at every cell, row-major (see [`Cell::index`]).
    pub fn confidence_map(&self, hemisphere: &Hemisphere) -> Vec<f64> {
        hemisphere
            .cells()
            .map(|c| self.confidence(&hemisphere.relative_position(c)))
            .collect()
    }
}

/// The paper's printed closed form `p* = g(θ)` for the reduced basis. It is **wrong** (the
/// point it gives does not satisfy ∇C = 0); kept only so a test can show that.
pub fn paper_closed_form_optimum(theta: &[f64]) -> Option<Vector3<f64>> {
    let [t1, t2, t3, _t4, t5, t6] = <[f64; 6]>::try_from(theta).ok()?;
    Some(Vector3::new(
        3.0 * t5 * t6 / (4.0 * t1 * t2),
        15.0 * t5 * t5 / (8.0 * t1 * t3),
        -3.0 * t5 / (2.0 * t1),
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    pub(crate) const S1: [f64; 6] = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275];

    fn s1() -> RewardModel {
        RewardModel::new(Basis::Reduced, S1.to_vec()).unwrap()
    }

    #[test]
    fn the_papers_closed_form_optimum_is_not_stationary() {
        let closed = paper_closed_form_optimum(&S1).unwrap();
        assert!(
            (closed - Vector3::new(-0.84, -47.6, 5.13)).norm() < 0.1,
            "{closed}"
        );
        assert!(
            s1().gradient(&closed).norm() > 1.0,
            "closed form unexpectedly stationary"
        );
    }

    #[test]
    fn the_numerical_stationary_points_include_the_papers_point() {
        let m = s1();
        let roots = m.stationary_points(3.0);
        let expected = Vector3::new(-0.643, 2.208, 3.938);
        assert!(
            roots.iter().any(|r| (*r - expected).norm() < 5e-3),
            "no root near {expected}: {roots:?}"
        );
    }

    #[test]
    fn every_numerical_stationary_point_is_stationary() {
        let m = s1();
        let roots = m.stationary_points(3.0);
        assert!(!roots.is_empty());
        for r in &roots {
            assert!(m.gradient(r).norm() < 1e-9, "{r}");
        }
    }

    #[test]
    fn best_grid_cell_is_the_papers_target() {
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        let (cell, c) = s1().best_cell(&h);
        assert_eq!((cell.elevation_deg(), cell.azimuth_deg()), (36.0, 36.0));
        let p = h.position(cell);
        assert!((p - Vector3::new(1.9635, 1.4266, 1.7634)).norm() < 1e-3);
        assert!(c > 0.95, "{c}");
    }

    #[test]
    fn wrong_theta_is_refused() {
        assert!(RewardModel::new(Basis::Reduced, vec![0.0; 5]).is_none());
        assert!(RewardModel::new(Basis::Full, vec![0.0; 6]).is_none());
        assert!(
            RewardModel::new(Basis::Reduced, vec![0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]).is_none()
        );
    }

    proptest! {
        #[test]
        fn gradient_matches_finite_differences(
            full in any::<bool>(),
            theta in proptest::collection::vec(-3.0f64..3.0, 20),
            x in -3.0f64..3.0, y in -3.0f64..3.0, z in 0.0f64..3.0,
        ) {
            let basis = if full { Basis::Full } else { Basis::Reduced };
            let m = RewardModel::new(basis, theta[..basis.len()].to_vec()).unwrap();
            let p = Vector3::new(x, y, z);
            let g = m.gradient(&p);
            let h = 1e-5;
            for i in 0..3 {
                let mut d = Vector3::zeros();
                d[i] = h;
                let fd = (m.confidence(&(p + d)) - m.confidence(&(p - d))) / (2.0 * h);
                prop_assert!((fd - g[i]).abs() < 1e-5 * (1.0 + g[i].abs()), "{i}: {fd} vs {}", g[i]);
            }
        }
    }
}
