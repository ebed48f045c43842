//! Per-cell fits over a disc footprint: the least-squares plane (tilt), the residuals from it
//! (RMS and maximum: roughness; the maximum under the body: clearance) and an isotropic
//! quadratic term (curvature).
//!
//! # The fit
//!
//! For a centre cell, the footprint holds the cells whose centres lie within the radius
//! (`Disc`). Over a full, symmetric disc the regressors 1, dx, dy and q = dx² + dy² − mean(q)
//! are orthogonal, so the least-squares coefficients are plain moments:
//! plane value at the centre = Σz/n, gradient = (Σz·dx, Σz·dy)/Σdx², and the quadratic
//! coefficient e = Σz·q/Σq² (z ≈ … + e·(dx² + dy²); the mean curvature is 2e, 1/m, > 0 in a
//! bowl). The residual sum of squares of the plane is Σz² − n·c² − Σdx²·(gx² + gy²).
//!
//! The moments come from per-row prefix sums of z, z·col, z·col², z² and of the unknown cells:
//! a disc is a stack of row chords, so each centre costs O(radius) additions. Only the
//! 2·radius + 1 prefix rows the current row of centres reads are kept (a ring: each DEM row is
//! summed once, and the ring stays in the second-level cache). The maximum residual has no
//! such shortcut: it is a direct pass over the disc for every centre, O(N·radius²). Both run
//! over spans of `SPAN` centres of a row, whose running sums and maxima stay in the
//! first-level cache, with the loops along the centres so that they vectorise; the residual
//! pass takes up to eight cells of a chord per sweep over the span (the running values loaded
//! and stored once for them) and the body's maximum in a second pass over the body's chords,
//! and all of it is compiled for the widest vectors the CPU has ([`crate::simd`]).
//!
//! Measured (1024² at 0.25 m, a 2 m footprint: 201 cells, one core of the 2-core dev VM,
//! AVX-512): the fit 142 → 66-77 ms, of which the residual pass about 31 ms and the moments
//! about 22 ms.
//!
//! Then (2026-12-14, the VM at about half its speed, the previous code beside it in the same
//! process, 15 alternated runs): the residual pass takes each cell's `z − k·east` as one fused
//! multiply-add, independent of the other cells of its sweep, instead of moving the plane east
//! by one addition a cell; and the per-centre fit multiplies by the disc's reciprocals instead
//! of dividing. The fit's median 177 → 166 ms (−6 %). Tried and not kept: the moments from
//! column sums per distinct half-height (one f64 pass down each column, then 17 columns a
//! centre with the sums in registers): the same time as the prefix chords (instruction-bound
//! either way); sweeps of up to 16 cells (no gain over 8); the relief's edge fallback summing
//! only the columns its discs cover (no gain: its time is the per-cell chord sums).
//!
//! A footprint with any unknown (NaN) cell, or one that leaves the grid, is unknown: every
//! layer is NaN there.

// Every index below is a cell of the grid or of a prefix row (cols + 1 entries) inside the
// ranges the disc's reach leaves valid; none comes from input values.
#![allow(clippy::indexing_slicing)]

use crate::terrain::GridGeometry;

/// A disc of cells around a centre: the chords (row offset, half-width), north row first.
#[derive(Debug, Clone, PartialEq)]
pub struct Disc {
    chords: Vec<(isize, usize)>,
    reach: usize,
    count: usize,
}

impl Disc {
    /// The cells whose centres lie within `radius_cells` of the centre cell's centre.
    pub fn new(radius_cells: f64) -> Disc {
        let r = radius_cells.max(0.0) + 1e-9;
        let reach = r.floor() as usize;
        let mut chords = Vec::with_capacity(2 * reach + 1);
        let mut count = 0;
        for dy in -(reach as isize)..=(reach as isize) {
            let half = (r * r - (dy * dy) as f64).max(0.0).sqrt().floor() as usize;
            chords.push((dy, half));
            count += 2 * half + 1;
        }
        Disc {
            chords,
            reach,
            count,
        }
    }

    /// Row offset and half-width of each chord.
    pub fn chords(&self) -> &[(isize, usize)] {
        &self.chords
    }

    /// How far the disc reaches from its centre, cells.
    pub fn reach(&self) -> usize {
        self.reach
    }

    /// Number of cells.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Σ dx² over the disc (= Σ dy²), cells².
    pub fn sum_dx2(&self) -> f64 {
        self.chords
            .iter()
            .map(|&(_, w)| {
                let w = w as f64;
                w * (w + 1.0) * (2.0 * w + 1.0) / 3.0
            })
            .sum()
    }

    /// Σ q² with q = dx² + dy² − mean(dx² + dy²), cells⁴.
    fn sum_q2(&self) -> f64 {
        let mut s1 = 0.0;
        let mut s2 = 0.0;
        for &(dy, w) in &self.chords {
            for dx in -(w as isize)..=(w as isize) {
                let r2 = (dx * dx + dy * dy) as f64;
                s1 += r2;
                s2 += r2 * r2;
            }
        }
        let n = self.count as f64;
        s2 - s1 * s1 / n
    }

    /// Mean of dx² + dy² over the disc, cells².
    fn mean_r2(&self) -> f64 {
        2.0 * self.sum_dx2() / self.count as f64
    }
}

/// The fitted layers, row-major like the DEM; NaN where the footprint is unknown.
#[derive(Debug, Clone, PartialEq)]
pub struct FootprintFit {
    /// Height of the fitted plane at the centre, m.
    pub plane_m: Vec<f32>,
    /// The plane's gradient, dz/d(east) and dz/d(north), m/m.
    pub gradient_east: Vec<f32>,
    pub gradient_north: Vec<f32>,
    /// The plane's tilt from the horizontal, degrees.
    pub tilt_deg: Vec<f32>,
    /// RMS residual from the plane over the footprint, m.
    pub rms_m: Vec<f32>,
    /// Largest |residual| from the plane over the footprint, m.
    pub max_abs_residual_m: Vec<f32>,
    /// Largest residual (ground above the plane) over the inner body disc, m.
    pub body_max_residual_m: Vec<f32>,
    /// Mean curvature of the isotropic quadratic fit, 1/m (> 0: a bowl, < 0: a mound).
    pub curvature_per_m: Vec<f32>,
}

/// Why footprint layers cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FootprintError {
    #[error("the DEM has {got} values, but its grid is {rows} x {cols} = {expected}")]
    Length {
        got: usize,
        rows: usize,
        cols: usize,
        expected: usize,
    },
    #[error(
        "the footprint (radius {radius_m} m = {reach} cells) does not fit in the {rows} x {cols} map of {cell_m} m cells"
    )]
    TooLarge {
        radius_m: f64,
        reach: usize,
        rows: usize,
        cols: usize,
        cell_m: f64,
    },
    #[error("the footprint radius must be finite and > 0 m, got {0}")]
    Radius(f64),
}

