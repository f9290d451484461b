//! How `K⁻¹` is applied: the exact Cholesky factor of `K = ρ + η I` over every training
//! sample, dense or block-diagonal, or the low-rank (DTC) factors of module `low_rank`.
//!
//! **Blocks.** Every family's `ρ_m(h)` is non-increasing in `h`, and the spherical one is
//! exactly zero from `h = 1` on (the others underflow to zero far out). Sort the distinct
//! values of each scaled input; wherever two neighbours are so far apart that
//! `ρ_m(gap / a_d) = 0`, every sample on one side is uncorrelated with every sample on the
//! other. Labelling each sample by its side of every such gap, in every dimension, splits
//! the samples into groups with `K_ij = 0` exactly between groups, so `K` is block-diagonal
//! under that permutation and its Cholesky factor is the blocks' factors: the same solve,
//! in `Σ n_b³ / 3` flops instead of `N³ / 3`. On the full blender the velocity scores'
//! spherical range in the previous rpm (0.0013 of its span) makes every previous-rpm level
//! its own block. The split is found in `O(N log N)` and needs nothing but the variogram.

use std::collections::HashMap;

use faer::linalg::solvers::{Llt, Solve};
use faer::{Mat, Side};

use super::low_rank::LowRank;
use super::variogram::Fitted;
use super::{MAX_JITTER_RATIO, MIN_NUGGET_RATIO};
use crate::error::{Result, RomError};

/// Most samples the exact solver takes in one dense block (the matrix alone is
/// `8 n²` bytes: 7.2 GB at this size); larger fits must split into blocks or go low-rank.
pub const EXACT_MAX_BLOCK: usize = 30_000;

/// A factorisation of the Kriging system.
#[derive(Debug, Clone)]
pub(super) enum Factor {
    /// Cholesky factor of the whole `K`.
    Dense(Llt<f64>),
    /// Cholesky factors of the diagonal blocks of `K` (rows of each block, its factor).
    Blocks(Vec<(Vec<u32>, Llt<f64>)>),
    /// The low-rank (DTC) factors.
    LowRank(LowRank),
    /// The exact factor through the distinct inputs, where samples repeat an input (see
    /// [`Replicated`]).
    Replicated(Replicated),
}

/// `K = P R_u P' + η I` for samples that repeat inputs: `R_u` the correlation between the
/// `n` distinct inputs, `P` (`N × n`) the indicator of each sample's input, `C = P'P` the
/// counts. With `K_u = R_u + η C⁻¹` (`n × n`, Cholesky factor here), every `b = P b̄ + e`
/// (`b̄` the group means, `P'e = 0`) has
///
/// ```text
/// K⁻¹ b = P C⁻¹ K_u⁻¹ b̄ + e / η,      b' K⁻¹ b = b̄' K_u⁻¹ b̄ + |e|² / η,
/// ```
///
/// since `K P = P (R_u C + η I) = P K_u C` and `K e = η e`. This is the exact solve of
/// the whole system (no approximation) in `n³/3` flops instead of `N³/3`: on the stored
/// full blender the transport inputs, which collapse to `(rpm, 0, 0)` more than 3 τ_s after
/// a change, are 5,413 distinct among 8,009 samples.
#[derive(Debug, Clone)]
pub(super) struct Replicated {
    /// Each sample's distinct input.
    group: Vec<u32>,
    /// Samples per distinct input.
    counts: Vec<f64>,
    /// Cholesky factor of `K_u`.
    inner: Llt<f64>,
    /// The nugget ratio `η` (> 0).
    eta: f64,
}

impl Replicated {
    /// Group means `b̄` of the columns of `rhs` (`n × k`).
    fn means(&self, rhs: &Mat<f64>) -> Mat<f64> {
        let mut m = Mat::<f64>::zeros(self.counts.len(), rhs.ncols());
        for (i, &g) in self.group.iter().enumerate() {
            for j in 0..rhs.ncols() {
                m[(g as usize, j)] += rhs[(i, j)];
            }
        }
        for (g, &c) in self.counts.iter().enumerate() {
            for j in 0..rhs.ncols() {
                m[(g, j)] /= c;
            }
        }
        m
    }

