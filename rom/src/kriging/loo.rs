//! Leave-one-out (LOO) cross-validation of the nugget ratio on the training set.
//!
//! **Why.** The nugget of the binned semivariogram is an extrapolation of its shortest-lag
//! bins to zero lag, and with inputs that do not separate every distinct history (two
//! segments at the same rpm after different changes, say) those bins mix pairs from
//! different segments with pairs a fraction of a second apart in the same one. The
//! least-squares nugget then comes out of the order of the partial sill (ratios 2–4 on the
//! full blender's subsample), which smooths every surface far more than its held-out error
//! warrants; the ratio that minimises the held-out error is three orders of magnitude
//! smaller there. The nugget ratio is therefore chosen by the criterion the ROM is judged
//! by: the prediction error of samples left out of the fit.
//!
//! **Closed form** (Dubrule 1983). With `Q = K⁻¹ − K⁻¹1 1'K⁻¹ / 1'K⁻¹1` (the top-left block
//! of the inverse of the bordered matrix of Eq. 4), the ordinary-Kriging prediction of
//! sample `i` from all the others is `f̂₋ᵢ = −Σ_{j≠i} (Q_ij / Q_ii) f_j` (these are its
//! weights: they sum to one because `Q 1 = 0`), so its residual is
//!
//! ```text
//! e_i = f_i − f̂₋ᵢ = (Q f)_i / Q_ii,        CV(η) = Σ_outputs Σ_i e_i²,
//! ```
//! in output units and summed over the outputs of a group: for the PC scores of one
//! velocity component this is the LOO squared error of the reconstructed field in the
//! retained subspace (the basis is orthonormal), what the PMSE measures. `K = R + η I`
//! with the correlation matrix `R` of the fitted variogram; one eigendecomposition
//! `R = V Λ V'` gives `K⁻¹ = V (Λ + η I)⁻¹ V'` for every `η`, so `CV(η)` costs `O(N² m)`
//! per ratio after the `O(N³)` decomposition (one Cholesky factorisation per ratio would
//! cost `O(N³)` each).
//!
//! **Smoothing-aware residuals.** The training outputs are Savitzky–Golay smoothed within
//! segments, so sample `i`'s raw value also enters its neighbours' smoothed values: a plain
//! LOO residual lets the left-out value back in through them and favours interpolation
//! (on periodic-case2 it picks ratios whose 10-fold error is 1.6 times that of the mean,
//! while its own estimate is 30 % below the mean's). Leaving `i` out must also re-smooth its
//! segment without it: the neighbours move by `δ_j⁽ⁱ⁾` (given by the caller, see
//! [`LooShifts`]), and since the LOO prediction is linear in the training values with the
//! weights above,
//!
//! ```text
//! e_i = [ (Q f)_i + Σ_j Q_ij δ_j⁽ⁱ⁾ ] / Q_ii .
//! ```
//! (Held fixed, as usual for LOO: the input scaling, the PCA basis, the imputation of
//! masked cells and the correlation ranges.) On both DEM datasets this estimate follows
//! the 10-fold held-out error of every family and ratio closely, and the plain one does
//! not.
//!
//! **Search.** `CV` is evaluated on a grid of `log₁₀ η` from −6 to 2 in steps of 2 and
//! refined by golden-section search between the neighbours of the best grid point, to a
//! bracket of 0.1 in `log₁₀ η` (26 % in `η`; the held-out error changes by a few per cent
//! over a factor of 3 around its minimum): 15 evaluations.
//!
//! # References
//! O. Dubrule, *Cross validation of kriging in a unique neighborhood*, Math. Geol. 15 (1983)
//! 687–699; C. E. Rasmussen, C. K. I. Williams, *Gaussian Processes for Machine Learning*
//! (2006), §5.4.2.

use faer::diag::Diag;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::evd::{self_adjoint_evd, self_adjoint_evd_scratch, ComputeEigenvectors};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};

/// `a b` on this thread: the criterion runs inside the fit's own parallel jobs, and
/// nested parallel linear algebra only adds synchronisation.
fn mul(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut c = Mat::zeros(a.nrows(), b.ncols());
    matmul(c.as_mut(), Accum::Replace, a, b, 1.0, Par::Seq);
    c
}

use crate::error::{Result, RomError};