/// Checks the DEM's length against its grid.
pub(crate) fn check_len(values: &[f32], geometry: &GridGeometry) -> Result<(), FootprintError> {
    let expected = geometry.rows * geometry.cols;
    if values.len() == expected {
        Ok(())
    } else {
        Err(FootprintError::Length {
            got: values.len(),
            rows: geometry.rows,
            cols: geometry.cols,
            expected,
        })
    }
}

/// The smallest fitting disc, cells: the 3 x 3 cells around the centre. A footprint smaller
/// than that on a coarse DEM is fitted over them (the DEM cannot see finer).
pub const MIN_FIT_RADIUS_CELLS: f64 = 1.5;

/// The disc of `radius_m` on `geometry` (at least [`MIN_FIT_RADIUS_CELLS`]), checked to fit.
pub(crate) fn disc_on(radius_m: f64, geometry: &GridGeometry) -> Result<Disc, FootprintError> {
    if !(radius_m.is_finite() && radius_m > 0.0) {
        return Err(FootprintError::Radius(radius_m));
    }
    let disc = Disc::new((radius_m / geometry.cell_size_m).max(MIN_FIT_RADIUS_CELLS));
    let side = 2 * disc.reach() + 1;
    if side > geometry.rows || side > geometry.cols {
        return Err(FootprintError::TooLarge {
            radius_m,
            reach: disc.reach(),
            rows: geometry.rows,
            cols: geometry.cols,
            cell_m: geometry.cell_size_m,
        });
    }
    Ok(disc)
}

/// Per-row prefix sums (cols + 1 entries a row) of z, z·col, z·col² and z² (an unknown cell
/// adds 0) and of the unknown cells, for the 2·reach + 1 rows a row of centres reads: a ring,
/// row `r` in slot `r mod slots`, each DEM row summed once as the centres move down.
struct PrefixRing {
    stride: usize,
    slots: usize,
    z: Vec<f64>,
    z_col: Vec<f64>,
    z_col2: Vec<f64>,
    z2: Vec<f64>,
    unknown: Vec<u32>,
}

impl PrefixRing {
    fn new(cols: usize, slots: usize) -> PrefixRing {
        let stride = cols + 1;
        let n = slots * stride;
        PrefixRing {
            stride,
            slots,
            z: vec![0.0; n],
            z_col: vec![0.0; n],
            z_col2: vec![0.0; n],
            z2: vec![0.0; n],
            unknown: vec![0; n],
        }
    }

    /// Index of row `row`'s entry 0.
    fn start(&self, row: usize) -> usize {
        (row % self.slots) * self.stride
    }

    /// Sums DEM row `row` (of `cols` cells) into its slot.
    fn fill(&mut self, centred: &[f32], cols: usize, row: usize) {
        let base = self.start(row);
        let src = &centred[row * cols..(row + 1) * cols];
        let (mut s0, mut s1, mut s2, mut sq, mut nn) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0u32);
        self.z[base] = 0.0;
        self.z_col[base] = 0.0;
        self.z_col2[base] = 0.0;
        self.z2[base] = 0.0;
        self.unknown[base] = 0;
        for (col, &v) in src.iter().enumerate() {
            let known = v.is_finite();
            let z = if known { f64::from(v) } else { 0.0 };
            let c = col as f64;
            s0 += z;
            s1 += z * c;
            s2 += z * c * c;
            sq += z * z;
            nn += u32::from(!known);
            let at = base + col + 1;
            self.z[at] = s0;
            self.z_col[at] = s1;
            self.z_col2[at] = s2;
            self.z2[at] = sq;
            self.unknown[at] = nn;
        }
    }
}

/// Centres fitted together: a row of centres is taken in spans of this many, so that their
/// running sums and maxima stay in the first-level cache while each footprint cell is read
/// once for all of them.
const SPAN: usize = 256;

/// Per-span scratch: the moments, each centre's plane (on the centred heights, cell units:
/// value at the centre, gradient east and north) and the residual pass's running values.
struct SpanScratch {
    s0: Vec<f64>,
    s1: Vec<f64>,
    s2: Vec<f64>,
    sy: Vec<f64>,
    syy: Vec<f64>,
    sq: Vec<f64>,
    unknown: Vec<u32>,
    value: Vec<f32>,
    east: Vec<f32>,
    north: Vec<f32>,
    base: Vec<f32>,
    hi: Vec<f32>,
    lo: Vec<f32>,
    body_hi: Vec<f32>,
}

impl SpanScratch {
    fn new() -> SpanScratch {
        let (d, f) = (vec![0.0f64; SPAN], vec![0.0f32; SPAN]);
        SpanScratch {
            s0: d.clone(),
            s1: d.clone(),
            s2: d.clone(),
            sy: d.clone(),
            syy: d.clone(),
            sq: d,
            unknown: vec![0; SPAN],
            value: f.clone(),
            east: f.clone(),
            north: f.clone(),
            base: f.clone(),
            hi: f.clone(),
            lo: f.clone(),
            body_hi: f,
        }
    }
}

/// The constants of one fit: the grid, the two discs and the disc's moments.
struct FitSetup<'a> {
    centred: &'a [f32],
    cols: usize,
    cell_m: f64,
    /// Added back to the centred heights.
    offset_m: f64,
    disc: &'a Disc,
    /// The body disc's half-width on each of the footprint's chords (None: not reached).
    body_half: Vec<Option<usize>>,
    count: f64,
    sxx: f64,
    sqq: f64,
    mean_r2: f64,
    /// Whether the residual pass fuses its products and sums (`mul_add`).
    fused: bool,
}

/// Fits the footprint disc of `radius_m` (and the inner body disc of `body_radius_m`) at every
/// cell of `elevation_m`.
pub fn fit(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    radius_m: f64,
    body_radius_m: f64,
) -> Result<FootprintFit, FootprintError> {
    fit_threads(elevation_m, geometry, radius_m, body_radius_m, 1)
}

/// [`fit`] on up to `threads` threads, each a band of rows (the same numbers bit for bit: every
/// centre's sums are taken in the same order whichever band it is in).
pub fn fit_threads(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    radius_m: f64,
    body_radius_m: f64,
    threads: usize,
) -> Result<FootprintFit, FootprintError> {
    let fused = crate::simd::fused_multiply_add();
    fit_with(
        elevation_m,
        geometry,
        (radius_m, body_radius_m),
        threads,
        fused,
    )
}

