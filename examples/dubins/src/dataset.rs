//! Episodes of the demonstrator, kept only when collision-free, and their
//! split by episode into training, calibration and test parts; or episodes
//! of the random steering alone, cut before a collision, and in any world
//! ([`GenerateConfig::in_world`]).

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;

use crate::policy::{Control, Demonstrator, Expert, Policy, RandomSteering, Starts};
use crate::render::{self, RenderConfig};
use crate::sim::{State, World, U_MAX};
use crate::{Error, Result};

/// Episodes shorter than this (a start facing the arena edge) are redrawn:
/// they teach a sequence model little and skew the coverage to the edges.
pub const MIN_EPISODE_STEPS: usize = 5;
/// Draws allowed for one kept episode before giving up.
pub const MAX_DRAWS: usize = 10_000;

/// About 19k training steps at the default 64 steps: episodes average ~30
/// steps, most ending at the arena edge.
pub const DEFAULT_EPISODES: usize = 900;
pub const DEFAULT_STEPS: usize = 64;
/// Within 0.4 m of the unsafe disk's edge.
pub const DEFAULT_NEAR_RADIUS: f64 = 0.8;
/// [`GenerateConfig::in_world`]'s `near` disk reaches this far beyond the
/// obstacle's edge, m: [`DEFAULT_NEAR_RADIUS`] in the paper's world.
pub const NEAR_MARGIN: f64 = 0.4;
pub const DEFAULT_DU_LEVELS: [f64; 5] = [0.05, 0.1, 0.25, 0.5, 1.0];

pub const SPLIT_NAMES: [&str; 3] = ["train", "cal", "test"];
pub const SPLIT_FRACTIONS: [f64; 3] = [0.7, 0.15, 0.15];
/// The one part of [`Layout::Single`].
pub const SINGLE_NAME: &str = "all";

/// Which files a data set is written as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Layout {
    /// `train.npz`, `cal.npz` and `test.npz`, split by episode
    /// ([`SPLIT_FRACTIONS`]); `test.npz` adds the control perturbations.
    #[default]
    Split,
    /// `all.npz`: every episode in id order, the keys of `train.npz` (no
    /// perturbations); a deployment log.
    Single,
}

/// Everything that determines a data set; the same value gives the same
/// bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateConfig {
    pub seed: u64,
    /// Kept episodes, over all three parts.
    pub episodes: usize,
    /// Largest number of steps (rows) of an episode.
    pub steps: usize,
    pub render: RenderConfig,
    /// The `near` flag marks steps within this distance of the origin, m.
    pub near_radius: f64,
    /// Control perturbations of the test part, rad/s.
    pub du_levels: Vec<f64>,
    /// The expert and the starts must be fitted to `world`, as
    /// [`GenerateConfig::in_world`] fits them.
    pub expert: Expert,
    pub starts: Starts,
    /// The car's speed and the obstacle's radius.
    pub world: World,
    pub policy: Policy,
    pub layout: Layout,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        GenerateConfig {
            seed: 0,
            episodes: DEFAULT_EPISODES,
            steps: DEFAULT_STEPS,
            render: RenderConfig::default(),
            near_radius: DEFAULT_NEAR_RADIUS,
            du_levels: DEFAULT_DU_LEVELS.to_vec(),
            expert: Expert::default(),
            starts: Starts::default(),
            world: World::default(),
            policy: Policy::default(),
            layout: Layout::default(),
        }
    }
}

impl GenerateConfig {
    /// The defaults in `world`: its expert and starts, and the `near` disk
    /// [`NEAR_MARGIN`] beyond its obstacle's edge. `in_world(World::default())`
    /// is `GenerateConfig::default()`.
    pub fn in_world(world: World) -> GenerateConfig {
        GenerateConfig {
            near_radius: world.obstacle_radius + NEAR_MARGIN,
            expert: Expert::for_world(&world),
            starts: Starts::for_world(&world),
            world,
            ..GenerateConfig::default()
        }
    }

