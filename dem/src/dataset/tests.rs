use super::*;
use std::io::{Read, Write};
use std::path::Path;

use crate::synthetic::{dataset, SyntheticSpec};

fn small() -> Dataset {
    let mut ds = dataset(&SyntheticSpec {
        mesh: (2, 3, 3),
        samples_per_level: 5,
        levels: vec![50.0, 100.0, 70.0],
        ..Default::default()
    });
    ds.campaigns[0].n_exits = 2;
    ds.exits = vec![
        ExitRecord {
            entry_s: 0.1,
            exit_s: 0.9,
            material: 1,
            campaign: 0,
        },
        ExitRecord {
            entry_s: 0.2,
            exit_s: 1.3,
            material: 2,
            campaign: 0,
        },
    ];
    ds.samples[3].outlet = Some(OutletSample { count: [4, 5] });
    ds
}

/// The fixed-width form (version 3), which the tests of the older readers patch.
fn bytes(ds: &Dataset) -> Vec<u8> {
    let mut v = Vec::new();
    ds.write_to_version(&mut v, 3).unwrap();
    v
}

/// The current form (version 4, packed).
fn packed(ds: &Dataset) -> Vec<u8> {
    let mut v = Vec::new();
    ds.write_to(&mut v).unwrap();
    v
}

#[test]
fn merge_concatenates_and_shifts_campaign_indices() {
    let spec = SyntheticSpec {
        mesh: (2, 2, 2),
        samples_per_level: 3,
        ..SyntheticSpec::default()
    };
    let a = dataset(&spec);
    let mut b = dataset(&SyntheticSpec { seed: 9, ..spec });
    for c in &mut b.campaigns {
        c.name.push_str("-b");
    }
    let m = Dataset::merge("m", &[(a.clone(), "a".into()), (b.clone(), "b".into())]).unwrap();
    assert_eq!(m.n_samples(), a.n_samples() + b.n_samples());
    assert_eq!(m.campaigns.len(), a.campaigns.len() + b.campaigns.len());
    let shift = a.campaigns.len() as u32;
    let k = a.n_samples();
    assert_eq!(m.samples[k].campaign, b.samples[0].campaign + shift);
    assert_eq!(m.sample_cells(k), b.sample_cells(0));
    assert_eq!(
        m.campaigns[m.samples[k].campaign as usize].name,
        b.campaigns[0].name
    );
    // The same campaign twice, or another mesh, is refused.
    assert!(Dataset::merge("m", &[(a.clone(), "a".into()), (a.clone(), "a2".into())]).is_err());
    let mut c = b;
    c.mesh.nx = 3;
    assert!(Dataset::merge("m", &[(a, "a".into()), (c, "c".into())]).is_err());
}

