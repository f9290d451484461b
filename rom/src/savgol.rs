//! Savitzky–Golay smoothing: local least-squares polynomials in time.
//!
//! For a window of `m` samples at times `t_j` around the point `t_0`, fit
//! `p(t) = Σ_{q=0}^{k} a_q (t − t_0)^q` by least squares and replace the value at `t_0` by
//! `p(t_0) = a_0`. With the design matrix `A_{jq} = (t_j − t_0)^q`, the smoothed value is
//! `e_0' (A'A)^{-1} A' y`, a fixed weight vector for evenly spaced samples: for `m = 5`,
//! `k = 2` it is `[−3, 12, 17, 12, −3] / 35` (Savitzky & Golay 1964, Table I). Polynomials
//! of degree `≤ k` are reproduced exactly.
//!
//! **Edges**: the window is not shrunk or padded; near an edge the same `m` nearest samples
//! are used and the polynomial is evaluated at the edge point (what SciPy's `savgol_filter`
//! calls `mode="interp"`). A series shorter than the window uses all its samples with the
//! order lowered to `len − 1` if needed; a series of one sample is returned unchanged.
//! Samples may be unevenly spaced (cross-validation removes some): weights are then
//! computed per point from the actual times.
//!
//! Smoothing is applied within each constant-rpm segment and never across an rpm change.
//!
//! # References
//! A. Savitzky, M. J. E. Golay, Anal. Chem. 36 (1964) 1627–1639.
//!
//! ```
//! let w = rom::savgol::coefficients(5, 2).unwrap();
//! let expect = [-3.0, 12.0, 17.0, 12.0, -3.0].map(|v| v / 35.0);
//! assert!(w.iter().zip(expect).all(|(a, b)| (a - b).abs() < 1e-12));
//! ```

use faer::linalg::solvers::Solve;
use faer::{Mat, MatRef};

use crate::error::{Result, RomError};

/// Smoothing settings: odd window length and polynomial order (`order < window`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavGol {
    /// Window length in samples (odd, ≥ 1).
    pub window: usize,
    /// Polynomial order.
    pub order: usize,
}

impl Default for SavGol {
    /// 7 samples (0.7 s at 0.1 s sampling), quadratic.
    fn default() -> Self {
        SavGol {
            window: 7,
            order: 2,
        }
    }
}

impl SavGol {
    /// Check the settings.
    pub fn validate(&self) -> Result<()> {
        if self.window == 0 || self.window % 2 == 0 {
            return Err(RomError::InvalidParameter {
                name: "savgol.window",
                msg: format!("{} must be odd and >= 1", self.window),
            });
        }
        if self.order >= self.window {
            return Err(RomError::InvalidParameter {
                name: "savgol.order",
                msg: format!(
                    "order {} must be below the window {}",
                    self.order, self.window
                ),
            });
        }
        Ok(())
    }

    /// Smoothing weights for a series sampled at `times` (increasing): for each point `i`,
    /// `(first, weights)` such that `y_s[i] = Σ_j weights[j] · y[first + j]`.
    pub fn weights(&self, times: &[f64]) -> Result<Vec<(usize, Vec<f64>)>> {
        self.weights_at(times, 0..times.len())
    }

    /// The weights of [`Self::weights`] at the points `at` only (each below
    /// `times.len()`), in that order: the same numbers, without the local fits of the
    /// other points.
    pub fn weights_at(
        &self,
        times: &[f64],
        at: impl IntoIterator<Item = usize>,
    ) -> Result<Vec<(usize, Vec<f64>)>> {
        self.validate()?;
        let n = times.len();
        let m = self.window.min(n);
        let order = self.order.min(m.saturating_sub(1));
        let half = m / 2;
        let at = at.into_iter();
        let mut out = Vec::with_capacity(at.size_hint().0);
        for i in at {
            if i >= n {
                return Err(RomError::DimensionMismatch {
                    what: "savgol point",
                    expected: n,
                    found: i,
                });
            }
            let first = i.saturating_sub(half).min(n - m);
            let t = &times[first..first + m];
            let w = local_fit_weights(t, times[i], order)?;
            out.push((first, w));
        }
        Ok(out)
    }

    /// Smooth one series sampled at `times`.
    pub fn smooth(&self, times: &[f64], y: &[f64]) -> Result<Vec<f64>> {
        if times.len() != y.len() {
            return Err(RomError::DimensionMismatch {
                what: "savgol series",
                expected: times.len(),
                found: y.len(),
            });
        }
        let w = self.weights(times)?;
        Ok(apply(&w, y, 1, 0))
    }
}

