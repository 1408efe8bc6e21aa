//! One JVP tangent against the finite differences of the dynamics.

use serde::Serialize;

use super::NOISE_FACTOR;

/// Past the relative tolerance, a disagreement is confirmed when it also
/// exceeds this many of the extrapolation's noise floors plus the gap
/// between the two steps: one floor already bounds the round-off a right
/// tangent's extrapolation carries, the second covers an unlucky draw of it
/// at both steps.
const BAND: f64 = 2.0;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    #[default]
    Agrees,
    Inconclusive,
    Disagrees,
}

#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Judged {
    pub verdict: Verdict,
    pub relative: f64,
    pub noise_multiple: f64,
    /// Whether the steps h and 2h were needed.
    pub extrapolated: bool,
}

impl Judged {
    /// The sample-level summary of two tangents.
    pub(super) fn worse(self, o: Judged) -> Judged {
        Judged {
            verdict: self.verdict.max(o.verdict),
            relative: self.relative.max(o.relative),
            noise_multiple: self.noise_multiple.max(o.noise_multiple),
            extrapolated: self.extrapolated || o.extrapolated,
        }
    }

    fn of(
        e: f64,
        s: f64,
        noise: f64,
        tolerance: f64,
        verdict: Verdict,
        extrapolated: bool,
    ) -> Judged {
        let excess = (e - tolerance * s).max(0.0);
        Judged {
            verdict,
            relative: if e.is_infinite() {
                f64::INFINITY
            } else if s < 1e-12 {
                0.0
            } else {
                e / s
            },
            noise_multiple: if excess == 0.0 {
                0.0
            } else if noise > 0.0 {
                excess / noise
            } else {
                f64::INFINITY
            },
            extrapolated,
        }
    }
}

fn noise(spread: f64) -> f64 {
    NOISE_FACTOR * f64::from(f32::EPSILON) * spread
}

/// ||t - d|| and max(||t||, ||d||); a NaN anywhere makes the gap infinite.
fn gap(t: &[f32], d: &[f64]) -> (f64, f64) {
    let (mut e, mut nt, mut nd) = (0.0f64, 0.0f64, 0.0f64);
    for (x, y) in t.iter().zip(d) {
        let x = f64::from(*x);
        e += (x - y) * (x - y);
        nt += x * x;
        nd += y * y;
    }
    let e = if e.is_nan() { f64::INFINITY } else { e.sqrt() };
    (e, nt.sqrt().max(nd.sqrt()))
}

/// The verdict at the step h, when it is `Agrees`: within the relative
/// tolerance plus the noise floor of the difference.
pub(super) fn first_look(t: &[f32], d: &[f32], spread: f64, tolerance: f64) -> Option<Judged> {
    let d: Vec<f64> = d.iter().map(|&x| f64::from(x)).collect();
    let (e, s) = gap(t, &d);
    let n = noise(spread);
    (e <= tolerance * s + n).then(|| Judged::of(e, s, n, tolerance, Verdict::Agrees, false))
}

/// The verdict against (4 D(h) - D(2h)) / 3, whose h^2 truncation cancels;
/// a `Disagrees` stands only once [`settled`] agrees.
pub(super) fn confirm(
    t: &[f32],
    d1: &[f32],
    d2: &[f32],
    spread: (f64, f64),
    tolerance: f64,
) -> Judged {
    let r: Vec<f64> = d1
        .iter()
        .zip(d2)
        .map(|(a, b)| (4.0 * f64::from(*a) - f64::from(*b)) / 3.0)
        .collect();
    let n = (4.0 * noise(spread.0) + noise(spread.1)) / 3.0;
    let steps = d1
        .iter()
        .zip(d2)
        .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
        .sum::<f64>()
        .sqrt();
    let (e, s) = gap(t, &r);
    let verdict = if e <= tolerance * s + n {
        Verdict::Agrees
    } else if e.is_infinite() || e > tolerance * s + BAND * n + steps {
        Verdict::Disagrees
    } else {
        Verdict::Inconclusive
    };
    Judged::of(e, s, n, tolerance, verdict, true)
}

