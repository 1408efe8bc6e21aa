//! The `oodtool._oodtool` extension: [`oodtool::filter::Filter`] for
//! Python. Arrays come in as anything numpy reads as numbers and are
//! converted to C-contiguous float32 (observations declared uint8 must be
//! uint8); every verb releases the GIL while it runs. The logic is the Rust
//! API's; this module only converts.

mod monitor;

use std::path::PathBuf;
use std::sync::Arc;

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use oodtool::filter::{self as f, Candidates, Choice, FilterOptions, PluginSearch, Threads};
use oodtool::world_model::bundle::ObsData;
use oodtool::world_model::manifest::Dtype;
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::Alpha;
use oodtool_sdk::Transitions;

create_exception!(
    _oodtool,
    OodError,
    PyException,
    "A failure inside oodtool, ONNX Runtime or a plugin."
);
create_exception!(
    _oodtool,
    UsageError,
    OodError,
    "A bad argument or input file; the message says which."
);
create_exception!(
    _oodtool,
    AlphaNotCalibrated,
    UsageError,
    "The alpha was not calibrated for this detector."
);

create_exception!(
    _oodtool,
    InputFileError,
    UsageError,
    "A file that is not what it claims or cannot be read (a bundle, a detector, a state); the message names it."
);
create_exception!(
    _oodtool,
    PluginNotFound,
    UsageError,
    "No usable plugin of the detector's name where the filter looked."
);
create_exception!(
    _oodtool,
    PluginFailure,
    OodError,
    "A plugin failed inside (an error or a panic it returned)."
);
create_exception!(
    _oodtool,
    RuntimeUnavailable,
    OodError,
    "ONNX Runtime is missing, of the wrong version, or failed to start."
);

/// Each kind of failure its own class: bad input (UsageError and below) or
/// a failure inside (OodError and below).
fn err(e: oodtool::Error) -> PyErr {
    use oodtool::Error as E;
    let m = e.to_string();
    match &e {
        E::AlphaNotCalibrated { .. } => AlphaNotCalibrated::new_err(m),
        E::PluginNotFound { .. } => PluginNotFound::new_err(m),
        E::Input { .. } => InputFileError::new_err(m),
        E::Io { .. } if e.is_user_error() => InputFileError::new_err(m),
        E::Plugin { .. } if !e.is_user_error() => PluginFailure::new_err(m),
        E::Runtime(_) => RuntimeUnavailable::new_err(m),
        _ if e.is_user_error() => UsageError::new_err(m),
        _ => OodError::new_err(m),
    }
}

fn usage(message: impl Into<String>) -> PyErr {
    UsageError::new_err(message.into())
}

/// The shape an array argument must have.
#[derive(Clone, Copy)]
enum Want<'a> {
    /// `[d]`: one state or one control.
    Vector(usize),
    /// `[n, d]` for any n: rows of states, controls or candidates.
    Rows(usize),
    /// Exactly this shape (an observation as the manifest declares it).
    Exact(&'a [usize]),
    /// One dimension, any length.
    Any,
}

impl Want<'_> {
    fn check(&self, what: &str, shape: &[usize]) -> PyResult<usize> {
        let (ok, rows, wanted) = match *self {
            Want::Vector(d) => (shape == [d], 1, format!("[{d}]")),
            Want::Rows(d) => (
                shape.len() == 2 && shape[1] == d,
                shape.first().copied().unwrap_or(0),
                format!("[n, {d}]"),
            ),
            Want::Exact(s) => (shape == s, 1, format!("{s:?}")),
            Want::Any => (shape.len() == 1, 1, "[n]".into()),
        };
        if ok {
            Ok(rows)
        } else {
            Err(usage(format!(
                "`{what}` must have shape {wanted}; it has shape {shape:?}"
            )))
        }
    }
}

