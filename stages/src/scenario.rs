//! Scenarios: the true reward model, the grid, the sensor, the start, the prior and the
//! threshold, as shipped in `config/scenarios/*.toml`.
//!
//! ```
//! let s = aod_stages::scenario::Scenario::from_toml_str(
//!     r#"
//!     name = "demo"
//!     radius = 3.0
//!     basis = "reduced"
//!     theta = [-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275]
//!     noise_variance = 0.5
//!     threshold = 0.95
//!     start = { elevation_deg = 45.0, azimuth_deg = 198.0 }
//!     prior = { kind = "box", low = -3.0, high = 3.0 }
//!     "#,
//!     "demo.toml",
//! )
//! .unwrap();
//! assert_eq!(s.best_cell().0.azimuth_deg(), 36.0);
//! ```

use crate::config_file::{FileError, parse_toml, read_text};
use crate::domain::{Cell, Hemisphere};
use crate::reward::{Basis, RewardModel};
use crate::sensor::{DetectionModel, SensorModel, SimulatedSensor};
use crate::yolo::DetectorConfig;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a scenario could not be loaded (names the file and the field).
pub type ScenarioError = FileError;

/// The prior over θ the estimator starts from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Prior {
    /// Every component uniform in `[low, high]`.
    Box {
        /// Lower bound of every component.
        low: f64,
        /// Upper bound of every component.
        high: f64,
    },
    /// Component i uniform between `low·θᵢ` and `high·θᵢ` of the nominal θ (ordered).
    Factors {
        /// Lower factor.
        low: f64,
        /// Upper factor.
        high: f64,
    },
}

impl Prior {
    /// Per-component bounds `(lo, hi)` given the nominal θ.
    pub fn bounds(&self, nominal: &[f64]) -> Vec<(f64, f64)> {
        match *self {
            Prior::Box { low, high } => vec![(low, high); nominal.len()],
            Prior::Factors { low, high } => nominal
                .iter()
                .map(|t| {
                    let (a, b) = (low * t, high * t);
                    (a.min(b), a.max(b))
                })
                .collect(),
        }
    }
}

/// Where the camera starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Start {
    /// Elevation, degrees (snapped to the nearest grid row).
    pub elevation_deg: f64,
    /// Azimuth, degrees (snapped to the nearest grid column).
    pub azimuth_deg: f64,
}

/// A scenario file as written on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Short name (`s1`).
    pub name: String,
    /// One line on what it is.
    #[serde(default)]
    pub description: String,
    /// Hemisphere radius.
    pub radius: f64,
    /// Object position (hemisphere centre), default the origin.
    #[serde(default)]
    pub centre: [f64; 3],
    /// The basis of the reward model.
    pub basis: Basis,
    /// The true θ.
    pub theta: Vec<f64>,
    /// Variance σ² of the measurement noise.
    pub noise_variance: f64,
    /// Detection probability model; absent means the sensor never misses.
    #[serde(default)]
    pub detection: Option<DetectionModel>,
    /// Threshold on the confidence that ends a run (the optimal region).
    pub threshold: f64,
    /// The starting viewpoint.
    pub start: Start,
    /// The estimator's prior.
    pub prior: Prior,
    /// Number of particles, when the scenario fixes it (the CLI may override).
    #[serde(default)]
    pub particles: Option<usize>,
    /// The camera world of a rendered scenario (`aod study --sensor render`); absent for the
    /// numerical scenarios.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render: Option<RenderWorld>,
}

/// What a rendered scenario is seen through: the scene the renderer draws, the frame size and
/// the detector that measures the confidence on the frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderWorld {
    /// The scene (`config/scenes/*.toml`), relative to the scenario file.
    pub scene: PathBuf,
    /// Frame width, pixels (16..=4096).
    pub width: u32,
    /// Frame height, pixels (16..=4096).
    pub height: u32,
    /// The detector; its paths are relative to the scenario file.
    pub detector: DetectorConfig,
}

impl RenderWorld {
    /// The same world with relative paths (scene, model, runtime) taken against `base`, the
    /// scenario file's directory.
    pub fn resolved(&self, base: &Path) -> RenderWorld {
        let mut w = self.clone();
        if w.scene.is_relative() {
            w.scene = base.join(&w.scene);
        }
        w.detector.resolve_paths(base);
        w
    }
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// As read from the file.
    pub file: ScenarioFile,
    /// The grid.
    pub hemisphere: Hemisphere,
    /// The true reward model.
    pub truth: RewardModel,
    /// The sensor.
    pub sensor: SensorModel,
    /// Start cell.
    pub start: Cell,
}

