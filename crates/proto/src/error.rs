//! The one error type of this crate.

use std::path::PathBuf;

/// A config that cannot be used: names the file (when there is one), the
/// dotted field path and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file at fault.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML did not parse, or a field is unknown or of the wrong type.
    #[error("{file}: {message}")]
    Parse {
        /// The file at fault (`<embedded>` or `<string>` when not from disk).
        file: PathBuf,
        /// toml's message, which names the key and the line.
        message: String,
    },
    /// A field parsed but its value is out of range or inconsistent.
    #[error("{file}: field `{field}`: {message}")]
    Invalid {
        /// The file at fault.
        file: PathBuf,
        /// Dotted path of the field, e.g. `task.curriculum.d_min`.
        field: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// A terrain genome string did not parse.
    #[error("terrain genome `{input}`: {message}")]
    Genome {
        /// The text given.
        input: String,
        /// What is wrong and what is allowed.
        message: String,
    },
}

/// A field-level validation failure, before the file name is known.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {message}")]
pub struct FieldError {
    /// Dotted path of the field.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl FieldError {
    /// Attaches the file name.
    pub fn in_file(self, file: impl Into<PathBuf>) -> ConfigError {
        ConfigError::Invalid {
            file: file.into(),
            field: self.field,
            message: self.message,
        }
    }
}

/// Checks `lo <= value <= hi` (and finiteness) for the field at `path`.
pub(crate) fn check_range<T>(path: &str, value: T, lo: T, hi: T) -> Result<(), FieldError>
where
    T: PartialOrd + Copy + std::fmt::Display,
{
    // NaN fails both comparisons, so it is refused here too.
    if value >= lo && value <= hi {
        Ok(())
    } else {
        Err(FieldError {
            field: path.to_string(),
            message: format!("{value} is outside the allowed range [{lo}, {hi}]"),
        })
    }
}

/// Reads a config file, naming it when it cannot be read.
pub(crate) fn read_config_text(path: &std::path::Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        file: path.to_path_buf(),
        source,
    })
}

/// Parses TOML text into `T`; toml's message names the key and the line.
pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    origin: &std::path::Path,
) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse {
        file: origin.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })
}

/// Makes a relative `path` relative to the folder of the config file `file`.
pub(crate) fn resolve_beside(file: &std::path::Path, path: &mut PathBuf) {
    if path.is_relative() {
        *path = file
            .parent()
            .unwrap_or(std::path::Path::new("."))
            .join(&*path);
    }
}
