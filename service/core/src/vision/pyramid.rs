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

    /// The level of `image` itself, bordered.
    #[inline(always)]
    fn from_image(image: &GrayImage, pad: usize) -> Self {
        Level::assemble(Copied(image), pad)
    }

    /// A level whose image rows `rows` makes, written once, in order: every padded row is
    /// its reflected image row (made again for the border rows: at most `2 pad` of them)
    /// between its reflected border pixels. No buffer is cleared first, and the border needs
    /// no second pass.
    #[inline(always)]
    fn assemble(mut rows: impl MakeRows, pad: usize) -> Self {
        let (width, height) = (rows.width(), rows.height());
        let stride = width + 2 * pad;
        let left: Vec<usize> = (0..pad)
            .map(|p| reflect(p as isize - pad as isize, width))
            .collect();
        let right: Vec<usize> = (0..pad)
            .map(|p| reflect((width + p) as isize, width))
            .collect();
        let mut image = Vec::with_capacity(stride * (height + 2 * pad));
        for padded in 0..height + 2 * pad {
            let start = image.len();
            image.resize(start + stride, 0.0);
            let row = &mut image[start..start + stride];
            let (border, inside) = row.split_at_mut(pad);
            let (inside, rest) = inside.split_at_mut(width);
            rows.make(reflect(padded as isize - pad as isize, height), inside);
            for (b, &x) in border.iter_mut().zip(&left) {
                *b = inside[x];
            }
            for (b, &x) in rest.iter_mut().zip(&right) {
                *b = inside[x];
            }
        }
        Level {
            width,
            height,
            pad,
            stride,
            image,
        }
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
        Level::assemble(Decimated::new(self), self.pad)
    }

    /// Fills the border by reflection about the edge pixels (reflect-101), clamped to the image.
    fn fill_border(&mut self) {
        let (w, h, pad, stride) = (self.width, self.height, self.pad, self.stride);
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

/// Index `i` of `0..n` reflected about the ends without repeating them (reflect-101),
/// clamped into `0..n` where `n` is smaller than the reflection needs.
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n <= 1 {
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
}

/// An image without border, row by row.
trait Rows {
    fn width(&self) -> usize;
    fn height(&self) -> usize;
    /// Row `y < height`, `width` values.
    fn row(&self, y: usize) -> &[f32];
}

impl Rows for GrayImage {
    fn width(&self) -> usize {
        GrayImage::width(self)
    }

    fn height(&self) -> usize {
        GrayImage::height(self)
    }

    #[inline(always)]
    fn row(&self, y: usize) -> &[f32] {
        let w = GrayImage::width(self);
        &self.data()[y * w..(y + 1) * w]
    }
}

impl Rows for Level {
    fn width(&self) -> usize {
        self.width
    }

    fn height(&self) -> usize {
        self.height
    }

    #[inline(always)]
    fn row(&self, y: usize) -> &[f32] {
        let start = (y + self.pad) * self.stride + self.pad;
        &self.image[start..start + self.width]
    }
}

/// What makes a level's rows for [`Level::assemble`] (a trait, not a closure, so that the
/// kernel is compiled with the caller's target features).
trait MakeRows {
    fn width(&self) -> usize;
    fn height(&self) -> usize;
    /// Writes row `y < height` into `out` (`width` values).
    fn make(&mut self, y: usize, out: &mut [f32]);
}

/// An image's own rows.
struct Copied<'a, S>(&'a S);

impl<S: Rows> MakeRows for Copied<'_, S> {
    fn width(&self) -> usize {
        self.0.width()
    }

    fn height(&self) -> usize {
        self.0.height()
    }

    #[inline(always)]
    fn make(&mut self, y: usize, out: &mut [f32]) {
        out.copy_from_slice(self.0.row(y));
    }
}

/// The rows of the level below `source`: the 5 x 5 binomial blur (reflect-101 at the edges)
/// at every second pixel of every second row. The vertical pass goes into one row covering
/// the source row with 2 reflected pixels each side, then the horizontal pass decimates.
struct Decimated<'a, S> {
    source: &'a S,
    column_sums: Vec<f32>,
    /// The 2 + 2 reflected columns of `column_sums` and the ones they copy.
    edges: [(usize, usize); 4],
}

