//! From LIGGGHTS output to a [`Dataset`]: campaign manifests, streaming ingest of the dumps,
//! outlet counts, particle exit records, and the outlet-stream measures computed from them.
//!
//! # Campaign manifest (TOML)
//! ```toml
//! name = "case1"
//! geometry = "periodic-section"      # or "full-blender"
//! deck = "decks/periodic.in"         # repository-relative, recorded as given
//! deck_sha256 = "3f5a..."
//! schedule = "case1.schedule.toml"   # dem::schedule::Schedule
//! dt_s = 2e-5                        # DEM time step (s)
//! dump = "post/dump_*.liggghts"      # one file, or one file per frame with `*`
//! log = "log.liggghts"
//! outflow = "post/outflow.txt"       # optional: massflow/mesh writeTime file
//! wall_time_s = 3600.0
//! seed = 7                           # optional
//! engine_version = "LIGGGHTS-PUBLIC 3.8.0"
//! command = "liggghts -in decks/periodic.in -var seed 7"
//! notes = "..."                      # optional
//! [parameters]                       # optional, name -> value in SI units
//! radius_m = 0.0015
//! [feed]                             # optional (full blender)
//! rate_per_s = 250.0
//! material1_fraction = 0.5
//! ```
//! Unknown keys are refused. `schedule`, `dump`, `log` and `outflow` are relative to the
//! manifest's folder.
//!
//! # Samples
//! A dump frame is at `t = timestep · dt_s` (s). The frames of each sample window
//! `(t_k − Δ, t_k]`, `t_k = k·Δ` on the grid of [`IngestOptions::sample_interval_s`] (`Δ`,
//! default 0.1 s), are averaged into one sample ([`crate::window`]): its time is that
//! of the window's last frame (`t_k` when the dumps are aligned with the grid), and the
//! number of frames is kept in [`crate::dataset::Averaging`]. With one frame per window
//! (dumps every `Δ`) a sample is that frame, exactly. The rpm, the previous rpm and the
//! time since the last change come from the schedule at the sample's time, the outlet
//! counts are summed over the window's frames; frames before the schedule's first step
//! or after `t_end_s` are read (for the exit bookkeeping and as the start of a transport
//! interval) but not stored.
//!
//! # Transport
//! Between every two consecutive frames the particles are followed by id
//! ([`crate::transport`]); each interval belongs to the window of its end frame (when
//! that frame is stored), so a sample's [`crate::dataset::SampleTransport`] sums the
//! intervals ending in its window. The first frame of a campaign has no interval. A frame whose
//! timestep repeats the previous one is skipped; a timestep that goes backwards is an
//! error. Frames are read one file at a time (a few per-frame files at once in parallel),
//! never all at once. `dt_s` must be the step of the whole run: a deck that changes
//! `timestep` between runs does not have `t = timestep · dt_s`.
//!
//! # Checks
//! Errors: unknown or missing manifest keys, campaigns of different geometries or equal
//! names, no frame inside the schedule (a wrong `dt_s`), a periodic-section dump whose x box
//! is not periodic or not the mesh's [0, 0.04] m, any malformed dump or outflow line.
//! Warnings ([`IngestReport::warnings`]): a deck found (from the working folder or the
//! manifest's folder upward) whose SHA-256 differs from `deck_sha256`, or no deck found; a
//! missing log, or a log whose first line does not contain `engine_version`; dumps ending
//! before the schedule does; particles outside the mesh; outflow times coarser than half
//! the sampling interval.
//!
//! # Outflow
//! With an outflow file, each sample's [`OutletSample`] counts the particles of each
//! material whose outflow time lies in `(t_prev, t]`, `t_prev` the time of the previous frame
//! in the dump files (stored or not; for the first frame, everything up to `t`). A particle's
//! material is its atom type in the dumps, so a particle that entered and left between two
//! frames has no known material: it is counted in [`CampaignReport::outflow_unknown`]
//! instead. Each exit with a known particle also gives an [`ExitRecord`]: entry time = the
//! first frame the particle appears in (so up to one dump interval late), exit time = the
//! outflow time, raised to the entry time where it is earlier (a particle first listed in
//! the frame just after it was counted, or four-digit rounding). LIGGGHTS lists a counted
//! particle until the next neighbour-list build deletes it: such a particle in the frames
//! after its outflow time is the same particle, not a new one.
//!
//! [`OutletSample`]: crate::dataset::OutletSample
//! [`ExitRecord`]: crate::dataset::ExitRecord
// Readers of outside data: no panic may be reachable from a file's content.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use field::DEFAULT_RSD_MIN_PARTICLES;
use rayon::prelude::*;

