//! Identification of the reward model from a viewpoint data set: least squares of
//! `C(p) = φ(p)ᵀθ` over the measured confidences (nalgebra SVD), as the paper's data
//! procedure does (one image per grid viewpoint, the detector's confidence per image).
//!
//! The data set is the CSV `aod collect` writes (see [`CSV_HEADER`]). Missed detections count
//! as confidence 0 unless `detected_only` is asked for, as the paper fits every viewpoint.
//!
//! On a single-radius hemisphere the 20-term basis is rank-deficient (x²+y²+z² = r² ties the
//! constant to the squares, and x·r² = x³+xy²+xz² ties each linear term to cubics): the SVD
//! then gives the minimum-norm θ among those that fit equally well, and [`Fit::rank`] says so.
//!
//! ```
//! use aod_stages::identify::{fit, Sample};
//! use aod_stages::reward::{Basis, RewardModel};
//! use aod_stages::domain::Hemisphere;
//! use nalgebra::Vector3;
//! let truth = RewardModel::new(Basis::Reduced, vec![-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275]).unwrap();
//! let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
//! let data: Vec<Sample> = h.distinct_cells().map(|c| {
//!     let p = h.relative_position(c);
//!     Sample { position: p, detected: true, confidence: truth.confidence(&p) }
//! }).collect();
//! let f = fit(Basis::Reduced, &data, false).unwrap();
//! assert!(f.theta.iter().zip(&truth.theta).all(|(a, b)| (a - b).abs() < 1e-9));
//! ```

use crate::domain::{Cell, Hemisphere};
use crate::reward::{Basis, RewardModel};
use nalgebra::{DMatrix, DVector, Vector3};

/// The columns of the data set CSV, in order.
pub const CSV_HEADER: &str = "scene,row,col,elevation_deg,azimuth_deg,x,y,z,centre_x,centre_y,centre_z,detected,confidence,max_score";

/// Why identification failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    /// A line of the CSV is malformed.
    #[error("{file}:{line}: {message}")]
    Csv {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// Too few usable samples for the basis.
    #[error("{got} usable samples, the {basis:?} basis needs at least {need}")]
    TooFew {
        /// The basis.
        basis: Basis,
        /// Samples available.
        got: usize,
        /// Samples needed.
        need: usize,
    },
    /// The least-squares solve failed (degenerate data).
    #[error("least squares failed: {0}")]
    Solve(String),
}

/// One viewpoint of the data set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Camera position relative to the object.
    pub position: Vector3<f64>,
    /// Whether the detector found the target.
    pub detected: bool,
    /// Its confidence (0 on a miss).
    pub confidence: f64,
}

/// One data set row as `aod collect` writes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Scene name.
    pub scene: String,
    /// Grid row.
    pub row: u8,
    /// Grid column.
    pub col: u8,
    /// Elevation, degrees.
    pub elevation_deg: f64,
    /// Azimuth, degrees.
    pub azimuth_deg: f64,
    /// Camera position relative to the object.
    pub position: Vector3<f64>,
    /// The object's position (hemisphere centre).
    pub centre: Vector3<f64>,
    /// Detected or not.
    pub detected: bool,
    /// Confidence after NMS (0 on a miss).
    pub confidence: f64,
    /// Best raw score of the target class, thresholds ignored.
    pub max_score: f64,
}

impl Row {
    /// The row of `scene` at `cell` of `hemisphere` (its grid angles, the camera position
    /// relative to the object, the object at the hemisphere's centre) with what the detector
    /// said there.
    pub fn at(
        scene: &str,
        hemisphere: &Hemisphere,
        cell: Cell,
        detected: bool,
        confidence: f64,
        max_score: f64,
    ) -> Row {
        Row {
            scene: scene.into(),
            row: cell.row,
            col: cell.col,
            elevation_deg: cell.elevation_deg(),
            azimuth_deg: cell.azimuth_deg(),
            position: hemisphere.relative_position(cell),
            centre: hemisphere.centre,
            detected,
            confidence,
            max_score,
        }
    }

    /// The row as a CSV line (no newline), columns as [`CSV_HEADER`].
    pub fn to_csv(&self) -> String {
        format!(
            "{},{},{},{},{},{:.9},{:.9},{:.9},{},{},{},{},{:.6},{:.6}",
            self.scene,
            self.row,
            self.col,
            self.elevation_deg,
            self.azimuth_deg,
            self.position.x,
            self.position.y,
            self.position.z,
            self.centre.x,
            self.centre.y,
            self.centre.z,
            u8::from(self.detected),
            self.confidence,
            self.max_score
        )
    }

