//! Prediction from a fitted [`Rom`]: query checks against the fitted ranges, scores and
//! their Kriging variances, the RSD, and the allocation-free [`Predictor`] that serves the
//! field (and the transport fields) to the PBM through [`field::VelocityField`].

use faer::Mat;

use super::{InputSet, Rom};
use crate::error::{Result, RomError};
use crate::kriging::Workspace;
use crate::transport::{TransportRom, TransportScratch};
use field::Mesh;
use field::{FieldStatus, Query, VelocityField};

/// Predicted scores per component and their Kriging variances.
pub type ScoresWithVariance = (Vec<Vec<f64>>, Vec<Vec<f64>>);

impl Rom {
    /// Position of the time-since-change input.
    fn t_index(&self) -> usize {
        self.params.inputs.dims() - 1
    }

    /// Position of the rpm input.
    fn rpm_index(&self) -> usize {
        self.params.inputs.dims() - 2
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

    /// PLS estimate of the RSD from per-component scores (Eq. 9); `None` for a model fitted
    /// without the PLS (see [`Rom::pls_skipped`]).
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
        // The range checks of the velocity fields, but not their hold past the longest
        // training time: the transport inputs relax to the settled point by themselves
        // (at 3 τ_s(rpm), which at slow levels lies past that time; `transport` docs).
        let (mut checked, st) = rom.check_query(q)?;
        checked.t_since_change_s = q.t_since_change_s;
        t.predict_into(&checked, scratch, n, j);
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

    fn transport_settled_s(&self, rpm: f64) -> Option<f64> {
        // The relaxed inputs are exactly `(rpm, 0, 0)` from 3 τ_s(rpm) on (`transport`
        // docs).
        self.rom
            .transport
            .as_ref()
            .map(|t| 3.0 * t.settling_tau_s_at(rpm))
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
