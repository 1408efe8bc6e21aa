//! Routes by which a detector could say "safe" when it cannot know, each
//! closed: a threshold of +inf, a calibration made under another config,
//! calibration data that shares rows with the training data or holds
//! correlated samples, and latents encoded by another world model.

use std::fs;
use std::path::Path;

use oodtool_tests::{model_fixture, oodtool, stderr, stdout, strip_meta, Set};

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

#[test]
fn calibration_data_sharing_rows_with_the_training_data_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    setup(d, 100);
    // A new file, most of it fresh, five rows taken from the training set.
    let train = Set::gaussian(300, 4, 2, 0.0, 1);
    let cal = Set::gaussian(100, 4, 2, 0.0, 2);
    cal.concat(&train.rows(&[3, 50, 51, 120, 299]))
        .write(&d.join("mixed.npz"));
    let args = |data: &'static str| {
        [
            "calibrate",
            "--detector",
            "det",
            "--data",
            data,
            "--alpha",
            "0.1",
        ]
    };
    refused(
        d,
        &args("mixed.npz"),
        "5 of 105 calibration transitions are also training transitions",
    );
    assert!(meta(d)["calibration"].is_null(), "nothing written");
    ok(d, &args("cal.npz"));
    // The fingerprints are covered by the integrity check.
    fs::write(d.join("det/train_rows.bin"), [0u8; 16]).unwrap();
    refused(d, &args("cal.npz"), "train_rows.bin");
}

/// The noisy fixture's observations split by episode; the training half
/// encoded once per transition, the calibration half with 4 sampled
/// successors each.
fn sampled_setup(d: &Path) {
    let model = model_fixture("noisy");
    let model = model.to_str().unwrap();
    let obs = model_fixture("noisy").join("obs.npz");
    ok(
        d,
        &[
            "split",
            "--data",
            obs.to_str().unwrap(),
            "--by",
            "episode",
            "--fractions",
            "0.5,0.5",
            "--names",
            "train,cal",
            "--out-prefix",
            "obs",
        ],
    );
    ok(
        d,
        &[
            "encode",
            "--model",
            model,
            "--obs",
            "obs_train.npz",
            "--out",
            "train.npz",
        ],
    );
    ok(
        d,
        &[
            "encode",
            "--model",
            model,
            "--obs",
            "obs_cal.npz",
            "--out",
            "cal_k4.npz",
            "--samples",
            "4",
        ],
    );
    ok(
        d,
        &[
            "encode",
            "--model",
            model,
            "--obs",
            "obs_cal.npz",
            "--out",
            "cal.npz",
        ],
    );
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
            "k=3",
        ],
    );
}

#[test]
fn sampled_successors_are_refused_for_calibration_unless_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    sampled_setup(d);
    let mut args = vec![
        "calibrate",
        "--detector",
        "det",
        "--data",
        "cal_k4.npz",
        "--alpha",
        "0.2",
    ];
    refused(d, &args, "4 sampled successors of each transition");
    assert!(meta(d)["calibration"].is_null(), "nothing written");
    args.push("--allow-sampled-rows");
    ok(d, &args);
    // Encoded means are one row per transition.
    args[4] = "cal.npz";
    args.pop();
    ok(d, &args);
}

/// Reads a metadata entry of an `.npz` file.
fn meta_entry(path: &Path, key: &str) -> Option<String> {
    let mut npz = ndarray_npy::NpzReader::new(fs::File::open(path).unwrap()).unwrap();
    let bytes: ndarray::Array1<u8> = npz.by_name(key).ok()?;
    Some(String::from_utf8(bytes.to_vec()).unwrap())
}

