//! The demo's sensor suite: which sensors, their ids, rates and noise.

use nalgebra::{UnitVector3, Vector3};
use pinpoint_core::sensor::{SensorId, SensorKind};

use super::ImuBias;
use super::{
    AltimeterConfig, CameraConfig, DopplerConfig, ImuConfig, LidarConfig, LidarStripeConfig,
    NavFixConfig, SensorModel, StarTrackerConfig, SunSensorConfig, tilted_stripe_mount,
};
use crate::mounting::nadir_mount;
use crate::reflectance::Reflectance;

const MS: u64 = 1_000_000;

/// Every sensor the demo can fly; `None` leaves one out.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoSensors {
    pub imu: Option<ImuConfig>,
    pub doppler: Option<DopplerConfig>,
    pub altimeter: Option<AltimeterConfig>,
    pub star_tracker: Option<StarTrackerConfig>,
    pub sun_sensor: Option<SunSensorConfig>,
    pub nav_fix: Option<NavFixConfig>,
    pub lidar: Option<LidarConfig>,
    /// Scanning 2-D LIDARs (the seed paper's slope stripes).
    pub lidar_stripes: Vec<LidarStripeConfig>,
    pub camera: Option<CameraConfig>,
}

/// A sensor id from a literal of this file.
fn demo_id(id: &'static str) -> SensorId {
    match SensorId::new(id) {
        Ok(id) => id,
        // The literals below are valid ids; `default_ids_are_valid` checks each of them.
        Err(e) => unreachable!("demo sensor id {id:?}: {e}"),
    }
}

impl DemoSensors {
    /// Every sensor's frame rate times `factor` (periods divided by it, at least 1 ns): a load
    /// test at `factor` times the nominal rates.
    pub fn scale_rates(&mut self, factor: f64) {
        let scale = |p: &mut u64| {
            *p = ((*p as f64 / factor).round() as u64).max(1);
        };
        if let Some(c) = &mut self.imu {
            scale(&mut c.period_ns);
        }
        if let Some(c) = &mut self.doppler {
            scale(&mut c.period_ns);
        }
        if let Some(c) = &mut self.altimeter {
            scale(&mut c.period_ns);
        }
        if let Some(c) = &mut self.star_tracker {
            scale(&mut c.period_ns);
        }
        if let Some(c) = &mut self.sun_sensor {
            scale(&mut c.period_ns);
        }
        if let Some(c) = &mut self.nav_fix {
            scale(&mut c.period_ns);
        }
        if let Some(c) = &mut self.lidar {
            scale(&mut c.period_ns);
        }
        for c in &mut self.lidar_stripes {
            scale(&mut c.period_ns);
        }
        if let Some(c) = &mut self.camera {
            scale(&mut c.period_ns);
        }
    }
}

impl Default for DemoSensors {
    fn default() -> Self {
        DemoSensors {
            imu: Some(ImuConfig {
                id: demo_id("imu0"),
                period_ns: 5 * MS,
                gyro_sigma_rad_s: 1e-4,
                accel_sigma_m_s2: 2e-3,
                // A tactical-grade unit: ~2 deg/h turn-on, ~1 deg/h instability; ~50 ug and
                // ~10 ug for the accelerometer.
                gyro_turn_on_bias_rad_s: 1e-5,
                gyro_bias_instability_rad_s: 5e-6,
                gyro_bias_tau_s: 300.0,
                accel_turn_on_bias_m_s2: 5e-4,
                accel_bias_instability_m_s2: 1e-4,
                accel_bias_tau_s: 300.0,
            }),
            doppler: Some(DopplerConfig {
                id: demo_id("doppler0"),
                period_ns: 50 * MS,
                carrier_hz: 35.75e9,
                off_nadir_rad: 30.0_f64.to_radians(),
                beam_azimuths_rad: vec![
                    45.0_f64.to_radians(),
                    135.0_f64.to_radians(),
                    225.0_f64.to_radians(),
                ],
                shift_sigma_hz: 5.0,
                quality: 0.95,
                max_range_m: 5000.0,
            }),
            altimeter: Some(AltimeterConfig {
                id: demo_id("alt0"),
                period_ns: 50 * MS,
                beam_direction_body: UnitVector3::new_normalize(Vector3::new(0.0, 0.0, -1.0)),
                range_sigma_m: 0.05,
                max_range_m: 2000.0,
            }),
            star_tracker: Some(StarTrackerConfig {
                id: demo_id("star0"),
                period_ns: 200 * MS,
                sigma_rad: 5e-5,
                // Looking up and 30 deg off the body z axis toward +y (port).
                boresight_body: UnitVector3::new_normalize(Vector3::new(0.0, 0.5, 0.866)),
                sun_exclusion_rad: 35.0_f64.to_radians(),
                // A polar site: the Earth low over the northern horizon.
                earth_direction_map: Some(UnitVector3::new_normalize(Vector3::new(
                    0.0, 0.996, 0.087,
                ))),
                earth_exclusion_rad: 20.0_f64.to_radians(),
            }),
            sun_sensor: Some(SunSensorConfig {
                id: demo_id("sun0"),
                period_ns: 200 * MS,
                sigma_rad: 2e-4,
            }),
            nav_fix: Some(NavFixConfig {
                id: demo_id("nav0"),
                period_ns: 1000 * MS,
                sigma_m: Vector3::new(5.0, 5.0, 5.0),
            }),
            lidar: Some(LidarConfig {
                id: demo_id("lidar0"),
                period_ns: 500 * MS,
                rows: 64,
                cols: 64,
                horizontal_fov_rad: 20.0_f64.to_radians(),
                vertical_fov_rad: 20.0_f64.to_radians(),
                extrinsics: nadir_mount(Vector3::new(0.0, 0.0, -0.5)),
                range_sigma_m: 0.05,
                max_range_m: 1500.0,
                dropout_probability: 0.01,
            }),
            // Two Hokuyo-type scanners, 10 Hz, 121 rays over 60 deg cross-track, leaning 15 deg
            // fore and aft.
            lidar_stripes: [("stripe0", 15.0_f64), ("stripe1", -15.0)]
                .into_iter()
                .map(|(id, tilt_deg)| LidarStripeConfig {
                    id: demo_id(id),
                    period_ns: 100 * MS,
                    beams: 121,
                    fov_rad: 60.0_f64.to_radians(),
                    extrinsics: tilted_stripe_mount(
                        tilt_deg.to_radians(),
                        Vector3::new(0.0, 0.0, -0.5),
                    ),
                    range_sigma_m: 0.03,
                    max_range_m: 1500.0,
                    dropout_probability: 0.01,
                })
                .collect(),
            // 1 Hz without cast shadows keeps the demo in real time on two cores: a 256 x 256
            // frame is ~65k analytic-terrain ray marches (~0.4 CPU-s in release); shadow rays
            // would add ~1.7 CPU-s a frame (see the `demo_sensor_timing` test).
            camera: Some(CameraConfig {
                id: demo_id("cam0"),
                period_ns: 1000 * MS,
                width: 256,
                height: 256,
                horizontal_fov_rad: 45.0_f64.to_radians(),
                extrinsics: nadir_mount(Vector3::new(0.2, 0.0, -0.5)),
                // A level plain of mean albedo (0.12) under the 8 deg sun reads about 42 DN;
                // walls turned toward the sun reach several times that.
                gain_dn: 2500.0,
                electrons_per_dn: 10.0,
                read_noise_dn: 1.0,
                max_range_m: 5000.0,
                reflectance: Reflectance::LunarLambert,
                cast_shadows: false,
                bit_depth: 8,
            }),
        }
    }
}

