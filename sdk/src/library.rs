//! The host's side of the boundary: load a plugin file, check it, and call it
//! through safe methods.

use std::fmt;
use std::path::{Path, PathBuf};

use abi_stable::{
    library::{lib_header_from_path, LibraryError},
    sabi_trait::TD_Opaque,
    std_types::{RResult, RSlice, RSliceMut, RStr},
};

use crate::abi::{
    PluginInfoFfi, PluginModRef, ProgressFfi, ProgressFfi_TO, SurrogateBox, TransitionsFfi,
};
use crate::export::from_ffi;
use crate::{
    ConfigKey, ErrorKind, LatentLayout, PluginError, PluginInfo, ProgressSink, Transitions,
};

/// Why a file could not be loaded as a plugin.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LoadError {
    /// The file is not a loadable shared library at all.
    Open { path: PathBuf, reason: String },
    /// A shared library without an oodtool root module.
    NotAPlugin { path: PathBuf, reason: String },
    /// Built against an SDK whose version this host cannot load.
    IncompatibleSdk {
        plugin_sdk: String,
        host_sdk: String,
    },
    /// Built with an abi_stable that is not binary-compatible.
    IncompatibleAbiStable { detail: String },
    /// The layout of the ABI types differs from the host's.
    AbiLayout { detail: String },
    /// The plugin's module constructor or `info` failed.
    Init { reason: String },
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LoadError::Open { reason, .. } => {
                write!(f, "not a loadable shared library: {reason}")
            }
            LoadError::NotAPlugin { reason, .. } => write!(
                f,
                "not an oodtool plugin: it exports no oodtool root module ({reason})"
            ),
            LoadError::IncompatibleSdk {
                plugin_sdk,
                host_sdk,
            } => write!(
                f,
                "SDK version mismatch: the plugin was built against oodtool-sdk {plugin_sdk}, \
                 this host uses oodtool-sdk {host_sdk}; rebuild the plugin against {host_sdk}"
            ),
            LoadError::IncompatibleAbiStable { detail } => {
                write!(f, "incompatible abi_stable version: {detail}")
            }
            LoadError::AbiLayout { detail } => write!(
                f,
                "ABI layout mismatch: the plugin's types differ from the host's: {detail}"
            ),
            LoadError::Init { reason } => write!(f, "plugin failed to initialise: {reason}"),
        }
    }
}

impl std::error::Error for LoadError {}

/// abi_stable's report of a layout mismatch dumps every type on the path to
/// the one that differs (tens of kilobytes); a person needs the innermost
/// type and what differs about it.
fn layout_summary(report: &str) -> String {
    const MARK: &str = "Layout of expected type: --- Type Layout --- type:";
    let innermost = report.rfind(MARK).map(|i| {
        let rest = &report[i + MARK.len()..];
        rest[..rest.find(" size:").unwrap_or(rest.len())].to_owned()
    });
    let problems: Vec<&str> = report
        .split("Error:")
        .skip(1)
        .map(|p| p.split(" Layout of").next().unwrap_or(p).trim())
        .collect();
    match (innermost, problems.is_empty()) {
        (Some(t), false) => format!("in `{t}`: {}", problems.join("; ")),
        _ => report.chars().take(2000).collect(),
    }
}

fn load_error(path: &Path, e: LibraryError) -> LoadError {
    let one_line = |s: String| s.split_whitespace().collect::<Vec<_>>().join(" ");
    match e {
        LibraryError::OpenError { err, .. } => LoadError::Open {
            path: path.to_owned(),
            reason: one_line(err.to_string()),
        },
        LibraryError::GetSymbolError { err, .. } => LoadError::NotAPlugin {
            path: path.to_owned(),
            reason: one_line(err.to_string()),
        },
        LibraryError::IncompatibleVersionNumber {
            expected_version,
            actual_version,
            ..
        } => LoadError::IncompatibleSdk {
            plugin_sdk: actual_version.to_string(),
            host_sdk: expected_version.to_string(),
        },
        LibraryError::ParseVersionError(e) => LoadError::IncompatibleSdk {
            plugin_sdk: format!("<unparsable: {e}>"),
            host_sdk: crate::SDK_VERSION.to_owned(),
        },
        LibraryError::AbiInstability(e) => LoadError::AbiLayout {
            detail: layout_summary(&one_line(e.to_string())),
        },
        LibraryError::InvalidAbiHeader(h) => LoadError::IncompatibleAbiStable {
            detail: format!("{h:?}"),
        },
        other => LoadError::Init {
            reason: one_line(other.to_string()),
        },
    }
}