/// [`fit_threads`], with the residual pass's `z − k·e` fused or not (the two differ only in
/// rounding).
fn fit_with(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    (radius_m, body_radius_m): (f64, f64),
    threads: usize,
    fused: bool,
) -> Result<FootprintFit, FootprintError> {
    check_len(elevation_m, geometry)?;
    let disc = disc_on(radius_m, geometry)?;
    if !(body_radius_m.is_finite() && body_radius_m >= 0.0 && body_radius_m <= radius_m) {
        return Err(FootprintError::Radius(body_radius_m));
    }
    let body = Disc::new(body_radius_m / geometry.cell_size_m);
    let (rows, cols) = (geometry.rows, geometry.cols);
    let n = rows * cols;
    // Heights relative to their mean, so that the moments stay small.
    let (sum, known) = elevation_m
        .iter()
        .filter(|v| v.is_finite())
        .fold((0.0f64, 0usize), |(s, k), &v| (s + f64::from(v), k + 1));
    let offset_m = if known > 0 { sum / known as f64 } else { 0.0 };
    let centred: Vec<f32> = elevation_m
        .iter()
        .map(|&v| (f64::from(v) - offset_m) as f32)
        .collect();
    let body_reach = body.reach() as isize;
    let setup = FitSetup {
        centred: &centred,
        cols,
        cell_m: geometry.cell_size_m,
        offset_m,
        disc: &disc,
        body_half: disc
            .chords()
            .iter()
            .map(|&(dy, _)| {
                (dy.abs() <= body_reach)
                    .then(|| body.chords().get((dy + body_reach) as usize).map(|c| c.1))
                    .flatten()
            })
            .collect(),
        count: disc.count() as f64,
        sxx: disc.sum_dx2(),
        sqq: disc.sum_q2(),
        mean_r2: disc.mean_r2(),
        fused,
    };
    let nan = f32::NAN;
    let mut out = FootprintFit {
        plane_m: vec![nan; n],
        gradient_east: vec![nan; n],
        gradient_north: vec![nan; n],
        tilt_deg: vec![nan; n],
        rms_m: vec![nan; n],
        max_abs_residual_m: vec![nan; n],
        body_max_residual_m: vec![nan; n],
        curvature_per_m: vec![nan; n],
    };
    let reach = disc.reach();
    // The centres whose disc lies inside the grid (disc_on checked that some do).
    let bands = crate::parallel::row_bands(reach..rows - reach, threads);
    let views = out.row_views(cols, &bands);
    let setup = &setup;
    crate::parallel::on_threads(bands.into_iter().zip(views).collect(), |(rows, out)| {
        crate::simd::widest(FitBand { setup, rows, out })
    });
    Ok(out)
}

/// The rows of a band of a [`FootprintFit`]: each layer's slice from the band's first cell.
struct FitRows<'a> {
    /// Grid index of the slices' element 0.
    first: usize,
    plane_m: &'a mut [f32],
    gradient_east: &'a mut [f32],
    gradient_north: &'a mut [f32],
    tilt_deg: &'a mut [f32],
    rms_m: &'a mut [f32],
    max_abs_residual_m: &'a mut [f32],
    body_max_residual_m: &'a mut [f32],
    curvature_per_m: &'a mut [f32],
}

impl FootprintFit {
    fn row_views(&mut self, cols: usize, bands: &[std::ops::Range<usize>]) -> Vec<FitRows<'_>> {
        let mut plane = crate::parallel::split_rows(&mut self.plane_m, cols, bands).into_iter();
        let mut east =
            crate::parallel::split_rows(&mut self.gradient_east, cols, bands).into_iter();
        let mut north =
            crate::parallel::split_rows(&mut self.gradient_north, cols, bands).into_iter();
        let mut tilt = crate::parallel::split_rows(&mut self.tilt_deg, cols, bands).into_iter();
        let mut rms = crate::parallel::split_rows(&mut self.rms_m, cols, bands).into_iter();
        let mut max_abs =
            crate::parallel::split_rows(&mut self.max_abs_residual_m, cols, bands).into_iter();
        let mut body =
            crate::parallel::split_rows(&mut self.body_max_residual_m, cols, bands).into_iter();
        let mut curvature =
            crate::parallel::split_rows(&mut self.curvature_per_m, cols, bands).into_iter();
        let mut views = Vec::with_capacity(bands.len());
        for band in bands {
            let (Some(p), Some(e), Some(nn), Some(t), Some(r), Some(m), Some(b), Some(c)) = (
                plane.next(),
                east.next(),
                north.next(),
                tilt.next(),
                rms.next(),
                max_abs.next(),
                body.next(),
                curvature.next(),
            ) else {
                break;
            };
            views.push(FitRows {
                first: band.start * cols,
                plane_m: p,
                gradient_east: e,
                gradient_north: nn,
                tilt_deg: t,
                rms_m: r,
                max_abs_residual_m: m,
                body_max_residual_m: b,
                curvature_per_m: c,
            });
        }
        views
    }
}

/// [`fit`] of the centres of a band of rows (the disc inside the grid for each of them).
struct FitBand<'a> {
    setup: &'a FitSetup<'a>,
    rows: std::ops::Range<usize>,
    out: FitRows<'a>,
}

impl crate::simd::Kernel for FitBand<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let FitBand {
            setup,
            rows,
            mut out,
        } = self;
        let cols = setup.cols;
        let reach = setup.disc.reach();
        let mut ring = PrefixRing::new(cols, 2 * reach + 1);
        for r in rows.start - reach..rows.start + reach {
            ring.fill(setup.centred, cols, r);
        }
        let mut scratch = SpanScratch::new();
        for row in rows {
            ring.fill(setup.centred, cols, row + reach);
            let mut start = reach;
            while start < cols - reach {
                let len = SPAN.min(cols - reach - start);
                fit_span(setup, &ring, (row, start, len), &mut scratch, &mut out);
                start += len;
            }
        }
    }
}

