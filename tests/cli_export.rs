//! End-to-end tests of `derom export` on a small synthetic dataset (an analytic field
//! named `synthetic-test`, not DEM data).

mod common;
use common::derom;

use rom::cv::Folds;

#[test]
fn export_csv_round_trips_the_synthetic_dataset_and_validate_folds() {
    let tmp = tempfile::tempdir().unwrap();
    let (ds, path) = common::synthetic(tmp.path(), (2, 3, 4), 6);
    let out_dir = tmp.path().join("exp");
    let out = derom()
        .args(["export", "--format", "csv", "--json", "-o"])
        .arg(&out_dir)
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["samples"], ds.n_samples());

    let text = std::fs::read_to_string(out_dir.join("samples.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let n_cells = ds.n_cells();
    assert_eq!(header.len(), 9 + 4 * n_cells);
    assert_eq!(
        &header[..9],
        [
            "sample",
            "campaign",
            "segment",
            "t_s",
            "rpm",
            "prev_rpm",
            "t_since_change_s",
            "rsd",
            "fold"
        ]
    );
    assert_eq!(
        &header[9..13],
        ["n_0", "ux_0", "uy_0", "uz_0"],
        "per-cell columns"
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), ds.n_samples());

    // Same folds as `derom validate` (default 10 folds, seed 1).
    let folds = Folds::KFold { k: 10, seed: 1 }.assign(&ds).unwrap();
    let segment = ds.segment_of_sample();
    let rsd = ds.rsd_series(ds.rsd_min_particles);
    let mut per_fold = [0usize; 10];
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), header.len(), "row {i}");
        let s = &ds.samples[i];
        assert_eq!(r[0].parse::<usize>().unwrap(), i);
        assert_eq!(r[1].parse::<u32>().unwrap(), s.campaign);
        assert_eq!(r[2].parse::<usize>().unwrap(), segment[i]);
        assert_eq!(r[3].parse::<f64>().unwrap(), s.t_s);
        assert_eq!(r[4].parse::<f64>().unwrap(), s.rpm);
        assert_eq!(r[5].parse::<f64>().unwrap(), s.prev_rpm);
        assert_eq!(r[6].parse::<f64>().unwrap(), s.t_since_change_s);
        match rsd[i] {
            Some(v) => assert_eq!(r[7].parse::<f64>().unwrap(), v),
            None => assert_eq!(r[7], ""),
        }
        let f: usize = r[8].parse().unwrap();
        assert!(f < 10);
        assert_eq!(f, folds[i], "fold of sample {i}");
        per_fold[f] += 1;
        for (c, cell) in ds.sample_cells(i).iter().enumerate() {
            let k = 9 + 4 * c;
            assert_eq!(r[k].parse::<u32>().unwrap(), cell.total());
            for a in 0..3 {
                assert_eq!(
                    r[k + 1 + a].parse::<f32>().unwrap(),
                    cell.mean_u[a],
                    "sample {i} cell {c} component {a}"
                );
            }
        }
    }
    assert!(per_fold.iter().all(|&n| n > 0), "{per_fold:?}");
    assert!(rsd.iter().any(Option::is_some));

    let mesh: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("mesh.json")).unwrap()).unwrap();
    assert_eq!(mesh["mesh"]["nx"], ds.mesh.nx);
    assert_eq!(mesh["cell_centres_m"].as_array().unwrap().len(), n_cells);
    assert_eq!(mesh["rsd_min_particles"], ds.rsd_min_particles);
    assert_eq!(mesh["campaigns"][0]["provenance"]["engine"], "synthetic");
    assert!(mesh["sample_interval_s"].as_f64().unwrap() > 0.0);

    // Nothing but the output folder is left beside the dataset (no temporary folder).
    let mut names: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["exp", "synthetic.drds"]);

    // Re-export over an existing folder replaces it.
    let again = derom()
        .args(["export", "--format", "csv", "--folds", "3", "-o"])
        .arg(&out_dir)
        .arg(&path)
        .output()
        .unwrap();
    assert!(again.status.success());
    let text = std::fs::read_to_string(out_dir.join("samples.csv")).unwrap();
    let folds3 = Folds::KFold { k: 3, seed: 1 }.assign(&ds).unwrap();
    for (i, l) in text.lines().skip(1).enumerate() {
        assert_eq!(
            l.split(',').nth(8).unwrap().parse::<usize>().unwrap(),
            folds3[i]
        );
    }
}

#[test]
fn export_bad_format_or_folds_exits_2() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, path) = common::synthetic(tmp.path(), (2, 3, 4), 6);
    let out = derom()
        .args(["export", "--format", "parquet", "-o"])
        .arg(tmp.path().join("x"))
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--format"));
    assert!(!tmp.path().join("x").exists());
    let out = derom()
        .args(["export", "--format", "csv", "--folds", "1", "-o"])
        .arg(tmp.path().join("y"))
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.starts_with("derom: ") && err.contains("--folds 1"),
        "{err}"
    );
    assert!(!tmp.path().join("y").exists());
}
