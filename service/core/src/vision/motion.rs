//! Frame-to-frame image motion fitted to point tracks by RANSAC: an affine map (6 dof) or a
//! homography (8 dof) from pixel correspondences between two descent-camera frames.
//!
//! 1. Hypotheses come from random minimal samples (3 tracks for the affine map, 4 for the
//!    homography) drawn by a seeded SplitMix64: the same input and seed give the same fit.
//!    Samples with three collinear or coincident points in either frame are skipped, and so
//!    are homographies that put sample points on both sides of the horizon (w of both signs),
//!    which no camera motion over a plane produces. A sample's homography is the
//!    Hartley-normalised DLT solved as an 8 x 8 system with h33 = 1 in normalised coordinates
//!    (safe: the sample's centroid then maps to a finite point).
//! 2. A hypothesis scores its inliers, the tracks whose forward transfer error |H·from − to|
//!    is at most `inlier_threshold_px` (ties: the smaller sum of squared errors). The sample
//!    count adapts to the best inlier ratio w: ln(1 − confidence) / ln(1 − wᵐ), capped by
//!    `max_iterations`.
//! 3. The best hypothesis is refitted on its inliers (affine: exact centred least squares;
//!    homography: normalised DLT, then Levenberg-Marquardt on the symmetric transfer error, as
//!    both frames' points are tracked with noise) and the inliers are recomputed, for up to
//!    three rounds while they change. A fit whose inliers lie along a line is refused.
//!
//! `rms_error_px` and the inlier test use the forward transfer error, in `to` pixels.

// Numeric kernel: indices go into fixed-size matrices and sample arrays, or are drawn below
// `matches.len()`; none comes from input values.
#![allow(clippy::indexing_slicing)]

use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, SymmetricEigen, Vector2, Vector3};

/// Smallest accepted ratio of the inliers' spread across to along their principal axis.
pub const MIN_SPREAD_RATIO: f64 = 0.01;
/// Three points whose doubled triangle area is at most this times the longest side squared
/// are collinear.
const COLLINEAR_TOL: f64 = 1e-6;
/// Refit rounds after RANSAC; Levenberg-Marquardt iterations per homography refit.
const REFIT_ROUNDS: usize = 3;
const LM_ITERATIONS: usize = 10;
/// |w| at most this times the sum of the magnitudes of its terms is the horizon.
const HORIZON_TOL: f64 = 1e-12;

/// One point track between two frames: where a feature was and where it is now.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Correspondence {
    pub from_px: [f64; 2],
    pub to_px: [f64; 2],
}

/// Which motion to fit.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum MotionModel {
    /// Rotation, anisotropic zoom, shear and translation (6 dof): a far, flat scene.
    Affine,
    /// A plane seen by a moving pinhole camera (8 dof).
    #[default]
    Homography,
}

impl MotionModel {
    /// Correspondences in a minimal sample: 3 (affine) or 4 (homography).
    pub const fn sample_size(self) -> usize {
        match self {
            Self::Affine => 3,
            Self::Homography => 4,
        }
    }
}

impl std::fmt::Display for MotionModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Affine => "affine",
            Self::Homography => "homography",
        })
    }
}

/// How [`fit_motion`] searches.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RansacParams {
    pub model: MotionModel,
    /// A track is an inlier when its forward transfer error is at most this, px (> 0).
    pub inlier_threshold_px: f64,
    /// Wanted probability that some sample was all inliers when the search stops, (0, 1].
    pub confidence: f64,
    /// Most samples drawn (degenerate ones included), >= 1.
    pub max_iterations: usize,
    /// Fewest inliers a fit may have (raised to the model's sample size).
    pub min_inliers: usize,
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        Self::new(MotionModel::Homography)
    }
}

impl RansacParams {
    /// The defaults (1 px, 0.999, 2000 samples, 8 inliers, seed 0) for `model`.
    pub const fn new(model: MotionModel) -> Self {
        let (inlier_threshold_px, confidence) = (1.0, 0.999);
        Self {
            model,
            inlier_threshold_px,
            confidence,
            max_iterations: 2000,
            min_inliers: 8,
            seed: 0,
        }
    }

    /// Checks every field; the first bad one is named.
    pub fn validate(&self) -> Result<(), MotionError> {
        let (t, c) = (self.inlier_threshold_px, self.confidence);
        let bad = match () {
            () if !(t.is_finite() && t > 0.0) => ("inlier_threshold_px", t, "finite and > 0"),
            () if !(c > 0.0 && c <= 1.0) => ("confidence", c, "in (0, 1]"),
            () if self.max_iterations == 0 => ("max_iterations", 0.0, ">= 1"),
            () => return Ok(()),
        };
        let (field, value, expected) = (bad.0, bad.1.to_string(), bad.2);
        Err(MotionError::InvalidParams {
            field,
            value,
            expected,
        })
    }
}

