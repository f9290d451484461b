//! The schema of `report.json`, the report `derom run` writes (and prints with `--json`).
//!
//! Version [`REPORT_SCHEMA_VERSION`]. Units are SI unless the key says otherwise (`rpm`,
//! `_particles`, `_per_s`); optional values are `null` when they do not apply (no outlet
//! compartment above the RSD threshold, no outflow yet) and optional tables (`rtd`, `vrr`,
//! `compare_dem`, `uncertainty`) are absent when not asked for.
//!
//! ```text
//! { schema_version, scenario, scenario_file, description,
//!   rom:  { source, dataset, cached, fit_s, load_s, inputs, components[], active_cells,
//!           rpm_range[2], settling_horizon_s, allow_extrapolation },
//!   pbm:  { integrator, face_velocity, closure, flux, dt_s, mesh[3], housing_radius_m,
//!           feed, rsd_min_particles, feed_inlets, capacity },
//!   runs: [ { label, t_end_s, schedule[], health, compartments,
//!             final: { holdup_particles, holdup_material1_particles, outlet_flow_per_s,
//!                      outlet_fraction, outlet_rsd, outlet_rsd_sampled, outlet_window_rsd },
//!             last_10s_mean: { ..., holdup_over_outflow_s },
//!             rtd?, vrr?, compare_dem?, uncertainty? } ],
//!   timing_s: { total, rom_load_or_fit, pbm } }
//! ```

use std::path::PathBuf;

use serde::Serialize;

/// Version of the `report.json` schema this build writes.
pub const REPORT_SCHEMA_VERSION: u32 = 1;

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// [`REPORT_SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Scenario name.
    pub scenario: String,
    /// Scenario file.
    pub scenario_file: PathBuf,
    /// The scenario's description.
    pub description: Option<String>,
    /// The ROM used.
    pub rom: RomInfo,
    /// The PBM settings.
    pub pbm: PbmInfo,
    /// One entry per run (one per `sweep_rpm` value, else one).
    pub runs: Vec<RunReport>,
    /// Wall times (s).
    pub timing_s: Timing,
}

/// The ROM of a run.
#[derive(Debug, Clone, Serialize)]
pub struct RomInfo {
    /// Dataset or model file.
    pub source: PathBuf,
    /// Name of the dataset the model was fitted on.
    pub dataset: String,
    /// Whether the model came from the cache.
    pub cached: bool,
    /// Fit time (s; 0 when loaded).
    pub fit_s: f64,
    /// Reading the dataset and loading or fitting the model (s).
    pub load_s: f64,
    /// Kriging input set (`history` or `paper`).
    pub inputs: &'static str,
    /// Principal components kept per velocity component.
    pub components: Vec<usize>,
    /// Cells of the velocity state space.
    pub active_cells: usize,
    /// Fitted rpm range.
    pub rpm_range: [f64; 2],
    /// Longest fitted time since a change (s).
    pub settling_horizon_s: f64,
    /// Whether rpm outside the range were run.
    pub allow_extrapolation: bool,
}

/// The PBM settings of a run.
#[derive(Debug, Clone, Serialize)]
pub struct PbmInfo {
    /// Time integrator.
    pub integrator: pbm::Integrator,
    /// Face-velocity rule of the velocity closure.
    pub face_velocity: pbm::flux::FaceVelocity,
    /// Rate closure.
    pub closure: pbm::Closure,
    /// Flux-closure settings.
    pub flux: pbm::flux_closure::FluxClosureParams,
    /// Coupling step (s).
    pub dt_s: f64,
    /// PBM mesh.
    pub mesh: [usize; 3],
    /// Housing radius (m).
    pub housing_radius_m: Option<f64>,
    /// Feed.
    pub feed: pbm::schedule::Feed,
    /// Eq. 8 threshold (particles).
    pub rsd_min_particles: f64,
    /// Where the feed enters.
    pub feed_inlets: pbm::FeedInlets,
    /// Capacity closure.
    pub capacity: Option<pbm::Capacity>,
}

/// Wall times (s).
#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    /// The whole command.
    pub total: f64,
    /// Loading or fitting the ROM.
    pub rom_load_or_fit: f64,
    /// The PBM runs.
    pub pbm: f64,
}

