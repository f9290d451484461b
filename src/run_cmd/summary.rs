//! The CSV time series, the per-run summaries of `report.json`, the uncertainty ensemble
//! and the summary printed by `derom run`.

use std::fmt::Write as _;
use std::time::Instant;

use anyhow::Context;
use derom::report::{Outcome, Percentiles, RtdReport, RunReport, TailMeans, Uncertainty, Vrr};
use pbm::schedule::FeedFraction;
use pbm::{PbmParams, Run};
use rom::uncertainty;
use serde_json::Value;

use super::RunSpec;
use crate::rom_source::RomSource;
use crate::scenario::Loaded;

fn opt(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| format!("{x}"))
}

pub(super) fn append_csv(csv: &mut String, label: &str, run: &Run) {
    for r in &run.records {
        let _ = writeln!(
            csv,
            "{label},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.t_s,
            r.rpm,
            r.feed_fraction,
            r.holdup[0],
            r.holdup[1],
            r.holdup[0] + r.holdup[1],
            r.outlet_flow_per_s[0],
            r.outlet_flow_per_s[1],
            opt(r.outlet_fraction),
            opt(r.outlet_rsd),
            opt(r.outlet_window_rsd),
            opt(r.tracer.map(|t| t[0])),
            opt(r.tracer.map(|t| t[1])),
            opt(r.outlet_rsd_sampled),
        );
    }
}

pub(super) fn append_rtd_csv(csv: &mut String, label: &str, rtd: &pbm::Rtd) {
    for j in 0..rtd.age_s.len() {
        let model = rtd
            .peclet
            .map(|pe| pbm::rtd::dispersion_e(rtd.age_s[j], rtd.mean_s, pe));
        let _ = writeln!(
            csv,
            "{label},{},{},{},{}",
            rtd.age_s[j],
            rtd.e_per_s[j],
            rtd.cumulative[j],
            opt(model)
        );
    }
}

