//! Surface velocity (map frame) and time to contact from point tracks between two
//! descent-camera frames, with the camera attitudes and the altimeter's height known.
//!
//! # Model
//!
//! The ground is locally a plane through the point `h` = `height_above_ground_m` straight below
//! camera 0's optical centre (along the unit down direction `n`, map frame: what the altimeter
//! reads at t0). With `fit_slope` off the plane is level (perpendicular to `n`); with it on
//! (the default) it is tilted by two more unknowns, the height gradients `(α, β)` along two
//! horizontal axes `e1`, `e2`: the plane is `{X : m · X = h}` with `m = n + α e1 + β e2`.
//! Camera 0's centre is the origin; camera 1's centre is the unknown displacement `C` (map
//! frame, m) over `dt`. The camera rotations at both instants (camera -> map: the attitude
//! filter times the camera extrinsics) are known, so every ray is expressed in the map frame
//! and the image rotation between the frames is removed exactly (derotation is implicit).
//!
//! - A track's frame-0 point `(x0, y0)` (OpenCV's convention: pixel centres at integers) has
//!   the camera ray `k0 = ((x0 + 0.5 - cx) / fx, (y0 + 0.5 - cy) / fy, 1)` (the project's
//!   pinhole puts the centre of pixel (row, col) at `(col + 0.5, row + 0.5)`), map ray
//!   `r0 = R0 k0`. It meets the plane at `P = r0 h / (m · r0)`.
//! - Camera 1 must see `P` along its ray through the frame-1 point `(x1, y1)`,
//!   `k1 = (a, b, 1)`: `d1 × (P − C) = 0`, two independent equations, linear in `C`. They are
//!   written as the reprojection error in frame 1, pixels: with `Q = R1ᵀ (P − C)` (camera-1
//!   frame), `e_u = fx (Qx − a Qz) / Qz` and `e_v = fy (Qy − b Qz) / Qz`, i.e. the rows
//!   `fx R1 (1, 0, −a) / Qz` and `fy R1 (0, 1, −b) / Qz` applied to `P − C`. The depth `Qz` is
//!   taken at the current estimate (iteratively reweighted), so the residual is the image
//!   error in pixels, and on exact data the solution is exact whatever the weights.
//! - A track is usable when it is tracked, finite, and both its frame-0 and frame-1 rays point
//!   toward the ground: `r · n / |r| > `[`MIN_RAY_DOWN_COS`].
//!
//! Why the slope: the simulated landing site slopes by 2-3° over a 40-80 m camera's footprint
//! (5° locally), and a level plane then mistakes horizontal motion over the slope for descent
//! (the height above the ground changes by `v_h tan(slope)`): up to 5 % of error in τ and 3 %
//! in the velocity on the 40 m case of `service/sim/tests/flow_ego.rs`, where the tilted plane
//! gives 1.5 %. The tilt shows in the flow only through the translation (its perspective
//! terms), so it has a zero-mean Gaussian prior of `slope_prior_sigma_rad` on each component,
//! which holds it level where the motion does not reveal it (hover, pure descent).
//!
//! # Fit
//!
//! 1. Consensus start (level plane): minimal samples of two tracks (4 equations, 3 unknowns),
//!    drawn by a fixed-seed SplitMix64 (same input, same result), each scored by the tracks
//!    whose residual is within `outlier_px` (ties: the smaller sum of squares); the sample count
//!    adapts to the best inlier ratio `w` as `ln(1 − 0.999) / ln(1 − w²)`, at most
//!    [`MAX_HYPOTHESES`].
//! 2. `rounds` rounds of robust weighted Gauss-Newton on `(C, α, β)`: the robust per-axis sigma
//!    of the current inliers' residuals, `σ = median |e| / √(2 ln 2)` (exact for Gaussian image
//!    errors), sets the rejection threshold `max(3σ, outlier_px)` on each track's residual norm
//!    and Huber weights (`1` up to `2σ`, then `2σ / |e|`); then up to [`GN_STEPS`] steps with
//!    those weights. The prior enters in pixel units, as information `(σ / tan σ_slope)²` on
//!    each tilt component. A position block of the normal matrix `N = Σ w JᵀJ` whose smallest to
//!    largest eigenvalue ratio is below [`MIN_CONDITION`] is degenerate (tracks bunched in one
//!    spot).
//!
//! # Outputs
//!
//! - Velocity `v = C / dt`, map frame: the camera's **mean** velocity over the interval (of its
//!   optical centre, lever arm included), which is what the flow measures.
//! - Covariance: `Σ = s² (N + prior)⁻¹` with `s² = Σ w |e|² / (2 m − p)` over the `m` inliers
//!   (`p` = 5 unknowns, 3 with the slope held), so `Σ_v = Σ_C / dt²`, plus the height's share:
//!   `C` scales with `h`, so `σ_h` adds `v vᵀ (σ_h / h)²`.
//! - Time to contact at t1 (the project's definition, `state::ttc`: height over descent rate,
//!   at constant velocity): camera 1 is `h1 = h − m · C` above the plane straight below it and
//!   descends at `s / dt`, `s = C · n`, so `τ = dt (h − m · C) / s`. `C` is proportional to `h`
//!   (every plane point is), so `τ` does **not** depend on the altimeter: it is scale-free, set
//!   by the image expansion alone, and the height sigma does not enter its sigma (first order
//!   in `(C, α, β)` through `Σ`). τ is unavailable, with the reason, when the descent rate is at
//!   or below `min_descent_rate_m_s` (hover, climb) or camera 1 is not above the plane.
//!
//! The plane is the model's approximation: relief makes points nearer or farther than it, and
//! the altimeter's spot may sit in a dip or on a bump of the ground the tracks see; both bias
//! the scale of `v` by about the relative difference between the mean plane of the tracked
//! ground at the nadir and `h` (0.6 m at 40 m is 1.5 %).

