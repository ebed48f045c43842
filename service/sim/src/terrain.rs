//! A deterministic synthetic lunar heightfield, built from the published models:
//!
//! - a fractal base ([`crate::fractal`]): random-phase plane waves with a power-law spectrum,
//!   Hurst exponent [`TerrainParams::base_hurst`], RMS height [`TerrainParams::base_amplitude_m`];
//! - a regional tilt, and a few ridges and lobate scarps ([`Ridge`]);
//! - simple craters ([`crate::crater`]) with a truncated power-law cumulative size-frequency
//!   distribution `N(>= D) ~ D^-b` (lunar equilibrium `b = 2`), fresh (Pike depth/diameter 0.2,
//!   sharp raised rim, `rho^-3` ejecta) or degraded (shallower, softened rim);
//! - rocks ([`crate::rocks`]) from Golombek's model `F(D) = k exp(-q D)`.
//!
//! The surface is analytic (height and gradient) and defined everywhere on the map plane (ENU
//! metres; heights are `up`). Craters, rocks, ridges and the tilt live inside the square of
//! half-extent [`TerrainParams::half_extent_m`] around the map origin; beyond it only the
//! fractal undulation remains (the tilt levels off at the square's edge). The same
//! `(seed, params)` always gives the same surface, on every machine.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;

use crate::crater::{Crater, CraterField, DEPTH_TO_DIAMETER, diameter_from_uniform};
use crate::fractal::{FractalSpec, FractalSurface};
use crate::rocks::{Rock, RockField, RockParams, sample_rocks};

/// The RNG streams the terrain is drawn from (sensor noise uses other streams of the same
/// seed); each part has its own, so changing the rocks leaves the craters as they were.
const TERRAIN_STREAM: u64 = 0x7e44_a1b0;
const FRACTAL_STREAM: u64 = TERRAIN_STREAM;
const ALBEDO_STREAM: u64 = TERRAIN_STREAM + 1;
const CRATER_STREAM: u64 = TERRAIN_STREAM + 2;
const ROCK_STREAM: u64 = TERRAIN_STREAM + 3;
const RIDGE_STREAM: u64 = TERRAIN_STREAM + 4;

/// Trask's (1966) lunar equilibrium crater density: `N(>= D) = 10^4.9 D^-2` per km², D in m.
pub const EQUILIBRIUM_N_KM2_M2: f64 = 79_432.823;

/// Limits [`TerrainParams::validate`] enforces (beyond them a world is absurd or too big).
pub const MAX_HALF_EXTENT_M: f64 = 50_000.0;
pub const MAX_CRATERS: usize = 1_000_000;
pub use crate::rocks::MAX_ROCKS;
pub const MAX_WAVES: usize = 512;
pub const MAX_RIDGES: usize = 64;

/// Ridges and lobate scarps, scattered in the square with random headings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RidgeParams {
    /// Symmetric ridges (wrinkle ridges).
    pub ridge_count: usize,
    /// Asymmetric lobate scarps: a steep front face a quarter of the half-width wide and a
    /// gentle back slope.
    pub scarp_count: usize,
    /// Crest height of the tallest, m; each draws 0.5..1 of it.
    pub height_m: f64,
    /// Half-width of the cross-section, m.
    pub half_width_m: f64,
    /// Length of the longest, m; each draws 0.5..1 of it.
    pub length_m: f64,
}

impl Default for RidgeParams {
    fn default() -> Self {
        RidgeParams {
            ridge_count: 0,
            scarp_count: 0,
            height_m: 3.0,
            half_width_m: 40.0,
            length_m: 300.0,
        }
    }
}

/// What the terrain looks like. Check with [`TerrainParams::validate`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainParams {
    /// Craters, rocks, ridges and the tilt live in `[-half_extent_m, half_extent_m]^2`, m.
    pub half_extent_m: f64,
    /// Number of craters with diameters in `[crater_diameter_min_m, crater_diameter_max_m]`;
    /// see [`TerrainParams::with_crater_density_per_km2`] to set it from a density.
    pub crater_count: usize,
    pub crater_diameter_min_m: f64,
    pub crater_diameter_max_m: f64,
    /// Exponent `b` of the cumulative size distribution `N(>= D) ~ D^-b` (2: lunar
    /// equilibrium).
    pub crater_size_exponent: f64,
    /// Fraction of the craters that are degraded (shallow, softened rims), in [0, 1].
    pub crater_degraded_fraction: f64,
    /// A degraded crater's depth/diameter is drawn uniformly from this range (fresh: 0.2).
    pub degraded_depth_to_diameter_min: f64,
    pub degraded_depth_to_diameter_max: f64,
    /// RMS height of the fractal base surface, m (0: no base relief).
    pub base_amplitude_m: f64,
    /// Wavelength of the first (longest) base octave, m; each further octave halves it.
    pub base_wavelength_m: f64,
    pub base_octaves: usize,
    /// Hurst exponent `H` in (0, 1]: amplitudes grow as `wavelength^H`.
    pub base_hurst: f64,
    /// Plane waves per octave, in stratified random directions.
    pub waves_per_octave: usize,
    /// Regional slope inside the square, degrees, in [0, 30].
    pub regional_slope_deg: f64,
    /// Direction the regional slope rises toward, degrees clockwise from north.
    pub regional_slope_azimuth_deg: f64,
    pub ridges: RidgeParams,
    /// Rocks (None: no rocks).
    pub rocks: Option<RockParams>,
    /// Mean normal albedo of the regolith.
    pub albedo_mean: f64,
    /// Relative albedo variation (0.1 = +-10 %).
    pub albedo_variation: f64,
}

impl Default for TerrainParams {
    /// The demo world: an 800 m square of fractal mare with craters of 3 to 60 m at the lunar
    /// equilibrium density, half of them degraded; no tilt, ridges or rocks (see
    /// [`TerrainParams::landing_site`] for those).
    fn default() -> Self {
        let p = TerrainParams {
            half_extent_m: 400.0,
            crater_count: 0,
            crater_diameter_min_m: 3.0,
            crater_diameter_max_m: 60.0,
            crater_size_exponent: 2.0,
            crater_degraded_fraction: 0.5,
            degraded_depth_to_diameter_min: 0.04,
            degraded_depth_to_diameter_max: 0.14,
            base_amplitude_m: 1.5,
            base_wavelength_m: 320.0,
            base_octaves: 8,
            base_hurst: 0.85,
            waves_per_octave: 6,
            regional_slope_deg: 0.0,
            regional_slope_azimuth_deg: 0.0,
            ridges: RidgeParams::default(),
            rocks: None,
            albedo_mean: 0.12,
            albedo_variation: 0.1,
        };
        let density = equilibrium_density_per_km2(p.crater_diameter_min_m);
        p.with_crater_density_per_km2(density)
    }
}

/// Trask's equilibrium density of craters of diameter `>= d_min_m`, per km².
pub fn equilibrium_density_per_km2(d_min_m: f64) -> f64 {
    EQUILIBRIUM_N_KM2_M2 / (d_min_m * d_min_m)
}

