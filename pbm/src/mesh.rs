//! Compartments: the cells of the PBM mesh that carry material, their faces, the inlet and
//! outlet sets, and the map from the field's mesh onto the PBM mesh.
//!
//! A cell of the PBM mesh is a compartment when
//! 1. its centre lies inside the cylindrical housing `(y − y_c)² + (z − z_c)² ≤ R²`, the axis
//!    along x through the centre `(y_c, z_c)` of the box's y–z cross-section (no cut when
//!    no radius is given), and
//! 2. the field cell holding that centre is active ([`VelocityField::is_active`]).
//!
//! Faces join compartments that share a cell face; a face to an inactive cell, to a cell
//! outside the housing or to the box boundary is a wall. The inlet is the set of
//! compartments of the first axial slice (`ix = 0`); the outlet is the set of compartments
//! of the last axial slice (`ix = nx − 1`), which discharge through the box face
//! `x = hi_x`. The x direction is never wrapped, even on a periodic mesh: the PBM is an
//! open-ended blender.
//!
//! # Feed inlets
//! How each material's feed is shared over the inlet compartments ([`FeedInlets`],
//! [`Compartments::feed_shares`]):
//! * [`FeedInlets::Mixed`] (default): every inlet compartment takes `1/n_inlet` of each
//!   material — a premixed feed, which makes the outlet composition uniform by construction
//!   under the same transport for both materials;
//! * [`FeedInlets::SideBySide`]: the two materials enter through separate inlets on either
//!   side of the plane `y = y_split` (the DEM full blender feeds material 1 at
//!   `y ∈ [−26, −6]` mm and material 2 at `y ∈ [6, 26]` mm, so `y_split = 0` on a mesh
//!   centred on the axis). With the weights
//!   `w₁,k = 1, ½, 0` and `w₂,k = 0, ½, 1` for inlet compartments whose centre has
//!   `y_k < y_split`, `|y_k − y_split| ≤ 10⁻⁹ m`, `y_k > y_split`, material `m` takes
//!   `s_m,k = w_m,k / Σ_j w_m,j`; a side with no compartment (`Σ_j w_m,j = 0`) falls back to
//!   the whole inlet slice, `s_m,k = 1/n_inlet`.
//!
//! A tracer always spans the whole inlet slice (`1/n_inlet` each). Every share row sums to
//! one, so the feed enters at exactly its given rate.
//!
//! # Compartment volume
//! [`Compartments::volumes_m3`]: the cell volume `Δx Δy Δz` times the fraction of the
//! cell's y–z rectangle inside the housing circle of `housing_radius_m` (1 without a
//! radius: the field's own active mask says nothing about partial cells). The fraction is
//! `(1/(Δy Δz)) ∫ |[z₀, z₁] ∩ [z_c − s(y), z_c + s(y)]| dy`, `s(y) = √(R² − (y − y_c)²)`,
//! by the midpoint rule on 512 sub-intervals of the part of `[y₀, y₁]` within `R` of the
//! axis: error below 10⁻⁴ of the cell (the integrand is Lipschitz except for the `√`
//! at `|y − y_c| = R`, where the rule converges as `h^{3/2}`).
//!
//! # Field onto a finer (or any other) PBM mesh
//! When the PBM mesh is not the field's mesh, each velocity component is interpolated
//! trilinearly between the field's cell centres:
//!
//! ```text
//! ξ_k = clamp((x_k − lo_k)/d_k − ½, 0, n_k − 1),  i_k = ⌊ξ_k⌋,  t_k = ξ_k − i_k,
//! u(x) = Σ_corners Π_k (t_k or 1 − t_k) · u_corner / Σ_corners Π_k (…)
//! ```
//!
//! where the sums run over the eight surrounding field cells that are active (inactive
//! field cells carry no velocity and are dropped; the weights of the others are
//! renormalised). Outside the outermost centres the value is held constant (clamped ξ).

