//! A square grid of buckets in compressed rows: each cell lists the values of the discs that
//! meet it. The crater and rock fields use it so an elevation query only visits the features
//! near the point.

/// Values bucketed by the cells their disc meets. Cells are row-major from the south-west
/// corner; cell `i` holds `values[starts[i]..starts[i + 1]]`.
#[derive(Debug, Clone)]
pub struct BucketGrid<T> {
    west_m: f64,
    south_m: f64,
    inv_cell: f64,
    cols: usize,
    rows: usize,
    starts: Vec<u32>,
    values: Vec<T>,
}

/// A disc on the map: centre east, centre north, radius, m.
pub type Disc = (f64, f64, f64);

impl<T: Copy> BucketGrid<T> {
    /// Buckets `items` on `cols` x `rows` cells of `cell_m` from the south-west corner
    /// (`west_m`, `south_m`). `disc` gives an item's extent and `value` what its cells store
    /// (the item's index and the item are passed). Discs reaching outside the grid are clipped.
    pub fn build<I>(
        (west_m, south_m): (f64, f64),
        cell_m: f64,
        (cols, rows): (usize, usize),
        items: &[I],
        disc: impl Fn(&I) -> Disc,
        value: impl Fn(usize, &I) -> T,
        filler: T,
    ) -> Self {
        let cols = cols.max(1);
        let rows = rows.max(1);
        let inv_cell = 1.0 / cell_m;
        let span = |item: &I| {
            let (e, n, r) = disc(item);
            let at = |v: f64, len: usize| ((v * inv_cell).floor().max(0.0) as usize).min(len - 1);
            (
                at(e - r - west_m, cols),
                at(e + r - west_m, cols),
                at(n - r - south_m, rows),
                at(n + r - south_m, rows),
            )
        };
        // Counting sort: first the counts, then their running sum, then the fill.
        let mut starts = vec![0u32; cols * rows + 1];
        for item in items {
            let (c0, c1, r0, r1) = span(item);
            for row in r0..=r1 {
                for col in c0..=c1 {
                    if let Some(n) = starts.get_mut(row * cols + col + 1) {
                        *n += 1;
                    }
                }
            }
        }
        for i in 1..starts.len() {
            let prev = starts.get(i - 1).copied().unwrap_or(0);
            if let Some(n) = starts.get_mut(i) {
                *n += prev;
            }
        }
        let mut fill = starts.clone();
        let mut values = vec![filler; starts.last().copied().unwrap_or(0) as usize];
        for (index, item) in items.iter().enumerate() {
            let v = value(index, item);
            let (c0, c1, r0, r1) = span(item);
            for row in r0..=r1 {
                for col in c0..=c1 {
                    if let Some(at) = fill.get_mut(row * cols + col)
                        && let Some(slot) = values.get_mut(*at as usize)
                    {
                        *slot = v;
                        *at += 1;
                    }
                }
            }
        }
        BucketGrid {
            west_m,
            south_m,
            inv_cell,
            cols,
            rows,
            starts,
            values,
        }
    }

    /// The values of the cell holding (east, north); empty outside the grid (and for NaN).
    #[inline]
    pub fn cell(&self, east_m: f64, north_m: f64) -> &[T] {
        let fc = (east_m - self.west_m) * self.inv_cell;
        let fr = (north_m - self.south_m) * self.inv_cell;
        if !(fc >= 0.0 && fr >= 0.0 && fc < self.cols as f64 && fr < self.rows as f64) {
            return &[];
        }
        self.bucket(fr as usize * self.cols + fc as usize)
    }

    fn bucket(&self, cell: usize) -> &[T] {
        match (self.starts.get(cell), self.starts.get(cell + 1)) {
            (Some(&a), Some(&b)) => self.values.get(a as usize..b as usize).unwrap_or(&[]),
            _ => &[],
        }
    }

    /// Every cell's values, row-major.
    pub fn buckets(&self) -> impl Iterator<Item = &[T]> {
        (0..self.cols * self.rows).map(|i| self.bucket(i))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discs_land_in_every_cell_they_meet_and_nowhere_else() {
        // 4 x 3 cells of 10 m from (0, 0); a disc of radius 6 at (15, 15) meets cells
        // cols 0..=2, rows 0..=2.
        let items = [(15.0, 15.0, 6.0), (35.0, 5.0, 1.0)];
        let g = BucketGrid::build(
            (0.0, 0.0),
            10.0,
            (4, 3),
            &items,
            |d| *d,
            |i, _| i as u32,
            u32::MAX,
        );
        assert_eq!(g.cell(15.0, 15.0), &[0]);
        assert_eq!(g.cell(1.0, 1.0), &[0]);
        assert_eq!(g.cell(25.0, 25.0), &[0]);
        assert_eq!(g.cell(35.0, 5.0), &[1]);
        assert!(g.cell(35.0, 25.0).is_empty());
        assert!(g.cell(-1.0, 5.0).is_empty());
        assert!(g.cell(f64::NAN, 5.0).is_empty());
        assert_eq!(g.buckets().map(<[u32]>::len).sum::<usize>(), 10);
    }
}
