//! Attitude and gyro bias: a multiplicative extended Kalman filter (MEKF).
//!
//! # Model
//!
//! - Nominal state: the attitude `q` (Hamilton, scalar first, body -> map, so `v_map = q v_body`)
//!   and the gyro bias `b` (rad/s, body frame).
//! - Error state (6): a body-frame small angle `δθ` and a bias error `δb`, with the truth
//!   `q_true = q ⊗ exp(δθ)` and `b_true = b + δb`. This is the convention of the star tracker
//!   model (`q_meas = q_true ⊗ exp(noise)`), so its residual is `log(q^-1 ⊗ q_meas)` with
//!   `H = [I 0]`. The 6x6 covariance `P` is of `[δθ; δb]`.
//! - Gyro: `ω_meas = ω_true + b + n`, `n` white with the angle random walk density
//!   `gyro_arw_rad_sqrt_s` (a per-sample sigma `σ` at period `T` is `σ √T`). The bias is a random
//!   walk of density `gyro_bias_rw_rad_s_sqrt_s`: the simulator's turn-on bias is constant and
//!   its Gauss-Markov instability (`σ_bi`, `τ`) is driven by noise of density `σ_bi √(2/τ)`,
//!   which is what [`AttitudeFilterConfig::from_gyro_spec`] uses. A random walk does not pull the
//!   estimate toward zero, which a Gauss-Markov model of the whole bias would wrongly do to the
//!   turn-on part; over a descent of minutes (`τ` = 300 s) the two agree.
//!
//! # Propagation
//!
//! With `ω = ω_meas - b` held constant over `dt`: `q ← q ⊗ exp(ω dt)` (exact), and the exact
//! discrete transition of the error state, `Φ = [[exp(-[ω×] dt), -J], [0, I]]` with
//! `J = ∫₀^dt exp(-[ω×] s) ds` in closed form. The process noise is the Farrenkopf discrete
//! form: `Q₁₁ = (σ_v² dt + σ_u² dt³/3) I`, `Q₁₂ = -σ_u² dt²/2 I`, `Q₂₂ = σ_u² dt I`.
//!
//! # Updates
//!
//! - Star tracker: residual `r = log(q^-1 ⊗ q_meas)` (body frame, sign-safe), `R = σ² I`.
//! - Unit vector (sun sensor, Earth sensor): the measured direction in the body frame against
//!   `q^-1 r_map`. A direction carries two degrees of freedom only, so the residual is the
//!   measured vector projected on an orthonormal basis `E` (3x2) of the tangent plane at the
//!   prediction: `z = Eᵀ m`, `H = Eᵀ [p×]` (from `m ≈ p + [p×] δθ`), `R = σ² I₂`. No
//!   regularisation is needed and the rotation about the line of sight stays unobserved, as it
//!   is. The sim's sun sensor adds `N(0, σ²)` per axis and renormalises, which is `σ` per
//!   tangent axis.
//! - Every update is gated on its normalised innovation squared (NIS) against a chi-square
//!   quantile ([`GateLevel`]); a gated measurement leaves the state unchanged and is counted.
//! - The update uses the Joseph form, then resets: `q ← q ⊗ exp(δθ)`, `b ← b + δb`, and
//!   `P ← G P Gᵀ` with `G = diag(I - [δθ/2 ×], I)`.
//!
//! # Invariants
//!
//! Inputs are checked before they touch anything: a rejected input returns a typed error and
//! leaves the filter exactly as it was. New state is computed into temporaries and committed
//! only when finite. After every step `P` is symmetrised and checked by Cholesky; when that
//! fails it is repaired (diagonal floor and jitter) and the repair is counted. `q` is
//! renormalised after every change.
//!
//! Before the first attitude (a star tracker fix, or [`AttitudeFilter::initialise`]) the filter
//! is uninitialised: its accessors return `None` and propagation and vector updates return
//! `NotInitialised`. It never makes an attitude up.
//!
//! Time is the caller's: it propagates to each measurement's time before updating with it.
//!
//! The small Kalman-update and covariance-repair helpers at the end of this file are shared
//! with [`super::nav`].

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, UnitQuaternion, UnitVector3, Vector3, Vector6};
use thiserror::Error;

use super::lander::{AttitudeEstimate, Estimate, Unavailable};

/// Smallest measurement sigma accepted, rad. Anything tighter is not a real sensor and would
/// make the covariance numerically singular.
pub const MIN_SIGMA_RAD: f64 = 1e-9;
/// Largest measurement sigma accepted, rad.
pub const MAX_SIGMA_RAD: f64 = std::f64::consts::PI;
/// How far from unit norm a quaternion or direction may be and still be taken.
const UNIT_NORM_TOLERANCE: f64 = 1e-6;

/// Where the chi-square gate on the normalised innovation squared sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateLevel {
    /// No gate: every valid measurement is applied.
    Off,
    /// Reject above the 99% quantile.
    P99,
    /// Reject above the 99.9% quantile.
    P999,
    /// Reject above the 99.99% quantile.
    P9999,
}

impl GateLevel {
    /// The chi-square quantile for `dof` degrees of freedom (exact to 6 digits for 1 to 3,
    /// Wilson-Hilferty above); infinite for [`GateLevel::Off`] or `dof == 0`.
    pub fn threshold(self, dof: usize) -> f64 {
        // (normal quantile, chi2 quantiles for 1, 2, 3 dof)
        let (z, t1, t2, t3) = match self {
            GateLevel::Off => return f64::INFINITY,
            GateLevel::P99 => (2.326_347_874, 6.634_897, 9.210_340, 11.344_867),
            GateLevel::P999 => (3.090_232_306, 10.827_566, 13.815_511, 16.266_236),
            GateLevel::P9999 => (3.719_016_485, 15.136_705, 18.420_681, 21.107_480),
        };
        match dof {
            0 => f64::INFINITY,
            1 => t1,
            2 => t2,
            3 => t3,
            k => {
                let k = k as f64;
                let c = 2.0 / (9.0 * k);
                k * (1.0 - c + z * c.sqrt()).powi(3)
            }
        }
    }
}

/// Noise model and limits of the attitude filter.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeFilterConfig {
    /// Gyro angle random walk (white rate noise density), rad/√s.
    pub gyro_arw_rad_sqrt_s: f64,
    /// Gyro bias random walk density, rad/s/√s.
    pub gyro_bias_rw_rad_s_sqrt_s: f64,
    /// Per-axis sigma of the bias before any measurement, rad/s.
    pub initial_bias_sigma_rad_s: f64,
    /// Largest time step `propagate` accepts, s.
    pub max_dt_s: f64,
    /// Largest angular rate magnitude `propagate` accepts, rad/s.
    pub max_rate_rad_s: f64,
    pub gate: GateLevel,
}

