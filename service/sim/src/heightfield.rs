//! A raster of the terrain: elevation (rocks included), analytic gradient and albedo sampled at
//! cell centres, read back by bilinear interpolation.
//!
//! The analytic [`Terrain`] costs hundreds of operations per height query (every fractal wave,
//! crater and rock nearby); a camera frame queries it tens of times per pixel while marching. A
//! raster built once per frame at about the pixels' ground sample distance costs one analytic
//! query per cell and makes each march step a bilinear lookup, which is what lets one core render
//! a megapixel frame in well under a second. Detail finer than a cell is smoothed away, as the
//! camera's own pixels would.
//!
//! Rays are intersected exactly ([`Heightfield::raycast`]): along a ray the bilinear patch
//! between four cell centres is a quadratic in the range, so each patch the ray crosses is one
//! quadratic. A grid walk (Amanatides-Woo) visits tiles of [`TILE`] x [`TILE`] patches first
//! and skips every tile the ray passes above its highest cell, then walks the patches of the
//! tiles it cannot skip. Rocks are baked into the elevation. Outside the interpolation domain
//! (the rectangle between the outermost cell centres) there is no surface: rays that leave the
//! raster report no hit, and callers fall back to the analytic terrain
//! ([`Heightfield::exit_range_m`] says where a ray leaves).

use nalgebra::{Point3, UnitVector3, Vector3};
use pinpoint_core::terrain::GridGeometry;

use crate::terrain::{RowScratch, Terrain};

/// Terrain sampled on a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Heightfield {
    geometry: GridGeometry,
    elevation_m: Vec<f32>,
    /// (d elevation / d east, d elevation / d north) per cell.
    gradient: Vec<[f32; 2]>,
    albedo: Vec<f32>,
    max_elevation_m: f64,
    /// Highest cell of each tile of [`TILE`] x [`TILE`] patches, row-major.
    tile_max_m: Vec<f32>,
    tile_cols: usize,
}

/// Patches per side of the tiles whose maxima let rays skip ground they pass high above.
pub const TILE: usize = 8;

/// Why a raster cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HeightfieldError {
    #[error("a heightfield needs at least 2 x 2 cells, got {rows} x {cols}")]
    TooSmall { rows: usize, cols: usize },
}

/// Bilinear weights of a point: the top-left cell index and the fractions toward the next
/// column and row.
struct Bilinear {
    index: usize,
    tx: f64,
    ty: f64,
}

