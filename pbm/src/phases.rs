//! Slow stays: a reservoir beside a compartment that keeps the spread of the DEM's stay
//! lengths, while the compartment's count and fluxes stay those of the closure.
//!
//! A cell-level rate gives every particle in a compartment the same exit rate, so its stay
//! is exponential. In the DEM a few particles at the feed end's floor stay many times longer
//! than the rest passing through (the `dem` crate's `phases` module fits that tail per cell: the share
//! `w` of the cell's count in the slow stays and their mean `T`). Compartment `i` with a slow
//! phase is split into its mobile part `N_m` (the state row of the compartment) and a
//! reservoir `N_r` (a row after the moment rows). With `k` the total exit rate the closure
//! gives the compartment (1/s: its fluxes out over its count) and `r = w/(1 − w)`:
//!
//! ```text
//! mobile exits      k' = k / (1 − w)     to the same neighbours, in the same proportions
//! mobile → reservoir α = β r
//! reservoir → mobile β = k' / (T k' − r)                (needs T k' > r)
//! ```
//!
//! At the closure's steady state (`N_m = (1 − w) N`, `N_r = w N`) the exchange balances
//! (`α N_m = β N_r`) and the outflows are `k' N_m = k N`: the predicted count and every flux
//! are unchanged, so hold-up and τ (Little's law) are too. A particle's stay is the mobile
//! phase interleaved with a geometric number of reservoir visits; the visit count is
//! geometric with `q = α/(k' + α)`, so, the mobile visits being short, the stay's tail is
//! exponential with mean `1 / (β (1 − q))`, which the formula for `β` sets to `T`. Exactly,
//! the tail decays at the slower eigenvalue of the two-state chain, which differs from
//! `1/T` by a relative `O(β/k')` (1.1 % at `k = 1 /s`, `w = 0.4`, `T = 5 s`; 0.2 % at the
//! fitted heap cells' `k ≈ 4 /s`, `w = 0.5`, `T ≈ 3 s`). Where `T k' ≤ r` (the slow stay
//! would not be longer than the mean) or `w = 0` (a level without the tail) the reservoir
//! takes nothing in (`α = 0`) and releases what it holds at `β = k'`, so nothing is ever
//! trapped. The outlet slice's compartments get no reservoir (their content is what the
//! outlet reports sample).
//!
//! The table is per settled level; between levels `w` and `T` are linear in rpm, outside
//! the levels' range they are those of the nearest level; a cell missing from a level has
//! `w = 0` there.

use serde::{Deserialize, Serialize};

use crate::error::{PbmError, Result};

/// The slow phase of one cell at one level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SlowCell {
    /// Cell `(i, j, k)` of the mesh.
    pub cell: [usize; 3],
    /// `w`: share of the cell's count in the slow phase, in `[0, 1)`.
    pub share: f64,
    /// `T`: mean slow stay (s), `> 0`.
    pub mean_stay_s: f64,
}

/// The slow cells of one settled level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseLevel {
    /// Blade speed (rpm).
    pub rpm: f64,
    /// Its slow cells.
    #[serde(default)]
    pub cells: Vec<SlowCell>,
}

/// Slow phases per level, as `derom dem phases` writes them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StayPhases {
    /// Where the table comes from (datasets, windows, fit settings).
    #[serde(default)]
    pub source: String,
    /// Levels, by increasing rpm.
    pub levels: Vec<PhaseLevel>,
}

impl StayPhases {
    /// Check the table: levels by strictly increasing finite rpm, shares in `[0, 1)`, mean
    /// stays finite and `> 0`, cells inside `dims` (`[nx, ny, nz]`).
    pub fn validate(&self, dims: [usize; 3]) -> Result<()> {
        let bad = |msg: String| PbmError::InvalidParameter {
            name: "stay_phases",
            msg,
        };
        if self.levels.is_empty() {
            return Err(bad("no levels".into()));
        }
        for (k, l) in self.levels.iter().enumerate() {
            if !l.rpm.is_finite() {
                return Err(bad(format!("level {k}: rpm {} is not finite", l.rpm)));
            }
            if k > 0 && l.rpm <= self.levels[k - 1].rpm {
                return Err(bad(format!(
                    "level {k}: rpm {} not above the level before ({})",
                    l.rpm,
                    self.levels[k - 1].rpm
                )));
            }
            for c in &l.cells {
                if !(c.share.is_finite() && (0.0..1.0).contains(&c.share)) {
                    return Err(bad(format!(
                        "{} rpm, cell {:?}: share {} outside [0, 1)",
                        l.rpm, c.cell, c.share
                    )));
                }
                if !(c.mean_stay_s.is_finite() && c.mean_stay_s > 0.0) {
                    return Err(bad(format!(
                        "{} rpm, cell {:?}: mean stay {} s must be finite and > 0",
                        l.rpm, c.cell, c.mean_stay_s
                    )));
                }
                if c.cell.iter().zip(dims).any(|(&i, d)| i >= d) {
                    return Err(bad(format!(
                        "{} rpm: cell {:?} outside the {}×{}×{} mesh",
                        l.rpm, c.cell, dims[0], dims[1], dims[2]
                    )));
                }
            }
        }
        Ok(())
    }

