//! Labelled detection data sets from the renderer: randomised scenes, cameras and light, each
//! frame labelled with the visible brick's box from [`FrameLabel`].
//!
//! Two splits that share nothing but the camera model:
//! - [`Split::Train`]: the shipped scenes (`config/scenes/*.toml`, the ones the loop's
//!   scenarios use) with randomised colours, obstacles, ground, light, noise and camera. What
//!   `models/train.py` and the Ultralytics fixtures are trained on.
//! - [`Split::HeldOut`]: scenes made up here (radius, brick position and size, obstacles,
//!   ground, light, background), none of them a shipped scene, seen from random off-grid
//!   poses; what `aod eval` measures a model on.
//!
//! [`write_yolo`] writes a split in the Ultralytics data set layout (`images/NNNNNN.png`,
//! `labels/NNNNNN.txt` with `class cx cy w h` normalised, `data.yaml`), which both
//! `yolo train` and `aod eval` read.
//!
//! ```
//! use aod_hw_mocks::render::dataset::{Split, Samples};
//! use aod_hw_mocks::render::Resolution;
//! let mut s = Samples::new(Split::HeldOut, Vec::new(), 7, Resolution { width: 160, height: 120 }).unwrap();
//! let sample = s.next().unwrap().unwrap();
//! assert_eq!(sample.rgb.len(), 160 * 120 * 3);
//! ```

use super::{
    FrameLabel, ObstacleConfig, RenderError, Renderer, RendererKind, Resolution, SceneConfig,
    SceneError, look_at,
};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::io::Write;
use std::path::Path;

/// Bricks less visible than this share of their projection are not labelled (they are too
/// hidden to ask a detector for).
pub const MIN_VISIBLE: f64 = 0.15;

/// The class name every label of the brick data sets carries (class index 0).
pub const CLASS_NAME: &str = "lego_brick";

/// The class name of the twin's labels: its target, the red 2×4 among other bricks.
pub const TWIN_CLASS_NAME: &str = "lego_2x4";

impl Split {
    /// The name of its one class (index 0).
    pub fn class_name(self) -> &'static str {
        match self {
            Split::Train | Split::HeldOut => CLASS_NAME,
            Split::Twin => TWIN_CLASS_NAME,
        }
    }
}

const PALETTE: [[u8; 3]; 6] = [
    [201, 26, 9],
    [180, 20, 20],
    [0, 85, 191],
    [245, 205, 47],
    [35, 120, 65],
    [230, 230, 230],
];

/// Which scenes a data set is drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// The shipped scenes, randomised (needs them as `bases`).
    Train,
    /// Made-up scenes and off-grid poses that the loop's scenarios never use.
    HeldOut,
    /// The rendered twin's worlds (needs them as `bases`: `config/scenes/s{1,2,3}.toml`),
    /// each frame one trial of a world ([`SceneConfig::trial`] from a drawn seed) with its
    /// distractors recoloured, an occluder now and then, the light and floor drawn, the
    /// camera anywhere around the target. Only the target (the world's `[brick]`, the 2×4
    /// of its colour) is labelled: every distractor is a negative. Drawn with the loop's
    /// rasteriser. A held-out set of it is the same worlds from another seed.
    Twin,
}

/// Why a data set could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The train split was asked for without base scenes.
    #[error("the train and twin splits need their worlds as bases")]
    NoBases,
    /// Rendering failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// A base world's trial could not be drawn.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// Writing a file failed.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The OS or encoder error.
        message: String,
    },
}

/// One rendered, labelled frame.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The scene's name (a shipped scene's, or `held-out-N`).
    pub scene: String,
    /// Camera elevation over the brick, degrees.
    pub elevation_deg: f64,
    /// Camera azimuth around the brick, degrees.
    pub azimuth_deg: f64,
    /// The frame, RGB8 without row padding.
    pub rgb: Vec<u8>,
    /// The brick's pixels and boxes in this frame.
    pub label: FrameLabel,
}

