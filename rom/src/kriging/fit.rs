//! The fit of an [`OrdinaryKriging`] model: input scaling, the variogram (pooled over the
//! groups fitted together), the choice of the nugget ratio ([`NuggetRule`]), and the
//! factorised system; also the rebuild of a model from its saved [`KrigingParts`].

use faer::Mat;
use rayon::prelude::*;

use super::factor::{
    blocks_of, check_dense_size, correlation_of_rows, distinct_rows, replicated_of,
    uncorrelated_blocks, Correlation, Factor,
};
use super::loo::{LooShifts, Spectrum};
use super::low_rank::{self, basis_rows};
use super::variogram::{self, Fitted, Model};
use super::{
    loo_subset, Axis, InputScaler, KrigingParams, KrigingParts, NuggetRule, OrdinaryKriging, Solver,
};
#[cfg(doc)]
use super::{MAX_JITTER_RATIO, MIN_NUGGET_RATIO};
use crate::error::{Result, RomError};

impl OrdinaryKriging {
    /// Fit to raw inputs `x` (`n × d`, row-major) and outputs `ys` (each of length `n`): fit
    /// the input scaling, the pooled variogram (outputs divided by their standard
    /// deviations), choose the nugget ratio ([`NuggetRule`]), then factor `K`. The outputs
    /// are taken as unsmoothed (plain leave-one-out residuals).
    pub fn fit(x: &[f64], d: usize, ys: &[Vec<f64>], p: &KrigingParams) -> Result<OrdinaryKriging> {
        let mut v = Self::fit_groups(x, d, &[(ys, None)], p)?;
        v.pop().ok_or(RomError::InvalidParameter {
            name: "kriging outputs",
            msg: "no group fitted".into(),
        })
    }

