//! kNN at scale: the knn plugin's flat index against IVF on large reference
//! sets, on this machine, side by side in one run.
//!
//! Data (pinned here): a seeded mixture of 1000 Gaussian clusters (centres
//! N(0, 4I), per-dimension standard deviations uniform in [0.3, 1.0]) with
//! 1M references at Dz = 64 and 200k at Dz = 1536 (a DreamerV3 latent), and,
//! when `OODTOOL_KNN_DUBINS` names an encoded transitions file (`make bench`
//! makes one), its `z_pred` rows as a real set. The 1024 queries are held out
//! of the references (the mixture's last rows; every 16th Dubins row).
//!
//! Per index: build time and the memory it holds; per IVF probe
//! count: recall@20 against flat on every query, and the time of a search
//! at batch 64 and 1024 as a ratio to flat's, interleaved round by round,
//! median with a bootstrap interval. Then the detector itself, through the
//! real plugin and the loader: fit time, state size, save and load (which
//! rebuilds a flat index, and assigns an IVF index's references to its saved
//! centroids). On the Dz = 1536 set, IVF-PQ too (FAISS's own index, not
//! the plugin's: compressed codes, to see whether they save memory at the
//! recall the plugin needs; only with `OODTOOL_KNN_SCALE=wide`, which runs the
//! Dz = 1536 set alone). `OODTOOL_KNN_SCALE=small` runs a 100k x 64 set
//! only, `OODTOOL_KNN_SCALE=dubins` the Dubins set only.

use std::time::Instant;

use oodtool_knn::{IndexKind, KnnConfig, KnnIndex};
use oodtool_sdk::NoProgress;
use oodtool_tests::stats::{median, ratio_interval};
use oodtool_tests::{profile_dir, registry_in, Set};
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

const K: usize = 20;
const QUERIES: usize = 1024;
const ROUNDS: usize = 7;
const CLUSTERS: usize = 1000;

struct Data {
    label: String,
    dz: usize,
    refs: Vec<f32>,
    queries: Vec<f32>,
}

impl Data {
    fn n(&self) -> usize {
        self.refs.len() / self.dz
    }
}

fn mixture(n: usize, dz: usize, seed: u64) -> Data {
    let mut rng = StdRng::seed_from_u64(seed);
    let centres: Vec<f32> = (0..CLUSTERS * dz)
        .map(|_| 2.0 * rng.sample::<f32, _>(StandardNormal))
        .collect();
    let stds: Vec<f32> = (0..CLUSTERS * dz)
        .map(|_| rng.gen_range(0.3f32..1.0))
        .collect();
    let mut rows = Vec::with_capacity((n + QUERIES) * dz);
    for _ in 0..n + QUERIES {
        let c = rng.gen_range(0..CLUSTERS) * dz;
        for j in 0..dz {
            rows.push(centres[c + j] + stds[c + j] * rng.sample::<f32, _>(StandardNormal));
        }
    }
    let queries = rows.split_off(n * dz);
    Data {
        label: format!("mixture {}k x {dz}", n / 1000),
        dz,
        refs: rows,
        queries,
    }
}

/// The encoded Dubins transitions' successors: every 16th row a query.
fn dubins(path: &str) -> Option<Data> {
    let set = oodtool::TransitionSet::load(std::path::Path::new(path))
        .map_err(|e| eprintln!("OODTOOL_KNN_DUBINS: {e}"))
        .ok()?;
    let dz = set.dz;
    let (mut refs, mut queries) = (Vec::new(), Vec::new());
    for (i, row) in set.z_pred.chunks_exact(dz).enumerate() {
        if i % 16 == 0 && queries.len() < QUERIES * dz {
            queries.extend_from_slice(row);
        } else {
            refs.extend_from_slice(row);
        }
    }
    Some(Data {
        label: format!("Dubins latents {}k x {dz}", refs.len() / dz / 1000),
        dz,
        refs,
        queries,
    })
}

