//! The oodtool safety filter as a C library: opaque handles over
//! [`oodtool::filter::Filter`] and its observer, status codes instead of
//! panics, and every output in caller-provided buffers. The header,
//! `include/oodtool.h`, is generated from this crate by cbindgen.
//!
//! Nothing here decides anything: each function checks its pointers and
//! lengths, calls the Rust API, and copies the answer out.
//!
//! Unsafe code: each `unsafe` block holds only the operation that needs it
//! (a raw pointer read or written, a call to one of the `unsafe fn`
//! helpers below) and says, in its `// SAFETY:` comment, which promise of
//! the caller makes it sound. The promises are the `# Safety` sections of
//! the exported functions.

mod filter;
#[cfg(test)]
mod header_test;
mod installed;
mod monitor;
mod observer;

use std::ffi::{c_char, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

pub use filter::*;
pub use monitor::*;
pub use observer::*;

thread_local! {
    /// The calling thread's last failure message (`ood_last_error`).
    static LAST_ERROR: std::cell::RefCell<String> = const { std::cell::RefCell::new(String::new()) };
}

/// Records `message` as the calling thread's last failure.
pub(crate) fn set_last_error(message: &str) {
    // A thread being torn down has no slot left; nothing to record then.
    let _ = LAST_ERROR.try_with(|slot| {
        if let Ok(mut slot) = slot.try_borrow_mut() {
            slot.clear();
            slot.push_str(message);
        }
    });
}

/// Records a failure that no `guard` saw (a NULL handle) and returns its
/// status.
pub(crate) fn fail_unguarded(status: OodStatus, message: &str) -> OodStatus {
    set_last_error(message);
    status
}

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

impl OodStatus {
    /// Every status, in the order of their values (0, 1, ...).
    pub(crate) const ALL: [OodStatus; 7] = [
        OodStatus::Ok,
        OodStatus::Internal,
        OodStatus::Usage,
        OodStatus::AlphaNotCalibrated,
        OodStatus::BufferTooSmall,
        OodStatus::NullArgument,
        OodStatus::Panic,
    ];

    /// The status of a value, if it is one.
    pub(crate) fn from_i32(value: i32) -> Option<OodStatus> {
        usize::try_from(value)
            .ok()
            .and_then(|i| OodStatus::ALL.get(i).copied())
    }

    /// The human-readable name `ood_status_name` gives.
    fn description(self) -> &'static CStr {
        match self {
            OodStatus::Ok => c"ok",
            OodStatus::Internal => c"internal failure",
            OodStatus::Usage => c"bad usage or input",
            OodStatus::AlphaNotCalibrated => c"alpha not calibrated",
            OodStatus::BufferTooSmall => c"buffer too small",
            OodStatus::NullArgument => c"NULL argument",
            OodStatus::Panic => c"panic",
        }
    }

    /// The enumerator's name in the header ("OOD_STATUS_ALPHA_NOT_CALIBRATED"),
    /// made from the variant's name as cbindgen makes it (`cbindgen.toml`:
    /// the enum's name as a prefix, ScreamingSnakeCase), so that the two
    /// cannot drift; the header test checks them against the header.
    fn symbol(self) -> &'static CStr {
        static SYMBOLS: std::sync::OnceLock<Vec<CString>> = std::sync::OnceLock::new();
        let symbols = SYMBOLS.get_or_init(|| {
            OodStatus::ALL
                .iter()
                .map(|s| {
                    let name = format!("OodStatus{s:?}");
                    CString::new(screaming_snake(&name)).expect("a variant name has no NUL")
                })
                .collect()
        });
        &symbols[self as usize]
    }
}

/// `OodStatusAlphaNotCalibrated` as `OOD_STATUS_ALPHA_NOT_CALIBRATED`.
fn screaming_snake(name: &str) -> String {
    let mut out = String::with_capacity(name.len() + 8);
    for (i, c) in name.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_uppercase());
    }
    out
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
/// the message of a failure, which also becomes the calling thread's last
/// error (`ood_last_error`).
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
    let _ = catch_unwind(AssertUnwindSafe(|| {
        set_last_error(&fail.message);
        record(&fail.message);
    }));
    fail.status
}