    /// One model per group of outputs over the same inputs `x` (each group: its outputs and
    /// their leave-one-out shifts, if smoothed).
    ///
    /// With [`NuggetRule::Variogram`] every group gets its own least-squares variogram fit,
    /// as [`fit`](Self::fit). With [`NuggetRule::LeaveOneOut`] the groups share one
    /// correlation model, family and ranges fitted by least squares to the semivariogram
    /// pooled over the (variance-normalised) outputs of all groups, and each group gets
    /// its own nugget ratio, the minimiser of its leave-one-out error
    /// ([`loo`](super::loo)). One eigendecomposition of the shared correlation matrix then
    /// serves every group: the velocity components' correlation ranges fitted apart differ
    /// by a few per cent (full blender subsample: rpm ranges 0.100–0.107), while a
    /// decomposition per group would triple the cost of the fit.
    pub fn fit_groups(
        x: &[f64],
        d: usize,
        groups: &[(&[Vec<f64>], Option<&LooShifts>)],
        p: &KrigingParams,
    ) -> Result<Vec<OrdinaryKriging>> {
        if d == 0 || x.len() % d != 0 {
            return Err(RomError::InvalidParameter {
                name: "kriging inputs",
                msg: format!("{} values do not split into rows of {d}", x.len()),
            });
        }
        let n = x.len() / d;
        if n < 2 {
            return Err(RomError::TooFewSamples {
                what: "Kriging",
                needed: 2,
                found: n,
            });
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(RomError::NonFinite {
                what: "Kriging inputs",
                index: i,
            });
        }
        for y in groups.iter().flat_map(|g| g.0.iter()) {
            if y.len() != n {
                return Err(RomError::DimensionMismatch {
                    what: "Kriging outputs",
                    expected: n,
                    found: y.len(),
                });
            }
            if let Some(i) = y.iter().position(|v| !v.is_finite()) {
                return Err(RomError::NonFinite {
                    what: "Kriging outputs",
                    index: i,
                });
            }
        }
        let scaler = InputScaler::fit(x, d);
        let mut xs = x.to_vec();
        for row in xs.chunks_exact_mut(d) {
            scaler.apply(row);
        }
        let normalised: Vec<Vec<Vec<f64>>> = groups
            .iter()
            .map(|(ys, _)| {
                ys.iter()
                    .filter_map(|y| {
                        let m = y.iter().sum::<f64>() / n as f64;
                        let v = y.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n as f64;
                        (v > 1e-300).then(|| y.iter().map(|yi| (yi - m) / v.sqrt()).collect())
                    })
                    .collect()
            })
            .collect();
        let least_squares = |outputs: &[Vec<f64>]| -> Option<Fitted> {
            let emp = variogram::empirical(&xs, d, outputs, &p.empirical);
            variogram::fit(&emp, &p.models)
        };
        // Flat variogram (constant outputs, or no distinct inputs): a documented fallback
        // correlation; the outputs' ML sills come out zero or the nugget dominates.
        let flat = |constant: bool| Fitted {
            model: Model::Gaussian,
            ranges: vec![0.2; d],
            nugget: if constant { 0.0 } else { 1.0 },
            sill: 1.0,
            wsse: 0.0,
        };
        // One group's model; `corr`: the exact correlation at `vg`'s ranges when the caller
        // has it (shared by the groups of one correlation), else worked out here.
        let build = |ys: &[Vec<f64>], mut vg: Fitted, sills, corr: Option<&Correlation>| {
            if p.zero_nugget {
                vg.nugget = 0.0;
            }
            let basis = match corr {
                Some(_) => None,
                None => low_rank_basis(&xs, d, &vg, p.solver),
            };
            let (x, train_x) = match basis {
                None => (xs.clone(), None),
                Some(rows) => (
                    rows.iter()
                        .flat_map(|&r| xs[r * d..(r + 1) * d].iter().copied())
                        .collect(),
                    Some(xs.clone()),
                ),
            };
            Self::assemble_with(
                KrigingParts {
                    dims: d,
                    scaler: scaler.clone(),
                    x,
                    y: ys.to_vec(),
                    train_x,
                    nugget_ratio: vg.nugget_ratio().max(p.min_nugget_ratio),
                    variogram: vg,
                    solution: None,
                    outputs_read: true,
                },
                sills,
                corr,
            )
        };
        let shared = match p.nugget {
            NuggetRule::LeaveOneOut if !p.zero_nugget => {
                let pooled: Vec<Vec<f64>> = normalised.iter().flatten().cloned().collect();
                least_squares(&pooled).filter(|f| f.sill > 0.0)
            }
            _ => None,
        };
        let Some(shared) = shared else {
            // Every group on its own least-squares fit.
            return groups
                .par_iter()
                .zip(normalised.par_iter())
                .map(|((ys, _), nz)| {
                    let vg = match (nz.is_empty(), least_squares(nz)) {
                        (false, Some(f)) if f.sill > 0.0 => f,
                        _ => flat(nz.is_empty()),
                    };
                    build(ys, vg, None, None)
                })
                .collect();
        };
        let subset = loo_subset(n, p.loo_max_samples);
        let loo_rows: Vec<usize> = subset.clone().unwrap_or_else(|| (0..n).collect());
        let spectrum = Spectrum::new(&correlation_of_rows(&xs, d, &shared, &loo_rows, 0.0))?;
        // Each group's nugget ratio and calibrated sills (`None`: a constant group).
        let chosen: Vec<Option<(Fitted, Option<Vec<f64>>)>> = groups
            .par_iter()
            .zip(normalised.par_iter())
            .map(|((ys, shifts), nz)| {
                if nz.is_empty() {
                    return Ok(None);
                }
                let mut vg = shared.clone();
                let choose = |ys: &[Vec<f64>], shifts: Option<&LooShifts>| -> Result<_> {
                    let crit = spectrum.criterion(ys, shifts)?;
                    let (eta, cv) = crit.best();
                    Ok(if cv.is_finite() {
                        crit.calibrated_sills(eta).map(|sills| (eta, sills))
                    } else {
                        None
                    })
                };
                let chosen = match &subset {
                    None => choose(ys, *shifts)?,
                    Some(rows) => {
                        let sub: Vec<Vec<f64>> = ys
                            .iter()
                            .map(|y| rows.iter().map(|&r| y[r]).collect())
                            .collect();
                        let sh = shifts.map(|s| s.restrict(rows, n));
                        choose(&sub, sh.as_ref())?
                    }
                };
                let mut sills = None;
                if let Some((eta, calibrated)) = chosen {
                    vg.nugget = eta * vg.sill;
                    sills = Some(calibrated);
                }
                Ok(Some((vg, sills)))
            })
            .collect::<Result<_>>()?;
        let Some(rows) = low_rank_basis(&xs, d, &shared, p.solver) else {
            // Exact: the correlation is built once for every group of it.
            let corr = if chosen.iter().any(Option::is_some) {
                Some(correlation(&axes_of(&xs, d), &xs, d, &shared)?)
            } else {
                None
            };
            return groups
                .par_iter()
                .zip(chosen)
                .map(|((ys, _), c)| match c {
                    None => build(ys, flat(true), None, None),
                    Some((vg, sills)) => build(ys, vg, sills, corr.as_ref()),
                })
                .collect();
        };
        // Low-rank: the groups share the correlation and the basis, so the sums over the
        // training rows are made once for all of them (`low_rank::fit_many`).
        let xb: Vec<f64> = rows
            .iter()
            .flat_map(|&r| xs[r * d..(r + 1) * d].iter().copied())
            .collect();
        let refs: Vec<Vec<&[f64]>> = groups
            .iter()
            .map(|(ys, _)| ys.iter().map(Vec::as_slice).collect())
            .collect();
        let jobs: Vec<(f64, &[&[f64]])> = chosen
            .iter()
            .zip(&refs)
            .filter_map(|(c, r)| {
                c.as_ref()
                    .map(|(vg, _)| (vg.nugget_ratio().max(p.min_nugget_ratio), r.as_slice()))
            })
            .collect();
        let mut fits = low_rank::fit_many(&xs, &xb, d, &shared, &jobs)?.into_iter();
        groups
            .iter()
            .zip(chosen)
            .map(|((ys, _), c)| match c {
                None => build(ys, flat(true), None, None),
                Some((vg, sills)) => {
                    let lr = fits.next().ok_or(RomError::InvalidParameter {
                        name: "kriging outputs",
                        msg: "low-rank groups out of step".into(),
                    })?;
                    Ok(Self::from_low_rank(
                        KrigingParts {
                            dims: d,
                            scaler: scaler.clone(),
                            x: xb.clone(),
                            y: ys.to_vec(),
                            train_x: Some(xs.clone()),
                            nugget_ratio: lr.eta,
                            variogram: vg,
                            solution: None,
                            outputs_read: true,
                        },
                        lr,
                        sills,
                    ))
                }
            })
            .collect()
    }

