//! Which bundles to report on and what they hold: labels given on the
//! command line, discovery at the places `models/dubins/regenerate.sh`
//! writes to, and the variant and seed of each.

use std::fs;
use std::path::{Path, PathBuf};

use oodtool::world_model::Manifest;

use super::error::{ReportError, Result};
use super::{COMMITTED_BUNDLES, SEED_BUNDLES};

/// One bundle to report on, under a label that names its files.
#[derive(Debug, Clone, PartialEq)]
pub struct BundleSpec {
    pub label: String,
    pub dir: PathBuf,
}

impl BundleSpec {
    /// `LABEL=DIR`, or `DIR` alone (labelled by its folder name).
    pub fn parse(text: &str) -> Result<BundleSpec> {
        let (label, dir) = match text.split_once('=') {
            Some((l, d)) => (l.to_owned(), PathBuf::from(d)),
            None => {
                let dir = PathBuf::from(text);
                let name = dir
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                (name, dir)
            }
        };
        check_label(&label)?;
        Ok(BundleSpec { label, dir })
    }
}

/// Labels become file names, so only a safe alphabet.
pub(super) fn check_label(label: &str) -> Result<()> {
    let ok = !label.is_empty()
        && !label.starts_with('.')
        && label
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c));
    if ok {
        Ok(())
    } else {
        Err(ReportError::Config(format!(
            "bundle label `{label}`: use letters, digits, `_`, `-` and `.` (it names the report's files)"
        )))
    }
}

/// Whether a bundle declares a recurrent encoder. The report's figures
/// embed single frames (the true response, the Jacobian maps), which only a
/// Markov encoder can; `models/dubins/README.md` has the recurrent models'
/// figures. An unreadable manifest is left to the report to name.
fn is_recurrent(dir: &Path) -> bool {
    Manifest::read(dir).is_ok_and(|m| m.is_recurrent())
}

/// The bundles at the standard places under `root`: every
/// `models/dubins/<name>/bundle.json` (seed 0; `vanilla` and `regularized`
/// first) and every `target/dubins/bundles/<name>/bundle.json`, except
/// those with a recurrent encoder.
pub fn discover_bundles(root: &Path) -> Vec<BundleSpec> {
    let mut found = Vec::new();
    for base in [COMMITTED_BUNDLES, SEED_BUNDLES] {
        let Ok(entries) = fs::read_dir(root.join(base)) else {
            continue;
        };
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("bundle.json").is_file() && !is_recurrent(p))
            .collect();
        dirs.sort_by_key(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            let rank = match name.as_deref() {
                Some("vanilla") => 0,
                Some("regularized") => 1,
                _ => 2,
            };
            (rank, name)
        });
        for dir in dirs {
            let label = dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            if check_label(&label).is_ok() {
                found.push(BundleSpec {
                    label,
                    dir: base_relative(root, &dir),
                });
            }
        }
    }
    found
}

/// `root/rest` as `rest` when `root` is `.`, so the report shows the paths
/// the way the user would type them.
fn base_relative(root: &Path, p: &Path) -> PathBuf {
    p.strip_prefix(root)
        .ok()
        .filter(|_| root == Path::new("."))
        .map_or_else(|| p.to_owned(), Path::to_owned)
}

/// The variant and seed a bundle holds: from the name `train.py` gives its
/// export (`dubins-<variant>-seed<S>`), else from a label
/// `<variant>_seed<S>`, else the label alone.
pub fn identity(manifest_name: &str, label: &str) -> (String, Option<i64>) {
    let from = |text: &str, sep: &str| -> Option<(String, i64)> {
        let (variant, seed) = text.rsplit_once(sep)?;
        Some((variant.to_owned(), seed.parse().ok()?))
    };
    if let Some((v, s)) = manifest_name
        .strip_prefix("dubins-")
        .and_then(|rest| from(rest, "-seed"))
    {
        return (v, Some(s));
    }
    match from(label, "_seed") {
        Some((v, s)) => (v, Some(s)),
        None => (label.to_owned(), None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundles_are_named_by_label_and_identified_by_their_export_name() {
        let b = BundleSpec::parse("vanilla_seed1=target/dubins/bundles/vanilla_seed1").unwrap();
        assert_eq!(b.label, "vanilla_seed1");
        assert_eq!(b.dir, PathBuf::from("target/dubins/bundles/vanilla_seed1"));
        assert_eq!(
            BundleSpec::parse("models/dubins/regularized")
                .unwrap()
                .label,
            "regularized"
        );
        assert!(BundleSpec::parse("a/b=c").is_err());
        assert!(BundleSpec::parse("=c").is_err());
        assert!(BundleSpec::parse("../x=c").unwrap_err().is_user_error());

        assert_eq!(
            identity("dubins-regularized-seed3", "whatever"),
            ("regularized".into(), Some(3))
        );
        assert_eq!(
            identity("dubins-reg-zu-seed0", "x"),
            ("reg-zu".into(), Some(0))
        );
        assert_eq!(identity("b", "vanilla_seed2"), ("vanilla".into(), Some(2)));
        assert_eq!(identity("b", "mine"), ("mine".into(), None));
    }

    #[test]
    fn discovery_finds_the_standard_places() {
        let d = tempfile::tempdir().unwrap();
        for p in [
            "models/dubins/regularized",
            "models/dubins/vanilla",
            "models/dubins/runs",
            "target/dubins/bundles/vanilla_seed1",
            "target/dubins/bundles/notabundle",
            "target/dubins/bundles/rssm_seed0",
        ] {
            fs::create_dir_all(d.path().join(p)).unwrap();
        }
        for p in [
            "models/dubins/regularized",
            "models/dubins/vanilla",
            "target/dubins/bundles/vanilla_seed1",
        ] {
            fs::write(d.path().join(p).join("bundle.json"), "{}").unwrap();
        }
        // A real recurrent manifest: the test fixture's.
        fs::copy(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/fixtures/rssm/bundle.json"),
            d.path()
                .join("target/dubins/bundles/rssm_seed0/bundle.json"),
        )
        .unwrap();
        let labels: Vec<String> = discover_bundles(d.path())
            .into_iter()
            .map(|b| b.label)
            .collect();
        assert_eq!(labels, ["vanilla", "regularized", "vanilla_seed1"]);
    }
}
