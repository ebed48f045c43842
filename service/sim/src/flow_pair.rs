//! Simulated descent-camera frame pairs with exact ground-truth optical flow.
//!
//! [`flow_pair`] flies one nadir camera ([`CameraConfig`], the crate's renderer) over a textured
//! [`Terrain`] at constant velocity and constant body rate, renders a frame at `t0 = 0` and one
//! at `t1 = dt_s`, and gives, for every pixel of frame 0, where the terrain point it sees appears
//! in frame 1.
//!
//! # Pixel conventions
//!
//! - Images are row-major, `width * height`; pixel (row, col) is `row * width + col`.
//! - The camera model is the renderer's: pinhole, `fx = fy = width / (2 tan(fov / 2))`,
//!   `(cx, cy) = (width / 2, height / 2)`, and the centre of pixel (row, col) is at
//!   `(u, v) = (col + 0.5, row + 0.5)`. Camera frame: x right, y down, z along the boresight.
//! - The flow of pixel (row, col) is `(du, dv)` in pixels: the terrain point at the centre of
//!   that pixel in frame 0 appears at `(u + du, v + dv)` in frame 1. In OpenCV's convention
//!   (point `(x, y) = (col, row)` at the pixel centre, as a Lucas-Kanade tracker uses) the same
//!   point moves from `(col, row)` to `(col + du, row + dv)`: the half-pixel offset cancels, so
//!   `flow[row * width + col]` is directly the OpenCV flow of point `(col, row)`.
//! - The flow is `None` where it is unknown: the pixel sees sky (no terrain within
//!   `max_range_m`), the point falls outside frame 1 (`u` not in `[0, width)` or `v` not in
//!   `[0, height)`) or behind camera 1, or the terrain hides it from camera 1 (the ray from
//!   camera 1 toward the point meets the terrain more than [`OCCLUSION_MARGIN_M`] before
//!   reaching it).
//!
//! # Geometry and motion
//!
//! The camera is nadir-mounted ([`nadir_mount`], optical centre at [`CAMERA_LEVER_ARM_BODY_M`]
//! in the body frame). At t0 the body has yaw 0 (body x along map east, so the top of the
//! images looks east and their right side south) and is tilted by `tilt_rad` about the
//! horizontal axis `(1, 1, 0) / sqrt 2`, so the boresight is `tilt_rad` from nadir. The camera's
//! optical centre is then at map (0, 0) and `altitude_m` above the mean terrain elevation of the
//! nominal footprint (a 17 x 17 sample of the square of half-side `altitude_m * tan(fov / 2)`
//! under the camera). The body moves at constant `velocity_map_m_s` (no acceleration, gravity
//! is not modelled over the interval) and turns at constant body rate `angular_rate_body_rad_s`:
//! `q(t1) = q(t0) * exp(omega dt / 2)`.
//!
//! [`TruthState::velocity_map_m_s`] is the velocity of the **body origin**. The camera's
//! velocity differs by the lever-arm term `R (omega x r)` (`r` = [`CAMERA_LEVER_ARM_BODY_M`]):
//! [`FlowPair::camera_velocity0_map_m_s`] and [`FlowPair::camera_velocity1_map_m_s`] give it at
//! each instant, [`FlowPair::camera_velocity_map_m_s`] its mean over the interval
//! (`(c1 - c0) / dt`, what the flow between the two frames measures).
//!
//! # How the truth is computed
//!
//! The ray of each frame-0 pixel centre is cast against a raster of the terrain covering both
//! footprints at the finest ground sample distance of the pixels ([`Heightfield`], exact
//! ray / bilinear-patch intersections, as the renderer traces; the analytic terrain beyond
//! it); the hit is projected into camera 1 and the ray from camera 1 toward it is cast again
//! for occlusion. On smooth ground this agrees with casting on the analytic terrain to well
//! under 0.01 px; at the silhouettes of rocks a few pixels wide the raster, like the
//! rendered image, rounds them off, so a pixel or two along a silhouette may be known where
//! the analytic rocks would hide it, or the reverse. The frames themselves are
//! [`CameraConfig::measure`], with the noise switched off when the spec says so.

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, UnitVector3, Vector3};
use pinpoint_core::frame::{CameraImage, CameraIntrinsics};
use pinpoint_core::sensor::SensorId;
use pinpoint_core::terrain::GridGeometry;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::heightfield::Heightfield;
use crate::mounting::nadir_mount;
use crate::raycast::{RaycastParams, raycast_with};
use crate::reflectance::Reflectance;
use crate::rocks::RockParams;
use crate::scene::Scene;
use crate::sensors::CameraConfig;
use crate::sun::Sun;
use crate::terrain::{Terrain, TerrainError, TerrainParams};

