//! The oodtool safety filter as a C library: opaque handles over
//! [`oodtool::filter::Filter`] and its observer, status codes instead of
//! panics, and every output in caller-provided buffers. The header,
//! `include/oodtool.h`, is generated from this crate by cbindgen.
//!
//! Nothing here decides anything: each function checks its pointers and
//! lengths, calls the Rust API, and copies the answer out.

#![allow(clippy::missing_safety_doc)]

mod filter;
#[cfg(test)]
mod header_test;
mod installed;
mod observer;

use std::ffi::{c_char, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

pub use filter::*;
pub use observer::*;

/// What every function returns.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OodStatus {
    Ok = 0,
    /// A failure inside oodtool, ONNX Runtime or a plugin.
    Internal = 1,
    /// A bad argument or input file: the message says which.
    Usage = 2,
    /// The alpha was not calibrated for this detector.
    AlphaNotCalibrated = 3,
    /// An output buffer is shorter than the answer; the count outputs say
    /// how long it must be.
    BufferTooSmall = 4,
    /// A required pointer was NULL.
    NullArgument = 5,
    /// oodtool panicked; the panic was caught here. The handle should be
    /// freed and reopened.
    Panic = 6,
}

/// A failed call: its status and the message for the last-error slot.
pub(crate) struct Fail {
    pub status: OodStatus,
    pub message: String,
}

impl Fail {
    pub fn new(status: OodStatus, message: impl Into<String>) -> Fail {
        Fail {
            status,
            message: message.into(),
        }
    }

    pub fn null(what: &str) -> Fail {
        Fail::new(OodStatus::NullArgument, format!("`{what}` is NULL"))
    }

    pub fn buffer(what: &str, needed: usize, given: usize) -> Fail {
        Fail::new(
            OodStatus::BufferTooSmall,
            format!("`{what}` holds {given} values; {needed} are needed"),
        )
    }
}

impl From<oodtool::Error> for Fail {
    fn from(e: oodtool::Error) -> Fail {
        let status = match &e {
            oodtool::Error::AlphaNotCalibrated { .. } => OodStatus::AlphaNotCalibrated,
            e if e.is_user_error() => OodStatus::Usage,
            _ => OodStatus::Internal,
        };
        Fail::new(status, e.to_string())
    }
}

pub(crate) type Outcome = Result<(), Fail>;

/// Runs `f`, turning a panic into [`OodStatus::Panic`]; `record` receives
/// the message of a failure.
pub(crate) fn guard(record: impl FnOnce(&str), f: impl FnOnce() -> Outcome) -> OodStatus {
    let fail = match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => return OodStatus::Ok,
        Ok(Err(fail)) => fail,
        Err(panic) => {
            let text = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Fail::new(OodStatus::Panic, format!("oodtool panicked: {text}"))
        }
    };
    // A failure to record the message must not unwind across the boundary.
    let _ = catch_unwind(AssertUnwindSafe(|| record(&fail.message)));
    fail.status
}

/// A slice from a pointer and a length; NULL is allowed only for length 0.
/// A misaligned pointer, or a length no buffer could have, is refused.
pub(crate) unsafe fn slice<'a, T>(ptr: *const T, len: usize, what: &str) -> Result<&'a [T], Fail> {
    if len == 0 {
        return Ok(&[]);
    }
    if ptr.is_null() {
        return Err(Fail::null(what));
    }
    if !ptr.is_aligned() {
        return Err(Fail::new(
            OodStatus::Usage,
            format!("`{what}` is not aligned for its element type"),
        ));
    }
    if len
        .checked_mul(std::mem::size_of::<T>())
        .is_none_or(|b| b > isize::MAX as usize)
    {
        return Err(Fail::new(
            OodStatus::Usage,
            format!("`{what}`: {len} values is too many"),
        ));
    }
    // SAFETY: the caller promises `len` readable values at `ptr`.
    Ok(unsafe { std::slice::from_raw_parts(ptr, len) })
}

/// Copies `values` into the buffer at `ptr` of `cap` values; a NULL buffer
/// is skipped when `optional`.
pub(crate) unsafe fn copy_out<T: Copy>(
    values: &[T],
    ptr: *mut T,
    cap: usize,
    what: &str,
    optional: bool,
) -> Outcome {
    if ptr.is_null() {
        return if optional || values.is_empty() {
            Ok(())
        } else if cap == 0 {
            // A sizing call: the count outputs are set already.
            Err(Fail::buffer(what, values.len(), 0))
        } else {
            Err(Fail::null(what))
        };
    }
    if cap < values.len() {
        return Err(Fail::buffer(what, values.len(), cap));
    }
    // SAFETY: the caller promises `cap` writable values at `ptr`.
    unsafe { std::ptr::copy_nonoverlapping(values.as_ptr(), ptr, values.len()) };
    Ok(())
}

/// Writes `value` through `ptr`, which must not be NULL.
pub(crate) unsafe fn put<T>(ptr: *mut T, value: T, what: &str) -> Outcome {
    if ptr.is_null() {
        return Err(Fail::null(what));
    }
    // SAFETY: the caller promises a writable `T` at `ptr`.
    unsafe { ptr.write(value) };
    Ok(())
}

pub(crate) unsafe fn path(ptr: *const c_char, what: &str) -> Result<PathBuf, Fail> {
    if ptr.is_null() {
        return Err(Fail::null(what));
    }
    // SAFETY: the caller promises a NUL-terminated string.
    let s = unsafe { CStr::from_ptr(ptr) };
    s.to_str()
        .map(PathBuf::from)
        .map_err(|_| Fail::new(OodStatus::Usage, format!("`{what}` is not UTF-8")))
}

/// Copies `message` into `buf` (`len` bytes), truncated and NUL-terminated;
/// returns the message's full length in bytes, without the NUL.
pub(crate) unsafe fn write_message(message: &str, buf: *mut c_char, len: usize) -> usize {
    if !buf.is_null() && len > 0 {
        let n = message.len().min(len - 1);
        // SAFETY: the caller promises `len` writable bytes at `buf`.
        unsafe {
            std::ptr::copy_nonoverlapping(message.as_ptr().cast::<c_char>(), buf, n);
            buf.add(n).write(0);
        }
    }
    message.len()
}

/// The library's version, a static NUL-terminated string ("0.1.0").
#[no_mangle]
pub extern "C" fn ood_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr().cast()
}

/// A human-readable name of a status code, a static string ("unknown
/// status" for a number that is none).
#[no_mangle]
pub extern "C" fn ood_status_name(status: i32) -> *const c_char {
    let s: &'static str = match status {
        0 => "ok\0",
        1 => "internal failure\0",
        2 => "bad usage or input\0",
        3 => "alpha not calibrated\0",
        4 => "buffer too small\0",
        5 => "NULL argument\0",
        6 => "panic\0",
        _ => "unknown status\0",
    };
    s.as_ptr().cast()
}
