//! Sensor models: each turns the lander's truth (and the scene) into the domain frames of
//! `pinpoint_core::frame`, with seeded noise.
//!
//! One file per sensor kind; [`DemoSensors`] is the demo's suite and [`SensorModel`] puts any
//! of them behind one interface for the driver.

mod altimeter;
mod camera;
mod demo_sensors;
mod doppler;
mod imu;
mod lidar;
mod lidar_stripe;
mod model;
mod nav_fix;
mod star_tracker;
mod sun_sensor;

pub use altimeter::AltimeterConfig;
pub use camera::CameraConfig;
pub use demo_sensors::DemoSensors;
pub use doppler::{DopplerConfig, along_beam_velocity_m_s, two_way_shift_hz};
pub use imu::{ImuBias, ImuConfig};
pub use lidar::LidarConfig;
pub use lidar_stripe::{LidarStripeConfig, tilted_stripe_mount};
pub use model::SensorModel;
pub use nav_fix::NavFixConfig;
pub use star_tracker::StarTrackerConfig;
pub use sun_sensor::SunSensorConfig;
