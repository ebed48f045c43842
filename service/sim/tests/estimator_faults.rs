//! The state estimator stage against faulty sensors, on simulated descents with ground truth:
//! a biased or stuck Doppler beam, NaN gyro samples, a tilted accelerometer while static, and a
//! seeded fuzz of corrupted frame sequences.
//!
//! These drive `pinpoint_core::state::StateEstimator` in process with the simulator's frames,
//! damaged on the way in, and check the estimate against the truth and the health it reports.

#![allow(clippy::panic, clippy::indexing_slicing, clippy::unwrap_used)]

use nalgebra::{DMatrix, Rotation3, UnitQuaternion, Vector3};
use pinpoint_core::frame::{Frame, Payload};
use pinpoint_core::state::{HealthStatus, LanderState, StateEstimator};
use pinpoint_sim::{DemoConfig, DemoSim};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const STEP_NS: u64 = 5_000_000;
const C_M_S: f64 = 299_792_458.0;

fn config_without_imaging(seed: u64) -> DemoConfig {
    let mut config = DemoConfig {
        seed,
        ..DemoConfig::default()
    };
    // The camera and the flash LIDAR do not feed the state; they only cost time here.
    config.sensors.camera = None;
    config.sensors.lidar = None;
    config
}

fn estimator_for(sim: &DemoSim) -> StateEstimator {
    let specs = sim.sensor_specs();
    StateEstimator::new(Default::default(), specs).unwrap_or_else(|e| panic!("{e}"))
}

/// Flies `sim` to `end_s`, passing each frame through `damage` (which may drop it) first, and
/// calls `after` with the estimator after each frame.
fn fly(
    sim: &mut DemoSim,
    estimator: &mut StateEstimator,
    end_s: f64,
    mut damage: impl FnMut(&mut Frame) -> bool,
    mut after: impl FnMut(&StateEstimator, &Frame),
) {
    let end_ns = (end_s * 1e9) as u64;
    let mut t_ns = 0;
    while t_ns < end_ns {
        t_ns += STEP_NS;
        for mut frame in sim.frames_until(t_ns) {
            if damage(&mut frame) {
                estimator.process(&frame);
                after(estimator, &frame);
            }
        }
    }
}

fn health<'a>(state: &'a LanderState, id: &str) -> (&'a HealthStatus, &'a str) {
    let h = state
        .sensors
        .iter()
        .find(|h| h.sensor_id.as_str() == id)
        .unwrap_or_else(|| panic!("no health for {id}"));
    (&h.status, h.reason.as_str())
}

fn velocity_error(estimator: &StateEstimator, sim: &DemoSim) -> f64 {
    let state = estimator.state();
    let v = state
        .velocity_map_m_s
        .unwrap_or_else(|u| panic!("velocity unavailable: {}", u.reason))
        .value;
    (v - sim.truth(state.t_ns).velocity_map_m_s).amax()
}

/// Doppler shift of a radial velocity, Hz (two-way, v << c).
fn shift_hz(radial_m_s: f64, carrier_hz: f64) -> f64 {
    2.0 * radial_m_s * carrier_hz / C_M_S
}

#[test]
fn a_biased_beam_is_detected_and_excluded() {
    let mut sim = DemoSim::new(config_without_imaging(3));
    let mut estimator = estimator_for(&sim);
    let (mut excluded, mut epochs) = (0usize, 0usize);
    fly(
        &mut sim,
        &mut estimator,
        40.0,
        |frame| {
            if let Payload::Doppler(epoch) = &mut frame.payload
                && frame.header.t_ns >= 15_000_000_000
            {
                // 0.5 m/s of radial bias on beam 0: 10x the velocity target.
                let beam = &mut epoch.beams[0];
                beam.doppler_shift_hz += shift_hz(0.5, beam.carrier_hz);
            }
            true
        },
        |est, frame| {
            if matches!(frame.payload, Payload::Doppler(_)) && frame.header.t_ns >= 15_000_000_000 {
                epochs += 1;
                let state = est.state();
                let (status, reason) = health(&state, "doppler0");
                if *status == HealthStatus::Degraded && reason.contains("beam 0 excluded") {
                    excluded += 1;
                }
            }
        },
    );
    assert!(epochs > 400, "{epochs} Doppler epochs");
    assert!(
        excluded as f64 >= 0.99 * epochs as f64,
        "beam 0 excluded in {excluded} of {epochs} epochs"
    );
    let err = velocity_error(&estimator, &sim);
    assert!(err < 0.05, "velocity error {err} m/s with the biased beam");
}

