//! Scenario files (`scenarios/*.toml`): what `derom run` reads.
//!
//! A scenario names the ROM source, the PBM mesh and integrator, the feed, the rpm schedule,
//! the end time and step, and the reports. Relative paths are relative to the scenario
//! file. Every problem is reported as one line naming the file, the key and the value:
//! `FILE:LINE: message` for TOML syntax, unknown keys and wrong types, and
//! `FILE: key = value: why` for values that parse but make no sense.
//!
//! ```toml
//! name = "default"
//! t_end_s = 300.0            # end time (s)
//! dt_s = 0.1                 # coupling step (s): the ROM is evaluated once per step
//!
//! [rom]
//! dataset = "../data/dem/full-blender.drds"   # fitted on the fly and cached, or
//! # model = "model.drom"                      # a model written by `derom fit`
//! inputs = "history"         # or "paper": (rpm, time since change)
//!
//! [pbm]
//! integrator = "uniformization"   # or { kind = "backward_euler", max_step_s = 0.05 }, ...
//! face_velocity = "upwind"
//!
//! [feed]                     # left out: the dataset's own feed (rate, fraction)
//! rate_per_s = 250.0
//! fraction = 0.5             # or { kind = "white_noise", mean = 0.5, std_dev = 0.05, ... }
//!
//! [[schedule]]               # steps and linear ramps; or dem_schedule = "CAMPAIGN"
//! t_s = 0.0
//! rpm = 250.0
//!
//! [reports]
//! outlet_rsd = true
//! rtd = { pulse_t_s = 200.0 }
//! ```
// Readers of outside data: no panic may be reachable from a file's content.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

use std::path::{Path, PathBuf};

use serde::Deserialize;

mod check;

/// A problem with a scenario file; each variant displays as one line naming the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// The file could not be read (missing, too large, not UTF-8).
    #[error("{}: cannot read: {msg}", path.display())]
    Read {
        /// The scenario file.
        path: PathBuf,
        /// Why.
        msg: String,
    },
    /// The TOML does not parse into a scenario (syntax, unknown key, wrong type or name).
    #[error("{}:{line}: {msg}", path.display())]
    Syntax {
        /// The scenario file.
        path: PathBuf,
        /// Line of the problem (1-based).
        line: usize,
        /// The parser's message.
        msg: String,
    },
    /// A value outside what it may be, or a missing or contradictory setting.
    #[error("{}: {key} = {value}: {why}", path.display())]
    Value {
        /// The scenario file.
        path: PathBuf,
        /// The key (`pbm.dt_s`, `feed.fraction`, ...).
        key: String,
        /// The value as written (or `(missing)`).
        value: String,
        /// Why it was refused.
        why: String,
    },
}

fn default_dt() -> f64 {
    0.1
}

/// Default step budget of one run: 2,000,000 steps (about 14 min at the 0.42 ms a step of
/// the stored full-blender ROM on one core; `max_steps` raises it).
pub const DEFAULT_MAX_STEPS: u64 = 2_000_000;

fn default_true() -> bool {
    true
}

/// The scenario file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Name (default: the file stem).
    pub name: Option<String>,
    /// Free text shown in the report.
    pub description: Option<String>,
    /// End time (s); with `dem_schedule` the campaign's end by default.
    pub t_end_s: Option<f64>,
    /// Coupling step (s).
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    /// Most PBM steps one run may take (default [`DEFAULT_MAX_STEPS`]); a scenario needing
    /// more is refused with the estimate before anything is fitted or written.
    pub max_steps: Option<u64>,
    /// ROM source.
    pub rom: RomSpec,
    /// PBM settings.
    #[serde(default)]
    pub pbm: PbmSpec,
    /// Feed (default: the dataset's campaign feed).
    pub feed: Option<FeedSpec>,
    /// rpm schedule: steps and ramps.
    #[serde(default)]
    pub schedule: Vec<StepSpec>,
    /// Use a stored campaign's own schedule (its name in the dataset).
    pub dem_schedule: Option<String>,
    /// One constant-rpm run per value instead of a schedule.
    pub sweep_rpm: Option<Vec<f64>>,
    /// Reports.
    #[serde(default)]
    pub reports: ReportsSpec,
    /// A validation scenario: cross-validation tables instead of a PBM run.
    pub validation: Option<ValidationSpec>,
}

