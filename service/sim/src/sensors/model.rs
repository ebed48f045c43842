//! One configured sensor of any kind, behind one interface for the driver.

use pinpoint_core::frame::Payload;
use pinpoint_core::sensor::{SensorId, SensorKind};
use rand_chacha::ChaCha8Rng;

use super::imu::ImuBias;
use super::{
    AltimeterConfig, CameraConfig, DopplerConfig, ImuConfig, LidarConfig, LidarStripeConfig,
    NavFixConfig, StarTrackerConfig, SunSensorConfig,
};
use crate::descent::TruthState;
use crate::scene::Scene;

#[derive(Debug, Clone, PartialEq)]
pub enum SensorModel {
    /// The IMU carries its biases from sample to sample.
    Imu(ImuConfig, ImuBias),
    Doppler(DopplerConfig),
    Altimeter(AltimeterConfig),
    StarTracker(StarTrackerConfig),
    SunSensor(SunSensorConfig),
    NavFix(NavFixConfig),
    Lidar(LidarConfig),
    LidarStripe(LidarStripeConfig),
    Camera(CameraConfig),
}

impl SensorModel {
    pub fn id(&self) -> &SensorId {
        match self {
            SensorModel::Imu(c, _) => &c.id,
            SensorModel::Doppler(c) => &c.id,
            SensorModel::Altimeter(c) => &c.id,
            SensorModel::StarTracker(c) => &c.id,
            SensorModel::SunSensor(c) => &c.id,
            SensorModel::NavFix(c) => &c.id,
            SensorModel::Lidar(c) => &c.id,
            SensorModel::LidarStripe(c) => &c.id,
            SensorModel::Camera(c) => &c.id,
        }
    }

    pub fn kind(&self) -> SensorKind {
        match self {
            SensorModel::Imu(..) => SensorKind::Imu,
            SensorModel::Doppler(_) => SensorKind::Doppler,
            SensorModel::Altimeter(_) => SensorKind::Altimeter,
            SensorModel::StarTracker(_) => SensorKind::StarTracker,
            SensorModel::SunSensor(_) => SensorKind::SunSensor,
            SensorModel::NavFix(_) => SensorKind::NavFix,
            SensorModel::Lidar(_) | SensorModel::LidarStripe(_) => SensorKind::Lidar,
            SensorModel::Camera(_) => SensorKind::Camera,
        }
    }

    /// Time between measurements, ns; 0 means the sensor never measures.
    pub fn period_ns(&self) -> u64 {
        match self {
            SensorModel::Imu(c, _) => c.period_ns,
            SensorModel::Doppler(c) => c.period_ns,
            SensorModel::Altimeter(c) => c.period_ns,
            SensorModel::StarTracker(c) => c.period_ns,
            SensorModel::SunSensor(c) => c.period_ns,
            SensorModel::NavFix(c) => c.period_ns,
            SensorModel::Lidar(c) => c.period_ns,
            SensorModel::LidarStripe(c) => c.period_ns,
            SensorModel::Camera(c) => c.period_ns,
        }
    }

    /// The measurement at `truth`, or None when the sensor has nothing to report then.
    pub fn measure(
        &mut self,
        scene: &Scene,
        truth: &TruthState,
        rng: &mut ChaCha8Rng,
    ) -> Option<Payload> {
        Some(match self {
            SensorModel::Imu(c, bias) => Payload::Imu(c.measure(truth, bias, rng)),
            SensorModel::Doppler(c) => Payload::Doppler(c.measure(scene, truth, rng)?),
            SensorModel::Altimeter(c) => Payload::Altimeter(c.measure(scene, truth, rng)?),
            SensorModel::StarTracker(c) => Payload::StarTracker(c.measure(scene, truth, rng)?),
            SensorModel::SunSensor(c) => Payload::SunSensor(c.measure(scene, truth, rng)),
            SensorModel::NavFix(c) => Payload::NavFix(c.measure(truth, rng)),
            SensorModel::Lidar(c) => Payload::Lidar(c.measure(scene, truth, rng)),
            SensorModel::LidarStripe(c) => Payload::Lidar(c.measure(scene, truth, rng)),
            SensorModel::Camera(c) => Payload::Camera(c.measure(scene, truth, rng)),
        })
    }
}
