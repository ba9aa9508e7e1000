//! The ROS 2 messages AOD reads and writes, decoded from and encoded to CDR field by field
//! (the `.msg` definitions' order): `builtin_interfaces/{Time, Duration}`,
//! `std_msgs/{Header, ColorRGBA, String}`, `sensor_msgs/{Image, CompressedImage, CameraInfo}`,
//! `geometry_msgs/{PoseStamped, TransformStamped}`, `tf2_msgs/TFMessage`,
//! `vision_msgs/Detection2DArray`, `visualization_msgs/{Marker, MarkerArray}`,
//! `diagnostic_msgs/DiagnosticArray`. Their `.msg` texts, as an MCAP `ros2msg` schema wants
//! them, are in [`super::msgdef`].
//!
//! ```
//! use aod_stages::ros2::msg::{Header, Image, Time};
//! let img = Image {
//!     header: Header { stamp: Time { sec: 1, nanosec: 5 }, frame_id: "camera".into() },
//!     height: 1, width: 2, encoding: "rgb8".into(), is_bigendian: 0, step: 6,
//!     data: vec![1, 2, 3, 4, 5, 6],
//! };
//! assert_eq!(Image::decode(&img.encode()).unwrap(), img);
//! ```

use super::cdr::{CdrError, Reader, Writer};

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch (0 before it).
    pub fn ns(&self) -> u64 {
        u64::try_from(self.sec).unwrap_or(0) * 1_000_000_000 + u64::from(self.nanosec)
    }

    /// The time of `ns` nanoseconds since the epoch.
    pub fn of_ns(ns: u64) -> Self {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError> {
        Ok(Time {
            sec: r.i32("header.stamp.sec")?,
            nanosec: r.u32("header.stamp.nanosec")?,
        })
    }

    fn write(&self, w: &mut Writer) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// When the data was taken.
    pub stamp: Time,
    /// The coordinate frame.
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut Reader<'_>) -> Result<Self, CdrError> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string("header.frame_id")?,
        })
    }

    fn write(&self, w: &mut Writer) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
}

/// `sensor_msgs/Image`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Image {
    /// Stamp and frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `rgb8`, `bgr8`, `16UC1`, `mono16`, ...
    pub encoding: String,
    /// Whether multi-byte pixels are big endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// `step · height` bytes.
    pub data: Vec<u8>,
}

impl Image {
    /// Decodes a CDR payload.
    pub fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(payload)?;
        Ok(Image {
            header: Header::read(&mut r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")?,
            step: r.u32("step")?,
            data: r.bytes("data")?.to_vec(),
        })
    }

    /// Encodes as a CDR payload.
    pub fn encode(&self) -> Vec<u8> {
        image(
            &self.header,
            [self.height, self.width, self.step],
            &self.encoding,
            self.is_bigendian,
            &self.data,
        )
    }
}

/// `sensor_msgs/Image` as a CDR payload, from borrowed pixels (`[height, width, step]`): the
/// one copy of a frame's bytes a publisher makes.
pub fn image(
    header: &Header,
    [height, width, step]: [u32; 3],
    encoding: &str,
    is_bigendian: u8,
    data: &[u8],
) -> Vec<u8> {
    let mut w = Writer::with_capacity(data.len() + 64 + header.frame_id.len() + encoding.len());
    header.write(&mut w);
    w.u32(height);
    w.u32(width);
    w.string(encoding);
    w.u8(is_bigendian);
    w.u32(step);
    w.bytes(data);
    w.finish()
}

/// `sensor_msgs/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// `jpeg`, `png`, `rgb8; png compressed bgr8`, `16UC1; compressedDepth png`, ...
    pub format: String,
    /// The compressed bytes.
    pub data: Vec<u8>,
}

impl CompressedImage {
    /// Decodes a CDR payload.
    pub fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(payload)?;
        Ok(CompressedImage {
            header: Header::read(&mut r)?,
            format: r.string("format")?,
            data: r.bytes("data")?.to_vec(),
        })
    }

    /// Encodes as a CDR payload.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        w.string(&self.format);
        w.bytes(&self.data);
        w.finish()
    }
}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RegionOfInterest {
    /// Left column.
    pub x_offset: u32,
    /// Top row.
    pub y_offset: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Whether the region is rectified.
    pub do_rectify: bool,
}

