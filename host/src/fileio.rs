//! Writing files and folders so that a crash or an error never leaves a
//! half-written one behind: everything goes to a temporary sibling first and
//! is renamed into place.
//!
//! A temporary sibling is named `.<name>.tmp-<pid>` (or `.old-<pid>`). One
//! left behind by a run that was killed is removed by the next run that
//! writes the same output, once its process is gone. The live ones are
//! listed, so that a binary's signal handler can remove them before it
//! exits ([`remove_live_temporaries`]); the library installs no handler.

use std::fs::{self, File};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use sha2::{Digest, Sha256};

use crate::{Error, Result};

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".to_owned())
}

pub(crate) fn sibling(path: &Path, tag: &str) -> PathBuf {
    path.with_file_name(format!(".{}.{tag}-{}", file_name(path), std::process::id()))
}

/// Temporaries this process is writing now.
static LIVE: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn live() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    LIVE.lock().unwrap_or_else(|p| p.into_inner())
}

/// A temporary, listed while it lives.
pub(crate) struct Temporary(PathBuf);

impl Temporary {
    pub(crate) fn new(path: PathBuf) -> Temporary {
        live().push(path.clone());
        Temporary(path)
    }
}

impl Drop for Temporary {
    fn drop(&mut self) {
        live().retain(|p| p != &self.0);
    }
}

/// Removes every temporary file and staging folder this process is writing
/// now; for a signal handler, just before the process exits (the outputs
/// themselves are never half-written, so nothing else needs undoing).
pub fn remove_live_temporaries() {
    for p in live().drain(..) {
        let _ = fs::remove_dir_all(&p).or_else(|_| fs::remove_file(&p));
    }
}

#[cfg(target_os = "linux")]
fn process_alive(pid: u32) -> bool {
    Path::new("/proc").join(pid.to_string()).exists()
}

#[cfg(not(target_os = "linux"))]
fn process_alive(_pid: u32) -> bool {
    // Without /proc, assume the owner may still be running.
    true
}

/// Removes the temporaries of `path` left behind by runs whose process is
/// gone (killed, or cut off by power loss).
pub(crate) fn clean_stale(path: &Path) {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let prefix = format!(".{}.", file_name(path));
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = name.strip_prefix(&prefix) else {
            continue;
        };
        let pid = ["tmp-", "old-"]
            .iter()
            .find_map(|t| rest.strip_prefix(t))
            .and_then(|p| p.parse::<u32>().ok());
        if pid.is_some_and(|p| p != std::process::id() && !process_alive(p)) {
            let p = e.path();
            let _ = fs::remove_dir_all(&p).or_else(|_| fs::remove_file(&p));
        }
    }
}

/// Writes `path` through a temporary sibling: `write` fills the file, which
/// is synced and renamed over `path` only if it succeeded.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    clean_stale(path);
    let tmp = sibling(path, "tmp");
    let _listed = Temporary::new(tmp.clone());
    let result = (|| {
        let mut file = File::create(&tmp)?;
        {
            let mut buf = std::io::BufWriter::new(&mut file);
            write(&mut buf)?;
            buf.flush()?;
        }
        file.sync_all()?;
        fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        Error::io(path, "cannot write", e)
    })
}

/// Like [`write_atomic`], for writers that need a seekable file.
pub fn write_atomic_file(
    path: &Path,
    write: impl FnOnce(&mut File) -> std::io::Result<()>,
) -> Result<()> {
    clean_stale(path);
    let tmp = sibling(path, "tmp");
    let _listed = Temporary::new(tmp.clone());
    let result = (|| {
        let mut file = File::create(&tmp)?;
        write(&mut file)?;
        file.sync_all()?;
        fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        Error::io(path, "cannot write", e)
    })
}

/// A folder being built beside its final place.
pub struct StagedDir {
    tmp: PathBuf,
    target: PathBuf,
    done: bool,
    _listed: Temporary,
}

impl StagedDir {
    /// Refuses an existing non-empty `target` unless `force`.
    pub fn new(target: &Path, force: bool) -> Result<StagedDir> {
        if let Ok(mut entries) = fs::read_dir(target) {
            if entries.next().is_some() && !force {
                return Err(Error::Usage(format!(
                    "{} exists and is not empty; set `force` to replace it",
                    target.display()
                )));
            }
        } else if target.exists() {
            return Err(Error::Usage(format!(
                "{} exists and is not a folder",
                target.display()
            )));
        }
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(|e| Error::io(parent, "cannot create", e))?;
        }
        clean_stale(target);
        let tmp = sibling(target, "tmp");
        let _ = fs::remove_dir_all(&tmp);
        let listed = Temporary::new(tmp.clone());
        fs::create_dir(&tmp)
            .map_err(|e| Error::io(target, "cannot create its staging folder", e))?;
        Ok(StagedDir {
            tmp,
            target: target.to_owned(),
            done: false,
            _listed: listed,
        })
    }

    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Moves the staged folder into place, replacing what was there.
    pub fn commit(mut self) -> Result<()> {
        let old = sibling(&self.target, "old");
        let had_old = self.target.exists();
        if had_old {
            fs::rename(&self.target, &old)
                .map_err(|e| Error::io(&self.target, "cannot move aside", e))?;
        }
        if let Err(e) = fs::rename(&self.tmp, &self.target) {
            if had_old {
                let _ = fs::rename(&old, &self.target);
            }
            return Err(Error::io(&self.target, "cannot move into place", e));
        }
        if had_old {
            let _ = fs::remove_dir_all(&old);
        }
        self.done = true;
        Ok(())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.done {
            let _ = fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Hex sha256 of a file's bytes.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file
            .read(&mut buf)
            .map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex::encode(hasher.finalize()))
}

pub fn sha256_bytes(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}
