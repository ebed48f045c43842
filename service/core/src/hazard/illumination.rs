//! Sunlight on the DEM: cast shadows, and the solar power a lander's panel takes in at a yaw.
//!
//! # Shadows
//!
//! A cell is in shadow when terrain toward the sun rises above the ray from the cell to the
//! sun. [`shadows`] finds that in O(N) by horizon propagation: H(i), the highest
//! `z(p) − d(i, p)·tan(elevation)` over the points p toward the sun, obeys
//! `H(i) = max(z(i), H(p₁) − d₁·tan(elevation))`, where p₁ is the point where the ray first
//! crosses the next row or column line toward the sun, d₁ away; H(p₁) is interpolated linearly
//! between the two cells on that line. Lines are swept from the sun's side so that p₁ is
//! always known. The cell is lit when H(i) ≤ z(i) + [`SHADOW_TOLERANCE_M`]. The linear
//! interpolation overestimates the horizon a little (the interpolant of a maximum is at least
//! the maximum of the interpolants), so errors lean toward shadow: against ray marching on
//! rough terrain 95-97 % of the cells agree, and under 1 % are lit here but shadowed there. Terrain beyond
//! the map is not known, so it casts no shadow; an unknown cell casts none either and is itself
//! neither lit nor shadowed (NaN).
//!
//! The sweep is vectorised along each line: a line depends only on the line toward the sun,
//! and the ray's crossing `pos + minor` has the same whole-cell offset for almost every
//! position, so each position reads the two cells at a fixed offset from a line padded with
//! −∞ (the outside) and every case of the description becomes a select, in the same f64
//! arithmetic. The few positions whose offset differs (by the rounding of `pos + minor`), or
//! whose crossing is exactly the first cell from outside, are redone one by one as described.
//! When the lines are columns, 32 of them at a time are gathered into contiguous lines and
//! the answers scattered back. Measured at 1024² (the hazard bench, release, one core, sun
//! at 135° / 15°, lines along columns, AVX2): about 3.5 ms (about 2.2 ms when the lines are
//! rows), from about 22 ms cell by cell.
//!
//! # Power
//!
//! The panel's normal is given in the body frame (azimuth from body +x counterclockwise,
//! elevation above the body's horizontal plane); the body is yawed by the lander yaw
//! (counterclockwise from east) and then tilted with the ground: the smallest rotation that
//! takes map up to the resting plane's normal. Power is `max(0, n·s)` per unit of sunlight,
//! 0 in shadow.

// Every index is a cell of the grid or of a line of it (padded by `PAD` cells at each end, or
// gathered `BLOCK` at a time); neighbours are checked against the line's extent or read from
// the padding.
#![allow(clippy::indexing_slicing)]

use nalgebra::{Rotation3, Unit, Vector3};

use crate::terrain::GridGeometry;

/// How far above the cell the horizon may pass and the cell still count as lit, m (absorbs
/// interpolation rounding).
pub const SHADOW_TOLERANCE_M: f64 = 1e-3;

/// Where the sun is, seen from the map.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SunDirection {
    /// Degrees clockwise from map north (90: east), as sun azimuths are given.
    pub azimuth_deg: f64,
    /// Degrees above the horizon.
    pub elevation_deg: f64,
}

impl SunDirection {
    /// Unit vector toward the sun in the map frame (east, north, up).
    pub fn vector(&self) -> Vector3<f64> {
        let (az, el) = (
            self.azimuth_deg.to_radians(),
            self.elevation_deg.to_radians(),
        );
        Vector3::new(el.cos() * az.sin(), el.cos() * az.cos(), el.sin())
    }

    /// Checks that the sun is finite and above the horizon.
    pub fn validate(&self) -> Result<(), String> {
        if !self.azimuth_deg.is_finite() {
            return Err(format!(
                "sun azimuth_deg must be finite, got {}",
                self.azimuth_deg
            ));
        }
        if !(self.elevation_deg.is_finite()
            && self.elevation_deg > 0.0
            && self.elevation_deg <= 90.0)
        {
            return Err(format!(
                "sun elevation_deg must be in (0, 90], got {}",
                self.elevation_deg
            ));
        }
        Ok(())
    }
}

