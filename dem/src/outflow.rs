//! Reader of the particle list that LIGGGHTS `fix massflow/mesh ... writeTime file F` writes.
//!
//! ```text
//! # ID time  diameter x y z u v w  (ex ey ez, color)
//! 162  0.00845  0.004 0.02 -0.004465 -0.002788 0.03685    0 -0.0737
//! ```
//! One row per particle that crossed the outlet face: id, simulated time `dt · timestep`
//! (s), diameter (m), position (m), velocity (m/s), then optional orientation and colour
//! columns, which are ignored. LIGGGHTS prints every number with `%4.4g`, so times carry four
//! significant digits: 0.01 s resolution below 100 s, 0.1 s up to 1000 s. Only MPI rank 0
//! writes the file, so a run on several ranks lists only rank 0's particles.
// Readers of outside data: no panic may be reachable from a file's content.
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic
    )
)]

use std::path::Path;

use crate::dump::Lines;
use crate::error::{DemError, Result};

/// One particle crossing the outlet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutflowRecord {
    /// LIGGGHTS atom id.
    pub id: u64,
    /// Simulated time of the crossing (s), four significant digits.
    pub time_s: f64,
    /// Particle diameter (m).
    pub diameter: f64,
    /// Position at the crossing (m).
    pub pos: [f64; 3],
    /// Velocity at the crossing (m/s).
    pub vel: [f64; 3],
}

/// Read a `massflow/mesh` `writeTime` file. Rows come back in file order (time order for a
/// one-rank run). The header line must name the `time` column; a file written without
/// `writeTime` is refused because its rows cannot be placed in time.
pub fn read_outflow(path: &Path) -> Result<Vec<OutflowRecord>> {
    read_lines(Lines::open(path)?)
}

/// [`read_outflow`] on any reader; `name` labels it in errors. Lines longer than
/// [`crate::dump::MAX_LINE_BYTES`] are refused, so memory is bounded by one line plus
/// the records read.
pub fn read_outflow_from(
    name: &Path,
    reader: Box<dyn std::io::BufRead + Send>,
) -> Result<Vec<OutflowRecord>> {
    read_lines(Lines::from_reader(name, reader))
}

fn read_lines(mut lines: Lines) -> Result<Vec<OutflowRecord>> {
    let path = lines.path().to_path_buf();
    let path = path.as_path();
    let mut out = Vec::new();
    let mut have_header = false;
    while let Some(l) = lines.next_line()? {
        let t = l.trim();
        if t.is_empty() {
            continue;
        }
        if let Some(h) = t.strip_prefix('#') {
            let words: Vec<String> = h.split_whitespace().map(str::to_ascii_lowercase).collect();
            if words.first().map(String::as_str) == Some("id") {
                if words.get(1).map(String::as_str) != Some("time") {
                    return Err(lines.err(
                        "header lacks the `time` column after `ID`: the fix needs `writeTime`",
                    ));
                }
                have_header = true;
            }
            continue;
        }
        if !have_header {
            return Err(lines
                .err("expected the header `# ID time diameter x y z u v w` before the first row"));
        }
        let rec = parse_row(t).map_err(|m| lines.err(m))?;
        out.push(rec);
    }
    if !have_header {
        return Err(DemError::format(
            path,
            "header",
            "no `# ID time diameter x y z u v w` header line (empty file?)",
        ));
    }
    Ok(out)
}

const COLS: [&str; 9] = ["id", "time", "diameter", "x", "y", "z", "u", "v", "w"];

fn parse_row(line: &str) -> std::result::Result<OutflowRecord, String> {
    let mut words = line.split_whitespace();
    let mut n = 0;
    let id = match words.next() {
        Some(w) => {
            n = 1;
            w.parse::<u64>()
                .map_err(|_| format!("column `id` = {w:?} is not a non-negative integer"))?
        }
        None => 0,
    };
    // Columns 1..9 by name; column 0 (`id`) is parsed above.
    let mut v = [0.0f64; 9];
    for ((x, name), w) in v.iter_mut().zip(COLS).skip(1).zip(words.by_ref()) {
        n += 1;
        *x = w
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("column `{name}` = {w:?} is not a finite number"))?;
    }
    if n < 9 {
        return Err(format!(
            "expected at least 9 columns (id time diameter x y z u v w), found {n}"
        ));
    }
    let [_, time_s, diameter, x, y, z, u, v, w] = v;
    Ok(OutflowRecord {
        id,
        time_s,
        diameter,
        pos: [x, y, z],
        vel: [u, v, w],
    })
}

#[cfg(test)]
// Parsed values are compared exactly: the text "0.04" must parse to the f64 0.04.
#[allow(clippy::float_cmp)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn data(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/dem")
            .join(name)
    }

    fn tmp_file(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("rom-outflow-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn real_outflow_file() {
        let recs = read_outflow(&data("outflow.txt")).unwrap();
        assert_eq!(recs.len(), 266);
        let r = recs[0];
        assert_eq!(r.id, 162);
        assert_eq!(r.time_s, 0.00845);
        assert_eq!(r.diameter, 0.004);
        assert_eq!(r.pos, [0.02, -0.004465, -0.002788]);
        assert_eq!(r.vel, [0.03685, 0.0, -0.0737]);
        // Time order, ids unique (count once + delete_atoms), diameters of the two types.
        assert!(recs.windows(2).all(|w| w[0].time_s <= w[1].time_s));
        let mut ids: Vec<u64> = recs.iter().map(|r| r.id).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), 266);
        assert!(recs
            .iter()
            .all(|r| r.diameter == 0.004 || r.diameter == 0.005));
        // Everything crossed the outlet plane x = 0.02 inside [-0.02, 0] x [-0.02, 0] (the
        // centre is recorded within a radius of the face).
        assert!(recs.iter().all(|r| r.pos[0] >= 0.02 && r.pos[0] < 0.025));
        assert!(recs
            .iter()
            .all(|r| r.pos[1] <= 0.0025 && r.pos[2] <= 0.0025));
        // Last crossing within the 10000 steps of 5e-5 s.
        assert!(recs[265].time_s <= 0.5);
    }

    #[test]
    fn errors_name_the_line() {
        let p = tmp_file(
            "a.txt",
            "# ID time diameter x y z u v w\n1 0.1 0.004 0 0 0 0 0\n",
        );
        let e = read_outflow(&p).unwrap_err().to_string();
        assert!(
            e.contains("line 2") && e.contains("at least 9 columns"),
            "{e}"
        );
        let p = tmp_file("b.txt", "# ID diameter x y z u v w\n1 0.004 0 0 0 0 0 0\n");
        let e = read_outflow(&p).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("writeTime"), "{e}");
        let p = tmp_file("c.txt", "1 0.1 0.004 0 0 0 0 0 0\n");
        let e = read_outflow(&p).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("header"), "{e}");
        let p = tmp_file(
            "d.txt",
            "# ID time diameter x y z u v w\n1 x 0.004 0 0 0 0 0 0\n",
        );
        let e = read_outflow(&p).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("`time`"), "{e}");
        let p = tmp_file("e.txt", "");
        assert!(read_outflow(&p).is_err());
    }

    #[test]
    fn extra_columns_are_ignored() {
        let p = tmp_file(
            "f.txt",
            "# ID time  diameter x y z u v w  (ex ey ez, color)\n7  1.5  0.004 1 2 3 4 5 6    1 0 0     3 \n",
        );
        let r = read_outflow(&p).unwrap();
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].id, 7);
        assert_eq!(r[0].time_s, 1.5);
        assert_eq!(r[0].vel, [4.0, 5.0, 6.0]);
    }
}
