//! What a planner embedding the filter can get wrong, through the Rust API:
//! counts past their caps, shapes that do not fit, controls outside the
//! bounds or not finite, a float32 alpha, and in-memory fits whose
//! `z_pred` is not the bundle's dynamics. Each is refused with a message
//! naming the input, or gets the documented decision; none may abort.

use std::time::Instant;

use oodtool::filter::{
    Candidates, Filter, FilterOptions, FitSpec, Lookahead, OutOfBounds, Rollout, Threads, Warning,
    MAX_CANDIDATES,
};
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::{Alpha, Error};
use oodtool_tests::{
    encoded_fixture, model_fixture, profile_dir, registry_in, split_by_episode, workspace_root,
};

fn alpha() -> Alpha {
    Alpha::new(0.1).unwrap()
}

fn options() -> FilterOptions {
    FilterOptions::with_plugin_dirs([profile_dir()])
}

fn open(options: &FilterOptions) -> oodtool::Result<Filter> {
    Filter::open(
        &model_fixture("mlp"),
        &workspace_root().join("tests/fixtures/detectors/mlp-knn"),
        options,
    )
}

fn usage(e: Error, needles: &[&str]) {
    assert!(matches!(e, Error::Usage(_)), "a usage error: {e:?}");
    let m = e.to_string();
    for n in needles {
        assert!(m.contains(n), "`{n}` not in: {m}");
    }
}

fn state() -> (Vec<f32>, Vec<f32>) {
    let (set, _) = encoded_fixture("mlp");
    (set.z[..set.dz].to_vec(), set.u[..set.du].to_vec())
}

#[test]
fn candidate_counts_past_the_cap_are_refused_in_every_verb_before_anything_is_allocated() {
    let f = open(&options()).unwrap();
    let (z, u) = state();
    let huge = Candidates::Uniform {
        k: 1_000_000_000,
        seed: 0,
    };
    let cap = MAX_CANDIDATES.to_string();
    usage(
        f.filter(&z, &u, &huge, alpha()).unwrap_err(),
        &["1000000000", &cap],
    );
    usage(f.score_controls(&z, &huge, alpha()).unwrap_err(), &[&cap]);
    usage(f.in_avoid_set(&z, &huge, alpha()).unwrap_err(), &[&cap]);
    usage(f.filter_batch(&z, &u, &huge, alpha()).unwrap_err(), &[&cap]);
    let ahead = Lookahead::new(3, Rollout::Held).unwrap();
    usage(
        f.filter_ahead(&z, &u, &huge, alpha(), ahead).unwrap_err(),
        &[&cap],
    );
    usage(huge.count(&f.info().control).unwrap_err(), &[&cap]);
    // At the cap itself the count is answered without drawing anything.
    let at_cap = Candidates::Uniform {
        k: MAX_CANDIDATES,
        seed: 0,
    };
    assert_eq!(at_cap.count(&f.info().control).unwrap(), MAX_CANDIDATES);
    // An explicit set past the cap, and a batch whose states times
    // candidates exceed the batch cap.
    let big = vec![0.0f32; (MAX_CANDIDATES + 1) * 2];
    usage(
        f.filter(&z, &u, &Candidates::Explicit(&big), alpha())
            .unwrap_err(),
        &[&cap],
    );
    let many_z: Vec<f32> = z.iter().copied().cycle().take(z.len() * 64).collect();
    let many_u: Vec<f32> = u.iter().copied().cycle().take(u.len() * 64).collect();
    usage(
        f.filter_batch(&many_z, &many_u, &at_cap, alpha())
            .unwrap_err(),
        &["64 states", "split the batch"],
    );
}

#[test]
fn thread_counts_past_the_cap_are_refused_at_once() {
    let mut o = options();
    o.threads = Threads {
        onnx: 100_000,
        surrogate: 1,
    };
    let start = Instant::now();
    usage(open(&o).err().unwrap(), &["100000", "at most 256 threads"]);
    o.threads = Threads {
        onnx: 1,
        surrogate: 100_000,
    };
    usage(open(&o).err().unwrap(), &["surrogate", "at most 256"]);
    usage(
        Bundle::open(&model_fixture("mlp"), BundleOptions { intra_threads: 257 })
            .err()
            .unwrap(),
        &["257", "at most 256"],
    );
    assert!(
        start.elapsed().as_secs() < 30,
        "refused before any thread starts"
    );
}

