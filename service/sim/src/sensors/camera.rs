//! Nadir descent camera: an 8- or 12-bit grey image rendered by casting one ray per pixel.
//!
//! Geometry: pinhole with `fx = fy = width / (2 tan(fov / 2))`, `cx = width / 2`,
//! `cy = height / 2`, pixel (row, col) centred at `(u, v) = (col + 0.5, row + 0.5)`, so the ray
//! of a pixel is `((u - cx) / fx, (v - cy) / fy, 1)` in the camera frame (x right, y down, z
//! boresight). The camera sits on the body with `extrinsics` (body <- camera; by default a
//! nadir mount, see [`crate::mounting`], at (0.2, 0, -0.5) m).
//!
//! Radiometry: regolith lit by the sun, `DN = gain_dn * albedo * R(n, s, v)` with the
//! reflectance law `R` of [`crate::reflectance`] (lunar-Lambert by default, Lambert on request),
//! and cast shadows: a point whose ray toward the sun meets the terrain is dark. `gain_dn` is on
//! the 8-bit scale; a 12-bit camera multiplies it by 16. Noise: shot noise (Gaussian
//! approximation of Poisson with `electrons_per_dn` electrons per DN) and read noise, then
//! rounding and clamping to the bit depth. Pixels that see no terrain within `max_range_m`
//! (sky) are exactly 0. Rows are rendered in parallel (pure geometry); the noise is drawn in one
//! serial pass, so frames are identical whatever the thread count.
//!
//! Speed: when every pixel sees ground, the frame is traced on a [`Heightfield`] raster of its
//! footprint at about the pixels' ground sample distance (one analytic terrain query per cell,
//! then exact ray / bilinear-patch intersections), which smooths detail finer than a pixel as a
//! real camera's pixels would. Rays that leave the raster, and shadow rays once they are past
//! its edge, go on against the analytic terrain. A view with sky is traced on the analytic
//! terrain alone.

use nalgebra::{Isometry3, Point3, UnitVector3, Vector3};
use pinpoint_core::frame::{CameraImage, CameraIntrinsics, Pixels};
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use pinpoint_core::terrain::GridGeometry;

use crate::descent::TruthState;
use crate::heightfield::Heightfield;
use crate::noise::gaussian;
use crate::raycast::{RaycastParams, raycast, raycast_with};
use crate::reflectance::Reflectance;
use crate::scene::Scene;
use crate::terrain::Terrain;

/// How far a shadow ray looks toward the sun, m.
const SHADOW_MAX_RANGE_M: f64 = 3000.0;
/// Shadow rays start this far above the surface along the normal, m (no self-shadowing).
const SHADOW_RAY_OFFSET_M: f64 = 0.05;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub id: SensorId,
    pub period_ns: u64,
    pub width: usize,
    pub height: usize,
    /// Horizontal field of view, rad (square pixels: the vertical one follows from the size).
    pub horizontal_fov_rad: f64,
    /// body <- camera.
    #[serde(with = "crate::scenario::pose_wxyz")]
    pub extrinsics: Isometry3<f64>,
    /// DN for a surface of albedo 1 lit at normal incidence.
    pub gain_dn: f64,
    /// Photo-electrons per DN (sets the shot noise).
    pub electrons_per_dn: f64,
    /// Read noise, DN.
    pub read_noise_dn: f64,
    /// Farthest surface the camera renders, m.
    pub max_range_m: f64,
    pub reflectance: Reflectance,
    /// Darken points the terrain hides from the sun.
    pub cast_shadows: bool,
    /// 8 or 12 (12-bit pixels travel as 16-bit words holding 0..=4095).
    pub bit_depth: u32,
}

impl CameraConfig {
    pub fn intrinsics(&self) -> CameraIntrinsics {
        let f = self.width as f64 / (2.0 * (self.horizontal_fov_rad / 2.0).tan());
        CameraIntrinsics {
            fx: f,
            fy: f,
            cx: self.width as f64 / 2.0,
            cy: self.height as f64 / 2.0,
        }
    }

