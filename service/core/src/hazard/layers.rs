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
        let c = col as f64 + east_m / g.cell_size_m;
        let r = row as f64 - north_m / g.cell_size_m;
        bilinear(&self.pad_height_m, g.rows, g.cols, r, c)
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
fn steps(z: &[f32], g: &GridGeometry, tan_tilt: f64) -> Vec<f32> {
    crate::simd::widest(Steps { z, g, tan_tilt })
}

/// [`steps`], run with the widest vectors ([`crate::simd`]).
struct Steps<'a> {
    z: &'a [f32],
    g: &'a GridGeometry,
    tan_tilt: f64,
}

impl crate::simd::Kernel for Steps<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        steps_kernel(self.z, self.g, self.tan_tilt)
    }
}

#[inline(always)]
fn steps_kernel(z: &[f32], g: &GridGeometry, tan_tilt: f64) -> Vec<f32> {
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
    let (knight, two, two_diag) = (at(5f64.sqrt()), at(2.0), at(2.0 * std::f64::consts::SQRT_2));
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
    let step_m = steps(z, &g, tan_tilt);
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
            crate::simd::widest(LegRows {
                stencil: &stencil,
                lander,
                layers: &layers,
                row: i / g.cols,
                out: &mut row_rest,
            });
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
                } else if rr >= 0 && cc >= 0 && (rr as usize) < g.rows && (cc as usize) < g.cols {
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

/// The first yaws' (tan, strain) for the cells of one row ([`legs::LegStencil::rest_row`]),
/// one entry of `out` per yaw, run with the widest vectors ([`crate::simd`]).
struct LegRows<'a> {
    stencil: &'a legs::LegStencil,
    lander: &'a LanderModel,
    layers: &'a HazardLayers,
    row: usize,
    out: &'a mut [(Vec<f64>, Vec<f64>)],
}

impl crate::simd::Kernel for LegRows<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let (g, fit) = (&self.layers.geometry, &self.layers.fit);
        let row = self.row * g.cols..(self.row + 1) * g.cols;
        let plane = legs::RowPlanes {
            centre_m: &fit.plane_m[row.clone()],
            gradient_east: &fit.gradient_east[row.clone()],
            gradient_north: &fit.gradient_north[row],
        };
        for (k, (tan, strain)) in self.out.iter_mut().enumerate() {
            let pads = (self.layers.pad_height_m.as_slice(), g.rows, g.cols);
            let done = self
                .stencil
                .rest_row(k, self.lander, pads, self.row, &plane, (tan, strain));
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
}
