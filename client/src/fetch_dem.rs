//! `pinpoint fetch-dem`, and the encoders pinpointd's HTTP exports share with it: the fused DEM
//! and the hazard layers as georeferenced float32 GeoTIFF, and their PNG renders.
//!
//! Both sides encode the same wire messages ([`v1::Dem`], [`v1::HazardMap`]) with the same
//! functions, so `pinpoint fetch-dem --out dem.tif` (over gRPC GetDem) writes the bytes that
//! `GET /api/v1/dem.tif` serves for the same map.
//!
//! - DEM GeoTIFF: band 1 `elevation` (m), band 2 `sigma` (the LIDAR mean's 1-sigma, m, NaN with
//!   fewer than 2 returns; left out when the map has none), NaN nodata, band names as GDAL
//!   descriptions ([`pinpoint_sim::io::geotiff`] writes the georeferencing: ModelPixelScale,
//!   ModelTiepoint at the north-west outer corner, map frame ENU metres).
//! - Hazard GeoTIFF: one named band per layer, in the order of `pinpoint_core::hazard::layers::LAYERS`,
//!   as `pinpoint hazard --out` writes.
//! - PNG renders, 8-bit grey: value 0 is nodata (NaN, and the hillshade's border), valid cells
//!   are 1..=255 (as `gdaldem hillshade` does). The DEM renders as a hillshade (sun azimuth
//!   315 deg, elevation 45 deg, Horn gradient); a hazard layer as a linear grey ramp from its
//!   smallest (1) to its largest (255) finite value ([`Ramp`]).

use std::path::PathBuf;

use pinpoint_core::frame::Pixels;
use pinpoint_core::terrain::GridGeometry;
use pinpoint_proto::v1;
use pinpoint_sim::io;
use serde_json::json;

use crate::{ClientError, PerceptionClient};

/// The DEM GeoTIFF's band names.
pub const ELEVATION_BAND: &str = "elevation";
pub const SIGMA_BAND: &str = "sigma";

/// Hillshade sun azimuth, degrees clockwise from north (gdaldem's default).
pub const HILLSHADE_AZIMUTH_DEG: f64 = 315.0;
/// Hillshade sun elevation, degrees (gdaldem's default).
pub const HILLSHADE_ELEVATION_DEG: f64 = 45.0;

/// A wire geometry as a checked grid.
pub fn geometry_of(g: Option<&v1::GridGeometry>) -> Result<GridGeometry, String> {
    let g = g.ok_or("the map has no geometry")?;
    GridGeometry::new(
        g.origin_east_m,
        g.origin_north_m,
        g.cell_size_m,
        g.rows as usize,
        g.cols as usize,
    )
    .map_err(|e| format!("the map's geometry: {e}"))
}

/// The DEM's bands and their names: elevation, and sigma when the map has one per cell.
fn dem_bands(dem: &v1::Dem) -> (Vec<&[f32]>, Vec<&'static str>) {
    let mut bands = vec![dem.elevation_m.as_slice()];
    let mut names = vec![ELEVATION_BAND];
    if !dem.sigma_m.is_empty() && dem.sigma_m.len() == dem.elevation_m.len() {
        bands.push(dem.sigma_m.as_slice());
        names.push(SIGMA_BAND);
    }
    (bands, names)
}

/// The DEM as float32 GeoTIFF bytes (see the module docs for the bands).
pub fn dem_geotiff(dem: &v1::Dem) -> Result<Vec<u8>, String> {
    let geometry = geometry_of(dem.geometry.as_ref())?;
    let (bands, names) = dem_bands(dem);
    io::geotiff_to_bytes_named(&geometry, &bands, &names).map_err(|e| e.to_string())
}

/// Hazard layers as float32 GeoTIFF bytes, one band per layer named as the layer.
pub fn hazard_geotiff(map: &v1::HazardMap) -> Result<Vec<u8>, String> {
    let geometry = geometry_of(map.geometry.as_ref())?;
    if map.layers.is_empty() {
        return Err("the hazard map has no layers".to_owned());
    }
    let bands: Vec<&[f32]> = map.layers.iter().map(|l| l.values.as_slice()).collect();
    let names: Vec<&str> = map.layers.iter().map(|l| l.name.as_str()).collect();
    io::geotiff_to_bytes_named(&geometry, &bands, &names).map_err(|e| e.to_string())
}

/// An 8-bit grey image of the grid as PNG bytes.
fn png(geometry: &GridGeometry, pixels: Vec<u8>) -> Result<Vec<u8>, String> {
    io::png_to_bytes(&io::GrayImage {
        width: geometry.cols,
        height: geometry.rows,
        pixels: Pixels::Gray8(pixels),
    })
    .map_err(|e| e.to_string())
}

