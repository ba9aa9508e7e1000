//! Renderer frames per second at 640×480 and 1280×720 on one core (scene S3, 45°/0°).
//!
//! `cargo bench -p aod-hw-mocks --bench render`

use aod_hw_mocks::render::{Renderer, Resolution, SceneConfig, look_at_brick};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::path::Path;

fn bench(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes/s3.toml");
    let scene = match SceneConfig::load(&path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return;
        }
    };
    let mut group = c.benchmark_group("render");
    for res in [Resolution::VGA, Resolution::HD] {
        let Ok(mut r) = Renderer::new(&scene, res) else {
            return;
        };
        let mut rgb = vec![0u8; res.pixels() * 3];
        let mut depth = vec![0u16; res.pixels()];
        let pose = look_at_brick(&scene, 45.0, 30.0);
        group.throughput(Throughput::Elements(1));
        group.bench_function(format!("{}x{}", res.width, res.height), |b| {
            b.iter(|| {
                r.render_into(&mut rgb, &mut depth, &pose)
                    .map(|l| l.visible_pixels)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
