//! Low-rank ordinary Kriging for large training sets: the deterministic-training-conditional
//! (DTC) approximation of J. Quiñonero-Candela & C. E. Rasmussen, *A unifying view of sparse
//! approximate Gaussian process regression*, JMLR 6 (2005) 1939, §5, with the constant mean
//! of ordinary Kriging estimated by generalised least squares under the approximate
//! covariance.
//!
//! **Equations** (unit sill, nugget ratio `η`). Pick `m` basis ("inducing") samples among
//! the `N` training samples; `K_mm = ρ(x_b, x_b)` (plus a jitter `δ` on the diagonal,
//! floored at [`MIN_NUGGET_RATIO`](super::MIN_NUGGET_RATIO) and raised tenfold if its
//! Cholesky factor `L_m` fails) and `K_mn = ρ(x_b, x_i)`. The training covariance is
//! replaced by `Q = K_nm K_mm⁻¹ K_mn + η I = V'V + η I` with `V = L_m⁻¹ K_mn` (`m × N`).
//! With `B = η I + V V'` (`m × m`, Cholesky `L_B`), Woodbury gives
//! `Q⁻¹ = (I − V' B⁻¹ V) / η`, and with `v₁ = V 1`, `v_f = V f`:
//!
//! ```text
//! 1'Q⁻¹1 = (N − v₁'B⁻¹v₁) / η,      μ = (Σf − v₁'B⁻¹v_f) / (η · 1'Q⁻¹1),
//! α_m = L_m⁻ᵀ B⁻¹ (v_f − μ v₁),      f̂(x) = μ + k_m(x)' α_m,
//! σ²(x) = c [1 − k'K_mm⁻¹k + η k'A⁻¹k + (1 − s'A⁻¹k)² / 1'Q⁻¹1],
//! ```
//!
//! where `k = ρ(x_b, x)`, `A = η K_mm + K_mn K_nm = L_m B L_m'` and `s = K_mn 1`, so
//! `A⁻¹s = L_m⁻ᵀ B⁻¹ v₁` is stored where the exact model stores `K⁻¹1`. The estimate is
//! a sum over the `m` basis samples only, so the line index and every prediction path of
//! the exact model apply unchanged. With `m = N` (every sample a basis sample) and `δ → 0`
//! the equations are the exact ones (`Q = K`), which the tests check.
//!
//! **Cost.** `V` and `B` are accumulated over chunks of training rows (in parallel), never
//! stored whole: `N m²` flops for `V`, `N m²` for the lower triangle of `V V'`, `N m d`
//! kernel evaluations, and `O(m² + chunk · m)` memory. At `N = 100,000`, `m = 2,000`:
//! about `8·10¹¹` flops and 0.1 GB beside the training data.
//!
//! **Basis** ([`basis_rows`]). Every `⌈n_distinct / m⌉`-th distinct training input, plus
//! every input repeated at least `⌈N / m⌉` times: the rows are in time order within
//! segments, so each constant-rpm segment keeps evenly spaced basis samples (on scattered
//! inputs the stride is as good as a random subset), and the transport fields' settled
//! inputs `(rpm, 0, 0)`, which every sample past 3 τ_s of a segment shares, are always in
//! it. The rank is chosen by cross-validation against the exact solve
//! (`docs/solver-choice.md`).

use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{matmul as tri_matmul, BlockStructure};
use faer::linalg::solvers::{Llt, Solve};
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Accum, Mat, Par};
use rayon::prelude::*;

use super::factor::{correlation_of_rows, distinct_rows, escalating, rho_between, try_llt};
use super::variogram::Fitted;
use super::MIN_NUGGET_RATIO;
use crate::error::{Result, RomError};

/// Training rows per chunk of the accumulation.
const CHUNK: usize = 1024;

/// The DTC factors: `L_m` (Cholesky of `K_mm + δ I`), `L_B` (Cholesky of
/// `B = η I + V V'`) and `η`.
#[derive(Debug, Clone)]
pub(super) struct LowRank {
    lm: Llt<f64>,
    lb: Llt<f64>,
    eta: f64,
}

impl LowRank {
    /// The nugget ratio `η`.
    pub(super) fn eta(&self) -> f64 {
        self.eta
    }

    /// `k'K_mm⁻¹k − η k'A⁻¹k` for the basis correlations `k` (length `m`).
    pub(super) fn quad(&self, k: &[f64]) -> f64 {
        let mut u = Mat::from_fn(k.len(), 1, |i, _| k[i]);
        solve_lower_triangular_in_place(self.lm.L(), u.as_mut(), Par::Seq);
        let mut w = u.clone();
        solve_lower_triangular_in_place(self.lb.L(), w.as_mut(), Par::Seq);
        let uu: f64 = (0..k.len()).map(|i| u[(i, 0)].powi(2)).sum();
        let ww: f64 = (0..k.len()).map(|i| w[(i, 0)].powi(2)).sum();
        uu - self.eta * ww
    }

