//! The transport fields of the ROM: what the PBM needs to move particles.
//!
//! Besides the cell-mean velocities (the paper's state space, kept for its tables and the
//! plots), the ROM predicts per mesh cell `c`
//!
//! ```text
//! N_c        particles in the cell (count, both materials)
//! J_a,c = N_c ū_a,c = Σ_{particles in c} u_a      (particles · m/s), a = x, y, z
//! ```
//!
//! `J` is the count-weighted flux density of the DEM: the particle flux through a face of
//! area `A_a = V / Δx_a` between cells `p` and `q` along axis `a` is `F ≈ ½ (J_a,p + J_a,q)
//! / Δx_a` (particles/s), so `J` carries the flux that the cell-mean velocity alone does not
//! (a mean velocity of a nearly empty cell carries almost nothing). Both fields are zero
//! where a cell holds no particles, so no sparse frame is filled in: the targets are the
//! binned values as they are, count-weighted by construction.
//!
//! The machinery is that of the velocity fields: Savitzky–Golay smoothing within
//! constant-rpm segments, PCA per field (the ROM's variance fraction), ordinary Kriging of
//! every score (Eqs. 1–5), the four fields sharing one correlation model (each score its own
//! sill and nugget under the leave-one-out rule).
//!
//! # Scale: the hold-up Kriged on its own
//! With [`TransportScale::Holdup`] (the default) the fields are split into a magnitude and
//! a shape. Per sample, with `H = Σ_c N_c` over the modelled cells and `g = H + 1`
//! (particles; the `+ 1` keeps an empty blender finite):
//!
//! ```text
//! ln g            one scalar Kriging surface (its own sill and nugget)
//! N_c / g, J_a,c / g   PCA and Kriging as above
//! N_c = g · (N_c / g)^,   J_a,c = g · (J_a,c / g)^       (the prediction)
//! ```
//!
//! The hold-up, which is what the PBM's steady state reproduces, is then Kriged directly
//! with errors relative to itself, instead of emerging from the PCA truncation (95 % of a
//! count field's variance is dominated by the low-rpm levels' thousands of particles, and
//! the 5 % left out is hundreds of particles at a level holding 700). `g > 0` by
//! construction. [`TransportScale::Absolute`] Krigs `N` and `J` as they are.
//!
//! # Inputs: the history relaxed toward the settled state
//! The transport fields are Kriged from
//!
//! ```text
//! x = ( rpm,  (prev_rpm − rpm) w,  w ),   w = (e^{−t/τ_s} − e^{−3})⁺ / (1 − e^{−3})
//! ```
//!
//! (`t` the time since the change, s): `w` falls from 1 at the change to 0 at `3 τ_s`.
//!
//! with `τ_s` = [`TransportParams::settling_tau_s`] (10 s by default: the DEM's hold-up
//! settles within 3–8 s after rises in rpm and 13–25 s after falls). Past `3 τ_s` a state
//! counts as settled: every settled state at one rpm maps to the same point `(rpm, 0, 0)`
//! whatever came before, where the 20–100 s holds of every campaign put their samples, so
//! they all inform the settled counts, and a query long after a change never leaves the data
//! in `t` (where ordinary Kriging would revert to the mean of all counts, a hold-up far from
//! any level's).
//!
//! ## Binned training inputs
//! With [`TransportParams::w_step`] `δ > 0` (default [`W_STEP`], 0.01) the training
//! samples' `w` is rounded to the nearest multiple of `δ` (and `(prev_rpm − rpm) w` with
//! it); predictions use the exact `w`. The samples of one change that fall in one bin then
//! share an input, and Kriging with replicated inputs solves on the distinct inputs only:
//! at most `1/δ + 1` per change instead of one per 0.1 s sample. On the stored full
//! blender that is 1,768 distinct inputs against 6,171 (894 at `δ = 0.02`; `cargo run
//! --release -p rom --example transport_fit -- data/dem/full-blender.drds` prints them).
//! The shift in time is at most `τ_s δ/(2 w)`, 0.05 s just after a change at `τ_s` = 10 s
//! and more as `w` falls, where the fields change more slowly in proportion. At `δ = 0.02`
//! the settled hold-up the ROM extrapolates below its data (50 rpm, where the stored
//! campaigns hold no settled level) fell below the 100 rpm one (`scenarios/rtd-study.toml`:
//! 7,619 against 8,172); at 0.01 and 0.005 it stays above, as unbinned and as the DEM-v2
//! campaigns measure (docs/transport.md, docs/benchmarks.md).
//!
//! ## The settling time grows with the residence time
//! With [`TransportParams::settle_by_residence`] (the default) `τ_s` depends on the rpm:
//!
//! ```text
//! τ_s(rpm) = max( settling_tau_s,  f · H∞(rpm) / F )
//! ```
//!
//! (`f` = [`TransportParams::residence_fraction`], 1 by default)
//!
//! with `H∞(rpm)` the settled hold-up the ROM itself predicts at `(rpm, 0, 0)` and `F` the
//! training campaigns' feed rate (particles/s): `H∞/F` is the level's mean residence time,
//! and a hold-up relaxes to its new level on that time scale. At 163–250 rpm (τ ≤ 7 s) the
//! floor of 10 s holds; the model of the stored full blender has `τ_s` = 17.3 s at 133 rpm
//! (settled after 52 s), and fitted with the DEM-v2 campaigns too, 41.8 s at 89 rpm (125 s). A fixed 30 s put the DEM's unsettled low-rpm samples at
//! the settled point. The fit is two passes: the first Krigs the hold-up surface alone with
//! `τ_s = settling_tau_s` (low-rank beyond the solver's own exact limit) and reads `H∞` at
//! every distinct training rpm (the settled point does not depend on `τ_s`); the second fits
//! every surface on the inputs relaxed with the resulting table, which the model keeps
//! (linear in rpm between its points, constant beyond). Only with
//! [`TransportScale::Holdup`] and a feed (`H∞` is its surface).
//!
//! Modelled cells: every cell whose mean count over the training samples is at least
//! [`TransportParams::min_mean_count`] (0.2 particles by default: a cell that holds a handful
//! of particles at some levels and none at others is kept; one that is essentially never
//! visited is not). Physicality of predictions (counts ≥ 0, fluxes consistent with
//! continuity and non-negative rates) is enforced by the consumer, the PBM's flux closure,
//! which knows the compartments and the feed.

