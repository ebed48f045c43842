//! Hazard detection and landing-site selection against ground truth (issue 6, "Truth").
//!
//! # The worlds
//!
//! 200 seeded worlds from pinpoint-sim: a 20 m square map at 0.1 m cells (200 x 200) of
//! fractal regolith with a random regional slope of 0 to 14 degrees (so that some worlds are
//! too steep everywhere), 0 to 6 small craters (1 to 8 m, half of them degraded), sometimes a
//! lobate scarp, and Golombek rocks (abundance k drawn from 0.01 to 0.04, 0.1 to 2 m across,
//! height half the diameter). The DEM the detector sees is the truth elevation at the cell
//! centres plus seeded Gaussian noise of sigma 2 to 3 cm, and that sigma is passed to the
//! detector as the DEM's per-cell sigma. The detector runs on it with the default lander
//! ([`LanderModel::default`]): `compute`, then `select` with `top_k = 1` and no egress check
//! (egress has its own tests).
//!
//! # The truth (an evaluator of its own: no code of the hazard module is used)
//!
//! The truth is the analytic terrain ([`Terrain`]) sampled at 0.05 m (half a DEM cell,
//! noise-free, over the map and 2.2 m beyond it so that every footprint on the map is whole),
//! with the rock list used directly where sampling could miss a rock's highest point. It
//! applies the lander model's documented meaning ([`pinpoint_core::hazard::lander`]) to that
//! surface. At a centre and yaw:
//!
//! - **footprint plane**: the least-squares plane of the true surface over the footprint disc
//!   (`footprint_radius_m`), rocks included;
//! - **pads**: the four pads on the `footprint_radius_m` circle at the yaw; each rests on the
//!   highest true ground within `pad_radius_m` of its centre (the fine samples; the analytic
//!   surface at the disc's edge up the local gradient, where smooth ground is highest; and for
//!   every rock that reaches into the disc the analytic surface at the disc point nearest the
//!   rock's centre, where the rock's cap is highest);
//! - **resting tilt**: the lander rests on its legs, through the higher diagonal pair of pads
//!   (larger sum of heights), on the steeper of the two triangles on that diagonal (it can rock
//!   between them); the tilt of that plane must be at most `max_tilt_deg`;
//! - **legs**: no pad's height deviates from the footprint plane by more than `max_step_m`
//!   (the leg stroke);
//! - **body**: the body's underside, a disc of `body_radius_m` at `clearance_m` above the
//!   resting plane, clears every true ground point under it (found as for the pads, above the
//!   resting plane) — strictly;
//! - **true hazards** (the model's "relief above `max_step_m`"): a fine sample that stands more
//!   than `max_step_m` above or below the least-squares plane of the true surface over the
//!   footprint disc centred on it (for a full disc that plane's height at the centre is the
//!   disc mean); and every rock taller than `max_step_m` (the rock list), over its whole base
//!   disc. The terrain model is Lipschitz (rock flanks are at most 63 degrees), so it has no
//!   true steps (vertical jumps); the detector's step rule is tested on hand-made DEMs below.
//!
//! A **chosen site is truly safe** when, at the chosen yaw, the resting tilt, the legs and the
//! body pass, and no rock taller than `max_step_m` reaches into the landing footprint (the
//! disc of `footprint_radius_m + pad_radius_m`: the pads' outer edges). Required in 100 % of
//! the seeds with a site. Whether the site also keeps the `keep_out_m` margin from every true
//! hazard is reported, not required (the margin is the detector's allowance for its own
//! errors, not a limit of the lander).
//!
//! A **cell is truly safe** (for the acceptance figure) when some allowed yaw passes the tilt,
//! legs and body checks, and no true hazard lies within `footprint_radius_m + keep_out_m` of
//! the centre: the same keep-out rule the detector applies to its hazard cells, so that the
//! margin is not counted against the detector. Of the truly safe cells (300 sampled per seed,
//! at least `footprint_radius_m + keep_out_m` plus two cells from the map's edge, where the
//! detector's "outside the map is unknown" rule does not reach), the detector must mark at
//! least 70 % `safe`.
//!
//! A seed without a site must be genuinely hard: at most [`COMFORTABLE_ALLOWED`] of its sampled
//! cells may be *comfortably* truly safe (at some yaw: tilt 2 degrees under the limit, every leg
//! within 70 % of the stroke, 10 cm of body clearance to spare, and the keep-out plus 0.3 m from
//! every true hazard). A few isolated flat spots on a 10-12 degree regional slope are not
//! enough: the site check keeps sigma margins on the tilt (about 2 degrees at 2.5 cm of noise),
//! which such spots, at the edge of "comfortable", can fail.
//!
//! Hand-made DEMs check detection at 0.1 m cells with the default lander: 0.3 m rocks and
//! 0.3 m steps are hazards with no safe cell within the footprint's reach of them, planes
//! steeper than the tilt limit have no safe cell and an 8 degree plane has safe cells.
//!
//! `cargo test -p pinpoint-sim --test hazard_truth -- --nocapture` prints the figures.

#![allow(
    clippy::panic,
    clippy::indexing_slicing,
    clippy::unwrap_used,
    clippy::expect_used
)]

use pinpoint_core::hazard::{
    HazardInput, HazardLayers, LanderModel, Site, SiteRequest, compute, select,
};
use pinpoint_core::terrain::GridGeometry;
use pinpoint_sim::rocks::{Rock, RockParams};
use pinpoint_sim::terrain::{RidgeParams, Terrain, TerrainParams};
use pinpoint_sim::truth;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::sync::OnceLock;

/// DEM cell, m, and side, cells.
const CELL_M: f64 = 0.1;
const SIDE: usize = 200;
/// Truth sampling, m: half a DEM cell, so that every DEM cell centre is a truth sample.
const FINE_M: f64 = 0.05;
/// Truth samples beyond the map on each side (2.2 m: a whole footprint around every cell).
const MARGIN: usize = 44;
const FINE_SIDE: usize = 2 * (SIDE - 1) + 1 + 2 * MARGIN;
const SEEDS: u64 = 200;
const SAMPLES_PER_SEED: usize = 300;
/// A comfortably safe cell (see the module docs): margins of several times the errors a
/// detector on a 0.1 m DEM with 2-3 cm noise can be expected to make.
const COMFORT_TILT_DEG: f64 = 2.0;
const COMFORT_STEP: f64 = 0.7;
const COMFORT_CLEARANCE_M: f64 = 0.1;
const COMFORT_KEEP_OUT_M: f64 = 0.3;