/// `value` as a C-contiguous float32 array of the wanted shape, flattened,
/// with its row count; refuses anything that is not numbers. Shapes are
/// checked exactly, never reinterpreted from the element count: a [4, 2]
/// candidate set on a one-dimensional control is an error, not 8 controls.
fn floats(
    py: Python<'_>,
    value: &Bound<'_, PyAny>,
    what: &str,
    want: Want<'_>,
) -> PyResult<(Vec<f32>, usize)> {
    let np = py.import("numpy")?;
    let raw = np.call_method1("asarray", (value,))?;
    let kind: String = raw.getattr("dtype")?.getattr("kind")?.extract()?;
    if !"fiub".contains(kind.as_str()) {
        return Err(usage(format!(
            "`{what}` must hold numbers; its dtype is {}",
            raw.getattr("dtype")?.str()?
        )));
    }
    let shape: Vec<usize> = raw.getattr("shape")?.extract()?;
    let rows = want.check(what, &shape)?;
    let array = np.call_method1("ascontiguousarray", (raw, "float32"))?;
    let array = array.downcast_into::<numpy::PyArrayDyn<f32>>()?;
    let values = array.readonly().as_slice()?.to_vec();
    Ok((values, rows))
}

fn level(a: f64) -> PyResult<Alpha> {
    Alpha::new(a).map_err(err)
}

/// `k` candidate controls drawn uniformly within the bundle's bounds; state
/// i of a call draws from (seed, i) alone.
#[pyclass(frozen, module = "oodtool")]
#[derive(Clone)]
struct Uniform {
    #[pyo3(get)]
    k: usize,
    #[pyo3(get)]
    seed: u64,
}

#[pymethods]
impl Uniform {
    #[new]
    #[pyo3(signature = (k, seed = 0))]
    fn new(k: usize, seed: u64) -> PyResult<Self> {
        if k > f::MAX_CANDIDATES {
            return Err(usage(format!(
                "Uniform(k={k}): at most {} candidate controls a state",
                f::MAX_CANDIDATES
            )));
        }
        Ok(Uniform { k, seed })
    }

    fn __repr__(&self) -> String {
        format!("Uniform(k={}, seed={})", self.k, self.seed)
    }
}

/// The grid of `per_dim` evenly spaced values per control dimension over
/// the bundle's bounds, both bounds included (per_dim^Du controls).
#[pyclass(frozen, module = "oodtool")]
#[derive(Clone)]
struct Grid {
    #[pyo3(get)]
    per_dim: usize,
}

#[pymethods]
impl Grid {
    #[new]
    fn new(per_dim: usize) -> PyResult<Self> {
        if per_dim == 0 || per_dim > f::MAX_CANDIDATES {
            return Err(usage(format!(
                "Grid(per_dim={per_dim}): between 1 and {} values a dimension",
                f::MAX_CANDIDATES
            )));
        }
        Ok(Grid { per_dim })
    }

    fn __repr__(&self) -> String {
        format!("Grid(per_dim={})", self.per_dim)
    }
}

/// The bundle's declared discrete control set.
#[pyclass(frozen, module = "oodtool")]
#[derive(Clone)]
struct Discrete;

#[pymethods]
impl Discrete {
    #[new]
    fn new() -> Self {
        Discrete
    }

    fn __repr__(&self) -> &'static str {
        "Discrete()"
    }
}

enum Spec {
    Explicit(Vec<f32>),
    Uniform { k: usize, seed: u64 },
    Grid(usize),
    Discrete,
}

impl Spec {
    fn read(py: Python<'_>, value: &Bound<'_, PyAny>, du: usize) -> PyResult<Spec> {
        if let Ok(u) = value.downcast::<Uniform>() {
            let u = u.get();
            return Ok(Spec::Uniform {
                k: u.k,
                seed: u.seed,
            });
        }
        if value.downcast::<Discrete>().is_ok() {
            return Ok(Spec::Discrete);
        }
        if let Ok(g) = value.downcast::<Grid>() {
            return Ok(Spec::Grid(g.get().per_dim));
        }
        floats(py, value, "candidates", Want::Rows(du)).map(|(v, _)| Spec::Explicit(v))
    }

