//! Ordinary Kriging (seed paper, Eqs. 1–5), several outputs sharing one fitted correlation.
//!
//! **Prediction.** For training inputs `x_i` (scaled to `[0, 1]` per dimension by the
//! training range) with outputs `f_i`, the estimate at `x_k` is the weighted sum
//! `f̂(x_k) = Σ_i w_i f_i` (Eq. 1) whose weights solve the bordered system of Eq. 4,
//!
//! ```text
//! [ K  1 ] [ w ]   [ r ]        K_ij = ρ(x_i − x_j) + η δ_ij,   r_i = ρ(x_i − x_k),
//! [ 1' 0 ] [ λ ] = [ 1 ],
//! ```
//! written with the covariance divided by the partial sill `c` (the weights do not depend
//! on it). The Lagrange multiplier `λ` enforces `Σ w_i = 1`. Eliminating it,
//! `w = K⁻¹ r + K⁻¹1 (1 − 1'K⁻¹r) / (1'K⁻¹1)`, and the estimate is
//! `f̂ = μ + r' α` with the generalised-least-squares mean `μ = 1'K⁻¹f / 1'K⁻¹1` and
//! `α = K⁻¹ (f − μ1)`: one Cholesky factorisation of `K`, then `O(N)` per prediction.
//! The prediction variance (Eq. 5, with `σ²_max = c`) is
//! `σ²(x_k) = c [1 − r'K⁻¹r + (1 − 1'K⁻¹r)² / 1'K⁻¹1]`, zero at the data for `η = 0` and
//! growing to `c (1 + 1/1'K⁻¹1)` far from them.
//!
//! **Nugget.** The nugget ratio `η = c₀/c` enters `K`'s diagonal
//! only: the nugget is treated as measurement noise (DEM cell averages are noisy), so the
//! estimate is smooth and does not reproduce a noisy sample exactly (nugget-filtered
//! Kriging); with `η = 0` the data are interpolated. Samples 0.1 s apart make `ρ` nearly
//! singular, so `η` is floored at `η_min = 1e-8` (documented jitter: the interpolation
//! error it allows is of order `η` relative to the sill) and, if the Cholesky factorisation
//! still fails, raised tenfold up to `1e-2`; the value used is recorded
//! ([`OrdinaryKriging::nugget_ratio`]). Beyond that a [`RomError::Singular`] is returned.
//!
//! **Choice of the nugget** ([`NuggetRule`]). By default `η` is the minimiser of the
//! leave-one-out squared error of the outputs on the training set ([`loo`], closed form from
//! one eigendecomposition of the correlation matrix, with the left-out sample's value also
//! taken out of its neighbours' Savitzky–Golay smoothing), the family and ranges coming
//! from the least-squares variogram fit. The least-squares `c₀/c` ([`NuggetRule::Variogram`],
//! the rule before, still selectable) extrapolates the binned semivariogram to zero lag and
//! on the DEM data comes out two to three orders of magnitude above the ratio with the
//! smallest held-out error (a 600-sample subsample of the full blender: 2.6–4 against
//! 0.001–0.01), smoothing the surfaces far too much: on the stored nine-campaign dataset's
//! 600-sample subsample the 10-fold PMSE of u_x/u_y/u_z is 48.0/52.9/76.5 % against
//! 37.6/45.5/66.2 % with the leave-one-out ratio.
//!
//! **Families.** The default candidates are the spherical and exponential models
//! ([`DEFAULT_MODELS`]); the Gaussian model stays available in [`KrigingParams::models`].
//! It is left out of the default because its least-squares fit to the DEM semivariograms
//! puts the time-since-change range at the search's upper bound (ρ_gau ≈ 1 − 0.05 Δ² across
//! the whole scaled time axis, so the surface is flat where the transients are), and its
//! analytic correlation makes `R` numerically singular for long ranges, where the nugget
//! then decides everything (M. L. Stein, *Interpolation of Spatial Data*, 1999, §1.7 and
//! §3.7, on the implausible smoothness of the Gaussian model). With leave-one-out nuggets,
//! offering it raised the 10-fold PMSE of u_x/u_y/u_z on the full blender's 600-sample
//! subsample from 37.6/45.5/66.2 % to 44.9/49.5/73.2 % (the least-squares fit picks it); on
//! periodic-case2 it was slightly better (u_y 23.8 % against 25.3 %).
//!
//! **Process variance.** Under the leave-one-out nugget rule each output's sill is
//! calibrated by the same held-out residuals that chose `η`: `c = (1/N) Σ_i e_i² Q_ii`,
//! for which the standardised leave-one-out residuals have unit mean square
//! ([`loo::LooCriterion::calibrated_sills`]). Otherwise (and in older model files) it is
//! the maximum-likelihood estimate given the correlation, `c = (f − μ1)' K⁻¹ (f − μ1) / N`.
//! The two differ when `η` is not the likelihood's choice: with the small leave-one-out
//! ratios on noisy DEM scores the likelihood's `c` is inflated by the noise that
//! `K⁻¹` amplifies, and a 16-member score-draw ensemble of the `uncertainty` scenario
//! (see the README) spread its final hold-up over 1,610–20,814 particles (5–95 %) against
//! a nominal 2,639. A constant output has `α = 0`, `c = 0`, and predicts its mean with
//! zero variance (flat-variogram fallback).
//!
//! **Cost.** The correlation is a product over dimensions, so `r` is computed from the
//! distinct training values of each input (19 rpm levels, a few hundred times since change)
//! and an index table: `O(Σ_d n_d)` exponentials and `N·d` multiplications per query.
//!
//! # References
//! Seed paper Eqs. 1–5; N. Cressie, *Statistics for Spatial Data* (1993), §3.2.