impl Sample {
    /// The labelled box `[x0, y0, x1, y1]` (frame pixels), when the brick is visible enough
    /// ([`MIN_VISIBLE`]) and at least 2 px on each side.
    pub fn labelled_box(&self) -> Option<[f32; 4]> {
        self.label
            .visible_box
            .filter(|b| b[2] - b[0] >= 2.0 && b[3] - b[1] >= 2.0)
            .filter(|_| self.label.visible_fraction() >= MIN_VISIBLE)
    }
}

/// An endless, seeded stream of samples of one split.
#[derive(Debug)]
pub struct Samples {
    split: Split,
    bases: Vec<SceneConfig>,
    rng: Pcg64Mcg,
    resolution: Resolution,
    index: usize,
}

impl Samples {
    /// The samples of `split` from `seed`; `bases` are the shipped scenes (train split only).
    pub fn new(
        split: Split,
        bases: Vec<SceneConfig>,
        seed: u64,
        resolution: Resolution,
    ) -> Result<Self, DatasetError> {
        if split != Split::HeldOut && bases.is_empty() {
            return Err(DatasetError::NoBases);
        }
        Ok(Samples {
            split,
            bases,
            rng: Pcg64Mcg::seed_from_u64(seed),
            resolution,
            index: 0,
        })
    }

    fn draw(&mut self) -> Result<Sample, DatasetError> {
        let (scene, e, a, pose) = match self.split {
            Split::Train => train_view(&mut self.rng, &self.bases)?,
            Split::HeldOut => held_out_view(&mut self.rng, &self.bases, self.index)?,
            Split::Twin => twin_view(&mut self.rng, &self.bases)?,
        };
        // The brick data sets use the reference ray caster: it draws today's frames bit for
        // bit, and the shipped brick model's training set and the Ultralytics fixtures'
        // held-out frames are those. The twin's frames are the loop's: the rasteriser.
        let kind = match self.split {
            Split::Twin => RendererKind::Raster,
            Split::Train | Split::HeldOut => RendererKind::Reference,
        };
        let mut renderer = Renderer::with_kind(&scene, self.resolution, kind)?;
        let mut rgb = vec![0u8; self.resolution.pixels() * 3];
        let label = renderer.render_rgb_into(&mut rgb, &pose)?;
        self.index += 1;
        Ok(Sample {
            scene: scene.name,
            elevation_deg: e,
            azimuth_deg: a,
            rgb,
            label,
        })
    }
}

impl Iterator for Samples {
    type Item = Result<Sample, DatasetError>;
    fn next(&mut self) -> Option<Self::Item> {
        Some(self.draw())
    }
}

fn brick_colour(rng: &mut Pcg64Mcg) -> [u8; 3] {
    if rng.random_bool(0.7) {
        let c = PALETTE[0];
        [
            (f64::from(c[0]) + rng.random_range(-30.0..30.0)).clamp(0.0, 255.0) as u8,
            (f64::from(c[1]) + rng.random_range(-15.0..25.0)).clamp(0.0, 255.0) as u8,
            (f64::from(c[2]) + rng.random_range(-8.0..25.0)).clamp(0.0, 255.0) as u8,
        ]
    } else {
        PALETTE[rng.random_range(0..PALETTE.len())]
    }
}

type View = (SceneConfig, f64, f64, nalgebra::Isometry3<f64>);

/// How random box obstacles are scattered around the brick: how many, how far and how large
/// (both in stud pitches).
struct Scatter {
    count: std::ops::Range<i32>,
    distance: std::ops::Range<f64>,
    size: [std::ops::Range<f64>; 3],
}

