//! Egress planning against flat ground, bowls, holes, bad input, the brute force and the
//! independent path checker.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::terrain::GridGeometry;

fn grid(rows: usize, cols: usize, cell: f64) -> GridGeometry {
    GridGeometry::new(1000.0, 2000.0, cell, rows, cols).unwrap_or_else(|e| panic!("{e}"))
}

/// Elevations from a function of (east, north) relative to cell (row0, col0), m.
fn dem(g: &GridGeometry, centre: (usize, usize), f: impl Fn(f64, f64) -> f64) -> Vec<f32> {
    let mut z = Vec::with_capacity(g.len());
    for r in 0..g.rows {
        for c in 0..g.cols {
            let e = (c as f64 - centre.1 as f64) * g.cell_size_m;
            let n = (centre.0 as f64 - r as f64) * g.cell_size_m;
            z.push(f(e, n) as f32);
        }
    }
    z
}

fn request(distance_m: f64) -> EgressRequest {
    EgressRequest {
        distance_m,
        ..EgressRequest::default()
    }
}

fn plan(z: &[f32], g: &GridGeometry, start: (usize, usize), req: &EgressRequest) -> EgressPlan {
    plan_egress(z, g, &RoverModel::default(), start, req).unwrap_or_else(|e| panic!("{e}"))
}

fn view<'a>(z: &'a [f32], g: &GridGeometry) -> DemView<'a> {
    DemView {
        z,
        rows: g.rows,
        cols: g.cols,
        cell_m: g.cell_size_m,
    }
}

/// Checks a feasible plan: re-traversable by the reference model, its cost and length
/// consistent, its end far enough.
fn assert_sound(z: &[f32], g: &GridGeometry, rover: &RoverModel, p: &EgressPlan, distance_m: f64) {
    assert!(p.feasible, "{:?}", p.reason);
    let cost = check_path(&view(z, g), rover, &p.path).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        (cost - p.cost).abs() <= 1e-3 * (1.0 + cost),
        "{cost} vs {}",
        p.cost
    );
    assert!(p.cost + 1e-6 >= p.length_m);
    assert!(p.end_distance_m >= distance_m - 1e-9);
    let (first, last) = (p.path.first(), p.path.last());
    let (Some(first), Some(last)) = (first, last) else {
        panic!("empty path")
    };
    assert_eq!(
        p.waypoints_m.first(),
        Some(&g.cell_centre(first.row, first.col))
    );
    assert_eq!(
        p.waypoints_m.last(),
        Some(&g.cell_centre(last.row, last.col))
    );
}

#[test]
fn flat_ground_goes_straight_out() {
    let g = grid(241, 241, 0.5);
    let z = dem(&g, (120, 120), |_, _| 5.0);
    let p = plan(&z, &g, (120, 120), &request(50.0));
    assert_sound(&z, &g, &RoverModel::default(), &p, 50.0);
    assert!(p.length_m <= 50.0 * 1.03, "{}", p.length_m);
    assert!((p.cost - p.length_m).abs() < 0.01);
    assert!(p.expanded_states < 5_000, "{}", p.expanded_states);
    assert!(p.waypoints_m.len() <= 3, "{:?}", p.waypoints_m);
}

/// A tilted plane with bumps, some too steep, sometimes a few holes.
fn random_dem(rng: &mut ChaCha8Rng, g: &GridGeometry) -> Vec<f32> {
    let slope = rng.random_range(0.0..0.45f64);
    let dir = rng.random_range(0.0..std::f64::consts::TAU);
    let bumps: Vec<(f64, f64, f64, f64)> = (0..rng.random_range(3..25))
        .map(|_| {
            (
                rng.random_range(0.0..g.cols as f64),
                rng.random_range(0.0..g.rows as f64),
                rng.random_range(-1.2..1.5f64),
                rng.random_range(0.8..4.0f64),
            )
        })
        .collect();
    let holes = rng.random_bool(0.3);
    let mut z = Vec::with_capacity(g.len());
    for r in 0..g.rows {
        for c in 0..g.cols {
            let (x, y) = (c as f64, r as f64);
            let mut h = slope * g.cell_size_m * (x * dir.cos() - y * dir.sin());
            for &(bx, by, height, radius) in &bumps {
                let d2 = ((x - bx).powi(2) + (y - by).powi(2)) / (radius * radius);
                h += height * (-d2).exp();
            }
            let hole = holes && (r * 7 + c * 13) % 31 == 0 && (r, c) != (g.rows / 2, g.cols / 2);
            z.push(if hole { f32::NAN } else { h as f32 });
        }
    }
    z
}

