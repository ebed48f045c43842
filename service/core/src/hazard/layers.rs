//! Every hazard layer of one DEM for one lander, and the per-cell verdict.
//!
//! # Layers (row-major on the DEM's grid; NaN where unknown)
//!
//! | name | unit | what |
//! |---|---|---|
//! | `slope` | deg | Horn 3x3 slope, as `gdaldem slope` |
//! | `tilt` | deg | tilt of the plane fitted over the footprint disc |
//! | `roughness` | m | RMS residual from that plane |
//! | `roughness_max` | m | largest \|residual\| from that plane |
//! | `step` | m | largest height jump to an 8-neighbour beyond what `max_tilt_deg` allows |
//! | `relief` | m | the cell above (+) or below (−) the footprint plane: rocks, pits |
//! | `curvature` | 1/m | mean curvature of the footprint's quadratic fit (> 0 bowl, < 0 mound) |
//! | `clearance` | m | body clearance over the fitted plane: `clearance_m` − the highest ground under the body disc |
//! | `hazard` | 0/1 | a hazard cell: unknown, a step or a relief above `max_step_m` |
//! | `hazard_distance` | m | exact Euclidean distance to the nearest hazard cell or the map's edge |
//! | `leg_tilt` | deg | resting tilt on the legs at the first allowed yaw within the limits (else the best yaw) |
//! | `leg_strain` | 1 | largest leg strain at that yaw (> 1: over-strained) |
//! | `leg_yaw` | deg | that yaw |
//! | `safe` | 0/1 | the cell passes every check below |
//! | `safety` | 1 | probability that it does, given the DEM's per-cell sigma |
//! | `illumination` | 1 | fraction of the given sun positions that light the cell |
//!
//! A cell is **safe** when its footprint is known, the fitted tilt is within `max_tilt_deg`,
//! no hazard cell lies within `footprint_radius_m + keep_out_m`, the body clears the fitted
//! plane, and at some allowed yaw the lander rests within `max_tilt_deg` with no leg
//! over-strained ([`super::legs`]). The leg layers are evaluated only where the other checks
//! pass (NaN elsewhere): that is where they can change the verdict.
//!
//! # Safety probability
//!
//! With a per-cell 1-sigma for the DEM, each margin becomes a Gaussian z-score, with the
//! footprint's RMS sigma s (a box mean of sigma² over the footprint's bounding square):
//! tilt `(tan max_tilt − |g|)/(s/√Σdx²)`, legs `(1 − strain)·max_step/(s√2)`, leg tilt
//! `(tan max_tilt − tan leg_tilt)/(s/R)`, clearance `clearance/s`. Safety is the product of
//! their normal CDFs (the margins taken as independent), and 0 where the footprint is unknown
//! or a hazard is too near (those are not uncertain). Without sigma, or where it is 0, each
//! factor is 1 or 0: safety equals `safe`.

// Every index is a cell of the grid (or an 8-neighbour checked against its extent); none
// comes from input values.
#![allow(clippy::indexing_slicing)]

use crate::hazard::footprint::{self, FootprintError};
use crate::hazard::illumination::{self, SunDirection};
use crate::hazard::legs::{self, LegContact, TerrainPlane};
use crate::hazard::slope;
use crate::hazard::{LanderModel, LanderModelError, distance};
use crate::terrain::GridGeometry;

/// A yaw whose worst leg margin is at most this fraction of the limits ends the layer's yaw
/// search (see [`compute`]): 1, the first yaw within the limits. The layer is a screen (is
/// there a yaw?); the site check evaluates every yaw exactly.
pub const QUICK_ENOUGH: f64 = 1.0;

/// Why hazard layers cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HazardError {
    #[error(transparent)]
    Lander(#[from] LanderModelError),
    #[error(transparent)]
    Footprint(#[from] FootprintError),
    #[error("sigma_m has {got} values, but the DEM has {expected}")]
    SigmaLength { got: usize, expected: usize },
    #[error("{0}")]
    Sun(String),
    #[error("the map is smaller than 3 x 3 cells")]
    TooSmall,
}

/// What the hazard layers are computed from.
#[derive(Debug, Clone, Copy)]
pub struct HazardInput<'a> {
    pub elevation_m: &'a [f32],
    pub geometry: &'a GridGeometry,
    /// Per-cell 1-sigma of the DEM, m (None: not known).
    pub sigma_m: Option<&'a [f32]>,
    /// Sun positions for the illumination layer (empty: no illumination layer).
    pub suns: &'a [SunDirection],
}

/// How many cells failed each check (a cell counts under its first failure, in this order).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct CheckCounts {
    pub cells: usize,
    pub unknown: usize,
    pub too_steep: usize,
    pub near_hazard: usize,
    pub no_clearance: usize,
    pub legs: usize,
    pub safe: usize,
}

impl CheckCounts {
    /// Adds the counts of another part of the grid.
    fn add(&mut self, other: &CheckCounts) {
        self.cells += other.cells;
        self.unknown += other.unknown;
        self.too_steep += other.too_steep;
        self.near_hazard += other.near_hazard;
        self.no_clearance += other.no_clearance;
        self.legs += other.legs;
        self.safe += other.safe;
    }

    /// Why no cell is safe, in words, the most common failure first.
    pub fn reasons(&self, lander: &LanderModel) -> Vec<String> {
        let mut out: Vec<(usize, String)> = vec![
            (
                self.unknown,
                format!(
                    "{} of {} cells: the footprint holds unknown ground or leaves the map",
                    self.unknown, self.cells
                ),
            ),
            (
                self.too_steep,
                format!(
                    "{} cells: footprint tilt above max_tilt_deg = {}",
                    self.too_steep, lander.max_tilt_deg
                ),
            ),
            (
                self.near_hazard,
                format!(
                    "{} cells: a hazard (step or relief above max_step_m = {} m) within footprint_radius_m + keep_out_m = {} m",
                    self.near_hazard,
                    lander.max_step_m,
                    lander.footprint_radius_m + lander.keep_out_m
                ),
            ),
            (
                self.no_clearance,
                format!(
                    "{} cells: ground under the body higher than clearance_m = {} m",
                    self.no_clearance, lander.clearance_m
                ),
            ),
            (
                self.legs,
                format!(
                    "{} cells: at no allowed yaw do the legs rest within the tilt limit without over-strain",
                    self.legs
                ),
            ),
        ];
        out.sort_by_key(|a| std::cmp::Reverse(a.0));
        out.into_iter()
            .filter(|(n, _)| *n > 0)
            .map(|(_, s)| s)
            .collect()
    }
}

/// All layers of one DEM. See the module docs for each.
#[derive(Debug, Clone, PartialEq)]
pub struct HazardLayers {
    pub geometry: GridGeometry,
    pub elevation_m: Vec<f32>,
    pub slope_deg: Vec<f32>,
    pub fit: footprint::FootprintFit,
    pub step_m: Vec<f32>,
    pub relief_m: Vec<f32>,
    pub clearance_m: Vec<f32>,
    /// The height each leg pad rests at, centred on each cell, m.
    pub pad_height_m: Vec<f32>,
    pub hazard: Vec<bool>,
    pub hazard_distance_m: Vec<f32>,
    pub leg_tilt_deg: Vec<f32>,
    pub leg_strain: Vec<f32>,
    pub leg_yaw_deg: Vec<f32>,
    pub safe: Vec<bool>,
    pub safety: Vec<f32>,
    /// Footprint RMS sigma, m (0 without a sigma layer).
    pub footprint_sigma_m: Vec<f32>,
    pub illumination: Option<Vec<f32>>,
    /// Each sun position's shadow map (1 lit, 0 shadowed, NaN unknown).
    pub sun_lit: Vec<(SunDirection, Vec<f32>)>,
    pub counts: CheckCounts,
}

/// The layer names [`HazardLayers::layer`] answers, with their units.
pub const LAYERS: &[(&str, &str)] = &[
    ("elevation", "m"),
    ("slope", "deg"),
    ("tilt", "deg"),
    ("roughness", "m"),
    ("roughness_max", "m"),
    ("step", "m"),
    ("relief", "m"),
    ("curvature", "1/m"),
    ("clearance", "m"),
    ("hazard", "1"),
    ("hazard_distance", "m"),
    ("leg_tilt", "deg"),
    ("leg_strain", "1"),
    ("leg_yaw", "deg"),
    ("safe", "1"),
    ("safety", "1"),
    ("illumination", "1"),
];

fn mask(values: &[bool]) -> Vec<f32> {
    values.iter().map(|&b| f32::from(u8::from(b))).collect()
}

impl HazardLayers {
    /// The named layer (see [`LAYERS`]), or None when it is not computed (`illumination`
    /// without a sun) or the name is unknown.
    pub fn layer(&self, name: &str) -> Option<Vec<f32>> {
        Some(match name {
            "elevation" => self.elevation_m.clone(),
            "slope" => self.slope_deg.clone(),
            "tilt" => self.fit.tilt_deg.clone(),
            "roughness" => self.fit.rms_m.clone(),
            "roughness_max" => self.fit.max_abs_residual_m.clone(),
            "step" => self.step_m.clone(),
            "relief" => self.relief_m.clone(),
            "curvature" => self.fit.curvature_per_m.clone(),
            "clearance" => self.clearance_m.clone(),
            "hazard" => mask(&self.hazard),
            "hazard_distance" => self.hazard_distance_m.clone(),
            "leg_tilt" => self.leg_tilt_deg.clone(),
            "leg_strain" => self.leg_strain.clone(),
            "leg_yaw" => self.leg_yaw_deg.clone(),
            "safe" => mask(&self.safe),
            "safety" => self.safety.clone(),
            "illumination" => self.illumination.clone()?,
            _ => return None,
        })
    }