impl AttitudeFilterConfig {
    /// From a gyro data sheet in the simulator's terms: white noise `sigma_rad_s` per sample at
    /// `sample_period_s`, turn-on bias sigma, and Gauss-Markov bias instability (`sigma`, `tau`).
    pub fn from_gyro_spec(
        sigma_rad_s: f64,
        sample_period_s: f64,
        turn_on_bias_rad_s: f64,
        bias_instability_rad_s: f64,
        bias_tau_s: f64,
    ) -> Self {
        AttitudeFilterConfig {
            gyro_arw_rad_sqrt_s: sigma_rad_s * sample_period_s.sqrt(),
            gyro_bias_rw_rad_s_sqrt_s: bias_instability_rad_s * (2.0 / bias_tau_s).sqrt(),
            initial_bias_sigma_rad_s: turn_on_bias_rad_s.hypot(bias_instability_rad_s),
            max_dt_s: 1.0,
            max_rate_rad_s: 10.0,
            gate: GateLevel::P9999,
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        if let Some((field, value)) = super::first_not_positive(&[
            ("gyro_arw_rad_sqrt_s", self.gyro_arw_rad_sqrt_s),
            ("gyro_bias_rw_rad_s_sqrt_s", self.gyro_bias_rw_rad_s_sqrt_s),
            ("initial_bias_sigma_rad_s", self.initial_bias_sigma_rad_s),
            ("max_dt_s", self.max_dt_s),
            ("max_rate_rad_s", self.max_rate_rad_s),
        ]) {
            return Err(ConfigError::NotPositive { field, value });
        }
        Ok(())
    }
}

impl Default for AttitudeFilterConfig {
    /// Matched to the simulator's default IMU: 1e-4 rad/s per sample at 200 Hz, 1e-5 rad/s
    /// turn-on bias, 5e-6 rad/s instability with tau = 300 s.
    fn default() -> Self {
        AttitudeFilterConfig::from_gyro_spec(1e-4, 0.005, 1e-5, 5e-6, 300.0)
    }
}

/// A configuration value that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ConfigError {
    #[error("{field} must be finite and positive, got {value}")]
    NotPositive { field: &'static str, value: f64 },
}

/// Why a propagation step was refused. The filter is left unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum PropagateError {
    #[error("attitude filter not initialised: no attitude fix yet")]
    NotInitialised,
    #[error("angular rate is not finite")]
    NonFiniteRate,
    #[error("angular rate {rate_rad_s} rad/s exceeds the limit of {limit_rad_s} rad/s")]
    RateTooLarge { rate_rad_s: f64, limit_rad_s: f64 },
    #[error("time step {dt_s} s is not a positive finite number")]
    BadTimeStep { dt_s: f64 },
    #[error("time step {dt_s} s exceeds the limit of {max_dt_s} s")]
    TimeStepTooLarge { dt_s: f64, max_dt_s: f64 },
    #[error("propagation produced a non-finite state")]
    NumericalFailure,
}

/// Why a measurement was refused. The filter is left unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum MeasurementError {
    #[error("attitude filter not initialised: no attitude fix yet")]
    NotInitialised,
    #[error("measurement has non-finite components")]
    NonFinite,
    #[error("quaternion or direction has norm {norm}, not 1")]
    NotUnit { norm: f64 },
    #[error("sigma {sigma_rad} rad is outside [{MIN_SIGMA_RAD}, {MAX_SIGMA_RAD}] rad")]
    SigmaOutOfRange { sigma_rad: f64 },
    #[error("innovation covariance is not positive definite")]
    NumericalFailure,
}

/// What became of a valid measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdateOutcome {
    /// The filter was uninitialised and now starts from this measurement.
    Initialised,
    /// Applied; `nis` is the normalised innovation squared.
    Applied { nis: f64, threshold: f64 },
    /// Rejected by the chi-square gate; the state is unchanged.
    Gated { nis: f64, threshold: f64 },
}

/// Event counts since the filter was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AttitudeCounters {
    pub propagations: u64,
    pub star_tracker_updates: u64,
    pub vector_updates: u64,
    /// Valid measurements rejected by the gate.
    pub gated: u64,
    /// Inputs refused as invalid (non-finite, out of range), not counting `NotInitialised`.
    pub rejected_inputs: u64,
    /// Calls refused because the filter was not initialised.
    pub not_initialised: u64,
    /// Times the covariance had to be repaired to stay positive definite.
    pub covariance_repairs: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Nominal {
    attitude: UnitQuaternion<f64>,
    bias_rad_s: Vector3<f64>,
    covariance: Matrix6<f64>,
}

/// The MEKF. See the module docs for the model.
#[derive(Debug, Clone, PartialEq)]
pub struct AttitudeFilter {
    config: AttitudeFilterConfig,
    state: Option<Nominal>,
    counters: AttitudeCounters,
}

/// Floors of the covariance diagonal used by the repair: (1e-10 rad)^2, (1e-12 rad/s)^2.
const ATTITUDE_VAR_FLOOR_RAD2: f64 = 1e-20;
const BIAS_VAR_FLOOR: f64 = 1e-24;

impl AttitudeFilter {
    pub fn new(config: AttitudeFilterConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(AttitudeFilter {
            config,
            state: None,
            counters: AttitudeCounters::default(),
        })
    }

    pub fn config(&self) -> &AttitudeFilterConfig {
        &self.config
    }

    pub fn counters(&self) -> &AttitudeCounters {
        &self.counters
    }

    pub fn is_initialised(&self) -> bool {
        self.state.is_some()
    }

    /// Starts (or restarts) from a known attitude with per-axis sigma, zero bias and the
    /// configured bias sigma.
    pub fn initialise(
        &mut self,
        attitude: &UnitQuaternion<f64>,
        attitude_sigma_rad: f64,
    ) -> Result<(), MeasurementError> {
        let bias_sigma = self.config.initial_bias_sigma_rad_s;
        self.initialise_with_bias(attitude, attitude_sigma_rad, &Vector3::zeros(), bias_sigma)
    }

    /// Starts (or restarts) from a known attitude and bias.
    pub fn initialise_with_bias(
        &mut self,
        attitude: &UnitQuaternion<f64>,
        attitude_sigma_rad: f64,
        bias_rad_s: &Vector3<f64>,
        bias_sigma_rad_s: f64,
    ) -> Result<(), MeasurementError> {
        let checked = check_quaternion(attitude)
            .and_then(|q| check_sigma(attitude_sigma_rad).map(|_| q))
            .and_then(|q| {
                if !bias_rad_s.iter().all(|v| v.is_finite()) {
                    Err(MeasurementError::NonFinite)
                } else if !(bias_sigma_rad_s.is_finite() && bias_sigma_rad_s > 0.0) {
                    Err(MeasurementError::SigmaOutOfRange {
                        sigma_rad: bias_sigma_rad_s,
                    })
                } else {
                    Ok(q)
                }
            });
        let q = self.count_rejection(checked)?;
        let mut diag = Vector6::zeros();
        diag.fixed_rows_mut::<3>(0)
            .fill(attitude_sigma_rad * attitude_sigma_rad);
        diag.fixed_rows_mut::<3>(3)
            .fill(bias_sigma_rad_s * bias_sigma_rad_s);
        self.state = Some(Nominal {
            attitude: q,
            bias_rad_s: *bias_rad_s,
            covariance: Matrix6::from_diagonal(&diag),
        });
        Ok(())
    }

