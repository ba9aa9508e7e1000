//! # aod: active object detection with DCEE
//!
//! The `aod` binary's commands live in [`cli`]; each is a `run(args)` that tests can drive.
//! The mathematics is in `aod-stages`, the runtime in `aod-pipeline`, the mocks in
//! `aod-hw-mocks`.

pub mod cli;