/// A slice from a pointer and a length; NULL is allowed only for length 0.
/// A misaligned pointer, or a length no buffer could have, is refused.
///
/// # Safety
///
/// A non-NULL `ptr` points to `len` initialized values of `T` that nothing
/// writes while the slice lives.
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
    // SAFETY: `ptr` is non-NULL and aligned, `len * size_of::<T>()` fits
    // in an isize (both checked above), and the caller promises `len`
    // initialized values there, unwritten while the slice lives.
    Ok(unsafe { std::slice::from_raw_parts(ptr, len) })
}

/// Copies `values` into the buffer at `ptr` of `cap` values; a NULL buffer
/// is skipped when `optional`.
///
/// # Safety
///
/// A non-NULL `ptr` points to `cap` writable values of `T`, aligned, not
/// overlapping `values`.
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
    // SAFETY: `ptr` is non-NULL and `values.len() <= cap` (checked above);
    // the caller promises `cap` writable, aligned values there that do not
    // overlap `values`.
    unsafe { std::ptr::copy_nonoverlapping(values.as_ptr(), ptr, values.len()) };
    Ok(())
}

/// Writes `value` through `ptr`, which must not be NULL.
///
/// # Safety
///
/// A non-NULL `ptr` points to a writable, aligned `T`.
pub(crate) unsafe fn put<T>(ptr: *mut T, value: T, what: &str) -> Outcome {
    if ptr.is_null() {
        return Err(Fail::null(what));
    }
    // SAFETY: `ptr` is non-NULL (checked above); the caller promises a
    // writable, aligned `T` there.
    unsafe { ptr.write(value) };
    Ok(())
}

/// A path from a NUL-terminated UTF-8 string.
///
/// # Safety
///
/// A non-NULL `ptr` points to a NUL-terminated string that nothing writes
/// during the call.
pub(crate) unsafe fn path(ptr: *const c_char, what: &str) -> Result<PathBuf, Fail> {
    if ptr.is_null() {
        return Err(Fail::null(what));
    }
    // SAFETY: `ptr` is non-NULL (checked above); the caller promises a
    // NUL-terminated string there, unwritten during the call (the string
    // is copied into the PathBuf before this returns).
    let s = unsafe { CStr::from_ptr(ptr) };
    s.to_str()
        .map(PathBuf::from)
        .map_err(|_| Fail::new(OodStatus::Usage, format!("`{what}` is not UTF-8")))
}

