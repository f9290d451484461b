//! Frame-averaged samples (format version 2) and the sampling noise of their means.
//!
//! A sample of a version-2 dataset averages the `F` dump frames whose time lies in its
//! window `(t_k − Δ, t_k]`. Per cell, with `n_f` particles in frame `f`:
//!
//! ```text
//! N̄_m   = (1/F) Σ_f n_{m,f}                        mean count of material m
//! ū     = Σ_f Σ_{i∈f} u_i / Σ_f n_f                count-weighted mean over particle-frames
//! var u = Σ_f Σ_{i∈f} (u_i − ū)² / Σ_f n_f          pooled, population form
//! ```
//!
//! so `var u` holds both the particles' spread within a frame and the fluctuation of the
//! cell mean from frame to frame. [`CellStats::count`] is `N̄_m` rounded to the nearest
//! integer (exact for one frame per sample); the exact means are in [`Averaging`].
//!
//! # Standard errors
//! Frames 0.02 s apart see mostly the same particles, so the particle-frames of a window
//! are far from independent. The effective sample size used here is the mean number of
//! *distinct* particles, `n_eff = N̄ = N̄_1 + N̄_2`, not `Σ_f n_f`:
//!
//! ```text
//! SE(ū)  = sqrt( var u / N̄ )
//! SE(C)  = sqrt( C (1 − C) / N̄ ),   C = N̄_1 / N̄       (binomial)
//! ```
//!
//! Both are `None` for an empty cell (`N̄ = 0`). With one frame per sample they are the
//! textbook standard errors of a mean and of a proportion.
use std::path::Path;

use super::{CellStats, Dataset};
use crate::error::{DemError, Result};

/// Frame averaging of a dataset's samples (absent for version-1 data: one frame per
/// sample, exact integer counts).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Averaging {
    /// Dump frames averaged into each sample (≥ 1), one entry per sample.
    pub frames_per_sample: Vec<u32>,
    /// Time-averaged count of material 1 and 2, parallel to [`Dataset::cells`].
    pub mean_count: Vec<[f32; 2]>,
}

/// `sqrt(var / n)`: the standard error of a mean of `n` independent values of variance
/// `var`; `None` for `n ≤ 0` or a non-finite result.
pub fn se_mean(var: f64, n: f64) -> Option<f64> {
    (n > 0.0)
        .then(|| (var.max(0.0) / n).sqrt())
        .filter(|x| x.is_finite())
}

/// `sqrt(c (1 − c) / n)`: the binomial standard error of a fraction `c` estimated from `n`
/// draws; `None` for `n ≤ 0` or `c` outside `[0, 1]`.
pub fn se_fraction(c: f64, n: f64) -> Option<f64> {
    (n > 0.0 && (0.0..=1.0).contains(&c)).then(|| (c * (1.0 - c) / n).sqrt())
}

impl Averaging {
    /// The averaging of `ds` as if each sample were one frame: frames 1, counts as means.
    pub fn single_frames(n_samples: usize, cells: &[CellStats]) -> Averaging {
        Averaging {
            frames_per_sample: vec![1; n_samples],
            mean_count: cells.iter().map(|c| c.count.map(|n| n as f32)).collect(),
        }
    }

    /// Check lengths, values and agreement with the rounded counts of `cells`.
    #[cfg_attr(
        not(test),
        deny(
            clippy::unwrap_used,
            clippy::expect_used,
            clippy::indexing_slicing,
            clippy::panic
        )
    )]
    pub(crate) fn check(&self, n_samples: usize, cells: &[CellStats], path: &Path) -> Result<()> {
        if self.frames_per_sample.len() != n_samples {
            return Err(DemError::format(
                path,
                "frames_per_sample",
                format!(
                    "{} entries for {n_samples} samples",
                    self.frames_per_sample.len()
                ),
            ));
        }
        if let Some(s) = self.frames_per_sample.iter().position(|&f| f == 0) {
            return Err(DemError::format(
                path,
                format!("frames_per_sample[{s}]"),
                "a sample averages at least one frame",
            ));
        }
        if self.mean_count.len() != cells.len() {
            return Err(DemError::format(
                path,
                "mean_count",
                format!(
                    "{} mean counts for {} cell records",
                    self.mean_count.len(),
                    cells.len()
                ),
            ));
        }
        for (k, (m, c)) in self.mean_count.iter().zip(cells).enumerate() {
            for (mm, cc) in m.iter().zip(&c.count) {
                if !(mm.is_finite() && *mm >= 0.0) {
                    return Err(DemError::format(
                        path,
                        format!("mean_count[{k}]"),
                        format!("{mm}: must be finite and >= 0"),
                    ));
                }
                if (f64::from(*mm) - f64::from(*cc)).abs() > 0.5 {
                    return Err(DemError::format(
                        path,
                        format!("mean_count[{k}]"),
                        format!("mean {mm} does not round to the stored count {cc}"),
                    ));
                }
            }
        }
        Ok(())
    }
}

