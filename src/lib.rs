//! # aod: active object detection with DCEE
//!
//! The `aod` binary's commands live in [`cli`]; each is a `run(args)` that tests can drive.
//! The mathematics is in `aod-stages`, the runtime in `aod-pipeline`, the real hardware in
//! `aod-drivers`, the mocks in `aod-hw-mocks`; [`hardware`] wires the last two into the
//! pipeline.

pub mod belief;
pub mod bridge;
pub mod cli;
pub mod hardware;
pub mod preflight;
pub mod record;
pub mod replay;
pub mod ros2;
pub mod web;
