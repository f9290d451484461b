//! The generator `A` of the compartment model: `dN/dt = A N + b` within a step.
//!
//! For a face between compartments `p` and `q` (`q` above `p` along the face axis) with
//! face-normal velocity `v` (m/s) and centre distance `Δx` (m), the rate coefficients are
//!
//! ```text
//! k_pq = max(v, 0) / Δx,   k_qp = max(−v, 0) / Δx          (1/s)
//! ```
//!
//! the same for every material. `v` is the face average `½ (u_p + u_q)` of the two cells'
//! velocity component along the axis ([`FaceVelocity::Average`], the default), or each
//! side's own velocity ([`FaceVelocity::Upwind`]: `k_pq = max(u_p, 0)/Δx`,
//! `k_qp = max(−u_q, 0)/Δx`, which lets two opposed streams exchange). Walls (inactive cells,
//! cells outside the housing, box faces) carry no flux. An outlet compartment (last axial
//! slice) discharges at `k_out = max(u_x, 0) / Δx` through the face `x = hi_x`.
//!
//! The generator is stored with extra rows after the `n` compartments:
//!
//! * row `n`, the **outlet bin** `W`: `dW/dt = Σ_i k_out,i N_i`, the cumulative discharge;
//! * optionally rows `n + 1`, `n + 2`: `dW₂/dt = W`, `dW₃/dt = W₂`, from which the first two
//!   moments of the exit time follow exactly (see [`crate::rtd`]);
//! * then one row per **slow-stay reservoir** ([`Generator::with_reservoirs`],
//!   [`crate::phases`]): it takes in `α N_i` from its compartment `i` and gives back
//!   `β N_r`, and `i`'s exit rates are multiplied by `1/(1 − w)`, so the generator stays
//!   Metzler with zero column sums over compartments, outlet bin and reservoirs.
//!
//! Off-diagonal entries are `≥ 0` and `A_ii = −Σ_j k_ij − k_out,i`, so `A` is a Metzler
//! matrix whose columns over compartments and outlet bin sum to zero: the augmented system
//! conserves particles exactly.
//!
//! # Capacity closure
//! [`Generator::set_inflow_factors`] scales every rate into compartment `q` by a factor
//! `g_q ∈ [0, 1]` (`k_pq → g_q k_pq`) and recomputes `A_pp = −Σ_q g_q k_pq − k_out,p`, from
//! the base rates of the last [`Generator::fill`]; the outlet bin and moment rows are not
//! scaled. The result is again Metzler with zero column sums ([`crate::capacity`]).

use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use crate::error::{PbmError, Result};
use crate::mesh::Compartments;

static NEXT_PATTERN: AtomicU64 = AtomicU64::new(1);

/// Which velocity sets a face's rate coefficient.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaceVelocity {
    /// `v = ½ (u_p + u_q)` along the face normal.
    Average,
    /// Each side's own normal velocity: `k_pq = max(u_p,0)/Δx`, `k_qp = max(−u_q,0)/Δx`
    /// (default, the scenarios' default too).
    #[default]
    Upwind,
}

/// The rate [`Generator::fill_rates`] stores for `k` (1/s): `k`, or 0 when it is negative
/// or not finite.
pub(crate) fn stored_rate(k: f64) -> f64 {
    if k.is_finite() && k > 0.0 {
        k
    } else {
        0.0
    }
}

/// Sparse Metzler generator in compressed rows: row `i` gathers in-flows from columns.
#[derive(Debug, Clone)]
pub struct Generator {
    pattern_id: u64,
    n_comp: usize,
    n_rows: usize,
    row_ptr: Vec<usize>,
    col: Vec<u32>,
    val: Vec<f64>,
    diag: Vec<f64>,
    face_slots: Vec<(usize, usize)>,
    outlet_slots: Vec<usize>,
    outlet_rate: Vec<f64>,
    /// Base (ungated) values of `val`, saved by the first closure after a fill.
    base_val: Vec<f64>,
    base_saved: bool,
    moments: bool,
    res: Vec<Reservoir>,
}

/// A slow-stay reservoir of compartment `comp` (row `row`).
#[derive(Debug, Clone)]
struct Reservoir {
    comp: usize,
    row: usize,
    /// Entry of the reservoir row from the compartment (`α`).
    take_slot: usize,
    /// Entry of the compartment row from the reservoir (`β`).
    give_slot: usize,
    /// Entries carrying the compartment's exits (in other rows).
    exit_slots: Vec<usize>,
    /// `(w, T)` of the current level.
    phase: (f64, f64),
}