    /// The model of a fitted low-rank system (its parts: basis `x`, training `train_x`).
    fn from_low_rank(
        parts: KrigingParts,
        lr: low_rank::LowRankFit,
        calibrated: Option<Vec<f64>>,
    ) -> OrdinaryKriging {
        let sill = match calibrated {
            Some(c) if c.len() == lr.ml_sill.len() => c.iter().map(|v| v.max(0.0)).collect(),
            _ => lr.ml_sill,
        };
        OrdinaryKriging {
            dims: parts.dims,
            scaler: parts.scaler,
            x: parts.x,
            y: parts.y,
            outputs_read: true,
            train_x: parts.train_x,
            variogram: parts.variogram,
            nugget_ratio: lr.eta,
            factor: std::sync::OnceLock::from(Factor::LowRank(lr.factor)),
            k1: lr.k1,
            one_k_one: lr.one_k_one,
            alpha: lr.alpha,
            mean: lr.mean,
            sill,
            axes: std::sync::OnceLock::new(),
            lines: std::sync::OnceLock::new(),
        }
    }

    /// Rebuild from saved parts: with a saved solution, without factorising `K`.
    pub fn assemble(parts: KrigingParts) -> Result<OrdinaryKriging> {
        Self::assemble_with(parts, None, None)
    }

    /// [`assemble`](Self::assemble) from parts whose training outputs were not read (each
    /// output an empty vector, `crate::blob::stream_scope_without_lists`): the model
    /// predicts from its saved solution, which it needs, and its parts cannot be assembled
    /// again ([`OrdinaryKriging::has_outputs`] is false).
    pub fn assemble_without_outputs(mut parts: KrigingParts) -> Result<OrdinaryKriging> {
        if parts.solution.is_none() {
            return Err(RomError::InvalidParameter {
                name: "Kriging parts",
                msg: "a model without its saved solution needs its training outputs".into(),
            });
        }
        // `assemble_with` checks that every output is empty.
        parts.outputs_read = false;
        Self::assemble_with(parts, None, None)
    }

