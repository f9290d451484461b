//! The coupled simulation as a stepper: follow the rpm schedule, evaluate the field once per
//! step, assemble the generator, integrate, record.
//!
//! The time axis `[0, t_end]` is cut at every breakpoint (rpm schedule points, feed
//! discontinuities, the tracer pulse, and any stop an observer asks for); each piece is split
//! into equal steps of at most `dt_s`. A step `[t₀, t₀ + h]` evaluates the field once, for the
//! schedule's query at the midpoint `t₀ + h/2` ([`crate::schedule::RpmSchedule::query_at`]),
//! holds the feed at its midpoint value, and integrates `dN/dt = A N + b` with `A`, `b`
//! constant. At constant rpm past the field's settling horizon the last field is reused
//! instead of re-evaluated (the field is held there anyway), and with it the assembled
//! generator and its caches; under the flux closure, past the time the transport fields are
//! exactly constant from ([`VelocityField::transport_settled_s`]), before or after the
//! velocity fields' horizon.
//!
//! [`Simulation::new`] checks every input before anything is evaluated;
//! [`Simulation::step`] advances one step; [`Simulation::run`] steps to the end, handing the
//! state to an [`Observer`] at every step end, and returns the [`Run`]. [`simulate`] is
//! `Simulation::new(..)?.run(&mut ())`. Stops ([`Simulation::with_stops`]) become
//! breakpoints, so an observer sees the state exactly at the times it asked for; a stop that
//! falls on a step end of the plain run (to 1e-9 relative) changes nothing.

use std::time::Instant;

use field::{FieldStatus, Query, VelocityField};

use crate::capacity;
use crate::error::{positive, PbmError, Result};
use crate::flux::{stored_rate, Generator};
use crate::flux_closure::{count_weighted_shares, FluxClosure, N_FLOOR};
use crate::integrate::{Ageing, Integrator, Source, StepStats, Stepper};
use crate::mesh::Compartments;
use crate::report::{self, Record};
use crate::rtd::Rtd;
use crate::run::{Health, Run};
use crate::sim::{Closure, PbmParams, Scenario, TRANSIENT_DT_S};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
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
    Simulation::new(field, params, scenario)?.run(&mut ())
}

/// The last few transport evaluations, keyed by their query: the forward difference of a
/// transient step evaluates the field `TRANSIENT_DT_S` later, which is the query of a
/// step to come at the same change (5 steps later at dt = 0.1 s), so each is evaluated once.
/// Queries match when the rpm values are equal and the times since the change agree to
/// 1e-9 s (the steps' midpoints accumulate round-off).
#[derive(Default)]
struct TransportCache {
    entries: std::collections::VecDeque<(Query, FieldStatus, Vec<f64>, Vec<f64>)>,
    hits: u64,
}

/// Entries kept: the evaluations of the last `TRANSIENT_DT_S / dt` steps and some spare.
const TRANSPORT_CACHE_LEN: usize = 16;

impl TransportCache {
    /// The counts and flux densities at `q` into `n`, `j`: from the cache, or evaluated.
    fn fetch(
        &mut self,
        field: &mut dyn VelocityField,
        q: Query,
        n: &mut [f64],
        j: &mut [f64],
    ) -> field::Result<FieldStatus> {
        let same = |e: &Query| {
            e.rpm.to_bits() == q.rpm.to_bits()
                && e.prev_rpm.to_bits() == q.prev_rpm.to_bits()
                && (e.t_since_change_s - q.t_since_change_s).abs() <= 1e-9
        };
        if let Some((_, st, en, ej)) = self.entries.iter().find(|(e, ..)| same(e)) {
            n.copy_from_slice(en);
            j.copy_from_slice(ej);
            self.hits += 1;
            return Ok(*st);
        }
        let st = field.transport_into(q, n, j)?;
        let (mut en, mut ej) = if self.entries.len() >= TRANSPORT_CACHE_LEN {
            self.entries
                .pop_front()
                .map_or_else(|| (Vec::new(), Vec::new()), |(_, _, a, b)| (a, b))
        } else {
            (Vec::new(), Vec::new())
        };
        en.clear();
        en.extend_from_slice(n);
        ej.clear();
        ej.extend_from_slice(j);
        self.entries.push_back((q, st, en, ej));
        Ok(st)
    }
}

/// What an observer may fail with (writing a file, say): any error, chained into
/// [`PbmError::Observer`].
pub type ObserverError = Box<dyn std::error::Error + Send + Sync>;

