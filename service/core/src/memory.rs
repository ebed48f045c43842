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

/// Set once [`keep_freed_memory`] has applied the policy.
static POLICY_APPLIED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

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
        POLICY_APPLIED.fetch_or(ok, std::sync::atomic::Ordering::Relaxed);
        ok
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

/// Touches `bytes` of the calling thread's malloc arena and frees them again, so that the
/// thread's first large allocations find their pages already mapped. Under
/// [`keep_freed_memory`]'s policy freed heap memory stays with its arena, so this moves the
/// page faults of a worker's first job (the kernel clearing each 4 KiB page, some 2-3 us each
/// on a virtual machine) to the worker's start: pinpointd's fusion worker does it before its
/// first fusion, which otherwise faulted ~75 MB in (19k faults) on the frame -> site path.
/// Without that policy it would cost the time and gain nothing (malloc returns the memory),
/// so it does nothing unless [`keep_freed_memory`] has applied it.
pub fn prefault_heap(bytes: usize) {
    if !POLICY_APPLIED.load(std::sync::atomic::Ordering::Relaxed) {
        return;
    }
    // Blocks below the mmap threshold, so that they come from the arena's heap.
    let block = (HEAP_BLOCK_LIMIT_BYTES / 2).max(1);
    let mut held: Vec<Vec<u8>> = Vec::with_capacity(bytes / block + 1);
    let mut left = bytes;
    while left > 0 {
        let n = left.min(block);
        held.push(std::hint::black_box(vec![1u8; n]));
        left -= n;
    }
    drop(std::hint::black_box(held));
}

/// Asks the CPU to bring the cache line holding `slice[index]` in ahead of its use (x86-64's
/// `prefetcht0`; nothing elsewhere, or when `index` is out of bounds). A hint only: it never
/// faults, changes no value, and a wrong guess costs one line of memory bandwidth. For loops
/// whose next address is known before the current step's work is done (the egress search's
/// next state), so that its cache miss overlaps that work.
#[inline(always)]
pub fn prefetch<T>(slice: &[T], index: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(item) = slice.get(index) {
        #[allow(unsafe_code)]
        // SAFETY: `_mm_prefetch` needs SSE, which every x86-64 CPU has (the target's baseline);
        // it is unsafe only as a `target_feature` function. It reads no value and cannot fault.
        unsafe {
            core::arch::x86_64::_mm_prefetch::<{ core::arch::x86_64::_MM_HINT_T0 }>(
                (item as *const T).cast(),
            );
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (slice, index);
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_the_settings() {
        assert!(super::keep_freed_memory());
    }

    /// Minor page faults of the calling thread so far (`/proc/thread-self/stat`, field 10).
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn own_minor_faults() -> u64 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap_or_default();
        let after_name = stat.rfind(')').map_or("", |i| &stat[i + 2..]);
        after_name
            .split(' ')
            .nth(7)
            .and_then(|f| f.parse().ok())
            .unwrap_or(0)
    }

    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn a_prefaulted_arena_serves_the_next_allocations_without_faults() {
        assert!(super::keep_freed_memory());
        // Two threads alive together, so that neither takes over the other's arena; each
        // counts its faults while it writes 256 MB (more than any other test keeps, so that
        // an arena handed down from an ended thread is not already faulted in either).
        const WORK: usize = 256 << 20;
        let barrier = std::sync::Arc::new(std::sync::Barrier::new(2));
        let faults_of_work = |prefault: usize| {
            let barrier = barrier.clone();
            std::thread::spawn(move || {
                super::prefault_heap(prefault);
                let before = own_minor_faults();
                let blocks: Vec<Vec<u8>> = (0..WORK >> 24)
                    .map(|i| std::hint::black_box(vec![i as u8 + 1; 1 << 24]))
                    .collect();
                let faults = own_minor_faults() - before;
                drop(std::hint::black_box(blocks));
                barrier.wait();
                faults
            })
        };
        let (cold, warm) = (faults_of_work(0), faults_of_work(WORK + (16 << 20)));
        let (cold, warm) = (cold.join().unwrap(), warm.join().unwrap());
        // 256 MB is 65536 pages of 4 KiB.
        assert!(cold > 30_000, "without prefaulting: {cold} faults");
        assert!(
            warm < cold / 10,
            "after prefaulting: {warm} faults (cold {cold})"
        );
    }
}
