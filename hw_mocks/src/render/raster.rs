//! The rasteriser: the world as triangles, drawn with a depth buffer, the ground plane
//! written analytically, shadows from a shadow map.
//!
//! Why it is fast where the ray caster is slow:
//! - **Visibility per triangle, not per pixel × object.** Each object's triangles are
//!   projected once a frame and filled span by span (the span of a row is solved from the
//!   three edge equations, so the inner loop tests nothing but depth); a pixel costs the
//!   same however many objects the world holds.
//! - **The ground costs no division.** Inverse depth along a pixel's ray to a plane is linear
//!   in `(u, v)`: the depth buffer is initialised with the ground's inverse depth, one
//!   multiply-add a pixel, and the objects are drawn over it.
//! - **Shadows are looked up, not traced.** The light is directional and the scene is static,
//!   so the shadow map (an orthographic depth map along the light over every object) is
//!   drawn once when the renderer is built; a lit pixel costs one texel read.
//! - **Inverse depth is stored** (`1/z`, larger is nearer): it is what interpolates linearly
//!   in screen space, 0 means "nothing", and the far sky needs no special case.
//!
//! Studs are 16-sided prisms whose side normals are recomputed from the stud's axis per pixel
//! (so their highlights are round); their radius is the one that keeps the stud's area.

use super::world::{BoxShape, BrickShape, TILE, World, dot, floor_i};
use super::{FrameLabel, Out, View};

/// Sides of a stud's prism.
const STUD_SIDES: usize = 16;
/// The id of the ground (and of nothing) in the id buffer.
const GROUND_ID: u32 = u32::MAX;
/// The shadow map's longer side, texels.
/// (1024: 4 MiB of `f32`; 2048 made the lookups miss the caches and TLB and cost half the
/// frame.)
const SHADOW_SIZE: f32 = 1024.0;
/// Texels per side of a shadow-map block; a block no object covers is skipped whole.
const BLOCK: usize = 16;

/// How a triangle's surface is shaded.
#[derive(Debug, Clone, Copy)]
struct Surface {
    /// Face normal (world), also the back-face test's.
    normal: [f32; 3],
    /// A point of the face (back-face test: the eye must be on the normal's side).
    offset: f32,
    /// Stud axis `(x, y)` and radius where the normal is recomputed per pixel (cylinder
    /// sides).
    axis: Option<[f32; 3]>,
    material: u32,
}

/// The scene's triangles.
#[derive(Debug, Clone, Default)]
struct Mesh {
    verts: Vec<[f32; 3]>,
    tris: Vec<[u32; 3]>,
    surfs: Vec<Surface>,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalise(a: [f32; 3]) -> [f32; 3] {
    let l = dot(a, a).sqrt().max(1e-30);
    [a[0] / l, a[1] / l, a[2] / l]
}

impl Mesh {
    fn vert(&mut self, p: [f32; 3]) -> u32 {
        self.verts.push(p);
        self.verts.len() as u32 - 1
    }

    /// A triangle facing `outward` (its orientation is taken from it, not from the winding).
    fn tri(&mut self, v: [u32; 3], outward: [f32; 3], axis: Option<[f32; 3]>, material: u32) {
        let [a, b, c] = v.map(|i| self.verts[i as usize]);
        let mut n = normalise(cross(sub(b, a), sub(c, a)));
        if dot(n, outward) < 0.0 {
            n = n.map(|x| -x);
        }
        let normal = if axis.is_some() {
            n
        } else {
            normalise(outward)
        };
        self.tris.push(v);
        self.surfs.push(Surface {
            normal,
            offset: dot(n, a),
            axis,
            material,
        });
    }

