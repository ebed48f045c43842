//! `pinpoint plan`: a rover egress path on a DEM GeoTIFF, and its comparison with
//! scikit-image's minimum-cost-path planner (`--mcp`, scripts/compare_egress_mcp.py).
//!
//! The DEM is one band of a float32 GeoTIFF (bands count from 0; nodata cells are unknown, so
//! not traversable). The start is a cell of its grid (`--from ROW,COL`); waypoints are in the
//! GeoTIFF's georeferenced coordinates. The rover model is a TOML file of
//! [`RoverModel`]'s fields (a missing key takes its default, an unknown key is an error).
//! An infeasible egress is an answer (`"feasible": false` and a `reason`), not an error.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pinpoint_core::planning::{
    Connectivity, EgressError, EgressRequest, Planner, RoverModel, path_cost_on_grid,
    plan_on_cost_grid,
};
use pinpoint_core::terrain::GridGeometry;
use pinpoint_sim::io;

/// The arguments of `pinpoint plan`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlanArgs {
    /// The DEM, a float32 GeoTIFF (nodata cells are unknown, so not traversable).
    #[arg(long)]
    pub dem: PathBuf,
    /// Band holding the elevations (bands count from 0).
    #[arg(long, default_value_t = 0)]
    pub band: usize,
    /// Start cell (the landing site), ROW,COL of the DEM grid (row 0 is the north edge).
    #[arg(long, value_name = "ROW,COL", allow_hyphen_values = true)]
    pub from: String,
    /// Straight-line distance from the start that the path must reach, m (0: no egress
    /// needed).
    #[arg(long, default_value_t = 500.0, allow_hyphen_values = true)]
    pub distance_m: f64,
    /// An objective X,Y in the DEM's coordinates: the path ends within ±30° of its bearing,
    /// or at it when it is closer than --distance-m.
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true)]
    pub toward: Option<String>,
    /// Rover model, a TOML file (length_m, width_m, max_pitch_deg, max_roll_deg, max_step_m,
    /// min_turning_radius_m; missing keys take the defaults).
    #[arg(long)]
    pub rover: Option<PathBuf>,
    /// Give up (infeasible, saying so) after expanding this many states.
    #[arg(long)]
    pub max_expansions: Option<usize>,
    /// Weighted A*: a weight w > 1 finds a path costing at most w times the cheapest, much
    /// faster on rough ground; feasibility is decided the same way. 1: the cheapest path.
    #[arg(long, default_value_t = 1.0)]
    pub heuristic_weight: f64,
    /// Also compare path costs with scikit-image's MCP on the same per-cell cost grid
    /// (scripts/compare_egress_mcp.py); adds "mcp" to the JSON.
    #[arg(long)]
    pub mcp: bool,
    /// Python with scikit-image for --mcp; default: $PINPOINT_PYTHON, else the repository's
    /// .venv-peer (scripts/peer-venv.sh). Without one, "mcp" says why.
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Print JSON (the only format; accepted for symmetry with the other commands).
    #[arg(long)]
    pub json: bool,
}

/// Why `pinpoint plan` failed.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// A flag's value is unusable: the flag and what was wrong.
    #[error("{flag}: {message}")]
    Flag { flag: &'static str, message: String },
    /// The DEM file could not be read.
    #[error("--dem: {0}")]
    Dem(#[from] io::IoError),
    /// The planner refused its input.
    #[error(transparent)]
    Egress(EgressError),
    /// The MCP comparison could not run or answered nonsense.
    #[error("MCP comparison: {0}")]
    Peer(String),
}

impl PlanError {
    /// The exit status: 2 for bad input or files, 1 when the peer comparison failed.
    pub fn exit_code(&self) -> u8 {
        match self {
            PlanError::Peer(_) => 1,
            _ => 2,
        }
    }
}

fn flag(flag: &'static str, message: impl Into<String>) -> PlanError {
    PlanError::Flag {
        flag,
        message: message.into(),
    }
}

/// Parses "A,B" into two numbers.
fn pair<T: std::str::FromStr>(text: &str) -> Option<(T, T)> {
    let (a, b) = text.split_once(',')?;
    Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
}

/// Reads a rover model from TOML text (`path` names it in errors).
pub fn parse_rover(text: &str, path: &Path) -> Result<RoverModel, PlanError> {
    let rover: RoverModel = toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|s| text.get(..s.start).map_or(0, |t| t.matches('\n').count()) + 1);
        let at = line.map(|l| format!(" line {l}")).unwrap_or_default();
        flag(
            "--rover",
            format!("{}{at}: {}", path.display(), e.message().trim()),
        )
    })?;
    rover
        .validate()
        .map_err(|e| flag("--rover", format!("{}: {e}", path.display())))?;
    Ok(rover)
}

