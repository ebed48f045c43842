//! [`GrayImage`]: a grey image of `f32` pixel values, row-major, what the vision stages read.
//!
//! Values are in the camera's own digital numbers (0..=255 for 8-bit pixels, 0..=65535 for
//! 16-bit words): nothing is rescaled, so the per-track error of [`super::lk`] is in DN of
//! the input. Pixel `(x, y)` is column `x`, row `y`, with the pixel's centre at integer
//! coordinates (OpenCV's convention).

use crate::frame::{CameraImage, Pixels};

/// Why an image cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImageError {
    #[error("{name}: image is empty ({width} x {height} pixels)")]
    Empty {
        name: &'static str,
        width: usize,
        height: usize,
    },
    #[error("{name}: {width} x {height} needs {expected} pixels, got {actual}")]
    WrongLength {
        name: &'static str,
        width: usize,
        height: usize,
        expected: usize,
        actual: usize,
    },
    #[error("{name}: pixel {index} is {value}, not finite")]
    NonFinite {
        name: &'static str,
        index: usize,
        value: f32,
    },
    #[error(
        "frames differ in size: {name_a} is {width_a} x {height_a}, \
         {name_b} is {width_b} x {height_b}"
    )]
    SizeMismatch {
        name_a: &'static str,
        width_a: usize,
        height_a: usize,
        name_b: &'static str,
        width_b: usize,
        height_b: usize,
    },
}

/// A grey image of `f32` values, `width * height` of them, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    width: usize,
    height: usize,
    data: Vec<f32>,
}

impl GrayImage {
    /// An image from values; `name` names the input in errors ("frame0", "prev", ...).
    pub fn new(
        name: &'static str,
        width: usize,
        height: usize,
        data: Vec<f32>,
    ) -> Result<Self, ImageError> {
        if width == 0 || height == 0 {
            return Err(ImageError::Empty {
                name,
                width,
                height,
            });
        }
        let expected = width.saturating_mul(height);
        if data.len() != expected {
            return Err(ImageError::WrongLength {
                name,
                width,
                height,
                expected,
                actual: data.len(),
            });
        }
        if let Some((index, value)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ImageError::NonFinite {
                name,
                index,
                value: *value,
            });
        }
        Ok(GrayImage {
            width,
            height,
            data,
        })
    }

    /// An image from 8-bit pixels.
    pub fn from_u8(
        name: &'static str,
        width: usize,
        height: usize,
        pixels: &[u8],
    ) -> Result<Self, ImageError> {
        Self::new(
            name,
            width,
            height,
            pixels.iter().map(|&p| f32::from(p)).collect(),
        )
    }

    /// An image from 16-bit pixels.
    pub fn from_u16(
        name: &'static str,
        width: usize,
        height: usize,
        pixels: &[u16],
    ) -> Result<Self, ImageError> {
        Self::new(
            name,
            width,
            height,
            pixels.iter().map(|&p| f32::from(p)).collect(),
        )
    }

    /// The image of a camera frame.
    pub fn from_camera(name: &'static str, image: &CameraImage) -> Result<Self, ImageError> {
        match &image.pixels {
            Pixels::Gray8(p) => Self::from_u8(name, image.width, image.height, p),
            Pixels::Gray16(p) => Self::from_u16(name, image.width, image.height, p),
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// The values, row-major.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Row `y`, or `None` past the last row.
    pub fn row(&self, y: usize) -> Option<&[f32]> {
        let start = y.checked_mul(self.width)?;
        self.data.get(start..start.checked_add(self.width)?)
    }

    /// Checks that `other` has this image's size.
    pub fn same_size(
        &self,
        name_a: &'static str,
        other: &GrayImage,
        name_b: &'static str,
    ) -> Result<(), ImageError> {
        if self.width == other.width && self.height == other.height {
            Ok(())
        } else {
            Err(ImageError::SizeMismatch {
                name_a,
                width_a: self.width,
                height_a: self.height,
                name_b,
                width_b: other.width,
                height_b: other.height,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_images_name_the_field() {
        assert!(matches!(
            GrayImage::new("frame0", 0, 3, vec![]),
            Err(ImageError::Empty { name: "frame0", .. })
        ));
        assert!(matches!(
            GrayImage::new("frame1", 2, 2, vec![0.0; 3]),
            Err(ImageError::WrongLength {
                expected: 4,
                actual: 3,
                ..
            })
        ));
        assert!(matches!(
            GrayImage::new("frame1", 2, 1, vec![0.0, f32::NAN]),
            Err(ImageError::NonFinite { index: 1, .. })
        ));
        let a = GrayImage::from_u8("a", 2, 1, &[1, 2]).expect("valid");
        let b = GrayImage::from_u16("b", 1, 2, &[1, 2]).expect("valid");
        let err = a.same_size("a", &b, "b").expect_err("sizes differ");
        assert_eq!(
            err.to_string(),
            "frames differ in size: a is 2 x 1, b is 1 x 2"
        );
        assert_eq!(a.row(0), Some(&[1.0, 2.0][..]));
        assert_eq!(a.row(1), None);
    }
}
