//! Fuzzing entry points: one function per reader of outside data.
//!
//! Each takes arbitrary bytes, hands them to the reader exactly as a file's content would
//! be, and then exercises what a caller does with a successful result. None may panic,
//! abort or allocate without bound whatever the bytes are: the readers return typed errors
//! instead. The same functions back the cargo-fuzz targets in `fuzz/fuzz_targets/` and the
//! replay of the committed corpora in `tests/fuzz_replay.rs`, so a crash once found stays
//! a failing test.
//!
//! The binary formats (dataset, model) wrap their content in a magic and version preamble
//! (the dataset and format-1 models gzip it), and mutating compressed bytes mostly
//! exercises the decompressor. So their entry points read the first byte as a mode: `0`
//! hands the rest to the reader as a whole file; any other value writes the preamble (and
//! compresses the rest where the format does), so the fuzzer mutates the header, JSON and
//! records themselves; see [`model`] for the model's modes.

use std::io::{Cursor, Write};
use std::path::Path;

use dem::dump::DumpReader;
use field::{Query, VelocityField};

/// Most frames or records looked at per input (keeps one execution short).
const MAX_ITEMS: usize = 4096;

fn name(target: &str) -> std::path::PathBuf {
    Path::new("fuzz-input").join(target)
}

/// The bytes a file-format entry point reads: `data` after the mode byte, either as is
/// (mode 0) or as `magic ‖ version ‖ gzip(rest)`.
fn container(data: &[u8], magic: &[u8; 8], version: u32) -> Vec<u8> {
    match data.split_first() {
        None => Vec::new(),
        Some((0, rest)) => rest.to_vec(),
        Some((_, rest)) => {
            let mut out = Vec::with_capacity(rest.len() / 2 + 32);
            out.extend_from_slice(magic);
            out.extend_from_slice(&version.to_le_bytes());
            let mut gz = flate2::write::GzEncoder::new(out, flate2::Compression::fast());
            // Writing to a Vec cannot fail.
            let _ = gz.write_all(rest);
            gz.finish().unwrap_or_default()
        }
    }
}

/// A LIGGGHTS `dump custom` text, plain or gzip: every frame is read and binned onto the full-blender
/// mesh, and the periodic mesh where the box says x is periodic.
pub fn dump(data: &[u8]) {
    let Ok(mut reader) = DumpReader::from_source(&name("dump"), Cursor::new(data.to_vec())) else {
        return;
    };
    let full = dem::binning::full_blender_mesh([6, 6, 6]);
    let periodic = dem::binning::periodic_section_mesh([4, 8, 8]);
    for frame in reader.by_ref().take(MAX_ITEMS) {
        let Ok(frame) = frame else { break };
        let mesh = if frame.bounds.periodic(0) {
            &periodic
        } else {
            &full
        };
        let binned = dem::binning::bin_frame(mesh, &frame.particles);
        let _ = dem::Dataset::rsd_of(&binned.cells, 30);
    }
}

/// A `massflow/mesh ... writeTime` outflow file.
pub fn outflow(data: &[u8]) {
    let _ = dem::outflow::read_outflow_from(&name("outflow"), Box::new(Cursor::new(data.to_vec())));
}

/// A dataset file (`.drds`); see the module notes for the mode byte. Its header is read
/// alone too (as a cached run reads it). A dataset that reads back is queried as the ROM
/// fit and the reports query it, and the DEM comparison's digest is taken of it.
pub fn dataset(data: &[u8]) {
    let bytes = container(data, dem::dataset::MAGIC, dem::dataset::FORMAT_VERSION);
    if let Ok(head) = dem::Dataset::read_header_from(Cursor::new(&bytes), &name("dataset")) {
        let _ = head.segments();
    }
    let Ok(ds) = dem::Dataset::read_from(Cursor::new(bytes), &name("dataset")) else {
        return;
    };
    let _ = crate::compare::DemDigest::of(&ds);
    let _ = ds.segments();
    let _ = ds.segment_of_sample();
    let _ = ds.rsd_series(ds.rsd_min_particles);
    let _ = ds.totals();
    for comp in dem::Component::ALL {
        let _ = ds.velocity(comp);
    }
    let _ = dem::ingest::rtd_per_segment(&ds);
    let _ = dem::ingest::outlet_stream_rsd(&ds, 1.0);
}

/// The bytes the model entry point reads: mode 0 as for [`container`]; mode 1 format 1
/// (`magic ‖ 1 ‖ gzip(rest)`); any other mode format 2 with `rest` as its JSON and again as
/// its float block, so references into the block resolve to the fuzzer's bytes.
fn model_container(data: &[u8]) -> Vec<u8> {
    match data.split_first() {
        Some((1, _)) => container(
            data,
            rom::model::MODEL_MAGIC,
            rom::model::MODEL_VERSION_GZIP_JSON,
        ),
        Some((m, rest)) if *m != 0 => {
            let mut out = Vec::with_capacity(2 * rest.len() + 32);
            out.extend_from_slice(rom::model::MODEL_MAGIC);
            out.extend_from_slice(&rom::model::MODEL_VERSION.to_le_bytes());
            for _ in 0..2 {
                out.extend_from_slice(&(rest.len() as u64).to_le_bytes());
                out.extend_from_slice(rest);
            }
            out
        }
        _ => container(data, rom::model::MODEL_MAGIC, rom::model::MODEL_VERSION),
    }
}

/// A fitted-model file (`.drom`); see the module notes for the mode byte. A model that
/// loads predicts a field, its variances and the RSD at the centre of its input range.
pub fn model(data: &[u8]) {
    let bytes = model_container(data);
    let Ok(rom) = rom::model::Rom::read_from(Cursor::new(bytes), &name("model")) else {
        return;
    };
    let mut p = rom.predictor();
    let (lo, hi) = p.rpm_range();
    let mid = 0.5 * (lo + hi);
    let q = Query {
        prev_rpm: mid,
        rpm: mid,
        t_since_change_s: 1.0,
    };
    let mut out = vec![0.0; 3 * p.mesh().n_cells()];
    let _ = p.predict_into(q, &mut out);
    let _ = p.rsd(q);
    let _ = rom.predict_scores_with_variance(q);
}

/// A scenario TOML: parsed, then every check `derom run` makes before it touches a file,
/// and the feed and schedule it yields evaluated over the run.
pub fn scenario(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(sc) = crate::scenario::parse(text, &name("scenario.toml")) else {
        return;
    };
    let _ = sc.check_schedule_sources();
    let _ = sc.dt_s();
    let _ = sc.integrator();
    let _ = sc.inlets();
    let _ = sc.capacity(Some(0.004));
    let t_end = sc.file.t_end_s.filter(|t| t.is_finite() && *t > 0.0);
    let t_end = t_end.unwrap_or(300.0);
    if let Ok(feed) = sc.feed(Some((250.0, 0.5))) {
        let _ = sc.check_reports(&feed);
        for k in 0..=100 {
            let t = t_end * f64::from(k) / 100.0;
            let _ = (feed.rate_at(t), feed.fraction_at(t));
        }
        let _ = feed.breakpoints(0.0, t_end);
    }
    if let Ok(s) = sc.schedule(t_end) {
        let _ = s.check_range((40.0, 250.0), t_end);
        for k in 0..=100 {
            let t = t_end * f64::from(k) / 100.0;
            let _ = (s.rpm_at(t), s.query_at(t));
        }
        let _ = s.breakpoints(0.0, t_end);
    }
}
