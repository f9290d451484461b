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

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

use field::{Mesh, Query, DEFAULT_RSD_MIN_PARTICLES};
use rayon::prelude::*;
use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::binning::{self, BinCounts};
use crate::dataset::{
    Averaging, Campaign, CellStats, Dataset, ExitRecord, Feed, OutletSample, Provenance,
    SampleMeta, DEFAULT_MASK_MIN_PARTICLES,
};
use crate::dump::{dump_files, DumpReader, Frame};
use crate::error::{DemError, Result};
use crate::outflow::{read_outflow, OutflowRecord};
use crate::schedule::Schedule;
use crate::transport::{FrameCells, IntervalTally, WindowTransport};
use crate::window;

/// One campaign manifest, as written next to a DEM run.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Campaign name.
    pub name: String,
    /// `periodic-section` or `full-blender`.
    pub geometry: String,
    /// Deck file, repository-relative.
    pub deck: String,
    /// SHA-256 of the deck (hex).
    pub deck_sha256: String,
    /// Schedule TOML, relative to the manifest's folder.
    pub schedule: PathBuf,
    /// DEM time step (s).
    pub dt_s: f64,
    /// Dump file or `*` pattern, relative to the manifest's folder.
    pub dump: String,
    /// LIGGGHTS log, relative to the manifest's folder.
    pub log: PathBuf,
    /// `massflow/mesh` writeTime file, relative to the manifest's folder.
    #[serde(default)]
    pub outflow: Option<PathBuf>,
    /// Wall time of the run (s).
    pub wall_time_s: f64,
    /// Seed of the schedule and insertion.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Engine version as printed by the engine.
    pub engine_version: String,
    /// Command line of the run.
    pub command: String,
    /// Free text.
    #[serde(default)]
    pub notes: String,
    /// Geometry and material parameters (SI).
    #[serde(default)]
    pub parameters: BTreeMap<String, f64>,
    /// Continuous feed.
    #[serde(default)]
    pub feed: Option<Feed>,
}

impl Manifest {
    /// Parse and check manifest text; `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Manifest> {
        let m: Manifest = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|sp| text.bytes().take(sp.start).filter(|&b| b == b'\n').count() + 1);
            let field = line.map_or_else(|| "manifest".to_string(), |l| format!("line {l}"));
            DemError::format(path, field, e.message().trim().replace('\n', " "))
        })?;
        let bad = |field: &str, msg: &str| Err(DemError::format(path, field, msg));
        if m.name.trim().is_empty() {
            return bad("name", "must not be empty");
        }
        if binning::default_dims(&m.geometry).is_none() {
            return bad(
                "geometry",
                "expected \"periodic-section\" or \"full-blender\"",
            );
        }
        if !(m.dt_s.is_finite() && m.dt_s > 0.0) {
            return bad("dt_s", "must be finite and > 0");
        }
        if !(m.wall_time_s.is_finite() && m.wall_time_s >= 0.0) {
            return bad("wall_time_s", "must be finite and >= 0");
        }
        if let Some((k, _)) = m.parameters.iter().find(|(_, v)| !v.is_finite()) {
            return bad(&format!("parameters.{k}"), "must be finite");
        }
        if let Some(f) = &m.feed {
            if !(f.rate_per_s.is_finite() && f.rate_per_s >= 0.0) {
                return bad("feed.rate_per_s", "must be finite and >= 0");
            }
            if !(0.0..=1.0).contains(&f.material1_fraction) {
                return bad("feed.material1_fraction", "must be in [0, 1]");
            }
        }
        if m.dump.trim().is_empty() {
            return bad("dump", "must not be empty");
        }
        Ok(m)
    }

    /// Read and check a manifest file.
    pub fn read(path: &Path) -> Result<Manifest> {
        let text = std::fs::read_to_string(path).map_err(|e| DemError::io(path, e))?;
        Self::from_toml(&text, path)
    }
}

/// A manifest with its files located: what [`ingest`] reads.
#[derive(Debug, Clone)]
pub struct Source {
    /// The manifest file.
    pub manifest_path: PathBuf,
    /// Its content.
    pub manifest: Manifest,
    /// The schedule it names.
    pub schedule: Schedule,
    /// Dump files in timestep order.
    pub dump_files: Vec<PathBuf>,
    /// The outflow file, if any.
    pub outflow: Option<PathBuf>,
    /// The log file.
    pub log: PathBuf,
}

impl Source {
    /// Read a manifest and locate its schedule, dumps and outflow file.
    pub fn open(manifest_path: &Path) -> Result<Source> {
        let manifest = Manifest::read(manifest_path)?;
        let dir = manifest_path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let schedule = Schedule::read(&dir.join(&manifest.schedule))?;
        let dump_files = dump_files(&dir.join(&manifest.dump))?;
        Ok(Source {
            outflow: manifest.outflow.as_ref().map(|o| dir.join(o)),
            log: dir.join(&manifest.log),
            manifest_path: manifest_path.to_path_buf(),
            manifest,
            schedule,
            dump_files,
        })
    }
}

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
    /// Outflow rows counted in a stored sample's [`OutletSample`].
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

/// Most files parsed in parallel at once, and their size limit (bytes on disk).
const BATCH_BYTES: u64 = 64 << 20;

