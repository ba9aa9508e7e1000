//! Scene files (`config/scenes/*.toml`): the target brick, the distractor bricks, the boxes
//! (clutter and occluders), the legacy obstacles, the ground, the light, the sensor noise,
//! the camera's field of view and how much each trial randomises the world (`[randomise]`,
//! [`SceneConfig::trial`]).
//!
//! Coordinates are in the world/base frame, metres, z up. The brick's `position` is the
//! centre of its body and the centre of the viewpoint hemisphere.
//!
//! Every section checks its own values ([`BrickConfig::validate`], ...) and names the file
//! and the field on error. The worlds' objects (`brick`, `[[distractors]]`, `[[boxes]]`) are
//! also checked against each other: none may overlap another, reach into the band the
//! viewpoints sweep (beyond [`REACH`] of the radius from the brick) or sink below the ground.
//! The legacy `[[obstacles]]` are exempt from those three checks: the data sets' randomised
//! scenes scatter them freely (overlapping, far out), and the shipped model's training frames
//! depend on those draws.
//!
//! ```
//! use aod_hw_mocks::render::SceneConfig;
//! let e = SceneConfig::from_toml_str(r#"
//!     name = "x"
//!     radius = 0.4
//!     brick = { position = [0.0, 0.0, 0.0], studs = [2, 4] }
//!     [[distractors]]
//!     position = [0.005, 0.0, 0.0]
//!     studs = [2, 2]
//! "#, "x.toml").unwrap_err();
//! assert!(e.to_string().contains("x.toml") && e.to_string().contains("distractors[0]"));
//! ```

use aod_stages::config_file::{FileError, parse_toml, read_text};
use aod_stages::pose::HandEye;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a scene could not be loaded (names the file and the field).
pub type SceneError = FileError;

/// The target LEGO brick (2×2 unless `studs` says otherwise).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BrickConfig {
    /// Centre of the brick's body (also the hemisphere centre), metres.
    pub position: [f64; 3],
    /// Colour, sRGB.
    #[serde(default = "default_brick_colour")]
    pub colour: [u8; 3],
    /// Stud pitch, metres (a real LEGO brick: 0.008; the body is `studs` pitches wide and 1.2
    /// high). The distractor bricks share it.
    #[serde(default = "default_pitch")]
    pub stud_pitch: f64,
    /// Studs along the brick's own x and y (before `yaw_deg`): `[2, 4]` is the paper's 2×4.
    #[serde(default = "default_studs")]
    pub studs: [u32; 2],
    /// Turn about the vertical through its centre, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
}

fn default_studs() -> [u32; 2] {
    [2, 2]
}

/// Most studs along one side of a brick (a 16×16 base plate is the largest LEGO part).
pub const MAX_STUDS: u32 = 16;

/// Objects of a world stay within this share of the hemisphere's radius from the brick: the
/// camera (and the arm's wrist around it) sweeps the shell of viewpoints, so an object out
/// there would stand where the camera must go.
pub const REACH: f64 = 0.8;

impl BrickConfig {
    /// Checks the brick's own values; `field` is its TOML path (`brick`).
    pub fn validate(&self, file: &str, field: &str, radius: f64) -> Result<(), SceneError> {
        finite3(file, &format!("{field}.position"), &self.position)?;
        let p = self.stud_pitch;
        if !(p.is_finite() && p > 0.0 && p * 4.0 < radius) {
            return Err(invalid(
                file,
                &format!("{field}.stud_pitch"),
                format!("must be positive and small against the radius, got {p}"),
            ));
        }
        check_studs(file, &format!("{field}.studs"), self.studs, p, radius)?;
        if !self.yaw_deg.is_finite() {
            return Err(invalid(file, &format!("{field}.yaw_deg"), "must be finite"));
        }
        Ok(())
    }
}

fn check_studs(
    file: &str,
    field: &str,
    studs: [u32; 2],
    pitch: f64,
    radius: f64,
) -> Result<(), SceneError> {
    if let Some(k) = studs.iter().position(|n| !(1..=MAX_STUDS).contains(n)) {
        return Err(invalid(
            file,
            &format!("{field}[{k}]"),
            format!("must be within 1..={MAX_STUDS}, got {}", studs[k]),
        ));
    }
    let long = f64::from(studs[0].max(studs[1])) * pitch;
    if long > radius {
        return Err(invalid(
            file,
            field,
            format!("a brick {long} m long does not fit a hemisphere of radius {radius} m"),
        ));
    }
    Ok(())
}

/// A distractor LEGO brick: same stud pitch and proportions as the target, its own size,
/// turn and colour.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistractorConfig {
    /// Centre of its body, metres (on the ground: the ground height plus 0.6 pitches).
    pub position: [f64; 3],
    /// Studs along its own x and y.
    pub studs: [u32; 2],
    /// Turn about the vertical, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Colour, sRGB.
    #[serde(default = "default_brick_colour")]
    pub colour: [u8; 3],
}

impl DistractorConfig {
    /// Checks its own values; `field` is its TOML path (`distractors[3]`).
    pub fn validate(
        &self,
        file: &str,
        field: &str,
        pitch: f64,
        radius: f64,
    ) -> Result<(), SceneError> {
        finite3(file, &format!("{field}.position"), &self.position)?;
        check_studs(file, &format!("{field}.studs"), self.studs, pitch, radius)?;
        if !self.yaw_deg.is_finite() {
            return Err(invalid(file, &format!("{field}.yaw_deg"), "must be finite"));
        }
        Ok(())
    }
}

