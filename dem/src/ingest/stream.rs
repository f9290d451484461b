//! The streaming state machine of one campaign: dump frames in timestep order are binned,
//! averaged per sample window, followed by id for the transport counts, and matched with the
//! outflow rows (exit records, outlet counts); dump files are grouped for parallel parsing.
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

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use field::{Mesh, Query, RpmSchedule};

use super::{BedParticle, CampaignReport, Source};
use crate::binning;
use crate::dataset::{
    Campaign, CellStats, Dataset, ExitRecord, OutletSample, Provenance, SampleMeta,
};
use crate::dump::Frame;
use crate::error::{DemError, Result};
use crate::outflow::{read_outflow, OutflowRecord};
use crate::transport::{FrameCells, WindowTransport};
use crate::window;

/// Most files parsed in parallel at once, and their size limit (bytes on disk).
const BATCH_BYTES: u64 = 64 << 20;

/// Group files for parallel parsing: consecutive small files, a large one alone.
pub(super) fn batches(files: &[PathBuf]) -> Vec<Vec<PathBuf>> {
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

/// State of one campaign while its frames stream by.
pub(super) struct CampaignRun<'a> {
    src: &'a Source,
    /// The campaign's schedule as the one history rule takes it, built once (`None` for a
    /// schedule it refuses, which `Schedule::validate` does not let through).
    history: Option<RpmSchedule>,
    campaign: u32,
    periodic_lo_hi: Option<(f64, f64)>,
    outflow: Option<Vec<OutflowRecord>>,
    next_event: usize,
    /// id → (atom type, first time seen) of particles that have not left.
    alive: HashMap<u64, (u32, f64)>,
    /// ids that left but may still be listed until LIGGGHTS deletes them.
    lingering: HashSet<u64>,
    /// ids of the latest frame.
    last_present: HashSet<u64>,
    last_timestep: Option<(u64, PathBuf)>,
    pub(super) t_prev: Option<f64>,
    exits: Vec<ExitRecord>,
    rep: CampaignReport,
    /// Latest outflow time (s).
    pub(super) last_outflow_s: Option<f64>,
    /// Material labels re-segregated at every rpm change, if asked.
    pub(super) relabel: Option<Relabel>,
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
pub(super) struct Relabel {
    step: Option<usize>,
    labels: HashMap<u64, u32>,
}

impl<'a> CampaignRun<'a> {
    pub(super) fn new(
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
            history: src.schedule.rpm_schedule().ok(),
            src,
            campaign,
            periodic_lo_hi: mesh.periodic_x.then_some((mesh.lo[0], mesh.hi[0])),
            outflow,
            next_event: 0,
            alive: HashMap::new(),
            lingering: HashSet::new(),
            last_present: HashSet::new(),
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

    pub(super) fn frame(&mut self, f: Frame, file: &Path, ds: &mut Dataset) -> Result<()> {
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
        let mut cells_now = FrameCells::new(&ds.mesh, &f.particles, file, f.timestep)?;
        if let Some((_, prev)) = &self.prev_cells {
            cells_now.carry_runs(prev);
        }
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
        self.last_present = present;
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
        let q = self.history.as_ref().map_or(
            Query {
                prev_rpm: first_step.rpm,
                rpm: first_step.rpm,
                t_since_change_s: t,
            },
            |h| h.query_at(tl).0,
        );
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

    /// Start from the bed of a previous part: its particles keep their entry times.
    pub(super) fn start_from_bed(&mut self, bed: &[BedParticle]) {
        for b in bed {
            self.alive.insert(b.id, (b.atom_type, b.entry_s));
        }
    }

    pub(super) fn finish(mut self, ds: &mut Dataset) -> (Campaign, CampaignReport) {
        self.flush(ds);
        self.take_exits(None);
        let mut bed: Vec<BedParticle> = self
            .alive
            .iter()
            // In the last frame and not counted out: a particle that left in an earlier
            // part but was still listed at this part's first frame is never in it.
            .filter(|(id, _)| self.last_present.contains(id) && !self.lingering.contains(id))
            .map(|(&id, &(atom_type, entry_s))| BedParticle {
                id,
                atom_type,
                entry_s,
            })
            .collect();
        bed.sort_by_key(|b| b.id);
        self.rep.bed_at_end = bed;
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
