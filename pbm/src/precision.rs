//! Work-precision tables of the integrators: each against the exact uniformization run of
//! the same coupling (same steps, same field samples).

use std::time::Instant;

use field::VelocityField;
use serde::Serialize;

use crate::error::{PbmError, Result};
use crate::integrate::Integrator;
use crate::sim::{PbmParams, Scenario};
use crate::simulation::simulate;

/// One row of a work-precision table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorkPrecisionRow {
    /// Integrator name.
    pub integrator: String,
    /// Step bound or tolerances.
    pub setting: String,
    /// `max_t |H(t) − H_ref(t)| / max_t H_ref(t)`, total hold-up.
    pub holdup_rel_error: f64,
    /// `max_t |c(t) − c_ref(t)|`, outlet material-1 fraction.
    pub outlet_fraction_error: f64,
    /// Smallest compartment count seen (negative: the integrator lost positivity).
    pub min_count: f64,
    /// Internal steps taken (accepted).
    pub substeps: u64,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// Why the run stopped, if it did.
    pub failed: Option<String>,
}

/// Work-precision table: run `scenario` with each of `cases` and compare with the exact
/// uniformization run of the same coupling (same `dt_s`, same field samples), the reference.
/// A case that fails (Dopri5 stiffness, step limit) gives a row with `failed` set and NaN
/// errors instead of an error; invalid input is still an error.
pub fn work_precision(
    field: &mut dyn VelocityField,
    params: &PbmParams,
    scenario: &Scenario,
    cases: &[Integrator],
) -> Result<Vec<WorkPrecisionRow>> {
    let mut p = params.clone();
    p.integrator = Integrator::Uniformization;
    let reference = simulate(field, &p, scenario)?;
    let href = reference
        .records
        .iter()
        .map(|r| r.holdup[0] + r.holdup[1])
        .fold(0.0f64, f64::max)
        .max(f64::MIN_POSITIVE);
    let mut rows = Vec::with_capacity(cases.len() + 1);
    let (name, setting) = Integrator::Uniformization.label();
    rows.push(WorkPrecisionRow {
        integrator: name,
        setting: format!("{setting} (reference)"),
        holdup_rel_error: 0.0,
        outlet_fraction_error: 0.0,
        min_count: reference.health.min_count,
        substeps: reference.health.substeps,
        wall_s: reference.health.wall_s,
        failed: None,
    });
    for &case in cases {
        case.validate()?;
        p.integrator = case;
        let (integrator, setting) = case.label();
        let t = Instant::now();
        match simulate(field, &p, scenario) {
            Ok(run) => {
                let mut eh = 0.0f64;
                let mut ec = 0.0f64;
                for (r, q) in run.records.iter().zip(&reference.records) {
                    let d = (r.holdup[0] + r.holdup[1] - q.holdup[0] - q.holdup[1]).abs();
                    eh = eh.max(if d.is_finite() { d } else { f64::INFINITY });
                    if let (Some(a), Some(b)) = (r.outlet_fraction, q.outlet_fraction) {
                        let d = (a - b).abs();
                        ec = ec.max(if d.is_finite() { d } else { f64::INFINITY });
                    }
                }
                rows.push(WorkPrecisionRow {
                    integrator,
                    setting,
                    holdup_rel_error: eh / href,
                    outlet_fraction_error: ec,
                    min_count: run.health.min_count,
                    substeps: run.health.substeps,
                    wall_s: run.health.wall_s,
                    failed: None,
                });
            }
            Err(e @ (PbmError::ExplicitFailed { .. } | PbmError::Singular { .. })) => {
                rows.push(WorkPrecisionRow {
                    integrator,
                    setting,
                    holdup_rel_error: f64::NAN,
                    outlet_fraction_error: f64::NAN,
                    min_count: f64::NAN,
                    substeps: 0,
                    wall_s: t.elapsed().as_secs_f64(),
                    failed: Some(e.to_string()),
                });
            }
            Err(e) => return Err(e),
        }
    }
    Ok(rows)
}

/// The cases of the default table for coupling step `dt_s`: backward Euler at `dt`, `dt/4`,
/// `dt/16`; Dopri5 at rtol 10⁻³, 10⁻⁶, 10⁻⁹; explicit Euler at `dt/10`, `dt/100`.
pub fn default_cases(dt_s: f64) -> Vec<Integrator> {
    vec![
        Integrator::BackwardEuler { max_step_s: None },
        Integrator::BackwardEuler {
            max_step_s: Some(dt_s / 4.0),
        },
        Integrator::BackwardEuler {
            max_step_s: Some(dt_s / 16.0),
        },
        Integrator::Dopri5 {
            rtol: 1e-3,
            atol: 1e-3,
        },
        Integrator::Dopri5 {
            rtol: 1e-6,
            atol: 1e-6,
        },
        Integrator::Dopri5 {
            rtol: 1e-9,
            atol: 1e-9,
        },
        Integrator::ExplicitEuler {
            max_step_s: dt_s / 10.0,
        },
        Integrator::ExplicitEuler {
            max_step_s: dt_s / 100.0,
        },
    ]
}
/// The work-precision table as text, one row per case (wall times in ms).
pub fn format_work_precision(rows: &[WorkPrecisionRow]) -> String {
    use std::fmt::Write as _;
    let mut s = format!(
        "{:<16} {:<28} {:>12} {:>12} {:>12} {:>9} {:>11}\n",
        "integrator",
        "step / tolerance",
        "holdup err",
        "outlet err",
        "min count",
        "steps",
        "wall (ms)"
    );
    for r in rows {
        let _ = match &r.failed {
            None => writeln!(
                s,
                "{:<16} {:<28} {:>12.2e} {:>12.2e} {:>12.2e} {:>9} {:>11.1}",
                r.integrator,
                r.setting,
                r.holdup_rel_error,
                r.outlet_fraction_error,
                r.min_count,
                r.substeps,
                r.wall_s * 1e3
            ),
            Some(e) => writeln!(
                s,
                "{:<16} {:<28} failed after {:.1} ms: {e}",
                r.integrator,
                r.setting,
                r.wall_s * 1e3
            ),
        };
    }
    s
}
