//! The bag reader against bags written here, record by record, in librealsense's layout (the
//! bags librealsense itself writes are checked in tests/e2e/bag_fixture.rs).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use super::*;
use proptest::prelude::*;

const DEPTH: u32 = 1;
const DEPTH_INFO: u32 = 2;
const COLOUR: u32 = 3;
const COLOUR_INFO: u32 = 4;
const UNITS: u32 = 5;

fn topics() -> Vec<(u32, &'static str, &'static str)> {
    vec![
        (
            DEPTH,
            "/device_0/sensor_0/Depth_0/image/data",
            "sensor_msgs/Image",
        ),
        (
            DEPTH_INFO,
            "/device_0/sensor_0/Depth_0/info/camera_info",
            "sensor_msgs/CameraInfo",
        ),
        (
            COLOUR,
            "/device_0/sensor_1/Color_0/image/data",
            "sensor_msgs/Image",
        ),
        (
            COLOUR_INFO,
            "/device_0/sensor_1/Color_0/info/camera_info",
            "sensor_msgs/CameraInfo",
        ),
        (
            UNITS,
            "/device_0/sensor_0/option/Depth_Units/value",
            "std_msgs/Float32",
        ),
    ]
}

/// One message: connection, bag time (ns), serialised body.
type Msg = (u32, u64, Vec<u8>);

fn field(name: &str, value: &[u8]) -> Vec<u8> {
    let mut f = ((name.len() + 1 + value.len()) as u32)
        .to_le_bytes()
        .to_vec();
    f.extend_from_slice(name.as_bytes());
    f.push(b'=');
    f.extend_from_slice(value);
    f
}

fn record(header: &[Vec<u8>], data: &[u8]) -> Vec<u8> {
    let header = header.concat();
    let mut r = (header.len() as u32).to_le_bytes().to_vec();
    r.extend(header);
    r.extend((data.len() as u32).to_le_bytes());
    r.extend_from_slice(data);
    r
}

fn time(ns: u64) -> [u8; 8] {
    let mut t = [0; 8];
    t[..4].copy_from_slice(&((ns / 1_000_000_000) as u32).to_le_bytes());
    t[4..].copy_from_slice(&((ns % 1_000_000_000) as u32).to_le_bytes());
    t
}

fn connection(id: u32, topic: &str, tp: &str) -> Vec<u8> {
    record(
        &[
            field("op", &[7]),
            field("conn", &id.to_le_bytes()),
            field("topic", topic.as_bytes()),
        ],
        &[
            field("topic", topic.as_bytes()),
            field("type", tp.as_bytes()),
            field("md5sum", b"060021388200f6f0f447d0fcd9c64743"),
            field("message_definition", b""),
        ]
        .concat(),
    )
}

/// A ROS 1 bag (format 2.0) of uncompressed chunks, with its index.
fn bag(chunks: &[Vec<Msg>]) -> Vec<u8> {
    let header = |index_pos: u64| {
        record(
            &[
                field("op", &[3]),
                field("index_pos", &index_pos.to_le_bytes()),
                field("conn_count", &(topics().len() as u32).to_le_bytes()),
                field("chunk_count", &(chunks.len() as u32).to_le_bytes()),
            ],
            &[],
        )
    };
    let start = (MAGIC.len() + header(0).len()) as u64;
    let mut body = Vec::new();
    let mut positions = Vec::new();
    for msgs in chunks {
        positions.push(start + body.len() as u64);
        let mut data: Vec<u8> = topics()
            .iter()
            .flat_map(|(id, t, ty)| connection(*id, t, ty))
            .collect();
        for (conn, t, m) in msgs {
            data.extend(record(
                &[
                    field("op", &[2]),
                    field("conn", &conn.to_le_bytes()),
                    field("time", &time(*t)),
                ],
                m,
            ));
        }
        body.extend(record(
            &[
                field("op", &[5]),
                field("compression", b"none"),
                field("size", &(data.len() as u32).to_le_bytes()),
            ],
            &data,
        ));
    }
    let index_pos = start + body.len() as u64;
    for (id, t, ty) in topics() {
        body.extend(connection(id, t, ty));
    }
    for pos in positions {
        body.extend(record(
            &[
                field("op", &[6]),
                field("ver", &1u32.to_le_bytes()),
                field("chunk_pos", &pos.to_le_bytes()),
                field("start_time", &time(0)),
                field("end_time", &time(0)),
                field("count", &0u32.to_le_bytes()),
            ],
            &[],
        ));
    }
    let mut out = MAGIC.to_vec();
    out.extend(header(index_pos));
    out.extend(body);
    out
}

