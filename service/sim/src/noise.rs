//! Seeded noise for the sensor models.
//!
//! Every sensor draws from its own ChaCha8 stream of the scenario seed, chosen by a hash of its
//! id, so a sensor's noise does not change when other sensors are added, removed or polled in
//! other chunks of time. Gaussian draws are `sigma * z` with `z` from
//! `rand_distr::StandardNormal` (the same distribution as `rand_distr::Normal::new(0, sigma)`,
//! without its error case for a bad sigma).

use nalgebra::{UnitQuaternion, Vector3};
use pinpoint_core::sensor::SensorId;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The noise stream of one sensor.
pub fn sensor_rng(seed: u64, sensor_id: &SensorId) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(fnv1a(sensor_id.as_str().as_bytes()));
    rng
}

/// 64-bit FNV-1a: a fixed, platform-independent hash (std's hasher may change between releases).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// One draw of N(0, sigma^2).
#[inline]
pub fn gaussian(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    let z: f64 = rng.sample(StandardNormal);
    sigma * z
}

/// Three independent draws of N(0, sigma^2).
pub fn gaussian_vector(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3<f64> {
    let x = gaussian(rng, sigma);
    let y = gaussian(rng, sigma);
    let z = gaussian(rng, sigma);
    Vector3::new(x, y, z)
}

/// A random rotation `exp(delta)` with `delta ~ N(0, sigma^2 I)`, rad.
pub fn small_rotation(rng: &mut ChaCha8Rng, sigma_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(gaussian_vector(rng, sigma_rad))
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_by_id_and_repeat_by_seed() {
        let imu = SensorId::new("imu0").unwrap_or_else(|e| panic!("{e}"));
        let alt = SensorId::new("alt0").unwrap_or_else(|e| panic!("{e}"));
        let a: u64 = sensor_rng(1, &imu).random();
        let b: u64 = sensor_rng(1, &imu).random();
        let c: u64 = sensor_rng(1, &alt).random();
        let d: u64 = sensor_rng(2, &imu).random();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
    }

    #[test]
    fn gaussian_has_the_asked_sigma() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let n = 20_000;
        let draws: Vec<f64> = (0..n).map(|_| gaussian(&mut rng, 3.0)).collect();
        let mean = draws.iter().sum::<f64>() / f64::from(n);
        let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / f64::from(n - 1);
        assert!(mean.abs() < 0.1, "{mean}");
        assert!((var.sqrt() - 3.0).abs() < 0.06, "{}", var.sqrt());
        let q = small_rotation(&mut rng, 1e-3);
        assert!((q.norm() - 1.0).abs() < 1e-12 && q.angle() < 1e-2);
    }
}
