//! Surface velocity and time to contact from real Lucas-Kanade tracks on simulated descent
//! pairs ([`pinpoint_sim::flow_pair`]), against the pairs' exact truth. The targets: a
//! mean end-point error of at most 0.1 px on textured terrain, the velocity within 2 % and the
//! time to contact within 5 % below 100 m.
//!
//! The inputs are what the flight pipeline would give [`surface_motion`]: the truth camera
//! rotations (attitude filter times extrinsics), map down (−z) and the height straight below
//! camera 0 as the altimeter's. Measured on 480 x 360 frames, noise on (mean EPE, velocity
//! error, τ error): seed 1 at 80 m: 0.040 px, 0.37 %, −0.56 %; seed 3 at 60 m tilted: 0.068 px,
//! 0.34 %, +0.20 %; seed 2 at 40 m turning: 0.089 px, 1.57 %, −1.77 % (the altimeter's spot
//! sits 0.6 m below the mean of that footprint: 1.5 % of scale). Holding the ground level
//! instead of fitting its slope gives 3.1 % and −5.3 % on the 40 m case. With a translation
//! alone and no blur (the tracker before the affine fit and the blur) the mean EPEs were
//! 0.043, 0.077 and 0.103 px.

#![allow(clippy::expect_used, clippy::indexing_slicing, clippy::panic)]

use std::time::Instant;

use nalgebra::Vector3;
use pinpoint_core::vision::GrayImage;
use pinpoint_core::vision::ego::{EgoInput, EgoParams, SurfaceMotion, surface_motion};
use pinpoint_core::vision::features::grid_points;
use pinpoint_core::vision::lk::{DESCENT_BASE_SIGMA_PX, LkParams, Track, pyramid_for, track};
use pinpoint_sim::flow_pair::{FlowPair, FlowPairSpec, flow_pair};

/// One simulated descent pair and the mean end-point error it must reach.
struct Case {
    name: &'static str,
    spec: FlowPairSpec,
    max_epe_px: f64,
}

/// At 80 and 60 m the 480 x 360 camera sees the ground at 0.16 and 0.12 m per pixel, the
/// scale [`FlowPairSpec::textured_terrain`] is made for. At 40 m (0.08 m per pixel) the terrain
/// has little texture left at the pixel scale (its finest waves are 1.25 m, craters from 1 m),
/// so the camera noise and the zoom and turn across the window weigh most there. Measured on
/// that case over seeds 1 to 3: 0.081, 0.089 and 0.114 px (a translation alone, no blur: 0.095,
/// 0.103, 0.129 px, and 0.065 to 0.083 px with the noise off). The blur alone gives 0.100 px
/// on seed 2; the affine fit takes out most of the translation model's bias (zoom and turn
/// across the window), which grows with the window: on these frames it helps from about 31
/// px and hurts a 21 px window, whose error is the noise's.
fn cases() -> Vec<Case> {
    let base = FlowPairSpec {
        width: 480,
        height: 360,
        ..FlowPairSpec::default()
    };
    vec![
        Case {
            name: "seed 1 at 80 m",
            spec: FlowPairSpec {
                seed: 1,
                altitude_m: 80.0,
                ..base.clone()
            },
            max_epe_px: 0.1,
        },
        Case {
            name: "seed 3 at 60 m, tilted 0.1 rad",
            spec: FlowPairSpec {
                seed: 3,
                altitude_m: 60.0,
                velocity_map_m_s: Vector3::new(3.0, -4.0, -4.0),
                tilt_rad: 0.1,
                ..base.clone()
            },
            max_epe_px: 0.1,
        },
        Case {
            name: "seed 2 at 40 m, turning",
            spec: FlowPairSpec {
                seed: 2,
                altitude_m: 40.0,
                velocity_map_m_s: Vector3::new(-2.0, 3.0, -2.0),
                angular_rate_body_rad_s: Vector3::new(-0.03, 0.01, 0.05),
                ..base
            },
            max_epe_px: 0.1,
        },
    ]
}

/// The tracker: a 31 x 31 window, 4 levels, forward-backward check at 0.5 px, the affine
/// window fit at the finest level, and the finest level blurred by
/// [`DESCENT_BASE_SIGMA_PX`] (0.8 px, which takes out the camera's white noise; the terrain's
/// texture is coarser).
fn lk_params() -> LkParams {
    LkParams {
        window_px: 31,
        levels: 4,
        forward_backward_px: Some(0.5),
        affine: true,
        base_sigma_px: DESCENT_BASE_SIGMA_PX,
        ..LkParams::default()
    }
}

