//! The reference renderer: today's per-pixel ray caster, kept as the benchmark's baseline and
//! as the ground truth the rasteriser is checked against. Every pixel's ray is tested
//! against every object (slab tests for boxes and brick bodies, a disc and a cylinder per
//! stud, the ground plane), and every lit pixel casts a shadow ray against every object
//! again: its cost grows with the number of objects, which is why the rasteriser exists.
//!
//! It draws the same worlds as the rasteriser: bricks of any size and boxes turned about z
//! (a ray is turned into the object's frame; unturned objects skip that, so today's scenes
//! cost what they cost before).

use super::world::{BoxShape, BrickShape, GROUND, World};
use super::{DepthOut, FrameLabel, Out, View};

#[derive(Debug, Clone, Copy)]
struct Aabb {
    lo: [f32; 3],
    hi: [f32; 3],
}

#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f32,
    normal: [f32; 3],
    material: u32,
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

/// A ray in an object's frame (centre `c`, turned by `cos`, `sin` about z).
#[derive(Clone, Copy)]
struct Local {
    o: [f32; 3],
    d: [f32; 3],
    inv: [f32; 3],
    cos: f32,
    sin: f32,
}

impl Local {
    #[inline(always)]
    fn new(c: [f32; 3], cos: f32, sin: f32, o: [f32; 3], d: [f32; 3], inv: [f32; 3]) -> Self {
        let r = [o[0] - c[0], o[1] - c[1], o[2] - c[2]];
        if sin == 0.0 && cos == 1.0 {
            return Local {
                o: r,
                d,
                inv,
                cos,
                sin,
            };
        }
        let d = [cos * d[0] + sin * d[1], -sin * d[0] + cos * d[1], d[2]];
        Local {
            o: [cos * r[0] + sin * r[1], -sin * r[0] + cos * r[1], r[2]],
            d,
            inv: [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]],
            cos,
            sin,
        }
    }

    /// A normal of the object's frame in the world.
    #[inline(always)]
    fn out(&self, n: [f32; 3]) -> [f32; 3] {
        [
            self.cos * n[0] - self.sin * n[1],
            self.sin * n[0] + self.cos * n[1],
            n[2],
        ]
    }
}

/// The ray caster (ray directions precomputed for the resolution).
#[derive(Debug, Clone)]
pub(crate) struct Caster {
    rays: Vec<[f32; 3]>,
}

impl Caster {
    /// Camera-frame rays `((u − cx)/fx, (v − cy)/fy, 1)` of every pixel.
    pub fn new(view: &View) -> Self {
        let mut rays = Vec::with_capacity(view.width * view.height);
        for v in 0..view.height {
            for u in 0..view.width {
                rays.push([
                    ((u as f64 - view.cx) / view.fx) as f32,
                    ((v as f64 - view.cy) / view.fy) as f32,
                    1.0,
                ]);
            }
        }
        Caster { rays }
    }

    /// Renders a frame into `out`.
    pub fn render<D: DepthOut>(
        &self,
        g: &World,
        o: [f32; 3],
        rm: [[f32; 3]; 3],
        width: usize,
        out: &mut Out<'_, '_, D>,
    ) -> FrameLabel {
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
        let (target, others) = g.bricks.split_at(1);
        for (i, ray) in self.rays.iter().enumerate() {
            let d = [
                rm[0][0] * ray[0] + rm[0][1] * ray[1] + rm[0][2],
                rm[1][0] * ray[0] + rm[1][1] * ray[1] + rm[1][2],
                rm[2][0] * ray[0] + rm[2][1] * ray[1] + rm[2][2],
            ];
            let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
            let scenery = scenery(g, others, o, d, inv);
            let brick = target
                .first()
                .and_then(|b| brick(b, o, d, inv, f32::INFINITY));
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
                    let p = [o[0] + h.t * d[0], o[1] + h.t * d[1], o[2] + h.t * d[2]];
                    let n = h.normal;
                    let lit = !g.shadows || !g.faces_light(n) || {
                        let eps = 1e-4 * (1.0 + h.t);
                        let q = [p[0] + n[0] * eps, p[1] + n[1] * eps, p[2] + n[2] * eps];
                        !in_shadow(g, q)
                    };
                    let c = g.shade(h.material, p, n, d, lit, true);
                    out.hit_exact(i, c, h.t);
                }
                None => out.miss(i, g.background),
            }
        }
        if label.total_pixels > 0 {
            label.full_box = Some(full);
        }
        if label.visible_pixels > 0 {
            label.visible_box = Some(vis);
        }
        label
    }
}

