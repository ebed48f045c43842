//! The Gaussian image pyramid Lucas-Kanade tracks over.
//!
//! Level 0 is the image; level `l + 1` is level `l` blurred by the 5 x 5 binomial kernel
//! `[1 4 6 4 1]² / 256` and decimated by 2, `((w + 1) / 2) x ((h + 1) / 2)` pixels (OpenCV's
//! `pyrDown`). Every level is stored inside a border of `pad` pixels filled by mirror
//! reflection without repeating the edge pixel (OpenCV's `BORDER_REFLECT_101`, clamped where a
//! level is smaller than its border), so a tracking window that overhangs the image reads
//! defined values and the tracker needs no per-pixel bounds test.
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

    /// The next coarser level: binomial blur and decimation by 2.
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
}

impl Pyramid {
    /// Builds `levels` levels (at least 1; fewer when the image gets smaller than 2 pixels
    /// across) with a border of `pad` pixels (at least 2).
    pub fn new(image: &GrayImage, levels: usize, pad: usize) -> Self {
        let pad = pad.max(2);
        let mut all = vec![Level::from_image(image, pad)];
        while all.len() < levels.max(1) {
            let Some(last) = all.last() else { break };
            if last.width < 2 || last.height < 2 {
                break;
            }
            let next = last.down();
            all.push(next);
        }
        Pyramid { levels: all }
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
    fn tiny_images_stop_early() {
        let one = GrayImage::new("one", 1, 1, vec![5.0]).expect("valid");
        let pyramid = Pyramid::new(&one, 4, 8);
        assert_eq!(pyramid.levels().len(), 1);
        assert_eq!(pyramid.levels()[0].at(-8, 8), Some(5.0));
    }
}