fn string(s: &str) -> Vec<u8> {
    let mut b = (s.len() as u32).to_le_bytes().to_vec();
    b.extend_from_slice(s.as_bytes());
    b
}

fn ros_header(seq: u32, stamp: u64, frame_id: &str) -> Vec<u8> {
    let mut b = seq.to_le_bytes().to_vec();
    b.extend(time(stamp));
    b.extend(string(frame_id));
    b
}

/// An image as librealsense writes it: frame_id "1" and a trailing depth unit when `units`.
struct Img<'a> {
    seq: u32,
    stamp: u64,
    w: u32,
    h: u32,
    encoding: &'a str,
    big_endian: bool,
    step: u32,
    data: Vec<u8>,
    units: Option<f32>,
}

impl Img<'_> {
    fn bytes(&self) -> Vec<u8> {
        let mut b = ros_header(
            self.seq,
            self.stamp,
            if self.units.is_some() { "1" } else { "" },
        );
        b.extend(self.h.to_le_bytes());
        b.extend(self.w.to_le_bytes());
        b.extend(string(self.encoding));
        b.push(u8::from(self.big_endian));
        b.extend(self.step.to_le_bytes());
        b.extend((self.data.len() as u32).to_le_bytes());
        b.extend(&self.data);
        if let Some(u) = self.units {
            b.extend(u.to_le_bytes());
        }
        b
    }
}

fn camera_info(w: u32, h: u32, [fx, fy, cx, cy]: [f64; 4]) -> Vec<u8> {
    let mut b = ros_header(0, 0, "");
    b.extend(h.to_le_bytes());
    b.extend(w.to_le_bytes());
    b.extend(string("Brown Conrady"));
    b.extend(5u32.to_le_bytes());
    b.extend([0u8; 40]);
    for k in [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0] {
        b.extend(k.to_le_bytes());
    }
    b.extend([0u8; 8 * 21 + 4 * 6 + 1]);
    b
}

const W: u32 = 4;
const H: u32 = 3;
const COLOUR_K: [f64; 4] = [3.5, 3.25, 1.75, 0.5];
const DEPTH_K: [f64; 4] = [2.5, 2.25, 1.5, 1.25];

fn rgb_of(n: u32) -> Vec<u8> {
    (0..W * H * 3).map(|i| (i * 5 + n * 17 + 1) as u8).collect()
}

fn depth_of(n: u32) -> Vec<u16> {
    (0..W * H)
        .map(|i| (1000 + 7 * i + 100 * n) as u16)
        .collect()
}

fn colour_img(n: u32, stamp: u64) -> Img<'static> {
    Img {
        seq: n,
        stamp,
        w: W,
        h: H,
        encoding: "rgb8",
        big_endian: false,
        step: W * 3,
        data: rgb_of(n),
        units: Some(0.0),
    }
}

fn depth_img(n: u32, stamp: u64) -> Img<'static> {
    Img {
        seq: n,
        stamp,
        w: W,
        h: H,
        encoding: "mono16",
        big_endian: false,
        step: W * 2,
        data: depth_of(n).iter().flat_map(|d| d.to_le_bytes()).collect(),
        units: Some(0.00025),
    }
}

fn infos() -> Vec<Msg> {
    vec![
        (DEPTH_INFO, 1, camera_info(W, H, DEPTH_K)),
        (COLOUR_INFO, 1, camera_info(W, H, COLOUR_K)),
        (UNITS, 1, 0.001f32.to_le_bytes().to_vec()),
    ]
}

/// Frames `0..n`, depth then colour, 33 ms apart, in one chunk after the stream infos.
fn frames(n: u32, edit: impl Fn(&mut Img<'static>, &mut Img<'static>)) -> Vec<Msg> {
    let mut msgs = infos();
    for i in 0..n {
        let stamp = 1_000_000_000 + u64::from(i) * 33_000_000;
        let (mut c, mut d) = (colour_img(i, stamp), depth_img(i, stamp));
        edit(&mut c, &mut d);
        msgs.push((DEPTH, 10 + u64::from(i) * 2, d.bytes()));
        msgs.push((COLOUR, 11 + u64::from(i) * 2, c.bytes()));
    }
    msgs
}

fn write(dir: &tempfile::TempDir, bytes: &[u8]) -> PathBuf {
    let p = dir.path().join("rec.bag");
    std::fs::write(&p, bytes).unwrap();
    p
}

