//! Real plugins through the real loader: incompatible, broken, panicking and
//! insecure plugins are each handled without taking the host down.

use std::fs;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;

use oodtool::detector::check_plugin_version;
use oodtool::discovery::{DiscoveryOptions, Registry, Status};
use oodtool::scoring::score_all;
use oodtool::NoReport;
use oodtool_sdk::{ErrorKind, NoProgress, PluginLibrary};
use oodtool_tests::{fixture_lib, plugin_lib, Set};

fn only(dir: &Path, allow_world_writable: bool) -> Registry {
    Registry::discover(&DiscoveryOptions {
        allow_world_writable,
        ..opts(vec![dir.to_owned()])
    })
}

fn opts(plugin_dirs: Vec<std::path::PathBuf>) -> DiscoveryOptions {
    DiscoveryOptions {
        plugin_dirs,
        env_path: Some(String::new()),
        skip_user_dir: true,
        skip_exe_dir: true,
        allow_world_writable: false,
    }
}

fn plugin_folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    fs::set_permissions(dir.path(), fs::Permissions::from_mode(0o755)).unwrap();
    dir
}

fn status_of<'a>(reg: &'a Registry, file: &str) -> &'a Status {
    &reg.entries
        .iter()
        .find(|e| e.path.file_name().unwrap() == file)
        .unwrap_or_else(|| panic!("{file} not listed"))
        .status
}

fn rejection(reg: &Registry, file: &str) -> String {
    match status_of(reg, file) {
        Status::Rejected(r) => r.clone(),
        other => panic!("{file} should be rejected, is {other:?}"),
    }
}

#[test]
fn incompatible_libraries_are_listed_as_rejected_with_the_reason_and_foreign_ones_passed_over() {
    let dir = plugin_folder();
    for name in ["future_plugin", "not_a_plugin", "panicky_plugin"] {
        fs::copy(fixture_lib(name), dir.path().join(format!("lib{name}.so"))).unwrap();
    }
    fs::write(dir.path().join("libgarbage.so"), b"this is not an ELF file").unwrap();
    fs::copy(
        plugin_lib("oodtool_knn"),
        dir.path().join("liboodtool_knn.so"),
    )
    .unwrap();

    let reg = only(dir.path(), false);
    // A shared library that names no plugin root symbol is not a plugin
    // candidate at all, and is passed over in silence.
    assert_eq!(reg.entries.len(), 4, "{:?}", reg.entries);
    assert!(!reg
        .entries
        .iter()
        .any(|e| e.path.ends_with("libnot_a_plugin.so")));
    let foreign = match PluginLibrary::load(&dir.path().join("libnot_a_plugin.so")) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a foreign library is not a plugin"),
    };

    let future = rejection(&reg, "libfuture_plugin.so");
    assert!(future.contains("SDK version mismatch"), "{future}");
    assert!(
        future.contains("1.0.0") && future.contains(oodtool_sdk::SDK_VERSION),
        "{future}"
    );

    assert!(foreign.contains("not an oodtool plugin"), "{foreign}");

    let garbage = rejection(&reg, "libgarbage.so");
    assert!(
        garbage.contains("not a loadable shared library"),
        "{garbage}"
    );

    // The run goes on: the good plugins next to the bad ones load.
    assert_eq!(reg.get("knn").unwrap().info().name, "knn");
    assert_eq!(reg.get("panicky").unwrap().info().version, "0.1.0");
    let missing = reg.get("future").unwrap_err().to_string();
    assert!(
        missing.contains("libfuture_plugin.so rejected"),
        "{missing}"
    );
}