#[test]
fn the_planner_finds_a_path_exactly_when_the_brute_force_does() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (mut feasible, mut infeasible) = (0, 0);
    for case in 0..120 {
        let cell = [0.5, 0.5, 0.3, 1.0][case % 4];
        let g = grid(40, 40, cell);
        let z = random_dem(&mut rng, &g);
        let start = (20, 20);
        let mut req = request(15.0 * cell);
        if case % 5 == 4 {
            let (e0, n0) = g.cell_centre(20, 20);
            let bearing = rng.random_range(0.0..std::f64::consts::TAU);
            let r = rng.random_range(5.0..30.0) * cell;
            req.objective_m = Some((e0 + r * bearing.cos(), n0 + r * bearing.sin()));
        }
        let rover = if case % 7 == 3 {
            // Turning moves of several lattice steps.
            RoverModel {
                min_turning_radius_m: 2.5,
                max_step_m: 0.3,
                ..RoverModel::default()
            }
        } else {
            RoverModel::default()
        };
        let p = plan_egress(&z, &g, &rover, start, &req).unwrap_or_else(|e| panic!("{e}"));
        let brute = egress_exists_brute_force(&z, &g, &rover, start, &req)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.feasible, brute, "case {case}: {:?}", p.reason);
        if p.feasible {
            feasible += 1;
            assert_sound(
                &z,
                &g,
                &rover,
                &p,
                if req.objective_m.is_some() {
                    0.0
                } else {
                    req.distance_m
                },
            );
        } else {
            infeasible += 1;
            assert!(p.reason.is_some());
        }
    }
    assert!(
        feasible >= 25 && infeasible >= 25,
        "{feasible} feasible, {infeasible} not"
    );
}

/// A bowl of radius 10 m centred on the start whose wall rises `wall_slope` per metre from
/// 4 m out to 9 m, then a flat rim; optionally a 3 m wide ramp to the east of gentle slope.
fn bowl(g: &GridGeometry, centre: (usize, usize), wall_slope: f64, ramp: bool) -> Vec<f32> {
    dem(g, centre, |e, n| {
        let r = e.hypot(n);
        let wall = (r.clamp(4.0, 9.0) - 4.0) * wall_slope;
        if ramp && e > 0.0 && n.abs() < 1.5 {
            (r.clamp(4.0, 9.0) - 4.0) * 0.15
        } else {
            wall
        }
    })
}

#[test]
fn a_bowl_with_steep_walls_is_refused_and_a_ramp_lets_the_rover_out() {
    let g = grid(81, 81, 0.5);
    let c = (40, 40);
    let closed = bowl(&g, c, 0.8, false);
    let p = plan(&closed, &g, c, &request(15.0));
    assert!(!p.feasible);
    let reason = p.reason.unwrap_or_default();
    assert!(
        reason.contains("reaches") && reason.contains("pitch"),
        "{reason}"
    );
    assert!(
        !egress_exists_brute_force(&closed, &g, &RoverModel::default(), c, &request(15.0))
            .unwrap_or(true)
    );

    let open = bowl(&g, c, 0.8, true);
    let p = plan(&open, &g, c, &request(15.0));
    assert_sound(&open, &g, &RoverModel::default(), &p, 15.0);
    // It leaves the bowl through the ramp: every state between 4 and 9 m out is on it.
    for s in &p.path {
        let (e, n) = ((s.col as f64 - 40.0) * 0.5, (40.0 - s.row as f64) * 0.5);
        if (4.5..8.5).contains(&e.hypot(n)) {
            assert!(e > 0.0 && n.abs() < 1.5, "({e}, {n}) is off the ramp");
        }
    }
}

