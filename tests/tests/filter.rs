//! The filter API against a brute-force reimplementation, on the committed
//! `mlp` fixture bundle, with the real plugins through the real loader.

use std::path::Path;

use oodtool::filter::{Candidates, Choice, Decision, Filter, Warning};
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::Alpha;
use oodtool_tests::{
    encoded_fixture, fitted_filter, fitted_filter_on, fixtures_dir, model_fixture, profile_dir,
    split_by_episode, Set,
};

/// Scores one transition (z, u, z_pred).
type ScoreOne<'a> = dyn FnMut(&[f32], &[f32], &[f32]) -> f32 + 'a;

fn alpha() -> Alpha {
    Alpha::new(0.1).unwrap()
}

/// The dynamics, one control at a time, in a bundle of its own.
fn predict_each(z: &[f32], controls: &[f32], du: usize) -> Vec<Vec<f32>> {
    let mut b = Bundle::open(&model_fixture("mlp"), BundleOptions::default()).unwrap();
    controls
        .chunks(du)
        .map(|u| b.predict(1, z, u).unwrap())
        .collect()
}

/// The decision rule written out plainly: a control outside the bounds is
/// OOD and ranks last; keep the reference at or below tau; otherwise the
/// first candidate with the smallest score.
fn brute_decision(
    reference: (f32, bool),
    candidates: &[f32],
    outside: &[bool],
    tau: f32,
) -> (bool, usize, bool) {
    // NaN compares false either way: write out that it counts as OOD.
    let ood = |s: f32, out: bool| out || s.is_nan() || s > tau;
    let rejected = ood(reference.0, reference.1);
    let rank: Vec<f32> = candidates
        .iter()
        .zip(outside)
        .map(|(&s, &out)| if out { f32::INFINITY } else { s })
        .collect();
    let mut best = 0;
    for i in 1..rank.len() {
        if rank[i] < rank[best] {
            best = i;
        }
    }
    let all_ood = candidates.iter().zip(outside).all(|(s, o)| ood(*s, *o));
    (rejected, best, all_ood)
}

/// Candidates with a tie (3 and 7 are the same control), a NaN control and
/// one outside the bounds.
fn candidate_set() -> Vec<f32> {
    let mut c = Vec::new();
    for i in 0..12 {
        let a = -0.9 + 0.15 * i as f32;
        c.extend_from_slice(&[a, 0.5 * (a * 3.0).sin()]);
    }
    let three = [c[6], c[7]];
    c[14] = three[0];
    c[15] = three[1];
    c.extend_from_slice(&[f32::NAN, 0.2]);
    c.extend_from_slice(&[3.0, 0.0]);
    c
}

fn close(a: f32, b: f32) -> bool {
    (a.is_infinite() && a == b) || (a - b).abs() <= 1e-4 * (1.0 + b.abs())
}

/// Checks one decision against brute force with `score` scoring one
/// transition at a time (+inf where it cannot).
fn check(f: &Filter, z: &[f32], u_ref: &[f32], controls: &[f32], score: &mut ScoreOne) -> Decision {
    let du = 2;
    let d = f
        .filter(z, u_ref, &Candidates::Explicit(controls), alpha())
        .unwrap();
    let tau = f.threshold(alpha()).unwrap().tau;
    let preds = predict_each(z, controls, du);
    let brute: Vec<f32> = preds
        .iter()
        .zip(controls.chunks(du))
        .map(|(zp, u)| {
            if zp.iter().chain(u).all(|v| v.is_finite()) {
                score(z, u, zp)
            } else {
                f32::INFINITY
            }
        })
        .collect();
    let ref_pred = &predict_each(z, u_ref, du)[0];
    let brute_ref = if ref_pred.iter().chain(u_ref).all(|v| v.is_finite()) {
        score(z, u_ref, ref_pred)
    } else {
        f32::INFINITY
    };
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&d.candidates),
        bits(controls),
        "the candidates as given"
    );
    for (i, (&got, &want)) in d.candidate_scores.iter().zip(&brute).enumerate() {
        assert!(
            close(got, want),
            "candidate {i}: filter {got}, brute force {want}"
        );
    }
    assert!(
        close(d.reference_score, brute_ref),
        "reference: {} vs {brute_ref}",
        d.reference_score
    );
    let bounds = &f.info().control;
    let outside = |u: &[f32]| u.iter().all(|x| x.is_finite()) && !bounds.in_bounds(u);
    let outside_set: Vec<bool> = controls.chunks(du).map(outside).collect();
    let (rejected, best, all_ood) =
        brute_decision((brute_ref, outside(u_ref)), &brute, &outside_set, tau);
    assert_eq!(d.reference_rejected, rejected);
    assert_eq!(d.best_candidate, best, "scores {:?}", d.candidate_scores);
    assert_eq!(d.all_ood, all_ood);
    assert_eq!(d.tau, tau);
    if rejected {
        assert_eq!(d.choice, Choice::Candidate(best));
        assert_eq!(
            bits(&d.control),
            bits(&controls[best * du..(best + 1) * du])
        );
    } else {
        assert_eq!(d.choice, Choice::Reference);
        assert_eq!(bits(&d.control), bits(u_ref));
    }
    d
}

