//! The Markov chain of the measured moves: what the DEM's own cell-to-cell transport gives
//! for hold-up and residence time, with no ROM and no flux closure in between.
//!
//! Over a window of samples with transport counts ([`crate::dataset::SampleTransport`]), every
//! observation of a particle in cell `p` at the start of a frame interval (length `Δ`, s)
//! ends in a stay, a move to `q` or an exit, so
//!
//! ```text
//! P_pq = Σ moves_pq / T_p,   P_pp = Σ stay_p / T_p,   x_p = Σ exits_p / T_p,
//! T_p  = Σ stay_p + Σ_q moves_pq + Σ exits_p          (particle-intervals in p)
//! ```
//!
//! is the one-interval transition matrix of a discrete-time chain with the outlet as its
//! absorbing state (row sums of `P` plus `x` are 1 exactly), and `e_p = Σ entries_p / I`
//! the particles entering cell `p` per interval (`I` intervals). A particle entering in `p`
//! leaves after `K` intervals with
//!
//! ```text
//! v_0 = e / Σ e,   v_{k+1} = v_k P,   Pr(K = k + 1) = v_k · x,
//! ```
//!
//! so its age `a = K Δ` (s) has the exit-age distribution of the chain. The same iteration
//! gives the steady state under the measured entries, `n = (Σ e) Σ_k v_k` (particles per
//! cell, `n = e + n P`), whose total is Little's law `H = (Σ e) E[K]`. The iteration stops
//! once the mass still inside is below [`ChainParams::tail`] (or after
//! [`ChainParams::max_intervals`]); moments are of the recovered distribution and `residual`
//! says how much is missing.
//!
//! The chain is Markov at the cell level: a particle's next move depends on its cell only,
//! and its stay in a cell is geometric. Where the DEM's particles in one cell differ (a few
//! buried in a heap among many flowing through), the chain averages them, so its tail is
//! what cell-level rates can carry at best.
//!
//! # Semi-Markov: the measured stay lengths
//! [`SemiMarkov`] keeps the cell-to-cell destinations of the chain but draws each stay's
//! length from the stays measured in that cell (format version 3: half-octave bins, a
//! length uniform within its bin), so a cell where most particles pass in a few intervals
//! and a few stay hundreds keeps both. Its exit ages come from following
//! [`SemiMarkov::exit_ages`]`(particles, seed)` particles from the measured entries (a
//! seeded Monte Carlo: the standard error of `τ` is about `σ/√particles`); the hold-up
//! is Little's law, entries per second times `τ`. The stay's length and the cell it
//! moves to next are drawn independently, and censored stays are left out.

use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::dataset::{stay_bin_range, SampleTransport, CENSORED_BIN};
use crate::error::{DemError, Result};
use crate::exit_ages::AgeStats;

/// Iteration limits of [`MoveChain::exit_ages`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainParams {
    /// Stop once the mass still in the mesh is below this fraction.
    pub tail: f64,
    /// Stop after this many intervals in any case.
    pub max_intervals: usize,
}

impl Default for ChainParams {
    fn default() -> Self {
        ChainParams {
            tail: 1e-7,
            max_intervals: 2_000_000,
        }
    }
}

/// One-interval transition counts aggregated over a window, as probabilities.
#[derive(Debug, Clone, PartialEq)]
pub struct MoveChain {
    /// Frame interval `Δ` (s): the windows' total duration over their intervals.
    pub interval_s: f64,
    /// Stay probability per cell.
    stay: Vec<f64>,
    /// Exit probability per cell.
    exit: Vec<f64>,
    /// Moves `(from, to, probability)`.
    moves: Vec<(u32, u32, f64)>,
    /// Particles entering each cell per interval.
    entries: Vec<f64>,
    /// Mean count per cell over the window's start frames (particles).
    pub mean_counts: Vec<f64>,
}