    /// The pad height under an offset (east, north) from cell (row, col), bilinear; None on
    /// unknown ground or off the map.
    pub fn pad_height_at(&self, row: usize, col: usize, east_m: f64, north_m: f64) -> Option<f64> {
        let g = &self.geometry;
        pad_height(&self.pad_height_m, g, row, col, east_m, north_m)
    }

    /// The lander resting at cell `index` and `yaw_deg`; None where the footprint or a pad
    /// is unknown.
    pub fn rest_at(&self, lander: &LanderModel, index: usize, yaw_deg: f64) -> Option<LegContact> {
        let (row, col) = (index / self.geometry.cols, index % self.geometry.cols);
        let terrain = TerrainPlane {
            centre_m: f64::from(*self.fit.plane_m.get(index)?),
            gradient: (
                f64::from(*self.fit.gradient_east.get(index)?),
                f64::from(*self.fit.gradient_north.get(index)?),
            ),
        };
        if !terrain.centre_m.is_finite() {
            return None;
        }
        legs::rest(lander, yaw_deg.to_radians(), &terrain, |e, n| {
            self.pad_height_at(row, col, e, n)
        })
    }
}

/// [`HazardLayers::pad_height_at`] on the pad heights `pads` of grid `g`.
fn pad_height(
    pads: &[f32],
    g: &GridGeometry,
    row: usize,
    col: usize,
    east_m: f64,
    north_m: f64,
) -> Option<f64> {
    let c = col as f64 + east_m / g.cell_size_m;
    let r = row as f64 - north_m / g.cell_size_m;
    bilinear(pads, g.rows, g.cols, r, c)
}

/// Bilinear sample at fractional (row, col); None off the grid or next to an unknown cell.
fn bilinear(values: &[f32], rows: usize, cols: usize, r: f64, c: f64) -> Option<f64> {
    if !(r >= 0.0 && c >= 0.0 && r <= (rows - 1) as f64 && c <= (cols - 1) as f64) {
        return None;
    }
    let (r0, c0) = (r.floor() as usize, c.floor() as usize);
    let (r1, c1) = ((r0 + 1).min(rows - 1), (c0 + 1).min(cols - 1));
    let (fr, fc) = (r - r0 as f64, c - c0 as f64);
    let at = |rr: usize, cc: usize| values.get(rr * cols + cc).map(|&v| f64::from(v));
    let v = (1.0 - fr) * ((1.0 - fc) * at(r0, c0)? + fc * at(r0, c1)?)
        + fr * ((1.0 - fc) * at(r1, c0)? + fc * at(r1, c1)?);
    v.is_finite().then_some(v)
}

/// The standard normal CDF (Abramowitz and Stegun 7.1.26 for erfc, |error| < 1.5e-7).
pub fn normal_cdf(z: f64) -> f64 {
    if z.is_nan() {
        return 0.0;
    }
    let x = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erfc = poly * (-x * x).exp();
    if z >= 0.0 {
        1.0 - 0.5 * erfc
    } else {
        0.5 * erfc
    }
}

/// P(margin > 0) for a Gaussian margin of 1-sigma `sigma` (an indicator when sigma is 0).
fn probability(margin: f64, sigma: f64) -> f64 {
    if !margin.is_finite() {
        return if margin == f64::INFINITY { 1.0 } else { 0.0 };
    }
    if sigma > 0.0 {
        normal_cdf(margin / sigma)
    } else if margin >= 0.0 {
        1.0
    } else {
        0.0
    }
}

/// Largest height jump from each cell to a cell up to two apart (the 8 neighbours, the cells two
/// away along rows, columns and diagonals, and the knight's moves) beyond what a `max_tilt`
/// slope gives over that distance, m (0 when none; NaN on an unknown cell).
#[cfg(test)]
fn steps(z: &[f32], g: &GridGeometry, tan_tilt: f64) -> Vec<f32> {
    let no_relief = vec![f32::NAN; z.len()];
    steps_and_hazard(z, g, tan_tilt, &no_relief, f32::INFINITY).0
}

/// [`steps`], and the hazard cells: unknown, a step or a |relief| above `max_step`.
fn steps_and_hazard(
    z: &[f32],
    g: &GridGeometry,
    tan_tilt: f64,
    relief: &[f32],
    max_step: f32,
) -> (Vec<f32>, Vec<bool>) {
    crate::simd::widest(Steps {
        z,
        g,
        tan_tilt,
        relief,
        max_step,
    })
}

/// [`steps_and_hazard`], run with the widest vectors ([`crate::simd`]).
struct Steps<'a> {
    z: &'a [f32],
    g: &'a GridGeometry,
    tan_tilt: f64,
    relief: &'a [f32],
    max_step: f32,
}

impl crate::simd::Kernel for Steps<'_> {
    type Output = (Vec<f32>, Vec<bool>);

    #[inline(always)]
    fn run(self) -> (Vec<f32>, Vec<bool>) {
        steps_kernel(self.z, self.g, self.tan_tilt, self.relief, self.max_step)
    }
}

/// The larger of `o` and `j`, keeping `o` when `j` is NaN.
#[inline(always)]
fn raise(o: &mut f32, j: f32) {
    *o = if j > *o { j } else { *o };
}

#[inline(always)]
fn steps_kernel(
    z: &[f32],
    g: &GridGeometry,
    tan_tilt: f64,
    relief: &[f32],
    max_step: f32,
) -> (Vec<f32>, Vec<bool>) {
    let (rows, cols) = (g.rows, g.cols);
    let n = rows * cols;
    let (z, relief) = (&z[..n], &relief[..n]);
    let straight = (g.cell_size_m * tan_tilt) as f32;
    let diagonal = (g.cell_size_m * std::f64::consts::SQRT_2 * tan_tilt) as f32;
    // A jump is symmetric: each neighbour pair is visited once (east, south, south-east,
    // south-west) and counts for both cells. A pair with an unknown cell gives NaN, which the
    // comparisons ignore. Pairs one and two cells apart (a steep face can split its rise over
    // two jumps). The maximum does not depend on the order of the pairs, so they are taken row
    // by row: row `r` gets its last pair at row `r`, with its jumps kept in a ring of three
    // rows (r, r + 1, r + 2) that stays in the cache.
    let at = |d: f64| (g.cell_size_m * d * tan_tilt) as f32;
    let (knight, two, two_diag) = (at(5f64.sqrt()), at(2.0), at(2.0 * std::f64::consts::SQRT_2));
    let pairs = [
        (0usize, 1isize, straight),
        (1, 0, straight),
        (1, 1, diagonal),
        (1, -1, diagonal),
        (0, 2, two),
        (2, 0, two),
        (2, 2, two_diag),
        (2, -2, two_diag),
        (1, 2, knight),
        (1, -2, knight),
        (2, 1, knight),
        (2, -1, knight),
    ];
    let mut ring = [vec![0.0f32; cols], vec![0.0f32; cols], vec![0.0f32; cols]];
    let mut jump = vec![0.0f32; cols];
    let mut step = Vec::with_capacity(n);
    let mut hazard = Vec::with_capacity(n);
    for row in 0..rows {
        let [r0, r1, r2] = &mut ring;
        let (here_row, next, after) = match row % 3 {
            0 => (r0, r1, r2),
            1 => (r1, r2, r0),
            _ => (r2, r0, r1),
        };
        let za = &z[row * cols..(row + 1) * cols];
        for &(dr, dc, allow) in &pairs {
            let reach = dc.unsigned_abs();
            let (c_lo, c_hi) = (
                if dc < 0 { reach } else { 0 },
                cols.saturating_sub(if dc > 0 { reach } else { 0 }),
            );
            if c_hi <= c_lo || row + dr >= rows {
                continue;
            }
            let width = c_hi - c_lo;
            let start = (c_lo as isize + dc) as usize;
            let a = &za[c_lo..c_hi];
            let zb = &z[(row + dr) * cols..(row + dr + 1) * cols];
            let b = &zb[start..start + width];
            if dr == 0 {
                let jump = &mut jump[..width];
                for ((j, &x), &y) in jump.iter_mut().zip(a).zip(b) {
                    *j = (x - y).abs() - allow;
                }
                for (o, &j) in here_row[c_lo..c_hi].iter_mut().zip(&*jump) {
                    raise(o, j);
                }
                for (o, &j) in here_row[start..start + width].iter_mut().zip(&*jump) {
                    raise(o, j);
                }
            } else {
                let there = if dr == 1 { &mut *next } else { &mut *after };
                let here = &mut here_row[c_lo..c_hi];
                let there = &mut there[start..start + width];
                for (((o, p), &x), &y) in here.iter_mut().zip(there.iter_mut()).zip(a).zip(b) {
                    let j = (x - y).abs() - allow;
                    raise(o, j);
                    raise(p, j);
                }
            }
        }
        // Row `row` has all its pairs.
        let rel = &relief[row * cols..(row + 1) * cols];
        step.extend(here_row.iter().zip(za).map(
            |(&s, &zi)| {
                if zi.is_finite() { s } else { f32::NAN }
            },
        ));
        hazard.extend(here_row.iter().zip(za).zip(rel).map(|((&s, &zi), &r)| {
            !zi.is_finite() || s > max_step || (r.is_finite() && r.abs() > max_step)
        }));
        here_row.fill(0.0);
    }
    (step, hazard)
}

