//! Iterative pyramidal Lucas-Kanade (Bouguet's formulation, as OpenCV's `calcOpticalFlowPyrLK`).
//!
//! For each point, coarse to fine over the pyramid: the window of the previous image around
//! the point, sampled bilinearly at sub-pixel position with its Scharr gradients, gives the
//! spatial matrix `G = Σ [Ix² IxIy; IxIy Iy²]`. Gauss-Newton then moves the estimate in the
//! next image by `δ = G⁻¹ Σ (I − J) ∇I`, re-sampling `J` bilinearly at each step, until the
//! step is below `epsilon_px` or `max_iterations` are spent (a step that undoes the previous
//! one is halved and ends the level, OpenCV's oscillation test). The estimate passes to the
//! next finer level doubled. Levels above the finest stop at `COARSE_EPSILON_PX` (0.05 px of
//! that level) at the tightest: they only start the finer ones. The seed paper's 4 x 4 window
//! and the usual 21 x 21 are both plain `window_px` values; even windows are centred between
//! pixels.
//!
//! Window weights: by default the window's pixels are weighted by a Gaussian about its centre
//! (`window_sigma_fraction` of its side, 0.4: sigma 8.4 px for 21 px; `G` and the mismatch sums
//! carry the weight, and the eigenvalue test is per effective pixel, the weights' sum). A
//! window that straddles two motions then follows the one at its centre: on Middlebury this
//! lowers the mean error on every sequence (Urban2 1.72 -> 1.43 px) at the same cost.
//! `window_sigma_fraction: 0.0` gives equal weights, the seed paper's and OpenCV's algorithm.
//!
//! Gradients: the window is sampled one pixel wider all round and the Scharr 3 x 3
//! derivatives (`[3 10 3]` across, central difference along, / 32: DN per pixel) are taken on
//! the sample. Bilinear sampling and Scharr are both convolutions and commute, so this is what
//! sampling precomputed gradient images gives, for a third of the memory reads and no gradient
//! images to build. Window pixels whose sample falls outside the image get no gradient, so the
//! reflected border adds nothing (mirrored texture moves the other way).
//!
//! Blur: with `base_sigma_px` the finest level is blurred by a Gaussian before tracking (for
//! noisy frames; see [`DESCENT_BASE_SIGMA_PX`]). Affine: with `affine` the
//! finest level, once its translation has converged, goes on with Gauss-Newton steps of an
//! affine warp of the window linearised about that translation: the residual is modelled as
//! `J(x + d) − I(x) + ∇I · (δ + A x)` over the window offsets `x` (in half-windows), solved
//! for the step `δ` and the 2 x 2 `A` together (a 6 x 6 normal matrix, its affine diagonal
//! raised by a tenth of the translation's so that windows whose texture does not fix `A` do
//! not fit noise into it), and only `δ` is taken: the track is the window centre's.
//!
//! Each track gets a [`TrackStatus`] and an error: the mean absolute difference between the
//! two windows at the last Gauss-Newton position of the finest level (within `epsilon_px` of
//! the final one), DN. A point that starts or ends outside the image, sits on texture too weak
//! to fix it (smallest eigenvalue of `G` per window pixel below `min_eigenvalue`), or moves by
//! a non-finite or absurd amount is lost with that reason, never a NaN. With
//! `forward_backward_px` set, every tracked point is tracked back from the next image to the
//! previous one and lost when it returns farther than that from where it started.
//!
//! Speed: points are tracked level by level, and the memory of the point after next is read
//! ahead (its rows are a stride apart, which no hardware prefetcher follows). Windows are
//! sampled row by row into buffers padded to a multiple of 8 columns whose padding carries no
//! gradient, every sum is kept in 8 lanes, and on a CPU with AVX2 the kernel compiled for it
//! runs (checked at run time). `threads` shares the points among threads (the calling thread
//! takes the first share).

// Indices below run over the pyramid's levels (`levels` is at most their number) and the
// points' own vector; the window kernels are in `kernel`.
#![allow(clippy::indexing_slicing)]