/// Adds `how.count` random boxes standing on the ground around the brick, each at a random
/// bearing and distance, of a random size and colour. The draws come in a fixed order
/// (count, then per box: bearing, distance, size x y z, colour), which the training set's
/// frames depend on: the same seed must keep giving the same frames.
fn scatter_obstacles(rng: &mut Pcg64Mcg, s: &mut SceneConfig, p: f64, how: &Scatter) {
    for _ in 0..rng.random_range(how.count.clone()) {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let d = rng.random_range(how.distance.clone()) * p;
        let size = how.size.clone().map(|r| rng.random_range(r) * p);
        let b = s.brick.position;
        s.obstacles.push(ObstacleConfig {
            centre: [
                b[0] + d * a.cos(),
                b[1] + d * a.sin(),
                s.ground_height() + size[2] / 2.0,
            ],
            size,
            colour: [rng.random(), rng.random(), rng.random()],
        });
    }
}

/// The ranges a scene's ground and light are drawn from ([`shade`]).
struct Shading {
    /// The checker's darker colour, as a fraction of the ground's.
    dark: std::ops::Range<f64>,
    /// The chance that the ground is checkered.
    checkered: f64,
    /// The checker's squares, in stud pitches.
    checker: std::ops::Range<f64>,
    /// The light's elevation, radians (its azimuth is anywhere).
    elevation: std::ops::Range<f64>,
    /// Ambient light.
    ambient: std::ops::Range<f64>,
    /// Diffuse light.
    diffuse: std::ops::Range<f64>,
}

/// Draws the ground's darker colour and checker, then the light's direction and strength.
/// The draws come in that fixed order, which the data sets' frames depend on.
fn shade(rng: &mut Pcg64Mcg, s: &mut SceneConfig, p: f64, how: &Shading) {
    let dark = rng.random_range(how.dark.clone());
    s.ground.colour2 = s.ground.colour.map(|c| (f64::from(c) * dark) as u8);
    s.ground.checker = if rng.random_bool(how.checkered) {
        rng.random_range(how.checker.clone()) * p
    } else {
        0.0
    };
    let la: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let le: f64 = rng.random_range(how.elevation.clone());
    s.lighting.direction = [le.cos() * la.cos(), le.cos() * la.sin(), le.sin()];
    s.lighting.ambient = rng.random_range(how.ambient.clone());
    s.lighting.diffuse = rng.random_range(how.diffuse.clone());
}

/// The ranges a camera is placed from ([`aim`]).
struct Aim {
    /// Elevation over the brick, degrees (the azimuth is anywhere).
    elevation_deg: std::ops::Range<f64>,
    /// Distance from the brick, in scene radii.
    distance: std::ops::Range<f64>,
    /// How far from the brick it aims (90 % of the time; else 1.2), in distances.
    near: f64,
    /// The aim's vertical offset, as a fraction of its horizontal one.
    vertical: f64,
}

/// A camera on a jittered hemisphere around the scene's brick, aimed near it: its elevation
/// and azimuth (radians), its eye and its pose. The draws come in a fixed order, which the
/// data sets' frames depend on.
fn aim(
    rng: &mut Pcg64Mcg,
    s: &SceneConfig,
    how: &Aim,
) -> Result<(f64, f64, Point3<f64>, nalgebra::Isometry3<f64>), RenderError> {
    let e: f64 = rng.random_range(how.elevation_deg.clone()).to_radians();
    let a: f64 = rng.random_range(0.0f64..360.0).to_radians();
    let r = s.radius * rng.random_range(how.distance.clone());
    let c = Point3::from(s.brick.position);
    let dir = Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
    let eye = c + dir * r;
    let spread = if rng.random_bool(0.1) { 1.2 } else { how.near };
    let off = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-how.vertical..how.vertical),
    ) * (r * spread);
    let up = Vector3::z() - Vector3::new(a.cos(), a.sin(), 0.0) * 1e-3;
    Ok((e, a, eye, look_at(&eye, &(c + off), &up)?))
}