// Numeric kernel: constant indices into fixed-size nalgebra vectors and matrices (the state
// `(C, α, β)` and its 5 x 5 normal matrix); none comes from input values.
#![allow(clippy::indexing_slicing)]

use nalgebra::{
    Cholesky, Matrix3, SMatrix, SVector, SymmetricEigen, UnitQuaternion, Vector3, Vector4,
};

use super::lk::Track;
use crate::frame::CameraIntrinsics;

/// A ray counts as pointing at the ground when the cosine of its angle to down exceeds this
/// (84 degrees from nadir at most).
pub const MIN_RAY_DOWN_COS: f64 = 0.1;
/// Smallest accepted ratio of the smallest to the largest eigenvalue of the normal matrix's
/// position block.
pub const MIN_CONDITION: f64 = 1e-9;
/// Most two-track samples drawn for the consensus start.
pub const MAX_HYPOTHESES: usize = 256;
/// Most Gauss-Newton steps per round.
pub const GN_STEPS: usize = 6;
/// Unit vectors and quaternions may be off unit norm by this much.
const UNIT_TOLERANCE: f64 = 1e-6;
/// Confidence that the consensus start drew at least one all-inlier sample.
const CONFIDENCE: f64 = 0.999;
/// Median of the norm of a 2-d Gaussian error over its per-axis sigma, `√(2 ln 2)`.
const RAYLEIGH_MEDIAN: f64 = 1.177_410_022_515_474_6;
/// Rejection at this many robust sigmas (or `outlier_px`, the larger).
const REJECT_SIGMAS: f64 = 3.0;
/// Huber's threshold, in robust sigmas of the residual norm.
const HUBER_SIGMAS: f64 = 2.0;
/// The robust sigma never goes below this, pixels, where it weights the prior or sets the
/// Huber threshold (exact data has residuals near zero).
const MIN_SIGMA_PX: f64 = 1e-3;
/// A Gauss-Newton step this small (relative to the height, and in slope) has converged.
const STEP_TOLERANCE: f64 = 1e-12;
/// Seed of the consensus sampler.
const SEED: u64 = 0x9e37_79b9_e90f_0001;

type Vector5 = SVector<f64, 5>;
type Matrix5 = SMatrix<f64, 5, 5>;

