//! Streaming reader of LIGGGHTS `dump custom` text files.
//!
//! A frame is nine header lines and then one line per particle:
//! ```text
//! ITEM: TIMESTEP
//! 2000
//! ITEM: NUMBER OF ATOMS
//! 234
//! ITEM: BOX BOUNDS pp ff ff
//! 0 0.04
//! -0.02 0.02
//! -0.02 0.02
//! ITEM: ATOMS id type x y z vx vy vz radius
//! 1 2 0.00621857 0.00750729 -0.0145653 0.272276 0.0235597 0.0304863 0.0025
//! ...
//! ```
//! The `ITEM: ATOMS` line names the columns; they may come in any order and extra columns
//! are ignored, but `id type x y z vx vy vz radius` must all be there. Frames may be
//! concatenated in one file or written one file per frame (a `*` in the dump name, which
//! LIGGGHTS replaces by the timestep). Files starting with the gzip magic are decompressed
//! on the fly. Positions are in m, velocities in m/s, radii in m (LIGGGHTS `units si`).
//!
//! The reader holds one frame at a time. It never trusts a count from the file for an
//! allocation: at most [`MAX_PREALLOC`] particles are reserved before they are read, and a
//! line longer than [`MAX_LINE_BYTES`] is refused.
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

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use crate::error::{DemError, Result};

/// Longest line accepted (bytes).
pub const MAX_LINE_BYTES: usize = 1 << 20;
/// Most particles reserved in advance from a frame's `NUMBER OF ATOMS` line.
pub const MAX_PREALLOC: usize = 1 << 16;

/// One particle of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Particle {
    /// LIGGGHTS atom id (unique while the particle exists).
    pub id: u64,
    /// LIGGGHTS atom type (material 1 or 2 in the blender decks).
    pub atom_type: u32,
    /// Position (m).
    pub pos: [f64; 3],
    /// Velocity (m/s).
    pub vel: [f64; 3],
    /// Radius (m).
    pub radius: f64,
}

/// The simulation box of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Bounds {
    /// Lower corner (m).
    pub lo: [f64; 3],
    /// Upper corner (m).
    pub hi: [f64; 3],
    /// Boundary flags per axis as LIGGGHTS writes them (`pp`, `ff`, `fs`, `mm`, ...).
    pub flags: [String; 3],
    /// Tilt factors `xy xz yz` (m) of a triclinic box, `None` for an orthogonal box.
    pub tilt: Option<[f64; 3]>,
}

impl Bounds {
    /// Whether axis `k` (0 = x) is periodic.
    pub fn periodic(&self, k: usize) -> bool {
        self.flags.get(k).is_some_and(|f| f.starts_with('p'))
    }
}

/// One dump frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Timestep number (simulated time is `timestep · dt`).
    pub timestep: u64,
    /// Simulation box.
    pub bounds: Bounds,
    /// Particles in file order.
    pub particles: Vec<Particle>,
}

/// Required columns; [`ColumnMap::slot`] indexes this list.
const REQUIRED: [&str; 9] = ["id", "type", "x", "y", "z", "vx", "vy", "vz", "radius"];

/// Where the required columns sit in an `ITEM: ATOMS` line.
#[derive(Debug, Clone)]
struct ColumnMap {
    /// For each column of the line, which required field it holds.
    slot: Vec<Option<usize>>,
    n_cols: usize,
}

impl ColumnMap {
    fn parse(names: &[&str]) -> std::result::Result<ColumnMap, String> {
        let mut slot = vec![None; names.len()];
        for (k, req) in REQUIRED.iter().enumerate() {
            // `position` finds a column of `names`, so `get_mut` always finds its slot.
            match names
                .iter()
                .position(|n| n == req)
                .and_then(|p| slot.get_mut(p))
            {
                Some(s) => *s = Some(k),
                None => {
                    return Err(format!(
                        "ITEM: ATOMS lacks column `{req}` (need {}; found {})",
                        REQUIRED.join(" "),
                        names.join(" ")
                    ))
                }
            }
        }
        Ok(ColumnMap {
            slot,
            n_cols: names.len(),
        })
    }
}

