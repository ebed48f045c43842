//! Work split over threads: the few patterns the hot kernels share.
//!
//! Every split here is fixed by the input and the thread count alone (never by timing), and
//! each piece writes only its own output, so results are deterministic. The pieces are tasks of
//! the rayon thread pool the caller runs in ([`Pool::run`]); outside one they run one after the
//! other on the caller's thread. There is no hidden global pool: the binary decides which
//! threads compute, at what priority, and whose malloc arena the buffers come from. Handing a
//! task over costs about 2 µs; starting a scoped thread for it, as this module did before,
//! cost 90-110 µs on the 2-core VM, which ruled out splitting anything shorter than a few
//! milliseconds (a multigrid cycle's passes are 0.1-1 ms each). A panic in any piece is
//! resumed on the caller.

/// `a` and `b`: on two threads when `parallel`, the caller runs in a [`Pool`] and the pool has
/// a thread free (`a` here, `b` taken by the other), else one after the other.
pub(crate) fn join<A: Send, B: Send>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if parallel && in_pool() {
        rayon::join(a, b)
    } else {
        let a = a();
        (a, b())
    }
}

/// `work` on each of `items`, the results in the order of `items`: as tasks of the [`Pool`]
/// the caller runs in, else one after the other.
pub(crate) fn on_threads<I: Send, T: Send>(
    items: Vec<I>,
    work: impl Fn(I) -> T + Sync + Send,
) -> Vec<T> {
    use rayon::iter::{IndexedParallelIterator, IntoParallelIterator, ParallelIterator};
    if in_pool() {
        items.into_par_iter().with_max_len(1).map(work).collect()
    } else {
        items.into_iter().map(work).collect()
    }
}

/// Whether the calling thread is one of a [`Pool`]'s.
fn in_pool() -> bool {
    rayon::current_thread_index().is_some()
}

/// Threads for the kernels' splits, kept between calls.
#[derive(Debug)]
pub struct Pool {
    pool: rayon::ThreadPool,
}

impl Pool {
    /// `threads` threads (at least 1) named `name-0`, `name-1`, ..., each running `on_start`
    /// first (to set its priority, say).
    pub fn new(
        threads: usize,
        name: &str,
        on_start: impl Fn() + Send + Sync + 'static,
    ) -> std::io::Result<Pool> {
        let name = name.to_owned();
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .thread_name(move |i| format!("{name}-{i}"))
            .start_handler(move |_| on_start())
            .build()
            .map(|pool| Pool { pool })
            .map_err(|e| std::io::Error::other(e.to_string()))
    }

    /// Runs `work` on one of the pool's threads, its splits on the others; the caller waits.
    pub fn run<R: Send>(&self, work: impl FnOnce() -> R + Send) -> R {
        self.pool.install(work)
    }

    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }
}

/// `rows` cut into at most `threads` contiguous bands of nearly equal height (none empty).
pub(crate) fn row_bands(
    rows: std::ops::Range<usize>,
    threads: usize,
) -> Vec<std::ops::Range<usize>> {
    let (start, len) = (rows.start, rows.len());
    let k = threads.clamp(1, len.max(1));
    (0..k)
        .map(|i| start + len * i / k..start + len * (i + 1) / k)
        .filter(|r| !r.is_empty())
        .collect()
}

/// Splits `values` (rows of `cols`) into the rows of each of `bands` (ascending, disjoint).
pub(crate) fn split_rows<'a, T>(
    mut values: &'a mut [T],
    cols: usize,
    bands: &[std::ops::Range<usize>],
) -> Vec<&'a mut [T]> {
    let mut taken = 0;
    let mut out = Vec::with_capacity(bands.len());
    for band in bands {
        let skip = std::mem::take(&mut values);
        let (_, rest) =
            skip.split_at_mut((band.start * cols).saturating_sub(taken).min(skip.len()));
        let (mine, rest) = rest.split_at_mut((band.len() * cols).min(rest.len()));
        out.push(mine);
        values = rest;
        taken = band.end * cols;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn join_runs_both_sides_in_either_mode() {
        let pool = Pool::new(2, "test-pool", || {}).unwrap_or_else(|e| panic!("{e}"));
        for parallel in [false, true] {
            let both = || join(parallel, || (0..1000u64).sum::<u64>(), || "here");
            assert_eq!(both(), (499_500, "here"), "parallel: {parallel}");
            assert_eq!(pool.run(both), (499_500, "here"), "parallel: {parallel}");
        }
        // Outside a pool, both sides run here.
        let here = std::thread::current().id();
        let (a, b) = join(
            true,
            || std::thread::current().id(),
            || std::thread::current().id(),
        );
        assert_eq!((a, b), (here, here));
    }

    #[test]
    fn a_pool_of_two_runs_both_sides_at_once() {
        let pool = Pool::new(2, "test-pool", || {}).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(pool.threads(), 2);
        // `a` waits for a message that only `b` sends: it arrives only if `b` runs beside it.
        let (tx, rx) = std::sync::mpsc::channel();
        let (got, name) = pool.run(|| {
            join(
                true,
                move || rx.recv_timeout(std::time::Duration::from_secs(10)).ok(),
                move || tx.send(7).is_ok(),
            )
        });
        assert_eq!((got, name), (Some(7), true));
        let named = pool.run(|| std::thread::current().name().map(str::to_owned));
        assert!(named.is_some_and(|n| n.starts_with("test-pool-")));
    }

    #[test]
    fn on_threads_keeps_the_order_of_the_items() {
        let pool = Pool::new(2, "test-pool", || {}).unwrap_or_else(|e| panic!("{e}"));
        let squares = (0..20u64).map(|i| i * i).collect::<Vec<_>>();
        let run = || on_threads((0..20u64).collect(), |i| i * i);
        assert_eq!(run(), squares);
        assert_eq!(pool.run(run), squares);
    }

    #[test]
    #[should_panic(expected = "from b")]
    fn a_panic_on_the_other_thread_is_resumed_here() {
        let fails = |value: u32| -> u32 {
            assert!(value == 0, "from b");
            value
        };
        let pool = Pool::new(2, "test-pool", || {}).unwrap_or_else(|e| panic!("{e}"));
        let _ = pool.run(|| join(true, || 1, || fails(1)));
    }

    #[test]
    fn bands_cover_the_rows_without_empty_ones() {
        assert_eq!(row_bands(8..33, 3), vec![8..16, 16..24, 24..33]);
        assert_eq!(row_bands(8..10, 5), vec![8..9, 9..10]);
    }
}