impl TerrainParams {
    /// The default world with everything on: rocks (Golombek `k = 0.02`, 0.1 to 2 m), two
    /// wrinkle ridges, a lobate scarp and a 1.5 degree regional slope.
    pub fn landing_site() -> Self {
        TerrainParams {
            regional_slope_deg: 1.5,
            regional_slope_azimuth_deg: 35.0,
            ridges: RidgeParams {
                ridge_count: 2,
                scarp_count: 1,
                ..RidgeParams::default()
            },
            rocks: Some(RockParams::default()),
            ..TerrainParams::default()
        }
    }

    /// Area of the square, km².
    pub fn area_km2(&self) -> f64 {
        let side = 2.0 * self.half_extent_m;
        side * side / 1e6
    }

    /// Craters of diameter `>= crater_diameter_min_m` per km² (infinite for an empty square).
    pub fn crater_density_per_km2(&self) -> f64 {
        self.crater_count as f64 / self.area_km2()
    }

    /// Sets [`TerrainParams::crater_count`] to `density` (craters `>= D_min` per km²) times
    /// the area, rounded (0 for a bad density).
    pub fn with_crater_density_per_km2(mut self, density: f64) -> Self {
        let n = density * self.area_km2();
        self.crater_count = if n.is_finite() && n > 0.0 {
            n.round().min(MAX_CRATERS as f64) as usize
        } else {
            0
        };
        self
    }

    /// Checks every field; the error names the first bad one and what is wrong with it.
    pub fn validate(&self) -> Result<(), TerrainError> {
        validate(self)
    }
}

/// A ridge or lobate scarp: a bump of height `height_m` across its axis, tapered to nothing at
/// both ends along it. Cross-section `(1 - (t / w)^2)^2` for `|t| < w` (a scarp uses
/// `w = half_width / 4` on its front, `t < 0`), along-axis envelope `(1 - (2 s / L)^2)^2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ridge {
    pub centre_east_m: f64,
    pub centre_north_m: f64,
    /// Axis direction, rad counter-clockwise from east.
    pub heading_rad: f64,
    pub length_m: f64,
    pub half_width_m: f64,
    pub height_m: f64,
    pub scarp: bool,
}

/// Largest slope of `(1 - x^2)^2` per unit x: `8 / (3 sqrt 3)`.
const BUMP_MAX_SLOPE: f64 = 1.539_600_717_839_002;

impl Ridge {
    fn front_width_m(&self) -> f64 {
        if self.scarp {
            self.half_width_m / 4.0
        } else {
            self.half_width_m
        }
    }

    /// Relief, m, and its gradient (d/d east, d/d north).
    #[inline]
    pub fn relief_gradient(&self, east_m: f64, north_m: f64) -> (f64, f64, f64) {
        let (de, dn) = (east_m - self.centre_east_m, north_m - self.centre_north_m);
        let (sin, cos) = self.heading_rad.sin_cos();
        let s = de * cos + dn * sin;
        let t = -de * sin + dn * cos;
        let half_len = self.length_m / 2.0;
        let w = if t < 0.0 {
            self.front_width_m()
        } else {
            self.half_width_m
        };
        let a = s / half_len;
        let b = t / w;
        // Also rejects NaN.
        if !(a.abs() < 1.0 && b.abs() < 1.0) {
            return (0.0, 0.0, 0.0);
        }
        let (ga, fb) = (1.0 - a * a, 1.0 - b * b);
        let (g, f) = (ga * ga, fb * fb);
        let dg_ds = -4.0 * a * ga / half_len;
        let df_dt = -4.0 * b * fb / w;
        let h = self.height_m;
        let (dh_ds, dh_dt) = (h * f * dg_ds, h * g * df_dt);
        (
            h * f * g,
            dh_ds * cos - dh_dt * sin,
            dh_ds * sin + dh_dt * cos,
        )
    }

    fn max_slope(&self) -> f64 {
        self.height_m
            * BUMP_MAX_SLOPE
            * (1.0 / self.front_width_m().min(self.half_width_m) + 2.0 / self.length_m)
    }
}

/// The regional tilt: a plane inside the square, levelled off (clamped) outside it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tilt {
    grad_east: f64,
    grad_north: f64,
    half_m: f64,
}

impl Tilt {
    #[inline]
    fn relief_gradient(&self, east_m: f64, north_m: f64) -> (f64, f64, f64) {
        let e = east_m.clamp(-self.half_m, self.half_m);
        let n = north_m.clamp(-self.half_m, self.half_m);
        let ge = if east_m.abs() < self.half_m {
            self.grad_east
        } else {
            0.0
        };
        let gn = if north_m.abs() < self.half_m {
            self.grad_north
        } else {
            0.0
        };
        (self.grad_east * e + self.grad_north * n, ge, gn)
    }

    fn bound_m(&self) -> f64 {
        self.half_m * (self.grad_east.abs() + self.grad_north.abs())
    }
}

/// The surface at one point, from one query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceSample {
    /// Height of the surface (rocks included), m; equals [`Terrain::elevation_m`].
    pub elevation_m: f64,
    /// Height of the rock layer above the ground, m (0 where there is no rock).
    pub rock_height_m: f64,
    /// d(elevation)/d(east) and d(elevation)/d(north) (analytic).
    pub gradient_east: f64,
    pub gradient_north: f64,
}

impl SurfaceSample {
    /// Upward unit normal.
    pub fn normal(&self) -> Vector3<f64> {
        Vector3::new(-self.gradient_east, -self.gradient_north, 1.0).normalize()
    }

    /// Slope angle from the horizontal, rad.
    pub fn slope_rad(&self) -> f64 {
        self.gradient_east.hypot(self.gradient_north).atan()
    }
}

/// Reusable buffers for [`Terrain::sample_row`].
#[derive(Debug, Clone, Default)]
pub struct RowScratch {
    base: Vec<(f64, f64, f64)>,
    albedo: Vec<(f64, f64, f64)>,
    waves: Vec<[f64; 7]>,
}

/// The heightfield. Cheap to query; build once and share.
#[derive(Debug, Clone)]
pub struct Terrain {
    params: TerrainParams,
    base: FractalSurface,
    tilt: Tilt,
    ridges: Vec<Ridge>,
    /// Unit-RMS albedo pattern.
    albedo: FractalSurface,
    craters: CraterField,
    rocks: RockField,
    max_elevation_m: f64,
    smooth_slope_bound: f64,
}

impl Terrain {
    /// The terrain of `(seed, params)`. Never fails: out-of-range parameters are clamped into
    /// range first (see [`Terrain::try_new`] to reject them instead).
    pub fn new(seed: u64, params: TerrainParams) -> Self {
        let built = sanitized(&params);
        Self::build(seed, params, &built)
    }

