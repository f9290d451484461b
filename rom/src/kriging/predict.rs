//! Prediction from a fitted [`OrdinaryKriging`] model: the correlations of a query with
//! the training inputs from per-axis tables, the estimate (Eq. 1 in its dual form), the
//! Kriging weights and the prediction variance (Eq. 5).

use faer::Mat;
use field::kernels::dot;

use super::factor::{rho_between, Factor};
use super::fit::factor;
use super::lines::LineIndex;
use super::low_rank;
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

    /// Number of distinct points the line sums run over (`None`: no line index).
    #[cfg(test)]
    pub(super) fn n_line_points(&self) -> Option<usize> {
        self.line_index().map(LineIndex::n_points)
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

    /// Kriging weights `w` over the training samples and Lagrange multiplier `λ` (Eq. 4,
    /// unit sill) at `query`. For a low-rank model these are the weights its estimate puts
    /// on each training output (module `low_rank`): `w = K_nm A⁻¹ k + g Q⁻¹1 / 1'Q⁻¹1` with
    /// `g = 1 − s'A⁻¹k`. NaN where the factor cannot be rebuilt.
    pub fn weights(&self, query: &[f64]) -> (Vec<f64>, f64) {
        let n = self.n_samples();
        let mut r = vec![0.0; n];
        let mut g = Vec::new();
        self.correlations(query, &mut r, &mut g);
        let Some(fac) = self.factor() else {
            return (vec![f64::NAN; self.n_training()], f64::NAN);
        };
        let rm = Mat::from_fn(n, 1, |i, _| r[i]);
        let q = fac.solve(&rm);
        let gap = 1.0 - (0..n).map(|i| q[(i, 0)]).sum::<f64>();
        let w: Vec<f64> = match (fac, &self.train_x) {
            (Factor::LowRank(lr), Some(tx)) => {
                // Here q = A⁻¹k over the basis, and its sum is not the weights' sum.
                let d = self.dims;
                let gap = 1.0 - dot(&r, &self.k1);
                let w = tx
                    .chunks_exact(d)
                    .map(|xi| {
                        let ki: Vec<f64> = self
                            .x
                            .chunks_exact(d)
                            .map(|xb| rho_between(&self.variogram, xi, xb))
                            .collect();
                        let a: f64 = (0..n).map(|j| ki[j] * q[(j, 0)]).sum();
                        let qi = (1.0 - dot(&ki, &self.k1)) / lr.eta();
                        a + gap * qi / self.one_k_one
                    })
                    .collect();
                return (w, -gap / self.one_k_one);
            }
            _ => (0..n)
                .map(|i| q[(i, 0)] + self.k1[i] * gap / self.one_k_one)
                .collect(),
        };
        // From the first block row: K w + λ 1 = r  ⇒  λ = −gap / 1'K⁻¹1.
        (w, -gap / self.one_k_one)
    }

    /// How the system is solved, in words: `exact, dense (N)`, `exact, B blocks (largest
    /// b of N)`, `exact, through n distinct inputs of N` or `low-rank, m basis samples of
    /// N`.
    pub fn solve_summary(&self) -> String {
        match self.factor() {
            Some(Factor::Dense(_)) => format!("exact, dense ({})", self.n_samples()),
            Some(Factor::Blocks(b)) => format!(
                "exact, {} blocks (largest {} of {})",
                b.len(),
                b.iter().map(|(r, _)| r.len()).max().unwrap_or(0),
                self.n_samples()
            ),
            Some(Factor::Replicated(r)) => format!(
                "exact, through {} distinct inputs of {}",
                r.n_distinct(),
                self.n_samples()
            ),
            Some(Factor::LowRank(_)) => format!(
                "low-rank, {} basis samples of {}",
                self.n_samples(),
                self.n_training()
            ),
            None => "unfactorable".into(),
        }
    }

    /// The factorised system. A loaded model factors `K` here on first use, at the nugget
    /// ratio that factored at fit time; should that ever fail, `None`.
    fn factor(&self) -> Option<&Factor> {
        if let Some(f) = self.factor.get() {
            return Some(f);
        }
        let built = match &self.train_x {
            Some(tx) => {
                low_rank::factor(tx, &self.x, self.dims, &self.variogram, self.nugget_ratio)
                    .map(Factor::LowRank)
            }
            None => factor(
                self.axes(),
                &self.x,
                self.dims,
                &self.variogram,
                self.nugget_ratio,
            )
            .map(|(f, _)| f),
        };
        built.ok().map(|f| self.factor.get_or_init(|| f))
    }

    /// `1 − r'K⁻¹r + (1 − 1'K⁻¹r)² / 1'K⁻¹1` (low-rank: module `low_rank`), clamped at zero.
    fn normalised_variance(&self, r: &[f64]) -> f64 {
        let Some(fac) = self.factor() else {
            return f64::NAN;
        };
        let gap = 1.0 - dot(r, &self.k1);
        (1.0 - fac.quad(r) + gap * gap / self.one_k_one).max(0.0)
    }
}
