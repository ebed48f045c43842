//! Position and velocity in the map frame: an extended Kalman filter driven by the IMU's
//! specific force, corrected by Doppler velocity, altimeter height and navigation fixes.
//!
//! # Model
//!
//! - State (9): position `p` (m, map frame: local east-north-up at the landing target),
//!   velocity `v` (m/s, map frame), accelerometer bias `b_a` (m/s^2, body frame).
//! - Strapdown: `a_map = R (f_body - b_a) + g_map`, with `R` the body -> map attitude and
//!   `g_map` the gravity at the lander, both given by the caller on every step (the attitude
//!   from the attitude filter, held constant over the step: pass the attitude at the middle of
//!   the step where it is at hand; the one at its end rotates `f` by `ω dt / 2`). With `f` and
//!   `R` constant over `dt`: `p ← p + v dt + a dt²/2`, `v ← v + a dt`.
//! - The state is additive (the error of `p`, `v`, `b_a` is a plain difference), so an error-state
//!   formulation would be the same filter: this is a plain EKF whose only nonlinearity is the
//!   body <-> map rotation in the bias and velocity models. The attitude is not a state here:
//!   the attitude filter's error (~1e-5 rad with a star tracker) moves `a_map` by `|f| δθ`
//!   (~2e-5 m/s^2 hovering), well inside the accelerometer bias budget the bias state absorbs.
//! - Noise: white accelerometer noise of density `accel_vrw_m_s_sqrt_s` (a per-sample sigma `σ`
//!   at period `T` is `σ √T`) and a bias random walk of density `accel_bias_rw_m_s2_sqrt_s`
//!   (from a Gauss-Markov instability `σ_bi, τ`: `σ_bi √(2/τ)`). The discrete process noise is
//!   the exact one of the per-axis chain `p' = v, v' = -β + w_v, β' = w_b` with `β = R b_a`
//!   held over the step.
//!
//! # Measurements
//!
//! - [`NavFilter::update_velocity_body`]: a Doppler velocity solution in the body frame with its
//!   3x3 covariance, `h = Rᵀ v`.
//! - [`NavFilter::update_radial_velocity`]: one Doppler beam, `z = u_body · v_body` (positive
//!   when the lander moves along the beam, toward the ground it points at), `h = (R u)ᵀ v`.
//! - [`NavFilter::update_height_above_ground`]: `z = p_z - ground_elevation_m`, the caller
//!   giving the elevation of the terrain under the lander (0, or from a DEM).
//! - [`NavFilter::update_position`]: a navigation fix with per-axis sigma.
//!
//! Every update is gated on its NIS with a chi-square quantile ([`GateLevel`]); a gated one
//! leaves the state unchanged and is counted. Joseph form; after every step the covariance is
//! symmetrised and checked by Cholesky, and repaired (and counted) if that fails. Inputs are
//! checked first; a rejected one returns a typed error and changes nothing.
//!
//! # What is available when
//!
//! - Nothing until the first Doppler velocity solution ([`NavFilter::update_velocity_body`]):
//!   propagation and single beams are refused with `VelocityNotInitialised`.
//! - Velocity (and the bias prior) from the first velocity solution; position still unknown:
//!   the filter propagates velocity, altimeter updates are refused with
//!   `PositionNotInitialised`.
//! - Position from the first navigation fix. A fix taken while the velocity is unknown is held
//!   only until the next propagation (it cannot be carried forward without a velocity).
//! - Unknown blocks are kept out of the covariance: zero cross-covariance and a unit
//!   placeholder on the diagonal that no accessor reports.

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, UnitVector3, Vector3};
use thiserror::Error;

use super::attitude::{GateLevel, KalmanResult, NumericalFailure, UpdateOutcome};
use super::attitude::{ensure_spd, kalman_update};
use super::lander::{Estimate, ScalarEstimate, Unavailable, VectorEstimate};

type Vector9 = SVector<f64, 9>;
type Matrix9 = SMatrix<f64, 9, 9>;

/// Offsets of the blocks in the state.
const POS: usize = 0;
const VEL: usize = 3;
const BIAS: usize = 6;

/// Smallest and largest measurement sigma accepted (m or m/s).
pub const MIN_SIGMA: f64 = 1e-6;
pub const MAX_SIGMA: f64 = 1e6;
const UNIT_NORM_TOLERANCE: f64 = 1e-6;

/// Noise model and limits of the navigation filter.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavFilterConfig {
    /// Accelerometer white noise density (velocity random walk), m/s/√s.
    pub accel_vrw_m_s_sqrt_s: f64,
    /// Accelerometer bias random walk density, m/s^2/√s.
    pub accel_bias_rw_m_s2_sqrt_s: f64,
    /// Per-axis sigma of the accelerometer bias before any measurement, m/s^2.
    pub initial_accel_bias_sigma_m_s2: f64,
    /// Largest time step `propagate` accepts, s.
    pub max_dt_s: f64,
    /// Largest specific force or gravity magnitude accepted, m/s^2.
    pub max_acceleration_m_s2: f64,
    /// Largest speed a velocity measurement may give, m/s.
    pub max_speed_m_s: f64,
    /// Largest distance from the map origin a position or height may give, m.
    pub max_distance_m: f64,
    pub gate: GateLevel,
}

impl NavFilterConfig {
    /// From an accelerometer data sheet in the simulator's terms: white noise `sigma_m_s2` per
    /// sample at `sample_period_s`, turn-on bias sigma, Gauss-Markov instability (`sigma`, `tau`).
    pub fn from_accel_spec(
        sigma_m_s2: f64,
        sample_period_s: f64,
        turn_on_bias_m_s2: f64,
        bias_instability_m_s2: f64,
        bias_tau_s: f64,
    ) -> Self {
        NavFilterConfig {
            accel_vrw_m_s_sqrt_s: sigma_m_s2 * sample_period_s.sqrt(),
            accel_bias_rw_m_s2_sqrt_s: bias_instability_m_s2 * (2.0 / bias_tau_s).sqrt(),
            initial_accel_bias_sigma_m_s2: turn_on_bias_m_s2.hypot(bias_instability_m_s2),
            max_dt_s: 1.0,
            max_acceleration_m_s2: 100.0,
            max_speed_m_s: 5000.0,
            max_distance_m: 1e7,
            gate: GateLevel::P9999,
        }
    }

    fn validate(&self) -> Result<(), NavConfigError> {
        if let Some((field, value)) = super::first_not_positive(&[
            ("accel_vrw_m_s_sqrt_s", self.accel_vrw_m_s_sqrt_s),
            ("accel_bias_rw_m_s2_sqrt_s", self.accel_bias_rw_m_s2_sqrt_s),
            (
                "initial_accel_bias_sigma_m_s2",
                self.initial_accel_bias_sigma_m_s2,
            ),
            ("max_dt_s", self.max_dt_s),
            ("max_acceleration_m_s2", self.max_acceleration_m_s2),
            ("max_speed_m_s", self.max_speed_m_s),
            ("max_distance_m", self.max_distance_m),
        ]) {
            return Err(NavConfigError::NotPositive { field, value });
        }
        Ok(())
    }
}