fn invalid(file: &str, field: &str, message: impl Into<String>) -> ScenarioError {
    FileError::invalid(file, field, message)
}

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        Self::from_toml_str(&read_text(path)?, &path.display().to_string())
    }

    /// Parses and validates scenario TOML; `file` names the source in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, ScenarioError> {
        let parsed: ScenarioFile = parse_toml(text, file)?;
        Self::from_file(parsed, file)
    }

    /// Validates an already parsed scenario.
    pub fn from_file(f: ScenarioFile, file: &str) -> Result<Self, ScenarioError> {
        if !(f.radius.is_finite() && f.radius > 0.0) {
            return Err(invalid(
                file,
                "radius",
                format!("must be positive and finite, got {}", f.radius),
            ));
        }
        if let Some(i) = f.centre.iter().position(|v| !v.is_finite()) {
            return Err(invalid(file, &format!("centre[{i}]"), "must be finite"));
        }
        let hemisphere = Hemisphere::new(f.radius, Vector3::from(f.centre))
            .ok_or_else(|| invalid(file, "radius", "invalid hemisphere"))?;
        if f.theta.len() != f.basis.len() {
            return Err(invalid(
                file,
                "theta",
                format!(
                    "the {:?} basis needs {} values, got {}",
                    f.basis,
                    f.basis.len(),
                    f.theta.len()
                ),
            ));
        }
        if let Some(i) = f.theta.iter().position(|v| !v.is_finite()) {
            return Err(invalid(
                file,
                &format!("theta[{i}]"),
                format!("must be finite, got {}", f.theta[i]),
            ));
        }
        let truth = RewardModel::new(f.basis, f.theta.clone())
            .ok_or_else(|| invalid(file, "theta", "invalid"))?;
        if !(f.noise_variance.is_finite() && f.noise_variance > 0.0) {
            return Err(invalid(
                file,
                "noise_variance",
                format!("must be positive and finite, got {}", f.noise_variance),
            ));
        }
        let detection = match f.detection {
            None => DetectionModel::ALWAYS,
            Some(d) => {
                if !(d.max_probability > 0.0 && d.max_probability <= 1.0) {
                    return Err(invalid(
                        file,
                        "detection.max_probability",
                        "must be in (0, 1]",
                    ));
                }
                if !d.midpoint.is_finite() {
                    return Err(invalid(file, "detection.midpoint", "must be finite"));
                }
                if !(d.width.is_finite() && d.width >= 0.0) {
                    return Err(invalid(file, "detection.width", "must be finite and >= 0"));
                }
                d
            }
        };
        for (field, v) in [
            ("start.elevation_deg", f.start.elevation_deg),
            ("start.azimuth_deg", f.start.azimuth_deg),
        ] {
            if !v.is_finite() {
                return Err(invalid(file, field, "must be finite"));
            }
        }
        if !(0.0..=90.0).contains(&f.start.elevation_deg) {
            return Err(invalid(
                file,
                "start.elevation_deg",
                "must be within 0..=90",
            ));
        }
        let start = hemisphere.cell_at_degrees(f.start.elevation_deg, f.start.azimuth_deg);
        match f.prior {
            Prior::Box { low, high } | Prior::Factors { low, high } => {
                if !(low.is_finite() && high.is_finite() && low < high) {
                    return Err(invalid(
                        file,
                        "prior",
                        format!("needs finite low < high, got low = {low}, high = {high}"),
                    ));
                }
            }
        }
        if let Prior::Factors { .. } = f.prior
            && let Some(i) = f.theta.iter().position(|t| *t == 0.0)
        {
            return Err(invalid(
                file,
                &format!("theta[{i}]"),
                "a factor prior needs every θ non-zero",
            ));
        }
        if f.particles == Some(0) {
            return Err(invalid(file, "particles", "must be at least 1"));
        }
        if let Some(r) = &f.render {
            for (field, v) in [("render.width", r.width), ("render.height", r.height)] {
                if !(16..=4096).contains(&v) {
                    return Err(invalid(
                        file,
                        field,
                        format!("must be within 16..=4096, got {v}"),
                    ));
                }
            }
            r.detector
                .validate()
                .map_err(|e| invalid(file, "render.detector", e.to_string()))?;
        }
        let scenario = Scenario {
            sensor: SensorModel {
                noise_variance: f.noise_variance,
                detection,
            },
            file: f,
            hemisphere,
            truth,
            start,
        };
        let (_, best) = scenario.best_cell();
        let t = scenario.file.threshold;
        if !t.is_finite() || t > best {
            return Err(invalid(
                file,
                "threshold",
                format!(
                    "{t} can never be reached: the best grid viewpoint has confidence {best:.4}"
                ),
            ));
        }
        Ok(scenario)
    }

    /// The scenario's name.
    pub fn name(&self) -> &str {
        &self.file.name
    }

    /// The best grid viewpoint of the true model (the constrained optimum) and its confidence.
    pub fn best_cell(&self) -> (Cell, f64) {
        self.truth.best_cell(&self.hemisphere)
    }

    /// True confidence at a cell.
    pub fn true_confidence(&self, cell: Cell) -> f64 {
        self.truth
            .confidence(&self.hemisphere.relative_position(cell))
    }

    /// A simulated sensor for this scenario's truth.
    pub fn simulated_sensor(&self) -> SimulatedSensor {
        SimulatedSensor {
            truth: self.truth.clone(),
            model: self.sensor,
        }
    }

    /// Prior bounds per component.
    pub fn prior_bounds(&self) -> Vec<(f64, f64)> {
        self.file.prior.bounds(&self.file.theta)
    }

    /// The scenario as TOML (what `aod identify` writes).
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string_pretty(&self.file)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// A valid scenario, shared with the end-to-end tests of `aod study`.
    const GOOD: &str = include_str!("../../tests/fixtures/scenarios/good.toml");

    fn err(text: &str) -> String {
        match Scenario::from_toml_str(text, "bad.toml") {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_good_scenario_starts_at_its_start_cell() {
        let s = Scenario::from_toml_str(GOOD, "good.toml").unwrap();
        assert_eq!(s.start, Cell { row: 5, col: 11 });
    }

    #[test]
    fn a_scenario_round_trips_through_its_toml() {
        let s = Scenario::from_toml_str(GOOD, "good.toml").unwrap();
        let again = Scenario::from_toml_str(&s.to_toml().unwrap(), "again.toml").unwrap();
        assert_eq!(again, s);
    }

    #[test]
    fn a_bad_field_is_refused_naming_the_file_and_the_field() {
        for (bad, says) in [
            (format!("{GOOD}\nbogus = 1\n"), "bogus"),
            (GOOD.replace("radius = 3.0", "radius = \"three\""), "radius"),
            (GOOD.replace("radius = 3.0", "radius = -1.0"), "`radius`"),
            (GOOD.replace("0.0914", "nan"), "theta[3]"),
            (format!("{GOOD}\nparticles = 0\n"), "`particles`"),
            (GOOD.replace("0.0275]", "0.0275, 1.0]"), "`theta`"),
            (GOOD.replace("low = -3.0", "low = 4.0"), "`prior`"),
        ] {
            let e = err(&bad);
            assert!(e.contains("bad.toml") && e.contains(says), "{says}: {e}");
        }
    }

    #[test]
    fn a_threshold_no_viewpoint_reaches_is_refused() {
        let e = err(&GOOD.replace("threshold = 0.95", "threshold = 1.5"));
        assert!(
            e.contains("`threshold`") && e.contains("never be reached"),
            "{e}"
        );
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod shipped {
    use super::*;

    fn load(name: &str) -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config/scenarios")
            .join(name);
        Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn s1_peaks_at_the_papers_target() {
        let best = load("s1.toml").best_cell().0;
        assert_eq!((best.elevation_deg(), best.azimuth_deg()), (36.0, 36.0));
    }

    #[test]
    fn s1_starts_at_the_papers_start() {
        let s1 = load("s1.toml");
        let p = s1.hemisphere.position(s1.start);
        assert!(
            (p - Vector3::new(-2.0175, -0.6555, 2.1213)).norm() < 1e-3,
            "{p}"
        );
    }

    #[test]
    fn s2s_threshold_is_reachable() {
        let s2 = load("s2.toml");
        assert!(s2.best_cell().1 >= s2.file.threshold);
    }

    #[test]
    fn s3_starts_at_the_papers_start() {
        let s3 = load("s3.toml");
        let p = s3.hemisphere.position(s3.start);
        assert!(
            (p - Vector3::new(0.3341, -0.3, 0.1702)).norm() < 1e-3,
            "{p}"
        );
    }

    #[test]
    fn s3_peaks_where_its_printed_theta_does() {
        // The paper prints p* = [0.0937, -0.5885, 0.2204] (e 36°, a 288°) for S3, but its
        // printed θ peaks elsewhere on this grid (relative or absolute coordinates alike):
        // recorded in docs/results.md. The metrics use the best cell of the θ we simulate.
        let s3 = load("s3.toml");
        let (best, c) = s3.best_cell();
        assert_eq!(
            (best.elevation_deg(), best.azimuth_deg()),
            (72.0, 144.0),
            "{best}"
        );
        assert!(c > s3.file.threshold);
    }
}