impl DemoSensors {
    /// The configured sensors, in a fixed order (IMU, Doppler, altimeter, star tracker, sun
    /// sensor, navigation fix, flash LIDAR, LIDAR stripes, camera).
    pub fn models(&self) -> Vec<SensorModel> {
        let mut out = Vec::with_capacity(8);
        out.extend(
            self.imu
                .clone()
                .map(|c| SensorModel::Imu(c, ImuBias::default())),
        );
        out.extend(self.doppler.clone().map(SensorModel::Doppler));
        out.extend(self.altimeter.clone().map(SensorModel::Altimeter));
        out.extend(self.star_tracker.clone().map(SensorModel::StarTracker));
        out.extend(self.sun_sensor.clone().map(SensorModel::SunSensor));
        out.extend(self.nav_fix.clone().map(SensorModel::NavFix));
        out.extend(self.lidar.clone().map(SensorModel::Lidar));
        out.extend(
            self.lidar_stripes
                .iter()
                .cloned()
                .map(SensorModel::LidarStripe),
        );
        out.extend(self.camera.clone().map(SensorModel::Camera));
        out
    }

    /// (id, kind, period in ns) of every configured sensor, in [`DemoSensors::models`] order.
    pub fn sensor_list(&self) -> Vec<(SensorId, SensorKind, u64)> {
        self.models()
            .iter()
            .map(|m| (m.id().clone(), m.kind(), m.period_ns()))
            .collect()
    }

    /// The suite without the two imaging sensors (cheap, for tests and quick runs).
    pub fn without_imaging(self) -> Self {
        DemoSensors {
            lidar: None,
            lidar_stripes: Vec::new(),
            camera: None,
            ..self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_the_rates_divides_every_period() {
        let nominal = DemoSensors::default();
        let mut fast = nominal.clone();
        fast.scale_rates(2.0);
        let periods = |s: &DemoSensors| -> Vec<u64> {
            let mut p = vec![
                s.imu.as_ref().map_or(0, |c| c.period_ns),
                s.camera.as_ref().map_or(0, |c| c.period_ns),
                s.lidar.as_ref().map_or(0, |c| c.period_ns),
            ];
            p.extend(s.lidar_stripes.iter().map(|c| c.period_ns));
            p
        };
        for (n, f) in periods(&nominal).into_iter().zip(periods(&fast)) {
            assert!(n > 0);
            assert_eq!(f, n / 2, "{n} -> {f}");
        }
    }

    #[test]
    fn default_ids_are_valid() {
        for id in [
            "imu0", "doppler0", "alt0", "star0", "sun0", "nav0", "lidar0", "stripe0", "stripe1",
            "cam0",
        ] {
            assert!(SensorId::new(id).is_ok(), "{id}");
        }
    }

    #[test]
    fn default_list_has_the_demo_rates() {
        let list = DemoSensors::default().sensor_list();
        let want = [
            ("imu0", SensorKind::Imu, 200),
            ("doppler0", SensorKind::Doppler, 20),
            ("alt0", SensorKind::Altimeter, 20),
            ("star0", SensorKind::StarTracker, 5),
            ("sun0", SensorKind::SunSensor, 5),
            ("nav0", SensorKind::NavFix, 1),
            ("lidar0", SensorKind::Lidar, 2),
            ("stripe0", SensorKind::Lidar, 10),
            ("stripe1", SensorKind::Lidar, 10),
            ("cam0", SensorKind::Camera, 1),
        ];
        assert_eq!(list.len(), want.len());
        for ((id, kind, period), (want_id, want_kind, hz)) in list.iter().zip(want) {
            assert_eq!(id.as_str(), want_id);
            assert_eq!(*kind, want_kind);
            assert_eq!(*period, 1_000_000_000 / hz);
        }
        assert_eq!(
            DemoSensors::default().without_imaging().sensor_list().len(),
            6
        );
    }
}
