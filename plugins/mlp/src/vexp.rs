//! exp and the logistic function over slices, written so that the compiler
//! vectorizes them: `f32::exp` is a libm call per value, and in training the
//! SiLU's exponentials cost as much as a layer's GEMM.
//!
//! The exponential is Cephes' `expf`: x = n ln 2 + r with |r| <= ln 2 / 2, a
//! degree-6 polynomial for e^r, and 2^n put into the exponent bits. Its
//! relative error is below 2e-7 (a couple of ulp) over the range where e^x is
//! a normal f32; below it the result is 0, above it +inf, and NaN stays NaN.

const LOG2_E: f32 = std::f32::consts::LOG2_E;
// ln 2 split in two so that n * LN2_HI is exact for the n that occur.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// e^x is +inf above this and a subnormal or 0 below `MIN`.
const MAX: f32 = 88.376_26;
const MIN: f32 = -87.336_55;
const ROUND: f32 = 12_582_912.0;

/// e^x for one value, by the branch-free steps the slice loops vectorize.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let c = x.clamp(MIN, MAX);
    // Adding 1.5 * 2^23 rounds to the nearest integer, which then sits in
    // the low bits of m: no float-to-int conversion, which the compiler would
    // do one lane at a time.
    let m = c * LOG2_E + ROUND;
    let n = m - ROUND;
    let r = c - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4f32;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 0.166_666_65;
    let p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    // 2^n for n in [-126, 127]: the clamp keeps n in range.
    let n_int = (m.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let scale = f32::from_bits(((n_int + 127) as u32) << 23);
    let v = e * scale;
    if x > MAX {
        f32::INFINITY
    } else if x < MIN {
        0.0
    } else if x.is_nan() {
        x
    } else {
        v
    }
}

/// The logistic function 1 / (1 + e^-x).
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

const LOG2_E_64: f64 = std::f64::consts::LOG2_E;
const LN2_HI_64: f64 = 6.931_457_519_531_25e-1;
const LN2_LO_64: f64 = 1.428_606_820_309_417_2e-6;
/// The range where the f64 polynomial below is used; outside it libm is.
const MAX_64: f64 = 709.0;
const MIN_64: f64 = -708.0;
const ROUND_64: f64 = 6_755_399_441_055_744.0;

/// e^x of each of `x` into `out`, in f64: Cephes' `exp` (a Pade form in
/// r^2 after x = n ln 2 + r), within about 1 ulp, vectorized like the f32
/// one. Values outside [-708, 709], NaN included, go through libm after.
pub fn exp_f64(x: &[f64], out: &mut Vec<f64>) {
    out.clear();
    out.resize(x.len(), 0.0);
    wide(|| {
        for (o, &x) in out.iter_mut().zip(x) {
            let c = x.clamp(MIN_64, MAX_64);
            let m = c * LOG2_E_64 + ROUND_64;
            let n = m - ROUND_64;
            let r = c - n * LN2_HI_64 - n * LN2_LO_64;
            let rr = r * r;
            let p = r * ((1.261_771_930_748_105_9e-4 * rr + 3.029_944_077_074_419_6e-2) * rr + 1.0);
            let q = ((3.001_985_051_386_644_5e-6 * rr + 2.524_483_403_496_841e-3) * rr
                + 2.272_655_482_081_550_3e-1)
                * rr
                + 2.0;
            let n_int = (m.to_bits() as i64).wrapping_sub(ROUND_64.to_bits() as i64);
            let scale = f64::from_bits(((n_int + 1023) as u64) << 52);
            *o = (1.0 + 2.0 * p / (q - p)) * scale;
        }
    });
    for (o, &x) in out.iter_mut().zip(x) {
        if !(MIN_64..=MAX_64).contains(&x) {
            *o = x.exp();
        }
    }
}

/// Runs `f` compiled for AVX2 and FMA where the CPU has them: the loops
/// over slices here and in training then run 8 lanes wide instead of the
/// baseline target's 4. Without fast-math the compiler fuses no multiply
/// and add, so both versions compute the same bits.
#[inline(always)]
pub fn wide<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { avx2(f) };
        }
    }
    f()
}

/// SiLU in place over `pre`, keeping the logistic of each value in `sig`
/// (the backward pass needs it): pre[i] becomes pre[i] * sigmoid(pre[i]).
pub fn silu_keep(pre: &mut [f32], sig: &mut Vec<f32>) {
    sig.resize(pre.len(), 0.0);
    wide(|| {
        for (p, s) in pre.iter_mut().zip(sig.iter_mut()) {
            *s = sigmoid(*p);
            *p *= *s;
        }
    })
}

/// SiLU in place.
pub fn silu(x: &mut [f32]) {
    wide(|| {
        for v in x.iter_mut() {
            *v *= sigmoid(*v);
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_within_two_ulp_of_libm_where_the_result_is_normal() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let (got, want) = (exp(x) as f64, (x as f64).exp());
            worst = worst.max((got - want).abs() / want);
            x += 1.0e-3;
        }
        assert!(worst < 2.5e-7, "largest relative error {worst}");
    }

    #[test]
    fn exp_f64_is_within_two_ulp_of_libm_and_libm_takes_the_rest() {
        let x: Vec<f64> = (-800_000..800_000)
            .map(|i| i as f64 * 1.0e-3 + 1.0e-4)
            .collect();
        let mut got = Vec::new();
        exp_f64(&x, &mut got);
        for (g, x) in got.iter().zip(&x) {
            let want = x.exp();
            let err = if want == 0.0 || want.is_infinite() {
                if *g == want {
                    0.0
                } else {
                    1.0
                }
            } else {
                (g - want).abs() / want
            };
            assert!(err < 4.5e-16, "e^{x}: {g} against {want}");
        }
        let mut odd = Vec::new();
        exp_f64(&[f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.0], &mut odd);
        assert!(odd[0].is_nan());
        assert_eq!(&odd[1..], &[f64::INFINITY, 0.0, 1.0]);
    }

    #[test]
    fn exp_saturates_and_keeps_nan() {
        assert_eq!(exp(100.0), f32::INFINITY);
        assert_eq!(exp(f32::INFINITY), f32::INFINITY);
        assert_eq!(exp(-100.0), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert!(exp(f32::NAN).is_nan());
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn silu_matches_the_plain_formula() {
        let mut x: Vec<f32> = (-400..400).map(|i| i as f32 * 0.05).collect();
        let want: Vec<f32> = x.iter().map(|&v| v / (1.0 + (-v).exp())).collect();
        let mut sig = Vec::new();
        silu_keep(&mut x, &mut sig);
        for (g, w) in x.iter().zip(&want) {
            assert!((g - w).abs() <= 1e-6 * w.abs().max(1e-3), "{g} vs {w}");
        }
        assert_eq!(sig.len(), x.len());
    }
}
