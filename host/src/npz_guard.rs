//! A `.npy` entry's header is checked against the bytes the entry holds
//! before ndarray-npy reads it: ndarray-npy allocates (and zeroes) the
//! length the header declares before reading a byte of data, so a header
//! that declares 10^11 elements over 64 bytes of data would abort the
//! process on the allocation. An entry must hold at least the bytes its
//! shape and dtype need, and those must fit in memory.

use std::collections::HashMap;
use std::fs::File;
use std::io::Read;
use std::path::Path;

use oodtool_sdk::limits;

use crate::npz_stream::header;

/// Bytes of each entry read for its header.
const HEAD_BYTES: u64 = 4096;

/// The verdict on each entry's header, by key (the entry name without
/// `.npy`): `Err` for an entry that declares more than it holds, or that
/// cannot be read at all.
pub struct Sizes(HashMap<String, Result<(), String>>);

/// Checks one entry: the header at the start of `head` (the entry's first
/// bytes) against the `entry_size` bytes the entry holds.
fn check_entry(head: &[u8], entry_size: u64) -> Result<(), String> {
    if !head.starts_with(b"\x93NUMPY") {
        return Ok(()); // not an npy header: ndarray-npy says what is wrong
    }
    let (dict_len, start) = header::prefix(&mut &head[..])?;
    // ndarray-npy allocates the header length before it reads the header.
    if start + dict_len > entry_size {
        return Err(format!(
            "its header length ({dict_len} bytes) reaches past the entry's {entry_size} bytes (truncated or corrupt)"
        ));
    }
    if start + dict_len > head.len() as u64 {
        return Ok(()); // longer than the bytes read, but within the entry
    }
    let header = header::read(&mut &head[..])?;
    let shape = header
        .shape
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ");
    let Some(elem) = header::item_size(&header.descr) else {
        return Ok(()); // not a dtype ndarray-npy reads: it says so
    };
    let overflow = || format!("its header declares the shape ({shape}), whose size overflows");
    let needed = header
        .shape
        .iter()
        .try_fold(elem, |n, &d| n.checked_mul(d))
        .ok_or_else(overflow)?;
    let available = entry_size.saturating_sub(header.len);
    if needed > available {
        return Err(format!(
            "its header declares the shape ({shape}) of {}, {needed} bytes, but the entry holds {available} (truncated or corrupt)",
            header.descr
        ));
    }
    limits::allocation(
        &format!("the shape ({shape})"),
        usize::try_from(needed).unwrap_or(usize::MAX),
        1,
    )
    .map(|_| ())
}

impl Sizes {
    /// Reads every entry's header (the first 4 KiB of each), nothing more.
    pub fn read(path: &Path) -> Sizes {
        let mut out = HashMap::new();
        let Ok(file) = File::open(path) else {
            return Sizes(out);
        };
        let Ok(mut archive) = zip::ZipArchive::new(file) else {
            return Sizes(out);
        };
        for i in 0..archive.len() {
            let Ok(entry) = archive.by_index(i) else {
                continue;
            };
            let Some(key) = entry.name().strip_suffix(".npy").map(str::to_owned) else {
                continue;
            };
            let size = entry.size();
            let mut head = Vec::with_capacity(4096);
            let checked = match entry.take(HEAD_BYTES).read_to_end(&mut head) {
                Ok(_) => check_entry(&head, size),
                // A small entry is read whole, so its checksum is checked.
                Err(e) => Err(format!("the entry cannot be read: {e}")),
            };
            out.insert(key, checked);
        }
        Sizes(out)
    }

    /// The problem with `key`'s header, if it has one.
    pub fn check(&self, key: &str) -> Result<(), String> {
        self.0.get(key).cloned().unwrap_or(Ok(()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(shape: &str, descr: &str, data: usize) -> Vec<u8> {
        let text =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({shape}), }}\n");
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend((text.len() as u16).to_le_bytes());
        b.extend(text.as_bytes());
        b.extend(vec![0u8; data]);
        b
    }

    #[test]
    fn a_header_that_declares_more_than_the_entry_holds_is_refused() {
        let ok = npy("2, 4", "<f4", 32);
        assert_eq!(check_entry(&ok, ok.len() as u64), Ok(()));
        let lying = npy("100000000000, 4", "<f4", 64);
        let e = check_entry(&lying, lying.len() as u64).unwrap_err();
        assert!(
            e.contains("1600000000000 bytes") && e.contains("holds 64"),
            "{e}"
        );
        let overflow = npy("18446744073709551615, 4", "<f8", 0);
        assert!(check_entry(&overflow, overflow.len() as u64)
            .unwrap_err()
            .contains("overflows"));
        let scalar = npy("", "<i8", 8);
        assert_eq!(check_entry(&scalar, scalar.len() as u64), Ok(()));
        // A version-2 header length read over a version-1 header: 662 MB.
        let mut v2 = npy("2, 4", "<f4", 32);
        v2[6] = 2;
        assert!(check_entry(&v2, v2.len() as u64)
            .unwrap_err()
            .contains("header length"));
        // The same over an entry larger than the bytes read for its header.
        v2.extend(vec![0u8; 2 * HEAD_BYTES as usize]);
        assert!(check_entry(&v2[..HEAD_BYTES as usize], v2.len() as u64)
            .unwrap_err()
            .contains("reaches past"));
        // Unicode strings hold four bytes a character.
        let text = npy("3", "<U10", 40);
        assert!(check_entry(&text, text.len() as u64)
            .unwrap_err()
            .contains("120 bytes"));
    }
}
