//! Doppler velocimeter: lander velocity from the two-way Doppler shifts of N radar beams.
//!
//! # Model and conventions
//!
//! - Beam `i` points along the unit vector `u_i` in the body frame (FLU: x forward, y left, z
//!   up). Down-looking beams have `u_i.z < 0`. The simulator's beams lean `t` off body -z toward
//!   azimuth `a` (from body +x toward +y): `u = (sin t cos a, sin t sin a, -cos t)`.
//! - `v_i = v_body . u_i` is the lander's velocity relative to the (fixed) ground along the beam,
//!   **positive while closing** (moving toward the illuminated ground point), in m/s.
//! - The echo comes back at the exact two-way frequency `F_r = F_t (1 + v/c) / (1 - v/c)`; the
//!   reported shift is `F_d = F_r - F_t = 2 v F_t / (c - v)`, positive while closing. Inverting:
//!   `v = c F_d / (2 F_t + F_d)` ([`radial_velocity_exact_m_s`]); to first order in `v/c`,
//!   `F_d ≈ 2 v F_t / c` ([`radial_velocity_approx_m_s`]). Their ratio is `1 + F_d / (2 F_t)`,
//!   i.e. they differ by about `v / c` relative (3e-8 at 10 m/s).
//!
//! # The seed paper's three-beam closed form
//!
//! The paper points three beams, each `θ` (30°) off the lander's axis, at three corners of a
//! square and writes `V1 = (Vx + Vy) s/√2 + Vz c`, `V2 = (-Vx + Vy) s/√2 + Vz c`,
//! `V3 = (-Vx - Vy) s/√2 + Vz c` (`s = sin θ`, `c = cos θ`), hence
//! `Vx = (V1 − V2)/(√2 s)`, `Vy = (V2 − V3)/(√2 s)`, `Vz = (V1 + V3)/(2 c)`. Those equations
//! are `V_i = v . u_i` with `u_i = (±s/√2, ±s/√2, +c)`: beam azimuths 45°, 135°, 225° and the
//! paper's z axis along the boresight **toward the ground**. In this crate's body frame (z up,
//! beams `u = (s cos a, s sin a, -c)`, the simulator's default geometry) the same beams give
//! `V1 + V3 = -2 c v_z`, so [`three_beam_closed_form_m_s`] returns
//! `(V1 − V2)/(√2 s), (V2 − V3)/(√2 s), −(V1 + V3)/(2 c)`: the paper's `Vz` is the descent
//! rate, `−v_z`. (The paper also writes `V = c Δf / f0`; for a two-way echo it is
//! `c Δf / (2 f0)`, which is what [`radial_velocity_approx_m_s`] uses.)
//!
//! # General solution and fault detection
//!
//! [`solve_velocity`] takes N beams with their sigmas and solves the weighted least squares
//! `v = (Hᵀ W H)⁻¹ Hᵀ W y` (rows of `H` are `u_iᵀ`, `W = diag(1/σ_i²)`), covariance
//! `(Hᵀ W H)⁻¹`. An optional prior velocity (e.g. the filter's IMU-propagated prediction) adds its
//! information matrix. Beams with non-finite values, non-unit directions, bad sigmas or quality
//! below the threshold are rejected by index before the fit. Geometry is rejected when the
//! smallest singular value of `H` (unit rows, weights left out) is below
//! [`DopplerSolverConfig::min_singular_value`]: the beams cannot span 3-D.
//!
//! With redundancy (`dof = N − 3`, plus 3 with a prior) the normalised residual sum `χ²` is
//! tested against its `chi2_probability` quantile. On failure the beam with the largest
//! standardised residual `w_i = r_i / √S_ii` (`S = R − H P Hᵀ`, the residual covariance) is
//! excluded and the fit repeated, but only when that beam can be told apart from every other
//! one: the correlation `S_kj / √(S_kk S_jj)` of their tests must stay below
//! `max_test_correlation`. With four beams and no prior there is one redundancy, every
//! standardised residual has the same magnitude, and a detected fault cannot be isolated: the
//! result is [`DopplerError::FaultNotIsolable`], not a guess. Isolation needs five beams (in a
//! geometry without mirror pairs) or a prior. With exactly three usable beams and no prior there
//! is nothing to check against and the solution is [`SolutionStatus::Degraded`]. (The
//! simulator's default sensor has three beams.)
//!
//! # Attitude covariance
//!
//! The attitude error is the body-frame small angle `δθ` of the right perturbation
//! `R_true = R · exp([δθ]×)` (the multiplicative-filter convention); its covariance is `P_θ`, rad².
//! A body vector `x` maps to `R x` with covariance `R (P_x + [x]× P_θ [x]×ᵀ) Rᵀ`.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::lander::VectorEstimate;
use crate::SPEED_OF_LIGHT_M_S;
use crate::frame::{DopplerBeam, DopplerEpoch};

/// How far a beam direction's norm may be from 1.
const UNIT_TOLERANCE: f64 = 1e-6;

/// The exact two-way shift, Hz, for a closing speed `v_along_m_s` (positive toward the ground):
/// `F_d = 2 v F_t / (c - v)`.
pub fn two_way_shift_hz(carrier_hz: f64, v_along_m_s: f64) -> f64 {
    carrier_hz * 2.0 * v_along_m_s / (SPEED_OF_LIGHT_M_S - v_along_m_s)
}

/// The closing speed along the beam, m/s, from the exact two-way relation:
/// `v = c F_d / (2 F_t + F_d)`. Physical for `carrier_hz > 0` and `shift_hz > -carrier_hz`
/// (`v > -c`).
pub fn radial_velocity_exact_m_s(carrier_hz: f64, shift_hz: f64) -> f64 {
    SPEED_OF_LIGHT_M_S * shift_hz / (2.0 * carrier_hz + shift_hz)
}

/// The closing speed along the beam, m/s, to first order in `v / c`: `v = c F_d / (2 F_t)`.
pub fn radial_velocity_approx_m_s(carrier_hz: f64, shift_hz: f64) -> f64 {
    SPEED_OF_LIGHT_M_S * shift_hz / (2.0 * carrier_hz)
}

/// `dv / dF_d` of [`radial_velocity_exact_m_s`], m/s per Hz: `2 c F_t / (2 F_t + F_d)²`.
pub fn radial_velocity_per_hz(carrier_hz: f64, shift_hz: f64) -> f64 {
    let d = 2.0 * carrier_hz + shift_hz;
    2.0 * SPEED_OF_LIGHT_M_S * carrier_hz / (d * d)
}

