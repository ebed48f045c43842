//! Simple (bowl-shaped) impact craters, their size-frequency distribution, and a bucket index
//! that finds the craters touching a point without looking at all of them.
//!
//! Morphometry follows Pike (1977) for fresh lunar simple craters: depth from rim crest to floor
//! `d = 0.2 D`, rim crest `h_r = 0.04 D` above the surrounding plain (so the floor lies
//! `d - h_r = 0.16 D` below it). With `R = D / 2`, `rho = r / R`:
//!
//! - fresh, inside (`rho < 1`): a parabolic bowl `h = -(d - h_r) + d rho^2`, a sharp crest at
//!   `rho = 1`;
//! - fresh, outside: the ejecta blanket thins as `h = h_r rho^-3` (McGetchin et al. 1973) out
//!   to 2 radii, then tapers smoothly (zero height and slope) to the plain at 3 radii;
//! - degraded (a shallower `d / D` and a rim lowered in proportion, `h_r = 0.2 d`): a rounded
//!   bowl `h = h_r - d (1 - rho^2)^2` meeting a softened crest with zero slope, and a rim flank
//!   `h = h_r (1 - smoothstep((rho - 1) / (rho_o - 1)))`.
//!
//! Overlapping craters add their relief. Sizes follow a truncated power law: the cumulative
//! number `N(>= D) ~ D^-b` between `D_min` and `D_max` ([`diameter_from_uniform`],
//! [`cumulative_fraction`]); `b = 2` is the lunar equilibrium slope.

use crate::bucket_grid::BucketGrid;

/// Depth from rim crest to floor, as a fraction of the diameter, of a fresh crater.
pub const DEPTH_TO_DIAMETER: f64 = 0.2;
/// Rim crest height above the surrounding plain, as a fraction of the diameter, of a fresh
/// crater. A degraded crater keeps the same rim-to-depth ratio.
pub const RIM_TO_DIAMETER: f64 = 0.04;
/// Outer edge of the ejecta blanket, in crater radii.
pub const EJECTA_OUTER_RADII: f64 = 3.0;

/// One crater, map frame (ENU metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crater {
    pub centre_east_m: f64,
    pub centre_north_m: f64,
    pub diameter_m: f64,
    /// Rim-crest-to-floor depth over diameter: [`DEPTH_TO_DIAMETER`] when fresh, less when
    /// degraded.
    pub depth_to_diameter: f64,
    /// A degraded crater: shallower, with a softened (rounded) rim.
    pub degraded: bool,
}

impl Crater {
    /// A fresh crater.
    pub fn fresh(centre_east_m: f64, centre_north_m: f64, diameter_m: f64) -> Self {
        Crater {
            centre_east_m,
            centre_north_m,
            diameter_m,
            depth_to_diameter: DEPTH_TO_DIAMETER,
            degraded: false,
        }
    }

    pub fn radius_m(&self) -> f64 {
        self.diameter_m / 2.0
    }

    /// Rim crest to floor, m.
    pub fn depth_m(&self) -> f64 {
        self.depth_to_diameter * self.diameter_m
    }

    /// Rim crest height above the surrounding plain, m.
    pub fn rim_height_m(&self) -> f64 {
        self.depth_m() * (RIM_TO_DIAMETER / DEPTH_TO_DIAMETER)
    }

    /// Floor depth below the surrounding plain, m.
    pub fn floor_depth_m(&self) -> f64 {
        self.depth_m() - self.rim_height_m()
    }

    /// Distance from the centre beyond which the crater adds nothing, m.
    pub fn influence_radius_m(&self) -> f64 {
        EJECTA_OUTER_RADII * self.radius_m()
    }

    /// Height this crater adds at (east, north), m.
    pub fn relief_m(&self, east_m: f64, north_m: f64) -> f64 {
        CraterShape::from(self).relief_m(east_m, north_m)
    }