    /// Propagates over `dt_s` with the measured body rate (bias included, as the gyro gives it).
    pub fn propagate(
        &mut self,
        omega_body_rad_s: &Vector3<f64>,
        dt_s: f64,
    ) -> Result<(), PropagateError> {
        if !omega_body_rad_s.iter().all(|v| v.is_finite()) {
            self.counters.rejected_inputs += 1;
            return Err(PropagateError::NonFiniteRate);
        }
        let rate = omega_body_rad_s.norm();
        if rate > self.config.max_rate_rad_s {
            self.counters.rejected_inputs += 1;
            return Err(PropagateError::RateTooLarge {
                rate_rad_s: rate,
                limit_rad_s: self.config.max_rate_rad_s,
            });
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            self.counters.rejected_inputs += 1;
            return Err(PropagateError::BadTimeStep { dt_s });
        }
        if dt_s > self.config.max_dt_s {
            self.counters.rejected_inputs += 1;
            return Err(PropagateError::TimeStepTooLarge {
                dt_s,
                max_dt_s: self.config.max_dt_s,
            });
        }
        let Some(state) = self.state else {
            self.counters.not_initialised += 1;
            return Err(PropagateError::NotInitialised);
        };

        let omega = omega_body_rad_s - state.bias_rad_s;
        let step = UnitQuaternion::from_scaled_axis(omega * dt_s);
        let mut attitude = state.attitude * step;
        attitude.renormalize_fast();

        let mut phi = Matrix6::identity();
        phi.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&step.to_rotation_matrix().matrix().transpose());
        phi.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-integrated_rotation(&omega, dt_s)));

        let sv2 = self.config.gyro_arw_rad_sqrt_s.powi(2);
        let su2 = self.config.gyro_bias_rw_rad_s_sqrt_s.powi(2);
        let mut q = Matrix6::zeros();
        q.fixed_view_mut::<3, 3>(0, 0)
            .fill_diagonal(sv2 * dt_s + su2 * dt_s.powi(3) / 3.0);
        q.fixed_view_mut::<3, 3>(0, 3)
            .fill_diagonal(-su2 * dt_s * dt_s / 2.0);
        q.fixed_view_mut::<3, 3>(3, 0)
            .fill_diagonal(-su2 * dt_s * dt_s / 2.0);
        q.fixed_view_mut::<3, 3>(3, 3).fill_diagonal(su2 * dt_s);

        let covariance = phi * state.covariance * phi.transpose() + q;
        self.commit(attitude, state.bias_rad_s, covariance)
            .map_err(|NumericalFailure| PropagateError::NumericalFailure)?;
        self.counters.propagations += 1;
        Ok(())
    }

    /// A star tracker fix (body -> map) with per-axis sigma. Initialises an uninitialised
    /// filter.
    pub fn update_star_tracker(
        &mut self,
        attitude_measured: &UnitQuaternion<f64>,
        sigma_rad: f64,
    ) -> Result<UpdateOutcome, MeasurementError> {
        let checked =
            check_quaternion(attitude_measured).and_then(|q| check_sigma(sigma_rad).map(|_| q));
        let q_meas = self.count_rejection(checked)?;
        let Some(state) = self.state else {
            self.initialise(&q_meas, sigma_rad)?;
            return Ok(UpdateOutcome::Initialised);
        };
        let residual = (state.attitude.inverse() * q_meas).scaled_axis();
        let mut h = SMatrix::<f64, 3, 6>::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).fill_diagonal(1.0);
        let r = Matrix3::from_diagonal_element(sigma_rad * sigma_rad);
        let outcome = self.apply(&state, &h, &r, &residual)?;
        if matches!(outcome, UpdateOutcome::Applied { .. }) {
            self.counters.star_tracker_updates += 1;
        }
        Ok(outcome)
    }

    /// A unit direction measured in the body frame (sun sensor, Earth sensor) whose direction
    /// in the map frame is `reference_map`; `sigma_rad` per tangent axis.
    pub fn update_vector(
        &mut self,
        measured_body: &UnitVector3<f64>,
        reference_map: &UnitVector3<f64>,
        sigma_rad: f64,
    ) -> Result<UpdateOutcome, MeasurementError> {
        let checked = check_direction(measured_body)
            .and_then(|_| check_direction(reference_map))
            .and_then(|_| check_sigma(sigma_rad));
        self.count_rejection(checked)?;
        let Some(state) = self.state else {
            self.counters.not_initialised += 1;
            return Err(MeasurementError::NotInitialised);
        };
        let predicted = state
            .attitude
            .inverse_transform_vector(&reference_map.into_inner());
        let (e1, e2) = tangent_basis(&predicted);
        let m = measured_body.into_inner();
        let residual = nalgebra::Vector2::new(e1.dot(&m), e2.dot(&m));
        let jac = vector_measurement_jacobian(&predicted);
        let mut h = SMatrix::<f64, 2, 6>::zeros();
        h.fixed_view_mut::<1, 3>(0, 0)
            .copy_from(&(e1.transpose() * jac));
        h.fixed_view_mut::<1, 3>(1, 0)
            .copy_from(&(e2.transpose() * jac));
        let r = nalgebra::Matrix2::from_diagonal_element(sigma_rad * sigma_rad);
        let outcome = self.apply(&state, &h, &r, &residual)?;
        if matches!(outcome, UpdateOutcome::Applied { .. }) {
            self.counters.vector_updates += 1;
        }
        Ok(outcome)
    }

    /// The estimated attitude, body -> map.
    pub fn attitude(&self) -> Option<UnitQuaternion<f64>> {
        self.state.map(|s| s.attitude)
    }

    /// The estimated gyro bias, rad/s.
    pub fn bias_rad_s(&self) -> Option<Vector3<f64>> {
        self.state.map(|s| s.bias_rad_s)
    }

    /// The measured rate less the estimated bias, rad/s.
    pub fn corrected_rate_rad_s(
        &self,
        omega_measured_rad_s: &Vector3<f64>,
    ) -> Option<Vector3<f64>> {
        self.state.map(|s| omega_measured_rad_s - s.bias_rad_s)
    }

    /// The full 6x6 error covariance of `[δθ (rad, body frame); δb (rad/s)]`.
    pub fn covariance(&self) -> Option<Matrix6<f64>> {
        self.state.map(|s| s.covariance)
    }

    /// The attitude error covariance (body-frame small angle), rad^2.
    pub fn attitude_covariance_rad2(&self) -> Option<Matrix3<f64>> {
        self.state
            .map(|s| s.covariance.fixed_view::<3, 3>(0, 0).into_owned())
    }

    /// The bias error covariance, (rad/s)^2.
    pub fn bias_covariance(&self) -> Option<Matrix3<f64>> {
        self.state
            .map(|s| s.covariance.fixed_view::<3, 3>(3, 3).into_owned())
    }

    /// Three sigma per body axis of the attitude error, rad.
    pub fn attitude_3sigma_rad(&self) -> Option<Vector3<f64>> {
        self.attitude_covariance_rad2()
            .map(|p| p.diagonal().map(|v| 3.0 * v.max(0.0).sqrt()))
    }

    /// Three sigma per axis of the bias error, rad/s.
    pub fn bias_3sigma_rad_s(&self) -> Option<Vector3<f64>> {
        self.bias_covariance()
            .map(|p| p.diagonal().map(|v| 3.0 * v.max(0.0).sqrt()))
    }

    /// The error of the estimate against a true attitude, as the body-frame small angle
    /// `log(q_est^-1 ⊗ q_true)`, rad.
    pub fn attitude_error_rad(&self, truth: &UnitQuaternion<f64>) -> Option<Vector3<f64>> {
        self.state
            .map(|s| (s.attitude.inverse() * truth).scaled_axis())
    }

    /// Normalised estimation error squared of the attitude against a truth (3 dof).
    pub fn nees_attitude(&self, truth: &UnitQuaternion<f64>) -> Option<f64> {
        let state = self.state?;
        let e = (state.attitude.inverse() * truth).scaled_axis();
        let p = state.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        let chol = p.cholesky()?;
        Some(e.dot(&chol.solve(&e)))
    }

    /// Normalised estimation error squared of attitude and bias against a truth (6 dof).
    pub fn nees(
        &self,
        truth: &UnitQuaternion<f64>,
        truth_bias_rad_s: &Vector3<f64>,
    ) -> Option<f64> {
        let state = self.state?;
        let mut e = Vector6::zeros();
        e.fixed_rows_mut::<3>(0)
            .copy_from(&(state.attitude.inverse() * truth).scaled_axis());
        e.fixed_rows_mut::<3>(3)
            .copy_from(&(truth_bias_rad_s - state.bias_rad_s));
        let chol = state.covariance.cholesky()?;
        Some(e.dot(&chol.solve(&e)))
    }

    /// The attitude as the lander state reports it (covariance: body-frame small angle).
    pub fn estimate(&self) -> Estimate<AttitudeEstimate> {
        match self.state {
            Some(s) => Ok(AttitudeEstimate {
                attitude: s.attitude,
                covariance: Some(s.covariance.fixed_view::<3, 3>(0, 0).into_owned()),
                source: "attitude_mekf",
            }),
            None => Err(Unavailable::new(
                "attitude filter not initialised: no star tracker fix yet",
            )),
        }
    }

    fn count_rejection<T>(
        &mut self,
        r: Result<T, MeasurementError>,
    ) -> Result<T, MeasurementError> {
        if r.is_err() {
            self.counters.rejected_inputs += 1;
        }
        r
    }

    /// Gated Joseph update, reset, commit.
    fn apply<const M: usize>(
        &mut self,
        state: &Nominal,
        h: &SMatrix<f64, M, 6>,
        r: &SMatrix<f64, M, M>,
        residual: &SVector<f64, M>,
    ) -> Result<UpdateOutcome, MeasurementError> {
        let threshold = self.config.gate.threshold(M);
        let step = match kalman_update(&state.covariance, h, r, residual, threshold) {
            Ok(KalmanResult::Gated { nis }) => {
                self.counters.gated += 1;
                return Ok(UpdateOutcome::Gated { nis, threshold });
            }
            Ok(KalmanResult::Applied(step)) => step,
            Err(NumericalFailure) => {
                self.counters.rejected_inputs += 1;
                return Err(MeasurementError::NumericalFailure);
            }
        };
        let dtheta = step.dx.fixed_rows::<3>(0).into_owned();
        let dbias = step.dx.fixed_rows::<3>(3).into_owned();
        let mut attitude = state.attitude * UnitQuaternion::from_scaled_axis(dtheta);
        attitude.renormalize_fast();
        let mut g = Matrix6::identity();
        g.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() - (dtheta * 0.5).cross_matrix()));
        let covariance = g * step.covariance * g.transpose();
        let bias = state.bias_rad_s + dbias;
        self.commit(attitude, bias, covariance)
            .map_err(|NumericalFailure| MeasurementError::NumericalFailure)?;
        Ok(UpdateOutcome::Applied {
            nis: step.nis,
            threshold,
        })
    }

    /// Stores a new state after making the covariance symmetric positive definite. A
    /// non-finite candidate (which validated inputs cannot produce) is refused and counted.
    fn commit(
        &mut self,
        attitude: UnitQuaternion<f64>,
        bias: Vector3<f64>,
        covariance: Matrix6<f64>,
    ) -> Result<(), NumericalFailure> {
        let Some(old) = self.state else {
            return Err(NumericalFailure);
        };
        if !(attitude.coords.iter().all(|v| v.is_finite()) && bias.iter().all(|v| v.is_finite())) {
            self.counters.rejected_inputs += 1;
            return Err(NumericalFailure);
        }
        let mut covariance = covariance;
        let floor = Vector6::new(
            ATTITUDE_VAR_FLOOR_RAD2,
            ATTITUDE_VAR_FLOOR_RAD2,
            ATTITUDE_VAR_FLOOR_RAD2,
            BIAS_VAR_FLOOR,
            BIAS_VAR_FLOOR,
            BIAS_VAR_FLOOR,
        );
        // Should P ever become non-finite, fall back to the previous one.
        let fallback = old.covariance.diagonal();
        if ensure_spd(&mut covariance, &floor, &fallback) {
            self.counters.covariance_repairs += 1;
        }
        self.state = Some(Nominal {
            attitude,
            bias_rad_s: bias,
            covariance,
        });
        Ok(())
    }
}

