//! The rolling DEM: a window of map cells that follows the lander, accumulates LIDAR returns
//! and the newest orthoimage per cell, refines its resolution as the lander descends (the seed
//! paper's zoom-in), and is fused by the paper's MRF solved exactly, warm-started from the
//! previous map.
//!
//! # The window
//!
//! `rows × cols` cells of `cell_size_m`, aligned to a lattice fixed in the map frame: cell
//! (global row `gr`, global column `gc`) spans east `[gc·s, (gc+1)·s)` and north
//! `(−(gr+1)·s, −gr·s]`, so row 0 of the window is its north edge, as [`GridGeometry`]
//! documents. The window's first global row and column place it.
//!
//! Storage is a circular buffer: global cell (gr, gc) lives at storage index
//! `(gr mod rows) · cols + (gc mod cols)` (Euclidean remainder). Moving the window changes its
//! first row and column only; cells that stay keep their storage slot (nothing is copied), and
//! the slots of the cells that leave are cleared for the cells that enter. [`RollingDem::export`]
//! writes the window out row-major in window order.
//!
//! # Following the lander
//!
//! [`RollingDem::follow`] re-centres the window on the lander's cell when the lander is more
//! than `recentre_margin_cells` cells (east or north) from the window centre; the shift is a
//! whole number of cells.
//!
//! # Zoom-in
//!
//! Levels are `max_cell_size_m / 2^k`, `k = 0, 1, ...`, down to `min_cell_size_m`. At altitude
//! `h` the target is `t = h / altitude_per_cell` and the level is the coarsest one no coarser
//! than `t` (clamped to the finest and coarsest levels). Refining happens at once; coarsening
//! back (the lander climbs) only when `t` reaches 1.25 times the coarser level, so altitude
//! noise at a threshold does not rebuild the window back and forth.
//!
//! On a level change the window is rebuilt, centred on the lander, at the new cell size:
//! - refining: each new cell takes the old cell holding its centre: its LIDAR mean becomes
//!   one pseudo-reading (count 1, variance unknown: a coarse mean is a biased estimate of a
//!   finer cell, so it must not keep its old weight), its orthoimage value, and its fused
//!   elevation (the warm start);
//! - coarsening: the old cells' means are binned into the new cells as readings (no outlier
//!   test); orthoimage and fused map are taken, as above, from the old cell holding the new
//!   centre.
//!
//! Outlier counts and the newest frame time carry over.
//!
//! # LIDAR accumulation and outliers
//!
//! Per cell: count, mean and the sum of squared deviations (Welford). Once a cell has at least
//! `outlier_min_count` returns (3 by default), a return farther than
//! `max(outlier_sigma · σ, outlier_floor_m)` from the cell's mean is rejected and counted, `σ`
//! the cell's sample standard deviation. The floor keeps a cell whose first returns agree
//! exactly (σ ≈ 0) from rejecting the ordinary noise of the next ones. Points must already be
//! in the map frame ([`super::registration::lidar_points_map`]).
//!
//! # Camera
//!
//! [`RollingDem::add_image`] orthorectifies an image onto the window
//! ([`super::registration::orthorectify`]) over the best known surface: the last fused map
//! where there is one, else the plane at the mean of the window's LIDAR means (without any
//! reading the image cannot be placed: [`RollingError::NoSurface`]). Each cell the image
//! covers takes its value (the newest image wins); the others keep theirs.
//!
//! # Prior DEM
//!
//! An optional prior (an orbital DEM the caller has read: a geometry and f32 elevations,
//! non-finite = none) is sampled at each window cell's centre (nearest prior cell) and adds a
//! data term of weight `prior_weight` (default 0.01, against `k = 0.9` per LIDAR return: a
//! prior cell counts for about one hundredth of one return) on every cell where it has a value.
//!
//! # Fusion
//!
//! [`RollingDem::fusion_inputs`] copies what a fusion needs (so it can run elsewhere, e.g. on a
//! worker thread); [`FusionInputs::solve`] builds the paper's system
//! ([`MrfSystem::paper_with_prior`]: per-cell means with weight `k · count`) and solves it with
//! [`boxmg::solve`] (black-box multigrid CG) to the configured relative residual (1e-6),
//! from the previous fused map where the window has one and the paper's initialisation
//! elsewhere;
//! [`RollingDem::accept`] stores the result back as the next warm start, by map position, so a
//! window that moved meanwhile keeps what still lies in it. [`RollingDem::fuse`] does all
//! three.
//!
//! The image term needs a value on every cell. Cells with no valid orthoimage take the median
//! of the valid ones: a uniform, lit patch, which couples like an ordinary lit flat region
//! (neither a shadow that cuts the membrane nor a contrast edge). With no valid cell at all,
//! the system has no image (a plain membrane, `w_ij = 1`).
//!
//! Elevations are reported where the window has been seen: a LIDAR return, a valid
//! orthoimage or a prior value. Elsewhere the solve only extrapolates, and the cell is NaN.

use nalgebra::{Isometry3, Point3};

use super::cell_mean::Dem;
use super::fusion::{self, FusionError, MrfSystem, PaperParams, Reading, boxmg};
use super::grid::{GridError, GridGeometry};
use super::registration::{self, RegistrationError, Surface};
use crate::frame::CameraImage;

/// The method name of a fused map.
pub const METHOD: &str = "mrf_paper_exact";

/// Coarsening waits until the target cell size is this much above the coarser level.
const COARSEN_HYSTERESIS: f64 = 1.25;

/// Cell sizes accepted, m (with the coordinate limit, global cell indices stay far from
/// overflow).
const MIN_CELL_SIZE_M: f64 = 1e-3;
const MAX_CELL_SIZE_M: f64 = 1e4;

/// Largest map coordinate accepted for the lander, m (a bad pose must not overflow indices).
const MAX_COORDINATE_M: f64 = 1e8;

/// How the rolling DEM behaves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RollingDemConfig {
    pub rows: usize,
    pub cols: usize,
    /// The coarsest (and first) cell size, m.
    pub max_cell_size_m: f64,
    /// The finest cell size, m; levels are `max_cell_size_m / 2^k` down to this.
    pub min_cell_size_m: f64,
    /// Target cell size = altitude / this.
    pub altitude_per_cell: f64,
    /// The window re-centres when the lander is farther than this from its centre, cells.
    pub recentre_margin_cells: usize,
    /// Returns a cell needs before outliers are rejected.
    pub outlier_min_count: u32,
    /// Rejection threshold in cell standard deviations.
    pub outlier_sigma: f64,
    /// Smallest rejection threshold, m.
    pub outlier_floor_m: f64,
    /// The MRF's parameters.
    pub params: PaperParams,
    /// Data weight of the prior DEM per cell.
    pub prior_weight: f64,
    /// Relative residual the solve stops at.
    pub tolerance: f64,
    /// Most CG iterations of one solve.
    pub max_iterations: usize,
    /// A cell within this many cells (east or north) of a LIDAR reading counts as seen.
    pub lidar_reach_cells: usize,
    /// Threads a solve may use (at least 1; see `boxmg::Options::threads`: they run side by
    /// side inside a `parallel::Pool`). The map does not depend on it.
    pub solver_threads: usize,
}

impl Default for RollingDemConfig {
    fn default() -> Self {
        RollingDemConfig {
            rows: 256,
            cols: 256,
            max_cell_size_m: 2.0,
            min_cell_size_m: 0.25,
            altitude_per_cell: 256.0,
            recentre_margin_cells: 32,
            outlier_min_count: 3,
            outlier_sigma: 3.0,
            outlier_floor_m: 0.5,
            params: PaperParams::default(),
            prior_weight: 0.01,
            tolerance: 1e-6,
            max_iterations: 300,
            lidar_reach_cells: 8,
            solver_threads: 1,
        }
    }
}

/// Why the rolling DEM cannot do what was asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RollingError {
    #[error("rolling DEM config: {field} is {value}: {expected}")]
    Config {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("rolling DEM grid: {0}")]
    Grid(#[from] GridError),
    #[error("no LIDAR readings in the window yet")]
    NoReadings,
    #[error("the window has no ground elevation yet to place an image on (no LIDAR reading)")]
    NoSurface,
    #[error("lander position ({east_m}, {north_m}) m is not usable to place the window")]
    BadPosition { east_m: f64, north_m: f64 },
    #[error("prior DEM has {got} values, its {rows} x {cols} grid needs {expected}")]
    PriorSize {
        got: usize,
        expected: usize,
        rows: usize,
        cols: usize,
    },
    #[error("registration: {0}")]
    Registration(#[from] RegistrationError),
    #[error("fusion: {0}")]
    Fusion(#[from] FusionError),
}

/// What [`RollingDem::follow`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// The window stayed.
    Stayed,
    /// The window moved by whole cells (south and east positive).
    Shifted { rows: i64, cols: i64 },
    /// The cell size changed and the window was rebuilt.
    Rebuilt,
}

/// What [`RollingDem::add_points`] did with a batch of points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PointsAdded {
    pub accepted: usize,
    pub rejected_outliers: usize,
    pub off_window: usize,
    pub non_finite: usize,
}

/// A prior DEM: a grid in the map frame and its elevations (row-major, non-finite = none).
#[derive(Debug, Clone, PartialEq)]
pub struct PriorDem {
    pub geometry: GridGeometry,
    pub elevation_m: Vec<f32>,
}

/// The window written out in window order (row 0 north), one value per cell.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowGrid {
    pub geometry: GridGeometry,
    pub count: Vec<u32>,
    /// LIDAR mean, NaN where no return.
    pub mean_m: Vec<f32>,
    /// Standard error of the LIDAR mean, NaN with fewer than 2 returns.
    pub sigma_m: Vec<f32>,
    /// Newest orthoimage value, 0 where not `image_valid`.
    pub image: Vec<f32>,
    pub image_valid: Vec<bool>,
    /// The last fused elevation stored for the cell, NaN where none.
    pub fused_m: Vec<f32>,
    /// The prior's elevation, NaN where none.
    pub prior_m: Vec<f32>,
}

/// A copy of what one fusion needs, in window order.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionInputs {
    pub geometry: GridGeometry,
    pub count: Vec<u32>,
    pub mean_m: Vec<f64>,
    pub sigma_m: Vec<f32>,
    /// Image per cell (invalid cells already neutral), or None without any valid cell.
    pub image: Option<Vec<f32>>,
    pub prior: Option<(Vec<f64>, f64)>,
    /// Previous fused elevation per cell, NaN where none.
    pub previous_m: Vec<f64>,
    /// Cells seen by LIDAR, camera or prior.
    pub seen: Vec<bool>,
    pub params: PaperParams,
    pub tolerance: f64,
    pub max_iterations: usize,
    /// Threads the solve may use.
    pub threads: usize,
    pub t_ns: u64,
    /// Ignore `previous_m` (a cold start from the paper's initialisation).
    pub cold: bool,
}

