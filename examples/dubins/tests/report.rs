//! `dubins report` against hand-made linear bundles, whose Jacobian, response
//! and prediction error are known in closed form: the encoder is
//! `z = W^T vec(image)`, the dynamics `F(z, u) = A^T z + u b`, so
//! `||J_u F||^2 = ||b||^2`, `E^F = du^2 ||b||^2` and
//! `E^O = ||W^T (vec(o') - vec(o))||^2`. Needs ONNX Runtime (`make deps`).

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use oodtool_dubins::report::data::read_split;
use oodtool_dubins::report::{make_report, BundleSpec, Config};
use oodtool_dubins::{write_dataset, GenerateConfig};
use oodtool_onnx::{Dim, Graph};

const DZ: usize = 4;
const PIXELS: usize = 32 * 32 * 3;
const B: [f32; DZ] = [0.5, -1.0, 0.25, 2.0];

fn w() -> Vec<f32> {
    // Deterministic, of both signs, small enough that z stays near 1.
    (0..PIXELS * DZ)
        .map(|i| (((i * 7919) % 1000) as f32 / 1000.0 - 0.5) * 2e-3)
        .collect()
}

fn a() -> Vec<f32> {
    (0..DZ * DZ)
        .map(|i| if i % (DZ + 1) == 0 { 0.9 } else { 0.0 })
        .collect()
}

fn batch(d: usize) -> [Dim; 2] {
    [Dim::Named("batch"), Dim::Fixed(d)]
}

