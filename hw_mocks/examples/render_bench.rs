//! The renderer benchmark: the reference ray caster against the rasteriser on the same
//! 1280×720 RGB-D frames of the same worlds, interleaved (reference, raster, reference, ...
//! over a fixed set of hemisphere viewpoints), so that both see the same machine state.
//! Prints the median and p90 milliseconds per frame of each and their ratio, as a table and,
//! with `--json FILE`, as JSON; also how well their depth agrees.
//!
//! ```text
//! cargo build --release -p aod-hw-mocks --example render_bench
//! taskset -c 1 nice -n 0 target/release/examples/render_bench \
//!     --json docs/results/render-bench.json [--rounds 3] [--png DIR] [SCENE.toml ...]
//! ```
//! Without scene files it times `config/scenes/s1.toml` and `config/scenes/s1-plain.toml`.

use aod_hw_mocks::render::dataset::encode_png;
use aod_hw_mocks::render::{Renderer, RendererKind, Resolution, SceneConfig, look_at_brick};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The viewpoints (elevation, azimuth in degrees): three rings of the hemisphere.
const VIEWS: [(f64, f64); 12] = [
    (18.0, 0.0),
    (18.0, 90.0),
    (18.0, 180.0),
    (18.0, 270.0),
    (45.0, 45.0),
    (45.0, 135.0),
    (45.0, 225.0),
    (45.0, 315.0),
    (72.0, 0.0),
    (72.0, 120.0),
    (72.0, 240.0),
    (90.0, 0.0),
];

/// This thread's time on a CPU so far, nanoseconds (`/proc/thread-self/schedstat`'s first
/// field): on a shared machine the wall clock also counts the time other processes had the
/// core.
fn cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i.min(v.len() - 1)]
}

struct Args {
    json: Option<PathBuf>,
    png: Option<PathBuf>,
    rounds: usize,
    /// Time the rasteriser alone (for a profiler).
    raster_only: bool,
    scenes: Vec<PathBuf>,
}