use crate::binning::{self, BinCounts};
use crate::dataset::{Averaging, Dataset, DEFAULT_MASK_MIN_PARTICLES};
use crate::dump::{DumpReader, Frame};
use crate::error::{DemError, Result};
use crate::transport::IntervalTally;

mod manifest;
mod outlet;
mod stream;

pub use manifest::{Manifest, Source};
pub use outlet::{
    outlet_stream_rsd, outlet_windows, rtd_per_segment, segment_span, stream_rsd_of, OutletWindow,
    SegmentRtd, StreamRsd,
};

use manifest::check_side_files;
use stream::{batches, CampaignRun, Relabel};

/// Default sample interval (s), the seed paper's.
pub const DEFAULT_SAMPLE_INTERVAL_S: f64 = 0.1;

/// Options of [`ingest`].
#[derive(Debug, Clone, PartialEq)]
pub struct IngestOptions {
    /// Dataset name.
    pub name: String,
    /// Cells `[nx, ny, nz]`; `None` takes the geometry's default (4x8x8 or 6x6x6).
    pub mesh_dims: Option<[usize; 3]>,
    /// Eq. 8 threshold stored in the dataset.
    pub rsd_min_particles: u32,
    /// State-space mask threshold stored in the dataset.
    pub mask_min_particles: u32,
    /// Re-segregate the material labels at every rpm change (periodic section).
    pub relabel_at_change: bool,
    /// Sample interval `Δ` (s): the frames of each window `(k·Δ − Δ, k·Δ]` are averaged.
    pub sample_interval_s: f64,
    /// The bed a campaign part starts from ([`BedParticle`]s from the previous part's
    /// [`CampaignReport::bed_at_end`]): those particles keep their entry times instead of
    /// entering at the part's first frame. One campaign only.
    pub initial_bed: Option<Vec<BedParticle>>,
}

/// A particle in the bed at the end of a campaign part, with the time it entered (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BedParticle {
    /// LIGGGHTS atom id.
    pub id: u64,
    /// Atom type (material 1 or 2).
    pub atom_type: u32,
    /// When it first appeared in a frame (s).
    pub entry_s: f64,
}

/// Write a bed as text: a `# id type entry_s` header, then one particle per line.
pub fn write_bed(path: &Path, bed: &[BedParticle]) -> Result<()> {
    use std::fmt::Write as _;
    let mut text = String::from("# id type entry_s\n");
    for b in bed {
        let _ = writeln!(text, "{} {} {:?}", b.id, b.atom_type, b.entry_s);
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| DemError::io(path, e))
}

/// Read a bed written by [`write_bed`].
pub fn read_bed(path: &Path) -> Result<Vec<BedParticle>> {
    let text = std::fs::read_to_string(path).map_err(|e| DemError::io(path, e))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |what: &str| DemError::format(path, format!("line {}", i + 1), what.to_string());
        let mut f = line.split_whitespace();
        let (Some(id), Some(ty), Some(t), None) = (f.next(), f.next(), f.next(), f.next()) else {
            return Err(bad("expected: id type entry_s"));
        };
        let entry_s: f64 = t.parse().map_err(|_| bad("entry_s is not a number"))?;
        if !entry_s.is_finite() {
            return Err(bad("entry_s is not finite"));
        }
        out.push(BedParticle {
            id: id
                .parse()
                .map_err(|_| bad("id is not an unsigned integer"))?,
            atom_type: ty
                .parse()
                .map_err(|_| bad("type is not an unsigned integer"))?,
            entry_s,
        });
    }
    Ok(out)
}

impl IngestOptions {
    /// Defaults for a dataset called `name`.
    pub fn new(name: impl Into<String>) -> IngestOptions {
        IngestOptions {
            name: name.into(),
            mesh_dims: None,
            rsd_min_particles: DEFAULT_RSD_MIN_PARTICLES,
            mask_min_particles: DEFAULT_MASK_MIN_PARTICLES,
            relabel_at_change: false,
            sample_interval_s: DEFAULT_SAMPLE_INTERVAL_S,
            initial_bed: None,
        }
    }
}

/// Where an ingest is, reported after every dump file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Dump files finished, over all campaigns.
    pub files_done: usize,
    /// Dump files in all campaigns.
    pub files_total: usize,
    /// Campaign being read (index).
    pub campaign: usize,
    /// Simulated time of the last frame read (s).
    pub t_s: f64,
}

