//! Outlet analytics from the exit records: the composition of the outlet stream in
//! successive windows and its RSD per constant-rpm segment, segment spans, and residence
//! times per segment.
// Readers of outside data: no panic may be reachable from a file's content.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

use crate::dataset::Dataset;
use crate::error::{DemError, Result};

/// Outflow of one window of the outlet stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutletWindow {
    /// Campaign index.
    pub campaign: u32,
    /// Window start (s), exclusive.
    pub t_start_s: f64,
    /// Window end (s), inclusive.
    pub t_end_s: f64,
    /// Particles of material 1 and 2 that left in the window.
    pub count: [u64; 2],
}

impl OutletWindow {
    /// Material-1 fraction, `None` for an empty window.
    pub fn fraction(&self) -> Option<f64> {
        let n = self.count[0] + self.count[1];
        (n > 0).then(|| self.count[0] as f64 / n as f64)
    }
}

/// Composition of the outlet stream in successive windows of `window_s` seconds, per
/// campaign, from the exit records: windows `(t0 + k·w, t0 + (k+1)·w]` from the campaign's
/// first sample time `t0` to its last sample time (a final partial window is dropped).
pub fn outlet_windows(ds: &Dataset, window_s: f64) -> Result<Vec<OutletWindow>> {
    if !(window_s.is_finite() && window_s > 0.0) {
        return Err(DemError::InvalidParameter {
            name: "window_s",
            msg: format!("{window_s}: must be finite and > 0"),
        });
    }
    let mut out = Vec::new();
    for ci in 0..ds.campaigns.len() as u32 {
        let times: Vec<f64> = ds
            .samples
            .iter()
            .filter(|s| s.campaign == ci)
            .map(|s| s.t_s)
            .collect();
        let (Some(&t0), Some(&t1)) = (times.first(), times.last()) else {
            continue;
        };
        let n_win = ((t1 - t0) / window_s + 1e-9).floor();
        if !(1.0..=1e8).contains(&n_win) {
            continue;
        }
        let n_win = n_win as usize;
        let mut counts = vec![[0u64; 2]; n_win];
        for e in ds.exits.iter().filter(|e| e.campaign == ci) {
            let q = (e.exit_s - t0) / window_s;
            if q <= 0.0 || !q.is_finite() {
                continue;
            }
            // q > 0, so the window index `ceil(q) - 1` does not underflow.
            let k = q.ceil() as usize - 1;
            let slot = counts.get_mut(k).and_then(|c| match e.material {
                1 => Some(&mut c[0]),
                2 => Some(&mut c[1]),
                _ => None,
            });
            if let Some(n) = slot {
                *n += 1;
            }
        }
        for (k, c) in counts.into_iter().enumerate() {
            out.push(OutletWindow {
                campaign: ci,
                t_start_s: t0 + k as f64 * window_s,
                t_end_s: t0 + (k + 1) as f64 * window_s,
                count: c,
            });
        }
    }
    Ok(out)
}

/// RSD (σ / mean, σ with n − 1) of the material-1 fraction over the non-empty windows;
/// `None` with fewer than two or a zero mean.
pub fn stream_rsd_of(windows: &[OutletWindow]) -> Option<f64> {
    field::rsd(windows.iter().filter_map(OutletWindow::fraction))
}

/// Outlet-stream RSD of one constant-rpm segment.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamRsd {
    /// Index into [`Dataset::segments`].
    pub segment: usize,
    /// Campaign index.
    pub campaign: u32,
    /// Blade speed (rpm).
    pub rpm: f64,
    /// Windows of the segment, empty ones included.
    pub n_windows: usize,
    /// Particles that left in those windows.
    pub n_particles: u64,
    /// RSD of the material-1 fraction over the windows (see [`stream_rsd_of`]).
    pub rsd: Option<f64>,
}

