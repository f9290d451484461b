//! # dem — from LIGGGHTS output to a binned dataset
//!
//! * blender geometry and its STL meshes ([`geometry`]), rpm schedules in TOML and as
//!   LIGGGHTS includes ([`schedule`], [`liggghts`]);
//! * readers of LIGGGHTS text dumps and outflow files ([`dump`], [`outflow`]);
//! * binning of frames onto the [`field::Mesh`] ([`binning`]), time-averaging of frames
//!   inside a sample window ([`window`]) and counting of particles moving between cells
//!   ([`transport`]);
//! * the streaming ingest of a campaign ([`ingest`]) into a [`Dataset`], and the `.drds`
//!   format it is stored in ([`dataset`]);
//! * the Markov chain of the measured moves, its hold-up and exit ages ([`chain`]);
//! * residence-time statistics of the discharged particles ([`exit_ages`]);
//! * atomic file output ([`io`]), shared by every writer of the workspace;
//! * synthetic datasets for tests and benchmarks, named `synthetic-*` ([`synthetic`]; not
//!   DEM data).
//!
//! Sample inputs `(previous rpm, rpm, time since change)` come from the one history rule,
//! [`field::RpmSchedule::query_at`].
#![warn(missing_docs)]
#![deny(clippy::float_cmp)]

pub mod binning;
pub mod chain;
pub mod dataset;
pub mod dump;
pub mod error;
pub mod exit_ages;
pub mod geometry;
pub mod ingest;
pub mod io;
pub mod liggghts;
pub mod outflow;
pub mod phases;
pub mod schedule;
pub mod synthetic;
pub mod transport;
pub mod window;

pub use dataset::{CellStats, Component, Dataset};
pub use error::{DemError, Result};