/// A linear bundle named `dubins-<variant>-seed0` with control gain `gain * B`;
/// without `jvp` the report falls back to finite differences.
fn linear_bundle(dir: &Path, variant: &str, gain: f32, jvp: bool) {
    fs::create_dir_all(dir).unwrap();
    let mut g = Graph::new("encoder");
    let image = g.input(
        "image",
        &[
            Dim::Named("batch"),
            Dim::Fixed(32),
            Dim::Fixed(32),
            Dim::Fixed(3),
        ],
    );
    let flat = g.node("Flatten", &[&image], &[("axis", 1)], "");
    let wc = g.constant("w", &[PIXELS, DZ], &w());
    let z = g.op("MatMul", &[&flat, &wc]);
    g.output(&z, "z", &batch(DZ));
    fs::write(dir.join("encoder.onnx"), g.finish()).unwrap();

    let b: Vec<f32> = B.iter().map(|v| v * gain).collect();
    let dynamics = |with_tangent: bool| {
        let mut g = Graph::new("dynamics");
        let z = g.input("z", &batch(DZ));
        let u = g.input("u", &batch(1));
        let ac = g.constant("a", &[DZ, DZ], &a());
        let bc = g.constant("b", &[1, DZ], &b);
        let za = g.op("MatMul", &[&z, &ac]);
        let ub = g.op("MatMul", &[&u, &bc]);
        let zp = g.op("Add", &[&za, &ub]);
        g.output(&zp, "z_pred", &batch(DZ));
        if with_tangent {
            let v = g.input("v", &batch(1));
            let t = g.op("MatMul", &[&v, &bc]);
            g.output(&t, "jvp", &batch(DZ));
        }
        g.finish()
    };
    fs::write(dir.join("dynamics.onnx"), dynamics(false)).unwrap();
    let mut manifest = serde_json::json!({
        "format": "oodtool-world-model",
        "schema_version": 1,
        "name": format!("dubins-{variant}-seed0"),
        "observations": [{"name": "image", "shape": [32, 32, 3], "dtype": "float32"}],
        "latent": [{"name": "z", "shape": [DZ]}],
        "control": {"dim": 1, "low": [-1.25], "high": [1.25]},
        "encoder": {"kind": "markov", "file": "encoder.onnx",
                    "observation_inputs": {"image": "image"}, "latent_outputs": {"z": "z"}},
        "dynamics": {"file": "dynamics.onnx", "latent_inputs": {"z": "z"},
                     "control_input": "u", "latent_outputs": {"z": "z_pred"}},
    });
    if jvp {
        fs::write(dir.join("jvp.onnx"), dynamics(true)).unwrap();
        manifest["jvp"] = serde_json::json!({
            "file": "jvp.onnx", "latent_inputs": {"z": "z"}, "control_input": "u",
            "tangent_input": "v", "latent_outputs": {"z": "z_pred"},
            "tangent_outputs": {"z": "jvp"}});
    }
    fs::write(
        dir.join("bundle.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
}

fn run_json(variant: &str, ez_sqnorm: f64) -> String {
    serde_json::json!({
        "variant": variant, "seed": 0,
        "g": if variant == "vanilla" { serde_json::Value::Null } else { 0.02.into() },
        "g_reference": {"g": 0.02},
        "config": {"lam": if variant == "vanilla" { 0.0 } else { 0.4 }, "beta": 0.3, "steps": 100,
                   "support": "z", "g": null, "g_rule": "true", "g_mult": 1.0},
        "latent_scale": {"mean_var": 0.5, "active_dims": 4},
        "ez": ez_sqnorm / DZ as f64, "ez_sqnorm": ez_sqnorm,
        "recon_mse": 0.002, "recon_sse": 6.1,
        "jac_sqnorm_test": {"near": 5.3, "far": 5.3},
        "support_final": {"step": 100, "labels": {
            "near": {"in_set": 0.6, "base": 0.35, "lift": 1.71},
            "expert": {"in_set": 0.4, "base": 0.2, "lift": 2.0}}},
        "train_seconds": 12.5,
    })
    .to_string()
}

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    data: PathBuf,
    runs: PathBuf,
    vanilla: PathBuf,
    regularized: PathBuf,
}

fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_owned();
    let data = root.join("data");
    let config = GenerateConfig {
        seed: 3,
        episodes: 40,
        ..GenerateConfig::default()
    };
    write_dataset(&data, &config).unwrap();
    let (vanilla, regularized) = (root.join("vanilla"), root.join("regularized"));
    linear_bundle(&vanilla, "vanilla", 1.0, true);
    linear_bundle(&regularized, "regularized", 2.0, false);
    let runs = root.join("runs");
    fs::create_dir_all(&runs).unwrap();
    fs::write(runs.join("vanilla_seed0.json"), run_json("vanilla", 0.05)).unwrap();
    // 20% worse than vanilla: must be flagged.
    fs::write(
        runs.join("regularized_seed0.json"),
        run_json("regularized", 0.06),
    )
    .unwrap();
    // A lever run without a bundle (40% worse), and one being written.
    fs::write(runs.join("reg_zu_seed0.json"), run_json("reg_zu", 0.07)).unwrap();
    fs::write(runs.join("partial_seed0.json"), "{\"variant\": \"par").unwrap();
    Fixture {
        _dir: dir,
        root,
        data,
        runs,
        vanilla,
        regularized,
    }
}

fn encode(image: &[u8], w: &[f32]) -> [f64; DZ] {
    let mut z = [0.0; DZ];
    for (p, &v) in image.iter().enumerate() {
        for (j, zj) in z.iter_mut().enumerate() {
            *zj += f64::from(v) * f64::from(w[p * DZ + j]);
        }
    }
    z
}

fn sq(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
}

fn close(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want.abs().max(1e-12)
}

