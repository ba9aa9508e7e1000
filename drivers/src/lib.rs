//! # aod-drivers: AOD's real hardware and runtimes
//!
//! Each module speaks to something outside the process and implements a trait that
//! `aod-stages` declares, so the stage logic never sees a socket or a dynamic library:
//!
//! - [`ur`]: the UR e-Series client over TCP (dashboard, URScript, RTDE), an
//!   [`ArmDriver`](aod_stages::robot::ArmDriver);
//! - [`onnx`] (feature `onnx`, default): YOLO on ONNX Runtime, a
//!   [`Detector`](aod_stages::stage::detect::Detector);
//! - [`realsense`]: the RealSense camera (the camera behind feature `realsense`), a
//!   [`FrameSource`](aod_stages::stage::capture::FrameSource);
//! - [`mcap`]: MCAP recordings (what `aod run --record` and `aod collect --record` write)
//!   and the `mcap` frame source;
//! - [`bag`]: RealSense recordings (ROS 1 `.bag` from librealsense's recorder), the `bag`
//!   frame source.
//!
//! Each backend owns its typed config table (`[arm.ur]` is [`aod_stages::ur::UrConfig`],
//! `[capture.realsense]` is [`realsense::RealSenseConfig`]).
//!
//! ```
//! let table: aod_drivers::realsense::RealSenseConfig = toml::from_str("fps = 15").unwrap();
//! assert!(table.validate().is_ok());
//! assert!(toml::from_str::<aod_drivers::realsense::RealSenseConfig>("fsp = 15").is_err());
//! ```

pub mod bag;
pub mod mcap;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod realsense;
pub mod ros2;
pub mod rosbag2;
pub mod ur;
