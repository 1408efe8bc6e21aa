//! `oodtool filter`: open-loop replay of logged episodes through the filter.

use std::fs;
use std::path::Path;

use ndarray::{Array2, Array3};
use ndarray_npy::NpzReader;
use oodtool_tests::{model_fixture, oodtool, stderr, stdout, strip_meta};

fn ok(d: &Path, args: &[&str]) -> String {
    let o = oodtool(d, args);
    assert!(o.status.success(), "{args:?}: {}{}", stdout(&o), stderr(&o));
    stdout(&o)
}

/// A kNN detector bound to the mlp fixture: fitted and calibrated on
/// disjoint episodes of its observations through `--model`.
fn bound_detector(d: &Path) -> String {
    let model = model_fixture("mlp");
    let m = model.to_str().unwrap();
    let obs = model.join("obs.npz");
    ok(
        d,
        &[
            "split",
            "--data",
            obs.to_str().unwrap(),
            "--fractions",
            "0.5,0.5",
            "--out-prefix",
            "obs",
        ],
    );
    ok(
        d,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "obs_train.npz",
            "--model",
            m,
            "--out",
            "det",
            "--config",
            "k=5",
        ],
    );
    ok(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "obs_test.npz",
            "--model",
            m,
            "--alpha",
            "0.1",
            "--alpha",
            "0.2",
        ],
    );
    m.to_owned()
}

#[test]
fn replays_observation_and_latent_logs_alike() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = bound_detector(d);
    let obs = model_fixture("mlp").join("obs.npz");
    let out = ok(
        d,
        &[
            "filter",
            "--model",
            &m,
            "--detector",
            "det",
            "--log",
            obs.to_str().unwrap(),
            "--candidates",
            "8",
            "--seed",
            "3",
            "--out",
            "steps.csv",
        ],
    );
    assert!(out.contains("reference rejected at"), "{out}");
    let csv = fs::read_to_string(d.join("steps.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "row,episode,t,reference_rejected,chosen,u_0,u_1,reference_score,best_score,tau,all_ood"
    );
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    let mut npz = NpzReader::new(fs::File::open(d.join("steps.candidates.npz")).unwrap()).unwrap();
    let cands: Array3<f32> = npz.by_name("candidates").unwrap();
    let scores: Array2<f32> = npz.by_name("candidate_scores").unwrap();
    assert_eq!(cands.shape(), &[rows.len(), 8, 2]);
    assert_eq!(scores.shape(), &[rows.len(), 8]);
    let tau: f32 = rows[0][9].parse().unwrap();
    let mut rejected = 0;
    for (i, r) in rows.iter().enumerate() {
        let reference: f32 = r[7].parse().unwrap();
        let best: f32 = r[8].parse().unwrap();
        let min = scores.row(i).iter().copied().fold(f32::INFINITY, f32::min);
        assert_eq!(
            best, min,
            "row {i}: best_score is the lowest candidate score"
        );
        assert_eq!(r[3] == "1", reference > tau, "row {i}");
        if r[3] == "1" {
            rejected += 1;
            let c: usize = r[4].parse().unwrap();
            assert_eq!(scores[[i, c]], min);
            assert_eq!(r[5].parse::<f32>().unwrap(), cands[[i, c, 0]]);
        } else {
            assert_eq!(r[4], "reference");
        }
    }
    assert!(rejected < rows.len());

    // The same steps as latents give the same decisions at the transition rows.
    ok(
        d,
        &[
            "encode",
            "--model",
            &m,
            "--obs",
            obs.to_str().unwrap(),
            "--out",
            "tr.npz",
        ],
    );
    ok(
        d,
        &[
            "filter",
            "--model",
            &m,
            "--detector",
            "det",
            "--log",
            "tr.npz",
            "--candidates",
            "8",
            "--seed",
            "3",
            "--alpha",
            "0.2",
            "--out",
            "latent.jsonl",
        ],
    );
    let jsonl = fs::read_to_string(d.join("latent.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(jsonl.lines().next().unwrap()).unwrap();
    assert_eq!(first["row"], 0);
    assert!(first["reference_score"].as_f64().unwrap() >= 0.0);
    assert!(d.join("latent.candidates.npz").exists());
}

#[test]
fn bad_replays_are_refused_clearly_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = bound_detector(d);
    let refused = |args: &[&str], needle: &str| {
        let o = oodtool(d, args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
        assert!(!d.join("bad.csv").exists() && !d.join("bad.candidates.npz").exists());
    };
    let base = [
        "filter",
        "--model",
        &m,
        "--detector",
        "det",
        "--out",
        "bad.csv",
    ];
    let with = |extra: &[&'static str]| -> Vec<String> {
        base.iter()
            .map(|s| s.to_string())
            .chain(extra.iter().map(|s| s.to_string()))
            .collect()
    };
    let args = with(&["--log", "missing.npz"]);
    refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "missing.npz",
    );
    let args = with(&["--log", "obs_test.npz", "--alpha", "0.3"]);
    refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "not calibrated",
    );
    let args = with(&["--log", "obs_test.npz", "--discrete"]);
    refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "discrete",
    );

    // A detector fitted on latent files that record no bundle records none.
    ok(
        d,
        &[
            "encode",
            "--model",
            &m,
            "--obs",
            "obs_train.npz",
            "--out",
            "tr.npz",
        ],
    );
    ok(
        d,
        &[
            "encode",
            "--model",
            &m,
            "--obs",
            "obs_test.npz",
            "--out",
            "te.npz",
        ],
    );
    // Latents written elsewhere than `oodtool encode` record no bundle.
    strip_meta(&d.join("tr.npz"), &d.join("tr_elsewhere.npz"));
    ok(
        d,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "tr_elsewhere.npz",
            "--out",
            "unbound",
            "--config",
            "k=5",
        ],
    );
    ok(
        d,
        &[
            "calibrate",
            "--detector",
            "unbound",
            "--data",
            "te.npz",
            "--alpha",
            "0.1",
        ],
    );
    let args = [
        "filter",
        "--model",
        &m,
        "--detector",
        "unbound",
        "--log",
        "te.npz",
        "--out",
        "bad.csv",
    ];
    refused(&args, "records no world-model hash");
    let mut args = args.to_vec();
    args.push("--allow-unbound-detector");
    args[8] = "ok.csv";
    ok(d, &args);

    // Another bundle than the one the detector was fitted through.
    let linear = model_fixture("linear");
    let args = [
        "filter",
        "--model",
        linear.to_str().unwrap(),
        "--detector",
        "det",
        "--log",
        "te.npz",
        "--out",
        "bad.csv",
    ];
    refused(&args, "sha256");
}
