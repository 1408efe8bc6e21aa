//! Finding and loading plugins. Each candidate file is loaded on its own; a
//! file that fails any check stays listed with the reason, and the rest of
//! the run goes on.
//!
//! Search order (the first plugin of a name wins, later ones are listed as
//! shadowed): every folder of [`DiscoveryOptions::plugin_dirs`] (the CLI's
//! `--plugin-dir`), then `OODTOOL_PLUGIN_PATH` (`:`-separated), then the
//! per-user data folder (`$XDG_DATA_HOME/oodtool/plugins`, usually
//! `~/.local/share/oodtool/plugins`), then the folder that holds the running
//! executable. How a filter chooses between this order and folders of its
//! own ([`crate::filter::PluginSearch`]), in every binding, is the one rule
//! documented in `host/EMBEDDING.md` ("Finding plugins").

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use oodtool_sdk::PluginLibrary;

use crate::permissions::world_writable;
use crate::{Error, Result, BUILTIN_SURROGATES};

pub const PLUGIN_PATH_ENV: &str = "OODTOOL_PLUGIN_PATH";

#[derive(Debug, Clone, Default)]
pub struct DiscoveryOptions {
    pub plugin_dirs: Vec<PathBuf>,
    /// Paths from `OODTOOL_PLUGIN_PATH`; `None` reads the environment.
    pub env_path: Option<String>,
    pub skip_user_dir: bool,
    pub skip_exe_dir: bool,
    /// Load plugins even when they or their folder are world-writable. For
    /// a filter, [`crate::filter::FilterOptions::allow_world_writable`]
    /// decides instead: this field of a [`crate::filter::PluginSearch`]'s
    /// options is not read.
    pub allow_world_writable: bool,
}

/// Where in the search order a folder came from (the CLI labels them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// One of [`DiscoveryOptions::plugin_dirs`].
    PluginDir,
    EnvPath,
    UserDir,
    ExeDir,
}

#[derive(Debug, Clone)]
pub enum Status {
    Loaded(PluginLibrary),
    Rejected(String),
    /// Another plugin of the same name came first in the search order.
    Shadowed(PathBuf),
}

#[derive(Debug, Clone)]
pub struct Entry {
    pub path: PathBuf,
    pub origin: Origin,
    pub status: Status,
}

impl Entry {
    pub fn library(&self) -> Option<&PluginLibrary> {
        match &self.status {
            Status::Loaded(lib) => Some(lib),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct Registry {
    pub searched: Vec<(PathBuf, Origin)>,
    pub entries: Vec<Entry>,
}

fn is_shared_library(path: &Path) -> bool {
    let suffix = std::env::consts::DLL_SUFFIX.trim_start_matches('.');
    path.is_file() && path.extension().is_some_and(|e| e == suffix)
}

/// A shared library that does not name the plugin root symbol is some other
/// library (the Python extension, the C library), passed over in silence.
fn could_be_plugin(path: &Path) -> bool {
    #[cfg(target_os = "linux")]
    {
        crate::elfcheck::names_symbol(path, oodtool_sdk::abi::ROOT_SYMBOL) != Some(false)
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = path;
        true
    }
}

pub fn search_dirs(opts: &DiscoveryOptions) -> Vec<(PathBuf, Origin)> {
    let mut dirs: Vec<(PathBuf, Origin)> = Vec::new();
    dirs.extend(
        opts.plugin_dirs
            .iter()
            .map(|d| (d.clone(), Origin::PluginDir)),
    );
    let env = opts
        .env_path
        .clone()
        .or_else(|| std::env::var(PLUGIN_PATH_ENV).ok())
        .unwrap_or_default();
    dirs.extend(
        std::env::split_paths(&env)
            .filter(|p| !p.as_os_str().is_empty())
            .map(|p| (p, Origin::EnvPath)),
    );
    if !opts.skip_user_dir {
        if let Some(d) = dirs::data_dir() {
            dirs.push((d.join("oodtool").join("plugins"), Origin::UserDir));
        }
    }
    if !opts.skip_exe_dir {
        if let Some(d) = std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(Path::to_owned))
        {
            dirs.push((d, Origin::ExeDir));
        }
    }
    let mut seen = Vec::new();
    dirs.retain(|(d, _)| {
        let key = fs::canonicalize(d).unwrap_or_else(|_| d.clone());
        if seen.contains(&key) {
            false
        } else {
            seen.push(key);
            true
        }
    });
    dirs
}

/// Loads one file, applying the permission check first.
pub fn load_one(path: &Path, allow_world_writable: bool) -> Status {
    if !allow_world_writable {
        if let Some(reason) = world_writable(path) {
            return Status::Rejected(format!(
                "refused: {reason} (pass --allow-world-writable to load it anyway)"
            ));
        }
    }
    #[cfg(target_os = "linux")]
    if let Some(reason) = crate::elfcheck::check(path) {
        return Status::Rejected(format!("refused before loading: {reason}"));
    }
    match PluginLibrary::load(path) {
        Ok(lib) => Status::Loaded(lib),
        Err(e) => Status::Rejected(e.to_string()),
    }
}

impl Registry {
    pub fn discover(opts: &DiscoveryOptions) -> Registry {
        let searched = search_dirs(opts);
        let mut entries = Vec::new();
        let mut first_of_name: HashMap<String, PathBuf> = HashMap::new();
        for (dir, origin) in &searched {
            let Ok(read) = fs::read_dir(dir) else {
                continue;
            };
            let mut files: Vec<PathBuf> = read
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| is_shared_library(p) && could_be_plugin(p))
                .collect();
            files.sort();
            for path in files {
                let mut status = load_one(&path, opts.allow_world_writable);
                if let Status::Loaded(lib) = &status {
                    let name = lib.info().name.clone();
                    if let Some(first) = first_of_name.get(&name) {
                        status = Status::Shadowed(first.clone());
                    } else {
                        first_of_name.insert(name, path.clone());
                    }
                }
                entries.push(Entry {
                    path,
                    origin: *origin,
                    status,
                });
            }
        }
        Registry { searched, entries }
    }

    pub fn loaded(&self) -> impl Iterator<Item = (&Entry, &PluginLibrary)> {
        self.entries
            .iter()
            .filter_map(|e| e.library().map(|l| (e, l)))
    }

    /// The plugin of that name, or an error listing what is available and
    /// the rejected files that might have been it.
    pub fn get(&self, name: &str) -> Result<&PluginLibrary> {
        if let Some((_, lib)) = self.loaded().find(|(_, l)| l.info().name == name) {
            return Ok(lib);
        }
        let available: Vec<&str> = self.loaded().map(|(_, l)| l.info().name.as_str()).collect();
        let mut hint = if available.is_empty() {
            String::from("; no plugin was found at all")
        } else {
            format!("; available: {}", available.join(", "))
        };
        let rejected: Vec<String> = self
            .entries
            .iter()
            .filter_map(|e| match &e.status {
                Status::Rejected(r) => Some(format!("\n  {} rejected: {r}", e.path.display())),
                _ => None,
            })
            .collect();
        hint.push_str(&rejected.concat());
        if BUILTIN_SURROGATES.contains(&name) {
            hint.push_str(&format!(
                "\n  `{name}` is a built-in surrogate: build it (cargo build -p oodtool-{name}) or add the folder holding it to the plugin search (`plugin_dirs`)"
            ));
        }
        hint.push_str(&format!(
            "\n  searched: {}",
            self.searched
                .iter()
                .map(|(d, _)| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ));
        Err(Error::PluginNotFound {
            name: name.to_owned(),
            hint,
        })
    }
}
