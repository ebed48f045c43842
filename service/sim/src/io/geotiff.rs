//! Float32 GeoTIFF rasters, single- or multi-band, with georeferencing as a
//! [`GridGeometry`].
//!
//! Georeferencing is read from and written to the GeoTIFF tags by hand:
//! `ModelPixelScaleTag` (33550), `ModelTiepointTag` (33922), `GeoKeyDirectoryTag` (34735) and
//! GDAL's `GDAL_NODATA` (42113, ASCII). The map frame is (east, north) = projected (x, y); the
//! grid is north-up (row 0 north) with square cells, and its origin is the upper-left OUTER
//! corner of pixel (0, 0).
//!
//! Reading: the origin is `X - I * sx, Y + J * sy` from the first tiepoint (I, J, K, X, Y, Z)
//! and the pixel scale (sx, sy); PixelIsArea is assumed unless the GeoKeyDirectory says
//! `GTRasterTypeGeoKey = PixelIsPoint`, in which case the tiepoint is a pixel centre and the
//! origin moves half a cell out. Samples may be chunky (interleaved) or planar, float32, float64
//! or 8/16/32-bit integers (converted to f32). Values equal to GDAL_NODATA, and every infinite
//! or NaN value, become NaN in the returned bands; [`GeoRaster::nodata`] keeps the file's value.
//!
//! Writing: uncompressed float32, chunky, with ModelPixelScale, one ModelTiepoint at (0, 0),
//! a GeoKeyDirectory (GTModelTypeGeoKey = 1 projected, GTRasterTypeGeoKey = 1 PixelIsArea,
//! ProjectedCSTypeGeoKey = 32767 user-defined, linear unit metre) and, when any value is NaN or
//! infinite, `GDAL_NODATA = "nan"` (non-finite values are written as NaN; `gdalinfo` reports
//! `NoData Value=nan`, and NaN round-trips through GDAL unchanged).

use std::io::Cursor;
use std::path::Path;

use pinpoint_core::terrain::GridGeometry;
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::encoder::TiffEncoder;
use tiff::tags::Tag;

use super::{IoError, memory, read_all, write_all};

const TAG_PIXEL_SCALE: u16 = 33550;
const TAG_TIEPOINT: u16 = 33922;
const TAG_TRANSFORMATION: u16 = 34264;
const TAG_GEO_KEYS: u16 = 34735;
const TAG_GEO_ASCII: u16 = 34737;
const TAG_GDAL_METADATA: u16 = 42112;
const TAG_GDAL_NODATA: u16 = 42113;

const KEY_MODEL_TYPE: u16 = 1024;
const KEY_RASTER_TYPE: u16 = 1025;
const KEY_CITATION: u16 = 1026;
const KEY_PROJECTED_CS: u16 = 3072;
const KEY_PROJ_LINEAR_UNITS: u16 = 3076;
const MODEL_TYPE_PROJECTED: u16 = 1;
const RASTER_PIXEL_IS_AREA: u16 = 1;
const RASTER_PIXEL_IS_POINT: u16 = 2;
const USER_DEFINED: u16 = 32767;
const LINEAR_METER: u16 = 9001;

/// Relative tolerance on |scale_x| == |scale_y| (GridGeometry cells are square).
const SQUARE_TOLERANCE: f64 = 1e-9;
/// Largest decoded image accepted, in bytes (all bands).
const MAX_DECODED_BYTES: usize = 1 << 30;
/// Target strip size when writing.
const STRIP_BYTES: usize = 64 * 1024;
/// What the writer describes the coordinate system as.
const CITATION: &str = "Pinpoint map frame: local East-North-Up tangent plane, metres|";

/// A georeferenced raster: `bands[b]` holds `geometry.rows * geometry.cols` values, row-major,
/// row 0 north. NaN marks nodata.
#[derive(Debug, Clone, PartialEq)]
pub struct GeoRaster {
    pub geometry: GridGeometry,
    pub bands: Vec<Vec<f32>>,
    /// The file's GDAL_NODATA value, if it had one (its cells are NaN in `bands`).
    pub nodata: Option<f64>,
}

