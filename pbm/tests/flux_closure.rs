//! The flux closure against its closed forms: continuity after the projection, the steady
//! state equal to the predicted count field, no trap for any predicted field, conservation
//! and positivity under stiff schedules.

use field::{Query, VelocityField};
use pbm::flux::Generator;
use pbm::flux_closure::{FluxClosure, FluxClosureParams};
use pbm::mesh::{CellSet, CompartmentParams, Compartments};
use pbm::prelude::*;
use pbm::Closure;

/// Deterministic pseudo-random numbers in [0, 1) (64-bit LCG).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The blender test field with counts: a bed in the lower part of the drum, thinning
/// upward, with random variation; a few empty cells.
fn blender_with_counts(seed: u64) -> TestField {
    let f = TestField::blender();
    let m = f.mesh().clone();
    let mut rng = Lcg(seed);
    let counts: Vec<f64> = (0..m.n_cells())
        .map(|c| {
            let (_, _, iz) = m.coords(c);
            let base = 80.0 * (-(iz as f64) / 1.5).exp();
            if rng.next() < 0.05 {
                0.0
            } else {
                base * (0.3 + 1.4 * rng.next())
            }
        })
        .collect();
    f.with_transport(counts, 250.0)
}

fn comp_of(field: &TestField) -> Compartments {
    let p = CompartmentParams {
        housing_radius_m: Some(0.05),
        cells: CellSet::Transport,
        ..Default::default()
    };
    Compartments::new(&p, field).unwrap()
}

/// Predicted counts and flux densities on the compartments, and the nominal feed spread
/// evenly over the inlet compartments.
fn inputs(field: &mut TestField, comp: &Compartments, q: Query) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let nf = field.mesh().n_cells();
    let (mut tn, mut tj) = (vec![0.0; nf], vec![0.0; 3 * nf]);
    field.transport_into(q, &mut tn, &mut tj).unwrap();
    let n = comp.len();
    let cn: Vec<f64> = (0..n).map(|i| tn[comp.cell(i)]).collect();
    let mut cj = vec![0.0; 3 * n];
    for i in 0..n {
        for a in 0..3 {
            cj[a * n + i] = tj[a * nf + comp.cell(i)];
        }
    }
    let mut s = vec![0.0; n];
    let share = 250.0 / comp.inlet().len() as f64;
    for &i in comp.inlet() {
        s[i as usize] = share;
    }
    (cn, cj, s)
}

fn generator(comp: &Compartments, closure: &mut FluxClosure, p: &FluxClosureParams) -> Generator {
    let mut g = Generator::new(comp, false);
    let mut fk = vec![(0.0, 0.0); comp.faces().len()];
    let mut ok = vec![0.0; comp.outlet().len()];
    closure.rates(p, &mut fk, &mut ok);
    g.fill_rates(comp, &fk, &ok);
    g
}

/// 150 rpm with the nominal feed (250 /s, half material 1) from empty for `t_end_s`.
fn constant_150(t_end_s: f64) -> Scenario {
    Scenario {
        schedule: RpmSchedule::constant(150.0).unwrap(),
        feed: Feed::constant(250.0, 0.5),
        t_end_s,
        initial_per_compartment: [0.0; 2],
    }
}

const Q: Query = Query {
    prev_rpm: 150.0,
    rpm: 150.0,
    t_since_change_s: 100.0,
};

/// The compartments, the closure projected at `Q` and the nominal source of the test
/// field of `seed`.
fn projected(seed: u64) -> (Compartments, FluxClosure, Vec<f64>) {
    let mut field = blender_with_counts(seed);
    let comp = comp_of(&field);
    let (cn, cj, s) = inputs(&mut field, &comp, Q);
    let mut closure = FluxClosure::new(&comp);
    closure.project(&cn, &cj, &s).unwrap();
    (comp, closure, s)
}

