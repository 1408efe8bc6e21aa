//! The paper's Dubins car: constant speed, steering rate as the only control,
//! a disk to avoid at the origin, inside a square arena.
//!
//! The constants are the paper's world; a [`World`] changes the car's speed
//! and the obstacle's radius, for deploying a model trained on the paper's
//! world into another (`dubins generate --speed/--obstacle-radius`).

use std::ops::RangeInclusive;

use crate::{Error, Result};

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

/// Speeds a [`World`] may have, m/s.
pub const SPEED_RANGE: RangeInclusive<f64> = 0.2..=3.0;
/// Obstacle radii a [`World`] may have, m: up to 1 m, which leaves the car
/// half a metre between the obstacle and the arena's edge.
pub const OBSTACLE_RADIUS_RANGE: RangeInclusive<f64> = 0.1..=1.0;

/// What a changed world changes: the car's forward speed and the unsafe
/// disk's radius. The time step, the steering bound and the arena stay
/// the paper's. `World::default()` is the paper's world ([`SPEED`],
/// [`UNSAFE_RADIUS`]), and its steps are bit-for-bit [`State::step`]'s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct World {
    /// Forward speed, m/s.
    pub speed: f64,
    /// Radius of the unsafe disk centred at the origin, m.
    pub obstacle_radius: f64,
}

impl Default for World {
    fn default() -> Self {
        World {
            speed: SPEED,
            obstacle_radius: UNSAFE_RADIUS,
        }
    }
}

impl World {
    /// A world with the given speed (m/s) and obstacle radius (m), refused
    /// outside [`SPEED_RANGE`] and [`OBSTACLE_RADIUS_RANGE`].
    pub fn new(speed: f64, obstacle_radius: f64) -> Result<World> {
        let w = World {
            speed,
            obstacle_radius,
        };
        w.validate()?;
        Ok(w)
    }

    pub fn validate(&self) -> Result<()> {
        if !SPEED_RANGE.contains(&self.speed) {
            return Err(Error::config(format!(
                "speed {} m/s is out of range: give {} to {} m/s",
                self.speed,
                SPEED_RANGE.start(),
                SPEED_RANGE.end()
            )));
        }
        if !OBSTACLE_RADIUS_RANGE.contains(&self.obstacle_radius) {
            return Err(Error::config(format!(
                "obstacle radius {} m is out of range: give {} to {} m",
                self.obstacle_radius,
                OBSTACLE_RADIUS_RANGE.start(),
                OBSTACLE_RADIUS_RANGE.end()
            )));
        }
        Ok(())
    }

    pub fn is_default(&self) -> bool {
        *self == World::default()
    }

    /// Tightest turn the car can make here, m: `speed / U_MAX`.
    pub fn min_turn_radius(&self) -> f64 {
        self.speed / U_MAX
    }

    /// One explicit Euler step of the dynamics under steering rate `u`, as
    /// [`State::step`] but at this world's speed.
    pub fn step(&self, s: &State, u: f64) -> State {
        State {
            x: s.x + DT * self.speed * s.theta.cos(),
            y: s.y + DT * self.speed * s.theta.sin(),
            theta: s.theta + DT * u,
        }
    }

    /// Inside this world's closed unsafe disk.
    pub fn is_unsafe(&self, s: &State) -> bool {
        s.distance_to_origin() <= self.obstacle_radius
    }
}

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
    /// controls; [`wrap_angle`] it for storage. The paper's world; see
    /// [`World::step`] for another.
    pub fn step(&self, u: f64) -> State {
        World::default().step(self, u)
    }

    pub fn distance_to_origin(&self) -> f64 {
        self.x.hypot(self.y)
    }

    /// Inside the closed unsafe disk, as the paper defines it (radius
    /// [`UNSAFE_RADIUS`]; see [`World::is_unsafe`] for another).
    pub fn is_unsafe(&self) -> bool {
        World::default().is_unsafe(self)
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
    fn a_world_scales_the_step_and_the_disk() {
        let s = State::new(0.3, -1.1, 2.0);
        assert_eq!(World::default().step(&s, -0.7), s.step(-0.7));
        let fast = World::new(1.3, 0.55).unwrap();
        let n = fast.step(&s, -0.7);
        assert!((n.x - (0.3 + 0.05 * 1.3 * 2.0f64.cos())).abs() < 1e-15);
        assert_eq!(n.theta, s.step(-0.7).theta);
        assert!((fast.min_turn_radius() - 1.04).abs() < 1e-12);
        assert!(fast.is_unsafe(&State::new(0.5, 0.0, 0.0)));
        assert!(!State::new(0.5, 0.0, 0.0).is_unsafe());
        for (v, r) in [
            (0.1, 0.4),
            (3.5, 0.4),
            (f64::NAN, 0.4),
            (1.0, 0.05),
            (1.0, 1.2),
        ] {
            assert!(World::new(v, r).unwrap_err().is_user_error());
        }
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
