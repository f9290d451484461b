//! The coupled simulation: follow the rpm schedule, evaluate the field once per step, assemble
//! the generator, integrate, record.
//!
//! The time axis `[0, t_end]` is cut at every breakpoint (rpm schedule points, feed
//! discontinuities, the tracer pulse); each piece is split into equal steps of at most
//! `dt_s`. A step `[t₀, t₀ + h]` evaluates the field once, for the schedule's query at the
//! midpoint `t₀ + h/2` ([`crate::schedule::RpmSchedule::query_at`]), holds the feed at its
//! midpoint value, and integrates `dN/dt = A N + b` with `A`, `b` constant. At constant rpm
//! past the field's settling horizon the last field is reused instead of re-evaluated (the
//! field is held there anyway), and with it the assembled generator and its caches.
//!
//! The feed enters the inlet compartments with the shares of [`PbmParams::feed_inlets`]
//! ([`crate::mesh`]); a tracer pulse always spans the whole inlet slice. With
//! [`PbmParams::capacity`] the capacity closure ([`crate::capacity`]) gates every rate into
//! a compartment by `g_q = max(0, 1 − N_q/N_max,q)` from the state at the start of each
//! step; the generator is re-gated (one pass over its entries, from the stored base rates)
//! and its caches renewed whenever a factor changes, also on steps that reuse the field.
//!
//! State: particle counts of material 1, material 2 and, only when an RTD is asked for, a
//! passive tracer, in every compartment, plus the outlet bin and (tracer runs) the two
//! exit-time moment rows of [`crate::flux`].

use std::time::Instant;

use field::{Query, VelocityField};
use serde::{Deserialize, Serialize};

use crate::capacity::{self, Capacity};
use crate::error::{PbmError, Result};
use crate::flux::{FaceVelocity, Generator};
use crate::flux_closure::{count_weighted_shares, FluxClosure, FluxClosureParams};
use crate::integrate::{Integrator, Source, StepStats, Stepper};
use crate::mesh::{CellSet, CompartmentParams, Compartments, FeedInlets};
use crate::report::{self, Health, Run};
use crate::rtd::Rtd;
use crate::schedule::{Feed, RpmSchedule};

/// A tracer pulse for the RTD: `particles` of a passive species put into the inlet
/// compartments (equal shares) at `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TracerPulse {
    /// Injection time (s), in `[0, t_end)`.
    pub t_s: f64,
    /// Tracer amount (particles); the RTD is normalised by it.
    pub particles: f64,
}

/// What a run computes besides hold-up, outlet flow and outlet composition.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportRequest {
    /// Eq. 8 RSD over the outlet-slice compartments at every record.
    pub outlet_rsd: bool,
    /// Eq. 8 threshold: compartments with more than this many particles enter the RSD
    /// (default 30, the DEM datasets' default).
    pub rsd_min_particles: f64,
    /// RSD of the outlet stream's material-1 fraction over a trailing window (s).
    pub rsd_window_s: Option<f64>,
    /// Carry a tracer and compute the RTD.
    pub tracer: Option<TracerPulse>,
}

impl Default for ReportRequest {
    fn default() -> Self {
        Self {
            outlet_rsd: false,
            rsd_min_particles: 30.0,
            rsd_window_s: None,
            tracer: None,
        }
    }
}

/// Step of the forward difference that gives the flux closure the predicted `dN/dt` (s).
pub const TRANSIENT_DT_S: f64 = 0.5;

/// Model and numerics settings.
#[derive(Debug, Clone, PartialEq)]
pub struct PbmParams {
    /// How the compartments are cut.
    pub compartments: CompartmentParams,
    /// Face-velocity rule of the fluxes.
    pub face_velocity: FaceVelocity,
    /// Time integrator.
    pub integrator: Integrator,
    /// Largest coupling step (s): the field is evaluated once per step (default 0.1 s).
    pub dt_s: f64,
    /// Run blade speeds outside the field's fitted range instead of refusing them.
    pub allow_extrapolation: bool,
    /// Reports to compute.
    pub reports: ReportRequest,
    /// Where the two materials enter (default [`FeedInlets::Mixed`]: both over the whole
    /// inlet slice).
    pub feed_inlets: FeedInlets,
    /// Capacity closure (default `None`: compartments hold any number of particles).
    pub capacity: Option<Capacity>,
    /// How rates are built from the field (default [`Closure::Velocity`]).
    pub closure: Closure,
    /// Settings of the flux closure.
    pub flux: FluxClosureParams,
}

