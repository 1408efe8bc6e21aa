//! The committed Dubins world models (models/dubins/{vanilla,regularized,
//! lam10_zu4} and the recurrent pair rssm_long{,_deter_lam30_g0.48})
//! load in oodtool, encode a freshly generated test split, and pass the
//! JVP-against-finite-differences check at its defaults.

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

fn check(variant: &str) {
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
            "--json",
        ],
    );
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(r["n"].as_u64().unwrap() > 100, "{r}");
    let c = &r["jvp_check"];
    assert_eq!(c["disagreeing"], 0, "{r}");
    // The recurrent models' smallest tangents are off by up to 1.7e-2
    // relative at this step, all of it f32 round-off: within a third of the
    // noise floor the check allows for it, so none is even inconclusive.
    assert_eq!(c["inconclusive"], 0, "{r}");
    assert!(c["max_noise_multiple"].as_f64().unwrap() < 0.5, "{r}");
}

#[test]
fn the_vanilla_bundle_encodes_and_passes_the_jvp_check() {
    check("vanilla");
}

#[test]
fn the_regularized_bundle_encodes_and_passes_the_jvp_check() {
    check("regularized");
}

#[test]
fn the_support_specific_regularized_bundle_encodes_and_passes_the_jvp_check() {
    check("lam10_zu4");
}

#[test]
fn the_recurrent_bundle_encodes_and_passes_the_jvp_check() {
    check("rssm_long");
}

#[test]
fn the_regularized_recurrent_bundle_encodes_and_passes_the_jvp_check() {
    check("rssm_long_deter_lam30_g0.48");
}