/// Reads the rover model of `--rover`, or the default one.
pub fn load_rover(path: Option<&Path>) -> Result<RoverModel, PlanError> {
    let Some(path) = path else {
        return Ok(RoverModel::default());
    };
    let text = std::fs::read_to_string(path)
        .map_err(|e| flag("--rover", format!("cannot read {}: {e}", path.display())))?;
    parse_rover(&text, path)
}

/// An [`EgressError`] in terms of the command's flags.
fn egress_error(e: EgressError, args: &PlanArgs) -> PlanError {
    match e {
        EgressError::StartOffGrid { rows, cols, .. } => flag(
            "--from",
            format!(
                "{}: off the {rows} x {cols} grid of {} (rows 0..{rows}, columns 0..{cols})",
                args.from,
                args.dem.display()
            ),
        ),
        EgressError::StartUnknown { row, col } => flag(
            "--from",
            format!(
                "{}: cell ({row}, {col}) of {} band {} is nodata",
                args.from,
                args.dem.display(),
                args.band
            ),
        ),
        EgressError::BadDistance(d) => {
            flag("--distance-m", format!("must be finite and >= 0, got {d}"))
        }
        EgressError::BadObjective(..) => flag("--toward", e.to_string()),
        EgressError::BadHeuristicWeight(_) => flag("--heuristic-weight", e.to_string()),
        EgressError::Rover(r) => flag("--rover", r.to_string()),
        other => PlanError::Egress(other),
    }
}

/// `pinpoint plan`: plans the egress and returns the JSON answer.
pub fn run(args: &PlanArgs) -> Result<serde_json::Value, PlanError> {
    let (row, col) = pair::<usize>(&args.from).ok_or_else(|| {
        flag(
            "--from",
            format!(
                "{:?}: expected ROW,COL (two whole numbers, e.g. --from 120,96)",
                args.from
            ),
        )
    })?;
    let objective_m = match &args.toward {
        None => None,
        Some(t) => Some(pair::<f64>(t).ok_or_else(|| {
            flag(
                "--toward",
                format!("{t:?}: expected X,Y (two numbers in the DEM's coordinates)"),
            )
        })?),
    };
    let rover = load_rover(args.rover.as_deref())?;
    let raster = io::read_geotiff(&args.dem)?;
    let bands = raster.bands.len();
    let elevation = raster.band(args.band).ok_or_else(|| {
        flag(
            "--band",
            format!(
                "{}: {} has {bands} band(s) (bands count from 0)",
                args.band,
                args.dem.display()
            ),
        )
    })?;
    let geometry = raster.geometry;
    let request = EgressRequest {
        distance_m: args.distance_m,
        objective_m,
        max_expansions: args.max_expansions,
    };
    let t0 = Instant::now();
    let mut planner =
        Planner::new(elevation, &geometry, &rover).map_err(|e| egress_error(e, args))?;
    planner
        .set_heuristic_weight(args.heuristic_weight)
        .map_err(|e| egress_error(e, args))?;
    let plan = planner
        .plan((row, col), &request)
        .map_err(|e| egress_error(e, args))?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let (x_m, y_m) = geometry.cell_centre(row, col);
    let mut answer = serde_json::json!({
        "dem": args.dem.display().to_string(),
        "band": args.band,
        "rover": rover,
        "from": {"row": row, "col": col, "x_m": x_m, "y_m": y_m},
        "distance_m": args.distance_m,
        "toward": objective_m.map(|(x, y)| [x, y]),
        "heuristic_weight": args.heuristic_weight,
        "feasible": plan.feasible,
        "length_m": plan.length_m,
        "cost": plan.cost,
        "end_distance_m": plan.end_distance_m,
        "waypoints": plan.waypoints_m.iter().map(|&(x, y)| [x, y]).collect::<Vec<_>>(),
        "expanded_states": plan.expanded_states,
        "reason": plan.reason,
        "ms": ms,
    });
    if args.mcp {
        let mcp = match compare_with_mcp(
            elevation,
            &geometry,
            &rover,
            (row, col),
            args.distance_m,
            args.python.as_deref(),
        ) {
            Ok(Some(v)) => v,
            Ok(None) => serde_json::json!({"unavailable": NO_PYTHON}),
            Err(e) => serde_json::json!({"unavailable": e.to_string()}),
        };
        if let Some(map) = answer.as_object_mut() {
            map.insert("mcp".into(), mcp);
        }
    }
    Ok(answer)
}

