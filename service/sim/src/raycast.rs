//! Ray / heightfield intersection.
//!
//! The ray `origin + t * direction` (map frame, `t` in metres) is first moved, exactly, down to
//! the plane of the terrain's elevation bound (nothing can be hit above it). It is then marched
//! with adaptive steps `max(min_step_m, h / (|d_up| + max_slope * |d_horizontal|))`, where `h`
//! is the ray's height above the terrain straight below it: on terrain no steeper than
//! `max_slope` such a step cannot pass under the surface, so a nadir ray over level ground
//! reaches it in one step and grazing rays slow down. The first step that ends at or under the
//! surface is refined by bracketed false position (Illinois variant) until the crossing is
//! known to `tolerance_m` along the ray. Features thinner than `min_step_m` along the ray, or
//! steeper than `max_slope`, can be missed; the ground of this crate has none worth a miss.
//!
//! Rocks are small and steep (flanks up to [`Terrain::rock_max_slope`], 2 for `H = D / 2`), so
//! the march treats them as a layer of known thickness ([`Terrain::rock_max_height_m`]) on the
//! ground: a step is the longer of two safe ones, the distance to the top of the rock layer at
//! the ground's slope (`max_slope`) and the distance to the surface at the combined slope
//! (`max_slope + rock_max_slope`); within one `min_step_m` of the layer the smallest step drops
//! to a quarter of the smallest rock's diameter, so no rock is stepped over.

use nalgebra::{Point3, UnitVector3};

use crate::terrain::Terrain;

/// How a ray is marched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RaycastParams {
    /// Smallest march step along the ray, m (clamped to at least 1 mm).
    pub min_step_m: f64,
    /// Steepest terrain slope (rise over run) the march is safe against.
    pub max_slope: f64,
    /// Accuracy of the returned range, m.
    pub tolerance_m: f64,
}

impl Default for RaycastParams {
    fn default() -> Self {
        RaycastParams {
            min_step_m: 0.5,
            max_slope: 2.0,
            tolerance_m: 0.01,
        }
    }
}

/// Range along `direction` from `origin` to the first terrain hit, m, or None when there is no
/// hit within `max_range_m` (or the origin is not above the surface), with the default params.
pub fn raycast(
    terrain: &Terrain,
    origin_map_m: &Point3<f64>,
    direction_map: &UnitVector3<f64>,
    max_range_m: f64,
) -> Option<f64> {
    raycast_with(
        terrain,
        origin_map_m,
        direction_map,
        max_range_m,
        &RaycastParams::default(),
    )
}

/// [`raycast`] with explicit march parameters.
pub fn raycast_with(
    terrain: &Terrain,
    origin_map_m: &Point3<f64>,
    direction_map: &UnitVector3<f64>,
    max_range_m: f64,
    params: &RaycastParams,
) -> Option<f64> {
    let (ox, oy, oz) = (origin_map_m.x, origin_map_m.y, origin_map_m.z);
    let (dx, dy, dz) = (direction_map.x, direction_map.y, direction_map.z);
    let rock_top = terrain.rock_max_height_m();
    // (height above the surface, height above the top of the rock layer) at `t`.
    let probe = |t: f64| {
        let z = oz + t * dz;
        let (ground, rock) = terrain.ground_and_rock_m(ox + t * dx, oy + t * dy);
        (z - ground - rock, z - ground - rock_top)
    };
    let height = |t: f64| probe(t).0;
    let min_step = if params.min_step_m.is_finite() {
        params.min_step_m.max(1e-3)
    } else {
        0.5
    };
    let max_slope = if params.max_slope.is_finite() {
        params.max_slope.max(0.0)
    } else {
        2.0
    };
    let tolerance = if params.tolerance_m.is_finite() {
        params.tolerance_m.max(1e-6)
    } else {
        0.01
    };
    let horizontal = dx.hypot(dy);
    // How fast the height above the ground (and the rock layer's top) can shrink per metre
    // along the ray, and how fast the height above the surface, rocks included, can.
    let closing_rate = (dz.abs() + max_slope * horizontal).max(1e-9);
    let rocky = rock_top > 0.0;
    let (closing_rate_rocks, rock_min_step) = if rocky {
        (
            (dz.abs() + (max_slope + terrain.rock_max_slope()) * horizontal).max(1e-9),
            min_step.min((terrain.rock_min_diameter_m() / 4.0).max(1e-3)),
        )
    } else {
        (closing_rate, min_step)
    };
    let top = terrain.max_elevation_m();

    let mut t = 0.0;
    let (mut h, mut h_layer) = probe(0.0);
    // Also rejects NaN input.
    if !(h > 0.0 && max_range_m >= 0.0) {
        return None;
    }
    if oz > top {
        if dz >= 0.0 {
            return None;
        }
        t = (oz - top) / -dz;
        if t > max_range_m {
            return None;
        }
        (h, h_layer) = probe(t);
        if h.is_nan() || h <= 0.0 {
            // Only when the bound is attained exactly: the hit is here.
            return h.is_finite().then_some(t);
        }
    }
    loop {
        if t >= max_range_m {
            return None;
        }
        let safe = if rocky {
            (h_layer / closing_rate).max(h / closing_rate_rocks)
        } else {
            h / closing_rate
        };
        let floor = if rocky && h_layer <= min_step * closing_rate {
            rock_min_step
        } else {
            min_step
        };
        let t_next = (t + safe.max(floor)).min(max_range_m);
        let (h_next, h_layer_next) = probe(t_next);
        if !h_next.is_finite() {
            return None;
        }
        if h_next <= 0.0 {
            return Some(refine(&height, t, h, t_next, h_next, tolerance));
        }
        if dz >= 0.0 && oz + t_next * dz > top {
            return None;
        }
        t = t_next;
        h = h_next;
        h_layer = h_layer_next;
    }
}

