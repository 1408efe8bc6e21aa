//! Finding and starting ONNX Runtime. `ort` loads `libonnxruntime` at run
//! time (`load-dynamic`): the library comes from the `onnxruntime` wheel on
//! PyPI, which `make deps` unpacks into `deps/onnxruntime/`.
//!
//! Search order: a library named by the embedding program ([`use_library`]:
//! the C API's option, the Python package's `onnxruntime` wheel);
//! `ORT_DYLIB_PATH`; `deps/onnxruntime/` of the source tree the binary was
//! built from (found from the executable's place in `target/` and from the
//! build-time path); the folder holding the executable.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::Session;

use crate::Error;

pub const ORT_ENV: &str = "ORT_DYLIB_PATH";
/// The ONNX Runtime release `ort` was built for (its API 31).
pub const ORT_VERSION: &str = "1.31";

fn lib_name() -> String {
    format!(
        "{}onnxruntime{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    )
}

static CHOSEN: OnceLock<PathBuf> = OnceLock::new();

/// Names the library to load, ahead of the search order. Refused once the
/// runtime has started from another library, or another was named.
pub fn use_library(path: &Path) -> Result<(), Error> {
    if CHOSEN.get().is_none() && !path.is_file() {
        return Err(Error::Runtime(format!(
            "{}: no such ONNX Runtime library",
            path.display()
        )));
    }
    let chosen = CHOSEN.get_or_init(|| path.to_owned());
    if chosen != path {
        return Err(Error::Runtime(format!(
            "ONNX Runtime is already set to {} in this process; cannot switch to {}",
            chosen.display(),
            path.display()
        )));
    }
    if let Some(Ok(_)) = ENV.get() {
        if STARTED_FROM.get().map(PathBuf::as_path) != Some(path) {
            return Err(Error::Runtime(format!(
                "ONNX Runtime already started from {} in this process; cannot switch to {}",
                STARTED_FROM
                    .get()
                    .map_or("?".into(), |p| p.display().to_string()),
                path.display()
            )));
        }
    }
    Ok(())
}

/// Candidate paths, in search order.
pub fn candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(p) = CHOSEN.get() {
        out.push(p.clone());
        return out;
    }
    if let Some(p) = std::env::var_os(ORT_ENV).filter(|p| !p.is_empty()) {
        out.push(PathBuf::from(p));
        return out;
    }
    let exe_dir = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_owned));
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Some(d) = &exe_dir {
        // target/<profile>/oodtool or target/<profile>/deps/<test binary>
        roots.extend(d.ancestors().skip(1).take(3).map(Path::to_owned));
    }
    roots.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."));
    for r in roots {
        let p = r.join("deps").join("onnxruntime").join(lib_name());
        if !out.contains(&p) {
            out.push(p);
        }
    }
    if let Some(d) = exe_dir {
        out.push(d.join(lib_name()));
    }
    out
}

static ENV: OnceLock<Result<Environment, String>> = OnceLock::new();
static STARTED_FROM: OnceLock<PathBuf> = OnceLock::new();

/// The process-wide ONNX Runtime environment, started on first use.
pub fn environment() -> Result<&'static Environment, Error> {
    ENV.get_or_init(start)
        .as_ref()
        .map_err(|e| Error::Runtime(e.clone()))
}

fn start() -> Result<Environment, String> {
    let tried = candidates();
    let Some(path) = tried.iter().find(|p| p.is_file()) else {
        return Err(format!(
            "ONNX Runtime ({}) not found; looked for {}. Run `make deps` in the oodtool source tree \
             (it unpacks the library from the onnxruntime {ORT_VERSION} wheel into deps/onnxruntime/), \
             or set {ORT_ENV} to a libonnxruntime {ORT_VERSION}.x",
            lib_name(),
            tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        ));
    };
    let _ = STARTED_FROM.set(path.clone());
    let builder = ort::init_from(path).map_err(|e| {
        format!("cannot use {} as ONNX Runtime: {e}; oodtool needs ONNX Runtime {ORT_VERSION}.x (set {ORT_ENV}, or run `make deps`)", path.display())
    })?;
    builder
        .with_name("oodtool")
        .build()
        .map_err(|e| format!("starting ONNX Runtime from {}: {e}", path.display()))
}

/// A session over a serialized model; `threads` = 0 leaves the intra-op
/// thread count to ONNX Runtime (one per physical core).
pub fn session_from_bytes(model: &[u8], threads: usize) -> Result<Session, Error> {
    let env = environment()?;
    // A pool left spinning between a planner's 10 Hz steps would burn a
    // core; the few microseconds spinning saves do not matter there.
    let mut builder = Session::builder(env)
        .map_err(|e| Error::Runtime(e.to_string()))?
        .with_intra_op_spinning(false)
        .map_err(|e| Error::Runtime(e.to_string()))?;
    if threads > 0 {
        builder = builder
            .with_intra_threads(threads)
            .map_err(|e| Error::Runtime(e.to_string()))?;
    }
    builder
        .commit_from_memory(model)
        .map_err(|e| Error::Graph(e.to_string()))
}
