//! What a run reports: the request ([`ReportRequest`], [`TracerPulse`]) and the time
//! series at every step end ([`Record`]); the numerical health is in [`crate::run`].
//!
//! At every record time `t` (the start and every step end):
//! * hold-up `H_m = Σ_i N_m,i` of each material `m`;
//! * outlet flow `Q_m = Σ_{i ∈ outlet} k_out,i N_m,i` (particles/s), with the rates of the
//!   step just taken, and the outlet material-1 fraction `c = Q_1 / (Q_1 + Q_2)`;
//! * when asked, the outlet RSD of Eq. 8 over the outlet-slice compartments holding more than
//!   the threshold,
//!   `RSD = σ / C̄,  σ² = Σ_i (C_i − C̄)² / (N − 1),  C_i = N_1,i / (N_1,i + N_2,i)`,
//!   and the RSD of the outlet stream, `sd / mean` of `c` over the records in the trailing
//!   window `(t − W, t]` (sample standard deviation);
//! * with a tracer, its hold-up, outlet flow and cumulative discharge.
//!
//! Health: the relative mass-balance defect of the two materials
//! `|H(0) + fed − discharged − H(t_end)| / (H(0) + fed)`, where `fed` is the feed the steps
//! applied and `discharged` the outlet bin of the state; the smallest compartment count
//! ever recorded; steps, internal steps, products, factorisations, field evaluations and
//! reuses.

use serde::{Deserialize, Serialize};

use crate::flux::Generator;
use crate::mesh::Compartments;

/// A tracer pulse for the RTD: `particles` of a passive species put into the inlet
/// compartments (equal shares) at `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TracerPulse {
    /// Injection time (s), in `[0, t_end)`.
    pub t_s: f64,
    /// Tracer amount (particles); the RTD is normalised by it.
    pub particles: f64,
}

/// What a run computes besides hold-up, outlet flow and outlet composition.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportRequest {
    /// Eq. 8 RSD over the outlet-slice compartments at every record.
    pub outlet_rsd: bool,
    /// Eq. 8 threshold: compartments with more than this many particles enter the RSD
    /// (default 30, the DEM datasets' default).
    pub rsd_min_particles: f64,
    /// RSD of the outlet stream's material-1 fraction over a trailing window (s).
    pub rsd_window_s: Option<f64>,
    /// Carry a tracer and compute the RTD.
    pub tracer: Option<TracerPulse>,
    /// How the sampled outlet RSD's samples are taken ([`Record::outlet_rsd_sampled`]):
    /// `None` for one snapshot, as a single DEM frame.
    pub sample_frames: Option<SampleFrames>,
    /// Carry the age moments of the discharged particles ([`Record::exit_age_moments`];
    /// the uniformization integrator only, [`crate::integrate::Stepper::set_ageing`]).
    pub exit_ages: bool,
}

/// A sample that averages `frames` snapshots `interval_s` apart (a DEM-v2 sample: the
/// dump frames of one 0.1 s window).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SampleFrames {
    /// Snapshots averaged (≥ 1).
    pub frames: u32,
    /// Their spacing (s).
    pub interval_s: f64,
}

impl Default for ReportRequest {
    fn default() -> Self {
        Self {
            outlet_rsd: false,
            rsd_min_particles: f64::from(field::DEFAULT_RSD_MIN_PARTICLES),
            rsd_window_s: None,
            tracer: None,
            sample_frames: None,
            exit_ages: false,
        }
    }
}