/// Group files for parallel parsing: consecutive small files, a large one alone.
fn batches(files: &[PathBuf]) -> Vec<Vec<PathBuf>> {
    let max_n = 2 * rayon::current_num_threads().max(1);
    let mut out: Vec<Vec<PathBuf>> = Vec::new();
    let mut cur: Vec<PathBuf> = Vec::new();
    let mut bytes = 0u64;
    for f in files {
        let len = std::fs::metadata(f).map(|m| m.len()).unwrap_or(u64::MAX);
        // gzip files can expand tenfold; count them so.
        let len = if f.extension().is_some_and(|e| e == "gz") {
            len.saturating_mul(10)
        } else {
            len
        };
        if len > BATCH_BYTES {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
                bytes = 0;
            }
            out.push(vec![f.clone()]);
            continue;
        }
        if cur.len() >= max_n || bytes + len > BATCH_BYTES {
            out.push(std::mem::take(&mut cur));
            bytes = 0;
        }
        bytes += len;
        cur.push(f.clone());
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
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

/// Warnings about the deck hash, the log and the engine version; nothing here is fatal.
fn check_side_files(src: &Source, warnings: &mut Vec<String>) {
    let m = &src.manifest;
    let mp = src.manifest_path.display();
    if !src.log.is_file() {
        warnings.push(format!("{mp}: log {} not found", src.log.display()));
    } else if let Ok(text) = read_head(&src.log, 4096) {
        let first = text.lines().next().unwrap_or("");
        if !first.contains(m.engine_version.trim()) {
            warnings.push(format!(
                "{mp}: engine_version {:?} not found in the log's first line {:?}",
                m.engine_version, first
            ));
        }
    }
    // The deck is repository-relative: look for it from the working folder and from the
    // manifest's folder upward.
    let mut starts = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        starts.push(cwd);
    }
    let mdir = src
        .manifest_path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    starts.push(std::fs::canonicalize(&mdir).unwrap_or(mdir));
    let found = starts
        .iter()
        .flat_map(|s| s.ancestors())
        .map(|a| a.join(&m.deck))
        .find(|p| p.is_file());
    match found {
        None => warnings.push(format!(
            "{mp}: deck {:?} not found from the working folder or the manifest's folder \
             upward; hash not checked",
            m.deck
        )),
        Some(p) => match std::fs::read(&p) {
            Ok(bytes) => {
                let h = Sha256::digest(&bytes);
                let hex: String = h.iter().map(|b| format!("{b:02x}")).collect();
                if !hex.eq_ignore_ascii_case(m.deck_sha256.trim()) {
                    warnings.push(format!(
                        "{mp}: deck {} has SHA-256 {hex}, the manifest records {}",
                        p.display(),
                        m.deck_sha256
                    ));
                }
            }
            Err(e) => warnings.push(format!("{mp}: cannot read deck {}: {e}", p.display())),
        },
    }
}

fn read_head(path: &Path, n: u64) -> std::io::Result<String> {
    use std::io::Read;
    let mut s = Vec::new();
    std::fs::File::open(path)?.take(n).read_to_end(&mut s)?;
    Ok(String::from_utf8_lossy(&s).into_owned())
}

/// State of one campaign while its frames stream by.
struct CampaignRun<'a> {
    src: &'a Source,
    campaign: u32,
    periodic_lo_hi: Option<(f64, f64)>,
    outflow: Option<Vec<OutflowRecord>>,
    next_event: usize,
    /// id → (atom type, first time seen) of particles that have not left.
    alive: HashMap<u64, (u32, f64)>,
    /// ids that left but may still be listed until LIGGGHTS deletes them.
    lingering: HashSet<u64>,
    last_timestep: Option<(u64, PathBuf)>,
    t_prev: Option<f64>,
    exits: Vec<ExitRecord>,
    rep: CampaignReport,
    /// Latest outflow time (s).
    last_outflow_s: Option<f64>,
    /// Material labels re-segregated at every rpm change, if asked.
    relabel: Option<Relabel>,
    /// Sample interval (s).
    interval_s: f64,
    /// Cells of the previous frame read, and its time (s).
    prev_cells: Option<(f64, FrameCells)>,
    /// The sample window being filled.
    pending: Option<Pending>,
}

/// A sample window being filled: its stored frames so far.
struct Pending {
    /// Window index.
    k: u64,
    /// Inputs at the latest frame, outlet counts summed.
    meta: SampleMeta,
    /// Per-frame cell statistics.
    frames: Vec<Vec<CellStats>>,
    /// Transport of the intervals ending in the window.
    transport: WindowTransport,
}

/// Re-segregated material labels: at the first stored frame of every schedule step, each
/// particle is labelled material 1 if `y < 0` and material 2 otherwise, and keeps that
/// label until the next step. The two DEM materials have identical properties, so labels
/// do not affect the trajectories: this is exactly a run reloaded segregated side by side
/// at every rpm change, and the RSD of each segment measures mixing from a segregated start
/// at that rpm instead of the sampling noise of an already mixed bed.
#[derive(Debug, Default)]
struct Relabel {
    step: Option<usize>,
    labels: HashMap<u64, u32>,
}

