//! `derom run SCENARIO`: the ROM-driven compartment PBM over an rpm schedule, with reports,
//! CSV time series, plots and (optionally) VTK fields; or, for a `[validation]` scenario,
//! the cross-validation tables of the seed paper.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use dem::Dataset;
use derom::report::{
    Outcome, PbmInfo, Percentiles, Report, RomInfo, RtdReport, RunReport, TailMeans, Timing,
    Uncertainty, Vrr, REPORT_SCHEMA_VERSION,
};
use field::VelocityField;
use pbm::mesh::CompartmentParams;
use pbm::schedule::{FeedFraction, RpmSchedule};
use pbm::{PbmParams, ReportRequest, Run, TracerPulse};
use serde_json::Value;

use crate::output::Staged;
use crate::plot::{self, Band, LinePlot, Series};
use crate::rom_source::{self, RomSource};
use crate::scenario::{self, Loaded};
use rom::uncertainty;

/// Arguments of `derom run`.
#[derive(Args)]
pub struct RunArgs {
    /// Scenario file (TOML), e.g. `scenarios/default.toml`.
    pub scenario: PathBuf,
    /// Output folder (default `out/<scenario name>/`); replaced atomically.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Print the report as JSON on stdout instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
}

/// A progress line on stderr (only when stderr is a terminal).
fn spinner(msg: &str) -> indicatif::ProgressBar {
    let pb = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        indicatif::ProgressBar::new_spinner()
    } else {
        indicatif::ProgressBar::hidden()
    };
    pb.set_message(msg.to_string());
    pb.enable_steady_tick(std::time::Duration::from_millis(120));
    pb
}

/// A progress bar over `steps` PBM steps on stderr (only when stderr is a terminal).
fn progress(msg: &str, steps: u64) -> indicatif::ProgressBar {
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(steps);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} steps, eta {eta}")
    {
        pb.set_style(style);
    }
    pb.set_message(msg.to_string());
    pb
}

/// One PBM run of a scenario.
pub struct RunSpec {
    /// Label.
    pub label: String,
    /// rpm schedule.
    pub schedule: RpmSchedule,
    /// End time (s).
    pub t_end_s: f64,
}

