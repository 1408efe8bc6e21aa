//! Scoring 1024 queries against 100k reference transitions (Dz = 64) with
//! the kNN plugin through the plugin ABI, beside the same FAISS search
//! called directly in-process. Run with `cargo bench -p oodtool-tests`
//! after `cargo build --release -p oodtool-knn`.
//!
//! Besides criterion's per-path estimates it prints the ratio of medians
//! from interleaved runs, so both paths see the same machine state.

use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use faiss::index::flat::FlatIndexImpl;
use faiss::Index;
use oodtool_sdk::{NoProgress, SurrogateInstance};
use oodtool_tests::{profile_dir, registry_in, Set};

const N_REF: usize = 100_000;
const N_QUERY: usize = 1024;
const DZ: usize = 64;
const K: usize = 20;

fn direct(index: &mut FlatIndexImpl, queries: &[f32], out: &mut [f32]) {
    let res = index.search(queries, K).unwrap();
    for (slot, row) in out.iter_mut().zip(res.distances.chunks_exact(K)) {
        *slot = (row
            .iter()
            .map(|d| f64::from(d.max(0.0)).sqrt())
            .sum::<f64>()
            / K as f64) as f32;
    }
}

fn through_abi(inst: &mut SurrogateInstance, queries: &Set, out: &mut [f32]) {
    inst.score(&queries.view(), out).unwrap();
}

fn setup() -> (FlatIndexImpl, SurrogateInstance, Set) {
    let reference = Set::gaussian(N_REF, DZ, 2, 0.0, 1);
    let queries = Set::gaussian(N_QUERY, DZ, 2, 0.2, 2);
    let mut index = FlatIndexImpl::new_l2(DZ as u32).unwrap();
    index.add(&reference.z_pred).unwrap();
    let reg = registry_in(&[&profile_dir()]);
    let lib = reg
        .get("knn")
        .expect("build the kNN plugin: cargo build --release -p oodtool-knn");
    let mut inst = lib.create(&format!("{{\"k\": {K}}}")).unwrap();
    inst.fit(&reference.view(), 0, &mut NoProgress).unwrap();
    (index, inst, queries)
}

fn bench(c: &mut Criterion) {
    let (mut index, mut inst, queries) = setup();
    let mut a = vec![0.0; N_QUERY];
    let mut b = vec![0.0; N_QUERY];
    direct(&mut index, &queries.z_pred, &mut a);
    through_abi(&mut inst, &queries, &mut b);
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "the two paths disagree by {worst}");

    let mut g = c.benchmark_group("knn_1024q_100k_dz64");
    g.sample_size(10).measurement_time(Duration::from_secs(15));
    g.bench_function("faiss_direct", |bch| {
        bch.iter(|| direct(&mut index, &queries.z_pred, &mut a))
    });
    g.bench_function("plugin_abi", |bch| {
        bch.iter(|| through_abi(&mut inst, &queries, &mut b))
    });
    g.finish();

    let rounds = 15;
    let (mut td, mut ta) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        let t = Instant::now();
        direct(&mut index, &queries.z_pred, &mut a);
        td.push(t.elapsed());
        let t = Instant::now();
        through_abi(&mut inst, &queries, &mut b);
        ta.push(t.elapsed());
    }
    td.sort();
    ta.sort();
    let (md, ma) = (td[rounds / 2], ta[rounds / 2]);
    println!(
        "interleaved medians over {rounds} rounds: direct {:.2} ms, plugin ABI {:.2} ms, ratio ABI/direct = {:.3}",
        md.as_secs_f64() * 1e3,
        ma.as_secs_f64() * 1e3,
        ma.as_secs_f64() / md.as_secs_f64()
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