/// Fits the `len` centres of row `row` from column `col0` on.
#[inline(always)]
fn fit_span(
    setup: &FitSetup<'_>,
    ring: &PrefixRing,
    (row, col0, len): (usize, usize, usize),
    s: &mut SpanScratch,
    out: &mut FitRows<'_>,
) {
    let (s0, s1, s2) = (&mut s.s0[..len], &mut s.s1[..len], &mut s.s2[..len]);
    let (sy, syy, sq) = (&mut s.sy[..len], &mut s.syy[..len], &mut s.sq[..len]);
    let unknown = &mut s.unknown[..len];
    s0.fill(0.0);
    s1.fill(0.0);
    s2.fill(0.0);
    sy.fill(0.0);
    syy.fill(0.0);
    sq.fill(0.0);
    unknown.fill(0);
    // Moments: per chord the prefix differences over [c − half, c + half] for the centres
    // c = col0 .. col0 + len, i.e. the prefix entries from c − half and from c + half + 1.
    for &(dy, half) in setup.disc.chords() {
        let pb = ring.start((row as isize + dy) as usize);
        let (a, b) = (pb + col0 - half, pb + col0 + half + 1);
        let dn = -(dy as f64); // north offset, cells
        let dn2 = dn * dn;
        let (z_lo, z_hi) = (&ring.z[a..a + len], &ring.z[b..b + len]);
        let (c1_lo, c1_hi) = (&ring.z_col[a..a + len], &ring.z_col[b..b + len]);
        let (c2_lo, c2_hi) = (&ring.z_col2[a..a + len], &ring.z_col2[b..b + len]);
        let (q_lo, q_hi) = (&ring.z2[a..a + len], &ring.z2[b..b + len]);
        let (u_lo, u_hi) = (&ring.unknown[a..a + len], &ring.unknown[b..b + len]);
        // Two loops, so that each one's pointers fit in the registers.
        for i in 0..len {
            let seg0 = z_hi[i] - z_lo[i];
            s0[i] += seg0;
            s1[i] += c1_hi[i] - c1_lo[i];
            s2[i] += c2_hi[i] - c2_lo[i];
            sy[i] += dn * seg0;
            syy[i] += dn2 * seg0;
        }
        for i in 0..len {
            sq[i] += q_hi[i] - q_lo[i];
            unknown[i] += u_hi[i] - u_lo[i];
        }
    }
    // The fit per centre: see the module docs.
    // Each division by a constant of the disc or the grid is a product with its reciprocal:
    // a division vectorises far less cheaply.
    let (count, sxx) = (setup.count, setup.sxx);
    let (per_count, per_sxx, per_sqq) = (1.0 / count, 1.0 / sxx, 1.0 / setup.sqq);
    let per_cell = 1.0 / setup.cell_m;
    let curvature_scale = 2.0 * per_cell * per_cell;
    let (value, east, north) = (&mut s.value[..len], &mut s.east[..len], &mut s.north[..len]);
    let at0 = row * setup.cols + col0 - out.first;
    let mut any_known = false;
    for i in 0..len {
        let known = unknown[i] == 0;
        any_known |= known;
        let cf = (col0 + i) as f64;
        // Σ z·dx and Σ z·(dx² + dy²) with dx = col − c.
        let zdx = s1[i] - cf * s0[i];
        let zr2 = s2[i] - 2.0 * cf * s1[i] + cf * cf * s0[i] + syy[i];
        let c = s0[i] * per_count;
        let (ax, ay) = (zdx * per_sxx, sy[i] * per_sxx); // m per cell
        let e = (zr2 - setup.mean_r2 * s0[i]) * per_sqq; // m per cell²
        let rss = (sq[i] - count * c * c - sxx * (ax * ax + ay * ay)).max(0.0);
        let (ge, gn) = (ax * per_cell, ay * per_cell);
        let tilt = crate::hazard::slope::atan_non_negative((ge * ge + gn * gn).sqrt());
        let known_or = |v: f64| if known { v as f32 } else { f32::NAN };
        value[i] = known_or(c);
        east[i] = ax as f32;
        north[i] = ay as f32;
        out.plane_m[at0 + i] = known_or(c + setup.offset_m);
        out.gradient_east[at0 + i] = known_or(ge);
        out.gradient_north[at0 + i] = known_or(gn);
        out.tilt_deg[at0 + i] = known_or(tilt.to_degrees());
        out.rms_m[at0 + i] = known_or((rss * per_count).sqrt());
        out.curvature_per_m[at0 + i] = known_or(e * curvature_scale);
    }
    if !any_known {
        return;
    }
    if setup.fused {
        residuals::<true>(setup, (row, col0, len), s);
    } else {
        residuals::<false>(setup, (row, col0, len), s);
    }
    for i in 0..len {
        if s.value[i].is_finite() {
            out.max_abs_residual_m[at0 + i] = s.hi[i].max(-s.lo[i]);
            out.body_max_residual_m[at0 + i] = s.body_hi[i];
        }
    }
}

/// The largest and smallest residual from each centre's plane over the footprint, and the
/// largest over the body disc, for the `len` centres of row `row` from column `col0` on
/// (planes in `s.value`, `s.east`, `s.north`; results in `s.hi`, `s.lo`, `s.body_hi`). There
/// is no shortcut for a maximum: every disc cell of every centre is visited, with the loops
/// along the centres so that they vectorise, up to eight cells of a chord per sweep over the
/// span (the running values loaded and stored once for them, the cells of a sweep independent
/// of each other: see [`cells`]). The body's maximum is a second, shorter pass over the body's
/// chords.
#[inline(always)]
fn residuals<const FUSED: bool>(
    setup: &FitSetup<'_>,
    (row, col0, len): (usize, usize, usize),
    s: &mut SpanScratch,
) {
    let (value, east, north) = (&s.value[..len], &s.east[..len], &s.north[..len]);
    let base = &mut s.base[..len];
    let (hi, lo, body_hi) = (&mut s.hi[..len], &mut s.lo[..len], &mut s.body_hi[..len]);
    hi.fill(f32::NEG_INFINITY);
    lo.fill(f32::INFINITY);
    body_hi.fill(f32::NEG_INFINITY);
    let cols = setup.cols;
    for (&(dy, half), body) in setup.disc.chords().iter().zip(&setup.body_half) {
        let rr = (row as isize + dy) as usize;
        let zrow = &setup.centred[rr * cols..(rr + 1) * cols];
        let dn = -(dy as f32);
        // The chord's cells, up to eight a sweep; `base` is each centre's plane under the
        // sweep's first cell and moves east with it. Then the body's part of the chord.
        let half = half as isize;
        let body = body.map(|b| (b as isize).min(half));
        for (first, highest_only) in [(-half, false), (-body.unwrap_or(0), true)] {
            if highest_only && body.is_none() {
                continue;
            }
            for i in 0..len {
                base[i] = value[i] + north[i] * dn + east[i] * first as f32;
            }
            let count = (2 * -first + 1) as usize;
            let mut done = 0;
            while done < count {
                let k = (count - done).min(8);
                let z = &zrow[(col0 as isize + first) as usize + done..];
                let run = Running {
                    base: &mut *base,
                    east,
                    hi: if highest_only {
                        &mut *body_hi
                    } else {
                        &mut *hi
                    },
                    lo: if highest_only { &mut [] } else { &mut *lo },
                };
                match (highest_only, k) {
                    (false, 8) => cells::<8, FUSED>(z, run),
                    (false, 7) => cells::<7, FUSED>(z, run),
                    (false, 6) => cells::<6, FUSED>(z, run),
                    (false, 5) => cells::<5, FUSED>(z, run),
                    (false, 4) => cells::<4, FUSED>(z, run),
                    (false, 3) => cells::<3, FUSED>(z, run),
                    (false, 2) => cells::<2, FUSED>(z, run),
                    (false, _) => cells::<1, FUSED>(z, run),
                    (true, 8) => highest::<8, FUSED>(z, run),
                    (true, 7) => highest::<7, FUSED>(z, run),
                    (true, 6) => highest::<6, FUSED>(z, run),
                    (true, 5) => highest::<5, FUSED>(z, run),
                    (true, 4) => highest::<4, FUSED>(z, run),
                    (true, 3) => highest::<3, FUSED>(z, run),
                    (true, 2) => highest::<2, FUSED>(z, run),
                    (true, _) => highest::<1, FUSED>(z, run),
                }
                done += k;
            }
        }
    }
}

