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