/// One record of a run.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Record {
    /// Time (s).
    pub t_s: f64,
    /// Blade speed of the step that ended here (rpm).
    pub rpm: f64,
    /// Feed material-1 fraction of that step.
    pub feed_fraction: f64,
    /// Hold-up of material 1 and 2 (particles).
    pub holdup: [f64; 2],
    /// Outlet flow of material 1 and 2 (particles/s).
    pub outlet_flow_per_s: [f64; 2],
    /// Outlet material-1 fraction; `None` when nothing flows out.
    pub outlet_fraction: Option<f64>,
    /// Cumulative discharge of material 1 and 2 (particles).
    pub discharged: [f64; 2],
    /// Eq. 8 RSD over the outlet slice (when asked; `None` if fewer than two cells qualify).
    pub outlet_rsd: Option<f64>,
    /// Expected Eq. 8 RSD of the outlet slice as a particle sample would measure it (when
    /// asked): the mean-field cell fractions plus each cell's binomial counting variance
    /// `C(1 − C)/N`, times the [`frame_average_factor`] of the request's
    /// [`ReportRequest::sample_frames`] where samples average several snapshots, each cell
    /// weighted by its probability of passing the Eq. 8 count threshold
    /// ([`rsd_eq8_sampled_thresholded`]); comparable with the DEM's binned RSD.
    pub outlet_rsd_sampled: Option<f64>,
    /// RSD of the outlet fraction over the trailing window (when asked).
    pub outlet_window_rsd: Option<f64>,
    /// Tracer hold-up (particles), outlet flow (particles/s) and cumulative discharge
    /// (particles), when traced.
    pub tracer: Option<[f64; 3]>,
    /// With [`ReportRequest::exit_ages`]: over every particle of the two materials
    /// discharged so far, `[n, Σ a, Σ a²]` (particles, s·particles, s²·particles), `a` its
    /// age at discharge (time since it was fed). The exit ages of a window `(t₀, t₁]` have
    /// the mean `Δ(Σ a)/Δn` and the variance `Δ(Σ a²)/Δn − mean²` ([`exit_age_window`]).
    pub exit_age_moments: Option<[f64; 3]>,
    /// Smallest compartment count of any species at this time.
    pub min_count: f64,
}

/// Mean (s) and variance (s²) of the ages of the particles discharged between two records
/// with [`Record::exit_age_moments`]; `None` without them or when nothing was discharged.
pub fn exit_age_window(from: &Record, to: &Record) -> Option<(f64, f64)> {
    let (a, b) = (from.exit_age_moments?, to.exit_age_moments?);
    let n = b[0] - a[0];
    if n.is_nan() || n <= 0.0 {
        return None;
    }
    let mean = (b[1] - a[1]) / n;
    let var = ((b[2] - a[2]) / n - mean * mean).max(0.0);
    Some((mean, var))
}

/// Eq. 8 RSD over `(n1, n2)` pairs holding more than `min_particles`; `None` when fewer than
/// two qualify or the mean fraction is zero.
pub fn rsd_eq8(cells: impl Iterator<Item = (f64, f64)>, min_particles: f64) -> Option<f64> {
    field::rsd(cells.filter_map(|(a, b)| {
        let t = a + b;
        (t > min_particles && t > 0.0).then(|| a / t)
    }))
}

/// Expected Eq. 8 RSD of a sample of the cells `(n1, n2)` with more than `min_particles`
/// particles, when each cell's fraction is read off `N = n1 + n2` particles drawn from the
/// mean-field fraction `C`: binomial counting adds `C(1 − C)/N` to the expected variance
/// of every cell's fraction, so
///
/// ```text
/// RSD_s = sqrt( σ_C² + (1/m) Σ_i C_i (1 − C_i) / N_i ) / C̄
/// ```
///
/// with `σ_C²` the Eq. 8 variance of the mean-field fractions over the `m ≥ 2` cells and `C̄`
/// their mean (the expectation of the sample variance is `σ_C²` plus the mean counting
/// variance, for independent cells; `C̄` is unbiased), times [`c4`]`(m)`: the RSD of one
/// sample is a sample standard deviation over `m` cells, whose mean is `c4(m)` times the
/// root of its expected square (normal fractions), and a DEM comparison averages the RSDs
/// of its samples. With two or three cells, as at the outlet of the full blender at
/// 220–250 rpm, that is 0.80 and 0.89. `None` with fewer than two cells.
pub fn rsd_eq8_sampled(cells: impl Iterator<Item = (f64, f64)>, min_particles: f64) -> Option<f64> {
    rsd_eq8_sampled_averaged(cells.map(|(a, b)| (a, b, 1.0)), min_particles)
}

