//! `pinpoint eval fusion` and `pinpoint bench fusion`: terrain fusion scored against a truth
//! DEM.
//!
//! A case is a truth DEM (NaN where it has no data) and an image registered to its grid. The
//! truth is sampled sparsely (`fraction` of its valid cells, chosen by a seeded shuffle, plus
//! Gaussian noise of `noise_m`), the readings are fused, and the result is scored on every
//! valid cell: RMSE and MAE in metres, and `rel_err`, the MAE over the truth's range (the
//! paper's "average error" in per cent is `100 * rel_err`).
//!
//! Methods: `interp` (the paper's four-direction initialisation alone), `delaunay`
//! (Delaunay-linear interpolation of the readings, the nearest reading outside their hull),
//! `paper` (the paper's initialisation, then `iterations` coordinate-descent sweeps, 200 by
//! default as in the paper), `exact` (the same energy solved to a relative residual of 1e-6
//! by multigrid-preconditioned CG), `thinplate` (the second-order prior without the image)
//! `best` (the thin-plate prior with image-weighted curvature) and `sfs` (`best` refined by
//! the photometric term, the sun estimated).

use std::path::Path;
use std::time::Instant;

use pinpoint_core::frame::Pixels;
use pinpoint_core::terrain::GridGeometry;
use pinpoint_core::terrain::fusion::{
    FusionError, MrfSystem, PaperParams, Reading, boxmg, coordinate_descent,
    delaunay::delaunay_linear,
    init::paper_init,
    multigrid, photometric,
    thin_plate::{self, ThinPlateParams, ThinPlateSystem},
};
use pinpoint_sim::io::{self, GrayImage};
use pinpoint_sim::{Terrain, TerrainParams};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Relative residual of the exact solve.
pub const EXACT_TOLERANCE: f64 = 1e-6;
/// CG iteration limit of the exact solve.
const EXACT_MAX_ITERATIONS: usize = 500;

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Io(#[from] io::IoError),
    #[error("{path}: has no band {band} (it has {bands}; bands count from 0)")]
    NoBand {
        path: String,
        band: usize,
        bands: usize,
    },
    #[error("{0}")]
    Input(String),
    #[error("fusion: {0}")]
    Fusion(#[from] FusionError),
    #[error("{path}: {source}")]
    File {
        path: String,
        source: std::io::Error,
    },
}

/// The fusion methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    Interp,
    Delaunay,
    Paper,
    Exact,
    ThinPlate,
    Best,
    Sfs,
}

impl Method {
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Interp => "interp",
            Method::Delaunay => "delaunay",
            Method::Paper => "paper",
            Method::Exact => "exact",
            Method::ThinPlate => "thinplate",
            Method::Best => "best",
            Method::Sfs => "sfs",
        }
    }
}

/// A truth DEM and its image on the same grid.
#[derive(Debug, Clone)]
pub struct Case {
    pub rows: usize,
    pub cols: usize,
    /// Cell size, m (the photometric term needs slopes in metres).
    pub cell_size_m: f64,
    /// Elevation per cell, NaN where the truth has none.
    pub truth_m: Vec<f64>,
    /// Image values in [0, 1], one per cell.
    pub image: Vec<f32>,
}

/// An image resampled to `rows x cols` by area averaging (each cell takes the mean of the
/// source pixels it covers, at least the one under its centre), scaled to [0, 1].
pub fn resample_image(image: &GrayImage, rows: usize, cols: usize) -> Vec<f32> {
    let (w, h) = (image.width, image.height);
    let (scale, value): (f32, Box<dyn Fn(usize) -> f32>) = match &image.pixels {
        Pixels::Gray8(p) => (
            255.0,
            Box::new(move |i| p.get(i).map_or(0.0, |v| f32::from(*v))),
        ),
        Pixels::Gray16(p) => (
            65535.0,
            Box::new(move |i| p.get(i).map_or(0.0, |v| f32::from(*v))),
        ),
    };
    let mut out = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        let y0 = r * h / rows;
        let y1 = ((r + 1) * h / rows).max(y0 + 1).min(h);
        for c in 0..cols {
            let x0 = c * w / cols;
            let x1 = ((c + 1) * w / cols).max(x0 + 1).min(w);
            let mut sum = 0.0;
            let mut n = 0usize;
            for y in y0..y1 {
                for x in x0..x1 {
                    sum += value(y * w + x);
                    n += 1;
                }
            }
            out.push(if n > 0 { sum / n as f32 / scale } else { 0.0 });
        }
    }
    out
}

