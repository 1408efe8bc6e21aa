//! Hostile and broken inputs: each is refused with exit 2 and a message that
//! names the file, never a panic (101), an abort (134) or a signal.

use std::fs;
use std::path::Path;
use std::process::Output;

use oodtool_tests::{model_fixture, oodtool, stderr, stdout, workspace_root, Set};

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

#[test]
fn a_truncated_plugin_in_a_plugin_folder_is_listed_as_rejected_and_runs_go_on() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let plugins = d.join("plugins");
    fs::create_dir(&plugins).unwrap();
    fs::set_permissions(&plugins, fs::Permissions::from_mode(0o755)).unwrap();
    let whole = fs::read(oodtool_tests::plugin_lib("oodtool_fm")).unwrap();
    fs::write(plugins.join("liboodtool_fm_copy.so"), &whole[..200_000]).unwrap();
    let p = plugins.to_str().unwrap();
    let listed = ok(d, &["--plugin-dir", p, "plugins"]);
    assert!(
        listed.contains("liboodtool_fm_copy.so") && listed.contains("truncated"),
        "{listed}"
    );
    Set::gaussian(300, 4, 2, 0.0, 1).write(&d.join("train.npz"));
    ok(
        d,
        &[
            "--plugin-dir",
            p,
            "fit",
            "--surrogate",
            "knn",
            "--train",
            "train.npz",
            "--out",
            "det",
        ],
    );
}

/// The entries of `d` that are temporaries (`.<name>.tmp-<pid>` and the like).
fn temporaries(d: &Path) -> Vec<String> {
    fs::read_dir(d)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') && (n.contains(".tmp-") || n.contains(".old-")))
        .collect()
}

#[test]
fn an_interrupted_run_leaves_nothing_behind_and_stale_leftovers_are_cleaned() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    Set::gaussian(4000, 8, 2, 0.0, 1).write(&d.join("train.npz"));
    // A leftover of a run that was killed (no process has this id).
    fs::create_dir(d.join(".det.tmp-4194999")).unwrap();
    fs::write(d.join(".det.tmp-4194999/state.bin"), b"partial").unwrap();
    for signal in ["INT", "TERM"] {
        let child = std::process::Command::new(oodtool_tests::oodtool_bin())
            .args([
                "fit",
                "--surrogate",
                "fm",
                "--train",
                "train.npz",
                "--out",
                "det",
                "--force",
                "--config",
                "epochs=100000",
                "--config",
                "patience=100000",
            ])
            .current_dir(d)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Wait until it is training (its staging folder exists).
        let t0 = std::time::Instant::now();
        while !temporaries(d)
            .iter()
            .any(|n| n.ends_with(&child.id().to_string()))
        {
            assert!(t0.elapsed().as_secs() < 60, "the fit never started");
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        assert!(
            !d.join(".det.tmp-4194999").exists(),
            "the stale leftover was not removed"
        );
        let killed = std::process::Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .unwrap();
        assert!(killed.success());
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(130), "SIG{signal}: {:?}", o.status);
        assert_eq!(temporaries(d), Vec::<String>::new(), "SIG{signal}");
        assert!(!d.join("det").exists(), "SIG{signal}: a detector appeared");
    }
}