/// The paper's three beams in the body frame: `off_nadir_rad` from body -z toward azimuths
/// 45°, 135° and 225° (from +x toward +y), the corners (+,+), (−,+), (−,−) of a square.
pub fn square_corner_beams_body(off_nadir_rad: f64) -> [Vector3<f64>; 3] {
    let (s, c) = off_nadir_rad.sin_cos();
    let k = s / std::f64::consts::SQRT_2;
    [
        Vector3::new(k, k, -c),
        Vector3::new(-k, k, -c),
        Vector3::new(-k, -k, -c),
    ]
}

/// The seed paper's closed form on [`square_corner_beams_body`]: body velocity, m/s, from the
/// three closing speeds `v1`, `v2`, `v3` (positive closing) of the beams at 45°, 135°, 225°.
/// `z` is up, so `v_z = -(V1 + V3) / (2 cos θ)` (the paper's `Vz` is the descent rate).
pub fn three_beam_closed_form_m_s(v1: f64, v2: f64, v3: f64, off_nadir_rad: f64) -> Vector3<f64> {
    let (s, c) = off_nadir_rad.sin_cos();
    let k = std::f64::consts::SQRT_2 * s;
    Vector3::new((v1 - v2) / k, (v2 - v3) / k, -(v1 + v3) / (2.0 * c))
}

/// One beam's closing speed, ready for the solver.
#[derive(Debug, Clone, PartialEq)]
pub struct BeamMeasurement {
    /// Unit direction, body frame.
    pub direction_body: Vector3<f64>,
    /// Closing speed along the beam, m/s (positive closing).
    pub radial_velocity_m_s: f64,
    /// One-sigma noise of `radial_velocity_m_s`, m/s.
    pub sigma_m_s: f64,
    /// Reported quality in [0, 1] (1 when the sensor gives none).
    pub quality: f32,
}

impl BeamMeasurement {
    /// Converts a frame beam with the exact two-way relation; `shift_sigma_hz` is the shift's
    /// white noise, propagated through `dv/dF_d`.
    pub fn from_frame_beam(
        beam: &DopplerBeam,
        shift_sigma_hz: f64,
    ) -> Result<BeamMeasurement, BeamRejection> {
        let carrier_hz = beam.carrier_hz;
        if !carrier_hz.is_finite() || carrier_hz <= 0.0 {
            return Err(BeamRejection::InvalidCarrier { carrier_hz });
        }
        let shift_hz = beam.doppler_shift_hz;
        if !shift_hz.is_finite() {
            return Err(BeamRejection::NonFiniteShift { shift_hz });
        }
        if shift_hz <= -carrier_hz {
            // F_d = 2 v F_t / (c - v) > -F_t for every v > -c.
            return Err(BeamRejection::ShiftOutOfRange {
                shift_hz,
                carrier_hz,
            });
        }
        if !shift_sigma_hz.is_finite() || shift_sigma_hz <= 0.0 {
            return Err(BeamRejection::InvalidSigma {
                sigma: shift_sigma_hz,
            });
        }
        Ok(BeamMeasurement {
            direction_body: beam.direction_body.into_inner(),
            radial_velocity_m_s: radial_velocity_exact_m_s(carrier_hz, shift_hz),
            sigma_m_s: radial_velocity_per_hz(carrier_hz, shift_hz) * shift_sigma_hz,
            quality: beam.quality,
        })
    }
}

/// A prior velocity to test the beams against (e.g. the filter's prediction).
#[derive(Debug, Clone, PartialEq)]
pub struct VelocityPrior {
    pub velocity_body_m_s: Vector3<f64>,
    /// Covariance, (m/s)², symmetric positive definite.
    pub covariance: Matrix3<f64>,
}

/// Tuning of [`solve_velocity`].
#[derive(Debug, Clone, PartialEq)]
pub struct DopplerSolverConfig {
    /// Beams reporting a lower quality are left out.
    pub min_quality: f32,
    /// The χ² test passes below this quantile of χ²(dof).
    pub chi2_probability: f64,
    /// Smallest allowed singular value of the unit-row beam matrix (noise amplification is at
    /// most its inverse).
    pub min_singular_value: f64,
    /// Two beams' residual tests correlated above this cannot be told apart.
    pub max_test_correlation: f64,
    /// Most beams excluded as faulty in one epoch.
    pub max_fault_exclusions: usize,
}

impl Default for DopplerSolverConfig {
    fn default() -> Self {
        DopplerSolverConfig {
            min_quality: 0.5,
            chi2_probability: 0.999,
            min_singular_value: 0.1,
            max_test_correlation: 0.98,
            max_fault_exclusions: 2,
        }
    }
}

/// Why one beam was left out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BeamRejection {
    #[error("direction_body is not finite")]
    NonFiniteDirection,
    #[error("direction_body has norm {norm}, not 1")]
    NonUnitDirection { norm: f64 },
    #[error("radial_velocity_m_s is {value}, not finite")]
    NonFiniteRadialVelocity { value: f64 },
    #[error("sigma is {sigma}: it must be finite and positive")]
    InvalidSigma { sigma: f64 },
    #[error("quality {quality} is below the minimum {min}")]
    LowQuality { quality: f32, min: f32 },
    #[error("carrier_hz is {carrier_hz}: it must be finite and positive")]
    InvalidCarrier { carrier_hz: f64 },
    #[error("doppler_shift_hz is {shift_hz}, not finite")]
    NonFiniteShift { shift_hz: f64 },
    #[error("doppler_shift_hz {shift_hz} is beyond any physical echo of carrier {carrier_hz} Hz")]
    ShiftOutOfRange { shift_hz: f64, carrier_hz: f64 },
    #[error(
        "faulty: standardised residual {normalized_residual:.2} while chi2 {chi2:.2} exceeded \
         {threshold:.2}"
    )]
    FaultDetected {
        normalized_residual: f64,
        chi2: f64,
        threshold: f64,
    },
}

/// A beam left out, by its index in the input.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcludedBeam {
    pub index: usize,
    pub reason: BeamRejection,
}

/// Why a solution is usable but unchecked.
#[derive(Debug, Clone, PartialEq)]
pub enum DegradedReason {
    /// Exactly three beams and no prior: no redundancy, the beams were not checked.
    NoRedundancy { used_beams: usize },
}

impl std::fmt::Display for DegradedReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DegradedReason::NoRedundancy { used_beams } => write!(
                f,
                "{used_beams} beams and no prior: no redundancy, a faulty beam would go unseen"
            ),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum SolutionStatus {
    /// Checked: the residuals pass the χ² test.
    Ok,
    Degraded(DegradedReason),
}

