//! A deterministic synthetic lunar heightfield: a smooth base of random plane waves in a few
//! octaves (a few metres of relief) plus bowl-shaped craters with raised rims.
//!
//! The surface is analytic and defined everywhere on the map plane (ENU metres; the heights are
//! `up` coordinates). Craters lie inside a square of half-extent
//! [`TerrainParams::half_extent_m`] around the map origin; beyond it only the gentle base
//! undulation remains. The same `(seed, params)` always gives the same surface.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::crater::{Crater, CraterField};
use crate::trig;

/// The RNG stream the terrain is drawn from (sensor noise uses other streams of the same seed).
const TERRAIN_STREAM: u64 = 0x7e44_a1b0;

/// What the terrain looks like.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TerrainParams {
    /// Craters are scattered in `[-half_extent_m, half_extent_m]^2`, m.
    pub half_extent_m: f64,
    pub crater_count: usize,
    pub crater_diameter_min_m: f64,
    pub crater_diameter_max_m: f64,
    /// Exponent `b` of the cumulative size distribution `N(>D) ~ D^-b` (more small craters).
    pub crater_size_exponent: f64,
    /// Amplitude of the first (longest) base octave, m; later octaves shrink by
    /// [`TerrainParams::base_gain`] each.
    pub base_amplitude_m: f64,
    /// Wavelength of the first base octave, m; later octaves shorten by 2.3x each.
    pub base_wavelength_m: f64,
    pub base_octaves: usize,
    pub base_gain: f64,
    /// Plane waves per octave, each in a random direction.
    pub waves_per_octave: usize,
    /// Mean normal albedo of the regolith.
    pub albedo_mean: f64,
    /// Relative albedo variation (0.1 = +-10 %).
    pub albedo_variation: f64,
}

impl Default for TerrainParams {
    fn default() -> Self {
        TerrainParams {
            half_extent_m: 400.0,
            crater_count: 250,
            crater_diameter_min_m: 5.0,
            crater_diameter_max_m: 60.0,
            crater_size_exponent: 1.8,
            base_amplitude_m: 2.5,
            base_wavelength_m: 260.0,
            base_octaves: 4,
            base_gain: 0.45,
            waves_per_octave: 3,
            albedo_mean: 0.12,
            albedo_variation: 0.1,
        }
    }
}

/// One plane wave `amplitude * sin(k . (e, n) + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Wave {
    k_east_rad_m: f64,
    k_north_rad_m: f64,
    phase_rad: f64,
    amplitude: f64,
}

impl Wave {
    #[inline]
    fn at(&self, east_m: f64, north_m: f64) -> f64 {
        self.amplitude
            * trig::sin(self.k_east_rad_m * east_m + self.k_north_rad_m * north_m + self.phase_rad)
    }

    fn random(rng: &mut ChaCha8Rng, wavelength_m: f64, amplitude: f64) -> Wave {
        let heading = rng.random_range(0.0..std::f64::consts::TAU);
        let lambda = wavelength_m * rng.random_range(0.8..1.25);
        let k = std::f64::consts::TAU / lambda.max(1e-3);
        Wave {
            k_east_rad_m: k * heading.cos(),
            k_north_rad_m: k * heading.sin(),
            phase_rad: rng.random_range(0.0..std::f64::consts::TAU),
            amplitude,
        }
    }
}

/// The heightfield. Cheap to query; build once and share.
#[derive(Debug, Clone)]
pub struct Terrain {
    params: TerrainParams,
    base: Vec<Wave>,
    albedo: Vec<Wave>,
    craters: CraterField,
    max_elevation_m: f64,
}

/// Finite-difference half step for normals, m.
const NORMAL_STEP_M: f64 = 0.05;

impl Terrain {
    pub fn new(seed: u64, params: TerrainParams) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(TERRAIN_STREAM);

        let per_octave = params.waves_per_octave.max(1);
        let mut base = Vec::with_capacity(params.base_octaves * per_octave);
        let mut amplitude = params.base_amplitude_m;
        let mut wavelength = params.base_wavelength_m;
        for _ in 0..params.base_octaves {
            for _ in 0..per_octave {
                base.push(Wave::random(
                    &mut rng,
                    wavelength,
                    amplitude / (per_octave as f64).sqrt(),
                ));
            }
            amplitude *= params.base_gain;
            wavelength /= 2.3;
        }

        // Albedo: short waves (3 to 40 m), normalised so their sum stays in [-1, 1].
        let albedo_waves = 6;
        let albedo: Vec<Wave> = (0..albedo_waves)
            .map(|i| {
                let wavelength = 40.0 / 1.7_f64.powi(i);
                Wave::random(&mut rng, wavelength, 1.0 / f64::from(albedo_waves))
            })
            .collect();

