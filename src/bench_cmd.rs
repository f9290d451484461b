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

/// Run `derom bench`.
pub fn run(a: BenchArgs) -> anyhow::Result<()> {
    let BenchWhat::Integrators(a) = a.what;
    let sc = crate::scenario::load(&a.scenario)?;
    sc.check_schedule_sources()?;
    if sc.file.validation.is_some() {
        anyhow::bail!(
            "{}: a validation scenario has no PBM run",
            sc.path.display()
        );
    }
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
        schedule: r.schedule.clone(),
        feed,
        t_end_s,
        initial_per_compartment: sc.file.pbm.initial_per_compartment,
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
