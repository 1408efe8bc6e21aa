//! The ensemble plugin's `load(state)` on arbitrary bytes, through the ABI in process.

fn main() {
    let lib = oodtool_sdk::testing::in_process::<oodtool_ensemble::Ensemble>().expect("ensemble");
    oodtool_fuzz::fuzz_state(&lib, oodtool_fuzz::ENSEMBLE_CONFIG)
}