    /// The terrain of `(seed, params)` after [`TerrainParams::validate`].
    pub fn try_new(seed: u64, params: TerrainParams) -> Result<Self, TerrainError> {
        params.validate()?;
        Ok(Self::build(seed, params.clone(), &params))
    }

    fn build(seed: u64, params: TerrainParams, p: &TerrainParams) -> Self {
        let stream = |s: u64| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(s);
            rng
        };
        let base = FractalSurface::new(
            &mut stream(FRACTAL_STREAM),
            &FractalSpec {
                rms_m: p.base_amplitude_m,
                longest_wavelength_m: p.base_wavelength_m,
                octaves: p.base_octaves,
                waves_per_octave: p.waves_per_octave,
                hurst: p.base_hurst,
            },
        );

        // Albedo: a fractal of its own with RMS 1/3 (clipped to [-1, 1]), 64 m down to 4 m, six
        // directions per octave (a handful of plane waves would print a regular lattice on
        // the images).
        let mut rng = stream(ALBEDO_STREAM);
        let albedo = FractalSurface::new(
            &mut rng,
            &FractalSpec {
                rms_m: 1.0 / 3.0,
                longest_wavelength_m: 64.0,
                octaves: 5,
                waves_per_octave: 6,
                hurst: 0.5,
            },
        );

        let half = p.half_extent_m;
        let mut rng = stream(CRATER_STREAM);
        let (d_min, d_max, b) = (
            p.crater_diameter_min_m,
            p.crater_diameter_max_m,
            p.crater_size_exponent,
        );
        let craters: Vec<Crater> = (0..p.crater_count)
            .map(|_| {
                let diameter_m = diameter_from_uniform(rng.random(), d_min, d_max, b);
                let centre_east_m = rng.random_range(-half..=half);
                let centre_north_m = rng.random_range(-half..=half);
                let degraded = rng.random::<f64>() >= 1.0 - p.crater_degraded_fraction;
                let u: f64 = rng.random();
                let depth_to_diameter = if degraded {
                    p.degraded_depth_to_diameter_min
                        + u * (p.degraded_depth_to_diameter_max - p.degraded_depth_to_diameter_min)
                } else {
                    DEPTH_TO_DIAMETER
                };
                Crater {
                    centre_east_m,
                    centre_north_m,
                    diameter_m,
                    depth_to_diameter,
                    degraded,
                }
            })
            .collect();
        // About one small crater's influence disc per cell.
        let craters = CraterField::new(craters, (4.0 * d_min).clamp(4.0, 64.0));

        let rocks = match &p.rocks {
            Some(r) => sample_rocks(&mut stream(ROCK_STREAM), r, half),
            None => Vec::new(),
        };
        let rocks = RockField::new(rocks);

        let mut rng = stream(RIDGE_STREAM);
        let rp = &p.ridges;
        let ridges: Vec<Ridge> = (0..rp.ridge_count + rp.scarp_count)
            .map(|i| Ridge {
                centre_east_m: rng.random_range(-half..=half),
                centre_north_m: rng.random_range(-half..=half),
                heading_rad: rng.random_range(0.0..TAU),
                length_m: rp.length_m * rng.random_range(0.5..=1.0),
                half_width_m: rp.half_width_m,
                height_m: rp.height_m * rng.random_range(0.5..=1.0),
                scarp: i >= rp.ridge_count,
            })
            .collect();

        let slope = p.regional_slope_deg.to_radians().tan();
        let azimuth = p.regional_slope_azimuth_deg.to_radians();
        let tilt = Tilt {
            grad_east: slope * azimuth.sin(),
            grad_north: slope * azimuth.cos(),
            half_m: half,
        };

