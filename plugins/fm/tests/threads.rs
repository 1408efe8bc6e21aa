//! The flow-matching plugin's threads: training splits each batch's blocks
//! between them, the proxy score the batch's rows between single-threaded
//! ONNX Runtime sessions. One thread scores the whole batch in one session
//! and three split it; the results must agree.

use oodtool_fm::FlowMatching;
use oodtool_sdk::{testing, Transitions};
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

#[test]
fn threads_change_neither_the_trained_state_nor_the_scores() {
    let (dz, du) = (4, 2);
    let mut rng = StdRng::seed_from_u64(8);
    let mut draw = |n: usize, w: usize, shift: f32| -> Vec<f32> {
        (0..n * w)
            .map(|_| shift + rng.sample::<f32, _>(StandardNormal))
            .collect()
    };
    let (n, nq) = (900, 333);
    let (z, u, zp) = (draw(n, dz, 0.0), draw(n, du, 0.0), draw(n, dz, 0.0));
    let (qz, qu, qzp) = (draw(nq, dz, 0.5), draw(nq, du, 0.0), draw(nq, dz, 1.0));
    let train = Transitions::new(n, dz, du, &z, &u, &zp).unwrap();
    let q = Transitions::new(nq, dz, du, &qz, &qu, &qzp).unwrap();
    let run = |threads: usize| {
        let cfg = format!(r#"{{"width": 32, "depth": 2, "epochs": 3, "threads": {threads}}}"#);
        testing::fit_and_score::<FlowMatching>(&cfg, &train, &q, 3).unwrap()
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