/// Whether the differences at h, 2h and 4h can be trusted to reject a
/// tangent: the steps h and 2h agree within the tolerance and their noise
/// (the differences have converged), or the extrapolations from (h, 2h) and
/// from (2h, 4h) agree within half the gap between h and 2h (the gaps grow
/// as h^2, four-fold and in the same direction, so the extrapolation holds).
/// A step beyond the dynamics' curvature scale fails both.
pub(super) fn settled(d: [&[f32]; 3], spread: [f64; 3], tolerance: f64) -> bool {
    let norm = |a: &[f64]| a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let combine = |a: f64, b: f64, c: f64| -> Vec<f64> {
        (0..d[0].len())
            .map(|i| a * f64::from(d[0][i]) + b * f64::from(d[1][i]) + c * f64::from(d[2][i]))
            .collect()
    };
    let g12 = norm(&combine(1.0, -1.0, 0.0));
    let scale = norm(&combine(1.0, 0.0, 0.0)).max(norm(&combine(0.0, 1.0, 0.0)));
    let converged = g12 <= tolerance * scale + noise(spread[0]) + noise(spread[1]);
    // (4 D(h) - D(2h)) / 3 - (4 D(2h) - D(4h)) / 3.
    let extrapolations = norm(&combine(4.0 / 3.0, -5.0 / 3.0, 1.0 / 3.0));
    converged || extrapolations <= 0.5 * g12
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-3;
    /// The noise floor of a central difference of outputs of norm 1 at h = 1e-3.
    fn floor() -> f64 {
        noise(2.0 / 2e-3)
    }

    #[test]
    fn tangents_are_compared_as_vectors() {
        // Same norm, another direction: a relative gap of sqrt(2).
        let (e, s) = gap(&[1.0, 0.0], &[0.0, 1.0]);
        assert!((e / s - 2f64.sqrt()).abs() < 1e-9);
        assert_eq!(gap(&[0.0, 0.0], &[0.0, 0.0]), (0.0, 0.0));
    }

    #[test]
    fn round_off_within_the_floor_agrees_at_the_step() {
        // A tangent of 1e-4 whose difference is off by half the floor: 100% relative, yet round-off.
        let off = 0.5 * floor() as f32;
        let j = first_look(&[1e-4, 0.0], &[1e-4 + off, 0.0], 2.0 / 2e-3, TOL).unwrap();
        assert_eq!(j.verdict, Verdict::Agrees);
        assert!(j.noise_multiple <= 1.0);
        assert!(first_look(&[1e-4, 0.0], &[1e-4 + 3.0 * off, 0.0], 2.0 / 2e-3, TOL).is_none());
    }

    #[test]
    fn extrapolation_clears_truncation_and_confirms_a_wrong_scale() {
        // D(h) = J + c h^2, D(2h) = J + 4 c h^2: the extrapolation is J.
        let (j, c) = (0.8f32, 0.01f32);
        let (d1, d2) = ([j + c], [j + 4.0 * c]);
        let v = confirm(&[j], &d1, &d2, (0.0, 0.0), TOL);
        assert_eq!(v.verdict, Verdict::Agrees);
        assert!(v.extrapolated);
        let v = confirm(&[3.0 * j], &d1, &d2, (0.0, 0.0), TOL);
        assert_eq!(v.verdict, Verdict::Disagrees);
        assert!((v.relative - 2.0 / 3.0).abs() < 1e-6);
        assert_eq!(
            confirm(&[f32::NAN], &d1, &d2, (0.0, 0.0), TOL).verdict,
            Verdict::Disagrees
        );
    }

    #[test]
    fn a_rejection_needs_converged_or_asymptotic_differences() {
        let s = [0.0; 3];
        // Equal differences: converged.
        assert!(settled([&[1.0], &[1.0], &[1.0]], s, TOL));
        // J + c h^2: the gaps grow 4-fold.
        assert!(settled([&[1.01], &[1.04], &[1.16]], s, TOL));
        // A step far past the curvature scale: s / h.
        assert!(!settled([&[0.04], &[0.02], &[0.01]], s, TOL));
    }

    #[test]
    fn unstable_differences_are_inconclusive() {
        // The steps disagree by more than the JVP's gap to their extrapolation.
        let v = confirm(&[1.0], &[1.1], &[1.5], (0.0, 0.0), TOL);
        assert_eq!(v.verdict, Verdict::Inconclusive);
        // Past the tolerance and one floor of the extrapolation (5/3 of the floor at h), within two.
        let n = floor();
        let v = confirm(
            &[0.0],
            &[2.5 * n as f32],
            &[2.5 * n as f32],
            (1e3, 1e3),
            TOL,
        );
        assert_eq!(v.verdict, Verdict::Inconclusive);
    }
}
