//! Side-by-side feed inlets and the capacity closure, against closed forms and conservation
//! laws, on test fields.

mod common;

use common::*;
use pbm::mesh::Compartments;
use pbm::prelude::*;
use pbm::PbmError;

/// `1 − Σ_{i=0}^{j} e^{−λ} λ^i / i!`: fraction of the steady state reached by tank `j`
/// (0-based) of a line of equal tanks fed from `t = 0`, `λ = k t`.
fn erlang_cdf(j: usize, lam: f64) -> f64 {
    let mut term = (-lam).exp();
    let mut sum = term;
    for i in 1..=j {
        term *= lam / i as f64;
        sum += term;
    }
    1.0 - sum
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(f64::MIN_POSITIVE)
}

#[test]
fn side_by_side_feed_stays_on_its_side_in_every_integrator() {
    // Plug flow along x on a 6^3 cube without housing: every inlet compartment heads its own
    // line of six tanks with k = u/Δx = 0.002 / (0.1/6) = 0.12 /s. Split at y = 0.05: 18
    // lines per material, each fed 995/18 /s, so at t an outlet tank of side m holds
    // (995/18/k) P(6, kt) of material m and none of the other.
    let k = 2e-5 * 100.0 / (0.1 / 6.0);
    let t_end = 30.0;
    let steady = 995.0 / 18.0 / k;
    let expect = steady * erlang_cdf(5, k * t_end);
    for (integrator, tol) in [
        (Integrator::Uniformization, 1e-10),
        (Integrator::BackwardEuler { max_step_s: None }, 3e-2),
        (
            Integrator::Dopri5 {
                rtol: 1e-9,
                atol: 1e-9,
            },
            1e-6,
        ),
        (Integrator::ExplicitEuler { max_step_s: 0.01 }, 5e-3),
    ] {
        let mut field = TestField::cube(6, 0.1).with_axial(2e-5);
        let comp = Compartments::new(&CompartmentParams::default(), &field).unwrap();
        let mut params = PbmParams {
            integrator,
            feed_inlets: FeedInlets::SideBySide { y_split_m: 0.05 },
            ..PbmParams::default()
        };
        params.reports.outlet_rsd = true;
        params.reports.rsd_min_particles = 0.0;
        let sc = scenario(RpmSchedule::constant(100.0).unwrap(), t_end);
        let run = simulate(&mut field, &params, &sc).unwrap();
        let nr = run.final_state.len() / 2;
        assert!(
            run.health.mass_balance_rel_error < 1e-10,
            "{integrator:?}: {}",
            run.health.mass_balance_rel_error
        );
        for &i in comp.outlet() {
            let i = i as usize;
            let below = comp.centre(i)[1] < 0.05;
            let (own, other) = if below {
                (run.final_state[i], run.final_state[nr + i])
            } else {
                (run.final_state[nr + i], run.final_state[i])
            };
            assert!(rel(own, expect) < tol, "{integrator:?}: {own} vs {expect}");
            assert!(other.abs() <= 1e-12 * expect, "{integrator:?}: {other}");
        }
        // Half the lines carry pure material 1, half pure material 2: outlet fraction 1/2,
        // Eq. 8 RSD over the 36 outlet compartments = 0.5 √(36/35) / 0.5.
        let last = run.records.last().unwrap();
        assert!((last.outlet_fraction.unwrap() - 0.5).abs() < 1e-12);
        let rsd = last.outlet_rsd.unwrap();
        assert!((rsd - (36.0f64 / 35.0).sqrt()).abs() < 1e-9, "{rsd}");
    }
}