    /// The sample this row gives.
    pub fn sample(&self) -> Sample {
        Sample {
            position: self.position,
            detected: self.detected,
            confidence: self.confidence,
        }
    }
}

/// Parses a data set CSV (`file` names it in errors).
pub fn parse_csv(text: &str, file: &str) -> Result<Vec<Row>, IdentifyError> {
    let err = |line: usize, message: String| IdentifyError::Csv {
        file: file.to_string(),
        line,
        message,
    };
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == CSV_HEADER => {}
        Some((_, h)) => {
            return Err(err(
                1,
                format!("header `{}` is not `{CSV_HEADER}`", h.trim()),
            ));
        }
        None => return Err(err(1, "empty file".into())),
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        let n = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != 14 {
            return Err(err(n, format!("{} fields, expected 14", f.len())));
        }
        let num = |k: usize, name: &str| -> Result<f64, IdentifyError> {
            f[k].parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(n, format!("`{name}` = `{}` is not a finite number", f[k])))
        };
        let small = |k: usize, name: &str, max: u8| -> Result<u8, IdentifyError> {
            f[k].parse::<u8>()
                .ok()
                .filter(|v| *v <= max)
                .ok_or_else(|| err(n, format!("`{name}` = `{}` is not within 0..={max}", f[k])))
        };
        let detected = match f[11] {
            "1" | "true" => true,
            "0" | "false" => false,
            other => return Err(err(n, format!("`detected` = `{other}` is not 0 or 1"))),
        };
        rows.push(Row {
            scene: f[0].to_string(),
            row: small(1, "row", 10)?,
            col: small(2, "col", 19)?,
            elevation_deg: num(3, "elevation_deg")?,
            azimuth_deg: num(4, "azimuth_deg")?,
            position: Vector3::new(num(5, "x")?, num(6, "y")?, num(7, "z")?),
            centre: Vector3::new(
                num(8, "centre_x")?,
                num(9, "centre_y")?,
                num(10, "centre_z")?,
            ),
            detected,
            confidence: num(12, "confidence")?,
            max_score: num(13, "max_score")?,
        });
    }
    Ok(rows)
}

/// A least-squares fit.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The basis.
    pub basis: Basis,
    /// θ.
    pub theta: Vec<f64>,
    /// Mean absolute error `mean |𝒞ᵢ − φᵢᵀθ|` over the samples used (the paper's figure).
    pub mean_error: f64,
    /// Root-mean-square error.
    pub rmse: f64,
    /// Samples used.
    pub samples: usize,
    /// Numerical rank of the design matrix (less than `basis.len()` when θ is not unique).
    pub rank: usize,
}

impl Fit {
    /// The fitted model.
    pub fn model(&self) -> Option<RewardModel> {
        RewardModel::new(self.basis, self.theta.clone())
    }
}

