//! `derom dem ...`: geometry, schedules and ingest.

use clap::Subcommand;

/// DEM subcommands.
#[derive(Subcommand)]
pub enum DemCmd {}

/// Run a DEM subcommand.
pub fn run(cmd: DemCmd) -> anyhow::Result<()> {
    match cmd {}
}
