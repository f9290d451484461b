use rand::{Rng, SeedableRng};

use super::variogram::Model;
use super::*;

fn design(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let x: Vec<f64> = (0..2 * n).map(|_| rng.gen_range(0.0..1.0)).collect();
    let y = x
        .chunks(2)
        .map(|p| (3.0 * p[0]).sin() + p[1] * p[1])
        .collect();
    (x, y)
}

#[test]
fn a_model_rebuilt_from_its_saved_solution_predicts_the_same_without_refactoring() {
    let (x, y) = design(60, 3);
    let ok = OrdinaryKriging::fit(&x, 2, &[y.clone(), y], &KrigingParams::default()).unwrap();
    let saved = ok.parts();
    let loaded = OrdinaryKriging::assemble(saved.clone()).unwrap();
    assert!(loaded.factor.get().is_none(), "no factorisation on load");
    let refactored = OrdinaryKriging::assemble(KrigingParts {
        solution: None,
        outputs_read: true,
        ..saved
    })
    .unwrap();
    let mut ws = Workspace::default();
    for q in [[0.3, 0.7], [1.5, -0.2], [0.05, 0.95]] {
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        ok.predict_into(&q, &mut ws, &mut a);
        loaded.predict_into(&q, &mut ws, &mut b);
        // Bit-identical: the saved solution is the fitted one.
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
        let (fa, va) = ok.predict_with_variance(&q);
        let (fb, vb) = loaded.predict_with_variance(&q);
        let (fc, vc) = refactored.predict_with_variance(&q);
        assert!(fa.iter().zip(&fb).all(|(x, y)| x.to_bits() == y.to_bits()));
        for k in 0..2 {
            assert!((va[k] - vb[k]).abs() <= 1e-12 * va[k].abs().max(1e-300));
            assert!((fa[k] - fc[k]).abs() <= 1e-10 * fa[k].abs().max(1.0));
            // Refactored from the parts alone, the sills are the likelihood's rather than
            // the leave-one-out calibrated ones: the variances agree per unit sill.
            let (ua, uc) = (va[k] / ok.sills()[k], vc[k] / refactored.sills()[k]);
            assert!((ua - uc).abs() <= 1e-10 * ua.abs().max(1e-12));
        }
    }
    assert!(
        loaded.factor.get().is_some(),
        "factored on the first variance query"
    );
}

#[test]
fn weights_sum_to_one_and_satisfy_the_bordered_system() {
    let (x, y) = design(40, 1);
    let ok = OrdinaryKriging::fit(&x, 2, &[y], &KrigingParams::default()).unwrap();
    for q in [[0.3, 0.7], [1.5, -0.2], [0.0, 0.0]] {
        let (w, lambda) = ok.weights(&q);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-10);
        assert!(lambda.is_finite());
    }
}

#[test]
fn zero_nugget_interpolates_data_with_zero_variance_growing_away() {
    let (x, y) = design(30, 2);
    // Exponential model: well conditioned, so the 1e-8 jitter floor leaves the data
    // reproduced to ~1e-8 (a Gaussian model with long ranges has eigenvalues below the
    // floor, which then smooths).
    let p = KrigingParams {
        zero_nugget: true,
        models: vec![Model::Exponential],
        ..Default::default()
    };
    let ok = OrdinaryKriging::fit(&x, 2, std::slice::from_ref(&y), &p).unwrap();
    let scale = y.iter().map(|v| v.abs()).fold(0.0, f64::max);
    for (i, yi) in y.iter().enumerate() {
        let (f, v) = ok.predict_with_variance(&x[2 * i..2 * i + 2]);
        assert!(
            (f[0] - yi).abs() < 1e-5 * scale,
            "point {i}: {} vs {yi}",
            f[0]
        );
        assert!(v[0] < 1e-6 * ok.sills()[0], "variance at data {}", v[0]);
    }
    // Variance grows moving away from a data point.
    let p0 = [x[0], x[1]];
    let mut last = -1.0;
    for step in [0.0, 0.02, 0.05, 0.1, 0.3, 1.0, 3.0] {
        let (_, v) = ok.predict_with_variance(&[p0[0] + step, p0[1]]);
        assert!(v[0] >= last - 1e-12, "variance must not fall moving away");
        last = v[0];
    }
    assert!(last > 0.5 * ok.sills()[0]);
}

