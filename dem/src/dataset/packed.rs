//! The packed cell and transport records of format version 4.
//!
//! Lossless against version 3: every value reads back bit for bit. What shrinks is what the
//! fixed-width records spent on numbers that are integers, or follow from integers:
//!
//! - a time-averaged count `n̄ = S / F` (f32, `F` frames averaged, `S` the integer sum of the
//!   frames' counts) is stored as `S`; the rounded `u32` count follows from it;
//! - an empty cell (no particles, zero statistics) is one byte;
//! - the transport source count `N̄_p = S_p / K` (`K` intervals) is stored as `S_p`;
//! - counts are LEB128 varints, and the cells of a move or a stay are deltas (zigzag).
//!
//! Any value that does not reconstruct bit for bit from its integer form is stored raw
//! after an escape tag, so the packed form never changes a value. The velocity statistics
//! stay raw f32 (their low mantissa bits are sampling noise, which no lossless coder
//! shrinks). On the full-blender campaign `full-v2-descending` part 1 (2,581 samples) the
//! file goes from 16.3 MB to the size in `docs/formats.md`.
//!
//! ```text
//! cell record   varint tag
//!                 0  empty: counts 0, mean and variance +0.0 (and mean counts +0.0)
//!                 1  varint S1, varint S2, then 6 f32 (mean u_x, u_y, u_z, var u_x, u_y, u_z)
//!                    counts n̄_k = (S_k / F) as f32 (F = frames of the sample, 1 without
//!                    averaging), the u32 counts n̄_k rounded (without averaging: S_k)
//!                 2  raw: u32 n1, u32 n2, 6 f32, and with averaging f32 n̄1, f32 n̄2
//! transport     per sample: f64 duration_s, varint intervals K, varint n_moves,
//!               per cell: varint c (c = 2 S_p: N̄_p = (S_p / K) as f32, 0 when K = 0;
//!                 c = 1: f32 N̄_p follows raw), varint stay, varint exits, varint entries;
//!               per move: varint zz(from − previous from), varint zz(to − from),
//!                 varint count (the first move's previous from is 0);
//!               with stays: varint n_stays, per stay varint zz(cell − previous cell),
//!                 varint bin + 1 (0 for the censored bin), varint count
//! ```
//! `zz` is the zigzag map of a signed difference onto the unsigned integers.

use std::io::{Read, Write};
use std::path::Path;

use super::transport::{Move, RecordBudget, SampleTransport, Stay, CENSORED_BIN};
use super::CellStats;
use crate::error::{DemError, Result};

/// Write `v` as an LEB128 varint.
fn put(w: &mut impl Write, mut v: u64) -> std::io::Result<()> {
    let mut buf = [0u8; 10];
    let mut n = 0;
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            buf[n] = byte;
            n += 1;
            break;
        }
        buf[n] = byte | 0x80;
        n += 1;
    }
    w.write_all(&buf[..n])
}

/// Read an LEB128 varint of at most 64 bits.
fn get(r: &mut impl Read) -> std::io::Result<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let mut b = [0u8; 1];
        r.read_exact(&mut b)?;
        let [b] = b;
        let bits = u64::from(b & 0x7f);
        if shift == 63 && bits > 1 {
            break;
        }
        v |= bits << shift;
        if b & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err(std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        "varint longer than 64 bits",
    ))
}

/// A varint that must fit a u32.
fn get32(r: &mut impl Read) -> std::io::Result<u32> {
    u32::try_from(get(r)?)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "varint exceeds u32"))
}

fn zigzag(d: i64) -> u64 {
    ((d << 1) ^ (d >> 63)) as u64
}

fn unzigzag(v: u64) -> i64 {
    ((v >> 1) as i64) ^ -((v & 1) as i64)
}

/// `base + zz⁻¹(v)` as a u32, or an error when it leaves the u32 range.
fn offset(base: u32, v: u64) -> std::io::Result<u32> {
    u32::try_from(i64::from(base) + unzigzag(v)).map_err(|_| {
        std::io::Error::new(std::io::ErrorKind::InvalidData, "cell index out of range")
    })
}

fn f32_of(r: &mut impl Read) -> std::io::Result<f32> {
    let mut b = [0u8; 4];
    r.read_exact(&mut b)?;
    Ok(f32::from_le_bytes(b))
}

/// The f32 mean of an integer sum `s` over `k` frames or intervals, as ingest computes it.
fn mean_of(s: u64, k: u32) -> f32 {
    (s as f64 / f64::from(k.max(1))) as f32
}

/// The integer sum `s` with `mean_of(s, k)` equal to `m` bit for bit, if there is one.
fn sum_of(m: f32, k: u32) -> Option<u64> {
    let s = (f64::from(m) * f64::from(k.max(1))).round();
    if !(s >= 0.0 && s < 2f64.powi(53)) {
        return None;
    }
    let s = s as u64;
    (mean_of(s, k).to_bits() == m.to_bits()).then_some(s)
}

