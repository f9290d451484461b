//! The flux closure: compartment rates from predicted counts and flux densities, made
//! consistent with continuity.
//!
//! The field source predicts per cell the count `N_c` and the flux density
//! `J_a,c = N_c ū_a,c` (particles·m/s, from the field source). For a face between compartments
//! `p` and `q` (`q` above `p` along axis `a`, centre distance `Δx_a`) and for the outlet face
//! `x = hi_x` of a last-slice compartment `i`, the first-guess net fluxes (particles/s) are
//!
//! ```text
//! F⁰_pq = ½ (J_a,p + J_a,q) / Δx_a          (signed, + from p to q)
//! G⁰_i  = max(J_x,i, 0) / Δx_x               (out through the outlet face)
//! ```
//!
//! with `J` first bounded to `|J_a,c| ≤ u_cap N_c` (`u_cap` = [`U_CAP_M_S`]) and
//! `N_c ≥ N_floor` ([`N_FLOOR`]). These are not consistent with continuity (a ROM predicts
//! each field separately), so they are projected: the fluxes closest to `F⁰, G⁰` in the
//! weighted norm `Σ (F − F⁰)² / c` that satisfy continuity in every compartment under the
//! nominal feed `s_i` (the rate the fields were measured under, spread by the inlet shares)
//! and the predicted rate of change of the counts `dN_i/dt` (zero once settled; while a bed
//! fills, the outflow is the feed less what it retains):
//!
//! ```text
//! s_i − dN_i/dt + Σ_{faces into i} F − Σ_{faces out of i} F − G_i = 0   for every i
//! c_pq = min(N_p, N_q),   c_i = N_i                               (weights, particles)
//! ```
//!
//! The solution is `F = F⁰ + c (μ_p − μ_q)`, `G = G⁰ + c_i μ_i`, with `L μ = r`, `r` the
//! continuity defect of `F⁰, G⁰` and `L` the weighted graph Laplacian of the compartments
//! grounded through the outlet faces (symmetric positive definite when every connected set
//! of compartments reaches an outlet face; a ridge of 1e-12 of its largest diagonal keeps it
//! definite otherwise). `L μ = r` is solved directly, by a banded Cholesky factorisation with
//! the compartments ordered by x slice (the outlet slice last, so an active-set pass, which
//! changes only outlet weights, factorises again only the trailing block of rows and columns
//! from the first outlet compartment on), where its cost `n b²/2` (bandwidth `b`, the largest index gap of
//! a face) is at most [`DIRECT_MAX_WORK`], refined iteratively up to three times: the
//! 6 × 6 × 6 blender (`b` ≤ 36) costs ~10⁵ multiply-adds where conjugate gradients needed
//! hundreds of iterations, the weights `min(N_p, N_q)` spanning five decades. Larger meshes,
//! and a solve whose computed residual exceeds 1e-8 of `|r|`, use Jacobi-preconditioned
//! conjugate gradients to a (recurred) relative residual of 1e-12. An outlet face whose projected `G` comes out negative (an
//! inflow through the outlet) is closed and the projection repeated; only faces where the
//! predicted flow leaves stay open ("outlet only where the DEM discharges"). The weights
//! `min(N_p, N_q)` put the corrections where particles are, so a nearly empty compartment's
//! fluxes move little.
//!
//! Rates (1/s): `k_pq = max(F_pq, 0) / N_p`, `k_qp = max(−F_pq, 0) / N_q`, `k_out,i = G_i / N_i`;
//! where a compartment's rates out sum above `k_max` ([`FluxClosureParams::max_rate_per_s`]),
//! all of them are scaled down together, so it passes particles on in the projected shares.
//! At the predicted counts (where no rate is bounded) the generator carries exactly the
//! projected fluxes, so
//! `A N + s = 0`: **the steady state of the PBM under the nominal feed is the predicted
//! count field**, and no set of compartments that receives particles can be closed (a closed
//! set receiving flow would violate the continuity that the projection enforces), so no trap
//! is possible. Optional symmetric exchange ([`FluxClosureParams::exchange_m2_s`]) adds
//! equal and opposite fluxes `E = D min(N_p, N_q) / Δx²` on every face, which leave the
//! steady state unchanged and carry axial dispersion.

use field::kernels::{dot, dot_by, with_fma};
use serde::{Deserialize, Serialize};

use crate::error::{PbmError, Result};
use crate::mesh::Compartments;