#[test]
fn round_trip_is_exact() {
    let ds = small();
    let b = bytes(&ds);
    let back = Dataset::read_from(&b[..], Path::new("mem")).unwrap();
    assert_eq!(back, ds);
    assert_eq!(bytes(&back), b);
    let dir = std::env::temp_dir().join(format!("derom-ds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("a.drds");
    ds.write(&p).unwrap();
    assert_eq!(Dataset::read(&p).unwrap(), ds);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `small()` with frame averaging and transport counts, as a v2 ingest writes them.
fn small_v2() -> Dataset {
    let mut ds = small();
    let n = ds.n_cells();
    let mut av = Averaging::single_frames(ds.n_samples(), &ds.cells);
    av.frames_per_sample.fill(5);
    av.mean_count[0] = [f32::from(ds.cells[0].count[0] as u16) + 0.4, 3.0];
    ds.cells[0].count[1] = 3;
    av.mean_count[1] = [
        ds.cells[1].count[0] as f32 - 0.2,
        ds.cells[1].count[1] as f32,
    ];
    ds.averaging = Some(av);
    let tr = (0..ds.n_samples())
        .map(|s| {
            let mut t = SampleTransport {
                intervals: 5,
                duration_s: 0.1,
                source: vec![2.0; n],
                stay: vec![10; n],
                exits: vec![0; n],
                entries: vec![0; n],
                moves: Vec::new(),
                stays: None,
            };
            if s % 2 == 0 {
                t.stay[0] = 7;
                t.exits[0] = 1;
                t.moves = vec![
                    Move {
                        from: 0,
                        to: 1,
                        count: 1,
                    },
                    Move {
                        from: 0,
                        to: 5,
                        count: 1,
                    },
                ];
                t.entries[3] = 2;
            }
            t
        })
        .collect();
    ds.transport = Some(tr);
    ds
}

#[test]
fn v2_round_trip_is_exact_and_v1_files_still_read() {
    let ds = small_v2();
    ds.validate(Path::new("v2")).unwrap();
    let b = bytes(&ds);
    assert_eq!(b[8..12], 3u32.to_le_bytes());
    let back = Dataset::read_from(&b[..], Path::new("mem")).unwrap();
    assert_eq!(back, ds);
    assert_eq!(bytes(&back), b);
    // The header alone: campaigns and samples, no records.
    let head = Dataset::read_header_from(&b[..], Path::new("mem")).unwrap();
    assert_eq!(
        (head.samples.clone(), head.campaigns.clone()),
        (ds.samples.clone(), ds.campaigns.clone())
    );
    assert!(head.cells.is_empty() && head.exits.is_empty() && head.transport.is_none());
    // Without stays the bytes are a version-2 file but for the version number.
    let mut b2 = b.clone();
    b2[8..12].copy_from_slice(&2u32.to_le_bytes());
    assert_eq!(Dataset::read_from(&b2[..], Path::new("v2")).unwrap(), ds);
    // Stays (version 3): cell 0 ends three stays in the even samples (two moves, one exit).
    let mut with = ds.clone();
    for (s, t) in with.transport.as_mut().unwrap().iter_mut().enumerate() {
        let st = |bin, count| Stay {
            cell: 0,
            bin,
            count,
        };
        t.stays = Some(if s % 2 == 0 {
            vec![st(0, 1), st(CENSORED_BIN, 2)]
        } else {
            vec![]
        });
    }
    let b3 = bytes(&with);
    let back3 = Dataset::read_from(&b3[..], Path::new("v3")).unwrap();
    assert!(back3.stays_recorded() && back3 == with);
    let mut b3as2 = b3.clone();
    b3as2[8..12].copy_from_slice(&2u32.to_le_bytes());
    let e = Dataset::read_from(&b3as2[..], Path::new("x"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("transport_stays"), "{e}");
    // Stays in some samples only are refused.
    with.transport.as_mut().unwrap()[1].stays = None;
    assert!(with.validate(Path::new("mixed")).is_err());
    assert_eq!(back.frames_in_sample(3), 5);
    // The hold-up sums the time-averaged counts, not the rounded ones: in sample 0 the
    // first cell holds 0.4 of a particle more on average than its integer count, the
    // second 0.2 less.
    let rounded: f64 = back
        .sample_cells(0)
        .iter()
        .map(|c| f64::from(c.total()))
        .sum();
    assert!(
        (back.holdup(0) - rounded - 0.2).abs() < 1e-5,
        "{} {rounded}",
        back.holdup(0)
    );
    let sum = back.transport_summary().unwrap();
    // Cells 0 -> 1 share a face; 0 -> 5 (mesh 2x3x3: (0,1,2)) do not.
    assert_eq!((sum.moves, sum.non_neighbour), (16, 8));
    assert!((sum.non_neighbour_share().unwrap() - 0.5).abs() < 1e-12);
    // A v1 file: the same records (no averaging, no transport) under version 1.
    let v1 = small();
    let mut b1 = bytes(&v1);
    b1[8..12].copy_from_slice(&1u32.to_le_bytes());
    let back = Dataset::read_from(&b1[..], Path::new("v1.drds")).unwrap();
    assert_eq!(back, v1);
    assert!(back.averaging.is_none() && back.transport.is_none());
    assert_eq!(back.frames_in_sample(0), 1);
    // Integer counts as f64: exact.
    let mc = back.mean_count(0, 2).map(|x| x as u32);
    assert_eq!(mc, v1.cells[2].count);
    // A version-1 preamble over v2 content is refused.
    let mut b = bytes(&ds);
    b[8..12].copy_from_slice(&1u32.to_le_bytes());
    let e = Dataset::read_from(&b[..], Path::new("x.drds"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.drds") && e.contains("version 2"), "{e}");
    // Merging v1 and v2: averaging kept (v1 as single frames), transport dropped.
    let mut other = small();
    other.campaigns[0].name = "other".into();
    let m = Dataset::merge("m", &[(ds.clone(), "a".into()), (other, "b".into())]).unwrap();
    assert_eq!(m.frames_in_sample(0), 5);
    assert_eq!(m.frames_in_sample(ds.n_samples()), 1);
    assert!(m.transport.is_none());
}

#[test]
fn hostile_v2_fields_are_refused() {
    let ds = small_v2();
    // Mean counts that do not round to the stored counts.
    let mut bad = ds.clone();
    bad.averaging.as_mut().unwrap().mean_count[2][0] += 0.7;
    let e = bad.validate(Path::new("x")).unwrap_err().to_string();
    assert!(e.contains("mean_count[2]"), "{e}");
    // A transport section claiming more moves than cell pairs: refused before reading.
    let b = bytes(&ds);
    let mut gz = flate2::read::GzDecoder::new(&b[12..]);
    let mut raw = Vec::new();
    gz.read_to_end(&mut raw).unwrap();
    let n = ds.n_cells();
    let exits = 24 * ds.exits.len();
    let start = raw.len() - transport_bytes(&ds);
    assert_eq!(
        start,
        8 + raw_header_len(&raw) + 40 * n * ds.n_samples() + exits
    );
    raw[start + 12..start + 16].copy_from_slice(&u32::MAX.to_le_bytes());
    let mut v = b[..12].to_vec();
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    enc.write_all(&raw).unwrap();
    v.extend(enc.finish().unwrap());
    let e = Dataset::read_from(&v[..], Path::new("t.drds"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("transport[0]") && e.contains("cell pairs"),
        "{e}"
    );
    // Truncated inside the transport section.
    raw.truncate(start + 20);
    let mut v = b[..12].to_vec();
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    enc.write_all(&raw).unwrap();
    v.extend(enc.finish().unwrap());
    assert!(Dataset::read_from(&v[..], Path::new("t.drds")).is_err());
}

fn raw_header_len(raw: &[u8]) -> usize {
    u64::from_le_bytes(raw[..8].try_into().unwrap()) as usize
}

fn transport_bytes(ds: &Dataset) -> usize {
    let tr = ds.transport.as_ref().unwrap();
    tr.iter()
        .map(|t| 16 + 16 * ds.n_cells() + 12 * t.moves.len())
        .sum()
}

#[test]
fn segments_follow_rpm_changes() {
    let ds = small();
    let s = ds.segments();
    assert_eq!(s.len(), 3);
    assert_eq!((s[1].start, s[1].end, s[1].prev_rpm), (5, 10, 50.0));
}

#[test]
fn rsd_of_values_near_their_mean_is_accurate() {
    // 1 + 1e-9·{−1, 0, 1}: σ = 1e-9 exactly, mean 1; a one-pass Σx² form loses it.
    let r = rsd([1.0 - 1e-9, 1.0, 1.0 + 1e-9]).unwrap();
    assert!((r - 1e-9).abs() < 1e-15, "{r}");
    assert!(rsd([0.3]).is_none());
    assert!(rsd([-1.0, -2.0]).is_none());
}

#[test]
fn rsd_matches_equation_8_by_hand() {
    // Fractions 0.2, 0.4, 0.6 (cells of 50 particles); a 10-particle cell is excluded.
    let c = |n1: u32, n: u32| CellStats {
        count: [n1, n - n1],
        ..Default::default()
    };
    let cells = [c(10, 50), c(20, 50), c(30, 50), c(10, 10)];
    let rsd = Dataset::rsd_of(&cells, 30).unwrap();
    // mean 0.4, sample std 0.2 → RSD 0.5.
    assert!((rsd - 0.5).abs() < 1e-12);
    assert!(Dataset::rsd_of(&cells[..1], 30).is_none());
}

#[test]
fn malformed_files_give_clear_errors() {
    let ds = small();
    let b = bytes(&ds);
    let err = |v: &[u8]| {
        Dataset::read_from(v, Path::new("f.drds"))
            .unwrap_err()
            .to_string()
    };
    assert!(err(b"NOTADATASET!").contains("bad magic"));
    let mut v = b.clone();
    v[8] = 9;
    assert!(err(&v).contains("format version 9"));
    assert!(err(&b[..b.len() / 2]).contains("f.drds"));
    assert!(err(&b[..5]).contains("preamble"));
    // NaN in a velocity, cell count off, times not increasing: refused on write and read.
    let mut bad = ds.clone();
    bad.cells[4].mean_u[1] = f32::NAN;
    assert!(bad
        .validate(Path::new("x"))
        .unwrap_err()
        .to_string()
        .contains("non-finite"));
    let mut bad = ds.clone();
    bad.cells.pop();
    assert!(bad
        .validate(Path::new("x"))
        .unwrap_err()
        .to_string()
        .contains("cell records"));
    let mut bad = ds.clone();
    bad.samples[2].t_s = bad.samples[1].t_s;
    assert!(bad
        .validate(Path::new("x"))
        .unwrap_err()
        .to_string()
        .contains("samples[2].t_s"));
    let mut bytes_bad = Vec::new();
    bad.write_to(&mut bytes_bad).unwrap();
    assert!(err(&bytes_bad).contains("samples[2].t_s"));
}

#[test]
fn huge_claimed_header_is_refused_without_allocating() {
    let mut v = MAGIC.to_vec();
    v.extend(FORMAT_VERSION.to_le_bytes());
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&(1u64 << 40).to_le_bytes()).unwrap();
    v.extend(gz.finish().unwrap());
    let e = Dataset::read_from(&v[..], Path::new("h"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("exceeds"), "{e}");
}

#[test]
fn mesh_whose_cell_count_overflows_is_refused() {
    // 2^22 cells per axis: nx·ny·nz = 2^66 overflowed usize (a panic in debug builds,
    // a wrapped count of 0 in release) before the check was done in checked arithmetic.
    let mut ds = small();
    ds.mesh.nx = 1 << 22;
    ds.mesh.ny = 1 << 22;
    ds.mesh.nz = 1 << 22;
    let e = Dataset::read_from(&bytes(&ds)[..], Path::new("m.drds"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("mesh") && e.contains("2^24"), "{e}");
    assert!(ds.validate(Path::new("m")).is_err());
}

#[test]
fn a_header_claiming_more_than_the_record_limit_is_refused_before_reading_records() {
    // 2^24 cells x 17 samples = 2^28 + 2^24 records: refused from the header alone.
    let mut ds = small();
    ds.mesh.nx = 256;
    ds.mesh.ny = 256;
    ds.mesh.nz = 256;
    let s0 = ds.samples[0].clone();
    ds.samples = vec![s0; 17];
    let e = Dataset::read_from(&bytes(&ds)[..], Path::new("big.drds"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("big.drds") && e.contains("record limit"), "{e}");
}

#[test]
fn exit_counts_whose_sum_overflows_are_refused() {
    // Two campaigns claiming u64::MAX and 3 exits: the sum overflowed u64 (a panic in
    // debug builds; in release it wrapped to 2, the records present, and validated).
    let mut ds = small();
    let mut c = ds.campaigns[0].clone();
    c.name.push_str("-b");
    ds.campaigns.push(c);
    ds.campaigns[0].n_exits = u64::MAX;
    ds.campaigns[1].n_exits = 3;
    let e = Dataset::read_from(&bytes(&ds)[..], Path::new("x.drds"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("exits") && e.contains("overflow"), "{e}");
    assert!(ds.validate(Path::new("x")).is_err());
}

#[test]
fn cell_counts_whose_total_overflows_are_refused() {
    // `CellStats::total` (used by every RSD and `totals`) adds the counts in u32.
    let mut ds = small();
    ds.cells[3].count = [u32::MAX, 1];
    let e = Dataset::read_from(&bytes(&ds)[..], Path::new("c.drds"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("cells[3]") && e.contains("overflows"), "{e}");
}

#[test]
fn mesh_locate_wraps_periodic_x_and_rejects_outside() {
    let m = Mesh {
        geometry: "t".into(),
        nx: 4,
        ny: 2,
        nz: 2,
        lo: [0.0, -1.0, -1.0],
        hi: [0.04, 1.0, 1.0],
        periodic_x: true,
    };
    assert_eq!(m.locate([0.04 + 1e-6, 0.5, 0.5]), Some(m.index(0, 1, 1)));
    assert_eq!(m.locate([-1e-6, -0.5, 0.5]), Some(m.index(3, 0, 1)));
    assert_eq!(m.locate([0.01, 1.5, 0.0]), None);
    assert_eq!(m.locate([0.01, 1.0, 1.0]), Some(m.index(1, 1, 1)));
}

#[test]
fn packed_records_read_back_bit_for_bit_with_every_escape() {
    let mut ds = small_v2();
    // Stays, so that the packed stay records are exercised too.
    for (s, t) in ds.transport.as_mut().unwrap().iter_mut().enumerate() {
        t.stays = Some(if s % 2 == 0 {
            vec![
                Stay {
                    cell: 0,
                    bin: 0,
                    count: 1,
                },
                Stay {
                    cell: 0,
                    bin: CENSORED_BIN,
                    count: 2,
                },
            ]
        } else {
            vec![]
        });
    }
    let n = ds.n_cells();
    let av = ds.averaging.as_mut().unwrap();
    // A mean that is no integer sum over the sample's 5 frames (2.7 · 5 = 13.5): raw.
    av.mean_count[n + 2] = [2.7, 1.0];
    ds.cells[n + 2].count = [3, 1];
    // An empty cell whose statistics are not +0.0: not the one-byte form.
    ds.cells[n + 3] = CellStats {
        count: [0, 0],
        mean_u: [-0.0, 0.0, 0.0],
        var_u: [0.0; 3],
    };
    av.mean_count[n + 3] = [0.0, 0.0];
    // A truly empty cell.
    ds.cells[n + 4] = CellStats {
        count: [0, 0],
        mean_u: [0.0; 3],
        var_u: [0.0; 3],
    };
    av.mean_count[n + 4] = [0.0, 0.0];
    // A source count one ulp off its integer sum (within the accounting tolerance): raw.
    let t1 = &mut ds.transport.as_mut().unwrap()[1];
    t1.source[4] = f32::from_bits(2.0f32.to_bits() + 1);
    // A window without intervals carries no source count.
    let t2 = &mut ds.transport.as_mut().unwrap()[2];
    t2.intervals = 0;
    t2.source.fill(0.0);
    t2.stay.fill(0);
    t2.exits.fill(0);
    t2.moves.clear();
    t2.stays = Some(vec![]);
    ds.validate(Path::new("edge")).unwrap();
    let b = packed(&ds);
    assert_eq!(b[8..12], FORMAT_VERSION.to_le_bytes());
    assert_eq!(FORMAT_VERSION, 4);
    let back = Dataset::read_from(&b[..], Path::new("v4")).unwrap();
    // Bit for bit: compare the bits of every float, not only their values.
    let bits = |d: &Dataset| {
        let cells: Vec<_> = d
            .cells
            .iter()
            .map(|c| {
                (
                    c.count,
                    c.mean_u.map(f32::to_bits),
                    c.var_u.map(f32::to_bits),
                )
            })
            .collect();
        let means: Vec<_> = d
            .averaging
            .as_ref()
            .unwrap()
            .mean_count
            .iter()
            .map(|m| m.map(f32::to_bits))
            .collect();
        let src: Vec<Vec<u32>> = d
            .transport
            .as_ref()
            .unwrap()
            .iter()
            .map(|t| t.source.iter().map(|x| x.to_bits()).collect())
            .collect();
        (cells, means, src)
    };
    assert_eq!(back, ds);
    assert_eq!(bits(&back), bits(&ds));
    assert_eq!(packed(&back), b);
    // The same content in the fixed-width form (version 3) reads back equal, and the
    // packed form is smaller.
    let fixed = bytes(&ds);
    assert_eq!(Dataset::read_from(&fixed[..], Path::new("v3")).unwrap(), ds);
    let raw_len = |v: &[u8]| {
        let mut r = Vec::new();
        flate2::read::GzDecoder::new(&v[12..])
            .read_to_end(&mut r)
            .unwrap();
        r.len()
    };
    assert!(
        raw_len(&b) < raw_len(&fixed),
        "{} {}",
        raw_len(&b),
        raw_len(&fixed)
    );
    // A one-frame dataset (no averaging, no transport) packs too.
    let v1 = small();
    assert_eq!(
        Dataset::read_from(&packed(&v1)[..], Path::new("v1")).unwrap(),
        v1
    );
}

#[test]
fn every_truncation_of_a_packed_file_is_refused() {
    let ds = small_v2();
    let b = packed(&ds);
    let mut raw = Vec::new();
    flate2::read::GzDecoder::new(&b[12..])
        .read_to_end(&mut raw)
        .unwrap();
    let body = 8 + raw_header_len(&raw);
    for cut in body..raw.len() {
        let mut v = b[..12].to_vec();
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&raw[..cut]).unwrap();
        v.extend(enc.finish().unwrap());
        assert!(
            Dataset::read_from(&v[..], Path::new("t.drds")).is_err(),
            "cut at {cut} of {}",
            raw.len()
        );
    }
    // An unknown record tag names the record.
    let mut bad = raw.clone();
    bad[body] = 9;
    let mut v = b[..12].to_vec();
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    enc.write_all(&bad).unwrap();
    v.extend(enc.finish().unwrap());
    let e = Dataset::read_from(&v[..], Path::new("t.drds"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("record 0") && e.contains("tag 9"), "{e}");
}
