//! Integrators for one step of `dN/dt = A N + b`, `A` a sparse Metzler generator
//! ([`crate::flux::Generator`]) and `b ≥ 0` the constant feed of the step, applied to every
//! species column of the state.
//!
//! # Uniformization (default, [`Integrator::Uniformization`])
//! With `Λ ≥ max_i |A_ii|` (here `Λ = max(max_i |A_ii|, 1/h)`), `P = I + A/Λ` is
//! non-negative, and the feed enters as a source variable `σ ≡ 1` of the augmented system
//! `d(N, σ)/dt = [[A, b], [0, 0]] (N, σ)`, whose uniformized matrix keeps `σ = 1`. Then
//!
//! ```text
//! N(t + h) = Σ_{k≥0} π_k(Λh) v_k,   v_0 = N(t),   v_{k+1} = P v_k + b/Λ,
//! π_k(λ) = e^{−λ} λ^k / k!
//! ```
//!
//! exactly (Jensen 1953). The Poisson weights are computed in log space,
//! `ln π_k = −λ + k ln λ − ln k!`, so a large `λ = Λh` does not underflow and no step needs
//! splitting; the series is cut after the first `K > λ − 2` with the rigorous tail bound
//! `Σ_{j>K} π_j ≤ π_{K+1} / (1 − λ/(K+2)) < 10⁻¹⁴`, and the kept weights are renormalised to
//! sum to one. Every operation adds non-negative numbers (the diagonal of `P` is clamped at
//! `0` against round-off), so counts never go negative; each `P` column over compartments
//! and outlet bin sums to one, so particles are conserved to round-off; the result differs
//! from `exp(Ah)` by at most twice the tail bound, relative. Cost: about `λ + 8 √λ + 10`
//! sparse products per step.
//!
//! ## Age moments ([`Stepper::set_ageing`])
//! With ageing on, two further species carry the first and second age moments of the
//! particles of the material species `0, 1`: per row, `a₁ = Σ age` and `a₂ = Σ age²` over
//! the particles there (s·particles, s²·particles), with
//!
//! ```text
//! da₁/dt = A a₁ + I' c,   da₂/dt = A a₂ + 2 I' a₁,   c = N₀ + N₁
//! ```
//!
//! (`I'` the identity on the rows that hold particles, [`Generator::holding_rows`]; the feed
//! enters with age 0). The outlet bin of `a₁` and `a₂` then sums the age and the squared
//! age of every particle discharged, so the exit ages of any window have their mean and
//! variance exactly. The block-triangular generator of `(c, a₁, a₂)` is Metzler with the
//! same diagonal, so the same series applies with `v_{k+1} = P_M v_k + b/Λ`,
//! `P_M v = (P c, P a₁ + I' c/Λ, P a₂ + 2 I' a₁/Λ)`: non-negative, and exact up to the
//! truncation. `P_M` is not substochastic, so the left-out tail is bounded by the Poisson
//! tail times the largest term kept, and a term of `a₁` (of `a₂`) exceeds the starting value
//! by at most `k ‖c‖/Λ` (by `2 k ‖a₁‖/Λ`, `‖a₁‖` the largest of its terms): with
//! `k ≤ K ≈ Λh + 8 √(Λh)`, a few step lengths of age per term. Only the uniformization
//! carries them.
//!
//! # Backward Euler ([`Integrator::BackwardEuler`])
//! `(I − h A) N₁ = N₀ + h b`, solved by faer's sparse LU with partial pivoting; `I − hA` is
//! an M-matrix (column diagonally dominant), so in exact arithmetic `N₁ ≥ 0` and
//! `1ᵀ N₁ = 1ᵀ N₀ + h 1ᵀ b`. First-order accurate; the factorisation is reused while the
//! generator and the step do not change. Optional sub-steps of at most `max_step_s`.
//!
//! # Dopri5 ([`Integrator::Dopri5`])
//! The explicit Dormand–Prince 5(4) pair of `ode_solvers` with the given `rtol`/`atol`
//! (state as a nalgebra `DVector`). Its stability region bounds the step near
//! `3.3 / ρ(A)`, so stiff fields (fast swirl on fine meshes) cost many steps; it may stop
//! with a stiffness error.
//!
//! # Explicit Euler ([`Integrator::ExplicitEuler`])
//! `N₁ = N₀ + h (A N₀ + b)` with fixed sub-steps of at most `max_step_s`; stable only for
//! `h Λ ≤ 1` (there it also stays non-negative), it goes negative and blows up beyond.
//!
//! # References
//! A. Jensen (1953), Skand. Aktuarietidskr. 36, 87 ("Markoff chains as an aid in the study
//! of Markoff processes"); C. Moler & C. Van Loan (2003), SIAM Rev. 45, 3 (method 9 and the
//! uniformization discussion); J. R. Dormand & P. J. Prince (1980), J. Comput. Appl. Math. 6, 19.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Lu, SymbolicLu};
use faer::sparse::{SparseColMat, Triplet};
use nalgebra::DVector;
use ode_solvers::{Dopri5, System};
use serde::{Deserialize, Serialize};

use crate::error::{PbmError, Result};
use crate::flux::Generator;
use field::kernels::{madd, with_fma};

/// Right tail of the Poisson series left out by the uniformization.
pub const POISSON_TAIL: f64 = 1e-14;

/// The time integrator of one coupling step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// Exact exponential by uniformization (default).
    #[default]
    Uniformization,
    /// Backward Euler on a sparse LU; `max_step_s`: sub-step bound (`None`: one step).
    BackwardEuler {
        /// Largest sub-step (s).
        max_step_s: Option<f64>,
    },
    /// Dormand–Prince 5(4) (explicit, adaptive).
    Dopri5 {
        /// Relative tolerance.
        rtol: f64,
        /// Absolute tolerance (particles).
        atol: f64,
    },
    /// Fixed-step explicit Euler.
    ExplicitEuler {
        /// Largest sub-step (s).
        max_step_s: f64,
    },
}

