//! World-model bundles on the real ONNX Runtime, with the committed fixtures
//! from models/make_fixtures.py.

use std::fs;
use std::path::{Path, PathBuf};

use oodtool::world_model::encode::encode_file;
use oodtool::world_model::jvp_check::{check_jvp, JvpCheck, Verdict};
use oodtool::world_model::sensitivity::{check, Method, Request};
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::{NoReport, TransitionSet};
use oodtool_tests::{oodtool, profile_dir, registry_in, stderr, stdout, workspace_root};

fn fixture(name: &str) -> PathBuf {
    workspace_root().join("models/fixtures").join(name)
}

fn open(name: &str) -> Bundle {
    Bundle::open(&fixture(name), BundleOptions::default()).unwrap()
}

fn encoded(name: &str, dir: &Path) -> TransitionSet {
    let mut b = open(name);
    let out = dir.join(format!("{name}.npz"));
    encode_file(
        &mut b,
        &fixture(name).join("obs.npz"),
        &out,
        None,
        &NoReport,
    )
    .unwrap();
    TransitionSet::load(&out).unwrap()
}

fn npz_f32(path: &Path, key: &str) -> Vec<f32> {
    let mut r = ndarray_npy::NpzReader::new(fs::File::open(path).unwrap()).unwrap();
    let a: ndarray::ArrayD<f32> = r.by_name(key).unwrap();
    a.iter().copied().collect()
}

fn run(
    name: &str,
    set: &TransitionSet,
    req: &Request,
) -> (
    oodtool::world_model::sensitivity::SensitivityReport,
    oodtool::world_model::sensitivity::Samples,
) {
    let mut b = open(name);
    check(
        &mut b,
        set,
        None,
        req,
        &registry_in(&[&profile_dir()]),
        &NoReport,
    )
    .unwrap()
}

/// The fixture's observations, encoded by ONNX Runtime, match the latents,
/// predictions and successors its source framework computed (within 1e-5).
fn encode_matches_the_reference(name: &str) {
    // 12 episodes of 15 steps: 14 transitions each.
    let set = encode_matches_the_reference_rows(name, 12 * 14);
    assert_eq!(set.episode.as_ref().unwrap()[14], 1);
}

/// The same, on `n` transitions.
fn encode_matches_the_reference_rows(name: &str, n: usize) -> TransitionSet {
    let dir = tempfile::tempdir().unwrap();
    let set = encoded(name, dir.path());
    let reference = fixture(name).join("reference.npz");
    for (key, ours) in [("z", &set.z), ("u", &set.u), ("z_pred", &set.z_pred)] {
        let want = npz_f32(&reference, key);
        assert_eq!(ours.len(), want.len(), "{name} {key}");
        let worst = ours
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{name} {key}: max difference {worst}");
    }
    let z_next = npz_f32(&dir.path().join(format!("{name}.npz")), "z_next");
    let want = npz_f32(&reference, "z_next");
    assert!(z_next.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-5));
    assert_eq!(set.n, n);
    set
}

#[test]
fn encode_matches_the_jax_reference() {
    for name in ["linear", "mlp", "rssm"] {
        encode_matches_the_reference(name);
    }
}

#[test]
fn a_pytorch_bundle_encodes_to_the_pytorch_reference() {
    encode_matches_the_reference("torch_mlp");
}

/// models/make_torch_fixture.py exports no JVP graph (PyTorch's exporters
/// cannot export torch.func.jvp with a dynamic batch), so the norms come
/// from central differences of the dynamics graph; they match the
/// float64 torch.func.jacfwd norms committed beside it.
#[test]
fn a_pytorch_bundle_s_finite_differences_match_its_autograd_norms() {
    let dir = tempfile::tempdir().unwrap();
    let set = encoded("torch_mlp", dir.path());
    let (report, samples) = run("torch_mlp", &set, &Request::default());
    assert_eq!(report.derivative, "finite differences");
    assert_eq!(report.method, Method::Exact);
    let want = npz_f32(&fixture("torch_mlp").join("reference.npz"), "jac_norm2");
    assert_eq!(samples.norm2.len(), want.len());
    let mut worst = 0.0f64;
    for (i, (&got, &w)) in samples.norm2.iter().zip(&want).enumerate() {
        let rel = ((got - f64::from(w)) / f64::from(w)).abs();
        assert!(rel < 1e-2, "sample {i}: {got} against autograd {w}");
        worst = worst.max(rel);
    }
    // Central differences of a smooth model in float32: far inside 1e-2.
    assert!(worst < 1e-3, "worst relative difference {worst}");
}