    /// A box with corners from `local` (its own frame, half edges `h`) through `to_world`.
    fn cuboid(&mut self, h: [f32; 3], to_world: impl Fn([f32; 3]) -> [f32; 3], material: u32) {
        let centre = to_world([0.0; 3]);
        let mut idx = [0u32; 8];
        for (k, slot) in idx.iter_mut().enumerate() {
            let s = |bit: usize| if k & bit != 0 { 1.0 } else { -1.0 };
            *slot = self.vert(to_world([s(1) * h[0], s(2) * h[1], s(4) * h[2]]));
        }
        // Each face: the four corners with one coordinate fixed, as two triangles.
        for axis in 0..3 {
            for side in [0usize, 1] {
                let bit = 1 << axis;
                let corners: Vec<u32> = (0..8)
                    .filter(|k| ((k & bit) != 0) == (side == 1))
                    .map(|k| idx[k])
                    .collect();
                let mut n_local = [0.0; 3];
                n_local[axis] = if side == 1 { 1.0 } else { -1.0 };
                let tip = to_world(n_local);
                let outward = sub(tip, centre);
                // corners in bit order form a quad as (0, 1, 3, 2).
                self.tri(
                    [corners[0], corners[1], corners[3]],
                    outward,
                    None,
                    material,
                );
                self.tri(
                    [corners[0], corners[3], corners[2]],
                    outward,
                    None,
                    material,
                );
            }
        }
    }

    fn brick(&mut self, b: &BrickShape) {
        self.cuboid(b.half, |p| b.to_world(p), b.material);
        let n = STUD_SIDES;
        let step = std::f32::consts::TAU / n as f32;
        // The prism's radius with the circle's area.
        let r = b.stud_r * (step / step.sin()).sqrt();
        for s in &b.studs {
            let axis_w = b.to_world([s[0], s[1], 0.0]);
            let axis = [axis_w[0], axis_w[1], r];
            let ring = |z: f32, mesh: &mut Mesh| -> Vec<u32> {
                (0..n)
                    .map(|k| {
                        let a = k as f32 * step;
                        mesh.vert(b.to_world([s[0] + r * a.cos(), s[1] + r * a.sin(), z]))
                    })
                    .collect()
            };
            let bottom = ring(b.stud_z0, self);
            let top = ring(b.stud_z1, self);
            for k in 0..n {
                let k1 = (k + 1) % n;
                let mid = (k as f32 + 0.5) * step;
                let out_local = [mid.cos(), mid.sin(), 0.0];
                let outward = sub(b.to_world(out_local), b.to_world([0.0; 3]));
                self.tri(
                    [bottom[k], bottom[k1], top[k1]],
                    outward,
                    Some(axis),
                    b.material,
                );
                self.tri(
                    [bottom[k], top[k1], top[k]],
                    outward,
                    Some(axis),
                    b.material,
                );
            }
            for k in 1..n - 1 {
                self.tri(
                    [top[0], top[k], top[k + 1]],
                    [0.0, 0.0, 1.0],
                    None,
                    b.material,
                );
            }
        }
    }

