//! Cost of the PBM on the analytic test field (`pbm::test_field::TestField`, a stand-in for
//! a fitted ROM): one coupling step (field evaluation, interpolation, assembly, exact
//! exponential) on 6³ and 24³, and one 90 s scenario at dt = 0.1 s with the field evaluated
//! at every step, without and (`…_capacity`) with the capacity closure (2 mm spheres at a
//! packing fraction of 0.6: N_max ≈ 660 per whole cell, which the hold-up reaches, so the
//! generator is re-gated at every step).

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use field::{Query, VelocityField};

mod common;
use common::ten_changes_90s;
use pbm::flux::Generator;
use pbm::integrate::{equal_shares, Source, Stepper};
use pbm::mesh::Compartments;
use pbm::prelude::*;

fn cube(n: usize) -> field::Mesh {
    pbm::test_field::cube_mesh(n, 0.1)
}

/// The full-blender test field, never settled (evaluated at every step).
fn field() -> TestField {
    TestField::blender().with_horizon(1e9)
}

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("pbm_step_test_field");
    g.sample_size(20).measurement_time(Duration::from_secs(3));
    for n in [6usize, 24] {
        let mut f = field();
        let params = CompartmentParams {
            mesh: Some(cube(n)),
            housing_radius_m: Some(0.05),
            ..Default::default()
        };
        let comp = Compartments::new(&params, &f).unwrap();
        let mut gen = Generator::new(&comp, false);
        let nr = gen.n_rows();
        let mut fu = vec![0.0; 3 * comp.field_n_cells()];
        let mut cu = vec![0.0; 3 * comp.len()];
        let mut state = vec![1.0; 2 * nr];
        let mut stepper = Stepper::new(Integrator::Uniformization);
        let rates = [995.0, 995.0];
        let shares = equal_shares(comp.inlet().len(), rates.len());
        let mut id = 0u64;
        g.bench_with_input(
            BenchmarkId::new("uniformization_dt0.1_250rpm", format!("{n}^3")),
            &n,
            |b, _| {
                b.iter(|| {
                    let q = Query {
                        prev_rpm: 100.0,
                        rpm: 250.0,
                        t_since_change_s: 0.5,
                    };
                    f.velocity_into(black_box(q), &mut fu).unwrap();
                    comp.velocity_from_field(&fu, &mut cu);
                    gen.fill(&comp, &cu, FaceVelocity::Average);
                    id += 1;
                    let src = Source {
                        inlet: comp.inlet(),
                        rates: &rates,
                        shares: &shares,
                    };
                    stepper
                        .advance(&gen, id, src, &mut state, 0.1, 0.0)
                        .unwrap()
                })
            },
        );
    }
    g.finish();
}

fn scenario(c: &mut Criterion) {
    let mut g = c.benchmark_group("pbm_scenario_test_field");
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    let sc = ten_changes_90s();
    let mut params = PbmParams::default();
    params.compartments.housing_radius_m = Some(0.05);
    for integrator in [
        Integrator::Uniformization,
        Integrator::BackwardEuler { max_step_s: None },
    ] {
        params.integrator = integrator;
        let name = integrator.label().0;
        g.bench_function(BenchmarkId::new(format!("90s_dt0.1_{name}"), "6^3"), |b| {
            b.iter(|| {
                let mut f = field();
                let run = simulate(&mut f, black_box(&params), black_box(&sc)).unwrap();
                assert_eq!(run.health.field_evaluations, 900);
                run.health.holdup
            })
        });
    }
    let mut params = params.clone();
    params.integrator = Integrator::Uniformization;
    params.capacity = Some(Capacity::sphere(2e-3, 0.6));
    g.bench_function(
        BenchmarkId::new("90s_dt0.1_uniformization_capacity", "6^3"),
        |b| {
            b.iter(|| {
                let mut f = field();
                let run = simulate(&mut f, black_box(&params), black_box(&sc)).unwrap();
                assert!(run.health.max_fill_ratio > 0.5);
                run.health.holdup
            })
        },
    );
    g.finish();
}

/// The 90 s scenario on 6³ with the state taken at `frames` evenly spaced stops (a copy of
/// both materials' counts each): one pass, so the time grows with the frames only by the
/// copies (what `derom run` does for VTK frames, less the text formatting).
fn frames(c: &mut Criterion) {
    let mut g = c.benchmark_group("pbm_scenario_frames");
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    let sc = ten_changes_90s();
    let mut params = PbmParams::default();
    params.compartments.housing_radius_m = Some(0.05);
    for n_frames in [1usize, 10, 100, 900] {
        let every = sc.t_end_s / n_frames as f64;
        let stops: Vec<f64> = (0..=n_frames).map(|k| k as f64 * every).collect();
        g.bench_with_input(
            BenchmarkId::new("90s_dt0.1_frames", n_frames),
            &stops,
            |b, stops| {
                b.iter(|| {
                    let mut f = field();
                    let mut taken: Vec<Vec<f64>> = Vec::new();
                    let mut next = 0usize;
                    let mut obs =
                        |s: &pbm::Simulation<'_>| -> Result<(), pbm::simulation::ObserverError> {
                            if stops
                                .get(next)
                                .is_some_and(|&t| (t - s.t_s()).abs() < 1e-9 * t.max(1.0))
                            {
                                let mut v = s.counts(0).to_vec();
                                v.extend_from_slice(s.counts(1));
                                taken.push(v);
                                next += 1;
                            }
                            Ok(())
                        };
                    let sim = pbm::Simulation::with_stops(&mut f, &params, &sc, stops).unwrap();
                    let run = sim.run(&mut obs).unwrap();
                    assert_eq!(taken.len(), stops.len());
                    run.health.holdup
                })
            },
        );
    }
    g.finish();
}

criterion_group!(benches, step, scenario, frames);
criterion_main!(benches);
