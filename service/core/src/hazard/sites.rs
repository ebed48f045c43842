//! Landing-site selection: a moving-window scan of the safe cells, ranked by a documented
//! score, each candidate checked exactly at every allowed yaw, the yaw chosen for the solar
//! panel, and the rover egress checked in rank order.
//!
//! # Score
//!
//! Each term is in [0, 1] (1 best); the score is their weighted mean ([`SiteWeights`]):
//!
//! - `safety`: the safety probability ([`super::layers`]);
//! - `margin`: (hazard distance − (footprint radius + keep-out)) / footprint radius, capped at 1;
//! - `target`: 1 − distance to the target / the map's half-diagonal (the target defaults to the
//!   map's centre);
//! - `slope`: 1 − resting tilt / max tilt;
//! - `roughness`: 1 − RMS roughness / max step;
//! - `illumination`: mean panel power over the sun positions, per unit of sunlight (only when
//!   suns are given);
//! - `egress`: straight-line reach / path length of the rover's egress (only when egress is
//!   checked).
//!
//! # Order of work
//!
//! 1. Every safe cell gets the score without the egress term, and the cells are taken in that
//!    order. A cell that becomes a site suppresses every cell within `min_separation_m`
//!    (non-maximum suppression); one refused by the checks below suppresses a quarter of that
//!    (its neighbours share its trouble); one refused for egress the whole separation.
//! 2. Each candidate is checked exactly: at every allowed yaw the lander rests on
//!    its legs, and the body must clear the resting plane (not just the fitted one) over the body
//!    disc. The estimates are noisy, and picking the best of many favours those that are low by
//!    chance, so with a DEM sigma s (the footprint's RMS sigma) each limit must hold with
//!    `sigma_margin` (k, default 3) sigmas to spare: tan(tilt) + (k + 1)·s·√2/(2R) ≤
//!    tan(max_tilt) (two pads' noise over the 2R baseline, one sigma more for the bias of
//!    choosing the lowest estimate: measured, the chosen sites' true tilt exceeds the estimate
//!    by 0.5 degrees at the median and 1.9 at worst at 2.5 cm of noise), strain + 2s/max_step ≤ 1 (a pad reads high rather
//!    than low: it is the highest of several noisy cells) and clearance > k·s; and no cell under
//!    the landing footprint (R + pad radius) may have a relief or step above `max_step − s`
//!    (a rock just over the limit reads low by about the noise). Without a sigma these margins
//!    are 0. On 200 simulated worlds (`service/sim/tests/hazard_truth.rs`, 2-3 cm noise) these
//!    margins make every chosen site truly safe; `max_step − 2s` refused sites on seeds with
//!    comfortably safe ground.
//!    Among the yaws that pass, the one with the most panel power wins (then the least tilt).
//! 3. The egress check (a closure, so that this module needs no planner) runs on the candidates
//!    that pass, in order, until `top_k` sites have a feasible egress or `max_checks` candidates
//!    have been tried. It is handed them in waves of as many as could all still be needed, so
//!    that it can run a wave's searches side by side; the outcome is the same as one at a time.
//!    The returned sites are ordered by their final score.

// Every index is a cell of the layers' grid, from the layers themselves or checked against the
// grid's extent.
#![allow(clippy::indexing_slicing)]

use crate::hazard::LanderModel;
use crate::hazard::illumination::{self, SunDirection};
use crate::hazard::layers::HazardLayers;

/// Weights of the score's terms (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SiteWeights {
    pub safety: f64,
    pub margin: f64,
    pub target: f64,
    pub slope: f64,
    pub roughness: f64,
    pub illumination: f64,
    pub egress: f64,
}

impl Default for SiteWeights {
    fn default() -> Self {
        SiteWeights {
            safety: 2.0,
            margin: 1.0,
            target: 1.0,
            slope: 1.0,
            roughness: 1.0,
            illumination: 1.0,
            egress: 0.5,
        }
    }
}

