//! A validated scene resolved for drawing, shared by both renderers: the objects in `f32`
//! relative to the target brick's centre (the precision of `f32` is spent where the camera
//! looks), the materials, the floor's texture, the light and the shading model. Both
//! renderers shade with [`World::shade`] and add noise with [`NoiseTable`], so they differ only
//! in how they find the surface a pixel sees and whether the light reaches it.

use super::SceneConfig;
use super::scene::{GroundTexture, STUD_HEIGHT};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

/// Material index of the ground.
pub(crate) const GROUND: u32 = 0;
/// A pseudo-material for [`World::shade`]: white, matte, the ground's lighting (the
/// rasteriser's ground tables multiply it by each texel's albedo).
pub(crate) const GROUND_TEXEL: u32 = u32::MAX;
/// Material index of the target brick.
pub(crate) const TARGET: u32 = 1;

#[inline(always)]
pub(crate) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `x.floor()` as an integer without the libm call (the baseline x86-64 target has no
/// `roundss`; `floorf` per pixel costs more than the rest of the floor lookup).
#[inline(always)]
pub(crate) fn floor_i(x: f32) -> i64 {
    let i = x as i64;
    i - i64::from(x < i as f32)
}

fn c3(c: [u8; 3]) -> [f32; 3] {
    [f32::from(c[0]), f32::from(c[1]), f32::from(c[2])]
}

/// A LEGO brick: a body box and its studs, turned about z.
#[derive(Debug, Clone)]
pub(crate) struct BrickShape {
    /// Centre of the body.
    pub centre: [f32; 3],
    /// `cos` and `sin` of the yaw.
    pub cos: f32,
    pub sin: f32,
    /// Half edges of the body, its own axes.
    pub half: [f32; 3],
    /// Stud centres in its own frame (x, y).
    pub studs: Vec<[f32; 2]>,
    pub stud_r: f32,
    /// Stud bottom (a hair inside the body: no crack) and top, own frame.
    pub stud_z0: f32,
    pub stud_z1: f32,
    pub material: u32,
}

/// A box turned about z.
#[derive(Debug, Clone)]
pub(crate) struct BoxShape {
    /// Corners of the unturned box (`centre ∓ half`, as today's renderer computed them).
    pub lo: [f32; 3],
    pub hi: [f32; 3],
    pub centre: [f32; 3],
    pub cos: f32,
    pub sin: f32,
    pub half: [f32; 3],
    pub material: u32,
}

impl BrickShape {
    /// The world point of a point in its own frame.
    pub fn to_world(&self, p: [f32; 3]) -> [f32; 3] {
        rotate_out(self.centre, self.cos, self.sin, p)
    }
}

impl BoxShape {
    fn new(centre: [f32; 3], cos: f32, sin: f32, half: [f32; 3], material: u32) -> Self {
        BoxShape {
            lo: [
                centre[0] - half[0],
                centre[1] - half[1],
                centre[2] - half[2],
            ],
            hi: [
                centre[0] + half[0],
                centre[1] + half[1],
                centre[2] + half[2],
            ],
            centre,
            cos,
            sin,
            half,
            material,
        }
    }

    /// The world point of a point in its own frame.
    pub fn to_world(&self, p: [f32; 3]) -> [f32; 3] {
        rotate_out(self.centre, self.cos, self.sin, p)
    }
}

#[inline(always)]
fn rotate_out(c: [f32; 3], cos: f32, sin: f32, p: [f32; 3]) -> [f32; 3] {
    [
        c[0] + cos * p[0] - sin * p[1],
        c[1] + sin * p[0] + cos * p[1],
        c[2] + p[2],
    ]
}

/// A surface's colour and shine.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Material {
    pub albedo: [f32; 3],
    /// Peak highlight, colour units (0: none).
    pub specular: f32,
}

/// Texels per side of the floor texture's tile (a power of two; 256² texels of 3 bytes stay
/// in the L2 cache).
pub(crate) const TILE: usize = 256;

/// The floor's albedo: a periodic tile of `TILE`² texels, `1/inv_texel` metres each, which
/// also holds a checkerboard (a tile of 2 × 2 squares) or one colour, so that both renderers
/// and the rasteriser's ground fast path read floors one way.
#[derive(Debug, Clone)]
pub(crate) struct Floor {
    pub texels: Vec<[u8; 3]>,
    pub inv_texel: f32,
    /// A checkerboard's square and colours: [`Floor::albedo`] computes it exactly (today's
    /// rule, so the reference renderer draws today's frames bit for bit); the tile holds it
    /// for the rasteriser's ground tables.
    pub checker: Option<(f32, [[f32; 3]; 2])>,
}