#[test]
fn the_tracer_spans_the_whole_inlet_slice_whatever_the_feed_inlets() {
    let t_end = 40.0;
    let run_with = |inlets: FeedInlets| {
        let mut field = TestField::cube(6, 0.1).with_axial(2e-5);
        let mut params = PbmParams {
            feed_inlets: inlets,
            ..PbmParams::default()
        };
        params.reports.tracer = Some(TracerPulse {
            t_s: 0.0,
            particles: 720.0,
        });
        let sc = scenario(RpmSchedule::constant(100.0).unwrap(), t_end);
        simulate(&mut field, &params, &sc).unwrap()
    };
    let side = run_with(FeedInlets::SideBySide { y_split_m: 0.05 });
    let mixed = run_with(FeedInlets::Mixed);
    let field = TestField::cube(6, 0.1);
    let comp = Compartments::new(&CompartmentParams::default(), &field).unwrap();
    let nr = side.final_state.len() / 3;
    let tracer = &side.final_state[2 * nr..3 * nr];
    // Every line got 720/36 = 20 tracer particles: each axial slice is uniform, and equal to
    // the Erlang closed form 20 (kt)^j e^{-kt} / j!.
    let k = 2e-5 * 100.0 / (0.1 / 6.0);
    let lam = k * t_end;
    for (i, &x) in tracer.iter().enumerate().take(comp.len()) {
        let (ix, _, _) = comp.mesh().coords(comp.cell(i));
        let mut p = (-lam).exp();
        for j in 1..=ix {
            p *= lam / j as f64;
        }
        assert!(rel(x, 20.0 * p) < 1e-10, "{i}: {x}");
    }
    let (a, b) = (side.rtd.unwrap(), mixed.rtd.unwrap());
    assert!(rel(a.mean_s, b.mean_s) < 1e-12 && rel(a.variance_s2, b.variance_s2) < 1e-12);
    assert!(rel(a.recovered, b.recovered) < 1e-12);
}

/// A 3 x 2 x 1 grid of 0.1 m cells (z 1 m deep, so 0.01 m³ each): the row y = 0 is a line of
/// three tanks along x (k = 1 /s at 100 rpm); (1, 1) above its middle is a trap — it
/// receives k_y = 1 /s from (1, 0) and has no outflow (walls at ±x, the box at +y, its own
/// u_x = 0). (0, 1) and (2, 1) are inactive.
fn trap_field() -> TestField {
    let mesh = field::Mesh {
        geometry: "test-field".into(),
        nx: 3,
        ny: 2,
        nz: 1,
        lo: [0.0; 3],
        hi: [0.3, 0.2, 1.0],
        periodic_x: false,
    };
    let c = |ix, iy| mesh.index(ix, iy, 0);
    let (a, b, m, t) = (c(0, 1), c(2, 1), c(1, 0), c(1, 1));
    TestField::on_mesh(mesh)
        .with_axial(1e-3)
        .with_inactive(&[a, b])
        .with_cell_velocity(m, [1e-3, 1e-3, 0.0])
        .with_cell_velocity(t, [0.0, 1e-3, 0.0])
}

#[test]
fn capacity_bounds_a_trap_that_grows_linearly_without_it() {
    let f = 100.0;
    let t_end = 200.0;
    let sc = Scenario {
        schedule: RpmSchedule::constant(100.0).unwrap(),
        feed: Feed::constant(f, 0.5),
        t_end_s: t_end,
        initial_per_compartment: [0.0; 2],
    };
    let field = trap_field();
    let comp = Compartments::new(&CompartmentParams::default(), &field).unwrap();
    let m = field_mesh(&field);
    let at = |ix, iy| comp.compartment(m.index(ix, iy, 0)).unwrap();
    let (c0, c1, c2, ct) = (at(0, 0), at(1, 0), at(2, 0), at(1, 1));
    assert_eq!(comp.len(), 4);

    // Without the closure: the middle tank exits at k_x + k_y = 2 /s, so the trap takes
    // F k_y/(k_x + k_y) = 50 /s for ever: the hold-up grows linearly at that rate.
    let run = simulate(&mut trap_field(), &PbmParams::default(), &sc).unwrap();
    let h = total_holdup(&run);
    let at_t = |t: f64| h[(t / 0.1).round() as usize];
    let slope = (at_t(200.0) - at_t(150.0)) / 50.0;
    assert!(rel(slope, 50.0) < 1e-9, "{slope}");
    assert!(run.health.mass_balance_rel_error < 1e-12);

    // With N_max = 0.6 · 0.01 m³ / 1e-5 m³ = 600 everywhere: the trap fills to 600 from
    // below and then takes nothing; the line's steady state under the closure is
    //   N_2 = F/k = 100,  g_2 = 1 − 100/600,  N_1 = F/(k g_2) = 120,
    //   g_1 = 1 − 120/600,  N_0 = F/(k g_1) = 125.
    let p = PbmParams {
        capacity: Some(Capacity {
            particle_volume_m3: 1e-5,
            packing_fraction: 0.6,
        }),
        ..PbmParams::default()
    };
    let run = simulate(&mut trap_field(), &p, &sc).unwrap();
    let nr = run.final_state.len() / 2;
    let n = |i: usize| run.final_state[i] + run.final_state[nr + i];
    for (i, want) in [(c0, 125.0), (c1, 120.0), (c2, 100.0), (ct, 600.0)] {
        assert!(
            rel(n(i), want) < 1e-9,
            "compartment {i}: {} vs {want}",
            n(i)
        );
    }
    // Bounded by Σ N_max = 2400 at every record (no inlet excess here: the inlet drains).
    let h = total_holdup(&run);
    assert!(h.iter().all(|&x| x <= 2400.0), "{:?}", h.last());
    assert!(rel(*h.last().unwrap(), 945.0) < 1e-9);
    // The full-rate inflow of a step (0.1 s · 1 /s · ≤ 125) stays below N_max, so nothing
    // ever overshoots: the fill ratio approaches 1 from below.
    assert!(run.health.max_fill_ratio <= 1.0 && run.health.max_fill_ratio > 0.999);
    assert!(run.health.mass_balance_rel_error < 1e-12);
    assert!(run.health.min_count >= 0.0);
    let last = run.records.last().unwrap();
    let q = last.outlet_flow_per_s[0] + last.outlet_flow_per_s[1];
    assert!(rel(q, f) < 1e-9, "{q}");
}

