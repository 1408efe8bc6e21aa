//! A plugin candidate is checked before the dynamic loader maps it. The
//! loader maps segments by the offsets their headers give; a truncated file
//! (a copy cut short, a download in progress) maps pages past its end, and
//! touching them kills the whole process with SIGBUS, even in runs that
//! never needed that plugin. So every header table, loadable segment and
//! section must lie inside the file, and the file must be a 64-bit ELF
//! shared object for this machine.

use std::io::Read;
use std::path::Path;

const EHDR: usize = 64;
const PHDR: usize = 56;
const SHDR: usize = 64;
const ET_DYN: u16 = 3;
const PT_LOAD: u32 = 1;
const SHT_NOBITS: u32 = 8;
/// Headers larger than this are not a plugin's.
const MAX_HEADERS: u64 = 1 << 24;

#[cfg(target_arch = "x86_64")]
const MACHINE: Option<u16> = Some(62);
#[cfg(target_arch = "aarch64")]
const MACHINE: Option<u16> = Some(183);
#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
const MACHINE: Option<u16> = None;

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"))
}
fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"))
}

/// `table` entries of `entry` bytes at `offset` lie inside `len` bytes.
fn table_fits(offset: u64, count: u64, entry: u64, len: u64) -> bool {
    count
        .checked_mul(entry)
        .and_then(|size| offset.checked_add(size))
        .is_some_and(|end| end <= len)
}

/// Why a file of `len` bytes is not a whole shared library; `None` when it
/// is. `read_at` reads `n` bytes at an offset (`None` past the end).
fn problem(len: u64, read_at: &mut dyn FnMut(u64, usize) -> Option<Vec<u8>>) -> Option<String> {
    let head = read_at(0, EHDR.min(len as usize)).unwrap_or_default();
    // What there is of the magic number must match; a short file that
    // starts right is a truncated one.
    if !b"\x7fELF".starts_with(&head[..head.len().min(4)]) {
        return Some("not a loadable shared library: not an ELF file".into());
    }
    let Some(h) = read_at(0, EHDR) else {
        return Some(format!(
            "{len} bytes: too short for an ELF header (truncated?)"
        ));
    };
    if h[4] != 2 || h[5] != 1 {
        return Some("not a 64-bit little-endian ELF file".into());
    }
    if u16_at(&h, 16) != ET_DYN {
        return Some("an ELF file, but not a shared library".into());
    }
    if let Some(m) = MACHINE {
        let found = u16_at(&h, 18);
        if found != m {
            return Some(format!(
                "built for another machine (ELF machine {found}, this one is {m})"
            ));
        }
    }
    let (phoff, phentsize, phnum) = (u64_at(&h, 32), u16_at(&h, 54), u16_at(&h, 56));
    let (shoff, shentsize, shnum) = (u64_at(&h, 40), u16_at(&h, 58), u16_at(&h, 60));
    if usize::from(phentsize) != PHDR || (shnum > 0 && usize::from(shentsize) != SHDR) {
        return Some("malformed ELF header (entry sizes)".into());
    }
    let truncated = |what: &str| {
        Some(format!(
            "truncated or corrupt: its {what} reaches past the end of the file ({len} bytes)"
        ))
    };
    if !table_fits(phoff, phnum.into(), PHDR as u64, len) {
        return truncated("program header table");
    }
    if shnum > 0 && !table_fits(shoff, shnum.into(), SHDR as u64, len) {
        return truncated("section header table");
    }
    if u64::from(phnum) * PHDR as u64 > MAX_HEADERS || u64::from(shnum) * SHDR as u64 > MAX_HEADERS
    {
        return Some("implausibly many ELF headers".into());
    }
    let Some(ph) = read_at(phoff, usize::from(phnum) * PHDR) else {
        return truncated("program header table");
    };
    for i in 0..usize::from(phnum) {
        let e = &ph[i * PHDR..(i + 1) * PHDR];
        if u32_at(e, 0) == PT_LOAD && !table_fits(u64_at(e, 8), 1, u64_at(e, 32), len) {
            return truncated(&format!("loadable segment {i}"));
        }
    }
    if shnum > 0 {
        let Some(sh) = read_at(shoff, usize::from(shnum) * SHDR) else {
            return truncated("section header table");
        };
        for i in 0..usize::from(shnum) {
            let e = &sh[i * SHDR..(i + 1) * SHDR];
            if u32_at(e, 4) != SHT_NOBITS && !table_fits(u64_at(e, 24), 1, u64_at(e, 32), len) {
                return truncated(&format!("section {i}"));
            }
        }
    }
    None
}

