//! How the lander rests on its legs at one site and yaw.
//!
//! Each pad rests on the highest ground under it (the pad-disc maximum of the DEM, sampled
//! bilinearly at the pad's centre). A rigid lander on hard ground comes to rest on the upper
//! convex hull of the pad points: the resting plane passes through three pads, has no pad point
//! above it, and its triangle holds the lander's centre. Where two such planes exist (the
//! centre on a shared edge: the lander can rock between them), the steeper one is taken.
//!
//! A leg's step is the height of its pad point above the footprint's fitted terrain plane: a
//! rock or a hole under that leg. The strain on a leg is |step| / `max_step_m` (the stroke the
//! leg can absorb): a leg is over-strained above 1.

// `LegStencil::rest_row` indexes row slices it has cut to one length and a leg array of four;
// no index comes from input values.
#![allow(clippy::indexing_slicing)]

use crate::hazard::LanderModel;

/// Most legs a model may have ([`LanderModel::validate`]).
pub const MAX_LEGS: usize = 8;

/// The lander at rest at one site and yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegContact {
    /// Tilt of the resting plane, degrees.
    pub tilt_deg: f64,
    /// Gradient of the resting plane, dz/deast and dz/dnorth.
    pub gradient: (f64, f64),
    /// Height of the resting plane under the lander's centre, m.
    pub plane_at_centre_m: f64,
    /// Largest leg strain, |step| / max_step_m.
    pub strain: f64,
    /// Each leg's step (pad point minus the terrain plane), m; the first `legs` are used.
    pub steps_m: [f64; MAX_LEGS],
    pub legs: usize,
}

impl LegContact {
    /// Whether the lander rests within its tilt limit with no leg over-strained.
    pub fn within_limits(&self, lander: &LanderModel) -> bool {
        self.tilt_deg <= lander.max_tilt_deg && self.strain <= 1.0
    }
}

/// The terrain planes of one grid row's cells ([`LegStencil::rest_row`]): height at each
/// centre and gradient (NaN where unknown).
#[derive(Debug, Clone, Copy)]
pub struct RowPlanes<'a> {
    pub centre_m: &'a [f32],
    pub gradient_east: &'a [f32],
    pub gradient_north: &'a [f32],
}

/// The terrain plane fitted over the footprint: height at the centre and gradient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TerrainPlane {
    pub centre_m: f64,
    pub gradient: (f64, f64),
}

/// Rests the lander at `yaw_rad` on pads whose heights `pad_height_m(east, north)` gives at
/// offsets from the centre (None: unknown ground under a pad, so no contact can be computed).
pub fn rest(
    lander: &LanderModel,
    yaw_rad: f64,
    terrain: &TerrainPlane,
    mut pad_height_m: impl FnMut(f64, f64) -> Option<f64>,
) -> Option<LegContact> {
    let legs = lander.leg_count.min(MAX_LEGS);
    let mut pts = [(0.0f64, 0.0f64, 0.0f64); MAX_LEGS];
    for (slot, (e, n)) in pts.iter_mut().zip(lander.leg_offsets_m(yaw_rad)) {
        let h = pad_height_m(e, n)?;
        if !h.is_finite() {
            return None;
        }
        *slot = (e, n, h);
    }
    let pts = pts.get(..legs)?;
    let mut steps_m = [0.0; MAX_LEGS];
    let mut strain = 0.0f64;
    for (step, &(e, n, h)) in steps_m.iter_mut().zip(pts) {
        *step = h - (terrain.centre_m + terrain.gradient.0 * e + terrain.gradient.1 * n);
        strain = strain.max(step.abs() / lander.max_step_m);
    }
    let (gradient, centre) = support_plane(pts).or_else(|| least_squares_plane(pts))?;
    Some(LegContact {
        tilt_deg: gradient.0.hypot(gradient.1).atan().to_degrees(),
        gradient,
        plane_at_centre_m: centre,
        strain,
        steps_m,
        legs,
    })
}

/// One leg of a [`LegStencil`]: the nearest cell's (row, col) offset, and the leg's exact
/// (east, north) offset, m.
pub type LegCell = (isize, isize, f64, f64);

