//! The state estimator stage: validated frames in, [`LanderState`] out.
//!
//! It owns the two filters and the measurement models and decides what feeds what:
//!
//! - IMU: propagates the attitude filter ([`AttitudeFilter`]) with the gyro and the navigation
//!   filter ([`NavFilter`]) with the specific force, both over the interval since the previous
//!   sample with the mean of its two end samples; gravity is the lunar point mass at the
//!   filter's position (at the map origin until a position is known).
//! - Star tracker: attitude update (the first fix initialises the filter). Sun sensor: vector
//!   update against the configured sun direction in the map frame.
//! - Doppler: a velocity solution ([`doppler::solve_epoch`]) with the navigation filter's
//!   prediction as prior (so a faulty beam can be singled out even with three beams), then a
//!   body-frame velocity update; the first solution initialises the velocity.
//! - Altimeter: the slant range becomes the height above the ground along gravity; with a DEM
//!   (see [`StateEstimator::process_with_dem`]) the height above the DEM cell under the
//!   lander, which also updates the navigation filter's vertical position.
//! - Navigation fix: position update (the first one initialises the position).
//! - Camera: optical flow against the camera's previous frame ([`super::flow`]) gives the
//!   camera's velocity over the pair, which becomes the body origin's velocity at the frame
//!   (lever arm and half the interval's acceleration taken off) and a body-frame velocity
//!   update beside Doppler's; and a time to contact that needs neither the altimeter nor the
//!   filter. Both are in [`LanderState`] as `flow_velocity_map_m_s` and
//!   `flow_time_to_contact_s`; the camera's health says why when flow gives nothing.
//! - LIDAR: a range image gives the ground slope by a plane fit; point scans are the seed
//!   paper's stripes, and the newest two from different sensors give the slope by the two-line
//!   method. Both need the pose.
//!
//! - Static accelerometer cross-check: while the lander is unaccelerated (the navigation
//!   filter's speed at most `static_max_speed_m_s`, and the newest `STATIC_WINDOW` IMU samples
//!   steady by [`gravity::is_static`]), the mean specific force is compared with `−Rᵀ g` for
//!   the filtered attitude and the point-mass gravity ([`gravity::check_specific_force`]). A
//!   pass marks the body-frame gravity direction `gravity_model_accel_checked`; a failure makes
//!   the IMU degraded with the angle and magnitude found, for as long as it lasts.
//!
//! Frames are taken in time order (the pipeline drains its queues that way); an update at time
//! `t` applies to the state of the newest IMU sample, at most one IMU period older.
//!
//! Health: staleness comes from [`LatestMeasurements`]; on top of it each sensor's newest frame
//! may have made it degraded (a gated update, an excluded beam, no redundancy) or failed (a
//! rejected measurement), with the reason.

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{Isometry3, Matrix3, Translation3, UnitVector3, Vector3};

use super::altimeter::{self, AltimeterLimits, SlantRange};
use super::attitude::{AttitudeFilter, AttitudeFilterConfig, UpdateOutcome};
use super::doppler::{self, DopplerSolverConfig, SolutionStatus, VelocityPrior};
use super::flow::{self, FlowConfig, FlowOutcome, FlowStage};
use super::gravity;
use super::lander::{
    Estimate, HealthStatus, LanderState, ScalarEstimate, SensorHealth, SlopeEstimate, Unavailable,
    VectorEstimate,
};
use super::latest::{LatestMeasurements, SensorSpec};
use super::nav::{NavFilter, NavFilterConfig};
use super::slope::{self, FitConfig};
use super::ttc::{self, TtcConfig};
use crate::frame::{CameraImage, Frame, ImuSample, LidarData, LidarScan, Payload};
use crate::sensor::SensorId;

/// The noise of the sensors and the tuning of the estimators.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorConfig {
    pub attitude: AttitudeFilterConfig,
    pub nav: NavFilterConfig,
    /// Per-axis white noise of one gyro sample, rad/s (for the angular-rate sigma).
    pub gyro_sigma_rad_s: f64,
    pub doppler: DopplerSolverConfig,
    /// 1-sigma of one Doppler shift, Hz.
    pub doppler_shift_sigma_hz: f64,
    /// 1-sigma of one altimeter slant range, m.
    pub altimeter_range_sigma_m: f64,
    pub altimeter: AltimeterLimits,
    /// 1-sigma of the sun sensor, rad.
    pub sun_sensor_sigma_rad: f64,
    /// Unit vector toward the sun, map frame (from the ephemeris at the mission time).
    pub sun_direction_map: UnitVector3<f64>,
    pub slope_fit: FitConfig,
    /// Two stripes further apart in time than this are not paired, ns.
    pub stripe_pair_max_gap_ns: u64,
    pub ttc: TtcConfig,
    /// When an IMU window counts as unaccelerated, for the static gravity cross-check.
    pub static_limits: gravity::StaticLimits,
    /// The static cross-check applies only below this filtered speed, m/s.
    pub static_max_speed_m_s: f64,
    pub gravity_check: gravity::GravityCheckLimits,
    /// Optical flow from the camera.
    pub flow: FlowConfig,
}

