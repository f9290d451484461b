//! `derom run SCENARIO`: the ROM-driven compartment PBM over an rpm schedule, with reports,
//! CSV time series, plots and (optionally) VTK fields; or, for a `[validation]` scenario,
//! the cross-validation tables of the seed paper.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use dem::Dataset;
use derom::report::{PbmInfo, Report, RomInfo, Timing, REPORT_SCHEMA_VERSION};
use field::VelocityField;
use pbm::mesh::CompartmentParams;
use pbm::schedule::RpmSchedule;
use pbm::{PbmParams, ReportRequest, TracerPulse};

use crate::output::Staged;
use crate::rom_source::{self, RomSource};
use crate::scenario::{self, Loaded};

mod plots;
mod summary;

use plots::{plot_bands, plot_dem, plot_runs, plot_velocity};
use summary::{append_csv, append_rtd_csv, ensemble, print_summary, run_summary};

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

impl RunSpec {
    /// The PBM scenario of this run under `feed`, from `initial` particles per compartment.
    pub fn scenario(&self, feed: &pbm::schedule::Feed, initial: [f64; 2]) -> pbm::Scenario {
        pbm::Scenario {
            schedule: self.schedule.clone(),
            feed: feed.clone(),
            t_end_s: self.t_end_s,
            initial_per_compartment: initial,
        }
    }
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
    let scens: Vec<pbm::Scenario> = runs
        .iter()
        .map(|r| r.scenario(&feed, sc.file.pbm.initial_per_compartment))
        .collect();
    let mut planned = Vec::with_capacity(runs.len());
    for (r, scen) in runs.iter().zip(&scens) {
        let n = pbm::planned_steps(&params, scen)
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
        let scen = &scens[k];
        let mut field = src.rom.predictor();
        let t = Instant::now();
        // One pass: the VTK frames, when asked for, are written by an observer of this run.
        let frames = rq
            .fields
            .as_ref()
            .map(|f| crate::vtk::frame_times(scen.t_end_s, f.every_s));
        let stops = frames.clone().unwrap_or_default();
        let mut writer =
            frames.map(|times| crate::vtk::FrameWriter::new(&staged, &src.rom, scen, times));
        let sim = pbm::Simulation::with_stops(&mut field, &params, scen, &stops)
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
            if let (Some(ds), Some(dg), Some(c)) = (ds, src.digest.as_ref(), campaign) {
                rep.compare_dem = Some(derom::compare::compare_with_dem(
                    ds,
                    dg,
                    c,
                    &run,
                    params.reports.rsd_min_particles,
                ));
                if plots {
                    let dem =
                        derom::compare::dem_series(ds, dg, c, params.reports.rsd_min_particles);
                    plot_dem(&staged, &r.label, &run, &dem, runs.len() > 1)?;
                }
            }
        }
        if let Some(u) = &rq.uncertainty {
            let pb = spinner(&format!("uncertainty ensemble of {} members", u.members));
            let (v, bands) = ensemble(&src, &params, scen, u.members, u.seed)?;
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
            // Compared with a DEM campaign: its outlet RSD is read off samples that
            // average the campaign's dump frames, and the sampled RSD follows suit.
            sample_frames: match (rq.compare_dem, ds, src.digest.as_ref(), campaign) {
                (true, Some(ds), Some(dg), Some(c)) => Some(dg.sample_frames(ds, c)),
                _ => None,
            },
            // The exit ages of every window beside the DEM's, where the integrator
            // carries them.
            exit_ages: rq.compare_dem && matches!(integrator, pbm::Integrator::Uniformization),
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
        stay_phases: sc.stay_phases([mesh.nx, mesh.ny, mesh.nz])?,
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
