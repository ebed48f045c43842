//! The window kernels of [`super`]: bilinear sampling of pyramid rows into lane-padded
//! buffers, the previous image's window with its Scharr gradients, the Gauss-Newton mismatch
//! sums, and the read-ahead of a window's memory.

// Numeric kernel: windows index scratch buffers sized in `Scratch::new`, and padded pyramid
// rows whose extent is checked once per window by `place`.
#![allow(clippy::indexing_slicing)]

use super::super::pyramid::Level;

/// Values per lane group: one AVX register of f32, two SSE ones.
pub(super) const LANES: usize = 8;

pub(super) fn round_up_lanes(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// Window buffers, `window` rows of `lanes_width` values.
pub(super) struct Scratch {
    pub(super) window: usize,
    pub(super) lanes_width: usize,
    /// Row length of `extended`: the window and a column each side, rounded up to lanes.
    pub(super) extended_width: usize,
    /// The previous image's window one pixel wider all round, `window + 2` rows.
    pub(super) extended: Vec<f32>,
    pub(super) image: Vec<f32>,
    pub(super) grad_x: Vec<f32>,
    pub(super) grad_y: Vec<f32>,
    /// 1 for the window's columns, 0 for the padding after them.
    pub(super) column_mask: Vec<f32>,
    /// The window's pixel weights, `window` rows of `lanes_width` (the padding's are
    /// irrelevant: it has no gradient).
    pub(super) weights: Vec<f32>,
    /// Their sum over the window: its effective number of pixels.
    pub(super) weight_sum: f32,
    /// With the affine fit: `grad_x` and `grad_y` times the column's offset from the
    /// window's centre (in units of [`Scratch::offset_unit`]).
    pub(super) grad_x_ox: Vec<f32>,
    pub(super) grad_y_ox: Vec<f32>,
    /// Each column's offset from the window's centre, in units of `offset_unit` (0 for the
    /// padding).
    pub(super) column_offset: Vec<f32>,
    /// Pixels per unit of the offsets the affine fit uses: half the window (at least 1), so
    /// that its unknowns are pixels of displacement at the window's edge.
    pub(super) offset_unit: f32,
    /// One row of the next image's window.
    pub(super) next: Vec<f32>,
    /// 1 for the window's own columns, 0 for the padding after them.
    pub(super) window_mask: Vec<f32>,
}

impl Scratch {
    pub(super) fn new(window: usize, sigma_px: f32) -> Self {
        let lanes_width = round_up_lanes(window);
        let n = lanes_width * window;
        // Separable weights: a Gaussian of `sigma_px` about the window's centre, or 1.
        let half = (window as f32 - 1.0) * 0.5;
        let weight = |i: usize| {
            if sigma_px > 0.0 {
                (-(i as f32 - half).powi(2) / (2.0 * sigma_px * sigma_px)).exp()
            } else {
                1.0
            }
        };
        let weight_sum: f32 = (0..window).map(weight).sum::<f32>().powi(2);
        let extended_width = lanes_width + LANES;
        let offset_unit = half.max(1.0);
        Scratch {
            window,
            lanes_width,
            extended_width,
            extended: vec![0.0; extended_width * (window + 2)],
            image: vec![0.0; n],
            grad_x: vec![0.0; n],
            grad_y: vec![0.0; n],
            weight_sum,
            weights: (0..window * lanes_width)
                .map(|k| weight(k / lanes_width) * weight(k % lanes_width))
                .collect(),
            column_mask: (0..lanes_width)
                .map(|c| if c < window { 1.0 } else { 0.0 })
                .collect(),
            grad_x_ox: vec![0.0; n],
            grad_y_ox: vec![0.0; n],
            column_offset: (0..lanes_width)
                .map(|c| {
                    if c < window {
                        (c as f32 - half) / offset_unit
                    } else {
                        0.0
                    }
                })
                .collect(),
            offset_unit,
            next: vec![0.0; lanes_width],
            window_mask: (0..lanes_width)
                .map(|c| if c < window { 1.0 } else { 0.0 })
                .collect(),
        }
    }
}

/// Integer top-left corner and bilinear weights of a window whose centre is at `(x, y)`.
#[derive(Clone, Copy)]
pub(super) struct Placement {
    /// Offset of the window's top-left sample in the padded buffer.
    pub(super) base: usize,
    pub(super) weights: [f32; 4],
}

/// Where the window of side `window` centred at `(x, y)` (level pixels) starts in `level`'s
/// padded buffer, or `None` when it would read outside the border.
#[inline(always)]
pub(super) fn place(
    level: &Level,
    x: f32,
    y: f32,
    window: usize,
    lanes_width: usize,
) -> Option<Placement> {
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

pub(super) type Lanes = [f32; LANES];
pub(super) const ZERO_LANES: Lanes = [0.0; LANES];

/// A chunk of `LANES` values as an array (chunks from `chunks_exact(LANES)` always are).
#[inline(always)]
pub(super) fn lanes(chunk: &[f32]) -> &Lanes {
    chunk.try_into().unwrap_or(&ZERO_LANES)
}

/// Bilinear samples of one window row into `out` (a multiple of `LANES` long), from the two
/// source rows around it (`out.len() + 1` values each, from the window's left column).
#[inline(always)]
pub(super) fn bilinear_row(top: &[f32], bottom: &[f32], w: [f32; 4], out: &mut [f32]) {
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
pub(super) fn source_rows(
    buf: &[f32],
    top: usize,
    stride: usize,
    lanes_width: usize,
) -> (&[f32], &[f32]) {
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
/// in the level's border. With `AFFINE`, also the moments the affine fit's normal matrix is
/// made of (see [`Moments`]), and `grad_x_ox`, `grad_y_ox` filled.
#[inline(always)]
pub(super) fn sample_previous<const AFFINE: bool>(
    level: &Level,
    x: f32,
    y: f32,
    scratch: &mut Scratch,
) -> Option<([f32; 3], Moments)> {
    let (window, lw, ew) = (scratch.window, scratch.lanes_width, scratch.extended_width);
    let at = place(level, x, y, window + 2, ew)?;
    let stride = level.stride();
    // Only the window's own columns and one each side are sampled; the rest of each row keeps
    // what it held (finite), and reaches only the masked columns past the window.
    let sampled = round_up_lanes(window + 2);
    for r in 0..window + 2 {
        let (a, b) = source_rows(level.image(), at.base + r * stride, stride, sampled);
        let row = r * ew;
        bilinear_row(a, b, at.weights, &mut scratch.extended[row..row + sampled]);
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
    // With AFFINE: per product (xx, xy, yy), Σ over the window of w g g times 1, ox, oy,
    // ox², ox oy, oy² (ox, oy the pixel's offsets from the centre).
    let mut moments = [[ZERO_LANES; 6]; 3];
    const SCALE: f32 = 1.0 / 32.0;
    for r in 0..window {
        // Per-row sums for the moments: w g g times 1, ox, ox² for each product.
        let mut row_m = [[ZERO_LANES; 3]; 3];
        let oy = (r as f32 - half) / scratch.offset_unit;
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
        let wrow = &scratch.weights[r * lw..(r + 1) * lw];
        // The affine fit's rows (empty without it, so that the plain path touches nothing).
        let (gxo_row, gyo_row, offsets): (&mut [f32], &mut [f32], &[f32]) = if AFFINE {
            (
                &mut scratch.grad_x_ox[r * lw..(r + 1) * lw],
                &mut scratch.grad_y_ox[r * lw..(r + 1) * lw],
                &scratch.column_offset,
            )
        } else {
            (&mut [], &mut [], &[])
        };
        for (k, (((i_out, gx_out), gy_out), mask)) in columns.enumerate() {
            let wl = lanes(&wrow[k * LANES..(k + 1) * LANES]);
            let ox = if AFFINE {
                *lanes(&offsets[k * LANES..(k + 1) * LANES])
            } else {
                ZERO_LANES
            };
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
                let products = [
                    gx[l] * gx[l] * wl[l],
                    gx[l] * gy[l] * wl[l],
                    gy[l] * gy[l] * wl[l],
                ];
                if !AFFINE {
                    for (sum, p) in g.iter_mut().zip(products) {
                        sum[l] += p;
                    }
                } else {
                    for (m, p) in row_m.iter_mut().zip(products) {
                        m[0][l] += p;
                        m[1][l] += p * ox[l];
                        m[2][l] += p * ox[l] * ox[l];
                    }
                }
                gx[l] *= wl[l];
                gy[l] *= wl[l];
            }
            i_out.copy_from_slice(&iv);
            gx_out.copy_from_slice(&gx);
            gy_out.copy_from_slice(&gy);
            if AFFINE {
                let (mut gxo, mut gyo) = (ZERO_LANES, ZERO_LANES);
                for l in 0..LANES {
                    gxo[l] = gx[l] * ox[l];
                    gyo[l] = gy[l] * ox[l];
                }
                gxo_row[k * LANES..(k + 1) * LANES].copy_from_slice(&gxo);
                gyo_row[k * LANES..(k + 1) * LANES].copy_from_slice(&gyo);
            }
        }
        if AFFINE {
            // Lane by lane (one horizontal sum per moment at the end): 1, ox, oy, ox², ox oy,
            // oy².
            for (total, [s1, sx, sxx]) in moments.iter_mut().zip(&row_m) {
                for l in 0..LANES {
                    total[0][l] += s1[l];
                    total[1][l] += sx[l];
                    total[2][l] += oy * s1[l];
                    total[3][l] += sxx[l];
                    total[4][l] += oy * sx[l];
                    total[5][l] += oy * oy * s1[l];
                }
            }
        }
    }
    if AFFINE {
        let moments = moments.map(|m| m.map(|lanes| lanes.iter().sum::<f32>()));
        Some((moments.map(|m| m[0]), Moments(moments)))
    } else {
        Some((g.map(|lanes| lanes.iter().sum()), Moments([[0.0; 6]; 3])))
    }
}

/// The window's gradient moments for the affine fit: for each gradient product (`Ix²`,
/// `IxIy`, `Iy²`), its weighted sum times 1, ox, oy, ox², ox oy and oy² (the offsets from the
/// window's centre in units of [`Scratch::offset_unit`]). Zero without the fit.
#[derive(Clone, Copy, Debug)]
pub(super) struct Moments(pub(super) [[f32; 6]; 3]);

impl Moments {
    /// The normal matrix of the affine fit, unknowns in the order of [`mismatch`]'s sums: the
    /// translation (x, y), then the x displacement's change along ox and oy and the y
    /// displacement's along ox and oy.
    pub(super) fn normal_matrix(&self) -> [[f64; 6]; 6] {
        // Each unknown: which gradient (0: Ix, 1: Iy) and which offset (0: 1, 1: ox, 2: oy).
        const TERMS: [(usize, usize); 6] = [(0, 0), (1, 0), (0, 1), (0, 2), (1, 1), (1, 2)];
        // The moment of two offsets' product: 1·1, 1·ox, 1·oy, ox·ox, ox·oy, oy·oy.
        const MOMENT: [[usize; 3]; 3] = [[0, 1, 2], [1, 3, 4], [2, 4, 5]];
        let mut h = [[0.0f64; 6]; 6];
        for (i, &(gi, oi)) in TERMS.iter().enumerate() {
            for (j, &(gj, oj)) in TERMS.iter().enumerate() {
                h[i][j] = f64::from(self.0[gi + gj][MOMENT[oi][oj]]);
            }
        }
        h
    }
}

/// `Σ (J − I) ∇I` for the next image's window at `at` (`[0..2]`), with `ERROR` the mean
/// `|J − I|` over the window's own columns (`[6]`, else 0), and with `AFFINE` the affine fit's
/// sums `Σ (J − I) Ix ox`, `Σ (J − I) Ix oy`, `Σ (J − I) Iy ox`, `Σ (J − I) Iy oy` (`[2..6]`,
/// else 0; the offsets as in [`Moments`]).
#[inline(always)]
pub(super) fn mismatch<const ERROR: bool, const AFFINE: bool>(
    level: &Level,
    at: Placement,
    scratch: &mut Scratch,
) -> [f32; 7] {
    let (stride, lw) = (level.stride(), scratch.lanes_width);
    let mut b = [ZERO_LANES; 3];
    let mut affine = [ZERO_LANES; 4];
    let half = (scratch.window as f32 - 1.0) * 0.5;
    for r in 0..scratch.window {
        let (j0, j1) = source_rows(level.image(), at.base + r * stride, stride, lw);
        let j = &mut scratch.next[..lw];
        bilinear_row(j0, j1, at.weights, j);
        let out = r * lw..(r + 1) * lw;
        let rows = scratch.image[out.clone()]
            .chunks_exact(LANES)
            .zip(scratch.grad_x[out.clone()].chunks_exact(LANES))
            .zip(scratch.grad_y[out.clone()].chunks_exact(LANES))
            .zip(scratch.window_mask.chunks_exact(LANES));
        if AFFINE {
            // The row's own sums, so that the oy terms are the row's offset times them.
            let mut rb = [ZERO_LANES; 4];
            let ox_rows = scratch.grad_x_ox[out.clone()]
                .chunks_exact(LANES)
                .zip(scratch.grad_y_ox[out].chunks_exact(LANES));
            for ((j, (((i, gx), gy), mask)), (gxo, gyo)) in
                j.chunks_exact(LANES).zip(rows).zip(ox_rows)
            {
                let (j, i, gx, gy, mask) = (lanes(j), lanes(i), lanes(gx), lanes(gy), lanes(mask));
                let (gxo, gyo) = (lanes(gxo), lanes(gyo));
                for l in 0..LANES {
                    let d = j[l] - i[l];
                    rb[0][l] += d * gx[l];
                    rb[1][l] += d * gy[l];
                    rb[2][l] += d * gxo[l];
                    rb[3][l] += d * gyo[l];
                    if ERROR {
                        b[2][l] += d.abs() * mask[l];
                    }
                }
            }
            let oy = (r as f32 - half) / scratch.offset_unit;
            for l in 0..LANES {
                b[0][l] += rb[0][l];
                b[1][l] += rb[1][l];
                affine[0][l] += rb[2][l];
                affine[1][l] += oy * rb[0][l];
                affine[2][l] += rb[3][l];
                affine[3][l] += oy * rb[1][l];
            }
        } else {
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
    }
    let [b1, b2, e] = b.map(|lanes| lanes.iter().sum::<f32>());
    let e = e / (scratch.window * scratch.window) as f32;
    let [c1, c2, c3, c4] = affine.map(|lanes| lanes.iter().sum::<f32>());
    [b1, b2, c1, c2, c3, c4, e]
}

/// Reads one value at each end of every row of the window at `(x, y)`, so that its cache
/// lines are on their way before the window is sampled: the rows are a stride apart, which the
/// hardware prefetcher does not follow, and reading them all at once lets the misses overlap.
/// Returns a value to keep the reads from being removed.
#[inline(always)]
pub(super) fn touch_window(level: &Level, x: f32, y: f32, window: usize) -> u32 {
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
