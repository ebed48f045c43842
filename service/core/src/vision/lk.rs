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
//! Gradients: the window is sampled one pixel wider all round and the Scharr 3 x 3
//! derivatives (`[3 10 3]` across, central difference along, / 32: DN per pixel) are taken on
//! the sample. Bilinear sampling and Scharr are both convolutions and commute, so this is what
//! sampling precomputed gradient images gives, for a third of the memory reads and no gradient
//! images to build. Window pixels whose sample falls outside the image get no gradient, so the
//! reflected border adds nothing (mirrored texture moves the other way).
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
//! runs (checked at run time). `threads` shares the points among threads.

// Numeric kernel: windows index scratch buffers sized in `Scratch::new`, and padded pyramid
// rows whose extent is checked once per window by `window_fits`.
#![allow(clippy::indexing_slicing)]

use super::image::ImageError;
use super::pyramid::{Level, Pyramid};

/// Largest window side, pixels.
pub const MAX_WINDOW_PX: usize = 127;
/// The stop of the Gauss-Newton steps at the levels above the finest, pixels of that level.
const COARSE_EPSILON_PX: f32 = 0.05;
/// A step longer than this (level pixels) means the solution ran away.
const MAX_STEP_PX: f32 = 1.0e4;
const LANES: usize = 8;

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
    /// Threads the points are shared among (1: the calling thread alone).
    pub threads: usize,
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
        }
    }
}

