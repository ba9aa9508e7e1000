//! # aod-pipeline: the runtime of the AOD loop
//!
//! - [`msg`]: the `#[repr(C)]`, zero-copy message types, with schema version and timing.
//! - [`port`]: the port traits; [`ipc`] implements them on iceoryx2 shared memory,
//!   [`inproc`] on crossbeam channels.
//! - [`config`]: the pipeline configuration.

pub mod bench;
pub mod config;
pub mod fault;
pub mod host;
pub mod inproc;
pub mod ipc;
pub mod monitor;
pub mod msg;
pub mod port;
pub mod rt;
pub mod run;
pub mod stages;
pub mod supervise;
pub mod uds;