/// Mean over the records with `t > t_end − window`.
fn tail_mean(run: &Run, window_s: f64, f: impl Fn(&pbm::Record) -> Option<f64>) -> Option<f64> {
    let t_end = run.records.last()?.t_s;
    let v: Vec<f64> = run
        .records
        .iter()
        .filter(|r| r.t_s > t_end - window_s)
        .filter_map(f)
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

pub(super) fn run_summary(
    label: &str,
    spec: &RunSpec,
    run: &Run,
    feed: &pbm::schedule::Feed,
) -> RunReport {
    let last = run.records.last().cloned().unwrap_or_default();
    let h_tail = tail_mean(run, 10.0, |r| Some(r.holdup[0] + r.holdup[1]));
    let q_tail = tail_mean(run, 10.0, |r| {
        Some(r.outlet_flow_per_s[0] + r.outlet_flow_per_s[1])
    });
    let rtd = run.rtd.as_ref().map(|rtd| RtdReport {
        pulse_t_s: rtd.t_pulse_s,
        injected_particles: rtd.injected,
        recovered_fraction: rtd.recovered,
        mean_residence_time_s: rtd.mean_s,
        variance_s2: rtd.variance_s2,
        sigma2_over_tau2: rtd.sigma2_theta,
        peclet_open_open: rtd.peclet,
        blade_passes: rtd.blade_passes,
        p50_s: rtd.quantile_s(0.5),
        p95_s: rtd.quantile_s(0.95),
        p99_s: rtd.quantile_s(0.99),
        e_integral: derom::compare::trapezoid(&rtd.age_s, &rtd.e_per_s),
    });
    let vrr = match (&run.rtd, &feed.fraction) {
        (Some(rtd), FeedFraction::WhiteNoise { interval_s, .. }) => Some(Vrr {
            interval_s: *interval_s,
            from_rtd: rtd.variance_reduction(*interval_s),
            direct: pbm::report::variance_reduction_direct(&run.records, rtd.t_pulse_s),
            burn_in_s: rtd.t_pulse_s,
        }),
        _ => None,
    };
    RunReport {
        label: label.to_string(),
        t_end_s: spec.t_end_s,
        schedule: spec.schedule.points().to_vec(),
        health: run.health.clone(),
        compartments: run.n_compartments,
        final_: Outcome {
            holdup_particles: last.holdup[0] + last.holdup[1],
            holdup_material1_particles: last.holdup[0],
            outlet_flow_per_s: last.outlet_flow_per_s[0] + last.outlet_flow_per_s[1],
            outlet_fraction: last.outlet_fraction,
            outlet_rsd: last.outlet_rsd,
            outlet_rsd_sampled: last.outlet_rsd_sampled,
            outlet_window_rsd: last.outlet_window_rsd,
        },
        last_10s_mean: TailMeans {
            holdup_particles: h_tail,
            outlet_flow_per_s: q_tail,
            outlet_fraction: tail_mean(run, 10.0, |r| r.outlet_fraction),
            outlet_rsd: tail_mean(run, 10.0, |r| r.outlet_rsd),
            outlet_rsd_sampled: tail_mean(run, 10.0, |r| r.outlet_rsd_sampled),
            outlet_window_rsd: tail_mean(run, 10.0, |r| r.outlet_window_rsd),
            holdup_over_outflow_s: h_tail
                .zip(q_tail)
                .and_then(|(h, q)| (q > 0.0).then(|| h / q)),
        },
        rtd,
        vrr,
        compare_dem: None,
        uncertainty: None,
    }
}

pub(super) type Bands = Vec<(&'static str, &'static str, [Vec<f64>; 3])>;

/// Run the ensemble and summarise its bands.
pub(super) fn ensemble(
    src: &RomSource,
    params: &PbmParams,
    scen: &pbm::Scenario,
    members: usize,
    seed: u64,
) -> anyhow::Result<(Uncertainty, Bands)> {
    let t = Instant::now();
    let cache = uncertainty::SigmaCache::default();
    // The members draw the velocity scores only, so they run the velocity closure (the
    // report says so); draws of the transport scores are not implemented.
    let params = &PbmParams {
        closure: pbm::Closure::Velocity,
        ..params.clone()
    };
    // Members in parallel: each draw is a pure function of (seed, member, segment, score),
    // so the bands do not depend on the threads.
    use rayon::prelude::*;
    let runs: Vec<Run> = (0..members)
        .into_par_iter()
        .map(|m| {
            let mut f = uncertainty::Member::new(&src.rom, &cache, seed, m as u64);
            pbm::simulate(&mut f, params, scen).with_context(|| format!("uncertainty member {m}"))
        })
        .collect::<anyhow::Result<_>>()?;
    let times: Vec<f64> = runs
        .first()
        .map(|r| r.records.iter().map(|r| r.t_s).collect())
        .unwrap_or_default();
    let hold: Vec<Vec<Option<f64>>> = runs
        .iter()
        .map(|run| {
            run.records
                .iter()
                .map(|r| Some(r.holdup[0] + r.holdup[1]))
                .collect()
        })
        .collect();
    let frac: Vec<Vec<Option<f64>>> = runs
        .iter()
        .map(|run| run.records.iter().map(|r| r.outlet_fraction).collect())
        .collect();
    let rsd: Vec<Vec<Option<f64>>> = runs
        .iter()
        .map(|run| run.records.iter().map(|r| r.outlet_rsd).collect())
        .collect();
    let bands: Bands = vec![
        ("holdup", "hold-up (particles)", uncertainty::bands(&hold)),
        (
            "outlet_fraction",
            "outlet material-1 fraction (-)",
            uncertainty::bands(&frac),
        ),
        (
            "outlet_rsd",
            "outlet RSD, Eq. 8 (-)",
            uncertainty::bands(&rsd),
        ),
    ];
    let last = times.len().saturating_sub(1);
    let final_ = bands
        .iter()
        .map(|(k, _, b)| {
            (
                *k,
                Percentiles {
                    final_p05: b[0].get(last).copied(),
                    final_p50: b[1].get(last).copied(),
                    final_p95: b[2].get(last).copied(),
                },
            )
        })
        .collect();
    let v = Uncertainty {
        members,
        closure: "velocity",
        seed,
        method: "score draws from the Kriging predictive distribution, one per member, score \
                 and schedule segment",
        sigma_evaluations: cache.evaluations(),
        wall_s: t.elapsed().as_secs_f64(),
        final_,
    };
    let mut out = bands;
    out.push(("t", "", [times.clone(), times.clone(), times]));
    Ok((v, out))
}

pub(super) fn print_summary(sc: &Loaded, src: &RomSource, report: &Value, dir: &std::path::Path) {
    use std::io::Write as _;
    // A closed stdout (e.g. `| head`) is not an error of the run: the result is written.
    let mut o = std::io::stdout().lock();
    macro_rules! out {
        ($o:expr, $($t:tt)*) => { let _ = writeln!($o, $($t)*); };
    }
    out!(
        o,
        "scenario {}: ROM {} ({}; {}), {} run(s), {:.2} s in all",
        sc.name,
        src.path.display(),
        if src.cached {
            "cached".to_string()
        } else {
            format!("fitted in {:.1} s", src.fit_s)
        },
        src.rom.params.inputs.name(),
        report["runs"].as_array().map_or(0, Vec::len),
        report["timing_s"]["total"].as_f64().unwrap_or(f64::NAN)
    );
    let f = |v: &Value| v.as_f64().map_or("-".to_string(), |x| format!("{x:.4}"));
    // Times to the microsecond: a campaign's end is a sum of sample intervals.
    let t = |v: &Value| {
        v.as_f64()
            .map_or("?".to_string(), |x| format!("{}", (x * 1e6).round() / 1e6))
    };
    for r in report["runs"].as_array().into_iter().flatten() {
        out!(o,
            "  {}: hold-up {:.0} particles at {} s (mean of the last 10 s {:.0}); outlet fraction {}; outlet RSD {}; mass balance {:.1e}; min count {:.2e}",
            r["label"].as_str().unwrap_or("?"),
            r["final"]["holdup_particles"].as_f64().unwrap_or(f64::NAN),
            t(&r["t_end_s"]),
            r["last_10s_mean"]["holdup_particles"].as_f64().unwrap_or(f64::NAN),
            f(&r["last_10s_mean"]["outlet_fraction"]),
            f(&r["last_10s_mean"]["outlet_rsd"]),
            r["health"]["mass_balance_rel_error"].as_f64().unwrap_or(f64::NAN),
            r["health"]["min_count"].as_f64().unwrap_or(f64::NAN),
        );
        if r.get("rtd").is_some() {
            out!(
                o,
                "    RTD: τ = {} s, σ²/τ² = {}, p95 = {} s, Pe = {}, {} blade passes, recovered {}",
                f(&r["rtd"]["mean_residence_time_s"]),
                f(&r["rtd"]["sigma2_over_tau2"]),
                f(&r["rtd"]["p95_s"]),
                f(&r["rtd"]["peclet_open_open"]),
                f(&r["rtd"]["blade_passes"]),
                f(&r["rtd"]["recovered_fraction"]),
            );
        }
        if r.get("vrr").is_some() {
            out!(
                o,
                "    VRR: {} from the RTD, {} direct",
                f(&r["vrr"]["from_rtd"]),
                f(&r["vrr"]["direct"])
            );
        }
        if r.get("compare_dem").is_some() {
            let c = &r["compare_dem"];
            out!(o,
                "    against the DEM: hold-up RMSE {} (DEM mean {}), outlet-fraction RMSE {}, outlet-slice RSD RMSE {}",
                f(&c["holdup_particles"]["rmse"]),
                f(&c["holdup_particles"]["dem_mean"]),
                f(&c["outlet_fraction"]["rmse"]),
                f(&c["outlet_slice_rsd"]["rmse"]),
            );
            for w in c["windows"].as_array().into_iter().flatten() {
                out!(o,
                    "      {} rpm, {}–{} s{}: hold-up DEM {} PBM {}; exit age τ DEM {} PBM {} s, σ²/τ² DEM {} (± {}) PBM {}; outlet fraction DEM {} PBM {}; sampled outlet RSD DEM {} PBM {}; stream RSD DEM {} PBM {}",
                    f(&w["rpm"]),
                    f(&w["t_start_s"]),
                    f(&w["t_end_s"]),
                    if w["dem_settled"].as_bool() == Some(true) { " (DEM settled)" } else { "" },
                    f(&w["dem_holdup"]),
                    f(&w["pbm_holdup"]),
                    f(&w["dem_exit_tau_s"]),
                    f(&w["pbm_exit_tau_s"]),
                    f(&w["dem_exit_sigma2_theta"]),
                    f(&w["dem_exit_sigma2_theta_se"]),
                    f(&w["pbm_exit_sigma2_theta"]),
                    f(&w["dem_outlet_fraction"]),
                    f(&w["pbm_outlet_fraction"]),
                    f(&w["dem_outlet_slice_rsd"]),
                    f(&w["pbm_outlet_rsd_sampled"]),
                    f(&w["dem_stream_rsd"]),
                    f(&w["pbm_stream_rsd_sampled"]),
                );
            }
        }
    }
    out!(o, "wrote {}", dir.display());
}