    /// [`assemble`](Self::assemble), given the outputs' sills when they were calibrated by
    /// leave-one-out ([`loo::LooCriterion::calibrated_sills`]; otherwise the
    /// maximum-likelihood sills), and the exact correlation at the parts' inputs when it is
    /// at hand ([`correlation`]; otherwise it is built here).
    fn assemble_with(
        parts: KrigingParts,
        calibrated: Option<Vec<f64>>,
        corr: Option<&Correlation>,
    ) -> Result<OrdinaryKriging> {
        let KrigingParts {
            dims,
            scaler,
            x,
            y,
            train_x,
            variogram,
            nugget_ratio,
            solution,
            outputs_read,
        } = parts;
        let n = x.len() / dims.max(1);
        let n_train = train_x.as_ref().map_or(n, |t| t.len() / dims.max(1));
        let expected = if outputs_read { n_train } else { 0 };
        if let Some(i) = y.iter().position(|v| v.len() != expected) {
            return Err(RomError::DimensionMismatch {
                what: "Kriging outputs",
                expected,
                found: y[i].len(),
            });
        }
        if let Some(sol) = solution {
            let n_out = y.len();
            if sol.k1.len() != n
                || sol.alpha.len() != n * n_out
                || sol.mean.len() != n_out
                || sol.sill.len() != n_out
            {
                return Err(RomError::DimensionMismatch {
                    what: "saved Kriging solution",
                    expected: n * n_out,
                    found: sol.alpha.len(),
                });
            }
            return Ok(OrdinaryKriging {
                dims,
                scaler,
                x,
                y,
                outputs_read,
                train_x,
                variogram,
                nugget_ratio,
                factor: std::sync::OnceLock::new(),
                k1: sol.k1,
                one_k_one: sol.one_k_one,
                alpha: sol.alpha,
                mean: sol.mean,
                sill: sol.sill,
                axes: std::sync::OnceLock::new(),
                lines: std::sync::OnceLock::new(),
            });
        }
        if let Some(tx) = train_x {
            let lr = low_rank::fit(&tx, &x, dims, &variogram, nugget_ratio, &y)?;
            let parts = KrigingParts {
                dims,
                scaler,
                x,
                y,
                train_x: Some(tx),
                variogram,
                nugget_ratio,
                solution: None,
                outputs_read: true,
            };
            return Ok(Self::from_low_rank(parts, lr, calibrated));
        }
        let axes = axes_of(&x, dims);
        let (fac, eta) = match corr {
            Some(c) => c.factor(nugget_ratio)?,
            None => factor(&axes, &x, dims, &variogram, nugget_ratio)?,
        };
        let ones = Mat::from_fn(n, 1, |_, _| 1.0);
        let k1m = fac.solve(&ones);
        let k1: Vec<f64> = (0..n).map(|i| k1m[(i, 0)]).collect();
        let one_k_one: f64 = k1.iter().sum();
        if !(one_k_one.is_finite() && one_k_one > 0.0) {
            return Err(RomError::Singular {
                what: "Kriging covariance",
                msg: format!("1'K⁻¹1 = {one_k_one}"),
            });
        }
        let n_out = y.len();
        let fmat = Mat::from_fn(n, n_out, |i, s| y[s][i]);
        let kf = fac.solve(&fmat);
        let mut alpha = vec![0.0; n * n_out];
        // α is stored output-major (`alpha[s·N + i]`) so that a prediction is one dot
        // product per output.
        let mut mean = vec![0.0; n_out];
        let mut sill = vec![0.0; n_out];
        for s in 0..n_out {
            let mu = (0..n).map(|i| kf[(i, s)]).sum::<f64>() / one_k_one;
            mean[s] = mu;
            let mut quad = 0.0;
            for i in 0..n {
                let a = kf[(i, s)] - mu * k1[i];
                alpha[s * n + i] = a;
                quad += (y[s][i] - mu) * a;
            }
            sill[s] = match calibrated.as_deref().map(|c| c.get(s)) {
                Some(Some(&c)) => c.max(0.0),
                _ => (quad / n as f64).max(0.0),
            };
            if !(mu.is_finite() && quad.is_finite()) {
                return Err(RomError::Singular {
                    what: "Kriging weights",
                    msg: "non-finite solution".into(),
                });
            }
        }
        Ok(OrdinaryKriging {
            dims,
            scaler,
            x,
            y,
            outputs_read: true,
            train_x: None,
            variogram,
            nugget_ratio: eta,
            factor: std::sync::OnceLock::from(fac),
            k1,
            one_k_one,
            alpha,
            mean,
            sill,
            axes: std::sync::OnceLock::from(axes),
            lines: std::sync::OnceLock::new(),
        })
    }
}

