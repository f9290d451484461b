//! End-to-end test of `derom compare` on a small synthetic dataset (an analytic field named
//! `synthetic-*`, not DEM data).

mod common;
use common::derom;

#[test]
fn compare_writes_figures_and_rmses_and_refuses_a_bad_snapshot() {
    let dir = tempfile::tempdir().unwrap();
    let (_, p) = common::synthetic(dir.path(), (2, 4, 4), 15);
    let out = dir.path().join("cmp");
    let o = derom()
        .args(["compare", "--json", "--at", "3:0.5", "-o"])
        .arg(&out)
        .arg(&p)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["holdout_segment"]["index"], 3);
    for c in ["u_x", "u_y", "u_z"] {
        let e = v["rmse_m_per_s"][c].as_f64().unwrap();
        // The synthetic u_x is (rpm/250)(0.2 + z/nz), 0.3-1 m/s at the held-out 90 rpm after
        // 200 rpm: a held-out level interpolated between its neighbours stays within 10 %
        // of that scale (a ROM that ignored the inputs would miss by the level spread).
        assert!(e.is_finite() && e < 0.1, "{c}: {e}");
    }
    for f in [
        "compare.json",
        "rsd_holdout.png",
        "snapshot_ux.png",
        "pls_weights.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let o = derom()
        .args(["compare", "--at", "99:1.0"])
        .arg(&p)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--at 99"));
}
