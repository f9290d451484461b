//! `derom dem ingest`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use dem::binning;
use dem::ingest::{self, IngestOptions, Source};
use sha2::{Digest, Sha256};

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
    #[arg(long, default_value_t = field::DEFAULT_RSD_MIN_PARTICLES)]
    pub rsd_min_particles: u32,
    /// Cells with fewer than this many particles are masked in the state space.
    #[arg(long, default_value_t = dem::dataset::DEFAULT_MASK_MIN_PARTICLES)]
    pub mask_min_particles: u32,
    /// Re-segregate the material labels at every rpm change (y < 0: material 1, else 2), so
    /// that each segment's RSD measures mixing from a segregated start; the materials are
    /// identical, so this is the same as a run reloaded segregated at every change.
    #[arg(long)]
    pub relabel_at_change: bool,
    /// Sample interval (s): the dump frames of each window `(t_k - Δ, t_k]`, `t_k` on the
    /// Δ grid, are averaged into one sample (the seed paper's 0.1 s).
    #[arg(long, default_value_t = ingest::DEFAULT_SAMPLE_INTERVAL_S, value_name = "SECONDS")]
    pub sample_interval_s: f64,
    /// Show a progress bar (dump files read).
    #[arg(long)]
    pub progress: bool,
    /// The bed this campaign part starts from (a file written by `--bed-out` for the
    /// previous part): its particles keep their entry times. One manifest only.
    #[arg(long, value_name = "FILE")]
    pub bed_in: Option<PathBuf>,
    /// Write the particles still in the bed after the last frame, with their entry times
    /// (`# id type entry_s`), for the next part's `--bed-in`. One manifest only.
    #[arg(long, value_name = "FILE")]
    pub bed_out: Option<PathBuf>,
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
    if !(a.sample_interval_s.is_finite() && a.sample_interval_s > 0.0) {
        anyhow::bail!(
            "--sample-interval-s {}: must be a finite number of seconds > 0",
            a.sample_interval_s
        );
    }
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
    if (a.bed_in.is_some() || a.bed_out.is_some()) && sources.len() > 1 {
        anyhow::bail!(
            "--bed-in / --bed-out: a bed belongs to one campaign part, {} manifests given",
            sources.len()
        );
    }
    let initial_bed = match &a.bed_in {
        Some(p) => Some(ingest::read_bed(p).map_err(one_line)?),
        None => None,
    };
    let opts = IngestOptions {
        name,
        mesh_dims: dims,
        rsd_min_particles: a.rsd_min_particles,
        mask_min_particles: a.mask_min_particles,
        relabel_at_change: a.relabel_at_change,
        sample_interval_s: a.sample_interval_s,
        initial_bed,
    };
    let state = ResumeState::open(&a.output)?;
    let multi = sources.len() > 1;
    let checkpoints: Vec<PathBuf> = sources
        .iter()
        .map(|s| state.checkpoint(s, &opts))
        .collect::<anyhow::Result<_>>()?;
    let resumable: Vec<bool> = checkpoints.iter().map(|c| multi && c.is_file()).collect();
    if state.interrupted {
        let names: Vec<&str> = sources
            .iter()
            .zip(&resumable)
            .filter(|(_, &r)| r)
            .map(|(s, _)| s.manifest.name.as_str())
            .collect();
        if names.is_empty() {
            eprintln!(
                "derom: an earlier ingest into {} was interrupted before it finished a \
                 campaign; starting over",
                a.output.display()
            );
        } else {
            eprintln!(
                "derom: resuming an interrupted ingest into {}: {} of {} campaigns ({}) from \
                 its checkpoints, the rest read again",
                a.output.display(),
                names.len(),
                sources.len(),
                names.join(", ")
            );
        }
    }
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
    // One campaign at a time: with several, each finished campaign is checkpointed, so an
    // interrupted ingest resumes after the last finished one; the dataset is their union.
    let mut parts = Vec::with_capacity(sources.len());
    let mut report = ingest::IngestReport::default();
    let mut files_before = 0usize;
    for ((src, ck), &resume) in sources.iter().zip(&checkpoints).zip(&resumable) {
        if resume {
            let ds = dem::Dataset::read(ck).map_err(one_line)?;
            eprintln!("{}: resumed from {}", src.manifest.name, ck.display());
            parts.push((ds, ck.clone()));
        } else {
            let mut on_progress = |p: &ingest::Progress| {
                if let Some(b) = &bar {
                    b.set_position((files_before + p.files_done) as u64);
                    b.set_message(format!("{} t = {:.2} s", src.manifest.name, p.t_s));
                }
            };
            let result = ingest::ingest(std::slice::from_ref(src), &opts, &mut on_progress);
            let (ds, rep) = match result {
                Ok(r) => r,
                Err(e) => {
                    if let Some(b) = &bar {
                        b.finish_and_clear();
                    }
                    return Err(one_line(e));
                }
            };
            if multi {
                ds.write(ck).map_err(one_line)?;
            }
            report.campaigns.extend(rep.campaigns);
            report.warnings.extend(rep.warnings);
            parts.push((ds, src.manifest_path.clone()));
        }
        files_before += src.dump_files.len();
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let ds = if parts.len() == 1 {
        // One campaign: its dataset is the result (no copy through a merge).
        parts.swap_remove(0).0
    } else {
        dem::Dataset::merge(&opts.name, &parts).map_err(one_line)?
    };
    ds.write(&a.output).map_err(one_line)?;
    if let (Some(p), [c]) = (&a.bed_out, report.campaigns.as_slice()) {
        ingest::write_bed(p, &c.bed_at_end).map_err(one_line)?;
        eprintln!(
            "{}: {} particles in the bed at the end, written to {}",
            c.name,
            c.bed_at_end.len(),
            p.display()
        );
    }
    state.finish();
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
        let t = &c.transport;
        eprintln!(
            "{}: {} samples of up to {} frames; transport over {} frame intervals: {} moves \
             between cells, {} of them between cells not sharing a face ({}); {} exits ({} ids \
             vanished, {} left the mesh), {} entries ({} new ids, {} back in the mesh)",
            c.name,
            c.samples,
            c.max_frames_per_sample,
            t.intervals,
            c.moves[0],
            c.moves[1],
            share(c.moves[1], c.moves[0]),
            t.vanished + t.left_mesh,
            t.vanished,
            t.left_mesh,
            t.new_ids + t.reentered,
            t.new_ids,
            t.reentered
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

/// What an ingest into `output` keeps while it runs: the folder `.NAME.ingest/` beside the
/// output, holding `pid` (the process writing) and, when several campaigns are ingested, one
/// checkpoint dataset per finished campaign, named by a SHA-256 key of everything that
/// campaign's binned data depends on (manifest text and path, schedule, the names, sizes and
/// modification times of its dump, outflow and log files, the binning options and the
/// dataset format version). A checkpoint whose inputs changed has another key and is not
/// used. The folder is removed once the dataset is written; a run that is killed leaves it
/// for the next run, which resumes or says that it starts over.
struct ResumeState {
    dir: PathBuf,
    /// An earlier ingest into this output was interrupted (its process is gone).
    interrupted: bool,
}

impl ResumeState {
    fn open(output: &Path) -> anyhow::Result<ResumeState> {
        let name = output
            .file_name()
            .with_context(|| format!("output {} has no file name", output.display()))?;
        let parent = output
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let dir = parent.join(format!(".{}.ingest", name.to_string_lossy()));
        let pid_file = dir.join("pid");
        let mut interrupted = false;
        if dir.is_dir() {
            let pid = std::fs::read_to_string(&pid_file)
                .ok()
                .and_then(|t| t.trim().parse::<u32>().ok());
            match pid {
                Some(p) if p != std::process::id() && crate::output::pid_alive(p) => {
                    anyhow::bail!(
                        "another derom dem ingest (pid {p}) is writing {}; wait for it, or \
                         remove {} if it is not an ingest",
                        output.display(),
                        dir.display()
                    )
                }
                _ => interrupted = true,
            }
        }
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        // Written whole and renamed into place: a concurrent reader never sees it empty.
        let tmp = dir.join(format!("pid.tmp-{}", std::process::id()));
        std::fs::write(&tmp, std::process::id().to_string())
            .and_then(|()| std::fs::rename(&tmp, &pid_file))
            .with_context(|| format!("cannot write {}", pid_file.display()))?;
        Ok(ResumeState { dir, interrupted })
    }

    /// The checkpoint file of `src` ingested with `opts`.
    fn checkpoint(&self, src: &Source, opts: &IngestOptions) -> anyhow::Result<PathBuf> {
        let mut h = Sha256::new();
        h.update(b"derom-ingest-checkpoint-1\0");
        h.update(dem::dataset::FORMAT_VERSION.to_le_bytes());
        let manifest = std::fs::read(&src.manifest_path)
            .with_context(|| format!("cannot read {}", src.manifest_path.display()))?;
        h.update(&manifest);
        let canon =
            std::fs::canonicalize(&src.manifest_path).unwrap_or_else(|_| src.manifest_path.clone());
        h.update(canon.to_string_lossy().as_bytes());
        h.update(format!("{:?}", src.schedule).as_bytes());
        h.update(
            format!(
                "{:?} {} {} {} {}",
                opts.mesh_dims,
                opts.rsd_min_particles,
                opts.mask_min_particles,
                opts.relabel_at_change,
                opts.sample_interval_s
            )
            .as_bytes(),
        );
        let files = src
            .dump_files
            .iter()
            .chain(&src.outflow)
            .chain(std::iter::once(&src.log));
        for f in files {
            h.update(f.to_string_lossy().as_bytes());
            if let Ok(m) = std::fs::metadata(f) {
                let mtime = m
                    .modified()
                    .ok()
                    .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                    .map_or(0, |d| d.as_nanos());
                h.update(m.len().to_le_bytes());
                h.update(mtime.to_le_bytes());
            }
        }
        let key: String = h.finalize()[..8]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let stem: String = src
            .manifest
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        Ok(self.dir.join(format!("{stem}-{key}.drds")))
    }

    /// The dataset is written: the state is no longer needed.
    fn finish(self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// `part / whole` as a percentage, `n/a` for an empty whole.
pub(crate) fn share(part: u64, whole: u64) -> String {
    if whole == 0 {
        "n/a".into()
    } else {
        format!("{:.2} %", 100.0 * part as f64 / whole as f64)
    }
}

/// A [`dem::DemError`] as one message: its text already names the file and the cause, so the
/// source chain is not repeated.
fn one_line(e: dem::DemError) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}
