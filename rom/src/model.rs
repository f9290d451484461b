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
//! scores ([`loo_smoothing_shifts`], [`crate::kriging::loo`]).
//!
//! **Out of range.** An rpm outside the fitted range is refused ([`RomError::OutOfRange`])
//! unless `allow_extrapolation` is set; a time since change past the longest fitted one is
//! clamped to it (the settled field is held) and reported in [`FieldStatus`].

use std::io::Read;
use std::path::Path;

use faer::Mat;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Result, RomError};
use crate::kriging::loo::LooShifts;
use crate::kriging::{KrigingParams, KrigingParts, NuggetRule, OrdinaryKriging, Workspace};
use crate::pca::{Pca, PcaParams};
use crate::pls::{Pls, PlsParams};
use crate::savgol::SavGol;
use crate::transport::{TransportParams, TransportParts, TransportRom, TransportScratch};
use dem::dataset::{Component, Dataset};
use field::Mesh;
use field::{FieldStatus, Query, VelocityField};

/// Serde for faer matrices as `{ nrows, ncols, data }` (column-major).
pub mod mat_serde {
    use faer::Mat;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    struct Raw {
        nrows: usize,
        ncols: usize,
        data: Vec<f64>,
    }

    /// Serialize.
    pub fn serialize<S: Serializer>(m: &Mat<f64>, s: S) -> Result<S::Ok, S::Error> {
        let data = (0..m.ncols())
            .flat_map(|j| (0..m.nrows()).map(move |i| m[(i, j)]))
            .collect();
        Raw {
            nrows: m.nrows(),
            ncols: m.ncols(),
            data,
        }
        .serialize(s)
    }

    /// Deserialize.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Mat<f64>, D::Error> {
        let r = Raw::deserialize(d)?;
        if r.nrows.checked_mul(r.ncols) != Some(r.data.len()) {
            return Err(serde::de::Error::custom(
                "matrix data length differs from nrows x ncols",
            ));
        }
        Ok(Mat::from_fn(r.nrows, r.ncols, |i, j| {
            r.data[j * r.nrows + i]
        }))
    }
}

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

/// Kriging inputs of the given samples, `rows × dims` row-major.
pub fn inputs_of(ds: &Dataset, rows: &[usize], inputs: InputSet) -> Vec<f64> {
    let d = inputs.dims();
    let mut x = vec![0.0; rows.len() * d];
    for (k, &r) in rows.iter().enumerate() {
        let s = &ds.samples[r];
        let q = Query {
            prev_rpm: s.prev_rpm,
            rpm: s.rpm,
            t_since_change_s: s.t_since_change_s,
        };
        inputs.fill(q, &mut x[k * d..(k + 1) * d]);
    }
    x
}

/// Smooth the columns of every matrix in `zs` (rows × cols, rows in the order of `rows`) with Savitzky–Golay
/// within each constant-rpm segment, using the times of the rows present.
pub fn smooth_within_segments(
    ds: &Dataset,
    rows: &[usize],
    zs: &mut [Mat<f64>],
    sg: &SavGol,
) -> Result<()> {
    for (start, end, times) in segment_runs(ds, rows) {
        // The weights depend on the times only: computed once for every matrix and column.
        let w = sg.weights(&times)?;
        for z in zs.iter_mut() {
            for j in 0..z.ncols() {
                let col: Vec<f64> = (start..end).map(|i| z[(i, j)]).collect();
                let s = crate::savgol::apply(&w, &col, 1, 0);
                for (k, v) in s.into_iter().enumerate() {
                    z[(start + k, j)] = v;
                }
            }
        }
    }
    Ok(())
}

/// The runs of consecutive `rows` in one constant-rpm segment: `(start, end, times)` with
/// `rows[start..end]` in one segment and `times` their sample times (s).
fn segment_runs(ds: &Dataset, rows: &[usize]) -> Vec<(usize, usize, Vec<f64>)> {
    let seg = ds.segment_of_sample();
    let mut runs = Vec::new();
    let mut start = 0;
    while start < rows.len() {
        let mut end = start + 1;
        while end < rows.len() && seg[rows[end]] == seg[rows[start]] {
            end += 1;
        }
        let times = rows[start..end]
            .iter()
            .map(|&r| ds.samples[r].t_s)
            .collect();
        runs.push((start, end, times));
        start = end;
    }
    runs
}

