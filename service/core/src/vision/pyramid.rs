//! The Gaussian image pyramid Lucas-Kanade tracks over.
//!
//! Level 0 is the image; level `l + 1` is level `l` blurred by the 5 x 5 binomial kernel
//! `[1 4 6 4 1]² / 256` and decimated by 2, `((w + 1) / 2) x ((h + 1) / 2)` pixels (OpenCV's
//! `pyrDown`). Every level is stored inside a border of `pad` pixels filled by mirror
//! reflection without repeating the edge pixel (OpenCV's `BORDER_REFLECT_101`, clamped where a
//! level is smaller than its border), so a tracking window that overhangs the image reads
//! defined values and the tracker needs no per-pixel bounds test.
//!
//! [`Pyramid::smoothed`] also blurs level 0 by a Gaussian (for noisy frames; see
//! [`super::lk::LkParams::base_sigma_px`]). Built with AVX2 where the CPU has it.
//!
//! The tracker takes the gradients from the windows it samples (see [`super::lk`]), so a level
//! is the image alone. A frame is the next image of one pair and the previous image of the
//! next, so the service builds each frame's pyramid once.

// Numeric kernel: every index below is inside a buffer whose size is set two lines above it
// (padded rows of known stride), and the loops are written to vectorise.
#![allow(clippy::indexing_slicing)]

use super::image::GrayImage;

/// One pyramid level: the image inside a reflected border.
#[derive(Debug, Clone)]
pub struct Level {
    width: usize,
    height: usize,
    pad: usize,
    stride: usize,
    image: Vec<f32>,
}

impl Level {
    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Border width, pixels.
    pub fn pad(&self) -> usize {
        self.pad
    }

    /// Distance between rows in the buffers, values.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Padded image; pixel `(x, y)` of the level is at `(y + pad) * stride + x + pad`.
    pub fn image(&self) -> &[f32] {
        &self.image
    }

    /// The level's value at `(x, y)` (unpadded coordinates, inside the border).
    pub fn at(&self, x: isize, y: isize) -> Option<f32> {
        let pad = self.pad as isize;
        let (px, py) = (x + pad, y + pad);
        if px < 0 || py < 0 || px >= self.stride as isize {
            return None;
        }
        self.image
            .get(py as usize * self.stride + px as usize)
            .copied()
    }

    fn from_image(image: &GrayImage, pad: usize) -> Self {
        let (width, height) = (image.width(), image.height());
        let stride = width + 2 * pad;
        let mut buf = vec![0.0f32; stride * (height + 2 * pad)];
        for (y, src) in image.data().chunks_exact(width).enumerate() {
            let start = (y + pad) * stride + pad;
            buf[start..start + width].copy_from_slice(src);
        }
        Level::bordered(width, height, pad, buf)
    }

    /// A level from its padded buffer (inside filled), with the border filled.
    fn bordered(width: usize, height: usize, pad: usize, image: Vec<f32>) -> Self {
        let mut level = Level {
            width,
            height,
            pad,
            stride: width + 2 * pad,
            image,
        };
        level.fill_border();
        level
    }

