//! The binned DEM run: state, input and output spaces of the DE-ROM method.
//!
//! A [`Dataset`] holds, for every sample (normally 0.1 s apart; in version 2 the average of
//! the dump frames in the sample's window, see [`Averaging`]), the inputs
//! `X = (previous rpm, rpm, time since the last rpm change)` and, per mesh cell, the particle
//! count of each material and the mean and variance of the particle velocity
//! `u = (u_x, u_y, u_z)` in m/s (variances in m²/s², the granular temperature per axis).
//! The state space `Z` of the seed paper is the cell-averaged velocity; the output `Y` is the
//! RSD of the material-1 fraction over the cells holding more than `rsd_min_particles`
//! particles (Eq. 8):
//!
//! ```text
//! RSD = σ / C̄,   σ = sqrt( Σ_i (C_i − C̄)² / (N − 1) ),   C_i = n1_i / (n1_i + n2_i)
//! ```
//!
//! # On-disk format, version 1 (`.drds`)
//! ```text
//! bytes 0..8    magic  b"DEROMDS\n"
//! bytes 8..12   format version, u32 little-endian (= 1)
//! bytes 12..    one gzip stream holding:
//!   u64 LE      length L of the JSON header
//!   L bytes     JSON header ([`Header`]: name, mesh, thresholds, campaigns, samples)
//!   records     n_samples x n_cells cell records, sample-major, cell index
//!               c = ix·ny·nz + iy·nz + iz (ix axial), each 32 bytes:
//!               u32 n_material1, u32 n_material2, f32 mean u_x, u_y, u_z (m/s),
//!               f32 var u_x, u_y, u_z (m²/s²)
//!   exits       Σ campaigns' n_exits records, each 24 bytes: f64 entry time (s),
//!               f64 exit time (s), u32 material (1 or 2), u32 campaign index
//! ```
//!
//! # On-disk format, version 2 (written by this build; version 1 is still read)
//! ```text
//! bytes 0..8    magic  b"DEROMDS\n"
//! bytes 8..12   format version, u32 little-endian (= 2)
//! bytes 12..    one gzip stream holding:
//!   u64 LE      length L of the JSON header
//!   L bytes     JSON header: as version 1, plus the optional keys
//!               "frames_per_sample": [u32; n_samples]   (present = averaged samples)
//!               "transport": bool                        (default false)
//!   records     n_samples x n_cells cell records as in version 1 (32 bytes); with
//!               frames_per_sample each record has 8 more bytes (40 in all):
//!               f32 mean count of material 1, f32 of material 2 (u32 counts above are
//!               these means rounded)
//!   exits       as version 1
//!   transport   with "transport": true, per sample:
//!               f64 duration_s, u32 intervals, u32 n_moves,
//!               n_cells x 16 bytes: f32 source N̄_p, u32 stay, u32 exits, u32 entries,
//!               n_moves x 12 bytes: u32 from, u32 to, u32 count (sorted by (from, to))
//! ```
//! A version-1 file reads as one frame per sample ([`Dataset::averaging`] `None`: the
//! integer counts are the means) without transport ([`Dataset::transport`] `None`).
//! The sums of cell and move records are bounded by [`MAX_CELL_RECORDS`] each.
//!
//! Cells with no particles carry zero mean and variance. Readers never allocate from a
//! count in the file before the bytes are there: records are read one at a time.

use std::collections::BTreeMap;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use field::{rsd, Mesh, RpmPoint};

use crate::error::{DemError, Result};

mod averaging;
mod transport;

pub use averaging::{se_fraction, se_mean, Averaging};
pub use transport::{Move, SampleTransport, TransportSummary};

/// File magic of a dataset.
pub const MAGIC: &[u8; 8] = b"DEROMDS\n";
/// The dataset format version this build writes (it reads this and [`MIN_FORMAT_VERSION`]).
pub const FORMAT_VERSION: u32 = 2;
/// The oldest dataset format version this build reads.
pub const MIN_FORMAT_VERSION: u32 = 1;
/// Largest JSON header accepted (bytes); a bigger claim is refused before allocating.
pub const MAX_HEADER_BYTES: u64 = 256 << 20;
/// Most cell records (samples × cells) accepted: 2^28, 8 GiB in memory. Records are read one at a time, so memory grows only
/// with the records a file really holds, and a decompression bomb stops at this bound.
pub const MAX_CELL_RECORDS: u64 = 1 << 28;
/// Default state-space mask: cells with fewer than this many particles are masked.
pub const DEFAULT_MASK_MIN_PARTICLES: u32 = 10;

/// Where a campaign's data came from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// DEM engine (`LIGGGHTS-PUBLIC`).
    pub engine: String,
    /// Engine version string as the engine printed it.
    pub engine_version: String,
    /// Deck file, relative to the repository.
    pub deck: String,
    /// SHA-256 of the deck file.
    pub deck_sha256: String,
    /// Geometry and material parameters (SI units, names as in the deck).
    pub parameters: BTreeMap<String, f64>,
    /// The rpm schedule the deck ran.
    pub schedule: Vec<RpmPoint>,
    /// Seed of the schedule and the particle insertion.
    pub seed: Option<u64>,
    /// DEM time step (s).
    pub dt_s: f64,
    /// Largest number of particles present.
    pub n_particles: u64,
    /// Wall time of the DEM run (s).
    pub wall_time_s: f64,
    /// Command line that ran it.
    pub command: String,
    /// Free text: what the run cannot represent, how materials were loaded.
    pub notes: String,
}

/// Continuous feed of a full-blender campaign.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Feed {
    /// Particles per second entering the blender.
    pub rate_per_s: f64,
    /// Fraction of material 1 in the feed.
    pub material1_fraction: f64,
}