/// Run `derom run`.
pub fn run(a: RunArgs) -> anyhow::Result<()> {
    let sc = scenario::load(&a.scenario)?;
    sc.check_schedule_sources()?;
    if let Some(t) = sc.file.t_end_s {
        if sc.file.validation.is_none() && sc.file.dt_s > 0.0 {
            sc.check_step_budget(t, None)?;
        }
    }
    let out_dir = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&sc.name));
    rom_source::params(&sc)?;
    if sc.file.validation.is_some() {
        return crate::validation::run(&sc, &out_dir, a.json);
    }
    let t_wall = Instant::now();
    let Prepared {
        src,
        params,
        runs,
        feed,
        campaign,
    } = prepare(&sc)?;
    let ds = src.dataset.as_ref();
    let rq = &sc.file.reports;
    let (lo, hi) = rom_range(&src);
    let mesh = &src.rom.mesh;
    let (integrator, face, dt, housing) = (
        params.integrator,
        params.face_velocity,
        params.dt_s,
        params.compartments.housing_radius_m,
    );
    // The exact step count of every run, before any output is staged.
    let mut planned = Vec::with_capacity(runs.len());
    for r in &runs {
        let scen = pbm::Scenario {
            schedule: r.schedule.clone(),
            feed: feed.clone(),
            t_end_s: r.t_end_s,
            initial_per_compartment: sc.file.pbm.initial_per_compartment,
        };
        let n = pbm::planned_steps(&params, &scen)
            .with_context(|| format!("{}: {}", sc.path.display(), r.label))?;
        sc.check_step_budget(r.t_end_s, Some(n))?;
        planned.push(n);
    }
    let staged = Staged::new(&out_dir)?;
    let plots = rq.plots && !a.no_plots;

    let mut run_reports = Vec::new();
    let mut csv = String::from(
        "run,t_s,rpm,feed_fraction,holdup_1,holdup_2,holdup,outlet_flow_1_per_s,outlet_flow_2_per_s,outlet_fraction,outlet_rsd,outlet_window_rsd,tracer_holdup,tracer_outlet_per_s,outlet_rsd_sampled\n",
    );
    let mut rtd_csv = String::from("run,age_s,e_per_s,cumulative,dispersion_model_e_per_s\n");
    let mut sim_s = 0.0;
    let mut finished = Vec::new();
    for (k, r) in runs.iter().enumerate() {
        let pb = progress(
            &format!("simulating {} ({}/{})", r.label, k + 1, runs.len()),
            planned[k],
        );
        let scen = pbm::Scenario {
            schedule: r.schedule.clone(),
            feed: feed.clone(),
            t_end_s: r.t_end_s,
            initial_per_compartment: sc.file.pbm.initial_per_compartment,
        };
        let mut field = src.rom.predictor();
        let t = Instant::now();
        // One pass: the VTK frames, when asked for, are written by an observer of this run.
        let frames = rq
            .fields
            .as_ref()
            .map(|f| crate::vtk::frame_times(scen.t_end_s, f.every_s));
        let stops = frames.clone().unwrap_or_default();
        let mut writer =
            frames.map(|times| crate::vtk::FrameWriter::new(&staged, &src.rom, &scen, times));
        let sim = pbm::Simulation::with_stops(&mut field, &params, &scen, &stops)
            .with_context(|| format!("{}: simulating {}", sc.path.display(), r.label))?;
        let mut observe = |s: &pbm::Simulation<'_>| -> Result<(), pbm::simulation::ObserverError> {
            if s.steps_taken() % 64 == 0 {
                pb.set_position(s.steps_taken());
            }
            match writer.as_mut() {
                Some(w) => pbm::Observer::observe(w, s),
                None => Ok(()),
            }
        };
        let run = sim
            .run(&mut observe)
            .with_context(|| format!("{}: simulating {}", sc.path.display(), r.label))?;
        if let Some(w) = writer {
            w.finish()?;
        }
        sim_s += t.elapsed().as_secs_f64();
        pb.finish_and_clear();
        append_csv(&mut csv, &r.label, &run);
        let mut rep = run_summary(&r.label, r, &run, &feed);
        if let Some(rtd) = &run.rtd {
            append_rtd_csv(&mut rtd_csv, &r.label, rtd);
        }
        if rq.compare_dem {
            if let (Some(ds), Some(c)) = (ds, campaign) {
                rep.compare_dem = Some(derom::compare::compare_with_dem(
                    ds,
                    c,
                    &run,
                    params.reports.rsd_min_particles,
                ));
            }
        }
        if let Some(u) = &rq.uncertainty {
            let pb = spinner(&format!("uncertainty ensemble of {} members", u.members));
            let (v, bands) = ensemble(&src, &params, &scen, u.members, u.seed)?;
            pb.finish_and_clear();
            rep.uncertainty = Some(v);
            if plots {
                plot_bands(&staged, &r.label, &run, &bands, runs.len() > 1)?;
            }
        }
        run_reports.push(rep);
        finished.push(run);
    }
    staged.write("timeseries.csv", &csv)?;
    if rq.rtd.is_some() {
        staged.write("rtd.csv", &rtd_csv)?;
    }
    if plots {
        let pb = spinner("plotting");
        plot_runs(&staged, &runs, &finished, &feed)?;
        plot_velocity(&staged, &src, &runs[0])?;
        pb.finish_and_clear();
    }
    let report = Report {
        schema_version: REPORT_SCHEMA_VERSION,
        scenario: sc.name.clone(),
        scenario_file: sc.path.clone(),
        description: sc.file.description.clone(),
        rom: RomInfo {
            source: src.path.clone(),
            dataset: src.rom.dataset.clone(),
            cached: src.cached,
            fit_s: src.fit_s,
            load_s: src.load_s,
            inputs: src.rom.params.inputs.name(),
            components: src.rom.n_scores(),
            active_cells: src.rom.active.len(),
            rpm_range: [lo, hi],
            settling_horizon_s: src.rom.predictor().settling_horizon_s(),
            allow_extrapolation: sc.file.rom.allow_extrapolation,
        },
        pbm: PbmInfo {
            integrator,
            face_velocity: face,
            closure: params.closure,
            flux: params.flux,
            dt_s: dt,
            mesh: sc.file.pbm.mesh.unwrap_or([mesh.nx, mesh.ny, mesh.nz]),
            housing_radius_m: housing,
            feed: feed.clone(),
            rsd_min_particles: params.reports.rsd_min_particles,
            feed_inlets: params.feed_inlets,
            capacity: params.capacity,
        },
        runs: run_reports,
        timing_s: Timing {
            total: t_wall.elapsed().as_secs_f64(),
            rom_load_or_fit: src.load_s,
            pbm: sim_s,
        },
    };
    let report = serde_json::to_value(&report)?;
    staged.write("report.json", serde_json::to_string_pretty(&report)?)?;
    let dir = staged.commit()?;
    if a.json {
        println!("{report}");
    } else {
        print_summary(&sc, &src, &report, &dir);
    }
    Ok(())
}

/// A scenario made ready to simulate.
pub struct Prepared {
    /// The ROM.
    pub src: RomSource,
    /// PBM settings.
    pub params: PbmParams,
    /// The runs.
    pub runs: Vec<RunSpec>,
    /// The feed.
    pub feed: pbm::schedule::Feed,
    /// The stored campaign of `dem_schedule`.
    pub campaign: Option<usize>,
}

