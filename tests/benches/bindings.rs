//! What the C and Python bindings add to a filter call, beside the Rust
//! API in the same run.
//!
//! - Overhead: one `filter` step (K = 16 uniform candidates) on the tiny mlp
//!   fixture bundle with a constant-score plugin, so that nothing else is in
//!   the way; the C and Python medians minus the Rust median, with bootstrap
//!   intervals.
//! - The K = 64 step of each built-in surrogate (kNN, fm, the ensemble, with
//!   their defaults, fitted on the fixture's encoded observations): C / Rust
//!   and Python / Rust medians.
//!
//! Run with `make bench` (release plugins and C library, the Python package
//! in target/pyvenv), or `cargo bench -p oodtool-tests --bench bindings`
//! after `cargo build --release -p oodtool-capi -p oodtool-knn -p
//! oodtool-fm -p oodtool-ensemble` and `make python-package`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use oodtool::filter::{Candidates, Filter, FilterOptions};
use oodtool::fit::{calibrate, fit, CalibrateOptions, FitRequest};
use oodtool::source::Loader;
use oodtool::world_model::{encode::encode_file, Bundle, BundleOptions};
use oodtool::{Alpha, NoReport};
use oodtool_tests::stats::{interval, quantile};
use oodtool_tests::{fixtures_dir, model_fixture, registry_in, workspace_root};

/// Rounds per language and case.
const ROUNDS: usize = 5;

