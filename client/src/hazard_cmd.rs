//! `pinpoint hazard` and `pinpoint site`: hazard layers and landing sites of a DEM GeoTIFF
//! (see [`pinpoint_core::hazard`]), with the lander and rover models from TOML.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pinpoint_core::hazard::illumination::SunDirection;
use pinpoint_core::hazard::layers::LAYERS;
use pinpoint_core::hazard::{HazardInput, LanderModel, SiteRequest};
use pinpoint_core::planning::RoverModel;
use pinpoint_core::terrain::GridGeometry;
use pinpoint_sim::io;
use serde_json::json;

/// The band, sigma, lander and sun options both commands take.
#[derive(Debug, Clone, clap::Args)]
pub struct MapArgs {
    /// The band holding elevation, counting from 0.
    #[arg(long, default_value_t = 0)]
    pub band: usize,
    /// A band of the same file holding the DEM's 1-sigma, m (for the safety probability).
    #[arg(long)]
    pub sigma_band: Option<usize>,
    /// The lander model (TOML; every key optional, see LanderModel's docs). Default: the
    /// built-in lander.
    #[arg(long)]
    pub lander: Option<PathBuf>,
    /// Sun positions for shadows and the panel yaw, "AZIMUTH,ELEVATION" in degrees (azimuth
    /// clockwise from north). Repeat for a sun track.
    #[arg(long = "sun", value_name = "AZ,EL")]
    pub suns: Vec<String>,
}

/// `pinpoint hazard` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct HazardArgs {
    /// The DEM: a GeoTIFF with elevation in metres (its nodata cells are unknown, so unsafe).
    #[arg(long)]
    pub dem: PathBuf,
    #[command(flatten)]
    pub map: MapArgs,
    /// The layers to write: a float32 GeoTIFF on the DEM's grid, one named band per layer.
    #[arg(long)]
    pub out: PathBuf,
}

/// `pinpoint site` arguments for a DEM file (without `--dem`, `pinpoint site` asks a running
/// pinpointd instead).
#[derive(Debug, Clone, clap::Args)]
pub struct SiteArgs {
    /// The DEM: a GeoTIFF with elevation in metres. Without it, the sites come from the server.
    #[arg(long)]
    pub dem: Option<PathBuf>,
    #[command(flatten)]
    pub map: MapArgs,
    /// The rover model (TOML). Default: the built-in rover.
    #[arg(long)]
    pub rover: Option<PathBuf>,
    /// The target point "X,Y" in the DEM's coordinates; default: the map's centre.
    #[arg(long)]
    pub target: Option<String>,
    /// The rover must be able to drive this far (straight line) from the site, m; 0 skips the
    /// egress check.
    #[arg(long, default_value_t = 500.0)]
    pub egress_m: f64,
}

/// Parses "A,B" into two finite numbers; the error names `flag`.
pub fn parse_pair(flag: &str, text: &str) -> Result<(f64, f64), String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [a, b] = parts.as_slice() else {
        return Err(format!(
            "{flag} {text:?}: expected two numbers separated by a comma"
        ));
    };
    let num = |s: &str| -> Result<f64, String> {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or(format!("{flag} {text:?}: {s:?} is not a finite number"))
    };
    Ok((num(a)?, num(b)?))
}

/// Reads a TOML model file; unknown keys and bad values are errors naming the file and key.
pub fn read_model<T: serde::de::DeserializeOwned + Default>(
    flag: &str,
    path: Option<&Path>,
) -> Result<T, String> {
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("{flag} {}: {e}", path.display()))?;
    toml::from_str(&text).map_err(|e| format!("{flag} {}: {e}", path.display()))
}

/// The DEM band, its sigma band and grid.
struct Dem {
    geometry: GridGeometry,
    elevation_m: Vec<f32>,
    sigma_m: Option<Vec<f32>>,
}

