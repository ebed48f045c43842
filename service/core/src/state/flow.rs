//! Optical flow as a second source of velocity and time to contact, beside Doppler and the
//! altimeter.
//!
//! Each camera frame is tracked against the previous one of the same camera: a grid of points
//! by pyramidal Lucas-Kanade ([`crate::vision::lk`]) with the forward-backward check, then
//! [`crate::vision::ego::surface_motion`] turns the tracks, the camera's rotation at both frames
//! (attitude filter × camera extrinsics), the height above the ground at the first frame and
//! the down direction into the camera's mean velocity over the interval (map frame) and the
//! time to contact at the second frame. The time to contact needs no height (it is the ratio of
//! distance to closing speed, which the image measures by itself); the velocity does, and is
//! unavailable without one.
//!
//! The stage keeps the previous frame's pyramid, so each frame's pyramid is built once. A pair
//! further apart than `max_gap_s`, or of two sizes, starts over from the new frame.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::frame::CameraImage;
use crate::sensor::SensorId;
use crate::vision::ego::{EgoInput, EgoParams, SurfaceMotion, surface_motion};
use crate::vision::features::grid_points;
use crate::vision::lk::{self, LkParams};
use crate::vision::{GrayImage, Pyramid};

/// Settings of the flow stage.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowConfig {
    /// Run optical flow on camera frames.
    pub enabled: bool,
    /// Points tracked: a grid this many pixels apart.
    pub grid_step_px: usize,
    pub lk: LkParams,
    pub ego: EgoParams,
    /// Frames further apart than this are not paired, s.
    pub max_gap_s: f64,
    /// Added to the velocity's sigma on each axis before the filter takes it, as a fraction
    /// of the speed and in m/s: the fit's covariance covers the tracking noise, not the
    /// local-plane model (relief, the altimeter spot against the footprint's mean), which on
    /// simulated descents errs by up to about 1.5 % of the speed.
    pub model_sigma_fraction: f64,
    pub model_sigma_m_s: f64,
}

impl Default for FlowConfig {
    fn default() -> Self {
        FlowConfig {
            enabled: true,
            grid_step_px: 16,
            lk: LkParams {
                forward_backward_px: Some(0.5),
                ..LkParams::default()
            },
            ego: EgoParams::default(),
            max_gap_s: 2.0,
            model_sigma_fraction: 0.01,
            model_sigma_m_s: 0.02,
        }
    }
}

/// What one camera frame gave.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowFix {
    /// Mission time of the second frame of the pair, ns.
    pub t_ns: u64,
    pub dt_s: f64,
    pub points: usize,
    pub tracked: usize,
    /// The solution, or why there is none.
    pub motion: Result<SurfaceMotion, String>,
    /// Whether the velocity is metric (a height was known at the first frame).
    pub has_height: bool,
    /// The time to contact at the second frame with the pair's mean descent rate carried to
    /// it (half the interval's acceleration), when the estimator could (a metric velocity and
    /// an acceleration), or why there is none; `None` when not tried.
    pub time_to_contact_at_frame: Option<Result<(f64, f64), String>>,
}

/// The previous frame of the camera being tracked.
#[derive(Debug, Clone)]
struct PreviousFrame {
    t_ns: u64,
    sensor: SensorId,
    size: (usize, usize),
    pyramid: Pyramid,
    camera_to_map: UnitQuaternion<f64>,
    height: Option<(f64, f64)>,
}

/// The stage: the previous frame and the newest result.
#[derive(Debug, Clone)]
pub struct FlowStage {
    config: FlowConfig,
    previous: Option<PreviousFrame>,
    latest: Option<FlowFix>,
}

/// What the stage did with a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum FlowOutcome {
    /// Disabled in the configuration.
    Disabled,
    /// The first frame (or the first after a gap): kept for the next one.
    Started(String),
    /// A pair was tracked; the fix says what came of it.
    Tracked(Box<FlowFix>),
    /// The frame cannot be used (bad image, no attitude), with the reason.
    Unusable(String),
}

impl FlowStage {
    pub fn new(config: FlowConfig) -> Self {
        FlowStage {
            config,
            previous: None,
            latest: None,
        }
    }

    pub fn config(&self) -> &FlowConfig {
        &self.config
    }

    /// The newest pair's result.
    pub fn latest(&self) -> Option<&FlowFix> {
        self.latest.as_ref()
    }

    /// Replaces the newest pair's result (a pair tracked by another stage: see
    /// `StateEstimator::finish_camera`).
    pub fn set_latest(&mut self, fix: FlowFix) {
        self.latest = Some(fix);
    }

    /// Records the newest pair's time to contact at its second frame (see
    /// [`FlowFix::time_to_contact_at_frame`]).
    pub fn set_time_to_contact_at_frame(&mut self, value: Result<(f64, f64), String>) {
        if let Some(fix) = self.latest.as_mut() {
            fix.time_to_contact_at_frame = Some(value);
        }
    }