/// `sensor_msgs/CameraInfo`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraInfo {
    /// Stamp and frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, ... (empty: none given).
    pub distortion_model: String,
    /// The distortion coefficients.
    pub d: Vec<f64>,
    /// The intrinsic matrix, row major: `fx 0 cx; 0 fy cy; 0 0 1`.
    pub k: [f64; 9],
    /// The rectification rotation.
    pub r: [f64; 9],
    /// The projection matrix (3×4).
    pub p: [f64; 12],
    /// Horizontal binning.
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// The region of interest.
    pub roi: RegionOfInterest,
}

impl CameraInfo {
    /// Decodes a CDR payload.
    pub fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(payload)?;
        Ok(CameraInfo {
            header: Header::read(&mut r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            distortion_model: r.string("distortion_model")?,
            d: r.f64_seq("d")?,
            k: r.f64_array("k")?,
            r: r.f64_array("r")?,
            p: r.f64_array("p")?,
            binning_x: r.u32("binning_x")?,
            binning_y: r.u32("binning_y")?,
            roi: RegionOfInterest {
                x_offset: r.u32("roi.x_offset")?,
                y_offset: r.u32("roi.y_offset")?,
                height: r.u32("roi.height")?,
                width: r.u32("roi.width")?,
                do_rectify: r.u8("roi.do_rectify")? != 0,
            },
        })
    }

    /// Encodes as a CDR payload.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.header.write(&mut w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model);
        w.f64_seq(&self.d);
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        w.u32(self.roi.x_offset);
        w.u32(self.roi.y_offset);
        w.u32(self.roi.height);
        w.u32(self.roi.width);
        w.u8(u8::from(self.roi.do_rectify));
        w.finish()
    }
}

/// `geometry_msgs/Pose` (or a `Transform`'s translation and rotation: the same fields).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    /// Position (translation), metres.
    pub position: [f64; 3],
    /// Orientation, a unit quaternion `[x, y, z, w]`.
    pub orientation: [f64; 4],
}

impl Pose {
    /// The pose of a UR-style `[x, y, z, rx, ry, rz]` (a rotation vector, radians).
    pub fn of_rotation_vector(p: [f64; 6]) -> Self {
        let r =
            nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(p[3], p[4], p[5]));
        Pose {
            position: [p[0], p[1], p[2]],
            orientation: [r.i, r.j, r.k, r.w],
        }
    }

    /// The pose of an isometry.
    pub fn of_isometry(t: &nalgebra::Isometry3<f64>) -> Self {
        let (v, r) = (t.translation.vector, t.rotation);
        Pose {
            position: [v.x, v.y, v.z],
            orientation: [r.i, r.j, r.k, r.w],
        }
    }

    fn write(&self, w: &mut Writer) {
        for v in self.position.iter().chain(&self.orientation) {
            w.f64(*v);
        }
    }
}

/// `geometry_msgs/PoseStamped`: a CDR payload.
pub fn pose_stamped(header: &Header, pose: &Pose) -> Vec<u8> {
    let mut w = Writer::new();
    header.write(&mut w);
    pose.write(&mut w);
    w.finish()
}

/// `geometry_msgs/TransformStamped`: `child` in `header.frame_id`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// The child's pose in the parent frame.
    pub transform: Pose,
}

/// `tf2_msgs/TFMessage`: a CDR payload.
pub fn tf_message(transforms: &[TransformStamped]) -> Vec<u8> {
    let mut w = Writer::new();
    w.u32(u32::try_from(transforms.len()).unwrap_or(u32::MAX));
    for t in transforms {
        t.header.write(&mut w);
        w.string(&t.child_frame_id);
        t.transform.write(&mut w);
    }
    w.finish()
}

/// One detection of `vision_msgs/Detection2D` (vision_msgs 4, ROS 2 Humble and later).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Detection2D {
    /// The class (`ObjectHypothesis.class_id`).
    pub class_id: String,
    /// Its score.
    pub score: f64,
    /// The box's centre, pixels.
    pub center: [f64; 2],
    /// The box's width and height, pixels.
    pub size: [f64; 2],
}

