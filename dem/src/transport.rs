//! Counting particles between consecutive dump frames, by particle id: which cell each
//! particle leaves and which it reaches (see [`crate::dataset::SampleTransport`] for what is
//! counted and stored).
//!
//! A particle is *in a cell* when its atom type is 1 or 2 and [`Mesh::locate`] places it
//! (periodic x wrapped), exactly the particles [`crate::binning::bin_frame`] bins, so
//! the source counts of an interval are the binned counts of its start frame. An *exit* is
//! a particle in a cell at the start whose id is not listed at the end (it simply vanished:
//! LIGGGHTS deleted it, normally at the outlet; the outflow file is not consulted, and a
//! particle counted at the outlet but still listed until the next neighbour-list build
//! exits one frame later) or that is in no cell at the end; [`IntervalTally`] keeps the two
//! apart. An *entry* is a particle in a cell at the end that was in none at the start: a
//! new id (feed, insertion) or one back inside the mesh box.
//!
//! A *stay* is a particle's uninterrupted run in one cell; [`FrameCells::carry_runs`] keeps
//! its length so far from frame to frame, and the interval that ends it (a move or an exit)
//! counts it by its length in [`crate::dataset::Stay`] bins. A stay under way at the first
//! frame (no earlier frame to carry from) is censored.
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

use std::collections::BTreeMap;
use std::path::Path;

use field::Mesh;

use crate::dataset::{stay_bin, Move, SampleTransport, Stay, CENSORED_BIN};
use crate::dump::Particle;
use crate::error::{DemError, Result};

/// Marks a particle that is in no cell.
const NO_CELL: u32 = u32::MAX;
/// Set in a run length whose stay began before the first frame.
const CENSORED_RUN: u32 = 1 << 31;

/// The cell of every particle of one frame, sorted by id.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameCells {
    /// `(id, cell)`, `cell` = `u32::MAX` for a particle in no cell.
    ids: Vec<(u64, u32)>,
    /// Per id: frame intervals it has already spent in its cell before this frame, with
    /// [`CENSORED_RUN`] set while the stay's start is unknown.
    run: Vec<u32>,
}

impl FrameCells {
    /// Locate `particles` on `mesh`. Dumps are written sorted by id (`dump_modify sort id`);
    /// others are sorted here. An id listed twice is an error naming `file` and `timestep`.
    pub fn new(mesh: &Mesh, particles: &[Particle], file: &Path, timestep: u64) -> Result<Self> {
        let mut ids: Vec<(u64, u32)> = particles
            .iter()
            .map(|p| {
                let c = if p.atom_type == 1 || p.atom_type == 2 {
                    mesh.locate(p.pos)
                        .and_then(|c| u32::try_from(c).ok())
                        .unwrap_or(NO_CELL)
                } else {
                    NO_CELL
                };
                (p.id, c)
            })
            .collect();
        if !ids.is_sorted_by_key(|x| x.0) {
            ids.sort_unstable_by_key(|x| x.0);
        }
        if let Some(w) = ids.windows(2).find(|w| matches!(w, [a, b] if a.0 == b.0)) {
            let id = w.first().map_or(0, |x| x.0);
            return Err(DemError::format(
                file,
                format!("timestep {timestep}"),
                format!("particle id {id} is listed twice"),
            ));
        }
        let run = vec![CENSORED_RUN; ids.len()];
        Ok(FrameCells { ids, run })
    }

    /// Carry the stays of the previous frame `prev` into this one: a particle in the same
    /// cell as in `prev` has spent one interval more there; any other starts a stay (0).
    /// Without this call every stay is censored (the first frame ingested).
    pub fn carry_runs(&mut self, prev: &FrameCells) {
        let mut j = 0;
        for (i, &(id, c)) in self.ids.iter().enumerate() {
            while prev.ids.get(j).is_some_and(|x| x.0 < id) {
                j += 1;
            }
            let run = match (prev.ids.get(j), prev.run.get(j)) {
                (Some(&(pid, pc)), Some(&r)) if pid == id && pc == c && c != NO_CELL => {
                    (r & CENSORED_RUN) | ((r & !CENSORED_RUN) + 1).min(CENSORED_RUN - 1)
                }
                _ => 0,
            };
            if let Some(x) = self.run.get_mut(i) {
                *x = run;
            }
        }
    }
}

/// How the exits and entries of the counted intervals came about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IntervalTally {
    /// Frame intervals counted.
    pub intervals: u64,
    /// Exits whose id is no longer listed.
    pub vanished: u64,
    /// Exits whose particle is still listed but in no cell.
    pub left_mesh: u64,
    /// Entries with an id not listed at the start.
    pub new_ids: u64,
    /// Entries of a particle listed at the start but in no cell then.
    pub reentered: u64,
}

impl IntervalTally {
    /// Sum of two tallies.
    pub fn add(&mut self, o: &IntervalTally) {
        self.intervals += o.intervals;
        self.vanished += o.vanished;
        self.left_mesh += o.left_mesh;
        self.new_ids += o.new_ids;
        self.reentered += o.reentered;
    }
}

