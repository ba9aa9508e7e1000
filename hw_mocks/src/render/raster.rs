//! The rasteriser: the world as triangles, drawn with a depth buffer, the ground plane
//! written analytically, shadows from a shadow map.
//!
//! Why it is fast where the ray caster is slow:
//! - **Visibility per polygon, not per pixel × object.** Each object's faces (a box's
//!   quads, a stud's facets and its 16-sided top: convex planar polygons) are projected once
//!   a frame and filled span by span (the span of a row is solved from the edge equations,
//!   so the inner loop is a branch-free depth test that vectorises); a pixel costs the same
//!   however many objects the world holds.
//! - **The ground costs no division.** Inverse depth along a pixel's ray to a plane is linear
//!   in `(u, v)`: the depth buffer is initialised with the ground's inverse depth, one
//!   multiply-add a pixel, and the objects are drawn over it.
//! - **Shadows are looked up, not traced.** The light is directional and the scene is static,
//!   so the shadow map (an orthographic depth map along the light over every object) is
//!   drawn once when the renderer is built; a lit pixel costs one texel read.
//! - **Inverse depth is stored** (`1/z`, larger is nearer): it is what interpolates linearly
//!   in screen space, 0 means "nothing", and the far sky needs no special case.
//!
//! - **Shading in row passes.** A row is shaded in passes over contiguous arrays that the
//!   compiler vectorises (depth, the ground point and its texel and shadow-mask indices, the
//!   noise, the clamping, the Z16 conversion; float-to-integer conversions by the float's
//!   own rounding, [`round_i`], since baseline x86-64 has no saturating vector conversion),
//!   and in runs of pixels of one face: the ground from a table per floor texel, an object's
//!   run with its face's values held fixed. A face the shadow map proves never shadowed
//!   ([`ShadowMap::never_occluded`], once per renderer) skips the per-pixel lookup.
//!
//! Studs are 16-sided prisms whose side normals are recomputed from the stud's axis per pixel
//! (so their highlights are round); their radius is the one that keeps the stud's area.

use super::world::{BoxShape, BrickShape, TILE, World, dot, floor_i};
use super::{DepthOut, FrameLabel, Out, View};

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

/// The scene's triangles (for the shadow map and mask) and the convex planar polygons they
/// fan (a box's face, a stud's facet or top: what a frame draws, a span per row each).
#[derive(Debug, Clone, Default)]
struct Mesh {
    verts: Vec<[f32; 3]>,
    tris: Vec<[u32; 3]>,
    surfs: Vec<Surface>,
    polys: Vec<Poly>,
    /// The polygons' vertex indices, in order around each.
    corners: Vec<u32>,
}

/// A convex planar polygon of the mesh.
#[derive(Debug, Clone, Copy)]
struct Poly {
    /// Its corners: `corners[first..first + len]`.
    first: u32,
    len: u32,
    /// Its triangles: `tris[tri..tri + len - 2]`.
    tri: u32,
    surf: Surface,
}