fn field_mesh(f: &TestField) -> field::Mesh {
    field::VelocityField::mesh(f).clone()
}

#[test]
fn with_no_way_out_the_trap_stays_full_and_the_inlet_floods_at_the_feed_rate() {
    // Two tanks; the second (the outlet slice) has u_x = 0: no discharge, a trap on the only
    // path. Face average ½ (0.1 + 0) m/s over 0.1 m: k = 0.5 /s out of tank 0; feed 10 /s;
    // N_max = 0.5 · 0.1 m³ / 1e-3 m³ = 50.
    let field = || {
        TestField::line(2, 0.2)
            .with_axial(1e-3)
            .with_cell_velocity(1, [0.0; 3])
    };
    let (f, t_end) = (10.0, 100.0);
    let sc = Scenario {
        schedule: RpmSchedule::constant(100.0).unwrap(),
        feed: Feed::constant(f, 0.5),
        t_end_s: t_end,
        initial_per_compartment: [0.0; 2],
    };
    // Without the closure the trap grows at the feed rate: N_1 = F t − (F/k)(1 − e^{−kt}).
    let average = PbmParams {
        face_velocity: FaceVelocity::Average,
        ..PbmParams::default()
    };
    let run = simulate(&mut field(), &average, &sc).unwrap();
    let nr = run.final_state.len() / 2;
    let n1 = run.final_state[1] + run.final_state[nr + 1];
    let k = 0.5;
    let want = f * t_end - f / k * (1.0 - (-k * t_end).exp());
    assert!(rel(n1, want) < 1e-12, "{n1} vs {want}");

    // With it the trap holds N_max and the inlet takes the rest, growing at the feed rate:
    // nothing can leave, and the feed is never gated.
    let p = PbmParams {
        capacity: Some(Capacity {
            particle_volume_m3: 1e-3,
            packing_fraction: 0.5,
        }),
        ..average.clone()
    };
    let run = simulate(&mut field(), &p, &sc).unwrap();
    let n = |i: usize| run.final_state[i] + run.final_state[nr + i];
    // The ungated inflow of a step, 0.1 s · 0.5 /s · N_0 with N_0 < 1000, stays below
    // N_max, so under exact integration the trap never passes N_max: here to round-off.
    assert!(rel(n(1), 50.0) < 1e-9, "{}", n(1));
    assert!(rel(n(0), f * t_end - n(1)) < 1e-12, "{}", n(0));
    // The inlet's growth over the last 20 s is the feed: its content is F t − N_1 and N_1
    // no longer moves.
    let h = total_holdup(&run);
    let k80 = (80.0f64 / 0.1).round() as usize;
    assert!(rel(h[h.len() - 1] - h[k80], 20.0 * f) < 1e-12);
    assert!(
        run.health.max_fill_ratio > 15.0,
        "{}",
        run.health.max_fill_ratio
    );
    assert!(run.health.mass_balance_rel_error < 1e-12 && run.health.min_count >= 0.0);
}