/// The legs of every allowed yaw placed at the nearest cells, for the per-cell layer: yaws
/// that repeat modulo the legs' symmetry (360° / legs) are kept once.
#[derive(Debug, Clone, PartialEq)]
pub struct LegStencil {
    /// (yaw, per leg: (row offset, col offset, east offset m, north offset m)).
    yaws: Vec<(f64, Vec<LegCell>)>,
    /// For four legs, per yaw: the gradients of the planes through triangles 012, 023, 123
    /// and 130 as linear maps of the four pad heights (gx row, gy row).
    square: Vec<[[[f64; 4]; 2]; 4]>,
}

impl LegStencil {
    /// The stencil of `lander` on cells of `cell_m`.
    pub fn new(lander: &LanderModel, cell_m: f64) -> LegStencil {
        let period = 360.0 / lander.leg_count as f64;
        let mut seen: Vec<f64> = Vec::new();
        let mut yaws: Vec<(f64, Vec<LegCell>)> = Vec::new();
        for &yaw in &lander.yaw_deg {
            let reduced = yaw.rem_euclid(period);
            if seen.iter().any(|s| (s - reduced).abs() < 1e-9) {
                continue;
            }
            seen.push(reduced);
            let legs: Vec<LegCell> = lander
                .leg_offsets_m(yaw.to_radians())
                .map(|(e, n)| {
                    let (dc, dr) = ((e / cell_m).round(), (-n / cell_m).round());
                    (dr as isize, dc as isize, e, n)
                })
                .collect();
            yaws.push((yaw, legs));
        }
        let square = if lander.leg_count == 4 {
            yaws.iter().map(|(_, legs)| square_planes(legs)).collect()
        } else {
            Vec::new()
        };
        LegStencil { yaws, square }
    }

    /// (tan of the resting tilt, strain) at yaw `k` of [`LegStencil::yaws`] from the pads'
    /// heights, as [`quick_rest`] computes it, without a division for four legs.
    pub fn rest(
        &self,
        k: usize,
        lander: &LanderModel,
        terrain: &TerrainPlane,
        heights: &[f64],
    ) -> Option<(f64, f64)> {
        let (_, legs) = self.yaws.get(k)?;
        let (Some(planes), [h0, h1, h2, h3]) = (self.square.get(k), heights) else {
            let pts: Vec<(f64, f64, f64)> = legs
                .iter()
                .zip(heights)
                .map(|(&(_, _, e, n), &h)| (e, n, h))
                .collect();
            return quick_rest(lander, terrain, &pts);
        };
        let h = [*h0, *h1, *h2, *h3];
        let grad2 = |m: &[[f64; 4]; 2]| {
            let gx = m[0][0] * h[0] + m[0][1] * h[1] + m[0][2] * h[2] + m[0][3] * h[3];
            let gy = m[1][0] * h[0] + m[1][1] * h[1] + m[1][2] * h[2] + m[1][3] * h[3];
            gx * gx + gy * gy
        };
        // The higher diagonal carries the lander; it rocks between the two triangles on it.
        let (a, b) = if h[0] + h[2] >= h[1] + h[3] {
            (&planes[0], &planes[1])
        } else {
            (&planes[2], &planes[3])
        };
        let tan = grad2(a).max(grad2(b)).sqrt();
        let mut strain = 0.0f64;
        for (&(_, _, e, n), &hk) in legs.iter().zip(&h) {
            let step = hk - (terrain.centre_m + terrain.gradient.0 * e + terrain.gradient.1 * n);
            strain = strain.max(step.abs());
        }
        Some((tan, strain / lander.max_step_m))
    }