impl<'a> CampaignRun<'a> {
    fn new(
        src: &'a Source,
        campaign: u32,
        mesh: &Mesh,
        interval_s: f64,
    ) -> Result<CampaignRun<'a>> {
        let outflow = match &src.outflow {
            Some(p) => {
                let mut rows = read_outflow(p)?;
                rows.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
                Some(rows)
            }
            None => None,
        };
        let last_outflow_s = outflow.as_ref().and_then(|r| r.last()).map(|r| r.time_s);
        Ok(CampaignRun {
            src,
            campaign,
            periodic_lo_hi: mesh.periodic_x.then_some((mesh.lo[0], mesh.hi[0])),
            outflow,
            next_event: 0,
            alive: HashMap::new(),
            lingering: HashSet::new(),
            last_timestep: None,
            t_prev: None,
            exits: Vec::new(),
            rep: CampaignReport {
                name: src.manifest.name.clone(),
                ..CampaignReport::default()
            },
            last_outflow_s,
            relabel: None,
            interval_s,
            prev_cells: None,
            pending: None,
        })
    }

    /// Outflow rows with time in `(t_prev, t]` (all up to `t` when `t` is `None` = the end):
    /// returns the counts per material.
    fn take_exits(&mut self, t: Option<f64>) -> [u32; 2] {
        let mut count = [0u32; 2];
        let Some(rows) = &self.outflow else {
            return count;
        };
        while let Some(r) = rows.get(self.next_event) {
            if t.is_some_and(|t| r.time_s > t) {
                break;
            }
            self.next_event += 1;
            match self.alive.remove(&r.id) {
                Some((ty, entry)) => {
                    self.lingering.insert(r.id);
                    let slot = match ty {
                        1 => Some(&mut count[0]),
                        2 => Some(&mut count[1]),
                        _ => None,
                    };
                    if let Some(n) = slot {
                        *n += 1;
                        let exit_s = if r.time_s < entry {
                            self.rep.exits_clamped += 1;
                            entry
                        } else {
                            r.time_s
                        };
                        self.exits.push(ExitRecord {
                            entry_s: entry,
                            exit_s,
                            material: ty,
                            campaign: self.campaign,
                        });
                    }
                }
                None => {
                    self.lingering.insert(r.id);
                    self.rep.outflow_unknown += 1;
                }
            }
        }
        count
    }

    fn frame(&mut self, f: Frame, file: &Path, ds: &mut Dataset) -> Result<()> {
        let m = &self.src.manifest;
        if let Some((last, last_file)) = &self.last_timestep {
            if f.timestep == *last {
                self.rep.duplicates += 1;
                return Ok(());
            }
            if f.timestep < *last {
                return Err(DemError::format(
                    file,
                    format!("timestep {}", f.timestep),
                    format!(
                        "comes after timestep {last} of {}: frames out of order",
                        last_file.display()
                    ),
                ));
            }
        }
        self.last_timestep = Some((f.timestep, file.to_path_buf()));
        self.rep.frames_read += 1;
        self.rep.max_particles = self.rep.max_particles.max(f.particles.len() as u64);
        let t = f.timestep as f64 * m.dt_s;
        let cells_now = FrameCells::new(&ds.mesh, &f.particles, file, f.timestep)?;
        let prev_cells = self.prev_cells.replace((t, cells_now));
        // Particles of this frame enter unless they already left (LIGGGHTS lists a counted
        // particle until the next neighbour-list build deletes it); then this interval's
        // outflow leaves. A particle that left just before its first frame is thus known.
        for p in &f.particles {
            if !self.lingering.contains(&p.id) {
                self.alive.entry(p.id).or_insert((p.atom_type, t));
            }
        }
        let out = self.take_exits(Some(t));
        let present: HashSet<u64> = f.particles.iter().map(|p| p.id).collect();
        self.lingering.retain(|id| present.contains(id));
        self.t_prev = Some(t);
        // Schedule window, with a tolerance of a thousandth of a time step.
        let sched = &self.src.schedule;
        let eps = 1e-3 * m.dt_s;
        let Some(first_step) = sched.steps.first() else {
            return Err(DemError::format(
                &self.src.manifest_path,
                "schedule",
                "a schedule needs at least one step",
            ));
        };
        if t < first_step.t_s - eps {
            self.rep.skipped_before += 1;
            return Ok(());
        }
        if t > sched.t_end_s + eps {
            self.rep.skipped_after += 1;
            return Ok(());
        }
        if let Some((lo, hi)) = self.periodic_lo_hi {
            let tol = 1e-9 * (hi - lo);
            if !f.bounds.periodic(0)
                || (f.bounds.lo[0] - lo).abs() > tol
                || (f.bounds.hi[0] - hi).abs() > tol
            {
                return Err(DemError::format(
                    file,
                    format!("timestep {} BOX BOUNDS", f.timestep),
                    format!(
                        "x is [{}, {}] ({}), the periodic mesh needs a periodic x box [{lo}, {hi}]",
                        f.bounds.lo[0], f.bounds.hi[0], f.bounds.flags[0]
                    ),
                ));
            }
        }
        let tl = t + eps;
        let k = sched.step_index(tl);
        // The one history rule (`field::RpmSchedule::query_at`), as the PBM's queries use it.
        let q = sched.query_at(tl).unwrap_or(Query {
            prev_rpm: first_step.rpm,
            rpm: first_step.rpm,
            t_since_change_s: t,
        });
        let since = if q.t_since_change_s < 2.0 * eps {
            0.0
        } else {
            q.t_since_change_s - eps
        };
        let prev_rpm = q.prev_rpm;
        let b = match &mut self.relabel {
            None => binning::bin_frame(&ds.mesh, &f.particles),
            Some(rl) => {
                if rl.step != Some(k) {
                    rl.step = Some(k);
                    rl.labels = f
                        .particles
                        .iter()
                        .map(|p| (p.id, if p.pos[1] < 0.0 { 1 } else { 2 }))
                        .collect();
                }
                let relabelled: Vec<_> = f
                    .particles
                    .iter()
                    .map(|p| {
                        let mut q = *p;
                        if let Some(&l) = rl.labels.get(&p.id) {
                            q.atom_type = l;
                        }
                        q
                    })
                    .collect();
                binning::bin_frame(&ds.mesh, &relabelled)
            }
        };
        self.rep.bins.add(&b.counts);
        self.rep.max_outside = self.rep.max_outside.max(b.counts.outside);
        self.rep.frames_kept += 1;
        if self.outflow.is_some() {
            self.rep.outflow_in_samples += u64::from(out[0]) + u64::from(out[1]);
        }
        let meta = SampleMeta {
            t_s: t,
            rpm: sched.rpm_at(tl),
            prev_rpm,
            t_since_change_s: since,
            campaign: self.campaign,
            outlet: self
                .outflow
                .is_some()
                .then_some(OutletSample { count: out }),
        };
        let k = window::window_index(t, self.interval_s);
        if self.pending.as_ref().is_some_and(|p| p.k != k) {
            self.flush(ds);
        }
        let n_cells = ds.mesh.n_cells();
        let p = self.pending.get_or_insert_with(|| Pending {
            k,
            meta: meta.clone(),
            frames: Vec::new(),
            transport: WindowTransport::new(n_cells),
        });
        let summed = match (&p.meta.outlet, &meta.outlet) {
            (Some(a), Some(b)) if !p.frames.is_empty() => Some(OutletSample {
                count: [
                    a.count[0].saturating_add(b.count[0]),
                    a.count[1].saturating_add(b.count[1]),
                ],
            }),
            _ => meta.outlet,
        };
        p.meta = SampleMeta {
            outlet: summed,
            ..meta
        };
        p.frames.push(b.cells);
        if let (Some((t0, a)), Some((_, now))) = (&prev_cells, &self.prev_cells) {
            p.transport.add_interval(a, now, t - t0);
        }
        Ok(())
    }

    /// Store the pending window as one sample.
    fn flush(&mut self, ds: &mut Dataset) {
        let Some(p) = self.pending.take() else {
            return;
        };
        let (cells, means) = window::average_frames(&p.frames);
        let n_frames = u32::try_from(p.frames.len()).unwrap_or(u32::MAX);
        self.rep.samples += 1;
        self.rep.max_frames_per_sample = self.rep.max_frames_per_sample.max(n_frames);
        self.rep.transport.add(&p.transport.tally);
        let tr = p.transport.finish();
        for mv in &tr.moves {
            self.rep.moves[0] += u64::from(mv.count);
            if !ds.mesh.face_neighbours(mv.from as usize, mv.to as usize) {
                self.rep.moves[1] += u64::from(mv.count);
            }
        }
        ds.samples.push(p.meta);
        ds.cells.extend_from_slice(&cells);
        if let Some(a) = &mut ds.averaging {
            a.frames_per_sample.push(n_frames);
            a.mean_count.extend_from_slice(&means);
        }
        if let Some(t) = &mut ds.transport {
            t.push(tr);
        }
    }

    fn finish(mut self, ds: &mut Dataset) -> (Campaign, CampaignReport) {
        self.flush(ds);
        self.take_exits(None);
        self.rep.outflow_rows = self.outflow.as_ref().map_or(0, |r| r.len() as u64);
        self.rep.exits = self.exits.len() as u64;
        let m = &self.src.manifest;
        let campaign = Campaign {
            name: m.name.clone(),
            provenance: Provenance {
                engine: "LIGGGHTS-PUBLIC".into(),
                engine_version: m.engine_version.clone(),
                deck: m.deck.clone(),
                deck_sha256: m.deck_sha256.clone(),
                parameters: m.parameters.clone(),
                schedule: self.src.schedule.steps.clone(),
                seed: m.seed,
                dt_s: m.dt_s,
                n_particles: self.rep.max_particles,
                wall_time_s: m.wall_time_s,
                command: m.command.clone(),
                notes: if self.relabel.is_some() {
                    format!(
                        "{}; material labels re-segregated at every rpm change at ingest \
                         (y < 0: material 1), equivalent to reloading segregated since the \
                         materials are identical",
                        m.notes
                    )
                } else {
                    m.notes.clone()
                },
            },
            feed: m.feed.clone(),
            n_exits: self.exits.len() as u64,
        };
        ds.exits.append(&mut self.exits);
        (campaign, self.rep)
    }
}