/// The chain's steady state and exit-age distribution.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChainAges {
    /// Steady-state particles in the mesh under the measured entries, `H = (Σ e) E[K]`.
    pub holdup: f64,
    /// Mean age `τ` (s).
    pub mean_s: f64,
    /// `σ²/τ²`.
    pub sigma2_theta: f64,
    /// Median (s).
    pub p50_s: f64,
    /// 95th percentile (s).
    pub p95_s: f64,
    /// 99th percentile (s).
    pub p99_s: f64,
    /// Mass not recovered when the iteration stopped.
    pub residual: f64,
    /// Intervals iterated.
    pub intervals: usize,
    /// `F(a)` (share of the entering particles gone by age `a`) at the ages asked for.
    pub cumulative_at: Vec<(f64, f64)>,
    /// Conditional `τ` and `σ²/τ²` of the ages `≤ a`, at the same ages; `None` when no
    /// mass lies there.
    pub within: Vec<Option<(f64, f64)>>,
}

impl MoveChain {
    /// Aggregate the transport counts of `windows` (one entry per sample).
    ///
    /// # Errors
    /// [`DemError::InvalidParameter`] when the windows hold no interval, no entries or no exits, or
    /// their per-cell vectors differ in length.
    pub fn from_windows(windows: &[&SampleTransport]) -> Result<MoveChain> {
        let bad = |m: &str| DemError::InvalidParameter {
            name: "transport window",
            msg: m.to_string(),
        };
        let n = windows.first().ok_or_else(|| bad("no samples"))?.stay.len();
        let mut stay = vec![0.0; n];
        let mut exit = vec![0.0; n];
        let mut entries = vec![0.0; n];
        let mut source = vec![0.0; n];
        let mut moves: std::collections::BTreeMap<(u32, u32), f64> = Default::default();
        let (mut intervals, mut duration) = (0u64, 0.0);
        for w in windows {
            if w.stay.len() != n
                || w.exits.len() != n
                || w.entries.len() != n
                || w.source.len() != n
            {
                return Err(bad("samples differ in their number of cells"));
            }
            intervals += u64::from(w.intervals);
            duration += w.duration_s;
            for p in 0..n {
                stay[p] += f64::from(w.stay[p]);
                exit[p] += f64::from(w.exits[p]);
                entries[p] += f64::from(w.entries[p]);
                source[p] += f64::from(w.source[p]) * f64::from(w.intervals);
            }
            for m in &w.moves {
                if m.from as usize >= n || m.to as usize >= n {
                    return Err(bad("a move names a cell outside the mesh"));
                }
                *moves.entry((m.from, m.to)).or_default() += f64::from(m.count);
            }
        }
        if intervals == 0 || duration <= 0.0 {
            return Err(bad("the window holds no frame interval"));
        }
        let mut total = stay.clone();
        for (p, e) in exit.iter().enumerate() {
            total[p] += e;
        }
        for (&(f, _), &c) in &moves {
            total[f as usize] += c;
        }
        let norm = |v: &mut [f64]| {
            for (x, &t) in v.iter_mut().zip(&total) {
                *x = if t > 0.0 { *x / t } else { 0.0 };
            }
        };
        norm(&mut stay);
        norm(&mut exit);
        let moves: Vec<(u32, u32, f64)> = moves
            .into_iter()
            .map(|((f, t), c)| (f, t, c / total[f as usize]))
            .collect();
        let ni = intervals as f64;
        for e in &mut entries {
            *e /= ni;
        }
        if entries.iter().sum::<f64>() <= 0.0 {
            return Err(bad("no particle entered in the window"));
        }
        if exit.iter().all(|&x| x <= 0.0) {
            return Err(bad("no particle left in the window"));
        }
        Ok(MoveChain {
            interval_s: duration / ni,
            stay,
            exit,
            moves,
            entries,
            mean_counts: source.iter().map(|s| s / ni).collect(),
        })
    }