impl Default for EstimatorConfig {
    /// Matched to the simulator's default sensor suite and sun (azimuth 120 deg, elevation
    /// 8 deg).
    fn default() -> Self {
        EstimatorConfig {
            attitude: AttitudeFilterConfig::default(),
            nav: NavFilterConfig::default(),
            gyro_sigma_rad_s: 1e-4,
            doppler: DopplerSolverConfig::default(),
            doppler_shift_sigma_hz: 5.0,
            altimeter_range_sigma_m: 0.05,
            altimeter: AltimeterLimits::default(),
            sun_sensor_sigma_rad: 2e-4,
            sun_direction_map: direction_from_azimuth_elevation(
                120.0_f64.to_radians(),
                8.0_f64.to_radians(),
            ),
            slope_fit: FitConfig::default(),
            stripe_pair_max_gap_ns: 250_000_000,
            ttc: TtcConfig::default(),
            static_limits: gravity::StaticLimits::default(),
            static_max_speed_m_s: 0.2,
            gravity_check: gravity::GravityCheckLimits::default(),
            flow: FlowConfig::default(),
        }
    }
}

/// Unit vector of a direction given by its azimuth (from map east toward north) and its
/// elevation above the east-north plane, rad.
pub fn direction_from_azimuth_elevation(azimuth_rad: f64, elevation_rad: f64) -> UnitVector3<f64> {
    let (se, ce) = elevation_rad.sin_cos();
    let (sa, ca) = azimuth_rad.sin_cos();
    UnitVector3::new_normalize(Vector3::new(ce * ca, ce * sa, se))
}

