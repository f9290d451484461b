//! Criterion benchmarks of the ROM hot paths on a synthetic dataset of the full-blender
//! shape (6 × 6 × 6 cells, 50 rpm levels × 40 samples = 2,000 samples). Synthetic fields,
//! not DEM data: the cost depends on the shape, not on the values.
//!
//! The `machine` group is a roofline reference for this machine (per core): a dot product of
//! two f64 vectors whose pair fits in L1 (48 KiB per core here), L2 (2 MiB per core), L3 or
//! only DRAM (the VM reports a 480 MiB L3), reported as bytes read per second, and an
//! add-multiply kernel on registers/L1, reported as flops per second, as built (baseline
//! x86-64, SSE2 `mulpd` + `addpd`, what the crates' own code compiles to).

use std::time::Duration;

use criterion::{
    black_box, criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use dem::synthetic::{bench_spec, dataset};
use field::Query;
use rom::cv::{cross_validate, Folds};
use rom::model::RomParams;

fn bench(c: &mut Criterion) {
    let ds = dataset(&bench_spec());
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
    // One Kriging surface: the first score group (its correlations r and one dot per
    // output; the inputs scaled as the predictor does).
    let group = &rom.groups[0].kriging;
    let mut ws = rom::kriging::Workspace::default();
    let mut kout = vec![0.0; group.n_outputs()];
    let x = [q.prev_rpm, q.rpm, q.t_since_change_s];
    let kq = &x[3 - group.dims()..];
    g.bench_function(BenchmarkId::new("kriging_one_group", n), |b| {
        b.iter(|| {
            group.predict_into(black_box(kq), &mut ws, &mut kout);
            black_box(kout[0])
        })
    });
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

/// Dot product with 16 independent accumulators: enough to hide the add latency, so the
/// loads set the pace at every cache level.
fn dot16(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 16];
    for (x, y) in a.chunks_exact(16).zip(b.chunks_exact(16)) {
        for k in 0..16 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum()
}

/// `N` independent chains `x ← x·a + b`, `reps` times: 2 `N` `reps` flops, no memory
/// traffic once `x` sits in registers or L1.
fn mul_add_chains<const N: usize>(x: &mut [f64; N], a: f64, b: f64, reps: usize) {
    for _ in 0..reps {
        for v in x.iter_mut() {
            *v = *v * a + b;
        }
    }
}

fn machine(c: &mut Criterion) {
    let mut g = c.benchmark_group("machine");
    // Size of each of the two vectors (bytes).
    for (level, bytes) in [
        ("L1", 16usize << 10),
        ("L2", 512 << 10),
        ("L3", 4 << 20),
        ("DRAM", 512 << 20),
    ] {
        let n = bytes / 8;
        g.throughput(Throughput::Bytes(2 * bytes as u64));
        if level == "DRAM" {
            g.sample_size(10)
                .sampling_mode(SamplingMode::Flat)
                .measurement_time(Duration::from_secs(4));
        }
        // Allocated on the first call only, so a filtered-out size costs nothing.
        let mut data: Option<(Vec<f64>, Vec<f64>)> = None;
        let size = if bytes >= 1 << 20 {
            format!("{}MiB", bytes >> 20)
        } else {
            format!("{}KiB", bytes >> 10)
        };
        let id = BenchmarkId::new("dot_f64", format!("{level}_2x{size}"));
        g.bench_function(id, |bch| {
            let (a, b) = data.get_or_insert_with(|| (vec![1.0; n], vec![0.5; n]));
            let (a, b) = (&a[..], &b[..]);
            bch.iter(|| dot16(black_box(a), black_box(b)))
        });
    }
    g.sampling_mode(SamplingMode::Auto)
        .sample_size(100)
        .measurement_time(Duration::from_secs(5));
    const REPS: usize = 10_000;
    let flops = |n: usize| Throughput::Elements((2 * n * REPS) as u64);
    g.throughput(flops(32));
    g.bench_function("mul_add_sse2_32chains", |bch| {
        let mut x = [1.0; 32];
        bch.iter(|| mul_add_chains(black_box(&mut x), black_box(0.999_999), 1e-6, REPS))
    });
    g.finish();
}

criterion_group!(benches, machine, bench);
criterion_main!(benches);