/// The running values of [`residuals`], one entry per centre.
struct Running<'a> {
    /// The plane under the next cell (moved east by `east` a cell).
    base: &'a mut [f32],
    east: &'a [f32],
    /// The largest residual so far, and the smallest ([`cells`] only).
    hi: &'a mut [f32],
    lo: &'a mut [f32],
}

/// `z − k·e`, as one fused instruction where the CPU has one (`FUSED`, see
/// [`crate::simd::fused_multiply_add`]).
#[inline(always)]
fn along<const FUSED: bool>(z: f32, k: f32, e: f32) -> f32 {
    if FUSED { k.mul_add(-e, z) } else { z - k * e }
}

/// Takes the next `K` cells of a chord into every centre's largest and smallest residual:
/// `z[i + k]` is the `k`-th of them for centre `i`. The cells' heights less the plane's rise
/// from the first of them, `z[i + k] − k·east`, are independent of each other (one fused
/// instruction each); the plane under the first cell is taken off their extremes once.
#[inline(always)]
fn cells<const K: usize, const FUSED: bool>(z: &[f32], run: Running<'_>) {
    let len = run.base.len();
    let (z, east) = (&z[..len + K - 1], &run.east[..len]);
    let (base, hi, lo) = (&mut run.base[..len], &mut run.hi[..len], &mut run.lo[..len]);
    for i in 0..len {
        let (p, e) = (base[i], east[i]);
        let (mut h, mut l) = (f32::NEG_INFINITY, f32::INFINITY);
        for k in 0..K {
            let t = along::<FUSED>(z[i + k], k as f32, e);
            h = if t > h { t } else { h };
            l = if t < l { t } else { l };
        }
        let (h, l) = (h - p, l - p);
        hi[i] = if h > hi[i] { h } else { hi[i] };
        lo[i] = if l < lo[i] { l } else { lo[i] };
        base[i] = along::<FUSED>(p, K as f32, -e);
    }
}

/// [`cells`] for the largest residual only (the body's).
#[inline(always)]
fn highest<const K: usize, const FUSED: bool>(z: &[f32], run: Running<'_>) {
    let len = run.base.len();
    let (z, east) = (&z[..len + K - 1], &run.east[..len]);
    let (base, hi) = (&mut run.base[..len], &mut run.hi[..len]);
    for i in 0..len {
        let (p, e) = (base[i], east[i]);
        let mut h = f32::NEG_INFINITY;
        for k in 0..K {
            let t = along::<FUSED>(z[i + k], k as f32, e);
            h = if t > h { t } else { h };
        }
        let h = h - p;
        hi[i] = if h > hi[i] { h } else { hi[i] };
        base[i] = along::<FUSED>(p, K as f32, -e);
    }
}

/// Relief (height above the footprint's least-squares plane, m) at every cell with a height:
/// from [`fit`]'s plane where the footprint is whole, and elsewhere (near the map's edge or a
/// hole) from a plane fitted directly over the known cells of the clipped footprint, when they
/// are at least a quarter of the disc; NaN otherwise. So that a rock near the edge of what is
/// known is still seen.
pub fn relief(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    radius_m: f64,
    plane_m: &[f32],
) -> Result<Vec<f32>, FootprintError> {
    relief_threads(elevation_m, geometry, radius_m, plane_m, 1)
}

/// [`relief`] on up to `threads` threads, each a band of rows (the same values bit for bit:
/// each cell's sums are taken in the same order whichever band it is in).
pub fn relief_threads(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    radius_m: f64,
    plane_m: &[f32],
    threads: usize,
) -> Result<Vec<f32>, FootprintError> {
    check_len(elevation_m, geometry)?;
    let disc = disc_on(radius_m, geometry)?;
    let (rows, cols) = (geometry.rows, geometry.cols);
    let mut out: Vec<f32> = elevation_m
        .iter()
        .zip(plane_m)
        .map(|(&z, &p)| z - p)
        .collect();
    let bands = crate::parallel::row_bands(0..rows, threads);
    let views = crate::parallel::split_rows(&mut out, cols, &bands);
    let (disc, shape) = (&disc, (rows, cols));
    crate::parallel::on_threads(bands.into_iter().zip(views).collect(), |(band, out)| {
        relief_fallback(elevation_m, plane_m, shape, disc, band, out);
    });
    Ok(out)
}

/// The fallback of [`relief`] for the rows `band` (`out` holds them): each known cell whose
/// footprint plane is unknown takes the relief from the plane over its clipped footprint.
fn relief_fallback(
    elevation_m: &[f32],
    plane_m: &[f32],
    (rows, cols): (usize, usize),
    disc: &Disc,
    band: std::ops::Range<usize>,
    out: &mut [f32],
) {
    let first = band.start * cols;
    let need = disc.count().div_ceil(4).max(3);
    let reach = disc.reach();
    // The clipped disc's sums come from per-row prefix sums of the known cells (a ring of the
    // 2·reach + 1 rows around the current one): O(chords) a cell rather than O(disc).
    let mut ring = KnownPrefixRing::new(cols, 2 * reach + 1);
    let mut filled = 0; // rows 0..filled are in the ring
    for row in band {
        let fallback = |col: usize| {
            let i = row * cols + col;
            elevation_m[i].is_finite() && !plane_m.get(i).is_some_and(|p| p.is_finite())
        };
        if !(0..cols).any(fallback) {
            continue;
        }
        let last = (row + reach + 1).min(rows);
        for r in filled.max(row.saturating_sub(reach))..last {
            ring.fill(elevation_m, cols, r);
        }
        filled = filled.max(last);
        for col in (0..cols).filter(|&c| fallback(c)) {
            let zi = f64::from(elevation_m[row * cols + col]);
            let cf = col as f64;
            // Σ over the known cells of the clipped disc of 1, dx, dn, dx², dn², dx·dn, and of
            // z, z·dx, z·dn (dx = col' − col, dn the north offset).
            let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) =
                (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
            let (mut sz, mut sxz, mut syz) = (0.0f64, 0.0, 0.0);
            for &(dy, half) in disc.chords() {
                let rr = row as isize + dy;
                if rr < 0 || rr >= rows as isize {
                    continue;
                }
                let (a, b) = (col.saturating_sub(half), (col + half + 1).min(cols));
                let p = ring.start(rr as usize);
                let seg = |v: &[f64]| v[p + b] - v[p + a];
                let (cnt, mc, mc2) = (seg(&ring.known), seg(&ring.col), seg(&ring.col2));
                let (zs, zc) = (seg(&ring.z), seg(&ring.z_col));
                let dn = -(dy as f64);
                let mdx = mc - cf * cnt;
                n += cnt;
                sx += mdx;
                sy += dn * cnt;
                sxx += mc2 - 2.0 * cf * mc + cf * cf * cnt;
                syy += dn * dn * cnt;
                sxy += dn * mdx;
                sz += zs;
                sxz += zc - cf * zs;
                syz += dn * zs;
            }
            if (n as usize) < need {
                continue;
            }
            // Heights relative to the centre's.
            let (sz, sxz, syz) = (sz - n * zi, sxz - zi * sx, syz - zi * sy);
            // The plane at the centre, relative to the centre's height: relief = −c.
            if let Some(c) = plane_at_centre([n, sx, sy, sxx, sxy, syy], [sz, sxz, syz]) {
                out[row * cols + col - first] = (-c) as f32;
            }
        }
    }
}