/// Outflow of one window of the outlet stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutletWindow {
    /// Campaign index.
    pub campaign: u32,
    /// Window start (s), exclusive.
    pub t_start_s: f64,
    /// Window end (s), inclusive.
    pub t_end_s: f64,
    /// Particles of material 1 and 2 that left in the window.
    pub count: [u64; 2],
}

impl OutletWindow {
    /// Material-1 fraction, `None` for an empty window.
    pub fn fraction(&self) -> Option<f64> {
        let n = self.count[0] + self.count[1];
        (n > 0).then(|| self.count[0] as f64 / n as f64)
    }
}

/// Composition of the outlet stream in successive windows of `window_s` seconds, per
/// campaign, from the exit records: windows `(t0 + k·w, t0 + (k+1)·w]` from the campaign's
/// first sample time `t0` to its last sample time (a final partial window is dropped).
pub fn outlet_windows(ds: &Dataset, window_s: f64) -> Result<Vec<OutletWindow>> {
    if !(window_s.is_finite() && window_s > 0.0) {
        return Err(DemError::InvalidParameter {
            name: "window_s",
            msg: format!("{window_s}: must be finite and > 0"),
        });
    }
    let mut out = Vec::new();
    for ci in 0..ds.campaigns.len() as u32 {
        let times: Vec<f64> = ds
            .samples
            .iter()
            .filter(|s| s.campaign == ci)
            .map(|s| s.t_s)
            .collect();
        let (Some(&t0), Some(&t1)) = (times.first(), times.last()) else {
            continue;
        };
        let n_win = ((t1 - t0) / window_s + 1e-9).floor();
        if !(1.0..=1e8).contains(&n_win) {
            continue;
        }
        let n_win = n_win as usize;
        let mut counts = vec![[0u64; 2]; n_win];
        for e in ds.exits.iter().filter(|e| e.campaign == ci) {
            let q = (e.exit_s - t0) / window_s;
            if q <= 0.0 || !q.is_finite() {
                continue;
            }
            // q > 0, so the window index `ceil(q) - 1` does not underflow.
            let k = q.ceil() as usize - 1;
            let slot = counts.get_mut(k).and_then(|c| match e.material {
                1 => Some(&mut c[0]),
                2 => Some(&mut c[1]),
                _ => None,
            });
            if let Some(n) = slot {
                *n += 1;
            }
        }
        for (k, c) in counts.into_iter().enumerate() {
            out.push(OutletWindow {
                campaign: ci,
                t_start_s: t0 + k as f64 * window_s,
                t_end_s: t0 + (k + 1) as f64 * window_s,
                count: c,
            });
        }
    }
    Ok(out)
}

/// RSD (σ / mean, σ with n − 1) of the material-1 fraction over the non-empty windows;
/// `None` with fewer than two or a zero mean.
pub fn stream_rsd_of(windows: &[OutletWindow]) -> Option<f64> {
    field::rsd(windows.iter().filter_map(OutletWindow::fraction))
}

/// Outlet-stream RSD of one constant-rpm segment.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamRsd {
    /// Index into [`Dataset::segments`].
    pub segment: usize,
    /// Campaign index.
    pub campaign: u32,
    /// Blade speed (rpm).
    pub rpm: f64,
    /// Windows of the segment, empty ones included.
    pub n_windows: usize,
    /// Particles that left in those windows.
    pub n_particles: u64,
    /// RSD of the material-1 fraction over the windows (see [`stream_rsd_of`]).
    pub rsd: Option<f64>,
}

/// What an in-line sensor at the outlet measures: the RSD of the material-1 fraction of the
/// outflow over successive windows of `window_s` seconds, one value per constant-rpm segment
/// (windows of [`outlet_windows`] that end inside the segment's span, see
/// [`segment_span`]).
pub fn outlet_stream_rsd(ds: &Dataset, window_s: f64) -> Result<Vec<StreamRsd>> {
    let wins = outlet_windows(ds, window_s)?;
    Ok(ds
        .segments()
        .iter()
        .enumerate()
        .map(|(g, seg)| {
            let (a, b) = segment_span(ds, seg.start, seg.end);
            let w: Vec<OutletWindow> = wins
                .iter()
                .filter(|w| {
                    w.campaign == seg.campaign && w.t_start_s >= a - 1e-9 && w.t_end_s <= b + 1e-9
                })
                .copied()
                .collect();
            StreamRsd {
                segment: g,
                campaign: seg.campaign,
                rpm: seg.rpm,
                n_windows: w.len(),
                n_particles: w.iter().map(|w| w.count[0] + w.count[1]).sum(),
                rsd: stream_rsd_of(&w),
            }
        })
        .collect())
}

/// Time span `(a, b]` (s) covered by samples `start..end` of one campaign: from the previous
/// sample of the same campaign (or one sampling interval before the first) to the last.
/// A bound whose sample does not exist (`start` or `end - 1` past the samples) is NaN.
pub fn segment_span(ds: &Dataset, start: usize, end: usize) -> (f64, f64) {
    let Some(s) = ds.samples.get(start) else {
        return (f64::NAN, f64::NAN);
    };
    let a = match start.checked_sub(1).and_then(|i| ds.samples.get(i)) {
        Some(p) if p.campaign == s.campaign => p.t_s,
        _ => s.t_s - ds.sample_interval_s,
    };
    // `start` indexes a sample, so `start + 1` does not overflow.
    let last = ds.samples.get(end.max(start + 1) - 1);
    (a, last.map_or(f64::NAN, |l| l.t_s))
}