    /// The ray through the centre of pixel (row, col), camera frame, scaled to z = 1.
    pub fn pixel_ray(&self, row: usize, col: usize) -> Vector3<f64> {
        ray_through(&self.intrinsics(), row, col)
    }

    /// Largest pixel value of the bit depth.
    pub fn max_dn(&self) -> f64 {
        if self.bit_depth == 12 { 4095.0 } else { 255.0 }
    }

    /// Noise-free brightness of the surface point `hit` (upward `normal`, `albedo`) seen from
    /// `viewer`, DN, or 0 in shadow.
    fn shade(
        &self,
        scene: &Scene,
        raster: Option<&Heightfield>,
        hit: &Point3<f64>,
        normal: &Vector3<f64>,
        albedo: f64,
        viewer: &Point3<f64>,
    ) -> f64 {
        let sun = scene.sun.direction_map();
        let to_viewer = (viewer - hit).normalize();
        let r = self
            .reflectance
            .relative_radiance(normal, &sun.into_inner(), &to_viewer);
        if r <= 0.0 {
            return 0.0;
        }
        if self.cast_shadows && in_shadow(scene, raster, &(hit + normal * SHADOW_RAY_OFFSET_M)) {
            return 0.0;
        }
        let scale = if self.bit_depth == 12 { 16.0 } else { 1.0 };
        self.gain_dn * scale * albedo * r
    }

    /// Noise-free brightness of the pixel whose ray leaves `origin` along `direction`, or None
    /// for sky: marched on the raster where it has the hit, on the analytic terrain otherwise.
    fn trace(
        &self,
        scene: &Scene,
        raster: Option<&Heightfield>,
        origin: &Point3<f64>,
        direction: &UnitVector3<f64>,
    ) -> Option<f64> {
        if let Some(hf) = raster {
            let hit = hf
                .raycast(origin, direction, self.max_range_m)
                .map(|range| origin + direction.into_inner() * range);
            if let Some((hit, (normal, albedo))) =
                hit.and_then(|p| Some((p, hf.normal_and_albedo(p.x, p.y)?)))
            {
                return Some(self.shade(scene, raster, &hit, &normal, albedo, origin));
            }
        }
        let range = raycast(&scene.terrain, origin, direction, self.max_range_m)?;
        let hit = origin + direction.into_inner() * range;
        let normal = scene.terrain.normal(hit.x, hit.y);
        let albedo = scene.terrain.albedo(hit.x, hit.y);
        Some(self.shade(scene, None, &hit, &normal, albedo, origin))
    }

    /// Renders rows `rows` into `out` (one entry per pixel of those rows), each pixel the mean
    /// of `samples_per_axis`² rays spread evenly over it (1: the ray through its centre). A
    /// pixel is sky when any of its rays is.
    fn render_rows(
        &self,
        scene: &Scene,
        raster: Option<&Heightfield>,
        pose: &Isometry3<f64>,
        rows: std::ops::Range<usize>,
        samples_per_axis: usize,
        out: &mut [Option<f64>],
    ) {
        let origin = Point3::from(pose.translation.vector);
        let rotation = pose.rotation.to_rotation_matrix();
        let k = self.intrinsics();
        let n = samples_per_axis.max(1);
        let offsets: Vec<(f64, f64)> = (0..n * n)
            .map(|i| {
                let step = 1.0 / n as f64;
                (
                    (i % n) as f64 * step + 0.5 * step,
                    (i / n) as f64 * step + 0.5 * step,
                )
            })
            .collect();
        let pixels = rows.flat_map(|row| (0..self.width).map(move |col| (row, col)));
        for ((row, col), slot) in pixels.zip(out.iter_mut()) {
            let mut sum = Some(0.0);
            for &(du, dv) in &offsets {
                let ray = Vector3::new(
                    (col as f64 + du - k.cx) / k.fx,
                    (row as f64 + dv - k.cy) / k.fy,
                    1.0,
                );
                let direction = UnitVector3::new_normalize(rotation * ray);
                sum = sum
                    .zip(self.trace(scene, raster, &origin, &direction))
                    .map(|(a, b)| a + b);
            }
            *slot = sum.map(|s| s / offsets.len() as f64);
        }
    }

