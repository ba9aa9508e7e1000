//! The synthetic RGB-D camera: a world of LEGO bricks with studs (the target and
//! distractors), boxes (clutter, bin walls, occluders) and a textured ground plane, lit by a
//! key light (Lambert diffuse, Blinn-Phong highlights, shadows) plus ambient, with Gaussian
//! colour and depth noise.
//!
//! Two renderers draw it ([`RendererKind`]): the rasteriser (the default; polygons, a depth
//! buffer, the ground written analytically, a shadow map drawn once per renderer) and the
//! reference ray caster (every pixel's ray against every object, the crate's original
//! renderer, kept as the benchmark's baseline and as the rasteriser's ground truth). Both
//! shade and add noise with the same code, so they differ only in which surface a pixel sees
//! and whether the light reaches it. `examples/render_bench.rs` times them against each other.
//!
//! It writes straight into caller-provided buffers (the pipeline passes the loaned shared
//! memory): RGB8, row-major, 3 bytes a pixel, no row padding; depth Z16 (the camera-frame
//! `z` in units of [`FrameGeometry::depth_scale`] metres, 0 where a ray hits nothing, as on a
//! RealSense). The pinhole model is OpenCV's: pixel `(u, v)` (integer coordinates at pixel
//! centres) sees the camera-frame direction `((u − cx)/fx, (v − cy)/fy, 1)`, camera z forward,
//! x right, y down. Poses are camera-to-base.
//!
//! ```
//! use aod_hw_mocks::render::{Renderer, Resolution, SceneConfig, look_at_brick};
//! let scene = SceneConfig::from_toml_str(r#"
//!     name = "demo"
//!     radius = 0.4
//!     brick = { position = [0.0, 0.0, 0.0], stud_pitch = 0.016 }
//! "#, "demo.toml").unwrap();
//! let mut r = Renderer::new(&scene, Resolution::VGA).unwrap();
//! let (w, h) = (640, 480);
//! let mut rgb = vec![0u8; w * h * 3];
//! let mut depth = vec![0u16; w * h];
//! let pose = look_at_brick(&scene, 36.0, 36.0);
//! let label = r.render_into(&mut rgb, &mut depth, &pose).unwrap();
//! assert!(label.visible_pixels > 0);
//! // The brick is in the middle of the picture, 0.4 m away.
//! let z = depth[240 * w + 320] as f64 * 0.001;
//! assert!((z - 0.4).abs() < 0.02, "{z}");
//! ```
//!
//! **Every run a trial.** A scene's `[randomise]` table ([`RandomiseConfig`]) says how much
//! each trial moves the world: the distractors' and boxes' places (± metres), every brick's
//! and box's yaw (± degrees), the key light's direction (a cone) and intensity (± relative).
//! [`SceneConfig::trial`] draws one trial from a seed (the same seed, the same world; no two
//! objects overlap); [`SyntheticCamera::with_trial_seed`] (or [`Renderer::set_trial_seed`])
//! makes the camera's noise a draw from (trial seed, step) too. Without the table and the
//! seed, every run renders the file's world with the scene's noise, as before.
//!
//! ```
//! use aod_hw_mocks::render::{Resolution, SceneConfig, SyntheticCamera};
//! let world = SceneConfig::from_toml_str(r#"
//!     name = "w"
//!     radius = 0.4
//!     brick = { position = [0.0, 0.0, 0.0], stud_pitch = 0.016 }
//!     [[distractors]]
//!     position = [0.08, 0.02, 0.0]
//!     studs = [2, 2]
//!     [randomise]
//!     placement_m = 0.01
//!     yaw_deg = 5.0
//!     light_direction_deg = 15.0
//!     light_intensity = 0.15
//! "#, "w.toml").unwrap();
//! let run = 42; // one trial per run
//! let trial = world.trial(run).unwrap();
//! assert_eq!(trial, world.trial(run).unwrap());
//! let camera = SyntheticCamera::new(&trial, Resolution::VGA).unwrap().with_trial_seed(run);
//! assert_eq!(camera.renderer().trial_seed(), Some(run));
//! ```

mod camera;
pub mod dataset;
mod raster;
mod reference;
mod scene;
mod world;

pub use camera::{RenderSourceConfig, SyntheticCamera};

pub use scene::{
    BoxConfig, BrickConfig, CameraConfig, DistractorConfig, GroundConfig, GroundTexture,
    LightingConfig, MAX_STUDS, NoiseConfig, ObstacleConfig, REACH, RandomiseConfig, SceneConfig,
    SceneError, TRIAL_ATTEMPTS,
};

use aod_stages::stage::capture::{FrameGeometry, Intrinsics};
use nalgebra::{Isometry3, Point3, Vector3};

