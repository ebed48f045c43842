//! The lander state end to end: `pinpointd --demo` flies the simulated descent, its frames
//! travel over iceoryx2 into the pipeline, and the state it serves, both a real gRPC client's
//! `GetState` and a real iceoryx2 subscriber on its `state` topic, is compared with the
//! simulator's ground truth at the state's own mission time. The optical-flow velocity and time
//! to contact (from the demo's 1 Hz camera) are there too, on gRPC, iceoryx2 and HTTP JSON.

#![allow(clippy::panic)]

use std::time::Duration;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use pinpoint_client::{PerceptionClient, ShmStateSubscriber};
use pinpoint_e2e::{Pinpointd, eventually};
use pinpoint_proto::v1;
use pinpoint_sim::{DemoConfig, DemoSim};

/// Mission time after which the filters have settled, s.
const SETTLED_S: f64 = 6.0;

fn vector(v: &Option<v1::Vector3Estimate>, what: &str) -> Vector3<f64> {
    let v = v
        .as_ref()
        .and_then(|e| e.value.as_ref())
        .unwrap_or_else(|| panic!("{what} is unavailable"));
    Vector3::new(v.x, v.y, v.z)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demo_descent_over_shm_gives_get_state_within_the_targets() {
    let pd = Pinpointd::start("state", &["--demo"]);
    let client = PerceptionClient::connect(&pd.grpc_url())
        .await
        .unwrap_or_else(|e| panic!("connect: {e}"));
    let state = eventually(Duration::from_secs(30), "a settled state", || {
        let mut client = client.clone();
        async move {
            let s = client.state().await.ok()?;
            (s.t_ns as f64 * 1e-9 >= SETTLED_S).then_some(s)
        }
    })
    .await;
    within_targets(&state, "GetState");
    flow_is_present(&state, "GetState");
    let (status, body) = pd.get("/api/v1/state").await;
    assert_eq!(status, 200, "{body}");
    for field in ["flowVelocityMapMS", "flowTimeToContactS"] {
        assert_eq!(body[field]["source"], "optical_flow", "{field} in {body}");
    }
    assert!(body["flowVelocityMapMS"]["value"]["z"].is_f64(), "{body}");

    // The same service's iceoryx2 state topic: a late subscriber gets the newest state at once
    // (history 1), then newer ones as snapshots are made.
    let prefix = pd.prefix.clone();
    let states = tokio::task::spawn_blocking(move || {
        let sub = ShmStateSubscriber::new(&prefix).unwrap_or_else(|e| panic!("subscribe: {e}"));
        let mut got = Vec::new();
        while got.len() < 2 {
            match sub.next(Duration::from_secs(10)) {
                Ok(Some(s)) => got.push(s),
                Ok(None) => panic!("no state on {} within 10 s", sub.name()),
                Err(e) => panic!("{e}"),
            }
        }
        got
    })
    .await
    .unwrap_or_else(|e| panic!("{e}"));
    let (first, second) = (&states[0], &states[1]);
    assert!(
        second.snapshot_seq > first.snapshot_seq && second.t_ns > first.t_ns,
        "states do not advance: seq {} -> {}, t {} -> {}",
        first.snapshot_seq,
        second.snapshot_seq,
        first.t_ns,
        second.t_ns
    );
    assert!(
        first.t_ns >= state.t_ns,
        "the shm state is older than GetState's"
    );
    within_targets(second, "the iceoryx2 state topic");
    flow_is_present(second, "the iceoryx2 state topic");
    assert_eq!(
        second.sensors.len(),
        state.sensors.len(),
        "sensor health entries"
    );
}

/// By the settled time the camera has given several frames: the optical-flow fields are there,
/// the flow velocity near the filter's (it is the camera's mean over the newest 1 s pair, up to
/// 2 s older than the state), and the camera is healthy.
fn flow_is_present(state: &v1::LanderState, via: &str) {
    let flow = vector(&state.flow_velocity_map_m_s, "flow_velocity_map_m_s");
    let v = vector(&state.velocity_map_m_s, "velocity_map_m_s");
    assert!(
        (flow - v).norm() < 0.1 * v.norm(),
        "{via}: flow velocity {flow:?} against the filter's {v:?}"
    );
    let sources = [
        state
            .flow_velocity_map_m_s
            .as_ref()
            .map(|e| e.source.as_str()),
        state
            .flow_time_to_contact_s
            .as_ref()
            .map(|e| e.source.as_str()),
    ];
    assert_eq!(sources, [Some("optical_flow"); 2], "{via}");
    let ttc = state
        .flow_time_to_contact_s
        .as_ref()
        .map_or(0.0, |e| e.value);
    assert!(ttc > 0.0, "{via}: flow time to contact {ttc} s");
    let camera = state
        .sensors
        .iter()
        .find(|h| h.sensor_id == "cam0")
        .unwrap_or_else(|| panic!("{via}: no health for cam0"));
    assert_eq!(
        camera.status,
        v1::SensorStatus::Ok as i32,
        "{via}: camera {camera:?}"
    );
}

/// The state's figures against the simulator's truth at the state's own time.
fn within_targets(state: &v1::LanderState, via: &str) {
    let sim = DemoSim::new(DemoConfig::default());
    let truth = sim.truth(state.t_ns);

    // Velocity: within 0.05 m/s per axis (the 1-sigma target; the bench measures ~0.005).
    let v = vector(&state.velocity_map_m_s, "velocity_map_m_s");
    let err = v - truth.velocity_map_m_s;
    assert!(
        err.amax() < 0.05,
        "{via}: velocity error {err:?} at t = {} ns",
        state.t_ns
    );

    // Attitude: within 0.02 deg.
    let q = state
        .attitude
        .as_ref()
        .and_then(|a| a.attitude.as_ref())
        .unwrap_or_else(|| panic!("{via}: attitude is unavailable"));
    let q = UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z));
    let angle = (q.inverse() * truth.attitude).angle().to_degrees();
    assert!(angle < 0.02, "{via}: attitude error {angle} deg");

    // Altitude: the height along gravity above the point the altimeter beam hits, within
    // max(0.1 m, 0.5 %).
    let h = state
        .altitude_agl_m
        .as_ref()
        .unwrap_or_else(|| panic!("{via}: altitude is unavailable"))
        .value;
    let truth_h = sim
        .config()
        .sensors
        .altimeter
        .as_ref()
        .and_then(|a| a.true_height_m(sim.terrain(), &truth))
        .unwrap_or_else(|| panic!("the demo altimeter's beam hits the ground"));
    assert!(
        (h - truth_h).abs() < (0.005 * truth_h).max(0.1),
        "{via}: altitude {h} m against {truth_h} m"
    );

    // Gravity points down, time to contact is the height over the descent rate.
    let g = vector(&state.gravity_direction_map, "gravity_direction_map");
    assert!(g.z < -0.999999, "{via}: {g:?}");
    let ttc = state
        .time_to_contact_s
        .as_ref()
        .unwrap_or_else(|| panic!("{via}: time to contact is unavailable"))
        .value;
    let expect = truth_h / -truth.velocity_map_m_s.z;
    assert!(
        (ttc - expect).abs() < 0.05 * expect,
        "{via}: ttc {ttc} s against {expect} s"
    );
}