/// What a [`Simulation`] hands its observer after every step.
pub trait Observer {
    /// Called once at `t = 0` before the first step and after every step, with the
    /// simulation; read its time, state and records. An error stops the run and is returned
    /// by [`Simulation::run`] as [`PbmError::Observer`].
    fn observe(&mut self, sim: &Simulation<'_>) -> std::result::Result<(), ObserverError>;
}

/// No observer.
impl Observer for () {
    fn observe(&mut self, _sim: &Simulation<'_>) -> std::result::Result<(), ObserverError> {
        Ok(())
    }
}

/// Any closure over the simulation is an observer.
impl<F> Observer for F
where
    F: FnMut(&Simulation<'_>) -> std::result::Result<(), ObserverError>,
{
    fn observe(&mut self, sim: &Simulation<'_>) -> std::result::Result<(), ObserverError> {
        self(sim)
    }
}

/// Equal steps of at most `dt_s` that cover the piece `[a, b]` between two breakpoints.
fn steps_in(a: f64, b: f64, dt_s: f64) -> usize {
    ((b - a) / dt_s - 1e-9).ceil().max(1.0) as usize
}

/// Steps of all pieces between consecutive `cuts`.
fn total_steps(cuts: &[f64], dt_s: f64) -> u64 {
    cuts.windows(2)
        .map(|w| steps_in(w[0], w[1], dt_s) as u64)
        .sum()
}

/// Total number of steps of `scenario` under `params` (every breakpoint kept), without
/// building anything: what a run will cost before it starts.
pub fn planned_steps(params: &PbmParams, scenario: &Scenario) -> Result<u64> {
    positive("dt_s", params.dt_s)?;
    positive("t_end_s", scenario.t_end_s)?;
    Ok(total_steps(
        &breakpoints(params, scenario, &[]),
        params.dt_s,
    ))
}

fn breakpoints(params: &PbmParams, scenario: &Scenario, stops: &[f64]) -> Vec<f64> {
    let t_end = scenario.t_end_s;
    let mut cuts = vec![0.0];
    cuts.extend(scenario.schedule.breakpoints(0.0, t_end));
    cuts.extend(scenario.feed.breakpoints(0.0, t_end));
    if let Some(p) = params.reports.tracer {
        if p.t_s > 0.0 {
            cuts.push(p.t_s);
        }
    }
    cuts.extend(stops.iter().copied().filter(|&t| t > 0.0 && t < t_end));
    cuts.push(t_end);
    cuts.sort_by(f64::total_cmp);
    cuts.dedup_by(|b, a| *b - *a <= 1e-9 * a.abs().max(1.0));
    if let Some(last) = cuts.last_mut() {
        *last = t_end;
    }
    cuts
}

/// A coupled PBM run in progress (see the module docs).
pub struct Simulation<'a> {
    field: &'a mut dyn VelocityField,
    params: &'a PbmParams,
    scenario: &'a Scenario,
    start: Instant,
    comp: Compartments,
    gen: Generator,
    stepper: Stepper,
    ns: usize,
    /// Species index of the first age moment, when carried.
    ages: Option<usize>,
    nr: usize,
    state: Vec<f64>,
    n_max: Option<Vec<f64>>,
    g: Vec<f64>,
    cuts: Vec<f64>,
    /// Index of the current piece of `cuts` and of the step inside it.
    piece: usize,
    k: usize,
    horizon: f64,
    flux_mode: bool,
    fu: Vec<f64>,
    cu: Vec<f64>,
    closure: FluxClosure,
    tn: Vec<f64>,
    tj: Vec<f64>,
    tn2: Vec<f64>,
    cn: Vec<f64>,
    cj: Vec<f64>,
    face_k: Vec<(f64, f64)>,
    out_k: Vec<f64>,
    /// The outlet rates of the current step under the outlet saturation.
    out_sat: Vec<f64>,
    nominal: Vec<f64>,
    f_nom: f64,
    base_shares: Vec<f64>,
    shares: Vec<f64>,
    gen_id: u64,
    last_eval: Option<Query>,
    health: Health,
    fed: [f64; 3],
    rates: Vec<f64>,
    records: Vec<Record>,
    pulse_done: bool,
    stats: StepStats,
    t: f64,
    cache: TransportCache,
    /// Cells of the slow-stay reservoirs, in the generator's order, and their `(w, T)`.
    slow_cells: Vec<[usize; 3]>,
    slow: Vec<(f64, f64)>,
    /// Transport evaluations interpolated between (`transport_every_s`).
    interp: Option<Interp>,
    /// The interval held under `transport_hold`, its states in `hold_buf`.
    held: Option<Held>,
    hold_buf: Vec<f64>,
    /// The rates of the last held interval.
    hold_last: Option<HeldRates>,
}

/// The rates of a held interval of piece `piece` that ends at step `end`.
#[derive(Debug, Clone)]
struct HeldRates {
    piece: usize,
    end: usize,
    face_k: Vec<(f64, f64)>,
    out_k: Vec<f64>,
}

/// Steps `k0..k1` of piece `piece`, held under one generator: the state after step `k` is
/// block `k − k0` of the simulation's `hold_buf`.
#[derive(Debug, Clone, Copy)]
struct Held {
    piece: usize,
    k0: usize,
    k1: usize,
    frac: f64,
}

/// What one transport evaluation gives the generator: rates, counts, feed shares.
#[derive(Debug, Clone)]
struct Snap {
    t: f64,
    face_k: Vec<(f64, f64)>,
    out_k: Vec<f64>,
    cn: Vec<f64>,
    shares: Vec<f64>,
}

/// Two transport evaluations of one piece of the schedule, the steps between them
/// interpolated.
#[derive(Debug, Clone)]
struct Interp {
    piece: usize,
    a: Snap,
    b: Snap,
}

impl<'a> Simulation<'a> {
    /// Check every input and set the run up at `t = 0`. Nothing is evaluated yet.
    pub fn new(
        field: &'a mut dyn VelocityField,
        params: &'a PbmParams,
        scenario: &'a Scenario,
    ) -> Result<Self> {
        Self::with_stops(field, params, scenario, &[])
    }