/// A fused map of the window.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedDem {
    pub geometry: GridGeometry,
    /// Elevation per cell, NaN where the window has not been seen.
    pub elevation_m: Vec<f32>,
    /// LIDAR returns per cell (a rebuilt cell's pseudo-reading counts 1).
    pub sample_count: Vec<u32>,
    /// Standard error of the LIDAR mean, NaN with fewer than 2 returns.
    pub lidar_sigma_m: Vec<f32>,
    pub iterations: usize,
    pub relative_residual: f64,
    pub converged: bool,
    /// Whether any cell started from the previous fused map.
    pub warm_started: bool,
    /// The newest frame time among the inputs.
    pub t_ns: u64,
    pub method: &'static str,
}

impl FusedDem {
    /// As the service's DEM type (elevation, LIDAR sigma, counts).
    pub fn to_dem(&self) -> Dem {
        Dem {
            geometry: self.geometry,
            elevation_m: self.elevation_m.clone(),
            sigma_m: self.lidar_sigma_m.clone(),
            sample_count: self.sample_count.clone(),
            t_ns: self.t_ns,
            method: self.method,
        }
    }
}

/// Per-cell storage, `rows * cols` each, indexed by storage slot.
#[derive(Debug, Clone)]
struct Cells {
    count: Vec<u32>,
    mean_m: Vec<f64>,
    m2_m2: Vec<f64>,
    image: Vec<f32>,
    image_valid: Vec<bool>,
    fused_m: Vec<f64>,
    prior_m: Vec<f64>,
}

impl Cells {
    fn new(n: usize) -> Cells {
        Cells {
            count: vec![0; n],
            mean_m: vec![0.0; n],
            m2_m2: vec![0.0; n],
            image: vec![0.0; n],
            image_valid: vec![false; n],
            fused_m: vec![f64::NAN; n],
            prior_m: vec![f64::NAN; n],
        }
    }

    fn clear(&mut self, i: usize) {
        if let Some(v) = self.count.get_mut(i) {
            *v = 0;
        }
        for v in [self.mean_m.get_mut(i), self.m2_m2.get_mut(i)]
            .into_iter()
            .flatten()
        {
            *v = 0.0;
        }
        if let Some(v) = self.image.get_mut(i) {
            *v = 0.0;
        }
        if let Some(v) = self.image_valid.get_mut(i) {
            *v = false;
        }
        for v in [self.fused_m.get_mut(i), self.prior_m.get_mut(i)]
            .into_iter()
            .flatten()
        {
            *v = f64::NAN;
        }
    }

    /// Welford update of one reading.
    fn add(&mut self, i: usize, z: f64) {
        if let (Some(c), Some(m), Some(m2)) = (
            self.count.get_mut(i),
            self.mean_m.get_mut(i),
            self.m2_m2.get_mut(i),
        ) {
            *c = c.saturating_add(1);
            let d = z - *m;
            *m += d / f64::from(*c);
            *m2 += d * (z - *m);
        }
    }

    /// Standard error of the mean, NaN with fewer than 2 returns.
    fn sigma(&self, i: usize) -> f32 {
        match (self.count.get(i), self.m2_m2.get(i)) {
            (Some(&c), Some(&m2)) if c >= 2 => {
                let n = f64::from(c);
                ((m2 / (n - 1.0)).max(0.0) / n).sqrt() as f32
            }
            _ => f32::NAN,
        }
    }
}

/// The rolling window. See the module documentation.
#[derive(Debug, Clone)]
pub struct RollingDem {
    config: RollingDemConfig,
    cell_size_m: f64,
    first_row: i64,
    first_col: i64,
    cells: Cells,
    prior: Option<PriorDem>,
    rejected_outliers: u64,
    newest_t_ns: Option<u64>,
}

impl RollingDem {
    /// A window at the coarsest level centred on map point (east, north).
    pub fn new(
        config: RollingDemConfig,
        centre_east_m: f64,
        centre_north_m: f64,
    ) -> Result<RollingDem, RollingError> {
        check_config(&config)?;
        let mut dem = RollingDem {
            config,
            cell_size_m: config.max_cell_size_m,
            first_row: 0,
            first_col: 0,
            cells: Cells::new(config.rows * config.cols),
            prior: None,
            rejected_outliers: 0,
            newest_t_ns: None,
        };
        let (r, c) = dem.first_cell_centred_on(centre_east_m, centre_north_m)?;
        dem.first_row = r;
        dem.first_col = c;
        dem.geometry()?;
        Ok(dem)
    }

    pub fn config(&self) -> &RollingDemConfig {
        &self.config
    }

    pub fn cell_size_m(&self) -> f64 {
        self.cell_size_m
    }

    /// The window's place in the map frame.
    pub fn geometry(&self) -> Result<GridGeometry, RollingError> {
        Ok(GridGeometry::new(
            self.first_col as f64 * self.cell_size_m,
            -(self.first_row as f64) * self.cell_size_m,
            self.cell_size_m,
            self.config.rows,
            self.config.cols,
        )?)
    }

    /// The storage slot of window row 0, column 0: (row offset, column offset) into the
    /// circular buffer.
    pub fn storage_offsets(&self) -> (usize, usize) {
        (
            self.first_row.rem_euclid(self.config.rows as i64) as usize,
            self.first_col.rem_euclid(self.config.cols as i64) as usize,
        )
    }

    /// Returns rejected as outliers so far.
    pub fn rejected_outliers(&self) -> u64 {
        self.rejected_outliers
    }

    /// The newest frame time that changed the window.
    pub fn newest_t_ns(&self) -> Option<u64> {
        self.newest_t_ns
    }

    /// Cells with at least one LIDAR reading.
    pub fn covered_cells(&self) -> usize {
        self.cells.count.iter().filter(|&&c| c > 0).count()
    }

    /// The zoom levels, coarsest first (cell sizes, m).
    pub fn levels(&self) -> Vec<f64> {
        levels(&self.config)
    }

    /// The level for `altitude_m` from the current one (with the coarsening hysteresis).
    pub fn level_for_altitude(&self, altitude_m: f64) -> f64 {
        let levels = self.levels();
        let target = altitude_m / self.config.altitude_per_cell;
        if !target.is_finite() {
            return self.cell_size_m;
        }
        let finest = levels.last().copied().unwrap_or(self.cell_size_m);
        let chosen = levels
            .iter()
            .copied()
            .find(|&s| s <= target * (1.0 + 1e-9))
            .unwrap_or(finest);
        if chosen <= self.cell_size_m * (1.0 + 1e-9) {
            return chosen;
        }
        // Coarsen only to a level the target clears with the hysteresis.
        let with_hysteresis = levels
            .iter()
            .copied()
            .find(|&s| s * COARSEN_HYSTERESIS <= target)
            .unwrap_or(finest);
        with_hysteresis.max(self.cell_size_m)
    }

    /// Follows the lander at map (east, north), altitude above the ground `altitude_m` (None:
    /// unknown, the level stays): rebuilds on a level change, else re-centres when the lander
    /// is beyond the margin.
    pub fn follow(
        &mut self,
        east_m: f64,
        north_m: f64,
        altitude_m: Option<f64>,
    ) -> Result<Motion, RollingError> {
        let (row0, col0) = self.first_cell_centred_on(east_m, north_m)?;
        if let Some(h) = altitude_m.filter(|h| h.is_finite() && *h > 0.0) {
            let level = self.level_for_altitude(h);
            if (level - self.cell_size_m).abs() > 1e-12 * level {
                self.rebuild(level, east_m, north_m)?;
                return Ok(Motion::Rebuilt);
            }
        }
        let margin = self.config.recentre_margin_cells as f64 * self.cell_size_m;
        let geometry = self.geometry()?;
        let centre_e = geometry.origin_east_m + geometry.cols as f64 * self.cell_size_m / 2.0;
        let centre_n = geometry.origin_north_m - geometry.rows as f64 * self.cell_size_m / 2.0;
        if (east_m - centre_e).abs() <= margin && (north_m - centre_n).abs() <= margin {
            return Ok(Motion::Stayed);
        }
        let (dr, dc) = (row0 - self.first_row, col0 - self.first_col);
        if dr == 0 && dc == 0 {
            return Ok(Motion::Stayed);
        }
        self.shift(dr, dc);
        Ok(Motion::Shifted { rows: dr, cols: dc })
    }