use field::Mesh;
use field::VelocityField;
use serde::{Deserialize, Serialize};

use crate::error::{PbmError, Result};

const NONE: u32 = u32::MAX;

/// How a PBM mesh is cut from the blender.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CompartmentParams {
    /// The PBM mesh; `None`: the field's own mesh.
    pub mesh: Option<Mesh>,
    /// Radius of the cylindrical housing (m); `None`: no cut (every active cell).
    /// The full blender of the DEM data is 0.05 m (0.1 m diameter in a 0.1 m box).
    pub housing_radius_m: Option<f64>,
    /// Which cells of the field become compartments.
    pub cells: CellSet,
}

/// Which field cells become compartments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CellSet {
    /// The velocity field's active cells ([`VelocityField::is_active`]).
    #[default]
    Active,
    /// Every cell that carries transport fields ([`VelocityField::carries_transport`]): every
    /// cell holding particles in the source data. Needs the field's own mesh.
    Transport,
}

/// Where the two materials of the feed enter (see the module docs).
///
/// Serde: `"mixed"` or `{"side_by_side": {"y_split_m": 0.0}}`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedInlets {
    /// Both materials spread equally over the whole inlet slice (default).
    #[default]
    Mixed,
    /// Material 1 through the inlet compartments with centre `y < y_split_m`, material 2
    /// through those with `y > y_split_m`; a centre on the split (within 10⁻⁹ m) takes half a
    /// share of each.
    SideBySide {
        /// The y coordinate of the plane between the two inlets (m).
        y_split_m: f64,
    },
}

/// Distance from `y_split` within which an inlet centre counts as on the split (m).
pub const SPLIT_TOLERANCE_M: f64 = 1e-9;

/// A face between two compartments `p` (lower index along `axis`) and `q`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Face {
    /// Compartment on the low side.
    pub p: u32,
    /// Compartment on the high side.
    pub q: u32,
    /// Axis of the face normal: 0 = x, 1 = y, 2 = z.
    pub axis: u8,
    /// Distance between the two cell centres (m).
    pub dist_m: f64,
}

/// Trilinear weights from the field's cells onto each compartment.
#[derive(Debug, Clone)]
struct Interpolation {
    idx: Vec<[u32; 8]>,
    w: Vec<[f64; 8]>,
}

/// The compartments of a PBM mesh and how the field reaches them.
#[derive(Debug, Clone)]
pub struct Compartments {
    mesh: Mesh,
    cell_of: Vec<usize>,
    compact_of: Vec<u32>,
    faces: Vec<Face>,
    inlet: Vec<u32>,
    outlet: Vec<u32>,
    field_n_cells: usize,
    interp: Option<Interpolation>,
    housing_radius_m: Option<f64>,
}

fn same_mesh(a: &Mesh, b: &Mesh) -> bool {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * (1.0 + x.abs().max(y.abs()));
    a.nx == b.nx
        && a.ny == b.ny
        && a.nz == b.nz
        && (0..3).all(|k| close(a.lo[k], b.lo[k]) && close(a.hi[k], b.hi[k]))
}

fn check_mesh(m: &Mesh) -> Result<()> {
    if m.nx == 0 || m.ny == 0 || m.nz == 0 {
        return Err(PbmError::InvalidParameter {
            name: "mesh",
            msg: "every dimension needs at least one cell".into(),
        });
    }
    if m.n_cells() >= NONE as usize {
        return Err(PbmError::InvalidParameter {
            name: "mesh",
            msg: "too many cells".into(),
        });
    }
    for k in 0..3 {
        if !(m.lo[k].is_finite() && m.hi[k].is_finite() && m.hi[k] > m.lo[k]) {
            return Err(PbmError::InvalidParameter {
                name: "mesh.lo/hi",
                msg: format!("axis {k}: need finite lo < hi"),
            });
        }
    }
    Ok(())
}