/// Check a (non-validation) scenario, load its ROM and build its runs.
pub fn prepare(sc: &Loaded) -> anyhow::Result<Prepared> {
    let dt = sc.dt_s()?;
    let integrator = sc.integrator()?;
    let face = sc.file.pbm.face_velocity;

    let pb = spinner("reading the dataset and fitting the ROM (cached after the first run)");
    let src = rom_source::load(sc)?;
    pb.finish_and_clear();
    let ds = src.dataset.as_ref();
    let campaign = match &sc.file.dem_schedule {
        None => None,
        Some(name) => {
            let ds = ds.ok_or_else(|| {
                sc.err(
                    "dem_schedule",
                    format!("{name:?}"),
                    "needs rom.dataset (a model file holds no campaigns)",
                )
            })?;
            Some(
                ds.campaigns
                    .iter()
                    .position(|c| &c.name == name)
                    .ok_or_else(|| {
                        sc.err(
                            "dem_schedule",
                            format!("{name:?}"),
                            &format!(
                                "no such campaign in {} (has {})",
                                src.path.display(),
                                ds.campaigns
                                    .iter()
                                    .map(|c| c.name.as_str())
                                    .collect::<Vec<_>>()
                                    .join(", ")
                            ),
                        )
                    })?,
            )
        }
    };
    let default_feed = ds.and_then(|ds| {
        campaign
            .and_then(|c| ds.campaigns[c].feed.as_ref())
            .or_else(|| ds.campaigns.iter().find_map(|c| c.feed.as_ref()))
            .map(|f| (f.rate_per_s, f.material1_fraction))
    });
    let feed = sc.feed(default_feed)?;
    sc.check_reports(&feed)?;

    // The runs.
    let runs: Vec<RunSpec> = if let Some(c) = campaign {
        let ds = ds.context("dem_schedule needs a dataset")?;
        let (schedule, end) = campaign_schedule(ds, c)?;
        let t_end_s = match sc.file.t_end_s {
            Some(t) => positive_t_end(sc, t)?,
            None => end,
        };
        vec![RunSpec {
            label: ds.campaigns[c].name.clone(),
            schedule,
            t_end_s,
        }]
    } else {
        let t_end = sc
            .file
            .t_end_s
            .ok_or_else(|| sc.err("t_end_s", "(missing)", "required"))?;
        let t_end_s = positive_t_end(sc, t_end)?;
        if let Some(sweep) = &sc.file.sweep_rpm {
            if sweep.is_empty() {
                return Err(sc.err("sweep_rpm", "[]", "needs at least one rpm").into());
            }
            sweep
                .iter()
                .enumerate()
                .map(|(i, &rpm)| {
                    if !(rpm.is_finite() && rpm >= 0.0) {
                        return Err(sc.err(&format!("sweep_rpm[{i}]"), rpm, "must be >= 0"));
                    }
                    Ok(RunSpec {
                        label: format!("{rpm} rpm"),
                        schedule: RpmSchedule::constant(rpm)
                            .map_err(|e| sc.err("sweep_rpm", rpm, &e.to_string()))?,
                        t_end_s,
                    })
                })
                .collect::<Result<_, _>>()?
        } else {
            vec![RunSpec {
                label: sc.name.clone(),
                schedule: sc.schedule(t_end_s)?,
                t_end_s,
            }]
        }
    };
    let (lo, hi) = rom_range(&src);
    if !sc.file.rom.allow_extrapolation {
        for r in &runs {
            for (i, p) in r.schedule.points().iter().enumerate() {
                if p.t_s < r.t_end_s && (p.rpm < lo - 1e-9 || p.rpm > hi + 1e-9) {
                    let key = if sc.file.sweep_rpm.is_some() {
                        format!("sweep_rpm ({})", r.label)
                    } else if sc.file.dem_schedule.is_some() {
                        format!("dem_schedule {} point {i}", r.label)
                    } else {
                        format!("schedule[{i}].rpm")
                    };
                    return Err(sc
                        .err(
                            &key,
                            p.rpm,
                            &format!(
                                "outside the ROM's fitted range [{lo}, {hi}] rpm (set rom.allow_extrapolation = true to run it anyway)"
                            ),
                        )
                        .into());
                }
            }
        }
    }
    let rq = &sc.file.reports;
    if let Some(rtd) = &rq.rtd {
        for r in &runs {
            if rtd.pulse_t_s >= r.t_end_s {
                return Err(sc
                    .err(
                        "reports.rtd.pulse_t_s",
                        rtd.pulse_t_s,
                        &format!("at or after t_end_s = {}", r.t_end_s),
                    )
                    .into());
            }
        }
    }

    let mesh = src.rom.mesh.clone();
    let pbm_mesh = match sc.file.pbm.mesh {
        None => None,
        Some([nx, ny, nz]) => {
            if [nx, ny, nz].iter().any(|&n| n == 0 || n > 256) {
                return Err(sc
                    .err("pbm.mesh", format!("{:?}", [nx, ny, nz]), "each in 1..=256")
                    .into());
            }
            Some(field::Mesh {
                nx,
                ny,
                nz,
                ..mesh.clone()
            })
        }
    };
    let housing = match sc.file.pbm.housing_radius_m {
        Some(r) if !(r.is_finite() && r > 0.0) => {
            return Err(sc.err("pbm.housing_radius_m", r, "must be > 0").into())
        }
        Some(r) => Some(r),
        None => dem::geometry::BlenderGeometry::pbm_housing_radius_m(&mesh.geometry),
    };
    let own_mesh = pbm_mesh.is_none();
    let params = PbmParams {
        compartments: CompartmentParams {
            mesh: pbm_mesh,
            housing_radius_m: housing,
            ..Default::default()
        },
        face_velocity: face,
        integrator,
        dt_s: dt,
        allow_extrapolation: sc.file.rom.allow_extrapolation,
        reports: ReportRequest {
            outlet_rsd: rq.outlet_rsd,
            rsd_min_particles: rq
                .rsd_min_particles
                .unwrap_or(f64::from(field::DEFAULT_RSD_MIN_PARTICLES)),
            rsd_window_s: rq.rsd_window_s,
            tracer: rq.rtd.as_ref().map(|r| TracerPulse {
                t_s: r.pulse_t_s,
                particles: r.particles,
            }),
        },
        feed_inlets: sc.inlets()?,
        capacity: sc.capacity(ds.and_then(particle_diameter))?,
        // The flux closure reads counts on the field's own mesh: it is the default there
        // (with transport fields measured under a feed), the velocity closure elsewhere.
        closure: sc.closure(
            own_mesh
                && src
                    .rom
                    .transport
                    .as_ref()
                    .is_some_and(|t| t.feed_rate_per_s > 0.0),
        ),
        flux: sc.flux_params()?,
    };
    Ok(Prepared {
        src,
        params,
        runs,
        feed,
        campaign,
    })
}