    /// Blurs this level in place by a normalised Gaussian of `sigma_px` (taps to
    /// `ceil(3 sigma)`, at most the border's width) and refills the border. The border is
    /// reflected already, so the taps that overhang the image read its mirror image
    /// (`BORDER_REFLECT_101`, as OpenCV's `GaussianBlur`). Row by row: the vertical pass over
    /// the row's `2 radius + 1` source rows, kept in a ring of copies (in cache) since the rows
    /// above are overwritten, into one row, then the horizontal pass from it into the level.
    #[inline(always)]
    fn blur(&mut self, sigma_px: f32) {
        let radius = ((3.0 * sigma_px).ceil() as usize).clamp(1, self.pad);
        let taps: Vec<f32> = (0..=radius)
            .map(|k| (-((k * k) as f32) / (2.0 * sigma_px * sigma_px)).exp())
            .collect();
        let total: f32 = taps[0] + 2.0 * taps[1..].iter().sum::<f32>();
        let taps: Vec<f32> = taps.iter().map(|t| t / total).collect();
        let (w, h, pad, stride) = (self.width, self.height, self.pad, self.stride);
        let span = w + 2 * radius;
        let rows = 2 * radius + 1;
        // Source row `y + pad - radius + i` (i in 0..rows) is in slot `(y + i) % rows` of the
        // ring while output row `y` is made.
        let mut ring = vec![0.0f32; rows * span];
        let source = |padded_row: usize| {
            let start = padded_row * stride + pad - radius;
            start..start + span
        };
        for i in 0..rows - 1 {
            let range = source(pad - radius + i);
            ring[(i % rows) * span..(i % rows + 1) * span].copy_from_slice(&self.image[range]);
        }
        let mut column = vec![0.0f32; span];
        for y in 0..h {
            // The newest source row, `radius` below the output row.
            let newest = (y + rows - 1) % rows;
            let range = source(y + pad + radius);
            ring[newest * span..(newest + 1) * span].copy_from_slice(&self.image[range]);
            let slot = |i: usize| {
                let s = (y + i) % rows;
                &ring[s * span..(s + 1) * span]
            };
            for (c, v) in column.iter_mut().zip(slot(radius)) {
                *c = taps[0] * v;
            }
            for (k, &t) in taps.iter().enumerate().skip(1) {
                let (up, down) = (slot(radius - k), slot(radius + k));
                for ((c, a), b) in column.iter_mut().zip(up).zip(down) {
                    *c += t * (a + b);
                }
            }
            let start = (y + pad) * stride + pad;
            let out = &mut self.image[start..start + w];
            for (o, c) in out.iter_mut().zip(&column[radius..]) {
                *o = taps[0] * c;
            }
            for (k, &t) in taps.iter().enumerate().skip(1) {
                let (left, right) = (&column[radius - k..], &column[radius + k..]);
                for ((o, a), b) in out.iter_mut().zip(left).zip(right) {
                    *o += t * (a + b);
                }
            }
        }
        self.fill_border();
    }

    /// The next coarser level: binomial blur and decimation by 2.
    #[inline(always)]
    fn down(&self) -> Self {
        let width = self.width.div_ceil(2);
        let height = self.height.div_ceil(2);
        let pad = self.pad;
        let stride = width + 2 * pad;
        let mut buf = vec![0.0f32; stride * (height + 2 * pad)];
        // Vertical pass into one row covering the source row with 2 border pixels each side,
        // then the horizontal pass at every second pixel.
        let span = self.width + 4;
        let mut column_sums = vec![0.0f32; span];
        for y in 0..height {
            let centre = 2 * y + pad;
            let row = |k: usize| {
                let start = (centre + k - 2) * self.stride + pad - 2;
                &self.image[start..start + span]
            };
            let (r0, r1, r2, r3, r4) = (row(0), row(1), row(2), row(3), row(4));
            for (i, sum) in column_sums.iter_mut().enumerate() {
                *sum = r0[i] + r4[i] + 4.0 * (r1[i] + r3[i]) + 6.0 * r2[i];
            }
            let out_start = (y + pad) * stride + pad;
            let out = &mut buf[out_start..out_start + width];
            for (x, value) in out.iter_mut().enumerate() {
                let c = &column_sums[2 * x..2 * x + 5];
                *value = (c[0] + c[4] + 4.0 * (c[1] + c[3]) + 6.0 * c[2]) * (1.0 / 256.0);
            }
        }
        Level::bordered(width, height, pad, buf)
    }

