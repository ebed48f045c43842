//! Pyramidal Lucas-Kanade on a 1-megapixel frame pair (1024 x 1024): a textured image and the
//! same texture seen after a 1 % zoom, a 0.5 degree rotation and a (3.2, -2.1) px shift;
//! 1000 points on a grid, the 21 x 21 window, 4 levels, one thread.
//!
//! `cargo bench -p pinpoint-core --bench flow -- --quick`
//!
//! Target (issue 7): 1000 tracks on a 1-megapixel frame <= 5 ms. `pyramid_1mp` is the cost of
//! one frame's pyramid (the service builds it once per frame: a frame is the next image of one
//! pair and the previous image of the next); `track_1000` tracks between two built pyramids;
//! `frame_1000` is what each new frame costs the service, one pyramid and the tracks;
//! `frame_1000_2_threads` the same with the points shared by two threads and level 1 of the
//! pyramid built beside level 0 (`pyramid_1mp_2_threads`), all with
//! [`LkParams::default`]; `frame_1000_blur` with the finest level blurred by
//! [`DESCENT_BASE_SIGMA_PX`] (as `pinpoint bench flow` tracks), `frame_1000_affine` with the
//! affine window fit.
//! `scripts/compare_flow_opencv.py` times OpenCV on the same work.

// Setup failures of a benchmark are bugs to see at once.
#![allow(clippy::panic, clippy::indexing_slicing)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pinpoint_core::vision::GrayImage;
use pinpoint_core::vision::features::grid_points;
use pinpoint_core::vision::lk::{DESCENT_BASE_SIGMA_PX, LkParams, pyramid_for, track};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SIDE: usize = 1024;

/// A continuous texture: random plane waves with wavelengths of 4 to 80 px.
fn texture() -> impl Fn(f64, f64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let waves: Vec<(f64, f64, f64, f64)> = (0..24)
        .map(|_| {
            let wavelength: f64 = rng.random_range(4.0..80.0);
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let k = std::f64::consts::TAU / wavelength;
            (
                k * angle.cos(),
                k * angle.sin(),
                rng.random_range(0.0..6.3),
                12.0,
            )
        })
        .collect();
    move |x, y| {
        128.0
            + waves
                .iter()
                .map(|(kx, ky, phase, a)| a * (kx * x + ky * y + phase).sin())
                .sum::<f64>()
    }
}

pub fn frames() -> (GrayImage, GrayImage) {
    let f = texture();
    let c = SIDE as f64 / 2.0;
    let (scale, angle, shift) = (1.01f64, 0.5f64.to_radians(), (3.2, -2.1));
    let mut a = Vec::with_capacity(SIDE * SIDE);
    let mut b = Vec::with_capacity(SIDE * SIDE);
    for y in 0..SIDE {
        for x in 0..SIDE {
            let (xf, yf) = (x as f64, y as f64);
            a.push(f(xf, yf).clamp(0.0, 255.0).round() as f32);
            // Frame 1 at p shows what frame 0 had at the inverse motion of p.
            let (dx, dy) = ((xf - c - shift.0) / scale, (yf - c - shift.1) / scale);
            let (s, co) = angle.sin_cos();
            let (x0, y0) = (co * dx + s * dy + c, -s * dx + co * dy + c);
            b.push(f(x0, y0).clamp(0.0, 255.0).round() as f32);
        }
    }
    let a = GrayImage::new("frame0", SIDE, SIDE, a).unwrap_or_else(|e| panic!("{e}"));
    let b = GrayImage::new("frame1", SIDE, SIDE, b).unwrap_or_else(|e| panic!("{e}"));
    (a, b)
}

fn bench(c: &mut Criterion) {
    // The service's allocator policy (pinpointd calls it first thing): each frame's pyramid
    // (some 5.6 MB) is then served from the heap instead of fresh, page-faulting mappings.
    pinpoint_core::memory::keep_freed_memory();
    let (a, b) = frames();
    let params = LkParams::default();
    // 1000 points: the first 1000 of a 32 px grid over the frame (32 x 32 = 1024).
    let points: Vec<[f32; 2]> = grid_points(SIDE, SIDE, 32).into_iter().take(1000).collect();
    assert_eq!(points.len(), 1000);
    let (pa, pb) = (pyramid_for(&a, &params), pyramid_for(&b, &params));
    let tracks = track(&pa, &pb, &points, &params).unwrap_or_else(|e| panic!("{e}"));
    let tracked = tracks.iter().filter(|t| t.is_tracked()).count();
    assert!(tracked > 950, "only {tracked} of 1000 tracked");

    let mut group = c.benchmark_group("flow");
    group.bench_function("pyramid_1mp", |bench| {
        bench.iter(|| black_box(pyramid_for(black_box(&b), &params)))
    });
    group.bench_function("track_1000", |bench| {
        bench.iter(|| black_box(track(&pa, &pb, black_box(&points), &params)))
    });
    group.bench_function("frame_1000", |bench| {
        bench.iter(|| {
            let next = pyramid_for(black_box(&b), &params);
            black_box(track(&pa, &next, black_box(&points), &params))
        })
    });
    let two = LkParams {
        threads: 2,
        ..params.clone()
    };
    group.bench_function("pyramid_1mp_2_threads", |bench| {
        bench.iter(|| black_box(pyramid_for(black_box(&b), &two)))
    });
    group.bench_function("frame_1000_2_threads", |bench| {
        bench.iter(|| {
            let next = pyramid_for(black_box(&b), &two);
            black_box(track(&pa, &next, black_box(&points), &two))
        })
    });
    // What the settings beside the defaults cost: the descent camera's blur of the finest
    // level, and the affine window fit.
    for (name, variant) in [
        (
            "frame_1000_blur",
            LkParams {
                base_sigma_px: DESCENT_BASE_SIGMA_PX,
                ..params.clone()
            },
        ),
        (
            "frame_1000_affine",
            LkParams {
                affine: true,
                ..params.clone()
            },
        ),
    ] {
        let previous = pyramid_for(&a, &variant);
        group.bench_function(name, |bench| {
            bench.iter(|| {
                let next = pyramid_for(black_box(&b), &variant);
                black_box(track(&previous, &next, black_box(&points), &variant))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
