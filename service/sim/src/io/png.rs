//! Grey PNG images, 8 or 16 bits, as [`pinpoint_core::frame::Pixels`].
//!
//! Reading accepts any PNG: grey stays grey (8 -> `Gray8`, 16 -> `Gray16`); an alpha channel is
//! dropped; colour (RGB, RGBA, palette) is converted to luma with the `image` crate's sRGB
//! weights (0.2126 R + 0.7152 G + 0.0722 B, no gamma), keeping the bit depth. An RGB image whose
//! channels are equal (a grey image saved as colour, like the LROC `pic.png` files, which are
//! RGBA) therefore reads back exactly as its grey values. Writing produces 8- or 16-bit grey.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};
use pinpoint_core::frame::Pixels;

use super::{IoError, memory, read_all, write_all};

/// A grey image: width * height pixels, row-major, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Pixels,
}

/// Reads a PNG file as grey.
pub fn read_png(path: &Path) -> Result<GrayImage, IoError> {
    let bytes = read_all(path)?;
    png_from_bytes(&bytes).map_err(|e| e.at(path))
}

/// Writes a grey image as an 8- or 16-bit grey PNG (by its pixel type).
pub fn write_png(path: &Path, image: &GrayImage) -> Result<(), IoError> {
    let bytes = png_to_bytes(image).map_err(|e| e.at(path))?;
    write_all(path, &bytes)
}

fn image_error(reason: String) -> IoError {
    IoError::Image {
        path: memory(),
        reason,
    }
}

fn png_error(source: image::ImageError) -> IoError {
    IoError::Png {
        path: memory(),
        source,
    }
}

/// Decodes PNG bytes as grey.
pub fn png_from_bytes(bytes: &[u8]) -> Result<GrayImage, IoError> {
    let decoded =
        image::load_from_memory_with_format(bytes, ImageFormat::Png).map_err(png_error)?;
    let (width, height) = (decoded.width() as usize, decoded.height() as usize);
    let pixels = match decoded {
        DynamicImage::ImageLuma8(img) => Pixels::Gray8(img.into_raw()),
        DynamicImage::ImageLuma16(img) => Pixels::Gray16(img.into_raw()),
        img @ (DynamicImage::ImageLumaA8(_)
        | DynamicImage::ImageRgb8(_)
        | DynamicImage::ImageRgba8(_)) => Pixels::Gray8(img.to_luma8().into_raw()),
        img @ (DynamicImage::ImageLumaA16(_)
        | DynamicImage::ImageRgb16(_)
        | DynamicImage::ImageRgba16(_)) => Pixels::Gray16(img.to_luma16().into_raw()),
        other => {
            return Err(image_error(format!(
                "unsupported pixel type {:?} (expected 8- or 16-bit)",
                other.color()
            )));
        }
    };
    let image = GrayImage {
        width,
        height,
        pixels,
    };
    check_len(&image)?;
    Ok(image)
}

fn check_len(image: &GrayImage) -> Result<(), IoError> {
    let got = match &image.pixels {
        Pixels::Gray8(p) => p.len(),
        Pixels::Gray16(p) => p.len(),
    };
    let expected = image.width.checked_mul(image.height);
    if expected != Some(got) || got == 0 {
        return Err(image_error(format!(
            "{} x {} (width x height) image has {got} pixels, expected width * height and > 0",
            image.width, image.height
        )));
    }
    Ok(())
}