/// A box of the world (clutter, a bin wall, an occluder), turned about the vertical.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxConfig {
    /// Centre of the box, metres.
    pub centre: [f64; 3],
    /// Full edge lengths along its own x, y and z, metres.
    pub size: [f64; 3],
    /// Turn about the vertical, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Colour, sRGB.
    #[serde(default = "default_obstacle_colour")]
    pub colour: [u8; 3],
    /// Peak of its specular highlight, 0..=255 colour units (0: matte, cardboard).
    #[serde(default)]
    pub specular: f64,
}

impl BoxConfig {
    /// Checks its own values; `field` is its TOML path (`boxes[1]`).
    pub fn validate(&self, file: &str, field: &str, radius: f64) -> Result<(), SceneError> {
        finite3(file, &format!("{field}.centre"), &self.centre)?;
        for (k, s) in self.size.iter().enumerate() {
            if !(s.is_finite() && *s > 0.0) {
                return Err(invalid(
                    file,
                    &format!("{field}.size[{k}]"),
                    "must be positive and finite",
                ));
            }
            if *s > 2.0 * radius {
                return Err(invalid(
                    file,
                    &format!("{field}.size[{k}]"),
                    format!("{s} m is wider than the hemisphere (radius {radius} m)"),
                ));
            }
        }
        if !self.yaw_deg.is_finite() {
            return Err(invalid(file, &format!("{field}.yaw_deg"), "must be finite"));
        }
        if !(self.specular.is_finite() && (0.0..=255.0).contains(&self.specular)) {
            return Err(invalid(
                file,
                &format!("{field}.specular"),
                "must be within 0..=255",
            ));
        }
        Ok(())
    }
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
    /// Checker square size, metres; 0 for a plain plane (`texture = "checker"` only).
    #[serde(default)]
    pub checker: f64,
    /// The floor's pattern between `colour` and `colour2`.
    #[serde(default)]
    pub texture: GroundTexture,
    /// The pattern's scale, metres: a plank's width (`wood`), a blotch's size (`noise`).
    #[serde(default)]
    pub texture_scale: f64,
}

/// The floor's pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GroundTexture {
    /// Squares of `checker` metres (plain where `checker` is 0).
    #[default]
    Checker,
    /// Planks along x, `texture_scale` wide, with grain, knots and seams.
    Wood,
    /// Value-noise blotches `texture_scale` across (a concrete or laminate floor).
    Noise,
}

impl GroundConfig {
    /// Checks its own values; `field` is its TOML path (`ground`).
    pub fn validate(&self, file: &str, field: &str, radius: f64) -> Result<(), SceneError> {
        if let Some(h) = self.height
            && !h.is_finite()
        {
            return Err(invalid(file, &format!("{field}.height"), "must be finite"));
        }
        if !(self.checker.is_finite() && self.checker >= 0.0) {
            return Err(invalid(
                file,
                &format!("{field}.checker"),
                "must be finite and >= 0",
            ));
        }
        let s = self.texture_scale;
        match self.texture {
            GroundTexture::Checker if s != 0.0 => Err(invalid(
                file,
                &format!("{field}.texture_scale"),
                "is for `wood` and `noise` (a checker's squares are `checker`)",
            )),
            GroundTexture::Wood | GroundTexture::Noise
                if !(s.is_finite() && s > 0.0 && s <= 2.0 * radius) =>
            {
                Err(invalid(
                    file,
                    &format!("{field}.texture_scale"),
                    format!("must be positive and at most the hemisphere's diameter, got {s}"),
                ))
            }
            _ => Ok(()),
        }
    }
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
            texture: GroundTexture::Checker,
            texture_scale: 0.0,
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
    /// Peak of the bricks' Blinn-Phong highlight, 0..=255 colour units added to each channel.
    #[serde(default = "default_specular")]
    pub specular: f64,
    /// Blinn-Phong exponent of the highlights, 1..=1024 (larger: smaller, sharper).
    #[serde(default = "default_shininess")]
    pub shininess: f64,
}

fn default_specular() -> f64 {
    90.0
}
fn default_shininess() -> f64 {
    32.0
}

impl LightingConfig {
    /// Checks its own values; `field` is its TOML path (`lighting`).
    pub fn validate(&self, file: &str, field: &str) -> Result<(), SceneError> {
        finite3(file, &format!("{field}.direction"), &self.direction)?;
        if self.direction.iter().all(|v| *v == 0.0) {
            return Err(invalid(
                file,
                &format!("{field}.direction"),
                "must not be zero",
            ));
        }
        for (name, v, lo, hi) in [
            ("ambient", self.ambient, 0.0, 2.0),
            ("diffuse", self.diffuse, 0.0, 2.0),
            ("specular", self.specular, 0.0, 255.0),
            ("shininess", self.shininess, 1.0, 1024.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(invalid(
                    file,
                    &format!("{field}.{name}"),
                    format!("must be within {lo}..={hi}, got {v}"),
                ));
            }
        }
        Ok(())
    }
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
            specular: default_specular(),
            shininess: default_shininess(),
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
    /// Box obstacles (legacy: axis-aligned, matte, exempt from the overlap and reach checks).
    #[serde(default)]
    pub obstacles: Vec<ObstacleConfig>,
    /// Distractor bricks.
    #[serde(default)]
    pub distractors: Vec<DistractorConfig>,
    /// Boxes: clutter, bin walls, occluders.
    #[serde(default)]
    pub boxes: Vec<BoxConfig>,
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
    /// Per-trial randomisation of the world ([`SceneConfig::trial`]); absent: none, every
    /// run sees the file's world.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub randomise: Option<RandomiseConfig>,
}