fn open(bytes: &[u8]) -> Result<BagSource, BagError> {
    let dir = tempfile::tempdir().unwrap();
    BagSource::open(&write(&dir, bytes), W, H)
}

fn fill(src: &mut BagSource) -> Result<(Vec<u8>, Vec<u16>), CaptureError> {
    let g = src.geometry();
    let (mut rgb, mut depth) = (vec![0; g.rgb_len()], vec![0; g.depth_len()]);
    src.fill(&TcpPose([0.0; 6]), 0, &mut rgb, &mut depth)?;
    let depth = depth
        .chunks_exact(2)
        .map(|p| u16::from_le_bytes([p[0], p[1]]))
        .collect();
    Ok((rgb, depth))
}

fn unsupported(bytes: &[u8]) -> String {
    let e = open(bytes).unwrap_err();
    assert!(matches!(e, BagError::Unsupported { .. }), "{e}");
    let s = e.to_string();
    assert!(s.contains("rec.bag"), "{s}");
    s
}

#[test]
fn plays_the_recorded_pixels_depth_and_intrinsics_then_ends() {
    let mut src = open(&bag(&[frames(2, |_, _| {})])).unwrap();
    assert_eq!(src.frames(), 2);
    let g = src.geometry();
    let [fx, fy, cx, cy] = COLOUR_K;
    assert_eq!(g.intrinsics, Intrinsics { fx, fy, cx, cy });
    let [fx, fy, cx, cy] = DEPTH_K;
    assert_eq!(src.depth_intrinsics(), Intrinsics { fx, fy, cx, cy });
    // The per-frame unit wins over the option's 0.001.
    assert_eq!(g.depth_scale, f64::from(0.00025f32));
    for n in 0..2 {
        assert_eq!(
            fill(&mut src).unwrap(),
            (rgb_of(n), depth_of(n)),
            "frame {n}"
        );
    }
    let e = fill(&mut src).unwrap_err().to_string();
    assert!(
        e.contains("rec.bag") && e.contains("ends after 2 frames"),
        "{e}"
    );
}

#[test]
fn bgr8_colour_comes_out_as_rgb() {
    let mut src = open(&bag(&[frames(1, |c, _| {
        c.encoding = "bgr8";
        for px in c.data.chunks_exact_mut(3) {
            px.swap(0, 2);
        }
    })]))
    .unwrap();
    assert_eq!(fill(&mut src).unwrap().0, rgb_of(0));
}

#[test]
fn padded_rows_and_big_endian_depth_are_unpacked() {
    let mut src = open(&bag(&[frames(1, |c, d| {
        c.step = W * 3 + 2;
        c.data = c
            .data
            .chunks_exact(W as usize * 3)
            .flat_map(|row| [row, &[9, 9]].concat())
            .collect();
        d.big_endian = true;
        d.data = depth_of(0).iter().flat_map(|v| v.to_be_bytes()).collect();
    })]))
    .unwrap();
    assert_eq!(fill(&mut src).unwrap(), (rgb_of(0), depth_of(0)));
}

#[test]
fn without_per_frame_units_the_depth_sensor_option_is_used() {
    let src = open(&bag(&[frames(2, |c, d| {
        c.units = None;
        d.units = None;
    })]))
    .unwrap();
    assert_eq!(src.geometry().depth_scale, f64::from(0.001f32));
}

#[test]
fn depth_units_that_change_are_refused() {
    let e = unsupported(&bag(&[frames(2, |_, d| {
        if d.seq == 1 {
            d.units = Some(0.001);
        }
    })]));
    assert!(e.contains("depth units change"), "{e}");
}

#[test]
fn a_changing_option_without_per_frame_units_is_refused() {
    let mut msgs = frames(2, |c, d| {
        c.units = None;
        d.units = None;
    });
    msgs.push((UNITS, 20, 0.0001f32.to_le_bytes().to_vec()));
    let e = unsupported(&bag(&[msgs]));
    assert!(e.contains("Depth_Units option changes"), "{e}");
}

#[test]
fn each_colour_frame_takes_the_depth_frame_of_nearest_stamp() {
    // Depth frame 1 was dropped; colour 1 sits halfway between depth 0 and 2 (the earlier
    // wins) and colour 2 is 1 ms off depth 2.
    let mut msgs = infos();
    let ms = 1_000_000;
    for (n, stamp) in [(0, 0), (2, 66 * ms)] {
        msgs.push((DEPTH, 10 + stamp, depth_img(n, stamp).bytes()));
    }
    for (n, stamp) in [(0, 0), (1, 33 * ms), (2, 67 * ms)] {
        msgs.push((COLOUR, 11 + stamp, colour_img(n, stamp).bytes()));
    }
    let mut src = open(&bag(&[msgs])).unwrap();
    let mut seen = Vec::new();
    while let Some(pair) = src.next_frame_numbers() {
        let (_, depth) = fill(&mut src).unwrap();
        assert_eq!(depth, depth_of(pair.1));
        seen.push(pair);
    }
    assert_eq!(seen, [(0, 0), (1, 0), (2, 2)]);
}