    fn cube(&mut self, b: &BoxShape) {
        self.cuboid(b.half, |p| b.to_world(p), b.material);
    }
}

/// The light's view: an orthographic depth map (larger is nearer the light) over every
/// object.
#[derive(Debug, Clone)]
struct ShadowMap {
    e1: [f32; 3],
    e2: [f32; 3],
    light: [f32; 3],
    min: [f32; 2],
    inv_texel: f32,
    texel: f32,
    w: usize,
    h: usize,
    depth: Vec<f32>,
    /// Blocks of `BLOCK`² texels per row, and whether any object covers each.
    bw: usize,
    covered: Vec<bool>,
}

impl ShadowMap {
    fn new(mesh: &Mesh, light: [f32; 3]) -> Option<Self> {
        if mesh.verts.is_empty() {
            return None;
        }
        // Any basis perpendicular to the light.
        let helper = if light[2].abs() < 0.9 {
            [0.0, 0.0, 1.0]
        } else {
            [1.0, 0.0, 0.0]
        };
        let e1 = normalise(cross(helper, light));
        let e2 = cross(light, e1);
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for v in &mesh.verts {
            let q = [dot(*v, e1), dot(*v, e2)];
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-6);
        let texel = extent / SHADOW_SIZE;
        // A texel of margin each side.
        let min = [lo[0] - texel, lo[1] - texel];
        let w = ((hi[0] - lo[0]) / texel) as usize + 3;
        let h = ((hi[1] - lo[1]) / texel) as usize + 3;
        let mut map = ShadowMap {
            e1,
            e2,
            light,
            min,
            inv_texel: 1.0 / texel,
            texel,
            w,
            h,
            depth: vec![f32::NEG_INFINITY; w * h],
            bw: w.div_ceil(BLOCK),
            covered: vec![false; w.div_ceil(BLOCK) * h.div_ceil(BLOCK)],
        };
        let proj: Vec<[f32; 3]> = mesh
            .verts
            .iter()
            .map(|v| {
                [
                    (dot(*v, e1) - min[0]) * map.inv_texel,
                    (dot(*v, e2) - min[1]) * map.inv_texel,
                    dot(*v, light),
                ]
            })
            .collect();
        let depth = &mut map.depth;
        for t in &mesh.tris {
            let [a, b, c] = t.map(|i| proj[i as usize]);
            fill(w, h, a, b, c, |i, _, _, z| {
                if z > depth[i] {
                    depth[i] = z;
                }
            });
        }
        for (i, d) in map.depth.iter().enumerate() {
            if *d > f32::NEG_INFINITY {
                map.covered[(i / w / BLOCK) * map.bw + (i % w) / BLOCK] = true;
            }
        }
        Some(map)
    }

