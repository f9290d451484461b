//! Binning of a dump frame onto a [`Mesh`]: per cell, the particle count of each material
//! and the mean and population variance of the velocity.
//!
//! Atom type 1 is material 1 and type 2 material 2. Particles of other types, and particles
//! outside the mesh box (periodic x is wrapped modulo the box length first), are not binned
//! but counted in [`BinCounts`], so nothing is lost without a trace. Means and variances are
//! computed in two passes in f64 (mean first, then the mean squared deviation) and stored as
//! f32; an empty cell has zero mean and variance.
// Readers of outside data: no panic may be reachable from a file's content.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

use rayon::prelude::*;

use field::Mesh;

use crate::dataset::CellStats;
use crate::dump::Particle;
use crate::error::{DemError, Result};

/// Geometry name of the periodic section.
pub const PERIODIC_SECTION: &str = "periodic-section";
/// Geometry name of the full blender.
pub const FULL_BLENDER: &str = "full-blender";

/// Frames with at least this many particles are binned in parallel.
const PAR_MIN_PARTICLES: usize = 50_000;

/// The periodic-section mesh: `n = [nx, ny, nz]` cells (default 4 x 8 x 8) over
/// x in [0, 0.04] m (periodic), y and z in [-0.04, 0.04] m.
pub fn periodic_section_mesh(n: [usize; 3]) -> Mesh {
    Mesh {
        geometry: PERIODIC_SECTION.into(),
        nx: n[0],
        ny: n[1],
        nz: n[2],
        lo: [0.0, -0.04, -0.04],
        hi: [0.04, 0.04, 0.04],
        periodic_x: true,
    }
}

/// The full-blender mesh: `n = [nx, ny, nz]` cells (default 6 x 6 x 6) over x in
/// [0, 0.33] m (the blender length) and the 0.1 m square around the drum, y and z in
/// [-0.05, 0.05] m.
pub fn full_blender_mesh(n: [usize; 3]) -> Mesh {
    Mesh {
        geometry: FULL_BLENDER.into(),
        nx: n[0],
        ny: n[1],
        nz: n[2],
        lo: [0.0, -0.05, -0.05],
        hi: [0.33, 0.05, 0.05],
        periodic_x: false,
    }
}

/// Default cell counts of a geometry: 4 x 8 x 8 (periodic section), 6 x 6 x 6 (full blender).
pub fn default_dims(geometry: &str) -> Option<[usize; 3]> {
    match geometry {
        PERIODIC_SECTION => Some([4, 8, 8]),
        FULL_BLENDER => Some([6, 6, 6]),
        _ => None,
    }
}

/// The preset mesh of `geometry` (`periodic-section` or `full-blender`) with `dims` cells or
/// the geometry's defaults.
pub fn preset_mesh(geometry: &str, dims: Option<[usize; 3]>) -> Result<Mesh> {
    let d = dims
        .or_else(|| default_dims(geometry))
        .ok_or_else(|| DemError::InvalidParameter {
            name: "geometry",
            msg: format!("{geometry:?}: expected \"{PERIODIC_SECTION}\" or \"{FULL_BLENDER}\""),
        })?;
    if d.iter().any(|&k| k == 0 || k > 1024) {
        return Err(DemError::InvalidParameter {
            name: "mesh",
            msg: format!(
                "{}x{}x{}: each dimension must be 1..=1024",
                d[0], d[1], d[2]
            ),
        });
    }
    match geometry {
        PERIODIC_SECTION => Ok(periodic_section_mesh(d)),
        FULL_BLENDER => Ok(full_blender_mesh(d)),
        _ => Err(DemError::InvalidParameter {
            name: "geometry",
            msg: format!("{geometry:?}: expected \"{PERIODIC_SECTION}\" or \"{FULL_BLENDER}\""),
        }),
    }
}

/// Parse `NXxNYxNZ` (like `6x6x6`).
pub fn parse_dims(s: &str) -> Result<[usize; 3]> {
    let parts: Vec<&str> = s.split(['x', 'X']).collect();
    let bad = || DemError::InvalidParameter {
        name: "mesh",
        msg: format!("{s:?}: expected NXxNYxNZ, like 6x6x6"),
    };
    let &[nx, ny, nz] = parts.as_slice() else {
        return Err(bad());
    };
    let dim = |p: &str| p.trim().parse::<usize>().map_err(|_| bad());
    Ok([dim(nx)?, dim(ny)?, dim(nz)?])
}

/// What happened to the particles of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BinCounts {
    /// Particles binned into a cell.
    pub binned: u64,
    /// Particles of type 1 or 2 outside the mesh box.
    pub outside: u64,
    /// Particles of a type other than 1 and 2 (not binned).
    pub other_type: u64,
}

