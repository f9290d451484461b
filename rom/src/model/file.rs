//! The `.drom` model file: a magic, a format version, then the model. [`Rom::save`] writes
//! it atomically and [`Rom::read_from`] checks the version, the sizes and the consistency of
//! every part before a model is handed out.
//!
//! ```text
//! format 2 (written):  magic ‖ 2u32 ‖ json_len u64 ‖ JSON ‖ block_len u64 ‖ block
//! format 1 (read):     magic ‖ 1u32 ‖ gzip(JSON)
//! ```
//!
//! (integers little-endian). In format 2 the JSON holds the structure and the small values,
//! and its large float arrays refer into the block of raw little-endian `f64` that follows
//! ([`crate::blob`]): a load copies bytes instead of parsing and decompressing 12 MB of
//! decimal numbers (full blender: 0.32 s in format 1, figures in `docs/benchmarks.md`).
//! The block is read in one pass as the JSON names its arrays, each straight into its
//! vector, so a load never holds the whole file in memory (the reader passed to
//! [`Rom::read_from`] is moved into that pass, hence `'static`).

use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{Rom, RomParams, ScoreGroup};
use crate::error::{Result, RomError};
use crate::kriging::{KrigingParts, OrdinaryKriging};
use crate::pca::Pca;
use crate::pls::Pls;
use crate::transport::{TransportParts, TransportRom};
use field::Mesh;

/// File magic of a fitted model.
pub const MODEL_MAGIC: &[u8; 8] = b"DEROMMD\n";
/// Fitted-model format version written.
pub const MODEL_VERSION: u32 = 2;
/// The format version before the out-of-line arrays (still read).
pub const MODEL_VERSION_GZIP_JSON: u32 = 1;
/// Most bytes of the float block of a format-2 file (8 GiB).
pub const MAX_MODEL_BLOCK_BYTES: u64 = 1 << 33;

/// Most decompressed JSON bytes a model file may hold (1 GiB). The cached full-blender
/// model is about 5 MB compressed.
pub const MAX_MODEL_JSON_BYTES: u64 = 1 << 30;

/// The JSON of a model file.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RomFile {
    format: String,
    params: RomParams,
    mesh: Mesh,
    active: Vec<usize>,
    pca: Vec<Pca>,
    groups: Vec<(usize, usize, KrigingParts)>,
    rsd: Option<KrigingParts>,
    pls: Option<(Pls, Vec<(usize, usize)>)>,
    /// [`Rom::pls_skipped`]: absent in older files, and left out when the PLS was fitted
    /// (so such a file still reads in a derom from before the record).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pls_skipped: Option<String>,
    t2_limit: Vec<f64>,
    input_lo: Vec<f64>,
    input_hi: Vec<f64>,
    n_train: usize,
    dataset: String,
    #[serde(default)]
    transport: Option<TransportParts>,
}

impl Rom {
    /// The file form of the model.
    fn file(&self) -> RomFile {
        RomFile {
            format: "derom-model".into(),
            params: self.params.clone(),
            mesh: self.mesh.clone(),
            active: self.active.clone(),
            pca: self.pca.clone(),
            groups: self
                .groups
                .iter()
                .map(|g| (g.comp, g.first, g.kriging.parts()))
                .collect(),
            rsd: self.rsd.as_ref().map(OrdinaryKriging::parts),
            pls: self.pls.clone(),
            pls_skipped: self.pls_skipped.clone(),
            t2_limit: self.t2_limit.clone(),
            input_lo: self.input_lo.clone(),
            input_hi: self.input_hi.clone(),
            n_train: self.n_train,
            dataset: self.dataset.clone(),
            transport: self.transport.as_ref().map(TransportRom::parts),
        }
    }

    /// Save atomically, in format 2 (module docs). A model loaded by
    /// [`Rom::load_for_prediction`] is refused: it lacks its training outputs.
    pub fn save(&self, path: &Path) -> Result<()> {
        if !self.has_outputs() {
            return Err(RomError::InvalidParameter {
                name: "model",
                msg: format!(
                    "{}: loaded for prediction only, without its training outputs; load it with Rom::load to save it",
                    path.display()
                ),
            });
        }
        let file = self.file();
        let scope = crate::blob::write_scope();
        let json = serde_json::to_vec(&file)
            .map_err(|e| RomError::format(path, "model", e.to_string()))?;
        let block = scope.finish();
        dem::io::write_atomic(path, |w| {
            w.write_all(MODEL_MAGIC)?;
            w.write_all(&MODEL_VERSION.to_le_bytes())?;
            w.write_all(&(json.len() as u64).to_le_bytes())?;
            w.write_all(&json)?;
            w.write_all(&(block.len() as u64).to_le_bytes())?;
            w.write_all(&block)?;
            Ok(())
        })?;
        Ok(())
    }

