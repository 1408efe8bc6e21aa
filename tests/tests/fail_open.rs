//! Routes by which a detector could say "safe" when it cannot know, each
//! closed: a threshold of +inf, and a calibration made under another config.

use std::fs;
use std::path::Path;

use oodtool_tests::{oodtool, stderr, stdout, Set};

fn run(d: &Path, args: &[&str]) -> std::process::Output {
    oodtool(d, args)
}

fn ok(d: &Path, args: &[&str]) -> String {
    let o = run(d, args);
    assert!(o.status.success(), "{args:?}: {}{}", stdout(&o), stderr(&o));
    stdout(&o) + &stderr(&o)
}

fn refused(d: &Path, args: &[&str], needle: &str) {
    let o = run(d, args);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{args:?}: {}{}",
        stdout(&o),
        stderr(&o)
    );
    assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
}

fn meta(d: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(d.join("det/detector.json")).unwrap()).unwrap()
}

/// A kNN detector fitted on 300 Gaussian transitions, and `n_cal` more to
/// calibrate on, and 50 to score.
fn setup(d: &Path, n_cal: usize) {
    Set::gaussian(300, 4, 2, 0.0, 1).write(&d.join("train.npz"));
    Set::gaussian(n_cal, 4, 2, 0.0, 2).write(&d.join("cal.npz"));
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
        ],
    );
}

#[test]
fn an_infinite_threshold_is_refused_unless_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d, 5);
    // Five scores cannot give a finite threshold at alpha 0.05 (rank 6 > 5).
    let cal = [
        "calibrate",
        "--detector",
        "det",
        "--data",
        "cal.npz",
        "--alpha",
        "0.05",
        "--alpha",
        "0.5",
    ];
    refused(d, &cal, "+inf");
    refused(d, &cal, "--allow-infinite-threshold");
    assert!(meta(d)["calibration"].is_null(), "nothing written");

    let mut allowed = cal.to_vec();
    allowed.push("--allow-infinite-threshold");
    assert!(ok(d, &allowed).contains("+inf"));
    // The first alpha (0.05, the default) cannot reject; 0.5 can.
    let score = [
        "score",
        "--detector",
        "det",
        "--data",
        "test.npz",
        "--out",
        "s.csv",
    ];
    refused(d, &score, "+inf");
    assert!(!d.join("s.csv").exists());
    let mut at_half = score.to_vec();
    at_half.extend(["--alpha", "0.5"]);
    ok(d, &at_half);
    let mut anyway = score.to_vec();
    anyway.push("--allow-infinite-threshold");
    let out = ok(d, &anyway);
    assert!(out.contains("0 OOD"), "{out}");
}

#[test]
fn editing_the_config_invalidates_the_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d, 100);
    let cal = [
        "calibrate",
        "--detector",
        "det",
        "--data",
        "cal.npz",
        "--alpha",
        "0.1",
    ];
    ok(d, &cal);
    let score = [
        "score",
        "--detector",
        "det",
        "--data",
        "test.npz",
        "--out",
        "s.csv",
    ];
    ok(d, &score);
    let path = d.join("det/detector.json");
    let original = fs::read_to_string(&path).unwrap();

    // Threads change no score: editing them keeps the calibration.
    let mut m = meta(d);
    m["config"]["threads"] = 1.into();
    fs::write(&path, m.to_string()).unwrap();
    ok(d, &score);

    let mut m: serde_json::Value = serde_json::from_str(&original).unwrap();
    m["config"]["k"] = 7.into();
    fs::write(&path, m.to_string()).unwrap();
    refused(d, &score, "changed after calibration");
    refused(
        d,
        &[
            "eval",
            "--detector",
            "det",
            "--id",
            "test.npz",
            "--ood",
            "test.npz",
        ],
        "changed after calibration",
    );
    ok(d, &cal);
    ok(d, &score);
}

#[test]
fn calibrating_on_the_training_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d, 100);
    let cal = [
        "calibrate",
        "--detector",
        "det",
        "--data",
        "train.npz",
        "--alpha",
        "0.1",
    ];
    refused(d, &cal, "training file");
    assert!(meta(d)["calibration"].is_null(), "nothing written");
    // A copy under another name is the same file.
    fs::copy(d.join("train.npz"), d.join("copy.npz")).unwrap();
    refused(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "copy.npz",
            "--alpha",
            "0.1",
        ],
        "training file",
    );
}
