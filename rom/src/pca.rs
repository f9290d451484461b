//! Principal component analysis by thin SVD.
//!
//! For a state matrix `Z ∈ ℝ^{N×k}` (N samples, k cells), centred by the column means `z̄`
//! (and optionally divided by the column standard deviations `s`), the thin SVD
//! `Z_c = U Σ V'` gives scores `T = U Σ = Z_c V` and loadings `P = V`, so that
//! `Z = T P' + ε` (seed paper, Eq. 6). Component `a` explains the fraction
//! `σ_a² / Σ_b σ_b²` of the variance; the model keeps the fewest components whose cumulative
//! fraction reaches the target (the paper's 95 %), or a fixed number. New states are
//! projected with `T = (Z − z̄) P` and reconstructed with `Z = T P' + z̄` (Eq. 7).
//!
//! Columns with zero variance are not scaled (their scale is 1).

use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

use crate::error::{Result, RomError};

/// How many components to keep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Retain {
    /// The fewest components whose cumulative explained variance reaches this fraction.
    Variance(f64),
    /// Exactly this many (capped at the rank bound `min(N, k)`).
    Fixed(usize),
}

/// PCA settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PcaParams {
    /// Components kept.
    pub retain: Retain,
    /// Divide each column by its standard deviation before the SVD.
    pub unit_variance: bool,
}

/// The singular values `σ` (non-increasing) and the right singular vectors `V` (`k ×
/// min(N, k)`, columns) of `zc` (`N × k`): the thin SVD without its left vectors `U`,
/// which the PCA never reads (its scores are `Z_c V`, [`Pca::transform`]). faer's SVD of a
/// tall matrix factorises `Z_c = Q R` first and takes the SVD of `R`; without `U` it skips
/// computing `U_R` and applying `Q` to it, about half the work at `N ≫ k`. `V` and `σ` are
/// those of the full thin SVD bit for bit (test
/// `the_svd_without_u_gives_the_thin_svds_v_and_sigma`).
fn singular_values_and_right_vectors(zc: MatRef<'_, f64>) -> Result<(Vec<f64>, Mat<f64>)> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::svd::{svd, svd_scratch, ComputeSvdVectors};
    let (n, k) = (zc.nrows(), zc.ncols());
    let size = n.min(k);
    let par = faer::get_global_parallelism();
    let mut sigma = faer::diag::Diag::<f64>::zeros(size);
    let mut v = Mat::<f64>::zeros(k, size);
    let mut buf = MemBuffer::new(svd_scratch::<f64>(
        n,
        k,
        ComputeSvdVectors::No,
        ComputeSvdVectors::Thin,
        par,
        Default::default(),
    ));
    svd(
        zc,
        sigma.as_mut(),
        None,
        Some(v.as_mut()),
        par,
        MemStack::new(&mut buf),
        Default::default(),
    )
    .map_err(|_| RomError::NoConvergence {
        what: "PCA thin SVD",
    })?;
    let s = (0..size).map(|a| sigma[a]).collect();
    Ok((s, v))
}

impl PcaParams {
    /// Keep components up to `fraction` of the variance, centring only.
    pub fn variance(fraction: f64) -> Self {
        PcaParams {
            retain: Retain::Variance(fraction),
            unit_variance: false,
        }
    }

    /// Keep exactly `k` components, centring only.
    pub fn fixed(k: usize) -> Self {
        PcaParams {
            retain: Retain::Fixed(k),
            unit_variance: false,
        }
    }

    /// Fit to the rows of `z` (N samples × k variables).
    pub fn fit(&self, z: MatRef<'_, f64>) -> Result<Pca> {
        let (n, k) = (z.nrows(), z.ncols());
        if n < 2 {
            return Err(RomError::TooFewSamples {
                what: "PCA",
                needed: 2,
                found: n,
            });
        }
        if k == 0 {
            return Err(RomError::InvalidParameter {
                name: "PCA",
                msg: "no variables".into(),
            });
        }
        for j in 0..k {
            for i in 0..n {
                if !z[(i, j)].is_finite() {
                    return Err(RomError::NonFinite {
                        what: "PCA input",
                        index: i * k + j,
                    });
                }
            }
        }
        let mean: Vec<f64> = (0..k)
            .map(|j| (0..n).map(|i| z[(i, j)]).sum::<f64>() / n as f64)
            .collect();
        let scale: Vec<f64> = (0..k)
            .map(|j| {
                if !self.unit_variance {
                    return 1.0;
                }
                let v =
                    (0..n).map(|i| (z[(i, j)] - mean[j]).powi(2)).sum::<f64>() / (n as f64 - 1.0);
                if v > 0.0 {
                    v.sqrt()
                } else {
                    1.0
                }
            })
            .collect();
        let zc = Mat::from_fn(n, k, |i, j| (z[(i, j)] - mean[j]) / scale[j]);
        let (s, v) = singular_values_and_right_vectors(zc.as_ref())?;
        let total: f64 = s.iter().map(|v| v * v).sum();
        let explained: Vec<f64> = s
            .iter()
            .map(|v| if total > 0.0 { v * v / total } else { 0.0 })
            .collect();
        let n_keep = match self.retain {
            Retain::Fixed(c) => c.clamp(1, s.len()),
            Retain::Variance(f) => {
                if !(f > 0.0 && f <= 1.0) {
                    return Err(RomError::InvalidParameter {
                        name: "pca.variance",
                        msg: format!("{f} is not in (0, 1]"),
                    });
                }
                let mut cum = 0.0;
                let mut c = 0;
                for e in &explained {
                    cum += e;
                    c += 1;
                    if cum >= f - 1e-12 {
                        break;
                    }
                }
                c.max(1)
            }
        };
        let loadings = Mat::from_fn(k, n_keep, |i, a| v[(i, a)]);
        let score_var: Vec<f64> = s[..n_keep]
            .iter()
            .map(|v| v * v / (n as f64 - 1.0))
            .collect();
        Ok(Pca {
            mean,
            scale,
            loadings,
            singular_values: s,
            explained,
            score_var,
        })
    }
}