    fn get(&self) -> Candidates<'_> {
        match self {
            Spec::Explicit(v) => Candidates::Explicit(v),
            Spec::Uniform { k, seed } => Candidates::Uniform { k: *k, seed: *seed },
            Spec::Grid(per_dim) => Candidates::Grid { per_dim: *per_dim },
            Spec::Discrete => Candidates::Discrete,
        }
    }
}

fn matrix<'py>(
    py: Python<'py>,
    values: &[f32],
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let rows = values.len().checked_div(cols).unwrap_or(0);
    PyArray1::from_slice(py, values).reshape([rows, cols])
}

/// One step of the safety filter: `control` to execute ([Du]); `chosen`,
/// None when the reference control is kept, else the candidate executed;
/// `candidates` [K, Du] and their `candidate_scores`; `best_candidate`
/// (lowest index among ties) and `best_score`; `all_ood`: every candidate
/// is OOD; `needs_fallback`: the reference was rejected and every candidate
/// is OOD, so the control is only the least OOD one and the planner should
/// take its own fallback.
#[pyclass(frozen, get_all, module = "oodtool")]
struct Decision {
    control: Py<PyArray1<f32>>,
    chosen: Option<usize>,
    reference_rejected: bool,
    reference_score: f32,
    reference_p_value: f64,
    candidates: Py<PyArray2<f32>>,
    candidate_scores: Py<PyArray1<f32>>,
    best_candidate: usize,
    best_score: f32,
    tau: f32,
    all_ood: bool,
    needs_fallback: bool,
    warnings: Vec<String>,
    /// The filter's own monitor after this step (`Filter.open(monitor=...)`),
    /// as `Monitor.update` returns it; None without one.
    monitor: Option<Py<PyDict>>,
}

impl Decision {
    fn new(py: Python<'_>, d: f::Decision, du: usize) -> PyResult<Decision> {
        let needs_fallback = d.needs_fallback();
        let monitor = d
            .monitor
            .map(|u| monitor::update_dict(py, &u).map(Bound::unbind))
            .transpose()?;
        Ok(Decision {
            monitor,
            control: PyArray1::from_vec(py, d.control).unbind(),
            chosen: match d.choice {
                Choice::Reference => None,
                Choice::Candidate(i) => Some(i),
            },
            reference_rejected: d.reference_rejected,
            reference_score: d.reference_score,
            reference_p_value: d.reference_p_value,
            candidates: matrix(py, &d.candidates, du)?.unbind(),
            candidate_scores: PyArray1::from_vec(py, d.candidate_scores).unbind(),
            best_candidate: d.best_candidate,
            best_score: d.best_score,
            tau: d.tau,
            all_ood: d.all_ood,
            needs_fallback,
            warnings: d.warnings.iter().map(ToString::to_string).collect(),
        })
    }
}

#[pymethods]
impl Decision {
    fn __repr__(&self) -> String {
        format!(
            "Decision(chosen={:?}, reference_score={}, best_candidate={}, best_score={}, tau={}, all_ood={})",
            self.chosen, self.reference_score, self.best_candidate, self.best_score, self.tau, self.all_ood
        )
    }
}

/// The plugin folders a filter searches when the caller names none: the
/// package's own `plugins/` (set by `oodtool/__init__.py`), so that an
/// installed wheel finds the plugins it ships wherever it is installed.
static PACKAGE_PLUGINS: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

/// Plugin folders: the given ones only; else the package's own plugins
/// ahead of the documented search order (`OODTOOL_PLUGIN_PATH`, the user
/// folder, the executable's folder): the one rule of every binding,
/// `host/EMBEDDING.md` ("Finding plugins").
fn plugin_search(dirs: Option<Vec<PathBuf>>) -> PluginSearch {
    if let Some(dirs) = dirs {
        return PluginSearch::Dirs(dirs);
    }
    let package = PACKAGE_PLUGINS
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    PluginSearch::search_order_after(package)
}