    /// Takes one camera frame at `t_ns`. `body_to_map` is the attitude at that time (None
    /// when the attitude filter has none), `height` the height above the ground and its
    /// sigma, m (None when unknown), `down_map` the unit down direction.
    pub fn process(
        &mut self,
        t_ns: u64,
        sensor: &SensorId,
        image: &CameraImage,
        body_to_map: Option<&UnitQuaternion<f64>>,
        height: Option<(f64, f64)>,
        down_map: &Vector3<f64>,
    ) -> FlowOutcome {
        if !self.config.enabled {
            return FlowOutcome::Disabled;
        }
        let Some(body_to_map) = body_to_map else {
            self.previous = None;
            return FlowOutcome::Unusable(
                "optical flow not used: no attitude yet to derotate the frames".into(),
            );
        };
        let gray = match GrayImage::from_camera("camera image", image) {
            Ok(g) => g,
            Err(e) => return FlowOutcome::Unusable(format!("optical flow: {e}")),
        };
        let camera_to_map = body_to_map * image.extrinsics.rotation;
        let pyramid = lk::pyramid_for(&gray, &self.config.lk);
        let current = PreviousFrame {
            t_ns,
            sensor: sensor.clone(),
            size: (gray.width(), gray.height()),
            pyramid,
            camera_to_map,
            height,
        };
        let outcome = match self.previous.take() {
            None => FlowOutcome::Started("optical flow: first frame, kept for the next".into()),
            Some(previous) => self.track_pair(&previous, &current, image, down_map),
        };
        if let FlowOutcome::Tracked(fix) = &outcome {
            self.latest = Some((**fix).clone());
        }
        self.previous = Some(current);
        outcome
    }

    /// Tracks `previous` into `current` (the frame `image` just made) and solves the motion.
    fn track_pair(
        &self,
        previous: &PreviousFrame,
        current: &PreviousFrame,
        image: &CameraImage,
        down_map: &Vector3<f64>,
    ) -> FlowOutcome {
        let t_ns = current.t_ns;
        let dt_s = t_ns.saturating_sub(previous.t_ns) as f64 * 1e-9;
        if previous.sensor != current.sensor {
            return FlowOutcome::Started(format!(
                "optical flow: camera changed from {} to {}, starting over",
                previous.sensor, current.sensor
            ));
        }
        if previous.size != current.size {
            return FlowOutcome::Started(format!(
                "optical flow: frame size changed from {}x{} to {}x{}, starting over",
                previous.size.0, previous.size.1, current.size.0, current.size.1
            ));
        }
        if !(dt_s > 0.0 && dt_s <= self.config.max_gap_s) {
            return FlowOutcome::Started(format!(
                "optical flow: {dt_s:.3} s since the previous frame (more than {} s or none), \
                 starting over",
                self.config.max_gap_s
            ));
        }
        let points = grid_points(current.size.0, current.size.1, self.config.grid_step_px);
        let tracks = match lk::track(
            &previous.pyramid,
            &current.pyramid,
            &points,
            &self.config.lk,
        ) {
            Ok(t) => t,
            Err(e) => return FlowOutcome::Unusable(format!("optical flow: {e}")),
        };
        let tracked = tracks.iter().filter(|t| t.is_tracked()).count();
        // Without a height the geometry is solved at a nominal 1 m: the time to contact is
        // right (it does not depend on the height), the velocity is not metric and is dropped.
        let (h, sigma) = previous.height.unwrap_or((1.0, 0.0));
        let input = EgoInput {
            tracks: &tracks,
            intrinsics: &image.intrinsics,
            camera_to_map0: &previous.camera_to_map,
            camera_to_map1: &current.camera_to_map,
            down_map,
            height_above_ground_m: h,
            height_sigma_m: previous.height.map(|_| sigma),
            dt_s,
        };
        let (fraction, floor) = (
            self.config.model_sigma_fraction,
            self.config.model_sigma_m_s,
        );
        let motion = surface_motion(&input, &self.config.ego)
            .map(|mut m| {
                let sigma = fraction * m.velocity_map_m_s.norm() + floor;
                m.velocity_covariance_m2_s2 += Matrix3::identity() * sigma * sigma;
                m
            })
            .map_err(|e| e.to_string());
        let fix = FlowFix {
            t_ns,
            dt_s,
            points: points.len(),
            tracked,
            motion,
            has_height: previous.height.is_some(),
            time_to_contact_at_frame: None,
        };
        FlowOutcome::Tracked(Box::new(fix))
    }
}

/// The body origin's velocity at the second frame from the camera's mean velocity over the
/// pair: less the lever-arm term `R (ω × r)` of the camera's offset `r` (body frame), plus half
/// the interval's acceleration (the mean velocity is the one at mid-interval).
pub fn body_velocity_at_end(
    camera_velocity_map_m_s: &Vector3<f64>,
    body_to_map: &UnitQuaternion<f64>,
    angular_rate_body_rad_s: &Vector3<f64>,
    camera_offset_body_m: &Vector3<f64>,
    acceleration_map_m_s2: &Vector3<f64>,
    dt_s: f64,
) -> Vector3<f64> {
    camera_velocity_map_m_s - body_to_map * angular_rate_body_rad_s.cross(camera_offset_body_m)
        + acceleration_map_m_s2 * (0.5 * dt_s)
}

/// A map-frame velocity and covariance taken to the body frame.
pub fn to_body(
    velocity_map_m_s: &Vector3<f64>,
    covariance_map: &Matrix3<f64>,
    body_to_map: &UnitQuaternion<f64>,
) -> (Vector3<f64>, Matrix3<f64>) {
    let r = body_to_map.to_rotation_matrix().into_inner();
    (
        r.transpose() * velocity_map_m_s,
        r.transpose() * covariance_map * r,
    )
}
