//! The process's allocator: mimalloc, with its memory backed by transparent huge pages.
//!
//! Why: every robust round allocates and frees per-view buffers of megabytes. glibc's malloc maps and unmaps
//! such blocks each time, so every 4 KiB page is faulted in again on its first write; on the 2-core VM of
//! BENCHMARKS.md page faults were a fifth of the CPU time of a paper-size run. mimalloc keeps freed memory
//! for reuse (a second, its default purge delay, longer than a round), and huge pages make one fault per
//! 2 MiB instead of 512. Measured in BENCHMARKS.md ("The allocator"). The only unsafe code of the project.
#![allow(unsafe_code)]

use libmimalloc_sys as mi;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Sets the allocator's options; call first thing in `main` (memory taken before stays as it was).
pub fn configure() {
    // SAFETY: `mi_option_set` stores an integer in mimalloc's option table, which it reads atomically; it has
    // no preconditions and may be called at any time, from any thread.
    unsafe { mi::mi_option_set(mi::mi_option_large_os_pages, 1) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huge_pages_are_allowed_and_the_allocator_serves_after_the_change() {
        configure();
        // SAFETY: `mi_option_get` reads an integer from mimalloc's option table; no preconditions.
        assert_eq!(
            unsafe { mi::mi_option_get(mi::mi_option_large_os_pages) },
            1
        );
        let mut v = vec![1u8; 8 << 20];
        v[(8 << 20) - 1] = 2;
        assert_eq!(
            v.iter().map(|&b| usize::from(b)).sum::<usize>(),
            (8 << 20) + 1
        );
        drop(v);
        let w: Vec<u64> = (0..1_000_000).collect();
        assert_eq!(w[999_999], 999_999);
    }
}
