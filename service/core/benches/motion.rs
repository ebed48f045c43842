//! RANSAC motion fits on descent-camera-like tracks: 500 tracks over a 1024 x 1024 image,
//! 30 % gross outliers, 0.3 px Gaussian noise on the inliers; a homography (zoom, roll,
//! translation, mild perspective) and an affine map. One fit per frame pair is the per-frame
//! cost of `vision::motion`.
//!
//! `cargo bench -p pinpoint-core --bench motion -- --quick`

// Setup failures of a benchmark are bugs to see at once.
#![allow(clippy::panic, clippy::indexing_slicing)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pinpoint_core::vision::motion::{Correspondence, MotionModel, RansacParams, fit_motion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const SIDE_PX: f64 = 1024.0;

/// `n` tracks; `perspective` false: an affine scene (no perspective row).
fn tracks(n: usize, perspective: bool) -> Vec<Correspondence> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let noise = Normal::new(0.0, 0.3).unwrap_or_else(|e| panic!("{e}"));
    let (zoom, roll) = (1.03_f64, 0.02_f64);
    let (s, c) = (zoom * roll.sin(), zoom * roll.cos());
    let (p0, p1) = if perspective {
        (1.5e-5, -1e-5)
    } else {
        (0.0, 0.0)
    };
    (0..n)
        .map(|_| {
            let (x, y) = (
                rng.random_range(0.0..SIDE_PX),
                rng.random_range(0.0..SIDE_PX),
            );
            let w = p0 * x + p1 * y + 1.0;
            let to = [(c * x - s * y + 14.0) / w, (s * x + c * y - 9.0) / w];
            let to_px = if rng.random_bool(0.3) {
                [
                    rng.random_range(0.0..SIDE_PX),
                    rng.random_range(0.0..SIDE_PX),
                ]
            } else {
                [
                    to[0] + noise.sample(&mut rng),
                    to[1] + noise.sample(&mut rng),
                ]
            };
            Correspondence {
                from_px: [x, y],
                to_px,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    for model in [MotionModel::Homography, MotionModel::Affine] {
        let pts = tracks(500, model == MotionModel::Homography);
        let params = RansacParams::new(model);
        let fit = fit_motion(&pts, &params).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            fit.inlier_count > 300,
            "{model}: {} inliers",
            fit.inlier_count
        );
        c.bench_function(&format!("motion/{model}/500_tracks_30pct_outliers"), |b| {
            b.iter(|| fit_motion(black_box(&pts), black_box(&params)))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