/// Where the ROM comes from.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RomSpec {
    /// A stored dataset (`.drds`): the ROM is fitted and cached.
    pub dataset: Option<PathBuf>,
    /// A fitted model (`.drom`).
    pub model: Option<PathBuf>,
    /// Kriging inputs: `paper` or `history` (default `history`).
    pub inputs: Option<rom::model::InputSet>,
    /// Filling of masked velocity entries: `cell_mean` (default) or `low_rank`.
    #[serde(default)]
    pub imputation: rom::model::Imputation,
    /// Retained variance per velocity component (default 0.95).
    pub variance: Option<f64>,
    /// How the transport fields are scaled: `holdup` (default) or `absolute`
    /// (`rom::transport::TransportScale`).
    pub transport_scale: Option<rom::transport::TransportScale>,
    /// Largest dense factor of the transport fields solved exactly (default 10,000, as
    /// `derom fit --transport-max-exact`).
    pub transport_max_exact: Option<usize>,
    /// Step of the relaxation weight on which the transport fields' training inputs are
    /// binned (default 0.01, `rom::transport::W_STEP`; 0: none).
    pub transport_w_step: Option<f64>,
    /// The transport settling time as a fraction of the residence time (default 1,
    /// `rom::transport::TransportParams::residence_fraction`).
    pub transport_residence_fraction: Option<f64>,
    /// Savitzky–Golay `[window, order]`; `[]` turns smoothing off (default `[7, 2]`).
    pub savgol: Option<Vec<usize>>,
    /// Fraction of training samples in which a cell must hold ≥ 10 particles to be active
    /// (default 0.5).
    pub active_fraction: Option<f64>,
    /// Campaigns of the dataset left out of the fit (by name): the PBM can then be compared
    /// on a campaign the ROM has not seen (leave-one-campaign-out).
    #[serde(default)]
    pub exclude_campaigns: Vec<String>,
    /// Run rpm outside the fitted range instead of refusing.
    #[serde(default)]
    pub allow_extrapolation: bool,
}

/// Integrator as written: a name, or a table with `kind` and its settings.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum IntegratorSpec {
    /// `"uniformization"`, `"backward_euler"`, `"dopri5"`, `"explicit_euler"`.
    Name(String),
    /// `{ kind = "...", max_step_s = ..., rtol = ..., atol = ... }`.
    Table {
        /// Integrator name.
        kind: String,
        /// Largest sub-step (s): backward and explicit Euler.
        max_step_s: Option<f64>,
        /// Relative tolerance (Dopri5).
        rtol: Option<f64>,
        /// Absolute tolerance, particles (Dopri5).
        atol: Option<f64>,
    },
}

impl Default for IntegratorSpec {
    fn default() -> Self {
        Self::Name("uniformization".into())
    }
}

/// PBM settings.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PbmSpec {
    /// Time integrator.
    #[serde(default)]
    pub integrator: IntegratorSpec,
    /// `upwind` (default) or `average`.
    #[serde(default)]
    pub face_velocity: pbm::flux::FaceVelocity,
    /// `flux` (default where the ROM carries transport fields and the dataset a feed: net
    /// fluxes from the predicted counts and flux densities projected onto continuity) or
    /// `velocity` (`k = max(v, 0)/Δx` from the cell-mean velocities, for comparison).
    pub closure: Option<pbm::Closure>,
    /// Flux closure: symmetric axial exchange coefficient (m²/s, default 0).
    pub exchange_m2_s: Option<f64>,
    /// Flux closure: bound on a rate coefficient (1/s, default
    /// `pbm::flux_closure::MAX_RATE_PER_S`, 100 /s). The uniformization step's work grows
    /// with the largest exit rate; see `pbm::flux_closure::FluxClosureParams`.
    pub max_rate_per_s: Option<f64>,
    /// Flux closure: outlet saturation `β` (`pbm::flux_closure::FluxClosureParams::
    /// outlet_saturation`; default 2, `inf` for none).
    pub outlet_saturation: Option<f64>,
    /// Flux closure: interval (s) between transport evaluations while the fields change,
    /// the rates interpolated in between (`pbm::flux_closure::FluxClosureParams::
    /// transport_every_s`; default every step).
    pub transport_every_s: Option<f64>,
    /// Flux closure: hold each transport evaluation over its `transport_every_s` interval
    /// and take the interval's steps from one uniformization series
    /// (`pbm::flux_closure::FluxClosureParams::transport_hold`; default false).
    pub transport_hold: Option<bool>,
    /// Slow-stay reservoirs: a table written by `derom dem phases` (TOML, path relative to
    /// the scenario; default none; see `pbm::phases`).
    pub stay_phases: Option<PathBuf>,
    /// PBM mesh `[nx, ny, nz]` over the field's box (default: the field's own mesh); a
    /// finer mesh reads the field trilinearly interpolated.
    pub mesh: Option<[usize; 3]>,
    /// Housing radius (m); default 0.05 m for the full blender, none otherwise.
    pub housing_radius_m: Option<f64>,
    /// Initial particles of material 1 and 2 per compartment (default empty).
    #[serde(default)]
    pub initial_per_compartment: [f64; 2],
    /// Where the feed enters: `side_by_side` (material 1 at y < `y_split_m`, material 2
    /// above, as the DEM deck's two feeders; the default with the dataset's own feed) or
    /// `mixed` (both over the whole inlet slice; the default with a `[feed]` table).
    pub inlets: Option<String>,
    /// The plane between the two feeders (m, default 0).
    pub y_split_m: Option<f64>,
    /// Compartment-capacity closure (default off; `true`: the dataset's particle size and
    /// φ = 0.6).
    pub capacity: Option<CapacitySpec>,
}

