//! Ground slope under the lander from LIDAR points in the map frame.
//!
//! # Methods
//!
//! - **Two stripes** ([`slope_from_stripes`], source "lidar_stripes"): the seed paper takes the
//!   slope from two stripes of 2-D LIDAR ranges (in the simulator two scanners, fans across
//!   track, leaning 15° fore and aft). Each stripe is a line on the ground: its direction is the
//!   ground's inclination *along* the stripe, and the baseline between the two stripes'
//!   centroids is its inclination *across* them — the paper's "angle of elevation at each stripe
//!   and the difference between them". The ground plane contains both: its normal is
//!   `n = d̄ × b⊥`, with `d̄` the mean of the two line directions and `b⊥` the centroid
//!   baseline with its component along `d̄` removed.
//! - **Plane fit** ([`slope_from_point_cloud`], source "flash_lidar"): total least squares
//!   plane of a flash LIDAR point cloud: the normal is the eigenvector of the smallest
//!   eigenvalue of the points' scatter matrix.
//!
//! Both fits are robust: after each fit, points farther than `outlier_sigmas` robust sigmas
//! (1.4826 × median absolute residual) are left out and the fit repeated, until the inlier set
//! settles, so rocks and crater rims that cover a minority of the footprint do not tilt it.
//!
//! # Conventions
//!
//! Points are in the map frame (east, north, up), m ([`scan_points_map`] turns a scan into
//! them through a pose). The normal is oriented up. The slope is the normal's angle from map +z;
//! the aspect is the downhill azimuth, radians from east toward north, `atan2(n_y, n_x)` (0 on
//! level ground).
//!
//! # Uncertainty (first order)
//!
//! From the inliers' residual scatter `σ_r`: a TLS line's direction tilts by
//! `σ_r / √Σt²` (`t` the points' coordinates along it), a centroid moves by `σ_r / √n`, a TLS
//! plane's normal tilts toward each in-plane axis `e_j` by `σ_r / √Σt_j²`. That gives the
//! normal's covariance `C_n`; the slope's sigma is `√(ẑᵀ C_n ẑ) / sin(slope)` (the slope is
//! `acos n_z`), or the normal's whole angular sigma `√tr C_n` when the slope is within it of
//! level (then the slope is not distinguishable from zero). Range noise along oblique rays is
//! all counted as perpendicular to the ground, which makes the sigma conservative.

use nalgebra::{Isometry3, Matrix3, Vector3};

use super::lander::SlopeEstimate;
use crate::frame::LidarScan;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SlopeError {
    #[error("{what} has {got} points, needs at least {need}")]
    TooFewPoints {
        what: &'static str,
        got: usize,
        need: usize,
    },
    #[error("{what} keeps {inliers} inliers of {points} after outlier rejection, needs {need}")]
    TooFewInliers {
        what: &'static str,
        inliers: usize,
        points: usize,
        need: usize,
    },
    #[error("{what} point {index} is not finite")]
    NonFinitePoint { what: &'static str, index: usize },
    #[error("{what} is degenerate: {why}")]
    Degenerate {
        what: &'static str,
        why: &'static str,
    },
    #[error(
        "the two stripes do not span a plane: their centroids are {baseline_m:.3} m apart across \
         the stripes, below {min_m:.3} m"
    )]
    StripesDoNotSpanPlane { baseline_m: f64, min_m: f64 },
    #[error("config {field} is {value}: expected {expected}")]
    InvalidConfig {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
}

/// Tuning of the robust fits.
#[derive(Debug, Clone, PartialEq)]
pub struct FitConfig {
    /// Points farther than this many robust sigmas from the fit are outliers.
    pub outlier_sigmas: f64,
    /// Refits at most.
    pub max_iterations: usize,
    /// Fewest points (and inliers) of a stripe line.
    pub min_line_points: usize,
    /// Fewest points (and inliers) of a plane.
    pub min_plane_points: usize,
    /// Residuals below this never make a point an outlier, m (keeps exact data whole).
    pub residual_floor_m: f64,
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            outlier_sigmas: 3.0,
            max_iterations: 5,
            min_line_points: 5,
            min_plane_points: 10,
            residual_floor_m: 1e-6,
        }
    }
}

