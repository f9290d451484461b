//! The ROM a scenario runs on: a fitted model file, or a dataset fitted on the fly and
//! cached.
//!
//! The cache (`.derom-cache/` in the working folder, or `$DEROM_CACHE`) holds one model per
//! key (`.drom`), and beside it the dataset's digest for the DEM comparison (`.dem`,
//! [`DemDigest`]). The key is the SHA-256 of the dataset's SHA-256, the ROM settings (as
//! JSON) and the cache format version, so a changed dataset or setting refits. On a hit
//! with both files only the dataset's header is decoded, and the dataset's hash is the one
//! remembered for its size, modification time and inode (see [`dataset_hash`]), so the file
//! is not read whole. Cache files are written
//! atomically; a corrupt model is refitted and replaced, a missing or corrupt digest
//! rewritten from the dataset.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use dem::Dataset;
use derom::compare::DemDigest;
use rom::model::{InputSet, Rom, RomParams};
use sha2::{Digest, Sha256};

use crate::scenario::{Loaded, ScenarioError};

/// Format version of cached models (bump when `Rom`'s meaning changes, or the key's form).
const CACHE_VERSION: &str = "drom-14";

/// A loaded ROM and where it came from.
pub struct RomSource {
    /// The model.
    pub rom: Rom,
    /// The dataset, when the scenario named one: on a cache hit its header only
    /// ([`Dataset::read_header_from`]: campaigns and samples, no cells).
    pub dataset: Option<Dataset>,
    /// The dataset's digest for the DEM comparison ([`DemDigest`]).
    pub digest: Option<DemDigest>,
    /// Dataset or model path.
    pub path: PathBuf,
    /// Seconds spent fitting (0 when loaded).
    pub fit_s: f64,
    /// Seconds spent reading the dataset and loading or fitting the model.
    pub load_s: f64,
    /// Whether the model came from the cache.
    pub cached: bool,
    /// The model file the model was loaded from or cached in (`None`: a fit that could not
    /// be cached).
    pub model_file: Option<PathBuf>,
}

/// The ROM settings of a scenario.
pub fn params(sc: &Loaded) -> Result<RomParams, ScenarioError> {
    let r = &sc.file.rom;
    let inputs = r.inputs.unwrap_or(InputSet::History);
    let mut p = RomParams {
        inputs,
        imputation: r.imputation,
        ..RomParams::default()
    };
    if let Some(v) = r.variance {
        if !(v.is_finite() && v > 0.0 && v <= 1.0) {
            return Err(sc.err("rom.variance", v, "must lie in (0, 1]"));
        }
        p.pca = rom::pca::PcaParams::variance(v);
    }
    if let Some(sg) = &r.savgol {
        p.savgol = match sg.as_slice() {
            [] => None,
            [w, o] => {
                let s = rom::savgol::SavGol {
                    window: *w,
                    order: *o,
                };
                s.validate()
                    .map_err(|e| sc.err("rom.savgol", format!("{sg:?}"), &e.to_string()))?;
                Some(s)
            }
            _ => {
                return Err(sc.err(
                    "rom.savgol",
                    format!("{sg:?}"),
                    "expected [window, order] or [] (off)",
                ))
            }
        };
    }
    if let Some(f) = r.active_fraction {
        if !(f.is_finite() && f > 0.0 && f <= 1.0) {
            return Err(sc.err("rom.active_fraction", f, "must lie in (0, 1]"));
        }
        p.active_fraction = f;
    }
    if let Some(scale) = r.transport_scale {
        p.transport.scale = scale;
    }
    if let Some(n) = r.transport_max_exact {
        p.transport.max_exact = n;
    }
    if let Some(w) = r.transport_w_step {
        if !rom::transport::valid_w_step(w) {
            return Err(sc.err("rom.transport_w_step", w, "must lie in [0, 0.5]"));
        }
        p.transport.w_step = w;
    }
    if let Some(f) = r.transport_residence_fraction {
        if !rom::transport::valid_residence_fraction(f) {
            return Err(sc.err("rom.transport_residence_fraction", f, "must lie in (0, 10]"));
        }
        p.transport.residence_fraction = f;
    }
    p.allow_extrapolation = r.allow_extrapolation;
    Ok(p)
}