#[test]
fn shapes_that_do_not_fit_are_refused_naming_what_was_passed() {
    let f = open(&options()).unwrap();
    let (z, u) = state();
    let cands = Candidates::Uniform { k: 4, seed: 0 };
    // Dz = 8, Du = 2 on the fixture.
    usage(
        f.filter(&z[..5], &u, &cands, alpha()).unwrap_err(),
        &["z holds 5 values", "Dz = 8"],
    );
    usage(
        f.filter(&z, &u[..1], &cands, alpha()).unwrap_err(),
        &["u_ref holds 1 values", "Du = 2"],
    );
    let z3: Vec<f32> = z.iter().copied().cycle().take(3 * 8 - 1).collect();
    usage(
        f.filter_batch(&z3, &[0.0; 6], &cands, alpha()).unwrap_err(),
        &[
            "z holds 23 values",
            "not a whole number of states of Dz = 8",
        ],
    );
    let z2: Vec<f32> = z.iter().copied().cycle().take(2 * 8).collect();
    usage(
        f.filter_batch(&z2, &[0.0; 6], &cands, alpha()).unwrap_err(),
        &["u_ref holds 6 values", "z holds 2 states", "2 controls"],
    );
    usage(
        f.filter(&z, &u, &Candidates::Explicit(&[0.0; 5]), alpha())
            .unwrap_err(),
        &["5 values", "Du = 2"],
    );
}

#[test]
fn a_control_outside_the_bounds_is_ood_by_default_and_scored_only_when_asked() {
    let (z, _) = state();
    let cands = [0.1f32, 0.1, -0.2, 0.3, 5.0, 0.0];
    let explicit = Candidates::Explicit(&cands);
    let strict = open(&options()).unwrap();
    let mut o = options();
    o.out_of_bounds = OutOfBounds::Score;
    let lenient = open(&o).unwrap();

    let outside = [5.0f32, 0.0];
    let d = strict.filter(&z, &outside, &explicit, alpha()).unwrap();
    let s = lenient.filter(&z, &outside, &explicit, alpha()).unwrap();
    assert_eq!(d.reference_score, s.reference_score, "scored alike");
    assert!(d.reference_rejected, "outside the bounds is OOD by default");
    assert!(d.warnings.contains(&Warning::ControlOutOfBounds {
        state: 0,
        candidate: None,
        rejected: true
    }));
    assert!(s.warnings.contains(&Warning::ControlOutOfBounds {
        state: 0,
        candidate: None,
        rejected: false
    }));
    assert_eq!(
        s.reference_rejected,
        s.reference_score > s.tau,
        "asked to score it, the filter goes by the score alone"
    );
    // The out-of-bounds candidate (index 2) is OOD and never the best
    // while an in-bounds one is left.
    let scores = strict.score_controls(&z, &explicit, alpha()).unwrap();
    assert!(scores.ood[2]);
    assert_ne!(d.best_candidate, 2);
    let avoid = strict.in_avoid_set(&z, &explicit, alpha()).unwrap();
    assert_ne!(avoid.best_candidate, 2);
    let ahead = strict
        .filter_ahead(
            &z,
            &outside,
            &explicit,
            alpha(),
            Lookahead::new(2, Rollout::Held).unwrap(),
        )
        .unwrap();
    assert!(ahead.reference_rejected && ahead.candidate_scores[2].is_infinite());
    // Only outside candidates left: every one is OOD, the least bad named.
    let only_outside = [5.0f32, 0.0, -3.0, 0.0];
    let d = strict
        .filter(
            &z,
            &[0.0, 0.0],
            &Candidates::Explicit(&only_outside),
            alpha(),
        )
        .unwrap();
    assert!(d.all_ood);
}

#[test]
fn a_nan_control_is_warned_as_not_finite_and_fails_closed() {
    let f = open(&options()).unwrap();
    let (z, _) = state();
    let d = f
        .filter(
            &z,
            &[f32::NAN, 0.0],
            &Candidates::Uniform { k: 4, seed: 0 },
            alpha(),
        )
        .unwrap();
    assert!(d.reference_rejected && d.reference_score.is_infinite());
    assert!(d.warnings.contains(&Warning::ControlNotFinite {
        state: 0,
        candidate: None
    }));
    assert!(
        !d.warnings
            .iter()
            .any(|w| matches!(w, Warning::ControlOutOfBounds { .. })),
        "NaN is not `outside the bounds`: {:?}",
        d.warnings
    );
    let text = d
        .warnings
        .iter()
        .map(ToString::to_string)
        .collect::<String>();
    assert!(text.contains("NaN or an infinity"), "{text}");
}

