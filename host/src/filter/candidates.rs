//! Candidate controls: an explicit set, seeded uniform samples within the
//! bundle's bounds, a grid over the bounds, or the bundle's declared
//! discrete set.

use std::borrow::Cow;

use rand::{rngs::StdRng, Rng, SeedableRng};

pub use crate::seeds::stream_seed;
use crate::world_model::manifest::Control;
use crate::{Error, Result};

/// The most candidate controls one state may have. A planner samples tens
/// to hundreds; far more than this is a mistake (a count read from the
/// wrong field) whose allocation would abort the process rather than fail.
pub const MAX_CANDIDATES: usize = 1 << 16;

/// Which controls a verb scores besides the reference.
#[derive(Debug, Clone, Copy)]
pub enum Candidates<'a> {
    /// Row-major [K, Du]; in `filter_batch`, one set shared by every state.
    Explicit(&'a [f32]),
    /// K controls drawn uniformly within the bundle's bounds. The draw
    /// depends only on `(seed, state index)` (index 0 for the single-state
    /// verbs), never on shared generator state, so a call is reproducible
    /// and threads cannot disturb each other's candidates.
    Uniform { k: usize, seed: u64 },
    /// Every control of the manifest's `control.discrete` set, in order.
    Discrete,
    /// The grid of `per_dim` evenly spaced values per control dimension,
    /// both bounds included (`per_dim` 1: the midpoint), per_dim^Du
    /// controls in row-major order. An escape that needs the full rate sits
    /// on a bound, which uniform samples almost never hold.
    Grid { per_dim: usize },
}

/// K controls uniform in `[low, high)`, row-major [K, Du].
pub fn uniform(control: &Control, k: usize, seed: u64, index: usize) -> Vec<f32> {
    let mut rng = StdRng::seed_from_u64(stream_seed(seed, index));
    let mut out = Vec::with_capacity(k * control.dim);
    for _ in 0..k {
        for (lo, hi) in control.low.iter().zip(&control.high) {
            out.push(lo + (hi - lo) * rng.gen::<f32>());
        }
    }
    out
}

fn check_count(k: usize) -> Result<usize> {
    if k > MAX_CANDIDATES {
        return Err(Error::Usage(format!(
            "{k} candidate controls a state: at most {MAX_CANDIDATES}"
        )));
    }
    Ok(k)
}

/// `per_dim` values per dimension over `[low, high]`, both included;
/// per_dim^Du controls, the last dimension varying fastest.
pub fn grid(control: &Control, per_dim: usize) -> Vec<f32> {
    let du = control.dim;
    let axis = |d: usize, j: usize| {
        let (lo, hi) = (control.low[d], control.high[d]);
        if per_dim == 1 {
            0.5 * (lo + hi)
        } else {
            lo + (hi - lo) * j as f32 / (per_dim - 1) as f32
        }
    };
    let count = per_dim.pow(du as u32);
    let mut out = Vec::with_capacity(count * du);
    for i in 0..count {
        let mut rest = i;
        let mut u = vec![0.0f32; du];
        for d in (0..du).rev() {
            u[d] = axis(d, rest % per_dim);
            rest /= per_dim;
        }
        out.extend(u);
    }
    out
}

fn grid_count(per_dim: usize, du: usize) -> Result<usize> {
    if per_dim == 0 {
        return Err(Error::Usage(
            "a candidate grid needs at least one value per dimension".into(),
        ));
    }
    let count = u32::try_from(du)
        .ok()
        .and_then(|d| per_dim.checked_pow(d))
        .filter(|&c| c <= MAX_CANDIDATES)
        .ok_or_else(|| {
            Error::Usage(format!(
                "a grid of {per_dim} values in each of {du} dimensions holds more than {MAX_CANDIDATES} candidate controls"
            ))
        })?;
    Ok(count)
}

