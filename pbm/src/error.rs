//! Errors of the `pbm` crate: one enum, variants that say where.

use field::FieldError;

/// Every failure the `pbm` crate reports. Library code never panics on user data.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PbmError {
    /// A blade speed outside the field's fitted range, refused because extrapolation is off.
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
    /// A rate (feed rate, tracer amount, fraction) that is negative, non-finite or out of range.
    #[error("{what} = {value}: {msg}")]
    InvalidRate {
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
    /// A parameter outside its allowed range.
    #[error("invalid parameter {name}: {msg}")]
    InvalidParameter {
        /// The parameter.
        name: &'static str,
        /// Why it was refused.
        msg: String,
    },
    /// The field source failed to evaluate.
    #[error("t = {t_s} s: field evaluation failed")]
    Field {
        /// Time of the step whose field was asked for (s).
        t_s: f64,
        /// The field's error.
        source: FieldError,
    },
    /// A schedule or mesh the `field` crate refused for a reason the variants above do not
    /// name.
    #[error(transparent)]
    Schedule(FieldError),
    /// The velocity field returned a non-finite value.
    #[error("t = {t_s} s: non-finite velocity in field cell {cell}")]
    NonFiniteVelocity {
        /// Time of the step (s).
        t_s: f64,
        /// Flat cell index on the field's mesh.
        cell: usize,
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
    /// The implicit system could not be factorised.
    #[error("t = {t_s} s: sparse LU of (I - hA) failed: {msg}")]
    Singular {
        /// Time of the step (s).
        t_s: f64,
        /// Detail from the factorisation.
        msg: String,
    },
    /// The explicit reference integrator gave up.
    #[error("t = {t_s} s: explicit integrator failed: {msg}")]
    ExplicitFailed {
        /// Time of the step that failed (s).
        t_s: f64,
        /// The integrator's message.
        msg: String,
    },
    /// An observer of the run failed (see [`crate::simulation::Observer`]).
    #[error("t = {t_s} s: observer failed")]
    Observer {
        /// Time of the state it was handed (s).
        t_s: f64,
        /// Its error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// No compartment can carry material: all are outside the housing or inactive.
    #[error("no active compartment: every cell is outside the housing or inactive in the field")]
    NoCompartments,
}

/// Result with [`PbmError`].
pub type Result<T> = std::result::Result<T, PbmError>;

/// `v` finite and `> 0`, else [`PbmError::InvalidParameter`] naming `name`.
pub(crate) fn positive(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(PbmError::InvalidParameter {
            name,
            msg: format!("{v}: must be finite and > 0"),
        })
    }
}

impl From<FieldError> for PbmError {
    /// The `field` crate's refusals under the names the PBM has always given them.
    fn from(e: FieldError) -> Self {
        match e {
            FieldError::RpmOutOfRange { t_s, rpm, min, max } => {
                PbmError::RpmOutOfRange { t_s, rpm, min, max }
            }
            FieldError::InvalidValue { what, value, msg } => {
                PbmError::InvalidRate { what, value, msg }
            }
            FieldError::ScheduleOrder {
                what,
                index,
                t_s,
                prev_t_s,
            } => PbmError::ScheduleOrder {
                what,
                index,
                t_s,
                prev_t_s,
            },
            FieldError::InvalidParameter { name, msg } => PbmError::InvalidParameter { name, msg },
            FieldError::DimensionMismatch {
                what,
                expected,
                found,
            } => PbmError::DimensionMismatch {
                what,
                expected,
                found,
            },
            e => PbmError::Schedule(e),
        }
    }
}
