//! # aod-hw-mocks: what stands in for AOD's hardware
//!
//! Only stand-ins, each speaking the interface of what it replaces:
//!
//! - [`render`]: an RGB-D scene renderer, a [`FrameSource`](aod_stages::stage::capture::FrameSource)
//!   that writes straight into the loaned frame (the RealSense's stand-in);
//! - [`ur_mock`]: a mock UR e-Series controller on real sockets (dashboard 29999, primary and
//!   secondary 30001/30002, RTDE 30004), `aod mock-ur`;
//! - [`kinematic_arm`]: an [`ArmDriver`](aod_stages::robot::ArmDriver) whose moves take a fixed
//!   time on an injected clock.
//!
//! ```
//! use aod_hw_mocks::kinematic_arm::{KinematicArm, ManualClock};
//! use aod_stages::pose::TcpPose;
//! use aod_stages::robot::ArmDriver;
//! let clock = ManualClock::default();
//! let mut arm = KinematicArm::new(TcpPose([0.5, 0.0, 0.4, 0.0, 0.0, 0.0]), std::time::Duration::from_millis(100), clock.clone());
//! assert!(arm.poll().unwrap().settled);
//! ```

pub mod kinematic_arm;
pub mod render;
pub mod ur_mock;