/// Most corners of a polygon (a stud's top), one more after near clipping.
const MAX_CORNERS: usize = STUD_SIDES + 1;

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

    /// A convex planar polygon (corners in order around it) facing `outward`, and its fan
    /// of triangles.
    fn poly(&mut self, v: &[u32], outward: [f32; 3], axis: Option<[f32; 3]>, material: u32) {
        let tri = self.tris.len() as u32;
        for k in 1..v.len().saturating_sub(1) {
            self.tri([v[0], v[k], v[k + 1]], outward, axis, material);
        }
        if let Some(surf) = self.surfs.get(tri as usize).copied() {
            self.polys.push(Poly {
                first: self.corners.len() as u32,
                len: v.len() as u32,
                tri,
                surf,
            });
            self.corners.extend_from_slice(v);
        }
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
                self.poly(
                    &[corners[0], corners[1], corners[3], corners[2]],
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
                self.poly(
                    &[bottom[k], bottom[k1], top[k1], top[k]],
                    outward,
                    Some(axis),
                    b.material,
                );
            }
            self.poly(&top, [0.0, 0.0, 1.0], None, b.material);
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

    /// Whether [`ShadowMap::occluded`] is false at every point of the flat triangle
    /// `tri` (normal `n`, facing the light), whatever the point (a conservative test, done
    /// once per triangle when the renderer is built, so that its pixels skip the lookup).
    ///
    /// Every point `p` of the triangle is looked up at `q = p + k·n`, a point of the
    /// triangle moved by `k`, in the texel nearest its projection; `q`'s light depth is that
    /// moved triangle's plane `D(s, t)`, linear in the map's texel coordinates. So the test
    /// holds for every point where, for each texel `(i, j)` the moved triangle's projection
    /// can round to, the map is no nearer the light than the plane's least value over the
    /// texel (`D(i, j) − (|∂D/∂s| + |∂D/∂t|) / 2`) plus the lookup's one-texel allowance,
    /// less half a texel more for the rounding of a pixel's point.
    fn never_occluded(&self, tri: [[f32; 3]; 3], n: [f32; 3]) -> bool {
        let k = 2.0 * self.texel;
        let q = tri.map(|p| {
            let q = [p[0] + n[0] * k, p[1] + n[1] * k, p[2] + n[2] * k];
            [
                (dot(q, self.e1) - self.min[0]) * self.inv_texel,
                (dot(q, self.e2) - self.min[1]) * self.inv_texel,
                dot(q, self.light),
            ]
        });
        let (d1, d2) = (sub(q[1], q[0]), sub(q[2], q[0]));
        let area = d1[0] * d2[1] - d1[1] * d2[0];
        // Nearly edge-on to the light: the plane's slope is unbounded; test per pixel.
        if area.is_nan() || area.abs() <= 1e-3 {
            return false;
        }
        let a = (d1[2] * d2[1] - d2[2] * d1[1]) / area;
        let b = (d2[2] * d1[0] - d1[2] * d2[0]) / area;
        let c = q[0][2] - a * q[0][0] - b * q[0][1];
        let slack = 0.5 * (a.abs() + b.abs()) + 0.5 * self.texel;
        let lo = |i: usize| q.iter().map(|p| p[i]).fold(f32::MAX, f32::min);
        let hi = |i: usize| q.iter().map(|p| p[i]).fold(f32::MIN, f32::max);
        // The texels the projections round to, a texel more each side.
        let range = |lo: f32, hi: f32, n: usize| {
            let first = (lo + 0.5).floor() - 1.0;
            let last = (hi + 0.5).floor() + 1.0;
            if !(last >= 0.0 && first < n as f32) {
                return None;
            }
            Some((first.max(0.0) as usize, (last.min(n as f32 - 1.0)) as usize))
        };
        let (Some((i0, i1)), Some((j0, j1))) =
            (range(lo(0), hi(0), self.w), range(lo(1), hi(1), self.h))
        else {
            // Outside the map: nothing covers it.
            return true;
        };
        for j in j0..=j1 {
            let row = &self.depth[j * self.w..(j + 1) * self.w];
            for (m, i) in row[i0..=i1].iter().zip(i0..) {
                let plane = a * i as f32 + b * j as f32 + c;
                if *m > plane - slack + self.texel {
                    return false;
                }
            }
        }
        true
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
}

/// Fills a screen-space triangle (`[x, y, value]` per vertex; pixel centres at integer
/// coordinates) pixel by pixel, calling `put(index, x, y, value)` for every pixel centre
/// inside, with `value` interpolated linearly. Either orientation.
#[inline(always)]
fn fill(
    width: usize,
    height: usize,
    a: [f32; 3],
    b: [f32; 3],
    c: [f32; 3],
    mut put: impl FnMut(usize, usize, usize, f32),
) {
    fill_spans(width, height, a, b, c, |row, y, xs, xe, v0, dv| {
        let mut v = v0;
        for x in xs..=xe {
            put(row + x, x, y, v);
            v += dv;
        }
    });
}

/// As [`fill`], a row's span at a time: `span(row start index, y, first x, last x, value at
/// the first x, its step along x)`, with `first x <= last x < width`.
#[inline(always)]
fn fill_spans(
    width: usize,
    height: usize,
    a: [f32; 3],
    b: [f32; 3],
    c: [f32; 3],
    mut span: impl FnMut(usize, usize, usize, usize, f32, f32),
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
    let recip = edges.map(|e| if e[0] != 0.0 { 1.0 / e[0] } else { 0.0 });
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
        for (e, r) in edges.iter().zip(&recip) {
            let k = e[1] * yf + e[2];
            if e[0] > 0.0 {
                lo = lo.max(-k * r);
            } else if e[0] < 0.0 {
                hi = hi.min(-k * r);
            } else if k < 0.0 {
                hi = -1.0;
            }
        }
        if lo.is_nan() || hi.is_nan() || lo > hi {
            continue;
        }
        let xs = (ceil(lo) as usize).max(x0i);
        let xe = (floor(hi).max(0.0) as usize).min(x1i);
        if xs <= xe {
            span(y * width, y, xs, xe, pa * xs as f32 + pb * yf + pc, pa);
        }
    }
}

/// What shading needs of a triangle. Consecutive triangles that need the same (the two of
/// a box's face, the sides of a stud) share one, a "face": the id buffer holds faces, so a
/// run of pixels of one face is shaded as one.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TriShade {
    /// The face normal (flat faces; 0 for a stud's side, whose normal is the axis').
    n: [f32; 3],
    /// A stud side's axis `(x, y)`, and 1 (0 for flat faces).
    axis: [f32; 2],
    stud: f32,
    /// The shadow test's extra lift.
    lift: f32,
    albedo: [f32; 3],
    specular: f32,
    /// 1 where a pixel facing the light must look the shadow map up, 0 where the face is
    /// never in shadow ([`ShadowMap::never_occluded`]) or, flat, turned from the light.
    test: u8,
}

