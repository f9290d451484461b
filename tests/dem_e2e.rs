//! End to end: run the tiny LIGGGHTS deck, ingest its dumps with `derom dem ingest`, and
//! check the dataset against the raw dumps with an independent reading of them.
//!
//! Skipped (passing) when `liggghts` is not on the PATH, unless `DEROM_REQUIRE_LIGGGHTS=1`.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn find_on_path(exe: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(exe))
        .find(|p| p.is_file())
}

/// One frame as plain numbers: timestep and `(id, type, x, y, z, vx, vy, vz)` rows.
struct RawFrame {
    timestep: u64,
    rows: Vec<(u64, u32, [f64; 3], [f64; 3])>,
}

/// A deliberately simple reader of one-frame dump files, independent of `dem::dump`.
fn read_raw(path: &Path) -> RawFrame {
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0].trim(), "ITEM: TIMESTEP");
    let timestep: u64 = lines[1].trim().parse().unwrap();
    let n: usize = lines[3].trim().parse().unwrap();
    let cols: Vec<&str> = lines[8]
        .trim()
        .strip_prefix("ITEM: ATOMS")
        .unwrap()
        .split_whitespace()
        .collect();
    let at = |name: &str| cols.iter().position(|c| *c == name).unwrap();
    let (ci, ct) = (at("id"), at("type"));
    let cx = [at("x"), at("y"), at("z")];
    let cv = [at("vx"), at("vy"), at("vz")];
    let rows = lines[9..9 + n]
        .iter()
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            let f = |k: usize| w[k].parse::<f64>().unwrap();
            (
                w[ci].parse().unwrap(),
                w[ct].parse().unwrap(),
                [f(cx[0]), f(cx[1]), f(cx[2])],
                [f(cv[0]), f(cv[1]), f(cv[2])],
            )
        })
        .collect();
    assert_eq!(lines.len(), 9 + n, "{}", path.display());
    RawFrame { timestep, rows }
}