/// [`rsd_eq8_sampled`] of samples that average several snapshots: each cell `(n1, n2, φ)`
/// has its counting variance times its [`frame_average_factor`] `φ`.
pub fn rsd_eq8_sampled_averaged(
    cells: impl Iterator<Item = (f64, f64, f64)>,
    min_particles: f64,
) -> Option<f64> {
    let v: Vec<(f64, f64)> = cells
        .filter_map(|(a, b, phi)| {
            let t = a + b;
            (t > min_particles && t > 0.0).then(|| (a / t, t / phi.clamp(f64::MIN_POSITIVE, 1.0)))
        })
        .collect();
    if v.len() < 2 {
        return None;
    }
    let m = v.len() as f64;
    let mean = v.iter().map(|p| p.0).sum::<f64>() / m;
    let var = v.iter().map(|p| (p.0 - mean).powi(2)).sum::<f64>() / (m - 1.0);
    let counting = v.iter().map(|&(c, t)| c * (1.0 - c) / t).sum::<f64>() / m;
    (mean > 0.0).then(|| c4(v.len()) * (var + counting).sqrt() / mean)
}

/// `c4(k) = E[s]/σ` of the sample standard deviation `s` (denominator `k − 1`) of `k`
/// independent normal values: `√(2/(k − 1)) Γ(k/2) / Γ((k − 1)/2)`; 0.798 at 2, 0.886 at
/// 3, 0.940 at 5, 0.973 at 10. 1 for `k < 2` (no RSD is taken there).
pub fn c4(k: usize) -> f64 {
    if k < 2 {
        return 1.0;
    }
    let k = k as f64;
    (2.0 / (k - 1.0)).sqrt() * (libm::lgamma(0.5 * k) - libm::lgamma(0.5 * (k - 1.0))).exp()
}

/// Expected Eq. 8 RSD of a sampled outlet slice in which, as in the DEM, a cell enters
/// only in the samples where its own sampled count exceeds `min_particles`. Each cell is
/// `(n1, n2, φ)`: mean-field counts and the [`frame_average_factor`] of its samples.
///
/// A cell's sampled count is taken as normal with mean `N = n1 + n2` and variance `φ N`
/// (the Poisson occupancy of the PBM's compartments, averaged over the sample's frames).
/// With `t = min_particles + ½` (a count above `min_particles` is one of at least
/// `⌊min_particles⌋ + 1`), `α = (t − N)/√(φN)`:
///
/// ```text
/// π    = P(count > min_particles) = ½ erfc(α/√2)              inclusion probability
/// N⁺   = N + √(φN) λ(α),   λ(α) = ϕ(α)/(1 − Φ(α))             mean count when included
/// C̄    = Σ π C / Σ π
/// RSD  = E[c4(K) | K ≥ 2] · sqrt( [ Σ π (C − C̄)² + Σ π φ C(1 − C)/N⁺ ] / Σ π ) / C̄
/// ```
///
/// the inclusion-weighted form of [`rsd_eq8_sampled`] with each cell's counting variance
/// times its `φ` (equal to it when every `π = 1` and `φ = 1`), `K` the number of cells that
/// enter a sample (Poisson-binomial in the `π`, by the exact recursion) and [`c4`] the bias
/// of a sample standard deviation: the mean over samples of their RSD, as the DEM
/// comparison averages it. `None` when the probability that at least two cells enter a
/// sample, `P(K ≥ 2)`, is under 1 % (the DEM then has no RSD either), or when the mean
/// fraction is zero. Accurate to a few percent where counts are above ~10 (the normal tail
/// of a Poisson count).
pub fn rsd_eq8_sampled_thresholded(
    cells: impl Iterator<Item = (f64, f64, f64)>,
    min_particles: f64,
) -> Option<f64> {
    let t = min_particles + 0.5;
    let mut w = 0.0;
    let mut wc = 0.0;
    // Poisson-binomial: P(K = k) after each cell.
    let mut pk: Vec<f64> = vec![1.0];
    let v: Vec<(f64, f64, f64, f64)> = cells
        .filter_map(|(a, b, phi)| {
            let n = a + b;
            if !(n > 0.0 && n.is_finite()) {
                return None;
            }
            let c = a / n;
            let sd = (phi.max(0.0) * n).sqrt();
            let (pi, n_plus) = if sd > 0.0 {
                let alpha = (t - n) / sd;
                let pi = 0.5 * libm::erfc(alpha / std::f64::consts::SQRT_2);
                let pdf = (-0.5 * alpha * alpha).exp() / (2.0 * std::f64::consts::PI).sqrt();
                let mills = if pi > 1e-300 {
                    pdf / pi
                } else {
                    alpha.max(0.0)
                };
                (pi, (n + sd * mills).max(t))
            } else {
                (if n > min_particles { 1.0 } else { 0.0 }, n)
            };
            pk.push(0.0);
            for k in (1..pk.len()).rev() {
                pk[k] = pk[k] * (1.0 - pi) + pk[k - 1] * pi;
            }
            pk[0] *= 1.0 - pi;
            w += pi;
            wc += pi * c;
            Some((c, pi, phi, n_plus))
        })
        .collect();
    let two_or_more: f64 = pk.iter().skip(2).sum();
    if two_or_more < 0.01 || w <= 0.0 {
        return None;
    }
    let bias = pk
        .iter()
        .enumerate()
        .skip(2)
        .map(|(k, p)| p * c4(k))
        .sum::<f64>()
        / two_or_more;
    let mean = wc / w;
    let spread = v
        .iter()
        .map(|&(c, pi, _, _)| pi * (c - mean).powi(2))
        .sum::<f64>()
        / w;
    let counting = v
        .iter()
        .map(|&(c, pi, phi, np)| pi * phi * c * (1.0 - c) / np)
        .sum::<f64>()
        / w;
    (mean > 0.0).then(|| bias * (spread + counting).sqrt() / mean)
}