impl FitConfig {
    fn check(&self) -> Result<(), SlopeError> {
        let bad = |field, value: f64, expected| {
            Err(SlopeError::InvalidConfig {
                field,
                value,
                expected,
            })
        };
        if !(self.outlier_sigmas.is_finite() && self.outlier_sigmas > 1.0) {
            return bad("outlier_sigmas", self.outlier_sigmas, "finite and above 1");
        }
        if !(self.residual_floor_m.is_finite() && self.residual_floor_m >= 0.0) {
            return bad(
                "residual_floor_m",
                self.residual_floor_m,
                "finite and non-negative",
            );
        }
        if self.min_line_points < 3 {
            return bad("min_line_points", self.min_line_points as f64, "at least 3");
        }
        if self.min_plane_points < 4 {
            return bad(
                "min_plane_points",
                self.min_plane_points as f64,
                "at least 4",
            );
        }
        Ok(())
    }
}

/// A robust TLS line.
#[derive(Debug, Clone, PartialEq)]
pub struct LineFit {
    pub centroid_m: Vector3<f64>,
    /// Unit direction (sign arbitrary).
    pub direction: Vector3<f64>,
    /// Perpendicular residual scatter of the inliers, m.
    pub rms_residual_m: f64,
    /// Angular sigma of the direction, rad.
    pub direction_sigma_rad: f64,
    /// Sigma of the centroid across the line, m.
    pub centroid_sigma_m: f64,
    pub inliers: usize,
    pub outliers: usize,
}

/// A robust TLS plane.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    pub centroid_m: Vector3<f64>,
    /// Unit normal, oriented up (`z >= 0`).
    pub normal: Vector3<f64>,
    /// Covariance of the normal (in its tangent plane).
    pub normal_covariance: Matrix3<f64>,
    /// Residual scatter of the inliers along the normal, m.
    pub rms_residual_m: f64,
    pub inliers: usize,
    pub outliers: usize,
}

/// Eigen-decomposition of a scatter matrix, eigenvalues ascending.
fn sorted_eigen(scatter: &Matrix3<f64>) -> [(f64, Vector3<f64>); 3] {
    let eig = scatter.symmetric_eigen();
    let mut pairs: [(f64, Vector3<f64>); 3] = [
        (eig.eigenvalues.x, eig.eigenvectors.column(0).into_owned()),
        (eig.eigenvalues.y, eig.eigenvectors.column(1).into_owned()),
        (eig.eigenvalues.z, eig.eigenvectors.column(2).into_owned()),
    ];
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    pairs
}

fn centroid_and_scatter(points: &[Vector3<f64>], keep: &[bool]) -> (Vector3<f64>, Matrix3<f64>) {
    let (sum, n) = points
        .iter()
        .zip(keep)
        .filter(|(_, k)| **k)
        .fold((Vector3::zeros(), 0usize), |(s, n), (p, _)| (s + p, n + 1));
    let c = sum / n.max(1) as f64;
    let scatter =
        points
            .iter()
            .zip(keep)
            .filter(|(_, k)| **k)
            .fold(Matrix3::zeros(), |s, (p, _)| {
                let d = p - c;
                s + d * d.transpose()
            });
    (c, scatter)
}

/// The median (the mean of the middle two for an even count; 0 for none), by selection in
/// O(n): a flash LIDAR frame's 4096 residuals are ranked on every refit, on the state
/// estimator's thread.
fn median(values: &mut [f64]) -> f64 {
    let n = values.len();
    if n == 0 {
        return 0.0;
    }
    let (below, &mut hi, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        return hi;
    }
    // Everything below the upper middle is at most it; the lower middle is their largest.
    below
        .iter()
        .copied()
        .max_by(f64::total_cmp)
        .map_or(hi, |lo| (lo + hi) / 2.0)
}

