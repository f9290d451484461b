//! End-to-end tests of `derom fit` and `derom validate` on a small synthetic dataset
//! (an analytic field named `synthetic-test`, not DEM data).

mod common;
use common::derom;

#[test]
fn validate_prints_both_input_sets_and_a_default() {
    let dir = tempfile::tempdir().unwrap();
    let ds = common::synthetic(dir.path(), (2, 4, 4), 15).1;
    let out = derom()
        .args(["validate", "--json", "--folds", "5"])
        .arg(&ds)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let reports = v["reports"].as_array().unwrap();
    assert_eq!(reports.len(), 2);
    let default = v["default_inputs"].as_str().unwrap();
    assert!(default == "paper" || default == "history");
    for r in reports {
        let errors = r["errors"].as_array().unwrap();
        assert_eq!(errors[0]["name"], "u_x");
        for e in errors {
            let p = e["pmse_mean_pct"].as_f64().unwrap();
            assert!(p.is_finite() && p >= 0.0);
        }
    }
}

#[test]
fn fit_writes_a_loadable_model() {
    let dir = tempfile::tempdir().unwrap();
    let ds = common::synthetic(dir.path(), (2, 4, 4), 15).1;
    let model = dir.path().join("m.drom");
    let out = derom()
        .args(["fit", "--inputs", "paper", "--json", "-o"])
        .arg(&model)
        .arg(&ds)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rom = rom::model::Rom::load(&model).unwrap();
    assert_eq!(rom.params.inputs, rom::model::InputSet::Paper);
    // No temporary file is left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

#[test]
fn malformed_dataset_exits_2_with_one_line_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.drds");
    std::fs::write(&bad, b"DEROMDS\n\x01\0\0\0garbage").unwrap();
    let out = derom().arg("validate").arg(&bad).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("bad.drds"), "{err}");
    let out = derom()
        .arg("validate")
        .arg(dir.path().join("missing.drds"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}

/// A small synthetic dataset in `dir` and a model fitted to it by `derom fit` (paper inputs).
fn fitted_model(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let ds = common::synthetic(dir, (2, 4, 4), 15).1;
    let model = dir.join("m.drom");
    let o = derom()
        .args(["fit", "--inputs", "paper", "-o"])
        .arg(&model)
        .arg(&ds)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    (ds, model)
}

#[test]
fn a_full_disk_while_saving_a_model_or_merging_keeps_the_earlier_file() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, model) = fitted_model(dir.path());
    let before = std::fs::read(&model).unwrap();
    assert!(
        before.len() > 8 * 1024,
        "the model must outgrow the 8 KiB limit"
    );
    // The same fit with files limited to 8 KiB: the save fails like a full disk.
    let o = common::derom_with_file_limit(8)
        .args(["fit", "--inputs", "history", "-o"])
        .arg(&model)
        .arg(&ds)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("m.drom") && err.contains("File too large"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&model).unwrap(),
        before,
        "earlier model changed"
    );
    let left = common::names_in(dir.path());
    assert_eq!(
        left,
        ["m.drom", "synthetic.drds"],
        "temporary files left: {left:?}"
    );

    // `derom dem merge` onto a dataset, under the same limit.
    let ds_before = std::fs::read(&ds).unwrap();
    let other = dir.path().join("other.drds");
    let mut d = dem::Dataset::read(&ds).unwrap();
    for c in &mut d.campaigns {
        c.name.push_str("-2");
    }
    d.write(&other).unwrap();
    let o = common::derom_with_file_limit(8)
        .args(["dem", "merge"])
        .arg(&ds)
        .arg(&other)
        .arg("-o")
        .arg(&ds)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("synthetic.drds") && err.contains("File too large"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&ds).unwrap(),
        ds_before,
        "earlier dataset changed"
    );
    let left = common::names_in(dir.path());
    assert_eq!(left, ["m.drom", "other.drds", "synthetic.drds"], "{left:?}");
    // Without the limit the same commands succeed.
    let o = derom()
        .args(["dem", "merge"])
        .arg(&ds)
        .arg(&other)
        .arg("-o")
        .arg(&ds)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(dem::Dataset::read(&ds).unwrap().campaigns.len(), 2);
}

#[test]
fn files_of_another_format_version_name_both_versions() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, model) = fitted_model(dir.path());
    // The version is the little-endian u32 after the 8-byte magic, in both formats.
    let bump = |p: &std::path::Path, v: u32| {
        let mut b = std::fs::read(p).unwrap();
        b[8..12].copy_from_slice(&v.to_le_bytes());
        let q = p.with_extension(format!("v{v}"));
        std::fs::write(&q, b).unwrap();
        q
    };
    // Datasets: this build writes version 4 and also reads versions 1 to 3.
    for v in [0u32, 5] {
        let newer_or_older = if v > 4 { "newer" } else { "older" };
        let bad_ds = bump(&ds, v);
        let o = derom()
            .args(["validate", "--folds", "3"])
            .arg(&bad_ds)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(
            err.contains(&format!("format version {v}"))
                && err.contains("reads version 4")
                && err.contains(newer_or_older),
            "{err}"
        );
    }
    // Models: this build writes version 2 and also reads version 1.
    for v in [0u32, 3] {
        let newer_or_older = if v > 2 { "newer" } else { "older" };
        let bad_model = bump(&model, v);
        let e = rom::model::Rom::load(&bad_model).unwrap_err().to_string();
        assert!(
            e.contains(&format!("format version {v}"))
                && e.contains("reads version 2")
                && e.contains(newer_or_older),
            "{e}"
        );
    }
}

#[test]
fn validate_by_all_reports_every_scheme_with_its_noise_floor() {
    let dir = tempfile::tempdir().unwrap();
    let ds = common::synthetic(dir.path(), (2, 4, 4), 15).1;
    let out = derom()
        .args([
            "validate", "--json", "--folds", "5", "--inputs", "history", "--by", "all",
        ])
        .arg(&ds)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let schemes: Vec<&str> = v["reports"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["scheme"].as_str().unwrap())
        .collect();
    // One campaign: no leave-one-campaign-out.
    assert_eq!(schemes, ["5-fold", "leave-one-segment-out"]);
    for r in v["reports"].as_array().unwrap() {
        for e in r["errors"].as_array().unwrap() {
            let (p, f) = (
                e["pmse_mean_pct"].as_f64().unwrap(),
                e["floor_mean_pct"].as_f64(),
            );
            let f = f.unwrap_or_else(|| panic!("no floor for {}", e["name"]));
            assert!(f >= 0.0 && f.is_finite());
            let x = e["explained_share"].as_f64().unwrap();
            assert!((x - (1.0 - (p - f) / (100.0 - f))).abs() < 1e-9);
        }
    }
    // Leave-one-campaign-out of a one-campaign dataset is refused, one line, exit 2.
    let out = derom()
        .args(["validate", "--by", "campaign"])
        .arg(&ds)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("one campaign"), "{err}");
}
