//! Optical flow in the state estimator on the demo descent (500 m to a 30 m hover in 60 s, the
//! 256 x 256 camera at 1 Hz), against the simulator's truth, and the health it reports when
//! the flow has nothing to give, when Doppler is gone and when it is switched off.
//!
//! What the flow measures: the camera's **mean** velocity over the 1 s pair (of its optical
//! centre, map frame), compared with the camera's displacement over the pair over 1 s (against
//! the velocity at the frame it lags by half the interval's acceleration: 7.5 % at 40 m and
//! 16 % at 31 m under the demo's braking). The time to contact is the project's definition at
//! the second frame: the camera's height above the ground below it over the descent rate at
//! the frame; the estimator carries the pair's mean rate to the frame with half the interval's
//! acceleration (without that it was off by −6 % at 46 m and −36 % at 30 m).
//!
//! Measured (seed 1): the flow velocity within 1.9 % of the truth mean while the camera moves
//! faster than 1.5 m/s (51 frames, mean 0.7 %), 2.5 % at 31 m and 1 m/s: the ground under the
//! final hover slopes by 5-8 degrees and is rough at the footprint's scale, and the local-plane
//! model is off by 2.3 % there even when given the exact height (the camera's over the terrain
//! straight below it); 0.009 m/s at most in the hover. The time to contact within 2.3 % (mean
//! 1.1 %, 19 frames) below 100 m while descending faster than 0.2 m/s at the frame (below
//! that 1 cm/s of error in the rate is more than 5 %). Doppler removed, the filter's velocity from the IMU
//! and the flow alone stays within 0.085 m/s of the truth (1.4 % of the speed above 1 m/s,
//! 0.022 m/s below, mean 0.027 m/s).
//!
//! The camera's frames are rendered once for the whole file (about 2 s) and replayed through
//! each test's estimator; the flash and stripe LIDARs are left out (they do not feed the
//! velocity).

#![allow(clippy::panic, clippy::indexing_slicing, clippy::unwrap_used)]

use std::sync::OnceLock;

use nalgebra::Vector3;
use pinpoint_core::frame::{Frame, Payload, Pixels};
use pinpoint_core::state::flow::FlowConfig;
use pinpoint_core::state::{EstimatorConfig, HealthStatus, LanderState, StateEstimator};
use pinpoint_sim::{DemoConfig, DemoSim};

const S: u64 = 1_000_000_000;
/// Mission time flown: the descent ends at 60 s; two more frames in the hover.
const END_S: u64 = 62;
/// Camera frames before this are not compared: the first (t = 0) has no attitude yet, the
/// second no height at its first frame (the altimeter comes before the star tracker at 0).
const COMPARE_FROM_S: u64 = 3;
const CAMERA: &str = "cam0";

fn demo_config() -> DemoConfig {
    let mut config = DemoConfig::default();
    config.sensors.lidar = None;
    config.sensors.lidar_stripes.clear();
    config
}

/// The demo descent's frames to `END_S`, rendered once.
fn demo_frames() -> &'static [Frame] {
    static FRAMES: OnceLock<Vec<Frame>> = OnceLock::new();
    FRAMES.get_or_init(|| DemoSim::new(demo_config()).frames_until(END_S * S))
}

/// A simulator for the truth (its frames are not drawn) and an estimator for its sensors.
fn setup(config: EstimatorConfig) -> (DemoSim, StateEstimator) {
    let sim = DemoSim::new(demo_config());
    let estimator =
        StateEstimator::new(config, sim.sensor_specs()).unwrap_or_else(|e| panic!("{e}"));
    (sim, estimator)
}

fn health<'a>(state: &'a LanderState, id: &str) -> (&'a HealthStatus, &'a str) {
    let h = state
        .sensors
        .iter()
        .find(|h| h.sensor_id.as_str() == id)
        .unwrap_or_else(|| panic!("no health for {id}"));
    (&h.status, h.reason.as_str())
}