#[test]
fn params_without_a_nugget_rule_read_as_the_variogram_rule() {
    // Model files written before the rule existed carry no `nugget` field.
    let mut v = serde_json::to_value(KrigingParams::default()).unwrap();
    v.as_object_mut().unwrap().remove("nugget");
    let p: KrigingParams = serde_json::from_value(v).unwrap();
    assert_eq!(p.nugget, NuggetRule::Variogram);
    assert_eq!(KrigingParams::default().nugget, NuggetRule::LeaveOneOut);
}

#[test]
fn leave_one_out_nugget_is_small_for_smooth_data_and_large_for_noise() {
    // A smooth function is best interpolated (η → 0); independent noise is best
    // predicted by its mean (η → ∞, the top of the search).
    let (smooth, noise) = nugget_ratios(80, 9, &KrigingParams::default());
    assert!(smooth < 1e-2, "smooth: η = {smooth}");
    assert!(noise > 1.0, "noise: η = {noise}");
}

/// The fitted nugget ratios of the smooth [`design`] of `n` samples and of independent
/// uniform noise (seed `noise_seed`) on the same inputs; checks that every sample is
/// kept in the fit.
fn nugget_ratios(n: usize, noise_seed: u64, p: &KrigingParams) -> (f64, f64) {
    let (x, y) = design(n, 5);
    let smooth = OrdinaryKriging::fit(&x, 2, &[y], p).unwrap();
    assert_eq!(smooth.n_samples(), n);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(noise_seed);
    let noise: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let noisy = OrdinaryKriging::fit(&x, 2, &[noise], p).unwrap();
    (smooth.nugget_ratio(), noisy.nugget_ratio())
}

#[test]
fn loo_subset_strides_evenly_and_only_past_the_limit() {
    assert_eq!(loo_subset(10, 10), None);
    assert_eq!(loo_subset(10, 4), Some(vec![0, 3, 6, 9]));
    assert_eq!(loo_subset(9, 4), Some(vec![0, 3, 6]));
    // The floor of three rows.
    assert_eq!(loo_subset(5, 0), Some(vec![0, 2, 4]));
}

#[test]
fn subsampled_leave_one_out_still_separates_smooth_data_from_noise() {
    let p = KrigingParams {
        loo_max_samples: 60,
        ..KrigingParams::default()
    };
    let (smooth, noise) = nugget_ratios(240, 19, &p);
    assert!(smooth < 1e-2, "smooth: η = {smooth}");
    // Noise: the nugget at least equals the sill (here the least-squares fit is a pure
    // nugget, and the flat fallback's ratio is 1).
    assert!(noise >= 1.0, "noise: η = {noise}");
}

#[test]
fn groups_share_the_correlation_and_get_their_own_nugget() {
    let (x, y) = design(60, 6);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10);
    let noisy: Vec<f64> = y.iter().map(|v| v + rng.gen_range(-0.5..0.5)).collect();
    let a = [y];
    let b = [noisy];
    let fits = OrdinaryKriging::fit_groups(
        &x,
        2,
        &[(&a[..], None), (&b[..], None)],
        &KrigingParams::default(),
    )
    .unwrap();
    assert_eq!(fits[0].variogram().ranges, fits[1].variogram().ranges);
    assert_eq!(fits[0].variogram().model, fits[1].variogram().model);
    assert!(fits[0].nugget_ratio() < fits[1].nugget_ratio());
}

