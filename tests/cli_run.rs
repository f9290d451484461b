//! End-to-end tests of `derom run`: bad scenarios, atomic output, interrupted runs, and a
//! run on the stored full-blender DEM data whose report must satisfy conservation laws and
//! Little's law.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn derom() -> Command {
    Command::new(env!("CARGO_BIN_EXE_derom"))
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn full_blender() -> String {
    repo()
        .join("data/dem/full-blender.drds")
        .display()
        .to_string()
}

/// A scenario on the stored full-blender data with `body` appended.
/// The scenario `body` with a `[rom]` section on the stored dataset; lines of `body` after
/// a line `#rom` go into that section.
fn write_scenario(dir: &Path, name: &str, body: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    let (body, rom) = body.split_once("\n#rom\n").unwrap_or((body, ""));
    std::fs::write(
        &p,
        format!("{body}\n[rom]\ndataset = {:?}\n{rom}", full_blender()),
    )
    .unwrap();
    p
}

fn run_in(dir: &Path, scenario: &Path, out: &Path) -> std::process::Output {
    run_with_cache(dir, scenario, out, &repo().join("target/derom-test-cache"))
}

fn run_with_cache(dir: &Path, scenario: &Path, out: &Path, cache: &Path) -> std::process::Output {
    derom()
        .current_dir(dir)
        .env("DEROM_CACHE", cache)
        .args(["run", "--json", "--no-plots"])
        .arg(scenario)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap()
}

fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

const CONSTANT_200: &str = "t_end_s = 300.0\n\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n\n[reports]\noutlet_rsd = true\nrtd = { pulse_t_s = 150.0, particles = 1000.0 }\n";

#[test]
fn report_obeys_mass_balance_rtd_normalisation_and_littles_law() {
    let dir = tempfile::tempdir().unwrap();
    // Once plain and once with the stored slow-stay table: its reservoirs count in the
    // hold-up (Little's law) and widen the RTD.
    let phases = repo().join("data/dem/stay-phases.toml");
    let slow = format!(
        "{CONSTANT_200}\n[pbm]\nstay_phases = {:?}\n",
        phases.display().to_string()
    );
    let mut sigma2 = Vec::new();
    for (name, body) in [("steady", CONSTANT_200.to_string()), ("slow", slow)] {
        sigma2.push(check_steady_report(dir.path(), name, &body));
    }
    assert!(sigma2[1] > 1.2 * sigma2[0], "σ²/τ² {sigma2:?}");
}

