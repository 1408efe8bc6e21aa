//! kNN scores through the real ABI (in-process) against a brute-force oracle.

use oodtool_knn::KnnSurrogate;
use oodtool_sdk::{testing, ErrorKind, Transitions};
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

fn gaussian(rng: &mut StdRng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect()
}

fn brute_force(reference: &[f32], query: &[f32], dz: usize, k: usize) -> f64 {
    let mut d: Vec<f64> = reference
        .chunks_exact(dz)
        .map(|r| {
            r.iter()
                .zip(query)
                .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    d.sort_by(|a, b| a.partial_cmp(b).unwrap());
    d[..k].iter().sum::<f64>() / k as f64
}

#[test]
fn flat_index_matches_brute_force() {
    for (seed, dz, k) in [
        (1u64, 2usize, 1usize),
        (2, 8, 5),
        (3, 16, 20),
        (4, 64, 20),
        (5, 33, 50),
    ] {
        let mut rng = StdRng::seed_from_u64(seed);
        let (n, m, du) = (600, 80, 2);
        let (z, u, zp) = (
            gaussian(&mut rng, n * dz),
            gaussian(&mut rng, n * du),
            gaussian(&mut rng, n * dz),
        );
        let train = Transitions::new(n, dz, du, &z, &u, &zp).unwrap();
        let (qz, qu) = (gaussian(&mut rng, m * dz), gaussian(&mut rng, m * du));
        let qp: Vec<f32> = gaussian(&mut rng, m * dz).iter().map(|v| v * 1.5).collect();
        let queries = Transitions::new(m, dz, du, &qz, &qu, &qp).unwrap();

        let cfg = format!("{{\"k\": {k}}}");
        let rt = testing::check_roundtrip::<KnnSurrogate>(&cfg, &train, &queries, 0).unwrap();
        for i in 0..m {
            let want = brute_force(&zp, queries.z_pred_row(i), dz, k);
            let got = f64::from(rt.scores[i]);
            assert!(
                (got - want).abs() <= 1e-4 * want.max(1.0),
                "dz={dz} k={k} query {i}: faiss {got} vs brute force {want}"
            );
        }
    }
}

/// `n` Gaussian reference successors and `m` Gaussian queries of `dz`
/// dimensions (controls and latents zero: the kNN score reads z_pred only).
struct Case {
    m: usize,
    dz: usize,
    zp: Vec<f32>,
    q: Vec<f32>,
    zeros: Vec<f32>,
}

impl Case {
    fn new(n: usize, m: usize, dz: usize, seed: u64) -> Case {
        let mut rng = StdRng::seed_from_u64(seed);
        let zp = gaussian(&mut rng, n * dz);
        let q = gaussian(&mut rng, m * dz);
        let zeros = vec![0.0f32; n.max(m) * dz];
        Case {
            m,
            dz,
            zp,
            q,
            zeros,
        }
    }

    fn train(&self) -> Transitions<'_> {
        let n = self.zp.len() / self.dz;
        Transitions::new(
            n,
            self.dz,
            1,
            &self.zeros[..n * self.dz],
            &self.zeros[..n],
            &self.zp,
        )
        .unwrap()
    }

    fn queries(&self) -> Transitions<'_> {
        let m = self.m;
        Transitions::new(
            m,
            self.dz,
            1,
            &self.zeros[..m * self.dz],
            &self.zeros[..m],
            &self.q,
        )
        .unwrap()
    }

    /// Scores under `cfg` through a fit, save and reload (check_roundtrip
    /// asserts that the reload scores as the fit did).
    fn roundtrip(&self, cfg: &str) -> Vec<f32> {
        testing::check_roundtrip::<KnnSurrogate>(cfg, &self.train(), &self.queries(), 0)
            .unwrap()
            .scores
    }

    /// Every score is the brute-force mean distance to the k nearest.
    fn assert_exact(&self, scores: &[f32], k: usize) {
        let queries = self.queries();
        for (i, got) in scores.iter().enumerate() {
            let want = brute_force(&self.zp, queries.z_pred_row(i), self.dz, k);
            assert!(
                (f64::from(*got) - want).abs() < 1e-4 * want.max(1.0),
                "query {i}: {got} vs brute force {want}"
            );
        }
    }
}