/// The mean of the sun positions' shadow maps (None without a sun), summed in their order.
fn mean_lit(sun_lit: &[(SunDirection, Vec<f32>)]) -> Option<Vec<f32>> {
    let ((_, first), rest) = sun_lit.split_first()?;
    let k = sun_lit.len() as f32;
    // The start of a float sum, as `Iterator::sum` takes it.
    let zero: f32 = std::iter::empty::<f32>().sum();
    if rest.is_empty() {
        return Some(first.iter().map(|&v| (zero + v) / k).collect());
    }
    let mut acc: Vec<f32> = first.iter().map(|&v| zero + v).collect();
    for (_, lit) in rest {
        for (a, &v) in acc.iter_mut().zip(lit) {
            *a += v;
        }
    }
    for a in &mut acc {
        *a /= k;
    }
    Some(acc)
}

/// Box mean of sigma² over the (2·reach + 1)² square around each cell (clipped to the map),
/// square-rooted: the footprint's RMS sigma.
fn footprint_sigma(sigma: &[f32], g: &GridGeometry, reach: usize) -> Vec<f32> {
    let (rows, cols) = (g.rows, g.cols);
    let stride = cols + 1;
    let mut sat = vec![0.0f64; (rows + 1) * stride];
    for row in 0..rows {
        let mut run = 0.0;
        for col in 0..cols {
            let s = f64::from(sigma[row * cols + col]);
            run += if s.is_finite() { s * s } else { 0.0 };
            sat[(row + 1) * stride + col + 1] = sat[row * stride + col + 1] + run;
        }
    }
    let mut out = vec![0.0f32; rows * cols];
    for row in 0..rows {
        let (r0, r1) = (row.saturating_sub(reach), (row + reach + 1).min(rows));
        for col in 0..cols {
            let (c0, c1) = (col.saturating_sub(reach), (col + reach + 1).min(cols));
            let sum = sat[r1 * stride + c1] - sat[r0 * stride + c1] - sat[r1 * stride + c0]
                + sat[r0 * stride + c0];
            let n = ((r1 - r0) * (c1 - c0)) as f64;
            out[row * cols + col] = (sum / n).max(0.0).sqrt() as f32;
        }
    }
    out
}

/// Computes every layer of `input` for `lander`.
pub fn compute(input: &HazardInput<'_>, lander: &LanderModel) -> Result<HazardLayers, HazardError> {
    compute_threads(input, lander, 1)
}

/// [`compute`] with the footprint fit, the relief and the verdict, most of the time, on up to
/// `threads` threads (bands of rows), and the hazard cells and their distance beside the
/// slope, pad heights, sigma and shadows (two threads). The layers are the same bit for bit.
pub fn compute_threads(
    input: &HazardInput<'_>,
    lander: &LanderModel,
    threads: usize,
) -> Result<HazardLayers, HazardError> {
    lander.validate()?;
    let g = *input.geometry;
    let z = input.elevation_m;
    footprint::check_len(z, &g)?;
    if g.rows < 3 || g.cols < 3 {
        return Err(HazardError::TooSmall);
    }
    if let Some(s) = input.sigma_m
        && s.len() != z.len()
    {
        return Err(HazardError::SigmaLength {
            got: s.len(),
            expected: z.len(),
        });
    }
    for sun in input.suns {
        sun.validate().map_err(HazardError::Sun)?;
    }
    let n = z.len();
    let cell = g.cell_size_m;
    let tan_tilt = lander.max_tilt_tan();

    let fit = footprint::fit_threads(
        z,
        &g,
        lander.footprint_radius_m,
        lander.body_radius_m,
        threads,
    )?;
    let relief_m =
        footprint::relief_threads(z, &g, lander.footprint_radius_m, &fit.plane_m, threads)?;
    let disc = footprint::Disc::new(
        (lander.footprint_radius_m / cell).max(footprint::MIN_FIT_RADIUS_CELLS),
    );
    // The hazard cells and their distance (a chain: each needs the one before) beside the
    // layers that need only the DEM, on two threads when there are.
    let relief = &relief_m;
    let (chain, independent) = crate::parallel::join(
        threads > 1,
        || -> Result<_, HazardError> {
            let (step_m, hazard) =
                steps_and_hazard(z, &g, tan_tilt, relief, lander.max_step_m as f32);
            let distance_m =
                distance::distance_to_hazard_m(&hazard, &g).ok_or(HazardError::TooSmall)?;
            Ok((step_m, hazard, distance_m))
        },
        || -> Result<_, HazardError> {
            let slope_deg = slope::horn_slope_deg(z, &g).map_err(|_| HazardError::TooSmall)?;
            let pad_height_m = footprint::disc_max(z, &g, lander.pad_radius_m.max(cell * 0.5))?;
            let footprint_sigma_m = input.sigma_m.map(|s| footprint_sigma(s, &g, disc.reach()));
            let mut sun_lit = Vec::with_capacity(input.suns.len());
            for sun in input.suns {
                let lit = illumination::shadows(z, &g, sun).ok_or(HazardError::TooSmall)?;
                sun_lit.push((*sun, lit));
            }
            Ok((slope_deg, pad_height_m, footprint_sigma_m, sun_lit))
        },
    );
    let (step_m, hazard, hazard_distance_m) = chain?;
    let (slope_deg, pad_height_m, footprint_sigma_m, sun_lit) = independent?;
    let illumination = mean_lit(&sun_lit);
    let stencil = legs::LegStencil::new(lander, cell);
    let verdict = verdict(
        &VerdictInput {
            lander,
            g,
            fit: &fit,
            pad_height_m: &pad_height_m,
            hazard_distance_m: &hazard_distance_m,
            footprint_sigma_m: footprint_sigma_m.as_deref(),
            stencil: &stencil,
            sxx_m: (disc.sum_dx2() * cell * cell).max(f64::MIN_POSITIVE),
        },
        threads,
    );
    Ok(HazardLayers {
        geometry: g,
        elevation_m: z.to_vec(),
        slope_deg,
        fit,
        step_m,
        relief_m,
        clearance_m: verdict.clearance_m,
        pad_height_m,
        hazard,
        hazard_distance_m,
        leg_tilt_deg: verdict.leg_tilt_deg,
        leg_strain: verdict.leg_strain,
        leg_yaw_deg: verdict.leg_yaw_deg,
        safe: verdict.safe,
        safety: verdict.safety,
        footprint_sigma_m: footprint_sigma_m.unwrap_or_else(|| vec![0.0; n]),
        illumination,
        sun_lit,
        counts: verdict.counts,
    })
}

/// The per-cell verdict's layers ([`verdict`]).
struct VerdictLayers {
    clearance_m: Vec<f32>,
    leg_tilt_deg: Vec<f32>,
    leg_strain: Vec<f32>,
    leg_yaw_deg: Vec<f32>,
    safe: Vec<bool>,
    safety: Vec<f32>,
    counts: CheckCounts,
}

/// What the per-cell verdict reads ([`verdict`]).
struct VerdictInput<'a> {
    lander: &'a LanderModel,
    g: GridGeometry,
    fit: &'a footprint::FootprintFit,
    pad_height_m: &'a [f32],
    hazard_distance_m: &'a [f32],
    /// The footprint RMS sigma (None: no sigma layer, every margin an indicator).
    footprint_sigma_m: Option<&'a [f32]>,
    stencil: &'a legs::LegStencil,
    /// Σdx² of the footprint disc, m².
    sxx_m: f64,
}

/// How a margin becomes a probability: [`probability`] with the cell's sigma, or (without a
/// sigma layer) the indicator that `probability` is at sigma 0, without a branch.
trait Margins {
    /// Whether every factor is computed at every cell (cheap and branch-free), rather than
    /// only where it is used.
    const EVERYWHERE: bool;
    fn p(margin: f64, sigma: f64) -> f64;
    /// The tilt factor from the squared gradient: `p(tan_tilt − √g2, s / √Σdx²)`.
    fn p_tilt(g2: f64, s: f64, k: &RowConstants) -> f64;
}

/// Sigma 0 everywhere: P(margin ≥ 0) is 1 or 0 (+∞ counts, NaN and −∞ do not).
struct Indicator;

impl Margins for Indicator {
    const EVERYWHERE: bool = true;
    #[inline(always)]
    fn p(margin: f64, _sigma: f64) -> f64 {
        f64::from(u8::from(margin >= 0.0))
    }
    #[inline(always)]
    fn p_tilt(g2: f64, _sigma: f64, k: &RowConstants) -> f64 {
        f64::from(u8::from(g2 <= k.grad2_max))
    }
}

struct Gaussian;

impl Margins for Gaussian {
    const EVERYWHERE: bool = false;
    #[inline(always)]
    fn p(margin: f64, sigma: f64) -> f64 {
        probability(margin, sigma)
    }
    #[inline(always)]
    fn p_tilt(g2: f64, s: f64, k: &RowConstants) -> f64 {
        probability(k.tan_tilt - g2.sqrt(), s / k.sxx_sqrt)
    }
}

/// The verdict of a band of rows, run with the widest vectors ([`crate::simd`]).
struct VerdictKernel<'a>(&'a VerdictInput<'a>, std::ops::Range<usize>);

impl crate::simd::Kernel for VerdictKernel<'_> {
    type Output = VerdictLayers;

    #[inline(always)]
    fn run(self) -> VerdictLayers {
        if self.0.footprint_sigma_m.is_some() {
            verdict_rows::<Gaussian>(self.0, self.1)
        } else {
            verdict_rows::<Indicator>(self.0, self.1)
        }
    }
}

