//! An analytic test field: a [`VelocityField`] with a closed form, for tests, benches and
//! work-precision tables where no fitted ROM is at hand.
//!
//! With the effective speed `r(t) = rpm + (prev_rpm − rpm) e^{−t/τ}` (a first-order
//! transient after a change, `τ` = [`TestField::with_transient`], none by default):
//!
//! ```text
//! u_x = a · r,                         a: axial velocity per rpm (m/s/rpm)
//! u_y = −ω (z − z_c),  u_z = ω (y − y_c) − c · r,   ω = s · r (rad/s)
//! ```
//!
//! a plug flow along the axis, a solid-body swirl about it (`s`, rad/s per rpm) and an
//! optional downward drift (`c`, m/s per rpm). Cells outside an optional housing radius are
//! inactive. Single cells can be given their own velocity per rpm, `u = u_cell · r`
//! ([`TestField::with_cell_velocity`]), or be marked inactive
//! ([`TestField::with_inactive`]): enough to build "trap" compartments, whose own normal
//! velocity points into walls on every face, as cell-averaged DEM fields have them.
//!
//! ```
//! use pbm::test_field::TestField;
//! use field::{Query, VelocityField};
//! let mut f = TestField::line(3, 0.3).with_axial(1e-3);
//! let mut u = vec![0.0; 9];
//! f.velocity_into(Query { prev_rpm: 100.0, rpm: 100.0, t_since_change_s: 1.0 }, &mut u).unwrap();
//! assert!((u[0] - 0.1).abs() < 1e-15);
//! ```

use field::Mesh;
use field::{FieldStatus, Query, VelocityField};

/// The analytic test field (see the module docs).
#[derive(Debug, Clone)]
pub struct TestField {
    mesh: Mesh,
    axial_m_per_s_per_rpm: f64,
    swirl_rad_per_s_per_rpm: f64,
    drift_m_per_s_per_rpm: f64,
    transient_s: f64,
    rpm_range: (f64, f64),
    horizon_s: f64,
    active: Vec<bool>,
    cell_velocity: Vec<Option<[f64; 3]>>,
    /// Transport fields: counts per cell (per rpm-independent) and the feed they belong to.
    transport: Option<(Vec<f64>, f64)>,
    /// Number of `velocity_into` calls so far.
    pub evaluations: usize,
}

impl TestField {
    /// A field on `mesh`: axial 2·10⁻⁵ m/s per rpm, no swirl, rpm range 30–300, settling
    /// horizon 5 s, every cell active.
    pub fn on_mesh(mesh: Mesh) -> Self {
        let n = mesh.n_cells();
        Self {
            mesh,
            axial_m_per_s_per_rpm: 2e-5,
            swirl_rad_per_s_per_rpm: 0.0,
            drift_m_per_s_per_rpm: 0.0,
            transient_s: 0.0,
            rpm_range: (30.0, 300.0),
            horizon_s: 5.0,
            active: vec![true; n],
            cell_velocity: vec![None; n],
            transport: None,
            evaluations: 0,
        }
    }

    /// An `n × n × n` mesh on the box `[0, side_m]³`.
    pub fn cube(n: usize, side_m: f64) -> Self {
        Self::on_mesh(cube_mesh(n, side_m))
    }

    /// The full-blender test field: 6 × 6 × 6 cells in a 0.1 m box, housing radius 0.05 m,
    /// plug flow 2e-5 m/s per rpm, swirl 0.05 rad/s per rpm, downward drift 1e-5 m/s per
    /// rpm, a 1 s transient after each rpm change, rpm range 30–300, settling horizon 5 s.
    pub fn blender() -> Self {
        Self::cube(6, 0.1)
            .with_housing(0.05)
            .with_axial(2e-5)
            .with_swirl(0.05)
            .with_transverse(1e-5)
            .with_transient(1.0)
    }

    /// A one-dimensional mesh of `n` cells along x on `[0, length_m]` (tanks in series).
    pub fn line(n: usize, length_m: f64) -> Self {
        Self::on_mesh(Mesh {
            geometry: "test-field".into(),
            nx: n,
            ny: 1,
            nz: 1,
            lo: [0.0; 3],
            hi: [length_m, 1.0, 1.0],
            periodic_x: false,
        })
    }

    /// Axial velocity per rpm (m/s/rpm).
    pub fn with_axial(mut self, m_per_s_per_rpm: f64) -> Self {
        self.axial_m_per_s_per_rpm = m_per_s_per_rpm;
        self
    }

    /// Swirl rate per rpm (rad/s/rpm).
    pub fn with_swirl(mut self, rad_per_s_per_rpm: f64) -> Self {
        self.swirl_rad_per_s_per_rpm = rad_per_s_per_rpm;
        self
    }

    /// Downward drift per rpm (m/s/rpm).
    pub fn with_transverse(mut self, m_per_s_per_rpm: f64) -> Self {
        self.drift_m_per_s_per_rpm = m_per_s_per_rpm;
        self
    }

    /// First-order transient time constant after an rpm change (s).
    pub fn with_transient(mut self, tau_s: f64) -> Self {
        self.transient_s = tau_s;
        self
    }

    /// Fitted rpm range.
    pub fn with_rpm_range(mut self, min: f64, max: f64) -> Self {
        self.rpm_range = (min, max);
        self
    }

    /// Settling horizon (s).
    pub fn with_horizon(mut self, horizon_s: f64) -> Self {
        self.horizon_s = horizon_s;
        self
    }

    /// Give flat cell `cell` its own velocity per rpm `u_per_rpm` (m/s/rpm, x, y, z) in place
    /// of the analytic one: `u = u_per_rpm · r`. A cell index off the mesh is ignored.
    pub fn with_cell_velocity(mut self, cell: usize, u_per_rpm: [f64; 3]) -> Self {
        if let Some(slot) = self.cell_velocity.get_mut(cell) {
            *slot = Some(u_per_rpm);
        }
        self
    }

