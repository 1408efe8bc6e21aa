//! The Jensen-Renyi divergence of order 2 between equally weighted
//! diagonal Gaussians, in closed form.
//!
//! With S_ij = var_i + var_j, the quadratic Renyi entropy of the mixture is
//! -log((1/M^2) sum_ij N(mu_i; mu_j, S_ij)) and that of member i is
//! sum_d 1/2 log(4 pi var_id). Their difference, with the log(2 pi) terms
//! cancelled,
//!
//!   JRD = -log((1/M^2) sum_ij exp(-1/2 sum_d [log S_ijd + (mu_id - mu_jd)^2 / S_ijd]))
//!         - (1/M) sum_i 1/2 sum_d log(2 var_id),
//!
//! is computed with a log-sum-exp over the pairs, so that the overlaps of
//! far-apart members in many dimensions do not underflow. It is zero when all
//! members agree, and can be negative when their variances differ widely
//! (order-2 Renyi entropy is not concave in the mixture weights).

/// Independent accumulators, so that the loop over dimensions vectorizes.
const LANES: usize = 8;
/// Rows of lanes multiplied before one logarithm is taken: with
/// log-variances within +-80 a lane's product of 8 stays inside f64's range.
const ROWS: usize = 8;

/// sum_d [log S_d + diff_d^2 / S_d] for one pair of members, one logarithm
/// per value.
fn pair_exponent_plain(mi: &[f64], vi: &[f64], mj: &[f64], vj: &[f64]) -> f64 {
    (0..mi.len())
        .map(|k| {
            let s = vi[k] + vj[k];
            let diff = mi[k] - mj[k];
            s.ln() + diff * diff / s
        })
        .sum()
}

/// Moves the binary exponent of each product into `exponent`, leaving the
/// products in [1, 2); false when one is zero, subnormal or not finite.
fn renormalize(prod: &mut [f64; LANES], exponent: &mut i64) -> bool {
    const MANTISSA: u64 = (1 << 52) - 1;
    const ONE: u64 = 1023 << 52;
    for p in prod.iter_mut() {
        if !p.is_normal() {
            return false;
        }
        let bits = p.to_bits();
        *exponent += ((bits >> 52) & 0x7ff) as i64 - 1023;
        *p = f64::from_bits((bits & MANTISSA) | ONE);
    }
    true
}

/// quad[l] += diff^2 / S and prod[l] *= S over the values `range` (whole
/// rows of LANES), lane l taking the values at l mod LANES.
fn accumulate_plain(
    (mi, vi, mj, vj): Pair<'_>,
    range: std::ops::Range<usize>,
    quad: &mut [f64; LANES],
    prod: &mut [f64; LANES],
) {
    for base in range.step_by(LANES) {
        for l in 0..LANES {
            let s = vi[base + l] + vj[base + l];
            let diff = mi[base + l] - mj[base + l];
            quad[l] += diff * diff / s;
            prod[l] *= s;
        }
    }
}

/// [`accumulate_plain`] four lanes to a register: the same operations in
/// the same order on each lane (no fused multiply-add), so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn accumulate_avx(
    (mi, vi, mj, vj): Pair<'_>,
    range: std::ops::Range<usize>,
    quad: &mut [f64; LANES],
    prod: &mut [f64; LANES],
) {
    use std::arch::x86_64::*;
    assert!(range.end <= mi.len().min(vi.len()).min(mj.len()).min(vj.len()));
    // SAFETY: every load reads 4 values at base + 0 or 4 (< range.end, a
    // multiple of LANES = 8), within the slices by the assert; the
    // accumulators are arrays of 8.
    unsafe {
        let (mut q0, mut q1) = (
            _mm256_loadu_pd(quad.as_ptr()),
            _mm256_loadu_pd(quad.as_ptr().add(4)),
        );
        let (mut p0, mut p1) = (
            _mm256_loadu_pd(prod.as_ptr()),
            _mm256_loadu_pd(prod.as_ptr().add(4)),
        );
        for base in range.step_by(LANES) {
            // A macro, not a closure: a closure would not inherit AVX.
            macro_rules! ld {
                ($v:expr, $o:expr) => {
                    _mm256_loadu_pd($v.as_ptr().add(base + $o))
                };
            }
            let (s0, s1) = (
                _mm256_add_pd(ld!(vi, 0), ld!(vj, 0)),
                _mm256_add_pd(ld!(vi, 4), ld!(vj, 4)),
            );
            let (d0, d1) = (
                _mm256_sub_pd(ld!(mi, 0), ld!(mj, 0)),
                _mm256_sub_pd(ld!(mi, 4), ld!(mj, 4)),
            );
            q0 = _mm256_add_pd(q0, _mm256_div_pd(_mm256_mul_pd(d0, d0), s0));
            q1 = _mm256_add_pd(q1, _mm256_div_pd(_mm256_mul_pd(d1, d1), s1));
            p0 = _mm256_mul_pd(p0, s0);
            p1 = _mm256_mul_pd(p1, s1);
        }
        _mm256_storeu_pd(quad.as_mut_ptr(), q0);
        _mm256_storeu_pd(quad.as_mut_ptr().add(4), q1);
        _mm256_storeu_pd(prod.as_mut_ptr(), p0);
        _mm256_storeu_pd(prod.as_mut_ptr().add(4), p1);
    }
}

