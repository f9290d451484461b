//! Residence-time statistics of the particles a DEM campaign discharged.
//!
//! Every exit of the full blender carries the particle's first-seen (entry) time and the
//! time it crossed the outlet ([`crate::dataset::ExitRecord`]); its age is
//! `a = t_exit − t_entry` (s). At a settled level the ages of the particles leaving in a
//! window sample the exit-age density `E(a)` of that level, with two limits that the
//! statistics state rather than hide:
//!
//! - **Censoring.** A particle that has not left by the end of the window has no age, so
//!   the window sees no age longer than `t_exit − t_0` of the campaign start `t_0`.
//! - **History.** A particle older than the time since the last rpm change, `A`, entered
//!   under the previous rpm. [`AgeStats::within`] keeps only ages `≤ A` of exits at or
//!   after `t_change + A`, which at a steady level sample `E(a | a ≤ A)` without either
//!   bias, and [`LevelAges::share_within`] is the estimate of `F(A)`.
//!
//! Moments are the sample mean `τ = Σ a / n`, the variance `σ² = Σ (a − τ)² / (n − 1)`, and
//! `σ²/τ²`; quantiles are by the nearest rank (`a_(⌈p n⌉)`, 1-based, sorted).

use serde::Serialize;

use crate::dataset::Dataset;

/// Moments and quantiles of a set of exit ages.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AgeStats {
    /// Number of exits.
    pub n: usize,
    /// Mean age `τ` (s).
    pub mean_s: f64,
    /// Sample variance `σ²` (s²); 0 for one exit.
    pub variance_s2: f64,
    /// `σ²/τ²`.
    pub sigma2_theta: f64,
    /// Standard error of `σ²/τ²` from the sampling of `n` exits, by the delta method
    /// (`g = V/M²`, `V` the variance and `M` the mean):
    /// `Var g ≈ [ (2V/M³)² V − 2 (2V/M³)(1/M²) μ₃ + (1/M²)² (μ₄ − V²) ] / n`, with `μ₃`, `μ₄` the
    /// sample central moments. A long tail of rare, long stays makes it large: it is the
    /// noise floor of any comparison with this `σ²/τ²`.
    pub sigma2_theta_se: f64,
    /// Median (s).
    pub p50_s: f64,
    /// 95th percentile (s).
    pub p95_s: f64,
    /// 99th percentile (s).
    pub p99_s: f64,
    /// Longest age (s).
    pub max_s: f64,
}

impl AgeStats {
    /// Statistics of `ages` (s), which are sorted in place; `None` when empty or when an
    /// age is not finite.
    pub fn of(ages: &mut [f64]) -> Option<AgeStats> {
        if ages.is_empty() || ages.iter().any(|a| !a.is_finite()) {
            return None;
        }
        ages.sort_by(f64::total_cmp);
        let n = ages.len();
        let mean = ages.iter().sum::<f64>() / n as f64;
        let var = if n > 1 {
            ages.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1) as f64
        } else {
            0.0
        };
        let rank = |p: f64| ages[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        let central = |k: i32| ages.iter().map(|a| (a - mean).powi(k)).sum::<f64>() / n as f64;
        let (m3, m4) = (central(3), central(4));
        let (dm, dv) = (-2.0 * var / mean.powi(3), 1.0 / (mean * mean));
        let var_g = (dm * dm * var + 2.0 * dm * dv * m3 + dv * dv * (m4 - var * var)) / n as f64;
        Some(AgeStats {
            n,
            mean_s: mean,
            variance_s2: var,
            sigma2_theta: var / (mean * mean),
            sigma2_theta_se: var_g.max(0.0).sqrt(),
            p50_s: rank(0.5),
            p95_s: rank(0.95),
            p99_s: rank(0.99),
            max_s: ages[n - 1],
        })
    }

    /// Statistics of the ages `≤ limit_s` among `ages`; `None` when none is.
    pub fn within(ages: &[f64], limit_s: f64) -> Option<AgeStats> {
        let mut v: Vec<f64> = ages.iter().copied().filter(|&a| a <= limit_s).collect();
        Self::of(&mut v)
    }
}

/// The exit ages of one window of a campaign at one rpm.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LevelAges {
    /// Window of exit times `[t0, t1]` (s).
    pub window_s: (f64, f64),
    /// Time from the rpm change to the window's start, `A` (s): every exit of the window
    /// younger than this entered at the window's rpm.
    pub limit_s: f64,
    /// Every exit of the window (censored at `t_exit − t_0` only).
    pub all: AgeStats,
    /// The exits no older than `limit_s`: `E(a | a ≤ A)` at a steady level.
    pub within: Option<AgeStats>,
    /// Share of the window's exits no older than `limit_s` (the estimate of `F(A)`).
    pub share_within: f64,
}