    /// Adds map-frame LIDAR points (east, north, up) measured at `t_ns`.
    pub fn add_points(&mut self, t_ns: u64, points_map: &[Point3<f64>]) -> PointsAdded {
        let mut out = PointsAdded::default();
        let Ok(geometry) = self.geometry() else {
            out.off_window = points_map.len();
            return out;
        };
        for p in points_map {
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                out.non_finite += 1;
                continue;
            }
            let Some((row, col)) = geometry.cell_of(p.x, p.y) else {
                out.off_window += 1;
                continue;
            };
            let i = self.slot(row, col);
            let (Some(&n), Some(&mean), Some(&m2)) = (
                self.cells.count.get(i),
                self.cells.mean_m.get(i),
                self.cells.m2_m2.get(i),
            ) else {
                out.off_window += 1;
                continue;
            };
            if n >= self.config.outlier_min_count && n >= 2 {
                let sigma = (m2 / f64::from(n - 1)).max(0.0).sqrt();
                let limit = (self.config.outlier_sigma * sigma).max(self.config.outlier_floor_m);
                if (p.z - mean).abs() > limit {
                    out.rejected_outliers += 1;
                    continue;
                }
            }
            self.cells.add(i, p.z);
            out.accepted += 1;
        }
        self.rejected_outliers += out.rejected_outliers as u64;
        if out.accepted > 0 {
            self.touch(t_ns);
        }
        out
    }

    /// Orthorectifies `image`, taken with the body at `body_pose_map`, onto the window and keeps
    /// each covered cell's value. Returns the number of cells it covered.
    pub fn add_image(
        &mut self,
        t_ns: u64,
        image: &CameraImage,
        body_pose_map: &Isometry3<f64>,
        full_scale_dn: f64,
    ) -> Result<usize, RollingError> {
        let geometry = self.geometry()?;
        let n = geometry.len();
        let mut fused = vec![f32::NAN; n];
        let (mut sum, mut count) = (0.0, 0usize);
        for row in 0..geometry.rows {
            for col in 0..geometry.cols {
                let i = self.slot(row, col);
                if let (Some(out), Some(&f)) = (
                    fused.get_mut(geometry.index(row, col)),
                    self.cells.fused_m.get(i),
                ) {
                    *out = f as f32;
                }
                if let (Some(&c), Some(&m)) = (self.cells.count.get(i), self.cells.mean_m.get(i))
                    && c > 0
                {
                    sum += m;
                    count += 1;
                }
            }
        }
        if count == 0 {
            return Err(RollingError::NoSurface);
        }
        let fallback = sum / count as f64;
        let ortho = registration::orthorectify(
            image,
            body_pose_map,
            &geometry,
            &Surface::Cells {
                elevation_m: &fused,
                fallback_elevation_m: fallback,
            },
            full_scale_dn,
        )?;
        let mut covered = 0;
        for row in 0..geometry.rows {
            for col in 0..geometry.cols {
                let w = geometry.index(row, col);
                let i = self.slot(row, col);
                if let (Some(true), Some(&v)) = (ortho.valid.get(w), ortho.value.get(w))
                    && let (Some(dst), Some(ok)) = (
                        self.cells.image.get_mut(i),
                        self.cells.image_valid.get_mut(i),
                    )
                {
                    *dst = v;
                    *ok = true;
                    covered += 1;
                }
            }
        }
        if covered > 0 {
            self.touch(t_ns);
        }
        Ok(covered)
    }

    /// Sets (or, with None, removes) the prior DEM; it is sampled onto the window at once.
    pub fn set_prior(&mut self, prior: Option<PriorDem>) -> Result<(), RollingError> {
        if let Some(p) = &prior
            && p.elevation_m.len() != p.geometry.len()
        {
            return Err(RollingError::PriorSize {
                got: p.elevation_m.len(),
                expected: p.geometry.len(),
                rows: p.geometry.rows,
                cols: p.geometry.cols,
            });
        }
        self.prior = prior;
        let geometry = self.geometry()?;
        for row in 0..geometry.rows {
            for col in 0..geometry.cols {
                let v = self.prior_at(&geometry, row, col);
                let i = self.slot(row, col);
                if let Some(dst) = self.cells.prior_m.get_mut(i) {
                    *dst = v;
                }
            }
        }
        Ok(())
    }

    /// The window in window order.
    pub fn export(&self) -> Result<WindowGrid, RollingError> {
        let geometry = self.geometry()?;
        let n = geometry.len();
        let mut out = WindowGrid {
            geometry,
            count: Vec::with_capacity(n),
            mean_m: Vec::with_capacity(n),
            sigma_m: Vec::with_capacity(n),
            image: Vec::with_capacity(n),
            image_valid: Vec::with_capacity(n),
            fused_m: Vec::with_capacity(n),
            prior_m: Vec::with_capacity(n),
        };
        let c = &self.cells;
        for run in self.window_runs() {
            let count = part(&c.count, &run);
            out.count.extend_from_slice(count);
            out.mean_m.extend(
                part(&c.mean_m, &run)
                    .iter()
                    .zip(count)
                    .map(|(&m, &k)| if k > 0 { m as f32 } else { f32::NAN }),
            );
            out.sigma_m.extend(run.clone().map(|i| c.sigma(i)));
            out.image.extend_from_slice(part(&c.image, &run));
            out.image_valid
                .extend_from_slice(part(&c.image_valid, &run));
            out.fused_m
                .extend(part(&c.fused_m, &run).iter().map(|&v| v as f32));
            out.prior_m
                .extend(part(&c.prior_m, &run).iter().map(|&v| v as f32));
        }
        Ok(out)
    }

    /// The storage index ranges that hold the window's cells in window order: each window row
    /// is one storage row from the column offset on, wrapped, so two runs a row.
    fn window_runs(&self) -> impl Iterator<Item = std::ops::Range<usize>> {
        let (r0, c0) = self.storage_offsets();
        let (rows, cols) = (self.config.rows, self.config.cols);
        (0..rows).flat_map(move |row| {
            let base = (r0 + row) % rows * cols;
            [base + c0..base + cols, base..base + c0]
        })
    }

    /// A copy of what a fusion of the window needs. [`RollingError::NoReadings`] before the
    /// first LIDAR reading in the window.
    pub fn fusion_inputs(&self) -> Result<FusionInputs, RollingError> {
        self.inputs(false)
    }

    /// [`RollingDem::fusion_inputs`], or before any LIDAR reading the prior DEM's alone
    /// (smoothed by the same energy): for a map whose prior is worth a fused map of its own
    /// (`pinpointd`'s regional map, fused from its orbital DEM before the descent's first
    /// frame). [`RollingError::NoReadings`] with neither readings nor a prior in the window.
    pub fn prior_fusion_inputs(&self) -> Result<FusionInputs, RollingError> {
        self.inputs(true)
    }

    fn inputs(&self, prior_alone: bool) -> Result<FusionInputs, RollingError> {
        let geometry = self.geometry()?;
        let n = geometry.len();
        let c = &self.cells;
        let with_prior = self.prior.is_some();
        // One pass over the storage in window order, the values as `export` gives them (f32)
        // in the forms the solve takes.
        let mut count = Vec::with_capacity(n);
        let mut mean_m = Vec::with_capacity(n);
        let mut sigma_m = Vec::with_capacity(n);
        let mut image = Vec::with_capacity(n);
        let mut image_valid = Vec::with_capacity(n);
        let mut previous_m = Vec::with_capacity(n);
        let mut prior_m = Vec::with_capacity(if with_prior { n } else { 0 });
        let mut has_prior = Vec::with_capacity(n);
        for run in self.window_runs() {
            let k = part(&c.count, &run);
            count.extend_from_slice(k);
            mean_m.extend(
                part(&c.mean_m, &run)
                    .iter()
                    .zip(k)
                    .map(|(&m, &k)| if k > 0 { f64::from(m as f32) } else { 0.0 }),
            );
            sigma_m.extend(run.clone().map(|i| c.sigma(i)));
            image.extend_from_slice(part(&c.image, &run));
            image_valid.extend_from_slice(part(&c.image_valid, &run));
            previous_m.extend(part(&c.fused_m, &run).iter().map(|&v| f64::from(v as f32)));
            let prior = part(&c.prior_m, &run);
            has_prior.extend(prior.iter().map(|&v| (v as f32).is_finite()));
            if with_prior {
                prior_m.extend(prior.iter().map(|&v| f64::from(v as f32)));
            }
        }
        if !(count.iter().any(|&c| c > 0) || prior_alone && has_prior.iter().any(|&p| p)) {
            return Err(RollingError::NoReadings);
        }
        // Cells without an image value take the median of those with one.
        let valid_at = |i: usize, _: f32| image_valid.get(i).copied().unwrap_or(false);
        let image = crate::terrain::fusion::nth_in_total_order(&image, valid_at, |valid| valid / 2)
            .map(|neutral| {
                for (v, &ok) in image.iter_mut().zip(&image_valid) {
                    if !ok {
                        *v = neutral;
                    }
                }
                image
            });
        let near_reading = dilate(
            geometry.rows,
            geometry.cols,
            &count.iter().map(|&c| c > 0).collect::<Vec<_>>(),
            self.config.lidar_reach_cells,
        );
        let seen = near_reading
            .iter()
            .zip(&image_valid)
            .zip(&has_prior)
            .map(|((&near, &valid), &prior)| near || valid || prior)
            .collect();
        Ok(FusionInputs {
            geometry,
            mean_m,
            count,
            sigma_m,
            image,
            prior: with_prior.then_some((prior_m, self.config.prior_weight)),
            previous_m,
            seen,
            params: self.config.params,
            tolerance: self.config.tolerance,
            max_iterations: self.config.max_iterations,
            threads: self.config.solver_threads,
            t_ns: self.newest_t_ns.unwrap_or(0),
            cold: false,
        })
    }

    /// Stores a fused map as the next warm start: each of its cells that still lies in the
    /// window at the same cell size. Returns how many cells were stored.
    pub fn accept(&mut self, fused: &FusedDem) -> usize {
        let g = fused.geometry;
        if (g.cell_size_m - self.cell_size_m).abs() > 1e-12 * self.cell_size_m {
            return 0;
        }
        let Ok(window) = self.geometry() else {
            return 0;
        };
        match self.accept_aligned(fused, &window) {
            Some(stored) => stored,
            None => self.accept_by_coordinates(fused, &window),
        }
    }

    /// [`RollingDem::accept`] cell by cell, through map coordinates.
    fn accept_by_coordinates(&mut self, fused: &FusedDem, window: &GridGeometry) -> usize {
        let g = fused.geometry;
        let mut stored = 0;
        for row in 0..g.rows {
            for col in 0..g.cols {
                let Some(&v) = fused.elevation_m.get(g.index(row, col)) else {
                    continue;
                };
                let (e, n) = g.cell_centre(row, col);
                if let Some((r, c)) = window.cell_of(e, n) {
                    let i = self.slot(r, c);
                    if let Some(dst) = self.cells.fused_m.get_mut(i) {
                        *dst = f64::from(v);
                        stored += 1;
                    }
                }
            }
        }
        stored
    }

    /// [`RollingDem::accept`] when the fused grid is the window's shifted by whole cells (always
    /// so for a map this window exported, however far it moved since): row by row, with no
    /// coordinate arithmetic per cell. None when it is not aligned.
    // Indices: a fused row is `g.cols` long (checked), a window row's slots are `base..base +
    // cols` with `c` wrapped below `cols`.
    #[allow(clippy::indexing_slicing)]
    fn accept_aligned(&mut self, fused: &FusedDem, window: &GridGeometry) -> Option<usize> {
        let g = &fused.geometry;
        let whole = |d_m: f64| {
            let cells = d_m / self.cell_size_m;
            ((cells - cells.round()).abs() < 1e-6).then(|| cells.round() as i64)
        };
        // Fused (row, col) lies at window (row + dr, col + dc).
        let dr = whole(window.origin_north_m - g.origin_north_m)?;
        let dc = whole(g.origin_east_m - window.origin_east_m)?;
        if fused.elevation_m.len() != g.rows * g.cols {
            return None;
        }
        let (rows, cols) = (self.config.rows as i64, self.config.cols as i64);
        // The fused columns that land inside the window.
        let c0 = (-dc).clamp(0, g.cols as i64) as usize;
        let c1 = (cols - dc).clamp(0, g.cols as i64) as usize;
        let mut stored = 0;
        for row in 0..g.rows {
            let wr = row as i64 + dr;
            if !(0..rows).contains(&wr) {
                continue;
            }
            let base = (self.first_row + wr).rem_euclid(rows) as usize * self.config.cols;
            let src = &fused.elevation_m[row * g.cols..(row + 1) * g.cols];
            let mut c = (self.first_col + c0 as i64 + dc).rem_euclid(cols) as usize;
            for &v in &src[c0..c1.max(c0)] {
                self.cells.fused_m[base + c] = f64::from(v);
                c += 1;
                if c == self.config.cols {
                    c = 0;
                }
            }
            stored += c1.saturating_sub(c0);
        }
        Some(stored)
    }

    /// Fuses the window now, warm-started from the previous fused map, and keeps the result as
    /// the next warm start.
    pub fn fuse(&mut self) -> Result<FusedDem, RollingError> {
        let fused = self.fusion_inputs()?.solve()?;
        self.accept(&fused);
        Ok(fused)
    }

    /// [`RollingDem::fuse`] from the paper's initialisation, ignoring the previous map.
    pub fn fuse_cold(&mut self) -> Result<FusedDem, RollingError> {
        let mut inputs = self.fusion_inputs()?;
        inputs.cold = true;
        let fused = inputs.solve()?;
        self.accept(&fused);
        Ok(fused)
    }

    fn touch(&mut self, t_ns: u64) {
        self.newest_t_ns = Some(self.newest_t_ns.map_or(t_ns, |t| t.max(t_ns)));
    }

    /// Storage slot of window cell (row, col).
    fn slot(&self, row: usize, col: usize) -> usize {
        ring(self.first_row, row, self.config.rows) * self.config.cols
            + ring(self.first_col, col, self.config.cols)
    }

    /// The first global (row, col) of a window at the current cell size centred on the cell
    /// holding (east, north).
    fn first_cell_centred_on(&self, east_m: f64, north_m: f64) -> Result<(i64, i64), RollingError> {
        let ok = |v: f64| v.is_finite() && v.abs() <= MAX_COORDINATE_M;
        if !(ok(east_m) && ok(north_m)) {
            return Err(RollingError::BadPosition { east_m, north_m });
        }
        let gc = (east_m / self.cell_size_m).floor() as i64;
        let gr = (-north_m / self.cell_size_m).floor() as i64;
        Ok((
            gr - (self.config.rows / 2) as i64,
            gc - (self.config.cols / 2) as i64,
        ))
    }

    /// Moves the window by (dr, dc) cells, clearing the slots of the cells that enter.
    fn shift(&mut self, dr: i64, dc: i64) {
        let (rows, cols) = (self.config.rows as i64, self.config.cols as i64);
        let (new_row, new_col) = (self.first_row + dr, self.first_col + dc);
        let (old_row, old_col) = (self.first_row, self.first_col);
        self.first_row = new_row;
        self.first_col = new_col;
        let geometry = self.geometry().ok();
        // Window columns that were outside the old window (the same for every row).
        let new_cols: Vec<usize> = (0..cols)
            .filter(|&c| {
                let g = new_col + c;
                g < old_col || g >= old_col + cols
            })
            .map(|c| c as usize)
            .collect();
        let all_cols: Vec<usize> = (0..cols as usize).collect();
        for r in 0..rows {
            let g = new_row + r;
            let row_is_new = g < old_row || g >= old_row + rows;
            let entering = if row_is_new { &all_cols } else { &new_cols };
            for &c in entering {
                let ru = r as usize;
                let i = self.slot(ru, c);
                self.cells.clear(i);
                if let Some(g) = &geometry {
                    let v = self.prior_at(g, ru, c);
                    if let Some(dst) = self.cells.prior_m.get_mut(i) {
                        *dst = v;
                    }
                }
            }
        }
    }

    /// Rebuilds the window at `cell_size_m`, centred on (east, north). Every mapping between
    /// the grids is separable (a column's easting alone fixes its column on the old window and
    /// on the prior, a row's northing its rows), so the mappings are tabled once per row and
    /// per column instead of being computed for every cell, and the old cells are moved out
    /// rather than the whole map cloned. At 512² (one process, the VM in a slow phase, medians
    /// of 10 alternated) 23.3 → 10.8 ms, on the terrain thread at each zoom and at the first
    /// LIDAR frame. The same cells bit for bit (tested against the cell-by-cell rebuild). On
    /// an error the window is left as it was.
    fn rebuild(&mut self, cell_size_m: f64, east_m: f64, north_m: f64) -> Result<(), RollingError> {
        let old = (self.cell_size_m, self.first_row, self.first_col);
        let old_geometry = self.geometry()?;
        self.cell_size_m = cell_size_m;
        let placed = self
            .first_cell_centred_on(east_m, north_m)
            .and_then(|(r0, c0)| {
                self.first_row = r0;
                self.first_col = c0;
                self.geometry()
            });
        let geometry = match placed {
            Ok(g) => g,
            Err(e) => {
                (self.cell_size_m, self.first_row, self.first_col) = old;
                return Err(e);
            }
        };
        let (old_cell_m, old_first_row, old_first_col) = old;
        let refining = cell_size_m < old_cell_m;
        let old_cells = std::mem::replace(
            &mut self.cells,
            Cells::new(self.config.rows * self.config.cols),
        );
        let (rows, cols) = (self.config.rows, self.config.cols);
        let east: Vec<f64> = (0..geometry.cols)
            .map(|c| geometry.cell_centre(0, c).0)
            .collect();
        let north: Vec<f64> = (0..geometry.rows)
            .map(|r| geometry.cell_centre(r, 0).1)
            .collect();
        // Per column (row) of the new window: the old window's slot column (row) under it,
        // and the prior's column (row).
        let old_col: Vec<Option<usize>> = east
            .iter()
            .map(|&e| old_geometry.col_of(e).map(|c| ring(old_first_col, c, cols)))
            .collect();
        let old_row: Vec<Option<usize>> = north
            .iter()
            .map(|&n| old_geometry.row_of(n).map(|r| ring(old_first_row, r, rows)))
            .collect();
        let prior = self.prior.as_ref();
        let prior_col: Vec<Option<usize>> = east
            .iter()
            .map(|&e| prior.and_then(|p| p.geometry.col_of(e)))
            .collect();
        let prior_row: Vec<Option<usize>> = north
            .iter()
            .map(|&n| prior.and_then(|p| p.geometry.row_of(n)))
            .collect();
        for (row, (&o_row, &p_row)) in old_row.iter().zip(&prior_row).enumerate() {
            let slot_base = ring(self.first_row, row, rows) * cols;
            for (col, (&o_col, &p_col)) in old_col.iter().zip(&prior_col).enumerate() {
                let i = slot_base + ring(self.first_col, col, cols);
                let prior_m = match (prior, p_row, p_col) {
                    (Some(p), Some(pr), Some(pc)) => p
                        .elevation_m
                        .get(p.geometry.index(pr, pc))
                        .map_or(f64::NAN, |&v| f64::from(v)),
                    _ => f64::NAN,
                };
                if let Some(dst) = self.cells.prior_m.get_mut(i) {
                    *dst = prior_m;
                }
                let (Some(o_row), Some(o_col)) = (o_row, o_col) else {
                    continue;
                };
                let j = o_row * cols + o_col;
                let c = &old_cells;
                if refining
                    && let (Some(&count), Some(&mean)) = (c.count.get(j), c.mean_m.get(j))
                    && count > 0
                {
                    self.cells.add(i, mean);
                }
                if let (Some(&v), Some(&ok), Some(&f)) =
                    (c.image.get(j), c.image_valid.get(j), c.fused_m.get(j))
                    && let (Some(dv), Some(dok), Some(df)) = (
                        self.cells.image.get_mut(i),
                        self.cells.image_valid.get_mut(i),
                        self.cells.fused_m.get_mut(i),
                    )
                {
                    *dv = v;
                    *dok = ok;
                    *df = f;
                }
            }
        }
        if !refining {
            // Each old cell's mean goes to the new cell under its centre.
            let new_col: Vec<Option<usize>> = (0..old_geometry.cols)
                .map(|c| {
                    geometry
                        .col_of(old_geometry.cell_centre(0, c).0)
                        .map(|nc| ring(self.first_col, nc, cols))
                })
                .collect();
            for r in 0..old_geometry.rows {
                let Some(new_row) = geometry.row_of(old_geometry.cell_centre(r, 0).1) else {
                    continue;
                };
                let new_base = ring(self.first_row, new_row, rows) * cols;
                let old_base = ring(old_first_row, r, rows) * cols;
                for (c, &n_col) in new_col.iter().enumerate() {
                    let j = old_base + ring(old_first_col, c, cols);
                    let (Some(&count), Some(&mean), Some(n_col)) =
                        (old_cells.count.get(j), old_cells.mean_m.get(j), n_col)
                    else {
                        continue;
                    };
                    if count > 0 {
                        self.cells.add(new_base + n_col, mean);
                    }
                }
            }
        }
        Ok(())
    }

    /// The prior's value at window cell (row, col), NaN where none.
    fn prior_at(&self, geometry: &GridGeometry, row: usize, col: usize) -> f64 {
        let Some(p) = &self.prior else {
            return f64::NAN;
        };
        let (e, n) = geometry.cell_centre(row, col);
        p.geometry
            .cell_of(e, n)
            .and_then(|(r, c)| p.elevation_m.get(p.geometry.index(r, c)))
            .map_or(f64::NAN, |&v| f64::from(v))
    }
}