/// Run `body` and check the report's conservation, RTD and Little's law; its σ²/τ².
fn check_steady_report(dir: &Path, name: &str, body: &str) -> f64 {
    let sc = write_scenario(dir, name, body);
    let out = dir.join(format!("res-{name}"));
    let o = run_in(dir, &sc, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let r = &v["runs"][0];
    let h = &r["health"];
    assert!(h["mass_balance_rel_error"].as_f64().unwrap() < 1e-10, "{h}");
    assert!(h["min_count"].as_f64().unwrap() >= 0.0, "{h}");
    let rtd = &r["rtd"];
    let rec = rtd["recovered_fraction"].as_f64().unwrap();
    assert!(rec > 0.95, "tracer recovered {rec}");
    // E(t) integrates to the recovered fraction (trapezoid on the record grid).
    let e_int = rtd["e_integral"].as_f64().unwrap();
    assert!((e_int - rec).abs() < 0.01, "∫E = {e_int}, recovered {rec}");
    // Quantiles of the exit age are ordered.
    let p = |k: &str| rtd[k].as_f64().unwrap();
    assert!(p("p50_s") < p("p95_s") && p("p95_s") < p("p99_s"), "{rtd}");
    // Little's law at steady state: τ = H / Q.
    let tau = rtd["mean_residence_time_s"].as_f64().unwrap();
    let h_over_q = r["last_10s_mean"]["holdup_over_outflow_s"]
        .as_f64()
        .unwrap();
    assert!(
        (tau - h_over_q).abs() / h_over_q < 0.01,
        "τ = {tau} s against H/Q = {h_over_q} s"
    );
    // At steady state the outflow equals the feed (250 /s, the dataset's own).
    let q = r["last_10s_mean"]["outlet_flow_per_s"].as_f64().unwrap();
    assert!((q - 250.0).abs() / 250.0 < 0.01, "outflow {q}");
    for f in ["report.json", "timeseries.csv", "rtd.csv"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + 3001,
        "header + records at 0, 0.1, ..., 300 s"
    );
    p("sigma2_over_tau2")
}

#[test]
fn bad_scenarios_exit_2_naming_the_key_and_keep_the_earlier_result() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("res");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("report.json"), "earlier result").unwrap();
    let sched = "[[schedule]]\nt_s = 0.0\nrpm = 200.0\n";
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "unordered",
            "t_end_s = 10.0\n[[schedule]]\nt_s = 5.0\nrpm = 200.0\n[[schedule]]\nt_s = 2.0\nrpm = 100.0\n".into(),
            "schedule[1].t_s = 2",
        ),
        (
            "negative",
            "t_end_s = 10.0\n[[schedule]]\nt_s = -1.0\nrpm = 200.0\n".into(),
            "schedule[0].t_s = -1",
        ),
        (
            "out_of_range",
            "t_end_s = 10.0\n[[schedule]]\nt_s = 0.0\nrpm = 400.0\n".into(),
            "schedule[0].rpm = 400",
        ),
        (
            "unknown_key",
            format!("t_end_s = 10.0\nbogus_key = 3\n{sched}"),
            "bogus_key",
        ),
        (
            "nan_rate",
            format!("t_end_s = 10.0\n[feed]\nrate_per_s = nan\nfraction = 0.5\n{sched}"),
            "feed.rate_per_s = NaN",
        ),
        (
            "vrr_without_noise",
            format!("t_end_s = 10.0\n{sched}[reports]\nvrr = true\n"),
            "reports.vrr",
        ),
        (
            "ramp_on_last",
            "t_end_s = 10.0\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\nramp = true\n".into(),
            "schedule[0].ramp",
        ),
        (
            "bad_integrator",
            format!("t_end_s = 10.0\n[pbm]\nintegrator = \"rk45\"\n{sched}"),
            "pbm.integrator",
        ),
        (
            "bad_rate_bound",
            format!("t_end_s = 10.0\n[pbm]\nmax_rate_per_s = 0.0\n{sched}"),
            "pbm.max_rate_per_s",
        ),
        (
            "bad_transport_interval",
            format!("t_end_s = 10.0\n[pbm]\ntransport_every_s = -0.5\n{sched}"),
            "pbm.transport_every_s",
        ),
        (
            "hold_without_interval",
            format!("t_end_s = 10.0\n[pbm]\ntransport_hold = true\n{sched}"),
            "pbm.transport_hold",
        ),
        (
            "bad_residence_fraction",
            format!("t_end_s = 10.0\n{sched}\n#rom\ntransport_residence_fraction = 0.0\n"),
            "rom.transport_residence_fraction",
        ),
        (
            "missing_phases",
            format!("t_end_s = 10.0\n[pbm]\nstay_phases = \"nope.toml\"\n{sched}"),
            "pbm.stay_phases",
        ),
        (
            "bad_phases",
            format!("t_end_s = 10.0\n[pbm]\nstay_phases = \"share-1.5.toml\"\n{sched}"),
            "pbm.stay_phases",
        ),
        (
            "phases_on_a_finer_mesh",
            format!(
                "t_end_s = 10.0\n[pbm]\nstay_phases = \"good-phases.toml\"\nmesh = [12, 12, 12]\n{sched}"
            ),
            "pbm.stay_phases",
        ),
    ];
    // Slow-stay tables beside the scenarios: one with a share outside [0, 1), one valid.
    let level = |share: f64| {
        format!(
            "source = \"test\"\n[[levels]]\nrpm = 200.0\n[[levels.cells]]\ncell = [0, 2, 0]\n\
             share = {share}\nmean_stay_s = 3.0\n"
        )
    };
    std::fs::write(dir.path().join("share-1.5.toml"), level(1.5)).unwrap();
    std::fs::write(dir.path().join("good-phases.toml"), level(0.5)).unwrap();
    for (name, body, key) in cases {
        let sc = write_scenario(dir.path(), name, &body);
        let o = run_in(dir.path(), &sc, &out);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{name}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{name}: one line: {err}");
        assert!(err.contains(key), "{name}: {err:?} should name {key:?}");
        assert!(err.contains(&format!("{name}.toml")), "{name}: {err}");
        assert_eq!(
            std::fs::read_to_string(out.join("report.json")).unwrap(),
            "earlier result",
            "{name}"
        );
        assert_eq!(
            listing(dir.path())
                .iter()
                .filter(|n| n.starts_with(".res"))
                .count(),
            0
        );
    }
    // A missing dataset names the key and the file.
    let p = dir.path().join("missing.toml");
    std::fs::write(
        &p,
        format!("t_end_s = 10.0\n[rom]\ndataset = \"nope.drds\"\n{sched}"),
    )
    .unwrap();
    let o = run_in(dir.path(), &p, &out);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("rom.dataset = \"nope.drds\""));
}