/// Lit (1.0), shadowed (0.0) or unknown (NaN) for every cell of `elevation_m` under `sun`.
/// `None` when the DEM's length does not match its grid.
pub fn shadows(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    sun: &SunDirection,
) -> Option<Vec<f32>> {
    let (rows, cols) = (geometry.rows, geometry.cols);
    if elevation_m.len() != rows * cols {
        return None;
    }
    let s = sun.vector();
    // Toward the sun, in cells: +col is east, +row is south.
    let (dc, dr) = (s.x, -s.y);
    let tan_el = sun.elevation_deg.to_radians().tan();
    let along_cols = dc.abs() >= dr.abs();
    // One step toward the sun moves `major` whole lines and `minor` (fractional) the other way.
    let (major, minor) = if along_cols {
        (dc.signum(), dr / dc.abs().max(1e-300))
    } else {
        (dr.signum(), dc / dr.abs().max(1e-300))
    };
    let drop = geometry.cell_size_m * (1.0 + minor * minor).sqrt() * tan_el;
    if drop.is_nan() {
        // No usable sun (non-finite angles): every horizon loses to the cell itself.
        return Some(
            elevation_m
                .iter()
                .map(|z| if z.is_finite() { 1.0 } else { f32::NAN })
                .collect(),
        );
    }
    let sweep = Sweep::new(
        if along_cols { rows } else { cols },
        minor,
        drop,
        major > 0.0,
    );
    Some(shadows_dispatch(
        elevation_m,
        rows,
        cols,
        along_cols,
        &sweep,
    ))
}

/// Cells of -∞ padding each end of a horizon line, so that the line toward the sun can be
/// read at any offset the sun gives (at most 2 cells beyond an end).
const PAD: usize = 2;

/// Columns gathered at once when the lines run down columns: two cache lines of f32.
const BLOCK: usize = 32;

/// f32s in a cache line.
const LINE: usize = 16;

/// What every line of a sweep shares: where, along the line toward the sun, each position's
/// ray crosses it.
struct Sweep {
    /// Positions along a line.
    len: usize,
    /// The ray from position `pos` crosses the line toward the sun at `pos + minor`.
    minor: f64,
    /// How far the horizon drops over one step toward the sun, m.
    drop: f64,
    /// Whether the line toward the sun has the next higher index.
    backward: bool,
    /// The offset, into the padded line toward the sun, of the lower of the two cells most
    /// positions interpolate between, and each position's weight of the upper one.
    offset: usize,
    frac: Vec<f64>,
    /// Positions whose crossing does not fit that pattern (the offset differs, by rounding
    /// of `pos + minor`, or the crossing is exactly the line's first cell from outside):
    /// these are done one by one, exactly as in the scalar description.
    exceptions: Vec<usize>,
}

impl Sweep {
    fn new(len: usize, minor: f64, drop: f64, backward: bool) -> Sweep {
        let mut frac = Vec::with_capacity(len);
        let mut count = [0usize; 4];
        let mut offsets = Vec::with_capacity(len);
        for pos in 0..len {
            let at = pos as f64 + minor;
            let lo = at.floor();
            frac.push(at - lo);
            // |minor| ≤ 1, so lo − pos is in −2..=1.
            let offset = (lo - pos as f64) as i64;
            offsets.push(offset);
            if let Some(c) = usize::try_from(offset + 2)
                .ok()
                .and_then(|o| count.get_mut(o))
            {
                *c += 1;
            }
        }
        let best = (0..4).max_by_key(|&o| count[o]).unwrap_or(2);
        let exceptions = (0..len)
            .filter(|&pos| {
                let lo = pos as i64 + offsets[pos];
                offsets[pos] != best as i64 - 2 || (lo == -1 && frac[pos] == 0.0)
            })
            .collect();
        Sweep {
            len,
            minor,
            drop,
            backward,
            offset: best + PAD - 2,
            frac,
            exceptions,
        }
    }

