//! Residence-time distribution from a tracer pulse.
//!
//! A pulse of `M` tracer particles enters the inlet compartments at `t_p`; the exit-age
//! density is `E(s) = Q_tracer(t_p + s) / M` (1/s). Its moments come exactly from the
//! moment rows of the generator ([`crate::flux`]): with `W` the cumulative tracer
//! discharge, `W₂ = ∫ W dt`, `W₃ = ∫ W₂ dt` at the end time and `T = t_end − t_p`,
//!
//! ```text
//! m₀ = W,   m₁ = ∫ s dW = T W − W₂,   m₂ = ∫ s² dW = T² W − 2 T W₂ + 2 W₃,
//! τ = m₁/m₀,   σ² = m₂/m₀ − τ²,
//! ```
//!
//! so under the exact (uniformization) integrator they carry no quadrature error, only the
//! truncation at `t_end` (`recovered = m₀/M` says how much left). The axial-dispersion
//! Péclet number for open–open boundaries solves `σ²/τ² = 2/Pe + 8/Pe²`
//! (Levenspiel 1999, ch. 13), and the number of blade passes is `∫_{t_p}^{t_p+τ} rpm/60 dt`.
//!
//! For a feed whose material-1 fraction is white noise, constant on intervals `Δ`, the
//! outlet fraction is `c_out(t) = Σ_k p_k c_in,k` with `p_k = F((k+1)Δ) − F(kΔ)` and `F` the
//! cumulative RTD, so the variance reduction ratio is `VRR = 1 / Σ_k p_k²`
//! ([`Rtd::variance_reduction`]), ≈ `1 / (Δ ∫ E² ds)` for `Δ ≪ τ`
//! (Danckwerts 1953; Gao et al. 2011, Powder Technol. 208, 122).
//!
//! # References
//! O. Levenspiel (1999), Chemical Reaction Engineering, 3rd ed., Wiley, ch. 11–14;
//! P. V. Danckwerts (1953), Chem. Eng. Sci. 2, 1.

use serde::Serialize;

use crate::report::{Record, TracerPulse};

/// A residence-time distribution.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rtd {
    /// Pulse time (s).
    pub t_pulse_s: f64,
    /// Tracer injected (particles).
    pub injected: f64,
    /// Fraction of the tracer discharged by the end of the run.
    pub recovered: f64,
    /// Exit ages `s = t − t_p` of the records (s).
    pub age_s: Vec<f64>,
    /// `E(s)` at those ages (1/s).
    pub e_per_s: Vec<f64>,
    /// Cumulative `F(s)` at those ages.
    pub cumulative: Vec<f64>,
    /// Blade speed of the step ending at each age (rpm).
    #[serde(skip)]
    rpm: Vec<f64>,
    /// Mean residence time `τ` (s).
    pub mean_s: f64,
    /// Variance `σ²` (s²).
    pub variance_s2: f64,
    /// `σ²/τ²`.
    pub sigma2_theta: f64,
    /// Open–open axial-dispersion Péclet number; `None` when `σ²/τ² ≤ 0`.
    pub peclet: Option<f64>,
    /// Blade passes during one mean residence time.
    pub blade_passes: f64,
}

/// Solve `σ²/τ² = 2/Pe + 8/Pe²` for `Pe > 0`: with `x = 1/Pe`, `8x² + 2x − r = 0`.
pub fn peclet_open_open(sigma2_theta: f64) -> Option<f64> {
    if !(sigma2_theta.is_finite() && sigma2_theta > 0.0) {
        return None;
    }
    let x = (-2.0 + (4.0 + 32.0 * sigma2_theta).sqrt()) / 16.0;
    (x > 0.0).then(|| 1.0 / x)
}

/// Open–open axial-dispersion E(t) (1/s) at Péclet `pe` and mean `tau` (s) (Levenspiel,
/// Chemical Reaction Engineering, 3rd ed., eq. 13.14):
/// `E(t) = (1/τ) √(Pe / (4π θ)) exp(−Pe (1 − θ)² / (4 θ))`, `θ = t/τ`; 0 for `t ≤ 0` or
/// non-positive parameters. Its moments are `∫E = 1`, mean `τ (1 + 2/Pe)`.
pub fn dispersion_e(t: f64, tau: f64, pe: f64) -> f64 {
    if t <= 0.0 || tau <= 0.0 || pe <= 0.0 {
        return 0.0;
    }
    let th = t / tau;
    (pe / (4.0 * std::f64::consts::PI * th)).sqrt() * (-pe * (1.0 - th).powi(2) / (4.0 * th)).exp()
        / tau
}