/// What to select.
#[derive(Debug, Clone, PartialEq)]
pub struct SiteRequest {
    /// How many sites to return.
    pub top_k: usize,
    /// The target point (map frame, m); None: the map's centre.
    pub target_m: Option<(f64, f64)>,
    /// Candidates closer than this to a better one are suppressed, m; None: the footprint's
    /// diameter.
    pub min_separation_m: Option<f64>,
    /// Most candidates checked exactly.
    pub max_checks: usize,
    /// Most egress checks (each is a search over the map); the selection stops after this
    /// many refusals.
    pub max_egress_checks: usize,
    pub weights: SiteWeights,
    /// Sun positions for the panel (empty: illumination is not scored and the yaw takes the
    /// least tilt).
    pub suns: Vec<SunDirection>,
    /// How many of the DEM's sigmas a candidate's margins must keep (see the module docs);
    /// 0 with no sigma.
    pub sigma_margin: f64,
    /// Threads the hazard layers may use ([`crate::hazard::layers::compute_threads`]; 1: the
    /// calling thread only).
    pub threads: usize,
}

impl Default for SiteRequest {
    fn default() -> Self {
        SiteRequest {
            top_k: 5,
            target_m: None,
            min_separation_m: None,
            max_checks: 256,
            max_egress_checks: 16,
            weights: SiteWeights::default(),
            suns: Vec::new(),
            sigma_margin: 3.0,
            threads: 1,
        }
    }
}

/// The outcome of one egress check.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Egress {
    pub feasible: bool,
    pub length_m: f64,
    /// Straight-line distance from the site to the path's end, m.
    pub reach_m: f64,
    pub waypoints_m: Vec<(f64, f64)>,
    pub reason: Option<String>,
}

/// One chosen site.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Site {
    pub row: usize,
    pub col: usize,
    /// Map-frame (or the input grid's georeferenced) coordinates of the centre, m.
    pub x_m: f64,
    pub y_m: f64,
    /// Elevation of the resting plane under the centre, m.
    pub z_m: f64,
    /// Resting tilt on the legs at `yaw_deg`, degrees.
    pub tilt_deg: f64,
    /// RMS roughness over the footprint, m.
    pub roughness_m: f64,
    /// Body clearance over the resting plane at `yaw_deg`, m.
    pub clearance_m: f64,
    pub hazard_distance_m: f64,
    pub leg_strain: f64,
    pub safety: f64,
    pub score: f64,
    /// Heading of the body +x axis, degrees counterclockwise from east, in [0, 360).
    pub yaw_deg: f64,
    /// Mean panel power per unit of sunlight at that yaw (None without suns).
    pub solar_power: Option<f64>,
    /// The egress check (None when it was not asked for).
    pub egress: Option<Egress>,
}

/// The selection's answer.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SiteSelection {
    pub sites: Vec<Site>,
    /// Why there are fewer sites than asked for (empty when there are enough).
    pub reasons: Vec<String>,
    /// Ranked cells considered, candidates checked exactly, refused by the exact check,
    /// refused for egress.
    pub candidates: usize,
    pub checked: usize,
    pub refused_exact: usize,
    pub refused_egress: usize,
}

/// The rover egress checks of candidates (row, col), one outcome each, in their order.
pub type EgressChecks<'a> = dyn FnMut(&[(usize, usize)]) -> Vec<Egress> + 'a;

