//! The outcome of a run: its records, its numerical health, its RTD and final state.
//!
//! Health: the relative mass-balance defect of the two materials
//! `|H(0) + fed − discharged − H(t_end)| / (H(0) + fed)`, where `fed` is the feed the steps
//! applied and `discharged` the outlet bin of the state; the smallest compartment count
//! ever recorded; steps, internal steps, products, factorisations, field evaluations and
//! reuses.

use serde::Serialize;

use crate::report::Record;
use crate::rtd::Rtd;

/// Numerical health of a run.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Health {
    /// Initial hold-up (particles, both materials).
    pub initial: f64,
    /// Particles fed (both materials).
    pub fed: f64,
    /// Particles discharged (both materials).
    pub discharged: f64,
    /// Final hold-up (both materials).
    pub holdup: f64,
    /// `|initial + fed − discharged − holdup| / (initial + fed)`.
    pub mass_balance_rel_error: f64,
    /// Smallest compartment count of any species at any record.
    pub min_count: f64,
    /// Coupling steps.
    pub steps: u64,
    /// Internal integrator steps.
    pub substeps: u64,
    /// Rejected internal steps (Dopri5).
    pub rejected: u64,
    /// Sparse products.
    pub matvecs: u64,
    /// Sparse LU factorisations.
    pub factorisations: u64,
    /// Field evaluations.
    pub field_evaluations: u64,
    /// Steps that reused the last field (past the settling horizon).
    pub field_reuses: u64,
    /// Flux closure: transport evaluations served from the last ones (the forward
    /// difference's later point is a later step's own query).
    pub transport_cache_hits: u64,
    /// Whether any evaluation extrapolated in rpm.
    pub extrapolated: bool,
    /// Largest Hotelling T² ratio the field reported.
    pub max_t2_ratio: f64,
    /// Largest fill ratio `N_q / N_max,q` (both materials) of any compartment at any step
    /// start under the capacity closure; 0 without it. Above 1 only by the lag of one step
    /// or in a flooded inlet compartment ([`crate::capacity`]).
    pub max_fill_ratio: f64,
    /// Flux closure: largest continuity defect of the predicted fluxes before the
    /// projection, relative to the nominal feed (0 under the velocity closure).
    pub flux_defect_before: f64,
    /// Flux closure: largest defect after it, same scale: round-off, except in the
    /// projections without outflow (below), where it is what the predicted rise of the bed
    /// asks beyond the feed.
    pub flux_defect_after: f64,
    /// Flux closure: most outlet faces closed in one projection (predicted inflow).
    pub outlets_closed: u64,
    /// Flux closure: projections in which every outlet face came out as an inflow (the
    /// predicted bed rises faster than the feed fills it), so nothing was discharged in
    /// that step ([`crate::flux_closure::ProjectionStats::no_outflow`]).
    pub projections_without_outflow: u64,
    /// Flux closure: most compartments whose total outflow rate one evaluation bounded at
    /// `k_max` ([`crate::flux_closure::FluxClosure::rates`]).
    pub rate_limited: u32,
    /// Flux closure: largest outflow above the bound in one evaluation (particles/s, at
    /// the predicted counts); the steady state keeps the projected flows and those
    /// compartments hold more than predicted.
    pub rate_limited_flux: f64,
    /// Flux closure with `transport_every_s`: the largest estimated error of the rates
    /// interpolated between transport evaluations, relative to the largest rate
    /// ([`crate::flux_closure::FluxClosureParams::transport_every_s`]); 0 without it.
    pub transport_interp_error: f64,
    /// Steps whose rates were interpolated between transport evaluations.
    pub transport_interpolated: u64,
    /// Flux closure with `transport_hold`: the largest change of the held rates from one
    /// interval to the next, as the flux it moves relative to the flux carried
    /// ([`crate::flux_closure::FluxClosureParams::transport_hold`]); 0 without it.
    pub transport_hold_error: f64,
    /// Steps taken from the series of an earlier step (`transport_hold`).
    pub transport_held: u64,
    /// Wall time (s).
    pub wall_s: f64,
}

/// The result of [`crate::simulate`].
#[derive(Debug, Clone)]
pub struct Run {
    /// Records at `t = 0` and every step end.
    pub records: Vec<Record>,
    /// Numerical health.
    pub health: Health,
    /// Residence-time distribution, when a tracer was carried.
    pub rtd: Option<Rtd>,
    /// Final state, species-major: `[s · rows + i]`, rows = compartments, outlet bin,
    /// moment rows.
    pub final_state: Vec<f64>,
    /// Number of compartments.
    pub n_compartments: usize,
}