/// A velocity from the beams.
#[derive(Debug, Clone, PartialEq)]
pub struct DopplerSolution {
    /// Lander velocity relative to the ground, body frame, m/s.
    pub velocity_body_m_s: Vector3<f64>,
    /// Its covariance, (m/s)².
    pub covariance: Matrix3<f64>,
    /// Input indices of the beams in the fit.
    pub used: Vec<usize>,
    /// Input indices left out, with the reason.
    pub excluded: Vec<ExcludedBeam>,
    /// Sum of squared normalised residuals (beams and prior) of the final fit.
    pub chi2: f64,
    /// Degrees of freedom of `chi2`.
    pub dof: usize,
    /// The χ² bound the final fit passed; None without redundancy.
    pub chi2_threshold: Option<f64>,
    pub status: SolutionStatus,
}

impl DopplerSolution {
    /// As a body-frame state field (source "doppler").
    pub fn velocity_body(&self) -> VectorEstimate {
        VectorEstimate {
            value: self.velocity_body_m_s,
            covariance: Some(self.covariance),
            source: "doppler",
        }
    }

    /// As a map-frame state field through the body -> map `attitude` and its covariance
    /// (see the module notes for the convention).
    pub fn velocity_map(
        &self,
        attitude: &UnitQuaternion<f64>,
        attitude_covariance: Option<&Matrix3<f64>>,
    ) -> VectorEstimate {
        let (value, covariance) = body_vector_to_map(
            &self.velocity_body_m_s,
            &self.covariance,
            attitude,
            attitude_covariance,
        );
        VectorEstimate {
            value,
            covariance: Some(covariance),
            source: "doppler",
        }
    }
}

/// `R x` and its covariance `R (P_x + [x]× P_θ [x]×ᵀ) Rᵀ` for a body vector `x` with covariance
/// `P_x` and a body -> map attitude `R` with body-frame small-angle covariance `P_θ`.
pub fn body_vector_to_map(
    vector_body: &Vector3<f64>,
    covariance_body: &Matrix3<f64>,
    attitude: &UnitQuaternion<f64>,
    attitude_covariance: Option<&Matrix3<f64>>,
) -> (Vector3<f64>, Matrix3<f64>) {
    let r = attitude.to_rotation_matrix().into_inner();
    let mut p = *covariance_body;
    if let Some(p_theta) = attitude_covariance {
        let x = vector_body.cross_matrix();
        p += x * p_theta * x.transpose();
    }
    (r * vector_body, r * p * r.transpose())
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DopplerError {
    #[error(
        "only {usable} usable beams of {total}: a 3-D velocity needs at least 3 (left out: {})",
        describe(excluded)
    )]
    TooFewBeams {
        usable: usize,
        total: usize,
        excluded: Vec<ExcludedBeam>,
    },
    #[error(
        "beams cannot span 3-D: smallest singular value {smallest_singular_value:.3e} of the \
         unit beam matrix (beams {used:?}) is below {threshold} (condition number \
         {condition_number:.3e})"
    )]
    DegenerateGeometry {
        smallest_singular_value: f64,
        condition_number: f64,
        threshold: f64,
        used: Vec<usize>,
    },
    #[error(
        "beams {used:?} disagree (chi2 {chi2:.2} > {threshold:.2} with {dof} dof) and the faulty \
         one cannot be singled out: {why}"
    )]
    FaultNotIsolable {
        chi2: f64,
        threshold: f64,
        dof: usize,
        used: Vec<usize>,
        why: String,
    },
    #[error("prior {field} is invalid: {why}")]
    InvalidPrior { field: &'static str, why: String },
    #[error("config {field} is {value}: expected {expected}")]
    InvalidConfig {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
}

fn describe(excluded: &[ExcludedBeam]) -> String {
    if excluded.is_empty() {
        return "none".to_owned();
    }
    excluded
        .iter()
        .map(|e| format!("beam {}: {}", e.index, e.reason))
        .collect::<Vec<_>>()
        .join("; ")
}

/// A beam that passed the checks.
#[derive(Debug, Clone, Copy)]
struct Row {
    index: usize,
    u: Vector3<f64>,
    y: f64,
    sigma: f64,
}

/// Solves one epoch's frame beams: each shift through the exact relation, `shift_sigma_hz` the
/// shifts' white noise. Frame beams that cannot be converted are excluded by index.
pub fn solve_epoch(
    epoch: &DopplerEpoch,
    shift_sigma_hz: f64,
    prior: Option<&VelocityPrior>,
    config: &DopplerSolverConfig,
) -> Result<DopplerSolution, DopplerError> {
    let beams: Vec<Result<BeamMeasurement, BeamRejection>> = epoch
        .beams
        .iter()
        .map(|b| BeamMeasurement::from_frame_beam(b, shift_sigma_hz))
        .collect();
    solve_inner(&beams, prior, config)
}

/// Weighted least squares velocity from N beams, with χ² fault detection and exclusion (see
/// the module notes).
pub fn solve_velocity(
    beams: &[BeamMeasurement],
    prior: Option<&VelocityPrior>,
    config: &DopplerSolverConfig,
) -> Result<DopplerSolution, DopplerError> {
    let beams: Vec<Result<BeamMeasurement, BeamRejection>> =
        beams.iter().cloned().map(Ok).collect();
    solve_inner(&beams, prior, config)
}

fn check_config(config: &DopplerSolverConfig) -> Result<(), DopplerError> {
    let bad = |field, value: f64, expected| {
        Err(DopplerError::InvalidConfig {
            field,
            value,
            expected,
        })
    };
    let q = f64::from(config.min_quality);
    if !(0.0..=1.0).contains(&q) {
        return bad("min_quality", q, "in [0, 1]");
    }
    let p = config.chi2_probability;
    if !(p > 0.0 && p < 1.0) {
        return bad("chi2_probability", p, "in (0, 1)");
    }
    let s = config.min_singular_value;
    if !(s.is_finite() && s > 0.0) {
        return bad("min_singular_value", s, "finite and positive");
    }
    let c = config.max_test_correlation;
    if !(c > 0.0 && c <= 1.0) {
        return bad("max_test_correlation", c, "in (0, 1]");
    }
    Ok(())
}

fn check_beam(beam: &BeamMeasurement, min_quality: f32) -> Result<(), BeamRejection> {
    let u = &beam.direction_body;
    if !u.iter().all(|c| c.is_finite()) {
        return Err(BeamRejection::NonFiniteDirection);
    }
    let norm = u.norm();
    if (norm - 1.0).abs() > UNIT_TOLERANCE {
        return Err(BeamRejection::NonUnitDirection { norm });
    }
    if !beam.radial_velocity_m_s.is_finite() {
        return Err(BeamRejection::NonFiniteRadialVelocity {
            value: beam.radial_velocity_m_s,
        });
    }
    if !beam.sigma_m_s.is_finite() || beam.sigma_m_s <= 0.0 {
        return Err(BeamRejection::InvalidSigma {
            sigma: beam.sigma_m_s,
        });
    }
    if !beam.quality.is_finite() || beam.quality < min_quality {
        return Err(BeamRejection::LowQuality {
            quality: beam.quality,
            min: min_quality,
        });
    }
    Ok(())
}

/// A prior as mean and information matrix.
type PriorInformation = (Vector3<f64>, Matrix3<f64>);

/// The prior as mean and information matrix.
fn prior_information(
    prior: Option<&VelocityPrior>,
) -> Result<Option<PriorInformation>, DopplerError> {
    let Some(prior) = prior else {
        return Ok(None);
    };
    if !prior.velocity_body_m_s.iter().all(|c| c.is_finite()) {
        return Err(DopplerError::InvalidPrior {
            field: "velocity_body_m_s",
            why: "not finite".to_owned(),
        });
    }
    let p = &prior.covariance;
    if !p.iter().all(|c| c.is_finite()) || (p - p.transpose()).abs().max() > 1e-9 * p.abs().max() {
        return Err(DopplerError::InvalidPrior {
            field: "covariance",
            why: "not finite and symmetric".to_owned(),
        });
    }
    let info = p
        .cholesky()
        .map(|c| c.inverse())
        .ok_or_else(|| DopplerError::InvalidPrior {
            field: "covariance",
            why: "not positive definite".to_owned(),
        })?;
    Ok(Some((prior.velocity_body_m_s, info)))
}

/// Rejects beam sets that do not span 3-D (unit rows, weights left out).
fn check_geometry(rows: &[Row], threshold: f64) -> Result<(), DopplerError> {
    let gram = rows
        .iter()
        .fold(Matrix3::zeros(), |g, r| g + r.u * r.u.transpose());
    let eig = gram.symmetric_eigen();
    let smallest = eig.eigenvalues.min().max(0.0).sqrt();
    let largest = eig.eigenvalues.max().max(0.0).sqrt();
    if smallest < threshold {
        return Err(DopplerError::DegenerateGeometry {
            smallest_singular_value: smallest,
            condition_number: if smallest > 0.0 {
                largest / smallest
            } else {
                f64::INFINITY
            },
            threshold,
            used: rows.iter().map(|r| r.index).collect(),
        });
    }
    Ok(())
}

struct Fit {
    x: Vector3<f64>,
    p: Matrix3<f64>,
    chi2: f64,
}

fn fit(rows: &[Row], prior: Option<&PriorInformation>) -> Option<Fit> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for r in rows {
        let w = 1.0 / (r.sigma * r.sigma);
        a += r.u * r.u.transpose() * w;
        b += r.u * (r.y * w);
    }
    if let Some((mean, info)) = prior {
        a += info;
        b += info * mean;
    }
    let p = a.cholesky()?.inverse();
    let x = p * b;
    let mut chi2: f64 = rows
        .iter()
        .map(|r| ((r.y - r.u.dot(&x)) / r.sigma).powi(2))
        .sum();
    if let Some((mean, info)) = prior {
        let e = x - mean;
        chi2 += e.dot(&(info * e));
    }
    Some(Fit { x, p, chi2 })
}

