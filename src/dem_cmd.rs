//! `derom dem ...`: geometry, schedules and ingest.

use clap::Subcommand;

mod geometry_cmd;
mod ingest_cmd;

/// DEM subcommands.
#[derive(Subcommand)]
pub enum DemCmd {
    /// Write ASCII STL files of the blender geometry from documented parameters.
    Geometry(geometry_cmd::GeometryArgs),
    /// Generate an rpm step schedule from a seed, or turn a schedule into a LIGGGHTS include.
    Schedule(geometry_cmd::ScheduleArgs),
    /// Bin LIGGGHTS dumps (campaign manifests) into a dataset.
    Ingest(ingest_cmd::IngestArgs),
}

/// Run a DEM subcommand.
pub fn run(cmd: DemCmd) -> anyhow::Result<()> {
    match cmd {
        DemCmd::Geometry(a) => geometry_cmd::run_geometry(a),
        DemCmd::Schedule(a) => geometry_cmd::run_schedule(a),
        DemCmd::Ingest(a) => ingest_cmd::run(a),
    }
}