    fn solve(&self, rhs: &Mat<f64>) -> Mat<f64> {
        let mean = self.means(rhs);
        let s = self.inner.solve(&mean);
        Mat::from_fn(rhs.nrows(), rhs.ncols(), |i, j| {
            let g = self.group[i] as usize;
            s[(g, j)] / self.counts[g] + (rhs[(i, j)] - mean[(g, j)]) / self.eta
        })
    }

    /// `r'K⁻¹r = r̄' K_u⁻¹ r̄ + |e|²/η` for `r = P r̄ + e` (`P'P C⁻¹ = I`, and the cross
    /// terms vanish with `P'e = 0`).
    fn quad(&self, r: &[f64]) -> f64 {
        let rm = Mat::from_fn(r.len(), 1, |i, _| r[i]);
        let mean = self.means(&rm);
        let s = self.inner.solve(&mean);
        let inner: f64 = (0..mean.nrows()).map(|g| mean[(g, 0)] * s[(g, 0)]).sum();
        let resid: f64 = r
            .iter()
            .zip(&self.group)
            .map(|(v, &g)| (v - mean[(g as usize, 0)]).powi(2))
            .sum();
        inner + resid / self.eta
    }

    /// Distinct inputs of the factor.
    pub(super) fn n_distinct(&self) -> usize {
        self.counts.len()
    }
}

impl Factor {
    /// `K⁻¹ R` for the columns of `rhs` (exact factors only; the low-rank factor applies its
    /// own inverse, see [`LowRank`]).
    pub(super) fn solve(&self, rhs: &Mat<f64>) -> Mat<f64> {
        match self {
            Factor::Dense(l) => l.solve(rhs),
            Factor::Blocks(blocks) => {
                let mut out = Mat::zeros(rhs.nrows(), rhs.ncols());
                for (rows, l) in blocks {
                    let sub =
                        Mat::from_fn(rows.len(), rhs.ncols(), |i, j| rhs[(rows[i] as usize, j)]);
                    let x = l.solve(&sub);
                    for (i, &r) in rows.iter().enumerate() {
                        for j in 0..rhs.ncols() {
                            out[(r as usize, j)] = x[(i, j)];
                        }
                    }
                }
                out
            }
            Factor::LowRank(lr) => lr.apply_inverse(rhs),
            Factor::Replicated(r) => r.solve(rhs),
        }
    }

    /// The quadratic form of Eq. 5, `r' K⁻¹ r` for the exact factors; for the low-rank one
    /// `r' K_mm⁻¹ r − η r' A⁻¹ r` (module `low_rank`).
    pub(super) fn quad(&self, r: &[f64]) -> f64 {
        match self {
            Factor::LowRank(lr) => lr.quad(r),
            Factor::Replicated(rep) => rep.quad(r),
            _ => {
                let rm = Mat::from_fn(r.len(), 1, |i, _| r[i]);
                let q = self.solve(&rm);
                (0..r.len()).map(|i| r[i] * q[(i, 0)]).sum()
            }
        }
    }
}

/// `ρ(x_i − y_j)` for scaled points `xi`, `yj` (length `d`).
#[inline]
pub(super) fn rho_between(vg: &Fitted, xi: &[f64], yj: &[f64]) -> f64 {
    let mut r = 1.0;
    for ((a, b), range) in xi.iter().zip(yj).zip(&vg.ranges) {
        r *= vg.model.rho((a - b).abs() / range);
        if r == 0.0 {
            break;
        }
    }
    r
}

/// The lower triangle of `ρ + η I` at the rows `rows` of the scaled inputs `x` (`n × d`),
/// by direct evaluation.
pub(super) fn correlation_of_rows(
    x: &[f64],
    d: usize,
    vg: &Fitted,
    rows: &[usize],
    eta: f64,
) -> Mat<f64> {
    let m = rows.len();
    let mut out = Mat::<f64>::zeros(m, m);
    for j in 0..m {
        let xj = &x[rows[j] * d..rows[j] * d + d];
        out[(j, j)] = rho_between(vg, xj, xj) + eta;
        for i in j + 1..m {
            out[(i, j)] = rho_between(vg, &x[rows[i] * d..rows[i] * d + d], xj);
        }
    }
    out
}