/// Why a frame could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The requested resolution is outside what the renderer supports.
    #[error("unsupported resolution {width}x{height}: each side must be within 16..=4096")]
    Resolution {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
    },
    /// A caller buffer has the wrong length for the resolution.
    #[error("{buffer} buffer has {got} elements, a {width}x{height} frame needs {need}")]
    BufferSize {
        /// Which buffer (`rgb` or `depth`).
        buffer: &'static str,
        /// Its length.
        got: usize,
        /// The length needed.
        need: usize,
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
    },
    /// The pose has a non-finite entry or could not be built.
    #[error("camera pose: {0}")]
    Pose(String),
    /// The scene did not validate.
    #[error(transparent)]
    Scene(#[from] SceneError),
}

/// Image size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Resolution {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

impl Resolution {
    /// 640×480.
    pub const VGA: Resolution = Resolution {
        width: 640,
        height: 480,
    };
    /// 1280×720.
    pub const HD: Resolution = Resolution {
        width: 1280,
        height: 720,
    };

    /// Number of pixels.
    pub fn pixels(self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// What a rendered frame shows of the brick: the ground truth for labels and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameLabel {
    /// Pixels where the brick is the nearest surface.
    pub visible_pixels: u32,
    /// Pixels the brick would cover with every obstacle removed.
    pub total_pixels: u32,
    /// Box `[x0, y0, x1, y1]` (pixel edges) of the brick's unoccluded projection.
    pub full_box: Option<[f32; 4]>,
    /// Box of the pixels where the brick is visible.
    pub visible_box: Option<[f32; 4]>,
}

impl FrameLabel {
    /// Visible share of the brick's projection, 0 when it is out of view.
    pub fn visible_fraction(&self) -> f64 {
        if self.total_pixels == 0 {
            0.0
        } else {
            f64::from(self.visible_pixels) / f64::from(self.total_pixels)
        }
    }
}

/// Which algorithm draws the frames; both draw the same world from the same pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub enum RendererKind {
    /// Convex polygons, a depth buffer and a shadow map ([`raster`](self) module docs): the
    /// default, its cost nearly independent of the number of objects.
    #[default]
    Raster,
    /// The per-pixel ray caster this crate used before: every ray against every object,
    /// a shadow ray per lit pixel. The benchmark's baseline and the rasteriser's ground truth.
    Reference,
}

/// The camera's projection for one resolution (what both renderers need of it).
#[derive(Debug, Clone, Copy)]
pub(crate) struct View {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Where a frame's depth goes: `u16` values, little-endian Z16 bytes, or nowhere.
pub(crate) trait DepthOut {
    /// Pixel `i`'s depth.
    fn put(&mut self, i: usize, z: u16);
    /// The depths of pixels `i..i + z.len()` (a row).
    fn put_row(&mut self, i: usize, z: &[u16]);
}

/// Depth into a `u16` buffer (checked to be a frame's length).
pub(crate) struct DepthU16<'a>(&'a mut [u16]);
/// Depth into little-endian Z16 bytes (2 a pixel).
pub(crate) struct DepthLe<'a>(&'a mut [u8]);
/// No depth (colour only).
pub(crate) struct NoDepth;

impl DepthOut for DepthU16<'_> {
    #[inline(always)]
    fn put(&mut self, i: usize, z: u16) {
        if let Some(d) = self.0.get_mut(i) {
            *d = z;
        }
    }
    #[inline(always)]
    fn put_row(&mut self, i: usize, z: &[u16]) {
        if let Some(d) = self.0.get_mut(i..i + z.len()) {
            d.copy_from_slice(z);
        }
    }
}

impl DepthOut for DepthLe<'_> {
    #[inline(always)]
    fn put(&mut self, i: usize, z: u16) {
        if let Some(d) = self.0.get_mut(2 * i..2 * i + 2) {
            d.copy_from_slice(&z.to_le_bytes());
        }
    }
    #[inline(always)]
    fn put_row(&mut self, i: usize, z: &[u16]) {
        if let Some(d) = self.0.get_mut(2 * i..2 * (i + z.len())) {
            for (b, z) in d.chunks_exact_mut(2).zip(z) {
                b.copy_from_slice(&z.to_le_bytes());
            }
        }
    }
}

impl DepthOut for NoDepth {
    #[inline(always)]
    fn put(&mut self, _: usize, _: u16) {}
    #[inline(always)]
    fn put_row(&mut self, _: usize, _: &[u16]) {}
}

/// Where a renderer writes a frame's pixels: colour and depth noise, clamping, the Z16
/// conversion, shared by both renderers (so they differ only in what a pixel sees).
pub(crate) struct Out<'a, 'n, D: DepthOut> {
    pub rgb: &'a mut [u8],
    pub depth: D,
    /// The reference's per-pixel walk through the noise table (today's noise, bit for bit).
    noise: world::NoiseWalk<'n>,
    /// The rasteriser's noise: a window of the noise table per row.
    pub rows: world::RowNoiseFrame<'n>,
    rgb_sigma: f32,
    depth_sigma: f32,
    pub depth_k: f32,
}