/// A case from a GeoTIFF band and a PNG image.
pub fn load_case(truth: &Path, band: usize, image: &Path) -> Result<Case, EvalError> {
    let raster = io::read_geotiff(truth)?;
    let values = raster.band(band).ok_or_else(|| EvalError::NoBand {
        path: truth.display().to_string(),
        band,
        bands: raster.bands.len(),
    })?;
    let (rows, cols) = (raster.geometry.rows, raster.geometry.cols);
    let img = io::read_png(image)?;
    Ok(Case {
        rows,
        cols,
        cell_size_m: raster.geometry.cell_size_m,
        truth_m: values.iter().map(|v| f64::from(*v)).collect(),
        image: resample_image(&img, rows, cols),
    })
}

/// `fraction` of the valid cells (at least one), shuffled by `seed`, with N(0, noise_m²).
pub fn sample_readings(
    case: &Case,
    fraction: f64,
    noise_m: f64,
    seed: u64,
) -> Result<Vec<Reading>, EvalError> {
    if !(fraction.is_finite() && fraction > 0.0 && fraction <= 1.0) {
        return Err(EvalError::Input(format!(
            "--fraction must be in (0, 1], got {fraction}"
        )));
    }
    if !(noise_m.is_finite() && noise_m >= 0.0) {
        return Err(EvalError::Input(format!(
            "--noise-m must be 0 or more, got {noise_m}"
        )));
    }
    let mut valid: Vec<usize> = (0..case.truth_m.len())
        .filter(|&i| case.truth_m.get(i).is_some_and(|v| v.is_finite()))
        .collect();
    if valid.is_empty() {
        return Err(EvalError::Input("the truth has no valid cell".into()));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    valid.shuffle(&mut rng);
    let n = ((valid.len() as f64 * fraction).round() as usize).max(1);
    let noise = Normal::new(0.0, noise_m.max(1e-300))
        .map_err(|e| EvalError::Input(format!("noise: {e}")))?;
    Ok(valid
        .into_iter()
        .take(n)
        .map(|i| Reading {
            row: i / case.cols,
            col: i % case.cols,
            elevation_m: case.truth_m.get(i).copied().unwrap_or(0.0)
                + if noise_m > 0.0 {
                    noise.sample(&mut rng)
                } else {
                    0.0
                },
        })
        .collect())
}

/// Errors of a map against the truth, on the truth's valid cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    pub rmse_m: f64,
    pub mae_m: f64,
    pub rel_err: f64,
}

pub fn score(case: &Case, map: &[f64]) -> Score {
    let (mut sq, mut abs, mut n) = (0.0, 0.0, 0usize);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (t, y) in case.truth_m.iter().zip(map) {
        if !t.is_finite() {
            continue;
        }
        let e = y - t;
        sq += e * e;
        abs += e.abs();
        n += 1;
        lo = lo.min(*t);
        hi = hi.max(*t);
    }
    let n = n.max(1) as f64;
    let mae = abs / n;
    Score {
        rmse_m: (sq / n).sqrt(),
        mae_m: mae,
        rel_err: mae / (hi - lo).max(f64::MIN_POSITIVE),
    }
}

/// One fused map.
#[derive(Debug, Clone)]
pub struct Fused {
    pub init: Vec<f64>,
    pub map: Vec<f64>,
    pub solve_ms: f64,
    pub iterations: usize,
    pub relative_residual: f64,
}

