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

#[test]
fn ivf_index_round_trips_and_stays_close_to_exact() {
    let mut rng = StdRng::seed_from_u64(9);
    let (n, m, dz, du) = (4000, 100, 8, 1);
    let (z, u, zp) = (
        gaussian(&mut rng, n * dz),
        gaussian(&mut rng, n * du),
        gaussian(&mut rng, n * dz),
    );
    let train = Transitions::new(n, dz, du, &z, &u, &zp).unwrap();
    let (qz, qu, qp) = (
        gaussian(&mut rng, m * dz),
        gaussian(&mut rng, m * du),
        gaussian(&mut rng, m * dz),
    );
    let queries = Transitions::new(m, dz, du, &qz, &qu, &qp).unwrap();
    let rt = testing::check_roundtrip::<KnnSurrogate>(
        r#"{"k": 10, "index": "ivf", "nlist": 32, "nprobe": 32}"#,
        &train,
        &queries,
        0,
    )
    .unwrap();
    // Probing every cell makes IVF exact.
    for i in 0..m {
        let want = brute_force(&zp, queries.z_pred_row(i), dz, 10);
        assert!((f64::from(rt.scores[i]) - want).abs() < 1e-4 * want.max(1.0));
    }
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