#[test]
fn tiny_deck_through_ingest() {
    let Some(liggghts) = find_on_path("liggghts") else {
        if std::env::var("DEROM_REQUIRE_LIGGGHTS").as_deref() == Ok("1") {
            panic!("liggghts is not on PATH and DEROM_REQUIRE_LIGGGHTS=1");
        }
        eprintln!("dem_e2e: liggghts not on PATH, test skipped");
        return;
    };
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dem");
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for f in ["tiny.in", "outlet.stl"] {
        std::fs::copy(data.join(f), dir.join(f)).unwrap();
    }
    let out = Command::new(&liggghts)
        .args(["-in", "tiny.in", "-log", "log.liggghts"])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "liggghts failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Schedule and manifest as the run script writes them.
    std::fs::write(
        dir.join("tiny.schedule.toml"),
        "t_end_s = 0.5\n[[step]]\nt_s = 0.0\nrpm = 0.0\n[[step]]\nt_s = 0.2\nrpm = 30.0\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("tiny.manifest.toml"),
        r#"name = "tiny"
geometry = "periodic-section"
deck = "tests/data/dem/tiny.in"
deck_sha256 = "unknown"
schedule = "tiny.schedule.toml"
dt_s = 5e-5
dump = "frame_*.dump"
log = "log.liggghts"
outflow = "outflow.txt"
wall_time_s = 1.0
seed = 32452867
engine_version = "LIGGGHTS-PUBLIC 3.8.0"
command = "liggghts -in tiny.in -log log.liggghts"
notes = "tiny end-to-end deck"

[parameters]
radius_type1_m = 0.002
radius_type2_m = 0.0025
"#,
    )
    .unwrap();
    let drds = dir.join("tiny.drds");
    let out = Command::new(env!("CARGO_BIN_EXE_derom"))
        .args([
            "dem",
            "ingest",
            "tiny.manifest.toml",
            "-o",
            "tiny.drds",
            "--mesh",
            "4x8x8",
        ])
        .arg("--progress")
        .current_dir(dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stderr}");
    assert!(out.status.success(), "derom dem ingest failed: {stderr}");
    let ds = dem::Dataset::read(&drds).unwrap();

    // The raw frames, in timestep order.
    let mut frames: Vec<RawFrame> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            let n = p.file_name()?.to_str()?.to_string();
            (n.starts_with("frame_") && n.ends_with(".dump")).then(|| read_raw(&p))
        })
        .collect();
    frames.sort_by_key(|f| f.timestep);
    let steps: Vec<u64> = frames.iter().map(|f| f.timestep).collect();
    assert_eq!(steps, [0, 2000, 4000, 6000, 8000, 10000]);
    assert_eq!(ds.n_samples(), frames.len());
    assert_eq!(ds.campaigns.len(), 1);
    let mesh = &ds.mesh;
    assert_eq!((mesh.nx, mesh.ny, mesh.nz), (4, 8, 8));
    assert!(mesh.periodic_x);

    let len = mesh.hi[0] - mesh.lo[0];
    let mut wrapped = 0usize;
    for (s, f) in frames.iter().enumerate() {
        let meta = &ds.samples[s];
        assert!((meta.t_s - f.timestep as f64 * 5e-5).abs() < 1e-12);
        assert_eq!(meta.rpm, if meta.t_s < 0.2 - 1e-9 { 0.0 } else { 30.0 });
        // Independent binning: x wrapped modulo the length, 1 cm slices, 1 cm y-z cells.
        let mut expect = vec![[0u32; 2]; mesh.n_cells()];
        for &(_, ty, x, _) in &f.rows {
            let xr = (x[0] - mesh.lo[0]).rem_euclid(len);
            if x[0] < mesh.lo[0] || x[0] >= mesh.hi[0] {
                wrapped += 1;
            }
            let ix = ((xr / 0.01).floor() as usize).min(3);
            let iy = ((x[1] + 0.04) / 0.01).floor() as usize;
            let iz = ((x[2] + 0.04) / 0.01).floor() as usize;
            expect[mesh.index(ix, iy, iz)][(ty - 1) as usize] += 1;
        }
        let cells = ds.sample_cells(s);
        let got: Vec<[u32; 2]> = cells.iter().map(|c| c.count).collect();
        assert_eq!(got, expect, "cell counts of timestep {}", f.timestep);
        // Every particle binned exactly once, material counts equal the dump's.
        for m in 0..2 {
            let n = f.rows.iter().filter(|r| r.1 as usize == m + 1).count() as u32;
            assert_eq!(cells.iter().map(|c| c.count[m]).sum::<u32>(), n);
        }
        assert!(cells
            .iter()
            .all(|c| c.mean_u.iter().chain(&c.var_u).all(|v| v.is_finite())));
        // Mean and population variance of each velocity component per cell.
        let mut per_cell: Vec<Vec<[f64; 3]>> = vec![Vec::new(); mesh.n_cells()];
        for &(_, _, x, v) in &f.rows {
            let xr = (x[0] - mesh.lo[0]).rem_euclid(len);
            let ix = ((xr / 0.01).floor() as usize).min(3);
            let iy = ((x[1] + 0.04) / 0.01).floor() as usize;
            let iz = ((x[2] + 0.04) / 0.01).floor() as usize;
            per_cell[mesh.index(ix, iy, iz)].push(v);
        }
        for (c, vs) in per_cell.iter().enumerate() {
            for k in 0..3 {
                let n = vs.len() as f64;
                let (mean, var) = if vs.is_empty() {
                    (0.0, 0.0)
                } else {
                    let m = vs.iter().map(|v| v[k]).sum::<f64>() / n;
                    (m, vs.iter().map(|v| (v[k] - m).powi(2)).sum::<f64>() / n)
                };
                let (gm, gv) = (f64::from(cells[c].mean_u[k]), f64::from(cells[c].var_u[k]));
                assert!(
                    (gm - mean).abs() <= 1e-6 * (1.0 + mean.abs()),
                    "mean {gm} vs {mean}"
                );
                assert!((gv - var).abs() <= 1e-6 * (1e-6 + var), "var {gv} vs {var}");
            }
        }
    }
    eprintln!("dem_e2e: {wrapped} dumped positions outside [0, L) were wrapped");

    // Outflow: every particle counted at the outlet was inserted and is gone or lingering.
    let log = std::fs::read_to_string(dir.join("log.liggghts")).unwrap();
    let inserted: usize = log
        .lines()
        .find_map(|l| {
            l.split("inserted ")
                .nth(1)?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .unwrap();
    assert_eq!(inserted, 300);
    let outflow = std::fs::read_to_string(dir.join("outflow.txt")).unwrap();
    let rows: Vec<(u64, f64)> = outflow
        .lines()
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            (w[0].parse().unwrap(), w[1].parse().unwrap())
        })
        .collect();
    let out_ids: HashSet<u64> = rows.iter().map(|r| r.0).collect();
    assert_eq!(out_ids.len(), rows.len(), "an id left twice");
    let last = frames.last().unwrap();
    let present_not_out = last.rows.iter().filter(|r| !out_ids.contains(&r.0)).count();
    assert_eq!(rows.len(), inserted - present_not_out);
    assert!(!rows.is_empty());
    // Exit records: one per outflow row whose particle appeared in a frame, material from
    // the dumps; outlet counts per sample add up to the same per material.
    let mut type_of: HashMap<u64, u32> = HashMap::new();
    for f in &frames {
        for r in &f.rows {
            type_of.entry(r.0).or_insert(r.1);
        }
    }
    let known: Vec<(u64, f64)> = rows
        .iter()
        .copied()
        .filter(|r| type_of.contains_key(&r.0))
        .collect();
    assert_eq!(ds.exits.len(), known.len());
    assert_eq!(ds.campaigns[0].n_exits as usize, known.len());
    for m in 1..=2u32 {
        let n_rows = known.iter().filter(|r| type_of[&r.0] == m).count();
        let n_exits = ds.exits.iter().filter(|e| e.material == m).count();
        let n_samples: u32 = ds
            .samples
            .iter()
            .map(|s| s.outlet.unwrap().count[(m - 1) as usize])
            .sum();
        assert_eq!(n_exits, n_rows);
        assert_eq!(n_samples as usize, n_rows);
    }
    assert!(ds
        .exits
        .iter()
        .all(|e| e.exit_s >= e.entry_s && e.exit_s <= 0.5));
    let prov = &ds.campaigns[0].provenance;
    assert_eq!(prov.engine, "LIGGGHTS-PUBLIC");
    assert_eq!(prov.dt_s, 5e-5);
    assert_eq!(prov.seed, Some(32452867));
    assert_eq!(
        prov.n_particles as usize,
        frames.iter().map(|f| f.rows.len()).max().unwrap()
    );
    // The outlet-stream measures run on the real data.
    let rtd = dem::ingest::rtd_per_segment(&ds);
    assert_eq!(rtd.len(), 2);
    assert_eq!(
        rtd.iter().map(|r| r.n_exits).sum::<u64>() as usize,
        known.len()
    );
    assert!(dem::ingest::outlet_stream_rsd(&ds, 0.05).is_ok());
}

