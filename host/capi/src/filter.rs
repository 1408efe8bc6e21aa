//! The filter handle: open, free, its calibration, and the verbs.

use std::ffi::c_char;
use std::sync::{Arc, Mutex};

use oodtool::filter::{
    Candidates, Choice, Decision, Filter, FilterOptions, Lookahead, OutOfBounds, PluginSearch,
    Rollout, Threads,
};
use oodtool::Alpha;

use crate::{
    copy_out, fail_unguarded, guard, path, put, slice, write_message, Fail, OodStatus, Outcome,
};

/// A bundle, a detector and its calibration, bound together
/// (`oodtool::filter::Filter`). Shareable across threads; a failure's
/// message is kept both per handle (`ood_filter_last_error`) and per
/// thread (`ood_last_error`).
pub struct OodFilter {
    pub(crate) filter: Arc<Filter>,
    last_error: Mutex<String>,
}

impl OodFilter {
    pub(crate) fn record(&self, message: &str) {
        *self.last_error.lock().unwrap_or_else(|p| p.into_inner()) = message.to_owned();
    }
}

/// How `ood_filter_open` finds plugins and ONNX Runtime, and the risks it
/// accepts. Start from `ood_open_options_default()`. These are the Rust
/// library's `FilterOptions`, field for field.
#[repr(C)]
pub struct OodOpenOptions {
    /// Folders to load plugins from, `n_plugin_dirs` of them; only these
    /// are searched. With none: the plugins installed beside the library
    /// (`<libdir>/oodtool/plugins`, as `make install-capi` lays them out),
    /// then `OODTOOL_PLUGIN_PATH`, the per-user data folder, the
    /// executable's folder. (The one plugin-search rule of every binding:
    /// `host/EMBEDDING.md`, "Finding plugins".) World-writable plugins are
    /// always refused here.
    pub plugin_dirs: *const *const c_char,
    pub n_plugin_dirs: usize,
    /// The libonnxruntime to load, or NULL for the search order
    /// (`ORT_DYLIB_PATH`, then the one installed beside the library in
    /// `<libdir>/oodtool/`, then `deps/onnxruntime/` of the source tree).
    /// The first filter opened in a process decides; a later, different
    /// path is refused.
    pub onnxruntime_path: *const c_char,
    /// ONNX Runtime intra-op threads for the world model (default 1).
    pub onnx_threads: usize,
    /// The surrogate's `threads` setting, where its plugin has one
    /// (default 1; 0 keeps the detector's).
    pub surrogate_threads: usize,
    /// Accept a detector that records no world model. Risk: nothing shows
    /// that its latents come from this bundle.
    pub allow_unbound_detector: bool,
    /// Accept a calibrated alpha whose threshold is +inf. Risk: the filter
    /// never rejects anything at that alpha.
    pub allow_infinite_threshold: bool,
    /// Score a control outside the bundle's bounds like any other. By
    /// default (false) it counts as OOD whatever it scores: the model never
    /// saw a control there.
    pub score_out_of_bounds: bool,
    /// A monitor the filter owns, or NULL for none: every `ood_filter` call
    /// then feeds it the executed transition, and the decision carries its
    /// update (`OodDecision.monitor`). See `ood_filter_monitor_save`.
    pub monitor: *const crate::monitor::OodMonitorConfig,
}

/// The defaults: the plugin search order, ONNX Runtime from its search
/// order, one thread each, no risks accepted, no monitor.
#[no_mangle]
pub extern "C" fn ood_open_options_default() -> OodOpenOptions {
    OodOpenOptions {
        plugin_dirs: std::ptr::null(),
        n_plugin_dirs: 0,
        onnxruntime_path: std::ptr::null(),
        onnx_threads: 1,
        surrogate_threads: 1,
        allow_unbound_detector: false,
        allow_infinite_threshold: false,
        score_out_of_bounds: false,
        monitor: std::ptr::null(),
    }
}