/// Centre of cell `(ix, iy, iz)` (m).
pub fn cell_centre(m: &Mesh, ix: usize, iy: usize, iz: usize) -> [f64; 3] {
    let d = m.spacing();
    [
        m.lo[0] + (ix as f64 + 0.5) * d[0],
        m.lo[1] + (iy as f64 + 0.5) * d[1],
        m.lo[2] + (iz as f64 + 0.5) * d[2],
    ]
}

impl Compartments {
    /// Cut the compartments for `field` with `params`.
    ///
    /// Errors: an invalid mesh or radius, or no compartment at all.
    pub fn new(params: &CompartmentParams, field: &dyn VelocityField) -> Result<Self> {
        let fmesh = field.mesh();
        check_mesh(fmesh)?;
        let mesh = params.mesh.clone().unwrap_or_else(|| fmesh.clone());
        check_mesh(&mesh)?;
        if let Some(r) = params.housing_radius_m {
            if !(r.is_finite() && r > 0.0) {
                return Err(PbmError::InvalidParameter {
                    name: "housing_radius_m",
                    msg: format!("{r}: need a finite radius > 0"),
                });
            }
        }
        let identical = same_mesh(&mesh, fmesh);
        if params.cells == CellSet::Transport && !identical {
            return Err(PbmError::InvalidParameter {
                name: "mesh",
                msg: "the flux closure needs the field's own mesh (no interpolation of counts)"
                    .into(),
            });
        }
        let member = |f: usize| match params.cells {
            CellSet::Active => field.is_active(f),
            CellSet::Transport => field.carries_transport(f),
        };
        let yc = 0.5 * (mesh.lo[1] + mesh.hi[1]);
        let zc = 0.5 * (mesh.lo[2] + mesh.hi[2]);
        let n = mesh.n_cells();
        let mut compact_of = vec![NONE; n];
        let mut cell_of = Vec::new();
        for (c, slot) in compact_of.iter_mut().enumerate() {
            let (ix, iy, iz) = mesh.coords(c);
            let x = cell_centre(&mesh, ix, iy, iz);
            if let Some(r) = params.housing_radius_m {
                if (x[1] - yc).powi(2) + (x[2] - zc).powi(2) > r * r {
                    continue;
                }
            }
            let fcell = if identical { Some(c) } else { fmesh.locate(x) };
            if fcell.is_some_and(member) {
                *slot = cell_of.len() as u32;
                cell_of.push(c);
            }
        }
        if cell_of.is_empty() {
            return Err(PbmError::NoCompartments);
        }
        let d = mesh.spacing();
        let mut faces = Vec::new();
        let mut inlet = Vec::new();
        let mut outlet = Vec::new();
        for (i, &c) in cell_of.iter().enumerate() {
            let (ix, iy, iz) = mesh.coords(c);
            let nb = [
                (ix + 1 < mesh.nx).then(|| mesh.index(ix + 1, iy, iz)),
                (iy + 1 < mesh.ny).then(|| mesh.index(ix, iy + 1, iz)),
                (iz + 1 < mesh.nz).then(|| mesh.index(ix, iy, iz + 1)),
            ];
            for (axis, q) in nb.iter().enumerate() {
                if let Some(q) = q {
                    let cq = compact_of[*q];
                    if cq != NONE {
                        faces.push(Face {
                            p: i as u32,
                            q: cq,
                            axis: axis as u8,
                            dist_m: d[axis],
                        });
                    }
                }
            }
            if ix == 0 {
                inlet.push(i as u32);
            }
            if ix + 1 == mesh.nx {
                outlet.push(i as u32);
            }
        }
        let interp = if identical {
            None
        } else {
            Some(Self::interpolation(&mesh, &cell_of, field))
        };
        Ok(Self {
            mesh,
            cell_of,
            compact_of,
            faces,
            inlet,
            outlet,
            field_n_cells: fmesh.n_cells(),
            interp,
            housing_radius_m: params.housing_radius_m,
        })
    }

