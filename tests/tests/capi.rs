//! The C API from C and C++: `examples/c` compiled with the system
//! compilers against the committed header and the built library, through
//! its pkg-config file, run on the committed fixture bundle and detector,
//! and compared with the Rust API.

use std::path::{Path, PathBuf};
use std::process::Command;

use oodtool::filter::{Candidates, Choice, Filter, FilterOptions};
use oodtool::world_model::bundle::ObsData;
use oodtool::Alpha;
use oodtool_tests::{encoded_fixture, model_fixture, profile_dir, workspace_root};

fn detector() -> PathBuf {
    workspace_root().join("tests/fixtures/detectors/mlp-knn")
}

/// An install prefix as `make install-capi` lays it out: the header, the
/// library and `lib/pkgconfig/oodtool.pc`.
fn install(prefix: &Path) {
    let lib = profile_dir().join("liboodtool_c.so");
    assert!(
        lib.exists(),
        "build the C library: cargo build -p oodtool-capi"
    );
    std::fs::create_dir_all(prefix.join("include")).unwrap();
    std::fs::create_dir_all(prefix.join("lib/pkgconfig")).unwrap();
    std::fs::copy(
        workspace_root().join("host/capi/include/oodtool.h"),
        prefix.join("include/oodtool.h"),
    )
    .unwrap();
    std::fs::copy(&lib, prefix.join("lib/liboodtool_c.so")).unwrap();
    let template =
        std::fs::read_to_string(workspace_root().join("host/capi/oodtool.pc.in")).unwrap();
    let pc = template
        .replace("@PREFIX@", prefix.to_str().unwrap())
        .replace("@VERSION@", "0.1.0");
    std::fs::write(prefix.join("lib/pkgconfig/oodtool.pc"), pc).unwrap();
}