impl<'a, S: Rows> Decimated<'a, S> {
    fn new(source: &'a S) -> Self {
        let width = source.width();
        let edges = [0, 1, width + 2, width + 3].map(|i| (i, reflect(i as isize - 2, width) + 2));
        Decimated {
            source,
            column_sums: vec![0.0; width + 6],
            edges,
        }
    }
}

impl<S: Rows> MakeRows for Decimated<'_, S> {
    fn width(&self) -> usize {
        self.source.width().div_ceil(2)
    }

    fn height(&self) -> usize {
        self.source.height().div_ceil(2)
    }

    #[inline(always)]
    fn make(&mut self, y: usize, out: &mut [f32]) {
        let (width, height) = (self.source.width(), self.source.height());
        let centre = 2 * y as isize;
        let source = self.source;
        let row = |k: isize| source.row(reflect(centre + k, height));
        let (r0, r1, r2, r3, r4) = (row(-2), row(-1), row(0), row(1), row(2));
        let sums = &mut self.column_sums;
        let inner = &mut sums[2..width + 2];
        for (i, sum) in inner.iter_mut().enumerate() {
            *sum = r0[i] + r4[i] + 4.0 * (r1[i] + r3[i]) + 6.0 * r2[i];
        }
        for (to, from) in self.edges {
            sums[to] = sums[from];
        }
        // Output `x` takes sums `2x .. 2x + 4`: the pairs `x`, `x + 1` and `x + 2` (an odd
        // width leaves the last pair half unused, hence 2 spare sums).
        let pairs = |from: usize| sums[from..].chunks_exact(2);
        for (((value, a), b), c) in out.iter_mut().zip(pairs(0)).zip(pairs(2)).zip(pairs(4)) {
            *value = (a[0] + c[0] + 4.0 * (a[1] + b[1]) + 6.0 * b[0]) * (1.0 / 256.0);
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
        Pyramid::build(image, levels, pad, base_sigma_px, 1)
    }

    /// As [`Pyramid::smoothed`], on up to `threads` threads (a large frame uses two: level 1
    /// is made from the image while level 0 is bordered). The levels are the same whatever
    /// the thread count.
    pub fn build(
        image: &GrayImage,
        levels: usize,
        pad: usize,
        base_sigma_px: f32,
        threads: usize,
    ) -> Self {
        let blur = base_sigma_px.is_finite() && base_sigma_px > 0.0;
        let base_sigma_px = if blur { base_sigma_px } else { 0.0 };
        Pyramid {
            levels: build_dispatch(image, levels, pad.max(2), base_sigma_px, threads),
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

/// Where a frame has at least this many pixels, a second thread builds level 1 (straight
/// from the image) while the first borders level 0.
const PARALLEL_MIN_PIXELS: usize = 256 * 256;

/// The levels of [`Pyramid::build`], on up to `threads` threads (two are used at most).
fn build_dispatch(
    image: &GrayImage,
    levels: usize,
    pad: usize,
    base_sigma_px: f32,
    threads: usize,
) -> Vec<Level> {
    let split = threads >= 2
        && levels >= 2
        && image.width() >= 2
        && image.height() >= 2
        && image.width() * image.height() >= PARALLEL_MIN_PIXELS;
    if !split {
        let mut all = vec![Level::from_image(image, pad)];
        finish(&mut all, levels, base_sigma_px);
        return all;
    }
    let (base, first) = std::thread::scope(|scope| {
        let coarse = scope.spawn(|| Step::Down(image, pad).run());
        let base = Step::Base(image, pad).run();
        (base, coarse.join())
    });
    let first = match first {
        Ok(level) => level,
        Err(payload) => std::panic::resume_unwind(payload),
    };
    let mut all = vec![base, first];
    finish(&mut all, levels, base_sigma_px);
    all
}

/// Adds the coarser levels up to `levels` (or until a level is under 2 pixels across), then
/// blurs level 0 by `base_sigma_px` if it is positive.
fn finish(all: &mut Vec<Level>, levels: usize, base_sigma_px: f32) {
    while all.len() < levels.max(1) {
        let Some(last) = all.last() else { break };
        if last.width < 2 || last.height < 2 {
            break;
        }
        let next = Step::Coarser(last).run();
        all.push(next);
    }
    if base_sigma_px > 0.0
        && let Some(base) = all.first_mut()
    {
        blur_dispatch(base, base_sigma_px);
    }
}

/// One level's construction, run compiled for AVX2 where the CPU has it.
enum Step<'a> {
    /// Level 0: the image, bordered.
    Base(&'a GrayImage, usize),
    /// Level 1, straight from the image.
    Down(&'a GrayImage, usize),
    /// The level below this one.
    Coarser(&'a Level),
}

impl Step<'_> {
    fn run(self) -> Level {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            #[allow(unsafe_code)]
            // SAFETY: a `target_feature` function may only run on a CPU with those features,
            // and this CPU has AVX2 (checked just above). Nothing else is unsafe about it.
            return unsafe { self.run_avx2() };
        }
        self.run_here()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(self) -> Level {
        self.run_here()
    }

    #[inline(always)]
    fn run_here(self) -> Level {
        match self {
            Step::Base(image, pad) => Level::from_image(image, pad),
            Step::Down(image, pad) => Level::assemble(Decimated::new(image), pad),
            Step::Coarser(level) => level.down(),
        }
    }
}

/// [`Level::blur`], compiled for AVX2 where the CPU has it.
fn blur_dispatch(level: &mut Level, sigma_px: f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[allow(unsafe_code)]
        // SAFETY: as in `Step::run`.
        return unsafe { blur_avx2(level, sigma_px) };
    }
    level.blur(sigma_px);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn blur_avx2(level: &mut Level, sigma_px: f32) {
    level.blur(sigma_px);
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

    /// Every padded pixel of every level computed on its own: the binomial sum over
    /// reflected source pixels, in the kernels' order of additions.
    fn reference(image: &GrayImage, levels: usize, pad: usize) -> Vec<Vec<f32>> {
        let mut out = Vec::new();
        let (mut w, mut h) = (image.width(), image.height());
        let mut src: Vec<f32> = image.data().to_vec();
        for l in 0..levels {
            if l > 0 {
                if w < 2 || h < 2 {
                    break;
                }
                let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
                let at = |x: isize, y: isize| src[reflect(y, h) * w + reflect(x, w)];
                let column = |x: isize, y: isize| {
                    at(x, y - 2)
                        + at(x, y + 2)
                        + 4.0 * (at(x, y - 1) + at(x, y + 1))
                        + 6.0 * at(x, y)
                };
                let mut next = Vec::with_capacity(nw * nh);
                for y in 0..nh as isize {
                    for x in 0..nw as isize {
                        let c = |k: isize| column(2 * x + k, 2 * y);
                        next.push(
                            (c(-2) + c(2) + 4.0 * (c(-1) + c(1)) + 6.0 * c(0)) * (1.0 / 256.0),
                        );
                    }
                }
                (w, h, src) = (nw, nh, next);
            }
            let mut padded = Vec::new();
            for y in 0..(h + 2 * pad) as isize {
                for x in 0..(w + 2 * pad) as isize {
                    let (sx, sy) = (reflect(x - pad as isize, w), reflect(y - pad as isize, h));
                    padded.push(src[sy * w + sx]);
                }
            }
            out.push(padded);
        }
        out
    }

    #[test]
    fn levels_equal_the_pixel_by_pixel_reference_on_one_thread_and_two() {
        let noise = |w: usize, h: usize| {
            let data = (0..w * h)
                .map(|i| ((i as u64).wrapping_mul(2_654_435_761) % 251) as f32)
                .collect();
            GrayImage::new("noise", w, h, data).expect("valid")
        };
        // Odd sizes, a level thinner than its border, and a frame large enough for two threads.
        for (w, h, pad) in [(3, 2, 4), (7, 5, 3), (33, 20, 6), (301, 260, 13)] {
            let image = noise(w, h);
            let expected = reference(&image, 5, pad);
            for threads in [1, 2] {
                let pyramid = Pyramid::build(&image, 5, pad, 0.0, threads);
                let got: Vec<&[f32]> = pyramid.levels().iter().map(Level::image).collect();
                assert_eq!(got.len(), expected.len(), "{w} x {h}");
                for (l, (g, e)) in got.iter().zip(&expected).enumerate() {
                    assert!(g == e, "{w} x {h}, level {l}, {threads} threads");
                }
            }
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
