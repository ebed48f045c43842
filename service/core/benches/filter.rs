//! The state filters' per-sample cost: the attitude MEKF (IMU propagation, star tracker and
//! sun sensor updates) and the navigation EKF (propagation, Doppler, altimeter, nav fix).
//!
//! `cargo bench -p pinpoint-core --bench filter -- --warm-up-time 1 --measurement-time 3`
//!
//! Targets: one IMU propagation plus one star tracker update of the MEKF in at most 5 us.
//! Measurements are made consistent with the estimate so that every update is applied, not
//! gated (the gated path is cheaper).

// Setup failures of a benchmark are bugs to see at once.
#![allow(clippy::panic)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Matrix3, UnitQuaternion, UnitVector3, Vector3};
use pinpoint_core::state::attitude::{AttitudeFilter, AttitudeFilterConfig};
use pinpoint_core::state::nav::{NavFilter, NavFilterConfig};

const IMU_DT_S: f64 = 0.005;
const STAR_SIGMA_RAD: f64 = 5e-5;

fn mekf() -> AttitudeFilter {
    let mut f =
        AttitudeFilter::new(AttitudeFilterConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    let q = UnitQuaternion::from_euler_angles(0.05, -0.1, 0.7);
    f.initialise(&q, STAR_SIGMA_RAD)
        .unwrap_or_else(|e| panic!("{e}"));
    f
}

fn attitude(c: &mut Criterion) {
    let omega = Vector3::new(0.01, -0.02, 0.005);
    let tiny = UnitQuaternion::from_scaled_axis(Vector3::new(2e-5, -1e-5, 3e-5));
    let sun_map = UnitVector3::new_normalize(Vector3::new(0.86, 0.5, 0.14));

    let mut f = mekf();
    c.bench_function("mekf_propagate", |b| {
        b.iter(|| f.propagate(black_box(&omega), black_box(IMU_DT_S)))
    });

    let mut f = mekf();
    c.bench_function("mekf_propagate_star_update", |b| {
        b.iter(|| {
            let _ = f.propagate(black_box(&omega), black_box(IMU_DT_S));
            let fix = f.attitude().unwrap_or_default() * tiny;
            f.update_star_tracker(black_box(&fix), black_box(STAR_SIGMA_RAD))
        })
    });

    let mut f = mekf();
    c.bench_function("mekf_propagate_sun_update", |b| {
        b.iter(|| {
            let _ = f.propagate(black_box(&omega), black_box(IMU_DT_S));
            let q = f.attitude().unwrap_or_default() * tiny;
            let sighting = UnitVector3::new_unchecked(q.inverse_transform_vector(&sun_map));
            f.update_vector(black_box(&sighting), black_box(&sun_map), black_box(2e-4))
        })
    });
}

fn nav() -> (NavFilter, UnitQuaternion<f64>) {
    let mut f = NavFilter::new(NavFilterConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    let q = UnitQuaternion::from_euler_angles(0.05, -0.1, 0.7);
    let v_map = Vector3::new(2.0, -1.0, -10.0);
    f.update_velocity_body(
        &q.inverse_transform_vector(&v_map),
        &Matrix3::from_diagonal_element(4e-4),
        &q,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    f.update_position(&Vector3::new(0.0, 0.0, 1500.0), &Vector3::repeat(5.0))
        .unwrap_or_else(|e| panic!("{e}"));
    (f, q)
}

fn navigation(c: &mut Criterion) {
    let g = Vector3::new(0.0, 0.0, -1.62);
    let beam = UnitVector3::new_normalize(Vector3::new(0.35, 0.35, -0.866));

    let (mut f, q) = nav();
    let sf = q.inverse_transform_vector(&-g);
    c.bench_function("nav_propagate", |b| {
        b.iter(|| f.propagate(black_box(&sf), black_box(&q), black_box(&g), IMU_DT_S))
    });

    let (mut f, q) = nav();
    c.bench_function("nav_propagate_radial_update", |b| {
        b.iter(|| {
            let _ = f.propagate(black_box(&sf), black_box(&q), black_box(&g), IMU_DT_S);
            let v_body = q.inverse_transform_vector(&f.velocity_map_m_s().unwrap_or_default());
            let z = beam.dot(&v_body) + 1e-3;
            f.update_radial_velocity(black_box(&beam), black_box(z), 0.021, &q)
        })
    });

    let (mut f, q) = nav();
    let cov = Matrix3::from_diagonal_element(4e-4);
    c.bench_function("nav_propagate_velocity_update", |b| {
        b.iter(|| {
            let _ = f.propagate(black_box(&sf), black_box(&q), black_box(&g), IMU_DT_S);
            let v_body = q.inverse_transform_vector(&f.velocity_map_m_s().unwrap_or_default());
            f.update_velocity_body(black_box(&v_body), black_box(&cov), &q)
        })
    });

    let (mut f, q) = nav();
    c.bench_function("nav_propagate_height_update", |b| {
        b.iter(|| {
            let _ = f.propagate(black_box(&sf), black_box(&q), black_box(&g), IMU_DT_S);
            let h = f.height_above_ground_m(0.0).unwrap_or_default().0 + 0.01;
            f.update_height_above_ground(black_box(h), 0.05, 0.0)
        })
    });
}

criterion_group!(benches, attitude, navigation);
criterion_main!(benches);
