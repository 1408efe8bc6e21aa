//! The demonstrator: smooth random steering, overridden by an expert that
//! turns hard away from the obstacle whenever the car is headed for it.
//!
//! This is what gives the data the shape of the paper's Figure 2: far from
//! the obstacle the controls are diverse, near it they are nearly a function
//! of the state, because only the expert's hard turn keeps an episode safe.
//!
//! The expert and the start states are the paper's world's by default;
//! [`Expert::for_world`] and [`Starts::for_world`] fit them to another
//! [`World`]. [`Policy`] names the reference policy of a data set: the
//! demonstrator, or the random steering alone.

use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::sim::{State, World, ARENA_HALF_WIDTH, U_MAX};

/// The policy that drives a data set's episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Policy {
    /// Random steering with the expert on top ([`Demonstrator`]); episodes
    /// that would enter the unsafe disk are redrawn whole.
    #[default]
    Demonstrator,
    /// The random steering alone ([`RandomSteering`]), no expert; an episode
    /// that would enter the unsafe disk ends before that step instead of
    /// being redrawn, so the data keep the policy's own distribution.
    Random,
}

impl Policy {
    pub fn name(&self) -> &'static str {
        match self {
            Policy::Demonstrator => "demonstrator",
            Policy::Random => "random",
        }
    }
}

/// The expert looks this far ahead in time: 1 s of travel, 1 m in the
/// paper's world, i.e. 1.25 tightest-turn radii at any speed.
pub const LOOKAHEAD_S: f64 = 1.0;
/// The expert's margin around the unsafe disk, m.
pub const EXPERT_MARGIN: f64 = 0.4;

/// Random steering: a uniform rate in `[-U_MAX, U_MAX]` held for a uniform
/// number of steps in `[HOLD_MIN, HOLD_MAX]`, so that the car drives arcs
/// rather than jitter.
pub const HOLD_MIN: usize = 1;
pub const HOLD_MAX: usize = 6;

#[derive(Debug, Clone, Default)]
pub struct RandomSteering {
    u: f64,
    remaining: usize,
}

impl RandomSteering {
    pub fn act(&mut self, rng: &mut impl Rng) -> f64 {
        if self.remaining == 0 {
            self.u = rng.gen_range(-U_MAX..=U_MAX);
            self.remaining = rng.gen_range(HOLD_MIN..=HOLD_MAX);
        }
        self.remaining -= 1;
        self.u
    }

    /// Forgets the held control, so the next call draws a fresh one.
    pub fn interrupt(&mut self) {
        self.remaining = 0;
    }
}

/// The expert takes over when the heading ray, followed for `lookahead`
/// metres, comes within `margin` of the unsafe disk, and turns at (nearly)
/// the full rate towards the side the obstacle is not on. Having taken over
/// within `hold_radius` of the origin, it keeps turning the same way until
/// the car is out of that disk.
///
/// Without the hold, the car would leave the obstacle's neighbourhood under
/// random steering once its ray clears the margin, and the controls there
/// would be as diverse as anywhere else; with it, nearly every step within
/// `hold_radius` is the expert's, as in the paper's control-variance map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Expert {
    pub lookahead: f64,
    pub margin: f64,
    /// Standard deviation of the amount taken off the full rate, rad/s.
    pub noise: f64,
    pub hold_radius: f64,
    /// Radius of the unsafe disk it steers around, m: the world's.
    pub obstacle_radius: f64,
}

impl Default for Expert {
    /// The paper's world's expert, [`Expert::for_world`] of the default
    /// world.
    fn default() -> Self {
        Expert::for_world(&World::default())
    }
}

impl Expert {
    /// The expert for `world`: it steers around the world's disk with a
    /// margin of 0.4 m, holds its turn within 0.4 m of the disk's edge, and
    /// looks [`LOOKAHEAD_S`] of travel ahead (1.25 turning radii).
    ///
    /// In the paper's world a margin of 0.4 m and a hold radius of 0.8 m
    /// make the expert's neighbourhood the default `near` disk (0.4 m from
    /// the unsafe edge). Head-on, a full-rate turn (radius 0.8 m) clears the
    /// unsafe disk only when it starts more than `sqrt(1.2^2 - 0.8^2) ~
    /// 0.89` m from the centre; the 1 m look-ahead starts it before that. At
    /// 1.3 m/s the turn's radius is 1.04 m and the look-ahead 1.3 m.
    pub fn for_world(world: &World) -> Expert {
        Expert {
            lookahead: world.speed * LOOKAHEAD_S,
            margin: EXPERT_MARGIN,
            noise: 0.02,
            hold_radius: world.obstacle_radius + EXPERT_MARGIN,
            obstacle_radius: world.obstacle_radius,
        }
    }
}