fn check_points(
    what: &'static str,
    points: &[Vector3<f64>],
    need: usize,
) -> Result<(), SlopeError> {
    if points.len() < need {
        return Err(SlopeError::TooFewPoints {
            what,
            got: points.len(),
            need,
        });
    }
    if let Some(index) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(SlopeError::NonFinitePoint { what, index });
    }
    Ok(())
}

/// The robust loop: `model` fits the kept points and returns the residual of every point;
/// returns the final keep mask and residuals.
fn robust<M, T>(
    what: &'static str,
    points: &[Vector3<f64>],
    need: usize,
    config: &FitConfig,
    mut model: M,
) -> Result<(T, Vec<bool>), SlopeError>
where
    M: FnMut(&[bool]) -> Result<(T, Vec<f64>), SlopeError>,
{
    let mut keep = vec![true; points.len()];
    let (mut fit, mut residuals) = model(&keep)?;
    for _ in 0..config.max_iterations {
        let mut kept: Vec<f64> = residuals
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(r, _)| r.abs())
            .collect();
        let sigma = 1.4826 * median(&mut kept);
        let limit = (config.outlier_sigmas * sigma).max(config.residual_floor_m);
        let next: Vec<bool> = residuals.iter().map(|r| r.abs() <= limit).collect();
        if next == keep {
            break;
        }
        let inliers = next.iter().filter(|k| **k).count();
        if inliers < need {
            return Err(SlopeError::TooFewInliers {
                what,
                inliers,
                points: points.len(),
                need,
            });
        }
        keep = next;
        (fit, residuals) = model(&keep)?;
    }
    Ok((fit, keep))
}

/// Robust TLS line through `points` (map frame); `what` names them in errors.
pub fn fit_line(
    what: &'static str,
    points: &[Vector3<f64>],
    config: &FitConfig,
) -> Result<LineFit, SlopeError> {
    config.check()?;
    check_points(what, points, config.min_line_points)?;
    let model = |keep: &[bool]| {
        let (c, scatter) = centroid_and_scatter(points, keep);
        let [_, _, (along, d)] = sorted_eigen(&scatter);
        if along <= 1e-12 {
            return Err(SlopeError::Degenerate {
                what,
                why: "all points coincide: no line",
            });
        }
        let residuals = points
            .iter()
            .map(|p| {
                let v = p - c;
                (v - d * v.dot(&d)).norm()
            })
            .collect();
        Ok(((c, d, along), residuals))
    };
    let ((c, d, along), keep) = robust(what, points, config.min_line_points, config, model)?;
    let n = keep.iter().filter(|k| **k).count();
    let sum_sq: f64 = points
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| {
            let v = p - c;
            (v - d * v.dot(&d)).norm_squared()
        })
        .sum();
    let rms = (sum_sq / (n.saturating_sub(2).max(1)) as f64).sqrt();
    Ok(LineFit {
        centroid_m: c,
        direction: d,
        rms_residual_m: rms,
        direction_sigma_rad: rms / along.sqrt(),
        centroid_sigma_m: rms / (n as f64).sqrt(),
        inliers: n,
        outliers: points.len() - n,
    })
}

/// Robust TLS plane through `points` (map frame); `what` names them in errors.
pub fn fit_plane(
    what: &'static str,
    points: &[Vector3<f64>],
    config: &FitConfig,
) -> Result<PlaneFit, SlopeError> {
    config.check()?;
    check_points(what, points, config.min_plane_points)?;
    let model = |keep: &[bool]| {
        let (c, scatter) = centroid_and_scatter(points, keep);
        let pairs = sorted_eigen(&scatter);
        let [(_, normal), (mid, _), (largest, _)] = pairs;
        if largest <= 1e-12 {
            return Err(SlopeError::Degenerate {
                what,
                why: "all points coincide: no plane",
            });
        }
        if mid <= 1e-9 * largest {
            return Err(SlopeError::Degenerate {
                what,
                why: "points are collinear: no plane",
            });
        }
        let normal = if normal.z < 0.0 { -normal } else { normal };
        let residuals = points.iter().map(|p| (p - c).dot(&normal)).collect();
        Ok(((c, normal, pairs), residuals))
    };
    let ((c, normal, pairs), keep) = robust(what, points, config.min_plane_points, config, model)?;
    let n = keep.iter().filter(|k| **k).count();
    let sum_sq: f64 = points
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| (p - c).dot(&normal).powi(2))
        .sum();
    let rms = (sum_sq / (n.saturating_sub(3).max(1)) as f64).sqrt();
    let [_, (mid, e_mid), (largest, e_largest)] = pairs;
    let normal_covariance = e_mid * e_mid.transpose() * (rms * rms / mid)
        + e_largest * e_largest.transpose() * (rms * rms / largest);
    Ok(PlaneFit {
        centroid_m: c,
        normal,
        normal_covariance,
        rms_residual_m: rms,
        inliers: n,
        outliers: points.len() - n,
    })
}