impl Dataset {
    /// Dump frames averaged into sample `s` (1 for version-1 data).
    pub fn frames_in_sample(&self, s: usize) -> u32 {
        self.averaging
            .as_ref()
            .and_then(|a| a.frames_per_sample.get(s).copied())
            .unwrap_or(1)
    }

    /// Time-averaged count of material 1 and 2 in cell `c` of sample `s`: the exact mean
    /// of a version-2 sample, the integer count otherwise. Panics when out of range.
    pub fn mean_count(&self, s: usize, c: usize) -> [f64; 2] {
        let k = s * self.n_cells() + c;
        match &self.averaging {
            Some(a) => a.mean_count[k].map(f64::from),
            None => self.cells[k].count.map(f64::from),
        }
    }

    /// Particles in the mesh in sample `s`: the sum of the cells' time-averaged counts
    /// ([`Dataset::mean_count`]). The rounded integer counts of a version-2 sample are not
    /// summed: rounding the many cells that hold a fraction of a particle on average biases
    /// the total (by −2.4 % at 250 rpm on the full blender). Panics when out of range.
    pub fn holdup(&self, s: usize) -> f64 {
        (0..self.n_cells())
            .map(|c| {
                let [a, b] = self.mean_count(s, c);
                a + b
            })
            .sum()
    }

    /// Standard error (m/s) of the mean velocity components of cell `c` in sample `s`,
    /// `sqrt(var u / N̄)` with `N̄` the mean count (distinct particles, see the module
    /// doc); `None` for an empty cell.
    pub fn se_mean_u(&self, s: usize, c: usize) -> Option<[f64; 3]> {
        let n: f64 = self.mean_count(s, c).iter().sum();
        let var = self.cells[s * self.n_cells() + c].var_u;
        let [a, b, d] = var.map(|v| se_mean(f64::from(v), n));
        Some([a?, b?, d?])
    }

    /// Binomial standard error of the material-1 fraction of cell `c` in sample `s`,
    /// `sqrt(C (1 − C) / N̄)`; `None` for an empty cell.
    pub fn se_fraction(&self, s: usize, c: usize) -> Option<f64> {
        let [n1, n2] = self.mean_count(s, c);
        let n = n1 + n2;
        (n > 0.0).then(|| se_fraction(n1 / n, n)).flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_errors_by_hand() {
        // var 0.04 m²/s² over 16 particles: 0.2 / 4 = 0.05 m/s.
        assert!((se_mean(0.04, 16.0).unwrap() - 0.05).abs() < 1e-15);
        assert!(se_mean(0.04, 0.0).is_none());
        // C = 0.25 of 12: sqrt(0.1875 / 12) = 0.125.
        assert!((se_fraction(0.25, 12.0).unwrap() - 0.125).abs() < 1e-15);
        assert!(se_fraction(1.5, 12.0).is_none());
        assert!(se_fraction(0.0, 10.0).is_some_and(|x| x.abs() < 1e-300));
    }

    #[test]
    fn dataset_standard_errors_use_the_mean_count() {
        let mut ds = crate::synthetic::dataset(&crate::synthetic::SyntheticSpec {
            mesh: (1, 1, 2),
            samples_per_level: 2,
            levels: vec![50.0],
            ..Default::default()
        });
        ds.cells[0] = CellStats {
            count: [3, 9],
            mean_u: [0.0; 3],
            var_u: [0.04, 0.0, 0.16],
        };
        // v1: the integer counts, N = 12, C = 0.25.
        let se = ds.se_mean_u(0, 0).unwrap();
        assert!((se[0] - (0.04f64 / 12.0).sqrt()).abs() < 1e-9);
        assert!((ds.se_fraction(0, 0).unwrap() - 0.125).abs() < 1e-12);
        // v2: the mean counts 2.5 + 13.5 = 16 (rounding to 3 and 14 is not exact: use 2, 14).
        ds.cells[0].count = [2, 14];
        let mut av = Averaging::single_frames(ds.n_samples(), &ds.cells);
        av.mean_count[0] = [2.5, 13.5];
        av.frames_per_sample[0] = 5;
        ds.averaging = Some(av);
        assert!(ds.validate(Path::new("x")).is_ok());
        let se = ds.se_mean_u(0, 0).unwrap();
        assert!((se[2] - 0.1).abs() < 1e-7, "{se:?}");
        let c: f64 = 2.5 / 16.0;
        assert!((ds.se_fraction(0, 0).unwrap() - (c * (1.0 - c) / 16.0).sqrt()).abs() < 1e-12);
        assert_eq!(ds.frames_in_sample(0), 5);
        // A cell emptied: no standard error.
        ds.averaging.as_mut().unwrap().mean_count[1] = [0.0, 0.0];
        ds.cells[1].count = [0, 0];
        assert!(ds.se_mean_u(0, 1).is_none() && ds.se_fraction(0, 1).is_none());
    }
}
