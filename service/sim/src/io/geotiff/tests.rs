use super::*;
use crate::io::testdata;

fn geometry() -> GridGeometry {
    GridGeometry::new(-120.5, 340.25, 2.5, 4, 6).unwrap()
}

fn bands() -> Vec<Vec<f32>> {
    let mut a: Vec<f32> = (0..24).map(|i| i as f32 * 1.5 - 3.0).collect();
    let mut b: Vec<f32> = (0..24).map(|i| 1000.0 + i as f32).collect();
    let c: Vec<f32> = (0..24).map(|i| (i as f32).sin()).collect();
    a[5] = f32::NAN;
    b[0] = f32::NEG_INFINITY; // non-finite is nodata too
    b[23] = f32::NAN;
    vec![a, b, c]
}

fn same(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| (x.is_nan() && !y.is_finite()) || x == y)
}

/// A hand-made planar (PlanarConfiguration = 2) GeoTIFF with a tiepoint at pixel (I, J) and a
/// numeric GDAL_NODATA, to exercise what the writer never produces.
fn planar_tiff(
    bands: &[Vec<f32>],
    cols: usize,
    rows: usize,
    scale: [f64; 3],
    tiepoint: [f64; 6],
    raster_type: u16,
    nodata: &str,
) -> Vec<u8> {
    let n = bands.len();
    let mut out = Cursor::new(Vec::new());
    let mut encoder = TiffEncoder::new(&mut out).unwrap();
    let mut dir = encoder.image_directory().unwrap();
    let mut offsets = Vec::new();
    let mut counts = Vec::new();
    for band in bands {
        // two strips per band: rows_per_strip = ceil(rows / 2)
        let rps = rows.div_ceil(2);
        for chunk in band.chunks(rps * cols) {
            offsets.push(dir.write_data(chunk).unwrap() as u32);
            counts.push((chunk.len() * 4) as u32);
        }
    }
    dir.write_tag(Tag::ImageWidth, cols as u32).unwrap();
    dir.write_tag(Tag::ImageLength, rows as u32).unwrap();
    dir.write_tag(Tag::BitsPerSample, vec![32u16; n].as_slice())
        .unwrap();
    dir.write_tag(Tag::Compression, 1u16).unwrap();
    dir.write_tag(Tag::PhotometricInterpretation, 1u16).unwrap();
    dir.write_tag(Tag::StripOffsets, offsets.as_slice())
        .unwrap();
    dir.write_tag(Tag::SamplesPerPixel, n as u16).unwrap();
    dir.write_tag(Tag::RowsPerStrip, rows.div_ceil(2) as u32)
        .unwrap();
    dir.write_tag(Tag::StripByteCounts, counts.as_slice())
        .unwrap();
    dir.write_tag(Tag::PlanarConfiguration, 2u16).unwrap();
    dir.write_tag(Tag::ExtraSamples, vec![0u16; n - 1].as_slice())
        .unwrap();
    dir.write_tag(Tag::SampleFormat, vec![3u16; n].as_slice())
        .unwrap();
    dir.write_tag(Tag::Unknown(TAG_PIXEL_SCALE), scale.as_slice())
        .unwrap();
    dir.write_tag(Tag::Unknown(TAG_TIEPOINT), tiepoint.as_slice())
        .unwrap();
    let keys: [u16; 12] = [1, 1, 0, 2, 1024, 0, 1, 1, 1025, 0, 1, raster_type];
    dir.write_tag(Tag::Unknown(TAG_GEO_KEYS), keys.as_slice())
        .unwrap();
    dir.write_tag(Tag::Unknown(TAG_GDAL_NODATA), nodata)
        .unwrap();
    dir.finish().unwrap();
    out.into_inner()
}

#[test]
fn multi_band_round_trip_with_nan() {
    let g = geometry();
    let b = bands();
    let refs: Vec<&[f32]> = b.iter().map(Vec::as_slice).collect();
    let bytes = geotiff_to_bytes(&g, &refs).unwrap();
    let r = geotiff_from_bytes(&bytes).unwrap();
    assert_eq!(r.geometry, g);
    assert_eq!(r.bands.len(), 3);
    assert!(r.nodata.is_some_and(f64::is_nan), "nodata {:?}", r.nodata);
    for (got, want) in r.bands.iter().zip(&b) {
        assert!(same(got, want), "{got:?} != {want:?}");
    }
    assert!(r.bands[1][0].is_nan());
    assert_eq!(r.band(2), Some(b[2].as_slice()));
    assert_eq!(r.band(3), None);
}

