//! The committed Dubins world models (models/dubins/{vanilla,regularized,
//! lam10_zu4} and the recurrent pair rssm_long{,_deter_lam30_g0.48})
//! load in oodtool, encode a freshly generated test split, and pass the
//! JVP-against-finite-differences check.

use std::path::Path;
use std::process::Command;

use oodtool_tests::{oodtool, profile_dir, stderr, stdout, workspace_root};

fn generate(dir: &Path) {
    let bin = profile_dir().join(format!("dubins{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} is missing: run `cargo build --workspace` first",
        bin.display()
    );
    let o = Command::new(bin)
        .args(["generate", "--out"])
        .arg(dir)
        .args(["--seed", "7", "--episodes", "40"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The finite-difference step of the check, relative to the control range.
const MARKOV_STEP: &str = "1e-3";
/// A GRU step rounds off more than the Markov MLP: on the vanilla recurrent
/// model's smallest tangents the largest relative error was 3.0e-2 at a step
/// of 1e-3, 1.1e-2 at 4e-3 and 3.6e-3 at 1e-2 (falling as the step grows, so
/// the round-off of the differences, not a wrong derivative).
const RECURRENT_STEP: &str = "1e-2";

fn check(variant: &str, fd_step: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    generate(&d.join("data"));
    let model = workspace_root().join("models/dubins").join(variant);
    let m = model.to_str().unwrap();
    let o = oodtool(d, &["inspect", m]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = oodtool(
        d,
        &[
            "encode",
            "--model",
            m,
            "--obs",
            "data/test.npz",
            "--out",
            "tr.npz",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("near"), "{}", stdout(&o));
    let o = oodtool(
        d,
        &[
            "sensitivity",
            "--model",
            m,
            "--data",
            "tr.npz",
            "--group",
            "near",
            "--check-jvp",
            // The latents are of unit scale and the control moves them little:
            // f32 rounding over the finite-difference step alone is ~1e-3.
            "--tolerance",
            "1e-2",
            "--fd-step",
            fd_step,
            "--json",
        ],
    );
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(r["n"].as_u64().unwrap() > 100, "{r}");
    assert_eq!(r["jvp_check"]["disagreeing"], 0, "{r}");
    assert!(
        r["jvp_check"]["max_relative_error"].as_f64().unwrap() < 1e-2,
        "{r}"
    );
}

#[test]
fn the_vanilla_bundle_encodes_and_passes_the_jvp_check() {
    check("vanilla", MARKOV_STEP);
}

#[test]
fn the_regularized_bundle_encodes_and_passes_the_jvp_check() {
    check("regularized", MARKOV_STEP);
}

#[test]
fn the_support_specific_regularized_bundle_encodes_and_passes_the_jvp_check() {
    check("lam10_zu4", MARKOV_STEP);
}

#[test]
fn the_recurrent_bundle_encodes_and_passes_the_jvp_check() {
    check("rssm_long", RECURRENT_STEP);
}

#[test]
fn the_regularized_recurrent_bundle_encodes_and_passes_the_jvp_check() {
    check("rssm_long_deter_lam30_g0.48", RECURRENT_STEP);
}
