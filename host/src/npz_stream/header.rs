//! The `.npy` header: `\x93NUMPY`, a version, a length, and a Python dict
//! literal with `descr`, `fortran_order` and `shape`.

use std::io::Read;

/// What an entry's header says about its array.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyHeader {
    /// The NumPy type descriptor, such as `<f4` or `|u1`.
    pub descr: String,
    pub fortran_order: bool,
    pub shape: Vec<u64>,
    /// Bytes from the magic to the first data byte.
    pub len: u64,
}

/// Bytes per element of a plain (non-structured) descriptor; `None` for
/// Python objects and for what is not a descriptor.
pub fn item_size(descr: &str) -> Option<u64> {
    let d = type_code(descr);
    let kind = d.chars().next()?;
    let after = &d[kind.len_utf8()..];
    let digits: String = after.chars().take_while(char::is_ascii_digit).collect();
    let rest = &after[digits.len()..];
    let n: u64 = digits.parse().ok()?;
    let unit_ok = rest.is_empty() || (matches!(kind, 'M' | 'm') && rest.starts_with('['));
    match kind {
        'b' | 'i' | 'u' | 'f' | 'c' | 'S' | 'a' | 'V' | 'M' | 'm' if unit_ok => Some(n),
        // NumPy's unicode strings hold UCS-4 code points.
        'U' if unit_ok => n.checked_mul(4),
        _ => None,
    }
}

/// The descriptor without its byte-order character: `f4` for `<f4` or `f4`.
pub fn type_code(descr: &str) -> &str {
    descr.trim_start_matches(['<', '>', '|', '='])
}

/// True when the descriptor's bytes are big-endian.
pub fn big_endian(descr: &str) -> bool {
    descr.starts_with('>')
}

/// The value text after `'key':` in the header dict.
fn value<'h>(dict: &'h str, key: &str) -> Option<&'h str> {
    let at = dict.find(&format!("'{key}'"))? + key.len() + 2;
    dict[at..]
        .trim_start()
        .strip_prefix(':')
        .map(str::trim_start)
}