use super::image::ImageError;
use super::pyramid::{Level, Pyramid};
use kernel::{LANES, Scratch, mismatch, place, round_up_lanes, sample_previous, touch_window};

/// Largest window side, pixels.
pub const MAX_WINDOW_PX: usize = 127;
/// The blur of the finest level ([`LkParams::base_sigma_px`]) for the simulated descent
/// camera's frames at 0.08 to 0.16 m per pixel (shot noise of 10 electrons per DN and 1 DN of
/// read noise), pixels. Measured (mean end-point error, 0 -> 0.8 px): the 1-megapixel pair of
/// `pinpoint bench flow` (21 px window) 0.104 -> 0.090 px; the 480 x 360 pair at 40 m (31 px)
/// 0.103 -> 0.100 px. 0.7 to 1.0 px do about as well; from 1.4 px the 40 m pair does worse
/// again (0.103 px at 1.4, 0.104 at 2). Not
/// for noise-free frames with fine texture: on Middlebury it costs Hydrangea 0.43 -> 0.77 px
/// and Urban3 1.57 -> 1.91 px. In the service's demo (256 x 256 at 1 Hz, 21 px) it lowers the
/// flow velocity's mean error (0.61 -> 0.52 %) but not its worst frames, and the filter
/// without Doppler does worse (1.72 -> 2.13 % of the speed), so the service does not blur.
pub const DESCENT_BASE_SIGMA_PX: f32 = 0.8;
/// Largest blur of the pyramid's finest level, pixels (its taps reach 12 pixels, inside the
/// narrowest border).
pub const MAX_BASE_SIGMA_PX: f32 = 4.0;
/// The stop of the Gauss-Newton steps at the levels above the finest, pixels of that level.
const COARSE_EPSILON_PX: f32 = 0.05;
/// A step longer than this (level pixels) means the solution ran away.
const MAX_STEP_PX: f32 = 1.0e4;

/// Tracker settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LkParams {
    /// Side of the square window, pixels (the paper's 4, the usual 21).
    pub window_px: usize,
    /// Pyramid levels, the image itself included (OpenCV's `maxLevel + 1`).
    pub levels: usize,
    /// Gauss-Newton steps per level at most.
    pub max_iterations: usize,
    /// A level ends when the step is shorter than this, pixels of that level.
    pub epsilon_px: f32,
    /// Smallest eigenvalue of `G` per window pixel below which a window has too little
    /// texture, (DN/px)². 0.1 is OpenCV's default `minEigThreshold` (1e-4) in these units.
    pub min_eigenvalue: f32,
    /// Forward-backward check: lose tracks that come back farther than this, pixels.
    pub forward_backward_px: Option<f32>,
    /// Threads the points are shared among (1: the calling thread alone); with 2 or more,
    /// [`pyramid_for`] also builds a large frame's level 1 beside its level 0.
    pub threads: usize,
    /// Weight of the window's pixels: a Gaussian about its centre with this sigma, as a
    /// fraction of the window's side (0.4: 8.4 px for 21 px), or 0 for equal weights (the seed
    /// paper's and OpenCV's). The centre weighs most, so a window straddling two motions
    /// follows the one at its centre.
    pub window_sigma_fraction: f32,
    /// Sigma of a Gaussian blur of the pyramid's finest level before tracking, pixels (0: no
    /// blur, OpenCV's pyramid; at most 4). It takes out a camera's white noise where the
    /// texture at the pixel scale is coarser: [`DESCENT_BASE_SIGMA_PX`] on the simulated
    /// descent frames. Off by default: the service's 256 x 256 camera does no better with it,
    /// and on noise-free images with fine texture it loses detail.
    pub base_sigma_px: f32,
    /// At the finest level, once the translation has converged, fit an affine warp of the
    /// window (zoom, rotation, shear and the translation) linearised about it; the track is
    /// still the displacement of the window's centre. A translation leaves a bias where the
    /// window's texture is off-centre and the motion changes across the window; the affine
    /// fit removes it, at the price of more noise, so it pays on wide windows (31 px on the
    /// simulated 40 m descent: 0.100 -> 0.089 px) and not on 21 px noisy ones (the 1 MP
    /// descent pair: 0.090 -> 0.091 px). Off by default (OpenCV's and the seed paper's model):
    /// in the service's demo the filter without Doppler does worse with it (1.72 -> 2.33 %).
    pub affine: bool,
}

