//! Work split between the threads of a pool that lives as long as the
//! process, the calling thread taking the first part, with every part's
//! error kept. A scoring call of a millisecond would otherwise spend tens of
//! microseconds starting and joining a thread.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::OnceLock;

use oodtool_sdk::PluginError;

/// The helper threads: one fewer than the cores, since the calling thread
/// works too (with one per core, the spare thread's wake-ups took 6% from a
/// 30 ms scoring call on two cores). None where threads cannot be started.
fn pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: OnceLock<Option<rayon::ThreadPool>> = OnceLock::new();
    POOL.get_or_init(|| {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        rayon::ThreadPoolBuilder::new()
            .num_threads(cores.saturating_sub(1).max(1))
            .thread_name(|i| format!("oodtool-mlp-{i}"))
            .build()
            .ok()
    })
    .as_ref()
}

/// Runs `work` on each of `jobs`: the first on this thread, the others on
/// [`pool`] (or after it on this thread, without one). The first error is
/// returned; a panicking job is an error, not a panic here.
pub fn run_jobs<J, F>(jobs: impl IntoIterator<Item = J>, work: F) -> Result<(), PluginError>
where
    J: Send,
    F: Fn(J) -> Result<(), PluginError> + Sync,
{
    let mut jobs = jobs.into_iter();
    let first = jobs.next();
    let others: Vec<J> = jobs.collect();
    let mut results: Vec<Result<(), PluginError>> = others.iter().map(|_| Ok(())).collect();
    let work = &work;
    let run = move |j: J| {
        catch_unwind(AssertUnwindSafe(|| work(j)))
            .unwrap_or_else(|_| Err(PluginError::score("a worker thread panicked")))
    };
    let run = &run;
    let mine = match pool() {
        Some(pool) => pool.in_place_scope(|scope| {
            for (j, slot) in others.into_iter().zip(results.iter_mut()) {
                scope.spawn(move |_| *slot = run(j));
            }
            first.map_or(Ok(()), run)
        }),
        None => {
            for (j, slot) in others.into_iter().zip(results.iter_mut()) {
                *slot = run(j);
            }
            first.map_or(Ok(()), run)
        }
    };
    results.into_iter().fold(mine, |acc, r| acc.and(r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_job_runs_and_the_first_error_and_a_panic_are_kept() {
        let done = std::sync::atomic::AtomicUsize::new(0);
        let r = run_jobs(0..5, |j| {
            done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            match j {
                2 => Err(PluginError::score("job 2")),
                4 => panic!("job 4"),
                _ => Ok(()),
            }
        });
        assert_eq!(done.load(std::sync::atomic::Ordering::Relaxed), 5);
        assert!(r.unwrap_err().to_string().contains("job 2"));
        let r = run_jobs(0..3, |j| if j == 1 { panic!("boom") } else { Ok(()) });
        assert!(r.unwrap_err().to_string().contains("panicked"));
        assert!(run_jobs(std::iter::empty::<usize>(), |_| Ok(())).is_ok());
    }
}
