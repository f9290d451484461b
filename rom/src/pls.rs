//! Partial least squares regression (NIPALS, PLS2 with regression deflation).
//!
//! With `X` (N × p) and `Y` (N × q) centred and, by default, divided by their column
//! standard deviations, each component `a` finds the weight `w_a` (unit norm) that
//! maximises the covariance of the X score `t_a = X_a w_a` with the Y score, by the NIPALS
//! power iteration (`w ∝ X'u`, `t = Xw`, `c = Y't / t't`, `u = Yc / c'c`); then the X and
//! Y loadings `p_a = X_a' t_a / t_a't_a`, `q_a = Y_a' t_a / t_a't_a` and the deflation
//! `X_{a+1} = X_a − t_a p_a'`, `Y_{a+1} = Y_a − t_a q_a'`. The coefficients are
//! `B = W (P'W)⁻¹ Q'` in scaled units, returned in original units. The variable importance
//! in projection is `VIP_j = sqrt( p Σ_a SS_a (w_ja/‖w_a‖)² / Σ_a SS_a )`,
//! `SS_a = (t_a't_a)(q_a'q_a)`.
//!
//! This is the algorithm of scikit-learn's `PLSRegression` (same sign convention: the
//! largest-magnitude entry of each `w_a` is positive), checked against it on the Linnerud
//! data in the tests. With as many components as the rank of `X`, PLS equals ordinary least
//! squares. In the DE-ROM (Eq. 9) `X = [t_x1 t_x2 t_y1 t_y2 t_z1 t_z2]` and `Y` = RSD.
//!
//! # References
//! S. Wold, M. Sjöström, L. Eriksson, Chemom. Intell. Lab. Syst. 58 (2001) 109–130;
//! seed paper, Eq. 9 and Fig. 7.

use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

use crate::error::{Result, RomError};

/// PLS settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlsParams {
    /// Number of latent components.
    pub n_components: usize,
    /// Divide columns by their standard deviation (scikit-learn's `scale=True`).
    pub scale: bool,
    /// Power-iteration tolerance on the squared change of `w`.
    pub tol: f64,
    /// Power-iteration cap.
    pub max_iter: usize,
}

impl PlsParams {
    /// `n` components, scaled, scikit-learn's tolerances.
    pub fn new(n: usize) -> Self {
        PlsParams {
            n_components: n,
            scale: true,
            tol: 1e-6,
            max_iter: 500,
        }
    }