#[test]
fn constant_output_predicts_its_mean_with_zero_variance() {
    let (x, _) = design(20, 3);
    let ok = OrdinaryKriging::fit(&x, 2, &[vec![4.2; 20]], &KrigingParams::default()).unwrap();
    let (f, v) = ok.predict_with_variance(&[0.4, 0.4]);
    assert!((f[0] - 4.2).abs() < 1e-9 && v[0].abs() < 1e-12);
}

#[test]
fn duplicate_inputs_with_conflicting_outputs_are_absorbed_by_the_nugget() {
    // Two identical points with different values: K singular without a nugget.
    let mut x = vec![0.1, 0.1, 0.1, 0.1];
    let mut y = vec![1.0, 2.0];
    for i in 0..10 {
        x.extend([0.1 * i as f64, 0.05 * i as f64]);
        y.push(i as f64 * 0.1);
    }
    let ok = OrdinaryKriging::fit(
        &x,
        2,
        &[y],
        &KrigingParams {
            zero_nugget: true,
            ..Default::default()
        },
    )
    .unwrap();
    let (f, v) = ok.predict_with_variance(&[0.1, 0.1]);
    assert!(f[0].is_finite() && v[0].is_finite());
}

#[test]
fn refuses_non_finite_and_too_few() {
    assert!(OrdinaryKriging::fit(
        &[0.0, f64::NAN],
        1,
        &[vec![1.0, 2.0]],
        &KrigingParams::default()
    )
    .is_err());
    assert!(OrdinaryKriging::fit(&[0.0], 1, &[vec![1.0]], &KrigingParams::default()).is_err());
    assert!(OrdinaryKriging::fit(&[0.0, 1.0], 1, &[vec![1.0]], &KrigingParams::default()).is_err());
}

#[test]
fn predict_into_matches_direct_weighted_sum() {
    // Eq. 1: f̂ = Σ w_i f_i, computed through the weights, equals the dual form.
    let (x, y) = design(25, 4);
    let ok =
        OrdinaryKriging::fit(&x, 2, std::slice::from_ref(&y), &KrigingParams::default()).unwrap();
    let q = [0.37, 0.61];
    let (w, _) = ok.weights(&q);
    let direct: f64 = w.iter().zip(&y).map(|(a, b)| a * b).sum();
    let mut out = [0.0];
    ok.predict_into(&q, &mut Workspace::default(), &mut out);
    assert!((direct - out[0]).abs() < 1e-9 * (1.0 + direct.abs()));
}

/// Inputs on segments as the DEM gives them: `(prev rpm, rpm, t)` with `t` every 0.1 s, and
/// with `transport` the relaxed form `(rpm, (prev − rpm) w, w)`, two dimensions moving.
fn segment_design(transport: bool) -> (Vec<f64>, Vec<f64>, usize) {
    let segs = [
        (250.0, 175.0, 40),
        (175.0, 45.0, 60),
        (45.0, 201.0, 30),
        (250.0, 175.0, 25),
    ];
    let mut x = Vec::new();
    let mut y = Vec::new();
    for &(prev, rpm, n) in &segs {
        for k in 0..n {
            let t = 0.1 * k as f64;
            let w = ((-t / 1.5f64).exp() - (-3.0f64).exp()).max(0.0);
            let row = if transport {
                [rpm, (prev - rpm) * w, w]
            } else {
                [prev, rpm, t]
            };
            x.extend_from_slice(&row);
            y.push((rpm / 80.0).sin() + 0.3 * (prev / 100.0) * (-t).exp() + 0.05 * (7.0 * t).cos());
        }
    }
    // The fourth segment repeats the first one's (prev, rpm): one line, not two.
    (x, y, segs.len() - 1)
}

