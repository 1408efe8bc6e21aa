//! Nothing spins between control steps: after a filter call, the process
//! uses almost no CPU while the planner sleeps. A test binary of its own,
//! so that no other test's work is counted.

use std::time::{Duration, Instant};

use oodtool::filter::{Candidates, Filter};
use oodtool::Alpha;
use oodtool_tests::{encoded_fixture, fitted_filter, profile_dir};

/// CPU time of the whole process (every thread), in seconds.
fn process_cpu() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: writes one timespec we own.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0);
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Control steps for a while, then the CPU used during a 100 ms sleep.
///
/// The steps go on for 300 ms after open: OpenBLAS, which FAISS links,
/// starts its worker when the plugin is loaded and that worker spins for
/// about 0.1 s once, before its first sleep; it is not woken again.
fn idle_cpu_after_a_call(f: &Filter, opened: Instant) -> f64 {
    let (set, _) = encoded_fixture("mlp");
    let alpha = Alpha::new(0.1).unwrap();
    let mut calls = 0;
    while calls < 20 || opened.elapsed() < Duration::from_millis(300) {
        let i = calls % 100;
        f.filter(
            &set.z[i * 8..(i + 1) * 8],
            &set.u[i * 2..(i + 1) * 2],
            &Candidates::Uniform {
                k: 64,
                seed: i as u64,
            },
            alpha,
        )
        .unwrap();
        calls += 1;
    }
    let before = process_cpu();
    std::thread::sleep(Duration::from_millis(100));
    process_cpu() - before
}

#[test]
fn no_surrogate_leaves_a_thread_spinning() {
    let dirs = [profile_dir()];
    for (plugin, config) in [
        ("knn", r#"{"k": 5}"#),
        ("fm", r#"{"width": 32, "depth": 2, "epochs": 3}"#),
        ("ensemble", r#"{"members": 4, "width": 16, "epochs": 3}"#),
    ] {
        let opened = Instant::now();
        let f = fitted_filter("mlp", plugin, config, &dirs, &[0.1]);
        let used = idle_cpu_after_a_call(&f, opened);
        eprintln!(
            "{plugin}: {:.3} ms of CPU during a 100 ms sleep",
            used * 1e3
        );
        assert!(
            used < 0.005,
            "{plugin}: {:.2} ms of CPU during a 100 ms sleep",
            used * 1e3
        );
    }
}
