//! A simulated orbital DEM of the world: what a mission has before it flies (an LRO-class
//! stereo or laser-altimetry map), coarse and noisy. `pinpointd --demo` gives it to its regional
//! map, where it stands in for the orbital map a real mission loads, so that the rover egress
//! (hundreds of metres) can be planned beyond the ground the lander's sensors see.
//!
//! Each cell is the mean of `samples_per_side`² terrain heights spread evenly over the cell (the
//! footprint of a coarse map post: boulders and small craters average out), plus independent
//! Gaussian noise of `noise_sigma_m`. Deterministic from the seed.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use pinpoint_core::terrain::grid::GridGeometry;

use pinpoint_core::terrain::grid::GridError;

use crate::descent::DemoDescent;
use crate::noise::gaussian;
use crate::terrain::Terrain;

/// The RNG stream of the orbital map's noise (apart from the terrain's and the sensors').
const ORBITAL_STREAM: u64 = 0x0b17_a1d3;

/// How the orbital map is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitalParams {
    /// Heights averaged per cell along each axis (1: the cell centre only).
    pub samples_per_side: usize,
    /// Vertical noise, 1 sigma, m.
    pub noise_sigma_m: f64,
}

impl Default for OrbitalParams {
    /// 4 x 4 heights per cell, 0.5 m noise: a good orbital stereo map.
    fn default() -> Self {
        OrbitalParams {
            samples_per_side: 4,
            noise_sigma_m: 0.5,
        }
    }
}

/// The orbital map of `terrain` on `geometry` (row-major, row 0 north). The terrain is
/// sampled on every available core; the noise is drawn afterwards in cell order, so the map
/// does not depend on the thread count.
pub fn orbital_dem(
    terrain: &Terrain,
    geometry: &GridGeometry,
    params: &OrbitalParams,
    seed: u64,
) -> Vec<f32> {
    let s = params.samples_per_side.max(1);
    let step = geometry.cell_size_m / s as f64;
    // Sample offsets from the cell centre, symmetric about it.
    let offsets: Vec<f64> = (0..s)
        .map(|k| (k as f64 + 0.5) * step - geometry.cell_size_m / 2.0)
        .collect();
    let cell_mean = |row: usize, col: usize| {
        let (east_m, north_m) = geometry.cell_centre(row, col);
        let mut sum = 0.0;
        for de in &offsets {
            for dn in &offsets {
                sum += terrain.elevation_m(east_m + de, north_m + dn);
            }
        }
        sum / (s * s) as f64
    };
    let mut mean = vec![0.0f64; geometry.len()];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rows_per_chunk = geometry.rows.div_ceil(threads).max(1);
    std::thread::scope(|scope| {
        for (k, chunk) in mean.chunks_mut(rows_per_chunk * geometry.cols).enumerate() {
            let cell_mean = &cell_mean;
            scope.spawn(move || {
                for (i, v) in chunk.iter_mut().enumerate() {
                    let row = k * rows_per_chunk + i / geometry.cols;
                    *v = cell_mean(row, i % geometry.cols);
                }
            });
        }
    });
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(ORBITAL_STREAM);
    mean.into_iter()
        .map(|m| (m + gaussian(&mut rng, params.noise_sigma_m)) as f32)
        .collect()
}

/// A grid of `cell_size_m` cells over the descent's ground track (its start, end and
/// waypoints) with `margin_m` on every side: where an orbital map of the descent is needed.
pub fn track_geometry(
    descent: &DemoDescent,
    cell_size_m: f64,
    margin_m: f64,
) -> Result<GridGeometry, GridError> {
    let points = [descent.start_position_map_m, descent.end_position_map_m]
        .into_iter()
        .chain(descent.waypoints.iter().map(|w| w.position_map_m));
    let (mut east_lo, mut east_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut north_lo, mut north_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in points {
        east_lo = east_lo.min(p.x - margin_m);
        east_hi = east_hi.max(p.x + margin_m);
        north_lo = north_lo.min(p.y - margin_m);
        north_hi = north_hi.max(p.y + margin_m);
    }
    let side = |lo: f64, hi: f64| ((hi - lo) / cell_size_m).ceil().max(1.0) as usize;
    GridGeometry::new(
        east_lo,
        north_hi,
        cell_size_m,
        side(north_lo, north_hi),
        side(east_lo, east_hi),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::TerrainParams;

    #[test]
    fn the_orbital_map_follows_the_terrain_within_its_noise() {
        let terrain = Terrain::new(3, TerrainParams::landing_site());
        let geometry = GridGeometry::centred(0.0, 0.0, 4.0, 40, 40).unwrap();
        let params = OrbitalParams {
            samples_per_side: 1,
            noise_sigma_m: 0.5,
        };
        let map = orbital_dem(&terrain, &geometry, &params, 7);
        assert_eq!(map.len(), geometry.len());
        let mut sq = 0.0;
        for row in 0..geometry.rows {
            for col in 0..geometry.cols {
                let (e, n) = geometry.cell_centre(row, col);
                let d = f64::from(map[geometry.index(row, col)]) - terrain.elevation_m(e, n);
                sq += d * d;
            }
        }
        let rms = (sq / geometry.len() as f64).sqrt();
        assert!((0.4..0.6).contains(&rms), "noise RMS {rms}");
        // Deterministic from the seed, different for another.
        assert_eq!(map, orbital_dem(&terrain, &geometry, &params, 7));
        assert_ne!(map, orbital_dem(&terrain, &geometry, &params, 8));
    }

    #[test]
    fn the_track_grid_covers_the_descent_with_its_margin() {
        let descent = DemoDescent::default();
        let g = track_geometry(&descent, 4.0, 100.0).unwrap();
        for p in [descent.start_position_map_m, descent.end_position_map_m] {
            for (de, dn) in [(-99.0, -99.0), (99.0, 99.0), (-99.0, 99.0), (99.0, -99.0)] {
                assert!(g.cell_of(p.x + de, p.y + dn).is_some(), "{p:?} {de} {dn}");
            }
        }
        assert!(track_geometry(&descent, f64::NAN, 100.0).is_err());
    }
}
