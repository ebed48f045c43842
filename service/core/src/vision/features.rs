//! Points to track: a regular grid, or Shi-Tomasi corners ("good features to track").
//!
//! Shi-Tomasi: the smallest eigenvalue of the structure tensor `Σ [Ix² IxIy; IxIy Iy²]` over a
//! `block_px` square (central-difference gradients) scores each pixel; pixels that are the
//! largest in their 3 x 3 neighbourhood and reach `quality` times the best score are corners,
//! taken strongest first and kept only when no stronger corner lies within `min_distance_px`.

// Numeric kernel: indices run over buffers of the image's size, inside bounds set by the loop
// ranges.
#![allow(clippy::indexing_slicing)]

use super::image::GrayImage;

/// Points `step_px` apart, the first `step_px / 2` from the top-left corner (pixel centres at
/// integers), row by row. A step of 0 gives no points.
pub fn grid_points(width: usize, height: usize, step_px: usize) -> Vec<[f32; 2]> {
    if step_px == 0 {
        return Vec::new();
    }
    let start = step_px / 2;
    (start..height)
        .step_by(step_px)
        .flat_map(|y| {
            (start..width)
                .step_by(step_px)
                .map(move |x| [x as f32, y as f32])
        })
        .collect()
}

/// Settings of the corner detector.
#[derive(Debug, Clone, PartialEq)]
pub struct CornerParams {
    /// At most this many corners.
    pub max_corners: usize,
    /// Fraction of the best score a corner must reach (OpenCV's `qualityLevel`).
    pub quality: f32,
    /// Corners closer than this to a stronger one are dropped, pixels.
    pub min_distance_px: f32,
    /// Side of the structure-tensor window, pixels (odd).
    pub block_px: usize,
    /// Corners nearer than this to the image edge are not taken, pixels.
    pub border_px: usize,
}

impl Default for CornerParams {
    fn default() -> Self {
        CornerParams {
            max_corners: 1000,
            quality: 0.01,
            min_distance_px: 8.0,
            block_px: 3,
            border_px: 10,
        }
    }
}

/// The Shi-Tomasi score of every pixel, `(DN/px)²` per window pixel (0 at the edges).
pub fn min_eigenvalue_map(image: &GrayImage, block_px: usize) -> Vec<f32> {
    let (w, h) = (image.width(), image.height());
    let data = image.data();
    let n = w * h;
    let (mut xx, mut xy, mut yy) = (vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            let gx = 0.5 * (data[i + 1] - data[i - 1]);
            let gy = 0.5 * (data[i + w] - data[i - w]);
            xx[i] = gx * gx;
            xy[i] = gx * gy;
            yy[i] = gy * gy;
        }
    }
    let r = block_px.max(1) / 2;
    let (sxx, sxy, syy) = (
        box_sum(&xx, w, h, r),
        box_sum(&xy, w, h, r),
        box_sum(&yy, w, h, r),
    );
    let area = ((2 * r + 1) * (2 * r + 1)) as f32;
    let mut score = vec![0.0f32; n];
    for i in 0..n {
        let (a, b, c) = (sxx[i], sxy[i], syy[i]);
        let half_trace = 0.5 * (a + c);
        let root = (0.25 * (a - c) * (a - c) + b * b).sqrt();
        score[i] = ((half_trace - root) / area).max(0.0);
    }
    score
}

/// Sum over the `(2r + 1)²` square around every pixel (clipped at the edges).
fn box_sum(values: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut rows = vec![0.0f32; values.len()];
    for y in 0..h {
        let row = &values[y * w..(y + 1) * w];
        let out = &mut rows[y * w..(y + 1) * w];
        for (x, o) in out.iter_mut().enumerate() {
            let (lo, hi) = (x.saturating_sub(r), (x + r).min(w - 1));
            *o = row[lo..=hi].iter().sum();
        }
    }
    let mut out = vec![0.0f32; values.len()];
    for y in 0..h {
        let (lo, hi) = (y.saturating_sub(r), (y + r).min(h - 1));
        for yy in lo..=hi {
            for x in 0..w {
                out[y * w + x] += rows[yy * w + x];
            }
        }
    }
    out
}

/// Shi-Tomasi corners, strongest first. A flat image has none.
pub fn shi_tomasi(image: &GrayImage, params: &CornerParams) -> Vec<[f32; 2]> {
    let (w, h) = (image.width(), image.height());
    let score = min_eigenvalue_map(image, params.block_px);
    let best = score.iter().copied().fold(0.0f32, f32::max);
    if best <= 0.0 || params.max_corners == 0 {
        return Vec::new();
    }
    let threshold = best * params.quality.max(0.0);
    let border = params.border_px.max(1);
    let mut candidates = Vec::new();
    for y in border..h.saturating_sub(border) {
        for x in border..w.saturating_sub(border) {
            let s = score[y * w + x];
            if s < threshold || s <= 0.0 {
                continue;
            }
            let is_max =
                (y - 1..=y + 1).all(|yy| (x - 1..=x + 1).all(|xx| score[yy * w + xx] <= s));
            if is_max {
                candidates.push((s, x, y));
            }
        }
    }
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.2.cmp(&b.2)).then(a.1.cmp(&b.1)));
    // Greedy spacing on a grid of cells the size of the minimum distance.
    let d = params.min_distance_px.max(0.0);
    let cell = d.max(1.0);
    let (gw, gh) = (
        (w as f32 / cell).ceil() as usize + 1,
        (h as f32 / cell).ceil() as usize + 1,
    );
    let mut cells: Vec<Vec<[f32; 2]>> = vec![Vec::new(); gw * gh];
    let mut corners = Vec::new();
    for (_, x, y) in candidates {
        let p = [x as f32, y as f32];
        let (cx, cy) = ((p[0] / cell) as usize, (p[1] / cell) as usize);
        let near = (cy.saturating_sub(1)..=(cy + 1).min(gh - 1)).any(|gy| {
            (cx.saturating_sub(1)..=(cx + 1).min(gw - 1)).any(|gx| {
                cells[gy * gw + gx].iter().any(|q| {
                    let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
                    dx * dx + dy * dy < d * d
                })
            })
        });
        if near {
            continue;
        }
        cells[cy * gw + cx].push(p);
        corners.push(p);
        if corners.len() == params.max_corners {
            break;
        }
    }
    corners
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_centred_in_its_cells() {
        let points = grid_points(40, 20, 16);
        assert_eq!(points, vec![[8.0, 8.0], [24.0, 8.0]]);
        assert!(grid_points(10, 10, 0).is_empty());
    }

    #[test]
    fn corners_of_squares_are_found_and_flat_images_have_none() {
        let (w, h) = (64, 48);
        let mut data = vec![20.0f32; w * h];
        // One bright square: its four corners are the only corners.
        for y in 16..32 {
            for x in 20..40 {
                data[y * w + x] = 200.0;
            }
        }
        let image = GrayImage::new("squares", w, h, data).expect("valid");
        let corners = shi_tomasi(&image, &CornerParams::default());
        assert_eq!(corners.len(), 4, "{corners:?}");
        for c in &corners {
            let near_x = (c[0] - 19.5).abs() <= 1.5 || (c[0] - 39.5).abs() <= 1.5;
            let near_y = (c[1] - 15.5).abs() <= 1.5 || (c[1] - 31.5).abs() <= 1.5;
            assert!(near_x && near_y, "{c:?}");
        }
        let flat = GrayImage::new("flat", w, h, vec![7.0; w * h]).expect("valid");
        assert!(shi_tomasi(&flat, &CornerParams::default()).is_empty());
    }
}