impl Generator {
    /// The sparsity pattern for `comp`, all rates zero; `with_moments` adds the two
    /// exit-time moment rows.
    pub fn new(comp: &Compartments, with_moments: bool) -> Self {
        Self::with_reservoirs(comp, with_moments, &[])
    }

    /// As [`Self::new`], with a slow-stay reservoir beside each compartment of
    /// `reservoirs` (rows after the moment rows, in that order; duplicates and indices
    /// beyond the compartments are ignored). They hold nothing until
    /// [`Self::set_slow_phases`] gives them a share.
    pub fn with_reservoirs(comp: &Compartments, with_moments: bool, reservoirs: &[usize]) -> Self {
        let n = comp.len();
        let mut res_comp: Vec<usize> = Vec::new();
        for &i in reservoirs {
            if i < n && !res_comp.contains(&i) {
                res_comp.push(i);
            }
        }
        let first_res = n + 1 + if with_moments { 2 } else { 0 };
        let n_rows = first_res + res_comp.len();
        // Count entries per row.
        let mut count = vec![0usize; n_rows];
        for f in comp.faces() {
            count[f.q as usize] += 1;
            count[f.p as usize] += 1;
        }
        count[n] += comp.outlet().len();
        if with_moments {
            count[n + 1] += 1;
            count[n + 2] += 1;
        }
        for (j, &i) in res_comp.iter().enumerate() {
            count[i] += 1;
            count[first_res + j] += 1;
        }
        let mut row_ptr = vec![0usize; n_rows + 1];
        for i in 0..n_rows {
            row_ptr[i + 1] = row_ptr[i] + count[i];
        }
        let nnz = row_ptr[n_rows];
        let mut fill = row_ptr.clone();
        let mut col = vec![0u32; nnz];
        let val = vec![0.0; nnz];
        let mut push = |row: usize, c: u32| {
            let s = fill[row];
            col[s] = c;
            fill[row] += 1;
            s
        };
        let mut face_slots = Vec::with_capacity(comp.faces().len());
        for f in comp.faces() {
            let into_q = push(f.q as usize, f.p);
            let into_p = push(f.p as usize, f.q);
            face_slots.push((into_q, into_p));
        }
        let outlet_slots: Vec<usize> = comp.outlet().iter().map(|&i| push(n, i)).collect();
        let moment_slots = if with_moments {
            vec![push(n + 1, n as u32), push(n + 2, n as u32 + 1)]
        } else {
            Vec::new()
        };
        let mut res = Vec::with_capacity(res_comp.len());
        for (j, &i) in res_comp.iter().enumerate() {
            let row = first_res + j;
            let take_slot = push(row, i as u32);
            let give_slot = push(i, row as u32);
            let mut exit_slots = Vec::new();
            for (f, &(into_q, into_p)) in comp.faces().iter().zip(&face_slots) {
                if f.p as usize == i {
                    exit_slots.push(into_q);
                }
                if f.q as usize == i {
                    exit_slots.push(into_p);
                }
            }
            for (&o, &s) in comp.outlet().iter().zip(&outlet_slots) {
                if o as usize == i {
                    exit_slots.push(s);
                }
            }
            res.push(Reservoir {
                comp: i,
                row,
                take_slot,
                give_slot,
                exit_slots,
                phase: (0.0, 0.0),
            });
        }
        let mut g = Self {
            pattern_id: NEXT_PATTERN.fetch_add(1, Ordering::Relaxed),
            n_comp: n,
            n_rows,
            row_ptr,
            col,
            val,
            diag: vec![0.0; n_rows],
            face_slots,
            outlet_slots,
            outlet_rate: vec![0.0; n],
            base_val: Vec::new(),
            base_saved: false,
            moments: with_moments,
            res,
        };
        for s in moment_slots {
            g.val[s] = 1.0;
        }
        g
    }

