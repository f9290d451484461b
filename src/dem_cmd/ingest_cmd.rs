//! `derom dem ingest`.

use std::path::PathBuf;

use anyhow::Context;
use rom::dem::binning;
use rom::dem::ingest::{self, IngestOptions, Source};

/// Arguments of `derom dem ingest`.
#[derive(clap::Args)]
pub struct IngestArgs {
    /// Campaign manifests (TOML), one per DEM run; their campaigns form one dataset.
    #[arg(required = true, value_name = "MANIFEST.toml")]
    pub manifests: Vec<PathBuf>,
    /// Output dataset (.drds).
    #[arg(short = 'o', long = "output", value_name = "DATASET.drds")]
    pub output: PathBuf,
    /// Cells NXxNYxNZ (default 4x8x8 for the periodic section, 6x6x6 for the full blender).
    #[arg(long, value_name = "NXxNYxNZ")]
    pub mesh: Option<String>,
    /// Dataset name (default: the output file's stem).
    #[arg(long)]
    pub name: Option<String>,
    /// Eq. 8 threshold: cells with more than this many particles enter the RSD.
    #[arg(long, default_value_t = rom::dataset::DEFAULT_RSD_MIN_PARTICLES)]
    pub rsd_min_particles: u32,
    /// Cells with fewer than this many particles are masked in the state space.
    #[arg(long, default_value_t = rom::dataset::DEFAULT_MASK_MIN_PARTICLES)]
    pub mask_min_particles: u32,
    /// Re-segregate the material labels at every rpm change (y < 0: material 1, else 2), so
    /// that each segment's RSD measures mixing from a segregated start; the materials are
    /// identical, so this is the same as a run reloaded segregated at every change.
    #[arg(long)]
    pub relabel_at_change: bool,
    /// Show a progress bar (dump files read).
    #[arg(long)]
    pub progress: bool,
}

/// Run `derom dem ingest`.
pub fn run(a: IngestArgs) -> anyhow::Result<()> {
    let dims = a
        .mesh
        .as_deref()
        .map(binning::parse_dims)
        .transpose()
        .map_err(one_line)
        .context("--mesh")?;
    let name = a.name.clone().unwrap_or_else(|| {
        a.output
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "dataset".into())
    });
    let sources = a
        .manifests
        .iter()
        .map(|m| Source::open(m))
        .collect::<Result<Vec<_>, _>>()
        .map_err(one_line)?;
    let opts = IngestOptions {
        name,
        mesh_dims: dims,
        rsd_min_particles: a.rsd_min_particles,
        mask_min_particles: a.mask_min_particles,
        relabel_at_change: a.relabel_at_change,
    };
    let total: usize = sources.iter().map(|s| s.dump_files.len()).sum();
    let bar = if a.progress {
        let b = indicatif::ProgressBar::new(total as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} dump files {msg} (eta {eta})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Some(b)
    } else {
        None
    };
    let mut on_progress = |p: &ingest::Progress| {
        if let Some(b) = &bar {
            b.set_position(p.files_done as u64);
            b.set_message(format!(
                "{} t = {:.2} s",
                sources[p.campaign].manifest.name, p.t_s
            ));
        }
    };
    let result = ingest::ingest(&sources, &opts, &mut on_progress);
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let (ds, report) = result.map_err(one_line)?;
    ds.write(&a.output).map_err(one_line)?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    for c in &report.campaigns {
        eprintln!(
            "{}: {} frames read, {} stored ({} before the schedule, {} after, {} duplicate); \
             {} particles binned, {} outside the mesh (at most {} in a frame), {} of other types; \
             outflow {} rows, {} in samples, {} of unknown material, {} exit records",
            c.name,
            c.frames_read,
            c.frames_kept,
            c.skipped_before,
            c.skipped_after,
            c.duplicates,
            c.bins.binned,
            c.bins.outside,
            c.max_outside,
            c.bins.other_type,
            c.outflow_rows,
            c.outflow_in_samples,
            c.outflow_unknown,
            c.exits
        );
    }
    eprintln!(
        "wrote {}: {} samples x {} cells ({}x{}x{}), {} campaigns",
        a.output.display(),
        ds.n_samples(),
        ds.n_cells(),
        ds.mesh.nx,
        ds.mesh.ny,
        ds.mesh.nz,
        ds.campaigns.len()
    );
    Ok(())
}

/// A [`rom::RomError`] as one message: its text already names the file and the cause, so the
/// source chain is not repeated.
fn one_line(e: rom::RomError) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}
