//! The fit of a [`Rom`]: the training state (active cells, imputation, smoothing), then the
//! PCA, the Kriging surfaces of the scores and of the RSD, the PLS and the bounds a
//! prediction is checked against, one named step each ([`RomParams::fit`]).

use faer::Mat;
use rayon::prelude::*;

use super::{Grouping, Imputation, InputSet, Rom, RomParams, ScoreGroup, TrainingState};
use crate::error::{Result, RomError};
use crate::kriging::loo::LooShifts;
use crate::kriging::{NuggetRule, OrdinaryKriging};
use crate::pca::Pca;
use crate::pls::{Pls, PlsParams};
use crate::savgol::SavGol;
use crate::smoothing::{loo_smoothing_shifts, smooth_within_segments};
use crate::transport::TransportRom;
use dem::dataset::{Component, Dataset};
use field::Query;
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
    impute(ds, rows, p, &mut state)?;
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

/// Fill the masked entries of the unsmoothed `state` (cell means already there) by the rule
/// of [`RomParams::imputation`] ([`Imputation::LowRank`]: iterated low-rank imputation).
fn impute(ds: &Dataset, rows: &[usize], p: &RomParams, state: &mut TrainingState) -> Result<()> {
    if p.imputation != Imputation::LowRank {
        return Ok(());
    }
    let mask_min = p.mask_min_particles.unwrap_or(ds.mask_min_particles);
    let missing: Vec<(usize, usize)> = (0..rows.len())
        .flat_map(|i| (0..state.active.len()).map(move |j| (i, j)))
        .filter(|&(i, j)| ds.sample_cells(rows[i])[state.active[j]].total() < mask_min)
        .collect();
    if missing.is_empty() {
        return Ok(());
    }
    for z in &mut state.z {
        let sd = {
            let n = (z.nrows() * z.ncols()) as f64;
            let mean = (0..z.ncols())
                .flat_map(|j| (0..z.nrows()).map(move |i| (i, j)))
                .map(|(i, j)| z[(i, j)])
                .sum::<f64>()
                / n;
            let var = (0..z.ncols())
                .flat_map(|j| (0..z.nrows()).map(move |i| (i, j)))
                .map(|(i, j)| (z[(i, j)] - mean).powi(2))
                .sum::<f64>()
                / n;
            var.sqrt().max(f64::MIN_POSITIVE)
        };
        for _ in 0..50 {
            let mut s = [z.clone()];
            if let Some(sg) = &p.savgol {
                smooth_within_segments(ds, rows, &mut s, sg)?;
            }
            let [s] = s;
            let pca = p.pca.fit(s.as_ref())?;
            let t = pca.transform(s.as_ref())?;
            let mut row = vec![0.0; z.ncols()];
            let mut moved = 0.0f64;
            let mut last_i = usize::MAX;
            for &(i, j) in &missing {
                if i != last_i {
                    let ti: Vec<f64> = (0..t.ncols()).map(|a| t[(i, a)]).collect();
                    pca.reconstruct_into(&ti, &mut row);
                    last_i = i;
                }
                moved = moved.max((row[j] - z[(i, j)]).abs());
                z[(i, j)] = row[j];
            }
            if moved < 1e-6 * sd {
                break;
            }
        }
    }
    Ok(())
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::INFINITY;
    }
    v.sort_by(f64::total_cmp);
    v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
}

/// Fitting units: groups of scores `(component, first score, count)` fitted together by
/// [`OrdinaryKriging::fit_groups`] (one shared correlation under the leave-one-out nugget
/// rule).
type ScoreJob = Vec<(usize, usize, usize)>;

/// A fitted PLS with its regressor columns `(component, score)`, as [`Rom::pls`] holds it.
type PlsFit = (Pls, Vec<(usize, usize)>);

/// The training samples of a fit that have an RSD (Eq. 8).
struct RsdTraining {
    /// Positions `k` within the fit's rows (sample `rows[k]`).
    rows: Vec<usize>,
    /// Their RSD.
    values: Vec<f64>,
}

impl RsdTraining {
    /// The RSD of the samples `rows` of `ds` with at least `min_particles` particles.
    fn of(ds: &Dataset, rows: &[usize], min_particles: u32) -> RsdTraining {
        let all = ds.rsd_series(min_particles);
        let (rows, values) = (0..rows.len())
            .filter_map(|k| all[rows[k]].map(|v| (k, v)))
            .unzip();
        RsdTraining { rows, values }
    }
}