/// Write one sample's cell records; `frames` and `means` with averaging.
pub(super) fn write_cells(
    w: &mut impl Write,
    cells: &[CellStats],
    averaged: Option<(u32, &[[f32; 2]])>,
) -> std::io::Result<()> {
    for (i, c) in cells.iter().enumerate() {
        let stats = c.mean_u.iter().chain(&c.var_u);
        let mean = averaged.and_then(|(_, m)| m.get(i).copied());
        let zero_mean = mean.is_none_or(|m| m.iter().all(|x| x.to_bits() == 0));
        if c.count == [0, 0] && zero_mean && stats.clone().all(|x| x.to_bits() == 0) {
            put(w, 0)?;
            continue;
        }
        let sums = match (averaged, mean) {
            (Some((f, _)), Some(m)) => match (sum_of(m[0], f), sum_of(m[1], f)) {
                (Some(a), Some(b)) => {
                    let round = [a, b].map(|s| mean_of(s, f).round() as u32);
                    (round == c.count).then_some([a, b])
                }
                _ => None,
            },
            (Some(_), None) => None,
            (None, _) => Some(c.count.map(u64::from)),
        };
        match sums {
            Some([a, b]) => {
                put(w, 1)?;
                put(w, a)?;
                put(w, b)?;
            }
            None => {
                put(w, 2)?;
                w.write_all(&c.count[0].to_le_bytes())?;
                w.write_all(&c.count[1].to_le_bytes())?;
            }
        }
        for x in stats {
            w.write_all(&x.to_le_bytes())?;
        }
        if let (None, Some(m)) = (sums, mean) {
            w.write_all(&m[0].to_le_bytes())?;
            w.write_all(&m[1].to_le_bytes())?;
        }
    }
    Ok(())
}

/// Read one sample's `n` cell records, pushing onto `cells` (and `means` with averaging:
/// `frames` is then the sample's frames averaged). `(k0, n_rec)`: the first record's index
/// and the records in all, for errors.
#[cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]
pub(super) fn read_cells(
    r: &mut impl Read,
    n: usize,
    frames: Option<u32>,
    cells: &mut Vec<CellStats>,
    means: &mut Vec<[f32; 2]>,
    (k0, n_rec): (usize, usize),
    path: &Path,
) -> Result<()> {
    let fmt = |k: usize, e: String| {
        DemError::format(path, "cells", format!("record {} of {n_rec}: {e}", k0 + k))
    };
    for k in 0..n {
        let io = |e: std::io::Error| fmt(k, e.to_string());
        let tag = get(r).map_err(io)?;
        if tag == 0 {
            cells.push(CellStats {
                count: [0, 0],
                mean_u: [0.0; 3],
                var_u: [0.0; 3],
            });
            if frames.is_some() {
                means.push([0.0; 2]);
            }
            continue;
        }
        let (count, mean) = match tag {
            1 => {
                let s = [get(r).map_err(io)?, get(r).map_err(io)?];
                match frames {
                    Some(f) => {
                        let m = s.map(|x| mean_of(x, f));
                        (m.map(|x| x.round() as u32), Some(m))
                    }
                    None => {
                        let c = s.map(u32::try_from);
                        match c {
                            [Ok(a), Ok(b)] => ([a, b], None),
                            _ => return Err(fmt(k, "count exceeds u32".into())),
                        }
                    }
                }
            }
            2 => {
                let mut b = [[0u8; 4]; 2];
                r.read_exact(b.as_flattened_mut()).map_err(io)?;
                (b.map(u32::from_le_bytes), None)
            }
            t => return Err(fmt(k, format!("unknown record tag {t}"))),
        };
        let mut v = [0f32; 6];
        for x in &mut v {
            *x = f32_of(r).map_err(io)?;
        }
        let [mx, my, mz, vx, vy, vz] = v;
        cells.push(CellStats {
            count,
            mean_u: [mx, my, mz],
            var_u: [vx, vy, vz],
        });
        if frames.is_some() {
            let m = match mean {
                Some(m) => m,
                None => [f32_of(r).map_err(io)?, f32_of(r).map_err(io)?],
            };
            means.push(m);
        }
    }
    Ok(())
}