/// Smoothing-aware leave-one-out shifts of training scores, for choosing the Kriging
/// nugget ([`crate::kriging::loo`]). `raw[c]` holds the PCA transform of component `c`'s
/// *unsmoothed* training state (rows × scores, rows in the order of `rows`); the result
/// holds, per component, for every row `i`, how the smoothed scores of the rows of its
/// segment move when the segment is smoothed again without row `i`:
/// `δ_j⁽ⁱ⁾ = (W⁽⁻ⁱ⁾ t_raw)_j − (W t_raw)_j` (the Savitzky–Golay weights sum to one, so the
/// PCA mean cancels and scores can be smoothed like the fields).
///
/// Only the rows whose window held `i` move (any other keeps its window and weights).
/// Their new windows lie within `window + 1` rows of `i`, so each `W⁽⁻ⁱ⁾` is computed on
/// the part of the segment within `2 window + 1` rows of `i` (a window near the segment's
/// ends is then still taken against the same end); the weights depend on the times only
/// and serve every component.
pub fn loo_smoothing_shifts(
    ds: &Dataset,
    rows: &[usize],
    sg: &SavGol,
    raw: &[Mat<f64>],
) -> Result<Vec<LooShifts>> {
    let w = sg.window;
    let mut out: Vec<LooShifts> = raw
        .iter()
        .map(|t| LooShifts {
            n_out: t.ncols(),
            ..LooShifts::default()
        })
        .collect();
    let apply = |t: &Mat<f64>, weights: &(usize, Vec<f64>), orig: &dyn Fn(usize) -> usize, c| {
        weights
            .1
            .iter()
            .enumerate()
            .map(|(j, wj)| wj * t[(orig(weights.0 + j), c)])
            .sum::<f64>()
    };
    for (start, end, times) in segment_runs(ds, rows) {
        let full = sg.weights(&times)?;
        for i in start..end {
            // Rows whose window held i.
            let moved: Vec<usize> = (i.saturating_sub(w).max(start)..(i + w + 1).min(end))
                .filter(|&r| {
                    let (first, wr) = &full[r - start];
                    (start + first..start + first + wr.len()).contains(&i)
                })
                .filter(|&r| r != i)
                .collect();
            if moved.is_empty() {
                continue;
            }
            let lo = i.saturating_sub(2 * w + 1).max(start);
            let hi = (i + 2 * w + 2).min(end);
            let kept: Vec<usize> = (lo..hi).filter(|&r| r != i).collect();
            let t: Vec<f64> = kept.iter().map(|&r| times[r - start]).collect();
            let local = sg.weights(&t)?;
            for &r in &moved {
                let pos = kept.partition_point(|&q| q < r);
                for (sh, tc) in out.iter_mut().zip(raw) {
                    let delta: Vec<f64> = (0..tc.ncols())
                        .map(|c| {
                            apply(tc, &local[pos], &|q| kept[q], c)
                                - apply(tc, &full[r - start], &|q| start + q, c)
                        })
                        .collect();
                    if delta.iter().any(|v| *v != 0.0) {
                        sh.pairs.push((i as u32, r as u32));
                        sh.delta.extend(delta);
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Active cells of the training rows (see the module docs).
pub fn active_cells(ds: &Dataset, rows: &[usize], mask_min: u32, fraction: f64) -> Vec<usize> {
    let n = ds.n_cells();
    let mut count = vec![0usize; n];
    for &r in rows {
        for (c, cell) in ds.sample_cells(r).iter().enumerate() {
            if cell.total() >= mask_min {
                count[c] += 1;
            }
        }
    }
    let need = (fraction * rows.len() as f64).ceil().max(1.0) as usize;
    (0..n).filter(|&c| count[c] >= need).collect()
}

/// Build the (imputed, smoothed) training state of `rows` (sorted ascending).
pub fn training_state(ds: &Dataset, rows: &[usize], p: &RomParams) -> Result<TrainingState> {
    let mut state = unsmoothed_training_state(ds, rows, p)?;
    if let Some(sg) = &p.savgol {
        smooth_within_segments(ds, rows, &mut state.z, sg)?;
    }
    Ok(state)
}

/// [`training_state`] before the Savitzky–Golay smoothing (active cells, masked entries
/// imputed).
fn unsmoothed_training_state(ds: &Dataset, rows: &[usize], p: &RomParams) -> Result<TrainingState> {
    let mask_min = p.mask_min_particles.unwrap_or(ds.mask_min_particles);
    let active = active_cells(ds, rows, mask_min, p.active_fraction);
    if active.is_empty() {
        return Err(RomError::InvalidParameter {
            name: "mask_min_particles",
            msg: format!(
                "no cell holds {mask_min} particles in {:.0} % of the samples",
                100.0 * p.active_fraction
            ),
        });
    }
    let mut z = Vec::with_capacity(3);
    for comp in Component::ALL {
        let c = comp as usize;
        let mut m = Mat::from_fn(rows.len(), active.len(), |i, j| {
            let cell = ds.sample_cells(rows[i])[active[j]];
            if cell.total() >= mask_min {
                f64::from(cell.mean_u[c])
            } else {
                f64::NAN
            }
        });
        for j in 0..active.len() {
            let (s, k) = (0..rows.len())
                .map(|i| m[(i, j)])
                .filter(|v| !v.is_nan())
                .fold((0.0, 0usize), |(s, k), v| (s + v, k + 1));
            let mean = if k > 0 { s / k as f64 } else { 0.0 };
            for i in 0..rows.len() {
                if m[(i, j)].is_nan() {
                    m[(i, j)] = mean;
                }
            }
        }
        z.push(m);
    }
    Ok(TrainingState { active, z })
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::INFINITY;
    }
    v.sort_by(f64::total_cmp);
    v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
}

impl RomParams {
    /// Fit the ROM on the samples `rows` of `ds` (all samples when `None`).
    pub fn fit(&self, ds: &Dataset, rows: Option<&[usize]>) -> Result<Rom> {
        let all: Vec<usize>;
        let rows = match rows {
            Some(r) => r,
            None => {
                all = (0..ds.n_samples()).collect();
                &all
            }
        };
        if rows.len() < 3 {
            return Err(RomError::TooFewSamples {
                what: "ROM fit",
                needed: 3,
                found: rows.len(),
            });
        }
        if !(self.active_fraction > 0.0 && self.active_fraction <= 1.0) {
            return Err(RomError::InvalidParameter {
                name: "active_fraction",
                msg: format!("{} not in (0, 1]", self.active_fraction),
            });
        }
        // The smoothing for which the leave-one-out nugget choice needs the unsmoothed
        // state too (the RSD is not smoothed and needs none).
        let loo_smoothing = match (&self.savgol, self.kriging.nugget) {
            (Some(sg), NuggetRule::LeaveOneOut) if !self.kriging.zero_nugget => Some(sg),
            _ => None,
        };
        let mut state = unsmoothed_training_state(ds, rows, self)?;
        let raw_z = loo_smoothing.map(|_| state.z.clone());
        if let Some(sg) = &self.savgol {
            smooth_within_segments(ds, rows, &mut state.z, sg)?;
        }
        let pca: Vec<Pca> = state
            .z
            .par_iter()
            .map(|z| self.pca.fit(z.as_ref()))
            .collect::<Result<_>>()?;
        let scores: Vec<Mat<f64>> = pca
            .iter()
            .zip(&state.z)
            .map(|(p, z)| p.transform(z.as_ref()))
            .collect::<Result<_>>()?;
        let d = self.inputs.dims();
        let x = inputs_of(ds, rows, self.inputs);
        // The smoothed scores' leave-one-out shifts, for the nugget choice.
        let shifts: Vec<Option<LooShifts>> = match (loo_smoothing, &raw_z) {
            (Some(sg), Some(raw)) => {
                let t: Vec<Mat<f64>> = pca
                    .iter()
                    .zip(raw)
                    .map(|(p, z)| p.transform(z.as_ref()))
                    .collect::<Result<_>>()?;
                loo_smoothing_shifts(ds, rows, sg, &t)?
                    .into_iter()
                    .map(Some)
                    .collect()
            }
            _ => vec![None; scores.len()],
        };
        // Fitting units: groups of scores `(component, first, count)` fitted together by
        // [`OrdinaryKriging::fit_groups`] (one shared correlation under the leave-one-out
        // nugget rule).
        let mut jobs: Vec<Vec<(usize, usize, usize)>> = Vec::new();
        match self.grouping {
            Grouping::PerComponent => jobs.push(
                (0..scores.len())
                    .map(|c| (c, 0, scores[c].ncols()))
                    .collect(),
            ),
            Grouping::PerScore => {
                for (c, t) in scores.iter().enumerate() {
                    jobs.extend((0..t.ncols()).map(|a| vec![(c, a, 1)]));
                }
            }
        }
        let rsd_min = self.rsd_min_particles.unwrap_or(ds.rsd_min_particles);
        let rsd_all = ds.rsd_series(rsd_min);
        let rsd_rows: Vec<usize> = (0..rows.len())
            .filter(|&k| rsd_all[rows[k]].is_some())
            .collect();
        let (groups, rsd) = rayon::join(
            || {
                jobs.par_iter()
                    .map(|unit| {
                        let ys: Vec<Vec<Vec<f64>>> = unit
                            .iter()
                            .map(|&(c, first, n)| {
                                (first..first + n)
                                    .map(|a| (0..rows.len()).map(|i| scores[c][(i, a)]).collect())
                                    .collect()
                            })
                            .collect();
                        let sh: Vec<Option<LooShifts>> = unit
                            .iter()
                            .map(|&(c, first, n)| {
                                shifts[c].as_ref().map(|s| s.select(first..first + n))
                            })
                            .collect();
                        let parts: Vec<(&[Vec<f64>], Option<&LooShifts>)> = ys
                            .iter()
                            .zip(&sh)
                            .map(|(y, s)| (y.as_slice(), s.as_ref()))
                            .collect();
                        let fitted = OrdinaryKriging::fit_groups(&x, d, &parts, &self.kriging)?;
                        Ok(unit
                            .iter()
                            .zip(fitted)
                            .map(|(&(c, first, _), kriging)| ScoreGroup {
                                comp: c,
                                first,
                                kriging,
                            })
                            .collect::<Vec<_>>())
                    })
                    .collect::<Result<Vec<_>>>()
                    .map(|v| v.into_iter().flatten().collect::<Vec<_>>())
            },
            || -> Result<Option<OrdinaryKriging>> {
                if rsd_rows.len() < 3 {
                    return Ok(None);
                }
                let xr: Vec<f64> = rsd_rows
                    .iter()
                    .flat_map(|&k| x[k * d..(k + 1) * d].to_vec())
                    .collect();
                let y: Vec<f64> = rsd_rows.iter().filter_map(|&k| rsd_all[rows[k]]).collect();
                OrdinaryKriging::fit(&xr, d, &[y], &self.kriging).map(Some)
            },
        );
        let groups = groups?;
        let rsd = rsd?;
        // PLS of RSD on the leading scores (Eq. 9).
        let cols: Vec<(usize, usize)> = (0..3)
            .flat_map(|c| {
                (0..self.pls_scores_per_component.min(pca[c].n_components())).map(move |a| (c, a))
            })
            .collect();
        let pls = if rsd_rows.len() > cols.len() + 1 && !cols.is_empty() {
            let xm = Mat::from_fn(rsd_rows.len(), cols.len(), |i, j| {
                scores[cols[j].0][(rsd_rows[i], cols[j].1)]
            });
            let ym = Mat::from_fn(rsd_rows.len(), 1, |i, _| {
                rsd_all[rows[rsd_rows[i]]].unwrap_or(0.0)
            });
            let a = self.pls_components.clamp(1, cols.len());
            PlsParams::new(a)
                .fit(xm.as_ref(), ym.as_ref())
                .ok()
                .map(|p| (p, cols))
        } else {
            None
        };
        let t2_limit = pca
            .iter()
            .zip(&scores)
            .map(|(p, t)| {
                let v = (0..t.nrows())
                    .map(|i| p.hotelling_t2(&(0..t.ncols()).map(|a| t[(i, a)]).collect::<Vec<_>>()))
                    .collect();
                percentile(v, 0.99)
            })
            .collect();
        let mut input_lo = vec![f64::INFINITY; d];
        let mut input_hi = vec![f64::NEG_INFINITY; d];
        for row in x.chunks_exact(d) {
            for k in 0..d {
                input_lo[k] = input_lo[k].min(row[k]);
                input_hi[k] = input_hi[k].max(row[k]);
            }
        }
        let transport = if self.transport.enabled {
            Some(TransportRom::fit(ds, rows, self)?)
        } else {
            None
        };
        Ok(Rom {
            transport,
            params: self.clone(),
            mesh: ds.mesh.clone(),
            active: state.active,
            pca,
            groups,
            rsd,
            pls,
            t2_limit,
            input_lo,
            input_hi,
            n_train: rows.len(),
            dataset: ds.name.clone(),
        })
    }
}

/// Predicted scores per component and their Kriging variances.
pub type ScoresWithVariance = (Vec<Vec<f64>>, Vec<Vec<f64>>);

/// File magic of a fitted model.
pub const MODEL_MAGIC: &[u8; 8] = b"DEROMMD\n";
/// Fitted-model format version.
pub const MODEL_VERSION: u32 = 1;

/// Most decompressed JSON bytes a model file may hold (1 GiB). The cached full-blender
/// model is about 5 MB compressed.
pub const MAX_MODEL_JSON_BYTES: u64 = 1 << 30;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RomFile {
    format: String,
    params: RomParams,
    mesh: Mesh,
    active: Vec<usize>,
    pca: Vec<Pca>,
    groups: Vec<(usize, usize, KrigingParts)>,
    rsd: Option<KrigingParts>,
    pls: Option<(Pls, Vec<(usize, usize)>)>,
    t2_limit: Vec<f64>,
    input_lo: Vec<f64>,
    input_hi: Vec<f64>,
    n_train: usize,
    dataset: String,
    #[serde(default)]
    transport: Option<TransportParts>,
}

impl Rom {
    /// Position of the time-since-change input.
    fn t_index(&self) -> usize {
        self.params.inputs.dims() - 1
    }

    /// Position of the rpm input.
    fn rpm_index(&self) -> usize {
        self.params.inputs.dims() - 2
    }

    /// Number of kept scores per component.
    pub fn n_scores(&self) -> Vec<usize> {
        self.pca.iter().map(Pca::n_components).collect()
    }

    /// A predictor with its own scratch space (one per thread).
    pub fn predictor(&self) -> Predictor<'_> {
        Predictor {
            rom: self,
            ws: Workspace::default(),
            x: vec![0.0; self.params.inputs.dims()],
            scores: self
                .pca
                .iter()
                .map(|p| vec![0.0; p.n_components()])
                .collect(),
            group_out: vec![
                0.0;
                self.groups
                    .iter()
                    .map(|g| g.kriging.n_outputs())
                    .max()
                    .unwrap_or(0)
            ],
            cells: vec![0.0; self.active.len()],
            transport: self.transport.as_ref().map(TransportRom::scratch),
        }
    }

    /// Check a query against the fitted ranges; returns the (possibly clamped) query.
    pub fn check_query(&self, q: Query) -> Result<(Query, FieldStatus)> {
        let mut st = FieldStatus::default();
        if !(q.rpm.is_finite() && q.prev_rpm.is_finite() && q.t_since_change_s.is_finite())
            || q.t_since_change_s < 0.0
        {
            return Err(RomError::InvalidParameter {
                name: "query",
                msg: format!("{q:?} is not finite with t >= 0"),
            });
        }
        let mut q = q;
        let (lo, hi) = (
            self.input_lo[self.rpm_index()],
            self.input_hi[self.rpm_index()],
        );
        let check = |name: &'static str, v: f64, st: &mut FieldStatus| -> Result<()> {
            if v < lo - 1e-9 || v > hi + 1e-9 {
                if !self.params.allow_extrapolation {
                    return Err(RomError::OutOfRange {
                        name,
                        value: v,
                        min: lo,
                        max: hi,
                    });
                }
                st.extrapolated = true;
            }
            Ok(())
        };
        check("rpm", q.rpm, &mut st)?;
        if self.params.inputs == InputSet::History {
            check("previous rpm", q.prev_rpm, &mut st)?;
        }
        let t_max = self.input_hi[self.t_index()];
        if q.t_since_change_s > t_max {
            q.t_since_change_s = t_max;
            st.settled_hold = true;
        }
        Ok((q, st))
    }

    /// Kriging prediction of the RSD and its variance at `q` (`None` without an RSD model).
    pub fn predict_rsd(&self, q: Query) -> Result<Option<(f64, f64)>> {
        let (q, _) = self.check_query(q)?;
        let Some(k) = &self.rsd else { return Ok(None) };
        let mut x = vec![0.0; self.params.inputs.dims()];
        self.params.inputs.fill(q, &mut x);
        let (f, v) = k.predict_with_variance(&x);
        Ok(Some((f[0], v[0])))
    }

    /// Predicted scores of every component with their Kriging variances.
    pub fn predict_scores_with_variance(&self, q: Query) -> Result<ScoresWithVariance> {
        let (q, _) = self.check_query(q)?;
        let mut x = vec![0.0; self.params.inputs.dims()];
        self.params.inputs.fill(q, &mut x);
        let mut t: Vec<Vec<f64>> = self
            .pca
            .iter()
            .map(|p| vec![0.0; p.n_components()])
            .collect();
        let mut v = t.clone();
        for g in &self.groups {
            let (f, var) = g.kriging.predict_with_variance(&x);
            t[g.comp][g.first..g.first + f.len()].copy_from_slice(&f);
            v[g.comp][g.first..g.first + var.len()].copy_from_slice(&var);
        }
        Ok((t, v))
    }

    /// PLS estimate of the RSD from per-component scores (Eq. 9).
    pub fn rsd_from_scores(&self, scores: &[Vec<f64>]) -> Option<f64> {
        let (pls, cols) = self.pls.as_ref()?;
        let x: Vec<f64> = cols.iter().map(|&(c, a)| scores[c][a]).collect();
        Some(pls.predict_row(&x)[0])
    }

    /// Project a full field (component-major, `3 · n_cells`) onto the scores.
    pub fn project(&self, field: &[f64]) -> Vec<Vec<f64>> {
        let n = self.mesh.n_cells();
        (0..3)
            .map(|c| {
                let z = Mat::from_fn(1, self.active.len(), |_, j| field[c * n + self.active[j]]);
                match self.pca[c].transform(z.as_ref()) {
                    Ok(t) => (0..t.ncols()).map(|a| t[(0, a)]).collect(),
                    Err(_) => vec![0.0; self.pca[c].n_components()],
                }
            })
            .collect()
    }

    /// Save atomically (gzip-compressed JSON after a magic and version).
    pub fn save(&self, path: &Path) -> Result<()> {
        let file = RomFile {
            format: "derom-model".into(),
            params: self.params.clone(),
            mesh: self.mesh.clone(),
            active: self.active.clone(),
            pca: self.pca.clone(),
            groups: self
                .groups
                .iter()
                .map(|g| (g.comp, g.first, g.kriging.parts()))
                .collect(),
            rsd: self.rsd.as_ref().map(OrdinaryKriging::parts),
            pls: self.pls.clone(),
            t2_limit: self.t2_limit.clone(),
            input_lo: self.input_lo.clone(),
            input_hi: self.input_hi.clone(),
            n_train: self.n_train,
            dataset: self.dataset.clone(),
            transport: self.transport.as_ref().map(TransportRom::parts),
        };
        dem::io::write_atomic(path, |w| {
            w.write_all(MODEL_MAGIC)?;
            w.write_all(&MODEL_VERSION.to_le_bytes())?;
            let mut gz = flate2::write::GzEncoder::new(w, flate2::Compression::new(6));
            serde_json::to_writer(&mut gz, &file).map_err(std::io::Error::other)?;
            gz.finish()?;
            Ok(())
        })?;
        Ok(())
    }

    /// Load a model saved by [`Rom::save`].
    pub fn load(path: &Path) -> Result<Rom> {
        let f = std::fs::File::open(path).map_err(|e| RomError::io(path, e))?;
        Self::read_from(std::io::BufReader::new(f), path)
    }

    /// [`Rom::load`] from any reader; `path` names it in errors. At most
    /// [`MAX_MODEL_JSON_BYTES`] of decompressed JSON are read, so a corrupt or hostile file
    /// (a gzip bomb) cannot make the reader allocate more than that bound plus the model it
    /// describes.
    #[cfg_attr(
        not(test),
        deny(
            clippy::unwrap_used,
            clippy::expect_used,
            clippy::indexing_slicing,
            clippy::panic
        )
    )]
    pub fn read_from(mut r: impl Read, path: &Path) -> Result<Rom> {
        let mut head = [0u8; 12];
        r.read_exact(&mut head)
            .map_err(|e| RomError::format(path, "magic", e.to_string()))?;
        if head.get(..8) != Some(MODEL_MAGIC.as_slice()) {
            return Err(RomError::format(
                path,
                "magic",
                "not a derom model (bad magic)",
            ));
        }
        let version = u32::from_le_bytes([head[8], head[9], head[10], head[11]]);
        if version != MODEL_VERSION {
            return Err(RomError::Version {
                path: path.into(),
                found: version,
                expected: MODEL_VERSION,
            });
        }
        let mut json = Vec::new();
        flate2::read::GzDecoder::new(r)
            .take(MAX_MODEL_JSON_BYTES + 1)
            .read_to_end(&mut json)
            .map_err(|e| RomError::format(path, "model", e.to_string()))?;
        if json.len() as u64 > MAX_MODEL_JSON_BYTES {
            return Err(RomError::format(
                path,
                "model",
                format!("more than {MAX_MODEL_JSON_BYTES} bytes of JSON once decompressed"),
            ));
        }
        let file: RomFile = serde_json::from_slice(&json)
            .map_err(|e| RomError::format(path, "model", e.to_string()))?;
        let bad = |f: &str, m: &str| RomError::format(path, f, m);
        if file.format != "derom-model" {
            return Err(bad("format", "expected \"derom-model\""));
        }
        file.mesh
            .check()
            .map_err(|e| RomError::format(path, "mesh", e.to_string()))?;
        let n = file.mesh.n_cells();
        if file.pca.len() != 3
            || file.active.iter().any(|&c| c >= n)
            || file.pca.iter().any(|p| p.n_vars() != file.active.len())
        {
            return Err(bad("pca/active", "inconsistent with the mesh"));
        }
        // Reconstruction reads `mean` and `scale` per variable, T² `score_var` per score.
        for (c, p) in file.pca.iter().enumerate() {
            p.check()
                .map_err(|m| RomError::format(path, format!("pca[{c}]"), m))?;
        }
        let d = file.params.inputs.dims();
        if file.input_lo.len() != d || file.input_hi.len() != d || file.t2_limit.len() != 3 {
            return Err(bad("inputs", "input ranges do not match the input set"));
        }
        let mut groups = Vec::with_capacity(file.groups.len());
        for (c, first, parts) in file.groups {
            let n_components = file.pca.get(c).map(Pca::n_components);
            let end = first.checked_add(parts.y.len());
            let inside = matches!((end, n_components), (Some(e), Some(nc)) if e <= nc);
            if c >= 3 || parts.dims != d || !inside {
                return Err(bad("groups", "score group outside its component"));
            }
            groups.push(ScoreGroup {
                comp: c,
                first,
                kriging: OrdinaryKriging::assemble(parts)?,
            });
        }
        if file
            .rsd
            .as_ref()
            .is_some_and(|r| r.dims != d || r.y.len() != 1)
        {
            return Err(bad(
                "rsd",
                "the RSD model needs the input set and one output",
            ));
        }
        let rsd = file.rsd.map(OrdinaryKriging::assemble).transpose()?;
        if let Some((pls, cols)) = &file.pls {
            // `rsd_from_scores` reads score `a` of component `c` for every column, then
            // `predict_row` the PLS means and coefficients of those columns.
            let in_scores = cols
                .iter()
                .all(|&(c, a)| file.pca.get(c).is_some_and(|p| a < p.n_components()));
            let shaped = pls.x_mean.len() == cols.len()
                && pls.coef.nrows() == cols.len()
                && pls.coef.ncols() == pls.y_mean.len()
                && !pls.y_mean.is_empty();
            if !(in_scores && shaped) {
                return Err(bad("pls", "columns or shapes inconsistent with the scores"));
            }
        }
        let transport = file
            .transport
            .map(|t| TransportRom::assemble(t, n, 3))
            .transpose()
            .map_err(|e| RomError::format(path, "transport", e.to_string()))?;
        Ok(Rom {
            transport,
            params: file.params,
            mesh: file.mesh,
            active: file.active,
            pca: file.pca,
            groups,
            rsd,
            pls: file.pls,
            t2_limit: file.t2_limit,
            input_lo: file.input_lo,
            input_hi: file.input_hi,
            n_train: file.n_train,
            dataset: file.dataset,
        })
    }
}

/// Allocation-free full-field prediction (one per thread).
pub struct Predictor<'a> {
    rom: &'a Rom,
    ws: Workspace,
    x: Vec<f64>,
    scores: Vec<Vec<f64>>,
    group_out: Vec<f64>,
    cells: Vec<f64>,
    transport: Option<TransportScratch>,
}