impl LkParams {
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
    Pyramid::new(image, params.levels, params.required_pad())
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
    let tracks = std::thread::scope(|scope| {
        let handles: Vec<_> = points
            .chunks(share)
            .map(|chunk| scope.spawn(move || track_dispatch(prev, next, chunk, params)))
            .collect();
        let mut all = Vec::with_capacity(points.len());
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
    let mut scratch = Scratch::new(params.window_px);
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
    if (have >= params.levels || smallest) && pyramid.pad() >= need {
        return Ok(());
    }
    Err(FlowError::PyramidMismatch {
        which,
        have,
        levels: params.levels,
        pad: pyramid.pad(),
        need,
    })
}

fn round_up_lanes(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// Window buffers, `window` rows of `lanes_width` values.
struct Scratch {
    window: usize,
    lanes_width: usize,
    /// Row length of `extended`: the window and a column each side, rounded up to lanes.
    extended_width: usize,
    /// The previous image's window one pixel wider all round, `window + 2` rows.
    extended: Vec<f32>,
    image: Vec<f32>,
    grad_x: Vec<f32>,
    grad_y: Vec<f32>,
    /// 1 for the window's columns, 0 for the padding after them.
    column_mask: Vec<f32>,
    /// One row of the next image's window.
    next: Vec<f32>,
    /// 1 for the window's own columns, 0 for the padding after them.
    window_mask: Vec<f32>,
}

impl Scratch {
    fn new(window: usize) -> Self {
        let lanes_width = round_up_lanes(window);
        let n = lanes_width * window;
        let extended_width = lanes_width + LANES;
        Scratch {
            window,
            lanes_width,
            extended_width,
            extended: vec![0.0; extended_width * (window + 2)],
            image: vec![0.0; n],
            grad_x: vec![0.0; n],
            grad_y: vec![0.0; n],
            column_mask: (0..lanes_width)
                .map(|c| if c < window { 1.0 } else { 0.0 })
                .collect(),
            next: vec![0.0; lanes_width],
            window_mask: (0..lanes_width)
                .map(|c| if c < window { 1.0 } else { 0.0 })
                .collect(),
        }
    }
}

/// Integer top-left corner and bilinear weights of a window whose centre is at `(x, y)`.
#[derive(Clone, Copy)]
struct Placement {
    /// Offset of the window's top-left sample in the padded buffer.
    base: usize,
    weights: [f32; 4],
}

/// Where the window of side `window` centred at `(x, y)` (level pixels) starts in `level`'s
/// padded buffer, or `None` when it would read outside the border.
#[inline(always)]
fn place(level: &Level, x: f32, y: f32, window: usize, lanes_width: usize) -> Option<Placement> {
    let half = (window as f32 - 1.0) * 0.5;
    let (left, top) = (x - half, y - half);
    if !(left.is_finite() && top.is_finite()) {
        return None;
    }
    let (fl, ft) = (left.floor(), top.floor());
    let pad = level.pad() as f32;
    let (col, row) = (fl + pad, ft + pad);
    // Reads columns col..=col + lanes_width and rows row..=row + window.
    let max_col = (level.stride() - lanes_width - 1) as f32;
    let max_row = (level.image().len() / level.stride() - window - 1) as f32;
    if col < 0.0 || row < 0.0 || col > max_col || row > max_row {
        return None;
    }
    let (ax, ay) = (left - fl, top - ft);
    Some(Placement {
        base: row as usize * level.stride() + col as usize,
        weights: [
            (1.0 - ax) * (1.0 - ay),
            ax * (1.0 - ay),
            (1.0 - ax) * ay,
            ax * ay,
        ],
    })
}

type Lanes = [f32; LANES];
const ZERO_LANES: Lanes = [0.0; LANES];

/// A chunk of `LANES` values as an array (chunks from `chunks_exact(LANES)` always are).
#[inline(always)]
fn lanes(chunk: &[f32]) -> &Lanes {
    chunk.try_into().unwrap_or(&ZERO_LANES)
}

/// Bilinear samples of one window row into `out` (a multiple of `LANES` long), from the two
/// source rows around it (`out.len() + 1` values each, from the window's left column).
#[inline(always)]
fn bilinear_row(top: &[f32], bottom: &[f32], w: [f32; 4], out: &mut [f32]) {
    let n = out.len();
    let (t0, t1, b0, b1) = (&top[..n], &top[1..=n], &bottom[..n], &bottom[1..=n]);
    let sources = t0
        .chunks_exact(LANES)
        .zip(t1.chunks_exact(LANES))
        .zip(b0.chunks_exact(LANES).zip(b1.chunks_exact(LANES)));
    for (o, ((t0, t1), (b0, b1))) in out.chunks_exact_mut(LANES).zip(sources) {
        let (t0, t1, b0, b1) = (lanes(t0), lanes(t1), lanes(b0), lanes(b1));
        let mut v = ZERO_LANES;
        for l in 0..LANES {
            v[l] = w[0] * t0[l] + w[1] * t1[l] + w[2] * b0[l] + w[3] * b1[l];
        }
        o.copy_from_slice(&v);
    }
}

/// The two padded-buffer rows a window row samples from: `lanes_width + 1` values each.
#[inline(always)]
fn source_rows(buf: &[f32], top: usize, stride: usize, lanes_width: usize) -> (&[f32], &[f32]) {
    (
        &buf[top..top + lanes_width + 1],
        &buf[top + stride..top + stride + lanes_width + 1],
    )
}

/// Samples the previous image's window centred at `(x, y)` (level pixels) into `scratch`: its
/// values and their Scharr gradients. The gradients are taken on a bilinear sample one pixel
/// wider all round, which equals sampling precomputed gradient images bilinearly (both are
/// convolutions, and they commute) but reads one image instead of three. Gradients at sample
/// positions outside the image are 0, so the part of a window past the edge adds nothing.
/// Returns the sums of `G` (`[Σ Ix², Σ IxIy, Σ Iy²]`), or `None` when the window does not fit
/// in the level's border.
#[inline(always)]
fn sample_previous(level: &Level, x: f32, y: f32, scratch: &mut Scratch) -> Option<[f32; 3]> {
    let (window, lw, ew) = (scratch.window, scratch.lanes_width, scratch.extended_width);
    let at = place(level, x, y, window + 2, ew)?;
    let stride = level.stride();
    for r in 0..window + 2 {
        let (a, b) = source_rows(level.image(), at.base + r * stride, stride, ew);
        bilinear_row(
            a,
            b,
            at.weights,
            &mut scratch.extended[r * ew..(r + 1) * ew],
        );
    }
    // Which window columns and rows sample inside the image.
    let half = (window as f32 - 1.0) * 0.5;
    let (left, top) = (x - half, y - half);
    let (w, h) = (level.width() as f32, level.height() as f32);
    for (c, m) in scratch.column_mask.iter_mut().enumerate() {
        let xs = left + c as f32;
        *m = if c < window && xs >= 0.0 && xs <= w - 1.0 {
            1.0
        } else {
            0.0
        };
    }
    let mut g = [ZERO_LANES; 3];
    const SCALE: f32 = 1.0 / 32.0;
    for r in 0..window {
        let ys = top + r as f32;
        let row_weight = if ys >= 0.0 && ys <= h - 1.0 {
            SCALE
        } else {
            0.0
        };
        let e0 = &scratch.extended[r * ew..(r + 1) * ew];
        let e1 = &scratch.extended[(r + 1) * ew..(r + 2) * ew];
        let e2 = &scratch.extended[(r + 2) * ew..(r + 3) * ew];
        let out = r * lw..(r + 1) * lw;
        let (i_row, gx_row, gy_row) = (
            &mut scratch.image[out.clone()],
            &mut scratch.grad_x[out.clone()],
            &mut scratch.grad_y[out],
        );
        let columns = i_row
            .chunks_exact_mut(LANES)
            .zip(gx_row.chunks_exact_mut(LANES))
            .zip(gy_row.chunks_exact_mut(LANES))
            .zip(scratch.column_mask.chunks_exact(LANES));
        for (k, (((i_out, gx_out), gy_out), mask)) in columns.enumerate() {
            let c = k * LANES;
            let (a0, a1, a2) = (
                lanes(&e0[c..c + LANES]),
                lanes(&e0[c + 1..c + 1 + LANES]),
                lanes(&e0[c + 2..c + 2 + LANES]),
            );
            let (b0, b1, b2) = (
                lanes(&e1[c..c + LANES]),
                lanes(&e1[c + 1..c + 1 + LANES]),
                lanes(&e1[c + 2..c + 2 + LANES]),
            );
            let (c0, c1, c2) = (
                lanes(&e2[c..c + LANES]),
                lanes(&e2[c + 1..c + 1 + LANES]),
                lanes(&e2[c + 2..c + 2 + LANES]),
            );
            let mask = lanes(mask);
            let (mut iv, mut gx, mut gy) = (ZERO_LANES, ZERO_LANES, ZERO_LANES);
            for l in 0..LANES {
                iv[l] = b1[l];
                let m = mask[l] * row_weight;
                gx[l] = m * (3.0 * (a2[l] + c2[l] - a0[l] - c0[l]) + 10.0 * (b2[l] - b0[l]));
                gy[l] = m * (3.0 * (c0[l] + c2[l] - a0[l] - a2[l]) + 10.0 * (c1[l] - a1[l]));
                g[0][l] += gx[l] * gx[l];
                g[1][l] += gx[l] * gy[l];
                g[2][l] += gy[l] * gy[l];
            }
            i_out.copy_from_slice(&iv);
            gx_out.copy_from_slice(&gx);
            gy_out.copy_from_slice(&gy);
        }
    }
    Some(g.map(|lanes| lanes.iter().sum()))
}

/// `Σ (J − I) ∇I` for the next image's window at `at`, and with `ERROR` the mean `|J − I|`
/// over the window's own columns (else 0).
#[inline(always)]
fn mismatch<const ERROR: bool>(level: &Level, at: Placement, scratch: &mut Scratch) -> [f32; 3] {
    let (stride, lw) = (level.stride(), scratch.lanes_width);
    let mut b = [ZERO_LANES; 3];
    for r in 0..scratch.window {
        let (j0, j1) = source_rows(level.image(), at.base + r * stride, stride, lw);
        let j = &mut scratch.next[..lw];
        bilinear_row(j0, j1, at.weights, j);
        let out = r * lw..(r + 1) * lw;
        let rows = scratch.image[out.clone()]
            .chunks_exact(LANES)
            .zip(scratch.grad_x[out.clone()].chunks_exact(LANES))
            .zip(scratch.grad_y[out].chunks_exact(LANES))
            .zip(scratch.window_mask.chunks_exact(LANES));
        for (j, (((i, gx), gy), mask)) in j.chunks_exact(LANES).zip(rows) {
            let (j, i, gx, gy, mask) = (lanes(j), lanes(i), lanes(gx), lanes(gy), lanes(mask));
            for l in 0..LANES {
                let d = j[l] - i[l];
                b[0][l] += d * gx[l];
                b[1][l] += d * gy[l];
                if ERROR {
                    b[2][l] += d.abs() * mask[l];
                }
            }
        }
    }
    let [b1, b2, e] = b.map(|lanes| lanes.iter().sum::<f32>());
    [b1, b2, e / (scratch.window * scratch.window) as f32]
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

/// Reads one value at each end of every row of the window at `(x, y)`, so that its cache
/// lines are on their way before the window is sampled: the rows are a stride apart, which the
/// hardware prefetcher does not follow, and reading them all at once lets the misses overlap.
/// Returns a value to keep the reads from being removed.
#[inline(always)]
fn touch_window(level: &Level, x: f32, y: f32, window: usize) -> u32 {
    let lw = round_up_lanes(window);
    let Some(at) = place(level, x, y, window, lw) else {
        return 0;
    };
    let stride = level.stride();
    let mut acc = 0u32;
    for r in 0..=window {
        let (a, b) = (at.base + r * stride, at.base + r * stride + lw);
        acc ^= level.image()[a].to_bits() ^ level.image()[b].to_bits();
    }
    acc
}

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
    let Some([a11, a12, a22]) = sample_previous(lp, px, py, scratch) else {
        return skip(p, TrackStatus::LeftImage);
    };
    let det = a11 * a22 - a12 * a12;
    let window_pixels = (params.window_px * params.window_px) as f32;
    let min_eig =
        (a11 + a22 - ((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12).sqrt()) / (2.0 * window_pixels);
    if !(min_eig >= params.min_eigenvalue && det > f32::EPSILON * (a11 * a22).max(1.0)) {
        return skip(p, TrackStatus::LowTexture);
    }
    let inv_det = 1.0 / det;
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
        let [b1, b2, error] = if finest {
            mismatch::<true>(ln, at_next, scratch)
        } else {
            mismatch::<false>(ln, at_next, scratch)
        };
        p.error_dn = error;
        let step = [
            (a12 * b2 - a22 * b1) * inv_det,
            (a12 * b1 - a11 * b2) * inv_det,
        ];
        if !(step[0].abs() < MAX_STEP_PX && step[1].abs() < MAX_STEP_PX) {
            p.lost = Some(TrackStatus::Diverged);
            return;
        }
        shift = [shift[0] + step[0], shift[1] + step[1]];
        if step[0] * step[0] + step[1] * step[1] <= epsilon * epsilon {
            break;
        }
        if iteration > 0
            && (step[0] + previous_step[0]).abs() < 0.01
            && (step[1] + previous_step[1]).abs() < 0.01
        {
            // Oscillating about the optimum: settle in the middle.
            shift = [shift[0] - step[0] * 0.5, shift[1] - step[1] * 0.5];
            break;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::GrayImage;

    /// A smooth texture shifted by `(dx, dy)`: value at `(x - dx, y - dy)`.
    fn texture(w: usize, h: usize, dx: f32, dy: f32) -> GrayImage {
        let data = (0..h)
            .flat_map(|y| {
                (0..w).map(move |x| {
                    let (x, y) = (x as f32 - dx, y as f32 - dy);
                    128.0
                        + 40.0 * (0.21 * x + 0.1 * y).sin()
                        + 30.0 * (0.13 * y - 0.05 * x).cos()
                        + 20.0 * (0.31 * x * 0.7 + 0.27 * y).sin()
                })
            })
            .collect();
        GrayImage::new("texture", w, h, data).expect("valid")
    }

    fn run(a: &GrayImage, b: &GrayImage, points: &[[f32; 2]], params: &LkParams) -> Vec<Track> {
        track(
            &pyramid_for(a, params),
            &pyramid_for(b, params),
            points,
            params,
        )
        .expect("runs")
    }

    #[test]
    fn sub_pixel_and_large_shifts_are_recovered() {
        let (w, h) = (160, 120);
        let a = texture(w, h, 0.0, 0.0);
        let points = crate::vision::features::grid_points(w, h, 20);
        for &(dx, dy) in &[(0.3f32, -0.45f32), (7.6, 4.2), (-12.3, 9.7)] {
            let b = texture(w, h, dx, dy);
            for window_px in [21, 4] {
                let params = LkParams {
                    window_px,
                    ..LkParams::default()
                };
                let tracks = run(&a, &b, &points, &params);
                let inner: Vec<_> = tracks
                    .iter()
                    .filter(|t| {
                        t.from_px[0] > 25.0
                            && t.from_px[0] < (w - 25) as f32
                            && t.from_px[1] > 25.0
                            && t.from_px[1] < (h - 25) as f32
                    })
                    .collect();
                assert!(!inner.is_empty());
                for t in inner {
                    let [u, v] = t.flow_px().expect("tracked");
                    let err = ((u - dx).powi(2) + (v - dy).powi(2)).sqrt();
                    let limit = if window_px == 21 { 0.05 } else { 0.3 };
                    assert!(
                        err < limit,
                        "window {window_px} shift ({dx},{dy}): {t:?} err {err}"
                    );
                }
            }
        }
    }

    #[test]
    fn flat_images_and_points_outside_are_lost_with_a_reason() {
        let flat = GrayImage::new("flat", 64, 64, vec![90.0; 64 * 64]).expect("valid");
        let params = LkParams::default();
        let tracks = run(
            &flat,
            &flat,
            &[[32.0, 32.0], [-1.0, 5.0], [f32::NAN, 3.0]],
            &params,
        );
        let statuses: Vec<_> = tracks.iter().map(|t| t.status).collect();
        assert_eq!(
            statuses,
            vec![
                TrackStatus::LowTexture,
                TrackStatus::StartOutsideImage,
                TrackStatus::StartOutsideImage
            ]
        );
        for t in &tracks {
            assert!(
                t.to_px
                    .iter()
                    .all(|v| v.is_finite() || v.is_nan() && t.from_px[0].is_nan())
            );
            assert!(t.flow_px().is_none());
        }
    }

    #[test]
    fn points_that_leave_the_image_are_lost() {
        let (w, h) = (120, 90);
        let a = texture(w, h, 0.0, 0.0);
        let b = texture(w, h, 9.0, 0.0);
        let tracks = run(&a, &b, &[[115.0, 45.0], [60.0, 45.0]], &LkParams::default());
        assert_eq!(tracks[0].status, TrackStatus::LeftImage, "{:?}", tracks[0]);
        assert!(tracks[1].is_tracked());
    }

    #[test]
    fn forward_backward_check_catches_an_occluded_patch() {
        let (w, h) = (160, 120);
        let a = texture(w, h, 0.0, 0.0);
        let mut b_data = texture(w, h, 2.0, 1.0).data().to_vec();
        // Paint a different texture over one region of the second frame.
        for y in 40..80 {
            for x in 60..100 {
                b_data[y * w + x] = 128.0 + 60.0 * ((x * 7 + y * 13) as f32 * 0.37).sin();
            }
        }
        let b = GrayImage::new("b", w, h, b_data).expect("valid");
        let params = LkParams {
            forward_backward_px: Some(0.5),
            ..LkParams::default()
        };
        let tracks = run(&a, &b, &[[80.0, 60.0], [30.0, 30.0]], &params);
        assert_ne!(tracks[0].status, TrackStatus::Tracked, "{:?}", tracks[0]);
        assert!(tracks[1].is_tracked(), "{:?}", tracks[1]);
        assert!(tracks[1].forward_backward_px.expect("checked") < 0.05);
    }

    #[test]
    fn mismatched_inputs_are_errors() {
        let a = texture(64, 48, 0.0, 0.0);
        let b = texture(48, 64, 0.0, 0.0);
        let params = LkParams::default();
        let err = track(
            &pyramid_for(&a, &params),
            &pyramid_for(&b, &params),
            &[],
            &params,
        )
        .expect_err("sizes differ");
        assert!(err.to_string().contains("differ in size"), "{err}");
        let bad = LkParams {
            window_px: 1,
            ..LkParams::default()
        };
        let err = track(
            &pyramid_for(&a, &params),
            &pyramid_for(&a, &params),
            &[],
            &bad,
        )
        .expect_err("bad window");
        assert!(err.to_string().starts_with("window_px is 1"), "{err}");
        let thin = Pyramid::new(&a, 4, 4);
        let err = track(&thin, &pyramid_for(&a, &params), &[], &params).expect_err("thin");
        assert!(err.to_string().contains("border"), "{err}");
    }
}