fn pkg_config(prefix: &Path) -> Vec<String> {
    let out = Command::new("pkg-config")
        .args(["--cflags", "--libs", "oodtool"])
        .env("PKG_CONFIG_PATH", prefix.join("lib/pkgconfig"))
        .output()
        .expect("pkg-config runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .split_whitespace()
        .map(str::to_owned)
        .collect()
}

/// Compiles `source` (relative to the workspace root) against the prefix.
fn compile(compiler: &str, std: &str, source: &str, out: &Path, flags: &[String], prefix: &Path) {
    let o = Command::new(compiler)
        .args([std, "-Wall", "-Wextra", "-Werror", "-o"])
        .arg(out)
        .arg(workspace_root().join(source))
        .args(flags)
        .arg(format!("-Wl,-rpath,{}", prefix.join("lib").display()))
        .output()
        .unwrap_or_else(|e| panic!("{compiler}: {e}"));
    assert!(
        o.status.success(),
        "{compiler} {source}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn join(v: &[f32]) -> String {
    v.iter()
        .map(|x| format!("{x:.9e}"))
        .collect::<Vec<_>>()
        .join(",")
}

fn run(exe: &Path, z: &[f32], u: &[f32], obs: &[f32]) -> String {
    let o = Command::new(exe)
        .arg(model_fixture("mlp"))
        .arg(detector())
        .arg(profile_dir())
        .args([join(z), join(u), join(obs)])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}: {}",
        exe.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn close(got: &str, want: f64) {
    let g: f64 = got.parse().unwrap_or_else(|_| panic!("a number: {got}"));
    assert!(
        (g - want).abs() <= 1e-6 * want.abs().max(1e-30) || (g.is_infinite() && g == want),
        "{g} against {want}"
    );
}

#[test]
fn c_and_cpp_programs_reproduce_the_rust_api() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = dir.path().join("prefix");
    install(&prefix);
    let flags = pkg_config(&prefix);
    let (c_exe, cpp_exe) = (dir.path().join("filter_c"), dir.path().join("filter_cpp"));
    compile(
        "cc",
        "-std=c11",
        "examples/c/filter.c",
        &c_exe,
        &flags,
        &prefix,
    );
    compile(
        "c++",
        "-std=c++17",
        "examples/c/filter.cpp",
        &cpp_exe,
        &flags,
        &prefix,
    );

    let (set, _) = encoded_fixture("mlp");
    let (z, u) = (&set.z[..set.dz], &set.u[..set.du]);
    let mut npz = oodtool::npz::Npz::open(&model_fixture("mlp").join("obs.npz")).unwrap();
    let obs_all = npz.matrix_f32("obs").unwrap();
    let obs: Vec<f32> = obs_all.row(0).to_vec();
    let from_c = run(&c_exe, z, u, &obs);
    let from_cpp = run(&cpp_exe, z, u, &obs);
    assert_eq!(from_c, from_cpp, "C and C++ agree line for line");

    let f = Filter::open(
        &model_fixture("mlp"),
        &detector(),
        &FilterOptions::with_plugin_dirs([profile_dir()]),
    )
    .unwrap();
    let alpha = Alpha::new(0.1).unwrap();
    let cands = Candidates::Uniform { k: 16, seed: 7 };
    let scores = f.score_controls(z, &cands, alpha).unwrap();
    let d = f.filter(z, u, &cands, alpha).unwrap();
    let far: Vec<f32> = z.iter().map(|v| v + 40.0).collect();
    let zs: Vec<f32> = z.iter().chain(&far).copied().collect();
    let us: Vec<f32> = u.iter().chain(u).copied().collect();
    let batch = f.filter_batch(&zs, &us, &cands, alpha).unwrap();
    let avoid = f.in_avoid_set(&far, &cands, alpha).unwrap();
    let latent = f
        .observer()
        .observe(&[ObsData::F32(&obs)], &[0.0, 0.0])
        .unwrap();
    let chosen = |c: Choice| match c {
        Choice::Reference => -1,
        Choice::Candidate(i) => i as i64,
    };

    let mut lines = from_c.lines();
    let mut next = |tag: &str| -> Vec<String> {
        let line = lines.next().unwrap_or_else(|| panic!("a `{tag}` line"));
        let mut words = line.split_whitespace().map(str::to_owned);
        assert_eq!(words.next().as_deref(), Some(tag), "{line}");
        words.collect()
    };
    let version = next("version");
    assert!(
        version.len() == 1 && version[0].split('.').count() == 3,
        "{version:?}"
    );
    assert_eq!(next("dims"), vec!["8", "2"]);
    close(&next("tau")[0], f.threshold(alpha).unwrap().tau as f64);
    for i in 0..16 {
        let w = next("score");
        assert_eq!(w[0], i.to_string());
        close(&w[1], scores.scores[i] as f64);
        close(&w[2], scores.p_values[i]);
        assert_eq!(w[3], u8::from(scores.ood[i]).to_string());
    }
    let w = next("decision");
    assert_eq!(w[0], chosen(d.choice).to_string());
    assert_eq!(w[1], u8::from(d.reference_rejected).to_string());
    close(&w[2], d.reference_score as f64);
    assert_eq!(w[3], d.best_candidate.to_string());
    close(&w[4], d.best_score as f64);
    assert_eq!(w[5], u8::from(d.all_ood).to_string());
    close(&w[6], d.control[0] as f64);
    close(&w[7], d.control[1] as f64);
    for (i, b) in batch.iter().enumerate() {
        let w = next("batch");
        assert_eq!(w[0], i.to_string());
        assert_eq!(w[1], chosen(b.choice).to_string());
        assert_eq!(w[2], b.best_candidate.to_string());
        close(&w[3], b.best_score as f64);
        assert_eq!(w[4], u8::from(b.all_ood).to_string());
        close(&w[5], b.control[0] as f64);
        close(&w[6], b.control[1] as f64);
    }
    assert!(batch[1].all_ood, "the far state has no support");
    let w = next("avoid");
    assert_eq!(w[0], u8::from(avoid.in_avoid_set).to_string());
    assert_eq!(w[1], avoid.best_candidate.to_string());
    close(&w[2], avoid.best_score as f64);
    let w = next("observe");
    for (g, want) in w.iter().zip(&latent) {
        close(g, *want as f64);
    }
    assert_eq!(next("uncalibrated"), vec!["3", "named"]);
}

/// Compiles a C test program of `tests/c` against an installed prefix (with
/// `-lm -pthread`) and runs it on the fixture bundle and detector; its
/// stdout, once it has exited 0.
fn run_c_test(source: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let prefix = dir.path().join("prefix");
    install(&prefix);
    let mut flags = pkg_config(&prefix);
    flags.extend(["-lm".to_owned(), "-pthread".to_owned()]);
    let exe = dir.path().join("test");
    compile("cc", "-std=c11", source, &exe, &flags, &prefix);
    let o = Command::new(&exe)
        .arg(model_fixture("mlp"))
        .arg(detector())
        .arg(profile_dir())
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{source}: exit {:?}\n{out}{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

#[test]
fn hostile_inputs_through_the_c_api_get_a_status_and_a_message_never_an_abort() {
    let out = run_c_test("tests/c/hostile.c");
    assert!(out.contains("all hostile inputs handled"), "{out}");
    assert!(
        out.lines().filter(|l| l.starts_with("ok ")).count() >= 25,
        "{out}"
    );
}

#[test]
fn two_threads_erring_differently_on_one_filter_each_read_their_own_last_error() {
    let out = run_c_test("tests/c/last_error.c");
    assert!(out.contains("last error is per thread"), "{out}");
    assert!(
        out.contains("ok the wrong-z thread reads its own message every round")
            && out.contains("ok the uncalibrated thread reads its own message every round"),
        "{out}"
    );
}

#[test]
fn the_monitor_through_the_c_api_alarms_saves_and_restores() {
    let out = run_c_test("tests/c/monitor.c");
    assert!(out.contains("monitor ok"), "{out}");
}