/// Diameter (m) of the DEM particles of a dataset: twice the deck's `r` parameter, when all
/// campaigns agree.
pub fn particle_diameter(ds: &Dataset) -> Option<f64> {
    let r: Vec<f64> = ds
        .campaigns
        .iter()
        .filter_map(|c| c.provenance.parameters.get("r").copied())
        .collect();
    let first = *r.first()?;
    r.iter()
        .all(|&x| (x - first).abs() <= 1e-12)
        .then_some(2.0 * first)
}

fn positive_t_end(sc: &Loaded, t: f64) -> Result<f64, scenario::ScenarioError> {
    if t.is_finite() && t > 0.0 {
        Ok(t)
    } else {
        Err(sc.err("t_end_s", t, "must be a finite number > 0"))
    }
}

/// Fitted rpm range of the ROM.
pub fn rom_range(src: &RomSource) -> (f64, f64) {
    src.rom.predictor().rpm_range()
}

/// A campaign's own schedule on its own clock, and its end (its last sample).
pub fn campaign_schedule(ds: &Dataset, c: usize) -> anyhow::Result<(RpmSchedule, f64)> {
    let camp = &ds.campaigns[c];
    let end = ds
        .samples
        .iter()
        .filter(|s| s.campaign as usize == c)
        .map(|s| s.t_s)
        .fold(0.0, f64::max);
    let pts: Vec<pbm::schedule::RpmPoint> = camp
        .provenance
        .schedule
        .iter()
        .filter(|p| p.t_s < end)
        .map(|p| pbm::schedule::RpmPoint {
            t_s: p.t_s,
            rpm: p.rpm,
            ramp: p.ramp,
        })
        .collect();
    let sched = RpmSchedule::new(pts)
        .with_context(|| format!("campaign {}: its recorded schedule", camp.name))?;
    Ok((sched, end))
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| format!("{x}"))
}

fn append_csv(csv: &mut String, label: &str, run: &Run) {
    for r in &run.records {
        let _ = writeln!(
            csv,
            "{label},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.t_s,
            r.rpm,
            r.feed_fraction,
            r.holdup[0],
            r.holdup[1],
            r.holdup[0] + r.holdup[1],
            r.outlet_flow_per_s[0],
            r.outlet_flow_per_s[1],
            opt(r.outlet_fraction),
            opt(r.outlet_rsd),
            opt(r.outlet_window_rsd),
            opt(r.tracer.map(|t| t[0])),
            opt(r.tracer.map(|t| t[1])),
            opt(r.outlet_rsd_sampled),
        );
    }
}

