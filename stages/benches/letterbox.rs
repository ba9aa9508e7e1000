//! Letterbox benchmarks, before and after the fast kernels:
//! `cargo bench -p aod-stages --bench letterbox`.
//!
//! Two geometries: 1280x720 into 640x640 (the deployment case, an exact 2x downscale) and
//! 640x480 into 256x256 (gain 0.4, the general bilinear). For each: `old`, the scalar float
//! `apply_chw` as it was before the fast kernels (kept below, verbatim, as the baseline);
//! `chw`, today's [`Letterbox::apply_chw`] (padding + picture, for a fresh tensor); and
//! `picture`, [`Letterbox::apply_chw_picture`] (the picture only, what the detector runs on
//! every frame after the first).
//!
//! Before criterion runs (only under `cargo bench`), the bench prints the median per call of
//! each, timed interleaved round by round in one process so that the old/new ratios it
//! prints compare like with like on a loaded machine, and checks that the three give the
//! same tensor.

use aod_stages::yolo::Letterbox;
use aod_stages::yolo::letterbox::PAD_VALUE;
use criterion::{BenchmarkId, Criterion};
use std::hint::black_box;
use std::time::{Duration, Instant};

/// The old `Letterbox::apply_chw`, verbatim but for `self` → `l`, its source taps and its
/// split into planes, which are the library's ([`Letterbox::column_taps`],
/// [`Letterbox::row_taps`], [`Letterbox::rgb_planes`]: the same operations, done once per
/// call and row as before): the baseline.
#[allow(clippy::needless_range_loop)]
fn old_apply_chw(l: &Letterbox, src: &[u8], stride: usize, bgr: bool, dst: &mut [f32]) {
    let (dw, dh) = (l.dst_w as usize, l.dst_h as usize);
    let (nw, nh) = (l.new_w as usize, l.new_h as usize);
    let (pl, pt) = (l.pad_left as usize, l.pad_top as usize);
    let sw = l.src_w as usize;
    let plane = dw * dh;
    let scale = |v: u8| f32::from(v) * (1.0 / 255.0);
    let pad = scale(PAD_VALUE);
    let Some([r, g, b]) = l.rgb_planes(dst, bgr) else {
        return;
    };
    let cols = l.column_taps(nw);
    for p in [&mut *r, &mut *g, &mut *b] {
        p[..pt * dw].fill(pad);
        p[((pt + nh) * dw).min(plane)..].fill(pad);
    }
    for y in pt..(pt + nh).min(dh) {
        let (y0, y1, wy) = l.row_taps(y - pt);
        let (Some(row0), Some(row1)) = (
            src.get(y0 * stride..y0 * stride + sw * 3),
            src.get(y1 * stride..y1 * stride + sw * 3),
        ) else {
            return;
        };
        let line = y * dw..(y + 1) * dw;
        let (r, g, b) = (&mut r[line.clone()], &mut g[line.clone()], &mut b[line]);
        for p in [&mut *r, &mut *g, &mut *b] {
            p[..pl].fill(pad);
            p[(pl + nw).min(dw)..].fill(pad);
        }
        let picture = pl..(pl + nw).min(dw);
        let (r, g, b) = (
            &mut r[picture.clone()],
            &mut g[picture.clone()],
            &mut b[picture],
        );
        for (x, &(c0, c1, wx)) in cols.iter().enumerate().take(r.len()) {
            let (a, bb, d, e) = (
                &row0[c0..c0 + 3],
                &row0[c1..c1 + 3],
                &row1[c0..c0 + 3],
                &row1[c1..c1 + 3],
            );
            let mut v = [0u8; 3];
            for c in 0..3 {
                let (a, bb, d, e) = (
                    f32::from(a[c]),
                    f32::from(bb[c]),
                    f32::from(d[c]),
                    f32::from(e[c]),
                );
                let top = a + (bb - a) * wx;
                let bot = d + (e - d) * wx;
                let t = top + (bot - top) * wy;
                v[c] = (t + 0.5).clamp(0.0, 255.0) as u8;
            }
            r[x] = scale(v[0]);
            g[x] = scale(v[1]);
            b[x] = scale(v[2]);
        }
    }
}

