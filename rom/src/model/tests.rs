use std::io::{Cursor, Read};
use std::path::Path;

use super::*;
use crate::error::RomError;
use dem::dataset::Dataset;
use dem::synthetic::{dataset, SyntheticSpec};
use field::VelocityField;

fn fitted() -> (Dataset, Rom) {
    let ds = dataset(&SyntheticSpec {
        mesh: (2, 4, 4),
        samples_per_level: 20,
        ..Default::default()
    });
    let rom = RomParams::default().fit(&ds, None).unwrap();
    (ds, rom)
}

#[test]
fn save_load_round_trip_predicts_identically() {
    let (ds, rom) = fitted();
    let dir = std::env::temp_dir().join(format!("derom-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("m.drom");
    rom.save(&p).unwrap();
    let back = Rom::load(&p).unwrap();
    let q = Query {
        prev_rpm: 60.0,
        rpm: 130.0,
        t_since_change_s: 0.75,
    };
    let n = 3 * ds.n_cells();
    let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
    rom.predictor().predict_into(q, &mut a).unwrap();
    back.predictor().predict_into(q, &mut b).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-12 * (1.0 + x.abs()));
    }
    std::fs::write(dir.join("bad"), b"DEROMMD\n\x07\0\0\0").unwrap();
    let e = Rom::load(&dir.join("bad")).unwrap_err().to_string();
    assert!(
        e.contains("format version 7") && e.contains("reads version 2"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Read for prediction, a model leaves its training outputs unread: it predicts the same
/// field, score variances and RSD bit for bit as the full load, and refuses to be saved,
/// which the full load still does; a format-1 file (arrays inline) keeps its outputs.
#[test]
fn a_model_read_for_prediction_predicts_the_same_and_cannot_be_saved() {
    let (ds, rom) = fitted();
    let dir = tempfile::tempdir().unwrap();
    let (p, p1) = (dir.path().join("m.drom"), dir.path().join("m1.drom"));
    rom.save(&p).unwrap();
    rom.save_format1(&p1).unwrap();
    let full = Rom::load(&p).unwrap();
    let lean = Rom::load_for_prediction(&p).unwrap();
    assert!(rom.has_outputs() && full.has_outputs() && !lean.has_outputs());
    assert!(lean.groups.iter().all(|g| !g.kriging.has_outputs()));
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let n = 3 * ds.n_cells();
    for (prev_rpm, rpm, t) in [(60.0, 130.0, 0.75), (130.0, 90.0, 4.0)] {
        let q = Query {
            prev_rpm,
            rpm,
            t_since_change_s: t,
        };
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        full.predictor().predict_into(q, &mut a).unwrap();
        lean.predictor().predict_into(q, &mut b).unwrap();
        assert_eq!(bits(&a), bits(&b));
        let (va, vb) = (
            full.predict_scores_with_variance(q).unwrap(),
            lean.predict_scores_with_variance(q).unwrap(),
        );
        assert_eq!(format!("{va:?}"), format!("{vb:?}"));
        let (ra, rb) = (full.predict_rsd(q).unwrap(), lean.predict_rsd(q).unwrap());
        assert_eq!(format!("{ra:?}"), format!("{rb:?}"));
    }
    let again = dir.path().join("again.drom");
    let e = lean.save(&again).unwrap_err().to_string();
    assert!(e.contains("prediction only"), "{e}");
    assert!(!again.exists());
    full.save(&again).unwrap();
    assert!(Rom::load_for_prediction(&p1).unwrap().has_outputs());
}

#[test]
fn format_2_round_trips_bit_for_bit_format_1_still_loads_and_truncation_is_an_error() {
    let (_, rom) = fitted();
    let dir = tempfile::tempdir().unwrap();
    let (p2, p1) = (dir.path().join("m2.drom"), dir.path().join("m1.drom"));
    rom.save(&p2).unwrap();
    rom.save_format1(&p1).unwrap();
    let bytes = std::fs::read(&p2).unwrap();
    assert_eq!(bytes[8..12], MODEL_VERSION.to_le_bytes());
    for back in [Rom::load(&p2).unwrap(), Rom::load(&p1).unwrap()] {
        for (g, h) in rom.groups.iter().zip(&back.groups) {
            assert!(
                g.kriging.parts() == h.kriging.parts(),
                "score surfaces differ"
            );
        }
        assert!(rom.rsd.as_ref().map(|k| k.parts()) == back.rsd.as_ref().map(|k| k.parts()));
        assert!(rom.pca == back.pca);
    }
    let load = |b: &[u8]| Rom::read_from(Cursor::new(b.to_vec()), Path::new("m.drom"));
    for cut in [12, 19, 20 + 10, bytes.len() / 2, bytes.len() - 1] {
        let e = load(&bytes[..cut])
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("m.drom"), "cut at {cut}: {e}");
    }
    // A JSON length beyond the bound is refused before anything is read.
    let mut huge = bytes[..12].to_vec();
    huge.extend_from_slice(&u64::MAX.to_le_bytes());
    let e = load(&huge).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("json") && e.contains("allowed"), "{e}");
}

/// The bytes of `rom` saved, with its JSON changed by `edit`.
fn edited_model(rom: &Rom, edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    use std::io::Write;
    // A directory of its own: tests run in parallel.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.drom");
    // Format 1: the JSON with every array inline, which the edits address.
    rom.save_format1(&p).unwrap();
    let saved = std::fs::read(&p).unwrap();
    let mut json = Vec::new();
    flate2::read::GzDecoder::new(&saved[12..])
        .read_to_end(&mut json)
        .unwrap();
    let mut v: serde_json::Value = serde_json::from_slice(&json).unwrap();
    edit(&mut v);
    let mut gz = flate2::write::GzEncoder::new(saved[..12].to_vec(), flate2::Compression::fast());
    gz.write_all(&serde_json::to_vec(&v).unwrap()).unwrap();
    gz.finish().unwrap()
}

#[test]
fn inconsistent_model_files_are_refused() {
    let (_, rom) = fitted();
    assert!(rom.pls.is_some() && rom.rsd.is_some() && !rom.groups.is_empty());
    let load = |b: Vec<u8>| Rom::read_from(Cursor::new(b), Path::new("m.drom"));
    assert!(load(edited_model(&rom, |_| {})).is_ok());
    let err = |b: Vec<u8>| load(b).err().map(|e| e.to_string()).unwrap_or_default();
    // 2^22 cells per axis: the cell count overflowed (a panic in debug builds).
    let e = err(edited_model(&rom, |v| {
        for k in ["nx", "ny", "nz"] {
            v["mesh"][k] = (1u64 << 22).into();
        }
    }));
    assert!(e.contains("mesh") && e.contains("2^24"), "{e}");
    // A score group starting at usize::MAX: `first + len` overflowed.
    let e = err(edited_model(&rom, |v| v["groups"][0][1] = u64::MAX.into()));
    assert!(e.contains("groups"), "{e}");
    // A PLS column naming a score that does not exist: the model loaded, then
    // `rsd_from_scores` indexed past the scores.
    let e = err(edited_model(&rom, |v| {
        v["pls"][1][0] = serde_json::json!([0, 999]);
    }));
    assert!(e.contains("pls"), "{e}");
    let e = err(edited_model(&rom, |v| {
        v["pls"][1][0] = serde_json::json!([7, 0]);
    }));
    assert!(e.contains("pls"), "{e}");
    // PCA means shorter than the loadings: reconstruction indexed past them.
    let e = err(edited_model(&rom, |v| {
        v["pca"][1]["mean"].as_array_mut().unwrap().pop();
    }));
    assert!(e.contains("pca"), "{e}");
    // An RSD model with two outputs and no saved solution (so it is refitted on load):
    // it loaded, then `Predictor::rsd` wrote two outputs into a buffer of one.
    let e = err(edited_model(&rom, |v| {
        v["rsd"]["solution"] = serde_json::Value::Null;
        let y0 = v["rsd"]["y"][0].clone();
        v["rsd"]["y"].as_array_mut().unwrap().push(y0);
    }));
    assert!(e.contains("rsd"), "{e}");
}

#[test]
fn out_of_range_rpm_is_refused_and_late_times_hold_the_settled_field() {
    let (ds, rom) = fitted();
    let mut pr = rom.predictor();
    let mut out = vec![0.0; 3 * ds.n_cells()];
    let e = pr
        .predict_into(
            Query {
                prev_rpm: 100.0,
                rpm: 300.0,
                t_since_change_s: 1.0,
            },
            &mut out,
        )
        .unwrap_err();
    assert!(matches!(e, RomError::OutOfRange { name: "rpm", .. }), "{e}");
    let late = pr
        .predict_into(
            Query {
                prev_rpm: 100.0,
                rpm: 120.0,
                t_since_change_s: 1e3,
            },
            &mut out,
        )
        .unwrap();
    assert!(late.settled_hold);
    let held = out.clone();
    let t_max = pr.settling_horizon_s();
    pr.predict_into(
        Query {
            prev_rpm: 100.0,
            rpm: 120.0,
            t_since_change_s: t_max,
        },
        &mut out,
    )
    .unwrap();
    assert_eq!(held, out);
    assert!(pr
        .predict_into(
            Query {
                prev_rpm: 100.0,
                rpm: f64::NAN,
                t_since_change_s: 1.0
            },
            &mut out
        )
        .is_err());
}

#[test]
fn reconstruction_of_predicted_scores_is_the_field() {
    // Eq. 7: Z = T P' + z̄ for the predicted scores T.
    let (ds, rom) = fitted();
    let q = Query {
        prev_rpm: 44.0,
        rpm: 200.0,
        t_since_change_s: 0.3,
    };
    let mut pr = rom.predictor();
    let mut out = vec![0.0; 3 * ds.n_cells()];
    pr.predict_into(q, &mut out).unwrap();
    let (t, _) = rom.predict_scores_with_variance(q).unwrap();
    let n = ds.n_cells();
    for c in 0..3 {
        let mut z = vec![0.0; rom.active.len()];
        rom.pca[c].reconstruct_into(&t[c], &mut z);
        for (j, &cell) in rom.active.iter().enumerate() {
            assert!((z[j] - out[c * n + cell]).abs() < 1e-12);
        }
    }
}

/// The JSON a saved `rom` holds.
fn saved_json(rom: &Rom) -> serde_json::Value {
    let mut out = serde_json::Value::Null;
    edited_model(rom, |v| out = v.clone());
    out
}

#[test]
fn a_pls_that_cannot_be_fitted_is_skipped_with_the_reason_kept() {
    let (ds, rom) = fitted();
    assert!(rom.pls.is_some() && rom.pls_skipped.is_none());
    // A fitted PLS writes no record: the file still reads in a derom from before it.
    assert!(saved_json(&rom).get("pls_skipped").is_none());
    let q = Query {
        prev_rpm: 60.0,
        rpm: 130.0,
        t_since_change_s: 0.75,
    };
    let skipped = |p: RomParams| {
        let rom = p.fit(&ds, None).unwrap();
        assert!(rom.pls.is_none());
        let (t, _) = rom.predict_scores_with_variance(q).unwrap();
        assert_eq!(rom.rsd_from_scores(&t), None);
        rom
    };
    let rom = skipped(RomParams {
        pls_scores_per_component: 0,
        ..RomParams::default()
    });
    let why = rom.pls_skipped.clone().unwrap_or_default();
    assert!(why.contains("pls_scores_per_component"), "{why}");
    // The reason survives a round trip.
    let back =
        Rom::read_from(Cursor::new(edited_model(&rom, |_| {})), Path::new("m.drom")).unwrap();
    assert_eq!(back.pls_skipped, rom.pls_skipped);
    // No sample has an RSD: neither the RSD surface nor the PLS.
    let rom = skipped(RomParams {
        rsd_min_particles: Some(u32::MAX),
        ..RomParams::default()
    });
    let why = rom.pls_skipped.clone().unwrap_or_default();
    assert!(
        rom.rsd.is_none() && why.contains("0 training samples"),
        "{why}"
    );
}

#[test]
fn model_files_without_the_pls_record_load_and_contradictory_ones_are_refused() {
    let (_, rom) = fitted();
    let load = |b: Vec<u8>| Rom::read_from(Cursor::new(b), Path::new("m.drom"));
    let without = RomParams {
        pls_scores_per_component: 0,
        ..RomParams::default()
    };
    let (ds, _) = fitted();
    let skipped = without.fit(&ds, None).unwrap();
    // A file from before the record: no PLS and no reason.
    let old = load(edited_model(&skipped, |v| {
        v.as_object_mut().unwrap().remove("pls_skipped");
    }))
    .unwrap();
    assert!(old.pls.is_none() && old.pls_skipped.is_none());
    // A PLS and a reason it was skipped.
    let e = load(edited_model(&rom, |v| v["pls_skipped"] = "why".into()))
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("pls_skipped"), "{e}");
}