impl Default for NavFilterConfig {
    /// Matched to the simulator's default IMU: 2e-3 m/s^2 per sample at 200 Hz, 5e-4 m/s^2
    /// turn-on bias, 1e-4 m/s^2 instability with tau = 300 s.
    fn default() -> Self {
        NavFilterConfig::from_accel_spec(2e-3, 0.005, 5e-4, 1e-4, 300.0)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum NavConfigError {
    #[error("{field} must be finite and positive, got {value}")]
    NotPositive { field: &'static str, value: f64 },
}

/// Why a propagation step was refused. The filter is left unchanged (but see
/// `VelocityNotInitialised`).
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum NavPropagateError {
    /// No velocity yet. A position held from a fix is dropped: it cannot be carried forward.
    #[error("navigation filter has no velocity yet: nothing to propagate")]
    VelocityNotInitialised,
    #[error("{what} is not finite")]
    NonFinite { what: &'static str },
    #[error("{what} of {value} m/s^2 exceeds the limit of {limit} m/s^2")]
    TooLarge {
        what: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("attitude quaternion has norm {norm}, not 1")]
    NotUnit { norm: f64 },
    #[error("time step {dt_s} s is not a positive finite number")]
    BadTimeStep { dt_s: f64 },
    #[error("time step {dt_s} s exceeds the limit of {max_dt_s} s")]
    TimeStepTooLarge { dt_s: f64, max_dt_s: f64 },
    #[error("propagation produced a non-finite state")]
    NumericalFailure,
}

/// Why a measurement was refused. The filter is left unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum NavMeasurementError {
    #[error("navigation filter has no position yet: no navigation fix")]
    PositionNotInitialised,
    #[error("navigation filter has no velocity yet: no Doppler velocity solution")]
    VelocityNotInitialised,
    #[error("{what} is not finite")]
    NonFinite { what: &'static str },
    #[error("{what} has norm {norm}, not 1")]
    NotUnit { what: &'static str, norm: f64 },
    #[error("sigma {sigma} is outside [{MIN_SIGMA}, {MAX_SIGMA}]")]
    SigmaOutOfRange { sigma: f64 },
    #[error("measurement covariance is not symmetric positive definite within range")]
    BadCovariance,
    #[error("{what} of {value} exceeds the limit of {limit}")]
    OutOfRange {
        what: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("innovation covariance is not positive definite")]
    NumericalFailure,
}

/// Event counts since the filter was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NavCounters {
    pub propagations: u64,
    pub velocity_updates: u64,
    pub radial_velocity_updates: u64,
    pub height_updates: u64,
    pub position_updates: u64,
    /// Valid measurements rejected by the gate.
    pub gated: u64,
    /// Inputs refused as invalid, not counting the not-initialised refusals.
    pub rejected_inputs: u64,
    /// Calls refused because position or velocity was not known yet.
    pub not_initialised: u64,
    /// Times the covariance had to be repaired to stay positive definite.
    pub covariance_repairs: u64,
}

/// The navigation EKF. See the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct NavFilter {
    config: NavFilterConfig,
    x: Vector9,
    p: Matrix9,
    position_known: bool,
    velocity_known: bool,
    counters: NavCounters,
}

/// Covariance floors of the repair: (1 mm)^2, (0.1 mm/s)^2, (1e-7 m/s^2)^2.
const POSITION_VAR_FLOOR_M2: f64 = 1e-6;
const VELOCITY_VAR_FLOOR_M2_S2: f64 = 1e-8;
const BIAS_VAR_FLOOR: f64 = 1e-14;

impl NavFilter {
    pub fn new(config: NavFilterConfig) -> Result<Self, NavConfigError> {
        config.validate()?;
        let mut p = Matrix9::identity();
        let bias_var = config.initial_accel_bias_sigma_m_s2.powi(2);
        p.fixed_view_mut::<3, 3>(BIAS, BIAS).fill_diagonal(bias_var);
        Ok(NavFilter {
            config,
            x: Vector9::zeros(),
            p,
            position_known: false,
            velocity_known: false,
            counters: NavCounters::default(),
        })
    }

    pub fn config(&self) -> &NavFilterConfig {
        &self.config
    }

    pub fn counters(&self) -> &NavCounters {
        &self.counters
    }

    /// Position and velocity both known.
    pub fn is_initialised(&self) -> bool {
        self.position_known && self.velocity_known
    }

    pub fn position_known(&self) -> bool {
        self.position_known
    }

    pub fn velocity_known(&self) -> bool {
        self.velocity_known
    }

    /// Propagates over `dt_s` with the measured specific force (bias included), the body -> map
    /// attitude over the step and the gravity at the lander in the map frame.
    pub fn propagate(
        &mut self,
        specific_force_body_m_s2: &Vector3<f64>,
        attitude_body_to_map: &UnitQuaternion<f64>,
        gravity_map_m_s2: &Vector3<f64>,
        dt_s: f64,
    ) -> Result<(), NavPropagateError> {
        let checked = self.check_propagation(
            specific_force_body_m_s2,
            attitude_body_to_map,
            gravity_map_m_s2,
            dt_s,
        );
        if let Err(e) = checked {
            self.counters.rejected_inputs += 1;
            return Err(e);
        }
        if !self.velocity_known {
            if self.position_known {
                self.position_known = false;
                clear_block(&mut self.p, &mut self.x, POS);
            }
            self.counters.not_initialised += 1;
            return Err(NavPropagateError::VelocityNotInitialised);
        }
        let r = attitude_body_to_map.to_rotation_matrix().into_inner();
        let bias = self.x.fixed_rows::<3>(BIAS).into_owned();
        let a = r * (specific_force_body_m_s2 - bias) + gravity_map_m_s2;
        let pos = self.x.fixed_rows::<3>(POS).into_owned();
        let vel = self.x.fixed_rows::<3>(VEL).into_owned();
        let mut x = self.x;
        x.fixed_rows_mut::<3>(POS)
            .copy_from(&(pos + vel * dt_s + a * (0.5 * dt_s * dt_s)));
        x.fixed_rows_mut::<3>(VEL).copy_from(&(vel + a * dt_s));

        let dt2 = dt_s * dt_s;
        let mut phi = Matrix9::identity();
        phi.fixed_view_mut::<3, 3>(POS, VEL).fill_diagonal(dt_s);
        phi.fixed_view_mut::<3, 3>(POS, BIAS)
            .copy_from(&(r * (-0.5 * dt2)));
        phi.fixed_view_mut::<3, 3>(VEL, BIAS)
            .copy_from(&(r * (-dt_s)));

        let qv = self.config.accel_vrw_m_s_sqrt_s.powi(2);
        let qb = self.config.accel_bias_rw_m_s2_sqrt_s.powi(2);
        let dt3 = dt2 * dt_s;
        let dt4 = dt3 * dt_s;
        let dt5 = dt4 * dt_s;
        let mut q = Matrix9::zeros();
        q.fixed_view_mut::<3, 3>(POS, POS)
            .fill_diagonal(qv * dt3 / 3.0 + qb * dt5 / 20.0);
        let qpv = qv * dt2 / 2.0 + qb * dt4 / 8.0;
        q.fixed_view_mut::<3, 3>(POS, VEL).fill_diagonal(qpv);
        q.fixed_view_mut::<3, 3>(VEL, POS).fill_diagonal(qpv);
        q.fixed_view_mut::<3, 3>(VEL, VEL)
            .fill_diagonal(qv * dt_s + qb * dt3 / 3.0);
        // Cross terms with the body-frame bias: cov(., b) = cov(., β) R.
        let qpb = r * (-qb * dt3 / 6.0);
        let qvb = r * (-qb * dt2 / 2.0);
        q.fixed_view_mut::<3, 3>(POS, BIAS).copy_from(&qpb);
        q.fixed_view_mut::<3, 3>(BIAS, POS)
            .copy_from(&qpb.transpose());
        q.fixed_view_mut::<3, 3>(VEL, BIAS).copy_from(&qvb);
        q.fixed_view_mut::<3, 3>(BIAS, VEL)
            .copy_from(&qvb.transpose());
        q.fixed_view_mut::<3, 3>(BIAS, BIAS)
            .fill_diagonal(qb * dt_s);

        let mut p = phi * self.p * phi.transpose() + q;
        if !self.position_known {
            clear_block(&mut p, &mut x, POS);
        }
        self.commit(x, p)
            .map_err(|NumericalFailure| NavPropagateError::NumericalFailure)?;
        self.counters.propagations += 1;
        Ok(())
    }

    /// A Doppler velocity solution in the body frame with its covariance ((m/s)^2, body frame).
    /// The first one initialises the velocity.
    pub fn update_velocity_body(
        &mut self,
        velocity_body_m_s: &Vector3<f64>,
        covariance_body_m2_s2: &Matrix3<f64>,
        attitude_body_to_map: &UnitQuaternion<f64>,
    ) -> Result<UpdateOutcome, NavMeasurementError> {
        let checked = check_vector(velocity_body_m_s, "velocity", self.config.max_speed_m_s)
            .and_then(|_| check_covariance(covariance_body_m2_s2))
            .and_then(|c| check_attitude(attitude_body_to_map).map(|r| (c, r)));
        let (cov, r) = self.count_rejection(checked)?;
        if !self.velocity_known {
            let mut x = self.x;
            let mut p = self.p;
            clear_block(&mut p, &mut x, VEL);
            x.fixed_rows_mut::<3>(VEL)
                .copy_from(&(r * velocity_body_m_s));
            p.fixed_view_mut::<3, 3>(VEL, VEL)
                .copy_from(&(r * cov * r.transpose()));
            self.commit(x, p)
                .map_err(|NumericalFailure| NavMeasurementError::NumericalFailure)?;
            self.velocity_known = true;
            return Ok(UpdateOutcome::Initialised);
        }
        let vel = self.x.fixed_rows::<3>(VEL).into_owned();
        let residual = velocity_body_m_s - r.transpose() * vel;
        let mut h = SMatrix::<f64, 3, 9>::zeros();
        h.fixed_view_mut::<3, 3>(0, VEL).copy_from(&r.transpose());
        let outcome = self.apply(&h, &cov, &residual)?;
        if matches!(outcome, UpdateOutcome::Applied { .. }) {
            self.counters.velocity_updates += 1;
        }
        Ok(outcome)
    }

    /// One Doppler beam: the velocity component along the beam, `u_body · v_body` (m/s,
    /// positive closing on the ground the beam points at), with its sigma.
    pub fn update_radial_velocity(
        &mut self,
        beam_direction_body: &UnitVector3<f64>,
        radial_velocity_m_s: f64,
        sigma_m_s: f64,
        attitude_body_to_map: &UnitQuaternion<f64>,
    ) -> Result<UpdateOutcome, NavMeasurementError> {
        let checked = check_direction(beam_direction_body, "beam direction")
            .and_then(|_| {
                check_scalar(
                    radial_velocity_m_s,
                    "radial velocity",
                    self.config.max_speed_m_s,
                )
            })
            .and_then(|_| check_sigma(sigma_m_s))
            .and_then(|_| check_attitude(attitude_body_to_map));
        let r = self.count_rejection(checked)?;
        if !self.velocity_known {
            self.counters.not_initialised += 1;
            return Err(NavMeasurementError::VelocityNotInitialised);
        }
        let u_map = r * beam_direction_body.into_inner();
        let vel = self.x.fixed_rows::<3>(VEL).into_owned();
        let residual = SVector::<f64, 1>::new(radial_velocity_m_s - u_map.dot(&vel));
        let mut h = SMatrix::<f64, 1, 9>::zeros();
        h.fixed_view_mut::<1, 3>(0, VEL)
            .copy_from(&u_map.transpose());
        let rm = SMatrix::<f64, 1, 1>::new(sigma_m_s * sigma_m_s);
        let outcome = self.apply(&h, &rm, &residual)?;
        if matches!(outcome, UpdateOutcome::Applied { .. }) {
            self.counters.radial_velocity_updates += 1;
        }
        Ok(outcome)
    }

    /// Height above the terrain under the lander, `p_z - ground_elevation_m`, with its sigma.
    pub fn update_height_above_ground(
        &mut self,
        height_m: f64,
        sigma_m: f64,
        ground_elevation_m: f64,
    ) -> Result<UpdateOutcome, NavMeasurementError> {
        let limit = self.config.max_distance_m;
        let checked = check_scalar(height_m, "height", limit)
            .and_then(|_| check_scalar(ground_elevation_m, "ground elevation", limit))
            .and_then(|_| check_sigma(sigma_m));
        self.count_rejection(checked)?;
        if !self.position_known {
            self.counters.not_initialised += 1;
            return Err(NavMeasurementError::PositionNotInitialised);
        }
        let predicted = self.up_m() - ground_elevation_m;
        let residual = SVector::<f64, 1>::new(height_m - predicted);
        let mut h = SMatrix::<f64, 1, 9>::zeros();
        h.fixed_view_mut::<1, 1>(0, POS + 2).fill(1.0);
        let rm = SMatrix::<f64, 1, 1>::new(sigma_m * sigma_m);
        let outcome = self.apply(&h, &rm, &residual)?;
        if matches!(outcome, UpdateOutcome::Applied { .. }) {
            self.counters.height_updates += 1;
        }
        Ok(outcome)
    }

    /// A navigation fix in the map frame with per-axis sigma. The first one initialises the
    /// position.
    pub fn update_position(
        &mut self,
        position_map_m: &Vector3<f64>,
        sigma_map_m: &Vector3<f64>,
    ) -> Result<UpdateOutcome, NavMeasurementError> {
        let checked = check_vector(position_map_m, "position", self.config.max_distance_m)
            .and_then(|_| {
                if sigma_map_m.iter().all(|s| s.is_finite()) {
                    Ok(())
                } else {
                    Err(NavMeasurementError::NonFinite { what: "sigma" })
                }
            })
            .and_then(|_| sigma_map_m.iter().try_for_each(|s| check_sigma(*s)));
        self.count_rejection(checked)?;
        let cov = Matrix3::from_diagonal(&sigma_map_m.component_mul(sigma_map_m));
        if !self.position_known {
            let mut x = self.x;
            let mut p = self.p;
            clear_block(&mut p, &mut x, POS);
            x.fixed_rows_mut::<3>(POS).copy_from(position_map_m);
            p.fixed_view_mut::<3, 3>(POS, POS).copy_from(&cov);
            self.commit(x, p)
                .map_err(|NumericalFailure| NavMeasurementError::NumericalFailure)?;
            self.position_known = true;
            return Ok(UpdateOutcome::Initialised);
        }
        let residual = position_map_m - self.x.fixed_rows::<3>(POS);
        let mut h = SMatrix::<f64, 3, 9>::zeros();
        h.fixed_view_mut::<3, 3>(0, POS).fill_diagonal(1.0);
        let outcome = self.apply(&h, &cov, &residual)?;
        if matches!(outcome, UpdateOutcome::Applied { .. }) {
            self.counters.position_updates += 1;
        }
        Ok(outcome)
    }

    /// Position in the map frame, m, once a fix has come.
    pub fn position_map_m(&self) -> Option<Vector3<f64>> {
        self.position_known
            .then(|| self.x.fixed_rows::<3>(POS).into_owned())
    }

    /// Position covariance, m^2.
    pub fn position_covariance_m2(&self) -> Option<Matrix3<f64>> {
        self.position_known
            .then(|| self.p.fixed_view::<3, 3>(POS, POS).into_owned())
    }

    /// Velocity in the map frame, m/s, once a velocity solution has come.
    pub fn velocity_map_m_s(&self) -> Option<Vector3<f64>> {
        self.velocity_known
            .then(|| self.x.fixed_rows::<3>(VEL).into_owned())
    }

    /// Velocity covariance in the map frame, (m/s)^2.
    pub fn velocity_covariance_m2_s2(&self) -> Option<Matrix3<f64>> {
        self.velocity_known
            .then(|| self.p.fixed_view::<3, 3>(VEL, VEL).into_owned())
    }

    /// Velocity in the body frame of the given attitude, m/s, and its covariance.
    pub fn velocity_body_m_s(
        &self,
        attitude_body_to_map: &UnitQuaternion<f64>,
    ) -> Option<(Vector3<f64>, Matrix3<f64>)> {
        let v = self.velocity_map_m_s()?;
        let c = self.velocity_covariance_m2_s2()?;
        let r = attitude_body_to_map.to_rotation_matrix().into_inner();
        Some((r.transpose() * v, r.transpose() * c * r))
    }

    /// The accelerometer bias estimate (body frame), m/s^2, once velocity is known.
    pub fn accel_bias_m_s2(&self) -> Option<Vector3<f64>> {
        self.velocity_known
            .then(|| self.x.fixed_rows::<3>(BIAS).into_owned())
    }

    /// Height above terrain at `ground_elevation_m`, m, with its sigma.
    pub fn height_above_ground_m(&self, ground_elevation_m: f64) -> Option<(f64, f64)> {
        self.position_known.then(|| {
            let var = self.p.fixed_view::<3, 3>(POS, POS).into_owned().m33;
            (self.up_m() - ground_elevation_m, var.max(0.0).sqrt())
        })
    }

    /// The full 9x9 covariance of `[p; v; b_a]`, once both position and velocity are known.
    pub fn covariance(&self) -> Option<Matrix9> {
        self.is_initialised().then_some(self.p)
    }

    /// Normalised estimation error squared of velocity against a truth (3 dof).
    pub fn nees_velocity(&self, truth_velocity_map_m_s: &Vector3<f64>) -> Option<f64> {
        let e = truth_velocity_map_m_s - self.velocity_map_m_s()?;
        let chol = self.velocity_covariance_m2_s2()?.cholesky()?;
        Some(e.dot(&chol.solve(&e)))
    }

    /// Normalised estimation error squared of position and velocity against a truth (6 dof).
    pub fn nees_position_velocity(
        &self,
        truth_position_map_m: &Vector3<f64>,
        truth_velocity_map_m_s: &Vector3<f64>,
    ) -> Option<f64> {
        if !self.is_initialised() {
            return None;
        }
        let mut e = SVector::<f64, 6>::zeros();
        e.fixed_rows_mut::<3>(0)
            .copy_from(&(truth_position_map_m - self.x.fixed_rows::<3>(POS)));
        e.fixed_rows_mut::<3>(3)
            .copy_from(&(truth_velocity_map_m_s - self.x.fixed_rows::<3>(VEL)));
        let c = self.p.fixed_view::<6, 6>(0, 0).into_owned();
        let chol = c.cholesky()?;
        Some(e.dot(&chol.solve(&e)))
    }

    /// Position as the lander state reports it.
    pub fn position_estimate(&self) -> Estimate<VectorEstimate> {
        match (self.position_map_m(), self.position_covariance_m2()) {
            (Some(value), Some(covariance)) => Ok(VectorEstimate {
                value,
                covariance: Some(covariance),
                source: "nav_ekf",
            }),
            _ => Err(Unavailable::new(
                "navigation filter has no position yet: no navigation fix with a known velocity",
            )),
        }
    }

    /// Map-frame velocity as the lander state reports it.
    pub fn velocity_estimate(&self) -> Estimate<VectorEstimate> {
        match (self.velocity_map_m_s(), self.velocity_covariance_m2_s2()) {
            (Some(value), Some(covariance)) => Ok(VectorEstimate {
                value,
                covariance: Some(covariance),
                source: "nav_ekf",
            }),
            _ => Err(Unavailable::new(
                "navigation filter has no velocity yet: no Doppler velocity solution",
            )),
        }
    }

    /// Height above ground as the lander state reports it.
    pub fn height_estimate(&self, ground_elevation_m: f64) -> Estimate<ScalarEstimate> {
        match self.height_above_ground_m(ground_elevation_m) {
            Some((value, sigma)) => Ok(ScalarEstimate {
                value,
                sigma: Some(sigma),
                source: "nav_ekf",
            }),
            None => Err(Unavailable::new(
                "navigation filter has no position yet: no navigation fix",
            )),
        }
    }

    /// The up component of the position state.
    fn up_m(&self) -> f64 {
        self.x.fixed_rows::<3>(POS).into_owned().z
    }

    fn check_propagation(
        &self,
        f: &Vector3<f64>,
        attitude: &UnitQuaternion<f64>,
        g: &Vector3<f64>,
        dt_s: f64,
    ) -> Result<(), NavPropagateError> {
        let limit = self.config.max_acceleration_m_s2;
        for (what, v) in [("specific force", f), ("gravity", g)] {
            if !v.iter().all(|c| c.is_finite()) {
                return Err(NavPropagateError::NonFinite { what });
            }
            let value = v.norm();
            if value > limit {
                return Err(NavPropagateError::TooLarge { what, value, limit });
            }
        }
        check_attitude(attitude).map_err(|e| match e {
            NavMeasurementError::NotUnit { norm, .. } => NavPropagateError::NotUnit { norm },
            _ => NavPropagateError::NonFinite { what: "attitude" },
        })?;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(NavPropagateError::BadTimeStep { dt_s });
        }
        if dt_s > self.config.max_dt_s {
            return Err(NavPropagateError::TimeStepTooLarge {
                dt_s,
                max_dt_s: self.config.max_dt_s,
            });
        }
        Ok(())
    }

    fn count_rejection<T>(
        &mut self,
        r: Result<T, NavMeasurementError>,
    ) -> Result<T, NavMeasurementError> {
        if r.is_err() {
            self.counters.rejected_inputs += 1;
        }
        r
    }

    fn apply<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, 9>,
        r: &SMatrix<f64, M, M>,
        residual: &SVector<f64, M>,
    ) -> Result<UpdateOutcome, NavMeasurementError> {
        let threshold = self.config.gate.threshold(M);
        match kalman_update(&self.p, h, r, residual, threshold) {
            Ok(KalmanResult::Gated { nis }) => {
                self.counters.gated += 1;
                Ok(UpdateOutcome::Gated { nis, threshold })
            }
            Ok(KalmanResult::Applied(step)) => {
                let x = self.x + step.dx;
                self.commit(x, step.covariance)
                    .map_err(|NumericalFailure| NavMeasurementError::NumericalFailure)?;
                Ok(UpdateOutcome::Applied {
                    nis: step.nis,
                    threshold,
                })
            }
            Err(NumericalFailure) => {
                self.counters.rejected_inputs += 1;
                Err(NavMeasurementError::NumericalFailure)
            }
        }
    }

    /// Stores a new state after making the covariance symmetric positive definite; a
    /// non-finite state is refused.
    fn commit(&mut self, x: Vector9, p: Matrix9) -> Result<(), NumericalFailure> {
        if !x.iter().all(|v| v.is_finite()) {
            self.counters.rejected_inputs += 1;
            return Err(NumericalFailure);
        }
        let mut p = p;
        let floor = Vector9::from_fn(|i, _| match i / 3 {
            0 => POSITION_VAR_FLOOR_M2,
            1 => VELOCITY_VAR_FLOOR_M2_S2,
            _ => BIAS_VAR_FLOOR,
        });
        let fallback = self.p.diagonal();
        if ensure_spd(&mut p, &floor, &fallback) {
            self.counters.covariance_repairs += 1;
        }
        self.x = x;
        self.p = p;
        Ok(())
    }
}

/// Marks a 3-block unknown: state zero, no cross-covariance, unit placeholder variance.
fn clear_block(p: &mut Matrix9, x: &mut Vector9, start: usize) {
    x.fixed_rows_mut::<3>(start).fill(0.0);
    p.fixed_rows_mut::<3>(start).fill(0.0);
    p.fixed_columns_mut::<3>(start).fill(0.0);
    p.fixed_view_mut::<3, 3>(start, start).fill_diagonal(1.0);
}

fn check_attitude(q: &UnitQuaternion<f64>) -> Result<Matrix3<f64>, NavMeasurementError> {
    if !q.coords.iter().all(|v| v.is_finite()) {
        return Err(NavMeasurementError::NonFinite { what: "attitude" });
    }
    let norm = q.coords.norm();
    if (norm - 1.0).abs() > UNIT_NORM_TOLERANCE {
        return Err(NavMeasurementError::NotUnit {
            what: "attitude",
            norm,
        });
    }
    Ok(UnitQuaternion::new_normalize(q.into_inner())
        .to_rotation_matrix()
        .into_inner())
}

fn check_direction(v: &UnitVector3<f64>, what: &'static str) -> Result<(), NavMeasurementError> {
    if !v.iter().all(|c| c.is_finite()) {
        return Err(NavMeasurementError::NonFinite { what });
    }
    let norm = v.norm();
    if (norm - 1.0).abs() > UNIT_NORM_TOLERANCE {
        return Err(NavMeasurementError::NotUnit { what, norm });
    }
    Ok(())
}

fn check_vector(
    v: &Vector3<f64>,
    what: &'static str,
    limit: f64,
) -> Result<(), NavMeasurementError> {
    if !v.iter().all(|c| c.is_finite()) {
        return Err(NavMeasurementError::NonFinite { what });
    }
    let value = v.norm();
    if value > limit {
        return Err(NavMeasurementError::OutOfRange { what, value, limit });
    }
    Ok(())
}

fn check_scalar(v: f64, what: &'static str, limit: f64) -> Result<(), NavMeasurementError> {
    if !v.is_finite() {
        return Err(NavMeasurementError::NonFinite { what });
    }
    if v.abs() > limit {
        return Err(NavMeasurementError::OutOfRange {
            what,
            value: v,
            limit,
        });
    }
    Ok(())
}

fn check_sigma(sigma: f64) -> Result<(), NavMeasurementError> {
    if sigma.is_finite() && (MIN_SIGMA..=MAX_SIGMA).contains(&sigma) {
        Ok(())
    } else {
        Err(NavMeasurementError::SigmaOutOfRange { sigma })
    }
}

/// A measurement covariance: finite, symmetric (it is symmetrised), positive definite, with
/// variances within the sigma range.
fn check_covariance(c: &Matrix3<f64>) -> Result<Matrix3<f64>, NavMeasurementError> {
    if !c.iter().all(|v| v.is_finite()) {
        return Err(NavMeasurementError::NonFinite { what: "covariance" });
    }
    let sym = (c + c.transpose()) * 0.5;
    let in_range = sym
        .diagonal()
        .iter()
        .all(|v| (MIN_SIGMA * MIN_SIGMA..=MAX_SIGMA * MAX_SIGMA).contains(v));
    if !in_range || sym.cholesky().is_none() {
        return Err(NavMeasurementError::BadCovariance);
    }
    Ok(sym)
}

#[cfg(test)]
#[allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]
mod tests {
    use super::*;
    use nalgebra::Quaternion;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    /// The simulator's defaults (demo_sensors.rs).
    const IMU_DT_S: f64 = 0.005;
    const ACCEL_SIGMA_M_S2: f64 = 2e-3;
    const ACCEL_TURN_ON_M_S2: f64 = 5e-4;
    const ACCEL_INSTABILITY_M_S2: f64 = 1e-4;
    const ACCEL_TAU_S: f64 = 300.0;
    /// 5 Hz Doppler shift sigma at 35.75 GHz: c * 5 / (2 * 35.75e9).
    const RADIAL_SIGMA_M_S: f64 = 5.0 * crate::SPEED_OF_LIGHT_M_S / (2.0 * 35.75e9);
    const ALTIMETER_SIGMA_M: f64 = 0.05;
    const NAV_FIX_SIGMA_M: f64 = 5.0;