/// Smallest count used in a rate denominator (particles).
pub const N_FLOOR: f64 = 1e-3;
/// Bound on the speed implied by a flux density, `|J| ≤ u_cap N` (m/s): twice the 1.3 m/s blade
/// tip speed of the full blender at 250 rpm.
pub const U_CAP_M_S: f64 = 2.5;
/// Relative residual of the conjugate-gradient solve.
pub const CG_TOL: f64 = 1e-12;
/// Largest `n b²/2` (multiply-adds) of the banded factorisation; beyond it, conjugate
/// gradients.
pub const DIRECT_MAX_WORK: usize = 2_000_000;
/// Largest relative residual `|r − L μ| / |r|` (computed, not recurred) a direct solve may
/// leave before conjugate gradients take over. Where the weights span many decades the
/// computed residual of the refined solution levels off near 1e-10 (rounding of `L μ`
/// itself), so the bound sits above that.
const DIRECT_TOL: f64 = 1e-8;

/// Settings of the flux closure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluxClosureParams {
    /// Axial exchange coefficient `D` (m²/s) of the symmetric exchange on x faces; 0: none.
    #[serde(default)]
    pub exchange_m2_s: f64,
    /// Largest total outflow rate of a compartment (1/s); `None`: [`MAX_RATE_PER_S`]. A
    /// total above it belongs to a compartment the ROM predicts nearly empty (residence
    /// under 1/k_max s); scaling its rates down together keeps the integrator's work bounded
    /// and moves the steady state only there (to `N = F_out / k_max`, `F_out` its projected
    /// outflow), with conservation and positivity untouched ([`FluxClosure::rates`]).
    #[serde(default)]
    pub max_rate_per_s: Option<f64>,
    /// Outlet saturation `β`: an outlet compartment holding `x > β N` particles, where the
    /// projection predicted `N` and the outflow `G`, discharges `max(β G, min(G x/N, I))`
    /// instead of `G x/N`, `I` what flows into it at the step's start (its rate is rescaled
    /// at every step); [`OUTLET_SATURATION`] by default, `f64::INFINITY` for no bound. At
    /// `x ≤ β N` nothing changes, so the steady state stays the predicted counts; where the
    /// ROM predicts an outlet cell emptying that the PBM still holds (after a fall in rpm),
    /// the excess it holds leaves at most at `β` times the predicted flux instead of at the
    /// rate bound, while what arrives passes on, so no excess can grow there and no trap
    /// is possible (a feed above `β` times the projected outflow still settles,
    /// `pbm/tests/flux_closure.rs`). The bound `D = β G` alone, before 2026-12-18 (2),
    /// trapped at 87 rpm on a ROM of the stored and the DEM-v2 campaigns.
    #[serde(default = "default_saturation")]
    pub outlet_saturation: f64,
    /// Interval (s) between transport evaluations while the fields still change; `None`:
    /// every step. With an interval `H` longer than the step, the PBM evaluates and
    /// projects at step midpoints `H` apart within each piece of the schedule and
    /// interpolates the rates linearly in between; the slow-stay phases are read at every
    /// step. The interpolation error is estimated from the rates' second difference over
    /// three consecutive evaluations, as the flux it mis-rates at the middle one's counts
    /// relative to the flux carried there, `Σ |k_{j+1} − 2 k_j + k_{j−1}| N / (8 Σ k_j N)`
    /// over every face direction and outlet (the bound `h² max|k''|/8` of a linear
    /// interpolant), and the largest is reported as
    /// [`crate::Health::transport_interp_error`].
    #[serde(default)]
    pub transport_every_s: Option<f64>,
    /// With [`Self::transport_every_s`] `= H`: hold each evaluation over its interval
    /// instead of interpolating. The transport, the slow-stay phases, the outlet saturation
    /// and the feed are read once, at the midpoint of each interval of `H` (a whole number
    /// of steps, cut at the schedule's breakpoints), the generator is held over it, and one
    /// uniformization series gives the state at every step of the interval
    /// ([`crate::integrate::Stepper::advance_dense`]): the records stay one a step, the
    /// products are those of one step of `H`. The rates of a held interval are off by at
    /// most half their change to the next interval; that change, as the flux it moves at
    /// the counts of the later evaluation relative to the flux carried there,
    /// `Σ |k_{j+1} − k_j| N / (2 Σ k_{j+1} N)` over every face direction and outlet, is
    /// reported (largest over the run) as [`crate::Health::transport_hold_error`]. Needs the
    /// uniformization integrator and no capacity closure (whose gate follows the state at
    /// every step).
    #[serde(default)]
    pub transport_hold: bool,
}