/// What the index itself holds: flat keeps [y, -||y||^2 / 2] rows; IVF
/// keeps the rows, their 8-byte ids and the centroids. (Resident-memory
/// deltas mislead here: each build reuses the pages the previous index
/// freed.)
fn index_bytes(n: usize, dz: usize, nlist: Option<usize>) -> u64 {
    let bytes = match nlist {
        None => n * (dz + 1) * 4,
        Some(c) => n * dz * 4 + n * 8 + c * dz * 4,
    };
    bytes as u64
}

fn config(index: IndexKind, nlist: usize, train_size: usize) -> KnnConfig {
    KnnConfig {
        k: K,
        index,
        nlist,
        train_size,
        ..KnnConfig::default()
    }
}

struct Built {
    index: KnnIndex,
    seconds: f64,
    bytes: u64,
}

fn build(data: &Data, cfg: &KnnConfig) -> Built {
    let t = Instant::now();
    let index = KnnIndex::build(cfg, data.dz, data.n(), &data.refs).expect("index builds");
    let nlist = (cfg.index == IndexKind::Ivf).then_some(cfg.nlist);
    Built {
        seconds: t.elapsed().as_secs_f64(),
        bytes: index_bytes(data.n(), data.dz, nlist),
        index,
    }
}

fn search(index: &mut KnnIndex, queries: &[f32]) -> (Vec<f32>, Vec<i64>) {
    let (mut d, mut l) = (Vec::new(), Vec::new());
    index.search(queries, K, 0, &mut d, &mut l).expect("search");
    (d, l)
}

fn recall(exact: &[i64], approx: &[i64]) -> f64 {
    let mut hit = 0usize;
    for (e, a) in exact.chunks_exact(K).zip(approx.chunks_exact(K)) {
        hit += a.iter().filter(|x| **x >= 0 && e.contains(x)).count();
    }
    hit as f64 / exact.len() as f64
}

fn timed(index: &mut KnnIndex, queries: &[f32]) -> f64 {
    let t = Instant::now();
    search(index, queries);
    t.elapsed().as_secs_f64()
}

/// Seconds of flat and of each probe count at one batch size, round by
/// round, each round on the next slice of the queries; `other(nprobe, q)`
/// times the approximate index on `q`.
fn rounds(
    flat: &mut KnnIndex,
    mut other: impl FnMut(usize, &[f32]) -> f64,
    probes: &[usize],
    data: &Data,
    batch: usize,
) -> (Vec<f64>, Vec<Vec<f64>>) {
    let (mut f, mut p) = (Vec::new(), vec![Vec::new(); probes.len()]);
    let slices = QUERIES / batch;
    for r in 0..ROUNDS {
        let s = r % slices;
        let q = &data.queries[s * batch * data.dz..(s + 1) * batch * data.dz];
        f.push(timed(flat, q));
        for (j, &np) in probes.iter().enumerate() {
            p[j].push(other(np, q));
        }
    }
    (f, p)
}

/// Times of flat and of `other` (as [`rounds`]) at batch 64 and 1024, as
/// the table's cells: each ratio to flat with its interval, flat's time
/// beside it when `with_flat`.
fn ratio_cells(
    flat: &mut KnnIndex,
    mut other: impl FnMut(usize, &[f32]) -> f64,
    probes: &[usize],
    data: &Data,
    with_flat: bool,
) -> Vec<String> {
    let mut cells = vec![String::new(); probes.len()];
    for batch in [64, 1024.min(QUERIES)] {
        let (f, p) = rounds(flat, &mut other, probes, data, batch);
        for (cell, p) in cells.iter_mut().zip(&p) {
            let (lo, hi) = ratio_interval(p, &f);
            if with_flat {
                cell.push_str(&format!(" {:.2} ms |", 1e3 * median(&f)));
            }
            cell.push_str(&format!(
                " {:.3} [{lo:.3}, {hi:.3}] |",
                median(p) / median(&f)
            ));
        }
    }
    cells
}

fn set_nprobe(index: &mut KnnIndex, nprobe: usize) {
    if let KnnIndex::Ivf(i) = index {
        i.set_nprobe(nprobe as u32);
    }
}

fn mb(bytes: u64) -> f64 {
    bytes as f64 / 1e6
}

