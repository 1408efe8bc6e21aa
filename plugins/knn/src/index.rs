use faiss::index::NativeIndex;
use faiss::index::{flat::FlatIndexImpl, ivf_flat::IVFFlatIndexImpl};
use faiss::Index;
use oodtool_sdk::PluginError;

use crate::config::{AUTO_IVF_FROM, AUTO_TRAIN_PER_CELL};
use crate::{IndexKind, KnnConfig};

pub enum KnnIndex {
    /// An inner-product index over [y, -||y||^2 / 2], queried with [x, 1]:
    /// x.y - ||y||^2 / 2 is largest where ||x - y||^2 is smallest, and
    /// ||x - y||^2 = ||x||^2 - 2 (x.y - ||y||^2 / 2). FAISS's L2 matrix
    /// product recomputes every reference norm on every search (a pass over
    /// the whole set, and a buffer of n floats per call); here they are
    /// computed once, at build.
    Flat {
        index: FlatIndexImpl,
        dz: usize,
        /// The augmented queries, reused from call to call.
        queries: Vec<f32>,
    },
    Ivf(IVFFlatIndexImpl),
}

/// FAISS's `min_points_per_centroid`.
const MIN_ROWS_PER_CELL: usize = 39;

/// IVF cells: `nlist`, or about 4 sqrt(n) when it is 0.
fn cells(nlist: usize, n: usize) -> usize {
    if nlist == 0 {
        ((n as f64).sqrt() * 4.0).round().max(1.0) as usize
    } else {
        nlist
    }
}

/// `size` rows evenly spaced over the `n` rows of `data` (all of them when
/// `size` is 0 or at least `n`): a sample that does not depend on a seed.
pub fn training_rows(
    data: &[f32],
    dz: usize,
    n: usize,
    size: usize,
) -> std::borrow::Cow<'_, [f32]> {
    if size == 0 || size >= n {
        return std::borrow::Cow::Borrowed(data);
    }
    let mut out = Vec::with_capacity(size * dz);
    for i in 0..size {
        let row = i * n / size;
        out.extend_from_slice(&data[row * dz..(row + 1) * dz]);
    }
    std::borrow::Cow::Owned(out)
}

/// Rows [v, -||v||^2 / 2].
fn augmented_reference(data: &[f32], dz: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(data.len() / dz.max(1) * (dz + 1));
    for row in data.chunks_exact(dz) {
        out.extend_from_slice(row);
        out.push(-0.5 * row.iter().map(|v| v * v).sum::<f32>());
    }
    out
}

extern "C" {
    // libgomp, which the static FAISS build links, and FAISS's own C API.
    fn omp_set_num_threads(n: std::os::raw::c_int);
    fn faiss_set_distance_compute_blas_threshold(value: std::os::raw::c_int);
    fn faiss_IndexIVF_quantizer(index: *const std::ffi::c_void) -> *mut std::ffi::c_void;
    fn faiss_Index_reconstruct_n(
        index: *const std::ffi::c_void,
        i0: i64,
        ni: i64,
        recons: *mut f32,
    ) -> std::os::raw::c_int;
}

type SetThreads = unsafe extern "C" fn(std::os::raw::c_int);

/// OpenBLAS's thread setter, when the BLAS that FAISS links is OpenBLAS
/// (Debian's libblas.so.3 alternative forwards to libopenblas.so.0). It is
/// looked up at run time: another BLAS has no such function, and nothing
/// links libopenblas by name.
fn openblas_set_num_threads() -> Option<SetThreads> {
    static SETTER: std::sync::OnceLock<Option<SetThreads>> = std::sync::OnceLock::new();
    *SETTER.get_or_init(|| {
        // SAFETY: RTLD_NOLOAD only returns a library that is already
        // loaded, and the symbol, if present, has this C signature.
        unsafe {
            let lib = libc::dlopen(
                c"libopenblas.so.0".as_ptr(),
                libc::RTLD_NOW | libc::RTLD_NOLOAD,
            );
            if lib.is_null() {
                return None;
            }
            let f = libc::dlsym(lib, c"openblas_set_num_threads".as_ptr());
            (!f.is_null()).then(|| std::mem::transmute::<*mut libc::c_void, SetThreads>(f))
        }
    })
}

