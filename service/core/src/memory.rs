//! The process's allocator policy for the large per-assessment buffers.
//!
//! Each hazard assessment allocates some 25 layers of `rows × cols` values (about 100 MB at
//! 1024²) and frees the previous assessment's. glibc's malloc serves blocks of that size
//! from fresh `mmap`s and unmaps them when freed, so every assessment page-faults its memory
//! in again (the kernel clearing each 4 KiB page): measured 15 % of the hazard layers' time
//! at 1024² (205 → 175 ms). [`keep_freed_memory`] tells malloc to serve such blocks from its
//! heap and to keep freed heap memory for reuse, so the process's memory settles at its peak
//! working set rather than rising and falling with each assessment; it also pads the top of
//! each heap so that a worker thread's arena keeps its sub-heaps ([`TOP_PAD_BYTES`]).
//! Binaries call it once, first thing; it is process-wide, so a library never calls it on its
//! own.

/// Blocks up to this size come from malloc's heap rather than their own mapping (glibc's
/// largest allowed threshold on 64-bit systems).
pub const HEAP_BLOCK_LIMIT_BYTES: usize = 32 << 20;

/// Free memory at the top of the heap kept rather than returned to the kernel.
pub const KEEP_FREE_BYTES: usize = 1 << 30;
/// malloc's top pad: what it asks the kernel for beyond each request (address space only until
/// touched). It is also what keeps a thread's arena from unmapping a whole sub-heap once the
/// sub-heap is free (glibc deletes such a heap whatever the trim threshold unless the pad
/// covers it; a sub-heap is at most 64 MiB). Without it the fusion thread's arena gave its
/// sub-heaps back after every fusion and page-faulted them in again in the next one (about
/// 5000 faults, 20 MB, a fusion at 512²).
pub const TOP_PAD_BYTES: usize = 64 << 20;

/// Applies the policy above (glibc on Linux; elsewhere it does nothing). Returns whether the
/// allocator took every setting.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        #[allow(unsafe_code)]
        // SAFETY: `mallopt` only changes three of malloc's tuning parameters; it takes plain
        // integers, touches no memory of ours, and is safe to call at any time.
        let ok = unsafe {
            libc::mallopt(
                libc::M_MMAP_THRESHOLD,
                HEAP_BLOCK_LIMIT_BYTES as libc::c_int,
            ) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, KEEP_FREE_BYTES as libc::c_int) == 1
                && libc::mallopt(libc::M_TOP_PAD, TOP_PAD_BYTES as libc::c_int) == 1
        };
        ok
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_the_settings() {
        assert!(super::keep_freed_memory());
    }
}
