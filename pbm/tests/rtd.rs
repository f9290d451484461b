//! Closed-form checks: tanks in series (Erlang RTD), a single tank (exponential), the
//! variance reduction of a well-mixed tank. All on test fields.

mod common;

use pbm::prelude::*;
use pbm::report::variance_reduction_direct;

/// `n` tanks of 1 s each at 100 rpm (u = 0.1 m/s, Δx = 0.1 m), a unit pulse at `t_p`.
fn tanks(n: usize, dt_s: f64, t_p: f64, t_end_s: f64, integrator: Integrator) -> pbm::Run {
    let mut field = TestField::line(n, 0.1 * n as f64).with_axial(1e-3);
    let mut params = PbmParams {
        dt_s,
        integrator,
        ..PbmParams::default()
    };
    params.reports.tracer = Some(TracerPulse {
        t_s: t_p,
        particles: 1.0,
    });
    let sc = Scenario {
        schedule: RpmSchedule::constant(100.0).unwrap(),
        feed: Feed::constant(50.0, 0.3),
        t_end_s,
        initial_per_compartment: [0.0; 2],
    };
    simulate(&mut field, &params, &sc).unwrap()
}

fn ln_factorial(n: usize) -> f64 {
    (1..=n).map(|k| (k as f64).ln()).sum()
}

#[test]
fn tanks_in_series_give_the_erlang_rtd() {
    // Erlang(N, τ_i = 1 s): mean N τ_i, variance N τ_i², σ²/τ² = 1/N,
    // E(s) = s^{N−1} e^{−s} / (N − 1)!   (Levenspiel 1999, Eq. 14.3).
    let n = 5;
    let run = tanks(n, 0.5, 2.0, 80.0, Integrator::Uniformization);
    let rtd = run.rtd.as_ref().unwrap();
    assert!((rtd.recovered - 1.0).abs() < 1e-12, "{}", rtd.recovered);
    assert!((rtd.mean_s - 5.0).abs() / 5.0 < 1e-6, "{}", rtd.mean_s);
    assert!(
        (rtd.variance_s2 - 5.0).abs() / 5.0 < 1e-6,
        "{}",
        rtd.variance_s2
    );
    assert!((rtd.sigma2_theta - 0.2).abs() < 1e-6);
    for (&s, &e) in rtd.age_s.iter().zip(&rtd.e_per_s).skip(1) {
        let exact = ((n - 1) as f64 * s.ln() - s - ln_factorial(n - 1)).exp();
        assert!((e - exact).abs() < 1e-10, "E({s}) = {e}, Erlang {exact}");
    }
    // Open-open Péclet: 2/Pe + 8/Pe² = 0.2 ⇒ Pe = 5 + sqrt(65).
    let pe = rtd.peclet.unwrap();
    assert!((pe - (5.0 + 65f64.sqrt())).abs() < 1e-4, "{pe}");
    // 100 rpm for 5 s.
    assert!((rtd.blade_passes - 100.0 / 60.0 * 5.0).abs() < 1e-6);
    // The materials are untouched by the tracer.
    assert!(run.health.mass_balance_rel_error < 1e-12);
}

#[test]
fn a_single_tank_gives_the_exponential() {
    let run = tanks(1, 0.1, 0.0, 60.0, Integrator::Uniformization);
    let rtd = run.rtd.as_ref().unwrap();
    assert!((rtd.mean_s - 1.0).abs() < 1e-6);
    assert!((rtd.variance_s2 - 1.0).abs() < 1e-6);
    for (&s, &e) in rtd.age_s.iter().zip(&rtd.e_per_s) {
        assert!((e - (-s).exp()).abs() < 1e-12, "E({s}) = {e}");
    }
    // Intervals Δ aligned with the pulse: p_k = e^{−kΔ}(1 − e^{−Δ}),
    // VRR = 1/Σ p_k² = 1/tanh(Δ/2).
    let vrr = rtd.variance_reduction(0.1).unwrap();
    let exact = 1.0 / (0.05f64).tanh();
    assert!((vrr - exact).abs() / exact < 1e-6, "{vrr} vs {exact}");
    // Quantiles of the exponential, F(s) = 1 − e^{−s}: s_p = −ln(1 − p). The recorded F is
    // interpolated linearly over 0.1 s, so the error is below (0.1 s)² max|F''| / 8.
    for p in [0.5, 0.95] {
        let q = rtd.quantile_s(p).unwrap();
        let exact = -(1.0 - p).ln();
        assert!((q - exact).abs() < 2e-3, "p{p}: {q} vs {exact}");
    }
    assert!(rtd.quantile_s(1.0).is_none() && rtd.quantile_s(0.0).is_none());
}

