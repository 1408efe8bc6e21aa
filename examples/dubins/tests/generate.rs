//! The generated files: their layout, and the properties of the data the
//! paper's analysis needs.

use std::collections::BTreeSet;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ndarray::{Array1, Array2, Array3, Array4, Array5, Axis};
use ndarray_npy::NpzReader;
use oodtool_dubins::dataset::DEFAULT_DU_LEVELS;
use oodtool_dubins::render::{RenderConfig, Renderer};
use oodtool_dubins::sim::{State, ARENA_HALF_WIDTH, DT, SPEED, UNSAFE_RADIUS, U_MAX};
use oodtool_dubins::stats::{conditional_spread, coverage, Bins};
use oodtool_dubins::{write_dataset, GenerateConfig};

const PARTS: [&str; 3] = ["train", "cal", "test"];

/// The default data set, seed 0, generated once for all tests.
fn default_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        write_dataset(dir.path(), &GenerateConfig::default()).unwrap();
        dir
    })
    .path()
}

struct Part {
    image: Array4<u8>,
    u: Array2<f32>,
    episode: Array1<i64>,
    t: Array1<i64>,
    state: Array2<f32>,
    expert: Array1<i64>,
    near: Array1<i64>,
}

fn open(path: &Path) -> NpzReader<File> {
    NpzReader::new(File::open(path).unwrap()).unwrap()
}

/// Reading with the element type and rank the contract names fails on any
/// other dtype or rank.
fn read(path: &Path) -> Part {
    let mut npz = open(path);
    Part {
        image: npz.by_name("image").unwrap(),
        u: npz.by_name("u").unwrap(),
        episode: npz.by_name("episode").unwrap(),
        t: npz.by_name("t").unwrap(),
        state: npz.by_name("state").unwrap(),
        expert: npz.by_name("expert").unwrap(),
        near: npz.by_name("near").unwrap(),
    }
}

fn part(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.npz"))
}

fn states(p: &Part) -> Vec<State> {
    p.state
        .outer_iter()
        .map(|s| State::new(s[0].into(), s[1].into(), s[2].into()))
        .collect()
}

#[test]
fn keys_dtypes_and_shapes() {
    let dir = default_dir();
    let mut total = 0;
    for name in PARTS {
        let path = part(dir, name);
        let mut keys = open(&path).names().unwrap();
        keys.sort();
        let mut expected = vec!["episode", "expert", "image", "near", "state", "t", "u"];
        if name == "test" {
            expected.extend([
                "du_levels",
                "image_next",
                "image_next_perturbed",
                "u_perturbed",
            ]);
        }
        expected.sort();
        assert_eq!(keys, expected, "{name}");

        let p = read(&path);
        let n = p.u.nrows();
        total += n;
        assert_eq!(p.image.shape(), &[n, 32, 32, 3]);
        assert_eq!(p.u.shape(), &[n, 1]);
        assert_eq!(p.state.shape(), &[n, 3]);
        for a in [&p.episode, &p.t, &p.expert, &p.near] {
            assert_eq!(a.len(), n);
        }
        assert!(p.expert.iter().chain(&p.near).all(|&f| f == 0 || f == 1));
        if name == "train" {
            assert!((15_000..=25_000).contains(&n), "{n} training steps");
        }
    }
    let mut npz = open(&part(dir, "test"));
    let n = read(&part(dir, "test")).u.nrows();
    let levels: Array1<f32> = npz.by_name("du_levels").unwrap();
    let expected: Vec<f32> = DEFAULT_DU_LEVELS.iter().map(|&d| d as f32).collect();
    assert_eq!(levels.to_vec(), expected);
    let p = levels.len();
    let u_perturbed: Array3<f32> = npz.by_name("u_perturbed").unwrap();
    assert_eq!(u_perturbed.shape(), &[n, p, 1]);
    let next: Array4<u8> = npz.by_name("image_next").unwrap();
    assert_eq!(next.shape(), &[n, 32, 32, 3]);
    let perturbed: Array5<u8> = npz.by_name("image_next_perturbed").unwrap();
    assert_eq!(perturbed.shape(), &[n, p, 32, 32, 3]);
    eprintln!("{total} steps in all");
}