// ---------------------------------------------------------------------------------------------
// Worlds

/// One simulated world: the terrain, the truth samples and the DEM the detector sees.
#[derive(Debug)]
struct World {
    slope_deg: f64,
    rock_k: f64,
    sigma_m: f64,
    terrain: Terrain,
    /// The DEM's grid.
    grid: GridGeometry,
    dem: Vec<f32>,
    truth: Truth,
}

fn terrain_params(rng: &mut ChaCha8Rng) -> TerrainParams {
    let scarp = rng.random_bool(0.3);
    TerrainParams {
        half_extent_m: 15.0,
        crater_count: rng.random_range(0..=6),
        crater_diameter_min_m: 1.0,
        crater_diameter_max_m: 8.0,
        crater_size_exponent: 2.0,
        crater_degraded_fraction: 0.5,
        degraded_depth_to_diameter_min: 0.04,
        degraded_depth_to_diameter_max: 0.14,
        base_amplitude_m: 0.15,
        base_wavelength_m: 32.0,
        base_octaves: 7,
        base_hurst: 0.85,
        waves_per_octave: 6,
        regional_slope_deg: rng.random_range(0.0..14.0),
        regional_slope_azimuth_deg: rng.random_range(0.0..360.0),
        ridges: RidgeParams {
            ridge_count: 0,
            scarp_count: usize::from(scarp),
            height_m: 0.8,
            half_width_m: 3.0,
            length_m: 24.0,
        },
        rocks: Some(RockParams {
            abundance_k: rng.random_range(0.01..0.04),
            diameter_min_m: 0.1,
            diameter_max_m: 2.0,
            height_to_diameter: 0.5,
        }),
        albedo_mean: 0.12,
        albedo_variation: 0.1,
    }
}

fn world(seed: u64) -> World {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(0x004a_2a7d);
    let params = terrain_params(&mut rng);
    let (slope_deg, rock_k) = (
        params.regional_slope_deg,
        params.rocks.map_or(0.0, |r| r.abundance_k),
    );
    let terrain = Terrain::new(seed, params);
    let grid = GridGeometry::centred(0.0, 0.0, CELL_M, SIDE, SIDE).unwrap();
    let truth = Truth::new(&terrain, &grid);
    let sigma_m = rng.random_range(0.02..0.03);
    let noise = Normal::new(0.0, sigma_m).unwrap();
    let mut dem = Vec::with_capacity(grid.len());
    for row in 0..SIDE {
        for col in 0..SIDE {
            let z = truth.z[truth.fine_of(row, col)];
            dem.push(z + noise.sample(&mut rng) as f32);
        }
    }
    World {
        slope_deg,
        rock_k,
        sigma_m,
        terrain,
        grid,
        dem,
        truth,
    }
}

// ---------------------------------------------------------------------------------------------
// The truth

/// The true surface sampled at [`FINE_M`], its relief hazards and the rocks, bucketed.
#[derive(Debug)]
struct Truth {
    fine: GridGeometry,
    z: Vec<f32>,
    /// |z − the footprint disc mean around the sample| > max_step (false where the disc leaves
    /// the samples: never within the map).
    relief_hazard: Vec<bool>,
    rocks: RockBuckets,
}

/// Rocks in 1 m buckets over the terrain's square.
#[derive(Debug)]
struct RockBuckets {
    half_m: f64,
    side: usize,
    buckets: Vec<Vec<Rock>>,
}

const BUCKET_M: f64 = 1.0;

impl RockBuckets {
    fn new(rocks: &[Rock], half_m: f64) -> RockBuckets {
        let side = (2.0 * half_m / BUCKET_M).ceil() as usize + 1;
        let mut buckets = vec![Vec::new(); side * side];
        let mut out = RockBuckets {
            half_m,
            side,
            buckets: Vec::new(),
        };
        for rock in rocks {
            let (i, j) = out.bucket(rock.centre_east_m, rock.centre_north_m);
            buckets[j * side + i].push(*rock);
        }
        out.buckets = buckets;
        out
    }

    fn bucket(&self, e: f64, n: f64) -> (usize, usize) {
        let at =
            |v: f64| (((v + self.half_m) / BUCKET_M).floor().max(0.0) as usize).min(self.side - 1);
        (at(e), at(n))
    }

    /// Every rock whose base disc comes within `radius_m` of (e, n).
    fn near(&self, e: f64, n: f64, radius_m: f64) -> impl Iterator<Item = &Rock> + '_ {
        // Rocks are at most 2 m across: a rock 1 m beyond the reach can still touch.
        let reach = radius_m + 1.0;
        let (i0, j0) = self.bucket(e - reach, n - reach);
        let (i1, j1) = self.bucket(e + reach, n + reach);
        (j0..=j1)
            .flat_map(move |j| (i0..=i1).map(move |i| j * self.side + i))
            .flat_map(move |b| self.buckets[b].iter())
            .filter(move |r| {
                (r.centre_east_m - e).hypot(r.centre_north_m - n) < radius_m + r.diameter_m / 2.0
            })
    }
}

/// The truth's verdict at one centre and yaw.
#[derive(Debug, Clone, Copy)]
struct Verdict {
    tilt_deg: f64,
    /// Largest |pad height − footprint plane| over the legs, m.
    worst_step_m: f64,
    /// `clearance_m` − the highest true ground above the resting plane under the body, m.
    clearance_m: f64,
}

impl Verdict {
    fn passes(&self, lander: &LanderModel) -> bool {
        self.tilt_deg <= lander.max_tilt_deg
            && self.worst_step_m <= lander.max_step_m
            && self.clearance_m > 0.0
    }

    fn comfortable(&self, lander: &LanderModel) -> bool {
        self.tilt_deg <= lander.max_tilt_deg - COMFORT_TILT_DEG
            && self.worst_step_m <= COMFORT_STEP * lander.max_step_m
            && self.clearance_m >= COMFORT_CLEARANCE_M
    }
}

/// A plane z = c + ge·(e − e0) + gn·(n − n0) around a centre (e0, n0).
#[derive(Debug, Clone, Copy)]
struct Plane {
    c: f64,
    ge: f64,
    gn: f64,
}

impl Plane {
    fn at(&self, de: f64, dn: f64) -> f64 {
        self.c + self.ge * de + self.gn * dn
    }

    fn tilt_deg(&self) -> f64 {
        self.ge.hypot(self.gn).atan().to_degrees()
    }
}