/// The filter's velocity error against the truth at the state's time, m/s (largest axis),
/// and the true speed.
fn filter_velocity_error(state: &LanderState, sim: &DemoSim) -> (f64, f64) {
    let v = state
        .velocity_map_m_s
        .as_ref()
        .unwrap_or_else(|u| panic!("velocity unavailable at {} ns: {}", state.t_ns, u.reason))
        .value;
    let truth = sim.truth(state.t_ns).velocity_map_m_s;
    ((v - truth).amax(), truth.norm())
}

/// The truth of the pair of camera frames ending at `t1_ns`, for the camera at `offset_body`.
struct PairTruth {
    /// The camera's mean velocity over the pair, map frame, m/s.
    mean_velocity: Vector3<f64>,
    /// The body's velocity at the second frame.
    velocity_at_frame: Vector3<f64>,
    /// The camera's height above the ground straight below it at the second frame, m.
    height_m: f64,
}

impl PairTruth {
    fn new(sim: &DemoSim, t1_ns: u64, offset_body: &Vector3<f64>) -> Self {
        let camera = |t_ns: u64| {
            let truth = sim.truth(t_ns);
            truth.position_map_m + truth.attitude * offset_body
        };
        let (c0, c1) = (camera(t1_ns - S), camera(t1_ns));
        let truth = sim.truth(t1_ns);
        PairTruth {
            mean_velocity: c1 - c0,
            velocity_at_frame: truth.velocity_map_m_s,
            height_m: c1.z - sim.terrain().elevation_m(c1.x, c1.y),
        }
    }

    /// Mean descent rate over the pair, m/s.
    fn mean_descent_rate(&self) -> f64 {
        -self.mean_velocity.z
    }
}

/// Max and mean of a list of errors.
fn max_mean(errors: &[f64]) -> (f64, f64) {
    let max = errors.iter().copied().fold(0.0, f64::max);
    (max, errors.iter().sum::<f64>() / errors.len().max(1) as f64)
}

