//! `derom`: dynamic reduced-order models of powder blenders from DEM data.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod dem_cmd;
mod rom_cmd;

/// Dynamic reduced-order models of powder blenders from stored DEM results.
#[derive(Parser)]
#[command(name = "derom", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// DEM side: geometry, schedules, ingest of LIGGGHTS output.
    Dem {
        #[command(subcommand)]
        cmd: dem_cmd::DemCmd,
    },
    /// Fit a ROM to a dataset and save it.
    Fit(rom_cmd::FitArgs),
    /// Cross-validate the ROM on a dataset (the seed paper's Tables 2-4).
    Validate(rom_cmd::ValidateArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Dem { cmd } => dem_cmd::run(cmd),
        Command::Fit(a) => rom_cmd::run_fit(a),
        Command::Validate(a) => rom_cmd::run_validate(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("derom: {e:#}");
            ExitCode::from(2)
        }
    }
}
