//! The ensemble plugin through the real ABI, in-process.

use oodtool_ensemble::Ensemble;
use oodtool_sdk::{testing, ErrorKind, Transitions};
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

struct Set {
    n: usize,
    z: Vec<f32>,
    u: Vec<f32>,
    zp: Vec<f32>,
}

const DZ: usize = 3;
const DU: usize = 1;

fn set(n: usize, offset: f32, seed: u64) -> Set {
    let mut rng = StdRng::seed_from_u64(seed);
    let z: Vec<f32> = (0..n * DZ)
        .map(|_| rng.sample::<f32, _>(StandardNormal) + offset)
        .collect();
    let u: Vec<f32> = (0..n * DU).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let zp = (0..n * DZ)
        .map(|i| 0.8 * z[i] + 0.5 * u[i / DZ] + 0.05 * rng.sample::<f32, _>(StandardNormal))
        .collect();
    Set { n, z, u, zp }
}

impl Set {
    fn view(&self) -> Transitions<'_> {
        Transitions::new(self.n, DZ, DU, &self.z, &self.u, &self.zp).unwrap()
    }
}

const CONFIG: &str =
    r#"{"members": 5, "width": 32, "epochs": 40, "batch": 128, "learning_rate": 0.003}"#;

#[test]
fn disagreement_rises_away_from_the_training_support_and_reloads_identically() {
    let train = set(1500, 0.0, 1);
    let mut means = Vec::new();
    for (k, offset) in [0.0f32, 2.0, 4.0, 8.0].into_iter().enumerate() {
        let q = set(200, offset, 10 + k as u64);
        let rt = testing::check_roundtrip::<Ensemble>(CONFIG, &train.view(), &q.view(), 3).unwrap();
        means.push(rt.scores.iter().map(|&s| f64::from(s)).sum::<f64>() / q.n as f64);
    }
    for w in means.windows(2) {
        assert!(w[1] > w[0], "mean JRD by distance: {means:?}");
    }
}

#[test]
fn training_is_seeded() {
    let train = set(400, 0.0, 2);
    let q = set(50, 1.0, 3);
    let cfg = r#"{"members": 3, "width": 16, "epochs": 5}"#;
    let a = testing::check_roundtrip::<Ensemble>(cfg, &train.view(), &q.view(), 9).unwrap();
    let b = testing::check_roundtrip::<Ensemble>(cfg, &train.view(), &q.view(), 9).unwrap();
    let c = testing::check_roundtrip::<Ensemble>(cfg, &train.view(), &q.view(), 10).unwrap();
    assert_eq!(a.scores, b.scores);
    assert_ne!(a.scores, c.scores);
}

#[test]
fn log_score_keeps_the_ranking() {
    let train = set(400, 0.0, 4);
    let q = set(60, 2.0, 5);
    let plain = testing::check_roundtrip::<Ensemble>(
        r#"{"members": 3, "width": 16, "epochs": 5}"#,
        &train.view(),
        &q.view(),
        1,
    )
    .unwrap();
    let logged = testing::check_roundtrip::<Ensemble>(
        r#"{"members": 3, "width": 16, "epochs": 5, "log_score": true}"#,
        &train.view(),
        &q.view(),
        1,
    )
    .unwrap();
    for i in 0..q.n {
        assert!(logged.scores[i].is_finite());
        let want = f64::from(plain.scores[i]).max(1e-12).ln();
        assert!((f64::from(logged.scores[i]) - want).abs() < 1e-4 * want.abs().max(1.0));
    }
}

#[test]
fn bad_config_names_the_key() {
    let lib = testing::in_process::<Ensemble>().unwrap();
    for (cfg, key) in [
        (r#"{"members": 1}"#, "members"),
        (r#"{"width": 0}"#, "width"),
        (r#"{"width": -3}"#, "width"),
        (r#"{"learning_rate": -1}"#, "learning_rate"),
        (r#"{"depthh": 2}"#, "depthh"),
    ] {
        let e = lib.create(cfg).err().unwrap();
        assert_eq!(e.kind, ErrorKind::Config, "{cfg}");
        assert!(e.message.contains(key), "{cfg}: {e}");
    }
}

/// Training splits each batch's blocks between the threads and scoring the
/// batch's rows: one thread scores the whole batch in one session, three
/// split a batch of 333 rows.
#[test]
fn threads_change_neither_the_trained_state_nor_the_scores() {
    let train = set(900, 0.0, 4);
    let q = set(333, 1.0, 5);
    let run = |threads: usize| {
        let cfg = format!(r#"{{"members": 3, "width": 16, "epochs": 4, "threads": {threads}}}"#);
        testing::fit_and_score::<Ensemble>(&cfg, &train.view(), &q.view(), 7).unwrap()
    };
    let (one, three) = (run(1), run(3));
    assert!(
        one.state == three.state,
        "the trained state depends on the threads"
    );
    for (a, b) in one.scores.iter().zip(&three.scores) {
        // ONNX Runtime's GEMM may round a row differently by batch size.
        assert!((a - b).abs() <= 1e-6 * a.abs().max(1.0), "{a} vs {b}");
    }
}