#[test]
fn the_report_matches_linear_models_worked_out_by_hand() {
    let f = fixture();
    let out = f.root.join("out/nested");
    let mut config = Config::new(
        f.data.clone(),
        vec![
            BundleSpec::parse(&format!("regularized={}", f.regularized.display())).unwrap(),
            BundleSpec::parse(&format!("vanilla={}", f.vanilla.display())).unwrap(),
        ],
        out.clone(),
    );
    config.runs = Some(f.runs.clone());
    let mut said = Vec::new();
    let outcome = make_report(&config, &mut |m| said.push(m.to_owned())).unwrap();
    assert!(said.iter().any(|m| m.starts_with("vanilla: ")), "{said:?}");

    // The baseline first, whatever the order given.
    let labels: Vec<&str> = outcome.models.iter().map(|m| m.label.as_str()).collect();
    assert_eq!(labels, ["vanilla", "regularized"]);
    let b2: f64 = B.iter().map(|&b| f64::from(b).powi(2)).sum();
    let test = read_split(&f.data.join("test.npz"), true).unwrap();
    let p = test.perturbed.as_ref().unwrap();
    let (w, n) = (w(), test.len());
    let frame = |a: &[u8], i: usize| a[i * PIXELS..(i + 1) * PIXELS].to_vec();
    let image = test.image.as_slice().unwrap();
    let next = p.image_next.as_slice().unwrap();
    let pert = p.image_next_perturbed.as_slice().unwrap();
    let levels = p.du_levels.len();

    for (m, gain2) in outcome.models.iter().zip([1.0, 4.0]) {
        let j = &m.measures.jac_train;
        for s in [
            j.near.unwrap(),
            j.far.unwrap(),
            m.measures.jac_test.near.unwrap(),
        ] {
            assert!(close(s.mean, gain2 * b2, 1e-3), "{}: {s:?}", m.label);
            assert!(close(s.median, gain2 * b2, 1e-3), "{}: {s:?}", m.label);
        }
        // Every training pair is on the heat map, once.
        let pairs = read_split(&f.data.join("train.npz"), false)
            .unwrap()
            .transitions()
            .len();
        assert_eq!(m.binned.count.iter().sum::<usize>(), pairs);

        for (k, l) in m.measures.levels.iter().enumerate() {
            let (mut ef, mut eo, mut rows, mut changed) = (0.0, 0.0, 0usize, 0usize);
            for i in (0..n).filter(|&i| test.near[i]) {
                let du = f64::from(p.u_perturbed[[i, k]]) - f64::from(test.u[i]);
                ef += du * du * gain2 * b2;
                let (o1, o2) = (frame(next, i), frame(pert, i * levels + k));
                eo += sq(&encode(&o2, &w), &encode(&o1, &w));
                rows += 1;
                changed += usize::from(o1 != o2);
            }
            let g = l.near.unwrap();
            assert_eq!(g.model.n, rows);
            assert!((l.du - f64::from(p.du_levels[k])).abs() < 1e-9);
            assert!(close(g.model.mean, ef / rows as f64, 1e-3), "{k}: {g:?}");
            assert!(close(g.truth.mean, eo / rows as f64, 1e-3), "{k}: {g:?}");
            assert!((g.changed - changed as f64 / rows as f64).abs() < 1e-12);
        }

        // E_z: the prior A^T z_t + u_t b against the posterior z_{t+1}.
        let ts = test.transitions();
        let ez: f64 = ts
            .iter()
            .map(|&i| {
                let z = encode(&frame(image, i), &w);
                let z1 = encode(&frame(image, i + 1), &w);
                let pred: Vec<f64> = (0..DZ)
                    .map(|d| 0.9 * z[d] + f64::from(test.u[i]) * gain2.sqrt() * f64::from(B[d]))
                    .collect();
                sq(&pred, &z1)
            })
            .sum::<f64>()
            / ts.len() as f64;
        let got = m.measures.ez.unwrap();
        assert_eq!(got.n, ts.len());
        assert!(close(got.mean, ez, 1e-3), "{} vs {ez}", got.mean);
    }

    // The files, each whole, and nothing left under a temporary name.
    let mut names: Vec<String> = fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "regularized_jacobian.png",
            "regularized_response.png",
            "report.json",
            "report.md",
            "vanilla_jacobian.png",
            "vanilla_response.png"
        ]
    );
    for png in names.iter().filter(|n| n.ends_with(".png")) {
        let bytes = fs::read(out.join(png)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{png}");
        let decoder = png::Decoder::new(bytes.as_slice());
        let info = decoder.read_info().unwrap();
        assert!(info.info().width >= 600, "{png}");
    }

    let md = fs::read_to_string(out.join("report.md")).unwrap();
    // The main table: both variants, the comparison column, the 4x
    // sensitivity of the doubled control gain and the +20% E_z.
    let table_line = |start: &str| {
        md.lines()
            .find(|l| l.starts_with(&format!("| {start}")))
            .unwrap_or_else(|| panic!("no row `{start}` in\n{md}"))
            .to_owned()
    };
    let header = table_line("figure");
    for col in [
        "vanilla (seeds: 1)",
        "regularized (seeds: 1)",
        "regularized / vanilla",
    ] {
        assert!(header.contains(col), "{header}");
    }
    let near = table_line("mean ‖J_u F‖², near obstacle");
    assert!(
        near.contains("5.31") && near.contains("21.3") && near.contains("4.00×"),
        "{near}"
    );
    let ez = table_line("E_z, run JSON");
    assert!(ez.contains("0.0500") && ez.contains("+20.0%"), "{ez}");
    assert!(table_line("`near` share of the high-support set (base rate 0.350)").contains("0.600"));
    assert!(
        md.contains("**Flag:** `regularized`: E_z 0.0600 is +20.0%"),
        "{md}"
    );
    assert!(md.contains("differs from the run JSON"), "{md}");
    assert!(md.contains("](vanilla_jacobian.png)") && md.contains("](regularized_response.png)"));
    assert!(md.contains("central differences"), "{md}");
    assert!(md.contains("image changed in"), "{md}");
    let json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["models"][0]["label"], "vanilla");
    // The lever run is listed and flagged; the unreadable one only noted.
    assert!(md.contains("### Runs without a bundle here"), "{md}");
    let lever = table_line("`reg_zu_seed0.json`");
    assert!(
        lever.contains("0.0700") && lever.contains("+40.0%"),
        "{lever}"
    );
    assert!(md.contains("run `") && md.contains("reg_zu_seed0.json` (no bundle here): E_z 0.0700"));
    assert!(
        md.contains("skipped a run JSON") && md.contains("partial_seed0.json"),
        "{md}"
    );
    assert_eq!(json["summary"]["flags"].as_array().unwrap().len(), 2);

    // The lever table: the regularized model against its vanilla twin.
    assert!(
        md.contains("## Each model against its vanilla twin"),
        "{md}"
    );
    let row = table_line("`regularized`");
    assert!(
        row.contains("λ 0.4, β 0.3, support z, g 0.0200 = 1× true")
            && row.contains("| `vanilla` ")
            && row.contains("4.00×")
            && row.contains("+20.0%"),
        "{row}"
    );
    let row = table_line("`vanilla`");
    assert!(row.contains("λ 0 ") && row.contains("| – "), "{row}");
    assert_eq!(json["levers"][1]["twin"], "vanilla");
}