impl FusionInputs {
    /// Builds the paper's system and solves it (see the module documentation). The inputs are
    /// consumed: the warm start, the counts and the sigmas move into the result rather than
    /// being copied (about 4 MB a fusion at 512²).
    pub fn solve(mut self) -> Result<FusedDem, RollingError> {
        let g = self.geometry;
        let counts: Vec<f64> = self.count.iter().map(|&c| f64::from(c)).collect();
        let system = MrfSystem::paper_with_prior(
            g.rows,
            g.cols,
            &counts,
            &self.mean_m,
            self.image.as_deref(),
            &self.params,
            self.prior.as_ref().map(|(v, w)| (v.as_slice(), *w)),
            self.threads,
        )
        .map_err(|e| match e {
            FusionError::NoReadings => RollingError::NoReadings,
            other => RollingError::Fusion(other),
        })?;
        let readings: Vec<Reading> = self
            .count
            .iter()
            .zip(&self.mean_m)
            .enumerate()
            .filter(|(_, (c, _))| **c > 0)
            .map(|(i, (_, &m))| Reading {
                row: i / g.cols,
                col: i % g.cols,
                elevation_m: m,
            })
            .collect();
        if readings.is_empty() && self.prior.is_none() {
            return Err(RollingError::NoReadings);
        }
        // The previous map where it has a value, the paper's initialisation elsewhere (made
        // only when some cell needs it).
        let previous_everywhere = !self.cold
            && self.previous_m.len() == g.rows * g.cols
            && self.previous_m.iter().all(|p| p.is_finite());
        // Where the window only moved (a few rows or columns new to it), its new cells start
        // from the nearest previous value: the paper's initialisation of the whole grid for
        // them was 4-5 ms of each such fusion, and it is only a starting point.
        let moved = (!self.cold && !previous_everywhere)
            .then(|| fill_from_nearest(g.rows, g.cols, &self.previous_m))
            .flatten();
        let warm_from_moved = moved.is_some();
        let mut initial = match moved {
            _ if previous_everywhere => std::mem::take(&mut self.previous_m),
            Some(filled) => filled,
            // No reading yet (`prior_fusion_inputs`): the prior, its holes from the nearest.
            None if readings.is_empty() => self
                .prior
                .as_ref()
                .and_then(|(prior_m, _)| fill_from_nearest(g.rows, g.cols, prior_m))
                .ok_or(RollingError::NoReadings)?,
            None => fusion::init::paper_init(g.rows, g.cols, &readings)?,
        };
        let mut warm = previous_everywhere || warm_from_moved;
        if !self.cold && !previous_everywhere && !warm_from_moved {
            for (x, &p) in initial.iter_mut().zip(&self.previous_m) {
                if p.is_finite() {
                    *x = p;
                    warm = true;
                }
            }
        }
        let options = boxmg::Options {
            threads: self.threads,
            // A warm start's residual is mostly the new readings: see the option.
            warm_full_multigrid: true,
            ..boxmg::Options::default()
        };
        let mut mg = boxmg::Multigrid::with_options(&system, options);
        let solution = boxmg::solve_with(
            &mut mg,
            &system,
            Some(&initial),
            self.tolerance,
            self.max_iterations,
        )?;
        let elevation_m = solution
            .elevation_m
            .iter()
            .zip(&self.seen)
            .map(|(&y, &seen)| {
                if seen && y.is_finite() {
                    y as f32
                } else {
                    f32::NAN
                }
            })
            .collect();
        Ok(FusedDem {
            geometry: g,
            elevation_m,
            sample_count: std::mem::take(&mut self.count),
            lidar_sigma_m: std::mem::take(&mut self.sigma_m),
            iterations: solution.iterations,
            relative_residual: solution.relative_residual,
            converged: solution.converged,
            warm_started: warm,
            t_ns: self.t_ns,
            method: METHOD,
        })
    }
}

