//! Averaging of the dump frames in one sample window into one sample (the formulas are in
//! [`crate::dataset::Averaging`]'s module).
//!
//! Window `k` of a sample interval `Δ` is `(k·Δ − Δ, k·Δ]`. Frames are pooled from their
//! per-frame cell statistics: with `n_f`, `m_f`, `v_f` a cell's count, mean and population
//! variance in frame `f` and `N = Σ_f n_f`,
//!
//! ```text
//! ū = Σ_f n_f m_f / N,    var = Σ_f n_f (v_f + (m_f − ū)²) / N
//! ```
//!
//! which is the mean and population variance over all particle-frames of the window. For
//! one frame this returns that frame's statistics bit for bit.

use crate::dataset::CellStats;

/// Index `k` of the window `(k·Δ − Δ, k·Δ]` holding time `t_s`; a frame within a
/// millionth of `Δ` of a window's end belongs to that window (dump times are
/// `timestep · dt`, not exact multiples of `Δ`).
pub fn window_index(t_s: f64, interval_s: f64) -> u64 {
    let q = t_s / interval_s - 1e-6;
    // `as` saturates: a hostile time gives a huge index, never a panic.
    q.ceil().max(0.0) as u64
}

/// Pool the per-frame cell statistics `frames` (each one entry per cell, all of the same
/// length) into one sample: the pooled cells (counts = mean counts rounded) and the mean
/// counts per material.
pub fn average_frames(frames: &[Vec<CellStats>]) -> (Vec<CellStats>, Vec<[f32; 2]>) {
    let n_cells = frames.first().map_or(0, Vec::len);
    let n_frames = frames.len().max(1) as f64;
    let mut cells = Vec::with_capacity(n_cells);
    let mut means = Vec::with_capacity(n_cells);
    for c in 0..n_cells {
        let at = || frames.iter().filter_map(move |f| f.get(c));
        let mut n = [0.0f64; 2];
        let mut s = [0.0f64; 3];
        for x in at() {
            let t = f64::from(x.total());
            n[0] += f64::from(x.count[0]);
            n[1] += f64::from(x.count[1]);
            for (k, sk) in s.iter_mut().enumerate() {
                *sk += t * f64::from(x.mean_u[k]);
            }
        }
        let total = n[0] + n[1];
        let mean = if total > 0.0 {
            s.map(|x| x / total)
        } else {
            [0.0; 3]
        };
        let mut v = [0.0f64; 3];
        for x in at() {
            let t = f64::from(x.total());
            for (k, vk) in v.iter_mut().enumerate() {
                let d = f64::from(x.mean_u[k]) - mean[k];
                *vk += t * (f64::from(x.var_u[k]) + d * d);
            }
        }
        let var = if total > 0.0 {
            v.map(|x| x / total)
        } else {
            [0.0; 3]
        };
        let mean_count = n.map(|x| (x / n_frames) as f32);
        cells.push(CellStats {
            count: mean_count.map(|m| m.round() as u32),
            mean_u: mean.map(|x| x as f32),
            var_u: var.map(|x| x as f32),
        });
        means.push(mean_count);
    }
    (cells, means)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::binning::{bin_frame, periodic_section_mesh};
    use crate::dump::Particle;

    #[test]
    fn windows_of_a_tenth_of_a_second() {
        // 0.1 = 2000 · 5e-5 lies in window 1, not 2; 0.12 in window 2.
        assert_eq!(window_index(2000.0 * 5e-5, 0.1), 1);
        assert_eq!(window_index(0.3000000000000001, 0.1), 3);
        assert_eq!(window_index(0.12, 0.1), 2);
        assert_eq!(window_index(0.0, 0.1), 0);
        assert_eq!(window_index(f64::INFINITY, 0.1), u64::MAX);
    }

    #[test]
    fn two_frames_pool_to_the_closed_form() {
        // One cell. Frame 1: u_x = 1, 3 (material 1, 2). Frame 2: u_x = 2, 4, 6 (1, 1, 2).
        // Over the five particle-frames: mean 16/5 = 3.2, population variance
        // (1 + 9 + 4 + 16 + 36)/5 − 3.2² = 13.2 − 10.24 = 2.96; mean counts (1.5, 1).
        let mesh = periodic_section_mesh([1, 1, 1]);
        let p = |ty: u32, ux: f64| Particle {
            id: 0,
            atom_type: ty,
            pos: [0.01, 0.0, 0.0],
            vel: [ux, -ux, 0.5],
            radius: 0.002,
        };
        let f1 = bin_frame(&mesh, &[p(1, 1.0), p(2, 3.0)]).cells;
        let f2 = bin_frame(&mesh, &[p(1, 2.0), p(1, 4.0), p(2, 6.0)]).cells;
        let (cells, means) = average_frames(&[f1.clone(), f2]);
        let c = cells[0];
        assert!((f64::from(c.mean_u[0]) - 3.2).abs() < 1e-6, "{c:?}");
        assert!((f64::from(c.mean_u[1]) + 3.2).abs() < 1e-6);
        assert!((f64::from(c.var_u[0]) - 2.96).abs() < 1e-6);
        assert!((f64::from(c.mean_u[2]) - 0.5).abs() < 1e-7);
        assert!(f64::from(c.var_u[2]).abs() < 1e-7);
        assert!((f64::from(means[0][0]) - 1.5).abs() < 1e-7);
        assert!((f64::from(means[0][1]) - 1.0).abs() < 1e-7);
        assert_eq!(c.count, [2, 1]);
        // One frame: that frame, bit for bit.
        let (one, m1) = average_frames(std::slice::from_ref(&f1));
        assert_eq!(one, f1);
        assert_eq!(m1, [[1.0, 1.0]]);
    }
}