/// `d(R(q ⊗ exp(δθ))ᵀ r) / dδθ` at `δθ = 0`, with `p = R(q)ᵀ r`: `[p×]`.
fn vector_measurement_jacobian(predicted_body: &Vector3<f64>) -> Matrix3<f64> {
    predicted_body.cross_matrix()
}

/// An orthonormal basis of the plane perpendicular to the unit vector `n`.
fn tangent_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if n.x.abs() < 0.6 {
        Vector3::x()
    } else if n.y.abs() < 0.6 {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let e1 = n.cross(&a).normalize();
    let e2 = n.cross(&e1);
    (e1, e2)
}

/// `∫₀^dt exp(-[ω×] s) ds`, closed form (series for small angles).
fn integrated_rotation(omega: &Vector3<f64>, dt_s: f64) -> Matrix3<f64> {
    let w = omega.norm();
    let theta = w * dt_s;
    let k = omega.cross_matrix();
    let k2 = k * k;
    let (c1, c2) = if theta < 1e-4 {
        // (1 - cos θ)/w² and (dt - sin θ / w)/w², to O(θ⁴).
        let dt2 = dt_s * dt_s;
        (
            dt2 / 2.0 * (1.0 - theta * theta / 12.0),
            dt2 * dt_s / 6.0 * (1.0 - theta * theta / 20.0),
        )
    } else {
        let w2 = w * w;
        ((1.0 - theta.cos()) / w2, (dt_s - theta.sin() / w) / w2)
    };
    Matrix3::identity() * dt_s - k * c1 + k2 * c2
}

fn check_quaternion(q: &UnitQuaternion<f64>) -> Result<UnitQuaternion<f64>, MeasurementError> {
    if !q.coords.iter().all(|v| v.is_finite()) {
        return Err(MeasurementError::NonFinite);
    }
    let norm = q.coords.norm();
    if (norm - 1.0).abs() > UNIT_NORM_TOLERANCE {
        return Err(MeasurementError::NotUnit { norm });
    }
    Ok(UnitQuaternion::new_normalize(q.into_inner()))
}

fn check_direction(v: &UnitVector3<f64>) -> Result<(), MeasurementError> {
    if !v.iter().all(|c| c.is_finite()) {
        return Err(MeasurementError::NonFinite);
    }
    let norm = v.norm();
    if (norm - 1.0).abs() > UNIT_NORM_TOLERANCE {
        return Err(MeasurementError::NotUnit { norm });
    }
    Ok(())
}

fn check_sigma(sigma_rad: f64) -> Result<(), MeasurementError> {
    if sigma_rad.is_finite() && (MIN_SIGMA_RAD..=MAX_SIGMA_RAD).contains(&sigma_rad) {
        Ok(())
    } else {
        Err(MeasurementError::SigmaOutOfRange { sigma_rad })
    }
}

// ---------------------------------------------------------------------------------------------
// Shared with the navigation filter: gated Joseph-form Kalman update and covariance repair.

/// The innovation covariance could not be factorised, or the update was not finite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct NumericalFailure;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct KalmanStep<const D: usize> {
    pub dx: SVector<f64, D>,
    pub covariance: SMatrix<f64, D, D>,
    pub nis: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum KalmanResult<const D: usize> {
    Applied(KalmanStep<D>),
    Gated { nis: f64 },
}

