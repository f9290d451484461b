//! `derom tradeoff`: error against run time over retained variance × score grouping.
//!
//! For every retained variance (PCA, per velocity component) and grouping of the Kriging
//! correlation models, on one dataset:
//!
//! - `fit_time_s`: one full fit on all samples;
//! - `cv_time_s`, errors: a k-fold cross-validation exactly as `derom validate --folds K
//!   --seed S` runs it ([`rom::cv::cross_validate`]), with the PMSE of u_x, u_y, u_z and of
//!   the RSD (Kriging and PLS) in both forms it reports (about the mean, and raw);
//! - `components`: components kept per velocity component in the full fit;
//! - `predict_field_median_us`: median of 2,000 single full-field predictions
//!   ([`rom::model::Predictor::predict_into`], no variance), cycling through the samples'
//!   inputs (and their fastest, `predict_field_min_us`); `predict_with_variance_median_us`: median of 20
//!   [`rom::model::Rom::predict_scores_with_variance`] calls;
//! - `predict_all_s`: the time to predict the field of every sample once;
//! - beside the DEM's recorded wall time (sum of the campaigns' `wall_time_s`), the ROM's
//!   fit + predict-all time and the ratio DEM / ROM.
//!
//! The ROM options other than the two swept ones are `--inputs` and `--savgol`, as for
//! `derom fit`/`validate`; `--inputs auto` is resolved for every configuration the way
//! `derom validate` resolves it (leave-one-segment-out at that configuration's settings),
//! and that choice's time is reported apart (`input_choice_time_s`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use dem::Dataset;
use field::Query;
use rom::cv::{cross_validate, CvReport, Folds};
use rom::model::InputSet;
use serde::Serialize;

use crate::export_cmd::{dataset_stem, write_dir_atomic};
use crate::plot::{line_plot, LinePlot, Series};
use crate::rom_cmd::{choose_inputs, parse_savgol, GroupingArg, InputsArg, RomOptions, Smoothing};

/// Default list of retained variances.
const DEFAULT_VARIANCES: &str = "0.8,0.9,0.95,0.99,0.999";
/// Single full-field predictions timed per configuration.
const N_PREDICT: usize = 2000;
/// Predictions with variance timed per configuration.
const N_PREDICT_VAR: usize = 20;
/// Quantities scored by the cross-validation, in report order.
const QUANTITIES: [&str; 5] = ["u_x", "u_y", "u_z", "RSD-Kriging", "RSD-PLS"];

/// Arguments of `derom tradeoff`.
#[derive(Args)]
pub struct TradeoffArgs {
    /// Dataset file (`.drds`).
    pub dataset: PathBuf,
    /// Retained variances per velocity component, comma-separated, each in (0, 1]
    /// (sorted and deduplicated).
    #[arg(long, default_value = DEFAULT_VARIANCES)]
    pub variance: String,
    /// Correlation groupings to compare, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "per-component,per-score"
    )]
    pub grouping: Vec<GroupingArg>,
    /// Number of folds of the k-fold cross-validation.
    #[arg(long, default_value_t = 10)]
    pub folds: usize,
    /// Shuffle seed of the k-fold split.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Kriging inputs (`auto`: per configuration, the set that validates better leaving
    /// whole segments out).
    #[arg(long, value_enum, default_value = "auto")]
    pub inputs: InputsArg,
    /// Savitzky–Golay window and order, `W,O` (odd W > O), or `off`.
    #[arg(long, default_value = "7,2", value_parser = parse_savgol)]
    pub savgol: Smoothing,
    /// Output folder (default `out/tradeoff-<dataset stem>/`).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Print one machine-readable JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// How the Kriging nugget ratio is chosen: `leave-one-out` (default) or `variogram`
    /// (the least-squares fit's, as before the leave-one-out rule), to compare the two.
    #[arg(long, value_enum, default_value = "leave-one-out")]
    pub nugget: NuggetArg,
    /// Candidate variogram families, comma-separated (default: the Kriging default,
    /// spherical and exponential).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub families: Vec<FamilyArg>,
    /// Most training samples the leave-one-out nugget criterion is evaluated on (larger
    /// training sets are thinned to an evenly strided subset for the criterion only).
    #[arg(long, default_value_t = rom::kriging::LOO_MAX_SAMPLES)]
    pub loo_max_samples: usize,
    /// Kriging solver (`auto`: exact up to `--max-exact` samples per dense block, low-rank
    /// with `--rank` basis samples beyond; `exact`).
    #[arg(long, value_enum, default_value = "auto")]
    pub solver: crate::rom_cmd::SolverArg,
    /// Largest dense block the `auto` solver solves exactly.
    #[arg(long, default_value_t = rom::kriging::AUTO_MAX_EXACT)]
    pub max_exact: usize,
    /// Basis samples of the `auto` solver's low-rank approximation.
    #[arg(long, default_value_t = rom::kriging::AUTO_RANK)]
    pub rank: usize,
}