    /// Height this crater adds, m, and its gradient (d/d east, d/d north).
    pub fn relief_gradient(&self, east_m: f64, north_m: f64) -> (f64, f64, f64) {
        CraterShape::from(self).relief_gradient(east_m, north_m)
    }
}

/// Inverse CDF of the truncated power law `N(>= D) ~ D^-b` on `[d_min, d_max]`: the diameter
/// whose cumulative fraction (from `d_min` up) is `u` in [0, 1].
pub fn diameter_from_uniform(u: f64, d_min: f64, d_max: f64, b: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    let d = if b.abs() < 1e-9 {
        // N(>= D) ~ ln: log-uniform.
        d_min * (d_max / d_min).powf(u)
    } else {
        let lo = d_min.powf(-b);
        let hi = d_max.powf(-b);
        (lo + u * (hi - lo)).powf(-1.0 / b)
    };
    d.max(d_min).min(d_max)
}

/// CDF of the truncated power law: the fraction of craters in `[d_min, d_max]` smaller than `d`.
pub fn cumulative_fraction(d: f64, d_min: f64, d_max: f64, b: f64) -> f64 {
    let d = d.max(d_min).min(d_max);
    if b.abs() < 1e-9 {
        return (d / d_min).ln() / (d_max / d_min).ln();
    }
    let lo = d_min.powf(-b);
    let hi = d_max.powf(-b);
    ((lo - d.powf(-b)) / (lo - hi)).clamp(0.0, 1.0)
}

/// Where the fresh ejecta's `rho^-3` starts tapering, in radii.
const EJECTA_TAPER_RADII: f64 = 2.0;

/// `g(rho)` of the fresh ejecta profile (`rho >= 1`), and its derivative: `rho^-3` out to
/// [`EJECTA_TAPER_RADII`], then smoothly (C1) tapered to 0 at [`EJECTA_OUTER_RADII`].
#[inline]
fn ejecta(rho: f64) -> (f64, f64) {
    let inv = 1.0 / rho;
    let g = inv * inv * inv;
    let dg = -3.0 * g * inv;
    if rho <= EJECTA_TAPER_RADII {
        return (g, dg);
    }
    let span = EJECTA_OUTER_RADII - EJECTA_TAPER_RADII;
    let t = ((rho - EJECTA_TAPER_RADII) / span).clamp(0.0, 1.0);
    let w = 1.0 - t * t * (3.0 - 2.0 * t);
    let dw = -6.0 * t * (1.0 - t) / span;
    (g * w, dg * w + g * dw)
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
    /// `h_r / g(1)` (fresh ejecta scale).
    ejecta_scale_m: f64,
    degraded: bool,
}

impl From<&Crater> for CraterShape {
    fn from(c: &Crater) -> Self {
        let r = c.radius_m().max(1e-6);
        let outer = EJECTA_OUTER_RADII * r;
        let rim_m = c.rim_height_m();
        CraterShape {
            east_m: c.centre_east_m,
            north_m: c.centre_north_m,
            inv_radius_sq: 1.0 / (r * r),
            inv_radius: 1.0 / r,
            outer_radius_sq_m2: outer * outer,
            depth_m: c.depth_m(),
            rim_m,
            ejecta_scale_m: rim_m / ejecta(1.0).0,
            degraded: c.degraded,
        }
    }
}

impl CraterShape {
    /// Relief and d(relief)/d(rho) at `rho`, given `rho^2`.
    #[inline]
    fn profile(&self, rho2: f64) -> (f64, f64) {
        if rho2 < 1.0 {
            let rho = rho2.sqrt();
            if self.degraded {
                let w = 1.0 - rho2;
                (
                    self.rim_m - self.depth_m * w * w,
                    4.0 * self.depth_m * rho * w,
                )
            } else {
                (
                    self.depth_m * rho2 - (self.depth_m - self.rim_m),
                    2.0 * self.depth_m * rho,
                )
            }
        } else {
            let rho = rho2.sqrt();
            if self.degraded {
                let span = EJECTA_OUTER_RADII - 1.0;
                let t = ((rho - 1.0) / span).clamp(0.0, 1.0);
                (
                    self.rim_m * (1.0 - t * t * (3.0 - 2.0 * t)),
                    -self.rim_m * 6.0 * t * (1.0 - t) / span,
                )
            } else {
                let (g, dg) = ejecta(rho);
                (self.ejecta_scale_m * g, self.ejecta_scale_m * dg)
            }
        }
    }