/// Optical centre of the camera in the body frame, m (the demo's nadir mount).
pub const CAMERA_LEVER_ARM_BODY_M: [f64; 3] = [0.2, 0.0, -0.5];
/// A terrain point counts as hidden from camera 1 when camera 1's ray toward it meets the
/// terrain more than this before it, m.
pub const OCCLUSION_MARGIN_M: f64 = 0.01;
/// Rays per pixel along each axis when rendering the frames (their mean is the pixel).
pub const PIXEL_SAMPLES_PER_AXIS: usize = 3;
/// Largest image side accepted, pixels.
pub const MAX_IMAGE_SIDE: usize = 4096;
/// Camera noise stream (the terrain uses other streams of the same seed).
const NOISE_STREAM: u64 = 0xf10e_0001;
/// Farthest surface the camera sees, m.
const MAX_RANGE_M: f64 = 5000.0;
/// Ray casting on the analytic terrain, accurate to a millimetre.
const TRUTH_RAYCAST: RaycastParams = RaycastParams {
    min_step_m: 0.25,
    max_slope: 2.0,
    tolerance_m: 1e-3,
};

/// What to simulate: one camera, two instants `dt_s` apart.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowPairSpec {
    /// Seeds the terrain and the camera noise.
    pub seed: u64,
    pub width: usize,
    pub height: usize,
    pub horizontal_fov_rad: f64,
    /// Height of the camera above the mean terrain at t0, m.
    pub altitude_m: f64,
    /// Lander (body origin) velocity in the map frame (ENU), m/s.
    pub velocity_map_m_s: Vector3<f64>,
    /// Body angular rate, rad/s (body frame), constant over the interval: rotates the image.
    pub angular_rate_body_rad_s: Vector3<f64>,
    /// Tilt of the boresight from nadir at t0, rad (small, so frames are not exactly nadir).
    pub tilt_rad: f64,
    /// Time between the frames, s.
    pub dt_s: f64,
    /// Camera shot and read noise on (as in [`CameraConfig`]) or off.
    pub noise: bool,
    pub terrain: TerrainParams,
    pub sun: Sun,
}

impl Default for FlowPairSpec {
    /// A textured descent: 640 x 480 at 50 deg from 100 m (0.15 m per pixel), 5 m/s
    /// horizontal and 3 m/s down, 0.02 rad/s about each body axis, 0.05 rad of tilt, 0.1 s
    /// apart, noise on, over [`FlowPairSpec::textured_terrain`] under a 30 deg sun (azimuth
    /// 120 deg; crater shadows cover about 3 % of the image).
    fn default() -> Self {
        FlowPairSpec {
            seed: 1,
            width: 640,
            height: 480,
            horizontal_fov_rad: 50.0_f64.to_radians(),
            altitude_m: 100.0,
            velocity_map_m_s: Vector3::new(4.0, 3.0, -3.0),
            angular_rate_body_rad_s: Vector3::new(0.02, 0.02, 0.02),
            tilt_rad: 0.05,
            dt_s: 0.1,
            noise: true,
            terrain: FlowPairSpec::textured_terrain(),
            sun: Sun {
                azimuth_rad: 120.0_f64.to_radians(),
                elevation_rad: 30.0_f64.to_radians(),
            },
        }
    }
}

impl FlowPairSpec {
    /// The landing-site world (ridges, a 1.5 deg regional slope) on a 500 m square, made
    /// busier for tracking: craters from 1 m (about 7 px at the default 0.15 m per pixel) at
    /// the lunar equilibrium density, rocks of 0.3 to 2 m (smaller ones are single-pixel dots
    /// that alias differently in each frame), a ninth base octave (1.25 m waves) and the
    /// albedo variation raised to +-30 %.
    pub fn textured_terrain() -> TerrainParams {
        let p = TerrainParams {
            half_extent_m: 250.0,
            crater_diameter_min_m: 1.0,
            base_octaves: 9,
            albedo_variation: 0.3,
            rocks: Some(RockParams {
                diameter_min_m: 0.3,
                ..RockParams::default()
            }),
            ..TerrainParams::landing_site()
        };
        let density = crate::terrain::equilibrium_density_per_km2(p.crater_diameter_min_m);
        p.with_crater_density_per_km2(density)
    }

