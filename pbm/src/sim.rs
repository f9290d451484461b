//! What a run is made of: the model and numerics settings ([`PbmParams`], with the rate
//! [`Closure`]) and the operating inputs ([`Scenario`]). [`crate::simulation`] runs them.
//!
//! The feed enters the inlet compartments with the shares of [`PbmParams::feed_inlets`]
//! ([`crate::mesh`]); a tracer pulse enters where the feed does. With
//! [`PbmParams::capacity`] the capacity closure ([`crate::capacity`]) gates every rate into
//! a compartment by `g_q = max(0, 1 − N_q/N_max,q)` from the state at the start of each
//! step; the generator is re-gated (one pass over its entries, from the stored base rates)
//! and its caches renewed whenever a factor changes, also on steps that reuse the field.
//!
//! State: particle counts of material 1, material 2 and, only when an RTD is asked for, a
//! passive tracer, in every compartment, plus the outlet bin and (tracer runs) the two
//! exit-time moment rows of [`crate::flux`].

use serde::{Deserialize, Serialize};

use crate::capacity::Capacity;
use crate::flux::FaceVelocity;
use crate::flux_closure::FluxClosureParams;
use crate::integrate::Integrator;
use crate::mesh::{CellSet, CompartmentParams, FeedInlets};
use crate::phases::StayPhases;
use crate::report::ReportRequest;
use crate::schedule::{Feed, RpmSchedule};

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
    /// Slow-stay reservoirs per cell and level ([`crate::phases`]; default `None`).
    pub stay_phases: Option<StayPhases>,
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
            face_velocity: FaceVelocity::Upwind,
            integrator: Integrator::Uniformization,
            dt_s: 0.1,
            allow_extrapolation: false,
            reports: ReportRequest::default(),
            feed_inlets: FeedInlets::Mixed,
            capacity: None,
            closure: Closure::Velocity,
            flux: FluxClosureParams::default(),
            stay_phases: None,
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