#[test]
fn episodes_are_consecutive_and_split_disjointly() {
    let dir = default_dir();
    let mut seen = BTreeSet::new();
    let mut counts = Vec::new();
    for name in PARTS {
        let p = read(&part(dir, name));
        let mut ids = BTreeSet::new();
        for i in 0..p.u.nrows() {
            let first = i == 0 || p.episode[i] != p.episode[i - 1];
            if first {
                assert!(
                    ids.insert(p.episode[i]),
                    "{name}: episode {} split up",
                    p.episode[i]
                );
                assert_eq!(p.t[i], 0);
            } else {
                assert_eq!(p.t[i], p.t[i - 1] + 1);
            }
        }
        for id in &ids {
            assert!(seen.insert(*id), "episode {id} in two parts");
        }
        counts.push(ids.len());
    }
    assert_eq!(counts, [630, 135, 135]);
    assert_eq!(seen, (0..900).collect());
}

#[test]
fn the_data_is_collision_free_and_follows_the_dynamics() {
    let dir = default_dir();
    let mut min_length = usize::MAX;
    for name in PARTS {
        let p = read(&part(dir, name));
        let s = states(&p);
        let mut length = 0;
        for i in 0..s.len() {
            assert!(
                s[i].distance_to_origin() > UNSAFE_RADIUS,
                "{name} row {i}: {:?}",
                s[i]
            );
            assert!(s[i].in_arena(), "{name} row {i}: {:?}", s[i]);
            let u = f64::from(p.u[[i, 0]]);
            assert!(u.abs() <= U_MAX + 1e-6);
            assert_eq!(
                p.near[i] == 1,
                s[i].distance_to_origin() <= 0.8,
                "{name} row {i}"
            );
            if p.expert[i] == 1 {
                assert!(u.abs() > U_MAX - 0.15, "{name} row {i}: expert u {u}");
            }
            length += 1;
            let last = i + 1 == s.len() || p.episode[i + 1] != p.episode[i];
            if last {
                min_length = min_length.min(length);
                length = 0;
                continue;
            }
            let next = s[i].step(u);
            let stored = s[i + 1];
            let turn = (stored.theta - next.theta).rem_euclid(std::f64::consts::TAU);
            assert!(
                (next.x - stored.x).abs() < 1e-5
                    && (next.y - stored.y).abs() < 1e-5
                    && turn.min(std::f64::consts::TAU - turn) < 1e-5,
                "{name} row {i}: {:?} then {u} gives {next:?}, stored {stored:?}",
                s[i]
            );
        }
    }
    assert!(min_length >= 5, "an episode of {min_length} steps");
}

#[test]
fn next_observations_and_perturbations_match() {
    let path = part(default_dir(), "test");
    let p = read(&path);
    let mut npz = open(&path);
    let levels: Array1<f32> = npz.by_name("du_levels").unwrap();
    let u_perturbed: Array3<f32> = npz.by_name("u_perturbed").unwrap();
    let next: Array4<u8> = npz.by_name("image_next").unwrap();
    let perturbed: Array5<u8> = npz.by_name("image_next_perturbed").unwrap();
    let n = p.u.nrows();
    let renderer = Renderer::new(RenderConfig::default()).unwrap();
    let mut unchanged = vec![0usize; levels.len()];
    for i in 0..n {
        if i + 1 < n && p.episode[i + 1] == p.episode[i] {
            assert_eq!(
                next.index_axis(Axis(0), i),
                p.image.index_axis(Axis(0), i + 1)
            );
        } else {
            // The last step's successor is rendered too; it shows the car.
            assert_ne!(
                next.index_axis(Axis(0), i),
                renderer.render(&State::new(9.0, 9.0, 0.0))
            );
        }
        let u = p.u[[i, 0]];
        for (k, &d) in levels.iter().enumerate() {
            let v = u_perturbed[[i, k, 0]];
            assert!(v.abs() <= U_MAX as f32 + 1e-6, "row {i}: {v}");
            assert!(
                ((v - u).abs() - d).abs() < 1e-5,
                "row {i}: {u} perturbed by {d} is {v}"
            );
            if u + d <= U_MAX as f32 {
                assert!(v > u, "row {i}: {u} + {d} is admissible, got {v}");
            }
            let a = perturbed.index_axis(Axis(0), i);
            unchanged[k] += usize::from(a.index_axis(Axis(0), k) == next.index_axis(Axis(0), i));
        }
    }
    let shares: Vec<String> = levels
        .iter()
        .zip(&unchanged)
        .map(|(d, c)| format!("{d}: {:.1}%", 100.0 * *c as f64 / n as f64))
        .collect();
    eprintln!(
        "next frame unchanged by the perturbation: {}",
        shares.join(", ")
    );
    for (d, c) in levels.iter().zip(&unchanged) {
        if *d >= 0.25 {
            assert!(
                *c * 50 <= n,
                "du {d}: {c} of {n} perturbed frames unchanged"
            );
        }
    }
}

