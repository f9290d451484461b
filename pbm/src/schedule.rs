//! Operating inputs over time: the blade-speed schedule and the feed.
//!
//! # rpm schedule
//! [`RpmSchedule`] (from the `field` crate, with its one history rule
//! [`RpmSchedule::query_at`] that ingest uses too). Every point's time is a breakpoint of
//! the time stepping: no step crosses one. A ramp is sampled at step midpoints, so a step
//! of a ramp runs at the rpm of its midpoint.
//!
//! # Feed
//! A rate (particles/s, constant or piecewise constant) and a material-1 fraction that is
//! constant, a step, a sinusoid or seeded white noise (piecewise constant on intervals).
//! The feed is held constant over a step at its value at the step midpoint; its own
//! discontinuities (rate steps, the fraction step, noise interval boundaries) are
//! breakpoints, so a step never straddles one.

pub use field::noise::normal;
pub use field::{RpmPoint, RpmSchedule};
use serde::{Deserialize, Serialize};

use crate::error::{PbmError, Result};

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