/// The crossing inside `[lo, hi]` (height above the surface at `lo`, at or below it at `hi`) to
/// within `tolerance` along the ray: Illinois false position, which keeps the bracket and
/// halves the weight of an end that stays put, so it never stalls like plain false position.
fn refine(
    height: &impl Fn(f64) -> f64,
    mut lo: f64,
    mut h_lo: f64,
    mut hi: f64,
    mut h_hi: f64,
    tolerance: f64,
) -> f64 {
    let mut stuck = 0i8; // +1: `lo` moved last, -1: `hi` moved last.
    for _ in 0..100 {
        let width = hi - lo;
        let denom = h_lo - h_hi;
        if width <= tolerance || denom.is_nan() || denom <= 0.0 {
            break;
        }
        let t = lo + width * (h_lo / denom);
        let h = height(t);
        // Height change per metre along the ray, from the bracket: |h| / slope is how far `t`
        // can be from the crossing.
        let slope = denom / width;
        if h.abs() <= 0.1 * tolerance * slope {
            return t;
        }
        if h > 0.0 {
            lo = t;
            h_lo = h;
            if stuck == 1 {
                h_hi *= 0.5;
            }
            stuck = 1;
        } else {
            hi = t;
            h_hi = h;
            if stuck == -1 {
                h_lo *= 0.5;
            }
            stuck = -1;
        }
    }
    let denom = h_lo - h_hi;
    if denom > 0.0 {
        lo + (hi - lo) * (h_lo / denom)
    } else {
        hi
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use crate::terrain::TerrainParams;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    fn terrain() -> Terrain {
        Terrain::new(42, TerrainParams::default())
    }

    /// Rocks, ridges and a tilt, built once.
    fn rocky() -> &'static Terrain {
        static ROCKY: std::sync::OnceLock<Terrain> = std::sync::OnceLock::new();
        ROCKY.get_or_init(|| Terrain::new(42, TerrainParams::landing_site()))
    }

    fn down() -> UnitVector3<f64> {
        UnitVector3::new_normalize(Vector3::new(0.0, 0.0, -1.0))
    }

    #[test]
    fn straight_down_returns_height_minus_elevation() {
        let t = terrain();
        for (i, &(e, n)) in [(0.0, 0.0), (-150.0, 80.0), (33.3, -250.0), (390.0, 390.0)]
            .iter()
            .enumerate()
        {
            let z = [500.0, 30.0, 5.0 + t.elevation_m(e, n), 1000.0][i];
            let range = raycast(&t, &Point3::new(e, n, z), &down(), 2000.0)
                .unwrap_or_else(|| panic!("no hit at ({e}, {n})"));
            let want = z - t.elevation_m(e, n);
            assert!((range - want).abs() < 0.01, "{range} vs {want}");
        }
    }

    #[test]
    fn straight_down_hits_a_crater_floor() {
        let t = terrain();
        // The largest fresh crater (degraded ones are shallower).
        let c = t
            .craters()
            .iter()
            .copied()
            .filter(|c| !c.degraded)
            .fold(t.craters()[0], |a, b| {
                if b.diameter_m > a.diameter_m || a.degraded {
                    b
                } else {
                    a
                }
            });
        let range = raycast(
            &t,
            &Point3::new(c.centre_east_m, c.centre_north_m, 200.0),
            &down(),
            1000.0,
        )
        .unwrap_or_else(|| panic!("no hit"));
        let floor = t.elevation_m(c.centre_east_m, c.centre_north_m);
        assert!((range - (200.0 - floor)).abs() < 0.01);
        assert!(floor < -0.1 * c.diameter_m, "{floor} for {c:?}");
    }

    #[test]
    fn misses_are_none() {
        let t = terrain();
        let up = UnitVector3::new_normalize(Vector3::new(0.1, 0.0, 1.0));
        assert_eq!(raycast(&t, &Point3::new(0.0, 0.0, 100.0), &up, 1e4), None);
        assert_eq!(
            raycast(&t, &Point3::new(0.0, 0.0, 100.0), &down(), 50.0),
            None
        );
        assert_eq!(
            raycast(&t, &Point3::new(0.0, 0.0, -100.0), &down(), 1e4),
            None,
            "origin underground"
        );
        let level = UnitVector3::new_normalize(Vector3::new(1.0, 0.0, 0.0));
        assert_eq!(
            raycast(&t, &Point3::new(0.0, 0.0, 100.0), &level, 1e5),
            None
        );
        assert_eq!(
            raycast(&t, &Point3::new(f64::NAN, 0.0, 100.0), &down(), 1e4),
            None
        );
    }

    #[test]
    fn straight_down_hits_the_top_of_a_rock() {
        let t = rocky();
        let mut rocks = t.rocks().to_vec();
        rocks.sort_by(|a, b| b.diameter_m.total_cmp(&a.diameter_m));
        for r in rocks.iter().take(20) {
            let (e, n) = (r.centre_east_m, r.centre_north_m);
            let (ground, rock) = t.ground_and_rock_m(e, n);
            assert!(rock >= r.height_m - 1e-12);
            let z = ground + 50.0;
            let range = raycast(t, &Point3::new(e, n, z), &down(), 100.0)
                .unwrap_or_else(|| panic!("no hit"));
            assert!(
                (range - (z - ground - rock)).abs() < 0.01,
                "{range} for {r:?}"
            );
        }
    }

    /// Grazing rays just above the ground of the rocky terrain: the march neither stops short
    /// nor steps over a rock (checked against a dense scan of the ray).
    #[test]
    fn grazing_rays_do_not_step_over_rocks() {
        let t = rocky();
        let mut hits_on_rocks = 0;
        for i in 0..300 {
            let (e, n) = (f64::from(i) * 1.37 - 200.0, f64::from(i) * -0.91 + 120.0);
            let az = f64::from(i) * 2.399;
            let dip = 0.05 + 0.25 * f64::from(i % 7) / 6.0;
            let dir = UnitVector3::new_normalize(Vector3::new(
                dip.cos() * az.cos(),
                dip.cos() * az.sin(),
                -dip.sin(),
            ));
            let origin = Point3::new(e, n, t.elevation_m(e, n) + 1.2);
            let Some(range) = raycast(t, &origin, &dir, 200.0) else {
                continue;
            };
            let hit = origin + dir.into_inner() * range;
            assert!((hit.z - t.elevation_m(hit.x, hit.y)).abs() < 0.01);
            if t.rock_height_m(hit.x, hit.y) > 0.0 {
                hits_on_rocks += 1;
            }
            let samples = (range / 0.005) as usize;
            for k in 0..samples {
                let p = origin + dir.into_inner() * (k as f64 * 0.005);
                assert!(
                    p.z - t.elevation_m(p.x, p.y) > -0.01,
                    "ray {i} tunnelled at {} of {range}",
                    k as f64 * 0.005
                );
            }
        }
        assert!(hits_on_rocks > 3, "{hits_on_rocks}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn hits_lie_on_the_surface_and_nothing_is_skipped(
            e in -300.0..300.0f64,
            n in -300.0..300.0f64,
            height in 2.0..400.0f64,
            azimuth in 0.0..std::f64::consts::TAU,
            off_nadir in 0.0..1.2f64,
            with_rocks in any::<bool>(),
        ) {
            let plain = terrain();
            let t = if with_rocks { rocky() } else { &plain };
            let origin = Point3::new(e, n, t.elevation_m(e, n) + height);
            let dir = UnitVector3::new_normalize(Vector3::new(
                off_nadir.sin() * azimuth.cos(),
                off_nadir.sin() * azimuth.sin(),
                -off_nadir.cos(),
            ));
            let range = raycast(t, &origin, &dir, 1e4);
            prop_assert!(range.is_some());
            let range = range.unwrap_or_default();
            let hit = origin + dir.into_inner() * range;
            let h = hit.z - t.elevation_m(hit.x, hit.y);
            prop_assert!(h.abs() < 0.01, "hit {} m off the surface", h);
            let exact = raycast_with(t, &origin, &dir, 1e4, &RaycastParams { min_step_m: 0.01, max_slope: 20.0, tolerance_m: 1e-5 });
            prop_assert!((exact.unwrap_or_default() - range).abs() < 0.01, "{:?} vs {}", exact, range);
            // No earlier crossing: sample the ray densely up to the hit.
            let samples = (range / 0.05) as usize;
            for i in 0..samples {
                let p = origin + dir.into_inner() * (i as f64 * 0.05);
                prop_assert!(p.z - t.elevation_m(p.x, p.y) > -0.01, "tunnelled at {} of {}", i as f64 * 0.05, range);
            }
        }
    }
}