use faer::Mat;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Result, RomError};
use crate::kriging::loo::LooShifts;
use crate::kriging::KrigingParams;
use crate::kriging::{KrigingParts, NuggetRule, OrdinaryKriging, Workspace};
use crate::pca::{Pca, PcaParams};
use crate::savgol::SavGol;
use crate::smoothing::{loo_smoothing_shifts, smooth_within_segments};
use dem::dataset::Dataset;

/// Number of transport fields: `N`, `J_x`, `J_y`, `J_z`.
pub const N_FIELDS: usize = 4;

/// Names of the transport fields, in order.
pub const FIELD_NAMES: [&str; N_FIELDS] = ["N", "J_x", "J_y", "J_z"];

/// Default of [`TransportParams::max_exact`]: under `Solver::Auto` the transport fields are
/// solved exactly while no dense factor exceeds this many rows (or the solver's own
/// `max_exact`, whichever is larger), and low-rank with [`TransportParams::rank`] basis
/// samples beyond.
///
/// The PBM integrates these fields for hundreds of seconds, so a low-rank bias accumulates
/// in the hold-up. On the stored full blender (5,413 distinct transport inputs) with the
/// hold-up scale, 1,000 basis samples give the settled levels as well as the exact solve
/// (mean absolute difference from the DEM 2.7 % against 2.5 %, `docs/solver-choice.md`)
/// but not the transients: whole-run RMSE of `full-w08-a` 17.0 % of the DEM mean against
/// 8.7 % in-sample, and `full-w08-j` at 250 rpm −46.3 % against +6.6 % left out of the fit
/// (`scripts/compare_campaigns.sh`, `docs/benchmarks.md`). So the exact solve stays.
pub const TRANSPORT_MAX_EXACT: usize = 10_000;

/// Default of [`TransportParams::rank`], where the transport fields go low-rank: 1,000 basis
/// samples. At 700 (the velocity fields' rank) the settled hold-up at 239 rpm falls to
/// −6.3 % of the DEM (−0.1 % exact).
pub const TRANSPORT_RANK: usize = 1_000;

/// How the transport fields are scaled before PCA (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TransportScale {
    /// `N` and `J` as they are (the form of models written before the choice existed).
    #[default]
    Absolute,
    /// `ln(H + 1)` Kriged on its own, the fields divided by `H + 1`.
    Holdup,
}

/// Settings of the transport fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransportParams {
    /// Fit the transport fields at all.
    pub enabled: bool,
    /// A cell is modelled when its mean count over the training samples reaches this.
    pub min_mean_count: f64,
    /// Relaxation time of the inputs (s; see the module docs).
    #[serde(default = "default_tau")]
    pub settling_tau_s: f64,
    /// The transport fields are solved exactly up to this many samples per dense block,
    /// whatever the Kriging solver's own `max_exact` (see [`TRANSPORT_MAX_EXACT`]).
    #[serde(default = "default_max_exact")]
    pub max_exact: usize,
    /// Basis samples of the transport fields' low-rank approximation (see
    /// [`TRANSPORT_RANK`]).
    #[serde(default = "default_rank")]
    pub rank: usize,
    /// How the fields are scaled (absent in settings written before the choice existed:
    /// absolute).
    #[serde(default)]
    pub scale: TransportScale,
    /// Let the settling time grow with the residence time (see the module docs; absent in
    /// settings written before the choice existed: no).
    #[serde(default)]
    pub settle_by_residence: bool,
    /// With [`settle_by_residence`](Self::settle_by_residence): `τ_s(rpm) =
    /// max(settling_tau_s, f · H∞(rpm)/F)` with this `f` (default 1, as in settings written
    /// before the choice existed). The DEM's hold-up relaxes with an e-folding time of
    /// 0.5–0.6 residence times at 61–110 rpm and 1.0–1.5 at 138–194 rpm (docs/transport.md,
    /// "The settling time").
    #[serde(default = "default_residence_fraction")]
    pub residence_fraction: f64,
    /// Step of the relaxation weight `w` on which the training inputs are binned (see
    /// "Binned training inputs" in the module docs; 0: none, as in settings written before
    /// the choice existed).
    #[serde(default)]
    pub w_step: f64,
}

