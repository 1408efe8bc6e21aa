//! The filter a planner calls every control step: one object that binds a
//! world-model bundle, a fitted detector and its calibration, and answers
//! "is this control safe to execute from here, and if not, which one is?".
//!
//! Open it once ([`Filter::open`] from paths, or [`Filter::fit`] from arrays
//! in memory), then call its verbs from any number of threads:
//! [`Filter::score_controls`], [`Filter::filter`], [`Filter::filter_batch`],
//! [`Filter::filter_ahead`] (the filter over an imagined rollout),
//! [`Filter::in_avoid_set`], and [`Filter::observer`] for a per-episode
//! encoder state. The verbs do no file I/O and never print; what a planner
//! should know but need not stop for comes back as [`Warning`] values.
//!
//! Sharing: the fitted state (a kNN index, network weights) and the ONNX
//! Runtime sessions exist once per filter. A call holds the world model's
//! lock while the dynamics runs and then the surrogate's lock while it
//! scores, so two threads can overlap one's dynamics with the other's
//! scoring, and the answers never depend on how many threads call. Plugins
//! score through `&mut self` (the SDK's contract), which is why each one is
//! served behind its lock.

pub mod audit;
mod candidates;
pub mod deadline;
mod lookahead;
mod memory;
mod monitored;
mod observer;
mod options;
pub mod replay;
mod verbs;
mod warm;

use std::path::Path;
use std::sync::{Mutex, MutexGuard};

use oodtool_sdk::{PluginLibrary, SurrogateInstance};

use crate::calibration::{Alpha, Calibration, Threshold};
use crate::detector::{self, Detector};
use crate::world_model::manifest::Control;
use crate::world_model::{Bundle, BundleOptions};
use crate::{Error, Result};

pub use candidates::{grid, stream_seed, uniform, Candidates, MAX_CANDIDATES};
pub use lookahead::{Lookahead, Rollout, MAX_HORIZON, MAX_STEP_ROWS};
pub use memory::{transitions, FitSpec};
pub use observer::Observer;
pub use options::{FilterOptions, OutOfBounds, PluginSearch, Threads};
pub use verbs::{AvoidCheck, Choice, ControlScores, Decision, Warning};

/// What the filter is made of, for logs and for the bindings.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterInfo {
    pub plugin: String,
    pub plugin_version: String,
    pub bundle_sha256: String,
    pub dz: usize,
    pub du: usize,
    pub control: Control,
    pub recurrent: bool,
    /// Calibration scores behind the thresholds.
    pub n_calibration: usize,
}

pub struct Filter {
    bundle: Mutex<Bundle>,
    surrogate: deadline::Surrogate,
    info: FilterInfo,
    calibration: Calibration,
    thresholds: Vec<Threshold>,
    notes: Vec<Warning>,
    out_of_bounds: OutOfBounds,
    /// The monitor of [`FilterOptions::monitor`], fed by `filter`.
    monitor: Option<Mutex<crate::monitor::Monitor>>,
}

/// The relative distance within which an alpha asked for is the calibrated
/// one: float32's rounding (a relative 6e-8), so that `np.float32(0.1)` or
/// C's `0.1f` finds the level calibrated at 0.1, with room to spare and far
/// below any difference between two levels anyone calibrates.
pub const ALPHA_TOLERANCE: f64 = 1e-6;

/// The calibrated level nearest to `asked`, if within [`ALPHA_TOLERANCE`].
fn nearest_alpha(thresholds: &[Threshold], asked: Alpha) -> Option<&Threshold> {
    let distance = |t: &Threshold| (t.alpha.get() - asked.get()).abs();
    thresholds
        .iter()
        .filter(|t| distance(t) <= ALPHA_TOLERANCE * t.alpha.get())
        .min_by(|a, b| distance(a).total_cmp(&distance(b)))
}

