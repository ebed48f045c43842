//! Hazard layers and site selection on a synthetic 1024 x 1024 DEM at 0.25 m (the rolling
//! DEM's finest cell): rolling ground with slopes to about 8 degrees and 3000 rocks of 0.1 to
//! 0.6 m, the default lander, one sun. `pinpoint bench hazard` measures the same on simulated
//! landing-site terrain and prints JSON; this is the criterion view of it.
//!
//! `cargo bench -p pinpoint-core --bench hazard -- --quick`
//!
//! Targets (issue 6): hazard layers for a 1024² DEM <= 50 ms; the top 5 sites <= 20 ms more.

// Setup failures of a benchmark are bugs to see at once.
#![allow(clippy::panic, clippy::indexing_slicing)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pinpoint_core::hazard::illumination::{self, SunDirection};
use pinpoint_core::hazard::{HazardInput, LanderModel, SiteRequest, compute, select, slope};
use pinpoint_core::hazard::{distance, footprint};
use pinpoint_core::terrain::GridGeometry;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn dem() -> (Vec<f32>, GridGeometry) {
    let side = 1024;
    let g = GridGeometry::centred(0.0, 0.0, 0.25, side, side).unwrap_or_else(|e| panic!("{e}"));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let waves: Vec<(f64, f64, f64, f64)> = (0..12)
        .map(|_| {
            let wavelength: f64 = rng.random_range(10.0..200.0);
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let k = std::f64::consts::TAU / wavelength;
            // Amplitude so that each wave's slope is at most ~1.5 degrees.
            (
                k * angle.cos(),
                k * angle.sin(),
                rng.random_range(0.0..6.3),
                0.025 / k,
            )
        })
        .collect();
    let mut z: Vec<f32> = (0..g.len())
        .map(|i| {
            let (e, n) = g.cell_centre(i / side, i % side);
            waves
                .iter()
                .map(|&(kx, ky, p, a)| a * (kx * e + ky * n + p).sin())
                .sum::<f64>() as f32
        })
        .collect();
    for _ in 0..3000 {
        let (r0, c0) = (rng.random_range(0..side), rng.random_range(0..side));
        let radius: f64 = rng.random_range(0.05..0.3);
        let cells = (radius / 0.25).ceil() as isize;
        for dr in -cells..=cells {
            for dc in -cells..=cells {
                let (r, c) = (r0 as isize + dr, c0 as isize + dc);
                let d2 = ((dr * dr + dc * dc) as f64) * 0.0625;
                if r >= 0
                    && c >= 0
                    && (r as usize) < side
                    && (c as usize) < side
                    && d2 < radius * radius
                {
                    z[r as usize * side + c as usize] += (radius * radius - d2).sqrt() as f32;
                }
            }
        }
    }
    (z, g)
}

fn bench(c: &mut Criterion) {
    // As the binaries do (see pinpoint_core::memory).
    pinpoint_core::memory::keep_freed_memory();
    let (z, g) = dem();
    let lander = LanderModel::default();
    let sun = SunDirection {
        azimuth_deg: 135.0,
        elevation_deg: 15.0,
    };
    let input = HazardInput {
        elevation_m: &z,
        geometry: &g,
        sigma_m: None,
        suns: std::slice::from_ref(&sun),
    };
    let mut group = c.benchmark_group("hazard_1024");
    group.sample_size(10);
    group.bench_function("slope", |b| {
        b.iter(|| slope::horn_slope_deg(black_box(&z), &g))
    });
    group.bench_function("layers", |b| {
        b.iter(|| compute(black_box(&input), &lander).unwrap_or_else(|e| panic!("{e}")))
    });
    let layers = compute(&input, &lander).unwrap_or_else(|e| panic!("{e}"));
    // Where the layers' time goes: each stage alone, on the same DEM.
    group.bench_function("stage_footprint_fit", |b| {
        b.iter(|| {
            footprint::fit(
                black_box(&z),
                &g,
                lander.footprint_radius_m,
                lander.body_radius_m,
            )
        })
    });
    group.bench_function("stage_relief", |b| {
        b.iter(|| {
            footprint::relief(
                black_box(&z),
                &g,
                lander.footprint_radius_m,
                &layers.fit.plane_m,
            )
        })
    });
    group.bench_function("stage_pad_max", |b| {
        b.iter(|| footprint::disc_max(black_box(&z), &g, lander.pad_radius_m))
    });
    group.bench_function("stage_distance_transform", |b| {
        b.iter(|| distance::distance_to_hazard_m(black_box(&layers.hazard), &g))
    });
    group.bench_function("stage_shadows", |b| {
        b.iter(|| illumination::shadows(black_box(&z), &g, &sun))
    });
    let request = SiteRequest {
        top_k: 5,
        suns: vec![sun],
        ..SiteRequest::default()
    };
    group.bench_function("sites_top5", |b| {
        b.iter(|| select(black_box(&layers), &lander, &request, None))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
