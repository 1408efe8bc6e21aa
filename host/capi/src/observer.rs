//! The observer handle: raw observations to latents, one episode at a time.

use std::ffi::{c_char, c_void};
use std::sync::Arc;

use oodtool::filter::{Filter, Observer};
use oodtool::world_model::bundle::ObsData;

use crate::filter::OodFilter;
use crate::{copy_out, guard, put, slice, write_message, Fail, OodStatus};

/// One episode's encoder state over a shared filter. One thread at a time.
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
#[no_mangle]
pub unsafe extern "C" fn ood_observer_new(
    filter: *const OodFilter,
    out: *mut *mut OodObserver,
) -> OodStatus {
    unsafe {
        crate::filter::with_filter(filter, |h| {
            let observer = Box::new(OodObserver {
                observer: Observer::new(Arc::clone(&h.filter)),
                last_error: String::new(),
            });
            put(out, Box::into_raw(observer), "out")
        })
    }
}

/// Frees an observer (NULL is ignored).
#[no_mangle]
pub unsafe extern "C" fn ood_observer_free(observer: *mut OodObserver) {
    if !observer.is_null() {
        // SAFETY: the pointer came from ood_observer_new and is freed once.
        let _ = std::panic::catch_unwind(|| drop(unsafe { Box::from_raw(observer) }));
    }
}

/// Starts a new episode.
#[no_mangle]
pub unsafe extern "C" fn ood_observer_reset(observer: *mut OodObserver) -> OodStatus {
    let Some(o) = (unsafe { observer.as_mut() }) else {
        return OodStatus::NullArgument;
    };
    o.observer.reset();
    OodStatus::Ok
}

/// Encodes one step: `n_observations` arrays in manifest order, and
/// `u_prev` (`u_len` = Du), the control applied at the previous step
/// (ignored at an episode's first step and by Markov encoders). The latent
/// goes to `z_out` (`z_len` >= Dz).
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
    let Some(o) = (unsafe { observer.as_mut() }) else {
        return OodStatus::NullArgument;
    };
    let mut message = String::new();
    let status = guard(
        |m| message = m.to_owned(),
        || unsafe {
            let arrays = slice(observations, n_observations, "observations")?;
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
                // SAFETY: the caller promises `ndim` sizes at `shape`.
                let shape = slice(a.shape, a.ndim, "observations[i].shape")?;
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
                    0 => {
                        slice(a.data.cast::<f32>(), a.len, "observations[i].data").map(ObsData::F32)
                    }
                    1 => slice(a.data.cast::<u8>(), a.len, "observations[i].data").map(ObsData::U8),
                    other => Err(Fail::new(
                        OodStatus::Usage,
                        format!("observations[i].dtype {other} is not an OodDtype"),
                    )),
                })
                .collect::<Result<Vec<_>, _>>()?;
            let u_prev = slice(u_prev, u_len, "u_prev")?;
            let z = o.observer.observe(&data, u_prev)?;
            copy_out(&z, z_out, z_len, "z_out", false)
        },
    );
    if status != OodStatus::Ok {
        o.last_error = message;
    }
    status
}

/// Copies the observer's last failure message into `buf` (`len` bytes,
/// truncated, NUL-terminated); returns the message's full length.
#[no_mangle]
pub unsafe extern "C" fn ood_observer_last_error(
    observer: *const OodObserver,
    buf: *mut c_char,
    len: usize,
) -> usize {
    match unsafe { observer.as_ref() } {
        Some(o) => unsafe { write_message(&o.last_error, buf, len) },
        None => unsafe { write_message("the observer handle is NULL", buf, len) },
    }
}