/// Read one line into `buf` (without the line end). `Ok(false)` at end of input.
fn read_line_bounded(r: &mut dyn BufRead, buf: &mut Vec<u8>) -> std::io::Result<Option<()>> {
    buf.clear();
    let n = r.take(MAX_LINE_BYTES as u64 + 1).read_until(b'\n', buf)?;
    if n == 0 {
        return Ok(None);
    }
    if buf.last() == Some(&b'\n') {
        buf.pop();
        if buf.last() == Some(&b'\r') {
            buf.pop();
        }
    } else if buf.len() > MAX_LINE_BYTES {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("line longer than {MAX_LINE_BYTES} bytes"),
        ));
    }
    Ok(Some(()))
}

/// Line-numbered, length-bounded text lines of one file.
pub(crate) struct Lines {
    path: PathBuf,
    reader: Box<dyn BufRead + Send>,
    buf: Vec<u8>,
    line: u64,
}

impl Lines {
    /// Open `path`, decompressing gzip (detected by its magic bytes).
    pub(crate) fn open(path: &Path) -> Result<Lines> {
        let f = File::open(path).map_err(|e| DemError::io(path, e))?;
        Self::sniff(path, f)
    }

    /// Lines of `source`, decompressed when it starts with the gzip magic.
    pub(crate) fn sniff(path: &Path, source: impl Read + Send + 'static) -> Result<Lines> {
        let mut br = BufReader::with_capacity(1 << 16, source);
        let magic = br.fill_buf().map_err(|e| DemError::io(path, e))?;
        let reader: Box<dyn BufRead + Send> = if magic.starts_with(&[0x1f, 0x8b]) {
            Box::new(BufReader::with_capacity(
                1 << 16,
                flate2::bufread::MultiGzDecoder::new(br),
            ))
        } else {
            Box::new(br)
        };
        Ok(Self::from_reader(path, reader))
    }

    /// Lines of any reader; `path` names it in errors.
    pub(crate) fn from_reader(path: &Path, reader: Box<dyn BufRead + Send>) -> Lines {
        Lines {
            path: path.to_path_buf(),
            reader,
            buf: Vec::new(),
            line: 0,
        }
    }

    /// The next line, trimmed of trailing white space, or `None` at end of file.
    pub(crate) fn next_line(&mut self) -> Result<Option<&str>> {
        let got = read_line_bounded(&mut *self.reader, &mut self.buf).map_err(|e| {
            if e.kind() == std::io::ErrorKind::InvalidData {
                DemError::format(&self.path, format!("line {}", self.line + 1), e.to_string())
            } else {
                DemError::io(&self.path, e)
            }
        })?;
        if got.is_none() {
            return Ok(None);
        }
        self.line += 1;
        let s = std::str::from_utf8(&self.buf).map_err(|_| {
            DemError::format(&self.path, format!("line {}", self.line), "not UTF-8 text")
        })?;
        Ok(Some(s.trim_end()))
    }

    /// Number of the line last returned (1-based).
    pub(crate) fn line_no(&self) -> u64 {
        self.line
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    pub(crate) fn err(&self, msg: impl Into<String>) -> DemError {
        DemError::format(&self.path, format!("line {}", self.line), msg)
    }
}

/// Streaming frame reader of one dump file (any number of concatenated frames).
pub struct DumpReader {
    lines: Lines,
    done: bool,
}

impl DumpReader {
    /// Open a dump file (plain or gzip).
    pub fn open(path: &Path) -> Result<DumpReader> {
        Ok(DumpReader {
            lines: Lines::open(path)?,
            done: false,
        })
    }

    /// Read dump text from any reader; `name` labels it in errors.
    pub fn from_reader(name: &Path, reader: Box<dyn BufRead + Send>) -> DumpReader {
        DumpReader {
            lines: Lines::from_reader(name, reader),
            done: false,
        }
    }

    /// Read dump text, plain or gzip (detected by its magic bytes), from any byte source;
    /// `name` labels it in errors.
    pub fn from_source(name: &Path, source: impl Read + Send + 'static) -> Result<DumpReader> {
        Ok(DumpReader {
            lines: Lines::sniff(name, source)?,
            done: false,
        })
    }

    /// The file this reader reads.
    pub fn path(&self) -> &Path {
        self.lines.path()
    }