/// One run.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Label (`run`, or `rpm_<value>` in a sweep).
    pub label: String,
    /// End time (s).
    pub t_end_s: f64,
    /// The rpm schedule run.
    pub schedule: Vec<pbm::schedule::RpmPoint>,
    /// Numerical health.
    pub health: pbm::Health,
    /// Number of compartments.
    pub compartments: usize,
    /// Values at the end.
    #[serde(rename = "final")]
    pub final_: Outcome,
    /// Means over the last 10 s.
    pub last_10s_mean: TailMeans,
    /// Residence-time distribution (with `[reports] rtd`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rtd: Option<RtdReport>,
    /// Variance reduction ratio (a white-noise feed with an RTD).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vrr: Option<Vrr>,
    /// The DEM beside the PBM (with `[reports] compare_dem` and `dem_schedule`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub compare_dem: Option<DemComparison>,
    /// The Kriging ensemble's bands (with `[reports.uncertainty]`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<Uncertainty>,
}

/// Values at one time.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// Hold-up (particles).
    pub holdup_particles: f64,
    /// Hold-up of material 1 (particles).
    pub holdup_material1_particles: f64,
    /// Outlet flow (particles/s).
    pub outlet_flow_per_s: f64,
    /// Outlet material-1 fraction.
    pub outlet_fraction: Option<f64>,
    /// Mean-field Eq. 8 RSD over the outlet slice.
    pub outlet_rsd: Option<f64>,
    /// Eq. 8 RSD with the counting noise of the compartments' counts.
    pub outlet_rsd_sampled: Option<f64>,
    /// RSD of the outlet stream over the trailing window.
    pub outlet_window_rsd: Option<f64>,
}

/// Means over the last 10 s of a run.
#[derive(Debug, Clone, Serialize)]
pub struct TailMeans {
    /// Hold-up (particles).
    pub holdup_particles: Option<f64>,
    /// Outlet flow (particles/s).
    pub outlet_flow_per_s: Option<f64>,
    /// Outlet material-1 fraction.
    pub outlet_fraction: Option<f64>,
    /// Mean-field outlet RSD.
    pub outlet_rsd: Option<f64>,
    /// Outlet RSD with counting noise.
    pub outlet_rsd_sampled: Option<f64>,
    /// Outlet-stream RSD.
    pub outlet_window_rsd: Option<f64>,
    /// Hold-up over outflow (s): the mean residence time at steady state.
    pub holdup_over_outflow_s: Option<f64>,
}

/// RTD moments of the tracer pulse.
#[derive(Debug, Clone, Serialize)]
pub struct RtdReport {
    /// Pulse time (s).
    pub pulse_t_s: f64,
    /// Tracer injected (particles).
    pub injected_particles: f64,
    /// Fraction recovered at the outlet by the end.
    pub recovered_fraction: f64,
    /// Mean residence time (s).
    pub mean_residence_time_s: f64,
    /// Variance (s²).
    pub variance_s2: f64,
    /// σ²/τ².
    pub sigma2_over_tau2: f64,
    /// Open–open Péclet number.
    pub peclet_open_open: Option<f64>,
    /// Blade passes in one mean residence time.
    pub blade_passes: f64,
    /// Median exit age (s); `None` when less than half was recovered.
    pub p50_s: Option<f64>,
    /// 95th percentile of the exit age (s); `None` when less than 95 % was recovered.
    pub p95_s: Option<f64>,
    /// 99th percentile of the exit age (s); `None` when less than 99 % was recovered.
    pub p99_s: Option<f64>,
    /// `∫ E dt` over the recorded ages.
    pub e_integral: f64,
}

/// Variance reduction ratio of a white-noise feed.
#[derive(Debug, Clone, Serialize)]
pub struct Vrr {
    /// Noise interval (s).
    pub interval_s: f64,
    /// From the RTD.
    pub from_rtd: Option<f64>,
    /// From the simulated outlet.
    pub direct: Option<f64>,
    /// Records before this time are left out (s).
    pub burn_in_s: f64,
}

/// RMSE of a PBM series against the DEM's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rmse {
    /// Root-mean-square difference.
    pub rmse: f64,
    /// DEM mean.
    pub dem_mean: f64,
    /// PBM mean.
    pub pbm_mean: f64,
    /// Pairs.
    pub n: usize,
}