/// `--nugget` of `derom tradeoff`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum NuggetArg {
    /// Leave-one-out cross-validation on the training set.
    LeaveOneOut,
    /// The least-squares variogram fit.
    Variogram,
}

/// `--families` of `derom tradeoff`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FamilyArg {
    /// Spherical.
    Spherical,
    /// Exponential.
    Exponential,
    /// Gaussian.
    Gaussian,
}

/// PMSE of one quantity in both forms.
#[derive(Serialize, Clone, Copy)]
struct Pmse {
    /// About the mean (%).
    pmse_mean_pct: f64,
    /// Raw (%).
    pmse_raw_pct: f64,
}

/// One configuration's figures.
#[derive(Serialize)]
struct Row {
    /// Retained variance per velocity component (fraction).
    retained_variance: f64,
    /// Correlation grouping of the scores.
    grouping: &'static str,
    /// Kriging input set used.
    inputs: &'static str,
    /// Components kept per velocity component (u_x, u_y, u_z).
    components: Vec<usize>,
    /// Time of the `--inputs auto` choice (0 otherwise).
    input_choice_time_s: f64,
    /// One full fit on all samples.
    fit_time_s: f64,
    /// The k-fold cross-validation.
    cv_time_s: f64,
    /// Median of the single full-field predictions.
    predict_field_median_us: f64,
    /// Fastest of the single full-field predictions (the floor under contention).
    predict_field_min_us: f64,
    /// Median of the score predictions with Kriging variance.
    predict_with_variance_median_us: f64,
    /// Predicting every sample's field once.
    predict_all_s: f64,
    /// `fit_time_s + predict_all_s`.
    rom_fit_predict_all_s: f64,
    /// DEM wall time over `rom_fit_predict_all_s` (dimensionless).
    dem_over_rom_ratio: f64,
    /// PMSE per quantity (`u_x`, `u_y`, `u_z`, `RSD-Kriging`, `RSD-PLS`); absent quantities
    /// (no RSD model) are null.
    pmse: std::collections::BTreeMap<&'static str, Option<Pmse>>,
    /// Held-out queries that extrapolated in rpm.
    extrapolated_queries: usize,
}

/// Parse and check the `--variance` list: every value in (0, 1], sorted, deduplicated.
fn parse_variances(s: &str) -> anyhow::Result<Vec<f64>> {
    let mut v = Vec::new();
    for part in s.split(',') {
        let p = part.trim();
        let x: f64 = p
            .parse()
            .map_err(|e| anyhow::anyhow!("--variance {s:?}: value {p:?} is not a number ({e})"))?;
        if !(x > 0.0 && x <= 1.0) {
            anyhow::bail!("--variance {s:?}: value {p} is not in (0, 1]");
        }
        v.push(x);
    }
    v.sort_by(f64::total_cmp);
    v.dedup_by(|a, b| a.to_bits() == b.to_bits());
    Ok(v)
}