    /// [`LegStencil::rest`] for a whole grid row at once (four legs only; None otherwise):
    /// (tan of the resting tilt, strain) at yaw `k` for the cells of row `row`, with the pads
    /// at their nearest cells of `pad_height_m` and each cell's terrain plane from `plane`.
    /// NaN where a pad is unknown or off the grid. The same arithmetic as `rest`, on the pad
    /// heights relative to the cell's plane centre (the gradient does not change), in loops
    /// along the row that vectorise.
    ///
    /// Only the cells that `wanted` marks (one per column) need an answer: the columns are
    /// taken in blocks of [`ROW_BLOCK`], and a block with no marked cell is left NaN.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn rest_row(
        &self,
        k: usize,
        lander: &LanderModel,
        (pad_height_m, rows, cols): (&[f32], usize, usize),
        row: usize,
        plane: &RowPlanes<'_>,
        wanted: &[bool],
        out: (&mut [f64], &mut [f64]),
    ) -> Option<()> {
        let ((_, legs), planes) = (self.yaws.get(k)?, self.square.get(k)?);
        let [l0, l1, l2, l3] = legs.as_slice() else {
            return None;
        };
        let legs = [*l0, *l1, *l2, *l3];
        let (tan_out, strain_out) = out;
        let (tan_out, strain_out) = (tan_out.get_mut(..cols)?, strain_out.get_mut(..cols)?);
        tan_out.fill(f64::NAN);
        strain_out.fill(f64::NAN);
        // The columns whose four pads lie on the grid, and each pad's row slice there.
        let mut lo = 0usize;
        let mut hi = cols;
        for &(dr, dc, _, _) in &legs {
            let rr = row as isize + dr;
            if rr < 0 || rr >= rows as isize {
                return Some(());
            }
            lo = lo.max((-dc).max(0) as usize);
            hi = hi.min((cols as isize - dc.max(0)).max(0) as usize);
        }
        if hi <= lo {
            return Some(());
        }
        let len = hi - lo;
        let pad = |j: usize| -> Option<&[f32]> {
            let (dr, dc, _, _) = legs[j];
            let start = (row as isize + dr) as usize * cols + (lo as isize + dc) as usize;
            pad_height_m.get(start..start + len)
        };
        let pads = [pad(0)?, pad(1)?, pad(2)?, pad(3)?];
        let rows_in = RowSlices {
            pads,
            centre: plane.centre_m.get(lo..hi)?,
            gradient_east: plane.gradient_east.get(lo..hi)?,
            gradient_north: plane.gradient_north.get(lo..hi)?,
        };
        let wanted = wanted.get(lo..hi)?;
        let (tan_out, strain_out) = (&mut tan_out[lo..hi], &mut strain_out[lo..hi]);
        let square = SquareRest {
            planes: *planes,
            legs: legs.map(|(_, _, e, n)| (e, n)),
            inv_step: 1.0 / lander.max_step_m,
        };
        if len < ROW_BLOCK {
            square.cells::<0>(&rows_in, tan_out, strain_out);
            return Some(());
        }
        // Whole blocks only (a constant trip count, whole vectors): the last one ends at the
        // row's end and overlaps the one before (its cells get the same answer twice).
        let mut start = 0;
        while start < len {
            let start_here = start.min(len - ROW_BLOCK);
            let end = start_here + ROW_BLOCK;
            if wanted[start..end].contains(&true) {
                let block = rows_in.block(start_here, end);
                let (tan, strain) = (
                    &mut tan_out[start_here..end],
                    &mut strain_out[start_here..end],
                );
                square.cells::<ROW_BLOCK>(&block, tan, strain);
            }
            start = end;
        }
        Some(())
    }

    /// The yaws, with their legs' (row, col, east m, north m) offsets.
    pub fn yaws(&self) -> &[(f64, Vec<LegCell>)] {
        &self.yaws
    }
}

/// Columns per block of [`LegStencil::rest_row`].
pub const ROW_BLOCK: usize = 32;

/// The row slices [`LegStencil::rest_row`] reads, cut to the columns whose pads are on the
/// grid: the four pads' heights, and each cell's plane.
struct RowSlices<'a> {
    pads: [&'a [f32]; 4],
    centre: &'a [f32],
    gradient_east: &'a [f32],
    gradient_north: &'a [f32],
}