#[test]
fn exact_norm_on_the_linear_model_is_the_frobenius_norm_of_b() {
    let dir = tempfile::tempdir().unwrap();
    let set = encoded("linear", dir.path());
    let b2 = f64::from(npz_f32(&fixture("linear").join("b_frobenius.npz"), "b_norm2")[0]);
    let (report, samples) = run(
        "linear",
        &set,
        &Request {
            method: Method::Exact,
            k: 5,
            ..Request::default()
        },
    );
    assert_eq!(report.derivative, "jvp graph");
    for (i, n) in samples.norm2.iter().enumerate() {
        assert!(
            ((n - b2) / b2).abs() < 1e-5,
            "sample {i}: {n} vs ||B||^2 = {b2}"
        );
    }
}

#[test]
fn hutchinson_converges_to_the_exact_norm_like_one_over_sqrt_p() {
    let dir = tempfile::tempdir().unwrap();
    let set = encoded("linear", dir.path());
    let b2 = f64::from(npz_f32(&fixture("linear").join("b_frobenius.npz"), "b_norm2")[0]);
    let mut errors = Vec::new();
    for probes in [2usize, 8, 32, 128] {
        // Each sample draws its own probes: 168 samples x 4 seeds of estimates.
        let mut sq = 0.0;
        let mut count = 0.0;
        for seed in 0..4 {
            let req = Request {
                method: Method::Hutchinson,
                probes,
                seed,
                k: 5,
                ..Request::default()
            };
            let (_, s) = run("linear", &set, &req);
            for n in &s.norm2 {
                sq += ((n - b2) / b2).powi(2);
                count += 1.0;
            }
        }
        errors.push((probes, (sq / count).sqrt()));
    }
    for w in errors.windows(2) {
        let ((p0, e0), (p1, e1)) = (w[0], w[1]);
        let expected = ((p1 as f64) / (p0 as f64)).sqrt();
        let ratio = e0 / e1;
        assert!(ratio > expected * 0.7 && ratio < expected * 1.4, "rms error {e0:.4} at P={p0} vs {e1:.4} at P={p1}: ratio {ratio:.2}, expected about {expected:.2}");
    }
    assert!(errors.last().unwrap().1 < 0.15, "{errors:?}");
}

/// The JVP graph agrees with finite differences (1e-3 relative, every
/// sample) and with the Jacobian JAX computed for the fixture.
fn jvp_agrees_with_differences_and_jax(name: &str) -> TransitionSet {
    let dir = tempfile::tempdir().unwrap();
    let set = encoded(name, dir.path());
    let req = Request {
        check_jvp: true,
        k: 5,
        ..Request::default()
    };
    let (report, samples) = run(name, &set, &req);
    let c = report.jvp_check.unwrap();
    assert_eq!(
        c.disagreeing, 0,
        "{name}: max relative error {}",
        c.max_relative_error
    );
    let fd = samples.fd_norm2.unwrap();
    let reference = npz_f32(&fixture(name).join("reference.npz"), "jac_norm2");
    for i in 0..set.n {
        let want = f64::from(reference[i]);
        assert!(
            (samples.norm2[i] - want).abs() < 1e-4 * want.max(1.0),
            "{name} sample {i}: {} vs {want}",
            samples.norm2[i]
        );
        assert!(
            ((fd[i] - samples.norm2[i]) / samples.norm2[i]).abs() < 1e-3,
            "{name} sample {i}"
        );
    }
    set
}

#[test]
fn jvp_graph_and_finite_differences_agree_on_the_mlp() {
    jvp_agrees_with_differences_and_jax("mlp");
}

