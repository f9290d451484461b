//! Slow stays per cell: the exponential tail of the measured stay lengths (format version 3),
//! as the share of a cell's count that sits in a slow phase and that phase's mean stay.
//!
//! Over a window of samples, a cell's ended stays (censored ones left out) are counted by
//! length in half-octave bins ([`crate::dataset::stay_bin`]); `n` stays ended and the
//! particles spent `Σ N̄ · intervals` frame intervals in the cell, so the mean stay is
//! `m = Σ N̄ · intervals / n` (intervals). The stays of at least `L_c` intervals (`L_c` the
//! lower edge of the first bin at or above the chosen cut-off) are taken as the slow
//! phase's, which is exponential with mean `T` (intervals): a bin `[lo, hi]` holds the
//! share `e^{−(lo − L_c)/T} − e^{−(hi + 1 − L_c)/T}` of them. `T` is their maximum-likelihood
//! value (golden-section search on `ln T`, to 1e-6 relative). Then
//!
//! ```text
//! p = (n_c / n) · e^{L_c / T}        (share of stays that are slow; n_c at or beyond L_c)
//! w = p T / m                         (share of the cell's count in the slow phase)
//! ```
//!
//! `w` is the share of the particle-time in the cell that slow stays account for. A stay
//! that a frame interval splits into crossings back and forth (many short stays) changes `p`
//! and `m` but hardly `w` or `T`, which is why those two are what a model takes over.
//!
//! A cell has a slow phase only when its tail is real: at least [`PhaseFit::min_tail_stays`]
//! stays at or beyond `L_c`, and a tail share at least [`PhaseFit::min_excess`] times what a
//! geometric stay of the same mean leaves there, `(1 − 1/m)^{L_c − 1}`. `w` is capped at
//! [`MAX_SHARE`].

use crate::dataset::{stay_bin, stay_bin_range, SampleTransport, CENSORED_BIN};

/// Largest slow share a fit reports.
pub const MAX_SHARE: f64 = 0.9;

/// Settings of the tail fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseFit {
    /// Cut-off of the slow stays (s); rounded up to the lower edge of a half-octave bin.
    pub tail_from_s: f64,
    /// Fewest stays at or beyond the cut-off.
    pub min_tail_stays: u64,
    /// Least ratio of the tail share to the geometric stay's.
    pub min_excess: f64,
}

impl Default for PhaseFit {
    fn default() -> Self {
        Self {
            tail_from_s: 2.56,
            min_tail_stays: 20,
            min_excess: 2.0,
        }
    }
}

/// The slow phase of one cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlowPhase {
    /// Cell (flat index).
    pub cell: usize,
    /// `w`: share of the cell's count in the slow phase.
    pub share: f64,
    /// `T`: mean slow stay (s).
    pub mean_stay_s: f64,
    /// `p`: share of the ended stays that are slow.
    pub stay_share: f64,
    /// Mean stay over all ended stays (s).
    pub mean_all_s: f64,
    /// Stays ended, and those at or beyond the cut-off.
    pub stays: (u64, u64),
}

/// Stay counts of every cell over a window of samples.
#[derive(Debug, Clone, PartialEq)]
pub struct StayTally {
    /// Frame interval (s).
    pub interval_s: f64,
    /// Per cell: ended stays by bin (`bins[cell][bin]`).
    pub bins: Vec<Vec<u64>>,
    /// Per cell: `Σ N̄ · intervals` (particle-intervals spent in the cell).
    pub particle_intervals: Vec<f64>,
}

impl StayTally {
    /// Sum `window` (its samples' transport; stays recorded); `None` when no sample has
    /// frame intervals or stays.
    pub fn new(window: &[&SampleTransport]) -> Option<StayTally> {
        let n = window.first()?.source.len();
        let (mut iv, mut dur) = (0u64, 0.0);
        let mut bins = vec![Vec::new(); n];
        let mut pi = vec![0.0; n];
        for t in window {
            iv += u64::from(t.intervals);
            dur += t.duration_s;
            for (p, s) in t.source.iter().enumerate().take(n) {
                pi[p] += f64::from(*s) * f64::from(t.intervals);
            }
            for st in t.stays.as_ref()? {
                let p = st.cell as usize;
                if st.bin == CENSORED_BIN || p >= n {
                    continue;
                }
                let b: &mut Vec<u64> = &mut bins[p];
                let k = st.bin as usize;
                if b.len() <= k {
                    b.resize(k + 1, 0);
                }
                b[k] += u64::from(st.count);
            }
        }
        (iv > 0).then(|| StayTally {
            interval_s: dur / iv as f64,
            bins,
            particle_intervals: pi,
        })
    }

    /// The slow phase of every cell that has one under `fit`.
    pub fn fit(&self, fit: &PhaseFit) -> Vec<SlowPhase> {
        (0..self.bins.len())
            .filter_map(|p| {
                fit_cell(
                    p,
                    &self.bins[p],
                    self.particle_intervals[p],
                    self.interval_s,
                    fit,
                )
            })
            .collect()
    }
}

/// The first bin whose lengths start at or beyond `len` intervals, and its lower edge.
fn cut_bin(len: u32) -> (usize, u32) {
    let mut b = stay_bin(len.max(1));
    loop {
        if let Some((lo, _)) = stay_bin_range(b) {
            if lo >= len {
                return (b as usize, lo);
            }
        }
        b += 1;
    }
}

