//! The small interface the PBM consumes: a velocity field (and optionally the transport
//! fields) on a mesh for given operating inputs, written into caller-owned buffers.

use crate::error::{FieldError, Result};
use crate::mesh::Mesh;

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

    /// Whether the source predicts the transport fields `N` and `J` (the ROM's transport model).
    fn has_transport(&self) -> bool {
        false
    }

    /// Whether `cell` carries transport fields (it holds particles in the source data).
    fn carries_transport(&self, cell: usize) -> bool {
        let _ = cell;
        false
    }

    /// Time since a change (s) from which the transport fields stay exactly constant at
    /// the constant `rpm`, before or after [`settling_horizon_s`] (`None`: not known). A
    /// consumer may reuse the last transport evaluation past it.
    ///
    /// [`settling_horizon_s`]: VelocityField::settling_horizon_s
    fn transport_settled_s(&self, rpm: f64) -> Option<f64> {
        let _ = rpm;
        None
    }

    /// Feed rate (particles/s) under which the transport fields were measured (0: none).
    fn transport_feed_rate(&self) -> f64 {
        0.0
    }

    /// Write the counts `N` (`n_cells`) and the flux densities `J = N ū` (`3 · n_cells`,
    /// particles·m/s, component-major) for `q`. The default: no transport fields.
    fn transport_into(&mut self, q: Query, n: &mut [f64], j: &mut [f64]) -> Result<FieldStatus> {
        let _ = (q, n, j);
        Err(FieldError::NoTransport)
    }
}
