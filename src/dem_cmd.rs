//! `derom dem ...`: geometry, schedules and ingest.

use clap::Subcommand;

mod geometry_cmd;
mod ingest_cmd;
pub(crate) mod levels_cmd;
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
    /// Hold-up per constant-rpm segment of a dataset, and whether it settled.
    Levels(levels_cmd::LevelsArgs),
    /// How long particles stay in each cell over a time window (format version 3).
    Stays(stays_cmd::StaysArgs),
}

/// Arguments of `derom dem merge`.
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

fn run_merge(a: MergeArgs) -> anyhow::Result<()> {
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
    let ds = dem::Dataset::merge(&name, &parts)?;
    ds.write(&a.output)?;
    println!(
        "merged {} datasets into {}: {} campaigns, {} samples",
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
        DemCmd::Merge(a) => run_merge(a),
        DemCmd::Levels(a) => levels_cmd::run(a),
        DemCmd::Stays(a) => stays_cmd::run(a),
    }
}
