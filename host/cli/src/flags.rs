//! The library names the field a caller set (`beta`, `allow_sampled_rows`);
//! on the command line the caller typed a flag. This table turns the
//! library's phrases into the CLI's when an error is printed, so that a C or
//! Python caller never reads a flag it did not type and the CLI's messages
//! still name the flag (and the `oodtool` command that helps).
//!
//! Each entry is a phrase of a library message and its CLI wording; `{}`
//! stands for the text between the phrase's two halves (a path), carried
//! over. Entries apply in order, each to its first match. The unit test
//! below checks that every phrase still occurs in the library's source, so
//! a reworded library message fails here rather than losing its flag.

const FLAGS: &[(&str, &str)] = &[
    // world_model/sampling.rs
    ("`samples`", "--samples"),
    // world_model/sensitivity.rs
    ("`beta` must", "--beta must"),
    ("`k` and `probes` must", "--k and --probes must"),
    ("`g` must be a finite margin", "--g must be a finite margin"),
    ("`tolerance` must", "--tolerance must"),
    ("`check_jvp` needs", "--check-jvp needs"),
    // perturb.rs
    (
        "`sizes` must be positive perturbation sizes",
        "--du takes positive perturbation sizes",
    ),
    // source.rs, through detector.rs's check_bundle
    ("`model`", "--model"),
    // split.rs
    ("`fractions`", "--fractions"),
    // fit.rs
    ("config pair `", "--config `"),
    (
        "(key `sample`, drawn by the encoder)",
        "(key `sample`, from `encode --samples`)",
    ),
    (
        "calibrate on encoded means (encoded without sampling)",
        "calibrate on encoded means (`oodtool encode` without --samples)",
    ),
    (
        "or set `allow_sampled_rows` to accept",
        "or pass --allow-sampled-rows to accept",
    ),
    (
        "`alphas` is empty: give at least one alpha",
        "give at least one --alpha",
    ),
    ("(split by episode)", "(`oodtool split --by episode`)"),
    // fit.rs and scoring.rs, through Threshold::infinite_error
    ("`allow_infinite_threshold`", "--allow-infinite-threshold"),
    // scoring.rs and eval.rs
    (
        "a calibrated detector; calibrate {} first",
        "a calibrated detector; run `oodtool calibrate --detector {}` first",
    ),
    ("`alpha` needs a calibrated", "--alpha needs a calibrated"),
    // eval.rs
    (
        "; or give the in-distribution and OOD transitions as two files",
        "; or pass --id and --ood",
    ),
    // fileio.rs
    ("set `force` to replace it", "pass --force to replace it"),
    // error.rs (Error::AlphaNotCalibrated)
    (
        "; calibrate it at alpha {} to add it",
        "; run `oodtool calibrate` with --alpha {} to add it",
    ),
    // filter/mod.rs
    (
        "is not calibrated; calibrate {} on held-out transitions first",
        "is not calibrated; run `oodtool calibrate --detector {} --data CAL.npz --alpha 0.1` first",
    ),
    (
        "fit it through the bundle {} so that it records its hash",
        "fit it with `oodtool fit --model {}`",
    ),
    // detector.rs
    (
        "the old config; calibrate {} again",
        "the old config; run `oodtool calibrate --detector {}` again",
    ),
    // discovery.rs (Error::PluginNotFound's hint)
    (
        "or add the folder holding it to the plugin search (`plugin_dirs`)",
        "or point --plugin-dir at the folder holding it",
    ),
];

/// `message` as the CLI prints it: the library's field names as flags.
pub fn cli_wording(message: &str) -> String {
    FLAGS.iter().fold(message.to_owned(), |m, (from, to)| {
        replace_first(&m, from, to)
    })
}

