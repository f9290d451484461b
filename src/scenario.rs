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

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use pbm::integrate::Integrator;
use pbm::schedule::{Feed, FeedFraction, FeedRate, RpmPoint, RpmSchedule};
use serde::Deserialize;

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
    /// Retained variance per velocity component (default 0.95).
    pub variance: Option<f64>,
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

impl Loaded {
    /// `FILE: key = value: why`.
    pub fn err(&self, key: &str, value: impl std::fmt::Display, why: &str) -> ScenarioError {
        ScenarioError::Value {
            path: self.path.clone(),
            key: key.to_string(),
            value: value.to_string(),
            why: why.to_string(),
        }
    }

    /// A path from the scenario, resolved against its folder; must exist.
    pub fn existing(&self, key: &str, p: &Path) -> Result<PathBuf, ScenarioError> {
        let full = if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.dir.join(p)
        };
        if full.is_file() {
            Ok(full)
        } else {
            Err(self.err(
                key,
                format!("{:?}", p.display().to_string()),
                &format!("no such file ({})", full.display()),
            ))
        }
    }

    fn positive(&self, key: &str, v: f64) -> Result<f64, ScenarioError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, v, "must be a finite number > 0"))
        }
    }

    fn fraction(&self, key: &str, v: Option<f64>) -> Result<f64, ScenarioError> {
        let v = v.ok_or_else(|| self.err(key, "(missing)", "required"))?;
        if v.is_finite() && (0.0..=1.0).contains(&v) {
            Ok(v)
        } else {
            Err(self.err(key, v, "a fraction must lie in [0, 1]"))
        }
    }

    /// The coupling step, checked.
    pub fn dt_s(&self) -> Result<f64, ScenarioError> {
        self.positive("dt_s", self.file.dt_s)
    }

    /// The integrator, checked.
    pub fn integrator(&self) -> Result<Integrator, ScenarioError> {
        let (kind, h, rtol, atol) = match &self.file.pbm.integrator {
            IntegratorSpec::Name(n) => (n.as_str(), None, None, None),
            IntegratorSpec::Table {
                kind,
                max_step_s,
                rtol,
                atol,
            } => (kind.as_str(), *max_step_s, *rtol, *atol),
        };
        if let Some(h) = h {
            self.positive("pbm.integrator.max_step_s", h)?;
        }
        for (k, v) in [("rtol", rtol), ("atol", atol)] {
            if let Some(v) = v {
                self.positive(&format!("pbm.integrator.{k}"), v)?;
            }
        }
        match kind {
            "uniformization" => Ok(Integrator::Uniformization),
            "backward_euler" => Ok(Integrator::BackwardEuler { max_step_s: h }),
            "dopri5" => Ok(Integrator::Dopri5 {
                rtol: rtol.unwrap_or(1e-6),
                atol: atol.unwrap_or(1e-6),
            }),
            "explicit_euler" => Ok(Integrator::ExplicitEuler {
                max_step_s: h.unwrap_or(1e-3),
            }),
            other => Err(self.err(
                "pbm.integrator",
                format!("{other:?}"),
                "expected uniformization, backward_euler, dopri5 or explicit_euler",
            )),
        }
    }

    /// The rate closure, checked; `flux_available`: the ROM has transport fields measured
    /// under a feed (the default is then `flux`, otherwise `velocity`).
    pub fn closure(&self, flux_available: bool) -> pbm::Closure {
        match self.file.pbm.closure {
            Some(c) => c,
            None if flux_available => pbm::Closure::Flux,
            None => pbm::Closure::Velocity,
        }
    }

    /// The flux closure's settings, checked.
    pub fn flux_params(&self) -> Result<pbm::flux_closure::FluxClosureParams, ScenarioError> {
        let d = self.file.pbm.exchange_m2_s.unwrap_or(0.0);
        if !(d.is_finite() && d >= 0.0) {
            return Err(self.err("pbm.exchange_m2_s", d, "must be finite and >= 0"));
        }
        Ok(pbm::flux_closure::FluxClosureParams {
            exchange_m2_s: d,
            max_rate_per_s: None,
        })
    }

    /// The feed inlets: explicit, or side by side with the dataset's own feed and mixed
    /// with a scenario's `[feed]`.
    pub fn inlets(&self) -> Result<pbm::mesh::FeedInlets, ScenarioError> {
        let y = self.file.pbm.y_split_m.unwrap_or(0.0);
        if !y.is_finite() {
            return Err(self.err("pbm.y_split_m", y, "must be finite (m)"));
        }
        let side = pbm::mesh::FeedInlets::SideBySide { y_split_m: y };
        match self.file.pbm.inlets.as_deref() {
            None if self.file.feed.is_none() => Ok(side),
            None | Some("mixed") => Ok(pbm::mesh::FeedInlets::Mixed),
            Some("side_by_side") => Ok(side),
            Some(o) => Err(self.err(
                "pbm.inlets",
                format!("{o:?}"),
                "expected side_by_side or mixed",
            )),
        }
    }

    /// The capacity closure; `default_diameter_m` is the dataset's particle size.
    pub fn capacity(
        &self,
        default_diameter_m: Option<f64>,
    ) -> Result<Option<pbm::capacity::Capacity>, ScenarioError> {
        let (d, phi) = match &self.file.pbm.capacity {
            None | Some(CapacitySpec::Switch(false)) => return Ok(None),
            Some(CapacitySpec::Switch(true)) => (None, None),
            Some(CapacitySpec::Table {
                particle_diameter_m,
                packing_fraction,
            }) => (*particle_diameter_m, *packing_fraction),
        };
        let Some(d) = d.or(default_diameter_m) else {
            if self.file.pbm.capacity.is_some() {
                return Err(self.err(
                    "pbm.capacity.particle_diameter_m",
                    "(missing)",
                    "the ROM source records no particle size",
                ));
            }
            return Ok(None);
        };
        let d = self.positive("pbm.capacity.particle_diameter_m", d)?;
        let phi = phi.unwrap_or(0.6);
        if !(phi.is_finite() && phi > 0.0 && phi <= 1.0) {
            return Err(self.err("pbm.capacity.packing_fraction", phi, "must lie in (0, 1]"));
        }
        Ok(Some(pbm::capacity::Capacity::sphere(d, phi)))
    }

    /// The feed: the scenario's, or `default` (the dataset's campaign feed).
    pub fn feed(&self, default: Option<(f64, f64)>) -> Result<Feed, ScenarioError> {
        let Some(f) = &self.file.feed else {
            let (rate, frac) = default.ok_or_else(|| {
                self.err(
                    "feed",
                    "(missing)",
                    "the ROM source records no feed: give [feed] rate_per_s and fraction",
                )
            })?;
            return Ok(Feed::constant(rate, frac));
        };
        if !(f.rate_per_s.is_finite() && f.rate_per_s >= 0.0) {
            return Err(self.err(
                "feed.rate_per_s",
                f.rate_per_s,
                "must be finite and >= 0 (particles/s)",
            ));
        }
        let fraction = match &f.fraction {
            FractionSpec::Constant(c) => {
                FeedFraction::Constant(self.fraction("feed.fraction", Some(*c))?)
            }
            FractionSpec::Table(t) => match t.kind.as_str() {
                "step" => FeedFraction::Step {
                    t_s: self.positive("feed.fraction.t_s", t.t_s.unwrap_or(f64::NAN))?,
                    before: self.fraction("feed.fraction.before", t.before)?,
                    after: self.fraction("feed.fraction.after", t.after)?,
                },
                "sinusoid" => {
                    let mean = self.fraction("feed.fraction.mean", t.mean)?;
                    let amplitude = t.amplitude.unwrap_or(f64::NAN);
                    if !(amplitude.is_finite()
                        && amplitude >= 0.0
                        && mean - amplitude >= 0.0
                        && mean + amplitude <= 1.0)
                    {
                        return Err(self.err(
                            "feed.fraction.amplitude",
                            amplitude,
                            "mean ± amplitude must stay in [0, 1]",
                        ));
                    }
                    FeedFraction::Sinusoid {
                        mean,
                        amplitude,
                        period_s: self
                            .positive("feed.fraction.period_s", t.period_s.unwrap_or(f64::NAN))?,
                    }
                }
                "white_noise" => FeedFraction::WhiteNoise {
                    mean: self.fraction("feed.fraction.mean", t.mean)?,
                    std_dev: {
                        let s = t.std_dev.unwrap_or(f64::NAN);
                        if !(s.is_finite() && s >= 0.0) {
                            return Err(self.err("feed.fraction.std_dev", s, "must be >= 0"));
                        }
                        s
                    },
                    interval_s: self
                        .positive("feed.fraction.interval_s", t.interval_s.unwrap_or(f64::NAN))?,
                    seed: t.seed.unwrap_or(1),
                },
                other => {
                    return Err(self.err(
                        "feed.fraction.kind",
                        format!("{other:?}"),
                        "expected step, sinusoid or white_noise",
                    ))
                }
            },
        };
        let feed = Feed {
            rate: FeedRate::Constant(f.rate_per_s),
            fraction,
        };
        feed.validate()
            .map_err(|e| self.err("feed", "(table)", &e.to_string()))?;
        Ok(feed)
    }

    /// The scenario's own `[[schedule]]`, checked: times finite, ≥ 0 and increasing, rpm
    /// finite and ≥ 0, no ramp on the last point, the last point before `t_end_s`.
    pub fn schedule(&self, t_end_s: f64) -> Result<RpmSchedule, ScenarioError> {
        let s = &self.file.schedule;
        let mut prev: Option<&StepSpec> = None;
        for (i, p) in s.iter().enumerate() {
            if !(p.t_s.is_finite() && p.t_s >= 0.0) {
                return Err(self.err(
                    &format!("schedule[{i}].t_s"),
                    p.t_s,
                    "must be finite and >= 0",
                ));
            }
            if let Some(q) = prev.filter(|q| p.t_s <= q.t_s) {
                return Err(self.err(
                    &format!("schedule[{i}].t_s"),
                    p.t_s,
                    &format!("times must increase (schedule[{}].t_s = {})", i - 1, q.t_s),
                ));
            }
            prev = Some(p);
            if !(p.rpm.is_finite() && p.rpm >= 0.0) {
                return Err(self.err(
                    &format!("schedule[{i}].rpm"),
                    p.rpm,
                    "must be finite and >= 0",
                ));
            }
            if p.t_s >= t_end_s {
                return Err(self.err(
                    &format!("schedule[{i}].t_s"),
                    p.t_s,
                    &format!("at or after t_end_s = {t_end_s}"),
                ));
            }
        }
        if let Some(last) = s.last() {
            if last.ramp {
                return Err(self.err(
                    &format!("schedule[{}].ramp", s.len() - 1),
                    true,
                    "the last point has nothing to ramp to",
                ));
            }
        }
        RpmSchedule::new(
            s.iter()
                .map(|p| RpmPoint {
                    t_s: p.t_s,
                    rpm: p.rpm,
                    ramp: p.ramp,
                })
                .collect(),
        )
        .map_err(|e| self.err("schedule", "(list)", &e.to_string()))
    }

    /// Check that the scenario says exactly one of `[[schedule]]`, `dem_schedule`,
    /// `sweep_rpm` (validation scenarios: none).
    pub fn check_schedule_sources(&self) -> Result<(), ScenarioError> {
        let f = &self.file;
        let given: BTreeSet<&str> = [
            (!f.schedule.is_empty()).then_some("schedule"),
            f.dem_schedule.is_some().then_some("dem_schedule"),
            f.sweep_rpm.is_some().then_some("sweep_rpm"),
        ]
        .into_iter()
        .flatten()
        .collect();
        match (f.validation.is_some(), given.len()) {
            (true, 0) | (false, 1) => Ok(()),
            (true, _) => Err(self.err(
                "validation",
                "(table)",
                "a validation scenario runs no PBM: drop the schedule",
            )),
            (false, 0) => Err(self.err(
                "schedule",
                "(missing)",
                "give [[schedule]] points, dem_schedule or sweep_rpm",
            )),
            (false, _) => Err(self.err(
                &given.into_iter().collect::<Vec<_>>().join(" + "),
                "(both)",
                "give only one schedule source",
            )),
        }
    }

    /// Refuse a run of `t_end_s` needing more than the step budget: `steps` is the exact
    /// count when known ([`pbm::planned_steps`]), else the estimate `t_end_s / dt_s` plus
    /// one per schedule point.
    pub fn check_step_budget(&self, t_end_s: f64, steps: Option<u64>) -> Result<(), ScenarioError> {
        let f = &self.file;
        let budget = f.max_steps.unwrap_or(DEFAULT_MAX_STEPS);
        let est = steps.map_or_else(
            || (t_end_s / f.dt_s).ceil() + f.schedule.len() as f64,
            |n| n as f64,
        );
        if est.is_finite() && est <= budget as f64 {
            return Ok(());
        }
        Err(self.err(
            "t_end_s / dt_s",
            format!("{t_end_s} / {}", f.dt_s),
            &format!(
                "needs {est:.3e} PBM steps, more than max_steps = {budget} \
                 (about {:.1e} s at 0.42 ms a step); raise max_steps to run it",
                est * 4.2e-4
            ),
        ))
    }

    /// Reports settings that can be checked without the ROM.
    pub fn check_reports(&self, feed: &Feed) -> Result<(), ScenarioError> {
        let r = &self.file.reports;
        if let Some(v) = r.rsd_min_particles {
            if !(v.is_finite() && v >= 0.0) {
                return Err(self.err("reports.rsd_min_particles", v, "must be >= 0"));
            }
        }
        if let Some(w) = r.rsd_window_s {
            self.positive("reports.rsd_window_s", w)?;
        }
        if let Some(rtd) = &r.rtd {
            if !(rtd.pulse_t_s.is_finite() && rtd.pulse_t_s >= 0.0) {
                return Err(self.err("reports.rtd.pulse_t_s", rtd.pulse_t_s, "must be >= 0"));
            }
            self.positive("reports.rtd.particles", rtd.particles)?;
        }
        if r.vrr {
            if !matches!(feed.fraction, FeedFraction::WhiteNoise { .. }) {
                return Err(self.err(
                    "reports.vrr",
                    true,
                    "needs a white-noise feed fraction (feed.fraction.kind = \"white_noise\")",
                ));
            }
            if r.rtd.is_none() {
                return Err(self.err(
                    "reports.vrr",
                    true,
                    "needs reports.rtd (the VRR from the RTD is set against the direct one)",
                ));
            }
        }
        if let Some(f) = &r.fields {
            self.positive("reports.fields.every_s", f.every_s)?;
        }
        if let Some(u) = &r.uncertainty {
            if !(2..=256).contains(&u.members) {
                return Err(self.err(
                    "reports.uncertainty.members",
                    u.members,
                    "must lie in 2..=256",
                ));
            }
        }
        if r.compare_dem && self.file.dem_schedule.is_none() {
            return Err(self.err(
                "reports.compare_dem",
                true,
                "needs dem_schedule = \"CAMPAIGN\" (the DEM run to compare with)",
            ));
        }
        Ok(())
    }
}
