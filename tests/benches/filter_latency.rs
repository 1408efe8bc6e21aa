//! Latency of one filter step through the library, for each built-in
//! surrogate at K = 1, 16 and 64 candidates, on an MLP bundle with Dz = 64
//! made here; beside it, the same step written as a researcher would
//! (vectorized numpy, faiss and onnxruntime on the same dynamics graph, one
//! thread each: models/bench_filter_reference.py), rounds alternating so
//! that both see the same load.
//!
//! Reports median and p99, the first call after open against the median
//! (the median and the largest over three opens),
//! the library/Python ratio of medians with a bootstrap interval, and the
//! per-call overhead: the median over calls of the filter's time minus the
//! time of the same dynamics run and surrogate call made directly on the
//! filter's own sessions and instance beside it (the two in alternating
//! order), with a bootstrap interval; and the lookahead filter
//! (`Filter::filter_ahead`, H = 5 and 10) against the one-step filter.
//!
//! Run with `make bench` (release plugins and the Python environment), or
//! `cargo bench -p oodtool-tests --bench filter_latency -- knn` for one
//! surrogate; OODTOOL_PYTHON names another Python with faiss-cpu,
//! onnxruntime and numpy.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ndarray::Array2;
use ndarray_npy::NpzWriter;
use oodtool::filter::{Candidates, Filter, FilterOptions, FitSpec, Lookahead, Rollout};
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::Alpha;
use oodtool_onnx::{Dim, Graph};
use oodtool_sdk::Transitions;
use oodtool_tests::workspace_root;
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

const DZ: usize = 64;
const DU: usize = 2;
const HIDDEN: usize = 256;
const N_REF: usize = 100_000;
const CALLS: usize = 300;
const ROUNDS: usize = 2;
/// Fresh filters per K whose first call is timed.
const OPENS: usize = 3;

fn weights(rng: &mut StdRng, n_in: usize, n_out: usize) -> Vec<f32> {
    let s = (1.0 / n_in as f32).sqrt();
    (0..n_in * n_out)
        .map(|_| s * rng.sample::<f32, _>(StandardNormal))
        .collect()
}

fn batch(d: usize) -> [Dim; 2] {
    [Dim::Named("batch"), Dim::Fixed(d)]
}

/// An MLP world model: a one-layer encoder and dynamics
/// z' = z + W3 silu(W2 silu(W1 [z, u])).
fn make_bundle(dir: &Path) {
    let mut rng = StdRng::seed_from_u64(7);
    std::fs::create_dir_all(dir).unwrap();
    let mut g = Graph::new("encoder");
    let obs = g.input("obs", &batch(DZ));
    let w = weights(&mut rng, DZ, DZ);
    let z = g.dense(&obs, &w, &[0.0; DZ], DZ, DZ);
    g.output(&z, "z", &batch(DZ));
    std::fs::write(dir.join("encoder.onnx"), g.finish()).unwrap();

    let mut g = Graph::new("dynamics");
    let z = g.input("z", &batch(DZ));
    let u = g.input("u", &batch(DU));
    let x = g.node("Concat", &[&z, &u], &[("axis", 1)], "");
    let (w1, w2, w3) = (
        weights(&mut rng, DZ + DU, HIDDEN),
        weights(&mut rng, HIDDEN, HIDDEN),
        weights(&mut rng, HIDDEN, DZ),
    );
    let h = g.dense(&x, &w1, &[0.0; HIDDEN], DZ + DU, HIDDEN);
    let h = g.silu(&h);
    let h = g.dense(&h, &w2, &[0.0; HIDDEN], HIDDEN, HIDDEN);
    let h = g.silu(&h);
    let d = g.dense(&h, &w3, &[0.0; DZ], HIDDEN, DZ);
    let zp = g.op("Add", &[&z, &d]);
    g.output(&zp, "z_pred", &batch(DZ));
    std::fs::write(dir.join("dynamics.onnx"), g.finish()).unwrap();
    let manifest = serde_json::json!({
        "format": "oodtool-world-model", "schema_version": 1, "name": "bench-mlp64",
        "observations": [{"name": "obs", "shape": [DZ], "dtype": "float32"}],
        "latent": [{"name": "z", "shape": [DZ]}],
        "control": {"dim": DU, "low": [-1.0, -1.0], "high": [1.0, 1.0]},
        "encoder": {"kind": "markov", "file": "encoder.onnx",
                    "observation_inputs": {"obs": "obs"}, "latent_outputs": {"z": "z"}},
        "dynamics": {"file": "dynamics.onnx", "latent_inputs": {"z": "z"},
                     "control_input": "u", "latent_outputs": {"z": "z_pred"}}
    });
    std::fs::write(dir.join("bundle.json"), manifest.to_string()).unwrap();
}

