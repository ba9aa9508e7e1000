//! placeholder
pub mod kinematic_arm;