#[test]
fn an_unwritable_output_folder_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_scenario(
        dir.path(),
        "short",
        "t_end_s = 1.0\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n",
    );
    // A regular file where the parent folder should be.
    let blocker = dir.path().join("blocker");
    std::fs::write(&blocker, "x").unwrap();
    let o = run_in(dir.path(), &sc, &blocker.join("res"));
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("blocker"), "{err}");
}

/// A long run into a folder holding an earlier result, stopped by `signal` once its
/// temporary folder exists: the earlier result stays byte-identical, nothing half-written
/// carries a final name, and the next run succeeds and removes the leftovers.
fn interrupted_run_keeps_the_earlier_result(signal: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("res");
    let sc = write_scenario(
        dir.path(),
        "quick",
        "t_end_s = 5.0\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n",
    );
    let o = run_in(dir.path(), &sc, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let before = std::fs::read(out.join("report.json")).unwrap();
    let before_names = listing(&out);
    let long = write_scenario(
        dir.path(),
        "long",
        "t_end_s = 5.0\n[pbm]\nmesh = [24, 24, 24]\nintegrator = { kind = \"backward_euler\" }\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n[reports]\nfields = { every_s = 0.5 }\n",
    );
    let mut cmd = derom();
    cmd.current_dir(dir.path())
        .env("DEROM_CACHE", repo().join("target/derom-test-cache"))
        .args(["run", "--no-plots"])
        .arg(&long)
        .arg("-o")
        .arg(&out);
    let mut child = common::sigint_default(&mut cmd).spawn().unwrap();
    let tmp_prefix = ".res.tmp-";
    let t0 = std::time::Instant::now();
    while !listing(dir.path())
        .iter()
        .any(|n| n.starts_with(tmp_prefix))
    {
        assert!(t0.elapsed().as_secs() < 120, "no temporary folder appeared");
        assert!(
            child.try_wait().unwrap().is_none(),
            "the long run ended too soon"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    let status = common::signal_and_wait(&mut child, signal);
    assert!(!status.success(), "the run was not interrupted");
    assert_eq!(std::fs::read(out.join("report.json")).unwrap(), before);
    assert_eq!(
        listing(&out),
        before_names,
        "files appeared in the final folder"
    );
    let left = listing(dir.path());
    assert!(left.iter().all(|n| !n.starts_with(".res.old")), "{left:?}");
    // The next run succeeds and removes the dead process's temporary folder.
    let o = run_in(dir.path(), &sc, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let left = listing(dir.path());
    assert!(left.iter().all(|n| !n.starts_with('.')), "{left:?}");
}

#[test]
fn a_killed_run_leaves_the_earlier_result_and_the_next_run_cleans_up() {
    interrupted_run_keeps_the_earlier_result("-KILL");
}

#[test]
fn an_interrupted_run_sigint_leaves_the_earlier_result() {
    interrupted_run_keeps_the_earlier_result("-INT");
}

#[test]
fn a_run_that_fills_the_disk_fails_in_one_line_and_keeps_the_earlier_result() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("res");
    let body = "t_end_s = 5.0\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n[reports]\nfields = { every_s = 0.1 }\n";
    let sc = write_scenario(dir.path(), "frames", body);
    let o = run_in(dir.path(), &sc, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let before = std::fs::read(out.join("report.json")).unwrap();
    let before_names = listing(&out);
    // Files limited to 4 KiB: a VTK frame (8 KiB) or the time series (7 KiB) outgrows it,
    // as on a full disk.
    let o = common::derom_with_file_limit(4)
        .current_dir(dir.path())
        .env("DEROM_CACHE", repo().join("target/derom-test-cache"))
        .args(["run", "--json", "--no-plots"])
        .arg(&sc)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("File too large"), "{err}");
    assert_eq!(std::fs::read(out.join("report.json")).unwrap(), before);
    assert_eq!(listing(&out), before_names);
    let left = listing(dir.path());
    assert!(
        left.iter().all(|n| !n.starts_with('.')),
        "temporary folder left: {left:?}"
    );
    // With room again, the same run succeeds.
    let o = run_in(dir.path(), &sc, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn vtk_frames_have_the_declared_structure() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("res");
    let sc = write_scenario(
        dir.path(),
        "vtk",
        "t_end_s = 2.0\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n[reports]\nfields = { every_s = 1.0 }\n",
    );
    let o = run_in(dir.path(), &sc, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let frames = listing(&out.join("fields"));
    assert_eq!(
        frames,
        [
            "frame_0000.vtk",
            "frame_0001.vtk",
            "frame_0002.vtk",
            "times.csv"
        ]
    );
    let f = std::fs::read_to_string(out.join("fields/frame_0002.vtk")).unwrap();
    assert!(f.starts_with("# vtk DataFile Version 3.0\n"));
    assert!(f.contains("DIMENSIONS 7 7 7\n") && f.contains("CELL_DATA 216\n"));
    // 216 vectors and 3 × 216 scalars, each on its own line.
    let numeric = f
        .lines()
        .filter(|l| l.split_whitespace().all(|w| w.parse::<f64>().is_ok()) && !l.is_empty())
        .count();
    assert_eq!(numeric, 4 * 216);
    // Particles in the frame at 2 s = the PBM hold-up at 2 s in the time series.
    let n: f64 = f
        .split("SCALARS material1_particles double 1\nLOOKUP_TABLE default\n")
        .nth(1)
        .unwrap()
        .lines()
        .take(216)
        .map(|l| l.parse::<f64>().unwrap())
        .sum();
    let csv = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    let last: Vec<&str> = csv.lines().last().unwrap().split(',').collect();
    let h1: f64 = last[4].parse().unwrap();
    assert!((n - h1).abs() <= 1e-9 * h1.max(1.0), "{n} vs {h1}");
}

#[test]
fn a_run_beyond_the_step_budget_is_refused_with_the_estimate_before_any_fit() {
    let dir = tempfile::tempdir().unwrap();
    // 1e21 steps: refused at once, before the ROM is fitted (an empty cache would take
    // seconds) and before anything is written.
    let sc = write_scenario(
        dir.path(),
        "huge",
        "t_end_s = 1e12\ndt_s = 1e-9\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n",
    );
    let out = dir.path().join("out");
    let cache = dir.path().join("cache");
    let o = derom()
        .current_dir(dir.path())
        .env("DEROM_CACHE", &cache)
        .args(["run", "--no-plots"])
        .arg(&sc)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("max_steps = 2000000") && err.contains("1.000e21"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!out.exists() && !cache.exists());
    // The bound is the scenario's when given: 1,000 steps of 0.1 s (and one schedule point)
    // against max_steps = 999.
    let sc = write_scenario(
        dir.path(),
        "bounded",
        "t_end_s = 100.0\nmax_steps = 999\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n",
    );
    let o = derom()
        .current_dir(dir.path())
        .env("DEROM_CACHE", &cache)
        .args(["run", "--no-plots"])
        .arg(&sc)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("max_steps = 999"), "{err}");
}

#[test]
fn bench_pipeline_reports_the_costs_and_the_ratio_to_the_recorded_dem_wall_time() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_scenario(dir.path(), "bench", "dem_schedule = \"full-w08-c\"\n");
    let o = derom()
        .current_dir(dir.path())
        .env("DEROM_CACHE", repo().join("target/derom-test-cache"))
        .args(["bench", "pipeline", "--reps", "1", "--json"])
        .arg(&sc)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "model_load_s",
        "field_prediction_s",
        "transport_prediction_s",
        "pbm_run_s",
        "pbm_step_s",
        "end_to_end_s",
    ] {
        let x = v[k].as_f64().unwrap_or(f64::NAN);
        assert!(x.is_finite() && x > 0.0, "{k}: {x}");
    }
    // The DEM side is the campaign's recorded wall time, and the ratio is formed from it.
    let ds = dem::Dataset::read(Path::new(&full_blender())).unwrap();
    let c = ds
        .campaigns
        .iter()
        .find(|c| c.name == "full-w08-c")
        .unwrap();
    let wall = v["dem_wall_s"].as_f64().unwrap();
    assert!((wall - c.provenance.wall_time_s).abs() < 1e-9);
    let ratio = v["speedup_end_to_end"].as_f64().unwrap();
    assert!((ratio * v["end_to_end_s"].as_f64().unwrap() - wall).abs() < 1e-6 * wall);
    // Steps of at most dt = 0.1 s over the campaign's span.
    let steps = v["pbm_steps"].as_u64().unwrap() as f64;
    assert!(
        steps >= v["t_end_s"].as_f64().unwrap() / 0.1 - 1e-6,
        "{steps}"
    );
}

#[test]
fn vtk_frames_before_a_tracer_pulse_hold_the_run_s_own_state() {
    // Frames at 0, 1, 2, 3 s of a run whose tracer enters at 2.5 s: every frame comes from
    // the run itself, and the particle counts of the last frame are the run's final
    // hold-up.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("res");
    let sc = write_scenario(
        dir.path(),
        "vtk-rtd",
        "t_end_s = 3.0\n[[schedule]]\nt_s = 0.0\nrpm = 200.0\n[reports]\nrtd = { pulse_t_s = 2.5 }\nfields = { every_s = 1.0 }\n",
    );
    let o = run_in(dir.path(), &sc, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(listing(&out.join("fields")).len(), 5);
    let f = std::fs::read_to_string(out.join("fields/frame_0003.vtk")).unwrap();
    let sum_of = |name: &str| -> f64 {
        let start = f
            .find(&format!("SCALARS {name} double 1\nLOOKUP_TABLE default\n"))
            .unwrap();
        f[start..]
            .lines()
            .skip(2)
            .take(216)
            .map(|l| l.parse::<f64>().unwrap())
            .sum()
    };
    let frame_holdup = sum_of("material1_particles") + sum_of("material2_particles");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let h = v["runs"][0]["final"]["holdup_particles"].as_f64().unwrap();
    assert!(
        (frame_holdup - h).abs() <= 1e-9 * h.max(1.0),
        "{frame_holdup} vs {h}"
    );
}

#[test]
fn a_cached_run_compares_from_the_digest_as_from_the_full_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_scenario(
        dir.path(),
        "cmp",
        "dem_schedule = \"full-w08-e\"\n[reports]\ncompare_dem = true\n",
    );
    let run = |cache: &Path, out: &str| -> serde_json::Value {
        let o = run_with_cache(dir.path(), &sc, &dir.path().join(out), cache);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v["runs"][0]["compare_dem"].clone()
    };
    // The shared cache (fitted once for all tests) then holds the model and its digest.
    let shared = repo().join("target/derom-test-cache");
    let a = run(&shared, "a");
    assert!(
        a["windows"].as_array().is_some_and(|w| !w.is_empty()),
        "{a}"
    );
    // A cache with the model only: the run decodes the dataset and writes the digest.
    let private = dir.path().join("cache");
    std::fs::create_dir_all(&private).unwrap();
    let ext = |p: &Path, e: &str| p.extension().is_some_and(|x| x == e);
    for f in std::fs::read_dir(&shared).unwrap().flatten() {
        if ext(&f.path(), "drom") {
            std::fs::copy(f.path(), private.join(f.file_name())).unwrap();
        }
    }
    let b = run(&private, "b");
    let digests: Vec<PathBuf> = std::fs::read_dir(&private)
        .unwrap()
        .flatten()
        .map(|f| f.path())
        .filter(|p| ext(p, "dem"))
        .collect();
    assert_eq!(digests.len(), 1, "{digests:?}");
    // With the digest, the cached run reads the dataset's header only; the same numbers.
    let c = run(&private, "c");
    // A corrupt digest is not read: the dataset is decoded again and the digest rewritten.
    std::fs::write(&digests[0], b"not a digest").unwrap();
    let d = run(&private, "d");
    assert!(std::fs::metadata(&digests[0]).unwrap().len() > 1000);
    assert_eq!(a, b);
    assert_eq!(b, c);
    assert_eq!(c, d);
}

/// With plots, a DEM comparison draws the PBM beside the DEM, and every window of the
/// campaign carries the exit ages of both (mean age within 25 % of each other at 229 rpm,
/// where the DEM settled: a check that the two sides measure the same thing, not a target).
#[test]
fn a_dem_comparison_writes_its_plots_and_the_exit_ages_of_every_window() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_scenario(
        dir.path(),
        "cmp",
        "dem_schedule = \"full-w08-e\"\n[reports]\ncompare_dem = true\n",
    );
    let out = dir.path().join("out");
    let o = derom()
        .current_dir(dir.path())
        .env("DEROM_CACHE", repo().join("target/derom-test-cache"))
        .args(["run", "--json"])
        .arg(&sc)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["holdup", "outlet_fraction", "outlet_rsd"] {
        let p = out.join(format!("compare_dem_{f}.png"));
        assert!(std::fs::metadata(&p).is_ok_and(|m| m.len() > 1000), "{p:?}");
    }
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let w = v["runs"][0]["compare_dem"]["windows"]
        .as_array()
        .unwrap()
        .clone();
    assert_eq!(w.len(), 2, "{w:?}");
    for x in &w {
        let (d, p) = (
            x["dem_exit_tau_s"].as_f64().unwrap(),
            x["pbm_exit_tau_s"].as_f64().unwrap(),
        );
        assert!(d > 0.0 && p > 0.0, "{x}");
        assert!(x["dem_exit_sigma2_theta_se"].as_f64().unwrap() > 0.0, "{x}");
        assert!(x["pbm_outlet_fraction"].as_f64().is_some(), "{x}");
        assert!(x["dem_stream_rsd"].as_f64().is_some_and(|r| r > 0.0), "{x}");
        assert!(
            x["pbm_stream_rsd_sampled"]
                .as_f64()
                .is_some_and(|r| r > 0.0),
            "{x}"
        );
    }
    let (d, p) = (
        w[1]["dem_exit_tau_s"].as_f64().unwrap(),
        w[1]["pbm_exit_tau_s"].as_f64().unwrap(),
    );
    assert!((p / d - 1.0).abs() < 0.25, "{p} vs {d}");
}

#[test]
fn a_dataset_rewritten_in_place_is_hashed_again() {
    use sha2::{Digest, Sha256};
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let (_, data) = common::synthetic(dir.path(), (2, 4, 4), 15);
    let sc = dir.path().join("syn.toml");
    std::fs::write(
        &sc,
        "t_end_s = 2.0\n[feed]\nrate_per_s = 100.0\nfraction = 0.5\n[[schedule]]\nt_s = 0.0\nrpm = 150.0\n[rom]\ndataset = \"synthetic.drds\"\n",
    )
    .unwrap();
    let run = |out: &str| {
        let o = run_with_cache(dir.path(), &sc, &dir.path().join(out), &cache);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let models = || {
        std::fs::read_dir(&cache)
            .unwrap()
            .flatten()
            .filter(|f| f.path().extension().is_some_and(|e| e == "drom"))
            .count()
    };
    let memo = || {
        let files: Vec<PathBuf> = std::fs::read_dir(cache.join("hashes"))
            .unwrap()
            .flatten()
            .map(|f| f.path())
            .collect();
        assert_eq!(files.len(), 1, "{files:?}");
        files[0].clone()
    };
    let sha = || -> String {
        Sha256::digest(std::fs::read(&data).unwrap())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    };
    run("a");
    assert_eq!(models(), 1);
    // The memo holds the file's own hash.
    let text = std::fs::read_to_string(memo()).unwrap();
    assert!(text.trim().ends_with(&sha()), "{text}");
    // Rewritten in place with other data: the memo's stamp no longer matches, the file is
    // hashed again and the ROM refitted.
    let other = dem::synthetic::dataset(&dem::synthetic::SyntheticSpec {
        mesh: (2, 4, 4),
        samples_per_level: 15,
        seed: 8,
        ..Default::default()
    });
    other.write(&data).unwrap();
    run("b");
    assert_eq!(models(), 2);
    assert!(std::fs::read_to_string(memo())
        .unwrap()
        .trim()
        .ends_with(&sha()));
    // A memo that does not parse is ignored and rewritten; the cached model serves.
    std::fs::write(memo(), "garbage").unwrap();
    run("c");
    assert_eq!(models(), 2);
    assert!(std::fs::read_to_string(memo())
        .unwrap()
        .trim()
        .ends_with(&sha()));
}
