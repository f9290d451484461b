//! Atomic file output: write to a temporary sibling, flush and sync, then rename.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Result, RomError};

/// Write `path` atomically: the content goes to `path` + `.tmp-<pid>`, is synced, and is
/// renamed over `path` only when `fill` succeeded. A failure removes the temporary file and
/// leaves any earlier `path` untouched.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = temp_sibling(path);
    let result = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        fill(&mut f)?;
        f.flush()?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        RomError::io(path, e)
    })
}

/// The temporary name used for `path` while it is written.
pub fn temp_sibling(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(".tmp-{}", std::process::id()));
    path.with_file_name(name)
}