#[test]
fn holes_are_avoided_and_starts_on_holes_or_off_the_grid_are_errors() {
    let g = grid(60, 60, 0.5);
    let start = (30, 10);
    // A wall of nodata across the map at column 20 with a gap at rows 48..53.
    let mut z = dem(&g, start, |e, n| 0.02 * e + 0.01 * n);
    for r in 0..60 {
        if !(48..53).contains(&r)
            && let Some(v) = z.get_mut(r * 60 + 20)
        {
            *v = f32::NAN;
        }
    }
    let p = plan(&z, &g, start, &request(20.0));
    assert_sound(&z, &g, &RoverModel::default(), &p, 20.0);
    // The goal lies east of the wall: the path crosses it, through the gap.
    assert!(p.path.last().is_some_and(|s| s.col > 20));
    for pair in p.path.windows(2) {
        if let [a, b] = pair
            && a.col <= 20
            && b.col >= 20
        {
            assert!(
                (47..=53).contains(&a.row) && (47..=53).contains(&b.row),
                "{a:?} {b:?}"
            );
        }
    }

    let rover = RoverModel::default();
    let err = |start| plan_egress(&z, &g, &rover, start, &request(20.0)).err();
    assert_eq!(
        err((0, 20)),
        Some(EgressError::StartUnknown { row: 0, col: 20 })
    );
    assert!(matches!(
        err((60, 3)),
        Some(EgressError::StartOffGrid { .. })
    ));
    assert!(matches!(
        plan_egress(&z, &g, &rover, start, &request(f64::NAN)),
        Err(EgressError::BadDistance(_))
    ));
    assert!(matches!(
        plan_egress(&z, &g, &rover, start, &request(-1.0)),
        Err(EgressError::BadDistance(_))
    ));
    assert!(matches!(
        plan_egress(&z[1..], &g, &rover, start, &request(1.0)),
        Err(EgressError::DemLength { .. })
    ));
    let bad_rover = RoverModel {
        max_roll_deg: 95.0,
        ..RoverModel::default()
    };
    assert!(matches!(
        plan_egress(&z, &g, &bad_rover, start, &request(1.0)),
        Err(EgressError::Rover(_))
    ));
    let objective = EgressRequest {
        objective_m: Some((f64::INFINITY, 0.0)),
        ..request(1.0)
    };
    assert!(matches!(
        plan_egress(&z, &g, &rover, start, &objective),
        Err(EgressError::BadObjective(..))
    ));
}

#[test]
fn a_rover_that_cannot_move_gets_a_reason() {
    let g = grid(50, 50, 0.5);
    let steep = dem(&g, (25, 25), |e, n| 0.6 * e + 0.6 * n);
    let p = plan(&steep, &g, (25, 25), &request(10.0));
    assert!(!p.feasible);
    let reason = p.reason.unwrap_or_default();
    assert!(
        reason.contains("cannot stand") && reason.contains("pitch"),
        "{reason}"
    );

    let small = plan(&steep, &g, (25, 25), &request(100.0));
    assert!(
        small
            .reason
            .unwrap_or_default()
            .contains("no cell of the 50 x 50 map")
    );

    let flat = dem(&g, (25, 25), |_, _| 0.0);
    let zero = plan(&steep, &g, (25, 25), &request(0.0));
    assert!(zero.feasible && zero.length_m == 0.0);
    let budget = EgressRequest {
        max_expansions: Some(10),
        ..request(10.0)
    };
    let cut = plan(&flat, &g, (25, 25), &budget);
    assert!(!cut.feasible && cut.reason.unwrap_or_default().contains("max_expansions"));
}

#[test]
fn an_objective_steers_the_egress() {
    let g = grid(121, 121, 0.5);
    let c = (60, 60);
    let z = dem(&g, c, |e, n| 0.3 * (e * 0.2).sin() + 0.2 * (n * 0.15).cos());
    let (e0, n0) = g.cell_centre(c.0, c.1);
    // Far objective to the south-west: the path ends in the ±30° sector at >= 20 m.
    let far = EgressRequest {
        objective_m: Some((e0 - 100.0, n0 - 100.0)),
        ..request(20.0)
    };
    let p = plan(&z, &g, c, &far);
    assert_sound(&z, &g, &RoverModel::default(), &p, 20.0);
    let end = p.waypoints_m.last().copied().unwrap_or_default();
    let bearing = (end.1 - n0).atan2(end.0 - e0);
    let angle = lattice::angle_between(bearing, (-1.0f64).atan2(-1.0)).to_degrees();
    assert!(angle <= OBJECTIVE_HALF_ANGLE_DEG + 1e-9, "{angle}");
    // A near objective is reached itself.
    let near = EgressRequest {
        objective_m: Some((e0 + 6.0, n0 + 3.0)),
        ..request(20.0)
    };
    let p = plan(&z, &g, c, &near);
    assert_sound(&z, &g, &RoverModel::default(), &p, 0.0);
    assert_eq!(
        p.waypoints_m.last().and_then(|&(e, n)| g.cell_of(e, n)),
        g.cell_of(e0 + 6.0, n0 + 3.0)
    );
}

#[test]
fn a_planner_answers_repeated_requests_as_fresh_ones() {
    let g = grid(90, 90, 0.5);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let z = random_dem(&mut rng, &g);
    let rover = RoverModel::default();
    let mut planner = Planner::new(&z, &g, &rover).unwrap_or_else(|e| panic!("{e}"));
    for start in [(45, 45), (20, 60), (45, 45), (70, 10)] {
        if z.get(start.0 * 90 + start.1).is_some_and(|v| v.is_nan()) {
            continue;
        }
        let again = planner
            .plan(start, &request(12.0))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(again, plan(&z, &g, start, &request(12.0)));
    }
}

