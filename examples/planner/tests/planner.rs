//! Runs the planner binary end to end: fit in memory, one short episode.

use std::path::Path;
use std::process::Command;

#[test]
fn one_short_episode_runs_and_prints_the_summary() {
    let exe = Path::new(env!("CARGO_BIN_EXE_planner"));
    let plugin_dir = exe.parent().expect("the binary's folder");
    let knn = plugin_dir.join(format!(
        "{}oodtool_knn{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ));
    assert!(
        knn.exists(),
        "{} is missing: run `cargo build --workspace` before the tests",
        knn.display()
    );
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = Command::new(exe)
        .current_dir(&root)
        .args(["--episodes", "1", "--steps", "20", "--demos", "60"])
        .output()
        .expect("run the planner");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "exit {}\n{stdout}\n{stderr}",
        out.status
    );
    assert!(stdout.contains("filter: knn"), "{stdout}");
    assert!(stdout.contains("summary:"), "{stdout}");
    assert!(stdout.contains("  episode 0: "), "{stdout}");
    assert!(stdout.contains("rejected"), "{stdout}");
}

#[test]
fn the_table_writes_a_trace_per_configuration_and_says_where_trials_were_lost() {
    let exe = Path::new(env!("CARGO_BIN_EXE_planner"));
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let trace = tempfile::tempdir().unwrap();
    let out = Command::new(exe)
        .current_dir(&root)
        .args([
            "table",
            "--models",
            "models/dubins/vanilla",
            "--surrogates",
            "knn",
            "--trials",
            "6",
            "--demos",
            "20",
            "--lever",
            "h=3,set=bounds",
            "--trace",
        ])
        .arg(trace.path())
        .output()
        .expect("run the planner");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for row in [
        "unfiltered",
        "oracle ",
        "expert on top",
        "oracle K=16 sampled",
        "knn K=16 ",
        "knn K=16 h=3,set=bounds",
    ] {
        assert!(
            stdout.contains(&format!("vanilla      {row}")),
            "{row}: {stdout}"
        );
    }
    assert!(
        stdout.contains("where the failed trials were lost"),
        "{stdout}"
    );
    for stem in [
        "vanilla__oracle",
        "vanilla__knn_K_16",
        "vanilla__knn_K_16_h_3_set_bounds",
    ] {
        let csv = std::fs::read_to_string(trace.path().join(format!("{stem}.csv"))).unwrap();
        let mut lines = csv.lines();
        assert!(lines
            .next()
            .unwrap()
            .starts_with("trial_seed,step,x,y,theta,u_ref,rejected"));
        assert!(lines.count() >= 6, "{stem}: a step per line");
        let png = std::fs::read(trace.path().join(format!("{stem}.png"))).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
    // A bad lever is refused before anything runs.
    let out = Command::new(exe)
        .current_dir(&root)
        .args([
            "table",
            "--models",
            "models/dubins/vanilla",
            "--lever",
            "h=0",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("horizon"));
}

#[test]
fn the_table_runs_in_a_changed_world_and_refuses_a_bad_one() {
    let exe = Path::new(env!("CARGO_BIN_EXE_planner"));
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let table = |extra: &[&str]| {
        let out = Command::new(exe)
            .current_dir(&root)
            .args([
                "table",
                "--models",
                "models/dubins/vanilla",
                "--surrogates",
                "knn",
                "--trials",
                "6",
                "--demos",
                "20",
            ])
            .args(extra)
            .output()
            .expect("run the planner");
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{extra:?}: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        stdout
    };
    let paper = table(&[]);
    assert!(!paper.contains("changed world"), "{paper}");
    // The given defaults are the defaults (but for the measured latency,
    // `p50/p99`).
    let timeless = |s: &str| -> Vec<String> {
        s.split_whitespace()
            .filter(|t| {
                !t.split_once('/')
                    .is_some_and(|(a, b)| a.parse::<f64>().is_ok() && b.parse::<f64>().is_ok())
            })
            .map(str::to_owned)
            .collect()
    };
    assert_eq!(
        timeless(&table(&["--obstacle-radius", "0.4", "--speed", "1"])),
        timeless(&paper)
    );
    for extra in [&["--obstacle-radius", "0.55"][..], &["--speed", "1.3"]] {
        let changed = table(extra);
        assert!(changed.contains("changed world"), "{changed}");
        // The oracle, which knows the true world, still saves every trial.
        let oracle = changed
            .lines()
            .find(|l| l.starts_with("vanilla      oracle  "))
            .unwrap_or_else(|| panic!("{changed}"));
        assert!(oracle.contains(" 1.000 "), "{extra:?}: {oracle}");
    }
    for (extra, says) in [
        (["--speed", "4"], "speed 4"),
        (["--obstacle-radius", "0"], "obstacle radius 0"),
    ] {
        let out = Command::new(exe)
            .current_dir(&root)
            .args(["table", "--models", "models/dubins/vanilla"])
            .args(extra)
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{err}");
    }
}
