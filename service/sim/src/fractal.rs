//! A fractal base surface: random-phase plane waves whose amplitudes follow a power law in
//! wavelength.
//!
//! Octave `i` has wavelength `lambda_0 / 2^i` (each wave jittered log-uniformly over the octave,
//! by a factor in 2^-0.5..2^0.5, so the spectrum has no gaps and no lattice shows) and
//! `m` waves in stratified random directions. A wave of wavelength `lambda` gets the amplitude
//! `c * lambda^H`, `H` the Hurst exponent: the surface is self-affine, its height difference over
//! a baseline `L` grows as `L^H` and its 2-D power spectrum falls as `k^-(2 + 2H)` (the model
//! fitted to LOLA and Apollo-image topography at metre to hectometre scales, `H` ~ 0.75-0.95).
//! `c` is set so the RMS height of the sum, over the plane, is exactly the configured value
//! (random-phase sines: `rms^2 = sum(A^2) / 2`).
//!
//! Height and gradient are analytic; the sine is the crate's portable one, so a seed gives the
//! same surface on every machine.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

use crate::trig;

/// One plane wave `amplitude * sin(k . (e, n) + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Wave {
    pub k_east_rad_m: f64,
    pub k_north_rad_m: f64,
    pub phase_rad: f64,
    pub amplitude: f64,
}

impl Wave {
    #[inline]
    pub fn at(&self, east_m: f64, north_m: f64) -> f64 {
        self.amplitude
            * trig::sin(self.k_east_rad_m * east_m + self.k_north_rad_m * north_m + self.phase_rad)
    }

    /// A wave of about `wavelength_m` (jittered by 2^-0.5..2^0.5) heading `heading_rad`.
    pub fn random(
        rng: &mut ChaCha8Rng,
        wavelength_m: f64,
        heading_rad: f64,
        amplitude: f64,
    ) -> Wave {
        let lambda = (wavelength_m * rng.random_range(-0.5..0.5f64).exp2()).max(1e-3);
        let k = TAU / lambda;
        Wave {
            k_east_rad_m: k * heading_rad.cos(),
            k_north_rad_m: k * heading_rad.sin(),
            phase_rad: rng.random_range(0.0..TAU),
            amplitude,
        }
    }

    fn wavenumber_rad_m(&self) -> f64 {
        self.k_east_rad_m.hypot(self.k_north_rad_m)
    }
}

/// `(sin x, cos x)`; the sine is bit-for-bit [`trig::sin`] (same operations), the cosine a
/// degree-12 Taylor polynomial on the same folded argument (error below 1e-8).
#[inline]
fn sin_cos(x: f64) -> (f64, f64) {
    let mut r = x - TAU * (x / TAU).round();
    let mut cos_sign = 1.0;
    if r > FRAC_PI_2 {
        r = PI - r;
        cos_sign = -1.0;
    } else if r < -FRAC_PI_2 {
        r = -PI - r;
        cos_sign = -1.0;
    }
    let r2 = r * r;
    let p = 1.0 / 39_916_800.0;
    let p = 1.0 / 362_880.0 - r2 * p;
    let p = 1.0 / 5_040.0 - r2 * p;
    let p = 1.0 / 120.0 - r2 * p;
    let p = 1.0 / 6.0 - r2 * p;
    let s = r * (1.0 - r2 * p);
    // 1 - r^2/2! + r^4/4! - ... + r^12/12!.
    let c = 1.0 / 479_001_600.0;
    let c = 1.0 / 3_628_800.0 - r2 * c;
    let c = 1.0 / 40_320.0 - r2 * c;
    let c = 1.0 / 720.0 - r2 * c;
    let c = 1.0 / 24.0 - r2 * c;
    let c = 0.5 - r2 * c;
    (s, cos_sign * (1.0 - r2 * c))
}

/// Cells between exact reseeds of [`FractalSurface::row_height_gradient`].
pub const ROW_RESEED: usize = 64;

/// How the fractal is built (already checked by `TerrainParams::validate`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FractalSpec {
    pub rms_m: f64,
    pub longest_wavelength_m: f64,
    pub octaves: usize,
    pub waves_per_octave: usize,
    pub hurst: f64,
}

/// The fractal surface.
#[derive(Debug, Clone, PartialEq)]
pub struct FractalSurface {
    waves: Vec<Wave>,
    amplitude_sum_m: f64,
    slope_bound: f64,
}

