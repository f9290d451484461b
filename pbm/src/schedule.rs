//! Operating inputs over time: the blade-speed schedule and the feed.
//!
//! # rpm schedule
//! Points `(t_k, rpm_k, ramp_k)` with strictly increasing `t_k`: from `t_k` the blades hold
//! `rpm_k`, or, when `ramp_k` is set, ramp linearly to `rpm_{k+1}` at `t_{k+1}`. Before the
//! first point the first rpm holds; after the last point its rpm holds. Every `t_k` is a
//! breakpoint of the time stepping: no step crosses one. A ramp is sampled at step
//! midpoints, so a step of a ramp runs at the rpm of its midpoint.
//!
//! The field is queried with `(prev_rpm, rpm, t_since_change)` ([`RpmSchedule::query_at`]):
//! * during a hold after a jump, `prev_rpm` is the rpm held before the jump and the time
//!   counts from the jump (consecutive points at the same rpm are one hold);
//! * during a ramp (a run of consecutive ramp points), `prev_rpm` is the rpm just before the
//!   ramp began and the time counts from its start;
//! * during a hold after a ramp, `prev_rpm` is the rpm just before the ramp began and the
//!   time counts from the ramp's end;
//! * before any change, `prev_rpm = rpm` and the time counts from `t = 0`.
//!
//! # Feed
//! A rate (particles/s, constant or piecewise constant) and a material-1 fraction that is
//! constant, a step, a sinusoid or seeded white noise (piecewise constant on intervals).
//! The feed is held constant over a step at its value at the step midpoint; its own
//! discontinuities (rate steps, the fraction step, noise interval boundaries) are
//! breakpoints, so a step never straddles one.

use rom::field::Query;
use serde::{Deserialize, Serialize};

use crate::error::{PbmError, Result};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

/// One point of an rpm schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RpmPoint {
    /// Start time (s).
    pub t_s: f64,
    /// Blade speed from `t_s` (rpm).
    pub rpm: f64,
    /// Ramp linearly to the next point's rpm instead of holding (default false).
    #[serde(default)]
    pub ramp: bool,
}

/// A validated blade-speed schedule (deserialises from a list of points, validated).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<RpmPoint>", into = "Vec<RpmPoint>")]
pub struct RpmSchedule {
    points: Vec<RpmPoint>,
}

impl RpmSchedule {
    /// Validate `points`: at least one, finite, strictly increasing times, finite rpm `≥ 0`.
    /// A ramp flag on the last point is an error (nothing to ramp to).
    pub fn new(points: Vec<RpmPoint>) -> Result<Self> {
        if points.is_empty() {
            return Err(PbmError::InvalidParameter {
                name: "rpm schedule",
                msg: "needs at least one point".into(),
            });
        }
        for (i, p) in points.iter().enumerate() {
            if !p.t_s.is_finite() {
                return Err(PbmError::InvalidRate {
                    what: "rpm schedule time (s)",
                    value: p.t_s,
                    msg: "must be finite",
                });
            }
            if !(p.rpm.is_finite() && p.rpm >= 0.0) {
                return Err(PbmError::InvalidRate {
                    what: "rpm",
                    value: p.rpm,
                    msg: "must be finite and >= 0",
                });
            }
            if i > 0 && p.t_s <= points[i - 1].t_s {
                return Err(PbmError::ScheduleOrder {
                    what: "rpm schedule",
                    index: i,
                    t_s: p.t_s,
                    prev_t_s: points[i - 1].t_s,
                });
            }
        }
        if points.last().is_some_and(|p| p.ramp) {
            return Err(PbmError::InvalidParameter {
                name: "rpm schedule",
                msg: "the last point cannot ramp: there is no next point".into(),
            });
        }
        Ok(Self { points })
    }

    /// A constant speed.
    pub fn constant(rpm: f64) -> Result<Self> {
        Self::new(vec![RpmPoint {
            t_s: 0.0,
            rpm,
            ramp: false,
        }])
    }

    /// Steps: hold `rpm[k]` from `t_s[k]`.
    pub fn steps(points: &[(f64, f64)]) -> Result<Self> {
        Self::new(
            points
                .iter()
                .map(|&(t_s, rpm)| RpmPoint {
                    t_s,
                    rpm,
                    ramp: false,
                })
                .collect(),
        )
    }

    /// The points.
    pub fn points(&self) -> &[RpmPoint] {
        &self.points
    }

    /// Index of the piece holding `t` (the last point with `t_k ≤ t`), `None` before the first.
    fn piece(&self, t: f64) -> Option<usize> {
        let k = self.points.partition_point(|p| p.t_s <= t);
        k.checked_sub(1)
    }