#[test]
fn flow_velocity_and_time_to_contact_follow_the_truth_over_the_demo_descent() {
    let (sim, mut estimator) = setup(EstimatorConfig::default());
    let (mut fast, mut slow, mut hover, mut ttc) = (vec![], vec![], vec![], vec![]);
    let mut filter = 0.0_f64;
    for frame in demo_frames() {
        estimator.process(frame);
        let Payload::Camera(image) = &frame.payload else {
            continue;
        };
        let t_ns = frame.header.t_ns;
        if t_ns < COMPARE_FROM_S * S {
            continue;
        }
        let t_s = t_ns / S;
        let state = estimator.state();
        let (status, reason) = health(&state, CAMERA);
        assert_eq!(*status, HealthStatus::Ok, "camera at {t_s} s: {reason}");
        let flow = state
            .flow_velocity_map_m_s
            .as_ref()
            .unwrap_or_else(|u| panic!("no flow velocity at {t_s} s: {}", u.reason));
        assert_eq!(flow.source, "optical_flow");
        let truth = PairTruth::new(&sim, t_ns, &image.extrinsics.translation.vector);
        let speed = truth.mean_velocity.norm();
        let err_m_s = (flow.value - truth.mean_velocity).norm();
        let err = err_m_s / speed;
        let err_at_frame =
            (flow.value - truth.velocity_at_frame).norm() / truth.velocity_at_frame.norm();
        // Relative errors are meaningless in the hover: below 0.5 m/s the error is held in m/s.
        if speed >= 1.5 {
            fast.push(err);
        } else if speed >= 0.5 {
            slow.push(err);
        } else {
            hover.push(err_m_s);
        }
        filter = filter.max(filter_velocity_error(&state, &sim).0);

        let rate = truth.mean_descent_rate();
        let line = format!(
            "t {t_s:2} s, h {:5.1} m, speed {speed:5.2} m/s: flow velocity {:5.2} % ({err_m_s:.3} \
             m/s) of the pair's mean, {:5.2} % of the velocity at the frame",
            truth.height_m,
            100.0 * err,
            100.0 * err_at_frame,
        );
        let rate_at_frame = -truth.velocity_at_frame.z;
        if truth.height_m < 100.0 && rate_at_frame > 0.2 {
            let flow_ttc = state
                .flow_time_to_contact_s
                .as_ref()
                .unwrap_or_else(|u| panic!("no flow time to contact at {t_s} s: {}", u.reason));
            assert_eq!(flow_ttc.source, "optical_flow");
            // The project's definition at the frame: height over the descent rate there.
            let expect = truth.height_m / rate_at_frame;
            let e = (flow_ttc.value - expect) / expect;
            ttc.push(e.abs());
            println!(
                "{line}; ttc {:6.2} s against h / rate at the frame {expect:6.2} s: {:+5.2} % \
                 (h / the pair's mean rate {:6.2} s)",
                flow_ttc.value,
                100.0 * e,
                truth.height_m / rate,
            );
        } else {
            println!("{line}");
        }
    }
    let ((fast_max, fast_mean), (slow_max, _), (hover_max, _), (ttc_max, ttc_mean)) = (
        max_mean(&fast),
        max_mean(&slow),
        max_mean(&hover),
        max_mean(&ttc),
    );
    println!(
        "flow velocity: {} frames above 1.5 m/s, max {:.2} % mean {:.2} %; {} frames at \
         0.5-1.5 m/s, max {:.2} %; {} frames in the hover, max {hover_max:.3} m/s. Time to \
         contact below 100 m: {} frames, max {:.2} % mean {:.2} %. Filter velocity error max \
         {filter:.4} m/s",
        fast.len(),
        100.0 * fast_max,
        100.0 * fast_mean,
        slow.len(),
        100.0 * slow_max,
        hover.len(),
        ttc.len(),
        100.0 * ttc_max,
        100.0 * ttc_mean,
    );
    assert!(fast.len() >= 50 && slow.len() >= 2 && ttc.len() >= 15);
    // The 2 %, where the camera moves; the mean well inside it.
    assert!(fast_max <= 0.02, "flow velocity off by {fast_max}");
    assert!(
        fast_mean <= 0.01,
        "flow velocity off by {fast_mean} on average"
    );
    // 31 m over the landing site's slope and relief at 1 m/s: the plane model's 2.3 % (with the
    // exact height) plus the altimeter's spot. Not loosened further than that.
    assert!(
        slow_max <= 0.03,
        "flow velocity off by {slow_max} at 0.5-1.5 m/s"
    );
    assert!(
        hover_max <= 0.02,
        "flow velocity off by {hover_max} m/s in the hover"
    );
    assert!(ttc_max <= 0.05, "flow time to contact off by {ttc_max}");
    // The flow does not disturb the filter (its Doppler-level accuracy).
    assert!(filter < 0.02, "filter velocity error {filter} m/s");
}

/// The camera's frames with every pixel the same grey (a lens cap, a saturated or dead sensor).
fn flat_camera(frame: &Frame) -> Frame {
    let mut frame = frame.clone();
    if let Payload::Camera(image) = &mut frame.payload {
        image.pixels = match &image.pixels {
            Pixels::Gray8(p) => Pixels::Gray8(vec![42; p.len()]),
            Pixels::Gray16(p) => Pixels::Gray16(vec![42 << 8; p.len()]),
        };
    }
    frame
}

