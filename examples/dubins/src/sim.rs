//! The paper's Dubins car: constant speed, steering rate as the only control,
//! a disk to avoid at the origin, inside a square arena.

/// Forward speed, m/s.
pub const SPEED: f64 = 1.0;
/// Time step, s.
pub const DT: f64 = 0.05;
/// Bound on the steering rate: `u` lies in `[-U_MAX, U_MAX]` rad/s.
pub const U_MAX: f64 = 1.25;
/// Radius of the unsafe disk centred at the origin, m.
pub const UNSAFE_RADIUS: f64 = 0.4;
/// The arena is the square `[-ARENA_HALF_WIDTH, ARENA_HALF_WIDTH]^2`, m.
pub const ARENA_HALF_WIDTH: f64 = 1.5;
/// Tightest turn the car can make, m: `SPEED / U_MAX`.
pub const MIN_TURN_RADIUS: f64 = SPEED / U_MAX;

/// Position (m) and heading (rad, counter-clockwise from +x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl State {
    pub fn new(x: f64, y: f64, theta: f64) -> State {
        State { x, y, theta }
    }

    /// One explicit Euler step of the dynamics under steering rate `u`. The
    /// heading is left unwrapped so that it stays a smooth function of the
    /// controls; [`wrap_angle`] it for storage.
    pub fn step(&self, u: f64) -> State {
        State {
            x: self.x + DT * SPEED * self.theta.cos(),
            y: self.y + DT * SPEED * self.theta.sin(),
            theta: self.theta + DT * u,
        }
    }

    pub fn distance_to_origin(&self) -> f64 {
        self.x.hypot(self.y)
    }

    /// Inside the closed unsafe disk, as the paper defines it.
    pub fn is_unsafe(&self) -> bool {
        self.distance_to_origin() <= UNSAFE_RADIUS
    }

    pub fn in_arena(&self) -> bool {
        self.x.abs() <= ARENA_HALF_WIDTH && self.y.abs() <= ARENA_HALF_WIDTH
    }
}

/// Clamps a control into the admissible range.
pub fn clamp_control(u: f64) -> f64 {
    u.clamp(-U_MAX, U_MAX)
}

/// The angle in `[-pi, pi)`.
pub fn wrap_angle(theta: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    (theta + PI).rem_euclid(TAU) - PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_is_the_closed_form() {
        let s = State::new(0.3, -1.1, 2.0);
        let n = s.step(-0.7);
        assert_eq!(n.x, 0.3 + 0.05 * 2.0f64.cos());
        assert_eq!(n.y, -1.1 + 0.05 * 2.0f64.sin());
        assert_eq!(n.theta, 2.0 - 0.05 * 0.7);
    }

    #[test]
    fn straight_line_and_full_turn() {
        let mut s = State::new(-1.0, 0.0, 0.0);
        for _ in 0..20 {
            s = s.step(0.0);
        }
        assert!((s.x - 0.0).abs() < 1e-12 && s.y.abs() < 1e-12);
        // At the largest rate the heading turns by U_MAX * T.
        let mut s = State::new(0.0, 1.0, 0.5);
        for _ in 0..40 {
            s = s.step(U_MAX);
        }
        assert!((s.theta - (0.5 + U_MAX * 2.0)).abs() < 1e-12);
    }

    #[test]
    fn sets_and_wrapping() {
        assert!(State::new(0.4, 0.0, 0.0).is_unsafe());
        assert!(!State::new(0.41, 0.0, 0.0).is_unsafe());
        assert!(State::new(1.5, -1.5, 0.0).in_arena());
        assert!(!State::new(1.5001, 0.0, 0.0).in_arena());
        for theta in [-7.0, -3.2, 0.0, 3.0, 3.2, 10.0] {
            let w = wrap_angle(theta);
            assert!((-std::f64::consts::PI..std::f64::consts::PI).contains(&w));
            let turns = (theta - w) / std::f64::consts::TAU;
            assert!((turns - turns.round()).abs() < 1e-12);
        }
    }
}