impl Dataset {
    /// The ages (s) of the particles of campaign `campaign` that left in `[t0_s, t1_s]`.
    pub fn exit_ages(&self, campaign: u32, t0_s: f64, t1_s: f64) -> Vec<f64> {
        self.exits
            .iter()
            .filter(|e| e.campaign == campaign && e.exit_s >= t0_s && e.exit_s <= t1_s)
            .map(|e| (e.exit_s - e.entry_s).max(0.0))
            .collect()
    }

    /// Exit ages of campaign `campaign` over `[t1_s − window_s, t1_s]` at a level whose rpm
    /// changed at `change_s`; `None` without exits there.
    pub fn level_ages(
        &self,
        campaign: u32,
        change_s: f64,
        t1_s: f64,
        window_s: f64,
    ) -> Option<LevelAges> {
        let t0 = (t1_s - window_s).max(change_s);
        let mut ages = self.exit_ages(campaign, t0, t1_s);
        let limit = t0 - change_s;
        let within = AgeStats::within(&ages, limit);
        let share = within.as_ref().map_or(0.0, |w| w.n as f64) / ages.len().max(1) as f64;
        Some(LevelAges {
            window_s: (t0, t1_s),
            limit_s: limit,
            all: AgeStats::of(&mut ages)?,
            within,
            share_within: share,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ages of an exponential RTD (a well-mixed tank, `E(a) = e^{−a/τ}/τ`) at the
    /// quantiles `(k − ½)/n`: deterministic, with the closed-form moments in the limit.
    fn exponential(tau: f64, n: usize) -> Vec<f64> {
        (1..=n)
            .map(|k| -tau * (1.0 - (k as f64 - 0.5) / n as f64).ln())
            .collect()
    }

    #[test]
    fn a_well_mixed_tank_gives_its_closed_form_moments() {
        let tau = 2.7;
        let mut a = exponential(tau, 200_000);
        let s = AgeStats::of(&mut a).unwrap();
        // E[a] = τ, Var = τ², so σ²/τ² = 1; median τ ln 2, p95 τ ln 20, p99 τ ln 100.
        assert!((s.mean_s / tau - 1.0).abs() < 1e-3, "{}", s.mean_s);
        assert!((s.sigma2_theta - 1.0).abs() < 5e-3, "{}", s.sigma2_theta);
        // μ₃ = 2τ³, μ₄ = 9τ⁴: n Var(σ²/τ²) = 4 − 8 + 8 = 4, so the standard error is 2/√n.
        let se = s.sigma2_theta_se * (s.n as f64).sqrt();
        assert!((se / 2.0 - 1.0).abs() < 0.02, "{se}");
        assert!((s.p50_s / (tau * 2f64.ln()) - 1.0).abs() < 1e-3);
        assert!((s.p95_s / (tau * 20f64.ln()) - 1.0).abs() < 1e-3);
        assert!((s.p99_s / (tau * 100f64.ln()) - 1.0).abs() < 1e-3);
    }

    #[test]
    fn truncation_gives_the_conditional_exponential() {
        // E(a | a ≤ A) of an exponential: mean τ − A e^{−A/τ} / (1 − e^{−A/τ}).
        let (tau, big_a) = (3.0, 4.0);
        let a = exponential(tau, 400_000);
        let s = AgeStats::within(&a, big_a).unwrap();
        let q = (-big_a / tau).exp();
        let mean = tau - big_a * q / (1.0 - q);
        assert!(
            (s.mean_s / mean - 1.0).abs() < 1e-3,
            "{} vs {mean}",
            s.mean_s
        );
        let share = s.n as f64 / a.len() as f64;
        assert!((share - (1.0 - q)).abs() < 1e-4);
        assert!(s.max_s <= big_a);
    }

    #[test]
    fn small_and_bad_samples() {
        assert!(AgeStats::of(&mut []).is_none());
        assert!(AgeStats::of(&mut [1.0, f64::NAN]).is_none());
        let s = AgeStats::of(&mut [2.0]).unwrap();
        assert_eq!((s.n, s.p95_s, s.variance_s2), (1, 2.0, 0.0));
        // Nearest rank: p95 of 1..=20 is the 19th value, the median the 10th.
        let mut v: Vec<f64> = (1..=20).rev().map(f64::from).collect();
        let s = AgeStats::of(&mut v).unwrap();
        assert_eq!((s.p50_s, s.p95_s, s.max_s), (10.0, 19.0, 20.0));
        assert!((s.variance_s2 - 35.0).abs() < 1e-12);
        assert!(AgeStats::within(&v, 0.5).is_none());
    }
}