/// Flat against IVF with each of `nlists` cells; the flat index and the
/// exact neighbours of the queries are handed back for other comparisons.
fn study(data: &Data, nlists: &[usize], probes: &[usize]) -> (KnnIndex, Vec<i64>) {
    println!(
        "\n## {} ({} queries held out)",
        data.label,
        data.queries.len() / data.dz
    );
    let mut flat = build(data, &config(IndexKind::Flat, 0, 0));
    println!(
        "flat: build {:.2} s, holds {:.0} MB",
        flat.seconds,
        mb(flat.bytes)
    );
    let (_, exact) = search(&mut flat.index, &data.queries);
    for &nlist in nlists {
        let train = (64 * nlist).min(data.n());
        let mut ivf = build(data, &config(IndexKind::Ivf, nlist, train));
        println!(
            "ivf nlist {nlist} (k-means on {train} rows): build {:.2} s, holds {:.0} MB",
            ivf.seconds,
            mb(ivf.bytes)
        );
        let recalls: Vec<f64> = probes
            .iter()
            .map(|&np| {
                set_nprobe(&mut ivf.index, np);
                recall(&exact, &search(&mut ivf.index, &data.queries).1)
            })
            .collect();
        let ivf = &mut ivf.index;
        let time_ivf = |np: usize, q: &[f32]| {
            set_nprobe(ivf, np);
            timed(ivf, q)
        };
        let cells = ratio_cells(&mut flat.index, time_ivf, probes, data, true);
        println!(
            "| nprobe | recall@20 | batch 64: flat | IVF / flat | batch 1024: flat | IVF / flat |"
        );
        println!("|---|---|---|---|---|---|");
        for ((np, r), cell) in probes.iter().zip(&recalls).zip(&cells) {
            println!("| {np} | {r:.4} |{cell}");
        }
    }
    (flat.index, exact)
}

/// IVF-PQ from FAISS's index factory ("IVF{nlist},PQ{m}"): the coarse
/// cells and product-quantized codes of the residuals (m bytes a vector),
/// trained on 65536 rows evenly spaced as the plugin samples them. Recall@20
/// against flat per probe count and time ratios to flat, as `study` prints
/// them. (Re-ranking the candidates by exact distance, FAISS's RFlat, would
/// keep every full vector again, so it cannot save memory.)
fn pq_study(
    data: &Data,
    flat: &mut KnnIndex,
    exact: &[i64],
    (nlist, m): (usize, usize),
    probes: &[usize],
) {
    use faiss::index::autotune::ParameterSpace;
    use faiss::Index;
    let descr = format!("IVF{nlist},PQ{m}");
    let t = Instant::now();
    let mut index = faiss::index_factory(data.dz as u32, &descr, faiss::MetricType::L2).unwrap();
    let train = 65_536.min(data.n());
    let rows = oodtool_knn::index::training_rows(&data.refs, data.dz, data.n(), train);
    index.train(&rows).unwrap();
    index.add(&data.refs).unwrap();
    let build = t.elapsed().as_secs_f64();
    let ps = ParameterSpace::new().unwrap();
    let set = |index: &faiss::index::IndexImpl, np: usize| {
        ps.set_index_parameter(index, "nprobe", np as f64).unwrap();
    };
    // Codes (m bytes a vector at 8 bits), ids, centroids, codebooks, and
    // the table FAISS precomputes for L2 over residuals (nlist x m x 256
    // floats, built whenever it stays under 2 GB).
    let bytes = data.n() * (m + 8) + nlist * data.dz * 4 + 256 * data.dz * 4 + nlist * m * 256 * 4;
    println!(
        "{descr} (trained on {train} rows): build {build:.2} s, holds {:.0} MB",
        mb(bytes as u64)
    );
    let recalls: Vec<f64> = probes
        .iter()
        .map(|&np| {
            set(&index, np);
            let result = index.search(&data.queries, K).unwrap();
            let labels: Vec<i64> = result
                .labels
                .iter()
                .map(|l| l.get().map_or(-1, |v| v as i64))
                .collect();
            recall(exact, &labels)
        })
        .collect();
    let time_pq = |np: usize, q: &[f32]| {
        set(&index, np);
        let t = Instant::now();
        index.search(q, K).unwrap();
        t.elapsed().as_secs_f64()
    };
    let cells = ratio_cells(flat, time_pq, probes, data, false);
    println!("| nprobe | recall@20 | batch 64: IVF-PQ / flat | batch 1024: IVF-PQ / flat |");
    println!("|---|---|---|---|");
    for ((np, r), cell) in probes.iter().zip(&recalls).zip(&cells) {
        println!("| {np} | {r:.4} |{cell}");
    }
}