impl BinCounts {
    /// Sum of two counts.
    pub fn add(&mut self, o: &BinCounts) {
        self.binned += o.binned;
        self.outside += o.outside;
        self.other_type += o.other_type;
    }
}

/// A binned frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Binned {
    /// One entry per mesh cell, flat index `ix·ny·nz + iy·nz + iz`.
    pub cells: Vec<CellStats>,
    /// Particle accounting.
    pub counts: BinCounts,
}

/// Cell of a particle, or `None` when it is not binned; `Err(())` marks another type.
fn cell_of(mesh: &Mesh, p: &Particle) -> std::result::Result<Option<usize>, ()> {
    if p.atom_type != 1 && p.atom_type != 2 {
        return Err(());
    }
    Ok(mesh.locate(p.pos))
}

/// Per-cell sums: n1, n2, Σu (3), then in the second pass Σ(u − mean)² (3).
#[derive(Clone)]
struct Acc {
    n: Vec<[u32; 2]>,
    s: Vec<[f64; 3]>,
}

impl Acc {
    fn new(n_cells: usize) -> Acc {
        Acc {
            n: vec![[0; 2]; n_cells],
            s: vec![[0.0; 3]; n_cells],
        }
    }
    fn merge(mut self, o: Acc) -> Acc {
        for (a, b) in self.n.iter_mut().zip(&o.n) {
            a[0] += b[0];
            a[1] += b[1];
        }
        for (a, b) in self.s.iter_mut().zip(&o.s) {
            add3(a, b);
        }
        self
    }
}

/// `a += b` componentwise.
fn add3(a: &mut [f64; 3], b: &[f64; 3]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
}

/// Bin `particles` onto `mesh`. Particles of type 1 and 2 inside the box go to their cell;
/// the others are counted in [`Binned::counts`]. Large frames are binned in parallel; the
/// result does not depend on the thread count beyond f64 rounding of the sums.
pub fn bin_frame(mesh: &Mesh, particles: &[Particle]) -> Binned {
    let nc = mesh.n_cells();
    let idx: Vec<std::result::Result<Option<usize>, ()>> = if particles.len() >= PAR_MIN_PARTICLES {
        particles.par_iter().map(|p| cell_of(mesh, p)).collect()
    } else {
        particles.iter().map(|p| cell_of(mesh, p)).collect()
    };
    let mut counts = BinCounts::default();
    for c in &idx {
        match c {
            Ok(Some(_)) => counts.binned += 1,
            Ok(None) => counts.outside += 1,
            Err(()) => counts.other_type += 1,
        }
    }
    // Pass 1: counts and velocity sums.
    let pass1 = |acc: &mut Acc, p: &Particle, c: &std::result::Result<Option<usize>, ()>| {
        // `cell_of` places only types 1 and 2, always in a cell of the mesh.
        if let Ok(Some(c)) = *c {
            if let (Some(n), Some(s)) = (acc.n.get_mut(c), acc.s.get_mut(c)) {
                match p.atom_type {
                    1 => n[0] += 1,
                    2 => n[1] += 1,
                    _ => {}
                }
                add3(s, &p.vel);
            }
        }
    };
    let sums = if particles.len() >= PAR_MIN_PARTICLES {
        particles
            .par_iter()
            .zip(idx.par_iter())
            .fold(
                || Acc::new(nc),
                |mut a, (p, c)| {
                    pass1(&mut a, p, c);
                    a
                },
            )
            .reduce(|| Acc::new(nc), Acc::merge)
    } else {
        let mut a = Acc::new(nc);
        for (p, c) in particles.iter().zip(&idx) {
            pass1(&mut a, p, c);
        }
        a
    };
    let mean: Vec<[f64; 3]> = sums
        .n
        .iter()
        .zip(&sums.s)
        .map(|(n, s)| {
            let t = f64::from(n[0] + n[1]);
            if t > 0.0 {
                [s[0] / t, s[1] / t, s[2] / t]
            } else {
                [0.0; 3]
            }
        })
        .collect();
    // Pass 2: squared deviations from the cell mean.
    let pass2 =
        |acc: &mut Vec<[f64; 3]>, p: &Particle, c: &std::result::Result<Option<usize>, ()>| {
            if let Ok(Some(c)) = *c {
                if let (Some(a), Some(m)) = (acc.get_mut(c), mean.get(c)) {
                    for ((x, v), mu) in a.iter_mut().zip(&p.vel).zip(m) {
                        let d = v - mu;
                        *x += d * d;
                    }
                }
            }
        };
    let dev: Vec<[f64; 3]> = if particles.len() >= PAR_MIN_PARTICLES {
        particles
            .par_iter()
            .zip(idx.par_iter())
            .fold(
                || vec![[0.0; 3]; nc],
                |mut a, (p, c)| {
                    pass2(&mut a, p, c);
                    a
                },
            )
            .reduce(
                || vec![[0.0; 3]; nc],
                |mut a, b| {
                    for (x, y) in a.iter_mut().zip(&b) {
                        add3(x, y);
                    }
                    a
                },
            )
    } else {
        let mut a = vec![[0.0; 3]; nc];
        for (p, c) in particles.iter().zip(&idx) {
            pass2(&mut a, p, c);
        }
        a
    };
    let cells = sums
        .n
        .iter()
        .zip(&mean)
        .zip(&dev)
        .map(|((&n, m), d)| {
            let t = f64::from(n[0] + n[1]);
            let var = |x: f64| {
                if t > 0.0 {
                    (x / t) as f32
                } else {
                    0.0
                }
            };
            CellStats {
                count: n,
                mean_u: m.map(|x| x as f32),
                var_u: d.map(var),
            }
        })
        .collect();
    Binned { cells, counts }
}