    /// Fit `y` (N × q) on `x` (N × p).
    pub fn fit(&self, x: MatRef<'_, f64>, y: MatRef<'_, f64>) -> Result<Pls> {
        let (n, p, q) = (x.nrows(), x.ncols(), y.ncols());
        if y.nrows() != n {
            return Err(RomError::DimensionMismatch {
                what: "PLS rows",
                expected: n,
                found: y.nrows(),
            });
        }
        if n < 2 {
            return Err(RomError::TooFewSamples {
                what: "PLS",
                needed: 2,
                found: n,
            });
        }
        if self.n_components == 0 || self.n_components > p.min(n - 1) {
            return Err(RomError::InvalidParameter {
                name: "pls.n_components",
                msg: format!("{} not in 1..={}", self.n_components, p.min(n - 1)),
            });
        }
        let stats = |m: MatRef<'_, f64>, what: &'static str| -> Result<(Vec<f64>, Vec<f64>)> {
            let mut mean = vec![0.0; m.ncols()];
            let mut std = vec![1.0; m.ncols()];
            for j in 0..m.ncols() {
                for i in 0..n {
                    if !m[(i, j)].is_finite() {
                        return Err(RomError::NonFinite {
                            what,
                            index: i * m.ncols() + j,
                        });
                    }
                }
                mean[j] = (0..n).map(|i| m[(i, j)]).sum::<f64>() / n as f64;
                if self.scale {
                    let v = (0..n).map(|i| (m[(i, j)] - mean[j]).powi(2)).sum::<f64>()
                        / (n as f64 - 1.0);
                    std[j] = if v > 0.0 { v.sqrt() } else { 1.0 };
                }
            }
            Ok((mean, std))
        };
        let (x_mean, x_std) = stats(x, "PLS x")?;
        let (y_mean, y_std) = stats(y, "PLS y")?;
        let mut xk = Mat::from_fn(n, p, |i, j| (x[(i, j)] - x_mean[j]) / x_std[j]);
        let mut yk = Mat::from_fn(n, q, |i, j| (y[(i, j)] - y_mean[j]) / y_std[j]);
        let a_max = self.n_components;
        let mut w = Mat::<f64>::zeros(p, a_max);
        let mut pl = Mat::<f64>::zeros(p, a_max);
        let mut ql = Mat::<f64>::zeros(q, a_max);
        let mut t = Mat::<f64>::zeros(n, a_max);
        let eps = f64::EPSILON;
        for a in 0..a_max {
            let Some(col) = (0..q).find(|&j| (0..n).any(|i| yk[(i, j)].abs() > eps)) else {
                return Err(RomError::InvalidParameter {
                    name: "pls.n_components",
                    msg: format!("Y is fully explained after {a} components"),
                });
            };
            let mut u: Vec<f64> = (0..n).map(|i| yk[(i, col)]).collect();
            let mut wa = vec![0.0; p];
            let mut w_old = vec![100.0; p];
            let mut ta = vec![0.0; n];
            for _ in 0..self.max_iter {
                let uu: f64 = u.iter().map(|v| v * v).sum();
                for (j, wj) in wa.iter_mut().enumerate() {
                    *wj = (0..n).map(|i| xk[(i, j)] * u[i]).sum::<f64>() / uu;
                }
                let norm = wa.iter().map(|v| v * v).sum::<f64>().sqrt() + eps;
                wa.iter_mut().for_each(|v| *v /= norm);
                for (i, ti) in ta.iter_mut().enumerate() {
                    *ti = (0..p).map(|j| xk[(i, j)] * wa[j]).sum();
                }
                let tt: f64 = ta.iter().map(|v| v * v).sum();
                let c: Vec<f64> = (0..q)
                    .map(|j| (0..n).map(|i| yk[(i, j)] * ta[i]).sum::<f64>() / tt)
                    .collect();
                let cc: f64 = c.iter().map(|v| v * v).sum::<f64>() + eps;
                for (i, ui) in u.iter_mut().enumerate() {
                    *ui = (0..q).map(|j| yk[(i, j)] * c[j]).sum::<f64>() / cc;
                }
                let diff: f64 = wa.iter().zip(&w_old).map(|(a, b)| (a - b).powi(2)).sum();
                if diff < self.tol || q == 1 {
                    break;
                }
                w_old.clone_from(&wa);
            }
            // Sign convention of scikit-learn's svd_flip_1d.
            let jmax = (0..p)
                .max_by(|&i, &j| wa[i].abs().total_cmp(&wa[j].abs()))
                .unwrap_or(0);
            if wa[jmax] < 0.0 {
                wa.iter_mut().for_each(|v| *v = -*v);
            }
            for (i, ti) in ta.iter_mut().enumerate() {
                *ti = (0..p).map(|j| xk[(i, j)] * wa[j]).sum();
            }
            let tt: f64 = ta.iter().map(|v| v * v).sum();
            if tt <= 0.0 {
                return Err(RomError::Singular {
                    what: "PLS",
                    msg: format!("zero score in component {a}"),
                });
            }
            for j in 0..p {
                pl[(j, a)] = (0..n).map(|i| xk[(i, j)] * ta[i]).sum::<f64>() / tt;
                w[(j, a)] = wa[j];
            }
            for j in 0..q {
                ql[(j, a)] = (0..n).map(|i| yk[(i, j)] * ta[i]).sum::<f64>() / tt;
            }
            for i in 0..n {
                t[(i, a)] = ta[i];
                for j in 0..p {
                    xk[(i, j)] -= ta[i] * pl[(j, a)];
                }
                for j in 0..q {
                    yk[(i, j)] -= ta[i] * ql[(j, a)];
                }
            }
        }
        // Rotations R = W (P'W)⁻¹; coefficients in scaled units B = R Q'.
        let ptw = pl.transpose() * &w;
        let inv = crate::savgol::solve_dense(
            ptw.as_ref(),
            Mat::<f64>::identity(a_max, a_max).as_ref(),
            "PLS P'W",
        )?;
        let rot = &w * &inv;
        let b = &rot * ql.transpose();
        let coef = Mat::from_fn(p, q, |j, k| b[(j, k)] * y_std[k] / x_std[j]);
        // VIP.
        let ss: Vec<f64> = (0..a_max)
            .map(|a| {
                let tt: f64 = (0..n).map(|i| t[(i, a)].powi(2)).sum();
                let qq: f64 = (0..q).map(|j| ql[(j, a)].powi(2)).sum();
                tt * qq
            })
            .collect();
        let ss_total: f64 = ss.iter().sum();
        let vip = (0..p)
            .map(|j| {
                let s: f64 = (0..a_max)
                    .map(|a| {
                        let wn: f64 = (0..p).map(|k| w[(k, a)].powi(2)).sum::<f64>().sqrt();
                        ss[a] * (w[(j, a)] / wn).powi(2)
                    })
                    .sum();
                if ss_total > 0.0 {
                    (p as f64 * s / ss_total).sqrt()
                } else {
                    0.0
                }
            })
            .collect();
        Ok(Pls {
            x_mean,
            x_std,
            y_mean,
            weights: w,
            x_loadings: pl,
            y_loadings: ql,
            coef,
            vip,
        })
    }
}