/// Encodes a grey image as PNG bytes (8-bit for `Gray8`, 16-bit for `Gray16`).
pub fn png_to_bytes(image: &GrayImage) -> Result<Vec<u8>, IoError> {
    check_len(image)?;
    let (Ok(w), Ok(h)) = (u32::try_from(image.width), u32::try_from(image.height)) else {
        return Err(image_error(format!(
            "size {} x {} does not fit PNG's 32-bit sides",
            image.width, image.height
        )));
    };
    let too_few = || image_error("pixel buffer does not match width * height".to_owned());
    let dynamic = match &image.pixels {
        Pixels::Gray8(p) => DynamicImage::ImageLuma8(
            ImageBuffer::<Luma<u8>, Vec<u8>>::from_raw(w, h, p.clone()).ok_or_else(too_few)?,
        ),
        Pixels::Gray16(p) => DynamicImage::ImageLuma16(
            ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(w, h, p.clone()).ok_or_else(too_few)?,
        ),
    };
    let mut out = Cursor::new(Vec::new());
    dynamic
        .write_to(&mut out, ImageFormat::Png)
        .map_err(png_error)?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::testdata;

    fn gray8() -> GrayImage {
        GrayImage {
            width: 7,
            height: 3,
            pixels: Pixels::Gray8((0..21).map(|i| (i * 12) as u8).collect()),
        }
    }

    #[test]
    fn round_trip_8_bit() {
        let img = gray8();
        let bytes = png_to_bytes(&img).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // IHDR: bit depth 8, colour type 0 (grey)
        assert_eq!((bytes[24], bytes[25]), (8, 0));
        assert_eq!(png_from_bytes(&bytes).unwrap(), img);
    }

    #[test]
    fn round_trip_16_bit() {
        let img = GrayImage {
            width: 4,
            height: 5,
            pixels: Pixels::Gray16((0..20).map(|i| (i * 3001 + 7) as u16).collect()),
        };
        let bytes = png_to_bytes(&img).unwrap();
        assert_eq!((bytes[24], bytes[25]), (16, 0));
        assert_eq!(png_from_bytes(&bytes).unwrap(), img);

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("g16.png");
        write_png(&path, &img).unwrap();
        assert_eq!(read_png(&path).unwrap(), img);
    }

    #[test]
    fn colour_is_read_as_luma() {
        // RGB with equal channels reads back exactly; a pure green pixel gets the green weight.
        let rgb = image::RgbImage::from_raw(2, 1, vec![90, 90, 90, 0, 255, 0]).unwrap();
        let mut out = Cursor::new(Vec::new());
        DynamicImage::ImageRgb8(rgb)
            .write_to(&mut out, ImageFormat::Png)
            .unwrap();
        let img = png_from_bytes(out.get_ref()).unwrap();
        let Pixels::Gray8(p) = img.pixels else {
            panic!("expected Gray8")
        };
        assert_eq!(p[0], 90);
        assert!((p[1] as i32 - 182).abs() <= 1, "green luma {}", p[1]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let bytes = png_to_bytes(&gray8()).unwrap();
        for cut in [0, 8, 20, bytes.len() / 2, bytes.len() - 5] {
            let err = png_from_bytes(&bytes[..cut]).unwrap_err();
            assert!(err.to_string().contains("PNG"), "cut {cut}: {err}");
        }
        assert!(png_from_bytes(b"definitely not a png file").is_err());

        // random corruption: errors or (for damaged pixel data with intact CRCs) images, no panic
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let big = png_to_bytes(&GrayImage {
            width: 40,
            height: 30,
            pixels: Pixels::Gray16((0..1200).map(|i| (i * 37) as u16).collect()),
        })
        .unwrap();
        for _ in 0..400 {
            let mut bad = big.clone();
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(0..bad.len());
                bad[i] = rng.random();
            }
            let _ = png_from_bytes(&bad);
        }

        let mut short = gray8();
        short.height = 4;
        let err = png_to_bytes(&short).unwrap_err().to_string();
        assert!(err.contains("7 x 4"), "{err}");

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("trunc.png");
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = read_png(&path).unwrap_err();
        assert_eq!(err.path(), path.as_path());
    }

    #[test]
    fn reads_real_lroc_and_middlebury_images() {
        let Some(root) = testdata("reads_real_lroc_and_middlebury_images") else {
            return;
        };
        // RGBA on disk, read as grey
        let pic = read_png(&root.join("lunar/aristarchus_imp/pic.png")).unwrap();
        assert_eq!((pic.width, pic.height), (968, 982));
        let Pixels::Gray8(p) = &pic.pixels else {
            panic!("expected Gray8")
        };
        assert_eq!(p.len(), 968 * 982);
        let mean = p.iter().map(|&x| x as f64).sum::<f64>() / p.len() as f64;
        let (lo, hi) = (p.iter().min().unwrap(), p.iter().max().unwrap());
        assert!(
            hi > lo && mean > 5.0 && mean < 250.0,
            "mean {mean}, {lo}..{hi}"
        );

        let frame = read_png(&root.join("flow/middlebury/Venus/frame10.png")).unwrap();
        assert_eq!((frame.width, frame.height), (420, 380));
        assert!(matches!(frame.pixels, Pixels::Gray8(_)));
    }
}