impl Integrator {
    /// Short label for tables: name and step or tolerance.
    pub fn label(&self) -> (String, String) {
        match *self {
            Self::Uniformization => ("uniformization".into(), "exact".into()),
            Self::BackwardEuler { max_step_s } => (
                "backward-euler".into(),
                max_step_s.map_or("h = dt".into(), |h| format!("h <= {h} s")),
            ),
            Self::Dopri5 { rtol, atol } => {
                ("dopri5".into(), format!("rtol {rtol:e}, atol {atol:e}"))
            }
            Self::ExplicitEuler { max_step_s } => {
                ("explicit-euler".into(), format!("h <= {max_step_s} s"))
            }
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        let pos = crate::error::positive;
        match *self {
            Self::Uniformization => Ok(()),
            Self::BackwardEuler { max_step_s } => {
                max_step_s.map_or(Ok(()), |h| pos("max_step_s", h))
            }
            Self::Dopri5 { rtol, atol } => {
                pos("rtol", rtol)?;
                pos("atol", atol)
            }
            Self::ExplicitEuler { max_step_s } => pos("max_step_s", max_step_s),
        }
    }
}

/// Work done by one [`Stepper::advance`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepStats {
    /// Internal steps (accepted) taken.
    pub substeps: u64,
    /// Rejected internal steps (Dopri5).
    pub rejected: u64,
    /// Sparse products `A x` (or `P x`) evaluated.
    pub matvecs: u64,
    /// Sparse LU factorisations.
    pub factorisations: u64,
}

impl std::ops::AddAssign for StepStats {
    fn add_assign(&mut self, o: Self) {
        self.substeps += o.substeps;
        self.rejected += o.rejected;
        self.matvecs += o.matvecs;
        self.factorisations += o.factorisations;
    }
}

/// The constant feed of a step: `b_s,inlet[k] = rates[s] · shares[s · inlet.len() + k]` on
/// each inlet row (particles/s), zero elsewhere.
///
/// `shares` holds, species-major, the share of each species' feed entering each inlet row
/// ([`crate::mesh::Compartments::feed_shares`]); each species' shares should be `≥ 0` and
/// sum to one for the feed to enter at exactly `rates[s]`. [`equal_shares`] spreads every
/// species evenly.
#[derive(Debug, Clone, Copy)]
pub struct Source<'a> {
    /// Inlet rows.
    pub inlet: &'a [u32],
    /// Per-species feed rate (particles/s).
    pub rates: &'a [f64],
    /// Per-species share of each inlet row: `shares[s · inlet.len() + k]`.
    pub shares: &'a [f64],
}

/// Shares `1 / n_inlet` for every species and inlet row (`n_species · n_inlet` values).
pub fn equal_shares(n_inlet: usize, n_species: usize) -> Vec<f64> {
    let v = if n_inlet == 0 {
        0.0
    } else {
        1.0 / n_inlet as f64
    };
    vec![v; n_inlet * n_species]
}

impl Source<'_> {
    /// Feed rate of species `s` into inlet row number `k`, times `scale` (particles/s).
    #[inline]
    fn b(&self, s: usize, k: usize, scale: f64) -> f64 {
        self.rates[s] * self.shares[s * self.inlet.len() + k] * scale
    }

    fn check(&self, n_rows: usize) -> Result<()> {
        let want = self.rates.len() * self.inlet.len();
        if self.shares.len() != want {
            return Err(PbmError::DimensionMismatch {
                what: "feed shares (species x inlet rows)",
                expected: want,
                found: self.shares.len(),
            });
        }
        if let Some(&i) = self.inlet.iter().find(|&&i| i as usize >= n_rows) {
            return Err(PbmError::DimensionMismatch {
                what: "inlet row (must be below the number of rows)",
                expected: n_rows,
                found: i as usize,
            });
        }
        Ok(())
    }
}

/// An integrator with its caches (uniformized matrix, LU factors) and work buffers.
pub struct Stepper {
    integrator: Integrator,
    uni_key: Option<u64>,
    lambda: f64,
    pdiag: Vec<f64>,
    pval: Vec<f64>,
    /// `P`'s off-diagonal part laid out for the product.
    hybrid: Option<Hybrid>,
    lu_key: Option<(u64, u64)>,
    lu: Option<Lu<usize, f64>>,
    symbolic: Option<(u64, SymbolicLu<usize>)>,
    v: Vec<f64>,
    w: Vec<f64>,
    acc: Vec<f64>,
    feed: Vec<f64>,
    /// The Poisson weights of each output of a dense step.
    outs: Vec<Weights>,
    /// The output of a single uniformization step.
    dense: Vec<f64>,
    ageing: Option<Ageing>,
}

/// The Poisson weights `π_k(λ)` of one output of the uniformization series.
#[derive(Debug, Clone, Copy)]
struct Weights {
    lam: f64,
    ln_lam: f64,
    /// `ln π_k(λ)` of the current term.
    lw: f64,
    /// Sum of the weights kept.
    wsum: f64,
    done: bool,
}

/// The age-moment species of a state ([`Stepper::set_ageing`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ageing {
    /// Species index of `a₁`; `a₂` follows it. The materials are species 0 and 1.
    pub first: usize,
    /// Rows that hold particles ([`Generator::holding_rows`]).
    pub rows: [std::ops::Range<usize>; 2],
}

/// Width of the fixed-width layout of the uniformized matrix: the six face neighbours of a
/// compartment. The product over it needs no row pointers and a fixed inner loop, and adds
/// the same terms in the same order as the compressed-row product (the padding adds exact
/// zeros), so the result is bit for bit the same.
pub const ELL_WIDTH: usize = 6;

/// `P`'s off-diagonal part split for the product: its leading rows that have at most
/// [`ELL_WIDTH`] entries (the compartments, whose entries are their face neighbours) in the
/// fixed-width layout, the rest (the outlet bin, with one entry per outlet compartment, and
/// the moment rows) in compressed rows.
#[derive(Debug, Clone, PartialEq)]
struct Hybrid {
    /// Rows `0..ell_rows` are in the fixed-width layout.
    ell_rows: usize,
    ell_col: Vec<u32>,
    ell_val: Vec<f64>,
}