/// Default [`TransportParams::w_step`].
pub const W_STEP: f64 = 0.01;

/// Whether `w` is a [`TransportParams::w_step`] the fit takes: finite, in `[0, 0.5]`.
pub fn valid_w_step(w: f64) -> bool {
    w.is_finite() && (0.0..=0.5).contains(&w)
}

fn default_tau() -> f64 {
    10.0
}

fn default_residence_fraction() -> f64 {
    1.0
}

/// Whether `f` is a [`TransportParams::residence_fraction`] the fit takes: finite, in
/// `(0, 10]`.
pub fn valid_residence_fraction(f: f64) -> bool {
    f.is_finite() && f > 0.0 && f <= 10.0
}

fn default_max_exact() -> usize {
    TRANSPORT_MAX_EXACT
}

fn default_rank() -> usize {
    TRANSPORT_RANK
}

/// The transport inputs of `q` into `out` (length 3; see the module docs).
pub fn relaxed_inputs(q: &field::Query, tau_s: f64, out: &mut [f64]) {
    let floor = (-3.0f64).exp();
    let w = (((-q.t_since_change_s.max(0.0) / tau_s).exp() - floor) / (1.0 - floor)).max(0.0);
    out[0] = q.rpm;
    out[1] = (q.prev_rpm - q.rpm) * w;
    out[2] = w;
}

/// The training inputs of a sample at `q`: [`relaxed_inputs`] with `w` rounded to the
/// nearest multiple of `w_step` (none at 0; see "Binned training inputs" in the module
/// docs).
pub fn training_inputs(q: &field::Query, tau_s: f64, w_step: f64, out: &mut [f64]) {
    relaxed_inputs(q, tau_s, out);
    if w_step > 0.0 {
        let w = (out[2] / w_step).round() * w_step;
        out[1] = (q.prev_rpm - q.rpm) * w;
        out[2] = w;
    }
}

impl Default for TransportParams {
    fn default() -> Self {
        TransportParams {
            enabled: true,
            min_mean_count: 0.2,
            settling_tau_s: default_tau(),
            max_exact: TRANSPORT_MAX_EXACT,
            rank: TRANSPORT_RANK,
            scale: TransportScale::Holdup,
            settle_by_residence: true,
            residence_fraction: default_residence_fraction(),
            w_step: W_STEP,
        }
    }
}

/// The fitted transport fields.
#[derive(Debug, Clone)]
pub struct TransportRom {
    /// Modelled cells (flat indices, ascending).
    pub cells: Vec<usize>,
    /// PCA per field (`N`, `J_x`, `J_y`, `J_z`).
    pub pca: Vec<Pca>,
    /// One Kriging model per field (its scores as outputs), sharing one correlation; with
    /// [`TransportScale::Holdup`] a fifth, of `ln(H + 1)`.
    pub kriging: Vec<OrdinaryKriging>,
    /// How the fields are scaled.
    pub scale: TransportScale,
    /// Mean feed rate of the training campaigns (particles/s; 0 without feed): the flow the
    /// fluxes were measured under.
    pub feed_rate_per_s: f64,
    /// Relaxation time of the inputs (s): the floor of [`Self::settling`].
    pub settling_tau_s: f64,
    /// `(rpm, τ_s)` points, rpm ascending, when the settling time follows the residence time
    /// (empty: `settling_tau_s` at every rpm).
    pub settling: Vec<[f64; 2]>,
}

/// On-disk form of [`TransportRom`].
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransportParts {
    cells: Vec<usize>,
    pca: Vec<Pca>,
    kriging: Vec<KrigingParts>,
    feed_rate_per_s: f64,
    settling_tau_s: f64,
    #[serde(default)]
    scale: TransportScale,
    #[serde(default)]
    settling: Vec<[f64; 2]>,
}

/// `τ_s` at `rpm` from the `(rpm, τ_s)` points (linear between them, constant beyond), or
/// `floor` without points.
fn settling_at(points: &[[f64; 2]], floor: f64, rpm: f64) -> f64 {
    let (Some(first), Some(last)) = (points.first(), points.last()) else {
        return floor;
    };
    if rpm <= first[0] {
        return first[1];
    }
    if rpm >= last[0] {
        return last[1];
    }
    let k = points.partition_point(|p| p[0] <= rpm);
    let ([r0, t0], [r1, t1]) = (points[k - 1], points[k]);
    t0 + (t1 - t0) * (rpm - r0) / (r1 - r0)
}

/// Per-sample transport targets of the given cells: `N` and `J` (rows × cells each).
pub fn targets(ds: &Dataset, rows: &[usize], cells: &[usize]) -> Vec<Mat<f64>> {
    (0..N_FIELDS)
        .map(|f| {
            Mat::from_fn(rows.len(), cells.len(), |i, j| {
                let c = ds.sample_cells(rows[i])[cells[j]];
                // The time-averaged count (exact for version-2 samples, not the rounded one).
                let [a, b] = ds.mean_count(rows[i], cells[j]);
                let n = a + b;
                if f == 0 {
                    n
                } else {
                    n * f64::from(c.mean_u[f - 1])
                }
            })
        })
        .collect()
}