fn dubins(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dubins"))
        .args(args)
        .current_dir(cwd)
        .output()
        .unwrap()
}

fn refused(out: &Output, says: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    for s in says {
        assert!(err.contains(s), "stderr does not say `{s}`:\n{err}");
    }
}

#[test]
fn bad_input_is_refused_with_exit_code_2_naming_the_file() {
    let f = fixture();
    let r = &f.root;
    let data = f.data.to_str().unwrap();
    let runs = f.runs.to_str().unwrap();
    let bundle = format!("vanilla={}", f.vanilla.display());
    let out = r.join("out");
    let o = out.to_str().unwrap();
    let base = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = ["report", "-q", "--out", o]
            .iter()
            .map(|s| s.to_string())
            .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let go = |extra: &[&str]| {
        let args = base(extra);
        dubins(&args.iter().map(String::as_str).collect::<Vec<_>>(), r)
    };

    refused(
        &go(&["--data", "nodata", "--bundle", &bundle, "--runs", runs]),
        &["nodata/train.npz", "dubins generate"],
    );
    refused(
        &go(&["--data", data, "--bundle", "v=nope", "--runs", runs]),
        &["nope"],
    );
    refused(
        &go(&["--data", data, "--bundle", "a/b=x"]),
        &["label `a/b`"],
    );
    let copy = format!("copy={}", f.vanilla.display());
    refused(
        &go(&[
            "--data", data, "--bundle", &bundle, "--bundle", &copy, "--runs", runs,
        ]),
        &["`vanilla`", "`copy`", "both vanilla seed 0"],
    );
    refused(
        &go(&["--data", data, "--bundle", &bundle, "--runs", "noruns"]),
        &["noruns", "--no-runs"],
    );
    let empty = r.join("empty_runs");
    fs::create_dir_all(&empty).unwrap();
    refused(
        &go(&[
            "--data",
            data,
            "--bundle",
            &bundle,
            "--runs",
            empty.to_str().unwrap(),
        ]),
        &["empty_runs/vanilla_seed0.json", "--no-runs"],
    );
    let bad = r.join("bad_runs");
    fs::create_dir_all(&bad).unwrap();
    fs::write(bad.join("vanilla_seed0.json"), "{\"variant\": ").unwrap();
    refused(
        &go(&[
            "--data",
            data,
            "--bundle",
            &bundle,
            "--runs",
            bad.to_str().unwrap(),
        ]),
        &["bad_runs/vanilla_seed0.json", "malformed run JSON"],
    );
    fs::write(
        bad.join("vanilla_seed0.json"),
        run_json("regularized", 0.05),
    )
    .unwrap();
    refused(
        &go(&[
            "--data",
            data,
            "--bundle",
            &bundle,
            "--runs",
            bad.to_str().unwrap(),
        ]),
        &["vanilla_seed0.json", "the run is regularized seed 0"],
    );
    // A test part without the perturbations: the train part in its place.
    let half = r.join("half");
    fs::create_dir_all(&half).unwrap();
    fs::copy(f.data.join("train.npz"), half.join("train.npz")).unwrap();
    fs::copy(f.data.join("train.npz"), half.join("test.npz")).unwrap();
    refused(
        &go(&[
            "--data",
            half.to_str().unwrap(),
            "--bundle",
            &bundle,
            "--no-runs",
        ]),
        &["half/test.npz", "du_levels"],
    );
    // A bundle for other images.
    let text = fs::read_to_string(f.vanilla.join("bundle.json")).unwrap();
    let wrong = r.join("wrong");
    fs::create_dir_all(&wrong).unwrap();
    for file in ["encoder.onnx", "dynamics.onnx", "jvp.onnx"] {
        fs::copy(f.vanilla.join(file), wrong.join(file)).unwrap();
    }
    fs::write(
        wrong.join("bundle.json"),
        text.replace("\"dim\": 1", "\"dim\": 2"),
    )
    .unwrap();
    refused(
        &go(&[
            "--data",
            data,
            "--bundle",
            &format!("w={}", wrong.display()),
            "--no-runs",
        ]),
        &["wrong"],
    );
    // Nothing was written for any of them.
    assert!(!out.exists());

    // Discovery from a folder with no bundles says where it looked.
    refused(&go(&["--data", data]), &["no bundles found", "--bundle"]);
}

