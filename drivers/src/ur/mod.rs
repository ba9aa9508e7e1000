//! A Universal Robots (e-Series) client over the controller's own TCP protocols: the dashboard
//! server (29999, [`Dashboard`]), URScript on the secondary interface (30002) and RTDE
//! (30004). Plain `std::net`, no async runtime, no threads: [`UrDriver`] reads the RTDE stream
//! whenever the arm stage polls it. The wire codecs, the command gate and the typed
//! `[arm.ur]` table ([`aod_stages::ur::UrConfig`]) are pure and live in `aod_stages::ur`.

mod client;
mod dashboard;

pub use client::{ProbeReport, UrDriver};
pub use dashboard::Dashboard;
