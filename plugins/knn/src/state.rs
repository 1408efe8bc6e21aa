//! Saved state: the reference successors themselves and, for an IVF index,
//! its trained centroids, so that loading assigns the references to them
//! instead of running k-means again (37 s of a 38 s load at 1M references
//! and 4096 cells). The flat index is rebuilt from the references.
//!
//! `OODKNN02`: magic, Dz (u64 LE), centroid count (u64 LE, 0 for flat),
//! the centroids, then the references, all f32 LE rows of Dz.
//! `OODKNN01` (no centroid count or centroids) still loads; its IVF index is
//! retrained, and FAISS's seeded k-means gives the same one.

use oodtool_sdk::PluginError;

const MAGIC_V1: &[u8; 8] = b"OODKNN01";
const MAGIC: &[u8; 8] = b"OODKNN02";

#[derive(Debug)]
pub struct State {
    pub dz: usize,
    pub centroids: Option<Vec<f32>>,
    pub reference: Vec<f32>,
}

pub fn encode(dz: usize, centroids: Option<&[f32]>, reference: &[f32]) -> Vec<u8> {
    let c = centroids.unwrap_or(&[]);
    let mut out = Vec::with_capacity(24 + (c.len() + reference.len()) * 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(dz as u64).to_le_bytes());
    out.extend_from_slice(&((c.len() / dz.max(1)) as u64).to_le_bytes());
    for v in c.iter().chain(reference) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn u64_at(bytes: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"))
}

fn floats(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect()
}

pub fn decode(bytes: &[u8]) -> Result<State, PluginError> {
    let (header, count) = match bytes.get(..8) {
        Some(m) if m == MAGIC_V1 && bytes.len() >= 16 => (16, 0u64),
        Some(m) if m == MAGIC && bytes.len() >= 24 => (24, u64_at(bytes, 16)),
        _ => return Err(PluginError::state("not a kNN state (bad magic)")),
    };
    let dz = u64_at(bytes, 8);
    let body = &bytes[header..];
    let row = dz
        .checked_mul(4)
        .filter(|&r| dz > 0 && r <= body.len() as u64);
    let centroid_bytes = row
        .and_then(|r| r.checked_mul(count))
        .filter(|&c| c <= body.len() as u64);
    let (Some(row), Some(centroid_bytes)) = (row, centroid_bytes) else {
        return Err(PluginError::state(format!(
            "kNN state is truncated: {} bytes do not hold {count} centroids of {dz} floats",
            body.len()
        )));
    };
    let (centroids, reference) = body.split_at(centroid_bytes as usize);
    if !(reference.len() as u64).is_multiple_of(row) {
        return Err(PluginError::state(format!(
            "kNN state is truncated: {} bytes do not hold whole rows of {dz} floats",
            reference.len()
        )));
    }
    Ok(State {
        dz: dz as usize,
        centroids: (count > 0).then(|| floats(centroids)),
        reference: floats(reference),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_versions_read_and_sizes_are_checked() {
        let refs = [1.0f32, 2.0, 3.0, 4.0];
        let s = decode(&encode(2, Some(&[9.0, 8.0]), &refs)).unwrap();
        assert_eq!(
            (s.dz, s.centroids, s.reference),
            (2, Some(vec![9.0, 8.0]), refs.to_vec())
        );
        let s = decode(&encode(2, None, &refs)).unwrap();
        assert_eq!((s.dz, s.centroids), (2, None));
        let mut v1 = MAGIC_V1.to_vec();
        v1.extend_from_slice(&2u64.to_le_bytes());
        refs.iter()
            .for_each(|v| v1.extend_from_slice(&v.to_le_bytes()));
        let s = decode(&v1).unwrap();
        assert_eq!((s.dz, s.centroids, s.reference), (2, None, refs.to_vec()));
        let mut huge = encode(2, Some(&[9.0, 8.0]), &refs);
        huge[16..24].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(decode(&huge).unwrap_err().message.contains("truncated"));
        let mut wide = encode(2, None, &refs);
        wide[8..16].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
        assert!(decode(&wide).is_err());
        assert!(decode(&encode(2, None, &refs)[..27]).is_err());
    }
}
