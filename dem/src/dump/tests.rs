use super::*;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/dem")
        .join(name)
}

fn from_str(text: &str) -> DumpReader {
    DumpReader::from_reader(
        Path::new("mem.dump"),
        Box::new(std::io::Cursor::new(text.as_bytes().to_vec())),
    )
}

fn err_text(r: Result<Option<Frame>>) -> String {
    match r {
        Err(e) => e.to_string(),
        Ok(f) => panic!("expected an error, got {f:?}"),
    }
}

const HEAD: &str = "ITEM: TIMESTEP\n5\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp ff ff\n0 0.04\n-0.02 0.02\n-0.02 0.02\n";

#[test]
fn real_frame_file() {
    let mut r = DumpReader::open(&data("frame_2000.dump")).unwrap();
    let f = r.next_frame().unwrap().unwrap();
    assert_eq!(f.timestep, 2000);
    assert_eq!(f.particles.len(), 234);
    assert_eq!(f.bounds.lo, [0.0, -0.02, -0.02]);
    assert_eq!(f.bounds.hi, [0.04, 0.02, 0.02]);
    assert!(f.bounds.periodic(0) && !f.bounds.periodic(1) && !f.bounds.periodic(2));
    assert!(f.bounds.tilt.is_none());
    let p = f.particles[0];
    assert_eq!(p.id, 1);
    assert_eq!(p.atom_type, 2);
    assert_eq!(p.pos, [0.00621857, 0.00750729, -0.0145653]);
    assert_eq!(p.vel, [0.272276, 0.0235597, 0.0304863]);
    assert_eq!(p.radius, 0.0025);
    assert!(f
        .particles
        .iter()
        .all(|p| p.atom_type == 1 || p.atom_type == 2));
    assert!(r.next_frame().unwrap().is_none());
}

#[test]
fn real_concatenated_file_with_other_column_order() {
    // all.dump: columns `radius vz vy vx z y x type id mass`, frames 0, 5000, 10000.
    let frames: Vec<Frame> = DumpReader::open(&data("all.dump"))
        .unwrap()
        .collect::<Result<_>>()
        .unwrap();
    let steps: Vec<u64> = frames.iter().map(|f| f.timestep).collect();
    assert_eq!(steps, [0, 5000, 10000]);
    assert!(frames[0].particles.is_empty());
    // Variable particle count between frames (particles leave through the outlet).
    assert!(frames[1].particles.len() > frames[2].particles.len());
    // The last frame equals the per-frame file of the same timestep, column order aside.
    let single = DumpReader::open(&data("frame_10000.dump"))
        .unwrap()
        .next_frame()
        .unwrap()
        .unwrap();
    assert_eq!(single, frames[2]);
}

#[test]
fn gzip_equals_plain() {
    let plain = DumpReader::open(&data("frame_4000.dump"))
        .unwrap()
        .next_frame()
        .unwrap()
        .unwrap();
    let gz = DumpReader::open(&data("frame_4000.dump.gz"))
        .unwrap()
        .next_frame()
        .unwrap()
        .unwrap();
    assert_eq!(plain, gz);
    assert_eq!(plain.timestep, 4000);
}

#[test]
fn glob_sorts_numerically() {
    let files = dump_files(&data("frame_*.dump")).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        ["frame_2000.dump", "frame_4000.dump", "frame_10000.dump"]
    );
    let steps: Vec<u64> = DumpFrames::new(files)
        .map(|f| f.unwrap().0.timestep)
        .collect();
    assert_eq!(steps, [2000, 4000, 10000]);
    assert!(dump_files(&data("nothing_*.dump")).is_err());
    // The `*` may cover a prefix too: the timestep still sorts numerically.
    let files = dump_files(&data("*.dump")).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "all.dump",
            "frame_2000.dump",
            "frame_4000.dump",
            "frame_10000.dump"
        ]
    );
}

#[test]
fn natural_order() {
    use std::cmp::Ordering::*;
    assert_eq!(natural_cmp("full_200.dump", "full_1000.dump"), Less);
    assert_eq!(natural_cmp("full_1000.dump", "full_1000.dump"), Equal);
    assert_eq!(natural_cmp("a_010", "a_9"), Greater);
    assert_eq!(
        natural_cmp("a_99999999999999999999999", "a_100000000000000000000000"),
        Less
    );
    assert_eq!(natural_cmp("b_1", "a_2"), Greater);
    assert_eq!(natural_cmp("a_1", "a_1.gz"), Less);
}

#[test]
fn missing_column_is_named() {
    let text = format!("{HEAD}ITEM: ATOMS id type x y z vx vy radius\n");
    let e = err_text(from_str(&text).next_frame());
    assert!(
        e.contains("mem.dump") && e.contains("line 9") && e.contains("`vz`"),
        "{e}"
    );
}

