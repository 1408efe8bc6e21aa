//! Progress reporting. The library reports through [`Report`]; only the
//! binary draws bars.

use oodtool_sdk::ProgressSink;

pub trait Report {
    /// A new stage of work with `total` units (0 when unknown).
    fn stage(&self, label: &str, total: u64);
    /// Units done so far in the current stage.
    fn position(&self, done: u64, total: u64, message: &str);
    fn finish(&self);
    /// Polled by long work; true once the user asked to stop.
    fn cancelled(&self) -> bool {
        false
    }
}

/// Reports nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoReport;

impl Report for NoReport {
    fn stage(&self, _: &str, _: u64) {}
    fn position(&self, _: u64, _: u64, _: &str) {}
    fn finish(&self) {}
}

/// Bridges a plugin's `fit` progress to a [`Report`].
pub(crate) struct PluginSink<'a>(pub &'a dyn Report);

impl ProgressSink for PluginSink<'_> {
    fn report(&mut self, done: u64, total: u64, message: &str) {
        self.0.position(done, total, message);
    }
    fn is_cancelled(&self) -> bool {
        self.0.cancelled()
    }
}