impl Default for LkParams {
    fn default() -> Self {
        LkParams {
            window_px: 21,
            levels: 4,
            max_iterations: 30,
            epsilon_px: 0.01,
            min_eigenvalue: 0.1,
            forward_backward_px: None,
            threads: 1,
            window_sigma_fraction: 0.4,
            base_sigma_px: 0.0,
            affine: false,
        }
    }
}

impl LkParams {
    /// The Gaussian window weight's sigma, pixels (0: equal weights).
    pub fn window_sigma_px(&self) -> f32 {
        self.window_sigma_fraction * self.window_px as f32
    }

    /// The pyramid border these settings need, pixels.
    pub fn required_pad(&self) -> usize {
        // The widest read: the previous image's window a pixel wider each side, in lanes.
        round_up_lanes(self.window_px) + LANES + 4
    }

    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), FlowError> {
        let bad = |field: &'static str, value: String, expected: &'static str| {
            Err(FlowError::InvalidParam {
                field,
                value,
                expected,
            })
        };
        if !(2..=MAX_WINDOW_PX).contains(&self.window_px) {
            return bad("window_px", self.window_px.to_string(), "2 to 127 pixels");
        }
        if !(1..=12).contains(&self.levels) {
            return bad("levels", self.levels.to_string(), "1 to 12");
        }
        if !(1..=1000).contains(&self.max_iterations) {
            return bad(
                "max_iterations",
                self.max_iterations.to_string(),
                "1 to 1000",
            );
        }
        if !(self.epsilon_px.is_finite() && self.epsilon_px >= 0.0) {
            return bad(
                "epsilon_px",
                self.epsilon_px.to_string(),
                "finite and not negative",
            );
        }
        if !(self.min_eigenvalue.is_finite() && self.min_eigenvalue >= 0.0) {
            return bad(
                "min_eigenvalue",
                self.min_eigenvalue.to_string(),
                "finite and not negative",
            );
        }
        if !(self.window_sigma_fraction.is_finite() && self.window_sigma_fraction >= 0.0) {
            return bad(
                "window_sigma_fraction",
                self.window_sigma_fraction.to_string(),
                "finite and not negative (0: equal weights)",
            );
        }
        if !(self.base_sigma_px.is_finite()
            && (0.0..=MAX_BASE_SIGMA_PX).contains(&self.base_sigma_px))
        {
            return bad(
                "base_sigma_px",
                self.base_sigma_px.to_string(),
                "0 (no blur) to 4 pixels",
            );
        }
        if !(1..=64).contains(&self.threads) {
            return bad("threads", self.threads.to_string(), "1 to 64");
        }
        if let Some(fb) = self.forward_backward_px
            && !(fb.is_finite() && fb > 0.0)
        {
            return bad("forward_backward_px", fb.to_string(), "finite and positive");
        }
        Ok(())
    }
}

/// Why tracking cannot run at all (per-track trouble is a [`TrackStatus`] instead).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlowError {
    #[error("{field} is {value}: expected {expected}")]
    InvalidParam {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(
        "the {which} pyramid has {have} levels and a {pad}-pixel border; these settings need \
         {levels} levels (or the image's smallest) and a {need}-pixel border"
    )]
    PyramidMismatch {
        which: &'static str,
        have: usize,
        levels: usize,
        pad: usize,
        need: usize,
    },
    #[error(
        "the {which} pyramid's finest level is blurred by {have} px; these settings blur it by \
         {need} px (build it with `pyramid_for`)"
    )]
    PyramidSmoothing {
        which: &'static str,
        have: f32,
        need: f32,
    },
}

/// What became of a track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackStatus {
    /// Tracked: `to_px` is where the point is in the next image.
    Tracked,
    /// The start point is not finite or not inside the previous image.
    StartOutsideImage,
    /// The point left the next image (or its window left the border) at the finest level.
    LeftImage,
    /// Too little texture in the window to fix the motion.
    LowTexture,
    /// The solution ran away (non-finite or absurd step).
    Diverged,
    /// Tracked back, it returned farther than `forward_backward_px` from its start.
    ForwardBackward,
}