impl Rtd {
    pub(crate) fn from_run(p: TracerPulse, t_end_s: f64, w: [f64; 3], records: &[Record]) -> Self {
        let m = p.particles;
        let big_t = t_end_s - p.t_s;
        let m0 = w[0];
        let m1 = big_t * w[0] - w[1];
        let m2 = big_t * big_t * w[0] - 2.0 * big_t * w[1] + 2.0 * w[2];
        let (mean_s, variance_s2) = if m0 > 0.0 {
            let tau = m1 / m0;
            (tau, m2 / m0 - tau * tau)
        } else {
            (f64::NAN, f64::NAN)
        };
        let sigma2_theta = variance_s2 / (mean_s * mean_s);
        let mut age_s = Vec::new();
        let mut e_per_s = Vec::new();
        let mut cumulative = Vec::new();
        let mut rpm = Vec::new();
        for r in records {
            if r.t_s < p.t_s - 1e-9 * p.t_s.max(1.0) {
                continue;
            }
            let tr = r.tracer.unwrap_or([0.0; 3]);
            age_s.push((r.t_s - p.t_s).max(0.0));
            e_per_s.push(tr[1] / m);
            cumulative.push(tr[2] / m);
            rpm.push(r.rpm);
        }
        let mut rtd = Self {
            t_pulse_s: p.t_s,
            injected: m,
            recovered: m0 / m,
            age_s,
            e_per_s,
            cumulative,
            rpm,
            mean_s,
            variance_s2,
            sigma2_theta,
            peclet: peclet_open_open(sigma2_theta),
            blade_passes: f64::NAN,
        };
        rtd.blade_passes = rtd.revolutions_until(mean_s);
        rtd
    }

    /// Blade revolutions between the pulse and age `s` (steps of the record grid).
    fn revolutions_until(&self, s: f64) -> f64 {
        if !s.is_finite() {
            return f64::NAN;
        }
        let mut rev = 0.0;
        for j in 1..self.age_s.len() {
            let (a, b) = (self.age_s[j - 1], self.age_s[j].min(s));
            if b > a {
                rev += self.rpm[j] / 60.0 * (b - a);
            }
        }
        rev
    }

    /// `F(s)` by linear interpolation of the recorded cumulative RTD (held past the end).
    pub fn cumulative_at(&self, s: f64) -> f64 {
        let k = self.age_s.partition_point(|&a| a <= s);
        if k == 0 {
            return 0.0;
        }
        if k == self.age_s.len() {
            return self.cumulative[k - 1];
        }
        let (a0, a1) = (self.age_s[k - 1], self.age_s[k]);
        let (f0, f1) = (self.cumulative[k - 1], self.cumulative[k]);
        f0 + (f1 - f0) * (s - a0) / (a1 - a0)
    }

    /// The age (s) by which a share `p` of the injected tracer has left: the `p`-quantile of
    /// the exit-age distribution, by linear interpolation of the recorded `F(s)`; `None`
    /// when less than `p` was recovered by the end of the run or `p ∉ (0, 1)`.
    pub fn quantile_s(&self, p: f64) -> Option<f64> {
        if !(p > 0.0 && p < 1.0) {
            return None;
        }
        let k = self.cumulative.iter().position(|&f| f >= p)?;
        if k == 0 {
            return Some(self.age_s[0]);
        }
        let (a0, a1) = (self.age_s[k - 1], self.age_s[k]);
        let (f0, f1) = (self.cumulative[k - 1], self.cumulative[k]);
        Some(if f1 > f0 {
            a0 + (a1 - a0) * (p - f0) / (f1 - f0)
        } else {
            a1
        })
    }

    /// Variance reduction ratio for white noise constant on intervals of `interval_s`:
    /// `1 / Σ_k p_k²`, `p_k = F((k+1)Δ) − F(kΔ)` over the recorded ages. `None` for a bad
    /// interval or an empty RTD.
    pub fn variance_reduction(&self, interval_s: f64) -> Option<f64> {
        let end = *self.age_s.last()?;
        if !(interval_s.is_finite() && interval_s > 0.0) {
            return None;
        }
        let mut s2 = 0.0;
        let mut k = 0.0;
        while k * interval_s < end {
            let p = self.cumulative_at((k + 1.0) * interval_s) - self.cumulative_at(k * interval_s);
            s2 += p * p;
            k += 1.0;
        }
        (s2 > 0.0).then(|| 1.0 / s2)
    }
}
