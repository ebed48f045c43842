//! The terrain fusion solvers on a synthetic 512 x 512 world: a smooth surface with craters,
//! a Lambert-like image of it under a low sun with texture, 1 % readings. The exact solve of
//! the paper's energy (multigrid-preconditioned CG, relative residual 1e-6) cold and
//! warm-started after a small update, the multigrid setup alone, one coordinate-descent sweep
//! and the Delaunay-linear interpolation; the same exact solve with the structured black-box
//! multigrid (`boxmg`) beside it. `pinpoint bench fusion` runs the same solvers on the
//! simulator's world and against SciPy.
//!
//! `cargo bench -p pinpoint-core --bench fusion -- --warm-up-time 1 --measurement-time 5`
//!
//! Targets (issue 5): exact 512² cold ≤ 40 ms, warm ≤ 10 ms. (Preconditioning the updated
//! system with the previous system's hierarchy was measured slower, 360 against 195 ms: new
//! readings change which cells the aggregation leaves out.)

// Setup failures of a benchmark are bugs to see at once.
#![allow(clippy::panic)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pinpoint_core::terrain::fusion::{
    MrfSystem, PaperParams, Reading, boxmg, coordinate_descent, delaunay::delaunay_linear,
    multigrid,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SIDE: usize = 512;

/// Elevation (m) and its gradient at cell (r, c): rolling terrain with a few bowls.
fn surface(r: f64, c: f64) -> (f64, f64, f64) {
    let (x, y) = (c * 0.5, r * 0.5);
    let mut z = 3.0 * (x * 0.031).sin() * (y * 0.027).cos() + 0.01 * x;
    let mut gx = 3.0 * 0.031 * (x * 0.031).cos() * (y * 0.027).cos() + 0.01;
    let mut gy = -3.0 * 0.027 * (x * 0.031).sin() * (y * 0.027).sin();
    for (cx, cy, radius) in [
        (60.0, 80.0, 25.0),
        (180.0, 150.0, 40.0),
        (90.0, 200.0, 15.0),
    ] {
        let d2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
        let s = radius * radius;
        if d2 < s {
            z -= 0.2 * radius * (1.0 - d2 / s);
            gx += 0.4 * radius * (x - cx) / s;
            gy += 0.4 * radius * (y - cy) / s;
        }
    }
    (z, gx, gy)
}

fn world(fraction: f64, seed: u64) -> (Vec<Reading>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sun = [0.87f64, 0.35, 0.14 * 0.99];
    let mut image = Vec::with_capacity(SIDE * SIDE);
    let mut readings = Vec::new();
    for r in 0..SIDE {
        for c in 0..SIDE {
            let (z, gx, gy) = surface(r as f64, c as f64);
            let n = [-gx, -gy, 1.0];
            let len = (n[0] * n[0] + n[1] * n[1] + 1.0).sqrt();
            let lit = (n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2]) / len;
            let albedo = 0.85 + 0.3 * rng.random::<f64>();
            image.push(((lit.max(0.0) * albedo) / 0.3).min(1.0) as f32);
            if rng.random::<f64>() < fraction {
                readings.push(Reading {
                    row: r,
                    col: c,
                    elevation_m: z,
                });
            }
        }
    }
    (readings, image)
}

fn fusion(c: &mut Criterion) {
    // The service's allocator policy (pinpointd calls it first thing).
    pinpoint_core::memory::keep_freed_memory();
    let params = PaperParams::default();
    let (readings, image) = world(0.01, 1);
    let system = MrfSystem::paper(SIDE, SIDE, &readings, Some(&image), &params)
        .unwrap_or_else(|e| panic!("{e}"));
    let cold = multigrid::solve(&system, None, 1e-6, 500).unwrap_or_else(|e| panic!("{e}"));
    assert!(cold.converged, "{cold:?}");
    // A small update: ten more readings.
    let mut more = readings.clone();
    more.extend((0..10).map(|k| {
        let (r, col) = (37 * k + 11, 53 * k + 7);
        Reading {
            row: r,
            col,
            elevation_m: surface(r as f64, col as f64).0,
        }
    }));
    let updated = MrfSystem::paper(SIDE, SIDE, &more, Some(&image), &params)
        .unwrap_or_else(|e| panic!("{e}"));

    let mut g = c.benchmark_group("fusion_512");
    g.sample_size(10);
    g.bench_function("exact_cold", |b| {
        b.iter(|| multigrid::solve(black_box(&system), None, 1e-6, 500))
    });
    g.bench_function("boxmg_cold", |b| {
        b.iter(|| boxmg::solve(black_box(&system), None, 1e-6, 500))
    });
    g.bench_function("exact_warm_after_10_readings", |b| {
        b.iter(|| multigrid::solve(black_box(&updated), Some(&cold.elevation_m), 1e-6, 500))
    });
    g.bench_function("boxmg_warm_after_10_readings", |b| {
        b.iter(|| boxmg::solve(black_box(&updated), Some(&cold.elevation_m), 1e-6, 500))
    });
    g.bench_function("multigrid_setup", |b| {
        b.iter(|| multigrid::Multigrid::new(black_box(&system)))
    });
    g.bench_function("boxmg_setup", |b| {
        b.iter(|| boxmg::Multigrid::new(black_box(&system)))
    });
    let mut y = cold.elevation_m.clone();
    g.bench_function("coordinate_descent_1_sweep", |b| {
        b.iter(|| coordinate_descent(black_box(&system), &mut y, 1))
    });
    g.bench_function("delaunay_linear", |b| {
        b.iter(|| delaunay_linear(SIDE, SIDE, black_box(&readings)))
    });
    g.finish();
}

criterion_group!(benches, fusion);
criterion_main!(benches);