/// What [`surface_motion`] works on: tracks from frame 0 into frame 1 and the geometry.
#[derive(Debug, Clone, Copy)]
pub struct EgoInput<'a> {
    /// Tracks from frame 0 (`from_px`) into frame 1 (`to_px`), OpenCV pixel convention.
    pub tracks: &'a [Track],
    pub intrinsics: &'a CameraIntrinsics,
    /// Camera -> map rotation at t0 and t1 (attitude times the camera extrinsics).
    pub camera_to_map0: &'a UnitQuaternion<f64>,
    pub camera_to_map1: &'a UnitQuaternion<f64>,
    /// Unit down direction in the map frame (map −z, or the gravity direction).
    pub down_map: &'a Vector3<f64>,
    /// Height of camera 0 above the ground straight below it, m (> 0): the altimeter at t0.
    pub height_above_ground_m: f64,
    /// One-sigma of the height, m, when known.
    pub height_sigma_m: Option<f64>,
    /// Time from frame 0 to frame 1, s (> 0).
    pub dt_s: f64,
}

/// Settings of [`surface_motion`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EgoParams {
    /// Fewest usable tracks (and inliers) to give a result; at least 2.
    pub min_tracks: usize,
    /// Residual (frame-1 reprojection error) that always counts as an inlier, pixels.
    pub outlier_px: f64,
    /// Robust reweighting rounds after the consensus start, 1 to 100.
    pub rounds: usize,
    /// At or below this descent rate there is no time to contact, m/s.
    pub min_descent_rate_m_s: f64,
    /// Fit the ground plane's tilt (two more unknowns) instead of holding it level.
    pub fit_slope: bool,
    /// One-sigma of the zero-mean prior on each tilt component, rad (0 < σ ≤ 1).
    pub slope_prior_sigma_rad: f64,
}

impl Default for EgoParams {
    fn default() -> Self {
        EgoParams {
            min_tracks: 12,
            outlier_px: 1.5,
            rounds: 3,
            min_descent_rate_m_s: 0.05,
            fit_slope: true,
            slope_prior_sigma_rad: 0.2,
        }
    }
}

impl EgoParams {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), EgoError> {
        let bad = |field: &'static str, value: String, expected: &'static str| {
            Err(EgoError::InvalidParam {
                field,
                value,
                expected,
            })
        };
        if self.min_tracks < 2 {
            return bad("min_tracks", self.min_tracks.to_string(), "at least 2");
        }
        if !(self.outlier_px.is_finite() && self.outlier_px > 0.0) {
            return bad(
                "outlier_px",
                self.outlier_px.to_string(),
                "finite and positive",
            );
        }
        if !(1..=100).contains(&self.rounds) {
            return bad("rounds", self.rounds.to_string(), "1 to 100");
        }
        if !(self.min_descent_rate_m_s.is_finite() && self.min_descent_rate_m_s > 0.0) {
            return bad(
                "min_descent_rate_m_s",
                self.min_descent_rate_m_s.to_string(),
                "finite and positive",
            );
        }
        let sp = self.slope_prior_sigma_rad;
        if !(sp > 0.0 && sp <= 1.0) {
            return bad("slope_prior_sigma_rad", sp.to_string(), "in (0, 1] rad");
        }
        Ok(())
    }
}

/// The camera's motion over the ground between the two frames.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceMotion {
    /// Mean velocity of the camera over the interval, map frame, m/s.
    pub velocity_map_m_s: Vector3<f64>,
    /// Its one-sigma covariance, m²/s² (fit residuals and, when given, the height sigma).
    pub velocity_covariance_m2_s2: Matrix3<f64>,
    /// Time to contact at t1, s, with sigma; None when not descending (with the reason in
    /// ttc_unavailable).
    pub time_to_contact_s: Option<(f64, f64)>,
    pub ttc_unavailable: Option<String>,
    /// Unit normal of the fitted ground plane, pointing up (against `down_map`); `-down_map`
    /// with `fit_slope` off.
    pub ground_normal_map: Vector3<f64>,
    /// Its angle from `-down_map`, rad.
    pub ground_slope_rad: f64,
    /// Usable tracks (tracked, finite, both rays toward the ground).
    pub tracks_used: usize,
    /// Usable tracks the final fit kept.
    pub inliers: usize,
    /// RMS over the inliers of the frame-1 reprojection error (per-track norm), pixels.
    pub rms_residual_px: f64,
}