    /// One line: its horizon `next` (padded) and lit state `out` from its elevations `z` and
    /// the horizon `prev` (padded) of the line toward the sun (all -∞ beyond the map).
    #[inline(always)]
    fn line(&self, z: &[f32], prev: &[f64], next: &mut [f64], out: &mut [f32], upsun: bool) {
        let len = self.len;
        let a_line = &prev[self.offset..self.offset + len];
        let b_line = &prev[self.offset + 1..self.offset + 1 + len];
        let drop = self.drop;
        // No branches: each of the scalar description's cases is a select. Horizons are
        // never NaN, so comparisons stand in for max.
        for (((((o, h), &z), &a), &b), &frac) in out
            .iter_mut()
            .zip(&mut next[PAD..PAD + len])
            .zip(z)
            .zip(a_line)
            .zip(b_line)
            .zip(&self.frac)
        {
            let own = f64::from(z);
            let known = own.is_finite();
            let base = if known { own } else { f64::NEG_INFINITY };
            let lerp = a + (b - a) * frac;
            let higher = if a > b { a } else { b };
            let both = a.is_finite() && b.is_finite();
            let up = if frac > 0.0 {
                if both { lerp } else { higher }
            } else {
                a
            };
            let cand = up - drop;
            let horizon = if cand > base { cand } else { base };
            *h = horizon;
            *o = if !known {
                f32::NAN
            } else if horizon <= own + SHADOW_TOLERANCE_M {
                1.0
            } else {
                0.0
            };
        }
        if !upsun {
            return;
        }
        let toward = &prev[PAD..PAD + len];
        for &pos in &self.exceptions {
            let own = f64::from(z[pos]);
            let mut h = if own.is_finite() {
                own
            } else {
                f64::NEG_INFINITY
            };
            let at = pos as f64 + self.minor;
            let lo = at.floor();
            let frac = at - lo;
            let sample = |p: f64| -> Option<f64> {
                if p < 0.0 || p >= len as f64 {
                    return None;
                }
                Some(toward[p as usize])
            };
            let up = match (sample(lo), sample(lo + 1.0)) {
                (Some(a), Some(b)) if frac > 0.0 => {
                    if a.is_finite() && b.is_finite() {
                        Some(a + (b - a) * frac)
                    } else {
                        Some(a.max(b))
                    }
                }
                (Some(a), _) => Some(a),
                (None, Some(b)) => Some(b),
                (None, None) => None,
            };
            if let Some(u) = up {
                h = h.max(u - drop);
            }
            next[PAD + pos] = h;
            out[pos] = if !own.is_finite() {
                f32::NAN
            } else if h <= own + SHADOW_TOLERANCE_M {
                1.0
            } else {
                0.0
            };
        }
    }
}

/// [`shadows_lines`] compiled for the widest vectors the CPU has ([`crate::simd`]).
fn shadows_dispatch(
    z: &[f32],
    rows: usize,
    cols: usize,
    along_cols: bool,
    sweep: &Sweep,
) -> Vec<f32> {
    crate::simd::widest(ShadowLines {
        z,
        rows,
        cols,
        along_cols,
        sweep,
    })
}

struct ShadowLines<'a> {
    z: &'a [f32],
    rows: usize,
    cols: usize,
    along_cols: bool,
    sweep: &'a Sweep,
}

impl crate::simd::Kernel for ShadowLines<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        shadows_lines(self.z, self.rows, self.cols, self.along_cols, self.sweep)
    }
}