/// Cells within `reach` cells (Chebyshev distance) of a marked cell: a box dilation, rows then
/// columns, by running counts.
fn dilate(rows: usize, cols: usize, marked: &[bool], reach: usize) -> Vec<bool> {
    let n = rows * cols;
    if marked.len() != n || cols == 0 {
        return vec![false; marked.len()];
    }
    // Along the rows: a running count of the marked cells in [k - reach, k + reach].
    let mut along_rows = vec![false; n];
    for (src, dst) in marked
        .chunks_exact(cols)
        .zip(along_rows.chunks_exact_mut(cols))
    {
        let mut inside: usize = src.iter().take(reach).map(|&m| usize::from(m)).sum();
        for (k, out) in dst.iter_mut().enumerate() {
            inside += src.get(k + reach).map_or(0, |&m| usize::from(m));
            if k > reach {
                inside -= src.get(k - reach - 1).map_or(0, |&m| usize::from(m));
            }
            *out = inside > 0;
        }
    }
    // Along the columns, row-major: a running count per column over [r - reach, r + reach].
    let row_of = |r: usize| along_rows.get(r * cols..(r + 1) * cols).unwrap_or(&[]);
    let mut inside = vec![0u32; cols];
    let add = |r: usize, sign: i64, inside: &mut [u32]| {
        for (count, &m) in inside.iter_mut().zip(row_of(r)) {
            *count = (i64::from(*count) + sign * i64::from(m)) as u32;
        }
    };
    for r in 0..reach.min(rows) {
        add(r, 1, &mut inside);
    }
    let mut out = vec![false; n];
    for (r, dst) in out.chunks_exact_mut(cols).enumerate() {
        if r + reach < rows {
            add(r + reach, 1, &mut inside);
        }
        if r > reach {
            add(r - reach - 1, -1, &mut inside);
        }
        for (o, &count) in dst.iter_mut().zip(&inside) {
            *o = count > 0;
        }
    }
    out
}

/// `previous` (rows x cols) with each missing (non-finite) cell set to the nearest value in its
/// row, and each row with none to the nearest row's filled values; None when most cells are
/// missing (a zoom or a jump: the paper's initialisation is the better start then).
fn fill_from_nearest(rows: usize, cols: usize, previous: &[f64]) -> Option<Vec<f64>> {
    if cols == 0 || previous.len() != rows * cols {
        return None;
    }
    let missing = previous.iter().filter(|v| !v.is_finite()).count();
    if missing * 2 > previous.len() {
        return None;
    }
    let mut out = previous.to_vec();
    let mut filled_rows = vec![false; rows];
    let mut left: Vec<Option<(usize, f64)>> = Vec::with_capacity(cols);
    for (row, done) in out.chunks_exact_mut(cols).zip(&mut filled_rows) {
        // Distance to the nearest finite value on the left, then fill from whichever side is
        // nearer.
        left.clear();
        let mut last = None;
        for (c, &v) in row.iter().enumerate() {
            if v.is_finite() {
                last = Some((c, v));
            }
            left.push(last);
        }
        if last.is_none() {
            continue;
        }
        *done = true;
        let mut right: Option<(usize, f64)> = None;
        for c in (0..cols).rev() {
            let v = row.get(c).copied().unwrap_or(f64::NAN);
            if v.is_finite() {
                right = Some((c, v));
                continue;
            }
            let from_left = left.get(c).copied().flatten();
            let pick = match (from_left, right) {
                (Some((lc, lv)), Some((rc, rv))) => Some(if c - lc <= rc - c { lv } else { rv }),
                (Some((_, v)), None) | (None, Some((_, v))) => Some(v),
                (None, None) => None,
            };
            if let (Some(v), Some(slot)) = (pick, row.get_mut(c)) {
                *slot = v;
            }
        }
    }
    // Rows with no value at all: the nearest filled row (there is one: at most half of the
    // cells is missing).
    let sources: Vec<usize> = (0..rows)
        .filter(|&r| filled_rows.get(r) == Some(&true))
        .collect();
    for r in (0..rows).filter(|&r| filled_rows.get(r) == Some(&false)) {
        let nearest = sources.iter().copied().min_by_key(|&s| s.abs_diff(r))?;
        out.copy_within(nearest * cols..(nearest + 1) * cols, r * cols);
    }
    Some(out)
}

/// The storage cells of `run` (empty when out of range, which the callers' runs never are).
/// Where the window's row (column) `k` is stored along an axis of `n` slots whose first is the
/// global row (column) `first`: the storage is a ring, so a shift moves no cells.
fn ring(first: i64, k: usize, n: usize) -> usize {
    (first + k as i64).rem_euclid(n as i64) as usize
}

fn part<'a, T>(values: &'a [T], run: &std::ops::Range<usize>) -> &'a [T] {
    values.get(run.clone()).unwrap_or(&[])
}

/// The zoom levels of a config, coarsest first.
fn levels(config: &RollingDemConfig) -> Vec<f64> {
    let mut out = vec![config.max_cell_size_m];
    let mut s = config.max_cell_size_m;
    while s / 2.0 >= config.min_cell_size_m * (1.0 - 1e-9) && out.len() < 32 {
        s /= 2.0;
        out.push(s);
    }
    out
}

