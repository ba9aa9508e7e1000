//! The target's visible fraction (`FrameLabel::visible_fraction`: its pixels in front of
//! everything else over its pixels with nothing in front) at every grid viewpoint of scenes,
//! as the loop's camera sees them (the rasteriser, 640×360, the calibrated camera on the
//! viewpoint, the world as its file draws it: no trial). One CSV line per viewpoint:
//!
//! ```text
//! cargo run --release -p aod-hw-mocks --example visibility -- config/scenes/s1.toml ...
//! scene,elevation_deg,azimuth_deg,visible_fraction
//! ```

use aod_hw_mocks::render::{Renderer, Resolution, SceneConfig};
use aod_stages::domain::Hemisphere;
use nalgebra::Vector3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let res = Resolution {
        width: 640,
        height: 360,
    };
    println!("scene,elevation_deg,azimuth_deg,visible_fraction");
    for path in std::env::args().skip(1) {
        let s = SceneConfig::load(std::path::Path::new(&path))?;
        let mut r = Renderer::new(&s, res)?;
        let h = Hemisphere::new(s.radius, Vector3::from(s.brick.position))
            .ok_or_else(|| format!("{path}: no hemisphere of radius {}", s.radius))?;
        let (mut rgb, mut depth) = (vec![0u8; res.pixels() * 3], vec![0u16; res.pixels()]);
        for c in h.distinct_cells() {
            let camera = aod_stages::pose::camera_pose(&h, c, &Vector3::z())?;
            let l = r.render_into(&mut rgb, &mut depth, &camera)?;
            println!(
                "{},{},{},{:.4}",
                s.name,
                c.elevation_deg(),
                c.azimuth_deg(),
                l.visible_fraction()
            );
        }
    }
    Ok(())
}