/// Why [`surface_motion`] gives no result; every variant names the input at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EgoError {
    #[error("{field} is not finite")]
    NonFinite { field: &'static str },
    #[error("{field} is {value}: expected {expected}")]
    InvalidField {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("height_above_ground_m is {value} m: the camera must be above the ground plane (> 0)")]
    HeightNotPositive { value: f64 },
    #[error("dt_s is {value} s: frame 1 must come after frame 0 (> 0)")]
    DtNotPositive { value: f64 },
    #[error("{field} has norm {norm}: expected a unit vector (quaternion)")]
    NotUnit { field: &'static str, norm: f64 },
    #[error(
        "tracks: {usable} usable (tracked, finite, both rays toward the ground), at least \
         {needed} needed"
    )]
    TooFewTracks { usable: usize, needed: usize },
    #[error(
        "tracks: only {inliers} of {usable} usable tracks fit one motion, at least {needed} \
         needed"
    )]
    TooFewInliers {
        inliers: usize,
        usable: usize,
        needed: usize,
    },
    #[error(
        "tracks: degenerate geometry, normal matrix eigenvalue ratio {condition:e} is below \
         {MIN_CONDITION:e} (tracks bunched together or collinear)"
    )]
    Degenerate { condition: f64 },
    #[error("params.{field} is {value}: expected {expected}")]
    InvalidParam {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
}

impl EgoError {
    /// The input (or params) field at fault.
    pub fn field(&self) -> &'static str {
        match self {
            EgoError::NonFinite { field }
            | EgoError::InvalidField { field, .. }
            | EgoError::NotUnit { field, .. }
            | EgoError::InvalidParam { field, .. } => field,
            EgoError::HeightNotPositive { .. } => "height_above_ground_m",
            EgoError::DtNotPositive { .. } => "dt_s",
            EgoError::TooFewTracks { .. }
            | EgoError::TooFewInliers { .. }
            | EgoError::Degenerate { .. } => "tracks",
        }
    }
}

/// Surface velocity and time to contact from `input`'s tracks (see the module docs).
pub fn surface_motion(input: &EgoInput, params: &EgoParams) -> Result<SurfaceMotion, EgoError> {
    params.validate()?;
    validate(input)?;
    let (h, dt, down) = (input.height_above_ground_m, input.dt_s, *input.down_map);
    let r0 = input.camera_to_map0.to_rotation_matrix();
    let r1 = input.camera_to_map1.to_rotation_matrix();
    let k = input.intrinsics;
    let obs: Vec<Obs> = input
        .tracks
        .iter()
        .filter_map(|t| observe(t, k, r0.matrix(), r1.matrix(), &down))
        .collect();
    let usable = obs.len();
    if usable < params.min_tracks {
        return Err(EgoError::TooFewTracks {
            usable,
            needed: params.min_tracks,
        });
    }
    let (e1, e2) = horizontal_axes(&down);
    let geo = Geometry {
        axis1: r1 * Vector3::z(),
        down,
        e1,
        e2,
        h,
    };
    let Fit {
        x,
        cov,
        inliers,
        rms_residual_px,
    } = robust_fit(&obs, &geo, params)?;
    let c = Vector3::new(x[0], x[1], x[2]);
    let m = geo.plane_normal(&x);
    let velocity = c / dt;
    let mut velocity_cov: Matrix3<f64> = cov.fixed_view::<3, 3>(0, 0).into_owned() / (dt * dt);
    if let Some(sigma_h) = input.height_sigma_m {
        velocity_cov += velocity * velocity.transpose() * (sigma_h / h).powi(2);
    }

    let descent_m = c.dot(&down);
    let descent_rate_m_s = descent_m / dt;
    let height1_m = h - m.dot(&c);
    let (time_to_contact_s, ttc_unavailable) = if descent_rate_m_s <= params.min_descent_rate_m_s {
        let reason = format!(
            "not descending: descent rate {descent_rate_m_s:.3} m/s is at or below {} m/s \
             (hover or climb), the ground is not being approached",
            params.min_descent_rate_m_s
        );
        (None, Some(reason))
    } else if height1_m <= 0.0 {
        let reason = format!(
            "camera 1 is {height1_m:.3} m above the fitted ground plane: not above it, no time \
             to contact"
        );
        (None, Some(reason))
    } else {
        let ttc = dt * height1_m / descent_m;
        // dτ/dC = dt (−m / s − h1 n / s²), dτ/dα = −dt (e1 · C) / s, likewise β.
        let d_c = -(m / descent_m + down * (height1_m / (descent_m * descent_m))) * dt;
        let grad = Vector5::new(
            d_c.x,
            d_c.y,
            d_c.z,
            -dt * e1.dot(&c) / descent_m,
            -dt * e2.dot(&c) / descent_m,
        );
        let sigma = grad.dot(&(cov * grad)).max(0.0).sqrt();
        (Some((ttc, sigma)), None)
    };

    let ground_normal_map = -m.normalize();
    Ok(SurfaceMotion {
        velocity_map_m_s: velocity,
        velocity_covariance_m2_s2: velocity_cov,
        time_to_contact_s,
        ttc_unavailable,
        ground_slope_rad: x[3].hypot(x[4]).atan(),
        ground_normal_map,
        tracks_used: usable,
        inliers,
        rms_residual_px,
    })
}