    /// A raster of the terrain the frame sees, at about the finest ground sample distance of
    /// its pixels, or None when part of the view is sky (the frame is then marched on the
    /// analytic terrain alone). `pose` is map <- camera.
    fn footprint_raster(
        &self,
        terrain: &Terrain,
        pose: &Isometry3<f64>,
        threads: usize,
    ) -> Option<Heightfield> {
        const SAMPLES: usize = 9;
        let k = self.intrinsics();
        let origin = Point3::from(pose.translation.vector);
        let (mut lo, mut hi) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        let mut finest_m = f64::INFINITY;
        let mut widest_tan: f64 = 0.0;
        for i in 0..SAMPLES {
            for j in 0..SAMPLES {
                let u = self.width as f64 * j as f64 / (SAMPLES - 1) as f64;
                let v = self.height as f64 * i as f64 / (SAMPLES - 1) as f64;
                let ray = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
                let direction = UnitVector3::new_normalize(pose.rotation * ray);
                let range = raycast(terrain, &origin, &direction, self.max_range_m)?;
                let hit = origin.coords + direction.into_inner() * range;
                lo = lo.inf(&hit);
                hi = hi.sup(&hit);
                // One pixel subtends about 1 / fx rad.
                finest_m = finest_m.min(range / k.fx.max(k.fy));
                widest_tan = widest_tan.max(direction.x.hypot(direction.y) / direction.z.abs());
            }
        }
        // Rays between the samples may land a little outside their hits (relief), and the
        // raster must hold the bilinear neighbours of every hit.
        let cells_cap = 2.0 * (self.width * self.height) as f64;
        let pad = (hi.z - lo.z + 2.0) * widest_tan.min(10.0);
        let (east, north) = (hi.x - lo.x + 2.0 * pad, hi.y - lo.y + 2.0 * pad);
        let cell_m = finest_m.max((east * north / cells_cap).sqrt()).max(1e-3);
        let cols = (east / cell_m).ceil() as usize + 4;
        let rows = (north / cell_m).ceil() as usize + 4;
        let geometry =
            GridGeometry::centred(0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y), cell_m, rows, cols)
                .ok()?;
        Heightfield::from_terrain(terrain, &geometry, threads).ok()
    }

    /// Noise-free brightness of every pixel, DN (unclamped), row-major; None for sky. Uses
    /// every core.
    pub fn render(&self, scene: &Scene, truth: &TruthState) -> Vec<Option<f64>> {
        let threads = std::thread::available_parallelism().map_or(1, usize::from);
        self.render_on(scene, truth, threads)
    }

    /// [`CameraConfig::render`] on `threads` threads (the result does not depend on it).
    pub fn render_on(&self, scene: &Scene, truth: &TruthState, threads: usize) -> Vec<Option<f64>> {
        let pose = self.pose_map(truth);
        let threads = threads.clamp(1, 16);
        let raster = self.footprint_raster(&scene.terrain, &pose, threads);
        self.render_rays(scene, &pose, raster.as_ref(), 1, threads)
    }

    /// map <- camera at `truth`.
    fn pose_map(&self, truth: &TruthState) -> Isometry3<f64> {
        Isometry3::from_parts(truth.position_map_m.into(), truth.attitude) * self.extrinsics
    }

    /// Renders on a given terrain raster (which must cover the view; None: the analytic
    /// terrain) with `samples_per_axis`² rays per pixel, averaged as a real pixel integrates
    /// the light over its area. Frames that must agree to a fraction of a pixel, such as the
    /// two of an optical-flow pair, are rendered on one raster: each frame's own raster would
    /// sample the terrain's texture at different points.
    pub fn render_with(
        &self,
        scene: &Scene,
        truth: &TruthState,
        raster: Option<&Heightfield>,
        samples_per_axis: usize,
    ) -> Vec<Option<f64>> {
        let threads = std::thread::available_parallelism()
            .map_or(1, usize::from)
            .clamp(1, 16);
        self.render_rays(
            scene,
            &self.pose_map(truth),
            raster,
            samples_per_axis,
            threads,
        )
    }

    fn render_rays(
        &self,
        scene: &Scene,
        pose: &Isometry3<f64>,
        raster: Option<&Heightfield>,
        samples_per_axis: usize,
        threads: usize,
    ) -> Vec<Option<f64>> {
        let mut out = vec![None; self.width * self.height];
        let rows_per_chunk = self.height.div_ceil(threads).max(1);
        std::thread::scope(|s| {
            for (i, chunk) in out
                .chunks_mut(rows_per_chunk * self.width.max(1))
                .enumerate()
            {
                let first = i * rows_per_chunk;
                let rows = first..(first + rows_per_chunk).min(self.height);
                s.spawn(move || {
                    self.render_rows(scene, raster, pose, rows, samples_per_axis, chunk)
                });
            }
        });
        out
    }

    pub fn measure(&self, scene: &Scene, truth: &TruthState, rng: &mut ChaCha8Rng) -> CameraImage {
        let dn = self.render(scene, truth);
        self.expose(dn, rng)
    }

    /// [`CameraConfig::measure`] rendered by [`CameraConfig::render_with`].
    pub fn measure_with(
        &self,
        scene: &Scene,
        truth: &TruthState,
        raster: Option<&Heightfield>,
        samples_per_axis: usize,
        rng: &mut ChaCha8Rng,
    ) -> CameraImage {
        let dn = self.render_with(scene, truth, raster, samples_per_axis);
        self.expose(dn, rng)
    }

    /// Noise, rounding and clamping of noise-free pixel values into an image.
    fn expose(&self, dn: Vec<Option<f64>>, rng: &mut ChaCha8Rng) -> CameraImage {
        let electrons_per_dn = self.electrons_per_dn.max(1e-9);
        let max_dn = self.max_dn();
        let values = dn.into_iter().map(|dn| {
            // One draw per pixel, sky or not, keeps the stream independent of the view.
            let z = gaussian(rng, 1.0);
            match dn {
                Some(dn) => {
                    let sigma =
                        (dn.max(0.0) / electrons_per_dn + self.read_noise_dn.powi(2)).sqrt();
                    (dn + sigma * z).round().clamp(0.0, max_dn)
                }
                None => 0.0,
            }
        });
        let pixels = if self.bit_depth == 12 {
            Pixels::Gray16(values.map(|v| v as u16).collect())
        } else {
            Pixels::Gray8(values.map(|v| v as u8).collect())
        };
        CameraImage {
            width: self.width,
            height: self.height,
            pixels,
            intrinsics: self.intrinsics(),
            extrinsics: self.extrinsics,
        }
    }
}