/// Default of [`FluxClosureParams::outlet_saturation`]: 2. Chosen on the stored DEM when
/// the bound was `D = β G` alone and each rate was clipped on its own
/// (`scripts/compare_campaigns.sh` with `OUTLET_SATURATION` = 1, 1.5, 2 and none; whole-run
/// hold-up RMSE in % of the DEM mean): `full-v2-low` in-sample 17.9 % without a bound,
/// 2.8 % at 1.5, 3.6 % at 2. Since the rate bound keeps the projected shares and the
/// discharge passes on what flows in (2026-12-18), every window of the nine stored
/// campaigns and of `full-v2-low` is the same to the printed digits at 2 and without a
/// bound, and within one particle at 1: the excess it was chosen for no longer arises
/// there, and the bound stays as a guard that cannot trap.
pub const OUTLET_SATURATION: f64 = 2.0;

fn default_saturation() -> f64 {
    OUTLET_SATURATION
}

impl Default for FluxClosureParams {
    fn default() -> Self {
        FluxClosureParams {
            exchange_m2_s: 0.0,
            max_rate_per_s: None,
            outlet_saturation: OUTLET_SATURATION,
            transport_every_s: None,
            transport_hold: false,
        }
    }
}

/// Default bound on a rate coefficient (1/s): a residence of 10 ms, a tenth of a coupling
/// step of 0.1 s.
pub const MAX_RATE_PER_S: f64 = 100.0;

/// What the last projection did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ProjectionStats {
    /// Largest continuity defect of the first-guess fluxes, relative to the nominal feed
    /// (or to the largest flux without feed).
    pub defect_before: f64,
    /// Largest defect after the projection, same scale.
    pub defect_after: f64,
    /// Conjugate-gradient iterations (all passes).
    pub cg_iterations: u64,
    /// Outlet faces closed because their projected flux came out as an inflow.
    pub outlets_closed: u64,
    /// Every open outlet face came out as an inflow: the source less the predicted rate of
    /// change of the counts leaves nothing to discharge (the predicted bed rises faster than
    /// the feed fills it). The outflows are then all zero and the continuity defect
    /// remains, instead of round-off.
    pub no_outflow: bool,
    /// Compartments whose total outflow rate the last [`FluxClosure::rates`] bounded.
    pub rate_limited: u32,
    /// Outflow those compartments would carry above the bound at the predicted counts
    /// (particles/s); at the steady state they hold `N K / k_max` instead.
    pub rate_limited_flux: f64,
}

/// Projection of predicted fluxes onto continuity (see the module docs).
#[derive(Debug, Clone)]
pub struct FluxClosure {
    n_comp: usize,
    faces: Vec<(u32, u32, u8, f64)>,
    outlet: Vec<u32>,
    dx_out: f64,
    /// Counts used in the rates (floored), per compartment.
    pub n: Vec<f64>,
    /// Projected net face fluxes (particles/s), in the order of [`Compartments::faces`].
    pub face_flux: Vec<f64>,
    /// Projected outlet fluxes (particles/s), in the order of [`Compartments::outlet`].
    pub outlet_flux: Vec<f64>,
    open: Vec<bool>,
    cf: Vec<f64>,
    cg_: Vec<f64>,
    r: Vec<f64>,
    mu: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    ap: Vec<f64>,
    diag: Vec<f64>,
    /// Bandwidth of `L` in the compartments' order, when the direct solve applies.
    band_width: Option<usize>,
    /// Per row of the slice order, the first column of its envelope: the Cholesky factor of
    /// the band matrix has no entry left of it (no fill-in outside the envelope), so the
    /// factorisation and the substitutions skip the band's leading zeros.
    env: Vec<usize>,
    /// Banded Cholesky factor, `n × (b + 1)`: row `i` holds columns `i − b ..= i`.
    band: Vec<f64>,
    /// `1 / L_ii` of the factor.
    inv_diag: Vec<f64>,
    /// Row of every compartment in the factorisation: ordered by x slice, then y, then z,
    /// so the outlet compartments (last slice) come last.
    pos: Vec<usize>,
    /// First row of an outlet compartment in that order.
    first_outlet_row: usize,
    /// Whether `band` holds the factor of this projection's last pass.
    factored: bool,
    /// The ridge of this projection (1e-12 of its first pass's largest diagonal).
    ridge: f64,
    /// Scratch in the factorisation's order.
    y: Vec<f64>,
    /// Total outflow rate per compartment, then its scale factor (scratch of
    /// [`FluxClosure::rates`]).
    k_total: Vec<f64>,
    /// Statistics of the last projection.
    pub stats: ProjectionStats,
}