fn cache_dir() -> PathBuf {
    std::env::var_os("DEROM_CACHE").map_or_else(|| PathBuf::from(".derom-cache"), PathBuf::from)
}

/// Load the scenario's ROM.
pub fn load(sc: &Loaded) -> anyhow::Result<RomSource> {
    let r = &sc.file.rom;
    let t0 = Instant::now();
    match (&r.dataset, &r.model) {
        (Some(_), Some(_)) => Err(sc
            .err(
                "rom",
                "(dataset and model)",
                "give one of rom.dataset, rom.model",
            )
            .into()),
        (None, None) => Err(sc
            .err("rom", "(neither)", "give rom.dataset or rom.model")
            .into()),
        (None, Some(m)) => {
            let path = sc.existing("rom.model", m)?;
            let mut rom = Rom::load_for_prediction(&path)
                .with_context(|| format!("loading model {}", path.display()))?;
            rom.params.allow_extrapolation = r.allow_extrapolation;
            Ok(RomSource {
                rom,
                dataset: None,
                digest: None,
                model_file: Some(path.clone()),
                path,
                fit_s: 0.0,
                load_s: t0.elapsed().as_secs_f64(),
                cached: false,
            })
        }
        (Some(d), None) => {
            let path = sc.existing("rom.dataset", d)?;
            let p = params(sc)?;
            let (bytes_hash, mut bytes) = dataset_hash(&path)?;
            // The header first: the campaigns name the exclusions and the cache file.
            let head = match &bytes {
                Some(b) => Dataset::read_header_from(b.as_slice(), &path),
                None => std::fs::File::open(&path)
                    .map_err(|e| dem::DemError::io(&path, e))
                    .and_then(|f| Dataset::read_header_from(std::io::BufReader::new(f), &path)),
            }
            .with_context(|| format!("reading dataset {}", path.display()))?;
            let ds = &head;
            let mut fit_params = p.clone();
            fit_params.allow_extrapolation = false;
            let mut excluded = Vec::new();
            for name in &r.exclude_campaigns {
                match ds.campaigns.iter().position(|c| &c.name == name) {
                    Some(i) => excluded.push(i as u32),
                    None => {
                        return Err(sc
                            .err(
                                "rom.exclude_campaigns",
                                format!("{name:?}"),
                                "no campaign of that name in the dataset",
                            )
                            .into())
                    }
                }
            }
            let rows: Option<Vec<usize>> = (!excluded.is_empty()).then(|| {
                (0..ds.n_samples())
                    .filter(|&s| !excluded.contains(&ds.samples[s].campaign))
                    .collect()
            });
            let mut h = Sha256::new();
            h.update(bytes_hash);
            h.update(serde_json::to_vec(&fit_params)?);
            if !excluded.is_empty() {
                h.update(format!("exclude {excluded:?}"));
            }
            h.update(CACHE_VERSION);
            let key: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
            let file = cache_dir().join(format!("{}-{}.drom", ds.name, &key[..16]));
            let digest_file = file.with_extension("dem");
            let per = ds.mesh.ny * ds.mesh.nz;
            // A cache hit with its digest decodes no cells: the header and the digest are
            // all that the run and its DEM comparison read.
            let cached_rom = load_cached(&file);
            let cached_digest = cached_rom
                .as_ref()
                .and_then(|_| DemDigest::read(&digest_file, ds.n_samples(), per));
            // `in_file`: the model is in `file` (read from it, or fitted and saved there).
            let (mut rom, digest, dataset, fit_s, cached, in_file) =
                match (cached_rom, cached_digest) {
                    (Some(rom), Some(d)) => (rom, d, head, 0.0, true, true),
                    (cached_rom, _) => {
                        let bytes = match bytes.take() {
                            Some(b) => b,
                            None => std::fs::read(&path)
                                .with_context(|| format!("reading {}", path.display()))?,
                        };
                        let full = Dataset::read_from(bytes.as_slice(), &path)
                            .with_context(|| format!("reading dataset {}", path.display()))?;
                        let digest = DemDigest::of(&full);
                        let (rom, fit_s, cached) = match cached_rom {
                            Some(rom) => (rom, 0.0, true),
                            None => {
                                let t = Instant::now();
                                let rom =
                                    fit_params.fit(&full, rows.as_deref()).with_context(|| {
                                        format!("fitting the ROM to {}", path.display())
                                    })?;
                                (rom, t.elapsed().as_secs_f64(), false)
                            }
                        };
                        let saved = std::fs::create_dir_all(cache_dir())
                            .map_err(anyhow::Error::from)
                            .and_then(|()| {
                                if !cached {
                                    rom.save(&file)?;
                                }
                                digest.write(&digest_file).map_err(anyhow::Error::from)
                            });
                        if let Err(e) = &saved {
                            eprintln!("derom: warning: ROM not cached ({e:#})");
                        }
                        (rom, digest, full, fit_s, cached, cached || saved.is_ok())
                    }
                };
            rom.params.allow_extrapolation = r.allow_extrapolation;
            Ok(RomSource {
                rom,
                dataset: Some(dataset),
                digest: Some(digest),
                path,
                fit_s,
                load_s: t0.elapsed().as_secs_f64(),
                cached,
                model_file: in_file.then_some(file),
            })
        }
    }
}