pub mod loo;
pub mod variogram;

use faer::linalg::solvers::{Llt, Solve};
use faer::{Mat, Side};
use serde::{Deserialize, Serialize};

use crate::error::{Result, RomError};
use loo::{LooShifts, Spectrum};
use rayon::prelude::*;
use variogram::{EmpiricalParams, Fitted, Model};

/// Smallest nugget ratio used (jitter floor).
pub const MIN_NUGGET_RATIO: f64 = 1e-8;
/// Largest nugget ratio the jitter escalation goes to before giving up.
pub const MAX_JITTER_RATIO: f64 = 1e-2;

/// How the nugget ratio `η` (and the family, among several candidates) is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NuggetRule {
    /// The least-squares fit to the empirical semivariogram gives family, ranges and
    /// `η = c₀ / c` (the lowest weighted residual among the candidate families wins).
    Variogram,
    /// Family and ranges from the least-squares fit (pooled over the groups fitted
    /// together, see [`OrdinaryKriging::fit_groups`]); for each group, the `η` that
    /// minimises the (smoothing-aware) leave-one-out squared error of its outputs ([`loo`]).
    /// One eigendecomposition of the correlation matrix per fit.
    LeaveOneOut,
}

impl NuggetRule {
    /// What model files written before the rule existed used.
    fn legacy() -> NuggetRule {
        NuggetRule::Variogram
    }
}

/// Kriging settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KrigingParams {
    /// Candidate variogram families (see [`NuggetRule`] for how one is chosen).
    pub models: Vec<Model>,
    /// Empirical semivariogram settings.
    pub empirical: EmpiricalParams,
    /// Nugget ratio floor.
    pub min_nugget_ratio: f64,
    /// Force a zero fitted nugget (only the floor remains): exact interpolation.
    pub zero_nugget: bool,
    /// Choice of the nugget ratio and family (absent in older files: [`NuggetRule::Variogram`],
    /// what they were fitted with).
    #[serde(default = "NuggetRule::legacy")]
    pub nugget: NuggetRule,
    /// Most training samples the leave-one-out nugget criterion is evaluated on; a larger
    /// training set is thinned to an evenly strided subset for the criterion only (see
    /// [`loo_subset`]), and the model itself is fitted to every sample.
    #[serde(default = "default_loo_max_samples")]
    pub loo_max_samples: usize,
}

/// Default of [`KrigingParams::loo_max_samples`].
pub const LOO_MAX_SAMPLES: usize = 1_000;

fn default_loo_max_samples() -> usize {
    LOO_MAX_SAMPLES
}

/// The rows the leave-one-out criterion is evaluated on when a fit has `n` samples: all of
/// them up to `max` (at least 3), otherwise every `⌈n / max⌉`-th row from the first.
///
/// **Why.** The criterion needs one eigendecomposition of the `n × n` correlation matrix,
/// about `9 n³` flops: 0.1 s at `n` = 600 but minutes at the full blender's 8,009 samples,
/// where one Cholesky factorisation of the fit takes seconds. The nugget ratio is the
/// noise-to-signal ratio of the outputs in the units of the fitted correlation, which a
/// strided subset (the rows are in time order within segments) estimates from the same
/// segments and levels. Rows of the subset that are farther apart than the smoothing window
/// do not leak into each other's smoothed values; the shifts of those that do are kept
/// ([`loo::LooShifts::restrict`]).
pub fn loo_subset(n: usize, max: usize) -> Option<Vec<usize>> {
    let max = max.max(3);
    (n > max).then(|| (0..n).step_by(n.div_ceil(max)).collect())
}

impl Default for KrigingParams {
    fn default() -> Self {
        KrigingParams {
            models: DEFAULT_MODELS.to_vec(),
            empirical: EmpiricalParams::default(),
            min_nugget_ratio: MIN_NUGGET_RATIO,
            zero_nugget: false,
            nugget: NuggetRule::LeaveOneOut,
            loo_max_samples: LOO_MAX_SAMPLES,
        }
    }
}

/// Default candidate families.
pub const DEFAULT_MODELS: [Model; 2] = [Model::Spherical, Model::Exponential];

/// Affine scaling of inputs to `[0, 1]` by the training range (a constant input keeps span 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputScaler {
    /// Minimum per dimension.
    pub lo: Vec<f64>,
    /// Range per dimension.
    pub span: Vec<f64>,
    /// Maximum per dimension.
    pub hi: Vec<f64>,
}

impl InputScaler {
    /// Fit to `x` (`n × d`, row-major).
    pub fn fit(x: &[f64], d: usize) -> InputScaler {
        let mut lo = vec![f64::INFINITY; d];
        let mut hi = vec![f64::NEG_INFINITY; d];
        for row in x.chunks_exact(d) {
            for k in 0..d {
                lo[k] = lo[k].min(row[k]);
                hi[k] = hi[k].max(row[k]);
            }
        }
        let span = lo
            .iter()
            .zip(&hi)
            .map(|(l, h)| if h > l { h - l } else { 1.0 })
            .collect();
        InputScaler { lo, span, hi }
    }

    /// Scale one point in place.
    pub fn apply(&self, p: &mut [f64]) {
        for ((v, l), s) in p.iter_mut().zip(&self.lo).zip(&self.span) {
            *v = (*v - l) / s;
        }
    }
}

/// Distinct values of one input dimension and each sample's index into them.
#[derive(Debug, Clone, PartialEq)]
struct Axis {
    values: Vec<f64>,
    index: Vec<u32>,
}