fn append_rtd_csv(csv: &mut String, label: &str, rtd: &pbm::Rtd) {
    for j in 0..rtd.age_s.len() {
        let model = rtd
            .peclet
            .map(|pe| pbm::rtd::dispersion_e(rtd.age_s[j], rtd.mean_s, pe));
        let _ = writeln!(
            csv,
            "{label},{},{},{},{}",
            rtd.age_s[j],
            rtd.e_per_s[j],
            rtd.cumulative[j],
            opt(model)
        );
    }
}

/// Mean over the records with `t > t_end − window`.
fn tail_mean(run: &Run, window_s: f64, f: impl Fn(&pbm::Record) -> Option<f64>) -> Option<f64> {
    let t_end = run.records.last()?.t_s;
    let v: Vec<f64> = run
        .records
        .iter()
        .filter(|r| r.t_s > t_end - window_s)
        .filter_map(f)
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn run_summary(label: &str, spec: &RunSpec, run: &Run, feed: &pbm::schedule::Feed) -> RunReport {
    let last = run.records.last().cloned().unwrap_or_default();
    let h_tail = tail_mean(run, 10.0, |r| Some(r.holdup[0] + r.holdup[1]));
    let q_tail = tail_mean(run, 10.0, |r| {
        Some(r.outlet_flow_per_s[0] + r.outlet_flow_per_s[1])
    });
    let rtd = run.rtd.as_ref().map(|rtd| RtdReport {
        pulse_t_s: rtd.t_pulse_s,
        injected_particles: rtd.injected,
        recovered_fraction: rtd.recovered,
        mean_residence_time_s: rtd.mean_s,
        variance_s2: rtd.variance_s2,
        sigma2_over_tau2: rtd.sigma2_theta,
        peclet_open_open: rtd.peclet,
        blade_passes: rtd.blade_passes,
        e_integral: derom::compare::trapezoid(&rtd.age_s, &rtd.e_per_s),
    });
    let vrr = match (&run.rtd, &feed.fraction) {
        (Some(rtd), FeedFraction::WhiteNoise { interval_s, .. }) => Some(Vrr {
            interval_s: *interval_s,
            from_rtd: rtd.variance_reduction(*interval_s),
            direct: pbm::report::variance_reduction_direct(&run.records, rtd.t_pulse_s),
            burn_in_s: rtd.t_pulse_s,
        }),
        _ => None,
    };
    RunReport {
        label: label.to_string(),
        t_end_s: spec.t_end_s,
        schedule: spec.schedule.points().to_vec(),
        health: run.health.clone(),
        compartments: run.n_compartments,
        final_: Outcome {
            holdup_particles: last.holdup[0] + last.holdup[1],
            holdup_material1_particles: last.holdup[0],
            outlet_flow_per_s: last.outlet_flow_per_s[0] + last.outlet_flow_per_s[1],
            outlet_fraction: last.outlet_fraction,
            outlet_rsd: last.outlet_rsd,
            outlet_rsd_sampled: last.outlet_rsd_sampled,
            outlet_window_rsd: last.outlet_window_rsd,
        },
        last_10s_mean: TailMeans {
            holdup_particles: h_tail,
            outlet_flow_per_s: q_tail,
            outlet_fraction: tail_mean(run, 10.0, |r| r.outlet_fraction),
            outlet_rsd: tail_mean(run, 10.0, |r| r.outlet_rsd),
            outlet_rsd_sampled: tail_mean(run, 10.0, |r| r.outlet_rsd_sampled),
            outlet_window_rsd: tail_mean(run, 10.0, |r| r.outlet_window_rsd),
            holdup_over_outflow_s: h_tail
                .zip(q_tail)
                .and_then(|(h, q)| (q > 0.0).then(|| h / q)),
        },
        rtd,
        vrr,
        compare_dem: None,
        uncertainty: None,
    }
}

type Bands = Vec<(&'static str, &'static str, [Vec<f64>; 3])>;

/// Run the ensemble and summarise its bands.
fn ensemble(
    src: &RomSource,
    params: &PbmParams,
    scen: &pbm::Scenario,
    members: usize,
    seed: u64,
) -> anyhow::Result<(Uncertainty, Bands)> {
    let t = Instant::now();
    let cache = uncertainty::SigmaCache::default();
    // The members draw the velocity scores only, so they run the velocity closure (the
    // report says so); draws of the transport scores are not implemented.
    let params = &PbmParams {
        closure: pbm::Closure::Velocity,
        ..params.clone()
    };
    // Members in parallel: each draw is a pure function of (seed, member, segment, score),
    // so the bands do not depend on the threads.
    use rayon::prelude::*;
    let runs: Vec<Run> = (0..members)
        .into_par_iter()
        .map(|m| {
            let mut f = uncertainty::Member::new(&src.rom, &cache, seed, m as u64);
            pbm::simulate(&mut f, params, scen).with_context(|| format!("uncertainty member {m}"))
        })
        .collect::<anyhow::Result<_>>()?;
    let times: Vec<f64> = runs
        .first()
        .map(|r| r.records.iter().map(|r| r.t_s).collect())
        .unwrap_or_default();
    let hold: Vec<Vec<Option<f64>>> = runs
        .iter()
        .map(|run| {
            run.records
                .iter()
                .map(|r| Some(r.holdup[0] + r.holdup[1]))
                .collect()
        })
        .collect();
    let frac: Vec<Vec<Option<f64>>> = runs
        .iter()
        .map(|run| run.records.iter().map(|r| r.outlet_fraction).collect())
        .collect();
    let rsd: Vec<Vec<Option<f64>>> = runs
        .iter()
        .map(|run| run.records.iter().map(|r| r.outlet_rsd).collect())
        .collect();
    let bands: Bands = vec![
        ("holdup", "hold-up (particles)", uncertainty::bands(&hold)),
        (
            "outlet_fraction",
            "outlet material-1 fraction (-)",
            uncertainty::bands(&frac),
        ),
        (
            "outlet_rsd",
            "outlet RSD, Eq. 8 (-)",
            uncertainty::bands(&rsd),
        ),
    ];
    let last = times.len().saturating_sub(1);
    let final_ = bands
        .iter()
        .map(|(k, _, b)| {
            (
                *k,
                Percentiles {
                    final_p05: b[0].get(last).copied(),
                    final_p50: b[1].get(last).copied(),
                    final_p95: b[2].get(last).copied(),
                },
            )
        })
        .collect();
    let v = Uncertainty {
        members,
        closure: "velocity",
        seed,
        method: "score draws from the Kriging predictive distribution, one per member, score \
                 and schedule segment",
        sigma_evaluations: cache.evaluations(),
        wall_s: t.elapsed().as_secs_f64(),
        final_,
    };
    let mut out = bands;
    out.push(("t", "", [times.clone(), times.clone(), times]));
    Ok((v, out))
}

fn file_label(label: &str, multi: bool) -> String {
    if multi {
        format!(
            "-{}",
            label
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
                .collect::<String>()
        )
    } else {
        String::new()
    }
}

fn plot_bands(
    staged: &Staged,
    label: &str,
    run: &Run,
    bands: &Bands,
    multi: bool,
) -> anyhow::Result<()> {
    let t = &bands.last().context("no times")?.2[0];
    let rt: Vec<f64> = run.records.iter().map(|r| r.t_s).collect();
    for (key, ylab, b) in &bands[..bands.len() - 1] {
        let mean: Vec<f64> = run
            .records
            .iter()
            .map(|r| match *key {
                "holdup" => r.holdup[0] + r.holdup[1],
                "outlet_fraction" => r.outlet_fraction.unwrap_or(f64::NAN),
                _ => r.outlet_rsd.unwrap_or(f64::NAN),
            })
            .collect();
        plot::line_plot(
            &staged
                .path()
                .join(format!("uncertainty_{key}{}.png", file_label(label, multi))),
            &LinePlot {
                title: &format!("{label}: Kriging uncertainty carried through the PBM"),
                x_label: "time (s)",
                y_label: ylab,
                series: vec![
                    Series {
                        label: "ROM mean field",
                        x: &rt,
                        y: &mean,
                        dashed: false,
                    },
                    Series {
                        label: "ensemble median",
                        x: t,
                        y: &b[1],
                        dashed: true,
                    },
                ],
                bands: vec![Band {
                    label: "ensemble 5-95 %",
                    x: t,
                    lo: &b[0],
                    hi: &b[2],
                }],
                log_x: false,
            },
        )?;
    }
    Ok(())
}

fn plot_runs(
    staged: &Staged,
    runs: &[RunSpec],
    finished: &[Run],
    feed: &pbm::schedule::Feed,
) -> anyhow::Result<()> {
    let ts: Vec<Vec<f64>> = finished
        .iter()
        .map(|r| r.records.iter().map(|x| x.t_s).collect())
        .collect();
    let col = |f: &dyn Fn(&pbm::Record) -> f64| -> Vec<Vec<f64>> {
        finished
            .iter()
            .map(|r| r.records.iter().map(f).collect())
            .collect()
    };
    let hold = col(&|r| r.holdup[0] + r.holdup[1]);
    let flow = col(&|r| r.outlet_flow_per_s[0] + r.outlet_flow_per_s[1]);
    let frac = col(&|r| r.outlet_fraction.unwrap_or(f64::NAN));
    let feedf = col(&|r| r.feed_fraction);
    let rsd = col(&|r| r.outlet_rsd.unwrap_or(f64::NAN));
    let wrsd = col(&|r| r.outlet_window_rsd.unwrap_or(f64::NAN));
    let rpm = col(&|r| r.rpm);
    let series = |ys: &[Vec<f64>], suffix: &str| -> Vec<(String, usize)> {
        (0..ys.len())
            .map(|k| (format!("{}{suffix}", runs[k].label), k))
            .collect()
    };
    let simple = |name: &str, title: &str, ylab: &str, ys: &[Vec<f64>]| -> anyhow::Result<()> {
        let labels = series(ys, "");
        plot::line_plot(
            &staged.path().join(name),
            &LinePlot {
                title,
                x_label: "time (s)",
                y_label: ylab,
                series: labels
                    .iter()
                    .map(|(l, k)| Series {
                        label: l,
                        x: &ts[*k],
                        y: &ys[*k],
                        dashed: false,
                    })
                    .collect(),
                bands: vec![],
                log_x: false,
            },
        )
    };
    simple("holdup.png", "Hold-up", "hold-up (particles)", &hold)?;
    simple(
        "outlet_flow.png",
        "Outlet flow",
        "outlet flow (particles/s)",
        &flow,
    )?;
    simple("rpm.png", "Blade speed", "blade speed (rpm)", &rpm)?;
    {
        let mut s: Vec<Series> = Vec::new();
        let l1 = series(&frac, " outlet");
        let l2 = series(&feedf, " feed");
        // The feed first, so the (smoother) outlet is drawn over it.
        if !matches!(feed.fraction, FeedFraction::Constant(_)) {
            for (l, k) in &l2 {
                s.push(Series {
                    label: l,
                    x: &ts[*k],
                    y: &feedf[*k],
                    dashed: false,
                });
            }
        }
        for (l, k) in &l1 {
            s.push(Series {
                label: l,
                x: &ts[*k],
                y: &frac[*k],
                dashed: false,
            });
        }
        plot::line_plot(
            &staged.path().join("outlet_composition.png"),
            &LinePlot {
                title: "Outlet composition",
                x_label: "time (s)",
                y_label: "material-1 fraction (-)",
                series: s,
                bands: vec![],
                log_x: false,
            },
        )?;
    }
    if finished.iter().any(|r| {
        r.records
            .iter()
            .any(|x| x.outlet_rsd.is_some() || x.outlet_window_rsd.is_some())
    }) {
        let l1 = series(&rsd, ": Eq. 8 over outlet compartments");
        let l2 = series(&wrsd, ": outlet stream, moving window");
        let mut s: Vec<Series> = Vec::new();
        for (l, k) in &l1 {
            s.push(Series {
                label: l,
                x: &ts[*k],
                y: &rsd[*k],
                dashed: false,
            });
        }
        for (l, k) in &l2 {
            if wrsd[*k].iter().any(|v| v.is_finite()) {
                s.push(Series {
                    label: l,
                    x: &ts[*k],
                    y: &wrsd[*k],
                    dashed: true,
                });
            }
        }
        plot::line_plot(
            &staged.path().join("outlet_rsd.png"),
            &LinePlot {
                title: "Outlet RSD",
                x_label: "time (s)",
                y_label: "RSD (-)",
                series: s,
                bands: vec![],
                log_x: false,
            },
        )?;
    }
    let with_rtd: Vec<(usize, &pbm::Rtd)> = finished
        .iter()
        .enumerate()
        .filter_map(|(k, r)| r.rtd.as_ref().map(|x| (k, x)))
        .collect();
    if !with_rtd.is_empty() {
        let models: Vec<Vec<f64>> = with_rtd
            .iter()
            .map(|(_, r)| {
                r.age_s
                    .iter()
                    .map(|&s| {
                        r.peclet
                            .map_or(f64::NAN, |pe| pbm::rtd::dispersion_e(s, r.mean_s, pe))
                    })
                    .collect()
            })
            .collect();
        let labels: Vec<(String, String)> = with_rtd
            .iter()
            .map(|(k, r)| {
                (
                    format!("{} (τ = {:.1} s)", runs[*k].label, r.mean_s),
                    format!(
                        "{}: dispersion model, Pe = {}",
                        runs[*k].label,
                        r.peclet.map_or("-".into(), |p| format!("{p:.1}"))
                    ),
                )
            })
            .collect();
        let mut s = Vec::new();
        for (j, (_, r)) in with_rtd.iter().enumerate() {
            s.push(Series {
                label: &labels[j].0,
                x: &r.age_s,
                y: &r.e_per_s,
                dashed: false,
            });
            s.push(Series {
                label: &labels[j].1,
                x: &r.age_s,
                y: &models[j],
                dashed: true,
            });
        }
        plot::line_plot(
            &staged.path().join("rtd.png"),
            &LinePlot {
                title: "Residence time distribution E(t) from a tracer pulse",
                x_label: "time since the pulse (s)",
                y_label: "E(t) (1/s)",
                series: s,
                bands: vec![],
                log_x: false,
            },
        )?;
    }
    Ok(())
}

/// ROM velocity per axial slice at the end of the first run's schedule.
fn plot_velocity(staged: &Staged, src: &RomSource, r: &RunSpec) -> anyhow::Result<()> {
    let (q, _) = r.schedule.query_at(r.t_end_s);
    let mut pred = src.rom.predictor();
    let m = src.rom.mesh.clone();
    let n = m.n_cells();
    let mut u = vec![0.0; 3 * n];
    pred.predict_into(q, &mut u)
        .context("ROM field for the velocity plot")?;
    for (c, name) in ["u_x", "u_y", "u_z"].iter().enumerate() {
        let panels = (0..m.nx)
            .map(|ix| {
                let mut values = Vec::with_capacity(m.ny * m.nz);
                for iz in 0..m.nz {
                    for iy in 0..m.ny {
                        let cell = m.index(ix, iy, iz);
                        values.push(if pred.is_active(cell) {
                            u[c * n + cell]
                        } else {
                            f64::NAN
                        });
                    }
                }
                let h = (m.hi[0] - m.lo[0]) / m.nx as f64;
                plot::Panel {
                    title: format!(
                        "slice {}, x = {:.3} m",
                        ix + 1,
                        m.lo[0] + (ix as f64 + 0.5) * h
                    ),
                    nx: m.ny,
                    ny: m.nz,
                    values,
                }
            })
            .collect();
        plot::panel_grid(
            &staged.path().join(format!("velocity_{}.png", &name.replace('_', ""))),
            &plot::PanelGrid {
                title: &format!(
                    "ROM {name} per axial slice at t = {} s ({} rpm, {:.1} s after the last change)",
                    r.t_end_s, q.rpm, q.t_since_change_s
                ),
                x_label: "y (cell)",
                y_label: "z (cell)",
                colour_label: &format!("{name} (m/s)"),
                panels,
                columns: m.nx.min(3),
                diverging: true,
            },
        )?;
    }
    Ok(())
}

fn print_summary(sc: &Loaded, src: &RomSource, report: &Value, dir: &std::path::Path) {
    use std::io::Write as _;
    // A closed stdout (e.g. `| head`) is not an error of the run: the result is written.
    let mut o = std::io::stdout().lock();
    macro_rules! out {
        ($o:expr, $($t:tt)*) => { let _ = writeln!($o, $($t)*); };
    }
    out!(
        o,
        "scenario {}: ROM {} ({}; {}), {} run(s), {:.2} s in all",
        sc.name,
        src.path.display(),
        if src.cached {
            "cached".to_string()
        } else {
            format!("fitted in {:.1} s", src.fit_s)
        },
        src.rom.params.inputs.name(),
        report["runs"].as_array().map_or(0, Vec::len),
        report["timing_s"]["total"].as_f64().unwrap_or(f64::NAN)
    );
    let f = |v: &Value| v.as_f64().map_or("-".to_string(), |x| format!("{x:.4}"));
    for r in report["runs"].as_array().into_iter().flatten() {
        out!(o,
            "  {}: hold-up {:.0} particles at {} s (mean of the last 10 s {:.0}); outlet fraction {}; outlet RSD {}; mass balance {:.1e}; min count {:.2e}",
            r["label"].as_str().unwrap_or("?"),
            r["final"]["holdup_particles"].as_f64().unwrap_or(f64::NAN),
            r["t_end_s"],
            r["last_10s_mean"]["holdup_particles"].as_f64().unwrap_or(f64::NAN),
            f(&r["last_10s_mean"]["outlet_fraction"]),
            f(&r["last_10s_mean"]["outlet_rsd"]),
            r["health"]["mass_balance_rel_error"].as_f64().unwrap_or(f64::NAN),
            r["health"]["min_count"].as_f64().unwrap_or(f64::NAN),
        );
        if r.get("rtd").is_some() {
            out!(
                o,
                "    RTD: τ = {} s, σ²/τ² = {}, Pe = {}, {} blade passes, recovered {}",
                f(&r["rtd"]["mean_residence_time_s"]),
                f(&r["rtd"]["sigma2_over_tau2"]),
                f(&r["rtd"]["peclet_open_open"]),
                f(&r["rtd"]["blade_passes"]),
                f(&r["rtd"]["recovered_fraction"]),
            );
        }
        if r.get("vrr").is_some() {
            out!(
                o,
                "    VRR: {} from the RTD, {} direct",
                f(&r["vrr"]["from_rtd"]),
                f(&r["vrr"]["direct"])
            );
        }
        if r.get("compare_dem").is_some() {
            let c = &r["compare_dem"];
            out!(o,
                "    against the DEM: hold-up RMSE {} (DEM mean {}), outlet-fraction RMSE {}, outlet-slice RSD RMSE {}",
                f(&c["holdup_particles"]["rmse"]),
                f(&c["holdup_particles"]["dem_mean"]),
                f(&c["outlet_fraction"]["rmse"]),
                f(&c["outlet_slice_rsd"]["rmse"]),
            );
        }
    }
    out!(o, "wrote {}", dir.display());
}