/// A shipped scene, randomised, and a camera near it (the draw order is the one the shipped
/// model's training set was made with: the same seed gives the same frames).
fn train_view(rng: &mut Pcg64Mcg, bases: &[SceneConfig]) -> Result<View, DatasetError> {
    let k = rng.random_range(0..bases.len());
    let mut s = bases[k].clone();
    let p = s.brick.stud_pitch;
    s.brick.colour = brick_colour(rng);
    // Keep the scene's obstacle half of the time, add up to two random ones.
    if rng.random_bool(0.5) {
        s.obstacles.clear();
    }
    scatter_obstacles(
        rng,
        &mut s,
        p,
        &Scatter {
            count: 0..3,
            distance: 5.0..30.0,
            size: [2.0..20.0, 1.0..20.0, 2.0..12.0],
        },
    );
    let g = rng.random_range(90.0..210.0);
    s.ground.colour = [
        (g + rng.random_range(-20.0..20.0)) as u8,
        (g + rng.random_range(-20.0..20.0)) as u8,
        (g + rng.random_range(-20.0..20.0)) as u8,
    ];
    shade(
        rng,
        &mut s,
        p,
        &Shading {
            dark: 0.7..1.0,
            checkered: 0.5,
            checker: 3.0..40.0,
            elevation: 0.3..1.5,
            ambient: 0.2..0.55,
            diffuse: 0.4..0.9,
        },
    );
    let bgv: f64 = rng.random_range(120.0..240.0);
    s.lighting.background = [
        bgv as u8,
        (bgv * 1.03).min(255.0) as u8,
        (bgv * 1.08).min(255.0) as u8,
    ];
    // Camera: on a jittered hemisphere, aimed near the brick; a third of the time an
    // obstacle on the line of sight.
    let how = Aim {
        elevation_deg: 0.0..90.0,
        distance: 0.75..1.3,
        near: 0.42,
        vertical: 0.75,
    };
    noisy_view(rng, s, &how, 0.33)
}

/// Draws the frame's noise, then a camera ([`aim`]), then with probability `occluded` an
/// obstacle on its line of sight ([`occlude`]), in that order (the data sets' frames depend
/// on it).
fn noisy_view(
    rng: &mut Pcg64Mcg,
    mut s: SceneConfig,
    how: &Aim,
    occluded: f64,
) -> Result<View, DatasetError> {
    s.noise.rgb_sigma = rng.random_range(0.0..5.0);
    s.noise.seed = rng.random();
    let (e, a, eye, pose) = aim(rng, &s, how)?;
    if rng.random_bool(occluded) {
        let p = s.brick.stud_pitch;
        occlude(rng, &mut s, &eye, p);
    }
    Ok((s, e.to_degrees(), a.to_degrees(), pose))
}

/// The colours a twin's distractors are drawn from: LEGO's common ones, the target's red
/// among them (a red brick of another size is the hardest negative).
const TWIN_PALETTE: [[u8; 3]; 8] = [
    [201, 26, 9],
    [0, 85, 191],
    [242, 205, 55],
    [35, 120, 65],
    [240, 240, 240],
    [27, 42, 52],
    [160, 165, 169],
    [254, 138, 24],
];

