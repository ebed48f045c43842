//! The landing sites on the iceoryx2 `sites` topic: [`SitesUpdate`] <-> [`ShmLandingSites`].
//!
//! pinpointd builds the answer from the newest hazard assessment with [`ranked`] (the same
//! `outputs::landing_site` and `outputs::egress_path` mappings that `GetLandingSite` and
//! `GetEgressPath` serve, so the numbers are bit for bit those of gRPC) and copies it into the
//! fixed payload with [`to_shm`]; a subscriber turns a received payload back with
//! [`from_shm`], which checks every field, since the payload is unchecked shared memory. The
//! two differ only where the fixed layout is smaller: at most [`MAX_SHM_SITES`] sites
//! (`sites_truncated`), at most [`MAX_SHM_EGRESS_WAYPOINTS`] waypoints of the best site's
//! egress path (the first ones; `waypoints_truncated`, with the whole path's count), and the
//! unavailable reason cut at [`SHM_TEXT_BYTES`] bytes.

use crate::shm::{
    MAX_SHM_EGRESS_WAYPOINTS, MAX_SHM_SITES, SHM_TEXT_BYTES, ShmEgressPath, ShmHeader,
    ShmLandingSite, ShmLandingSites, ShmText, site_flags,
};
use crate::v1;

use super::outputs;

/// One answer of the sites topic.
#[derive(Debug, Clone, PartialEq)]
pub struct SitesUpdate {
    /// The snapshot that published it.
    pub snapshot_seq: u64,
    /// That snapshot's mission time (the lander state's `t_ns`).
    pub t_ns: u64,
    /// The ranked sites, or why there are none (the text of `GetLandingSite`'s UNAVAILABLE).
    pub answer: Result<RankedSites, String>,
}

/// Ranked landing sites of one hazard assessment.
#[derive(Debug, Clone, PartialEq)]
pub struct RankedSites {
    /// Best first, as `GetLandingSite` answers with `top_k` = the number carried; `t_ns` is
    /// the assessed map's newest data.
    pub sites: v1::LandingSites,
    /// What the assessment knows of each site beyond the protobuf message, in the same order.
    pub details: Vec<SiteDetail>,
    /// The assessment ranked more sites than the topic carries.
    pub sites_truncated: bool,
    /// The best site's egress path as `GetEgressPath(0)` answers it (None: the egress check
    /// is off). From the topic: its first [`MAX_SHM_EGRESS_WAYPOINTS`] waypoints at most.
    pub egress_path: Option<v1::EgressPath>,
    /// Waypoints of the whole path (more than `egress_path` holds when truncated).
    pub egress_waypoints_total: usize,
}

impl RankedSites {
    /// The topic carries only the first waypoints of the best site's egress path.
    pub fn egress_truncated(&self) -> bool {
        self.egress_path
            .as_ref()
            .is_some_and(|p| self.egress_waypoints_total > p.waypoints_map_m.len())
    }
}

/// A site's figures that the protobuf `LandingSite` does not carry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiteDetail {
    /// The centre cell on the assessed map.
    pub row: u32,
    pub col: u32,
    /// Body clearance over the resting plane, m.
    pub clearance_m: f64,
    /// Distance to the nearest hazard cell, m.
    pub hazard_distance_m: f64,
    pub leg_strain: f64,
    /// Safety probability, 0 to 1.
    pub safety: f64,
    /// Mean panel power per unit of sunlight at the recommended yaw (None without a sun).
    pub solar_power: Option<f64>,
    /// The egress check (None when it is off).
    pub egress: Option<SiteEgress>,
}

/// The outcome of a site's egress check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiteEgress {
    pub feasible: bool,
    /// Straight-line distance from the site to the path's end, m.
    pub reach_m: f64,
}