/// The robust fit's result.
#[derive(Debug)]
struct Fit {
    /// `(C, α, β)`.
    x: Vector5,
    /// Its one-sigma covariance (the tilt rows and columns zero when it is held).
    cov: Matrix5,
    inliers: usize,
    rms_residual_px: f64,
}

/// Consensus start, then `params.rounds` rounds of robust reweighting (see the module docs).
fn robust_fit(obs: &[Obs], geo: &Geometry, params: &EgoParams) -> Result<Fit, EgoError> {
    let usable = obs.len();
    let prior_information = |sigma_px: f64| {
        let info = (sigma_px.max(MIN_SIGMA_PX) / params.slope_prior_sigma_rad.tan()).powi(2);
        params.fit_slope.then_some(info)
    };

    let mut x = match consensus_start(obs, geo, params.outlier_px) {
        Some(c) => Vector5::new(c.x, c.y, c.z, 0.0, 0.0),
        None => {
            let ones = vec![1.0; usable];
            gauss_newton(obs, geo, Vector5::zeros(), &ones, None)?
        }
    };
    let mut residuals = geo.residual_norms(obs, &x);
    let mut inlier: Vec<bool> = residuals.iter().map(|&e| e <= params.outlier_px).collect();
    let mut weights = vec![0.0; usable];
    let mut prior = None;
    for _ in 0..params.rounds {
        let sigma_px = median_of(&residuals, &inlier) / RAYLEIGH_MEDIAN;
        let reject = (REJECT_SIGMAS * sigma_px).max(params.outlier_px);
        let huber = HUBER_SIGMAS * sigma_px.max(MIN_SIGMA_PX);
        for ((w, is_in), &e) in weights.iter_mut().zip(&mut inlier).zip(&residuals) {
            *is_in = e <= reject;
            *w = match (*is_in, e <= huber) {
                (false, _) => 0.0,
                (true, true) => 1.0,
                (true, false) => huber / e,
            };
        }
        let inliers = inlier.iter().filter(|&&i| i).count();
        if inliers < params.min_tracks {
            return Err(EgoError::TooFewInliers {
                inliers,
                usable,
                needed: params.min_tracks,
            });
        }
        prior = prior_information(sigma_px);
        x = gauss_newton(obs, geo, x, &weights, prior)?;
        residuals = geo.residual_norms(obs, &x);
    }
    let (_, normal) = normal_equations(obs, geo, &x, &weights, prior);
    let inverse = invert(&normal)?;

    let (mut inliers, mut sum_sq, mut weighted_sq) = (0_usize, 0.0, 0.0);
    for ((&is_in, &w), &e) in inlier.iter().zip(&weights).zip(&residuals) {
        if is_in && e.is_finite() {
            inliers += 1;
            sum_sq += e * e;
            weighted_sq += w * e * e;
        }
    }
    let unknowns = if params.fit_slope { 5 } else { 3 };
    let rms_residual_px = (sum_sq / inliers.max(1) as f64).sqrt();
    let dof = (2 * inliers).saturating_sub(unknowns).max(1) as f64;
    let mut cov = inverse * (weighted_sq / dof);
    if !params.fit_slope {
        // The held tilt is exact, not the placeholder identity of its block.
        cov.fixed_view_mut::<2, 5>(3, 0).fill(0.0);
        cov.fixed_view_mut::<5, 2>(0, 3).fill(0.0);
    }
    Ok(Fit {
        x,
        cov,
        inliers,
        rms_residual_px,
    })
}

