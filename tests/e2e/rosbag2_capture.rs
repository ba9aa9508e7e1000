//! The `rosbag2` capture backend on ROS 2 bags written by software we did not write: PyPI
//! `rosbags` (SQLite `.db3` and MCAP storage; raw, PNG, JPEG and compressedDepth images;
//! tests/third_party/rosbag2_write.py) and librealsense 2.59's own recorder (pyrealsense2's
//! software device, a `.db3`). Every frame is compared with what was recorded, pixel for pixel
//! (JPEG within its loss), and played through `aod run`; each kind of bad bag is refused
//! naming the file and the topic.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use crate::realsense_fixture as fixture;
use crate::support;
use aod_drivers::rosbag2::{Rosbag2Config, Rosbag2Frames};
use aod_stages::pose::TcpPose;
use aod_stages::stage::capture::{FrameBuf, FrameSource};
use std::path::{Path, PathBuf};
use std::process::Command;
use support::Domain;

const W: usize = 160;
const H: usize = 120;

/// The venv with the third-party bag writer (pinned).
fn python() -> PathBuf {
    support::venv(
        "rosbag2",
        &["rosbags==0.11.9", "numpy==2.4.6", "pillow==13.0.0"],
    )
}

/// `rosbag2_write.py OUT KIND ARGS...`: the rosbag2 directory it wrote.
fn write(dir: &Path, kind: &str, args: &[&str]) -> PathBuf {
    let out = dir.join(format!("{kind}{}", args.join("")));
    let script = support::root().join("tests/third_party/rosbag2_write.py");
    let o = support::run_with_watchdog(
        Command::new(python())
            .arg(&script)
            .arg(&out)
            .arg(kind)
            .args(args),
        std::time::Duration::from_secs(120),
        "rosbag2_write.py",
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

/// One frame as the capture stage gets it: RGB8 rows, Z16 little endian.
type Frame = (Vec<u8>, Vec<u8>);

/// Every frame of a bag, as the capture stage would get them.
fn frames(bag: &Path) -> (Rosbag2Frames, Vec<Frame>) {
    let mut f = Rosbag2Frames::open(bag, &Rosbag2Config::default(), W as u32, H as u32)
        .unwrap_or_else(|e| panic!("{e}"));
    let mut out = Vec::new();
    for step in 0..f.len() as u64 {
        let (mut rgb, mut depth) = (vec![0u8; W * H * 3], vec![0u8; W * H * 2]);
        f.draw(
            &TcpPose([0.0; 6]),
            step,
            FrameBuf {
                rgb: &mut rgb,
                depth: &mut depth,
            },
        )
        .unwrap();
        out.push((rgb, depth));
    }
    (f, out)
}

#[test]
fn a_db3_of_raw_images_plays_every_frame_as_recorded() {
    let d = Domain::new("rb2raw");
    let (f, got) = frames(&write(d.dir.path(), "raw-db3", &[]));
    assert_eq!(got.len(), 3);
    for (n, (rgb, depth)) in got.iter().enumerate() {
        let (want_rgb, want_depth) = fixture::expected(n, W, H);
        assert!(*rgb == want_rgb, "colour of frame {n}");
        assert!(*depth == want_depth, "depth of frame {n}");
    }
    let g = f.geometry();
    assert_eq!((g.intrinsics.fx, g.intrinsics.cy), (200.5, 59.25));
    assert_eq!(g.depth_scale, 0.001);
}

#[test]
fn an_mcap_of_png_and_compressed_depth_plays_every_frame_as_recorded() {
    let d = Domain::new("rb2png");
    let (f, got) = frames(&write(d.dir.path(), "png-mcap", &[]));
    assert_eq!(
        f.topics().1,
        "/camera/camera/aligned_depth_to_color/image_raw/compressedDepth"
    );
    for (n, (rgb, depth)) in got.iter().enumerate() {
        let (want_rgb, want_depth) = fixture::expected(n, W, H);
        assert!(*rgb == want_rgb, "colour of frame {n} (a bgr8 PNG)");
        assert!(*depth == want_depth, "depth of frame {n}");
    }
}

#[test]
fn a_jpeg_colour_stream_decodes_as_pillow_decodes_it() {
    let d = Domain::new("rb2jpeg");
    let (_, got) = frames(&write(d.dir.path(), "jpeg-db3", &[]));
    for (n, (rgb, _)) in got.iter().enumerate() {
        // Pillow's (libjpeg's) decoding of the same file: two IDCTs may differ by a count.
        let pillow = std::fs::read(d.dir.path().join(format!("decoded-{n}.rgb"))).unwrap();
        let worst = rgb.iter().zip(&pillow).map(|(a, b)| a.abs_diff(*b)).max();
        assert!(
            worst.is_some_and(|w| w <= 3),
            "frame {n}: worst difference {worst:?}"
        );
    }
}

#[test]
fn aod_run_plays_a_ros2_bag_one_frame_per_step() {
    let d = Domain::new("rb2run");
    let bag = write(d.dir.path(), "png-mcap", &["--frames", "4"]);
    let r = d
        .oracle(3)
        .set("capture.backend", "rosbag2")
        .set("capture.bag", bag.display().to_string())
        .run(&[]);
    r.assert_completed();
    assert_eq!(r.json["detections_produced"], 3, "{}", r.json);
}

/// The error of opening a damaged bag.
fn refusal(name: &str, kind: &str, damage: &str) -> String {
    let d = Domain::new(name);
    let bag = write(d.dir.path(), kind, &["--damage", damage]);
    Rosbag2Frames::open(&bag, &Rosbag2Config::default(), W as u32, H as u32)
        .map(|_| ())
        .unwrap_err()
        .to_string()
}

#[test]
fn a_truncated_cdr_sample_is_refused_naming_the_topic_and_message() {
    let e = refusal("rb2trunc", "raw-db3", "truncated-cdr");
    assert!(
        e.contains("/camera/camera/color/image_raw, message 0") && e.contains("truncated"),
        "{e}"
    );
}

#[test]
fn an_image_whose_size_disagrees_with_its_step_is_refused() {
    let e = refusal("rb2step", "raw-db3", "step");
    assert!(e.contains("disagrees with its step"), "{e}");
}

#[test]
fn an_unknown_encoding_is_refused() {
    let e = refusal("rb2enc", "raw-db3", "encoding");
    assert!(e.contains("`yuv422`"), "{e}");
}

#[test]
fn a_bag_without_a_depth_topic_is_refused_listing_its_topics() {
    let e = refusal("rb2nodepth", "png-mcap", "no-depth");
    assert!(
        e.contains("no depth topic") && e.contains("/camera/camera/color/image_raw/compressed"),
        "{e}"
    );
}

#[test]
fn a_corrupt_file_is_refused_as_storage() {
    let e = refusal("rb2garbage", "raw-db3", "garbage");
    assert!(
        e.contains("garbage.db3") && e.contains("not a readable ROS 2 bag"),
        "{e}"
    );
}

/// A librealsense 2.59 recording (make_bag.py `ARGS`): every frame as recorded, with the
/// recorded intrinsics and depth unit.
fn plays_a_librealsense_recording(name: &str, args: &[&str]) {
    let d = Domain::new(name);
    let bag = fixture::make_db3(d.dir.path(), "rec.db3", args);
    let (f, got) = frames(&bag);
    assert_eq!(got.len(), 3, "{:?}", f.topics());
    let g = f.geometry();
    let k = fixture::COLOUR_K;
    assert_eq!(
        (
            g.intrinsics.fx,
            g.intrinsics.fy,
            g.intrinsics.cx,
            g.intrinsics.cy
        ),
        (k.fx, k.fy, k.cx, k.cy)
    );
    assert!(
        (g.depth_scale - f64::from(fixture::DEPTH_UNITS)).abs() < 1e-9,
        "{g:?}"
    );
    for (n, (rgb, depth)) in got.iter().enumerate() {
        let (want_rgb, want_depth) = fixture::expected(n, W, H);
        assert!(*rgb == want_rgb, "colour of frame {n}");
        assert!(*depth == want_depth, "depth of frame {n}");
    }
}

#[test]
fn a_librealsense_2_59_recording_of_raw_images_plays_every_frame_as_recorded() {
    plays_a_librealsense_recording("rb2rsraw", &["--frames", "3"]);
}

#[test]
fn a_librealsense_2_59_recording_of_compressed_images_plays_every_frame_as_recorded() {
    plays_a_librealsense_recording("rb2rsz", &["--frames", "3", "--compress", "lz4"]);
}

#[test]
fn aod_run_plays_a_librealsense_2_59_recording() {
    let d = Domain::new("rb2rsrun");
    let bag = fixture::make_db3(
        d.dir.path(),
        "rec.db3",
        &["--frames", "3", "--compress", "lz4"],
    );
    let r = d
        .oracle(3)
        .set("capture.backend", "rosbag2")
        .set("capture.bag", bag.display().to_string())
        .run(&[]);
    r.assert_completed();
    assert_eq!(r.json["detections_produced"], 3, "{}", r.json);
}