/// Sweeps the lines from the sun's side, so that the line toward the sun is always done.
#[inline(always)]
fn shadows_lines(z: &[f32], rows: usize, cols: usize, along_cols: bool, sweep: &Sweep) -> Vec<f32> {
    let len = sweep.len;
    let mut out = vec![0.0f32; rows * cols];
    let mut prev = vec![f64::NEG_INFINITY; len + 2 * PAD];
    let mut next = prev.clone();
    let mut upsun = false;
    if !along_cols {
        // Lines are rows: contiguous already.
        let mut step = |z: &[f32], out: &mut [f32]| {
            sweep.line(z, &prev, &mut next, out, upsun);
            std::mem::swap(&mut prev, &mut next);
            upsun = true;
        };
        if sweep.backward {
            for (z, out) in z.chunks_exact(cols).zip(out.chunks_exact_mut(cols)).rev() {
                step(z, out);
            }
        } else {
            for (z, out) in z.chunks_exact(cols).zip(out.chunks_exact_mut(cols)) {
                step(z, out);
            }
        }
        return out;
    }
    // Lines are columns: gather `BLOCK` of them at a time into contiguous lines, sweep them,
    // scatter the answers back. The gathered lines lie an odd number of cache lines apart,
    // so that a row's `BLOCK` cells do not all compete for one set of the cache.
    let mut stride = rows.div_ceil(LINE) * LINE;
    if (stride / LINE).is_multiple_of(2) {
        stride += LINE;
    }
    let mut zt = vec![0.0f32; BLOCK * stride];
    let mut ot = vec![0.0f32; BLOCK * stride];
    let blocks = cols.div_ceil(BLOCK);
    for b in 0..blocks {
        let b = if sweep.backward { blocks - 1 - b } else { b };
        let c0 = b * BLOCK;
        let width = BLOCK.min(cols - c0);
        for (r, row) in z.chunks_exact(cols).enumerate() {
            for (j, &v) in row[c0..c0 + width].iter().enumerate() {
                zt[j * stride + r] = v;
            }
        }
        for j in 0..width {
            let j = if sweep.backward { width - 1 - j } else { j };
            let line = j * stride..j * stride + rows;
            sweep.line(&zt[line.clone()], &prev, &mut next, &mut ot[line], upsun);
            std::mem::swap(&mut prev, &mut next);
            upsun = true;
        }
        for (r, row) in out.chunks_exact_mut(cols).enumerate() {
            for (j, v) in row[c0..c0 + width].iter_mut().enumerate() {
                *v = ot[j * stride + r];
            }
        }
    }
    out
}

/// The panel's normal in the map frame for a lander at `yaw_rad` (counterclockwise from east)
/// resting on ground of gradient (dz/deast, dz/dnorth).
pub fn panel_normal(
    panel_azimuth_deg: f64,
    panel_elevation_deg: f64,
    yaw_rad: f64,
    gradient: (f64, f64),
) -> Vector3<f64> {
    let (pa, pe) = (
        panel_azimuth_deg.to_radians(),
        panel_elevation_deg.to_radians(),
    );
    let heading = yaw_rad + pa;
    let level = Vector3::new(pe.cos() * heading.cos(), pe.cos() * heading.sin(), pe.sin());
    let up = Vector3::z();
    let ground = Vector3::new(-gradient.0, -gradient.1, 1.0).normalize();
    let axis = up.cross(&ground);
    let angle = up.dot(&ground).clamp(-1.0, 1.0).acos();
    match Unit::try_new(axis, 1e-12) {
        Some(axis) => Rotation3::from_axis_angle(&axis, angle) * level,
        None => level,
    }
}

