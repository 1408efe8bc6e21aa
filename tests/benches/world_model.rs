//! Throughput of `encode` (encoder + dynamics) and of the control-Jacobian
//! computation of `oodtool sensitivity` on the MLP fixture, beside the same
//! work in onnxruntime's Python API (models/bench_reference.py) on the same
//! machine. Both use batches of 1024 and one intra-op thread.
//!
//! Run with `make bench`, which sets up the Python environment; or set
//! OODTOOL_PYTHON to a Python with onnxruntime and numpy.

use std::time::Instant;

use oodtool::world_model::{Bundle, BundleOptions};
use oodtool_tests::workspace_root;
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

const N: usize = 20_000;
const BATCH: usize = 1024;
const REPEATS: usize = 7;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let root = workspace_root();
    let dir = root.join("models/fixtures/mlp");
    let mut b = Bundle::open(&dir, BundleOptions { intra_threads: 1 }).unwrap();
    let (dz, du) = (b.dz(), b.du());
    let obs_dim = b.manifest.observations[0].shape[0];
    let mut rng = StdRng::seed_from_u64(0);
    let obs: Vec<f32> = (0..N * obs_dim)
        .map(|_| rng.sample(StandardNormal))
        .collect();
    let u: Vec<f32> = (0..N * du).map(|_| rng.gen_range(-1.0..1.0)).collect();

    let encode = |b: &mut Bundle| {
        let mut z = Vec::with_capacity(N * dz);
        for s in (0..N).step_by(BATCH) {
            let e = (s + BATCH).min(N);
            z.extend(
                b.encode(
                    e - s,
                    &[oodtool::world_model::bundle::ObsData::F32(
                        &obs[s * obs_dim..e * obs_dim],
                    )],
                    None,
                )
                .unwrap(),
            );
        }
        let mut zp = Vec::with_capacity(N * dz);
        for s in (0..N).step_by(BATCH) {
            let e = (s + BATCH).min(N);
            zp.extend(
                b.predict(e - s, &z[s * dz..e * dz], &u[s * du..e * du])
                    .unwrap(),
            );
        }
        z
    };
    let z = encode(&mut b);
    let jacobian = |b: &mut Bundle| {
        let mut out = vec![0.0f64; N];
        for s in (0..N).step_by(BATCH) {
            let e = (s + BATCH).min(N);
            for j in 0..du {
                let v: Vec<f32> = (0..(e - s) * du)
                    .map(|i| if i % du == j { 1.0 } else { 0.0 })
                    .collect();
                let (_, t) = b
                    .jvp(e - s, &z[s * dz..e * dz], &u[s * du..e * du], &v)
                    .unwrap()
                    .unwrap();
                for (o, row) in out[s..e].iter_mut().zip(t.chunks_exact(dz)) {
                    *o += row.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>();
                }
            }
        }
        out
    };
    let time = |f: &mut dyn FnMut()| {
        median(
            (0..REPEATS)
                .map(|_| {
                    let t = Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .collect(),
        )
    };
    let enc_rust = time(&mut || {
        encode(&mut b);
    });
    let jac_rust = time(&mut || {
        jacobian(&mut b);
    });

    let reference = oodtool_tests::python_reference(
        "bench_reference.py",
        &[
            dir.to_string_lossy().into_owned(),
            N.to_string(),
            REPEATS.to_string(),
        ],
    );
    let rate = |secs: f64| N as f64 / secs;
    println!("world_model/mlp, {N} transitions, batch {BATCH}, 1 thread, median of {REPEATS}:");
    println!("  encode    oodtool {:>10.0} transitions/s", rate(enc_rust));
    println!("  jacobian  oodtool {:>10.0} transitions/s", rate(jac_rust));
    if let Some(r) = reference {
        let (enc_py, jac_py) = (
            r["encode"].as_f64().unwrap(),
            r["jacobian"].as_f64().unwrap(),
        );
        println!(
            "  encode    python  {:>10.0} transitions/s   ratio oodtool/python throughput {:.2}",
            rate(enc_py),
            enc_py / enc_rust
        );
        println!(
            "  jacobian  python  {:>10.0} transitions/s   ratio oodtool/python throughput {:.2}",
            rate(jac_py),
            jac_py / jac_rust
        );
    }
}