/// Compartment capacity `N_max = φ V / v_p` (see `pbm::capacity`).
#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum CapacitySpec {
    /// `false`: no closure (`true`: the defaults).
    Switch(bool),
    /// `{ particle_diameter_m, packing_fraction }`.
    Table {
        /// Particle diameter (m); default: the dataset's DEM particles.
        particle_diameter_m: Option<f64>,
        /// Packing fraction of a full compartment (default 0.6).
        packing_fraction: Option<f64>,
    },
}

impl Default for PbmSpec {
    fn default() -> Self {
        Self {
            integrator: IntegratorSpec::default(),
            face_velocity: pbm::flux::FaceVelocity::Upwind,
            closure: None,
            exchange_m2_s: None,
            max_rate_per_s: None,
            outlet_saturation: None,
            transport_every_s: None,
            transport_hold: None,
            stay_phases: None,
            mesh: None,
            housing_radius_m: None,
            initial_per_compartment: [0.0; 2],
            inlets: None,
            y_split_m: None,
            capacity: None,
        }
    }
}

/// Material-1 fraction as written: a number, or a table with `kind`.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum FractionSpec {
    /// Constant.
    Constant(f64),
    /// `{ kind = "step" | "sinusoid" | "white_noise", ... }`.
    Table(FractionTable),
}

/// The table form of [`FractionSpec`].
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FractionTable {
    /// `step`, `sinusoid` or `white_noise`.
    pub kind: String,
    /// Step time (s).
    pub t_s: Option<f64>,
    /// Fraction before the step.
    pub before: Option<f64>,
    /// Fraction after the step.
    pub after: Option<f64>,
    /// Mean fraction (sinusoid, white noise).
    pub mean: Option<f64>,
    /// Sinusoid amplitude.
    pub amplitude: Option<f64>,
    /// Sinusoid period (s).
    pub period_s: Option<f64>,
    /// White-noise standard deviation.
    pub std_dev: Option<f64>,
    /// White-noise interval (s).
    pub interval_s: Option<f64>,
    /// White-noise seed.
    pub seed: Option<u64>,
}

/// The feed.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeedSpec {
    /// Particles per second.
    pub rate_per_s: f64,
    /// Material-1 fraction.
    pub fraction: FractionSpec,
}

/// One schedule point.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepSpec {
    /// Start time (s).
    pub t_s: f64,
    /// Blade speed (rpm).
    pub rpm: f64,
    /// Ramp linearly to the next point.
    #[serde(default)]
    pub ramp: bool,
}

/// The tracer pulse of the RTD report.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtdSpec {
    /// Pulse time (s).
    pub pulse_t_s: f64,
    /// Tracer amount (particles; the RTD is normalised by it).
    #[serde(default = "default_tracer")]
    pub particles: f64,
}

fn default_tracer() -> f64 {
    1000.0
}

/// VTK field snapshots.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldsSpec {
    /// Interval between snapshots (s).
    pub every_s: f64,
}