/// Accounting of one campaign's ingest.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CampaignReport {
    /// Campaign name.
    pub name: String,
    /// Frames read from the dumps.
    pub frames_read: u64,
    /// Frames stored as samples.
    pub frames_kept: u64,
    /// Frames before the schedule's first step.
    pub skipped_before: u64,
    /// Frames after the schedule's end.
    pub skipped_after: u64,
    /// Frames repeating the previous timestep.
    pub duplicates: u64,
    /// Particle accounting summed over the stored frames.
    pub bins: BinCounts,
    /// Most particles outside the mesh in one stored frame.
    pub max_outside: u64,
    /// Largest particle count of a frame.
    pub max_particles: u64,
    /// Rows of the outflow file.
    pub outflow_rows: u64,
    /// Outflow rows counted in a stored sample's [`OutletSample`](crate::dataset::OutletSample).
    pub outflow_in_samples: u64,
    /// Outflow rows whose particle never appeared in a frame (material unknown).
    pub outflow_unknown: u64,
    /// Exit records written.
    pub exits: u64,
    /// Exit records whose exit time was raised to the entry time.
    pub exits_clamped: u64,
    /// Samples stored (windows holding at least one stored frame).
    pub samples: u64,
    /// Most frames averaged into one sample.
    pub max_frames_per_sample: u32,
    /// How the transport counts' exits and entries came about.
    pub transport: IntervalTally,
    /// Moves between distinct cells, and those between cells not sharing a face.
    pub moves: [u64; 2],
    /// The particles still in the bed after the last frame, by id, with their entry times:
    /// the next part's [`IngestOptions::initial_bed`].
    pub bed_at_end: Vec<BedParticle>,
}

/// Accounting of a whole ingest.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct IngestReport {
    /// One per campaign.
    pub campaigns: Vec<CampaignReport>,
    /// Things worth a look that did not stop the ingest.
    pub warnings: Vec<String>,
}

/// Read manifests and ingest them into one dataset (see [`ingest`]).
pub fn ingest_manifests(
    manifests: &[PathBuf],
    opts: &IngestOptions,
) -> Result<(Dataset, IngestReport)> {
    let sources = manifests
        .iter()
        .map(|m| Source::open(m))
        .collect::<Result<Vec<_>>>()?;
    ingest(&sources, opts, &mut |_| {})
}