    /// Mark the flat cells `cells` inactive (walls). Indices off the mesh are ignored.
    pub fn with_inactive(mut self, cells: &[usize]) -> Self {
        for &c in cells {
            if let Some(a) = self.active.get_mut(c) {
                *a = false;
            }
        }
        self
    }

    /// Give the field transport fields: counts `n_per_cell` (particles, one per mesh cell,
    /// independent of rpm) and flux densities `J = N u` from the closed-form velocity,
    /// measured under a feed of `feed_rate_per_s`. Cells with a count > 0 that are active
    /// carry transport.
    pub fn with_transport(mut self, n_per_cell: Vec<f64>, feed_rate_per_s: f64) -> Self {
        self.transport = Some((n_per_cell, feed_rate_per_s));
        self
    }

    /// Mark cells whose centre lies outside the cylinder of `radius_m` about the x axis
    /// through the box centre inactive.
    pub fn with_housing(mut self, radius_m: f64) -> Self {
        let m = &self.mesh;
        let yc = 0.5 * (m.lo[1] + m.hi[1]);
        let zc = 0.5 * (m.lo[2] + m.hi[2]);
        for c in 0..m.n_cells() {
            let (ix, iy, iz) = m.coords(c);
            let x = crate::mesh::cell_centre(m, ix, iy, iz);
            self.active[c] = (x[1] - yc).powi(2) + (x[2] - zc).powi(2) <= radius_m * radius_m;
        }
        self
    }
}

impl VelocityField for TestField {
    fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    fn rpm_range(&self) -> (f64, f64) {
        self.rpm_range
    }

    fn settling_horizon_s(&self) -> f64 {
        self.horizon_s
    }

    fn is_active(&self, cell: usize) -> bool {
        self.active.get(cell).copied().unwrap_or(false)
    }

    fn has_transport(&self) -> bool {
        self.transport.is_some()
    }

    fn carries_transport(&self, cell: usize) -> bool {
        self.is_active(cell)
            && self
                .transport
                .as_ref()
                .is_some_and(|(n, _)| n.get(cell).is_some_and(|&v| v > 0.0))
    }

    fn transport_feed_rate(&self) -> f64 {
        self.transport.as_ref().map_or(0.0, |t| t.1)
    }

    fn transport_into(
        &mut self,
        q: Query,
        n: &mut [f64],
        j: &mut [f64],
    ) -> field::Result<FieldStatus> {
        let nc = self.mesh.n_cells();
        let Some((counts, _)) = self.transport.clone() else {
            return Err(field::FieldError::InvalidParameter {
                name: "transport",
                msg: "this test field has no transport fields".into(),
            });
        };
        if n.len() != nc || j.len() != 3 * nc || counts.len() != nc {
            return Err(field::FieldError::DimensionMismatch {
                what: "transport buffers",
                expected: 4 * nc,
                found: n.len() + j.len(),
            });
        }
        let st = self.velocity_into(q, j)?;
        for c in 0..nc {
            n[c] = counts[c];
            for a in 0..3 {
                j[a * nc + c] *= counts[c];
            }
        }
        Ok(st)
    }

    fn velocity_into(&mut self, q: Query, out: &mut [f64]) -> field::Result<FieldStatus> {
        let n = self.mesh.n_cells();
        if out.len() != 3 * n {
            return Err(field::FieldError::DimensionMismatch {
                what: "velocity buffer",
                expected: 3 * n,
                found: out.len(),
            });
        }
        self.evaluations += 1;
        let r = if self.transient_s > 0.0 {
            q.rpm + (q.prev_rpm - q.rpm) * (-q.t_since_change_s / self.transient_s).exp()
        } else {
            q.rpm
        };
        let m = &self.mesh;
        let yc = 0.5 * (m.lo[1] + m.hi[1]);
        let zc = 0.5 * (m.lo[2] + m.hi[2]);
        let w = self.swirl_rad_per_s_per_rpm * r;
        for c in 0..n {
            if !self.active[c] {
                out[c] = 0.0;
                out[n + c] = 0.0;
                out[2 * n + c] = 0.0;
                continue;
            }
            if let Some(u) = self.cell_velocity[c] {
                out[c] = u[0] * r;
                out[n + c] = u[1] * r;
                out[2 * n + c] = u[2] * r;
                continue;
            }
            let (ix, iy, iz) = m.coords(c);
            let x = crate::mesh::cell_centre(m, ix, iy, iz);
            out[c] = self.axial_m_per_s_per_rpm * r;
            out[n + c] = -w * (x[2] - zc);
            out[2 * n + c] = w * (x[1] - yc) - self.drift_m_per_s_per_rpm * r;
        }
        Ok(FieldStatus {
            settled_hold: q.t_since_change_s > self.horizon_s,
            extrapolated: q.rpm < self.rpm_range.0 || q.rpm > self.rpm_range.1,
            t2_ratio: 0.0,
        })
    }
}

/// A cube mesh of `n³` cells on `[0, side_m]³` (not periodic).
pub fn cube_mesh(n: usize, side_m: f64) -> Mesh {
    Mesh {
        geometry: "test-field".into(),
        nx: n,
        ny: n,
        nz: n,
        lo: [0.0; 3],
        hi: [side_m; 3],
        periodic_x: false,
    }
}

/// Uniform numbers in `[0, 1)` from a 64-bit linear congruential generator (Knuth's MMIX
/// constants, the top 53 bits) seeded with `seed`: the unit tests' reproducible random
/// fields.
#[cfg(test)]
pub(crate) fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    }
}