#[test]
fn the_isotropic_relaxation_is_a_lower_bound_of_the_lattice_path() {
    let g = grid(101, 101, 0.5);
    let z = dem(&g, (50, 50), |e, n| {
        0.8 * (e * 0.3).sin() * (n * 0.25).cos() + 0.05 * e
    });
    let rover = RoverModel::default();
    let planner = Planner::new(&z, &g, &rover).unwrap_or_else(|e| panic!("{e}"));
    let costs = planner.cost_grid();
    assert!(costs.iter().all(|c| c.is_nan() || (1.0..=3.0).contains(c)));
    let iso = plan_on_cost_grid(&costs, &g, (50, 50), 20.0, Connectivity::Sixteen)
        .unwrap_or_else(|e| panic!("{e}"));
    let lattice = plan(&z, &g, (50, 50), &request(20.0));
    assert!(iso.feasible && lattice.feasible);
    let cells: Vec<(usize, usize)> = lattice.path.iter().map(|s| (s.row, s.col)).collect();
    let on_grid = path_cost_on_grid(&costs, &g, &cells).unwrap_or(f64::NAN);
    assert!(iso.cost <= on_grid + 1e-9, "{} > {on_grid}", iso.cost);
    let back = path_cost_on_grid(&costs, &g, &iso.cells).unwrap_or(f64::NAN);
    assert!((back - iso.cost).abs() < 1e-9, "{back} vs {}", iso.cost);
    let eight = plan_on_cost_grid(&costs, &g, (50, 50), 20.0, Connectivity::Eight)
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        eight.cost + 1e-9 >= iso.cost,
        "16 directions are a superset of 8"
    );
    let flat = vec![1.0f32; g.len()];
    for connectivity in [Connectivity::Eight, Connectivity::Sixteen] {
        let straight = plan_on_cost_grid(&flat, &g, (50, 50), 20.0, connectivity)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!((straight.cost - 20.0).abs() < 1e-9 && (straight.length_m - 20.0).abs() < 1e-9);
    }
}

#[test]
fn a_weighted_search_decides_the_same_and_stays_within_its_bound() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let rover = RoverModel::default();
    for _ in 0..30 {
        let g = grid(40, 40, 0.5);
        let z = random_dem(&mut rng, &g);
        let exact = plan(&z, &g, (20, 20), &request(7.5));
        let mut planner = Planner::new(&z, &g, &rover).unwrap_or_else(|e| panic!("{e}"));
        planner
            .set_heuristic_weight(1.5)
            .unwrap_or_else(|e| panic!("{e}"));
        let weighted = planner
            .plan((20, 20), &request(7.5))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(weighted.feasible, exact.feasible);
        if exact.feasible {
            assert_sound(&z, &g, &rover, &weighted, 7.5);
            assert!(weighted.cost >= exact.cost - 1e-6);
            assert!(weighted.cost <= 1.5 * exact.cost + 1e-6);
        }
        for bad in [0.5, f64::NAN] {
            assert!(matches!(
                planner.set_heuristic_weight(bad),
                Err(EgressError::BadHeuristicWeight(_))
            ));
        }
    }
}

#[test]
fn every_lower_bound_gives_the_cheapest_path_and_the_lattice_one_searches_least() {
    use super::egress::Bound;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let rover = RoverModel::default();
    let mut fewer = 0;
    for case in 0..20 {
        let g = grid(48, 48, 0.5);
        let z = random_dem(&mut rng, &g);
        let mut planner = Planner::new(&z, &g, &rover).unwrap_or_else(|e| panic!("{e}"));
        let mut run = |bound| {
            planner.set_bound(bound);
            planner
                .plan((24, 24), &request(9.0))
                .unwrap_or_else(|e| panic!("{e}"))
        };
        let (dijkstra, straight, lattice) =
            (run(Bound::Zero), run(Bound::Straight), run(Bound::Lattice));
        assert_eq!(straight.feasible, dijkstra.feasible, "case {case}");
        assert_eq!(lattice.feasible, dijkstra.feasible, "case {case}");
        if dijkstra.feasible {
            // Costs are sums of whole units, so the cheapest is the same to the last one.
            assert_eq!(straight.cost, dijkstra.cost, "case {case}");
            assert_eq!(lattice.cost, dijkstra.cost, "case {case}");
            assert!(lattice.expanded_states <= straight.expanded_states);
            fewer += usize::from(lattice.expanded_states < straight.expanded_states);
        }
    }
    assert!(fewer > 5, "{fewer}");
}
