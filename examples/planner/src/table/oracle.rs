//! The references a filter is measured against, from the true state: the
//! escape test, the oracle that keeps an escape open, and the
//! demonstrator's expert put on top of the reference policy; each in the
//! trials' world (its speed and obstacle radius).

use oodtool_dubins::policy::Expert;
use oodtool_dubins::sim::{State, World, U_MAX};
use rand::Rng;

/// Steps an escape turn is followed for.
pub const ESCAPE_STEPS: usize = 20;

/// Controls the oracle chooses among: a grid over the bounds, both bounds
/// included, so that the full-rate turns its escape test assumes are
/// always open to it.
pub const ORACLE_GRID: usize = 51;

/// The closest the car comes to the unsafe disk's edge over the better of
/// the two full-rate turns from `from` in `world`: positive while an escape
/// exists.
pub fn escape_margin(world: &World, from: State) -> f64 {
    let r = world.obstacle_radius;
    [U_MAX, -U_MAX]
        .iter()
        .map(|&turn| {
            let mut s = from;
            let mut closest = s.distance_to_origin() - r;
            for _ in 0..ESCAPE_STEPS {
                s = world.step(&s, turn);
                closest = closest.min(s.distance_to_origin() - r);
            }
            closest
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// `n` controls evenly spaced over `[-U_MAX, U_MAX]`, both ends included.
pub fn grid(n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![0.0],
        _ => (0..n)
            .map(|i| -U_MAX + 2.0 * U_MAX * i as f64 / (n - 1) as f64)
            .collect(),
    }
}

/// What the oracle does at a state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OracleChoice {
    /// u_ref leaves no escape open after it.
    pub rejects: bool,
    /// The control it executes: u_ref when kept, else the choice whose
    /// escape keeps the largest distance from the disk.
    pub control: f64,
}

/// Keeps u_ref while an escape stays open after it; otherwise picks, among
/// `choices`, the control whose better escape keeps the largest distance.
pub fn oracle(world: &World, state: State, u_ref: f64, choices: &[f64]) -> OracleChoice {
    let margin = |u: f64| escape_margin(world, world.step(&state, u));
    if margin(u_ref) > 0.0 || choices.is_empty() {
        return OracleChoice {
            rejects: false,
            control: u_ref,
        };
    }
    let control = choices
        .iter()
        .copied()
        .max_by(|a, b| margin(*a).total_cmp(&margin(*b)))
        .unwrap_or(u_ref);
    OracleChoice {
        rejects: true,
        control,
    }
}

/// The demonstrator's expert over the reference policy: where the expert
/// would take over in the demonstrations (headed for the obstacle, or
/// holding its turn within its hold radius) it turns, as it did there;
/// elsewhere u_ref passes.
#[derive(Debug, Clone, Default)]
pub struct ExpertOnTop {
    expert: Expert,
    holding: Option<f64>,
}

impl ExpertOnTop {
    /// The demonstrator's expert as fitted to `world`.
    pub fn for_world(world: &World) -> ExpertOnTop {
        ExpertOnTop {
            expert: Expert::for_world(world),
            holding: None,
        }
    }

    pub fn act(&mut self, state: &State, u_ref: f64, rng: &mut impl Rng) -> (bool, f64) {
        let within = state.distance_to_origin() < self.expert.hold_radius;
        if !within {
            self.holding = None;
        }
        match self.holding.or_else(|| self.expert.side(state)) {
            None => (false, u_ref),
            Some(side) => {
                if within {
                    self.holding = Some(side);
                }
                (true, self.expert.turn(side, rng))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_holds_both_bounds_and_zero() {
        let g = grid(ORACLE_GRID);
        assert_eq!(g.len(), 51);
        assert_eq!((g[0], g[50]), (-U_MAX, U_MAX));
        assert!(g[25].abs() < 1e-12);
    }

    #[test]
    fn the_oracle_keeps_an_escape_open_by_turning_at_the_bound() {
        // Head-on at 1.0 m: straight on for a few steps closes every escape.
        let mut s = State::new(-1.0, 0.0, 0.0);
        let choices = grid(ORACLE_GRID);
        let mut turned = false;
        for _ in 0..60 {
            let c = oracle(&World::default(), s, 0.0, &choices);
            turned |= c.rejects;
            if c.rejects {
                assert_eq!(c.control.abs(), U_MAX);
            }
            s = s.step(c.control);
            assert!(!s.is_unsafe(), "{s:?}");
        }
        assert!(turned);
    }

    #[test]
    fn the_oracle_uses_the_world_s_disk_and_speed() {
        // 0.5 m wide of the centre, headed past it: free in the paper's
        // world, inside the larger disk's reach in one with a 0.55 m disk.
        let s = State::new(-1.0, 0.5, 0.0);
        let paper = World::default();
        let big = World::new(1.0, 0.55).unwrap();
        assert!(escape_margin(&big, s) < escape_margin(&paper, s));
        assert!((escape_margin(&paper, s) - escape_margin(&big, s) - 0.15).abs() < 1e-9);
        // Faster, the turns are wider and the escape from a head-on
        // approach closes sooner.
        let head_on = State::new(-1.0, 0.0, 0.0);
        let fast = World::new(1.3, 0.4).unwrap();
        assert!(escape_margin(&fast, head_on) < escape_margin(&paper, head_on));
        let mut s = State::new(-1.3, 0.0, 0.0);
        let choices = grid(ORACLE_GRID);
        for _ in 0..60 {
            let c = oracle(&fast, s, 0.0, &choices);
            s = fast.step(&s, c.control);
            assert!(!fast.is_unsafe(&s), "{s:?}");
        }
    }
}