/// The parts of a [`Rom`] that [`RomParams::fit_velocity`] fits.
struct VelocityFit {
    active: Vec<usize>,
    t2_limit: Vec<f64>,
    pca: Vec<Pca>,
    groups: Vec<ScoreGroup>,
    rsd: Option<OrdinaryKriging>,
    pls: Option<(Pls, Vec<(usize, usize)>)>,
    pls_skipped: Option<String>,
    input_lo: Vec<f64>,
    input_hi: Vec<f64>,
}

impl RomParams {
    /// Fit the ROM on the samples `rows` of `ds` (all samples when `None`).
    ///
    /// Steps: check the settings; build the training state (active cells, masked entries
    /// imputed, smoothed within segments); fit a PCA per component; the smoothing-aware
    /// leave-one-out shifts of the scores (for the nugget choice); the Kriging surfaces of
    /// the scores and, alongside, of the RSD; the PLS of the RSD on the leading scores
    /// (skipped, with the reason in [`Rom::pls_skipped`], when it cannot be fitted); the
    /// Hotelling T² limits and input ranges; the transport fields.
    pub fn fit(&self, ds: &Dataset, rows: Option<&[usize]>) -> Result<Rom> {
        let all: Vec<usize>;
        let rows = match rows {
            Some(r) => r,
            None => {
                all = (0..ds.n_samples()).collect();
                &all
            }
        };
        self.check_fit(rows.len())?;
        // The transport fields do not depend on the velocity fields: both fits run side by
        // side from the start (each one parallel inside too; the model is the same bit for
        // bit either way).
        let (velocity, transport) = rayon::join(
            || self.fit_velocity(ds, rows),
            || {
                self.transport
                    .enabled
                    .then(|| {
                        TransportRom::fit(
                            ds,
                            rows,
                            &self.transport,
                            self.savgol.as_ref(),
                            &self.pca,
                            &self.kriging,
                        )
                    })
                    .transpose()
            },
        );
        let (v, transport) = (velocity?, transport?);
        Ok(Rom {
            transport,
            params: self.clone(),
            mesh: ds.mesh.clone(),
            active: v.active,
            t2_limit: v.t2_limit,
            pca: v.pca,
            groups: v.groups,
            rsd: v.rsd,
            pls: v.pls,
            pls_skipped: v.pls_skipped,
            input_lo: v.input_lo,
            input_hi: v.input_hi,
            n_train: rows.len(),
            dataset: ds.name.clone(),
        })
    }

    /// Everything of the ROM but the transport fields: the training state, the PCA per
    /// component, the leave-one-out shifts, the score surfaces and the RSD surface side by
    /// side, the PLS, the T² limits and the input ranges.
    fn fit_velocity(&self, ds: &Dataset, rows: &[usize]) -> Result<VelocityFit> {
        let loo_smoothing = self.loo_smoothing();
        let mut state = unsmoothed_training_state(ds, rows, self)?;
        impute(ds, rows, self, &mut state)?;
        let raw_z = loo_smoothing.map(|_| state.z.clone());
        if let Some(sg) = &self.savgol {
            smooth_within_segments(ds, rows, &mut state.z, sg)?;
        }
        let (pca, scores) = self.fit_pca(&state.z)?;
        let shifts = match (loo_smoothing, &raw_z) {
            (Some(sg), Some(raw)) => score_shifts(ds, rows, sg, &pca, raw)?,
            _ => vec![None; scores.len()],
        };
        let d = self.inputs.dims();
        let x = inputs_of(ds, rows, self.inputs);
        let rsd_min = self.rsd_min_particles.unwrap_or(ds.rsd_min_particles);
        let rsd_train = RsdTraining::of(ds, rows, rsd_min);
        let (groups, rsd) = rayon::join(
            || self.fit_score_groups(&x, &scores, &shifts),
            || self.fit_rsd_surface(&x, &rsd_train),
        );
        let (groups, rsd) = (groups?, rsd?);
        let (pls, pls_skipped) = match self.fit_pls(&pca, &scores, &rsd_train) {
            Ok(p) => (Some(p), None),
            Err(why) => (None, Some(why)),
        };
        let (input_lo, input_hi) = input_ranges(&x, d);
        Ok(VelocityFit {
            active: state.active,
            t2_limit: t2_limits(&pca, &scores),
            pca,
            groups,
            rsd,
            pls,
            pls_skipped,
            input_lo,
            input_hi,
        })
    }