/// Command-line name of a grouping.
fn grouping_name(g: GroupingArg) -> &'static str {
    match g {
        GroupingArg::PerComponent => "per-component",
        GroupingArg::PerScore => "per-score",
    }
}

/// Median of `v` (mean of the two middle values for an even count; NaN when empty).
fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The inputs of every sample as queries.
fn queries(ds: &Dataset) -> Vec<Query> {
    ds.samples
        .iter()
        .map(|s| Query {
            prev_rpm: s.prev_rpm,
            rpm: s.rpm,
            t_since_change_s: s.t_since_change_s,
        })
        .collect()
}

/// PMSE of every quantity of [`QUANTITIES`] in a report (`None`: not scored).
fn pmse_of(r: &CvReport) -> std::collections::BTreeMap<&'static str, Option<Pmse>> {
    QUANTITIES
        .iter()
        .map(|&q| {
            let e = r.errors.iter().find(|e| e.name == q).map(|e| Pmse {
                pmse_mean_pct: e.pmse_mean_pct,
                pmse_raw_pct: e.pmse_raw_pct,
            });
            (q, e)
        })
        .collect()
}

/// Measure one configuration.
fn measure(
    ds: &Dataset,
    a: &TradeoffArgs,
    variance: f64,
    grouping: GroupingArg,
    dem_wall_s: f64,
) -> anyhow::Result<Row> {
    let opts = RomOptions {
        inputs: a.inputs,
        savgol: a.savgol,
        grouping,
        variance,
        imputation: crate::rom_cmd::ImputationArg::CellMean,
        solver: a.solver,
        max_exact: a.max_exact,
        rank: a.rank,
        transport_max_exact: rom::transport::TRANSPORT_MAX_EXACT,
        transport_rank: rom::transport::TRANSPORT_RANK,
        transport_w_step: rom::transport::W_STEP,
        transport_scale: crate::rom_cmd::TransportScaleArg::Holdup,
    };
    let t0 = Instant::now();
    let inputs = match a.inputs {
        InputsArg::Paper => InputSet::Paper,
        InputsArg::History => InputSet::History,
        InputsArg::Auto => choose_inputs(ds, &opts)?.0,
    };
    let input_choice_time_s = if a.inputs == InputsArg::Auto {
        t0.elapsed().as_secs_f64()
    } else {
        0.0
    };
    let mut params = opts.params(inputs);
    params.kriging.loo_max_samples = a.loo_max_samples;
    params.kriging.nugget = match a.nugget {
        NuggetArg::LeaveOneOut => rom::kriging::NuggetRule::LeaveOneOut,
        NuggetArg::Variogram => rom::kriging::NuggetRule::Variogram,
    };
    if !a.families.is_empty() {
        params.kriging.models = a
            .families
            .iter()
            .map(|f| match f {
                FamilyArg::Spherical => rom::kriging::variogram::Model::Spherical,
                FamilyArg::Exponential => rom::kriging::variogram::Model::Exponential,
                FamilyArg::Gaussian => rom::kriging::variogram::Model::Gaussian,
            })
            .collect();
    }
    let t0 = Instant::now();
    let rom = params.fit(ds, None)?;
    let fit_time_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let report = cross_validate(
        ds,
        &params,
        Folds::KFold {
            k: a.folds,
            seed: a.seed,
        },
    )?;
    let cv_time_s = t0.elapsed().as_secs_f64();
    let qs = queries(ds);
    let mut pr = rom.predictor();
    // Timings are taken without clearing the AVX upper state (no `vzeroupper`) beforehand.
    let mut field = vec![0.0; 3 * ds.n_cells()];
    // Warm-up: page in the model and the scratch space.
    for q in qs.iter().take(20) {
        pr.predict_into(*q, &mut field)?;
    }
    let mut times = Vec::with_capacity(N_PREDICT);
    for k in 0..N_PREDICT {
        let q = qs[k % qs.len()];
        let t = Instant::now();
        pr.predict_into(std::hint::black_box(q), &mut field)?;
        times.push(t.elapsed().as_secs_f64());
        std::hint::black_box(&field);
    }
    let predict_field_min_us = 1e6 * times.iter().copied().fold(f64::INFINITY, f64::min);
    let predict_field_median_us = 1e6 * median(times);
    let mut times = Vec::with_capacity(N_PREDICT_VAR);
    for k in 0..N_PREDICT_VAR {
        let q = qs[(k * 37) % qs.len()];
        let t = Instant::now();
        let sv = rom.predict_scores_with_variance(std::hint::black_box(q))?;
        times.push(t.elapsed().as_secs_f64());
        std::hint::black_box(&sv);
    }
    let predict_with_variance_median_us = 1e6 * median(times);
    let t0 = Instant::now();
    for q in &qs {
        pr.predict_into(*q, &mut field)?;
        std::hint::black_box(&field);
    }
    let predict_all_s = t0.elapsed().as_secs_f64();
    let rom_s = fit_time_s + predict_all_s;
    Ok(Row {
        retained_variance: variance,
        grouping: grouping_name(grouping),
        inputs: inputs.name(),
        components: rom.n_scores(),
        input_choice_time_s,
        fit_time_s,
        cv_time_s,
        predict_field_median_us,
        predict_field_min_us,
        predict_with_variance_median_us,
        predict_all_s,
        rom_fit_predict_all_s: rom_s,
        dem_over_rom_ratio: dem_wall_s / rom_s,
        pmse: pmse_of(&report),
        extrapolated_queries: report.extrapolated_queries,
    })
}

