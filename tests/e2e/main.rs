//! The end-to-end tests: `aod` and its stages as real processes over real shared memory, the
//! mocks over real sockets, and third-party software checking every boundary. One test binary
//! with a module per subject (ripgrep's pattern): the workspace is linked once, not once per
//! file. The modules share [`support`]: domains, configs, watchdogs, venvs.
//!
//! Run one subject with nextest's filter, e.g. `cargo nextest run --test e2e -E 'test(/^soak::/)'`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod support;

/// The RealSense bags the bag tests write through pyrealsense2 (shared by two modules).
#[path = "../fixtures/realsense/fixture.rs"]
mod realsense_fixture;

mod bag_fixture;
mod bag_run;
mod bench_observers;
mod bench_peers;
mod bench_pipeline;
mod collect_mcap;
mod config_files;
mod fault_input;
mod fault_restart;
mod fault_robot;
mod mission;
mod perception_detect;
mod perception_eval;
mod perception_identify;
mod perception_model;
mod perception_runtime;
mod perception_ultralytics;
mod record_mcap;
mod record_ros2;
mod remote_zenoh;
mod ros2_camera;
mod ros2_dds;
mod rosbag2_capture;
mod rt_load;
mod run_inproc;
mod run_mock;
mod run_preflight;
mod soak;
mod stop_signal;
mod study;
mod systemd_notify;
mod ur_arm_stage;
mod ur_cell_config;
mod ur_cli;
mod ur_deploy;
mod ur_third_party;
mod web_view;