/// Groups of rows of the scaled inputs `x` (`n × d`) with exactly zero correlation between
/// groups (module docs), each in ascending order, groups ordered by their first row.
pub(super) fn uncorrelated_blocks(x: &[f64], d: usize, vg: &Fitted) -> Vec<Vec<usize>> {
    let n = x.len() / d.max(1);
    // Per dimension: each row's component (side of every zero-correlation gap).
    let mut label = vec![0u32; n * d];
    for k in 0..d {
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| x[a * d + k].total_cmp(&x[b * d + k]));
        let a = vg.ranges[k];
        let mut comp = 0u32;
        for w in 0..n {
            if w > 0 {
                let gap = x[order[w] * d + k] - x[order[w - 1] * d + k];
                if gap > 0.0 && vg.model.rho(gap / a) == 0.0 {
                    comp += 1;
                }
            }
            label[order[w] * d + k] = comp;
        }
    }
    let mut index: HashMap<&[u32], usize> = HashMap::new();
    let mut blocks: Vec<Vec<usize>> = Vec::new();
    for i in 0..n {
        let key = &label[i * d..i * d + d];
        let b = *index.entry(key).or_insert_with(|| {
            blocks.push(Vec::new());
            blocks.len() - 1
        });
        blocks[b].push(i);
    }
    blocks
}

/// Cholesky factor of a lower-triangle matrix plus `eta` on its diagonal, `None` when it
/// is not numerically positive definite.
pub(super) fn try_llt(rho: &Mat<f64>, eta: f64) -> Option<Llt<f64>> {
    let mut kmat = rho.clone();
    for i in 0..kmat.nrows() {
        kmat[(i, i)] += eta;
    }
    kmat.llt(Side::Lower).ok().filter(|l| {
        l.L()
            .diagonal()
            .column_vector()
            .iter()
            .all(|v| *v > 0.0 && v.is_finite())
    })
}

/// The next nugget ratio of the jitter escalation after `eta` failed, or the error.
fn escalate(eta: f64, what: &'static str) -> Result<f64> {
    if eta < MAX_JITTER_RATIO {
        Ok((eta * 10.0).max(MIN_NUGGET_RATIO))
    } else {
        Err(RomError::Singular {
            what,
            msg: format!("Cholesky failed with nugget ratio {eta:e} (duplicate inputs?)"),
        })
    }
}

/// The jitter escalation: `f(η)` from `eta` up, raised by [`escalate`] until it gives a
/// factor; returns the factor and the ratio used.
pub(super) fn escalating<T>(
    eta: f64,
    what: &'static str,
    mut f: impl FnMut(f64) -> Option<T>,
) -> Result<(T, f64)> {
    let mut eta = eta;
    loop {
        if let Some(t) = f(eta) {
            return Ok((t, eta));
        }
        eta = escalate(eta, what)?;
    }
}

/// The error for a dense exact solve of `n` samples beyond [`EXACT_MAX_BLOCK`]
/// (`what`: the samples, in words).
pub(super) fn check_dense_size(n: usize, what: &str) -> Result<()> {
    if n > EXACT_MAX_BLOCK {
        return Err(RomError::InvalidParameter {
            name: "kriging solver",
            msg: format!(
                "the exact solve of {n} {what} needs a dense {n} × {n} matrix (at most {EXACT_MAX_BLOCK}); use the low-rank solver"
            ),
        });
    }
    Ok(())
}

/// The correlation part of an exact `K = ρ + η I`, built once and factorised at any nugget
/// ratio ([`Correlation::factor`]): the groups of one fit share it.
pub(super) enum Correlation {
    /// Lower triangles of the diagonal blocks (rows of each block, its correlation).
    Blocks(Vec<(Vec<u32>, Mat<f64>)>),
    /// Each sample's distinct input, and the lower triangle of `R_u` between the distinct
    /// inputs (see [`Replicated`]).
    Replicated {
        /// Each sample's distinct input.
        group: Vec<u32>,
        /// `R_u`, lower triangle.
        rho_u: Mat<f64>,
    },
    /// The lower triangle of `ρ` over every sample.
    Dense(Mat<f64>),
}