/// Fuses the readings on a `rows x cols` grid of `cell_size_m` cells with its registered
/// `image` by `method`.
#[allow(clippy::too_many_arguments)]
pub fn fuse(
    rows: usize,
    cols: usize,
    cell_size_m: f64,
    image: &[f32],
    readings: &[Reading],
    method: Method,
    iterations: usize,
    params: &PaperParams,
) -> Result<Fused, EvalError> {
    let init = paper_init(rows, cols, readings)?;
    let system = MrfSystem::paper(rows, cols, readings, Some(image), params)?;
    let t0 = Instant::now();
    let (map, iterations, relative_residual) = match method {
        Method::Interp => (init.clone(), 0, system.relative_residual(&init)?),
        Method::Delaunay => {
            let map = delaunay_linear(rows, cols, readings)?;
            let rr = system.relative_residual(&map)?;
            (map, 0, rr)
        }
        Method::Paper => {
            let mut y = init.clone();
            coordinate_descent(&system, &mut y, iterations)?;
            let rr = system.relative_residual(&y)?;
            (y, iterations, rr)
        }
        Method::Exact => {
            let s = boxmg::solve(&system, None, EXACT_TOLERANCE, EXACT_MAX_ITERATIONS)?;
            (s.elevation_m, s.iterations, s.relative_residual)
        }
        Method::ThinPlate | Method::Best => {
            let image = (method == Method::Best).then_some(image);
            let s = solve_thin_plate(rows, cols, readings, image)?;
            (s.elevation_m, s.iterations, s.relative_residual)
        }
        Method::Sfs => {
            let r = solve_sfs(rows, cols, cell_size_m, readings, image)?;
            // The residual against the thin plate it refines is measured below, untimed.
            (r.elevation_m, r.cg_iterations, f64::NAN)
        }
    };
    let solve_ms = t0.elapsed().as_secs_f64() * 1e3;
    let relative_residual = if method == Method::Sfs {
        ThinPlateSystem::new(
            rows,
            cols,
            readings,
            Some(image),
            &ThinPlateParams::default(),
        )?
        .relative_residual(&map)?
    } else {
        relative_residual
    };
    if map.iter().any(|v| !v.is_finite()) {
        return Err(EvalError::Input(format!(
            "{} produced a non-finite cell",
            method.as_str()
        )));
    }
    Ok(Fused {
        init,
        map,
        solve_ms,
        iterations,
        relative_residual,
    })
}

/// The thin-plate prior (defaults of [`ThinPlateParams`]) with curvature weights from `image`
/// when given, solved to the exact tolerance from its full-multigrid start.
pub fn solve_thin_plate(
    rows: usize,
    cols: usize,
    readings: &[Reading],
    image: Option<&[f32]>,
) -> Result<thin_plate::Solution, EvalError> {
    let system = ThinPlateSystem::new(rows, cols, readings, image, &ThinPlateParams::default())?;
    Ok(thin_plate::solve(
        &system,
        None,
        EXACT_TOLERANCE,
        EXACT_MAX_ITERATIONS,
    )?)
}

/// `best` refined by the photometric term (`photometric::solve`: the sun and the gain
/// estimated against the thin-plate surface, then Gauss-Newton on the shading).
pub fn solve_sfs(
    rows: usize,
    cols: usize,
    cell_size_m: f64,
    readings: &[Reading],
    image: &[f32],
) -> Result<photometric::Refined, EvalError> {
    let tp = ThinPlateParams::default();
    let inputs = photometric::ThinPlateInputs {
        rows,
        cols,
        readings,
        weight_image: Some(image),
        params: &tp,
    };
    let params = photometric::PhotometricParams {
        cell_size_m,
        ..Default::default()
    };
    Ok(photometric::solve(
        &inputs,
        image,
        None,
        &params,
        EXACT_TOLERANCE,
        EXACT_MAX_ITERATIONS,
    )?)
}

/// `pinpoint eval fusion`: one JSON object.
#[allow(clippy::too_many_arguments)]
pub fn eval_fusion(
    truth: &Path,
    band: usize,
    image: &Path,
    fraction: f64,
    noise_m: f64,
    seed: u64,
    method: Method,
    iterations: usize,
    params: &PaperParams,
) -> Result<serde_json::Value, EvalError> {
    let case = load_case(truth, band, image)?;
    let readings = sample_readings(&case, fraction, noise_m, seed)?;
    let fused = fuse(
        case.rows,
        case.cols,
        case.cell_size_m,
        &case.image,
        &readings,
        method,
        iterations,
        params,
    )?;
    let init = score(&case, &fused.init);
    let s = score(&case, &fused.map);
    let sigma = if method == Method::Exact && noise_m > 0.0 {
        posterior_calibration(&case, &readings, &fused.map, noise_m, params)?
    } else {
        serde_json::json!({"unavailable": "needs --method exact and --noise-m > 0 (the posterior scales with the reading noise)"})
    };
    Ok(serde_json::json!({
        "method": method.as_str(),
        "truth": truth.display().to_string(),
        "band": band,
        "image": image.display().to_string(),
        "rows": case.rows,
        "cols": case.cols,
        "readings": readings.len(),
        "fraction": fraction,
        "noise_m": noise_m,
        "seed": seed,
        "rmse_init_m": init.rmse_m,
        "rmse_m": s.rmse_m,
        "mae_m": s.mae_m,
        "rel_err": s.rel_err,
        "solve_ms": fused.solve_ms,
        "iterations": fused.iterations,
        "relative_residual": fused.relative_residual,
        "posterior_sigma": sigma,
        "params": {
            "lidar_weight": params.lidar_weight,
            "image_weight": params.image_weight,
            "contrast": params.contrast,
            "weight_floor": params.weight_floor,
        },
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
    }))
}