    #[inline]
    fn relief_m(&self, east_m: f64, north_m: f64) -> f64 {
        let de = east_m - self.east_m;
        let dn = north_m - self.north_m;
        let r2 = de * de + dn * dn;
        if r2 >= self.outer_radius_sq_m2 {
            return 0.0;
        }
        self.profile(r2 * self.inv_radius_sq).0
    }

    #[inline]
    fn relief_gradient(&self, east_m: f64, north_m: f64) -> (f64, f64, f64) {
        let de = east_m - self.east_m;
        let dn = north_m - self.north_m;
        let r2 = de * de + dn * dn;
        if r2 >= self.outer_radius_sq_m2 {
            return (0.0, 0.0, 0.0);
        }
        let (h, dh_drho) = self.profile(r2 * self.inv_radius_sq);
        let r = r2.sqrt();
        if r <= 0.0 {
            return (h, 0.0, 0.0);
        }
        // d/d east = dh/drho * (1 / R) * (de / r).
        let k = dh_drho * self.inv_radius / r;
        (h, k * de, k * dn)
    }

    /// Steepest slope of the profile (rise over run).
    fn max_slope(&self) -> f64 {
        let inner = if self.degraded {
            // 4 d rho (1 - rho^2) peaks at rho = 1/sqrt(3).
            4.0 * self.depth_m * (1.0 / 3.0_f64.sqrt()) * (2.0 / 3.0)
        } else {
            2.0 * self.depth_m
        };
        let outer = if self.degraded {
            1.5 * self.rim_m / (EJECTA_OUTER_RADII - 1.0)
        } else {
            self.ejecta_scale_m * ejecta(1.0).1.abs()
        };
        inner.max(outer) * self.inv_radius
    }
}

