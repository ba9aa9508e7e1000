//! The `.msg` definitions of the ROS 2 messages AOD writes, and their MCAP `ros2msg` schema
//! text (the MCAP ROS 2 profile: the type's own definition, then each type it uses, directly or
//! not, once, after a line of 80 `=` and `MSG: pkg/Name`), as rosbag2 writes them into a bag
//! and as readers that carry no type library (`mcap-ros2-support`, rosbags' own parser) need
//! them to decode a message.
//!
//! The field lists are ROS 2 Jazzy's (`common_interfaces` 5, `vision_msgs` 4), in their
//! order: the order is the wire format. Comments and default values are left out; constants
//! are kept where AOD's messages use them.
//!
//! ```
//! use aod_stages::ros2::msgdef;
//! let s = msgdef::schema("sensor_msgs/msg/Image").unwrap();
//! assert!(s.starts_with("std_msgs/Header header\n"));
//! assert!(s.contains(&format!("{}\nMSG: builtin_interfaces/Time\n", "=".repeat(80))));
//! ```

/// Each definition: `pkg/Name` and its `.msg` text (fields in order, one a line).
const DEFINITIONS: &[(&str, &str)] = &[
    ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
    ("builtin_interfaces/Duration", "int32 sec\nuint32 nanosec\n"),
    (
        "std_msgs/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
    ),
    (
        "std_msgs/ColorRGBA",
        "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    ),
    ("std_msgs/String", "string data\n"),
    (
        "sensor_msgs/Image",
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
         uint8 is_bigendian\nuint32 step\nuint8[] data\n",
    ),
    (
        "sensor_msgs/CompressedImage",
        "std_msgs/Header header\nstring format\nuint8[] data\n",
    ),
    (
        "sensor_msgs/RegionOfInterest",
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
    ),
    (
        "sensor_msgs/CameraInfo",
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n\
         float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n\
         uint32 binning_y\nRegionOfInterest roi\n",
    ),
    ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
    (
        "geometry_msgs/Quaternion",
        "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    ),
    (
        "geometry_msgs/Pose",
        "Point position\nQuaternion orientation\n",
    ),
    (
        "geometry_msgs/PoseStamped",
        "std_msgs/Header header\nPose pose\n",
    ),
    (
        "geometry_msgs/PoseWithCovariance",
        "Pose pose\nfloat64[36] covariance\n",
    ),
    (
        "geometry_msgs/Transform",
        "Vector3 translation\nQuaternion rotation\n",
    ),
    (
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
    ),
    (
        "tf2_msgs/TFMessage",
        "geometry_msgs/TransformStamped[] transforms\n",
    ),
    ("vision_msgs/Point2D", "float64 x\nfloat64 y\n"),
    (
        "vision_msgs/Pose2D",
        "vision_msgs/Point2D position\nfloat64 theta\n",
    ),
    (
        "vision_msgs/BoundingBox2D",
        "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    ),
    (
        "vision_msgs/ObjectHypothesis",
        "string class_id\nfloat64 score\n",
    ),
    (
        "vision_msgs/ObjectHypothesisWithPose",
        "ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
    ),
    (
        "vision_msgs/Detection2D",
        "std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox2D bbox\n\
         string id\n",
    ),
    (
        "vision_msgs/Detection2DArray",
        "std_msgs/Header header\nDetection2D[] detections\n",
    ),
    ("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n"),
    (
        "visualization_msgs/MeshFile",
        "string filename\nuint8[] data\n",
    ),
    (
        "visualization_msgs/Marker",
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
         int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n\
         int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n\
         int32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
         std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
         geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
         builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n\
         std_msgs/ColorRGBA[] colors\nstring texture_resource\n\
         sensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\n\
         string mesh_resource\nMeshFile mesh_file\nbool mesh_use_embedded_materials\n",
    ),
    ("visualization_msgs/MarkerArray", "Marker[] markers\n"),
    ("diagnostic_msgs/KeyValue", "string key\nstring value\n"),
    (
        "diagnostic_msgs/DiagnosticStatus",
        "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\n\
         string message\nstring hardware_id\nKeyValue[] values\n",
    ),
    (
        "diagnostic_msgs/DiagnosticArray",
        "std_msgs/Header header\nDiagnosticStatus[] status\n",
    ),
];

/// The types a `.msg` field may have without naming a message.
const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
];

/// The line before each dependency's definition.
const SEPARATOR: &str =
    "================================================================================";

/// `pkg/Name` of `pkg/msg/Name` (or of `pkg/Name`).
fn short(ros_type: &str) -> String {
    let mut parts = ros_type.split('/');
    match (parts.next(), parts.next(), parts.next()) {
        (Some(pkg), Some("msg"), Some(name)) => format!("{pkg}/{name}"),
        _ => ros_type.to_string(),
    }
}

/// The `.msg` text of `pkg/msg/Name` (or `pkg/Name`), if AOD writes that type.
pub fn definition(ros_type: &str) -> Option<&'static str> {
    let name = short(ros_type);
    DEFINITIONS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
}

/// The message types a definition of package `pkg` uses, as `pkg/Name`, in the order its
/// fields name them (a bare name is of the same package; constants are skipped).
fn uses(pkg: &str, text: &str) -> Vec<String> {
    text.lines()
        .filter_map(|line| {
            let mut words = line.split_whitespace();
            let (kind, name) = (words.next()?, words.next()?);
            if name.contains('=') {
                return None;
            }
            // `T[]`, `T[9]`, `T[<=9]`, `string<=9`: the element type.
            let base = kind.split(['[', '<']).next().unwrap_or(kind);
            if PRIMITIVES.contains(&base) {
                None
            } else if base.contains('/') {
                Some(short(base))
            } else {
                Some(format!("{pkg}/{base}"))
            }
        })
        .collect()
}

/// The MCAP `ros2msg` schema of `pkg/msg/Name`: its definition, then every type it uses
/// (directly or through another) once, each after a line of 80 `=` and `MSG: pkg/Name`, in the
/// order they are first met. `None` when AOD has no definition of the type or of a type it
/// uses.
pub fn schema(ros_type: &str) -> Option<String> {
    let top = short(ros_type);
    let mut out = definition(&top)?.to_string();
    let mut done = vec![top.clone()];
    let mut queue = uses(top.split('/').next()?, definition(&top)?);
    while !queue.is_empty() {
        let next = queue.remove(0);
        if done.contains(&next) {
            continue;
        }
        let text = definition(&next)?;
        out.push_str(&format!("\n{SEPARATOR}\nMSG: {next}\n{text}"));
        let mut more = uses(next.split('/').next()?, text);
        more.append(&mut queue);
        queue = more;
        done.push(next);
    }
    Some(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn every_type_a_definition_uses_is_defined() {
        for (name, text) in DEFINITIONS {
            let pkg = name.split('/').next().unwrap();
            for used in uses(pkg, text) {
                assert!(
                    definition(&used).is_some(),
                    "{name} uses {used}: not defined"
                );
            }
        }
    }

    #[test]
    fn a_schema_names_each_dependency_once_after_the_separator() {
        let s = schema("visualization_msgs/msg/MarkerArray").unwrap();
        let msgs: Vec<&str> = s.lines().filter_map(|l| l.strip_prefix("MSG: ")).collect();
        for want in [
            "visualization_msgs/Marker",
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/Vector3",
            "std_msgs/ColorRGBA",
            "builtin_interfaces/Duration",
            "sensor_msgs/CompressedImage",
            "visualization_msgs/UVCoordinate",
            "visualization_msgs/MeshFile",
        ] {
            assert_eq!(
                msgs.iter().filter(|m| **m == want).count(),
                1,
                "{want}: {msgs:?}"
            );
        }
        assert_eq!(msgs.len(), 12, "{msgs:?}");
        assert_eq!(
            s.matches(&format!("\n{SEPARATOR}\nMSG: ")).count(),
            12,
            "every dependency after a line of 80 `=`"
        );
        assert!(s.starts_with("Marker[] markers\n\n"));
    }

    #[test]
    fn a_type_of_the_same_package_is_named_with_its_package() {
        assert_eq!(
            uses(
                "vision_msgs",
                definition("vision_msgs/Detection2D").unwrap()
            ),
            vec![
                "std_msgs/Header",
                "vision_msgs/ObjectHypothesisWithPose",
                "vision_msgs/BoundingBox2D"
            ]
        );
    }

    #[test]
    fn a_type_aod_does_not_write_has_no_schema() {
        assert_eq!(schema("sensor_msgs/msg/PointCloud2"), None);
    }

    #[test]
    fn constants_are_not_dependencies() {
        assert_eq!(
            uses(
                "diagnostic_msgs",
                definition("diagnostic_msgs/DiagnosticStatus").unwrap()
            ),
            vec!["diagnostic_msgs/KeyValue"]
        );
    }
}