    fn gravity() -> Vector3<f64> {
        Vector3::new(0.0, 0.0, -1.62)
    }

    fn gauss3(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3<f64> {
        Vector3::new(
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
        ) * sigma
    }

    fn gauss(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
        rng.sample::<f64, _>(StandardNormal) * sigma
    }

    /// The demo's three Doppler beams: 30 deg off nadir (body -z) at azimuths 45, 135, 225 deg.
    fn beams() -> [UnitVector3<f64>; 3] {
        [45.0_f64, 135.0, 225.0].map(|az| {
            let (az, off) = (az.to_radians(), 30.0_f64.to_radians());
            UnitVector3::new_normalize(Vector3::new(
                off.sin() * az.cos(),
                off.sin() * az.sin(),
                -off.cos(),
            ))
        })
    }

    /// A straight constant-velocity descent with a slow yaw, the simulator's accelerometer
    /// model (turn-on bias, Gauss-Markov drift, white noise), and Doppler, altimeter and nav
    /// fix measurements as it makes them.
    struct Descent {
        t_s: f64,
        p0: Vector3<f64>,
        velocity: Vector3<f64>,
        q0: UnitQuaternion<f64>,
        yaw_rate_rad_s: f64,
        turn_on: Vector3<f64>,
        drift: Vector3<f64>,
        rng: ChaCha8Rng,
    }

    impl Descent {
        fn new(seed: u64) -> Self {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let velocity = Vector3::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(-20.0..-2.0),
            );
            let q0 = UnitQuaternion::from_euler_angles(
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.2..0.2),
                rng.random_range(-3.0..3.0),
            );
            let turn_on = gauss3(&mut rng, ACCEL_TURN_ON_M_S2);
            let drift = gauss3(&mut rng, ACCEL_INSTABILITY_M_S2);
            Descent {
                t_s: 0.0,
                p0: Vector3::new(100.0, -50.0, 1500.0),
                velocity,
                q0,
                yaw_rate_rad_s: 0.02,
                turn_on,
                drift,
                rng,
            }
        }