/// FAISS scans the whole reference set once per query for batches under
/// its BLAS threshold (20 by default), and once per batch through one
/// matrix product above it. A planner's step (a reference and K candidates)
/// is such a small batch: measured on 100k references of Dz = 64, the
/// product wins from 4 queries on (17 queries: 8.5 ms against 24 ms), and
/// the scan below (2 queries: 2.6-3.5 ms against 5.4 ms).
const BLAS_FROM: std::os::raw::c_int = 4;

/// The setting is global to this plugin's copy of FAISS, which it links
/// statically.
fn one_pass_per_batch() {
    // SAFETY: sets an integer in FAISS's global settings.
    unsafe { faiss_set_distance_compute_blas_threshold(BLAS_FROM) };
}

/// FAISS searches small batches in OpenMP loops, and larger ones through
/// BLAS. OpenMP's count is per calling thread; OpenBLAS's is global, and
/// its pool, once woken, spins for a while after each call, which one
/// thread avoids altogether.
fn set_threads(threads: usize) {
    if threads > 0 {
        let n = threads as std::os::raw::c_int;
        // SAFETY: each sets an integer in the library's thread settings.
        unsafe {
            omp_set_num_threads(n);
            if let Some(set) = openblas_set_num_threads() {
                set(n);
            }
        }
    }
}

fn faiss_err(e: faiss::error::Error) -> PluginError {
    PluginError::fit(format!("FAISS: {e}"))
}

impl KnnIndex {
    pub fn build(
        config: &KnnConfig,
        dz: usize,
        n: usize,
        data: &[f32],
    ) -> Result<Self, PluginError> {
        Self::build_with(config, dz, n, data, None)
    }

    /// The IVF index's trained centroids (nlist rows of Dz), for the saved
    /// state; None for flat.
    pub fn centroids(&self) -> Result<Option<Vec<f32>>, PluginError> {
        let KnnIndex::Ivf(index) = self else {
            return Ok(None);
        };
        let nlist = index.nlist() as usize;
        let mut out = vec![0.0f32; nlist * index.d() as usize];
        // SAFETY: the pointer is this live IVF index (IndexIVFFlat starts
        // with its IndexIVF base), whose quantizer is a flat index holding
        // exactly nlist centroids of its dimension, the size of `out`.
        let rc = unsafe {
            let quantizer = faiss_IndexIVF_quantizer(index.inner_ptr() as *const _);
            faiss_Index_reconstruct_n(quantizer, 0, nlist as i64, out.as_mut_ptr())
        };
        if rc != 0 {
            return Err(PluginError::state("FAISS could not read the IVF centroids"));
        }
        Ok(Some(out))
    }

