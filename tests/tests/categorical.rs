//! Trained surrogates on a latent with a categorical part in which most
//! classes are never active (models/fixtures/rssm_sparse): fm and the
//! ensemble fit, calibrate and score with finite scores, thresholds of the
//! order of the median score and the guarantee's false-rejection rate; a
//! row that activates a never-seen class scores above tau by exactly the
//! documented novelty amount; data of another layout is refused; and a
//! plugin built before layouts still loads and works.

use std::fs;
use std::path::Path;

use ndarray::{Array1, Array2};
use ndarray_npy::{NpzReader, NpzWriter};
use oodtool_tests::{fixture_lib, oodtool, stderr, stdout, workspace_root};

fn ok(d: &Path, args: &[&str]) -> String {
    let o = oodtool(d, args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    stdout(&o)
}

/// The scores column of `score --out X.npy` (index, score, p-value, OOD).
fn scores(d: &Path, detector: &str, data: &str) -> Vec<f64> {
    let out = format!("{detector}_{}.npy", data.trim_end_matches(".npz"));
    ok(
        d,
        &[
            "score",
            "--detector",
            detector,
            "--data",
            data,
            "--out",
            &out,
        ],
    );
    let a: ndarray::Array2<f64> = ndarray_npy::read_npy(d.join(&out)).unwrap();
    a.column(1).to_vec()
}

fn tau(d: &Path, detector: &str) -> f64 {
    let text = ok(
        d,
        &[
            "eval",
            "--detector",
            detector,
            "--id",
            "p_cal.npz",
            "--ood",
            "p_test.npz",
            "--json",
        ],
    );
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["alphas"][0]["tau"].as_f64().unwrap()
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

struct Latents {
    z: Array2<f32>,
    u: Array2<f32>,
    z_pred: Array2<f32>,
    episode: Array1<i64>,
    layout: Option<Array1<u8>>,
}

fn read(path: &Path) -> Latents {
    let mut r = NpzReader::new(fs::File::open(path).unwrap()).unwrap();
    let layout = r.by_name("meta.latent_layout.npy").ok();
    Latents {
        z: r.by_name("z.npy").unwrap(),
        u: r.by_name("u.npy").unwrap(),
        z_pred: r.by_name("z_pred.npy").unwrap(),
        episode: r.by_name("episode.npy").unwrap(),
        layout,
    }
}

fn write(path: &Path, l: &Latents) {
    let mut w = NpzWriter::new(fs::File::create(path).unwrap());
    w.add_array("z", &l.z).unwrap();
    w.add_array("u", &l.u).unwrap();
    w.add_array("z_pred", &l.z_pred).unwrap();
    w.add_array("episode", &l.episode).unwrap();
    if let Some(m) = &l.layout {
        w.add_array("meta.latent_layout", m).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn fm_and_the_ensemble_are_finite_calibrated_and_bounded_on_a_sparse_categorical_latent() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let bundle = workspace_root().join("models/fixtures/rssm_sparse");
    let (b, obs) = (
        bundle.to_str().unwrap().to_owned(),
        bundle.join("obs.npz").to_str().unwrap().to_owned(),
    );
    ok(
        d,
        &["encode", "--model", &b, "--obs", &obs, "--out", "all.npz"],
    );
    ok(d, &["split", "--data", "all.npz", "--out-prefix", "p"]);
    let train = read(&d.join("p_train.npz"));
    assert!(train.layout.is_some(), "encode records the layout");
    // Columns of the categorical part (after deter's 16) never active in training.
    let never: Vec<usize> = (16..train.z.ncols())
        .filter(|&j| train.z.column(j).iter().all(|v| *v == 0.0))
        .collect();
    assert!(never.len() > 40, "{} never-active classes", never.len());

    for s in ["fm", "ensemble"] {
        ok(
            d,
            &[
                "fit",
                "--surrogate",
                s,
                "--train",
                "p_train.npz",
                "--out",
                s,
            ],
        );
        let meta = fs::read_to_string(d.join(s).join("detector.json")).unwrap();
        assert!(meta.contains(r#""kind": "categorical""#), "{meta}");
        ok(
            d,
            &[
                "calibrate",
                "--detector",
                s,
                "--data",
                "p_cal.npz",
                "--alpha",
                "0.1",
            ],
        );
        let cal = scores(d, s, "p_cal.npz");
        let test = scores(d, s, "p_test.npz");
        let t = tau(d, s);
        assert!(
            cal.iter().chain(&test).all(|v| v.is_finite()),
            "{s}: finite"
        );
        let m = median(&cal);
        assert!(
            t.abs() <= 100.0 * m.abs().max(1e-9) && t > m,
            "{s}: tau {t} against median {m}"
        );
        // The guarantee: P(reject) <= alpha, and >= alpha - 1/(n+1); the
        // test split's rate within 3 standard errors of that band.
        let n = test.len() as f64;
        let frr = test.iter().filter(|v| **v > t).count() as f64 / n;
        let se = (0.1f64 * 0.9 / n).sqrt();
        let ncal = cal.len() as f64;
        assert!(
            frr <= 0.1 + 3.0 * se && frr >= 0.1 - 1.0 / (ncal + 1.0) - 3.0 * se,
            "{s}: false-rejection rate {frr} on {n} rows"
        );

        // One held-out row with a never-seen class switched on in z and in
        // z_pred (the rest of the row unchanged): the network never sees
        // that column, so the score rises by exactly the novelty amount, the
        // spread of the training rows' scores.
        let test_set = read(&d.join("p_test.npz"));
        let (j, row) = (never[0], 0usize);
        let one = |l: &Latents, on: bool| {
            let mut z = l.z.slice(ndarray::s![row..row + 1, ..]).to_owned();
            let mut zp = l.z_pred.slice(ndarray::s![row..row + 1, ..]).to_owned();
            if on {
                z[[0, j]] = 1.0;
                zp[[0, j]] = 1.0;
            }
            Latents {
                z,
                u: l.u.slice(ndarray::s![row..row + 1, ..]).to_owned(),
                z_pred: zp,
                episode: l.episode.slice(ndarray::s![row..row + 1]).to_owned(),
                layout: l.layout.clone(),
            }
        };
        write(&d.join("plain.npz"), &one(&test_set, false));
        write(&d.join("novel.npz"), &one(&test_set, true));
        let plain = scores(d, s, "plain.npz")[0];
        let novel = scores(d, s, "novel.npz")[0];
        let tr = scores(d, s, "p_train.npz");
        let spread = tr.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - tr.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(
            novel.is_finite() && novel > t,
            "{s}: novel row {novel}, tau {t}"
        );
        // Finite however far out: rows of huge and tiny finite values.
        let mut wild = one(&test_set, false);
        let extremes = [3.0e38f32, -3.0e38, 1.0e30, -1.0e-30, 0.0, 7.5];
        let mut rows = Vec::new();
        for (k, &v) in extremes.iter().enumerate() {
            let mut z = wild.z.clone();
            let mut zp = wild.z_pred.clone();
            z.iter_mut().for_each(|x| *x = v);
            zp.iter_mut()
                .enumerate()
                .for_each(|(i, x)| *x = extremes[(i + k) % extremes.len()]);
            rows.push((z, zp));
        }
        let n = rows.len();
        wild.z = ndarray::concatenate(
            ndarray::Axis(0),
            &rows.iter().map(|r| r.0.view()).collect::<Vec<_>>(),
        )
        .unwrap();
        wild.z_pred = ndarray::concatenate(
            ndarray::Axis(0),
            &rows.iter().map(|r| r.1.view()).collect::<Vec<_>>(),
        )
        .unwrap();
        wild.u = ndarray::Array2::from_elem((n, wild.u.ncols()), 1.0e20);
        wild.episode = ndarray::Array1::zeros(n);
        write(&d.join("wild.npz"), &wild);
        let w = scores(d, s, "wild.npz");
        assert!(w.iter().all(|v| v.is_finite()), "{s}: {w:?}");
        let rise = novel - plain;
        assert!(
            (rise - spread).abs() <= 0.02 * spread.abs() + 1e-3,
            "{s}: the row rose by {rise}, the training spread is {spread}"
        );
    }

    // The same rows without a recorded layout read as all continuous: another layout.
    let mut bare = read(&d.join("p_test.npz"));
    bare.layout = None;
    write(&d.join("bare.npz"), &bare);
    let o = oodtool(
        d,
        &[
            "score",
            "--detector",
            "fm",
            "--data",
            "bare.npz",
            "--out",
            "x.npy",
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("bare.npz") && stderr(&o).contains("latent layout"),
        "{}",
        stderr(&o)
    );
    assert!(!d.join("x.npy").exists());
}

#[test]
fn a_plugin_built_before_layouts_loads_reports_it_and_sees_the_latent_as_continuous() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let plugins = d.join("plugins");
    fs::create_dir(&plugins).unwrap();
    fs::copy(
        fixture_lib("legacy_plugin"),
        plugins.join("liblegacy_plugin.so"),
    )
    .unwrap();
    let p = plugins.to_str().unwrap();
    let listing = ok(d, &["plugins", "--plugin-dir", p, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&listing).unwrap();
    let legacy = v["plugins"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["name"] == "legacy")
        .unwrap_or_else(|| panic!("{listing}"));
    assert_eq!(legacy["status"], "loaded");
    assert_eq!(legacy["sdk_version"], "0.1.0");
    assert_eq!(legacy["latent_layout"], false);
    let knn = v["plugins"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["name"] == "knn")
        .unwrap();
    assert_eq!(knn["latent_layout"], true);

    let bundle = workspace_root().join("models/fixtures/rssm_sparse");
    let obs = bundle.join("obs.npz");
    ok(
        d,
        &[
            "encode",
            "--model",
            bundle.to_str().unwrap(),
            "--obs",
            obs.to_str().unwrap(),
            "--out",
            "all.npz",
        ],
    );
    ok(d, &["split", "--data", "all.npz", "--out-prefix", "p"]);
    let o = oodtool(
        d,
        &[
            "fit",
            "--plugin-dir",
            p,
            "--surrogate",
            "legacy",
            "--train",
            "p_train.npz",
            "--out",
            "det",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("before latent layouts") && stderr(&o).contains("continuous"),
        "{}",
        stderr(&o)
    );
    ok(
        d,
        &[
            "calibrate",
            "--plugin-dir",
            p,
            "--detector",
            "det",
            "--data",
            "p_cal.npz",
            "--alpha",
            "0.1",
        ],
    );
    let s = ok(
        d,
        &[
            "score",
            "--plugin-dir",
            p,
            "--detector",
            "det",
            "--data",
            "p_test.npz",
            "--out",
            "s.csv",
        ],
    );
    assert!(!s.is_empty() || d.join("s.csv").exists());
}