/// `--check-jvp` at its defaults on a fixture: the report and each
/// sample's verdict, with the encoded set.
fn jvp_check_at_defaults(name: &str) -> (JvpCheck, Vec<Verdict>, TransitionSet) {
    let dir = tempfile::tempdir().unwrap();
    let set = encoded(name, dir.path());
    let d = Request::default();
    let (c, s) = check_jvp(&mut open(name), &set, d.tolerance, d.fd_step, &NoReport).unwrap();
    (c, s.verdict, set)
}

/// DreamerV3's action embedding (a zero-bias Linear, then RMSNorm) is all
/// but scale-invariant, so a control on an axis has a basis direction whose
/// tangent is tiny and whose f32 finite differences are mostly round-off:
/// the relative rule alone flagged 224 of these 336 samples.
#[test]
fn a_right_jvp_through_an_rmsnorm_action_embedding_passes_at_the_defaults() {
    let set = encode_matches_the_reference_rows("action_rmsnorm", 24 * 14);
    let (_, samples) = run(
        "action_rmsnorm",
        &set,
        &Request {
            k: 5,
            ..Request::default()
        },
    );
    let reference = npz_f32(
        &fixture("action_rmsnorm").join("reference.npz"),
        "jac_norm2",
    );
    for (i, (&got, &want)) in samples.norm2.iter().zip(&reference).enumerate() {
        let want = f64::from(want);
        assert!(
            (got - want).abs() < 1e-4 * want.max(1.0),
            "sample {i}: {got} against jacfwd's {want}"
        );
    }
    let (c, verdict, _) = jvp_check_at_defaults("action_rmsnorm");
    assert_eq!(c.disagreeing, 0, "{c:?}");
    // No relative tolerance alone could pass these: some tiny tangent's
    // differences are off by more than half of it.
    assert!(c.max_relative_error > 0.5, "{c:?}");
    // What the differences cannot judge: controls within a few steps of 0,
    // where RMSNorm bends on the scale of sqrt(eps) = 0.01.
    assert!(c.inconclusive <= 8, "{c:?}");
    for (i, v) in verdict.iter().enumerate() {
        let u = &set.u[i * 2..i * 2 + 2];
        if *v == Verdict::Inconclusive {
            assert!(u.iter().all(|x| x.abs() < 0.02), "sample {i} at u = {u:?}");
        }
    }
    assert_eq!(
        verdict
            .iter()
            .filter(|&&v| v == Verdict::Inconclusive)
            .count(),
        c.inconclusive
    );
}

#[test]
fn the_jvp_check_catches_wrong_jvps_through_an_rmsnorm_action_embedding() {
    let (_, right, set) = jvp_check_at_defaults("action_rmsnorm");
    let judged = |name: &str| {
        let (c, v, _) = jvp_check_at_defaults(name);
        assert_eq!(
            c.primal_disagreeing, 0,
            "{name}: the primal outputs are right"
        );
        v
    };
    // Scaled 3x, or by 1.05: wherever the right JVP passes, the wrong one
    // fails (every row has a direction whose tangent is far above the
    // noise floor, and 5% of it is too).
    for name in ["action_rmsnorm_x3", "action_rmsnorm_x1_05"] {
        let v = judged(name);
        let missed: Vec<usize> = (0..set.n)
            .filter(|&i| right[i] == Verdict::Agrees && v[i] != Verdict::Disagrees)
            .collect();
        assert!(missed.is_empty(), "{name}: missed samples {missed:?}");
    }
    // The derivative of the dynamics with u clipped to [-1, 1]: right inside
    // |u| <= 1, wrong outside it.
    let v = judged("action_rmsnorm_clipped");
    let outside: Vec<usize> = (0..set.n)
        .filter(|&i| set.u[i * 2..i * 2 + 2].iter().any(|x| x.abs() > 1.0))
        .collect();
    assert!(outside.len() > 100, "{}", outside.len());
    let caught = outside
        .iter()
        .filter(|&&i| v[i] == Verdict::Disagrees)
        .count();
    assert!(
        caught as f64 >= 0.8 * outside.len() as f64,
        "{caught} of {} rows outside |u| <= 1",
        outside.len()
    );
    for i in (0..set.n).filter(|i| !outside.contains(i)) {
        assert_eq!(v[i], right[i], "sample {i} lies inside |u| <= 1");
    }
}