impl Candidates<'_> {
    /// The candidate controls for state `index`, row-major [K, Du].
    pub(crate) fn controls(&self, control: &Control, index: usize) -> Result<Cow<'_, [f32]>> {
        let du = control.dim;
        match *self {
            Candidates::Explicit(set) => {
                if set.len() % du != 0 {
                    return Err(Error::Usage(format!(
                        "the candidate set holds {} values, not a whole number of controls of Du = {du}",
                        set.len()
                    )));
                }
                check_count(set.len() / du)?;
                Ok(Cow::Borrowed(set))
            }
            Candidates::Uniform { k, seed } => {
                if control.discrete.is_some() {
                    return Err(Error::Usage(
                        "the bundle declares a discrete control space: use Candidates::Discrete, not uniform samples".into(),
                    ));
                }
                check_count(k)?;
                Ok(Cow::Owned(uniform(control, k, seed, index)))
            }
            Candidates::Grid { per_dim } => {
                if control.discrete.is_some() {
                    return Err(Error::Usage(
                        "the bundle declares a discrete control space: use Candidates::Discrete, not a grid".into(),
                    ));
                }
                grid_count(per_dim, du)?;
                Ok(Cow::Owned(grid(control, per_dim)))
            }
            Candidates::Discrete => control.discrete_flat().map(Cow::Owned).ok_or_else(|| {
                Error::Usage(
                    "the bundle declares no discrete control set (`control.discrete` in bundle.json)"
                        .into(),
                )
            }),
        }
    }

    /// How many candidates each state gets, checked against
    /// [`MAX_CANDIDATES`] without drawing them (for sizing buffers).
    pub fn count(&self, control: &Control) -> Result<usize> {
        match *self {
            Candidates::Uniform { k, .. } => {
                if control.discrete.is_some() {
                    return Err(Error::Usage(
                        "the bundle declares a discrete control space: use Candidates::Discrete, not uniform samples".into(),
                    ));
                }
                check_count(k)
            }
            Candidates::Grid { per_dim } => grid_count(per_dim, control.dim),
            _ => Ok(self.controls(control, 0)?.len() / control.dim),
        }
    }

    /// Whether every state gets the same candidates.
    pub(crate) fn shared(&self) -> bool {
        !matches!(self, Candidates::Uniform { .. })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn control() -> Control {
        Control {
            dim: 2,
            low: vec![-1.0, 0.0],
            high: vec![1.0, 5.0],
            discrete: None,
        }
    }

    #[test]
    fn uniform_samples_lie_in_bounds_and_depend_only_on_seed_and_index() {
        let c = control();
        let a = uniform(&c, 100, 7, 3);
        assert_eq!(a.len(), 200);
        assert!(a.chunks(2).all(|u| c.in_bounds(u)));
        assert_eq!(a, uniform(&c, 100, 7, 3));
        assert_ne!(a, uniform(&c, 100, 7, 4));
        assert_ne!(a, uniform(&c, 100, 8, 3));
    }

    #[test]
    fn explicit_sets_must_hold_whole_controls() {
        let c = control();
        assert!(Candidates::Explicit(&[0.0; 3]).controls(&c, 0).is_err());
        assert_eq!(
            Candidates::Explicit(&[0.0; 4])
                .controls(&c, 0)
                .unwrap()
                .len(),
            4
        );
        assert!(Candidates::Discrete.controls(&c, 0).is_err());
    }

    #[test]
    fn a_grid_holds_both_bounds_and_is_capped() {
        let c = control();
        let g = Candidates::Grid { per_dim: 3 }.controls(&c, 0).unwrap();
        assert_eq!(
            g.as_ref(),
            &[
                -1.0, 0.0, -1.0, 2.5, -1.0, 5.0, 0.0, 0.0, 0.0, 2.5, 0.0, 5.0, 1.0, 0.0, 1.0, 2.5,
                1.0, 5.0
            ]
        );
        assert_eq!(grid(&c, 1), vec![0.0, 2.5]);
        assert_eq!(Candidates::Grid { per_dim: 256 }.count(&c).unwrap(), 65536);
        assert!(Candidates::Grid { per_dim: 257 }.count(&c).is_err());
        assert!(Candidates::Grid { per_dim: 0 }.controls(&c, 0).is_err());
        assert!(Candidates::Grid {
            per_dim: usize::MAX
        }
        .count(&c)
        .is_err());
    }

    #[test]
    fn candidate_counts_are_capped_before_anything_is_drawn() {
        let c = control();
        let huge = Candidates::Uniform {
            k: 1_000_000_000,
            seed: 0,
        };
        let e = huge.controls(&c, 0).unwrap_err();
        assert!(e.to_string().contains("at most 65536"), "{e}");
        assert!(huge.count(&c).is_err());
        let k = Candidates::Uniform {
            k: MAX_CANDIDATES,
            seed: 0,
        };
        assert_eq!(k.count(&c).unwrap(), MAX_CANDIDATES);
        assert_eq!(Candidates::Explicit(&[0.0; 6]).count(&c).unwrap(), 3);
    }
}