/// Replaces the first match of `from` in `text` with `to`; a `{}` in
/// `from` matches any text, which `to`'s `{}` carries over.
fn replace_first(text: &str, from: &str, to: &str) -> String {
    let Some((head, tail)) = from.split_once("{}") else {
        return text.replacen(from, to, 1);
    };
    let Some(start) = text.find(head) else {
        return text.to_owned();
    };
    let after = start + head.len();
    let Some(len) = text[after..].find(tail) else {
        return text.to_owned();
    };
    let middle = &text[after..after + len];
    format!(
        "{}{}{}",
        &text[..start],
        to.replacen("{}", middle, 1),
        &text[after + len + tail.len()..]
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The library's sources, string literals and all.
    fn library_source() -> String {
        fn walk(dir: &std::path::Path, out: &mut String) {
            for entry in std::fs::read_dir(dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    walk(&path, out);
                } else if path.extension().is_some_and(|e| e == "rs") {
                    out.push_str(&std::fs::read_to_string(&path).unwrap());
                }
            }
        }
        let mut out = String::new();
        walk(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../src"),
            &mut out,
        );
        out
    }

    #[test]
    fn every_library_phrase_still_occurs_in_the_library() {
        let source = library_source();
        for (from, _) in FLAGS {
            for half in from.split("{}") {
                assert!(
                    source.contains(half),
                    "`{half}` no longer occurs in host/src: update the table in host/cli/src/flags.rs"
                );
            }
        }
    }

    #[test]
    fn fields_become_flags_and_paths_carry_over() {
        assert_eq!(
            cli_wording("`beta` must lie in (0, 1], got 2"),
            "--beta must lie in (0, 1], got 2"
        );
        assert_eq!(
            cli_wording("`alpha` needs a calibrated detector; calibrate /tmp/a b/det first"),
            "--alpha needs a calibrated detector; run `oodtool calibrate --detector /tmp/a b/det` first"
        );
        assert_eq!(
            cli_wording("alpha 0.3 is not calibrated: this detector is calibrated at 0.1; calibrate it at alpha 0.3 to add it"),
            "alpha 0.3 is not calibrated: this detector is calibrated at 0.1; run `oodtool calibrate` with --alpha 0.3 to add it"
        );
        // The library's messages, as the CLI printed them before the
        // library named fields.
        let cases = [
            (
                "det/meta.json: the detector is not calibrated; calibrate det on held-out transitions first",
                "det/meta.json: the detector is not calibrated; run `oodtool calibrate --detector det --data CAL.npz --alpha 0.1` first",
            ),
            (
                "det records no world-model hash (it was fitted on latent files that record none), so nothing shows it belongs to m; \
                 fit it through the bundle m so that it records its hash, or set allow_unbound_detector",
                "det records no world-model hash (it was fitted on latent files that record none), so nothing shows it belongs to m; \
                 fit it with `oodtool fit --model m`, or set allow_unbound_detector",
            ),
            (
                "c.npz: the rows are 4 sampled successors of each transition (key `sample`, drawn by the encoder): \
                 draws of one transition are correlated, so their scores are not exchangeable with test transitions and \
                 the false-rejection bound would not hold; calibrate on encoded means (encoded without sampling) \
                 or on one draw per transition, or set `allow_sampled_rows` to accept that risk",
                "c.npz: the rows are 4 sampled successors of each transition (key `sample`, from `encode --samples`): \
                 draws of one transition are correlated, so their scores are not exchangeable with test transitions and \
                 the false-rejection bound would not hold; calibrate on encoded means (`oodtool encode` without --samples) \
                 or on one draw per transition, or pass --allow-sampled-rows to accept that risk",
            ),
            (
                "at alpha 0.01 the threshold is +inf: rank k = 10 exceeds the n = 9 calibration scores, so nothing would ever be rejected; \
                 calibrate on at least 99 transitions, or pass `allow_infinite_threshold` to accept a detector that cannot reject at this alpha",
                "at alpha 0.01 the threshold is +inf: rank k = 10 exceeds the n = 9 calibration scores, so nothing would ever be rejected; \
                 calibrate on at least 99 transitions, or pass --allow-infinite-threshold to accept a detector that cannot reject at this alpha",
            ),
            (
                "`samples` 100 (5 transitions x 100 successors): at most 1000",
                "--samples 100 (5 transitions x 100 successors): at most 1000",
            ),
            (
                "`k` and `probes` must be at least 1",
                "--k and --probes must be at least 1",
            ),
            (
                "d/meta.json: the plugin config was changed after calibration (config sha256 a, calibrated under b): \
                 the calibration scores belong to the old config; calibrate d again",
                "d/meta.json: the plugin config was changed after calibration (config sha256 a, calibrated under b): \
                 the calibration scores belong to the old config; run `oodtool calibrate --detector d` again",
            ),
            (
                "no usable plugin named `knn`\n  `knn` is a built-in surrogate: build it (cargo build -p oodtool-knn) or add the folder holding it to the plugin search (`plugin_dirs`)",
                "no usable plugin named `knn`\n  `knn` is a built-in surrogate: build it (cargo build -p oodtool-knn) or point --plugin-dir at the folder holding it",
            ),
            (
                "out exists and is not empty; set `force` to replace it",
                "out exists and is not empty; pass --force to replace it",
            ),
        ];
        for (library, cli) in cases {
            assert_eq!(cli_wording(library), cli);
        }
        let untouched = "plugin `knn`: config key `k` must be at least 1";
        assert_eq!(cli_wording(untouched), untouched);
    }
}