#[cfg(test)]
// Parsed values are compared exactly: the text "0.04" must parse to the f64 0.04.
#[allow(clippy::float_cmp)]
mod tests {
    use super::*;
    use crate::dump::DumpReader;
    use std::path::Path;

    fn particle(id: u64, t: u32, pos: [f64; 3], vel: [f64; 3]) -> Particle {
        Particle {
            id,
            atom_type: t,
            pos,
            vel,
            radius: 0.002,
        }
    }

    #[test]
    fn presets_and_dims() {
        let m = preset_mesh("periodic-section", None).unwrap();
        assert_eq!((m.nx, m.ny, m.nz), (4, 8, 8));
        assert!(m.periodic_x);
        assert_eq!(m.hi[0], 0.04);
        let m = preset_mesh("full-blender", None).unwrap();
        assert_eq!((m.nx, m.ny, m.nz), (6, 6, 6));
        assert!(!m.periodic_x);
        assert_eq!((m.lo, m.hi), ([0.0, -0.05, -0.05], [0.33, 0.05, 0.05]));
        let m = preset_mesh("full-blender", Some([3, 2, 1])).unwrap();
        assert_eq!(m.n_cells(), 6);
        assert!(preset_mesh("drum", None).is_err());
        assert!(preset_mesh("full-blender", Some([0, 2, 2])).is_err());
        assert_eq!(parse_dims("6x7X8").unwrap(), [6, 7, 8]);
        assert!(parse_dims("6x7").is_err());
        assert!(parse_dims("axbxc").is_err());
    }

    #[test]
    fn periodic_wrap() {
        let m = periodic_section_mesh([4, 8, 8]);
        let l = 0.04;
        let ps = [
            particle(1, 1, [l + 1e-6, 0.001, 0.001], [0.0; 3]),
            particle(2, 1, [-1e-6, 0.001, 0.001], [0.0; 3]),
            particle(3, 2, [0.005 + 3.0 * l, 0.001, 0.001], [0.0; 3]),
            particle(4, 2, [0.005 - 2.0 * l, 0.001, 0.001], [0.0; 3]),
        ];
        let b = bin_frame(&m, &ps);
        assert_eq!(b.counts.binned, 4);
        let first = m.index(0, 4, 4);
        let last = m.index(3, 4, 4);
        assert_eq!(b.cells[first].count, [1, 2]);
        assert_eq!(b.cells[last].count, [1, 0]);
        assert_eq!(m.locate([l + 1e-6, 0.001, 0.001]), Some(first));
        assert_eq!(m.locate([-1e-6, 0.001, 0.001]), Some(last));
        // Not periodic in y, z: outside.
        let b = bin_frame(&m, &[particle(5, 1, [0.01, 0.0401, 0.0], [0.0; 3])]);
        assert_eq!(b.counts.outside, 1);
        assert_eq!(b.counts.binned, 0);
    }

    #[test]
    fn outside_and_other_types_are_counted() {
        let m = full_blender_mesh([6, 6, 6]);
        let ps = [
            particle(1, 1, [0.1, 0.0, 0.0], [1.0; 3]),
            particle(2, 2, [0.34, 0.0, 0.0], [1.0; 3]),
            particle(3, 1, [-0.001, 0.0, 0.0], [1.0; 3]),
            particle(4, 3, [0.1, 0.0, 0.0], [1.0; 3]),
            particle(5, 2, [0.33, 0.05, 0.05], [1.0; 3]),
        ];
        let b = bin_frame(&m, &ps);
        assert_eq!(
            b.counts,
            BinCounts {
                binned: 2,
                outside: 2,
                other_type: 1
            }
        );
        // The upper corner belongs to the last cell.
        assert_eq!(b.cells[m.n_cells() - 1].count, [0, 1]);
    }