/// Scratch for one run of pixels of one triangle, structure of arrays (each as long as a
/// row).
#[derive(Debug, Clone)]
struct RunBuf {
    px: Vec<f32>,
    py: Vec<f32>,
    pz: Vec<f32>,
    nx: Vec<f32>,
    ny: Vec<f32>,
    lam: Vec<f32>,
    lit: Vec<f32>,
    /// The highlight's table index.
    sx: Vec<i32>,
    kd: Vec<f32>,
}

/// What a run needs of its row: the eye, the ray of the row's pixel 0 and its step.
#[derive(Debug, Clone, Copy)]
struct RowRays {
    o: [f32; 3],
    d0: [f32; 3],
    du: [f32; 3],
}

impl RunBuf {
    fn new(w: usize) -> Self {
        let f = || vec![0.0f32; w];
        RunBuf {
            px: f(),
            py: f(),
            pz: f(),
            nx: f(),
            ny: f(),
            lam: f(),
            lit: f(),
            sx: vec![0; w],
            kd: f(),
        }
    }

    /// Shades pixels `u0..u0 + z.len()` of a row (depths `z`), all of triangle `t`, into
    /// `rc` (3 a pixel, from `u0`): `World::shade`'s rule with the highlight table
    /// (`exact = false`), in loops over the run that vectorise (the triangle's values are
    /// the same for all of it), the shadow lookups and table reads one by one between them.
    #[allow(clippy::too_many_arguments)]
    fn shade(
        &mut self,
        g: &World,
        shadow: Option<&ShadowMap>,
        rays: RowRays,
        u0: usize,
        z: &[f32],
        t: &TriShade,
        ramp: &[f32],
        rc: &mut [i16],
    ) {
        let RowRays { d0, du, .. } = rays;
        let n = z.len();
        let l = g.light;
        let (Some(ramp), Some(rc)) = (ramp.get(u0..u0 + n), rc.get_mut(3 * u0..3 * (u0 + n)))
        else {
            return;
        };
        let stud = t.stud > 0.0;
        let (amb, dif) = (g.ambient, g.diffuse);
        let a = t.albedo;
        // A flat face with no shadow test: the same normal, diffuse term and light at every
        // pixel; without a highlight, the same colour.
        if !stud && t.test == 0 {
            let lam0 = dot(t.n, l);
            if t.specular <= 0.0 || lam0 <= 0.0 {
                let kd = amb + dif * lam0.max(0.0);
                let c = a.map(|x| (x * kd) as i16);
                for px in rc.chunks_exact_mut(3) {
                    px.copy_from_slice(&c);
                }
                return;
            }
            self.nx[..n].fill(t.n[0]);
            self.ny[..n].fill(t.n[1]);
            self.lam[..n].fill(lam0);
            self.lit[..n].fill(1.0);
        } else {
            self.normals_and_shadows(shadow, rays, z, t, ramp, l);
        }
        let (nx, ny, lam) = (&self.nx[..n], &self.ny[..n], &self.lam[..n]);
        let (lit, sx, kd) = (&self.lit[..n], &mut self.sx[..n], &mut self.kd[..n]);
        let table = super::world::SPEC_TABLE as f32;
        for k in 0..n {
            let uf = ramp[k];
            let d = [d0[0] + du[0] * uf, d0[1] + du[1] * uf, d0[2] + du[2] * uf];
            let nn = [nx[k], ny[k], if stud { 0.0 } else { t.n[2] }];
            let lambert = lam[k].max(0.0) * lit[k];
            kd[k] = amb + dif * lambert;
            let dl = 1.0 / (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let hv = [l[0] - d[0] * dl, l[1] - d[1] * dl, l[2] - d[2] * dl];
            let hl = (hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2])
                .sqrt()
                .max(1e-6);
            let x = ((nn[0] * hv[0] + nn[1] * hv[1] + nn[2] * hv[2]) / hl).clamp(0.0, 1.0);
            // No highlight: index -1 (reads nothing).
            let s = round_i((x * table - 0.5).max(0.0));
            sx[k] = if t.specular > 0.0 && lambert > 0.0 {
                s
            } else {
                -1
            };
        }
        let spec = g.spec_table();
        for ((c, kd), sx) in rc.chunks_exact_mut(3).zip(kd.iter()).zip(sx.iter()) {
            let s = if *sx >= 0 {
                spec.get(*sx as usize).copied().unwrap_or(1.0) * t.specular
            } else {
                0.0
            };
            // `as` saturates (NaN to 0); the colour is truncated.
            c[0] = (a[0] * kd + s) as i16;
            c[1] = (a[1] * kd + s) as i16;
            c[2] = (a[2] * kd + s) as i16;
        }
    }