/// What an in-line sensor at the outlet measures: the RSD of the material-1 fraction of the
/// outflow over successive windows of `window_s` seconds, one value per constant-rpm segment
/// (windows of [`outlet_windows`] that end inside the segment's span, see
/// [`segment_span`]).
pub fn outlet_stream_rsd(ds: &Dataset, window_s: f64) -> Result<Vec<StreamRsd>> {
    let wins = outlet_windows(ds, window_s)?;
    Ok(ds
        .segments()
        .iter()
        .enumerate()
        .map(|(g, seg)| {
            let (a, b) = segment_span(ds, seg.start, seg.end);
            let w: Vec<OutletWindow> = wins
                .iter()
                .filter(|w| {
                    w.campaign == seg.campaign && w.t_start_s >= a - 1e-9 && w.t_end_s <= b + 1e-9
                })
                .copied()
                .collect();
            StreamRsd {
                segment: g,
                campaign: seg.campaign,
                rpm: seg.rpm,
                n_windows: w.len(),
                n_particles: w.iter().map(|w| w.count[0] + w.count[1]).sum(),
                rsd: stream_rsd_of(&w),
            }
        })
        .collect())
}

/// Time span `(a, b]` (s) covered by samples `start..end` of one campaign: from the previous
/// sample of the same campaign (or one sampling interval before the first) to the last.
/// A bound whose sample does not exist (`start` or `end - 1` past the samples) is NaN.
pub fn segment_span(ds: &Dataset, start: usize, end: usize) -> (f64, f64) {
    let Some(s) = ds.samples.get(start) else {
        return (f64::NAN, f64::NAN);
    };
    let a = match start.checked_sub(1).and_then(|i| ds.samples.get(i)) {
        Some(p) if p.campaign == s.campaign => p.t_s,
        _ => s.t_s - ds.sample_interval_s,
    };
    // `start` indexes a sample, so `start + 1` does not overflow.
    let last = ds.samples.get(end.max(start + 1) - 1);
    (a, last.map_or(f64::NAN, |l| l.t_s))
}

/// Residence times of the particles that left during one constant-rpm segment.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentRtd {
    /// Index into [`Dataset::segments`].
    pub segment: usize,
    /// Campaign index.
    pub campaign: u32,
    /// Blade speed (rpm).
    pub rpm: f64,
    /// Blade speed before (rpm).
    pub prev_rpm: f64,
    /// Span `(t_start_s, t_end_s]` of the segment (s).
    pub t_start_s: f64,
    /// End of the span (s).
    pub t_end_s: f64,
    /// Particles that left in the span.
    pub n_exits: u64,
    /// Mean residence time `exit − entry` (s), `None` without exits.
    pub mean_residence_s: Option<f64>,
    /// Mean residence time per material (s).
    pub mean_residence_by_material_s: [Option<f64>; 2],
}

/// Mean residence time of the particles whose exit falls in each constant-rpm segment's
/// span ([`segment_span`]).
pub fn rtd_per_segment(ds: &Dataset) -> Vec<SegmentRtd> {
    ds.segments()
        .iter()
        .enumerate()
        .map(|(g, seg)| {
            let (a, b) = segment_span(ds, seg.start, seg.end);
            let mut n = [0u64; 2];
            let mut sum = [0.0f64; 2];
            for e in ds
                .exits
                .iter()
                .filter(|e| e.campaign == seg.campaign && e.exit_s > a && e.exit_s <= b)
            {
                let m = match e.material {
                    1 => Some((&mut n[0], &mut sum[0])),
                    2 => Some((&mut n[1], &mut sum[1])),
                    _ => None,
                };
                if let Some((count, total)) = m {
                    *count += 1;
                    *total += e.exit_s - e.entry_s;
                }
            }
            let mean = |s: f64, k: u64| (k > 0).then(|| s / k as f64);
            SegmentRtd {
                segment: g,
                campaign: seg.campaign,
                rpm: seg.rpm,
                prev_rpm: seg.prev_rpm,
                t_start_s: a,
                t_end_s: b,
                n_exits: n[0] + n[1],
                mean_residence_s: mean(sum[0] + sum[1], n[0] + n[1]),
                mean_residence_by_material_s: [mean(sum[0], n[0]), mean(sum[1], n[1])],
            }
        })
        .collect()
}