#[test]
fn projection_conserves_and_the_predicted_counts_are_the_steady_state() {
    for seed in 1..6 {
        let (comp, mut closure, s) = projected(seed);
        assert!(
            closure.stats.defect_before > 1e-3,
            "the first guess is not conservative"
        );
        assert!(closure.stats.defect_after < 1e-9, "{:?}", closure.stats);
        // No clipping of rates: the closed form is exact.
        for p in [
            FluxClosureParams {
                max_rate_per_s: Some(f64::INFINITY),
                ..Default::default()
            },
            FluxClosureParams {
                exchange_m2_s: 1e-3,
                max_rate_per_s: Some(f64::INFINITY),
                ..Default::default()
            },
        ] {
            let g = generator(&comp, &mut closure, &p);
            // A N + s = 0 at the predicted counts, compartment by compartment.
            let nr = g.n_rows();
            let mut x = vec![0.0; nr];
            x[..comp.len()].copy_from_slice(&closure.n);
            let mut y = vec![0.0; nr];
            g.apply(&x, &mut y);
            for i in 0..comp.len() {
                assert!(
                    (y[i] + s[i]).abs() < 1e-9 * 250.0,
                    "seed {seed} compartment {i}: A N + s = {}",
                    y[i] + s[i]
                );
            }
            // The outlet bin receives exactly the feed.
            assert!((y[comp.len()] - 250.0).abs() < 1e-9 * 250.0);
        }
    }
}

/// With the rate bound active, the steady state still carries the projected flows: a
/// bounded compartment holds `N K / k_max` (its total outflow rate `K` at the predicted
/// count), every other one its predicted count, and `A N* + s = 0` row by row.
#[test]
fn a_bounded_compartment_keeps_the_projected_flows() {
    for seed in 1..6 {
        let (comp, mut closure, s) = projected(seed);
        let unbounded = FluxClosureParams {
            max_rate_per_s: Some(f64::INFINITY),
            ..Default::default()
        };
        let g0 = generator(&comp, &mut closure, &unbounded);
        let n = comp.len();
        // Total outflow rate of every compartment without the bound.
        let total: Vec<f64> = g0.diag()[..n].iter().map(|d| -d).collect();
        let mut sorted = total.clone();
        sorted.sort_by(f64::total_cmp);
        // A bound that a quarter of the compartments exceed.
        let kmax = sorted[3 * n / 4];
        let bounded = FluxClosureParams {
            max_rate_per_s: Some(kmax),
            ..Default::default()
        };
        let g = generator(&comp, &mut closure, &bounded);
        assert!(
            closure.stats.rate_limited as usize >= n / 5,
            "{:?}",
            closure.stats
        );
        let nr = g.n_rows();
        let mut x = vec![0.0; nr];
        for i in 0..n {
            x[i] = closure.n[i] * (total[i] / kmax).max(1.0);
        }
        let mut y = vec![0.0; nr];
        g.apply(&x, &mut y);
        for i in 0..n {
            assert!(
                (y[i] + s[i]).abs() < 1e-9 * 250.0,
                "seed {seed} compartment {i}: A N* + s = {}",
                y[i] + s[i]
            );
        }
        assert!((y[n] - 250.0).abs() < 1e-9 * 250.0);
    }
}

#[test]
fn a_bed_predicted_to_rise_faster_than_the_feed_discharges_nothing_and_says_so() {
    let mut field = blender_with_counts(2);
    let comp = comp_of(&field);
    let (cn, cj, s) = inputs(&mut field, &comp, Q);
    let mut closure = FluxClosure::new(&comp);
    closure.project(&cn, &cj, &s).unwrap();
    assert!(!closure.stats.no_outflow && closure.stats.defect_after < 1e-9);
    // The predicted counts rise at twice the feed in the inlet compartments: continuity
    // would need an inflow through the outlet, so every outlet face closes.
    let rising: Vec<f64> = s.iter().map(|v| -v).collect();
    closure.project(&cn, &cj, &rising).unwrap();
    assert!(closure.stats.no_outflow, "{:?}", closure.stats);
    assert!(closure.outlet_flux.iter().all(|g| *g == 0.0));
    // What remains is a defect of the order of the fluxes (the scale without a positive
    // feed), not round-off.
    assert!(closure.stats.defect_after > 1e-2, "{:?}", closure.stats);
}