/// A fitted PCA model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pca {
    /// Column means `z̄`.
    pub mean: Vec<f64>,
    /// Column scales `s` (1 without unit-variance scaling).
    pub scale: Vec<f64>,
    /// Loadings `P` (k variables × α components), orthonormal columns.
    #[serde(with = "crate::mat_serde")]
    pub loadings: Mat<f64>,
    /// All singular values of the centred (scaled) training matrix.
    pub singular_values: Vec<f64>,
    /// Explained-variance fraction of every component.
    pub explained: Vec<f64>,
    /// Variance of each kept score over the training samples (for Hotelling's T²).
    pub score_var: Vec<f64>,
}

impl Pca {
    /// Number of kept components α.
    pub fn n_components(&self) -> usize {
        self.loadings.ncols()
    }

    /// Number of variables k.
    pub fn n_vars(&self) -> usize {
        self.loadings.nrows()
    }

    /// Check a PCA read from a file: vector lengths agree with the loadings (`k` means and
    /// scales, at least `α` explained fractions, `α` score variances), scales are finite and
    /// `> 0`, everything else finite. Returns what is wrong.
    pub fn check(&self) -> std::result::Result<(), String> {
        let (k, a) = (self.n_vars(), self.n_components());
        if self.mean.len() != k || self.scale.len() != k {
            return Err(format!(
                "{} means and {} scales for {k} variables",
                self.mean.len(),
                self.scale.len()
            ));
        }
        if self.explained.len() < a || self.score_var.len() != a {
            return Err(format!(
                "{} explained fractions and {} score variances for {a} components",
                self.explained.len(),
                self.score_var.len()
            ));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let all_finite = finite(&self.mean)
            && finite(&self.explained)
            && finite(&self.score_var)
            && finite(&self.singular_values);
        if !all_finite || self.scale.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err("non-finite values or scales <= 0".into());
        }
        let p = self.loadings.as_ref();
        if !(0..a).all(|j| (0..k).all(|i| p[(i, j)].is_finite())) {
            return Err("non-finite loadings".into());
        }
        Ok(())
    }

    /// Cumulative explained variance of the kept components.
    pub fn explained_kept(&self) -> f64 {
        self.explained[..self.n_components()].iter().sum()
    }

    /// Scores `T = ((Z − z̄)/s) P` of the rows of `z`.
    pub fn transform(&self, z: MatRef<'_, f64>) -> Result<Mat<f64>> {
        if z.ncols() != self.n_vars() {
            return Err(RomError::DimensionMismatch {
                what: "PCA transform columns",
                expected: self.n_vars(),
                found: z.ncols(),
            });
        }
        let zc = Mat::from_fn(z.nrows(), z.ncols(), |i, j| {
            (z[(i, j)] - self.mean[j]) / self.scale[j]
        });
        Ok(&zc * &self.loadings)
    }

    /// Reconstruct one state `z = (t P') ∘ s + z̄` (Eq. 7) into `out` (length k), no allocation.
    ///
    /// The loadings are stored column by column, so the sum runs over the columns (each
    /// entry still adds its terms in the order of the scores: the same result bit for bit as
    /// the sum row by row, in a loop the compiler vectorises).
    pub fn reconstruct_into(&self, t: &[f64], out: &mut [f64]) {
        let p = self.loadings.as_ref();
        let k = out.len().min(p.nrows());
        out.fill(0.0);
        for (a, &ta) in t.iter().enumerate().take(p.ncols()) {
            let col = p.col(a);
            match col.try_as_col_major() {
                Some(c) => {
                    for (o, &x) in out[..k].iter_mut().zip(c.as_slice()) {
                        *o += ta * x;
                    }
                }
                None => {
                    for (j, o) in out[..k].iter_mut().enumerate() {
                        *o += ta * col[j];
                    }
                }
            }
        }
        for ((o, s), m) in out.iter_mut().zip(&self.scale).zip(&self.mean) {
            *o = *o * s + m;
        }
    }

