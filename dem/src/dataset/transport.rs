//! Measured cell-to-cell transport of a sample window (format version 2).
//!
//! Between two consecutive dump frames `a → b`, each particle id binned in cell `p` in
//! frame `a` either stays (in `p` in frame `b`), moves to a cell `q ≠ p`, or exits: its id
//! is no longer listed in frame `b` (it vanished, e.g. deleted at the outlet) or it is no
//! longer in any cell (left the mesh box). A particle in a cell in `b` that was in no cell
//! in `a` enters (a new id: the feed or an insertion; or one back inside the box). A
//! sample window `(t_k − Δ, t_k]` sums the frame intervals whose *end* frame lies in it:
//!
//! ```text
//! stay_p + Σ_q moves_pq + exits_p = Σ_intervals n_p(start) = intervals · N̄_p
//! k_pq = moves_pq / (duration · N̄_p)     (1/s), forward and backward separately
//! v_pq = k_pq · Δ                          (m/s), Δ the spacing across their shared face
//! ```
//!
//! `N̄_p` ([`SampleTransport::source`]) is the count of cell `p` averaged over the
//! intervals' start frames, `duration` the intervals' total length (s). A particle that
//! crosses several cells in one interval is recorded as the pair it joins; such moves are
//! counted by [`TransportSummary::non_neighbour`] (cells not sharing a face; across a
//! periodic x boundary the end slices are neighbours). Transport is counted over both
//! materials together.
//!
//! **Stays** (format version 3): every stay of a particle in one cell that ends in the
//! window (by a move or an exit) is counted by its length `L`, the frame intervals whose
//! start frame found the particle in that cell (`L ≥ 1`), in half-octave bins
//! `b = ⌊2 log₂ L⌋` ([`stay_bin`], [`stay_bin_range`]). A stay already under way at the
//! first frame of an ingest (a bed restored from a restart) has no known start and is
//! counted in [`CENSORED_BIN`]. So, per cell, `Σ_b stays = Σ_q moves_pq + exits_p`; the
//! lengths are what a cell-level rate cannot tell apart: a few particles staying long
//! among many passing through.
use std::io::{Read, Write};
use std::path::Path;

use super::Dataset;
use crate::error::{DemError, Result};

/// Particles moving from cell `from` to cell `to` (`from ≠ to`) in a sample window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Move {
    /// Source cell (flat index).
    pub from: u32,
    /// Destination cell (flat index).
    pub to: u32,
    /// Particles, summed over the window's frame intervals.
    pub count: u32,
}

/// Stays of one length bin ending in a sample window in cell `cell`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Stay {
    /// Cell (flat index).
    pub cell: u32,
    /// Length bin ([`stay_bin`]), or [`CENSORED_BIN`].
    pub bin: u32,
    /// Stays, summed over the window's frame intervals.
    pub count: u32,
}

/// The bin of stays that began before the first frame ingested (length unknown).
pub const CENSORED_BIN: u32 = u32::MAX;

/// Half-octave bin `⌊2 log₂ L⌋` of a stay of `len ≥ 1` frame intervals (0 for 0).
pub fn stay_bin(len: u32) -> u32 {
    if len <= 1 {
        return 0;
    }
    // 2 log₂ L = log₂ L²; the integer part of log₂ of an integer is its bit length − 1.
    let sq = u64::from(len) * u64::from(len);
    63 - sq.leading_zeros()
}

/// The lengths `[lo, hi]` (frame intervals) of bin `b`: `L` with `⌊2 log₂ L⌋ = b`, i.e.
/// `2^b ≤ L² < 2^{b+1}`; `None` when no integer length falls in it (bin 1) or for
/// [`CENSORED_BIN`].
pub fn stay_bin_range(b: u32) -> Option<(u32, u32)> {
    if b >= 63 {
        return None;
    }
    // Smallest L with L² ≥ 2^b, and the largest with L² < 2^{b+1}.
    let isqrt_ceil = |v: u64| {
        let mut r = (v as f64).sqrt() as u64;
        while r * r < v {
            r += 1;
        }
        while r > 0 && (r - 1) * (r - 1) >= v {
            r -= 1;
        }
        r
    };
    let lo = isqrt_ceil(1u64 << b).max(1);
    let hi = isqrt_ceil(1u64 << (b + 1)) - 1;
    (lo <= hi).then(|| {
        (
            lo.min(u64::from(u32::MAX)) as u32,
            hi.min(u64::from(u32::MAX)) as u32,
        )
    })
}