/// A brick (body and studs) along a ray, nearest hit before `t_max`.
#[inline(always)]
fn brick(b: &BrickShape, o: [f32; 3], d: [f32; 3], inv: [f32; 3], t_max: f32) -> Option<Hit> {
    let l = Local::new(b.centre, b.cos, b.sin, o, d, inv);
    let (o, d, inv) = (l.o, l.d, l.inv);
    let body = Aabb {
        lo: [-b.half[0], -b.half[1], -b.half[2]],
        hi: b.half,
    };
    let bounds = Aabb {
        lo: body.lo,
        hi: [b.half[0], b.half[1], b.stud_z1],
    };
    let (t_bounds, _) = slab(o, inv, &bounds)?;
    if t_bounds >= t_max {
        return None;
    }
    let mut best: Option<Hit> = None;
    let mut t_best = t_max;
    if let Some((t, axis)) = slab(o, inv, &body)
        && t < t_best
    {
        t_best = t;
        best = Some(Hit {
            t,
            normal: box_normal(axis, d),
            material: b.material,
        });
    }
    let r2 = b.stud_r * b.stud_r;
    let a = d[0] * d[0] + d[1] * d[1];
    for s in &b.studs {
        let ox = o[0] - s[0];
        let oy = o[1] - s[1];
        // The top cap.
        if d[2] < 0.0 {
            let t = (b.stud_z1 - o[2]) / d[2];
            if t > 0.0 && t < t_best {
                let x = ox + t * d[0];
                let y = oy + t * d[1];
                if x * x + y * y <= r2 {
                    t_best = t;
                    best = Some(Hit {
                        t,
                        normal: [0.0, 0.0, 1.0],
                        material: b.material,
                    });
                }
            }
        }
        // The side.
        if a > 1e-12 {
            let bb = ox * d[0] + oy * d[1];
            let c = ox * ox + oy * oy - r2;
            let disc = bb * bb - a * c;
            if disc >= 0.0 {
                let t = (-bb - disc.sqrt()) / a;
                if t > 0.0 && t < t_best {
                    let z = o[2] + t * d[2];
                    if z >= b.stud_z0 && z <= b.stud_z1 {
                        t_best = t;
                        let x = (ox + t * d[0]) / b.stud_r;
                        let y = (oy + t * d[1]) / b.stud_r;
                        best = Some(Hit {
                            t,
                            normal: [x, y, 0.0],
                            material: b.material,
                        });
                    }
                }
            }
        }
    }
    best.map(|h| Hit {
        normal: l.out(h.normal),
        ..h
    })
}

/// A turned box along a ray: the entering distance and the world normal there.
#[inline(always)]
fn cuboid(b: &BoxShape, o: [f32; 3], d: [f32; 3], inv: [f32; 3]) -> Option<(f32, [f32; 3])> {
    if b.sin == 0.0 && b.cos == 1.0 {
        // Unturned: today's test against the corners, bit for bit.
        let aabb = Aabb { lo: b.lo, hi: b.hi };
        return slab(o, inv, &aabb).map(|(t, axis)| (t, box_normal(axis, d)));
    }
    let l = Local::new(b.centre, b.cos, b.sin, o, d, inv);
    let aabb = Aabb {
        lo: [-b.half[0], -b.half[1], -b.half[2]],
        hi: b.half,
    };
    slab(l.o, l.inv, &aabb).map(|(t, axis)| (t, l.out(box_normal(axis, l.d))))
}

/// The nearest surface other than the target.
#[inline(always)]
fn scenery(
    g: &World,
    others: &[BrickShape],
    o: [f32; 3],
    d: [f32; 3],
    inv: [f32; 3],
) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    if d[2] < 0.0 {
        let t = (g.ground_z - o[2]) / d[2];
        if t > 0.0 {
            best = Some(Hit {
                t,
                normal: [0.0, 0.0, 1.0],
                material: GROUND,
            });
        }
    }
    for b in &g.boxes {
        if let Some((t, normal)) = cuboid(b, o, d, inv)
            && best.is_none_or(|h| t < h.t)
        {
            best = Some(Hit {
                t,
                normal,
                material: b.material,
            });
        }
    }
    for b in others {
        if let Some(h) = brick(b, o, d, inv, best.map_or(f32::INFINITY, |h| h.t)) {
            best = Some(h);
        }
    }
    best
}

/// Whether anything (a box or a brick) blocks the light from point `p`.
#[inline(always)]
fn in_shadow(g: &World, p: [f32; 3]) -> bool {
    let d = g.light;
    let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
    g.boxes.iter().any(|b| cuboid(b, p, d, inv).is_some())
        || g.bricks
            .iter()
            .any(|b| brick(b, p, d, inv, f32::INFINITY).is_some())
}
