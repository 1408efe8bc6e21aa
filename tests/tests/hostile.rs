//! Hostile and broken inputs: each is refused with exit 2 and a message that
//! names the file, never a panic (101), an abort (134) or a signal.

use std::fs;
use std::path::Path;
use std::process::Output;

use oodtool_tests::{model_fixture, oodtool, stderr, stdout, Set};

fn ok(d: &Path, args: &[&str]) -> String {
    let o = oodtool(d, args);
    assert!(o.status.success(), "{args:?}: {}{}", stdout(&o), stderr(&o));
    stdout(&o) + &stderr(&o)
}

/// Exit 2, no signal, and the message contains every needle.
fn refused(o: &Output, what: &str, needles: &[&str]) {
    assert_eq!(
        o.status.code(),
        Some(2),
        "{what}: {}{}",
        stdout(o),
        stderr(o)
    );
    for n in needles {
        assert!(stderr(o).contains(n), "{what}: `{n}` not in {}", stderr(o));
    }
}

/// A kNN detector fitted on 300 Gaussian transitions and calibrated on 9
/// (n = 9: the rank table of the issue), and 50 rows to score.
fn calibrated(d: &Path, alpha: &str) -> Output {
    Set::gaussian(300, 4, 2, 0.0, 1).write(&d.join("train.npz"));
    Set::gaussian(9, 4, 2, 0.0, 2).write(&d.join("cal.npz"));
    Set::gaussian(50, 4, 2, 0.0, 3).write(&d.join("test.npz"));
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
            "--config",
            "k=5",
            "--force",
        ],
    );
    oodtool(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--alpha",
            alpha,
        ],
    )
}

fn meta(d: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(d.join("det/detector.json")).unwrap()).unwrap()
}

fn set_meta(d: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let mut m = meta(d);
    edit(&mut m);
    fs::write(d.join("det/detector.json"), m.to_string()).unwrap();
}

#[test]
fn the_rank_comes_from_the_typed_decimal_and_what_calibrate_writes_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for (alpha, k) in [
        ("0.3", 7),
        ("0.7", 3),
        ("0.9999999999999", 1),
        ("0.9999999999999999999", 1),
    ] {
        let o = calibrated(d, alpha);
        assert!(o.status.success(), "{alpha}: {}", stderr(&o));
        let table = stdout(&o);
        let row = table
            .lines()
            .find(|l| l.split_whitespace().next() == Some(alpha))
            .unwrap_or_else(|| panic!("{alpha}: no row in {table}"));
        let cols: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(cols[2], k.to_string(), "{alpha}: {row}");
        assert!(!stderr(&o).contains("+inf"), "{alpha}: {}", stderr(&o));
        assert_eq!(meta(d)["calibration"]["alpha_decimals"][0], alpha);
        // What calibrate wrote, score reads: the threshold is the k-th score.
        let scores = ok(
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
        assert!(scores.contains("50"), "{alpha}: {scores}");
    }
}

/// An edit of `detector.json`.
type Edit = dyn Fn(&mut serde_json::Value);

#[test]
fn a_malformed_calibration_is_refused_when_the_detector_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert!(calibrated(d, "0.3").status.success());
    let good = fs::read_to_string(d.join("det/detector.json")).unwrap();
    let cases: Vec<(&str, Box<Edit>, &str)> = vec![
        (
            "no alphas",
            Box::new(|m| {
                m["calibration"]["alphas"] = serde_json::json!([]);
                m["calibration"]["alpha_decimals"] = serde_json::json!([]);
            }),
            "no alphas",
        ),
        (
            "alpha 1",
            Box::new(|m| {
                m["calibration"]["alphas"] = serde_json::json!([1.0]);
                m["calibration"]
                    .as_object_mut()
                    .unwrap()
                    .remove("alpha_decimals");
            }),
            "between 0 and 1",
        ),
        (
            "decimal and float disagree",
            Box::new(|m| m["calibration"]["alpha_decimals"] = serde_json::json!(["0.2"])),
            "does not match",
        ),
        (
            "no scores",
            Box::new(|m| m["calibration"]["scores"] = serde_json::json!([])),
            "no scores",
        ),
        (
            "score count",
            Box::new(|m| m["calibration"]["data"]["n"] = serde_json::json!(10)),
            "9 scores",
        ),
        (
            "dz 0",
            Box::new(|m| m["dz"] = serde_json::json!(0)),
            "at least 1",
        ),
    ];
    for (what, edit, needle) in cases {
        fs::write(d.join("det/detector.json"), &good).unwrap();
        set_meta(d, edit);
        for args in [
            vec![
                "score",
                "--detector",
                "det",
                "--data",
                "test.npz",
                "--out",
                "s.csv",
            ],
            vec!["inspect", "det"],
        ] {
            let o = oodtool(d, &args);
            refused(&o, what, &["detector.json", needle]);
        }
        assert!(!d.join("s.csv").exists(), "{what}: a half-written output");
    }
}