/// The per-cell checks (see the module docs), in the order of [`CheckCounts`], on up to
/// `threads` threads (bands of rows; each cell's verdict is its own, so the layers are the
/// same whatever the split).
fn verdict(input: &VerdictInput<'_>, threads: usize) -> VerdictLayers {
    let bands = crate::parallel::row_bands(0..input.g.rows, threads);
    let mut parts = crate::parallel::on_threads(bands, |rows| {
        crate::simd::widest(VerdictKernel(input, rows))
    })
    .into_iter();
    let Some(mut out) = parts.next() else {
        // No rows (the grid is checked to have some).
        return crate::simd::widest(VerdictKernel(input, 0..input.g.rows));
    };
    for part in parts {
        out.clearance_m.extend_from_slice(&part.clearance_m);
        out.leg_tilt_deg.extend_from_slice(&part.leg_tilt_deg);
        out.leg_strain.extend_from_slice(&part.leg_strain);
        out.leg_yaw_deg.extend_from_slice(&part.leg_yaw_deg);
        out.safe.extend_from_slice(&part.safe);
        out.safety.extend_from_slice(&part.safety);
        out.counts.add(&part.counts);
    }
    out
}

/// One grid row's verdict outputs and scratch.
struct RowBuffers {
    tan: Vec<f64>,
    strain: Vec<f64>,
    clearance: Vec<f32>,
    leg_tilt: Vec<f32>,
    leg_strain: Vec<f32>,
    leg_yaw: Vec<f32>,
    safe: Vec<bool>,
    safety: Vec<f32>,
    /// Cells the row pass leaves to [`redo_cell`]: the yaw search goes on past the first yaw,
    /// or the fast arctangent is too near an f32 rounding boundary. Before the row pass: the
    /// cells for the legs ([`candidates`]).
    redo: Vec<bool>,
    /// Each cell's class ([`row_pass`]).
    code: Vec<u8>,
}

/// Relative error allowed for [`slope::atan_non_negative`] in degrees (it is under 1e-14 rad,
/// so under 3e-14 relative), with a wide margin: where the tilt's f32 could round either way
/// within it, the standard library's arctangent decides, as it always did.
const ATAN_REL_MARGIN: f64 = 1e-12;

#[inline(always)]
fn verdict_rows<P: Margins>(
    input: &VerdictInput<'_>,
    band: std::ops::Range<usize>,
) -> VerdictLayers {
    let lander = input.lander;
    let g = input.g;
    let (rows, cols) = (g.rows, g.cols);
    let n = band.len() * cols;
    let fit = input.fit;
    let tan_tilt = lander.max_tilt_tan();
    // Legs within two cells of the centre are sampled bilinearly (the nearest cell would put
    // several on one cell); farther ones at their nearest cell. Four legs at their nearest
    // cells: the first yaw's (tan, strain) for a whole row at once (most cells that get this
    // far rest within the limits there); the others per cell.
    let bilinear_legs = lander.footprint_radius_m < 2.0 * g.cell_size_m;
    let by_row = !bilinear_legs && lander.leg_count == 4;
    let yaw0 = input.stencil.yaws().first().map_or(f64::NAN, |y| y.0);
    let consts = RowConstants {
        tan_tilt,
        keep_out: (lander.footprint_radius_m + lander.keep_out_m) as f32,
        clearance_limit: lander.clearance_m as f32,
        sxx_sqrt: input.sxx_m.sqrt(),
        max_step: lander.max_step_m,
        radius: lander.footprint_radius_m,
        max_tilt_deg: lander.max_tilt_deg,
        yaw0: yaw0 as f32,
        quick_tan: quick_tan(tan_tilt),
        grad2_max: largest_below(tan_tilt * tan_tilt, |g2| tan_tilt - g2.sqrt() >= 0.0),
    };
    // The first band's layers become the whole grid's ([`verdict`] appends the other bands
    // to them), so they are made that large at once: growing them copied the first band again.
    let capacity = if band.start == 0 { rows * cols } else { n };
    let mut out = VerdictLayers {
        clearance_m: Vec::with_capacity(capacity),
        leg_tilt_deg: Vec::with_capacity(capacity),
        leg_strain: Vec::with_capacity(capacity),
        leg_yaw_deg: Vec::with_capacity(capacity),
        safe: Vec::with_capacity(capacity),
        safety: Vec::with_capacity(capacity),
        counts: CheckCounts {
            cells: n,
            ..CheckCounts::default()
        },
    };
    let mut b = RowBuffers {
        tan: vec![f64::NAN; cols],
        strain: vec![f64::NAN; cols],
        clearance: vec![0.0; cols],
        leg_tilt: vec![0.0; cols],
        leg_strain: vec![0.0; cols],
        leg_yaw: vec![0.0; cols],
        safe: vec![false; cols],
        safety: vec![0.0; cols],
        redo: vec![false; cols],
        code: vec![0; cols],
    };
    for row in band {
        let span = row * cols..(row + 1) * cols;
        let plane_m = &fit.plane_m[span.clone()];
        let ge = &fit.gradient_east[span.clone()];
        let gn = &fit.gradient_north[span.clone()];
        let row_in = RowInput {
            tilt: &fit.tilt_deg[span.clone()],
            body: &fit.body_max_residual_m[span.clone()],
            near_m: &input.hazard_distance_m[span.clone()],
            ge,
            gn,
            sigma: input
                .footprint_sigma_m
                .map_or(&[][..], |s| &s[span.clone()]),
        };
        if by_row {
            candidates(&consts, &row_in, &mut b.redo);
            let plane = legs::RowPlanes {
                centre_m: plane_m,
                gradient_east: ge,
                gradient_north: gn,
            };
            let pads = (input.pad_height_m, rows, cols);
            let done = input.stencil.rest_row(
                0,
                lander,
                pads,
                row,
                &plane,
                &b.redo,
                (&mut b.tan, &mut b.strain),
            );
            if done.is_none() {
                b.tan.fill(f64::NAN);
                b.strain.fill(f64::NAN);
            }
        }
        let [unknown, steep_n, near_n, blocked_n, safe_n, legs_n, redo_n] =
            row_pass::<P>(&consts, &row_in, &mut b);
        debug_assert!(by_row || safe_n + legs_n == 0);
        let counts = &mut out.counts;
        counts.unknown += unknown;
        counts.too_steep += steep_n;
        counts.near_hazard += near_n;
        counts.no_clearance += blocked_n;
        counts.safe += safe_n;
        counts.legs += legs_n;
        if redo_n > 0 {
            for c in 0..cols {
                if b.redo[c] {
                    redo_cell::<P>(input, row, c, by_row, bilinear_legs, &mut b, counts);
                }
            }
        }
        out.clearance_m.extend_from_slice(&b.clearance);
        out.leg_tilt_deg.extend_from_slice(&b.leg_tilt);
        out.leg_strain.extend_from_slice(&b.leg_strain);
        out.leg_yaw_deg.extend_from_slice(&b.leg_yaw);
        out.safe.extend_from_slice(&b.safe);
        out.safety.extend_from_slice(&b.safety);
    }
    out
}

/// The lander's limits as one row pass uses them ([`row_pass`]).
struct RowConstants {
    tan_tilt: f64,
    keep_out: f32,
    clearance_limit: f32,
    sxx_sqrt: f64,
    max_step: f64,
    radius: f64,
    max_tilt_deg: f64,
    yaw0: f32,
    /// The largest tan whose tan / tan_tilt is at most [`QUICK_ENOUGH`].
    quick_tan: f64,
    /// The largest squared gradient g2 with tan_tilt − √g2 ≥ 0.
    grad2_max: f64,
}

/// The largest t with `t / tan_tilt <= QUICK_ENOUGH` (a rounded division is monotonic in t,
/// so `t <= quick_tan(tan_tilt)` is that test without the division), for tan_tilt in (0, 1)
/// ([`LanderModel::validate`]).
fn quick_tan(tan_tilt: f64) -> f64 {
    largest_below(QUICK_ENOUGH * tan_tilt, |t| t / tan_tilt <= QUICK_ENOUGH)
}

/// The largest x where `below(x)` holds, for a `below` that holds up to some x and not beyond
/// (a test on a rounded monotonic function), searched from `guess`, which is a few ulps off.
fn largest_below(guess: f64, below: impl Fn(f64) -> bool) -> f64 {
    let mut x = guess;
    while !below(x) {
        x = x.next_down();
    }
    while below(x.next_up()) {
        x = x.next_up();
    }
    x
}

/// One grid row's inputs to [`row_pass`] (`sigma` empty without a sigma layer).
struct RowInput<'a> {
    tilt: &'a [f32],
    body: &'a [f32],
    near_m: &'a [f32],
    ge: &'a [f32],
    gn: &'a [f32],
    sigma: &'a [f32],
}