/// The distinct values of every input dimension of the scaled inputs `x` (`n × dims`).
pub(super) fn axes_of(x: &[f64], dims: usize) -> Vec<Axis> {
    let n = x.len() / dims.max(1);
    (0..dims)
        .map(|k| {
            let mut values: Vec<f64> = (0..n).map(|i| x[i * dims + k]).collect();
            values.sort_by(f64::total_cmp);
            values.dedup_by(|a, b| (*a - *b).abs() <= 0.0);
            let index = (0..n)
                .map(|i| values.partition_point(|v| *v < x[i * dims + k]) as u32)
                .collect();
            Axis { values, index }
        })
        .collect()
}

/// The lower triangle of `ρ(x_i − x_j) + η δ_ij` for the `n` training points (zeros
/// above), from per-axis tables of `ρ_m` between distinct values: `Σ_d n_d² / 2` kernel
/// evaluations instead of `N² d`.
fn correlation_matrix(axes: &[Axis], variogram: &Fitted, n: usize, eta: f64) -> Mat<f64> {
    let tables: Vec<Vec<f64>> = axes
        .iter()
        .enumerate()
        .map(|(k, ax)| {
            let m = ax.values.len();
            let a = variogram.ranges[k];
            let mut t = vec![0.0; m * m];
            for p in 0..m {
                t[p * m + p] = variogram.model.rho(0.0);
                for q in 0..p {
                    let v = variogram.model.rho((ax.values[p] - ax.values[q]).abs() / a);
                    t[p * m + q] = v;
                    t[q * m + p] = v;
                }
            }
            t
        })
        .collect();
    // The lower triangle only (what the Cholesky and eigen solvers read).
    let mut out = Mat::<f64>::zeros(n, n);
    for j in 0..n {
        for i in j..n {
            let mut r = 1.0;
            for (ax, tab) in axes.iter().zip(&tables) {
                let m = ax.values.len();
                r *= tab[ax.index[i] as usize * m + ax.index[j] as usize];
            }
            out[(i, j)] = if i == j { r + eta } else { r };
        }
    }
    out
}

/// The rows of a low-rank basis for the scaled inputs `x` (`n × d`) under `solver`, or
/// `None` for the exact solve (see [`Solver`]).
///
/// The exact solve is kept while the largest dense factor that [`correlation`] would build
/// has at most `max_exact` rows: the largest uncorrelated block where the correlation
/// splits the samples, otherwise the distinct inputs (samples that repeat an input share
/// one row of the factor, module `factor`).
fn low_rank_basis(x: &[f64], d: usize, vg: &Fitted, solver: Solver) -> Option<Vec<usize>> {
    let Solver::Auto { max_exact, rank } = solver else {
        return None;
    };
    let n = x.len() / d;
    if n <= max_exact || rank >= n {
        return None;
    }
    let blocks = uncorrelated_blocks(x, d, vg);
    let largest = if blocks.len() >= 2 {
        blocks.iter().map(Vec::len).max().unwrap_or(0)
    } else {
        distinct_rows(x, d).1.len()
    };
    (largest > max_exact).then(|| basis_rows(x, d, rank))
}

/// The correlation of an exact `K = ρ + η I` at the scaled inputs `x` (`n × dims`,
/// distinct values `axes`): by blocks where the correlation splits the samples, through the
/// distinct inputs where samples repeat one (module `factor`), otherwise dense.
pub(super) fn correlation(
    axes: &[Axis],
    x: &[f64],
    dims: usize,
    variogram: &Fitted,
) -> Result<Correlation> {
    if let Some(c) = blocks_of(x, dims, variogram)? {
        return Ok(c);
    }
    if let Some(c) = replicated_of(x, dims, variogram)? {
        return Ok(c);
    }
    let n = x.len() / dims.max(1);
    check_dense_size(n, "correlated samples")?;
    // Per-axis tables where the inputs have few distinct values (the DEM's levels and
    // sample times), direct evaluation otherwise.
    let table_work: usize = axes.iter().map(|a| a.values.len().pow(2)).sum();
    Ok(Correlation::Dense(if table_work <= n * n {
        correlation_matrix(axes, variogram, n, 0.0)
    } else {
        correlation_of_rows(x, dims, variogram, &(0..n).collect::<Vec<_>>(), 0.0)
    }))
}

/// The exact factor at `nugget_ratio` ([`correlation`], then [`Correlation::factor`]).
pub(super) fn factor(
    axes: &[Axis],
    x: &[f64],
    dims: usize,
    variogram: &Fitted,
    nugget_ratio: f64,
) -> Result<(Factor, f64)> {
    correlation(axes, x, dims, variogram)?.factor(nugget_ratio)
}
