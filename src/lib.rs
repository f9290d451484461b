//! Library half of the `derom` package: the scenario reader, the schema of `report.json`
//! ([`report`]) and the PBM-against-DEM comparison ([`compare`]), shared by the `derom`
//! binary, and the entry points through which every reader of outside data is fuzzed
//! ([`fuzz`], driven by the targets in `fuzz/` and replayed by `tests/fuzz_replay.rs`).
#![warn(missing_docs)]

pub mod compare;
pub mod fuzz;
pub mod report;
pub mod scenario;
