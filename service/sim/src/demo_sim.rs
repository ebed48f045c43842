//! The demo driver: a seeded scenario (terrain, sun, descent, sensor suite) that hands out the
//! frames the acquisition side would have published, in time order.
//!
//! Every sensor measures at `t = k * period` for k = 0, 1, 2, ... (all sensors start at t = 0).
//! A measurement that has nothing to report (no altimeter return, no Doppler echo) gives no
//! frame; `seq` counts the frames a sensor did give, from 0, so it has no gaps. After the
//! descent ends the lander hovers at its final point, still yawing and wobbling; the sensors go
//! on measuring for as long as they are asked.

use pinpoint_core::frame::{Frame, FrameHeader};
use pinpoint_core::sensor::{SensorId, SensorKind};
use pinpoint_core::terrain::grid::{GridError, GridGeometry};
use rand_chacha::ChaCha8Rng;

use crate::descent::{DemoDescent, TruthState};
use crate::noise::sensor_rng;
use crate::scene::Scene;
use crate::sensors::{DemoSensors, SensorModel};
use crate::sun::Sun;
use crate::terrain::{Terrain, TerrainParams};

/// Everything that defines a demo run. The same config gives the same frames.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoConfig {
    pub seed: u64,
    pub sensors: DemoSensors,
    pub terrain: TerrainParams,
    pub descent: DemoDescent,
    pub sun: Sun,
}

impl Default for DemoConfig {
    fn default() -> Self {
        DemoConfig {
            seed: 1,
            sensors: DemoSensors::default(),
            terrain: TerrainParams::default(),
            descent: DemoDescent::default(),
            sun: Sun::default(),
        }
    }
}

/// Height of the body origin above the ground at touchdown (the legs), m.
pub const LEG_HEIGHT_M: f64 = 1.5;

impl DemoConfig {
    /// The 2 km landing ([`DemoDescent::from_two_km`]) over the landing-site terrain (rocks,
    /// ridges, tilt), diverting to a site 45 m south-east of the map origin, with the demo
    /// sensor suite. Touchdown is at the ground height of the site plus [`LEG_HEIGHT_M`].
    pub fn descent_2km(seed: u64) -> Self {
        let terrain = TerrainParams::landing_site();
        let (east, north) = (40.0, -20.0);
        let ground = Terrain::new(seed, terrain.clone()).elevation_m(east, north);
        DemoConfig {
            seed,
            terrain,
            descent: DemoDescent::from_two_km(nalgebra::Vector3::new(
                east,
                north,
                ground + LEG_HEIGHT_M,
            )),
            ..DemoConfig::default()
        }
    }
}

/// One sensor's schedule and noise stream.
#[derive(Debug, Clone)]
struct Channel {
    model: SensorModel,
    rng: ChaCha8Rng,
    /// Index of the next measurement time, `next_k * period_ns`.
    next_k: u64,
    /// Frames given so far.
    seq: u64,
}

/// A running demo scenario.
#[derive(Debug, Clone)]
pub struct DemoSim {
    config: DemoConfig,
    scene: Scene,
    channels: Vec<Channel>,
}

impl DemoSim {
    pub fn new(config: DemoConfig) -> Self {
        let scene = Scene {
            terrain: Terrain::new(config.seed, config.terrain.clone()),
            sun: config.sun,
        };
        let channels = config
            .sensors
            .models()
            .into_iter()
            .map(|model| Channel {
                rng: sensor_rng(config.seed, model.id()),
                model,
                next_k: 0,
                seq: 0,
            })
            .collect();
        DemoSim {
            config,
            scene,
            channels,
        }
    }