#[test]
fn a_panic_in_score_is_an_error_and_the_affected_rows_fail_closed() {
    let dir = plugin_folder();
    fs::copy(
        fixture_lib("panicky_plugin"),
        dir.path().join("libpanicky.so"),
    )
    .unwrap();
    let reg = only(dir.path(), false);
    let lib = reg.get("panicky").unwrap();
    let mut inst = lib.create("").unwrap();
    let set = Set::gaussian(64, 3, 1, 0.0, 1);
    inst.fit(&set.view(), 0, &mut oodtool_sdk::NoProgress)
        .unwrap();

    let mut out = vec![0.0; set.n];
    let err = inst.score(&set.view(), &mut out).unwrap_err();
    assert_eq!(err.kind, ErrorKind::Panic);
    assert!(err.message.contains("deliberate panic"), "{err}");

    // The instance that panicked is not called again: every row fails
    // closed, those it would have scored included, with the first panic
    // named.
    let calm = set.rows(
        &(0..set.n)
            .filter(|&i| set.z_pred[i * set.dz] <= 0.0)
            .collect::<Vec<_>>(),
    );
    assert!(calm.n > 10 && calm.n < set.n - 10);
    let scored = score_all(&mut inst, &calm.view(), &vec![false; calm.n], &NoReport);
    assert!(scored.failed.iter().all(|f| *f));
    assert!(scored.scores.iter().all(|s| *s == f32::INFINITY));
    assert_eq!(scored.plugin_failures, calm.n);
    let why = scored.first_error.unwrap();
    assert!(
        why.contains("panicked earlier") && why.contains("deliberate panic"),
        "{why}"
    );
    assert!(inst.panicked().is_some());
    // A fresh instance is trusted: the host is alive and scores the rows.
    let mut fresh = lib.create("").unwrap();
    fresh
        .fit(&set.view(), 0, &mut oodtool_sdk::NoProgress)
        .unwrap();
    let scored = score_all(&mut fresh, &calm.view(), &vec![false; calm.n], &NoReport);
    assert_eq!(scored.failed_count(), 0);
}

#[test]
fn world_writable_plugins_are_refused_unless_allowed() {
    let dir = plugin_folder();
    let file = dir.path().join("liboodtool_knn.so");
    fs::copy(plugin_lib("oodtool_knn"), &file).unwrap();
    fs::set_permissions(&file, fs::Permissions::from_mode(0o666)).unwrap();
    let reason = rejection(&only(dir.path(), false), "liboodtool_knn.so");
    assert!(
        reason.contains("world-writable") && reason.contains("--allow-world-writable"),
        "{reason}"
    );

    fs::set_permissions(&file, fs::Permissions::from_mode(0o755)).unwrap();
    fs::set_permissions(dir.path(), fs::Permissions::from_mode(0o777)).unwrap();
    let reason = rejection(&only(dir.path(), false), "liboodtool_knn.so");
    assert!(
        reason.contains("folder") && reason.contains("world-writable"),
        "{reason}"
    );

    assert!(only(dir.path(), true).get("knn").is_ok());
    fs::set_permissions(dir.path(), fs::Permissions::from_mode(0o755)).unwrap();
    assert!(only(dir.path(), false).get("knn").is_ok());
}

#[test]
fn the_first_plugin_of_a_name_wins_and_later_ones_are_shadowed() {
    let (a, b) = (plugin_folder(), plugin_folder());
    fs::copy(
        plugin_lib("oodtool_knn"),
        a.path().join("liboodtool_knn.so"),
    )
    .unwrap();
    fs::copy(plugin_lib("oodtool_knn"), b.path().join("libknn_copy.so")).unwrap();
    let reg = Registry::discover(&opts(vec![a.path().to_owned(), b.path().to_owned()]));
    assert!(matches!(
        status_of(&reg, "liboodtool_knn.so"),
        Status::Loaded(_)
    ));
    assert!(
        matches!(status_of(&reg, "libknn_copy.so"), Status::Shadowed(p) if p.starts_with(a.path()))
    );
}

#[test]
fn plugin_path_env_is_searched_after_plugin_dirs() {
    let (a, b) = (plugin_folder(), plugin_folder());
    fs::copy(
        plugin_lib("oodtool_knn"),
        b.path().join("liboodtool_knn.so"),
    )
    .unwrap();
    let env = std::env::join_paths([a.path(), b.path()])
        .unwrap()
        .into_string()
        .unwrap();
    let reg = Registry::discover(&DiscoveryOptions {
        env_path: Some(env),
        ..opts(vec![])
    });
    let (entry, _) = reg.loaded().next().expect("knn via the env path");
    assert_eq!(entry.origin, oodtool::discovery::Origin::EnvPath);
}

#[test]
fn detector_plugin_versions_same_major_loads_other_major_is_refused() {
    assert_eq!(check_plugin_version("1.0.0", "1.0.0", "knn").unwrap(), None);
    let note = check_plugin_version("1.0.0", "1.3.1", "knn")
        .unwrap()
        .unwrap();
    assert!(note.contains("1.0.0") && note.contains("1.3.1"), "{note}");
    let err = check_plugin_version("1.2.0", "2.0.0", "knn")
        .unwrap_err()
        .to_string();
    assert!(err.contains("1.2.0") && err.contains("2.0.0"), "{err}");
}

