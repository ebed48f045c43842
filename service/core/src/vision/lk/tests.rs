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
    // Paint a different texture over one region of the second frame.
    for y in 40..80 {
        for x in 60..100 {
            b_data[y * w + x] = 128.0 + 60.0 * ((x * 7 + y * 13) as f32 * 0.37).sin();
        }
    }
    let b = GrayImage::new("b", w, h, b_data).expect("valid");
    let params = LkParams {
        forward_backward_px: Some(0.5),
        ..LkParams::default()
    };
    let tracks = run(&a, &b, &[[80.0, 60.0], [30.0, 30.0]], &params);
    assert_ne!(tracks[0].status, TrackStatus::Tracked, "{:?}", tracks[0]);
    assert!(tracks[1].is_tracked(), "{:?}", tracks[1]);
    assert!(tracks[1].forward_backward_px.expect("checked") < 0.05);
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
