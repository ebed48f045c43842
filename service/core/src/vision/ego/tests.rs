#![allow(clippy::expect_used, clippy::indexing_slicing, clippy::panic)]

use nalgebra::Rotation3;

use super::*;
use crate::vision::lk::TrackStatus;

const W: f64 = 640.0;
const H: f64 = 480.0;

/// A 640 x 480 camera over a plane `height_m` below, moving at `velocity` for `dt_s` and
/// turning between the frames.
#[derive(Debug, Clone)]
struct Synthetic {
    k: CameraIntrinsics,
    q0: UnitQuaternion<f64>,
    q1: UnitQuaternion<f64>,
    down: Vector3<f64>,
    height_m: f64,
    velocity: Vector3<f64>,
    dt_s: f64,
    /// Ground height gradient along map x and y (the plane through the point `height_m`
    /// below camera 0).
    gradient: [f64; 2],
}

impl Synthetic {
    fn new(velocity: Vector3<f64>) -> Self {
        // Nadir: camera x east, y south, z down; tilted a little, turning between frames.
        let nadir = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0, //
            0.0, 0.0, -1.0,
        ));
        let q0 = UnitQuaternion::from_scaled_axis(Vector3::new(0.04, -0.03, 0.2))
            * UnitQuaternion::from_rotation_matrix(&nadir);
        let q1 = q0 * UnitQuaternion::from_scaled_axis(Vector3::new(0.01, -0.02, 0.015));
        Synthetic {
            k: CameraIntrinsics {
                fx: 500.0,
                fy: 510.0,
                cx: 322.0,
                cy: 236.0,
            },
            q0,
            q1,
            down: -Vector3::z(),
            height_m: 60.0,
            velocity,
            dt_s: 0.2,
            gradient: [0.0, 0.0],
        }
    }

    /// Exact tracks of a grid `step` pixels apart (f32 rounding only).
    fn tracks(&self, step: usize) -> Vec<Track> {
        let k = &self.k;
        let c = self.velocity * self.dt_s;
        let mut out = Vec::new();
        for y in (4..H as usize).step_by(step) {
            for x in (4..W as usize).step_by(step) {
                let (x, y) = (x as f64, y as f64);
                let ray =
                    self.q0 * Vector3::new((x + 0.5 - k.cx) / k.fx, (y + 0.5 - k.cy) / k.fy, 1.0);
                let [gx, gy] = self.gradient;
                let p = ray * (self.height_m / (ray.dot(&self.down) + gx * ray.x + gy * ray.y));
                let q = self.q1.inverse() * (p - c);
                let x1 = k.fx * q.x / q.z + k.cx - 0.5;
                let y1 = k.fy * q.y / q.z + k.cy - 0.5;
                if (0.0..W).contains(&x1) && (0.0..H).contains(&y1) {
                    out.push(Track {
                        from_px: [x as f32, y as f32],
                        to_px: [x1 as f32, y1 as f32],
                        status: TrackStatus::Tracked,
                        error_dn: 0.0,
                        forward_backward_px: None,
                    });
                }
            }
        }
        out
    }

    fn input<'a>(&'a self, tracks: &'a [Track]) -> EgoInput<'a> {
        EgoInput {
            tracks,
            intrinsics: &self.k,
            camera_to_map0: &self.q0,
            camera_to_map1: &self.q1,
            down_map: &self.down,
            height_above_ground_m: self.height_m,
            height_sigma_m: None,
            dt_s: self.dt_s,
        }
    }

    fn true_ttc_s(&self) -> f64 {
        let c = self.velocity * self.dt_s;
        let [gx, gy] = self.gradient;
        let height1_m = self.height_m + c.z - gx * c.x - gy * c.y;
        height1_m / self.velocity.dot(&self.down)
    }
}

fn relative_error(est: &Vector3<f64>, truth: &Vector3<f64>) -> f64 {
    (est - truth).norm() / truth.norm()
}

/// SplitMix-driven uniform and Gaussian draws for the tests.
fn uniform(rng: &mut SplitMix64) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

