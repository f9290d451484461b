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
//! The chain is Markov at the cell level: a particle's next move depends on its cell only.
//! Where the DEM's particles in one cell differ (a few stuck behind the weir among many
//! flowing), the chain averages them, so its tail is what the cell-level transport can
//! carry at best.

use serde::Serialize;

use crate::dataset::SampleTransport;
use crate::error::{DemError, Result};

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