/// One DEM run: a sequence of samples with its own provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Campaign {
    /// Short name (`case1`, `full-a`).
    pub name: String,
    /// Where the data came from.
    pub provenance: Provenance,
    /// Continuous feed, if any.
    pub feed: Option<Feed>,
    /// Number of particle exit records of this campaign.
    pub n_exits: u64,
}

/// Particles leaving through the outlet during the sampling interval that ends at a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutletSample {
    /// Particles of material 1 and material 2 that left.
    pub count: [u32; 2],
}

/// Per-sample inputs and scalars.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleMeta {
    /// Simulated time (s) in its campaign.
    pub t_s: f64,
    /// Blade speed (rpm).
    pub rpm: f64,
    /// Blade speed before the last change (rpm); equal to `rpm` in the first segment.
    pub prev_rpm: f64,
    /// Time since the last rpm change (s).
    pub t_since_change_s: f64,
    /// Index into [`Dataset::campaigns`].
    pub campaign: u32,
    /// Outflow during the interval ending here (full blender only).
    pub outlet: Option<OutletSample>,
}

/// Statistics of one cell in one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CellStats {
    /// Particles of material 1 and material 2.
    pub count: [u32; 2],
    /// Mean velocity (m/s).
    pub mean_u: [f32; 3],
    /// Velocity variance (m²/s²), population form.
    pub var_u: [f32; 3],
}

impl CellStats {
    /// Total particle count.
    pub fn total(&self) -> u32 {
        self.count[0] + self.count[1]
    }
}

/// A particle's passage through a full blender.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExitRecord {
    /// First time the particle was seen (s).
    pub entry_s: f64,
    /// Time it crossed the outlet (s).
    pub exit_s: f64,
    /// Material (1 or 2).
    pub material: u32,
    /// Index into [`Dataset::campaigns`].
    pub campaign: u32,
}

/// A run of samples sharing one rpm change inside one campaign: samples `start..end`.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// First sample.
    pub start: usize,
    /// One past the last sample.
    pub end: usize,
    /// Blade speed at the first sample (rpm; a ramp segment varies from it).
    pub rpm: f64,
    /// Blade speed before (rpm).
    pub prev_rpm: f64,
    /// Campaign index.
    pub campaign: u32,
}

/// The JSON header of the on-disk format.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    /// Always `derom-dataset`.
    pub format: String,
    /// Dataset name.
    pub name: String,
    /// The mesh.
    pub mesh: Mesh,
    /// Nominal sampling interval (s).
    pub sample_interval_s: f64,
    /// Eq. 8 threshold.
    pub rsd_min_particles: u32,
    /// State-space mask threshold.
    pub mask_min_particles: u32,
    /// Campaigns.
    pub campaigns: Vec<Campaign>,
    /// Samples in order.
    pub samples: Vec<SampleMeta>,
    /// Frames averaged per sample (version 2; absent: one frame each, v1 records).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames_per_sample: Option<Vec<u32>>,
    /// Whether the transport section follows the exits (version 2).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub transport: bool,
}

/// A binned DEM run (one or more campaigns on one mesh).
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Dataset name.
    pub name: String,
    /// The mesh.
    pub mesh: Mesh,
    /// Nominal sampling interval (s).
    pub sample_interval_s: f64,
    /// Eq. 8 threshold: cells with more than this many particles enter the RSD.
    pub rsd_min_particles: u32,
    /// Cells with fewer than this many particles are masked in the state space.
    pub mask_min_particles: u32,
    /// Campaigns.
    pub campaigns: Vec<Campaign>,
    /// Samples in order (campaign by campaign).
    pub samples: Vec<SampleMeta>,
    /// `n_samples · n_cells` cell statistics, sample-major.
    pub cells: Vec<CellStats>,
    /// Particle passages (full blender).
    pub exits: Vec<ExitRecord>,
    /// Frame averaging of the samples; `None`: one frame per sample, exact integer counts.
    pub averaging: Option<Averaging>,
    /// Measured cell-to-cell transport, one entry per sample; `None` when not measured.
    pub transport: Option<Vec<SampleTransport>>,
}

/// Which velocity component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Component {
    /// Axial.
    Ux = 0,
    /// Horizontal, across the axis.
    Uy = 1,
    /// Vertical.
    Uz = 2,
}

impl Component {
    /// The three components in order.
    pub const ALL: [Component; 3] = [Component::Ux, Component::Uy, Component::Uz];

    /// `u_x`, `u_y`, `u_z`.
    pub fn name(self) -> &'static str {
        ["u_x", "u_y", "u_z"][self as usize]
    }
}

impl Dataset {
    /// Number of cells.
    pub fn n_cells(&self) -> usize {
        self.mesh.n_cells()
    }

    /// Number of samples.
    pub fn n_samples(&self) -> usize {
        self.samples.len()
    }

    /// The cells of sample `s`.
    pub fn sample_cells(&self, s: usize) -> &[CellStats] {
        let n = self.n_cells();
        &self.cells[s * n..(s + 1) * n]
    }

    /// Runs of samples that share one rpm change (the change time `t_s − t_since_change_s`
    /// and the previous rpm, by [`field::RpmSchedule::query_at`]), never crossing a campaign
    /// boundary: a hold is one segment, and so is a ramp (its rpm varies inside it).
    pub fn segments(&self) -> Vec<Segment> {
        let mut out: Vec<Segment> = Vec::new();
        let mut change_t = f64::NAN;
        for (i, s) in self.samples.iter().enumerate() {
            let t0 = s.t_s - s.t_since_change_s;
            let same = out.last().is_some_and(|g| {
                g.end == i
                    && g.campaign == s.campaign
                    && g.prev_rpm.to_bits() == s.prev_rpm.to_bits()
                    && s.t_since_change_s > 0.0
                    && (t0 - change_t).abs() <= 1e-6 * self.sample_interval_s.max(1e-300)
            });
            match out.last_mut() {
                Some(g) if same => g.end = i + 1,
                _ => {
                    change_t = t0;
                    out.push(Segment {
                        start: i,
                        end: i + 1,
                        rpm: s.rpm,
                        prev_rpm: s.prev_rpm,
                        campaign: s.campaign,
                    })
                }
            }
        }
        out
    }

