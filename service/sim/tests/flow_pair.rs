//! Ground-truth optical flow of simulated descent frame pairs: geometrically exact (re-derived
//! here by casting every sampled ray again on the analytic terrain), photometrically consistent
//! (frame 1 warped back through the flow reproduces frame 0), mostly known, and bad specs
//! rejected with the field named.

#![allow(clippy::expect_used, clippy::indexing_slicing, clippy::panic)]

use std::sync::LazyLock;
use std::time::Instant;

use nalgebra::{Isometry3, Point3, UnitVector3, Vector3};
use pinpoint_core::frame::{CameraImage, Pixels};
use pinpoint_sim::flow_pair::{FlowPair, FlowPairError, FlowPairSpec, flow_pair};
use pinpoint_sim::{RaycastParams, raycast_with};

/// The default motion on a 320 x 240 camera (same field of view, so twice the default's
/// ground sample distance), noise off.
fn small_spec() -> FlowPairSpec {
    FlowPairSpec {
        width: 320,
        height: 240,
        noise: false,
        ..FlowPairSpec::default()
    }
}

/// The pair of [`small_spec`], rendered once for the tests that share it.
static SMALL: LazyLock<FlowPair> = LazyLock::new(|| flow_pair(&small_spec()).expect("valid spec"));

fn gray(image: &CameraImage) -> &[u8] {
    match &image.pixels {
        Pixels::Gray8(p) => p,
        Pixels::Gray16(_) => panic!("8-bit frames expected"),
    }
}

/// (u, v) of map point `p` in the camera at `pose` (camera -> map), or None behind it.
fn project(pair: &FlowPair, pose: &Isometry3<f64>, p: &Point3<f64>) -> Option<(f64, f64)> {
    let k = &pair.frame0.intrinsics;
    let c = pose.inverse_transform_point(p);
    (c.z > 0.0).then(|| (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy))
}

/// The first analytic-terrain hit of the ray from `pose`'s centre through image point (u, v).
fn cast(pair: &FlowPair, pose: &Isometry3<f64>, u: f64, v: f64) -> Option<Point3<f64>> {
    let k = &pair.frame0.intrinsics;
    let ray = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
    let direction = UnitVector3::new_normalize(pose.rotation * ray);
    let origin = Point3::from(pose.translation.vector);
    let params = RaycastParams {
        min_step_m: 0.1,
        tolerance_m: 1e-4,
        ..RaycastParams::default()
    };
    let range = raycast_with(&pair.scene.terrain, &origin, &direction, 5000.0, &params)?;
    Some(origin + direction.into_inner() * range)
}

