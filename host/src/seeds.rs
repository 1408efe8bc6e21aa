//! Seeds of independent streams: the candidates of state i of a call, the
//! monitor's tie-breaking uniform of step t, a simulated stream. Each
//! depends on (seed, index) alone, never on shared generator state.

/// SplitMix64's finalizer: nearby (seed, index) pairs give unrelated streams.
fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// The seed of stream `index` (a state of a call, a step, a simulated
/// stream) under `seed`.
pub fn stream_seed(seed: u64, index: usize) -> u64 {
    mix(seed ^ mix(index as u64))
}