/// Cells whose mean count over `rows` is at least `min_mean`.
pub fn modelled_cells(ds: &Dataset, rows: &[usize], min_mean: f64) -> Vec<usize> {
    let n = ds.n_cells();
    let mut sum = vec![0.0f64; n];
    for &r in rows {
        for (c, s) in sum.iter_mut().enumerate() {
            let [a, b] = ds.mean_count(r, c);
            *s += a + b;
        }
    }
    let k = rows.len().max(1) as f64;
    (0..n).filter(|&c| sum[c] / k >= min_mean).collect()
}

impl TransportRom {
    /// Fit the transport fields on `rows` of `ds` with the ROM's smoothing, PCA and Kriging
    /// settings `p`.
    pub fn fit(
        ds: &Dataset,
        rows: &[usize],
        tp: &TransportParams,
        savgol: Option<&SavGol>,
        pca: &PcaParams,
        kriging: &KrigingParams,
    ) -> Result<TransportRom> {
        if !(tp.min_mean_count.is_finite() && tp.min_mean_count >= 0.0) {
            return Err(RomError::InvalidParameter {
                name: "transport.min_mean_count",
                msg: format!("{}: need a finite value >= 0", tp.min_mean_count),
            });
        }
        let cells = modelled_cells(ds, rows, tp.min_mean_count);
        if cells.is_empty() {
            return Err(RomError::InvalidParameter {
                name: "transport.min_mean_count",
                msg: format!(
                    "no cell holds {} particles on average over the training samples",
                    tp.min_mean_count
                ),
            });
        }
        let mut raw = targets(ds, rows, &cells);
        if tp.scale == TransportScale::Holdup {
            let g: Vec<f64> = (0..rows.len())
                .map(|i| (0..cells.len()).map(|j| raw[0][(i, j)]).sum::<f64>() + 1.0)
                .collect();
            for m in &mut raw {
                for (i, gi) in g.iter().enumerate() {
                    for j in 0..m.ncols() {
                        m[(i, j)] /= gi;
                    }
                }
            }
            raw.push(Mat::from_fn(rows.len(), 1, |i, _| g[i].ln()));
        }
        let n_groups = raw.len();
        let loo_smoothing = match (savgol, kriging.nugget) {
            (Some(sg), NuggetRule::LeaveOneOut) if !kriging.zero_nugget => Some(sg),
            _ => None,
        };
        let mut z = raw.clone();
        if let Some(sg) = savgol {
            smooth_within_segments(ds, rows, &mut z, sg)?;
        }
        let pca: Vec<Pca> = z[..N_FIELDS]
            .par_iter()
            .map(|m| pca.fit(m.as_ref()))
            .collect::<Result<_>>()?;
        // The scores of each field; `ln g` is its own single score.
        let mut scores: Vec<Mat<f64>> = pca
            .iter()
            .zip(&z)
            .map(|(pc, m)| pc.transform(m.as_ref()))
            .collect::<Result<_>>()?;
        scores.extend(z[N_FIELDS..].iter().cloned());
        let shifts: Vec<Option<LooShifts>> = match loo_smoothing {
            Some(sg) => {
                let mut t: Vec<Mat<f64>> = pca
                    .iter()
                    .zip(&raw)
                    .map(|(pc, m)| pc.transform(m.as_ref()))
                    .collect::<Result<_>>()?;
                t.extend(raw[N_FIELDS..].iter().cloned());
                loo_smoothing_shifts(ds, rows, sg, &t)?
                    .into_iter()
                    .map(Some)
                    .collect()
            }
            None => vec![None; n_groups],
        };
        if !(tp.settling_tau_s.is_finite() && tp.settling_tau_s > 0.0) {
            return Err(RomError::InvalidParameter {
                name: "transport.settling_tau_s",
                msg: format!("{}: need a finite value > 0", tp.settling_tau_s),
            });
        }
        if !valid_residence_fraction(tp.residence_fraction) {
            return Err(RomError::InvalidParameter {
                name: "transport.residence_fraction",
                msg: format!("{}: need a finite value in (0, 10]", tp.residence_fraction),
            });
        }
        if !valid_w_step(tp.w_step) {
            return Err(RomError::InvalidParameter {
                name: "transport.w_step",
                msg: format!("{}: need a value in [0, 0.5]", tp.w_step),
            });
        }
        let d = 3;
        let inputs = |settling: &[[f64; 2]]| -> Vec<f64> {
            let mut x = vec![0.0; rows.len() * d];
            for (k, &r) in rows.iter().enumerate() {
                let s = &ds.samples[r];
                let q = field::Query {
                    prev_rpm: s.prev_rpm,
                    rpm: s.rpm,
                    t_since_change_s: s.t_since_change_s,
                };
                let tau = settling_at(settling, tp.settling_tau_s, q.rpm);
                training_inputs(&q, tau, tp.w_step, &mut x[k * d..(k + 1) * d]);
            }
            x
        };
        let ys: Vec<Vec<Vec<f64>>> = scores
            .iter()
            .map(|t| {
                (0..t.ncols())
                    .map(|a| (0..t.nrows()).map(|i| t[(i, a)]).collect())
                    .collect()
            })
            .collect();
        let parts: Vec<(&[Vec<f64>], Option<&LooShifts>)> = ys
            .iter()
            .zip(&shifts)
            .map(|(y, s)| (y.as_slice(), s.as_ref()))
            .collect();
        let kp = KrigingParams {
            solver: kriging.solver.exact_up_to(tp.max_exact).with_rank(tp.rank),
            ..kriging.clone()
        };
        let feeds: Vec<f64> = ds
            .campaigns
            .iter()
            .map(|c| c.feed.as_ref().map_or(0.0, |f| f.rate_per_s))
            .collect();
        let feed_rate_per_s = if feeds.is_empty() {
            0.0
        } else {
            feeds.iter().sum::<f64>() / feeds.len() as f64
        };
        let mut settling = Vec::new();
        if tp.settle_by_residence && tp.scale == TransportScale::Holdup && feed_rate_per_s > 0.0 {
            // Pass 1: the hold-up surface alone, on the inputs relaxed with the fixed τ_s
            // and low-rank beyond the solver's own `max_exact` (it sets only the time scale
            // of the relaxation), read at the settled point of every distinct training rpm.
            let first = KrigingParams {
                solver: kriging.solver.with_rank(tp.rank),
                ..kriging.clone()
            };
            let h = OrdinaryKriging::fit_groups(&inputs(&[]), d, &parts[N_FIELDS..], &first)?;
            let mut rpms: Vec<f64> = rows.iter().map(|&r| ds.samples[r].rpm).collect();
            rpms.sort_by(f64::total_cmp);
            rpms.dedup();
            let mut ws = Workspace::default();
            let mut lng = [0.0];
            for rpm in rpms {
                h[0].predict_into(&[rpm, 0.0, 0.0], &mut ws, &mut lng);
                let holdup = (lng[0].exp() - 1.0).max(0.0);
                let tau = tp.residence_fraction * holdup / feed_rate_per_s;
                settling.push([rpm, tp.settling_tau_s.max(tau)]);
            }
        }
        let kriging = OrdinaryKriging::fit_groups(&inputs(&settling), d, &parts, &kp)?;
        Ok(TransportRom {
            cells,
            pca,
            kriging,
            scale: tp.scale,
            feed_rate_per_s,
            settling_tau_s: tp.settling_tau_s,
            settling,
        })
    }

