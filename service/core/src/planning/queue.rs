//! A radix heap: the priority queue of the egress search.
//!
//! A* with a consistent heuristic pops keys that never decrease, and the keys are integers
//! (cost units), which is what a radix heap needs: bucket `b > 0` holds the keys whose
//! highest bit differing from the last key popped is bit `b - 1`, bucket 0 the keys equal to
//! it. A pop refills bucket 0 from the lowest non-empty bucket, so each item moves down at
//! most 64 times and usually once or twice: O(1) amortised in practice, against O(log n)
//! cache-missing sifts for a binary heap of a million states. Bucket 0 is a stack, so among
//! equal keys the last pushed (the deepest state) comes out first.

/// A monotone min-priority queue on `u64` keys.
#[derive(Debug, Clone)]
pub struct RadixHeap<T> {
    last: u64,
    len: usize,
    buckets: Vec<Vec<(u64, T)>>,
    spare: Vec<(u64, T)>,
}

impl<T> Default for RadixHeap<T> {
    fn default() -> Self {
        RadixHeap {
            last: 0,
            len: 0,
            buckets: (0..=64).map(|_| Vec::new()).collect(),
            spare: Vec::new(),
        }
    }
}

#[inline]
fn bucket_of(key: u64, last: u64) -> usize {
    (64 - (key ^ last).leading_zeros()) as usize
}

impl<T> RadixHeap<T> {
    /// Empties the queue (keeping its memory) and resets its floor to 0.
    pub fn clear(&mut self) {
        for b in &mut self.buckets {
            b.clear();
        }
        self.last = 0;
        self.len = 0;
    }

    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds an item. A key below the last one popped (only an inconsistent heuristic makes
    /// one) is queued as that last key.
    #[inline]
    pub fn push(&mut self, key: u64, item: T) {
        let key = key.max(self.last);
        if let Some(b) = self.buckets.get_mut(bucket_of(key, self.last)) {
            b.push((key, item));
            self.len += 1;
        }
    }

    /// The item [`RadixHeap::pop`] returns next if nothing is pushed before it, when that is
    /// known without sorting a bucket (the last popped key has more items); else None.
    #[inline]
    pub fn peek_cheap(&self) -> Option<&T> {
        self.buckets.first().and_then(|b| b.last()).map(|(_, t)| t)
    }

    /// Removes an item of the smallest key.
    #[inline]
    pub fn pop(&mut self) -> Option<(u64, T)> {
        if self.buckets.first().is_some_and(Vec::is_empty) {
            let i = self.buckets.iter().position(|b| !b.is_empty())?;
            let mut moving = std::mem::take(&mut self.spare);
            if let Some(b) = self.buckets.get_mut(i) {
                std::mem::swap(b, &mut moving);
            }
            self.last = moving.iter().map(|(k, _)| *k).min().unwrap_or(self.last);
            for (k, item) in moving.drain(..) {
                if let Some(b) = self.buckets.get_mut(bucket_of(k, self.last)) {
                    b.push((k, item));
                }
            }
            self.spare = moving;
        }
        let out = self.buckets.first_mut()?.pop();
        if out.is_some() {
            self.len -= 1;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn pops_in_key_order_like_a_binary_heap() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut heap = RadixHeap::default();
        let mut reference = std::collections::BinaryHeap::new();
        let mut floor = 0u64;
        let mut peeks = 0;
        for round in 0..20_000u32 {
            if rng.random_bool(0.55) || reference.is_empty() {
                let bits = rng.random_range(0..40);
                let key = floor + rng.random_range(0..1u64 << bits);
                heap.push(key, round);
                reference.push(std::cmp::Reverse(key));
            } else {
                let peeked = heap.peek_cheap().copied();
                let (k, item) = heap.pop().unwrap_or_else(|| panic!("empty"));
                assert!(
                    peeked.is_none_or(|p| p == item),
                    "peek promised the next pop"
                );
                peeks += usize::from(peeked.is_some());
                assert_eq!(Some(std::cmp::Reverse(k)), reference.pop());
                floor = k;
            }
            assert_eq!(heap.len(), reference.len());
        }
        assert!(peeks > 100, "{peeks}");
        heap.clear();
        assert!(heap.is_empty() && heap.pop().is_none());
        heap.push(5, 0);
        heap.push(5, 1);
        heap.push(4, 2);
        let order: Vec<u32> = std::iter::from_fn(|| heap.pop().map(|x| x.1)).collect();
        assert_eq!(order, [2, 1, 0], "equal keys: last in, first out");
    }
}