/// Why no motion could be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("{given} correspondences given, but a {model} sample needs {needed}")]
    TooFewCorrespondences {
        model: MotionModel,
        given: usize,
        needed: usize,
    },
    #[error("correspondence {index}: {field} is not finite")]
    NonFinite { index: usize, field: &'static str },
    #[error("invalid RANSAC parameter {field} = {value}: must be {expected}")]
    InvalidParams {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("all {samples} {model} samples were degenerate: the points are collinear or coincide")]
    Degenerate { model: MotionModel, samples: usize },
    #[error(
        "no {model} consensus: the best of {iterations} samples had {best_inliers} of {total} \
         correspondences as inliers, {needed} are needed"
    )]
    NoConsensus {
        model: MotionModel,
        best_inliers: usize,
        needed: usize,
        total: usize,
        iterations: usize,
    },
    #[error(
        "the {inliers} inliers of the {model} fit lie along a line (spread ratio \
         {spread_ratio:.1e} < {MIN_SPREAD_RATIO}): the motion across it is not determined"
    )]
    ThinInliers {
        model: MotionModel,
        inliers: usize,
        spread_ratio: f64,
    },
}

/// A fitted motion.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MotionFit {
    pub model: MotionModel,
    /// Maps `from` to `to` in homogeneous pixel coordinates; affine: last row [0 0 1];
    /// homography: h33 = 1 unless the origin maps to the horizon (then unit norm).
    pub matrix: Matrix3<f64>,
    /// One flag per correspondence, in input order.
    pub inliers: Vec<bool>,
    pub inlier_count: usize,
    /// RMS forward transfer error over the inliers, px.
    pub rms_error_px: f64,
    /// Samples drawn.
    pub iterations: usize,
}

/// An affine map `x ↦ A·x + t` with `A = R(rotation) · diag(scale) · [[1, shear], [0, 1]]`;
/// a mirror shows as a negative `scale[1]`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AffineParts {
    pub translation_px: [f64; 2],
    /// Counter-clockwise in pixel axes (x right, y down: clockwise on screen).
    pub rotation_rad: f64,
    pub scale: [f64; 2],
    pub shear: f64,
}

impl AffineParts {
    /// The parts of an affine matrix; None unless it is finite, its last row is [0 0 c]
    /// (c ≠ 0) and its first column is not zero.
    pub fn from_matrix(m: &Matrix3<f64>) -> Option<Self> {
        let h = m / m[(2, 2)];
        let (a, b, c, d) = (h[(0, 0)], h[(0, 1)], h[(1, 0)], h[(1, 1)]);
        let sx = a.hypot(c);
        let affine = h[(2, 0)] == 0.0 && h[(2, 1)] == 0.0 && sx > 0.0;
        (affine && h.iter().all(|v| v.is_finite())).then(|| Self {
            translation_px: [h[(0, 2)], h[(1, 2)]],
            rotation_rad: c.atan2(a),
            scale: [sx, (a * d - b * c) / sx],
            shear: (a * b + c * d) / (sx * sx),
        })
    }

    /// The affine matrix of these parts.
    pub fn to_matrix(&self) -> Matrix3<f64> {
        let (s, c) = self.rotation_rad.sin_cos();
        let [sx, sy] = self.scale;
        let a = Matrix2::new(c, -s, s, c) * Matrix2::new(sx, sx * self.shear, 0.0, sy);
        affine_matrix(&a, &self.translation_px.into())
    }
}

impl MotionFit {
    /// Where `p_px` goes; None at (or numerically at) the horizon.
    pub fn apply(&self, p_px: [f64; 2]) -> Option<[f64; 2]> {
        project(&self.matrix, p_px)
    }

    /// The parts of an affine fit (or of a homography without perspective terms); None for
    /// a perspective homography: decompose [`MotionFit::local_affine`] at a point instead.
    pub fn decompose_affine(&self) -> Option<AffineParts> {
        AffineParts::from_matrix(&self.matrix)
    }

    /// The affine map tangent to the motion at `p_px` (the matrix itself for an affine fit).
    pub fn local_affine(&self, p_px: [f64; 2]) -> Option<Matrix3<f64>> {
        let h = &self.matrix;
        let q = Vector2::from(project(h, p_px)?);
        let w = h[(2, 0)] * p_px[0] + h[(2, 1)] * p_px[1] + h[(2, 2)];
        // d(u/w) = (du − q·dw) / w.
        let j = (h.fixed_view::<2, 2>(0, 0) - q * h.fixed_view::<1, 2>(2, 0)) / w;
        let m = affine_matrix(&j, &(q - j * Vector2::from(p_px)));
        m.iter().all(|v| v.is_finite()).then_some(m)
    }
}

