//! Atomic file output: write to a temporary sibling, flush and sync, then rename.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{DemError, Result};

/// Write `path` atomically: the content goes to `path` + `.tmp-<pid>`, is synced, and is
/// renamed over `path` only when `fill` succeeded. A failure removes the temporary file and
/// leaves any earlier `path` untouched. Temporary siblings left by processes that were
/// killed while writing `path` are removed first (on Linux, where `/proc` tells).
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    remove_dead_siblings(path);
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
        DemError::io(path, e)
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

/// Whether process `pid` is running (Linux: `/proc/PID` exists); the liveness rule of every
/// temporary file or folder left by a writer (here and in the CLI's staged output folders).
pub fn pid_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// Remove `path.tmp-PID` files whose process is gone.
fn remove_dead_siblings(path: &Path) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else {
        return;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let prefix = format!("{}.tmp-", name.to_string_lossy());
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let n = e.file_name();
        let n = n.to_string_lossy();
        let pid = n.strip_prefix(&prefix).and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid {
            if pid != std::process::id() && !pid_alive(pid) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leftovers_of_dead_writers_are_removed_and_a_failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.drds");
        std::fs::write(&p, b"old").unwrap();
        // pid_max on Linux is at most 2^22: this process cannot exist.
        let dead = dir.path().join("a.drds.tmp-4194399");
        std::fs::write(&dead, b"half").unwrap();
        let e = write_atomic(&p, |_| Err(std::io::Error::other("disk full")));
        assert!(e.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert!(!dead.exists());
        assert!(!temp_sibling(&p).exists());
        write_atomic(&p, |w| w.write_all(b"new")).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().flatten().collect();
        assert_eq!(names.len(), 1);
    }
}