/// Transport counts of the frame intervals of one sample window, as they are added.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowTransport {
    duration_s: f64,
    source: Vec<u64>,
    stay: Vec<u32>,
    exits: Vec<u32>,
    entries: Vec<u32>,
    moves: BTreeMap<(u32, u32), u32>,
    stays: BTreeMap<(u32, u32), u32>,
    /// How exits and entries came about.
    pub tally: IntervalTally,
}

fn bump(v: &mut [u32], c: u32) {
    if let Some(x) = v.get_mut(c as usize) {
        *x = x.saturating_add(1);
    }
}

impl WindowTransport {
    /// Nothing counted yet, on a mesh of `n_cells` cells.
    pub fn new(n_cells: usize) -> WindowTransport {
        WindowTransport {
            duration_s: 0.0,
            source: vec![0; n_cells],
            stay: vec![0; n_cells],
            exits: vec![0; n_cells],
            entries: vec![0; n_cells],
            moves: BTreeMap::new(),
            stays: BTreeMap::new(),
            tally: IntervalTally::default(),
        }
    }

    /// Count the interval from frame `a` to frame `b`, `dt_s` seconds apart (a merge of the
    /// two id-sorted lists).
    pub fn add_interval(&mut self, a: &FrameCells, b: &FrameCells, dt_s: f64) {
        self.duration_s += dt_s;
        self.tally.intervals += 1;
        let (mut ia, mut ib) = (a.ids.iter().enumerate().peekable(), b.ids.iter().peekable());
        loop {
            let (pa, pb) = (ia.peek().copied(), ib.peek().copied());
            // The stay so far of the particle taken from `a`.
            let mut run = 0;
            let (from, to) = match (pa, pb) {
                (None, None) => break,
                (Some((k, x)), Some(y)) if x.0 == y.0 => {
                    ia.next();
                    ib.next();
                    run = a.run.get(k).copied().unwrap_or(CENSORED_RUN);
                    (Some(x.1), Some(y.1))
                }
                (Some((k, x)), Some(y)) if x.0 < y.0 => {
                    ia.next();
                    run = a.run.get(k).copied().unwrap_or(CENSORED_RUN);
                    (Some(x.1), None)
                }
                (Some((k, x)), None) => {
                    ia.next();
                    run = a.run.get(k).copied().unwrap_or(CENSORED_RUN);
                    (Some(x.1), None)
                }
                (_, Some(y)) => {
                    ib.next();
                    (None, Some(y.1))
                }
            };
            match (from, to) {
                (Some(p), to) if p != NO_CELL => {
                    if let Some(s) = self.source.get_mut(p as usize) {
                        *s += 1;
                    }
                    if to != Some(p) {
                        // The stay in `p` ends: its intervals so far and this one.
                        let bin = if run & CENSORED_RUN != 0 {
                            CENSORED_BIN
                        } else {
                            stay_bin(run + 1)
                        };
                        let n = self.stays.entry((p, bin)).or_insert(0);
                        *n = n.saturating_add(1);
                    }
                    match to {
                        None => {
                            self.tally.vanished += 1;
                            bump(&mut self.exits, p);
                        }
                        Some(NO_CELL) => {
                            self.tally.left_mesh += 1;
                            bump(&mut self.exits, p);
                        }
                        Some(q) if q == p => bump(&mut self.stay, p),
                        Some(q) => {
                            let n = self.moves.entry((p, q)).or_insert(0);
                            *n = n.saturating_add(1);
                        }
                    }
                }
                (listed, Some(q)) if q != NO_CELL => {
                    if listed.is_some() {
                        self.tally.reentered += 1;
                    } else {
                        self.tally.new_ids += 1;
                    }
                    bump(&mut self.entries, q);
                }
                _ => {}
            }
        }
    }