/// Runs the cases every surrogate must get right: an in-distribution state,
/// a NaN reference, and a state far from the data where every candidate is OOD.
fn cases(f: &Filter, test: &Set, score: &mut ScoreOne) {
    let controls = candidate_set();
    let mut kept = 0;
    for i in (0..test.n).step_by(7) {
        let z = &test.z[i * test.dz..(i + 1) * test.dz];
        let u = &test.u[i * test.du..(i + 1) * test.du];
        let d = check(f, z, u, &controls, score);
        kept += usize::from(!d.reference_rejected);
        assert_eq!(
            d.candidate_scores[12],
            f32::INFINITY,
            "the NaN control is unscorable"
        );
        assert_eq!(
            d.candidate_scores[3], d.candidate_scores[7],
            "a tie scores alike"
        );
        assert!(d.warnings.iter().any(|w| matches!(
            w,
            Warning::ControlOutOfBounds {
                candidate: Some(13),
                ..
            }
        )));
        assert!(d
            .warnings
            .iter()
            .any(|w| matches!(w, Warning::Unscored { .. })));
    }
    assert!(kept > 0, "some logged controls are kept");
    let z = &test.z[..test.dz];
    let d = check(f, z, &[f32::NAN, 0.0], &controls, score);
    assert!(d.reference_rejected && d.reference_score == f32::INFINITY);
    assert_eq!(d.reference_p_value, 0.0);
    // Far from the data every candidate is OOD (how far depends on the surrogate).
    let all_ood = [2.0f32, 4.0, 8.0, 40.0, 400.0]
        .into_iter()
        .find_map(|shift| {
            let far: Vec<f32> = z.iter().map(|v| v + shift).collect();
            let d = check(f, &far, &test.u[..2], &controls, score);
            d.all_ood.then_some(d)
        });
    let d = all_ood.expect("some state far from the data has every candidate OOD");
    assert!(d.reference_rejected);
    assert!(
        matches!(d.choice, Choice::Candidate(_)),
        "the least-OOD candidate is still named"
    );
}

fn kept_out() -> (Set, Set, Set) {
    let (set, episode) = encoded_fixture("mlp");
    let (train, rest) = split_by_episode(&set, &episode);
    let half: Vec<usize> = (0..rest.n).collect();
    let (a, b): (Vec<usize>, Vec<usize>) = half.iter().partition(|&&i| i % 2 == 0);
    (train, rest.rows(&a), rest.rows(&b))
}

#[test]
fn knn_decisions_equal_brute_force() {
    let (train, cal, test) = kept_out();
    let dirs = [profile_dir()];
    let k = 5;
    let f = fitted_filter_on(
        "mlp",
        "knn",
        &format!("{{\"k\": {k}}}"),
        &dirs,
        &[0.1],
        &train,
        &cal,
    );
    let brute = knn_brute(train.z_pred.clone(), train.dz, k);
    let mut score = |_: &[f32], _: &[f32], zp: &[f32]| brute(zp);
    cases(&f, &test, &mut score);
}