/// The verdict of one row's cells, branch-free (for [`Indicator`]) so that it vectorises, with
/// the first yaw's (tan, strain) in `b`: every cell but those it marks in `b.redo`. Returns
/// how many cells it found unknown, too steep, near a hazard, without clearance, safe, failed
/// by the legs, and marked.
#[inline(always)]
fn row_pass<P: Margins>(k: &RowConstants, row: &RowInput<'_>, b: &mut RowBuffers) -> [usize; 7] {
    let cols = row.tilt.len();
    let (tilt, body, near_m) = (&row.tilt[..cols], &row.body[..cols], &row.near_m[..cols]);
    let (ge, gn) = (&row.ge[..cols], &row.gn[..cols]);
    let sigma = if P::EVERYWHERE {
        &[][..]
    } else {
        &row.sigma[..cols]
    };
    let (tan_row, strain_row) = (&b.tan[..cols], &b.strain[..cols]);
    let clearance_out = &mut b.clearance[..cols];
    let (tilt_out, strain_out) = (&mut b.leg_tilt[..cols], &mut b.leg_strain[..cols]);
    let yaw_out = &mut b.leg_yaw[..cols];
    let (safe_out, safety_out) = (&mut b.safe[..cols], &mut b.safety[..cols]);
    let redo_out = &mut b.redo[..cols];
    let code_out = &mut b.code[..cols];
    let tan_tilt = k.tan_tilt;
    for c in 0..cols {
        let s = if P::EVERYWHERE {
            0.0
        } else {
            f64::from(sigma[c])
        };
        let t = tilt[c];
        let clearance = k.clearance_limit - body[c];
        clearance_out[c] = clearance;
        let clearance = f64::from(clearance);
        let known = t.is_finite();
        let steep = known && f64::from(t) > k.max_tilt_deg;
        let close = near_m[c] < k.keep_out;
        let near = known && !steep && close;
        let steep_far = steep && !close;
        let open = known && !steep && !near;
        let blocked = open && clearance <= 0.0;
        let candidate = open && !blocked;
        let (gx, gy) = (f64::from(ge[c]), f64::from(gn[c]));
        let base = if P::EVERYWHERE || steep_far || blocked || candidate {
            P::p_tilt(gx * gx + gy * gy, s, k) * P::p(clearance, s)
        } else {
            0.0
        };
        // The first yaw, when it ends the search.
        let (tan, strain) = (tan_row[c], strain_row[c]);
        // (tan / tan_tilt).max(strain) <= QUICK_ENOUGH, both finite.
        let quick = tan <= k.quick_tan && strain <= QUICK_ENOUGH;
        let deg = slope::atan_non_negative(tan).to_degrees();
        let exact =
            (deg * (1.0 - ATAN_REL_MARGIN)) as f32 == (deg * (1.0 + ATAN_REL_MARGIN)) as f32;
        let fast = candidate && quick && exact;
        let within = tan <= tan_tilt && strain <= 1.0;
        let p_legs = if P::EVERYWHERE || fast {
            P::p((1.0 - strain) * k.max_step, s * std::f64::consts::SQRT_2)
                * P::p(tan_tilt - tan, s / k.radius)
        } else {
            0.0
        };
        tilt_out[c] = if fast { deg as f32 } else { f32::NAN };
        strain_out[c] = if fast { strain as f32 } else { f32::NAN };
        yaw_out[c] = if fast { k.yaw0 } else { f32::NAN };
        safe_out[c] = fast && within;
        safety_out[c] = if fast {
            (base * p_legs) as f32
        } else if steep_far || blocked {
            base as f32
        } else {
            0.0
        };
        redo_out[c] = candidate && !fast;
        // The cell's class, one of the counts in order (each cell is in one).
        code_out[c] = if !known {
            0
        } else if steep {
            1
        } else if near {
            2
        } else if blocked {
            3
        } else if fast && within {
            4
        } else if fast {
            5
        } else {
            6
        };
    }
    let mut counts = [0usize; 7];
    for (class, count) in counts.iter_mut().enumerate() {
        let class = class as u8;
        *count = code_out.iter().map(|&x| u32::from(x == class)).sum::<u32>() as usize;
    }
    counts
}

/// Which cells of a row pass every check but the legs' (into `out`), as [`row_pass`] finds.
#[inline(always)]
// `!(a < b)` as the per-cell checks read (a NaN compares false there too).
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn candidates(k: &RowConstants, row: &RowInput<'_>, out: &mut [bool]) {
    let cols = row.tilt.len();
    let (tilt, body, near_m) = (&row.tilt[..cols], &row.body[..cols], &row.near_m[..cols]);
    let out = &mut out[..cols];
    for c in 0..cols {
        let t = tilt[c];
        let clearance = f64::from(k.clearance_limit - body[c]);
        out[c] = t.is_finite()
            && !(f64::from(t) > k.max_tilt_deg)
            && !(near_m[c] < k.keep_out)
            && !(clearance <= 0.0);
    }
}

/// The verdict of a cell that passes every check but the legs', cell by cell, as the row
/// pass would have given it had the first yaw ended the search with an f32 tilt it rounds
/// for sure: the yaw search, the tilt from the standard library's arctangent, and the
/// counts of `safe`, `legs` or (no yaw with known pads) `unknown`.
#[inline(never)]
fn redo_cell<P: Margins>(
    input: &VerdictInput<'_>,
    row: usize,
    col: usize,
    by_row: bool,
    bilinear_legs: bool,
    b: &mut RowBuffers,
    counts: &mut CheckCounts,
) {
    let lander = input.lander;
    let (g, fit) = (input.g, input.fit);
    let i = row * g.cols + col;
    let tan_tilt = lander.max_tilt_tan();
    let s = input.footprint_sigma_m.map_or(0.0, |s| f64::from(s[i]));
    let (ge, gn) = (
        f64::from(fit.gradient_east[i]),
        f64::from(fit.gradient_north[i]),
    );
    let grad = (ge * ge + gn * gn).sqrt();
    let p_tilt = P::p(tan_tilt - grad, s / input.sxx_m.sqrt());
    let p_clear = P::p(f64::from(b.clearance[col]), s);
    // Legs at their nearest cells (or bilinear, see above): an allowed yaw whose worst
    // margin, max(tan tilt / tan max_tilt, strain), is at most QUICK_ENOUGH is taken at
    // once; otherwise the yaw with the least worst margin. (The site check re-evaluates
    // every yaw exactly.)
    let (r, c) = (row as isize, col as isize);
    let terrain = TerrainPlane {
        centre_m: f64::from(fit.plane_m[i]),
        gradient: (ge, gn),
    };
    let pads = input.pad_height_m;
    let mut best: Option<(f64, f64, f64, f64)> = None; // (worst, yaw, tan, strain)
    let mut heights = [0.0f64; legs::MAX_LEGS];
    for (k, (yaw, offsets)) in input.stencil.yaws().iter().enumerate() {
        if by_row && k == 0 {
            let (tan, strain) = (b.tan[col], b.strain[col]);
            if !(tan.is_finite() && strain.is_finite()) {
                continue;
            }
            let worst = (tan / tan_tilt).max(strain);
            if best.is_none_or(|b| worst < b.0) {
                best = Some((worst, *yaw, tan, strain));
            }
            if worst <= QUICK_ENOUGH {
                break;
            }
            continue;
        }
        let mut known = true;
        for (slot, &(dr, dc, e, n)) in heights.iter_mut().zip(offsets) {
            let (rr, cc) = (r + dr, c + dc);
            let h = if bilinear_legs {
                pad_height(pads, &g, row, col, e, n).unwrap_or(f64::NAN)
            } else if rr >= 0 && cc >= 0 && (rr as usize) < g.rows && (cc as usize) < g.cols {
                f64::from(pads[rr as usize * g.cols + cc as usize])
            } else {
                f64::NAN
            };
            known &= h.is_finite();
            *slot = h;
        }
        let Some(used) = heights.get(..offsets.len()) else {
            continue;
        };
        if !known {
            continue;
        }
        let Some((tan, strain)) = input.stencil.rest(k, lander, &terrain, used) else {
            continue;
        };
        let worst = (tan / tan_tilt).max(strain);
        if best.is_none_or(|b| worst < b.0) {
            best = Some((worst, *yaw, tan, strain));
        }
        if worst <= QUICK_ENOUGH {
            break;
        }
    }
    let Some((_, yaw, tan, strain)) = best else {
        counts.unknown += 1;
        b.safety[col] = 0.0;
        return;
    };
    let within = tan <= tan_tilt && strain <= 1.0;
    b.leg_tilt[col] = tan.atan().to_degrees() as f32;
    b.leg_strain[col] = strain as f32;
    b.leg_yaw[col] = yaw as f32;
    let p_legs = P::p(
        (1.0 - strain) * lander.max_step_m,
        s * std::f64::consts::SQRT_2,
    ) * P::p(tan_tilt - tan, s / lander.footprint_radius_m);
    b.safety[col] = (p_tilt * p_clear * p_legs) as f32;
    b.safe[col] = within;
    if within {
        counts.safe += 1;
    } else {
        counts.legs += 1;
    }
}

/// [`compute`] and `steps` as first written, cell by cell: the reference the faster versions
/// are checked against.
#[cfg(test)]
mod reference {
    #![allow(clippy::too_many_lines)]
    use super::*;

