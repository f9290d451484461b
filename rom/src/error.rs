//! Errors of the `rom` crate: one enum, variants that say where.

use std::path::PathBuf;

/// Every failure the `rom` crate reports. Library code never panics on user data.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RomError {
    /// An operating-system error while reading or writing a file.
    #[error("{path}: {err}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error (in the message, so not chained again).
        err: std::io::Error,
    },
    /// A file whose content is malformed or inconsistent.
    #[error("{path}: {field}: {msg}")]
    Format {
        /// The file.
        path: PathBuf,
        /// Field, line or record where the problem was found.
        field: String,
        /// What was expected.
        msg: String,
    },
    /// A file written by another format version.
    #[error(
        "{path}: format version {found}, but this derom reads version {expected}: {}",
        version_advice(.found, .expected)
    )]
    Version {
        /// The file.
        path: PathBuf,
        /// Version found in the file.
        found: u32,
        /// Version this build reads.
        expected: u32,
    },
    /// Matrix or vector shapes that do not agree.
    #[error("{what}: expected {expected}, got {found}")]
    DimensionMismatch {
        /// What was being checked.
        what: &'static str,
        /// Expected size.
        expected: usize,
        /// Size found.
        found: usize,
    },
    /// A non-finite value in numeric input.
    #[error("{what}: non-finite value at index {index}")]
    NonFinite {
        /// What held the value.
        what: &'static str,
        /// Flat index of the value.
        index: usize,
    },
    /// A parameter outside its allowed range.
    #[error("invalid parameter {name}: {msg}")]
    InvalidParameter {
        /// The parameter.
        name: &'static str,
        /// Why it was refused.
        msg: String,
    },
    /// Too few samples (or too few distinct ones) for the method.
    #[error("{what}: need at least {needed} samples, got {found}")]
    TooFewSamples {
        /// The method.
        what: &'static str,
        /// Samples needed.
        needed: usize,
        /// Samples given.
        found: usize,
    },
    /// A linear system that could not be solved to the stated tolerance.
    #[error("{what}: singular or ill-conditioned system ({msg})")]
    Singular {
        /// The system.
        what: &'static str,
        /// Detail (residual, pivot).
        msg: String,
    },
    /// A decomposition that did not converge.
    #[error("{what}: decomposition did not converge")]
    NoConvergence {
        /// The decomposition.
        what: &'static str,
    },
    /// A query outside what the model was fitted on, refused because extrapolation is off.
    #[error("input {name} = {value} is outside the fitted range [{min}, {max}]")]
    OutOfRange {
        /// The input.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Lowest fitted value.
        min: f64,
        /// Highest fitted value.
        max: f64,
    },
    /// A dataset that could not be read or was refused.
    #[error(transparent)]
    Dataset(#[from] dem::DemError),
    /// A mesh or schedule the `field` crate refused.
    #[error(transparent)]
    Field(#[from] field::FieldError),
}

/// Result with [`RomError`].
pub type Result<T> = std::result::Result<T, RomError>;

impl RomError {
    /// Shorthand for a [`RomError::Format`] error.
    pub fn format(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        msg: impl Into<String>,
    ) -> Self {
        RomError::Format {
            path: path.into(),
            field: field.into(),
            msg: msg.into(),
        }
    }

    /// Shorthand for a [`RomError::Io`] error.
    pub fn io(path: impl Into<PathBuf>, err: std::io::Error) -> Self {
        RomError::Io {
            path: path.into(),
            err,
        }
    }
}

/// What to do about a file of another format version.
fn version_advice(found: &u32, expected: &u32) -> &'static str {
    if found > expected {
        "it was written by a newer derom; read it with that version"
    } else {
        "it was written by an older derom; rewrite it (re-ingest a dataset, refit a model)"
    }
}

impl From<RomError> for field::FieldError {
    /// A ROM failure seen through the field interface: the ROM's error, chained.
    fn from(e: RomError) -> Self {
        field::FieldError::Source(Box::new(e))
    }
}
