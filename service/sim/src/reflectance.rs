//! Surface reflectance models of the regolith.
//!
//! Both give the brightness of a surface element relative to a Lambertian surface of the same
//! albedo lit and seen at normal incidence, from the cosines of incidence (`mu0 = n . s`) and
//! emission (`mu = n . v`) and the phase angle between the sun and the viewer:
//!
//! - **Lambert**: `mu0`.
//! - **Lunar-Lambert** (McEwen 1991): `2 L(a) mu0 / (mu0 + mu) + (1 - L(a)) mu0`, a blend of
//!   the Lommel-Seeliger law (single scattering, which makes the Moon look flat at full phase)
//!   and Lambert, with the phase-dependent weight
//!   `L(a) = 1 - 0.019 a + 2.42e-4 a^2 - 1.46e-6 a^3` (a in degrees), clamped to [0, 1].
//!
//! Both are 1 at normal incidence and emission (a = 0), so a camera's gain means the same under
//! either.

use nalgebra::Vector3;

/// Which reflectance law a camera renders with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reflectance {
    Lambert,
    #[default]
    LunarLambert,
}

/// McEwen's limb-darkening weight L(a) for phase angle `phase_rad`.
pub fn lunar_lambert_weight(phase_rad: f64) -> f64 {
    let a = phase_rad.to_degrees();
    (1.0 - 0.019 * a + 2.42e-4 * a * a - 1.46e-6 * a * a * a).clamp(0.0, 1.0)
}

impl Reflectance {
    /// Relative brightness for unit vectors: surface normal, toward the sun, toward the viewer.
    /// Zero where the sun or the viewer is below the local horizon.
    pub fn relative_radiance(
        self,
        normal: &Vector3<f64>,
        to_sun: &Vector3<f64>,
        to_viewer: &Vector3<f64>,
    ) -> f64 {
        let mu0 = normal.dot(to_sun);
        if mu0 <= 0.0 {
            return 0.0;
        }
        match self {
            Reflectance::Lambert => mu0,
            Reflectance::LunarLambert => {
                let mu = normal.dot(to_viewer);
                if mu <= 0.0 {
                    return 0.0;
                }
                let phase = to_sun.dot(to_viewer).clamp(-1.0, 1.0).acos();
                let l = lunar_lambert_weight(phase);
                2.0 * l * mu0 / (mu0 + mu) + (1.0 - l) * mu0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z).normalize()
    }

    #[test]
    fn both_laws_are_one_at_normal_incidence_and_zero_in_the_dark() {
        let n = unit(0.0, 0.0, 1.0);
        for r in [Reflectance::Lambert, Reflectance::LunarLambert] {
            assert!((r.relative_radiance(&n, &n, &n) - 1.0).abs() < 1e-12);
            assert_eq!(r.relative_radiance(&n, &unit(1.0, 0.0, -0.1), &n), 0.0);
        }
    }

    #[test]
    fn lunar_lambert_is_flat_at_zero_phase_like_the_full_moon() {
        // Sun behind the viewer (phase 0): L = 1, pure Lommel-Seeliger, brightness 1 for any
        // tilt, where Lambert darkens as cos(i).
        for tilt_deg in [0.0_f64, 30.0, 60.0] {
            let t = tilt_deg.to_radians();
            let n = unit(t.sin(), 0.0, t.cos());
            let s = unit(0.0, 0.0, 1.0);
            let ll = Reflectance::LunarLambert.relative_radiance(&n, &s, &s);
            let la = Reflectance::Lambert.relative_radiance(&n, &s, &s);
            assert!((ll - 1.0).abs() < 1e-12, "{tilt_deg}: {ll}");
            assert!((la - t.cos()).abs() < 1e-12);
        }
    }

    #[test]
    fn weight_follows_mcewen_and_is_clamped() {
        assert_eq!(lunar_lambert_weight(0.0), 1.0);
        let l60 = 1.0 - 0.019 * 60.0 + 2.42e-4 * 3600.0 - 1.46e-6 * 216_000.0;
        assert!((lunar_lambert_weight(60.0_f64.to_radians()) - l60).abs() < 1e-9);
        assert!((0.0..=1.0).contains(&lunar_lambert_weight(std::f64::consts::PI)));
    }
}
