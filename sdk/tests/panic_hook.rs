//! The SDK keeps a plugin's panic for its error value without printing it,
//! and leaves every other panic to the hook that was installed before: a
//! test binary's own assertion messages still reach it.

use std::sync::atomic::{AtomicUsize, Ordering};

use oodtool_sdk::{
    testing, ErrorKind, FitContext, PluginError, PluginInfo, Surrogate, Transitions,
};

#[derive(Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
struct Config {}

struct Panicky(Config);

impl Surrogate for Panicky {
    type Config = Config;
    fn info() -> PluginInfo {
        PluginInfo {
            name: "panicky".into(),
            version: "1.0.0".into(),
            summary: "panics when fitted".into(),
            config_keys: Vec::new(),
        }
    }
    fn new(config: Config) -> Result<Self, PluginError> {
        Ok(Panicky(config))
    }
    fn config(&self) -> &Config {
        &self.0
    }
    fn fit(&mut self, _: &Transitions<'_>, _: &mut FitContext<'_>) -> Result<(), PluginError> {
        panic!("inside the plugin")
    }
    fn score(&mut self, _: &Transitions<'_>, _: &mut [f32]) -> Result<(), PluginError> {
        Ok(())
    }
    fn save(&self) -> Result<Vec<u8>, PluginError> {
        Ok(Vec::new())
    }
    fn load(&mut self, _: &[u8]) -> Result<(), PluginError> {
        Ok(())
    }
}

static SEEN: AtomicUsize = AtomicUsize::new(0);

#[test]
fn a_plugin_panic_is_kept_and_other_panics_reach_the_previous_hook() {
    std::panic::set_hook(Box::new(|_| {
        SEEN.fetch_add(1, Ordering::SeqCst);
    }));
    let (z, u) = (vec![0.0f32; 4], vec![0.0f32; 2]);
    let t = Transitions::new(2, 2, 1, &z, &u, &z).unwrap();
    let e = testing::check_roundtrip::<Panicky>("{}", &t, &t, 0).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Panic);
    assert!(e.message.contains("inside the plugin"), "{}", e.message);
    assert_eq!(
        SEEN.load(Ordering::SeqCst),
        0,
        "the plugin's panic reached the hook"
    );
    // A panic of the test itself, after the SDK installed its hook.
    let _ = std::panic::catch_unwind(|| panic!("the test's own assertion"));
    assert_eq!(
        SEEN.load(Ordering::SeqCst),
        1,
        "the test's panic was swallowed"
    );
}