#[test]
fn alphas_that_are_not_decimals_in_the_unit_interval_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for alpha in [
        "1",
        "0",
        "1.5",
        "nan",
        "inf",
        "-0.1",
        "0.12345678901234567891",
        "1e-401",
    ] {
        let o = calibrated(d, alpha);
        refused(&o, alpha, &["alpha"]);
    }
}

#[test]
fn hostile_sample_counts_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = model_fixture("noisy");
    let (m, obs) = (
        m.to_str().unwrap().to_owned(),
        m.join("obs.npz").to_str().unwrap().to_owned(),
    );
    for samples in ["18446744073709551615", "4294967296", "100000000"] {
        let o = oodtool(
            d,
            &[
                "encode",
                "--model",
                &m,
                "--obs",
                &obs,
                "--out",
                "s.npz",
                "--samples",
                samples,
            ],
        );
        refused(&o, samples, &["--samples"]);
        assert!(!d.join("s.npz").exists());
    }
}

#[test]
fn hostile_plugin_configs_are_refused_before_they_allocate_or_spawn() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    Set::gaussian(64, 4, 2, 0.0, 1).write(&d.join("train.npz"));
    let cases: [(&str, &[&str], &[&str]); 8] = [
        ("fm", &["threads=1000000000"], &["threads", "256"]),
        (
            "ensemble",
            &["threads=18446744073709551615"],
            &["threads", "256"],
        ),
        ("knn", &["threads=100000"], &["threads", "256"]),
        ("fm", &["width=100000000"], &["width", "cap"]),
        ("ensemble", &["members=100000"], &["members", "cap"]),
        ("fm", &["width=60000", "depth=200"], &["memory"]),
        (
            "ensemble",
            &["width=30000", "depth=100", "members=1000"],
            &["memory"],
        ),
        ("fm", &["steps=18446744073709551615"], &["steps", "cap"]),
    ];
    for (plugin, config, needles) in cases {
        let mut args = vec![
            "fit",
            "--surrogate",
            plugin,
            "--train",
            "train.npz",
            "--out",
            "det",
        ];
        for c in config {
            args.extend(["--config", c]);
        }
        let o = oodtool(d, &args);
        refused(&o, &format!("{plugin} {config:?}"), needles);
        assert!(
            !d.join("det").exists(),
            "{plugin} {config:?}: a detector was written"
        );
    }
}

#[test]
fn a_hostile_config_in_detector_json_is_refused_at_score_time() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert!(calibrated(d, "0.3").status.success());
    set_meta(d, |m| {
        m["config"]["threads"] = serde_json::json!(1u64 << 40)
    });
    let o = oodtool(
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
    refused(&o, "threads = 2^40", &["detector.json", "threads", "256"]);
}

#[test]
fn hostile_manifest_shapes_are_refused_naming_bundle_json() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let src = model_fixture("noisy");
    let shapes = [
        serde_json::json!([4294967296u64, 4294967296u64, 2]),
        serde_json::json!([0, 4]),
        serde_json::json!([1u64 << 40]),
    ];
    for shape in shapes {
        let b = d.join("bundle");
        let _ = fs::remove_dir_all(&b);
        fs::create_dir_all(&b).unwrap();
        for e in fs::read_dir(&src).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_file() {
                fs::copy(e.path(), b.join(e.file_name())).unwrap();
            }
        }
        let path = b.join("bundle.json");
        let mut m: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
        m["latent"][0]["shape"] = shape.clone();
        fs::write(&path, m.to_string()).unwrap();
        let obs = src.join("obs.npz");
        for args in [
            vec!["inspect", "bundle"],
            vec![
                "encode",
                "--model",
                "bundle",
                "--obs",
                obs.to_str().unwrap(),
                "--out",
                "z.npz",
            ],
        ] {
            let o = oodtool(d, &args);
            refused(&o, &format!("{shape} {args:?}"), &["bundle.json"]);
        }
        assert!(!d.join("z.npz").exists());
    }
}