impl Heightfield {
    /// Samples `terrain` at the cell centres of `geometry`, rows split over `threads` threads
    /// (the raster does not depend on the split).
    pub fn from_terrain(
        terrain: &Terrain,
        geometry: &GridGeometry,
        threads: usize,
    ) -> Result<Self, HeightfieldError> {
        if geometry.rows < 2 || geometry.cols < 2 {
            return Err(HeightfieldError::TooSmall {
                rows: geometry.rows,
                cols: geometry.cols,
            });
        }
        let n = geometry.len();
        let cols = geometry.cols;
        let mut elevation_m = vec![0.0f32; n];
        let mut gradient = vec![[0.0f32; 2]; n];
        let mut albedo = vec![0.0f32; n];
        let rows_per_chunk = geometry.rows.div_ceil(threads.clamp(1, 16)).max(1);
        let (east0, _) = geometry.cell_centre(0, 0);
        std::thread::scope(|s| {
            let chunks = elevation_m
                .chunks_mut(rows_per_chunk * cols)
                .zip(gradient.chunks_mut(rows_per_chunk * cols))
                .zip(albedo.chunks_mut(rows_per_chunk * cols))
                .enumerate();
            for (i, ((elevation, gradient), albedo)) in chunks {
                s.spawn(move || {
                    let mut scratch = RowScratch::default();
                    let mut albedo_row = vec![0.0; cols];
                    let rows = elevation
                        .chunks_mut(cols)
                        .zip(gradient.chunks_mut(cols))
                        .zip(albedo.chunks_mut(cols));
                    for (k, ((elevation, gradient), albedo)) in rows.enumerate() {
                        let (_, north) = geometry.cell_centre(i * rows_per_chunk + k, 0);
                        let mut cells = elevation.iter_mut().zip(gradient.iter_mut());
                        terrain.sample_row(
                            east0,
                            north,
                            geometry.cell_size_m,
                            cols,
                            &mut scratch,
                            |_, sample| {
                                if let Some((e, g)) = cells.next() {
                                    *e = sample.elevation_m as f32;
                                    *g =
                                        [sample.gradient_east as f32, sample.gradient_north as f32];
                                }
                            },
                        );
                        terrain.albedo_row(
                            east0,
                            north,
                            geometry.cell_size_m,
                            &mut scratch,
                            &mut albedo_row,
                        );
                        for (a, &v) in albedo.iter_mut().zip(&albedo_row) {
                            *a = v as f32;
                        }
                    }
                });
            }
        });
        let max_elevation_m = elevation_m
            .iter()
            .fold(f64::NEG_INFINITY, |m, &e| m.max(f64::from(e)));
        let (tile_max_m, tile_cols) = tile_maxima(&elevation_m, geometry);
        Ok(Heightfield {
            geometry: *geometry,
            elevation_m,
            gradient,
            albedo,
            max_elevation_m,
            tile_max_m,
            tile_cols,
        })
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    /// No point of the interpolated surface is higher than this, m.
    pub fn max_elevation_m(&self) -> f64 {
        self.max_elevation_m
    }

    fn bilinear(&self, east_m: f64, north_m: f64) -> Option<Bilinear> {
        let g = &self.geometry;
        let fc = (east_m - g.origin_east_m) / g.cell_size_m - 0.5;
        let fr = (g.origin_north_m - north_m) / g.cell_size_m - 0.5;
        let last_col = (g.cols - 1) as f64;
        let last_row = (g.rows - 1) as f64;
        // Also rejects NaN.
        if !((0.0..=last_col).contains(&fc) && (0.0..=last_row).contains(&fr)) {
            return None;
        }
        let col = (fc.floor() as usize).min(g.cols - 2);
        let row = (fr.floor() as usize).min(g.rows - 2);
        Some(Bilinear {
            index: row * g.cols + col,
            tx: fc - col as f64,
            ty: fr - row as f64,
        })
    }

    /// Bilinear interpolation of the cell values `at(index)`.
    #[inline]
    fn interpolate(&self, b: &Bilinear, at: impl Fn(usize) -> Option<f64>) -> Option<f64> {
        let cols = self.geometry.cols;
        let top = lerp(at(b.index)?, at(b.index + 1)?, b.tx);
        let bottom = lerp(at(b.index + cols)?, at(b.index + cols + 1)?, b.tx);
        Some(lerp(top, bottom, b.ty))
    }

    /// Interpolated elevation, m; None outside the raster.
    pub fn elevation_m(&self, east_m: f64, north_m: f64) -> Option<f64> {
        let b = self.bilinear(east_m, north_m)?;
        self.interpolate(&b, |i| self.elevation_m.get(i).map(|&e| f64::from(e)))
    }

    /// Upward unit normal from the interpolated analytic gradient, and the albedo; None outside
    /// the raster.
    pub fn normal_and_albedo(&self, east_m: f64, north_m: f64) -> Option<(Vector3<f64>, f64)> {
        let b = self.bilinear(east_m, north_m)?;
        let ge = self.interpolate(&b, |i| self.gradient.get(i).map(|g| f64::from(g[0])))?;
        let gn = self.interpolate(&b, |i| self.gradient.get(i).map(|g| f64::from(g[1])))?;
        let albedo = self.interpolate(&b, |i| self.albedo.get(i).map(|&a| f64::from(a)))?;
        Some((Vector3::new(-ge, -gn, 1.0).normalize(), albedo))
    }

    /// Range along `direction` from `origin` to the first point of the interpolated surface,
    /// m, or None when the ray meets none within `max_range_m` while over the raster (it may
    /// still meet the terrain beyond the raster's edge; see [`Heightfield::exit_range_m`]). An
    /// origin below the surface gives 0.
    pub fn raycast(
        &self,
        origin: &Point3<f64>,
        direction: &UnitVector3<f64>,
        max_range_m: f64,
    ) -> Option<f64> {
        let g = &self.geometry;
        let (east0, north0) = g.cell_centre(0, 0);
        let ray = GridRay {
            u0: (origin.x - east0) / g.cell_size_m,
            v0: (north0 - origin.y) / g.cell_size_m,
            z0: origin.z,
            du: direction.x / g.cell_size_m,
            dv: -direction.y / g.cell_size_m,
            dz: direction.z,
        };
        let (patch_cols, patch_rows) = (g.cols - 1, g.rows - 1);
        // Clip to the interpolation domain and to the layer under the highest cell.
        let (mut t0, mut t1) = (0.0_f64, max_range_m);
        for (start, d, max) in [
            (ray.u0, ray.du, patch_cols as f64),
            (ray.v0, ray.dv, patch_rows as f64),
        ] {
            if d == 0.0 {
                if !(0.0..=max).contains(&start) {
                    return None;
                }
            } else {
                let (a, b) = ((0.0 - start) / d, (max - start) / d);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        let top = self.max_elevation_m;
        if ray.dz < 0.0 {
            t0 = t0.max((origin.z - top) / -ray.dz);
        } else if origin.z > top {
            return None;
        } else if ray.dz > 0.0 {
            t1 = t1.min((top - origin.z) / ray.dz);
        }
        // Also rejects NaN.
        if t0
            .partial_cmp(&t1)
            .is_none_or(|o| o == std::cmp::Ordering::Greater)
        {
            return None;
        }
        let (tile_rows, tile_cols) = (
            self.tile_max_m.len() / self.tile_cols.max(1),
            self.tile_cols,
        );
        let lowest = |a: f64, b: f64| ray.z(a).min(ray.z(b));
        ray.walk(
            (t0, t1),
            TILE as f64,
            (tile_cols.saturating_sub(1), tile_rows.saturating_sub(1)),
            |tc, tr, ta, tb| {
                let tile_max = f64::from(*self.tile_max_m.get(tr * tile_cols + tc)?);
                if lowest(ta, tb) > tile_max {
                    return None;
                }
                ray.walk(
                    (ta, tb),
                    1.0,
                    (patch_cols - 1, patch_rows - 1),
                    |c, r, pa, pb| self.patch_hit(&ray, c, r, pa, pb),
                )
            },
        )
    }

    /// Where the ray first meets the bilinear patch between cells (r, c) and (r + 1, c + 1)
    /// for `t` in `[pa, pb]`.
    fn patch_hit(&self, ray: &GridRay, c: usize, r: usize, pa: f64, pb: f64) -> Option<f64> {
        let cols = self.geometry.cols;
        let at = |i: usize| self.elevation_m.get(i).map(|&e| f64::from(e));
        let (h00, h01) = (at(r * cols + c)?, at(r * cols + c + 1)?);
        let (h10, h11) = (at((r + 1) * cols + c)?, at((r + 1) * cols + c + 1)?);
        if ray.z(pa).min(ray.z(pb)) > h00.max(h01).max(h10).max(h11) {
            return None;
        }
        // Patch coordinates at `pa` and their rates; h = h00 + b s + c w + d s w.
        let (s, w) = (
            ray.u0 + ray.du * pa - c as f64,
            ray.v0 + ray.dv * pa - r as f64,
        );
        let (b, cw, d) = (h01 - h00, h10 - h00, h11 - h10 - h01 + h00);
        let f0 = ray.z(pa) - (h00 + b * s + cw * w + d * s * w);
        if f0 <= 0.0 {
            return Some(pa);
        }
        let slope = ray.dz - (b * ray.du + cw * ray.dv + d * (s * ray.dv + w * ray.du));
        let curvature = -d * ray.du * ray.dv;
        first_root(curvature, slope, f0, pb - pa).map(|tau| pa + tau)
    }

    /// Range along the ray at which it leaves the raster's footprint (the vertical prism over the
    /// interpolation domain), m: 0 when it starts outside, infinite when it never leaves.
    pub fn exit_range_m(&self, origin: &Point3<f64>, direction: &UnitVector3<f64>) -> f64 {
        let g = &self.geometry;
        let half = 0.5 * g.cell_size_m;
        let east = (
            g.origin_east_m + half,
            g.origin_east_m + g.cols as f64 * g.cell_size_m - half,
        );
        let north = (
            g.origin_north_m - g.rows as f64 * g.cell_size_m + half,
            g.origin_north_m - half,
        );
        let exit = |o: f64, d: f64, (lo, hi): (f64, f64)| {
            if !(lo..=hi).contains(&o) {
                0.0
            } else if d > 0.0 {
                (hi - o) / d
            } else if d < 0.0 {
                (lo - o) / d
            } else {
                f64::INFINITY
            }
        };
        exit(origin.x, direction.x, east).min(exit(origin.y, direction.y, north))
    }
}

#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// The highest cell of every tile of [`TILE`] x [`TILE`] patches (a tile holds the cells at
/// both ends of its patches, so neighbouring tiles share their edge cells), and the number of
/// tile columns.
fn tile_maxima(elevation: &[f32], geometry: &GridGeometry) -> (Vec<f32>, usize) {
    let (rows, cols) = (geometry.rows, geometry.cols);
    let tile_rows = (rows - 1).div_ceil(TILE);
    let tile_cols = (cols - 1).div_ceil(TILE);
    let mut out = vec![f32::NEG_INFINITY; tile_rows * tile_cols];
    for (r, row) in elevation.chunks(cols).enumerate() {
        // Cell row r belongs to the tiles above and below it when it lies on a tile edge.
        let tile_rows_of_r = [r / TILE, r.saturating_sub(1) / TILE];
        for (c, &h) in row.iter().enumerate() {
            for tr in tile_rows_of_r {
                for tc in [c / TILE, c.saturating_sub(1) / TILE] {
                    if tr < tile_rows
                        && tc < tile_cols
                        && let Some(m) = out.get_mut(tr * tile_cols + tc)
                    {
                        *m = m.max(h);
                    }
                }
            }
        }
    }
    (out, tile_cols)
}

/// A ray in grid units: column `u = u0 + du t` and row `v = v0 + dv t` (both counted from the
/// first cell centre), height `z = z0 + dz t`, `t` in metres along the ray.
#[derive(Debug, Clone, Copy)]
struct GridRay {
    u0: f64,
    v0: f64,
    z0: f64,
    du: f64,
    dv: f64,
    dz: f64,
}

impl GridRay {
    fn z(&self, t: f64) -> f64 {
        self.z0 + self.dz * t
    }

    /// Walks the squares of side `size` (grid units) that the ray crosses for `t` in
    /// `[t0, t1]`, in order, handing each one's (column, row) and the part of `[t0, t1]` spent
    /// in it to `visit`, until `visit` returns a value. Squares are indexed `0..=max_col` and
    /// `0..=max_row`; the walk ends where the ray leaves them.
    fn walk<T>(
        &self,
        (t0, t1): (f64, f64),
        size: f64,
        (max_col, max_row): (usize, usize),
        mut visit: impl FnMut(usize, usize, f64, f64) -> Option<T>,
    ) -> Option<T> {
        let axis = |start: f64, d: f64, max: usize| {
            let index = ((start / size).floor().max(0.0) as usize).min(max);
            let (next, delta) = if d > 0.0 {
                ((index + 1) as f64 * size, size / d)
            } else if d < 0.0 {
                (index as f64 * size, -size / d)
            } else {
                return (index, f64::INFINITY, f64::INFINITY);
            };
            // Range along the ray from t = 0 to the first boundary after `t0`.
            (index, next, delta)
        };
        let (mut col, u_next, du_t) = axis(self.u0 + self.du * t0, self.du, max_col);
        let (mut row, v_next, dv_t) = axis(self.v0 + self.dv * t0, self.dv, max_row);
        let mut t_u = if du_t.is_finite() {
            (u_next - self.u0) / self.du
        } else {
            f64::INFINITY
        };
        let mut t_v = if dv_t.is_finite() {
            (v_next - self.v0) / self.dv
        } else {
            f64::INFINITY
        };
        let mut t = t0;
        loop {
            let end = t_u.min(t_v).min(t1);
            if end >= t
                && let Some(found) = visit(col, row, t, end)
            {
                return Some(found);
            }
            if end >= t1 {
                return None;
            }
            if t_u <= t_v {
                col = step(col, self.du, max_col)?;
                t_u += du_t;
            } else {
                row = step(row, self.dv, max_row)?;
                t_v += dv_t;
            }
            t = t.max(end);
        }
    }
}

/// The next index along a direction of sign `d`, or None past `0..=max`.
fn step(index: usize, d: f64, max: usize) -> Option<usize> {
    if d > 0.0 {
        (index < max).then_some(index + 1)
    } else {
        index.checked_sub(1)
    }
}

/// Smallest `tau` in `[0, len]` where `c + b tau + a tau^2` (positive at 0) reaches 0.
fn first_root(a: f64, b: f64, c: f64, len: f64) -> Option<f64> {
    let scale = a.abs() * len * len + b.abs() * len + c.abs();
    if a.abs() * len * len <= 1e-12 * scale {
        let tau = -c / b;
        return (b < 0.0 && tau <= len).then_some(tau);
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None;
    }
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    let (r1, r2) = (q / a, if q != 0.0 { c / q } else { f64::INFINITY });
    let (lo, hi) = (r1.min(r2), r1.max(r2));
    [lo, hi].into_iter().find(|t| (0.0..=len).contains(t))
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing, clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::raycast::raycast;
    use crate::terrain::TerrainParams;

    fn terrain() -> &'static Terrain {
        static T: std::sync::OnceLock<Terrain> = std::sync::OnceLock::new();
        T.get_or_init(|| Terrain::new(7, TerrainParams::landing_site()))
    }

    fn raster(cell: f64, side: usize, threads: usize) -> Heightfield {
        let g = GridGeometry::centred(12.0, -30.0, cell, side, side).unwrap();
        Heightfield::from_terrain(terrain(), &g, threads).unwrap()
    }

    #[test]
    fn cell_centres_hold_the_terrain_and_the_split_does_not_matter() {
        let a = raster(0.5, 64, 1);
        assert_eq!(a, raster(0.5, 64, 3));
        let g = *a.geometry();
        for (row, col) in [(0, 0), (0, 63), (63, 0), (20, 41)] {
            let (e, n) = g.cell_centre(row, col);
            let expect = terrain().elevation_m(e, n);
            assert!((a.elevation_m(e, n).unwrap() - expect).abs() < 1e-4);
            let (normal, albedo) = a.normal_and_albedo(e, n).unwrap();
            assert!((normal - terrain().normal(e, n)).norm() < 1e-5);
            assert!((albedo - terrain().albedo(e, n)).abs() < 1e-6);
        }
        let (e, n) = g.cell_centre(0, 0);
        assert!(a.elevation_m(e - 0.3, n).is_none());
        assert!(a.elevation_m(f64::NAN, n).is_none());
    }

    #[test]
    fn hits_lie_on_the_raster_and_a_fine_march_finds_nothing_earlier() {
        let a = raster(0.5, 64, 1);
        let mut hits = 0;
        for k in 0..400 {
            let angle = k as f64 * 0.61;
            // From steep to grazing (0.05 rad above the horizontal).
            let lean = 0.05 + 0.95 * (k as f64 / 400.0);
            let d = UnitVector3::new_normalize(Vector3::new(
                angle.cos(),
                angle.sin(),
                -(lean * std::f64::consts::FRAC_PI_2).tan().recip().min(20.0),
            ));
            let origin = Point3::new(12.0 - 10.0 * angle.cos(), -30.0 - 10.0 * angle.sin(), 8.0);
            let Some(t) = a.raycast(&origin, &d, 200.0) else {
                continue;
            };
            hits += 1;
            let p = origin + d.into_inner() * t;
            let surface = a.elevation_m(p.x, p.y).unwrap();
            assert!(
                (p.z - surface).abs() < 1e-6,
                "ray {k}: {} vs {surface}",
                p.z
            );
            // Nothing above the surface before the hit.
            let mut s = 0.0;
            while s < t - 1e-3 {
                let q = origin + d.into_inner() * s;
                if let Some(h) = a.elevation_m(q.x, q.y) {
                    assert!(q.z > h - 1e-9, "ray {k} is under the surface at {s} < {t}");
                }
                s += 0.01;
            }
        }
        assert!(hits > 300, "{hits} hits");
    }

    #[test]
    fn raster_rays_land_on_the_terrain_within_a_fraction_of_a_cell() {
        let a = raster(0.25, 256, 2);
        let origin = Point3::new(10.0, -25.0, 200.0);
        let mut worst: f64 = 0.0;
        for k in 0..200 {
            let angle = k as f64 * 0.37;
            let lean = 0.1 * (k as f64 / 200.0);
            let d = UnitVector3::new_normalize(Vector3::new(
                lean * angle.cos(),
                lean * angle.sin(),
                -1.0,
            ));
            let exact = raycast(terrain(), &origin, &d, 1000.0).unwrap();
            let approx = a.raycast(&origin, &d, 1000.0).unwrap();
            worst = worst.max((exact - approx).abs());
        }
        // Rocks narrower than a cell are smoothed: the rasters' range errors stay well under
        // a metre from 200 m.
        assert!(worst < 0.5, "worst range error {worst} m");
    }

    #[test]
    fn exit_range_is_where_the_ray_leaves_the_footprint() {
        let a = raster(1.0, 10, 1);
        // Interpolation domain: east 7.5..16.5, north -34.5..-25.5.
        let o = Point3::new(12.0, -30.0, 5.0);
        let east = UnitVector3::new_normalize(Vector3::new(1.0, 0.0, 0.0));
        assert!((a.exit_range_m(&o, &east) - 4.5).abs() < 1e-9);
        let up = UnitVector3::new_normalize(Vector3::new(0.0, 0.0, 1.0));
        assert!(a.exit_range_m(&o, &up).is_infinite());
        let outside = Point3::new(100.0, -30.0, 5.0);
        assert_eq!(a.exit_range_m(&outside, &east), 0.0);
    }

    #[test]
    fn too_small_rasters_are_refused() {
        let g = GridGeometry::centred(0.0, 0.0, 1.0, 1, 10).unwrap();
        assert_eq!(
            Heightfield::from_terrain(terrain(), &g, 1),
            Err(HeightfieldError::TooSmall { rows: 1, cols: 10 })
        );
    }
}
