//! The synthetic RGB-D camera: a ray caster over a 2×2 LEGO brick with studs, box obstacles
//! and a ground plane, with Lambert shading, a directional light with shadows, and Gaussian
//! colour and depth noise.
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

mod camera;
pub mod dataset;
mod scene;

pub use camera::{RenderSourceConfig, SyntheticCamera};

pub use scene::{
    BrickConfig, CameraConfig, GroundConfig, LightingConfig, NoiseConfig, ObstacleConfig,
    SceneConfig, SceneError,
};

use aod_stages::stage::capture::{FrameGeometry, Intrinsics};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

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

#[derive(Debug, Clone, Copy)]
struct Aabb {
    lo: [f32; 3],
    hi: [f32; 3],
}

#[derive(Debug, Clone, Copy)]
struct Stud {
    cx: f32,
    cy: f32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Material {
    Ground,
    Obstacle(usize),
    Brick,
}

#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f32,
    normal: [f32; 3],
    material: Material,
}

/// Scene geometry in f32, relative to the brick's centre (precision).
#[derive(Debug, Clone)]
struct Geometry {
    ground_z: f32,
    obstacles: Vec<Aabb>,
    obstacle_colours: Vec<[f32; 3]>,
    body: Aabb,
    bounds: Aabb,
    studs: [Stud; 4],
    stud_r: f32,
    stud_z0: f32,
    stud_z1: f32,
    brick_colour: [f32; 3],
    ground_colours: [[f32; 3]; 2],
    checker: f32,
    background: [u8; 3],
    light: [f32; 3],
    ambient: f32,
    diffuse: f32,
    shadows: bool,
}

/// The renderer for one scene at one resolution (ray directions precomputed).
#[derive(Debug, Clone)]
pub struct Renderer {
    scene: SceneConfig,
    camera: FrameGeometry,
    rays: Vec<[f32; 3]>,
    geometry: Geometry,
    frame: u64,
    noise_table: Vec<f32>,
}

/// Entries in the Gaussian noise table (a power of two).
const NOISE_TABLE: usize = 1 << 16;

fn c3(c: [u8; 3]) -> [f32; 3] {
    [f32::from(c[0]), f32::from(c[1]), f32::from(c[2])]
}

#[inline(always)]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Ray/box slab test: the entering distance and the axis it enters through.
#[inline(always)]
fn slab(o: [f32; 3], inv: [f32; 3], b: &Aabb) -> Option<(f32, usize)> {
    let mut tnear = f32::NEG_INFINITY;
    let mut tfar = f32::INFINITY;
    let mut axis = 0;
    for k in 0..3 {
        let t1 = (b.lo[k] - o[k]) * inv[k];
        let t2 = (b.hi[k] - o[k]) * inv[k];
        let (a, c) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
        if a > tnear {
            tnear = a;
            axis = k;
        }
        if c < tfar {
            tfar = c;
        }
    }
    (tnear <= tfar && tnear > 0.0).then_some((tnear, axis))
}

fn box_normal(axis: usize, d: [f32; 3]) -> [f32; 3] {
    let mut n = [0.0; 3];
    n[axis] = if d[axis] > 0.0 { -1.0 } else { 1.0 };
    n
}

