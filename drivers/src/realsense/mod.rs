//! The `realsense` capture backend: an Intel RealSense camera through realsense-rust
//! (librealsense2). Its typed `[capture.realsense]` table ([`RealSenseConfig`]) is always
//! compiled, so every build checks a cell config; the camera itself is behind the cargo
//! feature `realsense`. It has never run against a camera here: CI type-checks it without
//! librealsense (`cargo check -p aod-drivers --features realsense,realsense-rust/docs-only`).

#[cfg(feature = "realsense")]
mod camera;
#[cfg(feature = "realsense")]
pub use camera::RealSenseCamera;

use aod_stages::config_file::FieldError;
use serde::{Deserialize, Serialize};

/// Why the camera could not be opened or a frame not be read.
#[derive(Debug, thiserror::Error)]
pub enum RealSenseError {
    /// No RealSense device is attached (or none with the requested serial number).
    #[error("no RealSense camera attached{}", .0.as_ref().map(|s| format!(" with serial {s}")).unwrap_or_default())]
    NoDevice(Option<String>),
    /// librealsense refused a call.
    #[error("RealSense: {0}")]
    Device(String),
    /// The configuration is invalid.
    #[error("RealSense config: field `{field}`: {message}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

fn default_fps() -> usize {
    30
}
fn default_timeout() -> u64 {
    2000
}

/// `[capture.realsense]`: the RealSense backend's own table (the frame size is `[capture]`'s).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealSenseConfig {
    /// Frame rate of both streams.
    #[serde(default = "default_fps")]
    pub fps: usize,
    /// Serial number of the camera to use (any camera when absent).
    #[serde(default)]
    pub serial: Option<String>,
    /// How long to wait for a frame, milliseconds.
    #[serde(default = "default_timeout")]
    pub timeout_ms: u64,
}

impl RealSenseConfig {
    /// Checks the rate and the timeout; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        if !(1..=300).contains(&self.fps) {
            return Err(FieldError::new(
                "fps",
                format!("{} is outside 1..=300", self.fps),
            ));
        }
        if self.timeout_ms == 0 {
            return Err(FieldError::new("timeout_ms", "must be at least 1"));
        }
        Ok(())
    }
}

impl Default for RealSenseConfig {
    fn default() -> Self {
        RealSenseConfig {
            fps: default_fps(),
            serial: None,
            timeout_ms: default_timeout(),
        }
    }
}
