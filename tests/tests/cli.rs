//! The `oodtool` binary end to end, and its answers to bad input: a clear
//! message naming the file and the problem, exit code 2, nothing written.

use std::fs;
use std::path::Path;

use oodtool_tests::{fixtures_dir, oodtool, stderr, stdout, Set};

fn ok(cwd: &Path, args: &[&str]) -> String {
    let o = oodtool(cwd, args);
    assert!(
        o.status.success(),
        "oodtool {args:?} failed:\n{}{}",
        stdout(&o),
        stderr(&o)
    );
    stdout(&o)
}

/// Runs a command that must fail with exit code 2; returns stderr.
fn refused(cwd: &Path, args: &[&str]) -> String {
    let o = oodtool(cwd, args);
    assert_eq!(
        o.status.code(),
        Some(2),
        "oodtool {args:?}:\n{}{}",
        stdout(&o),
        stderr(&o)
    );
    stderr(&o)
}

fn data_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    Set::gaussian(2000, 4, 2, 0.0, 1).write(&dir.path().join("train.npz"));
    Set::gaussian(500, 4, 2, 0.0, 2).write(&dir.path().join("cal.npz"));
    Set::gaussian(500, 4, 2, 0.0, 3).write(&dir.path().join("test.npz"));
    Set::gaussian(500, 4, 2, 2.0, 4).write(&dir.path().join("ood.npz"));
    dir
}

fn fitted(dir: &Path) {
    ok(
        dir,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "train.npz",
            "--out",
            "det",
            "--config",
            "k=10",
        ],
    );
    ok(
        dir,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--alpha",
            "0.1",
            "--alpha",
            "0.05",
        ],
    );
}

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn synth_split_fit_calibrate_score_eval_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(
        d,
        &[
            "synth",
            "--out-prefix",
            "all",
            "--episodes",
            "60",
            "--steps",
            "20",
        ],
    );
    let out = ok(
        d,
        &[
            "split",
            "--data",
            "all.npz",
            "--fractions",
            "0.6,0.2,0.2",
            "--seed",
            "3",
            "--out-prefix",
            "d",
        ],
    );
    assert!(
        out.contains("d_train.npz") && out.contains("d_cal.npz") && out.contains("d_test.npz"),
        "{out}"
    );
    let fit = ok(
        d,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "d_train.npz",
            "--out",
            "det",
        ],
    );
    assert!(fit.contains("fitted knn"), "{fit}");
    let cal = ok(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "d_cal.npz",
            "--alpha",
            "0.1",
        ],
    );
    assert!(
        cal.contains("0.1") && cal.contains("240"),
        "n = 240 calibration transitions: {cal}"
    );

    ok(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "d_test.npz",
            "--out",
            "s.csv",
        ],
    );
    let csv = fs::read_to_string(d.join("s.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "index,score,p_value,ood");
    assert_eq!(lines.len(), 241);
    let flagged = lines[1..].iter().filter(|l| l.ends_with(",1")).count();
    assert!(
        flagged > 0 && flagged < 80,
        "{flagged} of 240 flagged at alpha 0.1"
    );

    ok(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "d_test.npz",
            "--out",
            "s.jsonl",
        ],
    );
    let first: serde_json::Value = serde_json::from_str(
        fs::read_to_string(d.join("s.jsonl"))
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    assert!(
        first["score"].is_number() && first["p_value"].is_number() && first["ood"].is_number(),
        "{first}"
    );
    ok(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "d_test.npz",
            "--out",
            "s.npy",
        ],
    );
    let npy: ndarray::Array2<f64> = ndarray_npy::read_npy(d.join("s.npy")).unwrap();
    assert_eq!(npy.dim(), (240, 4));

    let eval: serde_json::Value = serde_json::from_str(&ok(
        d,
        &[
            "eval",
            "--detector",
            "det",
            "--id",
            "d_test.npz",
            "--ood",
            "all_ood.npz",
            "--json",
        ],
    ))
    .unwrap();
    assert!(eval["auroc"].as_f64().unwrap() > 0.9, "{eval}");
    assert!(eval["fpr_at_95_tpr"].as_f64().unwrap() < 0.5, "{eval}");
    let rates = &eval["alphas"][0];
    assert_eq!(rates["alpha"].as_f64().unwrap(), 0.1);
    assert!(rates["ood_detection"].as_f64().unwrap() > 0.8, "{eval}");

    let inspect: serde_json::Value =
        serde_json::from_str(&ok(d, &["inspect", "det", "--json"])).unwrap();
    assert_eq!(inspect["plugin"]["name"], "knn");
    assert_eq!(inspect["schema_version"], 1);
    assert_eq!(inspect["calibration"]["data"]["n"], 240);
    assert_eq!(inspect["calibration"]["thresholds"][0]["k"], 217);
    assert!(inspect["model_sha256"].is_null());
    let text = ok(d, &["inspect", "det"]);
    assert!(
        text.contains("unbound") && text.contains("k = 217 of n = 240"),
        "{text}"
    );
}

