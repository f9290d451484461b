//! LIGGGHTS include files that run an rpm [`Schedule`] without editing the deck.
//!
//! The deck defines the blade motion once,
//!
//! ```text
//! variable rpm   equal 0
//! variable omega equal 2*PI*v_rpm/60
//! fix rot all move/mesh mesh blades rotate/variable origin 0 0 0 axis 1 0 0 omega v_omega
//! ```
//!
//! and then `include`s the file written here, which redefines `rpm` for every step and runs up
//! to the step's end with `run N upto post no`. Step boundaries are absolute time steps
//! `S_k = t_k / dt` counted from the deck's step 0, so simulated time is `step · dt` and a
//! deck that is already past a boundary stops with an error rather than shifting the
//! schedule. A ramp from `r_k` to `r_{k+1}` is the formula
//! `r_k + (r_{k+1} − r_k) (step − S_k) / (S_{k+1} − S_k)`. Before the first step the blades
//! rest (`rpm = 0`).
//!
//! ```
//! use dem::{liggghts::schedule_include, schedule::Schedule};
//! let s = Schedule::from_toml("t_end_s = 2.0\n[[step]]\nt_s = 0.0\nrpm = 60.0\n",
//!                             std::path::Path::new("s.toml")).unwrap();
//! let inc = schedule_include(&s, 1e-4).unwrap();
//! assert!(inc.contains("variable rpm equal 60"));
//! assert!(inc.contains("run 20000 upto post no"));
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

use std::fmt::Write as _;

use crate::error::{DemError, Result};
use crate::schedule::Schedule;

/// Time steps in `t` seconds at step `dt`; `t` must be a whole number of steps (to 1e-6).
pub fn steps_of(t: f64, dt: f64) -> Result<u64> {
    let n = t / dt;
    let r = n.round();
    if !(n.is_finite() && r >= 0.0 && (n - r).abs() <= 1e-6 * r.max(1.0)) {
        return Err(DemError::InvalidParameter {
            name: "schedule time",
            msg: format!("{t} s is not a whole number of {dt} s steps"),
        });
    }
    Ok(r as u64)
}

fn num(x: f64) -> String {
    // Shortest text that reads back exactly; integers without a decimal point.
    format!("{x}")
}

/// The include text for `schedule` at time step `dt` (s).
pub fn schedule_include(schedule: &Schedule, dt: f64) -> Result<String> {
    schedule_include_from(schedule, dt, 0)
}

/// The include text for the part of `schedule` after time step `from_step`, for a deck that
/// starts from a restart written at that step: steps that end at or before `from_step` are
/// left out, the step running at `from_step` is kept whole (its `run S upto` and ramp
/// formula are absolute in steps, so they go on where the restart stopped).
pub fn schedule_include_from(schedule: &Schedule, dt: f64, from_step: u64) -> Result<String> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(DemError::InvalidParameter {
            name: "dt",
            msg: format!("must be finite and > 0, got {dt}"),
        });
    }
    let Some(first) = schedule.steps.first() else {
        return Err(DemError::InvalidParameter {
            name: "schedule",
            msg: "a schedule needs at least one step".into(),
        });
    };
    let n = schedule.steps.len();
    let mut bounds = Vec::with_capacity(n + 1);
    for s in &schedule.steps {
        bounds.push(steps_of(s.t_s, dt)?);
    }
    let end_step = steps_of(schedule.t_end_s, dt)?;
    bounds.push(end_step);
    // `(start, end)` time step of each schedule step.
    let spans: Vec<(u64, u64)> = bounds
        .iter()
        .copied()
        .zip(bounds.iter().copied().skip(1))
        .collect();
    for (k, &(s0, s1)) in spans.iter().enumerate() {
        if s1 <= s0 {
            return Err(DemError::InvalidParameter {
                name: "schedule",
                msg: format!("step {k} is shorter than one time step of {dt} s"),
            });
        }
    }
    let start_step = spans.first().map_or(end_step, |s| s.0);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# rpm schedule: {n} steps, t = {} .. {} s, dt = {} s (steps {start_step} .. {end_step})",
        num(first.t_s),
        num(schedule.t_end_s),
        num(dt),
    );
    if from_step >= end_step {
        return Err(DemError::InvalidParameter {
            name: "from step",
            msg: format!("step {from_step} is at or after the schedule's end (step {end_step})"),
        });
    }
    let _ = writeln!(out, "variable schedule_end_step equal {end_step}");
    if from_step > 0 {
        let _ = writeln!(out, "# continued from a restart at step {from_step}");
    }
    if start_step > from_step {
        let _ = writeln!(out, "# blades at rest until the first step");
        let _ = writeln!(out, "variable rpm equal 0");
        let _ = writeln!(out, "run {start_step} upto post no");
    }
    for (k, (s, &(s0, s1))) in schedule.steps.iter().zip(&spans).enumerate() {
        if s1 <= from_step {
            continue;
        }
        let next = schedule.steps.get(k + 1);
        match next {
            Some(nx) if s.ramp => {
                let _ = writeln!(
                    out,
                    "# step {k}: t = {} s, ramp {} -> {} rpm",
                    num(s.t_s),
                    num(s.rpm),
                    num(nx.rpm)
                );
                let _ = writeln!(
                    out,
                    "variable rpm equal {}+({})*(step-{s0})/{}",
                    num(s.rpm),
                    num(nx.rpm - s.rpm),
                    s1 - s0
                );
            }
            _ => {
                let _ = writeln!(out, "# step {k}: t = {} s, {} rpm", num(s.t_s), num(s.rpm));
                let _ = writeln!(out, "variable rpm equal {}", num(s.rpm));
            }
        }
        let _ = writeln!(out, "run {s1} upto post no");
    }
    Ok(out)
}