/// The ray through the centre of pixel (row, col), camera frame, scaled to z = 1.
fn ray_through(k: &CameraIntrinsics, row: usize, col: usize) -> Vector3<f64> {
    Vector3::new(
        (col as f64 + 0.5 - k.cx) / k.fx,
        (row as f64 + 0.5 - k.cy) / k.fy,
        1.0,
    )
}

/// Whether the terrain hides the sun from `start` (a point just above the surface): marched on
/// the raster while the ray is over it and could still meet it, then on the analytic terrain.
fn in_shadow(scene: &Scene, raster: Option<&Heightfield>, start: &Point3<f64>) -> bool {
    let sun = scene.sun.direction_map();
    let mut from = *start;
    if let Some(hf) = raster {
        if hf.raycast(start, &sun, SHADOW_MAX_RANGE_M).is_some() {
            return true;
        }
        let exit_m = hf.exit_range_m(start, &sun);
        let above_raster_m = if sun.z > 0.0 {
            ((hf.max_elevation_m() - start.z) / sun.z).max(0.0)
        } else {
            f64::INFINITY
        };
        if above_raster_m <= exit_m {
            return false;
        }
        from = start + sun.into_inner() * exit_m;
        // Where the raster ends the ray is above it; below the true surface is in shadow.
        if from.z <= scene.terrain.elevation_m(from.x, from.y) {
            return true;
        }
    }
    let params = RaycastParams {
        min_step_m: 0.25,
        ..RaycastParams::default()
    };
    raycast_with(&scene.terrain, &from, &sun, SHADOW_MAX_RANGE_M, &params).is_some()
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use crate::crater::Crater;
    use crate::descent::DemoDescent;
    use crate::mounting::nadir_mount;
    use crate::sun::Sun;
    use crate::terrain::{Terrain, TerrainParams};
    use rand::SeedableRng;

    fn config() -> CameraConfig {
        CameraConfig {
            id: SensorId::new("cam0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 500_000_000,
            width: 256,
            height: 256,
            horizontal_fov_rad: 45.0_f64.to_radians(),
            extrinsics: nadir_mount(Vector3::new(0.2, 0.0, -0.5)),
            gain_dn: 2500.0,
            electrons_per_dn: 10.0,
            read_noise_dn: 1.0,
            max_range_m: 5000.0,
            reflectance: Reflectance::Lambert,
            cast_shadows: false,
            bit_depth: 8,
        }
    }

    fn gray(image: &CameraImage) -> &[u8] {
        match &image.pixels {
            Pixels::Gray8(p) => p,
            Pixels::Gray16(_) => panic!("8-bit expected"),
        }
    }

    /// Pixel (row, col) that sees map point `p`, by the documented pinhole convention.
    fn project(cfg: &CameraConfig, truth: &TruthState, p: Point3<f64>) -> (usize, usize) {
        let pose =
            Isometry3::from_parts(truth.position_map_m.into(), truth.attitude) * cfg.extrinsics;
        let c = pose.inverse() * p;
        let k = cfg.intrinsics();
        let (u, v) = (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy);
        assert!(
            c.z > 0.0
                && (0.0..cfg.width as f64).contains(&u)
                && (0.0..cfg.height as f64).contains(&v),
            "{c}"
        );
        (v.floor() as usize, u.floor() as usize)
    }

    #[test]
    fn intrinsics_follow_the_field_of_view() {
        let k = config().intrinsics();
        assert!((k.fx - 256.0 / (2.0 * 22.5_f64.to_radians().tan())).abs() < 1e-9);
        assert_eq!((k.cx, k.cy), (128.0, 128.0));
    }

    #[test]
    fn pixel_rays_go_through_pixel_centres() {
        let cfg = config();
        let k = cfg.intrinsics();
        for (row, col) in [(0, 0), (127, 128), (255, 3), (40, 200)] {
            let r = cfg.pixel_ray(row, col);
            let (u, v) = (k.fx * r.x / r.z + k.cx, k.fy * r.y / r.z + k.cy);
            assert!((u - (col as f64 + 0.5)).abs() < 1e-9 && (v - (row as f64 + 0.5)).abs() < 1e-9);
        }
        // The four central pixels straddle the boresight; the corner pixels span the fov.
        let (a, b) = (cfg.pixel_ray(127, 127), cfg.pixel_ray(128, 128));
        assert!((a.x + b.x).abs() < 1e-12 && (a.y + b.y).abs() < 1e-12);
        let edge = cfg.pixel_ray(128, 255);
        let half_pixel = 22.5_f64.to_radians().tan() / 256.0;
        assert!((edge.x - (22.5_f64.to_radians().tan() - half_pixel)).abs() < 1e-12);
    }

    #[test]
    fn flat_plain_is_uniform_lambert_with_the_noise() {
        let cfg = config();
        let scene = Scene {
            terrain: Terrain::new(
                1,
                TerrainParams {
                    crater_count: 0,
                    base_amplitude_m: 0.0,
                    albedo_variation: 0.0,
                    ..TerrainParams::default()
                },
            ),
            sun: Sun::default(),
        };
        let truth = DemoDescent::default().truth(0);
        let image = cfg.measure(&scene, &truth, &mut ChaCha8Rng::seed_from_u64(2));
        let px = gray(&image);
        assert_eq!(px.len(), 256 * 256);
        let want = 2500.0 * 0.12 * 8.0_f64.to_radians().sin();
        let mean = px.iter().map(|&p| f64::from(p)).sum::<f64>() / px.len() as f64;
        let var = px
            .iter()
            .map(|&p| (f64::from(p) - mean).powi(2))
            .sum::<f64>()
            / px.len() as f64;
        assert!((mean - want).abs() < 0.1, "{mean} vs {want}");
        let sigma_want = (want / 10.0 + 1.0 + 1.0 / 12.0).sqrt();
        assert!(
            (var.sqrt() / sigma_want - 1.0).abs() < 0.05,
            "{} vs {sigma_want}",
            var.sqrt()
        );
    }

    #[test]
    fn crater_wall_facing_the_sun_is_bright_and_the_other_dark() {
        let cfg = config();
        let scene = Scene {
            terrain: Terrain::new(
                1,
                TerrainParams {
                    crater_count: 1,
                    half_extent_m: 0.0,
                    crater_diameter_min_m: 60.0,
                    crater_diameter_max_m: 60.0,
                    crater_degraded_fraction: 0.0,
                    base_amplitude_m: 0.0,
                    ..TerrainParams::default()
                },
            ),
            sun: Sun::default(),
        };
        let c: Crater = scene.terrain.craters()[0];
        let d = DemoDescent {
            start_position_map_m: Vector3::new(0.0, 0.0, 200.0),
            start_velocity_map_m_s: Vector3::zeros(),
            end_position_map_m: Vector3::new(0.0, 0.0, 200.0),
            ..DemoDescent::default()
        };
        let truth = d.truth(7_000_000_000);
        let image = cfg.measure(&scene, &truth, &mut ChaCha8Rng::seed_from_u64(3));
        let px = gray(&image);
        let sun = scene.sun.direction_map();
        // Inner walls at 0.7 R toward and away from the sun's azimuth.
        let toward = Vector3::new(sun.x, sun.y, 0.0).normalize() * (0.7 * c.radius_m());
        let at = |v: Vector3<f64>| {
            let p = Point3::new(v.x, v.y, scene.terrain.elevation_m(v.x, v.y));
            let (row, col) = project(&cfg, &truth, p);
            f64::from(px[row * cfg.width + col])
        };
        let facing_sun = at(-toward); // the far wall looks back toward the sun
        let facing_away = at(toward);
        let plain = at(Vector3::new(0.0, 2.2 * c.radius_m(), 0.0));
        assert!(
            facing_sun > 3.0 * plain && facing_away < 0.5 * plain,
            "{facing_sun} {plain} {facing_away}"
        );
        let normal = scene.terrain.normal(-toward.x, -toward.y);
        let want = 2500.0 * scene.terrain.albedo(-toward.x, -toward.y) * normal.dot(&sun);
        assert!(
            (facing_sun - want.min(255.0)).abs() < 15.0,
            "{facing_sun} vs {want}"
        );
    }

    #[test]
    fn sky_is_zero() {
        let cfg = CameraConfig {
            max_range_m: 10.0,
            ..config()
        };
        let scene = Scene {
            terrain: Terrain::new(1, TerrainParams::default()),
            sun: Sun::default(),
        };
        let image = cfg.measure(
            &scene,
            &DemoDescent::default().truth(0),
            &mut ChaCha8Rng::seed_from_u64(4),
        );
        assert!(gray(&image).iter().all(|&p| p == 0));
    }

    /// One 60 m crater under the 8 deg sun, seen from 200 m straight above.
    fn crater_scene() -> (Scene, TruthState) {
        let scene = Scene {
            terrain: Terrain::new(
                1,
                TerrainParams {
                    crater_count: 1,
                    half_extent_m: 0.0,
                    crater_diameter_min_m: 60.0,
                    crater_diameter_max_m: 60.0,
                    crater_degraded_fraction: 0.0,
                    base_amplitude_m: 0.0,
                    albedo_variation: 0.0,
                    ..TerrainParams::default()
                },
            ),
            sun: Sun::default(),
        };
        let d = DemoDescent {
            start_position_map_m: Vector3::new(0.0, 0.0, 200.0),
            start_velocity_map_m_s: Vector3::zeros(),
            end_position_map_m: Vector3::new(0.0, 0.0, 200.0),
            ..DemoDescent::default()
        };
        (scene, d.truth(7_000_000_000))
    }

    #[test]
    fn the_low_sun_casts_the_rim_shadow_over_the_crater_floor() {
        let (scene, truth) = crater_scene();
        let c: Crater = scene.terrain.craters()[0];
        let centre = Point3::new(
            c.centre_east_m,
            c.centre_north_m,
            scene.terrain.elevation_m(c.centre_east_m, c.centre_north_m),
        );
        let lit = config();
        let shadowed = CameraConfig {
            cast_shadows: true,
            ..config()
        };
        let (row, col) = project(&lit, &truth, centre);
        let at = |cfg: &CameraConfig| {
            f64::from(
                gray(&cfg.measure(&scene, &truth, &mut ChaCha8Rng::seed_from_u64(5)))
                    [row * cfg.width + col],
            )
        };
        // The floor faces up: lit it reads gain * albedo * sin(8 deg) ~ 42 DN; in the rim's
        // shadow only the read noise is left.
        let (bright, dark) = (at(&lit), at(&shadowed));
        assert!(bright > 30.0 && dark < 5.0, "lit {bright}, shadowed {dark}");
        // The plain far outside the crater is lit either way.
        let far = Point3::new(c.centre_east_m, c.centre_north_m + 2.5 * c.radius_m(), 0.0);
        let far = Point3::new(far.x, far.y, scene.terrain.elevation_m(far.x, far.y));
        let (r2, c2) = project(&lit, &truth, far);
        let px =
            gray(&shadowed.measure(&scene, &truth, &mut ChaCha8Rng::seed_from_u64(5))).to_vec();
        assert!(f64::from(px[r2 * lit.width + c2]) > 30.0);
    }

    #[test]
    fn twelve_bit_frames_carry_sixteen_times_the_levels() {
        let (scene, truth) = crater_scene();
        let cfg8 = config();
        let cfg12 = CameraConfig {
            bit_depth: 12,
            read_noise_dn: 0.0,
            electrons_per_dn: 1e9,
            ..config()
        };
        let img = cfg12.measure(&scene, &truth, &mut ChaCha8Rng::seed_from_u64(6));
        let Pixels::Gray16(px12) = &img.pixels else {
            panic!("12-bit frames are Gray16")
        };
        assert!(px12.iter().all(|&p| p <= 4095));
        let ideal8 = cfg8.render(&scene, &truth);
        let (mut n, mut worst) = (0, 0.0_f64);
        for (p, dn) in px12.iter().zip(&ideal8) {
            if let Some(dn) = dn
                && *dn > 5.0
                && *dn < 200.0
            {
                worst = worst.max((f64::from(*p) / 16.0 - dn).abs());
                n += 1;
            }
        }
        assert!(n > 1000 && worst < 0.05, "{n} pixels, worst {worst}");
    }

    #[test]
    fn rendering_does_not_depend_on_the_thread_split() {
        let (scene, truth) = crater_scene();
        let cfg = CameraConfig {
            cast_shadows: true,
            reflectance: Reflectance::LunarLambert,
            ..config()
        };
        let whole = cfg.render(&scene, &truth);
        let pose =
            Isometry3::from_parts(truth.position_map_m.into(), truth.attitude) * cfg.extrinsics;
        let raster = cfg.footprint_raster(&scene.terrain, &pose, 2);
        assert!(
            raster.is_some(),
            "a nadir view of the ground is rendered on a raster"
        );
        let mut rows = vec![None; cfg.width * 7];
        cfg.render_rows(&scene, raster.as_ref(), &pose, 100..107, 1, &mut rows);
        assert_eq!(&whole[100 * cfg.width..107 * cfg.width], &rows[..]);
        assert_eq!(
            cfg.render_on(&scene, &truth, 1),
            cfg.render_on(&scene, &truth, 3)
        );
    }

    #[test]
    fn the_raster_render_matches_the_analytic_one() {
        let scene = Scene {
            terrain: Terrain::new(5, TerrainParams::landing_site()),
            sun: Sun {
                azimuth_rad: 120.0_f64.to_radians(),
                elevation_rad: 25.0_f64.to_radians(),
            },
        };
        // Near the end of the demo descent, some 40 m up: pixels of about 6 cm.
        let truth = DemoDescent::default().truth(50_000_000_000);
        for shadows in [false, true] {
            let cfg = CameraConfig {
                width: 160,
                height: 120,
                cast_shadows: shadows,
                ..config()
            };
            let pose =
                Isometry3::from_parts(truth.position_map_m.into(), truth.attitude) * cfg.extrinsics;
            let fast = cfg.render(&scene, &truth);
            let mut exact = vec![None; cfg.width * cfg.height];
            cfg.render_rows(&scene, None, &pose, 0..cfg.height, 1, &mut exact);
            let (w, h) = (cfg.width, cfg.height);
            let value = |img: &[Option<f64>], i: usize| {
                img[i].unwrap_or_else(|| panic!("a nadir view has no sky"))
            };
            // Pixel by pixel the analytic render point-samples detail finer than a pixel (it
            // aliases); the raster smooths it. Compared over 4 x 4 blocks, as a slightly
            // defocused camera would see them, the two agree.
            const B: usize = 4;
            let (mut sum_diff, mut sum_exact, mut blocks) = (0.0, 0.0, 0usize);
            for by in 0..h / B {
                for bx in 0..w / B {
                    let mut d = 0.0;
                    let mut e = 0.0;
                    for y in by * B..(by + 1) * B {
                        for x in bx * B..(bx + 1) * B {
                            d += value(&fast, y * w + x) - value(&exact, y * w + x);
                            e += value(&exact, y * w + x);
                        }
                    }
                    sum_diff += (d / (B * B) as f64).abs();
                    sum_exact += e / (B * B) as f64;
                    blocks += 1;
                }
            }
            let mean_abs_dn = sum_diff / blocks as f64;
            let mean_dn = sum_exact / blocks as f64;
            let dark = |img: &[Option<f64>]| (0..w * h).filter(|&i| value(img, i) == 0.0).count();
            let (dark_fast, dark_exact) = (dark(&fast), dark(&exact));
            assert!(
                mean_abs_dn < 0.05 * mean_dn,
                "shadows {shadows}: mean |diff| {mean_abs_dn} DN over 4x4 blocks of a {mean_dn} DN scene"
            );
            assert!(
                (dark_fast as f64 - dark_exact as f64).abs() < 0.02 * (w * h) as f64,
                "shadows {shadows}: {dark_fast} vs {dark_exact} dark pixels"
            );
        }
    }
}