impl<'a> RowSlices<'a> {
    #[inline(always)]
    fn block(&self, start: usize, end: usize) -> RowSlices<'a> {
        RowSlices {
            pads: [
                &self.pads[0][start..end],
                &self.pads[1][start..end],
                &self.pads[2][start..end],
                &self.pads[3][start..end],
            ],
            centre: &self.centre[start..end],
            gradient_east: &self.gradient_east[start..end],
            gradient_north: &self.gradient_north[start..end],
        }
    }
}

/// One yaw of four legs for [`LegStencil::rest_row`].
struct SquareRest {
    planes: [[[f64; 4]; 2]; 4],
    /// Each leg's (east, north) offset, m.
    legs: [(f64, f64); 4],
    inv_step: f64,
}

impl SquareRest {
    /// (tan, strain) of the cells of `block` (all of it: `N` cells when `N` > 0).
    #[inline(always)]
    fn cells<const N: usize>(
        &self,
        block: &RowSlices<'_>,
        tan_out: &mut [f64],
        strain_out: &mut [f64],
    ) {
        let len = if N > 0 { N } else { tan_out.len() };
        // (Each slice cut by hand: `array::map` is not inlined, and the lengths would be lost.)
        let [p0, p1, p2, p3] = block.pads;
        let (p0, p1, p2, p3) = (&p0[..len], &p1[..len], &p2[..len], &p3[..len]);
        let centre = &block.centre[..len];
        let (ge, gn) = (&block.gradient_east[..len], &block.gradient_north[..len]);
        let (tan_out, strain_out) = (&mut tan_out[..len], &mut strain_out[..len]);
        let [a, b, c, d] = &self.planes;
        let grad2 = |m: &[[f64; 4]; 2], h: &[f64; 4]| {
            let gx = m[0][0] * h[0] + m[0][1] * h[1] + m[0][2] * h[2] + m[0][3] * h[3];
            let gy = m[1][0] * h[0] + m[1][1] * h[1] + m[1][2] * h[2] + m[1][3] * h[3];
            gx * gx + gy * gy
        };
        // The larger of two values that are not NaN where the answer is used (finite pads
        // give finite squares): `f64::max` without its NaN handling.
        let larger = |x: f64, y: f64| if x >= y { x } else { y };
        for i in 0..len {
            let c0 = f64::from(centre[i]);
            let h = [
                f64::from(p0[i]) - c0,
                f64::from(p1[i]) - c0,
                f64::from(p2[i]) - c0,
                f64::from(p3[i]) - c0,
            ];
            // The higher diagonal carries the lander; it rocks between its two triangles.
            let first = h[0] + h[2] >= h[1] + h[3];
            let (ta, tb) = (
                larger(grad2(a, &h), grad2(b, &h)),
                larger(grad2(c, &h), grad2(d, &h)),
            );
            let tan = if first { ta } else { tb }.sqrt();
            let (gx, gy) = (f64::from(ge[i]), f64::from(gn[i]));
            let mut strain = 0.0f64;
            for (hj, &(e, n)) in h.iter().zip(&self.legs) {
                let step = (hj - (gx * e + gy * n)).abs();
                strain = if step > strain { step } else { strain };
            }
            // An unknown pad or centre (NaN) leaves NaN in both. The heights come from f32,
            // so their sum is finite exactly when each is.
            let unknown = !(h[0] + h[1] + h[2] + h[3]).is_finite();
            tan_out[i] = if unknown { f64::NAN } else { tan };
            strain_out[i] = if unknown {
                f64::NAN
            } else {
                strain * self.inv_step
            };
        }
    }
}

/// The gradient maps of the planes through legs 012, 023, 123, 130 (see [`LegStencil`]).
fn square_planes(legs: &[LegCell]) -> [[[f64; 4]; 2]; 4] {
    let mut out = [[[0.0; 4]; 2]; 4];
    for (slot, tri) in out
        .iter_mut()
        .zip([[0usize, 1, 2], [0, 2, 3], [1, 2, 3], [1, 3, 0]])
    {
        let [gx_row, gy_row] = slot;
        for (leg, (gx_out, gy_out)) in gx_row.iter_mut().zip(gy_row.iter_mut()).enumerate() {
            // The gradient is linear in the heights: its column for a leg is the gradient
            // with that leg at height 1 and the others at 0.
            let p = |i: usize| {
                let (_, _, e, n) = legs.get(i).copied().unwrap_or((0, 0, 0.0, 0.0));
                (e, n, if i == leg { 1.0 } else { 0.0 })
            };
            if let Some(((gx, gy), _)) = plane_through(p(tri[0]), p(tri[1]), p(tri[2])) {
                *gx_out = gx;
                *gy_out = gy;
            }
        }
    }
    out
}

