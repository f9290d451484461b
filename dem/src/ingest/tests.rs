use super::*;
use crate::outflow::read_outflow;

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/dem")
}

struct Tmp(PathBuf);
impl Drop for Tmp {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn tmp(name: &str) -> Tmp {
    let d = std::env::temp_dir().join(format!("rom-ingest-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Tmp(d)
}

const SCHEDULE: &str =
    "t_end_s = 0.45\n[[step]]\nt_s = 0.1\nrpm = 0.0\n[[step]]\nt_s = 0.2\nrpm = 30.0\n";

fn manifest(dir: &Path, extra: &str) -> PathBuf {
    let d = data_dir();
    let text = format!(
        "name = \"tiny\"\ngeometry = \"periodic-section\"\ndeck = \"{}/tiny.in\"\n\
             deck_sha256 = \"00\"\nschedule = \"s.toml\"\ndt_s = 5e-5\n\
             dump = \"{}/frame_*.dump\"\nlog = \"{}/log.liggghts\"\n\
             outflow = \"{}/outflow.txt\"\nwall_time_s = 1.0\nseed = 3\n\
             engine_version = \"LIGGGHTS-PUBLIC 3.8.0\"\ncommand = \"liggghts -in tiny.in\"\n\
             notes = \"test\"\n{extra}\n[parameters]\nradius_1_m = 0.002\n",
        d.display(),
        d.display(),
        d.display(),
        d.display()
    );
    std::fs::write(dir.join("s.toml"), SCHEDULE).unwrap();
    let p = dir.join("m.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn manifest_refuses_unknown_and_bad_keys() {
    let t = tmp("keys");
    let p = manifest(&t.0, "colour = 1");
    let e = Manifest::read(&p).unwrap_err().to_string();
    assert!(e.contains("colour") && e.contains("line 15"), "{e}");
    assert!(!e.contains('\n'), "{e}");
    let text = std::fs::read_to_string(manifest(&t.0, "")).unwrap();
    let m = Manifest::from_toml(&text, Path::new("m.toml")).unwrap();
    assert_eq!(m.seed, Some(3));
    assert_eq!(m.parameters["radius_1_m"], 0.002);
    let bad = text.replace("dt_s = 5e-5", "dt_s = -1.0");
    assert!(Manifest::from_toml(&bad, Path::new("m.toml"))
        .unwrap_err()
        .to_string()
        .contains("dt_s"));
    let bad = text.replace("periodic-section", "drum");
    assert!(Manifest::from_toml(&bad, Path::new("m.toml"))
        .unwrap_err()
        .to_string()
        .contains("geometry"));
    let bad = text.replace("dt_s = 5e-5\n", "");
    assert!(Manifest::from_toml(&bad, Path::new("m.toml")).is_err());
}

#[test]
fn ingest_real_frames() {
    let t = tmp("real");
    let p = manifest(&t.0, "");
    let (ds, rep) = ingest_manifests(&[p], &IngestOptions::new("tiny")).unwrap();
    // frame_2000 (t = 0.1), frame_4000 (0.2), frame_10000 (0.5, after t_end 0.45).
    let r = &rep.campaigns[0];
    assert_eq!(r.frames_read, 3);
    assert_eq!(r.frames_kept, 2);
    assert_eq!(r.skipped_after, 1);
    assert_eq!(ds.n_samples(), 2);
    assert_eq!(ds.samples[0].t_s, 0.1);
    assert_eq!(ds.samples[1].t_s, 0.2);
    assert_eq!((ds.samples[0].rpm, ds.samples[0].prev_rpm), (0.0, 0.0));
    assert_eq!((ds.samples[1].rpm, ds.samples[1].prev_rpm), (30.0, 0.0));
    assert_eq!(ds.samples[1].t_since_change_s, 0.0);
    assert!((ds.sample_interval_s - 0.1).abs() < 1e-12);
    // Every particle binned exactly once, per material.
    for (s, file) in [(0usize, "frame_2000.dump"), (1, "frame_4000.dump")] {
        let f = DumpReader::open(&data_dir().join(file))
            .unwrap()
            .next_frame()
            .unwrap()
            .unwrap();
        let cells = ds.sample_cells(s);
        for m in 0..2u32 {
            let n = f.particles.iter().filter(|p| p.atom_type == m + 1).count() as u32;
            let got: u32 = cells.iter().map(|c| c.count[m as usize]).sum();
            assert_eq!(got, n);
        }
    }
    assert_eq!(r.bins.outside, 0);
    assert_eq!(r.max_particles, 234);
    // Outflow: 266 rows; those up to the first frame (t <= 0.1) have unknown material
    // unless the particle is still listed in that frame.
    assert_eq!(r.outflow_rows, 266);
    assert_eq!(r.outflow_unknown + r.exits, 266);
    let first = DumpReader::open(&data_dir().join("frame_2000.dump"))
        .unwrap()
        .next_frame()
        .unwrap()
        .unwrap();
    let listed: HashSet<u64> = first.particles.iter().map(|p| p.id).collect();
    let unknown = read_outflow(&data_dir().join("outflow.txt"))
        .unwrap()
        .iter()
        .filter(|o| o.time_s <= 0.1 && !listed.contains(&o.id))
        .count() as u64;
    assert_eq!(r.outflow_unknown, unknown);
    let in_samples: u32 = ds
        .samples
        .iter()
        .map(|s| s.outlet.unwrap().count.iter().sum::<u32>())
        .sum();
    assert_eq!(u64::from(in_samples), r.outflow_in_samples);
    // Known exits up to t = 0.2 are all in the two samples.
    let up_to_02 = ds.exits.iter().filter(|e| e.exit_s <= 0.2).count() as u64;
    assert_eq!(r.outflow_in_samples, up_to_02);
    assert!(ds
        .exits
        .iter()
        .all(|e| e.entry_s == 0.1 || e.entry_s == 0.2));
    assert_eq!(ds.campaigns[0].provenance.n_particles, 234);
    assert_eq!(ds.campaigns[0].provenance.seed, Some(3));
    assert_eq!(ds.campaigns[0].provenance.schedule.len(), 2);
    // The recorded hash "00" does not match the deck: a warning, not an error.
    assert!(
        rep.warnings.iter().any(|w| w.contains("SHA-256")),
        "{:?}",
        rep.warnings
    );
    // Round trip through the file format.
    let out = t.0.join("tiny.drds");
    ds.write(&out).unwrap();
    assert_eq!(Dataset::read(&out).unwrap(), ds);
    // RTD and outlet stream over the one constant-rpm segment with exits.
    let rtd = rtd_per_segment(&ds);
    assert_eq!(rtd.len(), 2);
    assert!(rtd
        .iter()
        .all(|r| r.mean_residence_s.is_none_or(|m| m >= 0.0)));
    let w = outlet_windows(&ds, 0.05).unwrap();
    assert_eq!(w.len(), 2);
    assert!(outlet_stream_rsd(&ds, 0.05).is_ok());
    assert!(outlet_windows(&ds, 0.0).is_err());
}

#[test]
fn real_frames_account_for_every_particle() {
    // One frame per 0.1 s window, as v1: samples are the frames, counts integers;
    // the interval frame_2000 -> frame_4000 ends in the second sample's window.
    let t = tmp("acct");
    let p = manifest(&t.0, "");
    let (ds, rep) = ingest_manifests(&[p], &IngestOptions::new("tiny")).unwrap();
    let av = ds.averaging.as_ref().unwrap();
    assert_eq!(av.frames_per_sample, [1, 1]);
    for (m, c) in av.mean_count.iter().zip(&ds.cells) {
        assert_eq!(*m, c.count.map(|n| n as f32));
    }
    let tr = ds.transport.as_ref().unwrap();
    assert_eq!((tr[0].intervals, tr[0].duration_s), (0, 0.0));
    assert_eq!(tr[1].intervals, 1);
    assert!((tr[1].duration_s - 0.1).abs() < 1e-12);
    let read = |f: &str| {
        DumpReader::open(&data_dir().join(f))
            .unwrap()
            .next_frame()
            .unwrap()
            .unwrap()
    };
    let (a, b) = (read("frame_2000.dump"), read("frame_4000.dump"));
    let start = binning::bin_frame(&ds.mesh, &a.particles).cells;
    let t1 = &tr[1];
    let mut out = vec![0u32; ds.n_cells()];
    for m in &t1.moves {
        out[m.from as usize] += m.count;
    }
    for (c, s) in start.iter().enumerate() {
        assert_eq!(t1.stay[c] + out[c] + t1.exits[c], s.total(), "cell {c}");
        assert_eq!(t1.source[c], s.total() as f32);
    }
    // Entries are the ids new in frame_4000 (all in the mesh: none outside).
    let old: HashSet<u64> = a.particles.iter().map(|p| p.id).collect();
    let new = b.particles.iter().filter(|p| !old.contains(&p.id)).count() as u32;
    assert_eq!(t1.entries.iter().sum::<u32>(), new);
    let gone = a.particles.len() - (b.particles.len() - new as usize);
    assert_eq!(t1.exits.iter().sum::<u32>() as usize, gone);
    assert_eq!(rep.campaigns[0].transport.vanished as usize, gone);
    assert_eq!(rep.campaigns[0].transport.left_mesh, 0);
    for m in &t1.moves {
        let k = t1.rate_per_s(m).unwrap();
        assert!(k.is_finite() && k > 0.0);
    }
    let sum = ds.transport_summary().unwrap();
    assert_eq!(sum.moves, rep.campaigns[0].moves[0]);
    assert_eq!(sum.non_neighbour, rep.campaigns[0].moves[1]);
    assert!(sum.moves > 0);
}

#[test]
fn frames_in_a_window_are_averaged() {
    // dt = 1e-3 s; frames at 0.05 and 0.1 s share the window (0, 0.1], 0.15 and 0.2
    // the window (0.1, 0.2]. One particle moves between two full-blender cells.
    let t = tmp("avg");
    let d = &t.0;
    let frame = |ts: u64, rows: &[(u64, u32, f64, f64)]| {
        let mut s = format!(
            "ITEM: TIMESTEP\n{ts}\nITEM: NUMBER OF ATOMS\n{}\nITEM: BOX BOUNDS ff ff ff\n\
                 0 0.33\n-0.05 0.05\n-0.05 0.05\nITEM: ATOMS id type x y z vx vy vz radius\n",
            rows.len()
        );
        for (id, ty, x, vx) in rows {
            s.push_str(&format!("{id} {ty} {x} 0 -0.04 {vx} 0 0 0.002\n"));
        }
        std::fs::write(d.join(format!("d_{ts:04}.dump")), s).unwrap();
    };
    frame(50, &[(1, 1, 0.01, 1.0), (2, 2, 0.01, 3.0)]);
    frame(
        100,
        &[(1, 1, 0.01, 2.0), (2, 2, 0.01, 4.0), (3, 1, 0.01, 6.0)],
    );
    frame(
        150,
        &[(1, 1, 0.01, 1.0), (2, 2, 0.07, 1.0), (3, 1, 0.01, 1.0)],
    );
    frame(200, &[(2, 2, 0.07, 1.0), (3, 1, 0.01, 1.0)]);
    std::fs::write(
        d.join("s.toml"),
        "t_end_s = 0.2\n[[step]]\nt_s = 0.0\nrpm = 60.0\n",
    )
    .unwrap();
    std::fs::write(
        d.join("m.toml"),
        "name = \"avg\"\ngeometry = \"full-blender\"\ndeck = \"x.in\"\n\
             deck_sha256 = \"0\"\nschedule = \"s.toml\"\ndt_s = 1e-3\ndump = \"d_*.dump\"\n\
             log = \"log\"\nwall_time_s = 2.0\n\
             engine_version = \"LIGGGHTS-PUBLIC 3.8.0\"\ncommand = \"c\"\n",
    )
    .unwrap();
    let (ds, rep) = ingest_manifests(&[d.join("m.toml")], &IngestOptions::new("a")).unwrap();
    assert_eq!(ds.n_samples(), 2);
    assert_eq!(rep.campaigns[0].frames_kept, 4);
    assert_eq!(rep.campaigns[0].max_frames_per_sample, 2);
    assert_eq!(ds.samples[0].t_s, 0.1);
    assert_eq!(ds.averaging.as_ref().unwrap().frames_per_sample, [2, 2]);
    // Sample 0, cell of x = 0.01: u_x over five particle-frames {1, 3, 2, 4, 6}:
    // mean 3.2, population variance 13.2 − 3.2² = 2.96; mean counts (1.5, 1).
    let c0 = ds.mesh.locate([0.01, 0.0, -0.04]).unwrap();
    let c1 = ds.mesh.locate([0.07, 0.0, -0.04]).unwrap();
    let cell = ds.sample_cells(0)[c0];
    assert!((f64::from(cell.mean_u[0]) - 3.2).abs() < 1e-6);
    assert!((f64::from(cell.var_u[0]) - 2.96).abs() < 1e-6);
    assert_eq!(ds.mean_count(0, c0), [1.5, 1.0]);
    assert_eq!(cell.count, [2, 1]);
    // Transport: (0.05 -> 0.1) one entry; in window 2, (0.1 -> 0.15) particle 2 moves
    // c0 -> c1, (0.15 -> 0.2) particle 1 vanishes. Sources: 3 and 2 in c0, 0 and 1 in c1.
    let tr = ds.transport.as_ref().unwrap();
    assert_eq!(tr[0].intervals, 1);
    assert_eq!(tr[0].entries[c0], 1);
    assert_eq!(tr[0].stay[c0], 2);
    let t2 = &tr[1];
    assert_eq!(t2.intervals, 2);
    assert!((t2.duration_s - 0.1).abs() < 1e-12);
    assert_eq!(t2.source[c0], 2.5);
    assert_eq!(t2.source[c1], 0.5);
    assert_eq!(t2.moves.len(), 1);
    assert_eq!((t2.moves[0].from, t2.moves[0].to), (c0 as u32, c1 as u32));
    assert_eq!((t2.stay[c0], t2.stay[c1], t2.exits[c0]), (3, 1, 1));
    // k = 1 / (0.1 s · 2.5) = 4 /s; exits 1 / (0.1 · 2.5) = 4 /s.
    assert!((t2.rate_per_s(&t2.moves[0]).unwrap() - 4.0).abs() < 1e-9);
    assert!((t2.exit_rate_per_s(c0).unwrap() - 4.0).abs() < 1e-9);
    assert_eq!(ds.mesh.face_neighbours(c0, c1), c1 == c0 + 36);
    // The file keeps it all.
    let out = d.join("a.drds");
    ds.write(&out).unwrap();
    assert_eq!(Dataset::read(&out).unwrap(), ds);
    // A bad interval is an error.
    let mut o = IngestOptions::new("a");
    o.sample_interval_s = 0.0;
    assert!(ingest_manifests(&[d.join("m.toml")], &o).is_err());
}

#[test]
fn two_campaigns_and_geometry_mismatch() {
    let t = tmp("two");
    let p1 = manifest(&t.0, "");
    let text = std::fs::read_to_string(&p1).unwrap();
    let p2 = t.0.join("m2.toml");
    std::fs::write(&p2, text.replace("\"tiny\"", "\"tiny2\"")).unwrap();
    let (ds, rep) = ingest_manifests(&[p1.clone(), p2.clone()], &IngestOptions::new("x")).unwrap();
    assert_eq!(ds.campaigns.len(), 2);
    assert_eq!(rep.campaigns.len(), 2);
    assert_eq!(ds.n_samples(), 4);
    assert_eq!(ds.samples[2].campaign, 1);
    assert_eq!(
        ds.exits.len() as u64,
        ds.campaigns.iter().map(|c| c.n_exits).sum::<u64>()
    );
    let e = ingest_manifests(&[p1.clone(), p1.clone()], &IngestOptions::new("x"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("used twice"), "{e}");
    let p3 = t.0.join("m3.toml");
    std::fs::write(
        &p3,
        text.replace("periodic-section", "full-blender")
            .replace("\"tiny\"", "\"t3\""),
    )
    .unwrap();
    let e = ingest_manifests(&[p1, p3], &IngestOptions::new("x"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("one geometry"), "{e}");
}

#[test]
fn wrong_time_step_leaves_no_frame_and_is_an_error() {
    let t = tmp("dt");
    let p = manifest(&t.0, "");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, text.replace("dt_s = 5e-5", "dt_s = 1.0")).unwrap();
    let e = ingest_manifests(&[p], &IngestOptions::new("x"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("none of the 3 frames") && e.contains("dt_s"),
        "{e}"
    );
}

fn write_frame(dir: &Path, ts: u64, atoms: &[(u64, u32)]) {
    let mut t = format!(
        "ITEM: TIMESTEP\n{ts}\nITEM: NUMBER OF ATOMS\n{}\nITEM: BOX BOUNDS ff ff ff\n\
             0 0.33\n-0.05 0.05\n-0.05 0.05\nITEM: ATOMS id type x y z vx vy vz radius\n",
        atoms.len()
    );
    for (id, ty) in atoms {
        t.push_str(&format!("{id} {ty} 0.1 0 -0.04 0.1 0 0 0.002\n"));
    }
    std::fs::write(dir.join(format!("d_{ts}.dump")), t).unwrap();
}

#[test]
fn outflow_bookkeeping_full_blender() {
    let t = tmp("fb");
    let d = &t.0;
    // dt = 1e-3 s: frames at 0.1, 0.2, 0.3 s.
    write_frame(d, 100, &[(1, 1), (2, 2), (3, 1)]);
    // 2 was counted at 0.2 but is still listed; 5 left at 0.19, first listed here.
    write_frame(d, 200, &[(2, 2), (3, 1), (5, 1), (6, 2)]);
    write_frame(d, 300, &[(3, 1), (6, 2)]);
    std::fs::write(
        d.join("out.txt"),
        "# ID time  diameter x y z u v w  (ex ey ez, color)\n\
             1  0.15  0.004 0.33 0 0 0.1 0 0\n\
             4  0.16  0.004 0.33 0 0 0.1 0 0\n\
             5  0.19  0.004 0.33 0 0 0.1 0 0\n\
             2  0.2  0.004 0.33 0 0 0.1 0 0\n\
             3  0.35  0.004 0.33 0 0 0.1 0 0\n",
    )
    .unwrap();
    std::fs::write(
        d.join("s.toml"),
        "t_end_s = 0.4\n[[step]]\nt_s = 0.0\nrpm = 60.0\n",
    )
    .unwrap();
    let m = fb_manifest(d, "[feed]\nrate_per_s = 250.0\nmaterial1_fraction = 0.5\n");
    let (ds, rep) = ingest_manifests(&[m], &IngestOptions::new("fb")).unwrap();
    assert_eq!((ds.mesh.nx, ds.mesh.ny, ds.mesh.nz), (6, 6, 6));
    let outlet: Vec<[u32; 2]> = ds.samples.iter().map(|s| s.outlet.unwrap().count).collect();
    assert_eq!(outlet, [[0, 0], [2, 1], [0, 0]]);
    let r = &rep.campaigns[0];
    assert_eq!(r.outflow_rows, 5);
    assert_eq!(r.outflow_unknown, 1);
    assert_eq!(r.outflow_in_samples, 3);
    assert_eq!(r.exits_clamped, 1);
    assert_eq!(r.max_particles, 4);
    let ex: Vec<(f64, f64, u32)> = ds
        .exits
        .iter()
        .map(|e| (e.entry_s, e.exit_s, e.material))
        .collect();
    assert_eq!(
        ex,
        [(0.1, 0.15, 1), (0.2, 0.2, 1), (0.1, 0.2, 2), (0.1, 0.35, 1)]
    );
    // Exit ages over [0.15, 0.3] (exits at 0.15, 0.2, 0.2: ages 0.05, 0, 0.1 s).
    let la = ds.level_ages(0, 0.0, 0.3, 0.15).unwrap();
    assert_eq!((la.all.n, la.all.max_s), (3, 0.1));
    assert!((la.all.mean_s - 0.05).abs() < 1e-12 && (la.share_within - 1.0).abs() < 1e-12);
    // An rpm change at 0.12 s: only the exit of age 0 is younger than A = 0.03 s.
    let la = ds.level_ages(0, 0.12, 0.3, 0.15).unwrap();
    assert!((la.limit_s - 0.03).abs() < 1e-12 && (la.share_within - 1.0 / 3.0).abs() < 1e-12);
    assert_eq!(la.within.unwrap().n, 1);
    assert!(ds.level_ages(0, 0.0, 0.5, 0.1).is_none());
    // Particle 2 lingering in frame 0.2 is binned there, and is not a new particle.
    assert_eq!(ds.sample_cells(1).iter().map(|c| c.total()).sum::<u32>(), 4);
    assert_eq!(ds.campaigns[0].feed.as_ref().unwrap().rate_per_s, 250.0);
    // One segment, span (0.0, 0.3]: exits of 1, 5 and 2 (0.05, 0 and 0.1 s).
    let rtd = rtd_per_segment(&ds);
    assert_eq!(rtd.len(), 1);
    assert_eq!(rtd[0].n_exits, 3);
    assert!((rtd[0].mean_residence_s.unwrap() - 0.05).abs() < 1e-12);
    assert!((rtd[0].mean_residence_by_material_s[0].unwrap() - 0.025).abs() < 1e-12);
    // Outlet windows of 0.1 s over (0.1, 0.3]: [2, 1] then nothing.
    let w = outlet_windows(&ds, 0.1).unwrap();
    assert_eq!(
        w.iter().map(|w| w.count).collect::<Vec<_>>(),
        [[2, 1], [0, 0]]
    );
    assert!(outlet_stream_rsd(&ds, 0.1).unwrap()[0].rsd.is_none());
}

#[test]
fn window_rsd_closed_form() {
    let w = |c: [u64; 2]| OutletWindow {
        campaign: 0,
        t_start_s: 0.0,
        t_end_s: 1.0,
        count: c,
    };
    // Fractions 0.25, 0.75 (and an empty window, ignored): mean 0.5, σ = sqrt(0.125).
    let r = stream_rsd_of(&[w([1, 3]), w([3, 1]), w([0, 0])]).unwrap();
    assert!((r - 0.125f64.sqrt() / 0.5).abs() < 1e-12);
    assert!(stream_rsd_of(&[w([1, 1])]).is_none());
}

#[test]
fn segment_span_outside_the_samples_is_nan() {
    let ds = crate::synthetic::dataset(&crate::synthetic::SyntheticSpec::default());
    let n = ds.n_samples();
    let (a, b) = segment_span(&ds, n, n + 1);
    assert!(a.is_nan() && b.is_nan());
    let (a, b) = segment_span(&ds, 1, n + 5);
    assert_eq!(a, ds.samples[0].t_s);
    assert!(b.is_nan());
    assert_eq!(
        segment_span(&ds, 1, 3),
        (ds.samples[0].t_s, ds.samples[2].t_s)
    );
}

/// Writes a full-blender campaign of `frames` (timestep, atoms) and `outflow` rows
/// (id, time) into `d` with the schedule ending at `t_end_s`; returns the manifest.
fn fb_campaign(
    d: &Path,
    frames: &[(u64, &[(u64, u32)])],
    outflow: &[(u64, f64)],
    t_end_s: f64,
) -> PathBuf {
    std::fs::create_dir_all(d).unwrap();
    for (ts, atoms) in frames {
        write_frame(d, *ts, atoms);
    }
    let mut out = String::from("# ID time  diameter x y z u v w  (ex ey ez, color)\n");
    for (id, t) in outflow {
        out.push_str(&format!("{id}  {t}  0.004 0.33 0 0 0.1 0 0\n"));
    }
    std::fs::write(d.join("out.txt"), out).unwrap();
    std::fs::write(
        d.join("s.toml"),
        format!("t_end_s = {t_end_s:?}\n[[step]]\nt_s = 0.0\nrpm = 60.0\n"),
    )
    .unwrap();
    fb_manifest(d, "")
}

/// The manifest `m.toml` of a full-blender campaign in `d` (frames `d_*.dump`, outflow
/// `out.txt`, schedule `s.toml`, dt 1 ms), with `extra` appended.
fn fb_manifest(d: &Path, extra: &str) -> PathBuf {
    std::fs::write(
        d.join("m.toml"),
        format!(
            "name = \"fb\"\ngeometry = \"full-blender\"\ndeck = \"x.in\"\n\
             deck_sha256 = \"0\"\nschedule = \"s.toml\"\ndt_s = 1e-3\ndump = \"d_*.dump\"\n\
             log = \"log\"\noutflow = \"out.txt\"\nwall_time_s = 2.0\n\
             engine_version = \"LIGGGHTS-PUBLIC 3.8.0\"\ncommand = \"c\"\n{extra}"
        ),
    )
    .unwrap();
    d.join("m.toml")
}

#[test]
fn a_campaign_ingested_in_two_parts_keeps_the_exit_records_of_one_ingest() {
    let t = tmp("parts");
    // Frames every 0.1 s; the parts meet at the frame at 0.3 s (a restart), which both
    // hold. 1 and 2 are in the bed from the start; 2 leaves in part 1; 1, 4 and 5 leave in
    // part 2 (1 and 4 entered in part 1); 3 left at 0.29 and is still listed at 0.3.
    let frames: [(u64, &[(u64, u32)]); 6] = [
        (100, &[(1, 1), (2, 2)]),
        (200, &[(1, 1), (2, 2), (3, 1), (4, 2)]),
        (300, &[(1, 1), (3, 1), (4, 2)]),
        (400, &[(1, 1), (4, 2), (5, 1)]),
        (500, &[(5, 1), (6, 2)]),
        (600, &[(6, 2)]),
    ];
    let outflow = [(2, 0.25), (3, 0.29), (1, 0.42), (4, 0.45), (5, 0.55)];
    let whole = fb_campaign(&t.0.join("whole"), &frames, &outflow, 0.6);
    let (ds, rep) = ingest_manifests(&[whole], &IngestOptions::new("w")).unwrap();
    let p1 = fb_campaign(&t.0.join("p1"), &frames[..3], &outflow[..2], 0.3);
    let (d1, r1) = ingest_manifests(&[p1], &IngestOptions::new("p1")).unwrap();
    let bed = &r1.campaigns[0].bed_at_end;
    let ids: Vec<u64> = bed.iter().map(|b| b.id).collect();
    assert_eq!(ids, [1, 4], "3 has left though still listed");
    // The bed survives a round trip through its file, bit for bit.
    let f = t.0.join("bed.txt");
    write_bed(&f, bed).unwrap();
    assert_eq!(&read_bed(&f).unwrap(), bed);
    let p2 = fb_campaign(&t.0.join("p2"), &frames[2..], &outflow[2..], 0.6);
    let o2 = IngestOptions {
        initial_bed: Some(read_bed(&f).unwrap()),
        ..IngestOptions::new("p2")
    };
    let (d2, _) = ingest_manifests(std::slice::from_ref(&p2), &o2).unwrap();
    let key = |d: &Dataset| -> Vec<(u64, u64, u32)> {
        let mut v: Vec<_> = d
            .exits
            .iter()
            .map(|e| (e.entry_s.to_bits(), e.exit_s.to_bits(), e.material))
            .collect();
        v.sort_unstable();
        v
    };
    let mut joined = key(&d1);
    joined.extend(key(&d2));
    joined.sort_unstable();
    assert_eq!(joined, key(&ds));
    assert_eq!(rep.campaigns[0].exits, 5);
    // Without the bed, the part's particles 1 and 4 would enter at its first frame.
    let (d2_blind, _) = ingest_manifests(&[p2], &IngestOptions::new("p2")).unwrap();
    assert_ne!(key(&d2_blind), key(&d2));
    // A starting bed belongs to one campaign.
    let two = IngestOptions {
        initial_bed: Some(Vec::new()),
        ..IngestOptions::new("x")
    };
    let m = fb_campaign(&t.0.join("q"), &frames, &outflow, 0.6);
    let e = ingest_manifests(&[m.clone(), m], &two)
        .unwrap_err()
        .to_string();
    assert!(e.contains("one campaign part"), "{e}");
}

#[test]
fn a_malformed_bed_file_is_an_error_naming_its_line() {
    let t = tmp("badbed");
    for (text, what) in [
        ("# id type entry_s\n1 1 0.5\n2 x 0.5\n", "line 3"),
        ("5 1\n", "line 1"),
        ("5 1 inf\n", "not finite"),
        ("5 1 0.1 7\n", "line 1"),
    ] {
        let f = t.0.join("bed.txt");
        std::fs::write(&f, text).unwrap();
        let e = read_bed(&f).unwrap_err().to_string();
        assert!(e.contains(what), "{text:?}: {e}");
    }
    assert!(read_bed(&t.0.join("missing.txt")).is_err());
}
