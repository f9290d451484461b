//! Variogram models, the empirical semivariogram, and its least-squares fit (seed paper,
//! Eqs. 2–3 and steps 2–3 of its Kriging algorithm).
//!
//! **Model.** With inputs scaled to `[0, 1]` by their training range and per-dimension
//! ranges `a_d` (geometric anisotropy: rpm and seconds have different units and scales),
//! the correlation between two points a lag `Δ` apart is the separable product
//!
//! ```text
//! ρ(Δ) = Π_d ρ_m(|Δ_d| / a_d),
//! ρ_sph(h) = 1 − 1.5 h + 0.5 h³ (h < 1; 0 beyond),  ρ_exp(h) = e^{−3h},  ρ_gau(h) = e^{−3h²}
//! ```
//! (`a_d` is the practical range: ρ ≈ 0.05 there), and the semivariogram is
//! `γ(Δ) = c₀ + c (1 − ρ(Δ))` for `Δ ≠ 0`, `γ(0) = 0`, with nugget `c₀` and partial sill
//! `c`; the covariance is `Cov(Δ) = σ²_max − γ(Δ)` (Eq. 3). For the Gaussian model the
//! product equals the isotropic form of the paper in the scaled metric
//! `h² = Σ_d (Δ_d/a_d)²`; for the spherical and exponential models the product is the
//! tensor form, a valid covariance in every dimension that coincides with the paper's form
//! along each axis. The product form also makes prediction cheap (see [`super`]).
//!
//! **Empirical semivariogram.** For pairs `(i, j)`, `γ̂ = ½ (f_i − f_j)²` (Eq. 2), pooled over
//! the outputs of a group after dividing each by its variance, and averaged in bins of the
//! lag vector: per dimension one bin for zero lag (the same rpm, say) and `n_bins` bins at
//! the quantiles of the non-zero lags, so that short time lags, where the transients live,
//! are resolved as finely as long ones. Every bin records its mean lag vector and its pair
//! count. Above `max_pairs` pairs a seeded random subset is used.
//!
//! **Fit.** Weighted least squares `min Σ_b n_b (γ̂_b − c₀ − c(1 − ρ(Δ̄_b)))²` with
//! `c₀, c ≥ 0`: for given ranges the problem is linear in `(c₀, c)` and solved in closed
//! form; the ranges are found by a grid over `log a_d` in `[0.01, 3]` followed by a compass
//! search (step halved down to 1e-6 in `log a`). Every candidate model is fitted and the
//! lowest weighted residual wins.

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// A one-dimensional correlation family with unit practical range.
pub trait Variogram {
    /// Correlation `ρ(h)` at scaled lag `h ≥ 0` (`ρ(0) = 1`).
    fn rho(&self, h: f64) -> f64;
    /// Unit-sill, zero-nugget semivariogram `γ(h) = 1 − ρ(h)`.
    fn gamma(&self, h: f64) -> f64 {
        1.0 - self.rho(h)
    }
}

/// Spherical model.
#[derive(Debug, Clone, Copy)]
pub struct Spherical;
/// Exponential model.
#[derive(Debug, Clone, Copy)]
pub struct Exponential;
/// Gaussian model.
#[derive(Debug, Clone, Copy)]
pub struct Gaussian;

impl Variogram for Spherical {
    fn rho(&self, h: f64) -> f64 {
        if h >= 1.0 {
            0.0
        } else {
            1.0 - 1.5 * h + 0.5 * h * h * h
        }
    }
}

impl Variogram for Exponential {
    fn rho(&self, h: f64) -> f64 {
        (-3.0 * h).exp()
    }
}

impl Variogram for Gaussian {
    fn rho(&self, h: f64) -> f64 {
        (-3.0 * h * h).exp()
    }
}

/// The variogram families on offer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Model {
    /// [`Spherical`].
    Spherical,
    /// [`Exponential`].
    Exponential,
    /// [`Gaussian`].
    Gaussian,
}

impl Model {
    /// All models.
    pub const ALL: [Model; 3] = [Model::Spherical, Model::Exponential, Model::Gaussian];

    /// `ρ_m(h)` of this family.
    pub fn rho(self, h: f64) -> f64 {
        match self {
            Model::Spherical => Spherical.rho(h),
            Model::Exponential => Exponential.rho(h),
            Model::Gaussian => Gaussian.rho(h),
        }
    }
}

