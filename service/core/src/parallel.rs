//! Work split over threads: the few patterns the hot kernels share.
//!
//! Every split here is fixed by the input and the thread count alone (never by timing), and
//! each piece writes only its own output, so results are deterministic. Threads are scoped:
//! they end before the call returns. A panic on any is resumed on the caller.

use std::sync::Mutex;

/// `a` and `b`, on two threads when `parallel` (`a` on a scoped thread of its own, `b` here),
/// else one after the other. Where no thread can be started, `a` runs here too.
pub(crate) fn join<A: Send, B>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B,
) -> (A, B) {
    if !parallel {
        let a = a();
        return (a, b());
    }
    // The thread takes `a` from here once it runs, so that a failed start leaves it.
    let slot = Mutex::new(Some(a));
    let take = || slot.lock().ok().and_then(|mut a| a.take());
    std::thread::scope(|scope| {
        let spawned = std::thread::Builder::new().spawn_scoped(scope, || take().map(|a| a()));
        let b = b();
        let a = match spawned.map(|handle| handle.join()) {
            Ok(Ok(Some(a))) => a,
            Ok(Err(panic)) => std::panic::resume_unwind(panic),
            // Not started (or started without it): run it here.
            Ok(Ok(None)) | Err(_) => match take() {
                Some(a) => a(),
                None => unreachable!("join: `a` was neither run nor left"),
            },
        };
        (a, b)
    })
}

/// `work` on each of `items`: the first on the calling thread, the others on scoped threads
/// of their own; the results in the order of `items`. A panic in any is resumed here.
pub(crate) fn on_threads<I: Send, T: Send>(items: Vec<I>, work: impl Fn(I) -> T + Sync) -> Vec<T> {
    let work = &work;
    std::thread::scope(|scope| {
        let mut items = items.into_iter();
        let here = items.next();
        let others: Vec<_> = items.map(|item| scope.spawn(move || work(item))).collect();
        let mut results: Vec<T> = here.map(work).into_iter().collect();
        for other in others {
            match other.join() {
                Ok(result) => results.push(result),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        results
    })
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
        for parallel in [false, true] {
            let (a, b) = join(parallel, || (0..1000u64).sum::<u64>(), || "here");
            assert_eq!((a, b), (499_500, "here"), "parallel: {parallel}");
        }
        // With two threads, `a` runs on another one.
        let here = std::thread::current().id();
        let (there, _) = join(true, || std::thread::current().id(), || ());
        assert_ne!(there, here);
        let (same, _) = join(false, || std::thread::current().id(), || ());
        assert_eq!(same, here);
    }

    #[test]
    #[should_panic(expected = "from a")]
    fn a_panic_on_the_other_thread_is_resumed_here() {
        let fails = |value: u32| -> u32 {
            assert!(value == 0, "from a");
            value
        };
        let _ = join(true, || fails(1), || 1);
    }

    #[test]
    fn bands_cover_the_rows_without_empty_ones() {
        assert_eq!(row_bands(8..33, 3), vec![8..16, 16..24, 24..33]);
        assert_eq!(row_bands(8..10, 5), vec![8..9, 9..10]);
    }
}