    fn interpolation(mesh: &Mesh, cell_of: &[usize], field: &dyn VelocityField) -> Interpolation {
        let fm = field.mesh();
        let fd = fm.spacing();
        let fnn = [fm.nx, fm.ny, fm.nz];
        let mut idx = Vec::with_capacity(cell_of.len());
        let mut w = Vec::with_capacity(cell_of.len());
        for &c in cell_of {
            let (ix, iy, iz) = mesh.coords(c);
            let x = cell_centre(mesh, ix, iy, iz);
            let mut i0 = [0usize; 3];
            let mut i1 = [0usize; 3];
            let mut t = [0.0f64; 3];
            for k in 0..3 {
                let xi = ((x[k] - fm.lo[k]) / fd[k] - 0.5).clamp(0.0, (fnn[k] - 1) as f64);
                let f = (xi.floor() as usize).min(fnn[k] - 1);
                i0[k] = f;
                i1[k] = (f + 1).min(fnn[k] - 1);
                t[k] = xi - f as f64;
            }
            let mut ci = [0u32; 8];
            let mut cw = [0.0f64; 8];
            let mut total = 0.0;
            for corner in 0..8 {
                let pick = |k: usize| (corner >> k) & 1 == 1;
                let (jx, wx) = if pick(0) {
                    (i1[0], t[0])
                } else {
                    (i0[0], 1.0 - t[0])
                };
                let (jy, wy) = if pick(1) {
                    (i1[1], t[1])
                } else {
                    (i0[1], 1.0 - t[1])
                };
                let (jz, wz) = if pick(2) {
                    (i1[2], t[2])
                } else {
                    (i0[2], 1.0 - t[2])
                };
                let f = fm.index(jx, jy, jz);
                ci[corner] = f as u32;
                if field.is_active(f) {
                    cw[corner] = wx * wy * wz;
                    total += cw[corner];
                }
            }
            if total > 0.0 {
                for v in &mut cw {
                    *v /= total;
                }
            } else {
                // Degenerate stencil: the field cell holding the centre (active by construction).
                let f = fm.locate(x).unwrap_or(0);
                ci = [f as u32; 8];
                cw = [0.0; 8];
                cw[0] = 1.0;
            }
            idx.push(ci);
            w.push(cw);
        }
        Interpolation { idx, w }
    }

    /// The PBM mesh.
    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    /// Number of compartments.
    pub fn len(&self) -> usize {
        self.cell_of.len()
    }

    /// Whether there is no compartment (never true for a constructed value).
    pub fn is_empty(&self) -> bool {
        self.cell_of.is_empty()
    }

    /// Flat PBM-mesh cell of compartment `i`.
    pub fn cell(&self, i: usize) -> usize {
        self.cell_of[i]
    }

    /// Compartment of flat PBM-mesh cell `c`, if it is one.
    pub fn compartment(&self, c: usize) -> Option<usize> {
        self.compact_of
            .get(c)
            .copied()
            .filter(|&i| i != NONE)
            .map(|i| i as usize)
    }

    /// Faces between compartments.
    pub fn faces(&self) -> &[Face] {
        &self.faces
    }

    /// Inlet compartments (first axial slice).
    pub fn inlet(&self) -> &[u32] {
        &self.inlet
    }

    /// Outlet compartments (last axial slice).
    pub fn outlet(&self) -> &[u32] {
        &self.outlet
    }

    /// Centre of compartment `i` (m).
    pub fn centre(&self, i: usize) -> [f64; 3] {
        let (ix, iy, iz) = self.mesh.coords(self.cell_of[i]);
        cell_centre(&self.mesh, ix, iy, iz)
    }

