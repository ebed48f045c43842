//! A fast, portable sine for the terrain's hot path.
//!
//! `std`'s `sin` calls the platform's libm: slower than the terrain needs and not guaranteed to
//! give the same last bits everywhere. This one is plain arithmetic (Rust does not contract it
//! into FMAs), so a seed gives the same surface on every machine: the argument is reduced to
//! `[-pi, pi]`, folded onto `[-pi/2, pi/2]`, and a degree-11 Taylor polynomial is evaluated
//! (error below 6e-8, continuous across the folds).

use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// `sin(x)` to within 6e-8 for finite `x` (NaN for non-finite `x`).
#[inline]
pub fn sin(x: f64) -> f64 {
    let mut r = x - TAU * (x / TAU).round();
    if r > FRAC_PI_2 {
        r = PI - r;
    } else if r < -FRAC_PI_2 {
        r = -PI - r;
    }
    let r2 = r * r;
    // Horner form of r - r^3/3! + r^5/5! - r^7/7! + r^9/9! - r^11/11!.
    let p = 1.0 / 39_916_800.0;
    let p = 1.0 / 362_880.0 - r2 * p;
    let p = 1.0 / 5_040.0 - r2 * p;
    let p = 1.0 / 120.0 - r2 * p;
    let p = 1.0 / 6.0 - r2 * p;
    r * (1.0 - r2 * p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_std_sin() {
        let mut worst: f64 = 0.0;
        for i in -200_000..200_000 {
            let x = f64::from(i) * 1.3e-3;
            worst = worst.max((sin(x) - x.sin()).abs());
        }
        for x in [
            1e3,
            -7.7e4,
            1.234_567e6,
            PI,
            -PI,
            FRAC_PI_2,
            -FRAC_PI_2,
            0.0,
        ] {
            worst = worst.max((sin(x) - x.sin()).abs());
        }
        assert!(worst < 6e-8, "{worst}");
        assert!(sin(f64::INFINITY).is_nan() && sin(f64::NAN).is_nan());
    }
}