/// The Rust options `o` stands for (and the ONNX Runtime it names, chosen
/// for the process).
///
/// # Safety
///
/// `o.plugin_dirs` is NULL or points to `o.n_plugin_dirs` pointers, each
/// NULL or a NUL-terminated string; `o.onnxruntime_path` is NULL or a
/// NUL-terminated string.
unsafe fn filter_options(o: &OodOpenOptions) -> Result<FilterOptions, Fail> {
    // SAFETY: the caller promises `n_plugin_dirs` pointers at `plugin_dirs`.
    let dirs = unsafe { slice(o.plugin_dirs, o.n_plugin_dirs, "plugin_dirs")? };
    let dirs = dirs
        .iter()
        // SAFETY: the caller promises each is NULL or a NUL-terminated string.
        .map(|&d| unsafe { path(d, "plugin_dirs[i]") })
        .collect::<Result<Vec<_>, _>>()?;
    let plugins = if dirs.is_empty() {
        // The installed plugins first, then the documented search order.
        PluginSearch::search_order_after(crate::installed::plugin_dir())
    } else {
        PluginSearch::Dirs(dirs)
    };
    let options = FilterOptions::default()
        .plugins(plugins)
        .threads(Threads {
            onnx: o.onnx_threads,
            surrogate: o.surrogate_threads,
        })
        .allow_unbound_detector(o.allow_unbound_detector)
        .allow_infinite_threshold(o.allow_infinite_threshold)
        .out_of_bounds(if o.score_out_of_bounds {
            OutOfBounds::Score
        } else {
            OutOfBounds::Reject
        });
    // SAFETY: the caller promises NULL or a valid `OodMonitorConfig`.
    let options = match unsafe { o.monitor.as_ref() } {
        Some(c) => options.monitor(crate::monitor::config(c)?),
        None => options,
    };
    let installed = || {
        std::env::var_os(oodtool_onnx::runtime::ORT_ENV)
            .filter(|v| !v.is_empty())
            .is_none()
            .then(crate::installed::onnxruntime)
            .flatten()
    };
    let chosen = if o.onnxruntime_path.is_null() {
        installed()
    } else {
        // SAFETY: the caller promises a NUL-terminated string.
        Some(unsafe { path(o.onnxruntime_path, "onnxruntime_path")? })
    };
    if let Some(lib) = chosen {
        oodtool_onnx::runtime::use_library(&lib)
            .map_err(|e| Fail::new(OodStatus::Usage, e.to_string()))?;
    }
    Ok(options)
}

/// Opens the bundle folder and the calibrated detector folder, checks that
/// they belong together, and warms up. On success `*out` holds a handle to
/// free with `ood_filter_free`; on failure the message goes to `error`
/// (`error_len` bytes, truncated, NUL-terminated; NULL to skip) and to the
/// thread's `ood_last_error`. `options` may be NULL for the defaults.
///
/// # Safety
///
/// `bundle_dir` and `detector_dir` are NULL or NUL-terminated strings;
/// `options` is NULL or points to an `OodOpenOptions` whose pointers keep
/// its fields' promises; `out` is NULL or points to a writable
/// `OodFilter *`; `error` is NULL or points to `error_len` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_open(
    bundle_dir: *const c_char,
    detector_dir: *const c_char,
    options: *const OodOpenOptions,
    out: *mut *mut OodFilter,
    error: *mut c_char,
    error_len: usize,
) -> OodStatus {
    let record = |m: &str| {
        // SAFETY: the caller promises `error_len` writable bytes at a
        // non-NULL `error`.
        unsafe { write_message(m, error, error_len) };
    };
    guard(record, || {
        // SAFETY: the caller promises NULL or a NUL-terminated string.
        let bundle = unsafe { path(bundle_dir, "bundle_dir")? };
        // SAFETY: as for `bundle_dir`.
        let detector = unsafe { path(detector_dir, "detector_dir")? };
        if out.is_null() {
            return Err(Fail::null("out"));
        }
        let defaults = ood_open_options_default();
        // SAFETY: the caller promises NULL or a valid `OodOpenOptions`.
        let o = unsafe { options.as_ref() }.unwrap_or(&defaults);
        // SAFETY: the caller promises that the options' pointers keep the
        // promises their fields document.
        let options = unsafe { filter_options(o)? };
        let filter = Filter::open(&bundle, &detector, &options)?;
        let handle = Box::new(OodFilter {
            filter: Arc::new(filter),
            last_error: Mutex::new(String::new()),
        });
        // SAFETY: `out` is non-NULL (checked above) and the caller promises
        // it writable.
        unsafe { out.write(Box::into_raw(handle)) };
        Ok(())
    })
}