/// Compartments reachable from the inlets through positive rates must all reach an open
/// outlet: no trap.
#[test]
fn no_trap_for_any_predicted_field() {
    for seed in 1..40 {
        let mut rng = Lcg(seed * 7919);
        let mut field = blender_with_counts(seed);
        let comp = comp_of(&field);
        let (cn, mut cj, s) = inputs(&mut field, &comp, Q);
        // Adversarial flux densities: random signs and sizes, including every cell's
        // flow pointing into walls (what makes the velocity closure trap).
        for v in &mut cj {
            *v = (rng.next() - 0.5) * 50.0;
        }
        let mut closure = FluxClosure::new(&comp);
        closure.project(&cn, &cj, &s).unwrap();
        assert!(closure.stats.defect_after < 1e-9, "{:?}", closure.stats);
        let p = FluxClosureParams::default();
        let g = generator(&comp, &mut closure, &p);
        let n = comp.len();
        // Out-neighbours of every compartment: rows of the generator hold in-flows.
        let mut out: Vec<Vec<usize>> = vec![Vec::new(); n];
        for i in 0..n {
            for (j, k) in g.row(i) {
                if j < n && k > 0.0 {
                    out[j].push(i);
                }
            }
        }
        let exits: Vec<bool> = (0..n).map(|i| g.outlet_rate()[i] > 0.0).collect();
        let mut seen = vec![false; n];
        let mut stack: Vec<usize> = comp.inlet().iter().map(|&i| i as usize).collect();
        while let Some(i) = stack.pop() {
            if std::mem::replace(&mut seen[i], true) {
                continue;
            }
            stack.extend(out[i].iter().copied());
        }
        for start in (0..n).filter(|&i| seen[i]) {
            let mut vis = vec![false; n];
            let mut st = vec![start];
            let mut found = false;
            while let Some(i) = st.pop() {
                if exits[i] {
                    found = true;
                    break;
                }
                if std::mem::replace(&mut vis[i], true) {
                    continue;
                }
                st.extend(out[i].iter().copied());
            }
            assert!(
                found,
                "seed {seed}: compartment {start} cannot reach the outlet"
            );
        }
    }
}

/// The blender of `blender_with_counts(3)` with its predicted total at `Q`, and flux-closure
/// PBM settings with `flux`.
fn settled_case(flux: FluxClosureParams) -> (TestField, f64, PbmParams) {
    let mut field = blender_with_counts(3);
    let comp = comp_of(&field);
    let expected: f64 = (0..comp.len())
        .map(|i| inputs(&mut field, &comp, Q).0[i])
        .sum();
    let params = PbmParams {
        compartments: CompartmentParams {
            housing_radius_m: Some(0.05),
            ..Default::default()
        },
        closure: Closure::Flux,
        flux,
        ..PbmParams::default()
    };
    (field, expected, params)
}

#[test]
fn simulated_holdup_settles_to_the_predicted_total() {
    let (mut field, expected, params) = settled_case(FluxClosureParams {
        max_rate_per_s: Some(f64::INFINITY),
        ..Default::default()
    });
    let scenario = constant_150(400.0);
    let run = simulate(&mut field, &params, &scenario).unwrap();
    assert!(run.health.mass_balance_rel_error < 1e-10);
    assert!(run.health.min_count >= 0.0);
    let rel = (run.health.holdup - expected).abs() / expected;
    assert!(
        rel < 1e-6,
        "hold-up {} against {expected}",
        run.health.holdup
    );
}

