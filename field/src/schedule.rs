//! The blade-speed schedule and the one history rule that turns it into field inputs.
//!
//! The same rule derives the inputs of the DEM samples at ingest (`dem`) and of every query
//! the PBM makes, so the ROM is asked what it was trained on.
//!
//! # Schedule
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
//! * in the first hold, `prev_rpm = rpm` and the time counts from the first point (a DEM
//!   campaign starts its blades there); before the first point the first rpm holds and the
//!   time counts from `min(t_0, 0)`.

use serde::{Deserialize, Serialize};

use crate::error::{FieldError, Result};
use crate::source::Query;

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
            return Err(FieldError::InvalidParameter {
                name: "rpm schedule",
                msg: "needs at least one point".into(),
            });
        }
        for (i, p) in points.iter().enumerate() {
            if !p.t_s.is_finite() {
                return Err(FieldError::InvalidValue {
                    what: "rpm schedule time (s)",
                    value: p.t_s,
                    msg: "must be finite",
                });
            }
            if !(p.rpm.is_finite() && p.rpm >= 0.0) {
                return Err(FieldError::InvalidValue {
                    what: "rpm",
                    value: p.rpm,
                    msg: "must be finite and >= 0",
                });
            }
            if i > 0 && p.t_s <= points[i - 1].t_s {
                return Err(FieldError::ScheduleOrder {
                    what: "rpm schedule",
                    index: i,
                    t_s: p.t_s,
                    prev_t_s: points[i - 1].t_s,
                });
            }
        }
        if points.last().is_some_and(|p| p.ramp) {
            return Err(FieldError::InvalidParameter {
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
            (rpm, self.points[0].t_s)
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
                Err(FieldError::RpmOutOfRange { t_s, rpm, min, max })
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
    type Error = FieldError;
    fn try_from(points: Vec<RpmPoint>) -> Result<Self> {
        Self::new(points)
    }
}

impl From<RpmSchedule> for Vec<RpmPoint> {
    fn from(s: RpmSchedule) -> Self {
        s.points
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
}
