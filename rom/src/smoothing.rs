//! Savitzky–Golay smoothing of training states within constant-rpm segments, and the
//! smoothing-aware leave-one-out shifts of training scores the Kriging nugget is chosen by.

use faer::Mat;
use rayon::prelude::*;

use crate::error::Result;
use crate::kriging::loo::LooShifts;
use crate::savgol::SavGol;
use dem::dataset::Dataset;

/// Smooth the columns of every matrix in `zs` (rows × cols, rows in the order of `rows`) with Savitzky–Golay
/// within each constant-rpm segment, using the times of the rows present.
pub fn smooth_within_segments(
    ds: &Dataset,
    rows: &[usize],
    zs: &mut [Mat<f64>],
    sg: &SavGol,
) -> Result<()> {
    for (start, end, times) in segment_runs(ds, rows) {
        // The weights depend on the times only: computed once for every matrix and column.
        let w = sg.weights(&times)?;
        for z in zs.iter_mut() {
            for j in 0..z.ncols() {
                let col: Vec<f64> = (start..end).map(|i| z[(i, j)]).collect();
                let s = crate::savgol::apply(&w, &col, 1, 0);
                for (k, v) in s.into_iter().enumerate() {
                    z[(start + k, j)] = v;
                }
            }
        }
    }
    Ok(())
}

/// The runs of consecutive `rows` in one constant-rpm segment: `(start, end, times)` with
/// `rows[start..end]` in one segment and `times` their sample times (s).
pub fn segment_runs(ds: &Dataset, rows: &[usize]) -> Vec<(usize, usize, Vec<f64>)> {
    let seg = ds.segment_of_sample();
    let mut runs = Vec::new();
    let mut start = 0;
    while start < rows.len() {
        let mut end = start + 1;
        while end < rows.len() && seg[rows[end]] == seg[rows[start]] {
            end += 1;
        }
        let times = rows[start..end]
            .iter()
            .map(|&r| ds.samples[r].t_s)
            .collect();
        runs.push((start, end, times));
        start = end;
    }
    runs
}

/// Smoothing-aware leave-one-out shifts of training scores, for choosing the Kriging
/// nugget ([`crate::kriging::loo`]). `raw[c]` holds the PCA transform of component `c`'s
/// *unsmoothed* training state (rows × scores, rows in the order of `rows`); the result
/// holds, per component, for every row `i`, how the smoothed scores of the rows of its
/// segment move when the segment is smoothed again without row `i`:
/// `δ_j⁽ⁱ⁾ = (W⁽⁻ⁱ⁾ t_raw)_j − (W t_raw)_j` (the Savitzky–Golay weights sum to one, so the
/// PCA mean cancels and scores can be smoothed like the fields).
///
/// Only the rows whose window held `i` move (any other keeps its window and weights).
/// Their new windows lie within `window + 1` rows of `i`, so each `W⁽⁻ⁱ⁾` is computed on
/// the part of the segment within `2 window + 1` rows of `i` (a window near the segment's
/// ends is then still taken against the same end); the weights depend on the times only
/// and serve every component.
pub fn loo_smoothing_shifts(
    ds: &Dataset,
    rows: &[usize],
    sg: &SavGol,
    raw: &[Mat<f64>],
) -> Result<Vec<LooShifts>> {
    let w = sg.window;
    let empty = || -> Vec<LooShifts> {
        raw.iter()
            .map(|t| LooShifts {
                n_out: t.ncols(),
                ..LooShifts::default()
            })
            .collect()
    };
    let apply = |t: &Mat<f64>, weights: &(usize, Vec<f64>), orig: &dyn Fn(usize) -> usize, c| {
        weights
            .1
            .iter()
            .enumerate()
            .map(|(j, wj)| wj * t[(orig(weights.0 + j), c)])
            .sum::<f64>()
    };
    // The segments are independent: each is worked out on its own (in parallel), and
    // their shifts are concatenated in row order, so the pairs stay sorted by `i` and the
    // result is the same, bit for bit, as one pass over the rows.
    let runs = segment_runs(ds, rows);
    let parts: Vec<Vec<LooShifts>> = runs
        .par_iter()
        .map(|(start, end, times)| -> Result<Vec<LooShifts>> {
            let (start, end) = (*start, *end);
            let mut out = empty();
            let full = sg.weights(times)?;
            for i in start..end {
                // Rows whose window held i.
                let moved: Vec<usize> = (i.saturating_sub(w).max(start)..(i + w + 1).min(end))
                    .filter(|&r| {
                        let (first, wr) = &full[r - start];
                        (start + first..start + first + wr.len()).contains(&i)
                    })
                    .filter(|&r| r != i)
                    .collect();
                if moved.is_empty() {
                    continue;
                }
                let lo = i.saturating_sub(2 * w + 1).max(start);
                let hi = (i + 2 * w + 2).min(end);
                let kept: Vec<usize> = (lo..hi).filter(|&r| r != i).collect();
                let t: Vec<f64> = kept.iter().map(|&r| times[r - start]).collect();
                // Only the moved rows' windows are needed.
                let local =
                    sg.weights_at(&t, moved.iter().map(|&r| kept.partition_point(|&q| q < r)))?;
                for (&r, lw) in moved.iter().zip(&local) {
                    for (sh, tc) in out.iter_mut().zip(raw) {
                        let delta: Vec<f64> = (0..tc.ncols())
                            .map(|c| {
                                apply(tc, lw, &|q| kept[q], c)
                                    - apply(tc, &full[r - start], &|q| start + q, c)
                            })
                            .collect();
                        if delta.iter().any(|v| *v != 0.0) {
                            sh.pairs.push((i as u32, r as u32));
                            sh.delta.extend(delta);
                        }
                    }
                }
            }
            Ok(out)
        })
        .collect::<Result<_>>()?;
    let mut out = empty();
    for part in parts {
        for (sh, p) in out.iter_mut().zip(part) {
            sh.pairs.extend(p.pairs);
            sh.delta.extend(p.delta);
        }
    }
    Ok(out)
}