#[test]
fn outlet_saturation_bounds_the_discharge_of_an_excess_and_keeps_the_steady_state() {
    let with = |beta: f64| FluxClosureParams {
        outlet_saturation: beta,
        ..Default::default()
    };
    let (mut field, expected, free_params) = settled_case(with(f64::INFINITY));
    let (_, _, bounded_params) = settled_case(with(1.5));
    // Start far above the predicted counts: 200 particles of each material everywhere.
    let scenario = Scenario {
        initial_per_compartment: [200.0; 2],
        ..constant_150(1200.0)
    };
    let peak = |run: &pbm::run::Run| {
        run.records
            .iter()
            .map(|r| r.outlet_flow_per_s[0] + r.outlet_flow_per_s[1])
            .fold(0.0f64, f64::max)
    };
    let free = simulate(&mut field, &free_params, &scenario).unwrap();
    let bounded = simulate(&mut field, &bounded_params, &scenario).unwrap();
    for run in [&free, &bounded] {
        assert!(run.health.mass_balance_rel_error < 1e-10);
        assert!(run.health.min_count >= 0.0);
    }
    // The settled outflow is the feed (250 /s). The free outlets discharge the excess at
    // once (11,800 /s at the peak); saturated at 1.5, what the outlet compartments hold
    // beyond 1.5 times their predicted counts leaves at 1.5 times the predicted flux, but
    // what flows in from upstream passes on, and here most of the excess is upstream
    // (10,700 /s).
    assert!(
        peak(&bounded) < 0.95 * peak(&free),
        "{} {}",
        peak(&free),
        peak(&bounded)
    );
    // Both settle to the predicted counts.
    for run in [&free, &bounded] {
        let rel = (run.health.holdup - expected).abs() / expected;
        assert!(
            rel < 1e-4,
            "hold-up {} against {expected}",
            run.health.holdup
        );
    }
}

/// A feed above `β` times the outflow the projection assumed (the transport fields' own
/// feed, 250 /s) cannot leave through outlets that discharge at most `β G` each; the
/// outlets pass on what flows in, so the run settles, with the outflow equal to the feed.
#[test]
fn a_feed_above_the_saturated_discharge_still_settles() {
    let (mut field, _, params) = settled_case(FluxClosureParams {
        outlet_saturation: 1.5,
        ..Default::default()
    });
    let scenario = Scenario {
        feed: Feed::constant(600.0, 0.5),
        ..constant_150(600.0)
    };
    let run = simulate(&mut field, &params, &scenario).unwrap();
    assert!(run.health.mass_balance_rel_error < 1e-10);
    let total = |r: &pbm::Record| r.holdup[0] + r.holdup[1];
    let last = run.records.last().unwrap();
    let earlier = &run.records[run.records.len() - 1001];
    let out = last.outlet_flow_per_s[0] + last.outlet_flow_per_s[1];
    assert!((out - 600.0).abs() < 1e-3 * 600.0, "outflow {out}");
    assert!(
        (total(last) - total(earlier)).abs() < 1e-3 * total(last),
        "hold-up {} after 500 s, {} after 600 s",
        total(earlier),
        total(last)
    );
}

/// At a settled level the ages of the particles discharged in a window are the RTD: their
/// mean from the age moments is the tracer pulse's τ and the hold-up over the outflow
/// (Little's law), and their variance the pulse's.
#[test]
fn exit_ages_at_a_settled_level_are_the_tracer_rtd() {
    let (mut field, _, mut params) = settled_case(FluxClosureParams::default());
    params.reports.exit_ages = true;
    params.reports.tracer = Some(pbm::TracerPulse {
        t_s: 300.0,
        particles: 100.0,
    });
    let run = simulate(&mut field, &params, &constant_150(900.0)).unwrap();
    let rtd = run.rtd.as_ref().unwrap();
    let rec = |t: f64| run.records.iter().find(|r| r.t_s >= t - 1e-9).unwrap();
    let (mean, var) = pbm::report::exit_age_window(rec(600.0), rec(900.0)).unwrap();
    let last = run.records.last().unwrap();
    let little =
        (last.holdup[0] + last.holdup[1]) / (last.outlet_flow_per_s[0] + last.outlet_flow_per_s[1]);
    assert!((mean / little - 1.0).abs() < 1e-6, "{mean} vs H/Q {little}");
    assert!(
        (mean / rtd.mean_s - 1.0).abs() < 1e-3,
        "{mean} vs {}",
        rtd.mean_s
    );
    assert!(
        (var / rtd.variance_s2 - 1.0).abs() < 1e-2,
        "{var} vs {}",
        rtd.variance_s2
    );
    // Without the request nothing is carried.
    params.reports.exit_ages = false;
    params.reports.tracer = None;
    let run = simulate(&mut field, &params, &constant_150(10.0)).unwrap();
    assert!(run.records.iter().all(|r| r.exit_age_moments.is_none()));
}