#[test]
fn high_support_set_and_hinge_follow_their_definitions() {
    let dir = tempfile::tempdir().unwrap();
    let set = encoded("mlp", dir.path());
    let k = 5;
    let (report, s) = run(
        "mlp",
        &set,
        &Request {
            k,
            beta: 0.25,
            g: 2.0,
            ..Request::default()
        },
    );
    // Brute force: mean distance of z_pred to its k nearest other successors.
    let brute: Vec<f64> = (0..set.n)
        .map(|i| brute_knn(&set.z_pred, set.dz, i, k))
        .collect();
    for (i, (&got, &want)) in s.knn_score.iter().zip(&brute).enumerate() {
        assert!(
            (f64::from(got) - want).abs() < 1e-4 * want.max(1.0),
            "sample {i}: {got} vs {want}"
        );
    }
    let m = (0.25 * set.n as f64).round() as usize;
    assert_eq!(report.high_support_n, m);
    let mut order: Vec<usize> = (0..set.n).collect();
    order.sort_by(|&a, &b| brute[a].total_cmp(&brute[b]));
    let cutoff = brute[order[m - 1]];
    for (&high, &score) in s.high_support.iter().zip(&brute) {
        assert!(!high || score <= cutoff + 1e-5);
    }
    let hinge: f64 = (0..set.n)
        .filter(|&i| s.high_support[i])
        .map(|i| (2.0 - s.norm2[i]).max(0.0))
        .sum::<f64>()
        / m as f64;
    assert!((report.l_reg - hinge).abs() < 1e-12);
}

