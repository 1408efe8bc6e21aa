//! The score path of a fitted ensemble plugin on arbitrary rows, finite and not.

fn main() {
    let lib = oodtool_sdk::testing::in_process::<oodtool_ensemble::Ensemble>().expect("ensemble");
    oodtool_fuzz::fuzz_score(&lib, oodtool_fuzz::ENSEMBLE_CONFIG)
}