/// One pair's means and variances: (mean_i, var_i, mean_j, var_j).
type Pair<'a> = (&'a [f64], &'a [f64], &'a [f64], &'a [f64]);

fn accumulate(
    pair: Pair<'_>,
    range: std::ops::Range<usize>,
    quad: &mut [f64; LANES],
    prod: &mut [f64; LANES],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU has AVX.
        return unsafe { accumulate_avx(pair, range, quad, prod) };
    }
    accumulate_plain(pair, range, quad, prod)
}

/// The product of the lanes, where every lane and every running product is
/// normal: a subnormal one would lose digits that later, larger factors
/// cannot give back.
fn normal_product(prod: &[f64; LANES]) -> Option<f64> {
    let mut all = 1.0f64;
    let mut normal = true;
    for p in prod {
        all *= p;
        normal &= p.is_normal() && all.is_normal();
    }
    normal.then_some(all)
}

/// The same sum with the logarithms of the S_d taken as one logarithm of
/// their product per ROWS x LANES values; where that product leaves f64's
/// normal range, the lanes' binary exponents are carried aside instead.
fn pair_exponent(mi: &[f64], vi: &[f64], mj: &[f64], vj: &[f64]) -> f64 {
    let d = mi.len();
    let full = d / LANES * LANES;
    let mut quad = [0.0f64; LANES];
    let (mut logs, mut exponent) = (0.0f64, 0i64);
    for start in (0..full).step_by(ROWS * LANES) {
        let end = (start + ROWS * LANES).min(full);
        let mut prod = [1.0f64; LANES];
        accumulate((mi, vi, mj, vj), start..end, &mut quad, &mut prod);
        if let Some(all) = normal_product(&prod) {
            logs += all.ln();
        } else if renormalize(&mut prod, &mut exponent) {
            // LANES values in [1, 2): their product is below 2^LANES.
            logs += prod.iter().product::<f64>().ln();
        } else {
            return pair_exponent_plain(mi, vi, mj, vj);
        }
    }
    let rest = pair_exponent_plain(&mi[full..], &vi[full..], &mj[full..], &vj[full..]);
    logs + exponent as f64 * std::f64::consts::LN_2 + quad.iter().sum::<f64>() + rest
}

/// Buffers reused between calls of [`jrd_with`].
#[derive(Debug, Default)]
pub struct Scratch {
    x: Vec<f64>,
    zeros: Vec<f64>,
    mean: Vec<f64>,
    var: Vec<f64>,
    diag: Vec<f64>,
    terms: Vec<f64>,
    weights: Vec<f64>,
}

/// `mean` and `log_var` hold M rows of `d` values.
pub fn jrd(mean: &[f32], log_var: &[f32], m: usize, d: usize) -> f64 {
    jrd_with(&mut Scratch::default(), mean, log_var, m, d)
}

/// [`jrd`] without allocating once `scratch` has grown to size.
pub fn jrd_with(scratch: &mut Scratch, mean: &[f32], log_var: &[f32], m: usize, d: usize) -> f64 {
    scratch.var.clear();
    scratch
        .var
        .extend(log_var.iter().map(|&l| f64::from(l).exp()));
    scratch.diag.clear();
    scratch.diag.extend((0..m).map(|i| {
        (0..d)
            .map(|k| std::f64::consts::LN_2 + f64::from(log_var[i * d + k]))
            .sum::<f64>()
    }));
    from_variances(scratch, mean, m, d)
}

