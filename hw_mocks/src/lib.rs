//! placeholder
pub mod render;
pub mod replay;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod kinematic_arm;
pub mod ur_mock;
