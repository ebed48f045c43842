//! Bowl-shaped impact craters with raised rims, and a bucket index that finds the craters
//! touching a point without looking at all of them.
//!
//! Profile of one crater of diameter `D` (radius `R`, normalised radius `rho = r / R`):
//!
//! - inside (`rho < 1`): a parabolic bowl, `h = -d + (d + h_rim) rho^2`, with the floor
//!   `d = 0.2 D` below the surrounding plain;
//! - the rim crest at `rho = 1` stands `h_rim = 0.04 D` above the plain (a sharp crest: the
//!   height is continuous, the slope is not);
//! - outside (`1 <= rho < 2`): the ejecta blanket falls off as `h_rim ((2 - rho) / 1)^2`, reaching
//!   the plain with zero slope at `rho = 2`;
//! - beyond `rho = 2`: no relief.
//!
//! Overlapping craters add their relief.

/// Floor depth below the surrounding plain, as a fraction of the diameter.
pub const DEPTH_TO_DIAMETER: f64 = 0.2;
/// Rim crest height above the surrounding plain, as a fraction of the diameter.
pub const RIM_TO_DIAMETER: f64 = 0.04;
/// Outer edge of the ejecta blanket, in crater radii.
pub const EJECTA_OUTER_RADII: f64 = 2.0;

/// One crater, map frame (ENU metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crater {
    pub centre_east_m: f64,
    pub centre_north_m: f64,
    pub diameter_m: f64,
}

impl Crater {
    pub fn radius_m(&self) -> f64 {
        self.diameter_m / 2.0
    }

    /// Floor depth below the surrounding plain, m.
    pub fn depth_m(&self) -> f64 {
        DEPTH_TO_DIAMETER * self.diameter_m
    }

    /// Rim crest height above the surrounding plain, m.
    pub fn rim_height_m(&self) -> f64 {
        RIM_TO_DIAMETER * self.diameter_m
    }

    /// Distance from the centre beyond which the crater adds nothing, m.
    pub fn influence_radius_m(&self) -> f64 {
        EJECTA_OUTER_RADII * self.radius_m()
    }

    /// Height this crater adds at (east, north), m.
    pub fn relief_m(&self, east_m: f64, north_m: f64) -> f64 {
        CraterShape::from(self).relief_m(east_m, north_m)
    }
}

/// A crater with the constants of its profile worked out once, for the hot path.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CraterShape {
    east_m: f64,
    north_m: f64,
    inv_radius_sq: f64,
    inv_radius: f64,
    outer_radius_sq_m2: f64,
    depth_m: f64,
    rim_m: f64,
}

impl From<&Crater> for CraterShape {
    fn from(c: &Crater) -> Self {
        let r = c.radius_m().max(1e-6);
        let outer = EJECTA_OUTER_RADII * r;
        CraterShape {
            east_m: c.centre_east_m,
            north_m: c.centre_north_m,
            inv_radius_sq: 1.0 / (r * r),
            inv_radius: 1.0 / r,
            outer_radius_sq_m2: outer * outer,
            depth_m: c.depth_m(),
            rim_m: c.rim_height_m(),
        }
    }
}

impl CraterShape {
    #[inline]
    fn relief_m(&self, east_m: f64, north_m: f64) -> f64 {
        let de = east_m - self.east_m;
        let dn = north_m - self.north_m;
        let r2 = de * de + dn * dn;
        if r2 >= self.outer_radius_sq_m2 {
            return 0.0;
        }
        let rho2 = r2 * self.inv_radius_sq;
        if rho2 < 1.0 {
            -self.depth_m + (self.depth_m + self.rim_m) * rho2
        } else {
            let fall =
                (EJECTA_OUTER_RADII - r2.sqrt() * self.inv_radius) / (EJECTA_OUTER_RADII - 1.0);
            self.rim_m * fall * fall
        }
    }
}

/// Craters bucketed on a square grid: each cell lists the craters whose influence disc meets it.
#[derive(Debug, Clone)]
pub struct CraterField {
    craters: Vec<Crater>,
    shapes: Vec<CraterShape>,
    west_m: f64,
    south_m: f64,
    cell_m: f64,
    cols: usize,
    rows: usize,
    /// Cell `i` (row-major from the south-west corner) holds `ids[starts[i]..starts[i + 1]]`.
    starts: Vec<usize>,
    ids: Vec<u32>,
    /// Largest sum of rim heights over the craters of one cell, m: no point is raised more.
    max_rim_sum_m: f64,
}