/// `vision_msgs/Detection2DArray`: a CDR payload (each detection's header is the array's).
pub fn detection_2d_array(header: &Header, detections: &[Detection2D]) -> Vec<u8> {
    let mut w = Writer::new();
    header.write(&mut w);
    w.u32(u32::try_from(detections.len()).unwrap_or(u32::MAX));
    for d in detections {
        header.write(&mut w);
        // results: one ObjectHypothesisWithPose (hypothesis, then a PoseWithCovariance).
        w.u32(1);
        w.string(&d.class_id);
        w.f64(d.score);
        Pose::default().write(&mut w);
        w.f64_array(&[0.0; 36]);
        // bbox: Pose2D center (Point2D position, theta), size_x, size_y.
        w.f64(d.center[0]);
        w.f64(d.center[1]);
        w.f64(0.0);
        w.f64(d.size[0]);
        w.f64(d.size[1]);
        // id
        w.string("");
    }
    w.finish()
}

/// `builtin_interfaces/Duration`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Duration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

/// `std_msgs/ColorRGBA`: each component in `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ColorRGBA {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity.
    pub a: f32,
}

impl ColorRGBA {
    fn write(&self, w: &mut Writer) {
        for v in [self.r, self.g, self.b, self.a] {
            w.f32(v);
        }
    }
}

/// `visualization_msgs/Marker` as ROS 2 Jazzy defines it. The fields AOD draws nothing with
/// (`texture_resource`, `texture`, `uv_coordinates`, `mesh_resource`, `mesh_file`,
/// `mesh_use_embedded_materials`) are written empty.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Marker {
    /// Stamp and the frame the points are in.
    pub header: Header,
    /// The namespace: with `id`, what a later marker replaces.
    pub ns: String,
    /// The marker's id within its namespace.
    pub id: i32,
    /// What it draws ([`Marker::ARROW`], [`Marker::SPHERE_LIST`], ...); `type` in the `.msg`.
    pub kind: i32,
    /// [`Marker::ADD`] (also modifies), `DELETE` (2) or `DELETEALL` (3).
    pub action: i32,
    /// The pose of the marker's frame of points in `header.frame_id`.
    pub pose: Pose,
    /// Size, metres: a list's point diameter (x, y, z), a line's width (x), an arrow's shaft
    /// diameter, head diameter and head length (x, y, z).
    pub scale: [f64; 3],
    /// The colour of the whole marker (of points without their own).
    pub color: ColorRGBA,
    /// How long a viewer keeps it (zero: until replaced).
    pub lifetime: Duration,
    /// Whether it moves with its frame after it was received.
    pub frame_locked: bool,
    /// The points of a list, a line or an arrow (start, end).
    pub points: Vec<[f64; 3]>,
    /// One colour per point (empty: `color` for all).
    pub colors: Vec<ColorRGBA>,
    /// The text of a text marker.
    pub text: String,
}

impl Marker {
    /// An arrow (from `points[0]` to `points[1]`, or along the pose's x axis).
    pub const ARROW: i32 = 0;
    /// A sphere at the pose.
    pub const SPHERE: i32 = 2;
    /// A line through `points`.
    pub const LINE_STRIP: i32 = 4;
    /// A sphere at each of `points`.
    pub const SPHERE_LIST: i32 = 7;
    /// A square point at each of `points`.
    pub const POINTS: i32 = 8;
    /// Adds the marker, or replaces the one of the same `ns` and `id`.
    pub const ADD: i32 = 0;

    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string(&self.ns);
        w.i32(self.id);
        w.i32(self.kind);
        w.i32(self.action);
        self.pose.write(w);
        w.f64_array(&self.scale);
        self.color.write(w);
        w.i32(self.lifetime.sec);
        w.u32(self.lifetime.nanosec);
        w.u8(u8::from(self.frame_locked));
        w.u32(u32::try_from(self.points.len()).unwrap_or(u32::MAX));
        for p in &self.points {
            w.f64_array(p);
        }
        w.u32(u32::try_from(self.colors.len()).unwrap_or(u32::MAX));
        for c in &self.colors {
            c.write(w);
        }
        // texture_resource, then texture: a sensor_msgs/CompressedImage with nothing in it.
        w.string("");
        Header::default().write(w);
        w.string("");
        w.bytes(&[]);
        // uv_coordinates: none.
        w.u32(0);
        w.string(&self.text);
        // mesh_resource, then mesh_file (filename, data), then mesh_use_embedded_materials.
        w.string("");
        w.string("");
        w.bytes(&[]);
        w.u8(0);
    }
}

/// `visualization_msgs/MarkerArray`: a CDR payload.
pub fn marker_array(markers: &[Marker]) -> Vec<u8> {
    let mut w = Writer::new();
    w.u32(u32::try_from(markers.len()).unwrap_or(u32::MAX));
    for m in markers {
        m.write(&mut w);
    }
    w.finish()
}

