//! The PBM driven by a fitted ROM: the 90 s scenario of `pbm`'s bench (rpm alternating
//! 80 ↔ 220 every 9 s, feed 1,990 /s at 50 %, dt = 0.1 s, the field evaluated at every
//! step) on a ROM fitted to a synthetic analytic field of the full-blender shape
//! (6 × 6 × 6 cells, 50 rpm levels × 40 samples = 2,000 samples; `dem::synthetic`, not DEM
//! data): the cost is that of the real ROM path, whatever the field's values.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use pbm::prelude::*;

#[path = "../pbm/benches/common/mod.rs"]
mod common;
use common::ten_changes_90s;

fn scenario_rom(c: &mut Criterion) {
    let spec = dem::synthetic::bench_spec();
    let mut ds = dem::synthetic::dataset(&spec);
    ds.mesh.lo = [0.0, -0.05, -0.05];
    ds.mesh.hi = [0.33, 0.05, 0.05];
    ds.mesh.periodic_x = false;
    let fitted = rom::model::RomParams::default().fit(&ds, None).unwrap();
    let sc = ten_changes_90s();
    let mut params = PbmParams::default();
    params.compartments.housing_radius_m = Some(0.05);
    let mut g = c.benchmark_group("pbm_scenario_rom");
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    g.bench_function(BenchmarkId::new("90s_dt0.1_uniformization", "6^3"), |b| {
        b.iter(|| {
            let mut f = fitted.predictor();
            let run = simulate(&mut f, black_box(&params), black_box(&sc)).unwrap();
            run.health.holdup
        })
    });
    g.finish();
}

criterion_group!(benches, scenario_rom);
criterion_main!(benches);