impl TrackStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            TrackStatus::Tracked => "tracked",
            TrackStatus::StartOutsideImage => "start_outside_image",
            TrackStatus::LeftImage => "left_image",
            TrackStatus::LowTexture => "low_texture",
            TrackStatus::Diverged => "diverged",
            TrackStatus::ForwardBackward => "forward_backward",
        }
    }
}

/// One tracked point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    /// Where the point is in the previous image, pixels.
    pub from_px: [f32; 2],
    /// Where it is in the next image, pixels; equal to `from_px` unless tracked.
    pub to_px: [f32; 2],
    pub status: TrackStatus,
    /// Mean absolute difference of the two windows at the final position, DN (0 unless
    /// tracked).
    pub error_dn: f32,
    /// How far the backward track returned from `from_px`, pixels, when checked.
    pub forward_backward_px: Option<f32>,
}

impl Track {
    pub fn is_tracked(&self) -> bool {
        self.status == TrackStatus::Tracked
    }

    /// The flow `(u, v)`, pixels, of a tracked point.
    pub fn flow_px(&self) -> Option<[f32; 2]> {
        self.is_tracked().then(|| {
            [
                self.to_px[0] - self.from_px[0],
                self.to_px[1] - self.from_px[1],
            ]
        })
    }

    fn lost(from_px: [f32; 2], status: TrackStatus) -> Self {
        Track {
            from_px,
            to_px: from_px,
            status,
            error_dn: 0.0,
            forward_backward_px: None,
        }
    }
}

/// Builds the pyramid `params` need for one frame (either image of a pair).
pub fn pyramid_for(image: &super::GrayImage, params: &LkParams) -> Pyramid {
    Pyramid::build(
        image,
        params.levels,
        params.required_pad(),
        params.base_sigma_px,
        params.threads,
    )
}

/// Tracks `points` from the `prev` image into the `next` one.
pub fn track(
    prev: &Pyramid,
    next: &Pyramid,
    points: &[[f32; 2]],
    params: &LkParams,
) -> Result<Vec<Track>, FlowError> {
    params.validate()?;
    check_pyramid("previous", prev, params)?;
    check_pyramid("next", next, params)?;
    let (w, h) = prev.size();
    let (nw, nh) = next.size();
    if (w, h) != (nw, nh) {
        return Err(ImageError::SizeMismatch {
            name_a: "previous image",
            width_a: w,
            height_a: h,
            name_b: "next image",
            width_b: nw,
            height_b: nh,
        }
        .into());
    }
    let threads = params
        .threads
        .min(points.len() / MIN_POINTS_PER_THREAD)
        .max(1);
    if threads == 1 {
        return Ok(track_dispatch(prev, next, points, params));
    }
    // Contiguous shares keep each thread's points near each other in the image.
    let share = points.len().div_ceil(threads);
    // The first share is tracked on this thread, the others on spawned ones.
    let (mine, others) = points.split_at(share.min(points.len()));
    let tracks = std::thread::scope(|scope| {
        let handles: Vec<_> = others
            .chunks(share)
            .map(|chunk| scope.spawn(move || track_dispatch(prev, next, chunk, params)))
            .collect();
        let mut all = Vec::with_capacity(points.len());
        all.extend(track_dispatch(prev, next, mine, params));
        for handle in handles {
            match handle.join() {
                Ok(part) => all.extend(part),
                Err(payload) => std::panic::resume_unwind(payload),
            }
        }
        all
    });
    Ok(tracks)
}

/// Below this many points per thread, splitting costs more than it saves.
const MIN_POINTS_PER_THREAD: usize = 64;