/// Fits `params.model` to `matches` by RANSAC and a refit on the inliers.
pub fn fit_motion(
    matches: &[Correspondence],
    params: &RansacParams,
) -> Result<MotionFit, MotionError> {
    params.validate()?;
    const FIELDS: [&str; 4] = ["from_px[0]", "from_px[1]", "to_px[0]", "to_px[1]"];
    for (index, c) in matches.iter().enumerate() {
        let values = [c.from_px[0], c.from_px[1], c.to_px[0], c.to_px[1]];
        if let Some(k) = values.iter().position(|v| !v.is_finite()) {
            return Err(MotionError::NonFinite {
                index,
                field: FIELDS[k],
            });
        }
    }
    let (model, given, needed) = (params.model, matches.len(), params.model.sample_size());
    if given < needed {
        return Err(MotionError::TooFewCorrespondences {
            model,
            given,
            needed,
        });
    }
    let thr2 = params.inlier_threshold_px * params.inlier_threshold_px;
    let (best, iterations) = search(matches, params, thr2);
    let Some((mut h, best_inliers)) = best else {
        return Err(MotionError::Degenerate {
            model,
            samples: iterations,
        });
    };
    let (needed, total) = (params.min_inliers.max(needed), given);
    if best_inliers < needed {
        let e = MotionError::NoConsensus {
            model,
            best_inliers,
            needed,
            total,
            iterations,
        };
        return Err(e);
    }

    let mask_of = |h: &Matrix3<f64>| -> Vec<bool> {
        matches
            .iter()
            .map(|c| transfer_error2(h, c) <= thr2)
            .collect()
    };
    let mut mask = mask_of(&h);
    for _ in 0..REFIT_ROUNDS {
        let refit = match model {
            MotionModel::Affine => affine_fit(inliers(matches, &mask)),
            MotionModel::Homography => homography_refit(matches, &mask),
        };
        let Some(refit) = refit else { break };
        let new_mask = mask_of(&refit);
        if new_mask.iter().filter(|&&b| b).count() < needed {
            break;
        }
        let unchanged = new_mask == mask;
        (h, mask) = (refit, new_mask);
        if unchanged {
            break;
        }
    }
    let inlier_count = mask.iter().filter(|&&b| b).count();
    let spread_ratio = spread(inliers(matches, &mask).map(|c| c.from_px))
        .min(spread(inliers(matches, &mask).map(|c| c.to_px)));
    if spread_ratio.is_nan() || spread_ratio < MIN_SPREAD_RATIO {
        let inliers = inlier_count;
        return Err(MotionError::ThinInliers {
            model,
            inliers,
            spread_ratio,
        });
    }
    let sse: f64 = inliers(matches, &mask)
        .map(|c| transfer_error2(&h, c))
        .sum();
    if model == MotionModel::Homography {
        let h33 = h[(2, 2)];
        h /= if h33.abs() > HORIZON_TOL * h.norm() {
            h33
        } else {
            h.norm()
        };
    }
    let rms_error_px = (sse / inlier_count as f64).sqrt();
    Ok(MotionFit {
        model,
        matrix: h,
        inliers: mask,
        inlier_count,
        rms_error_px,
        iterations,
    })
}

/// The RANSAC loop: the best hypothesis and its inlier count (None: every sample was
/// degenerate), and the number of samples drawn. Allocation-free.
fn search(
    matches: &[Correspondence],
    params: &RansacParams,
    thr2: f64,
) -> (Option<(Matrix3<f64>, usize)>, usize) {
    let (n, m) = (matches.len(), params.model.sample_size());
    let mut rng = SplitMix64(params.seed);
    let mut best: Option<(Matrix3<f64>, usize, f64)> = None;
    let (mut limit, mut iterations) = (params.max_iterations, 0);
    while iterations < limit {
        iterations += 1;
        let sample = draw(&mut rng, n, m).map(|i| matches[i]);
        let hypothesis = match params.model {
            MotionModel::Affine => affine_from_sample(&sample),
            MotionModel::Homography => homography_from_sample(&sample),
        };
        let Some(h) = hypothesis else { continue };
        let (count, sse) = matches.iter().fold((0, 0.0), |(k, s), c| {
            let e = transfer_error2(&h, c);
            if e <= thr2 { (k + 1, s + e) } else { (k, s) }
        });
        if best.is_none_or(|(_, c, e)| count > c || (count == c && sse < e)) {
            best = Some((h, count, sse));
            let p_good = (count as f64 / n as f64).powi(m as i32);
            let k = ((1.0 - params.confidence).ln() / (-p_good).ln_1p()).ceil();
            // NaN: confidence = p_good = 1 (−∞/−∞), one sample is enough. +∞ saturates.
            let k = if k.is_nan() { 1 } else { k.max(1.0) as usize };
            limit = k.min(params.max_iterations);
        }
    }
    (best.map(|(h, count, _)| (h, count)), iterations)
}

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, fast, and good enough to draw samples.
#[derive(Debug, Clone)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in 0..n by multiply-shift (bias below n / 2⁶⁴).
    fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }
}

/// `m` (≤ 4) distinct indices below `n` (≥ m) in the first `m` slots (the rest are 0).
fn draw(rng: &mut SplitMix64, n: usize, m: usize) -> [usize; 4] {
    let mut s = [0; 4];
    let mut k = 0;
    while k < m {
        let i = rng.below(n);
        if !s[..k].contains(&i) {
            s[k] = i;
            k += 1;
        }
    }
    s
}

fn affine_matrix(a: &Matrix2<f64>, t: &Vector2<f64>) -> Matrix3<f64> {
    let mut m = a.to_homogeneous();
    m.fixed_view_mut::<2, 1>(0, 2).copy_from(t);
    m
}

fn project(h: &Matrix3<f64>, p: [f64; 2]) -> Option<[f64; 2]> {
    let u = h * Vector3::new(p[0], p[1], 1.0);
    let size = (h[(2, 0)] * p[0]).abs() + (h[(2, 1)] * p[1]).abs() + h[(2, 2)].abs();
    let q = [u.x / u.z, u.y / u.z];
    (u.z.abs() > HORIZON_TOL * size && q.iter().all(|v| v.is_finite())).then_some(q)
}

fn transfer_error2(h: &Matrix3<f64>, c: &Correspondence) -> f64 {
    project(h, c.from_px).map_or(f64::INFINITY, |q| {
        (Vector2::from(q) - Vector2::from(c.to_px)).norm_squared()
    })
}