/// Every ranked site of an assessment (`sites` best first, on the map `layers`, whose newest
/// data is at `map_t_ns`), as the API serves them.
pub fn ranked(
    sites: &[pinpoint_core::hazard::Site],
    layers: &pinpoint_core::hazard::HazardLayers,
    map_t_ns: u64,
) -> RankedSites {
    let egress_path = sites.first().and_then(|s| outputs::egress_path(s, layers));
    RankedSites {
        sites: v1::LandingSites {
            sites: sites.iter().map(outputs::landing_site).collect(),
            t_ns: map_t_ns,
        },
        details: sites
            .iter()
            .map(|s| SiteDetail {
                row: u32::try_from(s.row).unwrap_or(u32::MAX),
                col: u32::try_from(s.col).unwrap_or(u32::MAX),
                clearance_m: s.clearance_m,
                hazard_distance_m: s.hazard_distance_m,
                leg_strain: s.leg_strain,
                safety: s.safety,
                solar_power: s.solar_power,
                egress: s.egress.as_ref().map(|e| SiteEgress {
                    feasible: e.feasible,
                    reach_m: e.reach_m,
                }),
            })
            .collect(),
        sites_truncated: false,
        egress_waypoints_total: egress_path.as_ref().map_or(0, |p| p.waypoints_map_m.len()),
        egress_path,
    }
}

/// Why a received sites payload cannot be read. Names the field and what was wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SitesDecodeError {
    #[error("{field}: {what}")]
    Field { field: String, what: String },
}

fn bad(field: impl Into<String>, what: impl Into<String>) -> SitesDecodeError {
    SitesDecodeError::Field {
        field: field.into(),
        what: what.into(),
    }
}

fn site_to_shm(site: &v1::LandingSite, detail: Option<&SiteDetail>) -> ShmLandingSite {
    let p = site.position_map_m.unwrap_or_default();
    let mut flags = 0;
    let mut out = ShmLandingSite {
        position_map_m: [p.x, p.y, p.z],
        score: site.score,
        slope_rad: site.slope_rad,
        roughness_m: site.roughness_m,
        yaw_rad: site.yaw_rad,
        egress_length_m: site.egress_length_m,
        ..Default::default()
    };
    if let Some(d) = detail {
        out.row = d.row;
        out.col = d.col;
        out.clearance_m = d.clearance_m;
        out.hazard_distance_m = d.hazard_distance_m;
        out.leg_strain = d.leg_strain;
        out.safety = d.safety;
        if let Some(power) = d.solar_power {
            out.solar_power = power;
            flags |= site_flags::HAS_SOLAR_POWER;
        }
        if let Some(e) = d.egress {
            out.egress_reach_m = e.reach_m;
            flags |= site_flags::EGRESS_CHECKED;
            if e.feasible {
                flags |= site_flags::EGRESS_FEASIBLE;
            }
        }
    }
    out.flags = flags;
    out
}

fn path_to_shm(path: &v1::EgressPath, total: usize) -> ShmEgressPath {
    let mut out = ShmEgressPath {
        length_m: path.length_m,
        reach_m: path.reach_m,
        ..Default::default()
    };
    for (dst, w) in out.waypoints_map_m.iter_mut().zip(&path.waypoints_map_m) {
        *dst = [w.x, w.y, w.z];
    }
    let total = total.max(path.waypoints_map_m.len());
    let count = total
        .min(path.waypoints_map_m.len())
        .min(MAX_SHM_EGRESS_WAYPOINTS);
    out.waypoint_count = count as u32;
    out.waypoint_total = u32::try_from(total).unwrap_or(u32::MAX);
    out.waypoints_truncated = u32::from(total > count);
    out
}

/// The header and payload for the sites topic.
pub fn to_shm(update: &SitesUpdate) -> (ShmHeader, ShmLandingSites) {
    let mut payload = ShmLandingSites::default();
    match &update.answer {
        Ok(r) if !r.sites.sites.is_empty() => {
            payload.available = 1;
            payload.map_t_ns = r.sites.t_ns;
            for (i, (dst, site)) in payload.sites.iter_mut().zip(&r.sites.sites).enumerate() {
                *dst = site_to_shm(site, r.details.get(i));
            }
            payload.site_count = r.sites.sites.len().min(MAX_SHM_SITES) as u32;
            payload.sites_truncated =
                u32::from(r.sites_truncated || r.sites.sites.len() > MAX_SHM_SITES);
            if let Some(path) = &r.egress_path {
                payload.has_egress_path = 1;
                payload.egress_path = path_to_shm(path, r.egress_waypoints_total);
            }
        }
        Ok(_) => {
            payload.reason = ShmText::new("the hazard assessment ranked no site");
        }
        Err(reason) => payload.reason = ShmText::new(reason),
    }
    // The publisher id is a constant that fits the header.
    let mut header = ShmHeader::new(0, 0, crate::shm::STATE_PUBLISHER_ID).unwrap_or_default();
    header.t_ns = update.t_ns;
    header.seq = update.snapshot_seq;
    (header, payload)
}

