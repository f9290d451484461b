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
//! # On-disk format, version 2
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
//!
//! # On-disk format, version 3
//! As version 2 (format version = 3), plus the optional header key
//! `"transport_stays": bool` (default false). With it, each sample's transport record
//! ends with `u32 n_stays` and `n_stays x 12 bytes: u32 cell, u32 bin, u32 count`
//! (sorted by (cell, bin); [`Stay`]).
//!
//! # On-disk format, version 4 (written by this build; versions 1 to 3 are still read)
//! The header and the exit records as version 3; the cell records and the transport
//! section packed: integer sums for time-averaged counts, one byte for an empty cell,
//! varints and cell deltas for the transport counts. Lossless: every value reads back bit
//! for bit as the version-3 form would give it (the layout is in `dataset/packed.rs`).
//!
//! A version-1 file reads as one frame per sample ([`Dataset::averaging`] `None`: the
//! integer counts are the means) without transport ([`Dataset::transport`] `None`), a
//! version-2 file without stays ([`SampleTransport::stays`] `None`).
//! The sums of cell and move records are bounded by [`MAX_CELL_RECORDS`] each.
//!
//! Cells with no particles carry zero mean and variance. Readers never allocate from a
//! count in the file before the bytes are there: records are read one at a time.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use field::{rsd, Mesh, RpmPoint};

mod averaging;
mod format;
mod join;
mod packed;
mod transport;

pub use averaging::{se_fraction, se_mean, Averaging};
pub use transport::{
    stay_bin, stay_bin_range, Move, SampleTransport, Stay, TransportSummary, CENSORED_BIN,
};

/// File magic of a dataset.
pub const MAGIC: &[u8; 8] = b"DEROMDS\n";
/// The dataset format version this build writes (it reads this and [`MIN_FORMAT_VERSION`]).
pub const FORMAT_VERSION: u32 = 4;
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
    /// Whether each sample's transport record carries its stays (version 3).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub transport_stays: bool,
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

    /// Whether the transport counts carry the stays of every sample (format version 3).
    pub fn stays_recorded(&self) -> bool {
        self.transport
            .as_ref()
            .is_some_and(|t| !t.is_empty() && t.iter().all(|x| x.stays.is_some()))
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
            transport_stays: self.stays_recorded(),
        }
    }
}

#[cfg(test)]
mod tests;
