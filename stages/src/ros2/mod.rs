//! ROS 2 on the wire, the pure part: CDR ([`cdr`]) and the standard messages AOD reads and
//! writes ([`msg`]). The `rosbag2` capture backend (`aod_drivers::rosbag2`) reads recordings
//! with them.
//!
//! ```
//! use aod_stages::ros2::msg::CompressedImage;
//! let c = CompressedImage { format: "jpeg".into(), ..Default::default() };
//! assert_eq!(CompressedImage::decode(&c.encode()).unwrap().format, "jpeg");
//! ```

pub mod cdr;
pub mod msg;
pub mod msgdef;