impl GeoRaster {
    /// Band `index`, if there is one.
    pub fn band(&self, index: usize) -> Option<&[f32]> {
        self.bands.get(index).map(Vec::as_slice)
    }
}

fn geo_error(reason: impl Into<String>) -> IoError {
    IoError::GeoTiff {
        path: memory(),
        reason: reason.into(),
    }
}

fn tiff_error(source: tiff::TiffError) -> IoError {
    IoError::Tiff {
        path: memory(),
        source,
    }
}

/// Reads a GeoTIFF file.
pub fn read_geotiff(path: &Path) -> Result<GeoRaster, IoError> {
    let bytes = read_all(path)?;
    geotiff_from_bytes(&bytes).map_err(|e| e.at(path))
}

/// Writes `bands` (each `geometry.rows * geometry.cols` values, row-major, row 0 north) as a
/// float32 GeoTIFF.
pub fn write_geotiff(
    path: &Path,
    geometry: &GridGeometry,
    bands: &[&[f32]],
) -> Result<(), IoError> {
    let bytes = geotiff_to_bytes(geometry, bands).map_err(|e| e.at(path))?;
    write_all(path, &bytes)
}

/// The first `count` values of a double-valued tag, or an error naming the tag.
fn f64_tag(
    decoder: &mut Decoder<Cursor<&[u8]>>,
    code: u16,
    name: &str,
) -> Result<Option<Vec<f64>>, IoError> {
    match decoder.find_tag(Tag::Unknown(code)).map_err(tiff_error)? {
        None => Ok(None),
        Some(value) => value
            .into_f64_vec()
            .map(Some)
            .map_err(|e| geo_error(format!("{name} ({code}) is not a list of numbers: {e}"))),
    }
}

/// Finds a GeoKey's SHORT value (stored inline, location 0) in a GeoKeyDirectory.
fn geo_key(directory: &[u16], key: u16) -> Option<u16> {
    let count = usize::from(*directory.get(3)?);
    directory
        .get(4..)?
        .chunks_exact(4)
        .take(count)
        .find(|entry| entry.first() == Some(&key) && entry.get(1) == Some(&0))
        .and_then(|entry| entry.get(3).copied())
}

fn parse_nodata(text: &str) -> Result<f64, IoError> {
    let trimmed = text.trim_matches(|c: char| c == '\0' || c.is_whitespace());
    trimmed.parse::<f64>().map_err(|_| {
        geo_error(format!(
            "GDAL_NODATA ({TAG_GDAL_NODATA}) {text:?} is not a number"
        ))
    })
}