impl FractalSurface {
    pub(crate) fn new(rng: &mut ChaCha8Rng, spec: &FractalSpec) -> Self {
        let per_octave = spec.waves_per_octave.max(1);
        let mut waves = Vec::with_capacity(spec.octaves * per_octave);
        let mut wavelength = spec.longest_wavelength_m;
        for _ in 0..spec.octaves {
            // Stratified headings: one per sector of pi / m, so every octave is near isotropic.
            let offset = rng.random_range(0.0..PI);
            for j in 0..per_octave {
                let heading =
                    offset + (j as f64 + rng.random_range(0.0..1.0)) * PI / per_octave as f64;
                waves.push(Wave::random(rng, wavelength, heading, 1.0));
            }
            wavelength /= 2.0;
        }
        for w in &mut waves {
            let lambda = TAU / w.wavenumber_rad_m().max(1e-12);
            w.amplitude = lambda.powf(spec.hurst);
        }
        let power: f64 = waves.iter().map(|w| w.amplitude * w.amplitude).sum();
        let scale = if power > 0.0 && spec.rms_m > 0.0 {
            spec.rms_m * (2.0 / power).sqrt()
        } else {
            0.0
        };
        for w in &mut waves {
            w.amplitude *= scale;
        }
        if scale == 0.0 {
            waves.clear();
        }
        let amplitude_sum_m = waves.iter().map(|w| w.amplitude.abs()).sum();
        let slope_bound = waves
            .iter()
            .map(|w| w.amplitude.abs() * w.wavenumber_rad_m())
            .sum();
        FractalSurface {
            waves,
            amplitude_sum_m,
            slope_bound,
        }
    }

    /// Height at (east, north), m.
    #[inline]
    pub fn height_m(&self, east_m: f64, north_m: f64) -> f64 {
        self.waves.iter().map(|w| w.at(east_m, north_m)).sum()
    }

    /// Height, m, and its gradient (d/d east, d/d north) at (east, north). The height is
    /// bit-for-bit [`FractalSurface::height_m`].
    #[inline]
    pub fn height_gradient(&self, east_m: f64, north_m: f64) -> (f64, f64, f64) {
        let mut h = 0.0;
        let mut ge = 0.0;
        let mut gn = 0.0;
        for w in &self.waves {
            let (s, c) = sin_cos(w.k_east_rad_m * east_m + w.k_north_rad_m * north_m + w.phase_rad);
            h += w.amplitude * s;
            let ac = w.amplitude * c;
            ge += ac * w.k_east_rad_m;
            gn += ac * w.k_north_rad_m;
        }
        (h, ge, gn)
    }

    /// Height and gradient along a row of cells `east_m = east0_m + j * step_m` (j in
    /// `0..out.len()`) at `north_m`, written to `out[j] = (h, d/d east, d/d north)`. Each wave
    /// is advanced by a rotation instead of a sine per cell, reseeded exactly every
    /// [`ROW_RESEED`] cells: it agrees with [`FractalSurface::height_gradient`] to about 1e-9 of
    /// the amplitudes, at a fraction of the cost. `scratch` is reused across rows.
    pub fn row_height_gradient(
        &self,
        east0_m: f64,
        north_m: f64,
        step_m: f64,
        scratch: &mut Vec<[f64; 7]>,
        out: &mut [(f64, f64, f64)],
    ) {
        scratch.clear();
        scratch.extend(self.waves.iter().map(|w| {
            let (sd, cd) = sin_cos(w.k_east_rad_m * step_m);
            [
                0.0,
                0.0,
                sd,
                cd,
                w.amplitude,
                w.amplitude * w.k_east_rad_m,
                w.amplitude * w.k_north_rad_m,
            ]
        }));
        for (j, cell) in out.iter_mut().enumerate() {
            if j % ROW_RESEED == 0 {
                let east_m = east0_m + j as f64 * step_m;
                for (state, w) in scratch.iter_mut().zip(&self.waves) {
                    let (sn, cs) =
                        sin_cos(w.k_east_rad_m * east_m + w.k_north_rad_m * north_m + w.phase_rad);
                    state[0] = sn;
                    state[1] = cs;
                }
            }
            let (mut h, mut ge, mut gn) = (0.0, 0.0, 0.0);
            for state in scratch.iter_mut() {
                let [sn, cs, sd, cd, a, ake, akn] = *state;
                h += a * sn;
                ge += ake * cs;
                gn += akn * cs;
                state[0] = sn * cd + cs * sd;
                state[1] = cs * cd - sn * sd;
            }
            *cell = (h, ge, gn);
        }
    }

