//! `derom`: dynamic reduced-order models of powder blenders from DEM data.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use derom::scenario;

mod bench_cmd;
mod compare_cmd;
mod dem_cmd;
mod export_cmd;
mod info_cmd;
mod output;
mod plot;
mod rom_cmd;
mod rom_source;
mod run_cmd;
mod tradeoff_cmd;
mod validation;
mod vtk;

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
    /// Run a scenario: ROM-driven PBM of the blender over an rpm schedule, with reports and plots.
    Run(run_cmd::RunArgs),
    /// Compare the ROM (and, for the full blender, the PBM) against the stored DEM.
    Compare(compare_cmd::CompareArgs),
    /// Error against run time for a range of retained variance and Kriging settings.
    Tradeoff(tradeoff_cmd::TradeoffArgs),
    /// Export a dataset for other tools (CSV).
    Export(export_cmd::ExportArgs),
    /// What a dataset or model file holds: provenance, mesh, campaigns, segments, size.
    Info(info_cmd::InfoArgs),
    /// Benchmarks on real scenarios (work-precision of the PBM integrators).
    Bench(bench_cmd::BenchArgs),
}

fn main() -> ExitCode {
    // A closed pipe (`derom dem levels D | head`) ends the program quietly, as it does other
    // Unix tools, instead of a panic in `println!`: Rust sets SIGPIPE to ignore at start-up.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Dem { cmd } => dem_cmd::run(cmd),
        Command::Fit(a) => rom_cmd::run_fit(a),
        Command::Validate(a) => rom_cmd::run_validate(a),
        Command::Run(a) => run_cmd::run(a),
        Command::Compare(a) => compare_cmd::run(a),
        Command::Tradeoff(a) => tradeoff_cmd::run(a),
        Command::Export(a) => export_cmd::run(a),
        Command::Info(a) => info_cmd::run(a),
        Command::Bench(a) => bench_cmd::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("derom: {e:#}");
            ExitCode::from(2)
        }
    }
}