/// Runs [`track_all`] compiled for AVX2 where the CPU has it (twice the lanes of the SSE2
/// baseline), else as built.
fn track_dispatch(
    prev: &Pyramid,
    next: &Pyramid,
    points: &[[f32; 2]],
    params: &LkParams,
) -> Vec<Track> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[allow(unsafe_code)]
        // SAFETY: a `target_feature` function may only run on a CPU with those features, and
        // this CPU has AVX2 (checked just above). Nothing else is unsafe about it.
        return unsafe { track_all_avx2(prev, next, points, params) };
    }
    track_all(prev, next, points, params)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn track_all_avx2(
    prev: &Pyramid,
    next: &Pyramid,
    points: &[[f32; 2]],
    params: &LkParams,
) -> Vec<Track> {
    track_all(prev, next, points, params)
}

/// Tracks every point forward, then the tracked ones back when the check is on.
#[inline(always)]
fn track_all(prev: &Pyramid, next: &Pyramid, points: &[[f32; 2]], params: &LkParams) -> Vec<Track> {
    let mut scratch = Scratch::new(params.window_px, params.window_sigma_px());
    // Plain loops, no closures: a closure would not inherit the caller's target features.
    let mut tracks = track_many(prev, next, points, points, params, &mut scratch);
    if let Some(limit) = params.forward_backward_px {
        let mut ends = Vec::new();
        let mut starts = Vec::new();
        for t in &tracks {
            if t.is_tracked() {
                ends.push(t.to_px);
                starts.push(t.from_px);
            }
        }
        let back = track_many(next, prev, &ends, &starts, params, &mut scratch);
        let mut back = back.iter();
        for t in &mut tracks {
            if !t.is_tracked() {
                continue;
            }
            let Some(b) = back.next() else { break };
            let distance = if b.is_tracked() {
                let dx = b.to_px[0] - t.from_px[0];
                let dy = b.to_px[1] - t.from_px[1];
                (dx * dx + dy * dy).sqrt()
            } else {
                f32::INFINITY
            };
            t.forward_backward_px = distance.is_finite().then_some(distance);
            // A track that did not come back at all (infinite distance) fails too.
            if distance.is_nan() || distance > limit {
                t.status = TrackStatus::ForwardBackward;
            }
        }
    }
    tracks
}

fn check_pyramid(
    which: &'static str,
    pyramid: &Pyramid,
    params: &LkParams,
) -> Result<(), FlowError> {
    let have = pyramid.levels().len();
    // A pyramid stops early when the image gets too small; it cannot have more levels then.
    let smallest = pyramid
        .levels()
        .last()
        .is_some_and(|l| l.width() < 2 || l.height() < 2);
    let need = params.required_pad();
    if !((have >= params.levels || smallest) && pyramid.pad() >= need) {
        return Err(FlowError::PyramidMismatch {
            which,
            have,
            levels: params.levels,
            pad: pyramid.pad(),
            need,
        });
    }
    if pyramid.base_sigma_px() != params.base_sigma_px {
        return Err(FlowError::PyramidSmoothing {
            which,
            have: pyramid.base_sigma_px(),
            need: params.base_sigma_px,
        });
    }
    Ok(())
}

/// A point on its way down the pyramid.
#[derive(Clone, Copy)]
struct Progress {
    from: [f32; 2],
    /// The displacement from `from`, in the current level's pixels.
    shift: [f32; 2],
    lost: Option<TrackStatus>,
    /// Mean `|J − I|` at the last Gauss-Newton position of the finest level, DN.
    error_dn: f32,
}

