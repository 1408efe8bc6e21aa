//! The glue `export_plugin!` instantiates for a [`Surrogate`]: every call is
//! run under `catch_unwind`, so a panic becomes an error value instead of
//! unwinding into the host (which would be undefined behaviour).

use std::cell::{Cell, RefCell};
use std::panic::{self, AssertUnwindSafe};
use std::sync::Once;

use abi_stable::{
    sabi_trait::TD_Opaque,
    std_types::{RErr, ROk, RResult, RSlice, RSliceMut, RStr, RString, RVec},
};

use crate::abi::{
    ConfigKeyFfi, ErrorFfi, PluginInfoFfi, PluginMod, PluginModRef, ProgressRef, SurrogateBox,
    SurrogateFfi, SurrogateFfi_TO, TransitionsFfi,
};
use crate::{
    parse_config, ErrorKind, FitContext, PluginError, ProgressSink, Surrogate, Transitions,
};

thread_local! {
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
    /// How deep this thread is inside guarded plugin calls.
    static IN_CALL: Cell<u32> = const { Cell::new(0) };
}

/// Wraps the process's panic hook: a panic inside a guarded plugin call is
/// kept (message and location) for the error value and not printed, since a
/// library never prints; any other panic goes to the hook that was there
/// before, so a test binary's assertion messages still show.
fn install_panic_hook() {
    static HOOK: Once = Once::new();
    HOOK.call_once(|| {
        let previous = panic::take_hook();
        panic::set_hook(Box::new(move |info| {
            if IN_CALL.with(Cell::get) == 0 {
                previous(info);
                return;
            }
            let payload = info.payload();
            let msg = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "non-string panic payload".to_owned());
            let location = info
                .location()
                .map(|l| format!(" at {}:{}", l.file(), l.line()))
                .unwrap_or_default();
            LAST_PANIC.with(|p| *p.borrow_mut() = Some(format!("{msg}{location}")));
        }));
    });
}

pub(crate) fn to_ffi(e: PluginError) -> ErrorFfi {
    ErrorFfi {
        kind: e.kind.code(),
        message: e.message.into(),
    }
}

pub(crate) fn from_ffi(e: ErrorFfi) -> PluginError {
    PluginError::new(ErrorKind::from_code(e.kind), e.message.into_string())
}

fn guarded<R>(what: &str, f: impl FnOnce() -> Result<R, PluginError>) -> RResult<R, ErrorFfi> {
    install_panic_hook();
    IN_CALL.with(|c| c.set(c.get() + 1));
    let result = panic::catch_unwind(AssertUnwindSafe(f));
    IN_CALL.with(|c| c.set(c.get() - 1));
    match result {
        Ok(Ok(v)) => ROk(v),
        Ok(Err(e)) => RErr(to_ffi(e)),
        Err(_) => {
            let detail = LAST_PANIC
                .with(|p| p.borrow_mut().take())
                .unwrap_or_else(|| "no message".to_owned());
            RErr(to_ffi(PluginError::new(
                ErrorKind::Panic,
                format!("panic in {what}: {detail}"),
            )))
        }
    }
}

fn view<'a>(t: &TransitionsFfi<'a>) -> Result<Transitions<'a>, PluginError> {
    Transitions::new(
        t.n,
        t.dz,
        t.du,
        t.z.as_slice(),
        t.u.as_slice(),
        t.z_pred.as_slice(),
    )
}

struct FfiProgress<'a>(ProgressRef<'a>);

impl ProgressSink for FfiProgress<'_> {
    fn report(&mut self, done: u64, total: u64, message: &str) {
        self.0.report(done, total, RStr::from_str(message));
    }
    fn is_cancelled(&self) -> bool {
        self.0.is_cancelled()
    }
}

struct Exported<T>(T);

impl<T: Surrogate> SurrogateFfi for Exported<T> {
    fn fit(
        &mut self,
        train: TransitionsFfi<'_>,
        seed: u64,
        progress: ProgressRef<'_>,
    ) -> RResult<(), ErrorFfi> {
        guarded("fit", || {
            let train = view(&train)?;
            let mut sink = FfiProgress(progress);
            let mut ctx = FitContext::new(seed, &mut sink);
            self.0.fit(&train, &mut ctx)
        })
    }

    fn score(
        &mut self,
        queries: TransitionsFfi<'_>,
        mut out: RSliceMut<'_, f32>,
    ) -> RResult<(), ErrorFfi> {
        guarded("score", || {
            let queries = view(&queries)?;
            let out = out.as_mut_slice();
            if out.len() != queries.len() {
                return Err(PluginError::data(format!(
                    "output buffer holds {} scores for {} queries",
                    out.len(),
                    queries.len()
                )));
            }
            self.0.score(&queries, out)
        })
    }