#[test]
fn frames_in_later_chunks_are_read_back() {
    let all = frames(3, |_, _| {});
    let (first, rest) = all.split_at(infos().len() + 2);
    let (second, third) = rest.split_at(2);
    let mut src = open(&bag(&[first.to_vec(), second.to_vec(), third.to_vec()])).unwrap();
    assert_eq!(src.frames(), 3);
    for n in 0..3 {
        assert_eq!(
            fill(&mut src).unwrap(),
            (rgb_of(n), depth_of(n)),
            "frame {n}"
        );
    }
}

#[test]
fn a_size_other_than_capture_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let e = BagSource::open(&write(&dir, &bag(&[frames(1, |_, _| {})])), 8, 6)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("rec.bag") && e.contains("4x3") && e.contains("8x6"),
        "{e}"
    );
}

#[test]
fn an_unsupported_encoding_is_named() {
    let e = unsupported(&bag(&[frames(1, |c, _| c.encoding = "yuyv")]));
    assert!(e.contains("`yuyv`") && e.contains("Color_0"), "{e}");
}

#[test]
fn a_bag_without_a_depth_stream_lists_its_image_topics() {
    let msgs: Vec<Msg> = frames(1, |_, _| {})
        .into_iter()
        .filter(|m| m.0 != DEPTH)
        .collect();
    let mut b = bag(&[msgs]);
    // Rename the depth connection (same length) so the bag has no depth image topic.
    let from = b"/device_0/sensor_0/Depth_0/image/data";
    let to = b"/device_0/sensor_0/Dipth_0/image/data";
    while let Some(i) = b.windows(from.len()).position(|w| w == from) {
        b[i..i + to.len()].copy_from_slice(to);
    }
    let e = unsupported(&b);
    assert!(
        e.contains("Dipth_0") && e.contains("Color_0/image/data"),
        "{e}"
    );
}

#[test]
fn a_file_that_is_not_a_bag_is_named() {
    let e = open(b"P6\n4 3\n255\n").unwrap_err();
    assert!(matches!(e, BagError::Malformed { .. }), "{e}");
    assert!(e.to_string().contains("rec.bag"), "{e}");
}

#[test]
fn an_unfinished_recording_without_index_is_refused() {
    let mut b = bag(&[frames(1, |_, _| {})]);
    let at = b.windows(10).position(|w| w == b"index_pos=").unwrap() + 10;
    b[at..at + 8].fill(0);
    let e = unsupported(&b);
    assert!(e.contains("no index"), "{e}");
}

#[test]
fn stream_topics_are_parsed_strictly() {
    assert_eq!(
        stream_topic("/device_0/sensor_1/Color_0/image/data"),
        Some(("Color", "/device_0/sensor_1/Color_0", "/device_0/sensor_1"))
    );
    for t in [
        "/device_0/sensor_1/Color_0/image/metadata",
        "/device_0/sensor_x/Color_0/image/data",
        "/device_0/Color_0/image/data",
        "device_0/sensor_1/Color_0/image/data",
        "/device_0/sensor_1/Color/image/data",
    ] {
        assert_eq!(stream_topic(t), None, "{t}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn message_decoders_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = parse_image(&bytes);
        let _ = parse_camera_info(&bytes);
        let _ = parse_f32(&bytes);
    }

    #[test]
    fn garbage_after_the_bag_line_is_an_error(tail in proptest::collection::vec(any::<u8>(), 0..600)) {
        let mut b = MAGIC.to_vec();
        b.extend(tail);
        let e = open(&b).unwrap_err();
        prop_assert!(e.to_string().contains("rec.bag"), "{}", e);
    }

    #[test]
    fn a_damaged_bag_is_an_error_or_plays_never_a_panic(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let mut b = bag(&[frames(2, |_, _| {})]);
        for (i, v) in flips {
            let i = i.index(b.len());
            b[i] = v;
        }
        if truncate {
            b.truncate(cut.index(b.len()));
        }
        if let Ok(mut src) = open(&b) {
            for _ in 0..3 {
                let _ = fill(&mut src);
            }
        }
    }
}
