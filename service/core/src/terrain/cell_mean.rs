//! The mean of the LIDAR returns that fall in each map cell.
//!
//! This is the plain baseline map: no interpolation, no camera, no MRF. Cells without a return
//! stay unknown (NaN).

use nalgebra::Point3;

use super::grid::GridGeometry;

/// Running per-cell sums of LIDAR elevations.
#[derive(Debug, Clone)]
pub struct CellMeanDem {
    geometry: GridGeometry,
    sum_m: Vec<f64>,
    sum_sq_m2: Vec<f64>,
    count: Vec<u32>,
    newest_t_ns: Option<u64>,
}

/// A finished elevation map.
#[derive(Debug, Clone, PartialEq)]
pub struct Dem {
    pub geometry: GridGeometry,
    /// Elevation per cell, NaN where unknown.
    pub elevation_m: Vec<f32>,
    /// 1-sigma per cell (standard error of the mean), NaN where unknown or from one sample.
    pub sigma_m: Vec<f32>,
    pub sample_count: Vec<u32>,
    pub t_ns: u64,
    pub method: &'static str,
}

impl CellMeanDem {
    pub fn new(geometry: GridGeometry) -> Self {
        let n = geometry.len();
        CellMeanDem {
            geometry,
            sum_m: vec![0.0; n],
            sum_sq_m2: vec![0.0; n],
            count: vec![0; n],
            newest_t_ns: None,
        }
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    /// Adds map-frame points (east, north, up) measured at `t_ns`. Returns how many fell on the
    /// grid. Non-finite points are ignored.
    pub fn add_points(&mut self, t_ns: u64, points_map: &[Point3<f64>]) -> usize {
        let mut used = 0;
        for p in points_map {
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                continue;
            }
            let Some((row, col)) = self.geometry.cell_of(p.x, p.y) else {
                continue;
            };
            let i = self.geometry.index(row, col);
            if let (Some(s), Some(sq), Some(c)) = (
                self.sum_m.get_mut(i),
                self.sum_sq_m2.get_mut(i),
                self.count.get_mut(i),
            ) {
                *s += p.z;
                *sq += p.z * p.z;
                *c = c.saturating_add(1);
                used += 1;
            }
        }
        if used > 0 {
            self.newest_t_ns = Some(self.newest_t_ns.map_or(t_ns, |t| t.max(t_ns)));
        }
        used
    }

    /// Cells with at least one return.
    pub fn covered_cells(&self) -> usize {
        self.count.iter().filter(|&&c| c > 0).count()
    }

    /// The current map, or None before the first return on the grid.
    pub fn dem(&self) -> Option<Dem> {
        let t_ns = self.newest_t_ns?;
        let n = self.geometry.len();
        let mut elevation_m = Vec::with_capacity(n);
        let mut sigma_m = Vec::with_capacity(n);
        for ((&s, &sq), &c) in self.sum_m.iter().zip(&self.sum_sq_m2).zip(&self.count) {
            if c == 0 {
                elevation_m.push(f32::NAN);
                sigma_m.push(f32::NAN);
                continue;
            }
            let k = f64::from(c);
            let mean = s / k;
            elevation_m.push(mean as f32);
            if c >= 2 {
                let var = ((sq - k * mean * mean) / (k - 1.0)).max(0.0);
                sigma_m.push((var / k).sqrt() as f32);
            } else {
                sigma_m.push(f32::NAN);
            }
        }
        Some(Dem {
            geometry: self.geometry,
            elevation_m,
            sigma_m,
            sample_count: self.count.clone(),
            t_ns,
            method: "lidar_cell_mean",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_points_per_cell_and_leaves_gaps_unknown() {
        let g = GridGeometry::centred(0.0, 0.0, 1.0, 2, 2).unwrap_or_else(|e| panic!("{e}"));
        let mut dem = CellMeanDem::new(g);
        assert!(dem.dem().is_none());
        let used = dem.add_points(
            5,
            &[
                Point3::new(-0.5, 0.5, 1.0),
                Point3::new(-0.4, 0.6, 3.0),
                Point3::new(0.5, -0.5, 7.0),
                Point3::new(9.0, 9.0, 1.0),
                Point3::new(f64::NAN, 0.0, 1.0),
            ],
        );
        assert_eq!(used, 3);
        let m = dem.dem().unwrap_or_else(|| panic!("map expected"));
        assert_eq!(m.elevation_m[0], 2.0);
        assert!(m.elevation_m[1].is_nan());
        assert_eq!(m.elevation_m[3], 7.0);
        assert_eq!(m.sample_count, vec![2, 0, 0, 1]);
        assert!((m.sigma_m[0] - 1.0).abs() < 1e-6, "{}", m.sigma_m[0]);
        assert_eq!(m.t_ns, 5);
        assert_eq!(dem.covered_cells(), 2);
    }
}