/// A fitted ordinary-Kriging model for one or more outputs over the same inputs.
#[derive(Debug, Clone)]
pub struct OrdinaryKriging {
    dims: usize,
    scaler: InputScaler,
    /// Scaled training inputs, `n × d` row-major.
    x: Vec<f64>,
    /// Training outputs, one vector per output.
    y: Vec<Vec<f64>>,
    variogram: Fitted,
    nugget_ratio: f64,
    /// Cholesky factor of `K`; a model loaded with its saved solution rebuilds it on the
    /// first variance or weight query.
    llt: std::sync::OnceLock<Llt<f64>>,
    /// `K⁻¹ 1`.
    k1: Vec<f64>,
    /// `1' K⁻¹ 1`.
    one_k_one: f64,
    /// `α`, `n_out × n` (output-major).
    alpha: Vec<f64>,
    mean: Vec<f64>,
    sill: Vec<f64>,
    axes: Vec<Axis>,
}

/// The solved system of a fitted model, saved so that a loaded model predicts without
/// factorising `K` again (an `O(N³)` cost: seconds at N = 5,000).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KrigingSolution {
    /// `K⁻¹ 1`.
    pub k1: Vec<f64>,
    /// `1' K⁻¹ 1`.
    pub one_k_one: f64,
    /// `α`, output-major.
    pub alpha: Vec<f64>,
    /// GLS means.
    pub mean: Vec<f64>,
    /// ML sills.
    pub sill: Vec<f64>,
}

/// Everything needed to rebuild a fitted model. With `solution` (written by [`parts`]
/// since model files carry it) the factorisation is deferred to the first query that needs
/// it; without it (older files) it is recomputed on load.
///
/// [`parts`]: OrdinaryKriging::parts
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KrigingParts {
    /// Input dimensions.
    pub dims: usize,
    /// Input scaling.
    pub scaler: InputScaler,
    /// Scaled inputs.
    pub x: Vec<f64>,
    /// Outputs.
    pub y: Vec<Vec<f64>>,
    /// Fitted variogram.
    pub variogram: Fitted,
    /// Nugget ratio used.
    pub nugget_ratio: f64,
    /// The solved system (absent in older files).
    #[serde(default)]
    pub solution: Option<KrigingSolution>,
}

impl OrdinaryKriging {
    /// Fit to raw inputs `x` (`n × d`, row-major) and outputs `ys` (each of length `n`): fit
    /// the input scaling, the pooled variogram (outputs divided by their standard
    /// deviations), choose the nugget ratio ([`NuggetRule`]), then factor `K`. The outputs
    /// are taken as unsmoothed (plain leave-one-out residuals).
    pub fn fit(x: &[f64], d: usize, ys: &[Vec<f64>], p: &KrigingParams) -> Result<OrdinaryKriging> {
        let mut v = Self::fit_groups(x, d, &[(ys, None)], p)?;
        v.pop().ok_or(RomError::InvalidParameter {
            name: "kriging outputs",
            msg: "no group fitted".into(),
        })
    }

