//! Criterion benchmarks of the ROM hot paths on a synthetic dataset of the full-blender
//! shape (6 × 6 × 6 cells, 50 rpm levels × 40 samples = 2,000 samples). Synthetic fields,
//! not DEM data: the cost depends on the shape, not on the values.

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use rom::cv::{cross_validate, Folds};
use rom::field::Query;
use rom::model::RomParams;
use rom::synthetic::{dataset, SyntheticSpec};

fn spec() -> SyntheticSpec {
    let levels = (0..50)
        .map(|i| 40.0 + ((i * 37) % 50) as f64 * 210.0 / 49.0)
        .collect();
    SyntheticSpec {
        mesh: (6, 6, 6),
        levels,
        samples_per_level: 40,
        ..Default::default()
    }
}

fn bench(c: &mut Criterion) {
    let ds = dataset(&spec());
    let params = RomParams::default();
    let n = ds.n_samples();
    let mut g = c.benchmark_group("rom");
    g.sample_size(10);
    g.bench_function(BenchmarkId::new("fit", n), |b| {
        b.iter(|| params.fit(black_box(&ds), None).unwrap())
    });
    g.bench_function(BenchmarkId::new("fit_plus_10fold_cv", n), |b| {
        b.iter(|| {
            let rom = params.fit(black_box(&ds), None).unwrap();
            let cv = cross_validate(black_box(&ds), &params, Folds::KFold { k: 10, seed: 1 });
            (rom.n_train, cv.unwrap())
        })
    });
    g.finish();
    let rom = params.fit(&ds, None).unwrap();
    let mut pr = rom.predictor();
    let mut out = vec![0.0; 3 * ds.n_cells()];
    let q = Query {
        prev_rpm: 100.0,
        rpm: 163.0,
        t_since_change_s: 1.37,
    };
    let mut g = c.benchmark_group("rom_predict");
    g.bench_function(BenchmarkId::new("full_field_and_rsd", n), |b| {
        b.iter(|| {
            pr.predict_into(black_box(q), &mut out).unwrap();
            black_box(pr.rsd(black_box(q)).unwrap())
        })
    });
    g.bench_function(BenchmarkId::new("full_field_with_variance", n), |b| {
        b.iter(|| black_box(rom.predict_scores_with_variance(black_box(q)).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
