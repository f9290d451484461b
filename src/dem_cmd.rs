//! `derom dem ...`: geometry, schedules and ingest.

use clap::Subcommand;

mod geometry_cmd;
mod ingest_cmd;
pub(crate) mod levels_cmd;
mod phases_cmd;
mod stays_cmd;

pub(crate) use ingest_cmd::share;

/// DEM subcommands.
#[derive(Subcommand)]
pub enum DemCmd {
    /// Write ASCII STL files of the blender geometry from documented parameters.
    Geometry(geometry_cmd::GeometryArgs),
    /// Generate an rpm step schedule from a seed, or turn a schedule into a LIGGGHTS include.
    Schedule(geometry_cmd::ScheduleArgs),
    /// Bin LIGGGHTS dumps (campaign manifests) into a dataset.
    Ingest(ingest_cmd::IngestArgs),
    /// Join datasets on the same mesh into one (each campaign keeps its provenance).
    Merge(MergeArgs),
    /// Join the parts of one campaign (run in parts from restarts) into that campaign.
    Join(MergeArgs),
    /// Hold-up per constant-rpm segment of a dataset, and whether it settled.
    Levels(levels_cmd::LevelsArgs),
    /// How long particles stay in each cell over a time window (format version 3 and later).
    Stays(stays_cmd::StaysArgs),
    /// Slow-stay table of the PBM's reservoirs from the stay lengths of settled segments.
    Phases(phases_cmd::PhasesArgs),
}

/// Arguments of `derom dem merge` and `derom dem join`.
#[derive(clap::Args)]
pub struct MergeArgs {
    /// Datasets (`.drds`), in order.
    #[arg(required = true, value_name = "DATASET.drds")]
    pub inputs: Vec<std::path::PathBuf>,
    /// Output dataset (written atomically; may be one of the inputs).
    #[arg(short = 'o', long = "output", value_name = "DATASET.drds")]
    pub output: std::path::PathBuf,
    /// Dataset name (default: the output file's stem).
    #[arg(long)]
    pub name: Option<String>,
}

fn run_merge(a: MergeArgs, join: bool) -> anyhow::Result<()> {
    use anyhow::Context;
    let parts = a
        .inputs
        .iter()
        .map(|p| {
            dem::Dataset::read(p)
                .with_context(|| format!("reading dataset {}", p.display()))
                .map(|d| (d, p.clone()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let name = a.name.clone().unwrap_or_else(|| {
        a.output
            .file_stem()
            .map_or_else(|| "dataset".into(), |s| s.to_string_lossy().into_owned())
    });
    let ds = if join {
        dem::Dataset::join_parts(&name, &parts)?
    } else {
        dem::Dataset::merge(&name, &parts)?
    };
    ds.write(&a.output)?;
    println!(
        "{} {} datasets into {}: {} campaigns, {} samples",
        if join { "joined" } else { "merged" },
        parts.len(),
        a.output.display(),
        ds.campaigns.len(),
        ds.n_samples()
    );
    Ok(())
}

/// Run a DEM subcommand.
pub fn run(cmd: DemCmd) -> anyhow::Result<()> {
    match cmd {
        DemCmd::Geometry(a) => geometry_cmd::run_geometry(a),
        DemCmd::Schedule(a) => geometry_cmd::run_schedule(a),
        DemCmd::Ingest(a) => ingest_cmd::run(a),
        DemCmd::Merge(a) => run_merge(a, false),
        DemCmd::Join(a) => run_merge(a, true),
        DemCmd::Levels(a) => levels_cmd::run(a),
        DemCmd::Stays(a) => stays_cmd::run(a),
        DemCmd::Phases(a) => phases_cmd::run(a),
    }
}
