//! Surface velocity and time to contact from real Lucas-Kanade tracks on simulated descent
//! pairs ([`pinpoint_sim::flow_pair`]), against the pairs' exact truth: the targets are
//! a mean end-point error of at most 0.1 px on textured terrain, the velocity within 2 % and
//! the time to contact within 5 % below 100 m.

#![allow(clippy::expect_used, clippy::indexing_slicing, clippy::panic)]

use std::time::Instant;

use nalgebra::Vector3;
use pinpoint_core::vision::GrayImage;
use pinpoint_core::vision::ego::{EgoInput, EgoParams, SurfaceMotion, surface_motion};
use pinpoint_core::vision::features::grid_points;
use pinpoint_core::vision::lk::{LkParams, Track, pyramid_for, track};
use pinpoint_sim::flow_pair::{FlowPair, FlowPairSpec, flow_pair};

/// One simulated descent pair.
struct Case {
    name: &'static str,
    spec: FlowPairSpec,
}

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
        },
        Case {
            name: "seed 2 at 40 m",
            spec: FlowPairSpec {
                seed: 2,
                altitude_m: 40.0,
                velocity_map_m_s: Vector3::new(-2.0, 3.0, -2.0),
                angular_rate_body_rad_s: Vector3::new(-0.03, 0.01, 0.05),
                ..base.clone()
            },
        },
        Case {
            name: "seed 3 at 60 m, tilted",
            spec: FlowPairSpec {
                seed: 3,
                altitude_m: 60.0,
                velocity_map_m_s: Vector3::new(3.0, -4.0, -4.0),
                tilt_rad: 0.1,
                ..base
            },
        },
    ]
}

/// The measured errors of one case.
#[derive(Debug)]
struct Measured {
    mean_epe_px: f64,
    tracked: usize,
    velocity_error: f64,
    ttc_error: f64,
    motion: SurfaceMotion,
}

fn measure(pair: &FlowPair) -> Measured {
    let lk = LkParams {
        window_px: 21,
        levels: 4,
        forward_backward_px: Some(0.5),
        ..LkParams::default()
    };
    let g0 = GrayImage::from_camera("frame0", &pair.frame0).expect("frame 0");
    let g1 = GrayImage::from_camera("frame1", &pair.frame1).expect("frame 1");
    let (p0, p1) = (pyramid_for(&g0, &lk), pyramid_for(&g1, &lk));
    let points = grid_points(pair.width(), pair.height(), 12);
    let tracks: Vec<Track> = track(&p0, &p1, &points, &lk).expect("tracking runs");

    let (mut epe_sum, mut known) = (0.0, 0_usize);
    for t in tracks.iter().filter(|t| t.is_tracked()) {
        let (col, row) = (t.from_px[0] as usize, t.from_px[1] as usize);
        if let Some([du, dv]) = pair.flow_at(row, col) {
            let est = [
                f64::from(t.to_px[0] - t.from_px[0]),
                f64::from(t.to_px[1] - t.from_px[1]),
            ];
            epe_sum += (est[0] - du).hypot(est[1] - dv);
            known += 1;
        }
    }

    let (pose0, pose1) = (pair.camera_to_map0(), pair.camera_to_map1());
    let intrinsics = pair.intrinsics();
    let down = -Vector3::z();
    let input = EgoInput {
        tracks: &tracks,
        intrinsics: &intrinsics,
        camera_to_map0: &pose0.rotation,
        camera_to_map1: &pose1.rotation,
        down_map: &down,
        height_above_ground_m: pair.height_above_ground0_m,
        height_sigma_m: None,
        dt_s: pair.dt_s,
    };
    let motion = surface_motion(&input, &EgoParams::default()).expect("surface motion");
    let v_true = pair.camera_velocity_map_m_s();
    let velocity_error = (motion.velocity_map_m_s - v_true).norm() / v_true.norm();
    let ttc_true = pair.ttc_s().expect("descending");
    let (ttc, _) = motion.time_to_contact_s.expect("descending");
    Measured {
        mean_epe_px: epe_sum / known.max(1) as f64,
        tracked: known,
        velocity_error,
        ttc_error: (ttc - ttc_true).abs() / ttc_true,
        motion,
    }
}

