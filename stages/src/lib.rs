//! # aod-stages: the stage logic and the DCEE mathematics
//!
//! Everything here is pure: no IPC, no threads, no process handling. Each stage is a plain
//! struct with a step function, driven either in-process (the study, unit tests) or by the
//! `aod-pipeline` runtime in its own process.
//!
//! ```
//! use aod_stages::domain::{Action, Hemisphere};
//! use aod_stages::reward::{Basis, RewardModel};
//! use nalgebra::Vector3;
//!
//! let grid = Hemisphere::new(3.0, Vector3::zeros()).unwrap();
//! let model = RewardModel::new(Basis::Reduced, vec![-0.0714, 0.0842, 0.0329, 0.0914, 0.2443, 0.0275]).unwrap();
//! let start = grid.cell_at_degrees(45.0, 198.0);
//! let next = start.apply(Action::Right);
//! let c = model.confidence(&grid.relative_position(next));
//! assert!(c.is_finite());
//! ```

pub mod config_file;
pub mod domain;
pub mod filter;
pub mod identify;
pub mod planner;
pub mod pose;
pub mod reward;
pub mod robot;
pub mod ros2;
pub mod scenario;
pub mod seed;
pub mod sensor;
pub mod sim;
pub mod stage;
pub mod stats;
pub mod ur;
pub mod yolo;