/// Tracks every point of `from` (starting the search at the same index of `guess`, next-image
/// pixels) level by level: all points at the coarsest level, then all at the next, so that
/// each level's images stay in cache while it is worked on.
#[inline(always)]
fn track_many(
    prev: &Pyramid,
    next: &Pyramid,
    from: &[[f32; 2]],
    guess: &[[f32; 2]],
    params: &LkParams,
    scratch: &mut Scratch,
) -> Vec<Track> {
    let (w, h) = prev.size();
    let inside = |p: [f32; 2]| {
        p[0].is_finite()
            && p[1].is_finite()
            && p[0] >= 0.0
            && p[1] >= 0.0
            && p[0] <= (w - 1) as f32
            && p[1] <= (h - 1) as f32
    };
    let levels = prev.levels().len().min(next.levels().len());
    let top_scale = 1.0 / (1u32 << (levels - 1)) as f32;
    let mut progress = Vec::with_capacity(from.len());
    for (&p, &g) in from.iter().zip(guess) {
        let g = if g[0].is_finite() && g[1].is_finite() {
            g
        } else {
            p
        };
        progress.push(Progress {
            from: p,
            shift: [(g[0] - p[0]) * top_scale, (g[1] - p[1]) * top_scale],
            lost: (!inside(p)).then_some(TrackStatus::StartOutsideImage),
            error_dn: 0.0,
        });
    }
    let mut touched = 0u32;
    for level in (0..levels).rev() {
        let (lp, ln) = (&prev.levels()[level], &next.levels()[level]);
        let scale = 1.0 / (1u32 << level) as f32;
        for i in 0..progress.len() {
            // Start the next point's memory reads now: they then overlap this point's work.
            if let Some(q) = progress.get(i + PREFETCH_AHEAD)
                && q.lost.is_none()
            {
                let (x, y) = (q.from[0] * scale, q.from[1] * scale);
                touched ^= touch_window(lp, x, y, params.window_px + 2);
                touched ^= touch_window(ln, x + q.shift[0], y + q.shift[1], params.window_px);
            }
            let p = &mut progress[i];
            if p.lost.is_none() {
                refine_level(lp, ln, level, p, params, scratch);
            }
        }
    }
    std::hint::black_box(touched);
    let mut tracks = Vec::with_capacity(progress.len());
    for p in &progress {
        let to = [p.from[0] + p.shift[0], p.from[1] + p.shift[1]];
        let lost = match p.lost {
            Some(status) => Some(status),
            None if !(to[0].is_finite() && to[1].is_finite()) => Some(TrackStatus::Diverged),
            None if !inside(to) => Some(TrackStatus::LeftImage),
            None => None,
        };
        tracks.push(match lost {
            None => Track {
                from_px: p.from,
                to_px: to,
                status: TrackStatus::Tracked,
                error_dn: p.error_dn,
                forward_backward_px: None,
            },
            Some(status) => Track::lost(p.from, status),
        });
    }
    tracks
}

/// How many points ahead [`touch_window`] reads.
const PREFETCH_AHEAD: usize = 4;

