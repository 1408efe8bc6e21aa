//! The `dubins` binary: its help, its refusals and its summary lines.

use std::process::{Command, Output};

use oodtool_dubins::dataset::DEFAULT_DU_LEVELS;

fn dubins(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dubins"))
        .args(args)
        .output()
        .unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn help_explains_every_option() {
    let out = dubins(&["generate", "--help"]);
    assert!(out.status.success());
    let help = text(&out.stdout);
    for option in [
        "--out",
        "--seed",
        "--episodes",
        "--steps",
        "--size",
        "--supersample",
        "--near-radius",
        "--du-levels",
        "train.npz",
        "image_next_perturbed",
    ] {
        assert!(
            help.contains(option),
            "--help does not mention {option}:\n{help}"
        );
    }
    assert!(dubins(&["--help"]).status.success());
}

#[test]
fn bad_arguments_fail_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("d");
    let out = out_dir.to_str().unwrap();
    for (args, says) in [
        (vec!["generate", "--out", out], "--seed"),
        (vec!["generate", "--out", out, "--seed", "x"], "--seed"),
        (
            vec![
                "generate",
                "--out",
                out,
                "--seed",
                "0",
                "--episodes",
                "many",
            ],
            "--episodes",
        ),
        (
            vec!["generate", "--out", out, "--seed", "0", "--size", "4"],
            "image size 4",
        ),
        (
            vec!["generate", "--out", out, "--seed", "0", "--episodes", "2"],
            "2 episodes",
        ),
        (
            vec!["generate", "--out", out, "--seed", "0", "--steps", "3"],
            "3 steps",
        ),
        (
            vec![
                "generate",
                "--out",
                out,
                "--seed",
                "0",
                "--near-radius",
                "0.2",
            ],
            "near radius",
        ),
        (
            vec![
                "generate",
                "--out",
                out,
                "--seed",
                "0",
                "--du-levels",
                "0.1,2",
            ],
            "perturbation 2",
        ),
        (
            vec![
                "generate",
                "--out",
                out,
                "--seed",
                "0",
                "--supersample",
                "0",
            ],
            "supersampling",
        ),
    ] {
        let o = dubins(&args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?} should say {says}: {err}");
    }
    assert!(!out_dir.exists(), "a refused run created its folder");
}

#[test]
fn a_run_prints_one_line_per_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("data");
    let o = dubins(&[
        "generate",
        "--out",
        out.to_str().unwrap(),
        "--seed",
        "3",
        "--episodes",
        "30",
        "--steps",
        "20",
        "--size",
        "16",
        "--du-levels",
        "0.5,1",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let stdout = text(&o.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    for (line, name) in lines.iter().zip(["train.npz", "cal.npz", "test.npz"]) {
        assert!(line.contains(name), "{line}");
        for word in ["steps", "episodes", "near", "expert"] {
            assert!(line.contains(word), "{line}");
        }
    }
    assert!(
        lines.len() == 4 && lines[3].contains("meta.json"),
        "{stdout}"
    );
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["render"]["size"], 16);
    assert_eq!(meta["du_levels"], serde_json::json!([0.5, 1.0]));

    // The command line's default levels are the library's.
    let o = dubins(&[
        "generate",
        "--out",
        out.to_str().unwrap(),
        "--seed",
        "3",
        "--episodes",
        "10",
        "--steps",
        "10",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["du_levels"], serde_json::json!(DEFAULT_DU_LEVELS));
    assert_eq!(meta["render"]["size"], 32);
}

#[test]
fn an_unwritable_folder_is_an_error_with_its_cause() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("plain-file");
    std::fs::write(&file, b"x").unwrap();
    let o = dubins(&[
        "generate",
        "--out",
        file.join("sub").to_str().unwrap(),
        "--seed",
        "0",
        "--episodes",
        "5",
    ]);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cannot create the folder") && err.contains("caused by"),
        "{err}"
    );
}