    /// No point is higher (or lower) than this, m.
    pub fn amplitude_bound_m(&self) -> f64 {
        self.amplitude_sum_m
    }

    /// No slope (rise over run) is steeper than this.
    pub fn slope_bound(&self) -> f64 {
        self.slope_bound
    }

    /// RMS height over the plane, m (exact for the random-phase sum of the waves).
    pub fn rms_m(&self) -> f64 {
        (self
            .waves
            .iter()
            .map(|w| w.amplitude * w.amplitude)
            .sum::<f64>()
            / 2.0)
            .sqrt()
    }

    pub fn wave_count(&self) -> usize {
        self.waves.len()
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn spec(hurst: f64) -> FractalSpec {
        FractalSpec {
            rms_m: 1.5,
            longest_wavelength_m: 256.0,
            octaves: 7,
            waves_per_octave: 4,
            hurst,
        }
    }

    #[test]
    fn sin_cos_matches_std_and_sin_is_the_crates() {
        let mut worst: f64 = 0.0;
        for i in -100_000..100_000 {
            let x = f64::from(i) * 2.7e-3;
            let (s, c) = sin_cos(x);
            assert_eq!(s.to_bits(), trig::sin(x).to_bits());
            worst = worst.max((c - x.cos()).abs()).max((s - x.sin()).abs());
        }
        assert!(worst < 6e-8, "{worst}");
    }

    #[test]
    fn rms_is_configured_and_amplitudes_follow_the_power_law() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let f = FractalSurface::new(&mut rng, &spec(0.8));
        assert!((f.rms_m() - 1.5).abs() < 1e-12);
        // Sampled RMS over a wide area is close to the configured one.
        let mut sum2 = 0.0;
        let n = 200;
        for i in 0..n {
            for j in 0..n {
                let h = f.height_m(f64::from(i) * 7.3 - 700.0, f64::from(j) * 6.9 - 650.0);
                sum2 += h * h;
            }
        }
        let rms = (sum2 / f64::from(n * n)).sqrt();
        assert!((rms / 1.5 - 1.0).abs() < 0.25, "{rms}");
        // amplitude / lambda^H is the same for every wave.
        let ratios: Vec<f64> = f
            .waves
            .iter()
            .map(|w| w.amplitude / (TAU / w.wavenumber_rad_m()).powf(0.8))
            .collect();
        for r in &ratios {
            assert!((r / ratios[0] - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let f = FractalSurface::new(&mut rng, &spec(0.9));
        for i in 0..200 {
            let (e, n) = (f64::from(i) * 3.7 - 300.0, f64::from(i) * -2.3 + 100.0);
            let (h, ge, gn) = f.height_gradient(e, n);
            assert_eq!(h.to_bits(), f.height_m(e, n).to_bits());
            let d = 1e-3;
            let fe = (f.height_m(e + d, n) - f.height_m(e - d, n)) / (2.0 * d);
            let fnn = (f.height_m(e, n + d) - f.height_m(e, n - d)) / (2.0 * d);
            assert!(
                (fe - ge).abs() < 1e-4 && (fnn - gn).abs() < 1e-4,
                "{fe} {ge} {fnn} {gn}"
            );
            assert!(h.abs() <= f.amplitude_bound_m() && ge.hypot(gn) <= f.slope_bound());
        }
    }

    #[test]
    fn row_rendering_matches_point_queries() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let f = FractalSurface::new(&mut rng, &spec(0.85));
        let mut scratch = Vec::new();
        let mut out = vec![(0.0, 0.0, 0.0); 1000];
        f.row_height_gradient(-123.4, 56.7, 0.37, &mut scratch, &mut out);
        for (j, &(h, ge, gn)) in out.iter().enumerate() {
            let (ph, pe, pn) = f.height_gradient(-123.4 + j as f64 * 0.37, 56.7);
            assert!(
                (h - ph).abs() < 1e-6 && (ge - pe).abs() < 1e-6 && (gn - pn).abs() < 1e-6,
                "{j}"
            );
        }
    }

    #[test]
    fn zero_rms_is_flat() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let f = FractalSurface::new(
            &mut rng,
            &FractalSpec {
                rms_m: 0.0,
                ..spec(0.8)
            },
        );
        assert_eq!(f.height_gradient(12.0, 3.0), (0.0, 0.0, 0.0));
        assert_eq!(f.amplitude_bound_m(), 0.0);
    }
}
