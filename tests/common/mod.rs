//! Helpers shared by the end-to-end tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use rom::synthetic::{dataset, SyntheticSpec};
use rom::Dataset;

/// The `derom` binary under test.
pub fn derom() -> Command {
    Command::new(env!("CARGO_BIN_EXE_derom"))
}

/// A small synthetic dataset (an analytic field named `synthetic-test`, not DEM data) on
/// `mesh` with `samples_per_level` samples per rpm level, written to `dir/synthetic.drds`;
/// returns the dataset as read back from the file (the reference) and the path.
pub fn synthetic(
    dir: &Path,
    mesh: (usize, usize, usize),
    samples_per_level: usize,
) -> (Dataset, PathBuf) {
    let ds = dataset(&SyntheticSpec {
        mesh,
        samples_per_level,
        ..Default::default()
    });
    let p = dir.join("synthetic.drds");
    ds.write(&p).unwrap();
    (Dataset::read(&p).unwrap(), p)
}