        let ridge_sum: f64 = ridges.iter().map(|r| r.height_m).sum();
        let max_elevation_m = base.amplitude_bound_m()
            + tilt.bound_m()
            + ridge_sum
            + craters.max_relief_m()
            + rocks.max_height_m();
        let smooth_slope_bound = base.slope_bound()
            + slope
            + ridges.iter().map(Ridge::max_slope).sum::<f64>()
            + craters.max_slope();
        Terrain {
            params,
            base,
            tilt,
            ridges,
            albedo,
            craters,
            rocks,
            max_elevation_m,
            smooth_slope_bound,
        }
    }

    pub fn params(&self) -> &TerrainParams {
        &self.params
    }

    pub fn craters(&self) -> &[Crater] {
        self.craters.craters()
    }

    pub fn rocks(&self) -> &[Rock] {
        self.rocks.rocks()
    }

    pub fn ridges(&self) -> &[Ridge] {
        &self.ridges
    }

    /// The fractal base surface.
    pub fn base(&self) -> &FractalSurface {
        &self.base
    }

    /// Height of the ground under the rocks (map `up`) at (east, north), m.
    #[inline]
    pub fn ground_elevation_m(&self, east_m: f64, north_m: f64) -> f64 {
        let mut h = self.base.height_m(east_m, north_m);
        h += self.tilt.relief_gradient(east_m, north_m).0;
        for r in &self.ridges {
            h += r.relief_gradient(east_m, north_m).0;
        }
        h + self.craters.relief_m(east_m, north_m)
    }

    /// Height of the rock layer above the ground at (east, north), m (0 off the rocks).
    #[inline]
    pub fn rock_height_m(&self, east_m: f64, north_m: f64) -> f64 {
        self.rocks.height_m(east_m, north_m)
    }

    /// Height of the surface (map `up`) at (east, north), m. Finite for finite input.
    #[inline]
    pub fn elevation_m(&self, east_m: f64, north_m: f64) -> f64 {
        self.ground_elevation_m(east_m, north_m) + self.rocks.height_m(east_m, north_m)
    }

    /// Ground height and rock-layer height at (east, north), m (their sum is the elevation).
    #[inline]
    pub fn ground_and_rock_m(&self, east_m: f64, north_m: f64) -> (f64, f64) {
        (
            self.ground_elevation_m(east_m, north_m),
            self.rocks.height_m(east_m, north_m),
        )
    }

    /// Elevation, rock height and analytic gradient at (east, north), from one query.
    #[inline]
    pub fn sample(&self, east_m: f64, north_m: f64) -> SurfaceSample {
        let (mut h, mut ge, mut gn) = self.base.height_gradient(east_m, north_m);
        let mut add = |(dh, de, dn): (f64, f64, f64)| {
            h += dh;
            ge += de;
            gn += dn;
        };
        add(self.tilt.relief_gradient(east_m, north_m));
        for r in &self.ridges {
            add(r.relief_gradient(east_m, north_m));
        }
        add(self.craters.relief_gradient(east_m, north_m));
        let (rock, re, rn) = self.rocks.height_gradient(east_m, north_m);
        SurfaceSample {
            elevation_m: h + rock,
            rock_height_m: rock,
            gradient_east: ge + re,
            gradient_north: gn + rn,
        }
    }

    /// [`Terrain::sample`] along a row of cells `east_m = east0_m + j * step_m` at `north_m`,
    /// `j` in `0..len`, handed to `each(j, sample)`. The fractal part comes from a rotation
    /// recurrence (see [`FractalSurface::row_height_gradient`]), so heights agree with
    /// [`Terrain::elevation_m`] to about 1e-9 m rather than bit for bit. `scratch` is reused.
    pub fn sample_row(
        &self,
        east0_m: f64,
        north_m: f64,
        step_m: f64,
        len: usize,
        scratch: &mut RowScratch,
        mut each: impl FnMut(usize, SurfaceSample),
    ) {
        scratch.base.resize(len, (0.0, 0.0, 0.0));
        let base = scratch.base.get_mut(..len).unwrap_or(&mut []);
        self.base
            .row_height_gradient(east0_m, north_m, step_m, &mut scratch.waves, base);
        for (j, &(mut h, mut ge, mut gn)) in base.iter().enumerate() {
            let east_m = east0_m + j as f64 * step_m;
            let mut add = |(dh, de, dn): (f64, f64, f64)| {
                h += dh;
                ge += de;
                gn += dn;
            };
            add(self.tilt.relief_gradient(east_m, north_m));
            for r in &self.ridges {
                add(r.relief_gradient(east_m, north_m));
            }
            add(self.craters.relief_gradient(east_m, north_m));
            let (rock, re, rn) = self.rocks.height_gradient(east_m, north_m);
            each(
                j,
                SurfaceSample {
                    elevation_m: h + rock,
                    rock_height_m: rock,
                    gradient_east: ge + re,
                    gradient_north: gn + rn,
                },
            );
        }
    }

    /// No point of the surface is higher than this, m (a bound, not the attained maximum).
    pub fn max_elevation_m(&self) -> f64 {
        self.max_elevation_m
    }

    /// No slope of the ground under the rocks is steeper than this (rise over run): a true,
    /// loose bound (crater slopes are summed over each index cell).
    pub fn ground_slope_bound(&self) -> f64 {
        self.smooth_slope_bound
    }

    /// No rock is taller than this, m.
    pub fn rock_max_height_m(&self) -> f64 {
        self.rocks.max_height_m()
    }

    /// No rock flank is steeper than this (rise over run).
    pub fn rock_max_slope(&self) -> f64 {
        self.rocks.max_slope()
    }

    /// The smallest rock diameter, m (0 without rocks).
    pub fn rock_min_diameter_m(&self) -> f64 {
        self.rocks.min_diameter_m()
    }

    /// Upward unit normal at (east, north), map frame, from the analytic gradient.
    pub fn normal(&self, east_m: f64, north_m: f64) -> Vector3<f64> {
        self.sample(east_m, north_m).normal()
    }

    /// Normal albedo at (east, north): the mean with a fractal variation of relative RMS
    /// `albedo_variation / 3`, within +-`albedo_variation`, and in [0, 1].
    pub fn albedo(&self, east_m: f64, north_m: f64) -> f64 {
        self.albedo_of(self.albedo.height_m(east_m, north_m))
    }

    fn albedo_of(&self, pattern: f64) -> f64 {
        let pattern = pattern.clamp(-1.0, 1.0);
        (self.params.albedo_mean * (1.0 + self.params.albedo_variation * pattern)).clamp(0.0, 1.0)
    }

    /// [`Terrain::albedo`] along a row of cells `east_m = east0_m + j * step_m`, `j` in
    /// `0..out.len()` (agreeing to about 1e-9, as [`Terrain::sample_row`] does).
    pub fn albedo_row(
        &self,
        east0_m: f64,
        north_m: f64,
        step_m: f64,
        scratch: &mut RowScratch,
        out: &mut [f64],
    ) {
        scratch.albedo.resize(out.len(), (0.0, 0.0, 0.0));
        let pattern = scratch.albedo.get_mut(..out.len()).unwrap_or(&mut []);
        self.albedo
            .row_height_gradient(east0_m, north_m, step_m, &mut scratch.waves, pattern);
        for (a, &(p, _, _)) in out.iter_mut().zip(pattern.iter()) {
            *a = self.albedo_of(p);
        }
    }
}

/// Why a [`TerrainParams`] is unusable; every variant names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TerrainError {
    #[error("terrain parameter `{field}` must be a finite number, got {value}")]
    NotFinite { field: &'static str, value: f64 },
    #[error("terrain parameter `{field}` must be in {range}, got {value}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        range: &'static str,
    },
    #[error("terrain parameter `{field}` ({value}) must be greater than `{lower_field}` ({lower})")]
    NotAbove {
        field: &'static str,
        value: f64,
        lower_field: &'static str,
        lower: f64,
    },
    #[error("terrain parameter `{field}` gives {value} {what}, more than the limit of {limit}")]
    TooMany {
        field: &'static str,
        what: &'static str,
        value: f64,
        limit: f64,
    },
}

impl TerrainError {
    /// The field that was wrong.
    pub fn field(&self) -> &'static str {
        match self {
            TerrainError::NotFinite { field, .. }
            | TerrainError::OutOfRange { field, .. }
            | TerrainError::NotAbove { field, .. }
            | TerrainError::TooMany { field, .. } => field,
        }
    }
}

/// `value` must be finite and `ok`.
fn check(
    field: &'static str,
    value: f64,
    ok: impl Fn(f64) -> bool,
    range: &'static str,
) -> Result<(), TerrainError> {
    if !value.is_finite() {
        return Err(TerrainError::NotFinite { field, value });
    }
    if !ok(value) {
        return Err(TerrainError::OutOfRange {
            field,
            value,
            range,
        });
    }
    Ok(())
}

fn above(
    field: &'static str,
    value: f64,
    lower_field: &'static str,
    lower: f64,
) -> Result<(), TerrainError> {
    if !value.is_finite() {
        return Err(TerrainError::NotFinite { field, value });
    }
    if value <= lower {
        return Err(TerrainError::NotAbove {
            field,
            value,
            lower_field,
            lower,
        });
    }
    Ok(())
}

fn at_most(
    field: &'static str,
    what: &'static str,
    value: f64,
    limit: f64,
) -> Result<(), TerrainError> {
    if value > limit {
        return Err(TerrainError::TooMany {
            field,
            what,
            value,
            limit,
        });
    }
    Ok(())
}