    /// All frames with measurement time in (previous call's `t_ns`, `t_ns`], sorted by `t_ns`
    /// (sensors in [`DemoSensors::models`] order at equal times). The first call starts at
    /// t = 0 (inclusive). A `t_ns` earlier than a previous one gives nothing. The work grows
    /// with the time span, so call it as time goes by.
    pub fn frames_until(&mut self, t_ns: u64) -> Vec<Frame> {
        let mut frames = Vec::new();
        let (scene, descent) = (&self.scene, &self.config.descent);
        for channel in &mut self.channels {
            let period_ns = channel.model.period_ns();
            if period_ns == 0 {
                continue;
            }
            while let Some(t) = channel.next_k.checked_mul(period_ns).filter(|&t| t <= t_ns) {
                let truth = descent.truth(t);
                if let Some(payload) = channel.model.measure(scene, &truth, &mut channel.rng) {
                    frames.push(Frame {
                        header: FrameHeader {
                            t_ns: t,
                            sensor_id: channel.model.id().clone(),
                            seq: channel.seq,
                        },
                        payload,
                    });
                    channel.seq += 1;
                }
                channel.next_k += 1;
            }
        }
        // Stable: equal times keep the sensor order.
        frames.sort_by_key(|f| f.header.t_ns);
        frames
    }

    /// Ground truth at `t_ns` (any time, independent of what was asked before).
    pub fn truth(&self, t_ns: u64) -> TruthState {
        self.config.descent.truth(t_ns)
    }

    /// The simulated orbital map of this world ([`crate::orbital`], default parameters) on
    /// cells of `cell_size_m` over the descent track with `margin_m` around it: the grid and
    /// its elevations.
    pub fn orbital_map(
        &self,
        cell_size_m: f64,
        margin_m: f64,
    ) -> Result<(GridGeometry, Vec<f32>), GridError> {
        let geometry = crate::orbital::track_geometry(&self.config.descent, cell_size_m, margin_m)?;
        let elevation_m = crate::orbital::orbital_dem(
            self.terrain(),
            &geometry,
            &crate::orbital::OrbitalParams::default(),
            self.config.seed,
        );
        Ok((geometry, elevation_m))
    }

    pub fn terrain(&self) -> &Terrain {
        &self.scene.terrain
    }

    pub fn sun(&self) -> &Sun {
        &self.scene.sun
    }

    pub fn config(&self) -> &DemoConfig {
        &self.config
    }

    /// (id, kind, period in ns) of every simulated sensor.
    pub fn sensor_list(&self) -> Vec<(SensorId, SensorKind, u64)> {
        self.config.sensors.sensor_list()
    }