    /// Steady state and exit ages (see the module docs); `ages_s` are the ages at which
    /// `F(a)` and the conditional moments are reported.
    pub fn exit_ages(&self, params: ChainParams, ages_s: &[f64]) -> ChainAges {
        let n = self.stay.len();
        let e_sum: f64 = self.entries.iter().sum();
        let mut v: Vec<f64> = self.entries.iter().map(|e| e / e_sum).collect();
        let mut w = vec![0.0; n];
        let dt = self.interval_s;
        // Exit pmf: pmf[k] = Pr(K = k + 1), age (k + 1) Δ.
        let mut pmf = Vec::new();
        let mut inside = 1.0;
        let mut visits = 0.0;
        while inside > params.tail && pmf.len() < params.max_intervals {
            visits += inside;
            let out: f64 = v.iter().zip(&self.exit).map(|(a, x)| a * x).sum();
            pmf.push(out);
            for p in 0..n {
                w[p] = v[p] * self.stay[p];
            }
            for &(f, t, pr) in &self.moves {
                w[t as usize] += v[f as usize] * pr;
            }
            std::mem::swap(&mut v, &mut w);
            inside = v.iter().sum();
        }
        let got: f64 = pmf.iter().sum();
        let age = |k: usize| (k + 1) as f64 * dt;
        let moments = |upto: f64| {
            let (mut m0, mut m1, mut m2) = (0.0, 0.0, 0.0);
            for (k, &p) in pmf.iter().enumerate() {
                let a = age(k);
                if a > upto {
                    break;
                }
                m0 += p;
                m1 += p * a;
                m2 += p * a * a;
            }
            (m0 > 0.0).then(|| {
                let tau = m1 / m0;
                (m0, tau, (m2 / m0 - tau * tau) / (tau * tau))
            })
        };
        let (_, tau, s2) = moments(f64::INFINITY).unwrap_or((0.0, f64::NAN, f64::NAN));
        let quantile = |q: f64| {
            let mut c = 0.0;
            for (k, &p) in pmf.iter().enumerate() {
                c += p;
                if c >= q * got {
                    return age(k);
                }
            }
            f64::NAN
        };
        ChainAges {
            holdup: e_sum * visits,
            mean_s: tau,
            sigma2_theta: s2,
            p50_s: quantile(0.5),
            p95_s: quantile(0.95),
            p99_s: quantile(0.99),
            residual: 1.0 - got,
            intervals: pmf.len(),
            cumulative_at: ages_s
                .iter()
                .map(|&a| (a, moments(a).map_or(0.0, |m| m.0)))
                .collect(),
            within: ages_s
                .iter()
                .map(|&a| moments(a).map(|m| (m.1, m.2)))
                .collect(),
        }
    }
}

/// Cumulative weights of a discrete distribution, for sampling by bisection.
#[derive(Debug, Clone, PartialEq)]
struct Cumulative<T> {
    values: Vec<T>,
    cum: Vec<f64>,
}

impl<T: Copy> Cumulative<T> {
    fn new(items: impl IntoIterator<Item = (T, f64)>) -> Option<Self> {
        let (mut values, mut cum) = (Vec::new(), Vec::new());
        let mut c = 0.0;
        for (v, w) in items {
            if w > 0.0 {
                c += w;
                values.push(v);
                cum.push(c);
            }
        }
        (c > 0.0).then_some(Cumulative { values, cum })
    }

    fn draw(&self, u: f64) -> Option<T> {
        let x = u * self.cum.last()?;
        let k = self
            .cum
            .partition_point(|&c| c <= x)
            .min(self.values.len() - 1);
        self.values.get(k).copied()
    }
}

/// Where a particle goes when its stay ends.
const EXIT: u32 = u32::MAX;

/// The semi-Markov chain of the measured moves and stay lengths (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct SemiMarkov {
    /// Frame interval `Δ` (s).
    pub interval_s: f64,
    /// Entries per second into the mesh.
    pub entries_per_s: f64,
    entry: Cumulative<u32>,
    /// Per cell: stay-length bins, and destinations (a cell or [`EXIT`]).
    stay: Vec<Option<Cumulative<u32>>>,
    dest: Vec<Option<Cumulative<u32>>>,
}