impl PbmParams {
    /// The compartment settings a run uses: [`Self::compartments`], with every cell that
    /// carries transport fields under the flux closure.
    pub fn compartment_params(&self) -> CompartmentParams {
        let mut c = self.compartments.clone();
        if self.closure == Closure::Flux {
            c.cells = CellSet::Transport;
        }
        c
    }
}

/// How the compartment rates are built from the field source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Closure {
    /// `k = max(v, 0)/Δx` from the cell-mean velocities ([`crate::flux`]) over the active
    /// cells: kept for comparison; not a conservative flux.
    #[default]
    Velocity,
    /// Net fluxes from the predicted counts and flux densities, projected onto continuity,
    /// rates `F⁺/N` over every cell holding particles ([`crate::flux_closure`]).
    Flux,
}

impl Default for PbmParams {
    fn default() -> Self {
        Self {
            compartments: CompartmentParams::default(),
            face_velocity: FaceVelocity::Average,
            integrator: Integrator::Uniformization,
            dt_s: 0.1,
            allow_extrapolation: false,
            reports: ReportRequest::default(),
            feed_inlets: FeedInlets::Mixed,
            capacity: None,
            closure: Closure::Velocity,
            flux: FluxClosureParams::default(),
        }
    }
}

/// Operating inputs of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// Blade-speed schedule.
    pub schedule: RpmSchedule,
    /// Feed.
    pub feed: Feed,
    /// End time (s).
    pub t_end_s: f64,
    /// Initial particles of material 1 and 2 in every compartment (default empty).
    pub initial_per_compartment: [f64; 2],
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

fn positive(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(PbmError::InvalidParameter {
            name,
            msg: format!("{v}: must be finite and > 0"),
        })
    }
}