/// Residence times of the particles that left during one constant-rpm segment.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentRtd {
    /// Index into [`Dataset::segments`].
    pub segment: usize,
    /// Campaign index.
    pub campaign: u32,
    /// Blade speed (rpm).
    pub rpm: f64,
    /// Blade speed before (rpm).
    pub prev_rpm: f64,
    /// Span `(t_start_s, t_end_s]` of the segment (s).
    pub t_start_s: f64,
    /// End of the span (s).
    pub t_end_s: f64,
    /// Particles that left in the span.
    pub n_exits: u64,
    /// Mean residence time `exit − entry` (s), `None` without exits.
    pub mean_residence_s: Option<f64>,
    /// Mean residence time per material (s).
    pub mean_residence_by_material_s: [Option<f64>; 2],
}

/// Mean residence time of the particles whose exit falls in each constant-rpm segment's
/// span ([`segment_span`]).
pub fn rtd_per_segment(ds: &Dataset) -> Vec<SegmentRtd> {
    ds.segments()
        .iter()
        .enumerate()
        .map(|(g, seg)| {
            let (a, b) = segment_span(ds, seg.start, seg.end);
            let mut n = [0u64; 2];
            let mut sum = [0.0f64; 2];
            for e in ds
                .exits
                .iter()
                .filter(|e| e.campaign == seg.campaign && e.exit_s > a && e.exit_s <= b)
            {
                let m = match e.material {
                    1 => Some((&mut n[0], &mut sum[0])),
                    2 => Some((&mut n[1], &mut sum[1])),
                    _ => None,
                };
                if let Some((count, total)) = m {
                    *count += 1;
                    *total += e.exit_s - e.entry_s;
                }
            }
            let mean = |s: f64, k: u64| (k > 0).then(|| s / k as f64);
            SegmentRtd {
                segment: g,
                campaign: seg.campaign,
                rpm: seg.rpm,
                prev_rpm: seg.prev_rpm,
                t_start_s: a,
                t_end_s: b,
                n_exits: n[0] + n[1],
                mean_residence_s: mean(sum[0] + sum[1], n[0] + n[1]),
                mean_residence_by_material_s: [mean(sum[0], n[0]), mean(sum[1], n[1])],
            }
        })
        .collect()
}

#[cfg(test)]
// Parsed values are compared exactly: the text "0.04" must parse to the f64 0.04.
#[allow(clippy::float_cmp)]
mod tests {
    use super::*;

