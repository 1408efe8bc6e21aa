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
/// Rows of lanes multiplied before the products are renormalized: with
/// log-variances within +-80 a product of 8 stays inside f64's range.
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

/// The same sum with the logarithms of the S_d taken as one logarithm of
/// their product, kept in range by carrying its binary exponent aside.
fn pair_exponent(mi: &[f64], vi: &[f64], mj: &[f64], vj: &[f64]) -> f64 {
    let d = mi.len();
    let full = d / LANES * LANES;
    let (mut quad, mut prod) = ([0.0f64; LANES], [1.0f64; LANES]);
    let mut exponent = 0i64;
    for (r, base) in (0..full).step_by(LANES).enumerate() {
        for l in 0..LANES {
            let s = vi[base + l] + vj[base + l];
            let diff = mi[base + l] - mj[base + l];
            quad[l] += diff * diff / s;
            prod[l] *= s;
        }
        if (r + 1) % ROWS == 0 && !renormalize(&mut prod, &mut exponent) {
            return pair_exponent_plain(mi, vi, mj, vj);
        }
    }
    if !renormalize(&mut prod, &mut exponent) {
        return pair_exponent_plain(mi, vi, mj, vj);
    }
    // LANES values in [1, 2): their product is below 2^LANES.
    let logs = prod.iter().product::<f64>().ln() + exponent as f64 * std::f64::consts::LN_2;
    let rest = pair_exponent_plain(&mi[full..], &vi[full..], &mj[full..], &vj[full..]);
    logs + quad.iter().sum::<f64>() + rest
}

/// Buffers reused between calls of [`jrd_with`].
#[derive(Debug, Default)]
pub struct Scratch {
    x: Vec<f64>,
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
    for (v, &r) in scratch.var.iter_mut().zip(raw) {
        if f64::from(r) - floor > 30.0 {
            *v = f64::from(r).exp();
        }
    }
    scratch.diag.clear();
    for i in 0..m {
        let sum_log_var = sum_of_logs(&scratch.var[i * d..(i + 1) * d]);
        scratch
            .diag
            .push(d as f64 * std::f64::consts::LN_2 + sum_log_var);
    }
    from_variances(scratch, mean, m, d)
}

/// sum_k log v_k, one logarithm per ROWS values.
fn sum_of_logs(v: &[f64]) -> f64 {
    v.chunks(ROWS)
        .map(|c| {
            let prod: f64 = c.iter().product();
            if prod.is_normal() {
                prod.ln()
            } else {
                c.iter().map(|x| x.ln()).sum()
            }
        })
        .sum()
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