/// Run `scenario` on `field` with `params`.
///
/// ```
/// use pbm::prelude::*;
/// let mut field = TestField::line(4, 0.4).with_axial(1e-3); // 100 rpm: 0.1 m/s, 1 s per tank
/// let scenario = Scenario {
///     schedule: RpmSchedule::constant(100.0)?,
///     feed: Feed::constant(100.0, 0.5),
///     t_end_s: 20.0,
///     initial_per_compartment: [0.0; 2],
/// };
/// let run = simulate(&mut field, &PbmParams::default(), &scenario)?;
/// assert!(run.health.mass_balance_rel_error < 1e-12);
/// assert!(run.health.min_count >= 0.0);
/// # Ok::<(), pbm::PbmError>(())
/// ```
pub fn simulate(
    field: &mut dyn VelocityField,
    params: &PbmParams,
    scenario: &Scenario,
) -> Result<Run> {
    let start = Instant::now();
    positive("dt_s", params.dt_s)?;
    positive("t_end_s", scenario.t_end_s)?;
    params.integrator.validate()?;
    if let Some(c) = &params.capacity {
        c.validate()?;
    }
    scenario.feed.validate()?;
    for v in scenario.initial_per_compartment {
        if !(v.is_finite() && v >= 0.0) {
            return Err(PbmError::InvalidRate {
                what: "initial particles per compartment",
                value: v,
                msg: "must be finite and >= 0",
            });
        }
    }
    let rq = &params.reports;
    if !(rq.rsd_min_particles.is_finite() && rq.rsd_min_particles >= 0.0) {
        return Err(PbmError::InvalidParameter {
            name: "rsd_min_particles",
            msg: format!("{}: must be finite and >= 0", rq.rsd_min_particles),
        });
    }
    if let Some(w) = rq.rsd_window_s {
        positive("rsd_window_s", w)?;
    }
    let t_end = scenario.t_end_s;
    if let Some(p) = rq.tracer {
        if !(p.particles.is_finite() && p.particles > 0.0) {
            return Err(PbmError::InvalidRate {
                what: "tracer particles",
                value: p.particles,
                msg: "must be finite and > 0",
            });
        }
        if !(p.t_s.is_finite() && p.t_s >= 0.0 && p.t_s < t_end) {
            return Err(PbmError::InvalidParameter {
                name: "tracer t_s",
                msg: format!("{}: must lie in [0, t_end = {t_end})", p.t_s),
            });
        }
    }
    if !params.allow_extrapolation {
        scenario.schedule.check_range(field.rpm_range(), t_end)?;
    }
    let horizon = field.settling_horizon_s();

    let flux_mode = params.closure == Closure::Flux;
    if flux_mode && !field.has_transport() {
        return Err(PbmError::InvalidParameter {
            name: "closure",
            msg: "the flux closure needs a field source with transport fields \
                  (a ROM fitted with them)"
                .into(),
        });
    }
    if !(params.flux.exchange_m2_s.is_finite() && params.flux.exchange_m2_s >= 0.0) {
        return Err(PbmError::InvalidParameter {
            name: "flux.exchange_m2_s",
            msg: format!("{}: must be finite and >= 0", params.flux.exchange_m2_s),
        });
    }
    let comp = Compartments::new(&params.compartment_params(), field)?;
    let n = comp.len();
    let traced = rq.tracer.is_some();
    let ns = if traced { 3 } else { 2 };
    let mut gen = Generator::new(&comp, traced);
    let nr = gen.n_rows();
    let mut state = vec![0.0; ns * nr];
    for s in 0..2 {
        state[s * nr..s * nr + n].fill(scenario.initial_per_compartment[s]);
    }
    let initial_total =
        (scenario.initial_per_compartment[0] + scenario.initial_per_compartment[1]) * n as f64;
    let mut stepper = Stepper::new(params.integrator);
    let shares = comp.feed_shares(&params.feed_inlets, ns)?;
    // Capacity closure: N_max per compartment and the factors of the last gating.
    let n_max = match &params.capacity {
        Some(c) => Some(c.max_particles(&comp)?),
        None => None,
    };
    let mut g = vec![1.0; if n_max.is_some() { n } else { 0 }];

    // Breakpoints.
    let mut cuts = vec![0.0];
    cuts.extend(scenario.schedule.breakpoints(0.0, t_end));
    cuts.extend(scenario.feed.breakpoints(0.0, t_end));
    if let Some(p) = rq.tracer {
        if p.t_s > 0.0 {
            cuts.push(p.t_s);
        }
    }
    cuts.push(t_end);
    cuts.sort_by(f64::total_cmp);
    cuts.dedup_by(|b, a| *b - *a <= 1e-9 * a.abs().max(1.0));
    if let Some(last) = cuts.last_mut() {
        *last = t_end;
    }

    let nf = comp.field_n_cells();
    let mut fu = vec![0.0; 3 * nf];
    // Flux closure: buffers and the nominal feed of the projection (the rate the transport
    // fields were measured under, the two materials' inlet shares averaged).
    let mut closure = FluxClosure::new(&comp);
    let (mut tn, mut tj) = if flux_mode {
        (vec![0.0; nf], vec![0.0; 3 * nf])
    } else {
        (Vec::new(), Vec::new())
    };
    let (mut cn, mut cj) = (vec![0.0; n], vec![0.0; 3 * n]);
    let mut face_k = vec![(0.0, 0.0); comp.faces().len()];
    let mut out_k = vec![0.0; comp.outlet().len()];
    let mut nominal = vec![0.0; n];
    let mut tn2 = vec![0.0; if flux_mode { nf } else { 0 }];
    let f_nom = field.transport_feed_rate();
    let base_shares = shares.clone();
    let mut shares = shares;
    let mut cu = vec![0.0; 3 * n];
    let mut gen_id = 0u64;
    let mut last_eval: Option<Query> = None;
    let mut health = Health {
        initial: initial_total,
        ..Health::default()
    };
    let mut fed = [0.0f64; 3];
    let mut rates = vec![0.0; ns];
    let mut records = Vec::new();
    let mut pulse_done = false;
    let mut stats = StepStats::default();

    for seg in cuts.windows(2) {
        let (a, b) = (seg[0], seg[1]);
        let m = ((b - a) / params.dt_s - 1e-9).ceil().max(1.0) as usize;
        let h = (b - a) / m as f64;
        for k in 0..m {
            let t0 = a + k as f64 * h;
            let tm = t0 + 0.5 * h;
            let (q, in_ramp) = scenario.schedule.query_at(tm);
            let reuse = !in_ramp
                && q.t_since_change_s - 0.5 * h >= horizon
                && last_eval.is_some_and(|l| {
                    close(l.rpm, q.rpm)
                        && close(l.prev_rpm, q.prev_rpm)
                        && l.t_since_change_s >= horizon
                });
            let mut refilled = false;
            if reuse {
                health.field_reuses += 1;
            } else {
                let status = if flux_mode {
                    let status = field
                        .transport_into(q, &mut tn, &mut tj)
                        .map_err(|source| PbmError::Field { t_s: tm, source })?;
                    for i in 0..n {
                        let c = comp.cell(i);
                        cn[i] = tn[c];
                        for a in 0..3 {
                            cj[a * n + i] = tj[a * nf + c];
                        }
                    }
                    if let Some(k) = cn.iter().chain(&cj).position(|v| !v.is_finite()) {
                        return Err(PbmError::NonFiniteVelocity {
                            t_s: tm,
                            cell: comp.cell(k % n),
                        });
                    }
                    // The feed lands where the predicted bed is; the projection's nominal feed
                    // uses the same shares, so the predicted counts are the steady state.
                    count_weighted_shares(&base_shares, comp.inlet(), &cn, &mut shares);
                    let m = comp.inlet().len();
                    nominal.fill(0.0);
                    for (k, &i) in comp.inlet().iter().enumerate() {
                        nominal[i as usize] = f_nom * 0.5 * (shares[k] + shares[m + k]);
                    }
                    // Transient continuity: the predicted dN/dt by a forward difference of
                    // the field in the time since the change (zero past the horizon).
                    let dtq = TRANSIENT_DT_S;
                    if q.t_since_change_s + dtq <= horizon && !in_ramp {
                        let q2 = Query {
                            t_since_change_s: q.t_since_change_s + dtq,
                            ..q
                        };
                        // `tj` was copied into `cj` above and is free to reuse.
                        field
                            .transport_into(q2, &mut tn2, &mut tj)
                            .map_err(|source| PbmError::Field { t_s: tm, source })?;
                        for (i, s) in nominal.iter_mut().enumerate() {
                            let c = comp.cell(i);
                            let dn = (tn2[c].max(0.0) - tn[c].max(0.0)) / dtq;
                            if dn.is_finite() {
                                *s -= dn;
                            }
                        }
                    }
                    closure.project(&cn, &cj, &nominal)?;
                    closure.rates(&params.flux, &mut face_k, &mut out_k);
                    gen.fill_rates(&comp, &face_k, &out_k);
                    let st = closure.stats;
                    health.flux_defect_before = health.flux_defect_before.max(st.defect_before);
                    health.flux_defect_after = health.flux_defect_after.max(st.defect_after);
                    health.outlets_closed = health.outlets_closed.max(st.outlets_closed);
                    status
                } else {
                    let status = field
                        .velocity_into(q, &mut fu)
                        .map_err(|source| PbmError::Field { t_s: tm, source })?;
                    if let Some(cell) = fu.iter().position(|v| !v.is_finite()) {
                        return Err(PbmError::NonFiniteVelocity {
                            t_s: tm,
                            cell: cell % nf,
                        });
                    }
                    comp.velocity_from_field(&fu, &mut cu);
                    gen.fill(&comp, &cu, params.face_velocity);
                    status
                };
                health.field_evaluations += 1;
                health.extrapolated |= status.extrapolated;
                health.max_t2_ratio = health.max_t2_ratio.max(status.t2_ratio);
                gen_id += 1;
                refilled = true;
                last_eval = Some(q);
            }
            if let Some(nm) = &n_max {
                let (changed, fill) = capacity::inflow_factors(nm, &state, nr, &mut g)?;
                health.max_fill_ratio = health.max_fill_ratio.max(fill);
                if changed || refilled {
                    gen.set_inflow_factors(&g)?;
                    if !refilled {
                        gen_id += 1;
                    }
                }
            }
            if records.is_empty() {
                records.push(report::record(
                    0.0,
                    scenario.schedule.rpm_at(0.0),
                    scenario.feed.fraction_at(0.0),
                    &state,
                    &gen,
                    &comp,
                    ns,
                    rq,
                ));
            }
            if let Some(p) = rq.tracer {
                if !pulse_done && t0 >= p.t_s - 1e-9 * p.t_s.max(1.0) {
                    // The tracer enters where the feed does: the two materials' shares
                    // mixed at the feed's fraction (Little's law then holds for its RTD).
                    let m = comp.inlet().len();
                    let f = scenario.feed.fraction_at(t0);
                    for (k, &i) in comp.inlet().iter().enumerate() {
                        let share = f * shares[k] + (1.0 - f) * shares[m + k];
                        state[2 * nr + i as usize] += p.particles * share;
                    }
                    fed[2] += p.particles;
                    pulse_done = true;
                    // The record at the pulse time shows the state just after it.
                    if let Some(last) = records.last_mut() {
                        *last = report::record(
                            last.t_s,
                            last.rpm,
                            last.feed_fraction,
                            &state,
                            &gen,
                            &comp,
                            ns,
                            rq,
                        );
                    }
                }
            }
            let rate = scenario.feed.rate_at(tm);
            let frac = scenario.feed.fraction_at(tm);
            rates[0] = rate * frac;
            rates[1] = rate * (1.0 - frac);
            let src = Source {
                inlet: comp.inlet(),
                rates: &rates,
                shares: &shares,
            };
            stats += stepper.advance(&gen, gen_id, src, &mut state, h, t0)?;
            for s in 0..2 {
                fed[s] += rates[s] * h;
            }
            health.steps += 1;
            records.push(report::record(
                t0 + h,
                q.rpm,
                frac,
                &state,
                &gen,
                &comp,
                ns,
                rq,
            ));
        }
    }
    health.substeps = stats.substeps;
    health.rejected = stats.rejected;
    health.matvecs = stats.matvecs;
    health.factorisations = stats.factorisations;
    health.fed = fed[0] + fed[1];
    health.discharged = state[n] + state[nr + n];
    health.holdup = state[..n].iter().sum::<f64>() + state[nr..nr + n].iter().sum::<f64>();
    let defect = health.initial + health.fed - health.discharged - health.holdup;
    health.mass_balance_rel_error =
        defect.abs() / (health.initial + health.fed).max(f64::MIN_POSITIVE);
    health.min_count = records
        .iter()
        .map(|r| r.min_count)
        .fold(f64::INFINITY, f64::min);
    if let Some(w) = rq.rsd_window_s {
        report::fill_window_rsd(&mut records, w);
    }
    let rtd = match rq.tracer {
        Some(p) => {
            let tr = &state[2 * nr..3 * nr];
            Some(Rtd::from_run(
                p,
                t_end,
                [tr[n], tr[n + 1], tr[n + 2]],
                &records,
            ))
        }
        None => None,
    };
    health.wall_s = start.elapsed().as_secs_f64();
    Ok(Run {
        records,
        health,
        rtd,
        final_state: state,
        n_compartments: n,
    })
}