/// Transport counts of one sample window; per-cell vectors have one entry per mesh cell.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SampleTransport {
    /// Frame intervals whose end frame lies in the window (0 for a campaign's first frame).
    pub intervals: u32,
    /// Their total duration (s).
    pub duration_s: f64,
    /// `N̄_p`: the count of cell `p` averaged over the intervals' start frames.
    pub source: Vec<f32>,
    /// Particles staying in their cell.
    pub stay: Vec<u32>,
    /// Particles leaving cell `p` out of the mesh (id vanished, or outside every cell).
    pub exits: Vec<u32>,
    /// Particles arriving in cell `p` from outside the mesh (new id, or back in the box).
    pub entries: Vec<u32>,
    /// Moves between distinct cells, sorted by `(from, to)`, counts > 0.
    pub moves: Vec<Move>,
    /// Stays ending in the window, sorted by `(cell, bin)`, counts > 0; `None` where not
    /// recorded (format version 2).
    pub stays: Option<Vec<Stay>>,
}

impl SampleTransport {
    /// Rate `k_pq = count / (duration · N̄_p)` (1/s) of a move; `None` when the window has
    /// no duration or the source cell was empty.
    pub fn rate_per_s(&self, m: &Move) -> Option<f64> {
        let n = f64::from(*self.source.get(m.from as usize)?);
        (self.duration_s > 0.0 && n > 0.0).then(|| f64::from(m.count) / (self.duration_s * n))
    }

    /// Rate at which particles leave cell `p`, to any other cell or out of the mesh:
    /// `(Σ_q moves_pq + exits_p) / (duration · N̄_p)` (1/s); `None` when the window has no
    /// duration or the cell was empty.
    pub fn leave_rate_per_s(&self, p: usize) -> Option<f64> {
        let n = f64::from(*self.source.get(p)?);
        let out: u64 = self
            .moves
            .iter()
            .filter(|m| m.from as usize == p)
            .map(|m| u64::from(m.count))
            .sum::<u64>()
            + u64::from(*self.exits.get(p)?);
        (self.duration_s > 0.0 && n > 0.0).then(|| out as f64 / (self.duration_s * n))
    }

    /// Exit rate `exits_p / (duration · N̄_p)` (1/s) of cell `p`.
    pub fn exit_rate_per_s(&self, p: usize) -> Option<f64> {
        let n = f64::from(*self.source.get(p)?);
        let e = f64::from(*self.exits.get(p)?);
        (self.duration_s > 0.0 && n > 0.0).then(|| e / (self.duration_s * n))
    }