impl FluxClosure {
    /// The closure for `comp`.
    pub fn new(comp: &Compartments) -> Self {
        let n = comp.len();
        let faces: Vec<(u32, u32, u8, f64)> = comp
            .faces()
            .iter()
            .map(|f| (f.p, f.q, f.axis, f.dist_m))
            .collect();
        let outlet = comp.outlet().to_vec();
        let nf = faces.len();
        let no = outlet.len();
        // Slice order: x slowest, so the outlet slice is last; the bandwidth is about one
        // slice, as in the mesh's own order.
        let mesh = comp.mesh();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| {
            let (ix, iy, iz) = mesh.coords(comp.cell(i));
            (ix, iy, iz)
        });
        let mut pos = vec![0usize; n];
        for (row, &i) in order.iter().enumerate() {
            pos[i] = row;
        }
        // The envelope: row r's first column coupled to it by a face (r itself if none);
        // the bandwidth is the widest row of it.
        let mut env: Vec<usize> = (0..n).collect();
        for f in &faces {
            let (rp, rq) = (pos[f.0 as usize], pos[f.1 as usize]);
            let (hi, lo) = if rp > rq { (rp, rq) } else { (rq, rp) };
            env[hi] = env[hi].min(lo);
        }
        let b = env
            .iter()
            .enumerate()
            .map(|(r, &e)| r - e)
            .max()
            .unwrap_or(0);
        let first_outlet_row = outlet.iter().map(|&i| pos[i as usize]).min().unwrap_or(n);
        let band_width = (n.saturating_mul(b * b) / 2 <= DIRECT_MAX_WORK).then_some(b);
        Self {
            band_width,
            env,
            band: vec![0.0; band_width.map_or(0, |b| n * (b + 1))],
            inv_diag: vec![0.0; n],
            pos,
            first_outlet_row,
            factored: false,
            ridge: 0.0,
            y: vec![0.0; n],
            n_comp: n,
            faces,
            dx_out: comp.mesh().spacing()[0],
            n: vec![0.0; n],
            face_flux: vec![0.0; nf],
            outlet_flux: vec![0.0; no],
            open: vec![true; no],
            cf: vec![0.0; nf],
            cg_: vec![0.0; no],
            r: vec![0.0; n],
            mu: vec![0.0; n],
            z: vec![0.0; n],
            p: vec![0.0; n],
            ap: vec![0.0; n],
            diag: vec![0.0; n],
            outlet,
            k_total: vec![0.0; n],
            stats: ProjectionStats::default(),
        }
    }

    /// Project: `n_pred` counts (per compartment), `j_pred` flux densities (`3 · n`,
    /// component-major, particles·m/s), `source` the nominal feed per compartment less the
    /// predicted rate of change of its count, `s_i − dN_i/dt` (particles/s; the
    /// continuity the fluxes must satisfy while the bed fills or drains). The result is in [`Self::face_flux`], [`Self::outlet_flux`], [`Self::n`].
    ///
    /// Errors: buffers of the wrong length, non-finite values.
    pub fn project(&mut self, n_pred: &[f64], j_pred: &[f64], source: &[f64]) -> Result<()> {
        let n = self.n_comp;
        if n_pred.len() != n || j_pred.len() != 3 * n || source.len() != n {
            return Err(PbmError::DimensionMismatch {
                what: "flux closure inputs",
                expected: 5 * n,
                found: n_pred.len() + j_pred.len() + source.len(),
            });
        }
        if let Some(v) = n_pred
            .iter()
            .chain(j_pred)
            .chain(source)
            .find(|v| !v.is_finite())
        {
            return Err(PbmError::InvalidRate {
                what: "predicted transport field",
                value: *v,
                msg: "must be finite",
            });
        }
        for (d, &v) in self.n.iter_mut().zip(n_pred) {
            *d = v.max(N_FLOOR);
        }
        let jc = |a: usize, i: usize, nn: &[f64]| {
            let cap = U_CAP_M_S * nn[i];
            j_pred[a * n + i].clamp(-cap, cap)
        };
        for (k, &(p, q, a, dist)) in self.faces.iter().enumerate() {
            let (p, q, a) = (p as usize, q as usize, a as usize);
            self.face_flux[k] = 0.5 * (jc(a, p, &self.n) + jc(a, q, &self.n)) / dist;
            self.cf[k] = self.n[p].min(self.n[q]);
        }
        for (k, &i) in self.outlet.iter().enumerate() {
            let i = i as usize;
            self.outlet_flux[k] = jc(0, i, &self.n).max(0.0) / self.dx_out;
            self.cg_[k] = self.n[i];
            self.open[k] = true;
        }
        let feed: f64 = source.iter().filter(|v| **v > 0.0).sum();
        let scale = if feed > 0.0 {
            feed
        } else {
            self.face_flux
                .iter()
                .chain(&self.outlet_flux)
                .fold(0.0f64, |m, v| m.max(v.abs()))
                .max(f64::MIN_POSITIVE)
        };
        self.defect(source);
        let before = self.r.iter().fold(0.0f64, |m, v| m.max(v.abs())) / scale;
        let mut iters = 0u64;
        let mut closed = 0u64;
        let mut no_outflow = false;
        // Active set on the outlet faces: at most one pass per outlet face.
        for pass in 0..=self.outlet.len() {
            self.defect(source);
            iters += self.solve(pass > 0)?;
            for (k, &(p, q, _, _)) in self.faces.iter().enumerate() {
                self.face_flux[k] += self.cf[k] * (self.mu[p as usize] - self.mu[q as usize]);
            }
            let mut any_negative = false;
            for (k, &i) in self.outlet.iter().enumerate() {
                if self.open[k] {
                    self.outlet_flux[k] += self.cg_[k] * self.mu[i as usize];
                    if self.outlet_flux[k] < 0.0 {
                        any_negative = true;
                    }
                }
            }
            if !any_negative {
                break;
            }
            // Close the inflowing outlet faces, keep the rest; unless that closes them all.
            let open_after = self
                .outlet_flux
                .iter()
                .zip(&self.open)
                .filter(|(g, o)| **o && **g >= 0.0)
                .count();
            if open_after == 0 {
                no_outflow = true;
                break;
            }
            for k in 0..self.outlet.len() {
                if self.open[k] && self.outlet_flux[k] < 0.0 {
                    self.open[k] = false;
                    self.outlet_flux[k] = 0.0;
                    self.cg_[k] = 0.0;
                    closed += 1;
                }
            }
        }
        for g in &mut self.outlet_flux {
            *g = g.max(0.0);
        }
        self.defect(source);
        let after = self.r.iter().fold(0.0f64, |m, v| m.max(v.abs())) / scale;
        self.stats = ProjectionStats {
            defect_before: before,
            defect_after: after,
            cg_iterations: iters,
            outlets_closed: closed,
            no_outflow,
            ..ProjectionStats::default()
        };
        Ok(())
    }

    /// `r = s + inflow − outflow` of the current fluxes.
    fn defect(&mut self, source: &[f64]) {
        self.r.copy_from_slice(source);
        for (k, &(p, q, _, _)) in self.faces.iter().enumerate() {
            let f = self.face_flux[k];
            self.r[p as usize] -= f;
            self.r[q as usize] += f;
        }
        for (k, &i) in self.outlet.iter().enumerate() {
            self.r[i as usize] -= self.outlet_flux[k];
        }
    }

    fn apply_l(&self, x: &[f64], y: &mut [f64], ridge: f64) {
        for (yi, xi) in y.iter_mut().zip(x) {
            *yi = ridge * xi;
        }
        for (k, &(p, q, _, _)) in self.faces.iter().enumerate() {
            let (p, q) = (p as usize, q as usize);
            let d = self.cf[k] * (x[p] - x[q]);
            y[p] += d;
            y[q] -= d;
        }
        for (k, &i) in self.outlet.iter().enumerate() {
            y[i as usize] += self.cg_[k] * x[i as usize];
        }
    }

    /// Solve `L μ = r`: directly where that applies and succeeds, otherwise by
    /// conjugate gradients; returns the conjugate-gradient iterations (0 when direct).
    /// `outlet_pass`: see [`Self::solve_direct`].
    fn solve(&mut self, outlet_pass: bool) -> Result<u64> {
        if self.solve_direct(outlet_pass) {
            return Ok(0);
        }
        self.solve_cg()
    }

    /// Banded Cholesky solve of `L μ = r` (`r` left unchanged), in the slice order; `false`
    /// where it does not apply, a pivot is not positive, or the residual exceeds
    /// [`DIRECT_TOL`]. With `outlet_pass`, only the outlet faces' weights changed since the
    /// last factorisation (an active-set pass of the same projection): the factor's columns
    /// before the first outlet compartment stay (they depend only on the rows before it)
    /// and only the trailing block is assembled and factorised again, the same numbers bit
    /// for bit as a factorisation of the whole rows.
    /// The dot products of the factorisation and the substitutions are fused where the
    /// processor has FMA ([`with_fma`]).
    fn solve_direct(&mut self, outlet_pass: bool) -> bool {
        with_fma(
            #[inline(always)]
            |fused| {
                if fused {
                    self.solve_direct_in::<true>(outlet_pass)
                } else {
                    self.solve_direct_in::<false>(outlet_pass)
                }
            },
        )
    }

    #[inline(always)]
    fn solve_direct_in<const FUSED: bool>(&mut self, outlet_pass: bool) -> bool {
        let Some(b) = self.band_width else {
            return false;
        };
        let n = self.n_comp;
        let w = b + 1;
        let at = |i: usize, j: usize| i * w + (j + b - i);
        let from = if outlet_pass && self.factored {
            self.first_outlet_row
        } else {
            0
        };
        self.factored = false;
        let pos = &self.pos;
        let band = &mut self.band;
        // Rows `from..n`, columns `from..`: an outlet pass changes only the diagonal of the
        // outlet rows, so the factor's columns before `from` stay as they are (the same
        // numbers the factorisation would compute again, bit for bit) and only the
        // trailing block is assembled and factorised again.
        for i in from..n {
            band[i * w + (from + b).saturating_sub(i).min(w)..(i + 1) * w].fill(0.0);
        }
        for (k, &(p, q, _, _)) in self.faces.iter().enumerate() {
            let (rp, rq) = (pos[p as usize], pos[q as usize]);
            let c = self.cf[k];
            let (hi, lo) = if rp > rq { (rp, rq) } else { (rq, rp) };
            if hi >= from {
                if lo >= from {
                    band[at(hi, lo)] -= c;
                }
                band[at(hi, hi)] += c;
            }
            if lo >= from {
                band[at(lo, lo)] += c;
            }
        }
        for (k, &i) in self.outlet.iter().enumerate() {
            let r = pos[i as usize];
            if r >= from {
                band[at(r, r)] += self.cg_[k];
            }
        }
        if from == 0 {
            // The ridge is fixed for the projection by its first pass.
            let dmax = (0..n).fold(0.0f64, |m, i| m.max(band[at(i, i)]));
            self.ridge = 1e-12 * dmax.max(f64::MIN_POSITIVE);
        }
        let ridge = self.ridge;
        for i in from..n {
            band[at(i, i)] += ridge;
        }
        if !band_factor::<FUSED>(band, &mut self.inv_diag, &self.env, b, from) {
            return false;
        }
        self.factored = true;
        // μ = A⁻¹ r by forward and backward substitution (in the slice order), then up to
        // three steps of iterative refinement (μ += A⁻¹ (r − A μ)) while the residual
        // exceeds DIRECT_TOL.
        let r0 = norm(&self.r);
        let mut y = std::mem::take(&mut self.y);
        for (i, &p) in self.pos.iter().enumerate() {
            y[p] = self.r[i];
        }
        band_solve::<FUSED>(&self.band, &self.inv_diag, &self.env, b, &mut y);
        for (m, &p) in self.mu.iter_mut().zip(&self.pos) {
            *m = y[p];
        }
        let mut ap = std::mem::take(&mut self.ap);
        let mut ok = false;
        for _ in 0..4 {
            self.apply_l(&self.mu, &mut ap, ridge);
            let mut res = 0.0;
            for ((&p, a), r) in self.pos.iter().zip(&ap).zip(&self.r) {
                y[p] = r - a;
                res += (r - a) * (r - a);
            }
            let res = res.sqrt();
            if !res.is_finite() {
                break;
            }
            if res <= DIRECT_TOL * r0 {
                ok = true;
                break;
            }
            band_solve::<FUSED>(&self.band, &self.inv_diag, &self.env, b, &mut y);
            for (m, &p) in self.mu.iter_mut().zip(&self.pos) {
                *m += y[p];
            }
        }
        self.ap = ap;
        self.y = y;
        ok
    }

    /// Solve `L μ = r` by Jacobi-preconditioned CG; returns the iterations.
    fn solve_cg(&mut self) -> Result<u64> {
        let n = self.n_comp;
        self.diag.fill(0.0);
        for (k, &(p, q, _, _)) in self.faces.iter().enumerate() {
            self.diag[p as usize] += self.cf[k];
            self.diag[q as usize] += self.cf[k];
        }
        for (k, &i) in self.outlet.iter().enumerate() {
            self.diag[i as usize] += self.cg_[k];
        }
        let dmax = self.diag.iter().fold(0.0f64, |m, v| m.max(*v));
        let ridge = 1e-12 * dmax.max(f64::MIN_POSITIVE);
        for d in &mut self.diag {
            *d += ridge;
        }
        self.mu.fill(0.0);
        let r0 = norm(&self.r);
        if r0 == 0.0 {
            return Ok(0);
        }
        let mut r = std::mem::take(&mut self.r);
        let mut z = std::mem::take(&mut self.z);
        let mut p = std::mem::take(&mut self.p);
        let mut ap = std::mem::take(&mut self.ap);
        for i in 0..n {
            z[i] = r[i] / self.diag[i];
        }
        p.copy_from_slice(&z);
        let mut rz = dot(&r, &z);
        let mut it = 0u64;
        let max_it = (20 * n).max(100) as u64;
        let mut ok = false;
        while it < max_it {
            self.apply_l(&p, &mut ap, ridge);
            let pap = dot(&p, &ap);
            if pap.is_nan() || pap <= 0.0 {
                break;
            }
            let alpha = rz / pap;
            for i in 0..n {
                self.mu[i] += alpha * p[i];
                r[i] -= alpha * ap[i];
            }
            it += 1;
            if norm(&r) <= CG_TOL * r0 {
                ok = true;
                break;
            }
            for i in 0..n {
                z[i] = r[i] / self.diag[i];
            }
            let rz_new = dot(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                p[i] = z[i] + beta * p[i];
            }
        }
        self.r = r;
        self.z = z;
        self.p = p;
        self.ap = ap;
        if !ok && norm(&self.r) > 1e-8 * r0 {
            return Err(PbmError::InvalidParameter {
                name: "flux closure",
                msg: format!(
                    "the continuity projection did not converge in {it} iterations \
                     (residual {:.3e} of {r0:.3e})",
                    norm(&self.r)
                ),
            });
        }
        Ok(it)
    }

    /// Rates of the projected fluxes: per face `(k_pq, k_qp)` (1/s) and per outlet face
    /// `k_out` (1/s), adding the symmetric axial exchange of `params`.
    ///
    /// The bound `k_max` applies to a compartment's total outflow rate
    /// `K_p = Σ_q F⁺_pq / N_p + G_p / N_p`: where `K_p > k_max` every rate out of `p` is
    /// scaled by `k_max / K_p`. The shares in which `p` passes particles on are those of the
    /// projected fluxes, so the steady state under the nominal feed is still the projected
    /// flow, with `p` holding `N_p K_p / k_max` instead of `N_p` and every other compartment
    /// its predicted count. (Bounding each rate on its own would send the clipped part of
    /// `p`'s outflow down its other faces and move the steady state everywhere downstream.)
    pub fn rates(
        &mut self,
        params: &FluxClosureParams,
        face_k: &mut [(f64, f64)],
        out_k: &mut [f64],
    ) {
        let d = params.exchange_m2_s.max(0.0);
        let kmax = params.max_rate_per_s.unwrap_or(MAX_RATE_PER_S);
        let total = &mut self.k_total;
        total.clear();
        total.resize(self.n_comp, 0.0);
        for (k, &(p, q, a, dist)) in self.faces.iter().enumerate() {
            let (p, q) = (p as usize, q as usize);
            let f = self.face_flux[k];
            let mut fpq = f.max(0.0);
            let mut fqp = (-f).max(0.0);
            if d > 0.0 && a == 0 {
                let e = d * self.n[p].min(self.n[q]) / (dist * dist);
                fpq += e;
                fqp += e;
            }
            let (kpq, kqp) = (fpq / self.n[p], fqp / self.n[q]);
            total[p] += kpq;
            total[q] += kqp;
            face_k[k] = (kpq, kqp);
        }
        for (k, &i) in self.outlet.iter().enumerate() {
            let i = i as usize;
            out_k[k] = self.outlet_flux[k] / self.n[i];
            total[i] += out_k[k];
        }
        // Scale factor per compartment: 1 where the total is within the bound.
        let mut limited = 0u32;
        let mut excess = 0.0;
        for (s, &n) in total.iter_mut().zip(&self.n) {
            if *s > kmax {
                limited += 1;
                excess += (*s - kmax) * n;
                *s = kmax / *s;
            } else {
                *s = 1.0;
            }
        }
        for (k, &(p, q, _, _)) in self.faces.iter().enumerate() {
            let (sp, sq) = (total[p as usize], total[q as usize]);
            face_k[k].0 *= sp;
            face_k[k].1 *= sq;
        }
        for (k, &i) in self.outlet.iter().enumerate() {
            out_k[k] *= total[i as usize];
        }
        self.stats.rate_limited = limited;
        self.stats.rate_limited_flux = excess;
    }
}

