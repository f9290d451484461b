//! The noise floor of the cross-validated errors: the part of every PMSE that the targets'
//! own sampling noise gives, whatever the model.
//!
//! **Velocities.** A target `z_ij` is the Savitzky–Golay smoothing (within its segment) of
//! the cell-mean velocities `u_kj` of the samples `k` around `i`, `z_ij = Σ_k w_ik u_kj`. A
//! cell mean of `N̄` particles (time-averaged count) with velocity variance `σ²_u` has the
//! sampling variance `s²_kj = σ²_u / N̄` ([`dem::Dataset::se_mean_u`]); masked entries
//! (fewer than `mask_min_particles`) are imputed by the cell's mean over all samples, whose
//! own noise is negligible, and count 0. The samples' noise being independent,
//!
//! ```text
//! Var z_ij = Σ_k w_ik² s²_kj,     floor_mean = 100 Σ_ij Var z_ij / Σ_ij (z_ij − z̄_j)²,
//!                                  floor_raw  = 100 Σ_ij Var z_ij / Σ_ij z_ij²
//! ```
//! over the same scored entries as the PMSE ([`crate::cv`]). A predictor of the true mean
//! field scores the floor in expectation. Frames averaged into one sample share particles,
//! so `N̄` (distinct particles, not particle-frames) is the conservative count.
//!
//! **RSD.** An Eq. 8 target is computed from the material fractions `C_i = n1_i / N_i` of
//! the cells above the threshold; each carries the binomial noise `C_i (1 − C_i) / N_i`. The
//! variance of the RSD is estimated by redrawing every fraction from `N(C_i, C_i (1 − C_i) /
//! N_i)` (clipped to [0, 1]) [`RSD_DRAWS`] times from a seeded stream and taking the sample
//! variance of the redrawn RSDs (a first-order expansion fails where the cells are mixed and
//! the RSD is mostly this noise).
//!
//! **Explained share** of the explainable variance: `1 − (PMSE − floor) / (100 − floor)`
//! (about-the-mean form): 1 for a model at the floor, 0 for one no better than the mean.

use faer::Mat;

use crate::error::Result;
use crate::model::{RomParams, TrainingState};
use dem::dataset::Dataset;

/// Redraws per sample of the RSD's noise variance.
pub const RSD_DRAWS: u64 = 64;

/// Sampling variance (m²/s²) of every target entry of `state` (rows `rows` of `ds`, columns
/// `state.active`), per velocity component, through the smoothing of `params`.
pub fn target_noise_variance(
    ds: &Dataset,
    rows: &[usize],
    params: &RomParams,
    state: &TrainingState,
) -> Result<Vec<Mat<f64>>> {
    let mask_min = params.mask_min_particles.unwrap_or(ds.mask_min_particles);
    let raw: Vec<Mat<f64>> = (0..3)
        .map(|c| {
            Mat::from_fn(rows.len(), state.active.len(), |i, j| {
                let (s, cell) = (rows[i], state.active[j]);
                if ds.sample_cells(s)[cell].total() < mask_min {
                    return 0.0;
                }
                ds.se_mean_u(s, cell).map_or(0.0, |se| se[c] * se[c])
            })
        })
        .collect();
    let Some(sg) = &params.savgol else {
        return Ok(raw);
    };
    let mut out: Vec<Mat<f64>> = raw
        .iter()
        .map(|m| Mat::zeros(m.nrows(), m.ncols()))
        .collect();
    for (start, _end, times) in crate::smoothing::segment_runs(ds, rows) {
        let w = sg.weights(&times)?;
        for (v, o) in raw.iter().zip(out.iter_mut()) {
            for j in 0..v.ncols() {
                for (k, (first, wk)) in w.iter().enumerate() {
                    o[(start + k, j)] = wk
                        .iter()
                        .enumerate()
                        .map(|(m, x)| x * x * v[(start + first + m, j)])
                        .sum();
                }
            }
        }
    }
    Ok(out)
}