/// Hillshade pixels of an elevation grid: 1 + 254 * max(0, cos(angle between the surface
/// normal and the sun)), 0 where the Horn gradient is unknown (NaN cells, their neighbours and
/// the border).
pub fn hillshade(elevation_m: &[f32], geometry: &GridGeometry) -> Result<Vec<u8>, String> {
    let (dx, dy) = pinpoint_core::hazard::slope::horn_gradient(elevation_m, geometry)
        .map_err(|e| e.to_string())?;
    let (az, el) = (
        HILLSHADE_AZIMUTH_DEG.to_radians(),
        HILLSHADE_ELEVATION_DEG.to_radians(),
    );
    let sun = [az.sin() * el.cos(), az.cos() * el.cos(), el.sin()];
    Ok(dx
        .iter()
        .zip(&dy)
        .map(|(&gx, &gy)| {
            if !(gx.is_finite() && gy.is_finite()) {
                return 0;
            }
            let (gx, gy) = (f64::from(gx), f64::from(gy));
            let cos = (-gx * sun[0] - gy * sun[1] + sun[2]) / (gx * gx + gy * gy + 1.0).sqrt();
            1 + (254.0 * cos.max(0.0)).round() as u8
        })
        .collect())
}

/// The DEM's hillshade as PNG bytes.
pub fn dem_png(dem: &v1::Dem) -> Result<Vec<u8>, String> {
    let geometry = geometry_of(dem.geometry.as_ref())?;
    png(&geometry, hillshade(&dem.elevation_m, &geometry)?)
}

/// The value range a grey ramp spans: `min` renders as 1, `max` as 255.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    pub min: f32,
    pub max: f32,
}

impl Ramp {
    /// The range of the finite values, None when there is none.
    pub fn of(values: &[f32]) -> Option<Ramp> {
        values
            .iter()
            .filter(|v| v.is_finite())
            .fold(None, |r: Option<Ramp>, &v| {
                Some(r.map_or(Ramp { min: v, max: v }, |r| Ramp {
                    min: r.min.min(v),
                    max: r.max.max(v),
                }))
            })
    }

    /// The pixel of a value: 0 for NaN, 1..=255 over the range (128 when the range is one
    /// value).
    pub fn pixel(&self, v: f32) -> u8 {
        if !v.is_finite() {
            return 0;
        }
        let span = f64::from(self.max) - f64::from(self.min);
        if span <= 0.0 {
            return 128;
        }
        let t = ((f64::from(v) - f64::from(self.min)) / span).clamp(0.0, 1.0);
        1 + (254.0 * t).round() as u8
    }

    /// As the `X-Pinpoint-Range` header writes it: "MIN,MAX".
    pub fn header(&self) -> String {
        format!("{},{}", self.min, self.max)
    }
}

/// One layer as a grey-ramp PNG, with the ramp's range (None: no finite value, all black).
pub fn layer_png(
    geometry: &GridGeometry,
    values: &[f32],
) -> Result<(Vec<u8>, Option<Ramp>), String> {
    if values.len() != geometry.len() {
        return Err(format!(
            "the layer has {} values for {} cells",
            values.len(),
            geometry.len()
        ));
    }
    let ramp = Ramp::of(values);
    let pixels = match ramp {
        Some(r) => values.iter().map(|&v| r.pixel(v)).collect(),
        None => vec![0; values.len()],
    };
    Ok((png(geometry, pixels)?, ramp))
}

/// `pinpoint fetch-dem` arguments (the server address comes from the caller).
#[derive(Debug, Clone, clap::Args)]
pub struct FetchDemArgs {
    /// The file to write: a GeoTIFF (the DEM's elevation and sigma bands; with --hazard every
    /// hazard layer as a named band) or, with --png, a PNG render.
    #[arg(long)]
    pub out: PathBuf,
    /// Fetch the hazard layers (GetHazardMap) instead of the DEM (GetDem).
    #[arg(long)]
    pub hazard: bool,
    /// Write the PNG render instead of GeoTIFF: the DEM's hillshade, or with --hazard the
    /// --layer as a grey ramp. 8-bit grey, 0 = nodata.
    #[arg(long)]
    pub png: bool,
    /// With --hazard: only these layers (repeat, or comma-separated); --png needs exactly one.
    #[arg(long = "layer", value_delimiter = ',')]
    pub layers: Vec<String>,
}