/// `tradeoff.csv`: one line per configuration.
fn csv_text(rows: &[Row], dem_wall_s: f64) -> String {
    let mut head: Vec<String> = [
        "retained_variance",
        "grouping",
        "inputs",
        "components_u_x",
        "components_u_y",
        "components_u_z",
        "input_choice_time_s",
        "fit_time_s",
        "cv_time_s",
        "predict_field_median_us",
        "predict_field_min_us",
        "predict_with_variance_median_us",
        "predict_all_s",
        "rom_fit_predict_all_s",
        "dem_wall_time_s",
        "dem_over_rom_ratio",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for q in QUANTITIES {
        head.push(format!("pmse_mean_pct_{q}"));
        head.push(format!("pmse_raw_pct_{q}"));
    }
    let mut out = head.join(",") + "\n";
    for r in rows {
        let mut f: Vec<String> = vec![
            r.retained_variance.to_string(),
            r.grouping.into(),
            r.inputs.into(),
        ];
        f.extend(r.components.iter().map(|c| c.to_string()));
        f.extend(
            [
                r.input_choice_time_s,
                r.fit_time_s,
                r.cv_time_s,
                r.predict_field_median_us,
                r.predict_field_min_us,
                r.predict_with_variance_median_us,
                r.predict_all_s,
                r.rom_fit_predict_all_s,
                dem_wall_s,
                r.dem_over_rom_ratio,
            ]
            .iter()
            .map(|v| v.to_string()),
        );
        for q in QUANTITIES {
            match r.pmse.get(q).copied().flatten() {
                Some(p) => {
                    f.push(p.pmse_mean_pct.to_string());
                    f.push(p.pmse_raw_pct.to_string());
                }
                None => f.extend([String::new(), String::new()]),
            }
        }
        out += &(f.join(",") + "\n");
    }
    out
}

/// A figure read off a row.
type RowFigure = fn(&Row) -> f64;

/// One line of a figure, owning its data.
struct Line {
    label: String,
    x: Vec<f64>,
    y: Vec<f64>,
    dashed: bool,
}

/// Borrow `lines` as plot series.
fn series_of(lines: &[Line]) -> Vec<Series<'_>> {
    lines
        .iter()
        .map(|l| Series {
            label: &l.label,
            x: &l.x,
            y: &l.y,
            dashed: l.dashed,
        })
        .collect()
}