/// Write the packed transport section.
pub(super) fn write_transport(
    w: &mut impl Write,
    tr: &[SampleTransport],
    stays: bool,
) -> std::io::Result<()> {
    for t in tr {
        w.write_all(&t.duration_s.to_le_bytes())?;
        put(w, u64::from(t.intervals))?;
        put(w, t.moves.len() as u64)?;
        let cells = t.source.iter().zip(&t.stay).zip(&t.exits).zip(&t.entries);
        for (((src, st), ex), en) in cells {
            let exact = if t.intervals == 0 {
                (src.to_bits() == 0).then_some(0)
            } else {
                sum_of(*src, t.intervals)
            };
            match exact {
                Some(s) if s < 1 << 62 => put(w, 2 * s)?,
                _ => {
                    put(w, 1)?;
                    w.write_all(&src.to_le_bytes())?;
                }
            }
            put(w, u64::from(*st))?;
            put(w, u64::from(*ex))?;
            put(w, u64::from(*en))?;
        }
        let mut prev = 0u32;
        for m in &t.moves {
            put(w, zigzag(i64::from(m.from) - i64::from(prev)))?;
            put(w, zigzag(i64::from(m.to) - i64::from(m.from)))?;
            put(w, u64::from(m.count))?;
            prev = m.from;
        }
        if stays {
            let st = t.stays.as_deref().unwrap_or(&[]);
            put(w, st.len() as u64)?;
            let mut prev = 0u32;
            for x in st {
                put(w, zigzag(i64::from(x.cell) - i64::from(prev)))?;
                put(w, u64::from(x.bin.wrapping_add(1)))?;
                put(w, u64::from(x.count))?;
                prev = x.cell;
            }
        }
    }
    Ok(())
}

/// Read the packed transport section of `n_samples` samples on `n_cells` cells, with the
/// bounds of the fixed-width reader ([`RecordBudget`]).
#[cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]
pub(super) fn read_transport(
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
        let io = |what: &str, e: std::io::Error| fmt(s, format!("{what}: {e}"));
        let mut d = [0u8; 8];
        r.read_exact(&mut d).map_err(|e| io("sample header", e))?;
        let intervals = get32(r).map_err(|e| io("sample header", e))?;
        let n_moves = get(r).map_err(|e| io("sample header", e))?;
        budget.moves(s, n_moves)?;
        let mut t = SampleTransport {
            intervals,
            duration_s: f64::from_le_bytes(d),
            ..SampleTransport::default()
        };
        for p in 0..n_cells {
            let cell = |e| io(&format!("cell {p}"), e);
            let c = get(r).map_err(cell)?;
            let src = if c == 1 {
                f32_of(r).map_err(cell)?
            } else if c % 2 == 0 {
                if intervals == 0 {
                    0.0
                } else {
                    mean_of(c / 2, intervals)
                }
            } else {
                return Err(fmt(s, format!("cell {p}: bad source code {c}")));
            };
            t.source.push(src);
            t.stay.push(get32(r).map_err(cell)?);
            t.exits.push(get32(r).map_err(cell)?);
            t.entries.push(get32(r).map_err(cell)?);
        }
        let mut prev = 0u32;
        for k in 0..n_moves {
            let mv = |e| io(&format!("move {k} of {n_moves}"), e);
            let from = offset(prev, get(r).map_err(mv)?).map_err(mv)?;
            let to = offset(from, get(r).map_err(mv)?).map_err(mv)?;
            let count = get32(r).map_err(mv)?;
            t.moves.push(Move { from, to, count });
            prev = from;
        }
        if stays {
            let n = get(r).map_err(|e| io("stay count", e))?;
            budget.stays(s, n)?;
            let mut v = Vec::new();
            let mut prev = 0u32;
            for k in 0..n {
                let st = |e| io(&format!("stay {k} of {n}"), e);
                let cell = offset(prev, get(r).map_err(st)?).map_err(st)?;
                let bin = match get32(r).map_err(st)? {
                    0 => CENSORED_BIN,
                    b => b - 1,
                };
                let count = get32(r).map_err(st)?;
                v.push(Stay { cell, bin, count });
                prev = cell;
            }
            t.stays = Some(v);
        }
        out.push(t);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_and_zigzag_round_trip_at_the_edges() {
        for v in [0, 1, 127, 128, 300, u64::from(u32::MAX), u64::MAX] {
            let mut b = Vec::new();
            put(&mut b, v).unwrap();
            assert_eq!(get(&mut &b[..]).unwrap(), v);
        }
        for d in [
            0,
            1,
            -1,
            215,
            -215,
            i64::from(u32::MAX),
            -i64::from(u32::MAX),
        ] {
            assert_eq!(unzigzag(zigzag(d)), d);
        }
        // Eleven continuation bytes, or a tenth byte above 1, are refused.
        assert!(get(&mut &[0xffu8; 11][..]).is_err());
        let mut b = vec![0xffu8; 9];
        b.push(0x02);
        assert!(get(&mut &b[..]).is_err());
        assert!(offset(0, zigzag(-1)).is_err());
    }

    #[test]
    fn a_mean_has_an_integer_sum_only_when_it_reconstructs_exactly() {
        // 13 / 5 = 2.6 as f32: found; 2.7 is no sum over 5 frames; 1/3 over 3 is.
        assert_eq!(sum_of(2.6, 5), Some(13));
        assert_eq!(sum_of(2.7, 5), None);
        assert_eq!(sum_of((1.0f64 / 3.0) as f32, 3), Some(1));
        assert_eq!(sum_of(-1.0, 2), None);
        assert_eq!(sum_of(f32::NAN, 2), None);
        assert_eq!(sum_of(7.0, 0), Some(7));
    }
}
