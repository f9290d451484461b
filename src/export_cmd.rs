//! `derom export`: a dataset as plain files for other tools.
//!
//! `samples.csv` holds one row per sample: its index, campaign index, constant-rpm segment
//! index, `t_s`, `rpm`, `prev_rpm`, `t_since_change_s`, the Eq. 8 RSD with the dataset's own
//! threshold (empty when undefined), the k-fold assignment exactly as `derom validate` makes
//! it ([`rom::cv::Folds::KFold`] with the same `k` and seed), then for every cell `c` the
//! particle count `n_c` and the mean velocity `ux_c`, `uy_c`, `uz_c` (m/s). Numbers are
//! printed in their shortest round-trip form, so they parse back to the stored values.
//! `mesh.json` holds the mesh, the cell centres, the thresholds, the sampling interval, the
//! campaigns' provenance and the column list with units.
//!
//! The output folder is written as a hidden temporary sibling and renamed into place.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::{Args, ValueEnum};
use dem::Dataset;
use rom::cv::Folds;

/// Export formats.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// `samples.csv` (one row per sample) and `mesh.json`.
    Csv,
}

/// Arguments of `derom export`.
#[derive(Args)]
pub struct ExportArgs {
    /// Dataset file (`.drds`).
    pub dataset: PathBuf,
    /// Output format.
    #[arg(long, value_enum)]
    pub format: Format,
    /// Output folder (default `out/export-<dataset stem>/`).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Number of folds of the exported k-fold assignment (as `derom validate --folds`).
    #[arg(long, default_value_t = 10)]
    pub folds: usize,
    /// Shuffle seed of the k-fold assignment (as `derom validate --seed`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one machine-readable JSON object instead of the summary line.
    #[arg(long)]
    pub json: bool,
}

/// File stem of a dataset path, for default output folders.
pub(crate) fn dataset_stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into())
}

/// Build the folder `dir` atomically: `fill` writes into a hidden temporary sibling, which
/// replaces `dir` only when `fill` succeeds ([`crate::output::Staged`]).
pub(crate) fn write_dir_atomic(
    dir: &Path,
    fill: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let staged = crate::output::Staged::new(dir)?;
    fill(staged.path())?;
    staged.commit()?;
    Ok(())
}

/// Cell centre (m) of flat cell index `c`.
fn cell_centre(mesh: &field::Mesh, c: usize) -> [f64; 3] {
    let (ix, iy, iz) = mesh.coords(c);
    let d = mesh.spacing();
    [
        mesh.lo[0] + (ix as f64 + 0.5) * d[0],
        mesh.lo[1] + (iy as f64 + 0.5) * d[1],
        mesh.lo[2] + (iz as f64 + 0.5) * d[2],
    ]
}

/// The fixed leading columns of `samples.csv` with their units.
const SAMPLE_COLUMNS: [(&str, &str); 9] = [
    ("sample", "index of the sample in the dataset"),
    ("campaign", "index into mesh.json campaigns"),
    ("segment", "index of the constant-rpm segment"),
    ("t_s", "simulated time in the campaign (s)"),
    ("rpm", "blade speed (rpm)"),
    ("prev_rpm", "blade speed before the last change (rpm)"),
    ("t_since_change_s", "time since the last rpm change (s)"),
    (
        "rsd",
        "Eq. 8 RSD of the material-1 fraction (dimensionless; empty if undefined)",
    ),
    ("fold", "k-fold assignment of derom validate (0-based)"),
];

/// Write `samples.csv` for `ds` with the given fold assignment.
fn write_samples_csv(path: &Path, ds: &Dataset, folds: &[usize]) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::with_capacity(1 << 20, f);
    let n_cells = ds.n_cells();
    let io =
        |e: std::io::Error| anyhow::Error::new(e).context(format!("writing {}", path.display()));
    let header: Vec<String> = SAMPLE_COLUMNS
        .iter()
        .map(|(n, _)| (*n).to_string())
        .chain((0..n_cells).flat_map(|c| {
            [
                format!("n_{c}"),
                format!("ux_{c}"),
                format!("uy_{c}"),
                format!("uz_{c}"),
            ]
        }))
        .collect();
    writeln!(w, "{}", header.join(",")).map_err(io)?;
    let segment = ds.segment_of_sample();
    let rsd = ds.rsd_series(ds.rsd_min_particles);
    let mut line = String::with_capacity(64 * n_cells + 128);
    for (i, s) in ds.samples.iter().enumerate() {
        use std::fmt::Write as _;
        line.clear();
        let _ = write!(
            line,
            "{i},{},{},{},{},{},{},",
            s.campaign, segment[i], s.t_s, s.rpm, s.prev_rpm, s.t_since_change_s
        );
        if let Some(r) = rsd[i] {
            let _ = write!(line, "{r}");
        }
        let _ = write!(line, ",{}", folds[i]);
        for c in ds.sample_cells(i) {
            let _ = write!(
                line,
                ",{},{},{},{}",
                c.total(),
                c.mean_u[0],
                c.mean_u[1],
                c.mean_u[2]
            );
        }
        line.push('\n');
        w.write_all(line.as_bytes()).map_err(io)?;
    }
    let f = w.into_inner().map_err(|e| io(e.into_error()))?;
    f.sync_all().map_err(io)?;
    Ok(())
}