/// The plane through three points (de, dn, z) (None when collinear in plan).
fn plane_through(a: (f64, f64, f64), b: (f64, f64, f64), c: (f64, f64, f64)) -> Option<Plane> {
    let (u, v) = (
        (b.0 - a.0, b.1 - a.1, b.2 - a.2),
        (c.0 - a.0, c.1 - a.1, c.2 - a.2),
    );
    // Normal u x v; z = a.z − (nx (e − a.e) + ny (n − a.n)) / nz.
    let (nx, ny, nz) = (
        u.1 * v.2 - u.2 * v.1,
        u.2 * v.0 - u.0 * v.2,
        u.0 * v.1 - u.1 * v.0,
    );
    if nz.abs() < 1e-12 {
        return None;
    }
    let (ge, gn) = (-nx / nz, -ny / nz);
    Some(Plane {
        c: a.2 - ge * a.0 - gn * a.1,
        ge,
        gn,
    })
}

/// Offsets (d col, d row) of the fine samples within `radius_m` of a sample.
fn disc_offsets(radius_m: f64) -> Vec<(isize, isize)> {
    let r = radius_m / FINE_M + 1e-9;
    let reach = r.floor() as isize;
    let mut out = Vec::new();
    for dr in -reach..=reach {
        for dc in -reach..=reach {
            if ((dr * dr + dc * dc) as f64) <= r * r {
                out.push((dc, dr));
            }
        }
    }
    out
}

impl Truth {
    fn new(terrain: &Terrain, grid: &GridGeometry) -> Truth {
        let lander = LanderModel::default();
        // Fine sample (2 row + MARGIN, 2 col + MARGIN) is the centre of DEM cell (row, col).
        let (e0, n0) = grid.cell_centre(0, 0);
        let m = MARGIN as f64 * FINE_M;
        let fine = GridGeometry::new(
            e0 - m - FINE_M / 2.0,
            n0 + m + FINE_M / 2.0,
            FINE_M,
            FINE_SIDE,
            FINE_SIDE,
        )
        .unwrap();
        let layers = truth::render(terrain, &fine).unwrap();
        let z = layers.elevation_m;
        let relief_hazard = relief_hazards(&z, lander.footprint_radius_m, lander.max_step_m);
        let rocks = RockBuckets::new(terrain.rocks(), terrain.params().half_extent_m + 1.0);
        Truth {
            fine,
            z,
            relief_hazard,
            rocks,
        }
    }

    /// The fine sample at the centre of DEM cell (row, col).
    fn fine_of(&self, row: usize, col: usize) -> usize {
        (2 * row + MARGIN) * FINE_SIDE + 2 * col + MARGIN
    }

    fn sample(&self, i: usize) -> (usize, usize) {
        (i / FINE_SIDE, i % FINE_SIDE)
    }

    fn z_at(&self, row: isize, col: isize) -> f64 {
        assert!(
            row >= 0 && col >= 0 && (row as usize) < FINE_SIDE && (col as usize) < FINE_SIDE,
            "a truth query left the samples"
        );
        f64::from(self.z[row as usize * FINE_SIDE + col as usize])
    }

    /// The least-squares plane of the true surface over the footprint disc around fine sample
    /// `centre` (a full, symmetric disc: the moments are orthogonal).
    fn footprint_plane(&self, centre: usize, disc: &[(isize, isize)]) -> Plane {
        let (row, col) = self.sample(centre);
        let (mut sz, mut sze, mut szn, mut see, mut snn) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(dc, dr) in disc {
            let z = self.z_at(row as isize + dr, col as isize + dc);
            let (de, dn) = (dc as f64 * FINE_M, -(dr as f64) * FINE_M);
            sz += z;
            sze += z * de;
            szn += z * dn;
            see += de * de;
            snn += dn * dn;
        }
        Plane {
            c: sz / disc.len() as f64,
            ge: sze / see,
            gn: szn / snn,
        }
    }

    /// The highest true ground within `radius_m` of the point (de, dn) from fine sample
    /// `centre`, less `plane` (0 for none): fine samples, and the highest point of each rock
    /// reaching into the disc.
    fn highest_above(
        &self,
        terrain: &Terrain,
        centre: usize,
        (de, dn): (f64, f64),
        radius_m: f64,
        plane: &Plane,
    ) -> f64 {
        let (row, col) = self.sample(centre);
        let (ce, cn) = self.fine.cell_centre(row, col);
        // Fine samples: (dc, dr) from the centre sample.
        let (fc, fr) = (de / FINE_M, -dn / FINE_M);
        let reach = radius_m / FINE_M;
        let mut best = f64::NEG_INFINITY;
        let r2 = reach * reach + 1e-9;
        for dr in (fr - reach).ceil() as isize..=(fr + reach).floor() as isize {
            for dc in (fc - reach).ceil() as isize..=(fc + reach).floor() as isize {
                let (x, y) = (dc as f64 - fc, dr as f64 - fr);
                if x * x + y * y > r2 {
                    continue;
                }
                let z = self.z_at(row as isize + dr, col as isize + dc);
                let p = plane.at(dc as f64 * FINE_M, -(dr as f64) * FINE_M);
                best = best.max(z - p);
            }
        }
        let (pe, pn) = (ce + de, cn + dn);
        // The disc's edge up the local gradient (of the ground over the plane): where the
        // highest point of smooth ground lies, which the samples only come near.
        let at_centre = terrain.sample(pe, pn);
        let (ue, un) = (
            at_centre.gradient_east - plane.ge,
            at_centre.gradient_north - plane.gn,
        );
        let up = ue.hypot(un);
        if up > 1e-9 {
            let (qe, qn) = (pe + ue * radius_m / up, pn + un * radius_m / up);
            best = best.max(terrain.elevation_m(qe, qn) - plane.at(qe - ce, qn - cn));
        }
        for rock in self.rocks.near(pe, pn, radius_m) {
            let (ve, vn) = (rock.centre_east_m - pe, rock.centre_north_m - pn);
            let d = ve.hypot(vn);
            let (qe, qn) = if d <= radius_m {
                (rock.centre_east_m, rock.centre_north_m)
            } else {
                (pe + ve * radius_m / d, pn + vn * radius_m / d)
            };
            let z = terrain.elevation_m(qe, qn);
            best = best.max(z - plane.at(qe - ce, qn - cn));
        }
        best
    }

