use super::*;
use crate::vision::GrayImage;

/// A smooth texture shifted by `(dx, dy)`: value at `(x - dx, y - dy)`.
fn texture(w: usize, h: usize, dx: f32, dy: f32) -> GrayImage {
    let data = (0..h)
        .flat_map(|y| {
            (0..w).map(move |x| {
                let (x, y) = (x as f32 - dx, y as f32 - dy);
                128.0
                    + 40.0 * (0.21 * x + 0.1 * y).sin()
                    + 30.0 * (0.13 * y - 0.05 * x).cos()
                    + 20.0 * (0.31 * x * 0.7 + 0.27 * y).sin()
            })
        })
        .collect();
    GrayImage::new("texture", w, h, data).expect("valid")
}

fn run(a: &GrayImage, b: &GrayImage, points: &[[f32; 2]], params: &LkParams) -> Vec<Track> {
    track(
        &pyramid_for(a, params),
        &pyramid_for(b, params),
        points,
        params,
    )
    .expect("runs")
}

#[test]
fn sub_pixel_and_large_shifts_are_recovered() {
    let (w, h) = (160, 120);
    let a = texture(w, h, 0.0, 0.0);
    let points = crate::vision::features::grid_points(w, h, 20);
    for &(dx, dy) in &[(0.3f32, -0.45f32), (7.6, 4.2), (-12.3, 9.7)] {
        let b = texture(w, h, dx, dy);
        for window_px in [21, 4] {
            let params = LkParams {
                window_px,
                ..LkParams::default()
            };
            let tracks = run(&a, &b, &points, &params);
            let inner: Vec<_> = tracks
                .iter()
                .filter(|t| {
                    t.from_px[0] > 25.0
                        && t.from_px[0] < (w - 25) as f32
                        && t.from_px[1] > 25.0
                        && t.from_px[1] < (h - 25) as f32
                })
                .collect();
            assert!(!inner.is_empty());
            for t in inner {
                let [u, v] = t.flow_px().expect("tracked");
                let err = ((u - dx).powi(2) + (v - dy).powi(2)).sqrt();
                let limit = if window_px == 21 { 0.05 } else { 0.3 };
                assert!(
                    err < limit,
                    "window {window_px} shift ({dx},{dy}): {t:?} err {err}"
                );
            }
        }
    }
}

#[test]
fn flat_images_and_points_outside_are_lost_with_a_reason() {
    let flat = GrayImage::new("flat", 64, 64, vec![90.0; 64 * 64]).expect("valid");
    let params = LkParams::default();
    let tracks = run(
        &flat,
        &flat,
        &[[32.0, 32.0], [-1.0, 5.0], [f32::NAN, 3.0]],
        &params,
    );
    let statuses: Vec<_> = tracks.iter().map(|t| t.status).collect();
    assert_eq!(
        statuses,
        vec![
            TrackStatus::LowTexture,
            TrackStatus::StartOutsideImage,
            TrackStatus::StartOutsideImage
        ]
    );
    for t in &tracks {
        assert!(
            t.to_px
                .iter()
                .all(|v| v.is_finite() || v.is_nan() && t.from_px[0].is_nan())
        );
        assert!(t.flow_px().is_none());
    }
}

#[test]
fn points_that_leave_the_image_are_lost() {
    let (w, h) = (120, 90);
    let a = texture(w, h, 0.0, 0.0);
    let b = texture(w, h, 9.0, 0.0);
    let tracks = run(&a, &b, &[[115.0, 45.0], [60.0, 45.0]], &LkParams::default());
    assert_eq!(tracks[0].status, TrackStatus::LeftImage, "{:?}", tracks[0]);
    assert!(tracks[1].is_tracked());
}

#[test]
fn forward_backward_check_catches_an_occluded_patch() {
    let (w, h) = (160, 120);
    let a = texture(w, h, 0.0, 0.0);
    let mut b_data = texture(w, h, 2.0, 1.0).data().to_vec();
    // Paint a different texture over one region of the second frame (periods of 8 and 4.4
    // px, which the descent camera's blur of the finest level keeps).
    for y in 40..80 {
        for x in 60..100 {
            b_data[y * w + x] = 128.0 + 60.0 * ((x * 7 + y * 13) as f32 * 0.11).sin();
        }
    }
    let b = GrayImage::new("b", w, h, b_data).expect("valid");
    for base_sigma_px in [0.0, DESCENT_BASE_SIGMA_PX] {
        let params = LkParams {
            forward_backward_px: Some(0.5),
            base_sigma_px,
            ..LkParams::default()
        };
        let tracks = run(&a, &b, &[[80.0, 60.0], [30.0, 30.0]], &params);
        assert_ne!(tracks[0].status, TrackStatus::Tracked, "{:?}", tracks[0]);
        assert!(tracks[1].is_tracked(), "{:?}", tracks[1]);
        assert!(tracks[1].forward_backward_px.expect("checked") < 0.05);
    }
}