fn inliers<'a>(
    matches: &'a [Correspondence],
    mask: &'a [bool],
) -> impl Iterator<Item = &'a Correspondence> + Clone {
    matches
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .map(|(c, _)| c)
}

/// Count, centroid and scatter (sum of outer products about the centroid).
fn moments(points: impl Iterator<Item = [f64; 2]> + Clone) -> (f64, Vector2<f64>, Matrix2<f64>) {
    let (n, sum) = points.clone().fold((0.0, Vector2::zeros()), |(n, s), p| {
        (n + 1.0, s + Vector2::from(p))
    });
    let c = sum / n;
    let scatter = points.fold(Matrix2::zeros(), |m, p| {
        let d = Vector2::from(p) - c;
        m + d * d.transpose()
    });
    (n, c, scatter)
}

/// Spread across over along the principal axis: √(λ_min / λ_max) of the scatter.
fn spread(points: impl Iterator<Item = [f64; 2]> + Clone) -> f64 {
    let (_, _, s) = moments(points);
    let (half_tr, det) = (s.trace() / 2.0, s.determinant());
    let root = (half_tr * half_tr - det).max(0.0).sqrt();
    ((half_tr - root).max(0.0) / (half_tr + root)).sqrt()
}

fn collinear(p: [f64; 2], q: [f64; 2], r: [f64; 2]) -> bool {
    let (p, q, r) = (Vector2::from(p), Vector2::from(q), Vector2::from(r));
    let (u, v) = (q - p, r - p);
    let longest2 = u
        .norm_squared()
        .max(v.norm_squared())
        .max((r - q).norm_squared());
    let area2 = (u.x * v.y - u.y * v.x).abs();
    area2.is_nan() || area2 <= COLLINEAR_TOL * longest2
}

fn sample_degenerate(s: &[Correspondence], triples: &[[usize; 3]]) -> bool {
    triples.iter().any(|&[a, b, c]| {
        collinear(s[a].from_px, s[b].from_px, s[c].from_px)
            || collinear(s[a].to_px, s[b].to_px, s[c].to_px)
    })
}

fn affine_from_sample(s: &[Correspondence; 4]) -> Option<Matrix3<f64>> {
    if sample_degenerate(s, &[[0, 1, 2]]) {
        return None;
    }
    affine_fit(s[..3].iter())
}

/// Least-squares affine map (exact for three points): centre both sets, then
/// A = S_tf · S_ff⁻¹ and t = c_t − A·c_f.
fn affine_fit<'a>(pts: impl Iterator<Item = &'a Correspondence> + Clone) -> Option<Matrix3<f64>> {
    let (n, cf, sff) = moments(pts.clone().map(|c| c.from_px));
    let ct = pts
        .clone()
        .fold(Vector2::zeros(), |s, c| s + Vector2::from(c.to_px))
        / n;
    let stf = pts.fold(Matrix2::zeros(), |m, c| {
        m + (Vector2::from(c.to_px) - ct) * (Vector2::from(c.from_px) - cf).transpose()
    });
    let det = sff.determinant();
    if det.is_nan() || det <= 1e-12 * sff.trace().powi(2) {
        return None;
    }
    let a = stf * sff.try_inverse()?;
    let m = affine_matrix(&a, &(ct - a * cf));
    m.iter().all(|v| v.is_finite()).then_some(m)
}

/// Hartley normalisation: centroid to the origin, RMS distance √2.
#[derive(Debug, Clone, Copy)]
struct Normaliser {
    scale: f64,
    centre: Vector2<f64>,
}

impl Normaliser {
    fn fit(points: impl Iterator<Item = [f64; 2]> + Clone) -> Option<Self> {
        let (n, centre, scatter) = moments(points);
        let scale = (2.0 * n / scatter.trace()).sqrt();
        (scale.is_finite() && scale > 0.0).then_some(Self { scale, centre })
    }

    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        ((Vector2::from(p) - self.centre) * self.scale).into()
    }

    fn matrix(&self) -> Matrix3<f64> {
        let s = Matrix2::identity() * self.scale;
        affine_matrix(&s, &(-self.centre * self.scale))
    }

    fn inverse(&self) -> Matrix3<f64> {
        affine_matrix(&(Matrix2::identity() / self.scale), &self.centre)
    }
}

