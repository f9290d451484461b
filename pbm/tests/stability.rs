//! Mass balance, positivity and the stiff cases, on test fields.

mod common;

use common::*;
use pbm::prelude::*;

/// Ten rpm changes in 90 s (steps and one ramp), feed fraction a sinusoid.
fn ten_changes() -> RpmSchedule {
    let mut pts = Vec::new();
    let rpms = [
        60.0, 250.0, 120.0, 40.0, 200.0, 200.0, 90.0, 280.0, 150.0, 50.0, 100.0,
    ];
    for (k, &rpm) in rpms.iter().enumerate() {
        pts.push(RpmPoint {
            t_s: 8.0 * k as f64,
            rpm,
            ramp: k == 4, // 200 -> 200 is no change, so ramp 200 -> 90 over 8 s instead
        });
    }
    pts[4].rpm = 220.0;
    RpmSchedule::new(pts).unwrap()
}

#[test]
fn mass_balance_90s_ten_rpm_changes() {
    for integrator in [
        Integrator::Uniformization,
        Integrator::BackwardEuler { max_step_s: None },
    ] {
        let mut field = blender_field();
        let mut params = blender_params();
        params.integrator = integrator;
        let mut sc = scenario(ten_changes(), 90.0);
        sc.feed.fraction = FeedFraction::Sinusoid {
            mean: 0.5,
            amplitude: 0.2,
            period_s: 7.0,
        };
        let run = simulate(&mut field, &params, &sc).unwrap();
        let h = &run.health;
        assert!(
            h.mass_balance_rel_error < 1e-10,
            "{integrator:?}: {}",
            h.mass_balance_rel_error
        );
        assert!(h.steps >= 900);
        assert!(h.fed > 1.7e5 && h.discharged > 0.0);
        if integrator == Integrator::Uniformization {
            assert!(h.min_count >= 0.0, "{}", h.min_count);
        }
        // Ramps and transients re-evaluate; settled holds reuse.
        assert!(h.field_reuses > 0 && h.field_evaluations > 100);
    }
}

#[test]
fn no_negative_counts_24_cubed_250rpm_1s_step() {
    // The field lives on the 6^3 mesh; the PBM reads it trilinearly on 24^3.
    let mut field = blender_field();
    let mut params = blender_params();
    params.compartments.mesh = Some(pbm::test_field::cube_mesh(24, 0.1));
    params.dt_s = 1.0;
    let mut sc = scenario(RpmSchedule::constant(250.0).unwrap(), 4.0);
    sc.initial_per_compartment = [3.0, 0.0];
    let run = simulate(&mut field, &params, &sc).unwrap();
    let h = &run.health;
    assert!(run.n_compartments > 7000, "{}", run.n_compartments);
    assert!(h.min_count >= 0.0, "{}", h.min_count);
    assert!(
        h.mass_balance_rel_error < 1e-12,
        "{}",
        h.mass_balance_rel_error
    );
    assert_eq!(h.steps, 4);
    // Stiff: Λh is in the hundreds, far past any explicit method's stability bound.
    assert!(h.matvecs / h.steps > 100, "{}", h.matvecs);
}

#[test]
fn no_negative_counts_alternating_40_250_every_second() {
    let pts: Vec<(f64, f64)> = (0..30)
        .map(|k| (k as f64, if k % 2 == 0 { 40.0 } else { 250.0 }))
        .collect();
    let mut field = blender_field();
    let params = blender_params();
    let run = simulate(
        &mut field,
        &params,
        &scenario(RpmSchedule::steps(&pts).unwrap(), 30.0),
    )
    .unwrap();
    assert!(run.health.min_count >= 0.0);
    assert!(run.health.mass_balance_rel_error < 1e-12);
    // Never settles: every step evaluates the field.
    assert_eq!(run.health.field_reuses, 0);
    assert_eq!(run.health.field_evaluations, run.health.steps);
}

#[test]
fn empty_blender_fills_to_the_plug_flow_holdup() {
    // Pure axial flow: every inlet compartment heads a line of six tanks, each emptied at
    // k = u/Δx, so the steady hold-up is F·L/u exactly.
    let mut field = TestField::cube(6, 0.1).with_housing(0.05).with_axial(2e-5);
    let params = blender_params();
    let rpm = 100.0;
    let u = 2e-5 * rpm;
    let t_end = 40.0 * 0.1 / u; // forty mean residence times
    let mut p = params.clone();
    p.dt_s = 1.0;
    let run = simulate(
        &mut field,
        &p,
        &scenario(RpmSchedule::constant(rpm).unwrap(), t_end),
    )
    .unwrap();
    let hold = total_holdup(&run);
    assert!(
        hold.windows(2).all(|w| w[1] >= w[0]),
        "hold-up not monotone"
    );
    let steady = 1990.0 * 0.1 / u;
    let last = *hold.last().unwrap();
    assert!((last - steady).abs() / steady < 1e-9, "{last} vs {steady}");
    let r = run.records.last().unwrap();
    let q = r.outlet_flow_per_s[0] + r.outlet_flow_per_s[1];
    assert!((q - 1990.0).abs() / 1990.0 < 1e-9, "{q}");
    assert!(run.health.min_count >= 0.0);
}

