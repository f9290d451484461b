//! Synthetic datasets for unit tests and benchmarks. **Not DEM data**: every dataset built
//! here is named `synthetic-*` and its provenance engine is `synthetic`.
//!
//! The field is a smooth analytic function of `(previous rpm, rpm, time since change)`
//! with a first-order transient after each change, `u(rpm, t) = u∞(rpm) + (u∞(prev) −
//! u∞(rpm)) e^{−t/τ}`, times fixed spatial patterns, plus seeded Gaussian-like noise.

use field::{Mesh, RpmPoint};
use rand::{Rng, SeedableRng};

use crate::dataset::{Campaign, CellStats, Dataset, Provenance, SampleMeta};

/// Settings of a synthetic dataset.
#[derive(Debug, Clone)]
pub struct SyntheticSpec {
    /// Mesh dimensions.
    pub mesh: (usize, usize, usize),
    /// rpm levels in order.
    pub levels: Vec<f64>,
    /// Samples per level.
    pub samples_per_level: usize,
    /// Sampling interval (s).
    pub dt_s: f64,
    /// Noise amplitude (m/s).
    pub noise: f64,
    /// Relaxation time of the transient (s).
    pub tau_s: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for SyntheticSpec {
    fn default() -> Self {
        SyntheticSpec {
            mesh: (4, 8, 8),
            levels: vec![
                120.0, 44.0, 200.0, 90.0, 250.0, 60.0, 160.0, 40.0, 140.0, 230.0,
            ],
            samples_per_level: 40,
            dt_s: 0.1,
            noise: 0.002,
            tau_s: 0.5,
            seed: 7,
        }
    }
}

/// The benchmark case of the full-blender shape: 6 × 6 × 6 cells, 50 rpm levels spread
/// over 40–250 rpm in a scrambled order, 40 samples per level (2,000 samples).
pub fn bench_spec() -> SyntheticSpec {
    let levels = (0..50)
        .map(|i| 40.0 + ((i * 37) % 50) as f64 * 210.0 / 49.0)
        .collect();
    SyntheticSpec {
        mesh: (6, 6, 6),
        levels,
        samples_per_level: 40,
        ..Default::default()
    }
}

/// Build a synthetic dataset (see the module docs).
pub fn dataset(spec: &SyntheticSpec) -> Dataset {
    let (nx, ny, nz) = spec.mesh;
    let mesh = Mesh {
        geometry: "synthetic".into(),
        nx,
        ny,
        nz,
        lo: [0.0, -0.04, -0.04],
        hi: [0.04, 0.04, 0.04],
        periodic_x: true,
    };
    let n_cells = mesh.n_cells();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(spec.seed);
    let u_inf = |rpm: f64| rpm / 250.0;
    let mut samples = Vec::new();
    let mut cells = Vec::new();
    let mut steps = Vec::new();
    let mut t = 0.0;
    let mut prev = spec.levels.first().copied().unwrap_or(100.0);
    for (li, &rpm) in spec.levels.iter().enumerate() {
        let p = if li == 0 { rpm } else { prev };
        steps.push(RpmPoint {
            t_s: t,
            rpm,
            ramp: false,
        });
        for k in 0..spec.samples_per_level {
            let ts = k as f64 * spec.dt_s;
            let a = u_inf(rpm) + (u_inf(p) - u_inf(rpm)) * (-ts / spec.tau_s).exp();
            let b = (rpm / 100.0).sin() * (-ts / (2.0 * spec.tau_s)).exp();
            samples.push(SampleMeta {
                t_s: t + ts,
                rpm,
                prev_rpm: p,
                t_since_change_s: ts,
                campaign: 0,
                outlet: None,
            });
            for c in 0..n_cells {
                let (ix, iy, iz) = mesh.coords(c);
                let (fx, fy, fz) = (
                    ix as f64 / nx as f64,
                    iy as f64 / ny as f64,
                    iz as f64 / nz as f64,
                );
                let mut noise = || {
                    spec.noise
                        * (rng.gen_range(-1.0..1.0)
                            + rng.gen_range(-1.0..1.0)
                            + rng.gen_range(-1.0..1.0))
                };
                let ux = a * (0.2 + fz) + 0.3 * b * fy + noise();
                let uy = a * (fz - 0.5) + 0.2 * b * (fx - 0.5) + noise();
                let uz = -a * (fy - 0.5) + 0.1 * b + noise();
                // Material-1 fraction mixes towards 1/2 after each change.
                let mix = 0.5 + 0.4 * (fy - 0.5) * (-(ts + 1.0) * rpm / 200.0).exp();
                let n1 = (40.0 * mix).round() as u32;
                cells.push(CellStats {
                    count: [n1, 40 - n1],
                    mean_u: [ux as f32, uy as f32, uz as f32],
                    var_u: [1e-4; 3],
                });
            }
        }
        t += spec.samples_per_level as f64 * spec.dt_s;
        prev = rpm;
    }
    Dataset {
        name: "synthetic-test".into(),
        mesh,
        sample_interval_s: spec.dt_s,
        rsd_min_particles: field::DEFAULT_RSD_MIN_PARTICLES,
        mask_min_particles: 10,
        campaigns: vec![Campaign {
            name: "synthetic".into(),
            provenance: Provenance {
                engine: "synthetic".into(),
                notes: "analytic field for tests; not DEM data".into(),
                schedule: steps,
                ..Default::default()
            },
            feed: None,
            n_exits: 0,
        }],
        samples,
        cells,
        exits: vec![],
        averaging: None,
        transport: None,
    }
}