    /// The camera that renders the frames.
    pub fn camera(&self) -> CameraConfig {
        CameraConfig {
            id: camera_id(),
            period_ns: dt_ns(self.dt_s),
            width: self.width,
            height: self.height,
            horizontal_fov_rad: self.horizontal_fov_rad,
            extrinsics: nadir_mount(Vector3::from(CAMERA_LEVER_ARM_BODY_M)),
            // The default frames average about 140 DN (3 % of the pixels saturate, on sunward
            // crater walls).
            gain_dn: 2200.0,
            // Noise off: infinitely many electrons per DN and no read noise leave the
            // rendered DN, rounded.
            electrons_per_dn: if self.noise { 10.0 } else { f64::INFINITY },
            read_noise_dn: if self.noise { 1.0 } else { 0.0 },
            max_range_m: MAX_RANGE_M,
            reflectance: Reflectance::LunarLambert,
            cast_shadows: true,
            bit_depth: 8,
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), FlowPairError> {
        let (w, h, fov) = (self.width, self.height, self.horizontal_fov_rad);
        let (alt, tilt, dt) = (self.altitude_m, self.tilt_rad, self.dt_s);
        // A non-finite component makes the norm NaN or infinite, which is rejected.
        let v = self.velocity_map_m_s.norm();
        let omega = self.angular_rate_body_rad_s.norm();
        let (el, az) = (self.sun.elevation_rad, self.sun.azimuth_rad);
        let side = |n: usize| (2..=MAX_IMAGE_SIDE).contains(&n);
        #[rustfmt::skip]
        let rules = [
            ("width", w as f64, side(w), "in 2..=4096"),
            ("height", h as f64, side(h), "in 2..=4096"),
            ("horizontal_fov_rad", fov, fov > 0.0 && fov < 2.96, "in (0, 2.96) rad"),
            ("altitude_m", alt, alt > 0.0 && alt <= 2000.0, "in (0, 2000] m"),
            ("velocity_map_m_s", v, v <= 1000.0, "finite, at most 1000 m/s"),
            ("angular_rate_body_rad_s", omega, omega <= 2.0, "finite, at most 2 rad/s"),
            ("tilt_rad", tilt, (0.0..=0.5).contains(&tilt), "in [0, 0.5] rad"),
            ("dt_s", dt, dt > 0.0 && dt <= 10.0, "in (0, 10] s"),
            ("sun.elevation_rad", el, el > 0.0 && el <= FRAC_PI_2, "in (0, pi / 2] rad"),
            ("sun.azimuth_rad", az, true, "finite"),
        ];
        for (field, value, ok, expected) in rules {
            if !ok || !value.is_finite() {
                return Err(FlowPairError::InvalidField {
                    field,
                    value,
                    expected,
                });
            }
        }
        Ok(self.terrain.validate()?)
    }
}

/// Two frames of one camera, `dt_s` apart, and their ground truth.
#[derive(Debug, Clone)]
pub struct FlowPair {
    pub frame0: CameraImage,
    pub frame1: CameraImage,
    /// Body truth at t0 (`t_ns = 0`) and t1 (`t_ns = dt`); the velocity is the body origin's.
    pub truth0: TruthState,
    pub truth1: TruthState,
    pub dt_s: f64,
    /// Per pixel of frame 0, row-major: the flow `(du, dv)` in pixels to where the same terrain
    /// point appears in frame 1, or None where unknown (see the module docs).
    pub flow: Vec<Option<[f64; 2]>>,
    /// The camera that rendered both frames (intrinsics, extrinsics body <- camera, radiometry).
    pub camera: CameraConfig,
    /// The world the frames show.
    pub scene: Scene,
    /// The spec's height of the camera above the mean terrain at t0, m.
    pub altitude_m: f64,
    /// Mean terrain elevation of the nominal footprint that `altitude_m` is measured from, m.
    pub mean_terrain_elevation_m: f64,
    /// Height of the camera's optical centre above the terrain straight below it (map -z),
    /// at t0 and t1, m: what a vertical laser altimeter at the camera would read.
    pub height_above_ground0_m: f64,
    pub height_above_ground1_m: f64,
    /// The camera's (not the body's) velocity in the map frame at t0 and t1, m/s.
    pub camera_velocity0_map_m_s: Vector3<f64>,
    pub camera_velocity1_map_m_s: Vector3<f64>,
}

impl FlowPair {
    pub fn width(&self) -> usize {
        self.camera.width
    }

    pub fn height(&self) -> usize {
        self.camera.height
    }

