//! `oodtool perturb` on the mlp fixture and its committed kNN detector,
//! against the same perturbations scored through the filter API.

use oodtool::filter::{Candidates, Filter, FilterOptions};
use oodtool::perturb::perturbed;
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::Alpha;
use oodtool_tests::{encoded_fixture, model_fixture, oodtool, profile_dir, stderr, workspace_root};

#[test]
fn detection_rates_and_clamped_rows_match_a_brute_force_count() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = model_fixture("mlp");
    let detector = workspace_root().join("tests/fixtures/detectors/mlp-knn");
    let o = oodtool(
        d,
        &[
            "perturb",
            "--model",
            model.to_str().unwrap(),
            "--detector",
            detector.to_str().unwrap(),
            "--obs",
            model.join("obs.npz").to_str().unwrap(),
            "--du",
            "0.5,1.5",
            "--out",
            "r.json",
            "--figure",
            "fig4.png",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let png = std::fs::read(d.join("fig4.png")).unwrap();
    assert!(
        png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 10_000,
        "a drawn PNG"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r.json")).unwrap()).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);

    let (set, _) = encoded_fixture("mlp");
    let f = Filter::open(
        &model,
        &detector,
        &FilterOptions::with_plugin_dirs([profile_dir()]),
    )
    .unwrap();
    let control = Bundle::open(&model, BundleOptions::default())
        .unwrap()
        .manifest
        .control;
    let alpha = Alpha::new(0.1).unwrap();
    let tau = f.threshold(alpha).unwrap().tau;
    for (row, du) in rows.iter().zip([0.5f32, 1.5]) {
        let (mut detected, mut clamped, mut scored) = (0, 0, 0);
        for i in 0..set.n {
            let z = &set.z[i * set.dz..(i + 1) * set.dz];
            let Some(u) = perturbed(&control, &set.u[i * set.du..(i + 1) * set.du], du) else {
                clamped += 1;
                continue;
            };
            scored += 1;
            let s = f
                .score_controls(z, &Candidates::Explicit(&u), alpha)
                .unwrap();
            detected += usize::from(s.scores[0] > tau);
        }
        assert_eq!(row["du"].as_f64().unwrap() as f32, du);
        assert_eq!(row["clamped"], clamped, "|du| = {du}");
        assert_eq!(row["n"], scored, "|du| = {du}");
        let rate = row["detection"][0][1].as_f64().unwrap();
        assert!(
            (rate - detected as f64 / scored as f64).abs() < 1e-12,
            "|du| = {du}: {rate}"
        );
    }
    assert!(
        rows[1]["clamped"].as_u64().unwrap() > 0,
        "1.5 leaves [-1, 1] both ways for |u| < 0.5"
    );
}

#[test]
fn bad_perturbation_requests_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = model_fixture("mlp");
    let m = model.to_str().unwrap().to_owned();
    let det = workspace_root().join("tests/fixtures/detectors/mlp-knn");
    let obs = model.join("obs.npz");
    let base = |du: &str, group: Option<&str>| {
        let mut a = vec![
            "perturb".to_owned(),
            "--model".into(),
            m.clone(),
            "--detector".into(),
            det.to_str().unwrap().into(),
            "--obs".into(),
            obs.to_str().unwrap().into(),
            "--du".into(),
            du.into(),
        ];
        if let Some(g) = group {
            a.extend(["--group".into(), g.into()]);
        }
        a
    };
    for (args, needle) in [
        (base("0", None), "positive"),
        (base("0.5", Some("no_such_key")), "no_such_key"),
    ] {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = oodtool(d, &refs);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{}", stderr(&o));
    }
}