#[test]
fn encode_and_sensitivity_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = fixture("mlp");
    let (m, obs) = (model.to_str().unwrap(), model.join("obs.npz"));
    let o = oodtool(
        d,
        &[
            "encode",
            "--model",
            m,
            "--obs",
            obs.to_str().unwrap(),
            "--out",
            "tr.npz",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("168 transitions") && stdout(&o).contains("group"),
        "{}",
        stdout(&o)
    );
    let o = oodtool(
        d,
        &[
            "sensitivity",
            "--model",
            m,
            "--data",
            "tr.npz",
            "--k",
            "5",
            "--group",
            "group",
            "--check-jvp",
            "--json",
            "--out",
            "s.csv",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["n"], 168);
    assert_eq!(r["groups"].as_array().unwrap().len(), 3);
    assert_eq!(r["jvp_check"]["disagreeing"], 0);
    let csv = fs::read_to_string(d.join("s.csv")).unwrap();
    assert!(csv.starts_with("index,norm2,scale_free,knn_score,high_support,fd_norm2\n"));
    assert_eq!(csv.lines().count(), 169);
}

fn copy_bundle(name: &str, to: &Path) -> PathBuf {
    let out = to.join(name);
    fs::create_dir_all(&out).unwrap();
    for e in fs::read_dir(fixture(name)).unwrap() {
        let e = e.unwrap();
        fs::copy(e.path(), out.join(e.file_name())).unwrap();
    }
    out
}

fn refused_encode(d: &Path, model: &Path, obs: &Path, code: i32) -> String {
    let o = oodtool(
        d,
        &[
            "encode",
            "--model",
            model.to_str().unwrap(),
            "--obs",
            obs.to_str().unwrap(),
            "--out",
            "out.npz",
        ],
    );
    assert_eq!(o.status.code(), Some(code), "{}{}", stdout(&o), stderr(&o));
    assert!(!d.join("out.npz").exists(), "nothing half-written");
    stderr(&o)
}

#[test]
fn bad_bundles_and_observations_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let obs = fixture("mlp").join("obs.npz");

    let e = refused_encode(d, &fixture("lying"), &obs, 2);
    assert!(
        e.contains("encoder.onnx")
            && e.contains("mismatch")
            && e.contains("[?, 8]")
            && e.contains("[B, 9]"),
        "{e}"
    );

    let broken = copy_bundle("mlp", d);
    fs::remove_file(broken.join("dynamics.onnx")).unwrap();
    let e = refused_encode(d, &broken, &obs, 2);
    assert!(e.contains("dynamics.onnx") && e.contains("missing"), "{e}");

    // Observations of the wrong width, of the wrong dtype, and a control outside the bounds.
    let mut r = ndarray_npy::NpzReader::new(fs::File::open(&obs).unwrap()).unwrap();
    let o: ndarray::Array2<f32> = r.by_name("obs").unwrap();
    let mut u: ndarray::Array2<f32> = r.by_name("u").unwrap();
    let ep: ndarray::Array1<i64> = r.by_name("episode").unwrap();
    let write = |path: &Path,
                 o: &dyn Fn(&mut ndarray_npy::NpzWriter<fs::File>),
                 u: &ndarray::Array2<f32>| {
        let mut w = ndarray_npy::NpzWriter::new(fs::File::create(path).unwrap());
        o(&mut w);
        w.add_array("u", u).unwrap();
        w.add_array("episode", &ep).unwrap();
        w.finish().unwrap();
    };
    let narrow = o.slice(ndarray::s![.., ..5]).to_owned();
    write(
        &d.join("narrow.npz"),
        &|w| w.add_array("obs", &narrow).unwrap(),
        &u,
    );
    let e = refused_encode(d, &fixture("mlp"), &d.join("narrow.npz"), 2);
    assert!(
        e.contains("narrow.npz") && e.contains("`obs`") && e.contains("[180, 6]"),
        "{e}"
    );
    let as_f64 = o.mapv(f64::from);
    write(
        &d.join("f64.npz"),
        &|w| w.add_array("obs", &as_f64).unwrap(),
        &u,
    );
    let e = refused_encode(d, &fixture("mlp"), &d.join("f64.npz"), 2);
    assert!(e.contains("f64.npz") && e.contains("dtype"), "{e}");

    u[[3, 0]] = 1.5;
    write(
        &d.join("wide_u.npz"),
        &|w| w.add_array("obs", &o).unwrap(),
        &u,
    );
    let out = oodtool(
        d,
        &[
            "encode",
            "--model",
            fixture("mlp").to_str().unwrap(),
            "--obs",
            "wide_u.npz",
            "--out",
            "w.npz",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("1 of 168 transitions have a control outside the bundle's bounds"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_missing_or_foreign_onnx_runtime_is_explained() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = |lib: &str| {
        std::process::Command::new(oodtool_tests::oodtool_bin())
            .current_dir(d)
            .env("ORT_DYLIB_PATH", lib)
            .args([
                "encode",
                "--model",
                fixture("mlp").to_str().unwrap(),
                "--obs",
                fixture("mlp").join("obs.npz").to_str().unwrap(),
                "--out",
                "o.npz",
            ])
            .output()
            .unwrap()
    };
    let o = run("/nonexistent/libonnxruntime.so");
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("ONNX Runtime")
            && e.contains("not found")
            && e.contains("make deps")
            && e.contains("ORT_DYLIB_PATH"),
        "{e}"
    );
    let foreign = oodtool_tests::plugin_lib("oodtool_knn");
    let o = run(foreign.to_str().unwrap());
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("cannot use") && e.contains("OrtGetApiBase") && e.contains("1.31"),
        "{e}"
    );
    assert!(!d.join("o.npz").exists());
}

#[test]
fn detectors_fitted_through_a_bundle_are_bound_to_it() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (mlp, linear) = (fixture("mlp"), fixture("linear"));
    let obs = mlp.join("obs.npz");
    let (m, l, o) = (
        mlp.to_str().unwrap(),
        linear.to_str().unwrap(),
        obs.to_str().unwrap(),
    );
    let ok = |args: &[&str]| {
        let out = oodtool(d, args);
        assert!(out.status.success(), "{args:?}: {}", stderr(&out));
        stdout(&out)
    };
    ok(&[
        "fit",
        "--surrogate",
        "knn",
        "--model",
        m,
        "--train",
        o,
        "--out",
        "det",
        "--config",
        "k=5",
    ]);
    let sha = open("mlp").sha256;
    let meta: serde_json::Value = serde_json::from_str(&ok(&["inspect", "det", "--json"])).unwrap();
    assert_eq!(meta["model_sha256"], sha.as_str());
    assert_eq!(meta["train"]["n"], 168);
    assert!(ok(&["inspect", "det"]).contains(&format!("bound to world-model bundle sha256 {sha}")));
    // Calibrated on other observations than the training file (which is
    // refused), encoded through the same bundle.
    let other = linear.join("obs.npz");
    ok(&[
        "calibrate",
        "--detector",
        "det",
        "--model",
        m,
        "--data",
        other.to_str().unwrap(),
        "--alpha",
        "0.1",
    ]);
    ok(&[
        "score",
        "--detector",
        "det",
        "--model",
        m,
        "--data",
        o,
        "--out",
        "s.csv",
    ]);
    assert_eq!(
        fs::read_to_string(d.join("s.csv")).unwrap().lines().count(),
        169
    );

    let out = oodtool(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--model",
            l,
            "--data",
            linear.join("obs.npz").to_str().unwrap(),
            "--out",
            "t.csv",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    let e = stderr(&out);
    assert!(
        e.contains("fitted on transitions of the world model") && e.contains(&sha),
        "{e}"
    );
    assert!(!d.join("t.csv").exists());
}

#[test]
fn the_recurrent_encoder_carries_state_within_and_resets_between_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let reference = encoded("rssm", d);
    // The same episodes in reverse order, and as a file of its own.
    let obs = fixture("rssm").join("obs.npz");
    let mut r = ndarray_npy::NpzReader::new(fs::File::open(&obs).unwrap()).unwrap();
    let o: ndarray::Array2<f32> = r.by_name("obs").unwrap();
    let u: ndarray::Array2<f32> = r.by_name("u").unwrap();
    let ep: ndarray::Array1<i64> = r.by_name("episode").unwrap();
    let order: Vec<usize> = (0..ep.len())
        .rev()
        .collect::<Vec<_>>()
        .chunks(15)
        .flat_map(|c| c.iter().rev().copied().collect::<Vec<_>>())
        .collect();
    let mut w = ndarray_npy::NpzWriter::new(fs::File::create(d.join("shuffled.npz")).unwrap());
    w.add_array("obs", &o.select(ndarray::Axis(0), &order))
        .unwrap();
    w.add_array("u", &u.select(ndarray::Axis(0), &order))
        .unwrap();
    w.add_array("episode", &ep.select(ndarray::Axis(0), &order))
        .unwrap();
    w.finish().unwrap();
    let mut b = open("rssm");
    encode_file(
        &mut b,
        &d.join("shuffled.npz"),
        &d.join("shuffled_tr.npz"),
        None,
        &NoReport,
    )
    .unwrap();
    let shuffled = TransitionSet::load(&d.join("shuffled_tr.npz")).unwrap();
    let t_of = |p: &Path| -> Vec<i64> {
        let mut r = ndarray_npy::NpzReader::new(fs::File::open(p).unwrap()).unwrap();
        let t: ndarray::Array1<i64> = r.by_name("t").unwrap();
        t.to_vec()
    };
    let (ta, tb) = (t_of(&d.join("rssm.npz")), t_of(&d.join("shuffled_tr.npz")));
    let (ea, eb) = (
        reference.episode.clone().unwrap(),
        shuffled.episode.clone().unwrap(),
    );
    let dz = reference.dz;
    for i in 0..reference.n {
        let j = (0..shuffled.n)
            .find(|&j| eb[j] == ea[i] && tb[j] == ta[i])
            .unwrap();
        assert_eq!(
            &reference.z[i * dz..(i + 1) * dz],
            &shuffled.z[j * dz..(j + 1) * dz],
            "episode {} step {}",
            ea[i],
            ta[i]
        );
    }
    // The state is carried: a step's latent depends on the steps before it.
    let first_of_ep1 = (0..reference.n)
        .find(|&i| ea[i] == 1 && ta[i] == 0)
        .unwrap();
    let mut b = open("rssm");
    let alone = b
        .encode(
            1,
            &[oodtool::world_model::bundle::ObsData::F32(
                &o.row(15 + 1).to_vec(),
            )],
            Some((&vec![0.0; dz], &[0.0, 0.0])),
        )
        .unwrap();
    assert_ne!(
        &alone[..],
        &reference.z[(first_of_ep1 + 1) * dz..(first_of_ep1 + 2) * dz]
    );
}