    /// The verdict at fine sample `centre` and `yaw_deg`.
    fn verdict(
        &self,
        terrain: &Terrain,
        lander: &LanderModel,
        fitted: &Plane,
        centre: usize,
        yaw_deg: f64,
    ) -> Verdict {
        assert_eq!(lander.leg_count, 4, "the truth rests four legs");
        let flat = Plane {
            c: 0.0,
            ge: 0.0,
            gn: 0.0,
        };
        let mut pads = [(0.0, 0.0, 0.0); 4];
        let mut worst_step_m = 0.0f64;
        for (k, pad) in pads.iter_mut().enumerate() {
            let a = yaw_deg.to_radians() + std::f64::consts::FRAC_PI_2 * k as f64;
            let (de, dn) = (
                lander.footprint_radius_m * a.cos(),
                lander.footprint_radius_m * a.sin(),
            );
            let h = self.highest_above(terrain, centre, (de, dn), lander.pad_radius_m, &flat);
            worst_step_m = worst_step_m.max((h - fitted.at(de, dn)).abs());
            *pad = (de, dn, h);
        }
        let [p0, p1, p2, p3] = pads;
        let (x, y) = if p0.2 + p2.2 >= p1.2 + p3.2 {
            (plane_through(p0, p1, p2), plane_through(p0, p2, p3))
        } else {
            (plane_through(p1, p2, p3), plane_through(p1, p3, p0))
        };
        let (x, y) = (x.unwrap(), y.unwrap());
        let rest = if x.tilt_deg() >= y.tilt_deg() { x } else { y };
        let above = self.highest_above(terrain, centre, (0.0, 0.0), lander.body_radius_m, &rest);
        Verdict {
            tilt_deg: rest.tilt_deg(),
            worst_step_m,
            clearance_m: lander.clearance_m - above,
        }
    }

    /// Distances from fine sample `centre` to the nearest true hazard and to the nearest rock
    /// taller than `max_step_m` (its base disc), searched out to `reach_m` (infinity when none
    /// is that near); a hazard is a relief sample or such a rock.
    fn hazard_distances_m(
        &self,
        lander: &LanderModel,
        centre: usize,
        reach_m: f64,
        disc: &[(isize, isize)],
    ) -> (f64, f64) {
        let (row, col) = self.sample(centre);
        let mut best2 = f64::INFINITY;
        for &(dc, dr) in disc {
            let (r, c) = (row as isize + dr, col as isize + dc);
            if self.relief_hazard[r as usize * FINE_SIDE + c as usize] {
                best2 = best2.min(((dc * dc + dr * dr) as f64) * FINE_M * FINE_M);
            }
        }
        let (e, n) = self.fine.cell_centre(row, col);
        let mut rock = f64::INFINITY;
        for r in self.rocks.near(e, n, reach_m) {
            if r.height_m > lander.max_step_m {
                let d = (r.centre_east_m - e).hypot(r.centre_north_m - n) - r.diameter_m / 2.0;
                rock = rock.min(d.max(0.0));
            }
        }
        (best2.sqrt().min(rock), rock)
    }
}

/// |z − mean over the disc of `radius_m` around each sample| > `max_step_m`, from per-row
/// prefix sums (false where the disc leaves the samples).
fn relief_hazards(z: &[f32], radius_m: f64, max_step_m: f64) -> Vec<bool> {
    let side = FINE_SIDE;
    let r = radius_m / FINE_M + 1e-9;
    let reach = r.floor() as usize;
    let chords: Vec<(isize, usize)> = (-(reach as isize)..=reach as isize)
        .map(|dy| {
            (
                dy,
                (r * r - (dy * dy) as f64).max(0.0).sqrt().floor() as usize,
            )
        })
        .collect();
    let count: usize = chords.iter().map(|&(_, h)| 2 * h + 1).sum();
    let mut prefix = vec![0.0f64; side * (side + 1)];
    for row in 0..side {
        let p = &mut prefix[row * (side + 1)..(row + 1) * (side + 1)];
        for col in 0..side {
            p[col + 1] = p[col] + f64::from(z[row * side + col]);
        }
    }
    let mut out = vec![false; side * side];
    let mut sum = vec![0.0f64; side];
    let (c0, c1) = (reach, side - reach);
    for row in reach..side - reach {
        let acc = &mut sum[c0..c1];
        acc.fill(0.0);
        for &(dy, half) in &chords {
            let rr = (row as isize + dy) as usize;
            let p = &prefix[rr * (side + 1)..(rr + 1) * (side + 1)];
            let hi = &p[c0 + half + 1..c1 + half + 1];
            let lo = &p[c0 - half..c1 - half];
            for ((a, h), l) in acc.iter_mut().zip(hi).zip(lo) {
                *a += h - l;
            }
        }
        for (k, a) in acc.iter().enumerate() {
            let i = row * side + c0 + k;
            out[i] = (f64::from(z[i]) - a / count as f64).abs() > max_step_m;
        }
    }
    out
}

/// The fine sample discs the truth scans.
#[derive(Debug)]
struct Discs {
    footprint: Vec<(isize, isize)>,
    keep_out: Vec<(isize, isize)>,
}

impl Discs {
    fn new(lander: &LanderModel) -> Discs {
        Discs {
            footprint: disc_offsets(lander.footprint_radius_m),
            keep_out: disc_offsets(keep_out_reach_m(lander)),
        }
    }
}

/// How far the truth looks for hazards around a centre: the keep-out and the comfort margin.
fn keep_out_reach_m(lander: &LanderModel) -> f64 {
    lander.footprint_radius_m + lander.keep_out_m + COMFORT_KEEP_OUT_M + FINE_M
}

// ---------------------------------------------------------------------------------------------
// One seed

/// What one seed gave.
#[derive(Debug, Clone)]
struct SeedResult {
    seed: u64,
    slope_deg: f64,
    rock_k: f64,
    sigma_m: f64,
    site: Option<SiteCheck>,
    reasons: Vec<String>,
    /// Sampled cells: truly safe, of those marked safe, and why the others were refused.
    truly_safe: usize,
    accepted: usize,
    refused: Refusals,
    /// Sampled cells marked safe that are not truly safe.
    marked_safe: usize,
    false_safe: usize,
    comfortable: usize,
    detector_safe_cells: usize,
}

/// The truth at a chosen site.
#[derive(Debug, Clone)]
struct SiteCheck {
    site: Site,
    verdict: Verdict,
    hazard_distance_m: f64,
    rock_distance_m: f64,
    truly_safe: bool,
    keeps_out: bool,
}

