//! Hazard maps and landing-site selection from a DEM.
//!
//! - [`assess`]: layers, then sites with the rover egress checked in rank order.
//! - [`lander`]: the lander model (TOML).
//! - [`layers`]: every hazard layer of a DEM and the per-cell verdict.
//! - [`legs`]: how the lander rests on its legs at a site and yaw.
//! - [`footprint`]: plane, residual and curvature fits over the lander's footprint.
//! - [`distance`]: exact Euclidean distance to the nearest hazard.
//! - [`illumination`]: cast shadows and the solar power at a yaw.
//! - [`sites`]: landing-site selection, yaw and the egress check in rank order.
//! - [`slope`]: Horn 3x3 slope, matching `gdaldem slope`.
pub mod assess;
pub mod distance;
pub mod footprint;
pub mod illumination;
pub mod lander;
pub mod layers;
pub mod legs;
pub mod sites;
pub mod slope;

pub use assess::{
    AssessError, Assessment, EgressCache, EgressMap, assess, assess_with_egress_map,
    select_with_egress,
};
pub use lander::{LanderModel, LanderModelError};
pub use layers::{HazardError, HazardInput, HazardLayers, compute};
pub use sites::{Egress, Site, SiteRequest, SiteSelection, SiteWeights, select};