/// One trial of a twin world, recoloured and relit, and a camera anywhere around the
/// target (see [`Split::Twin`]). The target keeps its colour (a little shaded), so the
/// detector learns that colour and that size; a distractor that is a 2×4 never takes it.
fn twin_view(rng: &mut Pcg64Mcg, bases: &[SceneConfig]) -> Result<View, DatasetError> {
    let k = rng.random_range(0..bases.len());
    let trial: u64 = rng.random();
    let mut s = bases[k].trial(trial)?;
    let target = s.brick.colour;
    s.brick.colour =
        target.map(|c| (f64::from(c) * rng.random_range(0.85..1.1)).clamp(0.0, 255.0) as u8);
    for d in &mut s.distractors {
        if rng.random_bool(0.5) {
            d.colour = TWIN_PALETTE[rng.random_range(0..TWIN_PALETTE.len())];
        }
        let long = (d.studs[0].min(d.studs[1]), d.studs[0].max(d.studs[1])) == (2, 4);
        if long && d.colour == target {
            d.colour = TWIN_PALETTE[rng.random_range(1..TWIN_PALETTE.len())];
        }
    }
    for b in &mut s.boxes {
        if rng.random_bool(0.3) {
            b.colour = [rng.random(), rng.random(), rng.random()];
        }
    }
    let g = rng.random_range(0.75..1.25);
    s.ground.colour = s
        .ground
        .colour
        .map(|c| (f64::from(c) * g).clamp(0.0, 255.0) as u8);
    s.ground.colour2 = s
        .ground
        .colour2
        .map(|c| (f64::from(c) * g).clamp(0.0, 255.0) as u8);
    let la: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let le: f64 = rng.random_range(0.35f64..1.5);
    s.lighting.direction = [le.cos() * la.cos(), le.cos() * la.sin(), le.sin()];
    s.lighting.ambient = rng.random_range(0.2..0.55);
    s.lighting.diffuse = rng.random_range(0.45..1.0);
    s.lighting.specular *= rng.random_range(0.5..1.3);
    // The loop's cameras are on the hemisphere and aimed at the target; the data set's
    // are around it (nearer and farther, a little off aim) so that the detector does not
    // learn the grid. A quarter of the time, an obstacle on the line of sight.
    let how = Aim {
        elevation_deg: 0.0..90.0,
        distance: 0.8..1.2,
        near: 0.3,
        vertical: 0.75,
    };
    noisy_view(rng, s, &how, 0.25)
}

/// Adds an obstacle standing on the ground on the line of sight from `eye` to the brick,
/// shifted sideways so that it hides anything from none to all of the brick. The draws come
/// in a fixed order (where along the line, width, shift, top, colour), which the data sets'
/// frames depend on.
fn occlude(rng: &mut Pcg64Mcg, s: &mut SceneConfig, eye: &Point3<f64>, p: f64) {
    let (c, eye) = (Point3::from(s.brick.position), *eye);
    let f = rng.random_range(0.15..0.6);
    let mid = c + (eye - c) * f;
    let side = (eye - c).cross(&Vector3::z());
    let side = if side.norm() > 1e-9 {
        side.normalize()
    } else {
        Vector3::x()
    };
    let width = rng.random_range(3.0..12.0) * p;
    let shift = rng.random_range(-1.0..1.0) * (width / 2.0 + 1.5 * p);
    let centre = mid + side * shift;
    let top = centre.z + rng.random_range(-2.0..2.0) * p;
    let bottom = s.ground_height();
    if top > bottom + p {
        let sz = [width, width, top - bottom];
        s.obstacles.push(ObstacleConfig {
            centre: [centre.x, centre.y, (top + bottom) / 2.0],
            size: sz,
            colour: [rng.random(), rng.random(), rng.random()],
        });
    }
}