/// Ingest campaigns into one dataset: campaigns in the given order, all on the preset mesh
/// of their (common) geometry. `progress` is called after every dump file.
pub fn ingest(
    sources: &[Source],
    opts: &IngestOptions,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(Dataset, IngestReport)> {
    let Some(first) = sources.first() else {
        return Err(DemError::InvalidParameter {
            name: "manifests",
            msg: "need at least one campaign manifest".into(),
        });
    };
    if opts.initial_bed.is_some() && sources.len() > 1 {
        return Err(DemError::InvalidParameter {
            name: "initial_bed",
            msg: format!(
                "a starting bed belongs to one campaign part; {} manifests given",
                sources.len()
            ),
        });
    }
    let geometry = first.manifest.geometry.clone();
    for s in sources {
        if s.manifest.geometry != geometry {
            return Err(DemError::format(
                &s.manifest_path,
                "geometry",
                format!(
                    "{:?} differs from {:?} of {}: one dataset holds one geometry",
                    s.manifest.geometry,
                    geometry,
                    first.manifest_path.display()
                ),
            ));
        }
    }
    let mut names = HashSet::new();
    for s in sources {
        if !names.insert(s.manifest.name.clone()) {
            return Err(DemError::format(
                &s.manifest_path,
                "name",
                format!("campaign name {:?} used twice", s.manifest.name),
            ));
        }
    }
    let mesh = binning::preset_mesh(&geometry, opts.mesh_dims)?;
    if !(opts.sample_interval_s.is_finite() && opts.sample_interval_s > 0.0) {
        return Err(DemError::InvalidParameter {
            name: "sample_interval_s",
            msg: format!("{}: must be finite and > 0", opts.sample_interval_s),
        });
    }
    let files_total: usize = sources.iter().map(|s| s.dump_files.len()).sum();
    let mut ds = Dataset {
        name: opts.name.clone(),
        mesh,
        sample_interval_s: 1.0,
        rsd_min_particles: opts.rsd_min_particles,
        mask_min_particles: opts.mask_min_particles,
        campaigns: Vec::new(),
        samples: Vec::new(),
        cells: Vec::new(),
        exits: Vec::new(),
        averaging: Some(Averaging::default()),
        transport: Some(Vec::new()),
    };
    let mut report = IngestReport::default();
    let mut files_done = 0usize;
    for (ci, src) in sources.iter().enumerate() {
        check_side_files(src, &mut report.warnings);
        let ci32 = u32::try_from(ci).map_err(|_| DemError::InvalidParameter {
            name: "manifests",
            msg: "too many campaigns".into(),
        })?;
        let mut run = CampaignRun::new(src, ci32, &ds.mesh, opts.sample_interval_s)?;
        run.relabel = opts.relabel_at_change.then(Relabel::default);
        if let Some(bed) = &opts.initial_bed {
            run.start_from_bed(bed);
        }
        for batch in batches(&src.dump_files) {
            if let [only] = batch.as_slice() {
                let mut r = DumpReader::open(only)?;
                while let Some(f) = r.next_frame()? {
                    run.frame(f, only, &mut ds)?;
                }
            } else {
                let parsed: Vec<Result<Vec<Frame>>> = batch
                    .par_iter()
                    .map(|p| DumpReader::open(p)?.collect::<Result<Vec<Frame>>>())
                    .collect();
                for (p, frames) in batch.iter().zip(parsed) {
                    for f in frames? {
                        run.frame(f, p, &mut ds)?;
                    }
                }
            }
            files_done += batch.len();
            progress(&Progress {
                files_done,
                files_total,
                campaign: ci,
                t_s: run.t_prev.unwrap_or(0.0),
            });
        }
        let last_outflow_s = run.last_outflow_s;
        let (campaign, rep) = run.finish(&mut ds);
        if let Some(w) = resolution_warning(src, last_outflow_s, &ds, ci32) {
            report.warnings.push(w);
        }
        let mp = src.manifest_path.display();
        if rep.frames_kept == 0 {
            return Err(DemError::format(
                &src.manifest_path,
                "dump",
                format!(
                    "none of the {} frames lies in the schedule's [{}, {}] s at dt_s = {} s",
                    rep.frames_read,
                    src.schedule.steps.first().map_or(f64::NAN, |s| s.t_s),
                    src.schedule.t_end_s,
                    src.manifest.dt_s
                ),
            ));
        }
        let last_t = ds.samples.last().map_or(0.0, |s| s.t_s);
        if rep.skipped_after == 0 && last_t < src.schedule.t_end_s - 1.5 * nominal_step(&ds, ci32) {
            report.warnings.push(format!(
                "{mp}: the dumps end at t = {last_t} s, before the schedule's end {} s",
                src.schedule.t_end_s
            ));
        }
        if rep.bins.outside > 0 {
            report.warnings.push(format!(
                "{mp}: {} particle positions over the stored frames were outside the mesh \
                 (at most {} in one frame)",
                rep.bins.outside, rep.max_outside
            ));
        }
        ds.campaigns.push(campaign);
        report.campaigns.push(rep);
    }
    ds.sample_interval_s = nominal_interval(&ds).ok_or_else(|| {
        DemError::format(
            &first.manifest_path,
            "dump",
            "need at least two stored frames in one campaign to know the sampling interval",
        )
    })?;
    ds.validate(Path::new(&opts.name))?;
    Ok((ds, report))
}

/// Median spacing of the samples of one campaign (s); 0 with fewer than two.
fn nominal_step(ds: &Dataset, campaign: u32) -> f64 {
    let t: Vec<f64> = ds
        .samples
        .iter()
        .filter(|s| s.campaign == campaign)
        .map(|s| s.t_s)
        .collect();
    let mut d: Vec<f64> = t.iter().zip(t.iter().skip(1)).map(|(a, b)| b - a).collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied().unwrap_or(0.0)
}

/// Median spacing of consecutive samples within campaigns (s).
fn nominal_interval(ds: &Dataset) -> Option<f64> {
    let mut d: Vec<f64> = ds
        .samples
        .iter()
        .zip(ds.samples.iter().skip(1))
        .filter(|(a, b)| a.campaign == b.campaign)
        .map(|(a, b)| b.t_s - a.t_s)
        .filter(|x| *x > 0.0)
        .collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied()
}

/// A warning when the four significant digits of the outflow times are coarser than half
/// the campaign's sampling interval, so that outlet counts near sample boundaries can land
/// in the neighbouring sample.
fn resolution_warning(
    src: &Source,
    last_outflow_s: Option<f64>,
    ds: &Dataset,
    campaign: u32,
) -> Option<String> {
    let t = last_outflow_s.filter(|t| *t > 0.0)?;
    // `%4.4g`: resolution 10^(floor(log10 t) − 3).
    let res = 10f64.powf(t.log10().floor() - 3.0);
    let interval = nominal_step(ds, campaign);
    (interval > 0.0 && res > 0.5 * interval).then(|| {
        format!(
            "{}: outflow times carry four significant digits ({res} s at {t} s, samples {interval} s apart): \
             outlet counts near sample boundaries are approximate",
            src.outflow.as_deref().unwrap_or(Path::new("outflow")).display()
        )
    })
}

#[cfg(test)]
// Parsed values are compared exactly: the text "0.04" must parse to the f64 0.04.
#[allow(clippy::float_cmp)]
mod tests;