        fn attitude_at(&self, t_s: f64) -> UnitQuaternion<f64> {
            self.q0 * UnitQuaternion::from_scaled_axis(Vector3::z() * self.yaw_rate_rad_s * t_s)
        }

        fn attitude(&self) -> UnitQuaternion<f64> {
            self.attitude_at(self.t_s)
        }

        fn position(&self) -> Vector3<f64> {
            self.p0 + self.velocity * self.t_s
        }

        fn bias(&self) -> Vector3<f64> {
            self.turn_on + self.drift
        }

        /// One IMU period: the specific force sample and the attitude at mid-step.
        fn step(&mut self) -> (Vector3<f64>, UnitQuaternion<f64>) {
            let q_mid = self.attitude_at(self.t_s + IMU_DT_S / 2.0);
            let f = q_mid.inverse_transform_vector(&(Vector3::zeros() - gravity()));
            let phi = (-IMU_DT_S / ACCEL_TAU_S).exp();
            let drive = ACCEL_INSTABILITY_M_S2 * (1.0 - phi * phi).sqrt();
            self.drift = self.drift * phi + gauss3(&mut self.rng, drive);
            let noise = gauss3(&mut self.rng, ACCEL_SIGMA_M_S2);
            self.t_s += IMU_DT_S;
            (f + self.bias() + noise, q_mid)
        }