/// `Some(reason)` when the file at `path` cannot be mapped safely as a
/// shared library.
pub fn check(path: &Path) -> Option<String> {
    use std::io::{Seek, SeekFrom};
    let mut f = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) => return Some(format!("cannot read it: {e}")),
    };
    let len = match f.metadata() {
        Ok(m) => m.len(),
        Err(e) => return Some(format!("cannot read it: {e}")),
    };
    let mut read_at = |offset: u64, n: usize| -> Option<Vec<u8>> {
        let mut buf = vec![0u8; n];
        f.seek(SeekFrom::Start(offset)).ok()?;
        f.read_exact(&mut buf).ok()?;
        Some(buf)
    };
    problem(len, &mut read_at)
}

const SHT_DYNSYM: u32 = 11;
/// A dynamic string table larger than this is not a plugin's.
const MAX_DYNSTR: u64 = 1 << 26;

/// Whether the shared library at `path` names `symbol` in its dynamic
/// symbol table; `None` when the file cannot be read as a whole 64-bit ELF
/// (so that the reason is reported by [`check`] rather than the file
/// passed over). Discovery considers only files that name the plugin root
/// symbol: the Python extension or the C library beside the executable
/// are shared libraries, not plugins, and are not worth a line.
pub fn names_symbol(path: &Path, symbol: &str) -> Option<bool> {
    use std::io::{Seek, SeekFrom};
    let mut f = std::fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    let mut read_at = |offset: u64, n: usize| -> Option<Vec<u8>> {
        if !table_fits(offset, 1, n as u64, len) {
            return None;
        }
        let mut buf = vec![0u8; n];
        f.seek(SeekFrom::Start(offset)).ok()?;
        f.read_exact(&mut buf).ok()?;
        Some(buf)
    };
    if problem(len, &mut read_at).is_some() {
        return None;
    }
    let h = read_at(0, EHDR)?;
    let (shoff, shnum) = (u64_at(&h, 40), usize::from(u16_at(&h, 60)));
    let sh = read_at(shoff, shnum * SHDR)?;
    let section = |i: usize| sh.get(i * SHDR..(i + 1) * SHDR);
    let Some(dynsym) = (0..shnum).find(|&i| section(i).is_some_and(|e| u32_at(e, 4) == SHT_DYNSYM))
    else {
        return Some(false);
    };
    let link = u32_at(section(dynsym)?, 40) as usize;
    let strtab = section(link)?;
    let (offset, size) = (u64_at(strtab, 24), u64_at(strtab, 32));
    if size > MAX_DYNSTR {
        return None;
    }
    let names = read_at(offset, size as usize)?;
    Some(names.split(|&b| b == 0).any(|n| n == symbol.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_bytes(b: &[u8]) -> Option<String> {
        let mut read_at = |o: u64, n: usize| -> Option<Vec<u8>> {
            let o = usize::try_from(o).ok()?;
            b.get(o..o.checked_add(n)?).map(<[u8]>::to_vec)
        };
        problem(b.len() as u64, &mut read_at)
    }

    #[test]
    fn the_running_test_binary_is_whole_and_its_truncations_are_not() {
        // A position-independent executable is ET_DYN too, so the test
        // binary stands in for a shared library.
        let exe = std::fs::read(std::env::current_exe().unwrap()).unwrap();
        if u16_at(&exe, 16) != ET_DYN {
            return;
        }
        assert_eq!(check_bytes(&exe), None);
        for cut in [0, 10, 63, 200_000.min(exe.len() - 1), exe.len() - 1] {
            let p = check_bytes(&exe[..cut]);
            assert!(p.is_some(), "cut at {cut}");
        }
        assert!(
            check_bytes(b"not an elf file at all, not even close: 64 bytes of text here.")
                .is_some()
        );
    }
}