fn text(field: &str, t: &ShmText) -> Result<String, SitesDecodeError> {
    if t.len as usize > SHM_TEXT_BYTES {
        return Err(bad(
            field,
            format!("length {} exceeds {SHM_TEXT_BYTES} bytes", t.len),
        ));
    }
    std::str::from_utf8(t.as_bytes())
        .map(str::to_owned)
        .map_err(|e| bad(field, format!("not UTF-8: {e}")))
}

fn boolean(field: &str, v: u32) -> Result<bool, SitesDecodeError> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        other => Err(bad(field, format!("must be 0 or 1, got {other}"))),
    }
}

fn finite(field: String, v: f64) -> Result<f64, SitesDecodeError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(bad(field, format!("{v} is not finite")))
    }
}

fn site_from_shm(
    i: usize,
    s: &ShmLandingSite,
) -> Result<(v1::LandingSite, SiteDetail), SitesDecodeError> {
    let field = |name: &str| format!("sites[{i}].{name}");
    let known =
        site_flags::EGRESS_CHECKED | site_flags::EGRESS_FEASIBLE | site_flags::HAS_SOLAR_POWER;
    if s.flags & !known != 0 {
        return Err(bad(
            field("flags"),
            format!("unknown bits {:#x}", s.flags & !known),
        ));
    }
    let checked = s.flags & site_flags::EGRESS_CHECKED != 0;
    if !checked && s.flags & site_flags::EGRESS_FEASIBLE != 0 {
        return Err(bad(
            field("flags"),
            "egress feasible without an egress check",
        ));
    }
    if let Some(k) = s.position_map_m.iter().position(|v| !v.is_finite()) {
        return Err(bad(
            field("position_map_m"),
            format!("component {k} is not finite"),
        ));
    }
    let [x, y, z] = s.position_map_m;
    let egress_length_m = finite(field("egress_length_m"), s.egress_length_m)?;
    if egress_length_m < 0.0 {
        return Err(bad(
            field("egress_length_m"),
            format!("{egress_length_m} is negative"),
        ));
    }
    if s.hazard_distance_m.is_nan() || s.hazard_distance_m < 0.0 {
        return Err(bad(
            field("hazard_distance_m"),
            format!("{} is not a distance", s.hazard_distance_m),
        ));
    }
    let site = v1::LandingSite {
        position_map_m: Some(v1::Vector3 { x, y, z }),
        score: finite(field("score"), s.score)?,
        slope_rad: finite(field("slope_rad"), s.slope_rad)?,
        roughness_m: finite(field("roughness_m"), s.roughness_m)?,
        yaw_rad: finite(field("yaw_rad"), s.yaw_rad)?,
        egress_length_m,
    };
    let detail = SiteDetail {
        row: s.row,
        col: s.col,
        clearance_m: finite(field("clearance_m"), s.clearance_m)?,
        hazard_distance_m: s.hazard_distance_m,
        leg_strain: finite(field("leg_strain"), s.leg_strain)?,
        safety: finite(field("safety"), s.safety)?,
        solar_power: if s.flags & site_flags::HAS_SOLAR_POWER != 0 {
            Some(finite(field("solar_power"), s.solar_power)?)
        } else {
            None
        },
        egress: if checked {
            Some(SiteEgress {
                feasible: s.flags & site_flags::EGRESS_FEASIBLE != 0,
                reach_m: finite(field("egress_reach_m"), s.egress_reach_m)?,
            })
        } else {
            None
        },
    };
    Ok((site, detail))
}

