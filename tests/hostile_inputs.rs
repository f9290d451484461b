//! Hostile inputs at the command line, each run under an address-space limit far below what
//! trusting the file would take: a dump frame claiming 10^12 atoms, a 100 MB line, and a
//! dataset header claiming 10^12 bytes (far more than 10^9 samples). Each is refused with one
//! line naming the file, instead of being allocated.

mod common;

use std::io::Write;
use std::path::Path;
use std::process::Command;

use common::campaign;

/// Address-space limit of the child (KiB): the binary, its threads' stacks and heap fit,
/// a 100 MB line or 10^12 atoms do not.
const LIMIT_KIB: u64 = 96 * 1024;

fn derom_limited() -> Command {
    common::derom_after(&format!("ulimit -v {LIMIT_KIB}"))
}

fn ingest_fails_with(manifest: &Path, out: &Path, needle: &str) {
    let o = derom_limited()
        .args(["dem", "ingest"])
        .arg(manifest)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains(needle) && err.contains("frame_10000.dump"),
        "{err}"
    );
    assert!(!out.exists());
}

#[test]
fn the_real_campaign_ingests_under_the_limit() {
    let tmp = tempfile::tempdir().unwrap();
    let m = campaign(tmp.path(), "tiny");
    let out = tmp.path().join("ok.drds");
    let o = derom_limited()
        .args(["dem", "ingest"])
        .arg(&m)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_frame_claiming_1e12_atoms_is_refused_without_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    let m = campaign(tmp.path(), "tiny");
    let f = tmp.path().join("tiny/frame_10000.dump");
    let text = std::fs::read_to_string(&f).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[2], "ITEM: NUMBER OF ATOMS");
    lines[3] = "1000000000000";
    std::fs::write(&f, lines.join("\n") + "\n").unwrap();
    ingest_fails_with(&m, &tmp.path().join("x.drds"), "of the 1000000000000 atoms");
}

#[test]
fn a_100_mb_line_is_refused_after_one_mib() {
    let tmp = tempfile::tempdir().unwrap();
    let m = campaign(tmp.path(), "tiny");
    let f = tmp.path().join("tiny/frame_10000.dump");
    let text = std::fs::read_to_string(&f).unwrap();
    let mut w = std::io::BufWriter::new(std::fs::File::create(&f).unwrap());
    let head: Vec<&str> = text.lines().take(9).collect();
    w.write_all((head.join("\n") + "\n").as_bytes()).unwrap();
    let chunk = vec![b'7'; 1 << 20];
    for _ in 0..100 {
        w.write_all(&chunk).unwrap();
    }
    w.write_all(b"\n").unwrap();
    w.flush().unwrap();
    drop(w);
    ingest_fails_with(
        &m,
        &tmp.path().join("x.drds"),
        "line longer than 1048576 bytes",
    );
}

#[test]
fn a_dataset_header_claiming_1e12_bytes_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, ds) = common::synthetic(tmp.path(), (2, 2, 2), 3);
    // Rewrite the gzip payload's leading u64 (the JSON header length) as 10^12.
    let bytes = std::fs::read(&ds).unwrap();
    let mut payload = Vec::new();
    std::io::Read::read_to_end(
        &mut flate2::read::GzDecoder::new(&bytes[12..]),
        &mut payload,
    )
    .unwrap();
    payload[..8].copy_from_slice(&1_000_000_000_000u64.to_le_bytes());
    let mut gz = flate2::write::GzEncoder::new(bytes[..12].to_vec(), flate2::Compression::fast());
    gz.write_all(&payload).unwrap();
    std::fs::write(&ds, gz.finish().unwrap()).unwrap();
    let o = derom_limited()
        .args(["validate", "--folds", "3"])
        .arg(&ds)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("synthetic.drds") && err.contains("1000000000000 bytes exceeds"),
        "{err}"
    );
}
