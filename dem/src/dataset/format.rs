//! The `.drds` reader and writer of a [`Dataset`] (format described in [`crate::dataset`]),
//! the invariant check every reader and writer applies, and the merge of datasets (the join
//! of one campaign's parts is in `join.rs`).

use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use super::{packed, transport};
use super::{
    Averaging, Campaign, CellStats, Dataset, ExitRecord, Header, SampleMeta, FORMAT_VERSION, MAGIC,
    MAX_CELL_RECORDS, MAX_HEADER_BYTES, MIN_FORMAT_VERSION,
};
use crate::error::{DemError, Result};

impl Dataset {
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
        // Stays only where every part recorded them.
        if let Some(t) = &mut transport {
            if !t.iter().all(|x| x.stays.is_some()) {
                for x in t.iter_mut() {
                    x.stays = None;
                }
            }
        }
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
            let with = tr.iter().filter(|t| t.stays.is_some()).count();
            if with != 0 && with != tr.len() {
                return Err(DemError::format(
                    path,
                    "transport",
                    format!("stays recorded in {with} of {} samples", tr.len()),
                ));
            }
        }
        Ok(())
    }

    /// Write atomically: to `path.tmp`, then rename.
    pub fn write(&self, path: &Path) -> Result<()> {
        self.validate(path)?;
        crate::io::write_atomic(path, |w| self.write_to(w))
    }

    /// Write the current format ([`FORMAT_VERSION`], packed records).
    pub(super) fn write_to(&self, w: &mut dyn Write) -> std::io::Result<()> {
        self.write_to_version(w, FORMAT_VERSION)
    }

    /// Write format `version`: 4 packs the records (`packed.rs`); 1 to 3 share the
    /// fixed-width records (kept for tests of the older readers), and the caller sees to
    /// it that the content fits the version.
    pub(super) fn write_to_version(&self, w: &mut dyn Write, version: u32) -> std::io::Result<()> {
        w.write_all(MAGIC)?;
        w.write_all(&version.to_le_bytes())?;
        let mut gz = flate2::write::GzEncoder::new(BufWriter::new(w), flate2::Compression::new(6));
        let header = serde_json::to_vec(&self.header()).map_err(std::io::Error::other)?;
        gz.write_all(&(header.len() as u64).to_le_bytes())?;
        gz.write_all(&header)?;
        let means = self.averaging.as_ref().map(|a| &a.mean_count);
        if version >= 4 {
            let n = self.n_cells().max(1);
            for (s, cells) in self.cells.chunks(n).enumerate() {
                let averaged = self.averaging.as_ref().map(|a| {
                    let f = a.frames_per_sample.get(s).copied().unwrap_or(1);
                    (f, a.mean_count.get(s * n..(s + 1) * n).unwrap_or(&[]))
                });
                packed::write_cells(&mut gz, cells, averaged)?;
            }
        } else {
            let mut rec = [0u8; 40];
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
            if version >= 4 {
                packed::write_transport(&mut gz, tr, self.stays_recorded())?;
            } else {
                transport::write_section(tr, self.stays_recorded(), &mut gz)?;
            }
        }
        gz.finish()?.flush()
    }

    /// Read and validate a dataset file.
    pub fn read(path: &Path) -> Result<Dataset> {
        let f = std::fs::File::open(path).map_err(|e| DemError::io(path, e))?;
        Self::read_from(BufReader::new(f), path)
    }

    /// Read and validate a dataset from any reader; `path` names it in errors.
    pub fn read_from(r: impl Read, path: &Path) -> Result<Dataset> {
        Self::read_impl(r, path, false)
    }

    /// The header of a dataset file only: mesh, thresholds, campaigns and samples, with
    /// no cells, exits, frame averaging or transport (the records are not decoded). For
    /// what needs only those (a cached ROM's campaign schedule, feed and particle size, and
    /// the DEM comparison with a digest of the cells kept elsewhere); anything that
    /// reads cells needs [`Dataset::read_from`]. The header is checked as there, and every
    /// sample's campaign index against the campaigns.
    pub fn read_header_from(r: impl Read, path: &Path) -> Result<Dataset> {
        Self::read_impl(r, path, true)
    }

    #[cfg_attr(
        not(test),
        deny(
            clippy::unwrap_used,
            clippy::expect_used,
            clippy::indexing_slicing,
            clippy::panic
        )
    )]
    fn read_impl(mut r: impl Read, path: &Path, header_only: bool) -> Result<Dataset> {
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
        if h.transport_stays && (version < 3 || !h.transport) {
            return Err(fmt(
                "header",
                "transport_stays needs format version 3 and the transport section".into(),
            ));
        }
        if header_only {
            if let Some(k) = h
                .samples
                .iter()
                .position(|x| x.campaign as usize >= h.campaigns.len())
            {
                return Err(fmt(
                    "samples",
                    format!("sample {k}: campaign index out of range"),
                ));
            }
            return Ok(header_dataset(h).0);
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
        if version >= 4 {
            let n = h.mesh.n_cells();
            for s in 0..h.samples.len() {
                let frames = h
                    .frames_per_sample
                    .as_ref()
                    .map(|f| f.get(s).copied().unwrap_or(1));
                packed::read_cells(
                    &mut gz,
                    n,
                    frames,
                    &mut cells,
                    &mut mean_count,
                    (s * n, n_rec),
                    path,
                )?;
            }
        } else {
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
        let (ns, nc, stays) = (h.samples.len(), h.mesh.n_cells(), h.transport_stays);
        let transport = match (h.transport, version >= 4) {
            (false, _) => None,
            (true, true) => Some(packed::read_transport(&mut gz, ns, nc, stays, path)?),
            (true, false) => Some(transport::read_section(&mut gz, ns, nc, stays, path)?),
        };
        let mut rest = [0u8; 1];
        match gz.read(&mut rest) {
            Ok(0) => {}
            Ok(_) => return Err(fmt("end", "trailing bytes after the last record".into())),
            Err(e) => return Err(fmt("end", e.to_string())),
        }
        let (mut ds, frames) = header_dataset(h);
        ds.cells = cells;
        ds.exits = exits;
        ds.averaging = frames.map(|f| Averaging {
            frames_per_sample: f,
            mean_count,
        });
        ds.transport = transport;
        ds.validate(path)?;
        Ok(ds)
    }
}

/// The dataset of a header, with no records yet, and the header's frames per sample.
fn header_dataset(h: Header) -> (Dataset, Option<Vec<u32>>) {
    let ds = Dataset {
        name: h.name,
        mesh: h.mesh,
        sample_interval_s: h.sample_interval_s,
        rsd_min_particles: h.rsd_min_particles,
        mask_min_particles: h.mask_min_particles,
        campaigns: h.campaigns,
        samples: h.samples,
        cells: Vec::new(),
        exits: Vec::new(),
        averaging: None,
        transport: None,
    };
    (ds, h.frames_per_sample)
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