#[test]
fn single_band_file_round_trip_has_no_nodata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("one.tif");
    // 300 rows x 100 cols: several strips
    let g = GridGeometry::new(5000.0, -2000.0, 0.75, 300, 100).unwrap();
    let band: Vec<f32> = (0..g.len()).map(|i| (i % 977) as f32 * 0.01).collect();
    write_geotiff(&path, &g, &[&band]).unwrap();
    let r = read_geotiff(&path).unwrap();
    assert_eq!(r.geometry, g);
    assert_eq!(r.nodata, None);
    assert_eq!(r.bands, vec![band]);
}

#[test]
fn reads_planar_with_tiepoint_offset_and_numeric_nodata() {
    let (cols, rows) = (5, 3);
    let a: Vec<f32> = (0..15).map(|i| i as f32).collect();
    let mut b: Vec<f32> = (0..15).map(|i| -(i as f32)).collect();
    b[7] = -9999.0;
    // tiepoint: pixel (I, J) = (2, 1) is at model (100, 50); cells 10 m
    let bytes = planar_tiff(
        &[a.clone(), b],
        cols,
        rows,
        [10.0, 10.0, 0.0],
        [2.0, 1.0, 0.0, 100.0, 50.0, 0.0],
        RASTER_PIXEL_IS_AREA,
        "-9999",
    );
    let r = geotiff_from_bytes(&bytes).unwrap();
    assert_eq!(
        r.geometry,
        GridGeometry::new(80.0, 60.0, 10.0, rows, cols).unwrap()
    );
    assert_eq!(r.nodata, Some(-9999.0));
    assert_eq!(r.bands[0], a);
    assert!(r.bands[1][7].is_nan());
    assert_eq!(r.bands[1][14], -14.0);

    // PixelIsPoint: the tiepoint is a cell centre, the corner is half a cell further out
    let bytes = planar_tiff(
        &[a.clone(), a],
        cols,
        rows,
        [10.0, 10.0, 0.0],
        [0.0, 0.0, 0.0, 100.0, 50.0, 0.0],
        RASTER_PIXEL_IS_POINT,
        "-inf",
    );
    let r = geotiff_from_bytes(&bytes).unwrap();
    assert_eq!(
        (r.geometry.origin_east_m, r.geometry.origin_north_m),
        (95.0, 55.0)
    );
    assert_eq!(r.nodata, Some(f64::NEG_INFINITY));
}

#[test]
fn bad_georeferencing_is_named() {
    let a: Vec<f32> = vec![1.0; 6];
    let err = |scale, tie, nodata| {
        geotiff_from_bytes(&planar_tiff(
            &[a.clone(), a.clone()],
            3,
            2,
            scale,
            tie,
            1,
            nodata,
        ))
        .unwrap_err()
        .to_string()
    };
    let tie = [0.0, 0.0, 0.0, 1.0, 2.0, 0.0];
    let e = err([1.0, 1.001, 0.0], tie, "0");
    assert!(
        e.contains("ModelPixelScaleTag (33550)") && e.contains("non-square"),
        "{e}"
    );
    let e = err([1.0, -1.0, 0.0], tie, "0");
    assert!(e.contains("ModelPixelScaleTag"), "{e}");
    let e = err([1.0, 1.0, 0.0], [0.0, 0.0, 0.0, f64::NAN, 2.0, 0.0], "0");
    assert!(e.contains("ModelTiepointTag"), "{e}");
    let e = err([1.0, 1.0, 0.0], tie, "none");
    assert!(e.contains("GDAL_NODATA"), "{e}");
    // within the 1e-9 relative tolerance: accepted
    assert!(
        geotiff_from_bytes(&planar_tiff(
            &[a.clone(), a.clone()],
            3,
            2,
            [1.0, 1.0 + 1e-12, 0.0],
            tie,
            1,
            "0"
        ))
        .is_ok()
    );

    // a plain TIFF without georeferencing
    let mut out = Cursor::new(Vec::new());
    TiffEncoder::new(&mut out)
        .unwrap()
        .write_image::<tiff::encoder::colortype::Gray32Float>(3, 2, &a)
        .unwrap();
    let e = geotiff_from_bytes(out.get_ref()).unwrap_err().to_string();
    assert!(e.contains("missing ModelPixelScaleTag"), "{e}");
}