    /// As [`Simulation::new`], with `stops` (s) added to the breakpoints so that a step ends
    /// at each of them (those outside `(0, t_end)` are ignored).
    pub fn with_stops(
        field: &'a mut dyn VelocityField,
        params: &'a PbmParams,
        scenario: &'a Scenario,
        stops: &[f64],
    ) -> Result<Self> {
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
        if let Some(&t) = stops.iter().find(|t| !t.is_finite()) {
            return Err(PbmError::InvalidParameter {
                name: "stops",
                msg: format!("{t}: must be finite"),
            });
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
        if let Some(e) = params.flux.transport_every_s {
            if !(e.is_finite() && e > 0.0) {
                return Err(PbmError::InvalidParameter {
                    name: "flux.transport_every_s",
                    msg: format!("{e}: must be finite and > 0 (s)"),
                });
            }
        }
        if params.flux.transport_hold {
            let why = if params.flux.transport_every_s.is_none() {
                Some("needs flux.transport_every_s, the interval held")
            } else if params.capacity.is_some() {
                Some("cannot hold the generator under the capacity closure, whose gate follows the state at every step")
            } else if !matches!(params.integrator, Integrator::Uniformization) {
                Some("needs the uniformization integrator")
            } else {
                None
            };
            if let Some(why) = why {
                return Err(PbmError::InvalidParameter {
                    name: "flux.transport_hold",
                    msg: why.into(),
                });
            }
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
        // The age moments, when asked, are two species after these.
        let ages = rq.exit_ages.then_some(ns);
        if ages.is_some() && !matches!(params.integrator, Integrator::Uniformization) {
            return Err(PbmError::InvalidParameter {
                name: "integrator",
                msg: "the exit-age moments need the uniformization integrator".into(),
            });
        }
        let ns_state = ns + if ages.is_some() { 2 } else { 0 };
        // Slow-stay reservoirs: the table's cells that are compartments, outlet slice left out.
        let mut slow_cells: Vec<[usize; 3]> = Vec::new();
        let mut slow_comp: Vec<usize> = Vec::new();
        if let Some(t) = &params.stay_phases {
            let m = comp.mesh();
            t.validate([m.nx, m.ny, m.nz])?;
            for c in t.cells() {
                if c[0] + 1 == m.nx {
                    continue;
                }
                if let Some(i) = comp.compartment(m.index(c[0], c[1], c[2])) {
                    slow_cells.push(c);
                    slow_comp.push(i);
                }
            }
        }
        let gen = Generator::with_reservoirs(&comp, traced, &slow_comp);
        let nr = gen.n_rows();
        let mut state = vec![0.0; ns_state * nr];
        for s in 0..2 {
            state[s * nr..s * nr + n].fill(scenario.initial_per_compartment[s]);
        }
        let initial_total =
            (scenario.initial_per_compartment[0] + scenario.initial_per_compartment[1]) * n as f64;
        let mut stepper = Stepper::new(params.integrator);
        stepper.set_ageing(ages.map(|first| Ageing {
            first,
            rows: gen.holding_rows(),
        }));
        let shares = comp.feed_shares(&params.feed_inlets, ns_state)?;
        // Capacity closure: N_max per compartment and the factors of the last gating.
        let n_max = match &params.capacity {
            Some(c) => Some(c.max_particles(&comp)?),
            None => None,
        };
        let g = vec![1.0; if n_max.is_some() { n } else { 0 }];
        let cuts = breakpoints(params, scenario, stops);

        let nf = comp.field_n_cells();
        // Flux closure: buffers and the nominal feed of the projection (the rate the transport
        // fields were measured under, the two materials' inlet shares averaged).
        let closure = FluxClosure::new(&comp);
        let (tn, tj, tn2) = if flux_mode {
            (vec![0.0; nf], vec![0.0; 3 * nf], vec![0.0; nf])
        } else {
            (Vec::new(), Vec::new(), Vec::new())
        };
        let f_nom = field.transport_feed_rate();
        let n_faces = comp.faces().len();
        let n_out = comp.outlet().len();
        Ok(Self {
            field,
            params,
            scenario,
            start,
            gen,
            stepper,
            ns,
            ages,
            nr,
            state,
            n_max,
            g,
            cuts,
            piece: 0,
            k: 0,
            horizon,
            flux_mode,
            fu: vec![0.0; 3 * nf],
            cu: vec![0.0; 3 * n],
            closure,
            tn,
            tj,
            tn2,
            cn: vec![0.0; n],
            cj: vec![0.0; 3 * n],
            face_k: vec![(0.0, 0.0); n_faces],
            out_k: vec![0.0; n_out],
            out_sat: vec![0.0; n_out],
            nominal: vec![0.0; n],
            f_nom,
            base_shares: shares.clone(),
            shares,
            gen_id: 0,
            last_eval: None,
            health: Health {
                initial: initial_total,
                ..Health::default()
            },
            fed: [0.0; 3],
            rates: vec![0.0; ns_state],
            records: Vec::new(),
            pulse_done: false,
            stats: StepStats::default(),
            t: 0.0,
            cache: TransportCache::default(),
            slow: vec![(0.0, 0.0); slow_cells.len()],
            slow_cells,
            comp,
            interp: None,
            held: None,
            hold_buf: Vec::new(),
            hold_last: None,
        })
    }

    /// Current time (s).
    pub fn t_s(&self) -> f64 {
        self.t
    }

    /// Whether the run has reached `t_end`.
    pub fn is_done(&self) -> bool {
        self.piece + 1 >= self.cuts.len()
    }

    /// The compartments.
    pub fn compartments(&self) -> &Compartments {
        &self.comp
    }

    /// Number of species carried (2, or 3 with a tracer).
    pub fn n_species(&self) -> usize {
        self.ns
    }

    /// The counts of species `s` (0, 1: the materials; 2: the tracer) in every compartment
    /// (particles; the mobile part where a compartment has a slow-stay reservoir).
    pub fn counts(&self, s: usize) -> &[f64] {
        let n = self.comp.len();
        &self.state[s * self.nr..s * self.nr + n]
    }

    /// The records so far (`t = 0` and every step end).
    pub fn records(&self) -> &[Record] {
        &self.records
    }

    /// Steps taken so far.
    pub fn steps_taken(&self) -> u64 {
        self.health.steps
    }

    /// Steps of the whole run (every breakpoint and stop kept).
    pub fn steps_planned(&self) -> u64 {
        total_steps(&self.cuts, self.params.dt_s)
    }

    /// Time since a change (s) past which the field the closure reads no longer changes at
    /// `rpm`: under the flux closure the transport fields' own settling time
    /// ([`VelocityField::transport_settled_s`], which may lie beyond the velocity fields'
    /// horizon at slow levels), otherwise the field's settling horizon.
    fn transport_horizon(&self, rpm: f64) -> f64 {
        match self.field.transport_settled_s(rpm) {
            Some(t) if self.flux_mode && t.is_finite() => t.max(0.0),
            _ => self.horizon,
        }
    }

    /// Evaluate the field for `q` at the step midpoint `tm` and rebuild the generator.
    fn evaluate(&mut self, q: Query, in_ramp: bool, tm: f64) -> Result<()> {
        let n = self.comp.len();
        let nf = self.comp.field_n_cells();
        if let Some(t) = &self.params.stay_phases {
            for (p, &c) in self.slow.iter_mut().zip(&self.slow_cells) {
                *p = t.at(c, q.rpm);
            }
            self.gen.set_slow_phases(&self.slow)?;
        }
        let status = if self.flux_mode {
            let status = self
                .cache
                .fetch(&mut *self.field, q, &mut self.tn, &mut self.tj)
                .map_err(|source| PbmError::Field { t_s: tm, source })?;
            for i in 0..n {
                let c = self.comp.cell(i);
                self.cn[i] = self.tn[c];
                for a in 0..3 {
                    self.cj[a * n + i] = self.tj[a * nf + c];
                }
            }
            if let Some(k) = self.cn.iter().chain(&self.cj).position(|v| !v.is_finite()) {
                return Err(PbmError::NonFiniteVelocity {
                    t_s: tm,
                    cell: self.comp.cell(k % n),
                });
            }
            // The feed lands where the predicted bed is; the projection's nominal feed
            // uses the same shares, so the predicted counts are the steady state.
            count_weighted_shares(
                &self.base_shares,
                self.comp.inlet(),
                &self.cn,
                &mut self.shares,
            );
            let m = self.comp.inlet().len();
            self.nominal.fill(0.0);
            for (k, &i) in self.comp.inlet().iter().enumerate() {
                self.nominal[i as usize] = self.f_nom * 0.5 * (self.shares[k] + self.shares[m + k]);
            }
            // Transient continuity: the predicted dN/dt by a forward difference of
            // the field in the time since the change (zero once the transport fields
            // settle at this rpm, or past the field's horizon where that is not known).
            let dtq = TRANSIENT_DT_S;
            let settled = self.transport_horizon(q.rpm);
            if q.t_since_change_s + dtq <= settled && !in_ramp {
                let q2 = Query {
                    t_since_change_s: q.t_since_change_s + dtq,
                    ..q
                };
                // `tj` was copied into `cj` above and is free to reuse.
                self.cache
                    .fetch(&mut *self.field, q2, &mut self.tn2, &mut self.tj)
                    .map_err(|source| PbmError::Field { t_s: tm, source })?;
                for (i, s) in self.nominal.iter_mut().enumerate() {
                    let c = self.comp.cell(i);
                    let dn = (self.tn2[c].max(0.0) - self.tn[c].max(0.0)) / dtq;
                    if dn.is_finite() {
                        *s -= dn;
                    }
                }
            }
            self.closure.project(&self.cn, &self.cj, &self.nominal)?;
            self.closure
                .rates(&self.params.flux, &mut self.face_k, &mut self.out_k);
            self.gen.fill_rates(&self.comp, &self.face_k, &self.out_k);
            let st = self.closure.stats;
            let h = &mut self.health;
            h.flux_defect_before = h.flux_defect_before.max(st.defect_before);
            h.flux_defect_after = h.flux_defect_after.max(st.defect_after);
            h.outlets_closed = h.outlets_closed.max(st.outlets_closed);
            h.projections_without_outflow += u64::from(st.no_outflow);
            h.rate_limited = h.rate_limited.max(st.rate_limited);
            h.rate_limited_flux = h.rate_limited_flux.max(st.rate_limited_flux);
            status
        } else {
            let status = self
                .field
                .velocity_into(q, &mut self.fu)
                .map_err(|source| PbmError::Field { t_s: tm, source })?;
            if let Some(cell) = self.fu.iter().position(|v| !v.is_finite()) {
                return Err(PbmError::NonFiniteVelocity {
                    t_s: tm,
                    cell: cell % nf,
                });
            }
            self.comp.velocity_from_field(&self.fu, &mut self.cu);
            self.gen
                .fill(&self.comp, &self.cu, self.params.face_velocity);
            status
        };
        self.health.field_evaluations += 1;
        self.health.extrapolated |= status.extrapolated;
        self.health.max_t2_ratio = self.health.max_t2_ratio.max(status.t2_ratio);
        self.gen_id += 1;
        self.last_eval = Some(q);
        Ok(())
    }

    /// Bound the discharge of each outlet compartment holding an excess
    /// ([`crate::flux_closure::FluxClosureParams::outlet_saturation`]): with `x` its content
    /// now (both materials), `N` its predicted count, `G = k_out N` its projected outflow and
    /// `I` what flows into it now (from the other compartments and the reservoirs at the
    /// step's start, and the feed of the step at `tm`), a compartment with `x > β N`
    /// discharges
    ///
    /// ```text
    /// D = max(β G, min(G x / N, I))
    /// ```
    ///
    /// instead of `G x / N`: the excess leaves at most at `β` times the predicted flux, but
    /// never slower than what arrives, so no excess can grow in an outlet compartment.
    /// (`D = β G` alone trapped: on the ROM of the stored and the DEM-v2 campaigns, at
    /// 87 rpm, the outlet compartments' excess passed sideways between them and the outflow
    /// stayed at 184 /s under a feed of 250 /s, the hold-up rising without end.) The
    /// generator is refilled only when a rate changes.
    fn saturate_outlets(&mut self, beta: f64, tm: f64) {
        let nr = self.nr;
        let sc = self.scenario;
        let (feed_rate, frac) = (sc.feed.rate_at(tm), sc.feed.fraction_at(tm));
        let m = self.comp.inlet().len();
        let mut changed = false;
        for (k, &i) in self.comp.outlet().iter().enumerate() {
            let i = i as usize;
            let x = self.state[i] + self.state[nr + i];
            let cap = beta * self.cn[i].max(N_FLOOR);
            let rate = stored_rate(if x > cap {
                let mut inflow: f64 = self
                    .gen
                    .row(i)
                    .map(|(j, kj)| kj * (self.state[j] + self.state[nr + j]))
                    .sum();
                if let Some(p) = self.comp.inlet().iter().position(|&c| c as usize == i) {
                    inflow +=
                        feed_rate * (frac * self.shares[p] + (1.0 - frac) * self.shares[m + p]);
                }
                let linear = self.out_k[k];
                (linear * cap / x).max(linear.min(inflow / x))
            } else {
                self.out_k[k]
            });
            changed |= rate.to_bits() != self.gen.outlet_rate()[i].to_bits();
            self.out_sat[k] = rate;
        }
        if changed {
            self.gen.fill_rates(&self.comp, &self.face_k, &self.out_sat);
            self.gen_id += 1;
        }
    }

    /// The products of the last evaluation, at time `t`.
    fn snap(&self, t: f64) -> Snap {
        Snap {
            t,
            face_k: self.face_k.clone(),
            out_k: self.out_k.clone(),
            cn: self.cn.clone(),
            shares: self.shares.clone(),
        }
    }

    /// The step at midpoint `tm` (query `q`) of the piece starting at `a` (`m` steps of
    /// `h`), its rates interpolated between transport evaluations `every` steps apart
    /// ([`crate::flux_closure::FluxClosureParams::transport_every_s`]).
    fn interpolated(
        &mut self,
        q: Query,
        tm: f64,
        a: f64,
        h: f64,
        m: usize,
        every: usize,
    ) -> Result<()> {
        let tol = 1e-9 * h;
        let inside = self
            .interp
            .as_ref()
            .is_some_and(|ip| ip.piece == self.piece && ip.a.t - tol <= tm && tm <= ip.b.t + tol);
        if !inside {
            let sc = self.scenario;
            // The next evaluation: `every` steps on, or the piece's last midpoint.
            let t_last = a + (m as f64 - 0.5) * h;
            let t_b = (tm + every as f64 * h).min(t_last);
            let cont = self
                .interp
                .take()
                .filter(|ip| ip.piece == self.piece && ip.b.t <= tm + tol);
            let (first, before) = match cont {
                // Continue from the last evaluation of this piece.
                Some(ip) => (ip.b, Some(ip.a)),
                None => {
                    let (qa, ra) = sc.schedule.query_at(tm);
                    self.evaluate(qa, ra, tm)?;
                    (self.snap(tm), None)
                }
            };
            let second = if t_b > first.t + tol {
                let (qb, rb) = sc.schedule.query_at(t_b);
                self.evaluate(qb, rb, t_b)?;
                self.snap(t_b)
            } else {
                first.clone()
            };
            // The error of the linear interpolant, from the second difference of three
            // evaluations equally spaced: the flux it mis-rates at the middle one's counts,
            // relative to the flux carried there.
            if let Some(p) = &before {
                let (d1, d2) = (first.t - p.t, second.t - first.t);
                if d1 > tol && (d2 - d1).abs() <= 1e-6 * d1 {
                    let n = &first.cn;
                    let (mut carried, mut missed) = (0.0f64, 0.0f64);
                    let faces = p.face_k.iter().zip(&first.face_k).zip(&second.face_k);
                    for (f, ((x, y), z)) in self.comp.faces().iter().zip(faces) {
                        let (np, nq) = (n[f.p as usize].max(0.0), n[f.q as usize].max(0.0));
                        carried += y.0 * np + y.1 * nq;
                        missed += (z.0 - 2.0 * y.0 + x.0).abs() * np;
                        missed += (z.1 - 2.0 * y.1 + x.1).abs() * nq;
                    }
                    let outs = p.out_k.iter().zip(&first.out_k).zip(&second.out_k);
                    for (&i, ((u, v), w)) in self.comp.outlet().iter().zip(outs) {
                        let ni = n[i as usize].max(0.0);
                        carried += v * ni;
                        missed += (w - 2.0 * v + u).abs() * ni;
                    }
                    if carried > 0.0 {
                        let e = missed / (8.0 * carried);
                        self.health.transport_interp_error =
                            self.health.transport_interp_error.max(e);
                    }
                }
            }
            self.interp = Some(Interp {
                piece: self.piece,
                a: first,
                b: second,
            });
        }
        let Some(ip) = &self.interp else {
            return Ok(());
        };
        let span = ip.b.t - ip.a.t;
        let th = if span > tol {
            ((tm - ip.a.t) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let lerp = |x: f64, y: f64| x + th * (y - x);
        for (o, (x, y)) in self
            .face_k
            .iter_mut()
            .zip(ip.a.face_k.iter().zip(&ip.b.face_k))
        {
            *o = (lerp(x.0, y.0), lerp(x.1, y.1));
        }
        for (o, (x, y)) in self
            .out_k
            .iter_mut()
            .zip(ip.a.out_k.iter().zip(&ip.b.out_k))
        {
            *o = lerp(*x, *y);
        }
        for (o, (x, y)) in self.cn.iter_mut().zip(ip.a.cn.iter().zip(&ip.b.cn)) {
            *o = lerp(*x, *y);
        }
        for (o, (x, y)) in self
            .shares
            .iter_mut()
            .zip(ip.a.shares.iter().zip(&ip.b.shares))
        {
            *o = lerp(*x, *y);
        }
        if th > 0.0 && th < 1.0 {
            self.health.transport_interpolated += 1;
        }
        if let Some(t) = &self.params.stay_phases {
            for (p, &c) in self.slow.iter_mut().zip(&self.slow_cells) {
                *p = t.at(c, q.rpm);
            }
            self.gen.set_slow_phases(&self.slow)?;
        }
        self.gen.fill_rates(&self.comp, &self.face_k, &self.out_k);
        self.gen_id += 1;
        self.last_eval = Some(q);
        Ok(())
    }

    fn record(&self, t_s: f64, rpm: f64, fraction: f64) -> Record {
        report::record(
            t_s,
            rpm,
            fraction,
            &self.state,
            &self.gen,
            &self.comp,
            self.ns,
            self.ages,
            &self.params.reports,
        )
    }

    /// Advance one step; `Ok(false)` once the run has reached `t_end` (nothing is done).
    pub fn step(&mut self) -> Result<bool> {
        if self.is_done() {
            return Ok(false);
        }
        let (a, b) = (self.cuts[self.piece], self.cuts[self.piece + 1]);
        let m = steps_in(a, b, self.params.dt_s);
        let h = (b - a) / m as f64;
        let k = self.k;
        let t0 = a + k as f64 * h;
        let sc = self.scenario;
        if let Some(hd) = self.held {
            if hd.piece == self.piece && k > hd.k0 && k < hd.k1 {
                return Ok(self.held_step(hd, t0, h, m, b));
            }
        }
        let every = self
            .params
            .flux
            .transport_every_s
            .map_or(1, |e| ((e / h).round() as usize).max(1));
        // Under `transport_hold` one evaluation serves the next `span` steps, read at their
        // midpoint.
        let hold = self.flux_mode && self.params.flux.transport_hold;
        let span = if hold { every.min(m - k) } else { 1 };
        let tm = t0 + 0.5 * span as f64 * h;
        let (q, in_ramp) = sc.schedule.query_at(tm);
        // Past this time since the change the last evaluation is reused.
        let horizon = self.transport_horizon(q.rpm);
        let reuse = !in_ramp
            && q.t_since_change_s - (tm - t0) >= horizon
            && self.last_eval.is_some_and(|l| {
                close(l.rpm, q.rpm)
                    && close(l.prev_rpm, q.prev_rpm)
                    && l.t_since_change_s >= horizon
            });
        let mut refilled = false;
        if reuse {
            self.health.field_reuses += 1;
        } else if hold {
            self.evaluate(q, in_ramp, tm)?;
            self.hold_change(k, k + span);
            refilled = true;
        } else if self.flux_mode && every > 1 {
            self.interpolated(q, tm, a, h, m, every)?;
            refilled = true;
        } else {
            self.evaluate(q, in_ramp, tm)?;
            refilled = true;
        }
        let beta = self.params.flux.outlet_saturation;
        if self.flux_mode && beta.is_finite() {
            self.saturate_outlets(beta, tm);
        }
        let nr = self.nr;
        if let Some(nm) = &self.n_max {
            let (changed, fill) = capacity::inflow_factors(nm, &self.state, nr, &mut self.g)?;
            self.health.max_fill_ratio = self.health.max_fill_ratio.max(fill);
            if changed || refilled {
                self.gen.set_inflow_factors(&self.g)?;
                if !refilled {
                    self.gen_id += 1;
                }
            }
        }
        if self.records.is_empty() {
            let r = self.record(0.0, sc.schedule.rpm_at(0.0), sc.feed.fraction_at(0.0));
            self.records.push(r);
        }
        if let Some(p) = self.params.reports.tracer {
            if !self.pulse_done && t0 >= p.t_s - 1e-9 * p.t_s.max(1.0) {
                // The tracer enters where the feed does: the two materials' shares
                // mixed at the feed's fraction (Little's law then holds for its RTD).
                let m = self.comp.inlet().len();
                let f = sc.feed.fraction_at(t0);
                for (k, &i) in self.comp.inlet().iter().enumerate() {
                    let share = f * self.shares[k] + (1.0 - f) * self.shares[m + k];
                    self.state[2 * nr + i as usize] += p.particles * share;
                }
                self.fed[2] += p.particles;
                self.pulse_done = true;
                // The record at the pulse time shows the state just after it.
                if let Some(last) = self.records.last() {
                    let r = self.record(last.t_s, last.rpm, last.feed_fraction);
                    if let Some(slot) = self.records.last_mut() {
                        *slot = r;
                    }
                }
            }
        }
        let rate = sc.feed.rate_at(tm);
        let frac = sc.feed.fraction_at(tm);
        self.rates[0] = rate * frac;
        self.rates[1] = rate * (1.0 - frac);
        let src = Source {
            inlet: self.comp.inlet(),
            rates: &self.rates,
            shares: &self.shares,
        };
        if span > 1 {
            self.stats += self.stepper.advance_dense(
                &self.gen,
                self.gen_id,
                src,
                &self.state,
                h,
                span,
                &mut self.hold_buf,
            )?;
            let len = self.state.len();
            self.state.copy_from_slice(&self.hold_buf[..len]);
            self.held = Some(Held {
                piece: self.piece,
                k0: k,
                k1: k + span,
                frac,
            });
        } else {
            self.stats +=
                self.stepper
                    .advance(&self.gen, self.gen_id, src, &mut self.state, h, t0)?;
        }
        self.finish_step(t0 + h, h, q.rpm, frac, m, b);
        Ok(true)
    }

    /// The end of a step to `t1` (of `h`, at `rpm` and feed fraction `frac`, in a piece of
    /// `m` steps ending at `b`): the feed counted, the record taken, the clock moved on.
    fn finish_step(&mut self, t1: f64, h: f64, rpm: f64, frac: f64, m: usize, b: f64) {
        for s in 0..2 {
            self.fed[s] += self.rates[s] * h;
        }
        self.health.steps += 1;
        let r = self.record(t1, rpm, frac);
        self.records.push(r);
        self.k += 1;
        if self.k == m {
            self.k = 0;
            self.piece += 1;
            self.t = b;
        } else {
            self.t = t1;
        }
    }

    /// Step `k` of a held interval `hd` (steps of `h` from `t0`; the piece has `m` steps and
    /// ends at `b`): its state is already in the interval's series.
    fn held_step(&mut self, hd: Held, t0: f64, h: f64, m: usize, b: f64) -> bool {
        let len = self.state.len();
        let j = self.k - hd.k0;
        self.state
            .copy_from_slice(&self.hold_buf[j * len..(j + 1) * len]);
        self.health.transport_held += 1;
        let (q, _) = self.scenario.schedule.query_at(t0 + 0.5 * h);
        self.finish_step(t0 + h, h, q.rpm, hd.frac, m, b);
        true
    }

    /// Under `transport_hold`, after the evaluation of the interval of steps `k..end`: the
    /// change of the rates from the interval before it (same piece, ending at `k`), as
    /// [`crate::flux_closure::FluxClosureParams::transport_hold`] states it.
    fn hold_change(&mut self, k: usize, end: usize) {
        if let Some(last) = &self.hold_last {
            if last.piece == self.piece && last.end == k {
                let n = &self.cn;
                let (mut carried, mut moved) = (0.0f64, 0.0f64);
                let faces = last.face_k.iter().zip(&self.face_k);
                for (f, (x, y)) in self.comp.faces().iter().zip(faces) {
                    let (np, nq) = (n[f.p as usize].max(0.0), n[f.q as usize].max(0.0));
                    carried += y.0 * np + y.1 * nq;
                    moved += (y.0 - x.0).abs() * np + (y.1 - x.1).abs() * nq;
                }
                let outs = last.out_k.iter().zip(&self.out_k);
                for (&i, (u, v)) in self.comp.outlet().iter().zip(outs) {
                    let ni = n[i as usize].max(0.0);
                    carried += v * ni;
                    moved += (v - u).abs() * ni;
                }
                if carried > 0.0 {
                    let e = moved / (2.0 * carried);
                    self.health.transport_hold_error = self.health.transport_hold_error.max(e);
                }
            }
        }
        let last = self.hold_last.get_or_insert_with(|| HeldRates {
            piece: 0,
            end: 0,
            face_k: Vec::new(),
            out_k: Vec::new(),
        });
        last.piece = self.piece;
        last.end = end;
        last.face_k.clone_from(&self.face_k);
        last.out_k.clone_from(&self.out_k);
    }

    /// Step to the end, calling `observer` at `t = 0` and after every step, and return the
    /// run.
    pub fn run(mut self, observer: &mut dyn Observer) -> Result<Run> {
        let wrap = |t_s: f64| move |source| PbmError::Observer { t_s, source };
        observer.observe(&self).map_err(wrap(self.t))?;
        while self.step()? {
            observer.observe(&self).map_err(wrap(self.t))?;
        }
        Ok(self.finish())
    }

    /// The run as it stands (normally after the last step): health, records, RTD.
    pub fn finish(self) -> Run {
        let Self {
            params,
            scenario,
            start,
            comp,
            gen,
            state,
            nr,
            fed,
            stats,
            mut health,
            mut records,
            cache,
            ..
        } = self;
        health.transport_cache_hits = cache.hits;
        let n = comp.len();
        let rq = &params.reports;
        health.substeps = stats.substeps;
        health.rejected = stats.rejected;
        health.matvecs = stats.matvecs;
        health.factorisations = stats.factorisations;
        health.fed = fed[0] + fed[1];
        health.discharged = state[n] + state[nr + n];
        health.holdup = gen.held(&state[..nr]) + gen.held(&state[nr..2 * nr]);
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
        let rtd = rq.tracer.map(|p| {
            let tr = &state[2 * nr..3 * nr];
            Rtd::from_run(p, scenario.t_end_s, [tr[n], tr[n + 1], tr[n + 2]], &records)
        });
        health.wall_s = start.elapsed().as_secs_f64();
        Run {
            records,
            health,
            rtd,
            final_state: state,
            n_compartments: n,
        }
    }
}