    /// Segment index of every sample.
    pub fn segment_of_sample(&self) -> Vec<usize> {
        let mut out = vec![0; self.n_samples()];
        for (g, seg) in self.segments().iter().enumerate() {
            out[seg.start..seg.end].fill(g);
        }
        out
    }

    /// Eq. 8 RSD of the material-1 fraction over `cells` holding more than `min_particles`.
    /// `None` when fewer than two cells qualify or the mean fraction is zero.
    pub fn rsd_of(cells: &[CellStats], min_particles: u32) -> Option<f64> {
        rsd(cells
            .iter()
            .filter(|c| c.total() > min_particles)
            .map(|c| f64::from(c.count[0]) / f64::from(c.total())))
    }

    /// Per-sample RSD (Eq. 8) over all cells with the given threshold.
    pub fn rsd_series(&self, min_particles: u32) -> Vec<Option<f64>> {
        (0..self.n_samples())
            .map(|s| Self::rsd_of(self.sample_cells(s), min_particles))
            .collect()
    }

    /// Per-sample RSD over the cells of axial slice `ix` only (the outlet slice of a full
    /// blender is `nx − 1`).
    pub fn slice_rsd_series(&self, ix: usize, min_particles: u32) -> Vec<Option<f64>> {
        let per = self.mesh.ny * self.mesh.nz;
        (0..self.n_samples())
            .map(|s| {
                let cells = self.sample_cells(s);
                cells
                    .get(ix * per..(ix + 1) * per)
                    .and_then(|c| Self::rsd_of(c, min_particles))
            })
            .collect()
    }

    /// The `n_samples × n_cells` matrix of mean velocity component `comp` (m/s), row-major.
    pub fn velocity(&self, comp: Component) -> Vec<f64> {
        self.cells
            .iter()
            .map(|c| f64::from(c.mean_u[comp as usize]))
            .collect()
    }

    /// Per-cell particle totals, `n_samples × n_cells`, row-major.
    pub fn totals(&self) -> Vec<u32> {
        self.cells.iter().map(CellStats::total).collect()
    }

    /// The header of this dataset (everything but the records).
    pub fn header(&self) -> Header {
        Header {
            format: "derom-dataset".into(),
            name: self.name.clone(),
            mesh: self.mesh.clone(),
            sample_interval_s: self.sample_interval_s,
            rsd_min_particles: self.rsd_min_particles,
            mask_min_particles: self.mask_min_particles,
            campaigns: self.campaigns.clone(),
            samples: self.samples.clone(),
            frames_per_sample: self.averaging.as_ref().map(|a| a.frames_per_sample.clone()),
            transport: self.transport.is_some(),
        }
    }

    /// The union of datasets on one mesh: campaigns, samples and exits in order, the
    /// campaign indices of the later datasets shifted. Mesh, sampling interval and both
    /// thresholds must agree, and campaign names must be distinct. `paths` name the sources
    /// in errors. This lets a new campaign join a stored dataset whose raw dumps are gone.
    pub fn merge(name: &str, parts: &[(Dataset, PathBuf)]) -> Result<Dataset> {
        let Some((first, _)) = parts.first() else {
            return Err(DemError::InvalidParameter {
                name: "merge",
                msg: "needs at least one dataset".into(),
            });
        };
        let mut out = Dataset {
            name: name.to_string(),
            mesh: first.mesh.clone(),
            sample_interval_s: first.sample_interval_s,
            rsd_min_particles: first.rsd_min_particles,
            mask_min_particles: first.mask_min_particles,
            campaigns: Vec::new(),
            samples: Vec::new(),
            cells: Vec::new(),
            exits: Vec::new(),
            averaging: None,
            transport: None,
        };
        // Averaging is kept when any part has it (the others as one frame per sample);
        // transport only when every part has it.
        let mut averaging = parts
            .iter()
            .any(|(d, _)| d.averaging.is_some())
            .then(Averaging::default);
        let mut transport = parts
            .iter()
            .all(|(d, _)| d.transport.is_some())
            .then(Vec::new);
        for (d, path) in parts {
            let differs = |field: &str, a: String, b: String| {
                DemError::format(
                    path,
                    field,
                    format!("{a} differs from the first dataset's {b}"),
                )
            };
            if d.mesh != first.mesh {
                return Err(differs(
                    "mesh",
                    format!("{:?}", d.mesh),
                    format!("{:?}", first.mesh),
                ));
            }
            // The interval is the median spacing of each run's frames: equal to round-off.
            if (d.sample_interval_s - first.sample_interval_s).abs()
                > 1e-9 * first.sample_interval_s.abs()
            {
                return Err(differs(
                    "sample_interval_s",
                    d.sample_interval_s.to_string(),
                    first.sample_interval_s.to_string(),
                ));
            }
            if (d.rsd_min_particles, d.mask_min_particles)
                != (first.rsd_min_particles, first.mask_min_particles)
            {
                return Err(differs(
                    "thresholds",
                    format!("{} / {}", d.rsd_min_particles, d.mask_min_particles),
                    format!("{} / {}", first.rsd_min_particles, first.mask_min_particles),
                ));
            }
            let shift = u32::try_from(out.campaigns.len())
                .map_err(|_| DemError::format(path, "campaigns", "too many campaigns"))?;
            for c in &d.campaigns {
                if out.campaigns.iter().any(|o| o.name == c.name) {
                    return Err(DemError::format(
                        path,
                        "campaigns",
                        format!("campaign {:?} is already in an earlier dataset", c.name),
                    ));
                }
                out.campaigns.push(c.clone());
            }
            out.samples.extend(d.samples.iter().map(|s| SampleMeta {
                campaign: s.campaign + shift,
                ..s.clone()
            }));
            out.cells.extend_from_slice(&d.cells);
            out.exits.extend(d.exits.iter().map(|e| ExitRecord {
                campaign: e.campaign + shift,
                ..*e
            }));
            if let Some(a) = &mut averaging {
                let own = d
                    .averaging
                    .clone()
                    .unwrap_or_else(|| Averaging::single_frames(d.n_samples(), &d.cells));
                a.frames_per_sample.extend(own.frames_per_sample);
                a.mean_count.extend(own.mean_count);
            }
            if let (Some(t), Some(dt)) = (&mut transport, &d.transport) {
                t.extend_from_slice(dt);
            }
        }
        out.averaging = averaging;
        out.transport = transport;
        out.validate(Path::new(name))?;
        Ok(out)
    }