#[test]
fn a_closed_pipe_ends_the_output_without_a_panic() {
    let mut child = std::process::Command::new(oodtool_tests::oodtool_bin())
        .args(["plugins", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The read end is closed before the plugins are even loaded, as `| head`
    // closes it after its lines: the output meets a closed pipe.
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_ne!(o.status.code(), Some(101), "{err}");
}

#[test]
fn a_check_verdict_exits_3_and_a_nan_setting_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = model_fixture("mlp");
    let (m, obs) = (
        m.to_str().unwrap().to_owned(),
        m.join("obs.npz").to_str().unwrap().to_owned(),
    );
    ok(
        d,
        &["encode", "--model", &m, "--obs", &obs, "--out", "z.npz"],
    );
    let sens = |extra: &[&str]| {
        let mut a = vec!["sensitivity", "--model", &m, "--data", "z.npz", "--k", "5"];
        a.extend(extra);
        oodtool(d, &a)
    };
    let o = sens(&["--check-jvp"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // A tolerance no finite difference meets: the round-off floor still
    // forgives what the differences cannot resolve.
    let o = sens(&["--check-jvp", "--tolerance", "1e-15"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // A JVP graph scaled 3x: the check's verdict, not a refusal.
    let x3 = model_fixture("action_rmsnorm_x3");
    let (x3, x3_obs) = (
        x3.to_str().unwrap().to_owned(),
        x3.join("obs.npz").to_str().unwrap().to_owned(),
    );
    ok(
        d,
        &[
            "encode", "--model", &x3, "--obs", &x3_obs, "--out", "x3.npz",
        ],
    );
    let o = oodtool(
        d,
        &[
            "sensitivity",
            "--model",
            &x3,
            "--data",
            "x3.npz",
            "--k",
            "5",
            "--check-jvp",
        ],
    );
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(stderr(&o).contains("disagrees"), "{}", stderr(&o));
    for (flag, value) in [
        ("--g", "NaN"),
        ("--g", "inf"),
        ("--tolerance", "NaN"),
        ("--tolerance", "0"),
    ] {
        let o = sens(&["--check-jvp", flag, value]);
        refused(&o, &format!("{flag} {value}"), &[flag]);
    }
}

#[test]
fn bad_output_paths_and_tampered_detectors_exit_2_naming_the_users_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert!(calibrated(d, "0.3").status.success());
    let score = |out: &str| {
        oodtool(
            d,
            &[
                "score",
                "--detector",
                "det",
                "--data",
                "test.npz",
                "--out",
                out,
            ],
        )
    };
    for out in ["no/such/folder/s.csv", "/proc/s.csv"] {
        let o = score(out);
        refused(&o, out, &[out]);
        assert!(!stderr(&o).contains(".tmp-"), "{out}: {}", stderr(&o));
    }
    let good = fs::read_to_string(d.join("det/detector.json")).unwrap();
    set_meta(d, |m| m["plugin"]["version"] = serde_json::json!("banana"));
    refused(
        &score("s.csv"),
        "plugin version",
        &["detector.json", "banana"],
    );
    fs::write(d.join("det/detector.json"), &good).unwrap();
    // A replaced state with its hash rewritten to match.
    let junk = vec![7u8; 1000];
    fs::write(d.join("det/state.bin"), &junk).unwrap();
    let sha = {
        use sha2::Digest;
        hex::encode(sha2::Sha256::digest(&junk))
    };
    set_meta(d, |m| {
        m["state_sha256"] = serde_json::json!(sha);
        m["state_bytes"] = serde_json::json!(1000);
    });
    refused(&score("s.csv"), "tampered state", &["state.bin"]);
    assert!(!d.join("s.csv").exists());
}

#[test]
fn a_jvp_graph_that_is_not_the_dynamics_derivative_fails_the_check() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let check = |name: &str| {
        let m = model_fixture(name);
        let (b, obs) = (m.to_str().unwrap(), m.join("obs.npz"));
        let z = format!("{name}.npz");
        ok(
            d,
            &[
                "encode",
                "--model",
                b,
                "--obs",
                obs.to_str().unwrap(),
                "--out",
                &z,
            ],
        );
        oodtool(
            d,
            &[
                "sensitivity",
                "--model",
                b,
                "--data",
                &z,
                "--k",
                "5",
                "--check-jvp",
                "--json",
            ],
        )
    };
    let o = check("linear");
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // Another model's JVP graph with the same inputs and outputs: its
    // primal outputs are not the dynamics graph's.
    let o = check("impostor");
    assert_eq!(o.status.code(), Some(3), "{}{}", stdout(&o), stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(
        r["jvp_check"]["primal_disagreeing"].as_u64().unwrap() > 0,
        "{r}"
    );
    // The right primal and norms, the wrong directions (-J v).
    let o = check("mirrored");
    assert_eq!(o.status.code(), Some(3), "{}{}", stdout(&o), stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let c = &r["jvp_check"];
    assert_eq!(c["primal_disagreeing"], 0, "{r}");
    assert_eq!(c["disagreeing"], r["n"], "{r}");
    assert!(
        stderr(&o).contains("outside the bundle's bounds"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_graph_that_loads_but_cannot_run_is_bad_input_naming_the_graph() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The encoder fails first; the dynamics fail on their own thread, after
    // the encoder has run.
    for (fixture, graph) in [
        ("fixed_batch", "encoder.onnx"),
        ("fixed_batch_dynamics", "dynamics.onnx"),
    ] {
        let m = model_fixture(fixture);
        let (b, obs) = (m.to_str().unwrap(), m.join("obs.npz"));
        let o = oodtool(
            d,
            &[
                "encode",
                "--model",
                b,
                "--obs",
                obs.to_str().unwrap(),
                "--out",
                "z.npz",
            ],
        );
        refused(&o, fixture, &[graph]);
        assert!(!d.join("z.npz").exists());
    }
    // A manifest that declares no observations: the graph's input is named.
    let src = model_fixture("linear");
    let noobs = d.join("noobs");
    fs::create_dir(&noobs).unwrap();
    for e in fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        fs::copy(e.path(), noobs.join(e.file_name())).unwrap();
    }
    let mut m: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(noobs.join("bundle.json")).unwrap()).unwrap();
    m["observations"] = serde_json::json!([]);
    m["encoder"]["observation_inputs"] = serde_json::json!({});
    fs::write(noobs.join("bundle.json"), m.to_string()).unwrap();
    let o = oodtool(
        d,
        &[
            "encode",
            "--model",
            noobs.to_str().unwrap(),
            "--obs",
            src.join("obs.npz").to_str().unwrap(),
            "--out",
            "z.npz",
        ],
    );
    refused(&o, "no observation inputs", &["encoder.onnx", "`obs`"]);
    assert!(!d.join("z.npz").exists());
}

/// A `.npy` entry whose header declares `shape` of f32 over `data` bytes.
fn npy(shape: &str, data: usize) -> Vec<u8> {
    npy_of("<f4", shape, data)
}

fn npy_of(descr: &str, shape: &str, data: usize) -> Vec<u8> {
    let text = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({shape}), }}\n");
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend((text.len() as u16).to_le_bytes());
    b.extend(text.as_bytes());
    b.extend(vec![0u8; data]);
    b
}

#[test]
fn an_npz_header_that_declares_more_than_its_entry_holds_is_refused_before_allocation() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let linear = model_fixture("linear").to_str().unwrap().to_owned();
    for compression in [
        zip::CompressionMethod::Stored,
        zip::CompressionMethod::Deflated,
    ] {
        let file = fs::File::create(d.join("bomb.npz")).unwrap();
        let mut z = zip::ZipWriter::new(file);
        let opts = zip::write::SimpleFileOptions::default().compression_method(compression);
        for (name, bytes) in [
            ("z.npy", npy("100000000000, 4", 64)),
            // The linear fixture's observation key, for encode.
            ("obs.npy", npy("100000000000, 6", 64)),
            ("u.npy", npy("2, 2", 16)),
            ("episode.npy", npy_of("<i8", "2,", 16)),
            ("z_pred.npy", npy("2, 4", 32)),
        ] {
            z.start_file(name, opts).unwrap();
            z.write_all(&bytes).unwrap();
        }
        z.finish().unwrap();
        for args in [
            vec![
                "fit",
                "--surrogate",
                "knn",
                "--train",
                "bomb.npz",
                "--out",
                "det",
            ],
            vec![
                "encode", "--model", &linear, "--obs", "bomb.npz", "--out", "e.npz",
            ],
        ] {
            let o = oodtool(d, &args);
            refused(
                &o,
                &format!("{compression:?} {args:?}"),
                &["bomb.npz", "holds 64"],
            );
        }
        assert!(!d.join("det").exists());
    }
}

#[test]
fn the_fuzzers_plugin_state_crashes_are_clean_state_errors() {
    let corpus = oodtool_tests::workspace_root().join("tests/fuzz/corpus");
    let dir = oodtool_tests::plugin_lib("oodtool_ensemble");
    let registry = oodtool_tests::registry_in(&[dir.parent().unwrap()]);
    for (plugin, config) in [
        (
            "ensemble",
            r#"{"width": 16, "depth": 1, "epochs": 2, "members": 2, "threads": 1}"#,
        ),
        (
            "fm",
            r#"{"width": 16, "depth": 1, "epochs": 2, "threads": 1}"#,
        ),
    ] {
        let lib = registry.get(plugin).unwrap();
        let folder = corpus.join(format!("state_{plugin}"));
        for e in fs::read_dir(&folder).unwrap() {
            let path = e.unwrap().path();
            let bytes = fs::read(&path).unwrap();
            let mut inst = lib.create(config).unwrap();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            match inst.load(&bytes) {
                Ok(()) => assert!(!name.starts_with("crash-"), "{plugin} {name} loaded"),
                Err(e) => {
                    assert_eq!(
                        e.kind,
                        oodtool_sdk::ErrorKind::State,
                        "{plugin} {name}: {e}"
                    );
                    assert!(inst.panicked().is_none(), "{plugin} {name} panicked");
                }
            }
        }
    }
}

#[test]
fn a_graph_with_nan_weights_is_refused_when_the_bundle_opens() {
    use onnx_protobuf::{Message, ModelProto};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let src = workspace_root().join("models/fixtures/linear");
    let bundle = d.join("poisoned");
    fs::create_dir(&bundle).unwrap();
    for e in fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        fs::copy(e.path(), bundle.join(e.file_name())).unwrap();
    }
    let path = bundle.join("dynamics.onnx");
    let mut m = ModelProto::parse_from_bytes(&fs::read(&path).unwrap()).unwrap();
    let t = m
        .graph
        .as_mut()
        .unwrap()
        .initializer
        .iter_mut()
        .find(|t| t.data_type == 1 && (!t.raw_data.is_empty() || !t.float_data.is_empty()))
        .expect("a float initializer");
    if t.raw_data.is_empty() {
        t.float_data[0] = f32::NAN;
    } else {
        t.raw_data[..4].copy_from_slice(&f32::NAN.to_le_bytes());
    }
    let name = t.name.clone();
    fs::write(&path, m.write_to_bytes().unwrap()).unwrap();
    let o = oodtool(
        d,
        &[
            "encode",
            "--model",
            bundle.to_str().unwrap(),
            "--obs",
            src.join("obs.npz").to_str().unwrap(),
            "--out",
            "z.npz",
        ],
    );
    refused(&o, "NaN weights", &["dynamics.onnx", &name, "NaN"]);
    assert!(!d.join("z.npz").exists());
}

#[test]
fn extrapolation_clears_the_false_alarms_of_a_sharply_curved_action_embedding() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = workspace_root().join("models/fixtures/curved");
    let (model, obs) = (m.to_str().unwrap(), m.join("obs.npz"));
    ok(
        d,
        &[
            "encode",
            "--model",
            model,
            "--obs",
            obs.to_str().unwrap(),
            "--out",
            "z.npz",
        ],
    );
    let check = |extra: &[&str]| {
        let mut args = vec![
            "sensitivity",
            "--model",
            model,
            "--data",
            "z.npz",
            "--check-jvp",
        ];
        args.extend_from_slice(extra);
        oodtool(d, &args)
    };
    // At the default step about half the samples are off by the h^2 term,
    // and every one agrees with the extrapolation from h and 2h.
    let o = check(&[]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    let text = stdout(&o);
    let before = &text[..text
        .find(" cleared by extrapolation")
        .unwrap_or_else(|| panic!("{text}"))];
    let cleared: usize = before.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(cleared > 40, "{text}");
    assert!(
        text.contains("0 of 168 samples disagree, 0 inconclusive"),
        "{text}"
    );
    // At 4x the step (8e-3 against controls within 2e-2) the differences
    // at h, 2h and 4h no longer shrink as h^2: inconclusive, not a verdict.
    let o = check(&["--fd-step", "0.004", "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["jvp_check"]["disagreeing"], 0, "{r}");
    assert!(r["jvp_check"]["inconclusive"].as_u64().unwrap() > 80, "{r}");
}

#[test]
fn split_refuses_per_row_arrays_whose_lengths_disagree() {
    use ndarray::{Array1, Array2};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let write = |name: &str, episodes: usize| {
        let mut w = ndarray_npy::NpzWriter::new(fs::File::create(d.join(name)).unwrap());
        w.add_array("z", &Array2::<f32>::zeros((40, 2))).unwrap();
        w.add_array("u", &Array2::<f32>::zeros((40, 1))).unwrap();
        w.add_array("z_pred", &Array2::<f32>::zeros((40, 2)))
            .unwrap();
        w.add_array(
            "episode",
            &Array1::from_iter((0..episodes as i64).map(|i| i / 4)),
        )
        .unwrap();
        w.add_array("meta.note", &Array1::from(b"file-level".to_vec()))
            .unwrap();
        w.finish().unwrap();
    };
    // An `episode` of 30 entries beside 40 rows of z.
    write("short.npz", 30);
    let o = oodtool(d, &["split", "--data", "short.npz", "--out-prefix", "p"]);
    refused(
        &o,
        "a short episode key",
        &["short.npz", "`z` has 40 rows but `episode` has 30"],
    );
    assert!(!d.join("p_train.npz").exists());
    // Metadata entries are exempt.
    write("ok.npz", 40);
    ok(d, &["split", "--data", "ok.npz", "--out-prefix", "q"]);
}