/// Craters bucketed on a square grid: each cell lists the craters whose influence disc meets it.
#[derive(Debug, Clone)]
pub struct CraterField {
    craters: Vec<Crater>,
    shapes: Vec<CraterShape>,
    /// Crater ids per cell.
    index: BucketGrid<u32>,
    /// Largest sum of rim heights over the craters of one cell, m: no point is raised more.
    max_rim_sum_m: f64,
    /// Largest sum of profile slopes over the craters of one cell.
    max_slope_sum: f64,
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
        // Grow the cell until the index stays small (at most 4 M cells and 32 M entries).
        let mut cell_m = cell_m;
        let (cols, rows) = loop {
            let cols = (((east - west) / cell_m).ceil() as usize).max(1);
            let rows = (((north - south) / cell_m).ceil() as usize).max(1);
            let entries: f64 = craters
                .iter()
                .map(|c| {
                    let span = 2.0 * c.influence_radius_m() / cell_m + 2.0;
                    span * span
                })
                .sum();
            if (cols as f64) * (rows as f64) <= 4.0e6 && entries <= 32.0e6 {
                break (cols, rows);
            }
            cell_m *= 2.0;
        };
        let index = BucketGrid::build(
            (west, south),
            cell_m,
            (cols, rows),
            &craters,
            |c| (c.centre_east_m, c.centre_north_m, c.influence_radius_m()),
            |id, _| id as u32,
            0u32,
        );
        let mut max_rim_sum_m: f64 = 0.0;
        let mut max_slope_sum: f64 = 0.0;
        for list in index.buckets() {
            let rim_sum: f64 = list
                .iter()
                .filter_map(|&id| shapes.get(id as usize))
                .map(|s| s.rim_m)
                .sum();
            let slope_sum: f64 = list
                .iter()
                .filter_map(|&id| shapes.get(id as usize))
                .map(CraterShape::max_slope)
                .sum();
            max_rim_sum_m = max_rim_sum_m.max(rim_sum);
            max_slope_sum = max_slope_sum.max(slope_sum);
        }
        CraterField {
            craters,
            shapes,
            index,
            max_rim_sum_m,
            max_slope_sum,
        }
    }

    pub fn craters(&self) -> &[Crater] {
        &self.craters
    }

    /// No point is raised by more than this, m.
    pub fn max_relief_m(&self) -> f64 {
        self.max_rim_sum_m
    }

    /// No crater slope sum (rise over run) is steeper than this.
    pub fn max_slope(&self) -> f64 {
        self.max_slope_sum
    }

    #[inline]
    fn cell_shapes(&self, east_m: f64, north_m: f64) -> impl Iterator<Item = &CraterShape> {
        self.index
            .cell(east_m, north_m)
            .iter()
            .filter_map(|&id| self.shapes.get(id as usize))
    }

    /// Summed relief of all craters at (east, north), m.
    #[inline]
    pub fn relief_m(&self, east_m: f64, north_m: f64) -> f64 {
        self.cell_shapes(east_m, north_m)
            .map(|s| s.relief_m(east_m, north_m))
            .sum()
    }

    /// Summed relief, m, and its gradient (d/d east, d/d north).
    #[inline]
    pub fn relief_gradient(&self, east_m: f64, north_m: f64) -> (f64, f64, f64) {
        let mut out = (0.0, 0.0, 0.0);
        for s in self.cell_shapes(east_m, north_m) {
            let (h, ge, gn) = s.relief_gradient(east_m, north_m);
            out.0 += h;
            out.1 += ge;
            out.2 += gn;
        }
        out
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;

    fn crater(e: f64, n: f64, d: f64) -> Crater {
        Crater::fresh(e, n, d)
    }

    #[test]
    fn profile_has_floor_rim_and_ends_at_three_radii() {
        let c = crater(10.0, -5.0, 40.0);
        assert!(
            (c.relief_m(10.0, -5.0) + 6.4).abs() < 1e-12,
            "floor 0.16 D below the plain, 0.2 D below the rim"
        );
        assert!(
            (c.relief_m(30.0, -5.0) - 1.6).abs() < 1e-9,
            "rim 0.04 D high"
        );
        assert!((c.relief_m(10.0, 15.0) - 1.6).abs() < 1e-9);
        assert_eq!(c.relief_m(70.0, -5.0), 0.0);
        assert_eq!(c.relief_m(100.0, 100.0), 0.0);
        // Ejecta thins as rho^-3: at 2 radii an eighth of the rim.
        let at2 = c.relief_m(50.0, -5.0) / 1.6;
        assert!((at2 - 0.125).abs() < 1e-12, "{at2}");
        let at1_5 = c.relief_m(40.0, -5.0) / 1.6;
        assert!((at1_5 - 1.5f64.powi(-3)).abs() < 1e-12, "{at1_5}");
        // Continuous across the crest and the outer edge.
        for edge in [30.0, 70.0] {
            let inside = c.relief_m(edge - 1e-7, -5.0);
            let outside = c.relief_m(edge + 1e-7, -5.0);
            assert!((inside - outside).abs() < 1e-5);
        }
        // Monotone inside the bowl, then down the flank.
        let mut last = f64::NEG_INFINITY;
        for i in 0..=20 {
            let h = c.relief_m(10.0 + f64::from(i), -5.0);
            assert!(h > last);
            last = h;
        }
        for i in 21..=59 {
            let h = c.relief_m(10.0 + f64::from(i), -5.0);
            assert!(h < last);
            last = h;
        }
    }

    #[test]
    fn degraded_crater_is_shallow_with_a_soft_rim() {
        let c = Crater {
            depth_to_diameter: 0.08,
            degraded: true,
            ..crater(0.0, 0.0, 40.0)
        };
        assert!((c.rim_height_m() - 0.016 * 40.0).abs() < 1e-12);
        assert!((c.relief_m(0.0, 0.0) + c.floor_depth_m()).abs() < 1e-12);
        assert!((c.relief_m(20.0, 0.0) - c.rim_height_m()).abs() < 1e-12);
        // Zero slope at the crest on both sides: a rounded rim.
        let (_, g_in, _) = c.relief_gradient(20.0 - 1e-6, 0.0);
        let (_, g_out, _) = c.relief_gradient(20.0 + 1e-6, 0.0);
        assert!(g_in.abs() < 1e-5 && g_out.abs() < 1e-5, "{g_in} {g_out}");
    }

    #[test]
    fn gradients_match_finite_differences() {
        for c in [
            crater(3.0, 4.0, 30.0),
            Crater {
                depth_to_diameter: 0.1,
                degraded: true,
                ..crater(3.0, 4.0, 30.0)
            },
        ] {
            let shape = CraterShape::from(&c);
            for i in 0..400 {
                let (e, n) = (3.0 + f64::from(i) * 0.123, 4.0 - f64::from(i) * 0.071);
                let (h, ge, gn) = c.relief_gradient(e, n);
                assert_eq!(h, c.relief_m(e, n));
                let d = 1e-6;
                let fe = (c.relief_m(e + d, n) - c.relief_m(e - d, n)) / (2.0 * d);
                let fnn = (c.relief_m(e, n + d) - c.relief_m(e, n - d)) / (2.0 * d);
                assert!(
                    (fe - ge).abs() < 1e-4 && (fnn - gn).abs() < 1e-4,
                    "{c:?} at {i}"
                );
                assert!(ge.hypot(gn) <= shape.max_slope() + 1e-9);
            }
        }
    }

    #[test]
    fn power_law_inverse_cdf_round_trips() {
        for b in [0.0, 1.0, 2.0, 3.2] {
            for i in 0..=100 {
                let u = f64::from(i) / 100.0;
                let d = diameter_from_uniform(u, 2.0, 80.0, b);
                assert!((2.0..=80.0).contains(&d));
                assert!(
                    (cumulative_fraction(d, 2.0, 80.0, b) - u).abs() < 1e-9,
                    "{b} {u}"
                );
            }
        }
    }

    #[test]
    fn index_finds_the_same_relief_as_a_scan_of_all_craters() {
        let craters = vec![
            crater(0.0, 0.0, 30.0),
            crater(20.0, 5.0, 10.0),
            Crater {
                depth_to_diameter: 0.05,
                degraded: true,
                ..crater(-100.0, 80.0, 60.0)
            },
            crater(150.0, -150.0, 5.0),
        ];
        let field = CraterField::new(craters.clone(), 16.0);
        for i in -60..60 {
            for j in -60..60 {
                let (e, n) = (f64::from(i) * 3.1, f64::from(j) * 3.3);
                let scan: f64 = craters.iter().map(|c| c.relief_m(e, n)).sum();
                assert!((field.relief_m(e, n) - scan).abs() < 1e-12, "at ({e}, {n})");
                assert!((field.relief_gradient(e, n).0 - scan).abs() < 1e-12);
            }
        }
        assert!(field.relief_m(f64::NAN, 0.0) == 0.0);
        assert!(field.max_relief_m() >= 30.0 * RIM_TO_DIAMETER);
    }

    #[test]
    fn empty_field_is_flat() {
        let field = CraterField::new(Vec::new(), 64.0);
        assert_eq!(field.relief_m(0.0, 0.0), 0.0);
        assert_eq!(field.max_relief_m(), 0.0);
    }
}