    /// As `build`, with an IVF index's centroids from a saved state: the
    /// references are assigned to them, and k-means does not run again.
    pub fn build_with(
        config: &KnnConfig,
        dz: usize,
        n: usize,
        data: &[f32],
        centroids: Option<&[f32]>,
    ) -> Result<Self, PluginError> {
        let d = u32::try_from(dz).map_err(|_| PluginError::data("latent dimension too large"))?;
        one_pass_per_batch();
        let (kind, train_size) = match config.index {
            IndexKind::Auto if n < AUTO_IVF_FROM => (IndexKind::Flat, 0),
            IndexKind::Auto if config.train_size == 0 => {
                (IndexKind::Ivf, AUTO_TRAIN_PER_CELL * cells(config.nlist, n))
            }
            kind => (kind, config.train_size),
        };
        if centroids.is_some() && kind == IndexKind::Flat {
            return Err(PluginError::state(
                "the state holds IVF centroids, but the config builds a flat index",
            ));
        }
        match kind {
            IndexKind::Flat => {
                let mut index = FlatIndexImpl::new_ip(d + 1).map_err(faiss_err)?;
                index
                    .add(&augmented_reference(data, dz))
                    .map_err(faiss_err)?;
                Ok(KnnIndex::Flat {
                    index,
                    dz,
                    queries: Vec::new(),
                })
            }
            IndexKind::Ivf | IndexKind::Auto => {
                let nlist = cells(config.nlist, n);
                // FAISS's k-means wants about 39 points per centroid.
                if nlist > n {
                    return Err(PluginError::config(
                        "nlist",
                        format!("{nlist} cells for {n} reference transitions; use fewer cells"),
                    ));
                }
                // Below this FAISS's k-means writes a warning to stderr.
                if train_size > 0 && train_size < n && train_size < MIN_ROWS_PER_CELL * nlist {
                    return Err(PluginError::config(
                        "train_size",
                        format!(
                            "{train_size} training rows for {nlist} cells; k-means needs at least {MIN_ROWS_PER_CELL} per cell ({})",
                            MIN_ROWS_PER_CELL * nlist
                        ),
                    ));
                }
                let mut quantizer = FlatIndexImpl::new_l2(d).map_err(faiss_err)?;
                if let Some(c) = centroids {
                    if c.len() != nlist * dz {
                        return Err(PluginError::state(format!(
                            "the state holds {} IVF centroids, the config asks for {nlist} cells",
                            c.len() / dz
                        )));
                    }
                    quantizer.add(c).map_err(faiss_err)?;
                }
                let mut index =
                    IVFFlatIndexImpl::new_l2(quantizer, d, nlist as u32).map_err(faiss_err)?;
                // With a quantizer that already holds nlist centroids, FAISS
                // skips k-means; the rows are then only a formality.
                let rows = match centroids {
                    Some(c) => std::borrow::Cow::Borrowed(c),
                    None => training_rows(data, dz, n, train_size),
                };
                index.train(&rows).map_err(faiss_err)?;
                index.add(data).map_err(faiss_err)?;
                index.set_nprobe(config.nprobe.min(nlist) as u32);
                Ok(KnnIndex::Ivf(index))
            }
        }
    }

    /// Squared distances of each query to its k nearest, row-major into
    /// `out`, and their reference indices (-1 for none) into `labels`.
    pub fn search(
        &mut self,
        queries: &[f32],
        k: usize,
        threads: usize,
        out: &mut Vec<f32>,
        labels: &mut Vec<i64>,
    ) -> Result<(), PluginError> {
        set_threads(threads);
        let err = |e: faiss::error::Error| PluginError::score(format!("FAISS search: {e}"));
        // The flat index returns inner products, turned back into squared
        // distances with each query's norm.
        let (result, norms) = match self {
            KnnIndex::Flat {
                index,
                dz,
                queries: augmented,
            } => {
                let dz = *dz;
                augmented.clear();
                let mut norms = Vec::with_capacity(queries.len() / dz.max(1));
                for q in queries.chunks_exact(dz) {
                    augmented.extend_from_slice(q);
                    augmented.push(1.0);
                    norms.push(q.iter().map(|v| v * v).sum::<f32>());
                }
                (index.search(augmented, k).map_err(err)?, Some(norms))
            }
            KnnIndex::Ivf(i) => (i.search(queries, k).map_err(err)?, None),
        };
        out.clear();
        out.extend(result.distances.iter().zip(&result.labels).enumerate().map(
            |(j, (&d, l))| match (l.is_none(), &norms) {
                (true, _) => f32::INFINITY,
                // Entry j belongs to query j / k.
                (false, Some(norms)) => (norms[j / k] - 2.0 * d).max(0.0),
                (false, None) => d,
            },
        ));
        labels.clear();
        labels.extend(
            result
                .labels
                .iter()
                .map(|l| l.get().map_or(-1, |v| v as i64)),
        );
        Ok(())
    }
}