/// Mean power per unit of sunlight over `suns` (each lit or not at the site): the panel's
/// `max(0, n·s)`, 0 in shadow.
pub fn panel_power(normal: &Vector3<f64>, suns: &[(SunDirection, bool)]) -> f64 {
    if suns.is_empty() {
        return 0.0;
    }
    let total: f64 = suns
        .iter()
        .filter(|(_, lit)| *lit)
        .map(|(sun, _)| normal.dot(&sun.vector()).max(0.0))
        .sum();
    total / suns.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Ray marching from each cell toward the sun, in small steps, on bilinear heights.
    fn brute_lit(z: &[f32], g: &GridGeometry, sun: &SunDirection, row: usize, col: usize) -> bool {
        let s = sun.vector();
        let horiz = (s.x * s.x + s.y * s.y).sqrt();
        let (ux, uy) = (s.x / horiz, -s.y / horiz); // cols, rows per unit length
        let tan_el = sun.elevation_deg.to_radians().tan();
        let z0 = f64::from(z[row * g.cols + col]);
        let mut t = 0.05;
        loop {
            let (c, r) = (col as f64 + ux * t, row as f64 + uy * t);
            if c < 0.0 || r < 0.0 || c > (g.cols - 1) as f64 || r > (g.rows - 1) as f64 {
                return true;
            }
            let (c0, r0) = (c.floor() as usize, r.floor() as usize);
            let (c1, r1) = ((c0 + 1).min(g.cols - 1), (r0 + 1).min(g.rows - 1));
            let (fc, fr) = (c - c0 as f64, r - r0 as f64);
            let at = |rr: usize, cc: usize| f64::from(z[rr * g.cols + cc]);
            let h = (1.0 - fr) * ((1.0 - fc) * at(r0, c0) + fc * at(r0, c1))
                + fr * ((1.0 - fc) * at(r1, c0) + fc * at(r1, c1));
            if h > z0 + t * g.cell_size_m * tan_el + 1e-3 {
                return false;
            }
            t += 0.05;
        }
    }

    /// The scalar description, cell by cell, as first written: the reference that [`shadows`]
    /// must match exactly.
    fn reference_shadows(
        elevation_m: &[f32],
        geometry: &GridGeometry,
        sun: &SunDirection,
    ) -> Option<Vec<f32>> {
        let (rows, cols) = (geometry.rows, geometry.cols);
        if elevation_m.len() != rows * cols {
            return None;
        }
        let s = sun.vector();
        // Toward the sun, in cells: +col is east, +row is south.
        let (dc, dr) = (s.x, -s.y);
        let tan_el = sun.elevation_deg.to_radians().tan();
        let cell = geometry.cell_size_m;
        let mut horizon = vec![f64::NEG_INFINITY; rows * cols];
        let z = |i: usize| f64::from(elevation_m[i]);

        let along_cols = dc.abs() >= dr.abs();
        // One step toward the sun moves `major` whole lines and `minor` (fractional) the other way.
        let (major, minor) = if along_cols {
            (dc.signum(), dr / dc.abs().max(1e-300))
        } else {
            (dr.signum(), dc / dr.abs().max(1e-300))
        };
        let drop = cell * (1.0 + minor * minor).sqrt() * tan_el;
        let (lines, len) = if along_cols {
            (cols, rows)
        } else {
            (rows, cols)
        };
        let index = |line: usize, pos: usize| {
            if along_cols {
                pos * cols + line
            } else {
                line * cols + pos
            }
        };
        // Sweep from the sun's side: the line toward the sun is done first.
        let order: Box<dyn Iterator<Item = usize>> = if major > 0.0 {
            Box::new((0..lines).rev())
        } else {
            Box::new(0..lines)
        };
        for line in order {
            let upsun = line as isize + major as isize;
            for pos in 0..len {
                let i = index(line, pos);
                let own = z(i);
                let mut h = if own.is_finite() {
                    own
                } else {
                    f64::NEG_INFINITY
                };
                if (0..lines as isize).contains(&upsun) {
                    let at = pos as f64 + minor;
                    let lo = at.floor();
                    let frac = at - lo;
                    let sample = |p: f64| -> Option<f64> {
                        if p < 0.0 || p >= len as f64 {
                            return None;
                        }
                        Some(horizon[index(upsun as usize, p as usize)])
                    };
                    let up = match (sample(lo), sample(lo + 1.0)) {
                        (Some(a), Some(b)) if frac > 0.0 => {
                            if a.is_finite() && b.is_finite() {
                                Some(a + (b - a) * frac)
                            } else {
                                Some(a.max(b))
                            }
                        }
                        (Some(a), _) => Some(a),
                        (None, Some(b)) => Some(b),
                        (None, None) => None,
                    };
                    if let Some(u) = up {
                        h = h.max(u - drop);
                    }
                }
                horizon[i] = h;
            }
        }
        Some(
            (0..rows * cols)
                .map(|i| {
                    let own = z(i);
                    if !own.is_finite() {
                        f32::NAN
                    } else if horizon[i] <= own + SHADOW_TOLERANCE_M {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect(),
        )
    }

    /// [`shadows`] as built without AVX2, what its dispatch falls back to.
    fn plain_shadows(z: &[f32], g: &GridGeometry, sun: &SunDirection) -> Vec<f32> {
        let s = sun.vector();
        let (dc, dr) = (s.x, -s.y);
        let along_cols = dc.abs() >= dr.abs();
        let (major, minor) = if along_cols {
            (dc.signum(), dr / dc.abs().max(1e-300))
        } else {
            (dr.signum(), dc / dr.abs().max(1e-300))
        };
        let drop =
            g.cell_size_m * (1.0 + minor * minor).sqrt() * sun.elevation_deg.to_radians().tan();
        let len = if along_cols { g.rows } else { g.cols };
        let sweep = Sweep::new(len, minor, drop, major > 0.0);
        shadows_lines(z, g.rows, g.cols, along_cols, &sweep)
    }

    /// Rough terrain: waves, sharp random bumps, steps and a few unknown cells.
    fn rough(rows: usize, cols: usize, seed: u64) -> (Vec<f32>, GridGeometry) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let g = GridGeometry::new(0.0, 0.0, rng.random_range(0.1..2.0), rows, cols).unwrap();
        let waves: Vec<(f64, f64, f64, f64)> = (0..6)
            .map(|_| {
                (
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(0.0..std::f64::consts::TAU),
                    rng.random_range(0.5..3.0),
                )
            })
            .collect();
        let z = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / cols) as f64, (i % cols) as f64);
                let smooth: f64 = waves
                    .iter()
                    .map(|&(kx, ky, p, a)| a * (kx * c + ky * r + p).sin())
                    .sum();
                let step = if c > cols as f64 * 0.6 { 1.5 } else { 0.0 };
                let bump = if rng.random_bool(0.05) {
                    rng.random_range(0.0..2.0)
                } else {
                    0.0
                };
                if rng.random_bool(0.01) {
                    f32::NAN
                } else {
                    (smooth + step + bump) as f32
                }
            })
            .collect();
        (z, g)
    }

    #[test]
    fn matches_the_scalar_description_exactly() {
        let azimuths = [
            0.0,
            45.0,
            90.0,
            135.0,
            180.0,
            200.0,
            225.0,
            270.0,
            315.0,
            30.0,
            100.0,
            359.9,
            44.999,
            45.001,
            1e-9,
            89.99999999,
        ];
        let elevations = [0.5, 2.0, 5.0, 10.0, 30.0, 89.0, 90.0];
        for (seed, &(rows, cols)) in [(48, 48), (37, 53), (53, 37), (1, 20), (20, 1), (3, 70)]
            .iter()
            .enumerate()
        {
            let (z, g) = rough(rows, cols, seed as u64);
            for &az in &azimuths {
                for &el in &elevations {
                    let sun = SunDirection {
                        azimuth_deg: az,
                        elevation_deg: el,
                    };
                    let (got, want) = (
                        shadows(&z, &g, &sun).unwrap(),
                        reference_shadows(&z, &g, &sun).unwrap(),
                    );
                    // Bit for bit: lit, shadowed and NaN alike; with and without AVX2.
                    let plain = plain_shadows(&z, &g, &sun);
                    assert!(
                        got.iter()
                            .zip(&plain)
                            .all(|(a, b)| a.to_bits() == b.to_bits())
                    );
                    let differ = (0..got.len()).find(|&i| got[i].to_bits() != want[i].to_bits());
                    assert!(
                        differ.is_none(),
                        "{rows} x {cols}, sun {az}/{el}: cell {differ:?} differs"
                    );
                }
            }
        }
        // Suns that cannot cast a shadow.
        let (z, g) = rough(20, 30, 9);
        for sun in [(f64::NAN, 10.0), (10.0, f64::NAN), (f64::INFINITY, 5.0)] {
            let sun = SunDirection {
                azimuth_deg: sun.0,
                elevation_deg: sun.1,
            };
            let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(shadows(&z, &g, &sun).unwrap()),
                bits(reference_shadows(&z, &g, &sun).unwrap())
            );
        }
    }

    #[test]
    fn a_wall_casts_a_shadow_of_the_right_length() {
        // A 10 m wall along a column, sun due east at 45 degrees: 10 m of shadow to its west.
        let g = GridGeometry::new(0.0, 0.0, 1.0, 20, 60).unwrap();
        let mut z = vec![0.0f32; g.len()];
        for r in 0..20 {
            z[r * 60 + 40] = 10.0;
        }
        let sun = SunDirection {
            azimuth_deg: 90.0,
            elevation_deg: 45.0,
        };
        let lit = shadows(&z, &g, &sun).unwrap();
        let row = 10 * 60;
        assert_eq!(lit[row + 40], 1.0);
        for c in 31..40 {
            assert_eq!(lit[row + c], 0.0, "col {c}");
        }
        assert_eq!(lit[row + 29], 1.0);
        assert_eq!(lit[row + 45], 1.0);
    }

    #[test]
    fn agrees_with_ray_marching_on_rough_terrain() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let g = GridGeometry::new(0.0, 0.0, 1.0, 48, 48).unwrap();
        let waves: Vec<(f64, f64, f64, f64)> = (0..6)
            .map(|_| {
                (
                    rng.random_range(-0.4..0.4),
                    rng.random_range(-0.4..0.4),
                    rng.random_range(0.0..std::f64::consts::TAU),
                    rng.random_range(0.5..2.0),
                )
            })
            .collect();
        let z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / 48) as f64, (i % 48) as f64);
                waves
                    .iter()
                    .map(|&(kx, ky, p, a)| a * (kx * c + ky * r + p).sin())
                    .sum::<f64>() as f32
            })
            .collect();
        for &(az, el) in &[(30.0, 10.0), (135.0, 20.0), (250.0, 8.0), (0.0, 15.0)] {
            let sun = SunDirection {
                azimuth_deg: az,
                elevation_deg: el,
            };
            let lit = shadows(&z, &g, &sun).unwrap();
            let mut agree = 0;
            let (mut ours_only, mut brute_only) = (0, 0);
            for r in 0..48 {
                for c in 0..48 {
                    let (a, b) = (lit[r * 48 + c] == 1.0, brute_lit(&z, &g, &sun, r, c));
                    agree += usize::from(a == b);
                    ours_only += usize::from(a && !b);
                    brute_only += usize::from(b && !a);
                }
            }
            eprintln!("sun {az}/{el}: ours-only lit {ours_only}, brute-only lit {brute_only}");
            let frac = agree as f64 / g.len() as f64;
            // Interpolating the horizon between cells overestimates it (the interpolant of a
            // maximum is at least the maximum of the interpolants), so the errors lean
            // toward shadow: conservative for power.
            assert!(frac > 0.95, "sun {az}/{el}: {frac}");
            assert!(
                (ours_only as f64) < 0.01 * g.len() as f64,
                "sun {az}/{el}: {ours_only}"
            );
        }
    }

    #[test]
    fn a_level_forward_panel_faces_the_yaw() {
        let n = panel_normal(0.0, 0.0, 90f64.to_radians(), (0.0, 0.0));
        assert!((n - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        // Sun due north at the horizon-ish: the panel facing north takes it in.
        let sun = SunDirection {
            azimuth_deg: 0.0,
            elevation_deg: 10.0,
        };
        let p = panel_power(&n, &[(sun, true)]);
        assert!((p - 10f64.to_radians().cos()).abs() < 1e-9);
        assert_eq!(panel_power(&n, &[(sun, false)]), 0.0);
        // Tilted ground rotates the panel: ground rising to the east tips an up-facing panel
        // toward the west.
        let up = panel_normal(0.0, 90.0, 0.0, (0.1, 0.0));
        assert!(up.x < 0.0 && up.z > 0.99);
    }
}
