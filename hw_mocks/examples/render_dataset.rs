//! Renders a labelled detection data set with the project's renderer
//! (`aod_hw_mocks::render::dataset`).
//!
//! ```text
//! cargo run --release -p aod-hw-mocks --example render_dataset -- OUT_DIR COUNT SEED [SIZE]
//! cargo run --release -p aod-hw-mocks --example render_dataset -- --yolo [--held-out] OUT_DIR COUNT SEED
//! ```
//!
//! The first form is `models/train.py`'s input: frames of the shipped scenes
//! (`config/scenes/*.toml`) with randomised colours, obstacles, ground, light, noise and
//! camera, rendered at 640×480 and letterboxed to SIZE×SIZE (default 256) exactly as the
//! detector does it; `OUT_DIR/images.u8` (COUNT×SIZE×SIZE×3 bytes, RGB) and
//! `OUT_DIR/labels.csv`.
//!
//! `--yolo` writes the 640×480 frames in the Ultralytics data set layout (`images/*.png`,
//! `labels/*.txt`, `data.yaml`): what `yolo train` and `aod eval` read. `--held-out` draws
//! made-up scenes and off-grid poses instead of the shipped scenes (the held-out set).

use aod_hw_mocks::render::dataset::{Samples, Split, write_yolo};
use aod_hw_mocks::render::{Resolution, SceneConfig};
use aod_stages::yolo::Letterbox;
use std::io::Write;
use std::path::{Path, PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut flag = |name: &str| {
        let had = args.iter().any(|a| a == name);
        args.retain(|a| a != name);
        had
    };
    let (yolo, held_out, twin) = (flag("--yolo"), flag("--held-out"), flag("--twin"));
    if args.len() < 3 || (held_out && !yolo) || (held_out && twin) {
        return Err(
            "usage: render_dataset [--twin] OUT_DIR COUNT SEED [SIZE] | --yolo [--held-out | --twin] OUT_DIR COUNT SEED"
                .into(),
        );
    }
    let out = PathBuf::from(&args[0]);
    let count: usize = args[1].parse()?;
    let seed: u64 = args[2].parse()?;
    let size: u32 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(256);
    std::fs::create_dir_all(&out)?;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes");
    let worlds = if twin {
        ["s1.toml", "s2.toml", "s3.toml"]
    } else {
        ["s1-plain.toml", "s2-plain.toml", "s3-plain.toml"]
    };
    let bases: Vec<SceneConfig> = worlds
        .iter()
        .map(|n| SceneConfig::load(&dir.join(n)))
        .collect::<Result<_, _>>()?;
    let res = Resolution::VGA;
    if yolo {
        let (split, bases) = if held_out {
            (Split::HeldOut, Vec::new())
        } else if twin {
            (Split::Twin, bases)
        } else {
            (Split::Train, bases)
        };
        let mut samples = Samples::new(split, bases, seed, res)?;
        let labelled = write_yolo(&out, &mut samples, count)?;
        println!("{count} frames, {labelled} labelled, in {}", out.display());
        return Ok(());
    }
    let split = if twin { Split::Twin } else { Split::Train };
    let mut samples = Samples::new(split, bases, seed, res)?;
    let lb = Letterbox::new(res.width, res.height, size, size);
    let mut input = vec![0u8; (size * size * 3) as usize];
    let mut images = std::io::BufWriter::new(std::fs::File::create(out.join("images.u8"))?);
    let mut labels = std::io::BufWriter::new(std::fs::File::create(out.join("labels.csv"))?);
    writeln!(
        labels,
        "index,scene,elevation,azimuth,visible_fraction,vx0,vy0,vx1,vy1,fx0,fy0,fx1,fy1"
    )?;
    for i in 0..count {
        let s = samples.next().ok_or("no sample")??;
        lb.apply_rgb8(&s.rgb, res.width as usize * 3, false, &mut input);
        images.write_all(&input)?;
        let vb = s
            .label
            .visible_box
            .map(|b| lb.to_input(b))
            .unwrap_or([0.0; 4]);
        let fb = s.label.full_box.map(|b| lb.to_input(b)).unwrap_or([0.0; 4]);
        writeln!(
            labels,
            "{i},{},{:.1},{:.1},{:.4},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2}",
            s.scene,
            s.elevation_deg,
            s.azimuth_deg,
            s.label.visible_fraction(),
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
