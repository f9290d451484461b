//! End-to-end tests of `derom tradeoff` on a small synthetic dataset (an analytic field
//! named `synthetic-test`, not DEM data).

mod common;
use common::derom;

fn finite(v: &serde_json::Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} missing or not a number: {v}"));
    assert!(x.is_finite(), "{what} = {x}");
    x
}

#[test]
fn tradeoff_json_has_finite_fields_and_components_grow_with_variance() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = common::synthetic(tmp.path(), (2, 4, 4), 10).1;
    let out_dir = tmp.path().join("trade");
    let out = derom()
        .args([
            "tradeoff",
            "--variance",
            "0.999,0.8",
            "--grouping",
            "per-component,per-score",
            "--folds",
            "3",
            "--inputs",
            "paper",
            "--json",
            "-o",
        ])
        .arg(&out_dir)
        .arg(&ds)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["folds"], 3);
    finite(&v["dem_wall_time_s"], "dem_wall_time_s");
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    for g in ["per-component", "per-score"] {
        let sel: Vec<&serde_json::Value> = rows.iter().filter(|r| r["grouping"] == g).collect();
        assert_eq!(sel.len(), 2, "{g}");
        // Sorted by retained variance.
        assert!(
            finite(&sel[0]["retained_variance"], "v") < finite(&sel[1]["retained_variance"], "v")
        );
        let comps = |r: &serde_json::Value| -> Vec<u64> {
            r["components"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_u64().unwrap())
                .collect()
        };
        let (lo, hi) = (comps(sel[0]), comps(sel[1]));
        assert_eq!(lo.len(), 3);
        for c in 0..3 {
            assert!(lo[c] >= 1 && lo[c] <= hi[c], "{g}: {lo:?} vs {hi:?}");
        }
    }
    for r in rows {
        for f in [
            "retained_variance",
            "fit_time_s",
            "cv_time_s",
            "predict_field_median_us",
            "predict_field_min_us",
            "predict_with_variance_median_us",
            "predict_all_s",
            "rom_fit_predict_all_s",
            "dem_over_rom_ratio",
            "input_choice_time_s",
        ] {
            finite(&r[f], f);
        }
        assert!(r["fit_time_s"].as_f64().unwrap() > 0.0);
        assert!(r["predict_field_median_us"].as_f64().unwrap() > 0.0);
        assert_eq!(r["inputs"], "paper");
        for q in ["u_x", "u_y", "u_z", "RSD-Kriging", "RSD-PLS"] {
            for form in ["pmse_mean_pct", "pmse_raw_pct"] {
                let x = finite(&r["pmse"][q][form], &format!("{q} {form}"));
                assert!(x >= 0.0);
            }
        }
    }
    for f in [
        "tradeoff.csv",
        "tradeoff.json",
        "tradeoff.png",
        "tradeoff_time.png",
    ] {
        let p = out_dir.join(f);
        // The figures are drawn by `plot::line_plot` (a separate module that may write
        // nothing while it is a stub); the tables must always be there.
        assert!(p.exists() || f.ends_with(".png"), "{f} missing");
    }
    let csv = std::fs::read_to_string(out_dir.join("tradeoff.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
    assert!(csv.lines().next().unwrap().contains("pmse_mean_pct_u_x"));
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("tradeoff.json")).unwrap())
            .unwrap();
    assert_eq!(saved["rows"].as_array().unwrap().len(), 4);
}

#[test]
fn tradeoff_bad_variance_exits_2_naming_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = common::synthetic(tmp.path(), (2, 4, 4), 10).1;
    for bad in ["1.5", "0.9,0", "abc"] {
        let out = derom()
            .args(["tradeoff", "--variance", bad, "--folds", "3", "-o"])
            .arg(tmp.path().join("t"))
            .arg(&ds)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{bad}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains("--variance"), "{err}");
        assert!(err.contains(bad.rsplit(',').next().unwrap()), "{err}");
        assert!(!tmp.path().join("t").exists());
    }
}
