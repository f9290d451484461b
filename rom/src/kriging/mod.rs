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
//! ([`OrdinaryKriging::nugget_ratio`]). Beyond that a
//! [`RomError::Singular`](crate::RomError::Singular) is returned.
//!
//! **Choice of the nugget** ([`NuggetRule`]). By default `η` is the minimiser of the
//! leave-one-out squared error of the outputs on the training set ([`loo`], closed form from
//! one eigendecomposition of the correlation matrix, with the left-out sample's value also
//! taken out of its neighbours' Savitzky–Golay smoothing), the family and ranges coming
//! from the least-squares variogram fit. The least-squares `c₀/c` ([`NuggetRule::Variogram`],
//! the rule before, still selectable) extrapolates the binned semivariogram to zero lag and
//! on the DEM data comes out orders of magnitude above the ratio with the smallest held-out
//! error, smoothing the surfaces far too much (figures in `docs/method.md`).
//!
//! **Families.** The default candidates are the spherical and exponential models
//! ([`DEFAULT_MODELS`]); the Gaussian model stays available in [`KrigingParams::models`].
//! It is left out of the default because its least-squares fit to the DEM semivariograms
//! puts the time-since-change range at the search's upper bound (ρ_gau ≈ 1 − 0.05 Δ² across
//! the whole scaled time axis, so the surface is flat where the transients are), and its
//! analytic correlation makes `R` numerically singular for long ranges, where the nugget
//! then decides everything (M. L. Stein, *Interpolation of Spatial Data*, 1999, §1.7 and
//! §3.7, on the implausible smoothness of the Gaussian model). Offering it raised the
//! cross-validated error on the full blender (figures in `docs/method.md`).
//!
//! **Process variance.** Under the leave-one-out nugget rule each output's sill is
//! calibrated by the same held-out residuals that chose `η`: `c = (1/N) Σ_i e_i² Q_ii`,
//! for which the standardised leave-one-out residuals have unit mean square
//! ([`loo::LooCriterion::calibrated_sills`]). Otherwise (and in older model files) it is
//! the maximum-likelihood estimate given the correlation, `c = (f − μ1)' K⁻¹ (f − μ1) / N`.
//! The two differ when `η` is not the likelihood's choice: with the small leave-one-out
//! ratios on noisy DEM scores the likelihood's `c` is inflated by the noise that
//! `K⁻¹` amplifies, and a score-draw ensemble built on it spreads far wider than the
//! held-out errors justify (figures in `docs/method.md`). A constant output has `α = 0`, `c = 0`, and predicts its mean with
//! zero variance (flat-variogram fallback).
//!
//! **Cost.** The correlation is a product over dimensions, so `r` is computed from the
//! distinct training values of each input (19 rpm levels, a few hundred times since change)
//! and an index table: `O(Σ_d n_d)` exponentials and `N·d` multiplications per query.
//! Where the training samples lie on a few lines of the input space (one per constant-rpm
//! segment), the estimate is summed line by line from prefix sums instead, in a time that
//! does not grow with the samples per line (module `lines`); the variance keeps the direct form.
//!
//! # References
//! Seed paper Eqs. 1–5; N. Cressie, *Statistics for Spatial Data* (1993), §3.2.

pub mod loo;
pub mod variogram;

mod factor;
mod fit;
mod lines;
mod low_rank;
mod predict;
#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};

use factor::Factor;
use variogram::{EmpiricalParams, Fitted, Model};

pub use factor::EXACT_MAX_BLOCK;
pub use low_rank::basis_rows;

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
    /// How the system is solved (absent in older files: [`Solver::Exact`], what they were
    /// fitted with).
    #[serde(default = "Solver::legacy")]
    pub solver: Solver,
}

/// How the Kriging system of a fit is solved.
///
/// Whatever the choice, `K` is factorised by blocks wherever the correlation is exactly
/// zero between groups of samples (module `factor`): that is the exact solve, only cheaper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Solver {
    /// The exact solve (Eqs. 1–5): Cholesky factor of the whole `K`, `N³ / 3` flops and
    /// `8 N²` bytes for a dense block (at most [`EXACT_MAX_BLOCK`] samples).
    Exact,
    /// The exact solve while no dense factor exceeds `max_exact` rows (an uncorrelated
    /// block's samples, or the distinct inputs where samples repeat them); beyond it the
    /// low-rank (DTC) approximation with `rank` basis samples (module `low_rank`): `2 N m²`
    /// flops and `O(m²)` memory, prediction over `m` samples.
    Auto {
        /// Largest dense block solved exactly.
        max_exact: usize,
        /// Basis samples of the low-rank approximation.
        rank: usize,
    },
}

/// Default of [`Solver::Auto`]'s `max_exact`: a dense block of this size factors in about
/// 0.1 s on one core.
pub const AUTO_MAX_EXACT: usize = 2_000;
/// Default of [`Solver::Auto`]'s `rank`, chosen by 10-fold cross-validation on the full
/// blender against the exact solve (`docs/method.md`, `docs/solver-choice.md`): at 700
/// basis samples every PMSE lies within 0.5 points of the exact solve's (the largest, u_y,
/// +0.49) and the 10-fold CV takes 8.2 s against 11.5 s at 1,000 and 46 s exact.
pub const AUTO_RANK: usize = 700;

impl Solver {
    /// What model files written before the choice existed used.
    fn legacy() -> Solver {
        Solver::Exact
    }

    /// This solver with the exact solve kept up to at least `n` samples per dense block
    /// (`Exact` stays `Exact`).
    pub fn exact_up_to(self, n: usize) -> Solver {
        match self {
            Solver::Exact => Solver::Exact,
            Solver::Auto { max_exact, rank } => Solver::Auto {
                max_exact: max_exact.max(n),
                rank,
            },
        }
    }

