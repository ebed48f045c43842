//! Optical flow in the state estimator on the demo descent (draft: measurement).

#![allow(clippy::panic, clippy::indexing_slicing, clippy::unwrap_used)]

use std::sync::OnceLock;
use std::time::Instant;

use nalgebra::Vector3;
use pinpoint_core::frame::{Frame, Payload};
use pinpoint_core::state::{EstimatorConfig, HealthStatus, LanderState, StateEstimator};
use pinpoint_sim::{DemoConfig, DemoSim, TruthState};

fn demo_config() -> DemoConfig {
    let mut config = DemoConfig::default();
    config.sensors.lidar = None;
    config.sensors.lidar_stripes.clear();
    config
}

fn demo_frames() -> &'static [Frame] {
    static FRAMES: OnceLock<Vec<Frame>> = OnceLock::new();
    FRAMES.get_or_init(|| {
        let start = Instant::now();
        let mut sim = DemoSim::new(demo_config());
        let frames = sim.frames_until(62_000_000_000);
        println!("rendered {} frames in {:?}", frames.len(), start.elapsed());
        frames
    })
}

fn health<'a>(state: &'a LanderState, id: &str) -> (&'a HealthStatus, &'a str) {
    let h = state
        .sensors
        .iter()
        .find(|h| h.sensor_id.as_str() == id)
        .unwrap_or_else(|| panic!("no health for {id}"));
    (&h.status, h.reason.as_str())
}

fn camera_position(truth: &TruthState, offset: &Vector3<f64>) -> Vector3<f64> {
    truth.position_map_m + truth.attitude * offset
}

#[test]
fn measure() {
    let frames = demo_frames();
    let sim = DemoSim::new(demo_config());
    let specs = sim.sensor_specs();
    let mut est = StateEstimator::new(EstimatorConfig::default(), specs).unwrap();
    let start = Instant::now();
    let alt = sim.config().sensors.altimeter.clone().unwrap();
    for frame in frames {
        est.process(frame);
        let Payload::Camera(image) = &frame.payload else {
            continue;
        };
        let t1 = frame.header.t_ns;
        if t1 < 1_000_000_000 {
            continue;
        }
        let t0 = t1 - 1_000_000_000;
        let state = est.state();
        let offset = image.extrinsics.translation.vector;
        let (tr0, tr1) = (sim.truth(t0), sim.truth(t1));
        let (c0, c1) = (camera_position(&tr0, &offset), camera_position(&tr1, &offset));
        let v_mean = c1 - c0;
        let v_inst = tr1.velocity_map_m_s;
        let ground = sim.terrain().elevation_m(c1.x, c1.y);
        let h_cam = c1.z - ground;
        let h_alt = alt.true_height_m(sim.terrain(), &tr1).unwrap_or(f64::NAN);
        let ttc_inst = h_cam / -v_inst.z;
        let ttc_mean = h_cam / -v_mean.z;
        let (status, reason) = health(&state, "cam0");
        let fv = state.flow_velocity_map_m_s.as_ref().map(|v| v.value);
        let ft = state.flow_time_to_contact_s.as_ref().map(|v| v.value);
        let filt = state.velocity_map_m_s.as_ref().map(|v| v.value);
        match (fv, ft) {
            (Ok(fv), ft) => {
                let e_mean = (fv - v_mean).norm() / v_mean.norm();
                let e_inst = (fv - v_inst).norm() / v_inst.norm();
                let ft = ft.unwrap_or(f64::NAN);
                let scale = fv.dot(&v_mean) / v_mean.norm_squared();
                let perp = ((fv - v_mean) - (scale - 1.0) * v_mean).norm() / v_mean.norm();
                let a = tr1.acceleration_map_m_s2;
                let rate1 = -fv.z - 0.5 * a.z;
                let ttc_corr = ft * (-fv.z) / rate1;
                // footprint mean elevation vs the altimeter spot
                let r = 0.41 * h_cam;
                let mut sum = 0.0; let mut n = 0.0;
                for i in -10..=10 { for j in -10..=10 {
                    sum += sim.terrain().elevation_m(c0.x + r * i as f64 / 10.0, c0.y + r * j as f64 / 10.0); n += 1.0;
                }}
                let spot_z = tr0.position_map_m.z - alt.true_height_m(sim.terrain(), &tr0).unwrap();
                println!("   ttc corrected {ttc_corr:7.2} ({:+6.2} % vs inst); footprint mean - spot at t0: {:+.3} m = {:+.2} % of h",
                    100.0 * (ttc_corr - ttc_inst) / ttc_inst, sum / n - spot_z, 100.0 * (sum / n - spot_z) / (c0.z - spot_z));
                println!("   scale {:+.2} % perp {:.2} % err {:.3?} vmean {:.3?}", 100.0*(scale-1.0), 100.0*perp, (fv-v_mean).as_slice(), v_mean.as_slice());
                println!(
                    "t {:4.0} h {h_cam:6.1} (alt {h_alt:6.1}) |v| {:5.2} vz {:6.2}: flow v err {:5.2} % mean, {:5.2} % inst ({:.3} m/s); ttc {ft:7.2} vs inst {ttc_inst:7.2} ({:+6.2} %) mean {ttc_mean:7.2} ({:+6.2} %); filt err {:.4}; {status:?} {reason}",
                    t1 as f64 * 1e-9,
                    v_mean.norm(),
                    v_inst.z,
                    100.0 * e_mean,
                    100.0 * e_inst,
                    (fv - v_mean).norm(),
                    100.0 * (ft - ttc_inst) / ttc_inst,
                    100.0 * (ft - ttc_mean) / ttc_mean,
                    (filt.unwrap() - sim.truth(state.t_ns).velocity_map_m_s).amax(),
                );
            }
            (Err(u), _) => println!("t {} unavailable: {}; {status:?} {reason}", t1 / 1_000_000_000, u.reason),
        }
    }
    println!("replay {:?}", start.elapsed());
}

#[test]
fn measure_truth_height() {
    use pinpoint_core::state::flow::{FlowStage, FlowConfig, FlowOutcome};
    let frames = demo_frames();
    let sim = DemoSim::new(demo_config());
    let mut stage = FlowStage::new(FlowConfig::default());
    let down = -Vector3::z();
    for frame in frames {
        let Payload::Camera(image) = &frame.payload else { continue; };
        let t1 = frame.header.t_ns;
        let tr1 = sim.truth(t1);
        let offset = image.extrinsics.translation.vector;
        let c1 = camera_position(&tr1, &offset);
        let h1 = c1.z - sim.terrain().elevation_m(c1.x, c1.y);
        let out = stage.process(t1, &frame.header.sensor_id, image, Some(&tr1.attitude), Some((h1, 0.0)), &down);
        if let FlowOutcome::Tracked(fix) = out {
            let m = fix.motion.as_ref().unwrap();
            let tr0 = sim.truth(t1 - 1_000_000_000);
            let v_mean = c1 - camera_position(&tr0, &offset);
            let fv = m.velocity_map_m_s;
            let scale = fv.dot(&v_mean) / v_mean.norm_squared();
            println!("truth-h t {:3.0} h {h1:6.1}: err {:5.2} % scale {:+.2} % slope {:.2} deg inl {}/{} rms {:.3}", t1 as f64 * 1e-9, 100.0 * (fv - v_mean).norm() / v_mean.norm(), 100.0 * (scale - 1.0), m.ground_slope_rad.to_degrees(), m.inliers, m.tracks_used, m.rms_residual_px);
        }
    }
}
