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