    pub(super) fn reference_steps(z: &[f32], g: &GridGeometry, tan_tilt: f64) -> Vec<f32> {
        let (rows, cols) = (g.rows, g.cols);
        let straight = (g.cell_size_m * tan_tilt) as f32;
        let diagonal = (g.cell_size_m * std::f64::consts::SQRT_2 * tan_tilt) as f32;
        let mut out = vec![0.0f32; rows * cols];
        let mut jump = vec![0.0f32; cols];
        // A jump is symmetric: each neighbour pair is visited once (east, south, south-east,
        // south-west) and counts for both cells. A pair with an unknown cell gives NaN, which the
        // comparisons below ignore.
        // Pairs one and two cells apart (a steep face can split its rise over two jumps).
        let at = |d: f64| (g.cell_size_m * d * tan_tilt) as f32;
        let (knight, two, two_diag) =
            (at(5f64.sqrt()), at(2.0), at(2.0 * std::f64::consts::SQRT_2));
        for (dr, dc, allow) in [
            (0usize, 1isize, straight),
            (1, 0, straight),
            (1, 1, diagonal),
            (1, -1, diagonal),
            (0, 2, two),
            (2, 0, two),
            (2, 2, two_diag),
            (2, -2, two_diag),
            (1, 2, knight),
            (1, -2, knight),
            (2, 1, knight),
            (2, -1, knight),
        ] {
            let reach = dc.unsigned_abs();
            let (c_lo, c_hi) = (
                if dc < 0 { reach } else { 0 },
                cols.saturating_sub(if dc > 0 { reach } else { 0 }),
            );
            if c_hi <= c_lo || dr >= rows {
                continue;
            }
            let width = c_hi - c_lo;
            for row in 0..rows - dr {
                let a = &z[row * cols + c_lo..row * cols + c_hi];
                let start = ((row + dr) * cols + c_lo) as isize + dc;
                let b = &z[start as usize..start as usize + width];
                for ((j, &za), &zb) in jump.iter_mut().zip(a).zip(b) {
                    *j = (za - zb).abs() - allow;
                }
                let here = &mut out[row * cols + c_lo..row * cols + c_hi];
                for (o, &j) in here.iter_mut().zip(&jump[..width]) {
                    *o = if j > *o { j } else { *o };
                }
                let there = &mut out[start as usize..start as usize + width];
                for (o, &j) in there.iter_mut().zip(&jump[..width]) {
                    *o = if j > *o { j } else { *o };
                }
            }
        }
        for (o, &zi) in out.iter_mut().zip(z) {
            if !zi.is_finite() {
                *o = f32::NAN;
            }
        }
        out
    }

    pub(super) fn reference_compute(
        input: &HazardInput<'_>,
        lander: &LanderModel,
    ) -> Result<HazardLayers, HazardError> {
        lander.validate()?;
        let g = *input.geometry;
        let z = input.elevation_m;
        footprint::check_len(z, &g)?;
        if g.rows < 3 || g.cols < 3 {
            return Err(HazardError::TooSmall);
        }
        if let Some(s) = input.sigma_m
            && s.len() != z.len()
        {
            return Err(HazardError::SigmaLength {
                got: s.len(),
                expected: z.len(),
            });
        }
        for sun in input.suns {
            sun.validate().map_err(HazardError::Sun)?;
        }
        let n = z.len();
        let cell = g.cell_size_m;
        let tan_tilt = lander.max_tilt_tan();

        let slope_deg = slope::horn_slope_deg(z, &g).map_err(|_| HazardError::TooSmall)?;
        let fit = footprint::fit(z, &g, lander.footprint_radius_m, lander.body_radius_m)?;
        let pad_height_m = footprint::disc_max(z, &g, lander.pad_radius_m.max(cell * 0.5))?;
        let step_m = reference_steps(z, &g, tan_tilt);
        let relief_m = footprint::relief(z, &g, lander.footprint_radius_m, &fit.plane_m)?;
        let clearance_m: Vec<f32> = fit
            .body_max_residual_m
            .iter()
            .map(|&r| lander.clearance_m as f32 - r)
            .collect();
        let max_step = lander.max_step_m as f32;
        let hazard: Vec<bool> = (0..n)
            .map(|i| {
                !z[i].is_finite()
                    || step_m[i] > max_step
                    || (relief_m[i].is_finite() && relief_m[i].abs() > max_step)
            })
            .collect();
        let hazard_distance_m =
            distance::distance_to_hazard_m(&hazard, &g).ok_or(HazardError::TooSmall)?;
        let disc = footprint::Disc::new(
            (lander.footprint_radius_m / cell).max(footprint::MIN_FIT_RADIUS_CELLS),
        );
        let footprint_sigma_m = match input.sigma_m {
            Some(s) => footprint_sigma(s, &g, disc.reach()),
            None => vec![0.0; n],
        };
        let mut sun_lit = Vec::with_capacity(input.suns.len());
        for sun in input.suns {
            let lit = illumination::shadows(z, &g, sun).ok_or(HazardError::TooSmall)?;
            sun_lit.push((*sun, lit));
        }
        let illumination = (!sun_lit.is_empty()).then(|| {
            let k = sun_lit.len() as f32;
            (0..n)
                .map(|i| sun_lit.iter().map(|(_, l)| l[i]).sum::<f32>() / k)
                .collect()
        });
        let mut layers = HazardLayers {
            geometry: g,
            elevation_m: z.to_vec(),
            slope_deg,
            fit,
            step_m,
            relief_m,
            clearance_m,
            pad_height_m,
            hazard,
            hazard_distance_m,
            leg_tilt_deg: vec![f32::NAN; n],
            leg_strain: vec![f32::NAN; n],
            leg_yaw_deg: vec![f32::NAN; n],
            safe: vec![false; n],
            safety: vec![0.0; n],
            footprint_sigma_m,
            illumination,
            sun_lit,
            counts: CheckCounts {
                cells: n,
                ..CheckCounts::default()
            },
        };
        let keep_out = (lander.footprint_radius_m + lander.keep_out_m) as f32;
        let stencil = legs::LegStencil::new(lander, cell);
        // Legs within two cells of the centre are sampled bilinearly (the nearest cell would put
        // several on one cell); farther ones at their nearest cell.
        let bilinear_legs = lander.footprint_radius_m < 2.0 * cell;
        let sxx_m = (disc.sum_dx2() * cell * cell).max(f64::MIN_POSITIVE);
        // Four legs at their nearest cells: the first yaw's (tan, strain) for a whole row at once
        // (most cells that get this far rest within the limits there); the others per cell.
        let by_row = !bilinear_legs && lander.leg_count == 4;
        let mut row_rest = vec![(vec![f64::NAN; g.cols], vec![f64::NAN; g.cols])];
        for i in 0..n {
            if by_row && i % g.cols == 0 {
                reference_leg_rows(&stencil, lander, &layers, i / g.cols, &mut row_rest);
            }
            let tilt = layers.fit.tilt_deg[i];
            if !tilt.is_finite() {
                layers.counts.unknown += 1;
                continue;
            }
            let s = f64::from(layers.footprint_sigma_m[i]);
            let (ge, gn) = (
                f64::from(layers.fit.gradient_east[i]),
                f64::from(layers.fit.gradient_north[i]),
            );
            let grad = (ge * ge + gn * gn).sqrt();
            let near = layers.hazard_distance_m[i] < keep_out;
            let p_tilt = probability(tan_tilt - grad, s / sxx_m.sqrt());
            let clearance = f64::from(layers.clearance_m[i]);
            let p_clear = probability(clearance, s);
            if f64::from(tilt) > lander.max_tilt_deg {
                layers.counts.too_steep += 1;
                layers.safety[i] = if near { 0.0 } else { (p_tilt * p_clear) as f32 };
                continue;
            }
            if near {
                layers.counts.near_hazard += 1;
                continue;
            }
            if clearance <= 0.0 {
                layers.counts.no_clearance += 1;
                layers.safety[i] = (p_tilt * p_clear) as f32;
                continue;
            }
            // Legs at their nearest cells (or bilinear, see above): an allowed yaw whose worst
            // margin, max(tan tilt / tan max_tilt, strain), is at most QUICK_ENOUGH is taken at
            // once; otherwise the yaw with the least worst margin. (The site check re-evaluates
            // every yaw exactly.)
            let (row, col) = ((i / g.cols) as isize, (i % g.cols) as isize);
            let terrain = TerrainPlane {
                centre_m: f64::from(layers.fit.plane_m[i]),
                gradient: (
                    f64::from(layers.fit.gradient_east[i]),
                    f64::from(layers.fit.gradient_north[i]),
                ),
            };
            let mut best: Option<(f64, f64, f64, f64)> = None; // (worst, yaw, tan, strain)
            let mut heights = [0.0f64; legs::MAX_LEGS];
            for (k, (yaw, offsets)) in stencil.yaws().iter().enumerate() {
                if by_row && k == 0 {
                    let (tan, strain) = (row_rest[k].0[i % g.cols], row_rest[k].1[i % g.cols]);
                    if !(tan.is_finite() && strain.is_finite()) {
                        continue;
                    }
                    let worst = (tan / tan_tilt).max(strain);
                    if best.is_none_or(|b| worst < b.0) {
                        best = Some((worst, *yaw, tan, strain));
                    }
                    if worst <= QUICK_ENOUGH {
                        break;
                    }
                    continue;
                }
                let mut known = true;
                for (slot, &(dr, dc, e, n)) in heights.iter_mut().zip(offsets) {
                    let (rr, cc) = (row + dr, col + dc);
                    let h = if bilinear_legs {
                        layers
                            .pad_height_at(row as usize, col as usize, e, n)
                            .unwrap_or(f64::NAN)
                    } else if rr >= 0 && cc >= 0 && (rr as usize) < g.rows && (cc as usize) < g.cols
                    {
                        f64::from(layers.pad_height_m[rr as usize * g.cols + cc as usize])
                    } else {
                        f64::NAN
                    };
                    known &= h.is_finite();
                    *slot = h;
                }
                let Some(used) = heights.get(..offsets.len()) else {
                    continue;
                };
                if !known {
                    continue;
                }
                let Some((tan, strain)) = stencil.rest(k, lander, &terrain, used) else {
                    continue;
                };
                let worst = (tan / tan_tilt).max(strain);
                if best.is_none_or(|b| worst < b.0) {
                    best = Some((worst, *yaw, tan, strain));
                }
                if worst <= QUICK_ENOUGH {
                    break;
                }
            }
            let Some((_, yaw, tan, strain)) = best else {
                layers.counts.unknown += 1;
                continue;
            };
            let contact_tilt_deg = tan.atan().to_degrees();
            let within = tan <= tan_tilt && strain <= 1.0;
            layers.leg_tilt_deg[i] = contact_tilt_deg as f32;
            layers.leg_strain[i] = strain as f32;
            layers.leg_yaw_deg[i] = yaw as f32;
            let p_legs = probability(
                (1.0 - strain) * lander.max_step_m,
                s * std::f64::consts::SQRT_2,
            ) * probability(tan_tilt - tan, s / lander.footprint_radius_m);
            layers.safety[i] = (p_tilt * p_clear * p_legs) as f32;
            if within {
                layers.safe[i] = true;
                layers.counts.safe += 1;
            } else {
                layers.counts.legs += 1;
            }
        }
        Ok(layers)
    }