/// Sets the folders searched ahead of the search order when a call names
/// no `plugin_dirs` (the `oodtool` package passes its own `plugins/`).
#[pyfunction]
fn use_package_plugins(dirs: Vec<PathBuf>) {
    *PACKAGE_PLUGINS.lock().unwrap_or_else(|p| p.into_inner()) = dirs;
}

fn options(
    plugin_dirs: Option<Vec<PathBuf>>,
    onnx_threads: usize,
    surrogate_threads: usize,
    allow_unbound_detector: bool,
    allow_infinite_threshold: bool,
    out_of_bounds: &str,
) -> PyResult<FilterOptions> {
    let out_of_bounds = match out_of_bounds {
        "reject" => f::OutOfBounds::Reject,
        "score" => f::OutOfBounds::Score,
        other => {
            return Err(usage(format!(
                "out_of_bounds={other:?}: \"reject\" (the default: a control outside the bounds is OOD) or \"score\""
            )))
        }
    };
    Ok(FilterOptions::default()
        .plugins(plugin_search(plugin_dirs))
        .threads(Threads {
            onnx: onnx_threads,
            surrogate: surrogate_threads,
        })
        .allow_unbound_detector(allow_unbound_detector)
        .allow_infinite_threshold(allow_infinite_threshold)
        .out_of_bounds(out_of_bounds))
}

/// Three arrays (z [n, Dz], u [n, Du], z_pred [n, Dz]): a tuple, or a
/// mapping with those keys (an `np.load` of a latent file).
fn transitions(
    py: Python<'_>,
    value: &Bound<'_, PyAny>,
    what: &str,
    (dz, du): (usize, usize),
) -> PyResult<[(Vec<f32>, usize); 3]> {
    let get = |i: usize, key: &str| -> PyResult<Bound<'_, PyAny>> {
        if let Ok(d) = value.downcast::<PyDict>() {
            return d
                .get_item(key)?
                .ok_or_else(|| usage(format!("`{what}` has no `{key}`")));
        }
        if value.hasattr("keys")? {
            return value.get_item(key);
        }
        value.get_item(i)
    };
    let t = [
        floats(py, &get(0, "z")?, &format!("{what}.z"), Want::Rows(dz))?,
        floats(py, &get(1, "u")?, &format!("{what}.u"), Want::Rows(du))?,
        floats(
            py,
            &get(2, "z_pred")?,
            &format!("{what}.z_pred"),
            Want::Rows(dz),
        )?,
    ];
    if t[1].1 != t[0].1 || t[2].1 != t[0].1 {
        return Err(usage(format!(
            "`{what}` holds {} z, {} u and {} z_pred rows; one of each per transition",
            t[0].1, t[1].1, t[2].1
        )));
    }
    Ok(t)
}

fn view<'a>(
    t: &'a [(Vec<f32>, usize); 3],
    what: &str,
    (dz, du): (usize, usize),
) -> PyResult<Transitions<'a>> {
    Transitions::new(t[0].1, dz, du, &t[0].0, &t[1].0, &t[2].0)
        .map_err(|e| usage(format!("`{what}`: {}", e.message)))
}

/// A world-model bundle, a detector and its calibration, bound together.
/// Share one per process: calls from many threads are serialized inside.
#[pyclass(frozen, module = "oodtool")]
struct Filter {
    inner: Arc<f::Filter>,
}