#[test]
fn mismatched_inputs_are_errors() {
    let a = texture(64, 48, 0.0, 0.0);
    let b = texture(48, 64, 0.0, 0.0);
    let params = LkParams::default();
    let err = track(
        &pyramid_for(&a, &params),
        &pyramid_for(&b, &params),
        &[],
        &params,
    )
    .expect_err("sizes differ");
    assert!(err.to_string().contains("differ in size"), "{err}");
    let bad = LkParams {
        window_px: 1,
        ..LkParams::default()
    };
    let err = track(
        &pyramid_for(&a, &params),
        &pyramid_for(&a, &params),
        &[],
        &bad,
    )
    .expect_err("bad window");
    assert!(err.to_string().starts_with("window_px is 1"), "{err}");
    let thin = Pyramid::new(&a, 4, 4);
    let err = track(&thin, &pyramid_for(&a, &params), &[], &params).expect_err("thin");
    assert!(err.to_string().contains("border"), "{err}");
}

/// Sparse texture: Gaussian blobs (sigma 2 px, 40 DN) at pseudo-random places, seen through
/// the motion `p -> centre + scale R(angle) (p - centre) + shift`: the value at `p` in this
/// frame is the texture at the inverse motion of `p`.
fn blobs(w: usize, h: usize, scale: f32, angle: f32, shift: [f32; 2]) -> GrayImage {
    let mut state = 12345u32;
    let mut next = || {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (state >> 8) as f32 / (1u32 << 24) as f32
    };
    let centres: Vec<[f32; 2]> = (0..w * h / 150)
        .map(|_| [next() * w as f32, next() * h as f32])
        .collect();
    let (c, (s, co)) = ([w as f32 / 2.0, h as f32 / 2.0], angle.sin_cos());
    let data = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x as f32, y as f32)))
        .map(|(x, y)| {
            let (dx, dy) = ((x - c[0] - shift[0]) / scale, (y - c[1] - shift[1]) / scale);
            let (x0, y0) = (co * dx + s * dy + c[0], -s * dx + co * dy + c[1]);
            80.0 + centres
                .iter()
                .map(|b| {
                    let r2 = (x0 - b[0]).powi(2) + (y0 - b[1]).powi(2);
                    if r2 < 100.0 {
                        40.0 * (-r2 / 8.0).exp()
                    } else {
                        0.0
                    }
                })
                .sum::<f32>()
        })
        .collect();
    GrayImage::new("blobs", w, h, data).expect("valid")
}

#[test]
fn the_affine_fit_follows_zoom_and_rotation_at_the_window_centre() {
    let (w, h) = (200, 160);
    let (scale, angle, shift) = (1.03f32, 0.02f32, [1.3f32, -0.8f32]);
    let a = blobs(w, h, 1.0, 0.0, [0.0, 0.0]);
    let b = blobs(w, h, scale, angle, shift);
    let points: Vec<[f32; 2]> = crate::vision::features::grid_points(w, h, 10)
        .into_iter()
        .filter(|p| p[0] > 30.0 && p[0] < (w - 30) as f32 && p[1] > 30.0 && p[1] < (h - 30) as f32)
        .collect();
    let (c, (s, co)) = ([w as f32 / 2.0, h as f32 / 2.0], angle.sin_cos());
    let truth = |p: [f32; 2]| {
        let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
        [
            c[0] + scale * (co * dx - s * dy) + shift[0],
            c[1] + scale * (s * dx + co * dy) + shift[1],
        ]
    };
    let mean_error = |affine: bool| {
        let params = LkParams {
            window_px: 31,
            base_sigma_px: 0.0,
            affine,
            ..LkParams::default()
        };
        let tracks = run(&a, &b, &points, &params);
        let errors: Vec<f32> = tracks
            .iter()
            .filter(|t| t.is_tracked())
            .map(|t| {
                let [x, y] = truth(t.from_px);
                (t.to_px[0] - x).hypot(t.to_px[1] - y)
            })
            .collect();
        assert!(
            errors.len() * 10 >= points.len() * 9,
            "{} of {}",
            errors.len(),
            points.len()
        );
        errors.iter().sum::<f32>() / errors.len() as f32
    };
    let (translation, affine) = (mean_error(false), mean_error(true));
    println!("mean error: translation {translation} px, affine {affine} px");
    // A 3 % zoom moves the window's edge 0.45 px against its centre: a translation follows
    // where the texture is, an affine fit the centre.
    assert!(translation > 0.08, "translation {translation}");
    assert!(
        affine < 0.5 * translation,
        "affine {affine}, translation {translation}"
    );
}

#[test]
fn pyramids_are_built_with_the_blur_the_settings_ask() {
    let a = texture(64, 48, 0.0, 0.0);
    let sharp = LkParams::default();
    assert_eq!(sharp.base_sigma_px, 0.0);
    let blurred = LkParams {
        base_sigma_px: DESCENT_BASE_SIGMA_PX,
        ..LkParams::default()
    };
    let err = track(
        &pyramid_for(&a, &sharp),
        &pyramid_for(&a, &blurred),
        &[],
        &blurred,
    )
    .expect_err("the previous pyramid is not blurred");
    assert!(err.to_string().contains("blurred by 0 px"), "{err}");
    assert!(
        track(
            &pyramid_for(&a, &blurred),
            &pyramid_for(&a, &blurred),
            &[[30.0, 20.0]],
            &blurred
        )
        .is_ok()
    );
    for (field, params) in [
        (
            "base_sigma_px",
            LkParams {
                base_sigma_px: 4.5,
                ..LkParams::default()
            },
        ),
        (
            "base_sigma_px",
            LkParams {
                base_sigma_px: f32::NAN,
                ..LkParams::default()
            },
        ),
    ] {
        let err = params.validate().expect_err("invalid");
        assert!(err.to_string().starts_with(field), "{err}");
    }
}