/// The Kriging uncertainty report.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UncertaintySpec {
    /// Ensemble members (PBM runs on score fields drawn from the Kriging predictive
    /// distribution).
    #[serde(default = "default_members")]
    pub members: usize,
    /// Seed of the draws.
    #[serde(default = "default_seed")]
    pub seed: u64,
}

fn default_members() -> usize {
    16
}

fn default_seed() -> u64 {
    1
}

/// What a run reports besides hold-up, outlet flow and composition.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReportsSpec {
    /// Eq. 8 RSD over the outlet compartments.
    #[serde(default)]
    pub outlet_rsd: bool,
    /// Eq. 8 threshold (particles per compartment, default 30).
    pub rsd_min_particles: Option<f64>,
    /// Moving-window RSD of the outlet stream (s).
    pub rsd_window_s: Option<f64>,
    /// RTD from a tracer pulse.
    pub rtd: Option<RtdSpec>,
    /// Variance reduction ratio of a white-noise feed (needs `rtd`).
    #[serde(default)]
    pub vrr: bool,
    /// VTK snapshots of the velocity and composition fields.
    pub fields: Option<FieldsSpec>,
    /// Compare with the stored DEM campaign of `dem_schedule`.
    #[serde(default)]
    pub compare_dem: bool,
    /// Kriging uncertainty carried through the PBM.
    pub uncertainty: Option<UncertaintySpec>,
    /// PNG plots.
    #[serde(default = "default_true")]
    pub plots: bool,
}

impl Default for ReportsSpec {
    fn default() -> Self {
        Self {
            outlet_rsd: false,
            rsd_min_particles: None,
            rsd_window_s: None,
            rtd: None,
            vrr: false,
            fields: None,
            compare_dem: false,
            uncertainty: None,
            plots: true,
        }
    }
}

/// A validation scenario.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationSpec {
    /// k of k-fold.
    #[serde(default = "default_folds")]
    pub folds: usize,
    /// Shuffle seed.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Also leave one segment out.
    #[serde(default = "default_true")]
    pub by_segment: bool,
}

fn default_folds() -> usize {
    10
}

/// A parsed scenario with its file.
pub struct Loaded {
    /// The file.
    pub path: PathBuf,
    /// Its folder (relative paths are relative to it).
    pub dir: PathBuf,
    /// Name.
    pub name: String,
    /// Contents.
    pub file: ScenarioFile,
}

/// 1-based line of byte `offset` (clamped to the text).
fn line_of(text: &str, offset: usize) -> usize {
    let head = text.as_bytes().get(..offset).unwrap_or(text.as_bytes());
    head.iter().filter(|&&b| b == b'\n').count() + 1
}

/// Largest scenario file read (bytes). A scenario is written by hand: a few kB.
pub const MAX_SCENARIO_BYTES: u64 = 1 << 20;

/// Read and parse a scenario file (at most [`MAX_SCENARIO_BYTES`]).
pub fn load(path: &Path) -> Result<Loaded, ScenarioError> {
    use std::io::Read;
    let cannot = |e: &dyn std::fmt::Display| ScenarioError::Read {
        path: path.to_path_buf(),
        msg: e.to_string(),
    };
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_SCENARIO_BYTES + 1).read_to_end(&mut bytes))
        .map_err(|e| cannot(&e))?;
    if bytes.len() as u64 > MAX_SCENARIO_BYTES {
        return Err(cannot(&format!(
            "larger than {MAX_SCENARIO_BYTES} bytes: not a scenario file"
        )));
    }
    let text = String::from_utf8(bytes).map_err(|_| cannot(&"not UTF-8 text"))?;
    parse(&text, path)
}

/// Parse scenario text; `path` names it in errors and anchors its relative paths.
pub fn parse(text: &str, path: &Path) -> Result<Loaded, ScenarioError> {
    let file: ScenarioFile = toml::from_str(text).map_err(|e| {
        let line = e.span().map_or(1, |s| line_of(text, s.start));
        let msg = e.message().replace('\n', " ");
        ScenarioError::Syntax {
            path: path.to_path_buf(),
            line,
            msg: msg.trim().to_string(),
        }
    })?;
    let dir = path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let name = file.name.clone().unwrap_or_else(|| {
        path.file_stem()
            .map_or_else(|| "scenario".into(), |s| s.to_string_lossy().into_owned())
    });
    Ok(Loaded {
        path: path.to_path_buf(),
        dir,
        name,
        file,
    })
}