struct Data {
    n: usize,
    z: Vec<f32>,
    u: Vec<f32>,
    z_pred: Vec<f32>,
}

impl Data {
    fn new(bundle: &mut Bundle, n: usize, seed: u64) -> Data {
        let mut rng = StdRng::seed_from_u64(seed);
        let z: Vec<f32> = (0..n * DZ).map(|_| rng.sample(StandardNormal)).collect();
        let u: Vec<f32> = (0..n * DU).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut z_pred = Vec::with_capacity(n * DZ);
        for s in (0..n).step_by(4096) {
            let e = (s + 4096).min(n);
            z_pred.extend(
                bundle
                    .predict(e - s, &z[s * DZ..e * DZ], &u[s * DU..e * DU])
                    .unwrap(),
            );
        }
        Data { n, z, u, z_pred }
    }

    fn view(&self, rows: usize) -> Transitions<'_> {
        Transitions::new(
            rows,
            DZ,
            DU,
            &self.z[..rows * DZ],
            &self.u[..rows * DU],
            &self.z_pred[..rows * DZ],
        )
        .unwrap()
    }
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// A 95% bootstrap interval of median(a) / median(b).
fn ratio_interval(a: &[f64], b: &[f64]) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(1);
    let mut ratios: Vec<f64> = (0..2000)
        .map(|_| {
            let ra: Vec<f64> = (0..a.len()).map(|_| a[rng.gen_range(0..a.len())]).collect();
            let rb: Vec<f64> = (0..b.len()).map(|_| b[rng.gen_range(0..b.len())]).collect();
            quantile(&ra, 0.5) / quantile(&rb, 0.5)
        })
        .collect();
    ratios.sort_by(f64::total_cmp);
    (quantile(&ratios, 0.025), quantile(&ratios, 0.975))
}

/// A 95% bootstrap interval of the median.
fn median_interval(a: &[f64]) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(2);
    let mut medians: Vec<f64> = (0..2000)
        .map(|_| {
            let r: Vec<f64> = (0..a.len()).map(|_| a[rng.gen_range(0..a.len())]).collect();
            quantile(&r, 0.5)
        })
        .collect();
    medians.sort_by(f64::total_cmp);
    (quantile(&medians, 0.025), quantile(&medians, 0.975))
}