    /// The state estimator's view of the simulated sensors: each is stale after three of its
    /// periods without a frame.
    pub fn sensor_specs(&self) -> Vec<pinpoint_core::state::SensorSpec> {
        self.sensor_list()
            .into_iter()
            .map(|(id, kind, period_ns)| pinpoint_core::state::SensorSpec {
                id,
                kind,
                stale_after_ns: period_ns.saturating_mul(3),
            })
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use nalgebra::{Isometry3, Vector3};
    use pinpoint_core::frame::{LidarData, Payload, Pixels};

    const S: u64 = 1_000_000_000;

    fn counts(frames: &[Frame]) -> BTreeMap<String, usize> {
        let mut out = BTreeMap::new();
        for f in frames {
            *out.entry(f.header.sensor_id.to_string()).or_default() += 1;
        }
        out
    }

    #[test]
    fn each_sensor_comes_at_its_rate_in_time_order() {
        let mut sim = DemoSim::new(DemoConfig::default());
        let first = sim.frames_until(S - 1);
        let second = sim.frames_until(2 * S - 1);
        for frames in [&first, &second] {
            let c = counts(frames);
            for (id, _, period) in sim.sensor_list() {
                assert_eq!(
                    c.get(id.as_str()).copied(),
                    Some((S / period) as usize),
                    "{id}"
                );
            }
            assert!(
                frames
                    .windows(2)
                    .all(|w| w[0].header.t_ns <= w[1].header.t_ns)
            );
        }
        assert_eq!(first[0].header.t_ns, 0, "the first call includes t = 0");
        assert!(second.iter().all(|f| (S..2 * S).contains(&f.header.t_ns)));
        // seq counts per sensor from 0 without gaps.
        let mut next: BTreeMap<String, u64> = BTreeMap::new();
        for f in first.iter().chain(&second) {
            let seq = next.entry(f.header.sensor_id.to_string()).or_default();
            assert_eq!(f.header.seq, *seq, "{}", f.header.sensor_id);
            *seq += 1;
        }
        // The kinds are the listed ones.
        for f in &first {
            let listed = sim
                .sensor_list()
                .into_iter()
                .find(|(id, _, _)| *id == f.header.sensor_id);
            assert_eq!(listed.map(|(_, kind, _)| kind), Some(f.kind()));
        }
        assert!(
            sim.frames_until(S / 2).is_empty(),
            "time going back gives nothing"
        );
        assert!(
            sim.frames_until(2 * S - 1).is_empty(),
            "nothing is given twice"
        );
    }

    #[test]
    fn same_seed_same_frames_however_the_time_is_chunked() {
        let mut a = DemoSim::new(DemoConfig::default());
        let mut b = DemoSim::new(DemoConfig::default());
        let whole = a.frames_until(S);
        let mut pieces = Vec::new();
        let mut t = 0;
        for step in [
            0,
            1,
            4_999_999,
            5_000_000,
            123_456_789,
            300_000_000,
            71_000_000,
        ] {
            t += step;
            pieces.extend(b.frames_until(t));
        }
        pieces.extend(b.frames_until(S));
        // Chunks are each sorted; compare per sensor, in order.
        let per_sensor = |frames: &[Frame]| {
            let mut m: BTreeMap<String, Vec<Frame>> = BTreeMap::new();
            for f in frames {
                m.entry(f.header.sensor_id.to_string())
                    .or_default()
                    .push(f.clone());
            }
            m
        };
        assert_eq!(per_sensor(&whole), per_sensor(&pieces));

        let mut c = DemoSim::new(DemoConfig {
            seed: 2,
            ..DemoConfig::default()
        });
        let other = c.frames_until(S);
        assert_eq!(other.len(), whole.len());
        assert_ne!(other, whole, "another seed, other noise and terrain");
    }

    fn unit(v: &Vector3<f64>) -> bool {
        (v.norm() - 1.0).abs() < 1e-6
    }

    fn check_frame(f: &Frame) {
        let finite3 = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        let iso_ok = |e: &Isometry3<f64>| {
            (e.rotation.norm() - 1.0).abs() < 1e-6 && finite3(&e.translation.vector)
        };
        match &f.payload {
            Payload::Imu(s) => {
                assert!(finite3(&s.angular_rate_body_rad_s) && finite3(&s.specific_force_body_m_s2))
            }
            Payload::Doppler(d) => {
                assert!(!d.beams.is_empty());
                for b in &d.beams {
                    assert!(
                        unit(&b.direction_body)
                            && b.carrier_hz.is_finite()
                            && b.doppler_shift_hz.is_finite()
                    );
                    assert!((0.0..=1.0).contains(&b.quality));
                    assert!(b.doppler_shift_hz.abs() < 1e-4 * b.carrier_hz);
                }
            }
            Payload::Altimeter(a) => {
                assert!(
                    a.time_of_flight_s.is_finite()
                        && a.time_of_flight_s > 0.0
                        && a.time_of_flight_s < 1.0
                );
                assert!(unit(&a.beam_direction_body));
            }
            Payload::StarTracker(s) => {
                assert!((s.attitude.norm() - 1.0).abs() < 1e-6 && s.sigma_rad > 0.0)
            }
            Payload::SunSensor(s) => assert!(unit(&s.sun_direction_body)),
            Payload::NavFix(n) => {
                assert!(finite3(&n.position_map_m) && n.sigma_m.iter().all(|s| *s > 0.0))
            }
            Payload::Lidar(l) => {
                assert!(iso_ok(&l.extrinsics));
                match &l.data {
                    LidarData::RangeImage {
                        rows,
                        cols,
                        ranges_m,
                        ..
                    } => {
                        assert_eq!(ranges_m.len(), rows * cols);
                        assert!(
                            ranges_m
                                .iter()
                                .all(|r| r.is_finite() && (0.0..=1500.0).contains(r))
                        );
                    }
                    LidarData::Points(points) => {
                        // The scanning stripes: finite points within range.
                        assert!(!points.is_empty());
                        assert!(points.iter().all(|p| {
                            let r = p.coords.norm();
                            r.is_finite() && r <= 1500.0
                        }));
                    }
                }
            }
            Payload::Camera(c) => {
                assert!(iso_ok(&c.extrinsics));
                assert!(matches!(&c.pixels, Pixels::Gray8(p) if p.len() == c.width * c.height));
            }
        }
    }

    #[test]
    fn every_frame_is_finite_with_unit_directions() {
        // The whole suite for one second...
        let mut sim = DemoSim::new(DemoConfig::default());
        let frames = sim.frames_until(S);
        assert_eq!(counts(&frames).len(), 10);
        frames.iter().for_each(check_frame);
        // ...and the cheap sensors through the descent and into the hover.
        let mut sim = DemoSim::new(DemoConfig {
            sensors: DemoSensors::default().without_imaging(),
            ..DemoConfig::default()
        });
        let frames = sim.frames_until(70 * S);
        frames.iter().for_each(check_frame);
        let altimeter = frames
            .iter()
            .filter(|f| f.kind() == SensorKind::Altimeter)
            .count();
        assert_eq!(altimeter, 1401, "a return every 50 ms down to the hover");
    }

    #[test]
    fn hovers_at_about_thirty_metres_after_the_descent() {
        let sim = DemoSim::new(DemoConfig::default());
        let end = sim.truth(60 * S);
        let later = sim.truth(120 * S);
        assert_eq!(end.position_map_m, later.position_map_m);
        assert_eq!(later.velocity_map_m_s, Vector3::zeros());
        let p = end.position_map_m;
        let altitude = p.z - sim.terrain().elevation_m(p.x, p.y);
        assert!((altitude - 30.0).abs() < 10.0, "{altitude}");
    }

    #[test]
    fn the_two_km_landing_touches_down_on_its_legs_with_valid_frames() {
        let config = DemoConfig {
            sensors: DemoSensors::default().without_imaging(),
            ..DemoConfig::descent_2km(3)
        };
        let mut sim = DemoSim::new(config);
        let start = sim.truth(0).position_map_m;
        assert!(start.z - sim.terrain().elevation_m(start.x, start.y) > 1900.0);
        let frames = sim.frames_until(151 * S);
        frames.iter().for_each(check_frame);
        let p = sim.truth(151 * S).position_map_m;
        let clearance = p.z - sim.terrain().elevation_m(p.x, p.y);
        assert!((clearance - LEG_HEIGHT_M).abs() < 1e-6, "{clearance}");
        // The altimeter sees the ground about a leg height below at the end.
        let last_alt = frames
            .iter()
            .rev()
            .find_map(|f| match &f.payload {
                Payload::Altimeter(a) => Some(a.slant_range_m()),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no altimeter frame"));
        assert!(last_alt < LEG_HEIGHT_M + 0.5, "{last_alt}");
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// `cargo test -p pinpoint-sim --release demo_sensor_timing -- --ignored --nocapture`
    #[test]
    #[ignore = "timing, run by hand in release"]
    fn demo_sensor_timing() {
        let config = DemoConfig::default();
        let sim = DemoSim::new(config.clone());
        let truth = sim.truth(20_000_000_000);
        let scene = &sim.scene;
        for model in config.sensors.models() {
            let mut m = model;
            let mut rng = crate::noise::sensor_rng(1, m.id());
            let t0 = std::time::Instant::now();
            let n = 3;
            for _ in 0..n {
                let _ = m.measure(scene, &truth, &mut rng);
            }
            eprintln!(
                "{:>10}: {:8.3} ms per measurement",
                m.id(),
                t0.elapsed().as_secs_f64() * 1e3 / f64::from(n)
            );
        }
        // To look at the camera: PINPOINT_SIM_PNG_DIR=/tmp/x writes cam.png and cam_shadows.png.
        if let Some(dir) = std::env::var_os("PINPOINT_SIM_PNG_DIR") {
            let dir = std::path::PathBuf::from(dir);
            let Some(cam) = config.sensors.camera.clone() else {
                return;
            };
            for (name, shadows) in [("cam.png", false), ("cam_shadows.png", true)] {
                let cfg = crate::sensors::CameraConfig {
                    cast_shadows: shadows,
                    ..cam.clone()
                };
                let img = cfg.measure(scene, &truth, &mut crate::noise::sensor_rng(1, &cfg.id));
                let gray = crate::io::GrayImage {
                    width: img.width,
                    height: img.height,
                    pixels: img.pixels,
                };
                crate::io::write_png(&dir.join(name), &gray).unwrap_or_else(|e| panic!("{e}"));
            }
        }
    }
}