#[test]
fn the_cli_reports_and_summarises() {
    let f = fixture();
    let out = f.root.join("report");
    let o = dubins(
        &[
            "report",
            "--data",
            f.data.to_str().unwrap(),
            "--bundle",
            &format!("vanilla={}", f.vanilla.display()),
            "--bundle",
            &format!("regularized={}", f.regularized.display()),
            "--runs",
            f.runs.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--per-model-scale",
            "--color-scale",
            "linear",
            "--bin",
            "0.15",
        ],
        &f.root,
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("vanilla: ||J_u F||^2 near 5.31"),
        "{stdout}"
    );
    assert!(stdout.contains("FLAG: `regularized`"), "{stdout}");
    assert!(stdout.contains("report.md"), "{stdout}");
    let md = fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("0.15 m bin (20 bins a side"), "{md}");
    assert!(md.contains("colour scale linear"), "{md}");
}

#[test]
fn help_explains_the_report() {
    let o = dubins(&["report", "--help"], Path::new("."));
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for s in [
        "--bundle",
        "--all",
        "--data",
        "--runs",
        "--no-runs",
        "--out",
        "--bin",
        "--min-count",
        "--color-scale",
        "--per-model-scale",
        "--threads",
        "--max-train",
        "--baseline",
        "E^O",
        "report.md",
        "_seed",
    ] {
        assert!(help.contains(s), "--help does not mention {s}:\n{help}");
    }
}