#[cfg(test)]
// Parsed values are compared exactly: the text "0.04" must parse to the f64 0.04.
#[allow(clippy::float_cmp)]
mod tests {
    use super::*;
    use crate::schedule::RandomScheduleParams;
    use std::path::Path;

    #[test]
    fn steps_and_ramps() {
        let text = "t_end_s = 3.0\n[[step]]\nt_s = 1.0\nrpm = 40.0\nramp = true\n\
                    [[step]]\nt_s = 2.0\nrpm = 100.5\n";
        let s = Schedule::from_toml(text, Path::new("s")).unwrap();
        let inc = schedule_include(&s, 5e-5).unwrap();
        let lines: Vec<&str> = inc.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(
            lines,
            [
                "variable schedule_end_step equal 60000",
                "variable rpm equal 0",
                "run 20000 upto post no",
                "variable rpm equal 40+(60.5)*(step-20000)/20000",
                "run 40000 upto post no",
                "variable rpm equal 100.5",
                "run 60000 upto post no",
            ]
        );
    }

    #[test]
    fn continuation_keeps_the_running_step_and_drops_finished_ones() {
        let text = "t_end_s = 3.0\n[[step]]\nt_s = 1.0\nrpm = 40.0\nramp = true\n\
                    [[step]]\nt_s = 2.0\nrpm = 100.5\n";
        let s = Schedule::from_toml(text, Path::new("s")).unwrap();
        let inc = schedule_include_from(&s, 5e-5, 30000).unwrap();
        let lines: Vec<&str> = inc.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(
            lines,
            [
                "variable schedule_end_step equal 60000",
                "variable rpm equal 40+(60.5)*(step-20000)/20000",
                "run 40000 upto post no",
                "variable rpm equal 100.5",
                "run 60000 upto post no",
            ]
        );
        // A restart at a step boundary starts with the next step.
        let inc = schedule_include_from(&s, 5e-5, 40000).unwrap();
        assert!(!inc.contains("run 40000"));
        assert!(inc.contains("variable rpm equal 100.5"));
        assert!(schedule_include_from(&s, 5e-5, 60000).is_err());
    }

    #[test]
    fn off_grid_times_are_refused() {
        let s = Schedule::from_toml(
            "t_end_s = 1.00003\n[[step]]\nt_s = 0.0\nrpm = 40.0\n",
            Path::new("s"),
        )
        .unwrap();
        assert!(schedule_include(&s, 1e-4).is_err());
        assert!(schedule_include(&s, 0.0).is_err());
    }

    #[test]
    fn random_schedule_is_seeded_in_range_and_round_trips() {
        let p = RandomScheduleParams {
            seed: 7,
            levels: 19,
            hold_s: 4.0,
            min_rpm: 40.0,
            max_rpm: 250.0,
            start_s: 1.0,
            fill: None,
        };
        let a = p.generate().unwrap();
        assert_eq!(a, p.generate().unwrap());
        assert_eq!(a.steps.len(), 19);
        assert!((a.t_end_s - 77.0).abs() < 1e-12);
        assert!(a.steps.iter().all(|s| (40.0..=250.0).contains(&s.rpm)));
        let b = RandomScheduleParams {
            seed: 8,
            ..p.clone()
        }
        .generate()
        .unwrap();
        assert_ne!(a, b);
        let back = Schedule::from_toml(&a.to_toml().unwrap(), Path::new("s")).unwrap();
        assert_eq!(a, back);
        let f = RandomScheduleParams {
            fill: Some((250.0, 20.0)),
            ..p
        }
        .generate()
        .unwrap();
        assert_eq!(f.steps.len(), 20);
        assert!((f.steps[1].t_s - 21.0).abs() < 1e-12);
        assert!(schedule_include(&f, 8e-5).is_ok());
    }

    #[test]
    fn schedule_without_steps_is_an_error() {
        // `Schedule::validate` refuses it, but the fields are public.
        let s = Schedule {
            t_end_s: 1.0,
            steps: Vec::new(),
        };
        let e = schedule_include(&s, 1e-4).unwrap_err().to_string();
        assert!(e.contains("at least one step"), "{e}");
    }
}
