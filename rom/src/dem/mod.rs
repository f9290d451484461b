//! DEM side: blender geometry (STL), rpm schedules, LIGGGHTS dump and outflow readers,
//! binning onto the mesh, and ingest into a [`crate::Dataset`].
pub mod binning;
pub mod dump;
pub mod geometry;
pub mod ingest;
pub mod liggghts;
pub mod outflow;
pub mod schedule;
pub mod transport;
pub mod window;
