//! The PBM beside a stored DEM campaign: the DEM series reduced to what the PBM reports,
//! RMSEs at the DEM's sample times, and the means over the last 10 s of every constant-rpm
//! window with the DEM's own settledness.
//!
//! The comparison reads a dataset's header (campaigns, samples, segments) and, per sample,
//! only the hold-up and the outlet slice's counts: a [`DemDigest`]. The ROM cache keeps
//! the digest beside the model, so a cached run compares without decoding the cells.

use dem::Dataset;
use pbm::Run;

use crate::report::{DemComparison, DemWindow, Rmse};

/// One DEM sample of a campaign, reduced to what the PBM reports.
#[derive(Debug, Clone, PartialEq)]
pub struct DemPoint {
    /// Time (s).
    pub t_s: f64,
    /// Particles in the mesh.
    pub holdup: f64,
    /// Outflow (particles/s), smoothed over 21 samples.
    pub flow_per_s: Option<f64>,
    /// Material-1 fraction of the outflow over the smoothing window.
    pub outlet_fraction: Option<f64>,
    /// Eq. 8 RSD over the outlet slice.
    pub slice_rsd: Option<f64>,
}

/// Drift of the series `h` (one value per sample) over its last `w` samples: the mean of
/// the last `w/3` samples against the mean of the first `w/3` of the window, relative to
/// the latter: `(mean_end − mean_start) / mean_start`. At a settled level it is zero up to
/// the sampling noise; a level still filling or draining shows its trend. `None` for a
/// series shorter than `w`, `w < 3` or a window starting at zero.
pub fn drift(h: &[f64], w: usize) -> Option<f64> {
    let third = w / 3;
    if third == 0 || h.len() < w {
        return None;
    }
    let win = h.get(h.len() - w..)?;
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let (a, b) = (mean(win.get(..third)?), mean(win.get(w - third..)?));
    (a > 0.0).then(|| (b - a) / a)
}

/// How long the series `h` has stayed settled at its end, in samples: the largest `m` such
/// that the [`drift`] of every trailing `w`-sample window ending at one of the last `m + 1`
/// samples is within `±tol` (`h[..h.len() − j]` for `j = 0 … m`). `None` when the last window
/// itself is not within `±tol` (or the series is shorter than `w`). A level is "settled and
/// held for `m · Δt` after" in the sense of a segment whose last `w` samples settled first
/// `m` samples before its end.
pub fn settled_span(h: &[f64], w: usize, tol: f64) -> Option<usize> {
    let ok = |n: usize| drift(&h[..n], w).is_some_and(|d| d.abs() <= tol);
    if !ok(h.len()) {
        return None;
    }
    Some((w..h.len()).rev().take_while(|&n| ok(n)).count())
}

/// `∫ y dx` by the trapezoid rule.
pub fn trapezoid(x: &[f64], y: &[f64]) -> f64 {
    x.windows(2)
        .zip(y.windows(2))
        .map(|(a, b)| 0.5 * (b[0] + b[1]) * (a[1] - a[0]))
        .sum()
}

/// RMSE of `pbm(t)` against `dem(t)` over `(pbm, dem)` pairs, with both means; `None`
/// without pairs.
pub fn rmse(pairs: &[(f64, f64)]) -> Option<Rmse> {
    if pairs.is_empty() {
        return None;
    }
    let n = pairs.len() as f64;
    Some(Rmse {
        rmse: (pairs.iter().map(|(p, d)| (p - d).powi(2)).sum::<f64>() / n).sqrt(),
        dem_mean: pairs.iter().map(|p| p.1).sum::<f64>() / n,
        pbm_mean: pairs.iter().map(|p| p.0).sum::<f64>() / n,
        n: pairs.len(),
    })
}