        fn radial(&mut self, beam: &UnitVector3<f64>) -> f64 {
            let v_body = self.attitude().inverse_transform_vector(&self.velocity);
            beam.dot(&v_body) + gauss(&mut self.rng, RADIAL_SIGMA_M_S)
        }

        /// The three-beam velocity solution and its covariance.
        fn velocity_solution(&mut self) -> (Vector3<f64>, Matrix3<f64>) {
            let b = beams();
            let z = Vector3::new(self.radial(&b[0]), self.radial(&b[1]), self.radial(&b[2]));
            let a = Matrix3::from_rows(&[b[0].transpose(), b[1].transpose(), b[2].transpose()]);
            let a_inv = a.try_inverse().unwrap();
            let cov = a_inv * a_inv.transpose() * RADIAL_SIGMA_M_S.powi(2);
            (a_inv * z, cov)
        }

        fn height(&mut self) -> f64 {
            self.position().z + gauss(&mut self.rng, ALTIMETER_SIGMA_M)
        }

        fn nav_fix(&mut self) -> Vector3<f64> {
            self.position() + gauss3(&mut self.rng, NAV_FIX_SIGMA_M)
        }
    }

    fn fix_sigma() -> Vector3<f64> {
        Vector3::repeat(NAV_FIX_SIGMA_M)
    }