#[test]
fn sensitivity_of_the_recurrent_model_is_taken_on_the_probabilities() {
    let set = jvp_agrees_with_differences_and_jax("rssm");
    let dir = tempfile::tempdir().unwrap();
    // Without the JVP graph, a one-hot mode would give a zero derivative: refused.
    let copy = copy_bundle("rssm", dir.path());
    let mut manifest: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(copy.join("bundle.json")).unwrap()).unwrap();
    manifest.as_object_mut().unwrap().remove("jvp");
    fs::write(copy.join("bundle.json"), manifest.to_string()).unwrap();
    let mut b = Bundle::open(&copy, BundleOptions::default()).unwrap();
    let err = check(
        &mut b,
        &set,
        None,
        &Request {
            k: 5,
            ..Request::default()
        },
        &registry_in(&[&profile_dir()]),
        &NoReport,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("categorical") && err.contains("JVP"), "{err}");
}

fn sampled(name: &str, d: &Path, k: usize) -> (TransitionSet, Vec<i64>) {
    let mut b = open(name);
    let out = d.join(format!("{name}_samples.npz"));
    encode_file(
        &mut b,
        &fixture(name).join("obs.npz"),
        &out,
        Some((k, 7)),
        &NoReport,
    )
    .unwrap();
    let mut r = ndarray_npy::NpzReader::new(fs::File::open(&out).unwrap()).unwrap();
    let sample: ndarray::Array1<i64> = r.by_name("sample").unwrap();
    (TransitionSet::load(&out).unwrap(), sample.to_vec())
}