#[test]
fn a_long_chain_carries_at_most_a_quarter_of_k_n_max() {
    // Twenty tanks of 0.1 m³, k = 1 /s (0.1 m/s over 0.1 m), N_max = 1 · 0.1 / 1e-3 = 100.
    // Steady state under the closure: y_last = x, y_i = x / (1 − y_{i+1}), x = F/(k N_max);
    // it exists (every y_i < 1) for x ≤ 1/4 along a long chain.
    let run_at = |f: f64, t_end: f64| {
        let sc = Scenario {
            schedule: RpmSchedule::constant(100.0).unwrap(),
            feed: Feed::constant(f, 0.5),
            t_end_s: t_end,
            initial_per_compartment: [0.0; 2],
        };
        let p = PbmParams {
            capacity: Some(Capacity {
                particle_volume_m3: 1e-3,
                packing_fraction: 1.0,
            }),
            ..PbmParams::default()
        };
        let mut field = TestField::line(20, 2.0).with_axial(1e-3);
        simulate(&mut field, &p, &sc).unwrap()
    };
    // x = 0.24: converges to the recursion (whose fixed point is y = 0.4).
    let run = run_at(24.0, 600.0);
    let nr = run.final_state.len() / 2;
    let mut y = 0.24;
    for i in (0..20).rev() {
        let n = run.final_state[i] + run.final_state[nr + i];
        assert!(rel(n, 100.0 * y) < 1e-8, "tank {i}: {n} vs {}", 100.0 * y);
        y = 0.24 / (1.0 - y);
    }
    assert!((y - 0.4).abs() < 1e-3, "{y}");
    let last = run.records.last().unwrap();
    assert!(rel(last.outlet_flow_per_s[0] + last.outlet_flow_per_s[1], 24.0) < 1e-8);
    assert!(run.health.max_fill_ratio < 0.45);
    // x = 0.3: the recursion passes 1 six tanks from the end; the chain cannot carry the
    // feed, the outlet gets less than F and the inlet floods.
    let run = run_at(30.0, 600.0);
    let last = run.records.last().unwrap();
    let q = last.outlet_flow_per_s[0] + last.outlet_flow_per_s[1];
    assert!(q < 30.0 && q > 0.25 * 100.0 * 0.9, "{q}");
    assert!(run.final_state[0] + run.final_state[nr] > 100.0);
    assert!(run.health.max_fill_ratio > 1.0);
    assert!(run.health.mass_balance_rel_error < 1e-12 && run.health.min_count >= 0.0);
}

#[test]
fn capacity_keeps_mass_and_positivity_on_the_stiff_24_cubed_case() {
    // As `no_negative_counts_24_cubed_250rpm_1s_step`, with 2.5 mm spheres at φ = 0.6:
    // N_max ≈ 0.6 (0.1/24)³ / 8.2e-9 ≈ 5.3 per whole cell, below the 3 + feed per
    // compartment, so the closure gates most rates.
    for integrator in [
        Integrator::Uniformization,
        Integrator::BackwardEuler { max_step_s: None },
    ] {
        let mut field = blender_field();
        let mut params = blender_params();
        params.compartments.mesh = Some(pbm::test_field::cube_mesh(24, 0.1));
        params.dt_s = 1.0;
        params.integrator = integrator;
        params.capacity = Some(Capacity::sphere(2.5e-3, 0.6));
        let mut sc = scenario(RpmSchedule::constant(250.0).unwrap(), 4.0);
        sc.initial_per_compartment = [3.0, 0.0];
        let run = simulate(&mut field, &params, &sc).unwrap();
        let h = &run.health;
        assert!(
            h.mass_balance_rel_error < 1e-10,
            "{integrator:?}: {}",
            h.mass_balance_rel_error
        );
        assert!(h.max_fill_ratio > 0.5, "{}", h.max_fill_ratio);
        if integrator == Integrator::Uniformization {
            assert!(h.min_count >= 0.0, "{}", h.min_count);
            assert!(h.matvecs / h.steps > 50, "{}", h.matvecs);
        } else {
            // An M-matrix solve: non-negative up to round-off.
            assert!(h.min_count >= -1e-9, "{}", h.min_count);
        }
    }
}