/// The counting variance of a fraction averaged over `F` snapshots `Δ` apart, relative to
/// one snapshot's `C(1 − C)/N`, in a compartment whose particles each leave at the rate
/// `k` (1/s; the generator's `−A_ii`):
///
/// ```text
/// φ = (1/F²) Σ_{i,j} r^{|i−j|} = (1/F²) [ F + 2 Σ_{m=1}^{F−1} (F − m) r^m ],   r = e^{−kΔ}
/// ```
///
/// In the PBM a particle stays in its compartment for an exponential time of rate `k`,
/// independently of the others, so the material-`m` count is a Poisson occupancy whose
/// autocovariance is `N̄_m e^{−k s}`; linearising `C = N̄_1/(N̄_1 + N̄_2)` in the frame
/// averages gives `Var C̄ = φ C(1 − C)/N`. `φ = 1` for one snapshot or `k = 0`, and falls
/// to `1/F` as `kΔ → ∞` (independent snapshots). Non-finite or negative `k` counts as 0.
pub fn frame_average_factor(frames: u32, interval_s: f64, exit_rate_per_s: f64) -> f64 {
    let f = frames.max(1);
    let k = if exit_rate_per_s.is_finite() {
        exit_rate_per_s.max(0.0)
    } else {
        0.0
    };
    let r = (-k * interval_s.max(0.0)).exp();
    let ff = f64::from(f);
    let mut sum = ff;
    let mut rm = 1.0;
    for m in 1..f {
        rm *= r;
        sum += 2.0 * f64::from(f - m) * rm;
    }
    sum / (ff * ff)
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn record(
    t_s: f64,
    rpm: f64,
    feed_fraction: f64,
    state: &[f64],
    gen: &Generator,
    comp: &Compartments,
    ns: usize,
    ages: Option<usize>,
    rq: &ReportRequest,
) -> Record {
    let n = comp.len();
    let nr = gen.n_rows();
    let kout = gen.outlet_rate();
    let flow = |s: usize| -> f64 {
        comp.outlet()
            .iter()
            .map(|&i| kout[i as usize] * state[s * nr + i as usize])
            .sum()
    };
    let q = [flow(0), flow(1)];
    let outlet_fraction = (q[0] + q[1] > 0.0).then(|| q[0] / (q[0] + q[1]));
    let outlet_rsd = rq.outlet_rsd.then(|| {
        rsd_eq8(
            comp.outlet()
                .iter()
                .map(|&i| (state[i as usize], state[nr + i as usize])),
            rq.rsd_min_particles,
        )
    });
    let outlet_rsd_sampled = rq.outlet_rsd.then(|| {
        let diag = gen.diag();
        rsd_eq8_sampled_thresholded(
            comp.outlet().iter().map(|&i| {
                let i = i as usize;
                let phi = rq.sample_frames.map_or(1.0, |sf| {
                    frame_average_factor(sf.frames, sf.interval_s, -diag[i])
                });
                (state[i], state[nr + i], phi)
            }),
            rq.rsd_min_particles,
        )
    });
    let min_count = (0..ns)
        .flat_map(|s| {
            state[s * nr..s * nr + n]
                .iter()
                .copied()
                .chain(gen.reservoirs().map(move |(_, r)| state[s * nr + r]))
        })
        .fold(f64::INFINITY, f64::min);
    Record {
        t_s,
        rpm,
        feed_fraction,
        holdup: [gen.held(&state[..nr]), gen.held(&state[nr..2 * nr])],
        outlet_flow_per_s: q,
        outlet_fraction,
        discharged: [state[n], state[nr + n]],
        outlet_rsd: outlet_rsd.flatten(),
        outlet_rsd_sampled: outlet_rsd_sampled.flatten(),
        outlet_window_rsd: None,
        tracer: (ns > 2).then(|| {
            let tr = &state[2 * nr..3 * nr];
            [gen.held(tr), flow(2), tr[n]]
        }),
        exit_age_moments: ages.map(|a| {
            [
                state[n] + state[nr + n],
                state[a * nr + n],
                state[(a + 1) * nr + n],
            ]
        }),
        min_count,
    }
}

/// Fill [`Record::outlet_window_rsd`] over the trailing window `(t − window_s, t]`.
pub fn fill_window_rsd(records: &mut [Record], window_s: f64) {
    let mut lo = 0;
    for j in 0..records.len() {
        let t = records[j].t_s;
        while records[lo].t_s <= t - window_s {
            lo += 1;
        }
        records[j].outlet_window_rsd =
            field::rsd(records[lo..=j].iter().filter_map(|r| r.outlet_fraction));
    }
}

/// Variance reduction ratio from direct simulation: the variance of the feed fraction over
/// the records after `burn_in_s` divided by that of the outlet fraction over the same
/// records. `None` with fewer than two usable records or a constant outlet.
pub fn variance_reduction_direct(records: &[Record], burn_in_s: f64) -> Option<f64> {
    let rs: Vec<&Record> = records
        .iter()
        .filter(|r| r.t_s > burn_in_s && r.outlet_fraction.is_some())
        .collect();
    let var = |xs: &mut dyn Iterator<Item = f64>| -> Option<f64> {
        let v: Vec<f64> = xs.collect();
        if v.len() < 2 {
            return None;
        }
        let m = v.iter().sum::<f64>() / v.len() as f64;
        Some(v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64)
    };
    let vin = var(&mut rs.iter().map(|r| r.feed_fraction))?;
    let vout = var(&mut rs.iter().filter_map(|r| r.outlet_fraction))?;
    (vout > 0.0).then(|| vin / vout)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Uniform draws on the open interval (0, 1) from a seeded xorshift64.
    fn xorshift_open(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
    }

    #[test]
    fn eq8_rsd_by_hand() {
        // Fractions 0.5 and 0.75 (the third cell is under the threshold): mean 0.625,
        // sample sd = 0.125·√2, RSD = 0.2√2.
        let cells = [(1.0, 1.0), (3.0, 1.0), (0.1, 0.0)];
        let r = rsd_eq8(cells.iter().copied(), 1.0).unwrap();
        assert!((r - 0.2 * 2f64.sqrt()).abs() < 1e-15, "{r}");
        assert!(rsd_eq8(cells.iter().copied(), 3.0).is_none());
    }

    #[test]
    fn c4_has_its_closed_forms() {
        // c4(2) = √(2/π), c4(3) = √π / 2, c4(4) = 2√(2/(3π)).
        let pi = std::f64::consts::PI;
        assert!((c4(2) - (2.0 / pi).sqrt()).abs() < 1e-12);
        assert!((c4(3) - pi.sqrt() / 2.0).abs() < 1e-12);
        assert!((c4(4) - 2.0 * (2.0 / (3.0 * pi)).sqrt()).abs() < 1e-12);
        assert!((c4(1000) - 1.0).abs() < 1e-3 && c4(1).to_bits() == 1f64.to_bits());
    }

    #[test]
    fn sampled_rsd_matches_binomial_draws() {
        // Mean-field cells (fraction, count); draw each cell's material-1 count
        // binomially and average the squared Eq. 8 RSD over many draws.
        let cells = [
            (0.5, 40.0),
            (0.45, 60.0),
            (0.55, 35.0),
            (0.5, 100.0),
            (0.52, 50.0),
        ];
        let expected =
            rsd_eq8_sampled(cells.iter().map(|&(c, t)| (c * t, (1.0 - c) * t)), 30.0).unwrap();
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let draws = 20_000;
        let mut sum_rsd = 0.0;
        for _ in 0..draws {
            let f: Vec<f64> = cells
                .iter()
                .map(|&(c, t)| {
                    let n = t as usize;
                    (0..n).filter(|_| uniform() < c).count() as f64 / t
                })
                .collect();
            let m = f.iter().sum::<f64>() / f.len() as f64;
            let var = f.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (f.len() - 1) as f64;
            sum_rsd += var.sqrt() / m;
        }
        let mc = sum_rsd / draws as f64;
        // 20,000 draws: the mean RSD is known to well under 1 %; the normal form of c4 and
        // the fluctuating mean leave about 1 %.
        assert!(
            (mc - expected).abs() < 0.02 * expected,
            "{mc} against {expected}"
        );
        // Counting noise dominates the mean-field spread here.
        let mean_field = rsd_eq8(cells.iter().map(|&(c, t)| (c * t, (1.0 - c) * t)), 30.0).unwrap();
        assert!(expected > 2.0 * mean_field);
    }

    #[test]
    fn the_thresholded_rsd_matches_poisson_samples_and_the_fixed_count_form() {
        // Far above the threshold every cell enters: the fixed-count form.
        let far = [(50.0, 50.0, 1.0), (45.0, 55.0, 1.0), (60.0, 60.0, 1.0)];
        let a = rsd_eq8_sampled_thresholded(far.iter().copied(), 30.0).unwrap();
        let b = rsd_eq8_sampled(far.iter().map(|&(a, b, _)| (a, b)), 30.0).unwrap();
        assert!((a / b - 1.0).abs() < 0.05, "{a} against {b}");
        // Cells around the threshold: draw each cell's count (Poisson) and composition
        // (binomial), keep the cells over 30, and average the Eq. 8 RSD over the samples
        // with at least two.
        let cells = [
            (14.0, 14.0),
            (13.0, 16.0),
            (15.0, 15.0),
            (12.0, 12.0),
            (11.0, 15.0),
            (16.0, 14.0),
        ];
        let expected =
            rsd_eq8_sampled_thresholded(cells.iter().map(|&(a, b)| (a, b, 1.0)), 30.0).unwrap();
        // Without the threshold's selection these cells would give nothing.
        assert!(rsd_eq8_sampled(cells.iter().copied(), 30.0).is_none());
        let mut uniform = xorshift_open(0x853c_49e6_748f_ea9b);
        let (mut sum2, mut used) = (0.0, 0usize);
        for _ in 0..40_000 {
            let mut f = Vec::new();
            for &(a, b) in &cells {
                let n_mean = a + b;
                // Poisson by inversion.
                let (mut k, mut p, mut cdf, u) = (0u32, (-n_mean).exp(), 0.0, uniform());
                cdf += p;
                while cdf < u {
                    k += 1;
                    p *= n_mean / f64::from(k);
                    cdf += p;
                }
                if f64::from(k) > 30.0 {
                    let c = a / n_mean;
                    let n1 = (0..k).filter(|_| uniform() < c).count() as f64;
                    f.push(n1 / f64::from(k));
                }
            }
            if f.len() >= 2 {
                let m = f.iter().sum::<f64>() / f.len() as f64;
                let var = f.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (f.len() - 1) as f64;
                sum2 += var.sqrt() / m;
                used += 1;
            }
        }
        let mc = sum2 / used as f64;
        assert!(used > 1_000, "{used} samples with two cells");
        assert!(
            (mc / expected - 1.0).abs() < 0.06,
            "simulated {mc} against {expected}"
        );
    }

    #[test]
    fn the_frame_average_factor_has_its_closed_forms() {
        let r = (-20.0f64 * 0.02).exp();
        assert_eq!(
            frame_average_factor(1, 0.02, 20.0).to_bits(),
            1.0f64.to_bits()
        );
        assert!((frame_average_factor(2, 0.02, 20.0) - (1.0 + r) / 2.0).abs() < 1e-15);
        let f3 = (3.0 + 2.0 * (2.0 * r + r * r)) / 9.0;
        assert!((frame_average_factor(3, 0.02, 20.0) - f3).abs() < 1e-15);
        assert!((frame_average_factor(5, 0.02, 0.0) - 1.0).abs() < 1e-15);
        assert!((frame_average_factor(5, 0.02, 1e9) - 0.2).abs() < 1e-15);
        assert_eq!(
            frame_average_factor(5, 0.02, f64::NAN).to_bits(),
            frame_average_factor(5, 0.02, 0.0).to_bits()
        );
        let phis: Vec<f64> = [0.0, 1.0, 10.0, 100.0]
            .iter()
            .map(|&k| frame_average_factor(5, 0.02, k))
            .collect();
        assert!(phis.windows(2).all(|w| w[1] < w[0]));
    }

    #[test]
    fn the_frame_average_factor_matches_a_simulated_compartment() {
        // An M/M/∞ compartment, as the PBM's: particles arrive at rate k N̄, are material 1
        // with probability C and stay an exponential time of rate k. Sample F frames Δ
        // apart, take C̄ = Σ n_1 / Σ n over the frames, and compare its variance over many
        // windows with φ C (1 − C)/N̄.
        let (n_mean, c, k, dt, frames) = (40.0f64, 0.5f64, 20.0f64, 0.02f64, 5u32);
        let mut uniform = xorshift_open(0x9e37_79b9_7f4a_7c15);
        let span = f64::from(frames - 1) * dt;
        let windows = 20_000;
        let (mut sum, mut sum2) = (0.0, 0.0);
        for _ in 0..windows {
            // (material 1?, arrival, departure) of every particle seen in the window.
            let mut parts: Vec<(bool, f64, f64)> = Vec::new();
            // Present at t = 0: Poisson(N̄), residual stays exponential (memoryless).
            let (mut p, limit) = (1.0, (-n_mean).exp());
            loop {
                p *= uniform();
                if p < limit {
                    break;
                }
                parts.push((uniform() < c, 0.0, -uniform().ln() / k));
            }
            let mut t = -uniform().ln() / (k * n_mean);
            while t <= span {
                parts.push((uniform() < c, t, t - uniform().ln() / k));
                t += -uniform().ln() / (k * n_mean);
            }
            let (mut n1, mut n) = (0.0, 0.0);
            for f in 0..frames {
                let tf = f64::from(f) * dt;
                for &(m1, a, d) in &parts {
                    if a <= tf && tf < d {
                        n += 1.0;
                        if m1 {
                            n1 += 1.0;
                        }
                    }
                }
            }
            let cbar = n1 / n;
            sum += cbar;
            sum2 += cbar * cbar;
        }
        let mean = sum / f64::from(windows);
        let var = sum2 / f64::from(windows) - mean * mean;
        let phi = frame_average_factor(frames, dt, k);
        let expected = phi * c * (1.0 - c) / n_mean;
        // 20,000 windows: the variance is known to ~1 %; the linearisation in 1/N̄ adds
        // ~1/N̄ = 2.5 %.
        assert!(
            (var / expected - 1.0).abs() < 0.06,
            "simulated {var}, expected {expected} (φ = {phi})"
        );
        // Far from both one snapshot (φ = 1) and independent frames (φ = 1/F).
        assert!(phi < 0.75 && phi > 0.4, "{phi}");
    }

    #[test]
    fn window_rsd_uses_the_trailing_window() {
        let mut rs: Vec<Record> = (0..6)
            .map(|k| Record {
                t_s: k as f64,
                outlet_fraction: Some(if k < 3 {
                    0.5
                } else {
                    0.4 + 0.1 * (k % 2) as f64
                }),
                ..Record::default()
            })
            .collect();
        fill_window_rsd(&mut rs, 2.0);
        assert!(rs[0].outlet_window_rsd.is_none());
        assert!(rs[2].outlet_window_rsd.is_some_and(|r| r.abs() < 1e-15));
        // (4, 5]: t = 4, 5 → 0.4, 0.5: mean 0.45, sd 0.1/√2.
        let r = rs[5].outlet_window_rsd.unwrap();
        assert!((r - 0.1 / 2f64.sqrt() / 0.45).abs() < 1e-12, "{r}");
    }
}