    /// The pinhole intrinsics of both frames (pixel centres at `col + 0.5`, `row + 0.5`).
    pub fn intrinsics(&self) -> CameraIntrinsics {
        self.camera.intrinsics()
    }

    /// The camera pose at t0, camera -> map (maps camera-frame points to map points).
    pub fn camera_to_map0(&self) -> Isometry3<f64> {
        camera_to_map(&self.truth0, &self.camera)
    }

    /// The camera pose at t1, camera -> map.
    pub fn camera_to_map1(&self) -> Isometry3<f64> {
        camera_to_map(&self.truth1, &self.camera)
    }

    /// The camera's mean velocity over the interval, `(c1 - c0) / dt`, map frame, m/s.
    pub fn camera_velocity_map_m_s(&self) -> Vector3<f64> {
        (self.camera_to_map1().translation.vector - self.camera_to_map0().translation.vector)
            / self.dt_s
    }

    /// True time to contact at t1 (the project's definition, `state::ttc`): the camera's
    /// height above the ground below it over its descent rate (map -z velocity), s; None when
    /// not descending (rate at or below 0.05 m/s) or not above the ground.
    pub fn ttc_s(&self) -> Option<f64> {
        let descent_rate_m_s = -self.camera_velocity1_map_m_s.z;
        (descent_rate_m_s > 0.05 && self.height_above_ground1_m > 0.0)
            .then(|| self.height_above_ground1_m / descent_rate_m_s)
    }

    /// The flow of pixel (row, col) of frame 0; None outside the image or where unknown.
    pub fn flow_at(&self, row: usize, col: usize) -> Option<[f64; 2]> {
        if row >= self.height() || col >= self.width() {
            return None;
        }
        self.flow.get(row * self.width() + col).copied().flatten()
    }

    /// Fraction of the frame-0 pixels whose flow is known.
    pub fn known_fraction(&self) -> f64 {
        let known = self.flow.iter().filter(|f| f.is_some()).count();
        known as f64 / self.flow.len().max(1) as f64
    }
}

/// Why a [`FlowPairSpec`] cannot be simulated; every variant names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlowPairError {
    #[error("flow pair spec field `{field}` is {value}: expected {expected}")]
    InvalidField {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("flow pair spec field `terrain`: {0}")]
    Terrain(#[from] TerrainError),
    #[error(
        "flow pair spec fields `velocity_map_m_s` and `dt_s` fly the camera into the ground: \
         {height_above_ground_m} m above it at t1"
    )]
    IntoTheGround { height_above_ground_m: f64 },
}

impl FlowPairError {
    /// The spec field at fault.
    pub fn field(&self) -> &'static str {
        match self {
            FlowPairError::InvalidField { field, .. } => field,
            FlowPairError::Terrain(_) => "terrain",
            FlowPairError::IntoTheGround { .. } => "dt_s",
        }
    }
}

/// Renders the pair of `spec` and its ground truth.
pub fn flow_pair(spec: &FlowPairSpec) -> Result<FlowPair, FlowPairError> {
    spec.validate()?;
    let scene = Scene {
        terrain: Terrain::try_new(spec.seed, spec.terrain.clone())?,
        sun: spec.sun,
    };
    let camera = spec.camera();
    let (truth0, truth1, mean_terrain_elevation_m) = truths(spec, &scene.terrain, &camera);
    let (pose0, pose1) = (
        camera_to_map(&truth0, &camera),
        camera_to_map(&truth1, &camera),
    );
    let height_above = |pose: &Isometry3<f64>| {
        let c = pose.translation.vector;
        c.z - scene.terrain.elevation_m(c.x, c.y)
    };
    let (height_above_ground0_m, height_above_ground1_m) =
        (height_above(&pose0), height_above(&pose1));
    if height_above_ground1_m <= 0.0 || height_above_ground1_m.is_nan() {
        return Err(FlowPairError::IntoTheGround {
            height_above_ground_m: height_above_ground1_m,
        });
    }

    let threads = std::thread::available_parallelism()
        .map_or(1, usize::from)
        .clamp(1, 16);
    let raster = truth_raster(&scene.terrain, &camera, &[pose0, pose1], threads);
    // Both frames on the one raster the truth is cast on, so that they see the same surface,
    // each pixel integrating its area.
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    rng.set_stream(NOISE_STREAM);
    let frame0 = camera.measure_with(
        &scene,
        &truth0,
        raster.as_ref(),
        PIXEL_SAMPLES_PER_AXIS,
        &mut rng,
    );
    let frame1 = camera.measure_with(
        &scene,
        &truth1,
        raster.as_ref(),
        PIXEL_SAMPLES_PER_AXIS,
        &mut rng,
    );

    let truth = FlowTruth {
        terrain: &scene.terrain,
        raster,
        k: camera.intrinsics(),
        width: camera.width,
        height: camera.height,
        pose0,
        pose1,
    };
    let flow = truth.flow(threads);

    let camera_velocity = |t: &TruthState| {
        let r = Vector3::from(CAMERA_LEVER_ARM_BODY_M);
        t.velocity_map_m_s + t.attitude * t.angular_rate_body_rad_s.cross(&r)
    };
    Ok(FlowPair {
        frame0,
        frame1,
        camera_velocity0_map_m_s: camera_velocity(&truth0),
        camera_velocity1_map_m_s: camera_velocity(&truth1),
        truth0,
        truth1,
        dt_s: spec.dt_s,
        flow,
        camera,
        scene,
        altitude_m: spec.altitude_m,
        mean_terrain_elevation_m,
        height_above_ground0_m,
        height_above_ground1_m,
    })
}