/// Frees a filter handle (NULL is ignored). Free its observers first.
///
/// # Safety
///
/// `filter` is NULL or a handle from `ood_filter_open` not yet freed, and
/// no other thread uses it during or after this call.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_free(filter: *mut OodFilter) {
    if !filter.is_null() {
        // SAFETY: the pointer came from ood_filter_open (Box::into_raw) and
        // is freed once, with no other user (the caller's promise).
        let _ = std::panic::catch_unwind(|| drop(unsafe { Box::from_raw(filter) }));
    }
}

/// Copies the handle's last failure message into `buf` (`len` bytes,
/// truncated, NUL-terminated); returns the message's full length. The
/// message is the handle's latest failure from whichever thread made it:
/// with a handle shared by several threads it can be another thread's. To
/// read the message of this thread's own failed call, use
/// `ood_last_error`.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `buf` is NULL
/// or points to `len` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_last_error(
    filter: *const OodFilter,
    buf: *mut c_char,
    len: usize,
) -> usize {
    // SAFETY: the caller promises NULL or a live handle.
    let Some(f) = (unsafe { filter.as_ref() }) else {
        // SAFETY: the caller promises `len` writable bytes at a non-NULL `buf`.
        return unsafe { write_message("the filter handle is NULL", buf, len) };
    };
    let message = f
        .last_error
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    // SAFETY: as above; `message` is a copy, apart from `buf`.
    unsafe { write_message(&message, buf, len) }
}

/// Runs `f` on the filter behind `handle`, recording a failure there and
/// as the thread's last error.
///
/// # Safety
///
/// `handle` is NULL or a live handle from `ood_filter_open`.
pub(crate) unsafe fn with_filter(
    handle: *const OodFilter,
    f: impl FnOnce(&OodFilter) -> Outcome,
) -> OodStatus {
    // SAFETY: the caller promises NULL or a live handle.
    let Some(h) = (unsafe { handle.as_ref() }) else {
        return fail_unguarded(OodStatus::NullArgument, "the filter handle is NULL");
    };
    guard(|m| h.record(m), || f(h))
}

fn alpha(a: f64) -> Result<Alpha, Fail> {
    Alpha::new(a).map_err(Fail::from)
}

/// Whether the filter's plugin instance has panicked: from then on every
/// transition scores +inf (OOD), and the filter must be freed and opened
/// again. The first panic's message goes to `buf` (`len` bytes; NULL to
/// skip).
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `buf` is NULL
/// or points to `len` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_plugin_panicked(
    filter: *const OodFilter,
    buf: *mut c_char,
    len: usize,
) -> bool {
    // SAFETY: the caller promises NULL or a live handle.
    let Some(h) = (unsafe { filter.as_ref() }) else {
        return false;
    };
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| h.filter.plugin_panicked())) {
        Ok(Some(m)) => {
            // SAFETY: the caller promises `len` writable bytes at a
            // non-NULL `buf`.
            unsafe { write_message(&m, buf, len) };
            true
        }
        _ => false,
    }
}

/// The latent and control dimensions.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `dz` and `du`
/// are NULL or point to writable `size_t`s.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_dims(
    filter: *const OodFilter,
    dz: *mut usize,
    du: *mut usize,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let info = h.filter.info();
        // SAFETY: the caller promises a writable `size_t` at a non-NULL `dz`.
        unsafe { put(dz, info.dz, "dz")? };
        // SAFETY: as for `dz`.
        unsafe { put(du, info.du, "du") }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}

