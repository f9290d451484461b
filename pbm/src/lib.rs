//! # pbm — a compartment population-balance model of a continuous blender
//!
//! The blender is cut into compartments (the cells of a box mesh inside the cylindrical
//! housing, [`mesh`]); the state is the number of particles of each material in each
//! compartment (and of a passive tracer when an RTD is asked for). The fluxes between
//! neighbouring compartments come from a velocity field — a reduced-order model of DEM data,
//! or any [`field::VelocityField`] — evaluated at every coupling step for the blade-speed
//! schedule ([`schedule`], [`sim`]). Within a step the field is frozen, so
//!
//! ```text
//! dN/dt = A N + b,    A_qp = k_pq = max(v_pq, 0) / Δx_pq  (p ≠ q),
//!                     A_pp = −Σ_q k_pq − k_out,p,   k_out,p = max(u_x,p, 0) / Δx,
//! ```
//!
//! with `b` the feed into the inlet compartments ([`flux`]), premixed or through side-by-side
//! inlets ([`mesh::FeedInlets`]). An optional capacity closure ([`capacity`]) gates every
//! rate into a compartment by the room it has left, `k_pq → max(0, 1 − N_q/N_max,q) k_pq`,
//! which bounds the hold-up of "trap" compartments that receive and never release. `A` is a Metzler matrix; the
//! default integrator is its exact exponential by uniformization, which keeps counts
//! non-negative and conserves particles to round-off at any step size ([`integrate`]).
//! Reports: hold-up, outlet flow and composition, outlet RSD (Eq. 8 of Rogers et al. 2014)
//! and its moving-window form ([`report`]), RTD, Péclet number and variance reduction
//! ([`rtd`]).
//!
//! ```
//! use pbm::prelude::*;
//! // Three tanks in series, 1 s each at 100 rpm; a tracer pulse at t = 0.
//! let mut field = TestField::line(3, 0.3).with_axial(1e-3);
//! let mut params = PbmParams::default();
//! params.reports.tracer = Some(TracerPulse { t_s: 0.0, particles: 1.0 });
//! let scenario = Scenario {
//!     schedule: RpmSchedule::constant(100.0)?,
//!     feed: Feed::constant(0.0, 0.5),
//!     t_end_s: 60.0,
//!     initial_per_compartment: [0.0; 2],
//! };
//! let run = simulate(&mut field, &params, &scenario)?;
//! let rtd = run.rtd.unwrap();
//! assert!((rtd.mean_s - 3.0).abs() < 1e-9);      // Erlang: τ = N τ_i
//! assert!((rtd.variance_s2 - 3.0).abs() < 1e-9); // σ² = N τ_i²
//! # Ok::<(), pbm::PbmError>(())
//! ```
//!
//! # References
//! A. U. Rogers, A. Hashemi, M. G. Ierapetritou (2014), AIChE J. 60, 3184 (Eq. 8, RSD);
//! M. Sen, R. Ramachandran (2013), AIChE J. 59, 3198 (hybrid PBM–DEM of a blender);
//! A. Jensen (1953), Skand. Aktuarietidskr. 36, 87 (uniformization).
#![warn(missing_docs)]
#![deny(clippy::float_cmp)]

pub mod capacity;
pub mod error;
pub mod flux;
pub mod flux_closure;
pub mod integrate;
pub mod mesh;
pub mod phases;
pub mod precision;
pub mod report;
pub mod rtd;
pub mod run;
pub mod schedule;
pub mod sim;
pub mod simulation;
pub mod test_field;

pub use capacity::Capacity;
pub use error::{PbmError, Result};
pub use integrate::Integrator;
pub use mesh::FeedInlets;
pub use report::{Record, ReportRequest, TracerPulse};
pub use rtd::Rtd;
pub use run::{Health, Run};
pub use sim::{Closure, PbmParams, Scenario};
pub use simulation::{planned_steps, simulate, Observer, Simulation};

/// The names most runs need.
pub mod prelude {
    pub use crate::capacity::Capacity;
    pub use crate::flux::FaceVelocity;
    pub use crate::integrate::Integrator;
    pub use crate::mesh::{CompartmentParams, FeedInlets};
    pub use crate::report::{ReportRequest, TracerPulse};
    pub use crate::schedule::{Feed, FeedFraction, FeedRate, RpmPoint, RpmSchedule};
    pub use crate::sim::{PbmParams, Scenario};
    pub use crate::simulation::{simulate, Observer, Simulation};
    pub use crate::test_field::TestField;
}