fn validate(input: &EgoInput) -> Result<(), EgoError> {
    let k = input.intrinsics;
    for (field, value) in [("intrinsics.fx", k.fx), ("intrinsics.fy", k.fy)] {
        if !value.is_finite() {
            return Err(EgoError::NonFinite { field });
        }
        if value <= 0.0 {
            return Err(EgoError::InvalidField {
                field,
                value,
                expected: "positive pixels",
            });
        }
    }
    for (field, value) in [("intrinsics.cx", k.cx), ("intrinsics.cy", k.cy)] {
        if !value.is_finite() {
            return Err(EgoError::NonFinite { field });
        }
    }
    let d = input.down_map;
    let unit = [
        ("camera_to_map0", input.camera_to_map0.coords),
        ("camera_to_map1", input.camera_to_map1.coords),
        ("down_map", Vector4::new(d.x, d.y, d.z, 0.0)),
    ];
    for (field, coords) in unit {
        if !coords.iter().all(|c| c.is_finite()) {
            return Err(EgoError::NonFinite { field });
        }
        let norm = coords.norm();
        if (norm - 1.0).abs() > UNIT_TOLERANCE {
            return Err(EgoError::NotUnit { field, norm });
        }
    }
    let h = input.height_above_ground_m;
    if !h.is_finite() {
        return Err(EgoError::NonFinite {
            field: "height_above_ground_m",
        });
    }
    if h <= 0.0 {
        return Err(EgoError::HeightNotPositive { value: h });
    }
    if let Some(s) = input.height_sigma_m {
        if !s.is_finite() {
            return Err(EgoError::NonFinite {
                field: "height_sigma_m",
            });
        }
        if s < 0.0 {
            return Err(EgoError::InvalidField {
                field: "height_sigma_m",
                value: s,
                expected: "not negative",
            });
        }
    }
    let dt = input.dt_s;
    if !dt.is_finite() {
        return Err(EgoError::NonFinite { field: "dt_s" });
    }
    if dt <= 0.0 {
        return Err(EgoError::DtNotPositive { value: dt });
    }
    Ok(())
}

/// Two unit axes perpendicular to the unit `down` and to each other.
fn horizontal_axes(down: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    // The map axis least aligned with down, made perpendicular to it.
    let abs = down.abs();
    let pick = if abs.x <= abs.y && abs.x <= abs.z {
        Vector3::x()
    } else if abs.y <= abs.z {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let e1 = (pick - down * pick.dot(down)).normalize();
    (e1, down.cross(&e1))
}

/// One usable track, as the constraints on `(C, α, β)` it gives.
#[derive(Debug, Clone, Copy)]
struct Obs {
    /// The frame-0 ray, map frame (camera ray with z = 1, rotated).
    ray0: Vector3<f64>,
    /// `fx R1 (1, 0, −a)` and `fy R1 (0, 1, −b)`: the residual rows before the division by
    /// the depth, pixels.
    row_u: Vector3<f64>,
    row_v: Vector3<f64>,
}

/// The constraints of `t`, or None when it is not usable.
fn observe(
    t: &Track,
    k: &CameraIntrinsics,
    r0: &Matrix3<f64>,
    r1: &Matrix3<f64>,
    down: &Vector3<f64>,
) -> Option<Obs> {
    if !t.is_tracked() {
        return None;
    }
    let [x0, y0] = t.from_px.map(f64::from);
    let [x1, y1] = t.to_px.map(f64::from);
    if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) {
        return None;
    }
    let camera_ray =
        |x: f64, y: f64| Vector3::new((x + 0.5 - k.cx) / k.fx, (y + 0.5 - k.cy) / k.fy, 1.0);
    let k1 = camera_ray(x1, y1);
    let (ray0, ray1) = (r0 * camera_ray(x0, y0), r1 * k1);
    let toward_ground = |r: &Vector3<f64>| r.dot(down) > MIN_RAY_DOWN_COS * r.norm();
    (toward_ground(&ray0) && toward_ground(&ray1)).then(|| Obs {
        ray0,
        row_u: r1 * Vector3::new(1.0, 0.0, -k1.x) * k.fx,
        row_v: r1 * Vector3::new(0.0, 1.0, -k1.y) * k.fy,
    })
}