/// Why `fetch-dem` failed.
#[derive(Debug, thiserror::Error)]
pub enum FetchError {
    /// Bad arguments (exit 2).
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Client(#[from] ClientError),
    /// Encoding or writing the file failed (exit 1).
    #[error("{0}")]
    Output(String),
}

/// Runs `pinpoint fetch-dem` against the gRPC `server`; returns the JSON summary.
pub async fn run_fetch_dem(
    server: &str,
    args: &FetchDemArgs,
) -> Result<serde_json::Value, FetchError> {
    if !args.layers.is_empty() && !args.hazard {
        return Err(FetchError::Usage("--layer needs --hazard".to_owned()));
    }
    if args.png && args.hazard && args.layers.len() != 1 {
        return Err(FetchError::Usage(
            "--hazard --png renders one layer: name it with --layer".to_owned(),
        ));
    }
    let mut client = PerceptionClient::connect(server).await?;
    let (bytes, summary) = if args.hazard {
        let map = client
            .hazard_map(v1::GetHazardMapRequest {
                layers: args.layers.clone(),
                ..Default::default()
            })
            .await?;
        let names: Vec<&str> = map.layers.iter().map(|l| l.name.as_str()).collect();
        let mut summary = serde_json::Map::new();
        summary.insert("kind".into(), json!("hazard"));
        summary.insert("bands".into(), json!(names));
        summary.insert("t_ns".into(), json!(map.t_ns));
        let bytes = if args.png {
            let geometry = geometry_of(map.geometry.as_ref()).map_err(FetchError::Output)?;
            let layer = map
                .layers
                .first()
                .ok_or_else(|| FetchError::Output("the server sent no layer".to_owned()))?;
            let (bytes, ramp) = layer_png(&geometry, &layer.values).map_err(FetchError::Output)?;
            summary.insert("unit".into(), json!(layer.unit));
            summary.insert("range".into(), json!(ramp.map(|r| [r.min, r.max])));
            bytes
        } else {
            hazard_geotiff(&map).map_err(FetchError::Output)?
        };
        summary.insert("geometry".into(), geometry_json(map.geometry.as_ref()));
        (bytes, summary)
    } else {
        let dem = client.dem(v1::GetDemRequest::default()).await?;
        let bytes = if args.png {
            dem_png(&dem)
        } else {
            dem_geotiff(&dem)
        }
        .map_err(FetchError::Output)?;
        let (_, names) = dem_bands(&dem);
        let mut summary = serde_json::Map::new();
        summary.insert("kind".into(), json!("dem"));
        summary.insert("bands".into(), json!(names));
        summary.insert("t_ns".into(), json!(dem.t_ns));
        summary.insert("method".into(), json!(dem.method));
        summary.insert("geometry".into(), geometry_json(dem.geometry.as_ref()));
        (bytes, summary)
    };
    std::fs::write(&args.out, &bytes)
        .map_err(|e| FetchError::Output(format!("--out {}: {e}", args.out.display())))?;
    let mut summary = summary;
    summary.insert("out".into(), json!(args.out.display().to_string()));
    summary.insert(
        "format".into(),
        json!(if args.png { "png" } else { "geotiff" }),
    );
    summary.insert("bytes".into(), json!(bytes.len()));
    Ok(serde_json::Value::Object(summary))
}

fn geometry_json(g: Option<&v1::GridGeometry>) -> serde_json::Value {
    g.map_or(serde_json::Value::Null, |g| {
        json!({
            "origin_east_m": g.origin_east_m,
            "origin_north_m": g.origin_north_m,
            "cell_size_m": g.cell_size_m,
            "rows": g.rows,
            "cols": g.cols,
        })
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::indexing_slicing)]
    use super::*;

    #[test]
    fn ramp_spans_one_to_255_and_nan_is_zero() {
        let r = Ramp::of(&[f32::NAN, 2.0, 4.0, 3.0]).unwrap();
        assert_eq!((r.min, r.max), (2.0, 4.0));
        assert_eq!([r.pixel(2.0), r.pixel(4.0), r.pixel(f32::NAN)], [1, 255, 0]);
        assert_eq!(Ramp::of(&[f32::NAN]), None);
        assert_eq!(Ramp { min: 1.0, max: 1.0 }.pixel(1.0), 128);
    }

    #[test]
    fn flat_ground_hillshades_as_cos_45_and_the_border_is_nodata() {
        let g = GridGeometry::new(0.0, 0.0, 1.0, 4, 4).unwrap();
        let px = hillshade(&[5.0; 16], &g).unwrap();
        assert_eq!(px[0], 0);
        let flat = 1 + (254.0 * 45f64.to_radians().sin()).round() as u8;
        assert_eq!(px[5], flat);
    }

    #[test]
    fn the_dem_geotiff_round_trips_with_its_grid_and_bands() {
        let dem = v1::Dem {
            geometry: Some(v1::GridGeometry {
                origin_east_m: -10.0,
                origin_north_m: 20.0,
                cell_size_m: 2.0,
                rows: 2,
                cols: 3,
            }),
            elevation_m: vec![1.0, 2.0, f32::NAN, 4.0, 5.0, 6.0],
            sigma_m: vec![0.1; 6],
            ..Default::default()
        };
        let r = io::geotiff_from_bytes(&dem_geotiff(&dem).unwrap()).unwrap();
        assert_eq!(r.geometry, geometry_of(dem.geometry.as_ref()).unwrap());
        assert_eq!(r.bands.len(), 2);
        assert!(r.bands[0][2].is_nan());
        assert_eq!(r.bands[0][5], 6.0);
        assert_eq!(r.bands[1], dem.sigma_m);
    }
}