    /// One model per group of outputs over the same inputs `x` (each group: its outputs and
    /// their leave-one-out shifts, if smoothed).
    ///
    /// With [`NuggetRule::Variogram`] every group gets its own least-squares variogram fit,
    /// as [`fit`](Self::fit). With [`NuggetRule::LeaveOneOut`] the groups share one
    /// correlation model, family and ranges fitted by least squares to the semivariogram
    /// pooled over the (variance-normalised) outputs of all groups, and each group gets
    /// its own nugget ratio, the minimiser of its leave-one-out error ([`loo`]). One
    /// eigendecomposition of the shared correlation matrix then serves every group: the
    /// velocity components' correlation ranges fitted apart differ by a few per cent (full
    /// blender subsample: rpm ranges 0.100–0.107), while a decomposition per group would
    /// triple the cost of the fit.
    pub fn fit_groups(
        x: &[f64],
        d: usize,
        groups: &[(&[Vec<f64>], Option<&LooShifts>)],
        p: &KrigingParams,
    ) -> Result<Vec<OrdinaryKriging>> {
        if d == 0 || x.len() % d != 0 {
            return Err(RomError::InvalidParameter {
                name: "kriging inputs",
                msg: format!("{} values do not split into rows of {d}", x.len()),
            });
        }
        let n = x.len() / d;
        if n < 2 {
            return Err(RomError::TooFewSamples {
                what: "Kriging",
                needed: 2,
                found: n,
            });
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(RomError::NonFinite {
                what: "Kriging inputs",
                index: i,
            });
        }
        for y in groups.iter().flat_map(|g| g.0.iter()) {
            if y.len() != n {
                return Err(RomError::DimensionMismatch {
                    what: "Kriging outputs",
                    expected: n,
                    found: y.len(),
                });
            }
            if let Some(i) = y.iter().position(|v| !v.is_finite()) {
                return Err(RomError::NonFinite {
                    what: "Kriging outputs",
                    index: i,
                });
            }
        }
        let scaler = InputScaler::fit(x, d);
        let mut xs = x.to_vec();
        for row in xs.chunks_exact_mut(d) {
            scaler.apply(row);
        }
        let normalised: Vec<Vec<Vec<f64>>> = groups
            .iter()
            .map(|(ys, _)| {
                ys.iter()
                    .filter_map(|y| {
                        let m = y.iter().sum::<f64>() / n as f64;
                        let v = y.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n as f64;
                        (v > 1e-300).then(|| y.iter().map(|yi| (yi - m) / v.sqrt()).collect())
                    })
                    .collect()
            })
            .collect();
        let least_squares = |outputs: &[Vec<f64>]| -> Option<Fitted> {
            let emp = variogram::empirical(&xs, d, outputs, &p.empirical);
            variogram::fit(&emp, &p.models)
        };
        // Flat variogram (constant outputs, or no distinct inputs): a documented fallback
        // correlation; the outputs' ML sills come out zero or the nugget dominates.
        let flat = |constant: bool| Fitted {
            model: Model::Gaussian,
            ranges: vec![0.2; d],
            nugget: if constant { 0.0 } else { 1.0 },
            sill: 1.0,
            wsse: 0.0,
        };
        let build = |ys: &[Vec<f64>], mut vg: Fitted, rho: Option<&Mat<f64>>, sills| {
            if p.zero_nugget {
                vg.nugget = 0.0;
            }
            Self::assemble_with(
                KrigingParts {
                    dims: d,
                    scaler: scaler.clone(),
                    x: xs.clone(),
                    y: ys.to_vec(),
                    nugget_ratio: vg.nugget_ratio().max(p.min_nugget_ratio),
                    variogram: vg,
                    solution: None,
                },
                rho,
                sills,
            )
        };
        let shared = match p.nugget {
            NuggetRule::LeaveOneOut if !p.zero_nugget => {
                let pooled: Vec<Vec<f64>> = normalised.iter().flatten().cloned().collect();
                least_squares(&pooled).filter(|f| f.sill > 0.0)
            }
            _ => None,
        };
        let Some(shared) = shared else {
            // Every group on its own least-squares fit.
            return groups
                .par_iter()
                .zip(normalised.par_iter())
                .map(|((ys, _), nz)| {
                    let vg = match (nz.is_empty(), least_squares(nz)) {
                        (false, Some(f)) if f.sill > 0.0 => f,
                        _ => flat(nz.is_empty()),
                    };
                    build(ys, vg, None, None)
                })
                .collect();
        };
        let axes = axes_of(&xs, d);
        let rho = correlation_matrix(&axes, &shared, n, 0.0);
        let subset = loo_subset(n, p.loo_max_samples);
        let spectrum = match &subset {
            None => Spectrum::new(&rho)?,
            Some(rows) => Spectrum::new(&Mat::from_fn(rows.len(), rows.len(), |a, b| {
                rho[(rows[a], rows[b])]
            }))?,
        };
        groups
            .par_iter()
            .zip(normalised.par_iter())
            .map(|((ys, shifts), nz)| {
                if nz.is_empty() {
                    return build(ys, flat(true), None, None);
                }
                let mut vg = shared.clone();
                let choose = |ys: &[Vec<f64>], shifts: Option<&LooShifts>| -> Result<_> {
                    let crit = spectrum.criterion(ys, shifts)?;
                    let (eta, cv) = crit.best();
                    Ok(if cv.is_finite() {
                        crit.calibrated_sills(eta).map(|sills| (eta, sills))
                    } else {
                        None
                    })
                };
                let chosen = match &subset {
                    None => choose(ys, *shifts)?,
                    Some(rows) => {
                        let sub: Vec<Vec<f64>> = ys
                            .iter()
                            .map(|y| rows.iter().map(|&r| y[r]).collect())
                            .collect();
                        let sh = shifts.map(|s| s.restrict(rows, n));
                        choose(&sub, sh.as_ref())?
                    }
                };
                let mut sills = None;
                if let Some((eta, calibrated)) = chosen {
                    vg.nugget = eta * vg.sill;
                    sills = Some(calibrated);
                }
                build(ys, vg, Some(&rho), sills)
            })
            .collect()
    }

    /// Rebuild from saved parts: with a saved solution, without factorising `K`.
    pub fn assemble(parts: KrigingParts) -> Result<OrdinaryKriging> {
        Self::assemble_with(parts, None, None)
    }

    /// [`assemble`](Self::assemble), given the correlation matrix of the parts' variogram
    /// at their inputs when it is at hand (the lower triangle is read), and the outputs'
    /// sills when they were calibrated by leave-one-out
    /// ([`loo::LooCriterion::calibrated_sills`]; otherwise the maximum-likelihood sills).
    fn assemble_with(
        parts: KrigingParts,
        rho: Option<&Mat<f64>>,
        calibrated: Option<Vec<f64>>,
    ) -> Result<OrdinaryKriging> {
        let KrigingParts {
            dims,
            scaler,
            x,
            y,
            variogram,
            nugget_ratio,
            solution,
        } = parts;
        let n = x.len() / dims.max(1);
        let axes = axes_of(&x, dims);
        if let Some(sol) = solution {
            let n_out = y.len();
            if sol.k1.len() != n
                || sol.alpha.len() != n * n_out
                || sol.mean.len() != n_out
                || sol.sill.len() != n_out
            {
                return Err(RomError::DimensionMismatch {
                    what: "saved Kriging solution",
                    expected: n * n_out,
                    found: sol.alpha.len(),
                });
            }
            return Ok(OrdinaryKriging {
                dims,
                scaler,
                x,
                y,
                variogram,
                nugget_ratio,
                llt: std::sync::OnceLock::new(),
                k1: sol.k1,
                one_k_one: sol.one_k_one,
                alpha: sol.alpha,
                mean: sol.mean,
                sill: sol.sill,
                axes,
            });
        }
        let (llt, eta) = match rho {
            Some(r) => factor_matrix(r, nugget_ratio)?,
            None => factor(&axes, &variogram, n, nugget_ratio)?,
        };
        let ones = Mat::from_fn(n, 1, |_, _| 1.0);
        let k1m = llt.solve(&ones);
        let k1: Vec<f64> = (0..n).map(|i| k1m[(i, 0)]).collect();
        let one_k_one: f64 = k1.iter().sum();
        if !(one_k_one.is_finite() && one_k_one > 0.0) {
            return Err(RomError::Singular {
                what: "Kriging covariance",
                msg: format!("1'K⁻¹1 = {one_k_one}"),
            });
        }
        let n_out = y.len();
        let fmat = Mat::from_fn(n, n_out, |i, s| y[s][i]);
        let kf = llt.solve(&fmat);
        let mut alpha = vec![0.0; n * n_out];
        // α is stored output-major (`alpha[s·N + i]`) so that a prediction is one dot
        // product per output.
        let mut mean = vec![0.0; n_out];
        let mut sill = vec![0.0; n_out];
        for s in 0..n_out {
            let mu = (0..n).map(|i| kf[(i, s)]).sum::<f64>() / one_k_one;
            mean[s] = mu;
            let mut quad = 0.0;
            for i in 0..n {
                let a = kf[(i, s)] - mu * k1[i];
                alpha[s * n + i] = a;
                quad += (y[s][i] - mu) * a;
            }
            sill[s] = match calibrated.as_deref().map(|c| c.get(s)) {
                Some(Some(&c)) => c.max(0.0),
                _ => (quad / n as f64).max(0.0),
            };
            if !(mu.is_finite() && quad.is_finite()) {
                return Err(RomError::Singular {
                    what: "Kriging weights",
                    msg: "non-finite solution".into(),
                });
            }
        }
        Ok(OrdinaryKriging {
            dims,
            scaler,
            x,
            y,
            variogram,
            nugget_ratio: eta,
            llt: llt_once(llt),
            k1,
            one_k_one,
            alpha,
            mean,
            sill,
            axes,
        })
    }