    /// Every cell with a slow phase at some level.
    pub fn cells(&self) -> Vec<[usize; 3]> {
        let mut v: Vec<[usize; 3]> = self
            .levels
            .iter()
            .flat_map(|l| l.cells.iter().map(|c| c.cell))
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// `(w, T)` of `cell` at `rpm` (see the module docs); `(0, 0)` where no level has it.
    pub fn at(&self, cell: [usize; 3], rpm: f64) -> (f64, f64) {
        let get = |l: &PhaseLevel| {
            l.cells
                .iter()
                .find(|c| c.cell == cell)
                .map(|c| (c.share, c.mean_stay_s))
        };
        let ls = &self.levels;
        let k = ls.partition_point(|l| l.rpm <= rpm);
        let (a, b) = match k {
            0 => (&ls[0], &ls[0]),
            k if k == ls.len() => (&ls[k - 1], &ls[k - 1]),
            k => (&ls[k - 1], &ls[k]),
        };
        let (pa, pb) = (get(a), get(b));
        // A level without the cell: w = 0, T of the other level.
        let (wa, ta, wb, tb) = match (pa, pb) {
            (None, None) => return (0.0, 0.0),
            (Some((w, t)), None) => (w, t, 0.0, t),
            (None, Some((w, t))) => (0.0, t, w, t),
            (Some((w1, t1)), Some((w2, t2))) => (w1, t1, w2, t2),
        };
        if b.rpm <= a.rpm {
            return (wa, ta);
        }
        let x = ((rpm - a.rpm) / (b.rpm - a.rpm)).clamp(0.0, 1.0);
        (wa + x * (wb - wa), ta + x * (tb - ta))
    }
}

/// The exchange rates of a compartment with a slow phase (see the module docs): from its
/// closure exit rate `k` (1/s), `w` and `T` (s), the factor on its exit rates and
/// `(α, β)` (1/s).
pub fn exchange(k: f64, w: f64, t_s: f64) -> (f64, f64, f64) {
    if !(k > 0.0 && k.is_finite() && w > 0.0 && w < 1.0 && t_s > 0.0) {
        return (1.0, 0.0, k.max(0.0));
    }
    let f = 1.0 / (1.0 - w);
    let k1 = k * f;
    let r = w * f;
    let d = t_s * k1 - r;
    // Not finite or not positive (NaN fails the comparison): no slow phase.
    if d.is_nan() || d <= 1e-9 * r {
        return (1.0, 0.0, k);
    }
    let beta = k1 / d;
    (f, beta * r, beta)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> StayPhases {
        StayPhases {
            source: String::new(),
            levels: vec![
                PhaseLevel {
                    rpm: 100.0,
                    cells: vec![SlowCell {
                        cell: [0, 1, 0],
                        share: 0.2,
                        mean_stay_s: 2.0,
                    }],
                },
                PhaseLevel {
                    rpm: 200.0,
                    cells: vec![
                        SlowCell {
                            cell: [0, 1, 0],
                            share: 0.4,
                            mean_stay_s: 4.0,
                        },
                        SlowCell {
                            cell: [0, 2, 0],
                            share: 0.5,
                            mean_stay_s: 3.0,
                        },
                    ],
                },
            ],
        }
    }

    #[test]
    fn shares_and_stays_are_linear_between_levels_and_held_outside() {
        let t = table();
        t.validate([6, 6, 6]).unwrap();
        assert_eq!(t.cells(), vec![[0, 1, 0], [0, 2, 0]]);
        let (w, s) = t.at([0, 1, 0], 150.0);
        assert!((w - 0.3).abs() < 1e-12 && (s - 3.0).abs() < 1e-12);
        assert_eq!(t.at([0, 1, 0], 50.0), (0.2, 2.0));
        assert_eq!(t.at([0, 1, 0], 250.0), (0.4, 4.0));
        // Missing at 100 rpm: w grows from 0, T is the 200 rpm one.
        let (w, s) = t.at([0, 2, 0], 125.0);
        assert!((w - 0.125).abs() < 1e-12 && (s - 3.0).abs() < 1e-12);
        assert_eq!(t.at([3, 3, 3], 150.0), (0.0, 0.0));
    }

    #[test]
    fn bad_tables_are_refused() {
        let mut t = table();
        t.levels[1].rpm = 100.0;
        assert!(t.validate([6, 6, 6]).is_err());
        let mut t = table();
        t.levels[0].cells[0].share = 1.0;
        assert!(t.validate([6, 6, 6]).is_err());
        let mut t = table();
        t.levels[0].cells[0].mean_stay_s = 0.0;
        assert!(t.validate([6, 6, 6]).is_err());
        assert!(table().validate([6, 2, 6]).is_err());
    }

    #[test]
    fn the_exchange_keeps_the_count_and_sets_the_tail_mean() {
        let (k, w, t) = (2.0, 0.3, 5.0);
        let (f, a, b) = exchange(k, w, t);
        // Steady state: N_m = (1 − w), N_r = w, exchange balanced, outflow k.
        assert!((a * (1.0 - w) - b * w).abs() < 1e-12);
        assert!((k * f * (1.0 - w) - k).abs() < 1e-12);
        // Tail mean 1 / (β (1 − q)), q = α / (k' + α).
        let q = a / (k * f + a);
        assert!((1.0 / (b * (1.0 - q)) - t).abs() < 1e-9);
        // The exact decay: the slower root of λ² − (k' + α + β) λ + k' β = 0.
        let (s, p) = (k * f + a + b, k * f * b);
        let slow = 0.5 * (s - (s * s - 4.0 * p).sqrt());
        assert!((slow * t - 1.0).abs() < 0.03, "{}", slow * t);
        // No slow phase: nothing taken in, release at k.
        assert_eq!(exchange(k, 0.0, t), (1.0, 0.0, k));
        assert_eq!(exchange(k, 0.5, 0.1), (1.0, 0.0, k));
    }
}