    /// Check shapes, ordering and the particle accounting (stays included); `s` is the
    /// sample index, `path` names the file in errors.
    #[cfg_attr(
        not(test),
        deny(
            clippy::unwrap_used,
            clippy::expect_used,
            clippy::indexing_slicing,
            clippy::panic
        )
    )]
    pub fn check(&self, n_cells: usize, s: usize, path: &Path) -> Result<()> {
        let f = |field: &str| format!("transport[{s}].{field}");
        let bad = |field: &str, msg: String| Err(DemError::format(path, f(field), msg));
        if !(self.duration_s.is_finite() && self.duration_s >= 0.0) {
            return bad(
                "duration_s",
                format!("{}: must be finite and >= 0", self.duration_s),
            );
        }
        for (name, len) in [
            ("source", self.source.len()),
            ("stay", self.stay.len()),
            ("exits", self.exits.len()),
            ("entries", self.entries.len()),
        ] {
            if len != n_cells {
                return bad(name, format!("{len} entries for {n_cells} cells"));
            }
        }
        if let Some(p) = self
            .source
            .iter()
            .position(|v| !(v.is_finite() && *v >= 0.0))
        {
            return bad("source", format!("cell {p}: must be finite and >= 0"));
        }
        let mut out = vec![0u64; n_cells];
        let mut prev: Option<(u32, u32)> = None;
        for (k, m) in self.moves.iter().enumerate() {
            if m.from == m.to || m.count == 0 {
                return bad("moves", format!("move {k}: needs from != to and count > 0"));
            }
            if m.from as usize >= n_cells || m.to as usize >= n_cells {
                return bad("moves", format!("move {k}: cell outside the mesh"));
            }
            if prev.is_some_and(|p| p >= (m.from, m.to)) {
                return bad("moves", format!("move {k}: not sorted by (from, to)"));
            }
            prev = Some((m.from, m.to));
            if let Some(o) = out.get_mut(m.from as usize) {
                *o += u64::from(m.count);
            }
        }
        let cells = self
            .source
            .iter()
            .zip(&self.stay)
            .zip(&self.exits)
            .zip(&out);
        if let Some(stays) = &self.stays {
            let mut ended = vec![0u64; n_cells];
            let mut prev: Option<(u32, u32)> = None;
            for (k, st) in stays.iter().enumerate() {
                if st.count == 0 || st.cell as usize >= n_cells {
                    return bad(
                        "stays",
                        format!("stay {k}: needs count > 0, a cell in the mesh"),
                    );
                }
                if prev.is_some_and(|p| p >= (st.cell, st.bin)) {
                    return bad("stays", format!("stay {k}: not sorted by (cell, bin)"));
                }
                prev = Some((st.cell, st.bin));
                if let Some(e) = ended.get_mut(st.cell as usize) {
                    *e += u64::from(st.count);
                }
            }
            for (p, ((e, o), ex)) in ended.iter().zip(&out).zip(&self.exits).enumerate() {
                if *e != o + u64::from(*ex) {
                    return bad(
                        "stays",
                        format!(
                            "cell {p}: {e} stays ended, moves out + exits = {}",
                            o + u64::from(*ex)
                        ),
                    );
                }
            }
        }
        for (p, (((src, st), ex), o)) in cells.enumerate() {
            let lhs = (u64::from(*st) + u64::from(*ex) + o) as f64;
            let rhs = f64::from(self.intervals) * f64::from(*src);
            if (lhs - rhs).abs() > 1e-5 * lhs + 1e-3 {
                return bad(
                    "source",
                    format!(
                        "cell {p}: stay + moves out + exits = {lhs}, intervals x source = {rhs}"
                    ),
                );
            }
        }
        Ok(())
    }
}

/// Write the transport section (see the format in [`crate::dataset`]); `stays`: each
/// sample's stays follow its moves (format version 3), as a count and 12-byte records.
pub(super) fn write_section(
    tr: &[SampleTransport],
    stays: bool,
    w: &mut impl Write,
) -> std::io::Result<()> {
    for t in tr {
        let n_moves = u32::try_from(t.moves.len()).map_err(std::io::Error::other)?;
        w.write_all(&t.duration_s.to_le_bytes())?;
        w.write_all(&t.intervals.to_le_bytes())?;
        w.write_all(&n_moves.to_le_bytes())?;
        let cells = t.source.iter().zip(&t.stay).zip(&t.exits).zip(&t.entries);
        let mut rec = [0u8; 16];
        for (((src, st), ex), en) in cells {
            rec[0..4].copy_from_slice(&src.to_le_bytes());
            rec[4..8].copy_from_slice(&st.to_le_bytes());
            rec[8..12].copy_from_slice(&ex.to_le_bytes());
            rec[12..16].copy_from_slice(&en.to_le_bytes());
            w.write_all(&rec)?;
        }
        let mut rec = [0u8; 12];
        for m in &t.moves {
            rec[0..4].copy_from_slice(&m.from.to_le_bytes());
            rec[4..8].copy_from_slice(&m.to.to_le_bytes());
            rec[8..12].copy_from_slice(&m.count.to_le_bytes());
            w.write_all(&rec)?;
        }
        if stays {
            let st = t.stays.as_deref().unwrap_or(&[]);
            let n = u32::try_from(st.len()).map_err(std::io::Error::other)?;
            w.write_all(&n.to_le_bytes())?;
            for x in st {
                rec[0..4].copy_from_slice(&x.cell.to_le_bytes());
                rec[4..8].copy_from_slice(&x.bin.to_le_bytes());
                rec[8..12].copy_from_slice(&x.count.to_le_bytes());
                w.write_all(&rec)?;
            }
        }
    }
    Ok(())
}

/// The bounds both transport readers check before reading a sample's records: the cell
/// records and, summed over the samples, the move and stay records, each at most
/// [`MAX_CELL_RECORDS`](super::MAX_CELL_RECORDS); a sample's moves at most
/// `n_cells · (n_cells − 1)` and its stays 65 per cell (64 bins and the censored one).
pub(super) struct RecordBudget<'a> {
    path: &'a Path,
    n_cells: u64,
    total: u64,
}