/// A fitted PLS model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pls {
    /// X column means.
    pub x_mean: Vec<f64>,
    /// X column scales.
    pub x_std: Vec<f64>,
    /// Y column means (the intercept).
    pub y_mean: Vec<f64>,
    /// X weights `W` (p × A).
    #[serde(with = "crate::mat_serde")]
    pub weights: Mat<f64>,
    /// X loadings `P` (p × A).
    #[serde(with = "crate::mat_serde")]
    pub x_loadings: Mat<f64>,
    /// Y loadings `Q` (q × A).
    #[serde(with = "crate::mat_serde")]
    pub y_loadings: Mat<f64>,
    /// Coefficients in original units (p × q): `ŷ = ȳ + (x − x̄) B`.
    #[serde(with = "crate::mat_serde")]
    pub coef: Mat<f64>,
    /// Variable importance in projection, per X column.
    pub vip: Vec<f64>,
}

impl Pls {
    /// Predict one row.
    pub fn predict_row(&self, x: &[f64]) -> Vec<f64> {
        (0..self.coef.ncols())
            .map(|k| {
                self.y_mean[k]
                    + x.iter()
                        .enumerate()
                        .map(|(j, v)| (v - self.x_mean[j]) * self.coef[(j, k)])
                        .sum::<f64>()
            })
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    /// Linnerud data (scikit-learn `load_linnerud`): exercise (Chins, Situps, Jumps) and
    /// physiological (Weight, Waist, Pulse) measurements of 20 men (Tenenhaus 1998).
    fn linnerud() -> (Mat<f64>, Mat<f64>) {
        let ex = [
            [5., 162., 60.],
            [2., 110., 60.],
            [12., 101., 101.],
            [12., 105., 37.],
            [13., 155., 58.],
            [4., 101., 42.],
            [8., 101., 38.],
            [6., 125., 40.],
            [15., 200., 40.],
            [17., 251., 250.],
            [17., 120., 38.],
            [13., 210., 115.],
            [14., 215., 105.],
            [1., 50., 50.],
            [6., 70., 31.],
            [12., 210., 120.],
            [4., 60., 25.],
            [11., 230., 80.],
            [15., 225., 73.],
            [2., 110., 43.],
        ];
        let ph = [
            [191., 36., 50.],
            [189., 37., 52.],
            [193., 38., 58.],
            [162., 35., 62.],
            [189., 35., 46.],
            [182., 36., 56.],
            [211., 38., 56.],
            [167., 34., 60.],
            [176., 31., 74.],
            [154., 33., 56.],
            [169., 34., 50.],
            [166., 33., 52.],
            [154., 34., 64.],
            [247., 46., 50.],
            [193., 36., 46.],
            [202., 37., 62.],
            [176., 37., 54.],
            [157., 32., 52.],
            [156., 33., 54.],
            [138., 33., 68.],
        ];
        (
            Mat::from_fn(20, 3, |i, j| ex[i][j]),
            Mat::from_fn(20, 3, |i, j| ph[i][j]),
        )
    }

    #[test]
    fn full_rank_pls_equals_least_squares() {
        let (x, y) = linnerud();
        let pls = PlsParams::new(3).fit(x.as_ref(), y.as_ref()).unwrap();
        // OLS with intercept via normal equations on centred data.
        let xm: Vec<f64> = (0..3)
            .map(|j| (0..20).map(|i| x[(i, j)]).sum::<f64>() / 20.0)
            .collect();
        let ym: Vec<f64> = (0..3)
            .map(|j| (0..20).map(|i| y[(i, j)]).sum::<f64>() / 20.0)
            .collect();
        let xc = Mat::from_fn(20, 3, |i, j| x[(i, j)] - xm[j]);
        let yc = Mat::from_fn(20, 3, |i, j| y[(i, j)] - ym[j]);
        let xtx = xc.transpose() * &xc;
        let xty = xc.transpose() * &yc;
        let beta = crate::savgol::solve_dense(xtx.as_ref(), xty.as_ref(), "OLS").unwrap();
        for k in 0..3 {
            for j in 0..3 {
                assert!(
                    (beta[(j, k)] - pls.coef[(j, k)]).abs() < 1e-8 * (1.0 + beta[(j, k)].abs()),
                    "B[{j},{k}]"
                );
            }
        }
    }

    #[test]
    fn matches_scikit_learn_pls_regression_on_linnerud() {
        // Reference: scikit-learn 1.9.1, `PLSRegression(n_components=2).fit(X, Y)` on
        // `sklearn.datasets.load_linnerud()` (X = exercise, Y = physiological); values
        // printed by that call and copied here to 12 digits.
        let (x, y) = linnerud();
        let pls = PlsParams::new(2).fit(x.as_ref(), y.as_ref()).unwrap();
        let w = [
            [0.61330704149, -0.004436471055],
            [0.746971438967, -0.321720987845],
            [0.256686856358, 0.946824125012],
        ];
        let xl = [
            [0.614704160271, -0.245742777119],
            [0.656257550086, -0.143961826896],
            [0.517330592755, 1.006094165703],
        ];
        let yl = [
            [-0.324561843758, 0.298921831195],
            [-0.424396358569, 0.619705434167],
            [0.131431443505, -0.263489707161],
        ];
        // scikit-learn's coef_ is (n_targets × n_features): coef_[k][j] = B[j, k].
        let coef = [
            [-1.172221646516, -0.157940417362, 0.085969020664],
            [-0.222853976508, -0.032964559062, 0.027095581468],
            [0.172369171658, 0.027342646055, -0.027711972181],
        ];
        let tol = 1e-6;
        for j in 0..3 {
            for a in 0..2 {
                assert!((pls.weights[(j, a)] - w[j][a]).abs() < tol, "w[{j},{a}]");
                assert!(
                    (pls.x_loadings[(j, a)] - xl[j][a]).abs() < tol,
                    "p[{j},{a}]"
                );
                assert!(
                    (pls.y_loadings[(j, a)] - yl[j][a]).abs() < tol,
                    "q[{j},{a}]"
                );
            }
            for k in 0..3 {
                assert!((pls.coef[(j, k)] - coef[k][j]).abs() < tol, "B[{j},{k}]");
            }
        }
        let pred = pls.predict_row(&[5.0, 162.0, 60.0]);
        for (a, b) in pred
            .iter()
            .zip([180.332785548563, 35.570348709768, 56.068177027188])
        {
            assert!((a - b).abs() < 1e-6 * b);
        }
        assert!(pls.vip.iter().all(|v| v.is_finite() && *v > 0.0));
        // Σ_j VIP_j² = p (a property of the VIP definition).
        let s: f64 = pls.vip.iter().map(|v| v * v).sum();
        assert!((s - 3.0).abs() < 1e-10);
    }
}