impl Floor {
    /// The texel index at world `(x, y)` (relative to the brick).
    #[inline(always)]
    pub fn texel(&self, x: f32, y: f32) -> usize {
        let m = TILE as i64 - 1;
        let i = floor_i(x * self.inv_texel) & m;
        let j = floor_i(y * self.inv_texel) & m;
        // Both are masked into the tile.
        (j as usize) * TILE + i as usize
    }

    /// The albedo at world `(x, y)`.
    #[inline(always)]
    pub fn albedo(&self, x: f32, y: f32) -> [f32; 3] {
        if let Some((size, colours)) = &self.checker {
            let i = floor_i(x / size) + floor_i(y / size);
            return colours[(i & 1) as usize];
        }
        self.texels
            .get(self.texel(x, y))
            .map_or([0.0; 3], |c| c3(*c))
    }

    fn checker(size: f32, colours: [[u8; 3]; 2]) -> Self {
        let half = TILE / 2;
        let texels = (0..TILE * TILE)
            .map(|k| colours[((k % TILE) / half + (k / TILE) / half) & 1])
            .collect();
        // The tile spans two squares each way; squares start on texel edges, so the
        // squares are where today's `floor(x / size) + floor(y / size)` rule puts them.
        Floor {
            texels,
            inv_texel: TILE as f32 / (2.0 * size),
            checker: Some((size, colours.map(c3))),
        }
    }
}