    fn expect_line(&mut self, what: &str) -> Result<String> {
        match self.lines.next_line()? {
            Some(l) => Ok(l.to_string()),
            None => Err(DemError::format(
                self.lines.path(),
                format!("line {}", self.lines.line_no() + 1),
                format!("file ends where {what} was expected"),
            )),
        }
    }

    fn expect_item(&mut self, item: &str) -> Result<String> {
        let l = self.expect_line(&format!("`ITEM: {item}`"))?;
        let rest = l.trim_start().strip_prefix("ITEM:").map(str::trim_start);
        match rest.and_then(|r| r.strip_prefix(item)) {
            Some(r) => Ok(r.trim().to_string()),
            None => Err(self
                .lines
                .err(format!("expected `ITEM: {item}`, found {:?}", clip(&l)))),
        }
    }

    fn expect_uint(&mut self, what: &str) -> Result<u64> {
        let l = self.expect_line(what)?;
        l.trim().parse::<u64>().map_err(|_| {
            self.lines
                .err(format!("expected {what}, found {:?}", clip(&l)))
        })
    }

    /// The next frame, `Ok(None)` at the end of the file.
    pub fn next_frame(&mut self) -> Result<Option<Frame>> {
        if self.done {
            return Ok(None);
        }
        // Skip blank lines between frames; end of file here is a clean end.
        let first = loop {
            match self.lines.next_line()? {
                None => {
                    self.done = true;
                    return Ok(None);
                }
                Some(l) if l.trim().is_empty() => continue,
                Some(l) => break l.to_string(),
            }
        };
        let result = self.frame_after_first_line(&first);
        if result.is_err() {
            self.done = true;
        }
        result.map(Some)
    }

    fn frame_after_first_line(&mut self, first: &str) -> Result<Frame> {
        let is_ts = first
            .trim_start()
            .strip_prefix("ITEM:")
            .is_some_and(|r| r.trim() == "TIMESTEP");
        if !is_ts {
            return Err(self.lines.err(format!(
                "expected `ITEM: TIMESTEP`, found {:?}",
                clip(first)
            )));
        }
        let timestep = self.expect_uint("the timestep (a non-negative integer)")?;
        self.expect_item("NUMBER OF ATOMS")?;
        let n = self.expect_uint("the number of atoms (a non-negative integer)")?;
        let flags_text = self.expect_item("BOX BOUNDS")?;
        let words: Vec<&str> = flags_text.split_whitespace().collect();
        let (triclinic, flag_words) = match words.as_slice() {
            ["xy", "xz", "yz", rest @ ..] => (true, rest.to_vec()),
            rest => (false, rest.to_vec()),
        };
        let flags: [String; 3] = match flag_words.as_slice() {
            [] => ["pp".into(), "pp".into(), "pp".into()],
            [a, b, c] => [a.to_string(), b.to_string(), c.to_string()],
            _ => {
                return Err(self.lines.err(format!(
                    "expected three boundary flags (like `pp ff ff`) after BOX BOUNDS, found {:?}",
                    clip(&flags_text)
                )))
            }
        };
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        let mut tilt = [0.0; 3];
        let axes = lo.iter_mut().zip(hi.iter_mut()).zip(tilt.iter_mut());
        for (k, ((lo_k, hi_k), tilt_k)) in axes.enumerate() {
            let l = self.expect_line("a box bounds line")?;
            let v: Vec<&str> = l.split_whitespace().collect();
            let (a, b, c) = match (v.as_slice(), triclinic) {
                (&[a, b], false) => (a, b, None),
                (&[a, b, c], true) => (a, b, Some(c)),
                _ => {
                    let need = if triclinic { 3 } else { 2 };
                    return Err(self.lines.err(format!(
                        "expected {need} numbers (box bounds of axis {k}), found {:?}",
                        clip(&l)
                    )));
                }
            };
            let num = |s: &str| -> Result<f64> {
                s.parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        self.lines
                            .err(format!("box bound {s:?} is not a finite number"))
                    })
            };
            *lo_k = num(a)?;
            *hi_k = num(b)?;
            if let Some(c) = c {
                *tilt_k = num(c)?;
            }
        }
        let cols_text = self.expect_item("ATOMS")?;
        let names: Vec<&str> = cols_text.split_whitespace().collect();
        let map = ColumnMap::parse(&names).map_err(|m| self.lines.err(m))?;
        let mut particles = Vec::with_capacity((n as usize).min(MAX_PREALLOC));
        for i in 0..n {
            let l = match self.lines.next_line()? {
                Some(l) => l,
                None => {
                    return Err(DemError::format(
                        self.lines.path(),
                        format!("line {}", self.lines.line_no() + 1),
                        format!("file ends after {i} of the {n} atoms of timestep {timestep}"),
                    ))
                }
            };
            let p = parse_atom(l, &map).map_err(|m| {
                DemError::format(
                    self.lines.path(),
                    format!("line {}", self.lines.line_no()),
                    format!("atom {} of {n} (timestep {timestep}): {m}", i + 1),
                )
            })?;
            particles.push(p);
        }
        Ok(Frame {
            timestep,
            bounds: Bounds {
                lo,
                hi,
                flags,
                tilt: triclinic.then_some(tilt),
            },
            particles,
        })
    }
}

