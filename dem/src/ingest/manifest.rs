//! Campaign manifests ([`Manifest`]) and the [`Source`] a manifest locates (schedule, dumps,
//! outflow, log), with the side-file checks (deck hash, log, engine version) of an ingest.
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

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::binning;
use crate::dataset::Feed;
use crate::dump::dump_files;
use crate::error::{DemError, Result};
use crate::schedule::Schedule;

/// One campaign manifest, as written next to a DEM run.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Campaign name.
    pub name: String,
    /// `periodic-section` or `full-blender`.
    pub geometry: String,
    /// Deck file, repository-relative.
    pub deck: String,
    /// SHA-256 of the deck (hex).
    pub deck_sha256: String,
    /// Schedule TOML, relative to the manifest's folder.
    pub schedule: PathBuf,
    /// DEM time step (s).
    pub dt_s: f64,
    /// Dump file or `*` pattern, relative to the manifest's folder.
    pub dump: String,
    /// LIGGGHTS log, relative to the manifest's folder.
    pub log: PathBuf,
    /// `massflow/mesh` writeTime file, relative to the manifest's folder.
    #[serde(default)]
    pub outflow: Option<PathBuf>,
    /// Wall time of the run (s).
    pub wall_time_s: f64,
    /// Seed of the schedule and insertion.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Engine version as printed by the engine.
    pub engine_version: String,
    /// Command line of the run.
    pub command: String,
    /// Free text.
    #[serde(default)]
    pub notes: String,
    /// Geometry and material parameters (SI).
    #[serde(default)]
    pub parameters: BTreeMap<String, f64>,
    /// Continuous feed.
    #[serde(default)]
    pub feed: Option<Feed>,
}

impl Manifest {
    /// Parse and check manifest text; `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Manifest> {
        let m: Manifest = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|sp| text.bytes().take(sp.start).filter(|&b| b == b'\n').count() + 1);
            let field = line.map_or_else(|| "manifest".to_string(), |l| format!("line {l}"));
            DemError::format(path, field, e.message().trim().replace('\n', " "))
        })?;
        let bad = |field: &str, msg: &str| Err(DemError::format(path, field, msg));
        if m.name.trim().is_empty() {
            return bad("name", "must not be empty");
        }
        if binning::default_dims(&m.geometry).is_none() {
            return bad(
                "geometry",
                "expected \"periodic-section\" or \"full-blender\"",
            );
        }
        if !(m.dt_s.is_finite() && m.dt_s > 0.0) {
            return bad("dt_s", "must be finite and > 0");
        }
        if !(m.wall_time_s.is_finite() && m.wall_time_s >= 0.0) {
            return bad("wall_time_s", "must be finite and >= 0");
        }
        if let Some((k, _)) = m.parameters.iter().find(|(_, v)| !v.is_finite()) {
            return bad(&format!("parameters.{k}"), "must be finite");
        }
        if let Some(f) = &m.feed {
            if !(f.rate_per_s.is_finite() && f.rate_per_s >= 0.0) {
                return bad("feed.rate_per_s", "must be finite and >= 0");
            }
            if !(0.0..=1.0).contains(&f.material1_fraction) {
                return bad("feed.material1_fraction", "must be in [0, 1]");
            }
        }
        if m.dump.trim().is_empty() {
            return bad("dump", "must not be empty");
        }
        Ok(m)
    }

    /// Read and check a manifest file.
    pub fn read(path: &Path) -> Result<Manifest> {
        let text = std::fs::read_to_string(path).map_err(|e| DemError::io(path, e))?;
        Self::from_toml(&text, path)
    }
}

/// A manifest with its files located: what [`ingest`](super::ingest) reads.
#[derive(Debug, Clone)]
pub struct Source {
    /// The manifest file.
    pub manifest_path: PathBuf,
    /// Its content.
    pub manifest: Manifest,
    /// The schedule it names.
    pub schedule: Schedule,
    /// Dump files in timestep order.
    pub dump_files: Vec<PathBuf>,
    /// The outflow file, if any.
    pub outflow: Option<PathBuf>,
    /// The log file.
    pub log: PathBuf,
}

impl Source {
    /// Read a manifest and locate its schedule, dumps and outflow file.
    pub fn open(manifest_path: &Path) -> Result<Source> {
        let manifest = Manifest::read(manifest_path)?;
        let dir = manifest_path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let schedule = Schedule::read(&dir.join(&manifest.schedule))?;
        let dump_files = dump_files(&dir.join(&manifest.dump))?;
        Ok(Source {
            outflow: manifest.outflow.as_ref().map(|o| dir.join(o)),
            log: dir.join(&manifest.log),
            manifest_path: manifest_path.to_path_buf(),
            manifest,
            schedule,
            dump_files,
        })
    }
}

/// Warnings about the deck hash, the log and the engine version; nothing here is fatal.
pub(super) fn check_side_files(src: &Source, warnings: &mut Vec<String>) {
    let m = &src.manifest;
    let mp = src.manifest_path.display();
    if !src.log.is_file() {
        warnings.push(format!("{mp}: log {} not found", src.log.display()));
    } else if let Ok(text) = read_head(&src.log, 4096) {
        let first = text.lines().next().unwrap_or("");
        if !first.contains(m.engine_version.trim()) {
            warnings.push(format!(
                "{mp}: engine_version {:?} not found in the log's first line {:?}",
                m.engine_version, first
            ));
        }
    }
    // The deck is repository-relative: look for it from the working folder and from the
    // manifest's folder upward.
    let mut starts = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        starts.push(cwd);
    }
    let mdir = src
        .manifest_path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    starts.push(std::fs::canonicalize(&mdir).unwrap_or(mdir));
    let found = starts
        .iter()
        .flat_map(|s| s.ancestors())
        .map(|a| a.join(&m.deck))
        .find(|p| p.is_file());
    match found {
        None => warnings.push(format!(
            "{mp}: deck {:?} not found from the working folder or the manifest's folder \
             upward; hash not checked",
            m.deck
        )),
        Some(p) => match std::fs::read(&p) {
            Ok(bytes) => {
                let h = Sha256::digest(&bytes);
                let hex: String = h.iter().map(|b| format!("{b:02x}")).collect();
                if !hex.eq_ignore_ascii_case(m.deck_sha256.trim()) {
                    warnings.push(format!(
                        "{mp}: deck {} has SHA-256 {hex}, the manifest records {}",
                        p.display(),
                        m.deck_sha256
                    ));
                }
            }
            Err(e) => warnings.push(format!("{mp}: cannot read deck {}: {e}", p.display())),
        },
    }
}

fn read_head(path: &Path, n: u64) -> std::io::Result<String> {
    use std::io::Read;
    let mut s = Vec::new();
    std::fs::File::open(path)?.take(n).read_to_end(&mut s)?;
    Ok(String::from_utf8_lossy(&s).into_owned())
}
