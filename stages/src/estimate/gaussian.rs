//! The exact Gaussian engine (placeholder, being written).
