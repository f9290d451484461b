//! Cross-validation of the whole ROM pipeline: k-fold (seeded shuffle) and
//! leave-one-segment-out (grouped by constant-rpm segment).
//!
//! Inside each fold the pipeline — smoothing, active-cell selection, imputation, PCA,
//! variogram fits, Kriging, PLS — is refitted on the training samples only; held-out samples
//! are seen only as queries and targets.
//!
//! **Targets.** The reference for a velocity component is the DEM field smoothed the same
//! way (Savitzky–Golay within each segment over all samples: this defines what is being
//! modelled, and fits nothing), on the unmasked entries (cells holding at least
//! `mask_min_particles`) of the cells active in the whole dataset. RMSE against the raw,
//! unsmoothed cell averages is reported too. RSD targets are the raw Eq. 8 values.
//!
//! **Percent mean square error of prediction**, in two forms over all scored entries
//! `(sample i, cell j)` of all folds:
//!
//! ```text
//! PMSE_mean = 100 Σ (z_ij − ẑ_ij)² / Σ (z_ij − z̄_j)²      (z̄_j: mean of cell j over the scored samples)
//! PMSE_raw  = 100 Σ (z_ij − ẑ_ij)² / Σ z_ij²
//! ```
//! `PMSE_mean` is one minus the cross-validated Q²; `PMSE_raw` is relative to the raw sum
//! of squares, which is what a percentage of the signal's magnitude reads as. The seed
//! paper does not say which it used; both are reported beside its Tables 2–4.
//!
//! Beside every PMSE: its **noise floor**, the PMSE the targets' own sampling noise gives
//! (per-cell velocity variance over the count, through the same smoothing; binomial noise
//! of the RSD), the excess over it and the explained share of the explainable variance
//! ([`crate::noise`]).
//!
//! In leave-one-segment-out, holding out the segment with the highest or lowest rpm makes
//! its queries extrapolate; the fold models allow it and the report counts them.

use std::time::Instant;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Result, RomError};
use crate::model::{training_state, RomParams};
use dem::dataset::Dataset;
use field::Query;

/// How samples are split.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Folds {
    /// k folds of a seeded shuffle.
    KFold {
        /// Number of folds.
        k: usize,
        /// Shuffle seed.
        seed: u64,
    },
    /// One fold per constant-rpm segment.
    BySegment,
    /// One fold per campaign (leave-one-campaign-out): does the model carry to a DEM run
    /// it has not seen any of?
    ByCampaign,
}

impl Folds {
    /// Fold index of every sample.
    pub fn assign(&self, ds: &Dataset) -> Result<Vec<usize>> {
        let n = ds.n_samples();
        match *self {
            Folds::KFold { k, seed } => {
                if k < 2 || k > n {
                    return Err(RomError::InvalidParameter {
                        name: "folds",
                        msg: format!("{k} folds for {n} samples"),
                    });
                }
                let mut idx: Vec<usize> = (0..n).collect();
                idx.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
                let mut a = vec![0; n];
                for (pos, &i) in idx.iter().enumerate() {
                    a[i] = pos % k;
                }
                Ok(a)
            }
            Folds::BySegment => {
                let a = ds.segment_of_sample();
                if a.iter().max().copied().unwrap_or(0) < 1 {
                    return Err(RomError::InvalidParameter {
                        name: "folds",
                        msg: "one segment: nothing to hold out".into(),
                    });
                }
                Ok(a)
            }
            Folds::ByCampaign => {
                let a: Vec<usize> = ds.samples.iter().map(|s| s.campaign as usize).collect();
                let mut seen = vec![false; ds.campaigns.len()];
                for &c in &a {
                    if let Some(x) = seen.get_mut(c) {
                        *x = true;
                    }
                }
                if seen.iter().filter(|&&x| x).count() < 2 {
                    return Err(RomError::InvalidParameter {
                        name: "folds",
                        msg: "one campaign: nothing to hold out".into(),
                    });
                }
                Ok(a)
            }
        }
    }