#[test]
fn split_keeps_every_episode_in_one_part() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let set = Set::gaussian(400, 2, 1, 0.0, 5);
    set.write_with(
        &d.join("all.npz"),
        &[("group", (0..400).map(|i| i % 3).collect())],
    );
    ok(
        d,
        &[
            "split",
            "--data",
            "all.npz",
            "--by",
            "episode",
            "--fractions",
            "0.5,0.25,0.25",
            "--seed",
            "7",
            "--out-prefix",
            "p",
        ],
    );
    let mut seen = std::collections::HashMap::new();
    let mut total = 0;
    for part in ["train", "cal", "test"] {
        let mut npz =
            ndarray_npy::NpzReader::new(fs::File::open(d.join(format!("p_{part}.npz"))).unwrap())
                .unwrap();
        let ep: ndarray::Array1<i64> = npz.by_name("episode").unwrap();
        let group: ndarray::Array1<i64> = npz.by_name("group").unwrap();
        assert_eq!(group.len(), ep.len(), "extra keys travel along");
        total += ep.len();
        for e in ep {
            assert_eq!(
                *seen.entry(e).or_insert(part),
                part,
                "episode {e} split across parts"
            );
        }
    }
    assert_eq!(total, 400);
    assert_eq!(seen.values().filter(|p| **p == "train").count(), 20);
    let e = refused(
        d,
        &[
            "split",
            "--data",
            "all.npz",
            "--fractions",
            "0.5,0.6",
            "--out-prefix",
            "q",
        ],
    );
    assert!(e.contains("add up to 1"), "{e}");
    Set::gaussian(10, 2, 1, 0.0, 1).write(&d.join("tiny.npz"));
    let e = refused(
        d,
        &[
            "split",
            "--data",
            "tiny.npz",
            "--fractions",
            "0.5,0.25,0.25",
            "--out-prefix",
            "t",
        ],
    );
    assert!(e.contains("tiny.npz") && e.contains("too few"), "{e}");
    assert!(!d.join("t_train.npz").exists());
}

#[test]
fn calibrate_replaces_and_score_defaults_to_the_first_alpha() {
    let dir = data_dir();
    let d = dir.path();
    ok(
        d,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "train.npz",
            "--out",
            "det",
        ],
    );
    let o = oodtool(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "test.npz",
            "--out",
            "u.csv",
        ],
    );
    assert!(o.status.success());
    assert!(stderr(&o).contains("not calibrated"), "{}", stderr(&o));
    assert!(fs::read_to_string(d.join("u.csv"))
        .unwrap()
        .starts_with("index,score\n"));

    ok(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--alpha",
            "0.2",
        ],
    );
    let again = ok(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "test.npz",
            "--alpha",
            "0.05",
            "--alpha",
            "0.3",
        ],
    );
    assert!(again.contains("replaced"), "{again}");
    let inspect: serde_json::Value =
        serde_json::from_str(&ok(d, &["inspect", "det", "--json"])).unwrap();
    assert_eq!(inspect["calibration"]["data"]["file"], "test.npz");
    assert_eq!(
        inspect["calibration"]["alphas"],
        serde_json::json!([0.05, 0.3])
    );
    let out = ok(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "test.npz",
            "--out",
            "s.csv",
        ],
    );
    assert!(out.contains("alpha = 0.05"), "{out}");
    let out = ok(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "test.npz",
            "--alpha",
            "0.3",
            "--out",
            "s.csv",
        ],
    );
    assert!(out.contains("alpha = 0.3"), "{out}");
}

