//! placeholder
pub mod render;
pub mod kinematic_arm;
pub mod ur_mock;