    /// Reconstruct all rows of a score matrix.
    pub fn inverse(&self, t: MatRef<'_, f64>) -> Mat<f64> {
        let z = t * self.loadings.transpose();
        Mat::from_fn(z.nrows(), z.ncols(), |i, j| {
            z[(i, j)] * self.scale[j] + self.mean[j]
        })
    }

    /// Hotelling's `T² = Σ_a t_a² / var(t_a)` of one score vector.
    pub fn hotelling_t2(&self, t: &[f64]) -> f64 {
        t.iter()
            .zip(&self.score_var)
            .map(|(v, s)| if *s > 0.0 { v * v / s } else { 0.0 })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(n: usize, k: usize, seed: u64) -> Mat<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        Mat::from_fn(n, k, |_, _| rng.gen_range(-1.0..1.0))
    }

    #[test]
    fn the_svd_without_u_gives_the_thin_svds_v_and_sigma() {
        // Tall (the QR path, N ≫ k), square, wide and tiny shapes.
        for (n, k, seed) in [
            (2000, 40, 5),
            (300, 140, 6),
            (50, 50, 7),
            (8, 12, 8),
            (3, 2, 9),
        ] {
            let z = random(n, k, seed);
            let full = z.thin_svd().unwrap();
            let (s, v) = singular_values_and_right_vectors(z.as_ref()).unwrap();
            assert_eq!(s.len(), n.min(k));
            assert_eq!((v.nrows(), v.ncols()), (k, n.min(k)));
            for (a, sa) in s.iter().enumerate() {
                assert_eq!(sa.to_bits(), full.S()[a].to_bits(), "σ_{a} of {n}x{k}");
                for i in 0..k {
                    assert_eq!(
                        v[(i, a)].to_bits(),
                        full.V()[(i, a)].to_bits(),
                        "V[{i},{a}] of {n}x{k}"
                    );
                }
            }
        }
    }

    #[test]
    fn loadings_orthonormal_and_full_rank_reconstruction_exact() {
        for (n, k, seed) in [(20, 5, 1), (8, 12, 2), (50, 50, 3), (3, 2, 4)] {
            let z = random(n, k, seed);
            for unit_variance in [false, true] {
                let pca = PcaParams {
                    retain: Retain::Fixed(n.min(k)),
                    unit_variance,
                }
                .fit(z.as_ref())
                .unwrap();
                let p = &pca.loadings;
                let g = p.transpose() * p;
                let tol = 1e-13 * ((n * k) as f64).sqrt() * 10.0;
                for a in 0..g.nrows() {
                    for b in 0..g.ncols() {
                        let e = if a == b { 1.0 } else { 0.0 };
                        assert!((g[(a, b)] - e).abs() < tol, "P'P[{a},{b}] = {}", g[(a, b)]);
                    }
                }
                let t = pca.transform(z.as_ref()).unwrap();
                let zr = pca.inverse(t.as_ref());
                for i in 0..n {
                    for j in 0..k {
                        assert!((zr[(i, j)] - z[(i, j)]).abs() < tol, "({n},{k}) z[{i},{j}]");
                    }
                }
            }
        }
    }

    #[test]
    fn variance_rule_keeps_the_fewest_components() {
        // Rank-2 signal with tiny noise: 2 components carry > 99.9 % of the variance.
        let base = random(40, 2, 7);
        let mix = random(2, 10, 8);
        let noise = random(40, 10, 9);
        let z = Mat::from_fn(40, 10, |i, j| (&base * &mix)[(i, j)] + 1e-4 * noise[(i, j)]);
        let pca = PcaParams::variance(0.95).fit(z.as_ref()).unwrap();
        assert_eq!(pca.n_components(), pca.n_components().min(2));
        assert!(pca.explained_kept() >= 0.95);
        let sum: f64 = pca.explained.iter().sum();
        assert!((sum - 1.0).abs() < 1e-12);
        let one = PcaParams::variance(1e-9).fit(z.as_ref()).unwrap();
        assert_eq!(one.n_components(), 1);
    }

    #[test]
    fn refuses_nan_and_tiny_inputs() {
        let mut z = random(5, 3, 1);
        z[(2, 1)] = f64::NAN;
        assert!(matches!(
            PcaParams::variance(0.95).fit(z.as_ref()),
            Err(RomError::NonFinite { index: 7, .. })
        ));
        let z = random(1, 3, 1);
        assert!(PcaParams::variance(0.95).fit(z.as_ref()).is_err());
    }
}
