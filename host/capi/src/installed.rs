//! Where an installed `liboodtool_c` finds its plugins and ONNX Runtime:
//! beside itself, in `<libdir>/oodtool/`, as `make install-capi` lays them
//! out. The library's own folder is found from the address of one of its
//! functions, so an install works wherever its prefix is, with the source
//! tree it was built from moved or gone.

use std::ffi::CStr;
use std::path::{Path, PathBuf};

/// The folder `make install-capi` installs the plugins and ONNX Runtime in,
/// relative to the library's own.
pub const INSTALL_SUBDIR: &str = "oodtool";

/// The folder this shared library was loaded from; `None` when linked
/// statically into a program (then the program's search order applies).
fn own_dir() -> Option<PathBuf> {
    let mut info = libc::Dl_info {
        dli_fname: std::ptr::null(),
        dli_fbase: std::ptr::null_mut(),
        dli_sname: std::ptr::null(),
        dli_saddr: std::ptr::null_mut(),
    };
    let here = own_dir as *const libc::c_void;
    // SAFETY: dladdr reads the address and fills `info`; it keeps no
    // pointer to it.
    if unsafe { libc::dladdr(here, &mut info) } == 0 || info.dli_fname.is_null() {
        return None;
    }
    // SAFETY: on success dli_fname is a NUL-terminated path owned by the
    // loader, valid while the library stays loaded (it is: this code runs).
    let file = unsafe { CStr::from_ptr(info.dli_fname) };
    let file = PathBuf::from(file.to_str().ok()?);
    let name = file.file_name()?.to_str()?;
    // A static link names the program, not the library.
    if !name.starts_with("liboodtool_c") {
        return None;
    }
    std::fs::canonicalize(&file)
        .ok()?
        .parent()
        .map(Path::to_owned)
}

/// `<libdir>/oodtool/`, when it exists beside the loaded library.
pub fn install_dir() -> Option<PathBuf> {
    own_dir()
        .map(|d| d.join(INSTALL_SUBDIR))
        .filter(|d| d.is_dir())
}

/// The installed plugins' folder, when there is one.
pub fn plugin_dir() -> Option<PathBuf> {
    install_dir()
        .map(|d| d.join("plugins"))
        .filter(|d| d.is_dir())
}

/// The installed ONNX Runtime, when there is one.
pub fn onnxruntime() -> Option<PathBuf> {
    install_dir()
        .map(|d| d.join(format!("libonnxruntime{}", std::env::consts::DLL_SUFFIX)))
        .filter(|p| p.is_file())
}