impl CraterField {
    /// Indexes `craters` on cells of `cell_m` metres (clamped to at least 1 m).
    pub fn new(craters: Vec<Crater>, cell_m: f64) -> Self {
        let cell_m = if cell_m.is_finite() {
            cell_m.max(1.0)
        } else {
            64.0
        };
        let shapes: Vec<CraterShape> = craters.iter().map(CraterShape::from).collect();
        let mut west = f64::INFINITY;
        let mut south = f64::INFINITY;
        let mut east = f64::NEG_INFINITY;
        let mut north = f64::NEG_INFINITY;
        for c in &craters {
            let r = c.influence_radius_m();
            west = west.min(c.centre_east_m - r);
            south = south.min(c.centre_north_m - r);
            east = east.max(c.centre_east_m + r);
            north = north.max(c.centre_north_m + r);
        }
        if craters.is_empty() {
            (west, south, east, north) = (0.0, 0.0, 0.0, 0.0);
        }
        let cols = (((east - west) / cell_m).ceil() as usize).max(1);
        let rows = (((north - south) / cell_m).ceil() as usize).max(1);
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); cols * rows];
        for (id, c) in craters.iter().enumerate() {
            let r = c.influence_radius_m();
            let c0 =
                (((c.centre_east_m - r - west) / cell_m).floor().max(0.0) as usize).min(cols - 1);
            let c1 =
                (((c.centre_east_m + r - west) / cell_m).floor().max(0.0) as usize).min(cols - 1);
            let r0 =
                (((c.centre_north_m - r - south) / cell_m).floor().max(0.0) as usize).min(rows - 1);
            let r1 =
                (((c.centre_north_m + r - south) / cell_m).floor().max(0.0) as usize).min(rows - 1);
            for row in r0..=r1 {
                for col in c0..=c1 {
                    if let Some(list) = lists.get_mut(row * cols + col) {
                        list.push(id as u32);
                    }
                }
            }
        }
        let mut starts = Vec::with_capacity(lists.len() + 1);
        let mut ids = Vec::new();
        let mut max_rim_sum_m: f64 = 0.0;
        for list in &lists {
            starts.push(ids.len());
            let rim_sum: f64 = list
                .iter()
                .filter_map(|&id| craters.get(id as usize))
                .map(Crater::rim_height_m)
                .sum();
            max_rim_sum_m = max_rim_sum_m.max(rim_sum);
            ids.extend_from_slice(list);
        }
        starts.push(ids.len());
        CraterField {
            craters,
            shapes,
            west_m: west,
            south_m: south,
            cell_m,
            cols,
            rows,
            starts,
            ids,
            max_rim_sum_m,
        }
    }

    pub fn craters(&self) -> &[Crater] {
        &self.craters
    }

    /// No point is raised by more than this, m.
    pub fn max_relief_m(&self) -> f64 {
        self.max_rim_sum_m
    }

    /// Summed relief of all craters at (east, north), m.
    #[inline]
    pub fn relief_m(&self, east_m: f64, north_m: f64) -> f64 {
        let fc = (east_m - self.west_m) / self.cell_m;
        let fr = (north_m - self.south_m) / self.cell_m;
        // Also rejects NaN.
        if !(fc >= 0.0 && fr >= 0.0 && fc < self.cols as f64 && fr < self.rows as f64) {
            return 0.0;
        }
        let cell = fr as usize * self.cols + fc as usize;
        let (Some(&start), Some(&end)) = (self.starts.get(cell), self.starts.get(cell + 1)) else {
            return 0.0;
        };
        let Some(ids) = self.ids.get(start..end) else {
            return 0.0;
        };
        ids.iter()
            .filter_map(|&id| self.shapes.get(id as usize))
            .map(|s| s.relief_m(east_m, north_m))
            .sum()
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;

    fn crater(e: f64, n: f64, d: f64) -> Crater {
        Crater {
            centre_east_m: e,
            centre_north_m: n,
            diameter_m: d,
        }
    }

    #[test]
    fn profile_has_floor_rim_and_ends_at_two_radii() {
        let c = crater(10.0, -5.0, 40.0);
        assert!(
            (c.relief_m(10.0, -5.0) + 8.0).abs() < 1e-12,
            "floor 0.2 D deep"
        );
        assert!(
            (c.relief_m(30.0, -5.0) - 1.6).abs() < 1e-9,
            "rim 0.04 D high"
        );
        assert!((c.relief_m(10.0, 15.0) - 1.6).abs() < 1e-9);
        assert_eq!(c.relief_m(50.0, -5.0), 0.0);
        assert_eq!(c.relief_m(100.0, 100.0), 0.0);
        // Continuous across the crest.
        let inside = c.relief_m(30.0 - 1e-7, -5.0);
        let outside = c.relief_m(30.0 + 1e-7, -5.0);
        assert!((inside - outside).abs() < 1e-5);
        // Monotone inside the bowl.
        let mut last = f64::NEG_INFINITY;
        for i in 0..=20 {
            let h = c.relief_m(10.0 + f64::from(i), -5.0);
            assert!(h > last);
            last = h;
        }
    }

    #[test]
    fn index_finds_the_same_relief_as_a_scan_of_all_craters() {
        let craters = vec![
            crater(0.0, 0.0, 30.0),
            crater(20.0, 5.0, 10.0),
            crater(-100.0, 80.0, 60.0),
            crater(150.0, -150.0, 5.0),
        ];
        let field = CraterField::new(craters.clone(), 16.0);
        for i in -60..60 {
            for j in -60..60 {
                let (e, n) = (f64::from(i) * 3.1, f64::from(j) * 3.3);
                let scan: f64 = craters.iter().map(|c| c.relief_m(e, n)).sum();
                assert!((field.relief_m(e, n) - scan).abs() < 1e-12, "at ({e}, {n})");
            }
        }
        assert!(field.relief_m(f64::NAN, 0.0) == 0.0);
        assert!(field.max_relief_m() >= 60.0 * RIM_TO_DIAMETER);
    }

    #[test]
    fn empty_field_is_flat() {
        let field = CraterField::new(Vec::new(), 64.0);
        assert_eq!(field.relief_m(0.0, 0.0), 0.0);
        assert_eq!(field.max_relief_m(), 0.0);
    }
}