impl Predictor<'_> {
    /// The model.
    pub fn rom(&self) -> &Rom {
        self.rom
    }

    /// Scores of the last prediction.
    pub fn scores(&self) -> &[Vec<f64>] {
        &self.scores
    }

    /// Predict the field (Eq. 7) for `q` into `out` (`3 · n_cells`, component-major).
    pub fn predict_into(&mut self, q: Query, out: &mut [f64]) -> Result<FieldStatus> {
        let rom = self.rom;
        let n = rom.mesh.n_cells();
        if out.len() != 3 * n {
            return Err(RomError::DimensionMismatch {
                what: "field buffer",
                expected: 3 * n,
                found: out.len(),
            });
        }
        let (q, mut st) = rom.check_query(q)?;
        rom.params.inputs.fill(q, &mut self.x);
        for g in &rom.groups {
            let k = g.kriging.n_outputs();
            g.kriging
                .predict_into(&self.x, &mut self.ws, &mut self.group_out[..k]);
            self.scores[g.comp][g.first..g.first + k].copy_from_slice(&self.group_out[..k]);
        }
        out.fill(0.0);
        for c in 0..3 {
            rom.pca[c].reconstruct_into(&self.scores[c], &mut self.cells);
            for (j, &cell) in rom.active.iter().enumerate() {
                out[c * n + cell] = self.cells[j];
            }
            let t2 =
                rom.pca[c].hotelling_t2(&self.scores[c]) / rom.t2_limit[c].max(f64::MIN_POSITIVE);
            st.t2_ratio = st.t2_ratio.max(t2);
        }
        Ok(st)
    }

    /// Kriging RSD at `q` without its variance (`None` without an RSD model).
    pub fn rsd(&mut self, q: Query) -> Result<Option<f64>> {
        let rom = self.rom;
        let (q, _) = rom.check_query(q)?;
        let Some(k) = &rom.rsd else { return Ok(None) };
        rom.params.inputs.fill(q, &mut self.x);
        let mut o = [0.0];
        k.predict_into(&self.x, &mut self.ws, &mut o);
        Ok(Some(o[0]))
    }
}