/// What the comparison needs of a dataset's cells, per sample: the hold-up
/// ([`Dataset::holdup`]) and the two materials' counts of every outlet-slice cell (the last
/// x slice).
#[derive(Debug, Clone, PartialEq)]
pub struct DemDigest {
    /// Particles in the mesh, per sample.
    pub holdup: Vec<f64>,
    /// Cells per slice.
    pub per_slice: usize,
    /// Outlet-slice counts, `per_slice` a sample.
    pub slice: Vec<[u32; 2]>,
    /// Dump frames averaged into each sample (1 for version-1 data).
    pub frames: Vec<u32>,
    /// Per segment of the dataset ([`Dataset::segments`], in order), the exit ages over
    /// its exit-age window ([`exit_window`]): `[exits, mean (s), sample variance (s²),
    /// standard error of σ²/τ²]` ([`dem::exit_ages::AgeStats`]), zeros without exits.
    pub exit_ages: Vec<[f64; 4]>,
}

/// Length of the window of exit ages compared at the end of each constant-rpm window (s):
/// the settling test's 15 s, as `derom dem levels`.
pub const EXIT_WINDOW_S: f64 = 15.0;

/// The constant-rpm segments of a dataset as `(campaign, start, end)` (s): the start is
/// the rpm change (one sample interval before the segment's first sample), the end its
/// last sample.
pub fn segment_spans(ds: &Dataset) -> Vec<(usize, f64, f64)> {
    let dt = ds.sample_interval_s;
    ds.segments()
        .iter()
        .map(|g| {
            (
                g.campaign as usize,
                ds.samples[g.start].t_s - dt,
                ds.samples[g.end - 1].t_s,
            )
        })
        .collect()
}

/// The exit-age window of a segment `[t0, t1]`: its last [`EXIT_WINDOW_S`], or all of it
/// when shorter.
pub fn exit_window(t0: f64, t1: f64) -> (f64, f64) {
    ((t1 - EXIT_WINDOW_S).max(t0), t1)
}

/// Magic of a digest file.
const DIGEST_MAGIC: &[u8; 8] = b"DEROMDG\n";
/// Version of the digest file.
const DIGEST_VERSION: u32 = 3;

impl DemDigest {
    /// The digest of a dataset read in full.
    pub fn of(ds: &Dataset) -> DemDigest {
        let per = ds.mesh.ny * ds.mesh.nz;
        let last = ds.mesh.nx.saturating_sub(1);
        let mut slice = Vec::with_capacity(ds.n_samples() * per);
        for s in 0..ds.n_samples() {
            let c = ds.sample_cells(s);
            slice.extend(c[last * per..(last + 1) * per].iter().map(|x| x.count));
        }
        DemDigest {
            holdup: (0..ds.n_samples()).map(|s| ds.holdup(s)).collect(),
            per_slice: per,
            slice,
            frames: match &ds.averaging {
                Some(a) => a.frames_per_sample.clone(),
                None => vec![1; ds.n_samples()],
            },
            exit_ages: segment_spans(ds)
                .into_iter()
                .map(|(c, t0, t1)| {
                    let (a, b) = exit_window(t0, t1);
                    let mut ages = ds.exit_ages(c as u32, a, b);
                    dem::exit_ages::AgeStats::of(&mut ages).map_or([0.0; 4], |s| {
                        [s.n as f64, s.mean_s, s.variance_s2, s.sigma2_theta_se]
                    })
                })
                .collect(),
        }
    }

    /// How the samples of campaign `c` of `ds` were taken: the most common number of
    /// frames a sample averages and their spacing, the sample interval over it (s).
    pub fn sample_frames(&self, ds: &Dataset, c: usize) -> pbm::report::SampleFrames {
        let mut count = std::collections::BTreeMap::new();
        for (s, m) in ds.samples.iter().enumerate() {
            if m.campaign as usize == c {
                *count
                    .entry(self.frames.get(s).copied().unwrap_or(1))
                    .or_insert(0usize) += 1;
            }
        }
        let frames = count
            .iter()
            .max_by_key(|(f, n)| (**n, **f))
            .map_or(1, |(f, _)| (*f).max(1));
        pbm::report::SampleFrames {
            frames,
            interval_s: ds.sample_interval_s / f64::from(frames),
        }
    }

