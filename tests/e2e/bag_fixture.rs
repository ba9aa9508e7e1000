//! The `bag` capture backend against bags librealsense itself wrote: pyrealsense2's recorder on
//! a software device with known pixels, depth, intrinsics and depth unit
//! (tests/fixtures/realsense/make_bag.py), uncompressed, with the recorder's own lz4 chunks,
//! and re-chunked into bz2 and lz4 by a third-party writer (rosbags). Every recording spans
//! more than one chunk, and every frame must come back exactly as written.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::realsense_fixture as fixture;

use aod_drivers::bag::BagSource;
use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::FrameSource;
use std::path::Path;

const W: u32 = 160;
const H: u32 = 120;
/// Enough frames of 160x120 for two chunks in every writer.
const FRAMES: usize = 12;

/// Records a bag with make_bag.py `args`, checks its chunks, and plays it back frame by
/// frame against the recorded patterns, intrinsics and depth unit, to the end.
fn plays_back_as_written(args: &[&str], compression: &str) {
    let dir = tempfile::tempdir().unwrap();
    let frames = FRAMES.to_string();
    let mut all = vec!["--frames", frames.as_str()];
    all.extend_from_slice(args);
    let path = fixture::make_bag(dir.path(), "rec.bag", &all);
    assert!(fixture::chunk_count(&path) >= 2, "one chunk only");
    assert_eq!(fixture::compressions(&path), [compression]);
    let mut src = BagSource::open(&path, W, H).unwrap_or_else(|e| panic!("{e}"));
    check(&mut src, &path);
}

fn check(src: &mut BagSource, path: &Path) {
    assert_eq!(src.frames(), FRAMES);
    let g = src.geometry();
    assert_eq!((g.width, g.height), (W, H));
    assert_eq!(g.intrinsics, fixture::COLOUR_K);
    assert_eq!(src.depth_intrinsics(), fixture::DEPTH_K);
    assert_eq!(g.depth_scale, f64::from(fixture::DEPTH_UNITS));
    let (mut rgb, mut depth) = (vec![0; g.rgb_len()], vec![0; g.depth_len()]);
    for n in 0..FRAMES {
        assert_eq!(src.next_frame_numbers(), Some((n as u32, n as u32)));
        src.fill(&TcpPose([0.0; 6]), n as u64, &mut rgb, &mut depth)
            .unwrap_or_else(|e| panic!("frame {n}: {e}"));
        let (want_rgb, want_depth) = fixture::expected(n, W as usize, H as usize);
        assert!(rgb == want_rgb, "frame {n}: colour differs");
        assert!(depth == want_depth, "frame {n}: depth differs");
    }
    let e = src
        .fill(&TcpPose([0.0; 6]), FRAMES as u64, &mut rgb, &mut depth)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&path.display().to_string()) && e.contains("ends after 12 frames"),
        "{e}"
    );
}

#[test]
fn an_rgb8_recording_plays_back_as_written() {
    plays_back_as_written(&[], "none");
}

#[test]
fn a_bgr8_recording_plays_back_as_rgb() {
    plays_back_as_written(&["--color", "bgr8"], "none");
}

#[test]
fn the_recorders_own_lz4_chunks_play_back() {
    plays_back_as_written(&["--compress", "lz4"], "lz4");
}

#[test]
fn bz2_chunks_written_by_rosbags_play_back() {
    plays_back_as_written(&["--rewrite", "bz2"], "bz2");
}

#[test]
fn lz4_chunks_written_by_rosbags_play_back() {
    plays_back_as_written(&["--rewrite", "lz4"], "lz4");
}

#[test]
fn a_recording_of_another_size_than_capture_is_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = fixture::make_bag(dir.path(), "small.bag", &["--width", "8", "--height", "6"]);
    let e = BagSource::open(&path, W, H).unwrap_err().to_string();
    assert!(
        e.contains("small.bag") && e.contains("8x6") && e.contains("160x120"),
        "{e}"
    );
}

#[test]
fn damaged_librealsense_bags_are_errors_never_panics() {
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestRunner};
    let dir = tempfile::tempdir().unwrap();
    let args = ["--width", "8", "--height", "6", "--compress", "lz4"];
    let good = std::fs::read(fixture::make_bag(dir.path(), "good.bag", &args)).unwrap();
    let path = dir.path().join("damaged.bag");
    let mut runner = TestRunner::new(Config {
        cases: 128,
        ..Config::default()
    });
    let damage = (
        proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        proptest::option::of(any::<prop::sample::Index>()),
    );
    runner
        .run(&damage, |(flips, cut)| {
            let mut b = good.clone();
            for (i, v) in flips {
                let i = i.index(b.len());
                b[i] = v;
            }
            if let Some(cut) = cut {
                b.truncate(cut.index(b.len()));
            }
            std::fs::write(&path, &b).unwrap();
            match BagSource::open(&path, 8, 6) {
                Ok(mut src) => {
                    let g = src.geometry();
                    let (mut rgb, mut depth) = (vec![0; g.rgb_len()], vec![0; g.depth_len()]);
                    for step in 0..3 {
                        let _ = src.fill(&TcpPose([0.0; 6]), step, &mut rgb, &mut depth);
                    }
                }
                Err(e) => prop_assert!(e.to_string().contains("damaged.bag"), "{}", e),
            }
            Ok(())
        })
        .unwrap();
}