    /// Runs `steps` IMU periods: Doppler and altimeter at 20 Hz (single beams or the
    /// solution), nav fix at 1 Hz. Initialises from a velocity solution and a fix at t = 0.
    fn simulate(
        seed: u64,
        steps: usize,
        single_beams: bool,
        check: impl FnMut(usize, &NavFilter, &Descent),
    ) -> (NavFilter, Descent) {
        let (f, truth, _) = simulate_with_nis(seed, steps, single_beams, check);
        (f, truth)
    }

    /// Sum of NIS and of degrees of freedom over the updates that were not gated.
    #[derive(Default)]
    struct NisSum {
        nis: f64,
        dof: f64,
    }

    impl NisSum {
        fn add(&mut self, out: UpdateOutcome, dof: usize) {
            if let UpdateOutcome::Applied { nis, .. } = out {
                self.nis += nis;
                self.dof += dof as f64;
            }
        }
    }

    fn simulate_with_nis(
        seed: u64,
        steps: usize,
        single_beams: bool,
        mut check: impl FnMut(usize, &NavFilter, &Descent),
    ) -> (NavFilter, Descent, NisSum) {
        let mut nis = NisSum::default();
        let mut truth = Descent::new(seed);
        let mut f = NavFilter::new(NavFilterConfig::default()).unwrap();
        let (v, c) = truth.velocity_solution();
        assert_eq!(
            f.update_velocity_body(&v, &c, &truth.attitude()),
            Ok(UpdateOutcome::Initialised)
        );
        let fix = truth.nav_fix();
        assert_eq!(
            f.update_position(&fix, &fix_sigma()),
            Ok(UpdateOutcome::Initialised)
        );
        for k in 0..steps {
            let (sf, q_mid) = truth.step();
            f.propagate(&sf, &q_mid, &gravity(), IMU_DT_S).unwrap();
            let q = truth.attitude();
            if k % 10 == 9 {
                if single_beams {
                    for b in beams() {
                        let z = truth.radial(&b);
                        let out = f.update_radial_velocity(&b, z, RADIAL_SIGMA_M_S, &q);
                        nis.add(out.unwrap(), 1);
                    }
                } else {
                    let (v, c) = truth.velocity_solution();
                    nis.add(f.update_velocity_body(&v, &c, &q).unwrap(), 3);
                }
                let h = truth.height();
                let out = f.update_height_above_ground(h, ALTIMETER_SIGMA_M, 0.0);
                nis.add(out.unwrap(), 1);
            }
            if k % 200 == 199 {
                let fix = truth.nav_fix();
                nis.add(f.update_position(&fix, &fix_sigma()).unwrap(), 3);
            }
            check(k, &f, &truth);
        }
        (f, truth, nis)
    }

    fn assert_healthy(f: &NavFilter) {
        assert!(f.x.iter().all(|v| v.is_finite()), "{}", f.x);
        let p = f.p;
        assert!(p.iter().all(|v| v.is_finite()), "{p}");
        assert!((p - p.transpose()).amax() <= 1e-12 * p.amax());
        assert!(p.cholesky().is_some(), "not positive definite: {p}");
    }

    #[test]
    fn constant_acceleration_integrates_exactly_without_noise() {
        let mut f = NavFilter::new(NavFilterConfig::default()).unwrap();
        let q = UnitQuaternion::from_euler_angles(0.1, -0.3, 0.8);
        let v0 = Vector3::new(1.0, -2.0, -10.0);
        f.update_velocity_body(&q.inverse_transform_vector(&v0), &Matrix3::identity(), &q)
            .unwrap();
        let p0 = Vector3::new(10.0, 20.0, 1000.0);
        f.update_position(&p0, &Vector3::repeat(1.0)).unwrap();
        let sf = Vector3::new(0.3, -0.2, 2.5);
        let a = q * sf + gravity();
        for _ in 0..1000 {
            f.propagate(&sf, &q, &gravity(), 0.01).unwrap();
        }
        let t = 10.0;
        let p = f.position_map_m().unwrap();
        let v = f.velocity_map_m_s().unwrap();
        assert!((p - (p0 + v0 * t + a * (0.5 * t * t))).norm() < 1e-9, "{p}");
        assert!((v - (v0 + a * t)).norm() < 1e-11, "{v}");
        // Position uncertainty grew by the velocity uncertainty over 10 s.
        let pp = f.position_covariance_m2().unwrap();
        assert!((pp.m11 - (1.0 + 100.0)).abs() < 1.0, "{pp}");
        assert_healthy(&f);
    }