    /// The inputs' relaxation time at `rpm` (s; see the module docs).
    pub fn settling_tau_s_at(&self, rpm: f64) -> f64 {
        settling_at(&self.settling, self.settling_tau_s, rpm)
    }

    /// Whether `cell` is modelled.
    pub fn is_modelled(&self, cell: usize) -> bool {
        self.cells.binary_search(&cell).is_ok()
    }

    /// Number of scores per field.
    pub fn n_scores(&self) -> Vec<usize> {
        self.pca.iter().map(Pca::n_components).collect()
    }

    /// Predict `N` (`n_cells` values, particles) and `J` (`3 · n_cells`, component-major,
    /// particles·m/s) for the query `q` (after the ROM's query checks). Unmodelled cells get 0. Values are the raw Kriging reconstruction:
    /// a count can come out slightly negative where the data hold almost nothing.
    pub fn predict_into(
        &self,
        q: &field::Query,
        scratch: &mut TransportScratch,
        n_out: &mut [f64],
        j_out: &mut [f64],
    ) {
        let mut x = [0.0; 3];
        relaxed_inputs(q, self.settling_tau_s_at(q.rpm), &mut x);
        let nc = n_out.len();
        n_out.fill(0.0);
        j_out.fill(0.0);
        let g = match self.scale {
            TransportScale::Absolute => 1.0,
            TransportScale::Holdup => {
                let mut lng = [0.0];
                self.kriging[N_FIELDS].predict_into(&x, &mut scratch.ws, &mut lng);
                lng[0].exp()
            }
        };
        for (f, (k, pc)) in self.kriging.iter().zip(&self.pca).enumerate() {
            let s = &mut scratch.scores[f];
            k.predict_into(&x, &mut scratch.ws, s);
            pc.reconstruct_into(s, &mut scratch.cells);
            for (j, &cell) in self.cells.iter().enumerate() {
                let v = g * scratch.cells[j];
                if f == 0 {
                    n_out[cell] = v;
                } else {
                    j_out[(f - 1) * nc + cell] = v;
                }
            }
        }
    }

    /// Scratch space for [`TransportRom::predict_into`].
    pub fn scratch(&self) -> TransportScratch {
        TransportScratch {
            ws: Workspace::default(),
            scores: self
                .pca
                .iter()
                .map(|p| vec![0.0; p.n_components()])
                .collect(),
            cells: vec![0.0; self.cells.len()],
        }
    }

    /// The on-disk form.
    pub fn parts(&self) -> TransportParts {
        TransportParts {
            cells: self.cells.clone(),
            pca: self.pca.clone(),
            kriging: self.kriging.iter().map(OrdinaryKriging::parts).collect(),
            feed_rate_per_s: self.feed_rate_per_s,
            settling_tau_s: self.settling_tau_s,
            scale: self.scale,
            settling: self.settling.clone(),
        }
    }

    /// Rebuild from the on-disk form, checking its consistency against a mesh of `n_cells`
    /// cells and `dims` inputs.
    pub fn assemble(parts: TransportParts, n_cells: usize, dims: usize) -> Result<TransportRom> {
        Self::assemble_with(parts, n_cells, dims, OrdinaryKriging::assemble)
    }

