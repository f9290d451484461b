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
            p.compartments.mesh = Some(field::Mesh {
                nx: n,
                ny: n,
                nz: n,
                ..src.rom.mesh.clone()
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
                "\n{} x {} x {} mesh, scenario {}, {} s, dt = {} s",
                m.nx, m.ny, m.nz, sc.name, t_end_s, p.dt_s
            );
            print(&rows);
        }
        out.push(serde_json::json!({"mesh": [m.nx, m.ny, m.nz], "rows": rows}));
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
    // The model file alone (format 2), and the first predictions of a freshly loaded model,
    // which build its line indices.
    let tmp = std::env::temp_dir().join(format!("derom-bench-{}.drom", std::process::id()));
    src.rom.save(&tmp)?;
    let q0 = scen.schedule.query_at(0.5 * scen.t_end_s).0;
    let timed = || -> anyhow::Result<(f64, f64)> {
        let t0 = std::time::Instant::now();
        let rom = rom::model::Rom::load(&tmp)?;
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
