//! One filter shared by many planner threads gives exactly one thread's answers.

use oodtool::filter::{Candidates, Decision, Filter};
use oodtool::Alpha;
use oodtool_tests::{encoded_fixture, fitted_filter, profile_dir, Set};

/// A single-state filter call and a four-state batch starting at state i.
fn answer(f: &Filter, set: &Set, i: usize) -> (Decision, Vec<Decision>) {
    let (dz, du) = (set.dz, set.du);
    let alpha = Alpha::new(0.1).unwrap();
    let one = f
        .filter(
            &set.z[i * dz..(i + 1) * dz],
            &set.u[i * du..(i + 1) * du],
            &Candidates::Uniform {
                k: 16,
                seed: i as u64,
            },
            alpha,
        )
        .unwrap();
    let batch = f
        .filter_batch(
            &set.z[i * dz..(i + 4) * dz],
            &set.u[i * du..(i + 4) * du],
            &Candidates::Uniform { k: 8, seed: 3 },
            alpha,
        )
        .unwrap();
    (one, batch)
}

fn same_answers_from_many_threads(plugin: &str, config: &str) {
    let dirs = [profile_dir()];
    let filter = fitted_filter("mlp", plugin, config, &dirs, &[0.1]);
    let (set, _) = encoded_fixture("mlp");
    let states: Vec<usize> = (0..set.n - 4).step_by(3).collect();
    let single: Vec<_> = states.iter().map(|&i| answer(&filter, &set, i)).collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..8)
            .map(|t| {
                let (filter, set, states) = (&filter, &set, &states);
                // Each thread walks the states from its own starting point.
                scope.spawn(move || {
                    (0..states.len())
                        .map(|j| {
                            let k = (j + t * 5) % states.len();
                            (k, answer(filter, set, states[k]))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            for (k, got) in h.join().unwrap() {
                assert_eq!(got, single[k], "state {}", states[k]);
            }
        }
    });
}

#[test]
fn knn_threads_agree_with_one_thread() {
    same_answers_from_many_threads("knn", r#"{"k": 5}"#);
}

#[test]
fn fm_threads_agree_with_one_thread() {
    same_answers_from_many_threads("fm", r#"{"width": 32, "depth": 2, "epochs": 3}"#);
}

#[test]
fn ensemble_threads_agree_with_one_thread() {
    same_answers_from_many_threads("ensemble", r#"{"members": 4, "width": 16, "epochs": 3}"#);
}
