//! The observer handle: raw observations to latents, one episode at a time.

use std::ffi::{c_char, c_void};
use std::sync::Arc;

use oodtool::filter::{Filter, Observer};
use oodtool::world_model::bundle::ObsData;

use crate::filter::OodFilter;
use crate::{copy_out, fail_unguarded, guard, put, slice, write_message, Fail, OodStatus};

/// One episode's encoder state over a shared filter. One thread at a time.
/// A failure's message is kept on the observer (`ood_observer_last_error`)
/// and as the thread's last error (`ood_last_error`).
pub struct OodObserver {
    observer: Observer<Arc<Filter>>,
    last_error: String,
}

/// The element type of an observation array.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OodDtype {
    Float32 = 0,
    Uint8 = 1,
}

/// One observation array of a step, as the bundle's manifest declares it:
/// `len` elements of `dtype` (an `OodDtype`) at `data`, row-major, of
/// shape `shape[0..ndim]` (without a batch dimension). The shape must be
/// the manifest's exactly: a channels-first frame for a channels-last
/// bundle has the right element count and would encode to garbage.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct OodObservation {
    pub dtype: u32,
    pub data: *const c_void,
    pub len: usize,
    pub shape: *const usize,
    pub ndim: usize,
}

/// The largest `ndim` an observation may state.
const MAX_NDIM: usize = 32;

/// A new observer on `filter`, at the start of an episode. Free it with
/// `ood_observer_free` before the filter.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `out` is NULL
/// or points to a writable `OodObserver *`.
#[no_mangle]
pub unsafe extern "C" fn ood_observer_new(
    filter: *const OodFilter,
    out: *mut *mut OodObserver,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let observer = Box::new(OodObserver {
            observer: Observer::new(Arc::clone(&h.filter)),
            last_error: String::new(),
        });
        let raw = Box::into_raw(observer);
        // SAFETY: the caller promises a writable `OodObserver *` at a
        // non-NULL `out`.
        let written = unsafe { put(out, raw, "out") };
        if written.is_err() {
            // SAFETY: `raw` came from Box::into_raw just above and was
            // handed to no one.
            drop(unsafe { Box::from_raw(raw) });
        }
        written
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { crate::filter::with_filter(filter, call) }
}

/// Frees an observer (NULL is ignored).
///
/// # Safety
///
/// `observer` is NULL or a handle from `ood_observer_new` not yet freed,
/// and no other thread uses it during or after this call.
#[no_mangle]
pub unsafe extern "C" fn ood_observer_free(observer: *mut OodObserver) {
    if !observer.is_null() {
        // SAFETY: the pointer came from ood_observer_new (Box::into_raw) and
        // is freed once, with no other user (the caller's promise).
        let _ = std::panic::catch_unwind(|| drop(unsafe { Box::from_raw(observer) }));
    }
}

/// Starts a new episode.
///
/// # Safety
///
/// `observer` is NULL or a live handle from `ood_observer_new` that no
/// other thread uses during the call.
#[no_mangle]
pub unsafe extern "C" fn ood_observer_reset(observer: *mut OodObserver) -> OodStatus {
    // SAFETY: the caller promises NULL or a live handle used by this
    // thread alone.
    let Some(o) = (unsafe { observer.as_mut() }) else {
        return fail_unguarded(OodStatus::NullArgument, "the observer handle is NULL");
    };
    o.observer.reset();
    OodStatus::Ok
}

