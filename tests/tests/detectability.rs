//! The first-order detectability estimate of `oodtool perturb` against the
//! detection it measures, on the committed Dubins models: for |du| <= 0.25
//! the predicted kNN detection rate is within 0.05 of the measured one, and
//! `oodtool sensitivity --detector` predicts the same on the same rows.

use std::path::Path;
use std::process::Command;

use oodtool_tests::{oodtool, profile_dir, stderr, stdout, workspace_root};

fn ok(d: &Path, args: &[&str]) -> String {
    let o = oodtool(d, args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    stdout(&o)
}

#[test]
fn predicted_knn_detection_matches_the_measured_on_the_committed_models() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = Command::new(profile_dir().join("dubins"))
        .args([
            "generate",
            "--out",
            "data",
            "--seed",
            "3",
            "--episodes",
            "240",
        ])
        .current_dir(d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for model in ["vanilla", "regularized", "lam10_zu4"] {
        let m = workspace_root().join("models/dubins").join(model);
        let m = m.to_str().unwrap();
        for part in ["train", "cal", "test"] {
            ok(
                d,
                &[
                    "encode",
                    "--model",
                    m,
                    "--obs",
                    &format!("data/{part}.npz"),
                    "--out",
                    &format!("{model}_{part}.npz"),
                ],
            );
        }
        let det = format!("{model}_knn");
        ok(
            d,
            &[
                "fit",
                "--surrogate",
                "knn",
                "--train",
                &format!("{model}_train.npz"),
                "--out",
                &det,
                "--config",
                "k=20",
            ],
        );
        ok(
            d,
            &[
                "calibrate",
                "--detector",
                &det,
                "--data",
                &format!("{model}_cal.npz"),
                "--alpha",
                "0.1",
            ],
        );
        let json = format!("{model}.json");
        ok(
            d,
            &[
                "perturb",
                "--model",
                m,
                "--detector",
                &det,
                "--obs",
                "data/test.npz",
                "--du",
                "0.1,0.25",
                "--group",
                "near",
                "--out",
                &json,
            ],
        );
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(&json)).unwrap()).unwrap();
        let rows = report["rows"].as_array().unwrap();
        assert_eq!(rows.len(), 2 * 3, "two sizes, three groups (all, 0, 1)");
        let sens = ok(
            d,
            &[
                "sensitivity",
                "--model",
                m,
                "--data",
                &format!("{model}_test.npz"),
                "--detector",
                &det,
                "--du",
                "0.1,0.25",
                "--target-du",
                "0.25",
                "--json",
            ],
        );
        let sens: serde_json::Value = serde_json::from_str(&sens).unwrap();
        let est = &sens["detectability"]["per_alpha"][0];
        for (j, r) in rows.iter().filter(|r| r["group"] == "all").enumerate() {
            let from_perturb = r["predicted"][0]["detection"].as_f64().unwrap();
            let (du, from_sensitivity) = (&est["predicted"][j][0], &est["predicted"][j][1]);
            assert!((du.as_f64().unwrap() - r["du"].as_f64().unwrap()).abs() < 1e-6);
            assert!(
                (from_sensitivity.as_f64().unwrap() - from_perturb).abs() < 1e-9,
                "{model}, |du| = {du}: sensitivity predicts {from_sensitivity}, perturb {from_perturb}"
            );
        }
        let margin = &est["margin"];
        assert!(margin["rows"].as_u64().unwrap() > 100, "{margin}");
        let (shift, gain) = (
            margin["required_shift"].as_f64().unwrap(),
            margin["required_gain"].as_f64().unwrap(),
        );
        assert!(
            shift > 0.0 && (gain - (shift / 0.25).powi(2)).abs() < 1e-9 * gain,
            "{margin}"
        );
        for r in rows {
            let measured = r["detection"][0][1].as_f64().unwrap();
            let predicted = r["predicted"][0]["detection"].as_f64().unwrap();
            assert!(r["n"].as_u64().unwrap() > 100, "{r}");
            assert!(
                (measured - predicted).abs() <= 0.05,
                "{model}, group {}, |du| = {}: measured {measured}, predicted {predicted}",
                r["group"],
                r["du"]
            );
        }
    }
}
