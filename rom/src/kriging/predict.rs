//! Prediction from a fitted [`OrdinaryKriging`] model: the correlations of a query with
//! the training inputs from per-axis tables, the estimate (Eq. 1 in its dual form), the
//! Kriging weights and the prediction variance (Eq. 5).

use faer::linalg::solvers::Solve;
use faer::Mat;
use field::kernels::dot;

use super::fit::factor;
use super::lines::LineIndex;
use super::{OrdinaryKriging, Workspace};

impl OrdinaryKriging {
    /// Fill `r` (length N) with `ρ(x_i − x_k)` for a raw query point (scratch: `g`, length
    /// `Σ_d n_d`). No allocation after the first call.
    fn correlations(&self, query: &[f64], r: &mut [f64], g: &mut Vec<f64>) {
        g.clear();
        let mut offsets = [0usize; 3];
        for (k, ax) in self.axes().iter().enumerate() {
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
        match self.axes() {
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
    /// scratch `ws` (no allocation after the first call). Sums line by line where the
    /// model's line index (module `lines`) applies (built on the first call), otherwise
    /// over every sample; both give the same estimate up to rounding.
    pub fn predict_into(&self, query: &[f64], ws: &mut Workspace, out: &mut [f64]) {
        if let Some(index) = self.line_index() {
            ws.g.clear();
            ws.g.extend_from_slice(&query[..self.dims]);
            self.scaler.apply(&mut ws.g);
            let out = &mut out[..self.n_outputs()];
            out.copy_from_slice(&self.mean);
            index.add_into(&ws.g, out);
            return;
        }
        self.predict_direct(query, ws, out);
    }

    /// The line index, built on first use (`None`: the direct sum applies).
    fn line_index(&self) -> Option<&LineIndex> {
        self.lines
            .get_or_init(|| {
                LineIndex::build(
                    &self.x,
                    self.dims,
                    &self.alpha,
                    self.n_outputs(),
                    self.variogram.model,
                    &self.variogram.ranges,
                )
            })
            .as_ref()
    }

    /// Number of lines the estimate is summed over (`None`: summed over every sample).
    pub fn n_lines(&self) -> Option<usize> {
        self.line_index().map(LineIndex::n_lines)
    }

    /// [`predict_into`](Self::predict_into) by the sum over every sample, leaving the
    /// correlations `r` in `ws`.
    pub fn predict_direct(&self, query: &[f64], ws: &mut Workspace, out: &mut [f64]) {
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
        self.predict_direct(query, &mut ws, &mut out);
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
            None => match factor(self.axes(), &self.variogram, r.len(), self.nugget_ratio) {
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