/// The calibrated alphas, in calibration order: `*n` is set to their count,
/// and up to `cap` are written to `out`.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `out` is NULL
/// or points to `cap` writable doubles; `n` is NULL or points to a writable
/// `size_t`.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_alphas(
    filter: *const OodFilter,
    out: *mut f64,
    cap: usize,
    n: *mut usize,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let alphas: Vec<f64> = h.filter.alphas().iter().map(|a| a.get()).collect();
        // SAFETY: the caller promises a writable `size_t` at a non-NULL `n`.
        unsafe { put(n, alphas.len(), "n")? };
        // SAFETY: the caller promises `cap` writable doubles at a
        // non-NULL `out`.
        unsafe { copy_out(&alphas, out, cap, "out", false) }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}

/// The threshold tau at a calibrated alpha.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `tau` is NULL
/// or points to a writable float.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_threshold(
    filter: *const OodFilter,
    alpha_level: f64,
    tau: *mut f32,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let t = h.filter.threshold(alpha(alpha_level)?)?;
        // SAFETY: the caller promises a writable float at a non-NULL `tau`.
        unsafe { put(tau, t.tau, "tau") }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}

/// The conformal p-value (1 + #{calibration scores >= s}) / (n + 1) of a
/// score; 0 for NaN.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `p_value` is
/// NULL or points to a writable double.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_p_value(
    filter: *const OodFilter,
    score: f32,
    p_value: *mut f64,
) -> OodStatus {
    let call = |h: &OodFilter| {
        // SAFETY: the caller promises a writable double at a non-NULL
        // `p_value`.
        unsafe { put(p_value, h.filter.p_value(score), "p_value") }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}

/// Which controls a verb scores besides the reference.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OodCandidateKind {
    /// `controls`, row-major [n_controls, Du].
    Explicit = 0,
    /// `k` controls uniform within the bundle's bounds, drawn from
    /// (`seed`, state index) alone.
    Uniform = 1,
    /// The bundle's declared discrete control set.
    Discrete = 2,
    /// `k` evenly spaced values per control dimension over the bounds,
    /// both bounds included (k^Du controls).
    Grid = 3,
}

/// A candidate specification; `kind` is an `OodCandidateKind`. For an
/// explicit set, `controls` holds `n_controls` rows of `control_dim`
/// values, and `control_dim` must be the bundle's Du: the set's layout is
/// stated, never inferred from its length. `k` is capped at
/// `OOD_MAX_CANDIDATES`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct OodCandidates {
    pub kind: u32,
    pub controls: *const f32,
    pub n_controls: usize,
    pub control_dim: usize,
    pub k: usize,
    pub seed: u64,
}

/// The most candidate controls a state may have.
pub const OOD_MAX_CANDIDATES: usize = oodtool::filter::MAX_CANDIDATES;