impl<'a> RecordBudget<'a> {
    /// The budget of `n_samples` samples on `n_cells` cells; `path` names the file.
    pub(super) fn new(n_samples: usize, n_cells: usize, path: &'a Path) -> Result<Self> {
        let b = RecordBudget {
            path,
            n_cells: n_cells as u64,
            total: 0,
        };
        if (n_samples as u64).saturating_mul(b.n_cells) > super::MAX_CELL_RECORDS {
            return Err(b.err(
                0,
                format!("more than {} cell records", super::MAX_CELL_RECORDS),
            ));
        }
        Ok(b)
    }

    fn err(&self, s: usize, msg: String) -> DemError {
        DemError::format(self.path, format!("transport[{s}]"), msg)
    }

    /// Sample `s` claims `n` moves.
    pub(super) fn moves(&mut self, s: usize, n: u64) -> Result<()> {
        let max = self.n_cells.saturating_mul(self.n_cells.saturating_sub(1));
        if n > max {
            return Err(self.err(s, format!("{n} moves exceed the {max} cell pairs")));
        }
        self.total += n;
        if self.total > super::MAX_CELL_RECORDS {
            let limit = super::MAX_CELL_RECORDS;
            return Err(self.err(s, format!("more than {limit} move records in all")));
        }
        Ok(())
    }

    /// Sample `s` claims `n` stays.
    pub(super) fn stays(&mut self, s: usize, n: u64) -> Result<()> {
        if n > self.n_cells.saturating_mul(65) {
            return Err(self.err(s, format!("{n} stay records exceed 65 per cell")));
        }
        self.total += n;
        if self.total > super::MAX_CELL_RECORDS {
            let limit = super::MAX_CELL_RECORDS;
            return Err(self.err(s, format!("more than {limit} move and stay records in all")));
        }
        Ok(())
    }
}

/// Read the transport section of `n_samples` samples on `n_cells` cells. Records are read
/// one at a time; the cell records and the moves are each bounded by
/// [`MAX_CELL_RECORDS`](super::MAX_CELL_RECORDS) in all, and a sample's moves by
/// `n_cells · (n_cells − 1)`, before anything is read.
#[cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]
pub(super) fn read_section(
    r: &mut impl Read,
    n_samples: usize,
    n_cells: usize,
    stays: bool,
    path: &Path,
) -> Result<Vec<SampleTransport>> {
    let fmt = |s: usize, msg: String| DemError::format(path, format!("transport[{s}]"), msg);
    let mut budget = RecordBudget::new(n_samples, n_cells, path)?;
    let mut out = Vec::new();
    for s in 0..n_samples {
        let mut head = [0u8; 16];
        r.read_exact(&mut head)
            .map_err(|e| fmt(s, format!("sample header: {e}")))?;
        let [d0, d1, d2, d3, d4, d5, d6, d7, i0, i1, i2, i3, m0, m1, m2, m3] = head;
        let duration_s = f64::from_le_bytes([d0, d1, d2, d3, d4, d5, d6, d7]);
        let intervals = u32::from_le_bytes([i0, i1, i2, i3]);
        let n_moves = u64::from(u32::from_le_bytes([m0, m1, m2, m3]));
        budget.moves(s, n_moves)?;
        let mut t = SampleTransport {
            intervals,
            duration_s,
            ..SampleTransport::default()
        };
        let mut rec = [[0u8; 4]; 4];
        for p in 0..n_cells {
            r.read_exact(rec.as_flattened_mut())
                .map_err(|e| fmt(s, format!("cell {p}: {e}")))?;
            let [src, st, ex, en] = rec;
            t.source.push(f32::from_le_bytes(src));
            t.stay.push(u32::from_le_bytes(st));
            t.exits.push(u32::from_le_bytes(ex));
            t.entries.push(u32::from_le_bytes(en));
        }
        let mut rec = [[0u8; 4]; 3];
        for k in 0..n_moves {
            r.read_exact(rec.as_flattened_mut())
                .map_err(|e| fmt(s, format!("move {k} of {n_moves}: {e}")))?;
            let [from, to, count] = rec.map(u32::from_le_bytes);
            t.moves.push(Move { from, to, count });
        }
        if stays {
            let mut n = [0u8; 4];
            r.read_exact(&mut n)
                .map_err(|e| fmt(s, format!("stay count: {e}")))?;
            // At most one record per cell and bin (64 bins and the censored one).
            let n = u64::from(u32::from_le_bytes(n));
            budget.stays(s, n)?;
            let mut v = Vec::new();
            for k in 0..n {
                r.read_exact(rec.as_flattened_mut())
                    .map_err(|e| fmt(s, format!("stay {k} of {n}: {e}")))?;
                let [cell, bin, count] = rec.map(u32::from_le_bytes);
                v.push(Stay { cell, bin, count });
            }
            t.stays = Some(v);
        }
        out.push(t);
    }
    Ok(out)
}

