/// Where a plugin's `fit` reports progress, and learns that the host wants it
/// to stop.
pub trait ProgressSink {
    fn report(&mut self, done: u64, total: u64, message: &str);
    fn is_cancelled(&self) -> bool;
}

/// A sink that ignores progress and never cancels.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProgress;

impl ProgressSink for NoProgress {
    fn report(&mut self, _done: u64, _total: u64, _message: &str) {}
    fn is_cancelled(&self) -> bool {
        false
    }
}

/// What `fit` receives besides the data: a seed for every random choice the
/// plugin makes, and the progress/cancel channel to the host.
pub struct FitContext<'a> {
    seed: u64,
    sink: &'a mut dyn ProgressSink,
}

impl<'a> FitContext<'a> {
    pub fn new(seed: u64, sink: &'a mut dyn ProgressSink) -> Self {
        FitContext { seed, sink }
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn progress(&mut self, done: u64, total: u64, message: &str) {
        self.sink.report(done, total, message);
    }

    pub fn is_cancelled(&self) -> bool {
        self.sink.is_cancelled()
    }

    /// `Err(Cancelled)` once the host asked to stop; call it between units of work.
    pub fn check_cancelled(&self) -> Result<(), crate::PluginError> {
        if self.is_cancelled() {
            Err(crate::PluginError::new(
                crate::ErrorKind::Cancelled,
                "fit cancelled by the host",
            ))
        } else {
            Ok(())
        }
    }
}
