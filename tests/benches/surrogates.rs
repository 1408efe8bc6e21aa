//! Scoring throughput of the flow-matching plugin (proxy mode, L = 10,
//! width-256 SiLU MLP with 3 hidden layers, Dz = 64) through the plugin ABI
//! for the 64-candidate step of a safety filter and a batch of 1024, beside
//! the same computation jitted in JAX (models/bench_fm_reference.py) on the
//! same machine. Run with `make bench`, or set OODTOOL_PYTHON to a Python
//! with JAX.

use std::process::Command;
use std::time::Instant;

use oodtool_sdk::NoProgress;
use oodtool_tests::{profile_dir, registry_in, workspace_root, Set};

const DZ: usize = 64;
const DU: usize = 2;
const REPEATS: usize = 31;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let reg = registry_in(&[&profile_dir()]);
    let lib = reg
        .get("fm")
        .expect("build the fm plugin: cargo build --release -p oodtool-fm");
    let mut fm = lib
        .create(r#"{"width": 256, "depth": 3, "epochs": 1, "steps": 10}"#)
        .unwrap();
    fm.fit(
        &Set::gaussian(512, DZ, DU, 0.0, 1).view(),
        0,
        &mut NoProgress,
    )
    .unwrap();
    let root = workspace_root();
    let python = std::env::var("OODTOOL_PYTHON").unwrap_or_else(|_| {
        root.join("deps/pyenv/bin/python")
            .to_string_lossy()
            .into_owned()
    });
    println!("fm proxy score, Dz = {DZ}, width 256 x 3, L = 10, median of {REPEATS}:");
    for batch in [64usize, 1024] {
        let q = Set::gaussian(batch, DZ, DU, 0.3, 2);
        let mut out = vec![0.0; batch];
        fm.score(&q.view(), &mut out).unwrap();
        let ours = median(
            (0..REPEATS)
                .map(|_| {
                    let t = Instant::now();
                    fm.score(&q.view(), &mut out).unwrap();
                    t.elapsed().as_secs_f64()
                })
                .collect(),
        );
        let jax = Command::new(&python)
            .arg(root.join("models/bench_fm_reference.py"))
            .args([DZ, DU, 256, 3, 10, batch, REPEATS].map(|v| v.to_string()))
            .output()
            .ok()
            .filter(|o| o.status.success())
            .and_then(|o| serde_json::from_slice::<serde_json::Value>(&o.stdout).ok())
            .and_then(|v| v["seconds"].as_f64());
        match jax {
            Some(j) => println!(
                "  batch {batch:>5}: oodtool {:>8.3} ms   jax {:>8.3} ms   time ratio oodtool/jax {:.2}",
                ours * 1e3,
                j * 1e3,
                ours / j
            ),
            None => println!("  batch {batch:>5}: oodtool {:>8.3} ms   (no JAX reference: set OODTOOL_PYTHON)", ours * 1e3),
        }
    }
}