/// Sampling variance of the Eq. 8 RSD of every sample (cells with more than `min_particles`
/// particles; `None` where the RSD is undefined), by [`RSD_DRAWS`] binomial redraws.
pub fn rsd_noise_variance(ds: &Dataset, min_particles: u32, seed: u64) -> Vec<Option<f64>> {
    let mut fr: Vec<(f64, f64)> = Vec::new();
    let mut draws: Vec<f64> = Vec::with_capacity(RSD_DRAWS as usize);
    (0..ds.n_samples())
        .map(|s| {
            Dataset::rsd_of(ds.sample_cells(s), min_particles)?;
            fr.clear();
            fr.extend(
                ds.sample_cells(s)
                    .iter()
                    .filter(|c| c.total() > min_particles)
                    .map(|c| {
                        let n = f64::from(c.total());
                        let p = f64::from(c.count[0]) / n;
                        (p, (p * (1.0 - p) / n).sqrt())
                    }),
            );
            draws.clear();
            let stream = seed ^ (s as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            for d in 0..RSD_DRAWS {
                let v = field::rsd(fr.iter().enumerate().map(|(k, &(p, sd))| {
                    let z = field::noise::normal(stream, d << 32 | k as u64);
                    (p + sd * z).clamp(0.0, 1.0)
                }));
                if let Some(v) = v {
                    draws.push(v);
                }
            }
            if draws.len() < 2 {
                return None;
            }
            let m = draws.iter().sum::<f64>() / draws.len() as f64;
            Some(draws.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (draws.len() - 1) as f64)
        })
        .collect()
}

/// `1 − (pmse − floor) / (100 − floor)` (both in %); `None` when the floor is not below 100.
pub fn explained_share(pmse_pct: f64, floor_pct: f64) -> Option<f64> {
    (floor_pct < 100.0 && pmse_pct.is_finite() && floor_pct.is_finite())
        .then(|| 1.0 - (pmse_pct - floor_pct) / (100.0 - floor_pct))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::training_state;
    use dem::synthetic::{dataset, SyntheticSpec};

    /// The synthetic field with noise of standard deviation `sd` on every cell mean (and
    /// the per-cell variance that says so: `σ²_u = sd² N`), and the same field without it.
    fn noisy_and_clean(sd: f64) -> (Dataset, Dataset) {
        let spec = SyntheticSpec {
            mesh: (2, 4, 4),
            samples_per_level: 60,
            noise: sd,
            ..Default::default()
        };
        let mut noisy = dataset(&spec);
        for c in &mut noisy.cells {
            c.var_u = [(sd * sd * f64::from(c.total())) as f32; 3];
        }
        let clean = dataset(&SyntheticSpec { noise: 0.0, ..spec });
        (noisy, clean)
    }

    #[test]
    fn the_floor_recovers_the_injected_noise_through_the_smoothing() {
        let sd = 0.01;
        let (noisy, clean) = noisy_and_clean(sd);
        let p = RomParams::default();
        let rows: Vec<usize> = (0..noisy.n_samples()).collect();
        let zn = training_state(&noisy, &rows, &p).unwrap();
        let zc = training_state(&clean, &rows, &p).unwrap();
        assert_eq!(zn.active, zc.active);
        let var = target_noise_variance(&noisy, &rows, &p, &zn).unwrap();
        for (c, var_c) in var.iter().enumerate() {
            // The noise each smoothed target carries, against the floor's variance.
            let (mut seen, mut floor, mut n) = (0.0, 0.0, 0usize);
            for i in 0..rows.len() {
                for j in 0..zn.active.len() {
                    seen += (zn.z[c][(i, j)] - zc.z[c][(i, j)]).powi(2);
                    floor += var_c[(i, j)];
                    n += 1;
                }
            }
            // Relative standard error of a sum of n squared Gaussians (correlated by the
            // smoothing over ~7 neighbours): sqrt(2 · 7 / n).
            let se = (14.0 / n as f64).sqrt();
            let ratio = seen / floor;
            assert!((ratio - 1.0).abs() < 4.0 * se, "u_{c}: {ratio} (se {se})");
        }
        // No smoothing: the floor is the injected variance itself.
        let raw = RomParams { savgol: None, ..p };
        let v = target_noise_variance(&noisy, &rows, &raw, &zn).unwrap();
        // (σ²_u is stored in f32.)
        assert!((v[0][(3, 2)] - sd * sd).abs() < 1e-6 * sd * sd);
    }

    #[test]
    fn the_rsd_noise_is_the_binomial_spread_of_a_mixed_bed() {
        // A perfectly mixed sample: every cell 20 + 20, so the RSD is pure counting noise;
        // its sampling variance follows from C(1 − C)/N = 1/160 per cell: the RSD of n
        // draws of sd 0.079 around 0.5 has mean ≈ 0.158 and sd ≈ 0.158 / sqrt(2 (n − 1)).
        let (mut ds, _) = noisy_and_clean(0.0);
        for c in &mut ds.cells {
            c.count = [20, 20];
        }
        let v = rsd_noise_variance(&ds, 30, 1);
        let n_cells = ds.n_cells() as f64;
        let want = (0.158 / (2.0 * (n_cells - 1.0)).sqrt()).powi(2);
        // The observed RSD is 0 there; the redraws' spread is what the noise gives.
        let got = v[0].unwrap();
        assert!((got / want - 1.0).abs() < 0.5, "{got} vs {want}");
        assert!(explained_share(50.0, 50.0).is_some_and(|x| (x - 1.0).abs() < 1e-12));
        assert!(explained_share(100.0, 20.0).is_some_and(|x| x.abs() < 1e-12));
        assert!(explained_share(10.0, 100.0).is_none());
    }
}