/// Least squares of `φ(p)ᵀθ` on the samples (all of them, misses as 0, unless
/// `detected_only`), by SVD with a relative singular-value cut-off of 1e-10.
pub fn fit(basis: Basis, samples: &[Sample], detected_only: bool) -> Result<Fit, IdentifyError> {
    let used: Vec<&Sample> = samples
        .iter()
        .filter(|s| !detected_only || s.detected)
        .collect();
    let k = basis.len();
    if used.len() < k {
        return Err(IdentifyError::TooFew {
            basis,
            got: used.len(),
            need: k,
        });
    }
    let a = DMatrix::from_fn(used.len(), k, |i, j| {
        basis.features(&used[i].position).as_slice()[j]
    });
    let b = DVector::from_iterator(
        used.len(),
        used.iter()
            .map(|s| if s.detected { s.confidence } else { 0.0 }),
    );
    let svd = a.clone().svd(true, true);
    let smax = svd.singular_values.max();
    let eps = smax * 1e-10;
    let rank = svd.singular_values.iter().filter(|s| **s > eps).count();
    let theta = svd
        .solve(&b, eps)
        .map_err(|e| IdentifyError::Solve(e.to_string()))?;
    let r = &a * &theta - &b;
    let n = used.len() as f64;
    let mean_error = r.iter().map(|v| v.abs()).sum::<f64>() / n;
    let rmse = (r.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
    let theta: Vec<f64> = theta.iter().copied().collect();
    if !theta.iter().all(|t| t.is_finite()) {
        return Err(IdentifyError::Solve("non-finite θ".into()));
    }
    Ok(Fit {
        basis,
        theta,
        mean_error,
        rmse,
        samples: used.len(),
        rank,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    const S1: [f64; 6] = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275];

    fn rows(theta: &[f64]) -> Vec<Row> {
        let truth = RewardModel::new(Basis::Reduced, theta.to_vec()).unwrap();
        let h = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
        h.distinct_cells()
            .map(|c| {
                let conf = truth.confidence(&h.relative_position(c));
                Row::at("s1", &h, c, true, conf, conf)
            })
            .collect()
    }

    /// The noise-free S1 rows, written as CSV and parsed back, as samples.
    fn s1_samples_through_the_csv() -> Vec<Sample> {
        let mut text = format!("{CSV_HEADER}\n");
        for r in rows(&S1) {
            text.push_str(&r.to_csv());
            text.push('\n');
        }
        parse_csv(&text, "s1.csv")
            .unwrap()
            .iter()
            .map(Row::sample)
            .collect()
    }

    #[test]
    fn every_distinct_viewpoint_survives_the_csv() {
        assert_eq!(s1_samples_through_the_csv().len(), 201);
    }

    #[test]
    fn noise_free_s1_is_recovered_through_the_csv() {
        let f = fit(Basis::Reduced, &s1_samples_through_the_csv(), false).unwrap();
        for (a, b) in f.theta.iter().zip(S1) {
            assert!((a - b).abs() < 1e-6, "{:?}", f.theta);
        }
        assert!(f.mean_error < 1e-6 && f.rank == 6, "{f:?}");
    }

    #[test]
    fn the_full_basis_fits_s1_exactly_but_is_rank_deficient_on_a_sphere() {
        let f20 = fit(Basis::Full, &s1_samples_through_the_csv(), false).unwrap();
        assert!(f20.mean_error < 1e-6, "{}", f20.mean_error);
        assert_eq!(f20.rank, 16);
    }

    /// S1's samples with every third a miss.
    fn s1_with_misses() -> Vec<Sample> {
        let mut rs = rows(&S1);
        for r in rs.iter_mut().step_by(3) {
            r.detected = false;
        }
        rs.iter().map(Row::sample).collect()
    }

    #[test]
    fn excluded_misses_leave_an_exact_fit_of_the_rest() {
        let only = fit(Basis::Reduced, &s1_with_misses(), true).unwrap();
        assert_eq!(only.samples, 134);
        assert!(only.mean_error < 1e-6, "{only:?}");
    }

    #[test]
    fn misses_count_as_zero_unless_excluded() {
        let all = fit(Basis::Reduced, &s1_with_misses(), false).unwrap();
        assert_eq!(all.samples, 201);
        assert!(all.mean_error > 1e-3, "{all:?}");
    }

    fn csv_error(text: &str) -> String {
        parse_csv(text, "d.csv").unwrap_err().to_string()
    }

    #[test]
    fn a_csv_without_the_header_is_refused_at_line_1() {
        let e = csv_error("a,b\n");
        assert!(e.contains("d.csv:1") && e.contains("header"), "{e}");
    }

    #[test]
    fn a_bad_value_is_refused_naming_its_line_and_column() {
        let good = rows(&S1)[0].to_csv();
        let e = csv_error(&format!(
            "{CSV_HEADER}\n{good}\n{}\n",
            good.replace(",1,", ",x,")
        ));
        assert!(e.contains("d.csv:3") && e.contains("detected"), "{e}");
    }

    #[test]
    fn a_short_row_is_refused_naming_its_line_and_the_column_count() {
        let e = csv_error(&format!("{CSV_HEADER}\n1,2\n"));
        assert!(e.contains("d.csv:2") && e.contains("14"), "{e}");
    }

    #[test]
    fn a_cell_off_the_grid_is_refused() {
        let bad = rows(&S1)[0].to_csv().replacen("s1,0,0", "s1,11,0", 1);
        let e = csv_error(&format!("{CSV_HEADER}\n{bad}\n"));
        assert!(e.contains("`row`"), "{e}");
    }

    #[test]
    fn too_few_samples_for_the_basis_are_refused() {
        assert!(matches!(
            fit(Basis::Full, &[], false),
            Err(IdentifyError::TooFew { need: 20, .. })
        ));
    }
}