/// Exit ages of the semi-Markov chain.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SemiMarkovAges {
    /// Hold-up by Little's law (particles).
    pub holdup: f64,
    /// Statistics of the simulated ages.
    pub ages: AgeStats,
    /// The same for the ages `≤` each limit asked for; `None` where none is.
    pub within: Vec<Option<AgeStats>>,
    /// Share of the ages `≤` each limit.
    pub share_within: Vec<f64>,
    /// Particles that did not leave within the step limit (left out of the statistics).
    pub unfinished: usize,
}

impl SemiMarkov {
    /// Aggregate `windows`, which must carry stays.
    ///
    /// # Errors
    /// [`DemError::InvalidParameter`] as [`MoveChain::from_windows`], and when a window has
    /// no stays recorded.
    pub fn from_windows(windows: &[&SampleTransport]) -> Result<SemiMarkov> {
        Self::from_chain(&MoveChain::from_windows(windows)?, windows)
    }

    /// The same from `chain`, the [`MoveChain`] of the same `windows` (its destinations and
    /// entries), and the windows' stays.
    ///
    /// # Errors
    /// As [`SemiMarkov::from_windows`].
    pub fn from_chain(chain: &MoveChain, windows: &[&SampleTransport]) -> Result<SemiMarkov> {
        let n = chain.stay.len();
        let mut bins = vec![std::collections::BTreeMap::<u32, f64>::new(); n];
        for w in windows {
            let stays = w.stays.as_ref().ok_or_else(|| DemError::InvalidParameter {
                name: "transport window",
                msg: "no stays recorded (dataset format version 3 has them)".into(),
            })?;
            for st in stays {
                if st.bin != CENSORED_BIN && (st.cell as usize) < n {
                    if let Some(b) = bins.get_mut(st.cell as usize) {
                        *b.entry(st.bin).or_default() += f64::from(st.count);
                    }
                }
            }
        }
        let mut dest: Vec<Vec<(u32, f64)>> = (0..n)
            .map(|p| vec![(EXIT, chain.exit.get(p).copied().unwrap_or(0.0))])
            .collect();
        for &(f, t, pr) in &chain.moves {
            if let Some(d) = dest.get_mut(f as usize) {
                d.push((t, pr));
            }
        }
        let entries_per_interval: f64 = chain.entries.iter().sum();
        let entry = Cumulative::new(
            chain
                .entries
                .iter()
                .enumerate()
                .map(|(p, &e)| (p as u32, e)),
        )
        .ok_or_else(|| DemError::InvalidParameter {
            name: "transport window",
            msg: "no particle entered in the window".into(),
        })?;
        Ok(SemiMarkov {
            interval_s: chain.interval_s,
            entries_per_s: entries_per_interval / chain.interval_s,
            entry,
            stay: bins.into_iter().map(Cumulative::new).collect(),
            dest: dest.into_iter().map(Cumulative::new).collect(),
        })
    }

