//! Blade-speed schedules: steps and linear ramps, read from TOML.
//!
//! ```toml
//! t_end_s = 76.0
//! [[step]]
//! t_s = 0.0
//! rpm = 120.0
//! [[step]]
//! t_s = 4.0
//! rpm = 44.0
//! ramp = false   # true: ramp linearly from this step's rpm to the next step's
//! ```
//! Step `k` holds from `t_s[k]` to `t_s[k+1]` (the last to `t_end_s`). Times must be
//! strictly increasing and rpm finite and non-negative.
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

use std::path::Path;

use serde::{Deserialize, Serialize};

use field::{RpmPoint, RpmSchedule};

use crate::error::{DemError, Result};

/// A validated rpm schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    /// End of the schedule (s).
    pub t_end_s: f64,
    /// Steps in time order.
    #[serde(rename = "step")]
    pub steps: Vec<RpmPoint>,
}

impl Schedule {
    /// Parse and validate TOML text; `path` names the source in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Schedule> {
        let s: Schedule = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|r| 1 + text.bytes().take(r.start).filter(|&b| b == b'\n').count());
            let field = line.map_or_else(|| "schedule".to_string(), |l| format!("line {l}"));
            DemError::format(path, field, e.message().replace('\n', " "))
        })?;
        s.validate(path)?;
        Ok(s)
    }

    /// Read and validate a schedule file.
    pub fn read(path: &Path) -> Result<Schedule> {
        let text = std::fs::read_to_string(path).map_err(|e| DemError::io(path, e))?;
        Self::from_toml(&text, path)
    }

    /// Check ordering and values.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let Some(last) = self.steps.last() else {
            return Err(DemError::format(
                path,
                "step",
                "a schedule needs at least one step",
            ));
        };
        let mut prev: Option<&RpmPoint> = None;
        for (k, s) in self.steps.iter().enumerate() {
            if !(s.t_s.is_finite() && s.rpm.is_finite() && s.rpm >= 0.0) {
                return Err(DemError::format(
                    path,
                    format!("step[{k}]"),
                    "t_s and rpm must be finite, rpm >= 0",
                ));
            }
            if let Some(p) = prev.filter(|p| s.t_s <= p.t_s) {
                return Err(DemError::format(
                    path,
                    format!("step[{k}].t_s"),
                    format!("{} is not after {}", s.t_s, p.t_s),
                ));
            }
            prev = Some(s);
        }
        if last.ramp {
            return Err(DemError::format(
                path,
                format!("step[{}].ramp", self.steps.len() - 1),
                "the last step cannot ramp: there is no next step",
            ));
        }
        if !(self.t_end_s.is_finite() && self.t_end_s > last.t_s) {
            return Err(DemError::format(
                path,
                "t_end_s",
                "must be after the last step",
            ));
        }
        Ok(())
    }

    /// Index of the step in force at `t` (the last with `t_s <= t`; 0 before the first).
    pub fn step_index(&self, t: f64) -> usize {
        self.steps.iter().rposition(|s| s.t_s <= t).unwrap_or(0)
    }

    /// Blade speed at time `t` (rpm), ramps interpolated; 0 for a schedule without steps
    /// (which [`Schedule::validate`] refuses).
    pub fn rpm_at(&self, t: f64) -> f64 {
        let k = self.step_index(t);
        let Some(s) = self.steps.get(k) else {
            return 0.0;
        };
        match self.steps.get(k + 1) {
            Some(n) if s.ramp => {
                s.rpm + (n.rpm - s.rpm) * ((t - s.t_s) / (n.t_s - s.t_s)).clamp(0.0, 1.0)
            }
            _ => s.rpm,
        }
    }

    /// The schedule as the [`RpmSchedule`] whose history rule ([`RpmSchedule::query_at`]:
    /// a ramp is one change, counted from its start; a hold after a ramp counts from the
    /// ramp's end with the rpm before the ramp as the previous rpm; consecutive steps at the
    /// same rpm are one hold) gives every sample's inputs.
    pub fn rpm_schedule(&self) -> Result<RpmSchedule> {
        Ok(RpmSchedule::new(self.steps.clone())?)
    }
}

/// Settings of a random step schedule: `levels` holds of `hold_s` each, rpm drawn uniformly
/// from `[min_rpm, max_rpm]` by a ChaCha8 generator seeded with `seed`, starting at
/// `start_s`, optionally after a fill step of `fill_s` at `fill_rpm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomScheduleParams {
    /// Seed of the generator.
    pub seed: u64,
    /// Number of random levels.
    pub levels: usize,
    /// Duration of each level (s).
    pub hold_s: f64,
    /// Lowest rpm.
    pub min_rpm: f64,
    /// Highest rpm.
    pub max_rpm: f64,
    /// Time of the first step (s).
    pub start_s: f64,
    /// Optional fill step before the levels: `(rpm, duration in s)`.
    pub fill: Option<(f64, f64)>,
}

