//! Kriging uncertainty carried through the PBM by an ensemble of score draws.
//!
//! Member `m` drives the PBM with the field of Eq. 7 at drawn scores,
//!
//! ```text
//! t̃_ca(q) = t̂_ca(q) + σ_ca(q) · z_{m,c,a,s},    Z̃_c = t̃_c P_c' (+ mean),
//! ```
//!
//! where `t̂` and `σ²` are the Kriging prediction and variance (Eq. 5) of score `a` of
//! component `c`, and `z ~ N(0, 1)` is drawn once per member, score and schedule segment `s`
//! (a distinct (previous rpm, rpm) pair). The Kriging error of a score is a smooth function
//! of the time since change, so it is close to fully correlated within a segment; a fresh
//! draw every step would average out in the PBM's integration and understate the band.
//! Draws of different scores are independent (the Kriging models are). σ is evaluated on a
//! grid of time since change (0.5 s, up to the settling horizon) and shared by all members,
//! because the variance costs far more per query than the mean (a solve per training sample
//! against a dot product). The cache is shared by members running on several threads; draws
//! are a pure function of (seed, member, segment, score), so the ensemble does not depend on
//! the order members run in.

use std::collections::HashMap;
use std::sync::Mutex;

use field::noise::normal;
use field::{FieldStatus, Mesh, Query, VelocityField};

use crate::model::{Predictor, Rom};

/// Grid of the time since change on which σ is evaluated (s).
pub const SIGMA_GRID_S: f64 = 0.5;

type SigmaKey = (u64, u64, u64);

/// σ of every score, keyed by (prev rpm, rpm, time bucket) bit patterns; shared by the
/// members (a lock around the map: one evaluation per key).
#[derive(Default)]
pub struct SigmaCache {
    map: Mutex<HashMap<SigmaKey, std::sync::Arc<Vec<Vec<f64>>>>>,
}

impl SigmaCache {
    /// Variance evaluations done.
    pub fn evaluations(&self) -> usize {
        self.map.lock().map_or(0, |m| m.len())
    }

    fn get(&self, rom: &Rom, q: Query) -> crate::Result<std::sync::Arc<Vec<Vec<f64>>>> {
        let horizon = rom.input_hi[rom.input_hi.len() - 1];
        let bucket = (q.t_since_change_s.min(horizon) / SIGMA_GRID_S).round();
        let key = (q.prev_rpm.to_bits(), q.rpm.to_bits(), bucket.to_bits());
        // A poisoned lock only means another member panicked; the map is still consistent.
        let mut map = self.map.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(sd) = map.get(&key) {
            return Ok(sd.clone());
        }
        let qq = Query {
            t_since_change_s: bucket * SIGMA_GRID_S,
            ..q
        };
        let (_, var) = rom.predict_scores_with_variance(qq)?;
        let sd: Vec<Vec<f64>> = var
            .into_iter()
            .map(|v| v.into_iter().map(|x| x.max(0.0).sqrt()).collect())
            .collect();
        let sd = std::sync::Arc::new(sd);
        map.insert(key, sd.clone());
        Ok(sd)
    }
}

/// One ensemble member: a [`VelocityField`] at drawn scores.
pub struct Member<'a> {
    pred: Predictor<'a>,
    rom: &'a Rom,
    cache: &'a SigmaCache,
    seed: u64,
    member: u64,
    cells: Vec<f64>,
    drawn: Vec<f64>,
}

impl<'a> Member<'a> {
    /// Member `member` of the ensemble seeded with `seed`.
    pub fn new(rom: &'a Rom, cache: &'a SigmaCache, seed: u64, member: u64) -> Self {
        Self {
            pred: rom.predictor(),
            rom,
            cache,
            seed,
            member,
            cells: vec![0.0; rom.active.len()],
            drawn: Vec::new(),
        }
    }

    /// Seed of the draws of member `member` of the ensemble `seed` in the segment of `q`.
    fn stream(seed: u64, member: u64, q: Query) -> u64 {
        let seg = q.prev_rpm.to_bits().rotate_left(17) ^ q.rpm.to_bits();
        seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(member)
            ^ seg
    }
}

impl VelocityField for Member<'_> {
    fn mesh(&self) -> &Mesh {
        self.pred.mesh()
    }

    fn rpm_range(&self) -> (f64, f64) {
        self.pred.rpm_range()
    }

    fn settling_horizon_s(&self) -> f64 {
        self.pred.settling_horizon_s()
    }

    fn is_active(&self, cell: usize) -> bool {
        self.pred.is_active(cell)
    }

    fn velocity_into(&mut self, q: Query, out: &mut [f64]) -> field::Result<FieldStatus> {
        let st = self.pred.predict_into(q, out)?;
        let Self {
            pred,
            rom,
            cache,
            seed,
            member,
            cells,
            drawn,
        } = self;
        let (qc, _) = rom.check_query(q)?;
        let stream = Self::stream(*seed, *member, qc);
        let sd = cache.get(rom, qc)?;
        let n = rom.mesh.n_cells();
        for (c, sdc) in sd.iter().enumerate() {
            drawn.clear();
            drawn.extend_from_slice(&pred.scores()[c]);
            for (a, s) in sdc.iter().enumerate() {
                drawn[a] += s * normal(stream, (c as u64) << 32 | a as u64);
            }
            rom.pca[c].reconstruct_into(drawn, cells);
            for (j, &cell) in rom.active.iter().enumerate() {
                out[c * n + cell] = cells[j];
            }
        }
        Ok(st)
    }
}

/// Percentiles (5 %, 50 %, 95 %) of each column of `series` (members × times), ignoring
/// missing values.
pub fn bands(series: &[Vec<Option<f64>>]) -> [Vec<f64>; 3] {
    let nt = series.iter().map(Vec::len).min().unwrap_or(0);
    let mut out = [vec![f64::NAN; nt], vec![f64::NAN; nt], vec![f64::NAN; nt]];
    let mut col = Vec::with_capacity(series.len());
    for t in 0..nt {
        col.clear();
        col.extend(series.iter().filter_map(|s| s[t]).filter(|v| v.is_finite()));
        if col.is_empty() {
            continue;
        }
        col.sort_by(f64::total_cmp);
        for (k, p) in [0.05, 0.5, 0.95].into_iter().enumerate() {
            out[k][t] = percentile(&col, p);
        }
    }
    out
}

/// Linear-interpolated percentile of sorted values.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    let x = p * (sorted.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    if i + 1 < sorted.len() {
        sorted[i] * (1.0 - f) + sorted[i + 1] * f
    } else {
        sorted[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_column() {
        // 0..=100: the p-th percentile is 100 p exactly.
        let s: Vec<Vec<Option<f64>>> = (0..=100).map(|k| vec![Some(k as f64), None]).collect();
        let [lo, mid, hi] = bands(&s);
        assert!((lo[0] - 5.0).abs() < 1e-12 && (mid[0] - 50.0).abs() < 1e-12);
        assert!((hi[0] - 95.0).abs() < 1e-12);
        assert!(lo[1].is_nan());
    }
}