/// Feed shares weighted by the predicted counts: species `s` enters inlet compartment
/// `inlet[k]` with share `base[s·m + k] · N_k / Σ_j base[s·m + j] N_j` (`m` inlet
/// compartments), so the feed lands where the bed is, not in the nearly empty cells above
/// it; a species whose weighted shares are all zero keeps its base shares. `out` has the
/// length of `base`.
pub fn count_weighted_shares(base: &[f64], inlet: &[u32], n: &[f64], out: &mut [f64]) {
    let m = inlet.len();
    if m == 0 {
        return;
    }
    for (b, o) in base.chunks_exact(m).zip(out.chunks_exact_mut(m)) {
        let mut total = 0.0;
        for ((ok, bk), &i) in o.iter_mut().zip(b).zip(inlet) {
            *ok = bk * n[i as usize].max(0.0);
            total += *ok;
        }
        if total > 0.0 {
            o.iter_mut().for_each(|v| *v /= total);
        } else {
            o.copy_from_slice(b);
        }
    }
}

/// `L Lᵀ = A` in place, rows and columns `from..n` of the band (row-oriented, half-width
/// `b`, row `i`'s first entry in column `env[i]`; the columns before `from` already hold the
/// factor), the inverses of the diagonal into `inv_diag`; `false` at a pivot that is not
/// positive and finite. The dot products are fused when `FUSED`.
#[inline(always)]
fn band_factor<const FUSED: bool>(
    band: &mut [f64],
    inv_diag: &mut [f64],
    env: &[usize],
    b: usize,
    from: usize,
) -> bool {
    let w = b + 1;
    let at = |i: usize, j: usize| i * w + (j + b - i);
    for i in from..inv_diag.len() {
        let j0 = env[i];
        for j in j0.max(from)..=i {
            let k0 = j0.max(env[j]);
            // Σ_k L_ik L_jk over k0..j: both rows are contiguous in the band.
            let s = band[at(i, j)]
                - dot_by::<FUSED>(&band[at(i, k0)..at(i, j)], &band[at(j, k0)..at(j, j)]);
            if j == i {
                if !(s > 0.0 && s.is_finite()) {
                    return false;
                }
                band[at(i, i)] = s.sqrt();
                inv_diag[i] = 1.0 / band[at(i, i)];
            } else {
                band[at(i, j)] = s * inv_diag[j];
            }
        }
    }
    true
}