    /// Feed shares of the inlet compartments, species-major: `out[s · n_inlet + k]` is the
    /// share of species `s` entering inlet compartment [`Self::inlet`]`[k]`; species 0 and 1
    /// are the materials, any further species (the tracer) spans the whole inlet slice.
    /// Every species' shares are `≥ 0` and sum to one (see the module docs).
    ///
    /// Errors: a non-finite `y_split_m`.
    pub fn feed_shares(&self, inlets: &FeedInlets, n_species: usize) -> Result<Vec<f64>> {
        let m = self.inlet.len();
        let uniform = 1.0 / m as f64;
        let mut out = vec![uniform; n_species * m];
        if let FeedInlets::SideBySide { y_split_m } = *inlets {
            if !y_split_m.is_finite() {
                return Err(PbmError::InvalidParameter {
                    name: "feed_inlets.y_split_m",
                    msg: format!("{y_split_m}: must be finite"),
                });
            }
            for s in 0..n_species.min(2) {
                let w: Vec<f64> = self
                    .inlet
                    .iter()
                    .map(|&i| {
                        let y = self.centre(i as usize)[1];
                        let below = if (y - y_split_m).abs() <= SPLIT_TOLERANCE_M {
                            0.5
                        } else if y < y_split_m {
                            1.0
                        } else {
                            0.0
                        };
                        if s == 0 {
                            below
                        } else {
                            1.0 - below
                        }
                    })
                    .collect();
                let total: f64 = w.iter().sum();
                if total > 0.0 {
                    for (o, wk) in out[s * m..(s + 1) * m].iter_mut().zip(&w) {
                        *o = wk / total;
                    }
                }
            }
        }
        Ok(out)
    }

    /// Volume of every compartment (m³): cell volume times the inside-housing fraction
    /// (see the module docs).
    pub fn volumes_m3(&self) -> Vec<f64> {
        let m = &self.mesh;
        let d = m.spacing();
        let cell = d[0] * d[1] * d[2];
        let Some(r) = self.housing_radius_m else {
            return vec![cell; self.len()];
        };
        let yc = 0.5 * (m.lo[1] + m.hi[1]);
        let zc = 0.5 * (m.lo[2] + m.hi[2]);
        // The fraction depends on (iy, iz) only: compute it once per column of the slice.
        let mut frac = vec![f64::NAN; m.ny * m.nz];
        self.cell_of
            .iter()
            .map(|&c| {
                let (_, iy, iz) = m.coords(c);
                let f = &mut frac[iy * m.nz + iz];
                if f.is_nan() {
                    let y0 = m.lo[1] + iy as f64 * d[1];
                    let z0 = m.lo[2] + iz as f64 * d[2];
                    *f = housing_fraction([y0, y0 + d[1]], [z0, z0 + d[2]], [yc, zc], r);
                }
                cell * *f
            })
            .collect()
    }

    /// Whether the field is read through trilinear interpolation.
    pub fn interpolated(&self) -> bool {
        self.interp.is_some()
    }

    /// Number of cells of the field's mesh (length of one component of its buffer).
    pub fn field_n_cells(&self) -> usize {
        self.field_n_cells
    }

    /// Map a field buffer (`3 · field cells`, component-major) onto the compartments:
    /// `out[c · len + i]` is component `c` at compartment `i`.
    pub fn velocity_from_field(&self, field_u: &[f64], out: &mut [f64]) {
        let nf = self.field_n_cells;
        let n = self.len();
        for c in 0..3 {
            let src = &field_u[c * nf..(c + 1) * nf];
            let dst = &mut out[c * n..(c + 1) * n];
            match &self.interp {
                None => {
                    for (d, &cell) in dst.iter_mut().zip(&self.cell_of) {
                        *d = src[cell];
                    }
                }
                Some(ip) => {
                    for (i, d) in dst.iter_mut().enumerate() {
                        let mut s = 0.0;
                        for k in 0..8 {
                            s += ip.w[i][k] * src[ip.idx[i][k] as usize];
                        }
                        *d = s;
                    }
                }
            }
        }
    }
}