fn with_variogram(x: &[f64], y: &[f64], model: Model, ranges: Vec<f64>) -> OrdinaryKriging {
    let scaler = InputScaler::fit(x, 3);
    let mut xs = x.to_vec();
    for row in xs.chunks_exact_mut(3) {
        scaler.apply(row);
    }
    OrdinaryKriging::assemble(KrigingParts {
        dims: 3,
        scaler,
        x: xs,
        y: vec![y.to_vec(), y.iter().map(|v| v * v - 0.5).collect()],
        train_x: None,
        variogram: variogram::Fitted {
            model,
            ranges,
            nugget: 0.0,
            sill: 1.0,
            wsse: 0.0,
        },
        nugget_ratio: 1e-3,
        solution: None,
        outputs_read: true,
    })
    .unwrap()
}

/// The line sums of both outputs at `q` equal the direct sum to `1e-9` of the output's
/// standard deviation.
fn assert_line_sum_is_direct(ok: &OrdinaryKriging, q: &[f64], ws: &mut Workspace, what: &str) {
    let (mut fast, mut direct) = ([0.0; 2], [0.0; 2]);
    ok.predict_into(q, ws, &mut fast);
    ok.predict_direct(q, ws, &mut direct);
    for o in 0..2 {
        let scale = ok.sills()[o].sqrt().max(1e-12);
        assert!(
            (fast[o] - direct[o]).abs() <= 1e-9 * scale,
            "{what}: {} vs {}",
            fast[o],
            direct[o]
        );
    }
}