impl<D: DepthOut> Out<'_, '_, D> {
    /// Pixel `i` sees colour `c` at camera depth `z` (metres), the way today's renderer
    /// wrote a pixel, bit for bit: the `f32` noise added before the truncation, depth
    /// rounded by `round` (the reference's).
    #[inline(always)]
    pub fn hit_exact(&mut self, i: usize, mut c: [f32; 3], z: f32) {
        if self.rgb_sigma > 0.0 {
            for ch in &mut c {
                *ch += self.noise.next_exact() * self.rgb_sigma;
            }
        }
        if let Some(px) = self.rgb.get_mut(3 * i..3 * i + 3) {
            px[0] = c[0].clamp(0.0, 255.0) as u8;
            px[1] = c[1].clamp(0.0, 255.0) as u8;
            px[2] = c[2].clamp(0.0, 255.0) as u8;
        }
        let mut z = z * self.depth_k;
        if self.depth_sigma > 0.0 {
            z += self.noise.next_exact() * self.depth_sigma;
        }
        let z = z.round();
        self.depth
            .put(i, if z > 65535.0 { 0 } else { z.max(0.0) as u16 });
    }

    /// Pixel `i` sees nothing: the background colour, depth 0.
    #[inline(always)]
    pub fn miss(&mut self, i: usize, background: [u8; 3]) {
        if let Some(px) = self.rgb.get_mut(3 * i..3 * i + 3) {
            px.copy_from_slice(&background);
        }
        self.depth.put(i, 0);
    }
}

#[derive(Debug, Clone)]
enum Engine {
    Raster(Box<raster::Raster>),
    Reference(reference::Caster),
}

/// The renderer for one scene at one resolution.
#[derive(Debug, Clone)]
pub struct Renderer {
    scene: SceneConfig,
    camera: FrameGeometry,
    world: world::World,
    engine: Engine,
    frame: u64,
    /// The trial's seed ([`Renderer::set_trial_seed`]): mixed into every frame's noise.
    trial: Option<u64>,
    noise_table: world::NoiseTable,
    row_noise: world::RowNoise,
}

/// A camera-to-base pose at `eye` looking at `target`, OpenCV axes (z forward, x right,
/// y down), with image "up" as close to `up` as possible (`aod_stages::pose::look_at`; where
/// `up` is parallel to the view direction, world +x stands in for it).
pub fn look_at(
    eye: &Point3<f64>,
    target: &Point3<f64>,
    up: &Vector3<f64>,
) -> Result<Isometry3<f64>, RenderError> {
    aod_stages::pose::look_at(&eye.coords, &(target - eye), up, &Vector3::x())
        .map_err(|e| RenderError::Pose(e.to_string()))
}

/// The camera pose on the scene's hemisphere at elevation `e` and azimuth `a` (degrees),
/// facing the brick, image up towards world +z (`aod_stages::pose`, whose rule at the pole
/// keeps the orientation of the cell's column).
pub fn look_at_brick(scene: &SceneConfig, elevation_deg: f64, azimuth_deg: f64) -> Isometry3<f64> {
    let c = Vector3::from(scene.brick.position);
    let (e, a) = (elevation_deg.to_radians(), azimuth_deg.to_radians());
    let dir = Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
    let rising = Vector3::new(-e.sin() * a.cos(), -e.sin() * a.sin(), e.cos());
    // Finite inputs from a validated scene always give a pose; identity only for NaN angles.
    aod_stages::pose::look_at(&(c + dir * scene.radius), &-dir, &Vector3::z(), &rising)
        .unwrap_or_else(|_| Isometry3::identity())
}

impl Renderer {
    /// A renderer for a validated scene at a resolution (the rasteriser).
    pub fn new(scene: &SceneConfig, resolution: Resolution) -> Result<Self, RenderError> {
        Self::with_kind(scene, resolution, RendererKind::Raster)
    }