/// Slope and aspect of the up-oriented unit `normal` with its covariance (see the module notes).
pub fn slope_from_normal(
    normal: &Vector3<f64>,
    normal_covariance: Option<&Matrix3<f64>>,
    source: &'static str,
) -> SlopeEstimate {
    let n = if normal.z < 0.0 { -normal } else { *normal };
    let horizontal = n.x.hypot(n.y);
    let slope_rad = horizontal.atan2(n.z);
    let aspect_rad = if horizontal > 0.0 {
        n.y.atan2(n.x)
    } else {
        0.0
    };
    let sigma_rad = normal_covariance.map(|c| {
        let total = c.trace().max(0.0).sqrt();
        let sin_slope = slope_rad.sin();
        if sin_slope > total {
            c.m33.max(0.0).sqrt() / sin_slope
        } else {
            total
        }
    });
    SlopeEstimate {
        slope_rad,
        sigma_rad,
        aspect_rad,
        source,
    }
}

/// The ground plane of two stripes.
#[derive(Debug, Clone, PartialEq)]
pub struct StripePlane {
    /// Unit normal, oriented up.
    pub normal: Vector3<f64>,
    pub normal_covariance: Matrix3<f64>,
    pub lines: [LineFit; 2],
}

/// The ground plane through two LIDAR stripes (map-frame points; see the module notes).
pub fn stripes_plane(
    stripe_a: &[Vector3<f64>],
    stripe_b: &[Vector3<f64>],
    config: &FitConfig,
) -> Result<StripePlane, SlopeError> {
    let a = fit_line("stripe a", stripe_a, config)?;
    let b = fit_line("stripe b", stripe_b, config)?;
    let sign = if a.direction.dot(&b.direction) < 0.0 {
        -1.0
    } else {
        1.0
    };
    let d = (a.direction + b.direction * sign).normalize();
    let baseline = b.centroid_m - a.centroid_m;
    let across = baseline - d * baseline.dot(&d);
    let across_m = across.norm();
    let centroid_sigma = a.centroid_sigma_m.hypot(b.centroid_sigma_m);
    let min_m = (3.0 * centroid_sigma).max(1e-3);
    if across_m < min_m {
        return Err(SlopeError::StripesDoNotSpanPlane {
            baseline_m: across_m,
            min_m,
        });
    }
    let across_hat = across / across_m;
    let n = d.cross(&across_hat);
    let normal = if n.z < 0.0 { -n } else { n };
    // d tilting out of the plane moves n along d; the baseline tilting moves it along b⊥.
    let sigma_d_sq = (a.direction_sigma_rad.powi(2) + b.direction_sigma_rad.powi(2)) / 4.0;
    let sigma_b_sq = (centroid_sigma / across_m).powi(2);
    let normal_covariance =
        d * d.transpose() * sigma_d_sq + across_hat * across_hat.transpose() * sigma_b_sq;
    Ok(StripePlane {
        normal,
        normal_covariance,
        lines: [a, b],
    })
}

