//! The score path of a fitted fm plugin on arbitrary rows, finite and not.

fn main() {
    let lib = oodtool_sdk::testing::in_process::<oodtool_fm::FlowMatching>().expect("fm");
    oodtool_fuzz::fuzz_score(&lib, oodtool_fuzz::FM_CONFIG)
}
