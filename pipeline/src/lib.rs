//! # aod-pipeline: the runtime of the AOD loop
//!
//! It knows no hardware: the CLI hands it a [`launch::Hardware`] (arm driver, camera,
//! detector) and each stage process a [`context::StageContext`] (run directory, faults).
//!
//! - [`msg`]: the `#[repr(C)]`, zero-copy message types, with schema version and timing.
//! - [`port`]: the port traits; [`ipc`] implements them on iceoryx2 shared memory,
//!   [`inproc`] on crossbeam channels, [`uds`] over Unix sockets (a copying comparison),
//!   [`memcpy`] over another transport with a copy into its samples (another one).
//! - [`config`]: the pipeline configuration; [`fault`]: the fault plan.
//! - [`stage`]: the one stage contract the five stages implement; [`host`]: the one loop
//!   that serves any stage over any transport; [`lockstep`]: the five on that loop in one
//!   thread (the study); [`launch`]: a stage built from the config and run by the host;
//!   [`resume`]: where a restarted stage's checkpoints are kept.
//! - [`stop`]: the one stop request every waiter of a process wakes on, and the signal
//!   thread that turns SIGTERM/SIGINT into it.
//! - [`supervisor`]: the stage processes started, watched, restarted and stopped;
//!   [`monitor`]: progress and latency as seen on the services; [`bench`]: `aod bench`.
//! - [`child`]: the one way a child process is started, waited for and stopped;
//!   [`listen`]: the one listener of the loop's services (supervisor, bench, observers).
//!
//! ```
//! use aod_pipeline::msg::StageId;
//! assert_eq!(StageId::from_name("plan"), Some(StageId::Plan));
//! ```

pub mod bench;
pub mod child;
pub mod config;
pub mod context;
pub mod fault;
pub mod host;
pub mod inproc;
pub mod ipc;
pub mod launch;
pub mod listen;
pub mod lockstep;
pub mod memcpy;
pub mod mission;
pub mod monitor;
pub mod msg;
pub mod notify;
pub mod port;
pub mod resume;
pub mod rt;
pub mod stage;
pub mod stop;
pub mod supervisor;
pub mod uds;
