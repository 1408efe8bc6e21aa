//! The types that cross the plugin boundary. This is the only module in the
//! workspace that names `abi_stable`, so the ABI layer stays replaceable.
//!
//! Compatibility rules: the root module [`PluginMod`] is a prefix type, and
//! so is the surrogate trait object's vtable; but abi_stable 0.11's layout
//! check refuses a library whose prefix type has fewer fields than the
//! host's (abi_stable_crates issue 118), so appending a function would lock
//! out every plugin built before it. New capabilities therefore travel
//! inside what the ABI already carries, gated by the SDK version the plugin
//! reports: the latent layout (SDK 0.1.1) rides in the config JSON under
//! [`LAYOUT_KEY`], which the SDK's glue takes out before the plugin parses
//! its config, and which the host sends only to plugins built against 0.1.1
//! or later. Error kinds travel as a `u8` so that a kind added later reads
//! as `Other` in an older host.

// abi_stable's `sabi_trait` expansion places impls inside a const block.
#![allow(non_local_definitions)]

use abi_stable::{
    declare_root_module_statics,
    library::RootModule,
    package_version_strings, sabi_trait,
    sabi_types::VersionStrings,
    std_types::{RBox, RResult, RSlice, RSliceMut, RStr, RString, RVec},
    StableAbi,
};

/// Re-exports the `export_plugin!` expansion relies on.
#[doc(hidden)]
pub mod __private {
    pub use abi_stable::library::{
        __call_root_module_loader, CheckTypeLayout, LibHeader, RootModuleResult,
    };
}

/// The symbol under which abi_stable 0.11 finds a library's header; a test
/// keeps it equal to `abi_stable::library::ROOT_MODULE_LOADER_NAME`.
#[doc(hidden)]
pub const ROOT_SYMBOL: &str = "_1as_0lib_1header_0root_bmodule_bloader";

/// The config key under which the host hands a plugin the latent's layout
/// (JSON of [`crate::LatentLayout`]); no plugin config may use it.
pub const LAYOUT_KEY: &str = "oodtool.latent_layout";

/// The first SDK version whose glue takes [`LAYOUT_KEY`] out of the config.
pub const LAYOUT_SINCE: (u64, u64, u64) = (0, 1, 1);

#[repr(C)]
#[derive(StableAbi, Debug, Clone)]
pub struct ErrorFfi {
    pub kind: u8,
    pub message: RString,
}

#[repr(C)]
#[derive(StableAbi, Debug, Clone)]
pub struct ConfigKeyFfi {
    pub name: RString,
    pub ty: RString,
    pub default_json: RString,
    pub meaning: RString,
}

#[repr(C)]
#[derive(StableAbi, Debug, Clone)]
pub struct PluginInfoFfi {
    pub name: RString,
    pub version: RString,
    pub summary: RString,
    pub config_keys: RVec<ConfigKeyFfi>,
    /// The oodtool-sdk version the plugin was built against.
    pub sdk_version: RString,
}

/// A batch of transitions, row-major, borrowed from the host.
#[repr(C)]
#[derive(StableAbi, Clone, Copy)]
pub struct TransitionsFfi<'a> {
    pub n: usize,
    pub dz: usize,
    pub du: usize,
    pub z: RSlice<'a, f32>,
    pub u: RSlice<'a, f32>,
    pub z_pred: RSlice<'a, f32>,
    /// Only in the `layout-skew` test build: a plugin whose boundary types
    /// differ from the host's, which the host must refuse at load.
    #[cfg(feature = "layout-skew")]
    pub skew: u64,
}

/// The host's side of the progress/cancel channel.
#[sabi_trait]
pub trait ProgressFfi {
    fn report(&mut self, done: u64, total: u64, message: RStr<'_>);
    #[sabi(last_prefix_field)]
    fn is_cancelled(&self) -> bool;
}

pub type ProgressRef<'a> = ProgressFfi_TO<'a, abi_stable::sabi_types::RMut<'a, ()>>;

/// A surrogate instance living in the plugin.
#[sabi_trait]
pub trait SurrogateFfi: Send {
    fn fit(
        &mut self,
        train: TransitionsFfi<'_>,
        seed: u64,
        progress: ProgressRef<'_>,
    ) -> RResult<(), ErrorFfi>;
    fn score(
        &mut self,
        queries: TransitionsFfi<'_>,
        out: RSliceMut<'_, f32>,
    ) -> RResult<(), ErrorFfi>;
    fn save(&self) -> RResult<RVec<u8>, ErrorFfi>;
    fn load(&mut self, state: RSlice<'_, u8>) -> RResult<(), ErrorFfi>;
    #[sabi(last_prefix_field)]
    fn config_json(&self) -> RResult<RString, ErrorFfi>;
}

pub type SurrogateBox = SurrogateFfi_TO<'static, RBox<()>>;

/// The root module every plugin exports.
#[repr(C)]
#[derive(StableAbi)]
#[sabi(kind(Prefix(prefix_ref = PluginModRef)))]
#[sabi(missing_field(option))]
pub struct PluginMod {
    pub info: extern "C" fn() -> RResult<PluginInfoFfi, ErrorFfi>,
    #[sabi(last_prefix_field)]
    pub create: extern "C" fn(config_json: RStr<'_>) -> RResult<SurrogateBox, ErrorFfi>,
}

impl RootModule for PluginModRef {
    declare_root_module_statics! {PluginModRef}
    const BASE_NAME: &'static str = "oodtool_plugin";
    const NAME: &'static str = "oodtool-sdk";
    const VERSION_STRINGS: VersionStrings = package_version_strings!();
}

#[cfg(test)]
mod tests {
    #[test]
    fn root_symbol_matches_abi_stable() {
        assert_eq!(
            super::ROOT_SYMBOL,
            abi_stable::library::ROOT_MODULE_LOADER_NAME
        );
    }
}