#[test]
fn extra_columns_trailing_spaces_and_crlf() {
    let text = format!(
        "{HEAD}ITEM: ATOMS mass id radius type vz vy vx z y x fx \r\n\
             1 7 0.002 1 3 2 1 0.03 0.02 0.01 9 \r\n\
             1 8 0.002 2 -3 -2 -1 0.01 0.01 0.01 9   \n"
    );
    let f = from_str(&text).next_frame().unwrap().unwrap();
    assert_eq!(f.particles.len(), 2);
    assert_eq!(f.particles[0].id, 7);
    assert_eq!(f.particles[0].atom_type, 1);
    assert_eq!(f.particles[0].pos, [0.01, 0.02, 0.03]);
    assert_eq!(f.particles[0].vel, [1.0, 2.0, 3.0]);
    assert_eq!(f.particles[1].vel, [-1.0, -2.0, -3.0]);
}

#[test]
fn claimed_count_beyond_file_is_an_error_without_allocation() {
    let text = "ITEM: TIMESTEP\n5\nITEM: NUMBER OF ATOMS\n18446744073709551615\nITEM: BOX BOUNDS pp ff ff\n0 1\n0 1\n0 1\nITEM: ATOMS id type x y z vx vy vz radius\n1 1 0 0 0 0 0 0 0.001\n";
    let e = err_text(from_str(text).next_frame());
    assert!(
        e.contains("file ends after 1 of the 18446744073709551615 atoms"),
        "{e}"
    );
    assert!(e.contains("line 11"), "{e}");
}

#[test]
fn bad_number_names_line_and_column() {
    let text = format!(
            "{HEAD}ITEM: ATOMS id type x y z vx vy vz radius\n1 1 0 0 0 0 0 0 0.001\n2 1 0 abc 0 0 0 0 0.001\n"
        );
    let e = err_text(from_str(&text).next_frame());
    assert!(
        e.contains("line 11") && e.contains("`y`") && e.contains("abc"),
        "{e}"
    );
    let text =
        format!("{HEAD}ITEM: ATOMS id type x y z vx vy vz radius\n1 1 0 0 0 nan 0 0 0.001\n");
    let e = err_text(from_str(&text).next_frame());
    assert!(e.contains("`vx`") && e.contains("finite"), "{e}");
    let text = format!("{HEAD}ITEM: ATOMS id type x y z vx vy vz radius\n1 1 0 0 0 0 0 0\n");
    let e = err_text(from_str(&text).next_frame());
    assert!(e.contains("expected 9 columns"), "{e}");
}

#[test]
fn bad_header_lines() {
    let e = err_text(from_str("ITEM: TIMESTEP\nx\n").next_frame());
    assert!(e.contains("line 2") && e.contains("timestep"), "{e}");
    let e = err_text(from_str("hello\n").next_frame());
    assert!(e.contains("line 1") && e.contains("ITEM: TIMESTEP"), "{e}");
    let e = err_text(
        from_str("ITEM: TIMESTEP\n1\nITEM: NUMBER OF ATOMS\n0\nITEM: BOX BOUNDS pp ff\n")
            .next_frame(),
    );
    assert!(
        e.contains("line 5") && e.contains("three boundary flags"),
        "{e}"
    );
}

#[test]
fn overlong_line_is_refused() {
    let mut text = String::from("ITEM: TIMESTEP\n");
    text.push_str(&"1".repeat(MAX_LINE_BYTES + 10));
    text.push('\n');
    let e = err_text(from_str(&text).next_frame());
    assert!(e.contains("line 2") && e.contains("longer than"), "{e}");
}

#[test]
fn triclinic_bounds_and_empty_frames() {
    let text = "ITEM: TIMESTEP\n3\nITEM: NUMBER OF ATOMS\n0\nITEM: BOX BOUNDS xy xz yz pp pp fm\n0 1 0.1\n0 2 0\n0 3 0\nITEM: ATOMS id type x y z vx vy vz radius\n\nITEM: TIMESTEP\n4\nITEM: NUMBER OF ATOMS\n0\nITEM: BOX BOUNDS pp pp fm\n0 1\n0 2\n0 3\nITEM: ATOMS id type x y z vx vy vz radius\n";
    let frames: Vec<Frame> = from_str(text).collect::<Result<_>>().unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[0].bounds.tilt, Some([0.1, 0.0, 0.0]));
    assert_eq!(frames[0].bounds.hi, [1.0, 2.0, 3.0]);
    assert_eq!(frames[1].bounds.flags[2], "fm");
}