    /// This solver with `rank` basis samples where it goes low-rank (`Exact` stays
    /// `Exact`).
    pub fn with_rank(self, rank: usize) -> Solver {
        match self {
            Solver::Exact => Solver::Exact,
            Solver::Auto { max_exact, .. } => Solver::Auto { max_exact, rank },
        }
    }
}

impl Default for Solver {
    fn default() -> Self {
        Solver::Auto {
            max_exact: AUTO_MAX_EXACT,
            rank: AUTO_RANK,
        }
    }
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
            solver: Solver::default(),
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
    /// Scaled inputs the estimate sums over, `n × d` row-major: the training inputs, or
    /// the basis inputs of a low-rank model.
    x: Vec<f64>,
    /// Training outputs, one vector per output (at `train_x` for a low-rank model); empty
    /// vectors where `outputs_read` is false.
    y: Vec<Vec<f64>>,
    /// Whether `y` holds the training outputs: false for a model read for prediction only
    /// ([`OrdinaryKriging::assemble_without_outputs`]), whose parts cannot be saved.
    outputs_read: bool,
    /// The scaled training inputs of a low-rank model (`None`: exact, they are `x`).
    train_x: Option<Vec<f64>>,
    variogram: Fitted,
    nugget_ratio: f64,
    /// The factorised system (module `factor`); a model loaded with its saved solution
    /// rebuilds it on the first variance or weight query.
    factor: std::sync::OnceLock<Factor>,
    /// `K⁻¹ 1` (low-rank: `A⁻¹ s`, module `low_rank`).
    k1: Vec<f64>,
    /// `1' K⁻¹ 1` (low-rank: `1'Q⁻¹1`).
    one_k_one: f64,
    /// `α`, `n_out × n` (output-major).
    alpha: Vec<f64>,
    mean: Vec<f64>,
    sill: Vec<f64>,
    /// Distinct values per input and each sample's index into them, built on first use (a
    /// loaded model that predicts by its line index never needs them).
    axes: std::sync::OnceLock<Vec<Axis>>,
    /// Samples grouped by line for the fast estimate, built on the first prediction.
    lines: std::sync::OnceLock<Option<lines::LineIndex>>,
}

/// The solved system of a fitted model, saved so that a loaded model predicts without
/// factorising `K` again (an `O(N³)` cost: seconds at N = 5,000).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KrigingSolution {
    /// `K⁻¹ 1`.
    #[serde(with = "crate::blob")]
    pub k1: Vec<f64>,
    /// `1' K⁻¹ 1`.
    pub one_k_one: f64,
    /// `α`, output-major.
    #[serde(with = "crate::blob")]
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
    /// Scaled inputs the estimate sums over (a low-rank model's basis inputs).
    #[serde(with = "crate::blob")]
    pub x: Vec<f64>,
    /// Outputs (at `train_x` for a low-rank model).
    #[serde(with = "crate::blob::nested")]
    pub y: Vec<Vec<f64>>,
    /// Scaled training inputs of a low-rank model (absent: exact, they are `x`).
    #[serde(default, with = "crate::blob::optional")]
    pub train_x: Option<Vec<f64>>,
    /// Fitted variogram.
    pub variogram: Fitted,
    /// Nugget ratio used.
    pub nugget_ratio: f64,
    /// The solved system (absent in older files).
    #[serde(default)]
    pub solution: Option<KrigingSolution>,
    /// Whether `y` holds the training outputs (not stored: true as read by
    /// [`OrdinaryKriging::assemble`], set false by
    /// [`OrdinaryKriging::assemble_without_outputs`]).
    #[serde(skip, default = "outputs_read_default")]
    pub outputs_read: bool,
}

fn outputs_read_default() -> bool {
    true
}

impl OrdinaryKriging {
    /// The parts to save.
    pub fn parts(&self) -> KrigingParts {
        KrigingParts {
            dims: self.dims,
            scaler: self.scaler.clone(),
            x: self.x.clone(),
            y: self.y.clone(),
            train_x: self.train_x.clone(),
            variogram: self.variogram.clone(),
            nugget_ratio: self.nugget_ratio,
            solution: Some(KrigingSolution {
                k1: self.k1.clone(),
                one_k_one: self.one_k_one,
                alpha: self.alpha.clone(),
                mean: self.mean.clone(),
                sill: self.sill.clone(),
            }),
            outputs_read: self.outputs_read,
        }
    }

    /// Input dimensions.
    pub fn dims(&self) -> usize {
        self.dims
    }

    /// Whether the training outputs were read ([`OrdinaryKriging::assemble_without_outputs`]
    /// leaves them out); [`OrdinaryKriging::parts`] of a model without them cannot be
    /// assembled again.
    pub fn has_outputs(&self) -> bool {
        self.outputs_read
    }

    /// Number of samples the estimate sums over (the basis of a low-rank model).
    pub fn n_samples(&self) -> usize {
        self.x.len() / self.dims
    }

    /// Number of training samples.
    pub fn n_training(&self) -> usize {
        self.train_x.as_ref().unwrap_or(&self.x).len() / self.dims
    }

    /// Whether the model is the low-rank approximation (module `low_rank`).
    pub fn is_low_rank(&self) -> bool {
        self.train_x.is_some()
    }

    /// The distinct values of every input (built on first use).
    fn axes(&self) -> &[Axis] {
        self.axes
            .get_or_init(|| fit::axes_of(&self.x, self.dims))
            .as_slice()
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
}

/// Scratch space for allocation-free prediction.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    r: Vec<f64>,
    g: Vec<f64>,
}