    /// `A⁻¹ R = L_m⁻ᵀ B⁻¹ L_m⁻¹ R` for `m`-row right-hand sides.
    pub(super) fn apply_inverse(&self, rhs: &Mat<f64>) -> Mat<f64> {
        let mut x = rhs.clone();
        solve_lower_triangular_in_place(self.lm.L(), x.as_mut(), Par::Seq);
        let mut y = self.lb.solve(&x);
        solve_upper_triangular_in_place(self.lm.L().transpose(), y.as_mut(), Par::Seq);
        y
    }

    /// `L_m⁻ᵀ z` in place.
    fn back(&self, z: &mut Mat<f64>) {
        solve_upper_triangular_in_place(self.lm.L().transpose(), z.as_mut(), Par::Seq);
    }
}

/// A fitted low-rank system (module docs).
#[derive(Debug)]
pub(super) struct LowRankFit {
    pub factor: LowRank,
    /// `A⁻¹ s` (length `m`): its dot with `k` is the sum of the simple-Kriging weights.
    pub k1: Vec<f64>,
    /// `1'Q⁻¹1`.
    pub one_k_one: f64,
    /// `α_m`, output-major (`m` per output).
    pub alpha: Vec<f64>,
    /// GLS means.
    pub mean: Vec<f64>,
    /// Maximum-likelihood sills `(f − μ1)'Q⁻¹(f − μ1) / N`.
    pub ml_sill: Vec<f64>,
    /// Nugget ratio used (after any escalation).
    pub eta: f64,
}

/// The basis rows for the scaled training inputs `x` (`n × d`) and rank `m`: among the
/// distinct inputs, in order of first appearance, every `⌈n_distinct / m⌉`-th, plus every
/// input repeated at least `⌈n / m⌉` times (a basis sample stands for that many training
/// samples, so an input that carries as many is its own). Duplicates are left out (they
/// would make `K_mm` singular). Where every distinct input is a basis sample,
/// `K_nm K_mm⁻¹ K_mn = K` and the fit is the exact one.
pub fn basis_rows(x: &[f64], d: usize, m: usize) -> Vec<usize> {
    let n = x.len() / d.max(1);
    let (group, first) = distinct_rows(x, d);
    let mut count = vec![0usize; first.len()];
    for &g in &group {
        count[g as usize] += 1;
    }
    let m = m.clamp(1, n.max(1));
    let stride = first.len().div_ceil(m).max(1);
    let heavy = n.div_ceil(m);
    first
        .iter()
        .zip(&count)
        .enumerate()
        .filter(|(k, (_, &c))| k % stride == 0 || c >= heavy)
        .map(|(_, (&row, _))| row)
        .collect()
}

/// `K_mm`'s Cholesky factor at the basis inputs `xb` (`m × d`), with the jitter escalation.
fn basis_factor(xb: &[f64], d: usize, vg: &Fitted) -> Result<Llt<f64>> {
    let m = xb.len() / d;
    let rows: Vec<usize> = (0..m).collect();
    let kmm = correlation_of_rows(xb, d, vg, &rows, 0.0);
    Ok(
        escalating(MIN_NUGGET_RATIO, "low-rank Kriging basis", |delta| {
            try_llt(&kmm, delta)
        })?
        .0,
    )
}

/// The sums over training chunks: the lower triangle of `V V'`, `V 1` and `V F`.
struct Sums {
    vvt: Mat<f64>,
    v1: Mat<f64>,
    vf: Mat<f64>,
}

fn accumulate(x: &[f64], xb: &[f64], d: usize, vg: &Fitted, lm: &Llt<f64>, ys: &[&[f64]]) -> Sums {
    let n = x.len() / d;
    let m = xb.len() / d;
    let n_out = ys.len();
    let zero = || Sums {
        vvt: Mat::zeros(m, m),
        v1: Mat::zeros(m, 1),
        vf: Mat::zeros(m, n_out),
    };
    let starts: Vec<usize> = (0..n).step_by(CHUNK).collect();
    starts
        .par_iter()
        .fold(zero, |mut acc, &start| {
            let end = (start + CHUNK).min(n);
            let c = end - start;
            let mut v = Mat::from_fn(m, c, |i, j| {
                rho_between(
                    vg,
                    &xb[i * d..i * d + d],
                    &x[(start + j) * d..(start + j) * d + d],
                )
            });
            solve_lower_triangular_in_place(lm.L(), v.as_mut(), Par::Seq);
            tri_matmul(
                acc.vvt.as_mut(),
                BlockStructure::TriangularLower,
                Accum::Add,
                v.as_ref(),
                BlockStructure::Rectangular,
                v.transpose(),
                BlockStructure::Rectangular,
                1.0,
                Par::Seq,
            );
            for i in 0..m {
                acc.v1[(i, 0)] += (0..c).map(|j| v[(i, j)]).sum::<f64>();
            }
            let f = Mat::from_fn(c, n_out, |j, s| ys[s][start + j]);
            matmul(
                acc.vf.as_mut(),
                Accum::Add,
                v.as_ref(),
                f.as_ref(),
                1.0,
                Par::Seq,
            );
            acc
        })
        .reduce(zero, |mut a, b| {
            a.vvt += &b.vvt;
            a.v1 += &b.v1;
            a.vf += &b.vf;
            a
        })
}