impl Hybrid {
    fn new(row_ptr: &[usize], col: &[u32], val: &[f64]) -> Hybrid {
        let n = row_ptr.len().saturating_sub(1);
        let ell_rows = (0..n)
            .position(|i| row_ptr[i + 1] - row_ptr[i] > ELL_WIDTH)
            .unwrap_or(n);
        let mut ell_col = Vec::with_capacity(ell_rows * ELL_WIDTH);
        let mut ell_val = Vec::with_capacity(ell_rows * ELL_WIDTH);
        for i in 0..ell_rows {
            let r = row_ptr[i]..row_ptr[i + 1];
            let pad = ELL_WIDTH - r.len();
            ell_col.extend_from_slice(&col[r.clone()]);
            ell_val.extend_from_slice(&val[r]);
            ell_col.extend(std::iter::repeat_n(i as u32, pad));
            ell_val.extend(std::iter::repeat_n(0.0, pad));
        }
        Hybrid {
            ell_rows,
            ell_col,
            ell_val,
        }
    }

    /// `out_s = D x_s + P_off x_s` for every species `s` of the row-major `x`
    /// (`x[i · ns + s]`, `n` rows of `ns` species); each species sums the same terms in the
    /// same order as the compressed-row product. The species of a row sit side by side, so
    /// one load of a neighbour's row serves every species and the additions of the species
    /// are independent chains that the processor overlaps and packs into vector
    /// instructions (one species alone is bound by the latency of one addition after
    /// another). On an x86-64 processor with AVX2 and FMA (detected at run time) the
    /// products and additions are fused (one rounding instead of two), so the last bits
    /// differ from those of other processors; every term is non-negative either way.
    #[allow(clippy::too_many_arguments)]
    fn matvec(
        &self,
        d: &[f64],
        row_ptr: &[usize],
        col: &[u32],
        val: &[f64],
        n: usize,
        ns: usize,
        x: &[f64],
        out: &mut [f64],
    ) {
        let p = Product {
            hy: self,
            d,
            row_ptr,
            col,
            val,
            n,
            x,
        };
        with_fma(
            #[inline(always)]
            |fused| {
                if fused {
                    p.run::<true>(ns, out)
                } else {
                    p.run::<false>(ns, out)
                }
            },
        );
    }
}

/// The operands of [`Hybrid::matvec`].
#[derive(Clone, Copy)]
struct Product<'a> {
    hy: &'a Hybrid,
    d: &'a [f64],
    row_ptr: &'a [usize],
    col: &'a [u32],
    val: &'a [f64],
    n: usize,
    x: &'a [f64],
}

impl Product<'_> {
    #[inline(always)]
    fn run<const FUSED: bool>(self, ns: usize, out: &mut [f64]) {
        match ns {
            1 => self.rows::<1, FUSED>(out),
            2 => self.rows::<2, FUSED>(out),
            3 => self.rows::<3, FUSED>(out),
            4 => self.rows::<4, FUSED>(out),
            5 => self.rows::<5, FUSED>(out),
            6 => self.rows::<6, FUSED>(out),
            // Any number of species, through the compressed rows.
            _ => {
                let (d, x) = (self.d, self.x);
                for i in 0..self.n {
                    for s in 0..ns {
                        let mut y = d[i] * x[i * ns + s];
                        for j in self.row_ptr[i]..self.row_ptr[i + 1] {
                            y = madd::<FUSED>(self.val[j], x[self.col[j] as usize * ns + s], y);
                        }
                        out[i * ns + s] = y;
                    }
                }
            }
        }
    }

    /// [`Hybrid::matvec`] for `K` species.
    #[inline(always)]
    fn rows<const K: usize, const FUSED: bool>(self, out: &mut [f64]) {
        let (hy, d, x) = (self.hy, self.d, self.x);
        let row = |i: usize| -> [f64; K] {
            let mut r = [0.0; K];
            r.copy_from_slice(&x[i * K..(i + 1) * K]);
            r
        };
        let ell = hy
            .ell_col
            .chunks_exact(ELL_WIDTH)
            .zip(hy.ell_val.chunks_exact(ELL_WIDTH));
        let (head, tail) = out.split_at_mut(hy.ell_rows * K);
        for (i, ((c, v), o)) in ell.zip(head.chunks_exact_mut(K)).enumerate() {
            let xi = row(i);
            let mut y: [f64; K] = std::array::from_fn(|s| d[i] * xi[s]);
            for k in 0..ELL_WIDTH {
                let (xk, vk) = (row(c[k] as usize), v[k]);
                for s in 0..K {
                    y[s] = madd::<FUSED>(vk, xk[s], y[s]);
                }
            }
            o.copy_from_slice(&y);
        }
        for (i, o) in (hy.ell_rows..self.n).zip(tail.chunks_exact_mut(K)) {
            let xi = row(i);
            let mut y: [f64; K] = std::array::from_fn(|s| d[i] * xi[s]);
            for j in self.row_ptr[i]..self.row_ptr[i + 1] {
                let (xj, vj) = (row(self.col[j] as usize), self.val[j]);
                for s in 0..K {
                    y[s] = madd::<FUSED>(vj, xj[s], y[s]);
                }
            }
            o.copy_from_slice(&y);
        }
    }
}

/// `acc += w x`, with fused multiply-adds where [`Hybrid::matvec`] has them.
fn axpy(acc: &mut [f64], w: f64, x: &[f64]) {
    #[inline(always)]
    fn run<const FUSED: bool>(acc: &mut [f64], w: f64, x: &[f64]) {
        for (a, &x) in acc.iter_mut().zip(x) {
            *a = madd::<FUSED>(w, x, *a);
        }
    }
    with_fma(
        #[inline(always)]
        |fused| {
            if fused {
                run::<true>(acc, w, x)
            } else {
                run::<false>(acc, w, x)
            }
        },
    )
}

impl std::fmt::Debug for Stepper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stepper")
            .field("integrator", &self.integrator)
            .finish_non_exhaustive()
    }
}