/// A poisoned lock only means another thread panicked while it held the
/// session; the session itself holds no half-done state between calls.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Sets the plugin's `threads` key, when it declares one.
fn apply_threads(config: &mut serde_json::Value, lib: &PluginLibrary, threads: usize) {
    let declared = lib.info().config_keys.iter().any(|k| k.name == "threads");
    if let (true, true, Some(map)) = (declared, threads > 0, config.as_object_mut()) {
        map.insert("threads".into(), threads.into());
    }
}

impl Filter {
    /// Opens the bundle at `bundle_dir` and the calibrated detector at
    /// `detector_dir`, checks that they belong together, and warms up.
    pub fn open(bundle_dir: &Path, detector_dir: &Path, options: &FilterOptions) -> Result<Filter> {
        options.threads.check()?;
        let mut meta = detector::read_meta(detector_dir)?;
        let meta_path = detector_dir.join(detector::META_FILE);
        meta.check_calibration(detector_dir)?;
        // The filter keeps the calibration itself; the detector needs none.
        let Some(rec) = meta.calibration.take() else {
            return Err(Error::input(
                &meta_path,
                format!(
                    "the detector is not calibrated; calibrate {} on held-out transitions first",
                    detector_dir.display()
                ),
            ));
        };
        let bundle = Bundle::open(
            bundle_dir,
            BundleOptions {
                intra_threads: options.threads.onnx,
            },
        )?;
        meta.check_bundle(
            detector_dir,
            &bundle.sha256,
            &bundle_dir.display().to_string(),
        )?;
        let layout = bundle.layout()?;
        if let Some(fitted) = meta
            .latent_layout
            .as_ref()
            .filter(|f| !f.same_structure(&layout))
        {
            return Err(Error::input(
                &meta_path,
                format!(
                    "fitted on latents of layout {fitted}, but {} has layout {layout}",
                    bundle_dir.display()
                ),
            ));
        }
        if meta.model_sha256.is_none() && !options.allow_unbound_detector {
            return Err(Error::Usage(format!(
                "{} records no world-model hash (it was fitted on latent files that record none), so nothing shows it belongs to {}; \
                 fit it through the bundle {} so that it records its hash, or set allow_unbound_detector",
                detector_dir.display(),
                bundle_dir.display(),
                bundle_dir.display()
            )));
        }
        let registry = options.registry();
        let lib = registry.get(&meta.plugin.name)?;
        // The thread count changes no score, so the detector on disk keeps its own.
        apply_threads(&mut meta.config, lib, options.threads.surrogate);
        let dims = (meta.dz, meta.du);
        let det = Detector::open_with(detector_dir, meta, lib)?;
        let calibration = Calibration::new(&rec.scores)
            .map_err(|e| Error::input(&meta_path, format!("calibration scores: {e}")))?;
        let alphas = rec
            .alphas()
            .map_err(|e| Error::input(&meta_path, format!("calibration alphas: {e}")))?;
        let mut notes = Vec::new();
        if let Some(n) = det.version_note {
            notes.push(Warning::PluginVersion(n));
        }
        Self::assemble(
            bundle,
            det.instance,
            lib,
            dims,
            calibration,
            &alphas,
            notes,
            options,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        mut bundle: Bundle,
        mut surrogate: SurrogateInstance,
        lib: &PluginLibrary,
        (dz, du): (usize, usize),
        calibration: Calibration,
        alphas: &[Alpha],
        mut notes: Vec<Warning>,
        options: &FilterOptions,
    ) -> Result<Filter> {
        if (dz, du) != (bundle.dz(), bundle.du()) {
            return Err(Error::Usage(format!(
                "the detector has Dz = {dz}, Du = {du}, the bundle {} has Dz = {}, Du = {}",
                bundle.dir.display(),
                bundle.dz(),
                bundle.du()
            )));
        }
        if alphas.is_empty() {
            return Err(Error::Usage("no calibrated alpha".into()));
        }
        let thresholds: Vec<Threshold> = alphas.iter().map(|&a| calibration.threshold(a)).collect();
        if let Some(t) = thresholds
            .iter()
            .find(|t| t.is_infinite() && !options.allow_infinite_threshold)
        {
            return Err(t.infinite_error("allow_infinite_threshold"));
        }
        notes.extend(warm::warm_up(
            &mut bundle,
            &mut surrogate,
            options.warm_up_rows,
        ));
        // A plugin that panics on the warm-up's plain inputs would fail
        // closed on every call: refuse it now rather than at the first step.
        if let Some(p) = surrogate.panicked() {
            return Err(Error::Internal(format!(
                "plugin `{}` panicked during the warm-up ({p}); it is not used",
                lib.info().name
            )));
        }
        let info = FilterInfo {
            plugin: lib.info().name.clone(),
            plugin_version: lib.info().version.clone(),
            bundle_sha256: bundle.sha256.clone(),
            dz,
            du,
            control: bundle.manifest.control.clone(),
            recurrent: bundle.is_recurrent(),
            n_calibration: calibration.n(),
        };
        let monitor = options
            .monitor
            .map(|c| crate::monitor::Monitor::new(calibration.scores(), c).map(Mutex::new))
            .transpose()?;
        Ok(Filter {
            monitor,
            bundle: Mutex::new(bundle),
            surrogate: deadline::Surrogate::new(surrogate, options.deadline)?,
            info,
            calibration,
            thresholds,
            notes,
            out_of_bounds: options.out_of_bounds,
        })
    }

    pub(crate) fn lock_bundle(&self) -> MutexGuard<'_, Bundle> {
        lock(&self.bundle)
    }