    /// Fills the border by reflection about the edge pixels (reflect-101), clamped to the image.
    fn fill_border(&mut self) {
        let (w, h, pad, stride) = (self.width, self.height, self.pad, self.stride);
        let reflect = |i: isize, n: usize| -> usize {
            let n = n as isize;
            if n == 1 {
                return 0;
            }
            let r = if i < 0 {
                -i
            } else if i >= n {
                2 * (n - 1) - i
            } else {
                i
            };
            r.clamp(0, n - 1) as usize
        };
        for y in pad..pad + h {
            let row = y * stride;
            for p in 0..pad {
                let left = reflect(p as isize - pad as isize, w);
                let right = reflect((w + p) as isize, w);
                self.image[row + p] = self.image[row + pad + left];
                self.image[row + pad + w + p] = self.image[row + pad + right];
            }
        }
        for p in 0..pad {
            let top = reflect(p as isize - pad as isize, h) + pad;
            let bottom = reflect((h + p) as isize, h) + pad;
            self.image
                .copy_within(top * stride..(top + 1) * stride, p * stride);
            self.image.copy_within(
                bottom * stride..(bottom + 1) * stride,
                (pad + h + p) * stride,
            );
        }
    }
}

/// An image pyramid, finest level first.
#[derive(Debug, Clone)]
pub struct Pyramid {
    levels: Vec<Level>,
    base_sigma_px: f32,
}

impl Pyramid {
    /// Builds `levels` levels (at least 1; fewer when the image gets smaller than 2 pixels
    /// across) with a border of `pad` pixels (at least 2).
    pub fn new(image: &GrayImage, levels: usize, pad: usize) -> Self {
        Pyramid::smoothed(image, levels, pad, 0.0)
    }

    /// As [`Pyramid::new`], with level 0 blurred by a Gaussian of `base_sigma_px` (no blur
    /// unless it is finite and positive). The coarser levels are built from the image as it
    /// is: their binomial blur already takes out the finer noise.
    pub fn smoothed(image: &GrayImage, levels: usize, pad: usize, base_sigma_px: f32) -> Self {
        let blur = base_sigma_px.is_finite() && base_sigma_px > 0.0;
        let base_sigma_px = if blur { base_sigma_px } else { 0.0 };
        Pyramid {
            levels: build_dispatch(image, levels, pad.max(2), base_sigma_px),
            base_sigma_px,
        }
    }

    /// The Gaussian blur of level 0, pixels (0: none).
    pub fn base_sigma_px(&self) -> f32 {
        self.base_sigma_px
    }

    pub fn levels(&self) -> &[Level] {
        &self.levels
    }

    /// The border width of every level, pixels.
    pub fn pad(&self) -> usize {
        self.levels.first().map_or(0, |l| l.pad)
    }

    /// Width and height of level 0.
    pub fn size(&self) -> (usize, usize) {
        self.levels.first().map_or((0, 0), |l| (l.width, l.height))
    }
}

/// Runs [`build`] compiled for AVX2 where the CPU has it (twice the lanes of the SSE2
/// baseline), else as built.
fn build_dispatch(image: &GrayImage, levels: usize, pad: usize, base_sigma_px: f32) -> Vec<Level> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[allow(unsafe_code)]
        // SAFETY: a `target_feature` function may only run on a CPU with those features, and
        // this CPU has AVX2 (checked just above). Nothing else is unsafe about it.
        return unsafe { build_avx2(image, levels, pad, base_sigma_px) };
    }
    build(image, levels, pad, base_sigma_px)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn build_avx2(image: &GrayImage, levels: usize, pad: usize, base_sigma_px: f32) -> Vec<Level> {
    build(image, levels, pad, base_sigma_px)
}