    /// Name for reports.
    pub fn name(&self) -> String {
        match self {
            Folds::KFold { k, .. } => format!("{k}-fold"),
            Folds::BySegment => "leave-one-segment-out".into(),
            Folds::ByCampaign => "leave-one-campaign-out".into(),
        }
    }
}

/// Error figures of one quantity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Quantity (`u_x`, `u_y`, `u_z`, `RSD-Kriging`, `RSD-PLS`).
    pub name: String,
    /// PMSE relative to the sum of squares about the mean (%).
    pub pmse_mean_pct: f64,
    /// PMSE relative to the raw sum of squares (%).
    pub pmse_raw_pct: f64,
    /// Root mean square error (m/s for velocities, dimensionless for RSD).
    pub rmse: f64,
    /// RMSE against the unsmoothed DEM values (velocities only).
    pub rmse_unsmoothed: Option<f64>,
    /// Scored entries.
    pub n: usize,
    /// The PMSE the targets' sampling noise alone gives, about the mean (%; [`crate::noise`]).
    #[serde(default)]
    pub floor_mean_pct: Option<f64>,
    /// The same against the raw sum of squares (%).
    #[serde(default)]
    pub floor_raw_pct: Option<f64>,
    /// `PMSE_mean − floor_mean`: the error the model adds to the noise (%).
    #[serde(default)]
    pub excess_mean_pct: Option<f64>,
    /// `1 − (PMSE_mean − floor) / (100 − floor)`: share of the explainable variance explained.
    #[serde(default)]
    pub explained_share: Option<f64>,
}

#[derive(Default, Clone)]
struct Acc {
    sse: f64,
    /// Σ of the targets' noise variances over the scored entries.
    floor: f64,
    sse_raw_target: f64,
    ss_raw: f64,
    n: usize,
}

/// Cross-validation report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CvReport {
    /// Dataset name.
    pub dataset: String,
    /// Split.
    pub scheme: String,
    /// Inputs used.
    pub inputs: String,
    /// Number of folds.
    pub n_folds: usize,
    /// Components kept per velocity component in a fit on all samples.
    pub n_components: Vec<usize>,
    /// Errors: u_x, u_y, u_z, then RSD-Kriging and RSD-PLS when available.
    pub errors: Vec<ErrorStats>,
    /// Queries that extrapolated in rpm.
    pub extrapolated_queries: usize,
    /// Wall time of the cross-validation (s).
    pub wall_s: f64,
    /// Fold of every sample (for peers to reuse).
    pub assignment: Vec<usize>,
}