/// What every track shares: camera 1's boresight, down and the plane's parameters.
#[derive(Debug)]
struct Geometry {
    axis1: Vector3<f64>,
    down: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    h: f64,
}

/// A track's linearisation at one estimate.
#[derive(Debug)]
struct Linear {
    /// The residual, pixels.
    e: [f64; 2],
    /// Its Jacobian rows over `(C, α, β)`.
    j: [Vector5; 2],
}

impl Geometry {
    /// `m = n + α e1 + β e2` of the state `x = (C, α, β)` (not unit; `m · n = 1`).
    fn plane_normal(&self, x: &Vector5) -> Vector3<f64> {
        self.down + self.e1 * x[3] + self.e2 * x[4]
    }

    /// Residual and Jacobian of `o` at `x`; None where its ray misses the plane or the point is
    /// behind camera 1.
    fn linearise(&self, o: &Obs, x: &Vector5) -> Option<Linear> {
        let den = self.plane_normal(x).dot(&o.ray0);
        if !den.is_finite() || den <= 0.0 {
            return None;
        }
        let p = o.ray0 * (self.h / den);
        let d = p - Vector3::new(x[0], x[1], x[2]);
        let depth = self.axis1.dot(&d);
        if !depth.is_finite() || depth <= 0.0 {
            return None;
        }
        let dp_da = p * (-o.ray0.dot(&self.e1) / den);
        let dp_db = p * (-o.ray0.dot(&self.e2) / den);
        let row = |r: &Vector3<f64>| {
            let a = r / depth;
            (
                a.dot(&d),
                Vector5::new(-a.x, -a.y, -a.z, a.dot(&dp_da), a.dot(&dp_db)),
            )
        };
        let ((eu, ju), (ev, jv)) = (row(&o.row_u), row(&o.row_v));
        Some(Linear {
            e: [eu, ev],
            j: [ju, jv],
        })
    }

    /// Every observation's residual norm at `x`, pixels (infinite where it has none).
    fn residual_norms(&self, obs: &[Obs], x: &Vector5) -> Vec<f64> {
        obs.iter()
            .map(|o| {
                self.linearise(o, x)
                    .map_or(f64::INFINITY, |l| l.e[0].hypot(l.e[1]))
            })
            .collect()
    }
}

/// The gradient `Σ w Jᵀ e` and normal matrix `Σ w JᵀJ` at `x`, with the tilt prior's
/// information added (`None`: the tilt is held, its block set to the identity).
fn normal_equations(
    obs: &[Obs],
    geo: &Geometry,
    x: &Vector5,
    weights: &[f64],
    prior: Option<f64>,
) -> (Vector5, Matrix5) {
    let mut g = Vector5::zeros();
    let mut n = Matrix5::zeros();
    for (o, &w) in obs.iter().zip(weights) {
        if w <= 0.0 {
            continue;
        }
        let Some(l) = geo.linearise(o, x) else {
            continue;
        };
        for (e, j) in l.e.iter().zip(&l.j) {
            g += j * (w * e);
            n += j * j.transpose() * w;
        }
    }
    match prior {
        Some(info) => {
            for i in 3..5 {
                n[(i, i)] += info;
                g[i] += info * x[i];
            }
        }
        None => {
            n.fixed_view_mut::<2, 5>(3, 0).fill(0.0);
            n.fixed_view_mut::<5, 2>(0, 3).fill(0.0);
            g.fixed_rows_mut::<2>(3).fill(0.0);
            n[(3, 3)] = 1.0;
            n[(4, 4)] = 1.0;
        }
    }
    (g, n)
}