#[test]
fn a_textureless_image_degrades_the_camera_and_nothing_else() {
    let (sim, mut estimator) = setup(EstimatorConfig::default());
    let (mut frames, mut filter) = (0, 0.0_f64);
    for frame in demo_frames().iter().filter(|f| f.header.t_ns <= 30 * S) {
        let is_camera = matches!(frame.payload, Payload::Camera(_));
        estimator.process(&flat_camera(frame));
        let state = estimator.state();
        if state.t_ns >= COMPARE_FROM_S * S {
            filter = filter.max(filter_velocity_error(&state, &sim).0);
        }
        if !is_camera || frame.header.t_ns < COMPARE_FROM_S * S {
            continue;
        }
        frames += 1;
        let t_s = frame.header.t_ns / S;
        let (status, reason) = health(&state, CAMERA);
        assert_eq!(
            *status,
            HealthStatus::Degraded,
            "camera at {t_s} s: {reason}"
        );
        assert!(
            reason.contains("optical flow") && reason.contains("tracks: 0 usable"),
            "camera at {t_s} s: {reason}"
        );
        for (what, u) in [
            ("velocity", state.flow_velocity_map_m_s.as_ref().err()),
            (
                "time to contact",
                state.flow_time_to_contact_s.as_ref().err(),
            ),
        ] {
            let u = u.unwrap_or_else(|| panic!("flow {what} from a flat image at {t_s} s"));
            assert!(u.reason.contains("tracks"), "flow {what}: {}", u.reason);
        }
        for h in state
            .sensors
            .iter()
            .filter(|h| h.sensor_id.as_str() != CAMERA)
        {
            assert_eq!(
                h.status,
                HealthStatus::Ok,
                "{} at {t_s} s: {}",
                h.sensor_id,
                h.reason
            );
        }
        if t_s == 30 {
            println!("flat image at {t_s} s: camera {status:?}: {reason}");
        }
    }
    println!("flat image: {frames} camera frames, filter velocity error max {filter:.4} m/s");
    assert!(frames >= 25);
    assert!(filter < 0.02, "filter velocity error {filter} m/s");
}

#[test]
fn without_doppler_the_filter_velocity_comes_from_optical_flow() {
    let no_doppler = || {
        demo_frames()
            .iter()
            .filter(|f| !matches!(f.payload, Payload::Doppler(_)))
    };
    let (sim, mut estimator) = setup(EstimatorConfig::default());
    // Over every state from the third second on: the largest error, the largest relative one
    // while faster than 1 m/s, the largest below 1 m/s, and the mean.
    let (mut worst, mut worst_rel, mut worst_slow) = (0.0_f64, 0.0_f64, 0.0_f64);
    let (mut sum, mut n) = (0.0, 0usize);
    for frame in no_doppler() {
        estimator.process(frame);
        if frame.header.t_ns < COMPARE_FROM_S * S {
            continue;
        }
        let state = estimator.state();
        let (err, speed) = filter_velocity_error(&state, &sim);
        worst = worst.max(err);
        if speed >= 1.0 {
            worst_rel = worst_rel.max(err / speed);
        } else {
            worst_slow = worst_slow.max(err);
        }
        sum += err;
        n += 1;
        if matches!(frame.payload, Payload::Camera(_)) {
            let (status, reason) = health(&state, CAMERA);
            assert_eq!(
                *status,
                HealthStatus::Ok,
                "camera at {:?}: {reason}",
                frame.header
            );
        }
    }
    let mean = sum / n as f64;
    println!(
        "no Doppler, {n} states: filter velocity error max {worst:.4} m/s, mean {mean:.4} m/s; \
         max {:.2} % of the speed above 1 m/s, {worst_slow:.4} m/s below",
        100.0 * worst_rel
    );
    // The flow's own target; flow and IMU together do better than one flow fix.
    assert!(
        worst_rel < 0.02,
        "filter velocity off by {worst_rel} of the speed"
    );
    assert!(
        worst < 0.15,
        "filter velocity off by {worst} m/s without Doppler"
    );
    assert!(
        worst_slow < 0.03,
        "filter velocity off by {worst_slow} m/s below 1 m/s"
    );
    assert!(mean < 0.05, "filter velocity off by {mean} m/s on average");

    // With the flow off as well, nothing gives a velocity: it was the flow.
    let config = EstimatorConfig {
        flow: FlowConfig {
            enabled: false,
            ..FlowConfig::default()
        },
        ..EstimatorConfig::default()
    };
    let (_, mut blind) = setup(config);
    for frame in no_doppler().filter(|f| f.header.t_ns <= 10 * S) {
        blind.process(frame);
    }
    assert!(blind.state().velocity_map_m_s.is_err());
}

