//! The surrogate behind the filter's verbs, with an optional per-call
//! deadline. Without one, a call scores on the caller's thread, holding the
//! instance's lock. With one, the filter starts one worker thread when it
//! opens (never one per call); a call hands its rows to the worker and
//! waits at most the deadline. A call that misses it fails closed (every
//! row unscored, so OOD), and the instance is marked unusable: every later
//! call fails closed at once, until the filter is opened again.
//!
//! A stuck plugin call cannot be preempted inside the process: the worker
//! stays blocked in it, holding the instance, until the call returns (if it
//! ever does). The deadline bounds how long the planner waits, not how long
//! the plugin runs; a planner that must reclaim the CPU runs the filter in
//! a process it can kill.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use oodtool_sdk::{SurrogateInstance, Transitions};

use super::lock;
use crate::progress::NoReport;
use crate::scoring::{score_all, Scored};
use crate::{Error, Result};

/// Rows to score, owned so that they can travel to the worker.
struct Job {
    dz: usize,
    du: usize,
    z: Vec<f32>,
    u: Vec<f32>,
    z_pred: Vec<f32>,
    skip: Vec<bool>,
    reply: Sender<Scored>,
}

pub(super) struct Surrogate {
    instance: Arc<Mutex<SurrogateInstance>>,
    worker: Option<Worker>,
}

struct Worker {
    deadline: Duration,
    jobs: Mutex<Sender<Job>>,
    stuck: Arc<AtomicBool>,
}

/// Every row unscored: the rows skipped for non-finite inputs, and the
/// rest for `message`.
fn all_failed(skip: &[bool], message: String) -> Scored {
    let n = skip.len();
    let nonfinite = skip.iter().filter(|s| **s).count();
    Scored {
        scores: vec![f32::INFINITY; n],
        failed: vec![true; n],
        nonfinite_inputs: nonfinite,
        plugin_failures: n - nonfinite,
        first_error: Some(message),
    }
}

fn serve(instance: Arc<Mutex<SurrogateInstance>>, jobs: Receiver<Job>) {
    for job in jobs {
        let n = job.skip.len();
        let scored = match Transitions::new(n, job.dz, job.du, &job.z, &job.u, &job.z_pred) {
            Ok(t) => score_all(&mut lock(&instance), &t, &job.skip, &NoReport),
            Err(e) => all_failed(&job.skip, e.to_string()),
        };
        // The caller may have given up waiting; that is its business.
        let _ = job.reply.send(scored);
    }
}

impl Surrogate {
    /// Starts the worker thread when there is a deadline.
    pub(super) fn new(instance: SurrogateInstance, deadline: Option<Duration>) -> Result<Self> {
        let instance = Arc::new(Mutex::new(instance));
        let worker = match deadline {
            None => None,
            Some(d) if d.is_zero() => {
                return Err(Error::Usage(
                    "the filter's deadline must be positive".into(),
                ))
            }
            Some(deadline) => {
                let (tx, rx) = mpsc::channel();
                let shared = Arc::clone(&instance);
                std::thread::Builder::new()
                    .name("oodtool-surrogate".into())
                    .spawn(move || serve(shared, rx))
                    .map_err(|e| {
                        Error::Internal(format!("cannot start the surrogate's worker thread: {e}"))
                    })?;
                Some(Worker {
                    deadline,
                    jobs: Mutex::new(tx),
                    stuck: Arc::new(AtomicBool::new(false)),
                })
            }
        };
        Ok(Surrogate { instance, worker })
    }

    pub(super) fn instance(&self) -> std::sync::MutexGuard<'_, SurrogateInstance> {
        lock(&self.instance)
    }

    /// Whether a call missed the deadline (the instance is then unusable).
    pub(super) fn missed_deadline(&self) -> bool {
        self.worker
            .as_ref()
            .is_some_and(|w| w.stuck.load(Ordering::SeqCst))
    }

    /// Scores the rows of `t`, failing closed row by row; with a deadline,
    /// on the worker, within it.
    pub(super) fn score(&self, t: &Transitions<'_>, skip: &[bool]) -> Scored {
        let Some(w) = &self.worker else {
            return score_all(&mut self.instance(), t, skip, &NoReport);
        };
        let ms = w.deadline.as_secs_f64() * 1e3;
        if w.stuck.load(Ordering::SeqCst) {
            return all_failed(
                skip,
                format!("the surrogate missed its {ms:.0} ms deadline on an earlier call; the instance is unusable until the filter is opened again"),
            );
        }
        let (reply, answer) = mpsc::channel();
        let job = Job {
            dz: t.dz(),
            du: t.du(),
            z: t.z().to_vec(),
            u: t.u().to_vec(),
            z_pred: t.z_pred().to_vec(),
            skip: skip.to_vec(),
            reply,
        };
        if lock(&w.jobs).send(job).is_err() {
            return all_failed(skip, "the surrogate's worker thread is gone".into());
        }
        match answer.recv_timeout(w.deadline) {
            Ok(scored) => scored,
            Err(RecvTimeoutError::Timeout) => {
                w.stuck.store(true, Ordering::SeqCst);
                all_failed(
                    skip,
                    format!("the surrogate missed its {ms:.0} ms deadline; the call fails closed and the instance is marked unusable"),
                )
            }
            Err(RecvTimeoutError::Disconnected) => {
                all_failed(skip, "the surrogate's worker thread ended".into())
            }
        }
    }
}