#[test]
fn knn_through_the_loaded_cdylib_reloads_with_identical_scores() {
    let reg = only(&oodtool_tests::profile_dir(), false);
    let lib = reg.get("knn").unwrap();
    let train = Set::gaussian(500, 4, 2, 0.0, 3);
    let queries = Set::gaussian(50, 4, 2, 0.5, 4);
    let mut a = lib.create(r#"{"k": 7}"#).unwrap();
    a.fit(&train.view(), 0, &mut oodtool_sdk::NoProgress)
        .unwrap();
    let mut sa = vec![0.0; 50];
    a.score(&queries.view(), &mut sa).unwrap();
    let mut b = lib.create(&a.config_json().unwrap()).unwrap();
    b.load(&a.save().unwrap()).unwrap();
    let mut sb = vec![0.0; 50];
    b.score(&queries.view(), &mut sb).unwrap();
    assert_eq!(sa, sb);
}

#[test]
fn truncated_plugin_libraries_are_rejected_before_they_are_mapped() {
    let dir = plugin_folder();
    let whole = fs::read(plugin_lib("oodtool_knn")).unwrap();
    fs::copy(
        plugin_lib("oodtool_knn"),
        dir.path().join("liboodtool_knn.so"),
    )
    .unwrap();
    for cut in [100, 4096, 200_000, whole.len() / 2, whole.len() - 1] {
        fs::write(dir.path().join(format!("libcut{cut}.so")), &whole[..cut]).unwrap();
    }
    let reg = only(dir.path(), false);
    for cut in [100, 4096, 200_000, whole.len() / 2, whole.len() - 1] {
        let reason = rejection(&reg, &format!("libcut{cut}.so"));
        assert!(
            reason.contains("truncated") || reason.contains("too short"),
            "cut at {cut}: {reason}"
        );
    }
    // The whole plugin beside them loads, and scores.
    let lib = reg.get("knn").unwrap();
    let set = Set::gaussian(50, 3, 1, 0.0, 4);
    let mut inst = lib.create(r#"{"k": 3}"#).unwrap();
    inst.fit(&set.view(), 0, &mut NoProgress).unwrap();
    let mut out = vec![0.0f32; 50];
    inst.score(&set.view(), &mut out).unwrap();
    assert!(out.iter().all(|s| s.is_finite()));
}

#[test]
fn a_symlink_into_a_world_writable_folder_is_judged_by_its_target() {
    let safe = plugin_folder();
    let open = tempfile::tempdir().unwrap();
    fs::set_permissions(open.path(), fs::Permissions::from_mode(0o777)).unwrap();
    let target = open.path().join("liboodtool_knn.so");
    fs::copy(plugin_lib("oodtool_knn"), &target).unwrap();
    fs::set_permissions(&target, fs::Permissions::from_mode(0o755)).unwrap();
    std::os::unix::fs::symlink(&target, safe.path().join("liboodtool_knn.so")).unwrap();
    let reason = rejection(&only(safe.path(), false), "liboodtool_knn.so");
    assert!(
        reason.contains("resolves to") && reason.contains("world-writable"),
        "{reason}"
    );
    // A link to a file in a safe folder is fine.
    fs::set_permissions(open.path(), fs::Permissions::from_mode(0o755)).unwrap();
    assert!(only(safe.path(), false).get("knn").is_ok());
}

#[test]
fn a_plugin_whose_boundary_types_have_another_layout_is_refused_with_the_layout_reason() {
    let dir = plugin_folder();
    fs::copy(
        fixture_lib("skewed_plugin"),
        dir.path().join("libskewed_plugin.so"),
    )
    .unwrap();
    fs::copy(
        plugin_lib("oodtool_knn"),
        dir.path().join("liboodtool_knn.so"),
    )
    .unwrap();
    let reg = only(dir.path(), false);
    let reason = rejection(&reg, "libskewed_plugin.so");
    assert!(
        reason.contains("ABI layout mismatch") && reason.contains("TransitionsFfi"),
        "{reason}"
    );
    // Short enough to read: the innermost type and what differs.
    assert!(reason.len() < 400, "{} bytes: {reason}", reason.len());
    assert!(reg.get("knn").is_ok(), "the run goes on with the others");
}

#[test]
fn a_plugin_built_with_panic_abort_is_refused_before_it_is_called() {
    let dir = plugin_folder();
    fs::copy(
        fixture_lib("abort_plugin"),
        dir.path().join("libabort_plugin.so"),
    )
    .unwrap();
    let reason = rejection(&only(dir.path(), false), "libabort_plugin.so");
    assert!(
        reason.contains("panic = \"abort\"") && reason.contains("unwind"),
        "{reason}"
    );
}
