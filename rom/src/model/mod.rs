//! The fitted DE-ROM: smoothing → PCA per velocity component → Kriging of every score and
//! of the RSD → reconstruction (Eq. 7), plus the PLS of the RSD on the leading scores (Eq. 9).
//!
//! **Inputs.** [`InputSet::Paper`] is the seed paper's `(rpm, time since change)`;
//! [`InputSet::History`] adds the previous rpm, `(previous rpm, rpm, time since change)`,
//! which tells a change 250 → 100 from 40 → 100. Inputs are scaled to `[0, 1]` by the
//! training range and the variogram fits one range per input (see [`crate::kriging`]).
//!
//! **Masked cells** (documented rule). A cell enters the state space when it holds at least
//! `mask_min_particles` particles (default 10) in at least `active_fraction` (default 50 %)
//! of the training samples. In the samples where an active cell is masked, its velocity is
//! replaced by the cell's mean over its unmasked training samples before smoothing, so it
//! adds nothing to the centred PCA matrix. Inactive cells are predicted as 0 m/s. Errors are
//! scored only on unmasked (sample, cell) entries.
//!
//! **Score groups.** One Kriging surface per PC score (as in the paper), each with its own
//! mean, process variance, weights and prediction variance. The correlation model (family,
//! per-input ranges, nugget ratio) is fitted to the pooled, variance-normalised
//! semivariogram of a group of scores: by default the scores of one velocity component
//! ([`Grouping::PerComponent`]), or each score alone ([`Grouping::PerScore`]). Sharing the
//! correlation within a component means one factorisation per component instead of one per
//! score, which is what makes a fit plus 10-fold cross-validation take seconds. Under the
//! default leave-one-out nugget rule ([`crate::kriging::NuggetRule`]) the three components
//! of [`Grouping::PerComponent`] share one family and one set of ranges (fitted to the
//! semivariogram pooled over all their scores) and each component gets its own nugget ratio,
//! chosen from one eigendecomposition by the smoothing-aware leave-one-out error of its
//! scores ([`crate::smoothing::loo_smoothing_shifts`], [`crate::kriging::loo`]).
//!
//! **PLS.** The PLS of the RSD on the leading scores is optional: when it cannot be fitted
//! (too few RSD samples, no regressors, or a failed fit) the model is fitted without it and
//! [`Rom::pls_skipped`] records why.
//!
//! **Out of range.** An rpm outside the fitted range is refused
//! ([`RomError::OutOfRange`](crate::RomError::OutOfRange)) unless `allow_extrapolation` is
//! set; a time since change past the longest fitted one is clamped to it (the settled field
//! is held) and reported in [`FieldStatus`](field::FieldStatus).
//!
//! **Layout.** The types are here; the fit in `fit.rs`, prediction and the
//! [`field::VelocityField`] impl in `predict.rs`, the `.drom` file in `file.rs`.

mod file;
mod fit;
mod predict;
#[cfg(test)]
mod tests;

use faer::Mat;
use serde::{Deserialize, Serialize};

use crate::kriging::{KrigingParams, OrdinaryKriging};
use crate::pca::{Pca, PcaParams};
use crate::pls::Pls;
use crate::savgol::SavGol;
use crate::transport::{TransportParams, TransportRom};
use field::Mesh;
use field::Query;

pub use file::{
    MAX_MODEL_BLOCK_BYTES, MAX_MODEL_JSON_BYTES, MODEL_MAGIC, MODEL_VERSION,
    MODEL_VERSION_GZIP_JSON,
};
pub use fit::{active_cells, inputs_of, training_state};
pub use predict::{Predictor, ScoresWithVariance};

/// Which inputs the Kriging surfaces take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputSet {
    /// `(rpm, time since change)`, as in the seed paper.
    Paper,
    /// `(previous rpm, rpm, time since change)`.
    History,
}

impl InputSet {
    /// Number of inputs.
    pub fn dims(self) -> usize {
        match self {
            InputSet::Paper => 2,
            InputSet::History => 3,
        }
    }

    /// Write the input vector of a query into `out` (length `dims`).
    pub fn fill(self, q: Query, out: &mut [f64]) {
        match self {
            InputSet::Paper => {
                out[0] = q.rpm;
                out[1] = q.t_since_change_s;
            }
            InputSet::History => {
                out[0] = q.prev_rpm;
                out[1] = q.rpm;
                out[2] = q.t_since_change_s;
            }
        }
    }

    /// Name for reports.
    pub fn name(self) -> &'static str {
        match self {
            InputSet::Paper => "paper",
            InputSet::History => "history",
        }
    }
}

/// How PC scores share a fitted correlation model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Grouping {
    /// The scores of one velocity component share family, ranges and nugget ratio.
    PerComponent,
    /// Every score has its own variogram.
    PerScore,
}