/// An integer hash to [0, 1) (value noise lattice; the floor is made once per renderer).
fn hash01(x: i64, y: i64, seed: u64) -> f32 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise with a period of `period` lattice cells (so the tile wraps).
fn value_noise(x: f32, y: f32, period: i64, seed: u64) -> f32 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (xi as i64, yi as i64);
    let h = |a: i64, b: i64| hash01(a.rem_euclid(period), b.rem_euclid(period), seed);
    let top = h(xi, yi) * (1.0 - sx) + h(xi + 1, yi) * sx;
    let bottom = h(xi, yi + 1) * (1.0 - sx) + h(xi + 1, yi + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// Fractal noise (four octaves), about 0..1, periodic over `period` cells of the first.
fn fbm(x: f32, y: f32, period: i64, seed: u64) -> f32 {
    let (mut sum, mut amp, mut f, mut norm) = (0.0, 0.5, 1.0, 0.0);
    for o in 0..4 {
        sum += amp * value_noise(x * f, y * f, period * f as i64, seed + o);
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn to_u8(c: [f32; 3]) -> [u8; 3] {
    c.map(|v| v.clamp(0.0, 255.0) as u8)
}

/// A wooden floor tile: planks along x, `scale` wide and four wide long, each its own tint,
/// with wavy grain, a knot now and then and a dark seam around it. The tile spans four
/// planks each way and wraps.
fn wood_tile(light: [f32; 3], dark: [f32; 3], seed: u64) -> Vec<[u8; 3]> {
    let planks = 4usize;
    let per = (TILE / planks) as f32; // texels per plank width
    let mut out = Vec::with_capacity(TILE * TILE);
    for j in 0..TILE {
        for i in 0..TILE {
            let (x, y) = (i as f32 / per, j as f32 / per); // in plank widths
            let row = y.floor() as i64;
            // Planks 4 wide long, rows staggered.
            let shift = hash01(row, 7, seed) * 4.0;
            let xs = x + shift;
            let col = (xs / 4.0).floor() as i64;
            let tint = hash01(col, row, seed ^ 0x77);
            let fy = y - y.floor();
            let fx = (xs / 4.0) - (xs / 4.0).floor();
            // Grain: stretched noise along the plank, bent by low-frequency noise.
            let warp = fbm(x * 0.5, y * 4.0, 8 * planks as i64, seed ^ 0x51) * 3.0;
            let grain = (0.5 + 0.5 * ((fy * 9.0 + warp) * std::f32::consts::TAU).sin()).powi(3);
            let fibre = value_noise(x * 12.0, y * 96.0, 12 * planks as i64, seed ^ 0x3);
            let mut t = 0.25 + 0.45 * tint + 0.25 * grain + 0.1 * fibre;
            // A knot: a dark ring in some planks.
            let kx = hash01(col, row, seed ^ 0x99) * 4.0;
            let dx = (fx * 4.0 - kx) * 2.0;
            let dy = (fy - 0.5) * 4.0;
            let kr = (dx * dx + dy * dy).sqrt();
            if hash01(col, row, seed ^ 0x55) < 0.35 && kr < 1.0 {
                t += 0.5 * (1.0 - kr);
            }
            let mut c = mix(light, dark, t.clamp(0.0, 1.0));
            // Seams between planks (and at their ends).
            let seam = 0.03;
            if fy < seam || fy > 1.0 - seam || fx < seam / 4.0 || fx > 1.0 - seam / 4.0 {
                c = c.map(|v| v * 0.55);
            }
            out.push(to_u8(c));
        }
    }
    out
}

/// A blotchy floor tile (concrete, linoleum) between the two colours.
fn noise_tile(a: [f32; 3], b: [f32; 3], seed: u64) -> Vec<[u8; 3]> {
    let cells = 4i64; // blotches across the tile
    let mut out = Vec::with_capacity(TILE * TILE);
    for j in 0..TILE {
        for i in 0..TILE {
            let (x, y) = (
                i as f32 / TILE as f32 * cells as f32,
                j as f32 / TILE as f32 * cells as f32,
            );
            let n = fbm(x, y, cells, seed);
            let speck = hash01(i as i64, j as i64, seed ^ 0x5);
            let t = ((n - 0.5) * 2.2 + 0.5 + (speck - 0.5) * 0.15).clamp(0.0, 1.0);
            out.push(to_u8(mix(a, b, t)));
        }
    }
    out
}

/// Specular lookup: `x^shininess` on 0..=1 (a table: `powf` per pixel is the most expensive
/// line of the shading otherwise).
pub(crate) const SPEC_TABLE: usize = 4096;

/// The resolved world.
#[derive(Debug, Clone)]
pub(crate) struct World {
    pub ground_z: f32,
    /// The target first, then the distractors.
    pub bricks: Vec<BrickShape>,
    /// Legacy obstacles, then the boxes.
    pub boxes: Vec<BoxShape>,
    pub materials: Vec<Material>,
    pub floor: Floor,
    pub background: [u8; 3],
    /// Unit vector towards the light.
    pub light: [f32; 3],
    pub ambient: f32,
    pub diffuse: f32,
    pub shadows: bool,
    shininess: f32,
    spec: Vec<f32>,
}

impl World {
    /// Resolves a validated scene.
    pub fn new(scene: &SceneConfig) -> Self {
        let b = scene.brick.position;
        let rel = |p: [f64; 3]| {
            [
                (p[0] - b[0]) as f32,
                (p[1] - b[1]) as f32,
                (p[2] - b[2]) as f32,
            ]
        };
        let p = scene.brick.stud_pitch as f32;
        let spec = scene.lighting.specular as f32;
        let mut materials = vec![
            Material {
                albedo: c3(scene.ground.colour),
                specular: 0.0,
            },
            Material {
                albedo: c3(scene.brick.colour),
                specular: spec,
            },
        ];
        let brick = |centre: [f32; 3], studs: [u32; 2], yaw: f64, material: u32| {
            let (s, c) = yaw.to_radians().sin_cos();
            let (nx, ny) = (studs[0], studs[1]);
            let mut centres = Vec::new();
            // Rows of x first: the order today's renderer tested a 2×2 brick's studs in.
            for j in 0..ny {
                for i in 0..nx {
                    centres.push([
                        (i as f32 + 0.5) * p - nx as f32 * p / 2.0,
                        (j as f32 + 0.5) * p - ny as f32 * p / 2.0,
                    ]);
                }
            }
            BrickShape {
                centre,
                cos: c as f32,
                sin: s as f32,
                half: [nx as f32 * p / 2.0, ny as f32 * p / 2.0, 0.6 * p],
                studs: centres,
                stud_r: 0.3 * p,
                stud_z0: 0.6 * p - 1e-4 * p,
                stud_z1: 0.6 * p + STUD_HEIGHT as f32 * p,
                material,
            }
        };
        let mut bricks = vec![brick(
            [0.0; 3],
            scene.brick.studs,
            scene.brick.yaw_deg,
            TARGET,
        )];
        for d in &scene.distractors {
            materials.push(Material {
                albedo: c3(d.colour),
                specular: spec,
            });
            bricks.push(brick(
                rel(d.position),
                d.studs,
                d.yaw_deg,
                materials.len() as u32 - 1,
            ));
        }
        let mut boxes = Vec::new();
        for o in &scene.obstacles {
            materials.push(Material {
                albedo: c3(o.colour),
                specular: 0.0,
            });
            boxes.push(BoxShape::new(
                rel(o.centre),
                1.0,
                0.0,
                o.size.map(|s| s as f32 / 2.0),
                materials.len() as u32 - 1,
            ));
        }
        for o in &scene.boxes {
            materials.push(Material {
                albedo: c3(o.colour),
                specular: o.specular as f32,
            });
            let (s, c) = o.yaw_deg.to_radians().sin_cos();
            boxes.push(BoxShape::new(
                rel(o.centre),
                c as f32,
                s as f32,
                o.size.map(|s| s as f32 / 2.0),
                materials.len() as u32 - 1,
            ));
        }
        let g = &scene.ground;
        let (light_c, dark_c) = (c3(g.colour), c3(g.colour2));
        let floor = match g.texture {
            GroundTexture::Checker if g.checker > 0.0 => {
                Floor::checker(g.checker as f32, [g.colour, g.colour2])
            }
            GroundTexture::Checker => Floor {
                texels: vec![g.colour; TILE * TILE],
                inv_texel: 1.0,
                checker: None,
            },
            GroundTexture::Wood => Floor {
                texels: wood_tile(light_c, dark_c, scene.noise.seed),
                // The tile spans four planks.
                inv_texel: TILE as f32 / (4.0 * g.texture_scale as f32),
                checker: None,
            },
            GroundTexture::Noise => Floor {
                texels: noise_tile(light_c, dark_c, scene.noise.seed),
                inv_texel: TILE as f32 / (4.0 * g.texture_scale as f32),
                checker: None,
            },
        };
        let l = scene.lighting.direction;
        let ln = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let shininess = scene.lighting.shininess as f32;
        World {
            ground_z: (scene.ground_height() - b[2]) as f32,
            bricks,
            boxes,
            materials,
            floor,
            background: scene.lighting.background,
            light: [(l[0] / ln) as f32, (l[1] / ln) as f32, (l[2] / ln) as f32],
            ambient: scene.lighting.ambient as f32,
            diffuse: scene.lighting.diffuse as f32,
            shadows: scene.lighting.shadows,
            shininess,
            spec: (0..=SPEC_TABLE)
                .map(|i| (i as f32 / SPEC_TABLE as f32).powf(shininess))
                .collect(),
        }
    }

    /// The colour of material `mat` at `p` (normal `n`, seen along `d`, not necessarily
    /// unit); `lit` says whether the light reaches `p` (the caller's shadow test: asked
    /// only where the surface faces the light, see [`World::faces_light`]).
    #[inline(always)]
    /// With `exact`, the highlight is `powi`/`powf` as today's renderer computed it (the
    /// reference); else it is read from a table (the rasteriser).
    pub fn shade(
        &self,
        mat: u32,
        p: [f32; 3],
        n: [f32; 3],
        d: [f32; 3],
        lit: bool,
        exact: bool,
    ) -> [f32; 3] {
        let (albedo, spec) = if mat == GROUND {
            (self.floor.albedo(p[0], p[1]), 0.0)
        } else if mat == GROUND_TEXEL {
            ([1.0; 3], 0.0)
        } else {
            let m = self.materials[mat as usize];
            (m.albedo, m.specular)
        };
        let lambert = if lit {
            dot(n, self.light).max(0.0)
        } else {
            0.0
        };
        let k = self.ambient + self.diffuse * lambert;
        let mut c = [albedo[0] * k, albedo[1] * k, albedo[2] * k];
        if spec > 0.0 && lambert > 0.0 {
            // Blinn-Phong: the half vector between the light and the eye.
            let dl = dot(d, d).sqrt();
            let hv = [
                self.light[0] - d[0] / dl,
                self.light[1] - d[1] / dl,
                self.light[2] - d[2] / dl,
            ];
            let hl = dot(hv, hv).sqrt().max(1e-6);
            let s = if exact {
                let x = (dot(n, hv) / hl).max(0.0);
                let e = self.shininess;
                (if e == e.round() {
                    x.powi(e as i32)
                } else {
                    x.powf(e)
                }) * spec
            } else {
                let x = (dot(n, hv) / hl).clamp(0.0, 1.0);
                self.spec
                    .get((x * SPEC_TABLE as f32) as usize)
                    .copied()
                    .unwrap_or(1.0)
                    * spec
            };
            c = [c[0] + s, c[1] + s, c[2] + s];
        }
        c
    }

    /// `x^shininess` at `x = i / SPEC_TABLE` for `i` in `0..=SPEC_TABLE`.
    pub fn spec_table(&self) -> &[f32] {
        &self.spec
    }

    /// Whether a surface with normal `n` faces the light (only then is a shadow test worth
    /// its cost).
    #[inline(always)]
    pub fn faces_light(&self, n: [f32; 3]) -> bool {
        dot(n, self.light) > 0.0
    }
}

/// Entries in the Gaussian noise table (a power of two).
const NOISE_TABLE: usize = 1 << 16;

/// Standard normal samples drawn once from the scene's seed, instead of a Gaussian draw per
/// sample. The reference reads the `f32` samples from a per-frame random offset with a
/// per-frame random odd step ([`NoiseWalk`], today's noise); the rasteriser reads the same
/// samples quantised to `i8` in 1/32 σ steps (±4 σ) as a window per row ([`RowNoise`]).
#[derive(Debug, Clone)]
pub(crate) struct NoiseTable {
    table: Box<[i8; NOISE_TABLE]>,
    /// The same samples in `f32`, today's table (the reference renderer's exact noise).
    exact: Box<[f32; NOISE_TABLE]>,
}

/// Noise table steps per σ.
const NOISE_STEPS: f32 = 32.0;

/// One frame's walk through the noise table.
pub(crate) struct NoiseWalk<'a> {
    /// A fixed-size table: the masked index needs no bounds check.
    exact: &'a [f32; NOISE_TABLE],
    k: usize,
    step: usize,
}

impl NoiseWalk<'_> {
    /// The next sample, unquantised (the reference renderer's).
    #[inline(always)]
    pub fn next_exact(&mut self) -> f32 {
        self.k = (self.k + self.step) & (NOISE_TABLE - 1);
        self.exact[self.k]
    }
}

/// The fixed-point factor of the colour noise for a standard deviation: a table sample
/// `t` (1/32 σ steps) is `(t · scale + 2¹⁵) >> 16` colour units.
pub(crate) fn noise_scale(sigma: f64) -> i32 {
    (sigma / f64::from(NOISE_STEPS) * 65536.0)
        .round()
        .clamp(0.0, 1e7) as i32
}

impl NoiseTable {
    /// The table for a seed.
    pub fn new(seed: u64) -> Self {
        let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x006e_6f69_7365);
        let mut table = Box::new([0i8; NOISE_TABLE]);
        let mut exact = Box::new([0.0f32; NOISE_TABLE]);
        for (v, e) in table.iter_mut().zip(exact.iter_mut()) {
            let x: f32 = StandardNormal.sample(&mut rng);
            *e = x;
            *v = (x * NOISE_STEPS).round().clamp(-127.0, 127.0) as i8;
        }
        NoiseTable { table, exact }
    }

    /// Frame `frame`'s walk (seeded by `seed + frame`).
    pub fn walk(&self, seed: u64, frame: u64) -> NoiseWalk<'_> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed.wrapping_add(frame));
        let n = NOISE_TABLE;
        let k: usize = rng.random_range(0..n);
        let step: usize = rng.random_range(0..n / 2) * 2 + 1;
        NoiseWalk {
            exact: &self.exact,
            k,
            step,
        }
    }
}