const NO_PYTHON: &str = "no Python with scikit-image: run scripts/peer-venv.sh, or pass --python or set PINPOINT_PYTHON";

/// The peer script, in the repository.
fn mcp_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/compare_egress_mcp.py")
}

/// The Python that runs the peer: `python`, else `$PINPOINT_PYTHON`, else the repository's
/// `.venv-peer` when it exists.
fn peer_python(python: Option<&Path>) -> Option<PathBuf> {
    if let Some(p) = python {
        return Some(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os("PINPOINT_PYTHON") {
        return Some(p.into());
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-peer/bin/python");
    venv.exists().then_some(venv)
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Compares path costs with scikit-image's MCP on the same cost grid. Returns None when no
/// Python is found (see [`peer_python`]).
///
/// The grid is the planner's isotropic cost grid ([`Planner::cost_grid`]: per cell, the
/// smallest terrain cost factor of the headings the rover can stand in; NaN where none).
/// Ours is [`plan_on_cost_grid`] on it (A*, MCP_Geometric's move cost): 8-connected against
/// `MCP_Geometric` (`ours_cost`, `mcp_cost`, `cost_ratio` = ours / MCP, `ours_ms`,
/// `mcp_ms`), and over the lattice's 16 directions against `MCP_Flexible` with the same
/// travel cost (`ours16_cost`, `mcp16_cost`, `cost_ratio16`, ...). Ours stops at the first
/// cell at least `distance_m` away that it settles; the peers flood the grid from the same
/// start and take the cheapest such cell (see the script for why), so `mcp_ms` is a flood
/// against a goal-directed search. The
/// lattice planner's own path, which also obeys heading, turning and step limits, is priced
/// on the grid as `lattice_cost_on_grid` (at least `ours16_cost`).
pub fn compare_with_mcp(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    rover: &RoverModel,
    start: (usize, usize),
    distance_m: f64,
    python: Option<&Path>,
) -> Result<Option<serde_json::Value>, PlanError> {
    let Some(python) = peer_python(python) else {
        return Ok(None);
    };
    let mut planner = Planner::new(elevation_m, geometry, rover).map_err(PlanError::Egress)?;
    let t = Instant::now();
    let lattice = planner
        .plan(
            start,
            &EgressRequest {
                distance_m,
                ..EgressRequest::default()
            },
        )
        .map_err(PlanError::Egress)?;
    let lattice_ms = ms_since(t);
    let t = Instant::now();
    let cost = planner.cost_grid();
    let cost_grid_ms = ms_since(t);
    if !cost
        .get(geometry.index(start.0, start.1))
        .is_some_and(|c| c.is_finite())
    {
        return Err(PlanError::Peer(format!(
            "the rover cannot stand on the start cell ({}, {}) in any heading",
            start.0, start.1
        )));
    }
    let grid_plan = |connectivity| {
        let t = Instant::now();
        plan_on_cost_grid(&cost, geometry, start, distance_m, connectivity)
            .map(|p| (p, ms_since(t)))
            .map_err(PlanError::Egress)
    };
    let (ours8, ours8_ms) = grid_plan(Connectivity::Eight)?;
    let (ours16, ours16_ms) = grid_plan(Connectivity::Sixteen)?;
    let cells: Vec<(usize, usize)> = lattice.path.iter().map(|s| (s.row, s.col)).collect();
    let lattice_on_grid = path_cost_on_grid(&cost, geometry, &cells);

    let dir = std::env::temp_dir().join(format!(
        "pinpoint-egress-mcp-{}-{}",
        std::process::id(),
        t.elapsed().as_nanos()
    ));
    let peer = write_and_run(&dir, &python, &cost, geometry, start, distance_m);
    let _ = std::fs::remove_dir_all(&dir);
    let peer = peer?;
    let number = |key: &str| peer.get(key).and_then(serde_json::Value::as_f64);
    let ratio = |ours: &pinpoint_core::planning::GridPlan, key: &str| match number(key) {
        Some(m) if ours.feasible && m > 0.0 => Some(ours.cost / m),
        _ => None,
    };
    Ok(Some(serde_json::json!({
        "grid": "per-cell cost factor: the cheapest heading the rover can stand in, NaN where none",
        "ours_cost": ours8.feasible.then_some(ours8.cost),
        "mcp_cost": number("mcp_cost"),
        "cost_ratio": ratio(&ours8, "mcp_cost"),
        "ours_ms": ours8_ms,
        "mcp_ms": number("mcp_ms"),
        "ours_expanded_cells": ours8.expanded_cells,
        "ours_end": ours8.cells.last().map(|&(r, c)| [r, c]),
        "mcp_end": peer.get("mcp_end"),
        "ours16_cost": ours16.feasible.then_some(ours16.cost),
        "mcp16_cost": number("mcp16_cost"),
        "cost_ratio16": ratio(&ours16, "mcp16_cost"),
        "ours16_ms": ours16_ms,
        "mcp16_ms": number("mcp16_ms"),
        "mcp16_skipped": peer.get("mcp16_skipped"),
        "lattice_feasible": lattice.feasible,
        "lattice_cost": lattice.feasible.then_some(lattice.cost),
        "lattice_cost_on_grid": lattice_on_grid,
        "lattice_expanded_states": lattice.expanded_states,
        "lattice_ms": lattice_ms,
        "cost_grid_ms": cost_grid_ms,
        "peer": peer.get("peer"),
    })))
}

/// Writes the cost grid and the request for the script, runs it and parses its JSON.
fn write_and_run(
    dir: &Path,
    python: &Path,
    cost: &[f32],
    geometry: &GridGeometry,
    start: (usize, usize),
    distance_m: f64,
) -> Result<serde_json::Value, PlanError> {
    let io_err = |e: std::io::Error| PlanError::Peer(format!("{}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(io_err)?;
    let bytes: Vec<u8> = cost.iter().flat_map(|c| c.to_le_bytes()).collect();
    std::fs::write(dir.join("cost.f32"), bytes).map_err(io_err)?;
    let spec = serde_json::json!({
        "rows": geometry.rows,
        "cols": geometry.cols,
        "cell_size_m": geometry.cell_size_m,
        "start": [start.0, start.1],
        "distance_m": distance_m,
    });
    std::fs::write(dir.join("spec.json"), spec.to_string()).map_err(io_err)?;
    let out = std::process::Command::new(python)
        .arg(mcp_script())
        .arg("--dir")
        .arg(dir)
        .output()
        .map_err(|e| PlanError::Peer(format!("{}: {e}", python.display())))?;
    if !out.status.success() {
        return Err(PlanError::Peer(format!(
            "{} {}: {} ({})",
            python.display(),
            mcp_script().display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    serde_json::from_slice(&out.stdout)
        .map_err(|e| PlanError::Peer(format!("peer output is not JSON: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_parse_and_reject_garbage() {
        assert_eq!(pair::<usize>("12, 7"), Some((12, 7)));
        assert_eq!(pair::<usize>("12"), None);
        assert_eq!(pair::<usize>("-1,3"), None);
        assert_eq!(pair::<f64>("1.5,-2e3"), Some((1.5, -2000.0)));
        assert_eq!(pair::<f64>("1,2,3"), None);
    }

    #[test]
    fn rover_toml_errors_name_the_key_or_field() {
        let p = Path::new("r.toml");
        let e = parse_rover("lenght_m = 2\n", p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.starts_with("--rover") && e.contains("lenght_m"), "{e}");
        let e = parse_rover("max_pitch_deg = 95.0\n", p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("max_pitch_deg"), "{e}");
        let e = parse_rover("length_m = \"long\"\n", p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("r.toml"), "{e}");
        let ok = parse_rover("width_m = 0.8\n", p).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(ok.width_m, 0.8);
    }
}