/// Settings of the whole ROM pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RomParams {
    /// Kriging inputs.
    pub inputs: InputSet,
    /// Savitzky–Golay smoothing within constant-rpm segments (`None`: off).
    pub savgol: Option<SavGol>,
    /// PCA settings (the same for each component).
    pub pca: PcaParams,
    /// Kriging settings.
    pub kriging: KrigingParams,
    /// Correlation sharing among scores.
    pub grouping: Grouping,
    /// Mask threshold (particles); `None`: the dataset's.
    pub mask_min_particles: Option<u32>,
    /// Eq. 8 threshold (particles); `None`: the dataset's.
    pub rsd_min_particles: Option<u32>,
    /// Fraction of training samples in which a cell must be unmasked to be active.
    pub active_fraction: f64,
    /// Leading scores per component used as PLS regressors (Eq. 9: 2).
    pub pls_scores_per_component: usize,
    /// PLS latent components.
    pub pls_components: usize,
    /// Predict outside the fitted rpm range instead of refusing.
    pub allow_extrapolation: bool,
    /// The transport fields `N` and `J` the PBM's flux closure reads
    /// ([`crate::transport`]).
    #[serde(default)]
    pub transport: TransportParams,
    /// How masked entries of the velocity state are filled before smoothing and PCA.
    #[serde(default)]
    pub imputation: Imputation,
}

/// How masked entries (cells holding fewer than `mask_min_particles` in a sample) of the
/// velocity state are filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Imputation {
    /// The cell's mean over the training samples where it is observed.
    #[default]
    CellMean,
    /// PCA with missing values by iterated low-rank imputation (Troyanskaya et al. 2001,
    /// "SVDimpute", Bioinformatics 17, 520; Ilin & Raiko 2010, JMLR 11, 1957, §3, the
    /// imputation algorithm): starting from the cell means, the masked entries are set to
    /// the reconstruction `Z̄ + T P'` of the smoothed state by its PCA (the model's own
    /// retained variance), and the smoothing and PCA are redone, until the imputed entries
    /// move less than 1e-6 of the component's standard deviation or after 50 rounds. The
    /// PCA is then that of the observed entries: masked entries follow the low-rank
    /// structure instead of pulling the scores toward the cell's mean.
    LowRank,
}

impl Default for RomParams {
    fn default() -> Self {
        RomParams {
            inputs: InputSet::History,
            savgol: Some(SavGol::default()),
            pca: PcaParams::variance(0.95),
            kriging: KrigingParams::default(),
            grouping: Grouping::PerComponent,
            mask_min_particles: None,
            rsd_min_particles: None,
            active_fraction: 0.5,
            pls_scores_per_component: 2,
            pls_components: 2,
            allow_extrapolation: false,
            transport: TransportParams::default(),
            imputation: Imputation::CellMean,
        }
    }
}

/// Kriging surfaces of some scores of one component.
#[derive(Debug, Clone)]
pub struct ScoreGroup {
    /// Velocity component.
    pub comp: usize,
    /// Index of the group's first score within the component.
    pub first: usize,
    /// The surfaces (one output per score).
    pub kriging: OrdinaryKriging,
}

/// The training state of a ROM fit: smoothed, imputed velocity matrices of the active cells.
#[derive(Debug, Clone)]
pub struct TrainingState {
    /// Active cells (flat indices).
    pub active: Vec<usize>,
    /// Per component, rows × active cells (m/s).
    pub z: Vec<Mat<f64>>,
}

/// A fitted DE-ROM.
#[derive(Debug, Clone)]
pub struct Rom {
    /// Settings used.
    pub params: RomParams,
    /// Mesh of the data.
    pub mesh: Mesh,
    /// Active cells.
    pub active: Vec<usize>,
    /// PCA per component.
    pub pca: Vec<Pca>,
    /// Score surfaces.
    pub groups: Vec<ScoreGroup>,
    /// RSD surface.
    pub rsd: Option<OrdinaryKriging>,
    /// PLS of RSD on the leading scores, with its regressor columns `(component, score)`.
    pub pls: Option<(Pls, Vec<(usize, usize)>)>,
    /// Why [`Rom::pls`] is `None` in a fitted model: fewer RSD samples than the regression
    /// needs, no regressors (`pls_scores_per_component` = 0), or the error of the PLS fit
    /// itself (say an RSD that is constant over the training samples). The model is fitted
    /// without PLS in every such case, and [`Rom::rsd_from_scores`] returns `None`. `None`
    /// when the PLS was fitted, and in model files written before this record (which keep
    /// no reason for a missing PLS).
    pub pls_skipped: Option<String>,
    /// 99th percentile of training Hotelling T² per component.
    pub t2_limit: Vec<f64>,
    /// Input ranges seen in training (`lo`, `hi`), in the input set's order.
    pub input_lo: Vec<f64>,
    /// See `input_lo`.
    pub input_hi: Vec<f64>,
    /// Training samples.
    pub n_train: usize,
    /// Name of the dataset fitted on.
    pub dataset: String,
    /// Transport fields (`None`: not fitted, or a model file from before them).
    pub transport: Option<TransportRom>,
}

impl Rom {
    /// Number of kept scores per component.
    pub fn n_scores(&self) -> Vec<usize> {
        self.pca.iter().map(Pca::n_components).collect()
    }
}