/// A fitted anisotropic variogram (unit-free: the sill scales with each output).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fitted {
    /// Family.
    pub model: Model,
    /// Practical range per scaled input dimension.
    pub ranges: Vec<f64>,
    /// Nugget of the pooled, variance-normalised semivariogram.
    pub nugget: f64,
    /// Partial sill of the pooled, variance-normalised semivariogram.
    pub sill: f64,
    /// Weighted residual sum of squares of the fit.
    pub wsse: f64,
}

impl Fitted {
    /// Nugget-to-sill ratio `η = c₀ / c`.
    pub fn nugget_ratio(&self) -> f64 {
        if self.sill > 0.0 {
            self.nugget / self.sill
        } else {
            f64::INFINITY
        }
    }

    /// Correlation `ρ(Δ)` for a scaled lag vector.
    pub fn correlation(&self, lag: &[f64]) -> f64 {
        lag.iter()
            .zip(&self.ranges)
            .map(|(l, a)| self.model.rho(l.abs() / a))
            .product()
    }

    /// `γ(Δ)` of the pooled, normalised fit (0 at zero lag).
    pub fn gamma(&self, lag: &[f64]) -> f64 {
        if lag.iter().all(|l| l.abs() == 0.0) {
            0.0
        } else {
            self.nugget + self.sill * (1.0 - self.correlation(lag))
        }
    }
}

/// Binned empirical semivariogram.
#[derive(Debug, Clone)]
pub struct Empirical {
    /// Input dimensions.
    pub dims: usize,
    /// Mean lag vector of each non-empty bin (`dims` values per bin).
    pub lag: Vec<f64>,
    /// Mean semivariance of each bin.
    pub gamma: Vec<f64>,
    /// Pairs in each bin.
    pub pairs: Vec<u64>,
}

/// Settings of the empirical semivariogram.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmpiricalParams {
    /// Quantile bins per dimension (plus one zero-lag bin).
    pub n_bins: usize,
    /// Largest number of pairs used (a seeded random subset above it).
    pub max_pairs: usize,
    /// Seed of the pair subset.
    pub seed: u64,
}

impl Default for EmpiricalParams {
    fn default() -> Self {
        EmpiricalParams {
            n_bins: 8,
            max_pairs: 400_000,
            seed: 0x5eed,
        }
    }
}