/// The first unknown `c` of the least-squares plane's normal equations
/// `[n sx sy; sx sxx sxy; sy sxy syy] (c, gx, gy) = (sz, sxz, syz)`, by Cramer's rule (the
/// matrix's entries are sums of small integers, exact in f64); None when the cells are
/// collinear (the matrix singular).
#[inline]
fn plane_at_centre([n, sx, sy, sxx, sxy, syy]: [f64; 6], [sz, sxz, syz]: [f64; 3]) -> Option<f64> {
    // Cofactors of the first column (the matrix is symmetric).
    let c0 = sxx * syy - sxy * sxy;
    let c1 = sxy * sy - sx * syy;
    let c2 = sx * sxy - sxx * sy;
    let det = n * c0 + sx * c1 + sy * c2;
    // Up to rounding, det is 0 only for collinear cells; the scale is that of its terms.
    let scale = n.abs() * c0.abs() + sx.abs() * c1.abs() + sy.abs() * c2.abs();
    (det.abs() > 1e-12 * scale).then(|| (sz * c0 + sxz * c1 + syz * c2) / det)
}

/// Per-row prefix sums (cols + 1 entries a row) over the known cells of 1, col, col², z and
/// z·col, for [`relief`]: a ring of rows, row `r` in slot `r mod slots`.
struct KnownPrefixRing {
    stride: usize,
    slots: usize,
    known: Vec<f64>,
    col: Vec<f64>,
    col2: Vec<f64>,
    z: Vec<f64>,
    z_col: Vec<f64>,
}

impl KnownPrefixRing {
    fn new(cols: usize, slots: usize) -> KnownPrefixRing {
        let stride = cols + 1;
        let z = vec![0.0; slots * stride];
        KnownPrefixRing {
            stride,
            slots,
            known: z.clone(),
            col: z.clone(),
            col2: z.clone(),
            z_col: z.clone(),
            z,
        }
    }

    /// Index of row `row`'s entry 0.
    fn start(&self, row: usize) -> usize {
        (row % self.slots) * self.stride
    }

    /// Sums DEM row `row` into its slot.
    fn fill(&mut self, elevation_m: &[f32], cols: usize, row: usize) {
        let base = self.start(row);
        let (mut k, mut c1, mut c2, mut s, mut sc) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for v in [
            &mut self.known,
            &mut self.col,
            &mut self.col2,
            &mut self.z,
            &mut self.z_col,
        ] {
            v[base] = 0.0;
        }
        for (col, &v) in elevation_m[row * cols..(row + 1) * cols].iter().enumerate() {
            if v.is_finite() {
                let (c, z) = (col as f64, f64::from(v));
                k += 1.0;
                c1 += c;
                c2 += c * c;
                s += z;
                sc += z * c;
            }
            let at = base + col + 1;
            self.known[at] = k;
            self.col[at] = c1;
            self.col2[at] = c2;
            self.z[at] = s;
            self.z_col[at] = sc;
        }
    }
}