/// The `mesh.json` object of `ds`.
fn mesh_json(ds: &Dataset, k: usize, seed: u64) -> serde_json::Value {
    let mesh = &ds.mesh;
    let mut columns: Vec<serde_json::Value> = SAMPLE_COLUMNS
        .iter()
        .map(|(n, d)| serde_json::json!({"name": n, "meaning": d}))
        .collect();
    columns.push(
        serde_json::json!({"name": "n_<c>", "meaning": "particles in cell c (both materials)"}),
    );
    for a in ["x", "y", "z"] {
        columns.push(serde_json::json!({
            "name": format!("u{a}_<c>"),
            "meaning": format!("mean particle velocity u_{a} in cell c (m/s; 0 in an empty cell)"),
        }));
    }
    serde_json::json!({
        "format": "derom-export-csv",
        "dataset": ds.name,
        "n_samples": ds.n_samples(),
        "n_cells": ds.n_cells(),
        "mesh": {
            "geometry": mesh.geometry,
            "nx": mesh.nx,
            "ny": mesh.ny,
            "nz": mesh.nz,
            "lo_m": mesh.lo,
            "hi_m": mesh.hi,
            "spacing_m": mesh.spacing(),
            "periodic_x": mesh.periodic_x,
            "cell_index": "c = ix*ny*nz + iy*nz + iz (ix axial)",
        },
        "cell_centres_m": (0..ds.n_cells()).map(|c| cell_centre(mesh, c)).collect::<Vec<_>>(),
        "rsd_min_particles": ds.rsd_min_particles,
        "mask_min_particles": ds.mask_min_particles,
        "sample_interval_s": ds.sample_interval_s,
        "folds": {"scheme": Folds::KFold { k, seed }.name(), "k": k, "seed": seed},
        "campaigns": ds.campaigns,
        "columns": columns,
    })
}

/// Run `derom export`.
pub fn run(a: ExportArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let ds = Dataset::read(&a.dataset)
        .with_context(|| format!("reading dataset {}", a.dataset.display()))?;
    let Format::Csv = a.format;
    let folds = Folds::KFold {
        k: a.folds,
        seed: a.seed,
    }
    .assign(&ds)
    .with_context(|| format!("--folds {}", a.folds))?;
    let dir = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/export-{}", dataset_stem(&a.dataset))));
    let meta = mesh_json(&ds, a.folds, a.seed);
    write_dir_atomic(&dir, |tmp| {
        write_samples_csv(&tmp.join("samples.csv"), &ds, &folds)?;
        let p = tmp.join("mesh.json");
        let text = serde_json::to_string_pretty(&meta)?;
        std::fs::write(&p, text + "\n").with_context(|| format!("writing {}", p.display()))?;
        Ok(())
    })?;
    let csv = dir.join("samples.csv");
    let csv_bytes = std::fs::metadata(&csv).map(|m| m.len()).unwrap_or(0);
    let wall_s = start.elapsed().as_secs_f64();
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "dataset": ds.name,
                "output": dir,
                "files": ["samples.csv", "mesh.json"],
                "samples": ds.n_samples(),
                "cells": ds.n_cells(),
                "columns": SAMPLE_COLUMNS.len() + 4 * ds.n_cells(),
                "folds": a.folds,
                "seed": a.seed,
                "samples_csv_bytes": csv_bytes,
                "wall_s": wall_s,
            })
        );
    } else {
        println!(
            "exported {} ({} samples x {} cells, {}-fold seed {}) to {} (samples.csv {:.1} MB, mesh.json) in {:.2} s",
            ds.name,
            ds.n_samples(),
            ds.n_cells(),
            a.folds,
            a.seed,
            dir.display(),
            csv_bytes as f64 / 1e6,
            wall_s
        );
    }
    Ok(())
}