/// Selects sites from `layers`. `egress` checks the rover egress from candidates (None: egress
/// is not checked); it is handed them a few at a time, as many as could still all be needed,
/// so that it may check them side by side (see the loop below).
pub fn select(
    layers: &HazardLayers,
    lander: &LanderModel,
    request: &SiteRequest,
    mut egress: Option<&mut EgressChecks<'_>>,
) -> SiteSelection {
    let g = &layers.geometry;
    let (rows, cols) = (g.rows, g.cols);
    let cell = g.cell_size_m;
    let w = &request.weights;
    let target = request.target_m.unwrap_or_else(|| {
        (
            g.origin_east_m + cols as f64 * cell / 2.0,
            g.origin_north_m - rows as f64 * cell / 2.0,
        )
    });
    let half_diagonal = (rows as f64).hypot(cols as f64) * cell / 2.0;
    let keep_out = lander.footprint_radius_m + lander.keep_out_m;
    let use_sun = !request.suns.is_empty() && w.illumination > 0.0;
    // One shadow map per sun position, shared by every candidate (the layers' own when they
    // were computed for the same sun).
    let shadow_maps: Vec<Vec<f32>> = if use_sun {
        request
            .suns
            .iter()
            .map(|sun| {
                layers
                    .sun_lit
                    .iter()
                    .find(|(s, _)| s == sun)
                    .map(|(_, lit)| lit.clone())
                    .or_else(|| illumination::shadows(&layers.elevation_m, g, sun))
                    .unwrap_or_else(|| vec![0.0; rows * cols])
            })
            .collect()
    } else {
        Vec::new()
    };

    // Cell `i` at (row, col), passed in so that the scan over every cell needs no division.
    let terms_at = |i: usize, (row, col): (usize, usize), tilt_deg: f64| -> (f64, f64) {
        let (x, y) = g.cell_centre(row, col);
        let margin = ((f64::from(layers.hazard_distance_m[i]) - keep_out)
            / lander.footprint_radius_m)
            .clamp(0.0, 1.0);
        // Not `hypot` (a libm call, 3x the time of the rest of this line): the offsets are
        // map distances, far from overflow.
        let (dx, dy) = (x - target.0, y - target.1);
        let to_target = 1.0 - ((dx * dx + dy * dy).sqrt() / half_diagonal).min(1.0);
        let slope = (1.0 - tilt_deg / lander.max_tilt_deg).clamp(0.0, 1.0);
        let rough = (1.0 - f64::from(layers.fit.rms_m[i]) / lander.max_step_m).clamp(0.0, 1.0);
        let safety = f64::from(layers.safety[i]);
        let sum = w.safety * safety
            + w.margin * margin
            + w.target * to_target
            + w.slope * slope
            + w.roughness * rough;
        (sum, w.safety + w.margin + w.target + w.slope + w.roughness)
    };
    let base_terms = |i: usize, tilt_deg: f64| terms_at(i, (i / cols, i % cols), tilt_deg);

    // 1. Pre-scores and suppression.
    let mut ranked: Vec<(f64, usize)> = Vec::with_capacity(layers.counts.safe);
    for row in 0..rows {
        for col in 0..cols {
            let i = row * cols + col;
            if layers.safe[i] {
                let (sum, weight) = terms_at(i, (row, col), f64::from(layers.leg_tilt_deg[i]));
                ranked.push((sum / weight.max(f64::MIN_POSITIVE), i));
            }
        }
    }
    let separation = request
        .min_separation_m
        .unwrap_or(2.0 * lander.footprint_radius_m);
    let sep_cells = (separation / cell).max(0.0);
    // A refused candidate suppresses a quarter of the separation (its neighbours share its
    // trouble), an accepted site the whole separation.
    let refused_cells = sep_cells / 4.0;
    let order = |a: &(f64, usize), b: &(f64, usize)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
    // Each check consumes at most the disc it suppresses, so the best `keep` cells always hold
    // every cell the loop below can reach: only they need sorting.
    let disc_cells = |r: f64| (std::f64::consts::PI * (r + 1.0).powi(2)).ceil() as usize + 1;
    let keep = request
        .top_k
        .saturating_mul(disc_cells(sep_cells))
        .saturating_add(request.max_checks.saturating_mul(disc_cells(refused_cells)));
    if ranked.len() > keep {
        ranked.select_nth_unstable_by(keep, order);
        ranked.truncate(keep);
    }
    // Taken best first from a heap: the loop below stops after a few sites, so most of the
    // kept cells are never reached and need no place in a sorted order.
    let candidates = ranked.len();
    let mut ranked: std::collections::BinaryHeap<Ranked> = ranked.into_iter().map(Ranked).collect();
    let mut suppressed = vec![false; rows * cols];
    let suppress = |i: usize, radius: f64, suppressed: &mut Vec<bool>| {
        let (row, col) = ((i / cols) as isize, (i % cols) as isize);
        let reach = radius.floor() as isize;
        for dr in -reach..=reach {
            for dc in -reach..=reach {
                let (rr, cc) = (row + dr, col + dc);
                if rr < 0 || cc < 0 || rr >= rows as isize || cc >= cols as isize {
                    continue;
                }
                if ((dr * dr + dc * dc) as f64) <= radius * radius {
                    suppressed[rr as usize * cols + cc as usize] = true;
                }
            }
        }
    };

    // 2. and 3. Exact checks and egress, in rank order.
    let mut first_egress_reason: Option<String> = None;
    let mut out = SiteSelection {
        sites: Vec::new(),
        reasons: Vec::new(),
        candidates,
        checked: 0,
        refused_exact: 0,
        refused_egress: 0,
    };
    // In rank order, each candidate is checked exactly, then for its egress; a site or an
    // egress refusal suppresses the same disc (a refused egress is as blocked from the
    // neighbours), so which candidates reach the egress check does not depend on its
    // outcomes, only when the selection stops does. The candidates go to the egress check in
    // waves of as many as could all still be needed (neither the site count nor the refusal
    // count can reach its limit before a wave's last one), which makes the outcome, the counts
    // and the checks asked for the same as one candidate at a time.
    let mut exhausted = false;
    while !exhausted {
        let wanted = request.top_k.saturating_sub(out.sites.len());
        let wave_len = if egress.is_some() {
            wanted.min(request.max_egress_checks.saturating_sub(out.refused_egress))
        } else {
            wanted
        };
        if wave_len == 0 {
            break;
        }
        let mut wave: Vec<(Site, f64, f64)> = Vec::with_capacity(wave_len);
        while wave.len() < wave_len {
            if out.checked >= request.max_checks {
                exhausted = true;
                break;
            }
            let Some(Ranked((_, i))) = ranked.pop() else {
                exhausted = true;
                break;
            };
            if suppressed[i] {
                continue;
            }
            out.checked += 1;
            let Some(site) = check_exactly(layers, lander, request, i, &shadow_maps) else {
                out.refused_exact += 1;
                suppress(i, refused_cells, &mut suppressed);
                continue;
            };
            let (mut sum, mut weight) = base_terms(i, site.tilt_deg);
            if let Some(p) = site.solar_power {
                sum += w.illumination * p;
                weight += w.illumination;
            }
            suppress(i, sep_cells, &mut suppressed);
            wave.push((site, sum, weight));
        }
        let outcomes: Vec<Option<Egress>> = match egress.as_mut() {
            Some(check) => {
                let starts: Vec<(usize, usize)> =
                    wave.iter().map(|(site, ..)| (site.row, site.col)).collect();
                check(&starts).into_iter().map(Some).collect()
            }
            None => wave.iter().map(|_| None).collect(),
        };
        for ((mut site, mut sum, mut weight), e) in wave.into_iter().zip(outcomes) {
            if let Some(e) = e {
                if !e.feasible {
                    out.refused_egress += 1;
                    if first_egress_reason.is_none() {
                        first_egress_reason = e.reason.clone();
                    }
                    continue;
                }
                let straightness = if e.length_m > 0.0 {
                    (e.reach_m / e.length_m).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                sum += w.egress * straightness;
                weight += w.egress;
                site.egress = Some(e);
            }
            site.score = sum / weight.max(f64::MIN_POSITIVE);
            out.sites.push(site);
        }
    }
    out.sites
        .sort_by(|a, b| b.score.total_cmp(&a.score).then(a.row.cmp(&b.row)));
    if out.sites.len() < request.top_k {
        if layers.counts.safe == 0 {
            out.reasons = layers.counts.reasons(lander);
            if out.reasons.is_empty() {
                out.reasons.push("the map has no cell to check".into());
            }
        } else {
            out.reasons.push(format!(
                "{} safe cells; {} candidates checked in rank order: {} refused at every yaw by the exact leg, clearance and hazard check, {} without a feasible rover egress",
                layers.counts.safe,
                out.checked,
                out.refused_exact,
                out.refused_egress
            ));
            if let Some(reason) = first_egress_reason {
                out.reasons
                    .push(format!("the best candidate's egress: {reason}"));
            }
        }
    }
    out
}

/// A pre-scored candidate (score, cell): the greater is the higher score, then the lower cell
/// index (the order of the selection).
#[derive(Debug, Clone, Copy)]
struct Ranked((f64, usize));

impl Ord for Ranked {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        let ((a, i), (b, j)) = (self.0, other.0);
        a.total_cmp(&b).then(j.cmp(&i))
    }
}