/// Brute force for the trained surrogates: a second instance loaded from
/// the same fitted state, scoring one transition per call.
fn plugin_brute(plugin: &str, config: &str) {
    let (train, cal, test) = kept_out();
    let dirs = [profile_dir()];
    let f = fitted_filter_on("mlp", plugin, config, &dirs, &[0.1], &train, &cal);
    let registry = oodtool_tests::registry_in(&dirs);
    let lib = registry.get(plugin).unwrap();
    let mut fit = lib.create(config).unwrap();
    fit.fit(&train.view(), 0, &mut oodtool_sdk::NoProgress)
        .unwrap();
    let state = fit.save().unwrap();
    let mut single = lib.create(config).unwrap();
    single.load(&state).unwrap();
    let (dz, du) = (train.dz, train.du);
    let mut score = |z: &[f32], u: &[f32], zp: &[f32]| {
        let t = oodtool_sdk::Transitions::new(1, dz, du, z, u, zp).unwrap();
        let mut out = [0.0f32];
        match single.score(&t, &mut out) {
            Ok(()) if !out[0].is_nan() => out[0],
            _ => f32::INFINITY,
        }
    };
    cases(&f, &test, &mut score);
}

#[test]
fn fm_decisions_equal_brute_force() {
    plugin_brute("fm", r#"{"width": 32, "depth": 2, "epochs": 5}"#);
}

#[test]
fn ensemble_decisions_equal_brute_force() {
    plugin_brute("ensemble", r#"{"members": 4, "width": 16, "epochs": 5}"#);
}

/// A plugin instance that panicked is not trusted again: the call that
/// panics fails closed for every transition in it, and so does every later
/// call, even on transitions that a fresh instance scores.
#[test]
fn a_panicked_plugin_instance_fails_closed_from_then_on() {
    let (train, cal, test) = kept_out();
    let controls = candidate_set();
    let z = &test.z[..test.dz];
    let preds = predict_each(z, &controls, 2);
    let mut firsts: Vec<f32> = preds
        .iter()
        .map(|p| p[0])
        .filter(|v| v.is_finite())
        .collect();
    firsts.sort_by(f32::total_cmp);
    let panic_above = firsts[firsts.len() / 2];
    let keep: Vec<usize> = (0..cal.n)
        .filter(|&i| cal.z_pred[i * cal.dz] <= panic_above)
        .collect();
    assert!(
        keep.len() >= 10,
        "enough calibration rows below the panic line"
    );
    let cal = cal.rows(&keep);
    let dirs = [fixtures_dir()];
    let config = format!("{{\"panic_above\": {panic_above}}}");
    let open = || fitted_filter_on("mlp", "panicky", &config, &dirs, &[0.1], &train, &cal);
    let f = open();
    let mut unscored = |_: &[f32], _: &[f32], _: &[f32]| f32::INFINITY;
    let mut norm = |_: &[f32], _: &[f32], zp: &[f32]| zp.iter().map(|v| v * v).sum::<f32>().sqrt();

    // The call that panics: none of its transitions is scored.
    assert!(f.plugin_panicked().is_none());
    let d = check(&f, z, &test.u[..2], &controls, &mut unscored);
    assert!(d.all_ood && d.reference_rejected);
    assert!(f.plugin_panicked().unwrap().contains("deliberate panic"));

    // Controls this plugin scores without panicking.
    let safe: Vec<f32> = controls
        .chunks(2)
        .zip(&preds)
        .filter(|(_, p)| p[0] <= panic_above)
        .flat_map(|(u, _)| u.to_vec())
        .collect();
    assert!(safe.len() >= 4);
    let u_ref = &safe[..2];
    let d = check(&open(), z, u_ref, &safe, &mut norm);
    assert!(d.candidate_scores.iter().all(|s| s.is_finite()));

    // The instance that panicked scores them +inf, and says why.
    let d = check(&f, z, u_ref, &safe, &mut unscored);
    assert!(d.all_ood);
    let why = d
        .warnings
        .iter()
        .find_map(|w| match w {
            Warning::Unscored { first_error, .. } => first_error.clone(),
            _ => None,
        })
        .expect("an unscored warning");
    assert!(why.contains("panicked earlier"), "{why}");
}

#[test]
fn verbs_agree_with_each_other() {
    let dirs = [profile_dir()];
    let f = fitted_filter("mlp", "knn", r#"{"k": 5}"#, &dirs, &[0.1, 0.05]);
    let (set, _) = encoded_fixture("mlp");
    let z = &set.z[..set.dz];
    let cands = Candidates::Uniform { k: 16, seed: 42 };
    let s = f.score_controls(z, &cands, alpha()).unwrap();
    assert_eq!(s.controls.len(), 32);
    assert!(s.controls.chunks(2).all(|u| f.info().control.in_bounds(u)));
    for (sc, (&p, &o)) in s.scores.iter().zip(s.p_values.iter().zip(&s.ood)) {
        assert_eq!(o, *sc > s.threshold.tau);
        assert_eq!(p, f.p_value(*sc));
    }
    let d = f.filter(z, &set.u[..2], &cands, alpha()).unwrap();
    assert_eq!(d.candidates, s.controls, "the same seeded candidates");
    // The filter also runs the reference control, so its dynamics batch
    // holds 17 rows where score_controls' holds 16; ONNX Runtime's GEMM may
    // round a row differently by batch size (by one ulp on some CPUs).
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-6 * a.abs().max(1.0);
    assert_eq!(d.candidate_scores.len(), s.scores.len());
    assert!(
        d.candidate_scores
            .iter()
            .zip(&s.scores)
            .all(|(&a, &b)| close(a, b)),
        "{:?} against {:?}",
        d.candidate_scores,
        s.scores
    );
    let avoid = f.in_avoid_set(z, &cands, alpha()).unwrap();
    assert_eq!(avoid.in_avoid_set, s.ood.iter().all(|o| *o));
    assert!(close(avoid.best_score, d.best_score));
    let far: Vec<f32> = z.iter().map(|v| v + 40.0).collect();
    assert!(f.in_avoid_set(&far, &cands, alpha()).unwrap().in_avoid_set);

    // filter_batch: state i draws from (seed, i); state 0 equals `filter`.
    let n = 5;
    let zs = &set.z[..n * set.dz];
    let us = &set.u[..n * set.du];
    // FAISS takes another code path (BLAS) for 20 queries or more, so a
    // batch's scores agree with single calls to float rounding.
    let same = |a: &Decision, b: &Decision| {
        assert_eq!(a.candidates, b.candidates);
        assert_eq!((a.choice, a.best_candidate), (b.choice, b.best_candidate));
        for (x, y) in a.candidate_scores.iter().zip(&b.candidate_scores) {
            assert!(close(*x, *y), "{x} vs {y}");
        }
        assert!(close(a.reference_score, b.reference_score));
    };
    let batch = f.filter_batch(zs, us, &cands, alpha()).unwrap();
    assert_eq!(batch.len(), n);
    same(&batch[0], &d);
    for (i, b) in batch.iter().enumerate() {
        let own = oodtool::filter::uniform(&f.info().control, 16, 42, i);
        let one = f
            .filter(
                &zs[i * 8..(i + 1) * 8],
                &us[i * 2..(i + 1) * 2],
                &Candidates::Explicit(&own),
                alpha(),
            )
            .unwrap();
        same(b, &one);
    }
    assert_ne!(batch[0].candidates, batch[1].candidates);

    // Only calibrated alphas.
    assert!(f.threshold(Alpha::new(0.05).unwrap()).is_ok());
    let e = f
        .filter(z, &set.u[..2], &cands, Alpha::new(0.2).unwrap())
        .unwrap_err();
    assert!(
        matches!(e, oodtool::Error::AlphaNotCalibrated { .. }),
        "{e}"
    );
    assert!(e.to_string().contains("0.1, 0.05"), "{e}");
    // Bad shapes are typed usage errors, never panics.
    assert!(f.filter(&z[..3], &set.u[..2], &cands, alpha()).is_err());
    assert!(f.filter(z, &set.u[..1], &cands, alpha()).is_err());
    assert!(f
        .filter(z, &set.u[..2], &Candidates::Explicit(&[]), alpha())
        .is_err());
    assert!(f
        .filter(z, &set.u[..2], &Candidates::Discrete, alpha())
        .is_err());
}

#[test]
fn the_observer_reproduces_encode_step_by_step_on_the_rssm_fixture() {
    let dir = tempfile::tempdir().unwrap();
    let model = model_fixture("rssm");
    let obs_path = model.join("obs.npz");
    let out = dir.path().join("latent.npz");
    let o = oodtool_tests::oodtool(
        dir.path(),
        &[
            "encode",
            "--model",
            model.to_str().unwrap(),
            "--obs",
            obs_path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", oodtool_tests::stderr(&o));
    let mut enc = ndarray_npy::NpzReader::new(std::fs::File::open(&out).unwrap()).unwrap();
    let z: ndarray::Array2<f32> = enc.by_name("z").unwrap();
    let z_next: ndarray::Array2<f32> = enc.by_name("z_next").unwrap();
    let t_enc: ndarray::Array1<i64> = enc.by_name("t").unwrap();
    let mut raw = ndarray_npy::NpzReader::new(std::fs::File::open(&obs_path).unwrap()).unwrap();
    let obs: ndarray::Array2<f32> = raw.by_name("obs").unwrap();
    let u: ndarray::Array2<f32> = raw.by_name("u").unwrap();
    let episode: ndarray::Array1<i64> = raw.by_name("episode").unwrap();

    let dirs = [profile_dir()];
    let f = fitted_filter("rssm", "knn", r#"{"k": 5}"#, &dirs, &[0.1]);
    assert!(f.info().recurrent);
    let mut observer = f.observer();
    // Transition rows are every step but each episode's last; the observer
    // sees every step, so step s of the log is transition row r, or the
    // previous row's z_next at an episode's last step.
    let mut row = 0;
    let mut checked = 0;
    for s in 0..obs.nrows() {
        let start = s == 0 || episode[s] != episode[s - 1];
        if start {
            observer.reset();
        }
        let u_prev = if start {
            u.row(s).to_vec()
        } else {
            u.row(s - 1).to_vec()
        };
        let got = observer
            .observe(
                &[oodtool::world_model::bundle::ObsData::F32(
                    obs.row(s).as_slice().unwrap(),
                )],
                &u_prev,
            )
            .unwrap();
        let last = s + 1 == obs.nrows() || episode[s + 1] != episode[s];
        let want = if last {
            z_next.row(row - 1).to_vec()
        } else {
            assert_eq!(t_enc[row], if start { 0 } else { t_enc[row - 1] + 1 });
            row += 1;
            z.row(row - 1).to_vec()
        };
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() <= 1e-6, "step {s}: {a} vs {b}");
        }
        checked += 1;
    }
    assert_eq!(row, z.nrows());
    assert!(checked > row);
}

/// The mlp fixture with a declared discrete control set, in `dir`.
fn discrete_bundle(dir: &Path, set: serde_json::Value) -> std::path::PathBuf {
    let out = dir.join("mlp-discrete");
    std::fs::create_dir_all(&out).unwrap();
    for e in std::fs::read_dir(model_fixture("mlp")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), out.join(e.file_name())).unwrap();
    }
    let path = out.join("bundle.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m["control"]["discrete"] = set;
    std::fs::write(&path, m.to_string()).unwrap();
    out
}

#[test]
fn a_declared_discrete_control_set_is_enumerated() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = discrete_bundle(dir.path(), serde_json::json!([[-1, 0], [0, 0], [1, 0.5]]));
    let (set, episode) = encoded_fixture("mlp");
    let (train, cal) = split_by_episode(&set, &episode);
    let dirs = [profile_dir()];
    let registry = oodtool_tests::registry_in(&dirs);
    let f = Filter::fit(
        Bundle::open(&bundle, BundleOptions::default()).unwrap(),
        registry.get("knn").unwrap(),
        oodtool::filter::FitSpec {
            config: r#"{"k": 5}"#,
            seed: 0,
            train: train.view(),
            calibration: cal.view(),
            alphas: &[alpha()],
        },
        &oodtool::FilterOptions::with_plugin_dirs(&dirs),
    )
    .unwrap();
    let z = &set.z[..set.dz];
    let d = f
        .filter(z, &[5.0, 0.0], &Candidates::Discrete, alpha())
        .unwrap();
    assert_eq!(d.candidates, vec![-1.0, 0.0, 0.0, 0.0, 1.0, 0.5]);
    assert!(d.warnings.contains(&Warning::ControlOutOfBounds {
        state: 0,
        candidate: None,
        rejected: true,
    }));
    assert!(
        d.reference_rejected,
        "an out-of-bounds reference is OOD by default"
    );
    let e = f
        .filter(
            z,
            &[0.0, 0.0],
            &Candidates::Uniform { k: 4, seed: 0 },
            alpha(),
        )
        .unwrap_err();
    assert!(e.to_string().contains("discrete"), "{e}");

    for (i, (bad, needle)) in [
        (
            serde_json::json!([[0, 0, 0]]),
            "`control.discrete[0]` has 3 values",
        ),
        (serde_json::json!([[0, 0], [2, 0]]), "`control.discrete[1]`"),
        (serde_json::json!([]), "empty"),
    ]
    .into_iter()
    .enumerate()
    {
        let b = discrete_bundle(&dir.path().join(i.to_string()), bad);
        let e = Bundle::open(&b, BundleOptions::default()).err().unwrap();
        let msg = e.to_string();
        assert!(msg.contains("bundle.json") && msg.contains(needle), "{msg}");
    }
}

#[test]
fn a_filter_that_could_never_reject_is_refused_unless_allowed() {
    let (set, episode) = encoded_fixture("mlp");
    let (train, cal) = split_by_episode(&set, &episode);
    let cal = cal.rows(&[0, 1, 2, 3, 4]);
    let dirs = [profile_dir()];
    let registry = oodtool_tests::registry_in(&dirs);
    let fit = |allow: bool| {
        let mut options = oodtool::FilterOptions::with_plugin_dirs(&dirs);
        options.allow_infinite_threshold = allow;
        Filter::fit(
            Bundle::open(&model_fixture("mlp"), BundleOptions::default()).unwrap(),
            registry.get("knn").unwrap(),
            oodtool::filter::FitSpec {
                config: r#"{"k": 5}"#,
                seed: 0,
                train: train.view(),
                calibration: cal.view(),
                alphas: &[Alpha::new(0.05).unwrap()],
            },
            &options,
        )
    };
    let e = fit(false).err().unwrap();
    assert!(
        e.to_string().contains("+inf") && e.to_string().contains("allow_infinite_threshold"),
        "{e}"
    );
    let f = fit(true).unwrap();
    let far: Vec<f32> = set.z[..set.dz].iter().map(|v| v + 40.0).collect();
    let d = f
        .filter(
            &far,
            &[0.0, 0.0],
            &Candidates::Uniform { k: 4, seed: 0 },
            Alpha::new(0.05).unwrap(),
        )
        .unwrap();
    assert!(
        !d.reference_rejected,
        "tau = +inf keeps everything: why it takes a flag"
    );
}

/// The kNN score written out: the mean distance from z_pred to its k
/// nearest training successors.
fn knn_brute(reference: Vec<f32>, dz: usize, k: usize) -> impl Fn(&[f32]) -> f32 {
    move |zp: &[f32]| {
        if zp.iter().any(|v| !v.is_finite()) {
            return f32::INFINITY;
        }
        let mut d: Vec<f64> = reference
            .chunks(dz)
            .map(|r| {
                r.iter()
                    .zip(zp)
                    .map(|(a, b)| f64::from(a - b).powi(2))
                    .sum::<f64>()
            })
            .collect();
        d.sort_by(f64::total_cmp);
        (d[..k].iter().map(|x| x.sqrt()).sum::<f64>() / k as f64) as f32
    }
}

#[test]
fn the_lookahead_filter_scores_each_rollout_by_its_worst_transition() {
    use oodtool::filter::{Lookahead, Rollout};
    /// One step of the dynamics.
    type Step<'a> = dyn FnMut(&[f32], &[f32]) -> Vec<f32> + 'a;
    let (train, cal, test) = kept_out();
    let dirs = [profile_dir()];
    let k = 5;
    let f = fitted_filter_on(
        "mlp",
        "knn",
        &format!("{{\"k\": {k}}}"),
        &dirs,
        &[0.1],
        &train,
        &cal,
    );
    let (dz, du) = (train.dz, train.du);
    let score = knn_brute(train.z_pred.clone(), dz, k);
    let tau = f.threshold(alpha()).unwrap().tau;
    let mut bundle = Bundle::open(&model_fixture("mlp"), BundleOptions::default()).unwrap();
    let mut step = |z: &[f32], u: &[f32]| bundle.predict(1, z, u).unwrap();
    let controls: Vec<f32> = (0..6)
        .flat_map(|i| [-0.9 + 0.35 * i as f32, 0.4 - 0.15 * i as f32])
        .collect();
    let close =
        |a: f32, b: f32| (a.is_infinite() && a == b) || (a - b).abs() <= 1e-4 * (1.0 + b.abs());
    for row in [0, 7, 19] {
        let z = &test.z[row * dz..(row + 1) * dz];
        let u_ref = &test.u[row * du..(row + 1) * du];
        let cands = Candidates::Explicit(&controls);

        // H = 1 is the one-step filter.
        let one = f.filter(z, u_ref, &cands, alpha()).unwrap();
        let ahead = f
            .filter_ahead(
                z,
                u_ref,
                &cands,
                alpha(),
                Lookahead::new(1, Rollout::Held).unwrap(),
            )
            .unwrap();
        assert_eq!(
            (ahead.choice, ahead.best_candidate),
            (one.choice, one.best_candidate)
        );
        assert!(close(ahead.reference_score, one.reference_score));

        // Held for 3 steps: the worst of three transitions, control by control.
        let held = |u: &[f32], step: &mut Step| {
            let mut zt = z.to_vec();
            let mut worst = f32::NEG_INFINITY;
            for _ in 0..3 {
                zt = step(&zt, u);
                worst = worst.max(score(&zt));
            }
            worst
        };
        let d = f
            .filter_ahead(
                z,
                u_ref,
                &cands,
                alpha(),
                Lookahead::new(3, Rollout::Held).unwrap(),
            )
            .unwrap();
        assert!(close(d.reference_score, held(u_ref, &mut step)));
        let brute: Vec<f32> = controls.chunks(du).map(|u| held(u, &mut step)).collect();
        for (got, want) in d.candidate_scores.iter().zip(&brute) {
            assert!(close(*got, *want), "{got} vs {want}");
        }
        let inside = vec![false; brute.len()];
        let (rejected, best, all_ood) =
            brute_decision((held(u_ref, &mut step), false), &brute, &inside, tau);
        assert_eq!(
            (d.reference_rejected, d.best_candidate, d.all_ood),
            (rejected, best, all_ood)
        );

        // Least-OOD for 2 steps: the first transition, then the best candidate's.
        let least = |u: &[f32], step: &mut Step| {
            let z1 = step(z, u);
            let next = controls
                .chunks(du)
                .map(|c| score(&step(&z1, c)))
                .fold(f32::INFINITY, f32::min);
            score(&z1).max(next)
        };
        let d = f
            .filter_ahead(
                z,
                u_ref,
                &cands,
                alpha(),
                Lookahead::new(2, Rollout::LeastOod).unwrap(),
            )
            .unwrap();
        assert!(close(d.reference_score, least(u_ref, &mut step)));
        for (got, u) in d.candidate_scores.iter().zip(controls.chunks(du)) {
            assert!(close(*got, least(u, &mut step)));
        }
    }
    // A NaN reference has no rollout: it fails closed.
    let z = &test.z[..dz];
    let d = f
        .filter_ahead(
            z,
            &[f32::NAN, 0.0],
            &Candidates::Explicit(&controls),
            alpha(),
            Lookahead::new(4, Rollout::Held).unwrap(),
        )
        .unwrap();
    assert!(d.reference_rejected && d.reference_score.is_infinite());
    // Horizons are capped.
    assert!(Lookahead::new(0, Rollout::Held).is_err());
    assert!(Lookahead::new(oodtool::filter::MAX_HORIZON + 1, Rollout::Held).is_err());
    // So is the work one least-OOD step may take.
    let many = vec![0.0f32; 2 * 300];
    let e = f
        .filter_ahead(
            z,
            &test.u[..du],
            &Candidates::Explicit(&many),
            alpha(),
            Lookahead::new(2, Rollout::LeastOod).unwrap(),
        )
        .unwrap_err();
    assert!(e.to_string().contains("at most 65536"), "{e}");
    let bad = Lookahead {
        horizon: 1000,
        rollout: Rollout::Held,
    };
    assert!(f
        .filter_ahead(
            z,
            &test.u[..du],
            &Candidates::Explicit(&controls),
            alpha(),
            bad
        )
        .is_err());
}