    pub fn info(&self) -> &FilterInfo {
        &self.info
    }

    /// Runs `f` on the filter's world model, holding its lock: a planner's
    /// own rollouts through the same warmed-up sessions.
    pub fn with_bundle<T>(&self, f: impl FnOnce(&mut Bundle) -> T) -> T {
        f(&mut lock(&self.bundle))
    }

    /// Runs `f` on the filter's surrogate instance, holding its lock. Its
    /// raw scores do not fail closed: non-finite inputs, errors and NaN
    /// scores are the caller's to handle, as the verbs do.
    pub fn with_surrogate<T>(&self, f: impl FnOnce(&mut SurrogateInstance) -> T) -> T {
        f(&mut self.surrogate.instance())
    }

    /// Whether a call missed the deadline of [`FilterOptions::deadline`]:
    /// the plugin instance is then unusable and every call fails closed.
    pub fn missed_deadline(&self) -> bool {
        self.surrogate.missed_deadline()
    }

    /// The first panic of the filter's plugin instance, once it has
    /// panicked: from then on every transition scores +inf (OOD), and the
    /// filter must be opened again to score anything.
    pub fn plugin_panicked(&self) -> Option<String> {
        self.surrogate.instance().panicked().map(str::to_owned)
    }

    /// Notes from opening: a plugin version that differs from the one that
    /// fitted the detector, a warm-up that failed.
    pub fn notes(&self) -> &[Warning] {
        &self.notes
    }

    /// The calibrated alphas, in calibration order.
    pub fn alphas(&self) -> Vec<Alpha> {
        self.thresholds.iter().map(|t| t.alpha).collect()
    }

    /// The threshold at a calibrated alpha: the calibrated level nearest to
    /// `alpha` within a relative [`ALPHA_TOLERANCE`] (float32 rounding);
    /// any other alpha is an error.
    pub fn threshold(&self, alpha: Alpha) -> Result<Threshold> {
        nearest_alpha(&self.thresholds, alpha)
            .copied()
            .ok_or_else(|| Error::AlphaNotCalibrated {
                alpha: alpha.get(),
                calibrated: self.thresholds.iter().map(|t| t.alpha.get()).collect(),
            })
    }

    /// The conformal p-value (1 + #{cal >= s}) / (n + 1) of a score; 0 for NaN.
    pub fn p_value(&self, score: f32) -> f64 {
        self.calibration.p_value(score)
    }
}
