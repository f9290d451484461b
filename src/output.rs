//! Output folders written atomically.
//!
//! A result folder `DIR` is built as the hidden sibling `.DIR.tmp-PID` and renamed into
//! place when complete: an earlier `DIR` is first renamed to `.DIR.old-PID`, then removed.
//! A run that fails or is interrupted leaves the earlier result untouched, and at most a
//! hidden temporary folder, which the next run removes once its process is gone
//! ([`dem::io::pid_alive`]; single files are written by [`dem::io::write_atomic`]).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

/// A folder under construction.
pub struct Staged {
    final_dir: PathBuf,
    tmp: PathBuf,
    done: bool,
}

pub(crate) use dem::io::pid_alive;

fn hidden(final_dir: &Path, tag: &str, pid: u32) -> anyhow::Result<PathBuf> {
    let name = final_dir
        .file_name()
        .with_context(|| format!("output folder {} has no name", final_dir.display()))?;
    let parent = final_dir.parent().unwrap_or(Path::new("."));
    Ok(parent.join(format!(".{}.{tag}-{pid}", name.to_string_lossy())))
}

/// Remove leftovers `.NAME.tmp-PID` / `.NAME.old-PID` of processes that are gone.
fn clean_leftovers(final_dir: &Path) {
    let (Some(name), Some(parent)) = (final_dir.file_name(), final_dir.parent()) else {
        return;
    };
    let parent = if parent.as_os_str().is_empty() {
        Path::new(".")
    } else {
        parent
    };
    let prefix = format!(".{}.", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for e in entries.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = n.strip_prefix(&prefix) else {
            continue;
        };
        let pid = rest
            .strip_prefix("tmp-")
            .or_else(|| rest.strip_prefix("old-"))
            .and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid {
            if pid != std::process::id() && !pid_alive(pid) {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
}

impl Staged {
    /// Start building `final_dir`.
    pub fn new(final_dir: &Path) -> anyhow::Result<Self> {
        let parent = final_dir.parent().unwrap_or(Path::new("."));
        let parent = if parent.as_os_str().is_empty() {
            Path::new(".")
        } else {
            parent
        };
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating output folder {}", parent.display()))?;
        if final_dir.exists() && !final_dir.is_dir() {
            bail!("output {}: exists and is not a folder", final_dir.display());
        }
        clean_leftovers(final_dir);
        let tmp = hidden(final_dir, "tmp", std::process::id())?;
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
        }
        std::fs::create_dir(&tmp)
            .with_context(|| format!("output folder {}: cannot write", parent.display()))?;
        Ok(Self {
            final_dir: final_dir.to_path_buf(),
            tmp,
            done: false,
        })
    }

    /// The folder to write into.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Write `bytes` to `name` inside the staged folder.
    pub fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> anyhow::Result<()> {
        let p = self.tmp.join(name);
        if let Some(d) = p.parent() {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        std::fs::write(&p, bytes).with_context(|| {
            format!(
                "writing {} (staged in {}; the earlier result is kept)",
                self.final_dir.join(name).display(),
                self.tmp.display()
            )
        })
    }

    /// Move the finished folder into place (replacing an earlier one).
    pub fn commit(mut self) -> anyhow::Result<PathBuf> {
        let old = hidden(&self.final_dir, "old", std::process::id())?;
        let had_old = self.final_dir.exists();
        if had_old {
            std::fs::rename(&self.final_dir, &old).with_context(|| {
                format!("moving the earlier {} aside", self.final_dir.display())
            })?;
        }
        if let Err(e) = std::fs::rename(&self.tmp, &self.final_dir) {
            if had_old {
                let _ = std::fs::rename(&old, &self.final_dir);
            }
            return Err(e).with_context(|| format!("renaming into {}", self.final_dir.display()));
        }
        self.done = true;
        if had_old {
            let _ = std::fs::remove_dir_all(&old);
        }
        Ok(self.final_dir.clone())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commit_replaces_and_drop_leaves_the_old_result() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("res");
        std::fs::create_dir(&out).unwrap();
        std::fs::write(out.join("a.txt"), "old").unwrap();
        {
            let s = Staged::new(&out).unwrap();
            s.write("a.txt", "new").unwrap();
            // dropped without commit
        }
        assert_eq!(std::fs::read_to_string(out.join("a.txt")).unwrap(), "old");
        let s = Staged::new(&out).unwrap();
        s.write("a.txt", "new").unwrap();
        s.commit().unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a.txt")).unwrap(), "new");
        let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().flatten().collect();
        assert_eq!(left.len(), 1, "only the result folder remains");
    }
}
