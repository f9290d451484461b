//! The PBM beside a stored DEM campaign: the DEM series reduced to what the PBM reports,
//! RMSEs at the DEM's sample times, and the means over the last 10 s of every constant-rpm
//! window with the DEM's own settledness.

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

/// The DEM series of campaign `c`: hold-up in the mesh, outflow as a 21-sample centred mean
/// of the counts (a few particles per 0.1 s sample), its composition, and the outlet-slice
/// Eq. 8 RSD over cells with more than `rsd_min` particles.
pub fn dem_series(ds: &Dataset, c: usize, rsd_min: f64) -> Vec<DemPoint> {
    let idx: Vec<usize> = (0..ds.n_samples())
        .filter(|&s| ds.samples[s].campaign as usize == c)
        .collect();
    let last_slice = ds.mesh.nx - 1;
    let per = ds.mesh.ny * ds.mesh.nz;
    let half = 10usize;
    let dt = ds.sample_interval_s;
    idx.iter()
        .enumerate()
        .map(|(j, &s)| {
            let cells = ds.sample_cells(s);
            let holdup = ds.holdup(s);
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
            let slice = &cells[last_slice * per..(last_slice + 1) * per];
            DemPoint {
                t_s: ds.samples[s].t_s,
                holdup,
                flow_per_s: any.then(|| tot / (n * dt)),
                outlet_fraction: (tot > 0.0).then(|| cnt[0] as f64 / tot),
                slice_rsd: pbm::report::rsd_eq8(
                    slice
                        .iter()
                        .map(|c| (f64::from(c.count[0]), f64::from(c.count[1]))),
                    rsd_min,
                ),
            }
        })
        .collect()
}

/// The PBM against the stored DEM campaign `c` at the DEM's sample times: hold-up, outlet
/// flow, outlet composition and the outlet-slice Eq. 8 RSD (mean-field and with counting
/// noise), and per constant-rpm window the means over its last 10 s with the DEM's drift
/// over its last 15 s (settled: within ±2 %, as `derom dem levels`).
pub fn compare_with_dem(ds: &Dataset, c: usize, run: &Run, rsd_min: f64) -> DemComparison {
    let dem = dem_series(ds, c, rsd_min);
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
    let mut windows = Vec::new();
    for g in ds.segments().iter().filter(|g| g.campaign as usize == c) {
        let (t0, t1) = (ds.samples[g.start].t_s - dt, ds.samples[g.end - 1].t_s);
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
        let rsd_pairs: Vec<(f64, f64, f64)> = span
            .iter()
            .filter_map(|p| {
                let r = at(p.t_s)?;
                Some((r.outlet_rsd?, r.outlet_rsd_sampled?, p.slice_rsd?))
            })
            .collect();
        let mean3 = |f: &dyn Fn(&(f64, f64, f64)) -> f64| {
            (!rsd_pairs.is_empty())
                .then(|| rsd_pairs.iter().map(f).sum::<f64>() / rsd_pairs.len() as f64)
        };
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
            pbm_outlet_rsd: mean3(&|p| p.0),
            pbm_outlet_rsd_sampled: mean3(&|p| p.1),
            dem_outlet_slice_rsd: mean3(&|p| p.2),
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
    fn drift_of_a_constant_is_zero_and_of_a_ramp_its_slope() {
        assert_eq!(drift(&[5.0; 30], 15), Some(0.0));
        // 1, 2, ..., 30, window 15 (16..=30): first third mean 18, last third mean 28.
        let ramp: Vec<f64> = (1..=30).map(f64::from).collect();
        let d = drift(&ramp, 15).unwrap();
        assert!((d - 10.0 / 18.0).abs() < 1e-12, "{d}");
        assert!(drift(&ramp, 2).is_none() && drift(&ramp[..5], 15).is_none());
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