/// Why the detector refused truly safe cells (the first failing check, in the detector's
/// order).
#[derive(Debug, Clone, Copy, Default)]
struct Refusals {
    unknown: usize,
    tilt: usize,
    near_hazard: usize,
    clearance: usize,
    legs: usize,
}

impl Refusals {
    fn add(&mut self, other: &Refusals) {
        self.unknown += other.unknown;
        self.tilt += other.tilt;
        self.near_hazard += other.near_hazard;
        self.clearance += other.clearance;
        self.legs += other.legs;
    }

    fn classify(&mut self, layers: &HazardLayers, lander: &LanderModel, i: usize) {
        let tilt = layers.fit.tilt_deg[i];
        if !tilt.is_finite() {
            self.unknown += 1;
        } else if f64::from(tilt) > lander.max_tilt_deg {
            self.tilt += 1;
        } else if f64::from(layers.hazard_distance_m[i])
            < lander.footprint_radius_m + lander.keep_out_m
        {
            self.near_hazard += 1;
        } else if layers.clearance_m[i] <= 0.0 {
            self.clearance += 1;
        } else {
            self.legs += 1;
        }
    }
}

fn run_seed(seed: u64, lander: &LanderModel, discs: &Discs) -> SeedResult {
    let w = world(seed);
    let sigma = vec![w.sigma_m as f32; w.dem.len()];
    let layers = compute(
        &HazardInput {
            elevation_m: &w.dem,
            geometry: &w.grid,
            sigma_m: Some(&sigma),
            suns: &[],
        },
        lander,
    )
    .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
    let request = SiteRequest {
        top_k: 1,
        ..SiteRequest::default()
    };
    let selection = select(&layers, lander, &request, None);
    let keep_out = lander.footprint_radius_m + lander.keep_out_m;
    let reach = keep_out_reach_m(lander);

    let site = selection.sites.first().map(|site| {
        let centre = w.truth.fine_of(site.row, site.col);
        let fitted = w.truth.footprint_plane(centre, &discs.footprint);
        let verdict = w
            .truth
            .verdict(&w.terrain, lander, &fitted, centre, site.yaw_deg);
        let (hazard_distance_m, rock_distance_m) =
            w.truth
                .hazard_distances_m(lander, centre, reach, &discs.keep_out);
        let truly_safe = verdict.passes(lander)
            && rock_distance_m >= lander.footprint_radius_m + lander.pad_radius_m;
        SiteCheck {
            site: site.clone(),
            verdict,
            hazard_distance_m,
            rock_distance_m,
            truly_safe,
            keeps_out: hazard_distance_m >= keep_out,
        }
    });

    // Sampled cells, far enough from the edge that the detector's "outside is unknown" rule
    // does not reach them.
    let border = (keep_out / CELL_M).ceil() as usize + 2;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(0x005a_3b1e);
    let mut out = SeedResult {
        seed,
        slope_deg: w.slope_deg,
        rock_k: w.rock_k,
        sigma_m: w.sigma_m,
        site,
        reasons: selection.reasons.clone(),
        truly_safe: 0,
        accepted: 0,
        refused: Refusals::default(),
        marked_safe: 0,
        false_safe: 0,
        comfortable: 0,
        detector_safe_cells: layers.counts.safe,
    };
    for _ in 0..SAMPLES_PER_SEED {
        let row = rng.random_range(border..SIDE - border);
        let col = rng.random_range(border..SIDE - border);
        let i = w.grid.index(row, col);
        let centre = w.truth.fine_of(row, col);
        let (hazard_distance_m, _) =
            w.truth
                .hazard_distances_m(lander, centre, reach, &discs.keep_out);
        let mut safe = false;
        let mut comfortable = false;
        if hazard_distance_m >= keep_out {
            let fitted = w.truth.footprint_plane(centre, &discs.footprint);
            for &yaw in &lander.yaw_deg {
                let v = w.truth.verdict(&w.terrain, lander, &fitted, centre, yaw);
                safe |= v.passes(lander);
                comfortable |=
                    v.comfortable(lander) && hazard_distance_m >= keep_out + COMFORT_KEEP_OUT_M;
                if comfortable || (safe && hazard_distance_m < keep_out + COMFORT_KEEP_OUT_M) {
                    break;
                }
            }
        }
        out.comfortable += usize::from(comfortable);
        if layers.safe[i] {
            out.marked_safe += 1;
            out.false_safe += usize::from(!safe);
        }
        if safe {
            out.truly_safe += 1;
            if layers.safe[i] {
                out.accepted += 1;
            } else {
                out.refused.classify(&layers, lander, i);
            }
        }
    }
    out
}

fn run_all() -> Vec<SeedResult> {
    let lander = LanderModel::default();
    let discs = Discs::new(&lander);
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get().clamp(1, 4)) as u64;
    let mut results: Vec<SeedResult> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (lander, discs) = (&lander, &discs);
                s.spawn(move || {
                    (0..SEEDS)
                        .filter(|seed| seed % threads == t)
                        .map(|seed| run_seed(seed, lander, discs))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    results.sort_by_key(|r| r.seed);
    results
}

/// The 200 seeds, run once for the tests that read them; the figures are printed then.
fn results() -> &'static [SeedResult] {
    static RESULTS: OnceLock<Vec<SeedResult>> = OnceLock::new();
    RESULTS.get_or_init(|| {
        let t0 = std::time::Instant::now();
        let results = run_all();
        print_figures(&results, t0.elapsed().as_secs_f64());
        results
    })
}