/// Origin (upper-left outer corner) and cell size from the georeferencing tags.
fn georeference(
    scale: Option<Vec<f64>>,
    tiepoint: Option<Vec<f64>>,
    has_transformation: bool,
    raster_type: Option<u16>,
) -> Result<(f64, f64, f64), IoError> {
    let Some(scale) = scale else {
        return Err(geo_error(if has_transformation {
            format!(
                "ModelTransformationTag ({TAG_TRANSFORMATION}) georeferencing is not supported; \
                 need ModelPixelScaleTag ({TAG_PIXEL_SCALE}) + ModelTiepointTag ({TAG_TIEPOINT})"
            )
        } else {
            format!("missing ModelPixelScaleTag ({TAG_PIXEL_SCALE}): not georeferenced")
        }));
    };
    let Some(tiepoint) = tiepoint else {
        return Err(geo_error(format!(
            "missing ModelTiepointTag ({TAG_TIEPOINT}): not georeferenced"
        )));
    };
    let (Some(&sx), Some(&sy)) = (scale.first(), scale.get(1)) else {
        return Err(geo_error(format!(
            "ModelPixelScaleTag ({TAG_PIXEL_SCALE}) has {} values, expected 3",
            scale.len()
        )));
    };
    if !(sx.is_finite() && sy.is_finite() && sx > 0.0 && sy > 0.0) {
        return Err(geo_error(format!(
            "ModelPixelScaleTag ({TAG_PIXEL_SCALE}) ({sx}, {sy}) must be finite and > 0 \
             (a north-up grid)"
        )));
    }
    if (sx - sy).abs() > SQUARE_TOLERANCE * sx.max(sy) {
        return Err(geo_error(format!(
            "ModelPixelScaleTag ({TAG_PIXEL_SCALE}) has non-square cells {sx} x {sy}; \
             grids need square cells"
        )));
    }
    if tiepoint.len() < 6 || tiepoint.len() % 6 != 0 {
        return Err(geo_error(format!(
            "ModelTiepointTag ({TAG_TIEPOINT}) has {} values, expected 6 per tiepoint",
            tiepoint.len()
        )));
    }
    if tiepoint.len() > 6 {
        return Err(geo_error(format!(
            "ModelTiepointTag ({TAG_TIEPOINT}) has {} tiepoints; only one (with a pixel scale) \
             is supported",
            tiepoint.len() / 6
        )));
    }
    let (Some(&i), Some(&j), Some(&x), Some(&y)) = (
        tiepoint.first(),
        tiepoint.get(1),
        tiepoint.get(3),
        tiepoint.get(4),
    ) else {
        return Err(geo_error(format!(
            "ModelTiepointTag ({TAG_TIEPOINT}) is short"
        )));
    };
    // PixelIsPoint: raster (I, J) is the centre of a pixel, so the outer corner is half a cell
    // further out.
    let shift = if raster_type == Some(RASTER_PIXEL_IS_POINT) {
        0.5
    } else {
        0.0
    };
    let origin_east = x - (i + shift) * sx;
    let origin_north = y + (j + shift) * sy;
    if !(origin_east.is_finite() && origin_north.is_finite()) {
        return Err(geo_error(format!(
            "ModelTiepointTag ({TAG_TIEPOINT}) gives a non-finite origin"
        )));
    }
    Ok((origin_east, origin_north, sx))
}

