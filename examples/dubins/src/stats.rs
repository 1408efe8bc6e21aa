//! The two properties of the data the paper's analysis rests on (its
//! Figure 2): coverage is denser near the obstacle, and there the control is
//! nearly a function of the state.

use std::collections::BTreeMap;
use std::f64::consts::{PI, TAU};

use crate::sim::{State, World, ARENA_HALF_WIDTH};

/// Cells of position and heading within which the spread of the control is
/// measured: the paper's control-variance map is per position at a fixed
/// heading, since across headings even a deterministic expert varies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bins {
    /// Side of a position cell, m.
    pub cell: f64,
    /// Heading sectors over the full turn.
    pub headings: usize,
}

impl Default for Bins {
    fn default() -> Self {
        Bins {
            cell: 0.25,
            headings: 8,
        }
    }
}

impl Bins {
    fn key(&self, s: &State) -> (i64, i64, i64) {
        let sector = (s.theta + PI).rem_euclid(TAU) / TAU * self.headings as f64;
        (
            (s.x / self.cell).floor() as i64,
            (s.y / self.cell).floor() as i64,
            (sector.floor() as i64).min(self.headings as i64 - 1),
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    /// Pooled within-cell standard deviation of the control, rad/s.
    pub std: f64,
    /// Steps in cells with at least two of them.
    pub samples: usize,
    pub cells: usize,
}

/// Pooled within-cell standard deviation of `u` over the steps `select`
/// keeps: `sqrt(sum (u - cell mean)^2 / sum (cell count - 1))`.
pub fn conditional_spread(
    states: &[State],
    u: &[f64],
    bins: Bins,
    select: impl Fn(&State) -> bool,
) -> Spread {
    let mut cells: BTreeMap<(i64, i64, i64), Vec<f64>> = BTreeMap::new();
    for (s, &u) in states.iter().zip(u) {
        if select(s) {
            cells.entry(bins.key(s)).or_default().push(u);
        }
    }
    let (mut squares, mut dof, mut samples, mut used) = (0.0, 0usize, 0usize, 0usize);
    for values in cells.values().filter(|v| v.len() >= 2) {
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        squares += values.iter().map(|v| (v - mean).powi(2)).sum::<f64>();
        dof += values.len() - 1;
        samples += values.len();
        used += 1;
    }
    Spread {
        std: if dof > 0 {
            (squares / dof as f64).sqrt()
        } else {
            f64::NAN
        },
        samples,
        cells: used,
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    pub near_fraction: f64,
    /// Share of steps per square metre of free space within `near_radius`.
    pub near_density: f64,
    /// Share of steps per square metre of the rest of the arena.
    pub far_density: f64,
}

/// How densely the steps cover the free ring within `near_radius` of the
/// origin, against the rest of the arena, in the paper's world.
pub fn coverage(states: &[State], near_radius: f64) -> Coverage {
    coverage_in(&World::default(), states, near_radius)
}

/// [`coverage`] in `world`: the free ring is the one outside its obstacle.
pub fn coverage_in(world: &World, states: &[State], near_radius: f64) -> Coverage {
    let n = states.len().max(1) as f64;
    let near = states
        .iter()
        .filter(|s| s.distance_to_origin() <= near_radius)
        .count() as f64
        / n;
    let near_area = PI * (near_radius.powi(2) - world.obstacle_radius.powi(2));
    let far_area = (2.0 * ARENA_HALF_WIDTH).powi(2) - PI * near_radius.powi(2);
    Coverage {
        near_fraction: near,
        near_density: near / near_area,
        far_density: (1.0 - near) / far_area,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_is_zero_for_a_function_of_the_cell_and_not_otherwise() {
        let states: Vec<State> = (0..400)
            .map(|i| State::new((i % 20) as f64 * 0.01, (i / 20) as f64 * 0.01, 0.1))
            .collect();
        let same: Vec<f64> = vec![0.7; 400];
        let s = conditional_spread(&states, &same, Bins::default(), |_| true);
        assert!(s.std < 1e-12, "{}", s.std);
        assert_eq!(s.samples, 400);
        let alternating: Vec<f64> = (0..400)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let s = conditional_spread(&states, &alternating, Bins::default(), |_| true);
        assert!((s.std - 1.0).abs() < 0.01, "{}", s.std);
    }

    #[test]
    fn uniform_coverage_has_equal_densities() {
        // A fine grid over the arena, with the unsafe disk left out.
        let k = 600;
        let step = 2.0 * ARENA_HALF_WIDTH / k as f64;
        let states: Vec<State> = (0..k * k)
            .map(|i| {
                State::new(
                    -ARENA_HALF_WIDTH + (i % k) as f64 * step + step / 2.0,
                    -ARENA_HALF_WIDTH + (i / k) as f64 * step + step / 2.0,
                    0.0,
                )
            })
            .filter(|s| !s.is_unsafe())
            .collect();
        let c = coverage(&states, 0.8);
        assert!((c.near_density / c.far_density - 1.0).abs() < 0.01, "{c:?}");

        let big = World::new(1.0, 0.55).unwrap();
        let outside: Vec<State> = states.into_iter().filter(|s| !big.is_unsafe(s)).collect();
        let c = coverage_in(&big, &outside, 0.95);
        assert!((c.near_density / c.far_density - 1.0).abs() < 0.01, "{c:?}");
    }
}