    /// `LegRows` as first written, without the dispatch.
    fn reference_leg_rows(
        stencil: &legs::LegStencil,
        lander: &LanderModel,
        layers: &HazardLayers,
        row_index: usize,
        out: &mut [(Vec<f64>, Vec<f64>)],
    ) {
        let (g, fit) = (&layers.geometry, &layers.fit);
        let row = row_index * g.cols..(row_index + 1) * g.cols;
        let plane = legs::RowPlanes {
            centre_m: &fit.plane_m[row.clone()],
            gradient_east: &fit.gradient_east[row.clone()],
            gradient_north: &fit.gradient_north[row],
        };
        for (k, (tan, strain)) in out.iter_mut().enumerate() {
            let pads = (layers.pad_height_m.as_slice(), g.rows, g.cols);
            let all = vec![true; g.cols];
            let done = stencil.rest_row(k, lander, pads, row_index, &plane, &all, (tan, strain));
            if done.is_none() {
                tan.fill(f64::NAN);
                strain.fill(f64::NAN);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(g: &GridGeometry, ge: f64, gn: f64) -> Vec<f32> {
        (0..g.len())
            .map(|i| {
                let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
                (50.0 + ge * e + gn * n) as f32
            })
            .collect()
    }

    fn input<'a>(z: &'a [f32], g: &'a GridGeometry) -> HazardInput<'a> {
        HazardInput {
            elevation_m: z,
            geometry: g,
            sigma_m: None,
            suns: &[],
        }
    }

    #[test]
    fn a_gentle_plane_is_safe_away_from_the_edge_and_a_steep_one_is_not() {
        let g = GridGeometry::new(0.0, 0.0, 0.25, 60, 60).unwrap();
        let lander = LanderModel::default();
        let z = plane(&g, 0.05, 0.02);
        let h = compute(&input(&z, &g), &lander).unwrap();
        let centre = 30 * 60 + 30;
        assert!(h.safe[centre]);
        assert_eq!(h.safety[centre], 1.0);
        // 2.25 m from the unknown beyond the edge is nearer than 2 m + 0.5 m.
        assert!(!h.safe[30 * 60 + 8]);
        assert!(h.safe[30 * 60 + 9]);
        assert!(h.counts.safe > 0 && h.counts.near_hazard > 0);
        let z = plane(&g, 0.25, 0.0); // 14 degrees
        let h = compute(&input(&z, &g), &lander).unwrap();
        assert!(!h.safe[centre]);
        assert_eq!(h.counts.safe, 0);
        assert!(h.counts.reasons(&lander)[0].contains("tilt") || h.counts.too_steep > 0);
    }

    #[test]
    fn a_rock_of_0_3_m_is_a_hazard_at_0_1_m_cells_and_keeps_the_lander_away() {
        let g = GridGeometry::new(0.0, 0.0, 0.1, 100, 100).unwrap();
        let lander = LanderModel::default();
        let mut z = plane(&g, 0.0, 0.0);
        // A hemispherical rock of 0.3 m radius and height at the centre.
        for r in 0..100 {
            for c in 0..100 {
                let d2 = ((r as f64 - 50.0).powi(2) + (c as f64 - 50.0).powi(2)) * 0.01;
                if d2 < 0.09 {
                    z[r * 100 + c] += (0.09 - d2).sqrt() as f32;
                }
            }
        }
        let h = compute(&input(&z, &g), &lander).unwrap();
        assert!(h.hazard[50 * 100 + 50]);
        assert!(!h.safe[50 * 100 + 50]);
        assert!(h.hazard_distance_m[50 * 100 + 50] == 0.0);
    }

    #[test]
    fn steps_match_a_direct_neighbour_scan() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let g = GridGeometry::new(0.0, 0.0, 0.1, 23, 31).unwrap();
        let z: Vec<f32> = (0..g.len())
            .map(|_| {
                if rng.random_bool(0.05) {
                    f32::NAN
                } else {
                    rng.random_range(0.0..0.5)
                }
            })
            .collect();
        let tan = 0.2f64;
        let fast = steps(&z, &g, tan);
        for r in 0..23isize {
            for c in 0..31isize {
                let zi = z[(r * 31 + c) as usize];
                let mut want = if zi.is_finite() { 0.0f32 } else { f32::NAN };
                for dr in -2isize..=2 {
                    for dc in -2isize..=2 {
                        let (rr, cc) = (r + dr, c + dc);
                        if (dr, dc) == (0, 0)
                            || !zi.is_finite()
                            || !(0..23).contains(&rr)
                            || !(0..31).contains(&cc)
                        {
                            continue;
                        }
                        let zj = z[(rr * 31 + cc) as usize];
                        let d = 0.1 * ((dr * dr + dc * dc) as f64).sqrt();
                        if zj.is_finite() {
                            want = want.max((zi - zj).abs() - (d * tan) as f32);
                        }
                    }
                }
                let got = fast[(r * 31 + c) as usize];
                assert!(
                    got == want || (got.is_nan() && want.is_nan()),
                    "{r} {c}: {got} {want}"
                );
            }
        }
    }

    #[test]
    fn sigma_turns_margins_into_probabilities() {
        let g = GridGeometry::new(0.0, 0.0, 0.25, 60, 60).unwrap();
        let lander = LanderModel::default();
        let z = plane(&g, 0.0, 0.0);
        let sigma = vec![0.1f32; z.len()];
        let h = compute(
            &HazardInput {
                sigma_m: Some(&sigma),
                ..input(&z, &g)
            },
            &lander,
        )
        .unwrap();
        let p = h.safety[30 * 60 + 30];
        assert!(p > 0.5 && p < 1.0, "{p}");
        assert!((normal_cdf(0.0) - 0.5).abs() < 1e-7);
        assert!((normal_cdf(1.96) - 0.975).abs() < 1e-4);
    }

    #[test]
    fn bad_input_is_an_error_and_unknown_ground_is_unsafe() {
        let g = GridGeometry::new(0.0, 0.0, 0.25, 60, 60).unwrap();
        let lander = LanderModel::default();
        let mut z = plane(&g, 0.0, 0.0);
        assert!(matches!(
            compute(&input(&z[..10], &g), &lander),
            Err(HazardError::Footprint(FootprintError::Length { .. }))
        ));
        let small = GridGeometry::new(0.0, 0.0, 0.25, 10, 10).unwrap();
        assert!(matches!(
            compute(&input(&z[..100], &small), &lander),
            Err(HazardError::Footprint(FootprintError::TooLarge { .. }))
        ));
        z[30 * 60 + 30] = f32::NAN;
        let h = compute(&input(&z, &g), &lander).unwrap();
        assert!(!h.safe[30 * 60 + 30] && !h.safe[30 * 60 + 33]);
        assert!(h.hazard[30 * 60 + 30]);
    }

    /// Rolling ground with slopes to about 8 degrees, rocks of 0.1 to 0.6 m, pits and nodata
    /// holes, at 0.25 m (the criterion bench's DEM, with holes and pits added).
    fn rough_dem(side: usize, seed: u64, cells_per_feature: usize) -> (Vec<f32>, GridGeometry) {
        use rand::{Rng, SeedableRng};
        let g = GridGeometry::centred(0.0, 0.0, 0.25, side, side).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let waves: Vec<(f64, f64, f64, f64)> = (0..12)
            .map(|_| {
                let wavelength: f64 = rng.random_range(10.0..200.0);
                let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let k = std::f64::consts::TAU / wavelength;
                (
                    k * angle.cos(),
                    k * angle.sin(),
                    rng.random_range(0.0..6.3),
                    0.03 / k,
                )
            })
            .collect();
        let mut z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (e, n) = g.cell_centre(i / side, i % side);
                waves
                    .iter()
                    .map(|&(kx, ky, p, a)| a * (kx * e + ky * n + p).sin())
                    .sum::<f64>() as f32
            })
            .collect();
        let features = side * side / cells_per_feature;
        for k in 0..features {
            let (r0, c0) = (rng.random_range(0..side), rng.random_range(0..side));
            let radius: f64 = rng.random_range(0.05..0.3);
            // Every fourth feature a pit, one in 97 a nodata hole.
            let sign = if k % 4 == 3 { -1.0 } else { 1.0 };
            let hole = k % 97 == 7;
            let cells = (radius / 0.25).ceil() as isize;
            for dr in -cells..=cells {
                for dc in -cells..=cells {
                    let (r, c) = (r0 as isize + dr, c0 as isize + dc);
                    let d2 = ((dr * dr + dc * dc) as f64) * 0.0625;
                    if r >= 0
                        && c >= 0
                        && (r as usize) < side
                        && (c as usize) < side
                        && d2 < radius * radius
                    {
                        let cell = &mut z[r as usize * side + c as usize];
                        if hole {
                            *cell = f32::NAN;
                        } else {
                            *cell += (sign * (radius * radius - d2).sqrt()) as f32;
                        }
                    }
                }
            }
        }
        (z, g)
    }