fn to_f32(result: DecodingResult) -> Result<Vec<f32>, IoError> {
    Ok(match result {
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::U8(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::I8(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::U16(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::I16(v) => v.into_iter().map(f32::from).collect(),
        DecodingResult::U32(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::I32(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::F16(_) | DecodingResult::U64(_) | DecodingResult::I64(_) => {
            return Err(geo_error(
                "unsupported sample type (16-bit float or 64-bit integer)",
            ));
        }
    })
}

/// Parses the bytes of a GeoTIFF (the first image of the file).
///
/// The `tiff` crate (0.11.3) can panic on some corrupt headers (an unchecked multiplication in
/// its strip-count check overflows in debug builds); such a panic is caught here and returned as
/// an [`IoError::GeoTiff`], so bad input never takes the caller down. (The default panic hook
/// still prints its message.)
pub fn geotiff_from_bytes(bytes: &[u8]) -> Result<GeoRaster, IoError> {
    std::panic::catch_unwind(|| decode(bytes)).unwrap_or_else(|_| {
        Err(geo_error(
            "corrupt TIFF: the TIFF decoder failed internally on this file",
        ))
    })
}

fn decode(bytes: &[u8]) -> Result<GeoRaster, IoError> {
    let mut limits = Limits::default();
    limits.decoding_buffer_size = MAX_DECODED_BYTES;
    let mut decoder = Decoder::new(Cursor::new(bytes))
        .map_err(tiff_error)?
        .with_limits(limits);
    let (width, height) = decoder.dimensions().map_err(tiff_error)?;

    let scale = f64_tag(&mut decoder, TAG_PIXEL_SCALE, "ModelPixelScaleTag")?;
    let tiepoint = f64_tag(&mut decoder, TAG_TIEPOINT, "ModelTiepointTag")?;
    let has_transformation = decoder
        .find_tag(Tag::Unknown(TAG_TRANSFORMATION))
        .map_err(tiff_error)?
        .is_some();
    let geo_keys = match decoder
        .find_tag(Tag::Unknown(TAG_GEO_KEYS))
        .map_err(tiff_error)?
    {
        None => None,
        Some(v) => Some(v.into_u16_vec().map_err(|e| {
            geo_error(format!(
                "GeoKeyDirectoryTag ({TAG_GEO_KEYS}) is not a list of shorts: {e}"
            ))
        })?),
    };
    let raster_type = geo_keys
        .as_deref()
        .and_then(|d| geo_key(d, KEY_RASTER_TYPE));
    let nodata = match decoder
        .find_tag(Tag::Unknown(TAG_GDAL_NODATA))
        .map_err(tiff_error)?
    {
        None => None,
        Some(v) => {
            let text = v.into_string().map_err(|e| {
                geo_error(format!("GDAL_NODATA ({TAG_GDAL_NODATA}) is not ASCII: {e}"))
            })?;
            Some(parse_nodata(&text)?)
        }
    };

    let (origin_east, origin_north, cell) =
        georeference(scale, tiepoint, has_transformation, raster_type)?;
    let geometry = GridGeometry::new(
        origin_east,
        origin_north,
        cell,
        height as usize,
        width as usize,
    )
    .map_err(|source| IoError::Grid {
        path: memory(),
        source,
    })?;

    let colortype = decoder.colortype().map_err(tiff_error)?;
    let samples = usize::from(colortype.num_samples());
    let planar = decoder
        .find_tag_unsigned::<u16>(Tag::PlanarConfiguration)
        .map_err(tiff_error)?
        .unwrap_or(1);
    if samples == 0 {
        return Err(geo_error("image has no samples per pixel"));
    }
    let cells = geometry.len();
    let Some(expected) = cells.checked_mul(samples) else {
        return Err(geo_error("image too large"));
    };
    // An uncompressed image cannot hold more pixels than the file has bytes: refuse before
    // allocating for a truncated or lying header.
    let compression = decoder
        .find_tag_unsigned::<u16>(Tag::Compression)
        .map_err(tiff_error)?
        .unwrap_or(1);
    let needed = expected.saturating_mul(usize::from(colortype.bit_depth()).div_ceil(8));
    if compression == 1 && needed > bytes.len() {
        return Err(geo_error(format!(
            "truncated: {} x {} x {samples} bands of {} bits need {needed} bytes, file has {}",
            geometry.cols,
            geometry.rows,
            colortype.bit_depth(),
            bytes.len()
        )));
    }
    let mut result = DecodingResult::F32(Vec::new());
    let layout = decoder
        .read_image_to_buffer(&mut result)
        .map_err(tiff_error)?;
    if result.as_buffer(0).as_bytes().len() < layout.complete_len {
        return Err(geo_error(format!(
            "image of {samples} planar bands is larger than the {MAX_DECODED_BYTES}-byte limit"
        )));
    }
    let values = to_f32(result)?;
    if values.len() < expected {
        return Err(geo_error(format!(
            "decoded {} values, expected {} x {} x {samples} bands = {expected}",
            values.len(),
            geometry.cols,
            geometry.rows
        )));
    }

    let clean = |x: f32| -> f32 {
        let is_nodata = nodata.is_some_and(|nd| f64::from(x) == nd || x == nd as f32);
        if !x.is_finite() || is_nodata {
            f32::NAN
        } else {
            x
        }
    };
    let bands: Vec<Vec<f32>> = if planar == 2 {
        values
            .chunks_exact(cells)
            .take(samples)
            .map(|plane| plane.iter().copied().map(clean).collect())
            .collect()
    } else {
        (0..samples)
            .map(|b| {
                values
                    .iter()
                    .skip(b)
                    .step_by(samples)
                    .take(cells)
                    .copied()
                    .map(clean)
                    .collect()
            })
            .collect()
    };
    if bands.len() != samples || bands.iter().any(|b| b.len() != cells) {
        return Err(geo_error("decoded bands do not match the image size"));
    }
    Ok(GeoRaster {
        geometry,
        bands,
        nodata,
    })
}

/// Encodes `bands` as the bytes of a float32 GeoTIFF (see the module docs for the tags).
pub fn geotiff_to_bytes(geometry: &GridGeometry, bands: &[&[f32]]) -> Result<Vec<u8>, IoError> {
    geotiff_to_bytes_named(geometry, bands, &[])
}

/// Writes named bands: as [`write_geotiff`], with each band's name as its GDAL description
/// (`names` empty: no names).
pub fn write_geotiff_named(
    path: &Path,
    geometry: &GridGeometry,
    bands: &[&[f32]],
    names: &[&str],
) -> Result<(), IoError> {
    let bytes = geotiff_to_bytes_named(geometry, bands, names).map_err(|e| e.at(path))?;
    write_all(path, &bytes)
}

/// GDAL's band descriptions: the `GDAL_METADATA` XML (`gdalinfo` shows them as
/// `Description = ...`, rasterio as `descriptions`).
fn gdal_metadata(names: &[&str]) -> String {
    let mut xml = String::from("<GDALMetadata>");
    for (band, name) in names.iter().enumerate() {
        let escaped = name
            .replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
            .replace('"', "&quot;");
        xml.push_str(&format!(
            "<Item name=\"DESCRIPTION\" sample=\"{band}\" role=\"description\">{escaped}</Item>"
        ));
    }
    xml.push_str("</GDALMetadata>");
    xml
}

/// [`geotiff_to_bytes`] with band names (see [`write_geotiff_named`]).
pub fn geotiff_to_bytes_named(
    geometry: &GridGeometry,
    bands: &[&[f32]],
    names: &[&str],
) -> Result<Vec<u8>, IoError> {
    if !names.is_empty() && names.len() != bands.len() {
        return Err(geo_error(format!(
            "{} band names for {} bands",
            names.len(),
            bands.len()
        )));
    }
    let geometry = GridGeometry::new(
        geometry.origin_east_m,
        geometry.origin_north_m,
        geometry.cell_size_m,
        geometry.rows,
        geometry.cols,
    )
    .map_err(|source| IoError::Grid {
        path: memory(),
        source,
    })?;
    let (rows, cols) = (geometry.rows, geometry.cols);
    let cells = geometry.len();
    let n = bands.len();
    let Ok(n16) = u16::try_from(n) else {
        return Err(geo_error(format!("{n} bands; at most 65535")));
    };
    if n == 0 {
        return Err(geo_error("no bands to write"));
    }
    for (band, values) in bands.iter().enumerate() {
        if values.len() != cells {
            return Err(IoError::BandLength {
                path: memory(),
                band,
                expected: cells,
                got: values.len(),
            });
        }
    }
    let total_bytes = cells.saturating_mul(n).saturating_mul(4);
    if total_bytes > u32::MAX as usize - (1 << 20) {
        return Err(geo_error(format!(
            "{total_bytes} bytes of pixels do not fit a classic TIFF"
        )));
    }
    let has_nodata = bands.iter().any(|b| b.iter().any(|x| !x.is_finite()));
    let row_bytes = cols * n * 4;
    let rows_per_strip = (STRIP_BYTES / row_bytes).clamp(1, rows);
    // rows, cols <= GridGeometry::MAX_SIDE, so these fit u32.
    let to_u32 = |x: usize| u32::try_from(x).map_err(|_| geo_error("size does not fit u32"));

    let mut out = Cursor::new(Vec::with_capacity(total_bytes + 4096));
    let mut encoder = TiffEncoder::new(&mut out).map_err(tiff_error)?;
    let mut dir = encoder.image_directory().map_err(tiff_error)?;

    let mut offsets: Vec<u32> = Vec::new();
    let mut counts: Vec<u32> = Vec::new();
    let mut strip: Vec<f32> = Vec::with_capacity(rows_per_strip * cols * n);
    for first_row in (0..rows).step_by(rows_per_strip) {
        strip.clear();
        let start = first_row * cols;
        let end = ((first_row + rows_per_strip).min(rows)) * cols;
        for cell in start..end {
            for band in bands {
                let x = band.get(cell).copied().unwrap_or(f32::NAN);
                strip.push(if x.is_finite() { x } else { f32::NAN });
            }
        }
        let offset = dir.write_data(strip.as_slice()).map_err(tiff_error)?;
        offsets
            .push(u32::try_from(offset).map_err(|_| geo_error("file larger than a classic TIFF"))?);
        counts.push(to_u32(strip.len() * 4)?);
    }

    let t = |r: tiff::TiffResult<()>| r.map_err(tiff_error);
    t(dir.write_tag(Tag::ImageWidth, to_u32(cols)?))?;
    t(dir.write_tag(Tag::ImageLength, to_u32(rows)?))?;
    t(dir.write_tag(Tag::BitsPerSample, vec![32u16; n].as_slice()))?;
    t(dir.write_tag(Tag::Compression, 1u16))?;
    t(dir.write_tag(Tag::PhotometricInterpretation, 1u16))?; // BlackIsZero
    t(dir.write_tag(Tag::StripOffsets, offsets.as_slice()))?;
    t(dir.write_tag(Tag::SamplesPerPixel, n16))?;
    t(dir.write_tag(Tag::RowsPerStrip, to_u32(rows_per_strip)?))?;
    t(dir.write_tag(Tag::StripByteCounts, counts.as_slice()))?;
    t(dir.write_tag(Tag::PlanarConfiguration, 1u16))?; // chunky
    if n > 1 {
        // the bands after the first are plain data, not alpha
        t(dir.write_tag(Tag::ExtraSamples, vec![0u16; n - 1].as_slice()))?;
    }
    t(dir.write_tag(Tag::SampleFormat, vec![3u16; n].as_slice()))?; // IEEE float
    let cell = geometry.cell_size_m;
    t(dir.write_tag(Tag::Unknown(TAG_PIXEL_SCALE), [cell, cell, 0.0].as_slice()))?;
    t(dir.write_tag(
        Tag::Unknown(TAG_TIEPOINT),
        [
            0.0,
            0.0,
            0.0,
            geometry.origin_east_m,
            geometry.origin_north_m,
            0.0,
        ]
        .as_slice(),
    ))?;
    let citation_len = to_u32(CITATION.len())?;
    let citation_len = u16::try_from(citation_len).map_err(|_| geo_error("citation too long"))?;
    #[rustfmt::skip]
    let keys: [u16; 24] = [
        1, 1, 0, 5, // version 1.1.0, 5 keys, sorted by id
        KEY_MODEL_TYPE, 0, 1, MODEL_TYPE_PROJECTED,
        KEY_RASTER_TYPE, 0, 1, RASTER_PIXEL_IS_AREA,
        KEY_CITATION, TAG_GEO_ASCII, citation_len, 0,
        KEY_PROJECTED_CS, 0, 1, USER_DEFINED,
        KEY_PROJ_LINEAR_UNITS, 0, 1, LINEAR_METER,
    ];
    t(dir.write_tag(Tag::Unknown(TAG_GEO_KEYS), keys.as_slice()))?;
    t(dir.write_tag(Tag::Unknown(TAG_GEO_ASCII), CITATION))?;
    if !names.is_empty() {
        t(dir.write_tag(
            Tag::Unknown(TAG_GDAL_METADATA),
            gdal_metadata(names).as_str(),
        ))?;
    }
    if has_nodata {
        t(dir.write_tag(Tag::Unknown(TAG_GDAL_NODATA), "nan"))?;
    }
    dir.finish().map_err(tiff_error)?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests;