    /// Check every invariant the downstream code relies on; `path` names the source in errors.
    #[cfg_attr(
        not(test),
        deny(
            clippy::unwrap_used,
            clippy::expect_used,
            clippy::indexing_slicing,
            clippy::panic
        )
    )]
    pub fn validate(&self, path: &Path) -> Result<()> {
        self.mesh
            .check()
            .map_err(|e| DemError::format(path, "mesh", e.to_string()))?;
        let n = self.n_cells();
        if self.samples.len().checked_mul(n) != Some(self.cells.len()) {
            return Err(DemError::format(
                path,
                "cells",
                format!(
                    "{} cell records for {} samples x {n} cells",
                    self.cells.len(),
                    self.samples.len()
                ),
            ));
        }
        if !(self.sample_interval_s.is_finite() && self.sample_interval_s > 0.0) {
            return Err(DemError::format(
                path,
                "sample_interval_s",
                "must be finite and > 0",
            ));
        }
        if n_exits_total(&self.campaigns) != Some(self.exits.len() as u64) {
            return Err(DemError::format(
                path,
                "exits",
                "count differs from campaigns' n_exits",
            ));
        }
        let mut prev: Option<&SampleMeta> = None;
        for (i, s) in self.samples.iter().enumerate() {
            let f = |field: &str| format!("samples[{i}].{field}");
            if s.campaign as usize >= self.campaigns.len() {
                return Err(DemError::format(path, f("campaign"), "no such campaign"));
            }
            for (name, v) in [
                ("t_s", s.t_s),
                ("rpm", s.rpm),
                ("prev_rpm", s.prev_rpm),
                ("t_since_change_s", s.t_since_change_s),
            ] {
                if !v.is_finite() {
                    return Err(DemError::format(
                        path,
                        f(name),
                        format!("non-finite value {v}"),
                    ));
                }
            }
            if s.rpm < 0.0 || s.prev_rpm < 0.0 || s.t_since_change_s < 0.0 {
                return Err(DemError::format(
                    path,
                    f("rpm"),
                    "rpm and time since change must be >= 0",
                ));
            }
            if let Some(p) = prev {
                if p.campaign == s.campaign && s.t_s <= p.t_s {
                    return Err(DemError::format(
                        path,
                        f("t_s"),
                        format!("time {} not after {}", s.t_s, p.t_s),
                    ));
                }
                if p.campaign > s.campaign {
                    return Err(DemError::format(
                        path,
                        f("campaign"),
                        "campaigns out of order",
                    ));
                }
            }
            prev = Some(s);
        }
        for (k, c) in self.cells.iter().enumerate() {
            if c.mean_u
                .iter()
                .chain(c.var_u.iter())
                .any(|v| !v.is_finite())
            {
                return Err(DemError::format(
                    path,
                    format!("cells[sample {}, cell {}]", k / n.max(1), k % n.max(1)),
                    "non-finite velocity statistic",
                ));
            }
            if c.var_u.iter().any(|v| *v < 0.0) {
                return Err(DemError::format(
                    path,
                    format!("cells[{k}]"),
                    "negative variance",
                ));
            }
            // `CellStats::total` adds the two counts in u32.
            if c.count[0].checked_add(c.count[1]).is_none() {
                return Err(DemError::format(
                    path,
                    format!("cells[{k}]"),
                    "particle count overflows u32",
                ));
            }
        }
        for (k, e) in self.exits.iter().enumerate() {
            if !(e.entry_s.is_finite() && e.exit_s.is_finite())
                || e.exit_s < e.entry_s
                || e.campaign as usize >= self.campaigns.len()
            {
                return Err(DemError::format(
                    path,
                    format!("exits[{k}]"),
                    "bad exit record",
                ));
            }
        }
        if let Some(a) = &self.averaging {
            a.check(self.samples.len(), &self.cells, path)?;
        }
        if let Some(tr) = &self.transport {
            if tr.len() != self.samples.len() {
                return Err(DemError::format(
                    path,
                    "transport",
                    format!("{} entries for {} samples", tr.len(), self.samples.len()),
                ));
            }
            for (s, t) in tr.iter().enumerate() {
                t.check(n, s, path)?;
            }
        }
        Ok(())
    }

    /// Write atomically: to `path.tmp`, then rename.
    pub fn write(&self, path: &Path) -> Result<()> {
        self.validate(path)?;
        crate::io::write_atomic(path, |w| self.write_to(w))
    }

    fn write_to(&self, w: &mut dyn Write) -> std::io::Result<()> {
        w.write_all(MAGIC)?;
        w.write_all(&FORMAT_VERSION.to_le_bytes())?;
        let mut gz = flate2::write::GzEncoder::new(BufWriter::new(w), flate2::Compression::new(6));
        let header = serde_json::to_vec(&self.header()).map_err(std::io::Error::other)?;
        gz.write_all(&(header.len() as u64).to_le_bytes())?;
        gz.write_all(&header)?;
        let mut rec = [0u8; 40];
        let means = self.averaging.as_ref().map(|a| &a.mean_count);
        let len = if means.is_some() { 40 } else { 32 };
        for (i, c) in self.cells.iter().enumerate() {
            rec[0..4].copy_from_slice(&c.count[0].to_le_bytes());
            rec[4..8].copy_from_slice(&c.count[1].to_le_bytes());
            for k in 0..3 {
                rec[8 + 4 * k..12 + 4 * k].copy_from_slice(&c.mean_u[k].to_le_bytes());
                rec[20 + 4 * k..24 + 4 * k].copy_from_slice(&c.var_u[k].to_le_bytes());
            }
            if let Some(m) = means {
                rec[32..36].copy_from_slice(&m[i][0].to_le_bytes());
                rec[36..40].copy_from_slice(&m[i][1].to_le_bytes());
            }
            gz.write_all(&rec[..len])?;
        }
        let mut rec = [0u8; 24];
        for e in &self.exits {
            rec[0..8].copy_from_slice(&e.entry_s.to_le_bytes());
            rec[8..16].copy_from_slice(&e.exit_s.to_le_bytes());
            rec[16..20].copy_from_slice(&e.material.to_le_bytes());
            rec[20..24].copy_from_slice(&e.campaign.to_le_bytes());
            gz.write_all(&rec)?;
        }
        if let Some(tr) = &self.transport {
            transport::write_section(tr, &mut gz)?;
        }
        gz.finish()?.flush()
    }

    /// Read and validate a dataset file.
    pub fn read(path: &Path) -> Result<Dataset> {
        let f = std::fs::File::open(path).map_err(|e| DemError::io(path, e))?;
        Self::read_from(BufReader::new(f), path)
    }

    /// Read and validate a dataset from any reader; `path` names it in errors.
    #[cfg_attr(
        not(test),
        deny(
            clippy::unwrap_used,
            clippy::expect_used,
            clippy::indexing_slicing,
            clippy::panic
        )
    )]
    pub fn read_from(mut r: impl Read, path: &Path) -> Result<Dataset> {
        let fmt = |field: &str, msg: String| DemError::format(path, field, msg);
        let mut magic = [0u8; 8];
        let mut version = [0u8; 4];
        r.read_exact(&mut magic)
            .and_then(|()| r.read_exact(&mut version))
            .map_err(|e| fmt("magic", format!("cannot read the 12-byte preamble: {e}")))?;
        if &magic != MAGIC {
            return Err(fmt("magic", "not a derom dataset (bad magic)".into()));
        }
        let version = u32::from_le_bytes(version);
        if !(MIN_FORMAT_VERSION..=FORMAT_VERSION).contains(&version) {
            return Err(DemError::Version {
                path: path.into(),
                found: version,
                expected: FORMAT_VERSION,
            });
        }
        let mut gz = BufReader::new(flate2::read::GzDecoder::new(r));
        let mut len = [0u8; 8];
        gz.read_exact(&mut len)
            .map_err(|e| fmt("header length", e.to_string()))?;
        let len = u64::from_le_bytes(len);
        if len > MAX_HEADER_BYTES {
            return Err(fmt(
                "header length",
                format!("{len} bytes exceeds the {MAX_HEADER_BYTES}-byte limit"),
            ));
        }
        let mut json = Vec::new();
        (&mut gz)
            .take(len)
            .read_to_end(&mut json)
            .map_err(|e| fmt("header", e.to_string()))?;
        if json.len() as u64 != len {
            return Err(fmt(
                "header",
                format!("file ends after {} of {len} header bytes", json.len()),
            ));
        }
        let h: Header = serde_json::from_slice(&json).map_err(|e| fmt("header", e.to_string()))?;
        if h.format != "derom-dataset" {
            return Err(fmt(
                "format",
                format!("expected \"derom-dataset\", found {:?}", h.format),
            ));
        }
        h.mesh
            .check()
            .map_err(|e| DemError::format(path, "mesh", e.to_string()))?;
        if version < 2 && (h.frames_per_sample.is_some() || h.transport) {
            return Err(fmt(
                "header",
                "frames_per_sample and transport need format version 2".into(),
            ));
        }
        let averaged = h.frames_per_sample.is_some();
        let n_rec = h
            .samples
            .len()
            .checked_mul(h.mesh.n_cells())
            .ok_or_else(|| {
                fmt(
                    "cells",
                    format!(
                        "{} samples x {} cells overflows the record count",
                        h.samples.len(),
                        h.mesh.n_cells()
                    ),
                )
            })?;
        if n_rec as u64 > MAX_CELL_RECORDS {
            return Err(fmt(
                "cells",
                format!(
                    "{} samples x {} cells = {n_rec} records exceeds the {MAX_CELL_RECORDS}-record \
                     limit",
                    h.samples.len(),
                    h.mesh.n_cells()
                ),
            ));
        }
        let mut cells = Vec::new();
        let mut mean_count = Vec::new();
        // One cell record: eight little-endian 4-byte words, ten with mean counts.
        let mut rec = [[0u8; 4]; 10];
        let words = if averaged { 10 } else { 8 };
        for k in 0..n_rec {
            let buf = rec
                .as_flattened_mut()
                .get_mut(..4 * words)
                .ok_or_else(|| fmt("cells", "record size".into()))?;
            gz.read_exact(buf)
                .map_err(|e| fmt("cells", format!("record {k} of {n_rec}: {e}")))?;
            let [n1, n2, mx, my, mz, vx, vy, vz, m1, m2] = rec;
            cells.push(CellStats {
                count: [u32::from_le_bytes(n1), u32::from_le_bytes(n2)],
                mean_u: [mx, my, mz].map(f32::from_le_bytes),
                var_u: [vx, vy, vz].map(f32::from_le_bytes),
            });
            if averaged {
                mean_count.push([m1, m2].map(f32::from_le_bytes));
            }
        }
        let n_exits = n_exits_total(&h.campaigns)
            .ok_or_else(|| fmt("exits", "the campaigns' n_exits overflow u64".into()))?;
        let mut exits = Vec::new();
        // One exit record: six little-endian 4-byte words (two f64 in two words each).
        let mut rec = [[0u8; 4]; 6];
        for k in 0..n_exits {
            gz.read_exact(rec.as_flattened_mut())
                .map_err(|e| fmt("exits", format!("record {k} of {n_exits}: {e}")))?;
            let [entry_lo, entry_hi, exit_lo, exit_hi, material, campaign] = rec;
            exits.push(ExitRecord {
                entry_s: f64_le(entry_lo, entry_hi),
                exit_s: f64_le(exit_lo, exit_hi),
                material: u32::from_le_bytes(material),
                campaign: u32::from_le_bytes(campaign),
            });
        }
        let transport = if h.transport {
            Some(transport::read_section(
                &mut gz,
                h.samples.len(),
                h.mesh.n_cells(),
                path,
            )?)
        } else {
            None
        };
        let mut rest = [0u8; 1];
        match gz.read(&mut rest) {
            Ok(0) => {}
            Ok(_) => return Err(fmt("end", "trailing bytes after the last record".into())),
            Err(e) => return Err(fmt("end", e.to_string())),
        }
        let ds = Dataset {
            name: h.name,
            mesh: h.mesh,
            sample_interval_s: h.sample_interval_s,
            rsd_min_particles: h.rsd_min_particles,
            mask_min_particles: h.mask_min_particles,
            campaigns: h.campaigns,
            samples: h.samples,
            cells,
            exits,
            averaging: h.frames_per_sample.map(|f| Averaging {
                frames_per_sample: f,
                mean_count,
            }),
            transport,
        };
        ds.validate(path)?;
        Ok(ds)
    }
}

