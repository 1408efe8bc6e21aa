//! Row fingerprints: a 64-bit hash (XXH3) of each transition's z, u and
//! z_pred values. A fitted detector keeps its training rows' fingerprints
//! (`train_rows.bin`: sorted, distinct, little-endian u64), so that
//! calibration data sharing rows with the training data is found without
//! the training file. Two different rows share a fingerprint with
//! probability about 2^-64 per pair; a collision can only refuse data, never
//! accept it.

use std::path::Path;

use oodtool_sdk::Transitions;
use xxhash_rust::xxh3::Xxh3;

use crate::{Error, Result};

/// The file beside `detector.json`.
pub const FILE: &str = "train_rows.bin";

fn fingerprint(t: &Transitions<'_>, i: usize, bytes: &mut Vec<u8>) -> u64 {
    bytes.clear();
    for v in t.z_row(i).iter().chain(t.u_row(i)).chain(t.z_pred_row(i)) {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let mut h = Xxh3::new();
    h.update(bytes);
    h.digest()
}

/// Every row's fingerprint, sorted and distinct.
pub fn fingerprints(t: &Transitions<'_>) -> Vec<u64> {
    let mut bytes = Vec::new();
    let mut out: Vec<u64> = (0..t.len())
        .map(|i| fingerprint(t, i, &mut bytes))
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// The rows of `t` whose fingerprint is in `known` (sorted).
pub fn shared_rows(known: &[u64], t: &Transitions<'_>) -> Vec<usize> {
    let mut bytes = Vec::new();
    (0..t.len())
        .filter(|&i| known.binary_search(&fingerprint(t, i, &mut bytes)).is_ok())
        .collect()
}

pub fn to_bytes(fingerprints: &[u64]) -> Vec<u8> {
    fingerprints.iter().flat_map(|f| f.to_le_bytes()).collect()
}

/// Reads fingerprints written by [`to_bytes`], refusing a file that is not
/// a whole number of sorted fingerprints.
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Vec<u64>> {
    if !bytes.len().is_multiple_of(8) {
        return Err(Error::input(
            path,
            format!(
                "{} bytes is not a whole number of 8-byte row fingerprints",
                bytes.len()
            ),
        ));
    }
    let out: Vec<u64> = bytes
        .chunks_exact(8)
        .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    if out.windows(2).any(|w| w[0] >= w[1]) {
        return Err(Error::input(path, "the row fingerprints are not sorted"));
    }
    Ok(out)
}

/// The refusal for calibration data that holds training rows.
pub fn shared_error(path: Option<&Path>, shared: &[usize], n: usize) -> Error {
    let problem = format!(
        "{} of {n} calibration transitions are also training transitions (identical z, u and z_pred; the first is row {}): \
         a calibration point that is also a reference point scores low, so the threshold comes out biased low and rejects more than alpha; \
         calibrate on episodes held out of training (split by episode)",
        shared.len(),
        shared[0]
    );
    match path {
        Some(p) => Error::input(p, problem),
        None => Error::Usage(problem),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_rows_are_found_and_others_are_not() {
        let z: Vec<f32> = (0..8).map(|v| v as f32).collect();
        let u = [0.5f32, -0.5, 0.25, 1.0];
        let train = Transitions::new(4, 2, 1, &z, &u, &z).unwrap();
        let known = fingerprints(&train);
        assert_eq!(known.len(), 4);
        let z2 = [4.0f32, 5.0, 9.0, 9.0];
        let u2 = [0.25f32, 0.25];
        let cal = Transitions::new(2, 2, 1, &z2, &u2, &z2).unwrap();
        assert_eq!(shared_rows(&known, &cal), vec![0]);
        let path = Path::new("rows.bin");
        assert_eq!(from_bytes(&to_bytes(&known), path).unwrap(), known);
        assert!(from_bytes(&[1, 2, 3], path).is_err());
        let mut unsorted = known.clone();
        unsorted.reverse();
        assert!(from_bytes(&to_bytes(&unsorted), path).is_err());
    }
}