/// Smallest nugget ratio searched.
pub const LOO_MIN_LOG10_RATIO: f64 = -6.0;
/// Largest nugget ratio searched.
pub const LOO_MAX_LOG10_RATIO: f64 = 2.0;
/// Grid step of the search, in `log₁₀ η`.
pub const LOO_GRID_STEP: f64 = 2.0;
/// Width of the final golden-section bracket, in `log₁₀ η`.
pub const LOO_TOLERANCE: f64 = 0.1;

/// How the training outputs change when one sample leaves the training set (its segment
/// smoothed again without it).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LooShifts {
    /// Outputs per shift.
    pub n_out: usize,
    /// `(i, j)`: sample `j`'s outputs move when sample `i` is left out (sorted by `i`).
    pub pairs: Vec<(u32, u32)>,
    /// `n_out` values per pair, pair-major: `δ_j⁽ⁱ⁾`.
    pub delta: Vec<f64>,
}

impl LooShifts {
    /// The shifts of the outputs `range` only.
    pub fn select(&self, range: std::ops::Range<usize>) -> LooShifts {
        let k = range.len();
        let delta = self
            .delta
            .chunks_exact(self.n_out.max(1))
            .flat_map(|d| d[range.clone()].iter().copied())
            .collect();
        LooShifts {
            n_out: k,
            pairs: self.pairs.clone(),
            delta,
        }
    }

    /// The shifts within the training subset `rows` (sorted, each below `n`) of `n`
    /// samples, renumbered by position in `rows`: the pairs with both samples in it.
    pub fn restrict(&self, rows: &[usize], n: usize) -> LooShifts {
        let mut pos = vec![u32::MAX; n];
        for (k, &r) in rows.iter().enumerate() {
            if let Some(p) = pos.get_mut(r) {
                *p = k as u32;
            }
        }
        let at = |i: u32| pos.get(i as usize).copied().unwrap_or(u32::MAX);
        let m = self.n_out;
        let mut out = LooShifts {
            n_out: m,
            ..LooShifts::default()
        };
        for (&(i, j), d) in self.pairs.iter().zip(self.delta.chunks_exact(m.max(1))) {
            let (a, b) = (at(i), at(j));
            if a != u32::MAX && b != u32::MAX {
                out.pairs.push((a, b));
                out.delta.extend_from_slice(&d[..m]);
            }
        }
        out
    }
}

/// The eigendecomposition `R = V Λ V'` of a correlation matrix, shared by the criteria of
/// every group of outputs over the same inputs.
pub struct Spectrum {
    n: usize,
    /// Eigenvalues of `R` (clamped at zero).
    lambda: Vec<f64>,
    /// Eigenvectors `V` (columns).
    v: Mat<f64>,
}

impl Spectrum {
    /// Decompose `r` (symmetric, `n × n`; its lower triangle is read).
    pub fn new(r: &Mat<f64>) -> Result<Spectrum> {
        let n = r.nrows();
        let par = Par::Seq;
        let mut v = Mat::zeros(n, n);
        let mut eigenvalues = Diag::zeros(n);
        let mut buf = MemBuffer::new(self_adjoint_evd_scratch::<f64>(
            n,
            ComputeEigenvectors::Yes,
            par,
            Default::default(),
        ));
        self_adjoint_evd(
            r.as_ref(),
            eigenvalues.as_mut(),
            Some(v.as_mut()),
            par,
            MemStack::new(&mut buf),
            Default::default(),
        )
        .map_err(|e| RomError::Singular {
            what: "Kriging correlation",
            msg: format!("eigendecomposition failed: {e:?}"),
        })?;
        let lambda: Vec<f64> = eigenvalues
            .column_vector()
            .iter()
            .map(|l| l.max(0.0))
            .collect();
        Ok(Spectrum { n, lambda, v })
    }