/// A made-up scene: its own radius, brick place and size, obstacles, ground, light and
/// background; a camera at a random off-grid pose. `template` only lends the camera model
/// when given (else the built-in S1-like template is used).
fn held_out_view(
    rng: &mut Pcg64Mcg,
    template: &[SceneConfig],
    index: usize,
) -> Result<View, DatasetError> {
    let mut s = match template.first() {
        Some(t) => t.clone(),
        None => SceneConfig::from_toml_str(TEMPLATE, "held-out template")
            .map_err(|e| RenderError::Pose(e.to_string()))?,
    };
    s.name = format!("held-out-{index}");
    // Only the template's camera model survives: a world's objects would not fit the
    // brick moved below.
    s.distractors.clear();
    s.boxes.clear();
    s.description = "made-up scene for held-out evaluation".into();
    // Radii between and around the shipped ones (0.375 and 3).
    s.radius = rng.random_range(0.5f64..2.5);
    // The brick spans 25-60 px at 640x480 from the hemisphere (the shipped scenes: ~40).
    let p = s.radius * rng.random_range(0.028..0.06);
    s.brick.stud_pitch = p;
    s.brick.position = [
        rng.random_range(-0.5..0.5) * s.radius,
        rng.random_range(-0.5..0.5) * s.radius,
        rng.random_range(-0.1..0.1) * s.radius,
    ];
    s.brick.colour = brick_colour(rng);
    s.ground.height = None;
    s.obstacles.clear();
    scatter_obstacles(
        rng,
        &mut s,
        p,
        &Scatter {
            count: 0..4,
            distance: 4.0..25.0,
            size: [1.5..15.0, 1.5..15.0, 1.0..10.0],
        },
    );
    s.ground.colour = [
        rng.random_range(70..230),
        rng.random_range(70..230),
        rng.random_range(70..230),
    ];
    shade(
        rng,
        &mut s,
        p,
        &Shading {
            dark: 0.6..0.95,
            checkered: 0.4,
            checker: 2.0..30.0,
            elevation: 0.25..1.55,
            ambient: 0.18..0.6,
            diffuse: 0.35..0.95,
        },
    );
    s.lighting.background = [
        rng.random_range(100..250),
        rng.random_range(100..250),
        rng.random_range(100..250),
    ];
    s.noise.rgb_sigma = rng.random_range(0.0..4.0);
    s.noise.seed = rng.random();
    s.validate(&s.name.clone())
        .map_err(|e| RenderError::Pose(e.to_string()))?;
    // Any elevation and azimuth (the grid's are multiples of 9° and 18°; a continuous draw
    // never lands on them), 0.8-1.25 radii away, aimed near the brick, 10 % aimed far off.
    let (e, a, _, pose) = aim(
        rng,
        &s,
        &Aim {
            elevation_deg: 2.0..88.0,
            distance: 0.8..1.25,
            near: 0.35,
            vertical: 0.6,
        },
    )?;
    Ok((s, e.to_degrees(), a.to_degrees(), pose))
}

/// The held-out scenes' template: only its camera, shadows and depth settings survive the
/// randomisation.
const TEMPLATE: &str = r#"
name = "held-out"
radius = 1.0
[brick]
position = [0.0, 0.0, 0.0]
colour = [201, 26, 9]
stud_pitch = 0.04
[ground]
colour = [150, 150, 150]
[lighting]
direction = [0.3, 0.2, 1.0]
ambient = 0.35
diffuse = 0.7
shadows = true
background = [200, 210, 220]
[noise]
rgb_sigma = 1.0
depth_sigma_mm = 0.0
seed = 1
[camera]
hfov_deg = 69.0
depth_scale = 0.001
"#;

/// Encodes an RGB8 frame as PNG.
pub fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| e.to_string())?;
        w.write_image_data(rgb).map_err(|e| e.to_string())?;
    }
    Ok(out)
}