/// The two figures.
fn plots(
    dir: &Path,
    rows: &[Row],
    groupings: &[GroupingArg],
    folds: usize,
    ds_name: &str,
) -> anyhow::Result<()> {
    let mut err_lines = Vec::new();
    let mut time_lines = Vec::new();
    for &g in groupings {
        let gn = grouping_name(g);
        let sel: Vec<&Row> = rows.iter().filter(|r| r.grouping == gn).collect();
        let x: Vec<f64> = sel.iter().map(|r| r.retained_variance).collect();
        let dashed = g == GroupingArg::PerScore;
        for q in QUANTITIES {
            let y: Vec<f64> = sel
                .iter()
                .map(|r| {
                    r.pmse
                        .get(q)
                        .copied()
                        .flatten()
                        .map_or(f64::NAN, |p| p.pmse_mean_pct)
                })
                .collect();
            if y.iter().all(|v| v.is_nan()) {
                continue;
            }
            err_lines.push(Line {
                label: format!("{q}, {gn}"),
                x: x.clone(),
                y,
                dashed,
            });
        }
        let timed: [(String, RowFigure); 3] = [
            (format!("{folds}-fold CV"), |r| r.cv_time_s),
            ("fit".into(), |r| r.fit_time_s),
            ("predict every sample".into(), |r| r.predict_all_s),
        ];
        for (name, f) in timed {
            time_lines.push(Line {
                label: format!("{name}, {gn}"),
                x: x.clone(),
                y: sel.iter().map(|r| f(r)).collect(),
                dashed,
            });
        }
    }
    let title = format!("{ds_name}: cross-validated error against retained variance");
    let p = dir.join("tradeoff.png");
    line_plot(
        &p,
        &LinePlot {
            title: &title,
            x_label: "retained variance per velocity component (fraction)",
            y_label: "PMSE about the mean (%)",
            series: series_of(&err_lines),
            bands: vec![],
            log_x: false,
        },
    )
    .with_context(|| format!("plotting {}", p.display()))?;
    let title = format!("{ds_name}: run time against retained variance");
    let p = dir.join("tradeoff_time.png");
    line_plot(
        &p,
        &LinePlot {
            title: &title,
            x_label: "retained variance per velocity component (fraction)",
            y_label: "wall time (s)",
            series: series_of(&time_lines),
            bands: vec![],
            log_x: false,
        },
    )
    .with_context(|| format!("plotting {}", p.display()))?;
    Ok(())
}