/// Evaluating the transport every 0.5 s and interpolating the rates between keeps
/// conservation, positivity and the steady state, evaluates a fifth as often, reports its
/// error estimate, and stays close to the run that evaluates every step.
#[test]
fn interpolating_the_transport_between_evaluations_keeps_the_steady_state() {
    let (mut field, expected, every_step) = settled_case(FluxClosureParams::default());
    let (_, _, interp) = settled_case(FluxClosureParams {
        transport_every_s: Some(0.5),
        ..Default::default()
    });
    let scenario = change_ramp_settle();
    let a = simulate(&mut field, &every_step, &scenario).unwrap();
    let b = simulate(&mut field, &interp, &scenario).unwrap();
    assert!(b.health.mass_balance_rel_error < 1e-10);
    assert!(b.health.min_count >= 0.0);
    assert!(b.health.transport_interpolated > 0);
    assert!(
        5 * b.health.field_evaluations < 2 * a.health.field_evaluations,
        "{} against {}",
        b.health.field_evaluations,
        a.health.field_evaluations
    );
    assert!(a.health.transport_interp_error.to_bits() == 0f64.to_bits());
    let e = b.health.transport_interp_error;
    assert!(e.is_finite() && e >= 0.0, "{e}");
    close_to_every_step(&a, &b, expected);
}

#[test]
fn stiff_schedule_stays_conservative_and_non_negative() {
    let mut field = blender_with_counts(5);
    let params = PbmParams {
        compartments: CompartmentParams {
            housing_radius_m: Some(0.05),
            ..Default::default()
        },
        closure: Closure::Flux,
        flux: FluxClosureParams {
            exchange_m2_s: 5e-3,
            ..Default::default()
        },
        ..PbmParams::default()
    };
    let pt = |t_s, rpm, ramp| RpmPoint { t_s, rpm, ramp };
    let schedule = RpmSchedule::new(vec![
        pt(0.0, 300.0, false),
        pt(5.0, 30.0, false),
        pt(10.0, 30.0, true),
        pt(12.0, 300.0, false),
    ])
    .unwrap();
    let scenario = Scenario {
        schedule,
        feed: Feed::constant(250.0, 0.5),
        t_end_s: 30.0,
        initial_per_compartment: [0.0; 2],
    };
    let run = simulate(&mut field, &params, &scenario).unwrap();
    assert!(run.health.mass_balance_rel_error < 1e-10);
    assert!(run.health.min_count >= -1e-12);
    assert!(run.health.flux_defect_after < 1e-9);
}

#[test]
fn flux_closure_without_transport_fields_is_refused() {
    let mut field = TestField::blender();
    let params = PbmParams {
        closure: Closure::Flux,
        ..PbmParams::default()
    };
    let scenario = constant_150(1.0);
    let err = simulate(&mut field, &params, &scenario).unwrap_err();
    assert!(err.to_string().contains("transport"), "{err}");
}

/// A field source that counts its transport evaluations.
struct Counting {
    inner: TestField,
    calls: u64,
    /// Hold the transport fields constant from this time since the change, and say so
    /// through `transport_settled_s` when `announce` is set.
    settled_from: Option<f64>,
    announce: bool,
}

