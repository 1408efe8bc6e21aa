//! The machine's single-precision FMA peak, measured, so that a benchmark
//! can say how close a GEMM-bound figure is to what the cores can do at all.
//!
//! Each thread runs twelve independent chains of 8-wide fused multiply-adds
//! (enough to cover the FMA latency times the number of FMA ports on current
//! x86 cores), all threads at once, for a fixed count of instructions.

use std::time::Instant;

/// FLOP per second over `threads` threads running at once, or None where the
/// CPU has no AVX2 + FMA (the figure would not be the peak the kernels use).
pub fn fma_peak(threads: usize) -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        if !(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")) {
            return None;
        }
        const ITERS: u64 = 100_000_000;
        const TRIES: usize = 5;
        let threads = threads.max(1);
        // The best of a few tries: a peak is what the cores reach when
        // nothing else holds them, and a shared machine's second core is
        // sometimes held.
        let best = (0..TRIES)
            .map(|_| {
                let start = Instant::now();
                std::thread::scope(|s| {
                    for _ in 0..threads {
                        // SAFETY: AVX2 and FMA were detected above.
                        s.spawn(|| std::hint::black_box(unsafe { x86::chains(ITERS) }));
                    }
                });
                start.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        Some(threads as f64 * ITERS as f64 * x86::FLOP_PER_ITER / best)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = threads;
        None
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    const CHAINS: usize = 12;
    /// Twelve 8-lane FMAs, two FLOP a lane.
    pub const FLOP_PER_ITER: f64 = (CHAINS * 8 * 2) as f64;

    /// Callers check that the CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub fn chains(iters: u64) -> f32 {
        let b = _mm256_set1_ps(1.000_000_1);
        let c = _mm256_set1_ps(1e-7);
        let mut a = [_mm256_setzero_ps(); CHAINS];
        for (i, v) in a.iter_mut().enumerate() {
            *v = _mm256_set1_ps(i as f32);
        }
        for _ in 0..iters {
            for v in a.iter_mut() {
                *v = _mm256_fmadd_ps(*v, b, c);
            }
        }
        let mut sum = _mm256_setzero_ps();
        for v in a {
            sum = _mm256_add_ps(sum, v);
        }
        let mut lanes = [0.0f32; 8];
        // SAFETY: `lanes` holds the eight floats stored.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), sum) };
        lanes.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_peak_is_a_plausible_rate_where_it_can_be_measured() {
        if let Some(p) = super::fma_peak(1) {
            // Between a slow laptop core at 1 GHz with one FMA port (16 GFLOP/s)
            // and a server core at 6 GHz with two (192).
            assert!((5e9..4e11).contains(&p), "{p}");
        }
    }
}
