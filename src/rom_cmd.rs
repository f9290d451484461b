//! `derom fit` and `derom validate`.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};
use dem::Dataset;
use rom::cv::{cross_validate, paper_reference, CvReport, Folds};
use rom::model::{InputSet, RomParams};

/// Which Kriging inputs to use.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum InputsArg {
    /// Whichever of `paper` and `history` validates better leaving whole segments out.
    Auto,
    /// (rpm, time since change), as in the seed paper.
    Paper,
    /// (previous rpm, rpm, time since change).
    History,
}

/// ROM settings shared by `fit` and `validate`.
#[derive(Args)]
pub struct RomOptions {
    /// Kriging inputs (`auto`: the set that validates better leaving whole segments out).
    #[arg(long, value_enum, default_value = "auto")]
    pub inputs: InputsArg,
    /// Savitzky–Golay window and order, `W,O` (odd W > O), or `off`.
    #[arg(long, default_value = "7,2", value_parser = parse_savgol)]
    pub savgol: Smoothing,
    /// Whether the scores of a component share one fitted correlation model.
    #[arg(long, value_enum, default_value = "per-component")]
    pub grouping: GroupingArg,
    /// Retained variance per velocity component (0–1].
    #[arg(long, default_value_t = 0.95)]
    pub variance: f64,
    /// How masked entries (cells below the mask threshold) are filled: `cell-mean` or
    /// `low-rank` (PCA with missing values by iterated low-rank imputation).
    #[arg(long, value_enum, default_value = "cell-mean")]
    pub imputation: ImputationArg,
    /// How the Kriging systems are solved: `auto` (exact up to `--max-exact` samples in a
    /// dense block, low-rank with `--rank` basis samples beyond) or `exact`.
    #[arg(long, value_enum, default_value = "auto")]
    pub solver: SolverArg,
    /// Largest dense block the `auto` solver solves exactly.
    #[arg(long, default_value_t = rom::kriging::AUTO_MAX_EXACT)]
    pub max_exact: usize,
    /// Basis samples of the `auto` solver's low-rank approximation.
    #[arg(long, default_value_t = rom::kriging::AUTO_RANK)]
    pub rank: usize,
    /// Largest dense factor of the transport fields (what the PBM integrates) solved
    /// exactly under `--solver auto` (the larger of this and `--max-exact`).
    #[arg(long, default_value_t = rom::transport::TRANSPORT_MAX_EXACT)]
    pub transport_max_exact: usize,
    /// Basis samples of the transport fields' low-rank approximation.
    #[arg(long, default_value_t = rom::transport::TRANSPORT_RANK)]
    pub transport_rank: usize,
    /// Step of the relaxation weight on which the transport fields' training inputs are
    /// binned (0: none; see `rom::transport`, "Binned training inputs").
    #[arg(long, default_value_t = rom::transport::W_STEP)]
    pub transport_w_step: f64,
    /// How the transport fields are scaled before PCA: `holdup` (the hold-up Kriged on
    /// its own, the fields divided by it) or `absolute`.
    #[arg(long, value_enum, default_value = "holdup")]
    pub transport_scale: TransportScaleArg,
}

/// `--transport-scale` (see `rom::transport::TransportScale`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TransportScaleArg {
    /// `ln(H + 1)` Kriged on its own, the fields divided by `H + 1`.
    Holdup,
    /// `N` and `J` as they are.
    Absolute,
}

impl From<TransportScaleArg> for rom::transport::TransportScale {
    fn from(a: TransportScaleArg) -> Self {
        match a {
            TransportScaleArg::Holdup => rom::transport::TransportScale::Holdup,
            TransportScaleArg::Absolute => rom::transport::TransportScale::Absolute,
        }
    }
}

/// `--solver` (see `rom::kriging::Solver`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SolverArg {
    /// Exact up to `--max-exact` samples per dense block, low-rank (DTC) beyond.
    Auto,
    /// The exact solve at any size (dense blocks up to 30,000 samples).
    Exact,
}

