//! Three real consecutive frames of the DEM-v2 full-blender campaign (tests/data/dem/full-v2,
//! 0.02 s apart): every particle is accounted for between frames, and the transport rates
//! are finite and non-negative; every stay that ends is counted once.

use std::path::{Path, PathBuf};

use dem::binning::{bin_frame, full_blender_mesh};
use dem::dump::DumpReader;
use dem::transport::{FrameCells, WindowTransport};

fn frames() -> Vec<dem::dump::Frame> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/dem/full-v2");
    [
        "full_1250000.dump",
        "full_1250250.dump",
        "full_1250500.dump",
    ]
    .iter()
    .map(|f| {
        let p: PathBuf = dir.join(f);
        DumpReader::open(&p).unwrap().next_frame().unwrap().unwrap()
    })
    .collect()
}

#[test]
fn every_particle_is_accounted_for_between_real_frames() {
    let mesh = full_blender_mesh([6, 6, 6]);
    let fr = frames();
    assert!(
        fr.iter().all(|f| f.particles.len() > 500),
        "{:?}",
        fr.iter().map(|f| f.particles.len()).collect::<Vec<_>>()
    );
    let mut cells: Vec<FrameCells> = Vec::new();
    for f in &fr {
        let mut c = FrameCells::new(&mesh, &f.particles, Path::new("f"), f.timestep).unwrap();
        if let Some(prev) = cells.last() {
            c.carry_runs(prev);
        }
        cells.push(c);
    }
    for (k, w) in cells.windows(2).zip(fr.windows(2)).enumerate() {
        let ((a, b), (fa, fb)) = ((&w.0[0], &w.0[1]), (&w.1[0], &w.1[1]));
        let mut t = WindowTransport::new(mesh.n_cells());
        t.add_interval(a, b, 0.02);
        let s = t.finish();
        // Start: stay + moves out + exits = the binned count of every cell.
        let n0 = bin_frame(&mesh, &fa.particles);
        let n1 = bin_frame(&mesh, &fb.particles);
        for c in 0..mesh.n_cells() {
            let out: u32 = s
                .moves
                .iter()
                .filter(|m| m.from as usize == c)
                .map(|m| m.count)
                .sum();
            let inn: u32 = s
                .moves
                .iter()
                .filter(|m| m.to as usize == c)
                .map(|m| m.count)
                .sum();
            let start = n0.cells[c].total();
            let end = n1.cells[c].total();
            assert_eq!(s.stay[c] + out + s.exits[c], start, "cell {c} at the start");
            // End: stay + moves in + entries = the binned count at the end.
            assert_eq!(s.stay[c] + inn + s.entries[c], end, "cell {c} at the end");
            assert!((f64::from(s.source[c]) - f64::from(start)).abs() < 1e-6);
        }
        for m in &s.moves {
            let k = s.rate_per_s(m).unwrap();
            assert!(k.is_finite() && k > 0.0, "{m:?}: {k}");
        }
        // Every stay that ended did so by a move or an exit; the first frame's stays began
        // before it (censored), the second interval's arrivals of the first are not.
        let ended: u32 = s.stays.as_ref().unwrap().iter().map(|x| x.count).sum();
        let moved: u32 = s.moves.iter().map(|m| m.count).sum();
        assert_eq!(ended, moved + s.exits.iter().sum::<u32>());
        assert!(s.check(mesh.n_cells(), 0, Path::new("x")).is_ok());
        let censored = s
            .stays
            .as_ref()
            .unwrap()
            .iter()
            .filter(|x| x.bin == dem::dataset::CENSORED_BIN);
        if k == 0 {
            assert_eq!(censored.map(|x| x.count).sum::<u32>(), ended);
        }
        // A fed, discharging blender: particles enter and leave in 0.02 s.
        let (ent, ex): (u32, u32) = (s.entries.iter().sum(), s.exits.iter().sum());
        assert!(ent > 0 && ex > 0, "{ent} {ex}");
    }
}