/// Fit one cell: `bins` its ended stays by bin, `pi` its particle-intervals.
fn fit_cell(cell: usize, bins: &[u64], pi: f64, dt_s: f64, fit: &PhaseFit) -> Option<SlowPhase> {
    if !(dt_s > 0.0 && fit.tail_from_s > 0.0) {
        return None;
    }
    let n: u64 = bins.iter().sum();
    let lc_len = (fit.tail_from_s / dt_s).ceil().min(f64::from(u32::MAX / 2)) as u32;
    let (bc, lc) = cut_bin(lc_len.max(2));
    let tail: Vec<(f64, f64, f64)> = bins
        .iter()
        .enumerate()
        .skip(bc)
        .filter(|(_, &c)| c > 0)
        .filter_map(|(b, &c)| {
            let (lo, hi) = stay_bin_range(b as u32)?;
            Some((f64::from(lo - lc), f64::from(hi + 1 - lc), c as f64))
        })
        .collect();
    let nc: f64 = tail.iter().map(|t| t.2).sum();
    if n == 0 || (nc as u64) < fit.min_tail_stays.max(1) || pi <= 0.0 {
        return None;
    }
    let m = pi / n as f64;
    let geometric = if m > 1.0 {
        (1.0 - 1.0 / m).powf(f64::from(lc) - 1.0)
    } else {
        0.0
    };
    if nc / (n as f64) < fit.min_excess * geometric {
        return None;
    }
    // Log-likelihood of the binned tail under an exponential of mean T (intervals).
    let ll = |ln_t: f64| -> f64 {
        let t = ln_t.exp();
        tail.iter()
            .map(|&(a, b, c)| {
                let pr = (-a / t).exp() - (-b / t).exp();
                c * pr.max(f64::MIN_POSITIVE).ln()
            })
            .sum()
    };
    let (mut lo, mut hi) = (0.0f64, (1e9f64).ln());
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut f1, mut f2) = (ll(x1), ll(x2));
    while hi - lo > 1e-6 {
        if f1 < f2 {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = ll(x2);
        } else {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = ll(x1);
        }
    }
    let t = (0.5 * (lo + hi)).exp();
    let p = (nc / n as f64 * (f64::from(lc) / t).exp()).min(1.0);
    let w = (p * t / m).min(MAX_SHARE);
    (w.is_finite() && w > 0.0).then_some(SlowPhase {
        cell,
        share: w,
        mean_stay_s: t * dt_s,
        stay_share: p,
        mean_all_s: m * dt_s,
        stays: (n, nc as u64),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Stay;

    /// Seeded uniform draws on (0, 1).
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
    }

    /// One window whose cell 0 ended `stays` (lengths in intervals) and held `n_bar`.
    fn window(stays: &[u32], n_bar: f32, intervals: u32) -> SampleTransport {
        let mut bins = std::collections::BTreeMap::new();
        for &l in stays {
            *bins.entry(stay_bin(l)).or_insert(0u32) += 1;
        }
        SampleTransport {
            intervals,
            duration_s: 0.02 * f64::from(intervals),
            source: vec![n_bar, 0.0],
            stay: vec![0, 0],
            exits: vec![0, 0],
            entries: vec![0, 0],
            moves: Vec::new(),
            stays: Some(
                bins.into_iter()
                    .map(|(bin, count)| Stay {
                        cell: 0,
                        bin,
                        count,
                    })
                    .collect(),
            ),
        }
    }

    #[test]
    fn a_hyperexponential_stay_gives_back_its_slow_share_and_mean() {
        // Stays of 0.02 s intervals: fast mean 10 intervals, slow mean 200 (4 s), a
        // share p = 0.06 slow. Closed form: w = p T / (p T + (1 − p) F).
        let (p, f, t) = (0.06, 10.0, 200.0);
        let mut u = uniform(7);
        let lens: Vec<u32> = (0..200_000)
            .map(|_| {
                let mean: f64 = if u() < p { t } else { f };
                // Geometric on 1, 2, ... with mean `mean`.
                (u().ln() / (1.0 - 1.0 / mean).ln()).ceil().max(1.0) as u32
            })
            .collect();
        let total: f64 = lens.iter().map(|&l| f64::from(l)).sum();
        let iv = 10_000;
        let w_true = p * t / (p * t + (1.0 - p) * f);
        let tr = window(&lens, (total / f64::from(iv)) as f32, iv);
        let tally = StayTally::new(&[&tr]).unwrap();
        let fits = tally.fit(&PhaseFit::default());
        assert_eq!(fits.len(), 1);
        let s = fits[0];
        assert!((s.mean_stay_s / (t * 0.02) - 1.0).abs() < 0.03, "{s:?}");
        assert!((s.stay_share / p - 1.0).abs() < 0.05, "{s:?}");
        assert!(
            (s.share / w_true - 1.0).abs() < 0.05,
            "{s:?} against w = {w_true}"
        );
    }

    #[test]
    fn a_geometric_stay_has_no_slow_phase() {
        // Mean 20 intervals: beyond 128 a geometric stay leaves 0.15 %, the fit needs 2×.
        let mut u = uniform(3);
        let lens: Vec<u32> = (0..100_000)
            .map(|_| (u().ln() / (1.0 - 1.0 / 20.0f64).ln()).ceil().max(1.0) as u32)
            .collect();
        let total: f64 = lens.iter().map(|&l| f64::from(l)).sum();
        let tr = window(&lens, (total / 10_000.0) as f32, 10_000);
        let fits = StayTally::new(&[&tr]).unwrap().fit(&PhaseFit::default());
        assert!(fits.is_empty(), "{fits:?}");
    }

    #[test]
    fn the_cut_off_is_a_bin_edge_at_or_beyond_it() {
        for len in [2u32, 3, 100, 128, 129, 1000] {
            let (b, lo) = cut_bin(len);
            assert!(lo >= len);
            assert_eq!(stay_bin(lo) as usize, b);
            // The bin below starts before `len`.
            assert!(stay_bin(lo - 1) < b as u32 || lo == len);
        }
    }
}