/// One level of one point: Gauss-Newton from the estimate the coarser level passed down.
#[inline(always)]
fn refine_level(
    lp: &Level,
    ln: &Level,
    level: usize,
    p: &mut Progress,
    params: &LkParams,
    scratch: &mut Scratch,
) {
    let scale = 1.0 / (1u32 << level) as f32;
    let (px, py) = (p.from[0] * scale, p.from[1] * scale);
    let lw = scratch.lanes_width;
    let finest = level == 0;
    // A level that cannot be used passes the estimate on; at the finest level the point is lost.
    let skip = |p: &mut Progress, status| {
        if finest {
            p.lost = Some(status);
        } else {
            p.shift = [p.shift[0] * 2.0, p.shift[1] * 2.0];
        }
    };
    let affine = finest && params.affine;
    let sampled = if affine {
        sample_previous::<true>(lp, px, py, scratch)
    } else {
        sample_previous::<false>(lp, px, py, scratch)
    };
    let Some(([a11, a12, a22], moments)) = sampled else {
        return skip(p, TrackStatus::LeftImage);
    };
    let det = a11 * a22 - a12 * a12;
    let window_pixels = scratch.weight_sum;
    let min_eig =
        (a11 + a22 - ((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12).sqrt()) / (2.0 * window_pixels);
    if !(min_eig >= params.min_eigenvalue && det > f32::EPSILON * (a11 * a22).max(1.0)) {
        return skip(p, TrackStatus::LowTexture);
    }
    let inv_det = 1.0 / det;
    // The affine fit's normal matrix, factored; a window whose affine terms are not
    // determined falls back to the translation alone.
    // The affine fit's normal matrix, factored when the affine steps start; a window whose
    // texture does not fix the affine terms takes translation steps throughout.
    let mut normal = affine.then(|| moments.normal_matrix());
    let mut factor: Option<nalgebra::Cholesky<f64, nalgebra::U6>> = None;
    // The Gauss-Newton steps fit a translation until it converges, then (with the affine fit)
    // the affine warp from there.
    let mut affine_phase = false;
    let mut first_of_phase = 0;
    let mut shift = p.shift;
    let mut previous_step = [0.0f32; 2];
    let mut inside = false;
    // Coarser levels only start the finer ones: a looser stop there saves steps, and the
    // finest level converges to `epsilon_px` all the same.
    let epsilon = if finest {
        params.epsilon_px
    } else {
        params.epsilon_px.max(COARSE_EPSILON_PX)
    };
    for iteration in 0..params.max_iterations {
        let Some(at_next) = place(ln, px + shift[0], py + shift[1], params.window_px, lw) else {
            inside = false;
            break;
        };
        inside = true;
        let step = if let Some(l) = factor.as_ref().filter(|_| affine_phase) {
            let [b1, b2, c1, c2, c3, c4, error] = mismatch::<true, true>(ln, at_next, scratch);
            p.error_dn = error;
            let b = [b1, b2, c1, c2, c3, c4].map(f64::from);
            let x = l.solve(&nalgebra::Vector6::from_column_slice(&b));
            [-x[0] as f32, -x[1] as f32]
        } else {
            let [b1, b2, .., error] = if finest {
                mismatch::<true, false>(ln, at_next, scratch)
            } else {
                mismatch::<false, false>(ln, at_next, scratch)
            };
            p.error_dn = error;
            [
                (a12 * b2 - a22 * b1) * inv_det,
                (a12 * b1 - a11 * b2) * inv_det,
            ]
        };
        if !(step[0].abs() < MAX_STEP_PX && step[1].abs() < MAX_STEP_PX) {
            p.lost = Some(TrackStatus::Diverged);
            return;
        }
        shift = [shift[0] + step[0], shift[1] + step[1]];
        let converged = step[0] * step[0] + step[1] * step[1] <= epsilon * epsilon;
        let oscillating = !converged
            && iteration > first_of_phase
            && (step[0] + previous_step[0]).abs() < 0.01
            && (step[1] + previous_step[1]).abs() < 0.01;
        if oscillating {
            // Oscillating about the optimum: settle in the middle.
            shift = [shift[0] - step[0] * 0.5, shift[1] - step[1] * 0.5];
        }
        if converged || oscillating {
            // The translation has converged: the affine fit, if asked, starts from there (its
            // first step is most of its correction), else the level is done.
            factor = match normal.take() {
                Some(h) if !affine_phase => cholesky6(&h),
                _ => None,
            };
            if factor.is_none() {
                break;
            }
            affine_phase = true;
            first_of_phase = iteration + 1;
        }
        previous_step = step;
    }
    if finest {
        p.shift = shift;
        let fits = place(ln, px + shift[0], py + shift[1], params.window_px, lw).is_some();
        if !(inside && fits) {
            p.lost = Some(TrackStatus::LeftImage);
        }
    } else {
        p.shift = [shift[0] * 2.0, shift[1] * 2.0];
    }
}

/// The least ridge on the affine unknowns' diagonal, as a fraction of the translation's mean
/// diagonal: it keeps a window whose texture does not fix the affine terms (a blob at its
/// centre, a flat patch with an edge) from fitting noise into them. At 0.03, Middlebury's
/// RubberWhale, Venus and Yosemite (wide weak-texture areas) lost 0.2 to 0.9 px of mean error.
const AFFINE_RIDGE_FRACTION: f64 = 0.1;

/// The Cholesky factorisation of the affine fit's normal matrix with its ridge, or `None`
/// when it is not positive definite.
fn cholesky6(h: &[[f64; 6]; 6]) -> Option<nalgebra::Cholesky<f64, nalgebra::U6>> {
    let ridge = AFFINE_RIDGE_FRACTION * 0.5 * (h[0][0] + h[1][1]);
    let m = nalgebra::Matrix6::from_fn(|i, j| {
        let diagonal = if i == j && i >= 2 { ridge } else { 0.0 };
        h[i][j] + diagonal
    });
    m.cholesky()
}

mod kernel;
#[cfg(test)]
mod tests;