fn join(v: &[f32]) -> String {
    v.iter()
        .map(|x| format!("{x:e}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// Per-call seconds printed one per line (nanoseconds) by a program.
fn times(mut cmd: Command) -> Option<Vec<f64>> {
    let out = cmd.output().ok()?;
    if !out.status.success() {
        eprintln!("{:?}: {}", cmd, String::from_utf8_lossy(&out.stderr));
        return None;
    }
    Some(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| l.trim().parse::<f64>().ok())
            .map(|ns| ns * 1e-9)
            .collect(),
    )
}

/// One measured configuration.
struct Case<'a> {
    bundle: &'a Path,
    detector: &'a Path,
    plugins: &'a Path,
    z: &'a [f32],
    u: &'a [f32],
    k: usize,
    calls: usize,
}

fn rust_times(case: &Case<'_>) -> Vec<f64> {
    let Case {
        bundle,
        detector,
        plugins,
        z,
        u,
        k,
        calls,
    } = *case;
    let f = Filter::open(
        bundle,
        detector,
        &FilterOptions::with_plugin_dirs([plugins]),
    )
    .unwrap();
    let alpha = Alpha::new(0.1).unwrap();
    let mut out = Vec::with_capacity(calls);
    for c in 0..calls + 100 {
        let cands = Candidates::Uniform { k, seed: c as u64 };
        let t0 = Instant::now();
        std::hint::black_box(f.filter(z, u, &cands, alpha).unwrap());
        if c >= 100 {
            out.push(t0.elapsed().as_secs_f64());
        }
    }
    out
}

struct Languages {
    c: PathBuf,
    python: Option<PathBuf>,
}

impl Languages {
    fn run(&self, mut cmd: Command, case: &Case<'_>) -> Option<Vec<f64>> {
        cmd.arg(case.bundle)
            .arg(case.detector)
            .arg(case.plugins)
            .args([
                join(case.z),
                join(case.u),
                case.k.to_string(),
                case.calls.to_string(),
            ]);
        times(cmd)
    }

    fn c(&self) -> Command {
        Command::new(&self.c)
    }

    fn python(&self) -> Option<Command> {
        self.python.as_ref().map(|p| {
            let mut c = Command::new(p);
            c.arg(workspace_root().join("tests/benches/bindings.py"));
            c
        })
    }
}

fn compile_c(dir: &Path) -> PathBuf {
    let lib = workspace_root().join("target/release");
    assert!(
        lib.join("liboodtool_c.so").exists(),
        "build the C library: cargo build --release -p oodtool-capi"
    );
    let exe = dir.join("bindings_c");
    let o = Command::new("cc")
        .args(["-std=c11", "-O2", "-o"])
        .arg(&exe)
        .arg(workspace_root().join("tests/benches/bindings.c"))
        .arg(format!(
            "-I{}",
            workspace_root().join("host/capi/include").display()
        ))
        .arg(format!("-L{}", lib.display()))
        .arg("-loodtool_c")
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    exe
}

fn main() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let release = workspace_root().join("target/release");
    let langs = Languages {
        c: compile_c(d),
        python: Some(workspace_root().join("target/pyvenv/bin/python")).filter(|p| p.exists()),
    };
    if langs.python.is_none() {
        eprintln!("no target/pyvenv (make python-package): the Python rows are left out");
    }
    let bundle_dir = model_fixture("mlp");
    let mut bundle = Bundle::open(&bundle_dir, BundleOptions::default()).unwrap();
    let all = d.join("all.npz");
    encode_file(
        &mut bundle,
        &bundle_dir.join("obs.npz"),
        &all,
        None,
        &NoReport,
    )
    .unwrap();
    oodtool::split::split_by_episode(
        &all,
        &[0.6, 0.4],
        &["train".into(), "cal".into()],
        0,
        d.join("d").to_str().unwrap(),
    )
    .unwrap();
    let set = oodtool::TransitionSet::load(&d.join("d_cal.npz")).unwrap();
    let (z, u) = (set.z[..set.dz].to_vec(), set.u[..set.du].to_vec());

    let detector = |name: &str, plugins: &Path, config: &[(&str, serde_json::Value)]| -> PathBuf {
        let out = d.join(format!("det-{name}"));
        let registry = registry_in(&[plugins]);
        let req = FitRequest {
            surrogate: name.into(),
            train: d.join("d_train.npz"),
            out: out.clone(),
            config: config
                .iter()
                .map(|(k, v)| (k.to_string(), v.clone()))
                .collect(),
            seed: 0,
            force: true,
            model: None,
        };
        fit(&req, &registry, &NoReport).unwrap();
        let alpha = Alpha::new(0.1).unwrap();
        calibrate(
            &out,
            &d.join("d_cal.npz"),
            &[alpha],
            CalibrateOptions::default(),
            &mut Loader::latent(),
            &registry,
            &NoReport,
        )
        .unwrap();
        out
    };

    println!("bindings: the mlp fixture bundle (Dz = 8, Du = 2), one thread, release C library and plugins; {ROUNDS} rounds alternating Rust, C, Python");
    // Each language runs in rounds, in turn, so that all see the same drift
    // in machine speed; a round's process starts fresh.
    let measure = |detector: &Path, plugins: &Path, k: usize, calls: usize| {
        let case = Case {
            bundle: &bundle_dir,
            detector,
            plugins,
            z: &z,
            u: &u,
            k,
            calls,
        };
        let (mut rust, mut c, mut py) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..ROUNDS {
            rust.extend(rust_times(&case));
            c.extend(langs.run(langs.c(), &case).unwrap_or_default());
            if let Some(p) = langs.python() {
                py.extend(langs.run(p, &case).unwrap_or_default());
            }
        }
        (rust, c, py)
    };
    let fixtures = fixtures_dir();
    let constant = detector("constant", fixtures, &[]);
    let k = 16;
    let (rust, c, py) = measure(&constant, fixtures, k, 1000);
    let rm = quantile(&rust, 0.5);
    println!(
        "  overhead, constant plugin, K = {k}: Rust median {:.1} us",
        rm * 1e6
    );
    for (lang, t) in [("C", c), ("Python", py)] {
        if t.is_empty() {
            continue;
        }
        let (lo, hi) = interval(&t, &rust, |a, b| a - b);
        println!(
            "    {lang:<6} median {:>7.1} us  minus Rust {:>6.2} us [{:.2}, {:.2}]",
            quantile(&t, 0.5) * 1e6,
            (quantile(&t, 0.5) - rm) * 1e6,
            lo * 1e6,
            hi * 1e6
        );
    }
    for name in ["knn", "fm", "ensemble"] {
        let det = detector(name, &release, &[]);
        let (rust, c, py) = measure(&det, &release, 64, 300);
        let rm = quantile(&rust, 0.5);
        let mut line = format!("  {name:<8} K = 64: Rust median {:>7.1} us", rm * 1e6);
        for (lang, t) in [("C", c), ("Python", py)] {
            if !t.is_empty() {
                let (lo, hi) = interval(&t, &rust, |a, b| a / b);
                line += &format!(
                    "  | {lang} / Rust {:.3} [{lo:.3}, {hi:.3}]",
                    quantile(&t, 0.5) / rm
                );
            }
        }
        println!("{line}");
    }
}