/// The Rust candidates `c` stands for, on a bundle with `du` controls.
///
/// # Safety
///
/// `c` is NULL or points to an `OodCandidates` whose `controls`, for an
/// explicit set, is NULL or holds `n_controls * control_dim` floats that
/// outlive `'a` unwritten.
unsafe fn candidates<'a>(c: *const OodCandidates, du: usize) -> Result<Candidates<'a>, Fail> {
    // SAFETY: the caller promises NULL or a valid `OodCandidates`.
    let Some(c) = (unsafe { c.as_ref() }) else {
        return Err(Fail::null("candidates"));
    };
    const EXPLICIT: u32 = OodCandidateKind::Explicit as u32;
    const UNIFORM: u32 = OodCandidateKind::Uniform as u32;
    const DISCRETE: u32 = OodCandidateKind::Discrete as u32;
    const GRID: u32 = OodCandidateKind::Grid as u32;
    Ok(match c.kind {
        EXPLICIT => {
            if c.control_dim != du {
                return Err(Fail::new(
                    OodStatus::Usage,
                    format!(
                        "candidates.control_dim is {}; the bundle's controls have Du = {du}",
                        c.control_dim
                    ),
                ));
            }
            let len = c
                .n_controls
                .checked_mul(du)
                .ok_or_else(|| Fail::new(OodStatus::Usage, "n_controls * Du overflows"))?;
            // SAFETY: `control_dim == du` (checked above), so the caller's
            // promise of `n_controls * control_dim` floats is `len` of them.
            Candidates::Explicit(unsafe { slice(c.controls, len, "candidates.controls")? })
        }
        UNIFORM => Candidates::Uniform {
            k: c.k,
            seed: c.seed,
        },
        DISCRETE => Candidates::Discrete,
        GRID => Candidates::Grid { per_dim: c.k },
        other => {
            return Err(Fail::new(
                OodStatus::Usage,
                format!("candidates.kind {other} is not an OodCandidateKind"),
            ))
        }
    })
}

