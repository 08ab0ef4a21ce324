//! Software prefetch of the data a tick is about to read.
//!
//! An event-driven tick starts after a sleep, when the other processes on the core have evicted
//! its data: the learner QP's few hundred bytes then cost a cache (and TLB) miss per line, which
//! is most of a cold evaluation. [`prefetch`] issues non-blocking prefetches for the lines of a
//! value, so a caller that prefetches at wake-up, before the receive, overlaps those misses with
//! the receive's own work instead of stalling on them in the solve.
//!
//! A hint only: it never faults, changes no value, and is a no-op on targets without it.

/// Cache line size assumed (x86-64 and most AArch64).
const LINE: usize = 64;

/// Prefetches every cache line of `value` into all cache levels.
#[inline]
pub fn prefetch<T: ?Sized>(value: &T) {
    let start = value as *const T as *const u8 as usize;
    let len = core::mem::size_of_val(value);
    if len == 0 {
        return;
    }
    let mut line = start & !(LINE - 1);
    while line < start + len {
        prefetch_line(line as *const u8);
        line += LINE;
    }
}

/// Prefetches the cache line that holds the first byte of `value`: for a large value of which
/// only a flag at its start is read (the tag of an `Option` of an array-heavy struct).
#[inline]
pub fn prefetch_first_line<T>(value: &T) {
    if core::mem::size_of::<T>() != 0 {
        prefetch_line(value as *const T as *const u8);
    }
}

#[inline(always)]
fn prefetch_line(p: *const u8) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: PREFETCHT0 is a hint; it does not dereference architecturally and never faults,
    // whatever the address. `p` points into a live reference anyway.
    unsafe {
        core::arch::x86_64::_mm_prefetch::<{ core::arch::x86_64::_MM_HINT_T0 }>(p as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

#[cfg(test)]
mod tests {
    use super::prefetch;
    use std::vec;

    #[test]
    fn prefetching_any_value_changes_nothing() {
        let big = vec![1.5f64; 10_000];
        prefetch(&big[..]);
        prefetch(&big[3..4]);
        prefetch(&());
        prefetch(&[0u8; 0][..]);
        super::prefetch_first_line(&big);
        super::prefetch_first_line(&());
        assert!(big.iter().all(|&x| x == 1.5));
    }
}
