//! One opened filter serves many threads without copying its fitted state:
//! eight planner threads on a kNN filter whose index holds over 100 MB
//! grow the resident memory by less than a tenth of the index. A test
//! binary of its own, so that no other test's memory is counted.

use oodtool::filter::Candidates;
use oodtool::Alpha;
use oodtool_tests::{encoded_fixture, fitted_filter_on, profile_dir, Set};

fn resident_bytes() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    let pages: f64 = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    // SAFETY: sysconf reads a constant.
    pages * unsafe { libc::sysconf(libc::_SC_PAGESIZE) } as f64
}

#[test]
fn eight_threads_share_one_large_knn_index() {
    let (data, _) = encoded_fixture("mlp");
    let (dz, du) = (data.dz, data.du);
    // 3.3 million reference successors of Dz = 8: 105 MB of index.
    let n_ref = 3_300_000;
    let index_bytes = (n_ref * dz * 4) as f64;
    assert!(index_bytes > 100e6);
    let cal = data.clone();
    let filter = {
        let train = Set::gaussian(n_ref, dz, du, 0.0, 1).with_successors("mlp");
        let dirs = [profile_dir()];
        fitted_filter_on("mlp", "knn", r#"{"k": 20}"#, &dirs, &[0.1], &train, &cal)
    };
    let alpha = Alpha::new(0.1).unwrap();
    let step = |i: usize| {
        filter
            .filter(
                &data.z[i * dz..(i + 1) * dz],
                &data.u[i * du..(i + 1) * du],
                &Candidates::Uniform {
                    k: 16,
                    seed: i as u64,
                },
                alpha,
            )
            .unwrap()
    };
    step(0);
    let before = resident_bytes();
    std::thread::scope(|scope| {
        for t in 0..8 {
            let step = &step;
            scope.spawn(move || {
                for j in 0..3 {
                    step(t * 3 + j);
                }
            });
        }
    });
    let grown = resident_bytes() - before;
    eprintln!(
        "resident memory grew by {:.2} MB with 8 threads on a {:.0} MB index",
        grown / 1e6,
        index_bytes / 1e6
    );
    assert!(
        grown < 0.1 * index_bytes,
        "resident memory grew by {:.1} MB with 8 threads on a {:.0} MB index",
        grown / 1e6,
        index_bytes / 1e6
    );
}