/// The quick form of [`rest`] for the layer: (tan of the resting tilt, strain) on pad points
/// given as (east, north, height) offsets.
pub fn quick_rest(
    lander: &LanderModel,
    terrain: &TerrainPlane,
    pts: &[(f64, f64, f64)],
) -> Option<(f64, f64)> {
    let mut strain = 0.0f64;
    for &(e, n, h) in pts {
        let step = h - (terrain.centre_m + terrain.gradient.0 * e + terrain.gradient.1 * n);
        strain = strain.max(step.abs());
    }
    let gradient = match pts {
        [a, b, c] => plane_through(*a, *b, *c)?.0,
        [p0, p1, p2, p3] => {
            // A square of legs rests on the higher diagonal and rocks between the two
            // triangles on it (the centre is on that diagonal): the steeper one counts.
            let (x, y) = if p0.2 + p2.2 >= p1.2 + p3.2 {
                (plane_through(*p0, *p1, *p2)?, plane_through(*p0, *p2, *p3)?)
            } else {
                (plane_through(*p1, *p2, *p3)?, plane_through(*p1, *p3, *p0)?)
            };
            if x.0.0 * x.0.0 + x.0.1 * x.0.1 >= y.0.0 * y.0.0 + y.0.1 * y.0.1 {
                x.0
            } else {
                y.0
            }
        }
        _ => support_plane(pts).or_else(|| least_squares_plane(pts))?.0,
    };
    Some((
        (gradient.0 * gradient.0 + gradient.1 * gradient.1).sqrt(),
        strain / lander.max_step_m,
    ))
}

/// The steepest plane through three pad points with no pad above it and the centre (0, 0) in
/// its triangle: (gradient, height at the centre).
fn support_plane(pts: &[(f64, f64, f64)]) -> Option<((f64, f64), f64)> {
    let n = pts.len();
    let scale = pts
        .iter()
        .fold(0.0f64, |m, p| m.max(p.0.abs()).max(p.1.abs()));
    let tol = 1e-9 * scale.max(1.0);
    let mut best: Option<((f64, f64), f64)> = None;
    for i in 0..n {
        for j in i + 1..n {
            for k in j + 1..n {
                let (Some(&a), Some(&b), Some(&c)) = (pts.get(i), pts.get(j), pts.get(k)) else {
                    continue;
                };
                let Some(plane) = plane_through(a, b, c) else {
                    continue;
                };
                if !contains_origin(a, b, c, tol) {
                    continue;
                }
                let height = |p: &(f64, f64, f64)| plane.1 + plane.0.0 * p.0 + plane.0.1 * p.1;
                if pts.iter().any(|p| p.2 > height(p) + 1e-9) {
                    continue;
                }
                let steeper = best.is_none_or(|(g, _)| plane.0.0.hypot(plane.0.1) > g.0.hypot(g.1));
                if steeper {
                    best = Some(plane);
                }
            }
        }
    }
    best
}

/// The plane z = c + gx·e + gy·n through three points (None when they are collinear in plan).
fn plane_through(
    a: (f64, f64, f64),
    b: (f64, f64, f64),
    c: (f64, f64, f64),
) -> Option<((f64, f64), f64)> {
    let (ux, uy, uz) = (b.0 - a.0, b.1 - a.1, b.2 - a.2);
    let (vx, vy, vz) = (c.0 - a.0, c.1 - a.1, c.2 - a.2);
    let det = ux * vy - uy * vx;
    if det.abs() < 1e-12 {
        return None;
    }
    let gx = (uz * vy - uy * vz) / det;
    let gy = (ux * vz - uz * vx) / det;
    let c0 = a.2 - gx * a.0 - gy * a.1;
    Some(((gx, gy), c0))
}