/// A frame of fixed pseudo-random noise (RGB8, tightly packed).
fn noise(w: u32, h: u32) -> Vec<u8> {
    (0..w as usize * h as usize * 3)
        .map(|i| ((i as u64).wrapping_mul(2_654_435_761).wrapping_add(7) >> 7) as u8)
        .collect()
}

/// The geometries benchmarked: name, source size, input size.
const CASES: [(&str, [u32; 2], [u32; 2]); 2] = [
    ("1280x720_to_640x640", [1280, 720], [640, 640]),
    ("640x480_to_256x256", [640, 480], [256, 256]),
];

/// One kernel under test: name and the call (letterbox, frame, stride, tensor).
type Kernel = (&'static str, fn(&Letterbox, &[u8], usize, &mut [f32]));

const KERNELS: [Kernel; 3] = [
    ("old", |l, s, st, t| old_apply_chw(l, s, st, false, t)),
    ("chw", |l, s, st, t| l.apply_chw(s, st, false, t)),
    ("picture", |l, s, st, t| {
        l.apply_chw_picture(s, st, false, t)
    }),
];

/// The median of some durations, microseconds.
fn median_us(mut d: Vec<Duration>) -> f64 {
    d.sort();
    d.get(d.len() / 2)
        .map_or(f64::NAN, |m| m.as_secs_f64() * 1e6)
}

/// Prints the median per call of each kernel on each geometry, `rounds` interleaved rounds.
fn medians(rounds: usize) {
    println!("letterbox, median per call over {rounds} interleaved rounds (one core):");
    for (name, [sw, sh], [dw, dh]) in CASES {
        let l = Letterbox::new(sw, sh, dw, dh);
        let src = noise(sw, sh);
        let stride = sw as usize * 3;
        let mut tensors: Vec<Vec<f32>> = KERNELS
            .iter()
            .map(|_| vec![0f32; 3 * (dw * dh) as usize])
            .collect();
        // The picture path's promise: the padding is already in its tensor.
        for t in &mut tensors {
            l.apply_chw(&src, stride, false, t);
        }
        let mut times = vec![Vec::with_capacity(rounds); KERNELS.len()];
        for _ in 0..rounds {
            for ((_, k), (t, times)) in KERNELS.iter().zip(tensors.iter_mut().zip(&mut times)) {
                let t0 = Instant::now();
                k(&l, black_box(&src), stride, t);
                times.push(t0.elapsed());
                black_box(&t);
            }
        }
        let same = tensors.iter().all(|t| {
            t.iter()
                .zip(&tensors[0])
                .all(|(a, b)| a.to_bits() == b.to_bits())
        });
        let m: Vec<f64> = times.into_iter().map(median_us).collect();
        println!(
            "  {name}: old {:8.1} us, chw {:8.1} us ({:5.1}x), picture {:8.1} us ({:5.1}x){}",
            m[0],
            m[1],
            m[0] / m[1],
            m[2],
            m[0] / m[2],
            if same { "" } else { "  TENSORS DIFFER" }
        );
    }
}

fn benches(c: &mut Criterion) {
    let mut g = c.benchmark_group("letterbox");
    g.sample_size(30)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for (name, [sw, sh], [dw, dh]) in CASES {
        let l = Letterbox::new(sw, sh, dw, dh);
        let src = noise(sw, sh);
        let stride = sw as usize * 3;
        let mut t = vec![0f32; 3 * (dw * dh) as usize];
        l.apply_chw(&src, stride, false, &mut t);
        for (kernel, k) in KERNELS {
            g.bench_function(BenchmarkId::new(name, kernel), |b| {
                b.iter(|| k(&l, black_box(&src), stride, &mut t))
            });
        }
    }
    g.finish();
}

fn main() {
    // The interleaved medians only under `cargo bench` (which passes `--bench`), not when a
    // test runner lists or smoke-runs the benchmarks.
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--bench") && !args.iter().any(|a| a == "--list") {
        medians(300);
    }
    let mut c = Criterion::default().configure_from_args();
    benches(&mut c);
    c.final_summary();
}