#[test]
fn score_marks_nonfinite_rows_ood_and_still_exits_zero() {
    let dir = data_dir();
    let d = dir.path();
    fitted(d);
    let mut set = Set::gaussian(20, 4, 2, 0.0, 9);
    set.z_pred[3 * 4 + 1] = f32::NAN;
    set.u[7 * 2] = f32::INFINITY;
    set.write(&d.join("bad.npz"));
    let o = oodtool(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "bad.npz",
            "--out",
            "s.csv",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("2 of 20 rows could not be scored"),
        "{}",
        stderr(&o)
    );
    let csv = fs::read_to_string(d.join("s.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows[3], "3,inf,0,1");
    assert_eq!(rows[7], "7,inf,0,1");
    assert!(!rows[0].contains("inf"));
}

#[test]
fn a_panicking_plugin_fails_closed_through_the_cli() {
    let dir = data_dir();
    let d = dir.path();
    let fx = fixtures_dir().to_str().unwrap().to_owned();
    ok(
        d,
        &[
            "fit",
            "--plugin-dir",
            &fx,
            "--surrogate",
            "panicky",
            "--train",
            "train.npz",
            "--out",
            "det",
            "--config",
            "panic_above=1.0",
        ],
    );
    let set = Set::gaussian(500, 4, 2, 0.0, 2);
    let calm: Vec<usize> = (0..set.n).filter(|&i| set.z_pred[i * 4] <= 1.0).collect();
    set.rows(&calm).write(&d.join("calm.npz"));
    ok(
        d,
        &[
            "calibrate",
            "--plugin-dir",
            &fx,
            "--detector",
            "det",
            "--data",
            "calm.npz",
            "--alpha",
            "0.1",
        ],
    );
    // Calibrating on rows the plugin cannot score is refused, not silently skewed.
    let o = oodtool(
        d,
        &[
            "calibrate",
            "--plugin-dir",
            &fx,
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--alpha",
            "0.1",
        ],
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("could not score"), "{}", stderr(&o));

    let o = oodtool(
        d,
        &[
            "score",
            "--plugin-dir",
            &fx,
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--out",
            "s.csv",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("deliberate panic"), "{}", stderr(&o));
    // The instance that panicked is not asked again, so every row it
    // would have scored is OOD, not only the rows it panics on.
    let csv = fs::read_to_string(d.join("s.csv")).unwrap();
    assert_eq!(csv.lines().skip(1).count(), set.n);
    for (i, line) in csv.lines().skip(1).enumerate() {
        assert!(line.ends_with(",inf,0,1"), "row {i}: {line}");
    }
    // A new process has a new instance: rows it can score are scored.
    let o = oodtool(
        d,
        &[
            "score",
            "--plugin-dir",
            &fx,
            "--detector",
            "det",
            "--data",
            "calm.npz",
            "--out",
            "c.csv",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = fs::read_to_string(d.join("c.csv")).unwrap();
    assert!(csv.lines().skip(1).all(|l| !l.contains("inf")), "{csv}");
}

#[test]
fn the_third_party_template_plugin_is_found_and_used() {
    let dir = data_dir();
    let d = dir.path();
    let listing = ok(d, &["plugins"]);
    assert!(listing.contains("mahalanobis"), "{listing}");
    let desc = ok(d, &["plugins", "--describe", "mahalanobis"]);
    assert!(desc.contains("ridge"), "{desc}");
    ok(
        d,
        &[
            "fit",
            "--surrogate",
            "mahalanobis",
            "--train",
            "train.npz",
            "--out",
            "det",
        ],
    );
    ok(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--alpha",
            "0.1",
        ],
    );
    let eval: serde_json::Value = serde_json::from_str(&ok(
        d,
        &[
            "eval",
            "--detector",
            "det",
            "--id",
            "test.npz",
            "--ood",
            "ood.npz",
            "--json",
        ],
    ))
    .unwrap();
    assert!(eval["auroc"].as_f64().unwrap() > 0.9, "{eval}");
}

#[test]
fn plugins_lists_rejected_files_with_their_reason() {
    let dir = tempfile::tempdir().unwrap();
    let fx = fixtures_dir().to_str().unwrap().to_owned();
    let out = ok(dir.path(), &["plugins", "--plugin-dir", &fx]);
    assert!(
        out.contains("libfuture_plugin") && out.contains("SDK version mismatch"),
        "{out}"
    );
    // Shared libraries that are not plugins (no root symbol: a foreign
    // library, the Python extension and the C library beside the
    // executable) are not listed.
    assert!(!out.contains("libnot_a_plugin"), "{out}");
    assert!(
        !out.contains("lib_oodtool") && !out.contains("liboodtool_c"),
        "{out}"
    );
    assert!(out.contains("knn"), "{out}");
}

#[test]
fn bad_fit_inputs_are_refused_with_exit_2_and_nothing_written() {
    let dir = data_dir();
    let d = dir.path();
    let before = entries(d);
    let mut nan = Set::gaussian(100, 4, 2, 0.0, 1);
    nan.z[57 * 4 + 2] = f32::NAN;
    nan.write(&d.join("nan.npz"));
    fs::write(d.join("empty.npz"), b"").unwrap();
    let bytes = fs::read(d.join("train.npz")).unwrap();
    fs::write(d.join("trunc.npz"), &bytes[..bytes.len() / 2]).unwrap();
    {
        let mut npz = ndarray_npy::NpzWriter::new(fs::File::create(d.join("nokey.npz")).unwrap());
        npz.add_array("z", &ndarray::Array2::<f32>::zeros((10, 4)))
            .unwrap();
        npz.add_array("u", &ndarray::Array2::<f32>::zeros((10, 2)))
            .unwrap();
        npz.finish().unwrap();
    }
    {
        let mut npz = ndarray_npy::NpzWriter::new(fs::File::create(d.join("zero.npz")).unwrap());
        for k in ["z", "z_pred"] {
            npz.add_array(k, &ndarray::Array2::<f32>::zeros((0, 4)))
                .unwrap();
        }
        npz.add_array("u", &ndarray::Array2::<f32>::zeros((0, 2)))
            .unwrap();
        npz.finish().unwrap();
    }
    {
        let mut npz =
            ndarray_npy::NpzWriter::new(fs::File::create(d.join("mismatch.npz")).unwrap());
        npz.add_array("z", &ndarray::Array2::<f32>::zeros((10, 4)))
            .unwrap();
        npz.add_array("u", &ndarray::Array2::<f32>::zeros((10, 2)))
            .unwrap();
        npz.add_array("z_pred", &ndarray::Array2::<f32>::zeros((10, 5)))
            .unwrap();
        npz.finish().unwrap();
    }
    let fit = |train: &str| {
        refused(
            d,
            &[
                "fit",
                "--surrogate",
                "knn",
                "--train",
                train,
                "--out",
                "det",
                "--config",
                "k=5",
            ],
        )
    };
    let cases = [
        ("nan.npz", vec!["nan.npz", "non-finite", "`z`", "row 57"]),
        ("empty.npz", vec!["empty.npz", "empty"]),
        ("trunc.npz", vec!["trunc.npz", "truncated or corrupt"]),
        ("nokey.npz", vec!["nokey.npz", "missing key `z_pred`"]),
        ("zero.npz", vec!["zero.npz", "no transitions"]),
        (
            "mismatch.npz",
            vec!["mismatch.npz", "`z_pred`", "must agree"],
        ),
        ("absent.npz", vec!["absent.npz", "cannot open"]),
    ];
    for (file, needles) in cases {
        let e = fit(file);
        for n in needles {
            assert!(e.contains(n), "fit on {file}: expected `{n}` in: {e}");
        }
        assert!(
            !d.join("det").exists(),
            "fit on {file} left a detector behind"
        );
    }
    let e = refused(
        d,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "train.npz",
            "--out",
            "det",
            "--config",
            "kay=3",
        ],
    );
    assert!(e.contains("kay"), "{e}");
    let e = refused(
        d,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "train.npz",
            "--out",
            "det",
            "--config",
            "k=-1",
        ],
    );
    assert!(e.contains("`k`") || e.contains("invalid value"), "{e}");
    let e = refused(
        d,
        &[
            "fit",
            "--surrogate",
            "nosuch",
            "--train",
            "train.npz",
            "--out",
            "det",
        ],
    );
    assert!(e.contains("nosuch") && e.contains("knn"), "{e}");
    let mut after = entries(d);
    after.retain(|f| {
        ![
            "nan.npz",
            "empty.npz",
            "trunc.npz",
            "nokey.npz",
            "zero.npz",
            "mismatch.npz",
        ]
        .contains(&f.as_str())
    });
    assert_eq!(after, before, "nothing half-written");
}

#[test]
fn an_existing_out_folder_needs_force() {
    let dir = data_dir();
    let d = dir.path();
    fitted(d);
    let e = refused(
        d,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "train.npz",
            "--out",
            "det",
        ],
    );
    assert!(e.contains("--force"), "{e}");
    let inspect = ok(d, &["inspect", "det", "--json"]);
    assert!(inspect.contains("\"k\": 10"), "the old detector is intact");
    ok(
        d,
        &[
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "train.npz",
            "--out",
            "det",
            "--force",
            "--config",
            "k=3",
        ],
    );
    assert!(ok(d, &["inspect", "det", "--json"]).contains("\"k\": 3"));
    assert_eq!(
        entries(d).iter().filter(|e| e.starts_with('.')).count(),
        0,
        "no staging folders left"
    );
}

#[test]
fn bad_calibrate_and_score_inputs_are_refused() {
    let dir = data_dir();
    let d = dir.path();
    fitted(d);
    let meta_before = fs::read(d.join("det/detector.json")).unwrap();
    Set::gaussian(100, 5, 2, 0.0, 1).write(&d.join("dz5.npz"));
    Set::gaussian(100, 4, 3, 0.0, 1).write(&d.join("du3.npz"));
    let mut nan = Set::gaussian(100, 4, 2, 0.0, 1);
    nan.u[11 * 2 + 1] = f32::NEG_INFINITY;
    nan.write(&d.join("nan.npz"));

    let cal = |data: &str, alpha: &str| {
        refused(
            d,
            &[
                "calibrate",
                "--detector",
                "det",
                "--data",
                data,
                "--alpha",
                alpha,
            ],
        )
    };
    let e = cal("dz5.npz", "0.1");
    assert!(
        e.contains("dz5.npz") && e.contains("dimension mismatch") && e.contains("Dz = 5"),
        "{e}"
    );
    let e = cal("du3.npz", "0.1");
    assert!(e.contains("Du = 3"), "{e}");
    let e = cal("nan.npz", "0.1");
    assert!(
        e.contains("nan.npz") && e.contains("`u`") && e.contains("row 11"),
        "{e}"
    );
    for alpha in ["0", "1", "1.5", "-0.2", "abc"] {
        let e = cal("cal.npz", alpha);
        assert!(
            e.contains("alpha") || e.contains("number"),
            "alpha {alpha}: {e}"
        );
    }
    assert_eq!(
        fs::read(d.join("det/detector.json")).unwrap(),
        meta_before,
        "the detector is unchanged"
    );

    let e = refused(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "dz5.npz",
            "--out",
            "s.csv",
        ],
    );
    assert!(
        e.contains("dz5.npz") && e.contains("dimension mismatch"),
        "{e}"
    );
    assert!(!d.join("s.csv").exists());
    let e = refused(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--out",
            "s.txt",
        ],
    );
    assert!(e.contains(".csv"), "{e}");
    let e = refused(
        d,
        &[
            "score",
            "--detector",
            "nodet",
            "--data",
            "cal.npz",
            "--out",
            "s.csv",
        ],
    );
    assert!(e.contains("nodet"), "{e}");
    let e = refused(d, &["eval", "--detector", "det", "--data", "cal.npz"]);
    assert!(e.contains("cal.npz") && e.contains("label"), "{e}");
}

