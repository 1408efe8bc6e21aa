//! `oodtool encode` file to file (the library's `encode_file`: read the
//! observation file a chunk at a time, encoder, dynamics, write the latent
//! file) beside the same work in numpy and onnxruntime's Python API
//! (models/bench_encode_reference.py), one intra-op thread each, batches of
//! 1024, on two bundles: the MLP fixture (float observations, tiny graphs)
//! and a Dubins model (32x32x3 uint8 images through a conv encoder).
//!
//! Rounds alternate the two sides (ABBA); each line is the time ratio
//! oodtool / Python as the ratio of medians with a 95% bootstrap interval,
//! against the limit of 1.0 on the interval's upper end. Run with
//! `make bench`, or set OODTOOL_PYTHON to a Python with onnxruntime.

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use ndarray::{Array1, Array2, Array4};
use ndarray_npy::NpzWriter;
use oodtool::world_model::{encode::encode_file, Bundle, BundleOptions};
use oodtool_tests::stats::{median, ratio_interval};
use oodtool_tests::{bench_python, workspace_root};
use rand::{rngs::StdRng, Rng, SeedableRng};

const EPISODE: usize = 50;

/// A seeded observation file of `n` steps for `bundle`.
fn observations(path: &Path, bundle: &Bundle, n: usize) {
    let mut rng = StdRng::seed_from_u64(5);
    let du = bundle.du();
    let o = &bundle.manifest.observations[0];
    let mut w = NpzWriter::new(File::create(path).unwrap());
    match o.shape.as_slice() {
        [d] => {
            let obs = Array2::from_shape_fn((n, *d), |_| rng.gen_range(-2.0f32..2.0));
            w.add_array(o.name.as_str(), &obs).unwrap();
        }
        [h, wd, c] => {
            let obs = Array4::from_shape_fn((n, *h, *wd, *c), |_| rng.gen::<u8>());
            w.add_array(o.name.as_str(), &obs).unwrap();
        }
        s => panic!("no generator for observations of shape {s:?}"),
    }
    let c = &bundle.manifest.control;
    let u = Array2::from_shape_fn((n, du), |(_, j)| rng.gen_range(c.low[j]..c.high[j]));
    w.add_array("u", &u).unwrap();
    w.add_array(
        "episode",
        &Array1::from_shape_fn(n, |i| (i / EPISODE) as i64),
    )
    .unwrap();
    w.finish().unwrap();
}

fn case(dir: &Path, name: &str, bundle_dir: &Path, n: usize, rounds: usize) {
    let mut bundle = Bundle::open(bundle_dir, BundleOptions { intra_threads: 1 }).unwrap();
    let obs = dir.join(format!("{name}_obs.npz"));
    observations(&obs, &bundle, n);
    let (ours_out, theirs_out) = (
        dir.join(format!("{name}_ours.npz")),
        dir.join(format!("{name}_py.npz")),
    );
    let python = bench_python();
    let child = Command::new(&python)
        .arg(workspace_root().join("models/bench_encode_reference.py"))
        .args([bundle_dir, &obs, &theirs_out])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn();
    let Ok(mut child) = child else {
        eprintln!(
            "encode_file: no Python reference ({python}); run `make bench` or set OODTOOL_PYTHON"
        );
        return;
    };
    let mut to_py = child.stdin.take().unwrap();
    let mut from_py = BufReader::new(child.stdout.take().unwrap());
    let mut theirs = || -> f64 {
        writeln!(to_py, "go").unwrap();
        let mut line = String::new();
        from_py.read_line(&mut line).unwrap();
        serde_json::from_str::<serde_json::Value>(&line).expect("the reference's answer")["seconds"]
            .as_f64()
            .unwrap()
    };
    let mut ours = || -> f64 {
        let t = Instant::now();
        encode_file(&mut bundle, &obs, &ours_out, None, &oodtool::NoReport).unwrap();
        t.elapsed().as_secs_f64()
    };
    // One pass each to warm the page cache and the sessions.
    ours();
    theirs();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for round in 0..rounds {
        if round % 4 == 0 || round % 4 == 3 {
            a.push(ours());
            b.push(theirs());
        } else {
            b.push(theirs());
            a.push(ours());
        }
    }
    drop(to_py);
    let _ = child.wait();
    let (lo, hi) = ratio_interval(&a, &b);
    let ratio = median(&a) / median(&b);
    println!(
        "encode {name}, {n} steps, {rounds} rounds: oodtool {:.3} s, python {:.3} s, oodtool / python {ratio:.3} [{lo:.3}, {hi:.3}]  (limit 1.0: {})",
        median(&a),
        median(&b),
        if hi <= 1.0 { "met" } else { "not met" }
    );
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let root = workspace_root();
    println!("encode_file: file to file, 1 intra-op thread, batch 1024, alternating rounds:");
    let mlp = root.join("models/fixtures/mlp");
    case(dir.path(), "mlp", &mlp, 200_000, 15);
    // The Dubins case is the conv encoder's time on both sides, so it needs
    // more rounds to resolve the few percent that reading and writing make.
    let dubins = root.join("models/dubins/lam10_zu4");
    case(dir.path(), "dubins", &dubins, 20_000, 40);
}