    #[test]
    fn mean_and_population_variance_match_closed_form() {
        let m = full_blender_mesh([1, 1, 1]);
        // u_x = 1..=n: mean (n+1)/2, population variance (n² − 1)/12.
        let n = 101u32;
        let ps: Vec<Particle> = (1..=n)
            .map(|i| {
                let u = f64::from(i);
                particle(
                    u64::from(i),
                    1 + i % 2,
                    [0.1, 0.0, 0.0],
                    [u, -2.0 * u + 5.0, 0.25],
                )
            })
            .collect();
        let b = bin_frame(&m, &ps);
        let c = b.cells[0];
        assert_eq!(c.count, [50, 51]);
        let nf = f64::from(n);
        let var = (nf * nf - 1.0) / 12.0;
        assert!((f64::from(c.mean_u[0]) - (nf + 1.0) / 2.0).abs() < 1e-5);
        assert!((f64::from(c.mean_u[1]) - (-(nf + 1.0) + 5.0)).abs() < 1e-5);
        assert!((f64::from(c.mean_u[2]) - 0.25).abs() < 1e-7);
        assert!((f64::from(c.var_u[0]) - var).abs() < 1e-6 * var);
        assert!((f64::from(c.var_u[1]) - 4.0 * var).abs() < 1e-6 * 4.0 * var);
        assert_eq!(c.var_u[2], 0.0);
        // Large offset: the two-pass form keeps the variance exact.
        let ps2: Vec<Particle> = ps
            .iter()
            .map(|p| particle(p.id, p.atom_type, p.pos, [p.vel[0] + 1e8, 0.0, 0.0]))
            .collect();
        let c2 = bin_frame(&m, &ps2).cells[0];
        assert!((f64::from(c2.var_u[0]) - var).abs() < 1e-6 * var);
    }

    #[test]
    fn parallel_path_equals_serial_counts() {
        let m = periodic_section_mesh([4, 8, 8]);
        let n = PAR_MIN_PARTICLES + 123;
        let ps: Vec<Particle> = (0..n)
            .map(|i| {
                let f = i as f64;
                particle(
                    i as u64,
                    1 + (i % 2) as u32,
                    [
                        (f * 0.000_37) % 0.05 - 0.005,
                        (f * 0.000_71) % 0.08 - 0.04,
                        (f * 0.001_13) % 0.081 - 0.04,
                    ],
                    [f.sin(), f.cos(), 0.1],
                )
            })
            .collect();
        let b = bin_frame(&m, &ps);
        assert_eq!(b.counts.binned + b.counts.outside, n as u64);
        let mut serial = vec![[0u32; 2]; m.n_cells()];
        for p in &ps {
            if let Some(c) = m.locate(p.pos) {
                serial[c][(p.atom_type - 1) as usize] += 1;
            }
        }
        let got: Vec<[u32; 2]> = b.cells.iter().map(|c| c.count).collect();
        assert_eq!(got, serial);
    }

    #[test]
    fn real_frame_every_particle_binned_once() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/dem/frame_2000.dump");
        let f = DumpReader::open(&path)
            .unwrap()
            .next_frame()
            .unwrap()
            .unwrap();
        let m = periodic_section_mesh([4, 8, 8]);
        let b = bin_frame(&m, &f.particles);
        let n1 = f.particles.iter().filter(|p| p.atom_type == 1).count() as u32;
        let n2 = f.particles.iter().filter(|p| p.atom_type == 2).count() as u32;
        assert_eq!(b.counts.binned, f.particles.len() as u64);
        assert_eq!(b.counts.outside + b.counts.other_type, 0);
        let s1: u32 = b.cells.iter().map(|c| c.count[0]).sum();
        let s2: u32 = b.cells.iter().map(|c| c.count[1]).sum();
        assert_eq!((s1, s2), (n1, n2));
        assert!(b
            .cells
            .iter()
            .all(|c| c.mean_u.iter().chain(&c.var_u).all(|v| v.is_finite())));
        // The 0.04 m box sits inside y, z in [-0.02, 0.02]: only the middle four of the
        // eight y and z cells can hold particles.
        for (c, s) in b.cells.iter().enumerate() {
            let (_, iy, iz) = m.coords(c);
            if !(2..6).contains(&iy) || !(2..6).contains(&iz) {
                assert_eq!(s.total(), 0);
            }
        }
    }
}