#[test]
fn eval_reads_one_labelled_file() {
    let dir = data_dir();
    let d = dir.path();
    fitted(d);
    let set = Set::gaussian(300, 4, 2, 0.0, 20).concat(&Set::gaussian(300, 4, 2, 2.0, 21));
    set.write_with(
        &d.join("mixed.npz"),
        &[("label", (0..600).map(|i| i64::from(i >= 300)).collect())],
    );
    let eval: serde_json::Value = serde_json::from_str(&ok(
        d,
        &["eval", "--detector", "det", "--data", "mixed.npz", "--json"],
    ))
    .unwrap();
    assert_eq!(eval["n_id"], 300);
    assert_eq!(eval["n_ood"], 300);
    assert_eq!(eval["alphas"].as_array().unwrap().len(), 2);
    assert!(eval["auroc"].as_f64().unwrap() > 0.9);
}

/// fit, calibrate, score twice (the reloaded detector scores identically),
/// eval, and bad configs that must name their key.
fn trained_surrogate_end_to_end(surrogate: &str, config: &[&str], bad: &[(&str, &str)]) {
    let dir = data_dir();
    let d = dir.path();
    let mut fit = vec![
        "fit",
        "--surrogate",
        surrogate,
        "--train",
        "train.npz",
        "--out",
        "det",
        "--seed",
        "3",
    ];
    for c in config {
        fit.extend(["--config", c]);
    }
    ok(d, &fit);
    ok(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--alpha",
            "0.1",
        ],
    );
    ok(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "test.npz",
            "--out",
            "a.csv",
        ],
    );
    ok(
        d,
        &[
            "score",
            "--detector",
            "det",
            "--data",
            "test.npz",
            "--out",
            "b.csv",
        ],
    );
    assert_eq!(
        fs::read(d.join("a.csv")).unwrap(),
        fs::read(d.join("b.csv")).unwrap(),
        "reloaded detectors score identically"
    );
    let eval: serde_json::Value = serde_json::from_str(&ok(
        d,
        &[
            "eval",
            "--detector",
            "det",
            "--id",
            "test.npz",
            "--ood",
            "ood.npz",
            "--json",
        ],
    ))
    .unwrap();
    assert!(eval["auroc"].as_f64().unwrap() > 0.8, "{surrogate}: {eval}");
    for (pair, key) in bad {
        let e = refused(
            d,
            &[
                "fit",
                "--surrogate",
                surrogate,
                "--train",
                "train.npz",
                "--out",
                "bad",
                "--config",
                pair,
            ],
        );
        assert!(e.contains(key), "{pair}: {e}");
        assert!(!d.join("bad").exists());
    }
}

#[test]
fn the_ensemble_surrogate_end_to_end_and_its_bad_config() {
    trained_surrogate_end_to_end(
        "ensemble",
        &["members=4", "width=16", "epochs=8"],
        &[
            ("members=1", "members"),
            ("width=-2", "width"),
            ("epochs=0", "epochs"),
            ("colour=3", "colour"),
        ],
    );
}

#[test]
fn the_flow_matching_surrogate_end_to_end_and_its_bad_config() {
    trained_surrogate_end_to_end(
        "fm",
        &["width=32", "epochs=10"],
        &[
            ("steps=0", "steps"),
            ("width=-1", "width"),
            ("mode=exact", "mode"),
            ("colour=3", "colour"),
        ],
    );
}
