//! A changed world and another reference policy: `--obstacle-radius`,
//! `--speed`, `--policy random` and `--single`, through the library and the
//! binary; the defaults stay the paper's.

use std::fs::File;
use std::path::Path;
use std::process::{Command, Output};

use ndarray::{Array1, Array2, Array4, Axis};
use ndarray_npy::NpzReader;
use oodtool_dubins::dataset::{Layout, DEFAULT_NEAR_RADIUS};
use oodtool_dubins::policy::Policy;
use oodtool_dubins::render::{RenderConfig, Renderer, OBSTACLE};
use oodtool_dubins::sim::{State, World, DT};
use oodtool_dubins::{write_dataset, GenerateConfig};

fn dubins(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dubins"))
        .args(args)
        .output()
        .unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn meta(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap()
}

struct All {
    image: Array4<u8>,
    episode: Array1<i64>,
    state: Array2<f32>,
    expert: Array1<i64>,
}

fn read_all(path: &Path) -> All {
    let mut npz = NpzReader::new(File::open(path).unwrap()).unwrap();
    let mut names = npz.names().unwrap();
    names.sort();
    assert_eq!(
        names,
        ["episode", "expert", "image", "near", "state", "t", "u"],
        "all.npz has train.npz's keys"
    );
    All {
        image: npz.by_name("image").unwrap(),
        episode: npz.by_name("episode").unwrap(),
        state: npz.by_name("state").unwrap(),
        expert: npz.by_name("expert").unwrap(),
    }
}

/// Pixels wholly covered by the obstacle's colour.
fn obstacle_pixels(frame: ndarray::ArrayView3<u8>) -> usize {
    frame
        .lanes(Axis(2))
        .into_iter()
        .filter(|p| p.as_slice().unwrap() == OBSTACLE)
        .count()
}

fn single(world: World, policy: Policy, episodes: usize, seed: u64) -> (tempfile::TempDir, All) {
    let dir = tempfile::tempdir().unwrap();
    let config = GenerateConfig {
        seed,
        episodes,
        policy,
        layout: Layout::Single,
        ..GenerateConfig::in_world(world)
    };
    write_dataset(dir.path(), &config).unwrap();
    let all = read_all(&dir.path().join("all.npz"));
    (dir, all)
}

#[test]
fn the_paper_s_world_is_the_default() {
    assert_eq!(
        GenerateConfig::in_world(World::default()),
        GenerateConfig::default()
    );
    assert_eq!(GenerateConfig::default().near_radius, DEFAULT_NEAR_RADIUS);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d");
    let o = dubins(&[
        "generate",
        "--out",
        out.to_str().unwrap(),
        "--seed",
        "2",
        "--episodes",
        "10",
        "--steps",
        "10",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let m = meta(&out);
    assert_eq!(m["physics"]["speed"], 1.0);
    assert_eq!(m["physics"]["unsafe_radius"], 0.4);
    assert_eq!(m["policy"], "demonstrator");
    assert_eq!(m["near_radius"], 0.8);
    assert_eq!(m["expert"]["lookahead"], 1.0);
    assert_eq!(m["split_fractions"], serde_json::json!([0.7, 0.15, 0.15]));
    assert!(m.get("cut_before_collision").is_none());
    for name in ["train.npz", "cal.npz", "test.npz"] {
        assert!(out.join(name).is_file(), "{name}");
    }
    assert!(!out.join("all.npz").exists());
}

#[test]
fn a_larger_radius_draws_a_larger_obstacle() {
    let paper = World::default();
    let big = World::new(1.0, 0.55).unwrap();
    // The renderer alone, the car far from the obstacle.
    let far = State::new(1.2, 1.2, 0.0);
    let small = Renderer::new(RenderConfig::default()).unwrap().render(&far);
    let large = Renderer::for_world(RenderConfig::default(), &big)
        .unwrap()
        .render(&far);
    let (a, b) = (obstacle_pixels(small.view()), obstacle_pixels(large.view()));
    // The areas go as the squared radii, 1.89 times; whole pixels lag a
    // little at the edges.
    assert!(a > 20 && b as f64 > 1.6 * a as f64, "{a} -> {b}");
    assert_eq!(
        Renderer::for_world(RenderConfig::default(), &paper)
            .unwrap()
            .render(&far),
        small
    );

    // The first image of an episode in the generated files.
    let (_d1, x) = single(paper, Policy::Demonstrator, 5, 7);
    let (_d2, y) = single(big, Policy::Demonstrator, 5, 7);
    let (a, b) = (
        obstacle_pixels(x.image.index_axis(Axis(0), 0)),
        obstacle_pixels(y.image.index_axis(Axis(0), 0)),
    );
    assert!(b as f64 > 1.6 * a as f64, "{a} -> {b}");
    // And no step of the larger world's demonstrations is inside its disk.
    for s in y.state.outer_iter() {
        let s = State::new(s[0].into(), s[1].into(), s[2].into());
        assert!(!big.is_unsafe(&s), "{s:?}");
    }
}

#[test]
fn a_higher_speed_moves_the_car_farther_per_step() {
    for speed in [1.0, 1.3, 2.0] {
        let world = World::new(speed, 0.4).unwrap();
        let (_dir, all) = single(world, Policy::Demonstrator, 8, 3);
        let mut steps = 0;
        for i in 1..all.episode.len() {
            if all.episode[i] != all.episode[i - 1] {
                continue;
            }
            let (p, q) = (all.state.row(i - 1), all.state.row(i));
            let d = f64::from(q[0] - p[0]).hypot(f64::from(q[1] - p[1]));
            assert!((d - speed * DT).abs() < 1e-5, "{speed}: {d}");
            steps += 1;
        }
        assert!(steps > 50, "{steps}");
    }
    let s = State::new(0.0, 1.0, 0.3);
    let fast = World::new(1.3, 0.4).unwrap().step(&s, 0.0);
    let slow = s.step(0.0);
    assert!((fast.x - s.x) / (slow.x - s.x) > 1.29);
}

#[test]
fn the_random_policy_has_no_expert_and_comes_nearer_the_obstacle() {
    let paper = World::default();
    let (_a, demo) = single(paper, Policy::Demonstrator, 200, 11);
    let (dir, random) = single(paper, Policy::Random, 200, 11);
    assert_eq!(random.expert.sum(), 0);
    assert!(demo.expert.sum() > 0);
    let distances = |a: &All| -> Vec<f64> {
        a.state
            .outer_iter()
            .map(|s| f64::from(s[0]).hypot(f64::from(s[1])))
            .collect()
    };
    let (d, r) = (distances(&demo), distances(&random));
    assert!(r.iter().all(|&r| r > 0.4), "a step inside the disk");
    // Steps within 0.2 m of the disk's edge: the expert turns away before
    // many demonstrations get there, the random steering drives on (22 %
    // of its steps against 12 % at this seed).
    let edge = |v: &[f64]| v.iter().filter(|&&x| x < 0.6).count() as f64 / v.len() as f64;
    let (de, re) = (edge(&d), edge(&r));
    assert!(re > 1.4 * de, "random {re} vs demonstrator {de}");
    let m = meta(dir.path());
    assert_eq!(m["policy"], "random");
    assert_eq!(m["discarded"]["collided"], 0);
    assert!(m["cut_before_collision"].as_u64().unwrap() > 0, "{m}");
    assert_eq!(m["split_fractions"], serde_json::json!([1.0]));
    assert_eq!(m["parts"][0]["file"], "all.npz");
    assert_eq!(m["parts"][0]["expert_fraction"], 0.0);
    // Every episode once, in id order.
    let ids: Vec<i64> = random.episode.iter().copied().collect();
    assert!(ids.windows(2).all(|w| w[0] <= w[1]));
    assert_eq!((ids[0], *ids.last().unwrap()), (0, 199));
}

#[test]
fn the_flags_reach_the_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d");
    let o = dubins(&[
        "generate",
        "--out",
        out.to_str().unwrap(),
        "--seed",
        "4",
        "--episodes",
        "12",
        "--obstacle-radius",
        "0.55",
        "--speed",
        "1.3",
        "--policy",
        "random",
        "--single",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    assert!(
        stdout.contains("all.npz") && stdout.contains("expert 0.0%"),
        "{stdout}"
    );
    assert!(stdout.contains("cut before a collision"), "{stdout}");
    let m = meta(&out);
    assert_eq!(m["physics"]["speed"], 1.3);
    assert_eq!(m["physics"]["unsafe_radius"], 0.55);
    assert_eq!(m["policy"], "random");
    assert_eq!(m["du_levels"], serde_json::json!([]));
    assert!((m["near_radius"].as_f64().unwrap() - 0.95).abs() < 1e-12);
    assert!((m["expert"]["lookahead"].as_f64().unwrap() - 1.3).abs() < 1e-12);
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let mut names = names;
    names.sort();
    assert_eq!(names, ["all.npz", "meta.json"]);
    assert_eq!(read_all(&out.join("all.npz")).expert.sum(), 0);

    let help = text(&dubins(&["generate", "--help"]).stdout);
    for option in [
        "--obstacle-radius",
        "--speed",
        "--policy",
        "--single",
        "all.npz",
    ] {
        assert!(help.contains(option), "--help does not mention {option}");
    }
}

#[test]
fn bad_worlds_and_policies_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("d");
    let out = out_dir.to_str().unwrap();
    for (extra, says) in [
        (vec!["--obstacle-radius", "1.2"], "obstacle radius 1.2"),
        (vec!["--obstacle-radius", "0.05"], "obstacle radius 0.05"),
        (vec!["--obstacle-radius", "nan"], "obstacle radius NaN"),
        (vec!["--obstacle-radius", "big"], "--obstacle-radius"),
        (vec!["--speed", "0"], "speed 0"),
        (vec!["--speed", "3.5"], "speed 3.5"),
        (vec!["--speed=-1"], "speed -1"),
        (vec!["--policy", "expert"], "--policy"),
        (vec!["--single", "--du-levels", "0.1"], "--single"),
        // The default near radius follows the obstacle; a given one must
        // lie beyond it.
        (
            vec!["--obstacle-radius", "0.9", "--near-radius", "0.8"],
            "near radius 0.8",
        ),
    ] {
        let mut args = vec!["generate", "--out", out, "--seed", "0", "--episodes", "5"];
        args.extend(&extra);
        let o = dubins(&args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?} should say {says}: {err}");
    }
    assert!(!out_dir.exists(), "a refused run created its folder");

    // The library refuses an expert fitted to another world.
    let config = GenerateConfig {
        world: World::new(1.0, 0.55).unwrap(),
        near_radius: 0.95,
        ..GenerateConfig::default()
    };
    let e = config.validate().unwrap_err();
    assert!(
        e.is_user_error() && e.to_string().contains("in_world"),
        "{e}"
    );
}