/// Copies `message` into `buf` (`len` bytes), truncated and NUL-terminated;
/// returns the message's full length in bytes, without the NUL. A NULL
/// `buf` or a `len` of 0 writes nothing.
///
/// # Safety
///
/// A non-NULL `buf` points to `len` writable bytes that do not overlap
/// `message`.
pub(crate) unsafe fn write_message(message: &str, buf: *mut c_char, len: usize) -> usize {
    if !buf.is_null() && len > 0 {
        let n = message.len().min(len - 1);
        // SAFETY: `buf` is non-NULL and `n + 1 <= len` bytes are written;
        // the caller promises `len` writable bytes there, apart from
        // `message`.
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
    OodStatus::from_i32(status)
        .map_or(c"unknown status", OodStatus::description)
        .as_ptr()
}

/// The enumerator's name of a status code, a static string
/// ("OOD_STATUS_USAGE" for 2), made from the enum itself so that it matches
/// this header; "unknown status" for a number that is none. The argument
/// is an `int32_t`, as in `ood_status_name`, so that any number is safe to
/// pass.
#[no_mangle]
pub extern "C" fn ood_status_symbol(status: i32) -> *const c_char {
    OodStatus::from_i32(status)
        .map_or(c"unknown status", OodStatus::symbol)
        .as_ptr()
}

/// Copies the calling thread's last failure message into `buf` (`len`
/// bytes, truncated, NUL-terminated; NULL or 0 to only ask its length) and
/// returns the message's full length in bytes ("" and 0 before any
/// failure). Every call that fails sets it, on the thread that made the
/// call, whatever the handle (`ood_filter_open` included, and a NULL
/// handle); a call that succeeds leaves it. Unlike the per-handle
/// `ood_filter_last_error`, which shows the handle's latest failure from
/// any thread, this is the message of this thread's own call, as faiss's
/// `faiss_get_last_error`: read it on the thread that got the status.
///
/// # Safety
///
/// `buf` is NULL or points to `len` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn ood_last_error(buf: *mut c_char, len: usize) -> usize {
    let message = LAST_ERROR
        .try_with(|slot| slot.try_borrow().map(|m| m.clone()).unwrap_or_default())
        .unwrap_or_default();
    // SAFETY: the caller promises `len` writable bytes at a non-NULL `buf`;
    // `message` is this function's own copy, so they cannot overlap.
    unsafe { write_message(&message, buf, len) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(p: *const c_char) -> String {
        // SAFETY: the functions under test return static NUL-terminated
        // strings.
        unsafe { CStr::from_ptr(p) }.to_str().unwrap().to_owned()
    }

    fn last_error() -> String {
        let mut buf = [0 as c_char; 256];
        // SAFETY: `buf` holds 256 writable bytes.
        let n = unsafe { ood_last_error(buf.as_mut_ptr(), buf.len()) };
        let s = text(buf.as_ptr());
        assert_eq!(n, s.len());
        s
    }

    #[test]
    fn status_names_and_symbols_come_from_the_enum() {
        assert_eq!(text(ood_status_symbol(2)), "OOD_STATUS_USAGE");
        assert_eq!(
            text(ood_status_symbol(3)),
            "OOD_STATUS_ALPHA_NOT_CALIBRATED"
        );
        assert_eq!(text(ood_status_symbol(7)), "unknown status");
        assert_eq!(text(ood_status_symbol(-1)), "unknown status");
        assert_eq!(text(ood_status_name(2)), "bad usage or input");
        assert_eq!(text(ood_status_name(99)), "unknown status");
        for (i, s) in OodStatus::ALL.iter().enumerate() {
            assert_eq!(*s as usize, i, "ALL is in value order");
            assert_eq!(OodStatus::from_i32(i as i32), Some(*s));
        }
    }

    #[test]
    fn each_status_symbol_is_the_headers_enumerator_and_the_header_has_no_other() {
        let header = include_str!(concat!(env!("OUT_DIR"), "/oodtool.h"));
        let body = header
            .split("enum OodStatus")
            .nth(1)
            .and_then(|rest| rest.split("};").next())
            .expect("the header declares enum OodStatus");
        let enumerators: Vec<(String, i32)> = body
            .lines()
            .map(str::trim)
            .filter(|l| l.starts_with("OOD_STATUS_"))
            .map(|l| {
                let (name, value) = l.trim_end_matches(',').split_once(" = ").unwrap();
                (name.to_owned(), value.parse().unwrap())
            })
            .collect();
        assert_eq!(enumerators.len(), OodStatus::ALL.len(), "{enumerators:?}");
        for (name, value) in enumerators {
            assert_eq!(text(ood_status_symbol(value)), name);
        }
    }

    #[test]
    fn the_last_error_is_the_calling_threads_own() {
        set_last_error("main's");
        let other = std::thread::spawn(|| {
            assert_eq!(last_error(), "", "a new thread starts with none");
            let status = guard(|_| {}, || Err(Fail::new(OodStatus::Usage, "the other's")));
            assert_eq!(status, OodStatus::Usage);
            last_error()
        })
        .join()
        .unwrap();
        assert_eq!(other, "the other's");
        assert_eq!(last_error(), "main's");
        assert_eq!(guard(|_| {}, || Ok(())), OodStatus::Ok);
        assert_eq!(last_error(), "main's", "a success leaves it");
        // SAFETY: NULL with length 0 only asks the length.
        assert_eq!(unsafe { ood_last_error(std::ptr::null_mut(), 0) }, 6);
        let mut short = [0x7f as c_char; 4];
        // SAFETY: `short` holds 4 writable bytes.
        let n = unsafe { ood_last_error(short.as_mut_ptr(), short.len()) };
        assert_eq!((n, text(short.as_ptr())), (6, "mai".to_owned()));
    }
}