/// One linear(ised) update `z = H x + v`, `v ~ N(0, R)`, given the residual `z - h(x̂)`:
/// chi-square gate at `threshold` on the NIS, then the Joseph form.
pub(crate) fn kalman_update<const D: usize, const M: usize>(
    p: &SMatrix<f64, D, D>,
    h: &SMatrix<f64, M, D>,
    r: &SMatrix<f64, M, M>,
    residual: &SVector<f64, M>,
    threshold: f64,
) -> Result<KalmanResult<D>, NumericalFailure> {
    let pht = p * h.transpose();
    let s = h * pht + r;
    let s = (s + s.transpose()) * 0.5;
    let chol = s.cholesky().ok_or(NumericalFailure)?;
    let nis = residual.dot(&chol.solve(residual));
    if !nis.is_finite() {
        return Err(NumericalFailure);
    }
    if nis > threshold {
        return Ok(KalmanResult::Gated { nis });
    }
    let k = pht * chol.inverse();
    let dx = k * residual;
    let i_kh = SMatrix::<f64, D, D>::identity() - k * h;
    let covariance = i_kh * p * i_kh.transpose() + k * r * k.transpose();
    if !(dx.iter().all(|v| v.is_finite()) && covariance.iter().all(|v| v.is_finite())) {
        return Err(NumericalFailure);
    }
    Ok(KalmanResult::Applied(KalmanStep {
        dx,
        covariance,
        nis,
    }))
}

