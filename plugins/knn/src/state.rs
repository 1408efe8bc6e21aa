//! Saved state: the reference successors themselves; the index is rebuilt on
//! load (FAISS's k-means is seeded, so an IVF index comes back identical).

use oodtool_sdk::PluginError;

const MAGIC: &[u8; 8] = b"OODKNN01";

pub fn encode(dz: usize, reference: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(16 + reference.len() * 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(dz as u64).to_le_bytes());
    for v in reference {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

pub fn decode(bytes: &[u8]) -> Result<(usize, Vec<f32>), PluginError> {
    if bytes.len() < 16 || &bytes[..8] != MAGIC {
        return Err(PluginError::state("not a kNN state (bad magic)"));
    }
    let dz = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes")) as usize;
    let body = &bytes[16..];
    if dz == 0 || !body.len().is_multiple_of(4 * dz) {
        return Err(PluginError::state(format!(
            "kNN state is truncated: {} bytes do not hold whole rows of {dz} floats",
            body.len()
        )));
    }
    let reference = body
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect();
    Ok((dz, reference))
}
