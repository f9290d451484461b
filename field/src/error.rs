//! Errors of the `field` crate: one enum, variants that say where.

/// Every failure the `field` crate reports, and the error a field source returns.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FieldError {
    /// A parameter outside its allowed range.
    #[error("invalid parameter {name}: {msg}")]
    InvalidParameter {
        /// The parameter.
        name: &'static str,
        /// Why it was refused.
        msg: String,
    },
    /// A value (time, rpm) that is non-finite or out of range.
    #[error("{what} = {value}: {msg}")]
    InvalidValue {
        /// Which input.
        what: &'static str,
        /// The value given.
        value: f64,
        /// What is allowed.
        msg: &'static str,
    },
    /// Schedule times that do not increase strictly.
    #[error("{what}: entry {index} at t = {t_s} s does not come after the previous one at t = {prev_t_s} s")]
    ScheduleOrder {
        /// Which schedule.
        what: &'static str,
        /// Index of the offending entry.
        index: usize,
        /// Its time (s).
        t_s: f64,
        /// Time of the entry before it (s).
        prev_t_s: f64,
    },
    /// A blade speed outside a field's fitted range, refused because extrapolation is off.
    #[error(
        "t = {t_s} s: rpm {rpm} is outside the field's fitted range [{min}, {max}] \
         (allow extrapolation to run it anyway)"
    )]
    RpmOutOfRange {
        /// Schedule time where the rpm is first outside the range (s).
        t_s: f64,
        /// The blade speed (rpm).
        rpm: f64,
        /// Lowest fitted rpm.
        min: f64,
        /// Highest fitted rpm.
        max: f64,
    },
    /// Sizes that do not agree.
    #[error("{what}: expected {expected}, got {found}")]
    DimensionMismatch {
        /// What was being checked.
        what: &'static str,
        /// Expected size.
        expected: usize,
        /// Size found.
        found: usize,
    },
    /// The source has no transport fields (`N`, `J`).
    #[error("this field source has no transport fields")]
    NoTransport,
    /// The source (a ROM, a file) failed; its own error is chained.
    #[error("field source: {0}")]
    Source(#[source] Box<dyn std::error::Error + Send + Sync>),
}

/// Result with [`FieldError`].
pub type Result<T> = std::result::Result<T, FieldError>;