#[test]
fn feed_that_stops_drains_without_going_negative() {
    let mut field = blender_field();
    let params = blender_params();
    let mut sc = scenario(RpmSchedule::constant(200.0).unwrap(), 60.0);
    sc.feed.rate = FeedRate::Steps(vec![(0.0, 1990.0), (10.0, 0.0)]);
    let run = simulate(&mut field, &params, &sc).unwrap();
    let hold = total_holdup(&run);
    let after: Vec<f64> = run
        .records
        .iter()
        .zip(&hold)
        .filter(|(r, _)| r.t_s >= 10.0)
        .map(|(_, h)| *h)
        .collect();
    assert!(after.windows(2).all(|w| w[1] <= w[0]));
    assert!(run.health.min_count >= 0.0);
    assert!(run.health.mass_balance_rel_error < 1e-12);
    assert!((run.health.fed - 19900.0).abs() < 1e-6);
}

#[test]
fn explicit_integrators_break_down_where_the_default_stays_exact() {
    // Fast swirl on the 6^3 blender: Λ ≈ 500 /s at 250 rpm, so Λ·dt ≈ 50 at dt = 0.1 s.
    let field = || blender_field().with_swirl(0.4);
    let params = blender_params();
    let sc = scenario(RpmSchedule::constant(250.0).unwrap(), 2.0);
    let default = simulate(&mut field(), &params, &sc).unwrap();
    assert!(default.health.min_count >= 0.0);
    assert!(default.health.mass_balance_rel_error < 1e-12);

    // Dopri5 agrees when tight, but its step count is set by stability, not accuracy:
    // about Λ·T/3.3 steps whatever the tolerance, many more than the coupling steps.
    let mut p = params.clone();
    let mut steps = Vec::new();
    for tol in [1e-2, 1e-9] {
        p.integrator = Integrator::Dopri5 {
            rtol: tol,
            atol: tol,
        };
        let dopri = simulate(&mut field(), &p, &sc).unwrap();
        steps.push(dopri.health.substeps as f64);
        if tol < 1e-6 {
            let (hd, hr) = (total_holdup(&default), total_holdup(&dopri));
            let scale = hd.iter().fold(0.0f64, |m, h| m.max(*h));
            let err = hd
                .iter()
                .zip(&hr)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
                / scale;
            assert!(err < 1e-6, "{err}");
        }
    }
    let coupling = default.health.steps as f64;
    assert!(
        steps[0] >= 10.0 * coupling,
        "dopri5 {steps:?} vs {coupling}"
    );
    // Seven decades of tolerance change the steps by less than a factor two (a non-stiff
    // fifth-order method would need 10^(7/5) = 25 times more).
    assert!(steps[1] < 2.0 * steps[0], "{steps:?}");
    let scale = total_holdup(&default).iter().fold(0.0f64, |m, h| m.max(*h));

    // Explicit Euler at the coupling step goes negative and blows up.
    p.integrator = Integrator::ExplicitEuler { max_step_s: 0.1 };
    let euler = simulate(&mut field(), &p, &sc).unwrap();
    let blew = euler.health.min_count < 0.0 || !euler.health.min_count.is_finite();
    assert!(
        blew,
        "explicit Euler stayed positive: {}",
        euler.health.min_count
    );
    let last = total_holdup(&euler).last().copied().unwrap_or(0.0);
    assert!(!last.is_finite() || last.abs() > 1e3 * scale, "{last}");
}

#[test]
fn settled_field_is_reused_and_changes_nothing() {
    let sc = scenario(RpmSchedule::constant(150.0).unwrap(), 30.0);
    let params = blender_params();
    let mut f1 = blender_field().with_transient(0.0).with_horizon(5.0);
    let r1 = simulate(&mut f1, &params, &sc).unwrap();
    let mut f2 = blender_field().with_transient(0.0).with_horizon(1e9);
    let r2 = simulate(&mut f2, &params, &sc).unwrap();
    assert!(f1.evaluations <= 52, "{}", f1.evaluations);
    assert_eq!(f2.evaluations, 300);
    assert_eq!(r1.health.field_reuses + r1.health.field_evaluations, 300);
    for (a, b) in r1.records.iter().zip(&r2.records) {
        assert!((a.holdup[0] - b.holdup[0]).abs() <= 1e-12 * a.holdup[0].max(1.0));
    }
}

