//! `pinpoint bench ...`: measured figures, printed as JSON. Speed is measured here, never
//! asserted in tests.

use std::time::Instant;

use pinpoint_core::terrain::GridGeometry;
use pinpoint_sim::sensors::CameraConfig;
use pinpoint_sim::{DemoConfig, DemoSim, Scene, Terrain, TerrainParams, truth};

/// Median wall time of `runs` calls of `f`, ms.
pub(crate) fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times.get(times.len() / 2).copied().unwrap_or(f64::NAN)
}

/// What [`yardstick_ms`] times, for the JSON.
pub(crate) const YARDSTICK: &str = "Horn slope of a fixed 1024 x 1024 DEM (an analytic surface at 0.25 m), median of 15, on every core at once (one thread each; one value per thread)";

/// The machine's speed at this moment ([`YARDSTICK`]), ms, one value per core: fixed work on
/// every core at once, so that a run's figures can be read against the phase the machine was
/// in (the shared dev VM runs the same code up to twice as slow from one hour to the next, and
/// its two vCPUs need not be slow together).
pub(crate) fn yardstick_ms() -> Vec<f64> {
    let side = 1024;
    let Ok(grid) = GridGeometry::centred(0.0, 0.0, 0.25, side, side) else {
        return Vec::new();
    };
    let dem: Vec<f32> = (0..side * side)
        .map(|i| {
            let (r, c) = ((i / side) as f32, (i % side) as f32);
            3.0 * (0.013 * c).sin() * (0.011 * r).cos() + 0.002 * c
        })
        .collect();
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    let (dem, grid) = (&dem, &grid);
    std::thread::scope(|scope| {
        let runs: Vec<_> = (0..cores)
            .map(|_| {
                scope.spawn(move || {
                    median_ms(15, || {
                        let _ = pinpoint_core::hazard::slope::horn_slope_deg(dem, grid);
                    })
                })
            })
            .collect();
        runs.into_iter()
            .map(|r| r.join().unwrap_or(f64::NAN))
            .collect()
    })
}

/// Why a benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("the demo scenario has no camera")]
    NoCamera,
    #[error("{0}")]
    World(String),
}

/// `pinpoint bench sim`: the simulator's two heavy jobs, on one core.
///
/// - `world_1024_ms`: ground-truth layers (elevation, rocks, slope) of a 1024 x 1024 grid at
///   0.78 m over the `landing_site` terrain (craters, rocks, ridges), after `terrain_build_ms`
///   to generate that world;
/// - `camera_1mp_ms`: a 1024 x 1024 nadir camera frame from 500 m, one thread, no cast shadows
///   (its footprint raster included); `camera_1mp_all_cores_ms` the same on every core; with
///   `shadows`, also `camera_1mp_shadows_ms` (one thread, cast shadows on);
/// - `world_plus_camera_ms`: the sum of the two single-core figures, the budget of issue 3
///   (`target_ms`, 1000).
pub fn sim(seed: u64, runs: usize, shadows: bool) -> Result<serde_json::Value, BenchError> {
    let params = TerrainParams::landing_site();
    let mut terrain = None;
    let terrain_build_ms = median_ms(runs, || terrain = Some(Terrain::new(seed, params.clone())));
    let terrain = terrain.ok_or_else(|| BenchError::World("no terrain was built".into()))?;
    let grid = GridGeometry::centred(0.0, 0.0, 0.78, 1024, 1024)
        .map_err(|e| BenchError::World(e.to_string()))?;
    let mut layers_ok = Ok(());
    let world_1024_ms = median_ms(runs, || {
        if let Err(e) = truth::render(&terrain, &grid) {
            layers_ok = Err(BenchError::World(e.to_string()));
        }
    });
    layers_ok?;

    let demo = DemoConfig {
        seed,
        terrain: params,
        ..DemoConfig::default()
    };
    let sim = DemoSim::new(demo.clone());
    let state = sim.truth(0);
    let camera = demo.sensors.camera.clone().ok_or(BenchError::NoCamera)?;
    let camera = CameraConfig {
        width: 1024,
        height: 1024,
        cast_shadows: false,
        ..camera
    };
    let scene = Scene {
        terrain,
        sun: demo.sun,
    };
    let camera_1mp_ms = median_ms(runs, || {
        camera.render_on(&scene, &state, 1);
    });
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let camera_1mp_all_cores_ms = median_ms(runs, || {
        camera.render_on(&scene, &state, cores);
    });
    let mut out = serde_json::json!({
        "bench": "sim",
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
        "seed": seed,
        "runs": runs,
        "cores": cores,
        "terrain_build_ms": terrain_build_ms,
        "rocks": scene.terrain.rocks().len(),
        "craters": scene.terrain.craters().len(),
        "world_1024_ms": world_1024_ms,
        "camera_1mp_ms": camera_1mp_ms,
        "camera_1mp_all_cores_ms": camera_1mp_all_cores_ms,
        "world_plus_camera_ms": world_1024_ms + camera_1mp_ms,
        "target_ms": 1000.0,
        "altitude_m": state.position_map_m.z,
    });
    if shadows {
        let with_shadows = CameraConfig {
            cast_shadows: true,
            ..camera
        };
        let ms = median_ms(1, || {
            with_shadows.render_on(&scene, &state, 1);
        });
        if let Some(map) = out.as_object_mut() {
            map.insert("camera_1mp_shadows_ms".into(), serde_json::json!(ms));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_yardstick_times_every_core() {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        let ms = super::yardstick_ms();
        assert_eq!(ms.len(), cores);
        assert!(ms.iter().all(|t| t.is_finite() && *t > 0.0), "{ms:?}");
    }
}