/// Cross-validate `params` on `ds`.
pub fn cross_validate(ds: &Dataset, params: &RomParams, folds: Folds) -> Result<CvReport> {
    let start = Instant::now();
    let assignment = folds.assign(ds)?;
    let n_folds = assignment.iter().max().map_or(0, |m| m + 1);
    let all: Vec<usize> = (0..ds.n_samples()).collect();
    let mask_min = params.mask_min_particles.unwrap_or(ds.mask_min_particles);
    let rsd_min = params.rsd_min_particles.unwrap_or(ds.rsd_min_particles);
    // Targets: smoothed over all samples, every cell with any unmasked sample.
    let target_params = RomParams {
        active_fraction: f64::MIN_POSITIVE,
        ..params.clone()
    };
    let target = training_state(ds, &all, &target_params)?;
    let scored = crate::model::active_cells(ds, &all, mask_min, params.active_fraction);
    let n_cells = ds.n_cells();
    let mut target_col = vec![usize::MAX; n_cells];
    for (j, &c) in target.active.iter().enumerate() {
        target_col[c] = j;
    }
    let target_var = crate::noise::target_noise_variance(ds, &all, &target_params, &target)?;
    let rsd = ds.rsd_series(rsd_min);
    let rsd_var = crate::noise::rsd_noise_variance(ds, rsd_min, 1);
    let mut fold_params = params.clone();
    fold_params.allow_extrapolation = true;
    // The folds score velocities and RSD only: no transport fields.
    fold_params.transport.enabled = false;
    struct FoldOut {
        pred: Vec<(usize, Vec<f64>)>,
        rsd_k: Vec<(usize, f64)>,
        rsd_pls: Vec<(usize, f64)>,
        extrapolated: usize,
    }
    let outs: Vec<FoldOut> = (0..n_folds)
        .into_par_iter()
        .map(|f| -> Result<FoldOut> {
            let train: Vec<usize> = all
                .iter()
                .copied()
                .filter(|&i| assignment[i] != f)
                .collect();
            let test: Vec<usize> = all
                .iter()
                .copied()
                .filter(|&i| assignment[i] == f)
                .collect();
            let rom = fold_params.fit(ds, Some(&train))?;
            let mut pr = rom.predictor();
            let mut out = FoldOut {
                pred: Vec::new(),
                rsd_k: Vec::new(),
                rsd_pls: Vec::new(),
                extrapolated: 0,
            };
            for &i in &test {
                let s = &ds.samples[i];
                let q = Query {
                    prev_rpm: s.prev_rpm,
                    rpm: s.rpm,
                    t_since_change_s: s.t_since_change_s,
                };
                let mut field = vec![0.0; 3 * n_cells];
                let st = pr.predict_into(q, &mut field)?;
                if st.extrapolated {
                    out.extrapolated += 1;
                }
                out.pred.push((i, field));
                if rsd[i].is_some() {
                    if let Some(v) = pr.rsd(q)? {
                        out.rsd_k.push((i, v));
                    }
                    // PLS (Eq. 9): RSD from the scores of the held-out (smoothed) state.
                    let mut obs = vec![0.0; 3 * n_cells];
                    for c in 0..3 {
                        for (cell, &j) in target_col.iter().enumerate() {
                            if j != usize::MAX {
                                obs[c * n_cells + cell] = target.z[c][(i, j)];
                            }
                        }
                    }
                    if let Some(v) = rom.rsd_from_scores(&rom.project(&obs)) {
                        out.rsd_pls.push((i, v));
                    }
                }
            }
            Ok(out)
        })
        .collect::<Result<_>>()?;
    // Velocity errors.
    let mut errors = Vec::new();
    for c in 0..3 {
        let mut acc = Acc::default();
        let mut sum = vec![0.0; n_cells];
        let mut cnt = vec![0usize; n_cells];
        let mut entries: Vec<(usize, f64)> = Vec::new();
        for o in &outs {
            for (i, field) in &o.pred {
                let cells = ds.sample_cells(*i);
                for &cell in &scored {
                    if cells[cell].total() < mask_min {
                        continue;
                    }
                    let z = target.z[c][(*i, target_col[cell])];
                    acc.floor += target_var[c][(*i, target_col[cell])];
                    let zr = f64::from(cells[cell].mean_u[c]);
                    let e = z - field[c * n_cells + cell];
                    acc.sse += e * e;
                    acc.sse_raw_target += (zr - field[c * n_cells + cell]).powi(2);
                    acc.ss_raw += z * z;
                    acc.n += 1;
                    sum[cell] += z;
                    cnt[cell] += 1;
                    entries.push((cell, z));
                }
            }
        }
        let ss_mean: f64 = entries
            .iter()
            .map(|&(cell, z)| (z - sum[cell] / cnt[cell] as f64).powi(2))
            .sum();
        errors.push(stats(
            dem::dataset::Component::ALL[c].name(),
            &acc,
            ss_mean,
            true,
        ));
    }
    for (name, sel) in [("RSD-Kriging", 0usize), ("RSD-PLS", 1)] {
        let pairs: Vec<(usize, f64)> = outs
            .iter()
            .flat_map(|o| {
                if sel == 0 {
                    o.rsd_k.clone()
                } else {
                    o.rsd_pls.clone()
                }
            })
            .collect();
        if pairs.is_empty() {
            continue;
        }
        let ys: Vec<f64> = pairs.iter().filter_map(|(i, _)| rsd[*i]).collect();
        let mean = ys.iter().sum::<f64>() / ys.len() as f64;
        let mut acc = Acc::default();
        let mut ss_mean = 0.0;
        for ((i, p), y) in pairs.iter().zip(&ys) {
            acc.sse += (y - p).powi(2);
            acc.floor += rsd_var[*i].unwrap_or(0.0);
            acc.ss_raw += y * y;
            acc.n += 1;
            ss_mean += (y - mean).powi(2);
        }
        errors.push(stats(name, &acc, ss_mean, false));
    }
    // Components kept on all samples: the PCA step of a full fit, without its Kriging.
    let n_components = training_state(ds, &all, params)?
        .z
        .iter()
        .map(|z| params.pca.fit(z.as_ref()).map(|p| p.n_components()))
        .collect::<Result<Vec<_>>>()?;
    Ok(CvReport {
        dataset: ds.name.clone(),
        scheme: folds.name(),
        inputs: params.inputs.name().into(),
        n_folds,
        n_components,
        errors,
        extrapolated_queries: outs.iter().map(|o| o.extrapolated).sum(),
        wall_s: start.elapsed().as_secs_f64(),
        assignment,
    })
}