#[test]
fn lk_tracks_give_surface_velocity_and_time_to_contact() {
    for case in cases() {
        let start = Instant::now();
        let pair = flow_pair(&case.spec).expect("valid spec");
        let rendered = start.elapsed();
        let m = measure(&pair);
        let v_true = pair.camera_velocity_map_m_s();
        println!(
            "{}: render {rendered:?}, total {:?}; {} tracks with truth, mean EPE {:.4} px; \
             velocity {:.3?} vs {:.3?} m/s ({:.3} %), ttc {:?} vs {:?} s ({:.3} %); \
             {} of {} inliers, rms {:.3} px; h0 {:.2} m",
            case.name,
            start.elapsed(),
            m.tracked,
            m.mean_epe_px,
            m.motion.velocity_map_m_s.as_slice(),
            v_true.as_slice(),
            100.0 * m.velocity_error,
            m.motion.time_to_contact_s,
            pair.ttc_s(),
            100.0 * m.ttc_error,
            m.motion.inliers,
            m.motion.tracks_used,
            m.motion.rms_residual_px,
            pair.height_above_ground0_m,
        );
        assert!(m.tracked > 300, "{}: {} tracks", case.name, m.tracked);
        assert!(m.mean_epe_px <= 0.1, "{}: EPE {}", case.name, m.mean_epe_px);
        assert!(
            m.velocity_error <= 0.02,
            "{}: velocity error {}",
            case.name,
            m.velocity_error
        );
        assert!(
            m.ttc_error <= 0.05,
            "{}: ttc error {}",
            case.name,
            m.ttc_error
        );
    }
}

fn ego(pair: &FlowPair, tracks: &[Track]) -> (f64, f64, SurfaceMotion) {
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
    let motion = surface_motion(&input, &EgoParams::default()).expect("surface motion");
    let v_true = pair.camera_velocity_map_m_s();
    let ve = (motion.velocity_map_m_s - v_true).norm() / v_true.norm();
    let t = motion.time_to_contact_s.expect("d").0;
    let tt = pair.ttc_s().expect("d");
    (ve, (t - tt) / tt, motion)
}

#[test]
#[ignore]
fn explore() {
    let variants: Vec<(&str, FlowPairSpec)> = {
        let base = FlowPairSpec { width: 480, height: 360, ..FlowPairSpec::default() };
        let mut v = Vec::new();
        for seed in [1, 2, 3] {
            for alt in [40.0, 60.0, 80.0] {
                v.push(("default motion", FlowPairSpec { seed, altitude_m: alt, ..base.clone() }));
            }
        }
        v.push(("seed2 40 noise off", FlowPairSpec { seed: 2, altitude_m: 40.0, noise: false, ..base.clone() }));
        v.push(("seed2 40 case2 motion", FlowPairSpec { seed: 2, altitude_m: 40.0,
                velocity_map_m_s: Vector3::new(-2.0, 3.0, -2.0),
                angular_rate_body_rad_s: Vector3::new(-0.03, 0.01, 0.05), ..base.clone() }));
        v.push(("seed2 40 640x480", FlowPairSpec { seed: 2, altitude_m: 40.0, width: 640, height: 480, ..base.clone() }));
        v
    };
    let lk = LkParams { window_px: 21, levels: 4, forward_backward_px: Some(0.5), ..LkParams::default() };
    for (name, spec) in variants {
        let pair = flow_pair(&spec).expect("spec");
        let g0 = GrayImage::from_camera("frame0", &pair.frame0).expect("f0");
        let g1 = GrayImage::from_camera("frame1", &pair.frame1).expect("f1");
        let (p0, p1) = (pyramid_for(&g0, &lk), pyramid_for(&g1, &lk));
        let points = grid_points(pair.width(), pair.height(), 12);
        let tracks = track(&p0, &p1, &points, &lk).expect("t");
        let mut epes = Vec::new();
        let mut truth_tracks = Vec::new();
        for t in &tracks {
            let (col, row) = (t.from_px[0] as usize, t.from_px[1] as usize);
            if let Some([du, dv]) = pair.flow_at(row, col) {
                truth_tracks.push(Track { to_px: [t.from_px[0] + du as f32, t.from_px[1] + dv as f32],
                    status: pinpoint_core::vision::TrackStatus::Tracked, ..*t });
                if t.is_tracked() {
                    let e = f64::from(t.to_px[0] - t.from_px[0]) - du;
                    let f = f64::from(t.to_px[1] - t.from_px[1]) - dv;
                    epes.push(e.hypot(f));
                }
            }
        }
        epes.sort_by(f64::total_cmp);
        let mean = epes.iter().sum::<f64>() / epes.len() as f64;
        let (tv, tt, _) = ego(&pair, &truth_tracks);
        let (lv, lt, m) = ego(&pair, &tracks);
        println!("{name} seed {} alt {}: n {} lost {} EPE mean {mean:.4} med {:.4} p90 {:.4} max {:.3}; truth-tracks v {:.3}% ttc {:+.3}%; lk v {:.3}% ttc {:+.3}% inl {}/{} rms {:.3}; h0 {:.2} mean-elev-offset {:.2}",
            spec.seed, spec.altitude_m, epes.len(), tracks.iter().filter(|t| !t.is_tracked()).count(),
            epes[epes.len()/2], epes[epes.len()*9/10], epes[epes.len()-1],
            100.0*tv, 100.0*tt, 100.0*lv, 100.0*lt, m.inliers, m.tracks_used, m.rms_residual_px,
            pair.height_above_ground0_m, pair.height_above_ground0_m - spec.altitude_m);
    }
}