impl Stepper {
    /// A stepper for `integrator`.
    pub fn new(integrator: Integrator) -> Self {
        Self {
            integrator,
            uni_key: None,
            lambda: 0.0,
            pdiag: Vec::new(),
            pval: Vec::new(),
            hybrid: None,
            lu_key: None,
            lu: None,
            symbolic: None,
            v: Vec::new(),
            w: Vec::new(),
            acc: Vec::new(),
            feed: Vec::new(),
            outs: Vec::new(),
            dense: Vec::new(),
            ageing: None,
        }
    }

    /// Carry the age moments of the materials in the species `ageing.first` and the one
    /// after it (see the module docs); `None`: no coupling, every species on its own. Only
    /// [`Integrator::Uniformization`] carries them: [`Stepper::advance`] refuses the others.
    pub fn set_ageing(&mut self, ageing: Option<Ageing>) {
        self.ageing = ageing;
    }

    /// The integrator.
    pub fn integrator(&self) -> Integrator {
        self.integrator
    }

    /// Advance `state` (species-major, `state[s · n_rows + i]`) by `h` seconds under
    /// generator `gen` (identified by `gen_id` for the caches: a new id whenever its values
    /// change) and the constant feed `src`. `t_s` only labels errors.
    pub fn advance(
        &mut self,
        gen: &Generator,
        gen_id: u64,
        src: Source<'_>,
        state: &mut [f64],
        h: f64,
        t_s: f64,
    ) -> Result<StepStats> {
        self.check_step(gen, src, state.len(), h)?;
        match self.integrator {
            Integrator::Uniformization => Ok(self.uniformization(gen, gen_id, src, state, h)),
            Integrator::BackwardEuler { max_step_s } => {
                let m = max_step_s.map_or(1, |hm| (h / hm - 1e-9).ceil().max(1.0) as u64);
                self.backward_euler(gen, gen_id, src, state, h / m as f64, m, t_s)
            }
            Integrator::ExplicitEuler { max_step_s } => {
                let m = (h / max_step_s - 1e-9).ceil().max(1.0) as u64;
                Ok(self.explicit_euler(gen, src, state, h / m as f64, m))
            }
            Integrator::Dopri5 { rtol, atol } => dopri5(gen, src, state, h, rtol, atol, t_s),
        }
    }

    /// The checks of a step: state length, step, feed, and the age-moment species.
    fn check_step(&self, gen: &Generator, src: Source<'_>, state_len: usize, h: f64) -> Result<()> {
        let n = gen.n_rows();
        if state_len != n * src.rates.len() {
            return Err(PbmError::DimensionMismatch {
                what: "state length (rows x species)",
                expected: n * src.rates.len(),
                found: state_len,
            });
        }
        crate::error::positive("step (s)", h)?;
        src.check(n)?;
        if let Some(a) = &self.ageing {
            if !matches!(self.integrator, Integrator::Uniformization) {
                return Err(PbmError::InvalidParameter {
                    name: "integrator",
                    msg: "the exit-age moments need the uniformization integrator".into(),
                });
            }
            if a.first < 2 || a.first + 2 > src.rates.len() || a.rows.iter().any(|r| r.end > n) {
                return Err(PbmError::DimensionMismatch {
                    what: "age-moment species (after the materials) and rows",
                    expected: src.rates.len(),
                    found: a.first + 2,
                });
            }
        }
        Ok(())
    }

    /// Advance `state` under the uniformization by `m` consecutive steps of `h` seconds with
    /// the same generator and feed, writing the state after each of them to `out` (`m`
    /// blocks of `state.len()`, in order; `state` itself is left as it was). One series
    /// serves every step: the terms `v_k` do not depend on the time, so
    /// `N(t + j h) = Σ_k π_k(j Λ h) v_k` for every `j` (dense output), and the products are
    /// those of one step of `m h` (about `mλ + 8 √(mλ) + 10`) instead of `m` times those of
    /// one step (`m (λ + 8 √λ + 10)`). Each output keeps the truncation of
    /// [`Stepper::advance`] (right tail below [`POISSON_TAIL`], the weights renormalised);
    /// below its mean a term whose weight is under `1e-17` is left out (at most `K · 1e-17`
    /// of the weight, renormalised away). Only [`Integrator::Uniformization`] has it; any
    /// other integrator returns [`PbmError::InvalidParameter`].
    #[allow(clippy::too_many_arguments)]
    pub fn advance_dense(
        &mut self,
        gen: &Generator,
        gen_id: u64,
        src: Source<'_>,
        state: &[f64],
        h: f64,
        m: usize,
        out: &mut Vec<f64>,
    ) -> Result<StepStats> {
        if !matches!(self.integrator, Integrator::Uniformization) {
            return Err(PbmError::InvalidParameter {
                name: "integrator",
                msg: "several steps from one series need the uniformization integrator".into(),
            });
        }
        self.check_step(gen, src, state.len(), h)?;
        Ok(self.dense_series(gen, gen_id, src, state, h, m, out))
    }