impl Iterator for DumpReader {
    type Item = Result<Frame>;
    fn next(&mut self) -> Option<Result<Frame>> {
        self.next_frame().transpose()
    }
}

fn parse_atom(line: &str, map: &ColumnMap) -> std::result::Result<Particle, String> {
    // Fields of interest by column, each with its column name; the rest is skipped.
    let mut fields: [(&str, &str); 9] = REQUIRED.map(|name| (name, ""));
    let mut n = 0usize;
    for (c, w) in line.split_whitespace().enumerate() {
        n = c + 1;
        // `slot` holds indices into `REQUIRED`, the same length as `fields`.
        if let Some(f) = map
            .slot
            .get(c)
            .copied()
            .flatten()
            .and_then(|k| fields.get_mut(k))
        {
            f.1 = w;
        }
    }
    if n != map.n_cols {
        return Err(format!(
            "expected {} columns as the ATOMS header says, found {n}",
            map.n_cols
        ));
    }
    let int = |(name, s): (&str, &str)| -> std::result::Result<u64, String> {
        s.parse::<u64>().or_else(|_| {
            // Some writers print integers in float form ("12.0"); accept exact ones.
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0 && v.fract() == 0.0 && *v < 9.0e15)
                .map(|v| v as u64)
                .ok_or_else(|| format!("column `{name}` = {s:?} is not a non-negative integer"))
        })
    };
    let num = |(name, s): (&str, &str)| -> std::result::Result<f64, String> {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("column `{name}` = {s:?} is not a finite number"))
    };
    let [id, ty, x, y, z, vx, vy, vz, radius] = fields;
    let atom_type = int(ty)?;
    let atom_type =
        u32::try_from(atom_type).map_err(|_| format!("atom type {atom_type} too large"))?;
    Ok(Particle {
        id: int(id)?,
        atom_type,
        pos: [num(x)?, num(y)?, num(z)?],
        vel: [num(vx)?, num(vy)?, num(vz)?],
        radius: num(radius)?,
    })
}

fn clip(s: &str) -> String {
    if s.len() <= 80 {
        s.to_string()
    } else {
        // The longest prefix of at most 80 bytes that ends on a character boundary.
        let head = (0..=80)
            .rev()
            .find_map(|end| s.get(..end))
            .unwrap_or_default();
        format!("{head}...")
    }
}