/// [`jrd_with`] of the soft-floored log-variances floor + softplus(raw -
/// floor), from the raw outputs: the variance is e^floor (1 + e^(raw -
/// floor)), so one exponential per value gives it, and the log-variances are
/// only needed summed over d, which is a log of products.
pub fn jrd_floored_with(
    scratch: &mut Scratch,
    mean: &[f32],
    raw: &[f32],
    floor: f32,
    m: usize,
    d: usize,
) -> f64 {
    let (floor, e_floor) = (f64::from(floor), f64::from(floor).exp());
    // x = raw - floor, capped where e^raw itself is taken (below), so that
    // e_floor (1 + e^x) cannot overflow for a very negative floor.
    scratch.x.clear();
    scratch
        .x
        .extend(raw.iter().map(|&r| (f64::from(r) - floor).min(30.0)));
    oodtool_mlp::vexp::exp_f64(&scratch.x, &mut scratch.var);
    for v in scratch.var.iter_mut() {
        *v = e_floor * (1.0 + *v);
    }
    // Rare, so looked for once before the loop that mends it.
    if raw.iter().any(|&r| f64::from(r) - floor > 30.0) {
        for (v, &r) in scratch.var.iter_mut().zip(raw) {
            if f64::from(r) - floor > 30.0 {
                *v = f64::from(r).exp();
            }
        }
    }
    scratch.diag.clear();
    scratch.zeros.resize(d, 0.0);
    for i in 0..m {
        // sum_d log(2 var_id) is a pair's exponent with itself (S = 2 var,
        // no mean difference): one logarithm for the member.
        let v = &scratch.var[i * d..(i + 1) * d];
        let zeros = &scratch.zeros[..d];
        scratch.diag.push(pair_exponent(zeros, v, zeros, v));
    }
    from_variances(scratch, mean, m, d)
}

/// The divergence from the variances and the diagonal terms
/// sum_d log(2 var_id) already in `scratch`.
fn from_variances(scratch: &mut Scratch, mean: &[f32], m: usize, d: usize) -> f64 {
    scratch.mean.clear();
    scratch.mean.extend(mean.iter().map(|&v| f64::from(v)));
    let Scratch {
        mean,
        var,
        diag,
        terms,
        weights,
        ..
    } = scratch;
    // The pair terms are symmetric, and on the diagonal S_iid = 2 var_id with
    // no mean difference; so the M^2 terms are M diagonal ones and each
    // off-diagonal pair twice.
    terms.clear();
    weights.clear();
    for i in 0..m {
        terms.push(-0.5 * diag[i]);
        weights.push(1.0f64);
        for j in i + 1..m {
            let a = pair_exponent(
                &mean[i * d..(i + 1) * d],
                &var[i * d..(i + 1) * d],
                &mean[j * d..(j + 1) * d],
                &var[j * d..(j + 1) * d],
            );
            terms.push(-0.5 * a);
            weights.push(2.0);
        }
    }
    let max = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lse = max
        + terms
            .iter()
            .zip(weights.iter())
            .map(|(t, w)| w * (t - max).exp())
            .sum::<f64>()
            .ln();
    let mixture = -(lse - 2.0 * (m as f64).ln());
    let members: f64 = diag.iter().map(|s| 0.5 * s).sum::<f64>() / m as f64;
    mixture - members
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::StdRng, Rng, SeedableRng};

    #[test]
    fn a_running_product_through_the_subnormals_is_not_trusted() {
        // Lane products of about 2e-158, 2e-158, 8e-8 and five of 8e71: the
        // product of the first three is subnormal, the whole one normal.
        let pattern = [-46.0f64, -46.0, -2.9, 20.0, 20.0, 20.0, 20.0, 20.05];
        let v: Vec<f64> = (0..64).map(|i| pattern[i % 8].exp()).collect();
        let mean = vec![0.0f64; 64];
        let (fast, slow) = (
            pair_exponent(&mean, &v, &mean, &v),
            pair_exponent_plain(&mean, &v, &mean, &v),
        );
        assert!((fast - slow).abs() <= 1e-9 * slow.abs(), "{fast} vs {slow}");
    }

    #[test]
    fn the_wide_pair_loop_gives_the_plain_loops_bits() {
        let mut rng = StdRng::seed_from_u64(4);
        for d in [8, 64, 72, 200, 640] {
            let mut draw =
                |lo: f64, hi: f64| -> Vec<f64> { (0..d).map(|_| rng.gen_range(lo..hi)).collect() };
            let (mi, mj) = (draw(-3.0, 3.0), draw(-3.0, 3.0));
            let (vi, vj) = (draw(1e-3, 40.0), draw(1e-3, 40.0));
            let full = d / LANES * LANES;
            let mut plain = ([0.5; LANES], [1.5; LANES]);
            accumulate_plain((&mi, &vi, &mj, &vj), 0..full, &mut plain.0, &mut plain.1);
            let mut wide = ([0.5; LANES], [1.5; LANES]);
            accumulate((&mi, &vi, &mj, &vj), 0..full, &mut wide.0, &mut wide.1);
            assert_eq!(
                plain.0.map(f64::to_bits),
                wide.0.map(f64::to_bits),
                "d = {d}"
            );
            assert_eq!(
                plain.1.map(f64::to_bits),
                wide.1.map(f64::to_bits),
                "d = {d}"
            );
            let (fast, slow) = (
                pair_exponent(&mi, &vi, &mj, &vj),
                pair_exponent_plain(&mi, &vi, &mj, &vj),
            );
            assert!(
                (fast - slow).abs() <= 1e-9 * slow.abs().max(1.0),
                "d = {d}: {fast} vs {slow}"
            );
        }
    }
}