/// The little-endian f64 whose low four bytes are `lo` and high four bytes `hi`.
fn f64_le(lo: [u8; 4], hi: [u8; 4]) -> f64 {
    let ([a, b, c, d], [e, f, g, h]) = (lo, hi);
    f64::from_le_bytes([a, b, c, d, e, f, g, h])
}

/// Total exit records of `campaigns`, `None` when the sum overflows u64.
fn n_exits_total(campaigns: &[Campaign]) -> Option<u64> {
    campaigns
        .iter()
        .try_fold(0u64, |sum, c| sum.checked_add(c.n_exits))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{dataset, SyntheticSpec};

    fn small() -> Dataset {
        let mut ds = dataset(&SyntheticSpec {
            mesh: (2, 3, 3),
            samples_per_level: 5,
            levels: vec![50.0, 100.0, 70.0],
            ..Default::default()
        });
        ds.campaigns[0].n_exits = 2;
        ds.exits = vec![
            ExitRecord {
                entry_s: 0.1,
                exit_s: 0.9,
                material: 1,
                campaign: 0,
            },
            ExitRecord {
                entry_s: 0.2,
                exit_s: 1.3,
                material: 2,
                campaign: 0,
            },
        ];
        ds.samples[3].outlet = Some(OutletSample { count: [4, 5] });
        ds
    }

    fn bytes(ds: &Dataset) -> Vec<u8> {
        let mut v = Vec::new();
        ds.write_to(&mut v).unwrap();
        v
    }

    #[test]
    fn merge_concatenates_and_shifts_campaign_indices() {
        let spec = SyntheticSpec {
            mesh: (2, 2, 2),
            samples_per_level: 3,
            ..SyntheticSpec::default()
        };
        let a = dataset(&spec);
        let mut b = dataset(&SyntheticSpec { seed: 9, ..spec });
        for c in &mut b.campaigns {
            c.name.push_str("-b");
        }
        let m = Dataset::merge("m", &[(a.clone(), "a".into()), (b.clone(), "b".into())]).unwrap();
        assert_eq!(m.n_samples(), a.n_samples() + b.n_samples());
        assert_eq!(m.campaigns.len(), a.campaigns.len() + b.campaigns.len());
        let shift = a.campaigns.len() as u32;
        let k = a.n_samples();
        assert_eq!(m.samples[k].campaign, b.samples[0].campaign + shift);
        assert_eq!(m.sample_cells(k), b.sample_cells(0));
        assert_eq!(
            m.campaigns[m.samples[k].campaign as usize].name,
            b.campaigns[0].name
        );
        // The same campaign twice, or another mesh, is refused.
        assert!(Dataset::merge("m", &[(a.clone(), "a".into()), (a.clone(), "a2".into())]).is_err());
        let mut c = b;
        c.mesh.nx = 3;
        assert!(Dataset::merge("m", &[(a, "a".into()), (c, "c".into())]).is_err());
    }

    #[test]
    fn round_trip_is_exact() {
        let ds = small();
        let b = bytes(&ds);
        let back = Dataset::read_from(&b[..], Path::new("mem")).unwrap();
        assert_eq!(back, ds);
        assert_eq!(bytes(&back), b);
        let dir = std::env::temp_dir().join(format!("derom-ds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.drds");
        ds.write(&p).unwrap();
        assert_eq!(Dataset::read(&p).unwrap(), ds);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// `small()` with frame averaging and transport counts, as a v2 ingest writes them.
    fn small_v2() -> Dataset {
        let mut ds = small();
        let n = ds.n_cells();
        let mut av = Averaging::single_frames(ds.n_samples(), &ds.cells);
        av.frames_per_sample.fill(5);
        av.mean_count[0] = [f32::from(ds.cells[0].count[0] as u16) + 0.4, 3.0];
        ds.cells[0].count[1] = 3;
        av.mean_count[1] = [
            ds.cells[1].count[0] as f32 - 0.2,
            ds.cells[1].count[1] as f32,
        ];
        ds.averaging = Some(av);
        let tr = (0..ds.n_samples())
            .map(|s| {
                let mut t = SampleTransport {
                    intervals: 5,
                    duration_s: 0.1,
                    source: vec![2.0; n],
                    stay: vec![10; n],
                    exits: vec![0; n],
                    entries: vec![0; n],
                    moves: Vec::new(),
                };
                if s % 2 == 0 {
                    t.stay[0] = 7;
                    t.exits[0] = 1;
                    t.moves = vec![
                        Move {
                            from: 0,
                            to: 1,
                            count: 1,
                        },
                        Move {
                            from: 0,
                            to: 5,
                            count: 1,
                        },
                    ];
                    t.entries[3] = 2;
                }
                t
            })
            .collect();
        ds.transport = Some(tr);
        ds
    }

    #[test]
    fn v2_round_trip_is_exact_and_v1_files_still_read() {
        let ds = small_v2();
        ds.validate(Path::new("v2")).unwrap();
        let b = bytes(&ds);
        assert_eq!(b[8..12], 2u32.to_le_bytes());
        let back = Dataset::read_from(&b[..], Path::new("mem")).unwrap();
        assert_eq!(back, ds);
        assert_eq!(bytes(&back), b);
        assert_eq!(back.frames_in_sample(3), 5);
        let sum = back.transport_summary().unwrap();
        // Cells 0 -> 1 share a face; 0 -> 5 (mesh 2x3x3: (0,1,2)) do not.
        assert_eq!((sum.moves, sum.non_neighbour), (16, 8));
        assert!((sum.non_neighbour_share().unwrap() - 0.5).abs() < 1e-12);
        // A v1 file: the same records (no averaging, no transport) under version 1.
        let v1 = small();
        let mut b1 = bytes(&v1);
        b1[8..12].copy_from_slice(&1u32.to_le_bytes());
        let back = Dataset::read_from(&b1[..], Path::new("v1.drds")).unwrap();
        assert_eq!(back, v1);
        assert!(back.averaging.is_none() && back.transport.is_none());
        assert_eq!(back.frames_in_sample(0), 1);
        // Integer counts as f64: exact.
        let mc = back.mean_count(0, 2).map(|x| x as u32);
        assert_eq!(mc, v1.cells[2].count);
        // A version-1 preamble over v2 content is refused.
        let mut b = bytes(&ds);
        b[8..12].copy_from_slice(&1u32.to_le_bytes());
        let e = Dataset::read_from(&b[..], Path::new("x.drds"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.drds") && e.contains("version 2"), "{e}");
        // Merging v1 and v2: averaging kept (v1 as single frames), transport dropped.
        let mut other = small();
        other.campaigns[0].name = "other".into();
        let m = Dataset::merge("m", &[(ds.clone(), "a".into()), (other, "b".into())]).unwrap();
        assert_eq!(m.frames_in_sample(0), 5);
        assert_eq!(m.frames_in_sample(ds.n_samples()), 1);
        assert!(m.transport.is_none());
    }

    #[test]
    fn hostile_v2_fields_are_refused() {
        let ds = small_v2();
        // Mean counts that do not round to the stored counts.
        let mut bad = ds.clone();
        bad.averaging.as_mut().unwrap().mean_count[2][0] += 0.7;
        let e = bad.validate(Path::new("x")).unwrap_err().to_string();
        assert!(e.contains("mean_count[2]"), "{e}");
        // A transport section claiming more moves than cell pairs: refused before reading.
        let b = bytes(&ds);
        let mut gz = flate2::read::GzDecoder::new(&b[12..]);
        let mut raw = Vec::new();
        gz.read_to_end(&mut raw).unwrap();
        let n = ds.n_cells();
        let exits = 24 * ds.exits.len();
        let start = raw.len() - transport_bytes(&ds);
        assert_eq!(
            start,
            8 + raw_header_len(&raw) + 40 * n * ds.n_samples() + exits
        );
        raw[start + 12..start + 16].copy_from_slice(&u32::MAX.to_le_bytes());
        let mut v = b[..12].to_vec();
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&raw).unwrap();
        v.extend(enc.finish().unwrap());
        let e = Dataset::read_from(&v[..], Path::new("t.drds"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("transport[0]") && e.contains("cell pairs"),
            "{e}"
        );
        // Truncated inside the transport section.
        raw.truncate(start + 20);
        let mut v = b[..12].to_vec();
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&raw).unwrap();
        v.extend(enc.finish().unwrap());
        assert!(Dataset::read_from(&v[..], Path::new("t.drds")).is_err());
    }

    fn raw_header_len(raw: &[u8]) -> usize {
        u64::from_le_bytes(raw[..8].try_into().unwrap()) as usize
    }

    fn transport_bytes(ds: &Dataset) -> usize {
        let tr = ds.transport.as_ref().unwrap();
        tr.iter()
            .map(|t| 16 + 16 * ds.n_cells() + 12 * t.moves.len())
            .sum()
    }

    #[test]
    fn segments_follow_rpm_changes() {
        let ds = small();
        let s = ds.segments();
        assert_eq!(s.len(), 3);
        assert_eq!((s[1].start, s[1].end, s[1].prev_rpm), (5, 10, 50.0));
    }

    #[test]
    fn rsd_of_values_near_their_mean_is_accurate() {
        // 1 + 1e-9·{−1, 0, 1}: σ = 1e-9 exactly, mean 1; a one-pass Σx² form loses it.
        let r = rsd([1.0 - 1e-9, 1.0, 1.0 + 1e-9]).unwrap();
        assert!((r - 1e-9).abs() < 1e-15, "{r}");
        assert!(rsd([0.3]).is_none());
        assert!(rsd([-1.0, -2.0]).is_none());
    }

    #[test]
    fn rsd_matches_equation_8_by_hand() {
        // Fractions 0.2, 0.4, 0.6 (cells of 50 particles); a 10-particle cell is excluded.
        let c = |n1: u32, n: u32| CellStats {
            count: [n1, n - n1],
            ..Default::default()
        };
        let cells = [c(10, 50), c(20, 50), c(30, 50), c(10, 10)];
        let rsd = Dataset::rsd_of(&cells, 30).unwrap();
        // mean 0.4, sample std 0.2 → RSD 0.5.
        assert!((rsd - 0.5).abs() < 1e-12);
        assert!(Dataset::rsd_of(&cells[..1], 30).is_none());
    }

    #[test]
    fn malformed_files_give_clear_errors() {
        let ds = small();
        let b = bytes(&ds);
        let err = |v: &[u8]| {
            Dataset::read_from(v, Path::new("f.drds"))
                .unwrap_err()
                .to_string()
        };
        assert!(err(b"NOTADATASET!").contains("bad magic"));
        let mut v = b.clone();
        v[8] = 9;
        assert!(err(&v).contains("format version 9"));
        assert!(err(&b[..b.len() / 2]).contains("f.drds"));
        assert!(err(&b[..5]).contains("preamble"));
        // NaN in a velocity, cell count off, times not increasing: refused on write and read.
        let mut bad = ds.clone();
        bad.cells[4].mean_u[1] = f32::NAN;
        assert!(bad
            .validate(Path::new("x"))
            .unwrap_err()
            .to_string()
            .contains("non-finite"));
        let mut bad = ds.clone();
        bad.cells.pop();
        assert!(bad
            .validate(Path::new("x"))
            .unwrap_err()
            .to_string()
            .contains("cell records"));
        let mut bad = ds.clone();
        bad.samples[2].t_s = bad.samples[1].t_s;
        assert!(bad
            .validate(Path::new("x"))
            .unwrap_err()
            .to_string()
            .contains("samples[2].t_s"));
        let mut bytes_bad = Vec::new();
        bad.write_to(&mut bytes_bad).unwrap();
        assert!(err(&bytes_bad).contains("samples[2].t_s"));
    }

    #[test]
    fn huge_claimed_header_is_refused_without_allocating() {
        let mut v = MAGIC.to_vec();
        v.extend(FORMAT_VERSION.to_le_bytes());
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(&(1u64 << 40).to_le_bytes()).unwrap();
        v.extend(gz.finish().unwrap());
        let e = Dataset::read_from(&v[..], Path::new("h"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("exceeds"), "{e}");
    }

    #[test]
    fn mesh_whose_cell_count_overflows_is_refused() {
        // 2^22 cells per axis: nx·ny·nz = 2^66 overflowed usize (a panic in debug builds,
        // a wrapped count of 0 in release) before the check was done in checked arithmetic.
        let mut ds = small();
        ds.mesh.nx = 1 << 22;
        ds.mesh.ny = 1 << 22;
        ds.mesh.nz = 1 << 22;
        let e = Dataset::read_from(&bytes(&ds)[..], Path::new("m.drds"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("mesh") && e.contains("2^24"), "{e}");
        assert!(ds.validate(Path::new("m")).is_err());
    }

    #[test]
    fn a_header_claiming_more_than_the_record_limit_is_refused_before_reading_records() {
        // 2^24 cells x 17 samples = 2^28 + 2^24 records: refused from the header alone.
        let mut ds = small();
        ds.mesh.nx = 256;
        ds.mesh.ny = 256;
        ds.mesh.nz = 256;
        let s0 = ds.samples[0].clone();
        ds.samples = vec![s0; 17];
        let e = Dataset::read_from(&bytes(&ds)[..], Path::new("big.drds"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("big.drds") && e.contains("record limit"), "{e}");
    }

    #[test]
    fn exit_counts_whose_sum_overflows_are_refused() {
        // Two campaigns claiming u64::MAX and 3 exits: the sum overflowed u64 (a panic in
        // debug builds; in release it wrapped to 2, the records present, and validated).
        let mut ds = small();
        let mut c = ds.campaigns[0].clone();
        c.name.push_str("-b");
        ds.campaigns.push(c);
        ds.campaigns[0].n_exits = u64::MAX;
        ds.campaigns[1].n_exits = 3;
        let e = Dataset::read_from(&bytes(&ds)[..], Path::new("x.drds"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("exits") && e.contains("overflow"), "{e}");
        assert!(ds.validate(Path::new("x")).is_err());
    }

    #[test]
    fn cell_counts_whose_total_overflows_are_refused() {
        // `CellStats::total` (used by every RSD and `totals`) adds the counts in u32.
        let mut ds = small();
        ds.cells[3].count = [u32::MAX, 1];
        let e = Dataset::read_from(&bytes(&ds)[..], Path::new("c.drds"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cells[3]") && e.contains("overflows"), "{e}");
    }

    #[test]
    fn mesh_locate_wraps_periodic_x_and_rejects_outside() {
        let m = Mesh {
            geometry: "t".into(),
            nx: 4,
            ny: 2,
            nz: 2,
            lo: [0.0, -1.0, -1.0],
            hi: [0.04, 1.0, 1.0],
            periodic_x: true,
        };
        assert_eq!(m.locate([0.04 + 1e-6, 0.5, 0.5]), Some(m.index(0, 1, 1)));
        assert_eq!(m.locate([-1e-6, -0.5, 0.5]), Some(m.index(3, 0, 1)));
        assert_eq!(m.locate([0.01, 1.5, 0.0]), None);
        assert_eq!(m.locate([0.01, 1.0, 1.0]), Some(m.index(1, 1, 1)));
    }
}