/// One constant-rpm window of a DEM campaign, PBM beside DEM over its last 10 s.
#[derive(Debug, Clone, Serialize)]
pub struct DemWindow {
    /// rpm of the window.
    pub rpm: f64,
    /// rpm before it.
    pub prev_rpm: f64,
    /// Start (s).
    pub t_start_s: f64,
    /// End (s).
    pub t_end_s: f64,
    /// DEM hold-up (particles).
    pub dem_holdup: f64,
    /// PBM hold-up (particles).
    pub pbm_holdup: f64,
    /// `(PBM − DEM) / DEM`.
    pub rel_error: f64,
    /// DEM hold-up drift over the window's last 15 s.
    pub dem_drift_15s: Option<f64>,
    /// Whether the drift is within ±2 %.
    pub dem_settled: bool,
    /// PBM mean-field outlet RSD, over the window's last 10 s where it and the two below
    /// exist (it needs two mean-field compartments over the Eq. 8 threshold).
    pub pbm_outlet_rsd: Option<f64>,
    /// PBM expected RSD of the sampled outlet (counting noise, frame averaging and the
    /// threshold's selection: `pbm::report::rsd_eq8_sampled_thresholded`), over the
    /// window's last 10 s where it and the DEM's exist.
    pub pbm_outlet_rsd_sampled: Option<f64>,
    /// DEM outlet-slice RSD, over the same samples as the sampled RSD.
    pub dem_outlet_slice_rsd: Option<f64>,
    /// PBM outlet material-1 fraction, mean over the window's last 10 s where the DEM's
    /// exists.
    pub pbm_outlet_fraction: Option<f64>,
    /// DEM outlet material-1 fraction (21-sample centred means), same samples.
    pub dem_outlet_fraction: Option<f64>,
    /// DEM stream RSD over the window's last 10 s: of the material-1 fraction of the
    /// particles that left in each sample (`derom::compare::stream_rsd`).
    pub dem_stream_rsd: Option<f64>,
    /// PBM expected stream RSD of such samples: the mean-field outlet fraction with each
    /// sample's Poisson-binomial counting noise (`derom::compare::sampled_stream_rsd`).
    pub pbm_stream_rsd_sampled: Option<f64>,
    /// The window of exit times whose ages are compared (s): the last 15 s of the window,
    /// or all of it when shorter.
    pub exit_window_s: (f64, f64),
    /// DEM mean exit age `τ` over that window (s): the particles' own ages.
    pub dem_exit_tau_s: Option<f64>,
    /// PBM mean exit age over it (s), from the age moments of the discharge
    /// (`pbm::report::exit_age_window`; the uniformization integrator only).
    pub pbm_exit_tau_s: Option<f64>,
    /// DEM `σ²/τ²` of those exit ages.
    pub dem_exit_sigma2_theta: Option<f64>,
    /// Its standard error from the sampling of the exits (delta method,
    /// `dem::exit_ages::AgeStats::sigma2_theta_se`).
    pub dem_exit_sigma2_theta_se: Option<f64>,
    /// PBM `σ²/τ²` of those exit ages.
    pub pbm_exit_sigma2_theta: Option<f64>,
}

/// The PBM against a stored DEM campaign.
#[derive(Debug, Clone, Serialize)]
pub struct DemComparison {
    /// Campaign name.
    pub campaign: String,
    /// Constant-rpm windows.
    pub windows: Vec<DemWindow>,
    /// Hold-up (particles).
    pub holdup_particles: Option<Rmse>,
    /// Outlet flow (particles/s).
    pub outlet_flow_per_s: Option<Rmse>,
    /// Outlet material-1 fraction.
    pub outlet_fraction: Option<Rmse>,
    /// Mean-field outlet RSD against the DEM's outlet-slice RSD.
    pub outlet_slice_rsd: Option<Rmse>,
    /// Outlet RSD with counting noise against the DEM's.
    pub outlet_slice_rsd_sampled: Option<Rmse>,
    /// What the DEM numbers count.
    pub note: String,
}

/// Bands of the Kriging ensemble at the end of a run.
#[derive(Debug, Clone, Serialize)]
pub struct Uncertainty {
    /// Members.
    pub members: usize,
    /// Rate closure of the members.
    pub closure: &'static str,
    /// Seed of the draws.
    pub seed: u64,
    /// What is drawn.
    pub method: &'static str,
    /// Kriging variance evaluations.
    pub sigma_evaluations: usize,
    /// Wall time of the ensemble (s).
    pub wall_s: f64,
    /// 5th, 50th, 95th percentiles at the end, per quantity.
    #[serde(rename = "final")]
    pub final_: std::collections::BTreeMap<&'static str, Percentiles>,
}

/// Three percentiles of a quantity.
#[derive(Debug, Clone, Serialize)]
pub struct Percentiles {
    /// 5th.
    pub final_p05: Option<f64>,
    /// 50th.
    pub final_p50: Option<f64>,
    /// 95th.
    pub final_p95: Option<f64>,
}
