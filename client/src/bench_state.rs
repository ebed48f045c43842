//! `pinpoint bench state`: the state estimator on seeded simulated descents, against the
//! simulator's ground truth.
//!
//! Each run flies the `demo` scenario (500 m to a 30 m hover in 60 s) with the default sensor
//! noise and a different seed, drops every star tracker fix in a 30 s outage window, and feeds
//! the frames in time order to a [`StateEstimator`] (the pipeline's stage, in process). At every
//! IMU sample after `SETTLE_S` the estimate is compared with the truth:
//!
//! - velocity: map-frame error per axis, RMS over samples and runs; the worst axis is
//!   `velocity_err_mps_1sigma`;
//! - altitude: at each altimeter frame, the estimate against the true height along gravity above
//!   the point the beam hits (what an altimeter without a DEM measures); RMS in metres and in
//!   per cent of the height, and `altitude_ok` when the RMS of `error / max(0.1 m, 0.5 % h)` is
//!   at most 1;
//! - attitude: the body-frame rotation vector `log(q_est^-1 q_true)` per axis, RMS outside the
//!   outage (`attitude_err_deg_1sigma`, worst axis) and inside it; `outage_within_3sigma` when
//!   at least 99 % of the outage samples are inside the filter's own 3-sigma ellipsoid (NEES
//!   at most the chi-square(3) quantile of 99.73 %); the fraction inside the per-axis 3-sigma
//!   is reported too, and each run's fraction. One run's outage error is a single correlated
//!   random walk, so a run is either wholly inside or outside for seconds at a time: the
//!   pooled fraction needs tens of runs (the default is 40) before it says anything;
//! - NEES of the attitude inside the outage, time-averaged per run then averaged over runs:
//!   `nees_attitude_outage_ok` with the same bounds as below;
//! - NEES of the attitude (3 dof), time-averaged per run then averaged over runs: `nees_ok`
//!   when inside the two-sided 99 % interval of chi-square(3 N) / N for N runs.
//!
//! Costs: `estimator_ns_per_frame` (every frame through the stage), and
//! `attitude_ns_per_imu_step`: the attitude filter alone replaying the IMU, star and sun
//! events of the runs (what `scripts/compare_state_peer.py` gives the peer filter), per IMU
//! sample. With `log_dir`, each run's events, truth and our attitude are written there in the
//! format that script reads.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use nalgebra::{UnitQuaternion, Vector3};
use pinpoint_core::frame::{Frame, Payload};
use pinpoint_core::state::attitude::AttitudeFilter;
use pinpoint_core::state::doppler::chi_square_quantile;
use pinpoint_core::state::{EstimatorConfig, StateEstimator};
use pinpoint_sim::{DemoConfig, DemoSim};