    /// The LOO criterion of the outputs `ys` (each of length `n`), with their shifts if
    /// they were smoothed.
    pub fn criterion<'a>(
        &'a self,
        ys: &[Vec<f64>],
        shifts: Option<&'a LooShifts>,
    ) -> Result<LooCriterion<'a>> {
        let n = self.n;
        let m = ys.len();
        if let Some(y) = ys.iter().find(|y| y.len() != n) {
            return Err(RomError::DimensionMismatch {
                what: "LOO outputs",
                expected: n,
                found: y.len(),
            });
        }
        if let Some(s) = shifts {
            if s.n_out != m || s.delta.len() != s.pairs.len() * m {
                return Err(RomError::DimensionMismatch {
                    what: "LOO shifts",
                    expected: s.pairs.len() * m,
                    found: s.delta.len(),
                });
            }
            if s.pairs
                .iter()
                .any(|&(i, j)| i as usize >= n || j as usize >= n)
            {
                return Err(RomError::InvalidParameter {
                    name: "LOO shifts",
                    msg: format!("a sample index is not below {n}"),
                });
            }
            if s.pairs.windows(2).any(|w| w[0].0 > w[1].0) {
                return Err(RomError::InvalidParameter {
                    name: "LOO shifts",
                    msg: "pairs not sorted by the left-out sample".into(),
                });
            }
        }
        let v = &self.v;
        let entries = match shifts.filter(|s| !s.pairs.is_empty()) {
            Some(s) => Entries::Band {
                shifts: s,
                vt: v.transpose().to_owned(),
            },
            None => Entries::Diagonal(Mat::from_fn(n, n, |i, k| v[(i, k)] * v[(i, k)])),
        };
        let y = Mat::from_fn(n, m, |i, s| ys[s][i]);
        let z = Mat::from_fn(n, m + 1, |i, c| if c == 0 { 1.0 } else { y[(i, c - 1)] });
        let vtz = mul(v.transpose(), z.as_ref());
        Ok(LooCriterion {
            spectrum: self,
            entries,
            vtz,
            y,
        })
    }
}

/// The LOO criterion of one group of outputs, for any nugget ratio.
pub struct LooCriterion<'a> {
    spectrum: &'a Spectrum,
    /// How the needed entries of `K⁻¹` are found.
    entries: Entries<'a>,
    /// `V' [1 Y]` (`n × (1 + m)`).
    vtz: Mat<f64>,
    /// Outputs (`n × m`).
    y: Mat<f64>,
}

/// The entries of `K⁻¹` a criterion needs.
enum Entries<'a> {
    /// The diagonal only, as `(V ∘ V) D`.
    Diagonal(Mat<f64>),
    /// The diagonal and the shift pairs, each as a dot product of two rows of `V` scaled by
    /// `D`.
    Band {
        /// The shifts.
        shifts: &'a LooShifts,
        /// `V'` (so that the rows of `V` are contiguous columns).
        vt: Mat<f64>,
    },
}