/// One row of a work-precision table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorkPrecisionRow {
    /// Integrator name.
    pub integrator: String,
    /// Step bound or tolerances.
    pub setting: String,
    /// `max_t |H(t) − H_ref(t)| / max_t H_ref(t)`, total hold-up.
    pub holdup_rel_error: f64,
    /// `max_t |c(t) − c_ref(t)|`, outlet material-1 fraction.
    pub outlet_fraction_error: f64,
    /// Smallest compartment count seen (negative: the integrator lost positivity).
    pub min_count: f64,
    /// Internal steps taken (accepted).
    pub substeps: u64,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// Why the run stopped, if it did.
    pub failed: Option<String>,
}

/// Work-precision table: run `scenario` with each of `cases` and compare with the exact
/// uniformization run of the same coupling (same `dt_s`, same field samples), the reference.
/// A case that fails (Dopri5 stiffness, step limit) gives a row with `failed` set and NaN
/// errors instead of an error; invalid input is still an error.
pub fn work_precision(
    field: &mut dyn VelocityField,
    params: &PbmParams,
    scenario: &Scenario,
    cases: &[Integrator],
) -> Result<Vec<WorkPrecisionRow>> {
    let mut p = params.clone();
    p.integrator = Integrator::Uniformization;
    let reference = simulate(field, &p, scenario)?;
    let href = reference
        .records
        .iter()
        .map(|r| r.holdup[0] + r.holdup[1])
        .fold(0.0f64, f64::max)
        .max(f64::MIN_POSITIVE);
    let mut rows = Vec::with_capacity(cases.len() + 1);
    let (name, setting) = Integrator::Uniformization.label();
    rows.push(WorkPrecisionRow {
        integrator: name,
        setting: format!("{setting} (reference)"),
        holdup_rel_error: 0.0,
        outlet_fraction_error: 0.0,
        min_count: reference.health.min_count,
        substeps: reference.health.substeps,
        wall_s: reference.health.wall_s,
        failed: None,
    });
    for &case in cases {
        case.validate()?;
        p.integrator = case;
        let (integrator, setting) = case.label();
        let t = Instant::now();
        match simulate(field, &p, scenario) {
            Ok(run) => {
                let mut eh = 0.0f64;
                let mut ec = 0.0f64;
                for (r, q) in run.records.iter().zip(&reference.records) {
                    let d = (r.holdup[0] + r.holdup[1] - q.holdup[0] - q.holdup[1]).abs();
                    eh = eh.max(if d.is_finite() { d } else { f64::INFINITY });
                    if let (Some(a), Some(b)) = (r.outlet_fraction, q.outlet_fraction) {
                        let d = (a - b).abs();
                        ec = ec.max(if d.is_finite() { d } else { f64::INFINITY });
                    }
                }
                rows.push(WorkPrecisionRow {
                    integrator,
                    setting,
                    holdup_rel_error: eh / href,
                    outlet_fraction_error: ec,
                    min_count: run.health.min_count,
                    substeps: run.health.substeps,
                    wall_s: run.health.wall_s,
                    failed: None,
                });
            }
            Err(e @ (PbmError::ExplicitFailed { .. } | PbmError::Singular { .. })) => {
                rows.push(WorkPrecisionRow {
                    integrator,
                    setting,
                    holdup_rel_error: f64::NAN,
                    outlet_fraction_error: f64::NAN,
                    min_count: f64::NAN,
                    substeps: 0,
                    wall_s: t.elapsed().as_secs_f64(),
                    failed: Some(e.to_string()),
                });
            }
            Err(e) => return Err(e),
        }
    }
    Ok(rows)
}