impl VelocityField for Counting {
    fn mesh(&self) -> &field::Mesh {
        self.inner.mesh()
    }
    fn rpm_range(&self) -> (f64, f64) {
        self.inner.rpm_range()
    }
    fn settling_horizon_s(&self) -> f64 {
        self.inner.settling_horizon_s()
    }
    fn is_active(&self, cell: usize) -> bool {
        self.inner.is_active(cell)
    }
    fn velocity_into(&mut self, q: Query, out: &mut [f64]) -> field::Result<field::FieldStatus> {
        self.inner.velocity_into(q, out)
    }
    fn has_transport(&self) -> bool {
        self.inner.has_transport()
    }
    fn carries_transport(&self, cell: usize) -> bool {
        self.inner.carries_transport(cell)
    }
    fn transport_feed_rate(&self) -> f64 {
        self.inner.transport_feed_rate()
    }
    fn transport_settled_s(&self, _rpm: f64) -> Option<f64> {
        self.settled_from.filter(|_| self.announce)
    }
    fn transport_into(
        &mut self,
        q: Query,
        n: &mut [f64],
        j: &mut [f64],
    ) -> field::Result<field::FieldStatus> {
        self.calls += 1;
        let q = match self.settled_from {
            Some(t) => Query {
                t_since_change_s: q.t_since_change_s.min(t),
                ..q
            },
            None => q,
        };
        self.inner.transport_into(q, n, j)
    }
}

/// 150 rpm for 10 s, then 220 rpm for 10 s, under the nominal feed, with the flux closure.
fn two_holds() -> (Scenario, PbmParams) {
    let sc = Scenario {
        schedule: RpmSchedule::steps(&[(0.0, 150.0), (10.0, 220.0)]).unwrap(),
        feed: Feed::constant(250.0, 0.5),
        t_end_s: 20.0,
        initial_per_compartment: [0.0; 2],
    };
    let mut p = PbmParams::default();
    p.compartments.housing_radius_m = Some(0.05);
    p.closure = Closure::Flux;
    (sc, p)
}

#[test]
fn the_forward_difference_reuses_the_evaluations_of_later_steps() {
    // Never settled: every step is transient and needs the field at q and q + 0.5 s; the
    // latter is the query of the step 5 later, so each query is evaluated once.
    let mut f = Counting {
        inner: blender_with_counts(3).with_horizon(1e9),
        calls: 0,
        settled_from: None,
        announce: false,
    };
    let (sc, p) = two_holds();
    let run = simulate(&mut f, &p, &sc).unwrap();
    let h = &run.health;
    assert_eq!(h.field_evaluations, 200);
    // 2 per step without reuse; with it, 1 per step plus the first 5 steps of each of the
    // two holds.
    assert_eq!(f.calls, 200 + 2 * 5, "{} calls", f.calls);
    assert_eq!(h.transport_cache_hits, 2 * 200 - f.calls);
    assert!(h.mass_balance_rel_error < 1e-12 && h.min_count >= 0.0);
}

#[test]
fn reusing_the_evaluation_once_the_transport_fields_settle_changes_nothing() {
    // The same field, held constant from 3 s after each change, once announced through
    // `transport_settled_s` and once not: the runs must agree bit for bit, the announced
    // one with fewer evaluations (none past 3 s of each 10 s hold).
    let (sc, p) = two_holds();
    let run = |announce: bool| {
        let mut f = Counting {
            // A 2 s transient: the fields change until the hold at 3 s.
            inner: blender_with_counts(5).with_horizon(1e9).with_transient(2.0),
            calls: 0,
            settled_from: Some(3.0),
            announce,
        };
        simulate(&mut f, &p, &sc).unwrap()
    };
    let (plain, reused) = (run(false), run(true));
    assert_eq!(plain.health.field_evaluations, 200);
    assert!(
        reused.health.field_evaluations < 80,
        "{} evaluations",
        reused.health.field_evaluations
    );
    assert_eq!(
        plain.health.field_evaluations,
        reused.health.field_evaluations + reused.health.field_reuses
    );
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&plain.final_state), bits(&reused.final_state));
    assert!(plain.records == reused.records);
}