/// OpenCV-convention bilinear sample of an image at (x, y) = (col, row) of pixel centres;
/// None where the four neighbours are not all inside.
fn bilinear(image: &[u8], width: usize, height: usize, x: f64, y: f64) -> Option<f64> {
    let (x0, y0) = (x.floor(), y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= width as f64 || y0 + 1.0 >= height as f64 {
        return None;
    }
    let (c, r, tx, ty) = (x0 as usize, y0 as usize, x - x0, y - y0);
    let at = |r: usize, c: usize| f64::from(image[r * width + c]);
    let top = at(r, c) * (1.0 - tx) + at(r, c + 1) * tx;
    let bottom = at(r + 1, c) * (1.0 - tx) + at(r + 1, c + 1) * tx;
    Some(top * (1.0 - ty) + bottom * ty)
}

#[test]
fn flow_matches_an_independent_analytic_ray_cast() {
    let pair = &*SMALL;
    let (pose0, pose1) = (pair.camera_to_map0(), pair.camera_to_map1());
    let (w, h) = (pair.width(), pair.height());
    let (mut checked, mut worst_px, mut worst_round_trip_m) = (0, 0.0_f64, 0.0_f64);
    for row in (3..h).step_by(13) {
        for col in (5..w).step_by(17) {
            let Some([du, dv]) = pair.flow_at(row, col) else {
                continue;
            };
            let (u0, v0) = (col as f64 + 0.5, row as f64 + 0.5);
            let p = cast(pair, &pose0, u0, v0).expect("a known flow sees ground");
            let (u1, v1) = project(pair, &pose1, &p).expect("in front of camera 1");
            worst_px = worst_px.max((u1 - u0 - du).hypot(v1 - v0 - dv));
            // Round trip: camera 1's ray through the flowed point comes back to the same
            // terrain point (it is not hidden from camera 1).
            let back = cast(pair, &pose1, u0 + du, v0 + dv).expect("camera 1 sees ground");
            worst_round_trip_m = worst_round_trip_m.max((back - p).norm());
            checked += 1;
        }
    }
    assert!(checked > 250, "only {checked} pixels with known flow");
    assert!(
        worst_px < 0.02,
        "flow differs from the analytic ray cast by {worst_px} px"
    );
    // A pixel covers about 0.3 m here; the analytic and rastered surfaces differ by centimetres.
    assert!(
        worst_round_trip_m < 0.1,
        "round trip misses by {worst_round_trip_m} m"
    );
}

#[test]
fn flow_has_zoom_rotation_and_translation_of_a_few_pixels() {
    let pair = &*SMALL;
    let (w, h) = (pair.width(), pair.height());
    let known: Vec<_> = pair.flow.iter().flatten().collect();
    let mean = known
        .iter()
        .fold([0.0, 0.0], |m, f| [m[0] + f[0], m[1] + f[1]]);
    let mean = [mean[0] / known.len() as f64, mean[1] / known.len() as f64];
    let largest = known.iter().map(|f| f[0].hypot(f[1])).fold(0.0, f64::max);
    assert!(
        mean[0].hypot(mean[1]) > 0.5 && largest < 10.0,
        "mean {mean:?}, largest {largest}"
    );
    // Descending: the image expands (the flow at the right edge minus the left one is
    // positive along u), and the body rate turns it.
    let at = |row: usize, col: usize| pair.flow_at(row, col).expect("known near the centre");
    let (left, right) = (at(h / 2, w / 8), at(h / 2, 7 * w / 8));
    let (top, bottom) = (at(h / 8, w / 2), at(7 * h / 8, w / 2));
    assert!(right[0] - left[0] > 0.1, "no zoom: {left:?} {right:?}");
    assert!(bottom[1] - top[1] > 0.1, "no zoom: {top:?} {bottom:?}");
    // The truth carries the motion the spec asked for.
    let spec = small_spec();
    assert_eq!(pair.truth1.t_ns, 100_000_000);
    let moved = pair.truth1.position_map_m - pair.truth0.position_map_m;
    assert!((moved - spec.velocity_map_m_s * spec.dt_s).norm() < 1e-12);
    let lever_m_s = (pair.camera_velocity_map_m_s() - spec.velocity_map_m_s).norm();
    assert!(
        lever_m_s > 1e-4 && lever_m_s < 0.02,
        "lever-arm term {lever_m_s} m/s"
    );
    let turned = pair.truth0.attitude.inverse() * pair.truth1.attitude;
    assert!((turned.scaled_axis() - spec.angular_rate_body_rad_s * spec.dt_s).norm() < 1e-12);
    let ttc = pair.ttc_s().expect("descending");
    assert!((ttc - pair.height_above_ground1_m / -pair.camera_velocity1_map_m_s.z).abs() < 1e-12);
    assert!(
        (ttc - 33.0).abs() < 3.0,
        "ttc {ttc} s at about 100 m and 3 m/s"
    );
    assert!((pair.height_above_ground0_m - 100.0).abs() < 5.0);
}

/// Mean absolute difference between frame 0 and frame 1 sampled (bilinear) at each known
/// pixel moved by its flow plus `offset_px`, DN, and the number of pixels compared.
fn warp_mad_dn(pair: &FlowPair, offset_px: [f64; 2]) -> (f64, usize) {
    let (w, h) = (pair.width(), pair.height());
    let (f0, f1) = (gray(&pair.frame0), gray(&pair.frame1));
    let (mut sum, mut n) = (0.0, 0usize);
    for row in 0..h {
        for col in 0..w {
            let Some([du, dv]) = pair.flow_at(row, col) else {
                continue;
            };
            let (x, y) = (
                col as f64 + du + offset_px[0],
                row as f64 + dv + offset_px[1],
            );
            if let Some(sample) = bilinear(f1, w, h, x, y) {
                sum += (sample - f64::from(f0[row * w + col])).abs();
                n += 1;
            }
        }
    }
    (sum / n.max(1) as f64, n)
}

#[test]
fn warping_frame1_back_through_the_flow_reproduces_frame0() {
    // The default camera (0.15 m per pixel), noise off.
    let spec = FlowPairSpec {
        noise: false,
        ..FlowPairSpec::default()
    };
    let pair = flow_pair(&spec).expect("valid spec");
    let (w, h) = (pair.width(), pair.height());
    let (warped, n) = warp_mad_dn(&pair, [0.0, 0.0]);
    assert!(n > w * h * 9 / 10, "{n} pixels compared");
    // Without warping: frame 1 at the same pixel.
    let (f0, f1) = (gray(&pair.frame0), gray(&pair.frame1));
    let known = |i: &usize| pair.flow[*i].is_some();
    let diff = |a: &[u8], i: usize, j: usize| (f64::from(a[i]) - f64::from(a[j])).abs();
    let unwarped = (0..w * h)
        .filter(known)
        .map(|i| (f64::from(f1[i]) - f64::from(f0[i])).abs());
    let unwarped = unwarped.sum::<f64>() / n as f64;
    // Texture: the difference between horizontal neighbours of frame 0 where both are lit.
    let lit = |i: &usize| !(i + 1).is_multiple_of(w) && f0[*i] > 0 && f0[i + 1] > 0;
    let texture: Vec<f64> = (0..w * h - 1)
        .filter(lit)
        .map(|i| diff(f0, i, i + 1))
        .collect();
    let texture = texture.iter().sum::<f64>() / texture.len() as f64;
    println!("MAD warped {warped:.2} DN, unwarped {unwarped:.2} DN, neighbours {texture:.2} DN");
    // Most pixels agree to a fraction of a DN; edges of shadows and rocks, point-sampled by
    // the renderer, make the mean a couple of DN.
    assert!(
        warped < 3.5,
        "warped frame 1 differs from frame 0 by {warped} DN on average"
    );
    assert!(
        warped < 0.25 * unwarped,
        "warped {warped} DN vs unwarped {unwarped} DN"
    );
    assert!(
        texture > 5.0,
        "frames too bland to track: {texture} DN between neighbours"
    );
    // The true flow is the photometric optimum: a quarter-pixel off either way is worse.
    for offset in [[0.25, 0.0], [-0.25, 0.0], [0.0, 0.25], [0.0, -0.25]] {
        let (off, _) = warp_mad_dn(&pair, offset);
        assert!(
            off > warped + 0.3,
            "offset {offset:?}: {off} DN vs {warped} DN"
        );
    }
}

#[test]
fn default_spec_is_mostly_known() {
    let spec = FlowPairSpec::default();
    let start = Instant::now();
    let pair = flow_pair(&spec).expect("valid default spec");
    let elapsed = start.elapsed();
    let magnitudes: Vec<f64> = pair
        .flow
        .iter()
        .flatten()
        .map(|f| f[0].hypot(f[1]))
        .collect();
    let mean_px = magnitudes.iter().sum::<f64>() / magnitudes.len() as f64;
    let max_px = magnitudes.iter().copied().fold(0.0, f64::max);
    println!(
        "{}x{} pair in {elapsed:?}: {:.1} % known, flow mean {mean_px:.2} px, max {max_px:.2} px, \
         ttc {:?} s",
        pair.width(),
        pair.height(),
        100.0 * pair.known_fraction(),
        pair.ttc_s()
    );
    assert_eq!((pair.frame0.width, pair.frame0.height), (640, 480));
    assert!(
        pair.known_fraction() > 0.9,
        "known {}",
        pair.known_fraction()
    );
    assert!(
        mean_px > 1.0 && max_px < 15.0,
        "mean {mean_px} px, max {max_px} px"
    );
    // Noise on: the two frames of the same scene differ pixel to pixel even where static.
    assert_ne!(gray(&pair.frame0), gray(&pair.frame1));
}

/// Low (3 m), oblique (0.5 rad of tilt, 90 deg lens) and fast (2.8 m between the frames) over
/// a boulder field (30 % rock cover, 0.6 to 2 m): the rocks hide ground from camera 1 that
/// camera 0 saw.
fn occluding_spec() -> FlowPairSpec {
    let mut terrain = FlowPairSpec::textured_terrain();
    if let Some(rocks) = terrain.rocks.as_mut() {
        rocks.abundance_k = 0.3;
        rocks.diameter_min_m = 0.6;
    }
    FlowPairSpec {
        width: 160,
        height: 120,
        horizontal_fov_rad: 90.0_f64.to_radians(),
        altitude_m: 3.0,
        velocity_map_m_s: Vector3::new(8.0, -8.0, 0.0),
        tilt_rad: 0.5,
        dt_s: 0.25,
        noise: false,
        terrain,
        ..FlowPairSpec::default()
    }
}

/// How the flow of one pair agrees with an independent analytic ray cast of every pixel.
#[derive(Debug, Default)]
struct Census {
    /// Known flow, and camera 1 sees the point.
    known_seen: usize,
    /// No flow, and the point is hidden from camera 1 or outside frame 1.
    unknown_unseen: usize,
    /// Of those, hidden inside frame 1: camera 1's ray toward the point meets terrain more
    /// than 2 cm in front of it.
    unknown_hidden: usize,
    /// Flow and cast disagree, within 3 px of a pixel where the cast's answer flips (a
    /// silhouette).
    disputed_at_silhouettes: usize,
    /// Flow and cast disagree elsewhere.
    disputed_elsewhere: usize,
}

/// Every pixel of frame 0 cast again on the analytic terrain from both cameras. Points that
/// project within half a pixel of frame 1's border are skipped (either answer is right there).
fn visibility_census(pair: &FlowPair) -> Census {
    let (pose0, pose1) = (pair.camera_to_map0(), pair.camera_to_map1());
    let c1 = Point3::from(pose1.translation.vector);
    let (w, h) = (pair.width(), pair.height());
    let inside = |u: f64, v: f64, pad: f64| {
        u >= -pad && u < w as f64 + pad && v >= -pad && v < h as f64 + pad
    };
    // Per pixel: does camera 1 see the point inside frame 1 (None: too close to the border)?
    let mut seen = vec![None; w * h];
    let mut hidden_inside = vec![false; w * h];
    for (i, slot) in seen.iter_mut().enumerate() {
        let (u0, v0) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let p = cast(pair, &pose0, u0, v0).expect("no sky");
        *slot = match project(pair, &pose1, &p) {
            Some((u1, v1)) if inside(u1, v1, -0.5) => {
                let back = cast(pair, &pose1, u1, v1).expect("camera 1 sees ground");
                let hidden = (p - c1).norm() - (back - c1).norm() > 0.02;
                hidden_inside[i] = hidden;
                Some(!hidden)
            }
            Some((u1, v1)) if inside(u1, v1, 0.5) => None,
            _ => Some(false),
        };
    }
    let mut census = Census::default();
    for (i, &cast_seen) in seen.iter().enumerate() {
        let Some(cast_seen) = cast_seen else {
            continue;
        };
        let known = pair.flow[i].is_some();
        if known == cast_seen {
            if known {
                census.known_seen += 1;
            } else {
                census.unknown_unseen += 1;
                census.unknown_hidden += usize::from(hidden_inside[i]);
            }
            continue;
        }
        let (row, col) = (i / w, i % w);
        let near = (row.saturating_sub(3)..(row + 4).min(h))
            .flat_map(|r| (col.saturating_sub(3)..(col + 4).min(w)).map(move |c| r * w + c));
        if near.into_iter().any(|j| seen[j] == Some(!cast_seen)) {
            census.disputed_at_silhouettes += 1;
        } else {
            census.disputed_elsewhere += 1;
        }
    }
    census
}

#[test]
fn points_hidden_from_camera1_have_no_flow() {
    let pair = flow_pair(&occluding_spec()).expect("valid spec");
    let c = visibility_census(&pair);
    println!("{c:?}");
    assert!(c.unknown_hidden > 200 && c.known_seen > 10_000, "{c:?}");
    // The truth traces a raster of the terrain at the pixels' ground sample distance (as the
    // renderer does), not the analytic rocks: right at their silhouettes a pixel may go either
    // way, hardly anywhere else.
    assert!(c.disputed_elsewhere <= c.unknown_hidden / 100, "{c:?}");
    assert!(c.disputed_at_silhouettes < c.unknown_hidden / 2, "{c:?}");
}

#[test]
fn the_same_spec_gives_the_same_pair() {
    let spec = FlowPairSpec {
        width: 96,
        height: 64,
        noise: true,
        ..FlowPairSpec::default()
    };
    let (a, b) = (
        flow_pair(&spec).expect("valid"),
        flow_pair(&spec).expect("valid"),
    );
    assert_eq!(a.frame0, b.frame0);
    assert_eq!(a.frame1, b.frame1);
    assert_eq!(a.flow, b.flow);
}

#[test]
fn bad_specs_name_the_field() {
    let field = |spec: FlowPairSpec| match flow_pair(&spec) {
        Err(e) => {
            assert!(e.to_string().contains(e.field()), "{e}");
            e
        }
        Ok(_) => panic!("bad spec accepted"),
    };
    let base = FlowPairSpec::default;
    let invalid = |e: FlowPairError| match e {
        FlowPairError::InvalidField { field, .. } => field,
        other => panic!("{other}"),
    };
    assert_eq!(
        invalid(field(FlowPairSpec {
            dt_s: 0.0,
            ..base()
        })),
        "dt_s"
    );
    assert_eq!(
        invalid(field(FlowPairSpec {
            dt_s: f64::NAN,
            ..base()
        })),
        "dt_s"
    );
    assert_eq!(invalid(field(FlowPairSpec { width: 0, ..base() })), "width");
    assert_eq!(
        invalid(field(FlowPairSpec {
            height: 100_000,
            ..base()
        })),
        "height"
    );
    let nan_velocity = Vector3::new(1.0, f64::NAN, 0.0);
    assert_eq!(
        invalid(field(FlowPairSpec {
            velocity_map_m_s: nan_velocity,
            ..base()
        })),
        "velocity_map_m_s"
    );
    let spin = Vector3::new(0.0, 0.0, 10.0);
    assert_eq!(
        invalid(field(FlowPairSpec {
            angular_rate_body_rad_s: spin,
            ..base()
        })),
        "angular_rate_body_rad_s"
    );
    assert_eq!(
        invalid(field(FlowPairSpec {
            altitude_m: -5.0,
            ..base()
        })),
        "altitude_m"
    );
    assert_eq!(
        invalid(field(FlowPairSpec {
            tilt_rad: -0.1,
            ..base()
        })),
        "tilt_rad"
    );
    assert_eq!(
        invalid(field(FlowPairSpec {
            horizontal_fov_rad: 0.0,
            ..base()
        })),
        "horizontal_fov_rad"
    );
    let mut terrain = base().terrain;
    terrain.albedo_mean = f64::INFINITY;
    let e = field(FlowPairSpec { terrain, ..base() });
    assert!(
        matches!(e, FlowPairError::Terrain(_)) && e.field() == "terrain",
        "{e}"
    );
    // 5 m up, falling 10 m in the interval.
    let crash = FlowPairSpec {
        altitude_m: 5.0,
        velocity_map_m_s: Vector3::new(0.0, 0.0, -10.0),
        dt_s: 1.0,
        ..base()
    };
    assert!(matches!(field(crash), FlowPairError::IntoTheGround { .. }));
}
