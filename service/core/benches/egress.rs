//! Rover egress planning on a synthetic 2048 x 2048 DEM at 0.5 m cells (1 km square): rolling
//! terrain (plane waves of 15 to 300 m wavelength, slopes up to about 10 degrees), 60 craters
//! with walls too steep to drive, 4000 rocks of 0.15 to 0.6 m and a few nodata patches. A
//! 500 m egress from the centre with the default rover and 16 headings, on a warm [`Planner`]
//! (search memory reused, as the site selector calls it) and from scratch, and with weighted
//! A* (w = 1.05). Also on the same terrain with twice and three times the relief (slopes to
//! about 20 and 30 degrees): there many paths cost nearly the same and exact A* expands
//! millions of states, where weighted A* does not.
//!
//! `cargo bench -p pinpoint-core --bench egress -- --quick`
//!
//! Target (issue 6): a 500 m egress check on 2048² at 0.5 m with 16 headings <= 500 ms, one
//! core, release.

// Setup failures of a benchmark are bugs to see at once.
#![allow(clippy::panic)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pinpoint_core::planning::{EgressRequest, Planner, RoverModel, plan_egress};
use pinpoint_core::terrain::GridGeometry;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Side of the benchmark DEM, cells.
pub const SIDE: usize = 2048;
/// Its cell size, m.
pub const CELL_M: f64 = 0.5;