/// The body truth at t0 and t1, and the mean terrain elevation the altitude is measured from.
fn truths(
    spec: &FlowPairSpec,
    terrain: &Terrain,
    camera: &CameraConfig,
) -> (TruthState, TruthState, f64) {
    const N: usize = 17;
    let half_m = spec.altitude_m * (spec.horizontal_fov_rad / 2.0).tan();
    let mut sum_m = 0.0;
    for i in 0..N {
        for j in 0..N {
            let s = |k: usize| half_m * (2.0 * k as f64 / (N - 1) as f64 - 1.0);
            sum_m += terrain.elevation_m(s(j), s(i));
        }
    }
    let mean_m = sum_m / (N * N) as f64;
    let axis = UnitVector3::new_normalize(Vector3::new(1.0, 1.0, 0.0));
    let attitude0 = UnitQuaternion::from_axis_angle(&axis, spec.tilt_rad);
    let centre0 = Vector3::new(0.0, 0.0, mean_m + spec.altitude_m);
    let position0 = centre0 - attitude0 * camera.extrinsics.translation.vector;
    let truth0 = TruthState {
        t_ns: 0,
        position_map_m: position0,
        velocity_map_m_s: spec.velocity_map_m_s,
        acceleration_map_m_s2: Vector3::zeros(),
        attitude: attitude0,
        angular_rate_body_rad_s: spec.angular_rate_body_rad_s,
    };
    let truth1 = TruthState {
        t_ns: dt_ns(spec.dt_s),
        position_map_m: position0 + spec.velocity_map_m_s * spec.dt_s,
        attitude: attitude0
            * UnitQuaternion::from_scaled_axis(spec.angular_rate_body_rad_s * spec.dt_s),
        ..truth0.clone()
    };
    (truth0, truth1, mean_m)
}

/// camera -> map at `truth`.
fn camera_to_map(truth: &TruthState, camera: &CameraConfig) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(truth.position_map_m), truth.attitude)
        * camera.extrinsics
}

/// The ground-truth geometry of one pair.
struct FlowTruth<'a> {
    terrain: &'a Terrain,
    raster: Option<Heightfield>,
    k: CameraIntrinsics,
    width: usize,
    height: usize,
    /// camera -> map at t0 and t1.
    pose0: Isometry3<f64>,
    pose1: Isometry3<f64>,
}