fn validate(p: &TerrainParams) -> Result<(), TerrainError> {
    check(
        "half_extent_m",
        p.half_extent_m,
        |v| (0.0..=MAX_HALF_EXTENT_M).contains(&v),
        "[0, 50000] m",
    )?;
    at_most(
        "crater_count",
        "craters",
        p.crater_count as f64,
        MAX_CRATERS as f64,
    )?;
    let d_min = p.crater_diameter_min_m;
    check(
        "crater_diameter_min_m",
        d_min,
        |v| v > 0.0 && v <= 10_000.0,
        "(0, 10000] m",
    )?;
    above(
        "crater_diameter_max_m",
        p.crater_diameter_max_m,
        "crater_diameter_min_m",
        d_min,
    )?;
    check(
        "crater_diameter_max_m",
        p.crater_diameter_max_m,
        |v| v <= 10_000.0,
        "(crater_diameter_min_m, 10000] m",
    )?;
    check(
        "crater_size_exponent",
        p.crater_size_exponent,
        |v| v > 0.0 && v <= 6.0,
        "(0, 6]",
    )?;
    check(
        "crater_degraded_fraction",
        p.crater_degraded_fraction,
        |v| (0.0..=1.0).contains(&v),
        "[0, 1]",
    )?;
    let dd_min = p.degraded_depth_to_diameter_min;
    check(
        "degraded_depth_to_diameter_min",
        dd_min,
        |v| v > 0.0 && v <= DEPTH_TO_DIAMETER,
        "(0, 0.2]",
    )?;
    check(
        "degraded_depth_to_diameter_max",
        p.degraded_depth_to_diameter_max,
        |v| v >= dd_min && v <= DEPTH_TO_DIAMETER,
        "[degraded_depth_to_diameter_min, 0.2]",
    )?;
    check(
        "base_amplitude_m",
        p.base_amplitude_m,
        |v| (0.0..=1000.0).contains(&v),
        "[0, 1000] m",
    )?;
    check(
        "base_wavelength_m",
        p.base_wavelength_m,
        |v| v > 0.0 && v <= 1e6,
        "(0, 1e6] m",
    )?;
    check(
        "waves_per_octave",
        p.waves_per_octave as f64,
        |v| (1.0..=64.0).contains(&v),
        "1..=64",
    )?;
    at_most(
        "base_octaves",
        "plane waves (octaves x waves_per_octave)",
        (p.base_octaves as f64) * (p.waves_per_octave as f64),
        MAX_WAVES as f64,
    )?;
    check(
        "base_hurst",
        p.base_hurst,
        |v| v > 0.0 && v <= 1.0,
        "(0, 1]",
    )?;
    check(
        "regional_slope_deg",
        p.regional_slope_deg,
        |v| (0.0..=30.0).contains(&v),
        "[0, 30] degrees",
    )?;
    check(
        "regional_slope_azimuth_deg",
        p.regional_slope_azimuth_deg,
        |_| true,
        "finite degrees",
    )?;
    let r = &p.ridges;
    at_most(
        "ridges.ridge_count",
        "ridges and scarps",
        (r.ridge_count as f64) + (r.scarp_count as f64),
        MAX_RIDGES as f64,
    )?;
    check(
        "ridges.height_m",
        r.height_m,
        |v| (0.0..=1000.0).contains(&v),
        "[0, 1000] m",
    )?;
    check(
        "ridges.half_width_m",
        r.half_width_m,
        |v| v > 0.0 && v <= 1e5,
        "(0, 1e5] m",
    )?;
    check(
        "ridges.length_m",
        r.length_m,
        |v| v > 0.0 && v <= 1e6,
        "(0, 1e6] m",
    )?;
    if let Some(rocks) = &p.rocks {
        check(
            "rocks.abundance_k",
            rocks.abundance_k,
            |v| v > 0.0 && v <= 0.5,
            "(0, 0.5]",
        )?;
        check(
            "rocks.diameter_min_m",
            rocks.diameter_min_m,
            |v| v > 0.0 && v <= 10.0,
            "(0, 10] m",
        )?;
        above(
            "rocks.diameter_max_m",
            rocks.diameter_max_m,
            "rocks.diameter_min_m",
            rocks.diameter_min_m,
        )?;
        check(
            "rocks.diameter_max_m",
            rocks.diameter_max_m,
            |v| v <= 10.0,
            "(rocks.diameter_min_m, 10] m",
        )?;
        check(
            "rocks.height_to_diameter",
            rocks.height_to_diameter,
            |v| v > 0.0 && v <= 1.0,
            "(0, 1]",
        )?;
        at_most(
            "rocks.abundance_k",
            "rocks expected in the square",
            rocks.rocks_per_m2() * p.area_km2() * 1e6,
            MAX_ROCKS,
        )?;
    }
    check(
        "albedo_mean",
        p.albedo_mean,
        |v| (0.0..=1.0).contains(&v),
        "[0, 1]",
    )?;
    check(
        "albedo_variation",
        p.albedo_variation,
        |v| (0.0..=1.0).contains(&v),
        "[0, 1]",
    )?;
    Ok(())
}

/// `v` clamped into `[lo, hi]` (`lo <= hi`), `fallback` when not finite.
fn fix(v: f64, lo: f64, hi: f64, fallback: f64) -> f64 {
    if v.is_finite() {
        v.max(lo).min(hi)
    } else {
        fallback
    }
}