/// `Σ_k a_k b_k d_k`, with four accumulators.
fn dot3(a: &[f64], b: &[f64], d: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, cb, cd) = (a.chunks_exact(4), b.chunks_exact(4), d.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .zip(cd.remainder())
        .map(|((x, y), z)| x * y * z)
        .sum();
    for ((x, y), z) in ca.zip(cb).zip(cd) {
        for k in 0..4 {
            acc[k] += x[k] * y[k] * z[k];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

impl LooCriterion<'_> {
    /// `CV(η)`: the sum of squared (smoothing-aware) LOO residuals over samples and outputs;
    /// `+∞` where the system is numerically singular.
    ///
    /// With `D = (Λ + η I)⁻¹`: `K⁻¹[1 Y] = V D V'[1 Y]` (`O(N² m)`), and the entries of
    /// `K⁻¹ = V D V'` that the residuals need, its diagonal and, with shifts, the pairs
    /// `(i, j)` (neighbours in one segment), each a dot product of two rows of `V` scaled
    /// by `D`: `O(N (N + P))` for `P` pairs (about `2w N` for a smoothing window `w`).
    pub fn sse(&self, eta: f64) -> f64 {
        self.residual_sums(eta)
            .map_or(f64::INFINITY, |(total, _)| total)
    }

    /// The leave-one-out calibrated sill of every output at nugget ratio `eta`:
    /// `ĉ = (1/N) Σ_i e_i² Q_ii`, the process variance for which the standardised residuals
    /// `e_i / σ₋ᵢ` have unit mean square, since the Kriging variance of sample `i` (with its
    /// nugget) predicted from the others is `σ₋ᵢ² = c / Q_ii` (in correlation units `K = R +
    /// η I`; Dubrule 1983; Rasmussen & Williams 2006, §5.4.2). `None` where the system is
    /// numerically singular.
    pub fn calibrated_sills(&self, eta: f64) -> Option<Vec<f64>> {
        let n = self.spectrum.n.max(1) as f64;
        self.residual_sums(eta)
            .map(|(_, per)| per.into_iter().map(|v| v / n).collect())
    }

    /// `(Σ_{i,c} e_ic², [Σ_i e_ic² Q_ii for each output c])`, or `None` where a `Q_ii` is not
    /// positive or a sum is not finite.
    fn residual_sums(&self, eta: f64) -> Option<(f64, Vec<f64>)> {
        let Spectrum { n, lambda, v } = self.spectrum;
        let n = *n;
        let m = self.y.ncols();
        let dinv: Vec<f64> = lambda.iter().map(|l| 1.0 / (l + eta)).collect();
        let dz = Mat::from_fn(n, m + 1, |k, c| dinv[k] * self.vtz[(k, c)]);
        let kz = mul(v.as_ref(), dz.as_ref());
        let k1: Vec<f64> = (0..n).map(|i| kz[(i, 0)]).collect();
        let s: f64 = k1.iter().sum();
        if !(s.is_finite() && s > 0.0) {
            return None;
        }
        let k1y: Vec<f64> = (0..m)
            .map(|c| (0..n).map(|i| k1[i] * self.y[(i, c)]).sum::<f64>() / s)
            .collect();
        let mut qy = Mat::from_fn(n, m, |i, c| kz[(i, c + 1)] - k1[i] * k1y[c]);
        let mut kdiag = vec![0.0; n];
        match &self.entries {
            Entries::Diagonal(v2) => {
                let dm = Mat::from_fn(n, 1, |k, _| dinv[k]);
                let kd = mul(v2.as_ref(), dm.as_ref());
                for (i, kdi) in kdiag.iter_mut().enumerate() {
                    *kdi = kd[(i, 0)];
                }
            }
            Entries::Band { shifts: sh, vt } => {
                // Entry (i, j) of V D V' is Σ_k V_ik V_jk / (λ_k + η): a three-way dot of
                // rows i and j of V (contiguous as columns of V'), for the diagonal and the
                // shift pairs only (about (1 + 2w) N of the N² entries).
                let entry =
                    |i: usize, j: usize| dot3(vt.col_as_slice(i), vt.col_as_slice(j), &dinv);
                for (i, kdi) in kdiag.iter_mut().enumerate() {
                    *kdi = entry(i, i);
                }
                for (p, &(i, j)) in sh.pairs.iter().enumerate() {
                    let (i, j) = (i as usize, j as usize);
                    let qij = entry(i, j) - k1[i] * k1[j] / s;
                    for c in 0..m {
                        qy[(i, c)] += qij * sh.delta[p * m + c];
                    }
                }
            }
        }
        let mut total = 0.0;
        let mut per = vec![0.0; m];
        for (i, kdi) in kdiag.iter().enumerate() {
            let qii = kdi - k1[i] * k1[i] / s;
            if !(qii.is_finite() && qii > 0.0) {
                return None;
            }
            for (c, pc) in per.iter_mut().enumerate() {
                let e = qy[(i, c)] / qii;
                total += e * e;
                *pc += e * e * qii;
            }
        }
        (total.is_finite() && per.iter().all(|v| v.is_finite())).then_some((total, per))
    }

    /// The nugget ratio minimising [`sse`](Self::sse) (grid, then golden section; see the
    /// module docs) and its criterion.
    pub fn best(&self) -> (f64, f64) {
        let f = |l: f64| self.sse(10f64.powf(l));
        let step = LOO_GRID_STEP;
        let n_grid = ((LOO_MAX_LOG10_RATIO - LOO_MIN_LOG10_RATIO) / step).round() as usize + 1;
        let grid: Vec<(f64, f64)> = (0..n_grid)
            .map(|g| {
                let l = LOO_MIN_LOG10_RATIO + step * g as f64;
                (l, f(l))
            })
            .collect();
        let (kbest, &(mut lbest, mut fbest)) = grid
            .iter()
            .enumerate()
            .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
            .expect("non-empty grid");
        if fbest.is_finite() {
            let mut a = grid[kbest.saturating_sub(1)].0;
            let mut b = grid[(kbest + 1).min(n_grid - 1)].0;
            let g = 0.5 * (5f64.sqrt() - 1.0);
            let mut c = b - g * (b - a);
            let mut d = a + g * (b - a);
            let (mut fc, mut fd) = (f(c), f(d));
            while b - a > LOO_TOLERANCE {
                if fc < fd {
                    b = d;
                    d = c;
                    fd = fc;
                    c = b - g * (b - a);
                    fc = f(c);
                } else {
                    a = c;
                    c = d;
                    fc = fd;
                    d = a + g * (b - a);
                    fd = f(d);
                }
            }
            for (l, v) in [(c, fc), (d, fd)] {
                if v < fbest {
                    lbest = l;
                    fbest = v;
                }
            }
        }
        (10f64.powf(lbest), fbest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::savgol::SavGol;
    use faer::linalg::solvers::Solve;

    /// Exponential correlation of 1-D inputs.
    fn corr(x: &[f64], a: f64) -> Mat<f64> {
        Mat::from_fn(x.len(), x.len(), |i, j| {
            (-3.0 * (x[i] - x[j]).abs() / a).exp()
        })
    }

    /// Ordinary-Kriging prediction at sample `i` from the samples `train` with values `y`
    /// (indexed like the samples), solving the bordered system of Eq. 4 directly.
    fn predict(r: &Mat<f64>, eta: f64, train: &[usize], y: &[f64], i: usize) -> f64 {
        let m = train.len();
        let a = Mat::from_fn(m + 1, m + 1, |p, q| match (p < m, q < m) {
            (true, true) => r[(train[p], train[q])] + if p == q { eta } else { 0.0 },
            (false, false) => 0.0,
            _ => 1.0,
        });
        let b = Mat::from_fn(m + 1, 1, |p, _| if p < m { r[(train[p], i)] } else { 1.0 });
        let w = a.partial_piv_lu().solve(&b);
        (0..m).map(|p| w[(p, 0)] * y[train[p]]).sum()
    }

    fn inputs(n: usize) -> (Vec<f64>, Vec<f64>) {
        // Uneven times in [0, 1] and a rough signal.
        let x: Vec<f64> = (0..n)
            .map(|i| (i as f64 + 0.3 * ((i * 7) % 5) as f64) / n as f64)
            .collect();
        let y = x
            .iter()
            .enumerate()
            .map(|(i, t)| (6.0 * t).sin() + 0.2 * ((i * 13) % 7) as f64 / 7.0)
            .collect();
        (x, y)
    }

    #[test]
    fn restricted_shifts_keep_the_pairs_inside_the_subset_renumbered() {
        let s = LooShifts {
            n_out: 2,
            pairs: vec![(0, 1), (0, 2), (2, 0), (2, 4), (3, 4)],
            delta: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0],
        };
        let r = s.restrict(&[0, 2, 4], 5);
        assert_eq!(r.n_out, 2);
        assert_eq!(r.pairs, vec![(0, 1), (1, 0), (1, 2)]);
        assert_eq!(r.delta, vec![3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        assert_eq!(s.restrict(&[0, 1, 2, 3, 4], 5), s);
    }

    #[test]
    fn closed_form_residuals_equal_refits_without_each_sample() {
        let (x, y) = inputs(25);
        let r = corr(&x, 0.4);
        let spectrum = Spectrum::new(&r).unwrap();
        let crit = spectrum.criterion(std::slice::from_ref(&y), None).unwrap();
        for eta in [1e-3, 0.1, 2.0] {
            let brute: f64 = (0..x.len())
                .map(|i| {
                    let train: Vec<usize> = (0..x.len()).filter(|&j| j != i).collect();
                    (y[i] - predict(&r, eta, &train, &y, i)).powi(2)
                })
                .sum();
            let cv = crit.sse(eta);
            assert!(
                (cv - brute).abs() < 1e-8 * brute,
                "η {eta}: {cv} vs {brute}"
            );
        }
    }

    #[test]
    fn calibrated_sills_equal_the_mean_standardised_squared_refit_residual() {
        // ĉ = (1/N) Σ e_i² / v_i, with v_i the Kriging variance (unit sill, nugget η
        // included) of sample i predicted from the others by the bordered system:
        // v_i = 1 + η − w'r − λ.
        let (x, y) = inputs(25);
        let r = corr(&x, 0.4);
        let spectrum = Spectrum::new(&r).unwrap();
        let y2: Vec<f64> = y.iter().map(|v| 3.0 * v * v).collect();
        let crit = spectrum.criterion(&[y.clone(), y2.clone()], None).unwrap();
        let n = x.len();
        for eta in [1e-3, 0.1, 2.0] {
            let sills = crit.calibrated_sills(eta).unwrap();
            for (out, yv) in [&y, &y2].into_iter().enumerate() {
                let brute: f64 = (0..n)
                    .map(|i| {
                        let train: Vec<usize> = (0..n).filter(|&j| j != i).collect();
                        let m = train.len();
                        let a = Mat::from_fn(m + 1, m + 1, |p, q| match (p < m, q < m) {
                            (true, true) => {
                                r[(train[p], train[q])] + if p == q { eta } else { 0.0 }
                            }
                            (false, false) => 0.0,
                            _ => 1.0,
                        });
                        let b = Mat::from_fn(
                            m + 1,
                            1,
                            |p, _| {
                                if p < m {
                                    r[(train[p], i)]
                                } else {
                                    1.0
                                }
                            },
                        );
                        let w = a.partial_piv_lu().solve(&b);
                        let pred: f64 = (0..m).map(|p| w[(p, 0)] * yv[train[p]]).sum();
                        let wr: f64 = (0..m).map(|p| w[(p, 0)] * b[(p, 0)]).sum();
                        let v = 1.0 + eta - wr - w[(m, 0)];
                        (yv[i] - pred).powi(2) / v
                    })
                    .sum::<f64>()
                    / n as f64;
                let c = sills[out];
                assert!((c - brute).abs() < 1e-8 * brute, "η {eta}: {c} vs {brute}");
            }
        }
    }

    #[test]
    fn smoothing_aware_residuals_equal_refits_on_the_segment_smoothed_without_the_sample() {
        // One segment sampled at `x` (the input is the time): training values are the
        // Savitzky–Golay smoothing of raw values; leaving sample i out smooths the others
        // again without it, and its residual is against its own smoothed value.
        let (x, raw) = inputs(30);
        let sg = SavGol {
            window: 5,
            order: 2,
        };
        let y = sg.smooth(&x, &raw).unwrap();
        let r = corr(&x, 0.3);
        let mut shifts = LooShifts {
            n_out: 1,
            ..Default::default()
        };
        let mut brute_y: Vec<Vec<f64>> = Vec::new();
        for i in 0..x.len() {
            let keep: Vec<usize> = (0..x.len()).filter(|&j| j != i).collect();
            let t: Vec<f64> = keep.iter().map(|&j| x[j]).collect();
            let v: Vec<f64> = keep.iter().map(|&j| raw[j]).collect();
            let s = sg.smooth(&t, &v).unwrap();
            let mut yi = y.clone();
            for (k, &j) in keep.iter().enumerate() {
                yi[j] = s[k];
                if (s[k] - y[j]).abs() > 0.0 {
                    shifts.pairs.push((i as u32, j as u32));
                    shifts.delta.push(s[k] - y[j]);
                }
            }
            brute_y.push(yi);
        }
        let spectrum = Spectrum::new(&r).unwrap();
        let crit = spectrum
            .criterion(std::slice::from_ref(&y), Some(&shifts))
            .unwrap();
        let plain = spectrum.criterion(std::slice::from_ref(&y), None).unwrap();
        for eta in [1e-4, 1e-2, 0.5] {
            let brute: f64 = (0..x.len())
                .map(|i| {
                    let train: Vec<usize> = (0..x.len()).filter(|&j| j != i).collect();
                    (y[i] - predict(&r, eta, &train, &brute_y[i], i)).powi(2)
                })
                .sum();
            let cv = crit.sse(eta);
            assert!(
                (cv - brute).abs() < 1e-8 * brute,
                "η {eta}: {cv} vs {brute}"
            );
            // The plain residuals let the left-out value back in through the smoothing.
            assert!(plain.sse(eta) < cv);
        }
        // The search returns a ratio no worse than any grid point.
        let (eta, best) = crit.best();
        assert!((best - crit.sse(eta)).abs() <= 1e-12 * best);
        let mut l = LOO_MIN_LOG10_RATIO;
        while l <= LOO_MAX_LOG10_RATIO {
            assert!(best <= crit.sse(10f64.powf(l)));
            l += 0.5;
        }
    }
}