/// Mean end-point error of the tracked points against the truth flow, and how many have one.
fn mean_epe_px(pair: &FlowPair, tracks: &[Track]) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0_usize);
    for t in tracks.iter().filter(|t| t.is_tracked()) {
        // Grid points sit on pixel centres: (x, y) = (col, row).
        let (col, row) = (t.from_px[0] as usize, t.from_px[1] as usize);
        if let Some([du, dv]) = pair.flow_at(row, col) {
            let u = f64::from(t.to_px[0] - t.from_px[0]);
            let v = f64::from(t.to_px[1] - t.from_px[1]);
            sum += (u - du).hypot(v - dv);
            n += 1;
        }
    }
    (sum / n.max(1) as f64, n)
}

fn ego(pair: &FlowPair, tracks: &[Track], params: &EgoParams) -> SurfaceMotion {
    let (pose0, pose1) = (pair.camera_to_map0(), pair.camera_to_map1());
    let intrinsics = pair.intrinsics();
    let down = -Vector3::z();
    let input = EgoInput {
        tracks,
        intrinsics: &intrinsics,
        camera_to_map0: &pose0.rotation,
        camera_to_map1: &pose1.rotation,
        down_map: &down,
        height_above_ground_m: pair.height_above_ground0_m,
        height_sigma_m: None,
        dt_s: pair.dt_s,
    };
    surface_motion(&input, params).expect("surface motion")
}

/// Relative velocity error and signed relative τ error of `m`.
fn errors(pair: &FlowPair, m: &SurfaceMotion) -> (f64, f64) {
    let v_true = pair.camera_velocity_map_m_s();
    let velocity = (m.velocity_map_m_s - v_true).norm() / v_true.norm();
    let ttc_true = pair.ttc_s().expect("the sim pair descends");
    let (ttc, _) = m.time_to_contact_s.expect("the fit sees a descent");
    (velocity, (ttc - ttc_true) / ttc_true)
}

#[test]
fn lk_tracks_give_surface_velocity_and_time_to_contact() {
    let lk = lk_params();
    for case in cases() {
        let start = Instant::now();
        let pair = flow_pair(&case.spec).expect("valid spec");
        let rendered = start.elapsed();
        let g0 = GrayImage::from_camera("frame0", &pair.frame0).expect("frame 0");
        let g1 = GrayImage::from_camera("frame1", &pair.frame1).expect("frame 1");
        let (p0, p1) = (pyramid_for(&g0, &lk), pyramid_for(&g1, &lk));
        let points = grid_points(pair.width(), pair.height(), 12);
        let tracks = track(&p0, &p1, &points, &lk).expect("tracking runs");
        let (epe_px, known) = mean_epe_px(&pair, &tracks);

        let m = ego(&pair, &tracks, &EgoParams::default());
        let (v_err, ttc_err) = errors(&pair, &m);
        let level = EgoParams {
            fit_slope: false,
            ..EgoParams::default()
        };
        let (level_v_err, level_ttc_err) = errors(&pair, &ego(&pair, &tracks, &level));
        let sigma_v = m.velocity_covariance_m2_s2.trace().sqrt();
        println!(
            "{}: rendered in {rendered:?}, {:?} in all; {known} tracks with truth, mean EPE \
             {epe_px:.4} px; velocity {:.3?} vs {:.3?} m/s: {:.2} % (sigma {sigma_v:.3} m/s), \
             ttc {:.2?} vs {:.2?} s: {:+.2} %; {} of {} inliers, rms {:.3} px, slope {:.2} deg; \
             level ground: {:.2} %, {:+.2} %",
            case.name,
            start.elapsed(),
            m.velocity_map_m_s.as_slice(),
            pair.camera_velocity_map_m_s().as_slice(),
            100.0 * v_err,
            m.time_to_contact_s,
            pair.ttc_s(),
            100.0 * ttc_err,
            m.inliers,
            m.tracks_used,
            m.rms_residual_px,
            m.ground_slope_rad.to_degrees(),
            100.0 * level_v_err,
            100.0 * level_ttc_err,
        );
        assert!(known > 900, "{}: {known} tracks with truth", case.name);
        assert!(
            epe_px <= case.max_epe_px,
            "{}: mean EPE {epe_px} px",
            case.name
        );
        assert!(
            m.inliers * 100 >= m.tracks_used * 95,
            "{}: {} of {} inliers",
            case.name,
            m.inliers,
            m.tracks_used
        );
        assert!(v_err <= 0.02, "{}: velocity off by {v_err}", case.name);
        assert!(
            ttc_err.abs() <= 0.05,
            "{}: time to contact off by {ttc_err}",
            case.name
        );
    }
}