/// Symmetrises `p` and makes sure it is positive definite. Returns whether it had to be
/// repaired: a non-finite `p` is replaced by `diag(fallback)`; an indefinite one gets its
/// diagonal raised to at least `floor` plus a growing jitter until Cholesky succeeds, and at
/// worst becomes `diag(max(|p_ii|, floor_i))`.
pub(crate) fn ensure_spd<const D: usize>(
    p: &mut SMatrix<f64, D, D>,
    floor: &SVector<f64, D>,
    fallback: &SVector<f64, D>,
) -> bool {
    if !p.iter().all(|v| v.is_finite()) {
        let diag = fallback.zip_map(floor, |f, fl| if f.is_finite() { f.max(fl) } else { fl });
        *p = SMatrix::from_diagonal(&diag);
        return true;
    }
    let sym = (*p + p.transpose()) * 0.5;
    *p = sym;
    if p.cholesky().is_some() {
        return false;
    }
    let diag = p.diagonal();
    let scale = diag.zip_map(floor, |d, fl| d.abs().max(fl));
    let mut jitter = 1e-12;
    for _ in 0..12 {
        let raise = diag.zip_zip_map(&scale, floor, |d, s, fl| d.max(fl) - d + jitter * s);
        let candidate = *p + SMatrix::from_diagonal(&raise);
        if candidate.cholesky().is_some() {
            *p = candidate;
            return true;
        }
        jitter *= 10.0;
    }
    *p = SMatrix::from_diagonal(&scale);
    true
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
    const GYRO_SIGMA_RAD_S: f64 = 1e-4;
    const STAR_SIGMA_RAD: f64 = 5e-5;
    const SUN_SIGMA_RAD: f64 = 2e-4;

    fn gauss3(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3<f64> {
        Vector3::new(
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
        ) * sigma
    }

    fn random_quaternion(rng: &mut ChaCha8Rng) -> UnitQuaternion<f64> {
        let v = gauss3(rng, 1.0);
        let w: f64 = rng.sample(StandardNormal);
        UnitQuaternion::new_normalize(Quaternion::new(w, v.x, v.y, v.z))
    }

    /// The simulator's gyro error model (sensors/imu.rs).
    #[derive(Clone, Copy)]
    struct GyroModel {
        sigma_rad_s: f64,
        turn_on_rad_s: f64,
        instability_rad_s: f64,
        tau_s: f64,
    }

    const SIM_GYRO: GyroModel = GyroModel {
        sigma_rad_s: GYRO_SIGMA_RAD_S,
        turn_on_rad_s: 1e-5,
        instability_rad_s: 5e-6,
        tau_s: 300.0,
    };

    impl GyroModel {
        fn filter_config(&self) -> AttitudeFilterConfig {
            AttitudeFilterConfig::from_gyro_spec(
                self.sigma_rad_s,
                IMU_DT_S,
                self.turn_on_rad_s,
                self.instability_rad_s,
                self.tau_s,
            )
        }
    }

    /// A self-contained truth: a smooth random body rate (two sinusoids per axis, up to
    /// ~0.05 rad/s), integrated at 1 kHz; a gyro with turn-on bias, Gauss-Markov drift and
    /// white noise; a star tracker and a sun sensor as the simulator models them.
    struct Truth {
        t_s: f64,
        attitude: UnitQuaternion<f64>,
        amplitude: [Vector3<f64>; 2],
        frequency_hz: [Vector3<f64>; 2],
        phase: [Vector3<f64>; 2],
        turn_on: Vector3<f64>,
        drift: Vector3<f64>,
        gyro: GyroModel,
        rng: ChaCha8Rng,
    }

    impl Truth {
        fn new(seed: u64, gyro: GyroModel) -> Self {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut uniform3 = |lo: f64, hi: f64| {
                Vector3::new(
                    rng.random_range(lo..hi),
                    rng.random_range(lo..hi),
                    rng.random_range(lo..hi),
                )
            };
            let amplitude = [uniform3(-0.03, 0.03), uniform3(-0.02, 0.02)];
            let frequency_hz = [uniform3(0.01, 0.1), uniform3(0.1, 0.4)];
            let phase = [uniform3(0.0, 6.3), uniform3(0.0, 6.3)];
            let attitude = random_quaternion(&mut rng);
            let turn_on = gauss3(&mut rng, gyro.turn_on_rad_s);
            let drift = gauss3(&mut rng, gyro.instability_rad_s);
            Truth {
                t_s: 0.0,
                attitude,
                amplitude,
                frequency_hz,
                phase,
                turn_on,
                drift,
                gyro,
                rng,
            }
        }

        fn rate(&self, t_s: f64) -> Vector3<f64> {
            let mut w = Vector3::zeros();
            for k in 0..2 {
                for i in 0..3 {
                    w[i] += self.amplitude[k][i]
                        * (std::f64::consts::TAU * self.frequency_hz[k][i] * t_s
                            + self.phase[k][i])
                            .sin();
                }
            }
            w
        }

        fn bias(&self) -> Vector3<f64> {
            self.turn_on + self.drift
        }

        /// Advances one IMU period and returns the gyro sample of that interval (the mean
        /// rate over it, as a delta-angle gyro gives, plus bias and noise).
        fn step(&mut self) -> Vector3<f64> {
            let sub = 5;
            let h = IMU_DT_S / sub as f64;
            let mut mean = Vector3::zeros();
            for s in 0..sub {
                let w = self.rate(self.t_s + (s as f64 + 0.5) * h);
                self.attitude *= UnitQuaternion::from_scaled_axis(w * h);
                mean += w / sub as f64;
            }
            self.t_s += IMU_DT_S;
            let phi = (-IMU_DT_S / self.gyro.tau_s).exp();
            let drive = self.gyro.instability_rad_s * (1.0 - phi * phi).sqrt();
            self.drift = self.drift * phi + gauss3(&mut self.rng, drive);
            let noise = gauss3(&mut self.rng, self.gyro.sigma_rad_s);
            mean + self.bias() + noise
        }

        fn star_fix(&mut self) -> UnitQuaternion<f64> {
            let e = gauss3(&mut self.rng, STAR_SIGMA_RAD);
            self.attitude * UnitQuaternion::from_scaled_axis(e)
        }

        fn sun_sighting(&mut self, sun_map: &UnitVector3<f64>) -> UnitVector3<f64> {
            let body = self.attitude.inverse_transform_vector(sun_map);
            UnitVector3::new_normalize(body + gauss3(&mut self.rng, SUN_SIGMA_RAD))
        }
    }

    fn sun_map() -> UnitVector3<f64> {
        let el = 8.0_f64.to_radians();
        let az = 30.0_f64.to_radians();
        UnitVector3::new_normalize(Vector3::new(
            el.cos() * az.cos(),
            el.cos() * az.sin(),
            el.sin(),
        ))
    }

    /// Runs `steps` IMU periods. `star(k)` / `sun(k)` say whether a fix / sighting comes after
    /// step `k`; `check` sees the filter and the truth after every step. The first star fix
    /// (before any step) initialises the filter.
    fn simulate(
        seed: u64,
        gyro: GyroModel,
        steps: usize,
        star: impl Fn(usize) -> bool,
        sun: impl Fn(usize) -> bool,
        mut check: impl FnMut(usize, &AttitudeFilter, &Truth),
    ) -> (AttitudeFilter, Truth) {
        let mut truth = Truth::new(seed, gyro);
        let mut filter = AttitudeFilter::new(gyro.filter_config()).unwrap();
        let fix = truth.star_fix();
        assert_eq!(
            filter.update_star_tracker(&fix, STAR_SIGMA_RAD),
            Ok(UpdateOutcome::Initialised)
        );
        let sun_map = sun_map();
        for k in 0..steps {
            let omega = truth.step();
            filter.propagate(&omega, IMU_DT_S).unwrap();
            if star(k) {
                let fix = truth.star_fix();
                filter.update_star_tracker(&fix, STAR_SIGMA_RAD).unwrap();
            }
            if sun(k) {
                let s = truth.sun_sighting(&sun_map);
                filter.update_vector(&s, &sun_map, SUN_SIGMA_RAD).unwrap();
            }
            check(k, &filter, &truth);
        }
        (filter, truth)
    }

    /// Every 20th IMU step: 10 Hz.
    fn every(n: usize) -> impl Fn(usize) -> bool {
        move |k| k % n == n - 1
    }

    fn assert_healthy(f: &AttitudeFilter) {
        let Some(s) = f.state else { return };
        assert!(s.attitude.coords.iter().all(|v| v.is_finite()));
        assert!((s.attitude.coords.norm() - 1.0).abs() < 1e-9);
        assert!(s.bias_rad_s.iter().all(|v| v.is_finite()));
        let p = s.covariance;
        assert!(p.iter().all(|v| v.is_finite()), "{p}");
        let asym = (p - p.transpose()).amax();
        assert!(asym <= 1e-12 * p.amax(), "asymmetric {asym}");
        assert!(p.cholesky().is_some(), "not positive definite: {p}");
    }

    #[test]
    fn constant_rate_with_perfect_gyro_matches_the_analytic_quaternion() {
        let mut f = AttitudeFilter::new(AttitudeFilterConfig::default()).unwrap();
        let q0 = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        f.initialise(&q0, 1e-3).unwrap();
        let w = Vector3::new(0.1, -0.2, 0.3);
        for _ in 0..1000 {
            f.propagate(&w, 0.01).unwrap();
        }
        let want = q0 * UnitQuaternion::from_scaled_axis(w * 10.0);
        let err = f.attitude_error_rad(&want).unwrap().norm();
        assert!(err < 1e-10, "{err}");
        // The covariance grew by the bias uncertainty and the angle random walk, and stays
        // positive definite.
        assert_healthy(&f);
        let p = f.attitude_covariance_rad2().unwrap();
        assert!(p.trace() > 3e-6, "{p}");
        assert_eq!(f.counters().propagations, 1000);
    }

    #[test]
    fn transition_matches_a_numerically_integrated_one() {
        // Φ₁₂ = -∫ exp(-[ω×] s) ds, against a fine Riemann sum, large and tiny angles.
        for (w, dt) in [
            (Vector3::new(0.4, -1.1, 2.0), 0.3),
            (Vector3::new(1e-6, 2e-6, -1e-6), 0.005),
        ] {
            let n = 20_000;
            let h = dt / n as f64;
            let mut sum = Matrix3::zeros();
            for i in 0..n {
                let s = (i as f64 + 0.5) * h;
                sum += UnitQuaternion::from_scaled_axis(-w * s)
                    .to_rotation_matrix()
                    .into_inner()
                    * h;
            }
            let got = integrated_rotation(&w, dt);
            assert!((got - sum).amax() < 1e-9 * dt.max(1.0), "{got} vs {sum}");
        }
    }

    #[test]
    fn vector_jacobian_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let q = random_quaternion(&mut rng);
            let r = UnitVector3::new_normalize(gauss3(&mut rng, 1.0));
            let h = |d: &Vector3<f64>| {
                (q * UnitQuaternion::from_scaled_axis(*d)).inverse_transform_vector(&r)
            };
            let predicted = q.inverse_transform_vector(&r);
            let jac = vector_measurement_jacobian(&predicted);
            let eps = 1e-6;
            for i in 0..3 {
                let mut d = Vector3::zeros();
                d[i] = eps;
                let fd = (h(&d) - h(&-d)) / (2.0 * eps);
                let col = jac.column(i);
                assert!((fd - col).norm() < 1e-8, "column {i}: {fd} vs {col}");
            }
        }
    }

    #[test]
    fn a_sun_sighting_informs_two_axes_only() {
        let mut f = AttitudeFilter::new(AttitudeFilterConfig::default()).unwrap();
        let q = UnitQuaternion::from_euler_angles(0.1, 0.2, -0.4);
        f.initialise(&q, 1e-2).unwrap();
        let sun = sun_map();
        let body = q.inverse_transform_vector(&sun);
        let tilted =
            UnitQuaternion::from_scaled_axis(body.cross(&Vector3::x()).normalize() * 1e-3) * body;
        let before = f.attitude_covariance_rad2().unwrap();
        let out = f
            .update_vector(&UnitVector3::new_normalize(tilted), &sun, 1e-3)
            .unwrap();
        assert!(matches!(out, UpdateOutcome::Applied { .. }), "{out:?}");
        let after = f.attitude_covariance_rad2().unwrap();
        let along = |p: &Matrix3<f64>| body.dot(&(p * body));
        // Unchanged but for the reset rotation G = I - [δθ/2 ×] (δθ ~ 1e-3 here).
        assert!((along(&after) / along(&before) - 1.0).abs() < 2e-3);
        let (e1, e2) = tangent_basis(&body);
        for e in [e1, e2] {
            let ratio = e.dot(&(after * e)) / e.dot(&(before * e));
            assert!(ratio < 0.02, "{ratio}");
        }
        // The estimate moved toward the measurement: the residual shrank.
        let predicted = f.attitude().unwrap().inverse_transform_vector(&sun);
        assert!((predicted - tilted).norm() < 0.1 * (body - tilted).norm());
        assert_healthy(&f);
    }

    #[test]
    fn bias_converges_with_a_10_hz_star_tracker() {
        // A poor gyro (5e-4 rad/s turn-on, ~100 deg/h) makes convergence plain to see.
        let gyro = GyroModel {
            turn_on_rad_s: 5e-4,
            ..SIM_GYRO
        };
        let steps = 120 * 200;
        let (f, truth) = simulate(11, gyro, steps, every(20), |_| false, |_, _, _| {});
        let err = truth.bias() - f.bias_rad_s().unwrap();
        let three_sigma = f.bias_3sigma_rad_s().unwrap();
        assert!(truth.bias().norm() > 2e-4, "{}", truth.bias());
        eprintln!(
            "bias error {:.3e} rad/s, 3 sigma {three_sigma:.3e}",
            err.norm()
        );
        for i in 0..3 {
            assert!(
                err[i].abs() <= three_sigma[i],
                "axis {i}: {err} vs {three_sigma}"
            );
            assert!(three_sigma[i] < 6e-6, "{three_sigma}");
        }
        // From ~5e-4 rad/s to a few 1e-6.
        assert!(err.norm() < 1e-5, "{err}");
        assert_healthy(&f);
    }

    #[test]
    fn attitude_error_is_within_0_02_deg_with_the_sim_star_tracker() {
        let mut sum_sq = 0.0;
        let mut n = 0;
        let (f, _) = simulate(
            5,
            SIM_GYRO,
            60 * 200,
            every(20),
            |_| false,
            |k, f, truth| {
                if k >= 10 * 200 {
                    sum_sq += f
                        .attitude_error_rad(&truth.attitude)
                        .unwrap()
                        .norm_squared();
                    n += 1;
                }
            },
        );
        let rms_per_axis = (sum_sq / (3.0 * n as f64)).sqrt();
        eprintln!("attitude rms per axis {rms_per_axis:.3e} rad");
        assert!(rms_per_axis <= 0.02_f64.to_radians(), "{rms_per_axis}");
        // Filtering beats the raw fix.
        assert!(rms_per_axis < 0.7 * STAR_SIGMA_RAD, "{rms_per_axis}");
        assert_eq!(f.counters().gated, 0);
        assert_eq!(f.counters().covariance_repairs, 0);
    }

    #[test]
    fn sun_sensor_alone_holds_attitude_inside_3_sigma_through_a_30_s_outage() {
        let outage = 30 * 200;
        let mut sigma_at_outage = Vector3::zeros();
        let mut checks = 0;
        let (f, truth) = simulate(
            21,
            SIM_GYRO,
            60 * 200,
            |k| k < outage && k % 20 == 19,
            every(40),
            |k, f, truth| {
                if k == outage {
                    sigma_at_outage = f.attitude_3sigma_rad().unwrap();
                }
                if k >= outage && k % 40 == 39 {
                    let e = f.attitude_error_rad(&truth.attitude).unwrap();
                    let bound = f.attitude_3sigma_rad().unwrap();
                    for i in 0..3 {
                        assert!(e[i].abs() <= bound[i], "t {k}: {e} vs {bound}");
                    }
                    checks += 1;
                }
            },
        );
        assert_eq!(checks, 150);
        // Without the star tracker the filter knows it is less sure.
        let sigma_end = f.attitude_3sigma_rad().unwrap();
        assert!(
            sigma_end.norm() > 1.2 * sigma_at_outage.norm(),
            "{sigma_end} vs {sigma_at_outage}"
        );
        let err = f.attitude_error_rad(&truth.attitude).unwrap().norm();
        eprintln!(
            "after the outage: error {err:.3e} rad, 3 sigma {sigma_end:.3e} (was {sigma_at_outage:.3e})"
        );
        assert!(err < 0.02_f64.to_radians(), "{err}");
    }

    #[test]
    fn nees_is_consistent_over_20_seeded_runs() {
        let runs = 20;
        let mut nees3 = 0.0;
        let mut nees6 = 0.0;
        for seed in 0..runs {
            let (f, truth) = simulate(
                100 + seed,
                SIM_GYRO,
                30 * 200,
                every(20),
                every(40),
                |_, _, _| {},
            );
            nees3 += f.nees_attitude(&truth.attitude).unwrap();
            nees6 += f.nees(&truth.attitude, &truth.bias()).unwrap();
        }
        let mean3 = nees3 / runs as f64;
        let mean6 = nees6 / runs as f64;
        eprintln!("mean NEES: attitude {mean3:.3} (3 dof), attitude+bias {mean6:.3} (6 dof)");
        // 99% two-sided intervals of the mean of 20 chi-square(3) / chi-square(6) draws:
        // chi2_60(0.005, 0.995) / 20 and chi2_120(0.005, 0.995) / 20.
        assert!(
            (35.53 / 20.0..=91.95 / 20.0).contains(&mean3),
            "attitude NEES {mean3}"
        );
        assert!(
            (83.85 / 20.0..=163.65 / 20.0).contains(&mean6),
            "full NEES {mean6}"
        );
    }

    #[test]
    fn an_uninitialised_filter_makes_nothing_up() {
        let mut f = AttitudeFilter::new(AttitudeFilterConfig::default()).unwrap();
        assert!(!f.is_initialised());
        assert_eq!(f.attitude(), None);
        assert_eq!(f.covariance(), None);
        assert!(f.estimate().is_err());
        assert_eq!(
            f.propagate(&Vector3::zeros(), 0.005),
            Err(PropagateError::NotInitialised)
        );
        let d = UnitVector3::new_normalize(Vector3::new(0.0, 0.0, 1.0));
        assert_eq!(
            f.update_vector(&d, &d, 1e-3),
            Err(MeasurementError::NotInitialised)
        );
        // A bad fix does not initialise it either.
        assert!(
            f.update_star_tracker(&UnitQuaternion::identity(), 0.0)
                .is_err()
        );
        assert!(!f.is_initialised());
        let q = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.5);
        assert_eq!(
            f.update_star_tracker(&q, STAR_SIGMA_RAD),
            Ok(UpdateOutcome::Initialised)
        );
        assert_eq!(f.attitude(), Some(q));
        let p = f.attitude_covariance_rad2().unwrap();
        assert!((p - Matrix3::from_diagonal_element(STAR_SIGMA_RAD.powi(2))).amax() < 1e-20);
        assert_eq!(f.estimate().unwrap().source, "attitude_mekf");
    }

    fn converged() -> AttitudeFilter {
        simulate(8, SIM_GYRO, 10 * 200, every(20), |_| false, |_, _, _| {}).0
    }

    #[test]
    fn bad_gyro_samples_are_rejected_and_leave_the_state_unchanged() {
        let mut f = converged();
        let before = f.state;
        let cases: [(Vector3<f64>, f64); 8] = [
            (Vector3::new(f64::NAN, 0.0, 0.0), 0.005),
            (Vector3::new(0.0, f64::INFINITY, 0.0), 0.005),
            (Vector3::new(0.0, 0.0, 1e3), 0.005),
            (Vector3::zeros(), 0.0),
            (Vector3::zeros(), -0.005),
            (Vector3::zeros(), f64::NAN),
            (Vector3::zeros(), f64::INFINITY),
            (Vector3::zeros(), 5.0),
        ];
        for (w, dt) in cases {
            let r = f.propagate(&w, dt);
            assert!(r.is_err(), "{w} {dt}: {r:?}");
            assert_eq!(f.state, before);
        }
        assert_eq!(
            f.propagate(&Vector3::new(f64::NAN, 0.0, 0.0), 0.005),
            Err(PropagateError::NonFiniteRate)
        );
        assert_eq!(f.counters().rejected_inputs, 9);
    }

    #[test]
    fn bad_star_fixes_are_rejected_and_leave_the_state_unchanged() {
        let mut f = converged();
        let before = f.state;
        let q = f.attitude().unwrap();
        for sigma in [0.0, -1e-4, f64::NAN, f64::INFINITY, 1e-12, 10.0] {
            let r = f.update_star_tracker(&q, sigma);
            assert!(
                matches!(r, Err(MeasurementError::SigmaOutOfRange { .. })),
                "{sigma}: {r:?}"
            );
            assert_eq!(f.state, before);
        }
        let nan = UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
        assert_eq!(
            f.update_star_tracker(&nan, STAR_SIGMA_RAD),
            Err(MeasurementError::NonFinite)
        );
        let zero = UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, 0.0, 0.0));
        assert_eq!(
            f.update_star_tracker(&zero, STAR_SIGMA_RAD),
            Err(MeasurementError::NotUnit { norm: 0.0 })
        );
        let bad_dir = UnitVector3::new_unchecked(Vector3::new(f64::NAN, 0.0, 0.0));
        let sun = sun_map();
        assert_eq!(
            f.update_vector(&bad_dir, &sun, 1e-3),
            Err(MeasurementError::NonFinite)
        );
        assert!(f.update_vector(&sun, &sun, f64::NAN).is_err());
        assert_eq!(f.state, before);
    }

    #[test]
    fn an_outlier_fix_is_gated_and_counted() {
        let mut f = converged();
        let before = f.state;
        let q = f.attitude().unwrap() * UnitQuaternion::from_scaled_axis(Vector3::x() * 1e-2);
        let out = f.update_star_tracker(&q, STAR_SIGMA_RAD).unwrap();
        let UpdateOutcome::Gated { nis, threshold } = out else {
            panic!("{out:?}");
        };
        assert!(nis > threshold && threshold == GateLevel::P9999.threshold(3));
        assert_eq!(f.counters().gated, 1);
        assert_eq!(f.state, before);
        // A sun sighting 5 deg off is gated too.
        let sun = sun_map();
        let off = f.attitude().unwrap() * UnitQuaternion::from_scaled_axis(Vector3::y() * 0.09);
        let m = off.inverse_transform_vector(&sun);
        let out = f
            .update_vector(&UnitVector3::new_normalize(m), &sun, SUN_SIGMA_RAD)
            .unwrap();
        assert!(matches!(out, UpdateOutcome::Gated { .. }), "{out:?}");
        assert_eq!(f.state, before);
    }

    #[test]
    fn gate_thresholds_are_chi_square_quantiles() {
        assert_eq!(GateLevel::Off.threshold(3), f64::INFINITY);
        assert!((GateLevel::P99.threshold(3) - 11.3449).abs() < 1e-3);
        // Wilson-Hilferty above 3 dof: within ~1% in these tails (22.458, 23.209).
        assert!((GateLevel::P999.threshold(6) / 22.458 - 1.0).abs() < 0.015);
        assert!((GateLevel::P99.threshold(10) / 23.209 - 1.0).abs() < 0.01);
    }

    #[test]
    fn bad_configs_are_refused() {
        let cfg = AttitudeFilterConfig {
            gyro_arw_rad_sqrt_s: f64::NAN,
            ..AttitudeFilterConfig::default()
        };
        assert!(matches!(
            AttitudeFilter::new(cfg),
            Err(ConfigError::NotPositive {
                field: "gyro_arw_rad_sqrt_s",
                ..
            })
        ));
        let d = AttitudeFilterConfig::default();
        assert!((d.gyro_arw_rad_sqrt_s - 1e-4 * 0.005_f64.sqrt()).abs() < 1e-15);
        assert!((d.initial_bias_sigma_rad_s - 1.118e-5).abs() < 1e-8);
    }

    #[test]
    fn ensure_spd_repairs_an_indefinite_matrix() {
        let mut p = Matrix6::identity();
        p[(0, 1)] = 2.0;
        p[(1, 0)] = 2.0;
        let floor = Vector6::repeat(1e-12);
        assert!(ensure_spd(&mut p, &floor, &Vector6::repeat(1.0)));
        assert!(p.cholesky().is_some());
        let mut nan = Matrix6::identity() * f64::NAN;
        assert!(ensure_spd(&mut nan, &floor, &Vector6::repeat(2.0)));
        assert_eq!(nan, Matrix6::identity() * 2.0);
        let mut ok = Matrix6::identity();
        assert!(!ensure_spd(&mut ok, &floor, &floor));
    }

    /// Seeded garbage: huge and non-finite rates, tiny, huge and negative time steps,
    /// random fixes and sightings with absurd sigmas, restarts. The state never takes a NaN
    /// and the covariance never stops being symmetric positive definite.
    #[test]
    fn fuzz_never_breaks_the_invariants() {
        let sigmas = [
            0.0,
            -1.0,
            f64::NAN,
            f64::INFINITY,
            1e-300,
            1e-12,
            MIN_SIGMA_RAD,
            1e-6,
            STAR_SIGMA_RAD,
            0.1,
            MAX_SIGMA_RAD,
            10.0,
        ];
        let dts = [
            IMU_DT_S,
            1e-300,
            1e-12,
            1e-6,
            0.5,
            1.0,
            1.0000001,
            1e3,
            -0.005,
            0.0,
            f64::NAN,
        ];
        let mut applied = 0;
        for seed in 0..60u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let gate = [GateLevel::Off, GateLevel::P99, GateLevel::P9999][seed as usize % 3];
            let cfg = AttitudeFilterConfig {
                gate,
                ..AttitudeFilterConfig::default()
            };
            let mut f = AttitudeFilter::new(cfg).unwrap();
            for _ in 0..600 {
                let sigma = sigmas[rng.random_range(0..sigmas.len())];
                match rng.random_range(0..10) {
                    0..=4 => {
                        let w = match rng.random_range(0..6) {
                            0 => Vector3::new(f64::NAN, 1.0, 0.0),
                            1 => gauss3(&mut rng, 1e6),
                            2 => gauss3(&mut rng, 5.0),
                            _ => gauss3(&mut rng, 0.1),
                        };
                        let dt = dts[rng.random_range(0..dts.len())];
                        let _ = f.propagate(&w, dt);
                    }
                    5..=6 => {
                        let q = match (rng.random_range(0..4), f.attitude()) {
                            (0, _) | (_, None) => random_quaternion(&mut rng),
                            (1, _) => {
                                UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, 0.0, 0.0))
                            }
                            (_, Some(q)) => {
                                q * UnitQuaternion::from_scaled_axis(gauss3(&mut rng, 1e-3))
                            }
                        };
                        let _ = f.update_star_tracker(&q, sigma);
                    }
                    7..=8 => {
                        let m = UnitVector3::new_normalize(gauss3(&mut rng, 1.0));
                        let r = UnitVector3::new_normalize(gauss3(&mut rng, 1.0));
                        let _ = f.update_vector(&m, &r, sigma);
                    }
                    _ => {
                        let q = random_quaternion(&mut rng);
                        let _ = f.initialise(&q, sigma);
                    }
                }
                assert_healthy(&f);
            }
            let c = f.counters();
            applied += c.propagations + c.star_tracker_updates + c.vector_updates;
        }
        // The garbage did reach the filter's arithmetic, not only its input checks.
        assert!(applied > 5_000, "{applied}");
    }
}