#[test]
fn truncated_and_garbage_files_are_errors() {
    let g = geometry();
    let b = bands();
    let refs: Vec<&[f32]> = b.iter().map(Vec::as_slice).collect();
    let bytes = geotiff_to_bytes(&g, &refs).unwrap();
    for cut in [
        0,
        3,
        8,
        50,
        200,
        bytes.len() / 2,
        bytes.len() - 20,
        bytes.len() - 1,
    ] {
        assert!(
            geotiff_from_bytes(&bytes[..cut]).is_err(),
            "cut at {cut} read"
        );
    }
    assert!(geotiff_from_bytes(b"II*\0garbage garbage garbage").is_err());
    assert!(geotiff_from_bytes(b"not a tiff at all").is_err());
    // flipped bytes all over the file never panic
    for step in [7usize, 13, 31] {
        let mut bad = bytes.clone();
        for i in (4..bad.len()).step_by(step) {
            bad[i] ^= 0x5a;
        }
        let _ = geotiff_from_bytes(&bad);
    }

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.tif");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_geotiff(&path).unwrap_err();
    assert_eq!(e.path(), path.as_path(), "{e}");
}

#[test]
fn writer_checks_band_lengths() {
    let g = geometry();
    let good = vec![0.0f32; 24];
    let short = vec![0.0f32; 23];
    let e = geotiff_to_bytes(&g, &[&good, &short]).unwrap_err();
    assert!(
        matches!(
            e,
            IoError::BandLength {
                band: 1,
                expected: 24,
                got: 23,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("band 1"));
    assert!(geotiff_to_bytes(&g, &[]).is_err());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.tif");
    let e = write_geotiff(&path, &g, &[&short]).unwrap_err();
    assert_eq!(e.path(), path.as_path());
    assert!(!path.exists());
}

/// Horn (3x3) slope in degrees of interior cells, NaN where any neighbour is NaN.
fn horn_slope_deg(dem: &[f32], rows: usize, cols: usize, cell: f64) -> Vec<f64> {
    let z = |r: usize, c: usize| f64::from(dem[r * cols + c]);
    let mut out = vec![f64::NAN; rows * cols];
    for r in 1..rows - 1 {
        for c in 1..cols - 1 {
            let (a, b, cc) = (z(r - 1, c - 1), z(r - 1, c), z(r - 1, c + 1));
            let (d, f) = (z(r, c - 1), z(r, c + 1));
            let (g, h, i) = (z(r + 1, c - 1), z(r + 1, c), z(r + 1, c + 1));
            let dzdx = ((cc + 2.0 * f + i) - (a + 2.0 * d + g)) / (8.0 * cell);
            let dzdy = ((g + 2.0 * h + i) - (a + 2.0 * b + cc)) / (8.0 * cell);
            out[r * cols + c] = dzdx.hypot(dzdy).atan().to_degrees();
        }
    }
    out
}

fn mean_slope_error(r: &GeoRaster, dem_band: usize, slope_band: usize) -> (f64, usize) {
    let g = r.geometry;
    let horn = horn_slope_deg(&r.bands[dem_band], g.rows, g.cols, g.cell_size_m);
    let (mut sum, mut n) = (0.0, 0usize);
    for (h, s) in horn.iter().zip(&r.bands[slope_band]) {
        if h.is_finite() && s.is_finite() {
            sum += (h - f64::from(*s)).abs();
            n += 1;
        }
    }
    (sum / n as f64, n)
}

#[test]
fn real_lunar_dem_georeferencing_and_band_order() {
    let Some(root) = testdata("real_lunar_dem_georeferencing_and_band_order") else {
        return;
    };
    let r = read_geotiff(&root.join("lunar/aristarchus_imp/layers.tif")).unwrap();
    let g = r.geometry;
    // README: "256 x 237" is cols x rows (TIFF ImageWidth 256, ImageLength 237)
    assert_eq!((g.cols, g.rows), (256, 237));
    assert!(
        (g.cell_size_m - 4.764721).abs() < 1e-9,
        "cell {}",
        g.cell_size_m
    );
    // gdalinfo: Origin = (-609.884241, 565.200408)
    assert!((g.origin_east_m + 609.884241).abs() < 1e-6);
    assert!((g.origin_north_m - 565.200408).abs() < 1e-6);
    assert_eq!(r.bands.len(), 3);
    assert_eq!(r.nodata, Some(f64::NEG_INFINITY));
    assert!(
        r.bands
            .iter()
            .flatten()
            .all(|x| x.is_nan() || x.is_finite())
    );
    let (err, n) = mean_slope_error(&r, 0, 1);
    eprintln!("aristarchus_imp: Horn slope vs band 1: mean |diff| {err:.5} deg over {n} cells");
    assert!(n > 200 * 200, "only {n} comparable cells");
    assert!(err < 0.05, "mean |Horn - slope band| = {err} deg");
    // swapping the bands must fail the check (the test can tell band order)
    let (wrong, _) = mean_slope_error(&r, 1, 0);
    assert!(wrong > 1.0, "wrong order gives {wrong}");

    let h = read_geotiff(&root.join("lunar/herodotus_mons/layers.tif")).unwrap();
    assert_eq!((h.geometry.cols, h.geometry.rows), (256, 191));
    let (err, n) = mean_slope_error(&h, 1, 0);
    eprintln!("herodotus_mons: Horn slope vs band 0: mean |diff| {err:.5} deg over {n} cells");
    assert!(err < 0.1, "herodotus mean |diff| {err}");

    let cp = read_geotiff(&root.join("lunar/aristarchus_cp/layers.tif")).unwrap();
    assert_eq!(
        (cp.geometry.cols, cp.geometry.rows, cp.bands.len()),
        (256, 244, 5)
    );
    assert!((cp.geometry.cell_size_m - 214.023094).abs() < 1e-6);
}

#[test]
fn gdalinfo_reads_what_we_write() {
    let Ok(output) = std::process::Command::new("gdalinfo")
        .arg("--version")
        .output()
    else {
        eprintln!(
            "SKIPPED gdalinfo_reads_what_we_write: gdalinfo not on PATH (apt install gdal-bin)"
        );
        return;
    };
    assert!(output.status.success());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("check.tif");
    let g = GridGeometry::new(-609.884241, 565.200408, 4.764721, 5, 7).unwrap();
    let mut a = vec![1.5f32; g.len()];
    a[3] = f32::NAN;
    let b = vec![-2.0f32; g.len()];
    write_geotiff(&path, &g, &[&a, &b]).unwrap();
    let out = std::process::Command::new("gdalinfo")
        .arg("-stats")
        .arg(&path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let errors = String::from_utf8_lossy(&out.stderr);
    eprintln!("{text}{errors}");
    assert!(out.status.success(), "gdalinfo failed: {errors}");
    assert!(text.contains("Size is 7, 5"), "{text}");
    assert!(
        text.contains("Pixel Size = (4.764721000000000,-4.764721000000000)"),
        "{text}"
    );
    assert!(
        text.contains("Origin = (-609.88424") && text.contains(",565.20040"),
        "{text}"
    );
    assert!(text.contains("Band 2 Block="), "{text}");
    assert!(text.contains("Type=Float32"), "{text}");
    assert!(text.contains("NoData Value=nan"), "{text}");
    assert!(text.contains("AREA_OR_POINT=Area"), "{text}");
    assert!(!errors.contains("ERROR"), "{errors}");
}

#[test]
fn random_corruption_never_panics() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let g = geometry();
    let b = bands();
    let refs: Vec<&[f32]> = b.iter().map(Vec::as_slice).collect();
    let chunky = geotiff_to_bytes(&g, &refs).unwrap();
    let planar = planar_tiff(
        &b,
        6,
        4,
        [2.5, 2.5, 0.0],
        [0.0, 0.0, 0.0, 1.0, 2.0, 0.0],
        1,
        "-inf",
    );
    let mut errors = 0;
    for round in 0..600 {
        let mut bad = if round % 2 == 0 {
            chunky.clone()
        } else {
            planar.clone()
        };
        for _ in 0..rng.random_range(1..6) {
            let i = rng.random_range(0..bad.len());
            bad[i] = rng.random();
        }
        if rng.random_bool(0.3) {
            bad.truncate(rng.random_range(0..bad.len()));
        }
        errors += usize::from(geotiff_from_bytes(&bad).is_err());
    }
    assert!(errors > 50, "only {errors} of 600 corruptions detected");
}

#[test]
fn lying_header_is_refused_before_allocating() {
    // a valid file whose ImageWidth / ImageLength claim 8192 x 8192
    let g = geometry();
    let b = bands();
    let refs: Vec<&[f32]> = b.iter().map(Vec::as_slice).collect();
    let mut bytes = geotiff_to_bytes(&g, &refs).unwrap();
    let ifd = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    let n = u16::from_le_bytes(bytes[ifd..ifd + 2].try_into().unwrap()) as usize;
    for e in 0..n {
        let at = ifd + 2 + 12 * e;
        let tag = u16::from_le_bytes(bytes[at..at + 2].try_into().unwrap());
        if tag == 256 || tag == 257 {
            // SHORT or LONG, value inline
            let ty = u16::from_le_bytes(bytes[at + 2..at + 4].try_into().unwrap());
            if ty == 3 {
                bytes[at + 8..at + 10].copy_from_slice(&8192u16.to_le_bytes());
            } else {
                bytes[at + 8..at + 12].copy_from_slice(&8192u32.to_le_bytes());
            }
        }
    }
    let e = geotiff_from_bytes(&bytes).unwrap_err().to_string();
    assert!(e.contains("truncated") || e.contains("TIFF"), "{e}");
}