/// Samples past the end of [`RowNoise`]'s tables (a repeat of their start): a row's window
/// of up to 3 × 4096 samples starts anywhere in the table.
const ROW_PAD: usize = 3 * 4096;

/// The rasteriser's noise: the noise table's samples (the same standard normals, the same
/// 1/32 σ steps), with the colour noise already scaled by the scene's `rgb_sigma` and
/// rounded to integer steps. A row reads a window of consecutive samples from an offset
/// drawn per frame and row: contiguous loads the row's noise pass vectorises, where a walk
/// with a random stride was one dependent load per sample. A pixel's samples are still
/// independent standard normals of the same quantisation; rows draw their windows
/// independently (where today's walk repeated itself every 2¹⁶ samples, 12.8 rows at
/// 1280 wide).
#[derive(Debug, Clone)]
pub(crate) struct RowNoise {
    /// `round(sample · rgb_sigma)` in colour units (`NOISE_TABLE + ROW_PAD`).
    colour: Vec<i16>,
    /// The samples in 1/32 σ steps (`NOISE_TABLE + ROW_PAD`).
    depth: Vec<i8>,
}

/// One frame's [`RowNoise`].
pub(crate) struct RowNoiseFrame<'a> {
    colour: &'a [i16],
    depth: &'a [i8],
    seed: u64,
    /// Depth noise per table step: the depth σ in Z16 counts / 32.
    pub depth_step: f32,
}