    /// [`RunBuf::shade`]'s points, normals (a stud side's from its axis), `n · light` and
    /// shadow tests, for a run of `z.len()` pixels from `ramp[0]`.
    fn normals_and_shadows(
        &mut self,
        shadow: Option<&ShadowMap>,
        rays: RowRays,
        z: &[f32],
        t: &TriShade,
        ramp: &[f32],
        l: [f32; 3],
    ) {
        let RowRays { o, d0, du } = rays;
        let n = z.len().min(ramp.len());
        let (px, py, pz) = (&mut self.px[..n], &mut self.py[..n], &mut self.pz[..n]);
        let (nx, ny, lam) = (&mut self.nx[..n], &mut self.ny[..n], &mut self.lam[..n]);
        let lit = &mut self.lit[..n];
        let stud = t.stud > 0.0;
        for k in 0..n {
            let uf = ramp[k];
            let (dx, dy, dz) = (d0[0] + du[0] * uf, d0[1] + du[1] * uf, d0[2] + du[2] * uf);
            let p = [o[0] + z[k] * dx, o[1] + z[k] * dy, o[2] + z[k] * dz];
            px[k] = p[0];
            py[k] = p[1];
            pz[k] = p[2];
            // A stud side's normal from its axis (horizontal), else the face's.
            let nn = if stud {
                let (sx, sy) = (p[0] - t.axis[0], p[1] - t.axis[1]);
                let r = 1.0 / (sx * sx + sy * sy).sqrt().max(1e-30);
                [sx * r, sy * r, 0.0]
            } else {
                t.n
            };
            nx[k] = nn[0];
            ny[k] = nn[1];
            lam[k] = nn[0] * l[0] + nn[1] * l[1] + nn[2] * l[2];
        }
        for k in 0..n {
            let faces = lam[k] > 0.0;
            lit[k] = f32::from(u8::from(faces));
            if faces && t.test != 0 {
                let nn = [nx[k], ny[k], if stud { 0.0 } else { t.n[2] }];
                if shadow.is_some_and(|m| m.occluded([px[k], py[k], pz[k]], nn, t.lift)) {
                    lit[k] = 0.0;
                }
            }
        }
    }
}

/// The rasteriser's mesh, shadow map and frame-sized buffers.
#[derive(Debug, Clone)]
pub(crate) struct Raster {
    mesh: Mesh,
    /// Polygons `0..target` are the target brick's.
    target: usize,
    /// Each polygon's face (its index in `shade`); faces `0..target_faces` are the
    /// target's.
    face: Vec<u32>,
    target_faces: usize,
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
    /// One row's depths (metres), floor texels, shadow-mask texels, colours before the
    /// noise (3 a pixel) and Z16 depths.
    row_z: Vec<f32>,
    row_tex: Vec<u32>,
    row_sh: Vec<u32>,
    row_c: Vec<i16>,
    row_d: Vec<u16>,
    /// `0.0, 1.0, ..`: a row's `u as f32`.
    ramp: Vec<f32>,
    /// Per triangle, what shading needs of it.
    shade: Vec<TriShade>,
    /// Scratch for a run of object pixels.
    run: RunBuf,
}

/// The ground's colour per floor texel, lit by the key light and in shadow: the ground's
/// shading is the same everywhere but for its albedo and its shadow, so it is done once per
/// texel here instead of once per pixel. One table, lit texels first, then the shadowed
/// ones; 4 bytes an entry (one load).
#[derive(Debug, Clone)]
struct GroundTables {
    colours: Vec<[u8; 4]>,
    inv_texel: f32,
}

/// Texels of the floor's tile.
const TILE2: usize = TILE * TILE;

impl GroundTables {
    fn new(g: &World) -> Self {
        let mut colours = Vec::with_capacity(2 * TILE2);
        for lit in [true, false] {
            // The same rule as `World::shade` for the ground (no highlight).
            let s = g.shade(
                super::world::GROUND_TEXEL,
                [0.0; 3],
                [0.0, 0.0, 1.0],
                [0.0, 0.0, -1.0],
                lit,
                false,
            );
            colours.extend(g.floor.texels.iter().map(|c| {
                [
                    (f32::from(c[0]) * s[0]) as u8,
                    (f32::from(c[1]) * s[1]) as u8,
                    (f32::from(c[2]) * s[2]) as u8,
                    0,
                ]
            }));
        }
        colours.resize(2 * TILE2, [0; 4]);
        GroundTables {
            colours,
            inv_texel: g.floor.inv_texel,
        }
    }
}