/// Arguments of `derom fit`.
#[derive(Args)]
pub struct FitArgs {
    /// Dataset file (`.drds`) written by `derom dem ingest`.
    pub dataset: PathBuf,
    /// Output model file.
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub rom: RomOptions,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `derom validate`.
#[derive(Args)]
pub struct ValidateArgs {
    /// Dataset file (`.drds`).
    pub dataset: PathBuf,
    /// Number of folds for k-fold cross-validation.
    #[arg(long, default_value_t = 10)]
    pub folds: usize,
    /// Leave one constant-rpm segment out instead of k-fold (the same as `--by segment`).
    #[arg(long)]
    pub by_segment: bool,
    /// Validation scheme: `kfold` (the default), `segment` (leave one constant-rpm segment
    /// out), `campaign` (leave one campaign out; needs two campaigns or more) or `all` (each
    /// of them that applies, one report each).
    #[arg(long, value_enum)]
    pub by: Option<SchemeArg>,
    #[command(flatten)]
    pub rom: RomOptions,
    /// Shuffle seed of the k-fold split.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one machine-readable JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Cross-validation scheme of `derom validate`.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SchemeArg {
    /// k folds of a seeded shuffle of the samples.
    Kfold,
    /// One fold per constant-rpm segment.
    Segment,
    /// One fold per campaign.
    Campaign,
    /// Every scheme that applies.
    All,
}

/// `--imputation` (see `rom::model::Imputation`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ImputationArg {
    /// The cell's mean over the samples where it is observed.
    CellMean,
    /// Iterated low-rank (PCA) imputation.
    LowRank,
}

/// Correlation sharing among PC scores.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum GroupingArg {
    /// The scores of one velocity component share family, ranges and nugget ratio.
    PerComponent,
    /// Every score has its own variogram (one factorisation per score: slower).
    PerScore,
}

/// Savitzky–Golay setting from the command line (`None`: off).
#[derive(Clone, Copy)]
pub struct Smoothing(pub Option<rom::savgol::SavGol>);

/// Parse `W,O` or `off`.
pub(crate) fn parse_savgol(s: &str) -> Result<Smoothing, String> {
    if s == "off" {
        return Ok(Smoothing(None));
    }
    let (w, o) = s
        .split_once(',')
        .ok_or_else(|| format!("expected W,O or off, got {s:?}"))?;
    let sg = rom::savgol::SavGol {
        window: w.trim().parse().map_err(|e| format!("window {w:?}: {e}"))?,
        order: o.trim().parse().map_err(|e| format!("order {o:?}: {e}"))?,
    };
    sg.validate().map_err(|e| e.to_string())?;
    Ok(Smoothing(Some(sg)))
}

impl RomOptions {
    /// The pipeline settings for the given input set.
    pub(crate) fn params(&self, inputs: InputSet) -> RomParams {
        RomParams {
            inputs,
            savgol: self.savgol.0,
            grouping: match self.grouping {
                GroupingArg::PerComponent => rom::model::Grouping::PerComponent,
                GroupingArg::PerScore => rom::model::Grouping::PerScore,
            },
            pca: rom::pca::PcaParams::variance(self.variance),
            imputation: match self.imputation {
                ImputationArg::CellMean => rom::model::Imputation::CellMean,
                ImputationArg::LowRank => rom::model::Imputation::LowRank,
            },
            kriging: rom::kriging::KrigingParams {
                solver: self.solver(),
                ..rom::kriging::KrigingParams::default()
            },
            transport: rom::transport::TransportParams {
                max_exact: self.transport_max_exact,
                rank: self.transport_rank,
                scale: self.transport_scale.into(),
                w_step: self.transport_w_step,
                ..rom::transport::TransportParams::default()
            },
            ..RomParams::default()
        }
    }

    /// The Kriging solver asked for.
    pub(crate) fn solver(&self) -> rom::kriging::Solver {
        match self.solver {
            SolverArg::Exact => rom::kriging::Solver::Exact,
            SolverArg::Auto => rom::kriging::Solver::Auto {
                max_exact: self.max_exact,
                rank: self.rank.max(1),
            },
        }
    }
}

/// Mean PMSE (about the mean) of the three velocity components.
fn velocity_score(r: &CvReport) -> f64 {
    r.errors
        .iter()
        .take(3)
        .map(|e| e.pmse_mean_pct)
        .sum::<f64>()
        / 3.0
}