fn release_plugins() -> PathBuf {
    let dir = workspace_root().join("target/release");
    let lib = dir.join(format!(
        "{}oodtool_knn{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ));
    assert!(
        lib.exists(),
        "build the plugins: cargo build --release -p oodtool-knn -p oodtool-fm -p oodtool-ensemble"
    );
    dir
}

fn python_steps(dir: &Path, surrogate: &str, k: usize, tau: f32) -> Option<Vec<f64>> {
    let args = [
        dir.to_string_lossy().into_owned(),
        surrogate.to_owned(),
        k.to_string(),
        CALLS.to_string(),
        tau.to_string(),
    ];
    let v = oodtool_tests::python_reference("bench_filter_reference.py", &args)?;
    Some(
        v["seconds"]
            .as_array()?
            .iter()
            .filter_map(|x| x.as_f64())
            .collect(),
    )
}

/// Filter steps per second at K = 16 with `threads` planner threads
/// sharing the one filter.
fn throughput(filter: &Filter, states: &Data, threads: usize, alpha: Alpha) -> f64 {
    let per_thread = 200;
    let t0 = Instant::now();
    std::thread::scope(|scope| {
        for t in 0..threads {
            scope.spawn(move || {
                for c in 0..per_thread {
                    let s = (c + t * 7) % states.n;
                    filter
                        .filter(
                            &states.z[s * DZ..(s + 1) * DZ],
                            &states.u[s * DU..(s + 1) * DU],
                            &Candidates::Uniform {
                                k: 16,
                                seed: c as u64,
                            },
                            alpha,
                        )
                        .unwrap();
                }
            });
        }
    });
    (threads * per_thread) as f64 / t0.elapsed().as_secs_f64()
}

fn main() {
    let only: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let plugins = release_plugins();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("mlp64");
    make_bundle(&dir);
    let mut b = Bundle::open(&dir, BundleOptions::default()).unwrap();
    let train = Data::new(&mut b, N_REF, 1);
    let cal = Data::new(&mut b, 2000, 2);
    let states = Data::new(&mut b, 64, 3);
    {
        // The kNN reference set for the Python side.
        let mut w = NpzWriter::new(std::fs::File::create(dir.join("reference.npz")).unwrap());
        w.add_array(
            "z_pred",
            &Array2::from_shape_vec((N_REF, DZ), train.z_pred.clone()).unwrap(),
        )
        .unwrap();
        w.add_array(
            "z",
            &Array2::from_shape_vec((64, DZ), states.z.clone()).unwrap(),
        )
        .unwrap();
        w.add_array(
            "u",
            &Array2::from_shape_vec((64, DU), states.u.clone()).unwrap(),
        )
        .unwrap();
        w.finish().unwrap();
    }
    let registry = oodtool_tests::registry_in(&[&plugins]);
    let alpha = Alpha::new(0.1).unwrap();
    println!("filter_latency: Dz = {DZ}, Du = {DU}, MLP dynamics {HIDDEN}x2, one thread for ONNX Runtime and the surrogate");
    for (name, config, n_train) in [
        ("knn", r#"{"k": 20}"#, N_REF),
        ("fm", r#"{"steps": 10, "epochs": 2}"#, 20_000),
        ("ensemble", r#"{"members": 10, "epochs": 2}"#, 20_000),
    ] {
        if only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let lib = registry.get(name).unwrap();
        let control = b.manifest.control.clone();
        let open = || {
            let bundle = Bundle::open(&dir, BundleOptions::default()).unwrap();
            let spec = FitSpec {
                config,
                seed: 0,
                train: train.view(n_train),
                calibration: cal.view(cal.n),
                alphas: &[alpha],
            };
            Filter::fit(
                bundle,
                lib,
                spec,
                &FilterOptions::with_plugin_dirs([&plugins]),
            )
            .unwrap()
        };
        for k in [1usize, 16, 64] {
            // Fresh filters per K: the first call after each open. One call
            // is one sample, so it is taken over OPENS opens.
            let first_call = |filter: &Filter| {
                let t0 = Instant::now();
                filter
                    .filter(
                        &states.z[..DZ],
                        &states.u[..DU],
                        &Candidates::Uniform { k, seed: 0 },
                        alpha,
                    )
                    .unwrap();
                t0.elapsed().as_secs_f64()
            };
            let mut firsts = Vec::new();
            for _ in 1..OPENS {
                firsts.push(first_call(&open()));
            }
            let filter = open();
            firsts.push(first_call(&filter));
            let tau = filter.threshold(alpha).unwrap().tau;
            let mut filter_t = Vec::new();
            let mut overhead_t = Vec::new();
            let mut py_t = Vec::new();
            let step = |c: usize| {
                let s = c % states.n;
                let t0 = Instant::now();
                filter
                    .filter(
                        &states.z[s * DZ..(s + 1) * DZ],
                        &states.u[s * DU..(s + 1) * DU],
                        &Candidates::Uniform { k, seed: c as u64 },
                        alpha,
                    )
                    .unwrap();
                t0.elapsed().as_secs_f64()
            };
            // The same dynamics run and surrogate call, made directly on
            // the filter's own sessions and instance.
            let direct = |c: usize| {
                let s = c % states.n;
                let z = &states.z[s * DZ..(s + 1) * DZ];
                let u = &states.u[s * DU..(s + 1) * DU];
                // The candidates the filter draws.
                let zs: Vec<f32> = z.iter().copied().cycle().take((k + 1) * DZ).collect();
                let mut us = u.to_vec();
                us.extend(oodtool::filter::uniform(&control, k, c as u64, 0));
                let t0 = Instant::now();
                let zp = filter.with_bundle(|b| b.predict(k + 1, &zs, &us).unwrap());
                let t = Transitions::new(k + 1, DZ, DU, &zs, &us, &zp).unwrap();
                let mut out = vec![0.0f32; k + 1];
                filter.with_surrogate(|s| s.score(&t, &mut out).unwrap());
                t0.elapsed().as_secs_f64()
            };
            for round in 0..ROUNDS {
                // The filter alone, as the Python side runs alone.
                for c in 0..CALLS {
                    filter_t.push(step(c));
                }
                // The overhead: each call against the same work done
                // directly, in alternating order.
                for c in 0..CALLS {
                    let (dt, direct_dt) = if c % 2 == 0 {
                        let dt = step(c);
                        (dt, direct(c))
                    } else {
                        let d = direct(c);
                        (step(c), d)
                    };
                    overhead_t.push(dt - direct_dt);
                }
                if let Some(p) = python_steps(&dir, name, k, tau) {
                    py_t.extend(p);
                }
                let _ = round;
            }
            let med = quantile(&filter_t, 0.5);
            let overhead = quantile(&overhead_t, 0.5);
            let (olo, ohi) = median_interval(&overhead_t);
            print!(
                "  {name:<8} K = {k:>2}: median {:>8.1} us  p99 {:>8.1} us  first/median {:.2} (max {:.2})  overhead {:>6.1} us [{:.0}, {:.0}]",
                med * 1e6,
                quantile(&filter_t, 0.99) * 1e6,
                quantile(&firsts, 0.5) / med,
                quantile(&firsts, 1.0) / med,
                overhead * 1e6,
                olo * 1e6,
                ohi * 1e6
            );
            if py_t.is_empty() {
                println!();
            } else {
                let (lo, hi) = ratio_interval(&filter_t, &py_t);
                println!(
                    "  | python median {:>8.1} us p99 {:>8.1} us  ratio {:.2} [{lo:.2}, {hi:.2}]",
                    quantile(&py_t, 0.5) * 1e6,
                    quantile(&py_t, 0.99) * 1e6,
                    med / quantile(&py_t, 0.5)
                );
            }
        }
        lookahead(&open(), &states, alpha, name);
        let shared = open();
        let rates: Vec<String> = [1, 2, 4]
            .iter()
            .map(|&t| {
                format!(
                    "{t} thread(s) {:.0}/s",
                    throughput(&shared, &states, t, alpha)
                )
            })
            .collect();
        println!(
            "  {name:<8} K = 16, one shared filter: {}",
            rates.join(", ")
        );
    }
}

/// The filter over an imagined rollout at K = 16 (H = 5 and 10, held
/// control) against the one-step filter, calls alternating so that both
/// see the same load.
fn lookahead(filter: &Filter, states: &Data, alpha: Alpha, name: &str) {
    let k = 16;
    let step = |c: usize, horizon: usize| {
        let s = c % states.n;
        let (z, u) = (
            &states.z[s * DZ..(s + 1) * DZ],
            &states.u[s * DU..(s + 1) * DU],
        );
        let cands = Candidates::Uniform { k, seed: c as u64 };
        let t0 = Instant::now();
        if horizon == 1 {
            filter.filter(z, u, &cands, alpha).unwrap();
        } else {
            let ahead = Lookahead::new(horizon, Rollout::Held).unwrap();
            filter.filter_ahead(z, u, &cands, alpha, ahead).unwrap();
        }
        t0.elapsed().as_secs_f64()
    };
    for horizon in [5usize, 10] {
        let (mut one, mut ahead) = (Vec::new(), Vec::new());
        for c in 0..CALLS {
            one.push(step(c, 1));
            ahead.push(step(c, horizon));
        }
        let (lo, hi) = ratio_interval(&ahead, &one);
        println!(
            "  {name:<8} K = 16, lookahead H = {horizon:>2}: median {:>8.1} us  p99 {:>8.1} us  | one-step median {:>8.1} us  ratio {:.2} [{lo:.2}, {hi:.2}]",
            quantile(&ahead, 0.5) * 1e6,
            quantile(&ahead, 0.99) * 1e6,
            quantile(&one, 0.5) * 1e6,
            quantile(&ahead, 0.5) / quantile(&one, 0.5),
        );
    }
}