/// Solve `L Lᵀ x = y` in place for the banded factor `band` (half-width `b`, the inverses
/// of its diagonal in `inv_diag`, row `i`'s first entry in column `env[i]`; see
/// [`FluxClosure::solve_direct`]), fused as [`band_factor`] is.
#[inline(always)]
fn band_solve<const FUSED: bool>(
    band: &[f64],
    inv_diag: &[f64],
    env: &[usize],
    b: usize,
    x: &mut [f64],
) {
    let n = x.len();
    let w = b + 1;
    let at = |i: usize, j: usize| i * w + (j + b - i);
    for i in 0..n {
        let j0 = env[i];
        let s = x[i] - dot_by::<FUSED>(&band[at(i, j0)..at(i, i)], &x[j0..i]);
        x[i] = s * inv_diag[i];
    }
    for i in (0..n).rev() {
        x[i] *= inv_diag[i];
        let v = x[i];
        for j in env[i]..i {
            x[j] -= band[at(i, j)] * v;
        }
    }
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::CompartmentParams;
    use crate::test_field::TestField;

    /// An active-set projection that closes outlet faces refactorises only the trailing
    /// block of the band in each later pass. Its direct solves must all succeed (no
    /// conjugate-gradient fallback) and give the fluxes that conjugate gradients alone give,
    /// to their tolerance, with continuity met in every compartment.
    #[test]
    fn the_outlet_passes_refactorise_only_the_trailing_block_and_solve_exactly() {
        let f = TestField::cube(5, 0.1);
        let comp = Compartments::new(&CompartmentParams::default(), &f).unwrap();
        let n = comp.len();
        let mut rnd = crate::test_field::uniform(7);
        let counts: Vec<f64> = (0..n).map(|_| 5.0 + 50.0 * rnd()).collect();
        let mut j = vec![0.0; 3 * n];
        for (i, c) in counts.iter().enumerate() {
            j[i] = c * (0.05 + 0.1 * rnd());
            j[n + i] = c * 0.05 * (rnd() - 0.5);
            j[2 * n + i] = c * 0.05 * (rnd() - 0.5);
        }
        // Half the outlet compartments point back in: their faces close pass by pass.
        for (k, &i) in comp.outlet().iter().enumerate() {
            if k % 2 == 1 {
                j[i as usize] = -j[i as usize];
            }
        }
        let mut source = vec![0.0; n];
        for &i in comp.inlet() {
            source[i as usize] = 100.0 / comp.inlet().len() as f64;
        }
        let mut direct = FluxClosure::new(&comp);
        assert!(direct.band_width.is_some());
        direct.project(&counts, &j, &source).unwrap();
        let st = direct.stats;
        assert!(st.outlets_closed > 0, "{st:?}");
        assert_eq!(st.cg_iterations, 0, "a direct solve fell back: {st:?}");
        assert!(st.defect_after < 1e-10, "{st:?}");
        let mut cg = FluxClosure::new(&comp);
        cg.band_width = None;
        cg.project(&counts, &j, &source).unwrap();
        assert!(cg.stats.cg_iterations > 0);
        assert_eq!(cg.stats.outlets_closed, st.outlets_closed);
        let scale = direct.face_flux.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (a, b) in direct
            .face_flux
            .iter()
            .chain(&direct.outlet_flux)
            .zip(cg.face_flux.iter().chain(&cg.outlet_flux))
        {
            assert!((a - b).abs() <= 1e-8 * scale, "{a} against {b}");
        }
    }
}