    #[test]
    fn constant_velocity_descent_with_doppler_altimeter_and_fixes() {
        let mut max_v_err: f64 = 0.0;
        let mut sum_sq = 0.0;
        let mut n = 0;
        let (f, truth, nis) = simulate_with_nis(1, 60 * 200, true, |k, f, truth| {
            if k >= 5 * 200 {
                let e = (f.velocity_map_m_s().unwrap() - truth.velocity).norm();
                max_v_err = max_v_err.max(e);
                sum_sq += e * e;
                n += 1;
            }
        });
        let rms = (sum_sq / n as f64).sqrt();
        eprintln!("velocity error: rms {rms:.4} m/s, max {max_v_err:.4} m/s");
        assert!(max_v_err <= 0.05, "{max_v_err}");
        let (h, sigma_h) = f.height_above_ground_m(0.0).unwrap();
        assert!(
            (h - truth.position().z).abs() < 3.0 * sigma_h + 1e-9,
            "{h} {sigma_h}"
        );
        assert!(sigma_h < ALTIMETER_SIGMA_M);
        let p_err = (f.position_map_m().unwrap() - truth.position()).norm();
        assert!(p_err < 10.0, "{p_err}");
        // The innovations have the size the filter expects: mean NIS per degree of freedom
        // ~1 (4,860 updates, ~6,000 dof: the 99% interval is about 1 +- 0.05).
        let nis_per_dof = nis.nis / nis.dof;
        eprintln!("NIS per dof {nis_per_dof:.3}");
        assert!((0.95..=1.05).contains(&nis_per_dof), "{nis_per_dof}");
        let c = f.counters();
        // False alarms of the 99.99% gate: ~0.5 expected over 4,860 updates.
        assert!(c.gated <= 3, "{c:?}");
        assert_eq!(c.covariance_repairs, 0);
        assert_eq!(
            c.radial_velocity_updates + c.height_updates + c.gated,
            4 * 60 * 20
        );
        assert_eq!(c.position_updates, 60);
    }

    #[test]
    fn nees_is_sane_over_20_seeded_runs() {
        let runs = 20;
        let mut nees6 = 0.0;
        let mut nees_v = 0.0;
        for seed in 0..runs {
            let (f, truth) = simulate(50 + seed, 30 * 200, seed % 2 == 0, |_, _, _| {});
            nees6 += f
                .nees_position_velocity(&truth.position(), &truth.velocity)
                .unwrap();
            nees_v += f.nees_velocity(&truth.velocity).unwrap();
        }
        let mean6 = nees6 / runs as f64;
        let mean_v = nees_v / runs as f64;
        eprintln!("mean NEES: position+velocity {mean6:.3} (6 dof), velocity {mean_v:.3} (3 dof)");
        // 99% intervals of the mean of 20 chi-square(6) / chi-square(3) draws.
        assert!((83.85 / 20.0..=163.65 / 20.0).contains(&mean6), "{mean6}");
        assert!((35.53 / 20.0..=91.95 / 20.0).contains(&mean_v), "{mean_v}");
    }

    #[test]
    fn outliers_are_gated_and_counted() {
        let (mut f, mut truth) = simulate(3, 20 * 200, false, |_, _, _| {});
        let before = (f.x, f.p);
        let fix = truth.nav_fix() + Vector3::new(500.0, 0.0, 0.0);
        let out = f.update_position(&fix, &fix_sigma()).unwrap();
        assert!(matches!(out, UpdateOutcome::Gated { .. }), "{out:?}");
        // A 20 m boulder under the altimeter.
        let h = truth.height() - 20.0;
        let out = f
            .update_height_above_ground(h, ALTIMETER_SIGMA_M, 0.0)
            .unwrap();
        assert!(matches!(out, UpdateOutcome::Gated { .. }), "{out:?}");
        // A beam locked on a wrong return.
        let b = beams()[0];
        let z = truth.radial(&b) + 3.0;
        let out = f
            .update_radial_velocity(&b, z, RADIAL_SIGMA_M_S, &truth.attitude())
            .unwrap();
        assert!(matches!(out, UpdateOutcome::Gated { .. }), "{out:?}");
        assert_eq!(f.counters().gated, 3);
        assert_eq!((f.x, f.p), before);
        // A good fix still goes in.
        let fix = truth.nav_fix();
        let out = f.update_position(&fix, &fix_sigma()).unwrap();
        assert!(matches!(out, UpdateOutcome::Applied { .. }), "{out:?}");
    }

    #[test]
    fn radial_velocity_is_the_body_velocity_along_the_beam() {
        let q = UnitQuaternion::from_euler_angles(0.2, -0.1, 1.3);
        let v_map = Vector3::new(4.0, -3.0, -15.0);
        let mut f = NavFilter::new(NavFilterConfig::default()).unwrap();
        f.update_velocity_body(
            &q.inverse_transform_vector(&v_map),
            &Matrix3::from_diagonal_element(1e-4),
            &q,
        )
        .unwrap();
        for b in beams() {
            let z = b.dot(&q.inverse_transform_vector(&v_map));
            // Descending: the downward beams close on the ground.
            assert!(z > 0.0);
            let mut g = f.clone();
            let out = g.update_radial_velocity(&b, z, 0.02, &q).unwrap();
            let UpdateOutcome::Applied { nis, .. } = out else {
                panic!("{out:?}")
            };
            assert!(nis < 1e-12, "{nis}");
            // The opposite sign convention is far outside the gate.
            let out = g.update_radial_velocity(&b, -z, 0.02, &q).unwrap();
            assert!(matches!(out, UpdateOutcome::Gated { .. }), "{out:?}");
        }
        // The body velocity reads back through the attitude.
        let (vb, _) = f.velocity_body_m_s(&q).unwrap();
        assert!((vb - q.inverse_transform_vector(&v_map)).norm() < 1e-12);
    }