    /// The stored form: `N̄_p` = source count over the intervals (0 without intervals).
    pub fn finish(self) -> SampleTransport {
        let k = self.tally.intervals;
        SampleTransport {
            intervals: u32::try_from(k).unwrap_or(u32::MAX),
            duration_s: self.duration_s,
            source: self
                .source
                .iter()
                .map(|&s| {
                    if k > 0 {
                        (s as f64 / k as f64) as f32
                    } else {
                        0.0
                    }
                })
                .collect(),
            stay: self.stay,
            exits: self.exits,
            entries: self.entries,
            moves: self
                .moves
                .into_iter()
                .map(|((from, to), count)| Move { from, to, count })
                .collect(),
            stays: Some(
                self.stays
                    .into_iter()
                    .map(|((cell, bin), count)| Stay { cell, bin, count })
                    .collect(),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::binning::periodic_section_mesh;

    #[test]
    fn stays_are_counted_by_their_length() {
        // Particle 1 sits in cell 0 for frames 1-4 and moves to cell 1 at frame 5: a stay of
        // 4 intervals (bin 4). Particle 2 enters cell 2 at frame 1 and leaves the list at
        // frame 3: 2 intervals (bin 2). Particle 3 is there from frame 0: censored.
        let mesh = periodic_section_mesh([4, 1, 1]);
        let at = |x: f64| p(0, 1, x, 0.0);
        let frame = |k: usize| {
            let mut v = Vec::new();
            let x1 = if k >= 5 { 0.015 } else { 0.005 };
            if k >= 1 {
                v.push(Particle { id: 1, ..at(x1) });
            }
            if (1..3).contains(&k) {
                v.push(Particle { id: 2, ..at(0.025) });
            }
            if k <= 2 {
                v.push(Particle { id: 3, ..at(0.035) });
            } else {
                v.push(Particle { id: 3, ..at(0.005) });
            }
            FrameCells::new(&mesh, &v, Path::new("f"), k as u64).unwrap()
        };
        let mut frames: Vec<FrameCells> = Vec::new();
        let mut w = WindowTransport::new(4);
        for k in 0..6 {
            let mut f = frame(k);
            if let Some(prev) = frames.last() {
                f.carry_runs(prev);
                w.add_interval(prev, &f, 0.02);
            }
            frames.push(f);
        }
        let t = w.finish();
        let st: Vec<(u32, u32, u32)> = t
            .stays
            .as_ref()
            .unwrap()
            .iter()
            .map(|s| (s.cell, s.bin, s.count))
            .collect();
        // Cell 0: particle 1 (4 intervals); cell 2: particle 2 (2); cell 3: particle 3
        // (censored, moved to cell 0 at frame 3).
        assert_eq!(st, [(0, 4, 1), (2, 2, 1), (3, CENSORED_BIN, 1)]);
        assert!(t.check(4, 0, Path::new("x")).is_ok());
        assert_eq!(frames[5].run, [0, 2]);
    }

    fn p(id: u64, ty: u32, x: f64, y: f64) -> Particle {
        Particle {
            id,
            atom_type: ty,
            pos: [x, y, 0.0],
            vel: [0.0; 3],
            radius: 0.002,
        }
    }

    #[test]
    fn stays_moves_exits_and_entries_by_hand() {
        // 4 x 1 x 1 periodic cells of 1 cm along x.
        let mesh = periodic_section_mesh([4, 1, 1]);
        let f = |ps: &[Particle]| FrameCells::new(&mesh, ps, Path::new("f"), 0).unwrap();
        let a = f(&[
            p(1, 1, 0.005, 0.0),  // cell 0, stays
            p(2, 1, 0.005, 0.0),  // cell 0 -> 1
            p(3, 2, 0.035, 0.0),  // cell 3 -> 0 across x = L (wraps)
            p(4, 1, 0.025, 0.0),  // cell 2, vanishes
            p(5, 1, 0.015, 0.09), // outside the box, comes back into cell 1
            p(6, 2, 0.015, 0.0),  // cell 1, leaves the box
        ]);
        let b = f(&[
            p(1, 1, 0.006, 0.0),
            p(2, 1, 0.012, 0.0),
            p(3, 2, 0.041, 0.0),
            p(5, 1, 0.015, 0.0),
            p(6, 2, 0.015, 0.09),
            p(7, 2, 0.035, 0.0), // new id in cell 3
        ]);
        let mut w = WindowTransport::new(4);
        w.add_interval(&a, &b, 0.02);
        let tally = w.tally;
        let t = w.finish();
        assert_eq!(t.stay, [1, 0, 0, 0]);
        assert_eq!(t.exits, [0, 1, 1, 0]);
        assert_eq!(t.entries, [0, 1, 0, 1]);
        assert_eq!(t.source, [2.0, 1.0, 1.0, 1.0]);
        let m: Vec<(u32, u32, u32)> = t.moves.iter().map(|m| (m.from, m.to, m.count)).collect();
        assert_eq!(m, [(0, 1, 1), (3, 0, 1)]);
        assert!(mesh.face_neighbours(3, 0));
        assert_eq!(
            (
                tally.vanished,
                tally.left_mesh,
                tally.new_ids,
                tally.reentered
            ),
            (1, 1, 1, 1)
        );
        assert!(t.check(4, 0, Path::new("x")).is_ok());
        // Unsorted ids are sorted; a repeated id is refused.
        let r = FrameCells::new(
            &mesh,
            &[p(2, 1, 0.0, 0.0), p(1, 1, 0.0, 0.0)],
            Path::new("f"),
            7,
        )
        .unwrap();
        assert_eq!(r.ids, [(1, 0), (2, 0)]);
        // No earlier frame: the four stays that ended (two moves, two exits) are censored.
        let st = t.stays.as_ref().unwrap();
        assert_eq!(st.iter().map(|s| s.count).sum::<u32>(), 4);
        assert!(st.iter().all(|s| s.bin == CENSORED_BIN));
        let e = FrameCells::new(
            &mesh,
            &[p(2, 1, 0.0, 0.0), p(2, 1, 0.0, 0.0)],
            Path::new("f"),
            7,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("timestep 7") && e.contains("id 2"), "{e}");
    }
}