    fn data_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/dem")
    }

    struct Tmp(PathBuf);
    impl Drop for Tmp {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn tmp(name: &str) -> Tmp {
        let d = std::env::temp_dir().join(format!("rom-ingest-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Tmp(d)
    }

    const SCHEDULE: &str =
        "t_end_s = 0.45\n[[step]]\nt_s = 0.1\nrpm = 0.0\n[[step]]\nt_s = 0.2\nrpm = 30.0\n";

    fn manifest(dir: &Path, extra: &str) -> PathBuf {
        let d = data_dir();
        let text = format!(
            "name = \"tiny\"\ngeometry = \"periodic-section\"\ndeck = \"{}/tiny.in\"\n\
             deck_sha256 = \"00\"\nschedule = \"s.toml\"\ndt_s = 5e-5\n\
             dump = \"{}/frame_*.dump\"\nlog = \"{}/log.liggghts\"\n\
             outflow = \"{}/outflow.txt\"\nwall_time_s = 1.0\nseed = 3\n\
             engine_version = \"LIGGGHTS-PUBLIC 3.8.0\"\ncommand = \"liggghts -in tiny.in\"\n\
             notes = \"test\"\n{extra}\n[parameters]\nradius_1_m = 0.002\n",
            d.display(),
            d.display(),
            d.display(),
            d.display()
        );
        std::fs::write(dir.join("s.toml"), SCHEDULE).unwrap();
        let p = dir.join("m.toml");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn manifest_refuses_unknown_and_bad_keys() {
        let t = tmp("keys");
        let p = manifest(&t.0, "colour = 1");
        let e = Manifest::read(&p).unwrap_err().to_string();
        assert!(e.contains("colour") && e.contains("line 15"), "{e}");
        assert!(!e.contains('\n'), "{e}");
        let text = std::fs::read_to_string(manifest(&t.0, "")).unwrap();
        let m = Manifest::from_toml(&text, Path::new("m.toml")).unwrap();
        assert_eq!(m.seed, Some(3));
        assert_eq!(m.parameters["radius_1_m"], 0.002);
        let bad = text.replace("dt_s = 5e-5", "dt_s = -1.0");
        assert!(Manifest::from_toml(&bad, Path::new("m.toml"))
            .unwrap_err()
            .to_string()
            .contains("dt_s"));
        let bad = text.replace("periodic-section", "drum");
        assert!(Manifest::from_toml(&bad, Path::new("m.toml"))
            .unwrap_err()
            .to_string()
            .contains("geometry"));
        let bad = text.replace("dt_s = 5e-5\n", "");
        assert!(Manifest::from_toml(&bad, Path::new("m.toml")).is_err());
    }

    #[test]
    fn ingest_real_frames() {
        let t = tmp("real");
        let p = manifest(&t.0, "");
        let (ds, rep) = ingest_manifests(&[p], &IngestOptions::new("tiny")).unwrap();
        // frame_2000 (t = 0.1), frame_4000 (0.2), frame_10000 (0.5, after t_end 0.45).
        let r = &rep.campaigns[0];
        assert_eq!(r.frames_read, 3);
        assert_eq!(r.frames_kept, 2);
        assert_eq!(r.skipped_after, 1);
        assert_eq!(ds.n_samples(), 2);
        assert_eq!(ds.samples[0].t_s, 0.1);
        assert_eq!(ds.samples[1].t_s, 0.2);
        assert_eq!((ds.samples[0].rpm, ds.samples[0].prev_rpm), (0.0, 0.0));
        assert_eq!((ds.samples[1].rpm, ds.samples[1].prev_rpm), (30.0, 0.0));
        assert_eq!(ds.samples[1].t_since_change_s, 0.0);
        assert!((ds.sample_interval_s - 0.1).abs() < 1e-12);
        // Every particle binned exactly once, per material.
        for (s, file) in [(0usize, "frame_2000.dump"), (1, "frame_4000.dump")] {
            let f = DumpReader::open(&data_dir().join(file))
                .unwrap()
                .next_frame()
                .unwrap()
                .unwrap();
            let cells = ds.sample_cells(s);
            for m in 0..2u32 {
                let n = f.particles.iter().filter(|p| p.atom_type == m + 1).count() as u32;
                let got: u32 = cells.iter().map(|c| c.count[m as usize]).sum();
                assert_eq!(got, n);
            }
        }
        assert_eq!(r.bins.outside, 0);
        assert_eq!(r.max_particles, 234);
        // Outflow: 266 rows; those up to the first frame (t <= 0.1) have unknown material
        // unless the particle is still listed in that frame.
        assert_eq!(r.outflow_rows, 266);
        assert_eq!(r.outflow_unknown + r.exits, 266);
        let first = DumpReader::open(&data_dir().join("frame_2000.dump"))
            .unwrap()
            .next_frame()
            .unwrap()
            .unwrap();
        let listed: HashSet<u64> = first.particles.iter().map(|p| p.id).collect();
        let unknown = read_outflow(&data_dir().join("outflow.txt"))
            .unwrap()
            .iter()
            .filter(|o| o.time_s <= 0.1 && !listed.contains(&o.id))
            .count() as u64;
        assert_eq!(r.outflow_unknown, unknown);
        let in_samples: u32 = ds
            .samples
            .iter()
            .map(|s| s.outlet.unwrap().count.iter().sum::<u32>())
            .sum();
        assert_eq!(u64::from(in_samples), r.outflow_in_samples);
        // Known exits up to t = 0.2 are all in the two samples.
        let up_to_02 = ds.exits.iter().filter(|e| e.exit_s <= 0.2).count() as u64;
        assert_eq!(r.outflow_in_samples, up_to_02);
        assert!(ds
            .exits
            .iter()
            .all(|e| e.entry_s == 0.1 || e.entry_s == 0.2));
        assert_eq!(ds.campaigns[0].provenance.n_particles, 234);
        assert_eq!(ds.campaigns[0].provenance.seed, Some(3));
        assert_eq!(ds.campaigns[0].provenance.schedule.len(), 2);
        // The recorded hash "00" does not match the deck: a warning, not an error.
        assert!(
            rep.warnings.iter().any(|w| w.contains("SHA-256")),
            "{:?}",
            rep.warnings
        );
        // Round trip through the file format.
        let out = t.0.join("tiny.drds");
        ds.write(&out).unwrap();
        assert_eq!(Dataset::read(&out).unwrap(), ds);
        // RTD and outlet stream over the one constant-rpm segment with exits.
        let rtd = rtd_per_segment(&ds);
        assert_eq!(rtd.len(), 2);
        assert!(rtd
            .iter()
            .all(|r| r.mean_residence_s.is_none_or(|m| m >= 0.0)));
        let w = outlet_windows(&ds, 0.05).unwrap();
        assert_eq!(w.len(), 2);
        assert!(outlet_stream_rsd(&ds, 0.05).is_ok());
        assert!(outlet_windows(&ds, 0.0).is_err());
    }

    #[test]
    fn real_frames_account_for_every_particle() {
        // One frame per 0.1 s window, as v1: samples are the frames, counts integers;
        // the interval frame_2000 -> frame_4000 ends in the second sample's window.
        let t = tmp("acct");
        let p = manifest(&t.0, "");
        let (ds, rep) = ingest_manifests(&[p], &IngestOptions::new("tiny")).unwrap();
        let av = ds.averaging.as_ref().unwrap();
        assert_eq!(av.frames_per_sample, [1, 1]);
        for (m, c) in av.mean_count.iter().zip(&ds.cells) {
            assert_eq!(*m, c.count.map(|n| n as f32));
        }
        let tr = ds.transport.as_ref().unwrap();
        assert_eq!((tr[0].intervals, tr[0].duration_s), (0, 0.0));
        assert_eq!(tr[1].intervals, 1);
        assert!((tr[1].duration_s - 0.1).abs() < 1e-12);
        let read = |f: &str| {
            DumpReader::open(&data_dir().join(f))
                .unwrap()
                .next_frame()
                .unwrap()
                .unwrap()
        };
        let (a, b) = (read("frame_2000.dump"), read("frame_4000.dump"));
        let start = binning::bin_frame(&ds.mesh, &a.particles).cells;
        let t1 = &tr[1];
        let mut out = vec![0u32; ds.n_cells()];
        for m in &t1.moves {
            out[m.from as usize] += m.count;
        }
        for (c, s) in start.iter().enumerate() {
            assert_eq!(t1.stay[c] + out[c] + t1.exits[c], s.total(), "cell {c}");
            assert_eq!(t1.source[c], s.total() as f32);
        }
        // Entries are the ids new in frame_4000 (all in the mesh: none outside).
        let old: HashSet<u64> = a.particles.iter().map(|p| p.id).collect();
        let new = b.particles.iter().filter(|p| !old.contains(&p.id)).count() as u32;
        assert_eq!(t1.entries.iter().sum::<u32>(), new);
        let gone = a.particles.len() - (b.particles.len() - new as usize);
        assert_eq!(t1.exits.iter().sum::<u32>() as usize, gone);
        assert_eq!(rep.campaigns[0].transport.vanished as usize, gone);
        assert_eq!(rep.campaigns[0].transport.left_mesh, 0);
        for m in &t1.moves {
            let k = t1.rate_per_s(m).unwrap();
            assert!(k.is_finite() && k > 0.0);
        }
        let sum = ds.transport_summary().unwrap();
        assert_eq!(sum.moves, rep.campaigns[0].moves[0]);
        assert_eq!(sum.non_neighbour, rep.campaigns[0].moves[1]);
        assert!(sum.moves > 0);
    }

    #[test]
    fn frames_in_a_window_are_averaged() {
        // dt = 1e-3 s; frames at 0.05 and 0.1 s share the window (0, 0.1], 0.15 and 0.2
        // the window (0.1, 0.2]. One particle moves between two full-blender cells.
        let t = tmp("avg");
        let d = &t.0;
        let frame = |ts: u64, rows: &[(u64, u32, f64, f64)]| {
            let mut s = format!(
                "ITEM: TIMESTEP\n{ts}\nITEM: NUMBER OF ATOMS\n{}\nITEM: BOX BOUNDS ff ff ff\n\
                 0 0.33\n-0.05 0.05\n-0.05 0.05\nITEM: ATOMS id type x y z vx vy vz radius\n",
                rows.len()
            );
            for (id, ty, x, vx) in rows {
                s.push_str(&format!("{id} {ty} {x} 0 -0.04 {vx} 0 0 0.002\n"));
            }
            std::fs::write(d.join(format!("d_{ts:04}.dump")), s).unwrap();
        };
        frame(50, &[(1, 1, 0.01, 1.0), (2, 2, 0.01, 3.0)]);
        frame(
            100,
            &[(1, 1, 0.01, 2.0), (2, 2, 0.01, 4.0), (3, 1, 0.01, 6.0)],
        );
        frame(
            150,
            &[(1, 1, 0.01, 1.0), (2, 2, 0.07, 1.0), (3, 1, 0.01, 1.0)],
        );
        frame(200, &[(2, 2, 0.07, 1.0), (3, 1, 0.01, 1.0)]);
        std::fs::write(
            d.join("s.toml"),
            "t_end_s = 0.2\n[[step]]\nt_s = 0.0\nrpm = 60.0\n",
        )
        .unwrap();
        std::fs::write(
            d.join("m.toml"),
            "name = \"avg\"\ngeometry = \"full-blender\"\ndeck = \"x.in\"\n\
             deck_sha256 = \"0\"\nschedule = \"s.toml\"\ndt_s = 1e-3\ndump = \"d_*.dump\"\n\
             log = \"log\"\nwall_time_s = 2.0\n\
             engine_version = \"LIGGGHTS-PUBLIC 3.8.0\"\ncommand = \"c\"\n",
        )
        .unwrap();
        let (ds, rep) = ingest_manifests(&[d.join("m.toml")], &IngestOptions::new("a")).unwrap();
        assert_eq!(ds.n_samples(), 2);
        assert_eq!(rep.campaigns[0].frames_kept, 4);
        assert_eq!(rep.campaigns[0].max_frames_per_sample, 2);
        assert_eq!(ds.samples[0].t_s, 0.1);
        assert_eq!(ds.averaging.as_ref().unwrap().frames_per_sample, [2, 2]);
        // Sample 0, cell of x = 0.01: u_x over five particle-frames {1, 3, 2, 4, 6}:
        // mean 3.2, population variance 13.2 − 3.2² = 2.96; mean counts (1.5, 1).
        let c0 = ds.mesh.locate([0.01, 0.0, -0.04]).unwrap();
        let c1 = ds.mesh.locate([0.07, 0.0, -0.04]).unwrap();
        let cell = ds.sample_cells(0)[c0];
        assert!((f64::from(cell.mean_u[0]) - 3.2).abs() < 1e-6);
        assert!((f64::from(cell.var_u[0]) - 2.96).abs() < 1e-6);
        assert_eq!(ds.mean_count(0, c0), [1.5, 1.0]);
        assert_eq!(cell.count, [2, 1]);
        // Transport: (0.05 -> 0.1) one entry; in window 2, (0.1 -> 0.15) particle 2 moves
        // c0 -> c1, (0.15 -> 0.2) particle 1 vanishes. Sources: 3 and 2 in c0, 0 and 1 in c1.
        let tr = ds.transport.as_ref().unwrap();
        assert_eq!(tr[0].intervals, 1);
        assert_eq!(tr[0].entries[c0], 1);
        assert_eq!(tr[0].stay[c0], 2);
        let t2 = &tr[1];
        assert_eq!(t2.intervals, 2);
        assert!((t2.duration_s - 0.1).abs() < 1e-12);
        assert_eq!(t2.source[c0], 2.5);
        assert_eq!(t2.source[c1], 0.5);
        assert_eq!(t2.moves.len(), 1);
        assert_eq!((t2.moves[0].from, t2.moves[0].to), (c0 as u32, c1 as u32));
        assert_eq!((t2.stay[c0], t2.stay[c1], t2.exits[c0]), (3, 1, 1));
        // k = 1 / (0.1 s · 2.5) = 4 /s; exits 1 / (0.1 · 2.5) = 4 /s.
        assert!((t2.rate_per_s(&t2.moves[0]).unwrap() - 4.0).abs() < 1e-9);
        assert!((t2.exit_rate_per_s(c0).unwrap() - 4.0).abs() < 1e-9);
        assert_eq!(ds.mesh.face_neighbours(c0, c1), c1 == c0 + 36);
        // The file keeps it all.
        let out = d.join("a.drds");
        ds.write(&out).unwrap();
        assert_eq!(Dataset::read(&out).unwrap(), ds);
        // A bad interval is an error.
        let mut o = IngestOptions::new("a");
        o.sample_interval_s = 0.0;
        assert!(ingest_manifests(&[d.join("m.toml")], &o).is_err());
    }

    #[test]
    fn two_campaigns_and_geometry_mismatch() {
        let t = tmp("two");
        let p1 = manifest(&t.0, "");
        let text = std::fs::read_to_string(&p1).unwrap();
        let p2 = t.0.join("m2.toml");
        std::fs::write(&p2, text.replace("\"tiny\"", "\"tiny2\"")).unwrap();
        let (ds, rep) =
            ingest_manifests(&[p1.clone(), p2.clone()], &IngestOptions::new("x")).unwrap();
        assert_eq!(ds.campaigns.len(), 2);
        assert_eq!(rep.campaigns.len(), 2);
        assert_eq!(ds.n_samples(), 4);
        assert_eq!(ds.samples[2].campaign, 1);
        assert_eq!(
            ds.exits.len() as u64,
            ds.campaigns.iter().map(|c| c.n_exits).sum::<u64>()
        );
        let e = ingest_manifests(&[p1.clone(), p1.clone()], &IngestOptions::new("x"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("used twice"), "{e}");
        let p3 = t.0.join("m3.toml");
        std::fs::write(
            &p3,
            text.replace("periodic-section", "full-blender")
                .replace("\"tiny\"", "\"t3\""),
        )
        .unwrap();
        let e = ingest_manifests(&[p1, p3], &IngestOptions::new("x"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("one geometry"), "{e}");
    }

    #[test]
    fn wrong_time_step_leaves_no_frame_and_is_an_error() {
        let t = tmp("dt");
        let p = manifest(&t.0, "");
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, text.replace("dt_s = 5e-5", "dt_s = 1.0")).unwrap();
        let e = ingest_manifests(&[p], &IngestOptions::new("x"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("none of the 3 frames") && e.contains("dt_s"),
            "{e}"
        );
    }

    fn write_frame(dir: &Path, ts: u64, atoms: &[(u64, u32)]) {
        let mut t = format!(
            "ITEM: TIMESTEP\n{ts}\nITEM: NUMBER OF ATOMS\n{}\nITEM: BOX BOUNDS ff ff ff\n\
             0 0.33\n-0.05 0.05\n-0.05 0.05\nITEM: ATOMS id type x y z vx vy vz radius\n",
            atoms.len()
        );
        for (id, ty) in atoms {
            t.push_str(&format!("{id} {ty} 0.1 0 -0.04 0.1 0 0 0.002\n"));
        }
        std::fs::write(dir.join(format!("d_{ts}.dump")), t).unwrap();
    }

    #[test]
    fn outflow_bookkeeping_full_blender() {
        let t = tmp("fb");
        let d = &t.0;
        // dt = 1e-3 s: frames at 0.1, 0.2, 0.3 s.
        write_frame(d, 100, &[(1, 1), (2, 2), (3, 1)]);
        // 2 was counted at 0.2 but is still listed; 5 left at 0.19, first listed here.
        write_frame(d, 200, &[(2, 2), (3, 1), (5, 1), (6, 2)]);
        write_frame(d, 300, &[(3, 1), (6, 2)]);
        std::fs::write(
            d.join("out.txt"),
            "# ID time  diameter x y z u v w  (ex ey ez, color)\n\
             1  0.15  0.004 0.33 0 0 0.1 0 0\n\
             4  0.16  0.004 0.33 0 0 0.1 0 0\n\
             5  0.19  0.004 0.33 0 0 0.1 0 0\n\
             2  0.2  0.004 0.33 0 0 0.1 0 0\n\
             3  0.35  0.004 0.33 0 0 0.1 0 0\n",
        )
        .unwrap();
        std::fs::write(
            d.join("s.toml"),
            "t_end_s = 0.4\n[[step]]\nt_s = 0.0\nrpm = 60.0\n",
        )
        .unwrap();
        std::fs::write(
            d.join("m.toml"),
            "name = \"fb\"\ngeometry = \"full-blender\"\ndeck = \"x.in\"\n\
             deck_sha256 = \"0\"\nschedule = \"s.toml\"\ndt_s = 1e-3\ndump = \"d_*.dump\"\n\
             log = \"log\"\noutflow = \"out.txt\"\nwall_time_s = 2.0\n\
             engine_version = \"LIGGGHTS-PUBLIC 3.8.0\"\ncommand = \"c\"\n\
             [feed]\nrate_per_s = 250.0\nmaterial1_fraction = 0.5\n",
        )
        .unwrap();
        let (ds, rep) = ingest_manifests(&[d.join("m.toml")], &IngestOptions::new("fb")).unwrap();
        assert_eq!((ds.mesh.nx, ds.mesh.ny, ds.mesh.nz), (6, 6, 6));
        let outlet: Vec<[u32; 2]> = ds.samples.iter().map(|s| s.outlet.unwrap().count).collect();
        assert_eq!(outlet, [[0, 0], [2, 1], [0, 0]]);
        let r = &rep.campaigns[0];
        assert_eq!(r.outflow_rows, 5);
        assert_eq!(r.outflow_unknown, 1);
        assert_eq!(r.outflow_in_samples, 3);
        assert_eq!(r.exits_clamped, 1);
        assert_eq!(r.max_particles, 4);
        let ex: Vec<(f64, f64, u32)> = ds
            .exits
            .iter()
            .map(|e| (e.entry_s, e.exit_s, e.material))
            .collect();
        assert_eq!(
            ex,
            [(0.1, 0.15, 1), (0.2, 0.2, 1), (0.1, 0.2, 2), (0.1, 0.35, 1)]
        );
        // Particle 2 lingering in frame 0.2 is binned there, and is not a new particle.
        assert_eq!(ds.sample_cells(1).iter().map(|c| c.total()).sum::<u32>(), 4);
        assert_eq!(ds.campaigns[0].feed.as_ref().unwrap().rate_per_s, 250.0);
        // One segment, span (0.0, 0.3]: exits of 1, 5 and 2 (0.05, 0 and 0.1 s).
        let rtd = rtd_per_segment(&ds);
        assert_eq!(rtd.len(), 1);
        assert_eq!(rtd[0].n_exits, 3);
        assert!((rtd[0].mean_residence_s.unwrap() - 0.05).abs() < 1e-12);
        assert!((rtd[0].mean_residence_by_material_s[0].unwrap() - 0.025).abs() < 1e-12);
        // Outlet windows of 0.1 s over (0.1, 0.3]: [2, 1] then nothing.
        let w = outlet_windows(&ds, 0.1).unwrap();
        assert_eq!(
            w.iter().map(|w| w.count).collect::<Vec<_>>(),
            [[2, 1], [0, 0]]
        );
        assert!(outlet_stream_rsd(&ds, 0.1).unwrap()[0].rsd.is_none());
    }

    #[test]
    fn window_rsd_closed_form() {
        let w = |c: [u64; 2]| OutletWindow {
            campaign: 0,
            t_start_s: 0.0,
            t_end_s: 1.0,
            count: c,
        };
        // Fractions 0.25, 0.75 (and an empty window, ignored): mean 0.5, σ = sqrt(0.125).
        let r = stream_rsd_of(&[w([1, 3]), w([3, 1]), w([0, 0])]).unwrap();
        assert!((r - 0.125f64.sqrt() / 0.5).abs() < 1e-12);
        assert!(stream_rsd_of(&[w([1, 1])]).is_none());
    }

    #[test]
    fn segment_span_outside_the_samples_is_nan() {
        let ds = crate::synthetic::dataset(&crate::synthetic::SyntheticSpec::default());
        let n = ds.n_samples();
        let (a, b) = segment_span(&ds, n, n + 1);
        assert!(a.is_nan() && b.is_nan());
        let (a, b) = segment_span(&ds, 1, n + 5);
        assert_eq!(a, ds.samples[0].t_s);
        assert!(b.is_nan());
        assert_eq!(
            segment_span(&ds, 1, 3),
            (ds.samples[0].t_s, ds.samples[2].t_s)
        );
    }
}