/// The paper's Figure 2: denser coverage and less control diversity near
/// the obstacle.
#[test]
fn near_the_obstacle_coverage_is_dense_and_controls_are_nearly_determined() {
    let dir = default_dir();
    let (mut s, mut u) = (Vec::new(), Vec::new());
    let mut expert = 0;
    for name in PARTS {
        let p = read(&part(dir, name));
        s.extend(states(&p));
        u.extend(p.u.iter().map(|&v| f64::from(v)));
        expert += p.expert.sum();
    }
    let near = |x: &State| x.distance_to_origin() <= 0.8;
    let bins = Bins::default();
    let spread_near = conditional_spread(&s, &u, bins, near);
    let spread_far = conditional_spread(&s, &u, bins, |x| !near(x));
    let c = coverage(&s, 0.8);
    eprintln!(
        "{} steps, expert {:.1}%; control spread per cell near {:.3} rad/s ({} steps), far {:.3} ({} steps); \
         steps per m^2 near {:.3}, far {:.3} (x{:.2}), near share {:.1}%",
        s.len(),
        100.0 * expert as f64 / s.len() as f64,
        spread_near.std,
        spread_near.samples,
        spread_far.std,
        spread_far.samples,
        c.near_density,
        c.far_density,
        c.near_density / c.far_density,
        100.0 * c.near_fraction
    );
    assert!(
        spread_near.std < 0.5 * spread_far.std,
        "near {spread_near:?} far {spread_far:?}"
    );
    assert!(spread_near.samples > 3000 && spread_far.samples > 3000);
    assert!(c.near_density > 1.4 * c.far_density, "{c:?}");
}

fn read_all(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let again = tempfile::tempdir().unwrap();
    write_dataset(again.path(), &GenerateConfig::default()).unwrap();
    let (a, b) = (read_all(default_dir()), read_all(again.path()));
    let names: Vec<&str> = a.iter().map(|f| f.0.as_str()).collect();
    assert_eq!(names, ["cal.npz", "meta.json", "test.npz", "train.npz"]);
    assert!(a == b, "two runs with seed 0 differ");

    let small = |seed| GenerateConfig {
        seed,
        episodes: 40,
        ..GenerateConfig::default()
    };
    let (x, y) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    write_dataset(x.path(), &small(1)).unwrap();
    write_dataset(y.path(), &small(2)).unwrap();
    for ((name, a), (_, b)) in read_all(x.path()).iter().zip(&read_all(y.path())) {
        assert_ne!(a, b, "{name} is the same for seeds 1 and 2");
    }
}

#[test]
fn a_failure_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("cal.npz")).unwrap();
    let small = GenerateConfig {
        episodes: 10,
        ..GenerateConfig::default()
    };
    let e = write_dataset(dir.path(), &small).unwrap_err();
    assert!(
        e.is_user_error() && e.to_string().contains("cal.npz"),
        "{e}"
    );
    let left: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, ["cal.npz"], "no other file, finished or not");

    // A rerun over an earlier data set replaces every file.
    std::fs::remove_dir(dir.path().join("cal.npz")).unwrap();
    write_dataset(dir.path(), &small).unwrap();
    let first = read_all(dir.path());
    write_dataset(dir.path(), &GenerateConfig { seed: 5, ..small }).unwrap();
    let second = read_all(dir.path());
    assert_eq!(first.len(), 4);
    assert_eq!(second.len(), 4);
    assert!(first.iter().zip(&second).all(|(a, b)| a.1 != b.1));
}

#[test]
fn arena_constants_are_the_papers() {
    assert_eq!(
        (SPEED, DT, U_MAX, UNSAFE_RADIUS, ARENA_HALF_WIDTH),
        (1.0, 0.05, 1.25, 0.4, 1.5)
    );
}
