//! Renders a labelled detection data set with the project's renderer, for `models/train.py`.
//!
//! `cargo run --release -p aod-hw-mocks --example render_dataset -- OUT_DIR COUNT SEED [SIZE]`
//!
//! Each sample is one of the shipped scenes (`config/scenes/*.toml`) with randomised brick
//! colour, obstacles, ground, light, noise and camera (distance, elevation, azimuth, and an
//! aim offset so the brick appears anywhere in the picture, or not at all). Frames are
//! rendered at 640×480 and letterboxed to SIZE×SIZE exactly as the detector does it.
//! Writes `OUT_DIR/images.u8` (COUNT×SIZE×SIZE×3 bytes, RGB) and `OUT_DIR/labels.csv`.

use aod_hw_mocks::render::{ObstacleConfig, Renderer, Resolution, SceneConfig, look_at};
use aod_stages::yolo::Letterbox;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::io::Write;
use std::path::{Path, PathBuf};

const PALETTE: [[u8; 3]; 6] = [
    [201, 26, 9],
    [180, 20, 20],
    [0, 85, 191],
    [245, 205, 47],
    [35, 120, 65],
    [230, 230, 230],
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        return Err("usage: render_dataset OUT_DIR COUNT SEED [SIZE]".into());
    }
    let out = PathBuf::from(&args[1]);
    let count: usize = args[2].parse()?;
    let seed: u64 = args[3].parse()?;
    let size: u32 = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(256);
    std::fs::create_dir_all(&out)?;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes");
    let bases: Vec<SceneConfig> = ["s1.toml", "s2.toml", "s3.toml"]
        .iter()
        .map(|n| SceneConfig::load(&dir.join(n)))
        .collect::<Result<_, _>>()?;
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let res = Resolution::VGA;
    let lb = Letterbox::new(res.width, res.height, size, size);
    let mut rgb = vec![0u8; res.pixels() * 3];
    let mut input = vec![0u8; (size * size * 3) as usize];
    let mut images = std::io::BufWriter::new(std::fs::File::create(out.join("images.u8"))?);
    let mut labels = std::io::BufWriter::new(std::fs::File::create(out.join("labels.csv"))?);
    writeln!(
        labels,
        "index,scene,elevation,azimuth,visible_fraction,vx0,vy0,vx1,vy1,fx0,fy0,fx1,fy1"
    )?;
    for i in 0..count {
        let k = rng.random_range(0..bases.len());
        let mut s = bases[k].clone();
        let unit = s.radius / 3.0;
        let p = s.brick.stud_pitch;
        s.brick.colour = if rng.random_bool(0.7) {
            let c = PALETTE[0];
            [
                (f64::from(c[0]) + rng.random_range(-30.0..30.0)).clamp(0.0, 255.0) as u8,
                (f64::from(c[1]) + rng.random_range(-15.0..25.0)).clamp(0.0, 255.0) as u8,
                (f64::from(c[2]) + rng.random_range(-8.0..25.0)).clamp(0.0, 255.0) as u8,
            ]
        } else {
            PALETTE[rng.random_range(0..PALETTE.len())]
        };
        // Keep the scene's obstacle half of the time, add up to two random ones.
        if rng.random_bool(0.5) {
            s.obstacles.clear();
        }
        for _ in 0..rng.random_range(0..3) {
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let d = rng.random_range(5.0..30.0) * p;
            let size = [
                rng.random_range(2.0..20.0) * p,
                rng.random_range(1.0..20.0) * p,
                rng.random_range(2.0..12.0) * p,
            ];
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
        let g = rng.random_range(90.0..210.0);
        s.ground.colour = [
            (g + rng.random_range(-20.0..20.0)) as u8,
            (g + rng.random_range(-20.0..20.0)) as u8,
            (g + rng.random_range(-20.0..20.0)) as u8,
        ];
        let dark = rng.random_range(0.7..1.0);
        s.ground.colour2 = s.ground.colour.map(|c| (f64::from(c) * dark) as u8);
        s.ground.checker = if rng.random_bool(0.5) {
            rng.random_range(3.0..40.0) * p
        } else {
            0.0
        };
        let la: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let le: f64 = rng.random_range(0.3..1.5);
        s.lighting.direction = [le.cos() * la.cos(), le.cos() * la.sin(), le.sin()];
        s.lighting.ambient = rng.random_range(0.2..0.55);
        s.lighting.diffuse = rng.random_range(0.4..0.9);
        let bgv: f64 = rng.random_range(120.0..240.0);
        s.lighting.background = [
            bgv as u8,
            (bgv * 1.03).min(255.0) as u8,
            (bgv * 1.08).min(255.0) as u8,
        ];
        s.noise.rgb_sigma = rng.random_range(0.0..5.0);
        s.noise.seed = rng.random();
        // Camera: on a jittered hemisphere, aimed near the brick.
        let e: f64 = rng.random_range(0.0f64..90.0).to_radians();
        let a: f64 = rng.random_range(0.0f64..360.0).to_radians();
        let r = s.radius * rng.random_range(0.75..1.3);
        let c = Point3::from(s.brick.position);
        let dir = Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
        let eye = c + dir * r;
        let spread = if rng.random_bool(0.1) { 1.2 } else { 0.42 };
        let off = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-0.75..0.75),
        ) * (r * spread);
        let target = c + off;
        let up = Vector3::z() - Vector3::new(a.cos(), a.sin(), 0.0) * 1e-3;
        let pose = look_at(&eye, &target, &up)?;
        let _ = unit;
        // A third of the time, an obstacle on the line of sight, shifted sideways so that it
        // hides anything from none to all of the brick.
        if rng.random_bool(0.33) {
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
        let mut renderer = Renderer::new(&s, res)?;
        let label = renderer.render_rgb_into(&mut rgb, &pose)?;
        lb.apply_rgb8(&rgb, res.width as usize * 3, false, &mut input);
        images.write_all(&input)?;
        let vb = label
            .visible_box
            .map(|b| lb.to_input(b))
            .unwrap_or([0.0; 4]);
        let fb = label.full_box.map(|b| lb.to_input(b)).unwrap_or([0.0; 4]);
        writeln!(
            labels,
            "{i},{},{:.1},{:.1},{:.4},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2}",
            s.name,
            e.to_degrees(),
            a.to_degrees(),
            label.visible_fraction(),
            vb[0],
            vb[1],
            vb[2],
            vb[3],
            fb[0],
            fb[1],
            fb[2],
            fb[3]
        )?;
    }
    images.flush()?;
    labels.flush()?;
    Ok(())
}