#[test]
fn a_huge_capacity_reproduces_the_run_without_it() {
    let sched = RpmSchedule::steps(&[(0.0, 60.0), (5.0, 250.0), (12.0, 120.0)]).unwrap();
    let mut sc = scenario(sched, 20.0);
    sc.feed.fraction = FeedFraction::Sinusoid {
        mean: 0.5,
        amplitude: 0.2,
        period_s: 3.0,
    };
    for inlets in [
        FeedInlets::Mixed,
        FeedInlets::SideBySide { y_split_m: 0.05 },
    ] {
        let mut params = blender_params();
        params.feed_inlets = inlets;
        let off = simulate(&mut blender_field(), &params, &sc).unwrap();
        // N_max ≈ 0.6 · 4.6e-6 / 1e-300 ≈ 3e294: g = 1 − N/N_max rounds to 1.
        params.capacity = Some(Capacity {
            particle_volume_m3: 1e-300,
            packing_fraction: 0.6,
        });
        let on = simulate(&mut blender_field(), &params, &sc).unwrap();
        let scale = total_holdup(&off).iter().fold(0.0f64, |m, h| m.max(*h));
        let qscale = off
            .records
            .iter()
            .map(|r| r.outlet_flow_per_s[0] + r.outlet_flow_per_s[1])
            .fold(0.0f64, f64::max);
        assert_eq!(on.records.len(), off.records.len());
        for (a, b) in on.records.iter().zip(&off.records) {
            for m in 0..2 {
                assert!((a.holdup[m] - b.holdup[m]).abs() <= 1e-12 * scale);
                assert!((a.discharged[m] - b.discharged[m]).abs() <= 1e-12 * scale);
                let dq = (a.outlet_flow_per_s[m] - b.outlet_flow_per_s[m]).abs();
                assert!(dq <= 1e-12 * qscale, "{dq}");
            }
        }
        assert!(on.health.max_fill_ratio < 1e-280);
    }
}

#[test]
fn capacity_and_side_by_side_conserve_mass_in_every_integrator() {
    // The 6^3 blender at 150 rpm with 2 mm spheres (N_max ≈ 660 per whole cell) and
    // side-by-side inlets; each integrator against the exact one.
    let run = |integrator| {
        let mut params = blender_params();
        params.integrator = integrator;
        params.feed_inlets = FeedInlets::SideBySide { y_split_m: 0.05 };
        params.capacity = Some(Capacity::sphere(2e-3, 0.6));
        let sc = scenario(RpmSchedule::constant(150.0).unwrap(), 10.0);
        simulate(&mut blender_field(), &params, &sc).unwrap()
    };
    let exact = run(Integrator::Uniformization);
    assert!(
        exact.health.max_fill_ratio > 0.1,
        "{}",
        exact.health.max_fill_ratio
    );
    assert!(exact.health.min_count >= 0.0);
    let scale = total_holdup(&exact).iter().fold(0.0f64, |m, h| m.max(*h));
    for (integrator, tol) in [
        (Integrator::Uniformization, 0.0f64),
        (Integrator::BackwardEuler { max_step_s: None }, 5e-2),
        (
            Integrator::Dopri5 {
                rtol: 1e-9,
                atol: 1e-9,
            },
            1e-6,
        ),
        (Integrator::ExplicitEuler { max_step_s: 0.005 }, 2e-2),
    ] {
        let r = run(integrator);
        assert!(
            r.health.mass_balance_rel_error < 1e-10,
            "{integrator:?}: {}",
            r.health.mass_balance_rel_error
        );
        // Material 1 and 2 separately: the per-species shares reach every integrator.
        for (a, b) in r.records.iter().zip(&exact.records) {
            for m in 0..2 {
                let d = (a.holdup[m] - b.holdup[m]).abs() / scale;
                assert!(d <= tol.max(1e-13), "{integrator:?} material {m}: {d}");
            }
        }
    }
}

#[test]
fn bad_capacity_or_split_is_a_typed_error() {
    let sc = scenario(RpmSchedule::constant(100.0).unwrap(), 1.0);
    for cap in [
        Capacity {
            particle_volume_m3: 1e-9,
            packing_fraction: 0.0,
        },
        Capacity {
            particle_volume_m3: -1e-9,
            packing_fraction: 0.6,
        },
        Capacity::sphere(f64::NAN, 0.6),
    ] {
        let mut p = blender_params();
        p.capacity = Some(cap);
        let e = simulate(&mut blender_field(), &p, &sc).unwrap_err();
        assert!(
            matches!(e, PbmError::InvalidParameter { name, .. } if name.starts_with("capacity.")),
            "{e:?}"
        );
    }
    let mut p = blender_params();
    p.feed_inlets = FeedInlets::SideBySide {
        y_split_m: f64::INFINITY,
    };
    let e = simulate(&mut blender_field(), &p, &sc).unwrap_err();
    assert!(matches!(e, PbmError::InvalidParameter { .. }), "{e:?}");
    // The serde forms a scenario file uses.
    let c: Capacity =
        serde_json::from_str(r#"{"particle_volume_m3": 4.19e-9, "packing_fraction": 0.6}"#)
            .unwrap();
    assert!(c.validate().is_ok());
    assert!(serde_json::from_str::<Capacity>(r#"{"particle_volume_m3": 1e-9}"#).is_err());
}