#[pymethods]
impl Filter {
    /// Opens the bundle folder and a calibrated detector folder, checks that
    /// they belong together, and warms up.
    #[staticmethod]
    #[pyo3(signature = (bundle, detector, *, plugin_dirs = None, onnx_threads = 1, surrogate_threads = 1,
                        allow_unbound_detector = false, allow_infinite_threshold = false,
                        out_of_bounds = "reject", monitor = None))]
    #[allow(clippy::too_many_arguments)]
    fn open(
        py: Python<'_>,
        bundle: PathBuf,
        detector: PathBuf,
        plugin_dirs: Option<Vec<PathBuf>>,
        onnx_threads: usize,
        surrogate_threads: usize,
        allow_unbound_detector: bool,
        allow_infinite_threshold: bool,
        out_of_bounds: &str,
        monitor: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Filter> {
        let mut o = options(
            plugin_dirs,
            onnx_threads,
            surrogate_threads,
            allow_unbound_detector,
            allow_infinite_threshold,
            out_of_bounds,
        )?;
        if let Some(d) = monitor {
            o = o.monitor(monitor::config_from_dict(d)?);
        }
        let inner = py
            .allow_threads(|| f::Filter::open(&bundle, &detector, &o))
            .map_err(err)?;
        Ok(Filter {
            inner: Arc::new(inner),
        })
    }

    /// Fits the plugin's surrogate on `train` and calibrates it on
    /// `calibration` (each (z, u, z_pred), or a mapping with those keys) at
    /// `alphas`, in memory: no files. `config` is the plugin's config.
    #[staticmethod]
    #[pyo3(signature = (bundle, plugin, train, calibration, alphas, *, config = None, seed = 0,
                        plugin_dirs = None, onnx_threads = 1, surrogate_threads = 1,
                        allow_infinite_threshold = false, out_of_bounds = "reject"))]
    #[allow(clippy::too_many_arguments)]
    fn fit(
        py: Python<'_>,
        bundle: PathBuf,
        plugin: &str,
        train: &Bound<'_, PyAny>,
        calibration: &Bound<'_, PyAny>,
        alphas: Vec<f64>,
        config: Option<&Bound<'_, PyAny>>,
        seed: u64,
        plugin_dirs: Option<Vec<PathBuf>>,
        onnx_threads: usize,
        surrogate_threads: usize,
        allow_infinite_threshold: bool,
        out_of_bounds: &str,
    ) -> PyResult<Filter> {
        let config = match config {
            None => "{}".to_owned(),
            Some(c) => py.import("json")?.call_method1("dumps", (c,))?.extract()?,
        };
        let alphas = alphas
            .into_iter()
            .map(level)
            .collect::<PyResult<Vec<_>>>()?;
        let o = options(
            plugin_dirs,
            onnx_threads,
            surrogate_threads,
            false,
            allow_infinite_threshold,
            out_of_bounds,
        )?;
        let b = py
            .allow_threads(|| {
                Bundle::open(
                    &bundle,
                    BundleOptions {
                        intra_threads: onnx_threads,
                    },
                )
            })
            .map_err(err)?;
        let dims = (b.dz(), b.du());
        let train = transitions(py, train, "train", dims)?;
        let cal = transitions(py, calibration, "calibration", dims)?;
        let (train_view, cal_view) = (
            view(&train, "train", dims)?,
            view(&cal, "calibration", dims)?,
        );
        let inner = py
            .allow_threads(|| {
                let registry = o.registry();
                let lib = registry.get(plugin)?;
                let spec = f::FitSpec {
                    config: &config,
                    seed,
                    train: train_view,
                    calibration: cal_view,
                    alphas: &alphas,
                };
                f::Filter::fit(b, lib, spec, &o)
            })
            .map_err(err)?;
        Ok(Filter {
            inner: Arc::new(inner),
        })
    }

    #[getter]
    fn dz(&self) -> usize {
        self.inner.info().dz
    }
    #[getter]
    fn du(&self) -> usize {
        self.inner.info().du
    }
    #[getter]
    fn plugin(&self) -> String {
        self.inner.info().plugin.clone()
    }
    #[getter]
    fn bundle_sha256(&self) -> String {
        self.inner.info().bundle_sha256.clone()
    }
    /// The calibrated alphas, in calibration order.
    #[getter]
    fn alphas(&self) -> Vec<f64> {
        self.inner.alphas().iter().map(|a| a.get()).collect()
    }
    /// Notes from opening (a plugin version that differs, a failed warm-up).
    #[getter]
    fn notes(&self) -> Vec<String> {
        self.inner.notes().iter().map(ToString::to_string).collect()
    }

    /// The state of the filter's own monitor as JSON (None without one).
    fn monitor_state(&self) -> Option<String> {
        self.inner.own_monitor_state().map(|s| s.to_json())
    }

    /// Restores the filter's own monitor from `monitor_state()`'s JSON.
    fn restore_monitor(&self, state: &str) -> PyResult<()> {
        let state = oodtool::monitor::MonitorState::from_json(state).map_err(err)?;
        self.inner.restore_own_monitor(state).map_err(err)
    }

    /// Starts the filter's own monitor over.
    fn reset_monitor(&self) {
        self.inner.reset_own_monitor();
    }

    /// The threshold tau at a calibrated alpha.
    fn threshold(&self, alpha: f64) -> PyResult<f32> {
        Ok(self.inner.threshold(level(alpha)?).map_err(err)?.tau)
    }

    /// The conformal p-value of a score; 0 for NaN.
    fn p_value(&self, score: f32) -> f64 {
        self.inner.p_value(score)
    }

    /// Scores every candidate control from state `z` [Dz]: a dict of
    /// `controls` [K, Du], `z_pred` [K, Dz], `scores`, `p_values`, `ood`
    /// [K], `tau` and `warnings`.
    fn score_controls<'py>(
        &self,
        py: Python<'py>,
        z: &Bound<'py, PyAny>,
        candidates: &Bound<'py, PyAny>,
        alpha: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let info = self.inner.info();
        let (z, _) = floats(py, z, "z", Want::Vector(info.dz))?;
        let spec = Spec::read(py, candidates, info.du)?;
        let a = level(alpha)?;
        let inner = Arc::clone(&self.inner);
        let s = py
            .allow_threads(move || inner.score_controls(&z, &spec.get(), a))
            .map_err(err)?;
        let out = PyDict::new(py);
        out.set_item("controls", matrix(py, &s.controls, info.du)?)?;
        out.set_item("z_pred", matrix(py, &s.z_pred, info.dz)?)?;
        out.set_item("scores", PyArray1::from_slice(py, &s.scores))?;
        out.set_item("p_values", PyArray1::from_slice(py, &s.p_values))?;
        out.set_item("ood", PyArray1::from_vec(py, s.ood.clone()))?;
        out.set_item("tau", s.threshold.tau)?;
        let warnings: Vec<String> = s.warnings.iter().map(ToString::to_string).collect();
        out.set_item("warnings", warnings)?;
        Ok(out)
    }

    /// The one-step safety filter: keeps `u_ref` when its transition from
    /// `z` scores at or below tau, else the lowest-scoring candidate.
    fn filter(
        &self,
        py: Python<'_>,
        z: &Bound<'_, PyAny>,
        u_ref: &Bound<'_, PyAny>,
        candidates: &Bound<'_, PyAny>,
        alpha: f64,
    ) -> PyResult<Decision> {
        let info = self.inner.info();
        let (z, _) = floats(py, z, "z", Want::Vector(info.dz))?;
        let (u, _) = floats(py, u_ref, "u_ref", Want::Vector(info.du))?;
        let spec = Spec::read(py, candidates, info.du)?;
        let a = level(alpha)?;
        let inner = Arc::clone(&self.inner);
        let d = py
            .allow_threads(move || inner.filter(&z, &u, &spec.get(), a))
            .map_err(err)?;
        Decision::new(py, d, self.inner.info().du)
    }

    /// The filter over many states: `z` [n, Dz], `u_ref` [n, Du]; one
    /// Decision per state. With `Uniform`, state i draws from (seed, i).
    fn filter_batch(
        &self,
        py: Python<'_>,
        z: &Bound<'_, PyAny>,
        u_ref: &Bound<'_, PyAny>,
        candidates: &Bound<'_, PyAny>,
        alpha: f64,
    ) -> PyResult<Vec<Decision>> {
        let info = self.inner.info();
        let (z, n) = floats(py, z, "z", Want::Rows(info.dz))?;
        let (u, m) = floats(py, u_ref, "u_ref", Want::Rows(info.du))?;
        if n != m {
            return Err(usage(format!(
                "`z` holds {n} states and `u_ref` {m} controls: one reference control per state"
            )));
        }
        let spec = Spec::read(py, candidates, info.du)?;
        let a = level(alpha)?;
        let inner = Arc::clone(&self.inner);
        let out = py
            .allow_threads(move || inner.filter_batch(&z, &u, &spec.get(), a))
            .map_err(err)?;
        let du = self.inner.info().du;
        out.into_iter().map(|d| Decision::new(py, d, du)).collect()
    }

    /// The filter over an imagined rollout of `horizon` steps (1 to 64; 1
    /// is `filter`): a control is rejected when any transition of its
    /// rollout is OOD, and each control scores its rollout's largest score.
    /// `rollout` is "held" (the first control held) or "least_ood" (each
    /// later step the least-OOD candidate).
    #[pyo3(signature = (z, u_ref, candidates, alpha, horizon, rollout = "held"))]
    #[allow(clippy::too_many_arguments)]
    fn filter_ahead(
        &self,
        py: Python<'_>,
        z: &Bound<'_, PyAny>,
        u_ref: &Bound<'_, PyAny>,
        candidates: &Bound<'_, PyAny>,
        alpha: f64,
        horizon: usize,
        rollout: &str,
    ) -> PyResult<Decision> {
        let info = self.inner.info();
        let (z, _) = floats(py, z, "z", Want::Vector(info.dz))?;
        let (u, _) = floats(py, u_ref, "u_ref", Want::Vector(info.du))?;
        let spec = Spec::read(py, candidates, info.du)?;
        let a = level(alpha)?;
        let rollout = match rollout {
            "held" => f::Rollout::Held,
            "least_ood" => f::Rollout::LeastOod,
            other => {
                return Err(usage(format!(
                    "rollout={other:?}: \"held\" or \"least_ood\""
                )))
            }
        };
        let lookahead = f::Lookahead::new(horizon, rollout).map_err(err)?;
        let inner = Arc::clone(&self.inner);
        let d = py
            .allow_threads(move || inner.filter_ahead(&z, &u, &spec.get(), a, lookahead))
            .map_err(err)?;
        Decision::new(py, d, self.inner.info().du)
    }

    /// Whether `z` lies in the avoid set at `alpha` (every candidate OOD):
    /// (in_avoid_set, best_candidate, best_score).
    fn in_avoid_set(
        &self,
        py: Python<'_>,
        z: &Bound<'_, PyAny>,
        candidates: &Bound<'_, PyAny>,
        alpha: f64,
    ) -> PyResult<(bool, usize, f32)> {
        let info = self.inner.info();
        let (z, _) = floats(py, z, "z", Want::Vector(info.dz))?;
        let spec = Spec::read(py, candidates, info.du)?;
        let a = level(alpha)?;
        let inner = Arc::clone(&self.inner);
        let c = py
            .allow_threads(move || inner.in_avoid_set(&z, &spec.get(), a))
            .map_err(err)?;
        Ok((c.in_avoid_set, c.best_candidate, c.best_score))
    }

    /// A new observer at the start of an episode.
    fn observer(&self) -> Observer {
        let dtypes = self.inner.with_bundle(|b| {
            b.manifest
                .observations
                .iter()
                .map(|o| (o.name.clone(), o.dtype.clone(), o.shape.clone()))
                .collect()
        });
        Observer {
            inner: f::Observer::new(Arc::clone(&self.inner)),
            dtypes,
        }
    }

    fn __repr__(&self) -> String {
        let i = self.inner.info();
        format!(
            "Filter(plugin={:?}, dz={}, du={}, alphas={:?})",
            i.plugin,
            i.dz,
            i.du,
            self.alphas()
        )
    }
}