/// The seed paper's two-stripe slope (source "lidar_stripes").
pub fn slope_from_stripes(
    stripe_a: &[Vector3<f64>],
    stripe_b: &[Vector3<f64>],
    config: &FitConfig,
) -> Result<SlopeEstimate, SlopeError> {
    let plane = stripes_plane(stripe_a, stripe_b, config)?;
    Ok(slope_from_normal(
        &plane.normal,
        Some(&plane.normal_covariance),
        "lidar_stripes",
    ))
}

/// The slope of a robust plane fit to a flash LIDAR cloud (source "flash_lidar").
pub fn slope_from_point_cloud(
    points: &[Vector3<f64>],
    config: &FitConfig,
) -> Result<SlopeEstimate, SlopeError> {
    let plane = fit_plane("point cloud", points, config)?;
    Ok(slope_from_normal(
        &plane.normal,
        Some(&plane.normal_covariance),
        "flash_lidar",
    ))
}

/// A scan's returns in the map frame through the body -> map pose and the scan's extrinsics.
pub fn scan_points_map(scan: &LidarScan, body_to_map: &Isometry3<f64>) -> Vec<Vector3<f64>> {
    let sensor_to_map = body_to_map * scan.extrinsics;
    scan.points_sensor()
        .into_iter()
        .map(|p| (sensor_to_map * p).coords)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::LidarData;
    use nalgebra::{Point3, Translation3, UnitQuaternion};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::super::test_gaussian as gaussian;

    /// z = 0.1 x + 0.05 y - 100: slope atan(0.1118) = 6.3794 deg, downhill toward
    /// (-0.1, -0.05): aspect atan2(-0.05, -0.1) = -153.435 deg.
    fn ground(x: f64, y: f64) -> f64 {
        0.1 * x + 0.05 * y - 100.0
    }

    #[test]
    fn the_median_by_selection_equals_the_sorted_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for n in [0usize, 1, 2, 3, 4, 7, 10, 101, 4096] {
            let values: Vec<f64> = (0..n).map(|_| gaussian(&mut rng, 2.0)).collect();
            let mut sorted = values.clone();
            sorted.sort_by(f64::total_cmp);
            let want = match n {
                0 => 0.0,
                _ if n % 2 == 1 => sorted[n / 2],
                _ => (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0,
            };
            let mut work = values.clone();
            assert_eq!(median(&mut work), want, "n = {n}");
        }
    }

    fn want_slope() -> f64 {
        0.1_f64.hypot(0.05).atan()
    }

    fn want_aspect() -> f64 {
        (-0.05_f64).atan2(-0.1)
    }

    fn stripe(rng: &mut ChaCha8Rng, x: f64, sigma: f64) -> Vec<Vector3<f64>> {
        (0..121)
            .map(|i| {
                let y = -25.0 + 50.0 * f64::from(i) / 120.0;
                Vector3::new(x, y, ground(x, y) + gaussian(rng, sigma))
            })
            .collect()
    }

    fn cloud(rng: &mut ChaCha8Rng, sigma: f64) -> Vec<Vector3<f64>> {
        let mut out = Vec::new();
        for r in 0..40 {
            for c in 0..40 {
                let (x, y) = (f64::from(c) - 20.0, f64::from(r) - 20.0);
                out.push(Vector3::new(x, y, ground(x, y) + gaussian(rng, sigma)));
            }
        }
        out
    }

    #[test]
    fn hand_values_of_slope_and_aspect() {
        // 10 deg slope facing north-east going downhill: normal (sin cos45, sin sin45, cos).
        let t = 10.0_f64.to_radians();
        let n = Vector3::new(t.sin() * 0.5_f64.sqrt(), t.sin() * 0.5_f64.sqrt(), t.cos());
        let s = slope_from_normal(&n, None, "test");
        assert!((s.slope_rad - t).abs() < 1e-12);
        assert!((s.aspect_rad - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        // A downward normal is flipped first.
        let s = slope_from_normal(&-n, None, "test");
        assert!((s.slope_rad - t).abs() < 1e-12);
        let level = slope_from_normal(&Vector3::z(), None, "test");
        assert_eq!((level.slope_rad, level.aspect_rad), (0.0, 0.0));
    }

    #[test]
    fn exact_stripes_and_plane_give_the_ground_slope() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (a, b) = (stripe(&mut rng, 12.0, 0.0), stripe(&mut rng, -12.0, 0.0));
        let s = slope_from_stripes(&a, &b, &FitConfig::default()).expect("valid");
        assert!((s.slope_rad - want_slope()).abs() < 1e-9, "{s:?}");
        assert!((s.aspect_rad - want_aspect()).abs() < 1e-9, "{s:?}");
        assert_eq!(s.source, "lidar_stripes");
        let p =
            slope_from_point_cloud(&cloud(&mut rng, 0.0), &FitConfig::default()).expect("valid");
        assert!((p.slope_rad - want_slope()).abs() < 1e-9, "{p:?}");
        assert!((p.aspect_rad - want_aspect()).abs() < 1e-9);
        assert_eq!(p.source, "flash_lidar");
        // Stripe order and point order do not matter.
        let mut rev = b.clone();
        rev.reverse();
        let s2 = slope_from_stripes(&rev, &a, &FitConfig::default()).expect("valid");
        assert!((s2.slope_rad - s.slope_rad).abs() < 1e-9);
        assert!((s2.aspect_rad - s.aspect_rad).abs() < 1e-9);
    }

    #[test]
    fn reported_sigma_matches_the_scatter_of_noisy_fits() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let trials = 300;
        let (mut err_s, mut err_p) = (0.0, 0.0);
        let (mut sig_s, mut sig_p) = (0.0, 0.0);
        for _ in 0..trials {
            let (a, b) = (stripe(&mut rng, 12.0, 0.03), stripe(&mut rng, -12.0, 0.03));
            let s = slope_from_stripes(&a, &b, &FitConfig::default()).expect("valid");
            err_s += (s.slope_rad - want_slope()).powi(2);
            sig_s += s.sigma_rad.expect("sigma").powi(2);
            let p = slope_from_point_cloud(&cloud(&mut rng, 0.05), &FitConfig::default())
                .expect("valid");
            err_p += (p.slope_rad - want_slope()).powi(2);
            sig_p += p.sigma_rad.expect("sigma").powi(2);
        }
        let ratio_s = (err_s / sig_s).sqrt();
        let ratio_p = (err_p / sig_p).sqrt();
        // Empirical RMS error over the reported sigma: about 1 (300 trials: +-10 %).
        assert!((0.75..1.25).contains(&ratio_s), "stripes {ratio_s}");
        assert!((0.75..1.25).contains(&ratio_p), "plane {ratio_p}");
        // Hand value for the plane: sigma 0.05 m over 1600 points spaced 1 m on 40 x 40, the
        // x spread sum (x - xbar)^2 = 40 * 40 * (40^2 - 1) / 12 = 213200 m^2 (divided by
        // (1 + g^2) on the tilted plane): the tilt sigma is about 0.05 / sqrt(213200) rad.
        let hand = 0.05 / 213_200.0_f64.sqrt();
        let mean_p = (sig_p / f64::from(trials)).sqrt();
        assert!((mean_p / hand - 1.0).abs() < 0.05, "{mean_p} vs {hand}");
    }

    #[test]
    fn rocks_do_not_tilt_the_robust_fits() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut points = cloud(&mut rng, 0.05);
        // A 1.5 m rock over 6 x 6 cells at one corner (2 % of the footprint).
        for p in &mut points {
            if p.x > 12.0 && p.y > 12.0 {
                p.z += 1.5;
            }
        }
        let fit = fit_plane("point cloud", &points, &FitConfig::default()).expect("valid");
        // The 49 rock points, and a few of the noise's 3-sigma tail (0.27 % of 1600).
        assert!((49..65).contains(&fit.outliers), "{}", fit.outliers);
        let centroid_offset = points
            .iter()
            .filter(|p| p.x > 12.0 && p.y > 12.0)
            .map(|p| (p - fit.centroid_m).dot(&fit.normal))
            .fold(f64::INFINITY, f64::min);
        assert!(
            centroid_offset > 1.0,
            "every rock point is off the fitted plane"
        );
        let s = slope_from_normal(&fit.normal, Some(&fit.normal_covariance), "t");
        assert!((s.slope_rad - want_slope()).abs() < 1e-3, "{s:?}");
        // One pass of plain least squares would be tilted by the rock.
        let plain = FitConfig {
            max_iterations: 0,
            ..FitConfig::default()
        };
        let naive = slope_from_point_cloud(&points, &plain).expect("valid");
        assert!((naive.slope_rad - want_slope()).abs() > 3e-3, "{naive:?}");
        // A boulder on one stripe.
        let mut a = stripe(&mut rng, 12.0, 0.03);
        for p in a.iter_mut().skip(50).take(8) {
            p.z += 2.0;
        }
        let b = stripe(&mut rng, -12.0, 0.03);
        let plane = stripes_plane(&a, &b, &FitConfig::default()).expect("valid");
        assert!(
            (8..12).contains(&plane.lines[0].outliers),
            "{:?}",
            plane.lines[0]
        );
        let s = slope_from_normal(&plane.normal, Some(&plane.normal_covariance), "t");
        assert!((s.slope_rad - want_slope()).abs() < 3e-3, "{s:?}");
    }

    #[test]
    fn degenerate_inputs_are_rejected_with_the_reason() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let config = FitConfig::default();
        let a = stripe(&mut rng, 12.0, 0.0);
        // The same stripe twice: no baseline.
        let err = slope_from_stripes(&a, &a, &config).expect_err("same stripe");
        assert!(
            matches!(err, SlopeError::StripesDoNotSpanPlane { .. }),
            "{err}"
        );
        // A second stripe further along the first one's line.
        let along: Vec<Vector3<f64>> = a.iter().map(|p| p + (a[120] - a[0])).collect();
        let err = slope_from_stripes(&a, &along, &config).expect_err("collinear stripes");
        assert!(
            err.to_string()
                .starts_with("the two stripes do not span a plane"),
            "{err}"
        );
        // A plane from one line of points.
        let err = slope_from_point_cloud(&a, &config).expect_err("collinear");
        assert_eq!(
            err.to_string(),
            "point cloud is degenerate: points are collinear: no plane"
        );
        let err = slope_from_point_cloud(&a[..5], &config).expect_err("few");
        assert_eq!(
            err.to_string(),
            "point cloud has 5 points, needs at least 10"
        );
        let err = slope_from_stripes(&a, &a[..3], &config).expect_err("few");
        assert_eq!(err.to_string(), "stripe b has 3 points, needs at least 5");
        let same = vec![Vector3::new(1.0, 2.0, 3.0); 20];
        let err = slope_from_point_cloud(&same, &config).expect_err("coincide");
        assert!(err.to_string().contains("all points coincide"), "{err}");
        let mut bad = a.clone();
        bad[17].y = f64::NAN;
        let err = slope_from_stripes(&bad, &a, &config).expect_err("nan");
        assert_eq!(
            err,
            SlopeError::NonFinitePoint {
                what: "stripe a",
                index: 17
            }
        );
    }

    #[test]
    fn scan_points_go_through_extrinsics_and_pose() {
        // Sensor looking straight down (sensor z = body -z), 0.5 m below the body origin;
        // lander 100 m up at (10, 20), yawed 90 deg.
        let extrinsics = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, -0.5),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let scan = LidarScan {
            extrinsics,
            data: LidarData::Points(vec![Point3::new(1.0, 0.0, 99.5)]),
        };
        let pose = Isometry3::from_parts(
            Translation3::new(10.0, 20.0, 100.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let points = scan_points_map(&scan, &pose);
        // Sensor x = body x (the flip is about x) -> map +y after the yaw.
        assert_eq!(points.len(), 1);
        assert!(
            (points[0] - Vector3::new(10.0, 21.0, 0.0)).norm() < 1e-9,
            "{}",
            points[0]
        );
    }
}