#[test]
fn latents_encoded_by_another_world_model_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    sampled_setup(d);
    // The same graphs under another manifest name: another bundle.
    let other = d.join("other");
    fs::create_dir(&other).unwrap();
    for entry in fs::read_dir(model_fixture("noisy")).unwrap() {
        let entry = entry.unwrap();
        fs::copy(entry.path(), other.join(entry.file_name())).unwrap();
    }
    let manifest = fs::read_to_string(other.join("bundle.json")).unwrap();
    let edited = manifest.replacen("\"name\": \"", "\"name\": \"other-", 1);
    assert_ne!(manifest, edited);
    fs::write(other.join("bundle.json"), edited).unwrap();
    ok(
        d,
        &[
            "encode",
            "--model",
            "other",
            "--obs",
            "obs_cal.npz",
            "--out",
            "other_cal.npz",
        ],
    );
    let ours =
        meta_entry(&d.join("cal.npz"), "meta.bundle_sha256").expect("encode records the bundle");
    let theirs = meta_entry(&d.join("other_cal.npz"), "meta.bundle_sha256").unwrap();
    assert_ne!(ours, theirs);
    // fit bound the detector to the bundle its training file records.
    assert_eq!(meta(d)["model_sha256"], ours.as_str());

    let calibrate = |data: &'static str| {
        vec![
            "calibrate",
            "--detector",
            "det",
            "--data",
            data,
            "--alpha",
            "0.2",
        ]
    };
    let o = run(d, &calibrate("other_cal.npz"));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    for needle in ["other_cal.npz", &ours, &theirs] {
        assert!(stderr(&o).contains(needle), "{needle}: {}", stderr(&o));
    }
    assert!(meta(d)["calibration"].is_null(), "nothing written");
    ok(d, &calibrate("cal.npz"));
    let score = |data: &'static str| {
        [
            "score",
            "--detector",
            "det",
            "--data",
            data,
            "--out",
            "s.csv",
        ]
    };
    refused(d, &score("other_cal.npz"), &theirs);
    assert!(!d.join("s.csv").exists(), "nothing written");
    let clean = ok(d, &score("cal.npz"));
    assert!(!clean.contains("warning"), "{clean}");

    // A file made elsewhere records no bundle: a bound detector takes it
    // with a warning, an unbound one without.
    strip_meta(&d.join("cal.npz"), &d.join("elsewhere.npz"));
    let warned = ok(d, &score("elsewhere.npz"));
    assert!(warned.contains("records no world model"), "{warned}");
}

#[test]
fn split_and_encode_carry_metadata_entries_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    sampled_setup(d);
    let sha = meta_entry(&d.join("train.npz"), "meta.bundle_sha256").unwrap();
    assert_eq!(sha.len(), 64);
    // 64 rows, as many as the hash has bytes: a metadata entry is never
    // taken for a per-row array.
    let set = oodtool::TransitionSet::load(&d.join("train.npz")).unwrap();
    assert!(set.n >= 64);
    let mut w = ndarray_npy::NpzWriter::new(fs::File::create(d.join("64.npz")).unwrap());
    let mat = |v: &[f32], w: usize| {
        ndarray::Array2::from_shape_vec((64, w), v[..64 * w].to_vec()).unwrap()
    };
    w.add_array("z", &mat(&set.z, set.dz)).unwrap();
    w.add_array("u", &mat(&set.u, set.du)).unwrap();
    w.add_array("z_pred", &mat(&set.z_pred, set.dz)).unwrap();
    w.add_array(
        "episode",
        &ndarray::Array1::from_iter((0..64i64).map(|i| i / 8)),
    )
    .unwrap();
    w.add_array(
        "meta.bundle_sha256",
        &ndarray::Array1::from(sha.as_bytes().to_vec()),
    )
    .unwrap();
    w.add_array("meta.note", &ndarray::Array1::from(b"kept".to_vec()))
        .unwrap();
    w.finish().unwrap();
    ok(
        d,
        &[
            "split",
            "--data",
            "64.npz",
            "--by",
            "episode",
            "--fractions",
            "0.5,0.5",
            "--out-prefix",
            "p",
        ],
    );
    // An observation file's entries go through encode (the bundle's hash
    // is encode's own).
    let mut obs = oodtool::npz::Npz::open(&d.join("obs_cal.npz")).unwrap();
    let mut w = ndarray_npy::NpzWriter::new(fs::File::create(d.join("obs_note.npz")).unwrap());
    for key in obs.names().to_vec() {
        obs.any(&key).unwrap().write(&mut w, &key).unwrap();
    }
    w.add_array("meta.note", &ndarray::Array1::from(b"kept".to_vec()))
        .unwrap();
    w.add_array(
        "meta.bundle_sha256",
        &ndarray::Array1::from(b"stale".to_vec()),
    )
    .unwrap();
    w.finish().unwrap();
    let model = model_fixture("noisy");
    ok(
        d,
        &[
            "encode",
            "--model",
            model.to_str().unwrap(),
            "--obs",
            "obs_note.npz",
            "--out",
            "note.npz",
        ],
    );
    assert_eq!(
        meta_entry(&d.join("note.npz"), "meta.note").as_deref(),
        Some("kept")
    );
    assert_eq!(
        meta_entry(&d.join("note.npz"), "meta.bundle_sha256"),
        Some(sha.clone())
    );
    for part in ["p_train.npz", "p_test.npz"] {
        assert_eq!(
            meta_entry(&d.join(part), "meta.bundle_sha256").as_deref(),
            Some(sha.as_str()),
            "{part}"
        );
        assert_eq!(
            meta_entry(&d.join(part), "meta.note").as_deref(),
            Some("kept"),
            "{part}"
        );
    }
}