/// Turns one episode's raw observations into latents, carrying a recurrent
/// encoder's state. One thread at a time.
#[pyclass(module = "oodtool")]
struct Observer {
    inner: f::Observer<Arc<f::Filter>>,
    dtypes: Vec<(String, Dtype, Vec<usize>)>,
}

enum Owned {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

#[pymethods]
impl Observer {
    /// Encodes one step: `obs` is one array per manifest observation (a
    /// list, or one array when the bundle has one), `u_prev` the control
    /// applied at the previous step. Returns z [Dz].
    fn observe<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        u_prev: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let arrays: Vec<Bound<'py, PyAny>> =
            if self.dtypes.len() == 1 && !obs.is_instance_of::<pyo3::types::PyList>() {
                vec![obs.clone()]
            } else {
                obs.try_iter()?.collect::<PyResult<_>>()?
            };
        if arrays.len() != self.dtypes.len() {
            return Err(usage(format!(
                "{} observation arrays given; the bundle declares {}",
                arrays.len(),
                self.dtypes.len()
            )));
        }
        let mut owned = Vec::new();
        for (a, (name, dtype, shape)) in arrays.iter().zip(&self.dtypes) {
            let what = format!("observation {name}");
            owned.push(match dtype {
                Dtype::Float32 => Owned::F32(floats(py, a, &what, Want::Exact(shape))?.0),
                Dtype::Uint8 => {
                    let arr = a.downcast::<numpy::PyArrayDyn<u8>>().map_err(|_| {
                        usage(format!(
                            "observation `{name}` must be a uint8 array, as the bundle declares"
                        ))
                    })?;
                    // A channels-first frame has the right element count
                    // and would encode to garbage: the shape must match.
                    Want::Exact(shape).check(&what, arr.shape())?;
                    let np = py.import("numpy")?;
                    let c = np.call_method1("ascontiguousarray", (arr,))?;
                    let c = c.downcast_into::<numpy::PyArrayDyn<u8>>()?;
                    let v = c.readonly().as_slice()?.to_vec();
                    Owned::U8(v)
                }
            });
        }
        let du = self.inner.filter().info().du;
        let (u, _) = floats(py, u_prev, "u_prev", Want::Vector(du))?;
        let observer = &mut self.inner;
        let z = py
            .allow_threads(move || {
                let data: Vec<ObsData<'_>> = owned
                    .iter()
                    .map(|o| match o {
                        Owned::F32(v) => ObsData::F32(v),
                        Owned::U8(v) => ObsData::U8(v),
                    })
                    .collect();
                observer.observe(&data, &u)
            })
            .map_err(err)?;
        Ok(PyArray1::from_vec(py, z))
    }