/// The Dz = 1536 set; with `pq`, FAISS's IVF-PQ beside it (about ten
/// minutes of k-means and encoding, for an index the plugin does not offer).
fn wide_study(probes: &[usize], pq: bool) {
    let wide = mixture(200_000, 1536, 2);
    let (mut flat, exact) = study(&wide, &[1024], probes);
    if !pq {
        println!("(IVF-PQ left out: OODTOOL_KNN_SCALE=wide runs it)");
        return;
    }
    for nlist_m in [(1024, 96), (1024, 192)] {
        pq_study(&wide, &mut flat, &exact, nlist_m, &probes[..3]);
    }
}

/// The detector through the real plugin: fit, state size, save, load.
fn detector(data: &Data, json: &str) {
    let registry = registry_in(&[profile_dir()]);
    let lib = registry
        .get("knn")
        .expect("the knn plugin is built (make bench builds it)");
    let n = data.n();
    let set = Set {
        n,
        dz: data.dz,
        du: 1,
        z: data.refs.clone(),
        u: vec![0.0; n],
        z_pred: data.refs.clone(),
    };
    let mut d = lib.create(json).expect("config");
    let t = Instant::now();
    d.fit(&set.view(), 0, &mut NoProgress).expect("fit");
    let fit = t.elapsed().as_secs_f64();
    drop(set);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.bin");
    let t = Instant::now();
    std::fs::write(&path, d.save().expect("save")).unwrap();
    let save = t.elapsed().as_secs_f64();
    let size = std::fs::metadata(&path).unwrap().len();
    drop(d);
    let t = Instant::now();
    let bytes = std::fs::read(&path).unwrap();
    let mut again = lib.create(json).expect("config");
    again.load(&bytes).expect("load");
    let load = t.elapsed().as_secs_f64();
    println!(
        "detector {json}: fit {fit:.2} s, state {:.0} MB, save {save:.2} s, load {load:.2} s",
        mb(size)
    );
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let mode = std::env::var("OODTOOL_KNN_SCALE").unwrap_or_default();
    let small = mode == "small";
    let probes = [4usize, 8, 16, 32, 64];
    println!("# kNN at scale (k = {K}, {ROUNDS} interleaved rounds)");
    if mode == "wide" {
        wide_study(&probes, true);
        return;
    }
    if mode == "dubins" {
        dubins_study(&probes);
        return;
    }
    if small {
        let data = mixture(100_000, 64, 1);
        study(&data, &[256, 1024], &probes);
        detector(
            &data,
            r#"{"index": "ivf", "nlist": 1024, "train_size": 65536}"#,
        );
        return;
    }
    let data = mixture(1_000_000, 64, 1);
    study(&data, &[1024, 4096], &probes);
    detector(&data, r#"{"index": "flat"}"#);
    detector(
        &data,
        r#"{"index": "ivf", "nlist": 4096, "train_size": 262144}"#,
    );
    drop(data);
    dubins_study(&probes);
    wide_study(&probes, false);
}

/// The Dubins set, at the default cell count, when `OODTOOL_KNN_DUBINS`
/// names it.
fn dubins_study(probes: &[usize]) {
    let Ok(path) = std::env::var("OODTOOL_KNN_DUBINS") else {
        println!("(no Dubins set: OODTOOL_KNN_DUBINS names none; make bench makes one)");
        return;
    };
    if let Some(data) = dubins(&path) {
        let nlist = ((data.n() as f64).sqrt() * 4.0) as usize;
        study(&data, &[nlist], probes);
    }
}
