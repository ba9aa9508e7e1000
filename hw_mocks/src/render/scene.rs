//! Scene files (`config/scenes/*.toml`): the brick, the obstacles, the ground, the light,
//! the sensor noise and the camera's field of view.
//!
//! Coordinates are in the world/base frame, metres, z up. The brick's `position` is the
//! centre of its body and the centre of the viewpoint hemisphere.

use aod_stages::config_file::{FileError, parse_toml, read_text};
use aod_stages::pose::HandEye;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a scene could not be loaded (names the file and the field).
pub type SceneError = FileError;

/// The 2×2 LEGO brick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BrickConfig {
    /// Centre of the brick's body (also the hemisphere centre), metres.
    pub position: [f64; 3],
    /// Colour, sRGB.
    #[serde(default = "default_brick_colour")]
    pub colour: [u8; 3],
    /// Stud pitch, metres (a real LEGO brick: 0.008; the body is 2 pitches wide and 1.2 high).
    #[serde(default = "default_pitch")]
    pub stud_pitch: f64,
}

fn default_brick_colour() -> [u8; 3] {
    [201, 26, 9]
}
fn default_pitch() -> f64 {
    0.008
}

/// An axis-aligned box obstacle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleConfig {
    /// Centre of the box, metres.
    pub centre: [f64; 3],
    /// Full edge lengths along x, y and z, metres.
    pub size: [f64; 3],
    /// Colour, sRGB.
    #[serde(default = "default_obstacle_colour")]
    pub colour: [u8; 3],
}

fn default_obstacle_colour() -> [u8; 3] {
    [90, 110, 160]
}

/// The ground plane.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundConfig {
    /// Height of the plane; absent means the brick stands on it.
    #[serde(default)]
    pub height: Option<f64>,
    /// Colour of the plane (and of the light checker squares).
    #[serde(default = "default_ground_colour")]
    pub colour: [u8; 3],
    /// Colour of the dark checker squares.
    #[serde(default = "default_ground_colour2")]
    pub colour2: [u8; 3],
    /// Checker square size, metres; 0 for a plain plane.
    #[serde(default)]
    pub checker: f64,
}

fn default_ground_colour() -> [u8; 3] {
    [180, 180, 172]
}
fn default_ground_colour2() -> [u8; 3] {
    [150, 150, 144]
}

impl Default for GroundConfig {
    fn default() -> Self {
        GroundConfig {
            height: None,
            colour: default_ground_colour(),
            colour2: default_ground_colour2(),
            checker: 0.0,
        }
    }
}

/// A directional light plus ambient light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingConfig {
    /// Direction towards the light (need not be normalised; must not be zero).
    #[serde(default = "default_light_dir")]
    pub direction: [f64; 3],
    /// Ambient term, 0..=2.
    #[serde(default = "default_ambient")]
    pub ambient: f64,
    /// Diffuse (Lambert) term, 0..=2.
    #[serde(default = "default_diffuse")]
    pub diffuse: f64,
    /// Cast shadows from the light (one shadow ray per lit pixel).
    #[serde(default = "default_true")]
    pub shadows: bool,
    /// Colour where a ray hits nothing (depth 0 there, as on a RealSense).
    #[serde(default = "default_background")]
    pub background: [u8; 3],
}

fn default_light_dir() -> [f64; 3] {
    [0.4, 0.3, 1.0]
}
fn default_ambient() -> f64 {
    0.35
}
fn default_diffuse() -> f64 {
    0.75
}
fn default_true() -> bool {
    true
}
fn default_background() -> [u8; 3] {
    [200, 214, 230]
}

impl Default for LightingConfig {
    fn default() -> Self {
        LightingConfig {
            direction: default_light_dir(),
            ambient: default_ambient(),
            diffuse: default_diffuse(),
            shadows: true,
            background: default_background(),
        }
    }
}

/// Sensor noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// Standard deviation of the Gaussian noise added to every colour channel, in 0..255 units.
    #[serde(default)]
    pub rgb_sigma: f64,
    /// Standard deviation of the Gaussian depth noise, millimetres.
    #[serde(default)]
    pub depth_sigma_mm: f64,
    /// Seed of the noise generator (frame `n` uses `seed + n`).
    #[serde(default)]
    pub seed: u64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            rgb_sigma: 0.0,
            depth_sigma_mm: 0.0,
            seed: 0,
        }
    }
}

/// The camera model (the resolution is chosen when the renderer is built).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Horizontal field of view, degrees (square pixels; the vertical one follows).
    #[serde(default = "default_hfov")]
    pub hfov_deg: f64,
    /// Depth unit, metres per Z16 count (RealSense: 0.001).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f64,
    /// How the camera is mounted on the arm's flange in this world: its pose in the TCP frame
    /// (*camera → TCP*, the same convention as a pipeline's `[arm.hand_eye]`). This is the
    /// mock hardware's truth; a pipeline's `[arm.hand_eye]` is the calibration the loop
    /// believes, and the shipped mock cells set it equal to this. Default: at the flange.
    #[serde(default)]
    pub mount: HandEye,
}