    /// Time of `f`, the least of `runs`, ms.
    fn least_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> f64 {
        (0..runs)
            .map(|_| {
                let t = std::time::Instant::now();
                std::hint::black_box(f());
                t.elapsed().as_secs_f64() * 1e3
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// `cargo test --release -p pinpoint-core --lib hazard::layers::tests::timing -- --ignored
    /// --nocapture`: the layers against the reference, and the stages alone, on 1024².
    #[test]
    #[ignore = "timing, run in release"]
    fn timing() {
        crate::memory::keep_freed_memory();
        let (z, g) = rough_dem(1024, 3, 350);
        let lander = LanderModel::default();
        let sun = SunDirection {
            azimuth_deg: 135.0,
            elevation_deg: 15.0,
        };
        let input = HazardInput {
            suns: std::slice::from_ref(&sun),
            ..input(&z, &g)
        };
        let h = reference::reference_compute(&input, &lander).unwrap();
        assert_same(&compute(&input, &lander).unwrap(), &h, "1024");
        println!("{:?}", h.counts);
        let yaw0 = h.leg_yaw_deg.iter().filter(|&&y| y == 0.0).count();
        let known = h.leg_yaw_deg.iter().filter(|y| y.is_finite()).count();
        println!("legs evaluated {known}, at the first yaw {yaw0}");
        let tan = lander.max_tilt_tan();
        let stages = || {
            let s = slope::horn_slope_deg(&z, &g).unwrap();
            let fit =
                footprint::fit(&z, &g, lander.footprint_radius_m, lander.body_radius_m).unwrap();
            let pad = footprint::disc_max(&z, &g, lander.pad_radius_m).unwrap();
            let relief = footprint::relief(&z, &g, lander.footprint_radius_m, &fit.plane_m);
            let d = distance::distance_to_hazard_m(&h.hazard, &g);
            let lit = illumination::shadows(&z, &g, &sun);
            (s, fit, pad, relief, d, lit)
        };
        let stencil = legs::LegStencil::new(&lander, g.cell_size_m);
        let disc = footprint::Disc::new(lander.footprint_radius_m / g.cell_size_m);
        let vin = VerdictInput {
            lander: &lander,
            g,
            fit: &h.fit,
            pad_height_m: &h.pad_height_m,
            hazard_distance_m: &h.hazard_distance_m,
            footprint_sigma_m: None,
            stencil: &stencil,
            sxx_m: disc.sum_dx2() * g.cell_size_m * g.cell_size_m,
        };
        struct AllRows<'a>(&'a VerdictInput<'a>, &'a mut (Vec<f64>, Vec<f64>));
        impl crate::simd::Kernel for AllRows<'_> {
            type Output = ();
            #[inline(always)]
            fn run(self) {
                let (g, fit) = (self.0.g, self.0.fit);
                for row in 0..g.rows {
                    let span = row * g.cols..(row + 1) * g.cols;
                    let plane = legs::RowPlanes {
                        centre_m: &fit.plane_m[span.clone()],
                        gradient_east: &fit.gradient_east[span.clone()],
                        gradient_north: &fit.gradient_north[span],
                    };
                    let (t, s) = &mut *self.1;
                    let pads = (self.0.pad_height_m, g.rows, g.cols);
                    let all = [true; 4096];
                    let all = &all[..g.cols];
                    let _ =
                        self.0
                            .stencil
                            .rest_row(0, self.0.lander, pads, row, &plane, all, (t, s));
                }
            }
        }
        let mut rr = (vec![0.0; g.cols], vec![0.0; g.cols]);
        for _ in 0..3 {
            let v = least_ms(5, || verdict(&vin, 1));
            let legs = least_ms(5, || crate::simd::widest(AllRows(&vin, &mut rr)));
            let tail = least_ms(5, || {
                (
                    z.to_vec(),
                    vec![0.0f32; z.len()],
                    mean_lit(std::slice::from_ref(&h.sun_lit[0])),
                )
            });
            println!("verdict {v:.2} ms (rest_row {legs:.2}), copies {tail:.2} ms");
        }
        for _ in 0..3 {
            let st = least_ms(5, stages);
            let reference = least_ms(5, || reference::reference_compute(&input, &lander));
            let fast = least_ms(5, || compute(&input, &lander));
            let old_steps = least_ms(5, || reference::reference_steps(&z, &g, tan));
            let new_steps = least_ms(5, || steps(&z, &g, tan));
            println!(
                "stages {st:.1} ms; reference {reference:.1} ms ({:.1} outside the stages); \
                 compute {fast:.1} ms ({:.1}); steps {old_steps:.2} -> {new_steps:.2} ms",
                reference - st,
                fast - st
            );
        }
    }

    /// Every layer's bits, NaN as one value.
    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter()
            .map(|x| if x.is_nan() { u32::MAX } else { x.to_bits() })
            .collect()
    }

    fn assert_same(got: &HazardLayers, want: &HazardLayers, what: &str) {
        assert_eq!(got.counts, want.counts, "{what}: counts");
        assert_eq!(got.safe, want.safe, "{what}: safe");
        assert_eq!(got.hazard, want.hazard, "{what}: hazard");
        for (name, a, b) in [
            ("safety", &got.safety, &want.safety),
            ("leg_tilt", &got.leg_tilt_deg, &want.leg_tilt_deg),
            ("leg_strain", &got.leg_strain, &want.leg_strain),
            ("leg_yaw", &got.leg_yaw_deg, &want.leg_yaw_deg),
            ("clearance", &got.clearance_m, &want.clearance_m),
            ("step", &got.step_m, &want.step_m),
            ("elevation", &got.elevation_m, &want.elevation_m),
            (
                "hazard_distance",
                &got.hazard_distance_m,
                &want.hazard_distance_m,
            ),
            (
                "footprint_sigma",
                &got.footprint_sigma_m,
                &want.footprint_sigma_m,
            ),
            ("pad_height", &got.pad_height_m, &want.pad_height_m),
            ("relief", &got.relief_m, &want.relief_m),
        ] {
            let (a, b) = (bits(a), bits(b));
            let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
            assert!(
                a.len() == b.len() && differ == 0,
                "{what}: {name}: {differ} cells differ"
            );
        }
        assert_eq!(
            got.illumination.as_deref().map(bits),
            want.illumination.as_deref().map(bits),
            "{what}: illumination"
        );
        assert_eq!(got.sun_lit.len(), want.sun_lit.len());
        assert_eq!(got.geometry, want.geometry);
    }

    #[test]
    fn compute_matches_the_reference_on_rough_ground() {
        use rand::{Rng, SeedableRng};
        let suns = [
            SunDirection {
                azimuth_deg: 135.0,
                elevation_deg: 15.0,
            },
            SunDirection {
                azimuth_deg: 250.0,
                elevation_deg: 5.0,
            },
        ];
        let landers = [
            ("default", LanderModel::default()),
            (
                "three legs",
                LanderModel {
                    leg_count: 3,
                    ..LanderModel::default()
                },
            ),
            (
                // Under two cells of 0.25 m: bilinear legs.
                "small",
                LanderModel {
                    footprint_radius_m: 0.45,
                    pad_radius_m: 0.05,
                    body_radius_m: 0.3,
                    keep_out_m: 0.1,
                    max_step_m: 0.1,
                    clearance_m: 0.1,
                    ..LanderModel::default()
                },
            ),
            (
                "low body",
                LanderModel {
                    clearance_m: 0.12,
                    max_step_m: 0.25,
                    ..LanderModel::default()
                },
            ),
            (
                "one yaw, steep limit",
                LanderModel {
                    yaw_deg: vec![10.0],
                    max_tilt_deg: 4.0,
                    ..LanderModel::default()
                },
            ),
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let pool = crate::parallel::Pool::new(2, "test", || {}).unwrap();
        for (seed, side, density) in [(1u64, 192usize, 350usize), (2, 160, 60), (3, 131, 120)] {
            let (z, g) = rough_dem(side, seed, density);
            let sigma: Vec<f32> = (0..z.len())
                .map(|_| {
                    if rng.random_bool(0.1) {
                        0.0
                    } else {
                        rng.random_range(0.0..0.08)
                    }
                })
                .collect();
            for (name, lander) in &landers {
                for (with_sigma, sun_count) in [(false, 1usize), (true, 2), (false, 0)] {
                    let input = HazardInput {
                        elevation_m: &z,
                        geometry: &g,
                        sigma_m: with_sigma.then_some(sigma.as_slice()),
                        suns: &suns[..sun_count],
                    };
                    let what = format!("seed {seed}, {name}, sigma {with_sigma}, {sun_count} suns");
                    let want = reference::reference_compute(&input, lander).unwrap();
                    let got = compute(&input, lander).unwrap();
                    assert_same(&got, &want, &what);
                    let threaded = compute_threads(&input, lander, 3).unwrap();
                    assert_same(&threaded, &want, &format!("{what}, 3 threads"));
                    let pooled = pool.run(|| compute_threads(&input, lander, 3).unwrap());
                    assert_same(&pooled, &want, &format!("{what}, 3 threads in a pool"));
                    let past_first = want
                        .leg_yaw_deg
                        .iter()
                        .filter(|y| y.is_finite() && **y != lander.yaw_deg[0] as f32)
                        .count();
                    println!(
                        "{what}: {:?}, {past_first} cells past the first yaw",
                        want.counts
                    );
                }
            }
        }
    }
}