/// Fraction of the rectangle `y ∈ [y0, y1] × z ∈ [z0, z1]` inside the circle of radius `r`
/// about `c` (see the module docs: midpoint rule, error below 10⁻⁴).
fn housing_fraction(y: [f64; 2], z: [f64; 2], c: [f64; 2], r: f64) -> f64 {
    const M: usize = 512;
    let a = y[0].max(c[0] - r);
    let b = y[1].min(c[0] + r);
    if b <= a {
        return 0.0;
    }
    let h = (b - a) / M as f64;
    let mut area = 0.0;
    for j in 0..M {
        let yy = a + (j as f64 + 0.5) * h;
        let s = (r * r - (yy - c[0]).powi(2)).max(0.0).sqrt();
        area += ((z[1]).min(c[1] + s) - (z[0]).max(c[1] - s)).max(0.0);
    }
    (area * h / ((y[1] - y[0]) * (z[1] - z[0]))).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_field::TestField;
    use field::Query;

    fn fine(n: usize) -> Mesh {
        crate::test_field::cube_mesh(n, 0.1)
    }

    #[test]
    fn the_field_mesh_is_used_as_is() {
        let f = TestField::cube(6, 0.1).with_housing(0.05);
        let c = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        assert!(!c.interpolated());
        // 32 of 36 cells per slice lie inside the 0.05 m housing (the corners do not).
        assert_eq!(c.len(), 6 * 32);
        assert_eq!(c.inlet().len(), 32);
        assert_eq!(c.outlet().len(), 32);
        for (i, &cell) in c.cell_of.iter().enumerate() {
            assert_eq!(c.compartment(cell), Some(i));
        }
    }

    #[test]
    fn trilinear_interpolation_reproduces_a_linear_field_inside() {
        // The swirl of the test field is linear in y and z; trilinear interpolation is exact
        // for it between the outermost field centres.
        let mut f = TestField::cube(6, 0.1).with_swirl(0.1).with_axial(1e-4);
        let p = CompartmentParams {
            mesh: Some(fine(24)),
            housing_radius_m: None,
            ..Default::default()
        };
        let c = Compartments::new(&p, &f).unwrap();
        assert!(c.interpolated() && c.len() == 24 * 24 * 24);
        let mut fu = vec![0.0; 3 * 216];
        let q = Query {
            prev_rpm: 100.0,
            rpm: 100.0,
            t_since_change_s: 1.0,
        };
        field::VelocityField::velocity_into(&mut f, q, &mut fu).unwrap();
        let mut cu = vec![0.0; 3 * c.len()];
        c.velocity_from_field(&fu, &mut cu);
        let n = c.len();
        let d = 0.1 / 6.0;
        for i in 0..n {
            let (ix, iy, iz) = c.mesh().coords(c.cell(i));
            let x = cell_centre(c.mesh(), ix, iy, iz);
            let inside = (1..3).all(|k| x[k] >= 0.5 * d && x[k] <= 0.1 - 0.5 * d);
            if inside {
                let (uy, uz) = (-10.0 * (x[2] - 0.05), 10.0 * (x[1] - 0.05));
                assert!((cu[n + i] - uy).abs() < 1e-12, "{} vs {uy}", cu[n + i]);
                assert!((cu[2 * n + i] - uz).abs() < 1e-12);
            }
            assert!((cu[i] - 0.01).abs() < 1e-14);
        }
    }

    #[test]
    fn inactive_field_cells_carry_nothing_into_the_interpolation() {
        // The housing marks the field's corner cells inactive; a fine compartment next to
        // them still sees the plug flow, not a value dragged towards zero.
        let f = TestField::cube(6, 0.1).with_housing(0.05).with_axial(1e-4);
        let mut f2 = f.clone();
        let p = CompartmentParams {
            mesh: Some(fine(12)),
            housing_radius_m: Some(0.05),
            ..Default::default()
        };
        let c = Compartments::new(&p, &f).unwrap();
        let mut fu = vec![0.0; 3 * 216];
        let q = Query {
            prev_rpm: 100.0,
            rpm: 100.0,
            t_since_change_s: 1.0,
        };
        field::VelocityField::velocity_into(&mut f2, q, &mut fu).unwrap();
        let mut cu = vec![0.0; 3 * c.len()];
        c.velocity_from_field(&fu, &mut cu);
        for v in &cu[..c.len()] {
            assert!((v - 0.01).abs() < 1e-14, "{v}");
        }
    }

    /// Inlet compartments of `c` split by the y of their centre into (below, on, above).
    fn sides(c: &Compartments, y_split: f64) -> [Vec<usize>; 3] {
        let mut out = [Vec::new(), Vec::new(), Vec::new()];
        for (k, &i) in c.inlet().iter().enumerate() {
            let y = c.centre(i as usize)[1];
            let side = if (y - y_split).abs() <= SPLIT_TOLERANCE_M {
                1
            } else if y < y_split {
                0
            } else {
                2
            };
            out[side].push(k);
        }
        out
    }

    #[test]
    fn side_by_side_shares_are_exact_and_sum_to_one() {
        // 6^3 cube in the 0.05 m housing: 32 inlet compartments, 16 on each side of y = 0.05
        // (no centre on the split: centres at (j + 1/2)/60 m).
        let f = TestField::cube(6, 0.1).with_housing(0.05);
        let p = CompartmentParams {
            mesh: None,
            housing_radius_m: Some(0.05),
            ..Default::default()
        };
        let c = Compartments::new(&p, &f).unwrap();
        let m = c.inlet().len();
        let sh = c
            .feed_shares(&FeedInlets::SideBySide { y_split_m: 0.05 }, 3)
            .unwrap();
        let [lo, on, hi] = sides(&c, 0.05);
        assert_eq!((lo.len(), on.len(), hi.len()), (16, 0, 16));
        for k in 0..m {
            let (a, b, t) = (sh[k], sh[m + k], sh[2 * m + k]);
            let (ea, eb) = if lo.contains(&k) {
                (1.0 / 16.0, 0.0)
            } else {
                (0.0, 1.0 / 16.0)
            };
            assert!(
                (a - ea).abs() < 1e-15 && (b - eb).abs() < 1e-15,
                "{k}: {a} {b}"
            );
            assert!((t - 1.0 / 32.0).abs() < 1e-15, "tracer {t}");
        }
        for s in 0..3 {
            let sum: f64 = sh[s * m..(s + 1) * m].iter().sum();
            assert!((sum - 1.0).abs() < 1e-14, "species {s}: {sum}");
        }
        // Mixed: 1/32 for everyone.
        let mixed = c.feed_shares(&FeedInlets::Mixed, 2).unwrap();
        assert!(mixed.iter().all(|v| (v - 1.0 / 32.0).abs() < 1e-15));
    }

    #[test]
    fn a_centre_on_the_split_takes_half_and_an_empty_side_falls_back() {
        // 5^3 cube, no housing: 25 inlet compartments in 5 rows of y; the middle row's centre
        // is y = 0.05, on the split. Material 1: 10 full weights and 5 halves, total 12.5.
        let f = TestField::cube(5, 0.1);
        let c = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let m = c.inlet().len();
        assert_eq!(m, 25);
        let sh = c
            .feed_shares(&FeedInlets::SideBySide { y_split_m: 0.05 }, 2)
            .unwrap();
        let [lo, on, hi] = sides(&c, 0.05);
        assert_eq!((lo.len(), on.len(), hi.len()), (10, 5, 10));
        for k in 0..m {
            let (e1, e2) = if lo.contains(&k) {
                (1.0 / 12.5, 0.0)
            } else if on.contains(&k) {
                (0.5 / 12.5, 0.5 / 12.5)
            } else {
                (0.0, 1.0 / 12.5)
            };
            assert!((sh[k] - e1).abs() < 1e-15 && (sh[m + k] - e2).abs() < 1e-15);
        }
        // A split below the box: no compartment on side 1, which falls back to the whole
        // slice; side 2 is the whole slice anyway.
        let sh = c
            .feed_shares(&FeedInlets::SideBySide { y_split_m: -1.0 }, 2)
            .unwrap();
        assert!(sh.iter().all(|v| (v - 1.0 / 25.0).abs() < 1e-15));
        let e = c.feed_shares(
            &FeedInlets::SideBySide {
                y_split_m: f64::NAN,
            },
            2,
        );
        assert!(matches!(e, Err(PbmError::InvalidParameter { .. })));
    }

    #[test]
    fn feed_inlets_deserialise_in_snake_case() {
        let a: FeedInlets = serde_json::from_str(r#""mixed""#).unwrap();
        assert_eq!(a, FeedInlets::Mixed);
        let b: FeedInlets =
            serde_json::from_str(r#"{"side_by_side": {"y_split_m": 0.0}}"#).unwrap();
        assert_eq!(b, FeedInlets::SideBySide { y_split_m: 0.0 });
    }

    #[test]
    fn housing_fraction_matches_circle_areas() {
        let c = [0.0, 0.0];
        // A quarter of the unit circle inside the unit square: π/4.
        let q = housing_fraction([0.0, 1.0], [0.0, 1.0], c, 1.0);
        assert!((q - std::f64::consts::FRAC_PI_4).abs() < 1e-4, "{q}");
        // The whole circle in a 2 x 2 square: π/4 again.
        let w = housing_fraction([-1.0, 1.0], [-1.0, 1.0], c, 1.0);
        assert!((w - std::f64::consts::FRAC_PI_4).abs() < 1e-4, "{w}");
        assert!((housing_fraction([0.1, 0.2], [0.1, 0.2], c, 1.0) - 1.0).abs() < 1e-15);
        assert!(housing_fraction([1.1, 1.2], [0.0, 0.1], c, 1.0).abs() < 1e-15);
        // Cut by the chord y = 0.5 exactly in z ∈ [−1, 1]: the cap beyond it,
        // (π/3 − √3/4) of the unit circle's area π, over a 0.5 x 2 rectangle.
        let cap = std::f64::consts::PI / 3.0 - 3f64.sqrt() / 4.0;
        let f = housing_fraction([0.5, 1.0], [-1.0, 1.0], c, 1.0);
        assert!((f - cap / 1.0).abs() < 1e-4, "{f} vs {cap}");
    }

    #[test]
    fn volumes_add_up_to_the_housing_cross_section() {
        // Without a cut the cells are whole; with the 0.05 m housing on a 24^3 mesh the
        // compartments (centre inside) cover the disc up to the partial cells whose centre
        // lies outside: Σ V = π R² L within one layer of boundary cells.
        let f = TestField::cube(24, 0.1);
        let c = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let d = 0.1 / 24.0;
        assert!(c.volumes_m3().iter().all(|v| (v - d * d * d).abs() < 1e-20));
        let p = CompartmentParams {
            mesh: None,
            housing_radius_m: Some(0.05),
            ..Default::default()
        };
        let c = Compartments::new(&p, &f).unwrap();
        let v: f64 = c.volumes_m3().iter().sum();
        let disc = std::f64::consts::PI * 0.05 * 0.05 * 0.1;
        let boundary_layer = 2.0 * std::f64::consts::PI * 0.05 * d * 0.1;
        assert!(
            v <= disc && disc - v < 0.5 * boundary_layer,
            "{v} vs {disc}"
        );
        assert!(c
            .volumes_m3()
            .iter()
            .all(|&x| x > 0.0 && x <= d * d * d * (1.0 + 1e-12)));
    }
}