fn default_hfov() -> f64 {
    69.0
}
fn default_depth_scale() -> f64 {
    0.001
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            hfov_deg: default_hfov(),
            depth_scale: default_depth_scale(),
            mount: HandEye::default(),
        }
    }
}

/// A scene file as written on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneConfig {
    /// Short name (`s1`).
    pub name: String,
    /// One line on what it is.
    #[serde(default)]
    pub description: String,
    /// Radius of the viewpoint hemisphere around the brick, metres.
    pub radius: f64,
    /// The brick.
    pub brick: BrickConfig,
    /// Box obstacles.
    #[serde(default)]
    pub obstacles: Vec<ObstacleConfig>,
    /// The ground plane.
    #[serde(default)]
    pub ground: GroundConfig,
    /// Light.
    #[serde(default)]
    pub lighting: LightingConfig,
    /// Sensor noise.
    #[serde(default)]
    pub noise: NoiseConfig,
    /// Camera model.
    #[serde(default)]
    pub camera: CameraConfig,
}

fn invalid(file: &str, field: &str, message: impl Into<String>) -> SceneError {
    FileError::invalid(file, field, message)
}

fn finite3(file: &str, field: &str, v: &[f64; 3]) -> Result<(), SceneError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(invalid(file, &format!("{field}[{i}]"), "must be finite")),
        None => Ok(()),
    }
}

impl SceneConfig {
    /// Reads and validates a scene file.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        Self::from_toml_str(&read_text(path)?, &path.display().to_string())
    }

    /// Parses and validates scene TOML; `file` names the source in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, SceneError> {
        let scene: SceneConfig = parse_toml(text, file)?;
        scene.validate(file)?;
        Ok(scene)
    }

    /// Checks every value; `file` names the source in errors.
    pub fn validate(&self, file: &str) -> Result<(), SceneError> {
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(invalid(file, "radius", "must be positive and finite"));
        }
        finite3(file, "brick.position", &self.brick.position)?;
        let p = self.brick.stud_pitch;
        if !(p.is_finite() && p > 0.0 && p * 4.0 < self.radius) {
            return Err(invalid(
                file,
                "brick.stud_pitch",
                format!("must be positive and small against the radius, got {p}"),
            ));
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            finite3(file, &format!("obstacles[{i}].centre"), &o.centre)?;
            if let Some(k) = o.size.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(invalid(
                    file,
                    &format!("obstacles[{i}].size[{k}]"),
                    "must be positive and finite",
                ));
            }
        }
        if let Some(h) = self.ground.height
            && !h.is_finite()
        {
            return Err(invalid(file, "ground.height", "must be finite"));
        }
        if !(self.ground.checker.is_finite() && self.ground.checker >= 0.0) {
            return Err(invalid(file, "ground.checker", "must be finite and >= 0"));
        }
        finite3(file, "lighting.direction", &self.lighting.direction)?;
        if self.lighting.direction.iter().all(|v| *v == 0.0) {
            return Err(invalid(file, "lighting.direction", "must not be zero"));
        }
        for (field, v) in [
            ("lighting.ambient", self.lighting.ambient),
            ("lighting.diffuse", self.lighting.diffuse),
        ] {
            if !(v.is_finite() && (0.0..=2.0).contains(&v)) {
                return Err(invalid(file, field, "must be within 0..=2"));
            }
        }
        for (field, v) in [
            ("noise.rgb_sigma", self.noise.rgb_sigma),
            ("noise.depth_sigma_mm", self.noise.depth_sigma_mm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(file, field, "must be finite and >= 0"));
            }
        }
        if !(self.camera.hfov_deg.is_finite()
            && self.camera.hfov_deg > 1.0
            && self.camera.hfov_deg < 170.0)
        {
            return Err(invalid(file, "camera.hfov_deg", "must be within 1..170"));
        }
        if !(self.camera.depth_scale.is_finite() && self.camera.depth_scale > 0.0) {
            return Err(invalid(
                file,
                "camera.depth_scale",
                "must be positive and finite",
            ));
        }
        if let Err(e) = self.camera.mount.isometry() {
            return Err(invalid(file, "camera.mount", e.to_string()));
        }
        Ok(())
    }

    /// The ground height actually used (the brick's bottom unless given).
    pub fn ground_height(&self) -> f64 {
        self.ground
            .height
            .unwrap_or(self.brick.position[2] - 0.6 * self.brick.stud_pitch)
    }
}