    /// Starts a new episode.
    fn reset(&mut self) {
        self.inner.reset();
    }
}

/// Names the libonnxruntime to load (the `oodtool` package passes the one
/// of the `onnxruntime` wheel); refused once another has been loaded.
#[pyfunction]
fn use_onnxruntime(path: PathBuf) -> PyResult<()> {
    oodtool_onnx::runtime::use_library(&path).map_err(|e| OodError::new_err(e.to_string()))
}

#[pymodule]
fn _oodtool(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Filter>()?;
    m.add_class::<Observer>()?;
    m.add_class::<Decision>()?;
    m.add_class::<Uniform>()?;
    m.add_class::<Discrete>()?;
    m.add_class::<Grid>()?;
    m.add_class::<monitor::Monitor>()?;
    m.add_function(wrap_pyfunction!(use_onnxruntime, m)?)?;
    m.add_function(wrap_pyfunction!(use_package_plugins, m)?)?;
    m.add("OodError", m.py().get_type::<OodError>())?;
    m.add("UsageError", m.py().get_type::<UsageError>())?;
    m.add(
        "AlphaNotCalibrated",
        m.py().get_type::<AlphaNotCalibrated>(),
    )?;
    m.add("InputFileError", m.py().get_type::<InputFileError>())?;
    m.add("PluginNotFound", m.py().get_type::<PluginNotFound>())?;
    m.add("PluginFailure", m.py().get_type::<PluginFailure>())?;
    m.add(
        "RuntimeUnavailable",
        m.py().get_type::<RuntimeUnavailable>(),
    )?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("MAX_CANDIDATES", f::MAX_CANDIDATES)?;
    Ok(())
}
