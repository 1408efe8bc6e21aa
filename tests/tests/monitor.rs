//! `oodtool monitor` and the library's monitor over a real filter: a log of
//! in-distribution transitions raises no alarm, the same log followed by
//! transitions far from the data does, a saved state resumes on the same
//! path, and the simulation reports its false-alarm rate and delays.

use std::path::Path;

use oodtool::filter::{Candidates, Filter, FilterOptions};
use oodtool::monitor::{MonitorConfig, MonitorState};
use oodtool::Alpha;
use oodtool_tests::{
    encoded_fixture, model_fixture, oodtool, profile_dir, stderr, stdout, workspace_root, Set,
};

fn detector() -> std::path::PathBuf {
    workspace_root().join("tests/fixtures/detectors/mlp-knn")
}

fn ok(d: &Path, args: &[&str]) -> String {
    let o = oodtool(d, args);
    assert!(o.status.success(), "{args:?}: {}{}", stdout(&o), stderr(&o));
    stdout(&o)
}

/// The fixture's transitions, then (with `far`) as many again moved far
/// from the data.
fn log(d: &Path, name: &str, far: bool) -> String {
    let (set, _) = encoded_fixture("mlp");
    let mut out = set.clone();
    if far {
        let mut moved = set.clone();
        moved.z.iter_mut().for_each(|v| *v += 5.0);
        moved.z_pred.iter_mut().for_each(|v| *v += 5.0);
        out = set.concat(&moved);
    }
    out.write(&d.join(name));
    name.to_owned()
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

#[test]
fn a_changed_log_raises_the_alarm_and_an_unchanged_one_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let det = detector();
    let det = det.to_str().unwrap();
    let same = log(d, "same.npz", false);
    let out = json(&ok(
        d,
        &["monitor", "--detector", det, "--data", &same, "--json"],
    ));
    assert!(out["alarm_at"].is_null(), "{out}");
    let changed = log(d, "changed.npz", true);
    let n = encoded_fixture("mlp").0.n as u64;
    let text = ok(
        d,
        &[
            "monitor",
            "--detector",
            det,
            "--data",
            &changed,
            "--png",
            "path.png",
            "--out",
            "path.csv",
        ],
    );
    assert!(text.contains("ALARM at step"), "{text}");
    let out = json(&ok(
        d,
        &["monitor", "--detector", det, "--data", &changed, "--json"],
    ));
    let at = out["alarm_at"].as_u64().expect("an alarm");
    // The first half holds the detector's own training rows, whose high
    // p-values sink the martingale; it climbs back within a few dozen
    // far-away steps.
    assert!(
        at > n && at < n + 100,
        "the alarm follows the change: {at} (change at {})",
        n + 1
    );
    assert!(out["cusum_alarm_at"].as_u64().is_some(), "{out}");
    let png = std::fs::read(d.join("path.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let csv = std::fs::read_to_string(d.join("path.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, 2 * n + 1);
    // --fail-on-alarm: the check's verdict is exit 3.
    let o = oodtool(
        d,
        &[
            "monitor",
            "--detector",
            det,
            "--data",
            &changed,
            "--fail-on-alarm",
        ],
    );
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
}

#[test]
fn a_saved_state_resumes_on_the_same_path_and_a_foreign_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let det = detector();
    let det = det.to_str().unwrap();
    let (set, _) = encoded_fixture("mlp");
    let half = set.n / 2;
    let first = set.rows(&(0..half).collect::<Vec<_>>());
    let second = set.rows(&(half..set.n).collect::<Vec<_>>());
    first.write(&d.join("a.npz"));
    second.write(&d.join("b.npz"));
    set.write(&d.join("all.npz"));
    let whole = ok(
        d,
        &[
            "monitor",
            "--detector",
            det,
            "--data",
            "all.npz",
            "--out",
            "whole.csv",
        ],
    );
    assert!(whole.contains("no alarm"), "{whole}");
    ok(
        d,
        &[
            "monitor",
            "--detector",
            det,
            "--data",
            "a.npz",
            "--state",
            "s.json",
        ],
    );
    ok(
        d,
        &[
            "monitor",
            "--detector",
            det,
            "--data",
            "b.npz",
            "--state",
            "s.json",
            "--out",
            "b.csv",
        ],
    );
    let whole = std::fs::read_to_string(d.join("whole.csv")).unwrap();
    let resumed = std::fs::read_to_string(d.join("b.csv")).unwrap();
    let tail: Vec<&str> = whole.lines().skip(1 + half).collect();
    let got: Vec<&str> = resumed.lines().skip(1).collect();
    assert_eq!(tail, got, "the resumed path is the uninterrupted one");
    // Another configuration, or a broken file, is refused naming the file.
    let o = oodtool(
        d,
        &[
            "monitor",
            "--detector",
            det,
            "--data",
            "b.npz",
            "--state",
            "s.json",
            "--delta",
            "0.05",
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("s.json") && stderr(&o).contains("configured otherwise"));
    std::fs::write(d.join("bad.json"), "{not json").unwrap();
    let o = oodtool(
        d,
        &[
            "monitor",
            "--detector",
            det,
            "--data",
            "b.npz",
            "--state",
            "bad.json",
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("bad.json") && stderr(&o).contains("not a monitor state"));
}

#[test]
fn scores_files_of_score_and_filter_are_watched() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let det = detector();
    let det = det.to_str().unwrap();
    let changed = log(d, "changed.npz", true);
    ok(
        d,
        &[
            "score",
            "--detector",
            det,
            "--data",
            &changed,
            "--out",
            "s.csv",
        ],
    );
    let from_scores = json(&ok(
        d,
        &["monitor", "--detector", det, "--scores", "s.csv", "--json"],
    ));
    let from_data = json(&ok(
        d,
        &["monitor", "--detector", det, "--data", &changed, "--json"],
    ));
    assert_eq!(from_scores["alarm_at"], from_data["alarm_at"]);
    let o = oodtool(
        d,
        &["monitor", "--detector", det, "--scores", "changed.npz"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = oodtool(d, &["monitor", "--detector", det]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn the_simulation_reports_false_alarms_within_delta_and_the_delays() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = [
        "monitor",
        "--simulate",
        "--streams",
        "300",
        "--steps",
        "1500",
        "--calibration",
        "300",
        "--delta",
        "0.05",
        "--threads",
        "2",
        "--json",
    ];
    let null = json(&ok(d, &base));
    assert!(
        null["false_alarm_interval"][0].as_f64().unwrap() <= 0.05,
        "{null}"
    );
    let mut shifted = base.to_vec();
    shifted.extend(["--shift-at", "500", "--shift", "1.0"]);
    let s = json(&ok(d, &shifted));
    let m = &s["martingale_delay"];
    assert!(m["detected"].as_u64().unwrap() >= 280, "{s}");
    assert!(m["median"].as_f64().unwrap() < 300.0, "{s}");
    for bad in [
        ["--streams", "0"],
        ["--threads", "100000"],
        ["--delta", "1.5"],
    ] {
        let mut args = base.to_vec();
        args.extend(bad);
        let o = oodtool(d, &args);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", stderr(&o));
    }
}

#[test]
fn the_library_monitor_follows_a_filters_decisions() {
    let f = Filter::open(
        &model_fixture("mlp"),
        &detector(),
        &FilterOptions::with_plugin_dirs([profile_dir()]),
    )
    .unwrap();
    let alpha = Alpha::new(0.1).unwrap();
    let mut m = f.monitor(MonitorConfig::default()).unwrap();
    let (set, _) = encoded_fixture("mlp");
    let cands = Candidates::Uniform { k: 8, seed: 0 };
    for i in 0..set.n {
        let z = &set.z[i * set.dz..(i + 1) * set.dz];
        let u = &set.u[i * set.du..(i + 1) * set.du];
        let d = f.filter(z, u, &cands, alpha).unwrap();
        assert!(
            !m.update_decision(&d).alarm,
            "no alarm on the data's own states"
        );
    }
    let saved = MonitorState::from_json(&m.state().to_json()).unwrap();
    let mut again = f.restore_monitor(saved).unwrap();
    let far: Vec<f32> = set.z[..set.dz].iter().map(|v| v + 5.0).collect();
    let mut fired = None;
    for t in 0..60 {
        let d = f.filter(&far, &set.u[..set.du], &cands, alpha).unwrap();
        let u = m.update_decision(&d);
        assert_eq!(u, again.update_decision(&d), "the restored monitor agrees");
        if u.alarm && fired.is_none() {
            fired = Some(t);
        }
    }
    assert!(fired.is_some(), "far from the data the alarm fires");
}

#[test]
fn per_episode_monitoring_ranks_episode_statistics_against_the_calibration_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Episodes of 10 steps (Set::write's ids).
    Set::gaussian(2000, 4, 2, 0.0, 1).write(&d.join("train.npz"));
    Set::gaussian(1000, 4, 2, 0.0, 2).write(&d.join("cal.npz"));
    Set::gaussian(1000, 4, 2, 0.0, 3).write(&d.join("same.npz"));
    let mut moved = Set::gaussian(1000, 4, 2, 0.0, 4);
    moved.z_pred.iter_mut().for_each(|v| *v += 1.5);
    Set::gaussian(1000, 4, 2, 0.0, 5)
        .concat(&moved)
        .write(&d.join("changed.npz"));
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
    ok(
        d,
        &[
            "calibrate",
            "--detector",
            "det",
            "--data",
            "cal.npz",
            "--alpha",
            "0.1",
        ],
    );
    let per = [
        "--per-episode",
        "max",
        "--calibration-data",
        "cal.npz",
        "--json",
    ];
    let run = |data: &str| {
        let mut args = vec!["monitor", "--detector", "det", "--data", data];
        args.extend(per);
        json(&ok(d, &args))
    };
    let same = run("same.npz");
    assert_eq!(same["steps"], 100, "one bet an episode: {same}");
    assert!(same["alarm_at"].is_null(), "{same}");
    let changed = run("changed.npz");
    let at = changed["alarm_at"].as_u64().expect("an alarm");
    assert!(
        at > 100 && at < 130,
        "within a few episodes of the change: {changed}"
    );
    // A calibration file that is not the detector's is refused by name.
    let mut args = vec![
        "monitor",
        "--detector",
        "det",
        "--data",
        "same.npz",
        "--per-episode",
        "max",
    ];
    args.extend(["--calibration-data", "same.npz"]);
    let o = oodtool(d, &args);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("same.npz") && stderr(&o).contains("calibration data"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_filter_that_owns_a_monitor_reports_it_in_every_decision_and_acis_tau() {
    let options = FilterOptions::with_plugin_dirs([profile_dir()]).monitor(MonitorConfig {
        aci: Some((0.1, 0.05)),
        ..MonitorConfig::default()
    });
    let f = Filter::open(&model_fixture("mlp"), &detector(), &options).unwrap();
    let alpha = Alpha::new(0.1).unwrap();
    let tau = f.threshold(alpha).unwrap().tau;
    let (set, _) = encoded_fixture("mlp");
    let cands = Candidates::Uniform { k: 8, seed: 0 };
    let far: Vec<f32> = set.z[..set.dz].iter().map(|v| v + 5.0).collect();
    let mut taus = Vec::new();
    let mut last = None;
    for _ in 0..30 {
        let d = f.filter(&far, &set.u[..set.du], &cands, alpha).unwrap();
        taus.push(d.tau);
        last = d.monitor;
    }
    let last = last.expect("the decision carries the monitor's update");
    assert_eq!(last.t, 30);
    assert!(last.alarm, "{last:?}");
    assert_eq!(taus[0], tau, "ACI starts at the calibrated level");
    assert!(
        taus[29] > tau,
        "every step an error: ACI raises tau ({taus:?})"
    );
    // The batch verb leaves the monitor alone.
    let b = f
        .filter_batch(&far, &set.u[..set.du], &cands, alpha)
        .unwrap();
    assert!(b[0].monitor.is_none());
    let saved = f.own_monitor_state().unwrap();
    assert_eq!(saved.t, 30);
    f.reset_own_monitor();
    let d = f
        .filter(&set.z[..set.dz], &set.u[..set.du], &cands, alpha)
        .unwrap();
    assert_eq!(d.monitor.unwrap().t, 1);
    f.restore_own_monitor(saved).unwrap();
    let d = f.filter(&far, &set.u[..set.du], &cands, alpha).unwrap();
    assert_eq!(d.monitor.unwrap().t, 31);
    let plain = Filter::open(
        &model_fixture("mlp"),
        &detector(),
        &FilterOptions::with_plugin_dirs([profile_dir()]),
    )
    .unwrap();
    assert!(plain.own_monitor_state().is_none());
    assert!(plain
        .restore_own_monitor(f.own_monitor_state().unwrap())
        .is_err());
}

/// Rows `keep` of the latent file `from` (z, u, z_pred, z_next, episode),
/// with `shift` added to z_next, written to `to`.
fn latent_rows(from: &Path, to: &Path, keep: &[usize], shift: f32) {
    use ndarray::{Array1, Array2, Axis};
    let mut npz = ndarray_npy::NpzReader::new(std::fs::File::open(from).unwrap()).unwrap();
    let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(to).unwrap());
    for key in ["z", "u", "z_pred", "z_next"] {
        let a: Array2<f32> = npz.by_name(&format!("{key}.npy")).unwrap();
        let mut rows = a.select(Axis(0), keep);
        if key == "z_next" {
            rows.mapv_inplace(|v| v + shift);
        }
        w.add_array(key, &rows).unwrap();
    }
    let e: Array1<i64> = npz.by_name("episode.npy").unwrap();
    w.add_array("episode", &e.select(Axis(0), keep)).unwrap();
    w.finish().unwrap();
}

#[test]
fn the_world_models_surprise_is_watched_against_the_calibration_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = model_fixture("mlp");
    let obs = model.join("obs.npz");
    ok(
        d,
        &[
            "encode",
            "--model",
            model.to_str().unwrap(),
            "--obs",
            obs.to_str().unwrap(),
            "--out",
            "log.npz",
        ],
    );
    let (_, episode) = encoded_fixture("mlp");
    let (cal, rest): (Vec<usize>, Vec<usize>) =
        (0..episode.len()).partition(|&i| episode[i] % 2 == 0);
    latent_rows(&d.join("log.npz"), &d.join("cal.npz"), &cal, 0.0);
    latent_rows(&d.join("log.npz"), &d.join("same.npz"), &rest, 0.0);
    latent_rows(&d.join("log.npz"), &d.join("moved.npz"), &rest, 1.0);
    let watch = |data: &str| {
        json(&ok(
            d,
            &[
                "monitor",
                "--statistic",
                "surprise",
                "--data",
                data,
                "--calibration-data",
                "cal.npz",
                "--json",
            ],
        ))
    };
    let same = watch("same.npz");
    assert!(same["alarm_at"].is_null(), "{same}");
    let moved = watch("moved.npz");
    assert!(
        moved["alarm_at"].as_u64().is_some_and(|t| t < 20),
        "{moved}"
    );
    // Without z_next the surprise cannot be computed, and the file is named.
    Set::gaussian(50, 8, 2, 0.0, 0).write(&d.join("plain.npz"));
    let o = oodtool(
        d,
        &[
            "monitor",
            "--statistic",
            "surprise",
            "--data",
            "plain.npz",
            "--calibration-data",
            "cal.npz",
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("plain.npz") && stderr(&o).contains("z_next"),
        "{}",
        stderr(&o)
    );
}