/// The benchmark DEM: elevations (row-major, row 0 north, NaN in the nodata patches) and its
/// grid (centred on the map origin). Deterministic for a seed; the start cell
/// (`SIDE / 2`, `SIDE / 2`) is kept clear of craters, rocks and holes. `relief` scales the
/// rolling terrain (1: slopes up to about 10 degrees, below the rover's cost-free half
/// limits almost everywhere; 2: up to about 20, where the terrain factor and the limits bite).
pub fn rolling_dem(seed: u64, relief: f64) -> (Vec<f32>, GridGeometry) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let geometry =
        GridGeometry::centred(0.0, 0.0, CELL_M, SIDE, SIDE).unwrap_or_else(|e| panic!("{e}"));
    let half = SIDE as f64 * CELL_M / 2.0;
    // Plane waves: (amplitude m, wavenumber rad/m, direction, phase); the steepest slope of
    // each is amplitude * wavenumber (0.06, 0.05, 0.03, 0.02 and 0.01: about 10 degrees at most
    // together, for relief 1).
    let waves: Vec<(f64, f64, (f64, f64), f64)> = [
        (3.0, 300.0),
        (0.8, 100.0),
        (0.25, 50.0),
        (0.1, 30.0),
        (0.025, 15.0),
    ]
    .iter()
    .flat_map(|&(a, wavelength)| {
        let k = std::f64::consts::TAU / wavelength;
        (0..2)
            .map(|_| {
                let dir = rng.random_range(0.0..std::f64::consts::TAU);
                (
                    relief * a / 2.0,
                    k,
                    dir.sin_cos(),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect::<Vec<_>>()
    })
    .collect();
    let clear_of_start = |rng: &mut ChaCha8Rng, keep_m: f64| loop {
        let (x, y) = (rng.random_range(-half..half), rng.random_range(-half..half));
        if x.hypot(y) > keep_m {
            return (x, y);
        }
    };
    // Craters: (east, north, radius m); a parabolic bowl 0.2 diameters deep with a rim.
    let craters: Vec<(f64, f64, f64)> = (0..60)
        .map(|_| {
            let r = rng.random_range(5.0..40.0);
            let (x, y) = clear_of_start(&mut rng, r * 1.5 + 20.0);
            (x, y, r)
        })
        .collect();
    // Rocks: (east, north, height m, radius m), Gaussian bumps.
    let rocks: Vec<(f64, f64, f64, f64)> = (0..4000)
        .map(|_| {
            let (x, y) = clear_of_start(&mut rng, 5.0);
            (
                x,
                y,
                rng.random_range(0.15..0.6),
                rng.random_range(0.3..1.0),
            )
        })
        .collect();
    // Nodata patches: (east, north, radius m).
    let holes: Vec<(f64, f64, f64)> = (0..8)
        .map(|_| {
            let (x, y) = clear_of_start(&mut rng, 60.0);
            (x, y, rng.random_range(5.0..20.0))
        })
        .collect();
    let mut z = vec![0.0f32; SIDE * SIDE];
    for (row, line) in z.chunks_mut(SIDE).enumerate() {
        for (col, v) in line.iter_mut().enumerate() {
            let (x, y) = geometry.cell_centre(row, col);
            let mut h = 0.0;
            for &(a, k, (s, c), phase) in &waves {
                h += a * (k * (x * c + y * s) + phase).sin();
            }
            *v = h as f32;
        }
    }
    let cell_range = |centre: f64, reach: f64, origin: f64, sign: f64| {
        let a = ((sign * (centre - origin) - reach) / CELL_M)
            .floor()
            .max(0.0) as usize;
        let b = ((sign * (centre - origin) + reach) / CELL_M)
            .ceil()
            .max(0.0) as usize;
        a.min(SIDE)..b.min(SIDE)
    };
    let mut stamp = |x: f64, y: f64, reach: f64, f: &dyn Fn(f64) -> Option<f64>| {
        for row in cell_range(y, reach, geometry.origin_north_m, -1.0) {
            for col in cell_range(x, reach, geometry.origin_east_m, 1.0) {
                let (e, n) = geometry.cell_centre(row, col);
                if let Some(v) = z.get_mut(row * SIDE + col) {
                    *v = match f((e - x).hypot(n - y)) {
                        Some(dz) => *v + dz as f32,
                        None => f32::NAN,
                    };
                }
            }
        }
    };
    for &(x, y, r) in &craters {
        let depth = 0.4 * r;
        stamp(x, y, 2.0 * r, &|d| {
            Some(if d < r {
                depth * ((d / r).powi(2) - 1.0) + 0.1 * r
            } else {
                0.1 * r * (-(d - r) / (0.3 * r)).exp()
            })
        });
    }
    for &(x, y, h, radius) in &rocks {
        stamp(x, y, 3.0 * radius, &|d| {
            Some(h * (-(d / radius).powi(2)).exp())
        });
    }
    for &(x, y, r) in &holes {
        stamp(x, y, r, &|d| if d < r { None } else { Some(0.0) });
    }
    (z, geometry)
}

fn egress(c: &mut Criterion) {
    let rover = RoverModel::default();
    let start = (SIDE / 2, SIDE / 2);
    let request = EgressRequest::default();
    let mut group = c.benchmark_group("egress");
    group.sample_size(10);
    let cases = [
        ("2048_500m", 1.0),
        ("2048_500m_steep", 2.0),
        ("2048_500m_rough", 3.0),
    ];
    for (name, relief) in cases {
        let (z, geometry) = rolling_dem(1, relief);
        let mut planner = Planner::new(&z, &geometry, &rover).unwrap_or_else(|e| panic!("{e}"));
        let plan = planner
            .plan(start, &request)
            .unwrap_or_else(|e| panic!("{e}"));
        eprintln!(
            "{name}: feasible {}, length {:.1} m, cost {:.1}, {} waypoints, {} states expanded",
            plan.feasible,
            plan.length_m,
            plan.cost,
            plan.waypoints_m.len(),
            plan.expanded_states
        );
        group.bench_function(format!("{name}_warm_planner"), |b| {
            b.iter(|| black_box(planner.plan(black_box(start), &request)))
        });
        if relief == 1.0 {
            group.bench_function(format!("{name}_cold"), |b| {
                b.iter(|| {
                    black_box(plan_egress(
                        &z,
                        &geometry,
                        &rover,
                        black_box(start),
                        &request,
                    ))
                })
            });
        }
        // Weighted A* (w = 1.05): at most 5 % above the cheapest path.
        planner
            .set_heuristic_weight(1.05)
            .unwrap_or_else(|e| panic!("{e}"));
        let plan = planner
            .plan(start, &request)
            .unwrap_or_else(|e| panic!("{e}"));
        eprintln!(
            "{name} w 1.05: feasible {}, length {:.1} m, cost {:.1}, {} states expanded",
            plan.feasible, plan.length_m, plan.cost, plan.expanded_states
        );
        group.bench_function(format!("{name}_w1.05"), |b| {
            b.iter(|| black_box(planner.plan(black_box(start), &request)))
        });
    }
    group.finish();
}

criterion_group!(benches, egress);
criterion_main!(benches);