fn print_figures(results: &[SeedResult], seconds: f64) {
    let sites: Vec<&SiteCheck> = results.iter().filter_map(|r| r.site.as_ref()).collect();
    let truly_safe_sites = sites.iter().filter(|s| s.truly_safe).count();
    let keeping_out = sites.iter().filter(|s| s.keeps_out).count();
    let (truly_safe, accepted) = results
        .iter()
        .fold((0, 0), |(t, a), r| (t + r.truly_safe, a + r.accepted));
    let mut refused = Refusals::default();
    for r in results {
        refused.add(&r.refused);
    }
    let (marked, false_safe) = results
        .iter()
        .fold((0, 0), |(m, f), r| (m + r.marked_safe, f + r.false_safe));
    let no_site: Vec<&SeedResult> = results.iter().filter(|r| r.site.is_none()).collect();
    let mut dtilt: Vec<f64> = sites
        .iter()
        .map(|s| s.verdict.tilt_deg - s.site.tilt_deg)
        .collect();
    dtilt.sort_by(f64::total_cmp);
    let quantile = |q: f64| {
        dtilt
            .get(((dtilt.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    eprintln!(
        "hazard truth: {} seeds, {} m square at {} m cells, DEM noise 2-3 cm, {} sampled cells per seed ({seconds:.1} s)",
        results.len(),
        SIDE as f64 * CELL_M,
        CELL_M,
        SAMPLES_PER_SEED,
    );
    eprintln!(
        "  sites chosen: {} of {} seeds; truly safe: {truly_safe_sites} of {} ({:.1} %); keeping the keep-out margin from true hazards too: {keeping_out}",
        sites.len(),
        results.len(),
        sites.len(),
        100.0 * truly_safe_sites as f64 / sites.len().max(1) as f64,
    );
    eprintln!(
        "  resting tilt at the chosen site and yaw, truth - detector: median {:+.2}, 95th percentile {:+.2}, max {:+.2} deg",
        quantile(0.5),
        quantile(0.95),
        quantile(1.0)
    );
    eprintln!(
        "  acceptance of the truly safe area: {accepted} of {truly_safe} sampled cells ({:.1} %); the others refused for (first failing check): tilt {}, near a hazard {}, clearance {}, legs {}, unknown {}",
        100.0 * accepted as f64 / truly_safe.max(1) as f64,
        refused.tilt,
        refused.near_hazard,
        refused.clearance,
        refused.legs,
        refused.unknown
    );
    eprintln!(
        "  sampled cells marked safe: {marked}, of which not truly safe: {false_safe} ({:.1} %; candidates are re-checked exactly before they become sites)",
        100.0 * false_safe as f64 / marked.max(1) as f64
    );
    eprintln!(
        "  seeds with no site: {} (regional slopes {:?} deg; sampled cells in them truly safe: {}, comfortably safe: {})",
        no_site.len(),
        no_site
            .iter()
            .map(|r| (r.slope_deg * 10.0).round() / 10.0)
            .collect::<Vec<_>>(),
        no_site.iter().map(|r| r.truly_safe).sum::<usize>(),
        no_site.iter().map(|r| r.comfortable).sum::<usize>()
    );
    for r in results {
        if let Some(s) = &r.site
            && !(s.truly_safe && s.keeps_out)
        {
            eprintln!("  {}", describe(r, s));
        }
    }
}

fn describe(r: &SeedResult, s: &SiteCheck) -> String {
    let lander = LanderModel::default();
    let v = &s.verdict;
    let mut why = Vec::new();
    if v.tilt_deg > lander.max_tilt_deg {
        why.push("tilt");
    }
    if v.worst_step_m > lander.max_step_m {
        why.push("legs");
    }
    if v.clearance_m <= 0.0 {
        why.push("clearance");
    }
    if s.rock_distance_m < lander.footprint_radius_m + lander.pad_radius_m {
        why.push("rock over max_step in the footprint");
    }
    if why.is_empty() {
        why.push("safe, but a true hazard inside the keep-out margin");
    }
    format!(
        "seed {} (slope {:.1} deg, rock k {:.3}, sigma {:.3} m): site ({}, {}) yaw {}: detector tilt {:.2} deg, strain {:.2}, clearance {:.3} m, hazard distance {:.2} m, safety {:.3} | truth tilt {:.2} deg, worst leg step {:.3} m, clearance {:.3} m, hazard distance {:.2} m, rock over max_step at {:.2} m -> {}",
        r.seed,
        r.slope_deg,
        r.rock_k,
        r.sigma_m,
        s.site.row,
        s.site.col,
        s.site.yaw_deg,
        s.site.tilt_deg,
        s.site.leg_strain,
        s.site.clearance_m,
        s.site.hazard_distance_m,
        s.site.safety,
        v.tilt_deg,
        v.worst_step_m,
        v.clearance_m,
        s.hazard_distance_m,
        s.rock_distance_m,
        why.join(", ")
    )
}

#[test]
fn chosen_sites_are_truly_safe() {
    let results = results();
    let chosen = results.iter().filter(|r| r.site.is_some()).count();
    assert!(
        chosen >= results.len() / 2,
        "too few worlds gave a site to say anything: {chosen}"
    );
    let unsafe_sites: Vec<String> = results
        .iter()
        .filter_map(|r| {
            let s = r.site.as_ref()?;
            (!s.truly_safe).then(|| describe(r, s))
        })
        .collect();
    assert!(
        unsafe_sites.is_empty(),
        "{} of {chosen} chosen sites are not truly safe:\n{}",
        unsafe_sites.len(),
        unsafe_sites.join("\n")
    );
}

#[test]
fn the_detector_accepts_at_least_70_percent_of_the_truly_safe_area() {
    let results = results();
    let (truly_safe, accepted) = results
        .iter()
        .fold((0, 0), |(t, a), r| (t + r.truly_safe, a + r.accepted));
    assert!(
        truly_safe >= 10 * SAMPLES_PER_SEED,
        "too few truly safe cells sampled: {truly_safe}"
    );
    let acceptance = accepted as f64 / truly_safe as f64;
    assert!(
        acceptance >= 0.70,
        "the detector accepts only {accepted} of {truly_safe} truly safe cells ({:.1} %)",
        100.0 * acceptance
    );
}

/// Comfortably safe sampled cells a seed without a site may have (of its samples, see the
/// module docs): 2 % of [`SAMPLES_PER_SEED`].
const COMFORTABLE_ALLOWED: usize = SAMPLES_PER_SEED / 50;

#[test]
fn seeds_without_a_site_are_genuinely_hard() {
    let results = results();
    let no_site: Vec<&SeedResult> = results.iter().filter(|r| r.site.is_none()).collect();
    assert!(
        no_site.len() >= 5,
        "the worlds should include some too steep to land on: {} without a site",
        no_site.len()
    );
    let missed: Vec<String> = no_site
        .iter()
        .filter(|r| r.comfortable > COMFORTABLE_ALLOWED)
        .map(|r| {
            format!(
                "seed {} (slope {:.1} deg): {} comfortably safe sampled cells ({} truly safe; {} cells marked safe); {:?}",
                r.seed, r.slope_deg, r.comfortable, r.truly_safe, r.detector_safe_cells, r.reasons
            )
        })
        .collect();
    assert!(
        missed.is_empty(),
        "seeds with no site but comfortably safe ground:\n{}",
        missed.join("\n")
    );
}

// ---------------------------------------------------------------------------------------------
// Hand-made DEMs at 0.1 m cells, default lander

/// A 20 m square at 0.1 m cells, centred on the origin.
fn flat_grid() -> GridGeometry {
    GridGeometry::centred(0.0, 0.0, CELL_M, 200, 200).unwrap()
}

/// A plane rising at `tilt_deg` toward `azimuth_deg` (clockwise from north).
fn plane(g: &GridGeometry, tilt_deg: f64, azimuth_deg: f64) -> Vec<f32> {
    let slope = tilt_deg.to_radians().tan();
    let (sin, cos) = azimuth_deg.to_radians().sin_cos();
    (0..g.len())
        .map(|i| {
            let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
            (10.0 + slope * (e * sin + n * cos)) as f32
        })
        .collect()
}

fn with_noise(z: &[f32], sigma_m: f64, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma_m).unwrap();
    z.iter()
        .map(|&v| v + noise.sample(&mut rng) as f32)
        .collect()
}

fn detect(z: &[f32], g: &GridGeometry, sigma_m: f64) -> HazardLayers {
    let sigma = vec![sigma_m as f32; z.len()];
    compute(
        &HazardInput {
            elevation_m: z,
            geometry: g,
            sigma_m: (sigma_m > 0.0).then_some(&sigma[..]),
            suns: &[],
        },
        &LanderModel::default(),
    )
    .unwrap()
}

/// Cells whose centre lies within `radius_m` of (e, n) and pass `keep`.
fn cells_near(
    g: &GridGeometry,
    (e, n): (f64, f64),
    radius_m: f64,
    keep: impl Fn(usize) -> bool,
) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for row in 0..g.rows {
        for col in 0..g.cols {
            let (ce, cn) = g.cell_centre(row, col);
            if (ce - e).hypot(cn - n) < radius_m && keep(g.index(row, col)) {
                out.push((row, col));
            }
        }
    }
    out
}

/// Safe cells at least `from_m` away from (e, n).
fn safe_cells_beyond(layers: &HazardLayers, at: (f64, f64), from_m: f64) -> usize {
    let g = &layers.geometry;
    (0..g.len())
        .filter(|&i| {
            let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
            layers.safe[i] && (e - at.0).hypot(n - at.1) >= from_m
        })
        .count()
}

/// A sim rock of 0.3 m (0.6 m across, a paraboloid cap) on planes, at centres on, between
/// and off cell centres, in the open and near the map's edge, without and with 2.5 cm noise:
/// its cells where it stands clearly above the leg stroke are hazards (noise-free), some cell
/// of it is a hazard (noisy), and no safe cell has it under its footprint.
#[test]
fn rocks_of_0_3_m_are_hazards_and_no_safe_footprint_touches_them() {
    let lander = LanderModel::default();
    let g = flat_grid();
    let (diameter, height) = (0.6, 0.3);
    let radius = diameter / 2.0;
    let (e0, n0) = g.cell_centre(60, 70);
    let places = [
        (e0, n0),
        (e0 + 0.05, n0 - 0.05),
        (e0 + 0.032, n0 + 0.017),
        (-8.6, 1.03), // 1.4 m inside the west edge
        (4.27, 9.05), // 0.95 m inside the north edge
    ];
    let mut failures = Vec::new();
    for &(tilt, azimuth) in &[(0.0, 0.0), (6.0, 130.0)] {
        for &(re, rn) in &places {
            let mut z = plane(&g, tilt, azimuth);
            let mut top = Vec::new();
            for (i, v) in z.iter_mut().enumerate() {
                let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
                let r = (e - re).hypot(n - rn);
                if r < radius {
                    let h = height * (1.0 - (r / radius).powi(2));
                    *v += h as f32;
                    if h > lander.max_step_m + 0.01 {
                        top.push(i);
                    }
                }
            }
            for sigma in [0.0, 0.025] {
                let dem = if sigma > 0.0 {
                    with_noise(&z, sigma, 11)
                } else {
                    z.clone()
                };
                let h = detect(&dem, &g, sigma);
                let case =
                    format!("rock at ({re:.2}, {rn:.2}) on a {tilt} deg plane, noise {sigma} m");
                let missed = top.iter().filter(|&&i| !h.hazard[i]).count();
                if missed == top.len() {
                    failures.push(format!("{case}: no hazard cell on the rock"));
                } else if sigma == 0.0 && missed > 0 {
                    failures.push(format!(
                        "{case}: {missed} of its {} cells over max_step are not hazards",
                        top.len()
                    ));
                }
                let reach = lander.footprint_radius_m + radius;
                let touching = cells_near(&g, (re, rn), reach, |i| h.safe[i]);
                if !touching.is_empty() {
                    let nearest = touching
                        .iter()
                        .map(|&(row, col)| {
                            let (e, n) = g.cell_centre(row, col);
                            (e - re).hypot(n - rn)
                        })
                        .fold(f64::INFINITY, f64::min);
                    failures.push(format!(
                        "{case}: {} safe cells have the rock under their footprint (centres from {nearest:.2} m of the rock's centre; the footprint reaches {reach} m)",
                        touching.len()
                    ));
                }
                if safe_cells_beyond(&h, (re, rn), reach + 1.0) < 1000 {
                    failures.push(format!("{case}: the rest of the map should be safe"));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// A 0.3 m step along a line through `through` at `heading_deg` (counterclockwise from
/// east), the ground to the line's left raised, over a face `face_m` wide (0: vertical), and
/// the signed distance to the line (> 0 on the raised side).
fn step_dem(
    g: &GridGeometry,
    through: (f64, f64),
    heading_deg: f64,
    face_m: f64,
) -> (Vec<f32>, impl Fn(f64, f64) -> f64) {
    let (sin, cos) = heading_deg.to_radians().sin_cos();
    let signed = move |e: f64, n: f64| -(e - through.0) * sin + (n - through.1) * cos;
    let z = (0..g.len())
        .map(|i| {
            let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
            let d = signed(e, n);
            let rise = if face_m > 0.0 {
                ((d + face_m / 2.0) / face_m).clamp(0.0, 1.0)
            } else if d >= 0.0 {
                1.0
            } else {
                0.0
            };
            (5.0 + 0.3 * rise) as f32
        })
        .collect();
    (z, signed)
}

/// 0.3 m steps across the map at several offsets and headings, vertical and with a face one
/// cell wide (72 degrees), without and with 2.5 cm noise: the cells with a 4-neighbour across a
/// vertical step are hazards (noise-free), some cell along every step is a hazard, and no
/// safe cell has the step under its footprint.
#[test]
fn steps_of_0_3_m_are_hazards_and_no_safe_footprint_touches_them() {
    let lander = LanderModel::default();
    let g = flat_grid();
    let mut failures = Vec::new();
    for &(through, heading) in &[
        ((0.0, 0.0), 90.0),
        ((0.03, 0.0), 90.0),
        ((0.0, -1.01), 0.0),
        ((0.5, 0.3), 30.0),
        ((0.0, 0.0), 45.0),
        ((-0.02, 0.04), 117.0),
    ] {
        for &face in &[0.0, 0.1] {
            for sigma in [0.0, 0.025] {
                let (z, signed) = step_dem(&g, through, heading, face);
                let dem = if sigma > 0.0 {
                    with_noise(&z, sigma, 12)
                } else {
                    z
                };
                let h = detect(&dem, &g, sigma);
                let case = format!(
                    "a 0.3 m step through {through:?} heading {heading} deg, face {face} m, noise {sigma} m"
                );
                let near_face = |i: usize| {
                    let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
                    signed(e, n).abs() < face / 2.0 + CELL_M
                };
                if !(0..g.len()).any(|i| near_face(i) && h.hazard[i]) {
                    failures.push(format!("{case}: no hazard cell along the step"));
                }
                if face == 0.0 && sigma == 0.0 {
                    // A cell with a 4-neighbour on the other side of the step.
                    let across = |i: usize| {
                        let (row, col) = (i / g.cols, i % g.cols);
                        let side = |r: usize, c: usize| {
                            let (e, n) = g.cell_centre(r, c);
                            signed(e, n) >= 0.0
                        };
                        [(0isize, 1isize), (1, 0), (0, -1), (-1, 0)]
                            .iter()
                            .any(|&(dr, dc)| {
                                let (rr, cc) = (row as isize + dr, col as isize + dc);
                                rr >= 0
                                    && cc >= 0
                                    && rr < g.rows as isize
                                    && cc < g.cols as isize
                                    && side(rr as usize, cc as usize) != side(row, col)
                            })
                    };
                    let edge: Vec<usize> = (0..g.len()).filter(|&i| across(i)).collect();
                    let missed = edge.iter().filter(|&&i| !h.hazard[i]).count();
                    if missed > 0 {
                        failures.push(format!(
                            "{case}: {missed} of the {} cells along the step are not hazards",
                            edge.len()
                        ));
                    }
                }
                let touching: Vec<f64> = (0..g.len())
                    .filter_map(|i| {
                        let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
                        let d = signed(e, n).abs() - face / 2.0;
                        (h.safe[i] && d < lander.footprint_radius_m).then_some(d)
                    })
                    .collect();
                if !touching.is_empty() {
                    let nearest = touching.iter().fold(f64::INFINITY, |a, &b| a.min(b));
                    failures.push(format!(
                        "{case}: {} safe cells have the step under their footprint (the nearest {nearest:.2} m from it)",
                        touching.len()
                    ));
                }
                if h.counts.safe < 1000 {
                    failures.push(format!(
                        "{case}: the ground away from the step should be safe"
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn planes_over_the_tilt_limit_have_no_safe_cell_and_8_degrees_has() {
    let g = flat_grid();
    for &azimuth in &[0.0, 35.0, 90.0, 200.0] {
        for sigma in [0.0, 0.025] {
            for &(tilt, want_safe) in &[(8.0, true), (10.5, false), (11.0, false), (15.0, false)] {
                let z = plane(&g, tilt, azimuth);
                let dem = if sigma > 0.0 {
                    with_noise(&z, sigma, 13)
                } else {
                    z
                };
                let h = detect(&dem, &g, sigma);
                let case = format!("a {tilt} deg plane toward {azimuth} deg, noise {sigma} m");
                if want_safe {
                    assert!(
                        h.counts.safe > g.len() / 3,
                        "{case}: only {} safe cells",
                        h.counts.safe
                    );
                    let sel = select(
                        &h,
                        &LanderModel::default(),
                        &SiteRequest {
                            top_k: 1,
                            ..SiteRequest::default()
                        },
                        None,
                    );
                    assert_eq!(sel.sites.len(), 1, "{case}: {:?}", sel.reasons);
                } else {
                    assert_eq!(h.counts.safe, 0, "{case}: cells marked safe");
                }
            }
        }
    }
}

/// The truth evaluator itself, on a terrain that is a plane: the resting tilt is the plane's,
/// every pad rests `pad_radius · slope` above the plane (its uphill edge), the body clears by
/// `clearance_m` plus that, and there is no hazard.
#[test]
fn the_truth_reads_a_plane_exactly() {
    let lander = LanderModel::default();
    let discs = Discs::new(&lander);
    let slope_deg = 7.0;
    let terrain = Terrain::new(
        1,
        TerrainParams {
            half_extent_m: 15.0,
            crater_count: 0,
            base_amplitude_m: 0.0,
            regional_slope_deg: slope_deg,
            regional_slope_azimuth_deg: 70.0,
            rocks: None,
            ..TerrainParams::default()
        },
    );
    let grid = GridGeometry::centred(0.0, 0.0, CELL_M, SIDE, SIDE).unwrap();
    let truth = Truth::new(&terrain, &grid);
    assert!(!truth.relief_hazard.iter().any(|&h| h));
    let lift = lander.pad_radius_m * slope_deg.to_radians().tan();
    for &(row, col, yaw) in &[(100, 100, 0.0), (40, 150, 15.0), (160, 30, 75.0)] {
        let centre = truth.fine_of(row, col);
        let fitted = truth.footprint_plane(centre, &discs.footprint);
        assert!((fitted.tilt_deg() - slope_deg).abs() < 1e-3, "{fitted:?}");
        let v = truth.verdict(&terrain, &lander, &fitted, centre, yaw);
        assert!((v.tilt_deg - slope_deg).abs() < 1e-3, "{v:?}");
        assert!((v.worst_step_m - lift).abs() < 2e-3, "{v:?} vs {lift}");
        assert!(
            (v.clearance_m - (lander.clearance_m + lift)).abs() < 2e-3,
            "{v:?}"
        );
        let (hazard, rock) =
            truth.hazard_distances_m(&lander, centre, keep_out_reach_m(&lander), &discs.keep_out);
        assert!(hazard.is_infinite() && rock.is_infinite());
    }
}