/// How honest the posterior standard deviation `σ √(k · diag(A⁻¹))` (the multigrid's
/// estimate of the diagonal) is against the truth: the share of valid cells whose error lies
/// within 1 and 2 of their σ (0.68 and 0.95 for a calibrated Gaussian), and the median σ.
fn posterior_calibration(
    case: &Case,
    readings: &[Reading],
    map: &[f64],
    noise_m: f64,
    params: &PaperParams,
) -> Result<serde_json::Value, EvalError> {
    let system = MrfSystem::paper(case.rows, case.cols, readings, Some(&case.image), params)?;
    let diag = multigrid::Multigrid::new(&system).inverse_diagonal_estimate();
    let (mut n, mut one, mut two) = (0usize, 0usize, 0usize);
    let mut sigmas = Vec::new();
    for ((t, y), d) in case.truth_m.iter().zip(map).zip(&diag) {
        if !t.is_finite() {
            continue;
        }
        let sigma = noise_m * (params.lidar_weight * d).sqrt();
        let err = (y - t).abs();
        n += 1;
        one += usize::from(err <= sigma);
        two += usize::from(err <= 2.0 * sigma);
        sigmas.push(sigma);
    }
    sigmas.sort_by(f64::total_cmp);
    let share = |k: usize| k as f64 / n.max(1) as f64;
    Ok(serde_json::json!({
        "reading_sigma_m": noise_m,
        "median_sigma_m": sigmas.get(sigmas.len() / 2).copied().unwrap_or(f64::NAN),
        "within_1_sigma": share(one),
        "within_2_sigma": share(two),
    }))
}

/// A simulated single-sun world of `side x side` cells of `cell_m` with its Lambert image.
pub fn simulated_case(seed: u64, side: usize, cell_m: f64) -> Result<Case, EvalError> {
    let terrain = Terrain::new(seed, TerrainParams::default());
    let grid = GridGeometry::centred(0.0, 0.0, cell_m, side, side)
        .map_err(|e| EvalError::Input(e.to_string()))?;
    let layers = pinpoint_sim::truth::render(&terrain, &grid)
        .map_err(|e| EvalError::Input(e.to_string()))?;
    let sun = pinpoint_sim::Sun::default().direction_map();
    let mut image = Vec::with_capacity(grid.len());
    for row in 0..grid.rows {
        for col in 0..grid.cols {
            let (e, n) = grid.cell_centre(row, col);
            let normal = terrain.normal(e, n);
            image.push(((normal.dot(&sun).max(0.0)) / 0.3).min(1.0) as f32);
        }
    }
    Ok(Case {
        rows: side,
        cols: side,
        cell_size_m: cell_m,
        truth_m: layers.elevation_m.iter().map(|v| f64::from(*v)).collect(),
        image,
    })
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t0 = Instant::now();
    let out = f();
    (out, t0.elapsed().as_secs_f64() * 1e3)
}

/// Runs of each exact solve in `pinpoint bench fusion`; the fastest is reported (the first
/// also pays for the heap's first growth, which a running service has behind it).
const SOLVE_RUNS: usize = 3;

/// [`timed`] `runs` times (at least once): the last answer and the least time.
fn timed_min<T>(runs: usize, mut f: impl FnMut() -> T) -> (T, f64) {
    let (mut out, mut best) = timed(&mut f);
    for _ in 1..runs {
        let (o, ms) = timed(&mut f);
        out = o;
        best = best.min(ms);
    }
    (out, best)
}

/// Writes `system` and our `solution` into `dir` in the format that
/// scripts/compare_fusion_scipy.py reads: `meta.json` and raw little-endian f64 arrays.
pub fn write_system(system: &MrfSystem, solution: &[f64], dir: &Path) -> Result<(), EvalError> {
    let file_error = |path: &Path| {
        let path = path.display().to_string();
        move |source| EvalError::File { path, source }
    };
    std::fs::create_dir_all(dir).map_err(file_error(dir))?;
    let arrays: [(&str, &[f64]); 5] = [
        ("data_weight", system.data_weight()),
        ("data_target", system.data_target()),
        ("weight_east", system.weight_east()),
        ("weight_south", system.weight_south()),
        ("solution", solution),
    ];
    let mut files = serde_json::Map::new();
    for (name, values) in arrays {
        let file = format!("{name}.f64");
        let path = dir.join(&file);
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&path, bytes).map_err(file_error(&path))?;
        files.insert(name.to_string(), serde_json::Value::String(file));
    }
    let meta = serde_json::json!({"rows": system.rows(), "cols": system.cols(), "files": files});
    let path = dir.join("meta.json");
    std::fs::write(&path, meta.to_string()).map_err(file_error(&path))
}