#[test]
fn line_sums_equal_the_direct_sum_for_both_families_and_any_range() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for transport in [false, true] {
        let (x, y, lines) = segment_design(transport);
        let lo: Vec<f64> = (0..3)
            .map(|k| {
                x.iter()
                    .skip(k)
                    .step_by(3)
                    .copied()
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let hi: Vec<f64> = (0..3)
            .map(|k| {
                x.iter()
                    .skip(k)
                    .step_by(3)
                    .copied()
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .collect();
        for model in [Model::Spherical, Model::Exponential] {
            // Ranges beyond the span (no breakpoint inside) and short ones (compact support
            // of the spherical family cuts every line).
            for ranges in [
                vec![1.7, 0.8, 8.0],
                vec![0.3, 0.25, 0.2],
                vec![2.0, 0.35, 0.6],
            ] {
                let ok = with_variogram(&x, &y, model, ranges.clone());
                assert_eq!(
                    ok.n_lines(),
                    Some(lines),
                    "{model:?} {ranges:?} transport {transport}"
                );
                let mut ws = Workspace::default();
                let (mut fast, mut direct) = ([0.0; 2], [0.0; 2]);
                for _ in 0..300 {
                    // Inside the data and up to 20 % beyond it on every side.
                    let q: Vec<f64> = (0..3)
                        .map(|k| lo[k] + (hi[k] - lo[k]) * rng.gen_range(-0.2..1.2))
                        .collect();
                    let what = format!("{model:?} {ranges:?} transport {transport}");
                    assert_line_sum_is_direct(&ok, &q, &mut ws, &what);
                }
                // At a training point too (the root of every moving dimension is a sample).
                let q = &x[3 * 17..3 * 18];
                ok.predict_into(q, &mut ws, &mut fast);
                ok.predict_direct(q, &mut ws, &mut direct);
                assert!((fast[0] - direct[0]).abs() <= 1e-9 * ok.sills()[0].sqrt().max(1e-12));
            }
        }
    }
}

#[test]
fn replicated_inputs_enter_the_line_sums_once_and_give_the_direct_sum() {
    // Every transport input three times over (as binning the relaxation weight replicates
    // rows), in an order that interleaves the copies.
    let (x1, y1, lines) = segment_design(true);
    let n1 = y1.len();
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for copy in 0..3 {
        for i in 0..n1 {
            let j = (i + copy * 7) % n1;
            x.extend_from_slice(&x1[3 * j..3 * j + 3]);
            y.push(y1[j] + 0.01 * copy as f64);
        }
    }
    let mut distinct: Vec<[u64; 3]> = x1
        .chunks_exact(3)
        .map(|r| [r[0].to_bits(), r[1].to_bits(), r[2].to_bits()])
        .collect();
    distinct.sort_unstable();
    distinct.dedup();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    for model in [Model::Spherical, Model::Exponential] {
        let ok = with_variogram(&x, &y, model, vec![2.0, 0.35, 0.6]);
        assert_eq!(ok.n_lines(), Some(lines), "{model:?}");
        assert_eq!(ok.n_line_points(), Some(distinct.len()), "{model:?}");
        assert!(distinct.len() < n1, "the design itself repeats points");
        let mut ws = Workspace::default();
        for _ in 0..200 {
            let i = rng.gen_range(0..n1);
            let j = rng.gen_range(0..n1);
            let a = rng.gen_range(-0.2..1.2);
            let q: Vec<f64> = (0..3)
                .map(|k| x1[3 * i + k] + a * (x1[3 * j + k] - x1[3 * i + k]))
                .collect();
            assert_line_sum_is_direct(&ok, &q, &mut ws, &format!("{model:?}"));
        }
    }
}

#[test]
fn scattered_inputs_and_the_gaussian_family_keep_the_direct_sum() {
    let (x, y) = design(200, 5);
    let ok = OrdinaryKriging::fit(&x, 2, &[y], &KrigingParams::default()).unwrap();
    assert_eq!(ok.n_lines(), None, "random points lie on no few lines");
    let (x, y, _) = segment_design(false);
    let ok = with_variogram(&x, &y, Model::Gaussian, vec![1.0, 1.0, 1.0]);
    assert_eq!(ok.n_lines(), None, "no prefix form for the Gaussian family");
}

/// The estimate and the unit-sill variance at the scaled query `q` from the bordered system
/// of Eq. 4 written out and solved by LU: the reference the factorisations are held to.
fn bordered_reference(
    xs: &[f64],
    d: usize,
    vg: &variogram::Fitted,
    eta: f64,
    y: &[f64],
    q: &[f64],
) -> (f64, f64) {
    use faer::linalg::solvers::Solve;
    let n = xs.len() / d;
    let row = |i: usize| &xs[i * d..(i + 1) * d];
    let a = faer::Mat::from_fn(n + 1, n + 1, |i, j| match (i < n, j < n) {
        (true, true) => factor::rho_between(vg, row(i), row(j)) + if i == j { eta } else { 0.0 },
        (false, false) => 0.0,
        _ => 1.0,
    });
    let r = faer::Mat::from_fn(n + 1, 1, |i, _| {
        if i < n {
            factor::rho_between(vg, row(i), q)
        } else {
            1.0
        }
    });
    let sol = a.partial_piv_lu().solve(&r);
    let est: f64 = (0..n).map(|i| sol[(i, 0)] * y[i]).sum();
    // σ² = 1 − w'r − λ (unit sill, Eq. 5 with the Lagrange multiplier).
    let var = 1.0 - (0..n).map(|i| sol[(i, 0)] * r[(i, 0)]).sum::<f64>() - sol[(n, 0)];
    (est, var)
}

fn scaled(x: &[f64], d: usize, scaler: &InputScaler) -> Vec<f64> {
    let mut xs = x.to_vec();
    for row in xs.chunks_exact_mut(d) {
        scaler.apply(row);
    }
    xs
}

fn spherical(ranges: Vec<f64>) -> variogram::Fitted {
    variogram::Fitted {
        model: Model::Spherical,
        ranges,
        nugget: 0.0,
        sill: 1.0,
        wsse: 0.0,
    }
}

#[test]
fn uncorrelated_groups_factor_by_blocks_with_the_estimate_and_variance_of_the_full_system() {
    // Three previous-rpm levels 0.5 of the span apart under a range of 0.2: three blocks.
    let (x, y, _) = segment_design(false);
    let scaler = InputScaler::fit(&x, 3);
    let xs = scaled(&x, 3, &scaler);
    let vg = spherical(vec![0.2, 0.3, 2.0]);
    let blocks = factor::uncorrelated_blocks(&xs, 3, &vg);
    assert_eq!(blocks.len(), 3, "prev = 45, 175, 250 rpm");
    // Every pair across blocks is exactly uncorrelated; the blocks cover every row once.
    let mut seen = vec![0; xs.len() / 3];
    for (a, ba) in blocks.iter().enumerate() {
        for &i in ba {
            seen[i] += 1;
            for bb in &blocks[a + 1..] {
                for &j in bb {
                    let r = factor::rho_between(&vg, &xs[i * 3..i * 3 + 3], &xs[j * 3..j * 3 + 3]);
                    assert!(r.to_bits() == 0, "ρ = {r} across blocks");
                }
            }
        }
    }
    assert!(seen.iter().all(|&c| c == 1));
    let ok = OrdinaryKriging::assemble(KrigingParts {
        dims: 3,
        scaler: scaler.clone(),
        x: xs.clone(),
        y: vec![y.clone()],
        train_x: None,
        variogram: vg.clone(),
        nugget_ratio: 1e-3,
        solution: None,
        outputs_read: true,
    })
    .unwrap();
    assert!(matches!(ok.factor.get(), Some(factor::Factor::Blocks(b)) if b.len() == 3));
    for q in [[250.0, 175.0, 1.3], [100.0, 120.0, 0.4], [45.0, 201.0, 2.9]] {
        assert_full_system(&ok, &xs, &vg, 1e-3, &y, &q);
    }
}

/// `ok`'s estimate and unit variance at `q` (unscaled) are the full bordered system's to
/// 1e-9 (scaled training inputs `xs`, correlation `vg`, nugget ratio `eta`, outputs `y`).
fn assert_full_system(
    ok: &OrdinaryKriging,
    xs: &[f64],
    vg: &variogram::Fitted,
    eta: f64,
    y: &[f64],
    q: &[f64],
) {
    let mut qs = q.to_vec();
    ok.scaler.apply(&mut qs);
    let (est, var) = bordered_reference(xs, q.len(), vg, eta, y, &qs);
    let (f, v) = ok.predict_with_variance(q);
    assert!(
        (f[0] - est).abs() <= 1e-9 * (1.0 + est.abs()),
        "{} vs {est}",
        f[0]
    );
    let unit = v[0] / ok.sills()[0];
    assert!((unit - var).abs() <= 1e-9, "{unit} vs {var}");
}

#[test]
fn repeated_inputs_factor_through_the_distinct_ones_with_the_estimate_and_variance_of_the_full_system(
) {
    // 30 distinct inputs; every third repeated 1–4 times with its own output (a settled
    // level's samples), 30 + 40 samples in one correlated block.
    let mut x = Vec::new();
    let mut y = Vec::new();
    for i in 0..30 {
        let p = [(i % 6) as f64 / 5.0, (i / 6) as f64 / 4.0];
        let reps = if i % 3 == 0 { 1 + i % 4 + 1 } else { 1 };
        for r in 0..reps {
            x.extend(p);
            y.push((3.0 * p[0]).sin() + p[1] + 0.05 * (r as f64 - 1.0));
        }
    }
    let n = y.len();
    assert!(n > 30, "{n} samples");
    let scaler = InputScaler::fit(&x, 2);
    let xs = scaled(&x, 2, &scaler);
    let vg = spherical(vec![3.0, 3.0]);
    assert_eq!(factor::uncorrelated_blocks(&xs, 2, &vg).len(), 1);
    let ok = OrdinaryKriging::assemble(KrigingParts {
        dims: 2,
        scaler: scaler.clone(),
        x: xs.clone(),
        y: vec![y.clone()],
        train_x: None,
        variogram: vg.clone(),
        nugget_ratio: 1e-2,
        solution: None,
        outputs_read: true,
    })
    .unwrap();
    assert!(
        matches!(ok.factor.get(), Some(factor::Factor::Replicated(r)) if r.n_distinct() == 30),
        "{}",
        ok.solve_summary()
    );
    // At a repeated training input, between inputs and outside the design.
    for q in [[0.0, 0.0], [0.6, 0.25], [0.33, 0.61], [1.3, -0.2]] {
        assert_full_system(&ok, &xs, &vg, 1e-2, &y, &q);
    }
}

fn low_rank_model(
    x: &[f64],
    y: &[f64],
    vg: &variogram::Fitted,
    eta: f64,
    m: usize,
) -> OrdinaryKriging {
    let d = 3;
    let scaler = InputScaler::fit(x, d);
    let xs = scaled(x, d, &scaler);
    let basis: Vec<f64> = basis_rows(&xs, d, m)
        .iter()
        .flat_map(|&r| xs[r * d..(r + 1) * d].iter().copied())
        .collect();
    OrdinaryKriging::assemble(KrigingParts {
        dims: d,
        scaler,
        x: basis,
        y: vec![y.to_vec()],
        train_x: Some(xs),
        variogram: vg.clone(),
        nugget_ratio: eta,
        solution: None,
        outputs_read: true,
    })
    .unwrap()
}

#[test]
fn low_rank_with_every_sample_in_its_basis_is_the_exact_solve() {
    // Q = K_nm K_mm⁻¹ K_mn + η I = K when the basis is every sample (up to the basis jitter).
    let (x, y, _) = segment_design(false);
    let vg = spherical(vec![0.8, 0.6, 1.5]);
    let n = y.len();
    let lr = low_rank_model(&x, &y, &vg, 1e-2, n);
    assert!(lr.is_low_rank());
    let xs = scaled(&x, 3, lr.scaler());
    for q in [
        [250.0, 175.0, 1.3],
        [100.0, 120.0, 0.4],
        [45.0, 201.0, 2.9],
        [300.0, 20.0, 9.0],
    ] {
        let mut qs = q.to_vec();
        lr.scaler().apply(&mut qs);
        let (est, var) = bordered_reference(&xs, 3, &vg, 1e-2, &y, &qs);
        let (f, v) = lr.predict_with_variance(&q);
        assert!(
            (f[0] - est).abs() <= 1e-5 * (1.0 + est.abs()),
            "{} vs {est}",
            f[0]
        );
        assert!(
            (v[0] / lr.sills()[0] - var).abs() <= 1e-5,
            "{} vs {var}",
            v[0] / lr.sills()[0]
        );
    }
}

#[test]
fn low_rank_weights_sum_to_one_and_give_its_estimate() {
    // Unbiasedness (Σw = 1) and f̂ = w'f hold for the DTC estimate with any basis.
    let (x, y, _) = segment_design(false);
    let vg = spherical(vec![0.8, 0.6, 1.5]);
    let lr = low_rank_model(&x, &y, &vg, 5e-2, 37);
    assert_eq!(
        lr.n_samples(),
        basis_rows(&lr.train_x.clone().unwrap(), 3, 37).len()
    );
    assert_eq!(lr.n_training(), y.len());
    for q in [[250.0, 175.0, 1.3], [100.0, 120.0, 0.4], [10.0, 300.0, 0.0]] {
        let (w, lambda) = lr.weights(&q);
        assert_eq!(w.len(), y.len());
        assert!(
            (w.iter().sum::<f64>() - 1.0).abs() < 1e-9,
            "Σw = {}",
            w.iter().sum::<f64>()
        );
        let (f, v) = lr.predict_with_variance(&q);
        let wf: f64 = w.iter().zip(&y).map(|(a, b)| a * b).sum();
        assert!(
            (wf - f[0]).abs() <= 1e-8 * (1.0 + f[0].abs()),
            "{wf} vs {}",
            f[0]
        );
        assert!(lambda.is_finite() && v[0].is_finite() && v[0] >= 0.0);
    }
}

#[test]
fn low_rank_approaches_the_exact_estimate_as_its_basis_grows_and_survives_a_reload() {
    let (x, y, _) = segment_design(false);
    let vg = spherical(vec![0.8, 0.6, 1.5]);
    let xs = scaled(&x, 3, &InputScaler::fit(&x, 3));
    let scaler = InputScaler::fit(&x, 3);
    let queries: Vec<[f64; 3]> = (0..20)
        .map(|k| {
            [
                45.0 + 10.0 * k as f64,
                200.0 - 7.0 * k as f64,
                0.2 * k as f64,
            ]
        })
        .collect();
    let err = |m: usize| -> f64 {
        let lr = low_rank_model(&x, &y, &vg, 1e-2, m);
        queries
            .iter()
            .map(|q| {
                let mut qs = q.to_vec();
                scaler.apply(&mut qs);
                let (est, _) = bordered_reference(&xs, 3, &vg, 1e-2, &y, &qs);
                (lr.predict_with_variance(q).0[0] - est).abs()
            })
            .fold(0.0, f64::max)
    };
    let (coarse, fine) = (err(16), err(78));
    assert!(
        fine < coarse,
        "max error {fine} at m = 78 vs {coarse} at m = 16"
    );
    assert!(fine < 2e-2, "max error {fine} at half the samples");
    // Saved and reloaded: the same estimate, and the factor rebuilt for the variance.
    let lr = low_rank_model(&x, &y, &vg, 1e-2, 40);
    let loaded = OrdinaryKriging::assemble(lr.parts()).unwrap();
    assert!(loaded.factor.get().is_none());
    for q in &queries {
        let (fa, va) = lr.predict_with_variance(q);
        let (fb, vb) = loaded.predict_with_variance(q);
        assert_eq!(fa[0].to_bits(), fb[0].to_bits());
        assert!((va[0] - vb[0]).abs() <= 1e-12 * va[0].abs().max(1e-300));
    }
}

#[test]
fn auto_solver_keeps_the_exact_solve_for_small_fits_and_goes_low_rank_past_the_limit() {
    let (x, y) = design(300, 5);
    let mut p = KrigingParams::default();
    let exact = OrdinaryKriging::fit(&x, 2, std::slice::from_ref(&y), &p).unwrap();
    assert!(!exact.is_low_rank());
    p.solver = Solver::Auto {
        max_exact: 100,
        rank: 120,
    };
    let lr = OrdinaryKriging::fit(&x, 2, std::slice::from_ref(&y), &p).unwrap();
    assert!(lr.is_low_rank());
    assert!(
        lr.n_samples() <= 120 && lr.n_samples() >= 100,
        "{}",
        lr.n_samples()
    );
    let mut worst: f64 = 0.0;
    for q in [[0.3, 0.7], [0.9, 0.1], [0.5, 0.5]] {
        let (a, b) = (
            exact.predict_with_variance(&q).0[0],
            lr.predict_with_variance(&q).0[0],
        );
        worst = worst.max((a - b).abs());
    }
    // The test function spans about 2; a 120-sample basis of a smooth surface is close.
    assert!(worst < 0.05, "low-rank differs from exact by {worst}");
}

#[test]
fn the_low_rank_basis_skips_duplicates_and_keeps_inputs_that_carry_many_samples() {
    // 100 distinct inputs, then one input repeated 50 times (a settled transport input).
    let mut x: Vec<f64> = (0..100).flat_map(|i| [i as f64 / 100.0, 0.5]).collect();
    for _ in 0..50 {
        x.extend_from_slice(&[2.0, 0.0]);
    }
    let rows = basis_rows(&x, 2, 10);
    // 101 distinct inputs: every ⌈101 / 10⌉ = 11th of them, and the repeated input (the
    // 101st, row 100: 50 ≥ ⌈150 / 10⌉ = 15 samples) once.
    assert_eq!(rows, vec![0, 11, 22, 33, 44, 55, 66, 77, 88, 99, 100]);
    let rows = basis_rows(&x, 2, 1000);
    assert_eq!(rows.len(), 101, "every distinct input once");
}