/// `p` with every field forced into range (what [`Terrain::new`] builds from). Unlike
/// [`TerrainParams::validate`] it accepts `crater_diameter_min_m == crater_diameter_max_m`
/// (every crater that size).
fn sanitized(p: &TerrainParams) -> TerrainParams {
    let d = TerrainParams::default();
    let half_extent_m = fix(p.half_extent_m.abs(), 0.0, MAX_HALF_EXTENT_M, 0.0);
    let d_min = fix(
        p.crater_diameter_min_m,
        0.1,
        10_000.0,
        d.crater_diameter_min_m,
    );
    let d_max = fix(p.crater_diameter_max_m, d_min, 10_000.0, d_min);
    let dd_min = fix(
        p.degraded_depth_to_diameter_min,
        0.001,
        DEPTH_TO_DIAMETER,
        0.04,
    );
    let waves_per_octave = p.waves_per_octave.clamp(1, 64);
    let ridge_count = p.ridges.ridge_count.min(MAX_RIDGES);
    let rocks = p.rocks.map(|r| {
        let rock_min = fix(r.diameter_min_m, 0.01, 10.0, 0.1);
        RockParams {
            abundance_k: fix(r.abundance_k, 1e-6, 0.5, 0.02),
            diameter_min_m: rock_min,
            diameter_max_m: fix(r.diameter_max_m, rock_min, 10.0, rock_min),
            height_to_diameter: fix(r.height_to_diameter, 0.01, 1.0, 0.5),
        }
    });
    TerrainParams {
        half_extent_m,
        crater_count: p.crater_count.min(MAX_CRATERS),
        crater_diameter_min_m: d_min,
        crater_diameter_max_m: d_max,
        crater_size_exponent: fix(p.crater_size_exponent, 0.0, 6.0, 2.0),
        crater_degraded_fraction: fix(p.crater_degraded_fraction, 0.0, 1.0, 0.0),
        degraded_depth_to_diameter_min: dd_min,
        degraded_depth_to_diameter_max: fix(
            p.degraded_depth_to_diameter_max,
            dd_min,
            DEPTH_TO_DIAMETER,
            dd_min,
        ),
        base_amplitude_m: fix(p.base_amplitude_m, 0.0, 1000.0, 0.0),
        base_wavelength_m: fix(p.base_wavelength_m, 1e-3, 1e6, d.base_wavelength_m),
        base_octaves: p.base_octaves.min(MAX_WAVES / waves_per_octave),
        base_hurst: fix(p.base_hurst, 1e-3, 1.0, d.base_hurst),
        waves_per_octave,
        regional_slope_deg: fix(p.regional_slope_deg, 0.0, 30.0, 0.0),
        regional_slope_azimuth_deg: fix(p.regional_slope_azimuth_deg, -1e6, 1e6, 0.0),
        ridges: RidgeParams {
            ridge_count,
            scarp_count: p.ridges.scarp_count.min(MAX_RIDGES - ridge_count),
            height_m: fix(p.ridges.height_m, 0.0, 1000.0, 0.0),
            half_width_m: fix(p.ridges.half_width_m, 1e-3, 1e5, 1.0),
            length_m: fix(p.ridges.length_m, 1e-3, 1e6, 1.0),
        },
        rocks,
        albedo_mean: fix(p.albedo_mean, 0.0, 1.0, d.albedo_mean),
        albedo_variation: fix(p.albedo_variation, 0.0, 1.0, 0.0),
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use crate::crater::{RIM_TO_DIAMETER, cumulative_fraction};

    fn flat_with_one_crater() -> Terrain {
        Terrain::new(
            3,
            TerrainParams {
                crater_count: 1,
                crater_degraded_fraction: 0.0,
                base_amplitude_m: 0.0,
                half_extent_m: 0.0,
                crater_diameter_min_m: 40.0,
                crater_diameter_max_m: 40.0,
                ..TerrainParams::default()
            },
        )
    }

    #[test]
    fn same_seed_same_surface_other_seed_other_surface() {
        for params in [TerrainParams::default(), TerrainParams::landing_site()] {
            let a = Terrain::new(7, params.clone());
            let b = Terrain::new(7, params.clone());
            let c = Terrain::new(8, params);
            let mut differs = 0;
            for i in -20..20 {
                let (e, n) = (f64::from(i) * 17.3, f64::from(i) * -9.1);
                assert_eq!(a.elevation_m(e, n), b.elevation_m(e, n));
                assert_eq!(a.sample(e, n), b.sample(e, n));
                if (a.elevation_m(e, n) - c.elevation_m(e, n)).abs() > 1e-3 {
                    differs += 1;
                }
            }
            assert!(differs > 30, "{differs}");
            assert_eq!(a.craters(), b.craters());
            assert_eq!(a.rocks(), b.rocks());
        }
    }

    #[test]
    fn craters_follow_the_params() {
        let params = TerrainParams::default();
        let t = Terrain::new(1, params.clone());
        assert_eq!(t.craters().len(), params.crater_count);
        // The lunar equilibrium density above 3 m, over 0.64 km².
        let want = EQUILIBRIUM_N_KM2_M2 / 9.0 * 0.64;
        assert!(
            (params.crater_count as f64 - want).abs() < 1.0,
            "{}",
            params.crater_count
        );
        assert!((params.crater_density_per_km2() - EQUILIBRIUM_N_KM2_M2 / 9.0).abs() < 2.0);
        for c in t.craters() {
            assert!((3.0..=60.0).contains(&c.diameter_m), "{c:?}");
            assert!(c.centre_east_m.abs() <= 400.0 && c.centre_north_m.abs() <= 400.0);
            if c.degraded {
                assert!((0.04..=0.14).contains(&c.depth_to_diameter), "{c:?}");
            } else {
                assert_eq!(c.depth_to_diameter, DEPTH_TO_DIAMETER);
            }
        }
        let small = t.craters().iter().filter(|c| c.diameter_m < 15.0).count();
        assert!(
            small > t.craters().len() / 2,
            "power law: mostly small craters, {small}"
        );
        let degraded = t.craters().iter().filter(|c| c.degraded).count() as f64;
        let frac = degraded / t.craters().len() as f64;
        assert!((frac - 0.5).abs() < 0.03, "{frac}");
    }

    /// KS statistic of `sample` against `cdf`.
    fn ks(mut sample: Vec<f64>, cdf: impl Fn(f64) -> f64) -> f64 {
        sample.sort_by(f64::total_cmp);
        let n = sample.len() as f64;
        sample
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let f = cdf(x);
                (f - i as f64 / n).max((i + 1) as f64 / n - f)
            })
            .fold(0.0, f64::max)
    }

    /// One-sample Kolmogorov-Smirnov test of the crater diameters against the truncated power
    /// law: the statistic stays below the 1 % critical value 1.63 / sqrt(n) for the configured
    /// exponent, and exceeds it for an exponent 0.25 off (the test can tell them apart).
    #[test]
    fn crater_diameters_follow_the_cumulative_power_law() {
        for (seed, b, d_min, d_max) in [
            (1u64, 2.0, 2.0, 200.0),
            (2, 3.0, 1.0, 50.0),
            (3, 1.5, 5.0, 500.0),
        ] {
            let params = TerrainParams {
                half_extent_m: 2000.0,
                crater_size_exponent: b,
                crater_diameter_min_m: d_min,
                crater_diameter_max_m: d_max,
                base_amplitude_m: 0.0,
                ..TerrainParams::default()
            }
            .with_crater_density_per_km2(250.0);
            let t = Terrain::try_new(seed, params).unwrap();
            let d: Vec<f64> = t.craters().iter().map(|c| c.diameter_m).collect();
            let n = d.len();
            assert_eq!(n, 4000);
            let critical = 1.63 / (n as f64).sqrt();
            let stat = ks(d.clone(), |x| cumulative_fraction(x, d_min, d_max, b));
            let wrong_lo = ks(d.clone(), |x| {
                cumulative_fraction(x, d_min, d_max, b - 0.25)
            });
            let wrong_hi = ks(d, |x| cumulative_fraction(x, d_min, d_max, b + 0.25));
            println!(
                "b = {b}: n {n}, KS D {stat:.4} (1% critical {critical:.4}); vs b-0.25 {wrong_lo:.4}, b+0.25 {wrong_hi:.4}"
            );
            assert!(stat < critical, "b = {b}: D = {stat} >= {critical}");
            assert!(wrong_lo > critical && wrong_hi > critical);
        }
    }

    #[test]
    fn a_crater_is_a_bowl_with_a_rim() {
        let t = flat_with_one_crater();
        let c = t.craters()[0];
        assert_eq!((c.centre_east_m, c.centre_north_m), (0.0, 0.0));
        let floor = -(DEPTH_TO_DIAMETER - RIM_TO_DIAMETER) * 40.0;
        assert!((t.elevation_m(0.0, 0.0) - floor).abs() < 1e-9);
        assert!((t.elevation_m(0.0, 20.0) - RIM_TO_DIAMETER * 40.0).abs() < 1e-9);
        assert_eq!(t.elevation_m(0.0, 61.0), 0.0);
        // Inside the bowl the normal leans toward the centre with the analytic slope.
        let rho = 0.5;
        let slope = 2.0 * DEPTH_TO_DIAMETER * 40.0 * rho / 20.0;
        let n = t.normal(10.0, 0.0);
        let want = Vector3::new(-slope, 0.0, 1.0).normalize();
        assert!((n - want).norm() < 1e-9, "{n} vs {want}");
        assert!((t.normal(0.0, 61.0) - Vector3::z()).norm() < 1e-12);
    }

    /// Rim-crest-to-floor depth over diameter of fresh craters, measured on the generated
    /// surface (fractal base included): about Pike's 0.2.
    #[test]
    fn fresh_craters_measure_depth_over_diameter_of_one_fifth() {
        let t = Terrain::new(
            4,
            TerrainParams {
                half_extent_m: 1500.0,
                crater_count: 60,
                crater_diameter_min_m: 30.0,
                crater_diameter_max_m: 80.0,
                crater_degraded_fraction: 0.0,
                ..TerrainParams::default()
            },
        );
        let cs = t.craters();
        let mut ratios = Vec::new();
        for (i, c) in cs.iter().enumerate() {
            let isolated = cs.iter().enumerate().all(|(j, o)| {
                i == j
                    || (o.centre_east_m - c.centre_east_m)
                        .hypot(o.centre_north_m - c.centre_north_m)
                        > 1.6 * (o.influence_radius_m() + c.radius_m())
            });
            if !isolated {
                continue;
            }
            let r = c.radius_m();
            let at = |rho: f64, az: f64| {
                t.elevation_m(
                    c.centre_east_m + rho * r * az.cos(),
                    c.centre_north_m + rho * r * az.sin(),
                )
            };
            let mut floor = f64::INFINITY;
            let mut rim_sum = 0.0;
            let dirs = 36;
            for k in 0..dirs {
                let az = f64::from(k) * TAU / f64::from(dirs);
                for s in 0..=10 {
                    floor = floor.min(at(0.02 * f64::from(s), az));
                }
                let crest = (0..=40)
                    .map(|s| at(0.8 + 0.01 * f64::from(s), az))
                    .fold(f64::NEG_INFINITY, f64::max);
                rim_sum += crest;
            }
            ratios.push((rim_sum / f64::from(dirs) - floor) / c.diameter_m);
        }
        let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
        println!(
            "fresh d/D on the surface: {} craters, mean {mean:.4}, {ratios:.3?}",
            ratios.len()
        );
        assert!(ratios.len() >= 10, "{}", ratios.len());
        assert!((mean - 0.2).abs() < 0.01, "{mean}");
        assert!(ratios.iter().all(|r| (r - 0.2).abs() < 0.03), "{ratios:?}");
    }

    #[test]
    fn surface_is_finite_bounded_and_a_few_metres_away_from_craters() {
        for params in [TerrainParams::default(), TerrainParams::landing_site()] {
            let t = Terrain::new(11, params);
            let bound = t.max_elevation_m();
            let mut far_max: f64 = 0.0;
            for i in -200..200 {
                for j in -20..20 {
                    let (e, n) = (f64::from(i) * 4.3, f64::from(j) * 41.0);
                    let h = t.elevation_m(e, n);
                    assert!(h.is_finite() && h <= bound, "{h} at ({e}, {n})");
                    let normal = t.normal(e, n);
                    assert!((normal.norm() - 1.0).abs() < 1e-12 && normal.z > 0.0);
                }
                far_max = far_max.max(t.elevation_m(1e5 + f64::from(i) * 7.0, -3e5).abs());
            }
            assert!(
                far_max > 0.5 && far_max < 8.0,
                "base relief is a few metres: {far_max}"
            );
            assert!(t.elevation_m(1e12, -1e12).is_finite());
        }
    }

    /// The analytic gradient of the whole surface (rocks, ridges, tilt included) matches
    /// central differences of the elevation, except on creases (crater crests, rock edges).
    #[test]
    fn analytic_gradient_matches_finite_differences() {
        let t = Terrain::new(12, TerrainParams::landing_site());
        let mut checked = 0;
        for i in 0..4000 {
            let (e, n) = (
                f64::from(i) * 0.1917 - 380.0,
                f64::from(i).mul_add(-0.173, 350.0),
            );
            let s = t.sample(e, n);
            assert_eq!(s.elevation_m, t.elevation_m(e, n));
            assert_eq!(s.rock_height_m, t.rock_height_m(e, n));
            let d = 1e-5;
            let fe = (t.elevation_m(e + d, n) - t.elevation_m(e - d, n)) / (2.0 * d);
            let fnn = (t.elevation_m(e, n + d) - t.elevation_m(e, n - d)) / (2.0 * d);
            // One-sided differences agree away from creases.
            let fe_r = (t.elevation_m(e + d, n) - s.elevation_m) / d;
            let fe_l = (s.elevation_m - t.elevation_m(e - d, n)) / d;
            if (fe_r - fe_l).abs() > 1e-3 {
                continue;
            }
            checked += 1;
            assert!(
                (fe - s.gradient_east).abs() < 1e-4 && (fnn - s.gradient_north).abs() < 1e-4,
                "({e}, {n}): {fe} {} / {fnn} {}",
                s.gradient_east,
                s.gradient_north
            );
        }
        assert!(checked > 3800, "{checked}");
    }

    #[test]
    fn landing_site_has_rocks_ridges_and_a_tilt() {
        let t = Terrain::new(2, TerrainParams::landing_site());
        assert_eq!(t.ridges().len(), 3);
        assert_eq!(t.ridges().iter().filter(|r| r.scarp).count(), 1);
        let area = 800.0 * 800.0;
        let want = RockParams::default().rocks_per_m2() * area;
        assert!(
            (t.rocks().len() as f64 - want).abs() < 1.0,
            "{}",
            t.rocks().len()
        );
        assert!((t.rock_max_slope() - 2.0).abs() < 1e-9);
        assert!(t.rock_max_height_m() <= 1.0 && t.rock_max_height_m() > 0.3);
        // A rock stands on the ground with its height.
        let r = t.rocks().iter().copied().fold(t.rocks()[0], |a, b| {
            if b.diameter_m > a.diameter_m { b } else { a }
        });
        let (ground, rock) = t.ground_and_rock_m(r.centre_east_m, r.centre_north_m);
        assert!((rock - r.height_m).abs() < 1e-9, "{rock} {r:?}");
        assert_eq!(
            ground + rock,
            t.elevation_m(r.centre_east_m, r.centre_north_m)
        );
        // The regional slope: 1.5 degrees rising toward azimuth 35.
        let flat = Terrain::new(
            2,
            TerrainParams {
                crater_count: 0,
                base_amplitude_m: 0.0,
                rocks: None,
                ridges: RidgeParams::default(),
                ..TerrainParams::landing_site()
            },
        );
        let rise = flat.elevation_m(
            100.0 * 35f64.to_radians().sin(),
            100.0 * 35f64.to_radians().cos(),
        ) - flat.elevation_m(0.0, 0.0);
        assert!(
            (rise - 100.0 * 1.5f64.to_radians().tan()).abs() < 1e-9,
            "{rise}"
        );
        assert!((flat.sample(3.0, 4.0).slope_rad() - 1.5f64.to_radians()).abs() < 1e-12);
        assert_eq!(
            flat.elevation_m(500.0, 0.0),
            flat.elevation_m(900.0, 0.0),
            "levels off"
        );
    }

    #[test]
    fn default_and_landing_site_are_valid() {
        assert_eq!(TerrainParams::default().validate(), Ok(()));
        assert_eq!(TerrainParams::landing_site().validate(), Ok(()));
    }

    #[test]
    fn validation_errors_name_the_field() {
        let d = TerrainParams::default;
        let rocks = |f: &dyn Fn(&mut RockParams)| {
            let mut r = RockParams::default();
            f(&mut r);
            TerrainParams {
                rocks: Some(r),
                ..d()
            }
        };
        let cases: Vec<(TerrainParams, &str)> = vec![
            (
                TerrainParams {
                    half_extent_m: -1.0,
                    ..d()
                },
                "half_extent_m",
            ),
            (
                TerrainParams {
                    half_extent_m: f64::NAN,
                    ..d()
                },
                "half_extent_m",
            ),
            (
                TerrainParams {
                    half_extent_m: 1e9,
                    ..d()
                },
                "half_extent_m",
            ),
            (
                TerrainParams {
                    crater_count: 2_000_000,
                    ..d()
                },
                "crater_count",
            ),
            (
                TerrainParams {
                    crater_diameter_min_m: -3.0,
                    ..d()
                },
                "crater_diameter_min_m",
            ),
            (
                TerrainParams {
                    crater_diameter_max_m: 3.0,
                    ..d()
                },
                "crater_diameter_max_m",
            ),
            (
                TerrainParams {
                    crater_diameter_max_m: 1.0,
                    ..d()
                },
                "crater_diameter_max_m",
            ),
            (
                TerrainParams {
                    crater_diameter_max_m: f64::INFINITY,
                    ..d()
                },
                "crater_diameter_max_m",
            ),
            (
                TerrainParams {
                    crater_size_exponent: -2.0,
                    ..d()
                },
                "crater_size_exponent",
            ),
            (
                TerrainParams {
                    crater_degraded_fraction: 1.5,
                    ..d()
                },
                "crater_degraded_fraction",
            ),
            (
                TerrainParams {
                    degraded_depth_to_diameter_min: 0.0,
                    ..d()
                },
                "degraded_depth_to_diameter_min",
            ),
            (
                TerrainParams {
                    degraded_depth_to_diameter_max: 0.01,
                    ..d()
                },
                "degraded_depth_to_diameter_max",
            ),
            (
                TerrainParams {
                    base_amplitude_m: -1.0,
                    ..d()
                },
                "base_amplitude_m",
            ),
            (
                TerrainParams {
                    base_wavelength_m: 0.0,
                    ..d()
                },
                "base_wavelength_m",
            ),
            (
                TerrainParams {
                    base_hurst: 1.5,
                    ..d()
                },
                "base_hurst",
            ),
            (
                TerrainParams {
                    base_hurst: f64::NAN,
                    ..d()
                },
                "base_hurst",
            ),
            (
                TerrainParams {
                    waves_per_octave: 0,
                    ..d()
                },
                "waves_per_octave",
            ),
            (
                TerrainParams {
                    base_octaves: 1000,
                    ..d()
                },
                "base_octaves",
            ),
            (
                TerrainParams {
                    regional_slope_deg: 45.0,
                    ..d()
                },
                "regional_slope_deg",
            ),
            (
                TerrainParams {
                    regional_slope_azimuth_deg: f64::NAN,
                    ..d()
                },
                "regional_slope_azimuth_deg",
            ),
            (
                TerrainParams {
                    ridges: RidgeParams {
                        ridge_count: 100,
                        ..RidgeParams::default()
                    },
                    ..d()
                },
                "ridges.ridge_count",
            ),
            (
                TerrainParams {
                    ridges: RidgeParams {
                        half_width_m: -5.0,
                        ..RidgeParams::default()
                    },
                    ..d()
                },
                "ridges.half_width_m",
            ),
            (
                TerrainParams {
                    ridges: RidgeParams {
                        height_m: f64::NAN,
                        ..RidgeParams::default()
                    },
                    ..d()
                },
                "ridges.height_m",
            ),
            (rocks(&|r| r.abundance_k = 0.0), "rocks.abundance_k"),
            (rocks(&|r| r.abundance_k = 0.6), "rocks.abundance_k"),
            (rocks(&|r| r.diameter_min_m = -0.1), "rocks.diameter_min_m"),
            (rocks(&|r| r.diameter_max_m = 0.1), "rocks.diameter_max_m"),
            (
                rocks(&|r| r.height_to_diameter = 0.0),
                "rocks.height_to_diameter",
            ),
            (
                TerrainParams {
                    half_extent_m: 20_000.0,
                    ..rocks(&|_| ())
                }
                .with_crater_density_per_km2(1.0),
                "rocks.abundance_k",
            ),
            (
                TerrainParams {
                    albedo_mean: 2.0,
                    ..d()
                },
                "albedo_mean",
            ),
            (
                TerrainParams {
                    albedo_variation: -0.1,
                    ..d()
                },
                "albedo_variation",
            ),
        ];
        for (params, field) in cases {
            let err = params.validate().unwrap_err();
            assert_eq!(err.field(), field, "{err}");
            assert!(err.to_string().contains(&format!("`{field}`")), "{err}");
            assert!(Terrain::try_new(1, params.clone()).is_err());
            // new() clamps instead, and still gives a finite, bounded surface.
            let t = Terrain::new(1, params);
            let h = t.elevation_m(3.0, -7.0);
            assert!(h.is_finite() && h <= t.max_elevation_m(), "{field}: {h}");
        }
    }

    #[test]
    fn albedo_varies_mildly() {
        let t = Terrain::new(5, TerrainParams::default());
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..1000 {
            let a = t.albedo(f64::from(i) * 0.7, f64::from(i) * 0.3);
            lo = lo.min(a);
            hi = hi.max(a);
        }
        assert!(
            lo >= 0.12 * 0.9 - 1e-12 && hi <= 0.12 * 1.1 + 1e-12,
            "{lo} {hi}"
        );
        assert!(hi - lo > 0.005, "{lo} {hi}");
        let row = {
            let mut out = vec![0.0; 100];
            t.albedo_row(-3.0, 8.0, 0.5, &mut RowScratch::default(), &mut out);
            out
        };
        for (j, a) in row.iter().enumerate() {
            assert!((a - t.albedo(-3.0 + 0.5 * j as f64, 8.0)).abs() < 1e-9);
        }
    }
}