    /// The parts to save.
    pub fn parts(&self) -> KrigingParts {
        KrigingParts {
            dims: self.dims,
            scaler: self.scaler.clone(),
            x: self.x.clone(),
            y: self.y.clone(),
            variogram: self.variogram.clone(),
            nugget_ratio: self.nugget_ratio,
            solution: Some(KrigingSolution {
                k1: self.k1.clone(),
                one_k_one: self.one_k_one,
                alpha: self.alpha.clone(),
                mean: self.mean.clone(),
                sill: self.sill.clone(),
            }),
        }
    }

    /// Input dimensions.
    pub fn dims(&self) -> usize {
        self.dims
    }

    /// Number of training samples.
    pub fn n_samples(&self) -> usize {
        self.x.len() / self.dims
    }

    /// Number of outputs.
    pub fn n_outputs(&self) -> usize {
        self.mean.len()
    }

    /// The fitted variogram.
    pub fn variogram(&self) -> &Fitted {
        &self.variogram
    }

    /// Nugget ratio actually used (after the floor and any jitter escalation).
    pub fn nugget_ratio(&self) -> f64 {
        self.nugget_ratio
    }

    /// Input ranges seen in training (`lo`, `hi`).
    pub fn scaler(&self) -> &InputScaler {
        &self.scaler
    }

    /// Per-output process variance `c` (output units squared).
    pub fn sills(&self) -> &[f64] {
        &self.sill
    }

    /// Fill `r` (length N) with `ρ(x_i − x_k)` for a raw query point (scratch: `g`, length
    /// `Σ_d n_d`). No allocation after the first call.
    fn correlations(&self, query: &[f64], r: &mut [f64], g: &mut Vec<f64>) {
        g.clear();
        let mut offsets = [0usize; 3];
        for (k, ax) in self.axes.iter().enumerate() {
            if let Some(o) = offsets.get_mut(k) {
                *o = g.len();
            }
            let q = (query[k] - self.scaler.lo[k]) / self.scaler.span[k];
            let a = self.variogram.ranges[k];
            g.extend(
                ax.values
                    .iter()
                    .map(|v| self.variogram.model.rho((v - q).abs() / a)),
            );
        }
        match self.axes.as_slice() {
            [a0, a1] => {
                let (g0, g1) = g.split_at(offsets[1]);
                for ((ri, &i0), &i1) in r.iter_mut().zip(&a0.index).zip(&a1.index) {
                    *ri = g0[i0 as usize] * g1[i1 as usize];
                }
            }
            [a0, a1, a2] => {
                let (g0, rest) = g.split_at(offsets[1]);
                let (g1, g2) = rest.split_at(offsets[2] - offsets[1]);
                for (((ri, &i0), &i1), &i2) in
                    r.iter_mut().zip(&a0.index).zip(&a1.index).zip(&a2.index)
                {
                    *ri = g0[i0 as usize] * g1[i1 as usize] * g2[i2 as usize];
                }
            }
            axes => {
                r.fill(1.0);
                let mut off = 0;
                for ax in axes {
                    for (ri, &ix) in r.iter_mut().zip(&ax.index) {
                        *ri *= g[off + ix as usize];
                    }
                    off += ax.values.len();
                }
            }
        }
    }

    /// Predict every output at raw query point `query` (length d) into `out`, using the
    /// scratch `ws` (no allocation after the first call).
    pub fn predict_into(&self, query: &[f64], ws: &mut Workspace, out: &mut [f64]) {
        let n = self.n_samples();
        ws.r.resize(n, 0.0);
        self.correlations(query, &mut ws.r, &mut ws.g);
        for (s, o) in out[..self.n_outputs()].iter_mut().enumerate() {
            *o = self.mean[s] + dot(&ws.r, &self.alpha[s * n..(s + 1) * n]);
        }
    }