    /// Whether something nearer the light covers `p` (normal `n`). The point is pushed off
    /// its surface by two texels (plus `lift`) along the normal, and must be a texel behind
    /// the occluder: no surface shadows itself ("acne") for a texel's quantisation. A stud's
    /// side is lifted by a twentieth of its radius more: its smooth normal faces the light
    /// up to the true terminator, where the prism's facets stand out by 2 % of the radius.
    #[inline(always)]
    fn occluded(&self, p: [f32; 3], n: [f32; 3], lift: f32) -> bool {
        let k = 2.0 * self.texel + lift;
        let q = [p[0] + n[0] * k, p[1] + n[1] * k, p[2] + n[2] * k];
        let s = (dot(q, self.e1) - self.min[0]) * self.inv_texel + 0.5;
        let t = (dot(q, self.e2) - self.min[1]) * self.inv_texel + 0.5;
        if !(s >= 0.0 && t >= 0.0) {
            return false;
        }
        let (i, j) = (s as usize, t as usize);
        if i >= self.w || j >= self.h || !self.covered[(j / BLOCK) * self.bw + i / BLOCK] {
            return false;
        }
        self.depth[j * self.w + i] > dot(q, self.light) + self.texel
    }
}

/// The ground's shadows, drawn into a bit mask on the ground plane: every object triangle
/// projected along the light onto the ground. A ground pixel (most of a frame) then costs a
/// bit test in 128 KiB that stays in the cache, instead of a read of the shadow map.
#[derive(Debug, Clone)]
struct GroundShadow {
    min: [f32; 2],
    inv_texel: f32,
    w: usize,
    h: usize,
    bits: Vec<u64>,
}

/// The ground mask's longer side, texels.
const GROUND_MASK: f32 = 1024.0;

impl GroundShadow {
    /// `None` where it cannot stand in for the shadow map: a light near the horizon.
    fn new(mesh: &Mesh, light: [f32; 3], ground_z: f32) -> Option<Self> {
        if light[2] < 0.05 {
            return None;
        }
        // A vertex below the ground (a legacy obstacle sunk into it) stays where it is: for
        // the vertical faces of boxes that is exactly where they cross the ground.
        let on_ground = |v: &[f32; 3]| {
            let k = ((v[2] - ground_z) / light[2]).max(0.0);
            [v[0] - light[0] * k, v[1] - light[1] * k]
        };
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for v in &mesh.verts {
            let q = on_ground(v);
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let texel = ((hi[0] - lo[0]).max(hi[1] - lo[1]) / GROUND_MASK).max(1e-7);
        let min = [lo[0] - texel, lo[1] - texel];
        let w = ((hi[0] - lo[0]) / texel) as usize + 3;
        let h = ((hi[1] - lo[1]) / texel) as usize + 3;
        let mut bits = vec![0u64; (w * h).div_ceil(64)];
        let inv = 1.0 / texel;
        let proj: Vec<[f32; 3]> = mesh
            .verts
            .iter()
            .map(|v| {
                let q = on_ground(v);
                [(q[0] - min[0]) * inv, (q[1] - min[1]) * inv, 0.0]
            })
            .collect();
        for t in &mesh.tris {
            let [a, b, c] = t.map(|i| proj[i as usize]);
            fill(w, h, a, b, c, |i, _, _, _| bits[i >> 6] |= 1 << (i & 63));
        }
        Some(GroundShadow {
            min,
            inv_texel: inv,
            w,
            h,
            bits,
        })
    }

    /// Whether texel `k` of the mask is shadowed.
    #[inline(always)]
    fn bit(&self, k: usize) -> bool {
        self.bits
            .get(k >> 6)
            .is_some_and(|b| b & (1 << (k & 63)) != 0)
    }
}

/// Fills a screen-space triangle (`[x, y, value]` per vertex; pixel centres at integer
/// coordinates) span by span, calling `put(index, x, y, value)` for every pixel centre inside,
/// with `value` interpolated linearly. Either orientation.
#[inline(always)]
fn fill(
    width: usize,
    height: usize,
    a: [f32; 3],
    b: [f32; 3],
    c: [f32; 3],
    mut put: impl FnMut(usize, usize, usize, f32),
) {
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    // (Also false for NaN: a triangle with a non-finite corner is skipped.)
    if area.is_nan() || area.abs() <= 1e-12 {
        return;
    }
    let (b, c, area) = if area < 0.0 {
        (c, b, -area)
    } else {
        (b, c, area)
    };
    let ceil = |x: f32| -floor_i(-x) as f32;
    let floor = |x: f32| floor_i(x) as f32;
    let x0 = ceil(a[0].min(b[0]).min(c[0])).max(0.0);
    let x1 = floor(a[0].max(b[0]).max(c[0])).min(width as f32 - 1.0);
    let y0 = ceil(a[1].min(b[1]).min(c[1])).max(0.0);
    let y1 = floor(a[1].max(b[1]).max(c[1])).min(height as f32 - 1.0);
    if !(x0 <= x1 && y0 <= y1) {
        return;
    }
    // Edge p→q: inside where A·x + B·y + C ≥ 0 (counter-clockwise in these coordinates).
    let edge = |p: [f32; 3], q: [f32; 3]| {
        let ea = -(q[1] - p[1]);
        let eb = q[0] - p[0];
        [ea, eb, -(ea * p[0] + eb * p[1])]
    };
    let edges = [edge(a, b), edge(b, c), edge(c, a)];
    // The value's plane.
    let d1 = sub(b, a);
    let d2 = sub(c, a);
    let pa = -(d1[1] * d2[2] - d1[2] * d2[1]) / area;
    let pb = -(d1[2] * d2[0] - d1[0] * d2[2]) / area;
    let pc = a[2] - pa * a[0] - pb * a[1];
    let (x0i, x1i) = (x0 as usize, x1 as usize);
    for y in y0 as usize..=y1 as usize {
        let yf = y as f32;
        let (mut lo, mut hi) = (x0, x1);
        for e in &edges {
            let k = e[1] * yf + e[2];
            if e[0] > 0.0 {
                lo = lo.max(-k / e[0]);
            } else if e[0] < 0.0 {
                hi = hi.min(-k / e[0]);
            } else if k < 0.0 {
                hi = -1.0;
            }
        }
        if lo.is_nan() || hi.is_nan() || lo > hi {
            continue;
        }
        let xs = (ceil(lo) as usize).max(x0i);
        let xe = (floor(hi).max(0.0) as usize).min(x1i);
        let row = y * width;
        let mut v = pa * xs as f32 + pb * yf + pc;
        for x in xs..=xe {
            put(row + x, x, y, v);
            v += pa;
        }
    }
}

/// The rasteriser's mesh, shadow map and frame-sized buffers.
#[derive(Debug, Clone)]
pub(crate) struct Raster {
    mesh: Mesh,
    /// Triangles `0..target` are the target brick's.
    target: usize,
    shadow: Option<ShadowMap>,
    ground_shadow: Option<GroundShadow>,
    width: usize,
    height: usize,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    /// Inverse depth per pixel, where `ids` holds a triangle (the ground's is computed where
    /// it is needed, not stored: it is a linear function of the pixel).
    zbuf: Vec<f32>,
    /// Triangle per pixel (`GROUND_ID`: the ground or nothing).
    ids: Vec<u32>,
    /// The target's unoccluded coverage (label), cleared after each frame.
    mask: Vec<bool>,
    /// Camera-frame vertices of this frame.
    cam: Vec<[f32; 3]>,
    /// The ground's colours per floor texel.
    ground: GroundTables,
    /// One row's depths, floor texels and shadow-mask texels.
    row_z: Vec<f32>,
    row_tex: Vec<u32>,
    row_sh: Vec<u32>,
}

/// The ground's colour per floor texel, lit by the key light and in shadow: the ground's
/// shading is the same everywhere but for its albedo and its shadow, so it is done once per
/// texel here instead of once per pixel.
#[derive(Debug, Clone)]
struct GroundTables {
    lit: Vec<[u8; 3]>,
    dark: Vec<[u8; 3]>,
    inv_texel: f32,
}

impl GroundTables {
    fn new(g: &World) -> Self {
        let shade = |lit: bool| {
            g.floor
                .texels
                .iter()
                .map(|c| {
                    let a = [f32::from(c[0]), f32::from(c[1]), f32::from(c[2])];
                    // The same rule as `World::shade` for the ground (no highlight).
                    let s = g.shade(
                        super::world::GROUND_TEXEL,
                        [0.0; 3],
                        [0.0, 0.0, 1.0],
                        [0.0, 0.0, -1.0],
                        lit,
                        false,
                    );
                    [
                        (a[0] * s[0]) as u8,
                        (a[1] * s[1]) as u8,
                        (a[2] * s[2]) as u8,
                    ]
                })
                .collect()
        };
        GroundTables {
            lit: shade(true),
            dark: shade(false),
            inv_texel: g.floor.inv_texel,
        }
    }
}

impl Raster {
    /// The mesh and shadow map of a world, buffers for a view.
    pub fn new(world: &World, view: &View) -> Self {
        let mut mesh = Mesh::default();
        // The target first: its triangles are `0..target`.
        if let Some(t) = world.bricks.first() {
            mesh.brick(t);
        }
        let target = mesh.tris.len();
        for b in world.bricks.iter().skip(1) {
            mesh.brick(b);
        }
        for b in &world.boxes {
            mesh.cube(b);
        }
        let shadow = if world.shadows {
            ShadowMap::new(&mesh, world.light)
        } else {
            None
        };
        let ground_shadow = if world.shadows {
            GroundShadow::new(&mesh, world.light, world.ground_z)
        } else {
            None
        };
        let n = view.width * view.height;
        Raster {
            ground: GroundTables::new(world),
            row_z: vec![0.0; view.width],
            row_tex: vec![0; view.width],
            row_sh: vec![0; view.width],
            ground_shadow,
            cam: Vec::with_capacity(mesh.verts.len()),
            mesh,
            target,
            shadow,
            width: view.width,
            height: view.height,
            fx: view.fx as f32,
            fy: view.fy as f32,
            cx: view.cx as f32,
            cy: view.cy as f32,
            zbuf: vec![0.0; n],
            ids: vec![GROUND_ID; n],
            mask: vec![false; n],
        }
    }

