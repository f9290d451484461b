//! `derom info` on datasets, and the one-line errors of `derom info`, of
//! `derom dem ingest --sample-interval-s`, of `derom dem join` and of `derom dem stays`.

mod common;

use common::{campaign, derom};
use dem::synthetic::{dataset, SyntheticSpec};

fn one_line_exit_2(o: &std::process::Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    err
}

#[test]
fn info_of_an_ingested_dataset_and_bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let m = campaign(dir.path(), "tiny");
    let out = dir.path().join("tiny.drds");
    let o = derom()
        .args(["dem", "ingest", "--sample-interval-s", "0"])
        .arg(&m)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    let err = one_line_exit_2(&o);
    assert!(err.contains("--sample-interval-s 0"), "{err}");
    let o = derom()
        .args(["dem", "ingest"])
        .arg(&m)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = derom().arg("info").arg(&out).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    for want in [
        "format version 4",
        "stays by length: recorded",
        "periodic-section 4x8x8",
        "frames averaged per sample: 1–1",
        "transport counts: present",
        "campaign 0 \"tiny\"",
        "notes: test",
        "| tiny | 30.00 | 0.00 | 0.1 | n/a |",
    ] {
        assert!(text.contains(want), "{want:?} not in\n{text}");
    }
    let o = derom()
        .arg("info")
        .arg(dir.path().join("nope.drds"))
        .output()
        .unwrap();
    assert!(one_line_exit_2(&o).contains("nope.drds"));
    let o = derom().arg("info").arg(&m).output().unwrap();
    assert!(one_line_exit_2(&o).contains("bad magic"));
    // Stay lengths of the ingested campaign; one part joins into itself, the same part
    // twice does not (it does not start after itself).
    let o = derom()
        .args([
            "dem",
            "stays",
            "--from-s",
            "0",
            "--to-s",
            "1",
            "--min-stays",
            "1",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("| cell (i, j, k) |"));
    let joined = dir.path().join("joined.drds");
    let o = derom()
        .args(["dem", "join"])
        .arg(&out)
        .arg("-o")
        .arg(&joined)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = derom()
        .args(["dem", "join"])
        .arg(&out)
        .arg(&out)
        .arg("-o")
        .arg(&joined)
        .output()
        .unwrap();
    assert!(one_line_exit_2(&o).contains("before the previous part ends"));
    // A window without samples, and a dataset without stays (format 1).
    let o = derom()
        .args(["dem", "stays", "--from-s", "50", "--to-s", "60"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(one_line_exit_2(&o).contains("no samples"));
    let plain = dir.path().join("plain.drds");
    dataset(&SyntheticSpec::default()).write(&plain).unwrap();
    let o = derom()
        .args(["dem", "stays", "--from-s", "0", "--to-s", "60"])
        .arg(&plain)
        .output()
        .unwrap();
    assert!(one_line_exit_2(&o).contains("no stay lengths recorded"));
}

#[test]
fn info_says_which_segments_settled() {
    // 16 s levels of a constant hold-up (40 particles per cell) on a non-periodic mesh:
    // settled; one level shorter than the 15 s window is not; v1-like data (no averaging,
    // no transport) says so.
    let mut ds = dataset(&SyntheticSpec {
        mesh: (2, 2, 2),
        levels: vec![60.0, 120.0],
        samples_per_level: 160,
        ..Default::default()
    });
    ds.mesh.periodic_x = false;
    let short = 100;
    ds.samples.truncate(160 + short);
    ds.cells.truncate((160 + short) * ds.n_cells());
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.drds");
    ds.write(&p).unwrap();
    let o = derom().arg("info").arg(&p).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        text.contains("| synthetic | 60.00 | 60.00 | 16.0 | yes |"),
        "{text}"
    );
    assert!(
        text.contains("| synthetic | 120.00 | 60.00 | 10.0 | no (shorter than the window) |"),
        "{text}"
    );
    assert!(text.contains("transport counts: absent"), "{text}");
    assert!(text.contains("no averaging recorded"), "{text}");
}
