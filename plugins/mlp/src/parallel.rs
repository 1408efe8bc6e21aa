//! Work split between scoped threads, the calling thread taking the first
//! part, with every part's error kept.

use oodtool_sdk::PluginError;

/// Runs `work` on each of `jobs`: the first on this thread, the others on
/// threads of their own. The first error is returned; a panicking thread
/// is an error, not a panic here.
pub fn run_jobs<J, F>(jobs: impl IntoIterator<Item = J>, work: F) -> Result<(), PluginError>
where
    J: Send,
    F: Fn(J) -> Result<(), PluginError> + Sync,
{
    let mut jobs = jobs.into_iter();
    let first = jobs.next();
    let work = &work;
    std::thread::scope(|scope| {
        let others: Vec<_> = jobs.map(|j| scope.spawn(move || work(j))).collect();
        let mine = first.map_or(Ok(()), work);
        others
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(PluginError::score("a worker thread panicked")))
            })
            .fold(mine, |acc, r| acc.and(r))
    })
}