impl Geometry {
    fn new(scene: &SceneConfig) -> Self {
        let b = scene.brick.position;
        let rel = |p: [f64; 3]| {
            [
                (p[0] - b[0]) as f32,
                (p[1] - b[1]) as f32,
                (p[2] - b[2]) as f32,
            ]
        };
        let p = scene.brick.stud_pitch as f32;
        let body = Aabb {
            lo: [-p, -p, -0.6 * p],
            hi: [p, p, 0.6 * p],
        };
        let stud_z1 = 0.6 * p + 0.2125 * p;
        let bounds = Aabb {
            lo: body.lo,
            hi: [p, p, stud_z1],
        };
        let h = 0.5 * p;
        let obstacles = scene
            .obstacles
            .iter()
            .map(|o| {
                let c = rel(o.centre);
                let s = [o.size[0] as f32, o.size[1] as f32, o.size[2] as f32];
                Aabb {
                    lo: [c[0] - s[0] / 2.0, c[1] - s[1] / 2.0, c[2] - s[2] / 2.0],
                    hi: [c[0] + s[0] / 2.0, c[1] + s[1] / 2.0, c[2] + s[2] / 2.0],
                }
            })
            .collect();
        let l = scene.lighting.direction;
        let ln = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        Geometry {
            ground_z: (scene.ground_height() - b[2]) as f32,
            obstacles,
            obstacle_colours: scene.obstacles.iter().map(|o| c3(o.colour)).collect(),
            body,
            bounds,
            studs: [
                Stud { cx: -h, cy: -h },
                Stud { cx: h, cy: -h },
                Stud { cx: -h, cy: h },
                Stud { cx: h, cy: h },
            ],
            stud_r: 0.3 * p,
            stud_z0: 0.6 * p - 1e-4 * p,
            stud_z1,
            brick_colour: c3(scene.brick.colour),
            ground_colours: [c3(scene.ground.colour), c3(scene.ground.colour2)],
            checker: scene.ground.checker as f32,
            background: scene.lighting.background,
            light: [(l[0] / ln) as f32, (l[1] / ln) as f32, (l[2] / ln) as f32],
            ambient: scene.lighting.ambient as f32,
            diffuse: scene.lighting.diffuse as f32,
            shadows: scene.lighting.shadows,
        }
    }

