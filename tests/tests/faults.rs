//! Fault injection on the filter path: a plugin (tests/fixtures/faulty-plugin,
//! through the real loader) that errors, panics, scores NaN or +inf, or
//! sleeps on the transitions whose first control exceeds 0.9. Each gives a
//! fail-closed decision with the reason in its warnings, never a crash and
//! never a "safe" verdict; with a deadline, a sleeping plugin costs the
//! planner the deadline, not the sleep. A plugin cannot return the wrong
//! number of scores: the host hands it a buffer of one per transition.

use std::time::{Duration, Instant};

use oodtool::filter::{Candidates, FitSpec, Warning};
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::{Alpha, Filter, FilterOptions};
use oodtool_tests::{fixtures_dir, model_fixture, registry_in, Set};

/// Transitions whose controls stay within [-0.5, 0.5], so that fitting and
/// calibration never reach the trigger, with the bundle's own successors.
fn quiet(n: usize, seed: u64, bundle: &mut Bundle) -> Set {
    let mut s = Set::gaussian(n, 4, 2, 0.0, seed);
    s.u.iter_mut().for_each(|u| *u = u.clamp(-0.5, 0.5));
    s.z_pred = bundle.predict(n, &s.z, &s.u).unwrap();
    s
}

fn filter(fault: &str, deadline: Option<Duration>) -> Filter {
    let dirs = [fixtures_dir()];
    let registry = registry_in(&dirs);
    let lib = registry.get("faulty").expect("the faulty fixture plugin");
    let mut bundle = Bundle::open(&model_fixture("linear"), BundleOptions::default()).unwrap();
    let (train, cal) = (quiet(200, 1, &mut bundle), quiet(99, 2, &mut bundle));
    let config = format!(r#"{{"fault": "{fault}", "sleep_ms": 3000}}"#);
    let options = FilterOptions {
        deadline,
        ..FilterOptions::with_plugin_dirs(dirs.iter().map(|d| d.to_path_buf()))
    };
    Filter::fit(
        bundle,
        lib,
        FitSpec {
            config: &config,
            seed: 0,
            train: train.view(),
            calibration: cal.view(),
            alphas: &[Alpha::new(0.1).unwrap()],
        },
        &options,
    )
    .expect("fit the faulty filter")
}

fn unscored(warnings: &[Warning]) -> String {
    warnings
        .iter()
        .find_map(|w| match w {
            Warning::Unscored { first_error, .. } => Some(first_error.clone().unwrap_or_default()),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no unscored warning in {warnings:?}"))
}

/// The tests of this file one at a time: one of them counts threads.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

const Z: [f32; 4] = [0.1, -0.2, 0.3, 0.0];
/// The reference triggers the fault; the second candidate does not.
const U_REF: [f32; 2] = [0.95, 0.0];
const CANDIDATES: [f32; 4] = [0.99, 0.0, 0.0, 0.0];

#[test]
fn every_fault_fails_closed_with_its_reason() {
    let _one = serial();
    let alpha = Alpha::new(0.1).unwrap();
    for (fault, reason) in [
        ("error", "injected error"),
        ("panic", "injected panic"),
        ("nan", "NaN"),
    ] {
        let f = filter(fault, None);
        let d = f
            .filter(&Z, &U_REF, &Candidates::Explicit(&CANDIDATES), alpha)
            .unwrap();
        assert!(d.reference_rejected, "{fault}: the reference was kept");
        assert!(
            d.reference_score.is_infinite() || d.reference_score.is_nan(),
            "{fault}"
        );
        if fault == "panic" {
            // A panicked instance is never trusted again, not even for the
            // healthy candidate of the same call.
            assert!(d.all_ood, "{fault}");
        } else {
            assert!(
                !d.all_ood,
                "{fault}: the healthy candidate should be chosen"
            );
            assert_eq!(d.control, vec![0.0, 0.0], "{fault}");
        }
        let why = unscored(&d.warnings);
        assert!(why.contains(reason), "{fault}: {why}");
        // Every candidate faulty: all OOD, never a safe verdict.
        let d = f
            .filter(
                &Z,
                &U_REF,
                &Candidates::Explicit(&[0.99, 0.0, 0.97, 0.1]),
                alpha,
            )
            .unwrap();
        assert!(d.reference_rejected && d.all_ood, "{fault}");
        let s = f
            .score_controls(&Z, &Candidates::Explicit(&[0.95, 0.0, 0.0, 0.0]), alpha)
            .unwrap();
        let healthy_ood = fault == "panic";
        assert_eq!(s.ood, vec![true, healthy_ood], "{fault}");
        let a = f
            .in_avoid_set(&Z, &Candidates::Explicit(&[0.99, 0.0]), alpha)
            .unwrap();
        assert!(a.in_avoid_set, "{fault}");
    }
    // An infinite score is a score: above every tau, so rejected.
    let f = filter("inf", None);
    let d = f
        .filter(&Z, &U_REF, &Candidates::Explicit(&CANDIDATES), alpha)
        .unwrap();
    assert!(d.reference_rejected);
    assert_eq!(d.control, vec![0.0, 0.0]);
    // After a panic the instance is never trusted again.
    let f = filter("panic", None);
    f.filter(&Z, &U_REF, &Candidates::Explicit(&CANDIDATES), alpha)
        .unwrap();
    assert!(f.plugin_panicked().is_some());
    let d = f
        .filter(&Z, &[0.0, 0.0], &Candidates::Explicit(&[0.0, 0.0]), alpha)
        .unwrap();
    assert!(d.reference_rejected && d.all_ood);
}

#[test]
fn a_sleeping_plugin_costs_the_deadline_then_the_filter_fails_closed() {
    let _one = serial();
    let alpha = Alpha::new(0.1).unwrap();
    let f = filter("sleep", Some(Duration::from_millis(200)));
    // Healthy calls go through the worker within the deadline.
    let d = f
        .filter(&Z, &[0.0, 0.0], &Candidates::Explicit(&[0.1, 0.0]), alpha)
        .unwrap();
    assert!(
        d.warnings
            .iter()
            .all(|w| !matches!(w, Warning::Unscored { .. })),
        "{:?}",
        d.warnings
    );
    let t0 = Instant::now();
    let d = f
        .filter(&Z, &U_REF, &Candidates::Explicit(&CANDIDATES), alpha)
        .unwrap();
    let waited = t0.elapsed();
    assert!(
        waited < Duration::from_millis(1500),
        "waited {waited:?}, the plugin sleeps 3 s"
    );
    assert!(
        d.reference_rejected && d.all_ood,
        "a missed deadline must fail closed"
    );
    assert!(
        unscored(&d.warnings).contains("deadline"),
        "{:?}",
        d.warnings
    );
    assert!(f.missed_deadline());
    // From then on every call fails closed at once, healthy or not.
    let t0 = Instant::now();
    let d = f
        .filter(&Z, &[0.0, 0.0], &Candidates::Explicit(&[0.1, 0.0]), alpha)
        .unwrap();
    assert!(t0.elapsed() < Duration::from_millis(150));
    assert!(d.reference_rejected && d.all_ood);
    assert!(
        unscored(&d.warnings).contains("unusable"),
        "{:?}",
        d.warnings
    );
}

#[test]
fn without_a_deadline_no_worker_is_started_and_with_one_only_one() {
    let _one = serial();
    let threads = || {
        std::fs::read_dir("/proc/self/task")
            .map(|d| d.count())
            .unwrap_or(0)
    };
    let alpha = Alpha::new(0.1).unwrap();
    let f = filter("none", Some(Duration::from_secs(5)));
    let before = threads();
    for _ in 0..20 {
        f.filter(&Z, &[0.0, 0.0], &Candidates::Explicit(&[0.1, 0.0]), alpha)
            .unwrap();
    }
    // At most as many: a worker left by an earlier test may end meanwhile.
    assert!(threads() <= before, "a thread per call");
    let g = filter("none", None);
    g.filter(&Z, &[0.0, 0.0], &Candidates::Explicit(&[0.1, 0.0]), alpha)
        .unwrap();
    assert!(
        threads() <= before,
        "a filter without a deadline started a thread"
    );
    let mut bundle = Bundle::open(&model_fixture("linear"), BundleOptions::default()).unwrap();
    let (train, cal) = (quiet(50, 3, &mut bundle), quiet(20, 4, &mut bundle));
    let e = Filter::fit(
        bundle,
        registry_in(&[fixtures_dir()]).get("faulty").unwrap(),
        FitSpec {
            config: "{}",
            seed: 0,
            train: train.view(),
            calibration: cal.view(),
            alphas: &[alpha],
        },
        &FilterOptions {
            deadline: Some(Duration::ZERO),
            ..FilterOptions::with_plugin_dirs([fixtures_dir()])
        },
    )
    .err()
    .expect("a zero deadline is refused");
    assert!(e.to_string().contains("deadline"), "{e}");
}