fn homography_from_sample(s: &[Correspondence; 4]) -> Option<Matrix3<f64>> {
    if sample_degenerate(s, &[[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]) {
        return None;
    }
    let nf = Normaliser::fit(s.iter().map(|c| c.from_px))?;
    let nt = Normaliser::fit(s.iter().map(|c| c.to_px))?;
    let (mut a, mut b) = (SMatrix::<f64, 8, 8>::zeros(), SVector::<f64, 8>::zeros());
    for (k, c) in s.iter().enumerate() {
        let ([x, y], [u, v]) = (nf.apply(c.from_px), nt.apply(c.to_px));
        let rows = [
            [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y],
            [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y],
        ];
        for (r, (row, rhs)) in rows.iter().zip([u, v]).enumerate() {
            a.row_mut(2 * k + r).copy_from_slice(row);
            b[2 * k + r] = rhs;
        }
    }
    let x = a.lu().solve(&b)?;
    let hn = Matrix3::from_row_iterator(x.iter().copied().chain([1.0]));
    let h = nt.inverse() * hn * nf.matrix();
    let w = |c: &Correspondence| h[(2, 0)] * c.from_px[0] + h[(2, 1)] * c.from_px[1] + h[(2, 2)];
    let w0 = w(&s[0]);
    let ok = h.iter().all(|v| v.is_finite()) && s.iter().all(|c| w(c) * w0 > 0.0);
    ok.then_some(h)
}

/// Normalised DLT over the inliers (smallest eigenvector of AᵀA), then Levenberg-Marquardt
/// on the symmetric transfer error.
fn homography_refit(matches: &[Correspondence], mask: &[bool]) -> Option<Matrix3<f64>> {
    let nf = Normaliser::fit(inliers(matches, mask).map(|c| c.from_px))?;
    let nt = Normaliser::fit(inliers(matches, mask).map(|c| c.to_px))?;
    let pairs: Vec<_> = inliers(matches, mask)
        .map(|c| (nf.apply(c.from_px), nt.apply(c.to_px)))
        .collect();
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for &([x, y], [u, v]) in &pairs {
        let r1 = SVector::<f64, 9>::from([0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
        let r2 = SVector::<f64, 9>::from([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u]);
        ata.ger(1.0, &r1, &r1, 1.0);
        ata.ger(1.0, &r2, &r2, 1.0);
    }
    let eig = SymmetricEigen::new(ata);
    let e = eig.eigenvectors.column(eig.eigenvalues.imin());
    let mut hn = Matrix3::from_row_iterator(e.iter().copied());
    if hn[(2, 2)].abs() > 1e-8 * hn.norm() {
        hn /= hn[(2, 2)];
        hn = refine_lm(hn, &pairs, 1.0 / nf.scale, 1.0 / nt.scale).unwrap_or(hn);
    }
    let h = nt.inverse() * hn * nf.matrix();
    h.iter().all(|v| v.is_finite()).then_some(h)
}

type Pairs = [([f64; 2], [f64; 2])];
type Normal = (f64, SMatrix<f64, 8, 8>, SVector<f64, 8>);

/// Squared symmetric transfer error (in pixels: normalised residuals times `w_*`) of a
/// normalised homography with h33 = 1, and its Gauss-Newton normal equations in h11..h32.
fn symmetric_transfer(h: &Matrix3<f64>, pairs: &Pairs, w_from: f64, w_to: f64) -> Option<Normal> {
    let g = h.try_inverse()?;
    let (mut cost, mut jtj, mut jtr) = (0.0, SMatrix::zeros(), SVector::zeros());
    for &(a, b) in pairs {
        let (ah, bh) = (Vector3::new(a[0], a[1], 1.0), Vector3::new(b[0], b[1], 1.0));
        let (u, v) = (h * ah, g * bh);
        let (q, p) = (u.xy() / u.z, v.xy() / v.z);
        let (rq, rp) = (
            (q - Vector2::from(b)) * w_to,
            (p - Vector2::from(a)) * w_from,
        );
        let r = SVector::<f64, 4>::new(rq.x, rq.y, rp.x, rp.y);
        let mut j = SMatrix::<f64, 4, 8>::zeros();
        for k in 0..8 {
            let (i, c) = (k / 3, k % 3);
            // Forward: ∂u/∂h_ic = e_i·a_c. Backward: ∂(H⁻¹b)/∂h_ic = −G[:, i]·v_c.
            let du = ah[c] / u.z * w_to;
            match i {
                0 | 1 => j[(i, k)] = du,
                _ => (j[(0, k)], j[(1, k)]) = (-q.x * du, -q.y * du),
            }
            let dv = g.column(i) * -v[c];
            j[(2, k)] = (dv.x - p.x * dv.z) / v.z * w_from;
            j[(3, k)] = (dv.y - p.y * dv.z) / v.z * w_from;
        }
        cost += r.norm_squared();
        jtj += j.transpose() * j;
        jtr += j.transpose() * r;
    }
    (cost.is_finite() && jtj.iter().all(|v| v.is_finite())).then_some((cost, jtj, jtr))
}

/// Levenberg-Marquardt (Marquardt's diagonal scaling) from `h`.
fn refine_lm(mut h: Matrix3<f64>, pairs: &Pairs, w_from: f64, w_to: f64) -> Option<Matrix3<f64>> {
    let (mut cost, mut jtj, mut jtr) = symmetric_transfer(&h, pairs, w_from, w_to)?;
    let mut lambda = 1e-3;
    for _ in 0..LM_ITERATIONS {
        let mut gain = 0.0;
        while gain == 0.0 && lambda < 1e8 {
            let mut a = jtj;
            a.set_diagonal(&(jtj.diagonal() * (1.0 + lambda)));
            let step = a.cholesky().map(|ch| ch.solve(&-jtr));
            let mut cand = h;
            for (k, dk) in step.iter().flat_map(|s| s.iter().enumerate()) {
                cand[(k / 3, k % 3)] += dk;
            }
            match step.and_then(|_| symmetric_transfer(&cand, pairs, w_from, w_to)) {
                Some((c, j2, r2)) if c < cost => {
                    (gain, h, cost, jtj, jtr) = (cost - c, cand, c, j2, r2);
                    lambda = (lambda * 0.1).max(1e-12);
                }
                _ => lambda *= 10.0,
            }
        }
        if gain.is_nan() || gain <= 1e-12 * cost {
            break;
        }
    }
    Some(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: f64 = 640.0;
    const H: f64 = 480.0;

    /// Zoom 1.04, rotation 0.05 rad, translation and a mild perspective row.
    fn homography() -> Matrix3<f64> {
        let (s, c) = (0.05f64.sin() * 1.04, 0.05f64.cos() * 1.04);
        Matrix3::from_row_slice(&[c, -s, 12.5, s, c, -7.25, 2e-5, -3e-5, 1.0])
    }

    fn affine_parts() -> AffineParts {
        let (translation_px, scale) = ([-9.0, 4.5], [0.97, 1.02]);
        AffineParts {
            translation_px,
            rotation_rad: -0.08,
            scale,
            shear: 0.03,
        }
    }

    fn uniform(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn gauss(rng: &mut SplitMix64) -> f64 {
        let (u1, u2) = (uniform(rng, 0.0, 1.0), uniform(rng, 0.0, 1.0));
        (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    fn map(h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
        project(h, p).unwrap_or([f64::NAN; 2])
    }

    fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    /// `n` tracks under `h`, each an outlier with probability `outliers` (its `to` uniform in
    /// the image, at least 5 px off); inliers get Gaussian noise of `sigma_px` on `to`.
    fn scene(
        h: &Matrix3<f64>,
        n: usize,
        outliers: f64,
        sigma_px: f64,
    ) -> Vec<(Correspondence, bool)> {
        let mut rng = SplitMix64(n as u64);
        let mut out = Vec::new();
        for _ in 0..n {
            let from_px = [uniform(&mut rng, 0.0, W), uniform(&mut rng, 0.0, H)];
            let exact = map(h, from_px);
            let inlier = uniform(&mut rng, 0.0, 1.0) >= outliers;
            let mut to_px = exact.map(|v| v + sigma_px * gauss(&mut rng));
            while !inlier && dist(to_px, exact) <= 5.0 {
                to_px = [uniform(&mut rng, 0.0, W), uniform(&mut rng, 0.0, H)];
            }
            out.push((Correspondence { from_px, to_px }, inlier));
        }
        out
    }

    fn tracks(h: &Matrix3<f64>, n: usize) -> Vec<Correspondence> {
        scene(h, n, 0.0, 0.0).into_iter().map(|(c, _)| c).collect()
    }

    /// Largest and RMS distance between the fit's and the truth's image of a 33 x 25 grid, px.
    fn grid_error(fit: &MotionFit, h: &Matrix3<f64>) -> (f64, f64) {
        let (mut worst, mut sum2): (f64, f64) = (0.0, 0.0);
        for (i, j) in (0..=32).flat_map(|i| (0..=24).map(move |j| (i, j))) {
            let p = [W * f64::from(i) / 32.0, H * f64::from(j) / 24.0];
            let d = dist(fit.apply(p).unwrap_or([f64::NAN; 2]), map(h, p));
            assert!(d.is_finite(), "no image of {p:?}");
            (worst, sum2) = (worst.max(d), sum2 + d * d);
        }
        (worst, (sum2 / (33.0 * 25.0)).sqrt())
    }

    fn params(model: MotionModel) -> RansacParams {
        RansacParams {
            seed: 7,
            ..RansacParams::new(model)
        }
    }

    fn fit(pts: &[Correspondence], model: MotionModel) -> MotionFit {
        fit_motion(pts, &params(model)).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn recovers_an_exact_homography() {
        let h = homography();
        let f = fit(&tracks(&h, 100), MotionModel::Homography);
        assert!(f.inlier_count == 100 && f.rms_error_px < 1e-9, "{f:?}");
        assert!(grid_error(&f, &h).0 < 1e-9);
        let rel = (f.matrix - h).abs().max() / h.abs().max();
        assert!(rel < 1e-9, "matrix off by {rel:e}:\n{}", f.matrix);
        assert_eq!(f.decompose_affine(), None);
    }

    #[test]
    fn recovers_an_exact_affine_map_and_its_parts() {
        let h = affine_parts().to_matrix();
        let f = fit(&tracks(&h, 50), MotionModel::Affine);
        assert!(f.inlier_count == 50 && f.rms_error_px < 1e-9, "{f:?}");
        assert!(grid_error(&f, &h).0 < 1e-9);
        assert_eq!(f.matrix.row(2), Matrix3::identity().row(2));
        let (p, w) = (
            f.decompose_affine().unwrap_or_else(|| panic!("none")),
            affine_parts(),
        );
        let got = [
            p.translation_px[0],
            p.translation_px[1],
            p.rotation_rad,
            p.scale[0],
            p.scale[1],
        ];
        let want = [
            w.translation_px[0],
            w.translation_px[1],
            w.rotation_rad,
            w.scale[0],
            w.scale[1],
        ];
        for (g, w) in got
            .iter()
            .chain([&p.shear])
            .zip(want.iter().chain([&w.shear]))
        {
            assert!((g - w).abs() < 1e-9, "{p:?}");
        }
        let l = f
            .local_affine([100.0, 50.0])
            .unwrap_or_else(|| panic!("none"));
        assert!((l - f.matrix).abs().max() < 1e-12);
    }

    /// 1000 tracks, 30 % outliers, 0.3 px noise on each coordinate of the inliers' `to`: ~700
    /// inliers fix a homography to ~0.04 px RMS over the image, ~0.1 px at the corners (over 20
    /// seeds the worst grid RMS was 0.056 px and the worst point 0.21 px).
    fn check_noisy(model: MotionModel, h: &Matrix3<f64>) {
        let (pts, truth): (Vec<_>, Vec<_>) = scene(h, 1000, 0.3, 0.3).into_iter().unzip();
        let f = fit(&pts, model);
        let (worst, rms) = grid_error(&f, h);
        assert!(
            rms < 0.08 && worst < 0.25,
            "{model}: {rms} px RMS, {worst} px worst"
        );
        let (false_inliers, missed) = f
            .inliers
            .iter()
            .zip(&truth)
            .fold((0, 0), |(a, b), (&f, &t)| {
                (a + usize::from(f && !t), b + usize::from(!f && t))
            });
        // Outliers are > 5 px off; a 2-D 0.3 px Gaussian passes 1 px with p = e^(-1/0.18) = 0.4 %.
        assert!(
            false_inliers == 0 && missed <= 10,
            "{model}: {false_inliers} {missed}"
        );
        // E|e|² = 2σ², less the tail cut at 1 px.
        assert!(
            (0.36..0.46).contains(&f.rms_error_px),
            "{model}: rms {}",
            f.rms_error_px
        );
        assert!(f.iterations < 300, "{model}: {} iterations", f.iterations);
    }

    #[test]
    fn noisy_homography_with_30_percent_outliers() {
        check_noisy(MotionModel::Homography, &homography());
    }

    #[test]
    fn noisy_affine_with_30_percent_outliers() {
        check_noisy(MotionModel::Affine, &affine_parts().to_matrix());
    }

    fn pair(from_px: [f64; 2], to_px: [f64; 2]) -> Correspondence {
        Correspondence { from_px, to_px }
    }

    #[test]
    fn collinear_and_coincident_points_are_degenerate() {
        let line: Vec<_> = (0..40)
            .map(|i| f64::from(i) * 13.0)
            .map(|x| pair([x, 0.5 * x + 3.0], [x + 2.0, 0.5 * x + 1.0]))
            .collect();
        let two = [[0.0, 0.0], [50.0, 9.0]];
        let twice: Vec<_> = (0..30).map(|i| pair(two[i % 2], [1.0; 2])).collect();
        for model in [MotionModel::Affine, MotionModel::Homography] {
            for pts in [&line, &twice] {
                let want = MotionError::Degenerate {
                    model,
                    samples: 2000,
                };
                assert_eq!(fit_motion(pts, &params(model)), Err(want));
            }
        }
        // Three distinct points, repeated: an affine map, but no homography.
        let three = [[10.0, 10.0], [300.0, 40.0], [120.0, 400.0]];
        let a = affine_parts().to_matrix();
        let repeated: Vec<_> = (0..30)
            .map(|i| pair(three[i % 3], map(&a, three[i % 3])))
            .collect();
        let r = fit_motion(&repeated, &params(MotionModel::Homography));
        assert!(matches!(r, Err(MotionError::Degenerate { .. })), "{r:?}");
        assert!(fit_motion(&repeated, &params(MotionModel::Affine)).is_ok());
    }

    #[test]
    fn nearly_collinear_inliers_are_refused() {
        let mut rng = SplitMix64(5);
        let strip: Vec<_> = (0..60)
            .map(|i| [f64::from(i) * 10.0, 200.0 + 0.5 * gauss(&mut rng)])
            .map(|p| pair(p, [p[0] + 3.0, p[1] - 2.0]))
            .collect();
        let r = fit_motion(&strip, &params(MotionModel::Affine));
        assert!(
            matches!(r, Err(MotionError::ThinInliers { inliers: 60, .. })),
            "{r:?}"
        );
    }

    #[test]
    fn too_few_non_finite_and_bad_params_are_named() {
        let (model, mut pts) = (MotionModel::Homography, tracks(&homography(), 20));
        let r = fit_motion(&pts[..3], &params(model));
        let want = MotionError::TooFewCorrespondences {
            model,
            given: 3,
            needed: 4,
        };
        assert_eq!(r, Err(want));
        let r = fit_motion(&[], &params(MotionModel::Affine));
        assert!(matches!(
            r,
            Err(MotionError::TooFewCorrespondences {
                given: 0,
                needed: 3,
                ..
            })
        ));
        // Fewer than min_inliers: no consensus; allowed down to the sample size: exact.
        let r = fit_motion(&pts[..5], &params(model));
        assert!(matches!(
            r,
            Err(MotionError::NoConsensus {
                best_inliers: 5,
                needed: 8,
                ..
            })
        ));
        let few = RansacParams {
            min_inliers: 0,
            ..params(model)
        };
        let f = fit_motion(&pts[..4], &few).unwrap_or_else(|e| panic!("{e}"));
        assert!(f.inlier_count == 4 && f.rms_error_px < 1e-9);

        let good = pts.clone();
        (pts[7].to_px[1], pts[9].from_px[0]) = (f64::NAN, f64::INFINITY);
        let r = fit_motion(&pts, &params(model));
        assert_eq!(
            r,
            Err(MotionError::NonFinite {
                index: 7,
                field: "to_px[1]"
            })
        );
        let r = fit_motion(&pts[8..], &params(model));
        assert_eq!(
            r,
            Err(MotionError::NonFinite {
                index: 1,
                field: "from_px[0]"
            })
        );

        let with = |f: fn(&mut RansacParams)| {
            let mut p = params(model);
            f(&mut p);
            p
        };
        let bad = [
            (
                with(|p| p.inlier_threshold_px = -1.0),
                "inlier_threshold_px",
            ),
            (
                with(|p| p.inlier_threshold_px = f64::NAN),
                "inlier_threshold_px",
            ),
            (with(|p| p.confidence = 1.5), "confidence"),
            (with(|p| p.confidence = 0.0), "confidence"),
            (with(|p| p.max_iterations = 0), "max_iterations"),
        ];
        for (p, name) in bad {
            let r = fit_motion(&good, &p);
            assert!(matches!(&r, Err(MotionError::InvalidParams { field, .. }) if *field == name));
        }
    }

    #[test]
    fn random_tracks_have_no_consensus_and_huge_values_do_not_panic() {
        let pts: Vec<_> = scene(&homography(), 60, 1.0, 0.0)
            .into_iter()
            .map(|(c, _)| c)
            .collect();
        let r = fit_motion(&pts, &params(MotionModel::Homography));
        let Err(MotionError::NoConsensus {
            best_inliers,
            needed: 8,
            total: 60,
            iterations,
            ..
        }) = r
        else {
            panic!("{r:?}")
        };
        assert!((4..8).contains(&best_inliers) && iterations == 2000);
        let huge: Vec<_> = (0..20)
            .map(|i| 1e300 * f64::from(i % 5 + 1) * if i % 2 == 0 { 1.0 } else { -1.0 })
            .enumerate()
            .map(|(i, v)| pair([v, -v * 0.5], [v * 0.7, i as f64]))
            .collect();
        for model in [MotionModel::Affine, MotionModel::Homography] {
            assert!(fit_motion(&huge, &params(model)).is_err());
        }
    }

    #[test]
    fn same_seed_same_fit() {
        let pts: Vec<_> = scene(&homography(), 300, 0.4, 0.5)
            .into_iter()
            .map(|(c, _)| c)
            .collect();
        for model in [MotionModel::Affine, MotionModel::Homography] {
            let a = fit_motion(&pts, &params(model));
            assert!(a.is_ok());
            assert_eq!(a, fit_motion(&pts.clone(), &params(model)));
            let other = fit_motion(
                &pts,
                &RansacParams {
                    seed: 99,
                    ..params(model)
                },
            );
            assert!(other.is_ok_and(|f| f.iterations > 0));
        }
    }

    #[test]
    fn levenberg_marquardt_converges_to_the_exact_homography() {
        let (h, pts) = (homography(), tracks(&homography(), 40));
        let nf = Normaliser::fit(pts.iter().map(|c| c.from_px)).unwrap_or_else(|| panic!());
        let nt = Normaliser::fit(pts.iter().map(|c| c.to_px)).unwrap_or_else(|| panic!());
        let pairs: Vec<_> = pts
            .iter()
            .map(|c| (nf.apply(c.from_px), nt.apply(c.to_px)))
            .collect();
        let mut want = nt.matrix() * h * nf.inverse();
        want /= want[(2, 2)];
        let mut start = want;
        for (k, d) in [3e-3, -2e-3, 1e-2, 4e-3, 2e-3, -5e-3, 1e-3, -2e-3]
            .iter()
            .enumerate()
        {
            start[(k / 3, k % 3)] += d;
        }
        let (w_from, w_to) = (1.0 / nf.scale, 1.0 / nt.scale);
        let got = refine_lm(start, &pairs, w_from, w_to).unwrap_or_else(|| panic!("no LM"));
        assert!((got - want).abs().max() < 1e-10, "{got} vs {want}");
        let cost = symmetric_transfer(&got, &pairs, w_from, w_to).map(|n| n.0);
        assert!(cost.is_some_and(|c| c < 1e-18), "{cost:?}");
    }

    #[test]
    fn local_affine_is_the_derivative_and_the_horizon_has_no_image() {
        let (model, matrix) = (MotionModel::Homography, homography());
        let f = MotionFit {
            model,
            matrix,
            inliers: vec![],
            inlier_count: 0,
            rms_error_px: 0.0,
            iterations: 0,
        };
        let p = [400.0, 300.0];
        let l = f
            .local_affine(p)
            .unwrap_or_else(|| panic!("no local affine"));
        for d in [[1e-3, 0.0], [0.0, 1e-3], [-7e-4, 5e-4]] {
            let q = [p[0] + d[0], p[1] + d[1]];
            assert!(dist(map(&l, q), map(&matrix, q)) < 1e-9);
        }
        let parts = AffineParts::from_matrix(&l).unwrap_or_else(|| panic!("not affine"));
        assert!((parts.rotation_rad - 0.05).abs() < 0.01 && (parts.scale[0] - 1.04).abs() < 0.1);
        // w = 2e-5 x − 3e-5 y + 1 = 0 at x = 0, y = 1/3e-5.
        assert_eq!(f.apply([0.0, 1.0 / 3e-5]), None);
        assert!(f.apply([0.0, 1.0 / 3e-5 + 1.0]).is_some());
    }

    #[test]
    fn params_read_from_config() {
        let p: RansacParams = toml::from_str("model = \"affine\"\ninlier_threshold_px = 1.5\n")
            .unwrap_or_else(|e| panic!("{e}"));
        let want = RansacParams {
            inlier_threshold_px: 1.5,
            ..RansacParams::new(MotionModel::Affine)
        };
        assert_eq!(p, want);
        assert!(toml::from_str::<RansacParams>("treshold = 1.0\n").is_err());
    }
}