    pub fn validate(&self) -> Result<()> {
        self.render.validate()?;
        self.world.validate()?;
        let radius = self.world.obstacle_radius;
        if !(SPLIT_NAMES.len()..=1_000_000).contains(&self.episodes) {
            return Err(Error::config(format!(
                "{} episodes: give 3 to 1000000, at least one for each of train, cal and test",
                self.episodes
            )));
        }
        if !(MIN_EPISODE_STEPS..=100_000).contains(&self.steps) {
            return Err(Error::config(format!(
                "{} steps per episode: give {MIN_EPISODE_STEPS} to 100000",
                self.steps
            )));
        }
        if !(self.near_radius.is_finite() && self.near_radius > radius) {
            return Err(Error::config(format!(
                "near radius {}: give a distance in metres beyond the unsafe disk's radius {radius}",
                self.near_radius
            )));
        }
        if self.du_levels.is_empty() {
            return Err(Error::config("give at least one control perturbation"));
        }
        // Up to U_MAX, u + d or u - d is always admissible.
        if let Some(d) = self
            .du_levels
            .iter()
            .find(|d| !(d.is_finite() && **d > 0.0 && **d <= U_MAX))
        {
            return Err(Error::config(format!(
                "control perturbation {d}: give values in (0, {U_MAX}] rad/s"
            )));
        }
        let e = &self.expert;
        if !(e.lookahead > 0.0
            && e.margin >= 0.0
            && e.hold_radius >= 0.0
            && (0.0..1.0).contains(&e.noise))
        {
            return Err(Error::config(format!(
                "expert settings out of range: {e:?}"
            )));
        }
        let s = &self.starts;
        if e.obstacle_radius != radius || s.obstacle_radius != radius {
            return Err(Error::config(format!(
                "the expert's ({}) or the starts' ({}) obstacle radius is not the world's {radius}: \
                 fit them with GenerateConfig::in_world",
                e.obstacle_radius, s.obstacle_radius
            )));
        }
        if !((0.0..=1.0).contains(&s.aimed_fraction)
            && radius < s.ring.0
            && s.ring.0 <= s.ring.1
            && s.aim_spread >= 0.0
            && s.clearance >= 0.0)
        {
            return Err(Error::config(format!("start settings out of range: {s:?}")));
        }
        Ok(())
    }
}

/// One kept episode: `states` has one more entry than `controls`, its last
/// state is the successor of the last step, so every step has a next
/// observation.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub id: usize,
    pub states: Vec<State>,
    pub controls: Vec<f64>,
    pub expert: Vec<bool>,
}

impl Episode {
    /// Steps, i.e. rows in the data set.
    pub fn len(&self) -> usize {
        self.controls.len()
    }

    pub fn is_empty(&self) -> bool {
        self.controls.is_empty()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Kept,
    /// The next state would have been inside the unsafe disk.
    Collided,
    TooShort,
    /// Kept, ended before the step that would have entered the unsafe disk
    /// ([`Policy::Random`] only).
    Cut,
}

/// Runs the demonstrator from `start` for at most `steps` steps in the
/// paper's world: [`simulate_in`] with the default [`World`] and
/// [`Policy::Demonstrator`].
pub fn simulate(
    id: usize,
    start: State,
    steps: usize,
    expert: Expert,
    rng: &mut StdRng,
) -> (Outcome, Episode) {
    simulate_in(
        &World::default(),
        Policy::Demonstrator,
        expert,
        id,
        start,
        steps,
        rng,
    )
}

/// Runs `policy` from `start` in `world` for at most `steps` steps. It
/// stops before the car would leave the arena, counting the whole drawn car
/// (see [`render::in_view`]), so that every observation shows its heading.
///
/// The demonstrator's episode that would enter the unsafe disk is rejected
/// whole rather than cut ([`Outcome::Collided`]), because its last steps are
/// exactly the unsafe demonstrations the data must not contain. The random
/// policy's is cut instead ([`Outcome::Cut`]): it ends, as at the arena's
/// edge, with the last step whose successor is still outside the disk, so
/// every recorded transition is safe and the data keep the policy's own
/// approach to the obstacle. `expert` is used by the demonstrator only.
pub fn simulate_in(
    world: &World,
    policy: Policy,
    expert: Expert,
    id: usize,
    start: State,
    steps: usize,
    rng: &mut StdRng,
) -> (Outcome, Episode) {
    let mut demonstrator = Demonstrator::new(expert);
    let mut random = RandomSteering::default();
    let mut cut = false;
    let mut episode = Episode {
        id,
        states: vec![start],
        controls: Vec::with_capacity(steps),
        expert: Vec::with_capacity(steps),
    };
    if !render::in_view(&start) {
        return (Outcome::TooShort, episode);
    }
    let mut s = start;
    for _ in 0..steps {
        let c = match policy {
            Policy::Demonstrator => demonstrator.act(&s, rng),
            Policy::Random => Control {
                u: random.act(rng),
                expert: false,
            },
        };
        let next = world.step(&s, c.u);
        if world.is_unsafe(&next) {
            if policy == Policy::Random {
                cut = true;
                break;
            }
            return (Outcome::Collided, episode);
        }
        if !render::in_view(&next) {
            break;
        }
        episode.controls.push(c.u);
        episode.expert.push(c.expert);
        episode.states.push(next);
        s = next;
    }
    let outcome = if episode.len() < MIN_EPISODE_STEPS {
        Outcome::TooShort
    } else if cut {
        Outcome::Cut
    } else {
        Outcome::Kept
    };
    (outcome, episode)
}

/// The kept episodes, ids `0..episodes` in order, and how many draws were
/// thrown away on the way.
#[derive(Debug, Clone)]
pub struct Episodes {
    pub episodes: Vec<Episode>,
    pub collided: usize,
    pub too_short: usize,
    /// Kept episodes that end before a collision ([`Policy::Random`]).
    pub cut: usize,
}

pub fn generate_episodes(config: &GenerateConfig) -> Result<Episodes> {
    config.validate()?;
    let mut rng = StdRng::seed_from_u64(config.seed);
    let mut out = Episodes {
        episodes: Vec::with_capacity(config.episodes),
        collided: 0,
        too_short: 0,
        cut: 0,
    };
    for id in 0..config.episodes {
        let mut kept = None;
        for _ in 0..MAX_DRAWS {
            let start = config.starts.sample(&mut rng);
            let drawn = simulate_in(
                &config.world,
                config.policy,
                config.expert,
                id,
                start,
                config.steps,
                &mut rng,
            );
            match drawn {
                (Outcome::Kept, e) => {
                    kept = Some(e);
                    break;
                }
                (Outcome::Cut, e) => {
                    out.cut += 1;
                    kept = Some(e);
                    break;
                }
                (Outcome::Collided, _) => out.collided += 1,
                (Outcome::TooShort, _) => out.too_short += 1,
            }
        }
        out.episodes.push(kept.ok_or(Error::NoEpisode {
            attempts: MAX_DRAWS,
            min_steps: MIN_EPISODE_STEPS,
        })?);
    }
    Ok(out)
}

/// Episode ids of train, cal and test, each sorted. The shuffle has its own
/// stream, so changing how episodes are drawn never moves an id to another
/// part by itself.
pub fn split_episodes(episodes: usize, seed: u64) -> [Vec<usize>; 3] {
    let mut ids: Vec<usize> = (0..episodes).collect();
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5851_f42d_4c95_7f2d);
    ids.shuffle(&mut rng);
    let share = |f: f64| ((episodes as f64 * f).round() as usize).max(1);
    let cal = share(SPLIT_FRACTIONS[1]);
    let test = share(SPLIT_FRACTIONS[2]);
    let train = episodes.saturating_sub(cal + test);
    let mut parts = [
        ids[..train].to_vec(),
        ids[train..train + cal].to_vec(),
        ids[train + cal..].to_vec(),
    ];
    for p in &mut parts {
        p.sort_unstable();
    }
    parts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_cover_every_episode_once() {
        for n in [3, 4, 10, 97, 1000] {
            let parts = split_episodes(n, 7);
            let mut all: Vec<usize> = parts.iter().flatten().copied().collect();
            all.sort_unstable();
            assert_eq!(all, (0..n).collect::<Vec<_>>());
            assert!(parts.iter().all(|p| !p.is_empty()), "{n}: {parts:?}");
        }
        let parts = split_episodes(1000, 7);
        assert_eq!(parts.each_ref().map(|p| p.len()), [700, 150, 150]);
        assert_ne!(split_episodes(1000, 8), parts);
    }