#[test]
fn a_stuck_beam_is_detected_and_excluded() {
    let mut sim = DemoSim::new(config_without_imaging(4));
    let mut estimator = estimator_for(&sim);
    let mut stuck: Option<f64> = None;
    let mut excluded_at_end = false;
    fly(
        &mut sim,
        &mut estimator,
        45.0,
        |frame| {
            if let Payload::Doppler(epoch) = &mut frame.payload
                && frame.header.t_ns >= 10_000_000_000
            {
                let beam = &mut epoch.beams[1];
                beam.doppler_shift_hz = *stuck.get_or_insert(beam.doppler_shift_hz);
            }
            true
        },
        |est, frame| {
            if matches!(frame.payload, Payload::Doppler(_)) {
                let state = est.state();
                let (status, reason) = health(&state, "doppler0");
                excluded_at_end =
                    *status == HealthStatus::Degraded && reason.contains("beam 1 excluded");
            }
        },
    );
    assert!(
        excluded_at_end,
        "the stuck beam 1 is not excluded at the end"
    );
    let err = velocity_error(&estimator, &sim);
    assert!(err < 0.05, "velocity error {err} m/s with the stuck beam");
}

#[test]
fn nan_gyro_samples_are_rejected_and_the_filter_rides_on() {
    let mut sim = DemoSim::new(config_without_imaging(5));
    let mut estimator = estimator_for(&sim);
    let (mut bad, mut seen_failed, mut imu_count) = (0usize, 0usize, 0usize);
    fly(
        &mut sim,
        &mut estimator,
        30.0,
        |frame| {
            if let Payload::Imu(s) = &mut frame.payload {
                imu_count += 1;
                if frame.header.t_ns >= 10_000_000_000 && imu_count.is_multiple_of(50) {
                    s.angular_rate_body_rad_s.y = f64::NAN;
                    bad += 1;
                }
            }
            true
        },
        |est, frame| {
            if let Payload::Imu(s) = &frame.payload
                && s.angular_rate_body_rad_s.y.is_nan()
            {
                let state = est.state();
                let (status, reason) = health(&state, "imu0");
                if *status == HealthStatus::Failed && reason.contains("non-finite") {
                    seen_failed += 1;
                }
            }
        },
    );
    assert!(bad > 50);
    assert_eq!(seen_failed, bad, "every NaN sample is reported");
    let state = estimator.state();
    let q = state
        .attitude
        .as_ref()
        .unwrap_or_else(|u| panic!("{}", u.reason));
    let err = (q.attitude.inverse() * sim.truth(state.t_ns).attitude)
        .angle()
        .to_degrees();
    assert!(
        err < 0.02,
        "attitude error {err} deg after NaN gyro samples"
    );
    assert_eq!(*health(&state, "imu0").0, HealthStatus::Ok);
}