/// Encodes one step: `n_observations` arrays in manifest order, and
/// `u_prev` (`u_len` = Du), the control applied at the previous step
/// (ignored at an episode's first step and by Markov encoders). The latent
/// goes to `z_out` (`z_len` >= Dz).
///
/// # Safety
///
/// `observer` is NULL or a live handle from `ood_observer_new` that no
/// other thread uses during the call; `observations` is NULL or holds
/// `n_observations` `OodObservation`s, each with `ndim` sizes at `shape`
/// and `len` elements of its `dtype` at `data`; `u_prev` is NULL or holds
/// `u_len` floats; `z_out` is NULL or writable for `z_len` floats.
#[no_mangle]
pub unsafe extern "C" fn ood_observer_observe(
    observer: *mut OodObserver,
    observations: *const OodObservation,
    n_observations: usize,
    u_prev: *const f32,
    u_len: usize,
    z_out: *mut f32,
    z_len: usize,
) -> OodStatus {
    // SAFETY: the caller promises NULL or a live handle used by this
    // thread alone.
    let Some(o) = (unsafe { observer.as_mut() }) else {
        return fail_unguarded(OodStatus::NullArgument, "the observer handle is NULL");
    };
    let mut message = String::new();
    let status = guard(
        |m| message = m.to_owned(),
        || {
            // SAFETY: the caller promises `n_observations` observations at a
            // non-NULL `observations`.
            let arrays = unsafe { slice(observations, n_observations, "observations")? };
            let declared = o.observer.filter().with_bundle(|b| {
                b.manifest
                    .observations
                    .iter()
                    .map(|d| (d.name.clone(), d.shape.clone()))
                    .collect::<Vec<_>>()
            });
            for (i, (a, (name, want))) in arrays.iter().zip(&declared).enumerate() {
                if a.ndim > MAX_NDIM {
                    return Err(Fail::new(
                        OodStatus::Usage,
                        format!("observations[{i}].ndim = {}: at most {MAX_NDIM}", a.ndim),
                    ));
                }
                // SAFETY: the caller promises `ndim` sizes at a non-NULL `shape`.
                let shape = unsafe { slice(a.shape, a.ndim, "observations[i].shape")? };
                if shape != want.as_slice() {
                    return Err(Fail::new(
                        OodStatus::Usage,
                        format!(
                            "observations[{i}] (`{name}`) has shape {shape:?}; the bundle declares {want:?}"
                        ),
                    ));
                }
            }
            let data = arrays
                .iter()
                .map(|a| match a.dtype {
                    // SAFETY: the caller promises `len` elements of the
                    // stated dtype (here float32) at a non-NULL `data`.
                    0 => unsafe { slice(a.data.cast::<f32>(), a.len, "observations[i].data") }
                        .map(ObsData::F32),
                    // SAFETY: as above, of uint8.
                    1 => unsafe { slice(a.data.cast::<u8>(), a.len, "observations[i].data") }
                        .map(ObsData::U8),
                    other => Err(Fail::new(
                        OodStatus::Usage,
                        format!("observations[i].dtype {other} is not an OodDtype"),
                    )),
                })
                .collect::<Result<Vec<_>, _>>()?;
            // SAFETY: the caller promises `u_len` floats at a non-NULL `u_prev`.
            let u_prev = unsafe { slice(u_prev, u_len, "u_prev")? };
            let z = o.observer.observe(&data, u_prev)?;
            // SAFETY: the caller promises `z_len` writable floats at a
            // non-NULL `z_out`.
            unsafe { copy_out(&z, z_out, z_len, "z_out", false) }
        },
    );
    if status != OodStatus::Ok {
        o.last_error = message;
    }
    status
}

/// Copies the observer's last failure message into `buf` (`len` bytes,
/// truncated, NUL-terminated); returns the message's full length.
/// (`ood_last_error` gives the calling thread's, whatever the handle.)
///
/// # Safety
///
/// `observer` is NULL or a live handle from `ood_observer_new` that no
/// other thread changes during the call; `buf` is NULL or points to `len`
/// writable bytes.
#[no_mangle]
pub unsafe extern "C" fn ood_observer_last_error(
    observer: *const OodObserver,
    buf: *mut c_char,
    len: usize,
) -> usize {
    // SAFETY: the caller promises NULL or a live handle no one changes now.
    let message = match unsafe { observer.as_ref() } {
        Some(o) => o.last_error.as_str(),
        None => "the observer handle is NULL",
    };
    // SAFETY: the caller promises `len` writable bytes at a non-NULL `buf`,
    // apart from the observer's message.
    unsafe { write_message(message, buf, len) }
}
