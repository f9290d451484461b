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
//! compartments of the first axial slice (`ix = 0`), each fed the same share of the feed; the
//! outlet is the set of compartments of the last axial slice (`ix = nx − 1`), which
//! discharge through the box face `x = hi_x`. The x direction is never wrapped, even on a
//! periodic mesh: the PBM is an open-ended blender.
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

use rom::field::VelocityField;
use rom::Mesh;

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
}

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
            if fcell.is_some_and(|f| field.is_active(f)) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_field::TestField;
    use rom::field::Query;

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
        };
        let c = Compartments::new(&p, &f).unwrap();
        assert!(c.interpolated() && c.len() == 24 * 24 * 24);
        let mut fu = vec![0.0; 3 * 216];
        let q = Query {
            prev_rpm: 100.0,
            rpm: 100.0,
            t_since_change_s: 1.0,
        };
        rom::field::VelocityField::velocity_into(&mut f, q, &mut fu).unwrap();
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
        };
        let c = Compartments::new(&p, &f).unwrap();
        let mut fu = vec![0.0; 3 * 216];
        let q = Query {
            prev_rpm: 100.0,
            rpm: 100.0,
            t_since_change_s: 1.0,
        };
        rom::field::VelocityField::velocity_into(&mut f2, q, &mut fu).unwrap();
        let mut cu = vec![0.0; 3 * c.len()];
        c.velocity_from_field(&fu, &mut cu);
        for v in &cu[..c.len()] {
            assert!((v - 0.01).abs() < 1e-14, "{v}");
        }
    }
}