fn gauss(rng: &mut SplitMix64) -> f64 {
    let u1 = uniform(rng).max(1e-300);
    let u2 = uniform(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[test]
fn exact_tracks_give_the_velocity_and_time_to_contact() {
    let s = Synthetic::new(Vector3::new(6.0, -4.0, -5.0));
    let tracks = s.tracks(24);
    let m = surface_motion(&s.input(&tracks), &EgoParams::default()).expect("fit");
    let err = relative_error(&m.velocity_map_m_s, &s.velocity);
    assert!(err < 1e-6, "velocity {:?}: {err:e}", m.velocity_map_m_s);
    let (ttc, sigma) = m.time_to_contact_s.expect("descending");
    let truth = s.true_ttc_s();
    assert!((ttc - truth).abs() < 1e-5 * truth, "ttc {ttc} vs {truth}");
    assert!((0.0..1e-3).contains(&sigma), "ttc sigma {sigma}");
    assert_eq!(m.ttc_unavailable, None);
    assert_eq!(m.inliers, m.tracks_used);
    assert!(m.tracks_used > 300, "{} tracks", m.tracks_used);
    assert!(m.rms_residual_px < 1e-3, "rms {}", m.rms_residual_px);
}

#[test]
fn sloped_ground_is_fitted() {
    let mut s = Synthetic::new(Vector3::new(6.0, -4.0, -3.0));
    s.gradient = [0.08, -0.05];
    let tracks = s.tracks(24);
    let m = surface_motion(&s.input(&tracks), &EgoParams::default()).expect("fit");
    let err = relative_error(&m.velocity_map_m_s, &s.velocity);
    assert!(err < 1e-6, "velocity {:?}: {err:e}", m.velocity_map_m_s);
    let (ttc, _) = m.time_to_contact_s.expect("descending");
    let truth = s.true_ttc_s();
    assert!((ttc - truth).abs() < 1e-5 * truth, "ttc {ttc} vs {truth}");
    let normal = Vector3::new(-0.08, 0.05, 1.0).normalize();
    assert!(
        (m.ground_normal_map - normal).norm() < 1e-6,
        "{}",
        m.ground_normal_map
    );
    let slope = 0.08_f64.hypot(0.05).atan();
    assert!(
        (m.ground_slope_rad - slope).abs() < 1e-6,
        "{}",
        m.ground_slope_rad
    );

    // Held level, the same tracks mistake the motion over the slope for descent.
    let level = EgoParams {
        fit_slope: false,
        ..EgoParams::default()
    };
    let m = surface_motion(&s.input(&tracks), &level).expect("fit");
    let (ttc, _) = m.time_to_contact_s.expect("descending");
    assert!((ttc - truth).abs() > 0.05 * truth, "ttc {ttc} vs {truth}");
    assert_eq!(m.ground_slope_rad, 0.0);
    assert_eq!(m.ground_normal_map, Vector3::z());
}

#[test]
fn level_model_is_exact_on_level_ground() {
    let s = Synthetic::new(Vector3::new(-2.0, 3.0, -4.0));
    let tracks = s.tracks(24);
    let level = EgoParams {
        fit_slope: false,
        ..EgoParams::default()
    };
    let m = surface_motion(&s.input(&tracks), &level).expect("fit");
    let err = relative_error(&m.velocity_map_m_s, &s.velocity);
    assert!(err < 1e-6, "velocity {:?}: {err:e}", m.velocity_map_m_s);
    let (ttc, _) = m.time_to_contact_s.expect("descending");
    let truth = s.true_ttc_s();
    assert!((ttc - truth).abs() < 1e-5 * truth, "ttc {ttc} vs {truth}");
}

#[test]
fn a_still_camera_is_still() {
    // No translation: the slope is invisible, the prior holds it level.
    let s = Synthetic::new(Vector3::zeros());
    let tracks = s.tracks(24);
    let m = surface_motion(&s.input(&tracks), &EgoParams::default()).expect("fit");
    assert!(m.velocity_map_m_s.norm() < 1e-5, "{}", m.velocity_map_m_s);
    assert!(m.ground_slope_rad < 1e-3, "{}", m.ground_slope_rad);
    assert_eq!(m.time_to_contact_s, None);
}

#[test]
fn time_to_contact_does_not_depend_on_the_height() {
    let s = Synthetic::new(Vector3::new(2.0, 1.0, -3.0));
    let tracks = s.tracks(32);
    let at = |h: f64| {
        let input = EgoInput {
            height_above_ground_m: h,
            ..s.input(&tracks)
        };
        surface_motion(&input, &EgoParams::default()).expect("fit")
    };
    let (m1, m2) = (at(60.0), at(90.0));
    let (t1, t2) = (m1.time_to_contact_s, m2.time_to_contact_s);
    let (t1, t2) = (t1.expect("descending").0, t2.expect("descending").0);
    assert!((t1 - t2).abs() < 1e-9 * t1, "{t1} vs {t2}");
    // The velocity scales with the height.
    let err = relative_error(&m2.velocity_map_m_s, &(m1.velocity_map_m_s * 1.5));
    assert!(err < 1e-9, "{err:e}");
}

#[test]
fn garbage_tracks_are_rejected() {
    let s = Synthetic::new(Vector3::new(-3.0, 5.0, -4.0));
    let mut tracks = s.tracks(24);
    let mut rng = SplitMix64(7);
    let mut garbage = 0;
    for (i, t) in tracks.iter_mut().enumerate() {
        if i % 5 == 2 {
            t.to_px = [
                (uniform(&mut rng) * W) as f32,
                (uniform(&mut rng) * H) as f32,
            ];
            garbage += 1;
        }
    }
    let m = surface_motion(&s.input(&tracks), &EgoParams::default()).expect("fit");
    let err = relative_error(&m.velocity_map_m_s, &s.velocity);
    assert!(err < 1e-6, "velocity {:?}: {err:e}", m.velocity_map_m_s);
    assert_eq!(m.tracks_used, tracks.len());
    assert_eq!(m.inliers, tracks.len() - garbage, "garbage {garbage}");
    let truth = s.true_ttc_s();
    let (ttc, _) = m.time_to_contact_s.expect("descending");
    assert!((ttc - truth).abs() < 1e-5 * truth, "ttc {ttc} vs {truth}");
}

#[test]
fn noisy_tracks_stay_within_their_covariance() {
    let s = Synthetic::new(Vector3::new(6.0, -4.0, -5.0));
    let mut tracks = s.tracks(16);
    let mut rng = SplitMix64(11);
    let noise_px = 0.2;
    for t in &mut tracks {
        t.to_px[0] += (noise_px * gauss(&mut rng)) as f32;
        t.to_px[1] += (noise_px * gauss(&mut rng)) as f32;
    }
    let m = surface_motion(&s.input(&tracks), &EgoParams::default()).expect("fit");
    // The RMS of 2-d residuals of per-axis sigma 0.2 px is about 0.28 px.
    let expected = noise_px * 2.0_f64.sqrt();
    assert!(
        (m.rms_residual_px - expected).abs() < 0.2 * expected,
        "rms {} px",
        m.rms_residual_px
    );
    let err = m.velocity_map_m_s - s.velocity;
    for i in 0..3 {
        let sigma = m.velocity_covariance_m2_s2[(i, i)].sqrt();
        assert!(
            err[i].abs() < 5.0 * sigma && sigma < 0.05,
            "axis {i}: error {} m/s, sigma {sigma} m/s",
            err[i]
        );
    }
    let (ttc, sigma) = m.time_to_contact_s.expect("descending");
    let truth = s.true_ttc_s();
    assert!(
        (ttc - truth).abs() < 5.0 * sigma && sigma < 0.05 * truth,
        "ttc {ttc} +- {sigma} vs {truth}"
    );
}

#[test]
fn height_sigma_adds_to_the_velocity_covariance() {
    let s = Synthetic::new(Vector3::new(6.0, -4.0, -5.0));
    let tracks = s.tracks(24);
    let params = EgoParams::default();
    let without = surface_motion(&s.input(&tracks), &params).expect("fit");
    let input = EgoInput {
        height_sigma_m: Some(0.6),
        ..s.input(&tracks)
    };
    let with = surface_motion(&input, &params).expect("fit");
    let v = with.velocity_map_m_s;
    let added = with.velocity_covariance_m2_s2 - without.velocity_covariance_m2_s2;
    let expected = v * v.transpose() * (0.6_f64 / 60.0).powi(2);
    assert!((added - expected).norm() < 1e-9, "{added} vs {expected}");
    // Time to contact is scale-free: the height sigma does not enter it.
    assert_eq!(with.time_to_contact_s, without.time_to_contact_s);
}

#[test]
fn hover_and_climb_have_no_time_to_contact() {
    for vz in [0.0, 0.02, 1.5] {
        let s = Synthetic::new(Vector3::new(3.0, 2.0, vz));
        let tracks = s.tracks(24);
        let m = surface_motion(&s.input(&tracks), &EgoParams::default()).expect("fit");
        assert!(relative_error(&m.velocity_map_m_s, &s.velocity) < 1e-6);
        assert_eq!(m.time_to_contact_s, None, "vz {vz}");
        let reason = m.ttc_unavailable.expect("a reason");
        assert!(reason.contains("not descending"), "{reason}");
    }
}

#[test]
fn too_few_usable_tracks_are_refused() {
    let s = Synthetic::new(Vector3::new(6.0, -4.0, -5.0));
    let mut tracks = s.tracks(24);
    tracks.truncate(20);
    for t in tracks.iter_mut().skip(8) {
        t.status = TrackStatus::LowTexture;
    }
    tracks[0].to_px = [f32::NAN, 3.0];
    let err = surface_motion(&s.input(&tracks), &EgoParams::default()).expect_err("few");
    assert_eq!(
        err,
        EgoError::TooFewTracks {
            usable: 7,
            needed: 12
        }
    );
    assert_eq!(err.field(), "tracks");

    // A camera looking at the sky has no ray toward the ground.
    let tracks = s.tracks(24);
    let up = UnitQuaternion::from_scaled_axis(Vector3::x() * std::f64::consts::PI) * s.q0;
    let input = EgoInput {
        camera_to_map0: &up,
        camera_to_map1: &up,
        ..s.input(&tracks)
    };
    let err = surface_motion(&input, &EgoParams::default()).expect_err("sky");
    assert_eq!(
        err,
        EgoError::TooFewTracks {
            usable: 0,
            needed: 12
        }
    );
}

#[test]
fn tracks_in_one_spot_are_degenerate() {
    let s = Synthetic::new(Vector3::new(6.0, -4.0, -5.0));
    let one = s.tracks(24)[40];
    let tracks = vec![one; 30];
    let err = surface_motion(&s.input(&tracks), &EgoParams::default()).expect_err("one");
    assert!(matches!(err, EgoError::Degenerate { .. }), "{err}");
}

#[test]
fn bad_inputs_name_the_field() {
    let s = Synthetic::new(Vector3::new(6.0, -4.0, -5.0));
    let tracks = s.tracks(24);
    let params = EgoParams::default();
    let run = |input: &EgoInput| surface_motion(input, &params).expect_err("bad input");

    let k = CameraIntrinsics { fx: 0.0, ..s.k };
    let e = run(&EgoInput {
        intrinsics: &k,
        ..s.input(&tracks)
    });
    assert_eq!(e.field(), "intrinsics.fx");
    let k = CameraIntrinsics {
        cy: f64::NAN,
        ..s.k
    };
    let e = run(&EgoInput {
        intrinsics: &k,
        ..s.input(&tracks)
    });
    assert_eq!(
        e,
        EgoError::NonFinite {
            field: "intrinsics.cy"
        }
    );

    let q = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
    let e = run(&EgoInput {
        camera_to_map1: &q,
        ..s.input(&tracks)
    });
    assert_eq!(
        e,
        EgoError::NonFinite {
            field: "camera_to_map1"
        }
    );
    let q = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(2.0, 0.0, 0.0, 0.0));
    let e = run(&EgoInput {
        camera_to_map0: &q,
        ..s.input(&tracks)
    });
    assert_eq!(e.field(), "camera_to_map0");

    let down = Vector3::new(0.0, 0.0, -2.0);
    let e = run(&EgoInput {
        down_map: &down,
        ..s.input(&tracks)
    });
    assert_eq!(
        e,
        EgoError::NotUnit {
            field: "down_map",
            norm: 2.0
        }
    );

    for h in [0.0, -5.0] {
        let e = run(&EgoInput {
            height_above_ground_m: h,
            ..s.input(&tracks)
        });
        assert_eq!(e, EgoError::HeightNotPositive { value: h });
    }
    let e = run(&EgoInput {
        height_above_ground_m: f64::INFINITY,
        ..s.input(&tracks)
    });
    assert_eq!(e.field(), "height_above_ground_m");
    let e = run(&EgoInput {
        height_sigma_m: Some(-1.0),
        ..s.input(&tracks)
    });
    assert_eq!(e.field(), "height_sigma_m");
    let e = run(&EgoInput {
        dt_s: 0.0,
        ..s.input(&tracks)
    });
    assert_eq!(e, EgoError::DtNotPositive { value: 0.0 });
    let e = run(&EgoInput {
        dt_s: f64::NAN,
        ..s.input(&tracks)
    });
    assert_eq!(e, EgoError::NonFinite { field: "dt_s" });
}

#[test]
fn bad_params_name_the_field() {
    let s = Synthetic::new(Vector3::new(6.0, -4.0, -5.0));
    let tracks = s.tracks(24);
    let cases = [
        (
            EgoParams {
                min_tracks: 1,
                ..EgoParams::default()
            },
            "min_tracks",
        ),
        (
            EgoParams {
                outlier_px: f64::NAN,
                ..EgoParams::default()
            },
            "outlier_px",
        ),
        (
            EgoParams {
                rounds: 0,
                ..EgoParams::default()
            },
            "rounds",
        ),
        (
            EgoParams {
                min_descent_rate_m_s: -1.0,
                ..EgoParams::default()
            },
            "min_descent_rate_m_s",
        ),
        (
            EgoParams {
                slope_prior_sigma_rad: 0.0,
                ..EgoParams::default()
            },
            "slope_prior_sigma_rad",
        ),
    ];
    for (params, field) in cases {
        let e = surface_motion(&s.input(&tracks), &params).expect_err(field);
        assert!(matches!(e, EgoError::InvalidParam { .. }), "{e}");
        assert_eq!(e.field(), field);
    }
}