/// The inverse of a normal matrix, or why there is none: its position block is
/// ill-conditioned (or it is not positive definite).
fn invert(n: &Matrix5) -> Result<Matrix5, EgoError> {
    let block: Matrix3<f64> = n.fixed_view::<3, 3>(0, 0).into_owned();
    let eigen = SymmetricEigen::new(block).eigenvalues;
    let (lo, hi) = (eigen.min(), eigen.max());
    let condition = if hi > 0.0 { lo / hi } else { 0.0 };
    if !(condition >= MIN_CONDITION && condition.is_finite()) {
        return Err(EgoError::Degenerate { condition });
    }
    Cholesky::new(*n)
        .map(|c| c.inverse())
        .ok_or(EgoError::Degenerate { condition: 0.0 })
}

/// Gauss-Newton from `x` with fixed `weights`.
fn gauss_newton(
    obs: &[Obs],
    geo: &Geometry,
    mut x: Vector5,
    weights: &[f64],
    prior: Option<f64>,
) -> Result<Vector5, EgoError> {
    for _ in 0..GN_STEPS {
        let (g, n) = normal_equations(obs, geo, &x, weights, prior);
        let step = -(invert(&n)? * g);
        x += step;
        let moved_m = step.fixed_rows::<3>(0).norm();
        let tilted = step.fixed_rows::<2>(3).norm();
        if moved_m <= STEP_TOLERANCE * geo.h && tilted <= STEP_TOLERANCE {
            break;
        }
    }
    Ok(x)
}

/// The median of `values` where `keep` is set (0 when none are).
fn median_of(values: &[f64], keep: &[bool]) -> f64 {
    let mut kept: Vec<f64> = values
        .iter()
        .zip(keep)
        .filter(|(e, k)| **k && e.is_finite())
        .map(|(e, _)| *e)
        .collect();
    kept.sort_by(f64::total_cmp);
    let mid = kept.len() / 2;
    match (kept.get(mid.wrapping_sub(1)), kept.get(mid)) {
        (Some(a), Some(b)) if kept.len().is_multiple_of(2) => 0.5 * (a + b),
        (_, Some(m)) => *m,
        _ => 0.0,
    }
}

/// Camera 1's centre from the best two-track sample over the level plane (see the module
/// docs), or None when every sample was degenerate.
fn consensus_start(obs: &[Obs], geo: &Geometry, threshold_px: f64) -> Option<Vector3<f64>> {
    let n = obs.len();
    if n < 2 {
        return None;
    }
    let mut rng = SplitMix64(SEED);
    let level = Vector5::zeros();
    // (inliers, sum of squares, centre)
    let mut best: Option<(usize, f64, Vector5)> = None;
    let (mut drawn, mut needed) = (0, MAX_HYPOTHESES);
    while drawn < needed {
        drawn += 1;
        let i = rng.below(n);
        let j = (i + 1 + rng.below(n - 1)) % n;
        let (Some(a), Some(b)) = (obs.get(i), obs.get(j)) else {
            continue;
        };
        // One linear solve from C = 0 (the depths taken there).
        let (g, nm) = normal_equations(&[*a, *b], geo, &level, &[1.0, 1.0], None);
        let Ok(inverse) = invert(&nm) else {
            continue;
        };
        let x = -(inverse * g);
        let (mut count, mut sse) = (0_usize, 0.0);
        for e in geo.residual_norms(obs, &x) {
            if e <= threshold_px {
                count += 1;
                sse += e * e;
            }
        }
        let better = match best {
            None => true,
            Some((bc, bs, _)) => count > bc || (count == bc && sse < bs),
        };
        if better {
            best = Some((count, sse, x));
            let w = count as f64 / n as f64;
            let miss = 1.0 - w * w;
            let want = if miss <= 0.0 {
                1.0
            } else {
                ((1.0 - CONFIDENCE).ln() / miss.ln()).ceil()
            };
            if want.is_finite() && want >= 0.0 {
                needed = (want as usize).clamp(1, MAX_HYPOTHESES);
            }
        }
    }
    best.map(|(_, _, x)| Vector3::new(x[0], x[1], x[2]))
}

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, fast, and good enough to draw samples.
#[derive(Debug)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`; the modulo bias is negligible for track counts).
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

#[cfg(test)]
mod tests;