/// Apply precomputed weights to column `col` of a row-major block with `stride` columns.
pub fn apply(weights: &[(usize, Vec<f64>)], data: &[f64], stride: usize, col: usize) -> Vec<f64> {
    weights
        .iter()
        .map(|(first, w)| {
            w.iter()
                .enumerate()
                .map(|(j, wj)| wj * data[(first + j) * stride + col])
                .sum()
        })
        .collect()
}

/// Evenly spaced central weights for a window of `window` samples and polynomial `order`.
pub fn coefficients(window: usize, order: usize) -> Result<Vec<f64>> {
    let sg = SavGol { window, order };
    sg.validate()?;
    let t: Vec<f64> = (0..window).map(|j| j as f64).collect();
    local_fit_weights(&t, (window / 2) as f64, order)
}

/// Weights `e_0' (A'A)^{-1} A'` of the least-squares polynomial of degree `order` through
/// samples at `t`, evaluated at `t0`. Times are centred on `t0` and scaled by the window's
/// half-width so that `A'A` stays well conditioned; its `(order+1)²` normal equations are
/// solved by [`solve_dense`].
fn local_fit_weights(t: &[f64], t0: f64, order: usize) -> Result<Vec<f64>> {
    let m = t.len();
    let p = order + 1;
    let scale = t
        .iter()
        .map(|v| (v - t0).abs())
        .fold(0.0_f64, f64::max)
        .max(f64::MIN_POSITIVE);
    let x: Vec<f64> = t.iter().map(|v| (v - t0) / scale).collect();
    // Normal matrix G = A'A (a Hankel matrix of power sums) and solve G g = e_0; the
    // weights are A g.
    let mut g = Mat::<f64>::zeros(p, p);
    let mut pw = vec![1.0; 2 * p];
    for xi in &x {
        for q in 1..2 * p {
            pw[q] = pw[q - 1] * xi;
        }
        for c in 0..p {
            for r in 0..p {
                g[(r, c)] += pw[r + c];
            }
        }
    }
    let e0 = Mat::from_fn(p, 1, |r, _| if r == 0 { 1.0 } else { 0.0 });
    let sol = solve_dense(g.as_ref(), e0.as_ref(), "Savitzky-Golay normal equations").map_err(
        |e| match e {
            RomError::Singular { what, msg } => RomError::Singular {
                what,
                msg: format!("{m} samples cannot carry order {order} (repeated times?); {msg}"),
            },
            e => e,
        },
    )?;
    Ok(x.iter()
        .map(|xi| {
            let mut v = 0.0;
            let mut pw = 1.0;
            for r in 0..p {
                v += sol[(r, 0)] * pw;
                pw *= xi;
            }
            v
        })
        .collect())
}