/// `L_B` at the lowest nugget ratio from `eta` up for which `η I + V V'` factors.
fn b_factor(vvt: &Mat<f64>, eta: f64) -> Result<(Llt<f64>, f64)> {
    escalating(eta.max(0.0), "low-rank Kriging covariance", |eta| {
        try_llt(vvt, eta)
    })
}

/// The factors alone (a loaded model's first variance query), from the training inputs
/// `x` (`N × d`, scaled) and the basis inputs `xb` (`m × d`, scaled).
pub(super) fn factor(x: &[f64], xb: &[f64], d: usize, vg: &Fitted, eta: f64) -> Result<LowRank> {
    let lm = basis_factor(xb, d, vg)?;
    let sums = accumulate(x, xb, d, vg, &lm, &[]);
    let (lb, eta) = b_factor(&sums.vvt, eta)?;
    Ok(LowRank { lm, lb, eta })
}

/// Fit the outputs `ys` (each of length `N`) at training inputs `x` with basis inputs `xb`
/// (both scaled, row-major, `d` columns) at nugget ratio `eta` (module docs).
pub(super) fn fit(
    x: &[f64],
    xb: &[f64],
    d: usize,
    vg: &Fitted,
    eta: f64,
    ys: &[Vec<f64>],
) -> Result<LowRankFit> {
    let refs: Vec<&[f64]> = ys.iter().map(Vec::as_slice).collect();
    fit_many(x, xb, d, vg, &[(eta, &refs)])?
        .pop()
        .ok_or(RomError::InvalidParameter {
            name: "kriging outputs",
            msg: "no group fitted".into(),
        })
}

/// [`fit`] for several groups of outputs sharing the inputs and the correlation, each
/// with its own nugget ratio: `V V'`, `V 1` and `V F` are summed once for all of them
/// (they do not depend on `η`), then each group factors its own `B = η I + V V'`.
pub(super) fn fit_many(
    x: &[f64],
    xb: &[f64],
    d: usize,
    vg: &Fitted,
    groups: &[(f64, &[&[f64]])],
) -> Result<Vec<LowRankFit>> {
    let n = x.len() / d;
    let m = xb.len() / d;
    let lm = basis_factor(xb, d, vg)?;
    let all: Vec<&[f64]> = groups.iter().flat_map(|g| g.1.iter().copied()).collect();
    let sums = accumulate(x, xb, d, vg, &lm, &all);
    let mut col0 = 0;
    let mut fits = Vec::with_capacity(groups.len());
    for &(eta, ys) in groups {
        let (lb, eta) = b_factor(&sums.vvt, eta)?;
        let z1 = lb.solve(&sums.v1);
        let v1z1: f64 = (0..m).map(|i| sums.v1[(i, 0)] * z1[(i, 0)]).sum();
        let one_k_one = (n as f64 - v1z1) / eta;
        if !(one_k_one.is_finite() && one_k_one > 0.0) {
            return Err(RomError::Singular {
                what: "low-rank Kriging covariance",
                msg: format!("1'Q⁻¹1 = {one_k_one}"),
            });
        }
        let factor = LowRank {
            lm: lm.clone(),
            lb,
            eta,
        };
        let mut k1 = z1.clone();
        factor.back(&mut k1);
        let vf = sums.vf.subcols(col0, ys.len()).to_owned();
        col0 += ys.len();
        let zf = factor.lb.solve(&vf);
        let n_out = ys.len();
        let mut alpha = vec![0.0; m * n_out];
        let mut mean = vec![0.0; n_out];
        let mut ml_sill = vec![0.0; n_out];
        for (s, y) in ys.iter().enumerate() {
            let sum_f: f64 = y.iter().sum();
            let v1zf: f64 = (0..m).map(|i| sums.v1[(i, 0)] * zf[(i, s)]).sum();
            let mu = (sum_f - v1zf) / (eta * one_k_one);
            // B⁻¹ g with g = v_f − μ v₁, from the two solves already made.
            let mut beta = Mat::from_fn(m, 1, |i, _| zf[(i, s)] - mu * z1[(i, 0)]);
            let g_beta: f64 = (0..m)
                .map(|i| (vf[(i, s)] - mu * sums.v1[(i, 0)]) * beta[(i, 0)])
                .sum();
            let resid2: f64 = y.iter().map(|v| (v - mu).powi(2)).sum();
            factor.back(&mut beta);
            for i in 0..m {
                alpha[s * m + i] = beta[(i, 0)];
            }
            if !(mu.is_finite() && g_beta.is_finite()) {
                return Err(RomError::Singular {
                    what: "low-rank Kriging weights",
                    msg: "non-finite solution".into(),
                });
            }
            mean[s] = mu;
            ml_sill[s] = ((resid2 - g_beta) / eta / n as f64).max(0.0);
        }
        fits.push(LowRankFit {
            factor,
            k1: (0..m).map(|i| k1[(i, 0)]).collect(),
            one_k_one,
            alpha,
            mean,
            ml_sill,
            eta,
        });
    }
    Ok(fits)
}
