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

/// The verdict on each entry's header, by key (the entry name without
/// `.npy`): `Err` for an entry that declares more than it holds, or that
/// cannot be read at all.
pub struct Sizes(HashMap<String, Result<(), String>>);

/// Bytes per element of a NumPy type descriptor such as `<f4` or `|u1`.
fn element_bytes(descr: &str) -> Option<u64> {
    let d = descr.trim_matches(|c| c == '<' || c == '>' || c == '|' || c == '=');
    d.get(1..)?.parse().ok()
}

/// The value text of `'key': ...` in a NumPy header dict.
fn field<'h>(header: &'h str, key: &str) -> Option<&'h str> {
    let at = header.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
    if let Some(tuple) = rest.strip_prefix('(') {
        return tuple.find(')').map(|end| &tuple[..end]);
    }
    let quoted = rest.strip_prefix('\'')?;
    quoted.find('\'').map(|end| &quoted[..end])
}

/// Checks one entry: its header's shape and dtype against `available`
/// bytes of data after the header.
fn check_entry(head: &[u8], entry_size: u64) -> Result<(), String> {
    if head.len() < 10 || &head[..6] != b"\x93NUMPY" {
        return Ok(()); // not an npy header: ndarray-npy says what is wrong
    }
    let (header_len, start) = match head[6] {
        1 => (u64::from(u16::from_le_bytes([head[8], head[9]])), 10u64),
        _ if head.len() >= 12 => (
            u64::from(u32::from_le_bytes([head[8], head[9], head[10], head[11]])),
            12u64,
        ),
        _ => return Ok(()),
    };
    // ndarray-npy allocates the header length before it reads the header.
    if start + header_len > entry_size {
        return Err(format!(
            "its header length ({header_len} bytes) reaches past the entry's {entry_size} bytes (truncated or corrupt)"
        ));
    }
    let end = (start + header_len).min(head.len() as u64) as usize;
    let Ok(header) = std::str::from_utf8(&head[start as usize..end]) else {
        return Ok(());
    };
    let (Some(shape), Some(descr)) = (field(header, "shape"), field(header, "descr")) else {
        return Ok(());
    };
    let Some(elem) = element_bytes(descr) else {
        return Ok(());
    };
    let mut count: u64 = 1;
    for dim in shape.split(',').map(str::trim).filter(|d| !d.is_empty()) {
        let d: u64 = dim.parse().map_err(|_| {
            format!("its header declares the shape ({shape}), which is not a shape")
        })?;
        count = count.checked_mul(d).ok_or_else(|| {
            format!("its header declares the shape ({shape}), whose size overflows")
        })?;
    }
    let needed = count
        .checked_mul(elem)
        .ok_or_else(|| format!("its header declares the shape ({shape}), whose size overflows"))?;
    let available = entry_size.saturating_sub(start + header_len);
    if needed > available {
        return Err(format!(
            "its header declares the shape ({shape}) of {descr}, {needed} bytes, but the entry holds {available} (truncated or corrupt)"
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
            let checked = match entry.take(4096).read_to_end(&mut head) {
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
        assert_eq!(element_bytes("|u1"), Some(1));
        assert_eq!(element_bytes("<f8"), Some(8));
    }
}