fn stats(name: &str, a: &Acc, ss_mean: f64, velocity: bool) -> ErrorStats {
    let n = a.n.max(1) as f64;
    let pmse_mean = if ss_mean > 0.0 {
        100.0 * a.sse / ss_mean
    } else {
        f64::NAN
    };
    let floor_mean = (ss_mean > 0.0).then(|| 100.0 * a.floor / ss_mean);
    ErrorStats {
        floor_mean_pct: floor_mean,
        floor_raw_pct: (a.ss_raw > 0.0).then(|| 100.0 * a.floor / a.ss_raw),
        excess_mean_pct: floor_mean.map(|f| pmse_mean - f),
        explained_share: floor_mean.and_then(|f| crate::noise::explained_share(pmse_mean, f)),
        name: name.into(),
        pmse_mean_pct: if ss_mean > 0.0 {
            100.0 * a.sse / ss_mean
        } else {
            f64::NAN
        },
        pmse_raw_pct: if a.ss_raw > 0.0 {
            100.0 * a.sse / a.ss_raw
        } else {
            f64::NAN
        },
        rmse: (a.sse / n).sqrt(),
        rmse_unsmoothed: velocity.then(|| (a.sse_raw_target / n).sqrt()),
        n: a.n,
    }
}

/// Published PMSE per quantity (%) and components kept per velocity component.
pub type PaperTable = (Vec<(&'static str, f64)>, [usize; 3]);

/// The seed paper's published percent MSE of prediction (10-fold CV).
///
/// Rogers, Hashemi & Ierapetritou, AIChE J. 60 (2014): Table 2 (periodic velocities),
/// Table 3 (periodic RSD, Kriging and PLS), Table 4 (full blender); components kept for
/// 95 %: periodic 18 / 3 / 3 (u_x / u_y / u_z), full blender 23 / 8 / 8. A DEM-v2 dataset of
/// a case (`periodic-case1-v2`) has the case's reference.
pub fn paper_reference(case: &str) -> Option<PaperTable> {
    match case.strip_suffix("-v2").unwrap_or(case) {
        "periodic-case1" => Some((
            vec![
                ("u_x", 0.13),
                ("u_y", 1.21),
                ("u_z", 0.48),
                ("RSD-Kriging", 0.51),
                ("RSD-PLS", 0.80),
            ],
            [18, 3, 3],
        )),
        "periodic-case2" => Some((
            vec![
                ("u_x", 0.22),
                ("u_y", 1.12),
                ("u_z", 0.65),
                ("RSD-Kriging", 0.55),
                ("RSD-PLS", 1.52),
            ],
            [18, 3, 3],
        )),
        "full-blender" => Some((
            vec![
                ("u_x", 0.55),
                ("u_y", 0.96),
                ("u_z", 1.13),
                ("RSD-Kriging", 1.07),
            ],
            [23, 8, 8],
        )),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dem::synthetic::{dataset, SyntheticSpec};

    fn small() -> Dataset {
        dataset(&SyntheticSpec {
            mesh: (2, 4, 4),
            samples_per_level: 20,
            ..Default::default()
        })
    }

    #[test]
    fn kfold_assignment_is_balanced_and_seeded() {
        let ds = small();
        let a = Folds::KFold { k: 10, seed: 1 }.assign(&ds).unwrap();
        let b = Folds::KFold { k: 10, seed: 1 }.assign(&ds).unwrap();
        assert_eq!(a, b);
        for f in 0..10 {
            assert_eq!(a.iter().filter(|&&x| x == f).count(), ds.n_samples() / 10);
        }
        let s = Folds::BySegment.assign(&ds).unwrap();
        assert_eq!(s.iter().max().copied(), Some(9));
    }

    #[test]
    fn leave_one_campaign_out_holds_out_whole_campaigns() {
        let mut ds = small();
        assert!(Folds::ByCampaign.assign(&ds).is_err());
        // The second half of the samples as a second campaign.
        let mut c = ds.campaigns[0].clone();
        c.name = "second".into();
        ds.campaigns.push(c);
        let half = ds.n_samples() / 2;
        for s in &mut ds.samples[half..] {
            s.campaign = 1;
        }
        let a = Folds::ByCampaign.assign(&ds).unwrap();
        assert!(a[..half].iter().all(|&f| f == 0) && a[half..].iter().all(|&f| f == 1));
        let r =
            cross_validate(&ds, &crate::model::RomParams::default(), Folds::ByCampaign).unwrap();
        assert_eq!(
            (r.scheme.as_str(), r.n_folds),
            ("leave-one-campaign-out", 2)
        );
        assert!(r.errors.iter().all(|e| e.pmse_mean_pct.is_finite()));
    }

    #[test]
    fn smooth_synthetic_field_validates_well() {
        let ds = small();
        let r =
            cross_validate(&ds, &RomParams::default(), Folds::KFold { k: 10, seed: 3 }).unwrap();
        for e in &r.errors[..3] {
            assert!(e.pmse_raw_pct < 5.0, "{e:?}");
        }
    }

    #[test]
    fn no_leakage_pure_noise_is_unpredictable() {
        // A field that is pure independent noise, unrelated to the inputs: a pipeline that
        // fits on held-out samples (zero-nugget Kriging reproduces its training data) would
        // score near 0 %; an honest one scores about 100 % (PMSE about the mean) or worse.
        let mut ds = small();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(99);
        for c in &mut ds.cells {
            for k in 0..3 {
                c.mean_u[k] = rand::Rng::gen_range(&mut rng, -1.0..1.0);
            }
        }
        let mut p = RomParams {
            savgol: None,
            ..Default::default()
        };
        p.kriging.zero_nugget = true;
        let r = cross_validate(&ds, &p, Folds::KFold { k: 5, seed: 1 }).unwrap();
        for e in &r.errors[..3] {
            assert!(e.pmse_mean_pct > 90.0, "leakage? {e:?}");
        }
    }

    #[test]
    fn fold_pca_is_fitted_on_training_rows_only() {
        // Held-out rows carry a huge value in one cell; a PCA fitted on all samples would
        // have its mean pulled towards it.
        let mut ds = small();
        let held: Vec<usize> = (0..ds.n_samples()).filter(|i| i % 5 == 0).collect();
        let n = ds.n_cells();
        for &i in &held {
            ds.cells[i * n].mean_u[0] = 1e3;
        }
        let train: Vec<usize> = (0..ds.n_samples()).filter(|i| i % 5 != 0).collect();
        let rom = RomParams::default().fit(&ds, Some(&train)).unwrap();
        let j = rom.active.iter().position(|&c| c == 0).unwrap();
        assert!(
            rom.pca[0].mean[j].abs() < 10.0,
            "PCA mean {}",
            rom.pca[0].mean[j]
        );
    }
}