    /// A renderer of a given kind (the reference ray caster for comparisons).
    ///
    /// ```
    /// use aod_hw_mocks::render::{Renderer, RendererKind, Resolution, SceneConfig, look_at_brick};
    /// let s = SceneConfig::from_toml_str(
    ///     "name = 'd'\nradius = 0.4\nbrick = { position = [0.0, 0.0, 0.0], stud_pitch = 0.016 }\n",
    ///     "d.toml",
    /// ).unwrap();
    /// let res = Resolution { width: 64, height: 48 };
    /// let pose = look_at_brick(&s, 45.0, 30.0);
    /// let (mut rgb, mut depth) = (vec![0u8; 64 * 48 * 3], vec![0u16; 64 * 48]);
    /// let mut labels = Vec::new();
    /// for kind in [RendererKind::Reference, RendererKind::Raster] {
    ///     let mut r = Renderer::with_kind(&s, res, kind).unwrap();
    ///     labels.push(r.render_into(&mut rgb, &mut depth, &pose).unwrap());
    /// }
    /// // Both see the brick over nearly the same pixels.
    /// let (a, b) = (labels[0].visible_pixels as i64, labels[1].visible_pixels as i64);
    /// assert!(a > 0 && (a - b).abs() <= a / 10 + 2, "{a} {b}");
    /// ```
    pub fn with_kind(
        scene: &SceneConfig,
        resolution: Resolution,
        kind: RendererKind,
    ) -> Result<Self, RenderError> {
        let Resolution { width, height } = resolution;
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(RenderError::Resolution { width, height });
        }
        scene.validate(&scene.name)?;
        let intrinsics =
            Intrinsics::from_hfov(resolution.width, resolution.height, scene.camera.hfov_deg);
        let camera = FrameGeometry {
            width: resolution.width,
            height: resolution.height,
            depth_scale: scene.camera.depth_scale,
            intrinsics,
        };
        let view = View {
            width: width as usize,
            height: height as usize,
            fx: intrinsics.fx,
            fy: intrinsics.fy,
            cx: intrinsics.cx,
            cy: intrinsics.cy,
        };
        let world = world::World::new(scene);
        let noise_table = world::NoiseTable::new(scene.noise.seed);
        let engine = match kind {
            RendererKind::Raster => Engine::Raster(Box::new(raster::Raster::new(&world, &view))),
            RendererKind::Reference => Engine::Reference(reference::Caster::new(&view)),
        };
        Ok(Renderer {
            world,
            engine,
            scene: scene.clone(),
            camera,
            frame: 0,
            trial: None,
            row_noise: world::RowNoise::new(&noise_table, scene.noise.rgb_sigma),
            noise_table,
        })
    }

    /// Which algorithm this renderer runs.
    pub fn kind(&self) -> RendererKind {
        match self.engine {
            Engine::Raster(_) => RendererKind::Raster,
            Engine::Reference(_) => RendererKind::Reference,
        }
    }

    /// The size, intrinsics and depth unit of every frame of this renderer (what goes into
    /// the frame header).
    pub fn geometry(&self) -> FrameGeometry {
        self.camera
    }

    /// The scene.
    pub fn scene(&self) -> &SceneConfig {
        &self.scene
    }

    /// Sets the index of the next frame (it seeds that frame's noise: `seed + index`).
    pub fn set_frame_index(&mut self, index: u64) {
        self.frame = index;
    }

    /// Makes every later frame's noise a draw from `(seed, frame index)` as well as the
    /// scene's `noise.seed` (`None`: the scene's seed alone, as before): two trials of one
    /// world see different noise, one trial sees the same noise at the same step.
    pub fn set_trial_seed(&mut self, seed: Option<u64>) {
        self.trial = seed;
    }

    /// The trial seed set by [`Renderer::set_trial_seed`].
    pub fn trial_seed(&self) -> Option<u64> {
        self.trial
    }

    /// Renders RGB8 and Z16 depth from a camera-to-base pose into the given buffers
    /// (`rgb`: width·height·3 bytes, `depth`: width·height values).
    pub fn render_into(
        &mut self,
        rgb: &mut [u8],
        depth: &mut [u16],
        pose: &Isometry3<f64>,
    ) -> Result<FrameLabel, RenderError> {
        self.check("depth", depth.len(), 1)?;
        self.render_with(rgb, pose, DepthU16(depth))
    }

    /// As [`Renderer::render_into`], with depth as little-endian Z16 bytes (2 per pixel),
    /// the layout of a shared-memory frame payload.
    pub fn render_into_bytes(
        &mut self,
        rgb: &mut [u8],
        depth_le: &mut [u8],
        pose: &Isometry3<f64>,
    ) -> Result<FrameLabel, RenderError> {
        self.check("depth", depth_le.len(), 2)?;
        self.render_with(rgb, pose, DepthLe(depth_le))
    }

    /// Renders colour only.
    pub fn render_rgb_into(
        &mut self,
        rgb: &mut [u8],
        pose: &Isometry3<f64>,
    ) -> Result<FrameLabel, RenderError> {
        self.render_with(rgb, pose, NoDepth)
    }

    fn check(&self, buffer: &'static str, got: usize, per_pixel: usize) -> Result<(), RenderError> {
        let need = self.camera.width as usize * self.camera.height as usize * per_pixel;
        if got != need {
            return Err(RenderError::BufferSize {
                buffer,
                got,
                need,
                width: self.camera.width,
                height: self.camera.height,
            });
        }
        Ok(())
    }

    fn render_with(
        &mut self,
        rgb: &mut [u8],
        pose: &Isometry3<f64>,
        depth: impl DepthOut,
    ) -> Result<FrameLabel, RenderError> {
        self.check("rgb", rgb.len(), 3)?;
        let m = pose.to_homogeneous();
        if !m.iter().all(|v| v.is_finite()) {
            return Err(RenderError::Pose("not finite".into()));
        }
        let b = self.scene.brick.position;
        let t = pose.translation.vector;
        let o = [
            (t.x - b[0]) as f32,
            (t.y - b[1]) as f32,
            (t.z - b[2]) as f32,
        ];
        let r = pose.rotation.to_rotation_matrix();
        let r = r.matrix();
        let rm: [[f32; 3]; 3] = [
            [r[(0, 0)] as f32, r[(0, 1)] as f32, r[(0, 2)] as f32],
            [r[(1, 0)] as f32, r[(1, 1)] as f32, r[(1, 2)] as f32],
            [r[(2, 0)] as f32, r[(2, 1)] as f32, r[(2, 2)] as f32],
        ];
        let noise = self.scene.noise;
        // Today's noise without a trial; a trial's noise is its own.
        let seed = match self.trial {
            None => noise.seed,
            Some(t) => world::mix_seed(noise.seed, t),
        };
        let depth_sigma = (noise.depth_sigma_mm * 1e-3 / self.camera.depth_scale) as f32;
        let mut out = Out {
            rgb,
            depth,
            noise: self.noise_table.walk(seed, self.frame),
            rows: self
                .row_noise
                .frame(seed.wrapping_add(self.frame), depth_sigma),
            rgb_sigma: noise.rgb_sigma as f32,
            depth_sigma,
            depth_k: (1.0 / self.camera.depth_scale) as f32,
        };
        self.frame = self.frame.wrapping_add(1);
        let label = match &mut self.engine {
            Engine::Raster(r) => {
                // Nothing nearer than a thousandth of the hemisphere's radius is drawn.
                let near = (self.scene.radius * 1e-3) as f32;
                r.render(&self.world, o, rm, near, &mut out)
            }
            Engine::Reference(c) => {
                c.render(&self.world, o, rm, self.camera.width as usize, &mut out)
            }
        };
        Ok(label)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn scene() -> SceneConfig {
        SceneConfig::from_toml_str(
            r#"
name = "t"
radius = 0.4
brick = { position = [0.1, -0.2, 0.05], stud_pitch = 0.016 }
[[obstacles]]
centre = [0.1, -0.05, 0.05]
size = [0.2, 0.02, 0.2]
"#,
            "t.toml",
        )
        .unwrap()
    }

    fn render(s: &SceneConfig, res: Resolution, e: f64, a: f64) -> (Vec<u8>, Vec<u16>, FrameLabel) {
        let mut r = Renderer::new(s, res).unwrap();
        let mut rgb = vec![0; res.pixels() * 3];
        let mut depth = vec![0; res.pixels()];
        let l = r
            .render_into(&mut rgb, &mut depth, &look_at_brick(s, e, a))
            .unwrap();
        (rgb, depth, l)
    }

    #[test]
    fn look_at_is_opencv() {
        let pose = look_at(
            &Point3::new(0.0, 0.0, 0.0),
            &Point3::new(1.0, 0.0, 0.0),
            &Vector3::z(),
        )
        .unwrap();
        let r = pose.rotation;
        assert!((r * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((r * Vector3::x() - -Vector3::y()).norm() < 1e-12);
        assert!((r * Vector3::y() - -Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn depth_matches_geometry_and_intrinsics() {
        let mut s = scene();
        s.obstacles.clear();
        let res = Resolution::VGA;
        // Straight from above: the stud tops, the body top and the ground at known heights.
        let (_, depth, label) = render(&s, res, 90.0, 0.0);
        assert_eq!(label.visible_pixels, label.total_pixels);
        let r = Renderer::new(&s, res).unwrap();
        let g = r.geometry();
        let k = g.intrinsics;
        let pose = look_at_brick(&s, 90.0, 0.0);
        let w = res.width as usize;
        // Every pixel's depth, back-projected, lands on a surface of the scene.
        let p = s.brick.stud_pitch;
        let bz = s.brick.position[2];
        let heights = [bz + 0.6 * p + 0.2125 * p, bz + 0.6 * p, s.ground_height()];
        let mut n = 0;
        for v in (0..res.height as usize).step_by(7) {
            for u in (0..w).step_by(7) {
                let z = f64::from(depth[v * w + u]) * g.depth_scale;
                let cam = Point3::new(
                    (u as f64 - k.cx) / k.fx * z,
                    (v as f64 - k.cy) / k.fy * z,
                    z,
                );
                let world = pose * cam;
                let best = heights
                    .iter()
                    .map(|h| (world.z - h).abs())
                    .fold(f64::MAX, f64::min);
                assert!(best < 2e-3, "({u},{v}) z {z} world {world}");
                n += 1;
            }
        }
        assert!(n > 1000);
        // The brick's centre projects to the principal point, 0.4 m minus its height away.
        let centre = depth[(res.height as usize / 2) * w + w / 2];
        assert!(
            (f64::from(centre) * 1e-3 - (0.4 - 0.6 * p)).abs() < 2e-3,
            "{centre}"
        );
        // The projected brick box is centred and has the size the intrinsics say.
        let b = label.full_box.unwrap();
        let size = k.fx * 2.0 * p / (0.4 - 0.6 * p);
        assert!(
            (f64::from(b[2] - b[0]) - size).abs() < 3.0,
            "{b:?} vs {size}"
        );
        assert!(
            (f64::from(b[0] + b[2]) / 2.0 - k.cx - 0.5).abs() < 1.5,
            "{b:?}"
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
        /// From any viewpoint, every depth pixel back-projects (through the intrinsics and
        /// the pose) onto the ground plane or the brick.
        #[test]
        fn depth_back_projects_onto_the_scene(e in 0.0f64..90.0, a in 0.0f64..360.0, r in 0.2f64..0.8) {
            let mut s = scene();
            s.obstacles.clear();
            s.radius = r;
            let res = Resolution { width: 80, height: 60 };
            let mut ren = Renderer::new(&s, res).unwrap();
            let g = ren.geometry();
            let k = g.intrinsics;
            let pose = look_at_brick(&s, e, a);
            let mut rgb = vec![0; res.pixels() * 3];
            let mut depth = vec![0; res.pixels()];
            ren.render_into(&mut rgb, &mut depth, &pose).unwrap();
            let p = s.brick.stud_pitch;
            let b = s.brick.position;
            let gz = s.ground_height();
            let tol = 2e-3;
            for v in 0..60usize {
                for u in 0..80usize {
                    let d = depth[v * 80 + u];
                    if d == 0 {
                        continue;
                    }
                    let z = f64::from(d) * g.depth_scale;
                    let cam = Point3::new((u as f64 - k.cx) / k.fx * z, (v as f64 - k.cy) / k.fy * z, z);
                    let w = pose * cam;
                    let on_ground = (w.z - gz).abs() < tol;
                    let in_brick = (w.x - b[0]).abs() < p + tol
                        && (w.y - b[1]).abs() < p + tol
                        && w.z > b[2] - 0.6 * p - tol
                        && w.z < b[2] + 0.8125 * p + tol;
                    proptest::prop_assert!(on_ground || in_brick, "({u},{v}) z {z} -> {w}");
                }
            }
        }
    }

    #[test]
    fn the_obstacle_hides_the_brick_from_its_side() {
        let s = scene();
        // The obstacle stands at +y of the brick: low views from +y see it, not the brick.
        let (_, _, hidden) = render(&s, Resolution::VGA, 9.0, 90.0);
        assert!(hidden.total_pixels > 100);
        assert!(hidden.visible_fraction() < 0.05, "{hidden:?}");
        let (_, _, open) = render(&s, Resolution::VGA, 9.0, 270.0);
        assert_eq!(open.visible_pixels, open.total_pixels);
    }

    #[test]
    fn brick_colour_shows_and_hd_works() {
        let mut s = scene();
        s.brick.colour = [20, 200, 30];
        let res = Resolution::HD;
        let (rgb, _, label) = render(&s, res, 45.0, 0.0);
        let w = res.width as usize;
        let i = ((res.height as usize / 2) * w + w / 2) * 3;
        assert!(
            rgb[i + 1] > rgb[i] && rgb[i + 1] > rgb[i + 2],
            "{:?}",
            &rgb[i..i + 3]
        );
        assert!(label.visible_pixels > 500);
    }

    #[test]
    fn noise_is_seeded_and_bounded() {
        let mut s = scene();
        s.noise.rgb_sigma = 3.0;
        s.noise.depth_sigma_mm = 1.0;
        s.noise.seed = 7;
        let (a, da, _) = render(&s, Resolution::VGA, 30.0, 0.0);
        let (b, db, _) = render(&s, Resolution::VGA, 30.0, 0.0);
        assert_eq!(a, b);
        assert_eq!(da, db);
        s.noise.rgb_sigma = 0.0;
        s.noise.depth_sigma_mm = 0.0;
        let (c, dc, _) = render(&s, Resolution::VGA, 30.0, 0.0);
        assert_ne!(a, c);
        let mean: f64 = a
            .iter()
            .zip(&c)
            .map(|(x, y)| f64::from(*x) - f64::from(*y))
            .sum::<f64>()
            / a.len() as f64;
        assert!(mean.abs() < 0.5, "{mean}");
        let dz = da
            .iter()
            .zip(&dc)
            .map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs())
            .max();
        assert!(dz.unwrap_or(0) <= 8);
    }

    #[test]
    fn wrong_buffers_and_sizes_are_errors() {
        let s = scene();
        assert!(matches!(
            Renderer::new(
                &s,
                Resolution {
                    width: 8,
                    height: 480
                }
            ),
            Err(RenderError::Resolution { .. })
        ));
        let mut r = Renderer::new(&s, Resolution::VGA).unwrap();
        let pose = look_at_brick(&s, 30.0, 0.0);
        let mut rgb = vec![0; 640 * 480 * 3 - 1];
        let mut depth = vec![0; 640 * 480];
        let e = r
            .render_into(&mut rgb, &mut depth, &pose)
            .unwrap_err()
            .to_string();
        assert!(e.contains("rgb") && e.contains("921600"), "{e}");
        let mut rgb = vec![0; 640 * 480 * 3];
        let mut depth = vec![0; 640 * 480 + 3];
        let e = r
            .render_into(&mut rgb, &mut depth, &pose)
            .unwrap_err()
            .to_string();
        assert!(e.contains("depth"), "{e}");
        let mut bytes = vec![0; 640 * 480 * 2];
        r.render_into_bytes(&mut rgb, &mut bytes, &pose).unwrap();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod shipped {
    use super::*;
    use std::path::Path;

    #[test]
    fn shipped_scenes_load_and_show_the_brick() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes");
        let mut names = Vec::new();
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let s = SceneConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
                let mut r = Renderer::new(&s, Resolution::VGA).unwrap();
                let mut rgb = vec![0; 640 * 480 * 3];
                // The worlds' bins hide the target from half the hemisphere: from high up.
                let e = if s.distractors.is_empty() { 45.0 } else { 72.0 };
                let l = r
                    .render_rgb_into(&mut rgb, &look_at_brick(&s, e, 0.0))
                    .unwrap();
                assert!(l.visible_pixels > 200, "{}: {l:?}", path.display());
                names.push(s.name);
            }
        }
        names.sort();
        assert_eq!(
            names,
            ["s1", "s1-plain", "s2", "s2-plain", "s3", "s3-plain"]
        );
        // The plain S1's obstacle is on -y, S2's on +y, S3's on +x: low views from there are
        // blocked.
        let hidden = |name: &str, azimuth: f64| {
            let s = SceneConfig::load(&dir.join(format!("{name}.toml"))).unwrap();
            let mut r = Renderer::new(&s, Resolution::VGA).unwrap();
            let mut rgb = vec![0; 640 * 480 * 3];
            let l = r
                .render_rgb_into(&mut rgb, &look_at_brick(&s, 9.0, azimuth))
                .unwrap();
            l.visible_fraction()
        };
        assert!(hidden("s1-plain", 270.0) < 0.1 && hidden("s1-plain", 90.0) > 0.99);
        assert!(hidden("s2-plain", 90.0) < 0.1 && hidden("s2-plain", 270.0) > 0.99);
        assert!(hidden("s3-plain", 0.0) < 0.1 && hidden("s3-plain", 180.0) > 0.99);
    }

    fn load(name: &str) -> SceneConfig {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes");
        SceneConfig::load(&dir.join(name)).unwrap_or_else(|e| panic!("{e}"))
    }

    /// The rasteriser against the reference ray caster on the plain S1: the same pictures up
    /// to the studs' facets and shadow-map texels.
    #[test]
    fn the_rasteriser_agrees_with_the_reference_on_s1() {
        let s = load("s1-plain.toml");
        let res = Resolution {
            width: 320,
            height: 240,
        };
        let mut a = Renderer::with_kind(&s, res, RendererKind::Reference).unwrap();
        let mut b = Renderer::new(&s, res).unwrap();
        assert_eq!(
            (a.kind(), b.kind()),
            (RendererKind::Reference, RendererKind::Raster)
        );
        let n = res.pixels();
        let (mut rgb_a, mut d_a) = (vec![0u8; n * 3], vec![0u16; n]);
        let (mut rgb_b, mut d_b) = (vec![0u8; n * 3], vec![0u16; n]);
        for (e, az) in [(9.0, 90.0), (36.0, 0.0), (54.0, 200.0), (81.0, 300.0)] {
            let pose = look_at_brick(&s, e, az);
            a.set_frame_index(3);
            b.set_frame_index(3);
            let la = a.render_into(&mut rgb_a, &mut d_a, &pose).unwrap();
            let lb = b.render_into(&mut rgb_b, &mut d_b, &pose).unwrap();
            // Depth: within 1 % (the depth noise is 2 mm of 3 m) on 99 % of the pixels.
            let close = d_a
                .iter()
                .zip(&d_b)
                .filter(|(x, y)| {
                    (f64::from(**x) - f64::from(**y)).abs() <= (f64::from(**x) * 0.01).max(3.0)
                })
                .count();
            assert!(
                close as f64 > 0.99 * n as f64,
                "({e}, {az}): {close} of {n}"
            );
            // Colour: the mean channel differs by little (noise, texel edges).
            let mean = rgb_a
                .iter()
                .zip(&rgb_b)
                .map(|(x, y)| (f64::from(*x) - f64::from(*y)).abs())
                .sum::<f64>()
                / (3 * n) as f64;
            assert!(mean < 3.0, "({e}, {az}): mean colour difference {mean}");
            // The label: the same pixels within 3 %, the same boxes within 2 px.
            for (x, y) in [
                (la.visible_pixels, lb.visible_pixels),
                (la.total_pixels, lb.total_pixels),
            ] {
                assert!(
                    (f64::from(x) - f64::from(y)).abs() <= 0.03 * f64::from(x.max(1)) + 4.0,
                    "({e}, {az}): {la:?} vs {lb:?}"
                );
            }
            for (x, y) in [(la.full_box, lb.full_box), (la.visible_box, lb.visible_box)] {
                let (x, y) = (x.unwrap(), y.unwrap());
                for k in 0..4 {
                    assert!((x[k] - y[k]).abs() <= 2.0, "({e}, {az}): {x:?} vs {y:?}");
                }
            }
        }
    }

    /// The paper-like worlds: over the loop's 201 viewpoints the target is (90 %) visible
    /// from a few but at most 15 % of them, and more than half of them show less than half
    /// of it: the view decides whether it can be recognised.
    #[test]
    fn the_lego_worlds_show_the_target_from_a_minority_of_viewpoints() {
        for name in ["s1.toml", "s2.toml", "s3.toml"] {
            let s = load(name);
            assert!(1 + s.distractors.len() + s.boxes.len() >= 30, "{name}");
            assert_eq!(s.brick.studs, [2, 4]);
            let same_colour = s
                .distractors
                .iter()
                .filter(|d| d.colour == s.brick.colour)
                .count();
            assert!(same_colour >= 2 && s.distractors.len() >= 10, "{name}");
            let res = Resolution {
                width: 96,
                height: 72,
            };
            let mut r = Renderer::new(&s, res).unwrap();
            let mut rgb = vec![0u8; res.pixels() * 3];
            let h = aod_stages::domain::Hemisphere::new(s.radius, Vector3::from(s.brick.position))
                .unwrap();
            let (mut full, mut hidden, mut n) = (0, 0, 0);
            for cell in h.distinct_cells() {
                let pose = aod_stages::pose::camera_pose(&h, cell, &Vector3::z()).unwrap();
                let l = r.render_rgb_into(&mut rgb, &pose).unwrap();
                n += 1;
                full += usize::from(l.visible_fraction() >= 0.9);
                hidden += usize::from(l.visible_fraction() < 0.5);
            }
            assert_eq!(n, 201);
            assert!(
                full >= 5 && full * 100 <= n * 15,
                "{name}: fully visible from {full} of {n}"
            );
            assert!(hidden * 2 > n, "{name}: mostly hidden from {hidden} of {n}");
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(12))]
        /// From any viewpoint, in a world of 33 objects, every depth pixel of the rasteriser
        /// back-projects onto the ground or into an object: no pixel is nearer than the
        /// nearest surface along its ray.
        #[test]
        fn lego_depth_lands_on_a_surface(e in 2.0f64..90.0, a in 0.0f64..360.0) {
            let mut s = load("s1.toml");
            s.noise.depth_sigma_mm = 0.0;
            let res = Resolution { width: 64, height: 48 };
            let mut ren = Renderer::new(&s, res).unwrap();
            let k = ren.geometry().intrinsics;
            let pose = look_at_brick(&s, e, a);
            let mut rgb = vec![0; res.pixels() * 3];
            let mut depth = vec![0; res.pixels()];
            ren.render_into(&mut rgb, &mut depth, &pose).unwrap();
            let solids = s.solids();
            let gz = s.ground_height();
            // Depth is rounded to 1 mm; the studs are prisms inside their cylinders.
            let tol = 2e-3;
            for v in 0..48usize {
                for u in 0..64usize {
                    let d = depth[v * 64 + u];
                    if d == 0 {
                        continue;
                    }
                    let z = f64::from(d) * 1e-3;
                    let cam = Point3::new((u as f64 - k.cx) / k.fx * z, (v as f64 - k.cy) / k.fy * z, z);
                    let w = pose * cam;
                    let on_ground = (w.z - gz).abs() < tol;
                    let inside = solids.iter().any(|o| {
                        let (sn, cs) = o.yaw.sin_cos();
                        let (dx, dy) = (w.x - o.centre[0], w.y - o.centre[1]);
                        let (lx, ly) = (cs * dx + sn * dy, -sn * dx + cs * dy);
                        lx.abs() < o.half[0] + tol
                            && ly.abs() < o.half[1] + tol
                            && w.z > o.centre[2] - o.half[2] - tol
                            && w.z < o.top + tol
                    });
                    proptest::prop_assert!(on_ground || inside, "({u},{v}) z {z} -> {w}");
                }
            }
        }
    }

    #[test]
    fn bad_scenes_name_the_field() {
        let good = "name = 'x'\nradius = 0.4\nbrick = { position = [0.0, 0.0, 0.0] }\n";
        SceneConfig::from_toml_str(good, "g.toml").unwrap();
        let e = SceneConfig::from_toml_str(&format!("{good}bogus = 1\n"), "b.toml").unwrap_err();
        assert!(
            e.to_string().contains("b.toml") && e.to_string().contains("bogus"),
            "{e}"
        );
        let e = SceneConfig::from_toml_str(&good.replace("0.4", "-1.0"), "b.toml").unwrap_err();
        assert!(e.to_string().contains("`radius`"), "{e}");
        let bad_obstacle =
            format!("{good}[[obstacles]]\ncentre = [0.0, 0.0, 0.0]\nsize = [1.0, 0.0, 1.0]\n");
        let e = SceneConfig::from_toml_str(&bad_obstacle, "b.toml").unwrap_err();
        assert!(e.to_string().contains("obstacles[0].size[1]"), "{e}");
        let e = SceneConfig::from_toml_str(
            &format!("{good}[lighting]\ndirection = [0.0, 0.0, 0.0]\n"),
            "b.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("lighting.direction"), "{e}");
    }
}