    /// Save in format 1 (gzip-compressed JSON), for tests of the older reader.
    #[cfg(test)]
    pub(crate) fn save_format1(&self, path: &Path) -> Result<()> {
        let file = self.file();
        dem::io::write_atomic(path, |w| {
            w.write_all(MODEL_MAGIC)?;
            w.write_all(&MODEL_VERSION_GZIP_JSON.to_le_bytes())?;
            let mut gz = flate2::write::GzEncoder::new(w, flate2::Compression::new(6));
            serde_json::to_writer(&mut gz, &file).map_err(std::io::Error::other)?;
            gz.finish()?;
            Ok(())
        })?;
        Ok(())
    }

    /// Load a model saved by [`Rom::save`].
    pub fn load(path: &Path) -> Result<Rom> {
        let f = std::fs::File::open(path).map_err(|e| RomError::io(path, e))?;
        Self::read_from(std::io::BufReader::new(f), path)
    }

    /// [`Rom::load`] without the Kriging models' training outputs, which a prediction does
    /// not read (10 MB of the 18 MB stored full-blender model): every check of
    /// [`Rom::read_from`] still applies, the predictions are the same bit for bit, and the
    /// model cannot be saved again ([`Rom::save`] refuses it; [`Rom::has_outputs`]).
    pub fn load_for_prediction(path: &Path) -> Result<Rom> {
        let f = std::fs::File::open(path).map_err(|e| RomError::io(path, e))?;
        Self::read(std::io::BufReader::new(f), path, false)
    }

    /// Whether every Kriging model holds its training outputs (false after
    /// [`Rom::load_for_prediction`]).
    pub fn has_outputs(&self) -> bool {
        self.groups.iter().all(|g| g.kriging.has_outputs())
            && self.rsd.as_ref().is_none_or(OrdinaryKriging::has_outputs)
            && self
                .transport
                .as_ref()
                .is_none_or(|t| t.kriging.iter().all(OrdinaryKriging::has_outputs))
    }

    /// [`Rom::load`] from any reader; `path` names it in errors. At most
    /// [`MAX_MODEL_JSON_BYTES`] of decompressed JSON are read, so a corrupt or hostile file
    /// (a gzip bomb) cannot make the reader allocate more than that bound plus the model it
    /// describes.
    pub fn read_from(r: impl Read + 'static, path: &Path) -> Result<Rom> {
        Self::read(r, path, true)
    }