/// Pick the input set that validates better leaving whole segments out.
pub fn choose_inputs(ds: &Dataset, o: &RomOptions) -> anyhow::Result<(InputSet, Vec<CvReport>)> {
    let mut reports = Vec::new();
    for inputs in [InputSet::Paper, InputSet::History] {
        reports.push(cross_validate(ds, &o.params(inputs), Folds::BySegment)?);
    }
    let best = if velocity_score(&reports[1]) < velocity_score(&reports[0]) {
        InputSet::History
    } else {
        InputSet::Paper
    };
    Ok((best, reports))
}

fn read(path: &std::path::Path) -> anyhow::Result<Dataset> {
    Dataset::read(path).with_context(|| format!("reading dataset {}", path.display()))
}

/// Run `derom fit`.
pub fn run_fit(a: FitArgs) -> anyhow::Result<()> {
    let ds = read(&a.dataset)?;
    let inputs = match a.rom.inputs {
        InputsArg::Paper => InputSet::Paper,
        InputsArg::History => InputSet::History,
        InputsArg::Auto => choose_inputs(&ds, &a.rom)?.0,
    };
    let t0 = std::time::Instant::now();
    let rom = a.rom.params(inputs).fit(&ds, None)?;
    let fit_s = t0.elapsed().as_secs_f64();
    rom.save(&a.output)?;
    let summary = serde_json::json!({
        "dataset": ds.name,
        "model": a.output,
        "inputs": inputs.name(),
        "samples": ds.n_samples(),
        "active_cells": rom.active.len(),
        "components": rom.n_scores(),
        "explained": rom.pca.iter().map(|p| p.explained_kept()).collect::<Vec<_>>(),
        "variograms": rom.groups.iter().map(|g| serde_json::json!({
            "component": dem::Component::ALL[g.comp].name(),
            "model": g.kriging.variogram().model,
            "ranges_scaled": g.kriging.variogram().ranges,
            "nugget_ratio": g.kriging.nugget_ratio(),
            "solver": g.kriging.solve_summary(),
        })).collect::<Vec<_>>(),
        "rsd_solver": rom.rsd.as_ref().map(|k| k.solve_summary()),
        "transport_solvers": rom.transport.as_ref().map(|t| t.kriging.iter().map(|k| k.solve_summary()).collect::<Vec<_>>()),
        "pls": rom.pls.as_ref().map(|(pls, cols)| serde_json::json!({
            "regressors": cols.iter().map(|&(c, a)| format!("t_{}{}", ["x", "y", "z"][c], a + 1)).collect::<Vec<_>>(),
            "weights": (0..pls.weights.ncols()).map(|a| (0..pls.weights.nrows()).map(|j| pls.weights[(j, a)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "coefficients": (0..pls.coef.nrows()).map(|j| pls.coef[(j, 0)]).collect::<Vec<_>>(),
            "vip": pls.vip,
        })),
        "fit_s": fit_s,
    });
    if a.json {
        println!("{summary}");
    } else {
        println!(
            "fitted {} on {} samples ({} inputs) in {:.2} s: components u_x/u_y/u_z = {:?}; wrote {}",
            ds.name,
            ds.n_samples(),
            inputs.name(),
            fit_s,
            rom.n_scores(),
            a.output.display()
        );
    }
    Ok(())
}

/// Run `derom validate`.
pub fn run_validate(a: ValidateArgs) -> anyhow::Result<()> {
    let ds = read(&a.dataset)?;
    let kfold = Folds::KFold {
        k: a.folds,
        seed: a.seed,
    };
    let schemes: Vec<Folds> = match (a.by, a.by_segment) {
        (Some(SchemeArg::Campaign), _) => vec![Folds::ByCampaign],
        (Some(SchemeArg::Segment), _) | (None, true) => vec![Folds::BySegment],
        (Some(SchemeArg::Kfold), true) => {
            anyhow::bail!("--by kfold and --by-segment contradict each other")
        }
        (Some(SchemeArg::All), _) => {
            let mut v = vec![kfold, Folds::BySegment];
            if ds.campaigns.len() > 1 {
                v.push(Folds::ByCampaign);
            }
            v
        }
        _ => vec![kfold],
    };
    let (chosen, loso) = match a.rom.inputs {
        InputsArg::Auto => {
            let (c, r) = choose_inputs(&ds, &a.rom)?;
            (c, Some(r))
        }
        InputsArg::Paper => (InputSet::Paper, None),
        InputsArg::History => (InputSet::History, None),
    };
    let input_sets: Vec<InputSet> = match a.rom.inputs {
        InputsArg::Auto => vec![InputSet::Paper, InputSet::History],
        _ => vec![chosen],
    };
    let mut reports = Vec::new();
    for &folds in &schemes {
        for &inputs in &input_sets {
            let r = match (&loso, folds == Folds::BySegment) {
                (Some(l), true) => l[usize::from(inputs == InputSet::History)].clone(),
                _ => cross_validate(&ds, &a.rom.params(inputs), folds)?,
            };
            reports.push(r);
        }
    }
    let case = ds.name.clone();
    let paper = paper_reference(&case);
    if a.json {
        let obj = serde_json::json!({
            "dataset": ds.name,
            "default_inputs": chosen.name(),
            "default_rule": "lower mean velocity PMSE (about the mean) in leave-one-segment-out",
            "leave_one_segment_out": loso.as_ref().map(|l| l.iter().map(|r| serde_json::json!({"inputs": r.inputs, "mean_velocity_pmse_pct": velocity_score(r)})).collect::<Vec<_>>()),
            "reports": reports.iter().map(|r| {
                let mut v = serde_json::to_value(r).unwrap_or_default();
                if let Some(o) = v.as_object_mut() { o.remove("assignment"); }
                v
            }).collect::<Vec<_>>(),
            "paper": paper.as_ref().map(|(rows, comps)| serde_json::json!({
                "pmse_pct": rows.iter().map(|(n, v)| (n.to_string(), *v)).collect::<std::collections::BTreeMap<_, _>>(),
                "components": comps,
                "source": "Rogers et al., AIChE J. 60 (2014) 3184, Tables 2-4",
            })),
        });
        println!("{obj}");
        return Ok(());
    }
    let smoothing = a.rom.savgol.0.map_or_else(
        || "no smoothing".to_string(),
        |s| format!("Savitzky-Golay {} points, order {}", s.window, s.order),
    );
    println!(
        "dataset {} ({} samples, {} segments); velocity RMSE in m/s; targets: {smoothing}",
        ds.name,
        ds.n_samples(),
        ds.segments().len()
    );
    if let Some(l) = &loso {
        println!(
            "default inputs: {} (leave-one-segment-out mean velocity PMSE: paper {:.2} %, history {:.2} %)",
            chosen.name(),
            velocity_score(&l[0]),
            velocity_score(&l[1])
        );
    }
    for r in &reports {
        println!(
            "\n{} CV, inputs {}{}: components u_x/u_y/u_z = {:?}{}, {:.1} s",
            r.scheme,
            r.inputs,
            if loso.is_some() && r.inputs == chosen.name() {
                " (default)"
            } else {
                ""
            },
            r.n_components,
            paper
                .as_ref()
                .map(|p| format!(" (paper {:?})", p.1))
                .unwrap_or_default(),
            r.wall_s
        );
        println!(
            "{:<12} {:>12} {:>12} {:>11} {:>13} {:>13} {:>12} {:>10} {:>8}",
            "quantity",
            "PMSE-mean %",
            "PMSE-raw %",
            "RMSE",
            "RMSE-unsm.",
            "paper PMSE %",
            "floor-mean %",
            "explained",
            "n"
        );
        for e in &r.errors {
            let p = paper
                .as_ref()
                .and_then(|(rows, _)| {
                    rows.iter()
                        .find(|(n, _)| *n == e.name)
                        .map(|(_, v)| format!("{v:.2}"))
                })
                .unwrap_or_else(|| "-".into());
            let opt = |v: Option<f64>, digits: usize| {
                v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
            };
            println!(
                "{:<12} {:>12.3} {:>12.3} {:>11.3e} {:>13} {:>13} {:>12} {:>10} {:>8}",
                e.name,
                e.pmse_mean_pct,
                e.pmse_raw_pct,
                e.rmse,
                e.rmse_unsmoothed
                    .map_or_else(|| "-".into(), |v| format!("{v:.3e}")),
                p,
                opt(e.floor_mean_pct, 3),
                opt(e.explained_share, 3),
                e.n
            );
        }
        println!(
            "(floor: the PMSE the targets' sampling noise alone gives; explained: \
             1 - (PMSE - floor) / (100 - floor))"
        );
        if r.extrapolated_queries > 0 {
            println!(
                "({} held-out queries extrapolated in rpm)",
                r.extrapolated_queries
            );
        }
    }
    Ok(())
}
