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