/// Flat cell of a position on the 4x8x8 periodic-section mesh, by hand: x wrapped modulo
/// 0.04 m, 1 cm cells.
fn cell_4x8x8(x: [f64; 3]) -> Option<usize> {
    let xr = x[0].rem_euclid(0.04);
    let ix = ((xr / 0.01).floor() as usize).min(3);
    let (fy, fz) = ((x[1] + 0.04) / 0.01, (x[2] + 0.04) / 0.01);
    if !(0.0..8.0).contains(&fy) || !(0.0..8.0).contains(&fz) {
        return None;
    }
    Some((ix * 8 + fy as usize) * 8 + fz as usize)
}

#[test]
// The hand count indexes samples, cells and materials side by side.
#[allow(clippy::needless_range_loop)]
fn tiny_deck_with_fine_frames_averages_and_counts_transport() {
    let Some(liggghts) = find_on_path("liggghts") else {
        if std::env::var("DEROM_REQUIRE_LIGGGHTS").as_deref() == Ok("1") {
            panic!("liggghts is not on PATH and DEROM_REQUIRE_LIGGGHTS=1");
        }
        eprintln!("dem_e2e: liggghts not on PATH, test skipped");
        return;
    };
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dem");
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    // The deck with frames every 400 steps (0.02 s): five per 0.1 s sample window.
    let deck = std::fs::read_to_string(data.join("tiny.in")).unwrap();
    let fine = deck.replace(
        "dump dframes all custom 2000 ",
        "dump dframes all custom 400 ",
    );
    assert_ne!(fine, deck, "the deck's frame dump line changed");
    std::fs::write(dir.join("tiny.in"), fine).unwrap();
    std::fs::copy(data.join("outlet.stl"), dir.join("outlet.stl")).unwrap();
    let out = Command::new(&liggghts)
        .args(["-in", "tiny.in", "-log", "log.liggghts"])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "liggghts failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::write(
        dir.join("s.toml"),
        "t_end_s = 0.5\n[[step]]\nt_s = 0.0\nrpm = 0.0\n[[step]]\nt_s = 0.2\nrpm = 30.0\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("m.toml"),
        "name = \"fine\"\ngeometry = \"periodic-section\"\ndeck = \"tests/data/dem/tiny.in\"\n\
         deck_sha256 = \"unknown\"\nschedule = \"s.toml\"\ndt_s = 5e-5\ndump = \"frame_*.dump\"\n\
         log = \"log.liggghts\"\noutflow = \"outflow.txt\"\nwall_time_s = 1.0\n\
         engine_version = \"LIGGGHTS-PUBLIC 3.8.0\"\ncommand = \"liggghts -in tiny.in\"\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_derom"))
        .args([
            "dem",
            "ingest",
            "m.toml",
            "-o",
            "fine.drds",
            "--mesh",
            "4x8x8",
        ])
        .current_dir(dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stderr}");
    assert!(out.status.success(), "derom dem ingest failed: {stderr}");
    assert!(stderr.contains("not sharing a face"), "{stderr}");
    let ds = dem::Dataset::read(&dir.join("fine.drds")).unwrap();

    let mut frames: Vec<RawFrame> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            let n = p.file_name()?.to_str()?.to_string();
            (n.starts_with("frame_") && n.ends_with(".dump")).then(|| read_raw(&p))
        })
        .collect();
    frames.sort_by_key(|f| f.timestep);
    assert_eq!(frames.len(), 26);
    // Windows (k·0.1 − 0.1, k·0.1]: frame 0 alone, then five frames each.
    let window = |ts: u64| ts.div_ceil(2000);
    assert_eq!(ds.n_samples(), 6);
    let av = ds.averaging.as_ref().unwrap();
    assert_eq!(av.frames_per_sample, [1, 5, 5, 5, 5, 5]);
    let tr = ds.transport.as_ref().unwrap();
    let nc = ds.n_cells();
    let cells_of = |f: &RawFrame| -> HashMap<u64, Option<usize>> {
        f.rows.iter().map(|r| (r.0, cell_4x8x8(r.2))).collect()
    };
    for s in 0..ds.n_samples() {
        let in_window: Vec<usize> = (0..frames.len())
            .filter(|&i| window(frames[i].timestep) == s as u64)
            .collect();
        // Mean counts over the window's frames, by hand.
        let mut mean = vec![[0.0f64; 2]; nc];
        for &i in &in_window {
            for r in &frames[i].rows {
                mean[cell_4x8x8(r.2).unwrap()][(r.1 - 1) as usize] += 1.0;
            }
        }
        for c in 0..nc {
            for m in 0..2 {
                let want = mean[c][m] / in_window.len() as f64;
                assert!(
                    (ds.mean_count(s, c)[m] - want).abs() < 1e-5,
                    "sample {s} cell {c}"
                );
            }
        }
        // Transport of the intervals ending in the window, by hand.
        let (mut stay, mut exits, mut entries, mut src) = (
            vec![0u32; nc],
            vec![0u32; nc],
            vec![0u32; nc],
            vec![0u32; nc],
        );
        let mut moves: HashMap<(usize, usize), u32> = HashMap::new();
        let mut intervals = 0u32;
        for &i in in_window.iter().filter(|&&i| i > 0) {
            intervals += 1;
            let (a, b) = (cells_of(&frames[i - 1]), cells_of(&frames[i]));
            let mut start = vec![0u32; nc];
            for (id, ca) in &a {
                let p = ca.unwrap();
                start[p] += 1;
                match b.get(id) {
                    None | Some(None) => exits[p] += 1,
                    Some(Some(q)) if *q == p => stay[p] += 1,
                    Some(Some(q)) => *moves.entry((p, *q)).or_default() += 1,
                }
            }
            let new_ids: HashSet<&u64> = b.keys().filter(|id| !a.contains_key(id)).collect();
            for id in &new_ids {
                entries[b[*id].unwrap()] += 1;
            }
            for p in 0..nc {
                src[p] += start[p];
            }
        }
        let t = &tr[s];
        assert_eq!(t.intervals, intervals, "sample {s}");
        assert!((t.duration_s - 0.02 * f64::from(intervals)).abs() < 1e-9);
        assert_eq!(t.stay, stay, "stays of sample {s}");
        assert_eq!(t.exits, exits, "exits of sample {s}");
        assert_eq!(t.entries, entries, "entries of sample {s}");
        let got: HashMap<(usize, usize), u32> = t
            .moves
            .iter()
            .map(|m| ((m.from as usize, m.to as usize), m.count))
            .collect();
        assert_eq!(got, moves, "moves of sample {s}");
        let mut out = vec![0u32; nc];
        for ((p, _), n) in &moves {
            out[*p] += n;
        }
        // Every particle accounted for: stay + moves out + exits = start counts.
        for p in 0..nc {
            assert_eq!(stay[p] + out[p] + exits[p], src[p]);
            if intervals > 0 {
                let want = f64::from(src[p]) / f64::from(intervals);
                assert!((f64::from(t.source[p]) - want).abs() < 1e-5 * (1.0 + want));
            }
        }
        for m in &t.moves {
            let k = t.rate_per_s(m).unwrap();
            assert!(k.is_finite() && k > 0.0, "rate {k}");
        }
        for p in 0..nc {
            if let Some(k) = t.exit_rate_per_s(p) {
                assert!(k.is_finite() && k >= 0.0);
            }
        }
        // Standard errors are finite where a cell holds particles.
        for c in 0..nc {
            let n: f64 = ds.mean_count(s, c).iter().sum();
            assert_eq!(ds.se_mean_u(s, c).is_some(), n > 0.0);
            if let Some(se) = ds.se_mean_u(s, c) {
                assert!(se.iter().all(|x| x.is_finite() && *x >= 0.0));
            }
        }
    }
    let sum = ds.transport_summary().unwrap();
    assert!(sum.moves > 0 && sum.exits > 0);
    eprintln!(
        "dem_e2e fine frames: {} moves, {} between cells not sharing a face ({:.2} %), \
         {} stays, {} exits, {} entries",
        sum.moves,
        sum.non_neighbour,
        100.0 * sum.non_neighbour_share().unwrap_or(0.0),
        sum.stays,
        sum.exits,
        sum.entries
    );

    // `derom info` on it, and its one-line error on a file that is not derom's.
    let out = Command::new(env!("CARGO_BIN_EXE_derom"))
        .args(["info", "fine.drds"])
        .current_dir(dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("format version 4"), "{stdout}");
    assert!(stdout.contains("stays by length: recorded"), "{stdout}");
    assert!(
        stdout.contains("frames averaged per sample: 1–5"),
        "{stdout}"
    );
    assert!(stdout.contains("transport counts: present"), "{stdout}");
    assert!(
        stdout.contains("| fine | 30.00 | 0.00 | 0.4 | n/a |"),
        "{stdout}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_derom"))
        .args(["info", "s.toml"])
        .current_dir(dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr.contains("s.toml") && stderr.trim().lines().count() == 1,
        "{stderr}"
    );
}
