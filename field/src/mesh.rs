//! The regular box mesh the DEM is binned on, the ROM predicts on and the PBM's
//! compartments are cut from. Cell index `c = ix·ny·nz + iy·nz + iz`, x the blender axis.

use serde::{Deserialize, Serialize};

use crate::error::{FieldError, Result};

/// A regular box mesh cut from the blender geometry; x is the blender axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mesh {
    /// Geometry the mesh was cut from (`periodic-section`, `full-blender`, ...).
    pub geometry: String,
    /// Axial slices.
    pub nx: usize,
    /// Cells along y.
    pub ny: usize,
    /// Cells along z (vertical).
    pub nz: usize,
    /// Lower corner of the box (m).
    pub lo: [f64; 3],
    /// Upper corner of the box (m).
    pub hi: [f64; 3],
    /// Whether x is periodic (positions are wrapped modulo the length when binned).
    pub periodic_x: bool,
}

impl Mesh {
    /// Number of cells, `nx · ny · nz`.
    pub fn n_cells(&self) -> usize {
        self.nx * self.ny * self.nz
    }

    /// Flat cell index `ix·ny·nz + iy·nz + iz`.
    pub fn index(&self, ix: usize, iy: usize, iz: usize) -> usize {
        (ix * self.ny + iy) * self.nz + iz
    }

    /// `(ix, iy, iz)` of a flat cell index.
    pub fn coords(&self, c: usize) -> (usize, usize, usize) {
        (
            c / (self.ny * self.nz),
            (c / self.nz) % self.ny,
            c % self.nz,
        )
    }

    /// Cell edge lengths `(dx, dy, dz)` in m.
    pub fn spacing(&self) -> [f64; 3] {
        [
            (self.hi[0] - self.lo[0]) / self.nx as f64,
            (self.hi[1] - self.lo[1]) / self.ny as f64,
            (self.hi[2] - self.lo[2]) / self.nz as f64,
        ]
    }

    /// The cell holding point `p` (m), or `None` outside the box. Periodic x is wrapped.
    pub fn locate(&self, p: [f64; 3]) -> Option<usize> {
        let d = self.spacing();
        let mut idx = [0usize; 3];
        let n = [self.nx, self.ny, self.nz];
        for k in 0..3 {
            let mut q = p[k] - self.lo[k];
            if k == 0 && self.periodic_x {
                let len = self.hi[0] - self.lo[0];
                q = q.rem_euclid(len);
            }
            if !q.is_finite() || q < 0.0 {
                return None;
            }
            let i = (q / d[k]).floor() as usize;
            // A point exactly on the upper face belongs to the last cell.
            idx[k] = if i == n[k] && q <= d[k] * n[k] as f64 {
                n[k] - 1
            } else {
                i
            };
            if idx[k] >= n[k] {
                return None;
            }
        }
        Some(self.index(idx[0], idx[1], idx[2]))
    }

    /// Whether cells `p` and `q` share a face; with periodic x the first and last slices
    /// do. A cell is not its own neighbour.
    pub fn face_neighbours(&self, p: usize, q: usize) -> bool {
        let (a, b) = (self.coords(p), self.coords(q));
        let d = |x: usize, y: usize| x.abs_diff(y);
        let mut dx = d(a.0, b.0);
        if self.periodic_x && self.nx > 1 {
            dx = dx.min(self.nx - dx);
        }
        dx + d(a.1, b.1) + d(a.2, b.2) == 1
    }

    /// Check the dimensions (at least one cell each, at most 2^24 cells, so that
    /// [`Mesh::n_cells`] cannot overflow) and the box.
    pub fn check(&self) -> Result<()> {
        let bad = |msg: String| FieldError::InvalidParameter { name: "mesh", msg };
        if self.nx == 0 || self.ny == 0 || self.nz == 0 {
            return Err(bad("every dimension needs at least one cell".into()));
        }
        let n_cells = self
            .nx
            .checked_mul(self.ny)
            .and_then(|n| n.checked_mul(self.nz));
        if n_cells.is_none_or(|n| n > 1 << 24) {
            return Err(bad("more than 2^24 cells".into()));
        }
        for (k, (lo, hi)) in self.lo.iter().zip(&self.hi).enumerate() {
            if !(lo.is_finite() && hi.is_finite() && hi > lo) {
                return Err(bad(format!("lo/hi axis {k}: need finite lo < hi")));
            }
        }
        Ok(())
    }
}