    /// Blade speed at `t` (rpm).
    pub fn rpm_at(&self, t: f64) -> f64 {
        match self.piece(t) {
            None => self.points[0].rpm,
            Some(i) => {
                let p = self.points[i];
                if p.ramp {
                    let q = self.points[i + 1];
                    p.rpm + (q.rpm - p.rpm) * (t - p.t_s) / (q.t_s - p.t_s)
                } else {
                    p.rpm
                }
            }
        }
    }

    /// The rpm just before point `k` (its left limit).
    fn left_limit(&self, k: usize) -> f64 {
        if k == 0 {
            self.points[0].rpm
        } else if self.points[k - 1].ramp {
            self.points[k].rpm
        } else {
            self.points[k - 1].rpm
        }
    }

    /// First point of the run of ramp points that ends with piece `i` (a ramp piece).
    fn ramp_start(&self, mut i: usize) -> usize {
        while i > 0 && self.points[i - 1].ramp {
            i -= 1;
        }
        i
    }

    /// The field query at `t` (see the module docs) and whether `t` lies in a ramp.
    pub fn query_at(&self, t: f64) -> (Query, bool) {
        let rpm = self.rpm_at(t);
        let Some(i) = self.piece(t) else {
            let t0 = self.points[0].t_s.min(0.0);
            return (
                Query {
                    prev_rpm: rpm,
                    rpm,
                    t_since_change_s: t - t0,
                },
                false,
            );
        };
        if self.points[i].ramp {
            let r = self.ramp_start(i);
            return (
                Query {
                    prev_rpm: self.left_limit(r),
                    rpm,
                    t_since_change_s: t - self.points[r].t_s,
                },
                true,
            );
        }
        // A hold: walk back over holds at the same rpm.
        let mut k = i;
        while k > 0 && !self.points[k - 1].ramp && close(self.points[k - 1].rpm, rpm) {
            k -= 1;
        }
        let (prev_rpm, t_change) = if k == 0 {
            (rpm, self.points[0].t_s.min(0.0))
        } else if self.points[k - 1].ramp {
            let r = self.ramp_start(k - 1);
            (self.left_limit(r), self.points[k].t_s)
        } else {
            (self.points[k - 1].rpm, self.points[k].t_s)
        };
        (
            Query {
                prev_rpm,
                rpm,
                t_since_change_s: t - t_change,
            },
            false,
        )
    }

    /// Breakpoints strictly inside `(t0, t1)`.
    pub fn breakpoints(&self, t0: f64, t1: f64) -> Vec<f64> {
        self.points
            .iter()
            .map(|p| p.t_s)
            .filter(|&t| t > t0 && t < t1)
            .collect()
    }

    /// Check every rpm reached in `[0, t_end_s]` against `range`; the first offender is
    /// reported with its time.
    pub fn check_range(&self, range: (f64, f64), t_end_s: f64) -> Result<()> {
        let (min, max) = range;
        let tol = 1e-9 * max.abs().max(1.0);
        let check = |t_s: f64, rpm: f64| {
            if rpm < min - tol || rpm > max + tol {
                Err(PbmError::RpmOutOfRange { t_s, rpm, min, max })
            } else {
                Ok(())
            }
        };
        check(0.0, self.rpm_at(0.0))?;
        for (k, p) in self.points.iter().enumerate() {
            if p.t_s > t_end_s {
                break;
            }
            // A piece that ends before t = 0 is never run.
            if self.points.get(k + 1).is_some_and(|next| next.t_s <= 0.0) {
                continue;
            }
            check(p.t_s.max(0.0), p.rpm)?;
            // A ramp crossing t_end reaches only its value there.
            if p.ramp && self.points[k + 1].t_s > t_end_s {
                check(t_end_s, self.rpm_at(t_end_s))?;
            }
        }
        Ok(())
    }
}

impl TryFrom<Vec<RpmPoint>> for RpmSchedule {
    type Error = PbmError;
    fn try_from(points: Vec<RpmPoint>) -> Result<Self> {
        Self::new(points)
    }
}

impl From<RpmSchedule> for Vec<RpmPoint> {
    fn from(s: RpmSchedule) -> Self {
        s.points
    }
}

/// Feed rate over time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedRate {
    /// A constant rate (particles/s).
    Constant(f64),
    /// Piecewise constant: `(t_s, rate)` pairs, each rate holding from its time; zero before
    /// the first.
    Steps(Vec<(f64, f64)>),
}