impl PartialOrd for Ranked {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl PartialEq for Ranked {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other).is_eq()
    }
}

impl Eq for Ranked {}

/// The exact check of candidate `i` at every allowed yaw, keeping the best yaw.
fn check_exactly(
    layers: &HazardLayers,
    lander: &LanderModel,
    request: &SiteRequest,
    i: usize,
    shadow_maps: &[Vec<f32>],
) -> Option<Site> {
    let g = &layers.geometry;
    let (row, col) = (i / g.cols, i % g.cols);
    let use_sun = !shadow_maps.is_empty();
    let lit: Vec<(SunDirection, bool)> = request
        .suns
        .iter()
        .zip(shadow_maps)
        .map(|(sun, map)| (*sun, map.get(i).is_some_and(|&v| v == 1.0)))
        .collect();
    let sigma = f64::from(layers.footprint_sigma_m.get(i).copied().unwrap_or(0.0)).max(0.0);
    let k = request.sigma_margin.max(0.0);
    let tilt_margin =
        (k + 1.0) * sigma * std::f64::consts::SQRT_2 / (2.0 * lander.footprint_radius_m);
    // A pad's height errs by about the DEM's sigma (it reads high rather than low: it is the
    // highest of several noisy cells), so two sigmas cover the strain.
    let strain_margin = 2.0 * sigma / lander.max_step_m;
    if sigma > 0.0 && hazard_within(layers, lander, row, col, lander.max_step_m - 1.0 * sigma) {
        return None;
    }
    let tan_max = lander.max_tilt_tan();
    let mut best: Option<(f64, f64, f64, f64, crate::hazard::legs::LegContact)> = None;
    for &yaw in &lander.yaw_deg {
        let contact = layers.rest_at(lander, i, yaw)?;
        if !contact.within_limits(lander)
            || contact.tilt_deg.to_radians().tan() + tilt_margin > tan_max
            || contact.strain + strain_margin > 1.0
        {
            continue;
        }
        let clearance = lander.clearance_m - body_max_above(layers, lander, row, col, &contact)?;
        if clearance <= k * sigma {
            continue;
        }
        let power = if use_sun {
            let n = illumination::panel_normal(
                lander.panel_azimuth_deg,
                lander.panel_elevation_deg,
                yaw.to_radians(),
                contact.gradient,
            );
            illumination::panel_power(&n, &lit)
        } else {
            0.0
        };
        let better = best.as_ref().is_none_or(|b| {
            power > b.1 + 1e-12 || ((power - b.1).abs() <= 1e-12 && contact.tilt_deg < b.4.tilt_deg)
        });
        if better {
            best = Some((yaw, power, clearance, contact.tilt_deg, contact));
        }
    }
    let (yaw, power, clearance, tilt, contact) = best?;
    let (x, y) = g.cell_centre(row, col);
    Some(Site {
        row,
        col,
        x_m: x,
        y_m: y,
        z_m: contact.plane_at_centre_m,
        tilt_deg: tilt,
        roughness_m: f64::from(layers.fit.rms_m[i]),
        clearance_m: clearance,
        hazard_distance_m: f64::from(layers.hazard_distance_m[i]),
        leg_strain: contact.strain,
        safety: f64::from(layers.safety[i]),
        score: 0.0,
        yaw_deg: yaw.rem_euclid(360.0),
        solar_power: use_sun.then_some(power),
        egress: None,
    })
}