/// The `[randomise]` table: how much each trial ([`SceneConfig::trial`]) moves the world
/// away from the file's. Every range is uniform and symmetric; 0 (the default of each
/// field) leaves that part as the file has it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomiseConfig {
    /// Each distractor's, box's and legacy obstacle's x/y jitter, metres, uniform ±. (The
    /// target stays put: it is the centre of the viewpoint hemisphere.) Less than half the
    /// smallest distance between two objects' centres.
    #[serde(default)]
    pub placement_m: f64,
    /// Each brick's (the target's too) and box's yaw jitter, degrees, uniform ±; at most 180.
    #[serde(default)]
    pub yaw_deg: f64,
    /// The key light's direction jitter: uniform over the cone of this half-angle around
    /// the file's direction, degrees; at most 90.
    #[serde(default)]
    pub light_direction_deg: f64,
    /// The key light's (diffuse) intensity jitter, relative, uniform ± (0.15: 85 % to
    /// 115 %, kept within `lighting.diffuse`'s 0..=2); below 1.
    #[serde(default)]
    pub light_intensity: f64,
    /// The target's x/y jitter, metres, uniform ± (it is not quite where the cell's
    /// hemisphere is centred); less than half the smallest distance between two objects'
    /// centres.
    #[serde(default)]
    pub target_m: f64,
    /// The camera's true mount off the calibrated one (`camera.mount`), drawn once per
    /// trial: each axis of its translation uniform ± this, metres. A real hand-eye
    /// calibration is off by about a millimetre; at most a tenth of `radius`.
    #[serde(default)]
    pub hand_eye_m: f64,
    /// The same for its rotation: each component of the rotation vector uniform ± this,
    /// degrees (a fraction of a degree for a real calibration); at most 10.
    #[serde(default)]
    pub hand_eye_deg: f64,
    /// Where the arm truly arrives off where it reports, drawn per frame: each axis of the
    /// TCP's translation uniform ± this, metres (a UR5e's repeatability is 0.03 mm); at
    /// most a tenth of `radius`.
    #[serde(default)]
    pub arrival_m: f64,
    /// The same for the TCP's rotation, degrees; at most 10.
    #[serde(default)]
    pub arrival_deg: f64,
}

/// Draws per object before a trial keeps that object where the file puts it.
pub const TRIAL_ATTEMPTS: u32 = 8;