/// The SciPy peer script, next to this crate in the repository.
fn scipy_script() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/compare_fusion_scipy.py")
}

/// The Python that runs the SciPy peer: `python`, else `$PINPOINT_PYTHON`, else the
/// repository's `.venv-peer` (scripts/peer-venv.sh) when it exists.
pub(crate) fn peer_python(python: Option<&Path>) -> Option<std::path::PathBuf> {
    if let Some(p) = python {
        return Some(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os("PINPOINT_PYTHON") {
        return Some(p.into());
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-peer/bin/python");
    venv.exists().then_some(venv)
}

/// Runs SciPy's `spsolve` on `system` (scripts/compare_fusion_scipy.py) and returns its JSON,
/// or why it could not run.
fn scipy_peer(
    system: &MrfSystem,
    solution: &[f64],
    python: Option<&Path>,
) -> Result<serde_json::Value, String> {
    let python = peer_python(python).ok_or(
        "no Python with SciPy: run scripts/peer-venv.sh, or pass --python or set PINPOINT_PYTHON",
    )?;
    let dir = std::env::temp_dir().join(format!("pinpoint-fusion-scipy-{}", std::process::id()));
    write_system(system, solution, &dir).map_err(|e| e.to_string())?;
    let out = std::process::Command::new(&python)
        .arg(scipy_script())
        .arg("--system")
        .arg(&dir)
        .output();
    let _ = std::fs::remove_dir_all(&dir);
    let out = out.map_err(|e| format!("{}: {e}", python.display()))?;
    if !out.status.success() {
        return Err(format!(
            "{} {}: {} ({})",
            python.display(),
            scipy_script().display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("peer output is not JSON: {e}"))
}

/// `pinpoint bench fusion`: solve times and errors on simulated worlds, one core, and SciPy's
/// sparse direct solve of the 512² system in the same run when a Python with SciPy is found
/// (see [`peer_python`]).
pub fn bench_fusion(seed: u64, python: Option<&Path>) -> Result<serde_json::Value, EvalError> {
    let params = PaperParams::default();
    let case512 = simulated_case(seed, 512, 1.0)?;
    let readings = sample_readings(&case512, 0.01, 0.0, seed)?;
    let system = MrfSystem::paper(512, 512, &readings, Some(&case512.image), &params)?;

    let (cold, cold_ms) = timed_min(SOLVE_RUNS, || {
        boxmg::solve(&system, None, EXACT_TOLERANCE, EXACT_MAX_ITERATIONS)
    });
    let cold = cold?;
    // The algebraic multigrid on the same system, for the record.
    let (amg, amg_ms) =
        timed(|| multigrid::solve(&system, None, EXACT_TOLERANCE, EXACT_MAX_ITERATIONS));
    let amg = amg?;
    // A small update: 1 % more readings, warm-started from the previous map.
    let more = sample_readings(&case512, 0.0101, 0.0, seed)?;
    let system2 = MrfSystem::paper(512, 512, &more, Some(&case512.image), &params)?;
    let (warm, warm_ms) = timed_min(SOLVE_RUNS, || {
        boxmg::solve(
            &system2,
            Some(&cold.elevation_m),
            EXACT_TOLERANCE,
            EXACT_MAX_ITERATIONS,
        )
    });
    let warm = warm?;
    // A scan's stripe of new readings (every other cell of 4 rows across the map, as the
    // rolling DEM gets them), warm-started from the previous map, with and without the
    // full-multigrid correction of the start (`boxmg::Options::warm_full_multigrid`).
    let mut striped = readings.clone();
    for row in 254..258 {
        for col in (0..512).step_by(2) {
            if let Some(&t) = case512.truth_m.get(row * 512 + col) {
                striped.push(Reading {
                    row,
                    col,
                    elevation_m: t,
                });
            }
        }
    }
    let system3 = MrfSystem::paper(512, 512, &striped, Some(&case512.image), &params)?;
    let stripe_warm = |correct: bool| {
        timed_min(SOLVE_RUNS, || {
            let options = boxmg::Options {
                warm_full_multigrid: correct,
                ..boxmg::Options::default()
            };
            let mut mg = boxmg::Multigrid::with_options(&system3, options);
            boxmg::solve_with(
                &mut mg,
                &system3,
                Some(&cold.elevation_m),
                EXACT_TOLERANCE,
                EXACT_MAX_ITERATIONS,
            )
        })
    };
    let (stripe, stripe_ms) = stripe_warm(false);
    let (stripe_fmg, stripe_fmg_ms) = stripe_warm(true);
    let (stripe, stripe_fmg) = (stripe?, stripe_fmg?);

    let init = paper_init(512, 512, &readings)?;
    let mut cd = init.clone();
    let ((), cd_ms) = timed(|| {
        let _ = coordinate_descent(&system, &mut cd, 200);
    });

    let (best, best_ms) = timed(|| solve_thin_plate(512, 512, &readings, Some(&case512.image)));
    let best = best?;
    let (sfs, sfs_ms) = timed(|| solve_sfs(512, 512, 1.0, &readings, &case512.image));
    let sfs = sfs?;

    let case1024 = simulated_case(seed, 1024, 0.5)?;
    let readings1024 = sample_readings(&case1024, 0.01, 0.0, seed)?;
    let system1024 = MrfSystem::paper(1024, 1024, &readings1024, Some(&case1024.image), &params)?;
    let (cold1024, cold1024_ms) = timed_min(SOLVE_RUNS, || {
        boxmg::solve(&system1024, None, EXACT_TOLERANCE, EXACT_MAX_ITERATIONS)
    });
    let cold1024 = cold1024?;

    let (scipy, scipy_ratio) = match scipy_peer(&system, &cold.elevation_m, python) {
        Ok(v) => {
            let ratio = v
                .get("scipy_ms")
                .and_then(serde_json::Value::as_f64)
                .map(|ms| ms / cold_ms);
            (v, ratio)
        }
        Err(reason) => (serde_json::json!({"unavailable": reason}), None),
    };

    Ok(serde_json::json!({
        "bench": "fusion",
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
        "seed": seed,
        "fraction": 0.01,
        "paper_exact_512_cold_ms": cold_ms,
        "paper_exact_512_cold_iterations": cold.iterations,
        "solver": "boxmg (black-box multigrid CG)",
        "amg_512_cold_ms": amg_ms,
        "amg_512_cold_iterations": amg.iterations,
        "paper_exact_512_warm_ms": warm_ms,
        "paper_exact_512_warm_iterations": warm.iterations,
        "stripe_warm_512_ms": stripe_ms,
        "stripe_warm_512_iterations": stripe.iterations,
        "stripe_warm_fmg_512_ms": stripe_fmg_ms,
        "stripe_warm_fmg_512_iterations": stripe_fmg.iterations,
        "paper_exact_1024_cold_ms": cold1024_ms,
        "paper_exact_1024_cold_iterations": cold1024.iterations,
        "cd200_512_ms": cd_ms,
        "cd200_rmse_m": score(&case512, &cd).rmse_m,
        "cd200_relative_residual": system.relative_residual(&cd)?,
        "exact_rmse_m": score(&case512, &cold.elevation_m).rmse_m,
        "best_512_cold_ms": best_ms,
        "best_512_iterations": best.iterations,
        "best_rmse_m": score(&case512, &best.elevation_m).rmse_m,
        "sfs_512_ms": sfs_ms,
        "sfs_rmse_m": score(&case512, &sfs.elevation_m).rmse_m,
        "sfs_sun_azimuth_deg": sfs.calibration.sun.azimuth_rad.to_degrees(),
        "sfs_sun_elevation_deg": sfs.calibration.sun.elevation_rad.to_degrees(),
        "interp_rmse_m": score(&case512, &init).rmse_m,
        "exact_over_cd200_speed": cd_ms / cold_ms,
        "scipy": scipy,
        "scipy_ratio": scipy_ratio,
        "targets": {
            "paper_exact_512_cold_ms": 40,
            "paper_exact_512_warm_ms": 10,
            "paper_exact_1024_cold_ms": 200,
            "exact_over_cd200_speed": 100,
            "best_512_cold_ms": 150,
            "scipy_ratio": 5,
        },
    }))
}