    /// Follow `particles` particles (seeded by `seed`) for at most `max_intervals` each;
    /// statistics of their ages, and within each of `limits_s`.
    pub fn exit_ages(
        &self,
        particles: usize,
        seed: u64,
        max_intervals: u64,
        limits_s: &[f64],
    ) -> Option<SemiMarkovAges> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut ages = Vec::with_capacity(particles);
        let mut unfinished = 0;
        'particle: for _ in 0..particles {
            let mut c = self.entry.draw(rng.gen())?;
            let mut t = 0u64;
            loop {
                let p = c as usize;
                // A cell with no stay ended in the window is left in one interval.
                let len = match self.stay.get(p).and_then(Option::as_ref) {
                    Some(st) => {
                        let (lo, hi) = st.draw(rng.gen()).and_then(stay_bin_range)?;
                        u64::from(rng.gen_range(lo..=hi))
                    }
                    None => 1,
                };
                t += len;
                if t > max_intervals {
                    unfinished += 1;
                    continue 'particle;
                }
                match self.dest.get(p).and_then(Option::as_ref) {
                    Some(d) => c = d.draw(rng.gen())?,
                    None => break,
                }
                if c == EXIT {
                    break;
                }
            }
            ages.push(t as f64 * self.interval_s);
        }
        let within: Vec<Option<AgeStats>> = limits_s
            .iter()
            .map(|&l| AgeStats::within(&ages, l))
            .collect();
        let share_within = within
            .iter()
            .map(|w| w.as_ref().map_or(0.0, |w| w.n as f64) / ages.len().max(1) as f64)
            .collect();
        let stats = AgeStats::of(&mut ages)?;
        Some(SemiMarkovAges {
            holdup: self.entries_per_s * stats.mean_s,
            ages: stats,
            within,
            share_within,
            unfinished,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Move;

    /// A window of one cell per entry of `stay`/`exits`, with `moves`, 100 intervals.
    fn window(stay: &[u32], exits: &[u32], entries: &[u32], moves: Vec<Move>) -> SampleTransport {
        let mut total: Vec<u32> = stay.iter().zip(exits).map(|(s, e)| s + e).collect();
        for m in &moves {
            total[m.from as usize] += m.count;
        }
        SampleTransport {
            intervals: 100,
            duration_s: 2.0,
            source: total.iter().map(|&t| t as f32 / 100.0).collect(),
            stay: stay.to_vec(),
            exits: exits.to_vec(),
            entries: entries.to_vec(),
            moves,
            stays: None,
        }
    }

    #[test]
    fn one_cell_gives_the_geometric_exit_time() {
        // Stay 0.9, exit 0.1 per Δ = 0.02 s: K ~ Geometric(0.1), E[K] = 10, Var K = 90,
        // so τ = 0.2 s, σ²/τ² = 0.9; median ⌈ln 0.5 / ln 0.9⌉ = 7 intervals.
        let c = MoveChain::from_windows(&[&window(&[900], &[100], &[100], vec![])]).unwrap();
        assert!((c.interval_s - 0.02).abs() < 1e-15);
        let tight = ChainParams {
            tail: 1e-12,
            ..ChainParams::default()
        };
        let a = c.exit_ages(tight, &[0.1]);
        assert!((a.mean_s - 0.2).abs() < 1e-9, "{}", a.mean_s);
        assert!((a.sigma2_theta - 0.9).abs() < 1e-8, "{}", a.sigma2_theta);
        assert!((a.p50_s - 7.0 * 0.02).abs() < 1e-12);
        // One entry per interval, 10 intervals each: H = 10 (Little's law).
        assert!((a.holdup - 10.0).abs() < 1e-9, "{}", a.holdup);
        // F(0.1 s) = 1 − 0.9⁵.
        assert!((a.cumulative_at[0].1 - (1.0 - 0.9f64.powi(5))).abs() < 1e-12);
        assert!(a.residual < 1e-11);
        // The default tail (1e-7) costs 2e-5 of σ²/τ² here.
        let a = c.exit_ages(ChainParams::default(), &[]);
        assert!((a.sigma2_theta - 0.9).abs() < 5e-5, "{}", a.sigma2_theta);
    }

    #[test]
    fn two_cells_in_series_add_their_means_and_variances() {
        // Cell 0 → cell 1 with probability 0.2 (stay 0.8); cell 1 exits with 0.5.
        // K = K0 + K1: E = 5 + 2 = 7 intervals, Var = 0.8/0.04 + 0.5/0.25 = 22.
        let mv = vec![Move {
            from: 0,
            to: 1,
            count: 200,
        }];
        let c = MoveChain::from_windows(&[&window(&[800, 500], &[0, 500], &[50, 0], mv)]).unwrap();
        let a = c.exit_ages(ChainParams::default(), &[]);
        let dt = 0.02;
        assert!((a.mean_s - 7.0 * dt).abs() < 1e-6);
        assert!((a.sigma2_theta - 22.0 / 49.0).abs() < 1e-5);
        // 0.5 entries per interval: H = 3.5, of which 2.5 in cell 0.
        assert!((a.holdup - 3.5).abs() < 1e-5);
    }

    #[test]
    fn semi_markov_with_one_stay_length_is_a_fixed_delay() {
        // Every stay in cell 0 lasts 8 intervals (bin 6 holds 8..=11: a draw in it), then
        // the particle leaves: ages 8-11 intervals, uniformly, mean 9.5 Δ.
        let mut w = window(&[700], &[100], &[100], vec![]);
        w.stays = Some(vec![crate::dataset::Stay {
            cell: 0,
            bin: 6,
            count: 100,
        }]);
        let sm = SemiMarkov::from_windows(&[&w]).unwrap();
        let a = sm.exit_ages(20_000, 1, 1_000_000, &[0.2]).unwrap();
        let dt = 0.02;
        assert!(
            (a.ages.mean_s - 9.5 * dt).abs() < 0.05 * dt,
            "{}",
            a.ages.mean_s
        );
        assert!(a.ages.max_s <= 11.0 * dt + 1e-12 && a.ages.p50_s >= 8.0 * dt - 1e-12);
        // Uniform on {8..11}: variance 1.25 Δ².
        let var = a.ages.sigma2_theta * a.ages.mean_s.powi(2);
        assert!((var / (1.25 * dt * dt) - 1.0).abs() < 0.05, "{var}");
        // One entry per interval (50 /s) times τ.
        assert!((a.holdup - 50.0 * a.ages.mean_s).abs() < 1e-9);
        // 0.2 s = 10 intervals: {8, 9, 10} of {8, 9, 10, 11}.
        assert!((a.share_within[0] - 0.75).abs() < 0.02);
        // The same seed gives the same ages; no stays recorded is an error.
        assert_eq!(
            sm.exit_ages(500, 9, 1_000_000, &[]),
            sm.exit_ages(500, 9, 1_000_000, &[])
        );
        w.stays = None;
        assert!(SemiMarkov::from_windows(&[&w]).is_err());
    }

    #[test]
    fn semi_markov_with_geometric_stays_matches_the_chain() {
        // Stays of the one-cell chain (exit 0.1 a step) by length: Pr(L = l) = 0.9^{l−1} 0.1,
        // binned; the semi-Markov ages then have the chain's τ = 0.2 s and σ²/τ² = 0.9
        // (up to the uniform draw within a bin and the Monte Carlo error).
        let mut bins = std::collections::BTreeMap::new();
        for l in 1..400u32 {
            let p = 0.9f64.powi(l as i32 - 1) * 0.1;
            *bins.entry(crate::dataset::stay_bin(l)).or_insert(0.0) += p * 1e6;
        }
        let mut w = window(&[900], &[100], &[100], vec![]);
        w.stays = Some(
            bins.into_iter()
                .map(|(bin, c): (u32, f64)| crate::dataset::Stay {
                    cell: 0,
                    bin,
                    count: c.round() as u32,
                })
                .filter(|s| s.count > 0)
                .collect(),
        );
        let a = SemiMarkov::from_windows(&[&w])
            .unwrap()
            .exit_ages(100_000, 3, 1_000_000, &[])
            .unwrap();
        assert!(
            (a.ages.mean_s / 0.2 - 1.0).abs() < 0.03,
            "{}",
            a.ages.mean_s
        );
        assert!(
            (a.ages.sigma2_theta / 0.9 - 1.0).abs() < 0.08,
            "{}",
            a.ages.sigma2_theta
        );
    }

    #[test]
    fn bad_windows_are_errors() {
        assert!(MoveChain::from_windows(&[]).is_err());
        let none_in = window(&[10], &[1], &[0], vec![]);
        assert!(MoveChain::from_windows(&[&none_in]).is_err());
        let none_out = window(&[10], &[0], &[1], vec![]);
        assert!(MoveChain::from_windows(&[&none_out]).is_err());
        let mut outside = window(&[10], &[1], &[1], vec![]);
        outside.moves.push(Move {
            from: 0,
            to: 5,
            count: 1,
        });
        assert!(MoveChain::from_windows(&[&outside]).is_err());
    }
}