/// SplitMix64's finaliser: a well-mixed 64-bit hash.
#[inline(always)]
pub(crate) fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The noise seed of a trial of a scene whose noise seed is `seed`.
pub(crate) fn mix_seed(seed: u64, trial: u64) -> u64 {
    splitmix(seed ^ splitmix(trial ^ 0x7472_6961_6c00))
}

impl RowNoise {
    /// The rasteriser's tables for a noise table and the scene's colour σ.
    pub fn new(t: &NoiseTable, rgb_sigma: f64) -> Self {
        let scale = noise_scale(rgb_sigma);
        let wrap = |k: usize| t.table[k % NOISE_TABLE];
        RowNoise {
            colour: (0..NOISE_TABLE + ROW_PAD)
                .map(|k| {
                    let v = (i64::from(wrap(k)) * i64::from(scale) + 32768) >> 16;
                    v.clamp(-16384, 16384) as i16
                })
                .collect(),
            depth: (0..NOISE_TABLE + ROW_PAD).map(wrap).collect(),
        }
    }

    /// The noise of the frame seeded by `seed`; `depth_sigma` in Z16 counts.
    pub fn frame(&self, seed: u64, depth_sigma: f32) -> RowNoiseFrame<'_> {
        RowNoiseFrame {
            colour: &self.colour,
            depth: &self.depth,
            seed: splitmix(seed ^ 0x726f_7773),
            depth_step: depth_sigma / NOISE_STEPS,
        }
    }
}

