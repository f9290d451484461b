//! The checks and conversions of a parsed scenario ([`Loaded`]): each setting is checked
//! and turned into what the PBM reads, or reported as `FILE: key = value: why`.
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

use super::{
    CapacitySpec, FractionSpec, IntegratorSpec, Loaded, ScenarioError, StepSpec, DEFAULT_MAX_STEPS,
};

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
        if let Some(k) = self.file.pbm.max_rate_per_s {
            if !(k.is_finite() && k > 0.0) {
                return Err(self.err("pbm.max_rate_per_s", k, "must be finite and > 0 (1/s)"));
            }
        }
        let saturation = self
            .file
            .pbm
            .outlet_saturation
            .unwrap_or(pbm::flux_closure::OUTLET_SATURATION);
        // Infinity (TOML `inf`) turns the bound off.
        if saturation.is_nan() || saturation < 1.0 {
            return Err(self.err(
                "pbm.outlet_saturation",
                saturation,
                "must be >= 1 (inf: no bound)",
            ));
        }
        if let Some(e) = self.file.pbm.transport_every_s {
            if !(e.is_finite() && e > 0.0) {
                return Err(self.err("pbm.transport_every_s", e, "must be finite and > 0 (s)"));
            }
        }
        if self.file.pbm.transport_hold == Some(true) && self.file.pbm.transport_every_s.is_none() {
            return Err(self.err(
                "pbm.transport_hold",
                true,
                "needs pbm.transport_every_s, the interval each evaluation is held over",
            ));
        }
        Ok(pbm::flux_closure::FluxClosureParams {
            exchange_m2_s: d,
            max_rate_per_s: self.file.pbm.max_rate_per_s,
            outlet_saturation: saturation,
            transport_every_s: self.file.pbm.transport_every_s,
            transport_hold: self.file.pbm.transport_hold.unwrap_or(false),
        })
    }

    /// The slow-stay table of `[pbm] stay_phases`, read and checked against `dims`, the
    /// field's mesh: its cells are that mesh's, so a PBM on another mesh (`pbm.mesh`) is
    /// refused.
    pub fn stay_phases(
        &self,
        dims: [usize; 3],
    ) -> Result<Option<pbm::phases::StayPhases>, ScenarioError> {
        let Some(p) = &self.file.pbm.stay_phases else {
            return Ok(None);
        };
        let key = "pbm.stay_phases";
        let shown = format!("{:?}", p.display().to_string());
        if self.file.pbm.mesh.is_some() {
            return Err(self.err(
                key,
                &shown,
                "its cells are the field mesh's: it needs the PBM on that mesh (no pbm.mesh)",
            ));
        }
        let full = self.existing(key, p)?;
        let text = std::fs::read_to_string(&full)
            .map_err(|e| self.err(key, &shown, &format!("cannot read: {e}")))?;
        let t: pbm::phases::StayPhases = toml::from_str(&text).map_err(|e| {
            self.err(
                key,
                &shown,
                &format!("not a stay-phase table: {}", e.message()),
            )
        })?;
        t.validate(dims)
            .map_err(|e| self.err(key, &shown, &e.to_string()))?;
        Ok(Some(t))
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