/// Writes `count` samples in the Ultralytics data set layout under `dir`: `images/NNNNNN.png`,
/// `labels/NNNNNN.txt` (one `0 cx cy w h` line, normalised to the frame, when the brick is
/// labelled; empty otherwise), `data.yaml` (`path`, `train`, `val`, `names`) and `index.csv`
/// (scene, elevation, azimuth, visible fraction per frame). Returns how many are labelled.
pub fn write_yolo(dir: &Path, samples: &mut Samples, count: usize) -> Result<usize, DatasetError> {
    let io = |path: &Path, e: &dyn std::fmt::Display| DatasetError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let (images, labels) = (dir.join("images"), dir.join("labels"));
    for d in [&images, &labels] {
        std::fs::create_dir_all(d).map_err(|e| io(d, &e))?;
    }
    let Resolution { width, height } = samples.resolution;
    let index_path = dir.join("index.csv");
    let mut index = String::from("image,scene,elevation_deg,azimuth_deg,visible_fraction\n");
    let mut labelled = 0;
    for i in 0..count {
        let s = match samples.next() {
            Some(s) => s?,
            None => break,
        };
        let png_path = images.join(format!("{i:06}.png"));
        let bytes = encode_png(&s.rgb, width, height).map_err(|e| io(&png_path, &e))?;
        std::fs::write(&png_path, bytes).map_err(|e| io(&png_path, &e))?;
        let mut line = String::new();
        if let Some(b) = s.labelled_box() {
            let (w, h) = (f64::from(width), f64::from(height));
            let (x0, y0, x1, y1) = (
                f64::from(b[0]),
                f64::from(b[1]),
                f64::from(b[2]),
                f64::from(b[3]),
            );
            line = format!(
                "0 {:.6} {:.6} {:.6} {:.6}\n",
                (x0 + x1) / 2.0 / w,
                (y0 + y1) / 2.0 / h,
                (x1 - x0) / w,
                (y1 - y0) / h
            );
            labelled += 1;
        }
        let txt = labels.join(format!("{i:06}.txt"));
        std::fs::write(&txt, line).map_err(|e| io(&txt, &e))?;
        index.push_str(&format!(
            "{i:06},{},{:.2},{:.2},{:.4}\n",
            s.scene,
            s.elevation_deg,
            s.azimuth_deg,
            s.label.visible_fraction()
        ));
    }
    std::fs::write(&index_path, index).map_err(|e| io(&index_path, &e))?;
    let yaml = dir.join("data.yaml");
    let mut f = std::fs::File::create(&yaml).map_err(|e| io(&yaml, &e))?;
    let class = samples.split.class_name();
    write!(
        f,
        "# Rendered by aod-hw-mocks (render::dataset); Ultralytics data set layout.\n\
         path: .\ntrain: images\nval: images\nnames: {{0: '{class}'}}\n"
    )
    .map_err(|e| io(&yaml, &e))?;
    Ok(labelled)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    const SMALL: Resolution = Resolution {
        width: 160,
        height: 120,
    };

    #[test]
    fn the_same_seed_gives_the_same_frames() {
        let a: Vec<Sample> = Samples::new(Split::HeldOut, Vec::new(), 3, SMALL)
            .unwrap()
            .take(3)
            .map(Result::unwrap)
            .collect();
        let b: Vec<Sample> = Samples::new(Split::HeldOut, Vec::new(), 3, SMALL)
            .unwrap()
            .take(3)
            .map(Result::unwrap)
            .collect();
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.rgb, y.rgb);
            assert_eq!(x.scene, y.scene);
        }
    }

    #[test]
    fn held_out_scenes_are_none_of_the_shipped_ones() {
        let mut s = Samples::new(Split::HeldOut, Vec::new(), 5, SMALL).unwrap();
        let mut shown = 0;
        for i in 0..20 {
            let x = s.next().unwrap().unwrap();
            assert_eq!(x.scene, format!("held-out-{i}"));
            shown += usize::from(x.labelled_box().is_some());
        }
        // Most frames show the brick; some do not (aimed off, hidden).
        assert!(shown >= 10, "{shown}");
    }

    #[test]
    fn the_train_split_needs_bases() {
        assert!(matches!(
            Samples::new(Split::Train, Vec::new(), 1, SMALL),
            Err(DatasetError::NoBases)
        ));
    }

    #[test]
    fn yolo_layout_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = Samples::new(Split::HeldOut, Vec::new(), 9, SMALL).unwrap();
        let labelled = write_yolo(dir.path(), &mut s, 4).unwrap();
        let png = std::fs::read(dir.path().join("images/000003.png")).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let lines: usize = (0..4)
            .map(|i| {
                std::fs::read_to_string(dir.path().join(format!("labels/{i:06}.txt")))
                    .unwrap()
                    .lines()
                    .count()
            })
            .sum();
        assert_eq!(lines, labelled);
        let yaml = std::fs::read_to_string(dir.path().join("data.yaml")).unwrap();
        assert!(yaml.contains("names: {0: 'lego_brick'}"), "{yaml}");
    }
}
