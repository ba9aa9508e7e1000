//! The particle filter (placeholder, being written).