/// A loaded plugin library.
#[derive(Clone)]
pub struct PluginLibrary {
    module: PluginModRef,
    info: PluginInfo,
    sdk_version: String,
}

impl fmt::Debug for PluginLibrary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PluginLibrary")
            .field("info", &self.info)
            .field("sdk_version", &self.sdk_version)
            .finish()
    }
}

fn info_from_ffi(i: PluginInfoFfi) -> (PluginInfo, String) {
    let info = PluginInfo {
        name: i.name.into_string(),
        version: i.version.into_string(),
        summary: i.summary.into_string(),
        config_keys: i
            .config_keys
            .into_iter()
            .map(|k| ConfigKey {
                name: k.name.into_string(),
                ty: k.ty.into_string(),
                default: k.default_json.into_string(),
                meaning: k.meaning.into_string(),
            })
            .collect(),
    };
    (info, i.sdk_version.into_string())
}

impl PluginLibrary {
    /// Loads the shared library at `path` and checks, in order: that it
    /// exports an abi_stable header, that abi_stable itself is compatible,
    /// that the SDK version is compatible, and that the layout of every type
    /// in the root module matches the host's.
    ///
    /// A loaded library is never unloaded (abi_stable leaks it on purpose:
    /// unloading is unsound while any of its code or statics may be in use).
    pub fn load(path: &Path) -> Result<PluginLibrary, LoadError> {
        let header = lib_header_from_path(path).map_err(|e| load_error(path, e))?;
        let module = header
            .init_root_module::<PluginModRef>()
            .map_err(|e| load_error(path, e))?;
        Self::from_module(module)
    }

    pub(crate) fn from_module(module: PluginModRef) -> Result<PluginLibrary, LoadError> {
        let info = match (module.info())() {
            RResult::ROk(i) => i,
            RResult::RErr(e) => {
                return Err(LoadError::Init {
                    reason: from_ffi(e).to_string(),
                })
            }
        };
        let (info, sdk_version) = info_from_ffi(info);
        Ok(PluginLibrary {
            module,
            info,
            sdk_version,
        })
    }

    pub fn info(&self) -> &PluginInfo {
        &self.info
    }

    /// The oodtool-sdk version the plugin was built against.
    pub fn sdk_version(&self) -> &str {
        &self.sdk_version
    }

    /// A new, unfitted instance; `config_json` is a JSON object (or empty for defaults).
    pub fn create(&self, config_json: &str) -> Result<SurrogateInstance, PluginError> {
        instance((self.module.create())(RStr::from_str(config_json)))
    }

    /// Whether the plugin takes the latent's layout: built against
    /// oodtool-sdk 0.1.1 or later (an older plugin's config parser would
    /// refuse the key it travels under).
    pub fn supports_layout(&self) -> bool {
        let mut parts = self
            .sdk_version
            .split(['.', '-', '+'])
            .map(|p| p.parse::<u64>());
        match (parts.next(), parts.next(), parts.next()) {
            (Some(Ok(a)), Some(Ok(b)), Some(Ok(c))) => (a, b, c) >= crate::abi::LAYOUT_SINCE,
            _ => false,
        }
    }

    /// [`create`](Self::create), with the latent's layout handed to the
    /// instance before anything else. A plugin that predates layouts (see
    /// [`supports_layout`](Self::supports_layout)) is created without it and
    /// sees every column as continuous, as it always has.
    pub fn create_with_layout(
        &self,
        config_json: &str,
        layout: &LatentLayout,
    ) -> Result<SurrogateInstance, PluginError> {
        if !self.supports_layout() {
            return self.create(config_json);
        }
        let text = if config_json.trim().is_empty() {
            "{}"
        } else {
            config_json
        };
        let mut value: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| PluginError::config("(config)", format!("not JSON: {e}")))?;
        let Some(object) = value.as_object_mut() else {
            return self.create(config_json);
        };
        let layout = serde_json::to_value(layout)
            .map_err(|e| PluginError::new(ErrorKind::Other, format!("latent layout: {e}")))?;
        object.insert(crate::abi::LAYOUT_KEY.to_owned(), layout);
        self.create(&value.to_string())
    }
}