/// Whether (0, 0) lies in the plan triangle abc (edges included, within `tol`).
fn contains_origin(a: (f64, f64, f64), b: (f64, f64, f64), c: (f64, f64, f64), tol: f64) -> bool {
    let edge = |p: (f64, f64, f64), q: (f64, f64, f64)| (q.0 - p.0) * (-p.1) - (q.1 - p.1) * (-p.0);
    let (d1, d2, d3) = (edge(a, b), edge(b, c), edge(c, a));
    let scale = tol * 10.0;
    let neg = d1 < -scale || d2 < -scale || d3 < -scale;
    let pos = d1 > scale || d2 > scale || d3 > scale;
    !(neg && pos)
}

/// Least-squares plane through the pad points (a fallback that a valid lander never needs).
fn least_squares_plane(pts: &[(f64, f64, f64)]) -> Option<((f64, f64), f64)> {
    let n = pts.len() as f64;
    let (me, mn, mz) = pts.iter().fold((0.0, 0.0, 0.0), |s, p| {
        (s.0 + p.0 / n, s.1 + p.1 / n, s.2 + p.2 / n)
    });
    let (mut see, mut snn, mut sen, mut sez, mut snz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in pts {
        let (e, no, z) = (p.0 - me, p.1 - mn, p.2 - mz);
        see += e * e;
        snn += no * no;
        sen += e * no;
        sez += e * z;
        snz += no * z;
    }
    let det = see * snn - sen * sen;
    if det.abs() < 1e-12 {
        return None;
    }
    let gx = (sez * snn - snz * sen) / det;
    let gy = (snz * see - sez * sen) / det;
    Some(((gx, gy), mz - gx * me - gy * mn))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat() -> TerrainPlane {
        TerrainPlane {
            centre_m: 0.0,
            gradient: (0.0, 0.0),
        }
    }

    #[test]
    fn on_a_plane_the_lander_takes_its_tilt_and_no_strain() {
        let lander = LanderModel::default();
        let terrain = TerrainPlane {
            centre_m: 3.0,
            gradient: (0.1, 0.0),
        };
        let c = rest(&lander, 0.3, &terrain, |e, _| Some(3.0 + 0.1 * e)).unwrap();
        assert!((c.tilt_deg - 0.1f64.atan().to_degrees()).abs() < 1e-9);
        assert!(c.strain < 1e-9);
        assert!((c.plane_at_centre_m - 3.0).abs() < 1e-9);
    }

    #[test]
    fn a_rock_under_one_leg_tilts_and_strains() {
        let lander = LanderModel::default(); // 4 legs at 2 m, max step 0.2 m
        // A 0.3 m rock under the first leg (east at yaw 0).
        let c = rest(&lander, 0.0, &flat(), |e, _| {
            Some(if e > 1.5 { 0.3 } else { 0.0 })
        })
        .unwrap();
        assert!((c.strain - 1.5).abs() < 1e-9, "{}", c.strain);
        assert!(!c.within_limits(&lander));
        // It rests on the rock and two neighbours: 0.3 m over 2 m on the diagonal plane.
        assert!(c.tilt_deg > 4.0, "{}", c.tilt_deg);
        // Yawed by 45 degrees, the legs straddle the rock.
        let c = rest(&lander, 45f64.to_radians(), &flat(), |e, n| {
            Some(if e > 1.5 && n.abs() < 0.3 { 0.3 } else { 0.0 })
        })
        .unwrap();
        assert!(c.strain < 1e-9 && c.tilt_deg < 1e-9);
    }

    #[test]
    fn the_quick_form_agrees_with_the_exact_one() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for legs in [3usize, 4, 5, 6] {
            let lander = LanderModel {
                leg_count: legs,
                ..LanderModel::default()
            };
            for _ in 0..200 {
                let yaw: f64 = rng.random_range(0.0..6.3);
                let hs: Vec<f64> = (0..legs).map(|_| rng.random_range(-0.3..0.3)).collect();
                let terrain = TerrainPlane {
                    centre_m: rng.random_range(-0.1..0.1),
                    gradient: (rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1)),
                };
                let offsets: Vec<(f64, f64)> = lander.leg_offsets_m(yaw).collect();
                let mut k = 0;
                let exact = rest(&lander, yaw, &terrain, |_, _| {
                    k += 1;
                    Some(hs[k - 1])
                })
                .unwrap();
                let pts: Vec<(f64, f64, f64)> = offsets
                    .iter()
                    .zip(&hs)
                    .map(|(&(e, n), &h)| (e, n, h))
                    .collect();
                let (tan, strain) = quick_rest(&lander, &terrain, &pts).unwrap();
                assert!(
                    (tan.atan().to_degrees() - exact.tilt_deg).abs() < 1e-9,
                    "{legs}"
                );
                assert!((strain - exact.strain).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn three_legs_rest_on_their_own_plane_and_unknown_ground_is_none() {
        let lander = LanderModel {
            leg_count: 3,
            ..LanderModel::default()
        };
        let c = rest(&lander, 0.0, &flat(), |_, n| Some(0.05 * n)).unwrap();
        assert!((c.gradient.1 - 0.05).abs() < 1e-9 && c.gradient.0.abs() < 1e-9);
        assert!(rest(&lander, 0.0, &flat(), |_, _| None).is_none());
        assert!(rest(&lander, 0.0, &flat(), |_, _| Some(f64::NAN)).is_none());
    }

    #[allow(clippy::too_many_arguments)]
    /// `LegStencil::rest_row` as first written: [`LegStencil::rest`] for a whole grid row at once (four legs only; None otherwise):
    /// (tan of the resting tilt, strain) at yaw `k` for every cell of row `row`, with the pads
    /// at their nearest cells of `pad_height_m` and each cell's terrain plane from `plane`.
    /// NaN where a pad is unknown or off the grid. The same arithmetic as `rest`, on the pad
    /// heights relative to the cell's plane centre (the gradient does not change), in loops
    /// along the row that vectorise.
    fn reference_rest_row(
        stencil: &LegStencil,
        k: usize,
        lander: &LanderModel,
        (pad_height_m, rows, cols): (&[f32], usize, usize),
        row: usize,
        plane: &RowPlanes<'_>,
        out: (&mut [f64], &mut [f64]),
    ) -> Option<()> {
        let ((_, legs), planes) = (stencil.yaws.get(k)?, stencil.square.get(k)?);
        let [l0, l1, l2, l3] = legs.as_slice() else {
            return None;
        };
        let legs = [*l0, *l1, *l2, *l3];
        let (tan_out, strain_out) = out;
        let (tan_out, strain_out) = (tan_out.get_mut(..cols)?, strain_out.get_mut(..cols)?);
        tan_out.fill(f64::NAN);
        strain_out.fill(f64::NAN);
        // The columns whose four pads lie on the grid, and each pad's row slice there.
        let mut lo = 0usize;
        let mut hi = cols;
        for &(dr, dc, _, _) in &legs {
            let rr = row as isize + dr;
            if rr < 0 || rr >= rows as isize {
                return Some(());
            }
            lo = lo.max((-dc).max(0) as usize);
            hi = hi.min((cols as isize - dc.max(0)).max(0) as usize);
        }
        if hi <= lo {
            return Some(());
        }
        let len = hi - lo;
        let pad = |j: usize| -> Option<&[f32]> {
            let (dr, dc, _, _) = legs[j];
            let start = (row as isize + dr) as usize * cols + (lo as isize + dc) as usize;
            pad_height_m.get(start..start + len)
        };
        let (p0, p1, p2, p3) = (pad(0)?, pad(1)?, pad(2)?, pad(3)?);
        let centre = plane.centre_m.get(lo..hi)?;
        let (ge, gn) = (
            plane.gradient_east.get(lo..hi)?,
            plane.gradient_north.get(lo..hi)?,
        );
        let (tan_out, strain_out) = (&mut tan_out[lo..hi], &mut strain_out[lo..hi]);
        let inv_step = 1.0 / lander.max_step_m;
        let [a, b, c, d] = planes;
        let grad2 = |m: &[[f64; 4]; 2], h: &[f64; 4]| {
            let gx = m[0][0] * h[0] + m[0][1] * h[1] + m[0][2] * h[2] + m[0][3] * h[3];
            let gy = m[1][0] * h[0] + m[1][1] * h[1] + m[1][2] * h[2] + m[1][3] * h[3];
            gx * gx + gy * gy
        };
        for i in 0..len {
            let c0 = f64::from(centre[i]);
            let h = [
                f64::from(p0[i]) - c0,
                f64::from(p1[i]) - c0,
                f64::from(p2[i]) - c0,
                f64::from(p3[i]) - c0,
            ];
            // The higher diagonal carries the lander; it rocks between its two triangles.
            let first = h[0] + h[2] >= h[1] + h[3];
            let (ta, tb) = (
                grad2(a, &h).max(grad2(b, &h)),
                grad2(c, &h).max(grad2(d, &h)),
            );
            let tan = if first { ta } else { tb }.sqrt();
            let (gx, gy) = (f64::from(ge[i]), f64::from(gn[i]));
            let mut strain = 0.0f64;
            for (hj, &(_, _, e, n)) in h.iter().zip(&legs) {
                let step = (hj - (gx * e + gy * n)).abs();
                strain = if step > strain { step } else { strain };
            }
            // An unknown pad (NaN) leaves NaN in both.
            let unknown = !h.iter().all(|v| v.is_finite());
            tan_out[i] = if unknown { f64::NAN } else { tan };
            strain_out[i] = if unknown { f64::NAN } else { strain * inv_step };
        }
        Some(())
    }

    #[test]
    fn the_row_form_matches_its_first_form() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let (rows, cols) = (40usize, 150usize);
        for (yaw, radius) in [(0.0, 2.0), (15.0, 2.0), (37.0, 1.3), (75.0, 3.1)] {
            let lander = LanderModel {
                yaw_deg: vec![yaw],
                footprint_radius_m: radius,
                ..LanderModel::default()
            };
            let stencil = LegStencil::new(&lander, 0.25);
            let noise = |rng: &mut rand_chacha::ChaCha8Rng, p: f64, scale: f32| -> Vec<f32> {
                (0..rows * cols)
                    .map(|_| {
                        if rng.random_bool(p) {
                            f32::NAN
                        } else {
                            rng.random_range(-scale..scale)
                        }
                    })
                    .collect()
            };
            let pads = noise(&mut rng, 0.01, 0.4);
            let centre = noise(&mut rng, 0.01, 0.2);
            let ge = noise(&mut rng, 0.0, 0.2);
            let gn = noise(&mut rng, 0.0, 0.2);
            for row in 0..rows {
                let span = row * cols..(row + 1) * cols;
                let plane = RowPlanes {
                    centre_m: &centre[span.clone()],
                    gradient_east: &ge[span.clone()],
                    gradient_north: &gn[span],
                };
                let wanted: Vec<bool> = (0..cols).map(|c| (c / 40 + row) % 3 != 0).collect();
                let (mut t0, mut s0) = (vec![0.0; cols], vec![0.0; cols]);
                let (mut t1, mut s1) = (vec![0.0; cols], vec![0.0; cols]);
                let pads = (pads.as_slice(), rows, cols);
                reference_rest_row(&stencil, 0, &lander, pads, row, &plane, (&mut t0, &mut s0))
                    .unwrap();
                stencil
                    .rest_row(0, &lander, pads, row, &plane, &wanted, (&mut t1, &mut s1))
                    .unwrap();
                for c in (0..cols).filter(|&c| wanted[c]) {
                    let same =
                        |x: f64, y: f64| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan());
                    assert!(same(t0[c], t1[c]) && same(s0[c], s1[c]), "{row} {c}");
                }
            }
        }
    }
}
