//! A plugin runs inside the planner, so, as ssh does with loose key files,
//! the host refuses one that anybody could have replaced: a world-writable
//! file, or a world-writable folder holding it. A symbolic link is judged
//! by the file it resolves to and that file's real folder, as well as the
//! folder the link sits in: a link in a safe folder pointing into a
//! world-writable one is refused. Ancestors further up (such as `/tmp`)
//! are not judged.

use std::path::Path;

/// `Some(reason)` when `file` or its folder, or the file it resolves to or
/// that file's folder, is writable by every user.
#[cfg(unix)]
pub fn world_writable(file: &Path) -> Option<String> {
    if let Some(reason) = judged(file) {
        return Some(reason);
    }
    match std::fs::canonicalize(file) {
        Ok(real) if real != file => judged(&real)
            .map(|r| format!("{} resolves to {}, and {r}", file.display(), real.display())),
        Ok(_) => None,
        Err(e) => Some(format!("cannot resolve {}: {e}", file.display())),
    }
}

#[cfg(unix)]
fn judged(file: &Path) -> Option<String> {
    use std::os::unix::fs::PermissionsExt;
    let mode = |p: &Path| std::fs::metadata(p).ok().map(|m| m.permissions().mode());
    if let Some(m) = mode(file) {
        if m & 0o002 != 0 {
            return Some(format!(
                "the file is world-writable (mode {:o}); run `chmod o-w {}`",
                m & 0o7777,
                file.display()
            ));
        }
    }
    let dir = file
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if let Some(m) = mode(dir) {
        if m & 0o002 != 0 {
            return Some(format!(
                "its folder {} is world-writable (mode {:o}); move the plugin or run `chmod o-w` on the folder",
                dir.display(),
                m & 0o7777
            ));
        }
    }
    None
}

#[cfg(not(unix))]
pub fn world_writable(_file: &Path) -> Option<String> {
    None
}