impl Expert {
    /// The direction the expert would steer in (`+1` left, `-1` right), or
    /// `None` when the car is not headed for the obstacle.
    pub fn side(&self, s: &State) -> Option<f64> {
        let (hx, hy) = (s.theta.cos(), s.theta.sin());
        // Distance along the ray to the point nearest the origin.
        let along = -(s.x * hx + s.y * hy);
        if along <= 0.0 {
            return None;
        }
        let reach = along.min(self.lookahead);
        let (qx, qy) = (s.x + reach * hx, s.y + reach * hy);
        if qx.hypot(qy) >= self.obstacle_radius + self.margin {
            return None;
        }
        // The obstacle lies to the left when the cross product of heading
        // and the direction to the origin is positive; dead ahead, turn left.
        let cross = hx * (-s.y) - hy * (-s.x);
        Some(if cross > 0.0 { -1.0 } else { 1.0 })
    }

    /// The full rate towards `side`, less a little half-normal noise so that
    /// the expert's controls are not all one value.
    pub fn turn(&self, side: f64, rng: &mut impl Rng) -> f64 {
        let slack = if self.noise > 0.0 {
            Normal::new(0.0, self.noise)
                .expect("a positive standard deviation")
                .sample(rng)
                .abs()
        } else {
            0.0
        };
        side * (U_MAX - slack).max(0.0)
    }
}

/// A control and who chose it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Control {
    pub u: f64,
    pub expert: bool,
}

/// The random steering with the expert on top, for one episode.
#[derive(Debug, Clone)]
pub struct Demonstrator {
    expert: Expert,
    random: RandomSteering,
    /// The side the expert is holding, while within its hold radius.
    holding: Option<f64>,
}

impl Demonstrator {
    pub fn new(expert: Expert) -> Demonstrator {
        Demonstrator {
            expert,
            random: RandomSteering::default(),
            holding: None,
        }
    }

    pub fn act(&mut self, s: &State, rng: &mut impl Rng) -> Control {
        let within = s.distance_to_origin() < self.expert.hold_radius;
        if !within {
            self.holding = None;
        }
        let Some(side) = self.holding.or_else(|| self.expert.side(s)) else {
            return Control {
                u: self.random.act(rng),
                expert: false,
            };
        };
        if within {
            self.holding = Some(side);
        }
        // After the manoeuvre the random steering starts afresh instead of
        // resuming a turn that may lead back in.
        self.random.interrupt();
        Control {
            u: self.expert.turn(side, rng),
            expert: true,
        }
    }
}

/// Where episodes begin: a share on a ring around the obstacle, headed for
/// it, which is what makes the coverage near it dense, and the rest uniform
/// over the free arena.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Starts {
    /// Share of episodes that start on the ring.
    pub aimed_fraction: f64,
    /// Radii of the ring, m.
    pub ring: (f64, f64),
    /// Aimed starts head for the origin give or take up to this, rad.
    pub aim_spread: f64,
    /// Uniform starts keep at least this far from the unsafe disk, m.
    pub clearance: f64,
    /// Radius of the unsafe disk, m: the world's.
    pub obstacle_radius: f64,
}

impl Default for Starts {
    /// The paper's world's starts, [`Starts::for_world`] of the default
    /// world.
    fn default() -> Self {
        Starts::for_world(&World::default())
    }
}

impl Starts {
    /// The starts for `world`: the ring runs from a quarter of the tightest
    /// turn's radius outside the disk's edge to one radius outside it (0.2
    /// to 0.8 m outside in the paper's world).
    ///
    /// The ring begins inside the expert's neighbourhood, closer than a
    /// full-rate turn can save a head-on start from: such starts collide and
    /// are redrawn unless their offset lets the turn clear the disk. That
    /// rejection is the paper's mechanism: near the boundary only the
    /// controls that stay safe remain in the data.
    pub fn for_world(world: &World) -> Starts {
        let r = world.obstacle_radius;
        Starts {
            aimed_fraction: 0.6,
            ring: (
                r + 0.25 * world.min_turn_radius(),
                r + world.min_turn_radius(),
            ),
            aim_spread: 0.5,
            clearance: 0.1,
            obstacle_radius: r,
        }
    }
}