fn instance(
    r: RResult<SurrogateBox, crate::abi::ErrorFfi>,
) -> Result<SurrogateInstance, PluginError> {
    match r {
        RResult::ROk(inner) => Ok(SurrogateInstance {
            inner,
            panicked: std::sync::OnceLock::new(),
        }),
        RResult::RErr(e) => Err(from_ffi(e)),
    }
}

struct SinkAdapter<'a>(&'a mut dyn ProgressSink);

impl ProgressFfi for SinkAdapter<'_> {
    fn report(&mut self, done: u64, total: u64, message: RStr<'_>) {
        self.0.report(done, total, message.as_str());
    }
    fn is_cancelled(&self) -> bool {
        self.0.is_cancelled()
    }
}

fn ffi<'a>(t: &Transitions<'a>) -> TransitionsFfi<'a> {
    TransitionsFfi {
        n: t.len(),
        dz: t.dz(),
        du: t.du(),
        z: RSlice::from_slice(t.z()),
        u: RSlice::from_slice(t.u()),
        z_pred: RSlice::from_slice(t.z_pred()),
        #[cfg(feature = "layout-skew")]
        skew: 0,
    }
}

fn result<T>(r: RResult<T, crate::abi::ErrorFfi>) -> Result<T, PluginError> {
    r.into_result().map_err(from_ffi)
}

/// Runs `call` unless the instance has panicked before, and remembers a
/// panic it reports.
fn guarded<T>(
    panicked: &std::sync::OnceLock<String>,
    call: impl FnOnce() -> RResult<T, crate::abi::ErrorFfi>,
) -> Result<T, PluginError> {
    if let Some(first) = panicked.get() {
        return Err(PluginError::new(
            ErrorKind::Panic,
            format!("this plugin instance panicked earlier ({first}) and is not called again"),
        ));
    }
    let r = result(call());
    if let Err(e) = &r {
        if e.kind == ErrorKind::Panic {
            let _ = panicked.set(e.message.clone());
        }
    }
    r
}

/// A surrogate instance created by a plugin.
///
/// An instance that has panicked is never called again: a panic may have
/// left its state half-updated, and a broken instance could go on
/// returning finite, wrong scores. Every later call fails with
/// [`ErrorKind::Panic`], so that scoring through it fails closed; a fresh
/// instance (created and loaded from the saved state) is trustworthy again.
pub struct SurrogateInstance {
    inner: SurrogateBox,
    panicked: std::sync::OnceLock<String>,
}

impl SurrogateInstance {
    /// The first panic's message, once the instance has panicked.
    pub fn panicked(&self) -> Option<&str> {
        self.panicked.get().map(String::as_str)
    }

    pub fn fit(
        &mut self,
        train: &Transitions<'_>,
        seed: u64,
        progress: &mut dyn ProgressSink,
    ) -> Result<(), PluginError> {
        let mut adapter = SinkAdapter(progress);
        let sink = ProgressFfi_TO::from_ptr(&mut adapter, TD_Opaque);
        let inner = &mut self.inner;
        guarded(&self.panicked, || inner.fit(ffi(train), seed, sink))
    }

    pub fn score(&mut self, queries: &Transitions<'_>, out: &mut [f32]) -> Result<(), PluginError> {
        let inner = &mut self.inner;
        guarded(&self.panicked, || {
            inner.score(ffi(queries), RSliceMut::from_mut_slice(out))
        })
    }

    pub fn save(&self) -> Result<Vec<u8>, PluginError> {
        guarded(&self.panicked, || self.inner.save()).map(|v| v.into_vec())
    }

    pub fn load(&mut self, state: &[u8]) -> Result<(), PluginError> {
        let inner = &mut self.inner;
        guarded(&self.panicked, || inner.load(RSlice::from_slice(state)))
    }

    /// The config in force, with defaults filled in, as JSON.
    pub fn config_json(&self) -> Result<String, PluginError> {
        guarded(&self.panicked, || self.inner.config_json()).map(|s| s.into_string())
    }
}
