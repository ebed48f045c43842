//! The planner's per-state memory: cost so far and predecessor of each (cell, heading)
//! state, in pages of 32 x 32 cells x 16 headings allocated on first touch, heading-major
//! within a page (a search reads a few headings of each cell, and runs of cells along them).
//!
//! A 2048² grid has 67 million states; a search that heads out of the map touches a small
//! share of them, so whole-grid arrays would be mostly wasted memory and time to clear. Pages
//! go back to a free list at the start of each search and are cleared when handed out again,
//! so repeated searches on one planner allocate nothing once warm. A state's cost and
//! predecessor share one word, so looking a state up costs one cache miss, not two.

use super::lattice::HEADINGS;

const PAGE_SHIFT: usize = 5;
const PAGE_SIDE: usize = 1 << PAGE_SHIFT;
const PAGE_MASK: usize = PAGE_SIDE - 1;
const PAGE_STATES: usize = PAGE_SIDE * PAGE_SIDE * HEADINGS;
const NO_PAGE: u32 = u32::MAX;

/// Predecessor byte: no predecessor yet.
pub const NONE: u8 = 0x7f;
/// Predecessor byte: a start state.
pub const SOURCE: u8 = 0x7e;
/// Predecessor bit: the state is closed (expanded, its cost final).
pub const CLOSED: u8 = 0x80;

/// A state's word: cost so far in the high 32 bits, predecessor byte in the low 8.
#[inline]
fn word(g: u32, link: u8) -> u64 {
    (u64::from(g) << 8) | u64::from(link)
}

#[inline]
fn split(w: u64) -> (u32, u8) {
    ((w >> 8) as u32, w as u8)
}

const FRESH: u64 = (u32::MAX as u64) << 8 | NONE as u64;

#[derive(Debug, Clone)]
struct Page {
    states: Vec<u64>,
}

/// Cost so far (`u32::MAX`: not reached) and predecessor byte of every state.
#[derive(Debug, Clone, Default)]
pub struct StateTable {
    pages_across: usize,
    page_of: Vec<u32>,
    pages: Vec<Page>,
    in_use: Vec<u32>,
    free: Vec<u32>,
}

impl StateTable {
    /// Forgets every state and sizes the table for a rows x cols grid.
    pub fn reset(&mut self, rows: usize, cols: usize) {
        let across = cols.div_ceil(PAGE_SIDE);
        let count = across * rows.div_ceil(PAGE_SIDE);
        if across != self.pages_across || count != self.page_of.len() {
            self.pages_across = across;
            self.page_of.clear();
            self.page_of.resize(count, NO_PAGE);
        } else {
            for slot in &mut self.page_of {
                *slot = NO_PAGE;
            }
        }
        self.free.append(&mut self.in_use);
    }

    /// Pages in use.
    #[cfg(test)]
    pub fn pages_in_use(&self) -> usize {
        self.in_use.len()
    }

    #[inline]
    fn locate(&self, row: usize, col: usize, heading: usize) -> (usize, usize) {
        let page = (row >> PAGE_SHIFT) * self.pages_across + (col >> PAGE_SHIFT);
        let within =
            (heading << (2 * PAGE_SHIFT)) | ((row & PAGE_MASK) << PAGE_SHIFT) | (col & PAGE_MASK);
        (page, within)
    }

    /// Cost so far and predecessor byte of a state.
    #[inline]
    pub fn get(&self, row: usize, col: usize, heading: usize) -> (u32, u8) {
        let (page, within) = self.locate(row, col, heading);
        match self.page_of.get(page) {
            Some(&p) if p != NO_PAGE => split(
                self.pages
                    .get(p as usize)
                    .and_then(|pg| pg.states.get(within).copied())
                    .unwrap_or(FRESH),
            ),
            _ => (u32::MAX, NONE),
        }
    }

    /// Brings a state's word toward the cache ahead of its [`StateTable::get`] (a hint: see
    /// [`crate::memory::prefetch`]); nothing for a state whose page is not allocated.
    #[inline]
    pub fn prefetch(&self, row: usize, col: usize, heading: usize) {
        let (page, within) = self.locate(row, col, heading);
        if let Some(&p) = self.page_of.get(page)
            && let Some(pg) = self.pages.get(p as usize)
        {
            crate::memory::prefetch(&pg.states, within);
        }
    }

    /// Sets a state's cost so far and predecessor byte, allocating its page if needed.
    #[inline]
    pub fn set(&mut self, row: usize, col: usize, heading: usize, g: u32, link: u8) {
        let (page, within) = self.locate(row, col, heading);
        let Some(p) = self.page_index(page) else {
            return;
        };
        if let Some(w) = self
            .pages
            .get_mut(p)
            .and_then(|pg| pg.states.get_mut(within))
        {
            *w = word(g, link);
        }
    }

    /// Marks a state closed.
    #[inline]
    pub fn close(&mut self, row: usize, col: usize, heading: usize) {
        let (page, within) = self.locate(row, col, heading);
        let Some(&p) = self.page_of.get(page) else {
            return;
        };
        if let Some(w) = self
            .pages
            .get_mut(p as usize)
            .and_then(|pg| pg.states.get_mut(within))
        {
            *w |= u64::from(CLOSED);
        }
    }

    fn page_index(&mut self, page: usize) -> Option<usize> {
        let slot = self.page_of.get(page).copied()?;
        if slot != NO_PAGE {
            return Some(slot as usize);
        }
        let p = match self.free.pop() {
            Some(p) => {
                if let Some(pg) = self.pages.get_mut(p as usize) {
                    pg.states.fill(FRESH);
                }
                p
            }
            None => {
                self.pages.push(Page {
                    states: vec![FRESH; PAGE_STATES],
                });
                (self.pages.len() - 1) as u32
            }
        };
        self.in_use.push(p);
        if let Some(s) = self.page_of.get_mut(page) {
            *s = p;
        }
        Some(p as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_are_kept_per_page_and_forgotten_on_reset() {
        let mut t = StateTable::default();
        t.reset(100, 70);
        assert_eq!(t.get(99, 69, 15), (u32::MAX, NONE));
        t.set(99, 69, 15, 7, 3);
        t.set(0, 0, 0, 1, SOURCE);
        t.close(0, 0, 0);
        assert_eq!(t.get(99, 69, 15), (7, 3));
        assert_eq!(t.get(99, 69, 14), (u32::MAX, NONE));
        assert_eq!(t.get(0, 0, 0), (1, SOURCE | CLOSED));
        assert_eq!(t.pages_in_use(), 2);
        t.reset(100, 70);
        assert_eq!(t.get(99, 69, 15), (u32::MAX, NONE));
        t.set(50, 50, 1, 2, 0);
        assert_eq!(t.get(0, 0, 0), (u32::MAX, NONE));
        assert_eq!((t.pages_in_use(), t.pages.len()), (1, 2));
    }
}