#[test]
fn sampled_successors_follow_the_gaussian_prior() {
    let dir = tempfile::tempdir().unwrap();
    let k = 400;
    let mean = encoded("noisy", dir.path());
    let (s, sample) = sampled("noisy", dir.path(), k);
    assert_eq!(s.n, mean.n * k);
    assert_eq!(&sample[..3], &[0, 1, 2]);
    let dz = mean.dz;
    for i in 0..mean.n {
        let std = 0.1 * (1.0 + f64::from(mean.u[i * mean.du]).abs());
        assert_eq!(
            &s.z[i * k * dz..(i * k + 1) * dz],
            &mean.z[i * dz..(i + 1) * dz]
        );
        for c in 0..dz {
            let draws: Vec<f64> = (0..k)
                .map(|j| f64::from(s.z_pred[(i * k + j) * dz + c]))
                .collect();
            let m = draws.iter().sum::<f64>() / k as f64;
            let sd = (draws.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (k as f64 - 1.0)).sqrt();
            let want = f64::from(mean.z_pred[i * dz + c]);
            assert!(
                (m - want).abs() < 5.0 * std / (k as f64).sqrt(),
                "transition {i} dim {c}: mean {m} vs {want}"
            );
            assert!(
                (sd / std - 1.0).abs() < 0.25,
                "transition {i} dim {c}: std {sd} vs {std}"
            );
        }
    }
}