/// Totals of a dataset's transport counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TransportSummary {
    /// Particle-intervals staying in their cell.
    pub stays: u64,
    /// Moves between distinct cells.
    pub moves: u64,
    /// Of those, moves between cells that do not share a face.
    pub non_neighbour: u64,
    /// Exits out of the mesh.
    pub exits: u64,
    /// Entries into the mesh.
    pub entries: u64,
    /// Stays ended and, of those, censored ones (begun before the first frame); `None`
    /// where stays are not recorded.
    pub stays_ended: Option<(u64, u64)>,
}

impl TransportSummary {
    /// Share of the moves that join cells not sharing a face (`None` without moves).
    pub fn non_neighbour_share(&self) -> Option<f64> {
        (self.moves > 0).then(|| self.non_neighbour as f64 / self.moves as f64)
    }
}

impl Dataset {
    /// Face transport velocity `k_pq · Δ` (m/s) of move `m` of sample `s`: its rate times
    /// the cell spacing along the axis the two cells are adjacent on. `None` without
    /// transport, for cells not sharing a face, or where the rate is undefined.
    pub fn face_velocity_m_s(&self, s: usize, m: &Move) -> Option<f64> {
        let t = self.transport.as_ref()?.get(s)?;
        let (p, q) = (m.from as usize, m.to as usize);
        if p >= self.n_cells() || q >= self.n_cells() || !self.mesh.face_neighbours(p, q) {
            return None;
        }
        let (a, b) = (self.mesh.coords(p), self.mesh.coords(q));
        let axis = if a.0 != b.0 {
            0
        } else if a.1 != b.1 {
            1
        } else {
            2
        };
        Some(t.rate_per_s(m)? * self.mesh.spacing()[axis])
    }

