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

/// Default of [`TransportParams::max_exact`]: the transport fields are solved exactly up to
/// this many samples per dense block, whatever [`KrigingParams::solver`]'s own `max_exact`
/// (`Solver::Auto` beyond it, at its `rank`). The PBM integrates these fields for hundreds of seconds, so the small bias
/// of the low-rank approximation accumulates in the hold-up: on the stored full blender
/// (8,009 samples) the settled hold-up at 239 rpm was 693 particles exact, 757 with a
/// 1,000-sample basis and 720 with 2,000, against the DEM's 679
/// (`scripts/solver_choice.sh`, `docs/solver-choice.md`).
///
/// [`KrigingParams::solver`]: crate::kriging::KrigingParams::solver
pub const TRANSPORT_MAX_EXACT: usize = 10_000;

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
}

fn default_tau() -> f64 {
    10.0
}

fn default_max_exact() -> usize {
    TRANSPORT_MAX_EXACT
}

/// The transport inputs of `q` into `out` (length 3; see the module docs).
pub fn relaxed_inputs(q: &field::Query, tau_s: f64, out: &mut [f64]) {
    let floor = (-3.0f64).exp();
    let w = (((-q.t_since_change_s.max(0.0) / tau_s).exp() - floor) / (1.0 - floor)).max(0.0);
    out[0] = q.rpm;
    out[1] = (q.prev_rpm - q.rpm) * w;
    out[2] = w;
}

impl Default for TransportParams {
    fn default() -> Self {
        TransportParams {
            enabled: true,
            min_mean_count: 0.2,
            settling_tau_s: default_tau(),
            max_exact: TRANSPORT_MAX_EXACT,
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
    /// One Kriging model per field (its scores as outputs), sharing one correlation.
    pub kriging: Vec<OrdinaryKriging>,
    /// Mean feed rate of the training campaigns (particles/s; 0 without feed): the flow the
    /// fluxes were measured under.
    pub feed_rate_per_s: f64,
    /// Relaxation time of the inputs (s).
    pub settling_tau_s: f64,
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
        let raw = targets(ds, rows, &cells);
        let loo_smoothing = match (savgol, kriging.nugget) {
            (Some(sg), NuggetRule::LeaveOneOut) if !kriging.zero_nugget => Some(sg),
            _ => None,
        };
        let mut z = raw.clone();
        if let Some(sg) = savgol {
            smooth_within_segments(ds, rows, &mut z, sg)?;
        }
        let pca: Vec<Pca> = z
            .par_iter()
            .map(|m| pca.fit(m.as_ref()))
            .collect::<Result<_>>()?;
        let scores: Vec<Mat<f64>> = pca
            .iter()
            .zip(&z)
            .map(|(pc, m)| pc.transform(m.as_ref()))
            .collect::<Result<_>>()?;
        let shifts: Vec<Option<LooShifts>> = match loo_smoothing {
            Some(sg) => {
                let t: Vec<Mat<f64>> = pca
                    .iter()
                    .zip(&raw)
                    .map(|(pc, m)| pc.transform(m.as_ref()))
                    .collect::<Result<_>>()?;
                loo_smoothing_shifts(ds, rows, sg, &t)?
                    .into_iter()
                    .map(Some)
                    .collect()
            }
            None => vec![None; N_FIELDS],
        };
        if !(tp.settling_tau_s.is_finite() && tp.settling_tau_s > 0.0) {
            return Err(RomError::InvalidParameter {
                name: "transport.settling_tau_s",
                msg: format!("{}: need a finite value > 0", tp.settling_tau_s),
            });
        }
        let d = 3;
        let mut x = vec![0.0; rows.len() * d];
        for (k, &r) in rows.iter().enumerate() {
            let s = &ds.samples[r];
            let q = field::Query {
                prev_rpm: s.prev_rpm,
                rpm: s.rpm,
                t_since_change_s: s.t_since_change_s,
            };
            relaxed_inputs(&q, tp.settling_tau_s, &mut x[k * d..(k + 1) * d]);
        }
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
            solver: kriging.solver.exact_up_to(tp.max_exact),
            ..kriging.clone()
        };
        let kriging = OrdinaryKriging::fit_groups(&x, d, &parts, &kp)?;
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
        Ok(TransportRom {
            cells,
            pca,
            kriging,
            feed_rate_per_s,
            settling_tau_s: tp.settling_tau_s,
        })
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
        relaxed_inputs(q, self.settling_tau_s, &mut x);
        let nc = n_out.len();
        n_out.fill(0.0);
        j_out.fill(0.0);
        for (f, (k, pc)) in self.kriging.iter().zip(&self.pca).enumerate() {
            let s = &mut scratch.scores[f];
            k.predict_into(&x, &mut scratch.ws, s);
            pc.reconstruct_into(s, &mut scratch.cells);
            for (j, &cell) in self.cells.iter().enumerate() {
                let v = scratch.cells[j];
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
        }
    }

    /// Rebuild from the on-disk form, checking its consistency against a mesh of `n_cells`
    /// cells and `dims` inputs.
    pub fn assemble(parts: TransportParts, n_cells: usize, dims: usize) -> Result<TransportRom> {
        let bad = |msg: String| RomError::InvalidParameter {
            name: "model transport",
            msg,
        };
        if parts.pca.len() != N_FIELDS || parts.kriging.len() != N_FIELDS {
            return Err(bad(format!("need {N_FIELDS} fields")));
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
            .map(OrdinaryKriging::assemble)
            .collect::<Result<_>>()?;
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
        Ok(TransportRom {
            cells: parts.cells,
            pca: parts.pca,
            kriging,
            feed_rate_per_s: parts.feed_rate_per_s,
            settling_tau_s: parts.settling_tau_s,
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
}