fn parse_dict(dict: &str) -> Result<(String, bool, Vec<u64>), String> {
    let descr = value(dict, "descr").ok_or("its header has no `descr`")?;
    let descr = descr
        .strip_prefix('\'')
        .and_then(|d| d.find('\'').map(|end| d[..end].to_owned()))
        .ok_or(if descr.starts_with('[') {
            "its dtype is structured (a record type), which oodtool does not read"
        } else {
            "its header's `descr` is not a dtype oodtool reads"
        })?;
    let fortran = value(dict, "fortran_order").ok_or("its header has no `fortran_order`")?;
    let fortran_order = if fortran.starts_with("True") {
        true
    } else if fortran.starts_with("False") {
        false
    } else {
        return Err("its header's `fortran_order` is neither True nor False".into());
    };
    let shape = value(dict, "shape")
        .and_then(|s| s.strip_prefix('('))
        .and_then(|s| s.find(')').map(|end| &s[..end]))
        .ok_or("its header has no `shape` tuple")?;
    let shape = shape
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .map(|d| {
            d.parse::<u64>().map_err(|_| {
                format!("its header declares the shape ({shape}), which is not a shape")
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((descr, fortran_order, shape))
}

/// The header's dict length and where the dict starts, from the magic,
/// version and length that open an entry.
pub fn prefix(r: &mut impl Read) -> Result<(u64, u64), String> {
    let cut = |e: std::io::Error| format!("its .npy header cannot be read ({e})");
    let mut head = [0u8; 8];
    r.read_exact(&mut head).map_err(cut)?;
    if &head[..6] != b"\x93NUMPY" {
        return Err("it is not a .npy array (no NUMPY magic)".into());
    }
    match head[6] {
        1 => {
            let mut l = [0u8; 2];
            r.read_exact(&mut l).map_err(cut)?;
            Ok((u64::from(u16::from_le_bytes(l)), 10))
        }
        2 | 3 => {
            let mut l = [0u8; 4];
            r.read_exact(&mut l).map_err(cut)?;
            Ok((u64::from(u32::from_le_bytes(l)), 12))
        }
        v => Err(format!(
            "its .npy format version {v} is not one NumPy writes"
        )),
    }
}

/// Reads the header from the start of an entry.
pub fn read(r: &mut impl Read) -> Result<NpyHeader, String> {
    let cut = |e: std::io::Error| format!("its .npy header cannot be read ({e})");
    let (dict_len, start) = prefix(r)?;
    if dict_len > 1 << 20 {
        return Err(format!("its header claims {dict_len} bytes (corrupt)"));
    }
    let mut dict = vec![0u8; dict_len as usize];
    r.read_exact(&mut dict).map_err(cut)?;
    let dict = String::from_utf8(dict).map_err(|_| "its header is not text".to_owned())?;
    let (descr, fortran_order, shape) = parse_dict(&dict)?;
    Ok(NpyHeader {
        descr,
        fortran_order,
        shape,
        len: start + dict_len,
    })
}

/// A header as NumPy writes it: version 1.0 (2.0 for a dict over 64 KiB),
/// padded with spaces so that the data starts at a multiple of 64 bytes.
pub fn encode(descr: &str, shape: &[u64]) -> Vec<u8> {
    let dims = match shape {
        [one] => format!("{one},"),
        _ => shape
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", "),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({dims}), }}");
    let start = if dict.len() + 11 <= usize::from(u16::MAX) {
        10
    } else {
        12
    };
    let total = (start + dict.len() + 1).div_ceil(64) * 64;
    dict.extend(std::iter::repeat_n(' ', total - start - dict.len() - 1));
    dict.push('\n');
    let mut out = b"\x93NUMPY".to_vec();
    if start == 10 {
        out.extend([1, 0]);
        out.extend((dict.len() as u16).to_le_bytes());
    } else {
        out.extend([2, 0]);
        out.extend((dict.len() as u32).to_le_bytes());
    }
    out.extend(dict.as_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn item_sizes_follow_numpy() {
        assert_eq!(item_size("<f4"), Some(4));
        assert_eq!(item_size("|u1"), Some(1));
        assert_eq!(item_size("|b1"), Some(1));
        assert_eq!(item_size("<U10"), Some(40));
        assert_eq!(item_size("|S7"), Some(7));
        assert_eq!(item_size("<M8[ns]"), Some(8));
        assert_eq!(item_size("|O"), None);
        assert_eq!(item_size("<f4x"), None);
        assert_eq!(item_size("f4"), Some(4));
        assert_eq!(item_size("é4"), None);
    }

    #[test]
    fn a_written_header_reads_back_and_aligns_the_data() {
        for shape in [vec![], vec![7], vec![3, 32, 32, 3], vec![u64::MAX / 8, 2]] {
            let bytes = encode("<f4", &shape);
            assert_eq!(bytes.len() % 64, 0);
            let h = read(&mut bytes.as_slice()).unwrap();
            assert_eq!((h.descr.as_str(), h.fortran_order), ("<f4", false));
            assert_eq!(h.shape, shape);
            assert_eq!(h.len, bytes.len() as u64);
        }
    }

    #[test]
    fn bad_headers_say_what_is_wrong() {
        let err = |b: &[u8]| read(&mut &b[..]).unwrap_err();
        assert!(err(b"PK\x03\x04xxxxxxxx").contains("no NUMPY magic"));
        assert!(err(b"\x93NUMPY\x09\x00\x00\x00").contains("version 9"));
        assert!(err(b"\x93NUMPY\x01\x00\x40\x00{'des").contains("cannot be read"));
        let dict = b"{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (2,), }";
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend((dict.len() as u16).to_le_bytes());
        b.extend(dict);
        assert!(err(&b).contains("structured"));
    }
}
