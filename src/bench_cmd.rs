//! `derom bench integrators SCENARIO`: the work-precision table of the PBM integrators on a
//! scenario's own ROM field, schedule and feed, on its mesh and on finer meshes (the field
//! trilinearly interpolated onto them).
//!
//! Errors are against exact uniformization with the same coupling (same steps, same field
//! samples): the largest hold-up error relative to the largest hold-up, and the largest
//! absolute error of the outlet material-1 fraction, over all records.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use pbm::precision::{default_cases, work_precision, WorkPrecisionRow};

use crate::run_cmd::{prepare, Prepared};

/// Arguments of `derom bench`.
#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Work-precision table of the PBM integrators (error against wall time).
    Integrators(IntegratorsArgs),
    /// The real model's costs: model load, one field and one transport prediction, one PBM
    /// step, the scenario end to end, and the ratio to the DEM wall time of the same
    /// schedule (a `dem_schedule` scenario).
    Pipeline(PipelineArgs),
    /// The Kriging fit on synthetic data of N samples (segments of a blade-speed design,
    /// smooth outputs plus noise; not DEM data): wall time, peak memory, the solver path
    /// taken and the held-out error against the noise-free truth.
    Fit(FitBenchArgs),
}

#[derive(Args)]
struct FitBenchArgs {
    /// Training samples (segments of 420 samples, 0.1 s apart).
    #[arg(long, default_value_t = 100_000)]
    samples: usize,
    /// Outputs fitted together (one shared correlation).
    #[arg(long, default_value_t = 8)]
    outputs: usize,
    /// Basis samples of the low-rank approximation (`auto` solver).
    #[arg(long, default_value_t = rom::kriging::AUTO_RANK)]
    rank: usize,
    /// Largest dense block solved exactly.
    #[arg(long, default_value_t = rom::kriging::AUTO_MAX_EXACT)]
    max_exact: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct PipelineArgs {
    /// Scenario file (its first run is used), e.g. `scenarios/compare-dem-a.toml`.
    scenario: PathBuf,
    /// Repetitions of each timed part (the median is reported).
    #[arg(long, default_value_t = 5)]
    reps: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct IntegratorsArgs {
    /// Scenario file (its first run is used).
    scenario: PathBuf,
    /// Cube meshes n x n x n to run, comma-separated (the scenario's own mesh if absent).
    #[arg(long, value_delimiter = ',')]
    meshes: Vec<usize>,
    /// End time (s) instead of the scenario's.
    #[arg(long)]
    t_end: Option<f64>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn print(rows: &[WorkPrecisionRow]) {
    print!("{}", pbm::precision::format_work_precision(rows));
}

/// Read a scenario that has a PBM run (not a `[validation]` one).
fn pbm_scenario(path: &std::path::Path) -> anyhow::Result<crate::scenario::Loaded> {
    let sc = crate::scenario::load(path)?;
    sc.check_schedule_sources()?;
    if sc.file.validation.is_some() {
        anyhow::bail!(
            "{}: a validation scenario has no PBM run",
            sc.path.display()
        );
    }
    Ok(sc)
}

/// Run `derom bench`.
pub fn run(a: BenchArgs) -> anyhow::Result<()> {
    let a = match a.what {
        BenchWhat::Integrators(a) => a,
        BenchWhat::Pipeline(p) => return pipeline(p),
        BenchWhat::Fit(f) => return fit_bench(f),
    };
    let sc = pbm_scenario(&a.scenario)?;
    if let Some(t) = a.t_end {
        if !(t.is_finite() && t > 0.0) {
            anyhow::bail!("--t-end {t}: must be a finite number > 0");
        }
    }
    if let Some(n) = a.meshes.iter().find(|&&n| n == 0 || n > 64) {
        anyhow::bail!("--meshes {n}: each must lie in 1..=64");
    }
    let Prepared {
        src,
        params,
        runs,
        feed,
        ..
    } = prepare(&sc)?;
    let r = &runs[0];
    let t_end_s = a.t_end.unwrap_or(r.t_end_s);
    let scen = pbm::Scenario {
        t_end_s,
        ..r.scenario(&feed, sc.file.pbm.initial_per_compartment)
    };
    let meshes: Vec<Option<usize>> = if a.meshes.is_empty() {
        vec![None]
    } else {
        a.meshes.iter().map(|&n| Some(n)).collect()
    };
    let mut out = Vec::new();
    for n in meshes {
        let mut p = params.clone();
        if let Some(n) = n {
            let own = &src.rom.mesh;
            if (own.nx, own.ny, own.nz) != (n, n, n) {
                // As `pbm.mesh` in a scenario: the flux closure and the slow-stay table read
                // the field's own cells, so another mesh runs the velocity closure.
                p.closure = pbm::Closure::Velocity;
                p.stay_phases = None;
            }
            p.compartments.mesh = Some(field::Mesh {
                nx: n,
                ny: n,
                nz: n,
                ..own.clone()
            });
        }
        let m = p
            .compartments
            .mesh
            .clone()
            .unwrap_or_else(|| src.rom.mesh.clone());
        let mut field = src.rom.predictor();
        let rows = work_precision(&mut field, &p, &scen, &default_cases(p.dt_s))
            .with_context(|| format!("work-precision on {} x {} x {}", m.nx, m.ny, m.nz))?;
        if !a.json {
            println!(
                "\n{} x {} x {} mesh, scenario {}, {} s, dt = {} s, {:?} closure",
                m.nx, m.ny, m.nz, sc.name, t_end_s, p.dt_s, p.closure
            );
            print(&rows);
        }
        out.push(
            serde_json::json!({"mesh": [m.nx, m.ny, m.nz], "closure": p.closure, "rows": rows}),
        );
    }
    if a.json {
        println!(
            "{}",
            serde_json::json!({"scenario": sc.name, "t_end_s": t_end_s, "tables": out})
        );
    }
    Ok(())
}

/// Median of `reps` timings (s) of `f`.
fn median_s(reps: usize, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<f64> {
    let mut t = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let t0 = std::time::Instant::now();
        f()?;
        t.push(t0.elapsed().as_secs_f64());
    }
    Ok(median(t))
}

/// The median of a non-empty sample (the upper one of an even count).
fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// `derom bench pipeline`.
fn pipeline(a: PipelineArgs) -> anyhow::Result<()> {
    use field::VelocityField;
    if a.reps == 0 || a.reps > 1000 {
        anyhow::bail!("--reps {}: must lie in 1..=1000", a.reps);
    }
    let sc = pbm_scenario(&a.scenario)?;
    // The first call fits or loads the model (and fills the cache); the timings below are
    // of a cached model, as every later run sees it.
    let Prepared {
        src,
        params,
        runs,
        feed,
        campaign,
    } = prepare(&sc)?;
    let load_s = median_s(a.reps, || prepare(&sc).map(|_| ()))?;
    let scen = runs[0].scenario(&feed, sc.file.pbm.initial_per_compartment);
    // The model file alone (format 2, read for prediction as a run reads it: the file the
    // model came from, or a copy saved here), and the first predictions of a freshly loaded
    // model, which build its line indices.
    let tmp = std::env::temp_dir().join(format!("derom-bench-{}.drom", std::process::id()));
    let file = match &src.model_file {
        Some(f) => f.clone(),
        None => {
            src.rom.save(&tmp)?;
            tmp.clone()
        }
    };
    let q0 = scen.schedule.query_at(0.5 * scen.t_end_s).0;
    let timed = || -> anyhow::Result<(f64, f64)> {
        let t0 = std::time::Instant::now();
        let rom = rom::model::Rom::load_for_prediction(&file)?;
        let loaded = t0.elapsed().as_secs_f64();
        let nc = rom.mesh.n_cells();
        let mut p = rom.predictor();
        let t1 = std::time::Instant::now();
        p.velocity_into(q0, &mut vec![0.0; 3 * nc])?;
        if p.has_transport() {
            p.transport_into(q0, &mut vec![0.0; nc], &mut vec![0.0; 3 * nc])?;
        }
        Ok((loaded, t1.elapsed().as_secs_f64()))
    };
    let timings: Vec<anyhow::Result<(f64, f64)>> = (0..a.reps).map(|_| timed()).collect();
    let _ = std::fs::remove_file(&tmp);
    let (file_t, first_t): (Vec<f64>, Vec<f64>) = timings
        .into_iter()
        .collect::<anyhow::Result<Vec<_>>>()?
        .into_iter()
        .unzip();
    let (model_file_s, first_prediction_s) = (median(file_t), median(first_t));
    // Field and transport predictions at the queries the run makes (step midpoints).
    let n_q = 1000usize;
    let queries: Vec<field::Query> = (0..n_q)
        .map(|k| {
            scen.schedule
                .query_at((k as f64 + 0.5) / n_q as f64 * scen.t_end_s)
                .0
        })
        .collect();
    let mut pred = src.rom.predictor();
    let nc = src.rom.mesh.n_cells();
    let mut u = vec![0.0; 3 * nc];
    let field_s = median_s(a.reps, || {
        for q in &queries {
            pred.velocity_into(*q, &mut u)?;
        }
        Ok(())
    })? / n_q as f64;
    let (mut tn, mut tj) = (vec![0.0; nc], vec![0.0; 3 * nc]);
    let transport_s = if pred.has_transport() {
        Some(
            median_s(a.reps, || {
                for q in &queries {
                    pred.transport_into(*q, &mut tn, &mut tj)?;
                }
                Ok(())
            })? / n_q as f64,
        )
    } else {
        None
    };
    // The PBM run alone, and per step.
    let mut steps = 0u64;
    let mut evals = 0u64;
    let pbm_s = median_s(a.reps, || {
        let mut f = src.rom.predictor();
        let run = pbm::simulate(&mut f, &params, &scen)?;
        steps = run.health.steps;
        evals = run.health.field_evaluations;
        Ok(())
    })?;
    let end_to_end_s = median_s(a.reps, || {
        let p = prepare(&sc)?;
        let mut f = p.src.rom.predictor();
        pbm::simulate(&mut f, &p.params, &scen)?;
        Ok(())
    })?;
    let dem = campaign.and_then(|c| {
        let ds = src.dataset.as_ref()?;
        let camp = ds.campaigns.get(c)?;
        Some((camp.name.clone(), camp.provenance.wall_time_s))
    });
    let v = serde_json::json!({
        "scenario": sc.name,
        "t_end_s": scen.t_end_s,
        "reps": a.reps,
        "training_samples": src.rom.n_train,
        "closure": params.closure,
        "model_load_s": load_s,
        "model_file_load_s": model_file_s,
        "first_prediction_s": first_prediction_s,
        "field_prediction_s": field_s,
        "transport_prediction_s": transport_s,
        "pbm_run_s": pbm_s,
        "pbm_steps": steps,
        "pbm_field_evaluations": evals,
        "pbm_step_s": pbm_s / steps.max(1) as f64,
        "end_to_end_s": end_to_end_s,
        "dem_campaign": dem.as_ref().map(|d| &d.0),
        "dem_wall_s": dem.as_ref().map(|d| d.1),
        "speedup_end_to_end": dem.as_ref().map(|d| d.1 / end_to_end_s),
        "speedup_pbm": dem.as_ref().map(|d| d.1 / pbm_s),
    });
    if a.json {
        println!("{v}");
        return Ok(());
    }
    println!(
        "scenario {} ({} s simulated), model on {} samples, {:?} closure, median of {}:",
        sc.name, scen.t_end_s, src.rom.n_train, params.closure, a.reps
    );
    println!(
        "  load (dataset read, cached model)        {:>10.3} ms",
        load_s * 1e3
    );
    println!(
        "  of which the model file (format 2)       {:>10.3} ms",
        model_file_s * 1e3
    );
    println!(
        "  first field + transport prediction       {:>10.3} ms (builds the line indices)",
        first_prediction_s * 1e3
    );
    println!(
        "  one field prediction                     {:>10.1} us",
        field_s * 1e6
    );
    if let Some(t) = transport_s {
        println!(
            "  one transport prediction                 {:>10.1} us",
            t * 1e6
        );
    }
    println!(
        "  PBM run: {steps} steps, {evals} field evaluations  {:>10.3} ms ({:.3} ms a step)",
        pbm_s * 1e3,
        pbm_s * 1e3 / steps.max(1) as f64
    );
    println!(
        "  end to end (load + PBM)                  {:>10.3} ms",
        end_to_end_s * 1e3
    );
    if let Some((name, wall)) = &dem {
        println!(
            "  DEM {name}: {wall:.1} s wall: {:.0}x end to end, {:.0}x the PBM alone",
            wall / end_to_end_s,
            wall / pbm_s
        );
    }
    Ok(())
}

/// The synthetic truth of `derom bench fit`: output `k` at `(prev rpm, rpm, t)`, a
/// first-order relaxation from the previous level's value to the new one, as the DEM's
/// scores behave, with level shapes that differ per output.
fn synthetic_truth(k: usize, prev: f64, rpm: f64, t: f64) -> f64 {
    let level = |w: f64| ((w / 60.0) * (1.0 + 0.15 * k as f64)).sin() + 0.3 * (w / 250.0).powi(2);
    let relax = (-t / (1.5 + 0.2 * k as f64)).exp();
    level(rpm) + (level(prev) - level(rpm)) * relax
}

/// Peak resident memory of this process (bytes), from `/proc/self/status` (`VmHWM`).
fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// `derom bench fit`.
fn fit_bench(a: FitBenchArgs) -> anyhow::Result<()> {
    use rand::{Rng, SeedableRng};
    if a.samples < 10 || a.samples > 2_000_000 {
        anyhow::bail!("--samples {}: must lie in 10..=2000000", a.samples);
    }
    if a.outputs == 0 || a.outputs > 64 {
        anyhow::bail!("--outputs {}: must lie in 1..=64", a.outputs);
    }
    const PER_SEGMENT: usize = 420;
    const NOISE: f64 = 0.05;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20_141_217);
    let (mut x, mut truth) = (
        Vec::with_capacity(3 * a.samples),
        Vec::with_capacity(a.samples),
    );
    let mut prev = 0.0;
    while truth.len() < a.samples {
        let rpm: f64 = rng.gen_range(40.0..250.0);
        for j in 0..PER_SEGMENT.min(a.samples - truth.len()) {
            let t = 0.1 * j as f64;
            x.extend_from_slice(&[prev, rpm, t]);
            truth.push((prev, rpm, t));
        }
        prev = rpm;
    }
    let ys: Vec<Vec<f64>> = (0..a.outputs)
        .map(|k| {
            truth
                .iter()
                .map(|&(p, r, t)| {
                    synthetic_truth(k, p, r, t) + NOISE * rng.gen_range(-1.0..1.0) * 3f64.sqrt()
                })
                .collect()
        })
        .collect();
    let params = rom::kriging::KrigingParams {
        solver: rom::kriging::Solver::Auto {
            max_exact: a.max_exact,
            rank: a.rank.max(1),
        },
        ..Default::default()
    };
    let rss_before = peak_rss_bytes();
    let t0 = std::time::Instant::now();
    let ok = rom::kriging::OrdinaryKriging::fit(&x, 3, &ys, &params)?;
    let fit_s = t0.elapsed().as_secs_f64();
    let rss_after = peak_rss_bytes();
    // Held out: fresh segments and times, against the noise-free truth.
    let mut ws = rom::kriging::Workspace::default();
    let mut out = vec![0.0; a.outputs];
    let (mut se, mut count, mut pred_s) = (0.0, 0usize, 0.0);
    for _ in 0..2_000 {
        let (p, r) = (rng.gen_range(40.0..250.0), rng.gen_range(40.0..250.0));
        let t = rng.gen_range(0.0..0.1 * PER_SEGMENT as f64);
        let t1 = std::time::Instant::now();
        ok.predict_into(&[p, r, t], &mut ws, &mut out);
        pred_s += t1.elapsed().as_secs_f64();
        for (k, o) in out.iter().enumerate() {
            se += (o - synthetic_truth(k, p, r, t)).powi(2);
            count += 1;
        }
    }
    let rmse = (se / count as f64).sqrt();
    let summary = serde_json::json!({
        "samples": a.samples,
        "outputs": a.outputs,
        "solver": ok.solve_summary(),
        "basis_samples": ok.n_samples(),
        "fit_s": fit_s,
        "peak_rss_bytes_before_fit": rss_before,
        "peak_rss_bytes": rss_after,
        "held_out_rmse": rmse,
        "noise_sd": NOISE,
        "predict_us": 1e6 * pred_s / 2_000.0,
        "data": "synthetic (bench fit), not DEM",
    });
    if a.json {
        println!("{summary}");
    } else {
        println!(
            "Kriging fit on {} synthetic samples x {} outputs: {:.2} s, peak memory {:.2} GiB; {}; \
             held-out RMSE {:.4} against the noise-free truth (noise sd {NOISE}); prediction {:.1} µs",
            a.samples,
            a.outputs,
            fit_s,
            rss_after.unwrap_or(0) as f64 / (1u64 << 30) as f64,
            ok.solve_summary(),
            rmse,
            1e6 * pred_s / 2_000.0
        );
    }
    Ok(())
}