    /// The series of [`Stepper::advance_dense`], on a step already checked
    /// ([`Stepper::check_step`]).
    #[allow(clippy::too_many_arguments)]
    fn dense_series(
        &mut self,
        gen: &Generator,
        gen_id: u64,
        src: Source<'_>,
        state: &[f64],
        h: f64,
        m: usize,
        out: &mut Vec<f64>,
    ) -> StepStats {
        let m = m.max(1);
        let n = gen.n_rows();
        let ns = src.rates.len();
        let len = n * ns;
        let lambda_rate = gen.max_exit_rate().max(1.0 / h);
        if self.uni_key != Some(gen_id) || self.lambda.to_bits() != lambda_rate.to_bits() {
            let (_, _, val) = gen.csr();
            self.lambda = lambda_rate;
            self.pdiag = gen
                .diag()
                .iter()
                .map(|d| (1.0 + d / lambda_rate).max(0.0))
                .collect();
            self.pval = val.iter().map(|v| v / lambda_rate).collect();
            self.hybrid = Some(Hybrid::new(gen.csr().0, gen.csr().1, &self.pval));
            self.uni_key = Some(gen_id);
        }
        // b/Λ of every species and inlet row.
        let mi = src.inlet.len();
        self.feed.clear();
        for s in 0..ns {
            for k in 0..mi {
                self.feed.push(src.b(s, k, 1.0 / lambda_rate));
            }
        }
        // The series runs on the state row by row (`v[i · ns + s]`), see `Hybrid::matvec`.
        self.v.clear();
        self.v.resize(len, 0.0);
        for (s, col) in state.chunks_exact(n).enumerate() {
            for (i, &x) in col.iter().enumerate() {
                self.v[i * ns + s] = x;
            }
        }
        self.w.resize(len, 0.0);
        self.acc.clear();
        self.acc.resize(m * len, 0.0);
        // Per output j: λ_j = j Λ h, ln λ_j, ln π_k(λ_j), the kept weight, and whether its
        // series is complete.
        self.outs.clear();
        self.outs.extend((1..=m).map(|j| {
            let lam = lambda_rate * h * j as f64;
            Weights {
                lam,
                ln_lam: lam.ln(),
                lw: -lam,
                wsum: 0.0,
                done: false,
            }
        }));
        let lam_max = lambda_rate * h * m as f64;
        let k_cap = (lam_max + 50.0 * lam_max.sqrt() + 100.0) as u64;
        let mut k: u64 = 0;
        loop {
            let mut all_done = true;
            for (j, o) in self.outs.iter_mut().enumerate() {
                if o.done {
                    continue;
                }
                // Below the mean, weights under 1e-17 are left out (see the doc comment);
                // their exponential is not even taken (ln 1e-17 = -39.1, with a margin).
                let below = m > 1 && (k as f64) < o.lam;
                let wk = if below && o.lw < -40.0 {
                    0.0
                } else {
                    o.lw.exp()
                };
                if wk > 0.0 && (!below || wk >= 1e-17) {
                    axpy(&mut self.acc[j * len..(j + 1) * len], wk, &self.v);
                    o.wsum += wk;
                }
                let lw_next = o.lw + o.ln_lam - ((k + 1) as f64).ln();
                let kk = (k + 2) as f64;
                if (kk > o.lam && lw_next.exp() / (1.0 - o.lam / kk) < POISSON_TAIL) || k >= k_cap {
                    o.done = true;
                } else {
                    all_done = false;
                }
                o.lw = lw_next;
            }
            if all_done {
                break;
            }
            // v ← P v + b/Λ
            let (row_ptr, col, _) = gen.csr();
            if let Some(hy) = &self.hybrid {
                hy.matvec(
                    &self.pdiag,
                    row_ptr,
                    col,
                    &self.pval,
                    n,
                    ns,
                    &self.v,
                    &mut self.w,
                );
            }
            for s in 0..ns {
                for (&i, &b) in src.inlet.iter().zip(&self.feed[s * mi..(s + 1) * mi]) {
                    self.w[i as usize * ns + s] += b;
                }
            }
            if let Some(a) = &self.ageing {
                // The ageing coupling of P_M, from the v of this term.
                let inv = 1.0 / lambda_rate;
                let f1 = a.first;
                for r in a.rows.iter().cloned() {
                    for i in r {
                        let (v, w) = (&self.v[i * ns..(i + 1) * ns], &mut self.w[i * ns..]);
                        w[f1] += (v[0] + v[1]) * inv;
                        w[f1 + 1] += 2.0 * v[f1] * inv;
                    }
                }
            }
            std::mem::swap(&mut self.v, &mut self.w);
            k += 1;
        }
        out.clear();
        out.resize(m * len, 0.0);
        for (j, o) in self.outs.iter().enumerate() {
            let inv = 1.0 / o.wsum;
            let acc = &self.acc[j * len..(j + 1) * len];
            for (s, col) in out[j * len..(j + 1) * len].chunks_exact_mut(n).enumerate() {
                for (i, x) in col.iter_mut().enumerate() {
                    *x = acc[i * ns + s] * inv;
                }
            }
        }
        StepStats {
            substeps: m as u64,
            rejected: 0,
            matvecs: k,
            factorisations: 0,
        }
    }

    /// One step of the uniformization, checked by [`Stepper::advance`] (the series of
    /// [`Stepper::advance_dense`] with one output).
    fn uniformization(
        &mut self,
        gen: &Generator,
        gen_id: u64,
        src: Source<'_>,
        state: &mut [f64],
        h: f64,
    ) -> StepStats {
        let mut out = std::mem::take(&mut self.dense);
        let st = self.dense_series(gen, gen_id, src, state, h, 1, &mut out);
        state.copy_from_slice(&out[..state.len()]);
        self.dense = out;
        st
    }