fn read_dem(path: &Path, args: &MapArgs) -> Result<(Dem, f64), String> {
    let t = Instant::now();
    let raster = io::read_geotiff(path).map_err(|e| format!("--dem: {e}"))?;
    let bands = raster.bands.len();
    let band = |flag: &str, b: usize| -> Result<Vec<f32>, String> {
        raster.band(b).map(<[f32]>::to_vec).ok_or(format!(
            "{flag} {b}: {} has {bands} band(s); bands count from 0",
            path.display()
        ))
    };
    let elevation_m = band("--band", args.band)?;
    let sigma_m = args
        .sigma_band
        .map(|b| band("--sigma-band", b))
        .transpose()?;
    Ok((
        Dem {
            geometry: raster.geometry,
            elevation_m,
            sigma_m,
        },
        t.elapsed().as_secs_f64() * 1e3,
    ))
}

fn suns(args: &MapArgs) -> Result<Vec<SunDirection>, String> {
    args.suns
        .iter()
        .map(|s| {
            let (azimuth_deg, elevation_deg) = parse_pair("--sun", s)?;
            let sun = SunDirection {
                azimuth_deg,
                elevation_deg,
            };
            sun.validate().map_err(|e| format!("--sun {s:?}: {e}"))?;
            Ok(sun)
        })
        .collect()
}

/// Runs `pinpoint hazard`; returns the JSON summary. Errors are about the input (exit 2).
pub fn run_hazard(args: &HazardArgs) -> Result<serde_json::Value, String> {
    let lander: LanderModel = read_model("--lander", args.map.lander.as_deref())?;
    lander.validate().map_err(|e| format!("--lander: {e}"))?;
    let suns = suns(&args.map)?;
    let (dem, read_ms) = read_dem(&args.dem, &args.map)?;
    let t = Instant::now();
    let layers = pinpoint_core::hazard::compute(
        &HazardInput {
            elevation_m: &dem.elevation_m,
            geometry: &dem.geometry,
            sigma_m: dem.sigma_m.as_deref(),
            suns: &suns,
        },
        &lander,
    )
    .map_err(|e| format!("--dem {}: {e}", args.dem.display()))?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let mut names = Vec::new();
    let mut bands = Vec::new();
    for &(name, _) in LAYERS {
        if let Some(values) = layers.layer(name) {
            names.push(name);
            bands.push(values);
        }
    }
    let refs: Vec<&[f32]> = bands.iter().map(Vec::as_slice).collect();
    io::write_geotiff_named(&args.out, &dem.geometry, &refs, &names)
        .map_err(|e| format!("--out: {e}"))?;
    let c = layers.counts;
    Ok(json!({
        "dem": args.dem.display().to_string(),
        "band": args.map.band,
        "rows": dem.geometry.rows,
        "cols": dem.geometry.cols,
        "cell_size_m": dem.geometry.cell_size_m,
        "out": args.out.display().to_string(),
        "bands": names,
        "lander": lander,
        "cells": c,
        "safe_fraction": c.safe as f64 / c.cells.max(1) as f64,
        "ms": ms,
        "read_ms": read_ms,
    }))
}