#[test]
fn a_float32_alpha_finds_the_level_calibrated_at_its_decimal() {
    let f = open(&options()).unwrap();
    let from_f32 = Alpha::new(f64::from(0.1f32)).unwrap();
    assert_ne!(from_f32.get(), 0.1);
    assert_eq!(
        f.threshold(from_f32).unwrap().tau,
        f.threshold(alpha()).unwrap().tau
    );
    let off = Alpha::new(0.1001).unwrap();
    match f.threshold(off).unwrap_err() {
        Error::AlphaNotCalibrated { alpha, .. } => assert_eq!(alpha, 0.1001),
        e => panic!("not calibrated: {e:?}"),
    }
}

#[test]
fn an_in_memory_fit_refuses_z_pred_that_is_not_the_bundles_dynamics() {
    let (set, episode) = encoded_fixture("mlp");
    let (train, cal) = split_by_episode(&set, &episode);
    let dirs = [profile_dir()];
    let registry = registry_in(&dirs);
    let fit = |train: &oodtool_tests::Set, cal: &oodtool_tests::Set| {
        Filter::fit(
            Bundle::open(&model_fixture("mlp"), BundleOptions::default()).unwrap(),
            registry.get("knn").unwrap(),
            FitSpec {
                config: r#"{"k": 5}"#,
                seed: 0,
                train: train.view(),
                calibration: cal.view(),
                alphas: &[alpha()],
            },
            &FilterOptions::with_plugin_dirs(dirs.clone()),
        )
    };
    assert!(fit(&train, &cal).is_ok());
    // z_pred = z: the successor column filled with the state itself.
    let mut wrong = train.clone();
    wrong.z_pred = wrong.z.clone();
    usage(
        fit(&wrong, &cal).err().unwrap(),
        &["training set's `z_pred`", "dynamics", "rows 0"],
    );
    // One checked row of the calibration set off by a little more than
    // rounding (the check looks at 64 rows spread evenly over the set).
    let m = cal.n.min(64);
    let row = (m / 2) * cal.n / m;
    let mut one = cal.clone();
    one.z_pred[row * cal.dz] += 0.05;
    usage(
        fit(&train, &one).err().unwrap(),
        &["calibration set's `z_pred`", &format!("rows {row})")],
    );
}

#[test]
fn the_sdk_refuses_a_latent_wider_than_its_limit_before_a_plugin_sees_it() {
    use oodtool_sdk::limits::{MAX_CONTROL_WIDTH, MAX_LATENT_WIDTH};
    let dz = MAX_LATENT_WIDTH + 1;
    let z = vec![0.0f32; 2 * dz];
    let u = vec![0.0f32; 2];
    let e = oodtool_sdk::Transitions::new(2, dz, 1, &z, &u, &z).unwrap_err();
    assert!(e.message.contains(&MAX_LATENT_WIDTH.to_string()), "{e:?}");
    let wide_u = vec![0.0f32; 2 * (MAX_CONTROL_WIDTH + 1)];
    let z8 = vec![0.0f32; 16];
    assert!(oodtool_sdk::Transitions::new(2, 8, MAX_CONTROL_WIDTH + 1, &z8, &wide_u, &z8).is_err());
    // The template plugin, fitted from the CLI on such a latent, is never
    // called: the fit is refused and the process exits with a message.
    let dir = tempfile::tempdir().unwrap();
    oodtool_tests::Set::gaussian(3, dz, 1, 0.0, 0).write(&dir.path().join("wide.npz"));
    let o = oodtool_tests::oodtool(
        dir.path(),
        &[
            "fit",
            "--surrogate",
            "mahalanobis",
            "--train",
            "wide.npz",
            "--out",
            "det",
        ],
    );
    let err = oodtool_tests::stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(&MAX_LATENT_WIDTH.to_string()), "{err}");
    assert!(!dir.path().join("det").exists(), "nothing half-written");
}