/// Whether any cell under the landing footprint (the pads' outer edge) around (row, col) has a
/// relief or a step above `limit_m` (or is unknown).
fn hazard_within(
    layers: &HazardLayers,
    lander: &LanderModel,
    row: usize,
    col: usize,
    limit_m: f64,
) -> bool {
    let g = &layers.geometry;
    let disc = crate::hazard::footprint::Disc::new(
        (lander.footprint_radius_m + lander.pad_radius_m) / g.cell_size_m,
    );
    let limit = limit_m as f32;
    for &(dy, half) in disc.chords() {
        let rr = row as isize + dy;
        if rr < 0 || rr >= g.rows as isize {
            return true;
        }
        for dx in -(half as isize)..=(half as isize) {
            let cc = col as isize + dx;
            if cc < 0 || cc >= g.cols as isize {
                return true;
            }
            let j = rr as usize * g.cols + cc as usize;
            let (relief, step) = (layers.relief_m[j], layers.step_m[j]);
            if !layers.elevation_m[j].is_finite() || relief.abs() > limit || step > limit {
                return true;
            }
        }
    }
    false
}

/// The highest ground above the resting plane over the body disc, m (None on unknown ground).
fn body_max_above(
    layers: &HazardLayers,
    lander: &LanderModel,
    row: usize,
    col: usize,
    contact: &crate::hazard::legs::LegContact,
) -> Option<f64> {
    let g = &layers.geometry;
    let cell = g.cell_size_m;
    let disc = crate::hazard::footprint::Disc::new(lander.body_radius_m / cell);
    let mut worst = f64::NEG_INFINITY;
    for &(dy, half) in disc.chords() {
        let rr = row as isize + dy;
        if rr < 0 || rr >= g.rows as isize {
            return None;
        }
        for dx in -(half as isize)..=(half as isize) {
            let cc = col as isize + dx;
            if cc < 0 || cc >= g.cols as isize {
                return None;
            }
            let z = f64::from(layers.elevation_m[rr as usize * g.cols + cc as usize]);
            if !z.is_finite() {
                return None;
            }
            let (e, n) = (dx as f64 * cell, -(dy as f64) * cell);
            let plane = contact.plane_at_centre_m + contact.gradient.0 * e + contact.gradient.1 * n;
            worst = worst.max(z - plane);
        }
    }
    Some(worst)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hazard::layers::{HazardInput, compute};
    use crate::terrain::GridGeometry;

    fn layers_of(
        z: &[f32],
        g: &GridGeometry,
        lander: &LanderModel,
        suns: &[SunDirection],
    ) -> HazardLayers {
        compute(
            &HazardInput {
                elevation_m: z,
                geometry: g,
                sigma_m: None,
                suns,
            },
            lander,
        )
        .unwrap()
    }

    fn world(g: &GridGeometry) -> Vec<f32> {
        // A gentle plane with a steep mound in the west half.
        (0..g.len())
            .map(|i| {
                let (r, c) = ((i / g.cols) as f64, (i % g.cols) as f64);
                let mound = 3.0 * (-((c - 20.0).powi(2) + (r - 40.0).powi(2)) / 60.0).exp();
                (10.0 + 0.01 * c + mound) as f32
            })
            .collect()
    }

    #[test]
    fn sites_are_safe_separated_and_ranked() {
        let g = GridGeometry::new(0.0, 0.0, 0.25, 80, 120).unwrap();
        let z = world(&g);
        let lander = LanderModel::default();
        let layers = layers_of(&z, &g, &lander, &[]);
        let sel = select(&layers, &lander, &SiteRequest::default(), None);
        assert_eq!(sel.sites.len(), 5, "{sel:?}");
        for s in &sel.sites {
            assert!(layers.safe[s.row * g.cols + s.col]);
            assert!(s.tilt_deg <= lander.max_tilt_deg && s.clearance_m > 0.0);
            // Away from the mound.
            assert!((s.col as f64 - 20.0).hypot(s.row as f64 - 40.0) > 8.0);
        }
        for pair in sel.sites.windows(2) {
            assert!(pair[0].score >= pair[1].score);
            let d = ((pair[0].row as f64 - pair[1].row as f64)
                .hypot(pair[0].col as f64 - pair[1].col as f64))
                * 0.25;
            assert!(d >= 4.0 - 1e-9, "{d}");
        }
    }

    #[test]
    fn the_yaw_follows_the_sun_and_egress_refusals_move_down_the_ranks() {
        let g = GridGeometry::new(0.0, 0.0, 0.25, 60, 60).unwrap();
        let z = vec![1.0f32; g.len()];
        let lander = LanderModel {
            yaw_deg: (0..24).map(|k| f64::from(k) * 15.0).collect(),
            ..LanderModel::default()
        };
        let sun = SunDirection {
            azimuth_deg: 0.0, // due north: yaw 90 (body +x north) faces it
            elevation_deg: 10.0,
        };
        let layers = layers_of(&z, &g, &lander, &[sun]);
        let request = SiteRequest {
            top_k: 1,
            suns: vec![sun],
            ..SiteRequest::default()
        };
        let mut calls = 0;
        let mut refuse_first = |starts: &[(usize, usize)]| {
            starts
                .iter()
                .map(|_| {
                    calls += 1;
                    Egress {
                        feasible: calls > 1,
                        length_m: 10.0,
                        reach_m: 9.0,
                        waypoints_m: vec![],
                        reason: None,
                    }
                })
                .collect()
        };
        let sel = select(&layers, &lander, &request, Some(&mut refuse_first));
        assert_eq!(sel.sites.len(), 1);
        assert_eq!(sel.refused_egress, 1);
        assert!(
            (sel.sites[0].yaw_deg - 90.0).abs() < 1e-9,
            "{}",
            sel.sites[0].yaw_deg
        );
        assert!(sel.sites[0].solar_power.unwrap() > 0.9);
    }

    #[test]
    fn egress_checks_come_in_waves_of_what_could_still_be_needed() {
        let g = GridGeometry::new(0.0, 0.0, 0.25, 80, 80).unwrap();
        let z = vec![1.0f32; g.len()];
        let lander = LanderModel::default();
        let layers = layers_of(&z, &g, &lander, &[]);
        let request = SiteRequest {
            top_k: 3,
            max_egress_checks: 2,
            ..SiteRequest::default()
        };
        // The second and fourth candidates refused.
        let mut waves: Vec<usize> = Vec::new();
        let mut calls = 0;
        let mut refuse = |starts: &[(usize, usize)]| {
            waves.push(starts.len());
            starts
                .iter()
                .map(|_| {
                    calls += 1;
                    Egress {
                        feasible: calls != 2 && calls != 4,
                        length_m: 10.0,
                        reach_m: 9.0,
                        waypoints_m: vec![],
                        reason: (calls == 2 || calls == 4).then(|| format!("blocked {calls}")),
                    }
                })
                .collect()
        };
        let sel = select(&layers, &lander, &request, Some(&mut refuse));
        // Three wanted, at most two refusals: a wave of 2 (the second refused), then of 1
        // (one refusal left; a site), then of 1 (refused: the limit), and nothing after it,
        // as one at a time would have gone.
        assert_eq!(waves, vec![2, 1, 1]);
        assert_eq!((sel.sites.len(), sel.refused_egress), (2, 2));
        assert_eq!(sel.checked, 4);
        assert!(
            sel.reasons.iter().any(|r| r.contains("blocked 2")),
            "{:?}",
            sel.reasons
        );
    }

    #[test]
    fn no_safe_cell_says_why() {
        let g = GridGeometry::new(0.0, 0.0, 0.25, 40, 40).unwrap();
        let z: Vec<f32> = (0..g.len()).map(|i| ((i % 40) as f32) * 0.1).collect(); // 22 deg
        let lander = LanderModel::default();
        let layers = layers_of(&z, &g, &lander, &[]);
        let sel = select(&layers, &lander, &SiteRequest::default(), None);
        assert!(sel.sites.is_empty());
        assert!(
            sel.reasons.iter().any(|r| r.contains("tilt")),
            "{:?}",
            sel.reasons
        );
    }
}