impl RowNoiseFrame<'_> {
    /// Row `v`'s colour noise (`3 · width` values, colour units) and depth noise (`width`
    /// samples in 1/32 σ steps, times [`RowNoiseFrame::depth_step`] for Z16 counts);
    /// `width` is at most 4096.
    #[inline(always)]
    pub fn row(&self, v: usize, width: usize) -> (&[i16], &[i8]) {
        let h = splitmix(self.seed ^ (v as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93));
        let (a, b) = (
            (h as usize) & (NOISE_TABLE - 1),
            ((h >> 32) as usize) & (NOISE_TABLE - 1),
        );
        let n = width.min(ROW_PAD / 3);
        (
            self.colour.get(a..a + 3 * n).unwrap_or_default(),
            self.depth.get(b..b + n).unwrap_or_default(),
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn floor_tiles_wrap_and_vary() {
        let t = wood_tile([200.0, 150.0, 100.0], [120.0, 80.0, 40.0], 3);
        assert_eq!(t.len(), TILE * TILE);
        let f = Floor {
            texels: t,
            inv_texel: TILE as f32 / 1.0,
            checker: None,
        };
        // One tile is 1 m: the same albedo a tile away, in both directions and below zero.
        for (x, y) in [(0.123, 0.456), (0.9, 0.01), (0.5, 0.77)] {
            assert_eq!(f.albedo(x, y), f.albedo(x + 1.0, y));
            assert_eq!(f.albedo(x, y), f.albedo(x, y - 1.0));
        }
        // Not one colour: the texture has contrast.
        let samples: Vec<f32> = (0..200)
            .map(|i| f.albedo(i as f32 * 0.0137, 0.3)[0])
            .collect();
        let (lo, hi) = samples
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        assert!(hi - lo > 30.0, "{lo}..{hi}");
        let n = noise_tile([200.0; 3], [100.0; 3], 1);
        let (lo, hi) = n
            .iter()
            .fold((255u8, 0u8), |(a, b), v| (a.min(v[0]), b.max(v[0])));
        assert!(hi - lo > 40, "{lo}..{hi}");
    }

    #[test]
    fn noise_walks_repeat_per_frame() {
        let t = NoiseTable::new(4);
        let a: Vec<f32> = {
            let mut w = t.walk(4, 9);
            (0..10).map(|_| w.next_exact()).collect()
        };
        let b: Vec<f32> = {
            let mut w = t.walk(4, 9);
            (0..10).map(|_| w.next_exact()).collect()
        };
        let c: Vec<f32> = {
            let mut w = t.walk(4, 10);
            (0..10).map(|_| w.next_exact()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