/// Runs `pinpoint site` on `dem`; returns the JSON answer. Errors are about the input
/// (exit 2).
pub fn run_site(
    dem_path: &Path,
    args: &SiteArgs,
    top_k: usize,
) -> Result<serde_json::Value, String> {
    let lander: LanderModel = read_model("--lander", args.map.lander.as_deref())?;
    lander.validate().map_err(|e| format!("--lander: {e}"))?;
    let rover: RoverModel = read_model("--rover", args.rover.as_deref())?;
    rover.validate().map_err(|e| format!("--rover: {e}"))?;
    if !(args.egress_m.is_finite() && args.egress_m >= 0.0) {
        return Err(format!(
            "--egress-m {}: must be a finite distance >= 0 m",
            args.egress_m
        ));
    }
    if top_k == 0 {
        return Err("--top-k 0: ask for at least one site".into());
    }
    let target_m = args
        .target
        .as_deref()
        .map(|t| parse_pair("--target", t))
        .transpose()?;
    let suns = suns(&args.map)?;
    let (dem, _) = read_dem(dem_path, &args.map)?;
    let t = Instant::now();
    let request = SiteRequest {
        top_k,
        target_m,
        suns: suns.clone(),
        ..SiteRequest::default()
    };
    let assessment = pinpoint_core::hazard::assess(
        &HazardInput {
            elevation_m: &dem.elevation_m,
            geometry: &dem.geometry,
            sigma_m: dem.sigma_m.as_deref(),
            suns: &suns,
        },
        &lander,
        &rover,
        &request,
        args.egress_m,
        None,
    )
    .map_err(|e| format!("--dem {}: {e}", dem_path.display()))?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let sel = &assessment.selection;
    let sites: Vec<serde_json::Value> = sel
        .sites
        .iter()
        .map(|s| {
            let egress = s.egress.as_ref().map(|e| {
                json!({
                    "feasible": e.feasible,
                    "length_m": e.length_m,
                    "reach_m": e.reach_m,
                    "waypoints": e.waypoints_m.iter().map(|&(x, y)| [x, y]).collect::<Vec<_>>(),
                })
            });
            json!({
                "row": s.row, "col": s.col, "x_m": s.x_m, "y_m": s.y_m, "z_m": s.z_m,
                "tilt_deg": s.tilt_deg, "roughness_m": s.roughness_m,
                "clearance_m": s.clearance_m, "hazard_distance_m": s.hazard_distance_m,
                "leg_strain": s.leg_strain, "safety": s.safety, "score": s.score,
                "yaw_deg": s.yaw_deg, "solar_power": s.solar_power,
                "egress": egress.unwrap_or(json!({"feasible": true, "length_m": 0.0, "reach_m": 0.0, "waypoints": [], "checked": false})),
            })
        })
        .collect();
    let mut out = json!({
        "dem": dem_path.display().to_string(),
        "lander": {
            "footprint_radius_m": lander.footprint_radius_m,
            "max_tilt_deg": lander.max_tilt_deg,
            "max_step_m": lander.max_step_m,
            "clearance_m": lander.clearance_m,
            "leg_count": lander.leg_count,
            "keep_out_m": lander.keep_out_m,
        },
        "rover": {
            "length_m": rover.length_m,
            "width_m": rover.width_m,
            "max_pitch_deg": rover.max_pitch_deg,
            "max_roll_deg": rover.max_roll_deg,
            "max_step_m": rover.max_step_m,
        },
        "egress_m": args.egress_m,
        "sites": sites,
        "safe_cells": assessment.layers.counts.safe,
        "candidates": sel.candidates,
        "checked": sel.checked,
        "refused_exact": sel.refused_exact,
        "refused_egress": sel.refused_egress,
        "ms": ms,
    });
    if sel.sites.is_empty()
        && let Some(map) = out.as_object_mut()
    {
        map.insert("reasons".into(), json!(sel.reasons));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_and_models_parse_with_clear_errors() {
        assert_eq!(parse_pair("--target", "1.5, -2").unwrap(), (1.5, -2.0));
        assert!(
            parse_pair("--target", "1")
                .unwrap_err()
                .contains("--target")
        );
        assert!(
            parse_pair("--sun", "1,nan")
                .unwrap_err()
                .contains("not a finite")
        );
        let m: LanderModel = read_model("--lander", None).unwrap();
        assert_eq!(m, LanderModel::default());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("l.toml");
        std::fs::write(&path, "footprint_radius = 2").unwrap();
        let err = read_model::<LanderModel>("--lander", Some(&path)).unwrap_err();
        assert!(
            err.contains("--lander") && err.contains("footprint_radius"),
            "{err}"
        );
    }
}