impl RandomiseConfig {
    /// Checks its own values against the world; `field` is its TOML path (`randomise`).
    pub fn validate(&self, file: &str, field: &str, scene: &SceneConfig) -> Result<(), SceneError> {
        for (name, v, max, upto) in [
            ("placement_m", self.placement_m, f64::INFINITY, false),
            ("yaw_deg", self.yaw_deg, 180.0, true),
            ("light_direction_deg", self.light_direction_deg, 90.0, true),
            ("light_intensity", self.light_intensity, 1.0, false),
            ("target_m", self.target_m, f64::INFINITY, false),
            ("hand_eye_m", self.hand_eye_m, 0.1 * scene.radius, true),
            ("hand_eye_deg", self.hand_eye_deg, 10.0, true),
            ("arrival_m", self.arrival_m, 0.1 * scene.radius, true),
            ("arrival_deg", self.arrival_deg, 10.0, true),
        ] {
            let below = if upto { v <= max } else { v < max };
            if !(v.is_finite() && v >= 0.0 && below) {
                let rule = match (max.is_finite(), upto) {
                    (false, _) => String::new(),
                    (true, true) => format!(" and at most {max}"),
                    (true, false) => format!(" and below {max}"),
                };
                return Err(invalid(
                    file,
                    &format!("{field}.{name}"),
                    format!("must be finite, >= 0{rule}, got {v}"),
                ));
            }
        }
        let spacing = scene.smallest_spacing();
        for (name, v) in [
            ("placement_m", self.placement_m),
            ("target_m", self.target_m),
        ] {
            if let Some(d) = spacing
                && v >= 0.5 * d
            {
                return Err(invalid(
                    file,
                    &format!("{field}.{name}"),
                    format!(
                        "{v} m is not less than half the smallest distance between two \
                         objects' centres ({d:.4} m)"
                    ),
                ));
            }
        }
        Ok(())
    }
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
        self.brick.validate(file, "brick", self.radius)?;
        let p = self.brick.stud_pitch;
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
        for (i, d) in self.distractors.iter().enumerate() {
            d.validate(file, &format!("distractors[{i}]"), p, self.radius)?;
        }
        for (i, b) in self.boxes.iter().enumerate() {
            b.validate(file, &format!("boxes[{i}]"), self.radius)?;
        }
        self.ground.validate(file, "ground", self.radius)?;
        self.lighting.validate(file, "lighting")?;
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
        self.validate_layout(file)?;
        if let Some(r) = &self.randomise {
            r.validate(file, "randomise", self)?;
        }
        Ok(())
    }

    /// The smallest horizontal distance between two objects' centres (the target, the
    /// distractors, the boxes and the legacy obstacles), `None` with fewer than two.
    fn smallest_spacing(&self) -> Option<f64> {
        let mut centres: Vec<[f64; 3]> = self.solids().iter().map(|s| s.centre).collect();
        centres.extend(self.obstacles.iter().map(|o| o.centre));
        let mut best: Option<f64> = None;
        for (i, a) in centres.iter().enumerate() {
            for b in &centres[i + 1..] {
                let d = (a[0] - b[0]).hypot(a[1] - b[1]);
                best = Some(best.map_or(d, |x| x.min(d)));
            }
        }
        best
    }

    /// One trial of this world, drawn from `seed` by its `[randomise]` table (the same seed
    /// gives the same world; without the table, the world itself). The result has no
    /// `[randomise]` left and is validated.
    ///
    /// Objects are jittered one at a time in the file's order (the target's yaw, the
    /// distractors, then the boxes;
    /// the legacy obstacles, exempt from the layout checks, are moved freely): a draw that
    /// would overlap an object already placed, or one still where the file puts it, or
    /// reach the viewpoints' band, is drawn again, up to [`TRIAL_ATTEMPTS`] times, after
    /// which that object keeps the file's place and yaw. Since each object is checked against
    /// the others' final or original places, no two objects of a trial ever overlap.
    ///
    /// ```
    /// use aod_hw_mocks::render::SceneConfig;
    /// let world = SceneConfig::from_toml_str(r#"
    ///     name = "w"
    ///     radius = 0.4
    ///     brick = { position = [0.0, 0.0, 0.0], studs = [2, 4] }
    ///     [[distractors]]
    ///     position = [0.06, 0.0, 0.0]
    ///     studs = [2, 2]
    ///     [randomise]
    ///     placement_m = 0.01
    ///     yaw_deg = 5.0
    ///     light_direction_deg = 15.0
    ///     light_intensity = 0.15
    /// "#, "w.toml").unwrap();
    /// let a = world.trial(7).unwrap();
    /// assert_eq!(a, world.trial(7).unwrap());
    /// assert_ne!(a, world.trial(8).unwrap());
    /// assert!((a.distractors[0].position[0] - 0.06).abs() <= 0.01);
    /// // A camera for that trial, its noise drawn from the trial's seed and the step:
    /// use aod_hw_mocks::render::{Resolution, SyntheticCamera};
    /// let cam = SyntheticCamera::new(&a, Resolution { width: 64, height: 48 })
    ///     .unwrap()
    ///     .with_trial_seed(7);
    /// assert_eq!(cam.renderer().trial_seed(), Some(7));
    /// ```
    pub fn trial(&self, seed: u64) -> Result<SceneConfig, SceneError> {
        let file = self.name.clone();
        self.validate(&file)?;
        let mut out = self.clone();
        out.randomise = None;
        let Some(r) = self.randomise else {
            return Ok(out);
        };
        let rng = |stream: u64, attempt: u32| {
            Pcg64Mcg::seed_from_u64(
                super::world::splitmix(seed ^ 0x7472_6961_6c73)
                    ^ super::world::splitmix(
                        stream.wrapping_mul(0x100).wrapping_add(u64::from(attempt)),
                    ),
            )
        };
        let jitter = |rng: &mut Pcg64Mcg, range: f64| {
            if range > 0.0 {
                rng.random_range(-range..=range)
            } else {
                0.0
            }
        };
        let (dp, dy) = (r.placement_m, r.yaw_deg);
        // Each object in turn (the target first, by `target_m`), against the others' final
        // or original places.
        let nd = self.distractors.len();
        for i in 0..1 + nd + self.boxes.len() {
            for attempt in 0..TRIAL_ATTEMPTS {
                let mut g = rng(1 + i as u64, attempt);
                let (x, y, yaw) = (jitter(&mut g, dp), jitter(&mut g, dp), jitter(&mut g, dy));
                let mut cand = out.clone();
                if i == 0 {
                    // Its own stream: the target's jitter does not move the others' draws.
                    let mut t = rng(0x2_0000, attempt);
                    cand.brick.position[0] += jitter(&mut t, r.target_m);
                    cand.brick.position[1] += jitter(&mut t, r.target_m);
                    cand.brick.yaw_deg += yaw;
                } else if i <= nd {
                    let d = &mut cand.distractors[i - 1];
                    d.position[0] += x;
                    d.position[1] += y;
                    d.yaw_deg += yaw;
                } else {
                    let b = &mut cand.boxes[i - 1 - nd];
                    b.centre[0] += x;
                    b.centre[1] += y;
                    b.yaw_deg += yaw;
                }
                // Solid 0 is the target, then the distractors and the boxes.
                if cand.placement_fits(i) {
                    out = cand;
                    break;
                }
            }
        }
        for (i, o) in out.obstacles.iter_mut().enumerate() {
            let mut g = rng(0x1_0000 + i as u64, 0);
            o.centre[0] += jitter(&mut g, dp);
            o.centre[1] += jitter(&mut g, dp);
        }
        // The key light: a direction uniform over the cone, the intensity ± relative.
        let mut g = rng(0, 0);
        let l = self.lighting.direction;
        let n = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let l = [l[0] / n, l[1] / n, l[2] / n];
        let half = r.light_direction_deg.to_radians();
        if half > 0.0 {
            let cos_a = g.random_range(half.cos()..=1.0);
            let sin_a = (1.0 - cos_a * cos_a).max(0.0).sqrt();
            let phi = g.random_range(0.0..std::f64::consts::TAU);
            // A basis perpendicular to the light.
            let helper = if l[2].abs() < 0.9 {
                [0.0, 0.0, 1.0]
            } else {
                [1.0, 0.0, 0.0]
            };
            let e1 = {
                let c = [
                    helper[1] * l[2] - helper[2] * l[1],
                    helper[2] * l[0] - helper[0] * l[2],
                    helper[0] * l[1] - helper[1] * l[0],
                ];
                let m = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
                [c[0] / m, c[1] / m, c[2] / m]
            };
            let e2 = [
                l[1] * e1[2] - l[2] * e1[1],
                l[2] * e1[0] - l[0] * e1[2],
                l[0] * e1[1] - l[1] * e1[0],
            ];
            let (c, s) = (phi.cos() * sin_a, phi.sin() * sin_a);
            out.lighting.direction = [0, 1, 2].map(|k| l[k] * cos_a + e1[k] * c + e2[k] * s);
        }
        let k = 1.0 + jitter(&mut g, r.light_intensity);
        out.lighting.diffuse = (self.lighting.diffuse * k).clamp(0.0, 2.0);
        out.validate(&file)?;
        Ok(out)
    }

    /// Whether solid `k` (of [`SceneConfig::solids`]) overlaps no other solid and stays out
    /// of the viewpoints' band.
    fn placement_fits(&self, k: usize) -> bool {
        let solids = self.solids();
        let tol = 1e-3 * self.brick.stud_pitch;
        let Some(s) = solids.get(k) else {
            return false;
        };
        let c = self.brick.position;
        let reach = s
            .corners()
            .iter()
            .map(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt())
            .fold(0.0, f64::max);
        reach <= REACH * self.radius
            && solids
                .iter()
                .enumerate()
                .all(|(j, o)| j == k || !s.overlaps(o, tol))
    }

    /// The world's objects (brick, distractors, boxes) as footprints, each with its field.
    pub(crate) fn solids(&self) -> Vec<Solid> {
        let p = self.brick.stud_pitch;
        let brick = |field: String, c: [f64; 3], studs: [u32; 2], yaw: f64| Solid {
            field,
            centre: c,
            half: [
                f64::from(studs[0]) * p / 2.0,
                f64::from(studs[1]) * p / 2.0,
                0.6 * p,
            ],
            top: c[2] + (0.6 + STUD_HEIGHT) * p,
            yaw: yaw.to_radians(),
        };
        let mut out = vec![brick(
            "brick.position".into(),
            self.brick.position,
            self.brick.studs,
            self.brick.yaw_deg,
        )];
        for (i, d) in self.distractors.iter().enumerate() {
            out.push(brick(
                format!("distractors[{i}].position"),
                d.position,
                d.studs,
                d.yaw_deg,
            ));
        }
        for (i, b) in self.boxes.iter().enumerate() {
            let half = b.size.map(|s| s / 2.0);
            out.push(Solid {
                field: format!("boxes[{i}].centre"),
                centre: b.centre,
                half,
                top: b.centre[2] + half[2],
                yaw: b.yaw_deg.to_radians(),
            });
        }
        out
    }

    /// No object overlaps another, reaches the viewpoints' band or sinks below the ground.
    fn validate_layout(&self, file: &str) -> Result<(), SceneError> {
        let solids = self.solids();
        // A thousandth of a stud pitch: hand-written files round their decimals.
        let tol = 1e-3 * self.brick.stud_pitch;
        let ground = self.ground_height();
        let centre = self.brick.position;
        for s in &solids {
            let bottom = s.centre[2] - s.half[2];
            if bottom < ground - tol {
                return Err(invalid(
                    file,
                    &s.field,
                    format!("its bottom ({bottom:.4} m) is below the ground ({ground:.4} m)"),
                ));
            }
            let reach = s
                .corners()
                .iter()
                .map(|c| {
                    ((c[0] - centre[0]).powi(2)
                        + (c[1] - centre[1]).powi(2)
                        + (c[2] - centre[2]).powi(2))
                    .sqrt()
                })
                .fold(0.0, f64::max);
            if reach > REACH * self.radius {
                return Err(invalid(
                    file,
                    &s.field,
                    format!(
                        "reaches {reach:.4} m from the brick, into the band the viewpoints sweep \
                         (objects stay within {REACH} x radius = {:.4} m)",
                        REACH * self.radius
                    ),
                ));
            }
        }
        for (i, a) in solids.iter().enumerate() {
            for b in &solids[i + 1..] {
                if a.overlaps(b, tol) {
                    return Err(invalid(
                        file,
                        &b.field,
                        format!(
                            "overlaps {}",
                            a.field
                                .trim_end_matches(".position")
                                .trim_end_matches(".centre")
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The ground height actually used (the target brick's bottom unless given).
    pub fn ground_height(&self) -> f64 {
        self.ground
            .height
            .unwrap_or(self.brick.position[2] - 0.6 * self.brick.stud_pitch)
    }
}

/// A stud's height over the body's top, in pitches (1.7 mm on an 8 mm pitch).
pub(crate) const STUD_HEIGHT: f64 = 0.2125;

/// An object's footprint: a box turned about the vertical (the studs inside its footprint;
/// `top` over the studs).
#[derive(Debug, Clone)]
pub(crate) struct Solid {
    /// Its TOML field, for errors.
    pub field: String,
    pub centre: [f64; 3],
    /// Half edges along its own axes (z: the body's).
    pub half: [f64; 3],
    /// The top of the object (studs included).
    pub top: f64,
    /// Turn about z, radians.
    pub yaw: f64,
}

impl Solid {
    fn axes(&self) -> [[f64; 2]; 2] {
        let (s, c) = self.yaw.sin_cos();
        [[c, s], [-s, c]]
    }

    fn corners(&self) -> Vec<[f64; 3]> {
        let [ax, ay] = self.axes();
        let mut out = Vec::with_capacity(8);
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for z in [self.centre[2] - self.half[2], self.top] {
                    out.push([
                        self.centre[0] + sx * self.half[0] * ax[0] + sy * self.half[1] * ay[0],
                        self.centre[1] + sx * self.half[0] * ax[1] + sy * self.half[1] * ay[1],
                        z,
                    ]);
                }
            }
        }
        out
    }

    /// Whether the two intersect by more than `tol` (touching faces, a brick on a box, are
    /// fine): their heights overlap and no axis of either separates their footprints.
    fn overlaps(&self, o: &Solid, tol: f64) -> bool {
        let (a0, a1) = (self.centre[2] - self.half[2], self.top);
        let (b0, b1) = (o.centre[2] - o.half[2], o.top);
        if a1 <= b0 + tol || b1 <= a0 + tol {
            return false;
        }
        let d = [o.centre[0] - self.centre[0], o.centre[1] - self.centre[1]];
        let (pa, pb) = (self.axes(), o.axes());
        let radius = |axes: &[[f64; 2]; 2], half: &[f64; 3], n: &[f64; 2]| {
            half[0] * (axes[0][0] * n[0] + axes[0][1] * n[1]).abs()
                + half[1] * (axes[1][0] * n[0] + axes[1][1] * n[1]).abs()
        };
        pa.iter().chain(pb.iter()).all(|n| {
            let dist = (d[0] * n[0] + d[1] * n[1]).abs();
            dist < radius(&pa, &self.half, n) + radius(&pb, &o.half, n) - tol
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// A valid world at S3's scale: the 2×4 target, a distractor, a box.
    const GOOD: &str = r#"
name = "w"
radius = 0.4
brick = { position = [0.0, 0.0, 0.0], stud_pitch = 0.008, studs = [2, 4] }
[[distractors]]
position = [0.05, 0.0, 0.0]
studs = [2, 2]
yaw_deg = 30.0
[[boxes]]
centre = [-0.06, 0.0, 0.02]
size = [0.02, 0.1, 0.0496]
[ground]
texture = "wood"
texture_scale = 0.02
"#;

    fn err(text: &str) -> String {
        SceneConfig::from_toml_str(text, "bad.toml")
            .unwrap_err()
            .to_string()
    }

    /// Asserts the error names the file and every one of `fields`.
    fn refused(text: &str, fields: &[&str]) {
        let e = err(text);
        assert!(e.contains("bad.toml"), "names the file: {e}");
        for f in fields {
            assert!(e.contains(f), "names `{f}`: {e}");
        }
    }

    #[test]
    fn a_good_world_loads_with_its_sections() {
        let s = SceneConfig::from_toml_str(GOOD, "good.toml").unwrap();
        assert_eq!(s.brick.studs, [2, 4]);
        assert_eq!(s.distractors.len(), 1);
        assert_eq!(s.boxes.len(), 1);
        assert_eq!(s.ground.texture, GroundTexture::Wood);
        // Old files keep their meaning: 2×2, unturned, checker, today's highlight.
        let old = SceneConfig::from_toml_str(
            "name = 'o'\nradius = 0.4\nbrick = { position = [0.0, 0.0, 0.0] }\n",
            "o.toml",
        )
        .unwrap();
        assert_eq!(old.brick.studs, [2, 2]);
        assert_eq!(old.ground.texture, GroundTexture::Checker);
        assert_eq!(
            (old.lighting.specular, old.lighting.shininess),
            (90.0, 32.0)
        );
    }

    #[test]
    fn overlapping_objects_are_refused() {
        // The distractor moved into the target.
        refused(
            &GOOD.replace(
                "position = [0.05, 0.0, 0.0]",
                "position = [0.012, 0.0, 0.0]",
            ),
            &["distractors[0].position", "overlaps brick"],
        );
        // The box moved onto the distractor (turned footprints: SAT).
        refused(
            &GOOD.replace("centre = [-0.06, 0.0, 0.02]", "centre = [0.05, 0.0, 0.02]"),
            &["boxes[0].centre", "overlaps distractors[0]"],
        );
        // Touching is fine: the box's face against the target's side (x = -0.008).
        let touching = GOOD.replace(
            "centre = [-0.06, 0.0, 0.02]",
            "centre = [-0.018, 0.0, 0.02]",
        );
        SceneConfig::from_toml_str(&touching, "t.toml").unwrap();
        // A box floating over the brick's studs does not overlap it.
        let above = GOOD
            .replace("centre = [-0.06, 0.0, 0.02]", "centre = [0.0, 0.0, 0.04]")
            .replace("size = [0.02, 0.1, 0.0496]", "size = [0.02, 0.1, 0.02]");
        SceneConfig::from_toml_str(&above, "t.toml").unwrap();
    }

    #[test]
    fn objects_outside_the_hemisphere_or_below_the_ground_are_refused() {
        // 0.8 × 0.4 = 0.32 m is as far as objects may reach.
        refused(
            &GOOD.replace("position = [0.05, 0.0, 0.0]", "position = [0.33, 0.0, 0.0]"),
            &[
                "distractors[0].position",
                "reaches",
                "band the viewpoints sweep",
            ],
        );
        refused(
            &GOOD
                .replace("size = [0.02, 0.1, 0.0496]", "size = [0.02, 0.1, 0.7]")
                .replace(
                    "centre = [-0.06, 0.0, 0.02]",
                    "centre = [-0.06, 0.0, 0.3452]",
                ),
            &["boxes[0].centre", "reaches"],
        );
        refused(
            &GOOD.replace(
                "position = [0.05, 0.0, 0.0]",
                "position = [0.05, 0.0, -0.01]",
            ),
            &["distractors[0].position", "below the ground"],
        );
        refused(
            &GOOD.replace("centre = [-0.06, 0.0, 0.02]", "centre = [-0.06, 0.0, 0.0]"),
            &["boxes[0].centre", "below the ground"],
        );
    }

    #[test]
    fn a_missing_target_is_refused() {
        let no_brick = GOOD.replace(
            "brick = { position = [0.0, 0.0, 0.0], stud_pitch = 0.008, studs = [2, 4] }\n",
            "",
        );
        refused(&no_brick, &["brick"]);
        refused(
            &GOOD.replace("position = [0.0, 0.0, 0.0], ", ""),
            &["position"],
        );
    }

    #[test]
    fn negative_or_absurd_sizes_and_ranges_are_refused() {
        refused(
            &GOOD.replace("studs = [2, 4]", "studs = [0, 4]"),
            &["brick.studs[0]", "1..=16"],
        );
        refused(
            &GOOD.replace("studs = [2, 2]", "studs = [2, 99]"),
            &["distractors[0].studs[1]"],
        );
        refused(
            &GOOD.replace("stud_pitch = 0.008", "stud_pitch = -0.008"),
            &["brick.stud_pitch"],
        );
        refused(
            &GOOD.replace("size = [0.02, 0.1, 0.0496]", "size = [-0.02, 0.1, 0.0496]"),
            &["boxes[0].size[0]", "positive"],
        );
        refused(
            &GOOD.replace("size = [0.02, 0.1, 0.0496]", "size = [0.02, 5.0, 0.0496]"),
            &["boxes[0].size[1]", "wider than the hemisphere"],
        );
        refused(
            &GOOD.replace("yaw_deg = 30.0", "yaw_deg = inf"),
            &["distractors[0].yaw_deg"],
        );
        refused(
            &GOOD.replace("texture_scale = 0.02", "texture_scale = -1.0"),
            &["ground.texture_scale"],
        );
        refused(
            &GOOD.replace("texture = \"wood\"", "texture = \"marble\""),
            &["marble"],
        );
        refused(
            &format!("{GOOD}[lighting]\nshininess = 0.0\n"),
            &["lighting.shininess", "1..=1024"],
        );
        refused(
            &format!("{GOOD}[lighting]\nspecular = 300.0\n"),
            &["lighting.specular"],
        );
        refused(
            &GOOD.replace("radius = 0.4", "radius = -0.4"),
            &["`radius`"],
        );
        refused(
            &GOOD.replace("yaw_deg = 30.0", "yaw_deg = 30.0\nbogus = 1"),
            &["bogus"],
        );
        // A checker takes no texture scale.
        refused(
            &GOOD.replace("texture = \"wood\"", "texture = \"checker\""),
            &["ground.texture_scale"],
        );
    }

    /// `GOOD` with a `[randomise]` table.
    fn randomised(table: &str) -> String {
        format!("{GOOD}[randomise]\n{table}")
    }

    const RANGES: &str =
        "placement_m = 0.01\nyaw_deg = 5.0\nlight_direction_deg = 15.0\nlight_intensity = 0.15\n";

    fn shipped(name: &str) -> SceneConfig {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes");
        SceneConfig::load(&dir.join(name)).unwrap()
    }

    #[test]
    fn a_trial_is_its_seed_s() {
        let w = SceneConfig::from_toml_str(&randomised(RANGES), "r.toml").unwrap();
        assert_eq!(w.randomise.unwrap().yaw_deg, 5.0);
        let a = w.trial(11).unwrap();
        assert_eq!(a, w.trial(11).unwrap());
        assert!(a.randomise.is_none());
        for seed in [12, 13, u64::MAX] {
            let b = w.trial(seed).unwrap();
            assert_ne!(
                a.distractors[0].position, b.distractors[0].position,
                "{seed}"
            );
            assert_ne!(a.lighting.direction, b.lighting.direction, "{seed}");
        }
        // Every part moved, within its range; the target turned, not moved.
        let d = &a.distractors[0];
        assert!(d.position != w.distractors[0].position);
        assert!((d.position[0] - 0.05).abs() <= 0.01 && d.position[1].abs() <= 0.01);
        assert_eq!(d.position[2], 0.0);
        assert!((d.yaw_deg - 30.0).abs() <= 5.0);
        assert_eq!(a.brick.position, w.brick.position);
        assert!(a.brick.yaw_deg != 0.0 && a.brick.yaw_deg.abs() <= 5.0);
        let (l0, l1) = (w.lighting.direction, a.lighting.direction);
        let n = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let cos = (l0[0] * l1[0] + l0[1] * l1[1] + l0[2] * l1[2]) / (n(l0) * n(l1));
        assert!(cos >= 15f64.to_radians().cos() - 1e-9 && cos < 1.0, "{cos}");
        let k = a.lighting.diffuse / w.lighting.diffuse;
        assert!((0.85..=1.15).contains(&k) && k != 1.0, "{k}");
        // Without the table a trial is the world itself: today's behaviour.
        let plain = SceneConfig::from_toml_str(GOOD, "g.toml").unwrap();
        assert_eq!(plain.trial(5).unwrap(), plain);
    }

    #[test]
    fn bad_ranges_are_refused_naming_the_field() {
        for (table, field) in [
            ("placement_m = -0.01\n", "randomise.placement_m"),
            // The distractor's centre is 0.05 m from the target's: 0.025 is half of it.
            ("placement_m = 0.025\n", "randomise.placement_m"),
            ("placement_m = nan\n", "randomise.placement_m"),
            ("yaw_deg = 181.0\n", "randomise.yaw_deg"),
            ("yaw_deg = -1.0\n", "randomise.yaw_deg"),
            (
                "light_direction_deg = 91.0\n",
                "randomise.light_direction_deg",
            ),
            ("light_intensity = 1.0\n", "randomise.light_intensity"),
            ("light_intensity = inf\n", "randomise.light_intensity"),
            ("target_m = 0.025\n", "randomise.target_m"),
            ("target_m = -0.001\n", "randomise.target_m"),
            // A tenth of the radius (0.4 m) is the most a calibration or an arm is off.
            ("hand_eye_m = 0.041\n", "randomise.hand_eye_m"),
            ("hand_eye_deg = 10.5\n", "randomise.hand_eye_deg"),
            ("arrival_m = nan\n", "randomise.arrival_m"),
            ("arrival_deg = -0.1\n", "randomise.arrival_deg"),
            ("colour_m = 1.0\n", "colour_m"),
        ] {
            refused(&randomised(table), &[field]);
        }
        SceneConfig::from_toml_str(
            &randomised("placement_m = 0.024\nyaw_deg = 180.0\n"),
            "ok.toml",
        )
        .unwrap();
        SceneConfig::from_toml_str(
            &randomised(
                "target_m = 0.024\nhand_eye_m = 0.04\nhand_eye_deg = 10.0\narrival_deg = 10.0\n",
            ),
            "ok.toml",
        )
        .unwrap();
        SceneConfig::from_toml_str(&randomised(""), "ok.toml").unwrap();
    }

    #[test]
    fn the_lego_worlds_are_randomised_and_their_trials_load() {
        for name in ["s1.toml", "s2.toml", "s3.toml"] {
            let w = shipped(name);
            let r = w.randomise.unwrap();
            assert!(r.placement_m > 0.0 && r.yaw_deg > 0.0, "{name}");
            let t = w.trial(1).unwrap();
            let moved = t
                .distractors
                .iter()
                .zip(&w.distractors)
                .filter(|(a, b)| a.position != b.position)
                .count();
            // Nearly every distractor moves (a few may keep their place beside a wall).
            assert!(moved * 10 >= w.distractors.len() * 7, "{name}: {moved}");
            // A trial's text round-trips as a scene file.
            let text = toml::to_string(&t).unwrap();
            assert_eq!(SceneConfig::from_toml_str(&text, "t.toml").unwrap(), t);
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: 48,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x7472_6961_6c73),
            ..Default::default()
        })]
        /// No trial of a shipped world, or of one with ranges near the largest allowed,
        /// has two objects overlapping or one in the viewpoints' band (`trial` validates
        /// its result: the layout checks), and every object stays within its ranges.
        #[test]
        fn trials_never_overlap(seed in proptest::prelude::any::<u64>(), k in 0usize..3) {
            let name = ["s1.toml", "s2.toml", "s3.toml"][k];
            let mut w = shipped(name);
            let t = w.trial(seed);
            proptest::prop_assert!(t.is_ok(), "{name} {seed}: {t:?}");
            // Crowded: half the smallest spacing, less a hair, and a large turn.
            let spacing = w.smallest_spacing().unwrap();
            w.randomise = Some(RandomiseConfig {
                placement_m: 0.499 * spacing,
                yaw_deg: 90.0,
                ..Default::default()
            });
            let t = w.trial(seed);
            proptest::prop_assert!(t.is_ok(), "{name} {seed}: {t:?}");
            let t = t.unwrap();
            for (a, b) in t.distractors.iter().zip(&w.distractors) {
                proptest::prop_assert!((a.position[0] - b.position[0]).abs() <= 0.499 * spacing);
                proptest::prop_assert!((a.position[1] - b.position[1]).abs() <= 0.499 * spacing);
                proptest::prop_assert!((a.yaw_deg - b.yaw_deg).abs() <= 90.0);
            }
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// Two bricks overlap exactly when one's centre is within the other's footprint plus
        /// its own, for unturned bricks (the SAT test against the obvious rule).
        #[test]
        fn unturned_overlap_is_the_box_rule(x in -0.05f64..0.05, y in -0.05f64..0.05) {
            let text = GOOD.replace("position = [0.05, 0.0, 0.0]", &format!("position = [{x}, {y}, 0.0]"))
                .replace("yaw_deg = 30.0", "yaw_deg = 0.0")
                .replace("centre = [-0.06, 0.0, 0.02]", "centre = [0.0, 0.2, 0.02]");
            // Target half sizes 0.008 × 0.016, the distractor's 0.008 × 0.008.
            let tol = 1e-5;
            let overlap = x.abs() < 0.016 - tol && y.abs() < 0.024 - tol;
            let clear = x.abs() > 0.016 + tol || y.abs() > 0.024 + tol;
            let r = SceneConfig::from_toml_str(&text, "p.toml");
            if overlap {
                proptest::prop_assert!(r.is_err());
            } else if clear {
                proptest::prop_assert!(r.is_ok(), "{r:?}");
            }
        }
    }
}
