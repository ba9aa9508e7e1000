//! Reading TOML configuration files with errors that name the file and the field. Every
//! loader of the project (scenarios, scenes, pipelines) reports through [`FileError`].
//!
//! ```
//! use aod_stages::config_file::{parse_toml, FileError};
//! #[derive(serde::Deserialize)]
//! #[serde(deny_unknown_fields)]
//! struct Demo { radius: f64 }
//! let e = parse_toml::<Demo>("radius = 1.0\nbogus = 2", "demo.toml").err().unwrap();
//! assert!(e.to_string().starts_with("demo.toml: ") && e.to_string().contains("bogus"));
//! let e = FileError::invalid("demo.toml", "radius", "must be positive");
//! assert_eq!(e.to_string(), "demo.toml: field `radius`: must be positive");
//! let e = aod_stages::config_file::FieldError::new("speed", "must be positive").within("arm.ur");
//! assert_eq!(e.in_file("cell.toml").to_string(), "cell.toml: field `arm.ur.speed`: must be positive");
//! ```

use serde::de::DeserializeOwned;
use std::path::Path;

/// Why a configuration file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The file.
        file: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML did not parse or did not match the schema (unknown field, wrong type, ...).
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// The parser's message, which names the field and the line.
        message: String,
    },
    /// A field parsed but its value is not acceptable.
    #[error("{file}: field `{field}`: {message}")]
    Invalid {
        /// The file.
        file: String,
        /// The offending field, as a TOML path.
        field: String,
        /// What is wrong with it.
        message: String,
    },
}

impl FileError {
    /// A value that parsed but is not acceptable.
    pub fn invalid(file: &str, field: &str, message: impl Into<String>) -> Self {
        FileError::Invalid {
            file: file.to_string(),
            field: field.to_string(),
            message: message.into(),
        }
    }
}

/// A field of a section whose value is not acceptable. Each config section checks itself
/// ([`Validate`]) and names its own field; the section above prefixes its name
/// ([`FieldError::within`]) and the loader adds the file ([`FieldError::in_file`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("field `{field}`: {message}")]
pub struct FieldError {
    /// The field, as a TOML path relative to the section that reported it.
    pub field: String,
    /// What is wrong with it.
    pub message: String,
}

impl FieldError {
    /// `field` is not acceptable because of `message`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        FieldError {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The same error seen from the enclosing section `section` (`ur` + `speed` →
    /// `ur.speed`).
    pub fn within(mut self, section: &str) -> Self {
        self.field = if self.field.is_empty() {
            section.to_string()
        } else {
            format!("{section}.{}", self.field)
        };
        self
    }

    /// The error as a [`FileError`] of `file`.
    pub fn in_file(self, file: &str) -> FileError {
        FileError::invalid(file, &self.field, self.message)
    }
}

/// A config section that checks its own values.
pub trait Validate {
    /// `Ok` when every field is acceptable; else the first bad field, named relative to the
    /// section.
    fn validate(&self) -> Result<(), FieldError>;
}

/// Reads a file to a string; the error names the file.
pub fn read_text(path: &Path) -> Result<String, FileError> {
    std::fs::read_to_string(path).map_err(|source| FileError::Io {
        file: path.display().to_string(),
        source,
    })
}

/// Parses TOML text into `T`; `file` names the source in errors.
pub fn parse_toml<T: DeserializeOwned>(text: &str, file: &str) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e| FileError::Parse {
        file: file.to_string(),
        message: e.to_string().trim_end().to_string(),
    })
}

/// Reads and parses a TOML file into `T` (validation is the caller's).
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<T, FileError> {
    parse_toml(&read_text(path)?, &path.display().to_string())
}