    /// [`Rom::read_from`]; without `outputs`, the training outputs of a format-2 file are
    /// skipped ([`Rom::load_for_prediction`]).
    #[cfg_attr(
        not(test),
        deny(
            clippy::unwrap_used,
            clippy::expect_used,
            clippy::indexing_slicing,
            clippy::panic
        )
    )]
    fn read(mut r: impl Read + 'static, path: &Path, outputs: bool) -> Result<Rom> {
        let mut head = [0u8; 12];
        r.read_exact(&mut head)
            .map_err(|e| RomError::format(path, "magic", e.to_string()))?;
        if head.get(..8) != Some(MODEL_MAGIC.as_slice()) {
            return Err(RomError::format(
                path,
                "magic",
                "not a derom model (bad magic)",
            ));
        }
        let version = u32::from_le_bytes([head[8], head[9], head[10], head[11]]);
        // Whether the training outputs are left unread (format 2 without `outputs`).
        let skipped = !outputs && version == MODEL_VERSION;
        let file: RomFile = match version {
            MODEL_VERSION => {
                // The block is read as the JSON names its arrays, each straight into its
                // vector (`blob::stream_scope`): the file is not held whole in memory.
                let json = read_sized(&mut r, path, "json", MAX_MODEL_JSON_BYTES)?;
                let len = read_len(&mut r, path, "block", MAX_MODEL_BLOCK_BYTES)?;
                let reader = Box::new(r.take(len));
                let scope = if skipped {
                    crate::blob::stream_scope_without_lists(reader, len)
                } else {
                    crate::blob::stream_scope(reader, len)
                };
                let file = serde_json::from_slice(&json)
                    .map_err(|e| RomError::format(path, "model", e.to_string()))?;
                let read = scope
                    .finish()
                    .map_err(|e| RomError::format(path, "block", e.to_string()))?;
                if read != len {
                    return Err(RomError::format(
                        path,
                        "block",
                        format!("{read} of {len} bytes: the file is truncated"),
                    ));
                }
                file
            }
            MODEL_VERSION_GZIP_JSON => {
                let mut json = Vec::new();
                flate2::read::GzDecoder::new(r)
                    .take(MAX_MODEL_JSON_BYTES + 1)
                    .read_to_end(&mut json)
                    .map_err(|e| RomError::format(path, "model", e.to_string()))?;
                if json.len() as u64 > MAX_MODEL_JSON_BYTES {
                    return Err(RomError::format(
                        path,
                        "model",
                        format!("more than {MAX_MODEL_JSON_BYTES} bytes of JSON once decompressed"),
                    ));
                }
                let _scope = crate::blob::read_scope(Vec::new());
                serde_json::from_slice(&json)
                    .map_err(|e| RomError::format(path, "model", e.to_string()))?
            }
            _ => {
                return Err(RomError::Version {
                    path: path.into(),
                    found: version,
                    expected: MODEL_VERSION,
                })
            }
        };
        let bad = |f: &str, m: &str| RomError::format(path, f, m);
        if file.format != "derom-model" {
            return Err(bad("format", "expected \"derom-model\""));
        }
        file.mesh
            .check()
            .map_err(|e| RomError::format(path, "mesh", e.to_string()))?;
        let n = file.mesh.n_cells();
        if file.pca.len() != 3
            || file.active.iter().any(|&c| c >= n)
            || file.pca.iter().any(|p| p.n_vars() != file.active.len())
        {
            return Err(bad("pca/active", "inconsistent with the mesh"));
        }
        // Reconstruction reads `mean` and `scale` per variable, T² `score_var` per score.
        for (c, p) in file.pca.iter().enumerate() {
            p.check()
                .map_err(|m| RomError::format(path, format!("pca[{c}]"), m))?;
        }
        let d = file.params.inputs.dims();
        if file.input_lo.len() != d || file.input_hi.len() != d || file.t2_limit.len() != 3 {
            return Err(bad("inputs", "input ranges do not match the input set"));
        }
        let assemble = if skipped {
            OrdinaryKriging::assemble_without_outputs
        } else {
            OrdinaryKriging::assemble
        };
        let mut groups = Vec::with_capacity(file.groups.len());
        for (c, first, parts) in file.groups {
            let n_components = file.pca.get(c).map(Pca::n_components);
            let end = first.checked_add(parts.y.len());
            let inside = matches!((end, n_components), (Some(e), Some(nc)) if e <= nc);
            if c >= 3 || parts.dims != d || !inside {
                return Err(bad("groups", "score group outside its component"));
            }
            groups.push(ScoreGroup {
                comp: c,
                first,
                kriging: assemble(parts)?,
            });
        }
        if file
            .rsd
            .as_ref()
            .is_some_and(|r| r.dims != d || r.y.len() != 1)
        {
            return Err(bad(
                "rsd",
                "the RSD model needs the input set and one output",
            ));
        }
        let rsd = file.rsd.map(assemble).transpose()?;
        if let Some((pls, cols)) = &file.pls {
            // `rsd_from_scores` reads score `a` of component `c` for every column, then
            // `predict_row` the PLS means and coefficients of those columns.
            let in_scores = cols
                .iter()
                .all(|&(c, a)| file.pca.get(c).is_some_and(|p| a < p.n_components()));
            let shaped = pls.x_mean.len() == cols.len()
                && pls.coef.nrows() == cols.len()
                && pls.coef.ncols() == pls.y_mean.len()
                && !pls.y_mean.is_empty();
            if !(in_scores && shaped) {
                return Err(bad("pls", "columns or shapes inconsistent with the scores"));
            }
        }
        if file.pls.is_some() && file.pls_skipped.is_some() {
            return Err(bad("pls_skipped", "a reason to skip a PLS that is present"));
        }
        let transport = file
            .transport
            .map(|t| TransportRom::assemble_with(t, n, 3, assemble))
            .transpose()
            .map_err(|e| RomError::format(path, "transport", e.to_string()))?;
        Ok(Rom {
            transport,
            params: file.params,
            mesh: file.mesh,
            active: file.active,
            pca: file.pca,
            groups,
            rsd,
            pls: file.pls,
            pls_skipped: file.pls_skipped,
            t2_limit: file.t2_limit,
            input_lo: file.input_lo,
            input_hi: file.input_hi,
            n_train: file.n_train,
            dataset: file.dataset,
        })
    }
}

/// The length of a section (`len u64`), at most `max` bytes.
fn read_len(r: &mut impl Read, path: &Path, what: &str, max: u64) -> Result<u64> {
    let mut len = [0u8; 8];
    r.read_exact(&mut len)
        .map_err(|e| RomError::format(path, what, format!("length: {e}")))?;
    let len = u64::from_le_bytes(len);
    if len > max {
        return Err(RomError::format(
            path,
            what,
            format!("{len} bytes, more than the {max} allowed"),
        ));
    }
    Ok(len)
}

/// A length-prefixed section (`len u64 ‖ bytes`) of at most `max` bytes. The bytes are read
/// as they come, so a length beyond the file costs no allocation beyond what it holds.
fn read_sized(r: &mut impl Read, path: &Path, what: &str, max: u64) -> Result<Vec<u8>> {
    let len = read_len(r, path, what, max)?;
    // Reserve what the length announces, up to 64 MiB: a growing buffer would copy the
    // block several times, and an announced length is not trusted beyond that.
    let mut buf = Vec::with_capacity(len.min(1 << 26) as usize);
    r.take(len)
        .read_to_end(&mut buf)
        .map_err(|e| RomError::format(path, what, e.to_string()))?;
    if buf.len() as u64 != len {
        return Err(RomError::format(
            path,
            what,
            format!("{} of {len} bytes: the file is truncated", buf.len()),
        ));
    }
    Ok(buf)
}