#[test]
fn the_static_accelerometer_cross_check_passes_then_flags_a_tilted_accelerometer() {
    let mut config = config_without_imaging(6);
    // A steady hover: no attitude wobble, no yaw rate.
    config.descent.roll_amplitude_rad = 0.0;
    config.descent.pitch_amplitude_rad = 0.0;
    config.descent.yaw_rate_rad_s = 0.0;
    let mut sim = DemoSim::new(config);
    let mut estimator = estimator_for(&sim);
    let (mut checked_before_hover, mut checked_in_hover) = (false, false);
    fly(
        &mut sim,
        &mut estimator,
        68.0,
        |_| true,
        |est, frame| {
            if !matches!(frame.payload, Payload::Imu(_)) {
                return;
            }
            let t_s = frame.header.t_ns as f64 * 1e-9;
            let source = est.state().gravity_direction_body.map(|g| g.source);
            let checked = source == Ok("gravity_model_accel_checked");
            if t_s < 55.0 {
                checked_before_hover |= checked;
            } else if t_s > 62.0 {
                checked_in_hover |= checked;
            }
        },
    );
    assert!(
        !checked_before_hover,
        "the check ran while the lander was decelerating"
    );
    assert!(checked_in_hover, "the check never passed in the hover");
    let state = estimator.state();
    assert_eq!(*health(&state, "imu0").0, HealthStatus::Ok);

    // The accelerometer now reads 1 degree off (a shifted mounting): flagged while static.
    let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), 1.0_f64.to_radians());
    let mut flagged = None;
    fly(
        &mut sim,
        &mut estimator,
        71.0,
        |frame| {
            if let Payload::Imu(s) = &mut frame.payload {
                s.specific_force_body_m_s2 = tilt * s.specific_force_body_m_s2;
            }
            true
        },
        |est, frame| {
            if matches!(frame.payload, Payload::Imu(_)) {
                let state = est.state();
                let (status, reason) = health(&state, "imu0");
                if *status == HealthStatus::Degraded {
                    flagged = Some(reason.to_owned());
                }
            }
        },
    );
    let reason = flagged.unwrap_or_else(|| panic!("a 1 deg accelerometer tilt is not flagged"));
    assert!(
        reason.contains("static accelerometer cross-check failed"),
        "{reason}"
    );
}

/// Is the symmetric matrix finite and positive definite?
fn positive_definite(m: &DMatrix<f64>) -> bool {
    m.iter().all(|v| v.is_finite())
        && (m - m.transpose()).amax() <= 1e-9 * m.amax().max(1e-300)
        && m.clone().cholesky().is_some()
}

fn state_is_finite(state: &LanderState) -> Result<(), String> {
    let vectors = [
        ("position_map_m", &state.position_map_m),
        ("velocity_map_m_s", &state.velocity_map_m_s),
        ("velocity_body_m_s", &state.velocity_body_m_s),
        ("angular_rate_body_rad_s", &state.angular_rate_body_rad_s),
        ("gravity_direction_map", &state.gravity_direction_map),
        ("gravity_direction_body", &state.gravity_direction_body),
    ];
    for (name, v) in vectors {
        if let Ok(v) = v {
            let cov_ok = v.covariance.is_none_or(|c| c.iter().all(|x| x.is_finite()));
            if !(v.value.iter().all(|x| x.is_finite()) && cov_ok) {
                return Err(format!("{name} is not finite: {v:?}"));
            }
        }
    }
    for (name, s) in [
        ("altitude_agl_m", &state.altitude_agl_m),
        ("time_to_contact_s", &state.time_to_contact_s),
    ] {
        if let Ok(s) = s
            && !(s.value.is_finite() && s.sigma.is_none_or(f64::is_finite))
        {
            return Err(format!("{name} is not finite: {s:?}"));
        }
    }
    if let Ok(a) = &state.attitude
        && !a.attitude.coords.iter().all(|x| x.is_finite())
    {
        return Err(format!("attitude is not finite: {a:?}"));
    }
    Ok(())
}