    #[allow(clippy::too_many_arguments)]
    fn backward_euler(
        &mut self,
        gen: &Generator,
        gen_id: u64,
        src: Source<'_>,
        state: &mut [f64],
        h: f64,
        m: u64,
        t_s: f64,
    ) -> Result<StepStats> {
        let n = gen.n_rows();
        let ns = src.rates.len();
        let mut stats = StepStats::default();
        let key = (gen_id, h.to_bits());
        if self.lu_key != Some(key) || self.lu.is_none() {
            let mut trip = Vec::with_capacity(n + gen.csr().1.len());
            for i in 0..n {
                trip.push(Triplet::new(i, i, 1.0 - h * gen.diag()[i]));
                for (c, v) in gen.row(i) {
                    trip.push(Triplet::new(i, c, -h * v));
                }
            }
            let mat =
                SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trip).map_err(|e| {
                    PbmError::Singular {
                        t_s,
                        msg: format!("{e:?}"),
                    }
                })?;
            let singular = |e: &dyn std::fmt::Debug| PbmError::Singular {
                t_s,
                msg: format!("{e:?}"),
            };
            // The pattern is fixed per generator: reuse its symbolic analysis.
            let sym = match &self.symbolic {
                Some((id, sym)) if *id == gen.pattern_id() => sym.clone(),
                _ => {
                    let sym = SymbolicLu::try_new(mat.symbolic()).map_err(|e| singular(&e))?;
                    self.symbolic = Some((gen.pattern_id(), sym.clone()));
                    sym
                }
            };
            let lu = Lu::try_new_with_symbolic(sym, mat.as_ref()).map_err(|e| singular(&e))?;
            self.lu = Some(lu);
            self.lu_key = Some(key);
            stats.factorisations += 1;
        }
        let Some(lu) = self.lu.as_ref() else {
            return Err(PbmError::Singular {
                t_s,
                msg: "no factorisation".into(),
            });
        };
        for _ in 0..m {
            for s in 0..ns {
                for (k, &i) in src.inlet.iter().enumerate() {
                    state[s * n + i as usize] += src.b(s, k, h);
                }
            }
            let rhs = faer::MatMut::from_column_major_slice_mut(state, n, ns);
            lu.solve_in_place(rhs);
            stats.substeps += 1;
        }
        if state.iter().any(|x| !x.is_finite()) {
            return Err(PbmError::Singular {
                t_s,
                msg: "non-finite solution".into(),
            });
        }
        Ok(stats)
    }

    fn explicit_euler(
        &mut self,
        gen: &Generator,
        src: Source<'_>,
        state: &mut [f64],
        h: f64,
        m: u64,
    ) -> StepStats {
        let n = gen.n_rows();
        let ns = src.rates.len();
        self.w.resize(n, 0.0);
        for _ in 0..m {
            for s in 0..ns {
                let x = &mut state[s * n..(s + 1) * n];
                gen.apply(x, &mut self.w);
                for (k, &i) in src.inlet.iter().enumerate() {
                    self.w[i as usize] += src.b(s, k, 1.0);
                }
                for (xi, &d) in x.iter_mut().zip(&self.w) {
                    *xi += h * d;
                }
            }
        }
        StepStats {
            substeps: m,
            rejected: 0,
            matvecs: m * ns as u64,
            factorisations: 0,
        }
    }
}

struct Rhs<'a> {
    gen: &'a Generator,
    inlet: &'a [u32],
    /// `b[s · inlet.len() + k]`: feed of species `s` into inlet row `k` (particles/s).
    b: Vec<f64>,
    n_species: usize,
}

impl System<f64, DVector<f64>> for Rhs<'_> {
    fn system(&self, _t: f64, y: &DVector<f64>, dy: &mut DVector<f64>) {
        let n = self.gen.n_rows();
        let m = self.inlet.len();
        let ys = y.as_slice();
        let dys = dy.as_mut_slice();
        for s in 0..self.n_species {
            self.gen
                .apply(&ys[s * n..(s + 1) * n], &mut dys[s * n..(s + 1) * n]);
            for (&i, &b) in self.inlet.iter().zip(&self.b[s * m..(s + 1) * m]) {
                dys[s * n + i as usize] += b;
            }
        }
    }
}

