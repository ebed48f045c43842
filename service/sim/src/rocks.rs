//! Rocks from Golombek's rock-abundance model, and a bucket index for fast height queries.
//!
//! Golombek & Rapp (1997), Golombek et al. (2003): the cumulative fractional area covered by
//! rocks of diameter `>= D` is `F(D) = k exp(-q D)`, with `q = 1.79 + 0.152 / k` (D in metres)
//! and `k` the total rock abundance (a few per cent on typical plains). The number of rocks per
//! square metre with diameters in `[D, D + dD]` follows as `n(D) = k q exp(-q D) / (pi D^2 / 4)`.
//! Rocks between `D_min` and `D_max` are drawn from that density (rejection from a `D^-2`
//! proposal) and placed uniformly at random.
//!
//! Each rock is a paraboloid cap `h = H (1 - (r / R)^2)` of diameter `D = 2R` and height
//! `H = height_to_diameter * D` (about `D / 2` for lunar and Martian rocks): round-topped, its
//! flank meets the ground at the steepest slope `2 H / R` (63 degrees for `H = D / 2`), which
//! keeps the surface Lipschitz, so ray marching stays safe (see [`crate::raycast`]).
//! Overlapping rocks merge (the higher cap wins), and the rock layer sits on the smooth ground.

use rand::Rng;

use crate::bucket_grid::BucketGrid;
use rand_chacha::ChaCha8Rng;

/// The rock population.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RockParams {
    /// Total rock abundance `k`, the fraction of the area covered by rocks of any size, in
    /// (0, 0.5].
    pub abundance_k: f64,
    pub diameter_min_m: f64,
    pub diameter_max_m: f64,
    /// Rock height over diameter, in (0, 1].
    pub height_to_diameter: f64,
}

impl Default for RockParams {
    fn default() -> Self {
        RockParams {
            abundance_k: 0.02,
            diameter_min_m: 0.1,
            diameter_max_m: 2.0,
            height_to_diameter: 0.5,
        }
    }
}

impl RockParams {
    /// Golombek's `q = 1.79 + 0.152 / k`, 1/m.
    pub fn q_per_m(&self) -> f64 {
        golombek_q(self.abundance_k)
    }

    /// `F(D) = k exp(-q D)`: the fraction of the area covered by rocks of diameter `>= D`
    /// (of any size, not truncated at `diameter_max_m`).
    pub fn cumulative_area_fraction(&self, diameter_m: f64) -> f64 {
        self.abundance_k * (-self.q_per_m() * diameter_m).exp()
    }

    /// Expected number of rocks per square metre with diameters in `[diameter_min_m,
    /// diameter_max_m]`.
    pub fn rocks_per_m2(&self) -> f64 {
        let (a, b) = (self.diameter_min_m, self.diameter_max_m);
        if !(a > 0.0 && b > a) {
            return 0.0;
        }
        // Simpson on a log grid: n(D) dD = n(D) D dln D.
        let steps = 2000;
        let (la, lb) = (a.ln(), b.ln());
        let h = (lb - la) / f64::from(steps);
        let f = |l: f64| {
            let d = l.exp();
            self.number_density_per_m3(d) * d
        };
        let mut sum = f(la) + f(lb);
        for i in 1..steps {
            let w = if i % 2 == 1 { 4.0 } else { 2.0 };
            sum += w * f(la + f64::from(i) * h);
        }
        sum * h / 3.0
    }

    /// `n(D)`: rocks per square metre per metre of diameter.
    pub fn number_density_per_m3(&self, diameter_m: f64) -> f64 {
        let q = self.q_per_m();
        let area = std::f64::consts::PI * diameter_m * diameter_m / 4.0;
        self.abundance_k * q * (-q * diameter_m).exp() / area
    }
}

/// Golombek's `q(k) = 1.79 + 0.152 / k`, 1/m.
pub fn golombek_q(k: f64) -> f64 {
    1.79 + 0.152 / k
}