    /// Refuse a fit on fewer than three samples or with an active fraction outside `(0, 1]`.
    fn check_fit(&self, n_rows: usize) -> Result<()> {
        if n_rows < 3 {
            return Err(RomError::TooFewSamples {
                what: "ROM fit",
                needed: 3,
                found: n_rows,
            });
        }
        if !(self.active_fraction > 0.0 && self.active_fraction <= 1.0) {
            return Err(RomError::InvalidParameter {
                name: "active_fraction",
                msg: format!("{} not in (0, 1]", self.active_fraction),
            });
        }
        Ok(())
    }

    /// The smoothing for which the leave-one-out nugget choice needs the unsmoothed state
    /// too (the RSD is not smoothed and needs none).
    fn loo_smoothing(&self) -> Option<&SavGol> {
        match (&self.savgol, self.kriging.nugget) {
            (Some(sg), NuggetRule::LeaveOneOut) if !self.kriging.zero_nugget => Some(sg),
            _ => None,
        }
    }

    /// A PCA per component of the training state `z`, and the training scores of each.
    fn fit_pca(&self, z: &[Mat<f64>]) -> Result<(Vec<Pca>, Vec<Mat<f64>>)> {
        let pca: Vec<Pca> = z
            .par_iter()
            .map(|z| self.pca.fit(z.as_ref()))
            .collect::<Result<_>>()?;
        let scores = pca
            .iter()
            .zip(z)
            .map(|(p, z)| p.transform(z.as_ref()))
            .collect::<Result<_>>()?;
        Ok((pca, scores))
    }

    /// The fitting units of the score surfaces, per the [`Grouping`].
    fn score_jobs(&self, scores: &[Mat<f64>]) -> Vec<ScoreJob> {
        match self.grouping {
            Grouping::PerComponent => vec![(0..scores.len())
                .map(|c| (c, 0, scores[c].ncols()))
                .collect()],
            Grouping::PerScore => scores
                .iter()
                .enumerate()
                .flat_map(|(c, t)| (0..t.ncols()).map(move |a| vec![(c, a, 1)]))
                .collect(),
        }
    }

    /// The Kriging surfaces of every score from the inputs `x` (`rows × dims`), one fitting
    /// unit ([`Self::score_jobs`]) per task.
    fn fit_score_groups(
        &self,
        x: &[f64],
        scores: &[Mat<f64>],
        shifts: &[Option<LooShifts>],
    ) -> Result<Vec<ScoreGroup>> {
        let units = self
            .score_jobs(scores)
            .par_iter()
            .map(|unit| self.fit_score_unit(x, unit, scores, shifts))
            .collect::<Result<Vec<_>>>()?;
        Ok(units.into_iter().flatten().collect())
    }

    /// The surfaces of one fitting unit.
    fn fit_score_unit(
        &self,
        x: &[f64],
        unit: &[(usize, usize, usize)],
        scores: &[Mat<f64>],
        shifts: &[Option<LooShifts>],
    ) -> Result<Vec<ScoreGroup>> {
        let n = x.len() / self.inputs.dims();
        let ys: Vec<Vec<Vec<f64>>> = unit
            .iter()
            .map(|&(c, first, k)| {
                (first..first + k)
                    .map(|a| (0..n).map(|i| scores[c][(i, a)]).collect())
                    .collect()
            })
            .collect();
        let sh: Vec<Option<LooShifts>> = unit
            .iter()
            .map(|&(c, first, k)| shifts[c].as_ref().map(|s| s.select(first..first + k)))
            .collect();
        let parts: Vec<(&[Vec<f64>], Option<&LooShifts>)> = ys
            .iter()
            .zip(&sh)
            .map(|(y, s)| (y.as_slice(), s.as_ref()))
            .collect();
        let fitted = OrdinaryKriging::fit_groups(x, self.inputs.dims(), &parts, &self.kriging)?;
        Ok(unit
            .iter()
            .zip(fitted)
            .map(|(&(comp, first, _), kriging)| ScoreGroup {
                comp,
                first,
                kriging,
            })
            .collect())
    }

    /// The Kriging surface of the RSD (`None` with fewer than three RSD samples).
    fn fit_rsd_surface(&self, x: &[f64], rsd: &RsdTraining) -> Result<Option<OrdinaryKriging>> {
        if rsd.rows.len() < 3 {
            return Ok(None);
        }
        let d = self.inputs.dims();
        let xr: Vec<f64> = rsd
            .rows
            .iter()
            .flat_map(|&k| x[k * d..(k + 1) * d].to_vec())
            .collect();
        OrdinaryKriging::fit(&xr, d, std::slice::from_ref(&rsd.values), &self.kriging).map(Some)
    }