fn check_config(c: &RollingDemConfig) -> Result<(), RollingError> {
    let positive = "must be finite and > 0";
    for (field, value) in [
        ("max_cell_size_m", c.max_cell_size_m),
        ("min_cell_size_m", c.min_cell_size_m),
        ("altitude_per_cell", c.altitude_per_cell),
        ("outlier_sigma", c.outlier_sigma),
        ("outlier_floor_m", c.outlier_floor_m),
        ("prior_weight", c.prior_weight),
        ("tolerance", c.tolerance),
    ] {
        if !(value.is_finite() && value > 0.0) {
            return Err(RollingError::Config {
                field,
                value,
                expected: positive,
            });
        }
    }
    if !(MIN_CELL_SIZE_M..=MAX_CELL_SIZE_M).contains(&c.min_cell_size_m)
        || !(MIN_CELL_SIZE_M..=MAX_CELL_SIZE_M).contains(&c.max_cell_size_m)
    {
        return Err(RollingError::Config {
            field: "cell size",
            value: c.min_cell_size_m.min(c.max_cell_size_m),
            expected: "cell sizes must lie in [0.001, 10000] m",
        });
    }
    if c.min_cell_size_m > c.max_cell_size_m {
        return Err(RollingError::Config {
            field: "min_cell_size_m",
            value: c.min_cell_size_m,
            expected: "must be at most max_cell_size_m",
        });
    }
    if c.rows < 2 || c.cols < 2 {
        return Err(RollingError::Config {
            field: "rows/cols",
            value: c.rows.min(c.cols) as f64,
            expected: "the window needs at least 2 x 2 cells",
        });
    }
    if c.max_iterations == 0 {
        return Err(RollingError::Config {
            field: "max_iterations",
            value: 0.0,
            expected: "must be at least 1",
        });
    }
    // The MRF's own checks (weights, contrast, floor).
    let probe = [1.0, 0.0, 0.0, 0.0];
    MrfSystem::paper_with_prior(2, 2, &probe, &[0.0; 4], None, &c.params, None, 1)?;
    GridGeometry::new(0.0, 0.0, c.min_cell_size_m, c.rows, c.cols)?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use crate::frame::{CameraIntrinsics, Pixels};
    use nalgebra::{Translation3, UnitQuaternion, UnitVector3, Vector3};

    fn config(side: usize, cell_m: f64) -> RollingDemConfig {
        RollingDemConfig {
            rows: side,
            cols: side,
            max_cell_size_m: cell_m,
            min_cell_size_m: cell_m,
            recentre_margin_cells: 2,
            ..RollingDemConfig::default()
        }
    }

    fn dem(c: RollingDemConfig) -> RollingDem {
        RollingDem::new(c, 0.0, 0.0).unwrap_or_else(|e| panic!("{e}"))
    }

    /// One point at the centre of every `step`-th cell of the window (rows and columns), with
    /// elevation `f(east, north)`.
    fn sample(d: &RollingDem, step: usize, f: impl Fn(f64, f64) -> f64) -> Vec<Point3<f64>> {
        let g = d.geometry().unwrap_or_else(|e| panic!("{e}"));
        let mut out = Vec::new();
        for r in (0..g.rows).step_by(step) {
            for c in (0..g.cols).step_by(step) {
                let (e, n) = g.cell_centre(r, c);
                out.push(Point3::new(e, n, f(e, n)));
            }
        }
        out
    }

    /// The exported LIDAR mean at map (east, north), or None off the window or with no return.
    fn mean_at(d: &RollingDem, e: f64, n: f64) -> Option<f32> {
        let w = d.export().unwrap_or_else(|e| panic!("{e}"));
        let (r, c) = w.geometry.cell_of(e, n)?;
        let i = w.geometry.index(r, c);
        (w.count[i] > 0).then_some(w.mean_m[i])
    }

    #[test]
    fn a_moved_window_starts_its_new_cells_from_the_nearest_previous_values() {
        let nan = f64::NAN;
        // 4 x 5: the east column and the south row are new.
        #[rustfmt::skip]
        let previous = [
            1.0, 2.0, 3.0, 4.0, nan,
            5.0, nan, 7.0, 8.0, nan,
            9.0, 10.0, 11.0, 12.0, nan,
            nan, nan, nan, nan, nan,
        ];
        let filled = fill_from_nearest(4, 5, &previous).unwrap_or_else(|| panic!());
        #[rustfmt::skip]
        let want = [
            1.0, 2.0, 3.0, 4.0, 4.0,
            5.0, 5.0, 7.0, 8.0, 8.0,
            9.0, 10.0, 11.0, 12.0, 12.0,
            9.0, 10.0, 11.0, 12.0, 12.0,
        ];
        assert_eq!(filled, want);
        // Mostly missing (a zoom): no fill, the paper's initialisation instead.
        let mut sparse = vec![nan; 20];
        sparse[3] = 1.0;
        assert_eq!(fill_from_nearest(4, 5, &sparse), None);
    }

    #[test]
    fn dilation_marks_every_cell_within_reach_of_a_mark() {
        let (rows, cols) = (23, 31);
        let mut state = 12345u64;
        let marked: Vec<bool> = (0..rows * cols)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 33).is_multiple_of(29)
            })
            .collect();
        for reach in [0, 1, 3, 40] {
            let got = dilate(rows, cols, &marked, reach);
            for r in 0..rows {
                for c in 0..cols {
                    // A square of side 2 reach + 1 (the two passes).
                    let want = (r.saturating_sub(reach)..=(r + reach).min(rows - 1)).any(|rr| {
                        (c.saturating_sub(reach)..=(c + reach).min(cols - 1))
                            .any(|cc| marked[rr * cols + cc])
                    });
                    assert_eq!(got[r * cols + c], want, "reach {reach} at ({r}, {c})");
                }
            }
        }
    }

    #[test]
    fn the_export_follows_the_circular_buffer() {
        let mut d = dem(config(16, 1.0));
        let points = sample(&d, 1, |e, n| 3.0 * e + 0.5 * n);
        d.add_points(1, &points);
        d.follow(5.2, -3.4, None).unwrap_or_else(|e| panic!("{e}"));
        let w = d.export().unwrap_or_else(|e| panic!("{e}"));
        for row in 0..16 {
            for col in 0..16 {
                let i = d.slot(row, col);
                let j = w.geometry.index(row, col);
                assert_eq!(w.count[j], d.cells.count[i]);
                let (e, n) = w.geometry.cell_centre(row, col);
                if w.count[j] > 0 {
                    assert!((f64::from(w.mean_m[j]) - (3.0 * e + 0.5 * n)).abs() < 1e-3);
                } else {
                    assert!(w.mean_m[j].is_nan());
                }
            }
        }
    }

    #[test]
    fn a_fused_map_is_accepted_row_by_row_as_it_would_be_cell_by_cell() {
        let mut d = dem(config(16, 1.0));
        let points = sample(&d, 3, |e, n| 0.2 * e - 0.1 * n + 5.0);
        d.add_points(1, &points);
        let fused = d.fusion_inputs().and_then(|i| i.solve());
        let mut fused = fused.unwrap_or_else(|e| panic!("{e}"));
        // Distinct values per cell, so a misplaced one shows.
        for (i, v) in fused.elevation_m.iter_mut().enumerate() {
            *v = i as f32;
        }
        // Move by a whole window's fraction both ways (the circular buffer wraps), and far
        // enough that part of the fused map leaves the window.
        for (east_m, north_m) in [(0.0, 0.0), (5.2, -3.4), (-9.7, 6.1), (30.0, 30.0)] {
            d.follow(east_m, north_m, None)
                .unwrap_or_else(|e| panic!("{e}"));
            let window = d.geometry().unwrap_or_else(|e| panic!("{e}"));
            let mut slow = d.clone();
            let mut fast = d.clone();
            let by_cells = slow.accept_by_coordinates(&fused, &window);
            let by_rows = fast.accept_aligned(&fused, &window);
            assert_eq!(by_rows, Some(by_cells), "at ({east_m}, {north_m})");
            let same = |a: &[f64], b: &[f64]| {
                a.iter()
                    .zip(b)
                    .all(|(x, y)| x == y || (x.is_nan() && y.is_nan()))
            };
            assert!(same(&slow.cells.fused_m, &fast.cells.fused_m));
        }
        // A grid off by half a cell is not aligned, and takes the coordinate path.
        let mut shifted = fused.clone();
        shifted.geometry.origin_east_m += 0.5;
        let window = d.geometry().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(d.accept_aligned(&shifted, &window), None);
    }

    #[test]
    fn a_shift_keeps_cells_at_their_map_positions_and_clears_the_new_ones() {
        let mut d = dem(config(16, 1.0));
        let f = |e: f64, n: f64| 3.0 * e + 0.5 * n;
        let points = sample(&d, 1, f);
        assert_eq!(d.add_points(1, &points).accepted, 256);
        let before = d.geometry().unwrap_or_else(|e| panic!("{e}"));
        let offsets_before = d.storage_offsets();
        // The storage slot of a map cell that stays in the window.
        let (se, sn) = (4.5, -2.5);
        let (r, c) = before.cell_of(se, sn).unwrap_or_else(|| panic!());
        let slot_before = d.slot(r, c);

        // Within the margin: nothing moves.
        assert_eq!(d.follow(1.0, -1.0, None), Ok(Motion::Stayed));
        // 5 cells east and 3 cells south of the centre: the window re-centres.
        let motion = d.follow(5.2, -3.4, None).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(motion, Motion::Shifted { rows: 3, cols: 5 });
        let after = d.geometry().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(after.origin_east_m, before.origin_east_m + 5.0);
        assert_eq!(after.origin_north_m, before.origin_north_m - 3.0);
        // Only the offsets into the circular buffer changed: the kept cell has the same slot.
        let (r2, c2) = after.cell_of(se, sn).unwrap_or_else(|| panic!());
        assert_eq!((r2, c2), (r - 3, c - 5));
        assert_eq!(d.slot(r2, c2), slot_before);
        assert_eq!(
            d.storage_offsets(),
            ((offsets_before.0 + 3) % 16, (offsets_before.1 + 5) % 16)
        );
        // Every cell still in the window holds its value at its map position; the new ones
        // (5 columns east, 3 rows south) are empty.
        let mut kept = 0;
        let mut new = 0;
        for row in 0..after.rows {
            for col in 0..after.cols {
                let (e, n) = after.cell_centre(row, col);
                match before.cell_of(e, n) {
                    Some(_) => {
                        assert_eq!(mean_at(&d, e, n), Some(f(e, n) as f32), "({e}, {n})");
                        kept += 1;
                    }
                    None => {
                        assert_eq!(mean_at(&d, e, n), None, "({e}, {n}) must be cleared");
                        new += 1;
                    }
                }
            }
        }
        assert_eq!((kept, new), (13 * 11, 256 - 13 * 11));
        // A shift farther than the window clears everything.
        assert!(matches!(
            d.follow(500.0, 0.0, None),
            Ok(Motion::Shifted { .. })
        ));
        assert_eq!(d.covered_cells(), 0);
        // A bad position is an error, the window stays.
        assert!(d.follow(f64::NAN, 0.0, None).is_err());
    }

    #[test]
    fn outliers_are_rejected_once_a_cell_has_three_returns() {
        let mut d = dem(config(4, 1.0));
        let at = |z: f64| Point3::new(0.5, 0.5, z);
        // The first returns are all taken, however far apart.
        let first = d.add_points(1, &[at(10.0), at(10.2), at(9.8)]);
        assert_eq!(first.accepted, 3);
        // Mean 10, sigma 0.2: the threshold is max(3 * 0.2, 0.5) = 0.6 m (15 is out, 10.5 in);
        // then mean 10.125, sigma 0.30: 9.0 is out.
        let next = d.add_points(2, &[at(15.0), at(10.5), at(9.0), at(f64::NAN), at(10.0)]);
        assert_eq!(
            next,
            PointsAdded {
                accepted: 2,
                rejected_outliers: 2,
                off_window: 0,
                non_finite: 1
            }
        );
        assert_eq!(d.rejected_outliers(), 2);
        let w = d.export().unwrap_or_else(|e| panic!("{e}"));
        let (r, c) = w.geometry.cell_of(0.5, 0.5).unwrap_or_else(|| panic!());
        let i = w.geometry.index(r, c);
        assert_eq!(w.count[i], 5);
        assert!((w.mean_m[i] - 10.1).abs() < 1e-5, "{}", w.mean_m[i]);
        // Welford's variance matches the two-pass one.
        let zs = [10.0, 10.2, 9.8, 10.5, 10.0_f64];
        let m = zs.iter().sum::<f64>() / 5.0;
        let var = zs.iter().map(|z| (z - m).powi(2)).sum::<f64>() / 4.0;
        assert!((f64::from(w.sigma_m[i]) - (var / 5.0).sqrt()).abs() < 1e-6);
        // Off the window.
        assert_eq!(
            d.add_points(3, &[Point3::new(50.0, 0.0, 1.0)]).off_window,
            1
        );
    }

    #[test]
    fn zoom_levels_follow_the_altitude_with_hysteresis_on_the_way_up() {
        let c = RollingDemConfig {
            rows: 32,
            cols: 32,
            ..RollingDemConfig::default()
        };
        let mut d = dem(c);
        assert_eq!(d.levels(), vec![2.0, 1.0, 0.5, 0.25]);
        // Cell = altitude / 256, the coarsest level no coarser than that.
        for (h, cell) in [(900.0, 2.0), (600.0, 2.0), (400.0, 1.0), (200.0, 0.5)] {
            assert_eq!(d.level_for_altitude(h), cell, "{h} m");
        }
        for h in [100.0, 30.0, 1.0] {
            assert_eq!(d.level_for_altitude(h), 0.25, "{h} m");
        }
        // From the finest level: 130 m (target 0.51 m) does not coarsen, 170 m (0.66) does.
        assert_eq!(d.follow(0.0, 0.0, Some(60.0)), Ok(Motion::Rebuilt));
        assert_eq!(d.cell_size_m(), 0.25);
        assert_eq!(d.level_for_altitude(130.0), 0.25);
        assert_eq!(d.level_for_altitude(170.0), 0.5);
        assert_eq!(d.follow(0.0, 0.0, Some(60.0)), Ok(Motion::Stayed));
    }

    #[test]
    fn a_level_change_rebuilds_the_window_and_keeps_means_and_the_fused_map() {
        let c = RollingDemConfig {
            rows: 32,
            cols: 32,
            ..RollingDemConfig::default()
        };
        let mut d = dem(c);
        let plane = |e: f64, n: f64| 20.0 + 0.1 * e - 0.2 * n;
        let points = sample(&d, 2, plane);
        d.add_points(7, &points);
        let coarse = d.fuse().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(coarse.geometry.cell_size_m, 2.0);
        // 400 m: 1 m cells, a window of 32 m centred on the lander.
        assert_eq!(d.follow(3.0, 1.0, Some(400.0)), Ok(Motion::Rebuilt));
        let w = d.export().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(w.geometry.cell_size_m, 1.0);
        let old = coarse.geometry;
        for row in 0..w.geometry.rows {
            for col in 0..w.geometry.cols {
                let i = w.geometry.index(row, col);
                let (e, n) = w.geometry.cell_centre(row, col);
                let (or, oc) = old
                    .cell_of(e, n)
                    .unwrap_or_else(|| panic!("inside the old"));
                let j = old.index(or, oc);
                // The fused map, resampled, is the warm start.
                assert_eq!(w.fused_m[i], coarse.elevation_m[j]);
                // Each old mean is one pseudo-reading in every new cell it covered.
                if coarse.sample_count[j] > 0 {
                    assert_eq!(w.count[i], 1);
                    let (oe, on) = old.cell_centre(or, oc);
                    assert!((f64::from(w.mean_m[i]) - plane(oe, on)).abs() < 1e-4);
                } else {
                    assert_eq!(w.count[i], 0);
                }
            }
        }
        // The rebuilt window fuses, warm.
        let fine = d.fuse().unwrap_or_else(|e| panic!("{e}"));
        assert!(fine.warm_started && fine.converged);
        assert_eq!(fine.t_ns, 7);
    }

    /// The rebuild cell by cell, as it was first written: every cell's old cell and prior
    /// cell found from its centre, the means moved in the same order.
    fn rebuild_cell_by_cell(
        old: &RollingDem,
        cell_size_m: f64,
        east_m: f64,
        north_m: f64,
    ) -> RollingDem {
        let mut d = old.clone();
        let old_geometry = old.geometry().unwrap_or_else(|e| panic!("{e}"));
        d.cell_size_m = cell_size_m;
        let (r0, c0) = d
            .first_cell_centred_on(east_m, north_m)
            .unwrap_or_else(|e| panic!("{e}"));
        (d.first_row, d.first_col) = (r0, c0);
        d.cells = Cells::new(d.config.rows * d.config.cols);
        let g = d.geometry().unwrap_or_else(|e| panic!("{e}"));
        let refining = cell_size_m < old.cell_size_m;
        for row in 0..g.rows {
            for col in 0..g.cols {
                let i = d.slot(row, col);
                d.cells.prior_m[i] = d.prior_at(&g, row, col);
                let (e, n) = g.cell_centre(row, col);
                let Some((or, oc)) = old_geometry.cell_of(e, n) else {
                    continue;
                };
                let j = old.slot(or, oc);
                if refining && old.cells.count[j] > 0 {
                    d.cells.add(i, old.cells.mean_m[j]);
                }
                d.cells.image[i] = old.cells.image[j];
                d.cells.image_valid[i] = old.cells.image_valid[j];
                d.cells.fused_m[i] = old.cells.fused_m[j];
            }
        }
        if !refining {
            for row in 0..old_geometry.rows {
                for col in 0..old_geometry.cols {
                    let j = old.slot(row, col);
                    if old.cells.count[j] == 0 {
                        continue;
                    }
                    let (e, n) = old_geometry.cell_centre(row, col);
                    if let Some((r, c)) = g.cell_of(e, n) {
                        let i = d.slot(r, c);
                        d.cells.add(i, old.cells.mean_m[j]);
                    }
                }
            }
        }
        d
    }

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    #[test]
    fn a_rebuild_gives_what_the_cell_by_cell_rebuild_gives_bit_for_bit() {
        let c = RollingDemConfig {
            rows: 40,
            cols: 48,
            max_cell_size_m: 2.0,
            min_cell_size_m: 0.25,
            recentre_margin_cells: 2,
            ..RollingDemConfig::default()
        };
        let mut d = dem(c);
        // A prior over part of the window only, so that some cells have none.
        let pg = GridGeometry::centred(-10.0, 6.0, 3.0, 17, 23).unwrap_or_else(|e| panic!("{e}"));
        let prior: Vec<f32> = noise(pg.len(), 9).iter().map(|v| 30.0 + 4.0 * v).collect();
        d.set_prior(Some(PriorDem {
            geometry: pg,
            elevation_m: prior,
        }))
        .unwrap_or_else(|e| panic!("{e}"));
        let surface = |e: f64, n: f64| 25.0 + 0.3 * (e * 0.2).sin() - 0.1 * n;
        d.add_points(1, &sample(&d, 3, surface));
        // Shifted, so that the ring's slots no longer start at 0, then more readings.
        assert!(matches!(
            d.follow(17.0, -9.0, None),
            Ok(Motion::Shifted { .. })
        ));
        d.add_points(2, &sample(&d, 2, surface));
        let n = d.cells.count.len();
        for (i, v) in noise(n, 4).into_iter().enumerate() {
            d.cells.image[i] = v;
            d.cells.image_valid[i] = v > 0.2;
            d.cells.fused_m[i] = if v > 0.1 {
                f64::from(v) * 10.0
            } else {
                f64::NAN
            };
        }
        // Finer (1 m, 0.5 m: a quarter of the old window), then coarser again (2 m), off
        // centre each time.
        for (cell_m, e, n) in [(1.0, 20.0, -5.0), (0.5, 23.5, -7.25), (2.0, 3.0, 11.0)] {
            let expected = rebuild_cell_by_cell(&d, cell_m, e, n);
            d.rebuild(cell_m, e, n)
                .unwrap_or_else(|err| panic!("{err}"));
            assert_eq!(
                (d.first_row, d.first_col),
                (expected.first_row, expected.first_col)
            );
            assert_eq!(d.cell_size_m, cell_m);
            let (a, b) = (&d.cells, &expected.cells);
            assert_eq!(a.count, b.count, "{cell_m} m: counts");
            assert!(
                a.count.iter().any(|&k| k > 0),
                "{cell_m} m: no readings kept"
            );
            assert!(same_bits(&a.mean_m, &b.mean_m), "{cell_m} m: means");
            assert!(same_bits(&a.m2_m2, &b.m2_m2), "{cell_m} m: m2");
            assert!(same_bits(&a.fused_m, &b.fused_m), "{cell_m} m: fused");
            assert!(same_bits(&a.prior_m, &b.prior_m), "{cell_m} m: prior");
            assert!(
                a.prior_m.iter().any(|v| v.is_finite()) && a.prior_m.iter().any(|v| v.is_nan())
            );
            assert_eq!(a.image_valid, b.image_valid, "{cell_m} m: image");
            assert!(
                a.image
                    .iter()
                    .zip(&b.image)
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            );
        }
        // A position it cannot be centred on leaves the window as it was.
        let before = d.clone();
        assert!(d.rebuild(1.0, f64::NAN, 0.0).is_err());
        assert_eq!(
            (d.cell_size_m, d.first_row, d.first_col),
            (before.cell_size_m, before.first_row, before.first_col)
        );
        assert_eq!(d.cells.count, before.cells.count);
    }

    fn rmse_inside(f: &FusedDem, margin: usize, truth: impl Fn(f64, f64) -> f64) -> f64 {
        let g = f.geometry;
        let mut sq = Vec::new();
        for r in margin..g.rows - margin {
            for c in margin..g.cols - margin {
                let (e, n) = g.cell_centre(r, c);
                let y = f.elevation_m[g.index(r, c)];
                assert!(y.is_finite(), "({r}, {c}) has no value");
                sq.push((f64::from(y) - truth(e, n)).powi(2));
            }
        }
        (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
    }

    #[test]
    fn fusing_a_sparsely_sampled_plane_and_paraboloid_recovers_them() {
        let mut c = config(64, 1.0);
        c.params.lidar_weight = 10.0;
        let plane = |e: f64, n: f64| 100.0 + 0.5 * n - 0.25 * e;
        let mut d = dem(c);
        assert_eq!(d.fuse(), Err(RollingError::NoReadings));
        d.add_points(1, &sample(&d, 10, plane));
        let f = d.fuse().unwrap_or_else(|e| panic!("{e}"));
        assert!(f.converged && f.relative_residual <= 1e-6);
        assert_eq!(f.method, METHOD);
        let rmse = rmse_inside(&f, 10, plane);
        assert!(
            rmse < 0.5,
            "plane: interior rmse {rmse} m on 48 m of relief"
        );

        let bowl = |e: f64, n: f64| 0.01 * (e * e + n * n);
        let mut d = dem(c);
        d.add_points(1, &sample(&d, 4, bowl));
        let f = d.fuse().unwrap_or_else(|e| panic!("{e}"));
        let rmse = rmse_inside(&f, 6, bowl);
        assert!(
            rmse < 0.25,
            "paraboloid: interior rmse {rmse} m on a 20 m deep bowl"
        );
        // Far from any reading, nothing is reported.
        let mut d = dem(c);
        d.add_points(1, &[Point3::new(0.5, 0.5, 1.0)]);
        let f = d.fuse().unwrap_or_else(|e| panic!("{e}"));
        assert!(f.elevation_m[0].is_nan());
        assert_eq!(f.elevation_m[f.geometry.index(31, 32)], 1.0);
    }

    #[test]
    fn a_warm_start_after_a_shift_takes_fewer_iterations_than_a_cold_one() {
        let c = config(128, 1.0);
        let surface = |e: f64, n: f64| 5.0 * (e * 0.05).sin() + 3.0 * (n * 0.07).cos() + 0.02 * e;
        let mut d = dem(c);
        d.add_points(1, &sample(&d, 7, surface));
        let first = d.fuse().unwrap_or_else(|e| panic!("{e}"));
        assert!(!first.warm_started);
        // The lander moves 3 cells east; the new columns (and only they) get readings.
        assert!(matches!(
            d.follow(3.0, 0.0, None),
            Ok(Motion::Shifted { rows: 0, cols: 3 })
        ));
        let east_edge = d.geometry().unwrap_or_else(|e| panic!("{e}")).origin_east_m + 125.0;
        let new_points: Vec<Point3<f64>> = sample(&d, 3, surface)
            .into_iter()
            .filter(|p| p.x >= east_edge)
            .collect();
        assert!(!new_points.is_empty());
        d.add_points(2, &new_points);
        let mut cold_copy = d.clone();
        let warm = d.fuse().unwrap_or_else(|e| panic!("{e}"));
        let cold = cold_copy.fuse_cold().unwrap_or_else(|e| panic!("{e}"));
        eprintln!(
            "after a 3-cell shift: warm {} iterations, cold {}",
            warm.iterations, cold.iterations
        );
        assert!(warm.warm_started && warm.converged && cold.converged);
        assert!(
            warm.iterations < cold.iterations,
            "warm {} vs cold {}",
            warm.iterations,
            cold.iterations
        );
        // Both solve the same system.
        let worst = warm
            .elevation_m
            .iter()
            .zip(&cold.elevation_m)
            .filter(|(a, b)| a.is_finite() && b.is_finite())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0_f32, f32::max);
        assert!(worst < 1e-2, "{worst}");
    }

    /// `n` pseudo-random values in [0, 1) from `seed`.
    fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed;
        (0..n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                (state >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect()
    }

    #[test]
    fn the_fused_map_does_not_depend_on_the_solver_threads() {
        let mut d = dem(config(96, 1.0));
        d.add_points(1, &sample(&d, 5, |e, n| 5.0 * (e * 0.05).sin() + 0.02 * n));
        let mut inputs = d.fusion_inputs().unwrap_or_else(|e| panic!("{e}"));
        // A textured image, so that the edge weights vary and there are islands.
        let image = noise(inputs.count.len(), 3)
            .into_iter()
            .map(|v| if v > 0.9 { 1.0 } else { v })
            .collect();
        inputs.image = Some(image);
        let solve = |threads| {
            let mut i = inputs.clone();
            i.threads = threads;
            i.solve().unwrap_or_else(|e| panic!("{e}"))
        };
        let one = solve(1);
        assert!(one.converged && one.iterations > 2, "{}", one.iterations);
        let bits = |f: &FusedDem| {
            f.elevation_m
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        for threads in [2, 4] {
            let many = solve(threads);
            assert_eq!(many.iterations, one.iterations, "{threads} threads");
            assert!(bits(&many) == bits(&one), "{threads} threads");
        }
    }

    /// Warm solves of a textured 512² window on one thread and on two, alternated in one
    /// process (the VM's speed drifts between runs): `cargo test --release -p pinpoint-core
    /// solver_threads_timing -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing; run by hand"]
    #[allow(clippy::print_stderr)]
    fn solver_threads_timing() {
        let mut d = dem(config(512, 1.0));
        let surface = |e: f64, n: f64| 5.0 * (e * 0.05).sin() + 3.0 * (n * 0.07).cos() + 0.02 * e;
        d.add_points(1, &sample(&d, 10, surface));
        let mut inputs = d.fusion_inputs().unwrap_or_else(|e| panic!("{e}"));
        let image: Vec<f32> = noise(inputs.count.len(), 3)
            .into_iter()
            .map(|v| if v > 0.95 { 1.0 } else { 0.3 + 0.4 * v })
            .collect();
        inputs.image = Some(image);
        let cold = inputs.clone().solve().unwrap_or_else(|e| panic!("{e}"));
        // Warm: the previous map, and a stripe of new readings.
        inputs.previous_m = cold.elevation_m.iter().map(|&v| f64::from(v)).collect();
        for i in (0..inputs.count.len()).step_by(37).take(2000) {
            inputs.count[i] += 1;
            inputs.mean_m[i] += 0.1;
        }
        let mut times = [Vec::new(), Vec::new()];
        for _ in 0..8 {
            for (slot, threads) in [1, 2].into_iter().enumerate() {
                let mut i = inputs.clone();
                i.threads = threads;
                let t = std::time::Instant::now();
                let f = i.solve().unwrap_or_else(|e| panic!("{e}"));
                times[slot].push((t.elapsed().as_secs_f64() * 1e3, f.iterations));
            }
        }
        for (threads, t) in [1, 2].iter().zip(&mut times) {
            t.sort_by(|a, b| a.0.total_cmp(&b.0));
            eprintln!(
                "{threads} thread(s): min {:.1} ms, median {:.1} ms, {} iterations",
                t[0].0,
                t[t.len() / 2].0,
                t[0].1
            );
        }
    }

    #[test]
    fn a_prior_alone_pulls_cells_without_readings_toward_it() {
        let c = config(64, 1.0);
        // Readings at 10 m in the north-west corner only.
        let corner: Vec<Point3<f64>> = (0..8)
            .flat_map(|i| (0..8).map(move |j| Point3::new(-31.5 + j as f64, 31.5 - i as f64, 10.0)))
            .collect();
        let mut without = dem(c);
        without.add_points(1, &corner);
        let mut with = without.clone();
        let g = GridGeometry::centred(0.0, 0.0, 4.0, 40, 40).unwrap_or_else(|e| panic!("{e}"));
        let prior = PriorDem {
            geometry: g,
            elevation_m: vec![50.0; g.len()],
        };
        assert!(matches!(
            with.set_prior(Some(PriorDem {
                geometry: g,
                elevation_m: vec![1.0; 3]
            })),
            Err(RollingError::PriorSize { .. })
        ));
        with.set_prior(Some(prior))
            .unwrap_or_else(|e| panic!("{e}"));
        let a = without.fuse().unwrap_or_else(|e| panic!("{e}"));
        let b = with.fuse().unwrap_or_else(|e| panic!("{e}"));
        let far = a.geometry.index(63, 63);
        // Without the prior the far corner is not seen; with it, it lies near the prior.
        assert!(a.elevation_m[far].is_nan());
        assert!(
            (b.elevation_m[far] - 50.0).abs() < 1.0,
            "{}",
            b.elevation_m[far]
        );
        // The readings still bind where they are: the prior is weak.
        let near = a.geometry.index(3, 3);
        assert!(
            (b.elevation_m[near] - 10.0).abs() < 0.5,
            "{}",
            b.elevation_m[near]
        );
        // And the prior fills every cell.
        assert!(b.elevation_m.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn a_prior_is_fused_alone_only_when_asked_and_only_where_there_is_one() {
        let c = config(64, 1.0);
        let mut d = dem(c);
        assert_eq!(
            d.prior_fusion_inputs().err(),
            Some(RollingError::NoReadings)
        );
        // A tilted orbital map over the window: 0.1 m a metre east.
        let g = GridGeometry::centred(0.0, 0.0, 4.0, 40, 40).unwrap_or_else(|e| panic!("{e}"));
        let elevation_m = (0..g.len())
            .map(|i| 20.0 + 0.1 * g.cell_centre(i / g.cols, i % g.cols).0 as f32)
            .collect();
        d.set_prior(Some(PriorDem {
            geometry: g,
            elevation_m,
        }))
        .unwrap_or_else(|e| panic!("{e}"));
        // The window's own fusion still waits for a reading.
        assert_eq!(d.fusion_inputs().err(), Some(RollingError::NoReadings));
        let fused = d
            .prior_fusion_inputs()
            .and_then(|i| i.solve())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(fused.sample_count.iter().sum::<u32>(), 0);
        let w = fused.geometry;
        for (i, v) in fused.elevation_m.iter().enumerate() {
            let east = w.cell_centre(i / w.cols, i % w.cols).0;
            // The plane, up to the prior's own 4 m steps and the smoothing at the edges.
            assert!(
                (f64::from(*v) - (20.0 + 0.1 * east)).abs() < 0.6,
                "{i}: {v}"
            );
        }
        let rise = fused.elevation_m[w.index(32, 60)] - fused.elevation_m[w.index(32, 3)];
        assert!((rise - 5.7).abs() < 0.5, "{rise}");
        // With readings it is the ordinary fusion.
        d.add_points(1, &[Point3::new(0.5, 0.5, 30.0)]);
        assert_eq!(
            d.prior_fusion_inputs()
                .and_then(|i| i.solve())
                .map(|f| f.sample_count.iter().sum::<u32>()),
            Ok(1)
        );
    }

    #[test]
    fn an_image_is_placed_on_the_window_once_there_is_ground() {
        let mut d = dem(config(32, 1.0));
        // A nadir camera 40 m above flat ground at 5 m.
        let axis = UnitVector3::new_normalize(Vector3::new(1.0, -1.0, 0.0));
        let image = CameraImage {
            width: 64,
            height: 64,
            pixels: Pixels::Gray8(vec![120; 64 * 64]),
            intrinsics: CameraIntrinsics {
                fx: 64.0,
                fy: 64.0,
                cx: 32.0,
                cy: 32.0,
            },
            extrinsics: Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&axis, std::f64::consts::PI),
            ),
        };
        let body = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 45.0),
            UnitQuaternion::identity(),
        );
        assert_eq!(
            d.add_image(1, &image, &body, 255.0),
            Err(RollingError::NoSurface)
        );
        d.add_points(2, &sample(&d, 6, |_, _| 5.0));
        let covered = d
            .add_image(3, &image, &body, 255.0)
            .unwrap_or_else(|e| panic!("{e}"));
        // 40 m up with a 90 deg field of view: about 40 x 40 m, wider than the 32 m window.
        assert_eq!(covered, 32 * 32);
        let w = d.export().unwrap_or_else(|e| panic!("{e}"));
        assert!(w.image.iter().all(|&v| (v - 120.0 / 255.0).abs() < 1e-6));
        let f = d.fuse().unwrap_or_else(|e| panic!("{e}"));
        assert!(f.elevation_m.iter().all(|v| (v - 5.0).abs() < 1e-3));
        assert_eq!(f.t_ns, 3);
        // A bad image is a typed error, not a panic.
        let mut bad = image.clone();
        bad.pixels = Pixels::Gray8(vec![0; 10]);
        assert!(matches!(
            d.add_image(4, &bad, &body, 255.0),
            Err(RollingError::Registration(_))
        ));
    }

    #[test]
    fn bad_configs_are_rejected() {
        let bad = |f: &dyn Fn(&mut RollingDemConfig)| {
            let mut c = RollingDemConfig::default();
            f(&mut c);
            RollingDem::new(c, 0.0, 0.0).is_err()
        };
        assert!(!bad(&|_| {}));
        assert!(bad(&|c| c.min_cell_size_m = 4.0));
        assert!(bad(&|c| c.max_cell_size_m = f64::NAN));
        assert!(bad(&|c| c.rows = 1));
        assert!(bad(&|c| c.tolerance = 0.0));
        assert!(bad(&|c| c.params.lidar_weight = -1.0));
        assert!(bad(&|c| c.max_iterations = 0));
        assert!(bad(&|c| c.min_cell_size_m = 1e-9));
    }

    #[test]
    fn the_fusion_inputs_are_the_exported_window_in_solver_form() {
        let mut d = dem(config(40, 1.0));
        let points = sample(&d, 3, |e, n| 0.1 * e - 0.05 * n);
        d.add_points(5, &points);
        d.fuse().unwrap_or_else(|e| panic!("{e}"));
        // Shifted, so that the window wraps in storage.
        d.follow(7.0, -5.0, None).unwrap_or_else(|e| panic!("{e}"));
        let cells = d.cells.image.len();
        for i in 0..cells {
            d.cells.image[i] = ((i * 7919) % 1000) as f32 / 1000.0;
            d.cells.image_valid[i] = i % 13 != 0;
            if i % 17 == 0 {
                d.cells.prior_m[i] = 2.0;
            }
        }
        let w = d.export().unwrap_or_else(|e| panic!("{e}"));
        let inputs = d.fusion_inputs().unwrap_or_else(|e| panic!("{e}"));
        let mut valid: Vec<f32> = w
            .image
            .iter()
            .zip(&w.image_valid)
            .filter(|(_, ok)| **ok)
            .map(|(v, _)| *v)
            .collect();
        let mid = valid.len() / 2;
        let (_, neutral, _) = valid.select_nth_unstable_by(mid, f32::total_cmp);
        let neutral = *neutral;
        let image: Vec<f32> = w
            .image
            .iter()
            .zip(&w.image_valid)
            .map(|(&v, &ok)| if ok { v } else { neutral })
            .collect();
        assert_eq!(inputs.image.as_deref(), Some(image.as_slice()));
        assert_eq!(inputs.count, w.count);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&inputs.sigma_m), bits(&w.sigma_m));
        let mean: Vec<f64> = w
            .mean_m
            .iter()
            .zip(&w.count)
            .map(|(&m, &c)| if c > 0 { f64::from(m) } else { 0.0 })
            .collect();
        assert_eq!(inputs.mean_m, mean);
        let previous: Vec<u64> = w.fused_m.iter().map(|&v| f64::from(v).to_bits()).collect();
        let got: Vec<u64> = inputs.previous_m.iter().map(|v| v.to_bits()).collect();
        assert_eq!(got, previous);
        assert!(inputs.previous_m.iter().any(|v| v.is_finite()));
        let near = dilate(
            40,
            40,
            &w.count.iter().map(|&c| c > 0).collect::<Vec<_>>(),
            d.config.lidar_reach_cells,
        );
        let seen: Vec<bool> = (0..w.count.len())
            .map(|i| near[i] || w.image_valid[i] || w.prior_m[i].is_finite())
            .collect();
        assert_eq!(inputs.seen, seen);
        assert!(inputs.seen.iter().any(|s| !s) || d.config.lidar_reach_cells > 0);
        assert!(inputs.prior.is_none());
    }
}