/// One rock, map frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rock {
    pub centre_east_m: f64,
    pub centre_north_m: f64,
    pub diameter_m: f64,
    pub height_m: f64,
}

/// Most rocks one terrain holds (the expected count is capped at this).
pub const MAX_ROCKS: f64 = 5.0e6;

/// Draws the rocks of `params` in `[-half_extent_m, half_extent_m]^2` (params already valid).
pub(crate) fn sample_rocks(
    rng: &mut ChaCha8Rng,
    params: &RockParams,
    half_extent_m: f64,
) -> Vec<Rock> {
    let half = half_extent_m.abs();
    let area = 4.0 * half * half;
    let expected = params.rocks_per_m2() * area;
    if !(expected.is_finite() && expected >= 0.5) {
        return Vec::new();
    }
    let count = expected.min(MAX_ROCKS).round() as usize;
    let (d_min, d_max) = (params.diameter_min_m, params.diameter_max_m);
    let q = params.q_per_m();
    let (inv_lo, inv_hi) = (1.0 / d_min, 1.0 / d_max);
    let mut rocks = Vec::with_capacity(count);
    while rocks.len() < count {
        // Proposal ~ D^-2 on [d_min, d_max], accepted with exp(-q (D - d_min)) <= 1.
        let u: f64 = rng.random();
        let d = (1.0 / (inv_lo - u * (inv_lo - inv_hi)))
            .max(d_min)
            .min(d_max);
        let accept: f64 = rng.random();
        if accept >= (-q * (d - d_min)).exp() {
            continue;
        }
        rocks.push(Rock {
            centre_east_m: rng.random_range(-half..=half),
            centre_north_m: rng.random_range(-half..=half),
            diameter_m: d,
            height_m: params.height_to_diameter * d,
        });
    }
    rocks
}

/// A rock in the hot-path form.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RockShape {
    east_m: f64,
    north_m: f64,
    radius_sq_m2: f64,
    /// `H / R^2`.
    curvature: f64,
    height_m: f64,
}

impl RockShape {
    #[inline]
    fn height_at(&self, de: f64, dn: f64) -> f64 {
        self.height_m - self.curvature * (de * de + dn * dn)
    }
}

/// Rocks bucketed on a square grid: each cell holds copies of the rocks whose disc meets it.
#[derive(Debug, Clone)]
pub struct RockField {
    rocks: Vec<Rock>,
    /// Copies of the rock shapes per cell (inline, for cache-friendly queries).
    index: BucketGrid<RockShape>,
    max_height_m: f64,
    max_slope: f64,
    min_diameter_m: f64,
}

/// Most cells a rock index may have (the cell grows beyond this).
const MAX_CELLS: f64 = 16.0e6;

impl RockField {
    pub fn new(rocks: Vec<Rock>) -> Self {
        let mut west = f64::INFINITY;
        let mut south = f64::INFINITY;
        let mut east = f64::NEG_INFINITY;
        let mut north = f64::NEG_INFINITY;
        let mut max_d: f64 = 0.0;
        let mut min_d = f64::INFINITY;
        let mut max_height_m: f64 = 0.0;
        let mut max_slope: f64 = 0.0;
        for r in &rocks {
            let rad = r.diameter_m / 2.0;
            west = west.min(r.centre_east_m - rad);
            south = south.min(r.centre_north_m - rad);
            east = east.max(r.centre_east_m + rad);
            north = north.max(r.centre_north_m + rad);
            max_d = max_d.max(r.diameter_m);
            min_d = min_d.min(r.diameter_m);
            max_height_m = max_height_m.max(r.height_m);
            if rad > 0.0 {
                max_slope = max_slope.max(2.0 * r.height_m / rad);
            }
        }
        if rocks.is_empty() || !(east > west && north > south) {
            (west, south, east, north) = (0.0, 0.0, 1.0, 1.0);
            min_d = 0.0;
        }
        let (w, h) = (east - west, north - south);
        let cell = max_d.max(0.25).max((w * h / MAX_CELLS).sqrt());
        let cols = ((w / cell).ceil() as usize).max(1);
        let rows = ((h / cell).ceil() as usize).max(1);
        let empty = RockShape {
            east_m: 0.0,
            north_m: 0.0,
            radius_sq_m2: 0.0,
            curvature: 0.0,
            height_m: 0.0,
        };
        let index = BucketGrid::build(
            (west, south),
            cell,
            (cols, rows),
            &rocks,
            |r| (r.centre_east_m, r.centre_north_m, r.diameter_m / 2.0),
            |_, r| {
                let rad = (r.diameter_m / 2.0).max(1e-9);
                RockShape {
                    east_m: r.centre_east_m,
                    north_m: r.centre_north_m,
                    radius_sq_m2: rad * rad,
                    curvature: r.height_m / (rad * rad),
                    height_m: r.height_m,
                }
            },
            empty,
        );
        RockField {
            rocks,
            index,
            max_height_m,
            max_slope,
            min_diameter_m: min_d,
        }
    }