/// The SHA-256 of the dataset at `path`, and its bytes when they had to be read for it.
///
/// Hashing the 19 MB stored dataset costs about 20 ms a run, most of a cached run's load.
/// The hash is therefore remembered in the cache folder (`hashes/`, one small file per
/// dataset path) with the file's size, modification time (ns) and inode, and reused while
/// all three are unchanged, as `make` trusts them; any change, or a memo that cannot be read,
/// hashes the file again. The memo is written atomically; failing to write it only costs
/// the next run the hash.
fn dataset_hash(path: &Path) -> anyhow::Result<([u8; 32], Option<Vec<u8>>)> {
    use std::os::unix::fs::MetadataExt;
    let meta = std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
    let stamp = format!(
        "{} {} {}",
        meta.len(),
        meta.mtime_nsec() as i128 + 1_000_000_000 * i128::from(meta.mtime()),
        meta.ino()
    );
    let canonical = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    let name: String = Sha256::digest(canonical.as_os_str().as_encoded_bytes())
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect();
    let memo = cache_dir().join("hashes").join(name);
    if let Ok(text) = std::fs::read_to_string(&memo) {
        if let Some((st, hex)) = text.trim().rsplit_once(' ') {
            if st == stamp && hex.len() == 64 {
                let mut h = [0u8; 32];
                let ok = (0..32).all(|i| {
                    u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
                        .map(|b| h[i] = b)
                        .is_ok()
                });
                if ok {
                    return Ok((h, None));
                }
            }
        }
    }
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let h: [u8; 32] = Sha256::digest(&bytes).into();
    let hex: String = h.iter().map(|b| format!("{b:02x}")).collect();
    let dir = memo.parent().unwrap_or(Path::new("."));
    if std::fs::create_dir_all(dir).is_ok() {
        // Best effort: without the memo the next run hashes the file again.
        let _ = dem::io::write_atomic(&memo, |w| {
            w.write_all(format!("{stamp} {hex}\n").as_bytes())
        });
    }
    Ok((h, Some(bytes)))
}

fn load_cached(file: &Path) -> Option<Rom> {
    if !file.is_file() {
        return None;
    }
    match Rom::load_for_prediction(file) {
        Ok(r) => Some(r),
        Err(e) => {
            eprintln!(
                "derom: warning: cached model {} unreadable ({e}); refitting",
                file.display()
            );
            None
        }
    }
}