fn dopri5(
    gen: &Generator,
    src: Source<'_>,
    state: &mut [f64],
    h: f64,
    rtol: f64,
    atol: f64,
    t_s: f64,
) -> Result<StepStats> {
    let m = src.inlet.len();
    let ns = src.rates.len();
    let rhs = Rhs {
        gen,
        inlet: src.inlet,
        b: (0..ns)
            .flat_map(|s| (0..m).map(move |k| (s, k)))
            .map(|(s, k)| src.b(s, k, 1.0))
            .collect(),
        n_species: ns,
    };
    let y0 = DVector::from_column_slice(state);
    let mut solver = Dopri5::from_param(
        rhs,
        0.0,
        h,
        h,
        y0,
        rtol,
        atol,
        0.9,
        0.04,
        0.2,
        10.0,
        h,
        0.0,
        100_000,
        1000,
        ode_solvers::dop_shared::OutputType::Sparse,
    );
    let stats = solver.integrate().map_err(|e| PbmError::ExplicitFailed {
        t_s,
        msg: e.to_string(),
    })?;
    let Some(y) = solver.y_out().last() else {
        return Err(PbmError::ExplicitFailed {
            t_s,
            msg: "no output".into(),
        });
    };
    state.copy_from_slice(y.as_slice());
    Ok(StepStats {
        substeps: u64::from(stats.accepted_steps),
        rejected: u64::from(stats.rejected_steps),
        matvecs: u64::from(stats.num_eval),
        factorisations: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flux::FaceVelocity;
    use crate::mesh::{CompartmentParams, Compartments};
    use crate::test_field::TestField;

    /// A generator on a `n³` test-field mesh with seeded random velocities (m/s).
    fn random_generator(n: usize, seed: u64, scale_m_per_s: f64) -> (Compartments, Generator) {
        let f = TestField::cube(n, 0.1);
        let comp = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let mut g = Generator::new(&comp, false);
        let mut rnd = crate::test_field::uniform(seed);
        let u: Vec<f64> = (0..3 * comp.len())
            .map(|_| (rnd() - 0.3) * scale_m_per_s)
            .collect();
        g.fill(&comp, &u, FaceVelocity::Average);
        (comp, g)
    }

    /// The fused product (AVX2 + FMA) and the plain one sum the same terms: for every
    /// number of species they agree to a few units of rounding of the sum of the terms'
    /// magnitudes, and the dispatched product is one of the two bit for bit. A uniformized
    /// matrix is non-negative, so the bound is relative to the result itself.
    #[test]
    fn the_fused_and_the_plain_products_agree_to_rounding() {
        let (_, g) = random_generator(5, 11, 0.3);
        let lam = g.max_exit_rate();
        let (row_ptr, col, val) = g.csr();
        let pval: Vec<f64> = val.iter().map(|v| v / lam).collect();
        let pdiag: Vec<f64> = g.diag().iter().map(|d| (1.0 + d / lam).max(0.0)).collect();
        let hy = Hybrid::new(row_ptr, col, &pval);
        let n = g.n_rows();
        for ns in 1..=8 {
            let x: Vec<f64> = (0..n * ns).map(|i| 1.0 + ((i * 37) % 101) as f64).collect();
            let p = Product {
                hy: &hy,
                d: &pdiag,
                row_ptr,
                col,
                val: &pval,
                n,
                x: &x,
            };
            let (mut plain, mut fused, mut dispatched) =
                (vec![0.0; n * ns], vec![0.0; n * ns], vec![0.0; n * ns]);
            p.run::<false>(ns, &mut plain);
            p.run::<true>(ns, &mut fused);
            hy.matvec(&pdiag, row_ptr, col, &pval, n, ns, &x, &mut dispatched);
            for ((a, b), c) in plain.iter().zip(&fused).zip(&dispatched) {
                assert!(
                    *a > 0.0 && (a - b).abs() <= 8.0 * f64::EPSILON * a,
                    "{a} {b}"
                );
                assert!(c.to_bits() == a.to_bits() || c.to_bits() == b.to_bits());
            }
        }
        let (x, mut acc) = (vec![3.0, 1e-3, 7.5, 2.0, 9.0], vec![1.0; 5]);
        axpy(&mut acc, 0.25, &x);
        // Every product is exact (w = 1/4), so both paths give the same sums.
        let want: [f64; 5] = [1.75, 1.00025, 2.875, 1.5, 3.25];
        assert!(
            acc.iter()
                .zip(want)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{acc:?}"
        );
    }

    #[test]
    fn single_tank_matches_the_closed_form_at_any_lambda_h() {
        // dN/dt = −k N + b:  N(h) = N₀ e^{−kh} + (b/k)(1 − e^{−kh}); W(h) = N₀ + bh − N(h).
        for (u, h) in [(0.05, 0.1), (1.0, 1.0), (20.0, 2.0)] {
            let f = TestField::line(1, 0.1).with_axial(u / 100.0);
            let comp = Compartments::new(&CompartmentParams::default(), &f).unwrap();
            let mut g = Generator::new(&comp, false);
            g.fill(&comp, &[u, 0.0, 0.0], FaceVelocity::Average);
            let k = u / 0.1;
            let mut x = vec![7.0, 0.0];
            let rates = [3.0];
            let shares = equal_shares(comp.inlet().len(), rates.len());
            let src = Source {
                inlet: comp.inlet(),
                rates: &rates,
                shares: &shares,
            };
            let st = Stepper::new(Integrator::Uniformization)
                .advance(&g, 1, src, &mut x, h, 0.0)
                .unwrap();
            let e = (-k * h).exp();
            let exact = 7.0 * e + 3.0 / k * (1.0 - e);
            assert!(
                (x[0] - exact).abs() <= 1e-13 * exact.max(1e-300) + 1e-300,
                "kh = {}: {} vs {exact}",
                k * h,
                x[0]
            );
            assert!((x[0] + x[1] - 7.0 - 3.0 * h).abs() < 1e-12 * (7.0 + 3.0 * h));
            // About λ + 8√λ + 10 products.
            let lam = k * h;
            assert!(
                (st.matvecs as f64) < lam + 10.0 * lam.sqrt() + 30.0,
                "{}",
                st.matvecs
            );
        }
    }

    /// The outlet bin `bin` of a tank of rate `k` filled from empty by a feed `b` of
    /// material 0, state `x` (species: the materials, `a₁`, `a₂`; `nr` rows), at `t`, against
    /// the closed forms. With `E = e^{−kt}`:
    ///   discharged `n(t) = b [t − (1 − E)/k]`,
    ///   `Σ age  B₁(t) = (b/k) [t − (2 − E (2 + kt))/k]`,
    ///   `Σ age² B₂(t) = (b/k²) [2t − k² I₂ − 2k I₁ − 2 I₀]`,
    /// `I₀ = (1 − E)/k`, `I₁ = (1 − E(1 + kt))/k²`, `I₂ = (2 − E(k²t² + 2kt + 2))/k³`.
    fn check_tank(x: &[f64], nr: usize, bin: usize, k: f64, b: f64, t: f64) {
        let e = (-k * t).exp();
        let (i0, i1) = ((1.0 - e) / k, (1.0 - e * (1.0 + k * t)) / (k * k));
        let i2 = (2.0 - e * (k * k * t * t + 2.0 * k * t + 2.0)) / k.powi(3);
        let n = b * (t - i0);
        let b1 = b / k * (t - (2.0 - e * (2.0 + k * t)) / k);
        let b2 = b / (k * k) * (2.0 * t - k * k * i2 - 2.0 * k * i1 - 2.0 * i0);
        for (got, want) in [(x[bin], n), (x[2 * nr + bin], b1), (x[3 * nr + bin], b2)] {
            assert!(
                (got - want).abs() <= 1e-12 * want.abs().max(1.0),
                "t = {t}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn one_series_equals_the_steps_taken_one_by_one_on_random_fields() {
        for seed in 1..6u64 {
            let (comp, g) = random_generator(4, seed, 0.5);
            let nr = g.n_rows();
            let rates = [30.0, 10.0, 0.0];
            let shares = equal_shares(comp.inlet().len(), rates.len());
            let src = Source {
                inlet: comp.inlet(),
                rates: &rates,
                shares: &shares,
            };
            let mut x0 = vec![0.0; 3 * nr];
            for (i, v) in x0.iter_mut().enumerate() {
                *v = ((i * 7 + seed as usize) % 11) as f64;
            }
            let (h, m) = (0.1, 7);
            let mut dense = Stepper::new(Integrator::Uniformization);
            let mut out = Vec::new();
            dense
                .advance_dense(&g, 1, src, &x0, h, m, &mut out)
                .unwrap();
            let mut one = Stepper::new(Integrator::Uniformization);
            let mut x = x0.clone();
            let total0: f64 = x0.iter().sum();
            for j in 1..=m {
                one.advance(&g, 1, src, &mut x, h, 0.0).unwrap();
                let y = &out[(j - 1) * 3 * nr..j * 3 * nr];
                let scale = x.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                for (a, b) in x.iter().zip(y) {
                    assert!(*b >= 0.0);
                    assert!(
                        (a - b).abs() <= 1e-12 * scale,
                        "seed {seed}, step {j}: {a} {b}"
                    );
                }
                let fed = (rates[0] + rates[1]) * h * j as f64;
                let total: f64 = y.iter().sum();
                assert!((total - total0 - fed).abs() <= 1e-12 * (total0 + fed));
            }
        }
    }

    #[test]
    fn age_moments_of_a_tank_filled_from_empty_match_the_closed_form() {
        // One tank, rate k, feed b of material 0 from t = 0. With E = e^{−kt}:
        //   discharged n(t) = b [t − (1 − E)/k],
        //   Σ age  B₁(t) = (b/k) [t − (2 − E (2 + kt))/k],
        //   Σ age² B₂(t) = (b/k²) [2t − k² I₂ − 2k I₁ − 2 I₀],
        // I₀ = (1 − E)/k, I₁ = (1 − E(1 + kt))/k², I₂ = (2 − E(k²t² + 2kt + 2))/k³.
        let u = 0.2;
        let f = TestField::line(1, 0.1).with_axial(u / 100.0);
        let comp = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let mut g = Generator::new(&comp, false);
        g.fill(&comp, &[u, 0.0, 0.0], FaceVelocity::Average);
        let k = u / 0.1;
        let b = 5.0;
        let nr = g.n_rows();
        // Species: the two materials, then a₁ and a₂.
        let rates = [b, 0.0, 0.0, 0.0];
        let shares = equal_shares(comp.inlet().len(), rates.len());
        let mut st = Stepper::new(Integrator::Uniformization);
        st.set_ageing(Some(Ageing {
            first: 2,
            rows: g.holding_rows(),
        }));
        let mut x = vec![0.0; 4 * nr];
        let h = 0.25;
        for step in 1..=40 {
            let src = Source {
                inlet: comp.inlet(),
                rates: &rates,
                shares: &shares,
            };
            st.advance(&g, 1, src, &mut x, h, 0.0).unwrap();
            check_tank(&x, nr, comp.len(), k, b, step as f64 * h);
        }
        // The same 40 steps from one series (`advance_dense`), each output against the
        // closed forms, with the products of one step of 40 h (uniformization rate
        // max(k, 1/h)), not 40 steps' worth.
        let src = Source {
            inlet: comp.inlet(),
            rates: &rates,
            shares: &shares,
        };
        let mut dense = Vec::new();
        let m = 40;
        let stats = st
            .advance_dense(&g, 1, src, &vec![0.0; 4 * nr], h, m, &mut dense)
            .unwrap();
        assert_eq!(dense.len(), m * 4 * nr);
        let lam = k.max(1.0 / h) * h * m as f64;
        assert!((stats.matvecs as f64) < lam + 10.0 * lam.sqrt() + 30.0);
        for (j, x) in dense.chunks_exact(4 * nr).enumerate() {
            let t = (j + 1) as f64 * h;
            check_tank(x, nr, comp.len(), k, b, t);
            // Fed = held + discharged.
            assert!((x[..=comp.len()].iter().sum::<f64>() - b * t).abs() <= 1e-12 * b * t);
        }
        // Other integrators refuse the coupling, and the series.
        let mut be = Stepper::new(Integrator::BackwardEuler { max_step_s: None });
        assert!(be
            .advance_dense(&g, 1, src, &vec![0.0; 4 * nr], h, m, &mut dense)
            .is_err());
        be.set_ageing(Some(Ageing {
            first: 2,
            rows: g.holding_rows(),
        }));
        let src = Source {
            inlet: comp.inlet(),
            rates: &rates,
            shares: &shares,
        };
        assert!(be.advance(&g, 1, src, &mut x, h, 0.0).is_err());
    }

    #[test]
    fn uniformization_is_a_positive_conservative_semigroup() {
        // Seeded random fields on several meshes: exp(2hA) = exp(hA)², counts ≥ 0, and
        // 1ᵀN over compartments and outlet bin conserved, to ~eps·sqrt(n)·λ.
        for (n, seed) in [(2usize, 1u64), (3, 2), (5, 3)] {
            let (comp, g) = random_generator(n, seed, 0.5);
            let nr = g.n_rows();
            let mut x0 = vec![0.0; nr];
            for (i, v) in x0.iter_mut().take(comp.len()).enumerate() {
                *v = (i % 5) as f64;
            }
            let rates = [0.0];
            let shares = equal_shares(comp.inlet().len(), rates.len());
            let src = Source {
                inlet: comp.inlet(),
                rates: &rates,
                shares: &shares,
            };
            let h = 0.05;
            let mut one = x0.clone();
            let mut st = Stepper::new(Integrator::Uniformization);
            st.advance(&g, 1, src, &mut one, 2.0 * h, 0.0).unwrap();
            let mut two = x0.clone();
            st.advance(&g, 1, src, &mut two, h, 0.0).unwrap();
            st.advance(&g, 1, src, &mut two, h, 0.0).unwrap();
            let m0: f64 = x0.iter().sum();
            let lam = g.max_exit_rate() * 2.0 * h;
            let tol = 1e-15 * (nr as f64).sqrt() * (1.0 + lam) * m0;
            for (a, b) in one.iter().zip(&two) {
                assert!(*a >= 0.0 && *b >= 0.0);
                assert!((a - b).abs() <= 10.0 * tol, "{a} {b}");
            }
            assert!((one.iter().sum::<f64>() - m0).abs() <= tol);
        }
    }

    #[test]
    fn backward_euler_keeps_positivity_and_mass_on_random_fields() {
        for (n, seed) in [(3usize, 4u64), (5, 5)] {
            let (comp, g) = random_generator(n, seed, 2.0);
            let nr = g.n_rows();
            let mut x = vec![0.0; 2 * nr];
            x[..comp.len()].fill(1.0);
            let rates = [5.0, 0.0];
            let shares = equal_shares(comp.inlet().len(), rates.len());
            let src = Source {
                inlet: comp.inlet(),
                rates: &rates,
                shares: &shares,
            };
            let mut st = Stepper::new(Integrator::BackwardEuler { max_step_s: None });
            for _ in 0..5 {
                st.advance(&g, 1, src, &mut x, 1.0, 0.0).unwrap();
            }
            let m: f64 = x[..nr].iter().sum();
            let expect = comp.len() as f64 + 25.0;
            assert!((m - expect).abs() < 1e-12 * expect, "{m} vs {expect}");
            let min = x.iter().fold(f64::INFINITY, |a, &b| a.min(b));
            assert!(min >= -1e-12, "{min}");
        }
    }
}
