//! The small interface the PBM consumes: a velocity field on a mesh for given operating
//! inputs, written into a caller-owned buffer.

use crate::dataset::Mesh;
use crate::error::Result;

/// Operating inputs of a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Query {
    /// Blade speed before the last change (rpm).
    pub prev_rpm: f64,
    /// Blade speed now (rpm).
    pub rpm: f64,
    /// Time since the last change (s).
    pub t_since_change_s: f64,
}

/// What the field source says about a query besides the field.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FieldStatus {
    /// The time since change was past the longest fitted one; the settled field was used.
    pub settled_hold: bool,
    /// The rpm was outside the fitted range and extrapolation was allowed.
    pub extrapolated: bool,
    /// Largest Hotelling T² of the predicted scores over the components, relative to the
    /// 99th percentile of the training scores (> 1: outside the usual score space).
    pub t2_ratio: f64,
}

/// A source of cell-averaged velocity fields.
///
/// `velocity_into` writes `3 · n_cells` values (m/s), component-major:
/// `out[c · n_cells + cell]` for `c` = 0 (u_x), 1 (u_y), 2 (u_z). Cells the source knows
/// nothing about (masked: too few particles in the data) get 0. Implementations do not
/// allocate per call.
pub trait VelocityField {
    /// The mesh the field lives on.
    fn mesh(&self) -> &Mesh;
    /// Fitted rpm range `(min, max)`.
    fn rpm_range(&self) -> (f64, f64);
    /// Longest fitted time since change (s): past it the field is held constant.
    fn settling_horizon_s(&self) -> f64;
    /// Whether a cell carries material in the source data.
    fn is_active(&self, cell: usize) -> bool;
    /// Write the field for `q` into `out` (length `3 · n_cells`).
    fn velocity_into(&mut self, q: Query, out: &mut [f64]) -> Result<FieldStatus>;
}