/// The block-diagonal correlation of the scaled inputs `x` (`n × d`), when the correlation
/// splits them into more than one block ([`uncorrelated_blocks`]); `None` when it does not.
pub(super) fn blocks_of(x: &[f64], d: usize, vg: &Fitted) -> Result<Option<Correlation>> {
    let blocks = uncorrelated_blocks(x, d, vg);
    if blocks.len() < 2 {
        return Ok(None);
    }
    for b in &blocks {
        check_dense_size(b.len(), "samples of one uncorrelated block")?;
    }
    Ok(Some(Correlation::Blocks(
        blocks
            .into_iter()
            .map(|rows| {
                let rho = correlation_of_rows(x, d, vg, &rows, 0.0);
                (rows.into_iter().map(|r| r as u32).collect(), rho)
            })
            .collect(),
    )))
}

/// The correlation through the distinct inputs ([`Replicated`]) when rows of the scaled
/// inputs `x` (`n × d`) repeat; `None` when every row is distinct.
pub(super) fn replicated_of(x: &[f64], d: usize, vg: &Fitted) -> Result<Option<Correlation>> {
    let (group, first) = distinct_rows(x, d);
    if first.len() == group.len() {
        return Ok(None);
    }
    check_dense_size(first.len(), "distinct correlated inputs")?;
    let rho_u = correlation_of_rows(x, d, vg, &first, 0.0);
    Ok(Some(Correlation::Replicated { group, rho_u }))
}

impl Correlation {
    /// The exact factor at nugget ratio `nugget_ratio`, raised tenfold (floored at
    /// [`MIN_NUGGET_RATIO`] once raised; from it where inputs repeat, since `K` is singular
    /// without a nugget there) up to [`MAX_JITTER_RATIO`] until every factor is finite and
    /// positive. Returns the factor and the ratio used.
    pub(super) fn factor(&self, nugget_ratio: f64) -> Result<(Factor, f64)> {
        let what = "Kriging covariance";
        match self {
            Correlation::Dense(rho) => {
                let (l, eta) = escalating(nugget_ratio.max(0.0), what, |eta| try_llt(rho, eta))?;
                Ok((Factor::Dense(l), eta))
            }
            Correlation::Blocks(blocks) => {
                let (factors, eta) = escalating(nugget_ratio.max(0.0), what, |eta| {
                    blocks
                        .iter()
                        .map(|(_, r)| try_llt(r, eta))
                        .collect::<Option<Vec<Llt<f64>>>>()
                })?;
                let parts = blocks
                    .iter()
                    .map(|(rows, _)| rows.clone())
                    .zip(factors)
                    .collect();
                Ok((Factor::Blocks(parts), eta))
            }
            Correlation::Replicated { group, rho_u } => {
                let mut counts = vec![0.0; rho_u.nrows()];
                for &g in group {
                    counts[g as usize] += 1.0;
                }
                let (inner, eta) = escalating(nugget_ratio.max(MIN_NUGGET_RATIO), what, |eta| {
                    let mut k = rho_u.clone();
                    for (g, &c) in counts.iter().enumerate() {
                        k[(g, g)] += eta / c;
                    }
                    try_llt(&k, 0.0)
                })?;
                let rep = Replicated {
                    group: group.clone(),
                    counts,
                    inner,
                    eta,
                };
                Ok((Factor::Replicated(rep), eta))
            }
        }
    }
}

/// The distinct rows of `x` (`n × d`, compared bit for bit): each row's group and the
/// first row of each group, in order of first appearance.
pub(super) fn distinct_rows(x: &[f64], d: usize) -> (Vec<u32>, Vec<usize>) {
    let n = x.len() / d.max(1);
    let mut index: HashMap<Vec<u64>, u32> = HashMap::new();
    let mut group = Vec::with_capacity(n);
    let mut first = Vec::new();
    for i in 0..n {
        let key: Vec<u64> = x[i * d..(i + 1) * d].iter().map(|v| v.to_bits()).collect();
        let g = *index.entry(key).or_insert_with(|| {
            first.push(i);
            (first.len() - 1) as u32
        });
        group.push(g);
    }
    (group, first)
}