/// The work-precision table as text, one row per case (wall times in ms).
pub fn format_work_precision(rows: &[WorkPrecisionRow]) -> String {
    use std::fmt::Write as _;
    let mut s = format!(
        "{:<16} {:<28} {:>12} {:>12} {:>12} {:>9} {:>11}\n",
        "integrator",
        "step / tolerance",
        "holdup err",
        "outlet err",
        "min count",
        "steps",
        "wall (ms)"
    );
    for r in rows {
        let _ = match &r.failed {
            None => writeln!(
                s,
                "{:<16} {:<28} {:>12.2e} {:>12.2e} {:>12.2e} {:>9} {:>11.1}",
                r.integrator,
                r.setting,
                r.holdup_rel_error,
                r.outlet_fraction_error,
                r.min_count,
                r.substeps,
                r.wall_s * 1e3
            ),
            Some(e) => writeln!(
                s,
                "{:<16} {:<28} failed after {:.1} ms: {e}",
                r.integrator,
                r.setting,
                r.wall_s * 1e3
            ),
        };
    }
    s
}

/// The cases of the default table for coupling step `dt_s`: backward Euler at `dt`, `dt/4`,
/// `dt/16`; Dopri5 at rtol 10⁻³, 10⁻⁶, 10⁻⁹; explicit Euler at `dt/10`, `dt/100`.
pub fn default_cases(dt_s: f64) -> Vec<Integrator> {
    vec![
        Integrator::BackwardEuler { max_step_s: None },
        Integrator::BackwardEuler {
            max_step_s: Some(dt_s / 4.0),
        },
        Integrator::BackwardEuler {
            max_step_s: Some(dt_s / 16.0),
        },
        Integrator::Dopri5 {
            rtol: 1e-3,
            atol: 1e-3,
        },
        Integrator::Dopri5 {
            rtol: 1e-6,
            atol: 1e-6,
        },
        Integrator::Dopri5 {
            rtol: 1e-9,
            atol: 1e-9,
        },
        Integrator::ExplicitEuler {
            max_step_s: dt_s / 10.0,
        },
        Integrator::ExplicitEuler {
            max_step_s: dt_s / 100.0,
        },
    ]
}