    fn save(&self) -> RResult<RVec<u8>, ErrorFfi> {
        guarded("save", || self.0.save().map(RVec::from))
    }

    fn load(&mut self, state: RSlice<'_, u8>) -> RResult<(), ErrorFfi> {
        guarded("load", || self.0.load(state.as_slice()))
    }

    fn config_json(&self) -> RResult<RString, ErrorFfi> {
        guarded("config", || {
            serde_json::to_string(self.0.config())
                .map(RString::from)
                .map_err(|e| PluginError::new(ErrorKind::Other, format!("config to JSON: {e}")))
        })
    }
}

extern "C" fn info_for<T: Surrogate>() -> RResult<PluginInfoFfi, ErrorFfi> {
    // With panic = "abort" no panic can be caught at the boundary: the first
    // one would abort the planner. Such a build describes itself as an
    // error, so the host lists it as rejected and never calls it.
    if !cfg!(panic = "unwind") {
        return RErr(to_ffi(PluginError::new(
            ErrorKind::Other,
            "built with panic = \"abort\": its panics cannot be contained at the plugin boundary; \
             build it with the default panic = \"unwind\"",
        )));
    }
    guarded("info", || {
        let info = T::info();
        Ok(PluginInfoFfi {
            name: info.name.into(),
            version: info.version.into(),
            summary: info.summary.into(),
            config_keys: info
                .config_keys
                .into_iter()
                .map(|k| ConfigKeyFfi {
                    name: k.name.into(),
                    ty: k.ty.into(),
                    default_json: k.default.into(),
                    meaning: k.meaning.into(),
                })
                .collect(),
            sdk_version: crate::SDK_VERSION.into(),
        })
    })
}

/// The latent's layout, taken out of the config where the host put it
/// under [`crate::abi::LAYOUT_KEY`]; the rest is the plugin's own config.
#[cfg(not(feature = "without-layout"))]
fn split_layout(config_json: &str) -> Result<(String, Option<crate::LatentLayout>), PluginError> {
    let key = crate::abi::LAYOUT_KEY;
    if !config_json.contains(key) {
        return Ok((config_json.to_owned(), None));
    }
    let mut value: serde_json::Value = serde_json::from_str(config_json)
        .map_err(|e| PluginError::config("(config)", format!("not JSON: {e}")))?;
    let layout = match value.as_object_mut().and_then(|o| o.remove(key)) {
        None => None,
        Some(l) => Some(
            crate::LatentLayout::from_json(&l.to_string())
                .map_err(|e| PluginError::data(format!("latent layout: {e}")))?,
        ),
    };
    Ok((value.to_string(), layout))
}

/// The SDK before latent layouts passes the config through whole.
#[cfg(feature = "without-layout")]
fn split_layout(config_json: &str) -> Result<(String, Option<crate::LatentLayout>), PluginError> {
    Ok((config_json.to_owned(), None))
}

extern "C" fn create_for<T: Surrogate>(config_json: RStr<'_>) -> RResult<SurrogateBox, ErrorFfi> {
    guarded("create", || {
        let (config_json, layout) = split_layout(config_json.as_str())?;
        let config: T::Config = parse_config(&config_json)?;
        let mut surrogate = T::new(config)?;
        if let Some(layout) = layout {
            surrogate.use_layout(&layout)?;
        }
        Ok(SurrogateFfi_TO::from_value(Exported(surrogate), TD_Opaque))
    })
}

/// The root module for `T`; `export_plugin!` exports it, and
/// [`crate::testing`] uses it in-process.
pub fn root_module_for<T: Surrogate>() -> PluginModRef {
    use abi_stable::prefix_type::PrefixTypeTrait;
    PluginMod {
        info: info_for::<T>,
        create: create_for::<T>,
    }
    .leak_into_prefix()
}

/// Exports a [`Surrogate`] implementation as an oodtool plugin.
///
/// Call it once, at the top level of a `cdylib` crate.
#[macro_export]
macro_rules! export_plugin {
    ($ty:ty) => {
        #[doc(hidden)]
        fn __oodtool_root_module() -> $crate::abi::PluginModRef {
            $crate::root_module_for::<$ty>()
        }

        #[doc(hidden)]
        #[export_name = "_1as_0lib_1header_0root_bmodule_bloader"]
        pub static __OODTOOL_LIB_HEADER: $crate::abi::__private::LibHeader = {
            extern "C" fn erased() -> $crate::abi::__private::RootModuleResult {
                $crate::abi::__private::__call_root_module_loader(__oodtool_root_module)
            }
            // SAFETY: `erased` returns the root module of type `PluginModRef`
            // named here, as abi_stable's own `export_root_module` does.
            unsafe {
                $crate::abi::__private::LibHeader::from_constructor::<$crate::abi::PluginModRef>(
                    erased,
                    $crate::abi::__private::CheckTypeLayout::Yes,
                )
            }
        };
    };
}