impl Starts {
    pub fn sample(&self, rng: &mut impl Rng) -> State {
        use std::f64::consts::PI;
        if rng.gen_bool(self.aimed_fraction) {
            let radius = rng.gen_range(self.ring.0..=self.ring.1);
            let angle = rng.gen_range(-PI..PI);
            let heading = angle + PI + rng.gen_range(-self.aim_spread..=self.aim_spread);
            return State::new(radius * angle.cos(), radius * angle.sin(), heading);
        }
        let keep_out = self.obstacle_radius + self.clearance;
        loop {
            let x = rng.gen_range(-ARENA_HALF_WIDTH..=ARENA_HALF_WIDTH);
            let y = rng.gen_range(-ARENA_HALF_WIDTH..=ARENA_HALF_WIDTH);
            if x.hypot(y) > keep_out {
                return State::new(x, y, rng.gen_range(-PI..PI));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{MIN_TURN_RADIUS, UNSAFE_RADIUS};
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    #[test]
    fn expert_turns_away_from_the_side_of_the_obstacle() {
        let e = Expert::default();
        // Heading +x from below the origin: the obstacle is to the left.
        assert_eq!(e.side(&State::new(-1.0, -0.2, 0.0)), Some(-1.0));
        assert_eq!(e.side(&State::new(-1.0, 0.2, 0.0)), Some(1.0));
        // Headed away, or passing wide, it stays out.
        assert_eq!(e.side(&State::new(-1.0, 0.0, std::f64::consts::PI)), None);
        assert_eq!(e.side(&State::new(-1.0, 0.85, 0.0)), None);
        // Beyond the look-ahead it stays out too.
        assert_eq!(e.side(&State::new(-1.45, -1.45, 0.785)), None);
    }

    #[test]
    fn expert_controls_are_nearly_the_full_rate() {
        let e = Expert::default();
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..200 {
            let side = e.side(&State::new(-1.0, -0.1, 0.0)).unwrap();
            let u = e.turn(side, &mut rng);
            assert!((-U_MAX..-U_MAX + 0.1).contains(&u), "{u}");
        }
    }

    #[test]
    fn the_expert_holds_its_turn_until_out_of_its_disk() {
        let mut rng = StdRng::seed_from_u64(4);
        let expert = Expert::default();
        let mut d = Demonstrator::new(expert);
        // Passing just below the obstacle: it lies to the left.
        let mut s = State::new(-0.7, -0.35, 0.0);
        let mut steps = 0;
        while s.distance_to_origin() < expert.hold_radius {
            let c = d.act(&s, &mut rng);
            assert!(c.expert && c.u < -U_MAX + 0.1, "{s:?}: {c:?}");
            s = s.step(c.u);
            assert!(!s.is_unsafe());
            steps += 1;
            assert!(steps < 100);
        }
        // Its ray cleared the margin long before it left the disk.
        assert!(steps > 3, "{steps}");
        assert!(expert.side(&s).is_none());
        assert!(!d.act(&s, &mut rng).expert);
    }

    #[test]
    fn random_steering_holds_then_redraws() {
        let mut rng = StdRng::seed_from_u64(2);
        let mut r = RandomSteering::default();
        let us: Vec<f64> = (0..600).map(|_| r.act(&mut rng)).collect();
        assert!(us.iter().all(|u| u.abs() <= U_MAX));
        let mut run = 1;
        let mut longest = 1;
        let mut changes = 0;
        for w in us.windows(2) {
            if w[0] == w[1] {
                run += 1;
                longest = longest.max(run);
            } else {
                run = 1;
                changes += 1;
            }
        }
        assert!(longest <= HOLD_MAX, "{longest}");
        // The mean hold is 3.5 steps.
        assert!((120..=230).contains(&changes), "{changes}");
    }

    #[test]
    fn the_paper_s_world_gives_the_paper_s_expert_and_starts() {
        let e = Expert::default();
        assert_eq!(
            (
                e.lookahead,
                e.margin,
                e.noise,
                e.hold_radius,
                e.obstacle_radius
            ),
            (1.0, 0.4, 0.02, UNSAFE_RADIUS + 0.4, UNSAFE_RADIUS)
        );
        let s = Starts::default();
        assert_eq!(
            s.ring,
            (UNSAFE_RADIUS + 0.2, UNSAFE_RADIUS + MIN_TURN_RADIUS)
        );
        let w = World::new(1.3, 0.55).unwrap();
        let e = Expert::for_world(&w);
        assert_eq!((e.lookahead, e.obstacle_radius), (1.3, 0.55));
        assert!((e.hold_radius - 0.95).abs() < 1e-12);
        // Passing 0.85 m wide of the centre clears the paper's margin but
        // not the larger disk's.
        let s = State::new(-1.0, 0.85, 0.0);
        assert_eq!(Expert::default().side(&s), None);
        assert_eq!(e.side(&s), Some(1.0));
        let starts = Starts::for_world(&w);
        assert!((starts.ring.0 - 0.81).abs() < 1e-12 && (starts.ring.1 - 1.59).abs() < 1e-12);
        // Slow, the ring shrinks with the turn but stays a ring.
        let slow = Starts::for_world(&World::new(0.2, 0.4).unwrap());
        assert!(0.4 < slow.ring.0 && slow.ring.0 < slow.ring.1, "{slow:?}");
    }

    #[test]
    fn starts_are_free_and_inside() {
        let mut rng = StdRng::seed_from_u64(3);
        let starts = Starts::default();
        for _ in 0..1000 {
            let s = starts.sample(&mut rng);
            assert!(s.in_arena() && s.distance_to_origin() > UNSAFE_RADIUS + 0.1 - 1e-12);
        }
    }
}