    /// Renders a frame from `o` (relative to the brick) with camera-to-world rotation `rm`.
    pub fn render<W: FnMut(usize, u16)>(
        &mut self,
        g: &World,
        o: [f32; 3],
        rm: [[f32; 3]; 3],
        near: f32,
        out: &mut Out<'_, '_, W>,
    ) -> FrameLabel {
        let (w, h) = (self.width, self.height);
        let (fx, fy, cx, cy) = (self.fx, self.fy, self.cx, self.cy);
        // The ground: inverse depth dz(u, v) / (ground − eye), linear in u and v.
        let height = g.ground_z - o[2];
        let (gu, gv, g0) = if height.abs() > 1e-9 {
            let k = 1.0 / height;
            (
                rm[2][0] / fx * k,
                rm[2][1] / fy * k,
                (rm[2][2] - rm[2][0] * cx / fx - rm[2][1] * cy / fy) * k,
            )
        } else {
            (0.0, 0.0, 0.0)
        };
        self.ids.fill(GROUND_ID);
        let ground_iz = move |x: usize, y: usize| gu * x as f32 + gv * y as f32 + g0;
        // Vertices into the camera frame (the transpose of `rm`).
        self.cam.clear();
        self.cam.extend(self.mesh.verts.iter().map(|p| {
            let d = sub(*p, o);
            [
                rm[0][0] * d[0] + rm[1][0] * d[1] + rm[2][0] * d[2],
                rm[0][1] * d[0] + rm[1][1] * d[1] + rm[2][1] * d[2],
                rm[0][2] * d[0] + rm[1][2] * d[1] + rm[2][2] * d[2],
            ]
        }));
        let project = |p: [f32; 3]| {
            let iz = 1.0 / p[2];
            [fx * p[0] * iz + cx, fy * p[1] * iz + cy, iz]
        };
        let mut full = [usize::MAX, usize::MAX, 0usize, 0usize];
        let mut any_full = false;
        for (t, (tri, s)) in self.mesh.tris.iter().zip(&self.mesh.surfs).enumerate() {
            // Back faces: the eye behind the face's plane.
            if dot(s.normal, o) <= s.offset {
                continue;
            }
            let [a, b, c] = tri.map(|i| self.cam[i as usize]);
            let mut poly = [[0.0f32; 3]; 4];
            let n = clip_near([a, b, c], near, &mut poly);
            for k in 1..n.saturating_sub(1) {
                let (pa, pb, pc) = (project(poly[0]), project(poly[k]), project(poly[k + 1]));
                let (zbuf, ids) = (&mut self.zbuf, &mut self.ids);
                let id = t as u32;
                fill(w, h, pa, pb, pc, |i, x, y, iz| {
                    // In front of what is there: the triangle drawn so far, or the ground.
                    let front = if ids[i] == GROUND_ID {
                        iz >= ground_iz(x, y)
                    } else {
                        iz > zbuf[i]
                    };
                    if front {
                        zbuf[i] = iz;
                        ids[i] = id;
                    }
                });
                if t < self.target {
                    let mask = &mut self.mask;
                    fill(w, h, pa, pb, pc, |i, _, _, _| mask[i] = true);
                    any_full = true;
                    for q in [pa, pb, pc] {
                        let (x, y) = (q[0].max(0.0), q[1].max(0.0));
                        full[0] = full[0].min(x as usize);
                        full[1] = full[1].min(y as usize);
                        full[2] = full[2].max(x.ceil() as usize);
                        full[3] = full[3].max(y.ceil() as usize);
                    }
                }
            }
        }
        let mut label = FrameLabel::default();
        // The target's unoccluded coverage, over the box its triangles span (and cleared).
        if any_full {
            let mut bx = [
                f32::INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NEG_INFINITY,
            ];
            let (x1, y1) = (full[2].min(w - 1), full[3].min(h - 1));
            for v in full[1]..=y1 {
                for u in full[0]..=x1 {
                    let m = &mut self.mask[v * w + u];
                    if *m {
                        *m = false;
                        label.total_pixels += 1;
                        grow(&mut bx, u, v);
                    }
                }
            }
            if label.total_pixels > 0 {
                label.full_box = Some(bx);
            }
        }
        // Shading, a row at a time: first the passes that vectorise (depth, the ground
        // point, its texel and shadow-mask indices, for every pixel of the row), then one
        // pass per pixel: the ground's fast path reads its lit or shadowed colour from
        // tables; objects (and the ground where the mask cannot serve) are shaded in full.
        let mut vis = [
            f32::INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
        ];
        let up = [0.0, 0.0, 1.0];
        let ground_faces = g.faces_light(up);
        let target = self.target as u32;
        let shadow = self.shadow.as_ref();
        let ground_shadow = self.ground_shadow.as_ref();
        // The fast path needs the ground's shadows from the mask, or no shadows at all.
        let fast = ground_shadow.is_some() || shadow.is_none();
        let tables = &self.ground;
        let du = [rm[0][0] / fx, rm[1][0] / fx, rm[2][0] / fx];
        let x0 = -cx / fx;
        let (tinv, mask) = (tables.inv_texel, TILE as i32 - 1);
        // Added before the truncation to the texel: a multiple of the tile that keeps the
        // coordinate positive, so truncation is the floor and the mask takes the offset away.
        let toff = (TILE * 256) as f32;
        let (smin, sh_ymin, sinv, sw, shh) = ground_shadow.map_or((0.0, 0.0, 0.0, 1.0, 1.0), |m| {
            (m.min[0], m.min[1], m.inv_texel, m.w as f32, m.h as f32)
        });
        let (rz, rtex, rsh) = (&mut self.row_z, &mut self.row_tex, &mut self.row_sh);
        for v in 0..h {
            let yv = (v as f32 - cy) / fy;
            // The world ray of pixel (0, v); `du` is its step along the row.
            let d0 = [
                rm[0][0] * x0 + rm[0][1] * yv + rm[0][2],
                rm[1][0] * x0 + rm[1][1] * yv + rm[1][2],
                rm[2][0] * x0 + rm[2][1] * yv + rm[2][2],
            ];
            let row = v * w;
            let ids = &self.ids[row..row + w];
            let zb = &self.zbuf[row..row + w];
            let base = gv * v as f32 + g0;
            for (u, ((z, id), zo)) in rz.iter_mut().zip(ids).zip(zb).enumerate() {
                let iz = if *id == GROUND_ID {
                    gu * u as f32 + base
                } else {
                    *zo
                };
                *z = if iz > 0.0 { 1.0 / iz } else { 0.0 };
            }
            for (u, ((z, t), k)) in rz
                .iter()
                .zip(rtex.iter_mut())
                .zip(rsh.iter_mut())
                .enumerate()
            {
                let uf = u as f32;
                let px = o[0] + z * (d0[0] + du[0] * uf);
                let py = o[1] + z * (d0[1] + du[1] * uf);
                let tx = ((px * tinv + toff) as i32) & mask;
                let ty = ((py * tinv + toff) as i32) & mask;
                *t = (ty * TILE as i32 + tx) as u32;
                // Clamped into the mask: its border texels are never shadowed.
                let sx = ((px - smin) * sinv + 0.5).max(0.0).min(sw - 1.0) as u32;
                let sy = ((py - sh_ymin) * sinv + 0.5).max(0.0).min(shh - 1.0) as u32;
                *k = sy * sw as u32 + sx;
            }
            for u in 0..w {
                let i = row + u;
                let id = ids[u];
                let z = rz[u];
                if z <= 0.0 {
                    out.miss(i, g.background);
                    continue;
                }
                if id == GROUND_ID && fast {
                    let t = rtex[u] as usize;
                    let dark = ground_shadow.is_some_and(|m| m.bit(rsh[u] as usize));
                    let c = if dark {
                        tables.dark.get(t)
                    } else {
                        tables.lit.get(t)
                    };
                    out.hit_u8(i, c.copied().unwrap_or_default(), z);
                    continue;
                }
                let uf = u as f32;
                let d = [d0[0] + du[0] * uf, d0[1] + du[1] * uf, d0[2] + du[2] * uf];
                let p = [o[0] + z * d[0], o[1] + z * d[1], o[2] + z * d[2]];
                let (material, n, lit) = if id == GROUND_ID {
                    let lit = ground_faces && shadow.is_none_or(|m| !m.occluded(p, up, 0.0));
                    (super::world::GROUND, up, lit)
                } else {
                    let s = &self.mesh.surfs[id as usize];
                    if id < target {
                        label.visible_pixels += 1;
                        grow(&mut vis, u, v);
                    }
                    let (n, lift) = match s.axis {
                        Some(a) => (normalise([p[0] - a[0], p[1] - a[1], 0.0]), 0.05 * a[2]),
                        None => (s.normal, 0.0),
                    };
                    let lit = g.faces_light(n) && shadow.is_none_or(|m| !m.occluded(p, n, lift));
                    (s.material, n, lit)
                };
                let c = g.shade(material, p, n, d, lit, false);
                out.hit(i, c, z);
            }
        }
        if label.visible_pixels > 0 {
            label.visible_box = Some(vis);
        }
        label
    }
}

fn grow(bx: &mut [f32; 4], u: usize, v: usize) {
    let (u, v) = (u as f32, v as f32);
    bx[0] = bx[0].min(u);
    bx[1] = bx[1].min(v);
    bx[2] = bx[2].max(u + 1.0);
    bx[3] = bx[3].max(v + 1.0);
}

/// Clips a camera-frame triangle to `z ≥ near` (Sutherland–Hodgman, one plane): the polygon
/// (0, 3 or 4 vertices) in `out`, its vertex count returned.
fn clip_near(tri: [[f32; 3]; 3], near: f32, out: &mut [[f32; 3]; 4]) -> usize {
    if tri.iter().all(|p| p[2] >= near) {
        out[..3].copy_from_slice(&tri);
        return 3;
    }
    let mut n = 0;
    for k in 0..3 {
        let (p, q) = (tri[k], tri[(k + 1) % 3]);
        let (pin, qin) = (p[2] >= near, q[2] >= near);
        if pin && n < 4 {
            out[n] = p;
            n += 1;
        }
        if pin != qin && n < 4 {
            let t = (near - p[2]) / (q[2] - p[2]);
            out[n] = [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]), near];
            n += 1;
        }
    }
    n
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn fill_covers_each_pixel_centre_once_across_a_shared_edge() {
        let (w, h) = (40, 30);
        let mut count = vec![0u32; w * h];
        // A quad as two triangles; its pixel centres inside: x 3..=30, y 2..=20.
        let a = [2.5, 1.5, 1.0];
        let b = [30.5, 1.5, 1.0];
        let c = [30.5, 20.5, 1.0];
        let d = [2.5, 20.5, 1.0];
        fill(w, h, a, b, c, |i, _, _, _| count[i] += 1);
        fill(w, h, a, c, d, |i, _, _, _| count[i] += 1);
        let covered = count.iter().filter(|c| **c > 0).count();
        assert_eq!(covered, 28 * 19);
        // The diagonal's centres may be hit twice; no more.
        assert!(count.iter().all(|c| *c <= 2));
        // Values interpolate linearly.
        let mut vals = vec![0.0f32; w * h];
        fill(
            w,
            h,
            [0.0, 0.0, 0.0],
            [39.0, 0.0, 39.0],
            [0.0, 29.0, 0.0],
            |i, _, _, v| vals[i] = v,
        );
        assert!((vals[5 * w + 10] - 10.0).abs() < 1e-4);
    }

    #[test]
    fn near_clipping_keeps_the_front_part() {
        let mut out = [[0.0; 3]; 4];
        let n = clip_near(
            [[0.0, 0.0, -1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]],
            0.1,
            &mut out,
        );
        assert_eq!(n, 4);
        assert!(out[..n].iter().all(|p| p[2] >= 0.1 - 1e-6));
        let n = clip_near(
            [[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, 1.0]],
            0.1,
            &mut out,
        );
        assert_eq!(n, 3);
        let n = clip_near(
            [[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, -1.0]],
            0.1,
            &mut out,
        );
        assert_eq!(n, 0);
    }
}
