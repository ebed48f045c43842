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
mod tests;