    #[test]
    fn kept_episodes_stay_clear_and_in_view() {
        let config = GenerateConfig {
            episodes: 200,
            ..GenerateConfig::default()
        };
        let drawn = generate_episodes(&config).unwrap();
        assert_eq!(drawn.episodes.len(), 200);
        for (i, e) in drawn.episodes.iter().enumerate() {
            assert_eq!(e.id, i);
            assert!((MIN_EPISODE_STEPS..=config.steps).contains(&e.len()));
            assert_eq!(e.states.len(), e.len() + 1);
            for (t, s) in e.states.iter().enumerate() {
                assert!(!s.is_unsafe() && render::in_view(s), "{i} {t}: {s:?}");
                if t > 0 {
                    assert_eq!(*s, e.states[t - 1].step(e.controls[t - 1]));
                }
            }
        }
    }

    #[test]
    fn a_collision_rejects_the_episode() {
        let mut rng = StdRng::seed_from_u64(0);
        // Too close and head-on: no turn can clear the disk.
        let start = State::new(-0.6, 0.0, 0.0);
        let (outcome, _) = simulate(0, start, 64, Expert::default(), &mut rng);
        assert_eq!(outcome, Outcome::Collided);
    }

    #[test]
    fn bad_settings_are_refused() {
        let ok = GenerateConfig::default();
        assert!(ok.validate().is_ok());
        for bad in [
            GenerateConfig {
                episodes: 2,
                ..ok.clone()
            },
            GenerateConfig {
                steps: 2,
                ..ok.clone()
            },
            GenerateConfig {
                near_radius: 0.3,
                ..ok.clone()
            },
            GenerateConfig {
                near_radius: f64::NAN,
                ..ok.clone()
            },
            GenerateConfig {
                du_levels: vec![0.1, 2.0],
                ..ok.clone()
            },
            GenerateConfig {
                du_levels: vec![],
                ..ok.clone()
            },
        ] {
            let e = bad.validate().unwrap_err();
            assert!(e.is_user_error(), "{e}");
        }
    }
}