    /// Set the rates from compartment velocities `u` (`u[c · n + i]`, m/s).
    pub fn fill(&mut self, comp: &Compartments, u: &[f64], rule: FaceVelocity) {
        let n = self.n_comp;
        self.diag.iter_mut().for_each(|d| *d = 0.0);
        for (f, &(into_q, into_p)) in comp.faces().iter().zip(&self.face_slots) {
            let a = f.axis as usize;
            let up = u[a * n + f.p as usize];
            let uq = u[a * n + f.q as usize];
            let (k_pq, k_qp) = match rule {
                FaceVelocity::Average => {
                    let v = 0.5 * (up + uq);
                    (v.max(0.0) / f.dist_m, (-v).max(0.0) / f.dist_m)
                }
                FaceVelocity::Upwind => (up.max(0.0) / f.dist_m, (-uq).max(0.0) / f.dist_m),
            };
            self.val[into_q] = k_pq;
            self.val[into_p] = k_qp;
            self.diag[f.p as usize] -= k_pq;
            self.diag[f.q as usize] -= k_qp;
        }
        let dx = comp.mesh().spacing()[0];
        for (&i, &s) in comp.outlet().iter().zip(&self.outlet_slots) {
            let k = u[i as usize].max(0.0) / dx;
            self.val[s] = k;
            self.outlet_rate[i as usize] = k;
            self.diag[i as usize] -= k;
        }
        self.apply_reservoirs();
        self.base_saved = false;
    }

    /// Set `(w, T)` (share, mean slow stay in s) of every reservoir, in the order of
    /// [`Self::with_reservoirs`]; applied by the next [`Self::fill`] or [`Self::fill_rates`].
    ///
    /// Errors: a slice of the wrong length.
    pub fn set_slow_phases(&mut self, phases: &[(f64, f64)]) -> Result<()> {
        if phases.len() != self.res.len() {
            return Err(PbmError::DimensionMismatch {
                what: "slow phases (one per reservoir)",
                expected: self.res.len(),
                found: phases.len(),
            });
        }
        for (r, &p) in self.res.iter_mut().zip(phases) {
            r.phase = p;
        }
        Ok(())
    }

    /// The reservoirs' exchange ([`crate::phases::exchange`]) on the rates just filled.
    fn apply_reservoirs(&mut self) {
        for r in &self.res {
            let i = r.comp;
            let k = -self.diag[i];
            let (f, alpha, beta) = crate::phases::exchange(k, r.phase.0, r.phase.1);
            for &s in &r.exit_slots {
                self.val[s] *= f;
            }
            self.outlet_rate[i] *= f;
            self.diag[i] = -(k * f) - alpha;
            self.val[r.take_slot] = alpha;
            self.val[r.give_slot] = beta;
            self.diag[r.row] = -beta;
        }
    }