    /// Write atomically: magic, u32 version, u64 samples, u64 cells per slice, the hold-ups
    /// (f64), the slice counts (u32 pairs), the frames per sample (u32), u64 segments and
    /// their exit ages (four f64 each), little-endian.
    pub fn write(&self, path: &std::path::Path) -> dem::Result<()> {
        dem::io::write_atomic(path, |w| {
            w.write_all(DIGEST_MAGIC)?;
            w.write_all(&DIGEST_VERSION.to_le_bytes())?;
            w.write_all(&(self.holdup.len() as u64).to_le_bytes())?;
            w.write_all(&(self.per_slice as u64).to_le_bytes())?;
            let mut buf = Vec::with_capacity(8 * self.holdup.len() + 8 * self.slice.len());
            for h in &self.holdup {
                buf.extend_from_slice(&h.to_le_bytes());
            }
            for [a, b] in &self.slice {
                buf.extend_from_slice(&a.to_le_bytes());
                buf.extend_from_slice(&b.to_le_bytes());
            }
            for f in &self.frames {
                buf.extend_from_slice(&f.to_le_bytes());
            }
            buf.extend_from_slice(&(self.exit_ages.len() as u64).to_le_bytes());
            for v in self.exit_ages.iter().flatten() {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            w.write_all(&buf)
        })
    }

    /// Read a digest written by [`DemDigest::write`] for `n_samples` samples of `per_slice`
    /// cells; `None` when the file is missing, of another version or shape, or short.
    pub fn read(path: &std::path::Path, n_samples: usize, per_slice: usize) -> Option<DemDigest> {
        let b = std::fs::read(path).ok()?;
        let u64_at = |k: usize| Some(u64::from_le_bytes(b.get(k..k + 8)?.try_into().ok()?));
        if b.get(..8)? != DIGEST_MAGIC || b.get(8..12)? != DIGEST_VERSION.to_le_bytes() {
            return None;
        }
        if u64_at(12)? != n_samples as u64 || u64_at(20)? != per_slice as u64 {
            return None;
        }
        let body = b.get(28..)?;
        let fixed = 8 * n_samples + 8 * n_samples * per_slice + 4 * n_samples;
        let n_seg = usize::try_from(u64::from_le_bytes(
            body.get(fixed..fixed + 8)?.try_into().ok()?,
        ))
        .ok()?;
        if body.len() != fixed.checked_add(8)?.checked_add(n_seg.checked_mul(32)?)? {
            return None;
        }
        let (h, rest) = body.split_at(8 * n_samples);
        let (c, rest) = rest.split_at(8 * n_samples * per_slice);
        let (f, rest) = rest.split_at(4 * n_samples);
        let exit_ages = rest[8..]
            .chunks_exact(32)
            .map(|x| {
                let v = |k: usize| Some(f64::from_le_bytes(x.get(k..k + 8)?.try_into().ok()?));
                Some([v(0)?, v(8)?, v(16)?, v(24)?])
            })
            .collect::<Option<Vec<_>>>()?;
        let holdup = h
            .chunks_exact(8)
            .map(|x| x.try_into().map(f64::from_le_bytes))
            .collect::<Result<Vec<f64>, _>>()
            .ok()?;
        let slice = c
            .chunks_exact(8)
            .map(|x| {
                let a = u32::from_le_bytes(x.get(..4)?.try_into().ok()?);
                let b = u32::from_le_bytes(x.get(4..)?.try_into().ok()?);
                Some([a, b])
            })
            .collect::<Option<Vec<_>>>()?;
        let frames = f
            .chunks_exact(4)
            .map(|x| x.try_into().map(u32::from_le_bytes))
            .collect::<Result<Vec<u32>, _>>()
            .ok()?;
        Some(DemDigest {
            holdup,
            per_slice,
            slice,
            frames,
            exit_ages,
        })
    }
}

/// The DEM series of campaign `c`: hold-up in the mesh, outflow as a 21-sample centred mean
/// of the counts (a few particles per 0.1 s sample), its composition, and the outlet-slice
/// Eq. 8 RSD over cells with more than `rsd_min` particles. `ds` needs only its header;
/// `dg` is its digest.
pub fn dem_series(ds: &Dataset, dg: &DemDigest, c: usize, rsd_min: f64) -> Vec<DemPoint> {
    let idx: Vec<usize> = (0..ds.n_samples())
        .filter(|&s| ds.samples[s].campaign as usize == c)
        .collect();
    let per = dg.per_slice;
    let half = 10usize;
    let dt = ds.sample_interval_s;
    idx.iter()
        .enumerate()
        .map(|(j, &s)| {
            let holdup = dg.holdup.get(s).copied().unwrap_or(f64::NAN);
            let lo = j.saturating_sub(half);
            let hi = (j + half + 1).min(idx.len());
            let mut cnt = [0u64; 2];
            let mut any = false;
            for &k in &idx[lo..hi] {
                if let Some(o) = ds.samples[k].outlet {
                    any = true;
                    cnt[0] += u64::from(o.count[0]);
                    cnt[1] += u64::from(o.count[1]);
                }
            }
            let n = (hi - lo) as f64;
            let tot = (cnt[0] + cnt[1]) as f64;
            let slice = dg.slice.get(s * per..(s + 1) * per).unwrap_or(&[]);
            DemPoint {
                t_s: ds.samples[s].t_s,
                holdup,
                flow_per_s: any.then(|| tot / (n * dt)),
                outlet_fraction: (tot > 0.0).then(|| cnt[0] as f64 / tot),
                slice_rsd: pbm::report::rsd_eq8(
                    slice.iter().map(|c| (f64::from(c[0]), f64::from(c[1]))),
                    rsd_min,
                ),
            }
        })
        .collect()
}

/// RSD of the outlet stream's material-1 fraction over samples, each `[n1, n2]` the
/// particles that left in one sample: `s(f)/mean(f)` over the samples with exits,
/// `f = n1/(n1 + n2)` (sample standard deviation); `None` with fewer than two such samples.
pub fn stream_rsd(exits: &[[u32; 2]]) -> Option<f64> {
    field::rsd(exits.iter().filter_map(|[a, b]| {
        let n = f64::from(*a) + f64::from(*b);
        (n > 0.0).then(|| f64::from(*a) / n)
    }))
}

/// The stream RSD ([`stream_rsd`]) that samples of a mean-field outlet stream would show,
/// each sample `(C, n̄)`: the mean-field fraction and the expected exits in it. A sample's
/// exits are Poisson about `n̄`, its fraction binomial about `C` given them, so
///
/// ```text
/// E s² = s_C² + mean( C (1 − C) E[1/n | n ≥ 1] ),     RSD = c4(m) √(E s²) / C̄
/// ```
///
/// over the `m` samples (`s_C²` the sample variance of the mean-field fractions; samples
/// without exits, probability `e^{−n̄}`, are left out as in the DEM). `E[1/n | n ≥ 1]` is
/// summed over the Poisson terms up to `n̄ + 12 √n̄ + 20` (the rest below 1e-15).
pub fn sampled_stream_rsd(samples: impl Iterator<Item = (f64, f64)>) -> Option<f64> {
    let v: Vec<(f64, f64)> = samples
        .filter(|(c, n)| c.is_finite() && n.is_finite() && *n > 0.0)
        .collect();
    if v.len() < 2 {
        return None;
    }
    let m = v.len() as f64;
    let mean = v.iter().map(|p| p.0).sum::<f64>() / m;
    if mean <= 0.0 {
        return None;
    }
    let spread = v.iter().map(|p| (p.0 - mean).powi(2)).sum::<f64>() / (m - 1.0);
    let inv_n = |nb: f64| -> f64 {
        let kmax = (nb + 12.0 * nb.sqrt() + 20.0) as u64;
        let (mut p, mut sum) = ((-nb).exp(), 0.0);
        for k in 1..=kmax {
            p *= nb / k as f64;
            sum += p / k as f64;
        }
        sum / (1.0 - (-nb).exp())
    };
    let counting = v
        .iter()
        .map(|&(c, nb)| c * (1.0 - c) * inv_n(nb))
        .sum::<f64>()
        / m;
    Some(pbm::report::c4(v.len()) * (spread + counting).sqrt() / mean)
}

/// The PBM against the stored DEM campaign `c` at the DEM's sample times: hold-up, outlet
/// flow, outlet composition and the outlet-slice Eq. 8 RSD (mean-field and with counting
/// noise), and per constant-rpm window the means over its last 10 s with the DEM's drift
/// over its last 15 s (settled: within ±2 %, as `derom dem levels`). `ds` needs only its
/// header; `dg` is its digest.
pub fn compare_with_dem(
    ds: &Dataset,
    dg: &DemDigest,
    c: usize,
    run: &Run,
    rsd_min: f64,
) -> DemComparison {
    let dem = dem_series(ds, dg, c, rsd_min);
    let at = |t: f64| -> Option<&pbm::Record> {
        let k = run.records.partition_point(|r| r.t_s < t - 1e-9);
        run.records.get(k)
    };
    let (mut h, mut q, mut f, mut r, mut rs) = (vec![], vec![], vec![], vec![], vec![]);
    for s in &dem {
        let Some(rec) = at(s.t_s) else { continue };
        h.push((rec.holdup[0] + rec.holdup[1], s.holdup));
        if let Some(fl) = s.flow_per_s {
            q.push((rec.outlet_flow_per_s[0] + rec.outlet_flow_per_s[1], fl));
        }
        if let (Some(a), Some(b)) = (rec.outlet_fraction, s.outlet_fraction) {
            f.push((a, b));
        }
        if let (Some(a), Some(b)) = (rec.outlet_rsd, s.slice_rsd) {
            r.push((a, b));
        }
        if let (Some(a), Some(b)) = (rec.outlet_rsd_sampled, s.slice_rsd) {
            rs.push((a, b));
        }
    }
    let dt = ds.sample_interval_s;
    let segments = ds.segments();
    let mut windows = Vec::new();
    for (k, (g, (_, t0, t1))) in segments
        .iter()
        .zip(segment_spans(ds))
        .enumerate()
        .filter(|(_, (g, _))| g.campaign as usize == c)
    {
        let span: Vec<&DemPoint> = dem
            .iter()
            .filter(|p| p.t_s > t1 - 10.0 - 1e-9 && p.t_s <= t1 + 1e-9)
            .collect();
        let seg_h: Vec<f64> = dem
            .iter()
            .filter(|p| p.t_s > t0 + 1e-9 && p.t_s <= t1 + 1e-9)
            .map(|p| p.holdup)
            .collect();
        let drift = drift(&seg_h, ((15.0 / dt).round() as usize).max(3));
        let pairs: Vec<(f64, f64)> = span
            .iter()
            .filter_map(|p| at(p.t_s).map(|r| (r.holdup[0] + r.holdup[1], p.holdup)))
            .collect();
        if pairs.is_empty() {
            continue;
        }
        // The sampled RSD beside the DEM's over the samples where both exist; the
        // mean-field RSD (which needs two mean-field cells over the threshold) over those
        // of them where it exists too.
        let rsd_pairs: Vec<(Option<f64>, f64, f64)> = span
            .iter()
            .filter_map(|p| {
                let r = at(p.t_s)?;
                Some((r.outlet_rsd, r.outlet_rsd_sampled?, p.slice_rsd?))
            })
            .collect();
        let mean_of = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let mean_field = mean_of(rsd_pairs.iter().filter_map(|p| p.0).collect());
        let sampled = mean_of(rsd_pairs.iter().map(|p| p.1).collect());
        let dem_rsd = mean_of(rsd_pairs.iter().map(|p| p.2).collect());
        // The stream RSD over the window's last 10 s: the DEM's from the exits of each
        // sample, the PBM's expected for such samples (`sampled_stream_rsd`).
        let exits: Vec<[u32; 2]> = ds
            .samples
            .iter()
            .filter(|m| m.campaign as usize == c && m.t_s > t1 - 10.0 - 1e-9 && m.t_s <= t1 + 1e-9)
            .filter_map(|m| m.outlet.map(|o| o.count))
            .collect();
        let dem_stream = stream_rsd(&exits);
        let pbm_stream = sampled_stream_rsd(span.iter().filter_map(|p| {
            let r = at(p.t_s)?;
            let q = r.outlet_flow_per_s[0] + r.outlet_flow_per_s[1];
            Some((r.outlet_fraction?, q * dt))
        }));
        let fractions: Vec<(f64, f64)> = span
            .iter()
            .filter_map(|p| Some((at(p.t_s)?.outlet_fraction?, p.outlet_fraction?)))
            .collect();
        // Exit ages over the window's last 15 s, the PBM's from its age moments.
        let (ea, eb) = exit_window(t0, t1);
        let dem_ages = dg
            .exit_ages
            .get(k)
            .filter(|v| v[0] > 0.0)
            .map(|v| (v[1], v[2] / (v[1] * v[1]), v[3]));
        let pbm_ages = match (at(ea), at(eb)) {
            (Some(a), Some(b)) => pbm::report::exit_age_window(a, b),
            _ => None,
        }
        .map(|(m, v)| (m, v / (m * m)));
        let k = pairs.len() as f64;
        let pbm_h = pairs.iter().map(|p| p.0).sum::<f64>() / k;
        let dem_h = pairs.iter().map(|p| p.1).sum::<f64>() / k;
        windows.push(DemWindow {
            rpm: g.rpm,
            prev_rpm: g.prev_rpm,
            t_start_s: t0,
            t_end_s: t1,
            dem_holdup: dem_h,
            pbm_holdup: pbm_h,
            rel_error: (pbm_h - dem_h) / dem_h.max(f64::MIN_POSITIVE),
            dem_drift_15s: drift,
            dem_settled: drift.is_some_and(|d| d.abs() <= 0.02),
            pbm_outlet_rsd: mean_field,
            pbm_outlet_rsd_sampled: sampled,
            dem_outlet_slice_rsd: dem_rsd,
            pbm_outlet_fraction: mean_of(fractions.iter().map(|p| p.0).collect()),
            dem_outlet_fraction: mean_of(fractions.iter().map(|p| p.1).collect()),
            dem_stream_rsd: dem_stream,
            pbm_stream_rsd_sampled: pbm_stream,
            exit_window_s: (ea, eb),
            dem_exit_tau_s: dem_ages.map(|a| a.0),
            pbm_exit_tau_s: pbm_ages.map(|a| a.0),
            dem_exit_sigma2_theta: dem_ages.map(|a| a.1),
            dem_exit_sigma2_theta_se: dem_ages.map(|a| a.2),
            pbm_exit_sigma2_theta: pbm_ages.map(|a| a.1),
        });
    }
    DemComparison {
        campaign: ds.campaigns[c].name.clone(),
        windows,
        holdup_particles: rmse(&h),
        outlet_flow_per_s: rmse(&q),
        outlet_fraction: rmse(&f),
        outlet_slice_rsd: rmse(&r),
        outlet_slice_rsd_sampled: rmse(&rs),
        note: "DEM hold-up counts the particles inside the binning mesh; DEM outlet flow is \
               a 21-frame centred mean"
            .into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_stays_settled_from_the_first_window_whose_start_third_holds_one_old_value() {
        // 100 samples at 100, then 300 samples at 300; windows of 150 (thirds of 50), ±2 %.
        // A window ending at n holds 150 − n + 100 old values in its first third while
        // n < 250: one old value gives (300 − 296) / 296 = 1.35 %, two give 2.74 %. So the
        // windows ending at n = 249 … 400 are settled: 151 samples before the end.
        let mut h = vec![100.0; 100];
        h.extend([300.0; 300]);
        assert_eq!(settled_span(&h, 150, 0.02), Some(151));
        // A constant tail: every window from the first full one.
        assert_eq!(settled_span(&[7.0; 40], 15, 0.02), Some(25));
        // Not settled at the end: none.
        let ramp: Vec<f64> = (0..60).map(|k| 100.0 + 2.0 * f64::from(k)).collect();
        assert_eq!(settled_span(&ramp, 15, 0.02), None);
        assert_eq!(settled_span(&[1.0; 10], 15, 0.02), None);
    }

    #[test]
    fn drift_of_a_constant_is_zero_and_of_a_ramp_its_slope() {
        assert_eq!(drift(&[5.0; 30], 15), Some(0.0));
        // 1, 2, ..., 30, window 15 (16..=30): first third mean 18, last third mean 28.
        let ramp: Vec<f64> = (1..=30).map(f64::from).collect();
        let d = drift(&ramp, 15).unwrap();
        assert!((d - 10.0 / 18.0).abs() < 1e-12, "{d}");
        assert!(drift(&ramp, 2).is_none() && drift(&ramp[..5], 15).is_none());
    }

    #[test]
    fn a_digest_round_trips_and_a_wrong_one_is_not_read() {
        let ds = dem::synthetic::dataset(&dem::synthetic::SyntheticSpec {
            mesh: (3, 2, 2),
            samples_per_level: 4,
            levels: vec![50.0, 90.0],
            ..Default::default()
        });
        let mut dg = DemDigest::of(&ds);
        assert_eq!((dg.per_slice, dg.slice.len()), (4, 4 * ds.n_samples()));
        // Version-1 data: one frame a sample, spaced by the sample interval.
        assert_eq!(dg.frames, vec![1; ds.n_samples()]);
        let sf = dg.sample_frames(&ds, 0);
        assert_eq!(sf.frames, 1);
        assert!((sf.interval_s - ds.sample_interval_s).abs() < 1e-15);
        // Five frames a sample (the first short): five frames 0.02 s apart.
        dg.frames = vec![5; ds.n_samples()];
        dg.frames[0] = 2;
        let sf = dg.sample_frames(&ds, 0);
        assert_eq!(sf.frames, 5);
        assert!((sf.interval_s - ds.sample_interval_s / 5.0).abs() < 1e-15);
        assert!((dg.holdup[3] - ds.holdup(3)).abs() < 1e-12);
        // The slice is the last x slice: cells 8..12 of each sample.
        assert_eq!(dg.slice[4], ds.sample_cells(1)[8].count);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.dem");
        dg.write(&p).unwrap();
        assert_eq!(DemDigest::read(&p, ds.n_samples(), 4), Some(dg.clone()));
        assert!(DemDigest::read(&p, ds.n_samples() + 1, 4).is_none());
        assert!(DemDigest::read(&p, ds.n_samples(), 5).is_none());
        let mut b = std::fs::read(&p).unwrap();
        b.pop();
        std::fs::write(&p, &b).unwrap();
        assert!(DemDigest::read(&p, ds.n_samples(), 4).is_none());
        assert!(DemDigest::read(&dir.path().join("none"), 1, 1).is_none());
    }

    #[test]
    fn the_sampled_stream_rsd_matches_poisson_binomial_draws() {
        // A steady stream at C = 0.5 with 25 exits a sample: draw the exits (Poisson) and
        // their material (binomial), take the stream RSD of 200 samples, average it.
        let expected = sampled_stream_rsd((0..200).map(|_| (0.5, 25.0))).unwrap();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut sum, reps) = (0.0, 400);
        for _ in 0..reps {
            let exits: Vec<[u32; 2]> = (0..200)
                .map(|_| {
                    let (mut k, mut p, u) = (0u32, (-25.0f64).exp(), uniform());
                    let mut cdf = p;
                    while cdf < u {
                        k += 1;
                        p *= 25.0 / f64::from(k);
                        cdf += p;
                    }
                    let a = (0..k).filter(|_| uniform() < 0.5).count() as u32;
                    [a, k - a]
                })
                .collect();
            sum += stream_rsd(&exits).unwrap();
        }
        let mc = sum / f64::from(reps);
        assert!(
            (mc / expected - 1.0).abs() < 0.02,
            "{mc} against {expected}"
        );
        // About √(1/25) = 0.2 for the binomial alone.
        assert!((expected - 0.2).abs() < 0.02, "{expected}");
        assert!(sampled_stream_rsd(std::iter::once((0.5, 25.0))).is_none());
        assert!(stream_rsd(&[[3, 2], [0, 0]]).is_none());
    }

    #[test]
    fn trapezoid_integrates_a_line_exactly_and_rmse_is_the_root_mean_square() {
        let x = [0.0, 1.0, 3.0];
        assert!((trapezoid(&x, &[0.0, 2.0, 6.0]) - 9.0).abs() < 1e-12);
        let r = rmse(&[(1.0, 0.0), (-1.0, 0.0)]).unwrap();
        assert!((r.rmse - 1.0).abs() < 1e-12 && r.n == 2 && r.pbm_mean.abs() < 1e-12);
        assert!(rmse(&[]).is_none());
    }
}