impl Predictor<'_> {
    /// Predict the transport fields for `q` (see [`crate::transport`]): `n` gets
    /// `n_cells` counts, `j` `3 · n_cells` flux densities (particles·m/s, component-major).
    /// Errors: a model without transport fields, a buffer of the wrong length, a query the
    /// fitted ranges refuse.
    pub fn transport_into(
        &mut self,
        q: Query,
        n: &mut [f64],
        j: &mut [f64],
    ) -> Result<FieldStatus> {
        let rom = self.rom;
        let nc = rom.mesh.n_cells();
        if n.len() != nc || j.len() != 3 * nc {
            return Err(RomError::DimensionMismatch {
                what: "transport buffers",
                expected: 4 * nc,
                found: n.len() + j.len(),
            });
        }
        let (Some(t), Some(scratch)) = (&rom.transport, self.transport.as_mut()) else {
            return Err(RomError::InvalidParameter {
                name: "transport",
                msg: "this model has no transport fields (fit it again)".into(),
            });
        };
        let (q, st) = rom.check_query(q)?;
        t.predict_into(&q, scratch, n, j);
        Ok(st)
    }
}

impl VelocityField for Predictor<'_> {
    fn mesh(&self) -> &Mesh {
        &self.rom.mesh
    }

    fn rpm_range(&self) -> (f64, f64) {
        let k = self.rom.rpm_index();
        (self.rom.input_lo[k], self.rom.input_hi[k])
    }

    fn settling_horizon_s(&self) -> f64 {
        self.rom.input_hi[self.rom.t_index()]
    }

    fn is_active(&self, cell: usize) -> bool {
        self.rom.active.binary_search(&cell).is_ok()
    }

    fn velocity_into(&mut self, q: Query, out: &mut [f64]) -> field::Result<FieldStatus> {
        Ok(self.predict_into(q, out)?)
    }

    fn has_transport(&self) -> bool {
        self.rom.transport.is_some()
    }

    fn carries_transport(&self, cell: usize) -> bool {
        self.rom
            .transport
            .as_ref()
            .is_some_and(|t| t.is_modelled(cell))
    }

    fn transport_feed_rate(&self) -> f64 {
        self.rom
            .transport
            .as_ref()
            .map_or(0.0, |t| t.feed_rate_per_s)
    }

    fn transport_into(
        &mut self,
        q: Query,
        n: &mut [f64],
        j: &mut [f64],
    ) -> field::Result<FieldStatus> {
        Ok(Predictor::transport_into(self, q, n, j)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dem::synthetic::{dataset, SyntheticSpec};

    fn fitted() -> (Dataset, Rom) {
        let ds = dataset(&SyntheticSpec {
            mesh: (2, 4, 4),
            samples_per_level: 20,
            ..Default::default()
        });
        let rom = RomParams::default().fit(&ds, None).unwrap();
        (ds, rom)
    }

    #[test]
    fn save_load_round_trip_predicts_identically() {
        let (ds, rom) = fitted();
        let dir = std::env::temp_dir().join(format!("derom-model-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("m.drom");
        rom.save(&p).unwrap();
        let back = Rom::load(&p).unwrap();
        let q = Query {
            prev_rpm: 60.0,
            rpm: 130.0,
            t_since_change_s: 0.75,
        };
        let n = 3 * ds.n_cells();
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        rom.predictor().predict_into(q, &mut a).unwrap();
        back.predictor().predict_into(q, &mut b).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= 1e-12 * (1.0 + x.abs()));
        }
        std::fs::write(dir.join("bad"), b"DEROMMD\n\x07\0\0\0").unwrap();
        let e = Rom::load(&dir.join("bad")).unwrap_err().to_string();
        assert!(
            e.contains("format version 7") && e.contains("reads version 1"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The bytes of `rom` saved, with its JSON changed by `edit`.
    fn edited_model(rom: &Rom, edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
        use std::io::Write;
        let dir = std::env::temp_dir().join(format!("derom-model-edit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("m.drom");
        rom.save(&p).unwrap();
        let saved = std::fs::read(&p).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        let mut json = Vec::new();
        flate2::read::GzDecoder::new(&saved[12..])
            .read_to_end(&mut json)
            .unwrap();
        let mut v: serde_json::Value = serde_json::from_slice(&json).unwrap();
        edit(&mut v);
        let mut gz =
            flate2::write::GzEncoder::new(saved[..12].to_vec(), flate2::Compression::fast());
        gz.write_all(&serde_json::to_vec(&v).unwrap()).unwrap();
        gz.finish().unwrap()
    }

    #[test]
    fn inconsistent_model_files_are_refused() {
        let (_, rom) = fitted();
        assert!(rom.pls.is_some() && rom.rsd.is_some() && !rom.groups.is_empty());
        let load = |b: Vec<u8>| Rom::read_from(&b[..], Path::new("m.drom"));
        assert!(load(edited_model(&rom, |_| {})).is_ok());
        let err = |b: Vec<u8>| load(b).err().map(|e| e.to_string()).unwrap_or_default();
        // 2^22 cells per axis: the cell count overflowed (a panic in debug builds).
        let e = err(edited_model(&rom, |v| {
            for k in ["nx", "ny", "nz"] {
                v["mesh"][k] = (1u64 << 22).into();
            }
        }));
        assert!(e.contains("mesh") && e.contains("2^24"), "{e}");
        // A score group starting at usize::MAX: `first + len` overflowed.
        let e = err(edited_model(&rom, |v| v["groups"][0][1] = u64::MAX.into()));
        assert!(e.contains("groups"), "{e}");
        // A PLS column naming a score that does not exist: the model loaded, then
        // `rsd_from_scores` indexed past the scores.
        let e = err(edited_model(&rom, |v| {
            v["pls"][1][0] = serde_json::json!([0, 999]);
        }));
        assert!(e.contains("pls"), "{e}");
        let e = err(edited_model(&rom, |v| {
            v["pls"][1][0] = serde_json::json!([7, 0]);
        }));
        assert!(e.contains("pls"), "{e}");
        // PCA means shorter than the loadings: reconstruction indexed past them.
        let e = err(edited_model(&rom, |v| {
            v["pca"][1]["mean"].as_array_mut().unwrap().pop();
        }));
        assert!(e.contains("pca"), "{e}");
        // An RSD model with two outputs and no saved solution (so it is refitted on load):
        // it loaded, then `Predictor::rsd` wrote two outputs into a buffer of one.
        let e = err(edited_model(&rom, |v| {
            v["rsd"]["solution"] = serde_json::Value::Null;
            let y0 = v["rsd"]["y"][0].clone();
            v["rsd"]["y"].as_array_mut().unwrap().push(y0);
        }));
        assert!(e.contains("rsd"), "{e}");
    }

    #[test]
    fn out_of_range_rpm_is_refused_and_late_times_hold_the_settled_field() {
        let (ds, rom) = fitted();
        let mut pr = rom.predictor();
        let mut out = vec![0.0; 3 * ds.n_cells()];
        let e = pr
            .predict_into(
                Query {
                    prev_rpm: 100.0,
                    rpm: 300.0,
                    t_since_change_s: 1.0,
                },
                &mut out,
            )
            .unwrap_err();
        assert!(matches!(e, RomError::OutOfRange { name: "rpm", .. }), "{e}");
        let late = pr
            .predict_into(
                Query {
                    prev_rpm: 100.0,
                    rpm: 120.0,
                    t_since_change_s: 1e3,
                },
                &mut out,
            )
            .unwrap();
        assert!(late.settled_hold);
        let held = out.clone();
        let t_max = pr.settling_horizon_s();
        pr.predict_into(
            Query {
                prev_rpm: 100.0,
                rpm: 120.0,
                t_since_change_s: t_max,
            },
            &mut out,
        )
        .unwrap();
        assert_eq!(held, out);
        assert!(pr
            .predict_into(
                Query {
                    prev_rpm: 100.0,
                    rpm: f64::NAN,
                    t_since_change_s: 1.0
                },
                &mut out
            )
            .is_err());
    }

    #[test]
    fn reconstruction_of_predicted_scores_is_the_field() {
        // Eq. 7: Z = T P' + z̄ for the predicted scores T.
        let (ds, rom) = fitted();
        let q = Query {
            prev_rpm: 44.0,
            rpm: 200.0,
            t_since_change_s: 0.3,
        };
        let mut pr = rom.predictor();
        let mut out = vec![0.0; 3 * ds.n_cells()];
        pr.predict_into(q, &mut out).unwrap();
        let (t, _) = rom.predict_scores_with_variance(q).unwrap();
        let n = ds.n_cells();
        for c in 0..3 {
            let mut z = vec![0.0; rom.active.len()];
            rom.pca[c].reconstruct_into(&t[c], &mut z);
            for (j, &cell) in rom.active.iter().enumerate() {
                assert!((z[j] - out[c * n + cell]).abs() < 1e-12);
            }
        }
    }
}