/// How many candidates `candidates` gives (for sizing the buffers).
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`;
/// `candidates_spec` is NULL or a valid `OodCandidates` (its `controls`
/// holding `n_controls * control_dim` floats); `k` is NULL or points to a
/// writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_candidate_count(
    filter: *const OodFilter,
    candidates_spec: *const OodCandidates,
    k: *mut usize,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let info = h.filter.info();
        // SAFETY: the caller promises a valid `OodCandidates` or NULL.
        let n = unsafe { candidates(candidates_spec, info.du)? }.count(&info.control)?;
        // SAFETY: the caller promises a writable `size_t` at a non-NULL `k`.
        unsafe { put(k, n, "k") }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}

/// Scores each candidate control from the state `z` (`z_len` = Dz): up to
/// `cap` scores (+inf where unscorable), p-values and OOD flags (0/1) at
/// `alpha`; `p_values`, `ood` and `controls_out` (cap * Du, the candidates
/// themselves) may be NULL. `*n` is set to the number of candidates.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `z` is NULL
/// or holds `z_len` floats; `candidates_spec` is NULL or a valid
/// `OodCandidates`; each output is NULL or writable for `cap` values
/// (`controls_out` for `cap * Du` floats); `n` is NULL or points to a
/// writable `size_t`.
#[no_mangle]
pub unsafe extern "C" fn ood_score_controls(
    filter: *const OodFilter,
    z: *const f32,
    z_len: usize,
    candidates_spec: *const OodCandidates,
    alpha_level: f64,
    scores: *mut f32,
    p_values: *mut f64,
    ood: *mut u8,
    controls_out: *mut f32,
    cap: usize,
    n: *mut usize,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let du = h.filter.info().du;
        // SAFETY: the caller promises `z_len` floats at a non-NULL `z`.
        let z = unsafe { slice(z, z_len, "z")? };
        // SAFETY: the caller promises a valid `OodCandidates` or NULL.
        let cands = unsafe { candidates(candidates_spec, du)? };
        let s = h.filter.score_controls(z, &cands, alpha(alpha_level)?)?;
        // SAFETY: the caller promises a writable `size_t` at a non-NULL `n`.
        unsafe { put(n, s.scores.len(), "n")? };
        // SAFETY: the caller promises `cap` writable floats at a
        // non-NULL `scores`.
        unsafe { copy_out(&s.scores, scores, cap, "scores", false)? };
        // SAFETY: `cap` writable doubles at a non-NULL `p_values`.
        unsafe { copy_out(&s.p_values, p_values, cap, "p_values", true)? };
        let flags: Vec<u8> = s.ood.iter().map(|&o| u8::from(o)).collect();
        // SAFETY: `cap` writable bytes at a non-NULL `ood`.
        unsafe { copy_out(&flags, ood, cap, "ood", true)? };
        // SAFETY: `cap * Du` writable floats at a non-NULL
        // `controls_out` (the caller's promise; saturating, so an
        // overflowing product promises no more than the address space).
        unsafe {
            copy_out(
                &s.controls,
                controls_out,
                cap.saturating_mul(du),
                "controls_out",
                true,
            )
        }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}

/// One step of the safety filter.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct OodDecision {
    /// -1: the reference control is kept; otherwise the candidate executed.
    pub chosen: i64,
    pub reference_rejected: bool,
    pub reference_score: f32,
    pub reference_p_value: f64,
    /// The lowest-scoring candidate (lowest index among ties), named even
    /// when the reference is kept or every candidate is OOD.
    pub best_candidate: usize,
    pub best_score: f32,
    pub tau: f32,
    /// Every candidate is OOD.
    pub all_ood: bool,
    /// The reference was rejected and every candidate is OOD: the control
    /// is only the least OOD one, and the planner should take its fallback.
    pub needs_fallback: bool,
    pub n_candidates: usize,
    /// Warnings the Rust API returned (controls outside the bounds,
    /// unscorable transitions); `ood_filter_plugin_panicked` tells whether
    /// the plugin instance has panicked.
    pub n_warnings: usize,
    /// Whether the filter owns a monitor (`OodOpenOptions.monitor`) and
    /// `monitor` holds its update after this step (`ood_filter` only).
    pub has_monitor: bool,
    pub monitor: crate::monitor::OodMonitorUpdate,
}

impl From<&Decision> for OodDecision {
    fn from(d: &Decision) -> Self {
        OodDecision {
            chosen: match d.choice {
                Choice::Reference => -1,
                Choice::Candidate(i) => i as i64,
            },
            reference_rejected: d.reference_rejected,
            reference_score: d.reference_score,
            reference_p_value: d.reference_p_value,
            best_candidate: d.best_candidate,
            best_score: d.best_score,
            tau: d.tau,
            all_ood: d.all_ood,
            needs_fallback: d.needs_fallback(),
            n_candidates: d.candidate_scores.len(),
            n_warnings: d.warnings.len(),
            has_monitor: d.monitor.is_some(),
            monitor: d.monitor.map(Into::into).unwrap_or_default(),
        }
    }
}

/// The one-step safety filter: keeps `u_ref` (`u_len` = Du) when its
/// transition from `z` scores at or below tau, else the lowest-scoring
/// candidate. The control to execute goes to `control_out` (Du values);
/// the candidates' scores to `candidate_scores` (up to `scores_cap`; may be
/// NULL).
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `z` is NULL
/// or holds `z_len` floats and `u_ref` `u_len`; `candidates_spec` is NULL
/// or a valid `OodCandidates`; `decision` is NULL or points to a writable
/// `OodDecision`; `control_out` is NULL or writable for `control_len`
/// floats and `candidate_scores` for `scores_cap`.
#[no_mangle]
pub unsafe extern "C" fn ood_filter(
    filter: *const OodFilter,
    z: *const f32,
    z_len: usize,
    u_ref: *const f32,
    u_len: usize,
    candidates_spec: *const OodCandidates,
    alpha_level: f64,
    decision: *mut OodDecision,
    control_out: *mut f32,
    control_len: usize,
    candidate_scores: *mut f32,
    scores_cap: usize,
) -> OodStatus {
    let decide = |f: &Filter, z: &[f32], u: &[f32], c: &Candidates<'_>| {
        Ok(f.filter(z, u, c, alpha(alpha_level)?)?)
    };
    // SAFETY: forwarded from the caller's promise.
    unsafe {
        one_state(
            filter,
            (z, z_len, u_ref, u_len, candidates_spec),
            (
                decision,
                control_out,
                control_len,
                candidate_scores,
                scores_cap,
            ),
            decide,
        )
    }
}

/// The inputs of a one-state verb: z, its length, u_ref, its length, the
/// candidate specification.
type OneStateIn = (*const f32, usize, *const f32, usize, *const OodCandidates);
/// Its outputs: the decision, the control and its length, the candidate
/// scores and their capacity.
type OneStateOut = (*mut OodDecision, *mut f32, usize, *mut f32, usize);

/// Reads a one-state verb's inputs, runs `decide`, and writes the decision,
/// the control and the candidates' scores: `ood_filter` and
/// `ood_filter_ahead` differ only in `decide`.
///
/// # Safety
///
/// As `ood_filter`.
unsafe fn one_state(
    filter: *const OodFilter,
    (z, z_len, u_ref, u_len, candidates_spec): OneStateIn,
    (decision, control_out, control_len, candidate_scores, scores_cap): OneStateOut,
    decide: impl FnOnce(&Filter, &[f32], &[f32], &Candidates<'_>) -> Result<Decision, Fail>,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let du = h.filter.info().du;
        // SAFETY: the caller promises `z_len` floats at a non-NULL `z`.
        let z = unsafe { slice(z, z_len, "z")? };
        // SAFETY: the caller promises `u_len` floats at a non-NULL `u_ref`.
        let u_ref = unsafe { slice(u_ref, u_len, "u_ref")? };
        // SAFETY: the caller promises a valid `OodCandidates` or NULL.
        let cands = unsafe { candidates(candidates_spec, du)? };
        let d = decide(&h.filter, z, u_ref, &cands)?;
        // The decision first: it says how many candidate scores there are.
        // SAFETY: the caller promises a writable `OodDecision` at a
        // non-NULL `decision`.
        unsafe { put(decision, OodDecision::from(&d), "decision")? };
        // SAFETY: `control_len` writable floats at a non-NULL `control_out`.
        unsafe { copy_out(&d.control, control_out, control_len, "control_out", false)? };
        // SAFETY: `scores_cap` writable floats at a non-NULL
        // `candidate_scores`.
        unsafe {
            copy_out(
                &d.candidate_scores,
                candidate_scores,
                scores_cap,
                "candidate_scores",
                true,
            )
        }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}

/// How an imagined rollout of `ood_filter_ahead` goes on after its first
/// control.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OodRollout {
    /// The first control is held for every step.
    Held = 0,
    /// Each later step takes the least-OOD candidate at the imagined state.
    LeastOod = 1,
}

/// The filter over an imagined rollout of `horizon` steps (1 to 64; 1 is
/// `ood_filter`): a control is rejected when any transition of its rollout
/// is OOD, and each control's score is its rollout's largest. Arguments
/// and outputs as `ood_filter`; `rollout` is an `OodRollout`.
///
/// # Safety
///
/// As `ood_filter`.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_ahead(
    filter: *const OodFilter,
    z: *const f32,
    z_len: usize,
    u_ref: *const f32,
    u_len: usize,
    candidates_spec: *const OodCandidates,
    alpha_level: f64,
    horizon: usize,
    rollout: u32,
    decision: *mut OodDecision,
    control_out: *mut f32,
    control_len: usize,
    candidate_scores: *mut f32,
    scores_cap: usize,
) -> OodStatus {
    let decide = |f: &Filter, z: &[f32], u: &[f32], c: &Candidates<'_>| {
        let rollout = match rollout {
            0 => Rollout::Held,
            1 => Rollout::LeastOod,
            other => {
                return Err(Fail::new(
                    OodStatus::Usage,
                    format!("rollout {other} is not an OodRollout"),
                ))
            }
        };
        let lookahead = Lookahead::new(horizon, rollout)?;
        Ok(f.filter_ahead(z, u, c, alpha(alpha_level)?, lookahead)?)
    };
    // SAFETY: forwarded from the caller's promise.
    unsafe {
        one_state(
            filter,
            (z, z_len, u_ref, u_len, candidates_spec),
            (
                decision,
                control_out,
                control_len,
                candidate_scores,
                scores_cap,
            ),
            decide,
        )
    }
}

/// The filter over `n_states` states at once: `z` [n_states, Dz], `u_ref`
/// [n_states, Du]; `decisions` gets n_states entries and `controls_out`
/// [n_states, Du] the controls to execute. With uniform candidates, state
/// i draws from (seed, i).
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `z` is NULL
/// or holds `n_states * Dz` floats and `u_ref` `n_states * Du`;
/// `candidates_spec` is NULL or a valid `OodCandidates`; `decisions` is
/// NULL or writable for `n_states` `OodDecision`s and `controls_out` for
/// `n_states * Du` floats.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_batch(
    filter: *const OodFilter,
    z: *const f32,
    u_ref: *const f32,
    n_states: usize,
    candidates_spec: *const OodCandidates,
    alpha_level: f64,
    decisions: *mut OodDecision,
    controls_out: *mut f32,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let info = h.filter.info();
        let (dz, du) = (info.dz, info.du);
        let overflow = || Fail::new(OodStatus::Usage, "n_states is too large");
        let (z_len, u_len) = (
            n_states.checked_mul(dz).ok_or_else(overflow)?,
            n_states.checked_mul(du).ok_or_else(overflow)?,
        );
        // SAFETY: the caller promises `n_states * Dz` floats at a
        // non-NULL `z`.
        let z = unsafe { slice(z, z_len, "z")? };
        // SAFETY: the caller promises `n_states * Du` floats at a
        // non-NULL `u_ref`.
        let u_ref = unsafe { slice(u_ref, u_len, "u_ref")? };
        // SAFETY: the caller promises a valid `OodCandidates` or NULL.
        let cands = unsafe { candidates(candidates_spec, du)? };
        let out = h
            .filter
            .filter_batch(z, u_ref, &cands, alpha(alpha_level)?)?;
        let flat: Vec<OodDecision> = out.iter().map(OodDecision::from).collect();
        let controls: Vec<f32> = out.iter().flat_map(|d| d.control.iter().copied()).collect();
        // SAFETY: `n_states` writable `OodDecision`s at a non-NULL
        // `decisions`.
        unsafe { copy_out(&flat, decisions, n_states, "decisions", false)? };
        // SAFETY: `n_states * Du` writable floats at a non-NULL
        // `controls_out` (the product did not overflow: checked above).
        unsafe { copy_out(&controls, controls_out, u_len, "controls_out", false) }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}

/// Whether `z` lies in the avoid set at `alpha`: every candidate's score is
/// above tau. The lowest-scoring candidate and its score come with it.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `z` is NULL
/// or holds `z_len` floats; `candidates_spec` is NULL or a valid
/// `OodCandidates`; `in_avoid_set`, `best_candidate` and `best_score` are
/// NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_in_avoid_set(
    filter: *const OodFilter,
    z: *const f32,
    z_len: usize,
    candidates_spec: *const OodCandidates,
    alpha_level: f64,
    in_avoid_set: *mut bool,
    best_candidate: *mut usize,
    best_score: *mut f32,
) -> OodStatus {
    let call = |h: &OodFilter| {
        // SAFETY: the caller promises `z_len` floats at a non-NULL `z`.
        let z = unsafe { slice(z, z_len, "z")? };
        // SAFETY: the caller promises a valid `OodCandidates` or NULL.
        let cands = unsafe { candidates(candidates_spec, h.filter.info().du)? };
        let a = h.filter.in_avoid_set(z, &cands, alpha(alpha_level)?)?;
        // SAFETY: the caller promises a writable bool at a non-NULL
        // `in_avoid_set`.
        unsafe { put(in_avoid_set, a.in_avoid_set, "in_avoid_set")? };
        if !best_candidate.is_null() {
            // SAFETY: non-NULL, and the caller promises it writable.
            unsafe { put(best_candidate, a.best_candidate, "best_candidate")? };
        }
        if !best_score.is_null() {
            // SAFETY: non-NULL, and the caller promises it writable.
            unsafe { put(best_score, a.best_score, "best_score")? };
        }
        Ok(())
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { with_filter(filter, call) }
}