impl Raster {
    /// The mesh and shadow map of a world, buffers for a view.
    pub fn new(world: &World, view: &View) -> Self {
        let mut mesh = Mesh::default();
        // The target first: its polygons are `0..target`.
        if let Some(t) = world.bricks.first() {
            mesh.brick(t);
        }
        let target = mesh.polys.len();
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
        let per_poly = mesh.polys.iter().map(|p| {
            let s = &p.surf;
            let m = world.materials.get(s.material as usize).copied();
            let m = m.unwrap_or(super::world::Material {
                albedo: [0.0; 3],
                specular: 0.0,
            });
            TriShade {
                n: if s.axis.is_some() { [0.0; 3] } else { s.normal },
                axis: s.axis.map_or([0.0; 2], |a| [a[0], a[1]]),
                stud: if s.axis.is_some() { 1.0 } else { 0.0 },
                lift: s.axis.map_or(0.0, |a| 0.05 * a[2]),
                albedo: m.albedo,
                specular: m.specular,
                test: u8::from(shadow.as_ref().is_some_and(|m| {
                    // (A flat face turned from the light is never lit: nothing to test.)
                    s.axis.is_some()
                        || (dot(s.normal, world.light) > 0.0
                            && !(p.tri..p.tri + p.len.saturating_sub(2)).all(|t| {
                                mesh.tris.get(t as usize).is_some_and(|t| {
                                    m.never_occluded(t.map(|i| mesh.verts[i as usize]), s.normal)
                                })
                            }))
                })),
            }
        });
        // Polygon to face; the target's faces first (`0..target_faces`).
        let (mut shade, mut face) = (Vec::<TriShade>::new(), Vec::new());
        let mut target_faces = 0;
        for (t, ts) in per_poly.enumerate() {
            if t == target {
                target_faces = shade.len();
            }
            if t == target || shade.last() != Some(&ts) {
                shade.push(ts);
            }
            face.push(shade.len() as u32 - 1);
        }
        if target == mesh.polys.len() {
            target_faces = shade.len();
        }
        Raster {
            ground: GroundTables::new(world),
            face,
            target_faces,
            row_z: vec![0.0; view.width],
            row_tex: vec![0; view.width],
            row_sh: vec![0; view.width],
            row_c: vec![0; 3 * view.width],
            row_d: vec![0; view.width],
            ramp: (0..view.width).map(|u| u as f32).collect(),
            shade,
            run: RunBuf::new(view.width),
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
    pub fn render<D: DepthOut>(
        &mut self,
        g: &World,
        o: [f32; 3],
        rm: [[f32; 3]; 3],
        near: f32,
        out: &mut Out<'_, '_, D>,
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
        // `u as f32` for u in 0..width: a usize has no vector conversion on baseline x86-64.
        let ramp = &self.ramp[..];
        // The depth buffer starts as the ground (not positive: the sky), the ids as none.
        self.ids.fill(GROUND_ID);
        for (v, zr) in self.zbuf.chunks_exact_mut(w).enumerate() {
            let base = gv * v as f32 + g0;
            for (z, uf) in zr.iter_mut().zip(ramp) {
                *z = gu * uf + base;
            }
        }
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
        let mut cam = [[0.0f32; 3]; MAX_CORNERS];
        let mut clipped = [[0.0f32; 3]; MAX_CORNERS + 1];
        let mut screen = [[0.0f32; 3]; MAX_CORNERS + 1];
        for (t, p) in self.mesh.polys.iter().enumerate() {
            let s = &p.surf;
            // Back faces: the eye behind the face's plane.
            if dot(s.normal, o) <= s.offset {
                continue;
            }
            let (first, len) = (p.first as usize, (p.len as usize).min(MAX_CORNERS));
            let Some(corners) = self.mesh.corners.get(first..first + len) else {
                continue;
            };
            for (c, i) in cam.iter_mut().zip(corners) {
                *c = self.cam.get(*i as usize).copied().unwrap_or([0.0; 3]);
            }
            let n = clip_poly_near(&cam[..len], near, &mut clipped);
            if n < 3 {
                continue;
            }
            for (q, c) in screen.iter_mut().zip(&clipped[..n]) {
                *q = project(*c);
            }
            let pts = &screen[..n];
            let (zbuf, ids) = (&mut self.zbuf, &mut self.ids);
            let id = self.face.get(t).copied().unwrap_or(GROUND_ID);
            fill_poly(w, h, pts, |row, xs, xe, v0, dv| {
                // In front of what is there (a polygon or the ground): branch-free
                // selects over the span, which vectorise.
                let (zs, is) = (
                    &mut zbuf[row + xs..=row + xe],
                    &mut ids[row + xs..=row + xe],
                );
                for ((z, i), k) in zs.iter_mut().zip(is.iter_mut()).zip(ramp) {
                    let v = v0 + dv * k;
                    let front = v >= *z;
                    *z = if front { v } else { *z };
                    *i = if front { id } else { *i };
                }
            });
            if t < self.target {
                let mask = &mut self.mask;
                fill_poly(w, h, pts, |row, xs, xe, _, _| {
                    mask[row + xs..=row + xe].fill(true)
                });
                any_full = true;
                for q in pts {
                    let (x, y) = (q[0].max(0.0), q[1].max(0.0));
                    full[0] = full[0].min(x as usize);
                    full[1] = full[1].min(y as usize);
                    full[2] = full[2].max(x.ceil() as usize);
                    full[3] = full[3].max(y.ceil() as usize);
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
        // Shading, a row at a time, in passes over the whole row that vectorise (depth, the
        // ground point, its texel and shadow-mask indices; the ground's colour from the
        // tables; the noise, the clamping and the Z16 conversion), and one pass over the
        // row's object pixels alone, shaded in full.
        let mut vis = [
            f32::INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
        ];
        let up = [0.0, 0.0, 1.0];
        let ground_faces = g.faces_light(up);
        let target = self.target_faces as u32;
        let shadow = self.shadow.as_ref();
        let ground_shadow = self.ground_shadow.as_ref();
        // The fast path needs the ground's shadows from the mask, or no shadows at all.
        let fast = ground_shadow.is_some() || shadow.is_none();
        let tables = &self.ground.colours;
        let du = [rm[0][0] / fx, rm[1][0] / fx, rm[2][0] / fx];
        let x0 = -cx / fx;
        let (tinv, mask) = (self.ground.inv_texel, TILE as i32 - 1);
        let (smin, sh_ymin, sinv, sw, shh) = ground_shadow.map_or((0.0, 0.0, 0.0, 1.0, 1.0), |m| {
            (m.min[0], m.min[1], m.inv_texel, m.w as f32, m.h as f32)
        });
        let sw_i = sw as i32;
        let no_bits: &[u64] = &[];
        let bits = ground_shadow.map_or(no_bits, |m| &m.bits[..]);
        let bg = g.background.map(i16::from);
        let (depth_k, depth_step) = (out.depth_k, out.rows.depth_step);
        let (rz, rtex, rsh) = (&mut self.row_z, &mut self.row_tex, &mut self.row_sh);
        let (rc, rd) = (&mut self.row_c, &mut self.row_d);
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
            for (z, iz) in rz.iter_mut().zip(zb) {
                *z = if *iz > 0.0 { 1.0 / *iz } else { 0.0 };
            }
            for (((z, t), k), uf) in rz.iter().zip(rtex.iter_mut()).zip(rsh.iter_mut()).zip(ramp) {
                let px = o[0] + z * (d0[0] + du[0] * uf);
                let py = o[1] + z * (d0[1] + du[1] * uf);
                let tx = round_i(px * tinv - 0.5) & mask;
                let ty = round_i(py * tinv - 0.5) & mask;
                *t = (ty * TILE as i32 + tx) as u32;
                // Clamped into the mask: its border texels are never shadowed.
                let sx = round_i(((px - smin) * sinv).max(0.0).min(sw - 1.0));
                let sy = round_i(((py - sh_ymin) * sinv).max(0.0).min(shh - 1.0));
                *k = (sy * sw_i + sx) as u32;
            }
            // The row in runs of one triangle, or of the ground and sky: the ground from its
            // tables (lit or shadowed by the mask), the objects shaded in full.
            let rays = RowRays { o, d0, du };
            let mut u = 0;
            while u < w {
                let id = ids[u];
                let end = ids[u..].iter().position(|i| *i != id).map_or(w, |k| u + k);
                if id == GROUND_ID {
                    for (((c, z), t), k) in rc[3 * u..3 * end]
                        .chunks_exact_mut(3)
                        .zip(&rz[u..end])
                        .zip(&rtex[u..end])
                        .zip(&rsh[u..end])
                    {
                        let k = *k as usize;
                        let dark = bits.get(k >> 6).map_or(0, |b| (b >> (k & 63)) & 1) as usize;
                        let e = tables
                            .get((*t as usize & (TILE2 - 1)) + dark * TILE2)
                            .copied()
                            .unwrap_or_default();
                        let sky = *z <= 0.0;
                        c[0] = if sky { bg[0] } else { i16::from(e[0]) };
                        c[1] = if sky { bg[1] } else { i16::from(e[1]) };
                        c[2] = if sky { bg[2] } else { i16::from(e[2]) };
                    }
                } else {
                    if id < target {
                        label.visible_pixels += (end - u) as u32;
                        grow(&mut vis, u, v);
                        grow(&mut vis, end - 1, v);
                    }
                    if let Some(t) = self.shade.get(id as usize) {
                        self.run.shade(g, shadow, rays, u, &rz[u..end], t, ramp, rc);
                    }
                }
                u = end;
            }
            // The ground where the mask cannot serve, in full.
            if !fast {
                for (u, (id, z)) in ids.iter().zip(rz.iter()).enumerate() {
                    if *id != GROUND_ID || *z <= 0.0 {
                        continue;
                    }
                    let uf = u as f32;
                    let d = [d0[0] + du[0] * uf, d0[1] + du[1] * uf, d0[2] + du[2] * uf];
                    let p = [o[0] + z * d[0], o[1] + z * d[1], o[2] + z * d[2]];
                    let lit = ground_faces && shadow.is_none_or(|m| !m.occluded(p, up, 0.0));
                    let c = g.shade(super::world::GROUND, p, up, d, lit, false);
                    if let Some(px) = rc.get_mut(3 * u..3 * u + 3) {
                        px[0] = c[0] as i16;
                        px[1] = c[1] as i16;
                        px[2] = c[2] as i16;
                    }
                }
            }
            // Noise (integer colour steps, added to the truncated colour, then clamped;
            // depth rounded half up, 0 beyond the Z16 range and for the sky).
            let (cn, dn) = out.rows.row(v, w);
            if let Some(dst) = out.rgb.get_mut(3 * row..3 * (row + w)) {
                for ((o, c), n) in dst.iter_mut().zip(rc.iter()).zip(cn) {
                    *o = c.saturating_add(*n).clamp(0, 255) as u8;
                }
            }
            for ((d, z), n) in rd.iter_mut().zip(rz.iter()).zip(dn) {
                let x = (z * depth_k + f32::from(*n) * depth_step).max(0.0);
                let r = round_i(x.min(65536.0)) as u16;
                *d = if *z > 0.0 && x < 65535.5 { r } else { 0 };
            }
            out.depth.put_row(row, rd);
        }
        if label.visible_pixels > 0 {
            label.visible_box = Some(vis);
        }
        label
    }
}

/// `x` rounded to the nearest integer (ties to even) where `|x| < 2²²`, by the float's own
/// rounding when 1.5 · 2²³ is added (its mantissa then holds the integer): no conversion
/// instruction, which on baseline x86-64 has no saturating vector form, so the loops
/// around it vectorise. Larger or non-finite `x` give some integer (the callers clamp or
/// mask it).
#[inline(always)]
fn round_i(x: f32) -> i32 {
    ((x + 12_582_912.0).to_bits() as i32).wrapping_sub(0x4B40_0000)
}

fn grow(bx: &mut [f32; 4], u: usize, v: usize) {
    let (u, v) = (u as f32, v as f32);
    bx[0] = bx[0].min(u);
    bx[1] = bx[1].min(v);
    bx[2] = bx[2].max(u + 1.0);
    bx[3] = bx[3].max(v + 1.0);
}

/// Fills a convex screen-space polygon (`[x, y, value]` per corner, in order around it,
/// either orientation; `value` linear over it, as inverse depth is over a planar face) a
/// row's span at a time, as [`fill_spans`] fills a triangle: `span(row start index, first
/// x, last x, value at the first x, its step along x)`, with `first x <= last x < width`.
#[inline(always)]
fn fill_poly(
    width: usize,
    height: usize,
    pts: &[[f32; 3]],
    mut span: impl FnMut(usize, usize, usize, f32, f32),
) {
    let n = pts.len();
    if n < 3 {
        return;
    }
    // Twice the signed area (the shoelace), and the triangle of corners 0, i, i + 1 with the
    // largest area for the value's plane.
    let (mut area, mut best, mut bi) = (0.0f32, 0.0f32, 1);
    for i in 1..n - 1 {
        let (b, c) = (sub(pts[i], pts[0]), sub(pts[i + 1], pts[0]));
        let a = b[0] * c[1] - b[1] * c[0];
        area += a;
        if a.abs() > best {
            (best, bi) = (a.abs(), i);
        }
    }
    // (Also false for NaN: a polygon with a non-finite corner is skipped.)
    if area.is_nan() || area.abs() <= 1e-12 || best <= 1e-12 {
        return;
    }
    let sign = area.signum();
    let ceil = |x: f32| -floor_i(-x) as f32;
    let floor = |x: f32| floor_i(x) as f32;
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in pts {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let x0 = ceil(lo[0]).max(0.0);
    let x1 = floor(hi[0]).min(width as f32 - 1.0);
    let y0 = ceil(lo[1]).max(0.0);
    let y1 = floor(hi[1]).min(height as f32 - 1.0);
    if !(x0 <= x1 && y0 <= y1) {
        return;
    }
    // Edge p→q: inside where A·x + B·y + C ≥ 0; with 1/A for the span's ends.
    let mut edges = [[0.0f32; 4]; MAX_CORNERS + 1];
    for (i, e) in edges.iter_mut().enumerate().take(n) {
        let (p, q) = (pts[i], pts[(i + 1) % n]);
        let ea = -(q[1] - p[1]) * sign;
        let eb = (q[0] - p[0]) * sign;
        *e = [
            ea,
            eb,
            -(ea * p[0] + eb * p[1]),
            if ea != 0.0 { 1.0 / ea } else { 0.0 },
        ];
    }
    let edges = &edges[..n];
    // The value's plane, from the largest triangle of the fan.
    let (a, d1, d2) = (pts[0], sub(pts[bi], pts[0]), sub(pts[bi + 1], pts[0]));
    let ar = d1[0] * d2[1] - d1[1] * d2[0];
    let pa = -(d1[1] * d2[2] - d1[2] * d2[1]) / ar;
    let pb = -(d1[2] * d2[0] - d1[0] * d2[2]) / ar;
    let pc = a[2] - pa * a[0] - pb * a[1];
    let (x0i, x1i) = (x0 as usize, x1 as usize);
    for y in y0 as usize..=y1 as usize {
        let yf = y as f32;
        let (mut l, mut r) = (x0, x1);
        for e in edges {
            let k = e[1] * yf + e[2];
            if e[0] > 0.0 {
                l = l.max(-k * e[3]);
            } else if e[0] < 0.0 {
                r = r.min(-k * e[3]);
            } else if k < 0.0 {
                r = -1.0;
            }
        }
        if l.is_nan() || r.is_nan() || l > r {
            continue;
        }
        let xs = (ceil(l) as usize).max(x0i);
        let xe = (floor(r).max(0.0) as usize).min(x1i);
        if xs <= xe {
            span(y * width, xs, xe, pa * xs as f32 + pb * yf + pc, pa);
        }
    }
}

/// Clips a camera-frame convex polygon to `z ≥ near` (Sutherland–Hodgman, one plane): the
/// polygon (at most one corner more) in `out`, its corner count returned.
fn clip_poly_near(poly: &[[f32; 3]], near: f32, out: &mut [[f32; 3]; MAX_CORNERS + 1]) -> usize {
    let n = poly.len();
    if poly.iter().all(|p| p[2] >= near) {
        out[..n].copy_from_slice(poly);
        return n;
    }
    let mut m = 0;
    for k in 0..n {
        let (p, q) = (poly[k], poly[(k + 1) % n]);
        let (pin, qin) = (p[2] >= near, q[2] >= near);
        if pin && m < out.len() {
            out[m] = p;
            m += 1;
        }
        if pin != qin && m < out.len() {
            let t = (near - p[2]) / (q[2] - p[2]);
            out[m] = [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]), near];
            m += 1;
        }
    }
    m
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
    fn polygons_cover_what_their_fans_cover() {
        let (w, h) = (40, 30);
        // A convex hexagon, either orientation, against its triangle fan.
        let hex: Vec<[f32; 3]> = (0..6)
            .map(|k| {
                let a = k as f32 * std::f32::consts::TAU / 6.0 + 0.1;
                [
                    20.0 + 12.0 * a.cos(),
                    15.0 + 11.0 * a.sin(),
                    1.0 + 0.01 * k as f32,
                ]
            })
            .collect();
        let mut fan = vec![false; w * h];
        for k in 1..5 {
            fill(w, h, hex[0], hex[k], hex[k + 1], |i, _, _, _| fan[i] = true);
        }
        for pts in [hex.clone(), hex.iter().rev().copied().collect()] {
            let mut poly = vec![false; w * h];
            fill_poly(w, h, &pts, |row, xs, xe, _, _| {
                poly[row + xs..=row + xe].fill(true)
            });
            let differ = poly.iter().zip(&fan).filter(|(a, b)| a != b).count();
            // Pixel centres on the fan's inner diagonals may fall either way.
            assert!(differ <= 2, "{differ}");
            assert!(poly.iter().filter(|p| **p).count() > 250);
        }
    }

    #[test]
    fn near_clipping_keeps_the_front_part() {
        let mut out = [[0.0; 3]; MAX_CORNERS + 1];
        let n = clip_poly_near(
            &[[0.0, 0.0, -1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]],
            0.1,
            &mut out,
        );
        assert_eq!(n, 4);
        assert!(out[..n].iter().all(|p| p[2] >= 0.1 - 1e-6));
        let n = clip_poly_near(
            &[[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, 1.0]],
            0.1,
            &mut out,
        );
        assert_eq!(n, 3);
        let n = clip_poly_near(
            &[[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, -1.0]],
            0.1,
            &mut out,
        );
        assert_eq!(n, 0);
        // A quad cut through two of its edges keeps four corners, all in front.
        let n = clip_poly_near(
            &[
                [0.0, 0.0, -1.0],
                [1.0, 0.0, -1.0],
                [1.0, 1.0, 1.0],
                [0.0, 1.0, 1.0],
            ],
            0.1,
            &mut out,
        );
        assert_eq!(n, 4);
        assert!(out[..n].iter().all(|p| p[2] >= 0.1 - 1e-6));
    }
}