#[test]
fn sampled_successors_follow_the_categorical_prior() {
    let dir = tempfile::tempdir().unwrap();
    let k = 300;
    let mean = encoded("rssm", dir.path());
    let (s, _) = sampled("rssm", dir.path(), k);
    let (dz, deter) = (mean.dz, 16);
    let mut b = open("rssm");
    let (_, params) = b.predict_prior(mean.n, &mean.z, &mean.u).unwrap();
    let probs = &params["stoch_probs_next"];
    for i in 0..mean.n {
        for j in 0..k {
            let row = &s.z_pred[(i * k + j) * dz..(i * k + j + 1) * dz];
            assert_eq!(
                &row[..deter],
                &mean.z_pred[i * dz..i * dz + deter],
                "deter is deterministic"
            );
            for g in row[deter..].chunks_exact(4) {
                assert_eq!(g.iter().filter(|&&x| x == 1.0).count(), 1);
                assert_eq!(g.iter().sum::<f32>(), 1.0);
            }
        }
        for c in 0..16 {
            let freq = (0..k)
                .map(|j| f64::from(s.z_pred[(i * k + j) * dz + deter + c]))
                .sum::<f64>()
                / k as f64;
            let p = f64::from(probs[i * 16 + c]);
            assert!(
                (freq - p).abs() < 5.0 * (p * (1.0 - p) / k as f64).sqrt() + 1e-9,
                "transition {i} class {c}: {freq} vs {p}"
            );
        }
    }
    let mut b = open("mlp");
    let err = encode_file(
        &mut b,
        &fixture("mlp").join("obs.npz"),
        &dir.path().join("x.npz"),
        Some((3, 0)),
        &NoReport,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("no prior"), "{err}");
    assert!(!dir.path().join("x.npz").exists());
}

#[test]
fn inspect_describes_a_bundle_and_fails_on_a_lying_one() {
    let dir = tempfile::tempdir().unwrap();
    let o = oodtool(dir.path(), &["inspect", fixture("rssm").to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("Dz = 32 from deter [16] + stoch [4, 4]")
            && text.contains("match the manifest"),
        "{text}"
    );
    assert!(text.contains(&open("rssm").sha256));
    let o = oodtool(dir.path(), &["inspect", fixture("lying").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("mismatch"), "{}", stderr(&o));
}

/// Brute-force mean distance of row i of `x` (width d) to its k nearest
/// other rows.
fn brute_knn(x: &[f32], d: usize, i: usize, k: usize) -> f64 {
    let n = x.len() / d;
    let mut dist: Vec<f64> = (0..n)
        .filter(|&j| j != i)
        .map(|j| {
            (0..d)
                .map(|c| f64::from(x[i * d + c] - x[j * d + c]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    dist.sort_by(f64::total_cmp);
    dist[..k].iter().sum::<f64>() / k as f64
}

#[test]
fn an_ivf_support_ranking_reports_how_often_it_got_the_exact_score() {
    use oodtool::world_model::sensitivity::SupportIndex;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.npz");
    oodtool_tests::Set::gaussian(5000, 8, 2, 0.0, 4).write(&path);
    let set = TransitionSet::load(&path).unwrap();
    let k = 5;
    let req = |support_index| Request {
        k,
        support_index,
        ..Request::default()
    };
    let (flat, flat_s) = run("mlp", &set, &req(SupportIndex::Flat));
    assert!(flat.support_check.is_none());
    // Below the plugin's threshold, auto is the flat search, unchecked.
    let (auto, auto_s) = run("mlp", &set, &req(SupportIndex::Auto));
    assert_eq!(auto_s.knn_score, flat_s.knn_score);
    assert!(auto.support_check.is_none());
    let (ivf, ivf_s) = run("mlp", &set, &req(SupportIndex::Ivf));
    let c = ivf.support_check.expect("an IVF ranking is checked");
    assert_eq!((c.requested, c.rows), (SupportIndex::Ivf, 1000));
    // The check's share, recomputed by brute force on the same rows.
    let exact = (0..1000)
        .map(|r| r * 5000 / 1000)
        .filter(|&i| {
            let want = brute_knn(&set.z_pred, 8, i, k);
            (f64::from(ivf_s.knn_score[i]) - want).abs() <= 1e-4 * want
        })
        .count();
    assert!(
        (c.exact_share - exact as f64 / 1000.0).abs() < 0.005,
        "{} against {exact} of 1000",
        c.exact_share
    );
    assert!(c.median_excess >= -1e-4 && c.max_excess >= c.median_excess);
}