/// The largest value within a disc of `radius_m` around every cell (NaN where the disc holds
/// an unknown cell or leaves the grid): the height a leg pad of that radius rests at.
pub fn disc_max(
    values: &[f32],
    geometry: &GridGeometry,
    radius_m: f64,
) -> Result<Vec<f32>, FootprintError> {
    check_len(values, geometry)?;
    if !(radius_m.is_finite() && radius_m > 0.0) {
        return Err(FootprintError::Radius(radius_m));
    }
    let disc = Disc::new(radius_m / geometry.cell_size_m);
    let (rows, cols) = (geometry.rows, geometry.cols);
    let reach = disc.reach();
    if 2 * reach + 1 > rows || 2 * reach + 1 > cols {
        return Err(FootprintError::TooLarge {
            radius_m,
            reach,
            rows,
            cols,
            cell_m: geometry.cell_size_m,
        });
    }
    let (c0, c1) = (reach, cols - reach);
    let width = c1 - c0;
    let mut out = vec![f32::NAN; rows * cols];
    let mut acc = vec![0.0f32; width];
    for row in reach..rows - reach {
        acc.fill(f32::NEG_INFINITY);
        for &(dy, half) in disc.chords() {
            let rr = (row as isize + dy) as usize;
            let zrow = &values[rr * cols..(rr + 1) * cols];
            for dx in -(half as isize)..=(half as isize) {
                let start = (c0 as isize + dx) as usize;
                let zs = &zrow[start..start + width];
                // NaN is sticky: once an unknown cell is seen the maximum stays NaN.
                for i in 0..width {
                    let v = zs[i];
                    acc[i] = if v > acc[i] || v.is_nan() { v } else { acc[i] };
                }
            }
        }
        out[row * cols + c0..row * cols + c1].copy_from_slice(&acc);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(rows: usize, cols: usize, cell: f64) -> GridGeometry {
        GridGeometry::new(0.0, 0.0, cell, rows, cols).unwrap()
    }

    /// Brute-force least squares over the disc at one centre: (plane, ge, gn, rms, maxabs).
    fn brute(z: &[f32], g: &GridGeometry, row: usize, col: usize, radius_m: f64) -> [f64; 5] {
        let disc = Disc::new(radius_m / g.cell_size_m);
        let mut pts = Vec::new();
        for &(dy, half) in disc.chords() {
            for dx in -(half as isize)..=(half as isize) {
                let (r, c) = ((row as isize + dy) as usize, (col as isize + dx) as usize);
                pts.push((
                    dx as f64 * g.cell_size_m,
                    -dy as f64 * g.cell_size_m,
                    f64::from(z[r * g.cols + c]),
                ));
            }
        }
        let a = nalgebra::DMatrix::from_fn(pts.len(), 3, |i, j| match j {
            0 => 1.0,
            1 => pts[i].0,
            _ => pts[i].1,
        });
        let b = nalgebra::DVector::from_iterator(pts.len(), pts.iter().map(|p| p.2));
        let x = (a.transpose() * &a)
            .lu()
            .solve(&(a.transpose() * &b))
            .unwrap();
        let res: Vec<f64> = pts
            .iter()
            .map(|p| p.2 - (x[0] + x[1] * p.0 + x[2] * p.1))
            .collect();
        let rms = (res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64).sqrt();
        let maxabs = res.iter().fold(0.0f64, |m, r| m.max(r.abs()));
        [x[0], x[1], x[2], rms, maxabs]
    }

    #[test]
    fn a_plane_is_fitted_exactly() {
        let g = grid(40, 50, 0.25);
        let z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
                (100.0 + 0.1 * e - 0.05 * n) as f32
            })
            .collect();
        let f = fit(&z, &g, 2.0, 1.2).unwrap();
        let at = 20 * g.cols + 25;
        assert!(
            (f.gradient_east[at] - 0.1).abs() < 1e-5,
            "{}",
            f.gradient_east[at]
        );
        assert!((f.gradient_north[at] + 0.05).abs() < 1e-5);
        let tilt = (0.1f64.hypot(0.05)).atan().to_degrees() as f32;
        assert!((f.tilt_deg[at] - tilt).abs() < 1e-3);
        assert!(
            f.rms_m[at] < 1e-3 && f.max_abs_residual_m[at] < 1e-3,
            "{} {}",
            f.rms_m[at],
            f.max_abs_residual_m[at]
        );
        assert!(f.curvature_per_m[at].abs() < 1e-4);
        // The disc leaves the grid near the edge: unknown.
        assert!(f.tilt_deg[2 * g.cols + 25].is_nan());
    }

    #[test]
    fn rough_terrain_matches_brute_force_least_squares() {
        let g = grid(30, 34, 0.5);
        let z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / g.cols) as f64, (i % g.cols) as f64);
                (1700.0 + (0.7 * r).sin() * 0.4 + (0.3 * c).cos() * 0.8 + 0.02 * r * c) as f32
            })
            .collect();
        let f = fit(&z, &g, 3.0, 1.5).unwrap();
        for &(row, col) in &[(10, 10), (15, 20), (20, 27)] {
            let [c, ge, gn, rms, maxabs] = brute(&z, &g, row, col, 3.0);
            let at = row * g.cols + col;
            assert!((f64::from(f.plane_m[at]) - c).abs() < 1e-3, "plane");
            assert!((f64::from(f.gradient_east[at]) - ge).abs() < 1e-5, "ge");
            assert!((f64::from(f.gradient_north[at]) - gn).abs() < 1e-5, "gn");
            assert!((f64::from(f.rms_m[at]) - rms).abs() < 1e-3, "rms");
            assert!(
                (f64::from(f.max_abs_residual_m[at]) - maxabs).abs() < 1e-3,
                "max"
            );
        }
    }

    /// Every centre of a rough grid with holes, wider than one span of the vectorised passes,
    /// against brute-force least squares and a direct scan of the body disc.
    #[test]
    fn bands_of_rows_on_threads_give_the_same_fit_bit_for_bit() {
        let g = grid(41, SPAN + 37, 0.25);
        let mut z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / g.cols) as f64, (i % g.cols) as f64);
                (1700.0 + (0.9 * r).sin() * 0.3 + (0.41 * c).cos() * 0.5 + 0.01 * r * c) as f32
            })
            .collect();
        z[20 * g.cols + 100] = f32::NAN;
        let one = fit(&z, &g, 2.0, 1.2).unwrap();
        for threads in [2, 3, 7, 100] {
            let many = fit_threads(&z, &g, 2.0, 1.2, threads).unwrap();
            let bits = |f: &FootprintFit| {
                [
                    &f.plane_m,
                    &f.gradient_east,
                    &f.gradient_north,
                    &f.tilt_deg,
                    &f.rms_m,
                    &f.max_abs_residual_m,
                    &f.body_max_residual_m,
                    &f.curvature_per_m,
                ]
                .iter()
                .flat_map(|l| l.iter().map(|v| v.to_bits()))
                .collect::<Vec<_>>()
            };
            assert!(bits(&one) == bits(&many), "{threads} threads");
        }
    }

    #[test]
    fn every_centre_matches_brute_force_across_spans_and_holes() {
        let g = grid(24, SPAN + 37, 0.25);
        let mut z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / g.cols) as f64, (i % g.cols) as f64);
                (1700.0 + (0.9 * r).sin() * 0.3 + (0.41 * c).cos() * 0.5 + 0.01 * r * c
                    - 0.002 * c * c) as f32
            })
            .collect();
        z[11 * g.cols + 100] = f32::NAN;
        z[3 * g.cols + SPAN + 5] = f32::INFINITY;
        let (radius, body_radius) = (2.0, 1.2);
        // Both forms of the residual pass, whichever this CPU runs by default.
        for fused in [false, true] {
            let f = fit_with(&z, &g, (radius, body_radius), 1, fused).unwrap();
            every_centre_matches_brute_force(&z, &g, (radius, body_radius), &f);
        }
    }

    fn every_centre_matches_brute_force(
        z: &[f32],
        g: &GridGeometry,
        (radius, body_radius): (f64, f64),
        f: &FootprintFit,
    ) {
        let disc = Disc::new(radius / g.cell_size_m);
        let body = Disc::new(body_radius / g.cell_size_m);
        let reach = disc.reach();
        let mut checked = 0;
        for row in 0..g.rows {
            for col in 0..g.cols {
                let at = row * g.cols + col;
                let inside =
                    row >= reach && col >= reach && row + reach < g.rows && col + reach < g.cols;
                let whole = inside
                    && disc.chords().iter().all(|&(dy, half)| {
                        (-(half as isize)..=half as isize).all(|dx| {
                            let r = (row as isize + dy) as usize;
                            z[r * g.cols + (col as isize + dx) as usize].is_finite()
                        })
                    });
                if !whole {
                    assert!(f.tilt_deg[at].is_nan() && f.max_abs_residual_m[at].is_nan());
                    continue;
                }
                let [c, ge, gn, rms, maxabs] = brute(z, g, row, col, radius);
                assert!(
                    (f64::from(f.plane_m[at]) - c).abs() < 1e-3,
                    "plane at {row},{col}"
                );
                assert!((f64::from(f.gradient_east[at]) - ge).abs() < 1e-5, "ge");
                assert!((f64::from(f.gradient_north[at]) - gn).abs() < 1e-5, "gn");
                assert!(
                    (f64::from(f.rms_m[at]) - rms).abs() < 1e-3,
                    "rms at {row},{col}"
                );
                let got = f64::from(f.max_abs_residual_m[at]);
                assert!(
                    (got - maxabs).abs() < 1e-3,
                    "max at {row},{col}: {got} vs {maxabs}"
                );
                // The body disc's highest residual, directly.
                let mut body_hi = f64::NEG_INFINITY;
                for &(dy, half) in body.chords() {
                    for dx in -(half as isize)..=half as isize {
                        let (r, cc) = ((row as isize + dy) as usize, (col as isize + dx) as usize);
                        let (e, n) = (dx as f64 * 0.25, -(dy as f64) * 0.25);
                        let res = f64::from(z[r * g.cols + cc]) - (c + ge * e + gn * n);
                        body_hi = body_hi.max(res);
                    }
                }
                let got = f64::from(f.body_max_residual_m[at]);
                assert!(
                    (got - body_hi).abs() < 1e-3,
                    "body at {row},{col}: {got} vs {body_hi}"
                );
                checked += 1;
            }
        }
        assert!(checked > 2000, "{checked}");
    }

    #[test]
    fn a_bowl_has_positive_curvature_and_a_rock_shows_in_the_residuals() {
        let g = grid(41, 41, 0.1);
        // z = 0.5 (x² + y²): mean curvature 1 /m.
        let mut z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / g.cols) as f64 - 20.0, (i % g.cols) as f64 - 20.0);
                (0.5 * (r * r + c * c) * 0.01) as f32
            })
            .collect();
        let f = fit(&z, &g, 1.0, 0.5).unwrap();
        let at = 20 * g.cols + 20;
        assert!(
            (f.curvature_per_m[at] - 1.0).abs() < 1e-3,
            "{}",
            f.curvature_per_m[at]
        );
        // A 0.3 m spike under the body of flat ground.
        z.fill(2.0);
        z[at + 2] += 0.3;
        let f = fit(&z, &g, 1.0, 0.5).unwrap();
        assert!(
            f.body_max_residual_m[at] > 0.25,
            "{}",
            f.body_max_residual_m[at]
        );
        assert!(f.max_abs_residual_m[at] > 0.25);
    }

    #[test]
    fn an_unknown_cell_spoils_every_footprint_that_holds_it() {
        let g = grid(30, 30, 0.25);
        let mut z = vec![5.0f32; g.len()];
        z[15 * 30 + 15] = f32::NAN;
        let f = fit(&z, &g, 1.0, 0.5).unwrap();
        assert!(f.tilt_deg[15 * 30 + 15].is_nan());
        assert!(f.tilt_deg[15 * 30 + 18].is_nan()); // 0.75 m away: inside the disc
        assert_eq!(f.tilt_deg[15 * 30 + 20], 0.0); // 1.25 m away
        let m = disc_max(&z, &g, 0.5).unwrap();
        assert!(m[15 * 30 + 16].is_nan());
        assert_eq!(m[15 * 30 + 18], 5.0);
    }

    #[test]
    fn relief_near_the_edge_comes_from_the_clipped_footprint() {
        let g = grid(40, 40, 0.1);
        let mut z: Vec<f32> = (0..g.len()).map(|i| ((i % 40) as f32) * 0.01).collect();
        z[2 * 40 + 20] += 0.3; // a spike two cells from the north edge
        z[20 * 40 + 20] += 0.3; // and one in the middle
        let f = fit(&z, &g, 1.0, 0.5).unwrap();
        assert!(f.plane_m[2 * 40 + 20].is_nan());
        let r = relief(&z, &g, 1.0, &f.plane_m).unwrap();
        assert!(r[2 * 40 + 20] > 0.28, "{}", r[2 * 40 + 20]);
        assert!((r[20 * 40 + 20] - (z[20 * 40 + 20] - f.plane_m[20 * 40 + 20])).abs() < 1e-6);
        assert!(
            r[2 * 40 + 5].abs() < 1e-4,
            "a plane has no relief: {}",
            r[2 * 40 + 5]
        );
    }

    /// Relief where the footprint is clipped (edges, holes) against a direct least-squares fit
    /// over the known cells of the clipped disc.
    #[test]
    fn clipped_relief_matches_a_direct_fit() {
        let g = grid(30, 41, 0.1);
        let mut z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / g.cols) as f64, (i % g.cols) as f64);
                (900.0 + 0.02 * c - 0.01 * r + 0.05 * (0.7 * r).sin() * (0.3 * c).cos()) as f32
            })
            .collect();
        for &(r, c) in &[(15, 20), (15, 21), (16, 20), (4, 30), (25, 5)] {
            z[r * g.cols + c] = f32::NAN;
        }
        let radius = 1.0;
        let f = fit(&z, &g, radius, 0.5).unwrap();
        let r = relief(&z, &g, radius, &f.plane_m).unwrap();
        // Bands of rows on threads: the same values bit for bit.
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for threads in [2, 3, 7, 100] {
            let banded = relief_threads(&z, &g, radius, &f.plane_m, threads).unwrap();
            assert!(bits(&banded) == bits(&r), "{threads} threads");
        }
        let disc = Disc::new(radius / g.cell_size_m);
        let mut checked = 0;
        for row in 0..g.rows {
            for col in 0..g.cols {
                let i = row * g.cols + col;
                if !z[i].is_finite() || f.plane_m[i].is_finite() {
                    continue;
                }
                let mut pts = Vec::new();
                for &(dy, half) in disc.chords() {
                    for dx in -(half as isize)..=half as isize {
                        let (rr, cc) = (row as isize + dy, col as isize + dx);
                        if rr < 0 || cc < 0 || rr >= g.rows as isize || cc >= g.cols as isize {
                            continue;
                        }
                        let zj = z[rr as usize * g.cols + cc as usize];
                        if zj.is_finite() {
                            pts.push((dx as f64, -(dy as f64), f64::from(zj) - f64::from(z[i])));
                        }
                    }
                }
                if pts.len() < disc.count().div_ceil(4).max(3) {
                    assert!(r[i].is_nan(), "too few cells at {row},{col}");
                    continue;
                }
                let a = nalgebra::DMatrix::from_fn(pts.len(), 3, |k, j| match j {
                    0 => 1.0,
                    1 => pts[k].0,
                    _ => pts[k].1,
                });
                let b = nalgebra::DVector::from_iterator(pts.len(), pts.iter().map(|p| p.2));
                let x = (a.transpose() * &a)
                    .lu()
                    .solve(&(a.transpose() * &b))
                    .unwrap();
                let want = -x[0];
                assert!(
                    (f64::from(r[i]) - want).abs() < 1e-4,
                    "relief at {row},{col}: {} vs {want}",
                    r[i]
                );
                checked += 1;
            }
        }
        assert!(checked > 300, "{checked}");
    }

    #[test]
    fn bad_input_is_an_error() {
        let g = grid(10, 10, 1.0);
        assert!(matches!(
            fit(&[0.0; 5], &g, 2.0, 1.0),
            Err(FootprintError::Length { .. })
        ));
        assert!(matches!(
            fit(&[0.0; 100], &g, 6.0, 1.0),
            Err(FootprintError::TooLarge { .. })
        ));
        assert!(matches!(
            fit(&[0.0; 100], &g, f64::NAN, 1.0),
            Err(FootprintError::Radius(_))
        ));
    }
}