    /// `(compartment, row)` of every slow-stay reservoir.
    pub fn reservoirs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.res.iter().map(|r| (r.comp, r.row))
    }

    /// The rows that hold particles in the blender: the compartments and the reservoirs
    /// (the outlet bin and the moment rows left out).
    pub fn holding_rows(&self) -> [std::ops::Range<usize>; 2] {
        [0..self.n_comp, self.n_rows - self.res.len()..self.n_rows]
    }

    /// Particles of one species' state (`x` of length [`Self::n_rows`]) in the compartments
    /// and their reservoirs.
    pub fn held(&self, x: &[f64]) -> f64 {
        x[..self.n_comp].iter().sum::<f64>() + self.res.iter().map(|r| x[r.row]).sum::<f64>()
    }

    /// Set the rates directly: `face_k[f] = (k_pq, k_qp)` (1/s) for every face of
    /// [`Compartments::faces`] and `out_k[k]` (1/s) for every outlet compartment of
    /// [`Compartments::outlet`], as the flux closure ([`crate::flux_closure`]) gives them.
    /// Negative or non-finite rates are set to 0 (the closure never gives them).
    pub fn fill_rates(&mut self, comp: &Compartments, face_k: &[(f64, f64)], out_k: &[f64]) {
        let ok = stored_rate;
        self.diag.iter_mut().for_each(|d| *d = 0.0);
        for ((f, &(into_q, into_p)), &(k_pq, k_qp)) in
            comp.faces().iter().zip(&self.face_slots).zip(face_k)
        {
            let (k_pq, k_qp) = (ok(k_pq), ok(k_qp));
            self.val[into_q] = k_pq;
            self.val[into_p] = k_qp;
            self.diag[f.p as usize] -= k_pq;
            self.diag[f.q as usize] -= k_qp;
        }
        for ((&i, &s), &k) in comp.outlet().iter().zip(&self.outlet_slots).zip(out_k) {
            let k = ok(k);
            self.val[s] = k;
            self.outlet_rate[i as usize] = k;
            self.diag[i as usize] -= k;
        }
        self.apply_reservoirs();
        self.base_saved = false;
    }

    /// Gate the rates of the last [`Self::fill`] by the capacity closure: every entry of
    /// compartment row `q` (the in-flows of `q`) becomes `g[q]` times its base value, and
    /// `A_pp = −Σ_r A_rp` over compartments, outlet bin and reservoirs, so columns keep
    /// summing to zero. `g ≡ 1` restores the base rates (up to the order of the diagonal's
    /// sum, ≤ a few ulp). Costs one pass over the entries.
    ///
    /// Errors: `g` not of length [`Self::n_compartments`], or a factor outside `[0, 1]`.
    pub fn set_inflow_factors(&mut self, g: &[f64]) -> Result<()> {
        let n = self.n_comp;
        if g.len() != n {
            return Err(PbmError::DimensionMismatch {
                what: "closure factors",
                expected: n,
                found: g.len(),
            });
        }
        if let Some(&bad) = g.iter().find(|v| !(0.0..=1.0).contains(*v)) {
            return Err(PbmError::InvalidParameter {
                name: "closure factor",
                msg: format!("{bad}: must lie in [0, 1]"),
            });
        }
        if !self.base_saved {
            self.base_val.clone_from(&self.val);
            self.base_saved = true;
        }
        for (q, &gq) in g.iter().enumerate() {
            let r = self.row_ptr[q]..self.row_ptr[q + 1];
            for (v, &b) in self.val[r.clone()].iter_mut().zip(&self.base_val[r]) {
                *v = gq * b;
            }
        }
        self.diag[..n].iter_mut().for_each(|d| *d = 0.0);
        for r in &self.res {
            self.diag[r.row] = 0.0;
        }
        for k in 0..self.row_ptr[n + 1] {
            self.diag[self.col[k] as usize] -= self.val[k];
        }
        for r in &self.res {
            for k in self.row_ptr[r.row]..self.row_ptr[r.row + 1] {
                self.diag[self.col[k] as usize] -= self.val[k];
            }
        }
        Ok(())
    }

    /// Identifies the sparsity pattern: equal for clones, distinct for every
    /// [`Generator::new`].
    pub fn pattern_id(&self) -> u64 {
        self.pattern_id
    }

    /// Number of compartments `n`.
    pub fn n_compartments(&self) -> usize {
        self.n_comp
    }

    /// Number of rows: compartments, outlet bin, moment rows, reservoirs.
    pub fn n_rows(&self) -> usize {
        self.n_rows
    }

    /// Whether the exit-time moment rows are present.
    pub fn has_moments(&self) -> bool {
        self.moments
    }

    /// Diagonal `A_ii` (1/s).
    pub fn diag(&self) -> &[f64] {
        &self.diag
    }

    /// Off-diagonal entries of row `i`: `(column, rate)` pairs.
    pub fn row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let r = self.row_ptr[i]..self.row_ptr[i + 1];
        self.col[r.clone()]
            .iter()
            .zip(&self.val[r])
            .map(|(&c, &v)| (c as usize, v))
    }

    /// Raw compressed-row arrays `(row_ptr, col, val)` of the off-diagonal part.
    pub fn csr(&self) -> (&[usize], &[u32], &[f64]) {
        (&self.row_ptr, &self.col, &self.val)
    }

    /// Outlet rate `k_out,i` of every compartment (1/s; zero off the outlet slice).
    pub fn outlet_rate(&self) -> &[f64] {
        &self.outlet_rate
    }

    /// `Λ = max_i |A_ii|` (1/s), the uniformization rate.
    pub fn max_exit_rate(&self) -> f64 {
        self.diag.iter().fold(0.0f64, |m, d| m.max(d.abs()))
    }

    /// `y = A x` for one species (`x`, `y` of length [`Self::n_rows`]).
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        for i in 0..self.n_rows {
            let mut s = self.diag[i] * x[i];
            for k in self.row_ptr[i]..self.row_ptr[i + 1] {
                s += self.val[k] * x[self.col[k] as usize];
            }
            y[i] = s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::CompartmentParams;
    use crate::test_field::TestField;

    #[test]
    fn columns_over_compartments_and_outlet_sum_to_zero() {
        let f = TestField::cube(5, 0.1)
            .with_swirl(0.02)
            .with_transverse(0.003);
        let comp = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let mut g = Generator::new(&comp, false);
        let n = comp.len();
        let mut u = vec![0.0; 3 * n];
        let mut rnd = crate::test_field::uniform(12345);
        for v in &mut u {
            *v = (rnd() - 0.5) * 0.2;
        }
        g.fill(&comp, &u, FaceVelocity::Average);
        let mut colsum = vec![0.0; g.n_rows()];
        for i in 0..g.n_rows() {
            colsum[i] += g.diag()[i];
            for (c, v) in g.row(i) {
                assert!(v >= 0.0);
                colsum[c] += v;
            }
        }
        let scale = g.max_exit_rate();
        for s in &colsum[..=n] {
            assert!(s.abs() <= 1e-13 * scale, "{s}");
        }
    }

    #[test]
    fn face_rules_agree_on_uniform_flow_and_differ_on_opposed_streams() {
        let f = TestField::line(2, 0.2);
        let comp = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let mut avg = Generator::new(&comp, false);
        let mut up = Generator::new(&comp, false);
        // Uniform u_x = 0.1 m/s, Δx = 0.1 m: k = 1 /s forward, nothing back, outlet 1 /s.
        let u = [0.1, 0.1, 0.0, 0.0, 0.0, 0.0];
        avg.fill(&comp, &u, FaceVelocity::Average);
        up.fill(&comp, &u, FaceVelocity::Upwind);
        assert_eq!(avg.row(1).collect::<Vec<_>>(), vec![(0, 1.0)]);
        assert_eq!(up.row(1).collect::<Vec<_>>(), vec![(0, 1.0)]);
        assert_eq!(avg.row(0).collect::<Vec<_>>(), vec![(1, 0.0)]);
        // Opposed streams u_0 = 0.2, u_1 = −0.1: the average moves 0.05 m/s forward, the
        // upwind rule exchanges 2 /s forward and 1 /s back.
        let u = [0.2, -0.1, 0.0, 0.0, 0.0, 0.0];
        avg.fill(&comp, &u, FaceVelocity::Average);
        up.fill(&comp, &u, FaceVelocity::Upwind);
        let k = |g: &Generator, r: usize| g.row(r).next().map(|(_, v)| v).unwrap();
        assert!((k(&avg, 1) - 0.5).abs() < 1e-15 && k(&avg, 0).abs() < 1e-15);
        assert!((k(&up, 1) - 2.0).abs() < 1e-15 && (k(&up, 0) - 1.0).abs() < 1e-15);
        // The outlet never pulls material back in.
        assert!(up.outlet_rate()[1].abs() < 1e-15);
    }

    #[test]
    fn inflow_factors_scale_rows_and_keep_the_generator_conservative() {
        let f = TestField::cube(4, 0.1).with_swirl(0.02);
        let comp = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let n = comp.len();
        let mut g = Generator::new(&comp, true);
        let mut rnd = crate::test_field::uniform(99);
        let u: Vec<f64> = (0..3 * n).map(|_| (rnd() - 0.4) * 0.2).collect();
        g.fill(&comp, &u, FaceVelocity::Upwind);
        let base = g.clone();
        let gq: Vec<f64> = (0..n)
            .map(|i| if i % 7 == 0 { 0.0 } else { rnd() })
            .collect();
        g.set_inflow_factors(&gq).unwrap();
        let scale = base.max_exit_rate();
        let mut colsum = vec![0.0; g.n_rows()];
        for i in 0..g.n_rows() {
            colsum[i] += g.diag()[i];
            for ((c, v), (c0, v0)) in g.row(i).zip(base.row(i)) {
                assert_eq!(c, c0);
                // Compartment rows scaled by their factor; outlet and moment rows untouched.
                let want = if i < n { gq[i] * v0 } else { v0 };
                assert!(
                    v >= 0.0 && (v - want).abs() <= 1e-15 * scale,
                    "{i}: {v} vs {want}"
                );
                if i <= n {
                    colsum[c] += v;
                }
            }
        }
        for s in &colsum[..=n] {
            assert!(s.abs() <= 1e-13 * scale, "{s}");
        }
        // A compartment with factor 0 receives nothing.
        assert!(g.row(0).all(|(_, v)| v == 0.0));
        // Factors of one restore the base rates, from the stored base.
        g.set_inflow_factors(&vec![1.0; n]).unwrap();
        for i in 0..g.n_rows() {
            assert!((g.diag()[i] - base.diag()[i]).abs() <= 1e-15 * scale);
            for ((_, v), (_, v0)) in g.row(i).zip(base.row(i)) {
                assert!((v - v0).abs() <= 1e-15 * scale);
            }
        }
        // Bad factors are refused.
        assert!(g.set_inflow_factors(&vec![1.5; n]).is_err());
        assert!(g.set_inflow_factors(&[1.0]).is_err());
    }
}