    #[test]
    fn availability_follows_the_measurements() {
        let mut f = NavFilter::new(NavFilterConfig::default()).unwrap();
        let q = UnitQuaternion::identity();
        let sf = Vector3::new(0.0, 0.0, 1.62);
        assert!(!f.is_initialised());
        assert_eq!(f.position_map_m(), None);
        assert_eq!(f.velocity_map_m_s(), None);
        assert!(f.position_estimate().is_err() && f.velocity_estimate().is_err());
        assert_eq!(
            f.propagate(&sf, &q, &gravity(), IMU_DT_S),
            Err(NavPropagateError::VelocityNotInitialised)
        );
        assert_eq!(
            f.update_radial_velocity(&beams()[0], 1.0, 0.02, &q),
            Err(NavMeasurementError::VelocityNotInitialised)
        );
        assert_eq!(
            f.update_height_above_ground(100.0, 0.05, 0.0),
            Err(NavMeasurementError::PositionNotInitialised)
        );
        // A fix without a velocity is good only until the next propagation.
        f.update_position(&Vector3::new(0.0, 0.0, 100.0), &fix_sigma())
            .unwrap();
        assert!(f.position_map_m().is_some());
        let _ = f.propagate(&sf, &q, &gravity(), IMU_DT_S);
        assert_eq!(f.position_map_m(), None);
        // The first Doppler solution gives velocity; position is still unknown.
        let v = Vector3::new(1.0, 0.0, -5.0);
        assert_eq!(
            f.update_velocity_body(&v, &Matrix3::from_diagonal_element(1e-3), &q),
            Ok(UpdateOutcome::Initialised)
        );
        assert_eq!(f.velocity_map_m_s(), Some(v));
        f.propagate(&sf, &q, &gravity(), IMU_DT_S).unwrap();
        assert_eq!(f.position_map_m(), None);
        assert!(f.velocity_estimate().is_ok() && f.position_estimate().is_err());
        assert!(f.accel_bias_m_s2().is_some());
        assert_eq!(
            f.update_height_above_ground(100.0, 0.05, 0.0),
            Err(NavMeasurementError::PositionNotInitialised)
        );
        // Then the fix.
        assert_eq!(
            f.update_position(&Vector3::new(0.0, 0.0, 100.0), &fix_sigma()),
            Ok(UpdateOutcome::Initialised)
        );
        assert!(f.is_initialised());
        f.propagate(&sf, &q, &gravity(), IMU_DT_S).unwrap();
        let p = f.position_map_m().unwrap();
        assert!(
            (p - Vector3::new(0.005, 0.0, 100.0 - 0.025)).norm() < 1e-9,
            "{p}"
        );
        assert!(f.update_height_above_ground(100.0, 0.05, 0.0).is_ok());
        assert_eq!(f.height_estimate(0.0).unwrap().source, "nav_ekf");
        assert_healthy(&f);
    }

    #[test]
    fn bad_inputs_are_rejected_and_leave_the_state_unchanged() {
        let (mut f, truth) = simulate(4, 200, false, |_, _, _| {});
        let before = (f.x, f.p);
        let q = truth.attitude();
        let g = gravity();
        let sf = Vector3::new(0.0, 0.0, 1.62);
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        let bad_q = UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, 0.0, 0.0));
        let nan_q = UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
        assert!(matches!(
            f.propagate(&nan, &q, &g, IMU_DT_S),
            Err(NavPropagateError::NonFinite { .. })
        ));
        assert!(f.propagate(&sf, &q, &nan, IMU_DT_S).is_err());
        assert!(f.propagate(&(sf * 1e3), &q, &g, IMU_DT_S).is_err());
        assert!(f.propagate(&sf, &bad_q, &g, IMU_DT_S).is_err());
        assert!(f.propagate(&sf, &nan_q, &g, IMU_DT_S).is_err());
        for dt in [0.0, -1.0, f64::NAN, f64::INFINITY, 2.0] {
            assert!(f.propagate(&sf, &q, &g, dt).is_err(), "{dt}");
        }
        let cov = Matrix3::from_diagonal_element(1e-3);
        let v = Vector3::new(0.0, 0.0, -5.0);
        assert!(f.update_velocity_body(&nan, &cov, &q).is_err());
        assert!(f.update_velocity_body(&(v * 1e4), &cov, &q).is_err());
        assert_eq!(
            f.update_velocity_body(&v, &(cov * -1.0), &q),
            Err(NavMeasurementError::BadCovariance)
        );
        assert!(f.update_velocity_body(&v, &(cov * f64::NAN), &q).is_err());
        assert!(f.update_velocity_body(&v, &cov, &bad_q).is_err());
        let b = beams()[1];
        assert!(f.update_radial_velocity(&b, f64::NAN, 0.02, &q).is_err());
        assert!(f.update_radial_velocity(&b, 1.0, 0.0, &q).is_err());
        let bad_b = UnitVector3::new_unchecked(Vector3::new(2.0, 0.0, 0.0));
        assert!(matches!(
            f.update_radial_velocity(&bad_b, 1.0, 0.02, &q),
            Err(NavMeasurementError::NotUnit { .. })
        ));
        assert!(f.update_height_above_ground(f64::NAN, 0.05, 0.0).is_err());
        assert!(f.update_height_above_ground(100.0, -0.05, 0.0).is_err());
        assert!(
            f.update_height_above_ground(100.0, 0.05, f64::INFINITY)
                .is_err()
        );
        assert!(f.update_position(&nan, &fix_sigma()).is_err());
        assert!(
            f.update_position(&truth.position(), &Vector3::new(5.0, 0.0, 5.0))
                .is_err()
        );
        assert!(
            f.update_position(&truth.position(), &Vector3::new(5.0, f64::NAN, 5.0))
                .is_err()
        );
        assert_eq!((f.x, f.p), before);
        assert_eq!(f.counters().rejected_inputs, 24);
    }

    /// Seeded garbage never puts a NaN in the state or breaks positive definiteness.
    #[test]
    fn fuzz_never_breaks_the_invariants() {
        let sigmas = [
            0.0,
            -1.0,
            f64::NAN,
            1e-300,
            1e-9,
            MIN_SIGMA,
            0.02,
            5.0,
            1e5,
            1e7,
        ];
        let dts = [IMU_DT_S, 1e-300, 1e-9, 0.5, 1.0, 1.5, -0.005, f64::NAN];
        let mut initialised_steps = 0;
        let mut applied = 0;
        for seed in 0..60u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let gate = [GateLevel::Off, GateLevel::P99, GateLevel::P9999][seed as usize % 3];
            let mut f = NavFilter::new(NavFilterConfig {
                gate,
                ..NavFilterConfig::default()
            })
            .unwrap();
            for _ in 0..600 {
                let sigma = sigmas[rng.random_range(0..sigmas.len())];
                let scale = [1e-3, 1.0, 1e3, 1e8][rng.random_range(0..4)];
                let q = UnitQuaternion::new_normalize(Quaternion::from(
                    gauss3(&mut rng, 1.0).push(1.0),
                ));
                match rng.random_range(0..10) {
                    0..=3 => {
                        let sf = gauss3(&mut rng, scale);
                        let dt = dts[rng.random_range(0..dts.len())];
                        let _ = f.propagate(&sf, &q, &gravity(), dt);
                    }
                    4 => {
                        let v = gauss3(&mut rng, scale);
                        let c = if rng.random_bool(0.5) {
                            Matrix3::from_diagonal_element(sigma * sigma)
                        } else {
                            let a = Matrix3::from_fn(|_, _| gauss(&mut rng, sigma));
                            a * a.transpose()
                        };
                        let _ = f.update_velocity_body(&v, &c, &q);
                    }
                    5 => {
                        let u = UnitVector3::new_normalize(gauss3(&mut rng, 1.0));
                        let _ = f.update_radial_velocity(&u, gauss(&mut rng, scale), sigma, &q);
                    }
                    6 => {
                        let _ = f.update_height_above_ground(
                            gauss(&mut rng, scale),
                            sigma,
                            gauss(&mut rng, scale),
                        );
                    }
                    _ => {
                        let p = gauss3(&mut rng, scale);
                        let s = Vector3::new(sigma, sigma.abs(), 5.0);
                        let _ = f.update_position(&p, &s);
                    }
                }
                assert_healthy(&f);
                initialised_steps += usize::from(f.is_initialised());
            }
            let c = f.counters();
            applied += c.propagations
                + c.velocity_updates
                + c.radial_velocity_updates
                + c.height_updates
                + c.position_updates;
        }
        // The garbage did reach the filter's arithmetic, not only its input checks.
        assert!(initialised_steps > 5_000, "{initialised_steps}");
        assert!(applied > 5_000, "{applied}");
    }
}