/// Errors are measured from this mission time on, s (filters converge first).
pub const SETTLE_S: f64 = 5.0;
/// The star tracker outage, s of mission time.
pub const OUTAGE_S: (f64, f64) = (25.0, 55.0);
const STEP_NS: u64 = 5_000_000;

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchStateError {
    #[error("cannot build the estimator: {0}")]
    Estimator(String),
    #[error("the demo scenario has no {0}")]
    MissingSensor(&'static str),
    #[error("cannot write the logs in {path}: {source}")]
    Log {
        path: String,
        source: std::io::Error,
    },
}

/// Sums of squares per axis.
#[derive(Debug, Default, Clone, Copy)]
struct Rms3 {
    sum: Vector3<f64>,
    n: usize,
}

impl Rms3 {
    fn add(&mut self, e: &Vector3<f64>) {
        self.sum += e.component_mul(e);
        self.n += 1;
    }
    fn axes(&self) -> Vector3<f64> {
        if self.n == 0 {
            Vector3::repeat(f64::NAN)
        } else {
            (self.sum / self.n as f64).map(f64::sqrt)
        }
    }
    fn worst(&self) -> f64 {
        self.axes().max()
    }
}

/// One run's events for the peer comparison.
#[derive(Debug, Default)]
struct RunLog {
    imu: Vec<(f64, Vector3<f64>, Vector3<f64>)>,
    star: Vec<(f64, UnitQuaternion<f64>, f64)>,
    sun: Vec<(f64, Vector3<f64>)>,
    truth: Vec<(f64, UnitQuaternion<f64>)>,
}

fn in_outage(t_s: f64) -> bool {
    (OUTAGE_S.0..OUTAGE_S.1).contains(&t_s)
}

fn attitude_error(estimate: &UnitQuaternion<f64>, truth: &UnitQuaternion<f64>) -> Vector3<f64> {
    (estimate.inverse() * truth).scaled_axis()
}

/// The bench: `runs` seeded descents from `seed` on.
pub fn state(
    seed: u64,
    runs: usize,
    log_dir: Option<&Path>,
) -> Result<serde_json::Value, BenchStateError> {
    let runs = runs.max(1);
    let mut velocity = Rms3::default();
    let mut attitude_out = Rms3::default();
    let mut attitude_in = Rms3::default();
    let (mut alt_sq, mut alt_pct_sq, mut alt_norm_sq, mut alt_n) = (0.0, 0.0, 0.0, 0usize);
    let (mut outage_inside, mut outage_inside_axes, mut outage_n) = (0usize, 0usize, 0usize);
    // The 3-sigma ellipsoid of a 3-D error: chi-square(3) at the 3-sigma probability.
    let chi2_3sigma = chi_square_quantile(0.9973, 3).unwrap_or(14.16);
    let mut nees_run_means = Vec::with_capacity(runs);
    let mut outage_nees_run_means = Vec::with_capacity(runs);
    let mut outage_fraction_per_run = Vec::with_capacity(runs);
    let (mut estimator_ns, mut frames) = (0u128, 0u64);
    let mut logs = Vec::with_capacity(runs);
    let mut duration_s = 0.0;

    for run in 0..runs {
        let mut config = DemoConfig {
            seed: seed + run as u64,
            ..DemoConfig::default()
        };
        // The camera and the flash LIDAR do not feed the state; they only cost time here.
        config.sensors.camera = None;
        config.sensors.lidar = None;
        let end_ns = config
            .descent
            .waypoints
            .last()
            .map_or(60_000_000_000, |w| (w.t_s * 1e9) as u64);
        duration_s = end_ns as f64 * 1e-9;
        let mut sim = DemoSim::new(config);
        let specs = sim.sensor_specs();
        let mut estimator = StateEstimator::new(EstimatorConfig::default(), specs)
            .map_err(|e| BenchStateError::Estimator(e.to_string()))?;
        let mut log = RunLog::default();
        let (mut nees_sum, mut nees_n) = (0.0, 0usize);
        let (mut outage_nees_sum, mut run_outage_inside, mut run_outage_n) = (0.0, 0usize, 0usize);
        let mut t_ns = 0;
        while t_ns < end_ns {
            t_ns += STEP_NS;
            for frame in sim.frames_until(t_ns) {
                let t_s = frame.header.t_ns as f64 * 1e-9;
                if matches!(frame.payload, Payload::StarTracker(_)) && in_outage(t_s) {
                    continue;
                }
                record(&mut log, &frame);
                let t0 = Instant::now();
                estimator.process(&frame);
                estimator_ns += t0.elapsed().as_nanos();
                frames += 1;
                let truth = sim.truth(frame.header.t_ns);
                if matches!(frame.payload, Payload::Imu(_)) {
                    log.truth.push((t_s, truth.attitude));
                }
                if t_s < SETTLE_S {
                    continue;
                }
                match &frame.payload {
                    Payload::Imu(_) => {
                        let filter = estimator.attitude_filter();
                        if let (Some(q), Some(sigma3)) =
                            (filter.attitude(), filter.attitude_3sigma_rad())
                        {
                            let e = attitude_error(&q, &truth.attitude);
                            if in_outage(t_s) {
                                attitude_in.add(&e);
                                outage_n += 1;
                                if e.iter().zip(sigma3.iter()).all(|(e, s)| e.abs() <= *s) {
                                    outage_inside_axes += 1;
                                }
                                if let Some(nees) = filter.nees_attitude(&truth.attitude) {
                                    outage_nees_sum += nees;
                                    run_outage_n += 1;
                                    if nees <= chi2_3sigma {
                                        outage_inside += 1;
                                        run_outage_inside += 1;
                                    }
                                }
                            } else {
                                attitude_out.add(&e);
                            }
                            if let Some(nees) = filter.nees_attitude(&truth.attitude) {
                                nees_sum += nees;
                                nees_n += 1;
                            }
                        }
                        if let Some(v) = estimator.nav_filter().velocity_map_m_s() {
                            velocity.add(&(v - truth.velocity_map_m_s));
                        }
                    }
                    Payload::Altimeter(_) => {
                        if let (Ok(h), Some(truth_h)) = (
                            estimator.state().altitude_agl_m,
                            sim.config()
                                .sensors
                                .altimeter
                                .as_ref()
                                .and_then(|a| a.true_height_m(sim.terrain(), &truth)),
                        ) {
                            let e = h.value - truth_h;
                            alt_sq += e * e;
                            alt_pct_sq += (100.0 * e / truth_h).powi(2);
                            alt_norm_sq += (e / (0.005 * truth_h).max(0.1)).powi(2);
                            alt_n += 1;
                        }
                    }
                    _ => {}
                }
            }
        }
        if nees_n > 0 {
            nees_run_means.push(nees_sum / nees_n as f64);
        }
        if run_outage_n > 0 {
            outage_nees_run_means.push(outage_nees_sum / run_outage_n as f64);
            outage_fraction_per_run.push(run_outage_inside as f64 / run_outage_n as f64);
        }
        logs.push((sim.config().clone(), log));
    }

    let (attitude_ns_per_imu_step, ours) = replay_attitude(&logs);
    if let Some(dir) = log_dir {
        write_logs(dir, &logs, &ours)?;
    }
    let n = nees_run_means.len().max(1) as f64;
    let nees_mean = nees_run_means.iter().sum::<f64>() / n;
    let dof = 3 * nees_run_means.len().max(1);
    let nees_bounds = [
        chi_square_quantile(0.005, dof).unwrap_or(f64::NAN) / n,
        chi_square_quantile(0.995, dof).unwrap_or(f64::NAN) / n,
    ];
    let outage_n_runs = outage_nees_run_means.len().max(1) as f64;
    let outage_nees_mean = outage_nees_run_means.iter().sum::<f64>() / outage_n_runs;
    let outage_dof = 3 * outage_nees_run_means.len().max(1);
    let outage_nees_bounds = [
        chi_square_quantile(0.005, outage_dof).unwrap_or(f64::NAN) / outage_n_runs,
        chi_square_quantile(0.995, outage_dof).unwrap_or(f64::NAN) / outage_n_runs,
    ];
    let rms = |sum: f64, n: usize| {
        if n == 0 {
            f64::NAN
        } else {
            (sum / n as f64).sqrt()
        }
    };
    let fraction = |inside: usize| {
        if outage_n == 0 {
            f64::NAN
        } else {
            inside as f64 / outage_n as f64
        }
    };
    let outage_fraction = fraction(outage_inside);
    let velocity_axes = velocity.axes();
    Ok(serde_json::json!({
        "bench": "state",
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
        "scenario": "demo",
        "seed": seed,
        "runs": runs,
        "duration_s": duration_s,
        "settle_s": SETTLE_S,
        "star_tracker_outage_s": [OUTAGE_S.0, OUTAGE_S.1],
        "velocity_err_mps_1sigma": velocity.worst(),
        "velocity_err_mps_1sigma_axes": [velocity_axes.x, velocity_axes.y, velocity_axes.z],
        "altitude_err_m_1sigma": rms(alt_sq, alt_n),
        "altitude_err_pct_1sigma": rms(alt_pct_sq, alt_n),
        "altitude_ok": rms(alt_norm_sq, alt_n) <= 1.0,
        "attitude_err_deg_1sigma": attitude_out.worst().to_degrees(),
        "attitude_err_outage_deg_1sigma": attitude_in.worst().to_degrees(),
        "outage_within_3sigma": outage_fraction >= 0.99,
        "outage_within_3sigma_fraction": outage_fraction,
        "outage_within_3sigma_per_axis_fraction": fraction(outage_inside_axes),
        "outage_within_3sigma_fraction_per_run": outage_fraction_per_run,
        "nees_attitude_outage_mean_per_run": outage_nees_run_means,
        "nees_attitude_outage_mean": outage_nees_mean,
        "nees_attitude_outage_ok": outage_nees_mean >= outage_nees_bounds[0]
            && outage_nees_mean <= outage_nees_bounds[1],
        "nees_attitude_mean": nees_mean,
        "nees_attitude_bounds_99": nees_bounds,
        "nees_ok": nees_mean >= nees_bounds[0] && nees_mean <= nees_bounds[1],
        "estimator_ns_per_frame": estimator_ns as f64 / frames.max(1) as f64,
        "attitude_ns_per_imu_step": attitude_ns_per_imu_step,
        "targets": {
            "velocity_err_mps_1sigma": 0.05,
            "altitude": "max(0.1 m, 0.5 %)",
            "attitude_err_deg_1sigma": 0.02,
        },
    }))
}

fn record(log: &mut RunLog, frame: &Frame) {
    let t = frame.header.t_ns as f64 * 1e-9;
    match &frame.payload {
        Payload::Imu(s) => log
            .imu
            .push((t, s.angular_rate_body_rad_s, s.specific_force_body_m_s2)),
        Payload::StarTracker(f) => log.star.push((t, f.attitude, f.sigma_rad)),
        Payload::SunSensor(s) => log.sun.push((t, s.sun_direction_body.into_inner())),
        _ => {}
    }
}

/// Our attitude after each IMU sample of a replay.
type AttitudeTrack = Vec<(UnitQuaternion<f64>, Vector3<f64>)>;

/// Replays each run's IMU, star and sun events through the attitude filter alone, in time
/// order; returns the cost per IMU sample (ns) and each run's track (at every IMU sample, the
/// estimate and its 1-sigma per axis, or the identity and NaN before the first fix).
fn replay_attitude(logs: &[(DemoConfig, RunLog)]) -> (f64, Vec<AttitudeTrack>) {
    let config = EstimatorConfig::default();
    let mut tracks = Vec::with_capacity(logs.len());
    let (mut ns, mut steps) = (0u128, 0usize);
    for (_, log) in logs {
        let Ok(mut filter) = AttitudeFilter::new(config.attitude.clone()) else {
            return (f64::NAN, tracks);
        };
        let mut track = Vec::with_capacity(log.imu.len());
        let (mut star, mut sun) = (log.star.iter().peekable(), log.sun.iter().peekable());
        let mut previous: Option<(f64, Vector3<f64>)> = None;
        let t0 = Instant::now();
        for (t, rate, _) in &log.imu {
            // As the pipeline does: the IMU sample first, then the fixes of the same instant.
            if let Some((t_prev, r_prev)) = previous
                && filter.is_initialised()
            {
                let _ = filter.propagate(&(0.5 * (r_prev + rate)), t - t_prev);
            }
            previous = Some((*t, *rate));
            while let Some((_, q, sigma)) = star.next_if(|(ts, _, _)| ts <= t) {
                let _ = filter.update_star_tracker(q, *sigma);
            }
            while let Some((_, s)) = sun.next_if(|(ts, _)| ts <= t) {
                let _ = filter.update_vector(
                    &nalgebra::UnitVector3::new_normalize(*s),
                    &config.sun_direction_map,
                    config.sun_sensor_sigma_rad,
                );
            }
            track.push(match (filter.attitude(), filter.attitude_3sigma_rad()) {
                (Some(q), Some(s3)) => (q, s3 / 3.0),
                _ => (UnitQuaternion::identity(), Vector3::repeat(f64::NAN)),
            });
        }
        ns += t0.elapsed().as_nanos();
        steps += log.imu.len();
        tracks.push(track);
    }
    (ns as f64 / steps.max(1) as f64, tracks)
}

/// Writes `DIR/run_NNN/{meta.json, imu.csv, star.csv, sun.csv, truth.csv, pinpoint.csv}`.
fn write_logs(
    dir: &Path,
    logs: &[(DemoConfig, RunLog)],
    tracks: &[AttitudeTrack],
) -> Result<(), BenchStateError> {
    let config = EstimatorConfig::default();
    for (k, ((demo, log), track)) in logs.iter().zip(tracks).enumerate() {
        let run = dir.join(format!("run_{k:03}"));
        let err = |source: std::io::Error| BenchStateError::Log {
            path: run.display().to_string(),
            source,
        };
        std::fs::create_dir_all(&run).map_err(err)?;
        let imu = demo
            .sensors
            .imu
            .as_ref()
            .ok_or(BenchStateError::MissingSensor("IMU"))?;
        let star = demo
            .sensors
            .star_tracker
            .as_ref()
            .ok_or(BenchStateError::MissingSensor("star tracker"))?;
        let s = config.sun_direction_map;
        let meta = serde_json::json!({
            "seed": demo.seed,
            "imu_period_s": imu.period_ns as f64 * 1e-9,
            "gyro_sigma_rad_s": imu.gyro_sigma_rad_s,
            "gyro_turn_on_bias_rad_s": imu.gyro_turn_on_bias_rad_s,
            "gyro_bias_instability_rad_s": imu.gyro_bias_instability_rad_s,
            "gyro_bias_tau_s": imu.gyro_bias_tau_s,
            "star_sigma_rad": star.sigma_rad,
            "sun_sigma_rad": config.sun_sensor_sigma_rad,
            "sun_direction_map": [s.x, s.y, s.z],
            "outage_s": [OUTAGE_S.0, OUTAGE_S.1],
            "settle_s": SETTLE_S,
        });
        let write = |name: &str, text: String| {
            std::fs::File::create(run.join(name))
                .and_then(|mut f| f.write_all(text.as_bytes()))
                .map_err(err)
        };
        write("meta.json", meta.to_string())?;
        let q = |q: &UnitQuaternion<f64>| format!("{},{},{},{}", q.w, q.i, q.j, q.k);
        let v = |v: &Vector3<f64>| format!("{},{},{}", v.x, v.y, v.z);
        let mut text = String::from("t_s,wx,wy,wz,fx,fy,fz\n");
        for (t, w, f) in &log.imu {
            text.push_str(&format!("{t},{},{}\n", v(w), v(f)));
        }
        write("imu.csv", text)?;
        let mut text = String::from("t_s,qw,qx,qy,qz,sigma_rad\n");
        for (t, a, sigma) in &log.star {
            text.push_str(&format!("{t},{},{sigma}\n", q(a)));
        }
        write("star.csv", text)?;
        let mut text = String::from("t_s,sx,sy,sz\n");
        for (t, s) in &log.sun {
            text.push_str(&format!("{t},{}\n", v(s)));
        }
        write("sun.csv", text)?;
        let mut text = String::from("t_s,qw,qx,qy,qz\n");
        for (t, a) in &log.truth {
            text.push_str(&format!("{t},{}\n", q(a)));
        }
        write("truth.csv", text)?;
        let mut text = String::from("t_s,qw,qx,qy,qz,sx,sy,sz\n");
        for ((t, _, _), (a, sigma)) in log.imu.iter().zip(track) {
            text.push_str(&format!("{t},{},{}\n", q(a), v(sigma)));
        }
        write("pinpoint.csv", text)?;
    }
    Ok(())
}