    /// Totals of the transport counts over all samples; `None` without transport.
    pub fn transport_summary(&self) -> Option<TransportSummary> {
        let tr = self.transport.as_ref()?;
        let mut s = TransportSummary::default();
        let mut ended = self.stays_recorded().then_some((0u64, 0u64));
        for t in tr {
            if let (Some(e), Some(st)) = (&mut ended, &t.stays) {
                for x in st {
                    e.0 += u64::from(x.count);
                    if x.bin == CENSORED_BIN {
                        e.1 += u64::from(x.count);
                    }
                }
            }
            s.stays += t.stay.iter().map(|&x| u64::from(x)).sum::<u64>();
            s.exits += t.exits.iter().map(|&x| u64::from(x)).sum::<u64>();
            s.entries += t.entries.iter().map(|&x| u64::from(x)).sum::<u64>();
            for m in &t.moves {
                s.moves += u64::from(m.count);
                if !self.mesh.face_neighbours(m.from as usize, m.to as usize) {
                    s.non_neighbour += u64::from(m.count);
                }
            }
        }
        s.stays_ended = ended;
        Some(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stay_bins_are_half_octaves() {
        // ⌊2 log₂ L⌋: 1 → 0, 2 → 2, 3 → 3, 4 → 4, 5 → 4, 6 → 5, 8 → 6, 11 → 6, 12 → 7.
        let b: Vec<u32> = [1, 2, 3, 4, 5, 6, 8, 11, 12].map(stay_bin).to_vec();
        assert_eq!(b, [0, 2, 3, 4, 4, 5, 6, 6, 7]);
        assert_eq!(stay_bin(u32::MAX), 63);
        // Every length falls in the range of its bin, and the ranges tile the lengths.
        for len in 1..5000u32 {
            let (lo, hi) = stay_bin_range(stay_bin(len)).unwrap();
            assert!(
                lo <= len && len <= hi,
                "{len}: bin {} is [{lo}, {hi}]",
                stay_bin(len)
            );
        }
        assert_eq!(stay_bin_range(0), Some((1, 1)));
        assert_eq!(stay_bin_range(1), None);
        assert_eq!(stay_bin_range(6), Some((8, 11)));
        assert_eq!(stay_bin_range(CENSORED_BIN), None);
    }

    #[test]
    fn face_neighbours_wrap_periodic_x() {
        let mut m = crate::binning::periodic_section_mesh([4, 3, 3]);
        let c = |i: usize, j: usize, k: usize| (i * 3 + j) * 3 + k;
        assert!(m.face_neighbours(c(0, 1, 1), c(1, 1, 1)));
        assert!(m.face_neighbours(c(0, 1, 1), c(3, 1, 1)));
        assert!(!m.face_neighbours(c(0, 1, 1), c(2, 1, 1)));
        assert!(!m.face_neighbours(c(0, 1, 1), c(1, 2, 1)));
        assert!(!m.face_neighbours(c(0, 1, 1), c(0, 1, 1)));
        m.periodic_x = false;
        assert!(!m.face_neighbours(c(0, 1, 1), c(3, 1, 1)));
    }

    #[test]
    fn face_velocity_is_rate_times_spacing() {
        // 4 x 1 x 1 periodic cells of 1 cm; 2 moves out of 5 particles over 0.04 s: 10 /s.
        let mut ds = crate::synthetic::dataset(&crate::synthetic::SyntheticSpec {
            mesh: (1, 1, 1),
            samples_per_level: 1,
            levels: vec![50.0],
            ..Default::default()
        });
        ds.mesh = crate::binning::periodic_section_mesh([4, 1, 1]);
        let mv = |from, to| Move { from, to, count: 2 };
        let mut t = SampleTransport {
            intervals: 2,
            duration_s: 0.04,
            source: vec![5.0; 4],
            stay: vec![10; 4],
            exits: vec![0; 4],
            entries: vec![0; 4],
            moves: vec![],
            stays: None,
        };
        t.stay[0] = 6;
        t.moves = vec![mv(0, 2), mv(0, 3)];
        ds.transport = Some(vec![t]);
        let v = ds.face_velocity_m_s(0, &mv(0, 3)).unwrap();
        assert!((v - 0.1).abs() < 1e-12, "{v}");
        assert!(ds.face_velocity_m_s(0, &mv(0, 2)).is_none());
        assert!(ds.face_velocity_m_s(1, &mv(0, 3)).is_none());
    }

    #[test]
    fn rates_and_accounting_check() {
        let t = SampleTransport {
            intervals: 2,
            duration_s: 0.04,
            source: vec![5.0, 0.0],
            stay: vec![7, 0],
            exits: vec![1, 0],
            entries: vec![0, 0],
            moves: vec![Move {
                from: 0,
                to: 1,
                count: 2,
            }],
            stays: None,
        };
        assert!(t.check(2, 0, Path::new("x")).is_ok());
        // Stays: three ended in cell 0 (two moves, one exit), none in cell 1.
        let stay = |cell, bin, count| Stay { cell, bin, count };
        let mut with = t.clone();
        with.stays = Some(vec![stay(0, 0, 1), stay(0, 4, 2)]);
        assert!(with.check(2, 0, Path::new("x")).is_ok());
        with.stays = Some(vec![stay(0, 0, 1), stay(0, 4, 1)]);
        let e = with.check(2, 0, Path::new("x")).unwrap_err().to_string();
        assert!(e.contains("stays") && e.contains("cell 0"), "{e}");
        with.stays = Some(vec![stay(0, 4, 2), stay(0, 0, 1)]);
        assert!(with.check(2, 0, Path::new("x")).is_err());
        // 2 / (0.04 s · 5) = 10 /s.
        assert!((t.rate_per_s(&t.moves[0]).unwrap() - 10.0).abs() < 1e-12);
        assert!((t.exit_rate_per_s(0).unwrap() - 5.0).abs() < 1e-12);
        assert!(t.exit_rate_per_s(1).is_none());
        // Leaving cell 0 by a move or an exit: 3 / (0.04 s · 5) = 15 /s.
        assert!((t.leave_rate_per_s(0).unwrap() - 15.0).abs() < 1e-12);
        assert!(t.leave_rate_per_s(1).is_none() && t.leave_rate_per_s(2).is_none());
        let mut bad = t.clone();
        bad.stay[0] = 6;
        let e = bad.check(2, 3, Path::new("x")).unwrap_err().to_string();
        assert!(e.contains("transport[3].source"), "{e}");
        let mut bad = t;
        bad.moves.push(Move {
            from: 0,
            to: 1,
            count: 1,
        });
        assert!(bad.check(2, 0, Path::new("x")).is_err());
    }
}