fn args() -> Result<Args, String> {
    let mut a = Args {
        json: None,
        png: None,
        rounds: 2,
        raster_only: false,
        scenes: Vec::new(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(s) = it.next() {
        match s.as_str() {
            "--json" => a.json = Some(it.next().ok_or("--json needs a file")?.into()),
            "--png" => a.png = Some(it.next().ok_or("--png needs a folder")?.into()),
            "--rounds" => {
                a.rounds = it
                    .next()
                    .and_then(|r| r.parse().ok())
                    .ok_or("--rounds needs a number")?
            }
            "--raster-only" => a.raster_only = true,
            "-h" | "--help" => {
                return Err(
                    "render_bench [--json FILE] [--png DIR] [--rounds N] [--raster-only] [SCENE.toml ...]".into(),
                );
            }
            _ => a.scenes.push(s.into()),
        }
    }
    if a.scenes.is_empty() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes");
        a.scenes = vec![dir.join("s1.toml"), dir.join("s1-plain.toml")];
    }
    Ok(a)
}

fn run() -> Result<(), String> {
    let a = args()?;
    let res = Resolution::HD;
    let (w, h) = (res.width as usize, res.height as usize);
    let mut rows = Vec::new();
    println!(
        "{:<10} {:>7} {:>6} | {:>9} {:>9} | {:>9} {:>9} | {:>7} | {:>10}",
        "scene",
        "objects",
        "frames",
        "ref p50",
        "ref p90",
        "new p50",
        "new p90",
        "ratio",
        "depth ok"
    );
    for path in &a.scenes {
        let scene = SceneConfig::load(path).map_err(|e| e.to_string())?;
        let objects = 1 + scene.distractors.len() + scene.boxes.len() + scene.obstacles.len();
        let mut old =
            Renderer::with_kind(&scene, res, RendererKind::Reference).map_err(|e| e.to_string())?;
        let mut new = Renderer::new(&scene, res).map_err(|e| e.to_string())?;
        let (mut rgb_a, mut depth_a) = (vec![0u8; w * h * 3], vec![0u16; w * h]);
        let (mut rgb_b, mut depth_b) = (vec![0u8; w * h * 3], vec![0u16; w * h]);
        let (mut t_old, mut t_new) = (Vec::new(), Vec::new());
        let (mut c_old, mut c_new) = (Vec::new(), Vec::new());
        let (mut agree, mut both) = (0u64, 0u64);
        // One untimed frame each first (page faults, caches).
        let warm = look_at_brick(&scene, 45.0, 0.0);
        old.render_into(&mut rgb_a, &mut depth_a, &warm)
            .map_err(|e| e.to_string())?;
        new.render_into(&mut rgb_b, &mut depth_b, &warm)
            .map_err(|e| e.to_string())?;
        for round in 0..a.rounds {
            for (k, (e, az)) in VIEWS.iter().enumerate() {
                let pose = look_at_brick(&scene, *e, *az);
                // The same frame index for both: the same noise.
                old.set_frame_index(k as u64);
                new.set_frame_index(k as u64);
                let (c, t) = (cpu_ns(), Instant::now());
                if !a.raster_only {
                    old.render_into(&mut rgb_a, &mut depth_a, &pose)
                        .map_err(|e| e.to_string())?;
                }
                t_old.push(t.elapsed().as_secs_f64() * 1e3);
                if let (Some(a), Some(b)) = (c, cpu_ns()) {
                    c_old.push((b - a) as f64 * 1e-6);
                }
                let (c, t) = (cpu_ns(), Instant::now());
                new.render_into(&mut rgb_b, &mut depth_b, &pose)
                    .map_err(|e| e.to_string())?;
                t_new.push(t.elapsed().as_secs_f64() * 1e3);
                if let (Some(a), Some(b)) = (c, cpu_ns()) {
                    c_new.push((b - a) as f64 * 1e-6);
                }
                if round == 0 {
                    for (x, y) in depth_a.iter().zip(&depth_b) {
                        if *x > 0 || *y > 0 {
                            both += 1;
                            // 1 % of the depth (noise and stud facets), or 3 counts.
                            let tol = (f64::from(*x) * 0.01).max(3.0);
                            if (f64::from(*x) - f64::from(*y)).abs() <= tol {
                                agree += 1;
                            }
                        }
                    }
                    if let Some(dir) = &a.png {
                        std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
                        for (tag, rgb) in [("ref", &rgb_a), ("new", &rgb_b)] {
                            let png = encode_png(rgb, res.width, res.height)?;
                            let f = dir.join(format!("{}-{k:02}-{tag}.png", scene.name));
                            std::fs::write(&f, png).map_err(|e| format!("{}: {e}", f.display()))?;
                        }
                    }
                }
            }
        }
        let n = t_old.len();
        let (o50, o90) = (quantile(&mut t_old, 0.5), quantile(&mut t_old, 0.9));
        let (n50, n90) = (quantile(&mut t_new, 0.5), quantile(&mut t_new, 0.9));
        let (co50, co90) = (quantile(&mut c_old, 0.5), quantile(&mut c_old, 0.9));
        let (cn50, cn90) = (quantile(&mut c_new, 0.5), quantile(&mut c_new, 0.9));
        let ok = agree as f64 / both.max(1) as f64;
        println!(
            "{:<10} {:>7} {:>6} | {:>9.2} {:>9.2} | {:>9.2} {:>9.2} | {:>6.1}x | {:>9.2}%   wall",
            scene.name,
            objects,
            n,
            o50,
            o90,
            n50,
            n90,
            o50 / n50,
            ok * 100.0
        );
        println!(
            "{:<10} {:>7} {:>6} | {:>9.2} {:>9.2} | {:>9.2} {:>9.2} | {:>6.1}x |              cpu",
            "",
            "",
            c_old.len(),
            co50,
            co90,
            cn50,
            cn90,
            co50 / cn50
        );
        rows.push(serde_json::json!({
            "scene": scene.name,
            "file": path.display().to_string(),
            "objects": objects,
            "frames_per_renderer": n,
            "reference": { "median_ms": o50, "p90_ms": o90, "cpu_median_ms": co50, "cpu_p90_ms": co90 },
            "raster": { "median_ms": n50, "p90_ms": n90, "cpu_median_ms": cn50, "cpu_p90_ms": cn90 },
            "ratio_median": o50 / n50,
            "ratio_p90": o90 / n90,
            "ratio_cpu_median": co50 / cn50,
            "depth_agreement": ok,
        }));
    }
    if let Some(f) = &a.json {
        let doc = serde_json::json!({
            "benchmark": "hw_mocks/examples/render_bench.rs",
            "resolution": [res.width, res.height],
            "order": "interleaved: reference, raster, reference, ... per viewpoint",
            "views": VIEWS.iter().map(|(e, az)| [e, az]).collect::<Vec<_>>(),
            "rounds": a.rounds,
            "timing": "median_ms/p90_ms: wall clock per frame; cpu_*: this thread's on-CPU time per frame (/proc/thread-self/schedstat), which leaves out time other processes held the core",
            "depth_agreement_rule": "share of pixels with depth in either frame whose depths differ by at most max(1 %, 3 counts)",
            "scenes": rows,
        });
        if let Some(dir) = f.parent() {
            std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
        }
        let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
        std::fs::write(f, text + "\n").map_err(|e| format!("{}: {e}", f.display()))?;
    }
    Ok(())
}

fn main() {
    if let Err(e) = run() {
        eprintln!("render_bench: {e}");
        std::process::exit(1);
    }
}
