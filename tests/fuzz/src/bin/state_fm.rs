//! The fm plugin's `load(state)` on arbitrary bytes, through the ABI in process.

fn main() {
    let lib = oodtool_sdk::testing::in_process::<oodtool_fm::FlowMatching>().expect("fm");
    oodtool_fuzz::fuzz_state(&lib, oodtool_fuzz::FM_CONFIG)
}