#[test]
fn backward_euler_rtd_converges_at_first_order() {
    let err = |dt: f64| {
        let run = tanks(
            3,
            dt,
            0.0,
            60.0,
            Integrator::BackwardEuler { max_step_s: None },
        );
        let rtd = run.rtd.unwrap();
        (rtd.variance_s2 - 3.0).abs()
    };
    let (e1, e2) = (err(0.1), err(0.05));
    assert!(e1 > 1e-3 && (e1 / e2 - 2.0).abs() < 0.2, "{e1} {e2}");
}

#[test]
fn variance_reduction_from_rtd_and_direct_simulation_agree() {
    // One well-mixed tank (τ = 1 s), feed fraction white noise on Δ = 0.1 s intervals.
    let interval = 0.1;
    let rtd_run = tanks(1, interval, 0.0, 40.0, Integrator::Uniformization);
    let vrr_rtd = rtd_run.rtd.unwrap().variance_reduction(interval).unwrap();
    let mut field = TestField::line(1, 0.1).with_axial(1e-3);
    let params = PbmParams {
        dt_s: interval,
        ..PbmParams::default()
    };
    let sc = Scenario {
        schedule: RpmSchedule::constant(100.0).unwrap(),
        feed: Feed {
            rate: FeedRate::Constant(1000.0),
            fraction: FeedFraction::WhiteNoise {
                mean: 0.5,
                std_dev: 0.05,
                interval_s: interval,
                seed: 11,
            },
        },
        t_end_s: 1000.0,
        initial_per_compartment: [500.0, 500.0],
    };
    let run = simulate(&mut field, &params, &sc).unwrap();
    let vrr_sim = variance_reduction_direct(&run.records, 10.0).unwrap();
    // ~500 independent outlet samples (τ = 1 s in 990 s): ±10 % statistical scatter.
    assert!(
        (vrr_sim / vrr_rtd - 1.0).abs() < 0.3,
        "{vrr_sim} vs {vrr_rtd}"
    );
    assert!(vrr_rtd > 15.0);
}

#[test]
fn open_open_dispersion_has_its_moments() {
    // Levenspiel: open–open vessel, ∫E = 1, mean τ (1 + 2/Pe), σ²/τ² = 2/Pe + 8/Pe².
    let (tau, pe) = (3.0, 10.0);
    let h = 1e-4;
    let (mut m0, mut m1, mut m2) = (0.0, 0.0, 0.0);
    for k in 1..(40.0 * tau / h) as usize {
        let t = k as f64 * h;
        let e = pbm::rtd::dispersion_e(t, tau, pe);
        m0 += e * h;
        m1 += t * e * h;
        m2 += t * t * e * h;
    }
    assert!((m0 - 1.0).abs() < 1e-6, "{m0}");
    assert!((m1 - tau * (1.0 + 2.0 / pe)).abs() < 1e-5, "{m1}");
    let var = m2 - m1 * m1;
    let s2 = 2.0 / pe + 8.0 / (pe * pe);
    assert!(
        (var / (tau * tau) - s2).abs() < 1e-5,
        "{}",
        var / (tau * tau)
    );
    assert_eq!(pbm::rtd::dispersion_e(0.0, tau, pe), 0.0);
}