impl FlowTruth<'_> {
    /// Range to the first terrain hit along the ray, m: on the raster where it has one, on
    /// the analytic terrain otherwise.
    fn first_hit_m(
        &self,
        origin: &Point3<f64>,
        direction: &UnitVector3<f64>,
        max_range_m: f64,
    ) -> Option<f64> {
        let on_raster = self.raster.as_ref();
        on_raster
            .and_then(|hf| hf.raycast(origin, direction, max_range_m))
            .or_else(|| raycast_with(self.terrain, origin, direction, max_range_m, &TRUTH_RAYCAST))
    }

    /// The flow of pixel (row, col), or None where unknown.
    fn flow_at(&self, row: usize, col: usize) -> Option<[f64; 2]> {
        let k = &self.k;
        let (u0, v0) = (col as f64 + 0.5, row as f64 + 0.5);
        let ray = Vector3::new((u0 - k.cx) / k.fx, (v0 - k.cy) / k.fy, 1.0);
        let direction0 = UnitVector3::new_normalize(self.pose0.rotation * ray);
        let c0 = Point3::from(self.pose0.translation.vector);
        let point =
            c0 + direction0.into_inner() * self.first_hit_m(&c0, &direction0, MAX_RANGE_M)?;
        let in_camera1 = self.pose1.inverse_transform_point(&point);
        if in_camera1.z <= 0.0 {
            return None;
        }
        let u1 = k.fx * in_camera1.x / in_camera1.z + k.cx;
        let v1 = k.fy * in_camera1.y / in_camera1.z + k.cy;
        if !((0.0..self.width as f64).contains(&u1) && (0.0..self.height as f64).contains(&v1)) {
            return None;
        }
        let c1 = Point3::from(self.pose1.translation.vector);
        let to_point = point - c1;
        let distance_m = to_point.norm();
        let direction1 = UnitVector3::new_normalize(to_point);
        match self.first_hit_m(&c1, &direction1, distance_m + 1.0) {
            Some(r) if r < distance_m - OCCLUSION_MARGIN_M => None,
            _ => Some([u1 - u0, v1 - v0]),
        }
    }

    /// Every pixel's flow, row-major, rows split over `threads` threads.
    fn flow(&self, threads: usize) -> Vec<Option<[f64; 2]>> {
        let mut out = vec![None; self.width * self.height];
        let rows_per_chunk = self.height.div_ceil(threads).max(1);
        std::thread::scope(|s| {
            for (i, chunk) in out
                .chunks_mut(rows_per_chunk * self.width.max(1))
                .enumerate()
            {
                s.spawn(move || {
                    for (n, slot) in chunk.iter_mut().enumerate() {
                        let (row, col) = (i * rows_per_chunk + n / self.width, n % self.width);
                        *slot = self.flow_at(row, col);
                    }
                });
            }
        });
        out
    }
}

/// A raster of the terrain both `poses` (camera -> map) see, at the finest ground sample
/// distance of their pixels (at most 8 cells per pixel: oblique wide views get coarser
/// cells); None when a view has sky (the truth is then cast on the analytic terrain alone).
fn truth_raster(
    terrain: &Terrain,
    camera: &CameraConfig,
    poses: &[Isometry3<f64>],
    threads: usize,
) -> Option<Heightfield> {
    const SAMPLES: usize = 9;
    let k = camera.intrinsics();
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    let (mut finest_m, mut widest_tan) = (f64::INFINITY, 0.0_f64);
    for pose in poses {
        let origin = Point3::from(pose.translation.vector);
        for (i, j) in (0..SAMPLES * SAMPLES).map(|n| (n / SAMPLES, n % SAMPLES)) {
            let u = camera.width as f64 * j as f64 / (SAMPLES - 1) as f64;
            let v = camera.height as f64 * i as f64 / (SAMPLES - 1) as f64;
            let ray = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
            let direction = UnitVector3::new_normalize(pose.rotation * ray);
            let range = raycast_with(terrain, &origin, &direction, MAX_RANGE_M, &TRUTH_RAYCAST)?;
            let hit = origin.coords + direction.into_inner() * range;
            lo = lo.inf(&hit);
            hi = hi.sup(&hit);
            finest_m = finest_m.min(range / k.fx);
            widest_tan = widest_tan.max(direction.x.hypot(direction.y) / direction.z.abs());
        }
    }
    // Rays between the samples may land a little outside their hits (relief).
    let cells_cap = 8.0 * (camera.width * camera.height) as f64;
    let pad = (hi.z - lo.z + 2.0) * widest_tan.min(10.0);
    let (east, north) = (hi.x - lo.x + 2.0 * pad, hi.y - lo.y + 2.0 * pad);
    let cell_m = finest_m.max((east * north / cells_cap).sqrt()).max(1e-3);
    let cols = (east / cell_m).ceil() as usize + 4;
    let rows = (north / cell_m).ceil() as usize + 4;
    let geometry =
        GridGeometry::centred(0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y), cell_m, rows, cols).ok()?;
    Heightfield::from_terrain(terrain, &geometry, threads).ok()
}

/// `dt_s` in nanoseconds (validated: finite, positive, at most 10 s).
fn dt_ns(dt_s: f64) -> u64 {
    (dt_s * 1e9).round().max(0.0) as u64
}

fn camera_id() -> SensorId {
    match SensorId::new("cam0") {
        Ok(id) => id,
        // A short non-empty literal is a valid id.
        Err(e) => unreachable!("camera id: {e}"),
    }
}