/// Run `derom tradeoff`.
pub fn run(a: TradeoffArgs) -> anyhow::Result<()> {
    let variances = parse_variances(&a.variance)?;
    let mut groupings: Vec<GroupingArg> = Vec::new();
    for g in &a.grouping {
        if !groupings.contains(g) {
            groupings.push(*g);
        }
    }
    if groupings.is_empty() {
        anyhow::bail!("--grouping: no grouping given");
    }
    let ds = Dataset::read(&a.dataset)
        .with_context(|| format!("reading dataset {}", a.dataset.display()))?;
    // Check the split before any fitting, so that a bad --folds fails at once.
    Folds::KFold {
        k: a.folds,
        seed: a.seed,
    }
    .assign(&ds)
    .with_context(|| format!("--folds {}", a.folds))?;
    let dir = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/tradeoff-{}", dataset_stem(&a.dataset))));
    let dem_wall_s: f64 = ds.campaigns.iter().map(|c| c.provenance.wall_time_s).sum();
    let mut rows = Vec::new();
    for &g in &groupings {
        for &v in &variances {
            let row = measure(&ds, &a, v, g, dem_wall_s)
                .with_context(|| format!("retained variance {v}, grouping {}", grouping_name(g)))?;
            rows.push(row);
        }
    }
    let smoothing = a.savgol.0.map_or_else(
        || "off".to_string(),
        |s| format!("{},{}", s.window, s.order),
    );
    let obj = serde_json::json!({
        "dataset": ds.name,
        "samples": ds.n_samples(),
        "cells": ds.n_cells(),
        "scheme": Folds::KFold { k: a.folds, seed: a.seed }.name(),
        "folds": a.folds,
        "seed": a.seed,
        "savgol": smoothing,
        "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "predictions_timed": N_PREDICT,
        "predictions_with_variance_timed": N_PREDICT_VAR,
        "dem_wall_time_s": dem_wall_s,
        "output": dir,
        "rows": rows,
    });
    write_dir_atomic(&dir, |tmp| {
        let p = tmp.join("tradeoff.csv");
        std::fs::write(&p, csv_text(&rows, dem_wall_s))
            .with_context(|| format!("writing {}", p.display()))?;
        let p = tmp.join("tradeoff.json");
        std::fs::write(&p, serde_json::to_string_pretty(&obj)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
        plots(tmp, &rows, &groupings, a.folds, &ds.name)
    })?;
    if a.json {
        println!("{obj}");
        return Ok(());
    }
    print_table(&ds, &a, &rows, dem_wall_s, &dir);
    Ok(())
}

/// The table on stdout.
fn print_table(ds: &Dataset, a: &TradeoffArgs, rows: &[Row], dem_wall_s: f64, dir: &Path) {
    println!(
        "dataset {} ({} samples, {} cells); {}-fold CV, seed {}; times in s unless marked; {} threads",
        ds.name,
        ds.n_samples(),
        ds.n_cells(),
        a.folds,
        a.seed,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    println!(
        "\n{:>8} {:<13} {:<7} {:>11} {:>8} {:>8} {:>12} {:>14} {:>9} {:>10} {:>10}",
        "variance",
        "grouping",
        "inputs",
        "comps x/y/z",
        "fit",
        "CV",
        "predict µs",
        "pred+var µs",
        "pred-all",
        "fit+all",
        "DEM/ROM"
    );
    for r in rows {
        let comps = r
            .components
            .iter()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join("/");
        println!(
            "{:>8} {:<13} {:<7} {:>11} {:>8.3} {:>8.2} {:>12.1} {:>14.1} {:>9.4} {:>10.3} {:>10.0}",
            r.retained_variance,
            r.grouping,
            r.inputs,
            comps,
            r.fit_time_s,
            r.cv_time_s,
            r.predict_field_median_us,
            r.predict_with_variance_median_us,
            r.predict_all_s,
            r.rom_fit_predict_all_s,
            r.dem_over_rom_ratio
        );
    }
    println!("\nPMSE % (about the mean / raw)");
    print!("{:>8} {:<13}", "variance", "grouping");
    for q in QUANTITIES {
        print!(" {:>17}", q);
    }
    println!();
    for r in rows {
        print!("{:>8} {:<13}", r.retained_variance, r.grouping);
        for q in QUANTITIES {
            match r.pmse.get(q).copied().flatten() {
                Some(p) => print!(" {:>8.3}/{:<8.3}", p.pmse_mean_pct, p.pmse_raw_pct),
                None => print!(" {:>17}", "-"),
            }
        }
        println!();
    }
    println!(
        "\nDEM wall time (sum of campaigns' provenance): {dem_wall_s:.1} s; ROM fit + predict-all beside it per row (DEM/ROM)."
    );
    if rows.iter().any(|r| r.input_choice_time_s > 0.0) {
        println!(
            "--inputs auto: the input choice took {:.1} s in all (not in the times above)",
            rows.iter().map(|r| r.input_choice_time_s).sum::<f64>()
        );
    }
    println!(
        "wrote {}/{{tradeoff.csv,tradeoff.json,tradeoff.png,tradeoff_time.png}}",
        dir.display()
    );
}