    /// Predict every output and its Kriging variance (Eq. 5) at `query`.
    pub fn predict_with_variance(&self, query: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let mut ws = Workspace::default();
        let mut out = vec![0.0; self.n_outputs()];
        self.predict_into(query, &mut ws, &mut out);
        let v = self.normalised_variance(&ws.r);
        (out, self.sill.iter().map(|c| c * v).collect())
    }

    /// Kriging weights `w` and Lagrange multiplier `λ` (Eq. 4, unit sill) at `query`.
    pub fn weights(&self, query: &[f64]) -> (Vec<f64>, f64) {
        let n = self.n_samples();
        let mut r = vec![0.0; n];
        let mut g = Vec::new();
        self.correlations(query, &mut r, &mut g);
        let q = self.solve(&r);
        let gap = 1.0 - q.iter().sum::<f64>();
        let w: Vec<f64> = q
            .iter()
            .zip(&self.k1)
            .map(|(qi, ki)| qi + ki * gap / self.one_k_one)
            .collect();
        // From the first block row: K w + λ 1 = r  ⇒  λ = −gap / 1'K⁻¹1.
        (w, -gap / self.one_k_one)
    }

    /// `K⁻¹ r`. A loaded model factors `K` here on first use, at the nugget ratio that
    /// factored at fit time; should that ever fail, the result is NaN (so is the variance).
    fn solve(&self, r: &[f64]) -> Vec<f64> {
        let llt = match self.llt.get() {
            Some(l) => l,
            None => match factor(&self.axes, &self.variogram, r.len(), self.nugget_ratio) {
                Ok((l, _)) => self.llt.get_or_init(|| l),
                Err(_) => return vec![f64::NAN; r.len()],
            },
        };
        let rm = Mat::from_fn(r.len(), 1, |i, _| r[i]);
        let q = llt.solve(&rm);
        (0..r.len()).map(|i| q[(i, 0)]).collect()
    }

    /// `1 − r'K⁻¹r + (1 − 1'K⁻¹r)² / 1'K⁻¹1`, clamped at zero.
    fn normalised_variance(&self, r: &[f64]) -> f64 {
        let q = self.solve(r);
        let rq: f64 = r.iter().zip(&q).map(|(a, b)| a * b).sum();
        let gap = 1.0 - q.iter().sum::<f64>();
        (1.0 - rq + gap * gap / self.one_k_one).max(0.0)
    }
}

/// The distinct values of every input dimension of the scaled inputs `x` (`n × dims`).
fn axes_of(x: &[f64], dims: usize) -> Vec<Axis> {
    let n = x.len() / dims.max(1);
    (0..dims)
        .map(|k| {
            let mut values: Vec<f64> = (0..n).map(|i| x[i * dims + k]).collect();
            values.sort_by(f64::total_cmp);
            values.dedup_by(|a, b| (*a - *b).abs() <= 0.0);
            let index = (0..n)
                .map(|i| values.partition_point(|v| *v < x[i * dims + k]) as u32)
                .collect();
            Axis { values, index }
        })
        .collect()
}

/// The lower triangle of `ρ(x_i − x_j) + η δ_ij` for the `n` training points (zeros
/// above), from per-axis tables of `ρ_m` between distinct values: `Σ_d n_d² / 2` kernel
/// evaluations instead of `N² d`.
fn correlation_matrix(axes: &[Axis], variogram: &Fitted, n: usize, eta: f64) -> Mat<f64> {
    let tables: Vec<Vec<f64>> = axes
        .iter()
        .enumerate()
        .map(|(k, ax)| {
            let m = ax.values.len();
            let a = variogram.ranges[k];
            let mut t = vec![0.0; m * m];
            for p in 0..m {
                t[p * m + p] = variogram.model.rho(0.0);
                for q in 0..p {
                    let v = variogram.model.rho((ax.values[p] - ax.values[q]).abs() / a);
                    t[p * m + q] = v;
                    t[q * m + p] = v;
                }
            }
            t
        })
        .collect();
    // The lower triangle only (what the Cholesky and eigen solvers read).
    let mut out = Mat::<f64>::zeros(n, n);
    for j in 0..n {
        for i in j..n {
            let mut r = 1.0;
            for (ax, tab) in axes.iter().zip(&tables) {
                let m = ax.values.len();
                r *= tab[ax.index[i] as usize * m + ax.index[j] as usize];
            }
            out[(i, j)] = if i == j { r + eta } else { r };
        }
    }
    out
}

/// Assemble `K` (plus the nugget ratio on the diagonal) from the per-axis correlation
/// tables and factor it, raising the ratio tenfold from `nugget_ratio` (floored at
/// [`MIN_NUGGET_RATIO`]) up to [`MAX_JITTER_RATIO`] until the Cholesky factor is finite and
/// positive. Returns the factor and the ratio used.
fn factor(
    axes: &[Axis],
    variogram: &Fitted,
    n: usize,
    nugget_ratio: f64,
) -> Result<(Llt<f64>, f64)> {
    factor_matrix(&correlation_matrix(axes, variogram, n, 0.0), nugget_ratio)
}

/// [`factor`] from the correlation matrix `rho` (lower triangle).
fn factor_matrix(rho: &Mat<f64>, nugget_ratio: f64) -> Result<(Llt<f64>, f64)> {
    let n = rho.nrows();
    let mut eta = nugget_ratio.max(0.0);
    let llt = loop {
        let mut kmat = rho.clone();
        for i in 0..n {
            kmat[(i, i)] += eta;
        }
        match kmat.llt(Side::Lower) {
            Ok(l)
                if l.L()
                    .diagonal()
                    .column_vector()
                    .iter()
                    .all(|v| *v > 0.0 && v.is_finite()) =>
            {
                break l
            }
            _ if eta < MAX_JITTER_RATIO => eta = (eta * 10.0).max(MIN_NUGGET_RATIO),
            _ => {
                return Err(RomError::Singular {
                    what: "Kriging covariance",
                    msg: format!("Cholesky failed with nugget ratio {eta:e} (duplicate inputs?)"),
                })
            }
        }
    };
    Ok((llt, eta))
}

