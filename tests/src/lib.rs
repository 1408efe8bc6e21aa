//! Helpers for the workspace tests: where the built binary and plugins are,
//! the broken-on-purpose fixture plugins, and synthetic data files.
//!
//! The tests use what `cargo build --workspace` put in the target folder
//! (the `oodtool` binary and the plugin cdylibs beside it); the fixtures are
//! built on first use into `target/fixtures`.

pub mod heldout;
pub mod peak;
pub mod stats;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use ndarray::{Array1, Array2};
use ndarray_npy::NpzWriter;
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

/// The profile folder the running test binary was built into (`target/debug`).
pub fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let deps = exe.parent().expect("deps folder");
    deps.parent().expect("profile folder").to_owned()
}

pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_owned()
}

fn built(path: PathBuf) -> PathBuf {
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --workspace` (the README's test command does) before the tests",
        path.display()
    );
    path
}

pub fn oodtool_bin() -> PathBuf {
    built(profile_dir().join(format!("oodtool{}", std::env::consts::EXE_SUFFIX)))
}

/// A plugin cdylib of this workspace, e.g. `oodtool_knn`.
pub fn plugin_lib(crate_name: &str) -> PathBuf {
    let d = std::env::consts::DLL_PREFIX;
    let s = std::env::consts::DLL_SUFFIX;
    built(profile_dir().join(format!("{d}{crate_name}{s}")))
}

/// Builds the fixture plugins (once per test process) and returns their folder.
pub fn fixtures_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = workspace_root();
        let target = root.join("target").join("fixtures");
        // The odd builds are a workspace of their own (a second package named
        // oodtool-sdk, a panic = "abort" profile); both build into one folder.
        for manifest in [
            "tests/fixtures/Cargo.toml",
            "tests/fixtures/skewed/Cargo.toml",
            "tests/fixtures/without-layout/Cargo.toml",
        ] {
            let status = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
                .args(["build", "--quiet", "--manifest-path"])
                .arg(root.join(manifest))
                .arg("--target-dir")
                .arg(&target)
                .status()
                .expect("run cargo for the fixtures");
            assert!(
                status.success(),
                "building the fixture plugins of {manifest} failed"
            );
        }
        target.join("debug")
    })
}

pub fn fixture_lib(crate_name: &str) -> PathBuf {
    let d = std::env::consts::DLL_PREFIX;
    let s = std::env::consts::DLL_SUFFIX;
    fixtures_dir().join(format!("{d}{crate_name}{s}"))
}

/// Runs the oodtool binary in `cwd`, with only the given plugin folders
/// (besides the one beside the binary) and no user folder of the machine's.
pub fn oodtool(cwd: &Path, args: &[&str]) -> Output {
    Command::new(oodtool_bin())
        .current_dir(cwd)
        .args(args)
        .env_remove("OODTOOL_PLUGIN_PATH")
        .env("XDG_DATA_HOME", cwd.join(".no-user-plugins"))
        .output()
        .expect("run oodtool")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The plugins in `dirs` only: no environment, user or executable folders.
pub fn registry_in<P: AsRef<Path>>(dirs: &[P]) -> oodtool::Registry {
    oodtool::filter::PluginSearch::Dirs(dirs.iter().map(|d| d.as_ref().to_path_buf()).collect())
        .registry(false)
}

/// Latent transitions held in memory, row-major.
#[derive(Debug, Clone)]
pub struct Set {
    pub n: usize,
    pub dz: usize,
    pub du: usize,
    pub z: Vec<f32>,
    pub u: Vec<f32>,
    pub z_pred: Vec<f32>,
}

impl Set {
    /// `z ~ N(mean, I)`, `u ~ N(0, I)`, `z_pred = 0.9 z + 0.1 u_0`.
    pub fn gaussian(n: usize, dz: usize, du: usize, mean: f32, seed: u64) -> Set {
        let mut rng = StdRng::seed_from_u64(seed);
        let z: Vec<f32> = (0..n * dz)
            .map(|_| rng.sample::<f32, _>(StandardNormal) + mean)
            .collect();
        let u: Vec<f32> = (0..n * du)
            .map(|_| rng.sample::<f32, _>(StandardNormal))
            .collect();
        let z_pred = (0..n * dz)
            .map(|i| 0.9 * z[i] + 0.1 * u[(i / dz) * du])
            .collect();
        Set {
            n,
            dz,
            du,
            z,
            u,
            z_pred,
        }
    }

    /// The same states and controls with `z_pred` from the fixture
    /// bundle's dynamics, as an in-memory fit requires.
    pub fn with_successors(mut self, bundle: &str) -> Set {
        let mut b = oodtool::world_model::Bundle::open(
            &model_fixture(bundle),
            oodtool::world_model::BundleOptions::default(),
        )
        .expect("open the fixture bundle");
        let rows = 1 << 16;
        self.z_pred = self
            .z
            .chunks(rows * self.dz)
            .zip(self.u.chunks(rows * self.du))
            .flat_map(|(z, u)| {
                b.predict(z.len() / self.dz, z, u)
                    .expect("the dynamics run")
            })
            .collect();
        self
    }

    pub fn view(&self) -> oodtool_sdk::Transitions<'_> {
        oodtool_sdk::Transitions::new(self.n, self.dz, self.du, &self.z, &self.u, &self.z_pred)
            .unwrap()
    }

    pub fn write(&self, path: &Path) {
        self.write_with(path, &[]);
    }

    /// Writes the set plus an `episode` key (10 steps an episode) and extra
    /// integer arrays.
    pub fn write_with(&self, path: &Path, extra: &[(&str, Vec<i64>)]) {
        let mut npz = NpzWriter::new(std::fs::File::create(path).unwrap());
        npz.add_array(
            "z",
            &Array2::from_shape_vec((self.n, self.dz), self.z.clone()).unwrap(),
        )
        .unwrap();
        npz.add_array(
            "u",
            &Array2::from_shape_vec((self.n, self.du), self.u.clone()).unwrap(),
        )
        .unwrap();
        npz.add_array(
            "z_pred",
            &Array2::from_shape_vec((self.n, self.dz), self.z_pred.clone()).unwrap(),
        )
        .unwrap();
        npz.add_array(
            "episode",
            &Array1::from_iter((0..self.n as i64).map(|i| i / 10)),
        )
        .unwrap();
        for (key, values) in extra {
            npz.add_array(*key, &Array1::from(values.clone())).unwrap();
        }
        npz.finish().unwrap();
    }

    /// The rows `index`, in that order.
    pub fn rows(&self, index: &[usize]) -> Set {
        let pick = |v: &[f32], w: usize| {
            index
                .iter()
                .flat_map(|&i| v[i * w..(i + 1) * w].to_vec())
                .collect()
        };
        Set {
            n: index.len(),
            dz: self.dz,
            du: self.du,
            z: pick(&self.z, self.dz),
            u: pick(&self.u, self.du),
            z_pred: pick(&self.z_pred, self.dz),
        }
    }

    pub fn concat(&self, other: &Set) -> Set {
        let cat = |a: &[f32], b: &[f32]| a.iter().chain(b).copied().collect();
        Set {
            n: self.n + other.n,
            dz: self.dz,
            du: self.du,
            z: cat(&self.z, &other.z),
            u: cat(&self.u, &other.u),
            z_pred: cat(&self.z_pred, &other.z_pred),
        }
    }
}

/// Copies an `.npz` file without its `meta.*` entries, as a tool other
/// than `oodtool encode` would write it.
pub fn strip_meta(from: &Path, to: &Path) {
    let mut npz = oodtool::npz::Npz::open(from).unwrap();
    let mut w = NpzWriter::new(std::fs::File::create(to).unwrap());
    for key in npz.names().to_vec() {
        if !oodtool::npz::is_meta(&key) {
            npz.any(&key).unwrap().write(&mut w, &key).unwrap();
        }
    }
    w.finish().unwrap();
}

/// A committed world-model fixture under `models/fixtures`.
pub fn model_fixture(name: &str) -> PathBuf {
    workspace_root().join("models").join("fixtures").join(name)
}

/// The fixture's `obs.npz` encoded by the library (as `oodtool encode`
/// does), with each transition's episode.
pub fn encoded_fixture(name: &str) -> (Set, Vec<i64>) {
    let dir = model_fixture(name);
    let mut bundle =
        oodtool::world_model::Bundle::open(&dir, oodtool::world_model::BundleOptions::default())
            .expect("open the fixture bundle");
    let (enc, _) = oodtool::world_model::encode::encode_observations(
        &mut bundle,
        &dir.join("obs.npz"),
        &oodtool::NoReport,
    )
    .expect("encode the fixture's observations");
    let set = Set {
        n: enc.rows.len(),
        dz: bundle.dz(),
        du: bundle.du(),
        z: enc.z,
        u: enc.u,
        z_pred: enc.z_pred,
    };
    (set, enc.episode)
}

/// Splits a set by episode: every fourth episode to calibration, the rest to training.
pub fn split_by_episode(set: &Set, episode: &[i64]) -> (Set, Set) {
    let (cal, train): (Vec<usize>, Vec<usize>) = (0..set.n).partition(|&i| episode[i] % 4 == 0);
    (set.rows(&train), set.rows(&cal))
}

/// A filter fitted in memory on the fixture's encoded observations.
pub fn fitted_filter<P: AsRef<Path>>(
    bundle: &str,
    plugin: &str,
    config: &str,
    dirs: &[P],
    alphas: &[f64],
) -> oodtool::Filter {
    let (set, episode) = encoded_fixture(bundle);
    let (train, cal) = split_by_episode(&set, &episode);
    fitted_filter_on(bundle, plugin, config, dirs, alphas, &train, &cal)
}

pub fn fitted_filter_on<P: AsRef<Path>>(
    bundle: &str,
    plugin: &str,
    config: &str,
    dirs: &[P],
    alphas: &[f64],
    train: &Set,
    cal: &Set,
) -> oodtool::Filter {
    let registry = registry_in(dirs);
    let lib = registry.get(plugin).expect("plugin found");
    let model = oodtool::world_model::Bundle::open(
        &model_fixture(bundle),
        oodtool::world_model::BundleOptions::default(),
    )
    .expect("open the fixture bundle");
    let alphas: Vec<oodtool::Alpha> = alphas
        .iter()
        .map(|&a| oodtool::Alpha::new(a).unwrap())
        .collect();
    oodtool::Filter::fit(
        model,
        lib,
        oodtool::filter::FitSpec {
            config,
            seed: 0,
            train: train.view(),
            calibration: cal.view(),
            alphas: &alphas,
        },
        &oodtool::FilterOptions::with_plugin_dirs(dirs.iter().map(|d| d.as_ref().to_path_buf())),
    )
    .expect("fit the filter in memory")
}

/// The Python the benchmarks' references run in: `OODTOOL_PYTHON`, or the
/// environment `make bench` makes in `deps/pyenv`.
pub fn bench_python() -> String {
    std::env::var("OODTOOL_PYTHON").unwrap_or_else(|_| {
        workspace_root()
            .join("deps/pyenv/bin/python")
            .to_string_lossy()
            .into_owned()
    })
}

/// Runs `models/<script>` with `args` in [`bench_python`] and parses the
/// one JSON object it prints; `None`, with the reason on stderr, when the
/// reference cannot run.
pub fn python_reference(script: &str, args: &[String]) -> Option<serde_json::Value> {
    let python = bench_python();
    let out = Command::new(&python)
        .arg(workspace_root().join("models").join(script))
        .args(args)
        .output();
    match out {
        Ok(o) if o.status.success() => serde_json::from_slice(&o.stdout).ok(),
        Ok(o) => {
            eprintln!(
                "the Python reference {script} failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            None
        }
        Err(e) => {
            eprintln!(
                "no Python reference ({python}: {e}); run `make bench` or set OODTOOL_PYTHON"
            );
            None
        }
    }
}
