//! Domain results -> protobuf messages.

use nalgebra::{Matrix3, Vector3};

use crate::v1;
use pinpoint_core::state::{
    AttitudeEstimate, Estimate, HealthStatus, LanderState, ScalarEstimate, SensorHealth,
    SlopeEstimate, VectorEstimate,
};
use pinpoint_core::terrain::GridGeometry;
use pinpoint_core::terrain::cell_mean::Dem;

pub fn vector3(v: &Vector3<f64>) -> v1::Vector3 {
    v1::Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn covariance(c: &Option<Matrix3<f64>>) -> Vec<f64> {
    // nalgebra is column-major; the wire is row-major.
    c.map(|c| c.transpose().as_slice().to_vec())
        .unwrap_or_default()
}

fn vector_estimate(e: &VectorEstimate) -> v1::Vector3Estimate {
    v1::Vector3Estimate {
        value: Some(vector3(&e.value)),
        covariance: covariance(&e.covariance),
        source: e.source.to_owned(),
    }
}

fn scalar_estimate(e: &ScalarEstimate) -> v1::ScalarEstimate {
    v1::ScalarEstimate {
        value: e.value,
        sigma: e.sigma.unwrap_or(f64::NAN),
        source: e.source.to_owned(),
    }
}

fn attitude_estimate(e: &AttitudeEstimate) -> v1::AttitudeEstimate {
    let q = e.attitude.quaternion();
    v1::AttitudeEstimate {
        attitude: Some(v1::Quaternion {
            w: q.w,
            x: q.i,
            y: q.j,
            z: q.k,
        }),
        covariance: covariance(&e.covariance),
        source: e.source.to_owned(),
    }
}

fn slope_estimate(e: &SlopeEstimate) -> v1::GroundSlope {
    v1::GroundSlope {
        slope_rad: e.slope_rad,
        sigma_rad: e.sigma_rad.unwrap_or(f64::NAN),
        aspect_rad: e.aspect_rad,
        source: e.source.to_owned(),
    }
}

fn health(h: &SensorHealth) -> v1::SensorHealth {
    let status = match h.status {
        HealthStatus::Ok => v1::SensorStatus::Ok,
        HealthStatus::Degraded => v1::SensorStatus::Degraded,
        HealthStatus::Stale => v1::SensorStatus::Stale,
        HealthStatus::Failed => v1::SensorStatus::Failed,
        HealthStatus::NoData => v1::SensorStatus::NoData,
    };
    v1::SensorHealth {
        sensor_id: h.sensor_id.as_str().to_owned(),
        kind: h.kind.as_str().to_owned(),
        status: status as i32,
        reason: h.reason.clone(),
        last_t_ns: h.last_t_ns,
    }
}

/// Puts an estimate into its field, or records why it is unavailable.
fn field<T, W>(
    name: &str,
    e: &Estimate<T>,
    to_wire: impl Fn(&T) -> W,
    unavailable: &mut Vec<v1::Unavailable>,
) -> Option<W> {
    match e {
        Ok(v) => Some(to_wire(v)),
        Err(u) => {
            unavailable.push(v1::Unavailable {
                field: name.to_owned(),
                reason: u.reason.clone(),
            });
            None
        }
    }
}

pub fn lander_state(s: &LanderState, snapshot_seq: u64) -> v1::LanderState {
    let mut un = Vec::new();
    v1::LanderState {
        t_ns: s.t_ns,
        position_map_m: field(
            "position_map_m",
            &s.position_map_m,
            vector_estimate,
            &mut un,
        ),
        velocity_map_m_s: field(
            "velocity_map_m_s",
            &s.velocity_map_m_s,
            vector_estimate,
            &mut un,
        ),
        velocity_body_m_s: field(
            "velocity_body_m_s",
            &s.velocity_body_m_s,
            vector_estimate,
            &mut un,
        ),
        attitude: field("attitude", &s.attitude, attitude_estimate, &mut un),
        angular_rate_body_rad_s: field(
            "angular_rate_body_rad_s",
            &s.angular_rate_body_rad_s,
            vector_estimate,
            &mut un,
        ),
        altitude_agl_m: field(
            "altitude_agl_m",
            &s.altitude_agl_m,
            scalar_estimate,
            &mut un,
        ),
        gravity_direction_map: field(
            "gravity_direction_map",
            &s.gravity_direction_map,
            vector_estimate,
            &mut un,
        ),
        gravity_direction_body: field(
            "gravity_direction_body",
            &s.gravity_direction_body,
            vector_estimate,
            &mut un,
        ),
        time_to_contact_s: field(
            "time_to_contact_s",
            &s.time_to_contact_s,
            scalar_estimate,
            &mut un,
        ),
        ground_slope: field("ground_slope", &s.ground_slope, slope_estimate, &mut un),
        flow_velocity_map_m_s: field(
            "flow_velocity_map_m_s",
            &s.flow_velocity_map_m_s,
            vector_estimate,
            &mut un,
        ),
        flow_time_to_contact_s: field(
            "flow_time_to_contact_s",
            &s.flow_time_to_contact_s,
            scalar_estimate,
            &mut un,
        ),
        sensors: s.sensors.iter().map(health).collect(),
        unavailable: un,
        snapshot_seq,
    }
}

pub fn grid_geometry(g: &GridGeometry) -> v1::GridGeometry {
    v1::GridGeometry {
        origin_east_m: g.origin_east_m,
        origin_north_m: g.origin_north_m,
        cell_size_m: g.cell_size_m,
        rows: g.rows as u32,
        cols: g.cols as u32,
    }
}

/// Why a region or stride request cannot be served.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct RegionError(pub String);

impl From<RegionError> for tonic::Status {
    fn from(e: RegionError) -> Self {
        tonic::Status::invalid_argument(e.0)
    }
}

/// The cells of `region` (whole grid when None), every `stride`-th, and their geometry.
pub fn subgrid(
    g: &GridGeometry,
    region: Option<&v1::GridRegion>,
    stride: u32,
) -> Result<(GridGeometry, Vec<usize>), RegionError> {
    let stride = stride.max(1) as usize;
    let (row0, col0, rows, cols) = match region {
        None => (0, 0, g.rows, g.cols),
        Some(r) => (
            r.row as usize,
            r.col as usize,
            r.rows as usize,
            r.cols as usize,
        ),
    };
    if rows == 0 || cols == 0 || row0 + rows > g.rows || col0 + cols > g.cols {
        return Err(RegionError(format!(
            "region rows {row0}..{} x cols {col0}..{} is empty or outside the {} x {} grid",
            row0 + rows,
            col0 + cols,
            g.rows,
            g.cols
        )));
    }
    let out_rows = rows.div_ceil(stride);
    let out_cols = cols.div_ceil(stride);
    let mut idx = Vec::with_capacity(out_rows * out_cols);
    for r in (row0..row0 + rows).step_by(stride) {
        for c in (col0..col0 + cols).step_by(stride) {
            idx.push(g.index(r, c));
        }
    }
    let cell = g.cell_size_m * stride as f64;
    // The strided grid's cells are centred on the kept cells.
    let (e, n) = g.cell_centre(row0, col0);
    let geometry = GridGeometry {
        origin_east_m: e - cell / 2.0,
        origin_north_m: n + cell / 2.0,
        cell_size_m: cell,
        rows: out_rows,
        cols: out_cols,
    };
    Ok((geometry, idx))
}

pub fn dem(d: &Dem, region: Option<&v1::GridRegion>, stride: u32) -> Result<v1::Dem, RegionError> {
    let (geometry, idx) = subgrid(&d.geometry, region, stride)?;
    let pick_f = |v: &[f32]| {
        idx.iter()
            .map(|&i| v.get(i).copied().unwrap_or(f32::NAN))
            .collect()
    };
    Ok(v1::Dem {
        geometry: Some(grid_geometry(&geometry)),
        elevation_m: pick_f(&d.elevation_m),
        sigma_m: pick_f(&d.sigma_m),
        sample_count: idx
            .iter()
            .map(|&i| d.sample_count.get(i).copied().unwrap_or(0))
            .collect(),
        t_ns: d.t_ns,
        method: d.method.to_owned(),
    })
}

/// The hazard map's `elevation` layer: the DEM's elevations (m, NaN where unseen) on the
/// same region and stride as [`dem`].
pub fn hazard_elevation(
    d: &Dem,
    region: Option<&v1::GridRegion>,
    stride: u32,
) -> Result<v1::HazardMap, RegionError> {
    let dem = dem(d, region, stride)?;
    Ok(v1::HazardMap {
        geometry: dem.geometry,
        layers: vec![v1::HazardLayer {
            name: ELEVATION_LAYER.to_owned(),
            unit: "m".to_owned(),
            values: dem.elevation_m,
        }],
        t_ns: dem.t_ns,
    })
}

/// Hazard layers (see `pinpoint_core::hazard::layers`) on a region and stride: `names` must
/// be layers the assessment computed (the caller checks).
pub fn hazard_map(
    layers: &pinpoint_core::hazard::HazardLayers,
    names: &[(&str, &str, Vec<f32>)],
    region: Option<&v1::GridRegion>,
    stride: u32,
    t_ns: u64,
) -> Result<v1::HazardMap, RegionError> {
    let (geometry, idx) = subgrid(&layers.geometry, region, stride)?;
    Ok(v1::HazardMap {
        geometry: Some(grid_geometry(&geometry)),
        layers: names
            .iter()
            .map(|(name, unit, values)| v1::HazardLayer {
                name: (*name).to_owned(),
                unit: (*unit).to_owned(),
                values: idx
                    .iter()
                    .map(|&i| values.get(i).copied().unwrap_or(f32::NAN))
                    .collect(),
            })
            .collect(),
        t_ns,
    })
}

/// One ranked landing site on the wire.
pub fn landing_site(s: &pinpoint_core::hazard::Site) -> v1::LandingSite {
    v1::LandingSite {
        position_map_m: Some(v1::Vector3 {
            x: s.x_m,
            y: s.y_m,
            z: s.z_m,
        }),
        score: s.score,
        slope_rad: s.tilt_deg.to_radians(),
        roughness_m: s.roughness_m,
        yaw_rad: s.yaw_deg.to_radians(),
        egress_length_m: s.egress.as_ref().map_or(0.0, |e| e.length_m),
    }
}

/// A site's egress path on the wire; each waypoint's height is the DEM's at its cell.
pub fn egress_path(
    s: &pinpoint_core::hazard::Site,
    layers: &pinpoint_core::hazard::HazardLayers,
) -> Option<v1::EgressPath> {
    let e = s.egress.as_ref()?;
    let g = &layers.geometry;
    Some(v1::EgressPath {
        waypoints_map_m: e
            .waypoints_m
            .iter()
            .map(|&(x, y)| {
                let z = g
                    .cell_of(x, y)
                    .and_then(|(r, c)| layers.elevation_m.get(g.index(r, c)))
                    .map_or(f64::NAN, |&z| f64::from(z));
                v1::Vector3 { x, y, z }
            })
            .collect(),
        length_m: e.length_m,
        reach_m: e.reach_m,
    })
}

/// The name of the hazard map's elevation layer.
pub const ELEVATION_LAYER: &str = "elevation";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subgrid_strides_and_keeps_cell_centres() {
        let g = GridGeometry::centred(0.0, 0.0, 1.0, 10, 10).unwrap_or_else(|e| panic!("{e}"));
        let region = v1::GridRegion {
            row: 2,
            col: 4,
            rows: 5,
            cols: 6,
        };
        let (sub, idx) = subgrid(&g, Some(&region), 2).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((sub.rows, sub.cols), (3, 3));
        assert_eq!(idx.len(), 9);
        assert_eq!(idx[0], g.index(2, 4));
        assert_eq!(sub.cell_centre(0, 0), g.cell_centre(2, 4));
        assert_eq!(sub.cell_centre(1, 1), g.cell_centre(4, 6));
        let bad = v1::GridRegion {
            row: 8,
            col: 0,
            rows: 5,
            cols: 1,
        };
        assert!(subgrid(&g, Some(&bad), 1).is_err());
    }
}
