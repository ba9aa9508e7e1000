//! placeholder
pub mod kinematic_arm;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod render;
pub mod replay;
pub mod ur_mock;