    /// [`TransportRom::assemble`] with each Kriging model rebuilt by `kriging`
    /// ([`OrdinaryKriging::assemble`], or [`OrdinaryKriging::assemble_without_outputs`] for
    /// parts read without their training outputs).
    pub fn assemble_with(
        parts: TransportParts,
        n_cells: usize,
        dims: usize,
        kriging: fn(KrigingParts) -> Result<OrdinaryKriging>,
    ) -> Result<TransportRom> {
        let bad = |msg: String| RomError::InvalidParameter {
            name: "model transport",
            msg,
        };
        let n_kriging = match parts.scale {
            TransportScale::Absolute => N_FIELDS,
            TransportScale::Holdup => N_FIELDS + 1,
        };
        if parts.pca.len() != N_FIELDS || parts.kriging.len() != n_kriging {
            return Err(bad(format!(
                "need {N_FIELDS} fields and {n_kriging} Kriging models"
            )));
        }
        if parts.cells.windows(2).any(|w| w[0] >= w[1])
            || parts.cells.last().is_some_and(|&c| c >= n_cells)
        {
            return Err(bad("cells must be ascending and inside the mesh".into()));
        }
        if !(parts.feed_rate_per_s.is_finite() && parts.feed_rate_per_s >= 0.0) {
            return Err(bad("feed rate must be finite and >= 0".into()));
        }
        let kriging: Vec<OrdinaryKriging> = parts
            .kriging
            .into_iter()
            .map(kriging)
            .collect::<Result<_>>()?;
        if let Some(h) = kriging.get(N_FIELDS) {
            if h.n_outputs() != 1 || h.dims() != dims {
                return Err(bad("the hold-up Kriging needs one output".into()));
            }
        }
        for (k, pc) in kriging.iter().zip(&parts.pca) {
            pc.check().map_err(bad)?;
            if pc.n_vars() != parts.cells.len() {
                return Err(bad("PCA width differs from the cell count".into()));
            }
            if k.n_outputs() != pc.n_components() || k.dims() != dims {
                return Err(bad("Kriging outputs or inputs differ from the PCA".into()));
            }
        }
        if !(parts.settling_tau_s.is_finite() && parts.settling_tau_s > 0.0) {
            return Err(bad("settling_tau_s must be finite and > 0".into()));
        }
        if parts
            .settling
            .iter()
            .any(|p| !(p[0].is_finite() && p[1].is_finite() && p[1] > 0.0))
            || parts.settling.windows(2).any(|w| w[0][0] >= w[1][0])
        {
            return Err(bad(
                "settling points must be finite, τ_s > 0, rpm ascending".into(),
            ));
        }
        Ok(TransportRom {
            cells: parts.cells,
            pca: parts.pca,
            kriging,
            scale: parts.scale,
            feed_rate_per_s: parts.feed_rate_per_s,
            settling_tau_s: parts.settling_tau_s,
            settling: parts.settling,
        })
    }
}