/// `diagnostic_msgs/DiagnosticStatus`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DiagnosticStatus {
    /// 0 OK, 1 WARN, 2 ERROR, 3 STALE.
    pub level: u8,
    /// The component (`aod: capture`).
    pub name: String,
    /// A short human-readable state.
    pub message: String,
    /// The hardware or process it is about.
    pub hardware_id: String,
    /// Key/value pairs.
    pub values: Vec<(String, String)>,
}

/// `diagnostic_msgs/DiagnosticArray`: a CDR payload.
pub fn diagnostic_array(header: &Header, status: &[DiagnosticStatus]) -> Vec<u8> {
    let mut w = Writer::new();
    header.write(&mut w);
    w.u32(u32::try_from(status.len()).unwrap_or(u32::MAX));
    for s in status {
        w.u8(s.level);
        w.string(&s.name);
        w.string(&s.message);
        w.string(&s.hardware_id);
        w.u32(u32::try_from(s.values.len()).unwrap_or(u32::MAX));
        for (k, v) in &s.values {
            w.string(k);
            w.string(v);
        }
    }
    w.finish()
}

/// `std_msgs/String`.
pub fn decode_string(payload: &[u8]) -> Result<String, CdrError> {
    Reader::new(payload)?.string("data")
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn info() -> CameraInfo {
        CameraInfo {
            header: Header {
                stamp: Time { sec: 3, nanosec: 9 },
                frame_id: "camera_color_optical_frame".into(),
            },
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.0, 0.0, 0.0],
            k: [600.0, 0.0, 319.5, 0.0, 601.0, 239.5, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                600.0, 0.0, 319.5, 0.0, 0.0, 601.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        }
    }

    /// Reads one `visualization_msgs/Marker` field by field in the `.msg`'s order (what a
    /// subscriber's generated code does): its type, points, colours and text, and every field
    /// AOD leaves empty checked empty.
    /// What [`read_marker`] read of a marker.
    struct Read {
        kind: i32,
        points: Vec<[f64; 3]>,
        colors: Vec<[f32; 4]>,
        text: String,
        scale: [f64; 3],
    }

    fn read_marker(r: &mut Reader<'_>) -> Read {
        let _header = Header::read(r).unwrap();
        assert_eq!(r.string("ns").unwrap(), "aod/test");
        let _id = r.i32("id").unwrap();
        let kind = r.i32("type").unwrap();
        assert_eq!(r.i32("action").unwrap(), Marker::ADD);
        let pose: [f64; 7] = r.f64_array("pose").unwrap();
        assert_eq!(pose[6], 1.0, "the identity quaternion's w");
        let scale = r.f64_array("scale").unwrap();
        let _color: [f32; 4] = [(); 4].map(|_| r.f32("color").unwrap());
        assert_eq!(
            (
                r.i32("lifetime.sec").unwrap(),
                r.u32("lifetime.nanosec").unwrap()
            ),
            (0, 0)
        );
        assert_eq!(r.u8("frame_locked").unwrap(), 0);
        let n = r.u32("points").unwrap();
        let points = (0..n).map(|_| r.f64_array("points").unwrap()).collect();
        let n = r.u32("colors").unwrap();
        let colors = (0..n)
            .map(|_| [(); 4].map(|_| r.f32("colors").unwrap()))
            .collect();
        assert_eq!(r.string("texture_resource").unwrap(), "");
        let _texture_header = Header::read(r).unwrap();
        assert_eq!(r.string("texture.format").unwrap(), "");
        assert!(r.bytes("texture.data").unwrap().is_empty());
        assert_eq!(r.u32("uv_coordinates").unwrap(), 0);
        let text = r.string("text").unwrap();
        assert_eq!(r.string("mesh_resource").unwrap(), "");
        assert_eq!(r.string("mesh_file.filename").unwrap(), "");
        assert!(r.bytes("mesh_file.data").unwrap().is_empty());
        assert_eq!(r.u8("mesh_use_embedded_materials").unwrap(), 0);
        Read {
            kind,
            points,
            colors,
            text,
            scale,
        }
    }

    fn marker(kind: i32, points: Vec<[f64; 3]>, colors: Vec<ColorRGBA>) -> Marker {
        Marker {
            header: Header {
                stamp: Time { sec: 4, nanosec: 2 },
                frame_id: "base".into(),
            },
            ns: "aod/test".into(),
            kind,
            pose: Pose {
                orientation: [0.0, 0.0, 0.0, 1.0],
                ..Pose::default()
            },
            scale: [0.1, 0.2, 0.3],
            points,
            colors,
            ..Marker::default()
        }
    }

    #[test]
    fn a_marker_array_reads_back_field_by_field_in_the_msg_order() {
        let red = ColorRGBA {
            r: 1.0,
            g: 0.0,
            b: 0.0,
            a: 1.0,
        };
        let list = marker(
            Marker::SPHERE_LIST,
            vec![[1.0, 2.0, 3.0], [-1.0, 0.5, 0.25]],
            vec![red, ColorRGBA { a: 0.5, ..red }],
        );
        let mut arrow = marker(Marker::ARROW, vec![[0.0; 3], [0.0, 0.0, 1.0]], vec![]);
        arrow.text = "best".into();
        let bytes = marker_array(&[list, arrow]);
        let mut r = Reader::new(&bytes).unwrap();
        assert_eq!(r.u32("markers").unwrap(), 2);
        let list = read_marker(&mut r);
        assert_eq!(list.kind, Marker::SPHERE_LIST);
        assert_eq!(list.points, vec![[1.0, 2.0, 3.0], [-1.0, 0.5, 0.25]]);
        assert_eq!(
            list.colors,
            vec![[1.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.5]]
        );
        assert_eq!(list.scale, [0.1, 0.2, 0.3]);
        let arrow = read_marker(&mut r);
        assert_eq!(
            (arrow.kind, arrow.points.len(), arrow.colors.len()),
            (Marker::ARROW, 2, 0)
        );
        assert_eq!(arrow.text, "best");
        assert_eq!(r.remaining(), 0, "nothing after the last marker");
    }

    #[test]
    fn a_marker_s_points_are_aligned_to_eight_after_its_frame_locked_byte() {
        // From the end of the encapsulation header: the array's count (4), the stamp (8), the
        // frame id (4 + "base\0") → 21; ns at 24 (4 + 9) → 37; id at 40, type, action → 52;
        // the pose at 56 (7 doubles) → 112, scale → 136, colour → 152, lifetime → 160,
        // frame_locked → 161; the point count at 164, the point at 168.
        let bytes = marker_array(&[marker(Marker::POINTS, vec![[7.5, 0.0, 0.0]], vec![])]);
        let body = &bytes[4..];
        assert_eq!(&body[164..168], &1u32.to_le_bytes());
        assert_eq!(&body[168..176], &7.5f64.to_le_bytes());
    }

    #[test]
    fn camera_info_round_trips() {
        let i = info();
        assert_eq!(CameraInfo::decode(&i.encode()).unwrap(), i);
    }

    #[test]
    fn a_compressed_image_round_trips() {
        let c = CompressedImage {
            header: Header::default(),
            format: "16UC1; compressedDepth png".into(),
            data: vec![9; 17],
        };
        assert_eq!(CompressedImage::decode(&c.encode()).unwrap(), c);
    }

    #[test]
    fn a_truncated_camera_info_names_the_field_it_ends_in() {
        let b = info().encode();
        let e = CameraInfo::decode(&b[..b.len() - 30]).unwrap_err();
        assert!(
            e.to_string().contains("`p`") || e.to_string().contains("binning"),
            "{e}"
        );
    }

    #[test]
    fn a_rotation_vector_becomes_its_unit_quaternion() {
        let p = Pose::of_rotation_vector([0.0, 0.0, 0.0, 0.0, 0.0, std::f64::consts::PI]);
        let [x, y, z, w] = p.orientation;
        assert!(x.abs() < 1e-12 && y.abs() < 1e-12 && (z - 1.0).abs() < 1e-12 && w.abs() < 1e-12);
    }

    #[test]
    fn a_pose_stamped_is_a_header_then_seven_doubles() {
        let h = Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "world".into(),
        };
        let b = pose_stamped(&h, &Pose::default());
        // 4 header + 8 stamp + 4 + 6 ("world\0") = 22 → aligned to 24 from the body start.
        assert_eq!(b.len(), 4 + 24 + 7 * 8);
    }

    #[test]
    fn time_converts_to_and_from_nanoseconds() {
        let t = Time::of_ns(3_000_000_009);
        assert_eq!((t.sec, t.nanosec, t.ns()), (3, 9, 3_000_000_009));
    }
}