/// Holding each transport evaluation over 0.5 s and taking the interval's steps from one
/// series keeps conservation, positivity, a record every step and the steady state, needs
/// fewer products than the steps taken one by one, reports the held rates' change, and
/// stays close to the run that evaluates every step; it refuses what it cannot hold.
#[test]
fn holding_the_transport_over_an_interval_keeps_the_steady_state() {
    let (mut field, expected, every_step) = settled_case(FluxClosureParams::default());
    let (_, _, held) = settled_case(FluxClosureParams {
        transport_every_s: Some(0.5),
        transport_hold: true,
        ..Default::default()
    });
    let scenario = change_ramp_settle();
    let a = simulate(&mut field, &every_step, &scenario).unwrap();
    let b = simulate(&mut field, &held, &scenario).unwrap();
    assert!(b.health.mass_balance_rel_error < 1e-10);
    assert!(b.health.min_count >= 0.0);
    assert_eq!(a.records.len(), b.records.len());
    assert!(a
        .records
        .iter()
        .zip(&b.records)
        .all(|(x, y)| x.t_s == y.t_s));
    assert!(b.health.transport_held > 0);
    assert!(
        b.health.matvecs < a.health.matvecs,
        "{} against {}",
        b.health.matvecs,
        a.health.matvecs
    );
    assert!(5 * b.health.field_evaluations < 2 * a.health.field_evaluations);
    let e = b.health.transport_hold_error;
    assert!(e.is_finite() && e > 0.0, "{e}");
    assert!(a.health.transport_hold_error.to_bits() == 0f64.to_bits());
    close_to_every_step(&a, &b, expected);
    // Without the interval, under the capacity closure or another integrator: refused.
    let (_, _, mut bad) = settled_case(FluxClosureParams {
        transport_hold: true,
        ..Default::default()
    });
    assert!(simulate(&mut field, &bad, &scenario).is_err());
    bad.flux.transport_every_s = Some(0.5);
    bad.capacity = Some(pbm::Capacity::sphere(4e-3, 0.6));
    let err = simulate(&mut field, &bad, &scenario)
        .unwrap_err()
        .to_string();
    assert!(err.contains("capacity closure"), "{err}");
    bad.capacity = None;
    bad.integrator = pbm::Integrator::BackwardEuler { max_step_s: None };
    assert!(simulate(&mut field, &bad, &scenario).is_err());
}

/// A change, a ramp and a settled end at 150 rpm, 600 s.
fn change_ramp_settle() -> Scenario {
    let pt = |t_s, rpm, ramp| RpmPoint { t_s, rpm, ramp };
    let schedule = RpmSchedule::new(vec![
        pt(0.0, 250.0, false),
        pt(20.0, 120.0, true),
        pt(40.0, 150.0, false),
    ])
    .unwrap();
    Scenario {
        schedule,
        ..constant_150(600.0)
    }
}

/// Run `b` ends at the `expected` steady hold-up (to 1e-4) and stays within 2 % of run `a`
/// (every step evaluated) at every record.
fn close_to_every_step(a: &pbm::Run, b: &pbm::Run, expected: f64) {
    let rel = (b.health.holdup - expected).abs() / expected;
    assert!(rel < 1e-4, "hold-up {} against {expected}", b.health.holdup);
    let total = |r: &pbm::Record| r.holdup[0] + r.holdup[1];
    let worst = a
        .records
        .iter()
        .zip(&b.records)
        .map(|(x, y)| (total(x) - total(y)).abs() / total(x).max(1.0))
        .fold(0.0f64, f64::max);
    assert!(worst < 0.02, "largest hold-up difference {worst}");
}