/// The levels of [`Pyramid::smoothed`] (`pad` at least 2, `base_sigma_px` 0 or positive).
#[inline(always)]
fn build(image: &GrayImage, levels: usize, pad: usize, base_sigma_px: f32) -> Vec<Level> {
    let mut all = vec![Level::from_image(image, pad)];
    while all.len() < levels.max(1) {
        let Some(last) = all.last() else { break };
        if last.width < 2 || last.height < 2 {
            break;
        }
        let next = last.down();
        all.push(next);
    }
    if base_sigma_px > 0.0
        && let Some(base) = all.first_mut()
    {
        base.blur(base_sigma_px);
    }
    all
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(width: usize, height: usize) -> GrayImage {
        let data = (0..height)
            .flat_map(|y| (0..width).map(move |x| (2 * x + 3 * y) as f32))
            .collect();
        GrayImage::new("ramp", width, height, data).expect("valid")
    }

    #[test]
    fn border_reflects_without_repeating_the_edge() {
        let pyramid = Pyramid::new(&ramp(5, 4), 1, 3);
        let level = &pyramid.levels()[0];
        // reflect-101: x = -1 mirrors x = 1, x = 5 mirrors x = 3.
        assert_eq!(level.at(-1, 0), level.at(1, 0));
        assert_eq!(level.at(-3, 2), level.at(3, 2));
        assert_eq!(level.at(5, 1), level.at(3, 1));
        assert_eq!(level.at(0, -2), level.at(0, 2));
        assert_eq!(level.at(2, 4), level.at(2, 2));
        assert_eq!(level.at(2, 1), Some(7.0));
    }

    #[test]
    fn levels_halve_and_blur_a_ramp_into_a_ramp() {
        let pyramid = Pyramid::new(&ramp(33, 20), 4, 4);
        let sizes: Vec<_> = pyramid
            .levels()
            .iter()
            .map(|l| (l.width(), l.height()))
            .collect();
        assert_eq!(sizes, vec![(33, 20), (17, 10), (9, 5), (5, 3)]);
        // A linear image stays linear inside (the blur is symmetric), at twice the slope.
        let l1 = &pyramid.levels()[1];
        let v = |x, y| l1.at(x, y).expect("inside");
        assert!((v(5, 4) - v(4, 4) - 4.0).abs() < 1e-4);
        assert!((v(5, 5) - v(5, 4) - 6.0).abs() < 1e-4);
    }

    #[test]
    fn the_base_blur_is_a_normalised_gaussian_and_leaves_the_coarser_levels() {
        let (w, h) = (31, 25);
        let mut data = vec![10.0f32; w * h];
        data[12 * w + 15] = 110.0;
        let image = GrayImage::new("impulse", w, h, data).expect("valid");
        let sigma = 0.8f32;
        let sharp = Pyramid::new(&image, 3, 8);
        let blurred = Pyramid::smoothed(&image, 3, 8, sigma);
        assert_eq!(blurred.base_sigma_px(), sigma);
        assert_eq!(
            Pyramid::smoothed(&image, 3, 8, f32::NAN).base_sigma_px(),
            0.0
        );
        let level = &blurred.levels()[0];
        let (mut sum, mut var_x, mut var_y) = (0.0f32, 0.0f32, 0.0f32);
        for y in 0..h as isize {
            for x in 0..w as isize {
                let v = level.at(x, y).expect("inside") - 10.0;
                sum += v;
                var_x += v * ((x - 15) * (x - 15)) as f32;
                var_y += v * ((y - 12) * (y - 12)) as f32;
            }
        }
        // The impulse's 100 DN are kept, spread with the Gaussian's variance (its taps end at
        // 3 sigma, which takes off under 1 %).
        assert!((sum - 100.0).abs() < 1e-3, "{sum}");
        for var in [var_x / sum, var_y / sum] {
            assert!((var - sigma * sigma).abs() < 0.01 * sigma * sigma, "{var}");
        }
        // The peak is lower, the flat background the same.
        assert!(level.at(15, 12).expect("inside") < 40.0);
        assert!((level.at(2, 2).expect("inside") - 10.0).abs() < 1e-5);
        // The coarser levels come from the image as it is.
        for (a, b) in sharp.levels()[1..].iter().zip(&blurred.levels()[1..]) {
            assert_eq!(a.image(), b.image());
        }
    }

    #[test]
    fn tiny_images_stop_early() {
        let one = GrayImage::new("one", 1, 1, vec![5.0]).expect("valid");
        let pyramid = Pyramid::new(&one, 4, 8);
        assert_eq!(pyramid.levels().len(), 1);
        assert_eq!(pyramid.levels()[0].at(-8, 8), Some(5.0));
    }
}