fn path_from_shm(p: &ShmEgressPath) -> Result<(v1::EgressPath, usize), SitesDecodeError> {
    let count = p.waypoint_count as usize;
    if count > MAX_SHM_EGRESS_WAYPOINTS {
        return Err(bad(
            "egress_path.waypoint_count",
            format!("{count} exceeds {MAX_SHM_EGRESS_WAYPOINTS}"),
        ));
    }
    let total = p.waypoint_total as usize;
    if total < count {
        return Err(bad(
            "egress_path.waypoint_total",
            format!("{total} is less than waypoint_count {count}"),
        ));
    }
    let truncated = boolean("egress_path.waypoints_truncated", p.waypoints_truncated)?;
    if truncated != (total > count) {
        return Err(bad(
            "egress_path.waypoints_truncated",
            format!("{truncated} with {count} of {total} waypoints"),
        ));
    }
    let waypoints = p
        .waypoints_map_m
        .iter()
        .take(count)
        .enumerate()
        .map(|(i, &[x, y, z])| {
            let field = format!("egress_path.waypoints_map_m[{i}]");
            // The height is NaN where the waypoint is off the DEM (as GetEgressPath says).
            if !(x.is_finite() && y.is_finite()) || z.is_infinite() {
                return Err(bad(field, format!("({x}, {y}, {z}) is not a map point")));
            }
            Ok(v1::Vector3 { x, y, z })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let length_m = finite("egress_path.length_m".into(), p.length_m)?;
    let reach_m = finite("egress_path.reach_m".into(), p.reach_m)?;
    Ok((
        v1::EgressPath {
            waypoints_map_m: waypoints,
            length_m,
            reach_m,
        },
        total,
    ))
}

/// A received answer, every field checked.
pub fn from_shm(header: &ShmHeader, p: &ShmLandingSites) -> Result<SitesUpdate, SitesDecodeError> {
    let available = boolean("available", p.available)?;
    let count = p.site_count as usize;
    if count > MAX_SHM_SITES {
        return Err(bad(
            "site_count",
            format!("{count} exceeds {MAX_SHM_SITES}"),
        ));
    }
    let sites_truncated = boolean("sites_truncated", p.sites_truncated)?;
    let has_path = boolean("has_egress_path", p.has_egress_path)?;
    let answer = if available {
        if count == 0 {
            return Err(bad("site_count", "0 with available = 1"));
        }
        let mut sites = Vec::with_capacity(count);
        let mut details = Vec::with_capacity(count);
        for (i, s) in p.sites.iter().take(count).enumerate() {
            let (site, detail) = site_from_shm(i, s)?;
            sites.push(site);
            details.push(detail);
        }
        let (egress_path, egress_waypoints_total) = if has_path {
            let (path, total) = path_from_shm(&p.egress_path)?;
            (Some(path), total)
        } else {
            (None, 0)
        };
        Ok(RankedSites {
            sites: v1::LandingSites {
                sites,
                t_ns: p.map_t_ns,
            },
            details,
            sites_truncated,
            egress_path,
            egress_waypoints_total,
        })
    } else {
        if count != 0 {
            return Err(bad("site_count", format!("{count} with available = 0")));
        }
        if sites_truncated || has_path {
            return Err(bad(
                if has_path {
                    "has_egress_path"
                } else {
                    "sites_truncated"
                },
                "set with available = 0",
            ));
        }
        Err(text("reason", &p.reason)?)
    };
    Ok(SitesUpdate {
        snapshot_seq: header.seq,
        t_ns: header.t_ns,
        answer,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site(i: usize) -> (v1::LandingSite, SiteDetail) {
        let f = i as f64;
        (
            v1::LandingSite {
                position_map_m: Some(v1::Vector3 {
                    x: 10.0 + f,
                    y: -20.0 - f,
                    z: -3.25,
                }),
                score: 0.9 - 0.01 * f,
                slope_rad: 0.05,
                roughness_m: 0.02,
                yaw_rad: 1.5,
                egress_length_m: 61.5,
            },
            SiteDetail {
                row: 100 + i as u32,
                col: 200,
                clearance_m: 0.3,
                hazard_distance_m: 7.5,
                leg_strain: 0.1,
                safety: 1.0,
                solar_power: i.is_multiple_of(2).then_some(0.8),
                egress: Some(SiteEgress {
                    feasible: true,
                    reach_m: 60.2,
                }),
            },
        )
    }

    fn waypoints(n: usize) -> Vec<v1::Vector3> {
        (0..n)
            .map(|k| v1::Vector3 {
                x: k as f64 * 0.5,
                y: 1.0,
                // Off the map: NaN height, as GetEgressPath gives it.
                z: if k == 1 { f64::NAN } else { -3.0 },
            })
            .collect()
    }

    fn sample(n_sites: usize, n_waypoints: usize) -> SitesUpdate {
        let (sites, details) = (0..n_sites).map(site).unzip();
        SitesUpdate {
            snapshot_seq: 77,
            t_ns: 12_500_000_000,
            answer: Ok(RankedSites {
                sites: v1::LandingSites {
                    sites,
                    t_ns: 12_000_000_000,
                },
                details,
                sites_truncated: false,
                egress_path: Some(v1::EgressPath {
                    waypoints_map_m: waypoints(n_waypoints),
                    length_m: 61.5,
                    reach_m: 60.2,
                }),
                egress_waypoints_total: n_waypoints,
            }),
        }
    }

    /// Equal, with NaN heights equal to each other.
    fn same(a: &SitesUpdate, b: &SitesUpdate) -> bool {
        format!("{a:?}") == format!("{b:?}")
    }

    fn ranked_of(u: &SitesUpdate) -> &RankedSites {
        u.answer.as_ref().unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn the_payload_has_a_fixed_documented_size() {
        assert_eq!(size_of::<ShmLandingSite>(), 128);
        assert_eq!(size_of::<ShmLandingSites>(), 4280);
    }

    #[test]
    fn sites_round_trip() {
        let update = sample(3, 40);
        let (header, payload) = to_shm(&update);
        assert_eq!(header.sensor_id_bytes(), b"pinpointd");
        assert_eq!((header.seq, header.t_ns), (77, 12_500_000_000));
        let back = from_shm(&header, &payload).unwrap_or_else(|e| panic!("{e}"));
        assert!(same(&update, &back), "{update:?}\n!=\n{back:?}");
        assert!(!ranked_of(&back).egress_truncated());
    }

    #[test]
    fn without_egress_or_sun_the_optional_parts_stay_absent() {
        let mut update = sample(2, 0);
        if let Ok(r) = &mut update.answer {
            r.egress_path = None;
            r.egress_waypoints_total = 0;
            for (s, d) in r.sites.sites.iter_mut().zip(&mut r.details) {
                s.egress_length_m = 0.0;
                d.egress = None;
                d.solar_power = None;
            }
        }
        let (header, payload) = to_shm(&update);
        assert_eq!(payload.has_egress_path, 0);
        let back = from_shm(&header, &payload).unwrap_or_else(|e| panic!("{e}"));
        assert!(same(&update, &back), "{update:?}\n!=\n{back:?}");
    }

    #[test]
    fn unavailable_round_trips_with_its_reason() {
        let update = SitesUpdate {
            snapshot_seq: 3,
            t_ns: 1_000,
            answer: Err("no DEM has been fused yet".into()),
        };
        let (header, payload) = to_shm(&update);
        assert_eq!((payload.available, payload.site_count), (0, 0));
        let back = from_shm(&header, &payload).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back, update);
    }

    #[test]
    fn a_long_egress_path_and_many_sites_are_truncated_and_flagged() {
        let update = sample(MAX_SHM_SITES + 3, MAX_SHM_EGRESS_WAYPOINTS + 50);
        let (header, payload) = to_shm(&update);
        assert_eq!(payload.site_count as usize, MAX_SHM_SITES);
        assert_eq!(payload.sites_truncated, 1);
        assert_eq!(
            payload.egress_path.waypoint_count as usize,
            MAX_SHM_EGRESS_WAYPOINTS
        );
        assert_eq!(
            payload.egress_path.waypoint_total as usize,
            MAX_SHM_EGRESS_WAYPOINTS + 50
        );
        assert_eq!(payload.egress_path.waypoints_truncated, 1);
        let back = from_shm(&header, &payload).unwrap_or_else(|e| panic!("{e}"));
        let (orig, got) = (ranked_of(&update), ranked_of(&back));
        assert!(got.sites_truncated && got.egress_truncated());
        assert_eq!(got.egress_waypoints_total, MAX_SHM_EGRESS_WAYPOINTS + 50);
        assert_eq!(got.sites.sites[..], orig.sites.sites[..MAX_SHM_SITES]);
        let (op, gp) = (
            orig.egress_path.as_ref().unwrap_or_else(|| panic!("path")),
            got.egress_path.as_ref().unwrap_or_else(|| panic!("path")),
        );
        assert_eq!(gp.waypoints_map_m.len(), MAX_SHM_EGRESS_WAYPOINTS);
        assert_eq!(
            format!("{:?}", gp.waypoints_map_m),
            format!("{:?}", &op.waypoints_map_m[..MAX_SHM_EGRESS_WAYPOINTS])
        );
        // The length and reach are the whole path's.
        assert_eq!((gp.length_m, gp.reach_m), (op.length_m, op.reach_m));
    }

    #[test]
    fn bad_payloads_name_the_field() {
        let (header, payload) = to_shm(&sample(3, 10));
        type Damage = Box<dyn Fn(&mut ShmLandingSites)>;
        let cases: Vec<(Damage, &str)> = vec![
            (Box::new(|s| s.available = 2), "available"),
            (Box::new(|s| s.site_count = 99), "site_count"),
            (Box::new(|s| s.site_count = 0), "site_count"),
            (Box::new(|s| s.sites_truncated = 7), "sites_truncated"),
            (
                Box::new(|s| s.sites[1].position_map_m[0] = f64::NAN),
                "sites[1].position_map_m",
            ),
            (
                Box::new(|s| s.sites[0].yaw_rad = f64::NAN),
                "sites[0].yaw_rad",
            ),
            (
                Box::new(|s| s.sites[2].score = f64::INFINITY),
                "sites[2].score",
            ),
            (
                Box::new(|s| s.sites[0].hazard_distance_m = f64::NAN),
                "sites[0].hazard_distance_m",
            ),
            (
                Box::new(|s| s.sites[0].egress_length_m = -1.0),
                "sites[0].egress_length_m",
            ),
            (Box::new(|s| s.sites[0].flags = 0x40), "sites[0].flags"),
            (
                Box::new(|s| s.sites[0].flags = site_flags::EGRESS_FEASIBLE),
                "sites[0].flags",
            ),
            (
                Box::new(|s| s.sites[0].solar_power = f64::NAN),
                "sites[0].solar_power",
            ),
            (
                Box::new(|s| s.egress_path.waypoint_count = 1000),
                "egress_path.waypoint_count",
            ),
            (
                Box::new(|s| s.egress_path.waypoint_total = 2),
                "egress_path.waypoint_total",
            ),
            (
                Box::new(|s| s.egress_path.waypoints_truncated = 1),
                "egress_path.waypoints_truncated",
            ),
            (
                Box::new(|s| s.egress_path.waypoints_map_m[3][1] = f64::NAN),
                "egress_path.waypoints_map_m[3]",
            ),
            (
                Box::new(|s| s.egress_path.length_m = f64::NAN),
                "egress_path.length_m",
            ),
            (
                Box::new(|s| {
                    s.available = 0;
                    s.site_count = 0;
                    s.has_egress_path = 0;
                    s.reason.len = 2;
                    s.reason.bytes[0] = 0xff;
                }),
                "reason",
            ),
            (
                Box::new(|s| {
                    s.available = 0;
                    s.site_count = 0;
                    s.has_egress_path = 0;
                    s.reason.len = 500;
                }),
                "reason",
            ),
            (Box::new(|s| s.available = 0), "site_count"),
            (
                Box::new(|s| {
                    s.available = 0;
                    s.site_count = 0;
                }),
                "has_egress_path",
            ),
        ];
        for (damage, field) in cases {
            let mut p = payload;
            damage(&mut p);
            match from_shm(&header, &p) {
                Err(SitesDecodeError::Field { field: f, what }) => {
                    assert_eq!(f, field, "{what}")
                }
                Ok(_) => panic!("{field}: damaged payload accepted"),
            }
        }
    }

    #[test]
    fn a_long_reason_is_cut_not_lost() {
        let reason = format!(
            "no feasible landing site on the newest DEM: {}",
            "x".repeat(300)
        );
        let update = SitesUpdate {
            snapshot_seq: 1,
            t_ns: 0,
            answer: Err(reason.clone()),
        };
        let (header, payload) = to_shm(&update);
        match from_shm(&header, &payload) {
            Ok(SitesUpdate { answer: Err(r), .. }) => {
                assert_eq!(r.len(), SHM_TEXT_BYTES);
                assert!(reason.starts_with(&r));
            }
            other => panic!("{other:?}"),
        }
    }
}