/// Material-1 fraction of the feed over time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedFraction {
    /// A constant fraction.
    Constant(f64),
    /// `before` until `t_s`, `after` from then on.
    Step {
        /// Switch time (s).
        t_s: f64,
        /// Fraction before.
        before: f64,
        /// Fraction after.
        after: f64,
    },
    /// `mean + amplitude · sin(2π t / period_s)`.
    Sinusoid {
        /// Mean fraction.
        mean: f64,
        /// Amplitude (mean ± amplitude must stay in [0, 1]).
        amplitude: f64,
        /// Period (s).
        period_s: f64,
    },
    /// `mean + std_dev · z_k` on `[k·interval_s, (k+1)·interval_s)`, `z_k` standard normal
    /// from a counter-based generator (SplitMix64 + Box–Muller) seeded with `seed`;
    /// clamped to `[0, 1]`.
    WhiteNoise {
        /// Mean fraction.
        mean: f64,
        /// Standard deviation of the fraction.
        std_dev: f64,
        /// Length of one constant interval (s).
        interval_s: f64,
        /// Seed.
        seed: u64,
    },
}

/// The continuous feed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Feed {
    /// Particles per second entering the inlet compartments.
    pub rate: FeedRate,
    /// Material-1 fraction.
    pub fraction: FeedFraction,
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Standard normal number `k` of stream `seed` (SplitMix64 + Box–Muller).
pub fn normal(seed: u64, k: u64) -> f64 {
    let a = splitmix(seed ^ splitmix(2 * k));
    let b = splitmix(seed ^ splitmix(2 * k + 1));
    let u1 = ((a >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (b >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn check_fraction(what: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(PbmError::InvalidRate {
            what,
            value: v,
            msg: "a fraction must lie in [0, 1]",
        })
    }
}

fn check_rate(what: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(PbmError::InvalidRate {
            what,
            value: v,
            msg: "must be finite and >= 0",
        })
    }
}

impl Feed {
    /// A constant feed.
    pub fn constant(rate_per_s: f64, material1_fraction: f64) -> Self {
        Self {
            rate: FeedRate::Constant(rate_per_s),
            fraction: FeedFraction::Constant(material1_fraction),
        }
    }

    /// Refuse negative or non-finite rates, fractions outside `[0, 1]`, unordered steps.
    pub fn validate(&self) -> Result<()> {
        match &self.rate {
            FeedRate::Constant(r) => check_rate("feed rate (particles/s)", *r)?,
            FeedRate::Steps(s) => {
                for (i, &(t, r)) in s.iter().enumerate() {
                    if !t.is_finite() {
                        return Err(PbmError::InvalidRate {
                            what: "feed step time (s)",
                            value: t,
                            msg: "must be finite",
                        });
                    }
                    check_rate("feed rate (particles/s)", r)?;
                    if i > 0 && t <= s[i - 1].0 {
                        return Err(PbmError::ScheduleOrder {
                            what: "feed rate steps",
                            index: i,
                            t_s: t,
                            prev_t_s: s[i - 1].0,
                        });
                    }
                }
            }
        }
        match self.fraction {
            FeedFraction::Constant(f) => check_fraction("feed material-1 fraction", f)?,
            FeedFraction::Step { t_s, before, after } => {
                if !t_s.is_finite() {
                    return Err(PbmError::InvalidRate {
                        what: "feed fraction step time (s)",
                        value: t_s,
                        msg: "must be finite",
                    });
                }
                check_fraction("feed material-1 fraction before the step", before)?;
                check_fraction("feed material-1 fraction after the step", after)?;
            }
            FeedFraction::Sinusoid {
                mean,
                amplitude,
                period_s,
            } => {
                check_fraction("feed material-1 fraction mean", mean)?;
                check_rate("feed fraction amplitude", amplitude)?;
                check_fraction("feed fraction mean - amplitude", mean - amplitude)?;
                check_fraction("feed fraction mean + amplitude", mean + amplitude)?;
                if !(period_s.is_finite() && period_s > 0.0) {
                    return Err(PbmError::InvalidRate {
                        what: "feed fraction period (s)",
                        value: period_s,
                        msg: "must be finite and > 0",
                    });
                }
            }
            FeedFraction::WhiteNoise {
                mean,
                std_dev,
                interval_s,
                ..
            } => {
                check_fraction("feed material-1 fraction mean", mean)?;
                check_rate("feed fraction standard deviation", std_dev)?;
                if !(interval_s.is_finite() && interval_s > 0.0) {
                    return Err(PbmError::InvalidRate {
                        what: "feed noise interval (s)",
                        value: interval_s,
                        msg: "must be finite and > 0",
                    });
                }
            }
        }
        Ok(())
    }

    /// Feed rate at `t` (particles/s).
    pub fn rate_at(&self, t: f64) -> f64 {
        match &self.rate {
            FeedRate::Constant(r) => *r,
            FeedRate::Steps(s) => {
                let k = s.partition_point(|&(ts, _)| ts <= t);
                k.checked_sub(1).map_or(0.0, |k| s[k].1)
            }
        }
    }

    /// Material-1 fraction at `t`.
    pub fn fraction_at(&self, t: f64) -> f64 {
        match self.fraction {
            FeedFraction::Constant(f) => f,
            FeedFraction::Step { t_s, before, after } => {
                if t < t_s {
                    before
                } else {
                    after
                }
            }
            FeedFraction::Sinusoid {
                mean,
                amplitude,
                period_s,
            } => mean + amplitude * (std::f64::consts::TAU * t / period_s).sin(),
            FeedFraction::WhiteNoise {
                mean,
                std_dev,
                interval_s,
                seed,
            } => {
                let k = (t / interval_s).floor().max(0.0) as u64;
                (mean + std_dev * normal(seed, k)).clamp(0.0, 1.0)
            }
        }
    }

    /// Feed discontinuities strictly inside `(t0, t1)`.
    pub fn breakpoints(&self, t0: f64, t1: f64) -> Vec<f64> {
        let mut out = Vec::new();
        if let FeedRate::Steps(s) = &self.rate {
            out.extend(s.iter().map(|&(t, _)| t));
        }
        match self.fraction {
            FeedFraction::Step { t_s, .. } => out.push(t_s),
            FeedFraction::WhiteNoise { interval_s, .. } => {
                let mut k = (t0 / interval_s).floor().max(0.0) + 1.0;
                while k * interval_s < t1 {
                    out.push(k * interval_s);
                    k += 1.0;
                }
            }
            _ => {}
        }
        out.retain(|&t| t > t0 && t < t1);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_follows_jumps_and_ramps() {
        let s = RpmSchedule::new(vec![
            RpmPoint {
                t_s: 0.0,
                rpm: 100.0,
                ramp: false,
            },
            RpmPoint {
                t_s: 10.0,
                rpm: 100.0,
                ramp: false,
            },
            RpmPoint {
                t_s: 20.0,
                rpm: 200.0,
                ramp: false,
            },
            RpmPoint {
                t_s: 30.0,
                rpm: 200.0,
                ramp: true,
            },
            RpmPoint {
                t_s: 40.0,
                rpm: 100.0,
                ramp: false,
            },
        ])
        .unwrap();
        let (q, r) = s.query_at(15.0);
        assert!(!r && close(q.prev_rpm, 100.0) && close(q.t_since_change_s, 15.0));
        let (q, _) = s.query_at(25.0);
        assert!(close(q.prev_rpm, 100.0) && close(q.rpm, 200.0) && close(q.t_since_change_s, 5.0));
        let (q, r) = s.query_at(35.0);
        assert!(r && close(q.rpm, 150.0) && close(q.prev_rpm, 200.0));
        assert!(close(q.t_since_change_s, 5.0));
        let (q, r) = s.query_at(42.0);
        assert!(!r && close(q.rpm, 100.0) && close(q.prev_rpm, 200.0));
        assert!(close(q.t_since_change_s, 2.0));
    }

    #[test]
    fn white_noise_has_its_moments() {
        let n = 20000;
        let (mut s, mut s2) = (0.0, 0.0);
        for k in 0..n {
            let z = normal(7, k);
            s += z;
            s2 += z * z;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        // Standard errors: 1/sqrt(n) = 0.007 for the mean, sqrt(2/n) = 0.01 for the variance.
        assert!(mean.abs() < 0.03, "{mean}");
        assert!((var - 1.0).abs() < 0.05, "{var}");
    }

    #[test]
    fn schedules_and_feeds_deserialise_validated() {
        let s: RpmSchedule =
            serde_json::from_str(r#"[{"t_s": 0, "rpm": 100}, {"t_s": 5, "rpm": 200, "ramp": true}, {"t_s": 9, "rpm": 50}]"#)
                .unwrap();
        assert_eq!(s.points().len(), 3);
        let bad = serde_json::from_str::<RpmSchedule>(
            r#"[{"t_s": 5, "rpm": 100}, {"t_s": 1, "rpm": 200}]"#,
        );
        assert!(bad.unwrap_err().to_string().contains("does not come after"));
        let f: Feed = serde_json::from_str(
            r#"{"rate": {"constant": 1990}, "fraction": {"white_noise": {"mean": 0.5, "std_dev": 0.05, "interval_s": 0.1, "seed": 3}}}"#,
        )
        .unwrap();
        assert!(f.validate().is_ok());
    }
}