    pub fn rocks(&self) -> &[Rock] {
        &self.rocks
    }

    /// No rock is taller than this, m.
    pub fn max_height_m(&self) -> f64 {
        self.max_height_m
    }

    /// No rock flank is steeper than this (rise over run).
    pub fn max_slope(&self) -> f64 {
        self.max_slope
    }

    /// The smallest rock diameter, m (0 without rocks).
    pub fn min_diameter_m(&self) -> f64 {
        self.min_diameter_m
    }

    #[inline]
    fn cell(&self, east_m: f64, north_m: f64) -> &[RockShape] {
        self.index.cell(east_m, north_m)
    }

    /// Height of the rock layer above the ground at (east, north), m (0 off the rocks).
    #[inline]
    pub fn height_m(&self, east_m: f64, north_m: f64) -> f64 {
        let mut best: f64 = 0.0;
        for s in self.cell(east_m, north_m) {
            let h = s.height_at(east_m - s.east_m, north_m - s.north_m);
            best = best.max(h);
        }
        best
    }

    /// Height of the rock layer, m, and its gradient (d/d east, d/d north).
    #[inline]
    pub fn height_gradient(&self, east_m: f64, north_m: f64) -> (f64, f64, f64) {
        let mut best = (0.0, 0.0, 0.0);
        for s in self.cell(east_m, north_m) {
            let (de, dn) = (east_m - s.east_m, north_m - s.north_m);
            let h = s.height_at(de, dn);
            if h > best.0 {
                let k = -2.0 * s.curvature;
                best = (h, k * de, k * dn);
            }
        }
        best
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Generated rocks of diameter >= D cover `k exp(-q D)` of the area (less the sliver above
    /// `D_max`), checked at a few diameters over 0.25 km²: within 4 standard errors of the
    /// compound-Poisson sampling noise (`sqrt(sum a^2) / sum a`, a few per cent) and never more
    /// than 10 % off.
    #[test]
    fn rock_population_follows_golombek() {
        for (seed, k, half, checks) in [
            (1u64, 0.02, 250.0, [0.1, 0.2, 0.3, 0.4]),
            (2, 0.08, 250.0, [0.1, 0.3, 0.5, 0.7]),
        ] {
            let params = RockParams {
                abundance_k: k,
                ..RockParams::default()
            };
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let rocks = sample_rocks(&mut rng, &params, half);
            let area = 4.0 * half * half;
            assert!(
                (rocks.len() as f64 / (params.rocks_per_m2() * area) - 1.0).abs() < 1e-3,
                "count"
            );
            for d in checks {
                let areas: Vec<f64> = rocks
                    .iter()
                    .filter(|r| r.diameter_m >= d)
                    .map(|r| std::f64::consts::PI * r.diameter_m * r.diameter_m / 4.0)
                    .collect();
                let total: f64 = areas.iter().sum();
                let se = areas.iter().map(|a| a * a).sum::<f64>().sqrt() / total;
                let got = total / area;
                let want = params.cumulative_area_fraction(d)
                    - params.cumulative_area_fraction(params.diameter_max_m);
                let rel = got / want - 1.0;
                println!(
                    "k {k}: F({d}) generated {got:.6} model {want:.6} ({} rocks, rel {rel:+.4}, se {se:.4})",
                    areas.len()
                );
                assert!(areas.len() > 300, "{} rocks >= {d}", areas.len());
                assert!(
                    rel.abs() < 4.0 * se && rel.abs() < 0.1,
                    "k {k} D {d}: {got} vs {want}"
                );
            }
            for r in &rocks {
                assert!((0.1..=2.0).contains(&r.diameter_m));
                assert!((r.height_m - 0.5 * r.diameter_m).abs() < 1e-12);
                assert!(r.centre_east_m.abs() <= half && r.centre_north_m.abs() <= half);
            }
        }
    }

    #[test]
    fn q_and_density_are_golombeks() {
        let p = RockParams::default();
        assert!((p.q_per_m() - (1.79 + 0.152 / 0.02)).abs() < 1e-12);
        // -dF/dD = n(D) * pi D^2 / 4.
        let d = 0.37;
        let h = 1e-6;
        let dfdd =
            (p.cumulative_area_fraction(d + h) - p.cumulative_area_fraction(d - h)) / (2.0 * h);
        let n_area = p.number_density_per_m3(d) * std::f64::consts::PI * d * d / 4.0;
        assert!((dfdd + n_area).abs() < 1e-6 * n_area.abs());
    }

    #[test]
    fn index_matches_a_scan_and_gradient_matches_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let params = RockParams {
            abundance_k: 0.2,
            ..RockParams::default()
        };
        let rocks = sample_rocks(&mut rng, &params, 10.0);
        let field = RockField::new(rocks.clone());
        assert!((field.max_slope() - 2.0).abs() < 1e-9);
        for i in 0..120 {
            for j in 0..120 {
                let (e, n) = (f64::from(i) * 0.173 - 10.3, f64::from(j) * 0.169 - 10.1);
                let scan = rocks
                    .iter()
                    .map(|r| {
                        let rad = r.diameter_m / 2.0;
                        let rho2 = ((e - r.centre_east_m).powi(2) + (n - r.centre_north_m).powi(2))
                            / (rad * rad);
                        r.height_m * (1.0 - rho2)
                    })
                    .fold(0.0, f64::max);
                assert!((field.height_m(e, n) - scan).abs() < 1e-12, "({e}, {n})");
                let (h, ge, gn) = field.height_gradient(e, n);
                assert_eq!(h, field.height_m(e, n));
                let d = 1e-7;
                let fe = (field.height_m(e + d, n) - field.height_m(e - d, n)) / (2.0 * d);
                if h > 1e-3 && (fe - ge).abs() > 1e-4 {
                    // Only where two rocks' caps meet (a crease) may they differ.
                    let fl = (field.height_m(e + 1e-4, n) - h) / 1e-4;
                    let fr = (h - field.height_m(e - 1e-4, n)) / 1e-4;
                    assert!((fl - fr).abs() > 1e-3, "({e}, {n}) {fe} vs {ge}");
                }
                assert!(ge.hypot(gn) <= field.max_slope() + 1e-9);
            }
        }
        assert_eq!(field.height_m(f64::NAN, 0.0), 0.0);
        assert_eq!(field.height_m(1e6, 0.0), 0.0);
    }

    #[test]
    fn no_rocks_is_flat() {
        let field = RockField::new(Vec::new());
        assert_eq!(field.height_gradient(0.0, 0.0), (0.0, 0.0, 0.0));
        assert_eq!(field.max_height_m(), 0.0);
    }
}