    /// The brick (body and studs) along a ray, nearest hit.
    #[inline(always)]
    fn brick(&self, o: [f32; 3], d: [f32; 3], inv: [f32; 3], t_max: f32) -> Option<Hit> {
        let (t_bounds, _) = slab(o, inv, &self.bounds)?;
        if t_bounds >= t_max {
            return None;
        }
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        if let Some((t, axis)) = slab(o, inv, &self.body)
            && t < t_best
        {
            t_best = t;
            best = Some(Hit {
                t,
                normal: box_normal(axis, d),
                material: Material::Brick,
            });
        }
        let r2 = self.stud_r * self.stud_r;
        let a = d[0] * d[0] + d[1] * d[1];
        for s in &self.studs {
            let ox = o[0] - s.cx;
            let oy = o[1] - s.cy;
            // The top cap.
            if d[2] < 0.0 {
                let t = (self.stud_z1 - o[2]) / d[2];
                if t > 0.0 && t < t_best {
                    let x = ox + t * d[0];
                    let y = oy + t * d[1];
                    if x * x + y * y <= r2 {
                        t_best = t;
                        best = Some(Hit {
                            t,
                            normal: [0.0, 0.0, 1.0],
                            material: Material::Brick,
                        });
                    }
                }
            }
            // The side.
            if a > 1e-12 {
                let b = ox * d[0] + oy * d[1];
                let c = ox * ox + oy * oy - r2;
                let disc = b * b - a * c;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / a;
                    if t > 0.0 && t < t_best {
                        let z = o[2] + t * d[2];
                        if z >= self.stud_z0 && z <= self.stud_z1 {
                            t_best = t;
                            let x = (ox + t * d[0]) / self.stud_r;
                            let y = (oy + t * d[1]) / self.stud_r;
                            best = Some(Hit {
                                t,
                                normal: [x, y, 0.0],
                                material: Material::Brick,
                            });
                        }
                    }
                }
            }
        }
        best
    }

    /// The nearest surface other than the brick.
    #[inline(always)]
    fn scenery(&self, o: [f32; 3], d: [f32; 3], inv: [f32; 3]) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        if d[2] < 0.0 {
            let t = (self.ground_z - o[2]) / d[2];
            if t > 0.0 {
                best = Some(Hit {
                    t,
                    normal: [0.0, 0.0, 1.0],
                    material: Material::Ground,
                });
            }
        }
        for (i, b) in self.obstacles.iter().enumerate() {
            if let Some((t, axis)) = slab(o, inv, b)
                && best.is_none_or(|h| t < h.t)
            {
                best = Some(Hit {
                    t,
                    normal: box_normal(axis, d),
                    material: Material::Obstacle(i),
                });
            }
        }
        best
    }

    /// Whether anything (obstacle or brick) blocks the light from point `p`.
    #[inline(always)]
    fn in_shadow(&self, p: [f32; 3]) -> bool {
        let d = self.light;
        let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
        self.obstacles.iter().any(|b| slab(p, inv, b).is_some())
            || self.brick(p, d, inv, f32::INFINITY).is_some()
    }

    fn albedo(&self, hit: &Hit, p: [f32; 3]) -> [f32; 3] {
        match hit.material {
            Material::Brick => self.brick_colour,
            Material::Obstacle(i) => self.obstacle_colours[i],
            Material::Ground => {
                if self.checker > 0.0 {
                    let i =
                        (p[0] / self.checker).floor() as i64 + (p[1] / self.checker).floor() as i64;
                    self.ground_colours[(i & 1) as usize]
                } else {
                    self.ground_colours[0]
                }
            }
        }
    }

    fn shade(&self, hit: &Hit, o: [f32; 3], d: [f32; 3]) -> [f32; 3] {
        let p = [
            o[0] + hit.t * d[0],
            o[1] + hit.t * d[1],
            o[2] + hit.t * d[2],
        ];
        let albedo = self.albedo(hit, p);
        let n = hit.normal;
        let mut lambert = dot(n, self.light).max(0.0);
        if lambert > 0.0 && self.shadows {
            let eps = 1e-4 * (1.0 + hit.t);
            let q = [p[0] + n[0] * eps, p[1] + n[1] * eps, p[2] + n[2] * eps];
            if self.in_shadow(q) {
                lambert = 0.0;
            }
        }
        let k = self.ambient + self.diffuse * lambert;
        let mut c = [albedo[0] * k, albedo[1] * k, albedo[2] * k];
        if hit.material == Material::Brick && lambert > 0.0 {
            // Plastic highlight (Blinn-Phong).
            let dl = dot(d, d).sqrt();
            let hv = [
                self.light[0] - d[0] / dl,
                self.light[1] - d[1] / dl,
                self.light[2] - d[2] / dl,
            ];
            let hl = dot(hv, hv).sqrt().max(1e-6);
            let s = (dot(n, hv) / hl).max(0.0).powi(32) * 90.0;
            c = [c[0] + s, c[1] + s, c[2] + s];
        }
        c
    }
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
    /// A renderer for a validated scene at a resolution.
    pub fn new(scene: &SceneConfig, resolution: Resolution) -> Result<Self, RenderError> {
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
        let mut rays = Vec::with_capacity(resolution.pixels());
        for v in 0..height {
            for u in 0..width {
                rays.push([
                    ((f64::from(u) - intrinsics.cx) / intrinsics.fx) as f32,
                    ((f64::from(v) - intrinsics.cy) / intrinsics.fy) as f32,
                    1.0,
                ]);
            }
        }
        Ok(Renderer {
            geometry: Geometry::new(scene),
            scene: scene.clone(),
            camera,
            rays,
            frame: 0,
            noise_table: {
                let mut rng = Pcg64Mcg::seed_from_u64(scene.noise.seed ^ 0x006e_6f69_7365);
                (0..NOISE_TABLE)
                    .map(|_| StandardNormal.sample(&mut rng))
                    .collect()
            },
        })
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

    /// Renders RGB8 and Z16 depth from a camera-to-base pose into the given buffers
    /// (`rgb`: width·height·3 bytes, `depth`: width·height values).
    pub fn render_into(
        &mut self,
        rgb: &mut [u8],
        depth: &mut [u16],
        pose: &Isometry3<f64>,
    ) -> Result<FrameLabel, RenderError> {
        self.check("depth", depth.len(), 1)?;
        self.render_with(rgb, pose, |i, z| depth[i] = z)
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
        self.render_with(rgb, pose, |i, z| {
            depth_le[2 * i..2 * i + 2].copy_from_slice(&z.to_le_bytes())
        })
    }

    /// Renders colour only.
    pub fn render_rgb_into(
        &mut self,
        rgb: &mut [u8],
        pose: &Isometry3<f64>,
    ) -> Result<FrameLabel, RenderError> {
        self.render_with(rgb, pose, |_, _| {})
    }

    fn check(&self, buffer: &'static str, got: usize, per_pixel: usize) -> Result<(), RenderError> {
        let need = self.rays.len() * per_pixel;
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
        mut write_depth: impl FnMut(usize, u16),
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
        let g = &self.geometry;
        let noise = self.scene.noise;
        // Noise: a table of standard normal samples (drawn once from the seed), read from a
        // per-frame random offset with a per-frame random odd step: one add and one load per
        // sample instead of a Gaussian draw.
        let mut rng = Pcg64Mcg::seed_from_u64(noise.seed.wrapping_add(self.frame));
        let table = &self.noise_table;
        let mask = table.len() - 1;
        let mut k: usize = rng.random_range(0..table.len());
        let step: usize = rng.random_range(0..table.len() / 2) * 2 + 1;
        let mut gauss = move || {
            k = (k + step) & mask;
            table[k]
        };
        self.frame = self.frame.wrapping_add(1);
        let rgb_sigma = noise.rgb_sigma as f32;
        let depth_sigma = (noise.depth_sigma_mm * 1e-3 / self.camera.depth_scale) as f32;
        let depth_k = (1.0 / self.camera.depth_scale) as f32;
        let width = self.camera.width as usize;
        let mut label = FrameLabel::default();
        let mut full = [
            f32::INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
        ];
        let mut vis = full;
        let grow = |bx: &mut [f32; 4], u: f32, v: f32| {
            bx[0] = bx[0].min(u);
            bx[1] = bx[1].min(v);
            bx[2] = bx[2].max(u + 1.0);
            bx[3] = bx[3].max(v + 1.0);
        };
        for (i, (ray, px)) in self.rays.iter().zip(rgb.chunks_exact_mut(3)).enumerate() {
            let d = [
                rm[0][0] * ray[0] + rm[0][1] * ray[1] + rm[0][2],
                rm[1][0] * ray[0] + rm[1][1] * ray[1] + rm[1][2],
                rm[2][0] * ray[0] + rm[2][1] * ray[1] + rm[2][2],
            ];
            let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
            let scenery = g.scenery(o, d, inv);
            let brick = g.brick(o, d, inv, f32::INFINITY);
            let hit = match (scenery, brick) {
                (s, Some(bh)) => {
                    let (u, v) = ((i % width) as f32, (i / width) as f32);
                    label.total_pixels += 1;
                    grow(&mut full, u, v);
                    if s.is_none_or(|s| bh.t < s.t) {
                        label.visible_pixels += 1;
                        grow(&mut vis, u, v);
                        Some(bh)
                    } else {
                        s
                    }
                }
                (s, None) => s,
            };
            match hit {
                Some(h) => {
                    let mut c = g.shade(&h, o, d);
                    if rgb_sigma > 0.0 {
                        for ch in &mut c {
                            *ch += gauss() * rgb_sigma;
                        }
                    }
                    px[0] = c[0].clamp(0.0, 255.0) as u8;
                    px[1] = c[1].clamp(0.0, 255.0) as u8;
                    px[2] = c[2].clamp(0.0, 255.0) as u8;
                    let mut z = h.t * depth_k;
                    if depth_sigma > 0.0 {
                        z += gauss() * depth_sigma;
                    }
                    // Beyond the Z16 range there is no depth, as a RealSense reports it: 0.
                    let z = z.round();
                    write_depth(i, if z > 65535.0 { 0 } else { z.max(0.0) as u16 });
                }
                None => {
                    px.copy_from_slice(&g.background);
                    write_depth(i, 0);
                }
            }
        }
        if label.total_pixels > 0 {
            label.full_box = Some(full);
        }
        if label.visible_pixels > 0 {
            label.visible_box = Some(vis);
        }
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
                let l = r
                    .render_rgb_into(&mut rgb, &look_at_brick(&s, 45.0, 0.0))
                    .unwrap();
                assert!(l.visible_pixels > 200, "{}: {l:?}", path.display());
                names.push(s.name);
            }
        }
        names.sort();
        assert_eq!(names, ["s1", "s2", "s3"]);
        // S1's obstacle is on -y, S2's on +y, S3's on +x: low views from there are blocked.
        let hidden = |name: &str, azimuth: f64| {
            let s = SceneConfig::load(&dir.join(format!("{name}.toml"))).unwrap();
            let mut r = Renderer::new(&s, Resolution::VGA).unwrap();
            let mut rgb = vec![0; 640 * 480 * 3];
            let l = r
                .render_rgb_into(&mut rgb, &look_at_brick(&s, 9.0, azimuth))
                .unwrap();
            l.visible_fraction()
        };
        assert!(hidden("s1", 270.0) < 0.1 && hidden("s1", 90.0) > 0.99);
        assert!(hidden("s2", 90.0) < 0.1 && hidden("s2", 270.0) > 0.99);
        assert!(hidden("s3", 0.0) < 0.1 && hidden("s3", 180.0) > 0.99);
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