    /// The PLS of the RSD on the leading scores (Eq. 9), or why it was not fitted (kept as
    /// [`Rom::pls_skipped`]).
    fn fit_pls(
        &self,
        pca: &[Pca],
        scores: &[Mat<f64>],
        rsd: &RsdTraining,
    ) -> std::result::Result<PlsFit, String> {
        let cols: Vec<(usize, usize)> = (0..3)
            .flat_map(|c| {
                (0..self.pls_scores_per_component.min(pca[c].n_components())).map(move |a| (c, a))
            })
            .collect();
        if cols.is_empty() {
            return Err("no score to regress on (pls_scores_per_component = 0)".into());
        }
        if rsd.rows.len() <= cols.len() + 1 {
            return Err(format!(
                "{} training samples with an RSD, but {} regressors need more than {}",
                rsd.rows.len(),
                cols.len(),
                cols.len() + 1
            ));
        }
        let xm = Mat::from_fn(rsd.rows.len(), cols.len(), |i, j| {
            scores[cols[j].0][(rsd.rows[i], cols[j].1)]
        });
        let ym = Mat::from_fn(rsd.rows.len(), 1, |i, _| rsd.values[i]);
        let a = self.pls_components.clamp(1, cols.len());
        match PlsParams::new(a).fit(xm.as_ref(), ym.as_ref()) {
            Ok(p) => Ok((p, cols)),
            Err(e) => Err(format!("the PLS fit failed: {e}")),
        }
    }
}

/// The smoothed scores' leave-one-out shifts ([`loo_smoothing_shifts`]) of every
/// component, from its unsmoothed training state `raw`.
fn score_shifts(
    ds: &Dataset,
    rows: &[usize],
    sg: &SavGol,
    pca: &[Pca],
    raw: &[Mat<f64>],
) -> Result<Vec<Option<LooShifts>>> {
    let t: Vec<Mat<f64>> = pca
        .iter()
        .zip(raw)
        .map(|(p, z)| p.transform(z.as_ref()))
        .collect::<Result<_>>()?;
    Ok(loo_smoothing_shifts(ds, rows, sg, &t)?
        .into_iter()
        .map(Some)
        .collect())
}

/// The 99th percentile of the training scores' Hotelling T² per component.
fn t2_limits(pca: &[Pca], scores: &[Mat<f64>]) -> Vec<f64> {
    pca.iter()
        .zip(scores)
        .map(|(p, t)| {
            let v = (0..t.nrows())
                .map(|i| p.hotelling_t2(&(0..t.ncols()).map(|a| t[(i, a)]).collect::<Vec<_>>()))
                .collect();
            percentile(v, 0.99)
        })
        .collect()
}

/// The lowest and highest value of every input over the rows of `x` (`rows × d`).
fn input_ranges(x: &[f64], d: usize) -> (Vec<f64>, Vec<f64>) {
    let mut lo = vec![f64::INFINITY; d];
    let mut hi = vec![f64::NEG_INFINITY; d];
    for row in x.chunks_exact(d) {
        for k in 0..d {
            lo[k] = lo[k].min(row[k]);
            hi[k] = hi[k].max(row[k]);
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_pls_fit_is_reported_not_dropped() {
        // An RSD constant over the samples leaves nothing for the PLS to explain.
        let p = RomParams::default();
        let pca = crate::pca::PcaParams::fixed(2);
        let z = Mat::from_fn(12, 4, |i, j| ((i * 7 + j * 3) % 5) as f64 + 0.1 * j as f64);
        let fitted = pca.fit(z.as_ref()).unwrap();
        let t = fitted.transform(z.as_ref()).unwrap();
        let pcas = vec![fitted.clone(), fitted.clone(), fitted];
        let scores = vec![t.clone(), t.clone(), t];
        let rsd = RsdTraining {
            rows: (0..12).collect(),
            values: vec![0.25; 12],
        };
        let why = p.fit_pls(&pcas, &scores, &rsd).err().unwrap_or_default();
        assert!(why.contains("PLS fit failed"), "{why}");
        // A varying RSD is fitted.
        let rsd = RsdTraining {
            rows: (0..12).collect(),
            values: (0..12).map(|i| 0.1 + 0.01 * (i % 4) as f64).collect(),
        };
        assert!(p.fit_pls(&pcas, &scores, &rsd).is_ok());
    }
}
