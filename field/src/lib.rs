//! # field — what the DEM data, the ROM and the PBM share
//!
//! * [`Mesh`]: the regular box mesh (DEM bins, ROM cells, PBM compartments);
//! * [`RpmSchedule`] and its one history rule [`RpmSchedule::query_at`], which turns a
//!   blade-speed schedule into the inputs `(previous rpm, rpm, time since the change)` of
//!   Rogers et al. (2014) for training samples and for queries alike;
//! * [`VelocityField`]: the interface a field source (the ROM, a test field) offers the PBM;
//! * [`rsd()`]: Eq. 8, the relative standard deviation of a composition;
//! * [`noise::normal`]: a seeded, counter-based standard normal stream;
//! * [`kernels::dot`]: the dot product of the ROM's and the PBM's inner loops.
//!
//! It depends on nothing of the DEM readers, the ROM or the PBM.
#![warn(missing_docs)]
#![deny(clippy::float_cmp)]

pub mod error;
pub mod kernels;
pub mod mesh;
pub mod noise;
pub mod rsd;
pub mod schedule;
pub mod source;

pub use error::{FieldError, Result};
pub use mesh::Mesh;
pub use rsd::{rsd, DEFAULT_RSD_MIN_PARTICLES};
pub use schedule::{RpmPoint, RpmSchedule};
pub use source::{FieldStatus, Query, VelocityField};