impl RandomScheduleParams {
    /// Draw the schedule. Levels are rounded to 0.01 rpm.
    pub fn generate(&self) -> Result<Schedule> {
        use rand::{Rng, SeedableRng};
        let bad = |name: &'static str, msg: String| DemError::InvalidParameter { name, msg };
        if self.levels == 0 {
            return Err(bad("levels", "need at least one level".into()));
        }
        if !(self.hold_s.is_finite() && self.hold_s > 0.0) {
            return Err(bad("hold_s", format!("must be > 0, got {}", self.hold_s)));
        }
        if !(self.min_rpm.is_finite()
            && self.max_rpm.is_finite()
            && self.min_rpm >= 0.0
            && self.max_rpm >= self.min_rpm)
        {
            return Err(bad(
                "min_rpm/max_rpm",
                format!(
                    "need 0 <= min <= max, got [{}, {}]",
                    self.min_rpm, self.max_rpm
                ),
            ));
        }
        if !(self.start_s.is_finite() && self.start_s >= 0.0) {
            return Err(bad(
                "start_s",
                format!("must be >= 0, got {}", self.start_s),
            ));
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        let mut t = self.start_s;
        let mut steps = Vec::new();
        if let Some((rpm, dur)) = self.fill {
            if !(rpm.is_finite() && rpm >= 0.0 && dur.is_finite() && dur > 0.0) {
                return Err(bad(
                    "fill",
                    format!("need rpm >= 0 and duration > 0, got ({rpm}, {dur})"),
                ));
            }
            steps.push(RpmPoint {
                t_s: t,
                rpm,
                ramp: false,
            });
            t += dur;
        }
        for _ in 0..self.levels {
            let u: f64 = rng.gen();
            let rpm = ((self.min_rpm + u * (self.max_rpm - self.min_rpm)) * 100.0).round() / 100.0;
            steps.push(RpmPoint {
                t_s: t,
                rpm,
                ramp: false,
            });
            t += self.hold_s;
        }
        let s = Schedule { t_end_s: t, steps };
        s.validate(Path::new("<generated>"))?;
        Ok(s)
    }
}

impl Schedule {
    /// The schedule as TOML text (the format [`Schedule::from_toml`] reads).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| DemError::InvalidParameter {
            name: "schedule",
            msg: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_are_one_line_and_name_the_place() {
        let p = Path::new("s.toml");
        let e = Schedule::from_toml("t_end_s = 10.0\n[[step]]\nt_s = 0.0\nrpm = \"fast\"\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("s.toml: line 4") && !e.contains('\n'), "{e}");
        let e = Schedule::from_toml(
            "t_end_s = 10.0\n[[step]]\nt_s = 1.0\nrpm = 50.0\n[[step]]\nt_s = 0.5\nrpm = 60.0\n",
            p,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("step[1].t_s"), "{e}");
    }

    #[test]
    fn ramps_interpolate_and_history_follows_the_one_rule() {
        let s = Schedule {
            t_end_s: 10.0,
            steps: vec![
                RpmPoint {
                    t_s: 0.0,
                    rpm: 40.0,
                    ramp: true,
                },
                RpmPoint {
                    t_s: 4.0,
                    rpm: 240.0,
                    ramp: false,
                },
            ],
        };
        assert!((s.rpm_at(1.0) - 90.0).abs() < 1e-12);
        assert!((s.rpm_at(5.0) - 240.0).abs() < 1e-12);
        // A hold after a ramp: the rpm before the ramp is the previous rpm, the time counts
        // from the ramp's end.
        let q = s.rpm_schedule().unwrap().query_at(6.5).0;
        assert!((q.prev_rpm - 40.0).abs() < 1e-12 && (q.t_since_change_s - 2.5).abs() < 1e-12);
        // Inside the ramp: one change, counted from its start.
        let q = s.rpm_schedule().unwrap().query_at(3.0).0;
        assert!((q.prev_rpm - 40.0).abs() < 1e-12 && (q.t_since_change_s - 3.0).abs() < 1e-12);
        assert!((q.rpm - 190.0).abs() < 1e-12);
    }

    #[test]
    fn schedule_without_steps_is_refused_and_reads_as_rest() {
        let s = Schedule {
            t_end_s: 1.0,
            steps: Vec::new(),
        };
        assert!(s.validate(Path::new("s")).is_err());
        assert!(s.rpm_at(0.5).abs() < 1e-12);
        assert!(s.rpm_schedule().is_err());
    }
}
