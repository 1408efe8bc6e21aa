use faiss::index::{flat::FlatIndexImpl, ivf_flat::IVFFlatIndexImpl};
use faiss::Index;
use oodtool_sdk::PluginError;

use crate::{IndexKind, KnnConfig};

pub enum KnnIndex {
    Flat(FlatIndexImpl),
    Ivf(IVFFlatIndexImpl),
}

extern "C" {
    // libgomp and OpenBLAS, which the static FAISS build links.
    fn omp_set_num_threads(n: std::os::raw::c_int);
    fn openblas_set_num_threads(n: std::os::raw::c_int);
}

/// FAISS searches fewer than 20 queries in OpenMP loops, and more through
/// BLAS. OpenMP's count is per calling thread; OpenBLAS's is global, and
/// its pool, once woken, spins for a while after each call, which one
/// thread avoids altogether.
fn set_threads(threads: usize) {
    if threads > 0 {
        let n = threads as std::os::raw::c_int;
        // SAFETY: each sets an integer in the library's thread settings.
        unsafe {
            omp_set_num_threads(n);
            openblas_set_num_threads(n);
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
        let d = u32::try_from(dz).map_err(|_| PluginError::data("latent dimension too large"))?;
        match config.index {
            IndexKind::Flat => {
                let mut index = FlatIndexImpl::new_l2(d).map_err(faiss_err)?;
                index.add(data).map_err(faiss_err)?;
                Ok(KnnIndex::Flat(index))
            }
            IndexKind::Ivf => {
                let nlist = if config.nlist == 0 {
                    ((n as f64).sqrt() * 4.0).round().max(1.0) as usize
                } else {
                    config.nlist
                };
                // FAISS's k-means wants about 39 points per centroid.
                if nlist > n {
                    return Err(PluginError::config(
                        "nlist",
                        format!("{nlist} cells for {n} reference transitions; use fewer cells"),
                    ));
                }
                let quantizer = FlatIndexImpl::new_l2(d).map_err(faiss_err)?;
                let mut index =
                    IVFFlatIndexImpl::new_l2(quantizer, d, nlist as u32).map_err(faiss_err)?;
                index.train(data).map_err(faiss_err)?;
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
        let result = match self {
            KnnIndex::Flat(i) => i.search(queries, k),
            KnnIndex::Ivf(i) => i.search(queries, k),
        }
        .map_err(|e| PluginError::score(format!("FAISS search: {e}")))?;
        out.clear();
        out.extend(result.distances.iter().zip(&result.labels).map(|(&d, l)| {
            if l.is_none() {
                f32::INFINITY
            } else {
                d
            }
        }));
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