/// Solve the square system `A X = B` by faer's LU factorisation with partial pivoting.
///
/// **Singular systems.** A pivot of `U` that is not finite or is at most `1e-13` times the
/// largest entry of `A` in magnitude (or an `A` without any nonzero entry) makes the
/// system singular, reported as [`RomError::Singular`] naming `what` and the pivot. With
/// partial pivoting these are the pivots of Gaussian elimination, so the test is the one
/// of the hand-written elimination this replaces.
pub(crate) fn solve_dense(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    what: &'static str,
) -> Result<Mat<f64>> {
    let n = a.nrows();
    if a.ncols() != n || b.nrows() != n {
        return Err(RomError::DimensionMismatch {
            what: "dense system",
            expected: n,
            found: if a.ncols() != n { a.ncols() } else { b.nrows() },
        });
    }
    if n == 0 {
        return Ok(Mat::zeros(0, b.ncols()));
    }
    let norm = (0..n)
        .flat_map(|j| (0..n).map(move |i| a[(i, j)].abs()))
        .fold(0.0, f64::max);
    let lu = a.partial_piv_lu();
    let u = lu.U();
    let singular = |p: f64| !(p.abs() > 1e-13 * norm && p.is_finite());
    if let Some(k) = (0..n).find(|&k| singular(u[(k, k)])) {
        return Err(RomError::Singular {
            what,
            msg: format!(
                "pivot {:e} in column {k}, against a largest entry of {norm:e}",
                u[(k, k)]
            ),
        });
    }
    Ok(lu.solve(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn five_point_quadratic_matches_savitzky_golay_table() {
        // Savitzky & Golay (1964), Table I: 5-point quadratic smoothing.
        let w = coefficients(5, 2).unwrap();
        let e = [-3.0, 12.0, 17.0, 12.0, -3.0];
        for (a, b) in w.iter().zip(e) {
            assert!((a - b / 35.0).abs() < 1e-14);
        }
        // 7-point quadratic: [-2, 3, 6, 7, 6, 3, -2] / 21.
        let w = coefficients(7, 2).unwrap();
        for (a, b) in w.iter().zip([-2.0, 3.0, 6.0, 7.0, 6.0, 3.0, -2.0]) {
            assert!((a - b / 21.0).abs() < 1e-14);
        }
    }

    #[test]
    fn reproduces_polynomials_up_to_order_including_edges() {
        let t: Vec<f64> = (0..23).map(|i| 0.1 * i as f64).collect();
        for order in 0..=3 {
            let y: Vec<f64> = t
                .iter()
                .map(|x| {
                    (0..=order)
                        .map(|q| (q as f64 + 1.0) * x.powi(q as i32))
                        .sum()
                })
                .collect();
            let s = SavGol { window: 9, order }.smooth(&t, &y).unwrap();
            for (a, b) in s.iter().zip(&y) {
                assert!(
                    (a - b).abs() < 1e-10 * (1.0 + b.abs()),
                    "order {order}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn uneven_spacing_still_reproduces_quadratics() {
        let t = [0.0, 0.1, 0.3, 0.4, 0.5, 0.8, 0.9, 1.2];
        let y: Vec<f64> = t.iter().map(|x| 2.0 - x + 3.0 * x * x).collect();
        let s = SavGol {
            window: 5,
            order: 2,
        }
        .smooth(&t, &y)
        .unwrap();
        for (a, b) in s.iter().zip(&y) {
            assert!((a - b).abs() < 1e-10);
        }
    }

    #[test]
    fn short_series_and_bad_settings() {
        let s = SavGol {
            window: 7,
            order: 2,
        }
        .smooth(&[0.0], &[3.0])
        .unwrap();
        assert_eq!(s, vec![3.0]);
        let s = SavGol {
            window: 7,
            order: 2,
        }
        .smooth(&[0.0, 1.0], &[1.0, 3.0])
        .unwrap();
        assert!((s[0] - 1.0).abs() < 1e-12 && (s[1] - 3.0).abs() < 1e-12);
        assert!(SavGol {
            window: 4,
            order: 2
        }
        .validate()
        .is_err());
        assert!(SavGol {
            window: 5,
            order: 5
        }
        .validate()
        .is_err());
    }

    #[test]
    fn repeated_times_are_a_typed_singular_error() {
        // Three samples at two distinct times cannot carry a quadratic.
        let e = SavGol {
            window: 3,
            order: 2,
        }
        .smooth(&[0.0, 0.0, 1.0], &[1.0, 2.0, 3.0])
        .unwrap_err();
        assert!(
            matches!(
                e,
                RomError::Singular {
                    what: "Savitzky-Golay normal equations",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("repeated times"), "{e}");
    }

    #[test]
    fn dense_solve_matches_a_known_solution_and_refuses_singular_matrices() {
        let a = Mat::from_fn(3, 3, |i, j| {
            [[4.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 4.5]][i][j]
        });
        let x = Mat::from_fn(3, 2, |i, j| {
            (i as f64 + 1.0) * if j == 0 { 1.0 } else { -0.5 }
        });
        let b = &a * &x;
        let s = solve_dense(a.as_ref(), b.as_ref(), "test").unwrap();
        for i in 0..3 {
            for j in 0..2 {
                assert!((s[(i, j)] - x[(i, j)]).abs() < 1e-12 * (1.0 + x[(i, j)].abs()));
            }
        }
        // Rank 2.
        let singular = Mat::from_fn(3, 3, |i, j| (i + j) as f64);
        let e = solve_dense(singular.as_ref(), b.as_ref(), "test").unwrap_err();
        assert!(matches!(e, RomError::Singular { what: "test", .. }), "{e}");
    }

    #[test]
    fn smoothing_reduces_noise_variance() {
        // White noise through a 7-point quadratic filter: variance ratio Σ w_j² = 0.333 at the
        // centre (closed form for these weights: 7/21 = 1/3).
        let w = coefficients(7, 2).unwrap();
        let ratio: f64 = w.iter().map(|v| v * v).sum();
        assert!((ratio - 1.0 / 3.0).abs() < 1e-12);
    }
}
