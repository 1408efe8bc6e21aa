//! Caps on sizes that come from files, arguments and plugin configs. A size
//! someone else chose is checked before it becomes arithmetic or an
//! allocation: a product that overflows, or an allocation larger than the
//! machine's memory, is refused with a message naming what asked for it,
//! instead of an overflow panic or an allocation abort.

/// The most threads any config key or option may ask for. More threads
/// than this are never faster on one machine, and each costs a stack.
pub const MAX_THREADS: usize = 256;

/// The widest latent (Dz) a batch of transitions may have. DreamerV3's
/// largest latent is 4096 + 32 x 32 = 5120 wide; this leaves room above it
/// while keeping a plugin's Dz x Dz matrix (a covariance, a whitening) at
/// 2 GiB of f64 rather than whatever a corrupt file asks for.
pub const MAX_LATENT_WIDTH: usize = 16384;

/// The widest control (Du) a batch may have.
pub const MAX_CONTROL_WIDTH: usize = 1024;

/// Used when the machine's memory cannot be read (no `/proc/meminfo`).
pub const FALLBACK_MEMORY_BYTES: u64 = 16 << 30;

/// The machine's physical memory (`MemTotal`), or
/// [`FALLBACK_MEMORY_BYTES`] where it cannot be read.
pub fn memory_bytes() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find_map(|l| l.strip_prefix("MemTotal:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        })
        .map_or(FALLBACK_MEMORY_BYTES, |kb| kb.saturating_mul(1024))
}

/// The product of `factors`, or a message naming `what` when it overflows.
pub fn product(what: &str, factors: &[usize]) -> Result<usize, String> {
    factors
        .iter()
        .try_fold(1usize, |acc, &f| acc.checked_mul(f))
        .ok_or_else(|| {
            let parts: Vec<String> = factors.iter().map(usize::to_string).collect();
            format!("{what}: {} overflows", parts.join(" x "))
        })
}

/// Checks that `count` elements of `elem_bytes` each fit in memory: returns
/// the byte count, or a message naming `what`.
pub fn allocation(what: &str, count: usize, elem_bytes: usize) -> Result<usize, String> {
    let bytes = product(what, &[count, elem_bytes])?;
    let memory = memory_bytes();
    if bytes as u64 > memory {
        return Err(format!(
            "{what} needs {} of memory, more than this machine's {}",
            human(bytes as u64),
            human(memory)
        ));
    }
    Ok(bytes)
}

/// Refuses a thread count above [`MAX_THREADS`].
pub fn threads(what: &str, n: usize) -> Result<usize, String> {
    if n > MAX_THREADS {
        Err(format!("{what} = {n}: at most {MAX_THREADS} threads"))
    } else {
        Ok(n)
    }
}

fn human(bytes: u64) -> String {
    const G: f64 = (1u64 << 30) as f64;
    format!("{:.1} GiB", bytes as f64 / G)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overflow_and_oversized_allocations_are_refused_with_their_name() {
        assert_eq!(product("x", &[3, 4]), Ok(12));
        let e = product("--samples", &[usize::MAX, 2]).unwrap_err();
        assert!(e.contains("--samples") && e.contains("overflows"), "{e}");
        let e = allocation("the reference set", usize::MAX / 8, 8).unwrap_err();
        assert!(
            e.contains("the reference set") && e.contains("memory"),
            "{e}"
        );
        assert_eq!(allocation("a", 10, 4), Ok(40));
        assert!(threads("threads", MAX_THREADS + 1).is_err());
        assert_eq!(threads("threads", 8), Ok(8));
        assert!(memory_bytes() > 1 << 20);
    }
}