/// The beam to exclude (its position in `rows` and its standardised residual), or why none
/// can be singled out.
fn isolate(rows: &[Row], fit: &Fit, max_correlation: f64) -> Result<(usize, f64), String> {
    // Residual covariance S = R - H P Hᵀ.
    let s = |i: &Row, j: &Row| {
        let shared = i.u.dot(&(fit.p * j.u));
        if i.index == j.index {
            i.sigma * i.sigma - shared
        } else {
            -shared
        }
    };
    let mut best: Option<(usize, f64, f64)> = None;
    for (k, r) in rows.iter().enumerate() {
        let skk = s(r, r);
        // A beam with no residual variance is not checked by the others.
        if skk <= 1e-12 * r.sigma * r.sigma {
            continue;
        }
        let w = (r.y - r.u.dot(&fit.x)) / skk.sqrt();
        if best.is_none_or(|(_, bw, _)| w.abs() > bw.abs()) {
            best = Some((k, w, skk));
        }
    }
    let Some((k, w, skk)) = best else {
        return Err("no beam's residual is checked by the others".to_owned());
    };
    let rk = rows.get(k).ok_or("internal: beam index")?;
    for (j, rj) in rows.iter().enumerate() {
        if j == k {
            continue;
        }
        let sjj = s(rj, rj);
        if sjj <= 1e-12 * rj.sigma * rj.sigma {
            continue;
        }
        let rho = s(rk, rj) / (skk * sjj).sqrt();
        if rho.abs() > max_correlation {
            return Err(format!(
                "beams {} and {} have residual tests correlated at {rho:.3} (limit \
                 {max_correlation}): {} beams in this geometry leave too little redundancy to \
                 tell them apart",
                rk.index,
                rj.index,
                rows.len(),
            ));
        }
    }
    Ok((k, w))
}

fn solve_inner(
    beams: &[Result<BeamMeasurement, BeamRejection>],
    prior: Option<&VelocityPrior>,
    config: &DopplerSolverConfig,
) -> Result<DopplerSolution, DopplerError> {
    check_config(config)?;
    let prior = prior_information(prior)?;
    let mut excluded = Vec::new();
    let mut rows = Vec::with_capacity(beams.len());
    for (index, beam) in beams.iter().enumerate() {
        match beam
            .as_ref()
            .map_err(Clone::clone)
            .and_then(|b| check_beam(b, config.min_quality).map(|()| b))
        {
            Ok(b) => rows.push(Row {
                index,
                u: b.direction_body,
                y: b.radial_velocity_m_s,
                sigma: b.sigma_m_s,
            }),
            Err(reason) => excluded.push(ExcludedBeam { index, reason }),
        }
    }
    let mut fault_exclusions = 0;
    // With a prior (the navigation filter's prediction), a faulty beam may be excluded down to
    // two beams: the prior carries the third dimension, and is what singles the fault out.
    let min_after_exclusion = if prior.is_some() { 2 } else { 3 };
    loop {
        if rows.len() < 3 && (fault_exclusions == 0 || prior.is_none()) {
            return Err(DopplerError::TooFewBeams {
                usable: rows.len(),
                total: beams.len(),
                excluded,
            });
        }
        // The beams as sent must span 3-D; after a fault exclusion with a prior they need not.
        if fault_exclusions == 0 || prior.is_none() {
            check_geometry(&rows, config.min_singular_value)?;
        }
        let Some(f) = fit(&rows, prior.as_ref()) else {
            // Unreachable after the geometry check with positive sigmas; kept as an error.
            return Err(DopplerError::DegenerateGeometry {
                smallest_singular_value: 0.0,
                condition_number: f64::INFINITY,
                threshold: config.min_singular_value,
                used: rows.iter().map(|r| r.index).collect(),
            });
        };
        let dof = (rows.len() + if prior.is_some() { 3 } else { 0 }).saturating_sub(3);
        let used: Vec<usize> = rows.iter().map(|r| r.index).collect();
        let solution = |chi2_threshold, status, excluded| DopplerSolution {
            velocity_body_m_s: f.x,
            covariance: f.p,
            used: used.clone(),
            excluded,
            chi2: f.chi2,
            dof,
            chi2_threshold,
            status,
        };
        if dof == 0 {
            return Ok(solution(
                None,
                SolutionStatus::Degraded(DegradedReason::NoRedundancy {
                    used_beams: rows.len(),
                }),
                excluded,
            ));
        }
        let threshold = chi_square_quantile(config.chi2_probability, dof).unwrap_or(f64::INFINITY);
        if f.chi2 <= threshold {
            return Ok(solution(Some(threshold), SolutionStatus::Ok, excluded));
        }
        let not_isolable = |why: String| DopplerError::FaultNotIsolable {
            chi2: f.chi2,
            threshold,
            dof,
            used: used.clone(),
            why,
        };
        if fault_exclusions >= config.max_fault_exclusions {
            return Err(not_isolable(format!(
                "already excluded {fault_exclusions} beams (limit {})",
                config.max_fault_exclusions
            )));
        }
        if rows.len() <= min_after_exclusion {
            return Err(not_isolable(format!(
                "only {} beams left{}: excluding one would leave too few",
                rows.len(),
                if prior.is_some() {
                    " with the prior"
                } else {
                    ""
                }
            )));
        }
        let (k, w) = isolate(&rows, &f, config.max_test_correlation).map_err(not_isolable)?;
        let row = rows.remove(k);
        excluded.push(ExcludedBeam {
            index: row.index,
            reason: BeamRejection::FaultDetected {
                normalized_residual: w,
                chi2: f.chi2,
                threshold,
            },
        });
        fault_exclusions += 1;
    }
}