/// One random corruption of a frame, as a broken sensor or link could send it (past the
/// wire's checks, which would catch most of these: the stage must hold on its own).
fn corrupt(frame: &mut Frame, rng: &mut ChaCha8Rng) {
    let wild = |rng: &mut ChaCha8Rng| match rng.random_range(0..5) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => -1e12,
        3 => 0.0,
        _ => rng.random_range(-1e4..1e4),
    };
    match &mut frame.payload {
        Payload::Imu(s) => {
            let axis = rng.random_range(0..3);
            if rng.random_bool(0.5) {
                s.angular_rate_body_rad_s[axis] = wild(rng);
            } else {
                s.specific_force_body_m_s2[axis] = wild(rng);
            }
        }
        Payload::Doppler(epoch) => match rng.random_range(0..4) {
            0 => {
                let n = epoch.beams.len();
                epoch.beams[rng.random_range(0..n)].doppler_shift_hz = wild(rng);
            }
            1 => {
                // Beams that cannot span 3-D: all along one direction.
                let d = epoch.beams[0].direction_body;
                for b in &mut epoch.beams {
                    b.direction_body = d;
                }
            }
            2 => epoch.beams.truncate(rng.random_range(0..3)),
            _ => {
                for b in &mut epoch.beams {
                    b.carrier_hz = wild(rng);
                }
            }
        },
        Payload::Altimeter(a) => {
            a.time_of_flight_s = if rng.random_bool(0.5) {
                -a.time_of_flight_s
            } else {
                wild(rng)
            };
        }
        Payload::StarTracker(fix) => match rng.random_range(0..3) {
            0 => fix.sigma_rad = wild(rng),
            1 => {
                fix.attitude =
                    UnitQuaternion::from_euler_angles(rng.random(), rng.random(), rng.random())
            }
            _ => fix.sigma_rad = 1e-12,
        },
        Payload::SunSensor(s) => s.sun_direction_body = -s.sun_direction_body,
        Payload::NavFix(fix) => {
            let axis = rng.random_range(0..3);
            if rng.random_bool(0.5) {
                fix.position_map_m[axis] = wild(rng);
            } else {
                fix.sigma_m[axis] = wild(rng);
            }
        }
        Payload::Lidar(scan) => {
            scan.extrinsics.translation.vector = Vector3::repeat(wild(rng));
        }
        Payload::Camera(_) => {}
    }
    if rng.random_bool(0.05) {
        // Time going backwards.
        frame.header.t_ns = frame
            .header
            .t_ns
            .saturating_sub(rng.random_range(0..2_000_000_000));
    }
}

#[test]
fn a_seeded_fuzz_of_frame_sequences_never_breaks_the_filters() {
    for seed in 0..6u64 {
        let mut sim = DemoSim::new(config_without_imaging(100 + seed));
        let mut estimator = estimator_for(&sim);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut corrupted = 0usize;
        let mut failure = None;
        fly(
            &mut sim,
            &mut estimator,
            20.0,
            |frame| {
                if rng.random_bool(0.03) {
                    corrupt(frame, &mut rng);
                    corrupted += 1;
                }
                // Some frames are lost.
                !rng.random_bool(0.01)
            },
            |est, frame| {
                if failure.is_some() {
                    return;
                }
                let check = || -> Result<(), String> {
                    if let Some(p) = est.attitude_filter().covariance() {
                        let p = DMatrix::from_column_slice(6, 6, p.as_slice());
                        if !positive_definite(&p) {
                            return Err(format!("attitude covariance not PD: {p}"));
                        }
                    }
                    if let Some(p) = est.nav_filter().covariance() {
                        let p = DMatrix::from_column_slice(9, 9, p.as_slice());
                        if !positive_definite(&p) {
                            return Err(format!("navigation covariance not PD: {p}"));
                        }
                    }
                    state_is_finite(&est.state())
                };
                if let Err(e) = check() {
                    failure = Some(format!("seed {seed}, after {:?}: {e}", frame.header));
                }
            },
        );
        if let Some(f) = failure {
            panic!("{f}");
        }
        assert!(corrupted > 100, "seed {seed}: {corrupted} frames corrupted");
        // The filters still work: the attitude is initialised and finite.
        assert!(estimator.attitude_filter().attitude().is_some());
    }
}