/// The files a dump name stands for, in timestep order.
///
/// A name without `*` is that one file. A `*` in the file-name part (not in the folders)
/// matches any run of characters; the matches are sorted in natural order (runs of digits
/// compare as numbers, so `dump_*.txt`, `*.dump` over `full_200.dump`, `full_1000.dump`,
/// ... all come in timestep order). No match is an error.
pub fn dump_files(pattern: &Path) -> Result<Vec<PathBuf>> {
    let name = pattern
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| DemError::format(pattern, "dump", "no usable file name"))?;
    if let Some(dir) = pattern.parent().and_then(|d| d.to_str()) {
        if dir.contains('*') {
            return Err(DemError::format(
                pattern,
                "dump",
                "`*` is only allowed in the file name, not in folders",
            ));
        }
    }
    let Some((prefix, suffix)) = name.split_once('*') else {
        return Ok(vec![pattern.to_path_buf()]);
    };
    if suffix.contains('*') {
        return Err(DemError::format(pattern, "dump", "more than one `*`"));
    }
    let dir = match pattern.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let rd = std::fs::read_dir(&dir).map_err(|e| DemError::io(&dir, e))?;
    let mut found: Vec<(String, PathBuf)> = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| DemError::io(&dir, e))?;
        let fname = entry.file_name();
        let Some(f) = fname.to_str() else { continue };
        if f.len() >= prefix.len() + suffix.len() && f.starts_with(prefix) && f.ends_with(suffix) {
            let is_file = entry.file_type().map(|t| !t.is_dir()).unwrap_or(false);
            if is_file {
                found.push((f.to_string(), dir.join(f)));
            }
        }
    }
    if found.is_empty() {
        return Err(DemError::format(
            pattern,
            "dump",
            "no file matches this pattern",
        ));
    }
    found.sort_by(|a, b| natural_cmp(&a.0, &b.0).then_with(|| a.0.cmp(&b.0)));
    Ok(found.into_iter().map(|f| f.1).collect())
}

/// Natural order: digit runs compare as numbers (of any length), other text bytewise.
fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    use std::cmp::Ordering;
    let (mut a, mut b) = (a.as_bytes(), b.as_bytes());
    while let (Some((&ca, ra)), Some((&cb, rb))) = (a.split_first(), b.split_first()) {
        if ca.is_ascii_digit() && cb.is_ascii_digit() {
            let (da, ra) = split_digits(a);
            let (db, rb) = split_digits(b);
            let (da, db) = (trim_zeros(da), trim_zeros(db));
            let o = da.len().cmp(&db.len()).then_with(|| da.cmp(db));
            if o != Ordering::Equal {
                return o;
            }
            (a, b) = (ra, rb);
        } else {
            let o = ca.cmp(&cb);
            if o != Ordering::Equal {
                return o;
            }
            (a, b) = (ra, rb);
        }
    }
    a.len().cmp(&b.len())
}

/// The leading run of ASCII digits of `s` and the rest.
fn split_digits(s: &[u8]) -> (&[u8], &[u8]) {
    let n = s
        .iter()
        .position(|c| !c.is_ascii_digit())
        .unwrap_or(s.len());
    s.split_at_checked(n).unwrap_or((s, &[]))
}

fn trim_zeros(mut d: &[u8]) -> &[u8] {
    while let [b'0', rest @ ..] = d {
        d = rest;
    }
    d
}

/// Frames of several dump files in sequence, one file open at a time.
pub struct DumpFrames {
    files: std::vec::IntoIter<PathBuf>,
    current: Option<DumpReader>,
    failed: bool,
}

impl DumpFrames {
    /// Frames of `files` in the given order.
    pub fn new(files: Vec<PathBuf>) -> DumpFrames {
        DumpFrames {
            files: files.into_iter(),
            current: None,
            failed: false,
        }
    }

    /// Frames of the files a dump name stands for (see [`dump_files`]).
    pub fn from_pattern(pattern: &Path) -> Result<DumpFrames> {
        Ok(Self::new(dump_files(pattern)?))
    }
}

impl Iterator for DumpFrames {
    /// A frame and the file it came from.
    type Item = Result<(Frame, PathBuf)>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            if self.current.is_none() {
                let path = self.files.next()?;
                match DumpReader::open(&path) {
                    Ok(r) => self.current = Some(r),
                    Err(e) => {
                        self.failed = true;
                        return Some(Err(e));
                    }
                }
            }
            let r = self.current.as_mut()?;
            match r.next_frame() {
                Ok(Some(f)) => return Some(Ok((f, r.path().to_path_buf()))),
                Ok(None) => self.current = None,
                Err(e) => {
                    self.failed = true;
                    return Some(Err(e));
                }
            }
        }
    }
}

#[cfg(test)]
// Parsed values are compared exactly: the text "0.04" must parse to the f64 0.04.
#[allow(clippy::float_cmp)]
mod tests;