#[test]
fn flow_disabled_in_the_config_is_unavailable_with_the_reason() {
    let config = EstimatorConfig {
        flow: FlowConfig {
            enabled: false,
            ..FlowConfig::default()
        },
        ..EstimatorConfig::default()
    };
    let (sim, mut estimator) = setup(config);
    for frame in demo_frames().iter().filter(|f| f.header.t_ns <= 6 * S) {
        estimator.process(frame);
    }
    let state = estimator.state();
    for (what, u) in [
        ("velocity", state.flow_velocity_map_m_s.as_ref().err()),
        (
            "time to contact",
            state.flow_time_to_contact_s.as_ref().err(),
        ),
    ] {
        let u = u.unwrap_or_else(|| panic!("flow {what} with the flow disabled"));
        assert!(u.reason.contains("disabled"), "flow {what}: {}", u.reason);
    }
    let (status, reason) = health(&state, CAMERA);
    assert_eq!(*status, HealthStatus::Ok, "camera: {reason}");
    let (err, _) = filter_velocity_error(&state, &sim);
    assert!(err < 0.02, "filter velocity error {err} m/s");
}

/// The flow tracked off the estimator (as pinpointd's optical-flow thread does): each camera
/// frame taken by `defer_camera`, tracked on a separate `FlowStage`, and its outcome applied
/// by `finish_camera` only after the next few frames (IMU frames among them) have been
/// processed. Without Doppler the filter's velocity still comes from the flow and stays
/// within the flow's target.
#[test]
fn flow_applied_late_from_another_stage_still_carries_the_velocity() {
    use pinpoint_core::state::flow::FlowStage;
    /// Frames processed between a camera frame and its flow being applied (~15 ms of frames).
    const LATE_FRAMES: usize = 4;
    let (sim, mut estimator) = setup(EstimatorConfig::default());
    let mut worker = FlowStage::new(FlowConfig::default());
    let mut pending: Option<(usize, pinpoint_core::state::FlowRequest, _)> = None;
    let (mut worst_rel, mut n, mut applied) = (0.0_f64, 0usize, 0usize);
    for (i, frame) in demo_frames()
        .iter()
        .filter(|f| !matches!(f.payload, Payload::Doppler(_)))
        .enumerate()
    {
        if let Some((at, request, outcome)) = pending.take() {
            if i >= at + LATE_FRAMES {
                estimator.finish_camera(&request, outcome);
                applied += 1;
            } else {
                pending = Some((at, request, outcome));
            }
        }
        match &frame.payload {
            Payload::Camera(image) => {
                let request = estimator.defer_camera(frame).unwrap();
                let outcome = worker.process(
                    request.t_ns,
                    &request.sensor,
                    image,
                    request.body_to_map.as_ref(),
                    request.height,
                    &request.down_map,
                );
                assert!(pending.is_none(), "a camera frame every second");
                pending = Some((i, request, outcome));
            }
            _ => assert!(estimator.defer_camera(frame).is_none()),
        }
        if frame.header.t_ns < COMPARE_FROM_S * S {
            continue;
        }
        let state = estimator.state();
        let (err, speed) = filter_velocity_error(&state, &sim);
        if speed >= 1.0 {
            worst_rel = worst_rel.max(err / speed);
        }
        n += 1;
    }
    println!(
        "flow applied {LATE_FRAMES} frames late, no Doppler, {n} states, {applied} pairs: max {:.2} % of the speed above 1 m/s",
        100.0 * worst_rel
    );
    assert!(applied > 10, "{applied} flow outcomes applied");
    assert!(
        worst_rel < 0.02,
        "filter velocity off by {worst_rel} of the speed"
    );
    let state = estimator.state();
    assert!(
        state.flow_velocity_map_m_s.is_ok(),
        "{:?}",
        state.flow_velocity_map_m_s
    );
}