/// Pooled empirical semivariogram of `outputs` (each of length `n`, already divided by its
/// standard deviation) at scaled inputs `x` (`n × dims`, row-major).
pub fn empirical(x: &[f64], dims: usize, outputs: &[Vec<f64>], p: &EmpiricalParams) -> Empirical {
    let n = x.len().checked_div(dims).unwrap_or(0);
    let total_pairs = n * n.saturating_sub(1) / 2;
    let pairs: Vec<(usize, usize)> = if total_pairs <= p.max_pairs {
        (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .collect()
    } else {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(p.seed);
        (0..p.max_pairs)
            .map(|_| loop {
                let i = rng.gen_range(0..n);
                let j = rng.gen_range(0..n);
                if i != j {
                    break (i.min(j), i.max(j));
                }
            })
            .collect()
    };
    // Quantile edges of the non-zero lags per dimension.
    let zero_tol = 1e-12;
    let mut edges: Vec<Vec<f64>> = Vec::with_capacity(dims);
    for d in 0..dims {
        let mut lags: Vec<f64> = pairs
            .iter()
            .map(|&(i, j)| (x[i * dims + d] - x[j * dims + d]).abs())
            .filter(|l| *l > zero_tol)
            .collect();
        // The order statistics at the quantile positions, found by successive selection
        // (each in the part above the previous one): the values a full sort would give, in
        // O(pairs) instead of O(pairs log pairs).
        let mut e: Vec<f64> = Vec::with_capacity(p.n_bins.saturating_sub(1));
        let mut done = 0usize;
        for q in 1..p.n_bins {
            let k = q * lags.len() / p.n_bins;
            if k >= lags.len() {
                break;
            }
            let (_, v, _) = lags[done..].select_nth_unstable_by(k - done, f64::total_cmp);
            e.push(*v);
            done = k;
        }
        edges.push(e);
    }
    let per = p.n_bins + 1;
    let n_cells = per.pow(dims as u32);
    let mut sum_g = vec![0.0; n_cells];
    let mut sum_lag = vec![0.0; n_cells * dims];
    let mut count = vec![0u64; n_cells];
    let n_out = outputs.len().max(1) as f64;
    for &(i, j) in &pairs {
        let mut b = 0usize;
        for (d, e) in edges.iter().enumerate() {
            let l = (x[i * dims + d] - x[j * dims + d]).abs();
            let k = if l <= zero_tol {
                0
            } else {
                1 + e.partition_point(|v| *v < l)
            };
            b = b * per + k;
        }
        let g: f64 = outputs
            .iter()
            .map(|y| 0.5 * (y[i] - y[j]).powi(2))
            .sum::<f64>()
            / n_out;
        sum_g[b] += g;
        count[b] += 1;
        for d in 0..dims {
            sum_lag[b * dims + d] += (x[i * dims + d] - x[j * dims + d]).abs();
        }
    }
    let mut out = Empirical {
        dims,
        lag: Vec::new(),
        gamma: Vec::new(),
        pairs: Vec::new(),
    };
    for b in 0..n_cells {
        // The all-zero-lag bin carries pure nugget information; keep it out of the fit.
        if count[b] == 0 || b == 0 {
            continue;
        }
        let c = count[b] as f64;
        out.lag.extend((0..dims).map(|d| sum_lag[b * dims + d] / c));
        out.gamma.push(sum_g[b] / c);
        out.pairs.push(count[b]);
    }
    out
}

/// Fit every model in `models` to `emp` and return the best (lowest weighted residual).
/// `None` when the semivariogram has no bins (fewer than two distinct inputs).
pub fn fit(emp: &Empirical, models: &[Model]) -> Option<Fitted> {
    fit_each(emp, models)
        .into_iter()
        .min_by(|a, b| a.wsse.total_cmp(&b.wsse))
}

/// The least-squares fit of every model in `models` to `emp`, in that order (empty when
/// the semivariogram has no bins).
pub fn fit_each(emp: &Empirical, models: &[Model]) -> Vec<Fitted> {
    if emp.gamma.is_empty() {
        return Vec::new();
    }
    models.iter().map(|&m| fit_model(emp, m)).collect()
}

/// Weighted least squares for `(c₀, c)` given the correlation of every bin.
fn linear_part(emp: &Empirical, rho: &[f64]) -> (f64, f64, f64) {
    // Regressors: 1 (nugget) and g_b = 1 − ρ_b (partial sill).
    let (mut s11, mut s1g, mut sgg, mut s1y, mut sgy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for ((&y, &w), &r) in emp.gamma.iter().zip(&emp.pairs).zip(rho) {
        let w = w as f64;
        let g = 1.0 - r;
        s11 += w;
        s1g += w * g;
        sgg += w * g * g;
        s1y += w * y;
        sgy += w * g * y;
    }
    let det = s11 * sgg - s1g * s1g;
    let (mut c0, mut c) = if det > 1e-14 * s11 * sgg.max(1e-300) {
        ((sgg * s1y - s1g * sgy) / det, (s11 * sgy - s1g * s1y) / det)
    } else {
        (s1y / s11, 0.0)
    };
    if c0 < 0.0 {
        c0 = 0.0;
        c = if sgg > 0.0 { (sgy / sgg).max(0.0) } else { 0.0 };
    }
    if c < 0.0 {
        c = 0.0;
        c0 = (s1y / s11).max(0.0);
    }
    let wsse = emp
        .gamma
        .iter()
        .zip(&emp.pairs)
        .zip(rho)
        .map(|((&y, &w), &r)| w as f64 * (y - c0 - c * (1.0 - r)).powi(2))
        .sum();
    (c0, c, wsse)
}

fn evaluate(emp: &Empirical, model: Model, log_a: &[f64]) -> Fitted {
    let d = emp.dims;
    let ranges: Vec<f64> = log_a.iter().map(|v| v.exp()).collect();
    let rho: Vec<f64> = (0..emp.gamma.len())
        .map(|b| {
            (0..d)
                .map(|k| model.rho(emp.lag[b * d + k] / ranges[k]))
                .product()
        })
        .collect();
    let (nugget, sill, wsse) = linear_part(emp, &rho);
    Fitted {
        model,
        ranges,
        nugget,
        sill,
        wsse,
    }
}

fn fit_model(emp: &Empirical, model: Model) -> Fitted {
    let d = emp.dims;
    let (lo, hi) = (0.01f64.ln(), 3.0f64.ln());
    let grid = if d <= 2 { 13 } else { 9 };
    let values: Vec<f64> = (0..grid)
        .map(|g| lo + (hi - lo) * g as f64 / (grid - 1) as f64)
        .collect();
    let mut best = evaluate(emp, model, &vec![values[grid / 2]; d]);
    let mut best_log: Vec<f64> = vec![values[grid / 2]; d];
    let mut idx = vec![0usize; d];
    loop {
        let log_a: Vec<f64> = idx.iter().map(|&i| values[i]).collect();
        let f = evaluate(emp, model, &log_a);
        if f.wsse < best.wsse {
            best = f;
            best_log = log_a;
        }
        // Odometer over the grid.
        let mut k = 0;
        while k < d {
            idx[k] += 1;
            if idx[k] < grid {
                break;
            }
            idx[k] = 0;
            k += 1;
        }
        if k == d {
            break;
        }
    }
    let mut step = (hi - lo) / (grid - 1) as f64;
    while step > 1e-6 {
        let mut improved = false;
        for k in 0..d {
            for s in [-step, step] {
                let mut trial = best_log.clone();
                trial[k] = (trial[k] + s).clamp(lo - 2.0, hi + 1.0);
                let f = evaluate(emp, model, &trial);
                if f.wsse < best.wsse {
                    best = f;
                    best_log = trial;
                    improved = true;
                }
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_have_unit_correlation_at_zero_and_practical_range() {
        for m in Model::ALL {
            assert!((m.rho(0.0) - 1.0).abs() < 1e-15);
        }
        assert!(Spherical.rho(1.0).abs() < 1e-15);
        // Practical range: e^{-3} ≈ 0.0498 at h = 1.
        assert!((Exponential.rho(1.0) - (-3.0f64).exp()).abs() < 1e-15);
        assert!((Gaussian.rho(1.0) - (-3.0f64).exp()).abs() < 1e-15);
        assert!((Spherical.gamma(0.5) - (0.75 - 0.0625)).abs() < 1e-15);
    }

    #[test]
    fn fit_recovers_a_known_variogram_from_its_own_values() {
        // Bins laid on a grid with γ taken from a known exponential model: the fit must
        // return its parameters (nugget 0.1, sill 0.9, ranges 0.3 and 0.05).
        let truth = Fitted {
            model: Model::Exponential,
            ranges: vec![0.3, 0.05],
            nugget: 0.1,
            sill: 0.9,
            wsse: 0.0,
        };
        let mut emp = Empirical {
            dims: 2,
            lag: vec![],
            gamma: vec![],
            pairs: vec![],
        };
        for i in 0..12 {
            for j in 0..12 {
                if i + j == 0 {
                    continue;
                }
                let lag = [0.05 * i as f64, 0.01 * j as f64];
                emp.lag.extend(lag);
                emp.gamma.push(truth.gamma(&lag));
                emp.pairs.push(10);
            }
        }
        let f = fit(&emp, &Model::ALL).unwrap();
        assert_eq!(f.model, Model::Exponential);
        assert!((f.nugget - 0.1).abs() < 1e-3, "{f:?}");
        assert!((f.sill - 0.9).abs() < 1e-3, "{f:?}");
        assert!((f.ranges[0] / 0.3 - 1.0).abs() < 0.03, "{f:?}");
        assert!((f.ranges[1] / 0.05 - 1.0).abs() < 0.03, "{f:?}");
    }

    #[test]
    fn empirical_semivariance_of_a_step_is_half_the_squared_jump() {
        // Two clusters with values 0 and 2: across-cluster pairs have γ̂ = ½·2² = 2.
        let x = vec![0.0, 0.0, 1.0, 1.0];
        let y = vec![vec![0.0, 0.0, 2.0, 2.0]];
        let e = empirical(
            &x,
            1,
            &y,
            &EmpiricalParams {
                n_bins: 2,
                ..Default::default()
            },
        );
        assert_eq!(e.gamma.len(), 1);
        assert!((e.gamma[0] - 2.0).abs() < 1e-15);
        assert_eq!(e.pairs[0], 4);
    }
}