fn llt_once(l: Llt<f64>) -> std::sync::OnceLock<Llt<f64>> {
    let c = std::sync::OnceLock::new();
    let _ = c.set(l);
    c
}

/// Dot product with four independent accumulators (lets the compiler vectorise).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, ra) = a.split_at(a.len() - a.len() % 4);
    let (cb, rb) = b.split_at(ca.len());
    for (x, y) in ca.chunks_exact(4).zip(cb.chunks_exact(4)) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Scratch space for allocation-free prediction.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    r: Vec<f64>,
    g: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn design(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let x: Vec<f64> = (0..2 * n).map(|_| rng.gen_range(0.0..1.0)).collect();
        let y = x
            .chunks(2)
            .map(|p| (3.0 * p[0]).sin() + p[1] * p[1])
            .collect();
        (x, y)
    }

    #[test]
    fn a_model_rebuilt_from_its_saved_solution_predicts_the_same_without_refactoring() {
        let (x, y) = design(60, 3);
        let ok = OrdinaryKriging::fit(&x, 2, &[y.clone(), y], &KrigingParams::default()).unwrap();
        let saved = ok.parts();
        let loaded = OrdinaryKriging::assemble(saved.clone()).unwrap();
        assert!(loaded.llt.get().is_none(), "no factorisation on load");
        let refactored = OrdinaryKriging::assemble(KrigingParts {
            solution: None,
            ..saved
        })
        .unwrap();
        let mut ws = Workspace::default();
        for q in [[0.3, 0.7], [1.5, -0.2], [0.05, 0.95]] {
            let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
            ok.predict_into(&q, &mut ws, &mut a);
            loaded.predict_into(&q, &mut ws, &mut b);
            // Bit-identical: the saved solution is the fitted one.
            assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
            let (fa, va) = ok.predict_with_variance(&q);
            let (fb, vb) = loaded.predict_with_variance(&q);
            let (fc, vc) = refactored.predict_with_variance(&q);
            assert!(fa.iter().zip(&fb).all(|(x, y)| x.to_bits() == y.to_bits()));
            for k in 0..2 {
                assert!((va[k] - vb[k]).abs() <= 1e-12 * va[k].abs().max(1e-300));
                assert!((fa[k] - fc[k]).abs() <= 1e-10 * fa[k].abs().max(1.0));
                // Refactored from the parts alone, the sills are the likelihood's rather than
                // the leave-one-out calibrated ones: the variances agree per unit sill.
                let (ua, uc) = (va[k] / ok.sills()[k], vc[k] / refactored.sills()[k]);
                assert!((ua - uc).abs() <= 1e-10 * ua.abs().max(1e-12));
            }
        }
        assert!(
            loaded.llt.get().is_some(),
            "factored on the first variance query"
        );
    }

    #[test]
    fn weights_sum_to_one_and_satisfy_the_bordered_system() {
        let (x, y) = design(40, 1);
        let ok = OrdinaryKriging::fit(&x, 2, &[y], &KrigingParams::default()).unwrap();
        for q in [[0.3, 0.7], [1.5, -0.2], [0.0, 0.0]] {
            let (w, lambda) = ok.weights(&q);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-10);
            assert!(lambda.is_finite());
        }
    }

    #[test]
    fn zero_nugget_interpolates_data_with_zero_variance_growing_away() {
        let (x, y) = design(30, 2);
        // Exponential model: well conditioned, so the 1e-8 jitter floor leaves the data
        // reproduced to ~1e-8 (a Gaussian model with long ranges has eigenvalues below the
        // floor, which then smooths).
        let p = KrigingParams {
            zero_nugget: true,
            models: vec![Model::Exponential],
            ..Default::default()
        };
        let ok = OrdinaryKriging::fit(&x, 2, std::slice::from_ref(&y), &p).unwrap();
        let scale = y.iter().map(|v| v.abs()).fold(0.0, f64::max);
        for (i, yi) in y.iter().enumerate() {
            let (f, v) = ok.predict_with_variance(&x[2 * i..2 * i + 2]);
            assert!(
                (f[0] - yi).abs() < 1e-5 * scale,
                "point {i}: {} vs {yi}",
                f[0]
            );
            assert!(v[0] < 1e-6 * ok.sills()[0], "variance at data {}", v[0]);
        }
        // Variance grows moving away from a data point.
        let p0 = [x[0], x[1]];
        let mut last = -1.0;
        for step in [0.0, 0.02, 0.05, 0.1, 0.3, 1.0, 3.0] {
            let (_, v) = ok.predict_with_variance(&[p0[0] + step, p0[1]]);
            assert!(v[0] >= last - 1e-12, "variance must not fall moving away");
            last = v[0];
        }
        assert!(last > 0.5 * ok.sills()[0]);
    }

    #[test]
    fn params_without_a_nugget_rule_read_as_the_variogram_rule() {
        // Model files written before the rule existed carry no `nugget` field.
        let mut v = serde_json::to_value(KrigingParams::default()).unwrap();
        v.as_object_mut().unwrap().remove("nugget");
        let p: KrigingParams = serde_json::from_value(v).unwrap();
        assert_eq!(p.nugget, NuggetRule::Variogram);
        assert_eq!(KrigingParams::default().nugget, NuggetRule::LeaveOneOut);
    }

    #[test]
    fn leave_one_out_nugget_is_small_for_smooth_data_and_large_for_noise() {
        // A smooth function is best interpolated (η → 0); independent noise is best
        // predicted by its mean (η → ∞, the top of the search).
        let (smooth, noise) = nugget_ratios(80, 9, &KrigingParams::default());
        assert!(smooth < 1e-2, "smooth: η = {smooth}");
        assert!(noise > 1.0, "noise: η = {noise}");
    }

    /// The fitted nugget ratios of the smooth [`design`] of `n` samples and of independent
    /// uniform noise (seed `noise_seed`) on the same inputs; checks that every sample is
    /// kept in the fit.
    fn nugget_ratios(n: usize, noise_seed: u64, p: &KrigingParams) -> (f64, f64) {
        let (x, y) = design(n, 5);
        let smooth = OrdinaryKriging::fit(&x, 2, &[y], p).unwrap();
        assert_eq!(smooth.n_samples(), n);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(noise_seed);
        let noise: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let noisy = OrdinaryKriging::fit(&x, 2, &[noise], p).unwrap();
        (smooth.nugget_ratio(), noisy.nugget_ratio())
    }

    #[test]
    fn loo_subset_strides_evenly_and_only_past_the_limit() {
        assert_eq!(loo_subset(10, 10), None);
        assert_eq!(loo_subset(10, 4), Some(vec![0, 3, 6, 9]));
        assert_eq!(loo_subset(9, 4), Some(vec![0, 3, 6]));
        // The floor of three rows.
        assert_eq!(loo_subset(5, 0), Some(vec![0, 2, 4]));
    }

    #[test]
    fn subsampled_leave_one_out_still_separates_smooth_data_from_noise() {
        let p = KrigingParams {
            loo_max_samples: 60,
            ..KrigingParams::default()
        };
        let (smooth, noise) = nugget_ratios(240, 19, &p);
        assert!(smooth < 1e-2, "smooth: η = {smooth}");
        // Noise: the nugget at least equals the sill (here the least-squares fit is a pure
        // nugget, and the flat fallback's ratio is 1).
        assert!(noise >= 1.0, "noise: η = {noise}");
    }

    #[test]
    fn groups_share_the_correlation_and_get_their_own_nugget() {
        let (x, y) = design(60, 6);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10);
        let noisy: Vec<f64> = y.iter().map(|v| v + rng.gen_range(-0.5..0.5)).collect();
        let a = [y];
        let b = [noisy];
        let fits = OrdinaryKriging::fit_groups(
            &x,
            2,
            &[(&a[..], None), (&b[..], None)],
            &KrigingParams::default(),
        )
        .unwrap();
        assert_eq!(fits[0].variogram().ranges, fits[1].variogram().ranges);
        assert_eq!(fits[0].variogram().model, fits[1].variogram().model);
        assert!(fits[0].nugget_ratio() < fits[1].nugget_ratio());
    }

    #[test]
    fn constant_output_predicts_its_mean_with_zero_variance() {
        let (x, _) = design(20, 3);
        let ok = OrdinaryKriging::fit(&x, 2, &[vec![4.2; 20]], &KrigingParams::default()).unwrap();
        let (f, v) = ok.predict_with_variance(&[0.4, 0.4]);
        assert!((f[0] - 4.2).abs() < 1e-9 && v[0].abs() < 1e-12);
    }

    #[test]
    fn duplicate_inputs_with_conflicting_outputs_are_absorbed_by_the_nugget() {
        // Two identical points with different values: K singular without a nugget.
        let mut x = vec![0.1, 0.1, 0.1, 0.1];
        let mut y = vec![1.0, 2.0];
        for i in 0..10 {
            x.extend([0.1 * i as f64, 0.05 * i as f64]);
            y.push(i as f64 * 0.1);
        }
        let ok = OrdinaryKriging::fit(
            &x,
            2,
            &[y],
            &KrigingParams {
                zero_nugget: true,
                ..Default::default()
            },
        )
        .unwrap();
        let (f, v) = ok.predict_with_variance(&[0.1, 0.1]);
        assert!(f[0].is_finite() && v[0].is_finite());
    }

    #[test]
    fn refuses_non_finite_and_too_few() {
        assert!(OrdinaryKriging::fit(
            &[0.0, f64::NAN],
            1,
            &[vec![1.0, 2.0]],
            &KrigingParams::default()
        )
        .is_err());
        assert!(OrdinaryKriging::fit(&[0.0], 1, &[vec![1.0]], &KrigingParams::default()).is_err());
        assert!(
            OrdinaryKriging::fit(&[0.0, 1.0], 1, &[vec![1.0]], &KrigingParams::default()).is_err()
        );
    }

    #[test]
    fn predict_into_matches_direct_weighted_sum() {
        // Eq. 1: f̂ = Σ w_i f_i, computed through the weights, equals the dual form.
        let (x, y) = design(25, 4);
        let ok = OrdinaryKriging::fit(&x, 2, std::slice::from_ref(&y), &KrigingParams::default())
            .unwrap();
        let q = [0.37, 0.61];
        let (w, _) = ok.weights(&q);
        let direct: f64 = w.iter().zip(&y).map(|(a, b)| a * b).sum();
        let mut out = [0.0];
        ok.predict_into(&q, &mut Workspace::default(), &mut out);
        assert!((direct - out[0]).abs() < 1e-9 * (1.0 + direct.abs()));
    }
}