/// The standard normal quantile (Acklam's rational approximation, relative error < 1.2e-9).
/// None outside (0, 1).
pub fn normal_quantile(probability: f64) -> Option<f64> {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const LOW: f64 = 0.024_25;
    let p = probability;
    if !(p > 0.0 && p < 1.0) {
        return None;
    }
    let horner = |coeffs: &[f64], x: f64| coeffs.iter().fold(0.0, |acc, c| acc * x + c);
    let tail = |q: f64| {
        horner(&C, q) / (horner(&D, q) * q + 1.0) // numerator degree 5, denominator 4 (+1)
    };
    let z = if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - LOW {
        let q = p - 0.5;
        let r = q * q;
        horner(&A, r) * q / (horner(&B, r) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    };
    Some(z)
}

/// The `probability` quantile of χ² with `dof` degrees of freedom, by Newton's method on the
/// regularised gamma function from the Wilson–Hilferty guess (exact to ~1e-10 for up to 200 dof,
/// Wilson–Hilferty alone above). None for 0 dof or a probability outside (0, 1).
pub fn chi_square_quantile(probability: f64, dof: usize) -> Option<f64> {
    if dof == 0 {
        return None;
    }
    let z = normal_quantile(probability)?;
    let k = dof as f64;
    let a = 2.0 / (9.0 * k);
    let guess = k * (1.0 - a + z * a.sqrt()).powi(3).max(1e-3);
    if dof > 200 {
        return Some(guess);
    }
    let half = k / 2.0;
    let ln_gamma_half = ln_gamma_half_integer(dof);
    let mut x = guess;
    for _ in 0..50 {
        let cdf = regularized_lower_gamma(half, x / 2.0, ln_gamma_half);
        // The chi2 density.
        let pdf = ((half - 1.0) * (x / 2.0).ln() - x / 2.0 - ln_gamma_half).exp() / 2.0;
        if !(pdf.is_finite() && pdf > 0.0) {
            break;
        }
        let step = (cdf - probability) / pdf;
        let next = if x - step > 0.0 { x - step } else { x / 2.0 };
        let done = (next - x).abs() <= 1e-12 * x;
        x = next;
        if done {
            break;
        }
    }
    Some(x)
}

/// ln Γ(dof / 2) for dof >= 1, from Γ(1) = 1 and Γ(1/2) = √π.
fn ln_gamma_half_integer(dof: usize) -> f64 {
    let (mut g, mut a) = if dof.is_multiple_of(2) {
        (0.0, 1.0)
    } else {
        (0.5 * std::f64::consts::PI.ln(), 0.5)
    };
    let target = dof as f64 / 2.0;
    while a < target - 0.25 {
        g += a.ln();
        a += 1.0;
    }
    g
}

/// P(a, y) by its power series `e^-y y^a / Γ(a) Σ y^n / (a (a+1) ... (a+n))`.
fn regularized_lower_gamma(a: f64, y: f64, ln_gamma_a: f64) -> f64 {
    if y <= 0.0 {
        return 0.0;
    }
    let mut term = 1.0 / a;
    let mut sum = term;
    let mut n = 1.0;
    while n < 10_000.0 {
        term *= y / (a + n);
        sum += term;
        if term < sum * 1e-17 {
            break;
        }
        n += 1.0;
    }
    (sum.ln() + a * y.ln() - y - ln_gamma_a).exp().min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitVector3, Vector3};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const F: f64 = 35.75e9;

    use super::super::test_gaussian as gaussian;

    fn ring(off_nadir_deg: f64, azimuths_deg: &[f64]) -> Vec<Vector3<f64>> {
        let (s, c) = off_nadir_deg.to_radians().sin_cos();
        azimuths_deg
            .iter()
            .map(|a| {
                let (sa, ca) = a.to_radians().sin_cos();
                Vector3::new(s * ca, s * sa, -c)
            })
            .collect()
    }

    fn beams(dirs: &[Vector3<f64>], v: &Vector3<f64>, sigma: f64) -> Vec<BeamMeasurement> {
        dirs.iter()
            .map(|u| BeamMeasurement {
                direction_body: *u,
                radial_velocity_m_s: v.dot(u),
                sigma_m_s: sigma,
                quality: 1.0,
            })
            .collect()
    }

    fn v_true() -> Vector3<f64> {
        Vector3::new(3.0, -1.5, -8.0)
    }

    #[test]
    fn exact_relation_inverts_the_forward_shift_and_approx_differs_by_v_over_c() {
        for v in [-300.0, -8.0, 0.0, 0.01, 11.5, 2000.0] {
            let shift = two_way_shift_hz(F, v);
            let exact = radial_velocity_exact_m_s(F, shift);
            assert!((exact - v).abs() < 1e-9 * (1.0 + v.abs()), "{v}: {exact}");
            let approx = radial_velocity_approx_m_s(F, shift);
            // approx / exact = 1 + F_d / (2 F_t) = 1 / (1 - v / c).
            assert!((approx - exact * (1.0 + shift / (2.0 * F))).abs() < 1e-9 * (1.0 + v.abs()));
            let rel = if v == 0.0 {
                0.0
            } else {
                (approx - exact) / exact
            };
            let beta = v / SPEED_OF_LIGHT_M_S;
            assert!(
                (rel - beta / (1.0 - beta)).abs() <= 1e-6 * beta.abs() + 1e-14,
                "{v}: {rel}"
            );
        }
        // 1 m/s closing at 35.75 GHz: 2 * 35.75e9 / 299792458 = 238.499 Hz.
        assert!((two_way_shift_hz(F, 1.0) - 238.4981).abs() < 1e-3);
        // Hand value of the exact inverse: 1000 Hz -> c * 1000 / (71.5e9 + 1000).
        let want = 299_792_458.0 * 1000.0 / 71_500_001_000.0;
        assert!((radial_velocity_exact_m_s(F, 1000.0) - want).abs() < 1e-12);
        // dv/dF_d matches a central difference.
        let h = 1.0;
        let numeric = (radial_velocity_exact_m_s(F, 500.0 + h)
            - radial_velocity_exact_m_s(F, 500.0 - h))
            / (2.0 * h);
        assert!((radial_velocity_per_hz(F, 500.0) - numeric).abs() < 1e-12);
    }

    #[test]
    fn closed_form_recovers_the_velocity_on_the_papers_beams_and_matches_wls() {
        let theta = 30.0_f64.to_radians();
        let dirs = square_corner_beams_body(theta);
        // Same directions as the simulator's default 45/135/225 deg at 30 deg off nadir.
        for (a, b) in dirs.iter().zip(ring(30.0, &[45.0, 135.0, 225.0])) {
            assert!((a - b).norm() < 1e-15);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..50 {
            let v = Vector3::new(
                gaussian(&mut rng, 20.0),
                gaussian(&mut rng, 20.0),
                gaussian(&mut rng, 20.0),
            );
            let [v1, v2, v3] = dirs.map(|u| v.dot(&u));
            let closed = three_beam_closed_form_m_s(v1, v2, v3, theta);
            assert!((closed - v).norm() < 1e-10, "{closed} vs {v}");
            let wls =
                solve_velocity(&beams(&dirs, &v, 0.02), None, &Default::default()).expect("solves");
            assert!((wls.velocity_body_m_s - closed).norm() < 1e-10);
        }
        // Hand check: descending straight down at 8 m/s closes every beam at 8 cos 30 deg.
        let c = 8.0 * theta.cos();
        let closed = three_beam_closed_form_m_s(c, c, c, theta);
        assert!((closed - Vector3::new(0.0, 0.0, -8.0)).norm() < 1e-12);
        // Pure forward motion at 2 m/s: V1 = 2 s/sqrt2, V2 = V3 = -V1 -> Vx = 2, Vy = 0.
        let k = 2.0 * 0.5 / std::f64::consts::SQRT_2;
        let closed = three_beam_closed_form_m_s(k, -k, -k, theta);
        assert!(
            (closed - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-12,
            "{closed}"
        );
    }

    #[test]
    fn frame_epoch_solves_with_the_exact_relation_and_propagated_sigma() {
        let dirs = ring(30.0, &[45.0, 135.0, 225.0]);
        let v = v_true();
        let epoch = DopplerEpoch {
            beams: dirs
                .iter()
                .map(|u| DopplerBeam {
                    direction_body: UnitVector3::new_normalize(*u),
                    carrier_hz: F,
                    doppler_shift_hz: two_way_shift_hz(F, v.dot(u)),
                    quality: 0.95,
                })
                .collect(),
        };
        let sol = solve_epoch(&epoch, 5.0, None, &Default::default()).expect("solves");
        assert!((sol.velocity_body_m_s - v).norm() < 1e-9);
        assert_eq!(
            sol.status,
            SolutionStatus::Degraded(DegradedReason::NoRedundancy { used_beams: 3 })
        );
        // 5 Hz at Ka band is c * 5 / (2 * 35.75e9) = 0.020965 m/s per beam.
        let sigma_beam = 5.0 * SPEED_OF_LIGHT_M_S / (2.0 * F);
        // Vz = -(V1 + V3) / (2 cos 30): sigma = sigma_beam * sqrt2 / (2 cos 30).
        let want_z = sigma_beam * std::f64::consts::SQRT_2 / (2.0 * 30.0_f64.to_radians().cos());
        assert!(
            (sol.covariance.m33.sqrt() / want_z - 1.0).abs() < 1e-6,
            "{}",
            sol.covariance.m33.sqrt()
        );
        // Vx = (V1 - V2) / (sqrt2 sin 30): sigma = sigma_beam * sqrt2 / (sqrt2 * 0.5).
        assert!((sol.covariance.m11.sqrt() / (2.0 * sigma_beam) - 1.0).abs() < 1e-6);
        let est = sol.velocity_body();
        assert_eq!(est.source, "doppler");

        let mut bad = epoch.clone();
        bad.beams[1].carrier_hz = 0.0;
        let err = solve_epoch(&bad, 5.0, None, &Default::default()).expect_err("2 beams");
        assert!(err.to_string().contains("beam 1: carrier_hz is 0"), "{err}");
    }

    #[test]
    fn orthogonal_beams_give_sigma_squared_identity() {
        let dirs = [Vector3::x(), Vector3::y(), -Vector3::z()];
        let sol = solve_velocity(&beams(&dirs, &v_true(), 0.1), None, &Default::default())
            .expect("solves");
        assert!((sol.covariance - Matrix3::identity() * 0.01).norm() < 1e-15);
        assert!((sol.velocity_body_m_s - v_true()).norm() < 1e-12);
    }

    #[test]
    fn chi2_of_consistent_noisy_beams_averages_the_dof() {
        let dirs = ring(30.0, &[0.0, 72.0, 144.0, 216.0, 288.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 2000;
        let mut sum = 0.0;
        let mut err_sq = Vector3::zeros();
        let mut var = Vector3::zeros();
        let mut false_alarms = 0;
        for _ in 0..n {
            let mut b = beams(&dirs, &v_true(), 0.02);
            for beam in &mut b {
                beam.radial_velocity_m_s += gaussian(&mut rng, 0.02);
            }
            let sol = solve_velocity(&b, None, &Default::default()).expect("solves");
            if !sol.excluded.is_empty() {
                // A false alarm (0.1 % expected): a beam excluded, one dof fewer.
                false_alarms += 1;
                continue;
            }
            assert_eq!(sol.dof, 2);
            sum += sol.chi2;
            let e = sol.velocity_body_m_s - v_true();
            err_sq += e.component_mul(&e);
            var = sol.covariance.diagonal();
        }
        // E[chi2] = dof = 2; sd of the mean of 2000 is 2/sqrt(2000) = 0.045.
        assert!(false_alarms <= 8, "{false_alarms} false alarms in {n}");
        let kept = f64::from(n - false_alarms);
        let mean = sum / kept;
        assert!((mean - 2.0).abs() < 0.15, "{mean}");
        // The covariance describes the errors.
        for (e, v) in (err_sq / kept).iter().zip(var.iter()) {
            assert!((e / v - 1.0).abs() < 0.1, "{e} vs {v}");
        }
    }

    #[test]
    fn biased_beam_is_excluded_with_five_beams() {
        let dirs = ring(30.0, &[0.0, 72.0, 144.0, 216.0, 288.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut b = beams(&dirs, &v_true(), 0.02);
        for beam in &mut b {
            beam.radial_velocity_m_s += gaussian(&mut rng, 0.02);
        }
        b[2].radial_velocity_m_s += 0.5;
        let sol = solve_velocity(&b, None, &Default::default()).expect("solves");
        assert_eq!(sol.used, vec![0, 1, 3, 4]);
        assert_eq!(sol.excluded.len(), 1);
        assert_eq!(sol.excluded[0].index, 2);
        assert!(matches!(
            sol.excluded[0].reason,
            BeamRejection::FaultDetected { normalized_residual, .. } if normalized_residual > 5.0
        ));
        assert_eq!(sol.status, SolutionStatus::Ok);
        assert_eq!(sol.dof, 1);
        assert!((sol.velocity_body_m_s - v_true()).norm() < 0.15);
    }

    #[test]
    fn stuck_beam_is_excluded_with_five_beams() {
        // Beam 4's shift froze 2 s earlier, at the velocity of the previous descent phase.
        let dirs = ring(30.0, &[0.0, 72.0, 144.0, 216.0, 288.0]);
        let earlier = Vector3::new(6.0, -1.0, -12.0);
        let frozen_shift = two_way_shift_hz(F, earlier.dot(&dirs[4]));
        let mut b = beams(&dirs, &v_true(), 0.02);
        b[4].radial_velocity_m_s = radial_velocity_exact_m_s(F, frozen_shift);
        let sol = solve_velocity(&b, None, &Default::default()).expect("solves");
        assert_eq!(sol.excluded.len(), 1);
        assert_eq!(sol.excluded[0].index, 4);
        assert!((sol.velocity_body_m_s - v_true()).norm() < 1e-9);
    }

    #[test]
    fn four_beams_detect_a_fault_but_need_a_prior_to_isolate_it() {
        let dirs = ring(30.0, &[45.0, 135.0, 225.0, 315.0]);
        let mut b = beams(&dirs, &v_true(), 0.02);
        // Consistent: passes with one dof.
        let ok = solve_velocity(&b, None, &Default::default()).expect("solves");
        assert_eq!((ok.dof, ok.status.clone()), (1, SolutionStatus::Ok));
        // A bias of 0.4 m/s (20 sigma) on beam 1: detected, but every beam's test is the same.
        b[1].radial_velocity_m_s += 0.4;
        let err = solve_velocity(&b, None, &Default::default()).expect_err("not isolable");
        let DopplerError::FaultNotIsolable {
            chi2,
            threshold,
            dof,
            ..
        } = &err
        else {
            panic!("{err}")
        };
        assert_eq!(*dof, 1);
        assert!(*chi2 > *threshold && (*threshold - 10.828).abs() < 1e-2);
        assert!(err.to_string().contains("cannot be singled out"), "{err}");
        // A filter prediction good to 0.05 m/s isolates it.
        let prior = VelocityPrior {
            velocity_body_m_s: v_true() + Vector3::new(0.03, -0.02, 0.01),
            covariance: Matrix3::identity() * 0.05_f64.powi(2),
        };
        let sol = solve_velocity(&b, Some(&prior), &Default::default()).expect("solves");
        assert_eq!(
            sol.excluded.iter().map(|e| e.index).collect::<Vec<_>>(),
            [1]
        );
        assert_eq!(sol.used, vec![0, 2, 3]);
        assert_eq!(sol.status, SolutionStatus::Ok);
        assert!((sol.velocity_body_m_s - v_true()).norm() < 0.05);

        // The same with a stuck beam: its shift frozen at an earlier velocity.
        let mut b = beams(&dirs, &v_true(), 0.02);
        b[3].radial_velocity_m_s = Vector3::new(5.0, 0.0, -10.0).dot(&dirs[3]);
        let sol = solve_velocity(&b, Some(&prior), &Default::default()).expect("solves");
        assert_eq!(
            sol.excluded.iter().map(|e| e.index).collect::<Vec<_>>(),
            [3]
        );
    }

    #[test]
    fn three_beams_are_degraded_two_are_an_error() {
        let dirs = ring(30.0, &[45.0, 135.0, 225.0]);
        let sol = solve_velocity(&beams(&dirs, &v_true(), 0.02), None, &Default::default())
            .expect("solves");
        assert_eq!(sol.dof, 0);
        assert_eq!(sol.chi2_threshold, None);
        let SolutionStatus::Degraded(reason) = &sol.status else {
            panic!("degraded expected")
        };
        assert!(reason.to_string().contains("no redundancy"));
        let err = solve_velocity(
            &beams(&dirs[..2], &v_true(), 0.02),
            None,
            &Default::default(),
        )
        .expect_err("two beams");
        assert!(matches!(
            err,
            DopplerError::TooFewBeams {
                usable: 2,
                total: 2,
                ..
            }
        ));
        assert!(err.to_string().contains("at least 3"), "{err}");
    }

    #[test]
    fn coplanar_and_nearly_coplanar_beams_are_rejected() {
        // Fore, aft and nadir: all in the body x-z plane.
        let dirs = ring(30.0, &[0.0, 180.0]);
        let mut dirs = dirs;
        dirs.push(-Vector3::z());
        let err = solve_velocity(&beams(&dirs, &v_true(), 0.02), None, &Default::default())
            .expect_err("coplanar");
        assert!(
            err.to_string().starts_with("beams cannot span 3-D"),
            "{err}"
        );
        let DopplerError::DegenerateGeometry {
            smallest_singular_value,
            used,
            ..
        } = err
        else {
            panic!("degenerate expected")
        };
        assert!(smallest_singular_value < 1e-7);
        assert_eq!(used, vec![0, 1, 2]);
        // Beams 2 deg off nadir span 3-D, but poorly: sigma_min = sqrt(3/2) sin 2 deg = 0.043.
        let narrow = ring(2.0, &[0.0, 120.0, 240.0]);
        let err = solve_velocity(&beams(&narrow, &v_true(), 0.02), None, &Default::default())
            .expect_err("narrow");
        let DopplerError::DegenerateGeometry {
            smallest_singular_value,
            ..
        } = err
        else {
            panic!("degenerate expected")
        };
        let want = (1.5_f64).sqrt() * 2.0_f64.to_radians().sin();
        assert!((smallest_singular_value - want).abs() < 1e-9);
    }

    #[test]
    fn bad_beams_are_rejected_by_index_and_the_rest_solve() {
        let dirs = ring(30.0, &[45.0, 135.0, 225.0, 315.0, 0.0, 90.0, 180.0, 270.0]);
        let mut b = beams(&dirs, &v_true(), 0.02);
        b[0].radial_velocity_m_s = f64::NAN;
        b[2].quality = 0.1;
        b[4].direction_body.x = f64::INFINITY;
        b[5].sigma_m_s = 0.0;
        b[7].direction_body *= 1.01;
        let sol = solve_velocity(&b, None, &Default::default()).expect("solves");
        assert_eq!(sol.used, vec![1, 3, 6]);
        assert!((sol.velocity_body_m_s - v_true()).norm() < 1e-9);
        assert!(matches!(sol.status, SolutionStatus::Degraded(_)));
        let reasons: Vec<(usize, BeamRejection)> = sol
            .excluded
            .iter()
            .map(|e| (e.index, e.reason.clone()))
            .collect();
        assert_eq!(reasons[0].0, 0);
        assert!(matches!(
            reasons[0].1,
            BeamRejection::NonFiniteRadialVelocity { .. }
        ));
        assert_eq!(
            reasons[1],
            (
                2,
                BeamRejection::LowQuality {
                    quality: 0.1,
                    min: 0.5
                }
            )
        );
        assert_eq!(reasons[2], (4, BeamRejection::NonFiniteDirection));
        assert_eq!(reasons[3], (5, BeamRejection::InvalidSigma { sigma: 0.0 }));
        assert!(matches!(
            reasons[4],
            (7, BeamRejection::NonUnitDirection { norm }) if (norm - 1.01).abs() < 1e-12
        ));
        // One more bad beam leaves two: the error names every beam left out and why.
        b[6].radial_velocity_m_s = f64::INFINITY;
        let err = solve_velocity(&b, None, &Default::default()).expect_err("two beams");
        let text = err.to_string();
        assert!(text.starts_with("only 2 usable beams of 8"), "{text}");
        assert!(
            text.contains("beam 0: radial_velocity_m_s is NaN"),
            "{text}"
        );
        assert!(
            text.contains("beam 2: quality 0.1 is below the minimum 0.5"),
            "{text}"
        );
        assert!(
            text.contains("beam 6: radial_velocity_m_s is inf"),
            "{text}"
        );
    }

    #[test]
    fn invalid_prior_and_config_are_named() {
        let dirs = ring(30.0, &[45.0, 135.0, 225.0]);
        let b = beams(&dirs, &v_true(), 0.02);
        let prior = VelocityPrior {
            velocity_body_m_s: v_true(),
            covariance: Matrix3::zeros(),
        };
        let err = solve_velocity(&b, Some(&prior), &Default::default()).expect_err("prior");
        assert_eq!(
            err.to_string(),
            "prior covariance is invalid: not positive definite"
        );
        let config = DopplerSolverConfig {
            chi2_probability: 1.0,
            ..Default::default()
        };
        let err = solve_velocity(&b, None, &config).expect_err("config");
        assert_eq!(
            err.to_string(),
            "config chi2_probability is 1: expected in (0, 1)"
        );
    }

    #[test]
    fn velocity_rotates_to_map_with_its_covariance() {
        let dirs = [Vector3::x(), Vector3::y(), -Vector3::z()];
        let mut b = beams(&dirs, &Vector3::new(2.0, 0.0, -1.0), 0.1);
        b[1].sigma_m_s = 0.3;
        let sol = solve_velocity(&b, None, &Default::default()).expect("solves");
        // Yaw 90 deg: body x is map north, body y is map west.
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let map = sol.velocity_map(&q, None);
        assert!((map.value - Vector3::new(0.0, 2.0, -1.0)).norm() < 1e-12);
        let p = map.covariance.expect("covariance");
        assert!((p.m11 - 0.09).abs() < 1e-12 && (p.m22 - 0.01).abs() < 1e-12);
        assert!((p.m33 - 0.01).abs() < 1e-12);
        // A 0.01 rad attitude sigma adds |v x e|^2 * 1e-4 per axis: about map z (body z)
        // the 2 m/s forward speed gives 4e-4 across track (map x = -body y).
        let p_theta = Matrix3::identity() * 1e-4;
        let map = sol.velocity_map(&q, Some(&p_theta));
        let p = map.covariance.expect("covariance");
        // body y variance: 0.09 + (vx^2 + vz^2) * 1e-4 = 0.09 + 5e-4 -> map x.
        assert!((p.m11 - 0.0905).abs() < 1e-12, "{p}");
        // body x variance: 0.01 + vz^2 * 1e-4 -> map y.
        assert!((p.m22 - 0.0101).abs() < 1e-12, "{p}");
        // body z variance: 0.01 + vx^2 * 1e-4.
        assert!((p.m33 - 0.0104).abs() < 1e-12, "{p}");
    }

    #[test]
    fn quantiles_match_tables() {
        for (p, z) in [
            (0.975, 1.959_964),
            (0.999, 3.090_232),
            (0.5, 0.0),
            (0.01, -2.326_348),
        ] {
            let got = normal_quantile(p).expect("in range");
            assert!((got - z).abs() < 1e-6, "{p}: {got}");
        }
        assert_eq!(normal_quantile(1.0), None);
        // chi2 0.999 quantiles: 10.828, 13.816, 16.266, 18.467, 20.515, 29.588 (10 dof).
        for (k, q) in [
            (1, 10.828),
            (2, 13.816),
            (3, 16.266),
            (4, 18.467),
            (5, 20.515),
            (10, 29.588),
            (11, 31.264),
        ] {
            let got = chi_square_quantile(0.999, k).expect("in range");
            assert!((got - q).abs() < 1e-3, "{k}: {got}");
        }
        // 2 dof is exact: -2 ln(1 - p).
        let got = chi_square_quantile(0.99, 2).expect("in range");
        assert!((got + 2.0 * 0.01_f64.ln()).abs() < 1e-8, "{got}");
        assert!((chi_square_quantile(0.5, 30).expect("in range") - 29.336).abs() < 1e-3);
        assert!((chi_square_quantile(0.95, 1).expect("in range") - 3.841).abs() < 1e-3);
        assert_eq!(chi_square_quantile(0.999, 0), None);
    }
}