#[test]
fn reports_only_what_is_asked() {
    let mut field = blender_field();
    let mut params = blender_params();
    let sc = scenario(RpmSchedule::constant(150.0).unwrap(), 20.0);
    let run = simulate(&mut field, &params, &sc).unwrap();
    assert!(run.rtd.is_none());
    assert!(run
        .records
        .iter()
        .all(|r| r.outlet_rsd.is_none() && r.tracer.is_none()));
    params.reports.outlet_rsd = true;
    params.reports.rsd_window_s = Some(2.0);
    params.reports.rsd_min_particles = 1.0;
    let run = simulate(&mut field, &params, &sc).unwrap();
    let last = run.records.last().unwrap();
    // Constant 50/50 feed and the same transport for both materials: perfectly mixed.
    assert!(
        last.outlet_rsd.is_some_and(|r| r < 1e-9),
        "{:?}",
        last.outlet_rsd
    );
    assert!(last.outlet_window_rsd.is_some_and(|r| r < 1e-9));
    assert!((last.outlet_fraction.unwrap() - 0.5).abs() < 1e-12);
}

#[test]
fn work_precision_table_orders_the_integrators() {
    let mut field = TestField::cube(4, 0.1).with_axial(2e-4).with_swirl(0.05);
    let params = PbmParams::default();
    let mut sc = scenario(
        RpmSchedule::steps(&[(0.0, 100.0), (1.0, 200.0)]).unwrap(),
        2.0,
    );
    sc.feed.fraction = FeedFraction::Step {
        t_s: 0.5,
        before: 1.0,
        after: 0.0,
    };
    let cases = [
        Integrator::BackwardEuler { max_step_s: None },
        Integrator::BackwardEuler {
            max_step_s: Some(0.01),
        },
        Integrator::Dopri5 {
            rtol: 1e-8,
            atol: 1e-8,
        },
    ];
    let rows = pbm::precision::work_precision(&mut field, &params, &sc, &cases).unwrap();
    assert_eq!(rows.len(), 4);
    assert!(rows[0].failed.is_none() && rows[0].holdup_rel_error == 0.0);
    // Backward Euler is first order: ten times smaller steps, about ten times smaller error.
    let (e1, e2) = (rows[1].holdup_rel_error, rows[2].holdup_rel_error);
    assert!(e2 < e1 / 5.0 && e2 > 0.0, "{e1} {e2}");
    assert!(
        rows[3].holdup_rel_error < 1e-6,
        "{}",
        rows[3].holdup_rel_error
    );
    assert!(rows[3].outlet_fraction_error < 1e-6);
}

#[test]
fn ramps_are_sampled_at_midpoints_and_no_step_crosses_a_change() {
    let sched = RpmSchedule::new(vec![
        RpmPoint {
            t_s: 0.0,
            rpm: 100.0,
            ramp: false,
        },
        RpmPoint {
            t_s: 0.25,
            rpm: 100.0,
            ramp: true,
        },
        RpmPoint {
            t_s: 1.25,
            rpm: 200.0,
            ramp: false,
        },
    ])
    .unwrap();
    let mut field = blender_field();
    let run = simulate(&mut field, &blender_params(), &scenario(sched, 2.0)).unwrap();
    let ts: Vec<f64> = run.records.iter().map(|r| r.t_s).collect();
    assert!(ts.iter().any(|t| (t - 0.25).abs() < 1e-12));
    assert!(ts.iter().any(|t| (t - 1.25).abs() < 1e-12));
    // 0..0.25 s in three equal steps, the ramp in ten 0.1 s steps at the midpoint rpm.
    let ramp: Vec<f64> = run
        .records
        .iter()
        .filter(|r| r.t_s > 0.25 + 1e-9 && r.t_s < 1.25 + 1e-9)
        .map(|r| r.rpm)
        .collect();
    assert_eq!(ramp.len(), 10);
    for (k, rpm) in ramp.iter().enumerate() {
        assert!((rpm - (105.0 + 10.0 * k as f64)).abs() < 1e-9, "{k}: {rpm}");
    }
    assert_eq!(run.health.steps, 3 + 10 + 8);
}