/// Scratch space of a transport prediction (one per thread).
#[derive(Debug, Clone)]
pub struct TransportScratch {
    ws: Workspace,
    scores: Vec<Vec<f64>>,
    cells: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use field::Query;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(&b).all(|(p, q)| (p - q).abs() <= 1e-12)
    }

    fn x(prev_rpm: f64, rpm: f64, t: f64) -> [f64; 3] {
        let mut o = [0.0; 3];
        relaxed_inputs(
            &Query {
                prev_rpm,
                rpm,
                t_since_change_s: t,
            },
            10.0,
            &mut o,
        );
        o
    }

    /// A synthetic dataset (not DEM data) whose counts follow a closed form: every cell
    /// holds `H(rpm) · s_c(rpm)` particles (rounded), with the hold-up `H` spanning
    /// 620–7,100 particles over 40–250 rpm like the full blender's, and a shape `s_c` that
    /// tilts along x with rpm.
    fn holdup_dataset() -> (Dataset, impl Fn(f64) -> f64) {
        holdup_dataset_with(dem::synthetic::SyntheticSpec::default().levels, 20)
    }

    fn holdup_dataset_with(
        levels: Vec<f64>,
        samples_per_level: usize,
    ) -> (Dataset, impl Fn(f64) -> f64) {
        let spec = dem::synthetic::SyntheticSpec {
            mesh: (4, 4, 4),
            levels,
            samples_per_level,
            ..Default::default()
        };
        let mut ds = dem::synthetic::dataset(&spec);
        let holdup = |rpm: f64| 600.0 + 9_000.0 * (-rpm / 40.0).exp();
        let n_cells = ds.n_cells();
        let weights: Vec<Vec<f64>> = ds
            .samples
            .iter()
            .map(|m| {
                (0..n_cells)
                    .map(|c| {
                        let (ix, _, iz) = ds.mesh.coords(c);
                        1.0 + (ix as f64 / 3.0 - 0.5) * (m.rpm / 250.0) + 0.5 * iz as f64
                    })
                    .collect()
            })
            .collect();
        for (s, w) in weights.iter().enumerate() {
            let h = holdup(ds.samples[s].rpm);
            let total: f64 = w.iter().sum();
            for (c, wc) in w.iter().enumerate() {
                let n = (h * wc / total).round() as u32;
                ds.cells[s * n_cells + c].count = [n / 2, n - n / 2];
            }
        }
        (ds, holdup)
    }

    fn fit_scaled(ds: &Dataset, scale: TransportScale) -> TransportRom {
        fit_with(
            ds,
            &TransportParams {
                scale,
                ..TransportParams::default()
            },
        )
        .unwrap()
    }

    /// Fit on every sample of `ds` with `tp`, 95 % variance, default Kriging.
    fn fit_with(ds: &Dataset, tp: &TransportParams) -> Result<TransportRom> {
        let rows: Vec<usize> = (0..ds.samples.len()).collect();
        TransportRom::fit(
            ds,
            &rows,
            tp,
            None,
            &PcaParams::variance(0.95),
            &KrigingParams::default(),
        )
    }

    fn predicted_holdup(rom: &TransportRom, q: &Query, n_cells: usize) -> f64 {
        let mut scratch = rom.scratch();
        let mut n = vec![0.0; n_cells];
        let mut j = vec![0.0; 3 * n_cells];
        rom.predict_into(q, &mut scratch, &mut n, &mut j);
        n.iter().sum()
    }

    #[test]
    fn the_holdup_scale_predicts_the_holdup_at_every_level_within_one_percent() {
        let (ds, holdup) = holdup_dataset();
        let rom = fit_scaled(&ds, TransportScale::Holdup);
        assert_eq!(rom.kriging.len(), N_FIELDS + 1);
        // At each level's last sample: the closed-form hold-up, to the rounding of the
        // counts (at most half a particle per cell) and the Kriging's smoothing.
        let mut worst: f64 = 0.0;
        for m in ds.samples.iter().skip(19).step_by(20) {
            let q = Query {
                prev_rpm: m.prev_rpm,
                rpm: m.rpm,
                t_since_change_s: m.t_since_change_s,
            };
            let h = predicted_holdup(&rom, &q, ds.n_cells());
            worst = worst.max((h / holdup(m.rpm) - 1.0).abs());
        }
        assert!(worst < 0.01, "worst relative hold-up error {worst}");
    }

    #[test]
    fn a_model_without_the_scale_reads_as_absolute_and_round_trips() {
        let (ds, _) = holdup_dataset();
        let q = Query {
            prev_rpm: 120.0,
            rpm: 44.0,
            t_since_change_s: 1.0,
        };
        for scale in [TransportScale::Holdup, TransportScale::Absolute] {
            let rom = fit_scaled(&ds, scale);
            let h = predicted_holdup(&rom, &q, ds.n_cells());
            let back = TransportRom::assemble(rom.parts(), ds.n_cells(), 3).unwrap();
            assert_eq!(back.scale, scale);
            assert_eq!(
                predicted_holdup(&back, &q, ds.n_cells()).to_bits(),
                h.to_bits()
            );
        }
        // The settings of a model written before the scale existed.
        let old: TransportParams =
            serde_json::from_str(r#"{"enabled":true,"min_mean_count":0.2}"#).unwrap();
        assert_eq!(old.scale, TransportScale::Absolute);
        // A hold-up-scaled model missing its hold-up surface is refused.
        let mut parts = fit_scaled(&ds, TransportScale::Holdup).parts();
        parts.kriging.pop();
        assert!(TransportRom::assemble(parts, ds.n_cells(), 3).is_err());
    }

    #[test]
    fn settling_points_interpolate_linearly_and_hold_beyond() {
        let pts = [[50.0, 40.0], [150.0, 20.0], [250.0, 10.0]];
        assert_eq!(settling_at(&[], 10.0, 120.0).to_bits(), 10.0f64.to_bits());
        assert_eq!(settling_at(&pts, 10.0, 40.0).to_bits(), 40.0f64.to_bits());
        assert_eq!(settling_at(&pts, 10.0, 300.0).to_bits(), 10.0f64.to_bits());
        assert!((settling_at(&pts, 10.0, 100.0) - 30.0).abs() < 1e-12);
        assert!((settling_at(&pts, 10.0, 200.0) - 15.0).abs() < 1e-12);
        assert_eq!(settling_at(&pts, 10.0, 150.0).to_bits(), 20.0f64.to_bits());
    }

    #[test]
    fn the_settling_time_follows_the_predicted_residence_time() {
        // Three levels of 40 s: each holds its settled counts from the start, and its
        // last 10 s lie at the settled point (rpm, 0, 0) in the first pass (3 τ_s = 30 s).
        let (mut ds, holdup) = holdup_dataset_with(vec![250.0, 40.0, 150.0], 400);
        let feed = 250.0;
        ds.campaigns[0].feed = Some(dem::dataset::Feed {
            rate_per_s: feed,
            material1_fraction: 0.5,
        });
        let rom = fit_scaled(&ds, TransportScale::Holdup);
        // One point per distinct training rpm; τ_s = max(10 s, H∞/F), H∞ the hold-up
        // surface at (rpm, 0, 0), here the closed form.
        assert_eq!(rom.settling.len(), 3);
        assert!(rom.settling.windows(2).all(|w| w[0][0] < w[1][0]));
        assert!(rom.settling.iter().all(|p| p[1] >= 10.0));
        let at = |rpm: f64| rom.settling_tau_s_at(rpm);
        assert_eq!(at(250.0).to_bits(), 10.0f64.to_bits()); // H = 600: 2.4 s, under the floor
        let expected = holdup(40.0) / feed; // 15.6 s
        assert!(
            (at(40.0) / expected - 1.0).abs() < 0.05,
            "{} against {expected}",
            at(40.0)
        );
        // The longest settling time is the slowest level's.
        let longest = rom
            .settling
            .iter()
            .map(|p| p[1])
            .fold(rom.settling_tau_s, f64::max);
        assert_eq!(longest.to_bits(), at(40.0).to_bits());
        // A residence fraction scales every point above the floor: the first pass's
        // settled hold-up does not depend on it, so τ_s doubles exactly at f = 2 and stays
        // at the floor where f H∞/F is under it.
        let tp = |f: f64| TransportParams {
            scale: TransportScale::Holdup,
            residence_fraction: f,
            ..TransportParams::default()
        };
        let twice = fit_with(&ds, &tp(2.0)).unwrap();
        assert!((twice.settling_tau_s_at(40.0) / at(40.0) - 2.0).abs() < 1e-12);
        assert_eq!(twice.settling_tau_s_at(250.0).to_bits(), 10.0f64.to_bits());
        for f in [0.0, -1.0, f64::NAN, 11.0] {
            let e = fit_with(&ds, &tp(f)).unwrap_err().to_string();
            assert!(e.contains("residence_fraction"), "{e}");
        }
        // Kept by the model file.
        let back = TransportRom::assemble(rom.parts(), ds.n_cells(), 3).unwrap();
        assert_eq!(back.settling, rom.settling);
        // Off: one τ_s everywhere, no points.
        let rows: Vec<usize> = (0..ds.samples.len()).collect();
        let tp = TransportParams {
            settle_by_residence: false,
            ..TransportParams::default()
        };
        let fixed = TransportRom::fit(
            &ds,
            &rows,
            &tp,
            None,
            &PcaParams::variance(0.95),
            &KrigingParams::default(),
        )
        .unwrap();
        assert!(fixed.settling.is_empty());
        assert_eq!(fixed.settling_tau_s_at(40.0).to_bits(), 10.0f64.to_bits());
        // Points out of order are refused.
        let mut parts = rom.parts();
        parts.settling.reverse();
        assert!(TransportRom::assemble(parts, ds.n_cells(), 3).is_err());
    }

    #[test]
    fn relaxed_inputs_run_from_the_change_to_the_settled_point() {
        // At the change: the full step and weight 1.
        assert!(close(x(250.0, 100.0, 0.0), [100.0, 150.0, 1.0]));
        // w = (e^{-t/τ} − e^{-3}) / (1 − e^{-3}) at t = τ.
        let f = (-3.0f64).exp();
        let w = ((-1.0f64).exp() - f) / (1.0 - f);
        let v = x(250.0, 100.0, 10.0);
        assert!((v[2] - w).abs() < 1e-15 && (v[1] - 150.0 * w).abs() < 1e-12);
        // Settled from 3 τ on, whatever came before.
        assert!(close(x(250.0, 100.0, 30.0), [100.0, 0.0, 0.0]));
        assert!(close(x(40.0, 100.0, 500.0), x(250.0, 100.0, 31.0)));
        // Monotone decay in between.
        let ws: Vec<f64> = (0..31).map(|t| x(250.0, 100.0, f64::from(t))[2]).collect();
        assert!(ws.windows(2).all(|p| p[1] <= p[0]));
    }

    #[test]
    fn binned_training_inputs_round_the_weight_and_keep_the_step_consistent() {
        let q = |t: f64| field::Query {
            prev_rpm: 250.0,
            rpm: 100.0,
            t_since_change_s: t,
        };
        let mut exact = [0.0; 3];
        let mut binned = [0.0; 3];
        let mut distinct = std::collections::BTreeSet::new();
        // One change sampled every 0.1 s for 40 s, τ_s = 10 s: at most 1/δ + 1 inputs.
        for k in 0..400 {
            let t = 0.1 * f64::from(k);
            relaxed_inputs(&q(t), 10.0, &mut exact);
            training_inputs(&q(t), 10.0, 0.02, &mut binned);
            let w = binned[2];
            assert!(((w / 0.02).round() * 0.02 - w).abs() < 1e-15, "{w}");
            assert!((w - exact[2]).abs() <= 0.01 + 1e-15);
            assert!((binned[1] - 150.0 * w).abs() < 1e-12);
            assert_eq!(binned[0].to_bits(), exact[0].to_bits());
            distinct.insert(binned.map(f64::to_bits));
        }
        assert!(distinct.len() <= 51, "{}", distinct.len());
        // δ = 0: the relaxed inputs themselves.
        training_inputs(&q(3.3), 10.0, 0.0, &mut binned);
        relaxed_inputs(&q(3.3), 10.0, &mut exact);
        assert_eq!(binned.map(f64::to_bits), exact.map(f64::to_bits));
    }

    #[test]
    fn a_bin_step_outside_its_range_is_refused() {
        let (ds, _) = holdup_dataset();
        for bad in [-0.1, 0.6, f64::NAN] {
            let tp = TransportParams {
                w_step: bad,
                ..TransportParams::default()
            };
            let e = fit_with(&ds, &tp);
            assert!(
                matches!(
                    e,
                    Err(RomError::InvalidParameter {
                        name: "transport.w_step",
                        ..
                    })
                ),
                "{bad}"
            );
        }
    }
}