#[test]
fn low_rank_imputation_recovers_masked_entries_that_the_cell_mean_misses() {
    // The synthetic field is low-rank in (sample, cell): rank 2 per component plus noise.
    // Mask every third entry of half the cells (counts below the threshold), keep the true
    // velocities there to score the fill.
    let mut ds = dataset(&SyntheticSpec {
        mesh: (2, 4, 4),
        samples_per_level: 30,
        noise: 0.0005,
        ..Default::default()
    });
    let n_cells = ds.n_cells();
    let truth = ds.cells.clone();
    let mut masked = Vec::new();
    for s in 0..ds.n_samples() {
        for c in (0..n_cells).step_by(2) {
            if (s + c) % 3 == 0 {
                ds.cells[s * n_cells + c].count = [2, 2];
                masked.push((s, c));
            }
        }
    }
    let rows: Vec<usize> = (0..ds.n_samples()).collect();
    let err = |imputation| {
        let p = RomParams {
            imputation,
            savgol: None,
            active_fraction: 0.5,
            ..RomParams::default()
        };
        let st = crate::model::training_state(&ds, &rows, &p).unwrap();
        let col = |c: usize| st.active.iter().position(|&a| a == c);
        let mut sse = 0.0;
        for &(s, c) in &masked {
            if let Some(j) = col(c) {
                for k in 0..3 {
                    let t = f64::from(truth[s * n_cells + c].mean_u[k]);
                    sse += (st.z[k][(s, j)] - t).powi(2);
                }
            }
        }
        sse
    };
    let (mean_fill, low_rank) = (err(Imputation::CellMean), err(Imputation::LowRank));
    assert!(low_rank < 0.05 * mean_fill, "{low_rank} vs {mean_fill}");
}

#[test]
fn the_transport_fields_relax_past_the_longest_training_time() {
    // Segments of 2 s: the velocity fields hold from t = 2 s, but the transport inputs
    // reach the settled point only at 3 τ_s (30 s at the 10 s floor).
    let (ds, rom) = fitted();
    assert!(rom.transport.is_some());
    let mut pr = rom.predictor();
    let t_max = pr.settling_horizon_s();
    let settled = pr.transport_settled_s(120.0).unwrap();
    assert!(settled > t_max, "{settled} against {t_max}");
    let nc = ds.n_cells();
    let mut at = |t: f64| {
        let (mut n, mut j) = (vec![0.0; nc], vec![0.0; 3 * nc]);
        pr.transport_into(
            Query {
                prev_rpm: 100.0,
                rpm: 120.0,
                t_since_change_s: t,
            },
            &mut n,
            &mut j,
        )
        .unwrap();
        n.into_iter().chain(j).map(f64::to_bits).collect::<Vec<_>>()
    };
    let late = at(1e3);
    assert_eq!(late, at(settled));
    assert_ne!(late, at(t_max));
}