#[test]
fn ivf_index_round_trips_and_stays_close_to_exact() {
    // Probing every one of the 32 cells makes IVF exact.
    let case = Case::new(4000, 100, 8, 9);
    let scores = case.roundtrip(r#"{"k": 10, "index": "ivf", "nlist": 32, "nprobe": 32}"#);
    case.assert_exact(&scores, 10);
}

#[test]
fn config_errors_name_the_key() {
    let lib = testing::in_process::<KnnSurrogate>().unwrap();
    let e = lib.create(r#"{"k": 0}"#).err().unwrap();
    assert_eq!(e.kind, ErrorKind::Config);
    assert!(e.message.contains("`k`"), "{e}");
    let e = lib.create(r#"{"kk": 3}"#).err().unwrap();
    assert_eq!(e.kind, ErrorKind::Config);
    assert!(e.message.contains("kk"), "{e}");
    let e = lib.create(r#"{"index": "hnsw"}"#).err().unwrap();
    assert!(e.message.contains("hnsw"), "{e}");
}

#[test]
fn too_few_reference_points_is_a_data_error() {
    let lib = testing::in_process::<KnnSurrogate>().unwrap();
    let mut s = lib.create("").unwrap();
    let v = vec![0.0f32; 5 * 2];
    let t = Transitions::new(5, 2, 2, &v, &v, &v).unwrap();
    let e = s.fit(&t, 0, &mut oodtool_sdk::NoProgress).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Data);
    assert!(e.message.contains("k = 20"), "{e}");
}

#[test]
fn exclude_self_leaves_each_reference_point_out_of_its_own_neighbours() {
    let mut rng = StdRng::seed_from_u64(21);
    let (n, dz, k) = (300, 6, 7);
    let zp = gaussian(&mut rng, n * dz);
    let u = vec![0.0; n];
    let set = Transitions::new(n, dz, 1, &zp, &u, &zp).unwrap();
    let rt = testing::check_roundtrip::<KnnSurrogate>(
        &format!("{{\"k\": {k}, \"exclude_self\": true}}"),
        &set,
        &set,
        0,
    )
    .unwrap();
    for i in 0..n {
        let others: Vec<f32> = (0..n)
            .filter(|&j| j != i)
            .flat_map(|j| zp[j * dz..(j + 1) * dz].to_vec())
            .collect();
        let want = brute_force(&others, set.z_pred_row(i), dz, k);
        assert!(
            (f64::from(rt.scores[i]) - want).abs() <= 1e-4 * want.max(1.0),
            "row {i}: {} vs {want}",
            rt.scores[i]
        );
    }
}

#[test]
fn ivf_trained_on_a_sample_round_trips_and_a_too_small_sample_is_refused() {
    // One probe a query: the scores show which centroids k-means found.
    let cfg = |train: usize| {
        format!(r#"{{"index": "ivf", "nlist": 32, "nprobe": 1, "train_size": {train}}}"#)
    };
    let case = Case::new(4000, 40, 8, 11);
    let all = case.roundtrip(&cfg(0));
    assert_eq!(case.roundtrip(&cfg(4000)), all);
    assert_ne!(case.roundtrip(&cfg(39 * 32)), all);
    let v = vec![0.5f32; 4000 * 2];
    let train = Transitions::new(4000, 2, 2, &v, &v, &v).unwrap();
    let lib = testing::in_process::<KnnSurrogate>().unwrap();
    let mut s = lib.create(&cfg(39 * 32 - 1)).unwrap();
    let e = s.fit(&train, 0, &mut oodtool_sdk::NoProgress).unwrap_err();
    assert_eq!(e.kind, ErrorKind::Config);
    assert!(e.message.contains("train_size"), "{e}");
}

#[test]
fn auto_index_is_flat_below_its_threshold_and_ivf_trained_on_64_rows_a_cell_from_it() {
    let below = Case::new(oodtool_knn::AUTO_IVF_FROM - 1, 40, 2, 1);
    assert_eq!(
        below.roundtrip(r#"{"index": "auto"}"#),
        below.roundtrip(r#"{"index": "flat"}"#)
    );
    let at = oodtool_knn::AUTO_IVF_FROM;
    let nlist = ((at as f64).sqrt() * 4.0).round() as usize;
    // One probe a query makes the IVF index visibly approximate.
    let ivf = format!(
        r#"{{"index": "ivf", "nprobe": 1, "train_size": {}}}"#,
        64 * nlist
    );
    let case = Case::new(at, 40, 2, 2);
    let auto = case.roundtrip(r#"{"index": "auto", "nprobe": 1}"#);
    assert_eq!(auto, case.roundtrip(&ivf));
    assert_ne!(auto, case.roundtrip(r#"{"index": "flat"}"#));
}

#[test]
fn an_ivf_state_keeps_its_centroids_a_reload_uses_them_and_the_first_format_still_loads() {
    let case = Case::new(3000, 60, 4, 12);
    let (train, queries, m, dz) = (case.train(), case.queries(), case.m, case.dz);
    let lib = testing::in_process::<KnnSurrogate>().unwrap();
    // One probe of 64 cells: a different index would score differently.
    let cfg = r#"{"index": "ivf", "nlist": 64, "nprobe": 1}"#;
    let scores = |s: &mut oodtool_sdk::SurrogateInstance| {
        let mut out = vec![0.0f32; m];
        s.score(&queries, &mut out).unwrap();
        out
    };
    let mut fitted = lib.create(cfg).unwrap();
    fitted.fit(&train, 0, &mut oodtool_sdk::NoProgress).unwrap();
    let want = scores(&mut fitted);
    let v2 = fitted.save().unwrap();
    assert_eq!(&v2[..8], b"OODKNN02");
    let count = u64::from_le_bytes(v2[16..24].try_into().unwrap()) as usize;
    assert_eq!(count, 64);
    let mut reloaded = lib.create(cfg).unwrap();
    reloaded.load(&v2).unwrap();
    assert_eq!(scores(&mut reloaded), want);
    // The first format: the references alone, the index retrained.
    let mut v1 = b"OODKNN01".to_vec();
    v1.extend_from_slice(&v2[8..16]);
    v1.extend_from_slice(&v2[24 + count * dz * 4..]);
    let mut old = lib.create(cfg).unwrap();
    old.load(&v1).unwrap();
    assert_eq!(scores(&mut old), want);
    // Centroids for another cell count than the config's are refused.
    let mut other = lib
        .create(r#"{"index": "ivf", "nlist": 32, "nprobe": 1}"#)
        .unwrap();
    let e = other.load(&v2).unwrap_err();
    assert_eq!(e.kind, ErrorKind::State);
    assert!(e.message.contains("64 IVF centroids"), "{e}");
    let e = lib
        .create(r#"{"index": "flat"}"#)
        .unwrap()
        .load(&v2)
        .unwrap_err();
    assert!(e.message.contains("flat"), "{e}");
    // A reload uses the saved centroids rather than training again: with
    // every centroid but the first moved far away, all references fall in
    // its cell, one probe finds every neighbour, and the scores become
    // exact, which k-means run again would not give.
    let mut moved = v2.clone();
    for c in 1..count {
        for j in 0..dz {
            let at = 24 + (c * dz + j) * 4;
            moved[at..at + 4].copy_from_slice(&1e6f32.to_le_bytes());
        }
    }
    let mut far = lib.create(cfg).unwrap();
    far.load(&moved).unwrap();
    let exact = scores(&mut far);
    assert_ne!(exact, want);
    case.assert_exact(&exact, 20);
}