        let d_min = params.crater_diameter_min_m.max(0.1);
        let d_max = params.crater_diameter_max_m.max(d_min);
        let b = params.crater_size_exponent;
        let half = params.half_extent_m.abs();
        let craters: Vec<Crater> = (0..params.crater_count)
            .map(|_| {
                // Inverse CDF of the truncated power law N(>D) ~ D^-b on [d_min, d_max].
                let u: f64 = rng.random();
                let diameter_m = if b.abs() < 1e-9 {
                    d_min + u * (d_max - d_min)
                } else {
                    let lo = d_min.powf(-b);
                    let hi = d_max.powf(-b);
                    (lo + u * (hi - lo)).powf(-1.0 / b).clamp(d_min, d_max)
                };
                Crater {
                    centre_east_m: rng.random_range(-half..=half),
                    centre_north_m: rng.random_range(-half..=half),
                    diameter_m,
                }
            })
            .collect();
        let craters = CraterField::new(craters, 32.0);

        let max_elevation_m =
            base.iter().map(|w| w.amplitude.abs()).sum::<f64>() + craters.max_relief_m();
        Terrain {
            params,
            base,
            albedo,
            craters,
            max_elevation_m,
        }
    }

    pub fn params(&self) -> &TerrainParams {
        &self.params
    }

    pub fn craters(&self) -> &[Crater] {
        self.craters.craters()
    }

    /// Height of the surface (map `up`) at (east, north), m. Finite for finite input.
    #[inline]
    pub fn elevation_m(&self, east_m: f64, north_m: f64) -> f64 {
        let base: f64 = self.base.iter().map(|w| w.at(east_m, north_m)).sum();
        base + self.craters.relief_m(east_m, north_m)
    }

    /// No point of the surface is higher than this, m (a bound, not the attained maximum).
    pub fn max_elevation_m(&self) -> f64 {
        self.max_elevation_m
    }

    /// Upward unit normal at (east, north), map frame, by central differences.
    pub fn normal(&self, east_m: f64, north_m: f64) -> Vector3<f64> {
        let h = NORMAL_STEP_M;
        let de = self.elevation_m(east_m + h, north_m) - self.elevation_m(east_m - h, north_m);
        let dn = self.elevation_m(east_m, north_m + h) - self.elevation_m(east_m, north_m - h);
        Vector3::new(-de, -dn, 2.0 * h).normalize()
    }

    /// Normal albedo at (east, north): the mean with a mild, smooth variation.
    pub fn albedo(&self, east_m: f64, north_m: f64) -> f64 {
        let v: f64 = self.albedo.iter().map(|w| w.at(east_m, north_m)).sum();
        (self.params.albedo_mean * (1.0 + self.params.albedo_variation * v)).clamp(0.0, 1.0)
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use crate::crater::{DEPTH_TO_DIAMETER, RIM_TO_DIAMETER};

    fn flat_with_one_crater() -> Terrain {
        Terrain::new(
            3,
            TerrainParams {
                crater_count: 1,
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
        let a = Terrain::new(7, TerrainParams::default());
        let b = Terrain::new(7, TerrainParams::default());
        let c = Terrain::new(8, TerrainParams::default());
        let mut differs = 0;
        for i in -20..20 {
            let (e, n) = (f64::from(i) * 17.3, f64::from(i) * -9.1);
            assert_eq!(a.elevation_m(e, n), b.elevation_m(e, n));
            if (a.elevation_m(e, n) - c.elevation_m(e, n)).abs() > 1e-3 {
                differs += 1;
            }
        }
        assert!(differs > 30, "{differs}");
    }

    #[test]
    fn craters_follow_the_params() {
        let params = TerrainParams::default();
        let t = Terrain::new(1, params.clone());
        assert_eq!(t.craters().len(), params.crater_count);
        for c in t.craters() {
            assert!((5.0..=60.0).contains(&c.diameter_m), "{c:?}");
            assert!(c.centre_east_m.abs() <= 400.0 && c.centre_north_m.abs() <= 400.0);
        }
        let small = t.craters().iter().filter(|c| c.diameter_m < 15.0).count();
        assert!(
            small > t.craters().len() / 2,
            "power law: mostly small craters, {small}"
        );
    }

    #[test]
    fn a_crater_is_a_bowl_with_a_rim() {
        let t = flat_with_one_crater();
        let c = t.craters()[0];
        assert_eq!((c.centre_east_m, c.centre_north_m), (0.0, 0.0));
        assert!((t.elevation_m(0.0, 0.0) + DEPTH_TO_DIAMETER * 40.0).abs() < 1e-9);
        assert!((t.elevation_m(0.0, 20.0) - RIM_TO_DIAMETER * 40.0).abs() < 1e-9);
        assert_eq!(t.elevation_m(0.0, 45.0), 0.0);
        // Inside the bowl the normal leans toward the centre with the analytic slope.
        let rho = 0.5;
        let slope = 2.0 * (DEPTH_TO_DIAMETER + RIM_TO_DIAMETER) * 40.0 * rho / 20.0;
        let n = t.normal(10.0, 0.0);
        let want = Vector3::new(-slope, 0.0, 1.0).normalize();
        assert!((n - want).norm() < 1e-6, "{n} vs {want}");
        assert!((t.normal(0.0, 60.0) - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn surface_is_finite_bounded_and_a_few_metres_away_from_craters() {
        let t = Terrain::new(11, TerrainParams::default());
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
    }
}