/// Why an estimator cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimatorConfigError {
    #[error("attitude filter: {0}")]
    Attitude(#[from] super::attitude::ConfigError),
    #[error("navigation filter: {0}")]
    Nav(#[from] super::nav::NavConfigError),
    #[error("{field} must be finite and positive, got {value}")]
    NotPositive { field: &'static str, value: f64 },
}

/// What the newest frame of a sensor did to its health (on top of staleness).
#[derive(Debug, Clone, PartialEq)]
struct Finding {
    t_ns: u64,
    status: HealthStatus,
    reason: String,
}

/// An altitude measurement, kept to be carried forward with the vertical velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
struct AltitudeFix {
    t_ns: u64,
    height_m: f64,
    sigma_m: f64,
    source: &'static str,
}

/// IMU samples of the static cross-check window (0.5 s at 200 Hz).
const STATIC_WINDOW: usize = 100;
/// The cross-check runs every this many IMU samples.
const STATIC_CHECK_EVERY: usize = 20;

/// The static accelerometer cross-check: the newest IMU samples and the newest verdict.
#[derive(Debug, Clone, Default)]
struct StaticCheck {
    window: VecDeque<ImuSample>,
    since_check: usize,
    /// The newest verdict while the lander is static; None when it is not (or not known).
    verdict: Option<gravity::GravityCheck>,
}

/// The stage: filters, the newest derived measurements, and sensor findings.
/// What a camera frame's optical flow needs from the estimator at the frame (see
/// [`StateEstimator::defer_camera`]): the arguments of [`FlowStage::process`] besides the image,
/// and what applying its outcome needs.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowRequest {
    pub t_ns: u64,
    pub sensor: SensorId,
    /// The attitude at the frame (None: the attitude filter has none yet).
    pub body_to_map: Option<nalgebra::UnitQuaternion<f64>>,
    /// The camera's height above the ground and its sigma, m (None: unknown).
    pub height: Option<(f64, f64)>,
    pub down_map: Vector3<f64>,
    /// The camera's offset from the body origin, body frame, m.
    pub camera_offset_body_m: Vector3<f64>,
}

#[derive(Debug, Clone)]
pub struct StateEstimator {
    config: EstimatorConfig,
    attitude: AttitudeFilter,
    nav: NavFilter,
    latest: LatestMeasurements,
    last_imu: Option<(u64, ImuSample)>,
    altitude: Option<AltitudeFix>,
    slope: Option<(u64, SlopeEstimate)>,
    stripes: BTreeMap<SensorId, (u64, Vec<Vector3<f64>>)>,
    findings: BTreeMap<SensorId, Finding>,
    static_check: StaticCheck,
    flow: FlowStage,
}

impl StateEstimator {
    pub fn new(
        config: EstimatorConfig,
        sensors: Vec<SensorSpec>,
    ) -> Result<Self, EstimatorConfigError> {
        if let Some((field, value)) = super::first_not_positive(&[
            ("gyro_sigma_rad_s", config.gyro_sigma_rad_s),
            ("doppler_shift_sigma_hz", config.doppler_shift_sigma_hz),
            ("altimeter_range_sigma_m", config.altimeter_range_sigma_m),
            ("sun_sensor_sigma_rad", config.sun_sensor_sigma_rad),
            ("static_max_speed_m_s", config.static_max_speed_m_s),
        ]) {
            return Err(EstimatorConfigError::NotPositive { field, value });
        }
        let flow = FlowStage::new(config.flow.clone());
        Ok(StateEstimator {
            attitude: AttitudeFilter::new(config.attitude.clone())?,
            nav: NavFilter::new(config.nav.clone())?,
            config,
            latest: LatestMeasurements::new(sensors),
            last_imu: None,
            altitude: None,
            slope: None,
            stripes: BTreeMap::new(),
            findings: BTreeMap::new(),
            static_check: StaticCheck::default(),
            flow,
        })
    }

    pub fn attitude_filter(&self) -> &AttitudeFilter {
        &self.attitude
    }

    pub fn nav_filter(&self) -> &NavFilter {
        &self.nav
    }

    /// Takes one frame, without a DEM.
    pub fn process(&mut self, frame: &Frame) {
        self.process_with_dem(frame, &|_, _| None);
    }

    /// Takes one frame; `dem(east_m, north_m)` gives the fused terrain elevation where there is
    /// one (used by the altimeter).
    pub fn process_with_dem(&mut self, frame: &Frame, dem: &dyn Fn(f64, f64) -> Option<f64>) {
        let t = frame.header.t_ns;
        let id = &frame.header.sensor_id;
        self.latest.update(frame);
        let finding = match &frame.payload {
            Payload::Imu(sample) => self.imu(t, sample),
            Payload::StarTracker(fix) => {
                let outcome = self
                    .attitude
                    .update_star_tracker(&fix.attitude, fix.sigma_rad);
                outcome_finding(outcome.map_err(|e| e.to_string()), "star fix")
            }
            Payload::SunSensor(sun) => {
                let outcome = self.attitude.update_vector(
                    &sun.sun_direction_body,
                    &self.config.sun_direction_map,
                    self.config.sun_sensor_sigma_rad,
                );
                outcome_finding(outcome.map_err(|e| e.to_string()), "sun vector")
            }
            Payload::Doppler(epoch) => self.doppler(epoch),
            Payload::Altimeter(range) => self.altimeter(t, range, dem),
            Payload::NavFix(fix) => {
                let outcome = self.nav.update_position(&fix.position_map_m, &fix.sigma_m);
                outcome_finding(outcome.map_err(|e| e.to_string()), "nav fix")
            }
            Payload::Lidar(scan) => self.lidar(t, id, scan),
            Payload::Camera(image) => self.camera(t, id, image),
        };
        self.record_finding(id, t, finding);
    }

    /// Keeps (or clears) what a sensor's newest frame said about its health.
    fn record_finding(&mut self, id: &SensorId, t: u64, finding: Option<(HealthStatus, String)>) {
        match finding {
            Some((status, reason)) => {
                self.findings.insert(
                    id.clone(),
                    Finding {
                        t_ns: t,
                        status,
                        reason,
                    },
                );
            }
            None => {
                self.findings.remove(id);
            }
        }
    }

    /// Takes a camera frame whose optical flow runs elsewhere (a worker thread, so that the
    /// tracking does not hold up the frames behind it): the frame is counted as for
    /// [`StateEstimator::process`] and the request for [`FlowStage::process`] is returned; hand
    /// the outcome to [`StateEstimator::finish_camera`]. None for a frame that is not a camera
    /// frame (it is processed as usual).
    pub fn defer_camera(&mut self, frame: &Frame) -> Option<FlowRequest> {
        let Payload::Camera(image) = &frame.payload else {
            self.process(frame);
            return None;
        };
        self.latest.update(frame);
        Some(self.flow_request(frame.header.t_ns, &frame.header.sensor_id, image))
    }

    /// Applies the optical flow of a camera frame taken by [`StateEstimator::defer_camera`]:
    /// the velocity updates the filter (carried from the frame to the filter's newest IMU time
    /// by the acceleration), the time to contact and the camera's health are set.
    pub fn finish_camera(&mut self, request: &FlowRequest, outcome: FlowOutcome) {
        if let FlowOutcome::Tracked(fix) = &outcome {
            self.flow.set_latest((**fix).clone());
        }
        let finding = self.apply_flow(request, outcome);
        self.record_finding(&request.sensor, request.t_ns, finding);
    }

    fn imu(&mut self, t: u64, sample: &ImuSample) -> Option<(HealthStatus, String)> {
        let finite = sample
            .angular_rate_body_rad_s
            .iter()
            .chain(sample.specific_force_body_m_s2.iter())
            .all(|v| v.is_finite());
        if !finite {
            return Some((
                HealthStatus::Failed,
                "non-finite IMU sample rejected".into(),
            ));
        }
        let previous = self.last_imu.replace((t, sample.clone()));
        let (t0, s0) = previous?;
        if t <= t0 {
            return None;
        }
        let dt = (t - t0) as f64 * 1e-9;
        let rate = 0.5 * (s0.angular_rate_body_rad_s + sample.angular_rate_body_rad_s);
        let force = 0.5 * (s0.specific_force_body_m_s2 + sample.specific_force_body_m_s2);
        let before = self.attitude.attitude();
        if self.attitude.is_initialised()
            && let Err(e) = self.attitude.propagate(&rate, dt)
        {
            return Some((HealthStatus::Failed, format!("gyro sample rejected: {e}")));
        }
        // The attitude at the middle of the step.
        let mid = before
            .zip(self.attitude.attitude())
            .map(|(a, b)| a.slerp(&b, 0.5))?;
        let position = self.nav.position_map_m().unwrap_or_else(Vector3::zeros);
        let g = gravity::gravity_map_m_s2(&position).ok()?;
        if self.nav.velocity_known()
            && let Err(e) = self.nav.propagate(&force, &mid, &g, dt)
        {
            return Some((
                HealthStatus::Failed,
                format!("accelerometer sample rejected: {e}"),
            ));
        }
        self.static_cross_check(sample, &g);
        match &self.static_check.verdict {
            Some(check) if !check.passes => Some((
                HealthStatus::Degraded,
                format!(
                    "static accelerometer cross-check failed: specific force {:.3} deg from \
                     -g (limit {:.3} deg), {:.4} m/s^2 against {:.4} m/s^2",
                    check.angle_rad.to_degrees(),
                    self.config.gravity_check.max_angle_rad.to_degrees(),
                    check.measured_magnitude_m_s2,
                    check.predicted_magnitude_m_s2
                ),
            )),
            _ => None,
        }
    }

    /// Adds the sample to the static window and, every few samples, runs the cross-check when
    /// the lander is unaccelerated; clears the verdict when it is not.
    fn static_cross_check(&mut self, sample: &ImuSample, gravity_map_m_s2: &Vector3<f64>) {
        let check = &mut self.static_check;
        if check.window.len() == STATIC_WINDOW {
            check.window.pop_front();
        }
        check.window.push_back(sample.clone());
        check.since_check += 1;
        if check.since_check < STATIC_CHECK_EVERY || check.window.len() < STATIC_WINDOW {
            return;
        }
        check.since_check = 0;
        let slow = self
            .nav
            .velocity_map_m_s()
            .is_some_and(|v| v.norm() <= self.config.static_max_speed_m_s);
        let steady = gravity::ImuWindowStats::from_samples(check.window.make_contiguous())
            .ok()
            .filter(|stats| gravity::is_static(stats, &self.config.static_limits));
        check.verdict = match (slow, steady, self.attitude.attitude()) {
            (true, Some(stats), Some(q)) => gravity::check_specific_force(
                &stats.mean_specific_force_body_m_s2,
                &q,
                gravity_map_m_s2,
                &self.config.gravity_check,
            )
            .ok(),
            _ => None,
        };
    }

    fn doppler(&mut self, epoch: &crate::frame::DopplerEpoch) -> Option<(HealthStatus, String)> {
        let Some(q) = self.attitude.attitude() else {
            return Some((
                HealthStatus::Degraded,
                "not used yet: no attitude to take the velocity to the map frame".into(),
            ));
        };
        let prior = self
            .nav
            .velocity_body_m_s(&q)
            .map(|(velocity_body_m_s, covariance)| VelocityPrior {
                velocity_body_m_s,
                covariance,
            });
        let solution = match doppler::solve_epoch(
            epoch,
            self.config.doppler_shift_sigma_hz,
            prior.as_ref(),
            &self.config.doppler,
        ) {
            Ok(s) => s,
            Err(e) => return Some((HealthStatus::Failed, e.to_string())),
        };
        // The prior only serves fault detection: the filter takes the beams themselves (one
        // radial velocity each), or the solution when it has no velocity yet (no prior then),
        // so no information is counted twice.
        let mut gated = Vec::new();
        if prior.is_none() {
            match self.nav.update_velocity_body(
                &solution.velocity_body_m_s,
                &solution.covariance,
                &q,
            ) {
                Err(e) => return Some((HealthStatus::Failed, e.to_string())),
                Ok(UpdateOutcome::Gated { nis, threshold }) => {
                    gated.push(format!(
                        "velocity solution gated: NIS {nis:.1} > {threshold:.1}"
                    ));
                }
                Ok(_) => {}
            }
        } else {
            for &i in &solution.used {
                let Some(Ok(beam)) = epoch.beams.get(i).map(|b| {
                    doppler::BeamMeasurement::from_frame_beam(b, self.config.doppler_shift_sigma_hz)
                }) else {
                    continue;
                };
                let direction = UnitVector3::new_normalize(beam.direction_body);
                match self.nav.update_radial_velocity(
                    &direction,
                    beam.radial_velocity_m_s,
                    beam.sigma_m_s,
                    &q,
                ) {
                    Err(e) => return Some((HealthStatus::Failed, format!("beam {i}: {e}"))),
                    Ok(UpdateOutcome::Gated { nis, threshold }) => {
                        gated.push(format!("beam {i} gated: NIS {nis:.1} > {threshold:.1}"));
                    }
                    Ok(_) => {}
                }
            }
        }
        let mut reasons: Vec<String> = solution
            .excluded
            .iter()
            .map(|b| format!("beam {} excluded: {}", b.index, b.reason))
            .collect();
        if let SolutionStatus::Degraded(why) = &solution.status {
            reasons.push(why.to_string());
        }
        reasons.extend(gated);
        (!reasons.is_empty()).then(|| (HealthStatus::Degraded, reasons.join("; ")))
    }

    /// Optical flow against the camera's previous frame; its velocity updates the filter.
    fn camera(
        &mut self,
        t: u64,
        id: &SensorId,
        image: &CameraImage,
    ) -> Option<(HealthStatus, String)> {
        let request = self.flow_request(t, id, image);
        let outcome = self.flow.process(
            t,
            id,
            image,
            request.body_to_map.as_ref(),
            request.height,
            &request.down_map,
        );
        self.apply_flow(&request, outcome)
    }

    /// What the flow of a camera frame at `t` needs from the filters at that frame.
    fn flow_request(&self, t: u64, id: &SensorId, image: &CameraImage) -> FlowRequest {
        let q = self.attitude.attitude();
        let down = self.down_map();
        // The camera's own height: the altimeter's height carried to this frame, less the
        // camera's offset below the body origin.
        let height = match (self.altitude_at(t), q) {
            (Ok(h), Some(q)) => {
                let offset_down = (q * image.extrinsics.translation.vector).dot(&down);
                Some((h.value - offset_down, h.sigma.unwrap_or(0.0)))
            }
            _ => None,
        };
        FlowRequest {
            t_ns: t,
            sensor: id.clone(),
            body_to_map: q,
            height,
            down_map: down,
            camera_offset_body_m: image.extrinsics.translation.vector,
        }
    }

    /// The flow's outcome into the filter (see [`StateEstimator::camera`]).
    fn apply_flow(
        &mut self,
        request: &FlowRequest,
        outcome: FlowOutcome,
    ) -> Option<(HealthStatus, String)> {
        let down = request.down_map;
        let fix = match outcome {
            FlowOutcome::Disabled | FlowOutcome::Started(_) => return None,
            FlowOutcome::Unusable(reason) => return Some((HealthStatus::Degraded, reason)),
            FlowOutcome::Tracked(fix) => *fix,
        };
        let motion = match &fix.motion {
            Ok(m) => m,
            Err(e) => return Some((HealthStatus::Degraded, format!("optical flow: {e}"))),
        };
        if !fix.has_height {
            return Some((
                HealthStatus::Degraded,
                "optical flow: no height above the ground yet, velocity not metric (time to \
                 contact only)"
                    .into(),
            ));
        }
        let (Some(q), Some((imu_t, imu))) = (self.attitude.attitude(), &self.last_imu) else {
            return None;
        };
        let imu_t = *imu_t;
        let rate = self
            .attitude
            .corrected_rate_rad_s(&imu.angular_rate_body_rad_s)
            .unwrap_or(imu.angular_rate_body_rad_s);
        let position = self.nav.position_map_m().unwrap_or_else(Vector3::zeros);
        let bias = self.nav.accel_bias_m_s2().unwrap_or_else(Vector3::zeros);
        let acceleration = gravity::gravity_map_m_s2(&position)
            .map(|g| q * (imu.specific_force_body_m_s2 - bias) + g)
            .unwrap_or_else(|_| Vector3::zeros());
        let at_frame = flow::body_velocity_at_end(
            &motion.velocity_map_m_s,
            &q,
            &rate,
            &request.camera_offset_body_m,
            &acceleration,
            fix.dt_s,
        );
        // Applied after the frame (flow run off-thread): carried to the newest IMU time.
        let late_s = imu_t.saturating_sub(request.t_ns) as f64 * 1e-9;
        let velocity_map = at_frame + acceleration * late_s;
        // The flow's time to contact divides by the pair's mean descent rate; under braking
        // that trails the rate at the frame by half the interval's acceleration.
        let mean_down = motion.velocity_map_m_s.dot(&down);
        let end_down = mean_down + acceleration.dot(&down) * 0.5 * fix.dt_s;
        let min_rate = self.config.flow.ego.min_descent_rate_m_s;
        let at_frame = match motion.time_to_contact_s {
            Some((ttc, sigma)) if mean_down > min_rate && end_down > min_rate => {
                let k = mean_down / end_down;
                Ok((ttc * k, sigma * k))
            }
            _ => Err(format!(
                "not descending at the camera frame: descent rate {end_down:.3} m/s is at or \
                 below {min_rate} m/s"
            )),
        };
        self.flow.set_time_to_contact_at_frame(at_frame);
        let (v_body, cov_body) =
            flow::to_body(&velocity_map, &motion.velocity_covariance_m2_s2, &q);
        match self.nav.update_velocity_body(&v_body, &cov_body, &q) {
            Err(e) => Some((HealthStatus::Failed, format!("optical flow velocity: {e}"))),
            Ok(UpdateOutcome::Gated { nis, threshold }) => Some((
                HealthStatus::Degraded,
                format!("optical flow velocity gated: NIS {nis:.1} > {threshold:.1}"),
            )),
            Ok(_) => None,
        }
    }

    fn altimeter(
        &mut self,
        t: u64,
        frame: &crate::frame::AltimeterRange,
        dem: &dyn Fn(f64, f64) -> Option<f64>,
    ) -> Option<(HealthStatus, String)> {
        let range = match SlantRange::from_frame(frame, self.config.altimeter_range_sigma_m) {
            Ok(r) => r,
            Err(e) => return Some((HealthStatus::Failed, e.to_string())),
        };
        let attitude = match self.attitude.estimate() {
            Ok(a) => a,
            Err(u) => {
                return Some((
                    HealthStatus::Degraded,
                    format!("not used yet: {}", u.reason),
                ));
            }
        };
        if let Some(position) = self.nav.position_map_m() {
            let limits = &self.config.altimeter;
            if let Ok(h) = altimeter::height_above_dem(
                &range,
                &frame.beam_direction_body,
                &attitude,
                &position,
                dem,
                limits,
            ) {
                self.altitude = Some(AltitudeFix {
                    t_ns: t,
                    height_m: h.agl_m,
                    sigma_m: h.sigma_m,
                    source: "altimeter_dem",
                });
                let ground = dem(position.x, position.y);
                if let Some(ground) = ground
                    && let Err(e) = self
                        .nav
                        .update_height_above_ground(h.agl_m, h.sigma_m, ground)
                {
                    return Some((HealthStatus::Failed, e.to_string()));
                }
                return None;
            }
        }
        let down = UnitVector3::new_normalize(self.down_map());
        match altimeter::height_along_gravity(
            &range,
            &frame.beam_direction_body,
            &attitude,
            &down,
            &self.config.altimeter,
        ) {
            Ok(h) => {
                self.altitude = Some(AltitudeFix {
                    t_ns: t,
                    height_m: h.height_m,
                    sigma_m: h.sigma_m,
                    source: "altimeter",
                });
                None
            }
            Err(e) => Some((HealthStatus::Failed, e.to_string())),
        }
    }

    fn lidar(&mut self, t: u64, id: &SensorId, scan: &LidarScan) -> Option<(HealthStatus, String)> {
        let pose = match self.pose_body_to_map() {
            Ok(p) => p,
            Err(u) => {
                return Some((
                    HealthStatus::Degraded,
                    format!("slope not computed: {}", u.reason),
                ));
            }
        };
        let points = slope::scan_points_map(scan, &pose);
        let fit = match &scan.data {
            LidarData::RangeImage { .. } => {
                slope::slope_from_point_cloud(&points, &self.config.slope_fit)
            }
            LidarData::Points(_) => {
                let max_gap = self.config.stripe_pair_max_gap_ns;
                let partner = self
                    .stripes
                    .iter()
                    .filter(|(other, (t0, _))| *other != id && t.saturating_sub(*t0) <= max_gap)
                    .max_by_key(|(_, (t0, _))| *t0)
                    .map(|(_, (_, pts))| pts.clone());
                self.stripes.insert(id.clone(), (t, points.clone()));
                match partner {
                    Some(other) => {
                        slope::slope_from_stripes(&other, &points, &self.config.slope_fit)
                    }
                    None => return None,
                }
            }
        };
        match fit {
            Ok(s) => {
                self.slope = Some((t, s));
                None
            }
            Err(e) => Some((HealthStatus::Degraded, format!("slope not computed: {e}"))),
        }
    }

    /// Unit vector of gravity (down), map frame, at the filter's position (the map origin's
    /// until one is known).
    fn down_map(&self) -> Vector3<f64> {
        let position = self.nav.position_map_m().unwrap_or_else(Vector3::zeros);
        gravity::gravity_map_m_s2(&position)
            .ok()
            .and_then(|g| g.try_normalize(1e-12))
            .unwrap_or_else(|| -Vector3::z())
    }

    /// The filtered body -> map pose, when both position and attitude are known.
    pub fn pose_body_to_map(&self) -> Estimate<Isometry3<f64>> {
        match (self.nav.position_map_m(), self.attitude.attitude()) {
            (Some(p), Some(q)) => Ok(Isometry3::from_parts(Translation3::from(p), q)),
            (None, Some(_)) => Err(Unavailable::new(
                "no pose yet: the navigation filter has no position (needs a nav fix and a Doppler velocity)",
            )),
            (_, None) => Err(Unavailable::new(
                "no pose yet: the attitude filter is not initialised (needs a star tracker fix)",
            )),
        }
    }

    fn health(&self, now_t_ns: u64) -> Vec<SensorHealth> {
        self.latest
            .health(now_t_ns)
            .into_iter()
            .map(|mut h| {
                if let Some(f) = self.findings.get(&h.sensor_id)
                    && h.status == HealthStatus::Ok
                    && h.last_t_ns == Some(f.t_ns)
                {
                    h.status = f.status;
                    h.reason = f.reason.clone();
                }
                h
            })
            .collect()
    }

    /// The state at the newest frame's time.
    pub fn state(&self) -> LanderState {
        let Some(now) = self.latest.newest_t_ns() else {
            return LanderState::empty("no frame accepted yet", self.health(0));
        };
        let mut state = LanderState::empty("not estimated", self.health(now));
        state.t_ns = now;
        state.attitude = self.attitude.estimate();
        state.position_map_m = self.nav.position_estimate();
        state.velocity_map_m_s = self.nav.velocity_estimate();
        state.velocity_body_m_s = match (self.attitude.attitude(), self.nav.velocity_known()) {
            (Some(q), true) => match self.nav.velocity_body_m_s(&q) {
                Some((value, covariance)) => Ok(VectorEstimate {
                    value,
                    covariance: Some(covariance),
                    source: "nav_ekf",
                }),
                None => Err(Unavailable::new("no velocity estimate yet")),
            },
            (None, _) => Err(Unavailable::new(
                "no attitude yet to take the velocity to the body frame",
            )),
            (_, false) => Err(Unavailable::new(
                "no velocity yet: needs a Doppler velocity solution",
            )),
        };
        state.angular_rate_body_rad_s = match &self.last_imu {
            None => Err(Unavailable::new("no IMU sample accepted yet")),
            Some((_, sample)) => {
                let noise = Matrix3::identity() * self.config.gyro_sigma_rad_s.powi(2);
                Ok(
                    match (
                        self.attitude
                            .corrected_rate_rad_s(&sample.angular_rate_body_rad_s),
                        self.attitude.bias_covariance(),
                    ) {
                        (Some(value), Some(bias)) => VectorEstimate {
                            value,
                            covariance: Some(bias + noise),
                            source: "imu_bias_corrected",
                        },
                        _ => VectorEstimate {
                            value: sample.angular_rate_body_rad_s,
                            covariance: Some(noise),
                            source: "imu",
                        },
                    },
                )
            }
        };
        state.altitude_agl_m = self.altitude_at(now);
        state.gravity_direction_map = match self.nav.position_map_m() {
            None => Err(Unavailable::new(
                "no position yet to evaluate lunar gravity at",
            )),
            Some(p) => {
                gravity::gravity_direction_map(&p, self.nav.position_covariance_m2().as_ref())
                    .map_err(|e| Unavailable::new(e.to_string()))
            }
        };
        state.gravity_direction_body = match (&state.gravity_direction_map, &state.attitude) {
            (Ok(g), Ok(a)) => gravity::gravity_direction_body(g, a)
                .map(|mut g| {
                    if self.static_check.verdict.as_ref().is_some_and(|c| c.passes) {
                        g.source = "gravity_model_accel_checked";
                    }
                    g
                })
                .map_err(|e| Unavailable::new(e.to_string())),
            (Err(u), _) | (_, Err(u)) => Err(u.clone()),
        };
        state.time_to_contact_s = ttc::time_to_contact(
            &state.altitude_agl_m,
            &state.velocity_map_m_s,
            &self.config.ttc,
        );
        (state.flow_velocity_map_m_s, state.flow_time_to_contact_s) = self.flow_estimates(now);
        state.ground_slope = match &self.slope {
            Some((_, s)) => Ok(s.clone()),
            None => Err(Unavailable::new(
                "no ground slope yet: needs two LIDAR stripes or a flash LIDAR frame, and a pose",
            )),
        };
        state
    }

    /// The newest optical-flow velocity and time to contact (not carried forward: they are the
    /// values at the newest camera frame, whose time `LanderState::t_ns` may be after).
    fn flow_estimates(&self, now: u64) -> (Estimate<VectorEstimate>, Estimate<ScalarEstimate>) {
        let not_yet = |what: &str| {
            if self.flow.config().enabled {
                Unavailable::new(format!(
                    "no {what} from optical flow yet: needs two camera frames"
                ))
            } else {
                Unavailable::new("optical flow is disabled in the configuration")
            }
        };
        let Some(fix) = self.flow.latest() else {
            return (Err(not_yet("velocity")), Err(not_yet("time to contact")));
        };
        let age_s = now.saturating_sub(fix.t_ns) as f64 * 1e-9;
        if age_s > self.flow.config().max_gap_s {
            let stale = Unavailable::new(format!(
                "the newest optical-flow solution is {age_s:.1} s old"
            ));
            return (Err(stale.clone()), Err(stale));
        }
        let motion = match &fix.motion {
            Ok(m) => m,
            Err(e) => {
                let u = Unavailable::new(format!("optical flow: {e}"));
                return (Err(u.clone()), Err(u));
            }
        };
        let velocity = if fix.has_height {
            Ok(VectorEstimate {
                value: motion.velocity_map_m_s,
                covariance: Some(motion.velocity_covariance_m2_s2),
                source: "optical_flow",
            })
        } else {
            Err(Unavailable::new(
                "no height above the ground at the first frame: the flow velocity is not metric",
            ))
        };
        let ttc = match (
            &fix.time_to_contact_at_frame,
            motion.time_to_contact_s,
            &motion.ttc_unavailable,
        ) {
            (Some(Ok((value, sigma))), _, _) => Ok(ScalarEstimate {
                value: *value,
                sigma: Some(*sigma),
                source: "optical_flow",
            }),
            (Some(Err(why)), _, _) => Err(Unavailable::new(why.clone())),
            // No metric velocity or acceleration to carry the rate to the frame: the pair's
            // mean rate, which is said in the source.
            (None, Some((value, sigma)), _) => Ok(ScalarEstimate {
                value,
                sigma: Some(sigma),
                source: "optical_flow_mean_rate",
            }),
            (None, None, Some(why)) => Err(Unavailable::new(why.clone())),
            (None, None, None) => Err(Unavailable::new("no time to contact from optical flow")),
        };
        (velocity, ttc)
    }

    /// The newest altimeter height carried forward to `now` with the vertical velocity.
    fn altitude_at(&self, now: u64) -> Estimate<ScalarEstimate> {
        let Some(fix) = self.altitude else {
            return Err(Unavailable::new(
                "no altitude yet: needs an altimeter range and an attitude",
            ));
        };
        let dt = now.saturating_sub(fix.t_ns) as f64 * 1e-9;
        if dt == 0.0 {
            return Ok(ScalarEstimate {
                value: fix.height_m,
                sigma: Some(fix.sigma_m),
                source: fix.source,
            });
        }
        let down = self.down_map();
        match (
            self.nav.velocity_map_m_s(),
            self.nav.velocity_covariance_m2_s2(),
        ) {
            (Some(v), Some(c)) => {
                let descent = v.dot(&down);
                let var = (down.transpose() * c * down).x.max(0.0);
                Ok(ScalarEstimate {
                    value: fix.height_m - descent * dt,
                    sigma: Some((fix.sigma_m.powi(2) + var * dt * dt).sqrt()),
                    source: fix.source,
                })
            }
            _ => Err(Unavailable::new(format!(
                "the newest altimeter range is {dt:.3} s old and there is no velocity to carry it forward"
            ))),
        }
    }
}

/// A health finding from an update's outcome: failed on a rejected input, degraded when gated.
fn outcome_finding(
    outcome: Result<UpdateOutcome, String>,
    what: &str,
) -> Option<(HealthStatus, String)> {
    match outcome {
        Err(e) => Some((HealthStatus::Failed, format!("{what} rejected: {e}"))),
        Ok(UpdateOutcome::Gated { nis, threshold }) => Some((
            HealthStatus::Degraded,
            format!("{what} gated: NIS {nis:.1} > {threshold:.1}"),
        )),
        Ok(_) => None,
    }
}
